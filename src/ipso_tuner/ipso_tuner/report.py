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
import io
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
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import (  # noqa: E402
    FuncFormatter, LogLocator, MaxNLocator, NullLocator, ScalarFormatter)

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
#: Line styles of the overlaid traces in Fig. 4a-c: "before" below, wide and light; "after"
#: thin on top, so neither hides the other.
BEFORE_TRACE = {'linewidth': 2.4, 'alpha': 0.45, 'zorder': 2}
AFTER_TRACE = {'linewidth': 0.9, 'alpha': 1.0, 'zorder': 3}
ZOOM_HALF_WIDTH_S = 0.3
"""Half width of Fig. 4a/b's zoom about the largest error [s]."""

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


def figure_png(figure: Any) -> bytes:
    """
    Return a figure as PNG bytes (as the figure files are saved) and close it.

    Parameters
    ----------
    figure : matplotlib.figure.Figure
        E.g. from :func:`best_fitness_figure` or :func:`search_space_figure`.

    Returns
    -------
    bytes
        The PNG file's content.

    """
    buffer = io.BytesIO()
    figure.savefig(buffer, format='png', bbox_inches='tight')
    plt.close(figure)
    return buffer.getvalue()


def best_fitness_curve(result: Mapping[str, Any]) -> tuple[list[int], FloatArray, FloatArray]:
    """
    Return the run's best fitness per generation, from generation 0 (the initial gains).

    Parameters
    ----------
    result : mapping
        A ``result.json`` dict (``initial.fitness_mm``, ``history[*].generation``,
        ``history[*].best_fitness_mm``).

    Returns
    -------
    generations : list of int
        0 (when the initial fitness is known), then the history's generations.
    run_best_mm : ndarray
        The run's best so far [mm]: the lowest feasible fitness of the initial gains and of
        every particle up to that generation (NaN while nothing was feasible); its last value
        is the run's best (``best.fitness_mm``).
    swarm_best_mm : ndarray
        The swarm's global best [mm] as the optimizer logged it (the initial gains are not a
        particle), NaN at generation 0.

    """
    initial = _float_or_nan((result.get('initial') or {}).get('fitness_mm'))
    history = sorted(result.get('history') or [], key=lambda entry: int(entry['generation']))
    generations = [int(entry['generation']) for entry in history]
    swarm = [_float_or_nan(entry.get('best_fitness_mm')) for entry in history]
    if math.isfinite(initial) or not generations:
        generations, swarm = [0, *generations], [math.nan, *swarm]
    swarm_best = np.asarray(swarm, dtype=float)
    candidates = np.where(np.isfinite(swarm_best), swarm_best, np.inf)
    if generations and generations[0] == 0:
        candidates[0] = initial if math.isfinite(initial) else np.inf
    run_best = np.minimum.accumulate(candidates) if candidates.size else candidates
    return generations, np.where(np.isfinite(run_best), run_best, np.nan), swarm_best


def best_fitness_figure(results: Sequence[Mapping[str, Any]]) -> Any:
    """
    Return Fig. 3 as a matplotlib figure (see :func:`plot_best_fitness`).

    Parameters
    ----------
    results : sequence of mapping
        ``result.json`` dicts.

    Returns
    -------
    matplotlib.figure.Figure

    """
    figure, axes = _new_figure()
    for result in results:
        generations, run_best, swarm_best = best_fitness_curve(result)
        label = _algorithm_label(result)
        color = ALGORITHM_COLORS.get(str(result.get('algorithm')).lower())
        best = _float_or_nan((result.get('best') or {}).get('fitness_mm'))
        if not math.isfinite(best):
            best = next((v for v in run_best[::-1] if math.isfinite(v)), math.nan)
        final = f'{1000.0 * best:.4g} µm' if math.isfinite(best) else 'none feasible'
        line, = axes.plot(generations, 1000.0 * run_best, marker='o', markersize=3,
                          color=color, zorder=3, label=f'{label} (run best {final})')
        # Where the swarm's own best is above the run's (the initial gains still lead).
        behind = np.isfinite(swarm_best) & ~np.isclose(swarm_best, run_best, rtol=1e-12,
                                                       atol=0.0)
        if behind.any():
            axes.plot(generations, 1000.0 * swarm_best, linestyle='--', linewidth=0.9,
                      color=line.get_color(), alpha=0.7, zorder=2,
                      label=f'{label} swarm best (the initial gains are not a particle)')
    axes.set_xlabel('generation (0: the initial gains)')
    axes.set_ylabel('best fitness, RMS tracking error [µm]')
    axes.set_title('Fig. 3 - best fitness per generation')
    axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes.yaxis.set_major_formatter(ScalarFormatter(useOffset=False))
    axes.set_xlim(left=-0.02 * max(1, axes.get_xlim()[1]))
    axes.grid(True, alpha=0.4)
    axes.legend()
    return figure


