"""
``xy_tune online``: one tuning through the ``Tune`` action in the live node graph.

A Ctrl-C (SIGINT) or SIGTERM does not interrupt whatever callback is running: it is noted, the
goal is canceled, the tuner leaves the gains of ``restore_on_cancel`` on the axes and writes
``result.json`` (``outcome: canceled``, ``final``), then the graph is shut down (exit code 130).
A second signal stops at once. ``--resume RUN_DIR`` starts the graph with the tuner's
``resume: true`` and ``output_dir: RUN_DIR``: the tuning continues from its checkpoint.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any, Iterator

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.action import ActionClient
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from interfaces_msgs.action import Tune
from unique_identifier_msgs.msg import UUID
from xy_tune import outputs
from ipso_tuner.margin_screen import MarginLimits
from ipso_tuner.stopping import StallRule
from xy_tune.graph import InProcessGraph, ProcessGraph, release_context
from xy_tune.graph_description import graph_nodes
from xy_tune_common.names import AXIS_NODES, TRAJECTORY_NODE, TUNER_NODE
from ipso_tuner.run_log import (LAUNCH_NAME, RESULT_NAME, default_run_dir, read_checkpoint,
                                resume_header, with_launch, write_json)
from ipso_tuner.tuner_config import check_bounds_against_axes, load_tuner_config
from xy_tune_common.diagnostics import DIAGNOSTICS_TOPIC
from xy_tune_common.goals import GOAL_ANSWER_GRACE_S, Waiter, spin_for
from xy_tune_common.node_runner import DISCOVERY_SETTLE_S
from xy_tune_common.params_file import join_name
from servo_axis_sim.table_config import default_config_path

SERVER_WAIT_S = 60.0
DISCOVERY_QUIET_S, DISCOVERY_MAX_S = 1.0, 10.0
"""Listening for a graph already running in the table's namespace, after at least the node
runner's discovery wait (:data:`xy_tune_common.node_runner.DISCOVERY_SETTLE_S`): the nodes
seen unchanged for, and at most [s]."""
WARN_LEVEL = ord(DiagnosticStatus.WARN)
RECORDER_NODE = 'xy_tune_recorder'
REAL_TIME_LOSSY_WINDOWS = 3
"""Windows in a row with lost samples after which a real-time tuning stops (the tuner's
``max_lossy_windows``)."""
CANCEL_MARGIN_S = 10.0
"""Added to the longest time the tuner may take to put safe gains back after a cancel [s]."""


class TuneClientNode(Node):
    """
    Send one ``Tune`` goal, print its progress, report trouble.

    Runs in the table's namespace (every name is relative). A node's ``diagnostics`` status
    that turns to WARN or ERROR, or changes its message while there, is printed as one
    warning line (an axis tripped, setpoints lost, windows invalid).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('xy_tune', **kwargs)
        self.action_client = ActionClient(self, Tune, f'{TUNER_NODE}/tune')
        self.progress: outputs.ProgressBar | None = None
        self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 10)
        self._reported: dict[str, tuple[int, str]] = {}
        self.warnings: list[str] = []
        self.result: Tune.Result | None = None
        """The ``Tune`` goal's result, once it came."""

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            level = ord(status.level) if isinstance(status.level, bytes) else int(status.level)
            previous = self._reported.get(status.name)
            self._reported[status.name] = (level, status.message)
            if level >= WARN_LEVEL and previous != (level, status.message):
                self.warn(f'{status.name}: {status.message}')

    def warn(self, text: str) -> None:
        """Print one warning line (above the progress bar) and keep it."""
        self.warnings.append(text)
        line = f'xy_tune online: warning: {text}'
        if self.progress is not None:
            self.progress.message(line)
        else:
            print(line, file=sys.stderr)

    def destroy_node(self) -> None:
        """Destroy the action client too (``Node.destroy_node`` does not)."""
        self.action_client.destroy()
        super().destroy_node()

    def on_feedback(self, feedback_msg: Any) -> None:
        """Advance the progress bar with one evaluation's feedback."""
        feedback = feedback_msg.feedback
        if self.progress is None:
            self.progress = outputs.ProgressBar(feedback.evaluations_total)
        self.progress.update(feedback.evaluations_done, feedback.best_fitness_um * 1e-3)


