#!/usr/bin/env python3
"""
Measured performance of the node graph (issue 6, "Performance"); writes ``docs/performance.md``.

1. Real time (``real_time_factor: 1``, one sample per message): the graph as OS processes
   (:class:`xy_tune.graph.ProcessGraph`, the installed executables with
   ``--ros-args --params-file config/table.yaml``) for ``--realtime-seconds``; a monitor node in
   this process subscribes to ``/path_setpoint`` and both ``/x|y/axis_feedback`` with the
   evaluator's QoS and takes the DDS reception time of every message. Reported: setpoint
   inter-arrival p50/p99/max, lost samples (gaps in ``first_seq``), CPU and RSS per node process
   (``/proc/<pid>/stat`` utime + stime over the measured window, ``/proc/<pid>/status`` VmRSS).
2. Fast mode, the full paper tuning (``xy_tune online --fast``), in-process (with figures, so
   the run also times the figures) and with ``--processes``: wall time, simulated time,
   real-time factor, CPU time.
3. The offline twin (``xy_tune offline --no-figures``): wall and CPU time.
4. What it buys: the max contour error on the R = 25 mm, 600 mm/min circle with each run's
   initial and best gains (:func:`xy_tune.twin.evaluate_gains`).

The tunings run as ``xy_tune`` child processes, so their CPU time (node processes included) is
the children's rusage. Every DDS process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.

Usage: ``source env.sh && ROS_DOMAIN_ID=<id> python scripts/bench_graph.py [--realtime-seconds S]
[--work-dir DIR] [--doc PATH] [--skip-online]``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CLOCK_TICKS_PER_S = os.sysconf('SC_CLK_TCK')
FEEDBACK_TOPICS = ('/x/axis_feedback', '/y/axis_feedback')
# What AxisSimNode logs when setpoints are missing (docs/servo_axis_sim_nodes.md).
AXIS_LOST_WARNING = re.compile(r'\[(x|y)\.axis_sim\]: setpoint samples (\d+)\.\.(\d+) lost')
START_TIMEOUT_S = 60.0
MONITOR_PROCESS = 'bench_graph monitor (this process)'
TARGET_REAL_TIME_FACTOR = 80.0
"""Issue 16 item 5: the full paper tuning online, fast, in one process."""
FLOOR_SECONDS = 20.0
"""Measured window of each no-op graph run (scripts/bench_dds_floor.py) [s]."""
TARGET_OFFLINE_WALL_S = 2.0
"""Issue 16 item 4: the full offline tuning's loop (301 evaluations) on this 2-core machine."""
TARGET_CONTOUR_CUT = 0.30


def process_cpu_s(pid: int) -> float:
    """Return the CPU time (user + system) [s] a live process has used, from /proc."""
    # Field 2 (comm) may contain spaces: split after its closing parenthesis.
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_PER_S  # utime, stime