def plot_best_fitness(path: Path | str, results: Sequence[Mapping[str, Any]]) -> Path:
    """
    Draw Fig. 3: the best fitness after each generation in µm, one line per run.

    Generation 0 is the fitness of the initial gains; each later point is the run's best so
    far (initial gains included), so the last point and the legend's value are the run's best
    (``best.fitness_mm``). Where the swarm's own global best is worse (the initial gains still
    lead), it is drawn dashed.

    Parameters
    ----------
    path : pathlib.Path or str
        PNG file to write.
    results : sequence of mapping
        ``result.json`` dicts (``initial.fitness_mm``, ``best.fitness_mm``,
        ``history[*].generation``, ``history[*].best_fitness_mm``, ``algorithm``); e.g. a PSO
        and an IPSO run to compare them.

    Returns
    -------
    pathlib.Path
        ``path``.

    """
    return _save(best_fitness_figure(results), Path(path))


def following_error_figure(axis: str, before: TraceSamples, after: TraceSamples) -> Any:
    """
    Return Fig. 4a or 4b as a matplotlib figure (see :func:`plot_following_error`).

    Parameters
    ----------
    axis : {'x', 'y'}
        The feed axis.
    before, after : TraceSamples
        The circle test with the gains before and after tuning.

    Returns
    -------
    matplotlib.figure.Figure

    """
    if axis not in AXES:
        raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
    figure = plt.figure(figsize=(8.0, 5.6), dpi=FIGURE_DPI)
    grid = figure.add_gridspec(2, 1, height_ratios=(1.7, 1.0), hspace=0.45)
    whole, zoom = figure.add_subplot(grid[0]), figure.add_subplot(grid[1])
    traces = []
    for samples, style in ((before, BEFORE_STYLE), (after, AFTER_STYLE)):
        # From each trace's own start: windows taken at different times of a run overlay.
        traces.append((samples.t_s - samples.t_s[0],
                       1000.0 * getattr(samples, f'following_error_{axis}_mm'), style))
    # The largest error of either trace, and a window of +-ZOOM_HALF_WIDTH_S about it.
    peak_time = max(((t[np.argmax(np.abs(e))], float(np.max(np.abs(e)))) for t, e, _ in traces),
                    key=lambda item: item[1])[0]
    lo, hi = peak_time - ZOOM_HALF_WIDTH_S, peak_time + ZOOM_HALF_WIDTH_S
    for axes in (whole, zoom):
        # "before" wide and light underneath, "after" thin on top: where both coincide the
        # "before" trace shows as a halo around the "after" one instead of being hidden.
        for (t, error_um, style), trace_style in zip(traces, (BEFORE_TRACE, AFTER_TRACE)):
            inside = slice(None) if axes is whole else (t >= lo) & (t <= hi)
            axes.plot(t[inside], error_um[inside], color=style['color'], **trace_style,
                      label=f"{style['label']} (max |e| {np.max(np.abs(error_um)):.3g} µm)")
        axes.axhline(0.0, color='black', linewidth=0.6, zorder=1)
        axes.set_ylabel(f'{axis.upper()} following error [µm]')
        axes.grid(True, alpha=0.4)
    whole.axvspan(lo, hi, color='0.85', zorder=0)
    zoom.set_xlim(lo, hi)
    whole.set_xlabel('time from the start of the trace [s] (grey: the zoomed part below)')
    zoom.set_xlabel(f'time [s], zoomed about the largest error (t = {peak_time:.3f} s)')
    figure_number = '4a' if axis == 'x' else '4b'
    whole.set_title(f'Fig. {figure_number} - {axis.upper()}-axis following error, circle '
                    f'{after.describe_circle()}')
    zoom.legend(loc='upper center', bbox_to_anchor=(0.5, -0.32), ncol=2)
    return figure


