"""The tuner node in the in-process graph: a short tuning, bounds, cancel, infeasible gains."""

import json
import math

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('interfaces_msgs.msg')

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from interfaces_msgs.action import EvaluateWindow, Tune  # noqa: E402
from interfaces_msgs.msg import AxisGains, ContourResult, EvaluationRecord  # noqa: E402
from rcl_interfaces.msg import SetParametersResult  # noqa: E402
from rclpy.action import ActionClient, ActionServer, CancelResponse  # noqa: E402
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.task import Future  # noqa: E402

from contour_eval.contour_evaluator_node import ContourEvaluatorNode  # noqa: E402
from xy_tune_common import goals  # noqa: E402
from ipso_tuner.goal_reservation import GoalReservation  # noqa: E402
from ipso_tuner.ipso_tuner_node import (  # noqa: E402
    GOAL_START_TIMEOUT_S, IpsoTunerNode, tune_goal_refusal)
from xy_tune_common.names import GAIN_NAMES  # noqa: E402
from ipso_tuner.tuner_config import TunerSettings  # noqa: E402
from graph_client import (  # noqa: E402
    AXIS_SETPOINT_REMAP, closing_each, lose_goal_answers, SpinningClient)
from servo_axis_sim.axis_sim_node import AxisSimNode  # noqa: E402
from test_stopping import bests_by_generation  # noqa: E402
from servo_axis_sim.trajectory_node import TrajectoryNode  # noqa: E402
from xy_tune_common.qos import DATA_QOS  # noqa: E402

# A small fast circle: R = 2 mm at 2400 mm/min is a 0.31 s period (314 samples).
CIRCLE = {'radius': 2.0, 'feed': 2400.0, 'lead_in_time': 0.1}
INITIAL = {'x': (460.0, 0.03, 0.6), 'y': (460.0, 0.04, 0.56)}
WHOLE_GRAPH = ('evaluator', 'axes', 'trajectory')
STALE_FITNESS = 99.0
"""Fitness (and every error) of the stand-in evaluator's stale results: never recorded."""


def fresh_metrics(gains_x, gains_y):
    """
    Return the stand-in evaluator's metrics for a window with these gains [mm].

    Each metric is a different function of the gains, ranking the candidates differently
    (the contour error in the opposite order of the fitness), so a tuner that records or tells
    one metric in place of another, or picks the best by the wrong one, is caught.
    """
    return {'fitness': 1.0 + gains_x.kpp / 1000.0,
            'contour_error_max': 2.0 + (1000.0 - gains_x.kpp) / 1000.0,
            'table_fitness': 4.0 + gains_y.kvi,
            'table_contour_error_max': 6.0 + gains_y.kvp}


def _gains_message(triple):
    return AxisGains(**dict(zip(GAIN_NAMES, map(float, triple))))


def _gains_messages(gains):
    """Return ``{axis: {gain: value}}`` as the (x, y) AxisGains messages."""
    return tuple(AxisGains(**gains[axis]) for axis in ('x', 'y'))


