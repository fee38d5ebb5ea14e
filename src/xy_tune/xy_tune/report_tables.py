"""
Table 2 of the paper (gains before and after tuning, with margins and circle-test errors).

Plain Python, no matplotlib: :func:`gains_table_markdown` from a run's ``result.json`` dict and,
optionally, the circle tests before and after (:class:`xy_tune.report_samples.TraceSamples`).
"""

from __future__ import annotations

from collections.abc import Mapping
import math
from typing import Any

from xy_tune.report_samples import TraceSamples
from xy_tune_common.names import AXES, GAIN_NAMES

#: Table 2 row labels with units (docs/architecture.md, "Units used everywhere").
GAIN_LABELS = {'kpp': 'pp [1/s]', 'kvp': 'vp [V·s/mm]', 'kvi': 'vi [V/mm]'}


def float_or_nan(value: Any) -> float:
    """Return ``value`` as a float, None as NaN (result.json writes NaN as null)."""
    return math.nan if value is None else float(value)


def algorithm_label(result: Mapping[str, Any]) -> str:
    """Return a run's algorithm for titles and headings: ``'IPSO'``, ``'PSO'``, else a phrase."""
    algorithm = result.get('algorithm')
    return str(algorithm).upper() if algorithm else 'tuning run'


def _format_number(value: Any) -> str:
    number = float_or_nan(value)
    return f'{number:.6g}' if math.isfinite(number) else 'n/a'


def gains_table_markdown(result: Mapping[str, Any], before: TraceSamples | None = None,
                         after: TraceSamples | None = None) -> str:
    """
    Return Table 2 (gains before/after tuning) as markdown.

    Parameters
    ----------
    result : mapping
        ``result.json`` dict: ``initial`` and ``best`` with ``gains`` and ``fitness_mm``.
    before, after : TraceSamples, optional
        When both are given, a second table compares the circle test's errors.

    Returns
    -------
    str
        Markdown, ending with a newline.

    """
    initial, best = result['initial'], result['best']
    outcome = result.get('outcome', 'succeeded')
    heading = (f'after {algorithm_label(result)}' if outcome == 'succeeded' else
               f'best so far ({algorithm_label(result)} run {outcome})')
    lines = [f'| gain | before | {heading} |', '|---|---|---|']
    for axis in AXES:
        for gain in GAIN_NAMES:
            lines.append(f'| K{axis.upper()}{GAIN_LABELS[gain]} | '
                         f'{_format_number(initial["gains"][axis][gain])} | '
                         f'{_format_number(best["gains"][axis][gain])} |')
    lines.append(f'| fitness on the tuning circle ({result.get("objective", "feedback")}), '
                 f'RMS tracking error [µm] | {_format_um(initial.get("fitness_mm"))} | '
                 f'{_format_um(best.get("fitness_mm"))} |')
    for axis in AXES:
        for loop in ('velocity_loop', 'position_loop'):
            cells = [_format_margin(evaluation.get('margins', {}).get(axis, {}).get(loop))
                     for evaluation in (initial, best)]
            if any(cell != 'n/a' for cell in cells):
                lines.append(f'| {axis.upper()} {loop.replace("_", " ")}: gain margin / phase '
                             f'margin / crossover | {cells[0]} | {cells[1]} |')
    if before is not None and after is not None:
        lines += ['', f'Circle test {after.describe_circle()}:', '',
                  '| error [µm] | before | after | change |', '|---|---|---|---|']
        rows = (('contour_error_max', 'max contour error'),
                ('contour_error_rms', 'RMS contour error'),
                ('circular_deviation', 'circular deviation (ISO 230-4)'),
                ('follow_error_max_x', 'max X following error'),
                ('follow_error_max_y', 'max Y following error'),
                ('fitness', 'RMS tracking error'))
        for at_table, where in ((False, 'feedback'), (True, 'table')):
            metrics = [s.contour_metrics(at_table) for s in (before, after)]
            if any(m is None for m in metrics):
                continue
            for name, label in rows:
                old, new = (1000.0 * float(getattr(m, name)) for m in metrics)
                change = f'{100.0 * (new - old) / old:+.1f} %' if old else 'n/a'
                lines.append(f'| {label}, at the {where} | {old:.3g} | {new:.3g} | {change} |')
    return '\n'.join(lines) + '\n'


def _format_um(value_mm: Any) -> str:
    number = float_or_nan(value_mm)
    return f'{1000.0 * number:.4g}' if math.isfinite(number) else 'n/a'


def _format_margin(margin: Mapping[str, Any] | None) -> str:
    """Return ``'11.6 dB / 51 deg / 112 Hz'`` for one loop's margins (None: 'n/a')."""
    if not margin:
        return 'n/a'
    values = [float_or_nan(margin.get(key))
              for key in ('gain_margin_db', 'phase_margin_deg', 'crossover_hz')]
    return ' / '.join(f'{v:.3g} {unit}' if math.isfinite(v) else f'inf {unit}'
                      for v, unit in zip(values, ('dB', 'deg', 'Hz')))