def process_rss_mb(pid: int) -> float:
    """Return the resident set size [MB] of a live process, from /proc."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    return float('nan')


def machine_busy_s() -> tuple[float, float]:
    """Return the CPU time [s] the machine was busy and was stolen by the hypervisor."""
    ticks = [int(v) for v in Path('/proc/stat').read_text().split('\n', 1)[0].split()[1:]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = ticks[:8]
    return (user + nice + system + irq + softirq) / CLOCK_TICKS_PER_S, steal / CLOCK_TICKS_PER_S


class MachineShare:
    """
    How much of the machine other work used while one phase of the bench ran.

    Call :meth:`finish` with the CPU time the phase itself used (its processes, this one).
    """

    def __init__(self) -> None:
        self.start = time.monotonic()
        self.busy, self.steal = machine_busy_s()

    def finish(self, own_cpu_s: float) -> dict[str, float]:
        """Return ``{'other_cores', 'steal_cores', 'load_average_1min'}`` over the phase."""
        busy, steal = machine_busy_s()
        wall = time.monotonic() - self.start
        return {'other_cores': (busy - self.busy - own_cpu_s) / wall,
                'steal_cores': (steal - self.steal) / wall,
                'load_average_1min': os.getloadavg()[0]}


def machine_description() -> dict[str, Any]:
    """Return the machine, load and code revision the figures were measured on."""
    model = next((line.split(':', 1)[1].strip()
                  for line in Path('/proc/cpuinfo').read_text().splitlines()
                  if line.startswith('model name')), platform.processor())

    def git(*args: str) -> str:
        return subprocess.run(['git', *args], cwd=REPO, capture_output=True,
                              text=True).stdout.strip()

    dirty = git('status', '--porcelain', '--untracked-files=no')
    return {'nproc': os.cpu_count(), 'cpu_model': model, 'python': platform.python_version(),
            'kernel': platform.release(), 'load_average': os.getloadavg(),
            'git_revision': git('rev-parse', 'HEAD') + (' (with uncommitted changes)'
                                                        if dirty else '')}


def stream_gaps(first_seq: np.ndarray, counts: np.ndarray) -> tuple[int, int]:
    """
    Count the samples missing from a block stream and the blocks that arrived out of order.

    Parameters
    ----------
    first_seq, counts : ndarray, shape (M,)
        Each block's first sample index and its number of samples, in arrival order.

    Returns
    -------
    lost : int
        Samples between the first and the last received one that never arrived.
    out_of_order : int
        Blocks that did not start where the previous one ended or later.

    """
    if len(first_seq) == 0:
        return 0, 0
    order = np.argsort(first_seq, kind='stable')
    received = np.unique(np.concatenate([np.arange(s, s + n) for s, n in
                                         zip(first_seq[order], counts[order])]))
    lost = int(received[-1] - received[0] + 1 - len(received))
    expected_next = first_seq[:-1] + counts[:-1]
    return lost, int(np.count_nonzero(first_seq[1:] < expected_next))


def percentiles_ms(values_ms: np.ndarray) -> dict[str, float]:
    """Return p50, p99 and max of a sample of durations [ms] (NaN when empty)."""
    if len(values_ms) == 0:
        return dict.fromkeys(('p50', 'p99', 'max'), float('nan'))
    return {'p50': float(np.percentile(values_ms, 50)),
            'p99': float(np.percentile(values_ms, 99)), 'max': float(values_ms.max())}


def stream_statistics(table: np.ndarray, sample_period_s: float) -> dict[str, Any]:
    """
    Summarize the messages of one topic received by the monitor.

    Parameters
    ----------
    table : ndarray of int64, shape (M, 3)
        Per message in arrival order: ``first_seq``, number of samples, arrival time [ns].
    sample_period_s : float
        Time between samples [s]: sample ``k`` is due ``k * sample_period_s`` after sample 0.

    Returns
    -------
    dict
        Counts, lost samples, the stream rate (sample indices spanned per second) and the
        received rate [Hz], inter-arrival and schedule-lag percentiles [ms]. The schedule lag
        of a message is its arrival time minus the time its first sample is due on a 1/Ts
        clock anchored at the earliest arrival (0 for a stream that never falls behind).

    """
    lost, out_of_order = stream_gaps(table[:, 0], table[:, 1])
    nan = float('nan')
    if len(table) < 2:
        return {'messages': len(table), 'lost_samples': lost, 'out_of_order_blocks': out_of_order,
                'stream_rate_hz': nan, 'received_rate_hz': nan,
                'inter_arrival_ms': percentiles_ms(np.empty(0)),
                'schedule_lag_ms': percentiles_ms(np.empty(0))}
    span_s = (table[-1, 2] - table[0, 2]) * 1e-9
    due_ns = (table[:, 0] - table[0, 0]) * sample_period_s * 1e9
    lag_ns = (table[:, 2] - table[0, 2]) - due_ns
    return {
        'messages': len(table), 'lost_samples': lost, 'out_of_order_blocks': out_of_order,
        'stream_rate_hz': float(table[-1, 0] - table[0, 0]) / span_s,
        'received_rate_hz': float(table[:-1, 1].sum()) / span_s,
        'inter_arrival_ms': percentiles_ms(np.diff(table[:, 2]) * 1e-6),
        'schedule_lag_ms': percentiles_ms((lag_ns - lag_ns.min()) * 1e-6)}


def measure_real_time(seconds: float, params_file: Path, work: Path,
                      samples_per_message: int = 1) -> dict[str, Any]:
    """
    Run the process graph at real_time_factor 1 and measure the streams and the CPU.

    Parameters
    ----------
    seconds : float
        Length of the measured window, from the first received setpoint [s].
    params_file : Path
        The table configuration every node is started with.
    work : Path
        The node logs go to ``work/node_logs``.

    Returns
    -------
    dict
        The figures (see :func:`real_time_section`).

    """
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from interfaces_msgs.msg import AxisFeedback, PathSetpoint
    from xy_tune import outputs
    from xy_tune.graph import ProcessGraph
    from xy_tune_common.qos import DATA_QOS

    from servo_axis_sim.table_config import load_table_config

    sample_period = load_table_config(params_file).trajectory.sample_period
    overrides = {'/trajectory': {'real_time_factor': 1.0,
                                 'samples_per_message': samples_per_message}}
    graph = ProcessGraph(params_file, overrides, install_base=outputs.install_base(),
                         log_dir=work / 'node_logs')
    # EventsExecutor: far less overhead per message than the SingleThreadedExecutor (~10x in a
    # ping-pong test), so the monitor keeps up with 3 kHz of messages on a busy machine. In
    # rclpy 7.1.6 it cannot pass the rmw's message info ("SystemError: null argument to
    # internal routine"), so arrivals are stamped in the callback.
    arrivals: dict[str, list[tuple[int, int, int]]] = {}
    monitor = Node('bench_graph_monitor', context=graph.context)
    executor = EventsExecutor(context=graph.context)

    def subscribe(topic: str, msg_type: type) -> None:
        rows = arrivals.setdefault(topic, [])
        samples = 'x' if msg_type is PathSetpoint else 'feedback_position'

        def on_message(msg: Any) -> None:
            rows.append((msg.first_seq, len(getattr(msg, samples)), time.monotonic_ns()))
        monitor.create_subscription(msg_type, topic, on_message, DATA_QOS)

    try:
        subscribe('/path_setpoint', PathSetpoint)
        for topic in FEEDBACK_TOPICS:
            subscribe(topic, AxisFeedback)
        executor.add_node(monitor)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not arrivals['/path_setpoint'] and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not arrivals['/path_setpoint']:
            raise RuntimeError('no /path_setpoint sample within '
                               f'{START_TIMEOUT_S:.0f} s of starting the graph')
        pids = {key: process.pid for key, process in graph.processes.items()}
        pids[MONITOR_PROCESS] = os.getpid()
        cpu_start = {key: process_cpu_s(pid) for key, pid in pids.items()}
        share = MachineShare()
        start = time.monotonic()
        end = start + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
            dead = [key for key, code in graph.exit_codes().items() if code is not None]
            if dead:
                raise RuntimeError(f'node process(es) exited: {", ".join(dead)}')
        elapsed = time.monotonic() - start
        cpu_used = {key: process_cpu_s(pid) - cpu_start[key] for key, pid in pids.items()}
        machine = share.finish(sum(cpu_used.values()))
        processes = {key: {'cpu_percent': 100 * cpu_used[key] / elapsed,
                           'rss_mb': process_rss_mb(pid)} for key, pid in pids.items()}
    finally:
        executor.shutdown()
        monitor.destroy_node()
        graph.shutdown()
    logs = '\n'.join(path.read_text() for path in sorted((work / 'node_logs').glob('*.log')))
    lost_at_axes = {axis: 0 for axis in 'xy'}
    for axis, first, last in AXIS_LOST_WARNING.findall(logs):
        lost_at_axes[axis] += int(last) - int(first) + 1
    streams = {}
    for topic, rows in arrivals.items():
        streams[topic] = stream_statistics(np.array(rows, dtype=np.int64).reshape(-1, 3),
                                           sample_period)
    return {'seconds': elapsed, 'streams': streams, 'processes': processes, 'machine': machine,
            'lost_at_axes': lost_at_axes}


def real_time_json(rt: dict[str, Any]) -> dict[str, Any]:
    """
    Return one real-time measurement in the ``--json`` form.

    Per stream ``lost`` (samples missing at the monitor), ``inter_arrival_ms`` and
    ``schedule_lag_ms`` (``p50``, ``p99``, ``max``); per process ``cpu_percent`` (of one
    core); ``graph_cpu_cores``, the node processes' CPU without the monitor's [cores].
    """
    processes = {key: values['cpu_percent'] for key, values in rt['processes'].items()}
    return {
        'samples_per_message': rt['samples_per_message'], 'seconds': rt['seconds'],
        'streams': {topic: {'lost': stats['lost_samples'],
                            'inter_arrival_ms': stats['inter_arrival_ms'],
                            'schedule_lag_ms': stats['schedule_lag_ms']}
                    for topic, stats in rt['streams'].items()},
        'lost_at_axes': rt['lost_at_axes'],
        'process_cpu_percent': processes,
        'graph_cpu_cores': sum(value for key, value in processes.items()
                               if key != MONITOR_PROCESS) / 100.0}


def run_xy_tune(arguments: Sequence[str], log: Path) -> dict[str, Any]:
    """
    Run ``xy_tune`` as a child process; return its wall time, CPU time and record.

    Parameters
    ----------
    arguments : sequence of str
        The ``xy_tune`` arguments; must contain ``--out DIR``.
    log : Path
        Its stdout and stderr.

    Returns
    -------
    dict
        ``command``, ``process_wall_s``, ``cpu_s`` (the child and every process it waited for),
        ``result`` (its record: result.json with launch.json, ``read_result``) and ``out``
        (the run directory).

    """
    from ipso_tuner.run_log import read_result

    command = ['xy_tune', *arguments]
    out = Path(arguments[list(arguments).index('--out') + 1])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    share = MachineShare()
    start = time.monotonic()
    with open(log, 'w') as stream:
        code = subprocess.run(command, stdout=stream, stderr=subprocess.STDOUT).returncode
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if code != 0:
        raise RuntimeError(f'{shlex.join(command)} exited with {code}; see {log}')
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {'command': shlex.join(command), 'process_wall_s': wall, 'cpu_s': cpu,
            'machine': share.finish(cpu),
            'result': read_result(out), 'out': out}


def contour_before_after(result: dict[str, Any], params_file: Path) -> dict[str, float]:
    """Return the max contour error [mm] of a run's initial and best gains on R = 25 mm."""
    from xy_tune import outputs, twin
    from xy_tune_common.gains import gains_to_vector
    from servo_axis_sim.table_config import load_table_config

    table = outputs.evaluation_circle(load_table_config(params_file))
    gains = [gains_to_vector(result[which]['gains']) for which in ('initial', 'best')]
    errors = twin.evaluate_gains(table, gains).metrics.contour_error_max
    return {'before_mm': float(errors[0]), 'after_mm': float(errors[1]),
            'cut': float(1 - errors[1] / errors[0])}


