"""
Tests of contour_eval.window_assembler that kill the mutants the other tests let survive.

The mutation runs (``scripts/mutation.py``, ``docs/mutation.md``) found these promises
unchecked: the limits of a circle geometry and the refusals' messages, every field of an
abandoned window, the trip reason of the first tripped sample, the first gains of a window
whose gains change, the message for a window that holds other gains than requested, a request
whose gains appear on one axis only, the gain search counted from the request, table
metrics that need both axes' table positions; then the edges of every lateness, restart and
overwrite rule (to the sample and to the block that reports), the default configuration, the
early blocks' bound, a block longer than the ring and samples a late block must not replace.
Blocks here are fed with sizes of their own.
"""

import dataclasses
import math

import numpy as np
import pytest

from contour_eval.window_assembler import (AssemblerConfig, CircleGeometry, RequestRefused,
                                           RESTARTED, STREAMS, WindowAssembler)

PERIOD = 40
START = 20
GEOMETRY = CircleGeometry(center_x=1.0, center_y=2.0, radius=10.0, sample_period=0.001,
                          circle_start_seq=START, samples_per_period=PERIOD)
OLD = (30.0, 0.02, 0.5)
NEW = (35.0, 0.025, 0.6)
OTHER = (40.0, 0.03, 0.7)
CONFIG = AssemblerConfig(lateness_samples=15)


def _xy(first, count, radius=10.0):
    angle = 2.0 * np.pi * (np.arange(first, first + count) - START) / PERIOD
    return 1.0 + radius * np.cos(angle), 2.0 + radius * np.sin(angle)


def feed(assembler, first, count, gains=OLD, streams=('setpoint', 'x', 'y'), tripped=False,
         reason='', table=(False, False), block=10):
    """Feed samples in blocks of at most ``block`` samples; return the results reported."""
    results = []
    while count > block:
        results += feed(assembler, first, block, gains, streams, tripped, reason, table, block)
        first, count = first + block, count - block
    for stream in streams:
        if stream == 'setpoint':
            results += assembler.add_setpoint(first, *_xy(first, count), GEOMETRY)
            continue
        index = 'xy'.index(stream)
        position = _xy(first, count, 10.01)[index]
        gains_here = gains[index] if isinstance(gains[0], tuple) else gains
        results += assembler.add_feedback(
            stream, first, position, gains_here, 1, tripped, reason,
            table_position=position if table[index] else None)
    return results


def test_the_smallest_geometry_is_accepted_and_anything_smaller_refused():
    CircleGeometry(0.0, 0.0, radius=0.5, sample_period=1e-3, circle_start_seq=0,
                   samples_per_period=1)
    for radius, period in ((0.0, 1e-3), (1.0, 0.0), (-1.0, 1e-3)):
        with pytest.raises(ValueError, match=rf'^radius \({radius} mm\) and sample_period '
                                             rf'\({period} s\) must be positive$'):
            CircleGeometry(0.0, 0.0, radius, period, 0, 10)
    for samples, start in ((0, 0), (10, -1)):
        with pytest.raises(ValueError, match=rf'^samples_per_period \({samples}\) must be >= 1 '
                                             rf'and circle_start_seq \({start}\) >= 0$'):
            CircleGeometry(0.0, 0.0, 1.0, 1e-3, start, samples)


def test_refused_requests_say_why():
    assembler = WindowAssembler(dataclasses.replace(CONFIG, max_pending_requests=1))
    with pytest.raises(RequestRefused, match='^settle_samples must be >= 0, not -2$'):
        assembler.request_window(OLD, OLD, -2)
    assembler.request_window(OLD, OLD, 0)
    with pytest.raises(RequestRefused,
                       match=r'^1 requested windows are outstanding \(max_pending_requests\)$'):
        assembler.request_window(OLD, OLD, 0)


def test_an_abandoned_window_reports_its_samples_and_nothing_else():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 30)
    other = dataclasses.replace(GEOMETRY, radius=12.0)
    results = assembler.add_setpoint(30, *_xy(30, 10), other)
    result, = [r for r in results if r.period_index == 0]
    expected = (0, START, START + PERIOD - 1)
    assert (result.window_id, result.first_seq, result.last_seq) == expected
    assert result.sample_count == 0 and result.valid is False
    assert result.gains_constant is False
    assert result.reason == 'the circle geometry changed (a new trajectory run)'
    for gains in (result.gains_x, result.gains_y):
        assert len(gains) == 3 and all(math.isnan(g) for g in gains)
    for metrics in (result.metrics, result.table_metrics):
        assert all(np.isnan(v) for v in metrics.as_dict().values())
    assert result.last_sample_time == (START + PERIOD - 1) * 0.001


