"""
One tuning at a time: the reservation a ``Tune`` goal takes when it is accepted.

Plain Python, no ROS. rclpy calls the goal callback (which must decide at once) before the
execute callback, and with a reentrant group two goal callbacks may run side by side:
:meth:`GoalReservation.reserve` decides under a lock, and the reservation is held from the
acceptance until the run ends (:meth:`GoalReservation.release`). An accepted goal whose
execution never starts (rclpy drops it when its handle or goal response fails, e.g. the client
went away) gives its reservation up when a later goal arrives after ``start_timeout_s``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class GoalReservation:
    """
    Whether a tuning is accepted or running, taken and given back safely across threads.

    Parameters
    ----------
    start_timeout_s : float
        How long an accepted goal may take to start executing before its reservation is given
        up to the next goal [s].
    clock : callable, optional
        Monotonic time [s] (``time.monotonic`` by default; a test passes its own).

    """

    def __init__(self, start_timeout_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._start_timeout_s = start_timeout_s
        self._clock = clock
        self._lock = threading.Lock()
        self._reserved = False
        self._reserved_at = 0.0
        self._started = False

    @property
    def held(self) -> bool:
        """True from an accepted goal until its run has ended."""
        return self._reserved

    def reserve(self) -> tuple[bool, str]:
        """
        Take the reservation for a new goal.

        Returns
        -------
        (bool, str)
            True and '' when taken; False and why not. A stale reservation (accepted longer
            than ``start_timeout_s`` ago, never started) is given up first, and the reason
            says so.

        """
        with self._lock:
            now = self._clock()
            given_up = ''
            if self._reserved and not self._started \
                    and now - self._reserved_at > self._start_timeout_s:
                self._reserved = False
                given_up = ('the goal accepted before never started (its client went away?); '
                            'its reservation is given up')
            if self._reserved:
                return False, 'a tuning is already running'
            self._reserved, self._reserved_at, self._started = True, now, False
            return True, given_up

    def started(self) -> None:
        """Mark the accepted goal as executing: its reservation is never given up now."""
        with self._lock:
            self._started = True

    def release(self) -> None:
        """Give the reservation back: the run has ended."""
        with self._lock:
            self._reserved = False
