"""
The one tuning driver: every tuning, on the twin or through the graph, is a :class:`TuningRun`.

A run goes ask -> screen -> evaluate -> record -> checkpoint -> tell, generation after
generation (until the budget is spent, or the session's stall rule,
:class:`~ipso_tuner.stopping.StallRule`, says the run has stalled), then sets its final
gains and writes ``result.json`` (no ROS import). It drives a
:class:`ipso_tuner.session.TuningSession` (the optimizer, the run log and the checkpoint) over
an objective that follows :class:`TuningObjective`:

- the twin (``xy_tune.twin.TwinTuningObjective``) evaluates a whole generation in
  one batched simulation and has no axes to leave gains on;
- the graph (``ipso_tuner.graph_objective.GraphTuningObjective``) evaluates one candidate at a
  time over the axes' parameter services and the evaluator's ``EvaluateWindow`` action.

The driver alone builds the :class:`~ipso_tuner.run_log.Evaluation` records (through
:meth:`TuningSession.record_outcome`), builds the margin screen (:func:`build_screen`,
:func:`check_start`),
chooses the final gains and writes the result. What differs between the two lives in the
objective (how a candidate is measured, where the gains go) and in :class:`RunPolicy` (how
often to checkpoint, what a stop is called, what a caller adds to the record).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from ipso_tuner.margin_screen import MarginLimits, MarginScreen, margins_to_dict
from ipso_tuner.stopping import StallRule
from ipso_tuner.run_log import Evaluation, Outcome, RunLog
from ipso_tuner.session import TuningSession
from ipso_tuner.swarm import GenerationRecord
from servo_model.loop_margins import PlantResponse
from xy_tune_common.gains import Gains, gains_to_dict, gains_to_vector
from xy_tune_common.names import AXES

T = TypeVar('T')


class RunAborted(Exception):
    """A tuning cannot go on (the graph is missing, the bounds are inadmissible, ...)."""


class RunCanceled(Exception):
    """A stop was requested while the tuning waited (a goal's cancel); it stops there."""


@dataclasses.dataclass(frozen=True)
class AxisMeasurement:
    """
    One axis's measured plant, for the margin screen.

    Attributes
    ----------
    plant : PlantResponse
        The plant on the measurement's coherent band.
    computation_delay : bool
        Whether the drive delays its output by one cycle.
    samples : int
        The measurement's machine motion [command samples].

    """

    plant: PlantResponse
    computation_delay: bool
    samples: int


class TuningObjective(Protocol):
    """What the driver needs of a place where candidates are evaluated."""

    batch_size: int | None
    """Candidates per :meth:`evaluate` call; None: a whole generation at once."""

    @property
    def simulated_samples(self) -> int:
        """Machine motion of this session's evaluations so far [command samples]."""

    @property
    def sample_period(self) -> float:
        """Command sample period Ts [s] (NaN while unknown)."""

    async def start_gains(self, resumed: Gains | None) -> Gains:
        """Return the gains the run starts from (a resumed run: set ``resumed`` again)."""

    async def measure_axes(self, seed: int) -> dict[str, AxisMeasurement]:
        """Measure both axes' plants, each test signal seeded from ``seed`` and the axis."""

    async def evaluate(self, candidates: NDArray[np.float64]) -> list[Outcome]:
        """Evaluate candidates, shape (B, 6) [1/s, V*s/mm, V/mm per axis]."""

    async def after_fault(self, safe_gains: Gains) -> None:
        """Bring the axes back after an evaluation that was not ok (the safe gains first)."""

    async def leave(self, gains: Gains, interrupted: bool) -> str:
        """Leave ``gains`` on the axes; return why not ('' when set, or nothing to set)."""


async def build_screen(objective: TuningObjective, limits: MarginLimits,
                       seed: int) -> tuple[MarginScreen, int]:
    """
    Measure both axes and return the margin screen of their plants.

    Returns
    -------
    (MarginScreen, int)
        The screen and the machine motion of both measurements [command samples].

    """
    measured = await objective.measure_axes(seed)
    screen = MarginScreen({axis: measured[axis].plant for axis in AXES},
                          {axis: measured[axis].computation_delay for axis in AXES}, limits)
    return screen, sum(measured[axis].samples for axis in AXES)


def check_start(screen: MarginScreen, start: Gains) -> None:
    """
    Refuse to start from gains the screen predicts below the limits.

    Raises
    ------
    RunAborted
        With the reason (which margins of which loop fall short).

    """
    refusal = screen.start_refusal(gains_to_vector(start))
    if refusal:
        raise RunAborted(refusal)


def run_to_end(coroutine: Coroutine[Any, Any, T]) -> T:
    """
    Run a coroutine that never suspends (a run over the twin) to its value, without a loop.

    What it raises (a Ctrl-C among them) comes through as it is.

    Raises
    ------
    RuntimeError
        When the coroutine suspends: its objective waits on something, so it needs an event
        loop (the graph's runs on the tuner node's executor).

    """
    try:
        coroutine.send(None)
    except StopIteration as done:
        return done.value
    coroutine.close()
    raise RuntimeError('the tuning suspended: its objective is not synchronous')


def _never() -> bool:
    return False


async def _nothing(*_: Any) -> None:
    return None


@dataclasses.dataclass
class RunPolicy:
    """
    How a caller wants its run driven: checkpoints, stops, reports and the record's extras.

    Attributes
    ----------
    checkpoint_interval_s : float
        0: a checkpoint after every evaluation (through the graph: each costs a circle of
        machine time and is never run twice); > 0: after a generation, at most this often,
        and after the last one and at a stop [s].
    restore_on_cancel : {'initial', 'best'}
        The gains a canceled or aborted run leaves on the axes.
    stop : callable
        True once the run must stop; looked at before every evaluation.
    cancel_reason : str
        What a stop is called in the record (a node being shut down says so).
    on_evaluation : callable
        Awaited with each evaluation once it is recorded (publish, watch the data).
    on_generation : callable
        Awaited with each told generation once checkpointed (log, progress), and with None
        after the initial gains' evaluation; what it raises ends the run there.
    ending_message : callable, optional
        ``(outcome, reason, summary) -> message`` of the record; default: the reason (if
        any), a colon and the summary of evaluations, fitness and final gains.
    annotate : callable
        Adds the caller's fields to the ``result.json`` document before it is written.
    raise_errors : bool
        Re-raise an unexpected error after the record is written (the twin: a traceback),
        instead of ending the run aborted with its message (a node must go on).

    """

    checkpoint_interval_s: float = 0.0
    restore_on_cancel: str = 'initial'
    stop: Callable[[], bool] = _never
    cancel_reason: str = 'canceled'
    on_evaluation: Callable[[Evaluation], Awaitable[None]] = _nothing
    on_generation: Callable[[GenerationRecord | None], Awaitable[None]] = _nothing
    ending_message: Callable[[str, str, str], str] | None = None
    annotate: Callable[[dict[str, Any]], None] = lambda document: None
    raise_errors: bool = False


@dataclasses.dataclass(frozen=True)
class RunEnd:
    """
    How a run ended.

    Attributes
    ----------
    outcome : {'succeeded', 'canceled', 'aborted'}
    message : str
        What happened and which gains were left.
    final : dict or None
        ``{'source': 'best' | 'initial' | 'unchanged' | 'unknown', 'gains': Gains}`` (None
        where the objective has no axes to leave gains on).
    result : dict
        The ``result.json`` document as written.

    """

    outcome: str
    message: str
    final: dict[str, Any] | None
    result: dict[str, Any]


def fitness_text(fitness_mm: float) -> str:
    """Return a fitness for people: ``'0.335 um'`` (``'n/a'`` when NaN)."""
    return f'{fitness_mm * 1e3:.4g} um' if math.isfinite(fitness_mm) else 'n/a'


class TuningRun:
    """
    One tuning: :meth:`run` drives ``session`` over ``objective`` to its record.

    Parameters
    ----------
    session : TuningSession
        A new or resumed session; its state keeps ``initial_gains``, ``safe_gains`` and
        ``margin_limits`` in the checkpoint.
    objective : TuningObjective
        Where candidates are evaluated.
    policy : RunPolicy
        The caller's choices.
    screen : MarginScreen, optional
        A screen built already (:func:`build_screen`); otherwise one is built at the start
        when the session's margin limits are set.
    leaves_gains : bool
        Whether the run ends by setting final gains on axes (``final`` in the record).

    """

    def __init__(self, session: TuningSession, objective: TuningObjective,
                 policy: RunPolicy | None = None, *, screen: MarginScreen | None = None,
                 leaves_gains: bool = True) -> None:
        self.session = session
        self.objective = objective
        self.policy = policy or RunPolicy()
        self.screen = screen
        self.leaves_gains = leaves_gains
        # A run of an older version has no limits in its checkpoint: unconstrained.
        self.limits = MarginLimits(**session.state.get('margin_limits') or {})
        # Likewise without a stall rule: the fixed budget.
        self.stall = StallRule(**session.state.get('stall_rule') or {})
        self._simulated_before = session.simulated_samples
        self._last_checkpoint = -math.inf
        # Stopped inside a wait: the axes may hold an untested candidate or a trip.
        self._interrupted = False

    @property
    def log(self) -> RunLog:
        """The session's run log."""
        return self.session.log

    @property
    def initial_gains(self) -> Gains | None:
        """The gains the axes had before the run (kept in the checkpoint)."""
        return self.session.state.get('initial_gains')

    @property
    def safe_gains(self) -> Gains | None:
        """The last gains evaluated without a fault (kept in the checkpoint)."""
        return self.session.state.get('safe_gains')

    async def run(self) -> RunEnd:
        """Run the tuning to its end; return how it ended (the record is written)."""
        outcome, reason, error = 'aborted', '', None
        try:
            await self._prepare()
            while not self.session.done:
                if not await self._generation():
                    outcome, reason = 'canceled', self.policy.cancel_reason
                    break
                if self.stall.active and self.stall.stalled(self.log.best_by_generation()):
                    generation = self.session.solver.generation
                    self.session.state['stopped_stalled_after'] = generation
                    outcome, reason = 'succeeded', (
                        f'stopped after generation {generation} of '
                        f'{self.session.solver.generations}: {self.stall.describe()}')
                    break
            else:
                outcome = 'succeeded'
        except RunCanceled:
            outcome, reason, self._interrupted = 'canceled', self.policy.cancel_reason, True
        except RunAborted as aborted:
            reason = str(aborted)
        except KeyboardInterrupt as interrupt:
            outcome, reason, error = 'canceled', self.policy.cancel_reason, interrupt
        except Exception as failure:  # noqa: B902 - any failure must still leave safe gains
            reason, error = f'{type(failure).__name__}: {failure}', failure
        try:
            end = await self._finish(outcome, reason)
        finally:
            self.session.close()
        if isinstance(error, KeyboardInterrupt) or (error and self.policy.raise_errors):
            raise error
        return end

    async def _prepare(self) -> None:
        if self.session.resumed and self.safe_gains is not None:
            await self.objective.start_gains(self.safe_gains)
        elif self.initial_gains is None:
            start = await self.objective.start_gains(None)
            self.session.state.update(initial_gains=start, safe_gains=start)
        if self.screen is None and self.limits.active:
            self.screen, samples = await build_screen(self.objective, self.limits,
                                                      self.session.log.header['seed'])
            # The machine time of the measurements (the windows count from the first one on).
            self._simulated_before += samples
            check_start(self.screen, self.safe_gains)
        if self.session.log.initial is None:
            await self._evaluate_chunk(0, [(0, gains_to_vector(self.initial_gains))])
            await self._after_generation(None)

    async def _generation(self) -> bool:
        """Evaluate and tell the generation in progress; False when a stop came first."""
        pending = [(particle, candidate) for _, particle, candidate in self.session.pending()]
        generation = self.session.solver.generation + 1
        size = self.objective.batch_size or len(pending)
        for start in range(0, len(pending), size):
            if self.policy.stop():
                return False
            await self._evaluate_chunk(generation, pending[start:start + size])
        record = self.session.tell()
        await self._after_generation(record)
        return True

    async def _evaluate_chunk(self, generation: int,
                              chunk: list[tuple[int, NDArray[np.float64]]]) -> None:
        """Screen a chunk, evaluate its safe rows in one call, record every row in order."""
        rows = np.array([candidate for _, candidate in chunk], dtype=np.float64)
        screened = self.screen.screen(rows) if self.screen is not None else None
        safe = [row for row in range(len(chunk)) if screened is None or screened.safe[row]]
        outcomes = await self.objective.evaluate(rows[safe]) if safe else []
        self._count_motion()
        for row, (particle, _) in enumerate(chunk):
            predicted = None if screened is None else margins_to_dict(screened.margins[row])
            if row in safe:
                outcome = outcomes[safe.index(row)]
            else:
                outcome = Outcome('unsafe', reason=f'predicted margins below the limits: '
                                                   f'{screened.reasons[row]}')
            evaluation = self.session.record_outcome(generation, particle,
                                                     gains_to_dict(rows[row]), outcome,
                                                     predicted)
            await self._after_evaluation(evaluation)

    def _count_motion(self) -> None:
        self.session.simulated_samples = (self._simulated_before
                                          + self.objective.simulated_samples)

    async def _after_evaluation(self, evaluation: Evaluation) -> None:
        if evaluation.ok:
            self.session.state['safe_gains'] = evaluation.gains
        if self.policy.checkpoint_interval_s == 0.0:
            self.session.checkpoint()
        await self.policy.on_evaluation(evaluation)
        if evaluation.status in ('infeasible', 'failed'):
            await self.objective.after_fault(self.safe_gains)

    async def _after_generation(self, record: GenerationRecord | None) -> None:
        # An interval of 0 writes after every generation too (the time since is never < 0).
        written = self.session.done or \
            time.monotonic() - self._last_checkpoint >= self.policy.checkpoint_interval_s
        if written:
            self.session.checkpoint()
            self._last_checkpoint = time.monotonic()
        try:
            await self.policy.on_generation(record)
        except BaseException:
            # A stop there (a signal, Ctrl-C) ends the run between two generations: every
            # generation told so far is kept.
            if not written:
                self.session.checkpoint()
            raise

    def final_gains(self, outcome: str) -> tuple[Gains | None, str, str]:
        """Return the gains to leave on the axes, what they are and the words saying so."""
        best = self.log.best
        if self.initial_gains is None:
            return None, 'unchanged', 'the gains were not changed'
        if outcome == 'succeeded':
            if best is None:
                return self.initial_gains, 'initial', \
                    'no feasible evaluation; the initial gains restored'
            if best.generation == 0:
                return best.gains, 'initial', 'no candidate beat the initial gains; they are kept'
            return best.gains, 'best', 'the best gains applied'
        if self.policy.restore_on_cancel == 'best' and best is not None:
            return best.gains, 'best' if best.generation else 'initial', \
                'the best gains so far applied'
        return self.initial_gains, 'initial', 'the initial gains restored'

    async def _finish(self, outcome: str, reason: str) -> RunEnd:
        """Leave the chosen gains on the axes and write result.json: the run's ending."""
        self._count_motion()  # a start refused after the measurements counts them too
        final = None
        what = ''
        if self.leaves_gains:
            gains, source, what = self.final_gains(outcome)
            if gains is not None:
                # Not stoppable by the cancel: this is what a cancel must end with.
                refusal = await self.objective.leave(gains, self._interrupted)
                if refusal:
                    what, source, outcome = f'setting the final gains failed: {refusal}', \
                        'unknown', 'aborted'
            final = {'source': source, 'gains': gains}
        best, initial = self.log.best, self.log.initial
        summary = (f'{self.log.evaluations} evaluations; initial fitness '
                   f'{fitness_text(initial.fitness_mm if initial else math.nan)}, best '
                   f'{fitness_text(best.fitness_mm if best else math.nan)}'
                   + (f'; {what}' if what else ''))
        if self.policy.ending_message is not None:
            message = self.policy.ending_message(outcome, reason, summary)
        else:
            message = f'{reason}: {summary}' if reason else summary
        # No window evaluated (NaN sample period): result.json says null.
        document = self.session.result(sample_period=self.objective.sample_period,
                                       outcome=outcome, message=message, final=final)
        self.policy.annotate(document)
        try:
            self.session.log.write_result(document)
        except OSError as error:
            if self.policy.raise_errors:
                raise
            # The goal must still end, and say where the record is missing.
            message = f'{message}; result.json could not be written: {error}'
        return RunEnd(outcome, message, final, document)
