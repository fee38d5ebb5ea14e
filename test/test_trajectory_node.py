"""In-process tests of the trajectory node, paced by stand-in axes that echo each block."""

import math
import os
import time
from collections.abc import Callable

import numpy as np
import pytest
import yaml
from interfaces_msgs.msg import AxisFeedback, PathSetpoint, SampleDemand
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock as ClockMsg

from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim.trajectory_node import TrajectoryNode
from xy_tune_common.qos import DATA_QOS, DEMAND_QOS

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


def spin_until_delivered(executor: SingleThreadedExecutor, node: TrajectoryNode,
                         echo: 'EchoAxes', also: Callable[[], bool] = lambda: True) -> None:
    """
    Spin until X has received every sample ``node`` published (and ``also()`` holds).

    The proof that a block the node must not publish was not: the node publishes in order on
    one reliable topic, so once its newest block has arrived every earlier one has too.
    """
    spin_until(executor, lambda: also() and echo.samples == node.next_seq)


class EchoAxis(Node):
    """Stand-in for one axis node, named as the real one: records and answers chosen blocks."""

    def __init__(self, context, axis: str, answer: Callable[[str, int], bool]):
        super().__init__('axis_sim', namespace=f'/{axis}', context=context)
        self.axis = axis
        self.answer = answer
        self.blocks: list[PathSetpoint] = []
        self.create_subscription(PathSetpoint, '/path_setpoint', self._record, DATA_QOS)
        self.publisher = self.create_publisher(AxisFeedback, 'axis_feedback', DATA_QOS)

    def _record(self, message: PathSetpoint) -> None:
        self.blocks.append(message)
        if self.answer(self.axis, message.first_seq):
            self.publisher.publish(AxisFeedback(axis=self.axis, first_seq=message.first_seq))


class EchoAxes:
    """Stand-ins for both axis nodes, added to the test's graph; ``blocks`` are those X got."""

    def __init__(self, context, add: Callable[[Node], Node],
                 answer: Callable[[str, int], bool] = lambda axis, seq: True):
        self.axes = {axis: add(EchoAxis(context, axis, answer)) for axis in 'xy'}
        self.publishers_by_axis = {axis: node.publisher for axis, node in self.axes.items()}

    @property
    def blocks(self) -> list[PathSetpoint]:
        return self.axes['x'].blocks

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
    echo = EchoAxes(ros_context, add)
    node = add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=50,
                               radius=2.0, direction='cw'))
    spin_until(executor, lambda: echo.samples >= 2000)
    assert all(len(block.x) == 50 for block in echo.blocks)
    assert echo.blocks[-1].direction == -1
    assert_contiguous_and_exact(echo.blocks, node.trajectory)


def test_real_time_stream_delivers_every_sample_in_order(ros_context, graph):
    executor, add = graph
    echo = EchoAxes(ros_context, add)
    node = add(make_trajectory(ros_context, samples_per_message=5))
    spin_until(executor, lambda: echo.samples >= 300)
    assert_contiguous_and_exact(echo.blocks, node.trajectory)


def test_flow_control_waits_for_the_slowest_axis(ros_context, graph):
    executor, add = graph
    y_answers = {'on': False}
    echo = EchoAxes(ros_context, add,
                    answer=lambda axis, seq: axis == 'x' or y_answers['on'])
    node = add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10,
                               max_blocks_in_flight=3, flow_control_timeout=3600.0))
    spin_until(executor, lambda: len(echo.blocks) >= 3)
    # The node has taken X's answers to all three blocks: a stream paced by the fastest axis
    # would have published more by now.
    spin_until(executor, lambda: node.answered[0] == 20)
    # Delivered (or, when the stream wrongly goes on, a fourth block: fail now, not at the
    # spin limit).
    spin_until(executor, lambda: echo.samples == node.next_seq or len(echo.blocks) > 3)
    assert len(echo.blocks) == 3
    # Y answers the first block: there is room for exactly one more.
    echo.publishers_by_axis['y'].publish(AxisFeedback(axis='y', first_seq=0))
    spin_until_delivered(executor, node, echo, also=lambda: node.answered[1] == 0)
    assert [block.first_seq for block in echo.blocks] == [0, 10, 20, 30]
    y_answers['on'] = True
    echo.publishers_by_axis['y'].publish(AxisFeedback(axis='y', first_seq=20))
    spin_until(executor, lambda: len(echo.blocks) >= 30)
    assert_contiguous_and_exact(echo.blocks, CircleTrajectory())


