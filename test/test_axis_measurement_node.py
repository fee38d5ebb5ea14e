"""The axis node's frequency-response measurement action, in-process."""

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from interfaces_msgs.action import MeasureFrequencyResponse
from interfaces_msgs.msg import AxisFeedback, PathSetpoint
from rclpy.action import ActionClient
from rclpy.node import Node

from servo_axis_sim.axis_model import AxisParameters, AxisSimulator
from servo_axis_sim.frequency_response import DriveMeasurement
from test_axis_sim_node import Recorder, make_axis, setpoint_block
from test_trajectory_node import graph, spin_until  # noqa: F401 - graph is a fixture
from xy_tune_common.qos import DATA_QOS


class Operator(Node):
    """Sends measurement goals to the X axis and setpoint blocks to the table."""

    def __init__(self, context):
        super().__init__('operator', context=context)
        self.client = ActionClient(self, MeasureFrequencyResponse,
                                   '/x/axis_sim/measure_frequency_response')
        self.setpoints = self.create_publisher(PathSetpoint, '/path_setpoint', DATA_QOS)
        self.feedback = []

    def destroy_node(self):
        """Destroy the action client too."""
        self.client.destroy()
        super().destroy_node()

    def send(self, executor, **goal):
        """Send a goal; return the future of its result (the goal is accepted)."""
        future = self.client.send_goal_async(MeasureFrequencyResponse.Goal(**goal),
                                             feedback_callback=self.feedback.append)
        spin_until(executor, future.done)
        handle = future.result()
        assert handle.accepted
        return handle.get_result_async()


@pytest.fixture
def setup(ros_context, graph):  # noqa: F811 - the fixture imported above
    executor, add = graph
    recorder = add(Recorder(ros_context))
    add(make_axis(ros_context, 'x'))
    operator = add(Operator(ros_context))
    spin_until(executor, lambda: operator.client.server_is_ready()
               and operator.setpoints.get_subscription_count() >= 2)
    return executor, operator, recorder


def result_of(executor, future):
    spin_until(executor, future.done)
    return future.result()


def test_a_measurement_at_standstill_is_the_core_measurement_bit_for_bit(setup):
    executor, operator, _ = setup
    response = result_of(executor, operator.send(executor, amplitude=1.0, periods=4, seed=7))
    assert response.status == GoalStatus.STATUS_SUCCEEDED, response.result.message
    result = response.result
    assert result.success and 'peak motion' in result.message
    assert result.status == MeasureFrequencyResponse.Result.STATUS_MEASURED
    # The same measurement with the core alone: the node's axis at rest at 0 mm, its own
    # noise generator, the goal's seed for the phases.
    params = AxisParameters()
    simulator = AxisSimulator(params, 1, rng=np.random.default_rng(params.seed))
    simulator.reset(0.0)
    core = DriveMeasurement(simulator, 0.0, amplitude=1.0, periods=4,
                            rng=np.random.default_rng(7))
    while not core.done:
        core.step()
    estimate, record = core.result(), core.record()
    np.testing.assert_array_equal(result.excitation, core.excitation)
    np.testing.assert_array_equal(result.drive_output, record.applied_output[0])
    np.testing.assert_array_equal(result.motor_velocity, record.velocity_feedback[0])
    np.testing.assert_array_equal(result.table_position, record.table_position[0])
    np.testing.assert_array_equal(result.position_feedback, record.position_feedback[0])
    np.testing.assert_array_equal(result.frequency_hz, estimate.plant.frequency_hz)
    np.testing.assert_array_equal(
        result.magnitude_db, 20.0 * np.log10(np.abs(estimate.plant.motor_velocity)))
    np.testing.assert_array_equal(result.phase_deg,
                                  np.degrees(np.angle(estimate.plant.motor_velocity)))
    assert list(result.kept_periods) == [1, 2, 3, 4] and result.travel == 0.0
    np.testing.assert_array_equal(result.coherence, estimate.coherence['motor_velocity'])
    assert (result.drive_period, result.period_samples) == (1e-3 / 8, 4096)
    assert len(result.excitation) == 5 * 4096 and result.peak_motion == estimate.peak_motion
    assert [f.feedback.periods_done for f in operator.feedback] == [1, 2, 3, 4, 5]
    assert {f.feedback.periods_total for f in operator.feedback} == {5}


