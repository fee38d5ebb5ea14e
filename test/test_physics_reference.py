"""
Physics of the feed-axis model pinned to independent references.

Every plant is built here from stated numbers (the lab table's X axis and a heavy variant),
never from ``config/`` or the defaults of ``AxisParameters``, and every expected value is
computed here from those numbers by the formula quoted next to it, not by the model's own
helpers. The tolerances are a few times the measured agreement and well below the effect of
a 5 % error in the parameter a test is about.

Most tests drive the axis through a *probe*: feedback gains at their safety minima
(``kpp = 1``, ``kvp = 0.001``, ``kvi = 0``) and ``torque_constant = 0.01`` N*m/V, so that the
loop's own torque is ``Kt kvp (kpp e - v_m)``, a damper of ``1.6e-5 N*m*s/rad`` (1.6 % of the
lab motor's viscous friction); the torque under test is put in through the acceleration
feedforward, ``T = Kt kaf a_ref``. The drive output is reported per sample, so the applied
torque is ``Kt * drive_output`` (after the current loop's 0.16 ms).
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

from servo_axis_sim.axis_model import AxisParameters, AxisSimulator

TS = 1e-3
"""Command sample period [s]."""

LAB_X = dict(
    kpp=460.0, kvp=0.03, kvi=0.6, feedforward_mode='paper', kvf=1.0, kaf=0.0,
    motor_inertia=1.2e-4, screw_inertia=7.4e-5, table_mass=30.0, screw_lead=10.0,
    compliant_screw=True, axial_stiffness=50.0, axial_damping_ratio=0.03,
    motor_viscous_friction=1.0e-3, motor_coulomb_friction=0.12,
    table_viscous_friction=100.0, table_coulomb_friction=25.0,
    stribeck_ratio=1.3, stribeck_velocity=0.5, friction_smoothing_velocity=0.02,
    torque_constant=5.0, torque_limit=7.2, torque_filter_time_constant=0.0,
    current_loop_bandwidth=1000.0,
    computation_delay=True, loop_rate_multiple=8, position_feedback='motor_encoder',
    motor_encoder_counts=1048576, scale_resolution=5.0e-5, measurement_noise=0.0,
    transport_delay=False, max_following_error=1.0, max_velocity=1000.0,
    max_saturation_time=0.2, max_rms_torque=4.8, overload_time_constant=1.0, seed=1)
"""Every parameter of the lab table's X axis (SI, mm, N/um, N*m/V as in AxisParameters)."""

HEAVY = dict(LAB_X, table_mass=150.0, motor_inertia=1.0e-3, screw_inertia=8.1e-4,
             axial_stiffness=150.0, torque_constant=100.0, torque_limit=10.0,
             max_rms_torque=6.4)
"""The heavy machine-tool variant: J = 2.19e-3 kg*m^2, 175 Hz axial mode."""

PLANTS = {'lab': LAB_X, 'heavy': HEAVY}

PROBE = dict(kpp=1.0, kvp=0.001, kvi=0.0, feedforward_mode='manual', kvf=0.0, kaf=0.01,
             torque_constant=0.01, torque_limit=0.0, motor_encoder_counts=0,
             max_following_error=1000.0, max_velocity=1e5, max_rms_torque=0.0)
"""Loop at its minimum gains, torque put in as ``Kt kaf a_ref``, monitors and limits off."""

FRICTIONLESS = dict(motor_coulomb_friction=0.0, motor_viscous_friction=0.0,
                    table_coulomb_friction=0.0, table_viscous_friction=0.0)


def axis(values, **changes):
    """Return the AxisParameters of ``values`` (every field given) with ``changes``."""
    return AxisParameters(**dict(values, **changes))


def lead_ratio(values):
    """Return ``rg = lead / 2 pi`` [m/rad] of the plant ``values``."""
    return values['screw_lead'] * 1e-3 / (2.0 * math.pi)


def motor_side_inertia(values):
    """Return ``J1 = J_motor + J_screw`` [kg*m^2]."""
    return values['motor_inertia'] + values['screw_inertia']


