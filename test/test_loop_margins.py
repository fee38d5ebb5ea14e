"""Tests of the linearized axis loops and their stability margins (no ROS)."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from servo_axis_sim import model_margins as mm

from servo_model import loop_margins as lm
from servo_axis_sim.axis_model import AxisSimulator
from servo_axis_sim.table_config import load_table_config

CONFIG = Path(__file__).resolve().parents[1] / 'config'
LIGHT = load_table_config(CONFIG / 'table.yaml')
HEAVY = load_table_config(CONFIG / 'table_heavy.yaml')
AXES = {'light x': LIGHT.x, 'light y': LIGHT.y, 'heavy x': HEAVY.x, 'heavy y': HEAVY.y}

LINEAR = dict(motor_coulomb_friction=0.0, table_coulomb_friction=0.0, motor_encoder_counts=0,
              scale_resolution=0.0, torque_limit=0.0, max_rms_torque=0.0)
"""Friction, quantization, saturation and the I2t monitor off: the simulator is linear."""

LIGHT_SCALE = 2.0
"""The light table's cliffs lie above kvp's hard limit 0.1; torque_constant x 2 with kvp and
kvi / 2 is exactly the same loop (only kvp * Kt and kvi * Kt enter) with the cliff in range."""


def rigid_plant_constant(params):
    """Return ``E = J / (rg Kt)`` [V*s^2/mm] from inertias, lead, mass and torque constant."""
    rg_m = params.screw_lead * 1e-3 / (2.0 * math.pi)
    inertia = params.motor_inertia + params.screw_inertia + params.table_mass * rg_m ** 2
    return inertia / (rg_m * 1e3 * params.torque_constant)


def simulated_instability(params, kpp, kvps, kvi, samples=500):
    """Return whether the linear simulated axis diverges from a 1 um step, per kvp (K,)."""
    sim = AxisSimulator(params, batch_size=len(kvps))
    sim.set_gains(np.column_stack([np.full(len(kvps), kpp), kvps, np.full(len(kvps), kvi)]))
    sim.reset(0.0)
    zeros = np.zeros(samples)
    trace = sim.run(np.full(samples, 1e-3), zeros, zeros)
    change = np.abs(np.diff(trace.drive_output, axis=1))
    early = change[:, 50:150].max(axis=1)
    late = change[:, -100:].max(axis=1)
    # A diverging axis trips the runaway or following-error monitor, or is still growing.
    return trace.tripped | (late > early)


def simulated_cliff(params, kpp, kvi, kvps):
    """Return the kvp interval in which the simulated axis turns unstable."""
    unstable = simulated_instability(params, kpp, kvps, kvi)
    assert not unstable[0] and unstable[-1], 'no stability cliff in the kvp grid'
    first = int(np.argmax(unstable))
    assert unstable[first:].all(), 'the simulated axis is not unstable above its cliff'
    return kvps[first - 1], kvps[first]


@pytest.mark.parametrize('name', list(AXES))
def test_predicted_cliff_is_within_10_percent_of_the_simulated_one(name):
    params = dataclasses.replace(AXES[name], **LINEAR)
    kpp, kvi = params.kpp, params.kvi
    predicted_own = mm.axis_velocity_loop_cliff(params, kpp, kvi)
    scale = LIGHT_SCALE if name.startswith('light') else 1.0
    if scale != 1.0:
        # The light table's cliff is above the hard limit: the whole kvp range is stable.
        assert predicted_own > 0.1
        assert mm.axis_margins(params, (kpp, 0.1, kvi)).velocity_loop.gain_margin_db > 0.0
        assert not simulated_instability(params, kpp, np.array([0.1]), kvi)[0]
        params = dataclasses.replace(params, torque_constant=params.torque_constant * scale)
        kvi = kvi / scale
    predicted = mm.axis_velocity_loop_cliff(params, kpp, kvi)
    assert predicted * scale == pytest.approx(predicted_own, rel=1e-4)
    low, high = simulated_cliff(params, kpp, kvi, np.geomspace(0.02, 0.1, 161))
    simulated = 0.5 * (low + high)
    assert abs(predicted - simulated) < 0.1 * simulated, (predicted, low, high)


@pytest.mark.parametrize('name', ['heavy x', 'heavy y'])
def test_cliff_is_where_the_closed_loop_eigenvalues_leave_the_unit_circle(name):
    params = AXES[name]
    cliff = mm.axis_velocity_loop_cliff(params)
    below = mm.closed_loop_spectral_radius(params, (params.kpp, 0.995 * cliff, params.kvi))
    above = mm.closed_loop_spectral_radius(params, (params.kpp, 1.005 * cliff, params.kvi))
    assert below < 1.0 < above


def test_a_p_velocity_loop_is_judged_on_the_motion_not_on_its_idle_integral():
    # kvi = 0: the velocity integral accumulates but drives nothing, an eigenvalue of exactly
    # 1 that is no mode of the axis. The full matrix's other eigenvalues decide.
    params = load_table_config().x
    gains = (231.0, 0.038, 0.0)
    a_cl = mm.closed_loop_state_space(params, gains)[0]
    integral = a_cl.shape[0] - 3
    column = np.zeros(a_cl.shape[0])
    column[integral] = 1.0
    np.testing.assert_array_equal(a_cl[:, integral], column)
    eigenvalues = np.linalg.eigvals(a_cl)
    motion = np.delete(eigenvalues, np.argmin(np.abs(eigenvalues - 1.0)))
    assert np.max(np.abs(motion)) < 1.0
    assert mm.closed_loop_spectral_radius(params, gains) == pytest.approx(
        np.max(np.abs(motion)), rel=1e-9)
    # What an optimizer clipped to kvi = 0 proposes (a benchmark run's final Y gains): the
    # integral's eigenvalue rounds to just above 1, the motion is the same P loop's.
    assert mm.closed_loop_spectral_radius(params, (231.0, 0.038, 3.66e-15)) == pytest.approx(
        np.max(np.abs(motion)), rel=1e-6)
    # The simulated axis settles after a setpoint step with these gains (not a drift of 1).
    simulator = AxisSimulator(dataclasses.replace(params, kpp=gains[0], kvp=gains[1],
                                                  kvi=gains[2]))
    zeros = np.zeros(3000)
    trace = simulator.run(np.full(3000, 0.01), zeros, zeros)
    table = trace.table_position[0]
    assert not trace.tripped[0]
    # At rest within one encoder count over the last half second, near the setpoint.
    count = params.screw_lead / params.motor_encoder_counts
    assert abs(table[-1] - 0.01) < 0.01 and np.ptp(table[-500:]) <= count


def test_linear_model_steps_exactly_like_the_simulator():
    for extra in ({}, dict(compliant_screw=False),
                  dict(computation_delay=False, current_loop_bandwidth=0.0),
                  dict(position_feedback='linear_scale', kpp=50.0)):
        params = dataclasses.replace(HEAVY.y, **LINEAR, **extra)
        a, b, c = mm.closed_loop_state_space(params)
        samples, step, substeps = 120, 1e-3, params.loop_rate_multiple
        sim = AxisSimulator(params)
        sim.reset(0.0)
        zeros = np.zeros(samples)
        trace = sim.run(np.full(samples, step), zeros, zeros)
        state = np.zeros(a.shape[0])
        outputs = np.empty((samples, 3))
        for k in range(samples):
            start = 0.0 if k == 0 else step   # the drive ramps to each sample over its sub-steps
            for j in range(1, substeps + 1):
                state = a @ state + b * (start + (step - start) * j / substeps)
            outputs[k] = c @ state
        for column, reference in enumerate((trace.feedback_position[0], trace.drive_output[0],
                                            trace.table_position[0])):
            np.testing.assert_allclose(outputs[:, column], reference, rtol=0.0,
                                       atol=1e-11 * np.abs(reference).max())


def test_frequency_responses_match_the_closed_loop_state_space():
    params = HEAVY.x
    gains = (params.kpp, params.kvp, params.kvi)
    frequency = np.geomspace(2.0, 3000.0, 40)
    plant = mm.model_plant_response(params, frequency)
    loops = lm.loop_responses(plant, gains, computation_delay=True)
    a, b, c = mm.closed_loop_state_space(params, gains)
    z = np.exp(2j * np.pi * frequency * plant.drive_period)
    states = np.linalg.solve(z[:, None, None] * np.eye(a.shape[0]) - a,
                             np.broadcast_to(b[:, None], (z.size, a.shape[0], 1)))[..., 0]
    np.testing.assert_allclose(z * (states @ c[0]), loops.position_closed, rtol=1e-8)


@pytest.mark.parametrize('kvp', [0.002, 0.005, 0.01])
def test_rigid_velocity_loop_crosses_over_at_kvp_over_e(kvp):
    params = HEAVY.x.ideal()     # rigid, no friction, current-loop lag or computation delay
    expected = kvp / rigid_plant_constant(params) / (2.0 * math.pi)
    for alone in (True, False):
        margins = mm.axis_margins(params, (1.0, kvp, 0.0), velocity_loop_alone=alone)
        assert margins.velocity_loop.crossover_hz == pytest.approx(expected, rel=2e-3)


@pytest.mark.parametrize('kpp', [20.0, 50.0])
def test_position_loop_crosses_over_at_kpp_with_a_fast_velocity_loop(kpp):
    params = HEAVY.x.ideal()
    margins = mm.axis_margins(params, (kpp, 0.05, 0.0))
    assert margins.position_loop.crossover_hz == pytest.approx(kpp / (2.0 * math.pi), rel=1e-3)
    assert margins.position_loop.phase_margin_deg == pytest.approx(90.0, abs=1.0)


@pytest.mark.parametrize('name', list(AXES))
def test_margins_drop_as_kvp_rises(name):
    params = AXES[name]
    kvps = np.linspace(0.01, 0.1, 19)
    gains = np.column_stack([np.full(kvps.size, params.kpp), kvps, np.full(kvps.size, params.kvi)])
    batch = mm.axis_margins_batch(params, gains)
    gain_margin = np.array([m.velocity_loop.gain_margin_db for m in batch])
    phase_margin = np.array([m.velocity_loop.phase_margin_deg for m in batch])
    assert np.all(np.diff(gain_margin) < 0.0)
    assert np.all(np.diff(phase_margin[kvps >= 0.04]) < 0.0)
    for row, margins in zip(gains, batch):
        assert mm.axis_margins(params, row) == margins


def test_a_measured_plant_response_gives_the_same_margins():
    for params in AXES.values():
        model = mm.model_plant_response(params)
        measured = lm.PlantResponse(
            frequency_hz=model.frequency_hz.tolist(),
            motor_velocity=np.array(model.motor_velocity),
            position_feedback=np.array(model.position_feedback),
            drive_period=1e-3 / params.loop_rate_multiple)
        for gains in ((460.0, 0.03, 0.6), (500.0, 0.06, 1.0)):
            expected = mm.axis_margins(params, gains)
            assert lm.loop_margins(model, gains) == expected
            assert lm.loop_margins(measured, gains,
                                   computation_delay=params.computation_delay) == expected
            assert lm.velocity_loop_cliff(measured, gains[0], gains[2]) \
                == mm.axis_velocity_loop_cliff(params, gains[0], gains[2])


def test_no_crossover_gives_infinite_margins_and_plain_floats():
    frequency = lm.frequency_grid(1.25e-4, 500)
    flat = np.full(frequency.shape, 1.0 + 0.0j)   # a loop of constant, real gain
    plant = lm.PlantResponse(frequency_hz=frequency, motor_velocity=flat,
                             position_feedback=0.0 * flat)
    margins = lm.loop_margins(plant, (1.0, 0.5, 0.0), computation_delay=False)
    assert margins.velocity_loop.gain_margin_db == math.inf
    assert margins.velocity_loop.phase_margin_deg == math.inf
    assert math.isnan(margins.velocity_loop.crossover_hz)
    assert math.isnan(margins.velocity_loop.bandwidth_hz)   # |L / (1 + L)| = 1/3 throughout
    assert math.isnan(margins.position_loop.bandwidth_hz)   # no position feedback at all
    assert margins.position_loop.gain_margin_db == math.inf
    assert margins.velocity_loop.gain_crossovers_hz == ()
    result = mm.axis_margins(HEAVY.x).to_dict()
    assert set(result) == {'velocity_loop', 'position_loop'}
    for loop in result.values():
        crossovers = loop.pop('gain_crossovers_hz')
        assert crossovers and all(type(value) is float for value in crossovers)
        assert set(loop) == {'gain_margin_db', 'phase_margin_deg', 'crossover_hz',
                             'bandwidth_hz', 'phase_crossover_hz', 'sensitivity_peak'}
        assert all(type(value) is float and math.isfinite(value) for value in loop.values())


def test_plant_response_refuses_bad_arrays():
    frequency = lm.frequency_grid(1.25e-4, 100)
    ones = np.ones(frequency.shape, dtype=complex)
    with pytest.raises(ValueError, match='motor_velocity'):
        lm.PlantResponse(frequency_hz=frequency, motor_velocity=ones[:-1],
                         position_feedback=ones)
    with pytest.raises(ValueError, match='Nyquist'):
        lm.PlantResponse(frequency_hz=frequency * 2.0, motor_velocity=ones,
                         position_feedback=ones)
    with pytest.raises(ValueError, match='gains'):
        mm.axis_margins(HEAVY.x, (1.0, 2.0))


# --- pinned against closed forms and hand-built loops (mutation testing, issue 27) ----------

DENSE = np.geomspace(0.1, 4000.0, 20000)


def test_an_integrator_loop_closes_to_a_first_order_lag_of_its_gain():
    # L = K / s: T = K / (s + K), -3 dB at w = K; the default closed loop is L / (1 + L).
    gain = 2.0 * math.pi * 80.0
    result = lm.open_loop_margin(DENSE, gain / (2j * math.pi * DENSE))
    assert result.bandwidth_hz == pytest.approx(80.0, rel=1e-4)
    assert result.phase_margin_deg == pytest.approx(90.0, abs=1e-6)


def test_the_rigid_velocity_loop_closes_at_kvp_over_e():
    # No computation delay, no current lag: the velocity loop kvp / (E s) closes to a
    # first-order lag whose -3 dB point is kvp / E; the hold and the encoder's differencing
    # (about one drive cycle of lag, w T = 0.05 rad here) lift it by about w T / 2 ... w T.
    params = HEAVY.x.ideal()
    kvp = 0.005
    expected = kvp / rigid_plant_constant(params) / (2.0 * math.pi)
    margins = mm.axis_margins(params, (1.0, kvp, 0.0), velocity_loop_alone=True)
    assert expected < margins.velocity_loop.bandwidth_hz < 1.06 * expected


def test_a_one_cycle_delay_crosses_minus_180_deg_at_nyquist():
    # L = a z^-1: the phase falls to exactly -180 deg at the last grid point (Nyquist), where
    # |L| = a: the gain margin -20 log10(a) is taken there.
    dt = 1.25e-4
    frequency = lm.frequency_grid(dt, 2000)
    loop = 0.25 * np.exp(-2j * math.pi * frequency * dt)
    result = lm.open_loop_margin(frequency, loop)
    assert result.gain_margin_db == pytest.approx(-20.0 * math.log10(0.25), abs=1e-9)
    assert result.phase_crossover_hz == frequency[-1] == 0.5 / dt


def test_the_velocity_loop_alone_is_the_inner_loop_without_the_position_feedback():
    params = HEAVY.x
    gains = (params.kpp, params.kvp, params.kvi)
    plant = mm.axis_plant_response(params)
    alone = lm.loop_margins(plant, gains, velocity_loop_alone=True).velocity_loop
    cascade = lm.loop_margins(plant, gains).velocity_loop
    # Built here: D C_v G_v with D = z^-1, C_v = kvp + kvi dt / (1 - z^-1).
    z_inv = np.exp(-2j * math.pi * plant.frequency_hz * plant.drive_period)
    inner = z_inv * (params.kvp + params.kvi * plant.drive_period / (1.0 - z_inv)) \
        * plant.motor_velocity
    reference = lm.open_loop_margin(plant.frequency_hz, inner)
    assert alone.gain_margin_db == pytest.approx(reference.gain_margin_db, abs=1e-9)
    assert alone.gain_margin_db > cascade.gain_margin_db + 0.5


def test_loop_responses_apply_the_computation_delay_by_default():
    plant = mm.axis_plant_response(HEAVY.x)
    gains = (HEAVY.x.kpp, HEAVY.x.kvp, HEAVY.x.kvi)
    default = lm.loop_responses(plant, gains)
    delayed = lm.loop_responses(plant, gains, computation_delay=True)
    np.testing.assert_array_equal(default.velocity_open, delayed.velocity_open)
    with pytest.raises(ValueError, match='gains'):
        lm.loop_responses(plant, [[1.0, 2.0]])


def test_the_model_runs_at_the_drive_rate_of_the_given_command_period():
    params = HEAVY.x
    plant = mm.model_plant_response(params, None, 2e-3)
    assert plant.drive_period == 2e-3 / params.loop_rate_multiple
    assert plant.frequency_hz[-1] == 0.5 / plant.drive_period


def test_the_cliff_of_an_axis_without_computation_delay_is_its_zero_gain_margin():
    params = dataclasses.replace(HEAVY.y, computation_delay=False)
    cliff = mm.axis_velocity_loop_cliff(params)
    at = mm.axis_margins(params, (params.kpp, cliff, params.kvi)).velocity_loop
    assert at.gain_margin_db == pytest.approx(0.0, abs=0.02)
    # With the delay the same axis tips over at a lower kvp.
    assert mm.axis_velocity_loop_cliff(HEAVY.y) < 0.9 * cliff
