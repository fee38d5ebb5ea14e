"""
Bookkeeping of one tuning run: gain layout, search bounds, evaluation records, result.json.

Pure Python/numpy, no ROS: the tuner node and the offline twin record a run the same way.

* The gain vector of the optimizer is ``[x.kpp, x.kvp, x.kvi, y.kpp, y.kvp, y.kvi]`` (the
  paper's X1..X6, Table 1); :func:`gains_to_dict` / :func:`gains_to_vector` convert.
* :class:`GainBounds` is the search box of one axis; its fields are the node's parameters
  ``bounds.<axis>.<gain>`` (2-element double arrays, defaults = Table 1).
* :class:`RunLog` appends every :class:`Evaluation` to ``evaluations.jsonl`` (one JSON object
  per line, flushed, so nothing is lost if the run dies), tracks the initial and the best
  evaluation, collects the per-generation history and writes ``result.json`` (schema in
  ``docs/ipso.md`` / issue 6). Generation 0 is the evaluation of the gains the axes had before
  the tuning; the best is the best feasible evaluation including that one, so applying the best
  never makes the table worse than it was.
* A checkpoint (``checkpoint.json``, :func:`write_checkpoint` / :func:`read_checkpoint`) holds
  the optimizer's exact state and :meth:`RunLog.to_dict` (every evaluation so far, including
  those of the generation in progress); it is replaced atomically, so a run killed at any
  moment leaves either the previous or the new checkpoint. :meth:`RunLog.restore` continues
  such a run: ``evaluations.jsonl`` is rewritten to exactly the checkpoint's evaluations.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import textwrap
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml

from ipso_tuner.swarm import GenerationRecord
from xy_tune_common.gains import Gains, GainBounds, bounds_to_dict
from xy_tune_common.names import AXES, GAIN_NAMES

STATUSES = ('ok', 'infeasible', 'failed', 'unsafe')
CHECKPOINT_NAME = 'checkpoint.json'
RESULT_NAME = 'result.json'
LAUNCH_NAME = 'launch.json'
"""What the command that launched the graph (``xy_tune online``) knows of a run and its tuner
node does not: how the graph ran, the command's wall time, its warnings and the model margins
of the run's gains on the simulated table. Its own file: ``result.json`` has one owner, the
tuning driver."""
TUNED_PARAMS_FILE = 'tuned_params.yaml'
"""A run's final gains as a params file (``xy_tune``: its params file with them; the node:
the axis nodes' parameters after the run)."""
RUN_FILES = ('evaluations.jsonl', RESULT_NAME, CHECKPOINT_NAME)
"""Files whose presence means a directory holds a run (a new run refuses to start there)."""
CHECKPOINT_FORMAT = 'xy-servo-tune-checkpoint-1'


def default_run_dir() -> Path:
    """
    Return a new ``runs/<timestamp>`` below the current directory.

    A second run started within the same second gets ``runs/<timestamp>-2`` (and so on), so
    the default never names a directory that already exists.
    """
    base = Path('runs') / time.strftime('%Y%m%d-%H%M%S')
    candidate, suffix = base, 2
    while candidate.exists():
        candidate, suffix = base.with_name(f'{base.name}-{suffix}'), suffix + 1
    return candidate


def read_result(run_dir: Path) -> dict[str, Any]:
    """
    Return a run's record: its ``result.json`` with its ``launch.json``, when there is one.

    ``launch.json`` adds its top-level entries and, from ``model_margins``, the ``margins``
    (and ``margin_check``) of ``initial`` and ``best``; neither file is changed.

    Raises
    ------
    OSError, ValueError
        When ``result.json`` is missing or not JSON.

    """
    result = json.loads((run_dir / RESULT_NAME).read_text(encoding='utf-8'))
    launch_path = run_dir / LAUNCH_NAME
    if launch_path.is_file():
        return with_launch(result, json.loads(launch_path.read_text(encoding='utf-8')))
    return result


def with_launch(result: Mapping[str, Any], launch: Mapping[str, Any]) -> dict[str, Any]:
    """
    Return ``result`` with ``launch`` merged as :func:`read_result` merges ``launch.json``.

    Neither argument is changed.
    """
    merged = json.loads(json.dumps(result))
    extra = dict(launch)
    for key, margins in extra.pop('model_margins', {}).items():
        if merged.get(key):
            merged[key].update(margins)
    merged.update(extra)
    return merged