def _graph_lock_path(namespace: str) -> Path:
    """Return the lock file of a table's graph in ``namespace`` of this host's ROS domain."""
    domain = os.environ.get('ROS_DOMAIN_ID', '0') or '0'
    claim = f'xy_tune-domain{domain}{namespace.replace("/", "_")}.lock'
    return Path(tempfile.gettempdir()) / claim


@contextlib.contextmanager
def _namespace_claimed(namespace: str) -> Iterator[None]:
    """
    Hold this host's claim on ``namespace`` of this ROS domain for a run.

    An exclusive ``flock`` that the kernel drops when the process ends, however it ends, so
    a crash leaves no stale claim. It catches a second run on this host at once; the DDS
    probe (:func:`running_graph`) still covers a graph started on another host, which
    discovery on a loaded machine can miss for seconds (found on a fresh-clone CI run).
    """
    lock_path = _graph_lock_path(namespace)
    with open(lock_path, 'a', encoding='utf-8') as lock_file:
        try:
            fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            nodes = ', '.join(launch.key for launch in graph_nodes(namespace))
            raise ValueError(f'a table\'s graph runs already in namespace {namespace} of this '
                             f'ROS domain on this host (its nodes {nodes}; lock {lock_path}); '
                             f'start this one with another --namespace or ROS_DOMAIN_ID') from None
        yield  # closing the file at the end of the run drops the lock


def running_graph(namespace: str) -> list[str]:
    """
    Return the nodes of a table's graph in ``namespace`` that already run in this domain.

    A probe node in a context of its own listens to the graph until one of those nodes
    shows up, or the list of nodes it sees has not changed for :data:`DISCOVERY_QUIET_S`
    after at least the node runner's ``DISCOVERY_SETTLE_S`` (DDS discovery on one host took
    2-4 s here), and at most :data:`DISCOVERY_MAX_S`.
    """
    expected = {launch.key for launch in graph_nodes(namespace)}
    context = Context()
    rclpy.init(context=context)
    try:
        probe = Node('xy_tune_probe', context=context)
        try:
            start = changed = time.monotonic()
            seen: set[str] = set()
            while True:
                time.sleep(0.05)
                now = time.monotonic()
                names = {join_name(ns, name)
                         for name, ns in probe.get_node_names_and_namespaces()}
                if names & expected:
                    return sorted(names & expected)
                if names != seen:
                    seen, changed = names, now
                if now - start >= DISCOVERY_MAX_S or (
                        now - start >= DISCOVERY_SETTLE_S and now - changed >= DISCOVERY_QUIET_S):
                    return []
        finally:
            probe.destroy_node()
    finally:
        release_context(context)


def _overrides(args: argparse.Namespace, out: Path) -> dict[str, dict[str, Any]]:
    rtf = 0.0 if args.real_time_factor is None else args.real_time_factor
    trajectory: dict[str, Any] = {'real_time_factor': rtf}
    if rtf == 0.0:
        # The simulated machine waits for the tuner: only the samples of the windows are
        # simulated, so the machine time is their count whatever the latencies. Gains act at
        # the pause points whatever the block size, so large blocks only save messages.
        trajectory['pace_by_demand'] = True
        trajectory['samples_per_message'] = outputs.FAST_SAMPLES_PER_MESSAGE
    elif rtf > 1.0:
        # Faster than real time: blocks keep the message rate low; gains then change at block
        # boundaries (every TIMED_SAMPLES_PER_MESSAGE ms of simulated time).
        trajectory['samples_per_message'] = outputs.TIMED_SAMPLES_PER_MESSAGE
    else:
        # Real time: 10 samples per message lost none with a p99 lag of 5 ms at 54 % of one
        # core; one per message took 1.6 cores here (docs/performance.md).
        trajectory['samples_per_message'] = outputs.REAL_TIME_SAMPLES_PER_MESSAGE
    if args.record is not None:
        # The stream starts only once the recorder listens too: the bag holds it from sample 0.
        trajectory['axis_nodes'] = [*AXIS_NODES.values(), RECORDER_NODE]
    # xy_tune writes tuned_params.yaml itself, from the params file (outputs.conclude).
    tuner: dict[str, Any] = {'output_dir': str(out.resolve()), 'write_tuned_params': False}
    if rtf > 0.0:
        # In wall-clock time a graph that falls behind loses samples in every window.
        tuner['max_lossy_windows'] = REAL_TIME_LOSSY_WINDOWS
    if args.resume is not None:
        tuner['resume'] = True
    for name in ('algorithm', 'generations', 'particles', 'seed'):
        value = getattr(args, name)
        if value is not None:
            tuner[name] = value
    for name, parameter in (('min_gain_margin', 'min_gain_margin_db'),
                            ('min_phase_margin', 'min_phase_margin_deg'),
                            ('stop_when_stalled', 'stop_when_stalled'),
                            ('stall_tolerance', 'stall_tolerance')):
        if getattr(args, name) is not None:
            tuner[parameter] = getattr(args, name)
    return {join_name(args.namespace, TRAJECTORY_NODE): trajectory,
            join_name(args.namespace, TUNER_NODE): tuner}


