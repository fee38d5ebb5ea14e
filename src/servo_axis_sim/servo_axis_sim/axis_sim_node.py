"""
One simulated feed axis of the X-Y table as a ROS node.

Node ``axis_sim`` (class :class:`AxisSimNode`), started once per axis in the table's
namespace's ``x`` or ``y`` with the parameter ``axis``. It steps a
:class:`servo_axis_sim.axis_model.AxisSimulator` over each ``path_setpoint`` block and answers
it with one ``axis_feedback`` message carrying the same ``first_seq``. Its names are relative:
the setpoint stream of the table (one namespace up) comes by a remapping,
``-r path_setpoint:=<table namespace>/path_setpoint``, which the launch file and ``xy_tune``
give (``xy_tune.graph_description``). Its parameters are the
fields of :class:`servo_axis_sim.axis_model.AxisParameters` and of :class:`AxisNodeSettings`.
See ``docs/servo_axis_sim_nodes.md``.

Parameter changes:

* ``kpp``, ``kvp``, ``kvi``: accepted at any time inside their ranges (the machine's hard
  safety limits); they take effect from the next block, and ``gain_revision`` increments once
  on the first block that runs with gains different from the previous block's (so the three
  gains set in one request are one revision).
* every other field of ``AxisParameters`` (plant, drive, feedforward, ...): accepted only
  before the first setpoint block arrives; once the axis runs a change is refused with a
  reason, because rebuilding the simulator would drop the moving table to rest.
* a set that is out of range, non-finite or of the wrong type is refused with a reason and
  changes nothing.

Setpoint blocks are handled in ``first_seq`` order. A block that starts after the expected
index (setpoints were lost) is logged as a warning and stepped as the continuation of the last
one (the drive's setpoint interpolation bridges the gap); an older block is a duplicate and is
dropped with a warning; a block with ``first_seq`` 0 after others starts a new run (the axis is
reset at rest at its first setpoint).

Action ``~/measure_frequency_response`` (``MeasureFrequencyResponse``): the drive's built-in
measurement of the plant (:class:`servo_axis_sim.frequency_response.DriveMeasurement`),
with the loops closed, at standstill or in passes forth and back at the goal's velocity offset
(ending where it began), one multisine period per step of a timer. Refused, with a
reason, while the axis follows a moving path (a setpoint block arrived within
``STANDSTILL_AFTER_S``), is tripped, or already measures; a setpoint block that arrives during
the measurement aborts it (the path has priority).
"""

from __future__ import annotations

import math
import time

import numpy as np
from interfaces_msgs.action import MeasureFrequencyResponse
from interfaces_msgs.msg import AxisFeedback, AxisGains, PathSetpoint
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from servo_axis_sim.axis_model import AxisParameters, AxisSimulator, AxisTrace
from servo_axis_sim.frequency_response import DriveMeasurement
from rclpy.task import Future
from xy_tune_common.diagnostics import (ERROR, OK, WARN, DiagnosticsPublisher, LastingProblem,
                                        NodeStatus)
from xy_tune_common.names import GAIN_NAMES
from xy_tune_common.node_runner import spin_node
from servo_axis_sim.node_settings import MOVING_PATH_REFUSAL, AxisNodeSettings
from xy_tune_common.names import SETPOINT_TOPIC
from xy_tune_common.param_spec import field_specs, from_mapping
from xy_tune_common.ros_parameters import (check_parameters, declare_dataclass_parameters,
                                           read_dataclass_parameters)
from xy_tune_common.qos import DATA_QOS, float64_array


STANDSTILL_AFTER_S = 1.0
"""Wall time without a setpoint block after which the axis counts as at standstill [s]."""
MEASUREMENT_STEP_S = 0.005
"""Timer period of the measurement's steps, one multisine period each [s]."""


SETPOINT_GRACE_S = 5.0
"""Time without a publisher of this axis's setpoints before the axis says so [s]."""


