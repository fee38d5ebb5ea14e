"""The tuner node in the in-process graph: a short tuning, bounds, cancel, infeasible gains."""

import json
import math

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('interfaces_msgs.msg')

from interfaces_msgs.action import Tune  # noqa: E402
from interfaces_msgs.msg import EvaluationRecord  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from contour_eval.contour_evaluator_node import ContourEvaluatorNode  # noqa: E402
from ipso_tuner.ipso_tuner_node import IpsoTunerNode  # noqa: E402
from ipso_tuner.run_log import GAIN_NAMES  # noqa: E402
from graph_client import SpinningClient  # noqa: E402
from servo_axis_sim.axis_sim_node import AxisSimNode  # noqa: E402
from servo_axis_sim.trajectory_node import DATA_QOS, TrajectoryNode  # noqa: E402

# A small fast circle: R = 2 mm at 2400 mm/min is a 0.31 s period (314 samples).
CIRCLE = {'radius': 2.0, 'feed': 2400.0, 'lead_in_time': 0.1}
INITIAL = {'x': (460.0, 0.03, 0.6), 'y': (460.0, 0.04, 0.56)}


class Graph(SpinningClient):
    """Trajectory, both axes, evaluator and tuner on one executor, plus a client node."""

    def __init__(self, context, tmp_path, **tuner_parameters):
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = []
        tuner_parameters = {'generations': 2, 'particles': 3, 'settle_samples': 50,
                            'result_timeout': 30.0, 'output_dir': str(tmp_path),
                            **tuner_parameters}
        self.tuner = IpsoTunerNode(context=context, parameter_overrides=[
            Parameter(name, value=value) for name, value in tuner_parameters.items()])
        self.nodes.append(self.tuner)
        self.nodes.append(ContourEvaluatorNode(context=context))
        for axis, gains in INITIAL.items():
            self.nodes.append(AxisSimNode(context=context, namespace=axis, parameter_overrides=[
                Parameter('axis', value=axis),
                *(Parameter(name, value=value) for name, value in zip(GAIN_NAMES, gains))]))
        self.nodes.append(TrajectoryNode(context=context, parameter_overrides=[
            *(Parameter(name, value=value) for name, value in CIRCLE.items()),
            Parameter('real_time_factor', value=0.0),
            Parameter('samples_per_message', value=10)]))
        self.client = rclpy.create_node('tuner_test_client', context=context)
        self.nodes.append(self.client)
        self.action = ActionClient(self.client, Tune, '/ipso_tuner/tune')
        self.tuner_parameters = AsyncParameterClient(self.client, '/ipso_tuner')
        self.axis_parameters = {axis: AsyncParameterClient(self.client, f'/{axis}/axis_sim')
                                for axis in INITIAL}
        self.records = []
        self.client.create_subscription(EvaluationRecord, '/evaluation_record',
                                        self.records.append, DATA_QOS)
        self.feedback = []
        for node in self.nodes:
            self.executor.add_node(node)

    def send_goal(self, **goal):
        """Send a Tune goal that records its feedback; return its accepted goal handle."""
        return self.send_tune_goal(
            feedback_callback=lambda message: self.feedback.append(message.feedback), **goal)

    def axis_gains(self):
        """Return the gains the axis nodes hold: axis -> (kpp, kvp, kvi)."""
        return self.read_axis_gains(self.axis_parameters)

    def set_tuner_parameters(self, **values):
        """Set tuner parameters one by one; return the SetParametersResult of each."""
        self.spin_until(self.tuner_parameters.services_are_ready)
        response = self.call(self.tuner_parameters.set_parameters(
            [Parameter(name, value=value) for name, value in values.items()]))
        return response.results

    def close(self):
        """Destroy every node and the executor."""
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()


@pytest.fixture
def graph(ros_context, tmp_path):
    """Yield a graph factory; every graph it made is closed afterwards."""
    made = []

    def make(**tuner_parameters):
        made.append(Graph(ros_context, tmp_path, **tuner_parameters))
        return made[-1]
    try:
        yield make
    finally:
        for each in made:
            each.close()


def _gains_tuple(message):
    return (message.kpp, message.kvp, message.kvi)


@pytest.mark.graph
def test_a_short_tuning_records_everything_and_leaves_the_best_gains(graph, tmp_path):
    g = graph()
    handle = g.send_goal(generations=3, particles=4, seed=7)
    result = g.call(handle.get_result_async()).result

    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    total = 3 * 4 + 1
    assert result.evaluations == total
    lines = [json.loads(line) for line in
             (tmp_path / 'evaluations.jsonl').read_text().splitlines()]
    assert len(lines) == total
    assert [line['evaluation'] for line in lines] == list(range(1, total + 1))
    g.spin_until(lambda: len(g.records) == total)
    assert [r.evaluation for r in g.records] == list(range(1, total + 1))
    assert [f.evaluations_done for f in g.feedback] == list(range(1, total + 1))
    assert _gains_tuple(result.initial_gains_x) == INITIAL['x']
    assert math.isfinite(result.initial_fitness)
    assert result.best_fitness <= result.initial_fitness
    assert g.axis_gains() == {'x': _gains_tuple(result.best_gains_x),
                              'y': _gains_tuple(result.best_gains_y)}
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['evaluations'] == total and document['outcome'] == 'succeeded'
    assert [h['generation'] for h in document['history']] == [1, 2, 3]
    assert all(len(h['particles']) == 4 for h in document['history'])
    assert document['best']['fitness_mm'] == result.best_fitness


