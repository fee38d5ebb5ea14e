"""
Tests of contour_eval.window_assembler that kill the mutants the other tests let survive.

The first mutation run (``scripts/mutation.py``, ``docs/mutation.md``) found these promises
unchecked: the limits of a circle geometry and the refusals' messages, every field of an
abandoned window, the trip reason of the first tripped sample, the first gains of a window
whose gains change, the message for a window that holds other gains than requested, a request
whose gains appear on one axis only, the gain search counted from the request, and table
metrics that need both axes' table positions. Blocks here are fed with sizes of their own.
"""

import dataclasses
import math

import numpy as np
import pytest

from contour_eval.window_assembler import (AssemblerConfig, CircleGeometry, RequestRefused,
                                           WindowAssembler)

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
    feed(assembler, 0, 30)
    window_id = assembler.request_window(NEW, NEW, settle_samples=10)
    feed(assembler, 30, 5, gains=NEW)
    results = feed(assembler, 35, 100, gains=OTHER)
    result, = [r for r in results if r.window_id == window_id]
    assert result.first_seq == 40 and result.gains_constant is True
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
    feed(assembler, 0, 30)
    window_id = assembler.request_window(NEW, NEW, settle_samples=3)
    feed(assembler, 30, 7)
    results = feed(assembler, 37, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and result.first_seq == 40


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
    feed(assembler, 0, 20)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    feed(assembler, 20, 20)
    feed(assembler, 40, 10, gains=NEW, streams=('setpoint', 'x'))
    # Y's block reaches 20 samples further: 59 - 19 > 30, but its gains appeared at 40.
    feed(assembler, 40, 20, gains=NEW, streams=('y',), block=20)
    results = feed(assembler, 50, 10, gains=NEW, streams=('setpoint', 'x'))
    results += feed(assembler, 60, 100, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and result.first_seq == 40


def test_a_requested_window_is_reported_with_the_block_that_completes_it():
    assembler = WindowAssembler(AssemblerConfig(lateness_samples=100))
    feed(assembler, 0, 30)
    window_id = assembler.request_window(NEW, NEW, settle_samples=0)
    results = feed(assembler, 30, PERIOD - 1, gains=NEW)
    assert all(r.window_id != window_id for r in results)
    results = feed(assembler, 30 + PERIOD - 1, 1, gains=NEW)
    result, = [r for r in results if r.window_id == window_id]
    assert result.valid and (result.first_seq, result.last_seq) == (30, 30 + PERIOD - 1)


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
