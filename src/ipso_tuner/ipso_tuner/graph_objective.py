"""
The graph side of a tuning: evaluating a candidate through the live node graph.

:class:`GraphObjective` is the tuner node's objective, as the twin is the offline run's: it
sets a candidate's gains on both axis nodes through their parameter services, requests an
evaluation window from the contour evaluator and awaits its result, resets tripped axes, and
waits for a vanished node (retrying what is not the candidate's fault). It owns the clients
and the result subscription it needs on the node it is given; the node keeps the parameters,
the ``Tune`` action and the tuning session (``ipso_tuner_node``). Every wait is a coroutine
on the node's executor, bounded in wall time and stopped by the goal's cancel.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from interfaces_msgs.msg import AxisGains, ContourResult
from interfaces_msgs.srv import RequestWindow
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.task import Future
from std_srvs.srv import Trigger

from ipso_tuner.tuner_config import TunerSettings
from xy_tune_common.gains import Gains
from xy_tune_common.names import GAIN_NAMES
from xy_tune_common.params_file import join_name
from xy_tune_common.qos import DATA_QOS

GRAPH_POLL_PERIOD = 0.1
"""How often the waits look at the graph, the deadline and the goal's cancel [s]."""

EARLY_RESULTS_KEPT = 64
"""Results that arrive before their request's answer is handled, kept to be matched."""

TRIP_MARKER = 'axis tripped'
"""How the evaluator's reason says a window saw a tripped axis."""


class TuningAborted(Exception):
    """A tuning cannot go on (the graph is missing, the bounds are inadmissible)."""


class TuningCanceled(Exception):
    """The goal's cancel was requested while the tuning waited; the tuning stops there."""


def axis_gains_message(gains: dict[str, float]) -> AxisGains:
    """Return one axis's ``{kpp, kvp, kvi}`` as an ``AxisGains`` message."""
    return AxisGains(**{name: float(gains[name]) for name in GAIN_NAMES})