def test_the_trip_reason_is_that_of_the_first_tripped_sample_and_reasons_are_joined():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 30)
    feed(assembler, 30, 10, streams=('setpoint', 'y'))
    feed(assembler, 30, 10, streams=('x',), tripped=True, reason='overcurrent')
    results = feed(assembler, 40, 100, tripped=True)
    result, = [r for r in results if r.period_index == 0]
    assert result.reason == 'x axis tripped: overcurrent; y axis tripped: ?'


def test_a_window_whose_gains_change_reports_the_gains_of_its_first_sample():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 21)
    results = feed(assembler, 21, 100, gains=NEW)
    result, = [r for r in results if r.period_index == 0]
    assert result.gains_x == OLD and result.gains_y == OLD
    assert result.gains_constant is False
    assert result.reason == 'the x gains changed inside the window; the y gains changed ' \
                            'inside the window'


def test_a_requested_window_that_holds_other_constant_gains_says_so():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 70)
    window_id = assembler.request_window(NEW, NEW, settle_samples=10)
    feed(assembler, 70, 5, gains=NEW)
    results = feed(assembler, 75, 100, gains=OTHER)
    result, = [r for r in results if r.window_id == window_id]
    assert result.first_seq == 80 and result.gains_constant is True
    assert result.reason == 'the gains in the window are not the requested ones'
    assert result.gains_x == OTHER


def test_gains_requested_for_both_axes_that_appear_on_one_axis_only_are_not_found():
    config = dataclasses.replace(CONFIG, max_gain_search_samples=100)
    assembler = WindowAssembler(config)
    window_id = assembler.request_window(NEW, OLD, settle_samples=0)
    results = feed(assembler, 0, 200, gains=(OLD, OLD))
    result, = [r for r in results if r.window_id == window_id]
    assert result.reason == ('the requested gains did not appear on both axes within 100 '
                             'samples after the request')


