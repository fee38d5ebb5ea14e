"""
Bad input everywhere: every node's parameters (through its parameter service) and xy_tune.

Property: whatever value is sent to whatever parameter, the node either accepts it — and then
it is of the declared type and inside the declared range — or refuses it with a reason, and
then nothing changed; afterwards the node still answers and still accepts a good value. One
node of each kind for the whole module (not one per example).
"""

import math
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('interfaces_msgs.msg')

from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from contour_eval.contour_evaluator_node import ContourEvaluatorNode  # noqa: E402
from xy_tune import cli  # noqa: E402
from xy_tune.graph import release_context  # noqa: E402
from ipso_tuner.ipso_tuner_node import IpsoTunerNode  # noqa: E402
from servo_axis_sim.axis_sim_node import AxisSimNode  # noqa: E402
from servo_axis_sim.trajectory_node import TrajectoryNode  # noqa: E402
from test_xy_tune import small_circle  # noqa: E402, F401 - the module-scoped fixture

MAX_SPINS = 20000
EXAMPLES = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
NODES = {'/x/axis_sim': lambda c: AxisSimNode(context=c, namespace='x'),
         '/trajectory': lambda c: TrajectoryNode(context=c),
         '/contour_evaluator': lambda c: ContourEvaluatorNode(context=c),
         '/ipso_tuner': lambda c: IpsoTunerNode(context=c)}
# rclpy's own type check answers "Wrong parameter type, expected ... got ..." without the
# parameter's name (docs/reliability.md); every other refusal names the parameter.
TYPE_REFUSAL = 'Wrong parameter type'

BAD_NUMBERS = st.one_of(st.just(math.nan), st.just(math.inf), st.just(-math.inf),
                        st.floats(max_value=-1e-300), st.floats(min_value=1e6),
                        st.integers(min_value=-2 ** 63, max_value=2 ** 63 - 1))
BAD_VALUES = st.one_of(
    BAD_NUMBERS, st.booleans(), st.text(max_size=8),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.lists(st.integers(min_value=-10 ** 6, max_value=10 ** 6), min_size=1, max_size=3),
    st.lists(st.text(max_size=3), min_size=1, max_size=3),
    st.tuples(st.floats(0, 1e4), st.floats(0, 1e4)).map(lambda p: [max(p), min(p)]))


class NodesUnderTest:
    """One node of each kind on one executor, and a parameter client for each."""

    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = {}
        try:
            for key, make in NODES.items():
                self.nodes[key] = make(self.context)
                self.executor.add_node(self.nodes[key])
            self.client_node = rclpy.create_node('input_tester', context=self.context)
            self.executor.add_node(self.client_node)
            self.clients = {key: AsyncParameterClient(self.client_node, key)
                            for key in self.nodes}
            for client in self.clients.values():
                self.spin_until(client.services_are_ready)
            self.names = {key: sorted(n for n in self.call(self.clients[key].list_parameters(
                [], 0)).result.names if n != 'use_sim_time') for key in self.nodes}
            self.descriptors = {key: dict(zip(self.names[key], self.call(
                self.clients[key].describe_parameters(self.names[key])).descriptors))
                for key in self.nodes}
        except BaseException:
            self.close()
            raise

    def spin_until(self, condition):
        """Spin until ``condition()``; fail after MAX_SPINS."""
        for _ in range(MAX_SPINS):
            if condition():
                return
            self.executor.spin_once(timeout_sec=0.01)
        pytest.fail('no answer from the node')

    def call(self, future):
        """Spin until ``future`` is done; return its result."""
        self.spin_until(future.done)
        return future.result()

    def values(self, key):
        """Return all parameter values of node ``key`` as Python values."""
        response = self.call(self.clients[key].get_parameters(self.names[key]))
        return {name: parameter_value_to_python(value)
                for name, value in zip(self.names[key], response.values)}

    def set(self, key, name, value):
        """Set one parameter through the node's service; return the SetParametersResult."""
        (result,) = self.call(self.clients[key].set_parameters([Parameter(name, value=value)]))\
            .results
        return result

    def close(self):
        """Destroy nodes, executor and context."""
        self.executor.shutdown()
        for node in self.nodes.values():
            node.destroy_node()
        if hasattr(self, 'client_node'):
            self.client_node.destroy_node()
        release_context(self.context)


@pytest.fixture(scope='module')
def nodes():
    """The nodes under test, shared by the module."""
    under_test = NodesUnderTest()
    try:
        yield under_test
    finally:
        under_test.close()


def _admissible(descriptor, value):
    """Check an accepted value against the node's own descriptor."""
    expected = {ParameterType.PARAMETER_DOUBLE: float, ParameterType.PARAMETER_INTEGER: int,
                ParameterType.PARAMETER_BOOL: bool, ParameterType.PARAMETER_STRING: str}
    if descriptor.read_only:
        return False
    if descriptor.type in expected:
        if type(value) is not expected[descriptor.type]:
            return False
    elif descriptor.type == ParameterType.PARAMETER_DOUBLE_ARRAY:
        values = list(value)
        return all(math.isfinite(v) for v in values) and len(values) == 2 and \
            values[0] < values[1]
    if isinstance(value, float) and not math.isfinite(value):
        return False
    for ranges in (descriptor.floating_point_range, descriptor.integer_range):
        if ranges and not ranges[0].from_value <= value <= ranges[0].to_value:
            return False
    return True


