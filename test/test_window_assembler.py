"""Tests of contour_eval.window_assembler: alignment by index, validity rules, memory bound."""

import dataclasses

import numpy as np
import pytest

from contour_eval.window_assembler import (AssemblerConfig, CircleGeometry, RequestRefused,
                                           WindowAssembler)

SAMPLES_PER_PERIOD = 40
CIRCLE_START = 20
BLOCK = 10
RADIUS = 10.0
GEOMETRY = CircleGeometry(center_x=1.0, center_y=2.0, radius=RADIUS, sample_period=0.001,
                          circle_start_seq=CIRCLE_START, samples_per_period=SAMPLES_PER_PERIOD)
GAINS = (30.0, 0.02, 0.5)
NEW_GAINS = (35.0, 0.025, 0.6)
OFFSET = 0.01  # radial offset of the feedback [mm]
CONFIG = AssemblerConfig(lateness_samples=15)


def circle(first_seq, radius=RADIUS):
    """Return (x, y) of one block of samples on the test circle, one period per 40 samples."""
    angle = 2.0 * np.pi * (np.arange(first_seq, first_seq + BLOCK) - CIRCLE_START) \
        / SAMPLES_PER_PERIOD
    return (GEOMETRY.center_x + radius * np.cos(angle),
            GEOMETRY.center_y + radius * np.sin(angle))


def _events(first, end, streams=('setpoint', 'x', 'y')):
    """Return the blocks of ``first`` up to (not including) ``end``, in order."""
    return [(stream, seq) for seq in range(first, end, BLOCK) for stream in streams]


def blocks(periods, streams=('setpoint', 'x', 'y')):
    """Return the (stream, first_seq) of every block of a run up to the end of ``periods``."""
    return _events(0, CIRCLE_START + periods * SAMPLES_PER_PERIOD, streams)


def deliver(assembler, events, gains=lambda axis, first: GAINS, tripped=lambda a, f: False,
            offset=OFFSET):
    """Feed blocks to the assembler; return every result it reported."""
    results = []
    for stream, first in events:
        if stream == 'setpoint':
            x, y = circle(first)
            results += assembler.add_setpoint(first, x, y, GEOMETRY)
        else:
            position = circle(first, RADIUS + offset)['xy'.index(stream)]
            axis_gains = gains(stream, first)
            results += assembler.add_feedback(
                stream, first, position, axis_gains, 1 if axis_gains == GAINS else 2,
                tripped(stream, first), 'following error too large')
    return results


def by_period(results):
    """Return the periodic results keyed by period index."""
    return {r.period_index: r for r in results if r.window_id == 0}


def test_in_order_run_gives_one_valid_result_per_period():
    results = deliver(WindowAssembler(CONFIG), blocks(4))
    assert [r.period_index for r in results] == [0, 1, 2, 3]
    for period, result in enumerate(results):
        assert result.valid and result.reason == '' and result.status == 'ok'
        assert result.first_seq == CIRCLE_START + period * SAMPLES_PER_PERIOD
        assert result.last_seq == result.first_seq + SAMPLES_PER_PERIOD - 1
        assert result.sample_count == SAMPLES_PER_PERIOD
        assert result.gains_x == GAINS and result.gains_y == GAINS and result.gains_constant
        np.testing.assert_allclose(result.metrics.fitness, OFFSET)
        np.testing.assert_allclose(result.metrics.contour_error_max, OFFSET)
        np.testing.assert_allclose(result.last_sample_time, result.last_seq * 0.001)


def locally_reordered(events, chunk, order):
    """Return the events with every run of ``chunk`` consecutive events put in a new order."""
    return [e for start in range(0, len(events), chunk)
            for e in order(events[start:start + chunk])]


def test_reordered_and_duplicated_blocks_give_the_same_results():
    events = blocks(4)
    reference = by_period(deliver(WindowAssembler(CONFIG), events))
    rng = np.random.default_rng(4)
    chunk = 9  # three blocks of each stream: reordered by up to 30 samples
    shuffled = locally_reordered(events, chunk, lambda part: [part[i] for i in
                                                              rng.permutation(len(part))])
    reversed_ = locally_reordered(events, chunk, lambda part: part[::-1])
    doubled = [event for event in events for _ in range(2)]
    config = dataclasses.replace(CONFIG, lateness_samples=3 * BLOCK)
    for order in (shuffled, reversed_, doubled):
        results = by_period(deliver(WindowAssembler(config), order))
        assert sorted(results) == sorted(reference)
        for period, result in results.items():
            assert result.valid, result.reason
            np.testing.assert_allclose(result.metrics.fitness, reference[period].metrics.fitness)


