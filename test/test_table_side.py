"""Table-side (linear scale) fields against references computed here from the samples.

* The axis node publishes, in ``AxisFeedback.table_position``, the table position as a linear
  scale of ``scale_resolution`` reads it: the true table position rounded half up to a multiple
  of the resolution. The true position is taken from the simulator's own trace as the node runs
  it (a spy on ``AxisSimulator.run``); the rounding is done here.
* The evaluator's ``table_*`` fields are the eq. 11 fitness and the contour error of the
  table-position samples, computed here with plain numpy from the samples sent (not with
  ``contour_eval.metrics``), on a table trace deliberately unlike the feedback trace.
"""

import math

import numpy as np
import pytest

from contour_eval.window_assembler import AssemblerConfig, CircleGeometry, WindowAssembler

SAMPLES_PER_PERIOD = 40
CIRCLE_START = 20
BLOCK = 10
RADIUS = 10.0
CENTER = (1.0, -2.0)
GAINS = (30.0, 0.02, 0.5)
FEEDBACK_OFFSET = 0.01  # the feedback's circle is 10 um too large [mm]


def angles(first_seq, count=BLOCK):
    return 2.0 * np.pi * (np.arange(first_seq, first_seq + count) - CIRCLE_START) \
        / SAMPLES_PER_PERIOD


def command(first_seq, count=BLOCK):
    angle = angles(first_seq, count)
    return CENTER[0] + RADIUS * np.cos(angle), CENTER[1] + RADIUS * np.sin(angle)


def feedback(first_seq, count=BLOCK):
    angle = angles(first_seq, count)
    radius = RADIUS + FEEDBACK_OFFSET
    return CENTER[0] + radius * np.cos(angle), CENTER[1] + radius * np.sin(angle)


def table(first_seq, count=BLOCK):
    """A table trace unlike the feedback: a 3-lobed radial error, shifted, lagging in angle."""
    angle = angles(first_seq, count) - 0.002
    radius = RADIUS + 0.002 + 0.004 * np.cos(3.0 * angle)
    return (CENTER[0] + 0.0015 + radius * np.cos(angle),
            CENTER[1] - 0.001 + radius * np.sin(angle))


def reference_metrics(first_seq, count):
    """Eq. 11 as RMS and the contour error of the table samples, by plain numpy."""
    x_ref, y_ref = command(first_seq, count)
    x_table, y_table = table(first_seq, count)
    squared = (x_ref - x_table) ** 2 + (y_ref - y_table) ** 2
    radial = np.sqrt((x_table - CENTER[0]) ** 2 + (y_table - CENTER[1]) ** 2) - RADIUS
    return {'fitness': math.sqrt(squared.sum() / count),
            'contour_error_max': float(np.abs(radial).max()),
            'contour_error_rms': math.sqrt((radial ** 2).sum() / count)}


PERIOD_0 = reference_metrics(CIRCLE_START, SAMPLES_PER_PERIOD)


def test_the_reference_table_trace_is_not_the_feedback_s():
    """So that table metrics taken from the feedback cannot pass for the table's."""
    for name, value in PERIOD_0.items():
        assert abs(value - FEEDBACK_OFFSET) > 1e-3, name
    assert PERIOD_0['contour_error_max'] > PERIOD_0['contour_error_rms'] * 1.2


def test_the_assembler_s_table_metrics_are_the_table_samples():
    geometry = CircleGeometry(center_x=CENTER[0], center_y=CENTER[1], radius=RADIUS,
                              sample_period=0.001, circle_start_seq=CIRCLE_START,
                              samples_per_period=SAMPLES_PER_PERIOD)
    assembler = WindowAssembler(AssemblerConfig(lateness_samples=15))
    results = []
    for first in range(0, CIRCLE_START + SAMPLES_PER_PERIOD, BLOCK):
        results += assembler.add_setpoint(first, *command(first), geometry)
        for index, axis in enumerate('xy'):
            results += assembler.add_feedback(axis, first, feedback(first)[index], GAINS, 1,
                                              False, table_position=table(first)[index])
    result, = results
    assert result.valid and result.first_seq == CIRCLE_START
    np.testing.assert_allclose(result.metrics.contour_error_max, FEEDBACK_OFFSET, rtol=1e-9)
    for name, value in PERIOD_0.items():
        np.testing.assert_allclose(getattr(result.table_metrics, name), value, rtol=1e-9,
                                   err_msg=name)


