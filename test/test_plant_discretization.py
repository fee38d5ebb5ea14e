"""
The simulated plant and the reported margins against references that share none of their code.

* The kernel's frequency response (a periodic multisine added to the drive output, Fourier
  coefficients taken here) against the continuous-time transfer function of the axis, written
  here from its equations with numpy polynomials and sampled with a zero-order hold by the
  alias sum ``H(e^{jwT}) = (1 - e^{-jwT}) / T * sum_k G(j w_k) / (j w_k)``,
  ``w_k = w + 2 pi k / T``.
* The margins of the shipped plants against python-control (``control``), on loops built here
  from that transfer function, discretized by python-control.
* The margin selection on loops whose margins are known in closed form.

No ROS.
"""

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

LINEAR = dict(motor_coulomb_friction=0.0, table_coulomb_friction=0.0, motor_encoder_counts=0,
              scale_resolution=0.0, torque_limit=0.0, max_rms_torque=0.0,
              max_following_error=1000.0)
"""Friction, quantization, saturation and the monitors off: the simulated axis is linear."""

BEFORE = {'x': (460.0, 0.03, 0.6), 'y': (460.0, 0.04, 0.56)}
CORNER = (500.0, 0.06, 1.0)


def plant_polynomials(p, output='motor'):
    """
    Return numerator and denominator of drive output [V] -> position [mm], highest power first.

    From the equations of docs/plant.md §1: ``J1 s^2 theta = T - rg F - bm s theta``,
    ``m s^2 x = F - bt s x``, ``F = (k + c s)(rg theta - x)``, ``T = Kt i``,
    ``i = wc / (s + wc) f``, ``f = u / (1 + Tf s)``; ``output`` 'motor' is the encoder
    ``rg theta``, 'table' the table ``x``.
    """
    rg = p.screw_lead * 1e-3 / (2.0 * math.pi)
    j1 = p.motor_inertia + p.screw_inertia
    m, k = p.table_mass, p.axial_stiffness * 1e6
    c = 2.0 * p.axial_damping_ratio * math.sqrt(k / (1.0 / m + rg * rg / j1))
    bm, bt = p.motor_viscous_friction, p.table_viscous_friction
    P = np.polynomial.polynomial.Polynomial     # coefficients lowest power first
    s = P([0.0, 1.0])
    if p.compliant_screw:
        table_side = m * s * s + (bt + c) * s + k
        denominator = (j1 * s * s + bm * s) * table_side \
            + rg * rg * (k + c * s) * (m * s * s + bt * s)
        coupling = k + c * s
    else:
        # One body: (J1 + m rg^2) s^2 theta = T - (bm + rg^2 bt) s theta; x = rg theta.
        table_side = coupling = P([1.0])
        denominator = (j1 + m * rg * rg) * s * s + (bm + rg * rg * bt) * s
    drive = P([p.torque_constant])
    if p.current_loop_bandwidth > 0.0:
        wc = 2.0 * math.pi * p.current_loop_bandwidth
        drive, denominator = drive * wc, denominator * (s + wc)
    if p.torque_filter_time_constant > 0.0:
        denominator = denominator * (1.0 + p.torque_filter_time_constant * s)
    # x = (k + c s) rg theta / (m s^2 + (bt + c) s + k): the table follows the motor's rg theta.
    numerator = drive * (table_side if output == 'motor' else coupling) * rg * 1e3
    return numerator.coef[::-1], denominator.coef[::-1]


def sampled_with_hold(numerator, denominator, frequency_hz, period, terms=4000):
    """Return the zero-order-hold sampled response of ``num / den`` at ``frequency_hz``."""
    w = 2.0 * math.pi * np.asarray(frequency_hz)[:, None] \
        + 2.0 * math.pi / period * np.arange(-terms, terms + 1)[None, :]
    s = 1j * w
    total = (np.polyval(numerator, s) / np.polyval(denominator, s) / s).sum(axis=1)
    return (1.0 - np.exp(-1j * w[:, terms] * period)) / period * total


