"""
The QoS profiles of the graph's topics, and the fast float64[] field assignment.

Every data topic is reliable, volatile, keep-last 1000 (docs/architecture.md); the trajectory's
flow-control subscriptions are best effort so that they match an axis publishing either; the
evaluator's sample demand is latched.
"""

from __future__ import annotations

import array

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE)
"""QoS of every data topic of the graph (docs/architecture.md)."""

FEEDBACK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=ReliabilityPolicy.BEST_EFFORT)
"""QoS of the flow-control subscriptions: best effort matches an axis publishing either
reliable or best-effort feedback, and flow control needs only the newest answer."""

DEMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""QoS of ``sample_demand``: latched, so a trajectory that starts or restarts later gets the
evaluator's current demand."""


def float64_array(values: np.ndarray) -> array.array:
    """Return a float64 numpy array as the ``array('d')`` a message's float64[] field holds."""
    # The fastest assignment to a float64[] field (measured: 0.4 us for 100 samples, against
    # 2.4 us for .tolist() and 6.7 us for the numpy array itself).
    return array.array('d', values.tobytes())