def tuning_row(name: str, run: dict[str, Any]) -> dict[str, Any]:
    """Summarize one tuning run (wall, simulated time, real-time factor, CPU, fitness)."""
    result = run['result']
    wall, simulated = result['wall_time_s'], result['simulated_time_s']
    return {'name': name, 'command': run['command'], 'evaluations': result['evaluations'],
            'tuning_wall_s': wall, 'process_wall_s': run['process_wall_s'],
            'cpu_s': run['cpu_s'], 'simulated_s': simulated,
            'real_time_factor': simulated / wall, 'simulated_per_cpu': simulated / run['cpu_s'],
            'other_cores': run['machine']['other_cores'],
            'steal_cores': run['machine']['steal_cores'],
            'fitness_before_mm': result['initial']['fitness_mm'],
            'fitness_after_mm': result['best']['fitness_mm']}


def verdict(ok: bool) -> str:
    """Return the target verdict word."""
    return 'met' if ok else '**MISSED**'


def real_time_section(rt: dict[str, Any]) -> list[str]:
    """Return the markdown lines of the real-time measurement."""
    setpoint = rt['streams']['/path_setpoint']
    lost = sum(stream['lost_samples'] for stream in rt['streams'].values())
    lines = [
        f'## 1. Real time: `real_time_factor: 1`, {rt["samples_per_message"]} sample(s) per '
        f'message, {rt["seconds"]:.1f} s',
        '',
        'Graph as OS processes (`ProcessGraph`: trajectory, axis_sim x and y, contour_evaluator '
        'and the idle ipso_tuner, as `xy_tune online --processes` starts them). Arrival time = '
        "the callback time in a monitor process (EventsExecutor, the evaluator's QoS); "
        'stream rate = sample indices spanned per second (what the trajectory sent), received '
        'rate = samples received per second; schedule lag = arrival minus the time the sample '
        'is due on a 1 kHz clock anchored at the earliest arrival.',
        '',
        '| topic | messages received | lost samples | out of order | stream / received rate '
        '[Hz] | inter-arrival p50 / p99 / max [ms] | schedule lag p50 / p99 / max [ms] |',
        '|---|---|---|---|---|---|---|']

    def stats(values: dict[str, float]) -> str:
        return f'{values["p50"]:.3f} / {values["p99"]:.3f} / {values["max"]:.2f}'

    for topic, s in rt['streams'].items():
        lines.append(f'| `{topic}` | {s["messages"]} | {s["lost_samples"]} | '
                     f'{s["out_of_order_blocks"]} | {s["stream_rate_hz"]:.1f} / '
                     f'{s["received_rate_hz"]:.1f} | {stats(s["inter_arrival_ms"])} | '
                     f'{stats(s["schedule_lag_ms"])} |')
    lines += ['', '| process | CPU [% of one core] | RSS [MB] |', '|---|---|---|']
    for key, p in rt['processes'].items():
        lines.append(f'| `{key}` | {p["cpu_percent"]:.1f} | {p["rss_mb"]:.0f} |')
    total = sum(p['cpu_percent'] for key, p in rt['processes'].items()
                if not key.startswith('bench_graph'))
    other = rt['machine']
    at_axes = rt['lost_at_axes']
    lines += ['', f'Graph total: {total:.0f} % of one core. Setpoint samples the axes themselves '
              f'reported lost (their "setpoint samples a..b lost" warnings): X {at_axes["x"]}, '
              f'Y {at_axes["y"]}. Meanwhile other work on the machine used '
              f'{other["other_cores"]:.2f} of its {os.cpu_count()} cores (hypervisor steal '
              f'{other["steal_cores"]:.2f}; 1-min load average {other["load_average_1min"]:.1f} '
              'at the end).', '',
              f'Target (1 kHz, no lost sample): {verdict(lost == 0)} — setpoint stream '
              f'{setpoint["stream_rate_hz"]:.1f} Hz, received {setpoint["received_rate_hz"]:.1f} '
              f'Hz; {lost} samples missing over the three streams at the monitor, of which '
              f'{at_axes["x"] + at_axes["y"]} setpoints the axes never got.', '']
    return lines


