"""
Tests of servo_axis_sim.axis_model that kill the mutants the other axis tests let survive.

The mutation runs (``scripts/mutation.py``, ``docs/mutation.md``) found these promises of the
model unchecked: the velocity-loop bandwidth, the reversal estimate with gains given
explicitly, the linear-scale reading of the table position, the command echoed in the trace,
the refusals' messages, and measurement noise drawn per axis generator; then, in the numba
kernel, the size and draw of the feedback noise, the encoder's counts, the interpolated
acceleration feedforward, the trip reasons, the I2t filter and limit and the implicit friction
step, and a new simulator at rest at 0 with its sample period and a float trace.
"""

import dataclasses
import math

import numpy as np
import pytest

from servo_axis_sim.axis_model import (AxisSimulator, CHUNK_SAMPLES, PLANT_STATES, TRIP_REASONS,
                                       continuous_plant)
from servo_axis_sim.table_config import load_table_config

N = 200


@pytest.fixture(scope='module')
def axis():
    return load_table_config().x


def _commands(n=N):
    t = np.arange(n) * 1e-3
    return 0.5 * np.sin(20.0 * t), 10.0 * np.cos(20.0 * t), -200.0 * np.sin(20.0 * t)


def test_velocity_loop_bandwidth_is_kvp_over_e_in_hertz(axis):
    expected = axis.kvp / axis.plant_constant() / (2.0 * math.pi)
    assert axis.velocity_loop_bandwidth() == expected
    assert axis.velocity_loop_bandwidth(0.05) == 0.05 / axis.plant_constant() / (2.0 * math.pi)


def test_the_reversal_estimate_takes_the_gains_it_is_given(axis):
    step = axis.reversal_torque_step() / axis.torque_constant
    np.testing.assert_allclose(axis.reversal_following_error(400.0, 0.05, 0.8),
                               step / (0.05 * 400.0 + 0.8), rtol=1e-13)
    np.testing.assert_allclose(axis.reversal_following_error(),
                               step / (axis.kvp * axis.kpp + axis.kvi), rtol=1e-13)


def test_the_trace_echoes_the_command_and_reads_the_table_through_the_scale(axis):
    x_ref, v_ref, a_ref = _commands()
    simulator = AxisSimulator(axis, batch_size=2)
    trace = simulator.run(x_ref, v_ref, a_ref)
    np.testing.assert_array_equal(trace.command_position, np.stack([x_ref, x_ref]))
    quantum = axis.scale_resolution
    assert quantum > 0.0
    np.testing.assert_array_equal(trace.table_scale_position,
                                  quantum * np.floor(trace.table_position / quantum + 0.5))
    assert np.any(trace.table_scale_position != trace.table_position)
    exact = AxisSimulator(dataclasses.replace(axis, scale_resolution=0.0)).run(*_commands())
    np.testing.assert_array_equal(exact.table_scale_position, exact.table_position)
    half = AxisSimulator(dataclasses.replace(axis, scale_resolution=0.1)).run(*_commands())
    np.testing.assert_array_equal(half.table_scale_position,
                                  0.1 * np.floor(half.table_position / 0.1 + 0.5))


def test_the_simulator_refuses_what_it_cannot_run_and_says_why(axis):
    with pytest.raises(ValueError, match='^batch_size must be at least 1, got 0$'):
        AxisSimulator(axis, batch_size=0)
    for period in (0.0, math.inf):
        with pytest.raises(ValueError, match=f'^sample_period must be positive, got {period}$'):
            AxisSimulator(axis, sample_period=period)
    simulator = AxisSimulator(axis, batch_size=2)
    with pytest.raises(ValueError, match=r'^commands must share shape \(N,\) or \(2, N\), '
                                         r'got \[\(1, 2, 3\), \(1, 2, 3\), \(1, 2, 3\)\]$'):
        simulator.run(*(np.zeros((1, 2, 3)),) * 3)
    with pytest.raises(ValueError, match=r'got \[\(3, 4\), \(3, 4\), \(3, 4\)\]$'):
        simulator.run(*(np.zeros((3, 4)),) * 3)
    with pytest.raises(ValueError,
                       match=r'^kpp = 1000000000.0 is above its maximum .* \(axis 1\)$'):
        simulator.set_gains([[400.0, 0.05, 0.5], [1e9, 0.05, 0.5]])
    with pytest.raises(ValueError, match=r'^kpp = 1000000000.0 is above its maximum [^(]*$'):
        AxisSimulator(axis).set_gains([1e9, 0.05, 0.5])
    high = axis.gain_limits[0, 1]
    simulator.set_gains([[high, 0.05, 0.5], [high, 0.05, 0.5]])
    np.testing.assert_array_equal(simulator.gains[:, 0], [high, high])


