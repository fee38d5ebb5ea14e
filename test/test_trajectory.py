"""Tests of the circle trajectory core (no ROS)."""

import math

import numpy as np
import pytest

from xy_tune_common.param_spec import field_specs, from_mapping
from servo_axis_sim.trajectory import CircleTrajectory, TrajectoryBlock

# A short circle keeps every test fast: R = 2 mm at 600 mm/min is 1257 samples per period.
SHORT = CircleTrajectory(radius=2.0, center_x=5.0, center_y=-3.0, feed=600.0,
                         lead_in_time=0.2)


def whole_run(trajectory: CircleTrajectory, periods: float = 1.5) -> TrajectoryBlock:
    count = trajectory.circle_start_seq + int(periods * trajectory.samples_per_period)
    return trajectory.samples(0, count)


def test_period_is_an_integer_number_of_samples_and_speed_matches_it():
    trajectory = CircleTrajectory()
    assert trajectory.samples_per_period == 6283
    period_time = trajectory.samples_per_period * trajectory.sample_period
    np.testing.assert_allclose(trajectory.speed * period_time, 2 * math.pi * trajectory.radius)
    np.testing.assert_allclose(trajectory.speed, trajectory.feed / 60.0, rtol=1e-4)
    assert trajectory.circle_start_seq == 500


def test_starts_at_rest_at_the_start_point():
    block = SHORT.samples(0, 3)
    assert (block.x[0], block.y[0]) == pytest.approx(SHORT.start_point)
    assert SHORT.start_point == (7.0, -3.0)
    assert block.vx[0] == 0.0 and block.vy[0] == 0.0
    assert block.ax[0] == 0.0 and block.ay[0] == 0.0
    assert block.period_index == -1 and block.phase == 0.0


def test_every_sample_lies_on_the_circle():
    block = whole_run(SHORT)
    radius = np.hypot(block.x - SHORT.center_x, block.y - SHORT.center_y)
    np.testing.assert_allclose(radius, SHORT.radius, rtol=1e-12)


def test_constant_speed_after_lead_in_and_smooth_ramp_before():
    block = whole_run(SHORT)
    speed = np.hypot(block.vx, block.vy)
    start = SHORT.circle_start_seq
    np.testing.assert_allclose(speed[start:], SHORT.speed, rtol=1e-12)
    assert np.all(np.diff(speed[:start + 1]) >= 0.0)
    centripetal = np.hypot(block.ax, block.ay)[start:]
    np.testing.assert_allclose(centripetal, SHORT.speed ** 2 / SHORT.radius, rtol=1e-12)


def test_velocity_and_acceleration_are_derivatives_of_position():
    block = whole_run(SHORT)
    ts = SHORT.sample_period
    for pos, vel, acc in ((block.x, block.vx, block.ax), (block.y, block.vy, block.ay)):
        central_velocity = (pos[2:] - pos[:-2]) / (2 * ts)
        central_accel = (vel[2:] - vel[:-2]) / (2 * ts)
        # Central differences are second order: the error scales with Ts^2 * jerk.
        np.testing.assert_allclose(central_velocity, vel[1:-1], atol=1e-4 * SHORT.speed)
        np.testing.assert_allclose(central_accel, acc[1:-1], atol=2e-3 * SHORT.speed ** 2
                                   / SHORT.radius)


def test_acceleration_and_jerk_are_continuous_and_bounded():
    block = whole_run(SHORT)
    ts = SHORT.sample_period
    speed = SHORT.speed
    lead = SHORT.circle_start_seq * ts
    tangential_accel = 1.875 * speed / lead
    tangential_jerk = 10.0 / math.sqrt(3.0) * speed / lead ** 2
    accel_bound = tangential_accel + speed ** 2 / SHORT.radius
    jerk_bound = tangential_jerk + 3 * speed * tangential_accel / SHORT.radius \
        + speed ** 3 / SHORT.radius ** 2
    accel = np.hypot(block.ax, block.ay)
    jerk = np.hypot(np.diff(block.ax), np.diff(block.ay)) / ts
    assert accel.max() <= accel_bound
    assert jerk.max() <= jerk_bound
    # Continuity: no acceleration step larger than the jerk bound allows in one sample, at the
    # start and at the hand-over to constant speed in particular.
    start = SHORT.circle_start_seq
    for index in (0, start - 1, start):
        assert jerk[index] <= jerk_bound
    # Jerk itself continuous (quintic ramp): jerk changes by a small amount per sample.
    snap = np.abs(np.diff(jerk))
    assert snap.max() < 0.05 * jerk_bound