def test_a_requested_window_starts_at_the_first_sample_with_the_gains_plus_settle():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 70)
    window_id = assembler.request_window(NEW, NEW, settle_samples=3)
    feed(assembler, 70, 7)
    results = feed(assembler, 77, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and result.first_seq == 80


def test_the_gain_search_counts_from_the_request_not_from_sample_0():
    config = dataclasses.replace(CONFIG, max_gain_search_samples=50)
    assembler = WindowAssembler(config)
    feed(assembler, 0, 200)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    assert all(r.window_id != window_id for r in feed(assembler, 200, 40))
    assert assembler.pending_requests == 1
    results = feed(assembler, 240, 20)
    result, = [r for r in results if r.window_id == window_id]
    assert 'did not appear on both axes within 50 samples' in result.reason


def test_gains_found_in_the_block_that_crosses_the_search_limit_are_used():
    config = dataclasses.replace(CONFIG, max_gain_search_samples=30)
    assembler = WindowAssembler(config)
    feed(assembler, 0, 60)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 60, 20)
    feed(assembler, 80, 10, gains=NEW, streams=('setpoint', 'x'))
    # Y's block reaches 20 samples further: 99 - 59 > 30, but its gains appeared at 80.
    feed(assembler, 80, 20, gains=NEW, streams=('y',), block=20)
    results = feed(assembler, 90, 10, gains=NEW, streams=('setpoint', 'x'))
    results += feed(assembler, 100, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and result.first_seq == 80


def test_a_requested_window_is_reported_with_the_block_that_completes_it():
    assembler = WindowAssembler(AssemblerConfig(lateness_samples=100))
    feed(assembler, 0, 70)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    results = feed(assembler, 70, PERIOD - 1, gains=NEW)
    assert all(r.window_id != window_id for r in results)
    results = feed(assembler, 70 + PERIOD - 1, 1, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and (result.first_seq, result.last_seq) == (70, 70 + PERIOD - 1)


def test_table_metrics_need_the_table_position_of_both_axes():
    for table in ((True, False), (False, True)):
        assembler = WindowAssembler(CONFIG)
        results = feed(assembler, 0, 100, table=table)
        result, = [r for r in results if r.period_index == 0]
        assert result.valid
        assert all(np.isnan(v) for v in result.table_metrics.as_dict().values())
    both = [r for r in feed(WindowAssembler(CONFIG), 0, 100, table=(True, True))
            if r.period_index == 0][0]
    np.testing.assert_array_equal(both.table_metrics.fitness, both.metrics.fitness)


def test_blocks_of_one_sample_are_taken_and_malformed_blocks_refused_with_the_reason():
    assembler = WindowAssembler(CONFIG)
    results = []
    for seq in range(100):
        results += feed(assembler, seq, 1)
    assert [r.period_index for r in results if r.valid] == [0, 1]
    message = '^a block needs 1-D per-sample arrays of one common, non-zero length$'
    for x, y in (([], []), ([1.0], [1.0, 2.0]), ([[1.0]], [[1.0]])):
        with pytest.raises(ValueError, match=message):
            assembler.add_setpoint(200, x, y, GEOMETRY)
    with pytest.raises(ValueError, match='^first_seq must be >= 0, not -1$'):
        assembler.add_setpoint(-1, [1.0], [1.0], GEOMETRY)
    with pytest.raises(ValueError, match=r"^axis must be one of \('x', 'y'\), not 'z'$"):
        assembler.add_feedback('z', 0, [1.0], OLD, 1, False)


def test_a_trip_without_a_reason_is_reported_as_unknown():
    assembler = WindowAssembler(CONFIG)
    results = []
    for first in range(0, 100, 10):
        results += assembler.add_setpoint(first, *_xy(first, 10), GEOMETRY)
        for index, axis in enumerate('xy'):
            results += assembler.add_feedback(axis, first, _xy(first, 10)[index], OLD, 1,
                                              axis == 'x')
    result, = [r for r in results if r.period_index == 0]
    assert result.reason == 'x axis tripped: ?'


def _one(assembler, stream, seq, gains=OLD, count=1):
    """Feed ``count`` samples of one stream from ``seq``; return the results reported."""
    return feed(assembler, seq, count, gains, streams=(stream,), block=count)


def _abandoned_at(assembler, window_id, first, last):
    """Feed single samples (old gains) from ``first``; return where and how it is given up."""
    reported = []
    for seq in range(first, last):
        reported += [(seq, r) for r in feed(assembler, seq, 1) if r.window_id == window_id]
    (seq, result), = reported
    assert result.status == 'gains_mismatch'
    return seq, result


def _first_period(results):
    return [r for r in results if r.window_id == 0 and r.period_index == 0]


def test_a_default_assembler_has_the_default_config():
    assert WindowAssembler().config == AssemblerConfig()
    assert WindowAssembler().capacity == 0


def test_feedback_blocks_before_the_geometry_are_kept_up_to_max_early_blocks():
    assembler = WindowAssembler(dataclasses.replace(CONFIG, max_early_blocks=2))
    for first in (20, 30):
        assert _one(assembler, 'x', first, count=10) == []
    assert _one(assembler, 'y', 20, count=40) == []
    feed(assembler, 20, 40, streams=('setpoint',))
    results = feed(assembler, 40, 20, streams=('x',)) + feed(assembler, 60, 40)
    result, = _first_period(results)
    assert result.first_seq == START and result.reason == 'samples missing: 10 x'


def test_a_periodic_window_opens_with_the_first_sample_of_its_period():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, START)
    assert assembler.pending_windows == 0
    feed(assembler, START, 1)
    assert assembler.pending_windows == 1
    feed(assembler, START + 1, PERIOD - 2)
    assert assembler.pending_windows == 1
    result, = feed(assembler, START + PERIOD - 1, 2)
    assert result.valid and result.period_index == 0
    assert assembler.pending_windows == 1


@pytest.mark.parametrize('stream', ['setpoint', 'y'])
def test_a_stalled_window_is_evaluated_just_before_its_first_sample_is_overwritten(stream):
    """
    X stops one sample short of the first period; the other streams hold all of it.

    The window waits (X has not reached its end) until a block of ``stream`` would
    overwrite the window's first sample: sample ``START + capacity`` (ring slot of START).
    """
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, START + PERIOD - 1)
    feed(assembler, START + PERIOD - 1, 1, streams=('setpoint', 'y'))
    capacity = assembler.capacity
    assert capacity == 2 * PERIOD + CONFIG.lateness_samples
    reported = []
    for seq in range(START + PERIOD, START + capacity + 5):
        reported += [(seq, r) for r in _first_period(_one(assembler, stream, seq))]
    (seq, result), = reported
    assert seq == START + capacity
    assert result.reason == 'samples missing: 1 x'