def simulated_response(params, bins, period_samples=4096, periods=3, seed=0):
    """Drive output -> motor encoder and table position of the kernel, at DFT ``bins``."""
    substeps = params.loop_rate_multiple
    rng = np.random.default_rng(seed)
    n = np.arange(period_samples)
    phases = rng.uniform(0.0, 2.0 * math.pi, bins.size)
    one = np.cos(2.0 * math.pi * np.outer(n, bins) / period_samples + phases).sum(axis=1)
    excitation = np.tile(0.2 * one / np.abs(one).max(), periods)
    samples = periods * period_samples // substeps
    zeros = np.zeros(samples)
    trace = AxisSimulator(params).run(zeros, zeros, zeros, excitation=excitation, record=True)
    assert not trace.tripped[0]
    last = slice((periods - 1) * period_samples, periods * period_samples)
    record = trace.drive_rate
    spectrum = {name: np.fft.fft(getattr(record, name)[0, last])[bins]
                for name in ('applied_output', 'position_feedback', 'table_position')}
    return (spectrum['position_feedback'] / spectrum['applied_output'],
            spectrum['table_position'] / spectrum['applied_output'], record.drive_period)


AXES = {'light x': LIGHT.x, 'light y': LIGHT.y, 'heavy x': HEAVY.x,
        'light x, rigid': dataclasses.replace(LIGHT.x, compliant_screw=False),
        'light y, no filter, ideal current': dataclasses.replace(
            LIGHT.y, torque_filter_time_constant=0.0, current_loop_bandwidth=0.0)}


@pytest.mark.parametrize('name', list(AXES))
def test_the_simulated_plant_is_the_continuous_plant_sampled_with_a_hold(name):
    params = dataclasses.replace(AXES[name], **LINEAR)
    period_samples = 4096
    bins = np.unique(np.geomspace(3, 1900, 70).astype(int))   # 5.9 Hz .. 3.7 kHz
    motor, table, period = simulated_response(params, bins, period_samples)
    frequency = bins / (period_samples * period)
    for measured, output in ((motor, 'motor'), (table, 'table')):
        expected = sampled_with_hold(*plant_polynomials(params, output), frequency, period)
        gain_db = 20.0 * np.log10(np.abs(measured / expected))
        phase_deg = np.degrees(np.angle(measured / expected))
        low = frequency <= 1000.0
        np.testing.assert_allclose(gain_db[low], 0.0, atol=0.1)
        np.testing.assert_allclose(phase_deg[low], 0.0, atol=0.5)
        np.testing.assert_allclose(phase_deg, 0.0, atol=1.0)
        # The plant is exact to far better than the tolerance asked for.
        np.testing.assert_allclose(measured, expected, rtol=1e-3)


