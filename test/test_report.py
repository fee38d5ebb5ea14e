"""Report figures and Table 2 from synthetic runs and traces; rebuilding them from bag messages."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ipso_tuner import report

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
BEFORE_GAINS = {'x': {'kpp': 460.0, 'kvp': 0.03, 'kvi': 0.6},
                'y': {'kpp': 460.0, 'kvp': 0.04, 'kvi': 0.56}}
AFTER_GAINS = {'x': {'kpp': 492.368, 'kvp': 0.0584, 'kvi': 0.9546},
               'y': {'kpp': 493.012, 'kvp': 0.0586, 'kvi': 0.9625}}


def _result(algorithm: str, final_fitness: float, generations: int = 8) -> dict:
    """Return a small result.json-like dict whose best fitness falls to ``final_fitness``."""
    best = final_fitness * (1.0 + 1.5 * np.exp(-0.5 * np.arange(generations)))
    history = [{'generation': g + 1, 'w': 0.9, 'c1': 2.5, 'c2': 0.5, 'vmax_scale': 1.0,
                'best_fitness_mm': float(best[g]), 'particles': []}
               for g in range(generations)]
    history[0]['best_fitness_mm'] = None  # nothing feasible in the first generation
    return {'mode': 'offline', 'algorithm': algorithm, 'seed': 1, 'generations': generations,
            'particles': 6, 'evaluations': 6 * generations, 'history': history,
            'initial': {'gains': BEFORE_GAINS, 'fitness_mm': 0.0123},
            'best': {'gains': AFTER_GAINS, 'fitness_mm': float(best[-1])}}


def _circle_trace(lag_s: float, radial_mm: float, seed: int) -> report.TraceSamples:
    """Return one period of the R = 25 mm, 600 mm/min circle followed with a time lag.

    The actual point lags the command by ``lag_s`` and sits ``radial_mm`` off the circle with
    a two-lobed (axis-mismatch-like) pattern plus a little noise.
    """
    rng = np.random.default_rng(seed)
    radius, speed, period = 25.0, 10.0, 0.001
    t = np.arange(int(round(2 * np.pi * radius / speed / period))) * period
    phase = speed * t / radius
    lagged = speed * (t - lag_s) / radius
    actual_radius = radius + radial_mm * np.cos(2 * lagged) + rng.normal(0.0, 2e-4, t.size)
    return report.TraceSamples.from_columns({
        't_s': t,
        'x_ref_mm': 100 + radius * np.cos(phase), 'y_ref_mm': 50 + radius * np.sin(phase),
        'x_mm': 100 + actual_radius * np.cos(lagged), 'y_mm': 50 + actual_radius * np.sin(lagged)})


@pytest.fixture(scope='module')
def traces() -> tuple[report.TraceSamples, report.TraceSamples]:
    return _circle_trace(3e-3, 0.012, seed=1), _circle_trace(1e-3, 0.004, seed=2)


def test_trace_fits_the_commanded_circle(traces) -> None:
    before, _ = traces
    np.testing.assert_allclose(before.center_mm, (100.0, 50.0), atol=1e-9)
    np.testing.assert_allclose(before.radius_mm, 25.0, atol=1e-9)
    np.testing.assert_allclose(before.feed_mm_min, 600.0, rtol=1e-6)
    # The two-lobed radial pattern comes back as the contour error.
    np.testing.assert_allclose(np.max(np.abs(before.contour_error_mm)), 0.012, atol=1.5e-3)


def test_trace_rejects_missing_columns() -> None:
    with pytest.raises(ValueError, match='y_mm'):
        report.TraceSamples.from_columns({'t_s': [0, 1, 2], 'x_ref_mm': [0, 1, 2],
                                          'y_ref_mm': [0, 1, 2], 'x_mm': [0, 1, 2]})


@pytest.mark.parametrize(('max_error', 'radius', 'expected'), [
    (0.012, 25.0, 500.0), (0.004, 25.0, 1000.0), (0.3, 10.0, 10.0), (100.0, 10.0, 1.0),
    (0.0, 25.0, 1.0)])
def test_polar_magnification_is_a_round_number(max_error, radius, expected) -> None:
    assert report.polar_magnification(max_error, radius) == expected


def test_write_report_writes_every_figure_and_table(tmp_path: Path, traces) -> None:
    before, after = traces
    written = report.write_report(tmp_path / 'out', _result('ipso', 0.0025), before, after,
                                  compare_result=_result('pso', 0.0041))
    names = [path.name for path in written]
    assert names == [report.FIG3_FILE, report.FIG4A_FILE, report.FIG4B_FILE, report.FIG4C_FILE,
                     report.TABLE2_FILE]
    for path in written[:-1]:
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC)
        assert len(data) > 20_000  # a drawn figure, not an empty canvas
    table = written[-1].read_text()
    for value in ('460', '0.03', '0.6', '0.04', '0.56',
                  '492.368', '0.0584', '0.9546', '493.012', '0.0586', '0.9625'):
        assert f'| {value} |' in table
    assert '| KXpp [1/s] |' in table and '| KYvi [V/mm] |' in table
    assert 'after IPSO' in table
    assert '| max contour error, at the feedback |' in table


def test_write_report_without_traces_has_fig3_and_table(tmp_path: Path) -> None:
    written = report.write_report(tmp_path, _result('pso', 0.004))
    assert [path.name for path in written] == [report.FIG3_FILE, report.TABLE2_FILE]
    assert 'Circle test' not in written[1].read_text()


def _gains_msg(gains: dict) -> SimpleNamespace:
    return SimpleNamespace(**gains)


def _bag_messages(before: report.TraceSamples, after: report.TraceSamples,
                  block: int = 100) -> dict:
    """Return read_bag-like messages: two evaluation windows back to back, blocks of samples."""
    count = before.t_s.size
    x_ref = np.concatenate([before.x_ref_mm, after.x_ref_mm])
    y_ref = np.concatenate([before.y_ref_mm, after.y_ref_mm])
    x_fb = np.concatenate([before.x_mm, after.x_mm])
    y_fb = np.concatenate([before.y_mm, after.y_mm])
    setpoints, x_feedback, y_feedback = [], [], []
    for start in range(0, 2 * count, block):
        part = slice(start, start + block)
        setpoints.append((start, SimpleNamespace(
            first_seq=start, sample_period=0.001, center_x=100.0, center_y=50.0, radius=25.0,
            feed=600.0, x=x_ref[part], y=y_ref[part])))
        x_feedback.append((start, SimpleNamespace(first_seq=start, feedback_position=x_fb[part])))
        y_feedback.append((start, SimpleNamespace(first_seq=start, feedback_position=y_fb[part])))
    # One feedback block arrives twice (a re-sent block must not duplicate samples).
    x_feedback.append(x_feedback[3])
    windows = [(0, SimpleNamespace(window_id=1, first_seq=0, last_seq=count - 1)),
               (1, SimpleNamespace(window_id=2, first_seq=count, last_seq=2 * count - 1))]
    records = []
    for evaluation, (generation, gains, fitness, status, window) in enumerate([
            (0, BEFORE_GAINS, 0.012, 0, 1), (1, AFTER_GAINS, float('nan'), 1, 0),
            (1, BEFORE_GAINS, 0.02, 0, 3), (2, AFTER_GAINS, 0.004, 0, 2),
            (2, BEFORE_GAINS, 0.03, 0, 4)], start=1):
        records.append((evaluation, SimpleNamespace(
            generation=generation, evaluation=evaluation, fitness=fitness, status=status,
            window_id=window, gains_x=_gains_msg(gains['x']), gains_y=_gains_msg(gains['y']))))
    return {'/path_setpoint': setpoints, '/x/axis_feedback': x_feedback,
            '/y/axis_feedback': y_feedback, '/contour_result': windows,
            '/evaluation_record': records[::-1]}


def test_run_from_bag_rebuilds_history_initial_and_best(traces) -> None:
    run = report.run_from_bag(_bag_messages(*traces))
    assert run['evaluations'] == 5
    # Generation 0 (the initial gains) is not a particle: the swarm's best starts at gen. 1.
    assert [entry['generation'] for entry in run['history']] == [1, 2]
    assert [entry['best_fitness_mm'] for entry in run['history']] == [0.02, 0.004]
    assert run['initial']['gains'] == BEFORE_GAINS and run['initial']['window_id'] == 1
    assert run['best']['gains'] == AFTER_GAINS and run['best']['fitness_mm'] == 0.004
    assert run['best']['window_id'] == 2


def test_evaluation_samples_join_setpoints_and_feedback(traces) -> None:
    before, after = traces
    messages = _bag_messages(before, after)
    window = report.evaluation_samples(messages, 2)
    np.testing.assert_array_equal(window.x_mm, after.x_mm)
    np.testing.assert_array_equal(window.y_ref_mm, after.y_ref_mm)
    np.testing.assert_allclose(window.t_s, after.t_s + after.t_s.size * 0.001)
    assert window.radius_mm == 25.0 and window.center_mm == (100.0, 50.0)
    whole = report.samples_from_bag(messages)
    assert whole.t_s.size == 2 * before.t_s.size
    with pytest.raises(ValueError, match='window_id 9'):
        report.evaluation_samples(messages, 9)


def test_write_report_from_bag(tmp_path: Path, traces) -> None:
    written = report.write_report_from_bag(tmp_path, _bag_messages(*traces))
    assert len(written) == 5
    assert 'after tuning run' in written[-1].read_text()
