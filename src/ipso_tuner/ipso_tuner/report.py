"""
The paper's figures and Table 2, redrawn from a finished tuning run or a recorded bag.

Plain numpy + matplotlib (Agg backend), no ROS. Inputs are plain data:

- a run's ``result.json`` as a dict (keys ``algorithm``, ``initial``, ``best``, ``history``;
  gains as ``{x,y} -> {kpp,kvp,kvi}``; fitness in mm);
- circle traces as :class:`TraceSamples` (the columns of ``xy_tune evaluate``'s
  ``samples.csv``: ``t_s, x_ref_mm, y_ref_mm, x_mm, y_mm``, plus the commanded circle);
- a bag's messages as :func:`ipso_tuner.bag_recorder.read_bag` returns them (topic ->
  ``[(timestamp_ns, message)]``), for :func:`run_from_bag` and :func:`samples_from_bag`.

Figures (paper numbering): Fig. 3 best fitness per generation (PSO and IPSO on one axes with a
comparison run), Fig. 4a/4b X and Y following error over time before and after tuning, Fig. 4c
the contour error before/after as a polar plot magnified about the nominal circle (the way
ISO 230-4 ballbar plots show it), and Table 2 (gains before/after) as markdown.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
import math
from pathlib import Path
from typing import Any

from contour_eval.metrics import evaluate_contour, fit_circle, radial_error
from xy_tune_common.names import AXES, GAIN_NAMES
import matplotlib
import numpy as np
from numpy.typing import ArrayLike, NDArray

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)

FloatArray = NDArray[np.float64]

#: Table 2 row labels with units (docs/architecture.md, "Units used everywhere").
GAIN_LABELS = {'kpp': 'pp [1/s]', 'kvp': 'vp [V·s/mm]', 'kvi': 'vi [V/mm]'}
SAMPLE_COLUMNS = ('t_s', 'x_ref_mm', 'y_ref_mm', 'x_mm', 'y_mm')
TABLE_COLUMNS = ('x_table_mm', 'y_table_mm')
"""Optional columns: the table position (linear-scale reading), the ground truth."""

FIGURE_DPI = 120
BEFORE_STYLE = {'color': 'tab:red', 'label': 'before tuning'}
AFTER_STYLE = {'color': 'tab:blue', 'label': 'after tuning'}
ALGORITHM_COLORS = {'ipso': 'tab:blue', 'pso': 'tab:orange'}

#: Output file names of :func:`write_report`.
FIG3_FILE = 'fig3_best_fitness.png'
FIG4A_FILE = 'fig4a_following_error_x.png'
FIG4B_FILE = 'fig4b_following_error_y.png'
FIG4C_FILE = 'fig4c_contour_error_polar.png'
TABLE2_FILE = 'table2_gains.md'


@dataclasses.dataclass(frozen=True)
class TraceSamples:
    """
    Commanded and actual positions of one circle test, sample by sample.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Sample time [s].
    x_ref_mm, y_ref_mm : ndarray, shape (N,)
        Commanded position [mm].
    x_mm, y_mm : ndarray, shape (N,)
        Actual (feedback) position [mm].
    center_mm : tuple of float
        Commanded circle centre ``(cx, cy)`` [mm].
    radius_mm : float
        Commanded circle radius [mm].
    feed_mm_min : float
        Commanded path speed on the circle [mm/min].
    x_table_mm, y_table_mm : ndarray, shape (N,), or None
        Table position (the linear-scale reading) [mm]; None when not recorded.

    """

    t_s: FloatArray
    x_ref_mm: FloatArray
    y_ref_mm: FloatArray
    x_mm: FloatArray
    y_mm: FloatArray
    center_mm: tuple[float, float]
    radius_mm: float
    feed_mm_min: float
    x_table_mm: FloatArray | None = None
    y_table_mm: FloatArray | None = None

    @classmethod
    def from_columns(cls, columns: Mapping[str, ArrayLike],
                     center_mm: tuple[float, float] | None = None,
                     radius_mm: float | None = None,
                     feed_mm_min: float | None = None) -> TraceSamples:
        """
        Build from the ``samples.csv`` columns; the circle is fitted when not given.

        Parameters
        ----------
        columns : mapping of str to array_like, each shape (N,)
            ``t_s``, ``x_ref_mm``, ``y_ref_mm``, ``x_mm``, ``y_mm``, and optionally
            ``x_table_mm``, ``y_table_mm``.
        center_mm, radius_mm : optional
            Commanded circle; by default the least-squares circle through the commanded
            points (exact: the lead-in runs along the circle too).
        feed_mm_min : float, optional
            Path speed; by default the median commanded speed between samples, which the
            lead-in ramp does not move as long as it is shorter than the circle part.

        Returns
        -------
        TraceSamples

        Raises
        ------
        ValueError
            When a column is missing, the columns differ in length, or N < 3.

        """
        missing = [name for name in SAMPLE_COLUMNS if name not in columns]
        if missing:
            raise ValueError(f'sample columns missing: {", ".join(missing)}')
        present = SAMPLE_COLUMNS + tuple(name for name in TABLE_COLUMNS if name in columns)
        arrays = {name: np.asarray(columns[name], dtype=float).reshape(-1) for name in present}
        if len({a.size for a in arrays.values()}) != 1 or arrays['t_s'].size < 3:
            raise ValueError('sample columns must have one common length of at least 3')
        if center_mm is None or radius_mm is None:
            center_x, center_y, radius = fit_circle(arrays['x_ref_mm'], arrays['y_ref_mm'])
            center_mm = (float(center_x), float(center_y)) if center_mm is None else center_mm
            radius_mm = float(radius) if radius_mm is None else radius_mm
        if feed_mm_min is None:
            step = np.hypot(np.diff(arrays['x_ref_mm']), np.diff(arrays['y_ref_mm']))
            feed_mm_min = 60.0 * float(np.median(step / np.diff(arrays['t_s'])))
        return cls(**arrays, center_mm=(float(center_mm[0]), float(center_mm[1])),
                   radius_mm=float(radius_mm), feed_mm_min=float(feed_mm_min))

    @property
    def following_error_x_mm(self) -> FloatArray:
        """X following error ``x_ref - x`` per sample [mm], shape (N,)."""
        return self.x_ref_mm - self.x_mm

    @property
    def following_error_y_mm(self) -> FloatArray:
        """Y following error ``y_ref - y`` per sample [mm], shape (N,)."""
        return self.y_ref_mm - self.y_mm

    @property
    def contour_error_mm(self) -> FloatArray:
        """Signed radial deviation from the commanded circle per sample [mm], shape (N,)."""
        return radial_error(self.x_mm, self.y_mm, self.center_mm, self.radius_mm)

    @property
    def table_contour_error_mm(self) -> FloatArray | None:
        """Signed radial deviation of the table per sample [mm], shape (N,); None if absent."""
        if self.x_table_mm is None or self.y_table_mm is None:
            return None
        return radial_error(self.x_table_mm, self.y_table_mm, self.center_mm, self.radius_mm)

    def contour_metrics(self, at_table: bool = False) -> Any:
        """Return the :class:`ContourMetrics` at the feedback, or at the table (None if absent)."""
        x, y = (self.x_table_mm, self.y_table_mm) if at_table else (self.x_mm, self.y_mm)
        if x is None or y is None:
            return None
        return evaluate_contour(self.x_ref_mm, self.y_ref_mm, x, y, self.center_mm,
                                self.radius_mm)

    def describe_circle(self) -> str:
        """Return e.g. ``'R = 25 mm, 600 mm/min'`` for titles."""
        return f'R = {self.radius_mm:g} mm, {self.feed_mm_min:.0f} mm/min'


def read_samples_csv(path: Path | str) -> TraceSamples:
    """
    Read ``samples.csv`` of ``xy_tune evaluate`` (header ``t_s,x_ref_mm,...``).

    Parameters
    ----------
    path : pathlib.Path or str
        The CSV file.

    Returns
    -------
    TraceSamples
        With the circle fitted to the commanded points.

    """
    table = np.genfromtxt(path, delimiter=',', names=True)
    names = SAMPLE_COLUMNS + tuple(n for n in TABLE_COLUMNS if n in table.dtype.names)
    return TraceSamples.from_columns({name: table[name] for name in names})


def _float_or_nan(value: Any) -> float:
    return math.nan if value is None else float(value)


def _algorithm_label(result: Mapping[str, Any]) -> str:
    algorithm = result.get('algorithm')
    return str(algorithm).upper() if algorithm else 'tuning run'


def _new_figure(width_in: float = 8.0, height_in: float = 4.5,
                polar: bool = False) -> tuple[Any, Any]:
    figure = plt.figure(figsize=(width_in, height_in), dpi=FIGURE_DPI)
    axes = figure.add_subplot(projection='polar' if polar else None)
    return figure, axes


def _save(figure: Any, path: Path) -> Path:
    # 'tight' keeps legends placed below the axes inside the image.
    figure.savefig(path, bbox_inches='tight')
    plt.close(figure)
    return path


def plot_best_fitness(path: Path | str, results: Sequence[Mapping[str, Any]]) -> Path:
    """
    Draw Fig. 3: global best fitness after each generation, one line per run.

    Parameters
    ----------
    path : pathlib.Path or str
        PNG file to write.
    results : sequence of mapping
        ``result.json`` dicts (``history[*].generation``, ``history[*].best_fitness_mm``,
        ``algorithm``); e.g. a PSO and an IPSO run to compare them.

    Returns
    -------
    pathlib.Path
        ``path``.

    """
    figure, axes = _new_figure()
    for result in results:
        history = result['history']
        generations = [int(entry['generation']) for entry in history]
        best = [_float_or_nan(entry['best_fitness_mm']) for entry in history]
        label = _algorithm_label(result)
        final = next((value for value in reversed(best) if math.isfinite(value)), math.nan)
        axes.plot(generations, best, marker='o', markersize=3,
                  color=ALGORITHM_COLORS.get(str(result.get('algorithm')).lower()),
                  label=f'{label} (final {final:.4g} mm)')
    axes.set_xlabel('generation')
    axes.set_ylabel('best fitness, RMS tracking error [mm]')
    axes.set_title('Fig. 3 - best fitness per generation')
    axes.grid(True, alpha=0.4)
    axes.legend()
    return _save(figure, Path(path))


def plot_following_error(path: Path | str, axis: str, before: TraceSamples,
                         after: TraceSamples) -> Path:
    """
    Draw Fig. 4a (``axis='x'``) or 4b (``axis='y'``): following error over time.

    Parameters
    ----------
    path : pathlib.Path or str
        PNG file to write.
    axis : {'x', 'y'}
        The feed axis.
    before, after : TraceSamples
        The circle test with the gains before and after tuning.

    Returns
    -------
    pathlib.Path
        ``path``.

    """
    if axis not in AXES:
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    figure, axes = _new_figure(height_in=4.0)
    for samples, style in ((before, BEFORE_STYLE), (after, AFTER_STYLE)):
        error_um = 1000.0 * getattr(samples, f'following_error_{axis}_mm')
        # From each trace's own start: windows taken at different times of a run overlay.
        axes.plot(samples.t_s - samples.t_s[0], error_um, linewidth=0.9, color=style['color'],
                  label=f"{style['label']} (max |e| {np.max(np.abs(error_um)):.3g} µm)")
    axes.axhline(0.0, color='black', linewidth=0.6)
    axes.set_xlabel('time from the start of the trace [s]')
    axes.set_ylabel(f'{axis.upper()} following error [µm]')
    figure_number = '4a' if axis == 'x' else '4b'
    axes.set_title(f'Fig. {figure_number} - {axis.upper()}-axis following error, circle '
                   f'{after.describe_circle()}')
    axes.grid(True, alpha=0.4)
    axes.legend(loc='upper center', bbox_to_anchor=(0.5, -0.14), ncol=2)
    return _save(figure, Path(path))


def polar_magnification(max_error_mm: float, radius_mm: float,
                        fraction_of_radius: float = 0.3) -> float:
    """
    Return the radial magnification of the polar contour plot.

    The largest deviation is drawn as at most ``fraction_of_radius`` of the radius; the factor
    is rounded down to 1, 2 or 5 times a power of ten so it reads as a plain number.

    Parameters
    ----------
    max_error_mm : float
        Largest absolute contour error to show [mm].
    radius_mm : float
        Nominal circle radius [mm].
    fraction_of_radius : float
        Share of the radius the largest deviation may take.

    Returns
    -------
    float
        Magnification (display mm per mm of deviation), >= 1.

    """
    if not max_error_mm > 0.0:
        return 1.0
    raw = fraction_of_radius * radius_mm / max_error_mm
    decade = 10.0 ** math.floor(math.log10(raw))
    step = max(s for s in (1.0, 2.0, 5.0, 10.0) if s * decade <= raw)
    return max(1.0, step * decade)


def _nice_step(span: float) -> float:
    """Return a 1-2-5 tick step giving about two ticks over ``span``."""
    decade = 10.0 ** math.floor(math.log10(span / 2.0))
    return next(s * decade for s in (1.0, 2.0, 5.0, 10.0) if s * decade >= span / 2.0)


def plot_contour_polar(path: Path | str, before: TraceSamples, after: TraceSamples) -> Path:
    """
    Draw Fig. 4c: contour error before/after, magnified about the nominal circle.

    Each actual point is drawn at its angle about the commanded centre and at radius
    ``R + M * e`` with ``e`` its radial deviation and ``M`` the magnification
    (:func:`polar_magnification`, named in the title); the dashed ring is the nominal circle
    (``e = 0``), rings are labelled with the deviation in µm.

    Parameters
    ----------
    path : pathlib.Path or str
        PNG file to write.
    before, after : TraceSamples
        The circle test with the gains before and after tuning (same circle).

    Returns
    -------
    pathlib.Path
        ``path``.

    """
    radius = after.radius_mm
    errors = [samples.contour_error_mm for samples in (before, after)]
    table_errors = [samples.table_contour_error_mm for samples in (before, after)]
    largest = max(float(np.max(np.abs(e))) for e in errors + table_errors if e is not None)
    magnification = polar_magnification(largest, radius)
    figure, axes = _new_figure(7.0, 7.0, polar=True)
    theta = np.linspace(0.0, 2.0 * np.pi, 721)
    axes.plot(theta, np.full_like(theta, radius), color='black', linestyle='--',
              linewidth=0.8, label='nominal circle (0 µm)')
    for samples, error, style in ((before, errors[0], BEFORE_STYLE),
                                  (after, errors[1], AFTER_STYLE)):
        angle = np.arctan2(samples.y_mm - samples.center_mm[1],
                           samples.x_mm - samples.center_mm[0])
        metrics = evaluate_contour(samples.x_ref_mm, samples.y_ref_mm, samples.x_mm,
                                   samples.y_mm, samples.center_mm, samples.radius_mm)
        axes.plot(angle, radius + magnification * error, linewidth=0.9, color=style['color'],
                  label=f"{style['label']}, feedback (max |e| "
                        f'{1000 * float(metrics.contour_error_max):.3g} µm, circular dev. '
                        f'{1000 * float(metrics.circular_deviation):.3g} µm)')
        table_error = samples.table_contour_error_mm
        if table_error is not None:
            table_metrics = samples.contour_metrics(at_table=True)
            axes.plot(angle, radius + magnification * table_error, linewidth=0.9,
                      linestyle=':', color=style['color'],
                      label=f"{style['label']}, table (max |e| "
                            f'{1000 * float(table_metrics.contour_error_max):.3g} µm, '
                            f'circular dev. {1000 * float(table_metrics.circular_deviation):.3g}'
                            ' µm)')
    step_mm = _nice_step(largest) if largest > 0.0 else 0.001
    tick_errors = step_mm * np.arange(-math.ceil(largest / step_mm),
                                      math.ceil(largest / step_mm) + 1)
    tick_radii = radius + magnification * tick_errors
    keep = tick_radii > 0.0
    axes.set_rticks(tick_radii[keep])
    axes.set_yticklabels([f'{1000 * e:+.3g} µm' if e else '0 µm' for e in tick_errors[keep]],
                         fontsize=8, bbox={'facecolor': 'white', 'edgecolor': 'none',
                                           'alpha': 0.8, 'pad': 1})
    axes.set_rlabel_position(22.5)
    axes.set_ylim(0.0, radius + magnification * 1.25 * max(largest, step_mm))
    axes.set_title(f'Fig. 4c - contour error, circle {after.describe_circle()}\n'
                   f'radial deviation magnified {magnification:g}x about the nominal circle',
                   fontsize=11)
    axes.legend(loc='upper center', bbox_to_anchor=(0.5, -0.06), fontsize=8)
    return _save(figure, Path(path))


def _format_number(value: Any) -> str:
    number = _float_or_nan(value)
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
    after = (f'after {_algorithm_label(result)}' if outcome == 'succeeded' else
             f'best so far ({_algorithm_label(result)} run {outcome})')
    lines = [f'| gain | before | {after} |', '|---|---|---|']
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
    number = _float_or_nan(value_mm)
    return f'{1000.0 * number:.4g}' if math.isfinite(number) else 'n/a'


def _format_margin(margin: Mapping[str, Any] | None) -> str:
    """Return ``'11.6 dB / 51 deg / 112 Hz'`` for one loop's margins (None: 'n/a')."""
    if not margin:
        return 'n/a'
    values = [_float_or_nan(margin.get(key))
              for key in ('gain_margin_db', 'phase_margin_deg', 'crossover_hz')]
    return ' / '.join(f'{v:.3g} {unit}' if math.isfinite(v) else f'inf {unit}'
                      for v, unit in zip(values, ('dB', 'deg', 'Hz')))


