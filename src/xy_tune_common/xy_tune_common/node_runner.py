"""Run one node of the graph in its own process: the ``main()`` of every node executable."""

from __future__ import annotations

from collections.abc import Callable
import os
import signal
import sys
import time

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from xy_tune_common.goals import spin_for
from xy_tune_common.ros_parameters import QUOTING_HINT, unknown_start_up_parameters

SHUTDOWN_POLL_PERIOD = 0.2
"""Longest wait of one spin of the node's executor [s] before it looks at the signals received
and the context: the ``EventsExecutor`` does not return from an unbounded wait when the context
is shut down, a bounded one does."""


GRACEFUL_STOP_S = 120.0
"""Longest time a node may take to finish after SIGINT or SIGTERM [s] (``begin_shutdown``)."""

DISCOVERY_SETTLE_S = 5.0
"""How long a starting node looks for another node of its fully qualified name before it runs
[s]: a running peer on this machine (loopback discovery) was seen 2.2-3.8 s after the start
(Fast DDS from the wheels, 2026-12-22), so a shorter wait would let a duplicate through."""


def _duplicate_of(node: Node, interrupted: list[int]) -> str:
    """
    Say why ``node`` must not run because another node already has its name, or return ''.

    Two nodes of one fully qualified name (a second ``axis_sim`` in ``/machine1/x``) share
    their topics, parameters and services: a tuning would set the gains of either and read the
    feedback of both. The node waits :data:`DISCOVERY_SETTLE_S` for discovery before it
    answers anything (it is not spun yet), then counts the nodes of its name in the graph.
    """
    name, namespace = node.get_name(), node.get_namespace()
    deadline = time.monotonic() + DISCOVERY_SETTLE_S
    while time.monotonic() < deadline and not interrupted:
        if sum(1 for other in node.get_node_names_and_namespaces()
               if other == (name, namespace)) > 1:
            return (f'a node named {node.get_fully_qualified_name()} already runs (ROS_DOMAIN_ID='
                    f'{os.environ.get("ROS_DOMAIN_ID", "0")}); start this one in another '
                    f'namespace (--ros-args -r __ns:=/other) or another ROS_DOMAIN_ID')
        time.sleep(0.05)
    return ''


def spin_node(node_class: type[Node], args: list[str] | None = None, *,
              executor_class: Callable[..., Executor] = EventsExecutor) -> None:
    """
    Build ``node_class`` and spin it until Ctrl-C or an external shutdown.

    The shape of the Jazzy demos' ``main()``. A Ctrl-C during start-up is only noted (an
    exception raised inside the constructor's C calls could be swallowed or turned into
    another error), and the node exits cleanly as soon as it is built. Once it runs, SIGINT
    and SIGTERM ask it to stop instead of shutting the context down under it (rclpy's own
    handlers would): a node with ``begin_shutdown(signal_name)`` is told, and spun on while
    its ``shutdown_pending()`` is true (a tuner sets the safe gains and writes its run record,
    through clients that still work), for at most :data:`GRACEFUL_STOP_S` or until a second
    signal. The process then exits with status 0, as ROS 2 nodes do on a Ctrl-C.

    Parameters
    ----------
    node_class : type
        The Node subclass; constructed without arguments (its ROS arguments come from
        ``args``).
    args : list of str, optional
        Command-line arguments for ``rclpy.init`` (``sys.argv`` when None).
    executor_class : callable, optional
        Builds the executor from ``context=``. The default, rclpy's C++
        ``EventsExecutor``, costs a fraction of the CPU per message of the Python
        ``SingleThreadedExecutor`` (``docs/performance.md``), which the 1 kHz data-plane
        nodes need.

    Raises
    ------
    SystemExit
        With status 1 when rcl cannot parse the arguments (a ``--params-file`` that is not
        valid YAML), the node refuses its parameters at start-up (a value out of range or
        of the wrong type, not one of its choices, or a key of its params-file entries or a
        ``-p`` override that it does not declare), or a node of its fully qualified name
        already runs: the reason is logged in one line instead of a traceback.

    """
    interrupted: list[int] = []
    signal.signal(signal.SIGINT, lambda number, _: interrupted.append(number))
    logger = rclpy.logging.get_logger(node_class.__name__)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as failure:  # e.g. a --params-file that is not valid YAML
        logger.fatal(f'cannot start: {failure}')
        raise SystemExit(1) from failure
    node = None
    executor = None
    try:
        try:
            node = node_class()
            unknown = unknown_start_up_parameters(node, sys.argv if args is None else args)
            if unknown:
                raise ValueError('; '.join(unknown))
        except (ParameterException, ValueError) as refusal:
            hint = f'; {QUOTING_HINT}' if isinstance(
                refusal, InvalidParameterTypeException) else ''
            logger.fatal(f'cannot start: {refusal}{hint}')
            raise SystemExit(1) from refusal
        duplicate = _duplicate_of(node, interrupted)
        if duplicate:
            logger.fatal(f'cannot start: {duplicate}')
            raise SystemExit(1)
        if interrupted:
            return
        # SIGINT and SIGTERM only ask the node to stop; the context stays valid until it has
        # (a tuner sets safe gains and writes its run record through it). A second signal, or
        # GRACEFUL_STOP_S, ends it anyway.
        stops: list[int] = []
        for number in (signal.SIGINT, signal.SIGTERM):
            signal.signal(number, lambda received, _: stops.append(received))
        executor = executor_class(context=node.context)
        executor.add_node(node)
        deadline = None
        while node.context.ok():
            if stops:
                if deadline is None:
                    deadline = time.monotonic() + GRACEFUL_STOP_S
                    begin = getattr(node, 'begin_shutdown', None)
                    if begin is not None:
                        begin(signal.Signals(stops[0]).name)
                busy = getattr(node, 'shutdown_pending', lambda: False)()
                if not busy or len(stops) > 1 or time.monotonic() > deadline:
                    if busy:
                        logger.error('stopped before the node could finish its shutdown')
                    break
            try:
                spin_for(executor, SHUTDOWN_POLL_PERIOD)
            except RuntimeError:
                # A shutdown of the context from elsewhere (rclpy.shutdown) between two calls
                # of a running callback: the callback's next rcl call fails (an RCLError, or
                # the EventsExecutor's "Unable to convert call argument"). That is the stop,
                # not a fault; any other error is.
                if node.context.ok():
                    raise
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # The executor lets go of the node before the node is destroyed (a C++ executor
        # holding a destroyed node is a crash at exit).
        if executor is not None:
            executor.remove_node(node)
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