def test_lost_feedback_does_not_stall_the_stream(ros_context, graph):
    executor, add = graph
    # Only every third block is answered: a later answer also answers the earlier blocks.
    echo = EchoAxes(ros_context, add, answer=lambda axis, seq: seq % 30 == 0)
    add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10,
                        max_blocks_in_flight=4, flow_control_timeout=3600.0))
    spin_until(executor, lambda: len(echo.blocks) >= 60)
    assert_contiguous_and_exact(echo.blocks, CircleTrajectory())


def test_start_waits_for_every_axis_node_not_just_any_subscriber(ros_context, graph):
    executor, add = graph
    x_axis = add(EchoAxis(ros_context, 'x', lambda axis, seq: True))
    # A bag recorder subscribes to /path_setpoint too, and some node publishes Y feedback.
    recorded = []
    other = add(Node('bag_recorder', context=ros_context))
    other.create_subscription(PathSetpoint, '/path_setpoint', recorded.append, DATA_QOS)
    other.create_publisher(AxisFeedback, '/y/axis_feedback', DATA_QOS)
    node = make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10)
    # Each monitor tick asks whether to start: record what it answered, and whether the node
    # could see the recorder's subscription and the Y feedback publisher at the time.
    checks = []
    consumers_ready = node.consumers_ready

    def checked():
        ready = consumers_ready()
        checks.append((ready, node.count_subscribers('/path_setpoint') >= 2
                       and node.count_publishers('/y/axis_feedback') >= 1))
        return ready
    node.consumers_ready = checked
    add(node)
    # Three decisions with the impostors in sight: the node had its chances to start.
    spin_until(executor, lambda: sum(seen for _, seen in checks) >= 3
               or any(ready for ready, _ in checks))
    assert not any(ready for ready, _ in checks)
    assert node.next_seq == 0 and not recorded
    y_axis = add(EchoAxis(ros_context, 'y', lambda axis, seq: True))
    spin_until(executor, lambda: len(y_axis.blocks) >= 3)
    assert x_axis.blocks[0].first_seq == y_axis.blocks[0].first_seq == 0


def test_flow_control_timeout_publishes_one_block_per_timeout(ros_context, graph,
                                                              monkeypatch):
    executor, add = graph
    echo = EchoAxes(ros_context, add, answer=lambda axis, seq: False)
    node = make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10,
                           max_blocks_in_flight=4, flow_control_timeout=2.0)
    # The node's monotonic time is the test's: no wait depends on the machine's speed. Each
    # monitor tick with blocks in flight reads it, so the reads count the node's checks.
    now_ns = [0]
    reads = []

    def now():
        reads.append(now_ns[0])
        return now_ns[0]
    monkeypatch.setattr(node, '_now_ns', now)
    add(node)

    def after_three_more_checks():
        # Three more looks at the clock, and all the node published has arrived.
        seen = len(reads)
        spin_until_delivered(executor, node, echo, also=lambda: len(reads) >= seen + 3)

    spin_until(executor, lambda: len(echo.blocks) >= 4)
    for forced in range(1, 4):
        after_three_more_checks()  # all before the timeout
        assert len(echo.blocks) == 3 + forced
        now_ns[0] += 2_100_000_000
        spin_until(executor, lambda: len(echo.blocks) >= 4 + forced)
    after_three_more_checks()
    assert len(echo.blocks) == 7
    assert_contiguous_and_exact(echo.blocks, CircleTrajectory())