FLOOR_VARIANTS = {'with': ['--evaluator-setpoints'], 'without': [],
                  'serialized': ['--serialized']}
"""The no-op graphs measured: the evaluator with / without the setpoint subscription, and
without it on serialized messages (no conversion to Python message objects)."""


def measure_floor(work: Path, variant: str) -> dict[str, Any]:
    """Run ``scripts/bench_dds_floor.py`` (the graph's topology with no-op nodes)."""
    out = work / f'floor_{variant}.json'
    command = [sys.executable, str(REPO / 'scripts' / 'bench_dds_floor.py'), '--duration',
               str(FLOOR_SECONDS), '--json', str(out), *FLOOR_VARIANTS[variant]]
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def floor_section(graph: dict[str, Any], floors: dict[str, dict[str, Any]]) -> list[str]:
    """Return the markdown lines comparing the real graph with the no-op graph's floor."""
    node_of = {'trajectory': '/trajectory', 'x': '/x/axis_sim', 'y': '/y/axis_sim',
               'evaluator': '/contour_evaluator'}
    lines = [
        '## 1b. The middleware\'s floor: the same graph with nodes that do nothing',
        '',
        f'`scripts/bench_dds_floor.py --duration {FLOOR_SECONDS:g}`: four processes with the '
        'real nodes\' message types, topics, QoS and executor, one sample per message at 1 kHz, '
        'no simulation, no evaluation: what rclpy and Fast DDS cost for the messages of the '
        'real-time graph before any work of ours. Issue 16 item 3 asks the real graph for '
        'at most 1.0 core.',
        '',
        '| process | real graph, 1 sample/message [% of one core] | no-op, evaluator takes '
        'the setpoints too (as today) | no-op, evaluator without the setpoints | no-op, '
        'without the setpoints, serialized messages (`--serialized`) |',
        '|---|---|---|---|---|']
    by_role = {name: {row['role']: row['cpu_percent'] for row in floor['processes']}
               for name, floor in floors.items()}
    for role, node in node_of.items():
        lines.append(f'| {role} | {graph["processes"][node]["cpu_percent"]:.1f} | '
                     + ' | '.join(f'{by_role[name][role]:.1f}' for name in FLOOR_VARIANTS)
                     + ' |')
    real_total = sum(graph['processes'][node]['cpu_percent'] for node in node_of.values())
    floor_cores = {name: floor['graph_cpu_cores'] for name, floor in floors.items()}
    lines += [f'| total | {real_total:.1f} | '
              + ' | '.join(f'{100 * floor_cores[name]:.1f}' for name in FLOOR_VARIANTS) + ' |',
              '',
              '`--serialized`: the subscriptions take the serialized bytes (`raw=True`) and the '
              'publishers send bytes serialized once, so rclpy converts no message to or from '
              'a Python object; the rest is the DDS transport and rclpy\'s executor (a real '
              'node would still encode and decode its bytes).', '',
              'The nodes\' own work (simulation, evaluation, message filling) is about the '
              'difference between the first two columns; the real graph also serves the '
              'monitor\'s three subscriptions, which the no-op graph does not have.']
    if min(floor_cores['with'], floor_cores['without']) > 1.0:
        lines[-1] += (' The floor alone is above the 1.0 core of the target, also without the '
                      'setpoint subscription of the evaluator: with one sample per message on '
                      'this middleware, the target is out of reach of Python node code that '
                      'takes and publishes message objects '
                      '(section 1 with 10 samples per message shows what batching does).')
    own_work = real_total - 100 * floor_cores['with']
    lines += ['', f'Without the setpoint subscription and on serialized messages the floor is '
              f'{100 * floor_cores["serialized"]:.1f} % of one core; with the nodes\' own work '
              f'as estimated above ({own_work:.1f} %, the first two columns\' difference) on '
              'top, '
              f'{100 * floor_cores["serialized"] + own_work:.1f} %, before any encoding and '
              'decoding of the bytes.']
    return lines + ['']


