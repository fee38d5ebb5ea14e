"""
What a tuning run leaves behind and shows: run directory, JSON, progress bar, summary.

Shared by ``xy_tune online`` and ``xy_tune offline`` (no ROS import): the before/after
evaluation circles of the paper's Section 4 (R = 25 mm, 600 mm/min) on the twin, their sample
files, and the figures.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from xy_tune_common.gains import gains_to_vector
from xy_tune_common.names import AXES, GAIN_NAMES
from ipso_tuner.run_log import read_result, write_json
from ipso_tuner.run_log import TUNED_PARAMS_FILE
from xy_tune.tuned_params import write_tuned_params
from servo_axis_sim.table_config import TableConfig, load_table_config

FAST_SAMPLES_PER_MESSAGE = 1000
"""Setpoint samples per message in fast mode (``real_time_factor`` 0, paced by demand):
measured on 10 x 6 of the default table, 2.9 s of tuning against 4.9 s with 100, the same
fitness values."""
REAL_TIME_SAMPLES_PER_MESSAGE = 10
"""Setpoint samples per message in real time (``real_time_factor`` up to 1): 0 samples lost,
setpoint lag p99 5.0 ms, 54 % of one core for the graph as processes (docs/performance.md);
one sample per message (``-p samples_per_message:=1`` on the trajectory node) cost 1.6
cores and a p99 lag of 543 ms on this 2-core machine."""
TIMED_SAMPLES_PER_MESSAGE = 100
"""Setpoint samples per message faster than real time (``real_time_factor`` > 1)."""
EVALUATION_RADIUS_MM = 25.0
EVALUATION_FEED_MM_MIN = 600.0


def check_new_run_dir(path: Path, option: str = '--out') -> None:
    """
    Refuse a run directory that holds anything: a run never overwrites or mixes another's.

    Parameters
    ----------
    path : Path
        The directory a new run will write; it may not exist yet or be empty.
    option : str
        The command-line option that named it (for the message).

    Raises
    ------
    ValueError
        When ``path`` is a file, or a directory that is not empty (nothing is touched).

    """
    if path.exists() and not path.is_dir():
        raise ValueError(f'{option} {path}: is a file, not a run directory')
    if path.is_dir() and any(path.iterdir()):
        raise ValueError(f'{option} {path}: the directory is not empty (it may hold another '
                         f'run); name a new or empty directory, or continue a run with '
                         f'--resume {path}')


def check_new_path(path: Path, option: str) -> None:
    """
    Refuse an output path that exists already (a bag directory, say).

    Raises
    ------
    ValueError
        Naming ``option`` and ``path`` when something is there.

    """
    if path.exists() or path.is_symlink():
        raise ValueError(f'{option} {path}: exists already; name a new path')


def install_base() -> Path:
    """Return the colcon ``install/`` directory this package runs from."""
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix('ipso_tuner')).parent


def check_params_file(path: Path, namespace: str = '/') -> TableConfig:
    """
    Load a params file the way the table's nodes in ``namespace`` will, or say why not.

    Raises
    ------
    ValueError
        Naming the file, node and parameter that is wrong.

    """
    return load_table_config(path, namespace)


class Interrupted(KeyboardInterrupt):
    """A stop by a signal; ``signal_number`` gives the exit code ``128 + number``."""

    def __init__(self, signal_number: int) -> None:
        super().__init__(signal.Signals(signal_number).name)
        self.signal_number = signal_number


class StopRequest:
    """SIGINT / SIGTERM noted while installed; a second signal raises :class:`Interrupted`."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopRequest:
        """Install the handlers."""
        for number in (signal.SIGINT, signal.SIGTERM):
            self._previous[number] = signal.signal(number, self._on_signal)
        return self

    def __exit__(self, *_: Any) -> None:
        """Put the previous handlers back."""
        for number, handler in self._previous.items():
            signal.signal(number, handler)

    def _on_signal(self, number: int, _frame: Any) -> None:
        if self.signal is not None:
            raise Interrupted(number)
        self.signal = number

    def interrupted(self) -> Interrupted:
        """Return the exception that ends the run for the signal that arrived."""
        return Interrupted(self.signal if self.signal is not None else signal.SIGINT)

    def __call__(self) -> bool:
        """Return whether a signal arrived."""
        return self.signal is not None


