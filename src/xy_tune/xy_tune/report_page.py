"""
One self-contained HTML page of a tuning run: ``report.html``, what a user takes home.

Plain Python + matplotlib, no ROS. The page reads what the run directory holds and works with
whatever part of it is there (a run with ``--no-figures`` has no figures and no
``evaluation.json``; a report rebuilt from a bag has no ``result.json``, so its caller passes
the rebuilt result):

- ``result.json``: gains before/after, the tuning circle's fitness, stability margins
  (``initial.margins`` / ``best.margins``: ``{x,y} -> {velocity_loop,position_loop} ->
  gain_margin_db, phase_margin_deg, crossover_hz``), the history (where the swarm searched,
  Fig. 3 when its PNG is missing) and the graph's health (``warnings``, ``respawns``,
  ``lost_samples``, ``invalid_windows``, also inside a ``health`` mapping, when present);
- ``evaluations.jsonl``: every evaluated candidate with status and reason (else the history's
  particles, which carry no reason);
- ``evaluation.json``: the evaluation circle's errors before/after, at the loop feedback and
  at the table;
- the figure PNGs of :mod:`xy_tune.report` (Fig. 3, Fig. 4a-c, drawn by
  :mod:`xy_tune.report_figures`).

Every image is embedded as a base64 ``data:`` URI and the style sheet is inline: the page loads
nothing from anywhere. A tiny inline script counts the images that decoded and writes the count
into ``body``'s ``data-images-loaded`` / ``data-images-total`` attributes and the title (the
browser test reads them).
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
import datetime
import html
import json
import math
from pathlib import Path
from typing import Any

from xy_tune import report, report_tables
from ipso_tuner.run_log import read_result
from xy_tune_common.names import AXES, GAIN_NAMES

REPORT_FILE = 'report.html'
RESULT_FILE = 'result.json'
EVALUATIONS_FILE = 'evaluations.jsonl'
EVALUATION_FILE = 'evaluation.json'
MAX_LISTED_CANDIDATES = 500
"""At most this many not-ok candidates are listed one by one (the rest are counted)."""

#: The figure files the page shows, with their captions, in page order.
FIGURES = (
    (report.FIG3_FILE, 'Fig. 3 - best fitness (eq. 11, RMS tracking error) per generation; '
                       'generation 0 is the initial gains.'),
    (report.FIG4C_FILE, 'Fig. 4c - contour error on the evaluation circle before and after '
                        'tuning, magnified about the nominal circle.'),
    (report.FIG4A_FILE, 'Fig. 4a - X-axis following error on the evaluation circle.'),
    (report.FIG4B_FILE, 'Fig. 4b - Y-axis following error on the evaluation circle.'),
)
#: Graph-health entries of ``result.json`` (top level or in ``health``) and their labels.
HEALTH_KEYS = {'respawns': 'node processes respawned',
               'lost_samples': 'samples lost',
               'invalid_windows': 'invalid evaluation windows'}
#: The evaluation circle's error rows: (key in ``evaluation.json``, axis or None, label).
ERROR_ROWS = (('contour_error_max_mm', None, 'max contour error'),
              ('contour_error_rms_mm', None, 'RMS contour error'),
              ('circular_deviation_mm', None, 'circular deviation (ISO 230-4)'),
              ('follow_error_max_mm', 'x', 'max X following error'),
              ('follow_error_max_mm', 'y', 'max Y following error'),
              ('fitness_mm', None, 'RMS tracking error (eq. 11)'))

STYLE = """
body { font-family: 'DejaVu Sans', Arial, Helvetica, sans-serif; color: #1b1b1b;
       margin: 0 auto; padding: 16px 24px 40px; max-width: 1240px; line-height: 1.4; }
h1 { font-size: 1.6em; margin: 0.2em 0 0.1em; }
h2 { font-size: 1.25em; border-bottom: 2px solid #d0d7de; padding-bottom: 3px;
     margin-top: 1.6em; }
