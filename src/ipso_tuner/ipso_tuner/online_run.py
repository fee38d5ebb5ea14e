"""``xy_tune online``: one tuning through the ``Tune`` action in the live node graph."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from interfaces_msgs.action import Tune
from interfaces_msgs.msg import ContourResult
from ipso_tuner import outputs
from ipso_tuner.graph import InProcessGraph, ProcessGraph
from servo_axis_sim.table_config import default_config_path

SERVER_WAIT_S = 60.0
CANCEL_WAIT_S = 60.0


class TuneClientNode(Node):
    """Send one ``Tune`` goal, print its progress and track the simulated time."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('xy_tune', **kwargs)
        self.action_client = ActionClient(self, Tune, '/ipso_tuner/tune')
        self.last_sim_time_s = 0.0
        self.progress: outputs.ProgressBar | None = None
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(ContourResult, '/contour_result', self._on_result, qos)

    def _on_result(self, msg: ContourResult) -> None:
        stamp = msg.header.stamp
        self.last_sim_time_s = max(self.last_sim_time_s, stamp.sec + stamp.nanosec * 1e-9)

    def on_feedback(self, feedback_msg: Any) -> None:
        """Advance the progress bar with one evaluation's feedback."""
        feedback = feedback_msg.feedback
        if self.progress is None:
            self.progress = outputs.ProgressBar(feedback.evaluations_total)
        self.progress.update(feedback.evaluations_done, feedback.best_fitness)


def _overrides(args: argparse.Namespace, out: Path) -> dict[str, dict[str, Any]]:
    rtf = 0.0 if args.real_time_factor is None else args.real_time_factor
    trajectory: dict[str, Any] = {'real_time_factor': rtf}
    if rtf == 0.0 or rtf > 1.0:
        # Fast mode: blocks of samples per message keep the message rate low; gains then change
        # at block boundaries (every FAST_SAMPLES_PER_MESSAGE ms of simulated time).
        trajectory['samples_per_message'] = outputs.FAST_SAMPLES_PER_MESSAGE
    tuner: dict[str, Any] = {'output_dir': str(out.resolve())}
    for name in ('algorithm', 'generations', 'particles', 'seed'):
        value = getattr(args, name)
        if value is not None:
            tuner[name] = value
    return {'/trajectory': trajectory, '/ipso_tuner': tuner}


def _tune_once(args: argparse.Namespace, out: Path, params_file: Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    overrides = _overrides(args, out)
    start = time.monotonic()
    if args.processes:
        graph: InProcessGraph | ProcessGraph = ProcessGraph(
            params_file, overrides, install_base=outputs.install_base(),
            log_dir=out / 'node_logs')
    else:
        graph = InProcessGraph(params_file, overrides)
    recorder = None
    client = TuneClientNode(context=graph.context)
    try:
        graph.add_node(client)
        if args.record is not None:
            from ipso_tuner.bag_recorder import BagRecorder
            recorder_node = Node('xy_tune_recorder', context=graph.context)
            recorder = BagRecorder(recorder_node, args.record)
            graph.add_node(recorder_node)
        wait = client.action_client.wait_for_server
        if not _spin_until(graph, lambda: wait(timeout_sec=0.0), SERVER_WAIT_S):
            raise RuntimeError('the /ipso_tuner/tune action server did not come up')
        goal = Tune.Goal(algorithm=args.algorithm or '', generations=args.generations or 0,
                         particles=args.particles or 0,
                         seed=-1 if args.seed is None else args.seed)
        goal_future = client.action_client.send_goal_async(
            goal, feedback_callback=client.on_feedback)
        graph.spin_until(goal_future)
        handle = goal_future.result()
        if handle is None or not handle.accepted:
            raise RuntimeError('the tuner refused the Tune goal (is a tuning already running?)')
        result_future = handle.get_result_async()
        try:
            graph.spin_until(result_future, timeout_sec=args.timeout or None)
            if not result_future.done():
                raise TimeoutError(f'the tuning did not finish within {args.timeout} s')
        except (KeyboardInterrupt, TimeoutError):
            # Cancel so the tuner leaves safe gains on the axes, then report what happened.
            cancel = handle.cancel_goal_async()
            graph.spin_until(cancel, timeout_sec=CANCEL_WAIT_S)
            graph.spin_until(result_future, timeout_sec=CANCEL_WAIT_S)
            raise
        finally:
            if client.progress is not None:
                client.progress.close()
        action_result = result_future.result().result
    finally:
        if recorder is not None:
            recorder.close()
            recorder_node.destroy_node()
        client.destroy_node()
        graph.shutdown()
    wall = time.monotonic() - start
    if action_result.outcome != Tune.Result.OUTCOME_SUCCEEDED:
        raise RuntimeError(f'the tuning did not succeed: {action_result.message}')
    result = json.loads((out / 'result.json').read_text())
    result.update(mode='online', wall_time_s=wall, simulated_time_s=client.last_sim_time_s,
                  graph='processes' if args.processes else 'in-process',
                  real_time_factor=overrides['/trajectory']['real_time_factor'])
    outputs.write_json(out / 'result.json', result)
    return result


def _spin_until(graph: InProcessGraph | ProcessGraph, condition: Any, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        graph.executor.spin_once(timeout_sec=0.1)
    return bool(condition())


def run(args: argparse.Namespace) -> int:
    """Run ``xy_tune online``; return the exit code."""
    params_file = args.params_file or default_config_path()
    outputs.check_params_file(params_file)
    out = args.out or outputs.default_run_dir()
    variants = [args.algorithm or 'ipso']
    if args.compare:
        variants.append('pso' if variants[0] == 'ipso' else 'ipso')
    results = []
    for index, variant in enumerate(variants):
        run_args = argparse.Namespace(**{**vars(args), 'algorithm': variant})
        run_out = out if index == 0 else out / f'compare_{variant}'
        if index > 0 and args.record is not None:
            run_args.record = args.record.with_name(args.record.name + f'_{variant}')
        results.append(_tune_once(run_args, run_out, params_file))
        best = results[-1]['best']['fitness_mm']
        print(f'{variant}: best fitness {best:.6g} mm after {results[-1]["evaluations"]} '
              f'evaluations, {results[-1]["wall_time_s"]:.1f} s wall '
              f'({results[-1]["simulated_time_s"]:.1f} s simulated)')
    if not args.no_figures:
        outputs.finish_run(out, results[0], params_file,
                           compare=results[1] if len(results) > 1 else None)
    outputs.print_summary(out, results[0])
    return 0 if all(math.isfinite(r['best']['fitness_mm'] or math.nan) for r in results) else 1