@pytest.mark.parametrize('axis', ['x', 'y'])
def test_the_measured_level_is_the_rigid_body_line_on_the_lowest_coherent_bins(axis):
    # The tuning's measurement (in motion, so the friction slides one way and the plant is
    # linear), on its coherent band: its lowest bins lie on the rigid body's line
    # -20 log10(E w), E = J / (rg Kt) from the masses here, -90 deg, times the two-mass
    # factor of the axial mode, all written here.
    from servo_axis_sim.frequency_response import simulate_measurement
    from servo_model.measurement import TUNING_MEASUREMENT
    params = getattr(LIGHT, axis)
    rg_mm = params.screw_lead / (2.0 * math.pi)
    inertia = params.motor_inertia + params.screw_inertia \
        + params.table_mass * (rg_mm * 1e-3) ** 2
    plant_constant = inertia / (rg_mm * params.torque_constant)
    measured = simulate_measurement(params, **TUNING_MEASUREMENT.as_kwargs(params),
                                    rng=np.random.default_rng(3)).coherent_plant()
    coherent = measured.frequency_hz >= 40.0
    frequency = measured.frequency_hz[coherent][:8]
    response = measured.motor_velocity[coherent][:8]
    assert frequency[-1] < 60.0
    # The two-mass factor (1 - (f/fa)^2) / (1 - (f/fr)^2), undamped: antiresonance
    # fa = sqrt(k/m), resonance fr = sqrt(k (1/m + rg^2/J1)); -0.15 dB at 50 Hz on X.
    k = params.axial_stiffness * 1e6
    j1 = params.motor_inertia + params.screw_inertia
    fa = math.sqrt(k / params.table_mass) / (2.0 * math.pi)
    fr = math.sqrt(k * (1.0 / params.table_mass + (rg_mm * 1e-3) ** 2 / j1)) / (2.0 * math.pi)
    two_mass_db = 20.0 * np.log10((1.0 - (frequency / fa) ** 2) / (1.0 - (frequency / fr) ** 2))
    rigid_db = -20.0 * np.log10(plant_constant * 2.0 * math.pi * frequency)
    level = 20.0 * np.log10(np.abs(response)) - rigid_db - two_mass_db
    # The estimate scatters by a few tenths of a dB on these least coherent bins.
    assert np.median(np.abs(level)) < 0.5 and np.max(np.abs(level)) < 1.0, level
    # Phase: -90 deg, less the hold and the backward difference (one drive cycle T), the
    # current loop and the torque filter.
    w = 2.0 * math.pi * frequency
    lag = np.degrees(w * 1e-3 / params.loop_rate_multiple
                     + np.arctan(frequency / params.current_loop_bandwidth)
                     + np.arctan(w * params.torque_filter_time_constant))
    error = np.degrees(np.angle(response)) + 90.0 + lag
    assert np.median(np.abs(error)) < 1.5 and np.max(np.abs(error)) < 8.0, error


def test_refining_the_mechanics_step_changes_no_contour_error_by_a_count():
    # The linear plant is exact at any step; only the friction's once-per-step linearization
    # depends on it. The tuning circle with friction and quantization, 1 and 8 mechanics steps
    # per drive cycle: the same fitness to 0.05 counts, the same maximum to a count.
    from xy_tune.twin import evaluate_gains
    from servo_axis_sim import axis_model
    gains = np.array([[*BEFORE['x'], *BEFORE['y']], [*CORNER, *CORNER]])
    count = LIGHT.x.screw_lead / LIGHT.x.motor_encoder_counts
    coarse = evaluate_gains(LIGHT, gains)
    default = axis_model.MECHANICS_STEPS
    try:
        axis_model.MECHANICS_STEPS = 8
        fine = evaluate_gains(LIGHT, gains)
    finally:
        axis_model.MECHANICS_STEPS = default
    for row in range(2):
        a, b = coarse.metrics_dict(row), fine.metrics_dict(row)
        assert abs(a['fitness_mm'] - b['fitness_mm']) < 0.05 * count
        assert abs(a['contour_error_max_mm'] - b['contour_error_max_mm']) < 1.01 * count


def reference_loops(params, gains, frequency_hz):
    """
    The velocity loop (at the drive output, position loop closed) and the position loop at
    ``frequency_hz``, from :func:`sampled_with_hold`: ``D C_v (G_v + kpp P)`` and
    ``kpp D C_v P / (1 + D C_v G_v)``, ``C_v = kvp + kvi dt / (1 - z^-1)``,
    ``G_v = (1 - z^-1) / dt P``, ``D = z^-1`` (computation delay).
    """
    dt = 1e-3 / params.loop_rate_multiple
    kpp, kvp, kvi = gains
    plant = sampled_with_hold(*plant_polynomials(params), frequency_hz, dt)
    z_inv = np.exp(-2j * math.pi * frequency_hz * dt)
    controller = (kvp + kvi * dt / (1.0 - z_inv)) * (z_inv if params.computation_delay else 1.0)
    velocity = (1.0 - z_inv) / dt * plant
    return (controller * (velocity + kpp * plant),
            kpp * controller * plant / (1.0 + controller * velocity))