def test_publishing_changes_keep_the_blocks_in_flight(ros_context, graph):
    executor, add = graph
    echo = EchoAxes(ros_context, add, answer=lambda axis, seq: False)
    node = add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=10,
                               max_blocks_in_flight=4, flow_control_timeout=3600.0))
    client = AsyncParameterClient(add(Node('param_client', context=ros_context)), 'trajectory')
    spin_until(executor, lambda: client.services_are_ready() and len(echo.blocks) >= 4)

    def set_parameters(*parameters):
        future = client.set_parameters(list(parameters))
        spin_until(executor, future.done)
        assert all(result.successful for result in future.result().results)
        # The node applies a change (and publishes what it allows) before it answers the set:
        # once all it published has arrived, nothing more will.
        spin_until_delivered(executor, node, echo)

    set_parameters(Parameter('publish_clock', value=True),
                   Parameter('flow_control_timeout', value=1000.0))
    assert len(echo.blocks) == 4
    # A new block size re-anchors the pacing; the four blocks are still in flight.
    set_parameters(Parameter('samples_per_message', value=20))
    assert len(echo.blocks) == 4
    set_parameters(Parameter('max_blocks_in_flight', value=6))
    assert [len(block.x) for block in echo.blocks] == [10] * 4 + [20] * 2
    assert_contiguous_and_exact(echo.blocks, CircleTrajectory())


def test_clock_carries_the_time_of_the_newest_sample(ros_context, graph):
    executor, add = graph
    echo = EchoAxes(ros_context, add)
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
    EchoAxes(ros_context, add)
    node = add(make_trajectory(ros_context, samples_per_message=10))
    client_node = add(Node('param_client', context=ros_context))
    client = AsyncParameterClient(client_node, 'trajectory')
    spin_until(executor, lambda: client.services_are_ready())

    def set_parameters(*parameters):
        future = client.set_parameters(list(parameters))
        spin_until(executor, future.done)
        return future.result().results

    (refused,) = set_parameters(Parameter('radius', value=25.0))
    assert not refused.successful and 'read-only' in refused.reason
    assert node.trajectory.radius == 10.0
    (nan,) = set_parameters(Parameter('real_time_factor', value=math.nan))
    assert not nan.successful and nan.reason
    # An integer for a double parameter is that double (`ros2 param set ... 0` sends one).
    (accepted,) = set_parameters(Parameter('real_time_factor', value=0))
    assert accepted.successful
    assert node.get_parameter('real_time_factor').type_ == Parameter.Type.DOUBLE
    assert node.get_parameter('real_time_factor').value == 0.0
    (out_of_range,) = set_parameters(Parameter('flow_control_timeout', value=0))
    assert not out_of_range.successful and 'flow_control_timeout' in out_of_range.reason


def test_geometry_parameters_are_read_only(ros_context, graph):
    _, add = graph
    node = add(make_trajectory(ros_context))
    for name in ('radius', 'center_x', 'center_y', 'feed', 'direction', 'sample_period',
                 'lead_in_time'):
        assert node.describe_parameter(name).read_only, name
    assert not node.describe_parameter('real_time_factor').read_only


def test_integer_overrides_of_double_parameters_are_accepted_at_start_up(ros_context, graph):
    _, add = graph
    node = add(TrajectoryNode(context=ros_context, cli_args=[
        '--ros-args', '-p', 'real_time_factor:=0', '-p', 'radius:=5'],
        parameter_overrides=[Parameter('center_x', value=3)]))
    for name, value in (('real_time_factor', 0.0), ('radius', 5.0), ('center_x', 3.0)):
        parameter = node.get_parameter(name)
        assert parameter.type_ == Parameter.Type.DOUBLE and parameter.value == value, name
    assert node.trajectory.radius == 5.0 and node.trajectory.center_x == 3.0


def test_starts_with_the_table_parameters_file(ros_context, graph):
    executor, add = graph
    with open(TABLE_YAML, encoding='utf-8') as stream:
        expected = yaml.safe_load(stream)['/**/trajectory']['ros__parameters']
    node = add(TrajectoryNode(context=ros_context,
                              cli_args=['--ros-args', '--params-file', TABLE_YAML]))
    for name, value in expected.items():
        assert node.get_parameter(name).value == value
    assert node.trajectory.radius == expected.get('radius', CircleTrajectory().radius)


