"""
Which crossing a margin is read at, on loops written point by point with known answers.

Each loop here is a handful of grid points whose magnitude and phase are chosen by hand, so
that the expected margin follows from the interpolation rule of
:func:`servo_model.loop_margins.open_loop_margin` by mental arithmetic (stated beside each
case), not from the code under test; and the model-margin helpers against what their
definitions say.
"""

import dataclasses
import math

import numpy as np
import pytest

from servo_axis_sim.model_margins import (axis_margins, axis_margins_batch, model_plant_response,
                                          axis_plant_response, without_nonlinear_friction)
from servo_axis_sim.table_config import load_table_config
from servo_model.loop_margins import loop_margins, open_loop_margin, velocity_loop_cliff

TABLE = load_table_config()


def _loop(magnitude, phase_deg):
    return np.asarray(magnitude, dtype=float) * np.exp(1j * np.radians(phase_deg))


FREQUENCY = np.array([1.0, 2.0, 4.0, 8.0, 16.0, 32.0])


def test_the_phase_margin_is_interpolated_between_the_two_points_around_the_crossing():
    # |L| = 2, 2, 0.5, 0.5: log|L| crosses zero half-way between points 1 and 2 (log 2 on
    # either side), where the phase is half-way from -120 to -140 deg: -130 deg, PM 50 deg,
    # at the geometric mean of 2 and 4 Hz.
    margin = open_loop_margin(FREQUENCY[:4], _loop([2, 2, 0.5, 0.5], [-100, -120, -140, -179]))
    assert margin.phase_margin_deg == pytest.approx(50.0, abs=1e-9)
    assert margin.crossover_hz == pytest.approx(math.sqrt(8.0), rel=1e-12)


def test_a_phase_that_falls_into_minus_180_at_nyquist_is_a_phase_crossover():
    # The phase ends exactly at -180 deg (a discrete loop's Nyquist frequency) coming from
    # -170 deg, on the way down from +60 deg: the last point is the phase crossover, with
    # |L| = 0.5 there: GM = 20 log10(2) = 6.02 dB. No phase fell through -180 before it.
    margin = open_loop_margin(FREQUENCY, _loop([4, 3, 2, 1.5, 0.8, 0.5],
                                               [-30, 20, 60, -100, -170, -180]))
    assert margin.gain_margin_db == pytest.approx(20.0 * math.log10(2.0), abs=1e-9)
    assert margin.phase_crossover_hz == 32.0


def test_a_phase_that_rests_at_minus_180_does_not_fall_into_it():
    # Already at -180 deg one point before the end: the Nyquist curve does not cross the
    # negative real axis at the last point, so there is no phase crossover at all.
    # (The last two points exactly real: -0.8 and -0.5.)
    loop = np.concatenate([_loop([4, 3, 2, 1.5], [-30, -60, -90, -120]), [-0.8 + 0j, -0.5 + 0j]])
    margin = open_loop_margin(FREQUENCY, loop)
    assert margin.gain_margin_db == math.inf and math.isnan(margin.phase_crossover_hz)


def test_the_bandwidth_is_read_from_the_closed_loop_given():
    # A closed loop of its own, first order with a 10 Hz corner, -3 dB at 10 Hz; the open
    # loop's L / (1 + L) would put it elsewhere.
    frequency = np.geomspace(0.1, 1000.0, 2001)
    closed = 1.0 / (1.0 + 1j * frequency / 10.0)
    open_loop = 1e3 / (1j * frequency)
    margin = open_loop_margin(frequency, open_loop, closed)
    assert margin.bandwidth_hz == pytest.approx(10.0, rel=2e-3)
    assert open_loop_margin(frequency, open_loop).bandwidth_hz > 100.0


def test_the_velocity_loop_cliff_alone_is_where_that_loop_s_own_margin_is_zero():
    params = TABLE.x
    plant = axis_plant_response(params)
    for alone in (False, True):
        kvp = velocity_loop_cliff(plant, params.kpp, params.kvi, velocity_loop_alone=alone,
                                  computation_delay=params.computation_delay)
        margins = loop_margins(plant, (params.kpp, kvp, params.kvi),
                               computation_delay=params.computation_delay,
                               velocity_loop_alone=alone)
        assert abs(margins.velocity_loop.gain_margin_db) < 1e-3
        # The upper cliff: just below it both margins hold, just above the gain margin not.
        below, above = (loop_margins(plant, (params.kpp, kvp * factor, params.kvi),
                                     computation_delay=params.computation_delay,
                                     velocity_loop_alone=alone).velocity_loop
                        for factor in (0.98, 1.02))
        assert below.gain_margin_db > 0.0 and below.phase_margin_deg > 0.0
        assert above.gain_margin_db < 0.0
    # Opening the position loop moves the cliff: the two are different numbers.
    cliffs = [velocity_loop_cliff(plant, params.kpp, params.kvi, velocity_loop_alone=alone)
              for alone in (False, True)]
    assert abs(cliffs[0] - cliffs[1]) > 1e-3 * cliffs[0]


