"""ContourEvaluatorNode in-process: synthetic setpoints and feedback through real topics."""

import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
interfaces = pytest.importorskip('interfaces_msgs.msg')

from interfaces_msgs.action import EvaluateWindow  # noqa: E402
from action_msgs.msg import GoalStatus  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from contour_eval.contour_evaluator_node import ContourEvaluatorNode  # noqa: E402
from xy_tune_common.qos import DATA_QOS  # noqa: E402

SAMPLES_PER_PERIOD = 40
CIRCLE_START = 20
BLOCK = 10
RADIUS = 10.0
CENTER = (1.0, -2.0)
SAMPLE_PERIOD = 0.001
OFFSET = 0.01  # radial offset of the feedback [mm]
GAINS = (30.0, 0.02, 0.5)
NEW_GAINS = (35.0, 0.025, 0.6)
# Bounds the spin loops so a broken graph fails the test instead of hanging it.
MAX_SPINS = 2000


def circle(first_seq, radius):
    """Return (x, y) of one block of the test circle (40 samples per period)."""
    angle = 2.0 * np.pi * (np.arange(first_seq, first_seq + BLOCK) - CIRCLE_START) \
        / SAMPLES_PER_PERIOD
    return CENTER[0] + radius * np.cos(angle), CENTER[1] + radius * np.sin(angle)


def setpoint_message(first_seq):
    """Return the PathSetpoint block starting at ``first_seq``."""
    x, y = circle(first_seq, RADIUS)
    return interfaces.PathSetpoint(
        first_seq=first_seq, sample_period=SAMPLE_PERIOD, center_x=CENTER[0],
        center_y=CENTER[1], radius=RADIUS, feed=600.0, direction=1,
        circle_start_seq=CIRCLE_START, samples_per_period=SAMPLES_PER_PERIOD,
        period_index=-1 if first_seq < CIRCLE_START
        else (first_seq - CIRCLE_START) // SAMPLES_PER_PERIOD,
        x=x.tolist(), y=y.tolist())


def feedback_message(axis, first_seq, gains=GAINS, tripped=False):
    """Return the AxisFeedback block of one axis, on a circle OFFSET mm too large."""
    position = circle(first_seq, RADIUS + OFFSET)['xy'.index(axis)]
    return interfaces.AxisFeedback(
        axis=axis, first_seq=first_seq, sample_period=SAMPLE_PERIOD,
        feedback_position=position.tolist(),
        gains=interfaces.AxisGains(kpp=gains[0], kvp=gains[1], kvi=gains[2]),
        gain_revision=0 if gains == GAINS else 1,
        status=interfaces.AxisFeedback.STATUS_TRIPPED if tripped
        else interfaces.AxisFeedback.STATUS_OK,
        trip_reason='following error too large' if tripped else '')