def plot_following_error(path: Path | str, axis: str, before: TraceSamples,
                         after: TraceSamples) -> Path:
    """
    Draw Fig. 4a (``axis='x'``) or 4b (``axis='y'``): following error over time.

    The top panel is the whole trace, the bottom one a zoom of +-0.3 s about the largest
    error (a quadrant reversal). "Before" is drawn wide and light underneath, "after" thin on
    top, so where they coincide neither hides the other.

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
    return _save(following_error_figure(axis, before, after), Path(path))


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


def contour_polar_figure(before: TraceSamples, after: TraceSamples) -> Any:
    """
    Return Fig. 4c as a matplotlib figure (see :func:`plot_contour_polar`).

    Parameters
    ----------
    before, after : TraceSamples
        The circle test with the gains before and after tuning (same circle).

    Returns
    -------
    matplotlib.figure.Figure
        Its polar axes' ring labels are the texts with the gid ``'ring-label'``.

    """
    radius = after.radius_mm
    errors = [samples.contour_error_mm for samples in (before, after)]
    table_errors = [samples.table_contour_error_mm for samples in (before, after)]
    largest = max(float(np.max(np.abs(e))) for e in errors + table_errors if e is not None)
    magnification = polar_magnification(largest, radius)
    figure, axes = _new_figure(7.0, 7.0, polar=True)
    theta = np.linspace(0.0, 2.0 * np.pi, 721)
    axes.plot(theta, np.full_like(theta, radius), color='black', linestyle='--',
              linewidth=0.8, zorder=1, label='nominal circle (0 µm)')
    traces = []  # (angle [rad], drawn radius [mm]) of every trace
    for samples, error, style, trace_style in ((before, errors[0], BEFORE_STYLE, BEFORE_TRACE),
                                               (after, errors[1], AFTER_STYLE, AFTER_TRACE)):
        angle = np.arctan2(samples.y_mm - samples.center_mm[1],
                           samples.x_mm - samples.center_mm[0])
        metrics = samples.contour_metrics()
        axes.plot(angle, radius + magnification * error, color=style['color'], **trace_style,
                  label=f"{style['label']}, feedback (max |e| "
                        f'{1000 * float(metrics.contour_error_max):.3g} µm, circular dev. '
                        f'{1000 * float(metrics.circular_deviation):.3g} µm)')
        traces.append((angle, radius + magnification * error))
        table_error = samples.table_contour_error_mm
        if table_error is not None:
            table_metrics = samples.contour_metrics(at_table=True)
            table_angle = np.arctan2(samples.y_table_mm - samples.center_mm[1],
                                     samples.x_table_mm - samples.center_mm[0])
            axes.plot(table_angle, radius + magnification * table_error,
                      **{**trace_style, 'linewidth': 0.6 * trace_style['linewidth']},
                      linestyle=':',
                      color=style['color'],
                      label=f"{style['label']}, table (max |e| "
                            f'{1000 * float(table_metrics.contour_error_max):.3g} µm, '
                            f'circular dev. {1000 * float(table_metrics.circular_deviation):.3g}'
                            ' µm)')
            traces.append((table_angle, radius + magnification * table_error))
    step_mm = _nice_step(largest) if largest > 0.0 else 0.001
    tick_errors = step_mm * np.arange(-math.ceil(largest / step_mm),
                                      math.ceil(largest / step_mm) + 1)
    tick_radii = radius + magnification * tick_errors
    keep = tick_radii > 0.0
    axes.set_rticks(tick_radii[keep])
    axes.set_yticklabels([])
    axes.set_ylim(0.0, radius + magnification * 1.25 * max(largest, step_mm))
    axes.set_title(f'Fig. 4c - contour error, circle {after.describe_circle()}\n'
                   f'radial deviation magnified {magnification:g}x about the nominal circle',
                   fontsize=11)
    axes.legend(loc='upper center', bbox_to_anchor=(0.5, -0.06), fontsize=8)
    _place_ring_labels(figure, axes, tick_radii[keep], tick_errors[keep], traces)
    return figure


def _quiet_angle(traces: Sequence[tuple[FloatArray, FloatArray]], nominal_mm: float) -> float:
    """
    Return the angle [rad] between quadrant reversals where the traces stay nearest the circle.

    The candidates are 22.5 deg off the reversals (0, 90, 180, 270 deg) on either side; the
    one whose +-10 deg sector has the smallest radial spread of all traces wins.
    """
    best_angle, best_spread = math.radians(45.0 + 22.5), math.inf
    for degrees in np.arange(22.5, 360.0, 45.0):
        center = math.radians(float(degrees))
        spread = 0.0
        for angle, drawn in traces:
            offset = np.angle(np.exp(1j * (angle - center)))
            inside = np.abs(offset) <= math.radians(10.0)
            if inside.any():
                spread = max(spread, float(np.max(np.abs(drawn[inside] - nominal_mm))))
        if spread < best_spread:
            best_angle, best_spread = center, spread
    return best_angle


def _place_ring_labels(figure: Any, axes: Any, radii: FloatArray, errors_mm: FloatArray,
                       traces: Sequence[tuple[FloatArray, FloatArray]]) -> None:
    """
    Label the rings of the polar contour plot where no trace passes under a label.

    Each label sits just inside its ring at the quietest angle between quadrant reversals
    (:func:`_quiet_angle`). A label whose box still covers a trace point is moved inward along
    the ray, step by step, and dropped when no position within the ring gap is clear.
    """
    nominal = float(radii[np.argmin(np.abs(errors_mm))])
    angle = _quiet_angle(traces, nominal)
    figure.canvas.draw()  # the layout the labels' boxes are measured in
    renderer = figure.canvas.get_renderer()
    points = np.concatenate([axes.transData.transform(np.column_stack([a, r]))
                             for a, r in traces])
    # Text toward the centre: the box's corner nearest the ring is the anchor.
    horizontal = 'right' if math.cos(angle) > 0.0 else 'left'
    vertical = 'top' if math.sin(angle) > 0.0 else 'bottom'
    gap = float(np.min(np.diff(radii))) if radii.size > 1 else float(radii[0])
    for ring, error in zip(radii, errors_mm):
        text = f'{1000 * error:+.3g} µm' if error else '0 µm'
        for shift in np.linspace(0.0, 0.8 * gap, 17):
            label = axes.text(angle, ring - shift, text, fontsize=8, ha=horizontal,
                              va=vertical, zorder=5, gid='ring-label',
                              bbox={'facecolor': 'white', 'edgecolor': 'none', 'alpha': 0.8,
                                    'pad': 1})
            box = label.get_window_extent(renderer).expanded(1.1, 1.2)
            covered = ((points[:, 0] >= box.x0) & (points[:, 0] <= box.x1)
                       & (points[:, 1] >= box.y0) & (points[:, 1] <= box.y1))
            if ring - shift > 0.0 and not covered.any():
                break
            label.remove()


def plot_contour_polar(path: Path | str, before: TraceSamples, after: TraceSamples) -> Path:
    """
    Draw Fig. 4c: contour error before/after, magnified about the nominal circle.

    Each actual point is drawn at its angle about the commanded centre and at radius
    ``R + M * e`` with ``e`` its radial deviation and ``M`` the magnification
    (:func:`polar_magnification`, named in the title); the dashed ring is the nominal circle
    (``e = 0``), rings are labelled with the deviation in µm at an angle between the quadrant
    reversals where no trace runs under a label.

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
    return _save(contour_polar_figure(before, after), Path(path))