def tuning_section(rows: list[dict[str, Any]], figures_extra_s: float | None) -> list[str]:
    """Return the markdown lines of the tuning timings."""
    lines = ['## 2-3. Full paper tuning (50 generations x 6 particles, 6.28 s circle)', '',
             '| run | evaluations | tuning wall [s] | process wall [s] | CPU [s] | simulated [s] '
             '| simulated / wall | simulated / CPU | other work [cores] | '
             'fitness before -> after [um] |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append(f'| {r["name"]} | {r["evaluations"]} | {r["tuning_wall_s"]:.1f} | '
                     f'{r["process_wall_s"]:.1f} | {r["cpu_s"]:.1f} | {r["simulated_s"]:.1f} | '
                     f'{r["real_time_factor"]:.1f}x | {r["simulated_per_cpu"]:.1f}x | '
                     f'{r["other_cores"]:.2f} | {r["fitness_before_mm"] * 1e3:.4g} -> '
                     f'{r["fitness_after_mm"] * 1e3:.4g} |')
    lines += ['', 'Tuning wall = `wall_time_s` of result.json (the tuning driver\'s, from the '
              'start of the run to its record, online and offline alike; the graph\'s start-up '
              'and shutdown are in launch.json\'s `command_wall_time_s`); process wall = the '
              'whole `xy_tune` command (interpreter start, imports, numba compilation/cache '
              'load, figures); CPU = user + system of '
              '`xy_tune` and every node process it started. Simulated = result.json '
              '`simulated_time_s`. Simulated / CPU = simulated seconds per CPU second, which '
              'depends little on the load: roughly the ceiling of an in-process run (one '
              'executor thread), while `--processes` spreads its nodes over the cores. Other '
              'work = CPU the rest of the machine used meanwhile, in cores.', '']
    if figures_extra_s is not None:
        lines += [f'The figures (before/after evaluation circles, PNGs, Table 2) plus interpreter '
                  f'start-up add {figures_extra_s:.1f} s to the in-process run (its process '
                  'wall - tuning wall; the other runs skip the figures).',
                  '']
    for r in rows:
        if r['name'].startswith('online, in-process'):
            lines.append(f'Target (in-process fast mode >= {TARGET_REAL_TIME_FACTOR:.0f}x real '
                         f'time): {verdict(r["real_time_factor"] >= TARGET_REAL_TIME_FACTOR)} '
                         f'({r["real_time_factor"]:.1f}x).')
        if r['name'].startswith('offline'):
            lines.append(f'Target (offline full tuning <= {TARGET_OFFLINE_WALL_S:.0f} s): '
                         f'{verdict(r["tuning_wall_s"] <= TARGET_OFFLINE_WALL_S)} '
                         f'({r["tuning_wall_s"]:.1f} s for the tuning loop, '
                         f'{r["process_wall_s"]:.1f} s for the whole command).')
    return lines + ['']


