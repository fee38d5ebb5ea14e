"""
One table per namespace: relative names, remapping, two tunings side by side in one domain.

The graph's names are all relative (xy_tune.graph_description), so a namespace moves a whole
table and a remap moves any topic, the trajectory's start-up check included.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from contour_eval.contour_evaluator_node import ContourEvaluatorNode
from interfaces_msgs.msg import ContourResult
from servo_axis_sim.axis_sim_node import AxisSimNode
from servo_axis_sim.trajectory_node import TrajectoryNode
from xy_tune_common.qos import DATA_QOS
from test_xy_tune import small_circle  # noqa: F401 - the module-scoped fixture
from ipso_tuner.run_log import read_result

ROOT = Path(__file__).resolve().parents[1]
XY_TUNE = ROOT / 'install' / 'xy_tune' / 'lib' / 'xy_tune' / 'xy_tune'
SHORT = ['--generations', '2', '--particles', '3', '--seed', '5', '--no-figures']
MAX_SPINS = 20000
RUN_TIMEOUT_S = 300


def _start(arguments):
    return subprocess.Popen([sys.executable, str(XY_TUNE), 'online', *arguments],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _stop(process):
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()


def _records(out):
    return [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]


@pytest.mark.graph
def test_two_tables_tune_side_by_side_and_a_second_graph_in_a_namespace_in_use_is_refused(
        small_circle, tmp_path):  # noqa: F811
    long_out, short_out, refused_out = (tmp_path / name for name in ('long', 'short', 'refused'))
    long_run = _start(['--generations', '50', '--particles', '6', '--no-figures', '--params-file',
                       str(small_circle), '--namespace', '/machine1', '--out', str(long_out)])
    short_run = None
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not (long_out / 'evaluations.jsonl').exists():
            assert long_run.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        # A second table in its own namespace tunes to its end while the first one runs.
        short_run = _start([*SHORT, '--params-file', str(small_circle), '--namespace',
                            '/machine2', '--out', str(short_out)])
        # A graph for the namespace in use is refused before it starts anything.
        refused = subprocess.run(
            [sys.executable, str(XY_TUNE), 'online', *SHORT, '--params-file', str(small_circle),
             '--namespace', '/machine1', '--out', str(refused_out)],
            capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
        assert refused.returncode == 2, refused.stderr
        assert 'runs already in namespace /machine1' in refused.stderr
        assert '/machine1/x/axis_sim' in refused.stderr
        assert not refused_out.exists()
        output, _ = short_run.communicate(timeout=RUN_TIMEOUT_S)
        assert short_run.returncode == 0, output
        assert 'warning' not in output, output
        assert long_run.poll() is None, 'the first table finished before the check'
        long_run.send_signal(signal.SIGINT)
        output, _ = long_run.communicate(timeout=RUN_TIMEOUT_S)
        assert long_run.returncode == 130, output
    finally:
        for process in (long_run, short_run):
            if process is not None:
                _stop(process)
    short = read_result(short_out)
    assert short['namespace'] == '/machine2' and short['warnings'] == []
    records = _records(short_out)
    assert [r['evaluation'] for r in records] == list(range(1, 8))
    assert all(r['status'] == 'ok' for r in records), records
    # The first table, canceled after the others: every evaluation it ran is in its own run.
    long = read_result(long_out)
    assert long['namespace'] == '/machine1' and long['outcome'] == 'canceled'
    records = _records(long_out)
    assert [r['evaluation'] for r in records] == list(range(1, len(records) + 1))
    assert records and all(r['status'] == 'ok' for r in records), records


@pytest.mark.graph
def test_a_namespaced_chain_with_a_remapped_feedback_topic(ros_context):
    """The X feedback moved by one remap on every node: the stream starts, windows are valid."""
    namespace, moved = '/table7', '/table7/scale/x_feedback'
    remaps = ['--ros-args', '-r', f'{namespace}/x/axis_feedback:={moved}']
    circle = [Parameter('radius', value=1.0), Parameter('feed', value=3000.0),
              Parameter('lead_in_time', value=0.2)]
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = []
    try:
        nodes.append(ContourEvaluatorNode(context=ros_context, namespace=namespace,
                                          cli_args=remaps))
        for axis in ('x', 'y'):
            nodes.append(AxisSimNode(
                context=ros_context, namespace=f'{namespace}/{axis}',
                cli_args=[*remaps, '-r', f'path_setpoint:={namespace}/path_setpoint'],
                parameter_overrides=[Parameter('axis', value=axis)]))
        listener = rclpy.create_node('listener', namespace=namespace, context=ros_context)
        nodes.append(listener)
        results = []
        listener.create_subscription(ContourResult, 'contour_result', results.append, DATA_QOS)
        nodes.append(TrajectoryNode(context=ros_context, namespace=namespace, cli_args=remaps,
                                    parameter_overrides=[
                                        *circle, Parameter('real_time_factor', value=0.0),
                                        Parameter('samples_per_message', value=10)]))
        for node in nodes:
            executor.add_node(node)
        for _ in range(MAX_SPINS):
            if len(results) >= 2:
                break
            executor.spin_once(timeout_sec=0.01)
        assert [r.valid for r in results[:2]] == [True, True], [r.reason for r in results]
        assert listener.count_publishers(moved) == 1
        assert listener.count_publishers(f'{namespace}/x/axis_feedback') == 0
        assert listener.count_publishers('/path_setpoint') == 0
        assert listener.count_publishers(f'{namespace}/path_setpoint') == 1
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