def total_inertia(values):
    """Return ``J = J1 + m rg^2`` [kg*m^2]."""
    return motor_side_inertia(values) + values['table_mass'] * lead_ratio(values) ** 2


def stribeck(speed, coulomb, values, viscous):
    """
    Return ``(Tc + (Ts - Tc) exp(-(v/vs)^2)) tanh(v/v0) + b v`` at table speeds ``speed``.

    ``Ts = stribeck_ratio Tc``; ``vs``, ``v0`` the Stribeck and smoothing speeds [mm/s];
    ``viscous`` is ``b`` per mm/s of table speed. Motor side: ``Tc`` [N*m], ``b = b_m / rg``;
    table side: ``Fc`` [N], ``b = b_t * 1e-3``.
    """
    static = values['stribeck_ratio'] * coulomb
    level = coulomb + (static - coulomb) * np.exp(-(speed / values['stribeck_velocity']) ** 2)
    return level * np.tanh(speed / values['friction_smoothing_velocity']) + viscous * speed


def motor_friction(speed, values):
    """Return the motor-side friction torque [N*m] at table speeds ``speed`` [mm/s]."""
    return stribeck(speed, values['motor_coulomb_friction'], values,
                    values['motor_viscous_friction'] / (lead_ratio(values) * 1e3))


def table_friction(speed, values):
    """Return the guideway friction force [N] at table speeds ``speed`` [mm/s]."""
    return stribeck(speed, values['table_coulomb_friction'], values,
                    values['table_viscous_friction'] * 1e-3)


def drive_friction(speed, values):
    """Return the friction seen at the motor, ``Tf_m(v/rg) + rg Ff_t(v)`` [N*m]."""
    return motor_friction(speed, values) + lead_ratio(values) * table_friction(speed, values)


def run(params, x, v=None, a=None, batch_size=1):
    """Run ``params`` from rest at ``x[..., 0]`` through the commands; return the trace."""
    x = np.asarray(x, dtype=float)
    v = np.zeros_like(x) if v is None else v
    a = np.zeros_like(x) if a is None else a
    sim = AxisSimulator(params, batch_size, sample_period=TS)
    sim.reset(x[..., 0])
    trace = sim.run(x, v, a)
    assert not trace.tripped.any(), trace.trip_reason
    return trace


def test_the_plants_here_state_every_parameter():
    # Nothing here may come from AxisParameters' defaults (they follow config/table.yaml).
    names = {f.name for f in dataclasses.fields(AxisParameters)}
    assert set(LAB_X) == names
    assert set(HEAVY) == names


@pytest.mark.parametrize('plant', PLANTS)
def test_axial_mode_frequency_and_damping_from_a_ring_down(plant):
    """
    Ring-down of the screw/nut mode after a torque doublet, fitted by Prony's method.

    With no friction and the probe's loop, the spring deflection ``d = rg theta - x`` of the
    free two-mass plant is a damped oscillator with ``m_eff = 1 / (1/m + rg^2/J1)``:
    ``f = sqrt(k (1/m + rg^2/J1)) / 2 pi`` and ``zeta = c / (2 sqrt(k m_eff))`` = the
    ``axial_damping_ratio`` it is specified by. Sampled every Ts it obeys
    ``d[n] = c1 d[n-1] + c2 d[n-2]``, whose roots are ``z = exp(s Ts)``:
    ``f = |s| / 2 pi``, ``zeta = -Re(s) / |s|``. Measured: f +0.08 % (lab) / +0.06 % (heavy),
    the symplectic Euler step at 32 kHz (``zeta w h / 2``); zeta +0.08 % / +0.05 %; the
    probe's loop damping adds 2.5e-4 of zeta (with the lab's real Kt = 5 and kvp = 0.001
    it would add 11 %: that is why the probe's Kt is 0.01).
    """
    values = dict(PLANTS[plant], **FRICTIONLESS)
    params = axis(values, **PROBE)
    n = 250
    torque = 1.0  # [N*m] for one sample, then -1 N*m for one: no net momentum
    a = np.zeros(n)
    a[1], a[2] = torque / (params.torque_constant * params.kaf), \
        -torque / (params.torque_constant * params.kaf)
    trace = run(params, np.zeros(n), a=a)
    deflection = (trace.feedback_position - trace.table_position)[0, 8:]
    assert np.abs(deflection).max() > 1e-4  # the doublet did excite the mode [mm]
    c1, c2 = np.linalg.lstsq(np.column_stack([deflection[1:-1], deflection[:-2]]),
                             deflection[2:], rcond=None)[0]
    pole = np.log(np.roots([1.0, -c1, -c2])[0]) / TS
    rg = lead_ratio(values)
    stiffness = values['axial_stiffness'] * 1e6
    expected = math.sqrt(stiffness * (1.0 / values['table_mass']
                                      + rg ** 2 / motor_side_inertia(values))) / (2 * math.pi)
    assert abs(pole) / (2 * math.pi) == pytest.approx(expected, rel=2e-3)
    assert -pole.real / abs(pole) == pytest.approx(values['axial_damping_ratio'], rel=5e-3)
    assert params.axial_mode_frequency() == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize('compliant', [True, False], ids=['two-mass', 'rigid'])