def _check_one(nodes, key, name, value):
    """Set ``name`` to ``value`` and check the property; return whether it was accepted."""
    before = nodes.values(key)
    result = nodes.set(key, name, value)
    after = nodes.values(key)
    if result.successful:
        assert _admissible(nodes.descriptors[key][name], after[name]), (key, name, value)
        assert {n: v for n, v in after.items() if n != name} == \
            {n: v for n, v in before.items() if n != name}
        # Put it back, so the next example starts from the node's own configuration.
        assert nodes.set(key, name, before[name]).successful
        return True
    else:
        assert result.reason, (key, name, value)
        assert name in result.reason or result.reason.startswith(TYPE_REFUSAL), result.reason
        assert _same(after, before), (key, name, value, result.reason)
        return False


def _same(a, b):
    return all(v == b[k] or (isinstance(v, float) and math.isnan(v) and math.isnan(b[k]))
               for k, v in a.items())


@pytest.mark.graph
@pytest.mark.parametrize('key', list(NODES))
def test_bad_parameter_values_are_refused_with_a_reason_and_change_nothing(nodes, key):
    outcomes = []

    @EXAMPLES
    @given(data=st.data())
    def check(data):
        name = data.draw(st.sampled_from(nodes.names[key]), label='parameter')
        value = data.draw(BAD_VALUES, label='value')
        try:
            Parameter(name, value=value)
        except TypeError:
            return  # not even a ROS parameter value (a list of mixed types)
        outcomes.append(_check_one(nodes, key, name, value))
    check()
    # Most examples reached the node, and most were refused.
    assert outcomes.count(False) >= 20, outcomes
    # Still running: a good value is accepted and reads back.
    name, good = {'/x/axis_sim': ('kpp', 400.0), '/trajectory': ('real_time_factor', 2.0),
                  '/contour_evaluator': ('publish_periodic', None),
                  '/ipso_tuner': ('generations', 7)}[key]
    if good is not None:
        assert nodes.set(key, name, good).successful
        assert nodes.values(key)[name] == good


@pytest.mark.graph
def test_search_bounds_with_low_not_below_high_are_refused(nodes):
    @EXAMPLES
    @given(low=st.floats(0.0, 1e5), gap=st.floats(0.0, 1e5),
           name=st.sampled_from([f'bounds.{a}.{g}' for a in 'xy' for g in ('kpp', 'kvp', 'kvi')]))
    def check(low, gap, name):
        before = nodes.values('/ipso_tuner')[name]
        result = nodes.set('/ipso_tuner', name, [low + gap, low])
        assert not result.successful and name in result.reason
        assert nodes.values('/ipso_tuner')[name] == before
    check()


PARAMETER_LINE = re.compile(r'^(    )(\w+): (\S+)', re.MULTILINE)


@pytest.mark.parametrize('command', ['offline', 'online'])
def test_a_bad_value_in_the_params_file_fails_at_start_naming_it(
        small_circle, tmp_path, capsys, command):  # noqa: F811
    text = small_circle.read_text()
    lines = list(PARAMETER_LINE.finditer(text))

    @EXAMPLES
    @given(line=st.sampled_from(lines),
           bad=st.sampled_from(['.nan', '.inf', '-.inf', '-1.0e+300', '1.0e+300', "'text'",
                                '[1.0, 2.0, 3.0]']))
    def check(line, bad):
        name, value = line.group(2), line.group(3)
        if bad == value:
            return
        path = tmp_path / 'bad.yaml'
        path.write_text(text[:line.start(3)] + bad + text[line.end(3):])
        code = cli.main([command, '--params-file', str(path), '--generations', '1',
                         '--particles', '1', '--no-figures', '--out', str(tmp_path / 'o')])
        error = capsys.readouterr().err
        if code == 0:
            pytest.fail(f'{name}: {bad} was accepted')
        assert code == 2 and name in error and 'Traceback' not in error, (name, bad, error)
        assert not (tmp_path / 'o').exists()
    check()


@pytest.mark.parametrize('content', ['a: [1, 2\n', '- 1\n- 2\n', '', 'x: 1\n'])
def test_a_malformed_params_file_fails_with_a_clear_error(tmp_path, capsys, content):
    path = tmp_path / 'broken.yaml'
    path.write_text(content)
    assert cli.main(['offline', '--params-file', str(path), '--out',
                     str(tmp_path / 'o')]) == 2
    error = capsys.readouterr().err
    assert str(path) in error and 'Traceback' not in error


@pytest.mark.parametrize('argv', [
    ['online', '--timeout', 'nan'], ['online', '--timeout', '-1'],
    ['online', '--real-time-factor', 'inf'], ['offline', '--seed', 'abc'],
    ['offline', '--generations', '1.5'], ['online', '--particles', '0'],
    ['offline', '--resume', '/nonexistent', '--compare'],
    ['offline', '--generations', '0'], ['offline', '--particles', '-3'],
    ['evaluate', '--gains', '1', '2', '3'],
    ['evaluate', '--gains', 'nan', '0.03', '0.6', '460', '0.04', '0.56'],
    ['online', '--real-time-factor', '-1'], ['online', '--fast', '--real-time-factor', '2'],
])
def test_bad_arguments_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    assert 'error' in capsys.readouterr().err


def test_real_time_in_one_process_is_refused_before_anything_starts(tmp_path, capsys):
    out = tmp_path / 'run'
    assert cli.main(['online', '--real-time-factor', '1', '--out', str(out)]) == 2
    error = capsys.readouterr().err
    assert 'add --processes' in error and len(error.strip().splitlines()) == 1
    assert not out.exists()
