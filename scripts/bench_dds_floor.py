#!/usr/bin/env python3
"""
The middleware's floor under the real-time graph: the graph's topology with nodes that do nothing.

Four processes, as ``xy_tune online --processes`` starts the data plane: a trajectory that
publishes one-sample ``PathSetpoint`` messages at 1 kHz (a steady timer, the samples due from the
monotonic clock, as ``trajectory_node`` paces them), two axes that answer each with a one-sample
``AxisFeedback`` and no simulation, and an evaluator that only takes both feedback streams (and,
with ``--evaluator-setpoints``, the setpoints too, as the evaluator node does). Same message
types, topic names, QoS (``xy_tune_common.qos.DATA_QOS``) and executor (rclpy's
``EventsExecutor``) as the real nodes. What these four processes cost is what rclpy and Fast DDS
cost for the graph's messages, before any work of ours: issue 16 item 3 asks the real graph for
at most 1.0 core.

``--serialized`` takes rclpy's conversion between Python message objects and their serialized
form out: the subscriptions take the serialized bytes (``raw=True``), and the publishers send
bytes serialized once at the start (the same bytes on the wire). What is left is the DDS
transport and rclpy's executor; a real node would still have to encode and decode the bytes.
``--best-effort`` makes every topic best effort (``xy_tune_common.qos.FEEDBACK_QOS``) instead
of reliable.

Each process measures its own CPU (``resource.getrusage``: all its threads, the DDS ones
included) over the same wall-clock window, after discovery. Prints one table; ``--json FILE``
also writes the figures.

Usage: ``source env.sh && ROS_DOMAIN_ID=<id> python scripts/bench_dds_floor.py [--duration S]``.
"""

from __future__ import annotations

import argparse
import array
import json
import os
import resource
import subprocess
import sys
import time

ROLES = ('trajectory', 'x', 'y', 'evaluator')
START_DELAY_S = 5.0
"""Wall time from the launch to the measured window: the processes start and discover."""


SETPOINT_FIELDS = ('x', 'y', 'vx', 'vy', 'ax', 'ay')
FEEDBACK_FIELDS = ('command_position', 'feedback_position', 'following_error', 'table_position',
                   'velocity', 'drive_output')


