"""
The graph side of a tuning: evaluating a candidate through the live node graph.

:class:`GraphObjective` is the tuner node's objective, as the twin is the offline run's: it
sets a candidate's gains on both axis nodes through their parameter services, sends an
``EvaluateWindow`` goal to the contour evaluator and awaits its result (a status and the
window's metrics), resets tripped axes, and waits for a vanished node (retrying what is not the
candidate's fault). It owns the clients on the node it is given; the node keeps the parameters,
the ``Tune`` action and the tuning session (``ipso_tuner_node``). Every wait is a coroutine
on the node's executor, bounded in wall time and stopped by the goal's cancel.
"""

from __future__ import annotations

import dataclasses
import math
import time
import uuid
from collections.abc import Callable
from typing import Any

from interfaces_msgs.action import EvaluateWindow, MeasureFrequencyResponse
from interfaces_msgs.msg import AxisGains, ContourResult
from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.task import Future
from std_srvs.srv import Trigger
from unique_identifier_msgs.msg import UUID

from ipso_tuner.tuner_config import TunerSettings
from ipso_tuner.tuning_run import RunAborted, RunCanceled
from servo_model.measurement import MeasurementSettings
from xy_tune_common.gains import Gains
from xy_tune_common.goals import POLL_PERIOD_S, Waiter
from xy_tune_common.names import GAIN_NAMES
from xy_tune_common.params_file import is_ros_own_parameter, join_name

MEASURED_AGAIN = (EvaluateWindow.Result.STATUS_SAMPLES_MISSING,
                  EvaluateWindow.Result.STATUS_GAINS_MISMATCH)
"""Window statuses that are the data's fault, not the candidate's: the candidate is measured
again (up to ``retries`` times)."""
MEASUREMENT_CANCEL_WAIT_S = 5.0
"""How long an interrupted measurement's cancel and its end (the axis back at its start)
are awaited before the path may continue [s]."""
NO_WINDOW = (EvaluateWindow.Result.STATUS_TIMEOUT, EvaluateWindow.Result.STATUS_REFUSED,
             EvaluateWindow.Result.STATUS_CANCELED)
"""Goal endings without an evaluated window: the graph is slow or the evaluator restarted."""


@dataclasses.dataclass(frozen=True)
class GainsSetting:
    """
    What both axes answered to a gain setting.

    Attributes
    ----------
    refused : str
        Why an axis refused the gains ('' when none did).
    silent : str
        Which axis did not answer in time ('' when both did).

    """

    refused: str = ''
    silent: str = ''

    @property
    def accepted(self) -> bool:
        """Whether both axes took the gains."""
        return not self.refused and not self.silent


@dataclasses.dataclass(frozen=True)
class WindowMeasurement:
    """
    One candidate measured through the graph, after the retries.

    Attributes
    ----------
    status : {'ok', 'infeasible', 'failed'}
        ``infeasible``: refused, tripped or invalid windows only; ``failed``: no answer.
    reason : str
        Why the status is not ``ok``.
    window_id : int
        The last evaluated window's id (0: none).
    window : ContourResult or None
        The last evaluated window (None: none was).
    window_status : int
        ``EvaluateWindow.Result`` status of the last evaluated window (``STATUS_OK`` 0 while
        none was).

    """

    status: str
    reason: str = ''
    window_id: int = 0
    window: ContourResult | None = None
    window_status: int = EvaluateWindow.Result.STATUS_OK

    @property
    def lost_samples(self) -> bool:
        """Whether it ended on a window whose samples did not all arrive."""
        return (self.status != 'ok'
                and self.window_status == EvaluateWindow.Result.STATUS_SAMPLES_MISSING)


def axis_gains_message(gains: dict[str, float]) -> AxisGains:
    """Return one axis's ``{kpp, kvp, kvi}`` as an ``AxisGains`` message."""
    return AxisGains(**{name: float(gains[name]) for name in GAIN_NAMES})