def _json_number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _json_margin(value: float | Sequence[float]) -> Any:
    """
    Return a margin as strict JSON: finite as is, infinite as ``"inf"``/``"-inf"``, NaN null.

    A list of values (a loop's gain crossovers) becomes a list of such values.
    """
    if isinstance(value, (list, tuple)):
        return [_json_margin(v) for v in value]
    if math.isinf(value):
        return 'inf' if value > 0 else '-inf'
    return _json_number(value)


def _margin_from_json(value: Any) -> Any:
    """Inverse of :func:`_json_margin` (a list back to a list of floats)."""
    if isinstance(value, list):
        return [_margin_from_json(v) for v in value]
    return math.nan if value is None else float(value)


@dataclasses.dataclass(frozen=True)
class Outcome:
    """
    What evaluating one candidate gave, before the run numbers it as an :class:`Evaluation`.

    Attributes
    ----------
    status : {'ok', 'infeasible', 'failed', 'unsafe'}
        As :attr:`Evaluation.status`.
    fitness_mm : float
        The run's objective (eq. 11 as RMS tracking error) [mm]; NaN unless ``ok``.
    contour_error_max_mm : float
        Max |contour error| of the evaluated period [mm]; NaN unless ``ok``.
    reason : str
        Why the status is not ``ok``; empty otherwise.
    window_id : int
        The evaluator's window id (0: no window evaluated, or the twin).

    """

    status: str
    fitness_mm: float = math.nan
    contour_error_max_mm: float = math.nan
    reason: str = ''
    window_id: int = 0


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """
    One evaluation of a tuning run.

    Attributes
    ----------
    evaluation : int
        Running count in the run, 1-based.
    generation : int
        Generation, 1-based; 0 for the evaluation of the initial gains.
    particle : int
        Particle within the generation, 0-based.
    gains : Gains
        The evaluated gains [kpp 1/s, kvp V*s/mm, kvi V/mm].
    status : {'ok', 'infeasible', 'failed', 'unsafe'}
        ``ok``: valid window; ``infeasible``: gains refused, trip or invalid window;
        ``failed``: no result within the retries; ``unsafe``: its predicted stability
        margins fall below the run's limits, so it never ran (no window, no fitness).
    fitness_mm : float
        Eq. 11 as RMS tracking error [mm]; NaN unless ``ok``.
    contour_error_max_mm : float
        Max |contour error| of the window [mm]; NaN unless ``ok``.
    reason : str
        Why the status is not ``ok``; empty otherwise.
    window_id : int
        The evaluator's window id; 0 when no window was evaluated.
    wall_time_s : float
        Wall-clock time since the start of the run when the evaluation ended [s].
    predicted_margins : dict, optional
        ``{axis: {loop: {gain_margin_db, phase_margin_deg, crossover_hz, bandwidth_hz}}}``
        predicted from the measured plants when the run screens by margins; None otherwise.
        In the JSON an infinite value is the string ``"inf"`` (a margin without a crossover:
        it meets any limit) and NaN is null (a margin that could not be read: below any
        limit; a frequency of a crossover that does not exist).

    """

    evaluation: int
    generation: int
    particle: int
    gains: Gains
    status: str
    fitness_mm: float = math.nan
    contour_error_max_mm: float = math.nan
    reason: str = ''
    window_id: int = 0
    wall_time_s: float = math.nan
    predicted_margins: Mapping[str, Any] | None = None

    @property
    def ok(self) -> bool:
        """True when the fitness is meaningful."""
        return self.status == 'ok' and math.isfinite(self.fitness_mm)

    def to_dict(self) -> dict[str, Any]:
        """Return the strict-JSON object of one ``evaluations.jsonl`` line."""
        return {'evaluation': self.evaluation, 'generation': self.generation,
                'particle': self.particle, 'gains': self.gains, 'status': self.status,
                'fitness_mm': _json_number(self.fitness_mm),
                'contour_error_max_mm': _json_number(self.contour_error_max_mm),
                'reason': self.reason, 'window_id': self.window_id,
                'wall_time_s': _json_number(self.wall_time_s),
                'predicted_margins': None if self.predicted_margins is None else {
                    axis: {loop: {name: _json_margin(value) for name, value in values.items()}
                           for loop, values in loops.items()}
                    for axis, loops in self.predicted_margins.items()}}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Evaluation:
        """Inverse of :meth:`to_dict` (None back to NaN)."""
        def number(value: float | None) -> float:
            return math.nan if value is None else float(value)
        return cls(evaluation=int(data['evaluation']), generation=int(data['generation']),
                   particle=int(data['particle']),
                   gains={axis: {gain: float(data['gains'][axis][gain]) for gain in GAIN_NAMES}
                          for axis in AXES},
                   status=str(data['status']), fitness_mm=number(data['fitness_mm']),
                   contour_error_max_mm=number(data['contour_error_max_mm']),
                   reason=str(data['reason']), window_id=int(data['window_id']),
                   wall_time_s=number(data['wall_time_s']),
                   predicted_margins=None if data.get('predicted_margins') is None else {
                       axis: {loop: {name: _margin_from_json(value)
                                     for name, value in values.items()}
                              for loop, values in loops.items()}
                       for axis, loops in data['predicted_margins'].items()})


