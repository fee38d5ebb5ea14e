"""The margin screen (ipso_tuner.margin_screen) on the model's plants, without ROS."""

import math

import numpy as np
import pytest

from ipso_tuner.margin_screen import MarginLimits, MarginScreen
from servo_axis_sim.loop_margins import LoopMargin, LoopMargins, axis_margins, \
    axis_plant_response
from servo_axis_sim.table_config import load_table_config

TABLE = load_table_config()
DEFAULT = [460.0, 0.03, 0.6, 460.0, 0.04, 0.56]
STIFF_X = [500.0, 0.1, 1.0, 460.0, 0.04, 0.56]  # X velocity loop: 2.1 dB, 13.5 deg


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
