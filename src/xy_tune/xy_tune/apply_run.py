"""
``xy_tune apply RUN_DIR``: put a run's final gains on the running axis nodes of its table.

The gains go through the axis nodes' parameter services (``set_parameters_atomically``, the
three gains of an axis at once), as ``ros2 param set`` would. Before anything is set, every
plant and drive parameter of both live axes is compared with the run's table (its
``tuned_params.yaml``): gains tuned on another machine are refused, with the differences.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from xy_tune.graph import release_context
from xy_tune.outputs import final_gains
from ipso_tuner.run_log import read_result
from ipso_tuner.run_log import TUNED_PARAMS_FILE
from xy_tune_common.goals import spin_for
from xy_tune_common.names import GAIN_NAMES
from servo_axis_sim.axis_model import AxisParameters
from xy_tune_common.names import AXIS_NODES
from xy_tune_common.params_file import join_name
from servo_axis_sim.table_config import load_table_config

SERVICE_TIMEOUT_S = 10.0
SHOWN_DIFFERENCES = 5


def _wait(executor: SingleThreadedExecutor, future: Any, timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while not future.done() and time.monotonic() < deadline:
        spin_for(executor, 0.05, future)
    return future.result() if future.done() else None


def _same(run_value: Any, live_value: Any) -> bool:
    if isinstance(run_value, float):
        return isinstance(live_value, (int, float)) and math.isclose(
            run_value, float(live_value), rel_tol=1e-12, abs_tol=0.0)
    return run_value == live_value


def _set(executor: SingleThreadedExecutor, client: AsyncParameterClient,
         gains: dict[str, float]) -> bool:
    """Set one axis's three gains at once; return whether the axis took them."""
    parameters = [Parameter(gain, value=float(gains[gain])) for gain in GAIN_NAMES]
    response = _wait(executor, client.set_parameters_atomically(parameters), SERVICE_TIMEOUT_S)
    return response is not None and response.result.successful


def apply(run_dir: Path, namespace: str = '/') -> int:
    """
    Set the final gains of the run in ``run_dir`` on the table's axis nodes in ``namespace``.

    Returns
    -------
    int
        0 when both axes took the gains; 1 when an axis is missing, is another plant, or
        refused the gains (one line on stderr says which).

    Raises
    ------
    ValueError, OSError
        When ``run_dir`` holds no finished run (no result.json or tuned_params.yaml).

    """
    result = read_result(run_dir)
    if not result.get('best'):
        raise ValueError(f'{run_dir}: the run found no feasible gains; nothing to apply')
    gains = final_gains(result)
    table = load_table_config(run_dir / TUNED_PARAMS_FILE, result.get('namespace', '/'))
    context = Context()
    rclpy.init(context=context)
    node = Node('xy_tune_apply', namespace=namespace, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        clients = {axis: AsyncParameterClient(node, relative)
                   for axis, relative in AXIS_NODES.items()}
        plant = [name for name in (f.name for f in dataclasses.fields(AxisParameters))
                 if name not in GAIN_NAMES]
        differences = []
        for axis, client in clients.items():
            name = join_name(namespace, AXIS_NODES[axis])
            if not client.wait_for_services(timeout_sec=SERVICE_TIMEOUT_S):
                print(f'xy_tune apply: error: no axis node {name} answers', file=sys.stderr)
                return 1
            response = _wait(executor, client.get_parameters(plant), SERVICE_TIMEOUT_S)
            if response is None:
                print(f'xy_tune apply: error: {name} did not answer get_parameters',
                      file=sys.stderr)
                return 1
            run_params = getattr(table, axis)
            for parameter, value in zip(plant, response.values):
                live = parameter_value_to_python(value)
                expected = getattr(run_params, parameter)
                if not _same(expected, live):
                    differences.append(f'{axis}.{parameter} (run {expected!r}, axis {live!r})')
        if differences:
            shown = ', '.join(differences[:SHOWN_DIFFERENCES])
            more = len(differences) - SHOWN_DIFFERENCES
            print(f'xy_tune apply: error: the axes in {namespace} are not the run\'s plant: '
                  f'{shown}{f" and {more} more" if more > 0 else ""}; nothing was set',
                  file=sys.stderr)
            return 1
        previous = {}
        for axis, client in clients.items():
            response = _wait(executor, client.get_parameters(list(GAIN_NAMES)),
                             SERVICE_TIMEOUT_S)
            if response is None:
                print(f'xy_tune apply: error: {join_name(namespace, AXIS_NODES[axis])} did not '
                      f'answer get_parameters', file=sys.stderr)
                return 1
            previous[axis] = {gain: parameter_value_to_python(value)
                              for gain, value in zip(GAIN_NAMES, response.values)}
        applied = []
        for axis, client in clients.items():
            name = join_name(namespace, AXIS_NODES[axis])
            if not _set(executor, client, gains[axis]):
                # Both axes or neither: an axis already set gets its gains back.
                for done in applied:
                    _set(executor, clients[done], previous[done])
                print(f'xy_tune apply: error: {name} refused the gains (or did not answer); '
                      f'{"the other axis was set back" if applied else "nothing was set"}',
                      file=sys.stderr)
                return 1
            applied.append(axis)
        for axis in clients:
            print(f'{join_name(namespace, AXIS_NODES[axis])}: ' + ', '.join(
                f'{gain} {gains[axis][gain]:.6g}' for gain in GAIN_NAMES))
        return 0
    finally:
        executor.shutdown()
        node.destroy_node()
        release_context(context)