class StandInEvaluator(Node):
    """
    The evaluator's interface without its work: ``EvaluateWindow`` goals and their results.

    Every goal gets one feedback first, as the evaluator sends when it runs a goal. With
    ``answer`` true every goal succeeds after ``delay`` seconds with window 1 (a respawned
    evaluator counts its ids from 1 again), the requested gains and :func:`fresh_metrics` of
    them; before it ends, stale window-1 results with other gains and STALE_FITNESS are
    published on ``contour_result``, as an older evaluator's would be. With ``answer`` false no
    goal ends until it is canceled.
    """

    def __init__(self, context, answer, delay=0.0):
        super().__init__('contour_evaluator', context=context)
        self.answer = answer
        self.delay = delay
        self.goals = []
        self.canceled = []
        self._publisher = self.create_publisher(ContourResult, '/contour_result', DATA_QOS)
        self._server = ActionServer(self, EvaluateWindow, '~/evaluate_window', self._execute,
                                    cancel_callback=lambda _: CancelResponse.ACCEPT)

    def destroy_node(self):
        """Destroy the action server too."""
        self._server.destroy()
        super().destroy_node()

    def _window(self, gains_x, gains_y, stale=False):
        metrics = dict.fromkeys(fresh_metrics(gains_x, gains_y), STALE_FITNESS) if stale \
            else fresh_metrics(gains_x, gains_y)
        return ContourResult(window_id=1, valid=True, gains_x=gains_x, gains_y=gains_y,
                             gains_constant=True, **metrics)

    async def _sleep(self, seconds):
        woken = Future()
        timer = self.create_timer(seconds, lambda: woken.set_result(None))
        await woken
        self.destroy_timer(timer)

    async def _execute(self, handle):
        goal = handle.request
        self.goals.append(goal)
        handle.publish_feedback(EvaluateWindow.Feedback())
        if self.answer:
            if self.delay:
                await self._sleep(self.delay)
            other = _gains_message((1.0, 2.0, 3.0))
            self._publisher.publish(self._window(other, other, stale=True))
            self._publisher.publish(self._window(other, goal.gains_y, stale=True))
            handle.succeed()
            return EvaluateWindow.Result(status=EvaluateWindow.Result.STATUS_OK,
                                         window=self._window(goal.gains_x, goal.gains_y))
        while not handle.is_cancel_requested:
            await self._sleep(0.02)
        self.canceled.append(goal)
        handle.canceled()
        return EvaluateWindow.Result(status=EvaluateWindow.Result.STATUS_CANCELED,
                                     reason='canceled')


class Graph(SpinningClient):
    """The tuner, the ``parts`` of the graph and a client node, on one executor."""

    def __init__(self, context, tmp_path, parts=WHOLE_GRAPH,
                 executor_class=SingleThreadedExecutor, evaluator_delay=0.0,
                 **tuner_parameters):
        self.executor = executor_class(context=context)
        self.nodes = []
        tuner_parameters = {'generations': 2, 'particles': 3, 'settle_samples': 50,
                            'result_timeout': 30.0, 'output_dir': str(tmp_path),
                            **tuner_parameters}
        self.tuner = IpsoTunerNode(context=context, parameter_overrides=[
            Parameter(name, value=value) for name, value in tuner_parameters.items()])
        self.nodes.append(self.tuner)
        if 'evaluator' in parts:
            self.nodes.append(ContourEvaluatorNode(context=context))
        for answer in (True, False):
            if ('answering' if answer else 'silent') + ' stand-in evaluator' in parts:
                self.evaluator = StandInEvaluator(context, answer, evaluator_delay)
                self.nodes.append(self.evaluator)
        if 'axes' in parts:
            for axis, gains in INITIAL.items():
                self.nodes.append(AxisSimNode(
                    context=context, namespace=axis, cli_args=AXIS_SETPOINT_REMAP,
                    parameter_overrides=[
                        Parameter('axis', value=axis),
                        *(Parameter(name, value=value) for name, value in zip(GAIN_NAMES,
                                                                              gains))]))
        if 'trajectory' in parts:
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

    def run(self, coroutine):
        """Run ``coroutine`` on the graph's executor and return its result."""
        return self.call(self.executor.create_task(coroutine))

    def close(self):
        """Destroy the action client, every node and the executor."""
        self.executor.shutdown()
        # Node.destroy_node does not destroy action clients.
        self.action.destroy()
        for node in self.nodes:
            node.destroy_node()


