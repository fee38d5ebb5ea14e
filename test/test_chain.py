"""The in-process chain trajectory -> two axes -> evaluator: one valid result per period."""

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
interfaces = pytest.importorskip('interfaces_msgs.msg')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from contour_eval.contour_evaluator_node import ContourEvaluatorNode  # noqa: E402
from graph_client import AXIS_SETPOINT_REMAP  # noqa: E402
from servo_axis_sim.axis_sim_node import AxisSimNode  # noqa: E402
from servo_axis_sim.trajectory import CircleTrajectory  # noqa: E402
from servo_axis_sim.trajectory_node import TrajectoryNode  # noqa: E402
from xy_tune_common.qos import DATA_QOS  # noqa: E402

# A short, fast circle so that a few periods take a few hundred samples.
CIRCLE = {'radius': 1.0, 'feed': 3000.0, 'lead_in_time': 0.2}
GAINS = {'x': (400.0, 0.03, 0.6), 'y': (430.0, 0.028, 0.5)}
PERIODS = 3
# Bounds the spin loop so a broken graph fails the test instead of hanging it.
MAX_SPINS = 20000


@pytest.mark.graph
def test_chain_gives_one_valid_result_per_period_with_the_axis_gains(ros_context):
    circle = CircleTrajectory(**CIRCLE)
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = []
    try:
        nodes.append(ContourEvaluatorNode(context=ros_context))
        for axis, (kpp, kvp, kvi) in GAINS.items():
            overrides = [Parameter('axis', value=axis), Parameter('kpp', value=kpp),
                         Parameter('kvp', value=kvp), Parameter('kvi', value=kvi)]
            nodes.append(AxisSimNode(context=ros_context, namespace=axis,
                                     cli_args=AXIS_SETPOINT_REMAP, parameter_overrides=overrides))
        listener = rclpy.create_node('chain_test_listener', context=ros_context)
        nodes.append(listener)
        results = []
        listener.create_subscription(interfaces.ContourResult, '/contour_result',
                                     results.append, DATA_QOS)
        nodes.append(TrajectoryNode(context=ros_context, parameter_overrides=[
            *(Parameter(name, value=value) for name, value in CIRCLE.items()),
            Parameter('real_time_factor', value=0.0),
            Parameter('samples_per_message', value=10)]))
        for node in nodes:
            executor.add_node(node)
        for _ in range(MAX_SPINS):
            if len(results) >= PERIODS:
                break
            executor.spin_once(timeout_sec=0.01)

        assert [r.period_index for r in results[:PERIODS]] == list(range(PERIODS))
        for period, result in enumerate(results[:PERIODS]):
            assert result.valid, result.reason
            assert result.window_id == 0 and result.gains_constant
            assert result.first_seq == circle.circle_start_seq \
                + period * circle.samples_per_period
            assert result.sample_count == circle.samples_per_period
            for axis, gains in zip('xy', (result.gains_x, result.gains_y)):
                assert (gains.kpp, gains.kvp, gains.kvi) == GAINS[axis]
            assert np.isfinite(result.fitness) and result.fitness > 0.0
            # The axes report their table position too: the ground truth at the table.
            assert np.isfinite(result.table_fitness) and result.table_fitness > 0.0
            assert result.table_contour_error_max >= result.table_contour_error_rms > 0.0
            assert result.table_fitness != result.fitness
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