def _strict(value: Any) -> Any:
    """Return ``value`` as strict JSON data: NaN and inf as None, numpy values as Python's."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, np.ndarray):
        return _strict(value.tolist())
    if isinstance(value, np.generic):
        return _strict(value.item())
    return value


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """
    Write ``data`` as indented, strict JSON, atomically: the one writer of a run's documents.

    NaN and inf become null (JSON has neither); a temporary file, fsync and a rename mean a
    crash leaves the old file or the new one, whole (``result.json``, ``metrics.json``,
    ``frf.json``, ...).
    """
    _write_atomically(path, json.dumps(_strict(data), indent=2, allow_nan=False) + '\n')


def write_params_file(path: Path, sections: Mapping[str, Mapping[str, Any]], *,
                      header: str = '') -> Path:
    """
    Write a ROS 2 params file (``{node: {'ros__parameters': {...}}}``) atomically.

    ``header`` becomes its leading comment lines. Returns ``path``.
    """
    comment = ''.join(f'# {line}\n' for line in textwrap.wrap(header, 96)) if header else ''
    _write_atomically(path, comment + yaml.dump(_strict(dict(sections)), Dumper=_QuotingDumper,
                                                sort_keys=False, default_flow_style=None))
    return path


class _QuotingDumper(yaml.SafeDumper):
    """Quotes every string: rcl reads a bare ``y`` (an axis's name) as a boolean."""


_QuotingDumper.add_representer(
    str, lambda dumper, text: dumper.represent_scalar('tag:yaml.org,2002:str', text, style="'"))


def _write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves the old or the new file, whole."""
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'w', encoding='utf-8') as stream:
        stream.write(text)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path)


def write_checkpoint(output_dir: str | Path, solver_state: Mapping[str, Any],
                     log_state: Mapping[str, Any], **extra: Any) -> Path:
    """
    Replace ``<output_dir>/checkpoint.json`` atomically.

    Parameters
    ----------
    output_dir : path
        The run directory.
    solver_state : mapping
        ``swarm_state.solver_to_json(solver)`` at the start of the generation in progress.
    log_state : mapping
        :meth:`RunLog.to_dict`: every evaluation so far.
    **extra
        Further strict-JSON state of the caller (initial and safe gains, ...).

    Returns
    -------
    Path

    """
    path = Path(output_dir) / CHECKPOINT_NAME
    document = {'format': CHECKPOINT_FORMAT, 'solver': solver_state, 'log': log_state, **extra}
    _write_atomically(path, json.dumps(document, allow_nan=False))
    return path


def read_checkpoint(output_dir: str | Path) -> dict[str, Any] | None:
    """
    Return the checkpoint of the run in ``output_dir``, or None if there is none.

    Raises
    ------
    ValueError
        The file exists but is not a checkpoint of this format.

    """
    path = Path(output_dir) / CHECKPOINT_NAME
    if not path.is_file():
        return None
    try:
        document = json.loads(path.read_text(encoding='utf-8'))
    except json.JSONDecodeError as error:
        raise ValueError(f'{path}: not valid JSON ({error})') from None
    if not isinstance(document, dict) or document.get('format') != CHECKPOINT_FORMAT:
        raise ValueError(f'{path}: not a checkpoint of format {CHECKPOINT_FORMAT}')
    return document


def resume_header(run_dir: str | Path) -> dict[str, Any]:
    """
    Return the header (mode, algorithm, seed, generations, particles, bounds) of a run to resume.

    Raises
    ------
    ValueError
        ``run_dir`` holds no checkpoint, or an unreadable one, or a run that finished (its
        ``result.json`` says ``succeeded``): resuming it would rewrite its record (its simulated
        and wall time, ``resumed``) without anything left to run. Nothing is touched.

    """
    checkpoint = read_checkpoint(run_dir)
    if checkpoint is None:
        raise ValueError(f'--resume {run_dir}: no {CHECKPOINT_NAME} there (nothing to resume)')
    result_path = Path(run_dir) / RESULT_NAME
    if result_path.exists():
        try:
            finished = json.loads(result_path.read_text(encoding='utf-8'))
        except json.JSONDecodeError as error:
            raise ValueError(f'{result_path}: not valid JSON ({error})') from None
        if isinstance(finished, dict) and finished.get('outcome') == 'succeeded':
            raise ValueError(
                f'--resume {run_dir}: that run finished ({finished.get("evaluations")} '
                f'evaluations, outcome succeeded); nothing to resume, and it is left as it '
                f'is: start a new run with --out')
    return dict(checkpoint['log']['header'])


class RunLog:
    """
    Records a tuning run as it happens and builds its ``result.json``.

    Parameters
    ----------
    mode : str
        ``'online'`` or ``'offline'``.
    algorithm : {'ipso', 'pso'}
        Optimizer variant.
    seed : int
        Seed of the optimizer's generator.
    generations, particles : int
        ``N`` and ``L``.
    bounds : mapping of axis -> GainBounds
        The search box.
    output_dir : path or None
        Where ``evaluations.jsonl`` and ``result.json`` go; None keeps everything in memory.

    Raises
    ------
    FileExistsError
        When ``output_dir`` holds a run already (any of :data:`RUN_FILES`): nothing is
        written.

    """

    def __init__(self, *, mode: str, algorithm: str, seed: int, generations: int,
                 particles: int, bounds: Mapping[str, GainBounds],
                 output_dir: str | Path | None) -> None:
        self._header = {'mode': mode, 'algorithm': algorithm, 'seed': int(seed),
                        'generations': int(generations), 'particles': int(particles),
                        'bounds': bounds_to_dict(bounds)}
        self._evaluations: list[Evaluation] = []
        self._history: list[dict[str, Any]] = []
        self._initial: Evaluation | None = None
        self._best: Evaluation | None = None
        self._output_dir = Path(output_dir) if output_dir is not None else None
        self._jsonl: TextIO | None = None
        if self._output_dir is not None:
            found = [name for name in RUN_FILES if (self._output_dir / name).exists()]
            if found:
                raise FileExistsError(
                    f'{self._output_dir} holds a run already ({", ".join(found)}); a new run '
                    f'needs a new or empty directory (or resume that run)')
            self._output_dir.mkdir(parents=True, exist_ok=True)
            # Exclusive creation: a run that appeared meanwhile is not truncated either.
            self._jsonl = open(self._output_dir / 'evaluations.jsonl', 'x', encoding='utf-8')

    @property
    def header(self) -> dict[str, Any]:
        """Mode, algorithm, seed, generations, particles and bounds of the run."""
        return dict(self._header)

    def to_dict(self) -> dict[str, Any]:
        """Return the log's state as strict JSON (for a checkpoint)."""
        return {'header': self._header,
                'evaluations': [e.to_dict() for e in self._evaluations],
                'history': list(self._history)}

    @classmethod
    def restore(cls, state: Mapping[str, Any], output_dir: str | Path | None) -> RunLog:
        """
        Continue a run from :meth:`to_dict` output.

        ``evaluations.jsonl`` is rewritten (atomically) to hold exactly the restored
        evaluations, so lines written after the checkpoint (by a run that was then killed) are
        dropped: they are evaluated again.
        """
        header = state['header']
        bounds = {axis: GainBounds(**{gain: tuple(pair) for gain, pair in values.items()})
                  for axis, values in header['bounds'].items()}
        log = cls.__new__(cls)
        log._header = {**header, 'bounds': bounds_to_dict(bounds)}
        log._evaluations, log._history = [], [dict(h) for h in state['history']]
        log._initial = log._best = None
        log._output_dir = Path(output_dir) if output_dir is not None else None
        log._jsonl = None
        for data in state['evaluations']:
            log._track(Evaluation.from_dict(data))
        if log._output_dir is not None:
            path = log._output_dir / 'evaluations.jsonl'
            _write_atomically(path, ''.join(json.dumps(e.to_dict(), allow_nan=False) + '\n'
                                            for e in log._evaluations))
            log._jsonl = open(path, 'a', encoding='utf-8')
        return log

    def evaluations_of(self, generation: int) -> list[Evaluation]:
        """Return the evaluations recorded for ``generation``, in order."""
        return [e for e in self._evaluations if e.generation == generation]

    @property
    def output_dir(self) -> Path | None:
        """The output directory, or None."""
        return self._output_dir

    @property
    def evaluations(self) -> int:
        """Evaluations recorded so far (including the initial one)."""
        return len(self._evaluations)

    @property
    def circles_run(self) -> int:
        """Evaluations that ran on the table (every one but the ``unsafe`` ones)."""
        return sum(1 for e in self._evaluations if e.status != 'unsafe')

    @property
    def initial(self) -> Evaluation | None:
        """The evaluation of the initial gains (generation 0), if recorded."""
        return self._initial

    @property
    def best(self) -> Evaluation | None:
        """The best feasible evaluation so far (strictly smaller fitness wins), or None."""
        return self._best

    def best_by_generation(self) -> list[float]:
        """
        Return the run's best fitness after each generation recorded so far [mm].

        Element ``g`` is the best feasible fitness of generations 0 .. g (0: the initial
        gains); inf while none is feasible. The history a
        :class:`~ipso_tuner.stopping.StallRule` reads.
        """
        last = max((e.generation for e in self._evaluations), default=-1)
        per_generation = [math.inf] * (last + 1)
        for evaluation in self._evaluations:
            if evaluation.ok and evaluation.fitness_mm < per_generation[evaluation.generation]:
                per_generation[evaluation.generation] = evaluation.fitness_mm
        return list(itertools.accumulate(per_generation, min))

    def add(self, evaluation: Evaluation) -> None:
        """Record one evaluation: append its line to ``evaluations.jsonl`` and flush."""
        self._track(evaluation)
        if self._jsonl is not None:
            self._jsonl.write(json.dumps(evaluation.to_dict(), allow_nan=False) + '\n')
            self._jsonl.flush()

    def _track(self, evaluation: Evaluation) -> None:
        self._evaluations.append(evaluation)
        if evaluation.generation == 0:
            self._initial = evaluation
        if evaluation.ok and (self._best is None
                              or evaluation.fitness_mm < self._best.fitness_mm):
            self._best = evaluation

    def add_generation(self, record: GenerationRecord) -> dict[str, Any]:
        """
        Record the optimizer's summary of a generation whose evaluations were added.

        Returns
        -------
        dict
            The ``history`` entry of ``result.json`` for this generation.

        """
        evaluations = self.evaluations_of(record.generation)
        entry = {'generation': record.generation, 'w': record.w, 'c1': record.c1,
                 'c2': record.c2, 'vmax_scale': record.vmax_scale,
                 'best_fitness_mm': _json_number(record.best_fitness),
                 'particles': [{'gains': e.gains, 'fitness_mm': _json_number(e.fitness_mm),
                                'status': e.status} for e in evaluations]}
        self._history.append(entry)
        return entry

    def result(self, *, wall_time_s: float, simulated_time_s: float, outcome: str = 'succeeded',
               message: str = '', final: Mapping[str, Any] | None = None,
               resumed: int = 0) -> dict[str, Any]:
        """
        Return the ``result.json`` document (strict JSON).

        Parameters
        ----------
        wall_time_s : float
            Wall-clock duration of the run [s].
        simulated_time_s : float
            Simulated motion time of the run [s].
        outcome : str
            ``'succeeded'``, ``'canceled'`` or ``'aborted'``.
        message : str
            Human-readable summary.
        final : mapping, optional
            The gains left on the axes: ``{'source': 'best' | 'initial' | ..., 'gains': Gains}``
            (written as ``final``; omitted when None).
        resumed : int
            How many times the run was resumed from a checkpoint.

        """
        def summary(evaluation: Evaluation | None) -> dict[str, Any] | None:
            if evaluation is None:
                return None
            return {'gains': evaluation.gains, 'fitness_mm': _json_number(evaluation.fitness_mm),
                    'evaluation': evaluation.evaluation,
                    **({'predicted_margins': evaluation.to_dict()['predicted_margins']}
                       if evaluation.predicted_margins is not None else {})}
        return {**self._header, 'evaluations': self.evaluations,
                'initial': summary(self._initial), 'best': summary(self._best),
                'history': list(self._history), 'wall_time_s': float(wall_time_s),
                'simulated_time_s': _json_number(simulated_time_s), 'outcome': outcome,
                'message': message, 'resumed': int(resumed),
                **({'final': dict(final)} if final is not None else {})}

    def write_result(self, document: Mapping[str, Any]) -> Path | None:
        """
        Write ``document`` (:meth:`result`'s, perhaps extended) as ``result.json`` atomically.

        Returns the path, or None without an output directory.
        """
        if self._output_dir is None:
            return None
        path = self._output_dir / RESULT_NAME
        write_json(path, document)
        return path

    def close(self) -> None:
        """Close ``evaluations.jsonl``."""
        if self._jsonl is not None:
            self._jsonl.close()
            self._jsonl = None