@pytest.fixture
def graph(ros_context, tmp_path):
    """Yield a graph factory; every graph it made is closed afterwards."""
    with closing_each(lambda **kwargs: Graph(ros_context, tmp_path, **kwargs)) as make:
        yield make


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
    assert math.isfinite(result.initial_fitness_um)
    # The action speaks um, the run's files mm.
    assert result.initial_fitness_um == lines[0]['fitness_mm'] * 1e3
    # The best of every feasible evaluation, the initial one included, with its gains.
    best = min((line for line in lines if line['status'] == 'ok'),
               key=lambda line: line['fitness_mm'])
    assert result.best_fitness_um == best['fitness_mm'] * 1e3
    assert _gains_messages(best['gains']) == (result.best_gains_x, result.best_gains_y)
    assert g.axis_gains() == {'x': _gains_tuple(result.best_gains_x),
                              'y': _gains_tuple(result.best_gains_y)}
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['evaluations'] == total and document['outcome'] == 'succeeded'
    assert [h['generation'] for h in document['history']] == [1, 2, 3]
    # What /diagnostics says once it is over: the last run's outcome, in um, not "no tuning".
    g.spin_until(lambda: not g.tuner.tuning)
    status = g.tuner._status()
    assert status.level == DiagnosticStatus.OK
    assert status.message.startswith('idle; last run succeeded: 13 evaluations')
    assert status.values['outcome'] == 'succeeded' and status.values['evaluations'] == '13'
    assert status.values['best_fitness_um'] == f'{result.best_fitness_um:.4g}'
    assert ' um' in status.message and ' mm' not in status.message
    assert all(len(h['particles']) == 4 for h in document['history'])
    assert document['best']['fitness_mm'] * 1e3 == result.best_fitness_um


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
def test_the_stall_rule_set_on_the_node_ends_its_tuning_where_the_record_says(graph, tmp_path):
    # A tolerance of 50 % over one generation: the run stops at the first generation whose
    # best is not at least half the best one generation before, which the record shows.
    g = graph()
    results = g.set_tuner_parameters(stop_when_stalled=1, stall_tolerance=0.5)
    assert all(r.successful for r in results)
    handle = g.send_goal(generations=4, particles=2, seed=3)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    document = json.loads((tmp_path / 'result.json').read_text())
    lines = [json.loads(line) for line in
             (tmp_path / 'evaluations.jsonl').read_text().splitlines()]
    bests = bests_by_generation(lines, 4)
    expected = next((g for g in range(1, 5) if bests[g - 1] - bests[g] < 0.5 * bests[g - 1]
                     and math.isfinite(bests[g - 1])), None)
    assert document['stopped_stalled_after'] == expected
    assert document['stall_rule'] == {'generations': 1, 'tolerance': 0.5}
    assert result.evaluations == 1 + 2 * (expected or 4) == len(lines)
    if expected is not None:
        assert result.message.startswith(f'stopped after generation {expected} of 4')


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


def test_inertia_weights_that_would_cross_are_refused_with_a_reason(graph):
    g = graph()
    (result,) = g.set_tuner_parameters(w_min=0.95)
    assert not result.successful and 'w_min' in result.reason and 'w_max' in result.reason
    assert g.tuner.get_parameter('w_min').value == 0.4
    # Raising w_max first makes the same w_min admissible.
    assert [r.successful for r in g.set_tuner_parameters(w_max=1.0, w_min=0.95)] == [True, True]


@pytest.mark.graph
def test_cancel_restores_the_initial_gains_and_settings_are_refused_during_a_tuning(
        graph, tmp_path):
    g = graph()
    bounds = list(g.tuner.get_parameter('bounds.x.kpp').value)
    handle = g.send_goal(generations=20, particles=3)
    g.spin_until(lambda: any(f.generation >= 1 for f in g.feedback))
    # Refused with the reason while the tuning runs (it keeps the settings it started with).
    for change in ({'bounds.x.kpp': [100.0, 400.0]}, {'w_max': 0.95}, {'settle_samples': 150}):
        (during,) = g.set_tuner_parameters(**change)
        assert not during.successful and 'a tuning is running' in during.reason, change
        assert 'set it again after the tuning ends' in during.reason
    assert list(g.tuner.get_parameter('bounds.x.kpp').value) == bounds
    g.call(handle.cancel_goal_async())
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_CANCELED, result.message
    assert result.evaluations < 20 * 3 + 1
    assert g.axis_gains() == INITIAL
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['outcome'] == 'canceled'
    assert document['evaluations'] == result.evaluations
    # After the tuning the same change is taken, and /diagnostics warns of the cancel.
    g.spin_until(lambda: not g.tuner.tuning)
    status = g.tuner._status()
    assert status.level == DiagnosticStatus.WARN
    assert status.message.startswith('idle; last run canceled')
    (after,) = g.set_tuner_parameters(**{'bounds.x.kpp': [100.0, 400.0]})
    assert after.successful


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
        assert result.best_fitness_um == min(feasible) * 1e3
    else:
        assert math.isnan(result.best_fitness_um)


