"""
The node-level settings of the simulator nodes, as pure dataclasses (no ROS import).

The ``axis_sim`` and ``trajectory`` nodes declare these fields as ROS parameters beside their
cores' (:class:`~servo_axis_sim.axis_model.AxisParameters`,
:class:`~servo_axis_sim.trajectory.CircleTrajectory`); the offline twin and ``xy_tune`` read the
same names from a params file (:mod:`servo_axis_sim.table_config`), so a file written from the
live nodes' parameters is a valid table for both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from xy_tune_common.param_spec import spec

MOVING_PATH_REFUSAL = 'the axis follows a moving path'
"""How an axis node's measurement refusal while setpoints still arrive begins: a client asks
again once the path stands (the axis counts as at standstill a while after the last block)."""

TRAJECTORY_LIST_PARAMETERS = ('axis_nodes', 'axis_feedback_topics')
"""The trajectory node's string-array parameters (the nodes and topics it waits for)."""


@dataclass(frozen=True)
class AxisNodeSettings:
    """Node-level settings of an axis node; the field names are ROS parameters."""

    axis: str = field(default='x', metadata=spec(
        'Which axis of the table this node simulates (selects the setpoint fields)', '',
        choices=('x', 'y'), read_only=True))
    feedback_reliability: str = field(default='reliable', metadata=spec(
        'Reliability QoS of the axis_feedback publisher', '',
        choices=('reliable', 'best_effort'), read_only=True))
    fault_drop_fraction: float = field(default=0.0, metadata=spec(
        'Test fault: fraction of feedback messages silently not published', '-', 0.0, 1.0))
    fault_seed: int = field(default=0, metadata=spec(
        'Seed of the random generator that picks the dropped feedback messages', '-',
        0, 2 ** 31 - 1, read_only=True))


@dataclass(frozen=True)
class PublishingSettings:
    """How the setpoint stream is paced; the field names are ROS parameters of the node."""

    real_time_factor: float = field(default=1.0, metadata=spec(
        'Simulated time per wall-clock time: 1 = 1 kHz in real time, > 1 faster, 0 = as fast '
        'as the axes answer (flow control)', '-', 0.0, 1000.0))
    samples_per_message: int = field(default=1, metadata=spec(
        'Consecutive samples carried by one PathSetpoint message', 'samples', 1, 10000))
    max_blocks_in_flight: int = field(default=4, metadata=spec(
        'With real_time_factor 0: most published blocks not yet answered by the slowest axis',
        'blocks', 1, 1000))
    flow_control_timeout: float = field(default=2.0, metadata=spec(
        'With real_time_factor 0: publish the next block anyway (with a warning) after this '
        'long without any answer', 's', 0.1, 3600.0))
    publish_clock: bool = field(default=False, metadata=spec(
        'Publish /clock (rosgraph_msgs/Clock) with the simulated time of the newest sample', ''))
    pace_by_demand: bool = field(default=False, metadata=spec(
        'With real_time_factor 0: sample 0 waits for the evaluator\'s first sample_demand, '
        'and once the lead-in and circle period 0 are out no sample goes beyond the last one '
        'it needs, so simulated time stands still while nobody needs samples', ''))
    hold: bool = field(default=False, metadata=spec(
        'Publish no setpoint while true: the axes stand at their last setpoint (what a drive '
        'measurement needs); false again continues the path at the next sample', ''))
