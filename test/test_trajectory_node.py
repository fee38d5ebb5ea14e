"""In-process tests of the trajectory node, paced by stand-in axes that echo each block."""

import math
import os
import time
from collections.abc import Callable

import numpy as np
import pytest
import yaml
from interfaces_msgs.msg import AxisFeedback, PathSetpoint
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock as ClockMsg

from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim.trajectory_node import DATA_QOS, TrajectoryNode

TABLE_YAML = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                          'config', 'table.yaml')
SPIN_LIMIT = 60.0
"""Seconds after which a wait fails the test (a hang guard, not a timing threshold)."""


def spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool]) -> None:
    """Spin until ``done()`` is true; fail after SPIN_LIMIT seconds."""
    give_up = time.monotonic() + SPIN_LIMIT
    while not done():
        assert time.monotonic() < give_up, 'timed out'
        executor.spin_once(timeout_sec=0.01)


def spin_for(executor: SingleThreadedExecutor, seconds: float) -> None:
    """Spin for a while (to show that something does not happen)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


class EchoAxes(Node):
    """Stand-in for the two axis nodes: records the setpoints and answers chosen blocks."""

    def __init__(self, context, answer: Callable[[str, int], bool] = lambda axis, seq: True):
        super().__init__('echo_axes', context=context)
        self.blocks: list[PathSetpoint] = []
        self.answer = answer
        self.publishers_by_axis = {
            axis: self.create_publisher(AxisFeedback, f'/{axis}/axis_feedback', DATA_QOS)
            for axis in 'xy'}
        # One subscription per axis, as the real graph has.
        self.create_subscription(PathSetpoint, '/path_setpoint', self._record, DATA_QOS)
        self.create_subscription(PathSetpoint, '/path_setpoint',
                                 lambda message: None, DATA_QOS)

    def _record(self, message: PathSetpoint) -> None:
        self.blocks.append(message)
        for axis, publisher in self.publishers_by_axis.items():
            if self.answer(axis, message.first_seq):
                publisher.publish(AxisFeedback(axis=axis, first_seq=message.first_seq))

    @property
    def samples(self) -> int:
        return sum(len(block.x) for block in self.blocks)


@pytest.fixture
def graph(ros_context):
    """Yield a function that adds nodes to one executor; destroys them all afterwards."""
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = []

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    try:
        yield executor, add
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()


def make_trajectory(ros_context, **parameters) -> TrajectoryNode:
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return TrajectoryNode(context=ros_context, parameter_overrides=overrides)


def assert_contiguous_and_exact(blocks: list[PathSetpoint], trajectory: CircleTrajectory):
    first_seqs = [block.first_seq for block in blocks]
    sizes = [len(block.x) for block in blocks]
    np.testing.assert_array_equal(first_seqs, np.concatenate([[0], np.cumsum(sizes)[:-1]]))
    expected = trajectory.samples(0, sum(sizes))
    for name in ('x', 'y', 'vx', 'vy', 'ax', 'ay'):
        received = np.concatenate([np.asarray(getattr(block, name)) for block in blocks])
        np.testing.assert_array_equal(received, getattr(expected, name))
    last = blocks[-1]
    assert last.header.stamp.sec * 10 ** 9 + last.header.stamp.nanosec \
        == last.first_seq * 1_000_000
    assert last.samples_per_period == trajectory.samples_per_period
    assert last.circle_start_seq == trajectory.circle_start_seq
    assert last.feed == pytest.approx(trajectory.speed * 60.0)


def test_flow_controlled_stream_delivers_every_sample_in_order(ros_context, graph):
    executor, add = graph
    echo = add(EchoAxes(ros_context))
    node = add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=50,
                               radius=2.0, direction='cw'))
    spin_until(executor, lambda: echo.samples >= 2000)
    assert all(len(block.x) == 50 for block in echo.blocks)
    assert echo.blocks[-1].direction == -1
    assert_contiguous_and_exact(echo.blocks, node.trajectory)


def test_real_time_stream_delivers_every_sample_in_order(ros_context, graph):
    executor, add = graph
    echo = add(EchoAxes(ros_context))
    node = add(make_trajectory(ros_context, samples_per_message=5))
    spin_until(executor, lambda: echo.samples >= 300)
    assert_contiguous_and_exact(echo.blocks, node.trajectory)


def test_flow_control_waits_for_the_slowest_axis(ros_context, graph):
    executor, add = graph
    y_answers = {'on': False}
    echo = add(EchoAxes(ros_context, answer=lambda axis, seq: axis == 'x' or y_answers['on']))
    add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10,
                        max_blocks_in_flight=3, flow_control_timeout=3600.0))
    spin_until(executor, lambda: len(echo.blocks) >= 3)
    spin_for(executor, 0.3)
    assert len(echo.blocks) == 3
    y_answers['on'] = True
    echo.publishers_by_axis['y'].publish(AxisFeedback(axis='y', first_seq=20))
    spin_until(executor, lambda: len(echo.blocks) >= 30)
    assert_contiguous_and_exact(echo.blocks, CircleTrajectory())


def test_lost_feedback_does_not_stall_the_stream(ros_context, graph):
    executor, add = graph
    # Only every third block is answered: a later answer also answers the earlier blocks.
    echo = add(EchoAxes(ros_context, answer=lambda axis, seq: seq % 30 == 0))
    add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10,
                        max_blocks_in_flight=4, flow_control_timeout=3600.0))
    spin_until(executor, lambda: len(echo.blocks) >= 60)
    assert_contiguous_and_exact(echo.blocks, CircleTrajectory())


def test_clock_carries_the_time_of_the_newest_sample(ros_context, graph):
    executor, add = graph
    echo = add(EchoAxes(ros_context))
    clocks = []
    listener = add(Node('clock_listener', context=ros_context))
    listener.create_subscription(ClockMsg, '/clock', clocks.append, 10)
    node = add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=50,
                               publish_clock=True))
    spin_until(executor, lambda: len(clocks) >= 10)
    times_ns = np.array([c.clock.sec * 10 ** 9 + c.clock.nanosec for c in clocks])
    assert np.all(np.diff(times_ns) > 0)
    # Each clock is the time of the last sample of a published block: (50 k + 49) ms.
    np.testing.assert_array_equal(times_ns % 50_000_000, 49_000_000)
    assert times_ns[-1] <= (node.next_seq - 1) * 1_000_000
    assert echo.samples > 0


def test_geometry_is_fixed_and_pacing_can_change(ros_context, graph):
    executor, add = graph
    add(EchoAxes(ros_context))
    node = add(make_trajectory(ros_context, samples_per_message=10))
    client_node = add(Node('param_client', context=ros_context))
    client = AsyncParameterClient(client_node, 'trajectory')
    spin_until(executor, lambda: client.services_are_ready())

    def set_parameters(*parameters):
        future = client.set_parameters(list(parameters))
        spin_until(executor, future.done)
        return future.result().results

    (refused,) = set_parameters(Parameter('radius', value=25.0))
    assert not refused.successful and 'fixed' in refused.reason
    assert node.trajectory.radius == 10.0
    (nan,) = set_parameters(Parameter('real_time_factor', value=math.nan))
    assert not nan.successful and nan.reason
    (accepted,) = set_parameters(Parameter('real_time_factor', value=0.0))
    assert accepted.successful
    assert node.get_parameter('real_time_factor').value == 0.0


def test_starts_with_the_table_parameters_file(ros_context, graph):
    executor, add = graph
    with open(TABLE_YAML, encoding='utf-8') as stream:
        expected = yaml.safe_load(stream)['/trajectory']['ros__parameters']
    node = add(TrajectoryNode(context=ros_context,
                              cli_args=['--ros-args', '--params-file', TABLE_YAML]))
    for name, value in expected.items():
        assert node.get_parameter(name).value == value
    assert node.trajectory.radius == expected.get('radius', CircleTrajectory().radius)