@pytest.mark.graph
def test_windows_that_keep_losing_samples_stop_the_tuning_with_the_reason(graph, tmp_path):
    # What a graph that cannot keep up with a real-time stream looks like to the tuner: every
    # window loses samples (here the y axis drops 60 % of its feedback blocks).
    g = graph(max_lossy_windows=2, retries=0, generations=20)
    g.spin_until(g.axis_parameters['y'].services_are_ready)
    (set_result,) = g.call(g.axis_parameters['y'].set_parameters(
        [Parameter('fault_drop_fraction', value=0.6)])).results
    assert set_result.successful
    result = g.call(g.send_goal(generations=20, particles=3, seed=1).get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_ABORTED, result.message
    assert '2 windows in a row lost samples (samples missing' in result.message
    assert 'xy_tune online --processes' in result.message
    lines = (tmp_path / 'evaluations.jsonl').read_text().splitlines()
    assert len(lines) < 1 + 20 * 3
    assert g.axis_gains() == INITIAL


@pytest.mark.graph
def test_autostart_tunes_without_a_client_with_the_nodes_seed(graph, tmp_path):
    # The autostart goal is a default Tune.Goal(): its seed must not replace the node's.
    assert Tune.Goal().seed == -1
    g = graph(autostart=True, generations=1, particles=2, seed=11)
    g.spin_until(lambda: (tmp_path / 'result.json').exists() and not g.tuner.tuning)
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['outcome'] == 'succeeded' and document['evaluations'] == 3
    assert document['seed'] == 11


@pytest.mark.graph
def test_a_goal_sent_while_another_is_accepted_is_refused(graph, tmp_path):
    # A multi-threaded executor runs the reentrant group's goal callbacks side by side. The
    # tuner is alone: each accepted goal aborts after startup_timeout, without the graph.
    g = graph(parts=(), executor_class=MultiThreadedExecutor, startup_timeout=0.2)
    g.spin_until(g.action.server_is_ready)
    futures = [g.action.send_goal_async(Tune.Goal()) for _ in range(2)]
    handles = [g.call(future) for future in futures]
    accepted = [handle for handle in handles if handle.accepted]
    assert len(accepted) == 1
    result = g.call(accepted[0].get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_ABORTED
    assert 'are not all available' in result.message
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['outcome'] == 'aborted' and document['message'] == result.message
    g.spin_until(lambda: not g.tuner.tuning)
    # The reservation ends with the run: the next goal is accepted.
    after = g.send_goal()
    assert g.call(after.get_result_async()).result.outcome == Tune.Result.OUTCOME_ABORTED
    g.spin_until(lambda: not g.tuner.tuning)


def test_a_goal_accepted_but_never_started_gives_its_reservation_up_after_the_timeout():
    # The window of the race, held open: a goal accepted whose execution has not started yet.
    now = [100.0]
    reservation = GoalReservation(GOAL_START_TIMEOUT_S, clock=lambda: now[0])
    assert reservation.reserve() == (True, '') and reservation.held
    assert reservation.reserve() == (False, 'a tuning is already running')
    # An accepted goal that never starts (rclpy dropped it) does not block the node for ever.
    now[0] += GOAL_START_TIMEOUT_S + 1.0
    taken, note = reservation.reserve()
    assert taken and 'never started' in note
    # One that started is never given up, however long it runs, until it is released.
    reservation.started()
    now[0] += 1e6
    assert reservation.reserve() == (False, 'a tuning is already running')
    reservation.release()
    assert not reservation.held and reservation.reserve() == (True, '')


@pytest.mark.graph
def test_goals_beyond_the_parameter_ranges_are_refused_with_a_reason(graph):
    g = graph(parts=())
    highs = {name: g.tuner.describe_parameter(name).integer_range[0].to_value
             for name in ('generations', 'particles')}
    assert highs == {'generations': 100000, 'particles': 10000}
    g.spin_until(g.action.server_is_ready)
    for name, high in highs.items():
        too_many = Tune.Goal(**{name: high + 1})
        assert f'{name} {high + 1} is above the largest admissible {high}' \
            in tune_goal_refusal(too_many, highs)
        assert not g.call(g.action.send_goal_async(too_many)).accepted
        assert tune_goal_refusal(Tune.Goal(**{name: high}), highs) == ''
    assert 'unknown algorithm' in tune_goal_refusal(Tune.Goal(algorithm='ga'), highs)
    assert not g.tuner.tuning


def _lines(tmp_path):
    return [json.loads(line) for line in
            (tmp_path / 'evaluations.jsonl').read_text().splitlines()]


@pytest.mark.graph
def test_stale_results_of_a_respawned_evaluator_are_never_taken(graph, tmp_path):
    # Every window is window 1 and stale window-1 results with other gains are published while
    # the tuner waits: only the goal's own result may count.
    g = graph(parts=('answering stand-in evaluator', 'axes'))
    handle = g.send_goal(generations=1, particles=3, seed=2)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    lines = _lines(tmp_path)
    assert len(lines) == 4 == len(g.evaluator.goals)
    assert [line['status'] for line in lines] == ['ok'] * 4
    assert [line['fitness_mm'] for line in lines] == [
        fresh_metrics(*_gains_messages(line['gains']))['fitness'] for line in lines]
    assert STALE_FITNESS not in [line['contour_error_max_mm'] for line in lines]


@pytest.mark.graph
@pytest.mark.parametrize('objective', ['feedback', 'table'])
def test_the_fitness_is_the_objectives_and_the_contour_error_is_recorded_beside_it(
        graph, tmp_path, objective):
    # The stand-in's fitness, contour error and table fitness all differ and rank the
    # candidates differently: each record must carry each one in its own field.
    g = graph(parts=('answering stand-in evaluator', 'axes'), objective=objective)
    handle = g.send_goal(generations=2, particles=3, seed=5)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    lines = _lines(tmp_path)
    assert [line['status'] for line in lines] == ['ok'] * 7
    fitness_key = 'fitness' if objective == 'feedback' else 'table_fitness'
    expected = [fresh_metrics(*_gains_messages(line['gains'])) for line in lines]
    assert [line['fitness_mm'] for line in lines] == [m[fitness_key] for m in expected]
    if objective == 'feedback':
        assert [line['contour_error_max_mm'] for line in lines] == \
            [m['contour_error_max'] for m in expected]
    g.spin_until(lambda: len(g.records) == 7)
    assert [(r.fitness, r.contour_error_max) for r in g.records] == \
        [(line['fitness_mm'], line['contour_error_max_mm']) for line in lines]
    assert [f.last_fitness_um for f in g.feedback] == [
        line['fitness_mm'] * 1e3 for line in lines]
    # The best is the lowest fitness of the objective, not of any other metric.
    best = min(lines, key=lambda line: line['fitness_mm'])
    assert result.best_fitness_um == best['fitness_mm'] * 1e3
    assert _gains_messages(best['gains']) == (result.best_gains_x, result.best_gains_y)
    assert [f.best_fitness_um for f in g.feedback] == [
        min(line['fitness_mm'] for line in lines[:count]) * 1e3 for count in range(1, 8)]
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['best']['evaluation'] == best['evaluation']
    assert [[p['fitness_mm'] for p in h['particles']] for h in document['history']] == \
        [[line['fitness_mm'] for line in lines[1:4]], [line['fitness_mm'] for line in lines[4:]]]


@pytest.mark.graph
def test_an_axis_that_refuses_the_gains_makes_the_candidate_infeasible_and_the_tuning_goes_on(
        graph, tmp_path):
    # The y axis node refuses kpp above 470 1/s (a stricter check than its range, as a real
    # drive might have): the tuner's search box reaches 500.
    g = graph()
    (y_axis,) = [node for node in g.nodes
                 if isinstance(node, AxisSimNode) and node.get_namespace() == '/y']
    refusal = 'kpp above 470 1/s is refused by this test axis'

    def refuse_high_kpp(parameters):
        if any(p.name == 'kpp' and p.value > 470.0 for p in parameters):
            return SetParametersResult(successful=False, reason=refusal)
        return SetParametersResult(successful=True)
    y_axis.add_on_set_parameters_callback(refuse_high_kpp)
    assert all(r.successful for r in g.set_tuner_parameters(**{'bounds.y.kpp': [400.0, 500.0]}))
    handle = g.send_goal(generations=2, particles=3, seed=0)
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_SUCCEEDED, result.message
    assert result.evaluations == 7
    lines = _lines(tmp_path)
    refused = [line for line in lines if line['gains']['y']['kpp'] > 470.0]
    accepted = [line for line in lines if line['gains']['y']['kpp'] <= 470.0]
    # Seed 0 draws y kpp 401.7, 493.5 and 417.6 in generation 1: both kinds are there.
    assert refused and len(accepted) >= 3, 'the test proves nothing'
    for line in refused:
        assert line['status'] == 'infeasible', line
        assert line['reason'] == f'/y/axis_sim refused the gains: {refusal}', line
        # Refused before any window was requested: nothing was measured.
        assert line['window_id'] == 0 and line['fitness_mm'] is None, line
    # After a refusal the last safe gains are restored on both axes: the next candidate
    # is measured as usual.
    assert all(line['status'] == 'ok' and line['fitness_mm'] is not None
               for line in accepted), accepted
    g.spin_until(lambda: len(g.records) == 7)
    by_evaluation = {r.evaluation: r for r in g.records}
    for line in refused:
        record = by_evaluation[line['evaluation']]
        assert record.status == EvaluationRecord.STATUS_INFEASIBLE
        assert record.reason == line['reason'] and math.isnan(record.fitness)
    assert result.best_fitness_um == min(line['fitness_mm'] for line in accepted) * 1e3
    assert result.best_gains_y.kpp <= 470.0
    assert g.axis_gains() == {'x': _gains_tuple(result.best_gains_x),
                              'y': _gains_tuple(result.best_gains_y)}
    document = json.loads((tmp_path / 'result.json').read_text())
    assert [p['status'] for h in document['history'] for p in h['particles']] == \
        [line['status'] for line in lines[1:]]


@pytest.mark.graph
@pytest.mark.parametrize('parts', [('axes',), ('silent stand-in evaluator', 'axes')],
                         ids=['waiting-for-the-graph', 'waiting-for-a-result'])
def test_cancel_stops_a_tuning_in_the_middle_of_a_wait(graph, tmp_path, parts):
    # Waits that would outlast any test: only a cancel honoured inside them ends the goal.
    g = graph(parts=parts, service_timeout=3600.0, result_timeout=86400.0,
              reconnect_timeout=86400.0)
    handle = g.send_goal()
    if 'silent stand-in evaluator' in parts:
        # The initial gains' window goal runs: the tuner now waits for its result.
        g.spin_until(lambda: g.evaluator.goals)
    g.call(handle.cancel_goal_async())
    result = g.call(handle.get_result_async()).result
    assert result.outcome == Tune.Result.OUTCOME_CANCELED, result.message
    assert result.evaluations == 0
    assert g.axis_gains() == INITIAL
    document = json.loads((tmp_path / 'result.json').read_text())
    assert document['outcome'] == 'canceled' and document['evaluations'] == 0
    if 'silent stand-in evaluator' in parts:
        # The tuner's cancel reached the window goal it was waiting for.
        g.spin_until(lambda: g.evaluator.canceled)
        assert g.evaluator.canceled == g.evaluator.goals[:1]


def _some_gains():
    return {axis: dict(zip(GAIN_NAMES, gains)) for axis, gains in INITIAL.items()}


@pytest.mark.graph
def test_an_unanswered_window_goal_gives_no_result_and_says_why(graph):
    # No evaluator at all: every goal request times out (rclpy's action client drops a
    # canceled goal request from its pending ones).
    g = graph(parts=())
    settings = TunerSettings(service_timeout=0.05)
    for _ in range(3):
        measured, reason = g.run(g.tuner.graph_objective.evaluate_window(_some_gains(), settings))
        assert measured is None
        assert reason == 'no answer from /contour_evaluator/evaluate_window within 0.05 s'


def _measure_losing_the_answer(graph, monkeypatch, service_timeout, evaluator_delay=0.0,
                               **losing):
    """Measure one window of ``_some_gains()`` with the window goal's answer lost.

    ``losing``: :func:`graph_client.lose_goal_answers`'s options. Returns the graph, the
    result (or None) and the reason of ``GraphObjective.evaluate_window``.
    """
    g = graph(parts=('answering stand-in evaluator',), evaluator_delay=evaluator_delay)
    monkeypatch.setattr(goals, 'GOAL_ANSWER_GRACE_S', 0.2)
    lose_goal_answers(monkeypatch, EvaluateWindow.Goal, **losing)
    g.spin_until(g.tuner.graph_objective._window_client.server_is_ready)
    measured, reason = g.run(g.tuner.graph_objective.evaluate_window(
        _some_gains(), TunerSettings(service_timeout=service_timeout)))
    return g, measured, reason


@pytest.mark.graph
def test_a_window_goal_whose_answer_is_lost_gives_its_result_by_the_goal_s_id(
        graph, monkeypatch):
    # The window takes longer than service_timeout (as a real-time window of the default
    # circle, 6.3 s, can): the evaluator's feedback, not a deadline for the answer, is what
    # shows the goal runs; its result is then awaited as usual.
    g, measured, reason = _measure_losing_the_answer(graph, monkeypatch, 1.0,
                                                     evaluator_delay=1.5)
    assert reason == ''
    assert measured.status == EvaluateWindow.Result.STATUS_OK
    assert _gains_tuple(measured.window.gains_x) == \
        tuple(_some_gains()['x'][n] for n in GAIN_NAMES)
    assert len(g.evaluator.goals) == 1


@pytest.mark.graph
def test_a_short_window_goal_whose_answer_and_feedback_are_lost_gives_its_result_by_its_id(
        graph, monkeypatch):
    # The goal ends before any of its feedback reaches the tuner: its result, asked for by the
    # goal's id while there is no answer, shows that the evaluator ran it.
    g, measured, reason = _measure_losing_the_answer(graph, monkeypatch, 5.0, feedback=False)
    assert reason == ''
    assert measured.status == EvaluateWindow.Result.STATUS_OK
    assert len(g.evaluator.goals) == 1


@pytest.mark.graph
def test_a_window_goal_the_evaluator_never_got_is_no_answer(graph, monkeypatch):
    # No answer, no feedback, and asked for by its id the evaluator holds no such goal
    # (STATUS_UNKNOWN, every time): it does not count as accepted; the answer is awaited until
    # service_timeout.
    g, measured, reason = _measure_losing_the_answer(graph, monkeypatch, 1.0, send=False)
    assert measured is None
    assert reason == 'no answer from /contour_evaluator/evaluate_window within 1.0 s'
    assert g.evaluator.goals == []


@pytest.mark.graph
def test_reconnect_timeout_is_the_runs_not_the_live_parameter(graph):
    # No axis nodes: setting gains waits reconnect_timeout, the one of the settings given.
    g = graph(parts=(), reconnect_timeout=86400.0)
    settings = TunerSettings(service_timeout=0.05, reconnect_timeout=0.05)
    refusal = g.run(g.tuner.graph_objective.set_gains_reliably(_some_gains(), settings))
    assert 'did not answer set_parameters' in refusal


def test_a_tuner_alone_names_the_services_and_the_action_it_waits_for(ros_context, monkeypatch):
    from ipso_tuner import ipso_tuner_node

    monkeypatch.setattr(ipso_tuner_node, 'CONNECTION_GRACE_S', 0.0)
    tuner = IpsoTunerNode(context=ros_context, namespace='/m1')
    try:
        tuner._status()   # starts the count
        status = tuner._status()
        assert status.level == DiagnosticStatus.ERROR
        assert status.message.startswith(
            'waiting for /m1/x/axis_sim/get_parameters (x axis node), '
            '/m1/y/axis_sim/get_parameters (y axis node), '
            "/m1/contour_evaluator/evaluate_window (the contour evaluator's action)")
    finally:
        tuner.destroy_node()