def run_role(role: str, window_start: float, duration: float, evaluator_setpoints: bool,
             serialized: bool, best_effort: bool) -> None:
    """Run one no-op node until the measured window ends; print its figures as JSON."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import serialize_message
    from interfaces_msgs.msg import AxisFeedback, PathSetpoint
    from xy_tune_common.qos import DATA_QOS, FEEDBACK_QOS
    qos = FEEDBACK_QOS if best_effort else DATA_QOS

    rclpy.init()
    node = rclpy.create_node('floor_' + role)
    one_sample = array.array('d', [0.0])
    received = [0]
    if role == 'trajectory':
        publisher = node.create_publisher(PathSetpoint, 'path_setpoint', qos)
        message = PathSetpoint(**dict.fromkeys(SETPOINT_FIELDS, one_sample))
        as_bytes = serialize_message(message)
        anchor = [0, 0]  # monotonic ns of the first tick, samples published

        def tick() -> None:
            now = time.monotonic_ns()
            if anchor[0] == 0:
                anchor[0] = now
            due = (now - anchor[0]) // 1_000_000 + 1
            while anchor[1] < due:
                if serialized:
                    publisher.publish(as_bytes)
                else:
                    message.first_seq = anchor[1]
                    for name in SETPOINT_FIELDS:
                        setattr(message, name, one_sample)
                    publisher.publish(message)
                anchor[1] += 1
        node.create_timer(1e-3, tick)
    elif role in ('x', 'y'):
        publisher = node.create_publisher(AxisFeedback, f'{role}/axis_feedback', qos)
        feedback = AxisFeedback(axis=role, **dict.fromkeys(FEEDBACK_FIELDS, one_sample))
        feedback_bytes = serialize_message(feedback)

        def answer(setpoint: PathSetpoint | bytes) -> None:
            received[0] += 1
            if serialized:
                publisher.publish(feedback_bytes)
                return
            feedback.first_seq = setpoint.first_seq
            for name in FEEDBACK_FIELDS:
                setattr(feedback, name, one_sample)
            publisher.publish(feedback)
        node.create_subscription(PathSetpoint, 'path_setpoint', answer, qos,
                                 raw=serialized)
    else:
        def take(_message: object) -> None:
            received[0] += 1
        for axis in ('x', 'y'):
            node.create_subscription(AxisFeedback, f'{axis}/axis_feedback', take, qos,
                                     raw=serialized)
        if evaluator_setpoints:
            node.create_subscription(PathSetpoint, 'path_setpoint', take, qos,
                                     raw=serialized)
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while time.time() < window_start:
            executor.spin_once(timeout_sec=0.05)
        start_wall, start_usage, start_received = time.monotonic(), resource.getrusage(
            resource.RUSAGE_SELF), received[0]
        while time.monotonic() - start_wall < duration:
            executor.spin_once(timeout_sec=0.05)
        usage = resource.getrusage(resource.RUSAGE_SELF)
        wall = time.monotonic() - start_wall
        cpu = (usage.ru_utime - start_usage.ru_utime) + (usage.ru_stime - start_usage.ru_stime)
        print(json.dumps({'role': role, 'cpu_percent': 100.0 * cpu / wall,
                          'messages_per_s': (received[0] - start_received) / wall}), flush=True)
    finally:
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def main() -> int:
    """Start the four processes, collect and print their figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--duration', type=float, default=20.0, help='measured window [s]')
    parser.add_argument('--evaluator-setpoints', action='store_true',
                        help='the evaluator also takes path_setpoint (as the node does today)')
    parser.add_argument('--serialized', action='store_true',
                        help='take and publish serialized messages (no conversion to and from '
                             'Python message objects)')
    parser.add_argument('--best-effort', action='store_true',
                        help='best-effort topics instead of reliable ones')
    parser.add_argument('--json', metavar='FILE', help='also write the figures as JSON')
    parser.add_argument('--role', choices=ROLES, help=argparse.SUPPRESS)
    parser.add_argument('--window-start', type=float, help=argparse.SUPPRESS)
    options = parser.parse_args()
    if options.role is not None:
        run_role(options.role, options.window_start, options.duration,
                 options.evaluator_setpoints, options.serialized, options.best_effort)
        return 0
    if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
        print('bench_dds_floor: set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (and a '
              'ROS_DOMAIN_ID of its own): no DDS traffic may leave this machine',
              file=sys.stderr)
        return 2
    window_start = time.time() + START_DELAY_S
    command = [sys.executable, __file__, '--duration', str(options.duration),
               '--window-start', repr(window_start)]
    if options.evaluator_setpoints:
        command.append('--evaluator-setpoints')
    if options.serialized:
        command.append('--serialized')
    if options.best_effort:
        command.append('--best-effort')
    children = [subprocess.Popen([*command, '--role', role], stdout=subprocess.PIPE, text=True)
                for role in ROLES]
    rows = []
    try:
        for child in children:
            output, _ = child.communicate(timeout=START_DELAY_S + options.duration + 60.0)
            if child.returncode != 0:
                print(f'bench_dds_floor: a node process failed (exit {child.returncode})',
                      file=sys.stderr)
                return 1
            rows.append(json.loads(output.strip().splitlines()[-1]))
    finally:
        # On a failure or a timeout the other nodes must not stay behind.
        for child in children:
            if child.poll() is None:
                child.kill()
                child.wait()
    total = sum(row['cpu_percent'] for row in rows)
    print(f'No-op graph, 1 kHz, one sample per message, {options.duration:g} s, evaluator '
          f'{"with" if options.evaluator_setpoints else "without"} the setpoint stream'
          f'{", serialized messages" if options.serialized else ""}'
          f'{", best effort" if options.best_effort else ""}; '
          f'{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end')
    print('| process | CPU [% of one core] | messages taken per s |')
    print('|---|---|---|')
    for row in rows:
        print(f'| {row["role"]} | {row["cpu_percent"]:.1f} | {row["messages_per_s"]:.0f} |')
    print(f'| total | {total:.1f} | |')
    if options.json:
        with open(options.json, 'w', encoding='utf-8') as stream:
            json.dump({'duration_s': options.duration,
                       'evaluator_setpoints': options.evaluator_setpoints,
                       'serialized': options.serialized, 'best_effort': options.best_effort,
                       'processes': rows, 'graph_cpu_cores': total / 100.0}, stream, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
