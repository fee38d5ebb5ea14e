"""Run one node of the graph in its own process: the ``main()`` of every node executable."""

from __future__ import annotations

import signal

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import install_signal_handlers, SignalHandlerOptions


def spin_node(node_class: type[Node], args: list[str] | None = None) -> None:
    """
    Build ``node_class`` and spin it until Ctrl-C or an external shutdown.

    The shape of the Jazzy demos' ``main()``. rclpy's signal handlers are installed once the
    node is built. A Ctrl-C during start-up is only noted (an exception raised inside the
    constructor's C calls could be swallowed or turned into another error, and rclpy's own
    handler would shut the context down under the constructor), and the node exits cleanly
    as soon as it is built.

    Parameters
    ----------
    node_class : type
        The Node subclass; constructed without arguments (its ROS arguments come from
        ``args``).
    args : list of str, optional
        Command-line arguments for ``rclpy.init`` (``sys.argv`` when None).

    """
    interrupted: list[int] = []
    default_handler = signal.signal(signal.SIGINT, lambda number, _: interrupted.append(number))
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = node_class()
        signal.signal(signal.SIGINT, default_handler)
        if interrupted:
            return
        install_signal_handlers(SignalHandlerOptions.ALL)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
