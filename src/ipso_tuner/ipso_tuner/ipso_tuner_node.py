"""
The tuner of the graph: IPSO / PSO tuning of both axes' gains through the live node graph.

Node ``ipso_tuner`` (class :class:`IpsoTunerNode`). A ``Tune`` goal on ``~/tune`` (or
``autostart: true``) runs one tuning with :class:`ipso_tuner.swarm.SwarmOptimizer`:

1. The axis nodes' gain ranges are read from their parameter descriptors and the search bounds
   (``bounds.<axis>.<gain>``) are checked against them; the gains the axes hold are read and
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
   honoured within ``POLL_PERIOD_S`` also in the middle of an evaluation or of a wait for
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
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from interfaces_msgs.action import Tune
from interfaces_msgs.msg import EvaluationRecord
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionClient, ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from ipso_tuner.goal_reservation import GoalReservation
from ipso_tuner.graph_objective import GraphObjective, axis_gains_message
from ipso_tuner.graph_tuning import GraphTuning, start_tuning
from ipso_tuner.run_log import Evaluation
from xy_tune_common.gains import GainBounds, bounds_reason, gains_to_dict
from xy_tune_common.goals import POLL_PERIOD_S
from xy_tune_common.names import AXES
from ipso_tuner.swarm import VARIANTS, SwarmOptions
from ipso_tuner.tuner_config import TunerSettings
from ipso_tuner.tuning_run import RunAborted
from xy_tune_common.diagnostics import (ERROR, OK, WARN, DiagnosticsPublisher, LastingProblem,
                                        NodeStatus)
from xy_tune_common.node_runner import spin_node
from xy_tune_common.param_spec import field_specs
from xy_tune_common.ros_parameters import (check_parameters, declare_dataclass_parameters,
                                           read_dataclass_parameters)
from xy_tune_common.qos import DATA_QOS

STATUS_CODES = {'ok': EvaluationRecord.STATUS_OK,
                'infeasible': EvaluationRecord.STATUS_INFEASIBLE,
                'failed': EvaluationRecord.STATUS_FAILED,
                'unsafe': EvaluationRecord.STATUS_UNSAFE}
OUTCOME_CODES = {'succeeded': Tune.Result.OUTCOME_SUCCEEDED,
                 'canceled': Tune.Result.OUTCOME_CANCELED,
                 'aborted': Tune.Result.OUTCOME_ABORTED}
"""A tuning's outcome (``GraphTuning.run``) as the Tune result's code."""
UM_PER_MM = 1e3
"""The Tune action speaks um, as every number for people; the run's record keeps mm."""
GOAL_LIMITED_FIELDS = ('generations', 'particles')
"""Tune goal fields that must lie within the range of the node parameter of the same name."""
GOAL_START_TIMEOUT_S = 10.0
"""An accepted goal whose execution has not started after this long never will (rclpy drops
it when its handle or the goal response fails, e.g. the client went away): its reservation is
given up when the next goal arrives [s]."""

TUNING_RUNNING_REFUSAL = ('a tuning is running and keeps the settings it started with; set it '
                          'again after the tuning ends (it then applies to the next one)')
"""Why a tuner parameter (bounds, swarm options, tuner settings) is refused during a tuning."""

