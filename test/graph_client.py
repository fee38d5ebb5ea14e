"""What the whole-graph tests share: bounded spinning, service calls, Tune goals, axis gains."""

import pytest

from interfaces_msgs.action import Tune
from ipso_tuner.run_log import GAIN_NAMES

MAX_SPINS = 400000
"""Bounds every spin loop, so a broken graph fails the test instead of hanging it."""


class SpinningClient:
    """Drive an in-process graph from a client; subclasses set ``executor`` and ``action``."""

    def spin_until(self, condition):
        """Spin until ``condition()`` is true; fail after MAX_SPINS."""
        for _ in range(MAX_SPINS):
            if condition():
                return
            self.executor.spin_once(timeout_sec=0.01)
        pytest.fail('the graph did not get there')

    def call(self, future):
        """Spin until ``future`` is done and return its result."""
        self.spin_until(future.done)
        return future.result()

    def send_tune_goal(self, feedback_callback=None, **goal):
        """Send a Tune goal (seed -1 = the node's) and return its accepted goal handle."""
        self.spin_until(self.action.server_is_ready)
        handle = self.call(self.action.send_goal_async(
            Tune.Goal(seed=goal.pop('seed', -1), **goal), feedback_callback=feedback_callback))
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
