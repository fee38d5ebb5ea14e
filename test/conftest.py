"""Test-session set-up shared by the whole suite.

Every test session gets its own ``ROS_DOMAIN_ID`` (from ``XY_TEST_ROS_DOMAIN_ID`` if set, else
derived from the process id) and loopback-only discovery, before any test creates an rclpy
context, so concurrent test runs cannot hear each other and no DDS packet leaves the machine.
"""

import hashlib
import os

import pytest


def _domain_id() -> int:
    if 'XY_TEST_ROS_DOMAIN_ID' in os.environ:
        return int(os.environ['XY_TEST_ROS_DOMAIN_ID'])
    # Domains 1..99 keep the DDS ports in the range Linux does not hand out as ephemeral.
    worker = os.environ.get('PYTEST_XDIST_WORKER')
    if worker:
        # pytest-xdist workers (gw0, gw1, ...) of one run: consecutive domains, never shared.
        run = int(hashlib.sha256(os.environ['PYTEST_XDIST_TESTRUNUID'].encode()).hexdigest(), 16)
        return 1 + (run + int(worker.removeprefix('gw'))) % 99
    return 1 + os.getpid() % 99


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """Return the workers of ``-n auto``: one per CPU, and one more."""
    # The graph tests wait on DDS discovery (xy_tune's 5 s look for a running graph) and on
    # node processes starting; a third worker fills those waits on this 2-CPU machine: the
    # suite took 89-91 s with 3 workers against 101-117 s with 2 (two runs each, 2026-12-16).
    return len(os.sched_getaffinity(0)) + 1  # the CPUs this process may use


def pytest_configure(config: pytest.Config) -> None:
    """Isolate DDS for this session before anything initialises rclpy."""
    os.environ['ROS_DOMAIN_ID'] = str(_domain_id())
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_LOG_DIR', os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'log', 'ros'))


@pytest.fixture
def ros_context():
    """Yield an initialised rclpy ``Context`` of this test alone, destroyed afterwards."""
    import rclpy
    from rclpy.context import Context

    from xy_tune.graph import release_context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        # Frees the DDS participant now: leaked participants exhaust the localhost
        # discovery range for the processes later tests start.
        release_context(context)


@pytest.fixture(autouse=True)
def fresh_plant_caches():
    """
    Start every test with the simulator's plant caches empty.

    The hold map of a plant and the modelled plant's response are cached per plant within a
    process. Emptied before each test, every test computes what it uses itself: its result
    does not depend on what an earlier test left (and a mutation run, which forks each
    mutant's tests from a process that ran the whole subset once, sees the mutated code run).
    """
    from servo_axis_sim import axis_model, model_margins

    axis_model._cached_plant_map.cache_clear()
    model_margins._cached_plant.cache_clear()
    yield
