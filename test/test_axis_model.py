"""Pure-core tests of the feed-axis model (no ROS)."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize

from servo_axis_sim.axis_model import (AxisParameters, AxisSimulator, _C_BM, _C_BT, _C_FCT, _C_FST,
                                       _C_TCM, _C_TSM, _C_V0T, _C_VST, _C_W0M, _C_WSM, _friction)
from servo_axis_sim.table_config import default_config_path, load_table_config
from servo_axis_sim.trajectory import CircleTrajectory

SHORT_CIRCLE = CircleTrajectory(radius=2.0, feed=600.0, lead_in_time=0.1)


def circle_commands(samples=600):
    """Return X commands (x, v, a) of a short circle, shape (samples,) each."""
    block = SHORT_CIRCLE.samples(0, samples)
    return block.x, block.vx, block.ax


HEAVY_TABLE_X = dict(motor_inertia=1.0e-3, screw_inertia=8.1e-4, table_mass=150.0,
                     screw_lead=10.0, axial_stiffness=150.0, torque_constant=100.0)
"""The heavy table's X axis (docs/plant.md §2: E = 1.38e-5 V*s^2/mm, first axial mode 175 Hz)."""


@pytest.mark.parametrize('plant', [{}, HEAVY_TABLE_X], ids=['defaults', 'heavy'])
def test_plant_constant_and_axial_mode_follow_their_formulas(plant):
    params = AxisParameters(**plant)
    # rg = lead / 2 pi [m/rad]; J = J1 + m rg^2; E = J / (rg[mm/rad] Kt) (the paper's eq. 2);
    # f = sqrt(k (1/m + rg^2/J1)) / 2 pi. Leaving the table out of J is -17 % on the heavy
    # table, halving k -29 % on f: the 1e-5..1e-4 and 100..400 Hz bands this replaces let
    # both through.
    rg = params.screw_lead * 1e-3 / (2.0 * np.pi)
    motor_side = params.motor_inertia + params.screw_inertia
    inertia = motor_side + params.table_mass * rg ** 2
    assert params.plant_constant() == pytest.approx(
        inertia / (rg * 1e3 * params.torque_constant), rel=1e-12)
    assert params.axial_mode_frequency() == pytest.approx(
        np.sqrt(params.axial_stiffness * 1e6 * (1.0 / params.table_mass + rg ** 2 / motor_side))
        / (2.0 * np.pi), rel=1e-12)
    if plant:
        # The same numbers by hand: J = 1.81e-3 + 150 * (1.5915e-3)^2 = 2.18995e-3 kg*m^2.
        assert params.plant_constant() == pytest.approx(2.18995e-3 / (1.59155 * 100.0),
                                                        rel=1e-4)
        assert params.axial_mode_frequency() == pytest.approx(175.06, rel=1e-4)


def test_feedforward_gains_follow_the_mode():
    params = AxisParameters()
    kvf, kaf = params.feedforward_gains()
    assert kvf == 1.0
    assert kaf == pytest.approx(params.plant_constant())
    assert dataclasses.replace(params, feedforward_mode='off').feedforward_gains() == (0.0, 0.0)
    manual = dataclasses.replace(params, feedforward_mode='manual', kvf=0.5, kaf=1e-5)
    assert manual.feedforward_gains() == (0.5, 1e-5)


def test_parameters_refuse_out_of_range_values():
    with pytest.raises(ValueError, match='table_mass'):
        AxisParameters(table_mass=-1.0)
    with pytest.raises(ValueError, match='position_feedback'):
        AxisParameters(position_feedback='tachometer')
    # An unquoted `feedforward_mode: off` in a YAML parameters file arrives as False.
    with pytest.raises(ValueError, match="feedforward_mode .* quote the value"):
        AxisParameters(feedforward_mode=False)