class ProgressBar:
    """
    One-line progress bar: evaluations done / total and the best fitness so far.

    Parameters
    ----------
    total : int
        Evaluations the run will perform.
    stream : file, optional
        Where to draw (stderr by default); on a non-terminal a line every 10 % instead.

    """

    def __init__(self, total: int, stream: TextIO | None = None) -> None:
        self.total = max(int(total), 1)
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.monotonic()
        self._interactive = self.stream.isatty()
        self._last_decile = -1
        self._last_line = ''

    stop: StopRequest | None = None
    """Checked after every redraw (the offline run's generations): a signal ends the run."""

    def update(self, done: int, best_fitness: float) -> None:
        """
        Redraw for ``done`` evaluations and the best fitness [mm] (NaN: none feasible).

        Shown: evaluations done of the total (the initial gains' evaluation included, as in
        ``result.json``), the best fitness in um, the elapsed time and the time left.

        Raises
        ------
        Interrupted
            When :attr:`stop` noted a signal.

        """
        fraction = min(done / self.total, 1.0)
        best = f'{best_fitness * 1e3:.4g} um' if math.isfinite(best_fitness) else 'n/a'
        elapsed = time.monotonic() - self.start
        left = f', {elapsed * (1.0 - fraction) / fraction:.0f} s left' if 0 < fraction < 1 \
            else ''
        filled = int(30 * fraction)
        line = (f'[{"#" * filled}{"." * (30 - filled)}] {done}/{self.total} evaluations, '
                f'best fitness {best}, {elapsed:.0f} s{left}')
        self._last_line = line
        if self._interactive:
            self.stream.write('\r\033[K' + line)
        elif int(10 * fraction) != self._last_decile:
            self._last_decile = int(10 * fraction)
            self.stream.write(line + '\n')
        self.stream.flush()
        if self.stop is not None and self.stop():
            raise self.stop.interrupted()

    def message(self, line: str) -> None:
        """Print ``line`` above the bar (the bar is drawn again below it)."""
        if self._interactive:
            self.stream.write('\r\033[K' + line + '\n')
            self._interactive_redraw()
        else:
            self.stream.write(line + '\n')
        self.stream.flush()

    def _interactive_redraw(self) -> None:
        if self._last_line:
            self.stream.write('\r' + self._last_line)

    def close(self) -> None:
        """End the bar's line."""
        if self._interactive:
            self.stream.write('\n')
            self.stream.flush()