@pytest.mark.parametrize('direction, sign', [('ccw', 1.0), ('cw', -1.0)])
def test_direction_of_travel(direction, sign):
    trajectory = CircleTrajectory(radius=2.0, direction=direction, lead_in_time=0.2)
    assert trajectory.direction_sign == sign
    block = whole_run(trajectory)
    rel_x = block.x - trajectory.center_x
    rel_y = block.y - trajectory.center_y
    angular_momentum = rel_x * block.vy - rel_y * block.vx
    assert np.all(np.sign(angular_momentum[1:]) == sign)
    # Just after the start at angle 0 the table moves towards +Y (ccw) or -Y (cw).
    assert np.sign(block.y[10] - block.y[0]) == sign


def test_blocks_concatenate_to_one_long_block():
    whole = whole_run(SHORT)
    sizes = [1, 7, 200, 93, 1, 500, 1000, 62]
    first = 0
    pieces = []
    for size in sizes:
        pieces.append(SHORT.samples(first, size))
        first += size
    for name in ('x', 'y', 'vx', 'vy', 'ax', 'ay'):
        joined = np.concatenate([getattr(piece, name) for piece in pieces])
        np.testing.assert_array_equal(joined, getattr(whole, name)[:first])


def test_stream_is_exactly_periodic_far_into_the_run():
    spp = SHORT.samples_per_period
    start = SHORT.circle_start_seq
    first = SHORT.samples(start + 3, 50)
    later = SHORT.samples(start + 3 + 10_000 * spp, 50)
    np.testing.assert_array_equal(first.x, later.x)
    np.testing.assert_array_equal(first.ay, later.ay)
    assert later.period_index == 10_000 and first.period_index == 0
    assert later.phase == first.phase


def test_period_index_and_phase():
    spp = SHORT.samples_per_period
    start = SHORT.circle_start_seq
    seqs = np.array([0, start - 1, start, start + spp - 1, start + spp, start + 5 * spp + 2])
    np.testing.assert_array_equal(SHORT.period_index(seqs), [-1, -1, 0, 0, 1, 5])
    assert SHORT.period_index(start) == 0
    block = SHORT.samples(start, 1)
    assert block.period_index == 0
    np.testing.assert_allclose(block.phase, SHORT.circle_start_angle % (2 * math.pi))
    np.testing.assert_allclose(
        np.arctan2(block.y[0] - SHORT.center_y, block.x[0] - SHORT.center_x) % (2 * math.pi),
        block.phase)


def test_invalid_values_are_refused_with_a_reason():
    with pytest.raises(ValueError, match='radius'):
        CircleTrajectory(radius=-1.0)
    with pytest.raises(ValueError, match='direction'):
        CircleTrajectory(direction='up')
    with pytest.raises(ValueError, match='feed'):
        CircleTrajectory(feed=float('nan'))
    with pytest.raises(ValueError, match='samples'):
        CircleTrajectory(radius=0.1, feed=60000.0)
    with pytest.raises(ValueError, match='first_seq'):
        SHORT.samples(-1, 10)
    assert from_mapping(CircleTrajectory, {'radius': 25}).radius == 25.0


def test_every_geometry_parameter_is_read_only():
    # Every consumer has the geometry of the running circle: it is fixed while the node runs.
    specs = field_specs(CircleTrajectory)
    assert set(specs) == {'radius', 'center_x', 'center_y', 'feed', 'direction',
                          'sample_period', 'lead_in_time'}
    assert all(param.read_only for _, param in specs.values())
