"""In-process tests of the axis node, alone and in the graph with the trajectory node."""

import math
import time

import numpy as np
import pytest
import yaml
from interfaces_msgs.msg import AxisFeedback, PathSetpoint
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_srvs.srv import Trigger
from graph_client import AXIS_SETPOINT_REMAP
import test_trajectory_node
from test_trajectory_node import (TABLE_YAML, assert_contiguous_and_exact, make_trajectory,
                                  spin_until)

from xy_tune.graph import ros_arguments
from xy_tune.graph_description import graph_nodes
from servo_axis_sim.axis_model import AxisParameters
from servo_axis_sim.axis_sim_node import AxisSimNode
from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim.trajectory_node import TrajectoryNode
from xy_tune_common.qos import DATA_QOS, FEEDBACK_QOS, float64_array

graph = test_trajectory_node.graph
"""The executor-and-nodes fixture, shared with the trajectory node's tests."""

# A short circle: R = 1 mm at 600 mm/min is 628 samples per period, lead-in 100 samples.
SHORT_CIRCLE = {'radius': 1.0, 'lead_in_time': 0.1}


class Recorder(Node):
    """Records the setpoints and both axes' feedback."""

    def __init__(self, context):
        super().__init__('recorder', context=context)
        self.setpoints: list[PathSetpoint] = []
        self.feedback: dict[str, list[AxisFeedback]] = {'x': [], 'y': []}
        self.create_subscription(PathSetpoint, '/path_setpoint', self.setpoints.append,
                                 DATA_QOS)
        for axis, messages in self.feedback.items():
            # Best effort: also receives an axis that publishes best-effort feedback.
            self.create_subscription(AxisFeedback, f'/{axis}/axis_feedback', messages.append,
                                     FEEDBACK_QOS)

    def samples(self, axis: str) -> int:
        return sum(len(message.command_position) for message in self.feedback[axis])


def make_axis(ros_context, axis: str, **parameters) -> AxisSimNode:
    overrides = [Parameter('axis', value=axis)]
    overrides += [Parameter(name, value=value) for name, value in parameters.items()]
    return AxisSimNode(context=ros_context, namespace=f'/{axis}',
                       cli_args=AXIS_SETPOINT_REMAP, parameter_overrides=overrides)


def assert_feedback_answers_every_sample(feedback: list[AxisFeedback], axis: str,
                                         trajectory: CircleTrajectory) -> None:
    first_seqs = [message.first_seq for message in feedback]
    sizes = [len(message.command_position) for message in feedback]
    np.testing.assert_array_equal(first_seqs, np.concatenate([[0], np.cumsum(sizes)[:-1]]))
    commands = np.concatenate([np.asarray(message.command_position) for message in feedback])
    np.testing.assert_array_equal(commands, getattr(trajectory.samples(0, sum(sizes)), axis))
    assert all(message.status == AxisFeedback.STATUS_OK for message in feedback)
    assert all(message.axis == axis for message in feedback)


@pytest.mark.parametrize('real_time_factor, samples_per_message',
                         [(0.0, 1), (0.0, 50), (1.0, 10)])
def test_circle_runs_through_trajectory_and_both_axes(ros_context, graph, real_time_factor,
                                                      samples_per_message):
    executor, add = graph
    recorder = add(Recorder(ros_context))
    for axis in 'xy':
        add(make_axis(ros_context, axis))
    node = add(make_trajectory(ros_context, real_time_factor=real_time_factor,
                               samples_per_message=samples_per_message, **SHORT_CIRCLE))
    spin_until(executor, lambda: min(recorder.samples('x'), recorder.samples('y')) >= 800)
    for axis in 'xy':
        assert_feedback_answers_every_sample(recorder.feedback[axis], axis, node.trajectory)
    assert_contiguous_and_exact(recorder.setpoints, node.trajectory)
    # The axes follow: after the lead-in the following error is small but not zero.
    error = np.abs(np.concatenate([m.following_error for m in recorder.feedback['x']]))
    assert 0.0 < error.max() < 0.1