@pytest.mark.graph
def test_the_evaluator_node_publishes_the_table_metrics_of_the_table_samples(ros_context):
    import rclpy
    from interfaces_msgs.msg import AxisFeedback, AxisGains, ContourResult, PathSetpoint
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from contour_eval.contour_evaluator_node import ContourEvaluatorNode
    from xy_tune_common.qos import DATA_QOS

    executor = SingleThreadedExecutor(context=ros_context)
    evaluator = ContourEvaluatorNode(context=ros_context, parameter_overrides=[
        Parameter('lateness_samples', value=15)])
    driver = rclpy.create_node('table_side_driver', context=ros_context)
    results = []
    try:
        publishers = {'setpoint': driver.create_publisher(PathSetpoint, '/path_setpoint',
                                                          DATA_QOS)}
        for axis in 'xy':
            publishers[axis] = driver.create_publisher(AxisFeedback, f'/{axis}/axis_feedback',
                                                       DATA_QOS)
        driver.create_subscription(ContourResult, '/contour_result', results.append, DATA_QOS)
        executor.add_node(evaluator)
        executor.add_node(driver)
        spin_until(executor, lambda: all(p.get_subscription_count() > 0
                                         for p in publishers.values())
                   and evaluator.count_subscribers('/contour_result') > 0)
        for first in range(0, CIRCLE_START + SAMPLES_PER_PERIOD, BLOCK):
            x, y = command(first)
            publishers['setpoint'].publish(PathSetpoint(
                first_seq=first, sample_period=0.001, center_x=CENTER[0], center_y=CENTER[1],
                radius=RADIUS, feed=600.0, direction=1, circle_start_seq=CIRCLE_START,
                samples_per_period=SAMPLES_PER_PERIOD,
                period_index=-1 if first < CIRCLE_START
                else (first - CIRCLE_START) // SAMPLES_PER_PERIOD, x=x.tolist(), y=y.tolist()))
            for index, axis in enumerate('xy'):
                publishers[axis].publish(AxisFeedback(
                    axis=axis, first_seq=first, sample_period=0.001,
                    feedback_position=feedback(first)[index].tolist(),
                    table_position=table(first)[index].tolist(),
                    gains=AxisGains(kpp=GAINS[0], kvp=GAINS[1], kvi=GAINS[2]),
                    status=AxisFeedback.STATUS_OK))
        spin_until(executor, lambda: results)
    finally:
        executor.shutdown()
        evaluator.destroy_node()
        driver.destroy_node()
    result, = results
    assert result.valid and result.first_seq == CIRCLE_START
    np.testing.assert_allclose(result.contour_error_max, FEEDBACK_OFFSET, rtol=1e-9)
    np.testing.assert_allclose(result.table_fitness, PERIOD_0['fitness'], rtol=1e-9)
    np.testing.assert_allclose(result.table_contour_error_max, PERIOD_0['contour_error_max'],
                               rtol=1e-9)
    np.testing.assert_allclose(result.table_contour_error_rms, PERIOD_0['contour_error_rms'],
                               rtol=1e-9)


def spin_until(executor, condition, spins=3000):
    for _ in range(spins):
        if condition():
            return
        executor.spin_once(timeout_sec=0.01)
    raise AssertionError('the nodes did not get there')


SCALE_RESOLUTION = 2.0e-4
"""The scale's resolution in this test [mm] (0.2 um: coarse, so rounding shows)."""


def scale_reading(true_position_mm, resolution):
    """A linear scale's reading: round half up to a multiple of ``resolution``."""
    return np.array([resolution * math.floor(p / resolution + 0.5) for p in true_position_mm])


@pytest.mark.graph
def test_the_axis_node_publishes_the_scale_reading_of_the_true_table_position(
        ros_context, monkeypatch):
    from interfaces_msgs.msg import AxisFeedback, PathSetpoint
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from graph_client import AXIS_SETPOINT_REMAP
    from servo_axis_sim import axis_model
    from servo_axis_sim.axis_sim_node import AxisSimNode
    from xy_tune_common.qos import DATA_QOS, FEEDBACK_QOS, float64_array

    true_positions = []
    run = axis_model.AxisSimulator.run

    def spied(self, *args, **kwargs):
        trace = run(self, *args, **kwargs)
        true_positions.append(np.array(trace.table_position[0]))
        return trace
    monkeypatch.setattr(axis_model.AxisSimulator, 'run', spied)

    executor = SingleThreadedExecutor(context=ros_context)
    axis = AxisSimNode(context=ros_context, namespace='/x', cli_args=AXIS_SETPOINT_REMAP,
                       parameter_overrides=[Parameter('axis', value='x'),
                                            Parameter('scale_resolution',
                                                      value=SCALE_RESOLUTION),
                                            Parameter('position_feedback',
                                                      value='motor_encoder')])
    feeder = Node('table_side_feeder', context=ros_context)
    received = []
    try:
        publisher = feeder.create_publisher(PathSetpoint, '/path_setpoint', DATA_QOS)
        feeder.create_subscription(AxisFeedback, '/x/axis_feedback', received.append,
                                   FEEDBACK_QOS)
        executor.add_node(axis)
        executor.add_node(feeder)
        spin_until(executor, lambda: publisher.get_subscription_count() > 0
                   and axis.count_subscribers('/x/axis_feedback') > 0)
        true_positions.clear()  # the node's warm-up run at construction
        # A smooth 2 mm move over 0.4 s (then a hold), in blocks of 50 samples.
        samples = 600
        t = np.arange(samples) * 1e-3
        shape = np.clip(t / 0.4, 0.0, 1.0)
        position = 2.0 * (shape - np.sin(2.0 * np.pi * shape) / (2.0 * np.pi))
        for first in range(0, samples, 50):
            block = position[first:first + 50]
            message = PathSetpoint(first_seq=first, sample_period=1e-3)
            message.x = float64_array(block)
            message.vx = message.ax = float64_array(np.zeros_like(block))
            seen = len(received)
            publisher.publish(message)
            spin_until(executor, lambda: len(received) > seen)
    finally:
        executor.shutdown()
        axis.destroy_node()
        feeder.destroy_node()
    assert len(received) == len(true_positions) == 12
    assert all(m.status == AxisFeedback.STATUS_OK for m in received)
    published = np.concatenate([np.asarray(m.table_position) for m in received])
    truth = np.concatenate(true_positions)
    assert truth.max() > 1.9  # the table moved the 2 mm
    np.testing.assert_allclose(published, scale_reading(truth, SCALE_RESOLUTION),
                               rtol=0.0, atol=1e-12)
    # Meaningful only where the reading differs from the truth and from the encoder's.
    assert np.mean(np.abs(published - truth) > 1e-9) > 0.9
    encoder = np.concatenate([np.asarray(m.feedback_position) for m in received])
    assert np.mean(np.abs(published - encoder) > 1e-9) > 0.5
