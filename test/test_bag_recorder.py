"""BagRecorder: live messages of every graph topic go into an MCAP rosbag2 bag and read back."""

import json
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
interfaces = pytest.importorskip('interfaces_msgs.msg')

from ament_index_python.packages import get_package_share_directory  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
import yaml  # noqa: E402

from xy_tune.bag_recorder import BagRecorder, read_bag, RECORDED_TOPICS  # noqa: E402

MESSAGES_PER_TOPIC = 3
# The recorder and the publishers in a test namespace, as a table's graph: a graph left
# running in the same domain cannot leak in, and the relative names resolve in it.
TEST_NAMESPACE = '/bag_recorder_test'
TOPICS = {f'{TEST_NAMESPACE}/{topic}': msgtype for topic, msgtype in RECORDED_TOPICS.items()}
"""The fully qualified names the bag holds."""
# Bounds the spin loops so a broken graph fails the test instead of hanging it.
MAX_SPINS = 500


def _gains(offset: float) -> 'interfaces.AxisGains':
    return interfaces.AxisGains(kpp=460.0 + offset, kvp=0.03 + offset / 1000, kvi=0.6)


def _make_message(topic: str, index: int):
    """Return message ``index`` of ``topic`` with distinct, non-default field values."""
    topic = topic.removeprefix(TEST_NAMESPACE)
    samples = np.linspace(0.0, 1.0, 4) + index
    if topic == '/path_setpoint':
        msg = interfaces.PathSetpoint(first_seq=4 * index, sample_period=0.001, radius=10.0,
                                      feed=600.0, direction=1, circle_start_seq=500,
                                      samples_per_period=6283, period_index=-1, phase=0.25,
                                      x=samples.tolist(), y=(-samples).tolist(),
                                      vx=samples.tolist(), vy=samples.tolist(),
                                      ax=samples.tolist(), ay=samples.tolist())
        msg.header.frame_id = 'table'
    elif topic in ('/x/axis_feedback', '/y/axis_feedback'):
        axis = topic[1]
        msg = interfaces.AxisFeedback(axis=axis, first_seq=4 * index, sample_period=0.001,
                                      command_position=samples.tolist(),
                                      feedback_position=(samples * 0.99).tolist(),
                                      following_error=(samples * 0.01).tolist(),
                                      velocity=samples.tolist(), drive_output=samples.tolist(),
                                      gains=_gains(index), gain_revision=index,
                                      status=interfaces.AxisFeedback.STATUS_OK)
        msg.header.frame_id = axis
    elif topic == '/contour_result':
        msg = interfaces.ContourResult(window_id=index + 1, period_index=index, first_seq=100,
                                       last_seq=200, sample_count=101, valid=True,
                                       gains_x=_gains(index), gains_y=_gains(-index),
                                       gains_constant=True, fitness=0.01 * (index + 1),
                                       fitness_mean_square=1e-4, contour_error_max=0.02,
                                       contour_error_rms=0.01, circular_deviation=0.03,
                                       worst_contour_angle=1.0, follow_error_max_x=0.04,
                                       follow_error_max_y=0.05, follow_error_rms_x=0.02,
                                       follow_error_rms_y=0.03)
    elif topic == '/diagnostics':
        msg = DiagnosticArray(status=[DiagnosticStatus(
            level=DiagnosticStatus.WARN, name='/x/axis_sim', message=f'report {index}',
            hardware_id='x axis', values=[KeyValue(key='tripped', value='False')])])
    elif topic == '/sample_demand':
        msg = interfaces.SampleDemand(last_seq=[-1, 813, 1327][index])
    else:
        msg = interfaces.EvaluationRecord(generation=1, particle=index, evaluation=index + 1,
                                          gains_x=_gains(index), gains_y=_gains(index),
                                          fitness=float('nan') if index == 2 else 0.01,
                                          contour_error_max=0.02,
                                          status=1 if index == 2 else 0,
                                          reason='tripped' if index == 2 else '',
                                          window_id=index + 1)
    msg.header.stamp.sec = 7
    msg.header.stamp.nanosec = index
    return msg


def _message_type(msgtype: str) -> type:
    package, _, name = msgtype.split('/')
    return getattr(__import__(f'{package}.msg', fromlist=[name]), name)


def _assert_same(published, recorded, where: str) -> None:
    """Compare an rclpy message with its rosbags dataclass field by field."""
    for name in published.get_fields_and_field_types():
        expected, actual = getattr(published, name), getattr(recorded, name)
        if hasattr(expected, 'get_fields_and_field_types'):
            _assert_same(expected, actual, f'{where}.{name}')
        elif isinstance(expected, list) and expected and hasattr(
                expected[0], 'get_fields_and_field_types'):
            assert len(actual) == len(expected), f'{where}.{name}'
            for index, (item, back) in enumerate(zip(expected, actual)):
                _assert_same(item, back, f'{where}.{name}[{index}]')
        elif isinstance(expected, bytes):  # an rclpy byte field is an int in rosbags
            assert ord(expected) == actual, f'{where}.{name}'
        elif isinstance(expected, float) and np.isnan(expected):
            assert np.isnan(actual), f'{where}.{name}'
        elif isinstance(expected, (str, int, float, bool)):
            assert expected == actual, f'{where}.{name}'
        else:
            np.testing.assert_array_equal(np.asarray(actual), np.asarray(expected),
                                          err_msg=f'{where}.{name}')