def test_a_window_with_a_lost_sample_is_evaluated_once_every_stream_is_lateness_past_it():
    assembler = WindowAssembler(CONFIG)
    last = START + PERIOD - 1
    feed(assembler, 0, last)
    feed(assembler, last, 1, streams=('setpoint', 'y'))
    reported = []
    for seq in range(last + 1, last + CONFIG.lateness_samples + 5):
        for stream in STREAMS:
            reported += [(seq, stream, r) for r in _first_period(_one(assembler, stream, seq))]
    (seq, stream, result), = reported
    assert (seq, stream) == (last + CONFIG.lateness_samples + 1, 'y')
    assert result.reason == 'samples missing: 1 x'


def test_a_window_waits_for_its_last_sample_that_arrives_after_a_later_one():
    assembler = WindowAssembler(CONFIG)
    last = START + PERIOD - 1
    feed(assembler, 0, last)
    results = feed(assembler, last, 1, streams=('setpoint', 'y'))
    results += _one(assembler, 'x', last + 1)
    results += feed(assembler, last + 1, 1, streams=('setpoint', 'y'))
    assert _first_period(results) == []
    result, = _first_period(_one(assembler, 'x', last))
    assert result.valid and result.reason == ''


@pytest.mark.parametrize('stream', ['setpoint', 'x'])
@pytest.mark.parametrize('newest, restarts', [(24, False), (25, True)])
def test_a_block_at_sample_0_restarts_the_run_only_beyond_the_lateness(
        stream, newest, restarts):
    """A block of 10 at sample 0 is a reordering while the stream is at most 9 + 15 ahead."""
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, newest + 1)
    window_id = assembler.request_window(OTHER, OTHER, settle_samples=0)
    results = _one(assembler, stream, 0, count=10)
    if restarts:
        assert {r.window_id for r in results} == {0, window_id}
        assert {r.reason for r in results} == {RESTARTED}
    else:
        assert results == [] and assembler.pending_requests == 1


def test_a_request_after_a_one_sample_restart_searches_from_the_next_sample():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 30)
    restarted = _one(assembler, 'setpoint', 0)
    assert {r.reason for r in restarted} == {RESTARTED}
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    # The gains appear on sample 1, in the lead-in: the search starts with period 1.
    assert assembler.sample_demand() == START + 2 * PERIOD - 1
    results = feed(assembler, 0, 1, gains=NEW, streams=('x', 'y'))
    results += feed(assembler, 1, START + 2 * PERIOD, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert (result.first_seq, result.valid) == (START + PERIOD, True)


def test_the_gain_search_of_a_request_before_any_sample_counts_from_sample_0():
    config = dataclasses.replace(CONFIG, max_gain_search_samples=30)
    assembler = WindowAssembler(config)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    seq, result = _abandoned_at(assembler, window_id, 0, 40)
    assert seq == 30 and 'did not appear on both axes within 30 samples' in result.reason


def test_without_lateness_a_request_before_any_sample_finds_gains_on_the_first_sample_searched():
    assembler = WindowAssembler(dataclasses.replace(CONFIG, lateness_samples=0))
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    results = _one(assembler, 'setpoint', 0, count=10)
    results += feed(assembler, 0, 10, gains=NEW, streams=('x', 'y'))
    results += feed(assembler, 10, 150, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.first_seq == START + PERIOD  # the search starts with period 1


def test_a_search_held_at_an_undecided_sample_places_the_window_at_the_first_match():
    """X lacks sample 65 (old gains); once it is lost the search from 65 finds 70."""
    assembler = WindowAssembler(CONFIG)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 0, 60)
    feed(assembler, 60, 10, streams=('setpoint', 'y'))
    _one(assembler, 'x', 60, count=5)
    _one(assembler, 'x', 66, count=4)
    results = feed(assembler, 70, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and result.first_seq == 70


def test_a_match_before_an_undecided_sample_is_placed_at_once():
    """X lacks sample 75, after the gains appear at 70: the window is placed regardless."""
    config = dataclasses.replace(CONFIG, lateness_samples=100, max_gain_search_samples=60)
    assembler = WindowAssembler(config)
    feed(assembler, 0, 70)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 70, 10, gains=NEW, streams=('setpoint', 'y'))
    _one(assembler, 'x', 76, gains=NEW, count=4)
    _one(assembler, 'x', 70, gains=NEW, count=5)
    results = feed(assembler, 80, 200, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.first_seq == 70 and result.reason == 'samples missing: 1 x'


def test_the_search_never_goes_back_before_the_request():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 30, gains=NEW)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 30, 30)
    results = feed(assembler, 60, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and result.first_seq == 60


def test_a_block_longer_than_the_ring_keeps_its_newest_samples():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 20)
    capacity = 2 * PERIOD + CONFIG.lateness_samples
    results = feed(assembler, 20, 3 * capacity, block=3 * capacity)
    results += feed(assembler, 20 + 3 * capacity, 100)
    valid = sorted(r.period_index for r in results if r.valid)
    assert valid[0] > 0 and valid == list(range(valid[0], valid[0] + len(valid)))
    assert len(valid) >= 3