def test_gain_set_shows_in_the_feedback_from_the_next_block(ros_context, graph):
    executor, add = graph
    recorder = add(Recorder(ros_context))
    x_axis = add(make_axis(ros_context, 'x'))
    add(make_axis(ros_context, 'y'))
    add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=20,
                        **SHORT_CIRCLE))
    applied_at = []
    x_axis.add_post_set_parameters_callback(lambda _: applied_at.append(x_axis.next_seq))
    client = AsyncParameterClient(add(Node('tuner', context=ros_context)), '/x/axis_sim')
    spin_until(executor, lambda: client.services_are_ready() and recorder.samples('x') >= 200)
    # kpp as the integer `ros2 param set /x/axis_sim kpp 300` sends: taken as 300.0.
    future = client.set_parameters([Parameter('kpp', value=300),
                                    Parameter('kvp', value=0.05)])
    spin_until(executor, future.done)
    assert all(result.successful for result in future.result().results)
    assert x_axis.get_parameter('kpp').type_ == Parameter.Type.DOUBLE
    spin_until(executor, lambda: recorder.feedback['x'][-1].first_seq > applied_at[0] + 100)
    before = [m for m in recorder.feedback['x'] if m.first_seq < applied_at[0]]
    after = [m for m in recorder.feedback['x'] if m.first_seq >= applied_at[0]]
    assert before and after
    assert all(m.gain_revision == 0 and m.gains.kpp == AxisParameters().kpp for m in before)
    assert all(m.gain_revision == 1 and (m.gains.kpp, m.gains.kvp, m.gains.kvi)
               == (300.0, 0.05, AxisParameters().kvi) for m in after)
    assert all(m.gain_revision == 0 for m in recorder.feedback['y'])


@pytest.mark.parametrize('name, value, why', [
    ('kpp', 5000.0, 'range'),
    ('kvp', -0.01, 'range'),
    ('kvi', math.nan, 'range'),
    ('kpp', 'fast', 'type'),
    ('kvp', True, 'type'),
    ('table_mass', 300.0, 'running'),
])
def test_refused_sets_change_nothing(ros_context, graph, name, value, why):
    executor, add = graph
    recorder = add(Recorder(ros_context))
    x_axis = add(make_axis(ros_context, 'x'))
    add(make_axis(ros_context, 'y'))
    add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=50,
                        **SHORT_CIRCLE))
    client = AsyncParameterClient(add(Node('tuner', context=ros_context)), '/x/axis_sim')
    spin_until(executor, lambda: client.services_are_ready() and recorder.samples('x') >= 100)
    before = x_axis.get_parameter(name).value
    # An admissible gain in the same request is still accepted (the service sets one by one).
    companion = 'kpp' if name == 'kvi' else 'kvi'
    future = client.set_parameters([Parameter(companion, value=100.0 if companion == 'kpp'
                                              else 1.0), Parameter(name, value=value)])
    spin_until(executor, future.done)
    accepted, refused = future.result().results
    assert accepted.successful
    assert not refused.successful
    # The result list is per parameter; rclpy's own descriptor checks (type, range, NaN)
    # answer before the node's callback, in rclpy's words.
    assert why in refused.reason
    assert x_axis.get_parameter(name).value == before
    seen = len(recorder.feedback['x'])
    spin_until(executor, lambda: len(recorder.feedback['x']) >= seen + 5)
    last = recorder.feedback['x'][-1]
    assert last.gain_revision == 1
    if name in ('kpp', 'kvp', 'kvi'):
        assert getattr(last.gains, name) == before
    assert getattr(last.gains, companion) == (100.0 if companion == 'kpp' else 1.0)


def test_plant_constants_can_change_before_the_run(ros_context, graph):
    executor, add = graph
    x_axis = add(make_axis(ros_context, 'x'))
    client = AsyncParameterClient(add(Node('tuner', context=ros_context)), '/x/axis_sim')
    spin_until(executor, client.services_are_ready)
    future = client.set_parameters([Parameter('table_mass', value=300.0)])
    spin_until(executor, future.done)
    assert future.result().results[0].successful
    assert x_axis.get_parameter('table_mass').value == 300.0


def setpoint_block(first_seq: int, positions: np.ndarray) -> PathSetpoint:
    zeros = float64_array(np.zeros_like(positions))
    message = PathSetpoint(first_seq=first_seq, sample_period=1e-3)
    message.x = float64_array(positions)
    message.vx, message.ax = zeros, zeros
    return message


def test_seq_gap_resyncs_duplicate_is_dropped_and_reset_trip_recovers(ros_context, graph):
    executor, add = graph
    recorder = add(Recorder(ros_context))
    add(make_axis(ros_context, 'x'))
    feeder = add(Node('feeder', context=ros_context))
    publisher = feeder.create_publisher(PathSetpoint, '/path_setpoint', DATA_QOS)
    client = feeder.create_client(Trigger, '/x/axis_sim/reset_trip')
    spin_until(executor, lambda: publisher.get_subscription_count() >= 2
               and client.service_is_ready())

    def send(first_seq: int, positions: np.ndarray) -> AxisFeedback:
        seen = len(recorder.feedback['x'])
        publisher.publish(setpoint_block(first_seq, positions))
        spin_until(executor, lambda: len(recorder.feedback['x']) > seen)
        return recorder.feedback['x'][-1]

    at_rest = np.full(10, 5.0)
    assert send(0, at_rest).status == AxisFeedback.STATUS_OK
    # A gap (samples 10..19 lost) is answered and stepped as the continuation.
    assert send(20, at_rest).first_seq == 20
    # A duplicate is dropped: the next answer is for the block after it.
    publisher.publish(setpoint_block(20, at_rest))
    assert send(30, at_rest).first_seq == 30
    # A 50 mm setpoint step exceeds the following-error limit: the drive trips and holds.
    tripped = send(40, np.full(10, 55.0))
    assert tripped.status == AxisFeedback.STATUS_TRIPPED and tripped.trip_reason
    assert send(50, np.full(10, 55.0)).status == AxisFeedback.STATUS_TRIPPED
    future = client.call_async(Trigger.Request())
    spin_until(executor, future.done)
    assert future.result().success and 'reset' in future.result().message
    recovered = send(60, np.full(10, 55.0))
    assert recovered.status == AxisFeedback.STATUS_OK and recovered.trip_reason == ''
    np.testing.assert_allclose(recovered.feedback_position, 55.0, atol=1e-3)