CONNECTION_GRACE_S = 5.0
"""Time the axes' parameter services or the evaluator's action may be missing before the
tuner says so on /diagnostics and in its log [s]."""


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
        self._tuning_parameters = frozenset(
            [*field_specs(TunerSettings), *field_specs(SwarmOptions),
             *(f'bounds.{axis}.{gain}' for axis in AXES for gain in field_specs(GainBounds))])
        self.add_on_set_parameters_callback(self._check_parameters)
        settings = self._settings()

        self._group = ReentrantCallbackGroup()
        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        # The graph side of an evaluation: parameter clients, trip resets, windows.
        self._objective = GraphObjective(self, settings, self._group, self._steady_clock)
        self._record_publisher = self.create_publisher(EvaluationRecord, 'evaluation_record',
                                                       DATA_QOS)
        self._tuning: GraphTuning | None = None
        self._stopping = ''
        self._connection_problem = LastingProblem(self.get_logger())
        self._reservation = GoalReservation(GOAL_START_TIMEOUT_S)
        self._action_server = ActionServer(
            self, Tune, '~/tune', execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=self._group)
        self._limits_timer = self.create_timer(POLL_PERIOD_S * 5, self._on_limits_timer,
                                               callback_group=self._group,
                                               clock=self._steady_clock)
        self._last_run: tuple[bytes, str, dict[str, str]] = (OK, 'no tuning yet', {})
        self._diagnostics = DiagnosticsPublisher(self, 'tuner', self._status)
        self._autostart_client: ActionClient | None = None
        if settings.autostart:
            self._autostart_client = ActionClient(self, Tune, '~/tune',
                                                  callback_group=self._group)
            self._autostart_timer = self.create_timer(
                POLL_PERIOD_S, self._on_autostart_timer, callback_group=self._group,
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
        return self._reservation.held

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
        for parameter in parameters:
            axis, gain = self._bounds_key(parameter.name)
            if axis is None:
                continue
            reason = bounds_reason(parameter.name, list(parameter.value),
                                   self._objective.axis_limits.get(axis, {}).get(gain))
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        running = [p.name for p in parameters if p.name in self._tuning_parameters]
        if self._tuning is not None and running:
            # A tuning runs on the settings it started with: a change now would silently wait
            # for the next one, so it is refused, and the client is told why.
            reason = (f'{", ".join(running)}: {TUNING_RUNNING_REFUSAL}')
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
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
        except RunAborted as error:
            self.get_logger().warning(f'{error}; bounds are checked at the next tuning')

    def _on_goal(self, goal: Tune.Goal) -> GoalResponse:
        highs = {name: self.describe_parameter(name).integer_range[0].to_value
                 for name in GOAL_LIMITED_FIELDS}
        reason = tune_goal_refusal(goal, highs) or (
            'the tuner node is shutting down' if self._stopping else '')
        if not reason:
            reserved, note = self._reservation.reserve()
            if not reserved:
                reason = note
            elif note:
                self.get_logger().warning(note)
        if reason:
            # Only the log can say why: a goal response carries no reason.
            self.get_logger().warning(f'Tune goal refused: {reason}')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def begin_shutdown(self, signal_name: str) -> None:
        """
        Stop a running tuning as a cancel does, because the node is being shut down.

        Called by the node runner on SIGINT or SIGTERM: the tuning ends with the gains of
        ``restore_on_cancel`` on the axes and its ``result.json`` (``outcome: canceled``),
        while the node's clients still work; new goals are refused from now on.
        """
        self._stopping = f'canceled: the tuner node was stopped ({signal_name})'
        if self._tuning is not None:
            self._tuning.cancel_reason = self._stopping
            self.get_logger().warning(f'{signal_name}: stopping the tuning first (the gains '
                                      f'of restore_on_cancel, then result.json)')

    def shutdown_pending(self) -> bool:
        """Whether a tuning (or a goal about to start one) still has to end."""
        return self.tuning

    def _status(self) -> NodeStatus:
        """Return the tuning's progress for /diagnostics (idle: the last run's summary)."""
        run = self._tuning
        missing = self._objective.missing_connections()
        problem = self._connection_problem.report(
            time.monotonic(), f'waiting for {", ".join(missing)} for more than '
            f'{CONNECTION_GRACE_S:g} s (is the graph started in the namespace '
            f'{self.get_namespace()}?)' if missing else '', CONNECTION_GRACE_S)
        if problem:
            return NodeStatus(ERROR, problem, {'missing': ', '.join(missing)})
        if run is None:
            level, summary, values = self._last_run
            return NodeStatus(level, f'idle; {summary}', values)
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

    async def _execute(self, goal_handle: ServerGoalHandle) -> Tune.Result:
        self._reservation.started()
        try:
            return await self._tune(goal_handle)
        finally:
            self._reservation.release()

    async def _tune(self, goal_handle: ServerGoalHandle) -> Tune.Result:
        goal, settings = goal_handle.request, self._settings()
        settings = dataclasses.replace(
            settings, algorithm=goal.algorithm or settings.algorithm,
            generations=goal.generations or settings.generations,
            particles=goal.particles or settings.particles,
            seed=settings.seed if goal.seed < 0 else goal.seed)
        try:
            run = start_tuning(settings, self._bounds(), self._options(), self._objective,
                               self.get_logger(),
                               lambda: goal_handle.is_cancel_requested or bool(self._stopping),
                               lambda tuning, evaluation: self._publish(goal_handle, tuning,
                                                                        evaluation),
                               namespace=self.get_namespace())
        except (OSError, ValueError) as error:
            message = f'the tuning could not start: {error}'
            self.get_logger().error(message)
            self._last_run = (ERROR, f'last run aborted: {message}', {'outcome': 'aborted'})
            self._diagnostics.publish()
            goal_handle.abort()
            return Tune.Result(initial_fitness_um=math.nan, best_fitness_um=math.nan,
                               outcome=Tune.Result.OUTCOME_ABORTED, message=message)
        self._tuning = run
        if self._stopping:
            run.cancel_reason = self._stopping
        self._diagnostics.publish()
        outcome, message = 'aborted', 'the tuning ended without an outcome'
        try:
            end = await run.run()
            outcome, message = end.outcome, end.message
        finally:
            # Set before the tuning counts as over, so that the diagnostics published at its
            # end already say how it ended.
            best = run.log.best
            self._last_run = (
                OK if outcome == 'succeeded' else WARN if outcome == 'canceled' else ERROR,
                f'last run {outcome}: {message}',
                {'outcome': outcome, 'evaluations': str(run.log.evaluations),
                 'best_fitness_um': f'{best.fitness_mm * 1e3:.4g}' if best else 'none',
                 'output_dir': str(run.log.output_dir or '')})
            self._tuning = None
            self._diagnostics.publish()
        # A run stopped by the node's shutdown, not by its client, ends the goal as aborted
        # (a goal can only be canceled on the client's request); its record says canceled.
        {'succeeded': goal_handle.succeed,
         'canceled': goal_handle.canceled if goal_handle.is_cancel_requested
         else goal_handle.abort}.get(outcome, goal_handle.abort)()
        return self._result(run, OUTCOME_CODES[outcome], message)

    def _publish(self, goal_handle: ServerGoalHandle, run: GraphTuning,
                 evaluation: Evaluation) -> None:
        """Publish an evaluation on evaluation_record and as the goal's feedback."""
        self._publish_record(evaluation)
        self._publish_feedback(goal_handle, run, evaluation)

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

    def _publish_feedback(self, goal_handle: ServerGoalHandle, run: GraphTuning,
                          evaluation: Evaluation) -> None:
        goal_handle.publish_feedback(Tune.Feedback(
            generation=evaluation.generation, particle=evaluation.particle,
            evaluations_done=run.log.evaluations, evaluations_total=run.total,
            last_fitness_um=evaluation.fitness_mm * UM_PER_MM, **_best_fields(run)))

    def _result(self, run: GraphTuning, outcome: int, message: str) -> Tune.Result:
        initial = run.initial_gains or NAN_GAINS
        return Tune.Result(
            initial_gains_x=axis_gains_message(initial['x']),
            initial_gains_y=axis_gains_message(initial['y']),
            initial_fitness_um=run.log.initial.fitness_mm * UM_PER_MM if run.log.initial
            else math.nan,
            evaluations=run.log.evaluations, outcome=outcome,
            message=message, output_dir=str(run.log.output_dir.resolve()), **_best_fields(run))


NAN_GAINS = gains_to_dict(np.full(6, math.nan))
"""The gains of the Tune messages where there are none yet (no feasible evaluation)."""


def _best_fields(run: GraphTuning) -> dict[str, Any]:
    """Return the run's best gains and fitness [um] as the Tune feedback's and result's fields."""
    best = run.log.best
    gains = best.gains if best is not None else NAN_GAINS
    return {'best_gains_x': axis_gains_message(gains['x']),
            'best_gains_y': axis_gains_message(gains['y']),
            'best_fitness_um': best.fitness_mm * UM_PER_MM if best is not None else math.nan}


def main(args: list[str] | None = None) -> None:
    """Run the tuner node until shutdown."""
    # A few messages per second: the experimental EventsExecutor buys nothing here, and the
    # action server, coroutines and reentrant callbacks are proven on the Python executor.
    spin_node(IpsoTunerNode, args, executor_class=SingleThreadedExecutor)