def test_samples_already_held_are_not_replaced_by_late_or_repeated_blocks():
    """A repeated block (other positions) and an older one for the same slots change nothing."""
    reference = [r for r in feed(WindowAssembler(CONFIG), 0, 300) if r.period_index == 4]
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 200)
    capacity = assembler.capacity
    for first in (190, 190 - capacity):
        assembler.add_feedback('x', first, np.full(10, 50.0), OLD, 1, False)
    result, = [r for r in feed(assembler, 200, 100) if r.period_index == 4]
    assert result.valid
    assert result.metrics == reference[0].metrics


def test_a_sample_absent_before_the_gains_is_lost_exactly_lateness_samples_later():
    """
    X lacks sample 70 (just before the gains appear at 71): it is undecided until both axes
    reach 70 + lateness, and the window, complete by then, is placed and reported at once.
    """
    lateness = 50
    assembler = WindowAssembler(dataclasses.replace(CONFIG, lateness_samples=lateness))
    feed(assembler, 0, 70)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    reported = []
    for seq in range(70, 190):
        gains = OLD if seq == 70 else NEW
        for stream in STREAMS:
            if (stream, seq) != ('x', 70):
                reported += [(seq, stream, r) for r in _one(assembler, stream, seq, gains)
                             if r.window_id == window_id]
    (seq, stream, result), = reported
    assert (seq, stream) == (70 + lateness, 'y')
    assert result.valid and result.first_seq == 71


@pytest.mark.parametrize('oldest_held, first_period', [(140, 3), (139, 2)])
def test_periods_that_left_the_ring_when_a_stream_jumps_ahead_are_not_reported(
        oldest_held, first_period):
    """
    The setpoint jumps ahead to ``oldest_held + capacity - 1``: periods from the one holding
    ``oldest_held`` on are reported, the earlier ones (but period 0, already open) never.
    """
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 30)
    newest = oldest_held + assembler.capacity - 1
    results = _one(assembler, 'setpoint', 200, count=newest - 199)
    results += feed(assembler, 30, newest - 29, streams=('x', 'y'))
    results += feed(assembler, newest + 1, 200)
    periods = sorted({r.period_index for r in results if r.window_id == 0})
    assert periods[:2] == [0, first_period]
    assert periods == [0, *range(first_period, periods[-1] + 1)]


# The search from period 1 on and the sample demand (fast mode paced by the evaluator) ---------

def test_a_lead_in_sample_is_in_period_minus_1():
    assert [GEOMETRY.period_index(seq) for seq in (0, START - 1, START, START + PERIOD)] == \
        [-1, -1, 0, 1]


def test_a_request_searches_only_the_samples_after_it():
    """The same gains were on samples 60..79 before the request (a candidate measured again)."""
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 60)
    feed(assembler, 60, 20, gains=NEW)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    results = feed(assembler, 80, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert (result.first_seq, result.valid) == (80, True)


def test_a_search_held_at_an_undecided_sample_goes_on_from_there_not_before():
    """X lacks 85 in a search with no match: the search goes on from 85, not from 75 (NEW)."""
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 60)
    feed(assembler, 60, 20, gains=NEW)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 80, 10, streams=('setpoint', 'y'))
    _one(assembler, 'x', 80, count=5)
    _one(assembler, 'x', 86, count=4)
    results = feed(assembler, 90, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.first_seq == 90


def test_the_gain_search_after_a_one_sample_restart_counts_from_that_sample():
    config = dataclasses.replace(CONFIG, max_gain_search_samples=100)
    assembler = WindowAssembler(config)
    feed(assembler, 0, 30)
    _one(assembler, 'setpoint', 0)  # the restart: newest seen is 0 again
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 0, 1, streams=('x', 'y'))
    assert _abandoned_at(assembler, window_id, 1, 110)[0] == 101