def result_answers(message: ContourResult, gains: Gains) -> bool:
    """
    Tell whether ``message`` can be the result of a window requested with ``gains``.

    Parameters
    ----------
    message : ContourResult
        A result carrying the request's ``window_id``.
    gains : dict
        The gains sent with the request: axis -> gain -> value.

    Returns
    -------
    bool
        True when each axis's gains in the result are exactly the requested ones (the
        evaluator reports the gains the axis echoed, which are the doubles sent), or all NaN:
        the evaluator saw no sample of that axis in the window, so there is nothing to compare;
        or the window is invalid for another reason than a trip. Such a result is measured
        again, so a stale one costs at most one measurement more; a valid or tripped result,
        which decides the candidate's fate, must carry the candidate's gains.

    """
    if not message.valid and TRIP_MARKER not in message.reason:
        # E.g. "the gains in the window are not the requested ones": the evaluator reports the
        # gains it saw, and the window is measured again anyway.
        return True
    for axis, reported in (('x', message.gains_x), ('y', message.gains_y)):
        values = [getattr(reported, name) for name in GAIN_NAMES]
        if all(math.isnan(value) for value in values):
            continue
        if values != [float(gains[axis][name]) for name in GAIN_NAMES]:
            return False
    return True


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
    circle_running : bool
        Set by the first periodic result: the table is on the circle, past the lead-in.

    """

    def __init__(self, node: Node, settings: TunerSettings, group: CallbackGroup,
                 steady_clock: Clock) -> None:
        self._node = node
        self._group = group
        self._steady_clock = steady_clock
        # Resolved in the node's namespace: a tuner in /machine1 tunes /machine1/x/axis_sim.
        self.axis_nodes = {axis: join_name(node.get_namespace(), name) for axis, name in
                           (('x', settings.x_axis_node), ('y', settings.y_axis_node))}
        self._parameter_clients = {
            axis: AsyncParameterClient(node, name, callback_group=group)
            for axis, name in self.axis_nodes.items()}
        self._reset_clients = {
            axis: node.create_client(Trigger, f'{name}/reset_trip', callback_group=group)
            for axis, name in self.axis_nodes.items()}
        self._window_client = node.create_client(RequestWindow, settings.evaluator_service,
                                                 callback_group=group)
        node.create_subscription(ContourResult, 'contour_result', self._on_result, DATA_QOS,
                                 callback_group=group)
        # The result subscription and the measuring coroutine may run on different threads
        # (reentrant group, multi-threaded executor): both change under this lock only.
        self._results_lock = threading.Lock()
        self._waiting: dict[int, tuple[Gains, Future]] = {}
        self._early_results: deque[ContourResult] = deque(maxlen=EARLY_RESULTS_KEPT)
        self.circle_running = False
        self.axis_limits: dict[str, dict[str, tuple[float, float]]] = {}

    @property
    def pending_windows(self) -> int:
        """Requested windows whose result is awaited now."""
        with self._results_lock:
            return len(self._waiting)

    async def wait(self, future: Future, timeout_s: float,
                   stop: Callable[[], bool] | None = None) -> Any:
        """
        Await ``future`` for at most ``timeout_s`` of wall-clock time; None on timeout.

        A future that is not done by then is canceled: a service client drops the request from
        its pending requests (its own done callback), so an unanswered request leaks nothing.

        Raises
        ------
        TuningCanceled
            When ``stop()`` is true before, or becomes true while, the future is awaited
            (checked every GRAPH_POLL_PERIOD).

        """
        deadline = time.monotonic() + timeout_s
        if not future.done() and not (stop is not None and stop()):
            woken = Future()

            def wake(*_: Any) -> None:
                if not woken.done():
                    woken.set_result(None)

            def poll() -> None:
                if time.monotonic() >= deadline or (stop is not None and stop()):
                    wake()
            period = timeout_s if stop is None else min(timeout_s, GRAPH_POLL_PERIOD)
            timer = self._node.create_timer(period, poll, callback_group=self._group,
                                            clock=self._steady_clock)
            future.add_done_callback(wake)
            try:
                await woken
            finally:
                self._node.destroy_timer(timer)
        if stop is not None and stop():
            future.cancel()
            raise TuningCanceled
        if not future.done():
            future.cancel()
            return None
        return future.result()

    async def wait_until(self, condition: Callable[[], bool], timeout_s: float,
                         stop: Callable[[], bool] | None = None) -> bool:
        """Poll ``condition`` every GRAPH_POLL_PERIOD until true or ``timeout_s`` passed."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() >= deadline:
                return False
            await self.wait(Future(), GRAPH_POLL_PERIOD, stop)
        return True

    def axes_ready(self) -> bool:
        """Return whether both axis nodes' parameter services answer."""
        return all(c.services_are_ready() for c in self._parameter_clients.values())

    def graph_ready(self) -> bool:
        """Return whether both axes' services and the evaluator's window service answer."""
        return (self.axes_ready()
                and all(c.service_is_ready() for c in self._reset_clients.values())
                and self._window_client.service_is_ready())

    async def read_axis_limits(self, timeout_s: float,
                               stop: Callable[[], bool] | None = None) -> None:
        limits = {}
        for axis, client in self._parameter_clients.items():
            response = await self.wait(client.describe_parameters(list(GAIN_NAMES)),
                                       timeout_s, stop)
            if response is None:
                raise TuningAborted(f'no answer from {self.axis_nodes[axis]} '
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
        for axis, client in self._parameter_clients.items():
            response = await self.wait(client.get_parameters(list(GAIN_NAMES)), timeout_s,
                                       stop)
            if response is None:
                raise TuningAborted(f'no answer from {self.axis_nodes[axis]} get_parameters '
                                    f'within {timeout_s} s')
            gains[axis] = {gain: float(value.double_value)
                           for gain, value in zip(GAIN_NAMES, response.values)}
        return gains

    async def set_gains(self, gains: Gains, timeout_s: float,
                        stop: Callable[[], bool] | None = None) -> tuple[str, str]:
        """
        Set the gains on both axes at once.

        Returns
        -------
        (str, str)
            Why an axis refused the gains, and which axis did not answer; both empty when
            both axes accepted.

        """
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
        return '; '.join(refusals), '; '.join(silent)

    async def set_gains_reliably(self, gains: Gains, settings: TunerSettings,
                                 stop: Callable[[], bool] | None = None) -> str:
        """Set ``gains``, waiting for vanished axes up to reconnect_timeout; why not, or ''."""
        deadline = time.monotonic() + settings.reconnect_timeout
        while True:
            refusal, silent = await self.set_gains(gains, settings.service_timeout, stop)
            if refusal or not silent:
                return refusal
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return silent
            self._node.get_logger().warning(f'{silent}; waiting for the axis nodes to set the '
                                            'gains again')
            await self.wait_until(self.graph_ready, remaining, stop)

    async def reset_trips(self, timeout_s: float,
                          stop: Callable[[], bool] | None = None) -> None:
        for axis, client in self._reset_clients.items():
            response = await self.wait(client.call_async(Trigger.Request()), timeout_s, stop)
            if response is None or not response.success:
                self._node.get_logger().warning(
                    f'{self.axis_nodes[axis]}/reset_trip failed: '
                    f'{"no answer" if response is None else response.message}')

    # Evaluator ---------------------------------------------------------------------------------

    def _on_result(self, message: ContourResult) -> None:
        if message.window_id == 0:
            self.circle_running = self.circle_running or message.period_index >= 0
            return
        with self._results_lock:
            gains, future = self._waiting.get(message.window_id, (None, None))
            if future is not None and result_answers(message, gains):
                del self._waiting[message.window_id]
            else:
                # Early (its request's answer is not handled yet), or another request's: a
                # stale result of an evaluator that counted its ids from 1 again.
                future = None
                self._early_results.append(message)
        if future is not None:
            future.set_result(message)

    def _take_early_result(self, window_id: int, gains: Gains) -> ContourResult | None:
        """Remove and return the kept result answering the request; call under the lock."""
        for message in self._early_results:
            if message.window_id == window_id and result_answers(message, gains):
                self._early_results.remove(message)
                return message
        return None

    async def measure(self, gains: Gains, settings: TunerSettings,
                      stop: Callable[[], bool] | None = None
                      ) -> tuple[ContourResult | None, str, int]:
        """Request one window with ``gains`` and await it; (result or None, reason, id)."""
        request = RequestWindow.Request(gains_x=axis_gains_message(gains['x']),
                                        gains_y=axis_gains_message(gains['y']),
                                        settle_samples=settings.settle_samples)
        response = await self.wait(self._window_client.call_async(request),
                                   settings.service_timeout, stop)
        if response is None:
            return None, f'no answer from {settings.evaluator_service} within ' \
                         f'{settings.service_timeout} s', 0
        if not response.accepted:
            return None, f'window request refused: {response.message}', 0
        window_id = response.window_id
        future = Future()
        with self._results_lock:
            # Looked up and registered at once: a result arriving in between is not stranded.
            result = self._take_early_result(window_id, gains)
            if result is None:
                self._waiting[window_id] = (gains, future)
        if result is None:
            try:
                result = await self.wait(future, settings.result_timeout, stop)
            finally:
                with self._results_lock:
                    if self._waiting.get(window_id, (None, None))[1] is future:
                        del self._waiting[window_id]
        if result is None:
            return None, f'no result for window {window_id} within ' \
                         f'{settings.result_timeout} s', window_id
        return result, '', window_id

    async def measure_reliably(self, gains: Gains, settings: TunerSettings,
                               stop: Callable[[], bool] | None = None
                               ) -> tuple[str, str, int, ContourResult | None]:
        """
        Set ``gains`` and measure one valid window, retrying what is not the gains' fault.

        Returns
        -------
        (str, str, int, ContourResult or None)
            Status (ok / infeasible / failed), reason, window id, the last result.

        Raises
        ------
        TuningCanceled
            When ``stop()`` becomes true in any of the waits.

        """
        invalid_windows, silent_attempts, deadline = 0, 0, None
        result, window_id = None, 0
        while True:
            refusal, reason = await self.set_gains(gains, settings.service_timeout, stop)
            if refusal:
                return 'infeasible', refusal, window_id, result
            if not reason:
                measured, reason, window_id = await self.measure(gains, settings, stop)
                if measured is not None:
                    result = measured
                    if result.valid:
                        return 'ok', '', window_id, result
                    reason = result.reason or 'invalid window'
                    if TRIP_MARKER in reason:
                        return 'infeasible', reason, window_id, result
                    # Incomplete data is nobody's fitness: measure the candidate again.
                    invalid_windows += 1
                    if invalid_windows > settings.retries:
                        return 'infeasible', f'{reason} (in {invalid_windows} windows)', \
                            window_id, result
                    self._node.get_logger().warning(f'window {window_id} invalid ({reason}); '
                                                    'measuring the candidate again')
                    continue
            # No answer: a node died or is slow. Wait for the graph, then set and measure again.
            silent_attempts += 1
            now = time.monotonic()
            deadline = deadline or now + settings.reconnect_timeout
            if silent_attempts > settings.retries and now >= deadline:
                return 'failed', f'{reason} (after {silent_attempts} attempts)', window_id, \
                    result
            self._node.get_logger().warning(f'{reason}; waiting for the graph and evaluating the '
                                            'candidate again')
            await self.wait_until(self.graph_ready, max(deadline - now, GRAPH_POLL_PERIOD),
                                  stop)