# 10 x real time, not more: a faster stream overflows the echo's queue on a loaded machine.
@pytest.mark.parametrize('real_time_factor', [0.0, 10.0])
def test_hold_stops_the_stream_and_the_path_continues_after_it(
        ros_context, graph, real_time_factor):
    executor, add = graph
    echo = EchoAxes(ros_context, add)
    node = add(make_trajectory(ros_context, real_time_factor=real_time_factor,
                               samples_per_message=10))
    client = AsyncParameterClient(add(Node('param_client', context=ros_context)), 'trajectory')
    spin_until(executor, lambda: client.services_are_ready() and len(echo.blocks) >= 4)

    def set_hold(value):
        future = client.set_parameters([Parameter('hold', value=value)])
        spin_until(executor, future.done)
        assert future.result().results[0].successful

    set_hold(True)
    spin_until_delivered(executor, node, echo)
    held_at = node.next_seq
    # Every block is answered at once (flow control), or 100 samples are due every 10 ms
    # (10 x real time): without the hold the callbacks would publish more.
    for _ in range(200):
        executor.spin_once(timeout_sec=0.001)
    assert node.next_seq == held_at and echo.samples == held_at
    set_hold(False)
    spin_until(executor, lambda: echo.samples >= held_at + 100)
    assert_contiguous_and_exact(echo.blocks, node.trajectory)


class Demander(Node):
    """Stand-in for the evaluator: subscribes to the setpoints, publishes a sample demand."""

    def __init__(self, context):
        super().__init__('contour_evaluator', context=context)
        self.create_subscription(PathSetpoint, '/path_setpoint', lambda message: None, DATA_QOS)
        self.publisher = self.create_publisher(SampleDemand, 'sample_demand', DEMAND_QOS)

    def demand(self, last_seq: int) -> None:
        self.publisher.publish(SampleDemand(last_seq=last_seq))


def test_a_stream_paced_by_demand_waits_for_the_evaluator_and_stops_on_each_demand(
        ros_context, graph):
    executor, add = graph
    echo = EchoAxes(ros_context, add)
    node = add(make_trajectory(ros_context, real_time_factor=0.0, samples_per_message=100,
                               pace_by_demand=True))
    demander = add(Demander(ros_context))
    trajectory = node.trajectory
    period_0_end = trajectory.circle_start_seq + trajectory.samples_per_period - 1

    def spin_idle():
        # Every block is answered at once: without the demand the stream would go on.
        for _ in range(200):
            executor.spin_once(timeout_sec=0.001)

    # Axes and evaluator connected, but no demand yet: the evaluator is not known to be ready.
    spin_until(executor, lambda: node.count_subscribers('/path_setpoint') == 3
               and node.count_publishers('/sample_demand') == 1)
    spin_idle()
    assert not node.consumers_ready() and node.next_seq == 0
    # The first demand (none) starts the run: the lead-in and period 0 go out, then it stops.
    demander.demand(-1)
    spin_until(executor, lambda: node.next_seq > period_0_end)
    spin_until_delivered(executor, node, echo)
    spin_idle()
    assert node.next_seq == period_0_end + 1 and echo.samples == node.next_seq
    # A demand ends the stream on its sample: the last block is cut short there.
    demander.demand(period_0_end + 150)
    spin_until(executor, lambda: echo.samples == period_0_end + 151)
    spin_idle()
    assert node.next_seq == period_0_end + 151
    assert len(echo.blocks[-1].x) == 50
    # A lower demand publishes nothing; a higher one continues at the next sample.
    demander.demand(period_0_end)
    spin_idle()
    assert node.next_seq == period_0_end + 151
    demander.demand(period_0_end + 400)
    spin_until(executor, lambda: echo.samples == period_0_end + 401)
    assert_contiguous_and_exact(echo.blocks, trajectory)