p.meta { color: #555; margin-top: 0; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.92em; }
th, td { border: 1px solid #c8ced4; padding: 3px 9px; text-align: right;
         vertical-align: top; }
th { background: #eef1f4; }
td.label, th.label { text-align: left; }
tr.group td { background: #f6f8fa; font-weight: bold; text-align: left; }
td.better { color: #116329; }
td.worse { color: #a40e26; }
td.reason { text-align: left; max-width: 420px; }
.figures { display: grid; grid-template-columns: 1fr 1fr; gap: 18px; align-items: start; }
.figures.all { grid-template-areas: "fig3 fig4c" "fig4a fig4c" "fig4b ."; }
.figures.all figure.fig3 { grid-area: fig3; }
.figures.all figure.fig4a { grid-area: fig4a; }
.figures.all figure.fig4b { grid-area: fig4b; }
.figures.all figure.fig4c { grid-area: fig4c; }
figure { margin: 0; }
figure img { width: 100%; height: auto; border: 1px solid #e1e4e8; }
figcaption { font-size: 0.88em; color: #444; margin-top: 3px; }
.missing { color: #8a6d00; background: #fff8c5; padding: 6px 10px; border-radius: 4px; }
.ok { color: #116329; }
ul.warnings li { color: #8a3b00; }
footer { margin-top: 2em; color: #777; font-size: 0.85em; }
"""

SCRIPT = """
window.addEventListener('load', function () {
  var images = document.images, loaded = 0;
  for (var i = 0; i < images.length; i++) {
    if (images[i].complete && images[i].naturalWidth > 0) { loaded += 1; }
  }
  document.body.setAttribute('data-images-total', String(images.length));
  document.body.setAttribute('data-images-loaded', String(loaded));
  document.title = document.title + ' [' + loaded + '/' + images.length + ' images loaded]';
});
"""


def _read_json(path: Path) -> Any:
    return json.loads(path.read_text(encoding='utf-8')) if path.is_file() else None


def read_evaluations(path: Path) -> list[dict[str, Any]] | None:
    """
    Read ``evaluations.jsonl``; None when the file is missing.

    Parameters
    ----------
    path : pathlib.Path
        The file; one JSON object a line. A last line cut short (a run killed while writing
        it) is skipped.

    Returns
    -------
    list of dict or None
        The evaluations in file order.

    """
    if not path.is_file():
        return None
    evaluations = []
    for line in path.read_text(encoding='utf-8').splitlines():
        if line.strip():
            try:
                evaluations.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return evaluations


def candidates_of(result: Mapping[str, Any] | None,
                  evaluations: Sequence[Mapping[str, Any]] | None
                  ) -> tuple[list[Mapping[str, Any]], str]:
    """
    Return the evaluated candidates and where they come from.

    Parameters
    ----------
    result : mapping or None
        ``result.json``; its ``history[*].particles`` (``gains``, ``fitness_mm``,
        ``status``) are used when there is no ``evaluations.jsonl``.
    evaluations : sequence of mapping or None
        The lines of ``evaluations.jsonl`` (with ``reason``).

    Returns
    -------
    candidates : list of mapping
        Each with ``gains``, ``status``, ``fitness_mm`` [mm], and where known
        ``evaluation``, ``generation``, ``particle``, ``reason``.
    source : str
        ``'evaluations.jsonl'``, ``'result.json history'`` or ``'none'``.

    """
    if evaluations:
        return list(evaluations), EVALUATIONS_FILE
    history = (result or {}).get('history') or []
    candidates = [{**particle, 'generation': entry.get('generation'), 'particle': index}
                  for entry in history
                  for index, particle in enumerate(entry.get('particles') or [])]
    return candidates, ('result.json history' if candidates else 'none')


def _number(value: Any) -> float:
    try:
        return math.nan if value is None else float(value)
    except (TypeError, ValueError):
        return math.nan


def _um(value_mm: Any, digits: int = 3) -> str:
    """Return a length in mm as µm with ``digits`` significant digits, e.g. ``'0.400'``."""
    number = 1000.0 * _number(value_mm)
    if not math.isfinite(number):
        return 'n/a'
    if number != 0.0 and abs(number) >= 10.0 ** digits:
        return f'{number:.0f}'
    return f'{number:#.{digits}g}'.rstrip('.')


def _gain(value: Any) -> str:
    number = _number(value)
    return f'{number:.6g}' if math.isfinite(number) else 'n/a'


def _change_cell(old: Any, new: Any, lower_is_better: bool = True) -> str:
    old, new = _number(old), _number(new)
    if not (math.isfinite(old) and math.isfinite(new)):
        return '<td>n/a</td>'
    if old == 0.0:
        return '<td></td>'
    change = 100.0 * (new - old) / abs(old)
    kind = ''
    if lower_is_better and abs(change) >= 0.05:
        kind = ' class="better"' if change < 0.0 else ' class="worse"'
    return f'<td{kind}>{change:+.1f} %</td>'


def _row(label: str, cells: Sequence[str], change: str = '<td></td>') -> str:
    values = ''.join(f'<td>{html.escape(cell)}</td>' for cell in cells)
    return f'<tr><td class="label">{html.escape(label)}</td>{values}{change}</tr>'


def _margin_text(margin: Mapping[str, Any] | None) -> str:
    if not margin:
        return 'n/a'
    parts = []
    for key, unit in (('gain_margin_db', 'dB'), ('phase_margin_deg', 'deg'),
                      ('crossover_hz', 'Hz')):
        value = _number(margin.get(key))
        parts.append(f'{value:.3g} {unit}' if math.isfinite(value) else f'inf {unit}')
    text = ' / '.join(parts)
    peak = _number(margin.get('sensitivity_peak'))
    crossovers = margin.get('gain_crossovers_hz') or []
    if math.isfinite(peak):
        text += f', Ms {peak:.2f}'
    if len(crossovers) > 1:
        text += ' (0 dB at ' + ', '.join(f'{_number(f):.0f}' for f in crossovers) + ' Hz)'
    return text


def _after_heading(result: Mapping[str, Any]) -> str:
    algorithm = str(result.get('algorithm') or 'tuning').upper()
    outcome = result.get('outcome', 'succeeded')
    return f'after {algorithm}' if outcome == 'succeeded' else \
        f'best so far ({algorithm} run {outcome})'


def summary_table(result: Mapping[str, Any] | None,
                  evaluation: Mapping[str, Any] | None) -> str:
    """
    Return the summary table (before / after / change) as HTML.

    Parameters
    ----------
    result : mapping or None
        ``result.json``: gains, tuning-circle fitness [mm], margins.
    evaluation : mapping or None
        ``evaluation.json``: the evaluation circle's errors before/after [mm], at the feedback
        and (``table``) at the table; its ``margins`` stand in when ``result`` has none.

    Returns
    -------
    str
        A ``<table>`` element; errors in µm, margins in dB / deg / Hz.

    """
    result = result or {}
    evaluation = evaluation or {}
    sides = [result.get('initial') or {}, result.get('best') or {}]
    circles = [evaluation.get('before') or {}, evaluation.get('after') or {}]
    heading = _after_heading(result) if result else 'after'
    rows = [f'<table id="summary"><tr><th class="label"></th><th>before</th>'
            f'<th>{html.escape(heading)}</th><th>change</th></tr>']
    gains = [side.get('gains') or circle.get('gains') or {}
             for side, circle in zip(sides, circles)]
    if any(gains):
        rows.append('<tr class="group"><td colspan="4">gains</td></tr>')
        for axis in AXES:
            for gain in GAIN_NAMES:
                values = [g.get(axis, {}).get(gain) for g in gains]
                rows.append(_row(f'K{axis.upper()}{report_tables.GAIN_LABELS[gain]}',
                                 [_gain(v) for v in values],
                                 _change_cell(*values, lower_is_better=False)))
    if result:
        objective = result.get('objective', 'feedback')
        values = [side.get('fitness_mm') for side in sides]
        rows.append('<tr class="group"><td colspan="4">tuning circle</td></tr>')
        rows.append(_row(f'fitness (eq. 11, RMS tracking error, at the {objective}) [µm]',
                         [_um(v, 4) for v in values], _change_cell(*values)))
    margins = [side.get('margins') or circle.get('margins') or {}
               for side, circle in zip(sides, circles)]
    if any(margins):
        rows.append('<tr class="group"><td colspan="4">stability margins of the linearized '
                    'loops on the physical plant: gain margin / phase margin / the gain '
                    'crossover that sets it, sensitivity peak Ms. Around the axial mode the '
                    'velocity loop crosses 0 dB up to three times; the worst crossing can lie '
                    'above the closed loop\'s -3 dB bandwidth, because the resonance lifts the '
                    'loop gain back to 1 there after the closed loop has already rolled off'
                    '</td></tr>')
        for axis in AXES:
            for loop in ('velocity_loop', 'position_loop'):
                cells = [_margin_text(m.get(axis, {}).get(loop)) for m in margins]
                if any(cell != 'n/a' for cell in cells):
                    rows.append(_row(f'{axis.upper()} {loop.replace("_", " ")}', cells))
    if any(circles):
        circle = evaluation.get('circle') or {}
        where = (f'R = {_number(circle.get("radius_mm")):g} mm, '
                 f'{_number(circle.get("feed_mm_min")):g} mm/min' if circle else '')
        for label, pick in (('at the loop feedback (motor encoder)', lambda c: c),
                            ('at the table (linear scale, the ground truth)',
                             lambda c: c.get('table') or {})):
            parts = [pick(c) for c in circles]
            if not any(parts):
                continue
            rows.append(f'<tr class="group"><td colspan="4">evaluation circle {where}, '
                        f'{html.escape(label)} [µm]</td></tr>')
            for key, axis, row_label in ERROR_ROWS:
                values = [p.get(key) for p in parts]
                if axis is not None:
                    values = [v.get(axis) if isinstance(v, Mapping) else None for v in values]
                if all(v is None for v in values):
                    continue
                rows.append(_row(row_label, [_um(v) for v in values], _change_cell(*values)))
    elif result:
        rows.append('<tr><td class="label" colspan="4">no evaluation circle '
                    f'({EVALUATION_FILE} is missing: a run with --no-figures?)</td></tr>')
    rows.append('</table>')
    return '\n'.join(rows)


def _health(result: Mapping[str, Any] | None,
            candidates: Sequence[Mapping[str, Any]]) -> str:
    result = result or {}
    nested = result.get('health') if isinstance(result.get('health'), Mapping) else {}
    merged = {**nested, **{k: result[k] for k in ('warnings', *HEALTH_KEYS) if k in result}}
    parts = []
    statuses: dict[str, int] = {}
    for candidate in candidates:
        status = str(candidate.get('status', 'ok'))
        statuses[status] = statuses.get(status, 0) + 1
    if statuses:
        counted = ', '.join(f'{count} {status}' for status, count in sorted(statuses.items()))
        parts.append(f'<p>Evaluations: {html.escape(counted)}.</p>')
    items = []
    for key, label in HEALTH_KEYS.items():
        if key not in merged:
            continue
        value = merged[key]
        if isinstance(value, Mapping):
            total = sum(_number(v) for v in value.values() if math.isfinite(_number(v)))
            detail = ', '.join(f'{name}: {count}' for name, count in value.items())
            text = f'{total:g}' + (f' ({detail})' if detail else '')
        else:
            text = str(value)
        items.append(f'<tr><td class="label">{html.escape(label)}</td>'
                     f'<td>{html.escape(text)}</td></tr>')
    if items:
        parts.append('<table id="health">' + ''.join(items) + '</table>')
    warnings = [str(w) for w in merged.get('warnings') or []]
    if warnings:
        parts.append(f'<p>{len(warnings)} warning(s) during the run:</p><ul class="warnings">'
                     + ''.join(f'<li>{html.escape(w)}</li>' for w in warnings) + '</ul>')
    elif 'warnings' in merged:
        parts.append('<p class="ok">No warning during the run.</p>')
    if not items and 'warnings' not in merged:
        mode = result.get('mode')
        why = ('an offline run has no node graph' if mode == 'offline' else
               'the result records no warnings, respawns or lost samples')
        parts.append(f'<p>No graph health recorded ({html.escape(why)}).</p>')
    return '\n'.join(parts)


def _candidates_table(candidates: Sequence[Mapping[str, Any]], source: str) -> str:
    bad = [c for c in candidates if str(c.get('status', 'ok')) != 'ok']
    if not candidates:
        return '<p class="missing">No evaluated candidates recorded.</p>'
    if not bad:
        return (f'<p class="ok">All {len(candidates)} evaluated candidates were feasible '
                f'(from {html.escape(source)}).</p>')
    gain_heads = ''.join(f'<th>K{axis.upper()}{html.escape(report_tables.GAIN_LABELS[gain])}</th>'
                         for axis in AXES for gain in GAIN_NAMES)
    lines = [f'<p>{len(bad)} of {len(candidates)} evaluated candidates were not feasible '
             f'(from {html.escape(source)}).</p>',
             '<table id="infeasible"><tr><th>evaluation</th><th>generation</th>'
             f'<th>particle</th><th>status</th><th class="label">reason</th>{gain_heads}</tr>']
    for candidate in bad[:MAX_LISTED_CANDIDATES]:
        gains = candidate.get('gains') or {}
        reason = candidate.get('reason')
        if reason is None:
            reason = f'(not recorded in {source}; see {EVALUATIONS_FILE})'
        cells = ''.join(f'<td>{_gain(gains.get(axis, {}).get(gain))}</td>'
                        for axis in AXES for gain in GAIN_NAMES)
        numbers = ''.join(f'<td>{html.escape(str(candidate.get(key, "")))}</td>'
                          for key in ('evaluation', 'generation', 'particle'))
        lines.append(f'<tr>{numbers}<td>{html.escape(str(candidate.get("status")))}</td>'
                     f'<td class="reason">{html.escape(str(reason) or "-")}</td>{cells}</tr>')
    lines.append('</table>')
    if len(bad) > MAX_LISTED_CANDIDATES:
        lines.append(f'<p>... and {len(bad) - MAX_LISTED_CANDIDATES} more (see '
                     f'{EVALUATIONS_FILE}).</p>')
    return '\n'.join(lines)


def _image(png: bytes, alt: str, caption: str, css_class: str = '') -> str:
    data = base64.b64encode(png).decode('ascii')
    kind = f' class="{css_class}"' if css_class else ''
    return (f'<figure{kind}><img alt="{html.escape(alt)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{html.escape(caption)}'
            '</figcaption></figure>')


def _figures(run_dir: Path, result: Mapping[str, Any] | None, draw: bool) -> str:
    blocks, missing = [], []
    for name, caption in FIGURES:
        path = run_dir / name
        css_class = name.split('_', 1)[0]
        if path.is_file():
            blocks.append(_image(path.read_bytes(), name, caption, css_class))
        elif draw and name == report.FIG3_FILE and result and result.get('history'):
            from xy_tune import report_figures
            png = report_figures.figure_png(report_figures.best_fitness_figure([result]))
            blocks.append(_image(png, name, caption + f' (drawn from {RESULT_FILE})',
                                 css_class))
        else:
            missing.append(name)
    text = ''
    if blocks:
        # All four: Fig. 4c (square) spans the height of Fig. 3 and Fig. 4a beside it.
        layout = 'figures all' if len(blocks) == len(FIGURES) else 'figures'
        text += f'<div class="{layout}">' + '\n'.join(blocks) + '</div>'
    if missing:
        text += ('<p class="missing">Not in the run directory: '
                 f'{html.escape(", ".join(missing))} (a run with --no-figures, or no '
                 'before/after traces; <code>xy_tune report DIR</code> draws Fig. 3, the '
                 'evaluation circles of Fig. 4 need a run without --no-figures).</p>')
    return text


def _run_line(result: Mapping[str, Any] | None) -> str:
    if not result:
        return f'<p class="missing">No {RESULT_FILE}.</p>'
    facts = []
    for key, label in (('mode', 'mode'), ('graph', 'graph'), ('objective', 'objective'),
                       ('seed', 'seed'), ('generations', 'generations'),
                       ('particles', 'particles'), ('evaluations', 'evaluations'),
                       ('outcome', 'outcome'), ('resumed', 'resumed')):
        if result.get(key) is not None:
            facts.append(f'{label} {result[key]}')
    for key, label in (('wall_time_s', 'wall time'), ('simulated_time_s', 'simulated')):
        value = _number(result.get(key))
        if math.isfinite(value):
            facts.append(f'{label} {value:.1f} s')
    final = (result.get('final') or {}).get('source')
    if final:
        facts.append(f'gains left on the axes: {final}')
    text = f'<p class="meta">{html.escape("; ".join(facts))}</p>'
    if result.get('message'):
        text += f'<p>{html.escape(str(result["message"]))}</p>'
    return text


def _kept_note(result: Mapping[str, Any] | None) -> str:
    initial, best = ((result or {}).get(key) or {} for key in ('initial', 'best'))
    if initial.get('gains') and initial.get('gains') == best.get('gains'):
        return ('<p class="missing">No candidate beat the initial gains: the run\'s best is '
                'the initial gains, kept as they were.</p>')
    return ''


def render_page(run_dir: Path, result: Mapping[str, Any] | None,
                evaluations: Sequence[Mapping[str, Any]] | None,
                evaluation: Mapping[str, Any] | None, *, figures: bool = True) -> str:
    """
    Return the report page's HTML.

    Parameters
    ----------
    run_dir : pathlib.Path
        Where the figure PNGs are looked for; its name is the page's title.
    result : mapping or None
        ``result.json``.
    evaluations : sequence of mapping or None
        The lines of ``evaluations.jsonl``.
    evaluation : mapping or None
        ``evaluation.json``.
    figures : bool
        Draw what the run directory lacks (Fig. 3 from the history, the search space); false
        (a run with ``--no-figures``) embeds only the PNGs there are, and matplotlib is not
        imported.

    Returns
    -------
    str
        A complete, self-contained HTML5 document.

    """
    candidates, source = candidates_of(result, evaluations)
    algorithm = str((result or {}).get('algorithm') or 'tuning').upper()
    title = f'{algorithm} servo tuning report - {run_dir.resolve().name}'
    search = '<p class="missing">No evaluated candidates to show.</p>'
    if candidates and not figures:
        search = ('<p class="missing">Not drawn: the run had --no-figures; '
                  '<code>xy_tune report DIR</code> draws it.</p>')
    elif candidates:
        from xy_tune import report_figures
        figure = report_figures.search_space_figure(
            candidates, (result or {}).get('bounds'), (result or {}).get('initial'),
            (result or {}).get('best'))
        search = (f'<p>Every evaluated candidate (from {html.escape(source)}), each pair of the '
                  'six gains; the axes span the search box.</p>'
                  + _image(report_figures.figure_png(figure), 'search space',
                           'Where the swarm searched: pairwise projections of the six gains.'))
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    return '\n'.join([
        '<!DOCTYPE html>', '<html lang="en">', '<head>', '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f'<title>{html.escape(title)}</title>', f'<style>{STYLE}</style>', '</head>',
        '<body>', f'<h1>{html.escape(title)}</h1>', _run_line(result),
        '<h2 id="summary-heading">Summary: before and after tuning</h2>',
        summary_table(result, evaluation), _kept_note(result),
        '<h2>Graph health</h2>', _health(result, candidates),
        '<h2>Figures</h2>', _figures(run_dir, result, figures),
        '<h2>Where the swarm searched</h2>', search,
        '<h2>Candidates that were not feasible</h2>', _candidates_table(candidates, source),
        f'<footer>Written {stamp} by xy_tune.report_page from {html.escape(str(run_dir))}.'
        '</footer>',
        f'<script>{SCRIPT}</script>', '</body>', '</html>', ''])


def write_report_page(run_dir: Path | str, out_dir: Path | str | None = None, *,
                      result: Mapping[str, Any] | None = None,
                      evaluations: Sequence[Mapping[str, Any]] | None = None,
                      figures: bool = True) -> Path:
    """
    Write ``report.html`` of a run directory.

    Parameters
    ----------
    run_dir : pathlib.Path or str
        The run directory: ``result.json``, ``evaluations.jsonl``, ``evaluation.json`` and the
        figure PNGs, each used when present.
    out_dir : pathlib.Path or str, optional
        Where ``report.html`` goes (created if needed); ``run_dir`` by default.
    result : mapping, optional
        The run's result instead of ``run_dir/result.json`` (e.g.
        :func:`xy_tune.report_bag.run_from_bag` for a report rebuilt from a bag).
    evaluations : sequence of mapping, optional
        The evaluations instead of ``run_dir/evaluations.jsonl`` (e.g.
        :func:`xy_tune.report_bag.evaluations_from_bag`).
    figures : bool
        Draw the figures the run directory lacks (see :func:`render_page`).

    Returns
    -------
    pathlib.Path
        The page written.

    Raises
    ------
    FileNotFoundError
        When ``run_dir`` is not a directory, or it has neither ``result.json`` nor
        ``evaluation.json`` and no ``result`` is given.

    """
    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f'{run} is not a directory')
    if result is None and (run / RESULT_FILE).is_file():
        result = read_result(run)
    evaluation = _read_json(run / EVALUATION_FILE)
    if result is None and evaluation is None:
        raise FileNotFoundError(f'{run} has neither {RESULT_FILE} nor {EVALUATION_FILE}')
    if evaluations is None:
        evaluations = read_evaluations(run / EVALUATIONS_FILE)
    out = Path(out_dir) if out_dir is not None else run
    out.mkdir(parents=True, exist_ok=True)
    page = out / REPORT_FILE
    page.write_text(render_page(run, result, evaluations, evaluation, figures=figures),
                    encoding='utf-8')
    return page
