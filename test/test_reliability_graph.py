"""
Reliability of a tuning in the whole in-process graph: unstable gains, lost data, end states.

The graph is :class:`xy_tune.graph.InProcessGraph` built from the small fast circle's params
file (as ``xy_tune online`` builds it), plus a client node on the same executor.
"""

import json
import math
import re

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('interfaces_msgs.msg')

from interfaces_msgs.action import Tune  # noqa: E402
from interfaces_msgs.msg import AxisFeedback, ContourResult  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from graph_client import closing_each, SpinningClient  # noqa: E402
from xy_tune.graph import InProcessGraph  # noqa: E402
from xy_tune_common.names import GAIN_NAMES  # noqa: E402
from xy_tune_common.qos import DATA_QOS  # noqa: E402
from test_xy_tune import small_circle  # noqa: E402, F401 - the module-scoped fixture

FAST = {'real_time_factor': 0.0, 'samples_per_message': 10}


class GraphClient(SpinningClient):
    """The graph plus a client: Tune goals, axis gains, the results and feedback it saw."""

    def __init__(self, params_file, overrides):
        self.graph = InProcessGraph(params_file, overrides)
        try:
            self.node = rclpy.create_node('reliability_client', context=self.graph.context)
            self.graph.add_node(self.node)
            self.action = ActionClient(self.node, Tune, '/ipso_tuner/tune')
            self.axes = {axis: AsyncParameterClient(self.node, f'/{axis}/axis_sim')
                         for axis in 'xy'}
            self.results = {}
            self.node.create_subscription(
                ContourResult, '/contour_result',
                lambda m: self.results.setdefault(m.window_id, []).append(m), DATA_QOS)
            self.status = {}
            for axis in 'xy':
                self.node.create_subscription(
                    AxisFeedback, f'/{axis}/axis_feedback',
                    lambda m, a=axis: self.status.__setitem__(a, m.status), DATA_QOS)
        except BaseException:
            self.graph.shutdown()
            raise

    @property
    def executor(self):
        """The graph's executor, which also spins the client node."""
        return self.graph.executor

    def tune(self, **goal):
        """Send a Tune goal; return its handle."""
        return self.send_tune_goal(**goal)

    def axis_gains(self):
        """Return the gains the axis nodes hold: {axis: {gain: value}}."""
        return {axis: dict(zip(GAIN_NAMES, gains))
                for axis, gains in self.read_axis_gains(self.axes).items()}

    def close(self):
        """Destroy the client node and the whole graph."""
        self.action.destroy()
        self.node.destroy_node()
        self.graph.shutdown()


@pytest.fixture
def make_graph():
    """Yield a factory of GraphClients; all are closed afterwards."""
    with closing_each(lambda params_file, **overrides: GraphClient(
            params_file, {'/trajectory': FAST, **overrides})) as make:
        yield make


def _lines(out):
    return [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]


@pytest.fixture
def slow_current_loop(small_circle, tmp_path):  # noqa: F811 - the imported fixture
    """The small circle with X's current loop at 100 Hz: kpp above ~720 1/s trips X."""
    text = small_circle.read_text()
    # The first occurrence is the /x/axis_sim section.
    text = re.sub(r'current_loop_bandwidth: [0-9.]+', 'current_loop_bandwidth: 100.0', text,
                  count=1)
    path = tmp_path / 'slow_current_loop.yaml'
    path.write_text(text)
    return path


@pytest.mark.graph
def test_unstable_candidates_are_infeasible_the_axis_recovers_and_the_tuning_goes_on(
        make_graph, slow_current_loop, tmp_path):
    # Kpp up to the axis node's hard limit (1000 1/s): the twin trips about a third of this box
    # (following error or saturation), always for kpp > ~720 1/s.
    g = make_graph(slow_current_loop, **{'/ipso_tuner': {
        'output_dir': str(tmp_path), 'settle_samples': 50, 'result_timeout': 30.0,
        'bounds.x.kpp': [50.0, 1000.0]}})
    handle = g.tune(generations=2, particles=6, seed=3)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    lines = _lines(tmp_path)
    assert [line['evaluation'] for line in lines] == list(range(1, 2 * 6 + 2))
    tripped = [line for line in lines if 'tripped' in line['reason']]
    assert tripped, 'no candidate tripped: the test proves nothing'
    for line in tripped:
        assert line['status'] == 'infeasible' and line['fitness_mm'] is None
        assert line['reason'].startswith('x axis tripped')
    # After every trip the axis was reset with the last safe gains: the next window of a
    # stable candidate (kpp well below the limit) is valid again.
    for before, after in zip(lines, lines[1:]):
        if 'tripped' in before['reason'] and after['gains']['x']['kpp'] < 600.0:
            assert after['status'] == 'ok', after
    document = json.loads((tmp_path / 'result.json').read_text())
    best = min((line for line in lines if line['status'] == 'ok'),
               key=lambda line: line['fitness_mm'])
    assert document['best']['fitness_mm'] == best['fitness_mm']
    assert document['final'] == {'source': 'initial' if best['generation'] == 0 else 'best',
                                 'gains': best['gains']}
    assert document['final']['gains'] == g.axis_gains()
    g.spin_until(lambda: g.status.get('x') is not None)
    assert g.status['x'] == AxisFeedback.STATUS_OK


