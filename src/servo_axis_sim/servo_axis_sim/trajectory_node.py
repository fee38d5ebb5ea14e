"""
The CNC interpolator and time master of the graph: publishes the circle's path setpoints.

Node ``trajectory`` (class :class:`TrajectoryNode`). Its parameters are the fields of
:class:`servo_axis_sim.trajectory.CircleTrajectory` (the geometry; read only, fixed once the
node runs) and of :class:`PublishingSettings` (pacing; may change while running), plus the
read-only ``axis_nodes`` and ``axis_feedback_topics``. See ``docs/servo_axis_sim_nodes.md``.

Every name is relative (``path_setpoint``, ``x/axis_feedback``; the axis nodes
``x/axis_sim``, ``y/axis_sim``), so a namespace or a remap moves the node. Sample 0 is
published once every axis node listed in ``axis_nodes`` subscribes to ``path_setpoint`` and
every topic in ``axis_feedback_topics`` has a publisher. Pacing:

* ``real_time_factor > 0``: a steady-clock timer publishes every block that is due, where the
  number of samples due is computed from the monotonic time elapsed since an anchor, so the
  stream never drifts and catches up after a late tick.
* ``real_time_factor == 0``: as fast as the axes keep up. A block is published only while fewer
  than ``max_blocks_in_flight`` published blocks are unanswered by the slowest axis (an axis
  answers a block by publishing ``AxisFeedback`` with the same ``first_seq``; a later answer
  also answers every earlier block, so a lost feedback message does not stall the stream).
  After ``flow_control_timeout`` without any answer the next block is published anyway, one
  block per timeout. With ``pace_by_demand`` the stream also stops, once the lead-in and
  circle period 0 are out, at the last sample the evaluator's latched ``sample_demand`` names
  (a block is cut short there): simulated time stands still while nobody needs samples, and
  a tuner that sets gains while it stands still gets windows at sample indices that do not
  depend on any latency.

Only a change of ``real_time_factor``, ``samples_per_message`` or ``hold`` re-anchors the pacing
(at the next sample); the blocks in flight stay counted, so no change puts more than
``max_blocks_in_flight`` blocks in flight. While ``hold`` is true nothing is published (the
axes stand still, e.g. for a drive measurement); the path continues at the next sample after.
"""

from __future__ import annotations

import collections
import time
from builtin_interfaces.msg import Time
from interfaces_msgs.msg import AxisFeedback, PathSetpoint, SampleDemand
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock as ClockMsg

from xy_tune_common.node_runner import spin_node
from servo_axis_sim.node_settings import PublishingSettings
from xy_tune_common.param_spec import field_specs
from xy_tune_common.names import DEMAND_TOPIC
from xy_tune_common.qos import DATA_QOS, DEMAND_QOS, FEEDBACK_QOS, float64_array
from xy_tune_common.params_file import join_name
from xy_tune_common.ros_parameters import (check_parameters, declare_dataclass_parameters,
                                           read_dataclass_parameters)
from servo_axis_sim.trajectory import CircleTrajectory

MIN_TIMER_PERIOD = 1e-3
"""Shortest pacing-timer period [s]; faster rates publish several blocks per tick instead."""

MAX_BLOCKS_PER_TICK = 1000
"""Most blocks published in one callback, so a long stall cannot starve the executor."""

MONITOR_PERIOD = 0.05
"""Period of the timer that starts the run and watches the flow control [s]."""


