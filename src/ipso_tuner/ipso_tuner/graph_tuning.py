"""
One tuning through the live graph: the graph as the tuning driver's objective.

:func:`start_tuning` makes a :class:`ipso_tuner.tuning_run.TuningRun` (the one driver, with
run log, checkpoint and resume) over a :class:`GraphTuningObjective`, which maps the driver's
steps onto the graph through a :class:`ipso_tuner.graph_objective.GraphObjective`:

1. ``start_gains``: wait for the graph, read the axes' gain ranges and check the run's bounds
   against them; read the axes' gains (a resumed run sets its last safe gains instead).
2. ``measure_axes`` (with margin limits, ``min_gain_margin_db`` / ``min_phase_margin_deg``; a
   resumed run's are its checkpoint's): hold the trajectory, measure both axes through their
   ``~/measure_frequency_response`` actions (the twin's measurement,
   :data:`servo_model.measurement.TUNING_MEASUREMENT`), continue the path.
3. ``evaluate``: one candidate at a time, set and measured (``evaluate_candidate``); the
   initial gains are generation 0 (the evaluator places no window before circle period 1).
   After an evaluation that is not ok, ``after_fault`` restores the last safe gains and resets
   the axes' trips.
4. ``leave``: the final gains (best on success, those of ``restore_on_cancel`` on a cancel or
   an abort) are set, whatever stopped the run; ``result.json`` is written in every case.

The tuner node (``ipso_tuner_node``) maps a ``Tune`` goal onto :func:`start_tuning` and
:meth:`GraphTuning.run`, and publishes each evaluation. Every wait is a coroutine on the
node's executor, stopped by the goal's cancel.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from interfaces_msgs.msg import ContourResult
from numpy.typing import NDArray
from rclpy.impl.rcutils_logger import RcutilsLogger

from ipso_tuner.graph_objective import GraphObjective
from ipso_tuner.margin_screen import MarginLimits, measurement_seed
from ipso_tuner.stopping import StallRule
from ipso_tuner.measurement_result import plant_from_result
from ipso_tuner.run_log import (TUNED_PARAMS_FILE, Evaluation, Outcome, RunLog, default_run_dir,
                                read_checkpoint, write_params_file)
from ipso_tuner.session import TuningSession
from ipso_tuner.swarm import GenerationRecord, SwarmOptimizer, SwarmOptions
from ipso_tuner.tuner_config import TunerSettings
from ipso_tuner.tuning_run import (AxisMeasurement, RunAborted, RunEnd, RunPolicy, TuningRun,
                                   fitness_text)
from servo_model.measurement import TUNING_MEASUREMENT, coherent_band
from xy_tune_common.gains import GainBounds, Gains, bounds_reason, gains_to_dict
from xy_tune_common.names import AXES


def _stamp_seconds(message: ContourResult) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


class GraphTuningObjective:
    """
    The graph as the driver's objective: one candidate at a time through the live nodes.

    Parameters
    ----------
    objective : GraphObjective
        The clients of the tuner node.
    settings : TunerSettings
        Timeouts, retries, the objective (feedback or table) and the run's seed.
    bounds : mapping
        The run's search box, ``{axis: {gain: [low, high]}}`` (a resumed run's is its
        checkpoint's), checked against what the axes admit before anything is set.
    logger : RcutilsLogger
        The node's logger.
    stop : callable
        True once the run must stop (the goal's cancel, the node's shutdown).

    """

    batch_size = 1

    def __init__(self, objective: GraphObjective, settings: TunerSettings,
                 bounds: Mapping[str, Mapping[str, Any]], logger: RcutilsLogger,
                 stop: Callable[[], bool]) -> None:
        self.graph = objective
        """The clients of the tuner node (also for what the run writes at its end)."""
        self._settings = settings
        self._bounds = bounds
        self._logger = logger
        self._stop = stop
        self._first_result: ContourResult | None = None
        self._last_result: ContourResult | None = None
        self._measured_sample_period = math.nan
        self.lossy_windows = 0
        """Evaluations in a row that ended on a window with lost samples."""

    @property
    def simulated_samples(self) -> int:
        """Motion from the first evaluated window's start to the last one's end [samples]."""
        if self._first_result is None:
            return 0
        return int(self._last_result.last_seq + 1 - self._first_result.first_seq)

    @property
    def sample_period(self) -> float:
        """The command sample period from a result's stamp [s] (NaN before any)."""
        first = self._first_result
        if first is None or first.last_seq == 0:
            # Before any window, a measurement's duration gives it (a run refused after it).
            return self._measured_sample_period
        # A result's stamp is the simulated time of its last sample, last_seq * Ts.
        return _stamp_seconds(first) / first.last_seq

    async def start_gains(self, resumed: Gains | None) -> Gains:
        """Wait for the graph, check the bounds; set ``resumed`` or read the axes' gains."""
        objective, timeout, startup = self.graph, self._settings.service_timeout, \
            self._settings.startup_timeout
        if not await objective.wait_until(objective.graph_ready, startup, self._stop):
            nodes = ', '.join(objective.axis_nodes.values())
            raise RunAborted(f'the axis nodes {nodes} and {objective.evaluator_action} are '
                             f'not all available after {startup} s')
        # The run's first requests: a node just discovered may still be starting and answer
        # late on a loaded machine (a CI run's 2 s service_timeout missed it), so the start-up
        # allowance applies to them too.
        await objective.read_axis_limits(startup, self._stop)
        # The run's own bounds (a resumed run's are its checkpoint's), not the live parameters.
        reasons = [bounds_reason(f'bounds.{axis}.{gain}', pair,
                                 objective.axis_limits[axis][gain])
                   for axis, axis_bounds in self._bounds.items()
                   for gain, pair in axis_bounds.items()]
        reasons = [reason for reason in reasons if reason]
        if reasons:
            raise RunAborted('; '.join(reasons))
        if resumed is None:
            return await objective.read_gains(timeout, self._stop)
        # Whatever the killed run left on the axes (perhaps an untested candidate) goes.
        refusal = await objective.set_gains_reliably(resumed, self._settings, self._stop)
        if refusal:
            raise RunAborted(f'setting the last safe gains of the resumed run failed: '
                             f'{refusal}')
        return resumed

    async def measure_axes(self, seed: int) -> dict[str, AxisMeasurement]:
        """Measure both axes at the trajectory's hold; the path goes on in every case."""
        objective, settings, measured = self.graph, self._settings, {}
        released = False
        try:
            await objective.hold_path(True, settings.service_timeout, self._stop)
            for axis in AXES:
                measured[axis] = await self._measure_axis(axis, seed)
        finally:
            # Not stoppable by the cancel: the path must go on in every case (also after a
            # hold request that timed out but reached the trajectory). A failure here must
            # not hide why the measurement ended, so it is logged, not raised.
            try:
                await objective.hold_path(False, settings.service_timeout)
                released = True
            except RunAborted as failure:
                self._logger.error(f'continuing the path failed: {failure}')
        if not released:
            raise RunAborted(f'the path could not be continued after the measurement '
                             f'({objective.trajectory_node} hold)')
        return measured

    async def _measure_axis(self, axis: str, seed: int) -> AxisMeasurement:
        objective, settings = self.graph, self._settings
        self._logger.info(f'measuring the {axis} axis\'s frequency response for the margin '
                          f'limits')
        drive = await objective.read_axis_parameters(
            axis, ['computation_delay', 'torque_limit', 'torque_constant'],
            settings.service_timeout, self._stop)
        result = await objective.measure_axis(
            axis, TUNING_MEASUREMENT,
            TUNING_MEASUREMENT.amplitude(drive['torque_limit'], drive['torque_constant']),
            measurement_seed(seed, axis), settings.measurement_timeout, self._stop)
        self._measured_sample_period = (len(result.drive_output) * result.drive_period
                                        / result.command_samples)
        return AxisMeasurement(coherent_band(*plant_from_result(result)),
                               bool(drive['computation_delay']), int(result.command_samples))

    async def evaluate(self, candidates: NDArray[np.float64]) -> list[Outcome]:
        """Set and measure each candidate (one, as ``batch_size`` says) through the graph."""
        return [await self._evaluate_one(gains_to_dict(row)) for row in candidates]

    async def _evaluate_one(self, gains: Gains) -> Outcome:
        measured = await self.graph.evaluate_candidate(gains, self._settings, self._stop)
        window = measured.window
        if window is not None:
            self._first_result = self._first_result or window
            self._last_result = window
        self.lossy_windows = self.lossy_windows + 1 if measured.lost_samples else 0
        if measured.status != 'ok':
            return Outcome(measured.status, reason=measured.reason,
                           window_id=measured.window_id)
        fitness = window.fitness if self._settings.objective == 'feedback' \
            else window.table_fitness
        if not math.isfinite(fitness):
            return Outcome('infeasible', reason=f'no {self._settings.objective} fitness in the '
                                                f'window (the axes report no table position)',
                           window_id=measured.window_id)
        return Outcome('ok', fitness, window.contour_error_max, window_id=measured.window_id)

    async def after_fault(self, safe_gains: Gains) -> None:
        """Set the last safe gains, then reset the trips."""
        # Safe gains first: a trip reset with unstable gains would trip again at once.
        refusal = await self.graph.set_gains_reliably(safe_gains, self._settings, self._stop)
        if refusal:
            self._logger.error(f'restoring the last safe gains failed: {refusal}')
        await self.graph.reset_trips(self._settings.service_timeout, self._stop)

    async def leave(self, gains: Gains, interrupted: bool) -> str:
        """Set the final gains (not stoppable); after an interrupted wait reset the trips."""
        refusal = await self.graph.set_gains_reliably(gains, self._settings)
        if not refusal and interrupted:
            await self.graph.reset_trips(self._settings.service_timeout)
        return refusal


