"""
Record the tuning graph's topics into a rosbag2 bag, and read such a bag back.

The bag has the layout ``ros2 bag record -s mcap`` writes on Jazzy: a directory with one MCAP
file and a ``metadata.yaml`` (format version 9) listing every topic with its type, type hash
(RIHS01), serialization format and the QoS profiles its publishers offered. It is written with
the pure-Python ``rosbags`` library, so no rosbag2 install is needed; ``ros2 bag info`` and the
rosbags reader both open it.

Two layers:

- :class:`BagWriter` (no rclpy): the typestore, connections and serialized (CDR) messages;
- :class:`BagRecorder`: rclpy glue that subscribes with ``raw=True`` (the CDR bytes go to the
  bag without being deserialized and serialized again) and hands every message to a
  :class:`BagWriter`, stamped with its receive time (system time, like ``ros2 bag record``
  without ``--use-sim-time``).

:func:`read_bag` deserializes a bag with the same typestore.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
import threading
import time
from typing import Any

from ament_index_python.packages import get_package_share_directory
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness
from rosbags.interfaces import QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from rosbags.typesys.store import Typestore

#: Topics of a table's tuning graph, relative to the table's namespace (the recorder node's),
#: and their message types (docs/architecture.md, "The graph").
RECORDED_TOPICS: dict[str, str] = {
    'path_setpoint': 'interfaces_msgs/msg/PathSetpoint',
    'x/axis_feedback': 'interfaces_msgs/msg/AxisFeedback',
    'y/axis_feedback': 'interfaces_msgs/msg/AxisFeedback',
    'contour_result': 'interfaces_msgs/msg/ContourResult',
    'evaluation_record': 'interfaces_msgs/msg/EvaluationRecord',
    'sample_demand': 'interfaces_msgs/msg/SampleDemand',
    'diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}

#: How often topics without a subscription are looked for in the graph [s].
DISCOVERY_PERIOD_S = 0.05


def recorder_qos(offered: Iterable[QoSProfile]) -> QoSProfile:
    """
    Return the subscription QoS ``ros2 bag record`` would choose for these publishers.

    Reliable only when every publisher offers reliable (a reliable subscription does not
    match a best-effort publisher), transient local only when every one offers it; keep-last
    1000.
    """
    offered = list(offered)
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1000,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


#: rosbag2 metadata version written by Jazzy's ``ros2 bag record``.
BAG_VERSION = 9

_INTERFACES_PACKAGE = 'interfaces_msgs'


def interfaces_typestore(msg_dir: Path | None = None) -> Typestore:
    """
    Return the ROS 2 Jazzy typestore with this workspace's messages registered.

    Parameters
    ----------
    msg_dir : pathlib.Path, optional
        Directory holding ``interfaces_msgs``' ``*.msg`` files; by default the installed
        package's ``share/interfaces_msgs/msg`` (found through the ament index).

    Returns
    -------
    rosbags.typesys.store.Typestore
        Jazzy's built-in types (``std_msgs/msg/Header`` etc.) plus ``interfaces_msgs/msg/*``.

    Raises
    ------
    FileNotFoundError
        When the directory holds no ``.msg`` file.

    """
    if msg_dir is None:
        msg_dir = Path(get_package_share_directory(_INTERFACES_PACKAGE)) / 'msg'
    msg_files = sorted(Path(msg_dir).glob('*.msg'))
    if not msg_files:
        raise FileNotFoundError(f'no .msg files in {msg_dir}')
    typestore = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for msg_file in msg_files:
        types.update(get_types_from_msg(msg_file.read_text(encoding='utf-8'),
                                        f'{_INTERFACES_PACKAGE}/msg/{msg_file.stem}'))
    typestore.register(types)
    return typestore


def qos_to_bag(profile: QoSProfile) -> Qos:
    """
    Convert an rclpy QoS profile to the rosbags form stored in ``offered_qos_profiles``.

    Parameters
    ----------
    profile : rclpy.qos.QoSProfile
        A profile, typically a publisher's as reported by the graph.

    Returns
    -------
    rosbags.interfaces.Qos
        The same policies; durations as (sec, nsec), infinite as rmw's (9223372036, 854775807).

    """
    def duration(value: Any) -> QosTime:
        seconds, nanoseconds = divmod(int(value.nanoseconds), 1_000_000_000)
        return QosTime(seconds, nanoseconds)

    # rosbags' enums carry rmw's numeric values, so the policies map by value.
    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)),
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def endpoint_type_hash(info: TopicEndpointInfo) -> str:
    """Return a graph endpoint's type hash in the RIHS01 text form of bag metadata."""
    type_hash = info.topic_type_hash
    return f'RIHS{type_hash.version:02d}_{type_hash.value.hex()}'


