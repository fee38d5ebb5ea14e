"""``xy_tune_common.goals.spin_for``: spinning from a loop of one's own without a busy wait.

rclpy's ``EventsExecutor`` resumes a suspended coroutine at every ``spin_once``; a loop of those
(the node runner's, ``xy_tune online``'s) then burns a core while a window goal waits for its
samples (a miswired graph: 97 % of a core in the evaluator). The count of resumptions of one
suspended coroutine while a loop spins for a second tells a wait from a busy loop: a wait
resumes it about once per bounded spin, a busy loop thousands of times (a slower machine gives
fewer resumptions, never more, so the bound holds on any machine).
"""

import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor

from xy_tune_common.goals import spin_for

LOOP_S = 1.0
SPIN_S = 0.2


class _CountedWait:
    """An awaitable that never completes and counts how often its coroutine was resumed."""

    def __init__(self) -> None:
        self.resumptions = 0

    def __await__(self):
        while True:
            self.resumptions += 1
            yield


@pytest.mark.parametrize('executor_class', [EventsExecutor, SingleThreadedExecutor])
def test_a_suspended_coroutine_is_not_resumed_in_a_busy_loop(ros_context, executor_class):
    node = rclpy.create_node('spin_for_probe', context=ros_context)
    executor = executor_class(context=ros_context)
    executor.add_node(node)
    wait = _CountedWait()

    async def waiting() -> None:
        await wait
    try:
        executor.create_task(waiting())
        deadline = time.monotonic() + LOOP_S
        while time.monotonic() < deadline:
            spin_for(executor, SPIN_S)
        # Once on creation, then at most a few times per spin (an executor wakes for its own
        # guard conditions); a busy loop resumes it on every pass.
        assert 1 <= wait.resumptions <= 10 * LOOP_S / SPIN_S
    finally:
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_node()
