"""
Tests of servo_axis_sim.axis_model that kill the mutants the other axis tests let survive.

The first mutation run (``scripts/mutation.py``, ``docs/mutation.md``) found these promises of
the Python-level model unchecked: the velocity-loop bandwidth, the reversal estimate with
gains given explicitly, the linear-scale reading of the table position, the command echoed in
the trace, the refusals' messages, and measurement noise drawn per axis generator.
"""

import dataclasses
import math

import numpy as np
import pytest

from servo_axis_sim.axis_model import AxisSimulator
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