class GraphTuning:
    """
    One tuning through the graph: a :class:`TuningRun` driven as the node wants it.

    A checkpoint after every circle (each costs machine time and is never run twice), each
    evaluation reported to the node, a warning for a candidate that faulted, a run of windows
    that lost samples ended early, a log line per generation. Built by :func:`start_tuning`;
    :meth:`run` runs it.
    """

    def __init__(self, settings: TunerSettings, session: TuningSession,
                 objective: GraphTuningObjective, logger: RcutilsLogger,
                 stop: Callable[[], bool],
                 on_evaluation: Callable[[GraphTuning, Evaluation], None],
                 namespace: str) -> None:
        self.settings = settings
        self._logger = logger
        self._on_evaluation = on_evaluation
        self._namespace = namespace
        self._objective = objective
        policy = RunPolicy(checkpoint_interval_s=0.0,
                           restore_on_cancel=settings.restore_on_cancel, stop=stop,
                           on_evaluation=self._evaluated, on_generation=self._told,
                           annotate=self._annotate)
        self.driver = TuningRun(session, objective, policy)

    @property
    def solver(self) -> SwarmOptimizer:
        """The session's optimizer."""
        return self.driver.session.solver

    @property
    def log(self) -> RunLog:
        """The session's run log."""
        return self.driver.session.log

    @property
    def total(self) -> int:
        """Evaluations of the whole run."""
        return self.driver.session.total

    @property
    def initial_gains(self) -> Gains | None:
        """The gains the axes had before the run."""
        return self.driver.initial_gains

    @property
    def cancel_reason(self) -> str:
        """What a stop of the run is called in its record (a node being shut down says so)."""
        return self.driver.policy.cancel_reason

    @cancel_reason.setter
    def cancel_reason(self, reason: str) -> None:
        self.driver.policy.cancel_reason = reason

    async def run(self) -> RunEnd:
        """Run the tuning to its end, leave the chosen gains on the axes and log how."""
        end = await self.driver.run()
        # A cancel is the user's (WARN), an abort a fault (ERROR): the reason is in the log,
        # not only in the goal's result.
        {'succeeded': self._logger.info, 'canceled': self._logger.warning}.get(
            end.outcome, self._logger.error)(f'tuning {end.outcome}: {end.message}')
        if self.settings.write_tuned_params and end.final is not None \
                and end.final['source'] in ('best', 'initial'):
            await self._write_tuned_params()
        return end

    async def _write_tuned_params(self) -> None:
        """
        Write ``tuned_params.yaml``: the table's nodes' parameters as they are after the run.

        Every parameter both axis nodes and the trajectory declare, read from the nodes once
        the final gains are set, under their fully qualified names: a params file for this
        table's nodes, and what ``xy_tune apply`` holds live axes against. A failure is
        logged: the run's record is written already.
        """
        output_dir = self.log.output_dir
        try:
            table = await self._objective.graph.read_table_parameters(
                self.settings.service_timeout)
            path = write_params_file(
                output_dir / TUNED_PARAMS_FILE,
                {name: {'ros__parameters': values} for name, values in table.items()},
                header=f'The parameters of the table\'s nodes after the run in {output_dir} '
                       f'(read from the nodes by the tuner), the final gains among them.')
        except (RunAborted, OSError) as failure:
            self._logger.warning(f'{TUNED_PARAMS_FILE} not written: {failure}')
            return
        self._logger.info(f'{path} written: apply it with xy_tune apply {output_dir} '
                          f'--namespace {self._namespace}; its report: xy_tune report '
                          f'{output_dir}')

    async def _evaluated(self, evaluation: Evaluation) -> None:
        self._on_evaluation(self, evaluation)
        lossy = self._objective.lossy_windows
        if 0 < self.settings.max_lossy_windows <= lossy:
            # The graph does not keep up with a timed stream: every later window would lose
            # samples too, and the run would end "none feasible" after the whole budget.
            raise RunAborted(
                f'{lossy} windows in a row lost samples ({evaluation.reason}): '
                f'the graph does not keep up with the stream in real time; run it as '
                f'processes (xy_tune online --processes), slower, or with more samples per '
                f'message')
        if evaluation.status in ('infeasible', 'failed'):
            self._logger.warning(
                f'evaluation {evaluation.evaluation} (generation {evaluation.generation}, '
                f'particle {evaluation.particle}) {evaluation.status}: {evaluation.reason}; '
                f'restoring the last safe gains')

    async def _told(self, record: GenerationRecord | None) -> None:
        if record is None:  # the initial gains' evaluation
            return
        feasible = np.isfinite(record.fitness)
        generation_best = fitness_text(np.min(record.fitness[feasible])) if feasible.any() else '-'
        best = self.log.best
        self._logger.info(
            f'generation {record.generation}/{self.solver.generations}: run best '
            f'{fitness_text(best.fitness_mm if best else math.nan)}, swarm best '
            f'{fitness_text(record.best_fitness)}, this generation\'s best {generation_best}, '
            f'{int(feasible.sum())}/{feasible.size} feasible, w={record.w:.4f} '
            f'c1={record.c1:.4f} c2={record.c2:.4f} vmax_scale={record.vmax_scale:.4f}')

    def _annotate(self, document: dict[str, Any]) -> None:
        document['objective'] = self.settings.objective
        document['namespace'] = self._namespace