def write_report(out_dir: Path | str, result: Mapping[str, Any],
                 before_samples: TraceSamples | None = None,
                 after_samples: TraceSamples | None = None,
                 compare_result: Mapping[str, Any] | None = None) -> list[Path]:
    """
    Write the figures and Table 2 of one run into ``out_dir``.

    Parameters
    ----------
    out_dir : pathlib.Path or str
        Directory (created if needed).
    result : mapping
        The run's ``result.json`` dict.
    before_samples, after_samples : TraceSamples, optional
        Circle test with the initial and the tuned gains; Fig. 4a-c need both.
    compare_result : mapping, optional
        A second run (e.g. PSO against IPSO) drawn on the same axes in Fig. 3.

    Returns
    -------
    list of pathlib.Path
        The files written.

    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = [result] if compare_result is None else [compare_result, result]
    written = [plot_best_fitness(out / FIG3_FILE, runs)]
    if before_samples is not None and after_samples is not None:
        written.append(plot_following_error(out / FIG4A_FILE, 'x', before_samples,
                                            after_samples))
        written.append(plot_following_error(out / FIG4B_FILE, 'y', before_samples,
                                            after_samples))
        written.append(plot_contour_polar(out / FIG4C_FILE, before_samples, after_samples))
    table = out / TABLE2_FILE
    table.write_text(gains_table_markdown(result, before_samples, after_samples),
                     encoding='utf-8')
    written.append(table)
    return written


# --- Rebuilding the figures' inputs from a recorded bag ------------------------------------

BagMessages = Mapping[str, Sequence[tuple[int, Any]]]

_STATUS_OK = 0  # EvaluationRecord.STATUS_OK


def _gains_of(record: Any) -> dict[str, dict[str, float]]:
    return {axis: {gain: float(getattr(getattr(record, f'gains_{axis}'), gain))
                   for gain in GAIN_NAMES} for axis in AXES}


def table_messages(messages: BagMessages) -> BagMessages:
    """
    Return a bag's messages keyed as in the root namespace (``/path_setpoint``, ...).

    A table's graph run under a namespace (``xy_tune online --namespace /machine1``) records
    ``/machine1/path_setpoint`` etc.; the namespace is the one of the bag's setpoint topic
    (or evaluation record topic) and is removed from every topic under it.

    Raises
    ------
    ValueError
        When the bag has no setpoint or evaluation-record topic, or two tables' topics.

    """
    anchors = [topic for topic in messages
               if topic.rsplit('/', 1)[-1] in ('path_setpoint', 'evaluation_record')]
    namespaces = {topic.rsplit('/', 1)[0] for topic in anchors}
    if len(namespaces) != 1:
        raise ValueError(f'the bag holds {"no" if not namespaces else "several"} tables\' '
                         f'topics ({", ".join(sorted(messages)) or "none"})')
    (namespace,) = namespaces
    return {topic.removeprefix(namespace): items for topic, items in messages.items()
            if topic.startswith(namespace + '/')}


def _evaluation_records(messages: BagMessages) -> list[Any]:
    records = [msg for _, msg in messages.get('/evaluation_record', ())]
    return sorted(records, key=lambda record: int(record.evaluation))


def run_from_bag(messages: BagMessages) -> dict[str, Any]:
    """
    Rebuild the parts of ``result.json`` the report needs from the evaluation records.

    The tuner's conventions (``ipso_tuner.run_log``): generation 0 is the evaluation of the
    initial gains; the history's best fitness is the swarm's global best over generations
    1..t (the initial evaluation is not a particle); the run's best is over every feasible
    evaluation, the initial one included.

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` (:func:`ipso_tuner.bag_recorder.read_bag`).

    Returns
    -------
    dict
        ``algorithm`` (None: the bag does not say), ``evaluations``, ``generations``,
        ``history`` (per generation >= 1: ``generation``, ``best_fitness_mm``, None while
        nothing was feasible), ``initial`` (the generation-0 evaluation, else the first one)
        and ``best`` (the lowest feasible fitness, else the initial), each with ``gains``,
        ``fitness_mm``, ``evaluation`` and ``window_id``.

    Raises
    ------
    ValueError
        When the bag has no evaluation record.

    """
    records = _evaluation_records(messages)
    if not records:
        raise ValueError('the bag has no /evaluation_record message')

    def summary(record: Any) -> dict[str, Any]:
        fitness = float(record.fitness)
        return {'gains': _gains_of(record), 'evaluation': int(record.evaluation),
                'window_id': int(record.window_id),
                'fitness_mm': fitness if math.isfinite(fitness) else None}

    feasible = [r for r in records if int(r.status) == _STATUS_OK and math.isfinite(r.fitness)]
    history = []
    best_so_far = math.inf
    for generation in sorted({int(r.generation) for r in records} - {0}):
        fitness = [float(r.fitness) for r in feasible if int(r.generation) == generation]
        best_so_far = min([best_so_far, *fitness])
        history.append({'generation': generation,
                        'best_fitness_mm': best_so_far if math.isfinite(best_so_far) else None})
    initial = next((r for r in records if int(r.generation) == 0), records[0])
    best = min(feasible, key=lambda r: float(r.fitness)) if feasible else initial
    return {'mode': 'bag', 'algorithm': None, 'evaluations': len(records),
            'generations': len(history), 'history': history,
            'initial': summary(initial), 'best': summary(best)}


def samples_from_bag(messages: BagMessages, first_seq: int | None = None,
                     last_seq: int | None = None, feedback_topics: tuple[str, str] = (
                         '/x/axis_feedback', '/y/axis_feedback')) -> TraceSamples:
    """
    Join setpoint and feedback blocks by sample index into a circle trace.

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` with ``/path_setpoint`` and both feedbacks.
    first_seq, last_seq : int, optional
        Inclusive sample-index range; the whole bag by default.
    feedback_topics : tuple of str
        X and Y feedback topics.

    Returns
    -------
    TraceSamples
        Samples present on all three topics, in index order; ``t_s = seq * sample_period``;
        circle geometry from the setpoint messages.

    Raises
    ------
    ValueError
        When no sample of the range is on all three topics.

    """
    setpoints = [msg for _, msg in messages.get('/path_setpoint', ())]
    if not setpoints:
        raise ValueError('the bag has no /path_setpoint message')
    lo = 0 if first_seq is None else int(first_seq)
    hi = np.iinfo(np.int64).max if last_seq is None else int(last_seq)

    def by_seq(blocks: list[Any], *fields: str) -> tuple[NDArray[np.int64], FloatArray]:
        """Return the in-range sample indices (sorted, unique) and the fields' values."""
        seq_parts, value_parts = [], []
        for block in blocks:
            columns = np.column_stack([np.asarray(getattr(block, f), dtype=float)
                                       for f in fields])
            seq = int(block.first_seq) + np.arange(columns.shape[0], dtype=np.int64)
            inside = (seq >= lo) & (seq <= hi)
            if inside.any():
                seq_parts.append(seq[inside])
                value_parts.append(columns[inside])
        if not seq_parts:
            return np.empty(0, dtype=np.int64), np.empty((0, len(fields)))
        # A block received twice keeps one copy: np.unique keeps the first of equal indices.
        seq, first = np.unique(np.concatenate(seq_parts), return_index=True)
        return seq, np.concatenate(value_parts)[first]

    ref_seq, reference = by_seq(setpoints, 'x', 'y')
    x_seq, x_actual = by_seq([msg for _, msg in messages.get(feedback_topics[0], ())],
                             'feedback_position')
    y_seq, y_actual = by_seq([msg for _, msg in messages.get(feedback_topics[1], ())],
                             'feedback_position')
    seqs = np.intersect1d(np.intersect1d(ref_seq, x_seq), y_seq)
    if seqs.size == 0:
        raise ValueError(f'no sample in [{lo}, {hi}] is on the setpoint and both feedbacks')
    geometry = setpoints[-1]
    return TraceSamples.from_columns(
        {'t_s': seqs * float(geometry.sample_period),
         'x_ref_mm': reference[np.searchsorted(ref_seq, seqs), 0],
         'y_ref_mm': reference[np.searchsorted(ref_seq, seqs), 1],
         'x_mm': x_actual[np.searchsorted(x_seq, seqs), 0],
         'y_mm': y_actual[np.searchsorted(y_seq, seqs), 0]},
        center_mm=(float(geometry.center_x), float(geometry.center_y)),
        radius_mm=float(geometry.radius), feed_mm_min=float(geometry.feed))