def test_measurement_noise_comes_from_each_axis_generator_in_chunks(axis):
    noisy = dataclasses.replace(axis, measurement_noise=2e-5)
    commands = _commands(3000)

    def run(rngs):
        return AxisSimulator(noisy, batch_size=2, rng=rngs).run(*commands).feedback_position

    split = run([np.random.default_rng(1), np.random.default_rng(2)])
    again = run([np.random.default_rng(1), np.random.default_rng(2)])
    np.testing.assert_array_equal(split, again)
    alone = AxisSimulator(noisy, rng=np.random.default_rng(2)).run(*commands)
    np.testing.assert_array_equal(split[1], alone.feedback_position[0])
    quiet = AxisSimulator(axis, batch_size=2).run(*commands).feedback_position
    assert np.all(np.any(split != quiet, axis=1))


def test_the_paper_transfer_function_keeps_a_trailing_zero_of_the_numerator(axis):
    without_integral = dataclasses.replace(axis, kvi=0.0)
    numerator, denominator = without_integral.paper_transfer_function()
    kvf, kaf = without_integral.feedforward_gains()
    full = [kaf, kvf * axis.kvp, axis.kvp * axis.kpp, 0.0]
    first = next(i for i, c in enumerate(full) if c != 0.0)
    assert numerator == full[first:] and numerator[-1] == 0.0
    assert denominator[-1] == 0.0


