"""
The paper's figures and the search-space scatter of every candidate.

Fig. 3 (best fitness per generation), Fig. 4a/4b (following error before and after tuning),
Fig. 4c (contour error, polar, magnified about the circle).

numpy + matplotlib (Agg backend), no ROS. Each figure has a ``*_figure`` function returning the
matplotlib figure and, where the report writes it, a ``plot_*`` function saving it as PNG.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import io
import math
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

from xy_tune.report_samples import FloatArray, TraceSamples
from xy_tune.report_tables import GAIN_LABELS, algorithm_label, float_or_nan
from xy_tune_common.names import AXES, GAIN_NAMES

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import (  # noqa: E402
    FuncFormatter, LogLocator, MaxNLocator, NullLocator, ScalarFormatter)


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
    initial = float_or_nan((result.get('initial') or {}).get('fitness_mm'))
    history = sorted(result.get('history') or [], key=lambda entry: int(entry['generation']))
    generations = [int(entry['generation']) for entry in history]
    swarm = [float_or_nan(entry.get('best_fitness_mm')) for entry in history]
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
        label = algorithm_label(result)
        color = ALGORITHM_COLORS.get(str(result.get('algorithm')).lower())
        best = float_or_nan((result.get('best') or {}).get('fitness_mm'))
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
    return [float_or_nan(gains[axis][gain]) for axis in AXES for gain in GAIN_NAMES]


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
    fitness_um = 1000.0 * np.array([float_or_nan(c.get('fitness_mm')) for c in candidates])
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
