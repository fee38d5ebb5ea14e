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