def test_a_batch_of_model_margins_honours_the_axis_s_computation_delay():
    # Without the computation delay the loops lose one drive cycle of lag: more phase margin.
    params = dataclasses.replace(TABLE.x, computation_delay=False)
    gains = np.array([[params.kpp, params.kvp, params.kvi]])
    batch = axis_margins_batch(params, gains)[0]
    delayed = axis_margins(dataclasses.replace(params, computation_delay=True))
    assert batch.velocity_loop.phase_margin_deg > delayed.velocity_loop.phase_margin_deg + 1.0
    assert batch == axis_margins(params)


def test_without_nonlinear_friction_keeps_the_viscous_and_every_other_value():
    params = TABLE.x
    linear = without_nonlinear_friction(params)
    assert (linear.motor_coulomb_friction, linear.table_coulomb_friction,
            linear.stribeck_ratio) == (0.0, 0.0, 1.0)
    changed = {f.name for f in dataclasses.fields(params)
               if getattr(params, f.name) != getattr(linear, f.name)}
    assert changed <= {'motor_coulomb_friction', 'table_coulomb_friction', 'stribeck_ratio'}
    assert linear.motor_viscous_friction == params.motor_viscous_friction > 0.0


def test_a_batch_of_model_margins_passes_its_options_on():
    # The velocity loop with the position loop open has less low-frequency gain: another
    # margin than the cascade's, as loop_margins gives it for the same option.
    params = TABLE.x
    gains = np.array([[params.kpp, params.kvp, params.kvi]])
    alone = axis_margins_batch(params, gains, velocity_loop_alone=True)[0]
    plant = axis_plant_response(params)
    assert alone == loop_margins(plant, gains[0], computation_delay=params.computation_delay,
                                 velocity_loop_alone=True)
    assert alone != axis_margins_batch(params, gains)[0]


def test_the_model_margins_pass_the_sample_period_and_the_open_position_loop_on():
    # A 2 ms command period halves the drive rate: one drive cycle of delay is twice as long,
    # less phase margin than at 1 ms; and the velocity loop alone is another margin.
    params = TABLE.x
    gains = np.array([[params.kpp, params.kvp, params.kvi]])
    slow = axis_margins_batch(params, gains, sample_period=2e-3)[0]
    assert slow == axis_margins(params, sample_period=2e-3)
    assert slow.velocity_loop.phase_margin_deg < \
        axis_margins(params).velocity_loop.phase_margin_deg - 1.0
    alone = axis_margins(params, velocity_loop_alone=True)
    assert alone == loop_margins(axis_plant_response(params), gains[0],
                                 computation_delay=params.computation_delay,
                                 velocity_loop_alone=True)
    assert alone != axis_margins(params)


def test_the_modelled_table_of_a_rigid_axis_moves_with_the_motor_encoder():
    # One body: the table is where the screw puts it, so from the drive output both read the
    # same (the motor encoder is the position feedback).
    params = dataclasses.replace(TABLE.x, compliant_screw=False, position_feedback='motor_encoder')
    plant = axis_plant_response(params)
    np.testing.assert_allclose(plant.table_position, plant.position_feedback, rtol=1e-9)


def test_the_modelled_plant_at_another_command_period_is_sampled_at_its_drive_rate():
    # At Ts = 2 ms the drive holds its output for 2 ms / 8: the plant's response is the
    # continuous one sampled with that hold (the alias sum of test_plant_discretization).
    from test_plant_discretization import plant_polynomials, sampled_with_hold

    params = TABLE.x
    frequency = np.geomspace(5.0, 1500.0, 25)
    plant = model_plant_response(params, frequency, sample_period=2e-3)
    period = 2e-3 / params.loop_rate_multiple
    expected = sampled_with_hold(*plant_polynomials(params, 'motor'), frequency, period)
    np.testing.assert_allclose(plant.position_feedback, expected, rtol=1e-3)
