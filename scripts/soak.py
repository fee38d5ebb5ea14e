#!/usr/bin/env python3
"""
Soak test: the whole graph as processes, in real time, for a long time (not part of CI).

Starts trajectory, both axes, the evaluator and the tuner as OS processes (``ProcessGraph``,
what ``xy_tune online --processes`` starts) with ``real_time_factor: 1``, sends one ``Tune``
goal (the paper's 50 x 6 on the tuning circle of the params file lasts about half an hour in
real time) and, for ``--duration`` seconds, samples every ``--sample-period`` seconds the
resident set size and CPU share of every node process (from ``/proc``), and counts on the
topics: setpoint and feedback samples received and missing (gaps in the sample index), periodic
contour results valid / invalid (with the reasons) and circle periods never reported.

Writes ``<out>/soak_samples.csv`` (one row per process per sample) and ``<out>/soak.json``
(summary). Run it in the background, e.g.::

    source env.sh
    nohup python scripts/soak.py --duration 1860 --out runs/soak > runs/soak.log 2>&1 &

Every DDS process must be isolated: run with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_DOMAIN_ID`` of your own.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import os
import signal
import time
from pathlib import Path

from interfaces_msgs.action import Tune
from interfaces_msgs.msg import AxisFeedback, ContourResult, PathSetpoint
from ipso_tuner.run_log import write_json
from xy_tune import outputs
from xy_tune.graph import ProcessGraph
from rclpy.action import ActionClient
from rclpy.node import Node
from servo_axis_sim.table_config import default_config_path
from xy_tune_common.qos import DATA_QOS

CLOCK_TICKS = os.sysconf('SC_CLK_TCK')
PAGE_BYTES = os.sysconf('SC_PAGE_SIZE')


class StreamCounter:
    """Samples received and missing on one block stream (gaps in ``first_seq``)."""

    def __init__(self) -> None:
        self.samples = 0
        self.missing = 0
        self.gaps = 0
        self.duplicates = 0
        self._next: int | None = None

    def add(self, first_seq: int, count: int) -> None:
        """Count one block of ``count`` samples starting at sample ``first_seq``."""
        if self._next is not None:
            if first_seq > self._next:
                self.missing += first_seq - self._next
                self.gaps += 1
            elif first_seq < self._next:
                self.duplicates += 1
                return
        self.samples += count
        self._next = first_seq + count

    def summary(self) -> dict[str, int]:
        """Return the counts."""
        return {'samples': self.samples, 'missing_samples': self.missing, 'gaps': self.gaps,
                'duplicate_blocks': self.duplicates}


class SoakMonitor(Node):
    """Count the data streams and the periodic results; drive one tuning."""

    def __init__(self, **kwargs) -> None:
        super().__init__('soak_monitor', **kwargs)
        self.streams = {name: StreamCounter() for name in ('setpoint', 'x', 'y')}
        self.periods_valid = 0
        self.periods_invalid = 0
        self.invalid_reasons: collections.Counter[str] = collections.Counter()
        self.periods_missed = 0
        self.requested = {'valid': 0, 'invalid': 0}
        self._last_period: int | None = None
        self.create_subscription(PathSetpoint, '/path_setpoint', self._on_setpoint, DATA_QOS)
        for axis in ('x', 'y'):
            self.create_subscription(AxisFeedback, f'/{axis}/axis_feedback',
                                     lambda m, a=axis: self._on_feedback(a, m), DATA_QOS)
        self.create_subscription(ContourResult, '/contour_result', self._on_result, DATA_QOS)
        self.action = ActionClient(self, Tune, '/ipso_tuner/tune')
        self.evaluations = 0
        self.best_fitness = float('nan')

    def _on_setpoint(self, message: PathSetpoint) -> None:
        self.streams['setpoint'].add(message.first_seq, len(message.x))

    def _on_feedback(self, axis: str, message: AxisFeedback) -> None:
        self.streams[axis].add(message.first_seq, len(message.feedback_position))

    def _on_result(self, message: ContourResult) -> None:
        if message.window_id != 0:
            self.requested['valid' if message.valid else 'invalid'] += 1
            return
        if message.period_index < 0:
            return
        if self._last_period is not None and message.period_index > self._last_period + 1:
            self.periods_missed += message.period_index - self._last_period - 1
        self._last_period = message.period_index
        if message.valid:
            self.periods_valid += 1
        else:
            self.periods_invalid += 1
            self.invalid_reasons[message.reason.split(':')[0]] += 1

    def on_feedback(self, message) -> None:
        """Track the tuning's progress."""
        self.evaluations = message.feedback.evaluations_done
        self.best_fitness = message.feedback.best_fitness