def contour_section(cuts: dict[str, dict[str, float]]) -> list[str]:
    """Return the markdown lines of the before/after contour error."""
    lines = ['## 4. What it buys: max contour error, R = 25 mm, 600 mm/min (twin)', '',
             '| gains from | before [um] | after [um] | cut |', '|---|---|---|---|']
    for name, c in cuts.items():
        lines.append(f'| {name} | {c["before_mm"] * 1e3:.4g} | {c["after_mm"] * 1e3:.4g} | '
                     f'{100 * c["cut"]:.1f} % |')
    worst = min(c['cut'] for c in cuts.values())
    return lines + ['', f'Target (>= {100 * TARGET_CONTOUR_CUT:.0f} % cut): '
                    f'{verdict(worst >= TARGET_CONTOUR_CUT)} (smallest cut {100 * worst:.1f} %).',
                    '']


def write_document(path: Path, command: str, started: str, wall_s: float,
                   machine: dict[str, Any], sections: list[str]) -> None:
    """Write docs/performance.md."""
    header = [
        '# Performance of the node graph (measured)', '',
        f'Written by `scripts/bench_graph.py`; every figure below comes from the run that '
        f'wrote this page. Re-run: `source env.sh && ROS_DOMAIN_ID=<id> {command}`.', '',
        f'- command: `{command}`', f'- date: {started}, bench wall time {wall_s:.0f} s',
        f'- machine: {machine["nproc"]} CPUs, {machine["cpu_model"]}, Linux '
        f'{machine["kernel"]}, Python {machine["python"]}',
        '- load average (1, 5, 15 min) when the bench started: '
        + ', '.join(f'{v:.2f}' for v in machine['load_average'])
        + ' (other work on the machine competes for the cores; CPU times do not depend on it, '
          'wall times do)',
        f'- git revision: {machine["git_revision"]}', '',
        'Where the time goes (a profile per part of the code): section 5, written by '
        '`scripts/profile_tuning.py`, which this bench keeps.', '']
    from profile_tuning import SECTION_END, SECTION_START, write_section

    old = path.read_text() if path.exists() else ''
    kept = old[old.index(SECTION_START):old.index(SECTION_END) + len(SECTION_END)] + '\n' \
        if SECTION_START in old and SECTION_END in old else ''
    path.write_text('\n'.join(header + sections))
    if kept:
        write_section(path, kept)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark, print the figures and write the document."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--realtime-seconds', type=float, default=60.0,
                        help='length of the real-time measurement [s] (default 60)')
    parser.add_argument('--work-dir', type=Path, default=None,
                        help='run directories and logs (default runs/bench_graph-<timestamp>)')
    parser.add_argument('--doc', type=Path, default=REPO / 'docs' / 'performance.md',
                        help='the markdown page to write (default docs/performance.md)')
    parser.add_argument('--json', type=Path, default=None, metavar='FILE',
                        help='also write the real-time figures and the tunings as JSON')
    parser.add_argument('--skip-online', action='store_true',
                        help='only the offline twin and the contour error (quick check)')
    args = parser.parse_args(argv)
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        parser.error('run with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (source env.sh)')
    from servo_axis_sim.table_config import default_config_path

    params_file = default_config_path()
    started = datetime.datetime.now().astimezone().isoformat(timespec='seconds')
    work = args.work_dir or REPO / 'runs' / f'bench_graph-{time.strftime("%Y%m%d-%H%M%S")}'
    work.mkdir(parents=True, exist_ok=True)
    machine = machine_description()
    bench_start = time.monotonic()
    print(f'bench_graph: work directory {work}, params {params_file}', flush=True)

    sections: list[str] = []
    summary: dict[str, Any] = {'machine': machine, 'started': started}
    runs: dict[str, dict[str, Any]] = {}
    if not args.skip_online:
        print(f'1. real time, {args.realtime_seconds:.0f} s ...', flush=True)
        for block in (1, 10):
            rt = measure_real_time(args.realtime_seconds, params_file,
                                   work / f'realtime_{block}', samples_per_message=block)
            rt['samples_per_message'] = block
            summary[f'real_time_{block}'] = rt
            sections += real_time_section(rt)
        print('1b. the no-op graph (middleware floor) ...', flush=True)
        floors = {name: measure_floor(work, name) for name in FLOOR_VARIANTS}
        summary['floor'] = floors
        sections += floor_section(summary['real_time_1'], floors)
        print('\n'.join(sections), flush=True)
        print('2. online --fast, in-process, with figures ...', flush=True)
        runs['online, in-process'] = run_xy_tune(
            ['online', '--fast', '--out', str(work / 'online_inprocess')],
            work / 'online_inprocess.log')
        print('2. online --fast --processes --no-figures ...', flush=True)
        runs['online, --processes'] = run_xy_tune(
            ['online', '--fast', '--processes', '--no-figures', '--out',
             str(work / 'online_processes')], work / 'online_processes.log')
    print('3. offline --no-figures ...', flush=True)
    runs['offline twin'] = run_xy_tune(['offline', '--no-figures', '--out',
                                        str(work / 'offline')], work / 'offline.log')
    rows = [tuning_row(name, run) for name, run in runs.items()]
    inprocess = runs.get('online, in-process')
    # The command's own run of the graph (launch.json): what is left is figures and start-up.
    figures_extra = (inprocess['process_wall_s'] - inprocess['result']['command_wall_time_s']
                     if inprocess else None)
    tuning_lines = tuning_section(rows, figures_extra)
    print('\n'.join(tuning_lines), flush=True)
    print('4. contour error before/after ...', flush=True)
    cuts = {name: contour_before_after(run['result'], params_file) for name, run in runs.items()}
    contour_lines = contour_section(cuts)
    print('\n'.join(contour_lines), flush=True)
    sections += tuning_lines + contour_lines
    summary.update(tunings=rows, contour=cuts)
    wall = time.monotonic() - bench_start
    (work / 'bench_graph.json').write_text(json.dumps(summary, indent=2, default=str) + '\n')
    if args.json is not None:
        brief = {'machine': machine, 'started': started, 'tunings': rows,
                 **{key: real_time_json(summary[key]) for key in ('real_time_1', 'real_time_10')
                    if key in summary}}
        if 'floor' in summary:
            brief['floor_graph_cpu_cores'] = {name: floor['graph_cpu_cores']
                                              for name, floor in summary['floor'].items()}
        args.json.write_text(json.dumps(brief, indent=2, default=str) + '\n')
    command = shlex.join(['python', 'scripts/bench_graph.py', *(argv or sys.argv[1:])])
    raw = work.relative_to(REPO) if work.is_relative_to(REPO) else work
    write_document(args.doc, command, started, wall, machine,
                   sections + [f'Raw figures (not committed): `{raw}/bench_graph.json`.', ''])
    print(f'bench_graph: {wall:.0f} s; wrote {args.doc}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