def test_recorder_writes_every_message_of_every_topic(ros_context, tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    executor = SingleThreadedExecutor(context=ros_context)
    node = rclpy.create_node('bag_recorder_test', namespace=TEST_NAMESPACE, context=ros_context)
    publisher_node = rclpy.create_node('bag_publisher_test', namespace=TEST_NAMESPACE,
                                       context=ros_context)
    recorder = None
    try:
        executor.add_node(node)
        executor.add_node(publisher_node)
        recorder = BagRecorder(node, bag_dir)
        # The X axis publishes best effort: the recorder subscribes best effort to it, as
        # rosbag2 adapts its request to what a topic's publishers offer.
        publishers = {
            topic: publisher_node.create_publisher(
                _message_type(msgtype), topic, QoSProfile(
                    depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT
                    if topic.endswith('/x/axis_feedback') else ReliabilityPolicy.RELIABLE))
            for topic, msgtype in TOPICS.items()}
        for _ in range(MAX_SPINS):
            if all(p.get_subscription_count() > 0 for p in publishers.values()):
                break
            executor.spin_once(timeout_sec=0.01)
        assert set(recorder.subscribed) == set(TOPICS)
        for topic, qos in recorder.subscribed.items():
            assert qos.reliability == (ReliabilityPolicy.BEST_EFFORT
                                       if topic.endswith('/x/axis_feedback')
                                       else ReliabilityPolicy.RELIABLE), topic
        sent = {topic: [_make_message(topic, i) for i in range(MESSAGES_PER_TOPIC)]
                for topic in TOPICS}
        for topic, messages in sent.items():
            for msg in messages:
                publishers[topic].publish(msg)
        expected_counts = {topic: MESSAGES_PER_TOPIC for topic in TOPICS}
        for _ in range(MAX_SPINS):
            if recorder.message_counts == expected_counts:
                break
            executor.spin_once(timeout_sec=0.01)
        recorder.close()
        recorder.close()  # a second close is harmless (shutdown paths may both call it)
        assert recorder.message_counts == expected_counts

        recorded = read_bag(bag_dir)
        assert set(recorded) == set(TOPICS)
        for topic, messages in sent.items():
            assert len(recorded[topic]) == len(messages)
            for index, (msg, (timestamp, back)) in enumerate(zip(messages, recorded[topic])):
                assert timestamp > 0
                _assert_same(msg, back, f'{topic}[{index}]')

        metadata = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())
        info = metadata['rosbag2_bagfile_information']
        assert info['storage_identifier'] == 'mcap'
        assert info['version'] == 9
        assert info['message_count'] == MESSAGES_PER_TOPIC * len(TOPICS)
        assert (bag_dir / info['relative_file_paths'][0]).suffix == '.mcap'
        for entry in info['topics_with_message_count']:
            topic_info = entry['topic_metadata']
            assert topic_info['type'] == TOPICS[topic_info['name']]
            assert topic_info['serialization_format'] == 'cdr'
            package, _, name = topic_info['type'].split('/')
            share = Path(get_package_share_directory(package)) / 'msg'
            description = json.loads((share / (name + '.json')).read_text())
            assert topic_info['type_description_hash'] == description['type_hashes'][0][
                'hash_string']
            live_hash = publisher_node.get_publishers_info_by_topic(
                topic_info['name'])[0].topic_type_hash
            assert topic_info['type_description_hash'] == (
                f'RIHS{live_hash.version:02d}_{live_hash.value.hex()}')
            offered = topic_info['offered_qos_profiles']
            assert len(offered) == 1
            assert offered[0]['reliability'] == (
                'best_effort' if topic_info['name'].endswith('/x/axis_feedback') else 'reliable')
            assert offered[0]['durability'] == 'volatile'

        with Reader(bag_dir) as reader:
            for connection in reader.connections:
                # The full definition (with the types it uses) is in the bag, as rosbag2 does.
                definition = connection.msgdef.data
                assert 'std_msgs/Header header' in definition
                assert 'MSG: std_msgs/Header' in definition
                if connection.msgtype == 'diagnostic_msgs/msg/DiagnosticArray':
                    assert 'MSG: diagnostic_msgs/KeyValue' in definition
                elif connection.msgtype not in ('interfaces_msgs/msg/PathSetpoint',
                                                'interfaces_msgs/msg/SampleDemand'):
                    assert 'MSG: interfaces_msgs/AxisGains' in definition
    finally:
        if recorder is not None:
            recorder.close()
        executor.shutdown()
        publisher_node.destroy_node()
        node.destroy_node()