def write_samples_csv(path: Path, *columns: np.ndarray) -> None:
    """Write rows of the ``twin.SAMPLES_CSV_COLUMNS`` (each array shape (N,), in that order)."""
    from xy_tune.twin import SAMPLES_CSV_COLUMNS

    with open(path, 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(SAMPLES_CSV_COLUMNS)
        writer.writerows(np.column_stack(columns).tolist())


def model_margins(result: dict[str, Any], table: TableConfig) -> dict[str, dict[str, Any]]:
    """
    Return the model's stability margins of a run's initial and best gains.

    Returns
    -------
    dict
        ``{'initial': {'margins': ...}, 'best': {'margins': ..., 'margin_check': ...}}`` for
        those of the two the run has: both loops of both axes of the linearized model
        (:func:`xy_tune.twin.table_margins`); with margin limits, ``margin_check`` says how
        far the best gains' model margins hold them
        (:meth:`ipso_tuner.margin_screen.MarginLimits.slack`).

    """
    from ipso_tuner.margin_screen import MarginLimits
    from xy_tune.twin import table_margins

    margins = {key: {'margins': table_margins(table, gains_to_vector(result[key]['gains']))}
               for key in ('initial', 'best') if result.get(key)}
    limits = MarginLimits(**result.get('margin_limits') or {})
    if limits.active and 'best' in margins:
        # The screen judged the candidates on the measured plants with a guard band; the
        # final gains are checked here on the model of the physical plant, without it.
        margins['best']['margin_check'] = limits.slack(margins['best']['margins'])
    return margins


def add_margins(result: dict[str, Any], table: TableConfig) -> dict[str, Any]:
    """Add :func:`model_margins` to ``result``'s ``initial`` and ``best``; return it."""
    for key, margins in model_margins(result, table).items():
        result[key].update(margins)
    return result


def evaluation_circle(table: TableConfig) -> TableConfig:
    """Return the table with the paper's evaluation circle (R = 25 mm, 600 mm/min)."""
    trajectory = dataclasses.replace(table.trajectory, radius=EVALUATION_RADIUS_MM,
                                     feed=EVALUATION_FEED_MM_MIN)
    return dataclasses.replace(table, trajectory=trajectory)


def finish_run(out: Path, result: dict[str, Any], params_file: Path,
               compare: dict[str, Any] | None = None) -> list[Path]:
    """
    Evaluate the initial and best gains on the evaluation circle and draw the figures.

    Parameters
    ----------
    out : Path
        The run directory; gets ``samples_before.csv``, ``samples_after.csv``,
        ``evaluation.json`` and the figures.
    result : dict
        The run's ``result.json`` content.
    params_file : Path
        The table the run used.
    compare : dict, optional
        A second run's result (the other variant) for the convergence figure.

    Returns
    -------
    list of Path
        The files written.

    """
    from xy_tune import report, report_samples, twin

    table = evaluation_circle(load_table_config(params_file, result.get('namespace', '/')))
    before = twin.evaluate_gains(table, gains_to_vector(result['initial']['gains']))
    after = twin.evaluate_gains(table, gains_to_vector(result['best']['gains']))
    written = []
    for name, evaluation in (('before', before), ('after', after)):
        path = out / f'samples_{name}.csv'
        write_samples_csv(path, *evaluation.samples())
        written.append(path)
    summary = {'circle': {'radius_mm': EVALUATION_RADIUS_MM,
                          'feed_mm_min': EVALUATION_FEED_MM_MIN},
               'before': before.metrics_dict(), 'after': after.metrics_dict()}
    write_json(out / 'evaluation.json', summary)
    written.append(out / 'evaluation.json')
    circle = {'center_mm': (table.trajectory.center_x, table.trajectory.center_y),
              'radius_mm': table.trajectory.radius, 'feed_mm_min': table.trajectory.feed}
    written += report.write_report(
        out, result, report_samples.TraceSamples.from_columns(before.samples_table(), **circle),
        report_samples.TraceSamples.from_columns(after.samples_table(), **circle),
        compare_result=compare)
    return written


def report_command(source: Path, out: Path | None) -> int:
    """
    Run ``xy_tune report``: redraw the figures of a run directory or of a recorded bag.

    Parameters
    ----------
    source : Path
        A run directory (``result.json``, ``samples_before.csv``, ``samples_after.csv``) or a
        rosbag2 bag directory (``metadata.yaml``).
    out : Path or None
        Where the figures go; the run directory itself, or ``<bag>_report`` for a bag.

    Returns
    -------
    int
        The exit code.

    """
    from xy_tune import report, report_bag, report_page, report_samples

    if (source / 'metadata.yaml').is_file():
        from xy_tune.bag_recorder import read_bag

        messages = report_bag.table_messages(read_bag(source))
        target = out or source.with_name(source.name + '_report')
        written = report.write_report_from_bag(target, messages)
        written.append(report_page.write_report_page(
            target, result=report_bag.run_from_bag(messages),
            evaluations=report_bag.evaluations_from_bag(messages)))
    elif (source / 'result.json').is_file():
        result = read_result(source)
        samples = [source / f'samples_{name}.csv' for name in ('before', 'after')]
        before, after = ((report_samples.read_samples_csv(path) if path.is_file() else None)
                         for path in samples)
        compare = sorted(source.glob('compare_*/result.json'))
        written = report.write_report(
            out or source, result, before, after,
            compare_result=read_result(compare[0].parent) if compare else None)
        written.append(report_page.write_report_page(source, out or source))
    else:
        raise FileNotFoundError(f'{source} is neither a run directory (no result.json) nor a '
                                f'rosbag2 bag (no metadata.yaml)')
    for path in written:
        print(path)
    return 0


def print_run_line(variant: str, result: dict[str, Any], stream: TextIO | None = None) -> None:
    """Print one line: the variant's best fitness, evaluations, wall and simulated time."""
    stream = stream if stream is not None else sys.stdout
    best = result['best']['fitness_mm'] if result.get('best') else None
    best_text = f'{best * 1e3:.4g} um' if best is not None else 'none feasible'
    simulated = result.get('simulated_time_s') or 0.0
    stream.write(f'{variant}: best fitness {best_text} after {result["evaluations"]} '
                 f'evaluations, {result["wall_time_s"]:.1f} s wall ({simulated:.1f} s '
                 f'simulated)\n')


def conclude(out: Path, results: list[dict[str, Any]], params_file: Path, *,
             figures: bool) -> int:
    """
    Draw the figures (unless ``figures`` is false), print Table 2; return the exit code.

    Parameters
    ----------
    out : Path
        The run directory of ``results[0]``.
    results : list of dict
        The run's ``result.json`` and, with ``--compare``, the other variant's.
    params_file : Path
        The table the runs used.
    figures : bool
        Evaluate the before/after circles and draw the figures.

    Returns
    -------
    int
        0 when every run found a feasible best, else 1.

    """
    if not all(r.get('best') for r in results):
        return 1
    # With --compare the better run's gains are the ones to commission (a tie: the first).
    result = min(results, key=lambda r: r['best']['fitness_mm'])
    where = out if result is results[0] else out / f'compare_{result["algorithm"]}'
    if len(results) > 1:
        other = results[1] if result is results[0] else results[0]
        print(f'--compare: {TUNED_PARAMS_FILE} carries the {result["algorithm"].upper()} '
              f'run\'s gains ({result["best"]["fitness_mm"] * 1e3:.4g} um against '
              f'{other["algorithm"].upper()}\'s {other["best"]["fitness_mm"] * 1e3:.4g} um); '
              f'Table 2 is the {results[0]["algorithm"].upper()} run\'s, Fig. 3 shows both')
    try:
        write_tuned_params(out / TUNED_PARAMS_FILE, params_file, final_gains(result),
                           result.get('namespace', '/'),
                           note=f'{TUNED_PARAMS_FILE}: {params_file} with the final gains of '
                                f'the {result["algorithm"].upper()} run in {where} '
                                f'({result["mode"]}).')
    except ValueError as error:
        # The run's own results are complete; only the export could not be made.
        print(f'xy_tune: warning: no {TUNED_PARAMS_FILE}: {error}', file=sys.stderr)
    if figures:
        finish_run(out, results[0], params_file,
                   compare=results[1] if len(results) > 1 else None)
    from xy_tune import report_page
    report_page.write_report_page(out, figures=figures)
    print_summary(out, results[0])
    return 0


def final_gains(result: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Return the gains a run left on the axes (``final``), else its best gains."""
    final = result.get('final') or {}
    return final.get('gains') or result['best']['gains']


def print_summary(out: Path, result: dict[str, Any], stream: TextIO | None = None) -> None:
    """Print Table 2 (gains before/after) and the fitness and contour error before/after."""
    stream = stream if stream is not None else sys.stdout
    stream.write(f'\n| gain | before | after {result["algorithm"].upper()} |\n|---|---|---|\n')
    for axis in AXES:
        for name in GAIN_NAMES:
            before = result['initial']['gains'][axis][name]
            after = result['best']['gains'][axis][name]
            stream.write(f'| K{axis.upper()}{name[1:]} | {before:.6g} | {after:.6g} |\n')
    evaluation = out / 'evaluation.json'
    stream.write(f'\nfitness (tuning circle): {result["initial"]["fitness_mm"] * 1e3:.4g} um -> '
                 f'{result["best"]["fitness_mm"] * 1e3:.4g} um, {result["evaluations"]} '
                 f'evaluations\n')
    if evaluation.exists():
        data = json.loads(evaluation.read_text())
        for where, before, after in (
                ('feedback', data['before'], data['after']),
                ('table', data['before']['table'], data['after']['table'])):
            stream.write(
                f'max contour error at the {where} (R = {EVALUATION_RADIUS_MM:g} mm, '
                f'{EVALUATION_FEED_MM_MIN:g} mm/min): {before["contour_error_max_mm"] * 1e3:.3g}'
                f' um -> {after["contour_error_max_mm"] * 1e3:.3g} um\n')
    for axis in AXES:
        margins = [result[key].get('margins', {}).get(axis, {}).get('velocity_loop')
                   for key in ('initial', 'best')]
        if all(margins):
            stream.write(f'{axis.upper()} velocity-loop margins: '
                         f'{margins[0]["gain_margin_db"]:.1f} dB / '
                         f'{margins[0]["phase_margin_deg"]:.0f} deg -> '
                         f'{margins[1]["gain_margin_db"]:.1f} dB / '
                         f'{margins[1]["phase_margin_deg"]:.0f} deg\n')
    check = result['best'].get('margin_check')
    if check:
        limits = result.get('margin_limits', {})
        parts = [f'{check[f"{label}_worst_loop"]} {check[f"{label}_slack_{unit}"]:+.2f} {text} '
                 f'over {limits[f"min_{label}_{unit}"]:g} {text}'
                 for label, unit, text in (('gain_margin', 'db', 'dB'),
                                           ('phase_margin', 'deg', 'deg'))
                 if f'{label}_slack_{unit}' in check]
        stream.write(f'final gains on the plant model: {"; ".join(parts)} '
                     f'({"limits hold" if check["holds"] else "BELOW THE LIMITS"})\n')
    stream.write(f'run directory: {out}\n')