def test_batch_and_single_axis_stepping_are_identical():
    gains = np.array([[460.0, 0.03, 0.6], [300.0, 0.045, 0.0], [100.0, 0.02, 1.0]])
    x, v, a = circle_commands()
    batch = AxisSimulator(AxisParameters(), batch_size=3)
    batch.set_gains(gains)
    batch.reset(x[0])
    batch_trace = batch.run(x, v, a)
    for row, row_gains in enumerate(gains):
        single = AxisSimulator(AxisParameters())
        single.set_gains(row_gains)
        single.reset(x[0])
        first = single.run(x[:250], v[:250], a[:250])
        second = single.run(x[250:], v[250:], a[250:])
        np.testing.assert_array_equal(
            batch_trace.feedback_position[row],
            np.concatenate([first.feedback_position[0], second.feedback_position[0]]))
        np.testing.assert_array_equal(
            batch_trace.drive_output[row],
            np.concatenate([first.drive_output[0], second.drive_output[0]]))


def test_axes_that_trip_in_a_batch_leave_the_others_as_if_each_ran_alone():
    # The kernel steps the batch's axes interleaved, sub-step by sub-step: an axis that trips
    # in the middle of a sample (a non-finite command: at its first sub-step) or at its end (a
    # following error too large) must stop there without touching the other axes' state.
    params = AxisParameters(transport_delay=True)
    gains = np.array([[460.0, 0.03, 0.6], [300.0, 0.045, 0.0], [1.0, 0.001, 0.0],
                      [200.0, 0.02, 1.0]])
    x, v, a = (np.tile(c, (4, 1)) for c in circle_commands())
    x[1, 300:] = np.nan
    batch = AxisSimulator(params, batch_size=4)
    batch.set_gains(gains)
    batch.reset(x[0, 0])
    batch_trace = batch.run(x, v, a)
    assert batch_trace.trip_reason[0] == batch_trace.trip_reason[3] == ''
    assert 'non-finite' in batch_trace.trip_reason[1]
    assert 'following error' in batch_trace.trip_reason[2]
    for row, row_gains in enumerate(gains):
        single = AxisSimulator(params)
        single.set_gains(row_gains)
        single.reset(x[0, 0])
        trace = single.run(x[row], v[row], a[row])
        for name in ('feedback_position', 'velocity', 'drive_output', 'table_position'):
            np.testing.assert_array_equal(getattr(batch_trace, name)[row],
                                          getattr(trace, name)[0])
        assert batch_trace.trip_reason[row] == trace.trip_reason[0]


def test_per_axis_commands_equal_shared_commands():
    x, v, a = circle_commands(300)
    shared = AxisSimulator(AxisParameters(), batch_size=2)
    shared.reset(x[0])
    per_axis = AxisSimulator(AxisParameters(), batch_size=2)
    per_axis.reset(x[0])
    np.testing.assert_array_equal(
        shared.run(x, v, a).feedback_position,
        per_axis.run(np.tile(x, (2, 1)), np.tile(v, (2, 1)), np.tile(a, (2, 1)))
        .feedback_position)


@pytest.mark.parametrize('position', [0.0, 12.5])
def test_at_rest_without_noise_stays_at_rest(position):
    sim = AxisSimulator(AxisParameters())
    sim.reset(position)
    n = 200
    trace = sim.run(np.full(n, position), np.zeros(n), np.zeros(n))
    np.testing.assert_allclose(trace.table_position, position, atol=1e-9)
    np.testing.assert_allclose(trace.velocity, 0.0, atol=1e-6)
    assert not trace.tripped[0]


def test_rigid_frictionless_axis_follows_a_ramp_with_the_velocity_lag():
    params = AxisParameters(compliant_screw=False, motor_coulomb_friction=0.0,
                            motor_viscous_friction=0.0, table_coulomb_friction=0.0,
                            table_viscous_friction=0.0, feedforward_mode='off', kvi=0.0,
                            transport_delay=False)
    sim = AxisSimulator(params)
    sim.reset(0.0)
    n = 400
    speed = 10.0
    t = np.arange(n) * 1e-3
    trace = sim.run(speed * t, np.full(n, speed), np.zeros(n))
    # P position loop, P velocity loop on a rigid plant: ramp error v/kpp in steady state.
    # Met to 3e-4 (the 9.5 nm encoder count against the 21.7 um lag at the default kpp).
    np.testing.assert_allclose(trace.following_error[0, -50:], speed / params.kpp, rtol=2e-3)


def _smoothed_friction(speed, coulomb, ratio, stribeck_speed, smoothing_speed, viscous):
    """The friction law of docs/plant.md §1, written out: Stribeck level times tanh sign."""
    level = coulomb * (1.0 + (ratio - 1.0) * np.exp(-(speed / stribeck_speed) ** 2))
    return level * np.tanh(speed / smoothing_speed) + viscous * speed