def test_single_sample_blocks_from_sample_0_without_lateness_are_no_restart():
    assembler = WindowAssembler(dataclasses.replace(CONFIG, lateness_samples=0))
    window_id = assembler.request_window(OLD, OLD, settle_samples=0)
    results = []
    for seq in range(START + 2 * PERIOD):
        results += feed(assembler, seq, 1)
    assert RESTARTED not in {r.reason for r in results}
    result, = [r for r in results if r.window_id == window_id]
    assert (result.first_seq, result.valid) == (START + PERIOD, True)


def test_a_circle_from_sample_0_evaluates_its_first_samples():
    geometry = dataclasses.replace(GEOMETRY, circle_start_seq=0)
    assembler = WindowAssembler(CONFIG)
    results = []
    for first in range(0, PERIOD, 10):
        angle = 2.0 * np.pi * np.arange(first, first + 10) / PERIOD
        x, y = 1.0 + 10.0 * np.cos(angle), 2.0 + 10.0 * np.sin(angle)
        results += assembler.add_setpoint(first, x, y, geometry)
        for axis, position in (('x', 1.0 + 10.01 * np.cos(angle)),
                               ('y', 2.0 + 10.01 * np.sin(angle))):
            results += assembler.add_feedback(axis, first, position, OLD, 1, False, '')
    result, = results
    assert result.valid
    np.testing.assert_allclose(result.metrics.fitness, 0.01)


def test_the_demand_of_period_0_is_its_own_end_while_it_is_pending():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, START + 20)
    assert assembler.pending_windows == 1
    assert assembler.sample_demand() == START + PERIOD - 1


def test_a_request_after_period_1_began_demands_its_window_from_the_next_sample():
    assembler = WindowAssembler(CONFIG)
    feed(assembler, 0, 80)
    assembler.request_window(NEW, NEW, settle_samples=5)
    assert assembler.sample_demand() == 80 + 5 + PERIOD - 1


def test_the_demand_extends_once_the_streams_reach_the_window_end_exactly():
    """Settle 10 puts the window end on a block end (109): reached == end counts as reached."""
    missing = WindowAssembler(dataclasses.replace(CONFIG, max_gain_search_samples=100))
    feed(missing, 0, 60)
    missing.request_window(NEW, NEW, settle_samples=10)
    feed(missing, 60, 50)  # the old gains up to the end the window would have
    assert missing.sample_demand() == 59 + 100 + 1
    lost = WindowAssembler(CONFIG)
    feed(lost, 0, 60)
    lost.request_window(NEW, NEW, settle_samples=10)
    feed(lost, 60, 20, gains=NEW)
    feed(lost, 80, 10, gains=NEW, streams=('setpoint', 'y'))
    _one(lost, 'x', 81, gains=NEW, count=9)  # X lacks 80, inside the window 70..109
    feed(lost, 90, 20, gains=NEW)
    assert lost.sample_demand() == 109 + CONFIG.lateness_samples + 1


def test_a_request_before_joining_a_stream_far_along_counts_its_search_from_there():
    """An evaluator (re)started while the stream stands at 70 000: no false gains mismatch."""
    config = dataclasses.replace(CONFIG, max_gain_search_samples=100)
    assembler = WindowAssembler(config)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    results = feed(assembler, 70_000, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert (result.first_seq, result.valid) == (70_000, True)


def test_a_request_before_a_stream_that_starts_at_sample_1_counts_its_search_from_sample_1():
    assembler = WindowAssembler(dataclasses.replace(CONFIG, max_gain_search_samples=100))
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    assert _abandoned_at(assembler, window_id, 1, 120)[0] == 101


def test_a_request_after_early_feedback_counts_its_search_from_after_that_feedback():
    """Feedback of sample 0 before any setpoint: the request is after it, at sample 0."""
    assembler = WindowAssembler(dataclasses.replace(CONFIG, max_gain_search_samples=100))
    feed(assembler, 0, 1, streams=('x', 'y'))
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 0, 1, streams=('setpoint',))
    assert _abandoned_at(assembler, window_id, 1, 120)[0] == 101
