"""``xy_tune apply`` against the gains live axis nodes hold afterwards, refusals and rollbacks.

Every run directory here is written by the test: a ``result.json`` with gains chosen by hand
(each gain different from every other set in play, so a wrong set cannot pass for the right
one) and the table's params file as its ``tuned_params.yaml``. The axis nodes are real
``axis_sim`` nodes in their own Context, spun in a thread; their gains are read from the nodes
themselves.
"""

import json
import re
import shutil
import threading
from pathlib import Path

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.task import Future

from xy_tune import apply_run, cli
from servo_axis_sim.axis_sim_node import AxisSimNode
from servo_axis_sim.table_config import load_table_config

TABLE = Path(__file__).resolve().parents[1] / 'config' / 'table.yaml'
GAIN_NAMES = ('kpp', 'kvp', 'kvi')

PRIOR = {'x': (123.0, 0.021, 0.51), 'y': (234.0, 0.032, 0.42)}
"""What the live axes hold before apply (not the table's, not the run's)."""
DECOY = {'x': (345.0, 0.043, 0.73), 'y': (356.0, 0.054, 0.84)}
"""What a second table's axes in the root namespace hold."""
INITIAL = {'x': (410.0, 0.035, 0.65), 'y': (420.0, 0.045, 0.66)}
BEST = {'x': (480.0, 0.055, 0.95), 'y': (490.0, 0.058, 0.97)}
TOO_HIGH_KPP = 5000.0
"""Above the axis node's hard limit of kpp: the node itself refuses it."""


def _gains(values):
    return {axis: dict(zip(GAIN_NAMES, triple)) for axis, triple in values.items()}


def write_run(directory: Path, *, best=BEST, initial=INITIAL, namespace='/', **fields) -> Path:
    """Write a finished run's result.json (gains as given) and tuned_params.yaml."""
    directory.mkdir(parents=True, exist_ok=True)
    result = {'mode': 'online', 'algorithm': 'ipso', 'outcome': 'succeeded',
              'namespace': namespace, 'evaluations': 4,
              'initial': {'gains': _gains(initial), 'fitness_mm': 6e-4, 'evaluation': 1},
              'best': None if best is None else {'gains': _gains(best), 'fitness_mm': 3e-4,
                                                 'evaluation': 3},
              **fields}
    (directory / 'result.json').write_text(json.dumps(result))
    shutil.copyfile(TABLE, directory / 'tuned_params.yaml')
    return directory