class GraphObjective:
    """
    Evaluate candidates through the graph for the tuner node ``node``.

    Parameters
    ----------
    node : rclpy.node.Node
        The tuner node: the clients, timers and the subscription are created on it.
    settings : TunerSettings
        Gives the axis nodes' and the evaluator's names (relative names resolve in the
        node's namespace).
    group : CallbackGroup
        The node's reentrant group (the waits run as coroutines in it).
    steady_clock : rclpy.clock.Clock
        A steady clock for the wait timers (simulated time may stand still).

    Attributes
    ----------
    axis_nodes : dict of str to str
        Axis -> the axis node's fully qualified name.
    axis_limits : dict
        Axis -> gain -> (low, high) the axis node admits (from its descriptors, once read).

    """

    def __init__(self, node: Node, settings: TunerSettings, group: CallbackGroup,
                 steady_clock: Clock) -> None:
        self._node = node
        self._waiter = Waiter(node, group, steady_clock, stopped=RunCanceled)
        # Resolved in the node's namespace: a tuner in /machine1 tunes /machine1/x/axis_sim.
        self.axis_nodes = {axis: join_name(node.get_namespace(), name) for axis, name in
                           (('x', settings.x_axis_node), ('y', settings.y_axis_node))}
        self._parameter_clients = {
            axis: AsyncParameterClient(node, name, callback_group=group)
            for axis, name in self.axis_nodes.items()}
        self._reset_clients = {
            axis: node.create_client(Trigger, f'{name}/reset_trip', callback_group=group)
            for axis, name in self.axis_nodes.items()}
        self.evaluator_action = join_name(node.get_namespace(), settings.evaluator_action)
        self._window_client = ActionClient(node, EvaluateWindow, self.evaluator_action,
                                           callback_group=group)
        self._measure_clients = {
            axis: ActionClient(node, MeasureFrequencyResponse,
                               f'{name}/measure_frequency_response', callback_group=group)
            for axis, name in self.axis_nodes.items()}
        self.trajectory_node = join_name(node.get_namespace(), settings.trajectory_node)
        self._trajectory_client = AsyncParameterClient(node, self.trajectory_node,
                                                       callback_group=group)
        self.axis_limits: dict[str, dict[str, tuple[float, float]]] = {}

    def destroy(self) -> None:
        """Destroy the action clients (``Node.destroy_node`` does not)."""
        self._window_client.destroy()
        for client in self._measure_clients.values():
            client.destroy()

    async def wait(self, future: Future, timeout_s: float,
                   stop: Callable[[], bool] | None = None) -> Any:
        """:meth:`xy_tune_common.goals.Waiter.wait`; a stop raises RunCanceled."""
        return await self._waiter.wait(future, timeout_s, stop)

    async def wait_until(self, condition: Callable[[], bool], timeout_s: float,
                         stop: Callable[[], bool] | None = None) -> bool:
        """:meth:`xy_tune_common.goals.Waiter.wait_until`; a stop raises RunCanceled."""
        return await self._waiter.wait_until(condition, timeout_s, stop)

    def axes_ready(self) -> bool:
        """Return whether both axis nodes' parameter services answer."""
        return all(c.services_are_ready() for c in self._parameter_clients.values())

    def missing_connections(self) -> list[str]:
        """Return the services and actions of the graph that do not answer now, by name."""
        missing = [f'{name}/get_parameters ({axis} axis node)'
                   for axis, name in self.axis_nodes.items()
                   if not self._parameter_clients[axis].services_are_ready()]
        if not self._window_client.server_is_ready():
            missing.append(f'{self.evaluator_action} (the contour evaluator\'s action)')
        return missing

    def graph_ready(self) -> bool:
        """Return whether both axes' services and the evaluator's window service answer."""
        return (self.axes_ready()
                and all(c.service_is_ready() for c in self._reset_clients.values())
                and self._window_client.server_is_ready())

    async def read_axis_limits(self, timeout_s: float,
                               stop: Callable[[], bool] | None = None) -> None:
        limits = {}
        for axis, client in self._parameter_clients.items():
            response = await self.wait(client.describe_parameters(list(GAIN_NAMES)),
                                       timeout_s, stop)
            if response is None:
                raise RunAborted(f'no answer from {self.axis_nodes[axis]} '
                                 f'describe_parameters within {timeout_s} s')
            limits[axis] = {}
            for gain, descriptor in zip(GAIN_NAMES, response.descriptors):
                ranges = descriptor.floating_point_range
                limits[axis][gain] = ((ranges[0].from_value, ranges[0].to_value) if ranges
                                      else (-math.inf, math.inf))
        self.axis_limits = limits

    async def read_gains(self, timeout_s: float,
                         stop: Callable[[], bool] | None = None) -> Gains:
        gains = {}
        for axis in self._parameter_clients:
            values = await self.read_axis_parameters(axis, list(GAIN_NAMES), timeout_s, stop)
            gains[axis] = {gain: float(value) for gain, value in values.items()}
        return gains

    async def set_gains(self, gains: Gains, timeout_s: float,
                        stop: Callable[[], bool] | None = None) -> GainsSetting:
        """Set the gains on both axes at once; return what each axis answered."""
        futures = {axis: client.set_parameters_atomically(
            [Parameter(gain, Parameter.Type.DOUBLE, float(gains[axis][gain]))
             for gain in GAIN_NAMES]) for axis, client in self._parameter_clients.items()}
        refusals, silent = [], []
        try:
            for axis, future in futures.items():
                response = await self.wait(future, timeout_s, stop)
                if response is None:
                    silent.append(f'{self.axis_nodes[axis]} did not answer set_parameters '
                                  f'within {timeout_s} s')
                elif not response.result.successful:
                    refusals.append(f'{self.axis_nodes[axis]} refused the gains: '
                                    f'{response.result.reason}')
        finally:
            # After a cancel the other axis's request is not awaited: drop it (no-op if done).
            for future in futures.values():
                future.cancel()
        return GainsSetting('; '.join(refusals), '; '.join(silent))

    async def set_gains_reliably(self, gains: Gains, settings: TunerSettings,
                                 stop: Callable[[], bool] | None = None) -> str:
        """Set ``gains``, waiting for vanished axes up to reconnect_timeout; why not, or ''."""
        deadline = time.monotonic() + settings.reconnect_timeout
        while True:
            setting = await self.set_gains(gains, settings.service_timeout, stop)
            if setting.refused or not setting.silent:
                return setting.refused
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return setting.silent
            self._node.get_logger().warning(f'{setting.silent}; waiting for the axis nodes to '
                                            f'set the gains again')
            await self.wait_until(self.graph_ready, remaining, stop)

    async def reset_trips(self, timeout_s: float,
                          stop: Callable[[], bool] | None = None) -> None:
        for axis, client in self._reset_clients.items():
            response = await self.wait(client.call_async(Trigger.Request()), timeout_s, stop)
            if response is None or not response.success:
                self._node.get_logger().warning(
                    f'{self.axis_nodes[axis]}/reset_trip failed: '
                    f'{"no answer" if response is None else response.message}')

    # Measurement -------------------------------------------------------------------------------

    async def hold_path(self, hold: bool, timeout_s: float,
                        stop: Callable[[], bool] | None = None) -> None:
        """
        Set the trajectory's ``hold``: True stops the setpoint stream, False continues it.

        Raises
        ------
        RunAborted
            When the trajectory does not answer within ``timeout_s`` or refuses.

        """
        if not await self.wait_until(self._trajectory_client.services_are_ready, timeout_s,
                                     stop):
            raise RunAborted(f'the trajectory node {self.trajectory_node} is not available '
                             f'after {timeout_s} s (the axes are measured at its hold)')
        response = await self.wait(self._trajectory_client.set_parameters(
            [Parameter('hold', Parameter.Type.BOOL, hold)]), timeout_s, stop)
        if response is None or not response.results[0].successful:
            why = 'no answer' if response is None else response.results[0].reason
            raise RunAborted(f'{self.trajectory_node} did not set hold {hold}: {why}')

    async def read_axis_parameters(self, axis: str, names: list[str], timeout_s: float,
                                   stop: Callable[[], bool] | None = None) -> dict[str, Any]:
        """Return the axis node's parameters ``names`` as Python values."""
        response = await self.wait(self._parameter_clients[axis].get_parameters(names),
                                   timeout_s, stop)
        if response is None:
            raise RunAborted(f'no answer from {self.axis_nodes[axis]} get_parameters '
                             f'within {timeout_s} s')
        return {name: parameter_value_to_python(value)
                for name, value in zip(names, response.values)}

    async def read_table_parameters(self, timeout_s: float) -> dict[str, dict[str, Any]]:
        """
        Return every parameter the axis nodes and the trajectory declare, by node name.

        ROS's own parameters (``use_sim_time``, ...) are left out; values are Python's.

        Raises
        ------
        RunAborted
            When a node is not available or does not answer ``list_parameters`` or
            ``get_parameters``.

        """
        clients = {**{self.axis_nodes[axis]: client
                      for axis, client in self._parameter_clients.items()},
                   self.trajectory_node: self._trajectory_client}
        table = {}
        for name, client in clients.items():
            if not client.services_are_ready():
                # Not discovered (a graph without it): no request that waits the timeout out.
                raise RunAborted(f'{name} is not available')
            listed = await self.wait(client.list_parameters(), timeout_s)
            if listed is None:
                raise RunAborted(f'no answer from {name} list_parameters within {timeout_s} s')
            names = sorted(n for n in listed.result.names if not is_ros_own_parameter(n))
            values = await self.wait(client.get_parameters(names), timeout_s)
            if values is None:
                raise RunAborted(f'no answer from {name} get_parameters within {timeout_s} s')
            table[name] = {n: parameter_value_to_python(v) for n, v in zip(names, values.values)}
        return table

    async def measure_axis(self, axis: str, measurement: MeasurementSettings,
                           amplitude: float, seed: int, timeout_s: float,
                           stop: Callable[[], bool] | None = None
                           ) -> MeasureFrequencyResponse.Result:
        """
        Run the axis node's frequency-response measurement and return its result.

        ``amplitude`` is the axis's peak test signal [V] (``measurement.amplitude``).

        A refusal is asked again every POLL_PERIOD_S (the axis counts as at standstill
        only a while after the last setpoint block) until ``timeout_s``.

        Raises
        ------
        RunAborted
            When the axis refuses until ``timeout_s``, aborts, or does not answer.

        """
        client, name = self._measure_clients[axis], self.axis_nodes[axis]
        goal = MeasureFrequencyResponse.Goal(
            amplitude=amplitude, periods=measurement.periods, seed=seed,
            velocity_offset=measurement.velocity_offset,
            pass_periods=measurement.pass_periods)
        deadline = time.monotonic() + timeout_s
        why = f'{name}/measure_frequency_response is not available'
        while time.monotonic() < deadline:
            if not client.server_is_ready():
                await self.wait(Future(), POLL_PERIOD_S, stop)
                continue
            result = await self._measurement_goal(client, goal, deadline, stop)
            if result is None:
                why = f'no measurement result from {name} within {timeout_s} s'
                break
            if result.success:
                return result
            why = f'{name} refused or aborted the measurement: {result.message}'
            if result.status != MeasureFrequencyResponse.Result.STATUS_MOVING:
                break
            await self.wait(Future(), POLL_PERIOD_S, stop)
        raise RunAborted(why)

    async def _measurement_goal(self, client: ActionClient, goal: Any, deadline: float,
                                stop: Callable[[], bool] | None
                                ) -> MeasureFrequencyResponse.Result | None:
        """
        Send one measurement goal and await its result until ``deadline``; None without one.

        Interrupted (deadline, ``stop()``), the goal is canceled and its end awaited for up
        to MEASUREMENT_CANCEL_WAIT_S each: the axis node brings the axis back to where the
        measurement began before it reports canceled, and only then may the path continue.
        """
        # Our own goal id: a goal interrupted before its acceptance is known is canceled too.
        goal_id = UUID(uuid=list(uuid.uuid4().bytes))
        result_future = None
        try:
            handle, result_future = await self._waiter.send_goal(
                client, MeasureFrequencyResponse, goal, goal_id,
                max(deadline - time.monotonic(), POLL_PERIOD_S), stop)
            if handle is None or not handle.accepted:
                return None
            response = await self.wait(result_future,
                                       max(deadline - time.monotonic(), POLL_PERIOD_S),
                                       stop)
            return None if response is None else response.result
        finally:
            if result_future is None or not result_future.done():
                cancel = ClientGoalHandle(client, goal_id, None).cancel_goal_async()
                # Not stoppable: the cancel is what a stop must end with.
                await self.wait(cancel, MEASUREMENT_CANCEL_WAIT_S)
                if result_future is not None:
                    await self.wait(result_future, MEASUREMENT_CANCEL_WAIT_S)

    # Evaluator ---------------------------------------------------------------------------------

    async def evaluate_window(self, gains: Gains, settings: TunerSettings,
                              stop: Callable[[], bool] | None = None
                              ) -> tuple[EvaluateWindow.Result | None, str]:
        """
        Evaluate one window with ``gains`` (an ``EvaluateWindow`` goal) and await its result.

        Returns
        -------
        (EvaluateWindow.Result or None, str)
            The goal's result, or None and why there is none (no answer, goal rejected, no
            result in time; the goal is canceled then, and also when ``stop()`` interrupts).

        """
        goal = EvaluateWindow.Goal(gains_x=axis_gains_message(gains['x']),
                                   gains_y=axis_gains_message(gains['y']),
                                   settle_samples=settings.settle_samples,
                                   timeout=settings.result_timeout)
        # Our own goal id: a goal interrupted before its acceptance is known can be canceled too.
        goal_id = UUID(uuid=list(uuid.uuid4().bytes))
        response = None
        try:
            handle, result_future = await self._waiter.send_goal(
                self._window_client, EvaluateWindow, goal, goal_id, settings.service_timeout,
                stop)
            if handle is None:
                return None, f'no answer from {self.evaluator_action} within ' \
                             f'{settings.service_timeout} s'
            if not handle.accepted:
                return None, f'{self.evaluator_action} rejected the window goal'
            # The evaluator ends the goal itself after result_timeout; the margin is for an
            # evaluator that died with the goal.
            response = await self.wait(result_future,
                                       settings.result_timeout + settings.service_timeout, stop)
        finally:
            if response is None:
                # Not awaited: the evaluator drops the window; if it is gone, nothing is lost.
                ClientGoalHandle(self._window_client, goal_id, None).cancel_goal_async()
        if response is None:
            return None, f'no result from {self.evaluator_action} within ' \
                         f'{settings.result_timeout + settings.service_timeout} s'
        return response.result, ''

    async def evaluate_candidate(self, gains: Gains, settings: TunerSettings,
                                 stop: Callable[[], bool] | None = None) -> WindowMeasurement:
        """
        Set ``gains`` and measure one valid window, retrying what is not the gains' fault.

        Raises
        ------
        RunCanceled
            When ``stop()`` becomes true in any of the waits.

        """
        invalid_windows, silent_attempts, deadline = 0, 0, None
        last = WindowMeasurement('failed')
        while True:
            setting = await self.set_gains(gains, settings.service_timeout, stop)
            if setting.refused:
                return dataclasses.replace(last, status='infeasible', reason=setting.refused)
            reason = setting.silent
            if setting.accepted:
                measured, reason = await self.evaluate_window(gains, settings, stop)
                if measured is not None and measured.status in NO_WINDOW:
                    reason = f'{self.evaluator_action}: {measured.reason}'
                elif measured is not None:
                    last = WindowMeasurement('ok', '', measured.window.window_id,
                                             measured.window, measured.status)
                    if measured.status == EvaluateWindow.Result.STATUS_OK:
                        return last
                    if measured.status == EvaluateWindow.Result.STATUS_TRIPPED:
                        return dataclasses.replace(last, status='infeasible',
                                                   reason=measured.reason)
                    # Incomplete data is nobody's fitness: measure the candidate again.
                    invalid_windows += 1
                    if invalid_windows > settings.retries:
                        return dataclasses.replace(
                            last, status='infeasible',
                            reason=f'{measured.reason} (in {invalid_windows} windows)')
                    self._node.get_logger().warning(
                        f'window {last.window_id} invalid ({measured.reason}); measuring the '
                        f'candidate again')
                    continue
            # No answer: a node died or is slow. Wait for the graph, then set and measure again.
            silent_attempts += 1
            now = time.monotonic()
            deadline = deadline or now + settings.reconnect_timeout
            if silent_attempts > settings.retries and now >= deadline:
                return dataclasses.replace(
                    last, status='failed', reason=f'{reason} (after {silent_attempts} attempts)')
            self._node.get_logger().warning(f'{reason}; waiting for the graph and evaluating the '
                                            'candidate again')
            await self.wait_until(self.graph_ready, max(deadline - now, POLL_PERIOD_S),
                                  stop)