#: Marker of each evaluation status in :func:`search_space_figure` (``ok`` is coloured by
#: its fitness instead).
STATUS_MARKERS = {
    'infeasible': {'marker': 'x', 'color': 'tab:red', 's': 22, 'linewidths': 1.0},
    'unsafe': {'marker': '^', 'color': 'tab:orange', 's': 22, 'edgecolors': 'black',
               'linewidths': 0.4},
    'failed': {'marker': '+', 'color': '0.35', 's': 26, 'linewidths': 1.0},
}
GAIN_AXIS_LABELS = {f'{axis}.{gain}': f'K{axis.upper()}{GAIN_LABELS[gain]}'
                    for axis in AXES for gain in GAIN_NAMES}


def _gain_vector(gains: Mapping[str, Mapping[str, Any]]) -> list[float]:
    return [_float_or_nan(gains[axis][gain]) for axis in AXES for gain in GAIN_NAMES]


def search_space_figure(candidates: Sequence[Mapping[str, Any]],
                        bounds: Mapping[str, Any] | None = None,
                        initial: Mapping[str, Any] | None = None,
                        best: Mapping[str, Any] | None = None) -> Any:
    """
    Return where the swarm searched: every pair of the six gains as a scatter plot.

    A lower-triangular grid of the 15 pairwise projections; feasible candidates are coloured
    by their fitness (µm, log scale), the others marked by status (:data:`STATUS_MARKERS`:
    infeasible, unsafe, failed); the initial gains are a black square, the best a star.

    Parameters
    ----------
    candidates : sequence of mapping
        Evaluated candidates: ``gains`` (``{x,y} -> {kpp,kvp,kvi}``), ``status`` and
        ``fitness_mm`` [mm], as in ``evaluations.jsonl`` or ``result.json``'s
        ``history[*].particles``.
    bounds : mapping, optional
        The search box, ``{x,y} -> {gain: [low, high]}`` (``result.json``'s ``bounds``); the
        axes span it.
    initial, best : mapping, optional
        ``result.json``'s ``initial`` and ``best`` (with ``gains``).

    Returns
    -------
    matplotlib.figure.Figure

    """
    names = [f'{axis}.{gain}' for axis in AXES for gain in GAIN_NAMES]
    count = len(names)
    points = np.array([_gain_vector(c['gains']) for c in candidates], dtype=float)
    points = points.reshape(-1, count)
    statuses = [str(c.get('status', 'ok')) for c in candidates]
    fitness_um = 1000.0 * np.array([_float_or_nan(c.get('fitness_mm')) for c in candidates])
    ok = np.array([st == 'ok' for st in statuses], dtype=bool) & np.isfinite(fitness_um)
    ok &= fitness_um > 0.0
    figure = plt.figure(figsize=(12.0, 11.0), dpi=100)
    grid = figure.add_gridspec(count - 1, count - 1, hspace=0.08, wspace=0.08)
    norm = None
    if ok.any():
        low, high = float(np.min(fitness_um[ok])), float(np.max(fitness_um[ok]))
        norm = LogNorm(vmin=low, vmax=max(high, low * 1.0001))
    scatter = None
    marks = {name: _gain_vector(e['gains'])
             for name, e in (('initial', initial), ('best', best)) if e and e.get('gains')}
    for row in range(1, count):
        for col in range(row):
            axes = figure.add_subplot(grid[row - 1, col])
            if ok.any():
                scatter = axes.scatter(points[ok, col], points[ok, row], c=fitness_um[ok],
                                       norm=norm, cmap='viridis_r', s=10, alpha=0.8,
                                       linewidths=0, zorder=2)
            for status, style in STATUS_MARKERS.items():
                chosen = np.array([st == status for st in statuses], dtype=bool)
                if chosen.any():
                    axes.scatter(points[chosen, col], points[chosen, row], zorder=3, **style,
                                 label=status if (row, col) == (1, 0) else None)
            for name, style in (('initial', {'marker': 's', 'color': 'black', 's': 30}),
                                ('best', {'marker': '*', 'color': 'tab:red', 's': 90,
                                          'edgecolors': 'black', 'linewidths': 0.5})):
                if name in marks:
                    vector = marks[name]
                    axes.scatter([vector[col]], [vector[row]], zorder=4, **style,
                                 label=f'{name} gains' if (row, col) == (1, 0) else None)
            for index, setter in ((col, axes.set_xlim), (row, axes.set_ylim)):
                axis, gain = names[index].split('.')
                limits = (bounds or {}).get(axis, {}).get(gain)
                if limits is not None:
                    span = float(limits[1]) - float(limits[0])
                    setter(float(limits[0]) - 0.04 * span, float(limits[1]) + 0.04 * span)
            axes.grid(True, alpha=0.3)
            axes.tick_params(labelsize=7)
            if row == count - 1:
                axes.set_xlabel(GAIN_AXIS_LABELS[names[col]], fontsize=9)
            else:
                axes.tick_params(labelbottom=False)
            if col == 0:
                axes.set_ylabel(GAIN_AXIS_LABELS[names[row]], fontsize=9)
            else:
                axes.tick_params(labelleft=False)
    legend_axes = figure.axes[0]
    handles, labels = legend_axes.get_legend_handles_labels()
    counts = {status: statuses.count(status) for status in sorted(set(statuses))}
    summary = ', '.join(f'{n} {status}' for status, n in counts.items()) or 'none'
    figure.suptitle(f'Where the swarm searched: {len(candidates)} evaluated candidates '
                    f'({summary}), pairwise projections of the six gains', fontsize=12, y=0.92)
    # The empty upper-right triangle of the grid holds the colour bar and the legend.
    if scatter is not None:
        bar = figure.colorbar(scatter, cax=figure.add_axes((0.56, 0.83, 0.32, 0.016),
                                                           label='colorbar'),
                              orientation='horizontal')
        bar.set_label('fitness, RMS tracking error [µm] (log scale)')
        bar.ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        bar.ax.xaxis.set_minor_locator(NullLocator())
        bar.ax.xaxis.set_major_formatter(FuncFormatter(lambda value, _: f'{value:.3g}'))
        bar.ax.tick_params(labelsize=8)
    if handles:
        figure.legend(handles, labels, loc='upper left', bbox_to_anchor=(0.56, 0.76),
                      fontsize=10)
    return figure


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
    heading = (f'after {_algorithm_label(result)}' if outcome == 'succeeded' else
               f'best so far ({_algorithm_label(result)} run {outcome})')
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
_STATUS_NAMES = {0: 'ok', 1: 'infeasible', 2: 'failed'}  # EvaluationRecord.STATUS_*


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