def test_refused_while_the_axis_follows_a_path_or_is_tripped(setup):
    executor, operator, recorder = setup
    operator.setpoints.publish(setpoint_block(0, np.zeros(10)))
    spin_until(executor, lambda: recorder.feedback['x'])
    moving = result_of(executor, operator.send(executor, amplitude=1.0)).result
    assert not moving.success and 'follows a moving path' in moving.message
    assert moving.status == MeasureFrequencyResponse.Result.STATUS_MOVING
    assert len(moving.excitation) == 0
    # A 50 mm setpoint step trips the drive (following error).
    operator.setpoints.publish(setpoint_block(10, np.full(10, 50.0)))
    spin_until(executor, lambda: recorder.feedback['x'][-1].status
               == AxisFeedback.STATUS_TRIPPED)
    tripped = result_of(executor, operator.send(executor, amplitude=1.0)).result
    assert not tripped.success and 'tripped' in tripped.message
    assert tripped.status == MeasureFrequencyResponse.Result.STATUS_TRIPPED


def test_one_measurement_at_a_time_and_a_setpoint_block_ends_it(setup):
    executor, operator, recorder = setup
    first = operator.send(executor, amplitude=1.0, periods=200)
    second = result_of(executor, operator.send(executor, amplitude=1.0)).result
    assert not second.success and second.message == 'a measurement is running'
    assert second.status == MeasureFrequencyResponse.Result.STATUS_BUSY
    spin_until(executor, lambda: operator.feedback)
    operator.setpoints.publish(setpoint_block(0, np.zeros(10)))
    aborted = result_of(executor, first)
    assert aborted.status == GoalStatus.STATUS_ABORTED
    assert aborted.result.message == 'setpoint block 0 arrived'
    assert aborted.result.status == MeasureFrequencyResponse.Result.STATUS_ABORTED
    # The block was answered: the path has priority.
    spin_until(executor, lambda: recorder.feedback['x'])
    assert recorder.feedback['x'][0].first_seq == 0


def test_bad_goals_are_refused_with_a_reason(setup):
    executor, operator, _ = setup
    refused = result_of(executor, operator.send(executor, amplitude=0.0)).result
    assert not refused.success and 'amplitude must be positive' in refused.message
    assert refused.status == MeasureFrequencyResponse.Result.STATUS_INVALID_GOAL
    empty = result_of(executor, operator.send(executor, amplitude=1.0, f_min=5000.0)).result
    assert not empty.success and 'no DFT bin' in empty.message


def test_a_canceled_measurement_in_motion_brings_the_axis_back_to_the_path(setup):
    executor, operator, recorder = setup
    operator.setpoints.publish(setpoint_block(0, np.zeros(10)))
    spin_until(executor, lambda: recorder.feedback['x'])
    # Asked again until the axis counts as at standstill (a while after the last block).
    while True:
        handle_future = operator.client.send_goal_async(
            MeasureFrequencyResponse.Goal(amplitude=1.0, periods=8, velocity_offset=20.0),
            feedback_callback=operator.feedback.append)
        spin_until(executor, handle_future.done)
        handle = handle_future.result()
        result_future = handle.get_result_async()
        spin_until(executor, lambda: result_future.done() or operator.feedback)
        if operator.feedback:
            break
        assert result_future.result().result.message.startswith('the axis follows a moving')
    # One period into the first pass: the axis is 10 mm from where the path left it.
    cancel = handle.cancel_goal_async()
    spin_until(executor, cancel.done)
    ended = result_of(executor, result_future)
    assert ended.status == GoalStatus.STATUS_CANCELED
    assert ended.result.status == MeasureFrequencyResponse.Result.STATUS_CANCELED
    # The path continues where it was: the axis is on it, not 10 mm off (1 mm trips).
    operator.setpoints.publish(setpoint_block(10, np.zeros(10)))
    spin_until(executor, lambda: len(recorder.feedback['x']) >= 2)
    answer = recorder.feedback['x'][-1]
    assert answer.first_seq == 10 and answer.status == AxisFeedback.STATUS_OK
    np.testing.assert_allclose(answer.feedback_position, 0.0, atol=1e-3)