def _tune_once(args: argparse.Namespace, out: Path, params_file: Path) -> dict[str, Any]:
    with outputs.StopRequest() as stop:
        return _tune_in_graph(args, out, params_file, stop)


def _start_graph(args: argparse.Namespace, out: Path, params_file: Path,
                 overrides: dict[str, dict[str, Any]]) -> InProcessGraph | ProcessGraph:
    """Start the table's graph: as processes, or in this process on one executor."""
    if args.processes:
        return ProcessGraph(params_file, overrides, install_base=outputs.install_base(),
                            log_dir=out / 'node_logs', namespace=args.namespace)
    # rclpy's C++ EventsExecutor, as the data-plane nodes spin in their own processes: in one
    # process the Python executor's wait-set work per spin was most of the run's time
    # (README, "Performance").
    return InProcessGraph(params_file, overrides, quiet=not args.verbose,
                          quiet_tuner=sys.stderr.isatty(), namespace=args.namespace,
                          executor_class=EventsExecutor)


def _send_tune_goal(graph: InProcessGraph | ProcessGraph, client: TuneClientNode,
                    args: argparse.Namespace, stop: outputs.StopRequest) -> tuple[Any, Any]:
    """Send the ``Tune`` goal once the tuner serves it; return its handle and result future."""
    wait = client.action_client.wait_for_server
    if not _spin_until(graph, lambda: wait(timeout_sec=0.0) or stop(), SERVER_WAIT_S):
        raise RuntimeError(f'the {join_name(args.namespace, TUNER_NODE)}/tune action server '
                           f'did not come up')
    if stop():
        raise stop.interrupted()
    goal = Tune.Goal(algorithm=args.algorithm or '', generations=args.generations or 0,
                     particles=args.particles or 0)
    if args.seed is not None:
        goal.seed = args.seed
    # The tuner's answer can be lost (a service's first reply can be, on Fast DDS, while the
    # server has not yet matched the client's reply reader): the shared waits recover the
    # goal by its id from its feedback or its result.
    sending = graph.executor.create_task(Waiter(client, warn=client.warn).send_goal(
        client.action_client, Tune, goal, UUID(uuid=list(uuid.uuid4().bytes)),
        SERVER_WAIT_S, stop, feedback_callback=client.on_feedback))
    graph.spin_until(sending, timeout_sec=SERVER_WAIT_S + GOAL_ANSWER_GRACE_S, stop=stop)
    if stop():
        raise stop.interrupted()
    handle, result_future = sending.result() if sending.done() else (None, None)
    if handle is None:
        raise RuntimeError(f'the tuner did not answer the Tune goal within {SERVER_WAIT_S} s')
    if not handle.accepted:
        raise RuntimeError('the tuner refused the Tune goal (is a tuning already running?)')
    return handle, result_future