class Graph:
    """The evaluator and a driver node that publishes its inputs and collects its results."""

    def __init__(self, context, overrides=()):
        self.executor = SingleThreadedExecutor(context=context)
        self.evaluator = ContourEvaluatorNode(
            context=context, parameter_overrides=[Parameter('lateness_samples', value=15),
                                                  *overrides])
        self.driver = rclpy.create_node('evaluator_test_driver', context=context)
        self.publishers = {
            'setpoint': self.driver.create_publisher(interfaces.PathSetpoint, '/path_setpoint',
                                                     DATA_QOS),
            'x': self.driver.create_publisher(interfaces.AxisFeedback, '/x/axis_feedback',
                                              DATA_QOS),
            'y': self.driver.create_publisher(interfaces.AxisFeedback, '/y/axis_feedback',
                                              DATA_QOS)}
        self.results = []
        self.driver.create_subscription(interfaces.ContourResult, '/contour_result',
                                        self.results.append, DATA_QOS)
        self.client = ActionClient(self.driver, EvaluateWindow,
                                   '/contour_evaluator/evaluate_window')
        self.feedback = []
        self.executor.add_node(self.evaluator)
        self.executor.add_node(self.driver)
        self.spin_until(lambda: all(p.get_subscription_count() > 0
                                    for p in self.publishers.values())
                        and self.evaluator.count_subscribers('/contour_result') > 0
                        and self.client.server_is_ready())

    def spin_until(self, condition):
        """Spin until ``condition()`` holds; fail after MAX_SPINS spins."""
        for _ in range(MAX_SPINS):
            if condition():
                return
            self.executor.spin_once(timeout_sec=0.01)
        raise AssertionError('the graph did not reach the expected state')

    def publish_run(self, first_seq, end_seq, gains=lambda first: GAINS,
                    skip=(), trip=()):
        """Publish all three streams' blocks from first_seq up to end_seq."""
        for first in range(first_seq, end_seq, BLOCK):
            self.publishers['setpoint'].publish(setpoint_message(first))
            for axis in 'xy':
                if (axis, first) not in skip:
                    self.publishers[axis].publish(feedback_message(
                        axis, first, gains(first), (axis, first) in trip))

    def request(self, gains_x, gains_y, settle_samples, timeout=0.0):
        """Send an EvaluateWindow goal; return its accepted handle and its result future."""
        future = self.client.send_goal_async(EvaluateWindow.Goal(
            gains_x=interfaces.AxisGains(kpp=gains_x[0], kvp=gains_x[1], kvi=gains_x[2]),
            gains_y=interfaces.AxisGains(kpp=gains_y[0], kvp=gains_y[1], kvi=gains_y[2]),
            settle_samples=settle_samples, timeout=timeout),
            feedback_callback=self.feedback.append)
        self.spin_until(future.done)
        handle = future.result()
        assert handle.accepted
        return handle, handle.get_result_async()

    def result(self, result_future):
        """Spin until the goal has ended; return its GetResult response."""
        self.spin_until(result_future.done)
        return result_future.result()

    def destroy(self):
        """Destroy the nodes and the executor."""
        self.executor.shutdown()
        self.client.destroy()
        self.evaluator.destroy_node()
        self.driver.destroy_node()


@pytest.fixture
def graph(ros_context):
    """Yield a connected evaluator graph, destroyed afterwards."""
    built = Graph(ros_context)
    try:
        yield built
    finally:
        built.destroy()


def test_one_result_per_period_invalid_when_a_sample_is_missing_or_an_axis_trips(graph):
    period_start = [CIRCLE_START + p * SAMPLES_PER_PERIOD for p in range(3)]
    graph.publish_run(0, period_start[2] + SAMPLES_PER_PERIOD,
                      skip={('x', period_start[1] + 10)}, trip={('y', period_start[2] + 20)})
    graph.spin_until(lambda: len(graph.results) >= 3)
    results = sorted(graph.results, key=lambda r: r.period_index)
    assert [r.period_index for r in results] == [0, 1, 2]
    assert all(r.window_id == 0 for r in results)

    valid = results[0]
    assert valid.valid and valid.reason == '' and valid.gains_constant
    assert (valid.first_seq, valid.last_seq, valid.sample_count) == (20, 59, 40)
    assert (valid.gains_x.kpp, valid.gains_x.kvp, valid.gains_x.kvi) == GAINS
    np.testing.assert_allclose(valid.fitness, OFFSET)
    np.testing.assert_allclose(valid.contour_error_max, OFFSET)
    assert valid.header.stamp.sec == 0 and valid.header.stamp.nanosec == 59_000_000

    assert not results[1].valid and results[1].reason == f'samples missing: {BLOCK} x'
    assert np.isnan(results[1].fitness)
    assert not results[2].valid
    assert results[2].reason == 'y axis tripped: following error too large'