def start_tuning(settings: TunerSettings, bounds: dict[str, GainBounds], options: SwarmOptions,
                 objective: GraphObjective, logger: RcutilsLogger, stop: Callable[[], bool],
                 on_evaluation: Callable[[GraphTuning, Evaluation], None],
                 namespace: str = '/') -> GraphTuning:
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
    namespace : str
        The tuner's namespace (recorded in ``result.json``: apply and report read it).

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
                       settings.margin_guard_db, settings.margin_guard_deg).to_dict(),
                   'stall_rule': StallRule(settings.stop_when_stalled,
                                           settings.stall_tolerance).to_dict()})
    else:
        session = TuningSession.resume(checkpoint, output_dir)
        header = session.log.header
        settings = dataclasses.replace(settings, algorithm=header['algorithm'],
                                       generations=header['generations'],
                                       particles=header['particles'], seed=header['seed'])
        logger.info(
            f'resuming the run in {output_dir} at generation {session.solver.generation + 1} '
            f'of {session.solver.generations}: {session.log.evaluations} evaluations '
            f'recorded, optimizer state restored; the goal\'s algorithm, N, L and seed are '
            f'replaced by the run\'s')
    logger.info(f'tuning {settings.algorithm}: {settings.generations} generations x '
                f'{settings.particles} particles, seed {settings.seed}, output {output_dir}')
    adapter = GraphTuningObjective(objective, settings, session.log.header['bounds'], logger,
                                   stop)
    return GraphTuning(settings, session, adapter, logger, stop, on_evaluation, namespace)