@pytest.mark.graph
def test_bounds_set_through_the_parameter_client_are_honoured(graph):
    g = graph()
    narrow = {'bounds.x.kpp': [200.0, 210.0], 'bounds.y.kvp': [0.05, 0.051],
              'bounds.y.kvi': [0.25, 0.5]}
    assert all(r.successful for r in g.set_tuner_parameters(**narrow))
    handle = g.send_goal(generations=1, particles=3)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    candidates = [r for r in g.records if r.generation >= 1]
    assert len(candidates) == 3
    for record in candidates:
        assert 200.0 <= record.gains_x.kpp <= 210.0
        assert 0.05 <= record.gains_y.kvp <= 0.051
        assert 0.25 <= record.gains_y.kvi <= 0.5


@pytest.mark.graph
def test_bad_bounds_are_refused_with_a_reason(graph):
    g = graph()
    g.spin_until(lambda: g.tuner.axis_limits)
    cases = {'bounds.x.kpp': ([300.0, 100.0], 'low < high'),
             'bounds.y.kvp': ([0.02, 0.04, 0.06], '2 elements'),
             'bounds.x.kvi': ([0.0, float('nan')], 'finite'),
             'bounds.y.kpp': ([0.5, 500.0], 'outside the range the axis node admits')}
    for name, (value, reason) in cases.items():
        (result,) = g.set_tuner_parameters(**{name: value})
        assert not result.successful and reason in result.reason, (name, result.reason)
    assert list(g.tuner.get_parameter('bounds.x.kpp').value) == [50.0, 500.0]


@pytest.mark.graph
def test_cancel_restores_the_initial_gains_and_bounds_wait_for_the_next_tuning(graph, tmp_path):
    g = graph()
    handle = g.send_goal(generations=20, particles=3)
    g.spin_until(lambda: any(f.generation >= 1 for f in g.feedback))
    # Accepted, for the next tuning (the node logs so; rclpy drops a success's reason).
    (during,) = g.set_tuner_parameters(**{'bounds.x.kpp': [100.0, 400.0]})
    assert during.successful
    g.call(handle.cancel_goal_async())
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_CANCELED, result.message
    assert result.evaluations < 20 * 3 + 1
    assert g.axis_gains() == INITIAL
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['outcome'] == 'canceled'
    assert document['evaluations'] == result.evaluations


@pytest.mark.graph
def test_a_tuning_with_bounds_outside_the_axis_range_aborts_and_keeps_the_gains(graph):
    # Set before the tuner has read the axes' ranges, so only the start of the tuning catches it.
    g = graph(**{'bounds.x.kvp': [0.0, 0.002]})
    handle = g.send_goal(generations=2, particles=3)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_ABORTED
    assert 'outside the range the axis node admits' in result.message
    assert g.axis_gains() == INITIAL


@pytest.mark.graph
def test_invalid_windows_are_infeasible_and_the_tuning_goes_on(graph, tmp_path):
    g = graph()
    # Dropped feedback blocks make windows invalid ("samples missing"): with 8 % of the ~36
    # blocks of a window dropped, about 95 % of the windows are invalid.
    g.spin_until(g.axis_parameters['y'].services_are_ready)
    (set_result,) = g.call(g.axis_parameters['y'].set_parameters(
        [Parameter('fault_drop_fraction', value=0.08)])).results
    assert set_result.successful
    handle = g.send_goal(generations=2, particles=3, seed=1)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    assert result.evaluations == 7
    lines = [json.loads(line) for line in
             (tmp_path / 'evaluations.jsonl').read_text().splitlines()]
    infeasible = [line for line in lines if line['status'] == 'infeasible']
    assert infeasible and all(line['reason'] and line['fitness_mm'] is None
                              for line in infeasible)
    feasible = [line['fitness_mm'] for line in lines if line['status'] == 'ok']
    if feasible:
        assert result.best_fitness == min(feasible)
    else:
        assert math.isnan(result.best_fitness)


@pytest.mark.graph
def test_autostart_tunes_without_a_client(graph, tmp_path):
    g = graph(autostart=True, generations=1, particles=2)
    g.spin_until(lambda: (tmp_path / 'result.json').exists() and not g.tuner.tuning)
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['outcome'] == 'succeeded' and document['evaluations'] == 3