def evaluation_samples(messages: BagMessages, window_id: int) -> TraceSamples:
    """
    Return the circle trace of one evaluation window (``ContourResult.window_id``).

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]``, including ``/contour_result``.
    window_id : int
        The evaluator's window id (``EvaluationRecord.window_id``), > 0.

    Returns
    -------
    TraceSamples
        Samples ``first_seq .. last_seq`` of that window.

    Raises
    ------
    ValueError
        When no contour result has that window id.

    """
    for _, result in messages.get('/contour_result', ()):
        if int(result.window_id) == int(window_id):
            return samples_from_bag(messages, int(result.first_seq), int(result.last_seq))
    raise ValueError(f'no /contour_result with window_id {window_id} in the bag')


def write_report_from_bag(out_dir: Path | str, messages: BagMessages) -> list[Path]:
    """
    Write the report of a recorded tuning run.

    Fig. 3 and Table 2 come from the evaluation records; Fig. 4a-c compare the evaluation
    windows of the first evaluated and of the best gains (on the tuning circle the bag holds),
    when the bag has those windows' samples.

    Parameters
    ----------
    out_dir : pathlib.Path or str
        Directory (created if needed).
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` (:func:`ipso_tuner.bag_recorder.read_bag`).

    Returns
    -------
    list of pathlib.Path
        The files written.

    """
    result = run_from_bag(messages)
    try:
        before = evaluation_samples(messages, result['initial']['window_id'])
        after = evaluation_samples(messages, result['best']['window_id'])
    except ValueError:
        before = after = None
    return write_report(out_dir, result, before, after)
