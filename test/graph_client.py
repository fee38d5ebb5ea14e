"""What the whole-graph tests share: bounded spinning, service calls, Tune goals, axis gains,
lost goal answers."""

import contextlib
import time

import pytest
from rclpy.action import ActionClient
from rclpy.task import Future

from interfaces_msgs.action import Tune
from xy_tune_common.names import GAIN_NAMES

AXIS_SETPOINT_REMAP = ['--ros-args', '-r', 'path_setpoint:=/path_setpoint']
"""What the graph gives an axis node of a root-namespace table: its relative ``path_setpoint``
is the table's ``/path_setpoint`` (xy_tune.graph_description)."""

SPIN_DEADLINE_S = 300.0
"""Bounds every spin loop, so a broken graph fails the test instead of hanging it [s].

Generous: the longest wait of these tests, a whole short tuning, takes seconds.
"""


def lose_goal_answers(monkeypatch, goal_type, *, send=True, feedback=True):
    """
    Make every action client lose the answers to goals of ``goal_type`` (e.g. ``Tune.Goal``).

    Fast DDS can lose a service's first reply (the server has not yet matched the client's
    reply reader): the server runs the goal, the client never hears its answer. With ``send``
    false the goal request itself never leaves the client; with ``feedback`` false the goal's
    feedback never reaches the client either (a short goal can end before its feedback
    subscription is matched).
    """
    send_goal = ActionClient.send_goal_async

    def losing(self, goal, **kwargs):
        if not isinstance(goal, goal_type):
            return send_goal(self, goal, **kwargs)
        if not feedback:
            kwargs.pop('feedback_callback', None)
        if send:
            send_goal(self, goal, **kwargs)
        return Future()
    monkeypatch.setattr(ActionClient, 'send_goal_async', losing)


@contextlib.contextmanager
def closing_each(build):
    """Yield a factory of ``build(...)`` objects; every object it made is closed on exit."""
    made = []

    def make(*args, **kwargs):
        made.append(build(*args, **kwargs))
        return made[-1]
    try:
        yield make
    finally:
        for each in made:
            each.close()


class SpinningClient:
    """Drive an in-process graph from a client; subclasses set ``executor`` and ``action``."""

    def spin_until(self, condition):
        """Spin until ``condition()`` is true; fail after SPIN_DEADLINE_S."""
        deadline = time.monotonic() + SPIN_DEADLINE_S
        while not condition():
            if time.monotonic() >= deadline:
                pytest.fail(f'the graph did not get there within {SPIN_DEADLINE_S} s: '
                            f'{getattr(condition, "__qualname__", condition)} stayed false')
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, future):
        """Spin until ``future`` is done and return its result."""
        self.spin_until(future.done)
        return future.result()

    def send_tune_goal(self, feedback_callback=None, **goal):
        """Send a Tune goal (fields left out: the node's parameters); return its handle."""
        self.spin_until(self.action.server_is_ready)
        handle = self.call(self.action.send_goal_async(
            Tune.Goal(**goal), feedback_callback=feedback_callback))
        assert handle.accepted
        return handle

    def read_axis_gains(self, clients):
        """Return the gains the axis nodes hold: axis -> (kpp, kvp, kvi)."""
        gains = {}
        for axis, client in clients.items():
            self.spin_until(client.services_are_ready)
            values = self.call(client.get_parameters(list(GAIN_NAMES))).values
            gains[axis] = tuple(value.double_value for value in values)
        return gains
