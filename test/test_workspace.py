"""The workspace as built by colcon: packages, executables, interfaces and lint."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / 'install'
PACKAGES = ['interfaces_msgs', 'xy_tune_common', 'servo_model', 'servo_axis_sim', 'contour_eval',
            'ipso_tuner', 'xy_tune']
# Executable -> (package, node name, namespace, extra ROS arguments).
NODES = {
    'trajectory': ('servo_axis_sim', 'trajectory', '/', []),
    'axis_sim': ('servo_axis_sim', 'axis_sim', '/x', ['-r', '__ns:=/x', '-p', 'axis:=x']),
    'contour_evaluator': ('contour_eval', 'contour_evaluator', '/', []),
    'ipso_tuner': ('ipso_tuner', 'ipso_tuner', '/', []),
}
# The pep257 checks ament_pep257 runs (its default ignore list), with numpydoc sections.
PEP257_IGNORE = 'D100,D101,D102,D103,D104,D105,D106,D107,D203,D212,D404'


@pytest.mark.parametrize('package', PACKAGES)
def test_package_is_in_the_ament_index(package):
    from ament_index_python.packages import get_package_prefix

    assert (INSTALL / package / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / package).is_file()
    assert Path(get_package_prefix(package)) == INSTALL / package


@pytest.mark.parametrize('executable', [*NODES, 'xy_tune'])
def test_executable_is_installed_where_ros2_run_looks(executable):
    package = NODES[executable][0] if executable in NODES else 'xy_tune'
    path = INSTALL / package / 'lib' / package / executable
    assert path.is_file() and os.access(path, os.X_OK)


def _wait_for_node(node, name, namespace, process, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (name, namespace) in node.get_node_names_and_namespaces():
            return True
        if process.poll() is not None:
            return False
        time.sleep(0.1)
    return False


@pytest.mark.parametrize('executable', list(NODES))
def test_node_starts_and_shuts_down_cleanly_on_sigint(executable, ros_context):
    import rclpy

    package, name, namespace, ros_args = NODES[executable]
    command = [str(INSTALL / package / 'lib' / package / executable), '--ros-args', *ros_args]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    probe = rclpy.create_node('workspace_probe', context=ros_context)
    try:
        assert _wait_for_node(probe, name, namespace, process), \
            f'{executable} did not come up:\n{process.stdout.read() if process.poll() else ""}'
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30)
        assert process.returncode == 0, output
        assert 'Traceback' not in output, output
    finally:
        probe.destroy_node()
        if process.poll() is None:
            process.kill()
            process.communicate()


@pytest.mark.parametrize('executable', list(NODES))
def test_a_second_node_of_the_same_name_refuses_to_start_and_the_first_runs_on(
        executable, ros_context):
    import rclpy

    package, name, namespace, ros_args = NODES[executable]
    command = [str(INSTALL / package / 'lib' / package / executable), '--ros-args', *ros_args]
    first = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    probe = rclpy.create_node('workspace_probe', context=ros_context)
    try:
        assert _wait_for_node(probe, name, namespace, first), f'{executable} did not come up'
        # It answers a parameter request once it runs, i.e. after its own look for another
        # node of its name (two that start together both refuse).
        from rclpy.parameter_client import AsyncParameterClient
        client = AsyncParameterClient(probe, f'{namespace.rstrip("/")}/{name}')
        assert client.wait_for_services(timeout_sec=30.0)
        answer = client.list_parameters()
        executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
        executor.add_node(probe)
        executor.spin_until_future_complete(answer, timeout_sec=30.0)
        executor.remove_node(probe)
        executor.shutdown()
        assert answer.done() and first.poll() is None, first.stdout.read()
        second = subprocess.run(command, capture_output=True, text=True, timeout=60)
        assert second.returncode == 1, second.stdout + second.stderr
        full_name = f'{namespace.rstrip("/")}/{name}'
        assert f'a node named {full_name} already runs' in second.stderr, second.stderr
        assert 'another namespace' in second.stderr and 'Traceback' not in second.stderr
        assert first.poll() is None
        first.send_signal(signal.SIGINT)
        output, _ = first.communicate(timeout=30)
        assert first.returncode == 0, output
    finally:
        probe.destroy_node()
        if first.poll() is None:
            first.kill()
            first.communicate()


def _refused_start(executable, override):
    """Start ``executable`` with ``-p override``; it must refuse in one line: its stderr."""
    package, _, _, ros_args = NODES[executable]
    command = [str(INSTALL / package / 'lib' / package / executable), '--ros-args', *ros_args,
               '-p', override]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stdout + result.stderr
    assert 'Traceback' not in result.stderr, result.stderr
    return result.stderr


# Executable -> a parameter override outside its descriptor's range.
OUT_OF_RANGE = {
    'trajectory': ('radius:=-1.0', 'radius'),
    'axis_sim': ('kpp:=4600.0', 'kpp'),
    'contour_evaluator': ('max_pending_requests:=0', 'max_pending_requests'),
    'ipso_tuner': ('generations:=0', 'generations'),
}


@pytest.mark.parametrize('executable', list(NODES))
def test_node_refuses_an_out_of_range_parameter_at_start_up_in_one_line(executable):
    override, name = OUT_OF_RANGE[executable]
    stderr = _refused_start(executable, override)
    assert 'cannot start' in stderr and name in stderr, stderr


# Executable -> a -p override with a typo in the name, and the declared name it meant.
TYPOS = {
    'trajectory': ('radious:=3.0', 'radius'),
    'axis_sim': ('kppp:=300.0', 'kpp'),
    'contour_evaluator': ('max_pending_request:=4', 'max_pending_requests'),
    'ipso_tuner': ('generation:=3', 'generations'),
}


@pytest.mark.parametrize('executable', list(NODES))
def test_node_refuses_an_undeclared_override_naming_the_closest_parameter(executable):
    override, meant = TYPOS[executable]
    stderr = _refused_start(executable, override)
    typo = override.split(':=')[0]
    assert f'unknown parameter {typo}' in stderr and f'did you mean {meant}?' in stderr, stderr


def test_a_string_parameter_rcl_reads_as_a_boolean_gets_the_quoting_hint():
    command = [str(INSTALL / 'servo_axis_sim' / 'lib' / 'servo_axis_sim' / 'axis_sim'),
               '--ros-args', '-p', 'axis:=y']
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "expecting type 'STRING'" in result.stderr and "-p \"axis:='y'\"" in result.stderr


def test_node_refuses_a_params_file_that_is_not_yaml_in_one_line(tmp_path):
    params_file = tmp_path / 'broken.yaml'
    params_file.write_text('/x/axis_sim:\n  ros__parameters:\n    kpp: [1,\n')
    command = [str(INSTALL / 'servo_axis_sim' / 'lib' / 'servo_axis_sim' / 'axis_sim'),
               '--ros-args', '--params-file', str(params_file)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stdout + result.stderr
    assert 'Traceback' not in result.stderr, result.stderr
    assert 'cannot start' in result.stderr and 'broken.yaml' in result.stderr, result.stderr


def test_interfaces_round_trip_through_a_publisher_and_subscriber(ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from interfaces_msgs.msg import AxisFeedback, PathSetpoint

    node = rclpy.create_node('interfaces_round_trip', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    received = []
    try:
        node.create_subscription(PathSetpoint, 'round_trip', received.append, 10)
        publisher = node.create_publisher(PathSetpoint, 'round_trip', 10)
        sent = PathSetpoint(first_seq=42, sample_period=0.001, radius=10.0, feed=600.0,
                            direction=1, circle_start_seq=500, samples_per_period=6283,
                            period_index=-1, x=[10.0, 9.99], y=[0.0, 0.01],
                            vx=[0.0, -0.1], vy=[10.0, 10.0], ax=[-10.0, -10.0], ay=[0.0, 0.0])
        sent.header.frame_id = 'table'
        deadline = time.monotonic() + 10.0
        while not received and time.monotonic() < deadline:
            publisher.publish(sent)
            executor.spin_once(timeout_sec=0.1)
        assert received, 'no message came back'
        assert received[0] == sent
        assert AxisFeedback.STATUS_TRIPPED == 1
    finally:
        executor.shutdown()
        node.destroy_node()


def test_sources_pass_flake8_at_99_columns():
    result = subprocess.run([sys.executable, '-m', 'flake8', '--max-line-length', '99',
                             'src', 'test', 'scripts'], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_sources_pass_pep257():
    result = subprocess.run([sys.executable, '-m', 'pydocstyle', f'--ignore={PEP257_IGNORE}',
                             'src'], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
