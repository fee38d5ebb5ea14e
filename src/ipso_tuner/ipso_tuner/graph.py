"""
Bring up the whole node graph, in one process or as one OS process per node.

What a launch file would do in a real ROS install: the trajectory, both axis simulators, the
contour evaluator and the tuner, each given the same ``--ros-args`` (namespace, params file,
parameter overrides) as ``ros2 run`` would. :class:`InProcessGraph` constructs the node classes
in one ``Context`` on one executor; :class:`ProcessGraph` starts the installed executables.
"""

from __future__ import annotations

import ctypes
import dataclasses
import importlib
import os
import signal
import subprocess
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node

PR_SET_PDEATHSIG = 1  # prctl option, <linux/prctl.h>


@dataclasses.dataclass(frozen=True)
class NodeLaunch:
    """
    How to start one node of the graph.

    Parameters
    ----------
    package, executable : str
        Where ``ros2 run`` finds it (``install/<package>/lib/<package>/<executable>``).
    node_class : str
        ``module:Class`` of the Node subclass, for the in-process graph.
    key : str
        The node's full name, e.g. ``/x/axis_sim``; also the key of parameter overrides.
    namespace : str
        Namespace the node is started in.
    arguments : tuple of str
        Extra ROS arguments (parameters that select the node's role).

    """

    package: str
    executable: str
    node_class: str
    key: str
    namespace: str = '/'
    arguments: tuple[str, ...] = ()


GRAPH_NODES = (
    NodeLaunch('servo_axis_sim', 'trajectory', 'servo_axis_sim.trajectory_node:TrajectoryNode',
               '/trajectory'),
    NodeLaunch('servo_axis_sim', 'axis_sim', 'servo_axis_sim.axis_sim_node:AxisSimNode',
               '/x/axis_sim', '/x', ('-p', "axis:='x'")),
    NodeLaunch('servo_axis_sim', 'axis_sim', 'servo_axis_sim.axis_sim_node:AxisSimNode',
               '/y/axis_sim', '/y', ('-p', "axis:='y'")),
    NodeLaunch('contour_eval', 'contour_evaluator',
               'contour_eval.contour_evaluator_node:ContourEvaluatorNode', '/contour_evaluator'),
    NodeLaunch('ipso_tuner', 'ipso_tuner', 'ipso_tuner.ipso_tuner_node:IpsoTunerNode',
               '/ipso_tuner'),
)


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_format_value(v) for v in value) + ']'
    return str(value)


def ros_arguments(launch: NodeLaunch, params_file: Path | None,
                  overrides: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """
    Return the ``--ros-args ...`` list that starts ``launch`` as ``ros2 run`` would.

    Parameters
    ----------
    launch : NodeLaunch
        The node.
    params_file : Path or None
        A ROS 2 parameters YAML given to every node.
    overrides : Mapping
        Node key (e.g. ``'/trajectory'``) -> parameter name -> value, applied after the file.

    Returns
    -------
    list of str

    """
    args = ['--ros-args']
    if launch.namespace != '/':
        args += ['-r', f'__ns:={launch.namespace}']
    args += list(launch.arguments)
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for name, value in overrides.get(launch.key, {}).items():
        args += ['-p', f'{name}:={_format_value(value)}']
    return args


class InProcessGraph:
    """
    All graph nodes in one process, one ``Context`` and one executor.

    Parameters
    ----------
    params_file : Path or None
        ROS 2 parameters YAML for every node.
    overrides : Mapping
        Per-node parameter overrides (see :func:`ros_arguments`).
    executor_class : type
        The executor to spin (SingleThreadedExecutor by default).

    """

    def __init__(self, params_file: Path | None, overrides: Mapping[str, Mapping[str, Any]],
                 *, executor_class: type[Executor] = SingleThreadedExecutor) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = executor_class(context=self.context)
        self.nodes: list[Node] = []
        try:
            for launch in GRAPH_NODES:
                module_name, class_name = launch.node_class.split(':')
                node_class = getattr(importlib.import_module(module_name), class_name)
                node = node_class(context=self.context,
                                  cli_args=ros_arguments(launch, params_file, overrides))
                self.nodes.append(node)
                self.executor.add_node(node)
        except BaseException:
            self.shutdown()
            raise

    def add_node(self, node: Node) -> None:
        """Spin another node (a client, a recorder) on the graph's executor."""
        self.executor.add_node(node)

    def spin_until(self, future: rclpy.task.Future, timeout_sec: float | None = None) -> None:
        """Spin the graph until ``future`` is done."""
        self.executor.spin_until_future_complete(future, timeout_sec=timeout_sec)

    def shutdown(self) -> None:
        """Destroy every node, the executor and the context."""
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        self.nodes.clear()
        self.context.try_shutdown()


def _terminate_with_parent() -> None:
    """In the child before exec: get SIGTERM if the parent dies, so no node is orphaned."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


class ProcessGraph:
    """
    Every graph node as its own OS process, started from the installed executables.

    The calling process keeps its own ``Context`` and executor for the client nodes it adds.

    Parameters
    ----------
    params_file, overrides
        As for :class:`InProcessGraph`.
    install_base : Path
        The colcon install directory (``install/``).
    log_dir : Path
        Each node's stdout/stderr goes to ``<log_dir>/<node>.log``.

    """

    def __init__(self, params_file: Path | None, overrides: Mapping[str, Mapping[str, Any]],
                 *, install_base: Path, log_dir: Path) -> None:
        self.processes: dict[str, subprocess.Popen] = {}
        self._logs = []
        log_dir.mkdir(parents=True, exist_ok=True)
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        try:
            for launch in GRAPH_NODES:
                self.start(launch, params_file, overrides, install_base, log_dir)
        except BaseException:
            self.shutdown()
            raise

    def start(self, launch: NodeLaunch, params_file: Path | None,
              overrides: Mapping[str, Mapping[str, Any]], install_base: Path,
              log_dir: Path) -> subprocess.Popen:
        """Start (or restart) one node's process."""
        executable = install_base / launch.package / 'lib' / launch.package / launch.executable
        log = open(log_dir / (launch.key.strip('/').replace('/', '_') + '.log'), 'a')
        self._logs.append(log)
        process = subprocess.Popen(
            [str(executable), *ros_arguments(launch, params_file, overrides)],
            stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ),
            preexec_fn=_terminate_with_parent)
        self.processes[launch.key] = process
        return process

    def add_node(self, node: Node) -> None:
        """Spin a client node in this process."""
        self.executor.add_node(node)

    def spin_until(self, future: rclpy.task.Future, timeout_sec: float | None = None) -> None:
        """Spin the local client nodes until ``future`` is done; fail if a node process died."""
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        while not done.is_set():
            self.executor.spin_once(timeout_sec=0.2)
            dead = [key for key, p in self.processes.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f'node process(es) exited: {", ".join(dead)}')

    def shutdown(self, timeout: float = 20.0) -> None:
        """
        SIGINT the node processes one by one, kill what does not exit; close the context.

        The trajectory goes first and is waited for: once the data stops, no node is inside
        a ``take`` when its SIGINT arrives.
        """
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for log in self._logs:
            log.close()
        self.executor.shutdown()
        self.context.try_shutdown()

    def exit_codes(self) -> dict[str, int | None]:
        """Return each node process's exit code (None while it runs)."""
        return {key: process.poll() for key, process in self.processes.items()}