def test_missing_block_invalidates_its_period_once_later_samples_arrived():
    lost = ('x', CIRCLE_START + SAMPLES_PER_PERIOD + 10)  # inside period 1
    results = deliver(WindowAssembler(CONFIG), [e for e in blocks(4) if e != lost])
    periods = by_period(results)
    assert [r.period_index for r in results] == [0, 1, 2, 3]
    assert not periods[1].valid
    assert periods[1].reason == f'samples missing: {BLOCK} x'
    assert periods[1].status == 'samples_missing'
    assert periods[1].sample_count == SAMPLES_PER_PERIOD - BLOCK
    assert np.isnan(periods[1].metrics.fitness)
    assert all(periods[p].valid for p in (0, 2, 3))


def test_last_period_waits_for_lateness_before_declaring_samples_lost():
    lost = ('y', CIRCLE_START + SAMPLES_PER_PERIOD - BLOCK)  # last block of period 0
    assembler = WindowAssembler(CONFIG)
    events = [e for e in blocks(1) if e != lost]
    assert deliver(assembler, events) == []
    # One more block (10 samples) is within the lateness of 15 samples, the second is not.
    assert deliver(assembler, blocks(2)[len(blocks(1)):][:3]) == []
    late = deliver(assembler, blocks(2)[len(blocks(1)) + 3:][:3])
    assert [(r.period_index, r.valid, r.reason) for r in late] == [
        (0, False, f'samples missing: {BLOCK} y')]


def test_tripped_axis_invalidates_the_period():
    trip_seq = CIRCLE_START + 2 * SAMPLES_PER_PERIOD
    results = by_period(deliver(WindowAssembler(CONFIG), blocks(3),
                                tripped=lambda axis, first: axis == 'y' and first == trip_seq))
    assert results[0].valid and results[1].valid
    assert not results[2].valid
    assert results[2].reason == 'y axis tripped: following error too large'
    assert results[2].status == 'tripped'


def test_gain_change_inside_the_period_invalidates_it():
    switch = CIRCLE_START + SAMPLES_PER_PERIOD + 20  # in the middle of period 1
    results = by_period(deliver(WindowAssembler(CONFIG), blocks(3),
                                gains=lambda axis, first: NEW_GAINS
                                if axis == 'x' and first >= switch else GAINS))
    assert results[0].valid
    assert not results[1].valid and not results[1].gains_constant
    assert results[1].reason == 'the x gains changed inside the window'
    assert results[1].status == 'gains_mismatch'
    assert results[1].gains_x == GAINS
    assert results[2].valid and results[2].gains_x == NEW_GAINS and results[2].gains_y == GAINS


def test_requested_window_starts_after_the_gains_appear_plus_settle():
    assembler = WindowAssembler(CONFIG)
    events = blocks(4)
    first_part = events[:3 * 6]  # samples 0..59 of every stream
    assert [r.period_index for r in deliver(assembler, first_part)] == [0]
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=5)
    assert window_id == 1
    switch = 80  # the axes apply the new gains from this block on
    results = deliver(assembler, events[len(first_part):],
                      gains=lambda axis, first: NEW_GAINS if first >= switch else GAINS)
    requested = [r for r in results if r.window_id == window_id]
    assert len(requested) == 1
    result = requested[0]
    assert result.valid, result.reason
    assert (result.first_seq, result.last_seq) == (switch + 5, switch + 5 + SAMPLES_PER_PERIOD - 1)
    assert result.gains_x == NEW_GAINS and result.gains_y == NEW_GAINS
    assert result.period_index == 1
    np.testing.assert_allclose(result.metrics.fitness, OFFSET)
    assert assembler.pending_requests == 0


def test_requested_window_never_starts_at_or_before_the_newest_index_seen():
    assembler = WindowAssembler(CONFIG)
    events = blocks(4)
    deliver(assembler, events[:3 * 6])  # gains already in effect on samples 0..59
    window_id = assembler.request_window(GAINS, GAINS, settle_samples=0)
    result, = [r for r in deliver(assembler, events[3 * 6:]) if r.window_id == window_id]
    assert result.valid and result.first_seq == 60