def test_requested_window_starts_after_the_new_gains_plus_settle(graph):
    graph.publish_run(0, 60)
    graph.spin_until(lambda: len(graph.results) >= 1)  # period 0: samples 0..59 are in
    _, result_future = graph.request(NEW_GAINS, NEW_GAINS, settle_samples=5)
    switch = 80
    new_from_switch = lambda first: NEW_GAINS if first >= switch else GAINS  # noqa: E731
    graph.publish_run(60, 100, gains=new_from_switch)
    # Feedback (every WINDOW_GOAL_POLL_PERIOD) tells where the window starts and how many of
    # its samples are in.
    graph.spin_until(lambda: any(f.feedback.placed for f in graph.feedback))
    placed = [f.feedback for f in graph.feedback if f.feedback.placed]
    assert {f.first_seq for f in placed} == {switch + 5}
    assert [f.samples_per_period for f in placed] == [SAMPLES_PER_PERIOD] * len(placed)
    assert [f.samples_received for f in placed] == [100 - (switch + 5)] * len(placed)
    graph.publish_run(100, 180, gains=new_from_switch)
    response = graph.result(result_future)
    assert response.status == GoalStatus.STATUS_SUCCEEDED
    result = response.result
    assert result.status == EvaluateWindow.Result.STATUS_OK and result.reason == ''
    window = result.window
    assert window.valid and window.window_id == 1
    assert (window.first_seq, window.last_seq) == (switch + 5, switch + 5 + 39)
    assert (window.gains_y.kpp, window.gains_y.kvp, window.gains_y.kvi) == NEW_GAINS
    np.testing.assert_allclose(window.fitness, OFFSET)
    # The same window is published for monitoring and recording.
    assert [r.first_seq for r in graph.results if r.window_id == 1] == [switch + 5]


def test_a_window_goal_gets_feedback_at_once_and_again_at_least_every_second(graph):
    # A client whose answer to the goal was lost takes feedback for it as the acceptance
    # (ipso_tuner's GraphObjective.send_goal): the first comes at the first poll, before any
    # sample, and it is repeated unchanged, in case one is lost in the same race.
    graph.request(NEW_GAINS, NEW_GAINS, settle_samples=5)
    graph.spin_until(lambda: len(graph.feedback) >= 2)
    first, second = (f.feedback for f in graph.feedback[:2])
    assert (first.placed, first.samples_received) == (False, 0)
    assert second == first


@pytest.mark.parametrize('fault, status, reason', [
    ({'trip': {('y', 100)}}, EvaluateWindow.Result.STATUS_TRIPPED,
     'y axis tripped: following error too large'),
    ({'skip': {('x', 100)}}, EvaluateWindow.Result.STATUS_SAMPLES_MISSING,
     f'samples missing: {BLOCK} x'),
    ({'gains': lambda first: NEW_GAINS if 80 <= first < 110 else GAINS},
     EvaluateWindow.Result.STATUS_GAINS_MISMATCH, 'the x gains changed inside the window'),
])
def test_a_faulty_window_ends_its_goal_with_the_status_of_the_fault(graph, fault, status, reason):
    graph.publish_run(0, 60)
    graph.spin_until(lambda: len(graph.results) >= 1)
    _, result_future = graph.request(NEW_GAINS, NEW_GAINS, settle_samples=0)
    gains = fault.get('gains', lambda first: NEW_GAINS if first >= 80 else GAINS)
    graph.publish_run(60, 200, gains=gains, skip=fault.get('skip', ()),
                      trip=fault.get('trip', ()))
    result = graph.result(result_future).result
    assert result.status == status
    assert reason in result.reason.split('; ')
    assert not result.window.valid and np.isnan(result.window.fitness)


def test_a_window_not_complete_in_time_ends_with_timeout_and_is_dropped(graph):
    graph.publish_run(0, 60)
    _, result_future = graph.request(NEW_GAINS, NEW_GAINS, settle_samples=0, timeout=0.2)
    response = graph.result(result_future)  # the gains never come: only the timeout ends it
    assert response.status == GoalStatus.STATUS_ABORTED
    assert response.result.status == EvaluateWindow.Result.STATUS_TIMEOUT
    assert 'not complete after 0.2 s' in response.result.reason
    assert np.isnan(response.result.window.fitness)
    assert graph.evaluator.assembler.pending_requests == 0