class BagWriter:
    """
    A rosbag2 bag (MCAP storage) being written from serialized CDR messages.

    Parameters
    ----------
    path : pathlib.Path or str
        Bag directory to create; it must not exist.
    typestore : rosbags.typesys.store.Typestore, optional
        Types of the topics; :func:`interfaces_typestore` by default.

    Raises
    ------
    rosbags.rosbag2.WriterError
        When ``path`` exists.

    """

    def __init__(self, path: Path | str, typestore: Typestore | None = None) -> None:
        self._typestore = typestore if typestore is not None else interfaces_typestore()
        self._writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._closed = False
        self.path = Path(path)

    @property
    def typestore(self) -> Typestore:
        """The typestore the connections' definitions and hashes come from."""
        return self._typestore

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        return dict(self._counts)

    def has_topic(self, topic: str) -> bool:
        """Return whether ``topic`` has a connection in the bag."""
        return topic in self._connections

    def type_hash(self, msgtype: str) -> str:
        """Return the RIHS01 hash the bag stores for ``msgtype``."""
        return self._typestore.hash_rihs01(msgtype)

    def add_topic(self, topic: str, msgtype: str,
                  offered_qos_profiles: Iterable[Qos] = ()) -> None:
        """
        Add a topic (a connection with its message definition and type hash).

        Parameters
        ----------
        topic : str
            Fully qualified topic name.
        msgtype : str
            Message type, e.g. ``interfaces_msgs/msg/PathSetpoint``.
        offered_qos_profiles : iterable of rosbags.interfaces.Qos
            The QoS profiles the topic's publishers offer (kept in the metadata).

        """
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._typestore, serialization_format='cdr',
            offered_qos_profiles=list(offered_qos_profiles))
        self._counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """
        Write one serialized (CDR) message of an added topic.

        Parameters
        ----------
        topic : str
            A topic passed to :meth:`add_topic` before.
        timestamp_ns : int
            Receive time [ns since the epoch].
        data : bytes or memoryview
            The CDR-serialized message.

        """
        self._writer.write(self._connections[topic], timestamp_ns, data)
        self._counts[topic] += 1

    def close(self) -> None:
        """Finish the MCAP file and write ``metadata.yaml``; later calls do nothing."""
        if not self._closed:
            self._closed = True
            self._writer.close()