def test_a_window_requested_in_the_lead_in_starts_after_period_0_and_its_settle_time():
    assembler = WindowAssembler(CONFIG)
    window_id = assembler.request_window(GAINS, GAINS, settle_samples=3)
    result, = [r for r in deliver(assembler, blocks(3)) if r.window_id == window_id]
    assert (result.first_seq, result.period_index) == (CIRCLE_START + SAMPLES_PER_PERIOD + 3, 1)
    assert result.valid and result.status == 'ok'


def test_request_whose_gains_never_appear_is_reported_invalid():
    config = dataclasses.replace(CONFIG, max_gain_search_samples=100)
    assembler = WindowAssembler(config)
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=0)
    requested = [r for r in deliver(assembler, blocks(4)) if r.window_id == window_id]
    assert len(requested) == 1 and not requested[0].valid
    assert 'did not appear' in requested[0].reason and requested[0].status == 'gains_mismatch'
    assert np.isnan(requested[0].metrics.fitness)


def test_a_trip_is_the_status_of_a_window_that_also_lost_samples_and_changed_gains():
    period_2 = CIRCLE_START + 2 * SAMPLES_PER_PERIOD
    events = [e for e in blocks(4) if e != ('x', period_2)]
    results = by_period(deliver(
        WindowAssembler(CONFIG), events,
        gains=lambda axis, first: NEW_GAINS if axis == 'y' and first >= period_2 + 20 else GAINS,
        tripped=lambda axis, first: axis == 'y' and first == period_2 + 10))
    assert results[2].reason.split('; ') == [
        f'samples missing: {BLOCK} x', 'y axis tripped: following error too large',
        'the y gains changed inside the window']
    assert results[2].status == 'tripped'


def test_progress_of_a_requested_window_and_its_cancel():
    assembler = WindowAssembler(CONFIG)
    events = blocks(4)
    deliver(assembler, events[:3 * 6])
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=5)
    assert assembler.request_progress(window_id) == (None, 0)
    new_from_80 = lambda axis, first: NEW_GAINS if first >= 80 else GAINS  # noqa: E731
    deliver(assembler, events[3 * 6:3 * 10], gains=new_from_80)  # samples up to 99
    assert assembler.request_progress(window_id) == (85, 15)
    with pytest.raises(KeyError) as unknown:
        assembler.request_progress(window_id + 1)
    assert unknown.value.args == (window_id + 1,)
    # A second request: cancelling one leaves the other pending.
    other = assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=0)
    assert assembler.cancel_request(window_id) and not assembler.cancel_request(window_id)
    assert assembler.pending_requests == 1 and assembler.request_progress(other) == (None, 0)
    assert assembler.cancel_request(other) and assembler.pending_requests == 0
    results = deliver(assembler, events[3 * 10:], gains=new_from_80)
    assert [(r.window_id, r.period_index) for r in results] == [(0, 2), (0, 3)]


def test_progress_counts_only_the_samples_every_stream_holds():
    assembler = WindowAssembler(CONFIG)
    events = blocks(4)
    deliver(assembler, events[:3 * 6])
    window_id = assembler.request_window(GAINS, GAINS, settle_samples=0)
    # Samples 60..99 of the setpoint and Y, of X only 60..89: the window holds 30 of them.
    deliver(assembler, [e for e in events[3 * 6:3 * 10] if e != ('x', 90)])
    assert assembler.request_progress(window_id) == (60, 30)


def test_requests_beyond_the_limit_are_refused():
    assembler = WindowAssembler(dataclasses.replace(CONFIG, max_pending_requests=2))
    assert [assembler.request_window(GAINS, GAINS, 0) for _ in range(2)] == [1, 2]
    with pytest.raises(RequestRefused):
        assembler.request_window(GAINS, GAINS, 0)
    with pytest.raises(RequestRefused):
        WindowAssembler(CONFIG).request_window(GAINS, GAINS, -1)


def test_feedback_before_the_first_setpoint_is_kept():
    events = blocks(2)
    early = [e for e in events[:6] if e[0] != 'setpoint']
    rest = [e for e in events if e not in early]
    results = by_period(deliver(WindowAssembler(CONFIG), early + rest))
    assert results[0].valid and results[1].valid


def test_geometry_change_invalidates_pending_windows():
    assembler = WindowAssembler(CONFIG)
    deliver(assembler, blocks(1)[:-3])  # period 0 is incomplete
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, 0)
    x, y = circle(0)
    results = assembler.add_setpoint(0, x, y, dataclasses.replace(GEOMETRY, radius=5.0))
    assert sorted(r.window_id for r in results) == [0, window_id]
    assert all(not r.valid and 'geometry changed' in r.reason for r in results)
    assert [r.status for r in results] == ['samples_missing'] * 2
    assert assembler.geometry.radius == 5.0 and assembler.pending_windows == 0


