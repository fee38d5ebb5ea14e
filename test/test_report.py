"""Report figures and Table 2 from synthetic runs and traces; rebuilding them from bag messages."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from xy_tune import report, report_bag, report_figures, report_samples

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


def _circle_trace(lag_s: float, radial_mm: float, seed: int) -> report_samples.TraceSamples:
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
    return report_samples.TraceSamples.from_columns({
        't_s': t,
        'x_ref_mm': 100 + radius * np.cos(phase), 'y_ref_mm': 50 + radius * np.sin(phase),
        'x_mm': 100 + actual_radius * np.cos(lagged), 'y_mm': 50 + actual_radius * np.sin(lagged)})


@pytest.fixture(scope='module')
def traces() -> tuple[report_samples.TraceSamples, report_samples.TraceSamples]:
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
        report_samples.TraceSamples.from_columns({'t_s': [0, 1, 2], 'x_ref_mm': [0, 1, 2],
                                                  'y_ref_mm': [0, 1, 2], 'x_mm': [0, 1, 2]})


@pytest.mark.parametrize(('max_error', 'radius', 'expected'), [
    (0.012, 25.0, 500.0), (0.004, 25.0, 1000.0), (0.3, 10.0, 10.0), (100.0, 10.0, 1.0),
    (0.0, 25.0, 1.0)])
def test_polar_magnification_is_a_round_number(max_error, radius, expected) -> None:
    assert report_figures.polar_magnification(max_error, radius) == expected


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


def _bag_messages(before: report_samples.TraceSamples, after: report_samples.TraceSamples,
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
    run = report_bag.run_from_bag(_bag_messages(*traces))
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
    window = report_bag.evaluation_samples(messages, 2)
    np.testing.assert_array_equal(window.x_mm, after.x_mm)
    np.testing.assert_array_equal(window.y_ref_mm, after.y_ref_mm)
    np.testing.assert_allclose(window.t_s, after.t_s + after.t_s.size * 0.001)
    assert window.radius_mm == 25.0 and window.center_mm == (100.0, 50.0)
    whole = report_bag.samples_from_bag(messages)
    assert whole.t_s.size == 2 * before.t_s.size
    with pytest.raises(ValueError, match='window_id 9'):
        report_bag.evaluation_samples(messages, 9)


def test_write_report_from_bag(tmp_path: Path, traces) -> None:
    written = report.write_report_from_bag(tmp_path, _bag_messages(*traces))
    assert len(written) == 5
    assert 'after tuning run' in written[-1].read_text()


def test_fig3_starts_at_the_initial_gains_in_um_and_names_the_run_best() -> None:
    # The case: the swarm never beats the initial gains, which stay the run's best.
    result = _result('ipso', 7.12e-5, generations=3)
    result['initial']['fitness_mm'] = 4.25e-5
    result['best']['fitness_mm'] = 4.25e-5
    figure = report_figures.best_fitness_figure([result])
    axes = figure.axes[0]
    run_line = axes.get_lines()[0]
    np.testing.assert_array_equal(run_line.get_xdata(), [0, 1, 2, 3])
    np.testing.assert_allclose(run_line.get_ydata(), [0.0425] * 4)
    labels = [text.get_text() for text in axes.get_legend().get_texts()]
    assert labels[0] == 'IPSO (run best 0.0425 µm)'
    assert 'swarm best' in labels[1]  # the swarm's own (worse) best, dashed
    np.testing.assert_allclose(axes.get_lines()[1].get_ydata()[1:], 1000 * np.array(
        [entry['best_fitness_mm'] or np.nan for entry in result['history']]))
    figure.canvas.draw()
    ticks = [t for t in axes.get_xticks() if axes.get_xlim()[0] <= t <= axes.get_xlim()[1]]
    assert ticks == [0, 1, 2, 3]
    assert axes.yaxis.get_major_formatter().get_offset() == ''
    assert 'µm' in axes.get_ylabel()


def test_fig3_compares_runs_and_ends_at_each_runs_best() -> None:
    ipso, pso = _result('ipso', 0.0025), _result('pso', 0.0041)
    axes = report_figures.best_fitness_figure([pso, ipso]).axes[0]
    ends = [line.get_ydata()[-1] for line in axes.get_lines()]
    best_um = [1000 * run['best']['fitness_mm'] for run in (pso, ipso)]
    np.testing.assert_allclose(ends, best_um)
    assert [t.get_text() for t in axes.get_legend().get_texts()] == [
        f'PSO (run best {best_um[0]:.4g} µm)', f'IPSO (run best {best_um[1]:.4g} µm)']


def test_fig4_after_trace_does_not_hide_the_before_trace(traces) -> None:
    figure = report_figures.following_error_figure('x', *traces)
    for axes in figure.axes[:2]:
        before, after = axes.get_lines()[:2]
        assert before.get_label().startswith('before') and after.get_label().startswith('after')
        assert before.get_zorder() < after.get_zorder()
        assert before.get_linewidth() > after.get_linewidth()


def test_fig4c_ring_labels_do_not_sit_on_a_trace(traces) -> None:
    figure = report_figures.contour_polar_figure(*traces)
    axes = figure.axes[0]
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    labels = [t for t in axes.texts if t.get_gid() == 'ring-label']
    assert '0 µm' in [label.get_text() for label in labels]
    assert not [t for t in axes.get_yticklabels() if t.get_text()]  # no default labels
    points = np.concatenate([axes.transData.transform(np.column_stack(line.get_data()))
                             for line in axes.get_lines()[1:]])  # the traces, not the ring
    for label in labels:
        box = label.get_window_extent(renderer)
        inside = ((points[:, 0] >= box.x0) & (points[:, 0] <= box.x1)
                  & (points[:, 1] >= box.y0) & (points[:, 1] <= box.y1))
        assert not inside.any(), label.get_text()


def test_search_space_figure_marks_candidates_by_status() -> None:
    candidates = [{'gains': BEFORE_GAINS, 'status': 'ok', 'fitness_mm': 0.004},
                  {'gains': AFTER_GAINS, 'status': 'ok', 'fitness_mm': 0.002},
                  {'gains': AFTER_GAINS, 'status': 'infeasible', 'fitness_mm': None},
                  {'gains': BEFORE_GAINS, 'status': 'unsafe', 'fitness_mm': None}]
    bounds = {axis: {'kpp': [50.0, 500.0], 'kvp': [0.02, 0.06], 'kvi': [0.0, 1.0]}
              for axis in ('x', 'y')}
    figure = report_figures.search_space_figure(candidates, bounds, {'gains': BEFORE_GAINS},
                                                {'gains': AFTER_GAINS})
    panels = [axes for axes in figure.axes if axes.get_label() != 'colorbar']
    assert len(panels) == 15  # every pair of the six gains
    assert panels[0].get_xlim()[0] < 50.0 < 500.0 < panels[0].get_xlim()[1]
    legend = [t.get_text() for t in figure.legends[0].get_texts()]
    assert legend == ['infeasible', 'unsafe', 'initial gains', 'best gains']
    assert '2 ok' in figure.get_suptitle() and '1 unsafe' in figure.get_suptitle()
    assert report_figures.figure_png(figure).startswith(PNG_MAGIC)


def test_evaluations_from_bag_keep_status_and_reason(traces) -> None:
    messages = _bag_messages(*traces)
    messages['/evaluation_record'][0][1].reason = 'x axis tripped'  # evaluation 5
    listed = report_bag.evaluations_from_bag(messages)
    assert [e['evaluation'] for e in listed] == [1, 2, 3, 4, 5]
    assert [e['status'] for e in listed] == ['ok', 'infeasible', 'ok', 'ok', 'ok']
    assert listed[1]['fitness_mm'] is None and listed[3]['fitness_mm'] == 0.004
    assert listed[4]['reason'] == 'x axis tripped' and listed[0]['reason'] == ''
    run = report_bag.run_from_bag(messages)
    assert [p['status'] for p in run['history'][0]['particles']] == ['infeasible', 'ok']
