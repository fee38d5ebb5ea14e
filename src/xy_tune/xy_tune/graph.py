"""
Bring up the whole node graph, in one process or as one OS process per node.

What the launch file ``launch/xy_tune.launch.py`` does in a real ROS install, from the same
description (:func:`xy_tune.graph_description.graph_nodes`): the trajectory, both axis
simulators, the contour evaluator and the tuner of one table's namespace, each given the same
``--ros-args`` (namespace, role parameters, remappings, params file, parameter overrides) as
``ros2 run`` would. :class:`InProcessGraph` constructs the node classes in one ``Context`` on
one executor; :class:`ProcessGraph` starts the installed executables.
"""

from __future__ import annotations

import ctypes
import gc
import importlib
import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.logging import LoggingSeverity
from rclpy.node import Node

from xy_tune.graph_description import NodeLaunch, graph_nodes, role_arguments
from xy_tune_common.goals import spin_for
from xy_tune_common.names import TUNER_NODE

PR_SET_PDEATHSIG = 1  # prctl option, <linux/prctl.h>
MAX_RESPAWNS = 5
"""Restarts of one ``respawn`` node before its exit is an error (no endless crash loop)."""


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        # rcl reads a -p value as YAML: unquoted, 'off' would be the boolean false and '5' an
        # integer. A JSON string is a quoted YAML string.
        return json.dumps(value)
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
        Node key (its fully qualified name, e.g. ``'/trajectory'``) -> parameter name ->
        value, applied after the file and the node's role parameters.

    Returns
    -------
    list of str

    """
    args = ['--ros-args']
    if launch.namespace != '/':
        args += ['-r', f'__ns:={launch.namespace}']
    for source, target in launch.remappings:
        args += ['-r', f'{source}:={target}']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    args += role_arguments(launch)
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
    quiet : bool
        Log only warnings and errors of every node but the tuner (whose one line per
        generation is the run's progress): in one process they all share the console.
    quiet_tuner : bool
        With ``quiet``, the tuner too (when a progress bar on a terminal shows the progress,
        its lines would break the bar).
    namespace : str
        The table's namespace.
    only : collection of str, optional
        Bring up only the nodes of these keys (``NodeLaunch.key``, e.g. ``/x/axis_sim``).

    """

    def __init__(self, params_file: Path | None, overrides: Mapping[str, Mapping[str, Any]],
                 *, executor_class: type[Executor] = SingleThreadedExecutor,
                 quiet: bool = False, quiet_tuner: bool = False,
                 namespace: str = '/', only: Collection[str] | None = None) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = executor_class(context=self.context)
        self.nodes: list[Node] = []
        try:
            for launch in graph_nodes(namespace):
                if only is not None and launch.key not in only:
                    continue
                module_name, class_name = launch.node_class.split(':')
                node_class = getattr(importlib.import_module(module_name), class_name)
                node = node_class(context=self.context,
                                  cli_args=ros_arguments(launch, params_file, overrides))
                if quiet and (launch.name != TUNER_NODE or quiet_tuner):
                    node.get_logger().set_level(LoggingSeverity.WARN)
                self.nodes.append(node)
                self.executor.add_node(node)
        except BaseException:
            self.shutdown()
            raise

    def add_node(self, node: Node) -> None:
        """Spin another node (a client, a recorder) on the graph's executor."""
        self.executor.add_node(node)

    def spin_until(self, future: rclpy.task.Future, timeout_sec: float | None = None,
                   stop: Callable[[], bool] | None = None) -> None:
        """Spin the graph until ``future`` is done, ``timeout_sec`` passed or ``stop()``."""
        _spin(self.executor, future, timeout_sec, stop, lambda: None)

    def shutdown(self) -> None:
        """Destroy every node, the executor and the context."""
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        self.nodes.clear()
        release_context(self.context)


def release_context(context: Context) -> None:
    """
    Shut ``context`` down and free its DDS participant now.

    rclpy keeps the participant (its UDP ports and its participant index on this host) until
    the context is destroyed, which reference cycles can put off indefinitely. A process that
    starts graph after graph (a test session) then holds dozens of participants, and new
    processes get participant indices past the localhost discovery range: their discovery
    silently fails (seen as a tuner that never receives its goal).
    """
    context.try_shutdown()
    gc.collect()
    context.destroy()


def _spin(executor: Executor, future: rclpy.task.Future, timeout_sec: float | None,
          stop: Callable[[], bool] | None, check: Callable[[], None]) -> None:
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
    while not done.is_set() and not (stop is not None and stop()):
        if deadline is not None and time.monotonic() >= deadline:
            return
        spin_for(executor, 0.1, future)
        check()


def _terminate_with_parent() -> None:
    """In the child before exec: get SIGTERM if the parent dies, so no node is orphaned."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


class ProcessGraph:
    """
    Every graph node as its own OS process, started from the installed executables.

    The calling process keeps its own ``Context`` and executor for the client nodes it adds.
    The children run in their own session, so a Ctrl-C at the terminal reaches only the
    calling process (which then ends the tuning in order); they get SIGTERM if it dies.
    A node launched with ``respawn`` is started again whenever :meth:`spin_until` finds it
    exited; any other node's exit is an error.

    Parameters
    ----------
    params_file, overrides
        As for :class:`InProcessGraph`.
    install_base : Path
        The colcon install directory (``install/``).
    log_dir : Path
        Each node's stdout/stderr goes to ``<log_dir>/<node>.log``.
    namespace : str
        The table's namespace.

    """

    def __init__(self, params_file: Path | None, overrides: Mapping[str, Mapping[str, Any]],
                 *, install_base: Path, log_dir: Path, namespace: str = '/') -> None:
        self.processes: dict[str, subprocess.Popen] = {}
        self.respawns: dict[str, int] = {}
        self._launches: dict[str, tuple] = {}
        self._logs = []
        log_dir.mkdir(parents=True, exist_ok=True)
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        try:
            for launch in graph_nodes(namespace):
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
            preexec_fn=_terminate_with_parent, start_new_session=True)
        self.processes[launch.key] = process
        self._launches[launch.key] = (launch, params_file, overrides, install_base, log_dir)
        return process

    def check_processes(self) -> None:
        """Start exited ``respawn`` nodes again; raise if any other node process exited."""
        dead = [key for key, p in self.processes.items() if p.poll() is not None]
        for key in dead:
            launch = self._launches[key][0]
            if not launch.respawn or self.respawns.get(key, 0) >= MAX_RESPAWNS:
                raise RuntimeError(f'node process(es) exited: {", ".join(dead)}')
        for key in dead:
            self.respawns[key] = self.respawns.get(key, 0) + 1
            self.start(*self._launches[key])

    def add_node(self, node: Node) -> None:
        """Spin a client node in this process."""
        self.executor.add_node(node)

    def spin_until(self, future: rclpy.task.Future, timeout_sec: float | None = None,
                   stop: Callable[[], bool] | None = None) -> None:
        """
        Spin the local client nodes until ``future`` is done, ``timeout_sec`` or ``stop()``.

        Exited ``respawn`` nodes are started again; another node's exit raises RuntimeError.
        """
        _spin(self.executor, future, timeout_sec, stop, self.check_processes)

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
        release_context(self.context)

    def exit_codes(self) -> dict[str, int | None]:
        """Return each node process's exit code (None while it runs)."""
        return {key: process.poll() for key, process in self.processes.items()}