@pytest.mark.parametrize('first_stream', ['setpoint', 'x'])
def test_restart_from_sample_0_with_the_same_circle_starts_a_new_run(first_stream):
    assembler = WindowAssembler(CONFIG)
    first_run = deliver(assembler, [e for e in blocks(2) if e[1] <= 80])  # into period 1
    assert [r.period_index for r in first_run] == [0]
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, 0)
    # The new run's first block may come from an axis before the setpoint (it answered it).
    second_run = blocks(2)
    second_run.remove((first_stream, 0))
    results = deliver(assembler, [(first_stream, 0)] + second_run, offset=2 * OFFSET)
    abandoned = [r for r in results if not r.valid]
    assert sorted((r.window_id, r.period_index) for r in abandoned) == [(0, 1), (window_id, 1)]
    assert all('restarted from sample 0' in r.reason for r in abandoned)
    assert [r.status for r in abandoned] == ['samples_missing'] * 2
    # Both periods of the new run are complete and hold its samples only.
    new_periods = [r for r in results if r.valid]
    assert [r.period_index for r in new_periods] == [0, 1]
    for result in new_periods:
        assert result.sample_count == SAMPLES_PER_PERIOD
        np.testing.assert_allclose(result.metrics.fitness, 2 * OFFSET)


def test_memory_stays_bounded_over_a_long_run_with_a_dead_axis():
    assembler = WindowAssembler(CONFIG)
    capacity = 2 * SAMPLES_PER_PERIOD + CONFIG.lateness_samples
    periods = 300
    # The Y axis stops answering after period 2: every later period must still be reported.
    events = [e for e in blocks(periods)
              if e[0] != 'y' or e[1] < CIRCLE_START + 3 * SAMPLES_PER_PERIOD]
    most_pending = 0
    results = []
    for event in events:
        results += deliver(assembler, [event])
        most_pending = max(most_pending, assembler.pending_windows)
        assert assembler.capacity == capacity
    assert most_pending <= 4
    periods_reported = by_period(results)
    assert all(periods_reported[p].valid for p in range(3))
    assert all(not periods_reported[p].valid for p in range(3, periods - 2))
    assert periods_reported[10].reason == f'samples missing: {SAMPLES_PER_PERIOD} y'


def test_joining_a_running_circle_reports_the_period_in_progress_as_invalid():
    join = CIRCLE_START + 2 * SAMPLES_PER_PERIOD + 20  # in the middle of period 2
    results = by_period(deliver(WindowAssembler(CONFIG), [e for e in blocks(5) if e[1] >= join]))
    assert sorted(results) == [2, 3, 4]
    assert results[2].reason == 'samples missing: 20 setpoint, 20 x, 20 y'
    assert results[3].valid and results[4].valid


def test_requested_window_waits_for_a_late_sample_that_may_carry_the_gains():
    assembler = WindowAssembler(dataclasses.replace(CONFIG, lateness_samples=3 * BLOCK))
    deliver(assembler, blocks(1)[:3 * 6])  # samples 0..59
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=0)
    late = ('y', 60)
    rest = [e for e in blocks(4)[3 * 6:] if e != late]
    results = deliver(assembler, rest[:3 * 2] + [late] + rest[3 * 2:],
                      gains=lambda axis, first: NEW_GAINS if first >= 60 else GAINS)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and result.first_seq == 60


def test_table_positions_give_the_table_side_metrics_and_their_absence_nan():
    assembler = WindowAssembler(CONFIG)
    table_offset = 0.003  # the table sits 3 um further out than the feedback says
    with_table, without = [], []
    for stream, first in blocks(2):
        if stream == 'setpoint':
            x, y = circle(first)
            with_table += assembler.add_setpoint(first, x, y, GEOMETRY)
            continue
        index = 'xy'.index(stream)
        with_table += assembler.add_feedback(
            stream, first, circle(first, RADIUS + OFFSET)[index], GAINS, 1, False,
            table_position=circle(first, RADIUS + OFFSET + table_offset)[index])
    assert [r.valid for r in with_table] == [True, True]
    for result in with_table:
        np.testing.assert_allclose(result.metrics.contour_error_max, OFFSET)
        np.testing.assert_allclose(result.table_metrics.contour_error_max, OFFSET + table_offset)
        np.testing.assert_allclose(result.table_metrics.fitness, OFFSET + table_offset)
    without = deliver(WindowAssembler(CONFIG), blocks(1))
    assert without[0].valid and np.isnan(without[0].table_metrics.fitness)
    with pytest.raises(ValueError):
        assembler.add_feedback('x', 1000, np.zeros(BLOCK), GAINS, 1, False,
                               table_position=np.zeros(BLOCK - 1))


