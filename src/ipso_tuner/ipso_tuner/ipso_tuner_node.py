"""
The tuner of the graph: IPSO / PSO tuning of both axes' gains through the live node graph.

Node ``ipso_tuner`` (class :class:`IpsoTunerNode`). A ``Tune`` goal on ``~/tune`` (or
``autostart: true``) runs one tuning with :class:`ipso_tuner.swarm.SwarmOptimizer`:

1. The axis nodes' gain ranges are read from their parameter descriptors and the search bounds
   (``bounds.<axis>.<gain>``) are checked against them; the gains the axes hold are read and,
   once the evaluator has reported a first circle period (the table is past the lead-in),
   evaluated first (generation 0, the "initial" fitness).
2. For each particle: the six gains are set on both axis nodes (``set_parameters_atomically``,
   both requests in flight at once), then an ``EvaluateWindow`` goal is sent to the evaluator
   and its result awaited: a window of one circle period with those gains and a status. A
   refused set or a trip makes the evaluation infeasible. A window whose samples are missing
   or whose gains did not hold (incomplete data) is measured again, after the candidate is
   set again, up to ``retries`` times. A missing answer (a node died, no result within
   ``result_timeout``) is retried after waiting for the graph, for at least ``retries``
   attempts and until ``reconnect_timeout`` has passed, then recorded as failed. A goal's id
   is a UUID: a result answers the goal that asked for it, also across evaluator restarts.
   After any evaluation that is not ok, the last gains that evaluated ok are restored and both
   axes' trips reset before the next candidate.
3. Every evaluation is published on ``/evaluation_record``, appended to
   ``<output_dir>/evaluations.jsonl`` and reported as action feedback; each generation's
   summary is one line of the ROS log. ``<output_dir>/checkpoint.json`` (optimizer state and
   every evaluation so far) is replaced atomically after every evaluation; with ``resume:
   true`` a goal continues the run recorded there (same evaluations, not repeated).
4. At the end the best gains (best of the initial gains and every feasible candidate) are
   applied; on cancel or abort the gains given by ``restore_on_cancel`` are. A cancel is
   honoured within ``GRAPH_POLL_PERIOD`` also in the middle of an evaluation or of a wait for
   the graph. ``result.json`` is written in every case and says in ``final`` which gains were
   left on the axes.

One tuning at a time: a goal is refused (the reason is logged; a goal response carries none)
while another one is accepted or running, and when its ``generations`` or ``particles`` exceed
the ranges of the node's parameters of those names.

Everything is asynchronous: the execute callback is a coroutine awaiting futures (with
steady-clock timeouts), so the node never blocks an executor, also when every node of the graph
shares one single-threaded executor.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from interfaces_msgs.action import Tune
from interfaces_msgs.msg import ContourResult, EvaluationRecord
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from ipso_tuner.run_log import Evaluation, RunLog, read_checkpoint
from ipso_tuner.outputs import default_run_dir
from ipso_tuner.graph_objective import (GRAPH_POLL_PERIOD, GraphObjective, TuningAborted,
                                        TuningCanceled, axis_gains_message)
from ipso_tuner.session import TuningSession
from xy_tune_common.gains import GainBounds, Gains, bounds_reason, gains_to_dict
from xy_tune_common.names import AXES
from ipso_tuner.swarm import VARIANTS, GenerationRecord, SwarmOptimizer, SwarmOptions
from ipso_tuner.tuner_config import TunerSettings
from xy_tune_common.diagnostics import OK, DiagnosticsPublisher, NodeStatus
from xy_tune_common.node_runner import spin_node
from xy_tune_common.param_spec import field_specs
from xy_tune_common.ros_parameters import (check_parameters, declare_dataclass_parameters,
                                           read_dataclass_parameters)
from xy_tune_common.qos import DATA_QOS

STATUS_CODES = {'ok': EvaluationRecord.STATUS_OK,
                'infeasible': EvaluationRecord.STATUS_INFEASIBLE,
                'failed': EvaluationRecord.STATUS_FAILED}
GOAL_LIMITED_FIELDS = ('generations', 'particles')
"""Tune goal fields that must lie within the range of the node parameter of the same name."""
GOAL_START_TIMEOUT_S = 10.0
"""An accepted goal whose execution has not started after this long never will (rclpy drops
it when its handle or the goal response fails, e.g. the client went away): its reservation is
given up when the next goal arrives [s]."""


def _stamp_seconds(message: ContourResult) -> float:
    return message.header.stamp.sec + message.header.stamp.nanosec * 1e-9


def tune_goal_refusal(goal: Tune.Goal, highs: Mapping[str, int]) -> str:
    """
    Say why a Tune goal is refused, or return ''.

    Parameters
    ----------
    goal : Tune.Goal
        The goal.
    highs : mapping of str -> int
        Largest admissible value of each of GOAL_LIMITED_FIELDS (0 in the goal means the
        node's parameter, which is always admissible).

    Returns
    -------
    str
        A reason a user can read, naming the field, or '' when the goal is fine.

    """
    if goal.algorithm and goal.algorithm not in VARIANTS:
        return f'unknown algorithm {goal.algorithm!r} (one of: {", ".join(VARIANTS)})'
    for name in GOAL_LIMITED_FIELDS:
        value = getattr(goal, name)
        if value > highs[name]:
            return f'{name} {value} is above the largest admissible {highs[name]}'
    return ''


@dataclasses.dataclass
class _Tuning:
    """Mutable state of the tuning in progress."""

    goal: ServerGoalHandle
    settings: TunerSettings
    session: TuningSession
    first_result: ContourResult | None = None
    last_result: ContourResult | None = None
    # A cancel stopped the run inside a wait (of an evaluation, a recovery, the preparation):
    # the axes may hold an untested candidate or a trip, so the trips are reset after the
    # final gains are set.
    interrupted: bool = False

    def __post_init__(self) -> None:
        """Note the simulated motion the earlier sessions of a resumed run had."""
        self.simulated_before = self.session.simulated_samples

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

    @initial_gains.setter
    def initial_gains(self, gains: Gains | None) -> None:
        self.session.state['initial_gains'] = gains

    @property
    def safe_gains(self) -> Gains | None:
        """The last gains evaluated without a fault (kept in the checkpoint)."""
        return self.session.state.get('safe_gains')

    @safe_gains.setter
    def safe_gains(self, gains: Gains | None) -> None:
        self.session.state['safe_gains'] = gains

    def cancel_requested(self) -> bool:
        """Return whether the goal's cancel was requested (the waits of the run stop then)."""
        return self.goal.is_cancel_requested

    def note_result(self, result: ContourResult) -> None:
        """
        Count the simulated motion up to ``result``'s window.

        The motion of this session runs from the first evaluated window's start to the last
        one's end; the earlier sessions' is the checkpoint's.
        """
        self.first_result = self.first_result or result
        self.last_result = result
        self.session.simulated_samples = self.simulated_before + int(
            result.last_seq + 1 - self.first_result.first_seq)

    def sample_period(self) -> float:
        """Return the command sample period from a result's stamp [s] (NaN before any)."""
        first = self.first_result
        if first is None or first.last_seq == 0:
            return math.nan
        # A result's stamp is the simulated time of its last sample, last_seq * Ts.
        return _stamp_seconds(first) / first.last_seq


class IpsoTunerNode(Node):
    """Tune both axes' kpp, kvp, kvi with IPSO or PSO through the live graph (``Tune`` action)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, clients, the result subscription and the action server."""
        super().__init__('ipso_tuner', **kwargs)
        declare_dataclass_parameters(self, TunerSettings())
        declare_dataclass_parameters(self, SwarmOptions())
        for axis in AXES:
            declare_dataclass_parameters(self, GainBounds(), prefix=f'bounds.{axis}.')
        for axis in AXES:
            for gain, pair in dataclasses.asdict(self._bounds()[axis]).items():
                reason = bounds_reason(f'bounds.{axis}.{gain}', pair)
                if reason:
                    raise ValueError(reason)
        self.add_on_set_parameters_callback(self._check_parameters)
        settings = self._settings()

        self._group = ReentrantCallbackGroup()
        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        # The graph side of an evaluation: parameter clients, trip resets, windows.
        self._objective = GraphObjective(self, settings, self._group, self._steady_clock)
        self._record_publisher = self.create_publisher(EvaluationRecord, 'evaluation_record',
                                                       DATA_QOS)
        self._tuning: _Tuning | None = None
        # Taken by the goal callback and given back when the run ends: goal callbacks of the
        # reentrant group may run at once, and _execute starts only after the goal is accepted.
        self._reservation_lock = threading.Lock()
        self._reserved = False
        self._reserved_at = 0.0
        self._reservation_started = False
        self._action_server = ActionServer(
            self, Tune, '~/tune', execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=self._group)
        self._limits_timer = self.create_timer(GRAPH_POLL_PERIOD * 5, self._on_limits_timer,
                                               callback_group=self._group,
                                               clock=self._steady_clock)
        self._last_run_summary = 'no tuning yet'
        self._diagnostics = DiagnosticsPublisher(self, 'tuner', self._status)
        self._autostart_client: ActionClient | None = None
        if settings.autostart:
            self._autostart_client = ActionClient(self, Tune, '~/tune',
                                                  callback_group=self._group)
            self._autostart_timer = self.create_timer(
                GRAPH_POLL_PERIOD, self._on_autostart_timer, callback_group=self._group,
                clock=self._steady_clock)

    @property
    def graph_objective(self) -> GraphObjective:
        """How this node evaluates a candidate through the graph."""
        return self._objective

    def destroy_node(self) -> None:
        """Destroy the action server and client too (``Node.destroy_node`` does not)."""
        # A server left behind keeps answering nothing under /ipso_tuner/tune and keeps this
        # process's DDS participant alive: a later tuner of the same name never gets a goal.
        self._action_server.destroy()
        self._objective.destroy()
        if self._autostart_client is not None:
            self._autostart_client.destroy()
        super().destroy_node()

    # Parameters ---------------------------------------------------------------------------

    def _settings(self) -> TunerSettings:
        return TunerSettings(**read_dataclass_parameters(self, TunerSettings))

    def _options(self) -> SwarmOptions:
        return SwarmOptions(**read_dataclass_parameters(self, SwarmOptions))

    def _bounds(self) -> dict[str, GainBounds]:
        return {axis: GainBounds(**read_dataclass_parameters(self, GainBounds,
                                                             prefix=f'bounds.{axis}.'))
                for axis in AXES}

    @property
    def axis_limits(self) -> dict[str, dict[str, tuple[float, float]]]:
        """Gain ranges read from the axis nodes' descriptors (empty until read)."""
        return {axis: dict(limits) for axis, limits in self._objective.axis_limits.items()}

    @property
    def tuning(self) -> bool:
        """True from the acceptance of a goal until its tuning has ended."""
        return self._reserved

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        checks: list[tuple[type, Any, str]] = [(TunerSettings, TunerSettings(), ''),
                                               (SwarmOptions, SwarmOptions(), '')]
        checks += [(GainBounds, GainBounds(), f'bounds.{axis}.') for axis in AXES]
        for cls, defaults, prefix in checks:
            result = check_parameters(parameters, cls, defaults, prefix=prefix)
            if not result.successful:
                return result
        # Cross-field rules of the swarm settings (w_min <= w_max) hold for the values the
        # node would have after this set, not only for each value alone.
        updates = {p.name: p.value for p in parameters if p.name in field_specs(SwarmOptions)}
        if updates:
            try:
                SwarmOptions(**{**read_dataclass_parameters(self, SwarmOptions), **updates})
            except ValueError as refusal:
                return SetParametersResult(successful=False, reason=str(refusal))
        bounds_changed = False
        for parameter in parameters:
            axis, gain = self._bounds_key(parameter.name)
            if axis is None:
                continue
            bounds_changed = True
            reason = bounds_reason(parameter.name, list(parameter.value),
                                   self._objective.axis_limits.get(axis, {}).get(gain))
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        if self._tuning is not None and bounds_changed:
            # Said in the log: rclpy does not pass a reason on to the client on success.
            self.get_logger().info(f'{", ".join(p.name for p in parameters)}: a tuning is '
                                   'running; the new bounds apply to the next tuning')
        return SetParametersResult(successful=True)

    @staticmethod
    def _bounds_key(name: str) -> tuple[str | None, str | None]:
        parts = name.split('.')
        if len(parts) == 3 and parts[0] == 'bounds' and parts[1] in AXES \
                and parts[2] in field_specs(GainBounds):
            return parts[1], parts[2]
        return None, None

    # Waiting without blocking ---------------------------------------------------------------

    async def _on_limits_timer(self) -> None:
        # Read the axes' ranges once they are up, so bad bounds are refused when they are set.
        if not self._objective.axes_ready():
            return
        self._limits_timer.cancel()
        try:
            await self._objective.read_axis_limits(self._settings().service_timeout)
        except TuningAborted as error:
            self.get_logger().warning(f'{error}; bounds are checked at the next tuning')

    def _on_goal(self, goal: Tune.Goal) -> GoalResponse:
        highs = {name: self.describe_parameter(name).integer_range[0].to_value
                 for name in GOAL_LIMITED_FIELDS}
        reason = tune_goal_refusal(goal, highs)
        if not reason:
            with self._reservation_lock:
                now = time.monotonic()
                if self._reserved and not self._reservation_started \
                        and now - self._reserved_at > GOAL_START_TIMEOUT_S:
                    self.get_logger().warning(
                        'the goal accepted before never started (its client went away?); '
                        'its reservation is given up')
                    self._reserved = False
                if self._reserved:
                    reason = 'a tuning is already running'
                else:
                    self._reserved, self._reserved_at = True, now
                    self._reservation_started = False
        if reason:
            # Only the log can say why: a goal response carries no reason.
            self.get_logger().warning(f'Tune goal refused: {reason}')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _status(self) -> NodeStatus:
        """Return the tuning's progress for /diagnostics (idle: the last run's summary)."""
        run = self._tuning
        if run is None:
            return NodeStatus(OK, f'idle; {self._last_run_summary}', {})
        evaluations = run.log.evaluations
        infeasible = sum(1 for generation in range(run.solver.generations + 1)
                         for e in run.log.evaluations_of(generation) if not e.ok)
        best = run.log.best
        values = {'algorithm': run.settings.algorithm,
                  'generation': f'{run.solver.generation}/{run.solver.generations}',
                  'evaluations': f'{evaluations}/{run.total}',
                  'infeasible_evaluations': infeasible,
                  'best_fitness_um': f'{best.fitness_mm * 1e3:.4g}' if best else 'none',
                  'output_dir': str(run.log.output_dir or '')}
        # Infeasible candidates are part of a search (a trip is the axis's own ERROR).
        return NodeStatus(OK, f'tuning: {evaluations} of {run.total} evaluations, '
                              f'{infeasible} infeasible', values)

    def _on_autostart_timer(self) -> None:
        if not self._autostart_client.server_is_ready():
            return
        self._autostart_timer.cancel()
        self.get_logger().info('autostart: sending a Tune goal with the node\'s parameters')
        self._autostart_client.send_goal_async(Tune.Goal())

    def _start(self, goal_handle: ServerGoalHandle) -> _Tuning:
        goal = goal_handle.request
        settings = self._settings()
        settings = dataclasses.replace(
            settings, algorithm=goal.algorithm or settings.algorithm,
            generations=goal.generations or settings.generations,
            particles=goal.particles or settings.particles,
            seed=settings.seed if goal.seed < 0 else goal.seed)
        bounds = self._bounds()
        output_dir = Path(settings.output_dir or
                          default_run_dir())
        checkpoint = read_checkpoint(output_dir) if settings.resume else None
        if checkpoint is not None:
            return self._resume(goal_handle, settings, output_dir, checkpoint)
        session = TuningSession.new(
            mode='online', algorithm=settings.algorithm, seed=settings.seed,
            generations=settings.generations, particles=settings.particles, bounds=bounds,
            options=self._options(), output_dir=output_dir,
            state={'initial_gains': None, 'safe_gains': None})
        return _Tuning(goal_handle, settings, session)

    def _resume(self, goal_handle: ServerGoalHandle, settings: TunerSettings, output_dir: Path,
                checkpoint: dict[str, Any]) -> _Tuning:
        """Continue the run of ``checkpoint``: its optimizer state, evaluations and gains."""
        session = TuningSession.resume(checkpoint, output_dir)
        header = session.log.header
        settings = dataclasses.replace(settings, algorithm=header['algorithm'],
                                       generations=header['generations'],
                                       particles=header['particles'], seed=header['seed'])
        run = _Tuning(goal_handle, settings, session)
        self.get_logger().info(
            f'resuming the run in {output_dir} at generation {session.solver.generation + 1} '
            f'of {session.solver.generations}: {session.log.evaluations} evaluations recorded, '
            f'optimizer state restored; the goal\'s algorithm, N, L and seed are replaced by '
            f'the run\'s')
        return run

    def _checkpoint(self, run: _Tuning) -> None:
        """Replace ``checkpoint.json``: the run can be resumed from here."""
        run.session.checkpoint()

    async def _execute(self, goal_handle: ServerGoalHandle) -> Tune.Result:
        with self._reservation_lock:
            self._reservation_started = True
        try:
            return await self._tune(goal_handle)
        finally:
            with self._reservation_lock:
                self._reserved = False

    async def _tune(self, goal_handle: ServerGoalHandle) -> Tune.Result:
        try:
            run = self._start(goal_handle)
        except (OSError, ValueError) as error:
            goal_handle.abort()
            return Tune.Result(initial_fitness=math.nan, best_fitness=math.nan,
                               outcome=Tune.Result.OUTCOME_ABORTED,
                               message=f'the tuning could not start: {error}')
        self._tuning = run
        self._diagnostics.publish()
        outcome, message = Tune.Result.OUTCOME_ABORTED, ''
        try:
            await self._prepare(run)
            while not run.solver.done:
                if not await self._run_generation(run):
                    outcome, message = Tune.Result.OUTCOME_CANCELED, 'canceled'
                    break
            else:
                outcome = Tune.Result.OUTCOME_SUCCEEDED
        except TuningCanceled:
            outcome, message = Tune.Result.OUTCOME_CANCELED, 'canceled'
            run.interrupted = True
        except TuningAborted as error:
            message = str(error)
        except Exception as error:  # noqa: B902 - any failure must still restore the axes
            message = f'{type(error).__name__}: {error}'
            self.get_logger().error(f'tuning aborted: {message}')
        try:
            outcome, message = await self._finish(run, outcome, message)
        finally:
            run.log.close()
            self._tuning = None
            self._diagnostics.publish()
        return self._result(run, outcome, message)

    async def _prepare(self, run: _Tuning) -> None:
        timeout, stop = run.settings.service_timeout, run.cancel_requested
        if not await self._objective.wait_until(self._objective.graph_ready, timeout, stop):
            nodes = ', '.join(self._objective.axis_nodes.values())
            raise TuningAborted(f'the axis nodes {nodes} and '
                                f'{self._objective.evaluator_action} are not all available '
                                f'after {timeout} s')
        await self._objective.read_axis_limits(timeout, stop)
        # The run's own bounds (a resumed run's are its checkpoint's), not the live parameters.
        reasons = [bounds_reason(f'bounds.{axis}.{gain}', pair,
                                 self._objective.axis_limits[axis][gain])
                   for axis, axis_bounds in run.log.header['bounds'].items()
                   for gain, pair in axis_bounds.items()]
        reasons = [reason for reason in reasons if reason]
        if reasons:
            raise TuningAborted('; '.join(reasons))
        if run.session.resumed:
            # Whatever the killed run left on the axes (perhaps an untested candidate) goes.
            refusal = await self._objective.set_gains_reliably(run.safe_gains, run.settings, stop)
            if refusal:
                raise TuningAborted(f'setting the last safe gains of the resumed run failed: '
                                    f'{refusal}')
        else:
            run.initial_gains = await self._objective.read_gains(timeout, stop)
            run.safe_gains = run.initial_gains
        # A window requested during the lead-in is invalid whatever the gains: wait until the
        # evaluator has reported a full circle period (it reports none with publish_periodic
        # false; then the wait ends after result_timeout).
        if not await self._objective.wait_until(lambda: self._objective.circle_running,
                                                run.settings.result_timeout, stop):
            self.get_logger().warning('no periodic contour result seen; starting anyway')
        self.get_logger().info(
            f'tuning {run.settings.algorithm}: {run.settings.generations} generations x '
            f'{run.settings.particles} particles, seed {run.settings.seed}, output '
            f'{run.log.output_dir}')
        if run.log.initial is None:
            await self._evaluate(run, run.initial_gains, generation=0, particle=0)

    async def _run_generation(self, run: _Tuning) -> bool:
        """Evaluate one generation and tell it; False when the goal was canceled."""
        # A resumed run has the evaluations of the generation in progress already.
        for generation, particle, candidate in run.session.pending():
            if run.goal.is_cancel_requested:
                return False
            await self._evaluate(run, gains_to_dict(candidate), generation, particle)
        record = run.session.tell()
        self._checkpoint(run)
        self._log_generation(run, record)
        return True

    def _log_generation(self, run: _Tuning, record: GenerationRecord) -> None:
        feasible = np.isfinite(record.fitness)
        generation_best = f'{np.min(record.fitness[feasible]):.6g}' if feasible.any() else '-'
        self.get_logger().info(
            f'generation {record.generation}/{run.solver.generations}: best '
            f'{record.best_fitness:.6g} mm, this generation {generation_best} mm, '
            f'{int(feasible.sum())}/{feasible.size} feasible, w={record.w:.4f} '
            f'c1={record.c1:.4f} c2={record.c2:.4f} vmax_scale={record.vmax_scale:.4f}')

    async def _evaluate(self, run: _Tuning, gains: Gains, generation: int,
                        particle: int) -> Evaluation:
        status, reason, window_id, result = await self._objective.measure_reliably(
            gains, run.settings, run.cancel_requested)
        if result is not None:
            run.note_result(result)
        fitness = math.nan
        if status == 'ok':
            fitness = result.fitness if run.settings.objective == 'feedback' \
                else result.table_fitness
            if not math.isfinite(fitness):
                status, reason = 'infeasible', (f'no {run.settings.objective} fitness in the '
                                                f'window (the axes report no table position)')
        evaluation = Evaluation(
            evaluation=run.log.evaluations + 1, generation=generation, particle=particle,
            gains=gains, status=status, fitness_mm=fitness,
            contour_error_max_mm=result.contour_error_max if status == 'ok' else math.nan,
            reason=reason, window_id=window_id, wall_time_s=run.session.wall_time_s)
        run.log.add(evaluation)
        if evaluation.ok:
            run.safe_gains = gains
        self._checkpoint(run)
        self._publish_record(evaluation)
        self._publish_feedback(run, evaluation)
        if not evaluation.ok:
            self.get_logger().warning(
                f'evaluation {evaluation.evaluation} (generation {generation}, particle '
                f'{particle}) {status}: {reason}; restoring the last safe gains')
            await self._recover(run)
        return evaluation

    async def _recover(self, run: _Tuning) -> None:
        # Safe gains first: a trip reset with unstable gains would trip again at once.
        refusal = await self._objective.set_gains_reliably(run.safe_gains, run.settings,
                                                           run.cancel_requested)
        if refusal:
            self.get_logger().error(f'restoring the last safe gains failed: {refusal}')
        await self._objective.reset_trips(run.settings.service_timeout, run.cancel_requested)

    def _publish_record(self, evaluation: Evaluation) -> None:
        record = EvaluationRecord(
            generation=evaluation.generation, particle=evaluation.particle,
            evaluation=evaluation.evaluation, gains_x=axis_gains_message(evaluation.gains['x']),
            gains_y=axis_gains_message(evaluation.gains['y']), fitness=evaluation.fitness_mm,
            contour_error_max=evaluation.contour_error_max_mm,
            status=STATUS_CODES[evaluation.status], reason=evaluation.reason,
            window_id=evaluation.window_id)
        record.header.stamp = self.get_clock().now().to_msg()
        self._record_publisher.publish(record)

    def _publish_feedback(self, run: _Tuning, evaluation: Evaluation) -> None:
        best = run.log.best
        best_gains = best.gains if best is not None else gains_to_dict(np.full(6, math.nan))
        run.goal.publish_feedback(Tune.Feedback(
            generation=evaluation.generation, particle=evaluation.particle,
            evaluations_done=run.log.evaluations, evaluations_total=run.total,
            last_fitness=evaluation.fitness_mm,
            best_fitness=best.fitness_mm if best is not None else math.nan,
            best_gains_x=axis_gains_message(best_gains['x']),
            best_gains_y=axis_gains_message(best_gains['y'])))

    def _final_gains(self, run: _Tuning, outcome: int) -> tuple[Gains | None, str, str]:
        """Return the gains to leave on the axes, what they are and the message saying so."""
        best = run.log.best
        if run.initial_gains is None:
            return None, 'unchanged', 'the gains were not changed'
        if outcome == Tune.Result.OUTCOME_SUCCEEDED:
            if best is None:
                return run.initial_gains, 'initial', \
                    'no feasible evaluation; the initial gains restored'
            if best.generation == 0:
                return best.gains, 'initial', 'no candidate beat the initial gains; they are kept'
            return best.gains, 'best', 'the best gains applied'
        if run.settings.restore_on_cancel == 'best' and best is not None:
            return best.gains, 'best' if best.generation else 'initial', \
                'the best gains so far applied'
        return run.initial_gains, 'initial', 'the initial gains restored'

    async def _finish(self, run: _Tuning, outcome: int, message: str) -> tuple[int, str]:
        """
        Leave the chosen gains on the axes, write result.json, finish the goal.

        Returns
        -------
        (int, str)
            The outcome (aborted if the final gains could not be set) and the message.

        """
        gains, source, what = self._final_gains(run, outcome)
        if gains is not None:
            # Not stoppable by the cancel: this is what a cancel must end with.
            refusal = await self._objective.set_gains_reliably(gains, run.settings)
            if refusal:
                what = f'setting the final gains failed: {refusal}'
                source = 'unknown'
                outcome = Tune.Result.OUTCOME_ABORTED
            elif run.interrupted:
                await self._objective.reset_trips(run.settings.service_timeout)
        best, initial = run.log.best, run.log.initial
        summary = (f'{run.log.evaluations} evaluations; initial fitness '
                   f'{initial.fitness_mm if initial else math.nan:.6g} mm, best '
                   f'{best.fitness_mm if best else math.nan:.6g} mm; {what}')
        message = f'{message}: {summary}' if message else summary
        self._last_run_summary = f'last run: {message}'
        outcome_name = {Tune.Result.OUTCOME_SUCCEEDED: 'succeeded',
                        Tune.Result.OUTCOME_CANCELED: 'canceled'}.get(outcome, 'aborted')
        try:
            # No window evaluated (NaN sample period): result.json says null.
            run.session.write_result(sample_period=run.sample_period(), outcome=outcome_name,
                                     message=message, final={'source': source, 'gains': gains})
        except OSError as error:
            # The goal must still end, and say where the record is missing.
            message = f'{message}; result.json could not be written: {error}'
        self.get_logger().info(f'tuning {outcome_name}: {message}')
        if outcome == Tune.Result.OUTCOME_SUCCEEDED:
            run.goal.succeed()
        elif outcome == Tune.Result.OUTCOME_CANCELED:
            run.goal.canceled()
        else:
            run.goal.abort()
        return outcome, message

    def _result(self, run: _Tuning, outcome: int, message: str) -> Tune.Result:
        nan_gains = gains_to_dict(np.full(6, math.nan))
        initial = run.initial_gains or nan_gains
        best = run.log.best
        best_gains = best.gains if best is not None else nan_gains
        return Tune.Result(
            initial_gains_x=axis_gains_message(initial['x']),
            initial_gains_y=axis_gains_message(initial['y']),
            initial_fitness=run.log.initial.fitness_mm if run.log.initial else math.nan,
            best_gains_x=axis_gains_message(best_gains['x']),
            best_gains_y=axis_gains_message(best_gains['y']),
            best_fitness=best.fitness_mm if best is not None else math.nan,
            evaluations=run.log.evaluations, outcome=outcome,
            message=message, output_dir=str(run.log.output_dir.resolve()))


def main(args: list[str] | None = None) -> None:
    """Run the tuner node until shutdown."""
    # A few messages per second: the experimental EventsExecutor buys nothing here, and the
    # action server, coroutines and reentrant callbacks are proven on the Python executor.
    spin_node(IpsoTunerNode, args, executor_class=SingleThreadedExecutor)
