"""The margin screen (ipso_tuner.margin_screen) on the model's plants, without ROS."""

import math

import numpy as np
import pytest

from ipso_tuner.margin_screen import MarginLimits, MarginScreen, measurement_seed
from ipso_tuner.tuner_config import TunerSettings
from servo_axis_sim.model_margins import axis_margins, axis_plant_response
from servo_model.loop_margins import LoopMargin, LoopMargins, loop_margins
from servo_axis_sim.table_config import load_table_config

TABLE = load_table_config()
DEFAULT = [460.0, 0.03, 0.6, 460.0, 0.04, 0.56]
STIFF_X = [500.0, 0.08, 1.0, 460.0, 0.04, 0.56]  # X velocity 1.9 dB / 12 deg, position 7.1 / 79


def _screen(limits):
    return MarginScreen({axis: axis_plant_response(getattr(TABLE, axis)) for axis in 'xy'},
                        {axis: getattr(TABLE, axis).computation_delay for axis in 'xy'},
                        limits)


def test_the_predicted_margins_are_the_model_s_margins_of_each_axis():
    (predicted,) = _screen(MarginLimits(6.0, 30.0)).predict([STIFF_X])
    assert predicted['x'] == axis_margins(TABLE.x, STIFF_X[:3])
    assert predicted['y'] == axis_margins(TABLE.y, STIFF_X[3:])


def test_a_candidate_below_either_limit_is_unsafe_with_the_loop_named():
    screened = _screen(MarginLimits(6.0, 30.0)).screen([DEFAULT, STIFF_X])
    np.testing.assert_array_equal(screened.safe, [True, False])
    x = axis_margins(TABLE.x, STIFF_X[:3]).velocity_loop
    assert screened.reasons == ['', f'x velocity loop {x.gain_margin_db:.1f} dB < 6 dB; '
                                    f'x velocity loop {x.phase_margin_deg:.1f} deg < 30 deg']
    # Each limit alone; 0 is off.
    assert _screen(MarginLimits(0.0, 30.0)).screen([STIFF_X]).reasons[0] == \
        f'x velocity loop {x.phase_margin_deg:.1f} deg < 30 deg'
    assert _screen(MarginLimits(0.0, 0.0)).screen([STIFF_X]).safe.tolist() == [True]


def test_a_margin_that_could_not_be_read_counts_as_below_and_none_on_the_band_as_met():
    unread = LoopMargin(math.nan, math.nan, math.nan, math.nan)
    no_crossover = LoopMargin(math.inf, math.inf, math.nan, math.inf)
    limits = MarginLimits(6.0, 30.0)
    assert limits.violations({'x': LoopMargins(unread, no_crossover)}) == [
        'x velocity loop nan dB < 6 dB', 'x velocity loop nan deg < 30 deg']
    assert limits.violations({'x': LoopMargins(no_crossover, no_crossover)}) == []


@pytest.mark.parametrize('gain, phase', [(-1.0, 0.0), (math.inf, 0.0), (0.0, 90.0),
                                         (0.0, -5.0), (0.0, math.nan)])
def test_limits_out_of_range_are_refused(gain, phase):
    with pytest.raises(ValueError, match='least'):
        MarginLimits(gain, phase)


def test_candidates_of_another_shape_are_refused():
    with pytest.raises(ValueError, match=r'shape \(G, 6\)'):
        _screen(MarginLimits(6.0, 0.0)).predict([[1.0, 2.0, 3.0]])


def test_a_start_from_gains_below_the_limits_is_refused_with_the_violations():
    screen = _screen(MarginLimits(6.0, 30.0))
    assert screen.start_refusal(DEFAULT) == ''
    assert screen.start_refusal(STIFF_X) == (
        "the axes' gains are below the margin limits on the measured plants ("
        + screen.screen([STIFF_X]).reasons[0]
        + '): start from safer gains or lower the limits')


def test_a_violation_of_the_position_loop_alone_names_that_loop_only():
    # X 1000 / 0.02 / 0.3: velocity loop 12.5 dB, position loop 9.4 dB (python-control agrees
    # with the model, test_plant_discretization.py); Y as X.
    screened = _screen(MarginLimits(10.0, 0.0)).screen([[1000.0, 0.02, 0.3] * 2])
    assert screened.reasons == ['x position loop 9.4 dB < 10 dB; y position loop 9.4 dB < 10 dB']


def _loops(gain_db, phase_deg):
    margin = LoopMargin(gain_db, phase_deg, 100.0, 50.0)
    return {'x': LoopMargins(margin, LoopMargin(math.inf, 80.0, 10.0, 20.0)),
            'y': LoopMargins(LoopMargin(20.0, 60.0, 100.0, 50.0),
                             LoopMargin(20.0, 80.0, 10.0, 20.0))}


