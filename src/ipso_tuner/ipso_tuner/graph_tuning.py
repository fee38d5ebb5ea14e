"""
One tuning through the live graph, from the preparation to the gains left on the axes.

:class:`GraphTuning` runs a :class:`ipso_tuner.session.TuningSession` (the one ask / record /
tell loop with run log, checkpoint and resume) over a
:class:`ipso_tuner.graph_objective.GraphObjective`:

1. Wait for the graph, read the axes' gain ranges and check the run's bounds against them;
   read the axes' gains (a resumed run sets its last safe gains instead). With margin limits
   (``min_gain_margin_db``, ``min_phase_margin_deg``; a resumed run's are its checkpoint's)
   hold the trajectory, measure both axes' frequency responses through their
   ``~/measure_frequency_response`` actions (the twin's measurement,
   :data:`servo_axis_sim.frequency_response.TUNING_MEASUREMENT`), continue the path and
   build the :class:`ipso_tuner.margin_screen.MarginScreen`; gains below the limits are
   refused. Evaluate the initial gains (generation 0; the evaluator places no window before
   circle period 1, so nothing waits for the table to be on the circle).
2. Every generation: each candidate is screened by its predicted margins (an unsafe one is
   recorded and never set), then set and measured (``measure_reliably``), recorded,
   checkpointed and reported (``on_evaluation``); after an evaluation that is not ok the last
   safe gains are restored and the axes' trips reset. Then the generation is told.
3. At the end the best gains (success) or those of ``restore_on_cancel`` (cancel, abort) are
   set and ``result.json`` is written, in every case.

The tuner node (``ipso_tuner_node``) maps a ``Tune`` goal onto :func:`start_tuning` and
:meth:`GraphTuning.run`, and publishes what ``on_evaluation`` reports. Every wait is a coroutine
on the node's executor, stopped by ``stop()`` (the goal's cancel).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from interfaces_msgs.msg import ContourResult
from rclpy.impl.rcutils_logger import RcutilsLogger

from ipso_tuner.graph_objective import GraphObjective, TuningAborted, TuningCanceled
from ipso_tuner.margin_screen import (MarginLimits, MarginScreen, margins_to_dict,
                                      measurement_seed)
from ipso_tuner.measurement_result import plant_from_result
from ipso_tuner.outputs import default_run_dir
from ipso_tuner.run_log import Evaluation, RunLog, read_checkpoint
from ipso_tuner.session import TuningSession
from ipso_tuner.swarm import GenerationRecord, SwarmOptimizer, SwarmOptions
from ipso_tuner.tuner_config import TunerSettings
from servo_axis_sim.frequency_response import TUNING_MEASUREMENT, coherent_band
from xy_tune_common.gains import GainBounds, Gains, bounds_reason, gains_to_dict, \
    gains_to_vector
from xy_tune_common.names import AXES


def _stamp_seconds(message: ContourResult) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


def start_tuning(settings: TunerSettings, bounds: dict[str, GainBounds], options: SwarmOptions,
                 objective: GraphObjective, logger: RcutilsLogger, stop: Callable[[], bool],
                 on_evaluation: Callable[[GraphTuning, Evaluation], None]) -> GraphTuning:
    """
    Begin a tuning: a new run, or with ``settings.resume`` the run of the output directory.

    Parameters
    ----------
    settings : TunerSettings
        The node's settings with the goal's algorithm, N, L and seed (a resumed run's replace
        them).
    bounds : dict of str to GainBounds
        The search box (a resumed run's is its checkpoint's).
    options : SwarmOptions
        The optimizer's constants.
    objective : GraphObjective
        How a candidate is evaluated through the graph.
    logger : RcutilsLogger
        The node's logger.
    stop : callable
        True once the run must stop (the goal's cancel was requested).
    on_evaluation : callable
        Called with the tuning and each evaluation once it is recorded.

    Raises
    ------
    OSError, ValueError
        When the output directory or its checkpoint cannot be used.

    """
    # Absolute: the log and the diagnostics name a directory a user can open from anywhere.
    output_dir = Path(settings.output_dir or default_run_dir()).resolve()
    checkpoint = read_checkpoint(output_dir) if settings.resume else None
    if checkpoint is None:
        session = TuningSession.new(
            mode='online', algorithm=settings.algorithm, seed=settings.seed,
            generations=settings.generations, particles=settings.particles, bounds=bounds,
            options=options, output_dir=output_dir,
            state={'initial_gains': None, 'safe_gains': None,
                   'margin_limits': MarginLimits(
                       settings.min_gain_margin_db, settings.min_phase_margin_deg,
                       settings.margin_guard_db, settings.margin_guard_deg).to_dict()})
        return GraphTuning(settings, session, objective, logger, stop, on_evaluation)
    session = TuningSession.resume(checkpoint, output_dir)
    header = session.log.header
    settings = dataclasses.replace(settings, algorithm=header['algorithm'],
                                   generations=header['generations'],
                                   particles=header['particles'], seed=header['seed'])
    logger.info(
        f'resuming the run in {output_dir} at generation {session.solver.generation + 1} '
        f'of {session.solver.generations}: {session.log.evaluations} evaluations recorded, '
        f'optimizer state restored; the goal\'s algorithm, N, L and seed are replaced by '
        f'the run\'s')
    return GraphTuning(settings, session, objective, logger, stop, on_evaluation)


LOST_SAMPLES_REASON = 'samples missing'
"""How the evaluator's reason for a window with lost samples begins."""


def _um(fitness_mm: float) -> str:
    """Return a fitness for people: ``'0.335 um'`` (``'n/a'`` when NaN)."""
    return f'{fitness_mm * 1e3:.4g} um' if math.isfinite(fitness_mm) else 'n/a'


class GraphTuning:
    """
    One tuning through the graph (see the module docstring); :meth:`run` runs it.

    Parameters are those of :func:`start_tuning`, which builds it, with the session in place of
    the bounds and options.
    """

    def __init__(self, settings: TunerSettings, session: TuningSession,
                 objective: GraphObjective, logger: RcutilsLogger, stop: Callable[[], bool],
                 on_evaluation: Callable[[GraphTuning, Evaluation], None]) -> None:
        self.settings = settings
        self.session = session
        self._objective = objective
        self._logger = logger
        self._stop = stop
        self._on_evaluation = on_evaluation
        self._first_result: ContourResult | None = None
        # The simulated motion the earlier sessions of a resumed run had.
        self._simulated_before = session.simulated_samples
        # A cancel stopped the run inside a wait (of an evaluation, a recovery, the
        # preparation): the axes may hold an untested candidate or a trip, so the trips are
        # reset after the final gains are set.
        self._interrupted = False
        self.cancel_reason = 'canceled'
        """What a stop of the run is called in its record (a node being shut down says so)."""
        self._lossy_windows = 0  # windows in a row that lost samples
        # A run of an older version has no limits in its checkpoint: unconstrained.
        self.limits = MarginLimits(**session.state.get('margin_limits', {}))
        self.screen: MarginScreen | None = None
        self._measured_sample_period = math.nan

    @property
    def solver(self) -> SwarmOptimizer:
        """The session's optimizer."""
        return self.session.solver

    @property
    def log(self) -> RunLog:
        """The session's run log."""
        return self.session.log

    @property
    def total(self) -> int:
        """Evaluations of the whole run."""
        return self.session.total

    @property
    def initial_gains(self) -> Gains | None:
        """The gains the axes had before the run (kept in the checkpoint)."""
        return self.session.state.get('initial_gains')

    @property
    def safe_gains(self) -> Gains | None:
        """The last gains evaluated without a fault (kept in the checkpoint)."""
        return self.session.state.get('safe_gains')

    def _note_result(self, result: ContourResult) -> None:
        """
        Count the simulated motion up to ``result``'s window.

        The motion of this session runs from the first evaluated window's start to the last
        one's end; the earlier sessions' is the checkpoint's.
        """
        self._first_result = self._first_result or result
        self.session.simulated_samples = self._simulated_before + int(
            result.last_seq + 1 - self._first_result.first_seq)

    def _sample_period(self) -> float:
        """Return the command sample period from a result's stamp [s] (NaN before any)."""
        first = self._first_result
        if first is None or first.last_seq == 0:
            # Before any window, a measurement's duration gives it (a run refused after it).
            return self._measured_sample_period
        # A result's stamp is the simulated time of its last sample, last_seq * Ts.
        return _stamp_seconds(first) / first.last_seq

    async def run(self) -> tuple[str, str, dict[str, Any]]:
        """
        Run the tuning to its end and leave the chosen gains on the axes.

        Returns
        -------
        (str, str, dict)
            The outcome (``'succeeded'``, ``'canceled'`` or ``'aborted'``), the message
            saying what happened and which gains were left, and ``final`` of ``result.json``
            (``source``, ``gains``).

        """
        outcome, message = 'aborted', ''
        try:
            await self._prepare()
            while not self.solver.done:
                if not await self._run_generation():
                    outcome, message = 'canceled', self.cancel_reason
                    break
            else:
                outcome = 'succeeded'
        except TuningCanceled:
            outcome, message = 'canceled', self.cancel_reason
            self._interrupted = True
        except TuningAborted as error:
            message = str(error)
        except Exception as error:  # noqa: B902 - any failure must still restore the axes
            message = f'{type(error).__name__}: {error}'
            self._logger.error(f'tuning aborted: {message}')
        try:
            return await self._finish(outcome, message)
        finally:
            self.log.close()

    async def _prepare(self) -> None:
        timeout, stop, objective = self.settings.service_timeout, self._stop, self._objective
        startup = self.settings.startup_timeout
        if not await objective.wait_until(objective.graph_ready, startup, stop):
            nodes = ', '.join(objective.axis_nodes.values())
            raise TuningAborted(f'the axis nodes {nodes} and {objective.evaluator_action} are '
                                f'not all available after {startup} s')
        await objective.read_axis_limits(timeout, stop)
        # The run's own bounds (a resumed run's are its checkpoint's), not the live parameters.
        reasons = [bounds_reason(f'bounds.{axis}.{gain}', pair,
                                 objective.axis_limits[axis][gain])
                   for axis, axis_bounds in self.log.header['bounds'].items()
                   for gain, pair in axis_bounds.items()]
        reasons = [reason for reason in reasons if reason]
        if reasons:
            raise TuningAborted('; '.join(reasons))
        if self.session.resumed:
            # Whatever the killed run left on the axes (perhaps an untested candidate) goes.
            refusal = await objective.set_gains_reliably(self.safe_gains, self.settings, stop)
            if refusal:
                raise TuningAborted(f'setting the last safe gains of the resumed run failed: '
                                    f'{refusal}')
        else:
            initial = await objective.read_gains(timeout, stop)
            self.session.state.update(initial_gains=initial, safe_gains=initial)
        if self.limits.active:
            await self._measure_axes()
        self._logger.info(
            f'tuning {self.settings.algorithm}: {self.settings.generations} generations x '
            f'{self.settings.particles} particles, seed {self.settings.seed}, output '
            f'{self.log.output_dir}')
        if self.log.initial is None:
            await self._evaluate(self.initial_gains, generation=0, particle=0)

    async def _measure_axes(self) -> None:
        """Measure both axes at the trajectory's hold and build the margin screen."""
        objective, stop = self._objective, self._stop
        plants, delays, samples = {}, {}, 0
        released = False
        try:
            await objective.hold_path(True, self.settings.service_timeout, stop)
            for axis in AXES:
                self._logger.info(f'measuring the {axis} axis\'s frequency response for '
                                  f'the margin limits {self.limits.to_dict()}')
                drive = await objective.read_axis_parameters(
                    axis, ['computation_delay', 'torque_limit', 'torque_constant'],
                    self.settings.service_timeout, stop)
                result = await objective.measure_axis(
                    axis, TUNING_MEASUREMENT,
                    TUNING_MEASUREMENT.amplitude(drive['torque_limit'], drive['torque_constant']),
                    measurement_seed(self.settings.seed, axis),
                    self.settings.measurement_timeout,
                    stop)
                plants[axis] = coherent_band(*plant_from_result(result))
                delays[axis] = bool(drive['computation_delay'])
                samples += result.command_samples
                self._measured_sample_period = (len(result.drive_output) * result.drive_period
                                                / result.command_samples)
        finally:
            # Not stoppable by the cancel: the path must go on in every case (also after a
            # hold request that timed out but reached the trajectory). A failure here must
            # not hide why the measurement ended, so it is logged, not raised.
            try:
                await objective.hold_path(False, self.settings.service_timeout)
                released = True
            except TuningAborted as failure:
                self._logger.error(f'continuing the path failed: {failure}')
        if not released:
            raise TuningAborted(f'the path could not be continued after the measurement '
                                f'({objective.trajectory_node} hold)')
        # The machine time of the measurements (the windows count from the first one on).
        self._simulated_before += samples
        self.session.simulated_samples = self._simulated_before
        self.screen = MarginScreen(plants, delays, self.limits)
        refusal = self.screen.start_refusal(gains_to_vector(self.safe_gains))
        if refusal:
            raise TuningAborted(refusal)

    async def _run_generation(self) -> bool:
        """Evaluate one generation and tell it; False when the goal was canceled."""
        # A resumed run has the evaluations of the generation in progress already.
        for generation, particle, candidate in self.session.pending():
            if self._stop():
                return False
            await self._evaluate(gains_to_dict(candidate), generation, particle)
        record = self.session.tell()
        self.session.checkpoint()
        self._log_generation(record)
        return True

    def _log_generation(self, record: GenerationRecord) -> None:
        feasible = np.isfinite(record.fitness)
        generation_best = _um(np.min(record.fitness[feasible])) if feasible.any() else '-'
        self._logger.info(
            f'generation {record.generation}/{self.solver.generations}: swarm best '
            f'{_um(record.best_fitness)}, this generation\'s best {generation_best}, '
            f'{int(feasible.sum())}/{feasible.size} feasible, w={record.w:.4f} '
            f'c1={record.c1:.4f} c2={record.c2:.4f} vmax_scale={record.vmax_scale:.4f}')

    async def _evaluate(self, gains: Gains, generation: int, particle: int) -> Evaluation:
        predicted = None
        if self.screen is not None:
            screened = self.screen.screen(gains_to_vector(gains)[None])
            predicted = margins_to_dict(screened.margins[0])
            if not screened.safe[0]:
                return self._record_unsafe(gains, generation, particle, predicted,
                                           screened.reasons[0])
        status, reason, window_id, result = await self._objective.measure_reliably(
            gains, self.settings, self._stop)
        if result is not None:
            self._note_result(result)
        fitness = math.nan
        if status == 'ok':
            fitness = result.fitness if self.settings.objective == 'feedback' \
                else result.table_fitness
            if not math.isfinite(fitness):
                status, reason = 'infeasible', (f'no {self.settings.objective} fitness in the '
                                                f'window (the axes report no table position)')
        evaluation = Evaluation(
            evaluation=self.log.evaluations + 1, generation=generation, particle=particle,
            gains=gains, status=status, fitness_mm=fitness,
            contour_error_max_mm=result.contour_error_max if status == 'ok' else math.nan,
            reason=reason, window_id=window_id, wall_time_s=self.session.wall_time_s,
            predicted_margins=predicted)
        self.log.add(evaluation)
        if evaluation.ok:
            self.session.state['safe_gains'] = gains
        self.session.checkpoint()
        self._on_evaluation(self, evaluation)
        self._lossy_windows = self._lossy_windows + 1 \
            if reason.startswith(LOST_SAMPLES_REASON) else 0
        if 0 < self.settings.max_lossy_windows <= self._lossy_windows:
            # The graph does not keep up with a timed stream: every later window would lose
            # samples too, and the run would end "none feasible" after the whole budget.
            raise TuningAborted(
                f'{self._lossy_windows} windows in a row lost samples ({reason}): the graph '
                f'does not keep up with the stream in real time; run it as processes '
                f'(xy_tune online --processes), slower, or with more samples per message')
        if not evaluation.ok:
            self._logger.warning(
                f'evaluation {evaluation.evaluation} (generation {generation}, particle '
                f'{particle}) {status}: {reason}; restoring the last safe gains')
            await self._recover()
        return evaluation

    def _record_unsafe(self, gains: Gains, generation: int, particle: int,
                       predicted: dict[str, Any], reason: str) -> Evaluation:
        """Record a candidate the screen refused: it was never set, the axes are unchanged."""
        evaluation = Evaluation(
            evaluation=self.log.evaluations + 1, generation=generation, particle=particle,
            gains=gains, status='unsafe',
            reason=f'predicted margins below the limits: {reason}',
            wall_time_s=self.session.wall_time_s, predicted_margins=predicted)
        self.log.add(evaluation)
        self.session.checkpoint()
        self._on_evaluation(self, evaluation)
        return evaluation

    async def _recover(self) -> None:
        # Safe gains first: a trip reset with unstable gains would trip again at once.
        refusal = await self._objective.set_gains_reliably(self.safe_gains, self.settings,
                                                           self._stop)
        if refusal:
            self._logger.error(f'restoring the last safe gains failed: {refusal}')
        await self._objective.reset_trips(self.settings.service_timeout, self._stop)

    def _final_gains(self, outcome: str) -> tuple[Gains | None, str, str]:
        """Return the gains to leave on the axes, what they are and the message saying so."""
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
        if self.settings.restore_on_cancel == 'best' and best is not None:
            return best.gains, 'best' if best.generation else 'initial', \
                'the best gains so far applied'
        return self.initial_gains, 'initial', 'the initial gains restored'

    async def _finish(self, outcome: str, message: str) -> tuple[str, str, dict[str, Any]]:
        """Leave the chosen gains on the axes and write result.json; the run's ending."""
        gains, source, what = self._final_gains(outcome)
        if gains is not None:
            # Not stoppable by the cancel: this is what a cancel must end with.
            refusal = await self._objective.set_gains_reliably(gains, self.settings)
            if refusal:
                what = f'setting the final gains failed: {refusal}'
                source = 'unknown'
                outcome = 'aborted'
            elif self._interrupted:
                await self._objective.reset_trips(self.settings.service_timeout)
        best, initial = self.log.best, self.log.initial
        summary = (f'{self.log.evaluations} evaluations; initial fitness '
                   f'{_um(initial.fitness_mm if initial else math.nan)}, best '
                   f'{_um(best.fitness_mm if best else math.nan)}; {what}')
        message = f'{message}: {summary}' if message else summary
        final = {'source': source, 'gains': gains}
        try:
            # No window evaluated (NaN sample period): result.json says null.
            self.session.write_result(sample_period=self._sample_period(), outcome=outcome,
                                      message=message, final=final)
        except OSError as error:
            # The goal must still end, and say where the record is missing.
            message = f'{message}; result.json could not be written: {error}'
        # A cancel is the user's (WARN), an abort a fault (ERROR): the reason is in the log,
        # not only in the goal's result.
        {'succeeded': self._logger.info, 'canceled': self._logger.warning}.get(
            outcome, self._logger.error)(f'tuning {outcome}: {message}')
        return outcome, message, final