@pytest.mark.parametrize('compliant', [False, True], ids=['rigid', 'compliant'])
def test_an_axis_pushed_below_breakaway_creeps_at_the_speed_where_friction_balances(compliant):
    # The smoothed friction makes a push below breakaway a slow creep at the speed where
    # friction equals the torque. The mechanics take the friction implicitly (linearised with
    # its slope): with a smoothing 20 times stiffer than the default and the guideways' friction
    # dominating (motor Coulomb torque 0.024 N*m < rg * 25 N = 0.040 N*m), an explicit or
    # wrongly signed slope makes the creep chatter (seen: +-57 mm/s for a 0.4 um/s creep).
    params = AxisParameters(compliant_screw=compliant, motor_coulomb_friction=0.024,
                            friction_smoothing_velocity=1e-3, kpp=1.0, kvp=0.001, kvi=0.0,
                            feedforward_mode='off')
    rg_mm, rg = params.transmission_ratio, params.transmission_ratio_m
    torque = 0.5 * (params.motor_coulomb_friction + rg * params.table_coulomb_friction)

    def friction_torque(table_speed_mm_s):
        motor = _smoothed_friction(table_speed_mm_s / rg_mm, params.motor_coulomb_friction,
                                   params.stribeck_ratio, params.stribeck_velocity / rg_mm,
                                   params.friction_smoothing_velocity / rg_mm,
                                   params.motor_viscous_friction)
        table = _smoothed_friction(table_speed_mm_s * 1e-3, params.table_coulomb_friction,
                                   params.stribeck_ratio, params.stribeck_velocity * 1e-3,
                                   params.friction_smoothing_velocity * 1e-3,
                                   params.table_viscous_friction)
        return motor + rg * table
    creep = scipy.optimize.brentq(lambda v: friction_torque(v) - torque, 0.0, 1.0, xtol=1e-15)
    sim = AxisSimulator(params)
    sim.reset(0.0)
    n, substeps = 3000, params.loop_rate_multiple
    trace = sim.run(np.zeros(n), np.zeros(n), np.zeros(n),
                    excitation=np.full(n * substeps, torque / params.torque_constant),
                    record=True)
    table_speed = np.diff(trace.drive_rate.table_position[0]) / trace.drive_rate.drive_period
    # Every sub-step of the second half of the run, encoder-count kicks of the loop included:
    # the friction, linearized once per 125 us drive cycle (MECHANICS_STEPS = 1), answers a
    # kick within 4 % on the rigid axis (0.7 % at 4 mechanics steps a cycle); a wrong slope
    # chatters by orders of magnitude.
    settled = table_speed[-n * substeps // 2:]
    np.testing.assert_allclose(settled, creep, rtol=0.05)
    assert np.median(settled) == pytest.approx(creep, rel=2e-3)


def test_set_gains_refuses_bad_values_and_changes_nothing():
    sim = AxisSimulator(AxisParameters(), batch_size=2)
    before = sim.gains
    with pytest.raises(ValueError, match='kpp must be finite'):
        sim.set_gains([np.nan, 0.03, 0.6])
    with pytest.raises(ValueError, match='kvp = 0.5 is above its maximum'):
        sim.set_gains([[460.0, 0.03, 0.6], [460.0, 0.5, 0.6]])
    with pytest.raises(ValueError, match='kvi = -1.0 is below its minimum'):
        sim.set_gains([460.0, 0.03, -1.0])
    with pytest.raises(ValueError, match='shape'):
        sim.set_gains([460.0, 0.03])
    np.testing.assert_array_equal(sim.gains, before)
    sim.set_gains([[100.0, 0.02, 0.0], [200.0, 0.04, 1.0]])
    np.testing.assert_array_equal(sim.gains, [[100.0, 0.02, 0.0], [200.0, 0.04, 1.0]])


def test_following_error_trip_holds_and_reset_recovers():
    sim = AxisSimulator(AxisParameters(), batch_size=2)
    sim.reset(0.0)
    n = 100
    step = np.full((2, n), 0.0)
    step[1] = 5.0  # a 5 mm step on axis 1 exceeds the 1 mm following-error limit at once
    trace = sim.run(step, np.zeros((2, n)), np.zeros((2, n)))
    assert list(trace.tripped) == [False, True]
    assert trace.trip_reason == ['', 'following error above max_following_error']
    held = trace.feedback_position[1]
    np.testing.assert_array_equal(held[1:], held[1])
    more = sim.run(step, np.zeros((2, n)), np.zeros((2, n)))
    np.testing.assert_array_equal(more.feedback_position[1], held[-1])
    sim.reset([0.0, 5.0])
    assert not sim.tripped.any()
    assert sim.trip_reasons == ['', '']
    after = sim.run(step, np.zeros((2, n)), np.zeros((2, n)))
    assert not after.tripped.any()
    np.testing.assert_allclose(after.table_position[1], 5.0, atol=1e-6)


def test_non_finite_command_trips():
    sim = AxisSimulator(AxisParameters())
    sim.reset(0.0)
    x = np.zeros(10)
    x[3] = np.nan
    trace = sim.run(x, np.zeros(10), np.zeros(10))
    assert trace.trip_reason == ['non-finite state']


def test_saturation_held_too_long_trips():
    params = AxisParameters(max_following_error=1000.0, max_velocity=1e5)
    sim = AxisSimulator(params)
    sim.reset(0.0)
    n = 400
    trace = sim.run(np.full(n, 500.0), np.zeros(n), np.zeros(n))
    assert trace.trip_reason == ['drive output saturated longer than max_saturation_time']
    assert np.max(np.abs(trace.drive_output)) == pytest.approx(
        params.torque_limit / params.torque_constant)


def test_a_loop_chattering_between_the_torque_limits_trips_the_i2t_monitor():
    # On the heavy table kvp = 0.06 puts the velocity loop's crossover above the axial mode
    # (its cliff is kvp = 0.053, test_loop_margins.py): moving, the drive switches between
    # +-torque_limit every few drive cycles, never saturated for long.
    heavy = load_table_config(Path(__file__).resolve().parents[1] / 'config' / 'table_heavy.yaml')
    unstable = dataclasses.replace(heavy.x, kpp=500.0, kvp=0.06, kvi=1.0)
    n = 3000
    x = 5.0 * 1e-3 * np.arange(n)
    runs = {}
    for monitor in (unstable.max_rms_torque, 0.0):
        sim = AxisSimulator(dataclasses.replace(unstable, max_rms_torque=monitor))
        sim.reset(0.0)
        runs[monitor] = sim.run(x, np.full(n, 5.0), np.zeros(n))
    unmonitored = runs[0.0]
    assert not unmonitored.tripped[0]
    limit = unstable.torque_limit / unstable.torque_constant
    at_limit = np.isclose(np.abs(unmonitored.drive_output[0, n // 2:]), limit)
    assert 0.1 < at_limit.mean() < 0.9
    assert runs[unstable.max_rms_torque].trip_reason == [
        'RMS motor torque above max_rms_torque (I2t overload)']


def test_measurement_noise_is_seeded_by_the_injected_generator():
    params = AxisParameters(measurement_noise=1e-4)
    x, v, a = circle_commands(200)
    runs = []
    for seed in (7, 7, 8):
        sim = AxisSimulator(params, rng=np.random.default_rng(seed))
        sim.reset(x[0])
        runs.append(sim.run(x, v, a).feedback_position)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    with pytest.raises(ValueError, match='rng'):
        AxisSimulator(params)


def test_linear_scale_feedback_reports_the_table():
    params = AxisParameters(position_feedback='linear_scale', scale_resolution=0.0, kpp=50.0)
    x, v, a = circle_commands(300)
    sim = AxisSimulator(params)
    sim.reset(x[0])
    trace = sim.run(x, v, a)
    np.testing.assert_array_equal(trace.feedback_position, trace.table_position)


@pytest.mark.parametrize('table_file', ['table.yaml', 'table_heavy.yaml'])
def test_the_friction_cut_offs_change_no_bit_of_the_friction_on_the_shipped_tables(table_file):
    # The kernel leaves the Stribeck term out where (v/vs)^2 >= 100 and takes tanh as +-1
    # where |v/v0| >= 20 (axis_model.STRIBECK_CUTOFF, TANH_SATURATION): the friction and its
    # slope must be those of the full formula, bit for bit, at every speed of a circle and
    # beyond, for the motor and the table side of both axes of both shipped tables.
    table = load_table_config(default_config_path().parent / table_file)
    for params in (table.x, table.y):
        const = AxisSimulator._constants(params, 1e-3)
        sides = ((const[_C_TCM], const[_C_TSM], const[_C_WSM], const[_C_W0M], const[_C_BM]),
                 (const[_C_FCT], const[_C_FST], const[_C_VST], const[_C_V0T], const[_C_BT]))
        for coulomb, static, stribeck, smoothing, viscous in sides:
            speeds = np.concatenate([np.linspace(0.0, 300.0, 6001) * stribeck,
                                     np.geomspace(1e-9, 1e3, 500) * stribeck])
            for speed in np.concatenate([speeds, -speeds]):
                ratio = speed / stribeck
                decay = math.exp(-ratio * ratio)
                level = coulomb + (static - coulomb) * decay
                level_slope = -(static - coulomb) * decay * 2.0 * ratio / stribeck
                sign = math.tanh(speed / smoothing)
                sign_slope = (1.0 - sign * sign) / smoothing
                slope = level_slope * sign + level * sign_slope + viscous
                assert _friction(speed, coulomb, static, stribeck, smoothing, viscous) \
                    == (level * sign, max(slope, 0.0) - viscous), speed


def test_each_axis_of_a_batch_gets_its_own_row_of_the_excitation():
    # Shared commands with per-axis excitation: before, every axis got the first row's signal.
    params = AxisParameters()
    samples = 200
    excitation = np.random.default_rng(3).standard_normal(
        (2, samples * params.loop_rate_multiple))
    zeros = np.zeros(samples)
    batch = AxisSimulator(params, batch_size=2)
    traces = batch.run(zeros, zeros, zeros, excitation=excitation, record=True)
    for row in range(2):
        single = AxisSimulator(params).run(zeros, zeros, zeros, excitation=excitation[row],
                                           record=True)
        np.testing.assert_array_equal(traces.drive_rate.applied_output[row],
                                      single.drive_rate.applied_output[0])
        np.testing.assert_array_equal(traces.velocity[row], single.velocity[0])


@pytest.mark.parametrize('excite, record', [(True, False), (False, True), (True, True)])
def test_a_run_with_excitation_or_records_leaves_the_next_runs_as_they_were(excite, record):
    # run() sets the kernel's excite/record flags on a copy: a plain run after one with a test
    # signal or records must neither be excited nor record, and records only come when asked.
    params = AxisParameters()
    x, v, a = circle_commands(300)
    plain = AxisSimulator(params)
    plain.reset(x[0])
    expected = plain.run(x, v, a)
    assert expected.drive_rate is None
    sim = AxisSimulator(params)
    sim.reset(x[0])
    sim.run(x[:1], v[:1], a[:1], record=record,
            excitation=np.ones(params.loop_rate_multiple) if excite else None)
    sim.reset(x[0])
    again = sim.run(x, v, a)
    assert again.drive_rate is None
    np.testing.assert_array_equal(again.feedback_position, expected.feedback_position)


@pytest.mark.parametrize('shape', [(3, 80), (80, 2), (1, 79), (2, 2, 80)])
def test_an_excitation_of_the_wrong_shape_is_refused_with_the_shapes_it_needs(shape):
    params = AxisParameters()
    sim = AxisSimulator(params, batch_size=2)
    with pytest.raises(ValueError, match=r'excitation must have shape \(80,\) or \(2, 80\), '
                                         r'got \(' + ', '.join(map(str, shape))):
        sim.run(np.zeros(10), np.zeros(10), np.zeros(10), excitation=np.zeros(shape))


def test_one_excitation_row_is_shared_by_every_axis_of_a_batch():
    params = AxisParameters()
    zeros = np.zeros(10)
    signal = np.random.default_rng(4).standard_normal(10 * params.loop_rate_multiple)
    shared = AxisSimulator(params, batch_size=2).run(zeros, zeros, zeros, excitation=signal)
    alone = AxisSimulator(params).run(zeros, zeros, zeros, excitation=signal)
    for row in range(2):
        np.testing.assert_array_equal(shared.drive_output[row], alone.drive_output[0])