@pytest.mark.parametrize('plant', PLANTS)
def test_rigid_body_acceleration_under_a_known_torque_is_the_total_inertia(plant, compliant):
    """
    Constant torque ``T`` on the frictionless axis: ``J = T rg / a``, ``J = J1 + m rg^2``.

    ``a`` is the slope of the encoder velocity (as table speed, so ``a = rg w'``) over the
    last 100 ms, ``T = Kt u`` the mean applied torque over the same window. Measured
    agreement 3e-5 (lab) / 4e-6 (heavy); leaving the table out of J would be -28 % / -17 %.
    """
    values = dict(PLANTS[plant], **FRICTIONLESS)
    params = axis(values, compliant_screw=compliant, **PROBE)
    n, ramp = 200, 20
    a = np.full(n, 0.5 / (params.torque_constant * params.kaf))  # 0.5 N*m, ramped in
    a[:ramp] *= np.arange(ramp) / ramp
    trace = run(params, np.zeros(n), a=a)
    window = slice(n // 2, n)
    t = np.arange(n) * TS
    acceleration = np.polyfit(t[window], trace.velocity[0, window], 1)[0] * 1e-3  # [m/s^2]
    torque = params.torque_constant * trace.drive_output[0, window].mean()
    inertia = torque * lead_ratio(values) / acceleration
    assert inertia == pytest.approx(total_inertia(values), rel=1e-3)


@pytest.mark.parametrize('plant', PLANTS)
def test_steady_speed_drive_output_and_screw_deflection_follow_the_stribeck_curves(plant):
    """
    At constant table speed v the drive holds the friction of both sides, through rg.

    ``Kt u = Tf_m(v) + rg Ff_t(v)`` with ``T(v) = (Tc + (Ts - Tc) exp(-(v/vs)^2))
    tanh(v/v0) + b v`` per side, ``Ts = stribeck_ratio Tc``; the table side alone is seen in
    the screw's deflection, ``k (rg theta - x) = Ff_t(v)`` (feedback minus table position, no
    encoder quantization), so ``Tf_m = Kt u - rg k (rg theta - x)``. P-P cascade (kvi = 0)
    so the speed settles within the 400 ms run. Measured to 1e-5 or better.
    """
    values = dict(PLANTS[plant], motor_encoder_counts=0)
    params = axis(values, kvi=0.0, feedforward_mode='off')
    speeds = np.array([0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 20.0, -0.5, -5.0])
    n = 400
    x = speeds[:, None] * np.arange(n) * TS
    trace = run(params, x, np.repeat(speeds[:, None], n, axis=1), batch_size=len(speeds))
    window = slice(300, n)
    torque = params.torque_constant * trace.drive_output[:, window].mean(axis=1)
    force = values['axial_stiffness'] * 1e3 \
        * (trace.feedback_position - trace.table_position)[:, window].mean(axis=1)  # N/um*um
    sign, speed = np.sign(speeds), np.abs(speeds)
    np.testing.assert_allclose(torque, sign * drive_friction(speed, values), rtol=1e-3)
    np.testing.assert_allclose(force, sign * table_friction(speed, values), rtol=1e-3)
    np.testing.assert_allclose(torque - lead_ratio(values) * force,
                               sign * motor_friction(speed, values), rtol=1e-3)


@pytest.mark.parametrize('side', ['motor', 'table', 'both'])
@pytest.mark.parametrize('plant', PLANTS)
def test_break_away_torque_is_the_peak_of_the_stribeck_curve(plant, side):
    """
    A slow torque ramp from standstill: the largest friction before the axis slides.

    Rigid plant, friction ``Tf = T - J w'`` reconstructed from the applied torque and the
    encoder's acceleration (``J`` from the test's formula); its maximum while the speed is
    under 1 mm/s is the break-away torque, the peak over v of the curve ``Tf_m(v) + rg
    Ff_t(v)``: ``stribeck_ratio x Coulomb`` lowered by 0.6 % by the tanh smoothing at the
    peak's 0.07 mm/s. Measured agreement 1.4e-4.
    """
    values = dict(PLANTS[plant], compliant_screw=False)
    if side == 'motor':
        values.update(table_coulomb_friction=0.0, table_viscous_friction=0.0)
    elif side == 'table':
        values.update(motor_coulomb_friction=0.0, motor_viscous_friction=0.0)
    params = axis(values, **PROBE)
    curve = drive_friction(np.linspace(1e-4, 1.0, 100001), values)
    n = 4000  # 4 s ramp to 1.5 x the curve's peak
    a = np.linspace(0.0, 1.5 * curve.max(), n) / (params.torque_constant * params.kaf)
    trace = run(params, np.zeros(n), a=a)
    rg = lead_ratio(values)
    acceleration = np.gradient(trace.velocity[0], TS) * 1e-3 / rg  # [rad/s^2]
    friction = params.torque_constant * trace.drive_output[0] \
        - total_inertia(values) * acceleration
    sticking = trace.velocity[0] < 1.0
    assert not sticking[-1]  # it did break away
    assert friction[sticking].max() == pytest.approx(curve.max(), rel=2e-3)


@pytest.mark.parametrize('bandwidth', [50.0, 1000.0])
def test_current_loop_is_a_first_order_lag_of_its_bandwidth(bandwidth):
    """
    A torque step on the rigid frictionless axis, against the same run with ideal current.

    After the step the velocity lags the ideal-current run's by ``a lag`` (``a`` its
    acceleration); a first-order lag ``1/(1 + s/w)``, ``w = 2 pi f``, has ``lag = 1/w`` in
    continuous time, and the simulator steps the linear plant by its exact hold map, so the
    sampled lag is that too. The deficit of the velocity difference decays as ``exp(-w t)``
    once the setpoint is constant: at 50 Hz its decay rate over 1-4 ms after the step gives
    ``w``. Heavy plant (its inertia makes the probe's loop damping change the difference by
    only 3e-4); measured lag -2.4e-4..-2.8e-4, rate +0.1..0.2 %.
    """
    base = dict(HEAVY, compliant_screw=False, **FRICTIONLESS)
    n, start = 40, 5
    a = np.where(np.arange(n) >= start, 0.5 / (PROBE['torque_constant'] * PROBE['kaf']), 0.0)
    ideal = run(axis(base, current_loop_bandwidth=0.0, **PROBE), np.zeros(n), a=a)
    params = axis(base, current_loop_bandwidth=bandwidth, **PROBE)
    lagged = run(params, np.zeros(n), a=a)
    t = np.arange(n) * TS
    acceleration = np.polyfit(t[-10:], ideal.velocity[0, -10:], 1)[0]
    difference = ideal.velocity[0] - lagged.velocity[0]
    omega = 2.0 * math.pi * bandwidth
    assert difference[-1] / acceleration == pytest.approx(1.0 / omega, rel=1e-3)
    if bandwidth < 100.0:
        deficit = difference[-1] - difference[start + 2:start + 6]
        np.testing.assert_allclose(-np.diff(np.log(deficit)) / TS, omega, rtol=5e-3)


@pytest.mark.parametrize('time_constant', [50e-6, 1e-3])
def test_the_torque_filter_adds_its_time_constant_to_the_current_loop_lag(time_constant):
    """
    The drive's torque-command filter ``1/(1 + T s)`` in series with the current loop.

    Two first-order lags in series delay a ramp by the sum of their time constants, ``T +
    1/w``: the velocity behind the ideal run's is ``a (T + 1/w)`` (as in the current-loop test
    above, which has ``T = 0``).
    """
    base = dict(HEAVY, compliant_screw=False, **FRICTIONLESS)
    n, start = 60, 5
    a = np.where(np.arange(n) >= start, 0.5 / (PROBE['torque_constant'] * PROBE['kaf']), 0.0)
    ideal = run(axis(base, current_loop_bandwidth=0.0, **PROBE), np.zeros(n), a=a)
    lagged = run(axis(base, current_loop_bandwidth=1000.0,
                      torque_filter_time_constant=time_constant, **PROBE), np.zeros(n), a=a)
    t = np.arange(n) * TS
    acceleration = np.polyfit(t[-10:], ideal.velocity[0, -10:], 1)[0]
    difference = ideal.velocity[0] - lagged.velocity[0]
    expected = time_constant + 1.0 / (2.0 * math.pi * 1000.0)
    assert difference[-1] / acceleration == pytest.approx(expected, rel=2e-3)


@pytest.mark.parametrize('speed', [10.0, -10.0, 100.0])
@pytest.mark.parametrize('plant', PLANTS)
def test_following_error_at_constant_speed_without_feedforward_and_with_transport_delay(
        plant, speed):
    """
    Constant-speed segment on the full plant (friction, compliance, drive timing, encoder).

    Feedforward off: the PI velocity loop holds the friction, so ``v_c = v`` and
    ``kpp e = v``: ``e = v / kpp`` (21.74 um at 10 mm/s). Transport delay with eq. 4
    feedforward: the feedback follows the command one sample late, ``e = v Ts`` (10.0 um).
    Every sample of the last 0.5 s of 1.5 s, to 0.5 % (measured: 0.1 % peak to peak).
    """
    values = PLANTS[plant]
    n = 1500
    x = speed * np.arange(n) * TS
    for changes, expected in (({'feedforward_mode': 'off'}, speed / values['kpp']),
                              ({'transport_delay': True}, speed * TS)):
        trace = run(axis(values, **changes), x, np.full(n, speed))
        np.testing.assert_allclose(trace.following_error[0, -500:], expected, rtol=5e-3)


@pytest.mark.parametrize('speed', [2.0, 10.0, -10.0])
@pytest.mark.parametrize('plant', PLANTS)
def test_static_stiffness_of_the_cascade_under_the_friction_load(plant, speed):
    """
    Following error that carries the friction at constant speed: ``Tf(v) / (Kt kvp kpp)``.

    P position loop into a P velocity loop (kvi = 0) with velocity feedforward (kvf = 1):
    in steady state ``v_c = kpp e + v = v_m + u / kvp`` with ``v_m = v``, and the torque
    ``Kt u`` equals the friction ``Tf_m(v) + rg Ff_t(v)`` of the test's Stribeck curves, so
    the cascade's static stiffness ``Kt kvp kpp`` [N*m/mm] turns the friction into
    ``e = Tf(v) / (Kt kvp kpp)`` (2.4 um on the lab axis at 10 mm/s). To 0.5 %.
    """
    values = dict(PLANTS[plant], motor_encoder_counts=0)
    params = axis(values, kvi=0.0, feedforward_mode='manual', kvf=1.0, kaf=0.0)
    n = 500
    trace = run(params, speed * np.arange(n) * TS, np.full(n, speed))
    stiffness = values['torque_constant'] * values['kvp'] * values['kpp']
    expected = math.copysign(drive_friction(abs(speed), values), speed) / stiffness
    np.testing.assert_allclose(trace.following_error[0, -100:], expected, rtol=5e-3)


def eq_1_2(values, plant_constant, kvf, kaf):
    """Return the paper's eq. 1-2, command to feedback, as a scipy TransferFunction."""
    kpp, kvp, kvi = values['kpp'], values['kvp'], values['kvi']
    numerator = np.trim_zeros([kaf, kvf * kvp, kvi * kvf + kvp * kpp, kpp * kvi], 'f')
    return signal.TransferFunction(numerator,
                                   [plant_constant, kvp, kvi + kvp * kpp, kpp * kvi])


@pytest.mark.parametrize('feedforward', ['off', 'half'])
@pytest.mark.parametrize('plant', PLANTS)
def test_ideal_plant_follows_eq_1_2_with_the_plant_constant_computed_here(plant, feedforward):
    """
    The ideal plant's tracking error against ``scipy.signal.lsim`` of eq. 1-2.

    ``E = J / (rg Kt) = (J1 + m rg^2) / (rg Kt)`` [V*s^2/mm, rg in mm/rad], computed here
    (not ``plant_constant()``); the drive at 64 x the command rate so that its sampling
    (half a drive cycle of lag) stays small. Feedforward off: a 5-150 Hz chirp, where the
    inertia shapes the error (a 5 % error in E moves it by 1.9 % / 0.9 %, the table left out
    of J by 11 % / 3 %; measured agreement 0.32 % / 0.31 %). Half feedforward (kvf = 0.5,
    kaf = E/2) on a 5 Hz sine faded in over 0.1 s, slow enough that the drive's linear
    interpolation of the acceleration samples matches eq. 1-2's ``s^2 x`` (measured 0.19 %).
    """
    values = PLANTS[plant]
    rg = lead_ratio(values) * 1e3
    plant_constant = total_inertia(values) / (rg * values['torque_constant'])
    n = 400 if feedforward == 'off' else 600
    t = np.arange(n) * TS
    amplitude = 0.01  # [mm]
    if feedforward == 'off':
        kvf, kaf, f0, f1 = 0.0, 0.0, 5.0, 150.0
        frequency = f0 + (f1 - f0) * t / t[-1]
        phase = 2 * np.pi * (f0 * t + (f1 - f0) * t ** 2 / (2 * t[-1]))
        x = amplitude * np.sin(phase)
        v = amplitude * 2 * np.pi * frequency * np.cos(phase)
        a = amplitude * (2 * np.pi * (f1 - f0) / t[-1] * np.cos(phase)
                         - (2 * np.pi * frequency) ** 2 * np.sin(phase))
        changes = dict(feedforward_mode='off')
    else:
        # Sine of 5 Hz faded in over 0.1 s: A(t) = (1 - cos(pi t / T)) / 2.
        kvf, kaf, omega, fade = 0.5, 0.5 * plant_constant, 2 * np.pi * 5.0, np.pi / 0.1
        on = t < np.pi / fade
        envelope = amplitude * np.where(on, 0.5 * (1 - np.cos(fade * t)), 1.0)
        envelope_v = amplitude * np.where(on, 0.5 * fade * np.sin(fade * t), 0.0)
        envelope_a = amplitude * np.where(on, 0.5 * fade ** 2 * np.cos(fade * t), 0.0)
        x = envelope * np.sin(omega * t)
        v = envelope_v * np.sin(omega * t) + envelope * omega * np.cos(omega * t)
        a = envelope_a * np.sin(omega * t) + 2 * envelope_v * omega * np.cos(omega * t) \
            - envelope * omega ** 2 * np.sin(omega * t)
        changes = dict(feedforward_mode='manual', kvf=kvf, kaf=kaf)
    params = dataclasses.replace(axis(values, **changes).ideal(), loop_rate_multiple=64)
    simulated = run(params, x, v, a).following_error[0]
    _, response, _ = signal.lsim(eq_1_2(values, plant_constant, kvf, kaf), x - x[0], t)
    expected = x - x[0] - response
    relative_rms = np.sqrt(np.mean((simulated - expected) ** 2) / np.mean(expected ** 2))
    assert relative_rms < 5e-3