class TrajectoryNode(Node):
    """Publish the circle's samples on ``path_setpoint`` in order, paced in time or by flow."""

    def __init__(self, **kwargs) -> None:
        """Declare the parameters, publishers and subscriptions; start pacing."""
        super().__init__('trajectory', **kwargs)
        declare_dataclass_parameters(self, CircleTrajectory())
        declare_dataclass_parameters(self, PublishingSettings())
        self.declare_parameter(
            'axis_nodes', ['x/axis_sim', 'y/axis_sim'],
            ParameterDescriptor(
                description='Nodes (the axes, a recorder; relative to this node\'s '
                            'namespace, or absolute) that must subscribe to path_setpoint '
                            'before sample 0 is published (read only)',
                read_only=True))
        self.declare_parameter(
            'axis_feedback_topics', ['x/axis_feedback', 'y/axis_feedback'],
            ParameterDescriptor(
                description='AxisFeedback topics (relative names, remappable) of the axes '
                            'whose answers pace the stream with real_time_factor 0 (read '
                            'only)', read_only=True))
        self._trajectory = CircleTrajectory(
            **read_dataclass_parameters(self, CircleTrajectory))
        self._settings = PublishingSettings(
            **read_dataclass_parameters(self, PublishingSettings))
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self._sample_period_ns = round(self._trajectory.sample_period * 1e9)
        self._message = self._message_template()
        self._publisher = self.create_publisher(PathSetpoint, 'path_setpoint', DATA_QOS)
        # /clock is absolute by ROS convention (use_sim_time subscribes to it).
        self._clock_publisher = self.create_publisher(ClockMsg, '/clock', 10)
        self._axis_nodes = {join_name(self.get_namespace(), name)
                            for name in self.get_parameter('axis_nodes').value}
        self._feedback_topics = list(self.get_parameter('axis_feedback_topics').value)
        self._feedback_subscriptions: list[Subscription] = []
        if self._settings.real_time_factor == 0.0:
            self._subscribe_to_feedback()
        self._demand = -1
        self._demand_received = False
        self._demand_subscription = self.create_subscription(
            SampleDemand, DEMAND_TOPIC, self._on_demand, DEMAND_QOS)

        self._next_seq = 0
        self._started = False
        # Flow control: first_seq of published blocks not answered by every axis, and the
        # newest first_seq each axis answered.
        self._unanswered: collections.deque[int] = collections.deque()
        self._answered = [-1] * len(self._feedback_topics)
        self._last_progress_ns = 0
        self._anchor_ns = 0
        self._anchor_seq = 0
        self._pacing_timer = None
        self._monitor_timer = self.create_timer(MONITOR_PERIOD, self._on_monitor,
                                                clock=self._steady_clock)
        self.get_logger().info(
            f'circle R={self._trajectory.radius} mm at ({self._trajectory.center_x}, '
            f'{self._trajectory.center_y}) mm, {self._trajectory.speed:.6g} mm/s '
            f'{self._trajectory.direction}, {self._trajectory.samples_per_period} samples per '
            f'period, lead-in {self._trajectory.circle_start_seq} samples')

    @property
    def trajectory(self) -> CircleTrajectory:
        """The circle being published."""
        return self._trajectory

    @property
    def next_seq(self) -> int:
        """Index of the next sample to publish (= samples published so far)."""
        return self._next_seq

    @property
    def answered(self) -> tuple[int, ...]:
        """Per axis feedback topic, the newest block (its ``first_seq``) answered; -1: none."""
        return tuple(self._answered)

    def _message_template(self) -> PathSetpoint:
        # The geometry is the same in every block; only the per-block fields change.
        trajectory = self._trajectory
        message = PathSetpoint()
        message.header.frame_id = 'table'
        message.sample_period = trajectory.sample_period
        message.center_x = trajectory.center_x
        message.center_y = trajectory.center_y
        message.radius = trajectory.radius
        message.feed = trajectory.speed * 60.0
        message.direction = trajectory.direction_sign
        message.circle_start_seq = trajectory.circle_start_seq
        message.samples_per_period = trajectory.samples_per_period
        return message

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        # The geometry needs no check here: its parameters are read only.
        return check_parameters(parameters, PublishingSettings, self._settings)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        if not any(parameter.name in field_specs(PublishingSettings)
                   for parameter in parameters):
            return
        previous = self._settings
        self._settings = PublishingSettings(
            **read_dataclass_parameters(self, PublishingSettings))
        if not self._started:
            return
        if (self._settings.real_time_factor, self._settings.samples_per_message,
                self._settings.hold) \
                != (previous.real_time_factor, previous.samples_per_message, previous.hold):
            self._start_pacing()
        elif self._settings.real_time_factor == 0.0:
            # A larger max_blocks_in_flight has room now; the other settings need nothing.
            self._publish_within_flow_window()

    def _on_monitor(self) -> None:
        if not self._started:
            if not self.consumers_ready():
                return
            self._started = True
            self._start_pacing()
            return
        if self._settings.real_time_factor == 0.0 and self._unanswered \
                and not self._settings.hold:
            waited = (self._now_ns() - self._last_progress_ns) * 1e-9
            if waited > self._settings.flow_control_timeout:
                self._publish_after_timeout(waited)

    def _publish_after_timeout(self, waited: float) -> None:
        self.get_logger().warning(
            f'no axis feedback for {waited:.1f} s with {len(self._unanswered)} blocks '
            f'unanswered; publishing the next block anyway', throttle_duration_sec=5.0)
        # The unanswered blocks are given up on. The timeout starts again, so an axis that
        # never answers gets one block per timeout, not a window per monitor tick.
        self._unanswered.clear()
        self._last_progress_ns = self._now_ns()
        self._publish_flow_block()
        self._publish_clock()

    def consumers_ready(self) -> bool:
        """Return whether every axis node is connected both ways (sample 0 may go out)."""
        # Sample 0 waits until every axis is connected both ways: a block published before an
        # axis subscribed would be lost to it (and, with flow control, never answered). The
        # axes are named: other nodes (the evaluator, a bag recorder) subscribe too. The
        # matched count is the DDS-level match, which the graph listing can run ahead of: it
        # must cover every subscription listed, not just as many as there are axes.
        # Graph queries take resolved names: rclpy does not remap the name given to
        # count_publishers or get_subscriptions_info_by_topic.
        listed = self.get_subscriptions_info_by_topic(self._publisher.topic_name)
        subscribers = {join_name(info.node_namespace, info.node_name) for info in listed}
        required = set(self._axis_nodes)
        if self._settings.pace_by_demand and self._settings.real_time_factor == 0.0:
            # A stream paced by demand stops after period 0: the evaluator must have all of
            # it. Its first demand says its inputs are connected; it must subscribe here too.
            if not self._demand_received:
                return False
            demanders = {join_name(info.node_namespace, info.node_name) for info in
                         self.get_publishers_info_by_topic(
                             self._demand_subscription.topic_name)}
            required |= demanders
        return (required <= subscribers
                and self._publisher.get_subscription_count() >= len(listed)
                and all(self.count_publishers(self.resolve_topic_name(topic)) > 0
                        for topic in self._feedback_topics))

    def _start_pacing(self) -> None:
        if self._pacing_timer is not None:
            self.destroy_timer(self._pacing_timer)
            self._pacing_timer = None
        self._anchor_ns = self._now_ns()
        self._anchor_seq = self._next_seq
        self._last_progress_ns = self._anchor_ns
        if self._settings.hold:
            return
        rtf = self._settings.real_time_factor
        if rtf == 0.0:
            self._subscribe_to_feedback()
            # The blocks in flight stay counted; those the axes answered while the stream was
            # paced in time (the list is not trimmed then) are dropped first.
            self._drop_answered()
            self._publish_within_flow_window()
            return
        block_time = self._settings.samples_per_message * self._trajectory.sample_period / rtf
        self._pacing_timer = self.create_timer(max(block_time, MIN_TIMER_PERIOD),
                                               self._on_pacing_timer, clock=self._steady_clock)

    def _now_ns(self) -> int:
        return time.monotonic_ns()

    def _on_pacing_timer(self) -> None:
        elapsed_ns = self._now_ns() - self._anchor_ns
        simulated_ns = elapsed_ns * self._settings.real_time_factor
        due_seq = self._anchor_seq + int(simulated_ns // self._sample_period_ns) + 1
        block_size = self._settings.samples_per_message
        blocks = min((due_seq - self._next_seq) // block_size, MAX_BLOCKS_PER_TICK)
        for _ in range(blocks):
            self._publish_block(block_size)
        if blocks > 0:
            self._publish_clock()

    def _subscribe_to_feedback(self) -> None:
        """Subscribe to the axes' feedback once flow control first needs it."""
        # Paced in time, the feedback is not needed: taking 2 kHz of AxisFeedback only to drop
        # it cost the trajectory more CPU than publishing its own stream.
        if self._feedback_subscriptions:
            return
        self._feedback_subscriptions = [
            self.create_subscription(AxisFeedback, topic,
                                     lambda msg, index=index: self._on_feedback(index, msg),
                                     FEEDBACK_QOS)
            for index, topic in enumerate(self._feedback_topics)]

    def _on_feedback(self, axis_index: int, message: AxisFeedback) -> None:
        self._answered[axis_index] = max(self._answered[axis_index], message.first_seq)
        if self._settings.real_time_factor != 0.0 or not self._started:
            return
        if self._drop_answered():
            self._last_progress_ns = self._now_ns()
            self._publish_within_flow_window()

    def _on_demand(self, message: SampleDemand) -> None:
        raised = message.last_seq > self._demand
        self._demand = message.last_seq
        self._demand_received = True
        if raised and self._started and self._settings.real_time_factor == 0.0:
            # The flow-control timeout counts from here: standing still was no silence.
            self._last_progress_ns = self._now_ns()
            self._publish_within_flow_window()

    def _flow_block_size(self) -> int:
        """Return the size of the next flow-controlled block: 0 while the demand holds it back."""
        size = self._settings.samples_per_message
        if not self._settings.pace_by_demand:
            return size
        trajectory = self._trajectory
        last = max(self._demand,
                   trajectory.circle_start_seq + trajectory.samples_per_period - 1)
        return max(0, min(size, last - self._next_seq + 1))

    def _drop_answered(self) -> bool:
        """Drop the blocks the slowest axis answered from the in-flight list; True if any."""
        slowest = min(self._answered)
        dropped = False
        while self._unanswered and self._unanswered[0] <= slowest:
            self._unanswered.popleft()
            dropped = True
        return dropped

    def _publish_within_flow_window(self) -> None:
        if self._settings.hold:
            return
        room = self._settings.max_blocks_in_flight - len(self._unanswered)
        published = 0
        while published < min(room, MAX_BLOCKS_PER_TICK) and self._publish_flow_block():
            published += 1
        if published:
            self._publish_clock()

    def _publish_flow_block(self) -> bool:
        """Publish the next flow-controlled block; False when the demand holds it back."""
        size = self._flow_block_size()
        if size == 0:
            return False
        self._unanswered.append(self._next_seq)
        self._publish_block(size)
        return True

    def _publish_block(self, count: int) -> None:
        first_seq = self._next_seq
        block = self._trajectory.samples(first_seq, count)
        message = self._message
        message.header.stamp = self._stamp(first_seq)
        message.first_seq = first_seq
        message.period_index = block.period_index
        message.phase = block.phase
        message.x = float64_array(block.x)
        message.y = float64_array(block.y)
        message.vx = float64_array(block.vx)
        message.vy = float64_array(block.vy)
        message.ax = float64_array(block.ax)
        message.ay = float64_array(block.ay)
        self._publisher.publish(message)
        self._next_seq = first_seq + count

    def _publish_clock(self) -> None:
        if self._settings.publish_clock and self._next_seq > 0:
            self._clock_publisher.publish(ClockMsg(clock=self._stamp(self._next_seq - 1)))

    def _stamp(self, seq: int) -> Time:
        nanoseconds = seq * self._sample_period_ns
        return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def main(args: list[str] | None = None) -> None:
    """Run the trajectory node until shutdown."""
    spin_node(TrajectoryNode, args)