# Sample demand (what a demand-paced trajectory publishes up to) -------------------------------

def _at_end_of_period_0():
    """An assembler that has seen the lead-in and period 0 (samples 0..59), as paused there."""
    assembler = WindowAssembler(dataclasses.replace(CONFIG, max_gain_search_samples=100))
    assert assembler.sample_demand() == -1
    deliver(assembler, _events(0, CIRCLE_START))
    # No request yet, but period 0 is the first periodic window: it is demanded until reported.
    assert assembler.sample_demand() == CIRCLE_START + SAMPLES_PER_PERIOD - 1 == 59
    assert [r.period_index for r in deliver(assembler, _events(CIRCLE_START, 60))] == [0]
    assert assembler.sample_demand() == -1
    return assembler


def test_a_request_before_any_sample_demands_every_sample_only_once_stalled():
    from contour_eval.window_assembler import UNBOUNDED_DEMAND
    assembler = WindowAssembler(CONFIG)
    assert assembler.sample_demand(stalled=True) == -1
    assembler.request_window(GAINS, GAINS, settle_samples=0)
    # The trajectory sends its lead-in and period 0 anyway; a stream that stands still
    # elsewhere (the evaluator restarted) has to send a block to say where it is.
    assert assembler.sample_demand() == -1
    assert assembler.sample_demand(stalled=True) == UNBOUNDED_DEMAND


def test_gains_set_while_the_stream_stands_still_give_the_exact_window_end():
    assembler = _at_end_of_period_0()
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=5)
    # Gains from sample 60, settled from 65, one period: the last sample is 104.
    assert assembler.sample_demand() == 104
    new = lambda axis, first: NEW_GAINS  # noqa: E731
    assert [r for r in deliver(assembler, _events(60, 100), gains=new) if r.window_id] == []
    assert assembler.sample_demand() == 104
    result, = [r for r in deliver(assembler, _events(100, 110), gains=new) if r.window_id]
    assert (result.window_id, result.first_seq, result.last_seq, result.valid) == \
        (window_id, 65, 104, True)
    assert assembler.sample_demand() == -1


def test_gains_that_appear_late_move_the_demand_and_missing_ones_extend_it_to_the_search():
    assembler = _at_end_of_period_0()
    assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=5)
    deliver(assembler, _events(60, 110))  # the old gains all the way
    assert assembler.sample_demand() == 59 + 100 + 1
    late = WindowAssembler(dataclasses.replace(CONFIG, max_gain_search_samples=100))
    deliver(late, _events(0, 60))
    late.request_window(NEW_GAINS, NEW_GAINS, settle_samples=5)
    deliver(late, _events(60, 90), gains=lambda axis, first: NEW_GAINS if first >= 80 else GAINS)
    assert late.sample_demand() == 80 + 5 + SAMPLES_PER_PERIOD - 1


def test_a_window_with_a_lost_sample_demands_the_lateness_once_every_stream_reached_it():
    assembler = _at_end_of_period_0()
    window_id = assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=5)
    new = lambda axis, first: NEW_GAINS  # noqa: E731
    deliver(assembler, [e for e in _events(60, 110) if e != ('x', 70)], gains=new)
    assert assembler.sample_demand() == 104 + CONFIG.lateness_samples + 1
    results = deliver(assembler, _events(110, 130), gains=new)
    assert [(r.window_id, r.status) for r in results if r.window_id] == \
        [(window_id, 'samples_missing')]
    assert assembler.sample_demand() == -1


def test_a_stalled_stream_demands_what_a_stream_that_reached_the_window_would():
    assembler = _at_end_of_period_0()
    assembler.request_window(NEW_GAINS, NEW_GAINS, settle_samples=5)
    assert assembler.sample_demand(stalled=True) == 59 + 100 + 1
    deliver(assembler, [e for e in _events(60, 110) if e != ('x', 100)],
            gains=lambda axis, first: NEW_GAINS)
    # X's last block is lost: the streams do not all reach sample 104 and nothing comes.
    assert assembler.sample_demand() == 104
    assert assembler.sample_demand(stalled=True) == 104 + CONFIG.lateness_samples + 1