def reference_margins(loop, frequency_hz):
    """
    python-control's margins of a loop given by its response: the gain margin [dB] at the
    phase crossovers where ``|L| < 1`` (those where ``|L| > 1`` bound a reduction of the gain,
    as the -270 deg low-frequency phase of the whole cascade does), the phase margin of the
    crossover nearest -1, its frequency, and every gain crossover [Hz].
    """
    control = pytest.importorskip('control')
    system = control.frd(loop, 2.0 * math.pi * frequency_hz)
    gm, pm, _, _, w_pm, _ = control.stability_margins(system, returnall=True)
    gm, pm, w_pm = np.atleast_1d(gm), np.atleast_1d(pm), np.atleast_1d(w_pm)
    worst = int(np.argmin(np.abs(pm)))
    gain_margin = 20.0 * math.log10(gm[gm > 1.0].min()) if np.any(gm > 1.0) else math.inf
    return gain_margin, pm[worst], w_pm[worst] / (2.0 * math.pi), np.sort(w_pm) / (2.0 * math.pi)


@pytest.mark.parametrize('gains', ['before', 'corner'])
@pytest.mark.parametrize('axis', ['x', 'y'])
def test_margins_of_the_shipped_plant_agree_with_python_control(axis, gains):
    params = getattr(LIGHT, axis)
    chosen = BEFORE[axis] if gains == 'before' else CORNER
    frequency = np.geomspace(1.0, 3999.0, 3000)
    margins = mm.axis_margins(params, chosen)
    for loop, ours in zip(reference_loops(params, chosen, frequency),
                          (margins.velocity_loop, margins.position_loop)):
        gm, pm, crossover, crossovers = reference_margins(loop, frequency)
        assert ours.gain_margin_db == pytest.approx(gm, abs=0.05)
        assert ours.phase_margin_deg == pytest.approx(pm, abs=0.2)
        assert ours.crossover_hz == pytest.approx(crossover, rel=2e-3)
        np.testing.assert_allclose(ours.gain_crossovers_hz, crossovers, rtol=2e-3)


def test_the_velocity_loop_crosses_over_three_times_and_the_worst_is_the_last():
    # Lab X, before gains: 0 dB at ~135, ~226 and ~303 Hz around the axial mode; the phase
    # margin is the one of the last (41 deg; 44 deg at the first, python-control agrees in
    # the test above), not the first.
    margins = mm.axis_margins(LIGHT.x, BEFORE['x']).velocity_loop
    assert len(margins.gain_crossovers_hz) == 3
    assert margins.crossover_hz == margins.gain_crossovers_hz[-1]


# --- the selection, on loops with margins known in closed form ------------------------------

GRID = np.geomspace(0.1, 4000.0, 20000)


def test_an_integrator_with_a_delay_has_the_closed_form_margins():
    # L = K e^{-s tau} / s: |L| = 1 at w = K, PM = 90 deg - K tau; the phase reaches -180 deg
    # at w = pi / (2 tau), where |L| = 2 K tau / pi.
    gain, tau = 2.0 * math.pi * 50.0, 1e-3
    s = 2j * math.pi * GRID
    result = lm.open_loop_margin(GRID, gain * np.exp(-s * tau) / s)
    assert result.crossover_hz == pytest.approx(50.0, rel=1e-4)
    assert result.phase_margin_deg == pytest.approx(90.0 - math.degrees(gain * tau), abs=0.01)
    assert result.phase_crossover_hz == pytest.approx(1.0 / (4.0 * tau), rel=1e-4)
    assert result.gain_margin_db == pytest.approx(
        -20.0 * math.log10(2.0 * gain * tau / math.pi), abs=0.01)
    # Ms: the largest |1 / (1 + L)|, here on a finer grid around the phase crossover.
    fine = np.linspace(50.0, 400.0, 200001)
    loop = gain * np.exp(-2j * math.pi * fine * tau) / (2j * math.pi * fine)
    assert result.sensitivity_peak == pytest.approx(np.max(1.0 / np.abs(1.0 + loop)), rel=1e-4)