class BagRecorder:
    """
    Subscribe a node to the graph's topics and write every message into a bag.

    As ``ros2 bag record`` does on discovery, a topic is subscribed once it has a publisher,
    with a QoS that matches every publisher it offers (:func:`recorder_qos`: best effort when
    any publisher offers only best effort), and its connection is added when its first message
    arrives, with the QoS profiles the publishers offer. Topic names are resolved in the
    node's namespace (with its remappings): the bag holds the fully qualified names. Callbacks
    may run on several threads: writes are serialized by a lock.

    Parameters
    ----------
    node : rclpy.node.Node
        Node that owns the subscriptions (spun by the caller's executor).
    path : pathlib.Path or str
        Bag directory to create; it must not exist.
    topics : mapping of str to str
        Topic name (relative or absolute) -> message type; :data:`RECORDED_TOPICS` by
        default.
    typestore : rosbags.typesys.store.Typestore, optional
        :func:`interfaces_typestore` by default.

    """

    def __init__(self, node: Node, path: Path | str,
                 topics: Mapping[str, str] = RECORDED_TOPICS,
                 typestore: Typestore | None = None) -> None:
        self._node = node
        self._bag = BagWriter(path, typestore)
        self._topics = {node.resolve_topic_name(topic): msgtype
                        for topic, msgtype in topics.items()}
        self._lock = threading.Lock()
        self._closed = False
        self._subscriptions: dict[str, Subscription] = {}
        self._discovery = node.create_timer(DISCOVERY_PERIOD_S, self._subscribe_discovered)
        self._subscribe_discovered()

    def _subscribe_discovered(self) -> None:
        """Subscribe to every topic that has publishers now (once)."""
        for topic, msgtype in self._topics.items():
            if topic in self._subscriptions:
                continue
            publishers = self._node.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            qos = recorder_qos(info.qos_profile for info in publishers)
            self._subscriptions[topic] = self._node.create_subscription(
                _message_class(msgtype), topic, self._callback_for(topic), qos, raw=True)
        if len(self._subscriptions) == len(self._topics):
            self._discovery.cancel()

    @property
    def subscribed(self) -> dict[str, QoSProfile]:
        """Topics subscribed so far, with the QoS of their subscription."""
        return {topic: s.qos_profile for topic, s in self._subscriptions.items()}

    @property
    def path(self) -> Path:
        """The bag directory."""
        return self._bag.path

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic (topics without a message are absent)."""
        with self._lock:
            return self._bag.message_counts

    def _callback_for(self, topic: str) -> Any:
        def record(data: bytes) -> None:
            received_ns = time.time_ns()
            with self._lock:
                # A spinning executor may still deliver a message after close().
                if self._closed:
                    return
                if not self._bag.has_topic(topic):
                    self._add_topic(topic)
                self._bag.write(topic, received_ns, data)
        return record

    def _add_topic(self, topic: str) -> None:
        msgtype = self._topics[topic]
        publishers = self._node.get_publishers_info_by_topic(topic)
        expected_hash = self._bag.type_hash(msgtype)
        for info in publishers:
            if endpoint_type_hash(info) != expected_hash:
                self._node.get_logger().warning(
                    f'{topic}: publisher {info.node_namespace}/{info.node_name} has type hash '
                    f'{endpoint_type_hash(info)}, the bag stores {expected_hash}; the bag '
                    'may not deserialize these messages')
        self._bag.add_topic(topic, msgtype, [qos_to_bag(info.qos_profile) for info in publishers])

    def close(self) -> None:
        """Destroy the subscriptions, then flush and close the bag; later calls do nothing."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._node.destroy_timer(self._discovery)
            for subscription in self._subscriptions.values():
                self._node.destroy_subscription(subscription)
            self._subscriptions.clear()
            self._bag.close()


def _message_class(msgtype: str) -> type:
    """Import the rclpy message class of ``pkg/msg/Name``."""
    package, _, name = msgtype.split('/')
    module = __import__(f'{package}.msg', fromlist=[name])
    return getattr(module, name)


def read_bag(path: Path | str, typestore: Typestore | None = None,
             topics: Iterable[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
    """
    Read a rosbag2 bag and deserialize its messages.

    Parameters
    ----------
    path : pathlib.Path or str
        Bag directory (with ``metadata.yaml``).
    typestore : rosbags.typesys.store.Typestore, optional
        :func:`interfaces_typestore` by default.
    topics : iterable of str, optional
        Only these topics; all by default.

    Returns
    -------
    dict of str to list of (int, object)
        Topic -> ``(timestamp_ns, message)`` in the bag's time order; messages are rosbags
        dataclasses with the fields of the ``.msg`` (``float64[]`` as numpy arrays).

    """
    typestore = typestore if typestore is not None else interfaces_typestore()
    wanted = None if topics is None else set(topics)
    messages: dict[str, list[tuple[int, Any]]] = {}
    with Reader(path) as reader:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for connection in connections:
            messages.setdefault(connection.topic, [])
        for connection, timestamp, data in reader.messages(connections=connections):
            messages[connection.topic].append(
                (timestamp, typestore.deserialize_cdr(data, connection.msgtype)))
    return messages