@pytest.fixture
def axes(ros_context):
    """Yield ``start(namespace, gains, **extra_overrides)``: live axis nodes, spun in a thread."""
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = []

    def start(namespace, gains, only=('x', 'y'), **overrides):
        started = {}
        for axis in only:
            parameters = dict(zip(GAIN_NAMES, gains[axis]), **overrides.get(axis, {}))
            node = AxisSimNode(
                context=ros_context, namespace=f'{namespace.rstrip("/")}/{axis}',
                cli_args=['--ros-args', '--params-file', str(TABLE)],
                parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
            nodes.append(node)
            executor.add_node(node)
            started[axis] = node
        return started
    thread = threading.Thread(target=executor.spin, daemon=True)
    try:
        yield start, thread.start
    finally:
        executor.shutdown()
        if thread.is_alive():
            thread.join(timeout=30.0)
        for node in nodes:
            node.destroy_node()


def held(nodes):
    """Return the gains the nodes hold: axis -> (kpp, kvp, kvi)."""
    return {axis: tuple(node.get_parameter(g).value for g in GAIN_NAMES)
            for axis, node in nodes.items()}


@pytest.mark.graph
def test_apply_in_a_namespace_sets_that_table_only(tmp_path, axes, capsys):
    start, spin = axes
    table = start('/m1', PRIOR)
    other = start('/', DECOY)
    spin()
    run = write_run(tmp_path / 'run', namespace='/m1')
    assert cli.main(['apply', str(run), '--namespace', '/m1']) == 0
    assert held(table) == BEST
    assert held(other) == DECOY
    out = capsys.readouterr().out
    assert '/m1/x/axis_sim: kpp 480, kvp 0.055, kvi 0.95' in out
    assert '/m1/y/axis_sim: kpp 490, kvp 0.058, kvi 0.97' in out


@pytest.mark.graph
def test_apply_of_a_canceled_run_sets_the_gains_it_left_not_its_best(tmp_path, axes):
    start, spin = axes
    table = start('/', PRIOR)
    spin()
    run = write_run(tmp_path / 'run', outcome='canceled', final={
        'source': 'initial', 'gains': _gains(INITIAL)})
    assert cli.main(['apply', str(run)]) == 0
    assert held(table) == INITIAL


@pytest.mark.graph
def test_a_refused_second_axis_sets_the_first_back_to_its_prior_gains(tmp_path, axes, capsys):
    start, spin = axes
    table = start('/', PRIOR)
    spin()
    best = {'x': BEST['x'], 'y': (TOO_HIGH_KPP, *BEST['y'][1:])}
    run = write_run(tmp_path / 'run', best=best)
    assert cli.main(['apply', str(run)]) == 1
    assert held(table) == PRIOR
    error = capsys.readouterr().err
    assert error == ('xy_tune apply: error: /y/axis_sim refused the gains (or did not answer); '
                     'the other axis was set back\n')


@pytest.mark.graph
def test_a_refused_first_axis_sets_nothing(tmp_path, axes, capsys):
    start, spin = axes
    table = start('/', PRIOR)
    spin()
    run = write_run(tmp_path / 'run', best={'x': (TOO_HIGH_KPP, *BEST['x'][1:]), 'y': BEST['y']})
    assert cli.main(['apply', str(run)]) == 1
    error = capsys.readouterr().err
    assert error == ('xy_tune apply: error: /x/axis_sim refused the gains (or did not answer); '
                     'nothing was set\n')
    assert held(table) == PRIOR


@pytest.mark.graph
@pytest.mark.parametrize('axis, parameter, value', [
    ('y', 'axial_stiffness', 12.5), ('x', 'compliant_screw', None),
    ('x', 'position_feedback', None)])
def test_another_plant_on_either_axis_is_refused_and_nothing_set(
        tmp_path, axes, capsys, axis, parameter, value):
    if value is None:  # the other choice than the table's
        table_value = getattr(getattr(load_table_config(TABLE), axis), parameter)
        value = {True: False, False: True, 'motor_encoder': 'linear_scale',
                 'linear_scale': 'motor_encoder'}[table_value]
    start, spin = axes
    table = start('/', PRIOR, **{axis: {parameter: value}})
    spin()
    run = write_run(tmp_path / 'run')
    assert cli.main(['apply', str(run)]) == 1
    error = capsys.readouterr().err
    assert f'{axis}.{parameter} (run ' in error and f'axis {value!r})' in error
    assert 'not the run\'s plant' in error and 'nothing was set' in error
    assert held(table) == PRIOR


PLANT_CHANGES = {'axial_stiffness': 12.5, 'table_coulomb_friction': 31.0,
                 'motor_coulomb_friction': 0.15, 'table_viscous_friction': 210.0,
                 'motor_viscous_friction': 1.5e-4, 'stribeck_ratio': 1.4}
"""Six plant parameters of the y axis set unlike the table's (each inside the node's range)."""


@pytest.mark.graph
@pytest.mark.parametrize('changed', [1, 5, 6])
def test_the_plant_refusal_lists_five_differences_and_counts_the_rest(
        tmp_path, axes, capsys, changed):
    start, spin = axes
    overrides = dict(list(PLANT_CHANGES.items())[:changed])
    table = start('/', PRIOR, y=overrides)
    spin()
    assert cli.main(['apply', str(write_run(tmp_path / 'run'))]) == 1
    error = capsys.readouterr().err
    head = "xy_tune apply: error: the axes in / are not the run's plant: "
    assert error.startswith(head) and error.endswith('; nothing was set\n'), error
    listed = error[len(head):-len('; nothing was set\n')]
    # Up to five named, comma-separated; the sixth only counted.
    shown, _, rest = listed.partition(' and ')
    items = re.findall(r'y\.\w+ \(run [^,]+, axis [^)]+\)', shown)
    assert len(items) == min(changed, 5) and ', '.join(items) == shown, shown
    assert rest == ('1 more' if changed == 6 else '')
    assert held(table) == PRIOR


@pytest.mark.graph
def test_a_run_from_before_namespaces_were_recorded_applies_in_the_root_namespace(
        tmp_path, axes):
    # No 'namespace' in result.json, and a tuned_params.yaml of full node names, as the
    # tuner node writes it: the run's plant is read as the root namespace's.
    start, spin = axes
    table = start('/', PRIOR)
    spin()
    run = write_run(tmp_path / 'run')
    document = json.loads((run / 'result.json').read_text())
    del document['namespace']
    (run / 'result.json').write_text(json.dumps(document))
    text = TABLE.read_text().replace('/**/x/axis_sim:', '/x/axis_sim:')
    (run / 'tuned_params.yaml').write_text(text.replace('/**/y/axis_sim:', '/y/axis_sim:'))
    assert cli.main(['apply', str(run)]) == 0
    assert held(table) == BEST


@pytest.mark.graph
def test_a_missing_axis_is_refused_and_the_other_left_alone(tmp_path, axes, capsys,
                                                            monkeypatch):
    monkeypatch.setattr(apply_run, 'SERVICE_TIMEOUT_S', 2.0)
    start, spin = axes
    table = start('/m1', PRIOR, only=('x',))
    spin()
    run = write_run(tmp_path / 'run', namespace='/m1')
    assert cli.main(['apply', str(run), '--namespace', '/m1']) == 1
    assert 'no axis node /m1/y/axis_sim answers' in capsys.readouterr().err
    assert held(table) == {'x': PRIOR['x']}


@pytest.mark.graph
@pytest.mark.parametrize('unanswered', [1, 2, 3, 4])
def test_an_axis_that_does_not_answer_get_parameters_is_refused_and_nothing_set(
        tmp_path, axes, capsys, monkeypatch, unanswered):
    """Calls 1, 2: the plant check of x, y; 3, 4: their prior gains (asked before any set)."""
    monkeypatch.setattr(apply_run, 'SERVICE_TIMEOUT_S', 2.0)
    calls = []
    get_parameters = AsyncParameterClient.get_parameters

    def losing(self, names):
        calls.append(list(names))
        return Future() if len(calls) == unanswered else get_parameters(self, names)
    monkeypatch.setattr(AsyncParameterClient, 'get_parameters', losing)
    start, spin = axes
    table = start('/', PRIOR)
    spin()
    run = write_run(tmp_path / 'run')
    assert cli.main(['apply', str(run)]) == 1
    name = '/x/axis_sim' if unanswered % 2 else '/y/axis_sim'
    assert f'{name} did not answer get_parameters' in capsys.readouterr().err
    assert held(table) == PRIOR
    assert len(calls) == unanswered


@pytest.mark.graph
def test_a_run_without_feasible_gains_is_refused_before_any_axis_is_touched(
        tmp_path, axes, capsys):
    start, spin = axes
    table = start('/', PRIOR)
    spin()
    # Its final gains are the initial ones restored: without the refusal they would be set.
    run = write_run(tmp_path / 'run', best=None,
                    final={'source': 'initial', 'gains': _gains(INITIAL)})
    assert cli.main(['apply', str(run)]) == 2
    assert 'the run found no feasible gains; nothing to apply' in capsys.readouterr().err
    assert held(table) == PRIOR


@pytest.mark.graph
@pytest.mark.parametrize('missing', ['result.json', 'tuned_params.yaml'])
def test_a_directory_without_a_finished_run_is_refused(tmp_path, axes, capsys, missing):
    start, spin = axes
    table = start('/', PRIOR)
    spin()
    run = write_run(tmp_path / 'run')
    (run / missing).unlink()
    assert cli.main(['apply', str(run)]) == 2
    assert missing in capsys.readouterr().err
    assert held(table) == PRIOR