@pytest.mark.parametrize('zeta', [0.2, 0.5, 0.9])
def test_a_second_order_loop_has_the_textbook_phase_margin(zeta):
    # L = wn^2 / (s (s + 2 zeta wn)): wc = wn sqrt(sqrt(1 + 4 zeta^4) - 2 zeta^2),
    # PM = atan(2 zeta / sqrt(sqrt(1 + 4 zeta^4) - 2 zeta^2)), no phase crossover.
    wn = 2.0 * math.pi * 40.0
    s = 2j * math.pi * GRID
    result = lm.open_loop_margin(GRID, wn * wn / (s * (s + 2.0 * zeta * wn)))
    root = math.sqrt(math.sqrt(1.0 + 4.0 * zeta ** 4) - 2.0 * zeta * zeta)
    assert result.crossover_hz == pytest.approx(40.0 * root, rel=1e-4)
    assert result.phase_margin_deg == pytest.approx(math.degrees(math.atan(2 * zeta / root)),
                                                    abs=0.01)
    assert result.gain_margin_db == math.inf


def three_crossings(phases_deg):
    """A loop gain crossing 0 dB at 10, 100 and 1000 Hz with the given phases there."""
    log_f = np.log10(GRID)
    # |L| = 10^(-(log f - 1)(log f - 2)(log f - 3)): 1 exactly at 10, 100, 1000 Hz.
    magnitude = 10.0 ** (-(log_f - 1.0) * (log_f - 2.0) * (log_f - 3.0))
    phase = np.interp(log_f, [1.0, 2.0, 3.0], phases_deg)
    return magnitude * np.exp(1j * np.radians(phase))


@pytest.mark.parametrize('phases, worst', [((-120.0, -175.0, -150.0), 1),
                                           ((-150.0, -120.0, -178.0), 2),
                                           ((-171.0, -120.0, -150.0), 0)])
def test_the_phase_margin_is_the_worst_crossover_s_wherever_it_lies(phases, worst):
    result = lm.open_loop_margin(GRID, three_crossings(phases))
    np.testing.assert_allclose(result.gain_crossovers_hz, [10.0, 100.0, 1000.0], rtol=1e-4)
    assert result.phase_margin_deg == pytest.approx(180.0 + phases[worst], abs=0.01)
    assert result.crossover_hz == pytest.approx(10.0 ** (worst + 1), rel=1e-3)


def test_a_crossing_near_plus_one_is_far_from_instability():
    # Phase ~0 deg at the middle crossing: L ~ +1 there is 180 deg from -1, not -180 deg.
    result = lm.open_loop_margin(GRID, three_crossings((-140.0, -5.0, -150.0)))
    assert result.phase_margin_deg == pytest.approx(30.0, abs=0.01)
    assert result.crossover_hz == pytest.approx(1000.0, rel=1e-3)


def test_the_gain_margin_is_the_smallest_of_several_falling_phase_crossovers():
    # Phase falls through -180 deg at 100 Hz (|L| = -6 dB) and again, after rising, through
    # -180 deg at 1 kHz (|L| = -14 dB); rising through -180 deg at ~300 Hz does not count.
    log_f = np.log10(GRID)
    magnitude_db = np.interp(log_f, [0.0, 2.0, 2.5, 3.0, 4.0], [40.0, -6.0, -30.0, -14.0, -20.0])
    phase = np.interp(log_f, [0.0, 2.0, 2.2, 2.5, 3.0, 4.0],
                      [-90.0, -180.0, -190.0, -150.0, -180.0, -200.0])
    loop = 10.0 ** (magnitude_db / 20.0) * np.exp(1j * np.radians(phase))
    result = lm.open_loop_margin(GRID, loop)
    assert result.gain_margin_db == pytest.approx(6.0, abs=0.01)
    assert result.phase_crossover_hz == pytest.approx(100.0, rel=1e-4)
    quieter = np.where(log_f < 2.35, loop * 10.0 ** (-10.0 / 20.0), loop)
    shifted = lm.open_loop_margin(GRID, quieter)
    assert shifted.gain_margin_db == pytest.approx(14.0, abs=0.05)
    assert shifted.phase_crossover_hz == pytest.approx(1000.0, rel=1e-3)