def test_dropped_and_best_effort_feedback_do_not_stall_the_stream(ros_context, graph,
                                                                  monkeypatch):
    executor, add = graph
    # The flow control alone keeps the stream going: its timeout must never be needed.
    timeouts = []
    monkeypatch.setattr(TrajectoryNode, '_publish_after_timeout',
                        lambda self, waited: timeouts.append(waited))
    recorder = add(Recorder(ros_context))
    x_axis = add(make_axis(ros_context, 'x', fault_drop_fraction=0.3, fault_seed=7,
                           feedback_reliability='best_effort'))
    add(make_axis(ros_context, 'y', fault_drop_fraction=0.3, fault_seed=8))
    node = add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10,
                               max_blocks_in_flight=8, flow_control_timeout=3600.0,
                               **SHORT_CIRCLE))
    spin_until(executor, lambda: node.next_seq >= 2000)
    spin_until(executor, lambda: x_axis.next_seq >= 2000)
    received = {m.first_seq for m in recorder.feedback['x']}
    assert 0 < len(received) < x_axis.next_seq // 10
    assert timeouts == []


def test_starts_with_the_overrides_the_graph_launcher_gives(ros_context, graph):
    _, add = graph
    (launch,) = [launch for launch in graph_nodes() if launch.key == '/x/axis_sim']
    # 'off' would be YAML's false if the launcher did not quote it; 300 is an integer.
    overrides = {'/x/axis_sim': {'feedforward_mode': 'off', 'kpp': 300, 'kvp': 0.05}}
    node = add(AxisSimNode(context=ros_context,
                           cli_args=ros_arguments(launch, None, overrides)))
    assert node.get_fully_qualified_name() == '/x/axis_sim'
    assert node.get_parameter('feedforward_mode').value == 'off'
    kpp = node.get_parameter('kpp')
    assert kpp.type_ == Parameter.Type.DOUBLE and kpp.value == 300.0
    assert node.get_parameter('kvp').value == 0.05


def test_starts_with_the_table_parameters_file(ros_context, graph):
    executor, add = graph
    with open(TABLE_YAML, encoding='utf-8') as stream:
        table = yaml.safe_load(stream)
    for axis in 'xy':
        expected = table[f'/**/{axis}/axis_sim']['ros__parameters']
        node = add(AxisSimNode(context=ros_context, namespace=f'/{axis}',
                               cli_args=['--ros-args', '--params-file', TABLE_YAML]))
        for name, value in expected.items():
            assert node.get_parameter(name).value == value, name


def test_an_axis_without_a_setpoint_publisher_says_which_topic_and_remap_are_missing(
        ros_context, monkeypatch):
    from diagnostic_msgs.msg import DiagnosticStatus
    from servo_axis_sim import axis_sim_node

    monkeypatch.setattr(axis_sim_node, 'SETPOINT_GRACE_S', 0.0)
    # Started as a ROS user would in NS/x, without the remap to the table's stream.
    node = AxisSimNode(context=ros_context, namespace='/m1/x',
                       parameter_overrides=[Parameter('axis', value='x')])
    try:
        status = node._status()
        assert status.level == DiagnosticStatus.ERROR
        assert status.message.startswith('no publisher on /m1/x/path_setpoint for ')
        assert '-r path_setpoint:=/m1/path_setpoint' in status.message
        # A publisher there clears it.
        publisher_node = Node('setpoints', namespace='/m1/x', context=ros_context)
        publisher_node.create_publisher(PathSetpoint, 'path_setpoint', DATA_QOS)
        try:
            for _ in range(200):
                if node._status().level == DiagnosticStatus.OK:
                    break
                time.sleep(0.05)
            assert node._status().level == DiagnosticStatus.OK
        finally:
            publisher_node.destroy_node()
    finally:
        node.destroy_node()