def evaluations_from_bag(messages: BagMessages) -> list[dict[str, Any]]:
    """
    Return a bag's evaluation records as the lines of ``evaluations.jsonl`` would hold them.

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` with ``/evaluation_record``.

    Returns
    -------
    list of dict
        In evaluation order: ``evaluation``, ``generation``, ``particle``, ``gains``,
        ``status`` (``'ok'``, ``'infeasible'``, ``'failed'``), ``fitness_mm`` and
        ``contour_error_max_mm`` [mm] (None unless finite), ``reason``, ``window_id``.

    """
    def number(value: Any) -> float | None:
        value = float(value)
        return value if math.isfinite(value) else None

    return [{'evaluation': int(r.evaluation), 'generation': int(r.generation),
             'particle': int(getattr(r, 'particle', 0)), 'gains': _gains_of(r),
             'status': _STATUS_NAMES.get(int(r.status), f'status {int(r.status)}'),
             'fitness_mm': number(r.fitness),
             'contour_error_max_mm': number(getattr(r, 'contour_error_max', math.nan)),
             'reason': str(getattr(r, 'reason', '')), 'window_id': int(r.window_id)}
            for r in _evaluation_records(messages)]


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
        nothing was feasible, and ``particles``: ``gains``, ``fitness_mm``, ``status``),
        ``initial`` (the generation-0 evaluation, else the first one)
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
    listed = evaluations_from_bag(messages)
    history = []
    best_so_far = math.inf
    for generation in sorted({int(r.generation) for r in records} - {0}):
        fitness = [float(r.fitness) for r in feasible if int(r.generation) == generation]
        best_so_far = min([best_so_far, *fitness])
        particles = [{key: item[key] for key in ('gains', 'fitness_mm', 'status')}
                     for item in listed
                     if item['generation'] == generation]
        history.append({'generation': generation,
                        'best_fitness_mm': best_so_far if math.isfinite(best_so_far) else None,
                        'particles': particles})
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