def test_the_feedback_noise_is_measurement_noise_times_the_last_sub_step_draw(axis):
    """
    Linear scale without quantization: the feedback is the table position plus the noise.

    The reading of the last drive sub-step of each sample is reported; its draw is
    ``noise[b, k - first, M - 1]`` of the chunk's ``(B, chunk, M)`` standard normal array,
    taken from one generator chunk by chunk (two chunks here).
    """
    sigma = 1e-3
    noisy = dataclasses.replace(axis, measurement_noise=sigma, position_feedback='linear_scale',
                                scale_resolution=0.0)
    n = CHUNK_SAMPLES + 300
    trace = AxisSimulator(noisy, batch_size=2, rng=np.random.default_rng(7)).run(*_commands(n))
    assert not trace.tripped.any()
    draws = np.random.default_rng(7)
    m = noisy.loop_rate_multiple
    expected = np.concatenate([draws.standard_normal((2, CHUNK_SAMPLES, m)),
                               draws.standard_normal((2, n - CHUNK_SAMPLES, m))], axis=1)
    residual = trace.feedback_position - trace.table_position
    np.testing.assert_allclose(residual, sigma * expected[:, :, -1], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(residual.std(), sigma, rtol=0.05)


def test_the_motor_encoder_reading_is_a_whole_number_of_counts(axis):
    counts = dataclasses.replace(axis, motor_encoder_counts=1000)
    quantum = counts.screw_lead / 1000
    for params in (counts, dataclasses.replace(counts, compliant_screw=False)):
        simulator = AxisSimulator(params)
        simulator.reset(0.123)
        feedback = simulator.run(*_commands()).feedback_position / quantum
        np.testing.assert_allclose(feedback, np.round(feedback), rtol=0.0, atol=1e-9)
        assert len(np.unique(np.round(feedback))) > 10


def test_the_drive_output_carries_the_interpolated_acceleration_feedforward(axis):
    """
    An acceleration step at rest: the output at its first sample is ``kaf a`` (paper mode).

    The setpoint is interpolated over the sample's drive sub-steps and reaches the sample's
    acceleration at the last one, whose output is reported; the axis has barely moved.
    """
    kaf = axis.feedforward_gains()[1]
    assert kaf > 0.0
    n, start, acceleration = 20, 10, 100.0
    a_ref = np.where(np.arange(n) >= start, acceleration, 0.0)
    output = AxisSimulator(axis).run(np.zeros(n), np.zeros(n), a_ref).drive_output[0]
    np.testing.assert_array_equal(output[:start], 0.0)
    np.testing.assert_allclose(output[start], kaf * acceleration, rtol=0.02)


@pytest.mark.parametrize('changes, code', [
    ({'max_velocity': 5.0, 'max_following_error': 1e3}, 2),
    ({'max_following_error': 1e-3}, 3),
])
def test_a_trip_names_its_monitor(axis, changes, code):
    trace = AxisSimulator(dataclasses.replace(axis, **changes)).run(*_commands())
    assert trace.tripped.tolist() == [True]
    assert trace.trip_reason == [TRIP_REASONS[code]]


def test_the_i2t_monitor_filters_the_squared_torque_and_trips_above_max_rms_torque(axis):
    """
    The squared motor torque through a first-order lag of ``overload_time_constant``.

    Against the same lag of the reported drive output's torque, per sample (the torque changes
    little within a sample on this slow sine); then a limit 10 % under the RMS torque reached
    trips the axis with the I2t reason.
    """
    tau = 0.05
    params = dataclasses.replace(axis, overload_time_constant=tau, max_rms_torque=0.0)
    simulator = AxisSimulator(params)
    trace = simulator.run(*_commands())
    torque = params.torque_constant * trace.drive_output[0]
    alpha = -math.expm1(-1e-3 / tau)
    filtered = 0.0
    for value in torque:
        filtered += (value * value - filtered) * alpha
    reached = float(simulator.rms_torque[0])
    np.testing.assert_allclose(reached, math.sqrt(filtered), rtol=0.03)
    limited = dataclasses.replace(params, max_rms_torque=0.9 * reached)
    tripped = AxisSimulator(limited).run(*_commands())
    assert tripped.trip_reason == [TRIP_REASONS[5]]


def test_a_new_simulator_is_at_rest_at_zero_with_its_sample_period(axis):
    simulator = AxisSimulator(axis, batch_size=2, sample_period=2e-3)
    assert simulator.sample_period == 2e-3
    np.testing.assert_array_equal(simulator.table_position, [0.0, 0.0])
    trace = simulator.run(np.zeros(5), np.zeros(5), np.zeros(5))
    np.testing.assert_array_equal(trace.feedback_position, 0.0)


def test_integer_commands_give_a_float_trace(axis):
    n = 50
    ints = AxisSimulator(axis).run(np.ones(n, dtype=int), np.zeros(n, dtype=int),
                                   np.zeros(n, dtype=int))
    floats = AxisSimulator(axis).run(np.ones(n), np.zeros(n), np.zeros(n))
    assert ints.command_position.dtype == np.float64
    np.testing.assert_array_equal(ints.command_position, floats.command_position)
    np.testing.assert_array_equal(ints.feedback_position, floats.feedback_position)


def test_the_refusals_of_noise_rng_and_reset_say_exactly_why(axis):
    noisy = dataclasses.replace(axis, measurement_noise=1e-4)
    with pytest.raises(ValueError, match=r'^measurement_noise > 0 needs a '
                                         r'numpy\.random\.Generator \(rng\)$'):
        AxisSimulator(noisy)
    with pytest.raises(ValueError, match='^rng must be one Generator or 2 of them, got 3$'):
        AxisSimulator(noisy, batch_size=2, rng=[np.random.default_rng(i) for i in range(3)])
    simulator = AxisSimulator(axis)
    for position in (math.nan, [math.inf]):
        with pytest.raises(ValueError, match='^reset position must be finite$'):
            simulator.reset(position)
    high = axis.gain_limits[0, 1]
    with pytest.raises(ValueError) as refused:
        simulator.set_gains([1e9, 0.05, 0.5])
    assert str(refused.value) == f'kpp = 1000000000.0 is above its maximum {high} 1/s'


def test_under_half_the_coulomb_torque_the_rigid_axis_creeps_steadily(axis):
    """
    Stuck under a constant torque below break-away, the axis creeps at one steady speed.

    The friction's smoothing band is 0.001 mm/s here, so stiff that only the friction step
    with its slope taken implicitly stays stable (an explicit step chatters at ten times the
    band). Loop at its minimum gains, torque put in as ``Kt kaf a_ref``, monitors off.
    """
    params = dataclasses.replace(
        axis, kpp=1.0, kvp=0.001, kvi=0.0, feedforward_mode='manual', kvf=0.0, kaf=0.01,
        torque_constant=0.01, torque_limit=0.0, motor_encoder_counts=0,
        max_following_error=1000.0, max_velocity=1e5, max_rms_torque=0.0,
        friction_smoothing_velocity=0.001, compliant_screw=False)
    coulomb = params.motor_coulomb_friction \
        + params.table_coulomb_friction * params.transmission_ratio_m
    n = 200
    a_ref = np.full(n, 0.5 * coulomb / (params.torque_constant * params.kaf))
    trace = AxisSimulator(params).run(np.zeros(n), np.zeros(n), a_ref)
    assert not trace.tripped.any()
    creep = trace.velocity[0, n // 2:]
    assert np.all((creep > 0.0) & (creep < params.friction_smoothing_velocity))
    np.testing.assert_allclose(creep, creep[-1], rtol=1e-6)


def test_the_kernel_gets_the_axial_stiffness_in_newtons_per_metre(axis):
    # The table's acceleration per metre of screw deflection is k / m, k = 50 N/um.
    a = continuous_plant(axis).a
    row, column = PLANT_STATES.index('table_v'), PLANT_STATES.index('table_x')
    assert a[row, column] == pytest.approx(-50e6 / axis.table_mass, rel=1e-12)


def test_the_mechanics_steps_are_1_to_64():
    params = load_table_config().x
    AxisSimulator(params, mechanics_steps=64)
    for steps in (0, 65):
        with pytest.raises(ValueError, match=f'^mechanics_steps must be 1 to 64, got {steps}$'):
            AxisSimulator(params, mechanics_steps=steps)
