"""
The evaluator of the graph: tracking and contour error of every circle period.

Node ``contour_evaluator`` (class :class:`ContourEvaluatorNode`). It feeds every
``PathSetpoint`` block and both axes' ``AxisFeedback`` blocks into a
:class:`contour_eval.window_assembler.WindowAssembler`, which aligns the samples by index, and
publishes a ``ContourResult`` for every window the assembler completes: one per circle period
(``window_id`` 0, unless ``publish_periodic`` is false) and one per window requested by a goal
of the ``~/evaluate_window`` action (``EvaluateWindow``), which ends with that window's
evaluation and a status (ok, tripped, samples missing, gains mismatch, timeout, refused). It
publishes, latched on ``sample_demand``, the highest sample index its requested windows still
need (``WindowAssembler.sample_demand``): a trajectory with ``pace_by_demand`` stops there, so
in fast mode simulated time stands still between the windows. The circle geometry comes from
the setpoint messages themselves, so the node has no geometry parameter that could disagree
with the trajectory.
Its parameters (all read-only) are the fields of
:class:`contour_eval.window_assembler.AssemblerConfig` and of :class:`EvaluatorSettings`. Its
names are relative (``path_setpoint``, ``x/axis_feedback``, ``y/axis_feedback``,
``contour_result``, ``sample_demand``, ``~/evaluate_window``): it runs in the table's
namespace, and a remap moves any of them.
See ``docs/contour_eval.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from builtin_interfaces.msg import Time
from interfaces_msgs.action import EvaluateWindow
from interfaces_msgs.msg import (AxisFeedback, AxisGains, ContourResult, PathSetpoint,
                                 SampleDemand)
from rclpy.action import ActionServer, CancelResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from contour_eval.window_assembler import (AssemblerConfig, CircleGeometry, GainTriple,
                                           RequestRefused, WindowAssembler, WindowResult)
from xy_tune_common.diagnostics import (ERROR, OK, WARN, DiagnosticsPublisher, LastingProblem,
                                        NodeStatus)
from xy_tune_common.node_runner import spin_node
from xy_tune_common.names import AXIS_NODES, DEMAND_TOPIC, SETPOINT_TOPIC
from xy_tune_common.param_spec import from_mapping, spec
from xy_tune_common.ros_parameters import (declare_dataclass_parameters, read_dataclass_parameters)
from xy_tune_common.qos import DATA_QOS, DEMAND_QOS


@dataclass(frozen=True)
class EvaluatorSettings:
    """Node-level settings of the evaluator; the field names are read-only ROS parameters."""

    feedback_reliability: str = field(default='reliable', metadata=spec(
        'Reliability QoS of the feedback subscriptions: reliable, or best_effort to receive '
        'axes that publish best effort (a reliable subscription does not match them)', '',
        choices=('reliable', 'best_effort'), read_only=True))


def gain_triple(gains: AxisGains) -> GainTriple:
    """Return an ``AxisGains`` message as ``(kpp, kvp, kvi)``."""
    return (gains.kpp, gains.kvp, gains.kvi)


def gains_message(gains: GainTriple) -> AxisGains:
    """Return ``(kpp, kvp, kvi)`` as an ``AxisGains`` message."""
    return AxisGains(kpp=gains[0], kvp=gains[1], kvi=gains[2])


WINDOW_GOAL_POLL_PERIOD = 0.1
"""How often the goals in progress are looked at for a cancel, their timeout and feedback [s]
(wall-clock: simulated time may stand still)."""
FEEDBACK_REPEAT_S = 1.0
"""A goal in progress gets feedback at its first poll and then at least this often, changed or
not [s]: a client whose answer to the goal was lost (Fast DDS can lose a service's first reply)
takes feedback for the goal as its acceptance (ipso_tuner's ``GraphObjective.send_goal``), and
a single feedback message could be lost in the same race."""

STATUS_CODES = {'ok': EvaluateWindow.Result.STATUS_OK,
                'tripped': EvaluateWindow.Result.STATUS_TRIPPED,
                'samples_missing': EvaluateWindow.Result.STATUS_SAMPLES_MISSING,
                'gains_mismatch': EvaluateWindow.Result.STATUS_GAINS_MISMATCH}
"""A window's status (``WindowResult.status``) as the action result's status code."""

STREAM_GRACE_S = 5.0
"""Time an input stream may be missing before the evaluator says so [s]."""

DEMAND_STALL_S = 2.0
"""Wall-clock time without any block while samples are demanded and the setpoints reached the
demand, after which the demand grows so that samples lost at the end of a window can be
declared lost [s]."""


@dataclass
class _WindowGoal:
    """An ``EvaluateWindow`` goal in progress: its window, when it times out, its outcome."""

    handle: ServerGoalHandle
    window_id: int
    deadline: float  # time.monotonic() [s]; inf: none
    done: Future = field(default_factory=Future)
    last_feedback: tuple[int | None, int] | None = None  # None: none sent yet
    last_feedback_time: float = -math.inf  # time.monotonic() [s]


def result_message(result: WindowResult) -> ContourResult:
    """Return a window's evaluation as a ``ContourResult`` message."""
    nanoseconds = round(result.last_sample_time * 1e9)
    message = ContourResult(
        window_id=result.window_id, period_index=result.period_index,
        first_seq=result.first_seq, last_seq=result.last_seq,
        sample_count=result.sample_count, valid=result.valid, reason=result.reason,
        gains_x=gains_message(result.gains_x), gains_y=gains_message(result.gains_y),
        gains_constant=result.gains_constant,
        **{name: float(value) for name, value in result.metrics.as_dict().items()},
        table_fitness=float(result.table_metrics.fitness),
        table_contour_error_max=float(result.table_metrics.contour_error_max),
        table_contour_error_rms=float(result.table_metrics.contour_error_rms))
    message.header.stamp = Time(sec=nanoseconds // 1_000_000_000,
                                nanosec=nanoseconds % 1_000_000_000)
    message.header.frame_id = 'table'
    return message


class ContourEvaluatorNode(Node):
    """Evaluate circle periods and requested windows from setpoints and axis feedback."""

    def __init__(self, **kwargs) -> None:
        """Declare the parameters, the subscriptions, the publisher and the service."""
        super().__init__('contour_evaluator', **kwargs)
        declare_dataclass_parameters(self, AssemblerConfig())
        declare_dataclass_parameters(self, EvaluatorSettings())
        config = from_mapping(AssemblerConfig, read_dataclass_parameters(self, AssemblerConfig))
        settings = from_mapping(EvaluatorSettings,
                                read_dataclass_parameters(self, EvaluatorSettings))
        self._assembler = WindowAssembler(config)
        self._publisher = self.create_publisher(ContourResult, 'contour_result', DATA_QOS)
        self._demand_publisher = self.create_publisher(SampleDemand, DEMAND_TOPIC, DEMAND_QOS)
        self._demand: int | None = None
        self._inputs_connected = False
        self._blocks_received = 0
        self._stall_watch = (0, time.monotonic())  # (blocks received, since when)
        feedback_qos = QoSProfile(
            history=DATA_QOS.history, depth=DATA_QOS.depth,
            reliability=(ReliabilityPolicy.RELIABLE
                         if settings.feedback_reliability == 'reliable'
                         else ReliabilityPolicy.BEST_EFFORT))
        self._subscriptions = [
            self.create_subscription(PathSetpoint, SETPOINT_TOPIC, self._on_setpoint, DATA_QOS),
            *(self.create_subscription(
                AxisFeedback, f'{axis}/axis_feedback',
                lambda message, axis=axis: self._on_feedback(axis, message), feedback_qos)
              for axis in AXIS_NODES)
        ]
        self._goals: dict[int, _WindowGoal] = {}
        self._action_server = ActionServer(
            self, EvaluateWindow, '~/evaluate_window', execute_callback=self._evaluate_window,
            cancel_callback=lambda _: CancelResponse.ACCEPT)
        self._goal_timer = self.create_timer(
            WINDOW_GOAL_POLL_PERIOD, self._on_goal_timer,
            clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._windows = {'valid': 0, 'invalid': 0}
        self._invalid_requested = 0
        self._invalid_since_report = 0
        self._last_invalid_reason = ''
        # When each stream last delivered a block, and since when each has had no publisher.
        self._last_block: dict[str, float | None] = {'setpoint': None, 'x': None, 'y': None}
        self._first_setpoint_at: float | None = None
        self._unconnected = LastingProblem(self.get_logger())
        self._silent = LastingProblem(self.get_logger())
        self._diagnostics = DiagnosticsPublisher(self, 'contour evaluator', self._status)

    def _status(self) -> NodeStatus:
        """Return the windows evaluated and invalid (with the last reason), for /diagnostics."""
        values = {'valid_windows': self._windows['valid'],
                  'invalid_windows': self._windows['invalid'],
                  'invalid_requested_windows': self._invalid_requested,
                  'last_invalid_reason': self._last_invalid_reason,
                  'pending_windows': self._assembler.pending_windows,
                  'pending_requests': self._assembler.pending_requests}
        trouble = self._stream_health(time.monotonic())
        if trouble:
            return NodeStatus(ERROR, trouble, values)
        invalid, self._invalid_since_report = self._invalid_since_report, 0
        if invalid:
            return NodeStatus(WARN, f'{invalid} requested window(s) invalid: '
                                    f'{self._last_invalid_reason}', values)
        return NodeStatus(OK, 'evaluating' if self._assembler.geometry else
                          'waiting for the circle', values)

    def _stream_health(self, now: float) -> str:
        """
        Say which input stream is missing for more than :data:`STREAM_GRACE_S`, or return ''.

        A stream without a publisher, or an axis's feedback silent while setpoints arrive
        (the axis does not get them: a node-by-node start without its setpoint remap). Said
        as an ERROR on ``/diagnostics`` and once in a WARN line, with the resolved topic.
        """
        unconnected = next((f'no publisher on {subscription.topic_name} for more than '
                            f'{STREAM_GRACE_S:g} s' for subscription in self._subscriptions
                            if subscription.get_publisher_count() == 0), '')
        trouble = self._unconnected.report(now, unconnected, STREAM_GRACE_S)
        silent = ''
        setpoints = self._last_block['setpoint']
        if not trouble and setpoints is not None and now - setpoints < STREAM_GRACE_S:
            for axis, subscription in zip(AXIS_NODES, self._subscriptions[1:]):
                # Silent since its last block, or since the setpoints began.
                last = self._last_block[axis] or self._first_setpoint_at
                if setpoints - last >= STREAM_GRACE_S:
                    silent = (f'setpoints arrive, but nothing on {subscription.topic_name} '
                              f'for more than {STREAM_GRACE_S:g} s: does the {axis} axis get '
                              f'them (its -r path_setpoint:=<table>/path_setpoint remap)?')
                    break
        # Timed by the blocks' arrival above: said at once, logged once.
        return trouble or self._silent.report(now, silent, 0.0)

    @property
    def assembler(self) -> WindowAssembler:
        """The window assembler the node feeds."""
        return self._assembler

    def _on_setpoint(self, message: PathSetpoint) -> None:
        try:
            geometry = CircleGeometry(
                center_x=message.center_x, center_y=message.center_y, radius=message.radius,
                sample_period=message.sample_period, circle_start_seq=message.circle_start_seq,
                samples_per_period=message.samples_per_period)
            if self._assembler.geometry not in (None, geometry):
                self.get_logger().warning(
                    f'the circle geometry changed to {geometry}: every pending window is '
                    'reported invalid')
            first = self._assembler.geometry is None
            self._blocks_received += 1
            self._last_block['setpoint'] = time.monotonic()
            if self._first_setpoint_at is None:
                self._first_setpoint_at = self._last_block['setpoint']
            results = self._assembler.add_setpoint(
                message.first_seq, np.asarray(message.x), np.asarray(message.y), geometry)
            if first:
                self._diagnostics.publish()
        except ValueError as error:
            self.get_logger().error(f'setpoint block {message.first_seq} dropped: {error}',
                                    throttle_duration_sec=5.0)
            return
        self._publish(results)

    def _on_feedback(self, axis: str, message: AxisFeedback) -> None:
        if message.axis and message.axis != axis:
            self.get_logger().warning(
                f'feedback of axis {message.axis!r} arrived on the {axis} feedback topic; it '
                f'is taken as the {axis} axis', throttle_duration_sec=5.0)
        self._blocks_received += 1
        self._last_block[axis] = time.monotonic()
        try:
            results = self._assembler.add_feedback(
                axis, message.first_seq, np.asarray(message.feedback_position),
                gain_triple(message.gains), message.gain_revision,
                message.status == AxisFeedback.STATUS_TRIPPED, message.trip_reason,
                table_position=np.asarray(message.table_position) if len(
                    message.table_position) else None)
        except ValueError as error:
            self.get_logger().error(f'{axis} feedback block {message.first_seq} dropped: '
                                    f'{error}', throttle_duration_sec=5.0)
            return
        self._publish(results)

    def destroy_node(self) -> None:
        """Destroy the action server too (``Node.destroy_node`` does not)."""
        self._action_server.destroy()
        super().destroy_node()

    async def _evaluate_window(self, handle: ServerGoalHandle) -> EvaluateWindow.Result:
        """Request the goal's window and end the goal with its evaluation (or why none)."""
        goal = handle.request
        if not (goal.timeout >= 0.0):
            handle.abort()
            return _unevaluated(EvaluateWindow.Result.STATUS_REFUSED,
                                f'timeout must be >= 0 s, not {goal.timeout}')
        try:
            window_id = self._assembler.request_window(
                gain_triple(goal.gains_x), gain_triple(goal.gains_y), goal.settle_samples)
        except RequestRefused as refusal:
            handle.abort()
            return _unevaluated(EvaluateWindow.Result.STATUS_REFUSED, str(refusal))
        pending = _WindowGoal(handle, window_id, time.monotonic() + goal.timeout
                              if goal.timeout > 0.0 else math.inf)
        self._goals[window_id] = pending
        self._publish_demand()
        try:
            outcome = await pending.done
        finally:
            del self._goals[window_id]
            self._publish_demand()
        if isinstance(outcome, WindowResult):
            handle.succeed()
            return EvaluateWindow.Result(status=STATUS_CODES[outcome.status],
                                         reason=outcome.reason, window=result_message(outcome))
        if outcome == 'canceled':
            handle.canceled()
            return _unevaluated(EvaluateWindow.Result.STATUS_CANCELED, 'canceled', window_id)
        handle.abort()
        return _unevaluated(EvaluateWindow.Result.STATUS_TIMEOUT,
                            f'window {window_id} not complete after {goal.timeout} s',
                            window_id)

    def _on_goal_timer(self) -> None:
        """End canceled and timed-out goals (their windows are dropped); send feedback."""
        now = time.monotonic()
        self._watch_demand(now)
        for pending in list(self._goals.values()):
            if pending.done.done():
                continue
            if pending.handle.is_cancel_requested or now >= pending.deadline:
                self._assembler.cancel_request(pending.window_id)
                self._publish_demand()
                pending.done.set_result('canceled' if pending.handle.is_cancel_requested
                                        else 'timeout')
                continue
            progress = self._assembler.request_progress(pending.window_id)
            if progress != pending.last_feedback \
                    or now - pending.last_feedback_time >= FEEDBACK_REPEAT_S:
                pending.last_feedback, pending.last_feedback_time = progress, now
                first_seq, received = progress
                geometry = self._assembler.geometry
                pending.handle.publish_feedback(EvaluateWindow.Feedback(
                    placed=first_seq is not None, first_seq=first_seq or 0,
                    samples_received=received,
                    samples_per_period=geometry.samples_per_period if geometry else 0))

    def _watch_demand(self, now: float) -> None:
        """Publish the first demand once connected; grow it when the streams stopped short."""
        if not self._inputs_connected:
            # The first demand says the evaluator is there: the stream, paced by demand,
            # starts only then (nothing of period 0 is missed for a late subscription).
            self._inputs_connected = all(subscription.get_publisher_count() > 0
                                         for subscription in self._subscriptions)
            self._publish_demand()
            self._stall_watch = (self._blocks_received, now)
            return
        blocks, since = self._stall_watch
        # Stalled: the trajectory sent what was demanded (or nothing ever came) and some
        # stream's last blocks are missing. A slow graph that has not reached the demand yet
        # is no stall: growing the demand then would move every later window.
        at_demand = self._assembler.geometry is None \
            or self._assembler.newest_setpoint >= (self._demand or 0)
        waiting = self._assembler.pending_requests or (
            self._demand is not None and self._demand >= 0)
        if blocks != self._blocks_received or not waiting or not at_demand:
            self._stall_watch = (self._blocks_received, now)
        elif now - since >= DEMAND_STALL_S:
            self._publish_demand(stalled=True)

    def _publish_demand(self, stalled: bool = False) -> None:
        """Publish the assembler's sample demand when it changed (once the inputs connect)."""
        demand = self._assembler.sample_demand(stalled)
        if demand == self._demand or not self._inputs_connected:
            return
        if stalled:
            self.get_logger().info(f'no block for {DEMAND_STALL_S} s with samples demanded '
                                   f'(demand {self._demand}): demand {demand}')
        self._demand = demand
        message = SampleDemand(last_seq=demand)
        message.header.stamp = self.get_clock().now().to_msg()
        message.header.frame_id = 'table'
        self._demand_publisher.publish(message)

    def _publish(self, results: list[WindowResult]) -> None:
        # A block can place a window (its end is known then), complete one or start a new run.
        self._publish_demand()
        for result in results:
            self._windows['valid' if result.valid else 'invalid'] += 1
            # A periodic window across a gain switch is invalid by design while a tuning
            # runs; a requested window that is invalid means lost samples or a trip.
            if not result.valid and result.window_id:
                self._invalid_requested += 1
                self._invalid_since_report += 1
                self._last_invalid_reason = result.reason
                self._diagnostics.publish()
                self.get_logger().info(
                    f'window {result.window_id} (period {result.period_index}, samples '
                    f'{result.first_seq}..{result.last_seq}) is invalid: {result.reason}')
            self._publisher.publish(result_message(result))
            pending = self._goals.get(result.window_id) if result.window_id else None
            if pending is not None and not pending.done.done():
                pending.done.set_result(result)


def _unevaluated(status: int, reason: str, window_id: int = 0) -> EvaluateWindow.Result:
    """Return the result of a goal whose window was never evaluated (NaN metrics)."""
    window = ContourResult(window_id=window_id, valid=False, reason=reason)
    for name in ContourResult.get_fields_and_field_types():
        if isinstance(getattr(window, name), float):
            setattr(window, name, math.nan)
    return EvaluateWindow.Result(status=status, reason=reason, window=window)


def main(args: list[str] | None = None) -> None:
    """Run the contour evaluator node until shutdown."""
    spin_node(ContourEvaluatorNode, args)
