"""
``/diagnostics`` for the graph's nodes: one ``DiagnosticStatus`` per node, once a second.

Each node gives a function that returns its state now; :class:`DiagnosticsPublisher` publishes
it as a ``diagnostic_msgs/DiagnosticArray`` on the relative topic ``diagnostics`` (so
``/diagnostics`` for a table in the root namespace, ``<ns>/diagnostics`` in a table's
namespace, where ``rqt_robot_monitor`` or a diagnostic aggregator with a remap finds it; the
axis nodes, one level down, are remapped to it). The period is on the
steady clock: diagnostics keep coming when simulated time stands still.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from xy_tune_common.names import DIAGNOSTICS_TOPIC

DIAGNOSTICS_PERIOD_S = 1.0
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


@dataclasses.dataclass(frozen=True)
class NodeStatus:
    """
    What a node reports: level, one-line message, and named values.

    Attributes
    ----------
    level : bytes
        ``DiagnosticStatus.OK``, ``WARN`` or ``ERROR``.
    message : str
        One line: what is the matter, or ``'ok'``.
    values : mapping of str to object
        Shown as key/value pairs (values as text).

    """

    level: bytes
    message: str
    values: Mapping[str, Any]


class DiagnosticsPublisher:
    """
    Publish a node's :class:`NodeStatus` on ``diagnostics`` once per period, and on demand.

    A node calls :meth:`publish` itself when its state changes (a run starts, an axis trips,
    a window is invalid), as diagnostic_updater's ``force_update``: a short run is reported
    too.

    Parameters
    ----------
    node : rclpy.node.Node
        The node; its fully qualified name is the status's ``name``.
    hardware_id : str
        E.g. ``'x axis'``.
    status : callable returning NodeStatus
        Called once per period.
    period_s : float
        Publishing period [s] (steady clock).

    """

    def __init__(self, node: Node, hardware_id: str, status: Callable[[], NodeStatus],
                 period_s: float = DIAGNOSTICS_PERIOD_S) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._status = status
        self._publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._timer = node.create_timer(period_s, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self) -> None:
        """Publish the node's status now."""
        status = self._status()
        message = DiagnosticArray()
        message.header.stamp = self._node.get_clock().now().to_msg()
        message.status = [DiagnosticStatus(
            level=status.level, name=self._node.get_fully_qualified_name(),
            message=status.message, hardware_id=self._hardware_id,
            values=[KeyValue(key=key, value=str(value)) for key, value in status.values.items()])]
        self._publisher.publish(message)


class LastingProblem:
    """
    A connection problem a node reports only once it has lasted, and logs once per episode.

    A node checks what it needs (a publisher on its input topic, the services it calls) with
    each diagnostics report. A gap shorter than the grace is start-up or a restart and is not
    said; a longer one is an ERROR on ``/diagnostics`` and one WARN line, again only when the
    problem's text changes or after it was gone.

    Parameters
    ----------
    logger : rclpy logger
        Where the WARN line goes.

    """

    def __init__(self, logger: Any) -> None:
        self._logger = logger
        self._since: float | None = None
        self._warned = ''

    def report(self, now: float, problem: str, grace_s: float) -> str:
        """
        Return ``problem`` once it has lasted ``grace_s``, else '' (also when it is '').

        Parameters
        ----------
        now : float
            Steady time of the check [s].
        problem : str
            What is missing now ('' when nothing is).
        grace_s : float
            How long it must last before it is said [s].

        """
        if not problem:
            self._since, self._warned = None, ''
            return ''
        if self._since is None:
            self._since = now
        if now - self._since < grace_s:
            return ''
        if problem != self._warned:
            self._logger.warning(problem)
            self._warned = problem
        return problem