def _await_tuning(graph: InProcessGraph | ProcessGraph, client: TuneClientNode, handle: Any,
                  result_future: Any, args: argparse.Namespace, stop: outputs.StopRequest,
                  cancel_wait: float) -> None:
    """
    Spin until the goal's result is in ``client.result``; cancel it on Ctrl-C or the timeout.

    A canceled goal's result (the tuner leaves safe gains first) is awaited up to
    ``cancel_wait`` and kept too; then the interrupt or the timeout is raised.
    """
    respawns = 0

    def stop_or_report_respawns() -> bool:
        nonlocal respawns
        total = sum(getattr(graph, 'respawns', {}).values())
        if total > respawns:
            respawns = total
            client.warn(f'node processes respawned {total} time(s) in all: '
                        f'{getattr(graph, "respawns", {})}')
        return stop()
    try:
        graph.spin_until(result_future, timeout_sec=args.timeout or None,
                         stop=stop_or_report_respawns)
        if stop():
            raise stop.interrupted()
        if not result_future.done():
            raise TimeoutError(f'the tuning did not finish within {args.timeout} s')
    except (KeyboardInterrupt, TimeoutError):
        # Cancel so the tuner leaves safe gains on the axes, then report what happened.
        graph.spin_until(handle.cancel_goal_async(), timeout_sec=cancel_wait)
        graph.spin_until(result_future, timeout_sec=cancel_wait)
        if result_future.done():
            client.result = result_future.result().result
            print(f'xy_tune online: {client.result.message}')
        raise
    finally:
        if client.progress is not None:
            client.progress.close()
    client.result = result_future.result().result


def _tune_in_graph(args: argparse.Namespace, out: Path, params_file: Path,
                   stop: outputs.StopRequest) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    overrides = _overrides(args, out)
    cancel_wait = _cancel_wait_s(params_file, args.namespace)
    start = time.monotonic()
    graph = _start_graph(args, out, params_file, overrides)
    recorder = None
    client = TuneClientNode(context=graph.context, namespace=args.namespace)
    record = None
    try:
        graph.add_node(client)
        if args.record is not None:
            from xy_tune.bag_recorder import BagRecorder
            recorder_node = Node(RECORDER_NODE, namespace=args.namespace, context=graph.context)
            recorder = BagRecorder(recorder_node, args.record)
            graph.add_node(recorder_node)
        handle, result_future = _send_tune_goal(graph, client, args, stop)
        _await_tuning(graph, client, handle, result_future, args, stop, cancel_wait)
    finally:
        if recorder is not None:
            recorder.close()
            recorder_node.destroy_node()
        client.destroy_node()
        graph.shutdown()
        # Also for a run canceled by Ctrl-C or its timeout, or aborted: the run's record says
        # where and how it ran (apply and report read the namespace from it).
        if client.result is not None and (out / RESULT_NAME).exists():
            try:
                record = _write_launch_record(out, args, overrides, params_file,
                                              time.monotonic() - start, client.warnings)
            except (OSError, ValueError) as error:
                if client.result.outcome == Tune.Result.OUTCOME_SUCCEEDED:
                    raise
                # Never instead of why the run ended (the interrupt, the timeout, the abort).
                print(f'xy_tune online: warning: {LAUNCH_NAME} not written: {error}',
                      file=sys.stderr)
    if client.result.outcome != Tune.Result.OUTCOME_SUCCEEDED:
        raise RuntimeError(f'the tuning did not succeed: {client.result.message}')
    if record is None:
        raise RuntimeError(f'the tuner ended without a {RESULT_NAME} in {out}')
    return record


def _write_launch_record(out: Path, args: argparse.Namespace,
                         overrides: dict[str, dict[str, Any]], params_file: Path, wall: float,
                         warnings: list[str]) -> dict[str, Any]:
    """
    Write ``launch.json``, what the tuner does not know; return the run's whole record.

    The graph (processes or in-process), the real-time factor, this command's wall time
    (graph start-up included), its warnings and the model margins of the run's gains on the
    simulated table (:func:`ipso_tuner.run_log.read_result` merges them with ``result.json``,
    which stays as the tuner wrote it).
    """
    namespace = args.namespace
    table = outputs.check_params_file(params_file, namespace)
    result = json.loads((out / RESULT_NAME).read_text(encoding='utf-8'))
    launch = {'graph': 'processes' if args.processes else 'in-process',
              'real_time_factor': overrides[join_name(namespace, TRAJECTORY_NODE)][
                  'real_time_factor'],
              'command_wall_time_s': wall, 'warnings': warnings,
              'model_margins': outputs.model_margins(result, table)}
    write_json(out / LAUNCH_NAME, launch)
    return with_launch(result, launch)