@pytest.mark.graph
def test_lost_feedback_windows_are_measured_again_and_never_give_a_fitness(
        make_graph, small_circle, tmp_path):  # noqa: F811
    lossy = {'feedback_reliability': 'best_effort', 'fault_drop_fraction': 0.01}
    g = make_graph(small_circle, **{
        '/x/axis_sim': lossy, '/y/axis_sim': {**lossy, 'fault_seed': 5},
        '/contour_evaluator': {'feedback_reliability': 'best_effort'},
        '/ipso_tuner': {'output_dir': str(tmp_path), 'settle_samples': 50,
                        'result_timeout': 30.0, 'retries': 4}})
    handle = g.tune(generations=2, particles=3, seed=1)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    lines = _lines(tmp_path)
    assert [line['evaluation'] for line in lines] == list(range(1, 8))
    requested = {window: messages[-1] for window, messages in g.results.items() if window}
    incomplete = [m for m in requested.values() if 'samples missing' in m.reason]
    assert incomplete, 'no window lost samples: the test proves nothing'
    used = {line['window_id']: line for line in lines}
    for message in incomplete:
        # An incomplete window is never an evaluation's fitness ...
        assert used.get(message.window_id, {}).get('status') != 'ok'
    samples_per_period = max(m.sample_count for m in requested.values())
    for line in lines:
        if line['status'] == 'ok':
            # ... only a window with every sample of the period is.
            window = requested[line['window_id']]
            assert window.valid and window.sample_count == samples_per_period
            assert math.isclose(window.fitness, line['fitness_mm'])
        else:
            assert line['fitness_mm'] is None and line['reason']


@pytest.mark.graph
def test_cancel_with_restore_best_leaves_the_best_gains_so_far_and_says_so(
        make_graph, small_circle, tmp_path):  # noqa: F811
    g = make_graph(small_circle, **{'/ipso_tuner': {
        'output_dir': str(tmp_path), 'settle_samples': 50, 'restore_on_cancel': 'best'}})
    initial = g.axis_gains()
    handle = g.tune(generations=30, particles=3, seed=2)
    g.spin_until(lambda: len((tmp_path / 'evaluations.jsonl').read_text().splitlines()) >= 5
                 if (tmp_path / 'evaluations.jsonl').exists() else False)
    g.call(handle.cancel_goal_async())
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_CANCELED
    document = json.loads((tmp_path / 'result.json').read_text())
    lines = _lines(tmp_path)
    best = min((line for line in lines if line['status'] == 'ok'),
               key=lambda line: line['fitness_mm'])
    assert document['outcome'] == 'canceled'
    assert document['final']['gains'] == best['gains'] == g.axis_gains()
    assert document['final']['source'] == ('initial' if best['generation'] == 0 else 'best')
    # Never an untested candidate: the gains left were evaluated ok (the assertion above, the
    # best is an ok evaluation) and, unless the best is the initial evaluation, changed.
    assert (g.axis_gains() == initial) == (best['generation'] == 0)


@pytest.mark.graph
def test_a_cancel_during_the_axes_measurement_lets_the_path_go_on(
        make_graph, small_circle, tmp_path):  # noqa: F811
    g = make_graph(small_circle, **{'/ipso_tuner': {
        'output_dir': str(tmp_path), 'min_phase_margin_deg': 30.0}})
    trajectory = AsyncParameterClient(g.node, '/trajectory')
    g.spin_until(trajectory.services_are_ready)

    def hold():
        return g.call(trajectory.get_parameters(['hold'])).values[0].bool_value
    initial = g.axis_gains()
    handle = g.tune(generations=5, particles=3, seed=1)
    g.spin_until(hold)  # the tuner stopped the path to measure the axes
    g.call(handle.cancel_goal_async())
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_CANCELED
    assert not hold() and g.axis_gains() == initial
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['outcome'] == 'canceled' and document['evaluations'] == 0
    assert document['margin_limits'] == {'min_gain_margin_db': 0.0, 'min_phase_margin_deg': 30.0,
                                         'margin_guard_db': 0.5, 'margin_guard_deg': 2.0}
    # The path goes on: new contour results arrive after the cancel.
    seen = sum(len(results) for results in g.results.values())
    g.spin_until(lambda: sum(len(results) for results in g.results.values()) > seen + 2)