def test_a_canceled_goal_drops_its_window(graph):
    graph.publish_run(0, 60)
    handle, result_future = graph.request(NEW_GAINS, NEW_GAINS, settle_samples=0)
    graph.spin_until(lambda: graph.evaluator.assembler.pending_requests == 1)
    cancel = handle.cancel_goal_async()
    graph.spin_until(cancel.done)
    canceled = graph.result(result_future)
    assert canceled.status == GoalStatus.STATUS_CANCELED
    assert canceled.result.status == EvaluateWindow.Result.STATUS_CANCELED
    assert graph.evaluator.assembler.pending_requests == 0
    graph.publish_run(60, 200, gains=lambda first: NEW_GAINS)
    graph.spin_until(lambda: len(graph.results) >= 4)
    assert all(r.window_id == 0 for r in graph.results)


def test_requests_beyond_the_limit_are_refused_with_a_reason(ros_context):
    graph = Graph(ros_context, [Parameter('max_pending_requests', value=1)])
    try:
        graph.request(GAINS, GAINS, 0)
        graph.spin_until(lambda: graph.evaluator.assembler.pending_requests == 1)
        _, refused = graph.request(GAINS, GAINS, 0)
        response = graph.result(refused)
        assert response.status == GoalStatus.STATUS_ABORTED
        assert response.result.status == EvaluateWindow.Result.STATUS_REFUSED
        assert 'max_pending_requests' in response.result.reason
        described = graph.evaluator.describe_parameter('lateness_samples')
        assert described.type == ParameterType.PARAMETER_INTEGER and described.read_only
        assert described.integer_range[0].to_value == 1_000_000
        assert '[samples]' in described.description
    finally:
        graph.destroy()


def test_trajectory_restart_with_the_same_circle_starts_a_new_run(graph):
    period_1 = CIRCLE_START + SAMPLES_PER_PERIOD
    graph.publish_run(0, period_1 + 20)  # the first run stops in the middle of period 1
    graph.spin_until(lambda: len(graph.results) >= 1)
    graph.publish_run(0, CIRCLE_START + 2 * SAMPLES_PER_PERIOD)  # the trajectory restarted
    graph.spin_until(lambda: len(graph.results) >= 4)
    first, abandoned, *new_run = graph.results
    assert first.valid and first.period_index == 0
    assert not abandoned.valid and abandoned.period_index == 1
    assert 'restarted from sample 0' in abandoned.reason
    assert [(r.period_index, r.valid, r.sample_count) for r in new_run] \
        == [(0, True, SAMPLES_PER_PERIOD), (1, True, SAMPLES_PER_PERIOD)]


def test_an_axis_feedback_silent_while_setpoints_arrive_is_named_with_the_remap(
        graph, monkeypatch):
    from diagnostic_msgs.msg import DiagnosticStatus
    from contour_eval import contour_evaluator_node

    g = graph
    monkeypatch.setattr(contour_evaluator_node, 'STREAM_GRACE_S', 0.3)
    # Setpoints and the x feedback flow; the y axis has a publisher but never answers.
    status = None
    for block in range(400):
        first = block * BLOCK
        g.publishers['setpoint'].publish(setpoint_message(first))
        g.publishers['x'].publish(feedback_message('x', first))
        g.executor.spin_once(timeout_sec=0.01)
        status = g.evaluator._status()
        if status.level == DiagnosticStatus.ERROR:
            break
        time.sleep(0.01)  # the grace is wall-clock time: let it pass (bounded by the loop)
    assert status.level == DiagnosticStatus.ERROR, status.message
    assert status.message.startswith('setpoints arrive, but nothing on /y/axis_feedback')
    assert '-r path_setpoint:=<table>/path_setpoint' in status.message


def test_an_evaluator_without_publishers_names_the_topic_it_waits_for(ros_context, monkeypatch):
    from diagnostic_msgs.msg import DiagnosticStatus
    from contour_eval import contour_evaluator_node

    monkeypatch.setattr(contour_evaluator_node, 'STREAM_GRACE_S', 0.0)
    node = ContourEvaluatorNode(context=ros_context, namespace='/m1')
    try:
        status = node._status()
        assert status.level == DiagnosticStatus.ERROR
        assert status.message.startswith('no publisher on /m1/path_setpoint for ')
    finally:
        node.destroy_node()