def _cancel_wait_s(params_file: Path, namespace: str) -> float:
    """Return how long to wait for the tuner to end a canceled goal [s]."""
    # The tuner stops within a poll period, then sets the final gains on both axes (each set
    # waited for up to service_timeout, retried until reconnect_timeout) and resets the trips.
    settings = load_tuner_config(params_file, namespace).settings
    return settings.reconnect_timeout + 4.0 * settings.service_timeout + CANCEL_MARGIN_S


def _spin_until(graph: InProcessGraph | ProcessGraph, condition: Any, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        spin_for(graph.executor, 0.1)
    return bool(condition())


def run(args: argparse.Namespace) -> int:
    """Run ``xy_tune online``; return the exit code."""
    params_file = args.params_file or default_config_path()
    table = outputs.check_params_file(params_file, args.namespace)
    config = load_tuner_config(params_file, args.namespace)
    check_bounds_against_axes(config, {'x': table.x, 'y': table.y})
    MarginLimits.chosen(config.settings, args.min_gain_margin, args.min_phase_margin)
    StallRule.chosen(config.settings, args.stop_when_stalled, args.stall_tolerance)
    if args.real_time_factor and not args.processes:
        # One executor for the four nodes cannot keep a timed stream here: in a measurement it
        # lost about 3 700 of 6 283 samples of every window and ended "none feasible" after 73 s.
        raise ValueError(f'--real-time-factor {args.real_time_factor:g} runs the table in '
                         f'wall-clock time, which the graph in one process cannot hold on '
                         f'this machine (it lost most samples of every window): add '
                         f'--processes (each node its own process), or use --fast')
    out = args.resume or args.out or default_run_dir()
    if args.resume is not None:
        resume_header(args.resume)
    else:
        outputs.check_new_run_dir(out)
    if sys.stderr.isatty() and not args.processes:
        # The nodes' log lines (rcutils prints them itself) start by erasing the progress
        # bar's line: each goes above the bar, which the next update draws again. Set before
        # rclpy's logging starts (the probe's init below).
        os.environ.setdefault('RCUTILS_CONSOLE_OUTPUT_FORMAT',
                              '\r\033[K[{severity}] [{time}] [{name}]: {message}')
    with _namespace_claimed(args.namespace):
        return _run_claimed(args, out, params_file)


def _run_claimed(args: argparse.Namespace, out: Path, params_file: Path) -> int:
    """Run ``xy_tune online`` once this host's claim on the namespace is held."""
    variants = [args.algorithm or 'ipso']
    if args.compare:
        variants.append('pso' if variants[0] == 'ipso' else 'ipso')
    bags = [None if args.record is None else
            args.record if index == 0 else args.record.with_name(f'{args.record.name}_{variant}')
            for index, variant in enumerate(variants)]
    # The paths first: a refusal needs no look at the graph (which takes seconds).
    for bag in bags:
        if bag is not None:
            outputs.check_new_path(bag, '--record')
    running = running_graph(args.namespace)
    if running:
        raise ValueError(f'a table\'s graph runs already in namespace {args.namespace} of this '
                         f'ROS domain (found {", ".join(running)}); start this one with another '
                         f'--namespace or ROS_DOMAIN_ID')
    results = []
    for index, variant in enumerate(variants):
        run_args = argparse.Namespace(**{**vars(args), 'algorithm': variant})
        run_out = out if index == 0 else out / f'compare_{variant}'
        run_args.record = bags[index]
        if index > 0:
            run_args.resume = None
        try:
            results.append(_tune_once(run_args, run_out, params_file))
        except (RuntimeError, TimeoutError) as error:
            try:
                checkpoint = read_checkpoint(run_out)
            except ValueError:  # half written by a killed node: nothing sure to continue
                checkpoint = None
            # A run that ended before any evaluation (e.g. refused by the margin limits)
            # has nothing to continue.
            hint = f'; continue it with --resume {run_out}' \
                if checkpoint is not None and checkpoint['log']['evaluations'] else ''
            print(f'xy_tune online: error: {error} (run directory {run_out}{hint})',
                  file=sys.stderr)
            return 1
        outputs.print_run_line(variant, results[-1])
    return outputs.conclude(out, results, params_file, figures=not args.no_figures)
