"""
Waiting in a node's coroutines: futures with wall-clock deadlines, and goals whose answer is lost.

rclpy's futures have no deadline and a service's reply can be lost on Fast DDS (the server has
not yet matched the client's reply reader; ``server_is_ready`` does not cover that). A
:class:`Waiter` on a node gives every coroutine of that node (the tuner's tuning, ``xy_tune
online``'s ``Tune`` goal) the same waits: :meth:`Waiter.wait` (a future, bounded in wall
time, stoppable), :meth:`Waiter.wait_until` (a condition polled) and :meth:`Waiter.send_goal`
(an action goal whose answer may be lost, recovered by the goal's id).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.action.client import ClientGoalHandle
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.task import Future
from unique_identifier_msgs.msg import UUID

POLL_PERIOD_S = 0.1
"""How often the waits look at the graph, the deadline and the stop [s]."""
GOAL_ANSWER_GRACE_S = 2.0
"""How long a goal's answer is awaited after its first feedback before the result is asked for
by the goal's id, and how often it is asked for by the id while there is no answer
(:meth:`Waiter.send_goal`) [s]."""


def spin_for(executor: Executor, timeout_s: float, until: Future | None = None) -> None:
    """
    Run ``executor``'s callbacks for up to ``timeout_s`` [s], or until ``until`` is done.

    The one way this workspace spins an executor from a loop of its own; the caller loops.
    On rclpy's C++ ``EventsExecutor`` a loop of ``spin_once`` busy-waits while any coroutine
    of its nodes is suspended (an evaluator's pending window goal, a tuner's wait):
    ``spin_once`` returns at once after resuming the task, which yields again (measured here:
    2.9 s of CPU in 3 s with one pending task; ros2/rclpy#1405 is the same for
    ``rclpy.spin_once``), while its ``spin_until_future_complete`` waits for events (0.02 s
    of CPU in 3 s). rclpy's Python executors (``SingleThreadedExecutor``) do not busy-wait in
    ``spin_once`` (0.08 s in 3 s), and their ``spin_until_future_complete`` adds a done
    callback to ``until`` at every callback it runs, so they get ``spin_once``.
    """
    if isinstance(executor, Executor):
        executor.spin_once(timeout_sec=timeout_s)
    else:
        executor.spin_until_future_complete(Future() if until is None else until,
                                            timeout_sec=timeout_s)


class WaitStopped(Exception):
    """A wait's ``stop()`` became true (the default of :class:`Waiter`'s ``stopped``)."""


def goal_handle_by_id(client: ActionClient, action_type: Any, goal_id: UUID) -> ClientGoalHandle:
    """
    Return a handle of the accepted goal ``goal_id`` of ``client``, made without its answer.

    For a goal the server runs although its answer was lost: its result and cancel go by the
    goal's id alone. ``action_type`` is the client's action (e.g. ``EvaluateWindow``).
    """
    return ClientGoalHandle(client, goal_id,
                            action_type.Impl.SendGoalService.Response(accepted=True))


def first_of(*futures: Future) -> Future:
    """Return a future done as soon as one of ``futures`` is (canceling it leaves them)."""
    first = Future()

    def done(_: Future) -> None:
        if not first.done():
            first.set_result(None)
    for future in futures:
        future.add_done_callback(done)
    return first


class Waiter:
    """
    The waits of one node's coroutines (they run on the node's executor).

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose timers wake the waits.
    group : CallbackGroup, optional
        The callback group of the timers (the node's reentrant group for a node whose
        callbacks wait on each other).
    steady_clock : rclpy.clock.Clock, optional
        The clock of the timers: a steady one where simulated time may stand still (the
        node's own clock by default).
    stopped : type of Exception
        Raised by a wait whose ``stop()`` became true (the caller's cancel).
    warn : callable, optional
        Where a lost answer is reported (the node's logger by default).

    """

    def __init__(self, node: Node, group: CallbackGroup | None = None,
                 steady_clock: Clock | None = None,
                 stopped: type[Exception] = WaitStopped,
                 warn: Callable[[str], None] | None = None) -> None:
        self._node = node
        self._group = group
        self._steady_clock = steady_clock
        self._stopped = stopped
        self._warn = warn or node.get_logger().warning

    async def wait(self, future: Future, timeout_s: float,
                   stop: Callable[[], bool] | None = None) -> Any:
        """
        Await ``future`` for at most ``timeout_s`` of wall-clock time; None on timeout.

        A future that is not done by then is canceled: a service client drops the request from
        its pending requests (its own done callback), so an unanswered request leaks nothing.

        Raises
        ------
        Exception
            The waiter's ``stopped`` when ``stop()`` is true before, or becomes true while,
            the future is awaited (checked every POLL_PERIOD_S).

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
            period = timeout_s if stop is None else min(timeout_s, POLL_PERIOD_S)
            timer = self._node.create_timer(period, poll, callback_group=self._group,
                                            clock=self._steady_clock)
            future.add_done_callback(wake)
            try:
                await woken
            finally:
                self._node.destroy_timer(timer)
        if stop is not None and stop():
            future.cancel()
            raise self._stopped()
        if not future.done():
            future.cancel()
            return None
        return future.result()

    async def wait_until(self, condition: Callable[[], bool], timeout_s: float,
                         stop: Callable[[], bool] | None = None) -> bool:
        """Poll ``condition`` every POLL_PERIOD_S until true or ``timeout_s`` passed."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() >= deadline:
                return False
            await self.wait(Future(), POLL_PERIOD_S, stop)
        return True

    async def send_goal(self, client: ActionClient, action_type: Any, goal: Any, goal_id: UUID,
                        timeout_s: float, stop: Callable[[], bool] | None = None,
                        feedback_callback: Callable[[Any], None] | None = None
                        ) -> tuple[ClientGoalHandle | None, Future | None]:
        """
        Send ``goal`` with the id ``goal_id``; return its handle and its result's future.

        Fast DDS can lose a service's first reply (the server has not yet matched the client's
        reply reader; ``server_is_ready`` does not cover that). Without the answer, two things
        show that the server runs the goal:

        - feedback for the goal's id, which reaches the client without the answer (the
          evaluator and the axis nodes send it from the start and then at least once a
          second); GOAL_ANSWER_GRACE_S after it the result is asked for by the goal's id;
        - its result asked for by the goal's id, every GOAL_ANSWER_GRACE_S while there is no
          answer: an action server answers that with the result once the goal has ended (a
          short goal can end before its feedback is matched), and at once with
          STATUS_UNKNOWN for a goal it does not hold (yet), which is asked again.

        Either is reported in one warning line. ``feedback_callback`` gets every feedback.

        Returns
        -------
        (ClientGoalHandle or None, Future or None)
            The handle (None: neither answer, feedback nor result within ``timeout_s``) and,
            for an accepted goal, the future of its result (``GetResultService.Response``).

        Raises
        ------
        RunCanceled
            When ``stop()`` becomes true while waiting.

        """
        deadline = time.monotonic() + timeout_s
        heard = Future()

        def on_feedback(feedback: Any) -> None:
            if not heard.done():
                heard.set_result(None)
            if feedback_callback is not None:
                feedback_callback(feedback)
        answer = client.send_goal_async(goal, feedback_callback=on_feedback, goal_uuid=goal_id)
        # The handle the goal has if it runs although its answer was lost.
        recovered = goal_handle_by_id(client, action_type, goal_id)
        by_id: Future | None = None
        lost = f'the answer to the {action_type.__name__} goal was lost; '
        try:
            while not answer.done():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None, None
                # The waits are on proxies: a wait that times out cancels its future.
                waiting = (answer, heard) if by_id is None else (answer, heard, by_id)
                await self.wait(first_of(*waiting), min(GOAL_ANSWER_GRACE_S, remaining), stop)
                if answer.done():
                    break
                if heard.done():
                    await self.wait(first_of(answer), GOAL_ANSWER_GRACE_S, stop)
                    if answer.done():
                        break
                    self._warn(
                        lost + 'its feedback shows the server runs it: its result is asked '
                        'for by the goal\'s id')
                    return recovered, recovered.get_result_async()
                if by_id is not None and by_id.done():
                    if by_id.result().status != GoalStatus.STATUS_UNKNOWN:
                        self._warn(
                            lost + 'the server ran it (its result came by the goal\'s id)')
                        return recovered, by_id
                    by_id = None  # not held (yet): asked again
                if by_id is None and client.server_is_ready():
                    by_id = recovered.get_result_async()
            handle = answer.result()
        finally:
            # Unanswered requests leave the client's pending ones.
            for future in (answer, by_id):
                if future is not None and not future.done():
                    future.cancel()
        return handle, handle.get_result_async() if handle.accepted else None