class AxisSimNode(Node):
    """Simulate one feed axis: step the model on each setpoint block, publish the feedback."""

    def __init__(self, **kwargs) -> None:
        """Declare the parameters, the subscription, the publisher and the reset service."""
        super().__init__('axis_sim', **kwargs)
        declare_dataclass_parameters(self, AxisParameters())
        declare_dataclass_parameters(self, AxisNodeSettings())
        self._params = from_mapping(AxisParameters,
                                    read_dataclass_parameters(self, AxisParameters))
        self._settings = from_mapping(AxisNodeSettings,
                                      read_dataclass_parameters(self, AxisNodeSettings))
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        axis = self._settings.axis
        self._command_fields = (axis, 'v' + axis, 'a' + axis)
        self._fault_rng = np.random.default_rng(self._settings.fault_seed)
        self._simulator: AxisSimulator | None = None
        self._sample_period = 0.0
        self._expected_seq: int | None = None
        self._last_command = 0.0
        self._gain_revision = 0
        self._applied_gains = self._gains_of(self._params)
        self._was_tripped = False
        # Counters for /diagnostics: totals, and the samples answered since the last report.
        self._lost_setpoints = 0
        self._lost_reported = 0
        self._samples_answered = 0
        self._samples_reported = 0
        self._reported_at = time.monotonic()

        reliability = (ReliabilityPolicy.RELIABLE
                       if self._settings.feedback_reliability == 'reliable'
                       else ReliabilityPolicy.BEST_EFFORT)
        feedback_qos = QoSProfile(history=DATA_QOS.history, depth=DATA_QOS.depth,
                                  reliability=reliability)
        self._feedback = AxisFeedback(axis=axis)
        self._feedback.header.frame_id = axis
        # The trajectory starts the stream once this node subscribes to /path_setpoint and its
        # feedback topic has a publisher. So the subscription comes first (no block is sent
        # before this axis listens) and the publisher last, after the kernel warm-up (the
        # stream does not start while this node cannot take it yet).
        self._setpoints = self.create_subscription(PathSetpoint, SETPOINT_TOPIC,
                                                   self._on_setpoint, DATA_QOS)
        self._setpoint_problem = LastingProblem(self.get_logger())
        # Load the compiled stepping kernel now, not on the first setpoint block: a fresh
        # process takes about 2 s for it, during which a real-time stream would be lost.
        AxisSimulator(self._params).run(np.zeros(1), np.zeros(1), np.zeros(1))
        self.create_service(Trigger, '~/reset_trip', self._on_reset_trip)
        self._publisher = self.create_publisher(AxisFeedback, 'axis_feedback', feedback_qos)
        self._diagnostics = DiagnosticsPublisher(self, f'{axis} axis', self._status)
        self._last_setpoint_at = -math.inf
        self._measurement: DriveMeasurement | None = None
        self._measurement_aborted = ''
        self._measure_server = ActionServer(
            self, MeasureFrequencyResponse, '~/measure_frequency_response',
            execute_callback=self._measure, cancel_callback=lambda _: CancelResponse.ACCEPT)

    def destroy_node(self) -> None:
        """Destroy the action server too (``Node.destroy_node`` does not)."""
        self._measure_server.destroy()
        super().destroy_node()

    @property
    def gain_revision(self) -> int:
        """Number of accepted gain changes applied so far."""
        return self._gain_revision

    @property
    def next_seq(self) -> int:
        """Index of the next setpoint sample expected (0 before the run starts)."""
        return self._expected_seq or 0

    @property
    def running(self) -> bool:
        """Whether a setpoint block has been simulated (plant constants are then fixed)."""
        return self._simulator is not None

    def _setpoint_connection(self, now: float) -> str:
        """
        Say that no node publishes this axis's setpoints for a while, or return ''.

        Checked with every diagnostics report (once a second). After
        :data:`SETPOINT_GRACE_S` without a publisher it is an ERROR on ``/diagnostics`` and
        a WARN line in the log (:class:`xy_tune_common.diagnostics.LastingProblem`), naming
        the resolved topic and the remap a node-by-node start is likely missing.
        """
        problem = ''
        if self._setpoints.get_publisher_count() == 0:
            table = self.get_namespace().rsplit('/', 1)[0] or ''
            problem = (f'no publisher on {self._setpoints.topic_name} for more than '
                       f'{SETPOINT_GRACE_S:g} s: this axis gets no setpoints (started in '
                       f'{self.get_namespace()} without -r path_setpoint:={table}/path_setpoint?)')
        return self._setpoint_problem.report(now, problem, SETPOINT_GRACE_S)

    def _status(self) -> NodeStatus:
        """Return the axis's state for /diagnostics: trip, I2t, lost setpoints, feedback rate."""
        now = time.monotonic()
        rate = (self._samples_answered - self._samples_reported) / max(
            now - self._reported_at, 1e-9)
        self._samples_reported, self._reported_at = self._samples_answered, now
        simulator = self._simulator
        tripped = simulator is not None and bool(simulator.tripped[0])
        reason = simulator.trip_reasons[0] if tripped else ''
        values = {
            'tripped': tripped, 'trip_reason': reason,
            'rms_torque_nm': f'{float(simulator.rms_torque[0]) if simulator else 0.0:.3g}',
            'max_rms_torque_nm': self._params.max_rms_torque,
            'lost_setpoint_samples': self._lost_setpoints,
            'samples_answered': self._samples_answered,
            'feedback_samples_per_s': f'{rate:.1f}',
            'gains': '/'.join(f'{g:.6g}' for g in self._applied_gains),
            'gain_revision': self._gain_revision}
        if tripped:
            return NodeStatus(ERROR, f'tripped: {reason}', values)
        unconnected = self._setpoint_connection(now)
        if unconnected:
            return NodeStatus(ERROR, unconnected, values)
        lost, self._lost_reported = self._lost_setpoints - self._lost_reported, \
            self._lost_setpoints
        if lost:
            # Once per loss: a later report with none lost is OK again.
            return NodeStatus(WARN, 'setpoint samples lost since the last report', values)
        return NodeStatus(OK, 'running' if simulator is not None else 'waiting for setpoints',
                          values)

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        if self.running:
            plant = set(field_specs(AxisParameters)) - set(GAIN_NAMES)
            for parameter in parameters:
                if parameter.name in plant:
                    return SetParametersResult(
                        successful=False,
                        reason=f'{parameter.name} is a plant/drive constant and the axis is '
                               'running; only kpp, kvp and kvi can change now (restart the '
                               'node to change the plant)')
        for cls, current in ((AxisParameters, self._params), (AxisNodeSettings, self._settings)):
            result = check_parameters(parameters, cls, current)
            if not result.successful:
                return result
            # Cross-field checks of the dataclass (its construction) on the candidate values.
            changes = {parameter.name: parameter.value for parameter in parameters
                       if parameter.name in field_specs(cls)}
            try:
                from_mapping(cls, changes, base=current)
            except ValueError as error:
                return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        # Accepted values only; the simulator picks up new gains at the start of the next
        # block (_on_setpoint), so gains set in one request apply together.
        self._settings = from_mapping(AxisNodeSettings,
                                      read_dataclass_parameters(self, AxisNodeSettings))
        if any(parameter.name in field_specs(AxisParameters) for parameter in parameters):
            self._params = from_mapping(AxisParameters,
                                        read_dataclass_parameters(self, AxisParameters))
            gains = self._gains_of(self._params)
            if gains != self._applied_gains:
                # Logged when set too: with a stream paced by demand, gains set at the end of
                # a run (the restored ones) may never run.
                self.get_logger().info(
                    f'gains kpp={gains[0]:.6g} kvp={gains[1]:.6g} kvi={gains[2]:.6g} set; '
                    'they run from the next setpoint block')

    @staticmethod
    def _gains_of(params: AxisParameters) -> tuple[float, float, float]:
        return (params.kpp, params.kvp, params.kvi)

    def _on_setpoint(self, message: PathSetpoint) -> None:
        self._last_setpoint_at = time.monotonic()
        if self._measurement is not None:
            # The path has priority: the measurement ends, the block runs from the held state.
            self._measurement_aborted = f'setpoint block {message.first_seq} arrived'
        first_seq = message.first_seq
        position, velocity, acceleration = (
            np.frombuffer(getattr(message, name), dtype=np.float64)
            for name in self._command_fields)
        if position.size == 0:
            return
        if self._simulator is None or (first_seq == 0 and self._expected_seq != 0):
            self._start(message, position[0])
        elif first_seq < self._expected_seq:
            self.get_logger().warning(
                f'dropping setpoint block {first_seq} (expected {self._expected_seq}): '
                'duplicate or out of order', throttle_duration_sec=1.0)
            return
        elif first_seq > self._expected_seq:
            self._lost_setpoints += first_seq - self._expected_seq
            self.get_logger().warning(
                f'setpoint samples {self._expected_seq}..{first_seq - 1} lost; continuing '
                f'from sample {first_seq}', throttle_duration_sec=1.0)
        self._apply_new_gains()
        trace = self._simulator.run(position, velocity, acceleration)
        self._expected_seq = first_seq + position.size
        self._samples_answered += position.size
        self._last_command = float(position[-1])
        self._publish_feedback(message, trace)

    def _apply_new_gains(self) -> None:
        gains = self._gains_of(self._params)
        if gains == self._applied_gains:
            return
        self._simulator.set_gains(gains)
        self._applied_gains = gains
        self._gain_revision += 1
        self.get_logger().info(
            f'gains kpp={gains[0]:.6g} kvp={gains[1]:.6g} kvi={gains[2]:.6g} '
            f'(revision {self._gain_revision}) from sample {self.next_seq}')

    def _start(self, message: PathSetpoint, position: float) -> None:
        if self._simulator is None or message.sample_period != self._sample_period:
            self._sample_period = message.sample_period
            self._simulator = AxisSimulator(self._params, 1, sample_period=self._sample_period,
                                            rng=np.random.default_rng(self._params.seed))
            self._applied_gains = self._gains_of(self._params)
        self._simulator.reset(position)
        self._was_tripped = False
        self._diagnostics.publish()
        self.get_logger().info(
            f'run starts at sample {message.first_seq}, at rest at {position:.6g} mm')

    def _publish_feedback(self, message: PathSetpoint, trace: AxisTrace) -> None:
        tripped = bool(trace.tripped[0])
        if tripped and not self._was_tripped:
            self.get_logger().error(f'axis tripped: {trace.trip_reason[0]}')
            self._diagnostics.publish()
        self._was_tripped = tripped
        fraction = self._settings.fault_drop_fraction
        if fraction > 0.0 and self._fault_rng.random() < fraction:
            return
        feedback = self._feedback
        feedback.header.stamp = message.header.stamp
        feedback.first_seq = message.first_seq
        feedback.sample_period = message.sample_period
        feedback.command_position = float64_array(trace.command_position[0])
        feedback.feedback_position = float64_array(trace.feedback_position[0])
        feedback.following_error = float64_array(trace.following_error[0])
        feedback.table_position = float64_array(trace.table_scale_position[0])
        feedback.velocity = float64_array(trace.velocity[0])
        feedback.drive_output = float64_array(trace.drive_output[0])
        kpp, kvp, kvi = self._simulator.gains[0]
        feedback.gains = AxisGains(kpp=float(kpp), kvp=float(kvp), kvi=float(kvi))
        feedback.gain_revision = self._gain_revision
        feedback.status = AxisFeedback.STATUS_TRIPPED if tripped else AxisFeedback.STATUS_OK
        feedback.trip_reason = trace.trip_reason[0] if tripped else ''
        self._publisher.publish(feedback)

    def _measurement_refusal(self) -> tuple[int, str]:
        """Say why a measurement cannot start now: a Result status and the reason, or (0, '')."""
        result = MeasureFrequencyResponse.Result
        if self._measurement is not None:
            return result.STATUS_BUSY, 'a measurement is running'
        if self._simulator is not None and self._simulator.tripped[0]:
            return (result.STATUS_TRIPPED,
                    f'the axis is tripped ({self._simulator.trip_reasons[0]}); reset it first')
        if time.monotonic() - self._last_setpoint_at < STANDSTILL_AFTER_S:
            return (result.STATUS_MOVING, f'{MOVING_PATH_REFUSAL} (a setpoint block arrived '
                    f'less than {STANDSTILL_AFTER_S} s ago)')
        return result.STATUS_MEASURED, ''

    async def _measure(self, handle: ServerGoalHandle) -> MeasureFrequencyResponse.Result:
        goal = handle.request
        status, refusal = self._measurement_refusal()
        measurement = None
        if not refusal:
            if self._simulator is None:
                # Never run: the axis stands at 0 mm with its parameters.
                self._sample_period = self._sample_period or 1e-3
                self._simulator = AxisSimulator(self._params, 1,
                                                sample_period=self._sample_period,
                                                rng=np.random.default_rng(self._params.seed))
                self._simulator.reset(0.0)
            self._apply_new_gains()
            try:
                measurement = DriveMeasurement(
                    self._simulator, self._last_command, amplitude=goal.amplitude,
                    periods=goal.periods or 16, f_min=goal.f_min or 10.0,
                    f_max=goal.f_max or None, velocity_offset=goal.velocity_offset,
                    pass_periods=goal.pass_periods or 2, rng=np.random.default_rng(goal.seed))
            except ValueError as error:
                status, refusal = MeasureFrequencyResponse.Result.STATUS_INVALID_GOAL, str(error)
        if measurement is None:
            self.get_logger().warning(f'frequency response measurement refused: {refusal}')
            handle.abort()
            return MeasureFrequencyResponse.Result(success=False, status=status, message=refusal)
        self._measurement, self._measurement_aborted = measurement, ''
        self.get_logger().info(
            f'measuring the frequency response: {goal.amplitude:g} V peak, '
            f'{measurement.f_min:g}..{measurement.f_max:g} Hz, {measurement.periods_total} '
            f'periods of {measurement.period_samples} sub-steps'
            + (f', passes of {measurement.travel:.4g} mm at {goal.velocity_offset:g} mm/s'
               if measurement.travel else ', at standstill'))
        try:
            while not measurement.done and not self._measurement_aborted \
                    and not handle.is_cancel_requested:
                measurement.step()
                handle.publish_feedback(MeasureFrequencyResponse.Feedback(
                    periods_done=measurement.periods_done,
                    periods_total=measurement.periods_total))
                await self._pause(MEASUREMENT_STEP_S)
        finally:
            self._measurement = None
        if handle.is_cancel_requested:
            if not measurement.tripped:
                # Mid-pass the axis may be a pass length from where the path left it.
                measurement.return_to_start()
            handle.canceled()
            return MeasureFrequencyResponse.Result(
                success=False, status=MeasureFrequencyResponse.Result.STATUS_CANCELED,
                message='canceled')
        why = self._measurement_aborted or (
            f'the drive tripped ({self._simulator.trip_reasons[0]})' if measurement.tripped
            else '')
        if why:
            self.get_logger().warning(f'frequency response measurement aborted: {why}')
            handle.abort()
            return MeasureFrequencyResponse.Result(
                success=False, status=MeasureFrequencyResponse.Result.STATUS_ABORTED,
                message=why)
        handle.succeed()
        return self._measurement_result(measurement)

    async def _pause(self, seconds: float) -> None:
        """Let the executor run other callbacks for ``seconds`` (a one-shot timer)."""
        woken = Future()
        timer = self.create_timer(seconds, lambda: woken.done() or woken.set_result(None))
        try:
            await woken
        finally:
            self.destroy_timer(timer)

    @staticmethod
    def _measurement_result(
            measurement: DriveMeasurement) -> MeasureFrequencyResponse.Result:
        estimate = measurement.result()
        record = estimate.record
        response = estimate.plant.motor_velocity
        return MeasureFrequencyResponse.Result(
            success=True, status=MeasureFrequencyResponse.Result.STATUS_MEASURED,
            message=(f'{len(measurement.kept_periods)} periods averaged, peak motion '
                     f'{estimate.peak_motion * 1e3:.3g} um, peak drive output '
                     f'{estimate.peak_output:.3g} V'),
            drive_period=measurement.drive_period, period_samples=measurement.period_samples,
            excitation=float64_array(measurement.excitation),
            drive_output=float64_array(record.applied_output[0]),
            motor_velocity=float64_array(record.velocity_feedback[0]),
            position_feedback=float64_array(record.position_feedback[0]),
            table_position=float64_array(record.table_position[0]),
            frequency_hz=float64_array(estimate.plant.frequency_hz),
            magnitude_db=float64_array(20.0 * np.log10(np.abs(response))),
            phase_deg=float64_array(np.degrees(np.angle(response))),
            coherence=float64_array(estimate.coherence['motor_velocity']),
            peak_motion=estimate.peak_motion, kept_periods=measurement.kept_periods,
            travel=measurement.travel, command_samples=measurement.command_samples)

    def _on_reset_trip(self, request: Trigger.Request,
                       response: Trigger.Response) -> Trigger.Response:
        if self._simulator is None or not self._simulator.tripped[0]:
            response.success = True
            response.message = 'not tripped; nothing to reset'
            return response
        reason = self._simulator.trip_reasons[0]
        self._simulator.reset(self._last_command)
        self._was_tripped = False
        response.success = True
        response.message = (f'trip reset ({reason}); at rest at the current setpoint '
                            f'{self._last_command:.6g} mm')
        self.get_logger().info(response.message)
        return response


def main(args: list[str] | None = None) -> None:
    """Run one axis node until shutdown."""
    spin_node(AxisSimNode, args)