def test_a_margin_must_hold_the_limit_plus_the_guard_band():
    limits = MarginLimits(6.0, 30.0, margin_guard_db=0.5, margin_guard_deg=2.0)
    assert limits.violations(_loops(6.5, 32.0)) == []
    assert limits.violations(_loops(6.49, 31.99)) == [
        'x velocity loop 6.5 dB < 6 dB + 0.5 dB guard',
        'x velocity loop 32.0 deg < 30 deg + 2 deg guard']
    # Exactly at the limit is not enough with a guard, enough without.
    assert len(limits.violations(_loops(6.0, 30.0))) == 2
    assert MarginLimits(6.0, 30.0).violations(_loops(6.0, 30.0)) == []
    with pytest.raises(ValueError, match='margin_guard_deg'):
        MarginLimits(6.0, 30.0, margin_guard_deg=-1.0)


def test_the_slack_of_final_margins_is_the_least_margin_less_the_limit_without_guard():
    limits = MarginLimits(6.0, 30.0, margin_guard_db=0.5, margin_guard_deg=2.0)
    margins = {'x': {'velocity_loop': {'gain_margin_db': 6.2, 'phase_margin_deg': 29.0},
                     'position_loop': {'gain_margin_db': 12.0, 'phase_margin_deg': 70.0}},
               'y': {'velocity_loop': {'gain_margin_db': 7.0, 'phase_margin_deg': 33.0},
                     'position_loop': {'gain_margin_db': 5.5, 'phase_margin_deg': 60.0}}}
    slack = limits.slack(margins)
    assert slack['holds'] is False
    assert slack['gain_margin_slack_db'] == pytest.approx(-0.5)
    assert slack['gain_margin_worst_loop'] == 'y position loop'
    assert slack['phase_margin_slack_deg'] == pytest.approx(-1.0)
    assert slack['phase_margin_worst_loop'] == 'x velocity loop'
    assert MarginLimits(5.0, 0.0).slack(margins) == {
        'holds': True, 'gain_margin_slack_db': pytest.approx(0.5),
        'gain_margin_worst_loop': 'y position loop'}


def test_each_axis_is_screened_with_its_own_computation_delay():
    plants = {axis: axis_plant_response(getattr(TABLE, axis)) for axis in 'xy'}
    screen = MarginScreen(plants, {'x': True, 'y': False}, MarginLimits(6.0, 30.0))
    (predicted,) = screen.predict([DEFAULT])
    gains_y = DEFAULT[3:]
    assert predicted['y'] == loop_margins(plants['y'], gains_y, computation_delay=False)
    assert predicted['y'] != loop_margins(plants['y'], gains_y, computation_delay=True)
    assert predicted['x'] == loop_margins(plants['x'], DEFAULT[:3], computation_delay=True)
    # Without the delay the Y velocity loop has more phase margin (one 125 us cycle less lag).
    assert predicted['y'].velocity_loop.phase_margin_deg > \
        axis_margins(TABLE.y, gains_y).velocity_loop.phase_margin_deg + 5.0


def test_the_measurement_seed_of_each_axis_is_the_run_seed_doubled_plus_the_axis():
    assert [measurement_seed(5, 'x'), measurement_seed(5, 'y'), measurement_seed(0, 'y')] == \
        [10, 11, 1]


def test_limits_are_chosen_from_the_options_or_else_the_tuner_settings():
    settings = TunerSettings(min_gain_margin_db=4.0, min_phase_margin_deg=25.0,
                             margin_guard_db=0.7, margin_guard_deg=1.5)
    assert MarginLimits.chosen(settings, None, None).to_dict() == {
        'min_gain_margin_db': 4.0, 'min_phase_margin_deg': 25.0,
        'margin_guard_db': 0.7, 'margin_guard_deg': 1.5}
    chosen = MarginLimits.chosen(settings, 6, 30)
    assert chosen.to_dict() == {'min_gain_margin_db': 6.0, 'min_phase_margin_deg': 30.0,
                                'margin_guard_db': 0.7, 'margin_guard_deg': 1.5}
    assert type(chosen.min_gain_margin_db) is float
    # The tuner node's own range (0 .. 60 dB, 0 .. 89 deg), before anything starts.
    with pytest.raises(ValueError, match='min_gain_margin_db'):
        MarginLimits.chosen(settings, 61.0, None)
    with pytest.raises(ValueError, match='min_phase_margin_deg'):
        MarginLimits.chosen(settings, None, 89.5)


def test_a_limit_of_zero_is_off_and_a_small_one_is_not():
    assert MarginLimits(0.0, 30.0).violations(_loops(-5.0, 40.0)) == []
    assert MarginLimits(0.5, 0.0).violations(_loops(0.3, 10.0)) == [
        'x velocity loop 0.3 dB < 0.5 dB']


def test_a_screen_needs_a_plant_and_a_delay_for_each_axis():
    plants = {axis: axis_plant_response(getattr(TABLE, axis)) for axis in 'xy'}
    for given, delays in (({'x': plants['x']}, {'x': True, 'y': True}),
                          (plants, {'x': True})):
        with pytest.raises(ValueError, match="a plant and a computation delay for each of"):
            MarginScreen(given, delays, MarginLimits(6.0, 30.0))


def test_the_screen_returns_the_predicted_margins_of_every_candidate():
    screen = _screen(MarginLimits(6.0, 30.0))
    screened = screen.screen([DEFAULT, STIFF_X])
    assert screened.margins == screen.predict([DEFAULT, STIFF_X])
    assert screened.margins[1]['x'] == axis_margins(TABLE.x, STIFF_X[:3])