def _process_sample(pid: int) -> tuple[float, int]:
    """Return (CPU seconds used, RSS bytes) of process ``pid``."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
    rss = int(Path(f'/proc/{pid}/statm').read_text().split()[1]) * PAGE_BYTES
    return cpu_s, rss


def main() -> int:
    """Run the soak; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=1860.0, help='wall seconds')
    parser.add_argument('--sample-period', type=float, default=10.0, help='wall seconds')
    parser.add_argument('--samples-per-message', type=int, default=10)
    parser.add_argument('--params-file', type=Path, default=None)
    parser.add_argument('--generations', type=int, default=50)
    parser.add_argument('--particles', type=int, default=6)
    parser.add_argument('--out', type=Path, default=Path('runs') / 'soak')
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    params_file = args.params_file or default_config_path()
    overrides = {'/trajectory': {'real_time_factor': 1.0,
                                 'samples_per_message': args.samples_per_message},
                 '/ipso_tuner': {'output_dir': str((args.out / 'tuning').resolve()),
                                 'generations': args.generations,
                                 'particles': args.particles}}
    graph = ProcessGraph(params_file, overrides, install_base=outputs.install_base(),
                         log_dir=args.out / 'node_logs')
    monitor = SoakMonitor(context=graph.context)
    graph.add_node(monitor)
    stop = {'signal': None}
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, _: stop.update(signal=number))
    rows, start = [], time.monotonic()
    previous = {key: (start, *_process_sample(p.pid)) for key, p in graph.processes.items()}
    first_rss = {key: value[2] for key, value in previous.items()}
    goal_sent = False
    result_future = None
    next_sample = start + args.sample_period
    try:
        while time.monotonic() - start < args.duration and stop['signal'] is None:
            graph.executor.spin_once(timeout_sec=0.05)
            if not goal_sent and monitor.action.server_is_ready():
                goal_future = monitor.action.send_goal_async(
                    Tune.Goal(seed=-1), feedback_callback=monitor.on_feedback)
                goal_sent = True
            if goal_sent and result_future is None and goal_future.done():
                result_future = goal_future.result().get_result_async()
            dead = [key for key, p in graph.processes.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f'node process(es) exited: {", ".join(dead)}')
            now = time.monotonic()
            if now < next_sample:
                continue
            next_sample += args.sample_period
            for key, process in graph.processes.items():
                cpu_s, rss = _process_sample(process.pid)
                then, then_cpu, _ = previous[key]
                rows.append({'t_s': round(now - start, 3), 'node': key, 'rss_mib': rss / 2**20,
                             'cpu_percent': 100.0 * (cpu_s - then_cpu) / (now - then)})
                previous[key] = (now, cpu_s, rss)
            with open(args.out / 'soak_samples.csv', 'w', newline='') as stream:
                writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
                writer.writeheader()
                writer.writerows(rows)
    finally:
        elapsed = time.monotonic() - start
        per_node = {}
        for key in graph.processes:
            series = [r for r in rows if r['node'] == key]
            # Start-up is the first minute: imports, DDS discovery, first allocations.
            settled = [r for r in series if r['t_s'] >= 60.0] or series
            per_node[key] = {
                'rss_mib_at_start': first_rss[key] / 2**20,
                'rss_mib_after_1_min': settled[0]['rss_mib'] if settled else None,
                'rss_mib_end': series[-1]['rss_mib'] if series else None,
                'rss_mib_max': max((r['rss_mib'] for r in series), default=None),
                'cpu_percent_mean': (sum(r['cpu_percent'] for r in settled) / len(settled)
                                     if settled else None),
                'cpu_percent_max': max((r['cpu_percent'] for r in settled), default=None)}
        tuning = None
        if result_future is not None and result_future.done():
            result = result_future.result().result
            tuning = {'outcome': result.outcome, 'evaluations': result.evaluations,
                      'best_fitness_mm': result.best_fitness, 'message': result.message}
        summary = {
            'wall_time_s': elapsed, 'stopped_by_signal': stop['signal'],
            'samples_per_message': args.samples_per_message,
            'streams': {k: v.summary() for k, v in monitor.streams.items()},
            'periods': {'valid': monitor.periods_valid, 'invalid': monitor.periods_invalid,
                        'invalid_reasons': dict(monitor.invalid_reasons),
                        'missed': monitor.periods_missed},
            'requested_windows': monitor.requested,
            'tuning_progress': {'evaluations_done': monitor.evaluations,
                                'best_fitness_mm': monitor.best_fitness},
            'tuning_result': tuning, 'nodes': per_node}
        write_json(args.out / 'soak.json', summary)
        monitor.action.destroy()
        monitor.destroy_node()
        graph.shutdown()
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
