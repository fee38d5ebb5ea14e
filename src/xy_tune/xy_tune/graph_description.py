"""
The node graph of one table, described once (no ROS import).

Both ways of bringing a table's graph up derive from :func:`graph_nodes`: ``xy_tune``'s
:class:`~xy_tune.graph.InProcessGraph` and :class:`~xy_tune.graph.ProcessGraph` (through
:func:`xy_tune.graph.ros_arguments`) and the launch file ``launch/xy_tune.launch.py`` of a
real ROS 2 install (through :func:`launch_parameters`). Every name the nodes use is relative,
so one namespace moves a whole table: the trajectory, the evaluator and the tuner run in the
table's namespace, the axis nodes in its ``x`` and ``y`` sub-namespaces, each subscribing to
the table's ``path_setpoint`` and publishing on the table's ``diagnostics`` through
remappings.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any

from xy_tune_common.names import (AXIS_NODES, DIAGNOSTICS_TOPIC, EVALUATOR_NODE, SETPOINT_TOPIC,
                                  TRAJECTORY_NODE, TUNER_NODE)
from xy_tune_common.params_file import join_name


@dataclasses.dataclass(frozen=True)
class NodeLaunch:
    """
    How to start one node of a table's graph.

    Attributes
    ----------
    package, executable : str
        Where ``ros2 run`` finds it (``install/<package>/lib/<package>/<executable>``).
    node_class : str
        ``module:Class`` of the Node subclass, for the in-process graph.
    name : str
        The node's name.
    namespace : str
        The node's (absolute) namespace.
    parameters : tuple of (str, object)
        Parameters that give the node its role in the graph (e.g. ``axis: 'x'``).
    remappings : tuple of (str, str)
        Topic remappings ``from -> to``.
    respawn : bool
        Started again when it exits (a launch file's ``respawn``): the tuner waits for the
        node and evaluates the candidate again.

    """

    package: str
    executable: str
    node_class: str
    name: str
    namespace: str
    parameters: tuple[tuple[str, Any], ...] = ()
    remappings: tuple[tuple[str, str], ...] = ()
    respawn: bool = False

    @property
    def key(self) -> str:
        """The node's fully qualified name, e.g. ``/machine1/x/axis_sim``."""
        return join_name(self.namespace, self.name)


def graph_nodes(namespace: str = '/') -> tuple[NodeLaunch, ...]:
    """
    Return the nodes of the table whose graph runs in ``namespace``, in start-up order.

    Parameters
    ----------
    namespace : str
        The table's namespace, e.g. ``/`` or ``/machine1``.

    Returns
    -------
    tuple of NodeLaunch
        Trajectory, X and Y axis, evaluator, tuner.

    """
    table = join_name(namespace, '')
    # The axes sit one level below the table: the table's setpoint stream and diagnostics
    # topic reach them by remapping their relative names.
    shared = tuple((topic, join_name(table, topic))
                   for topic in (SETPOINT_TOPIC, DIAGNOSTICS_TOPIC))
    axes = tuple(
        NodeLaunch('servo_axis_sim', 'axis_sim', 'servo_axis_sim.axis_sim_node:AxisSimNode',
                   relative.rsplit('/', 1)[1], join_name(table, relative.rsplit('/', 1)[0]),
                   (('axis', axis),), shared, respawn=True)
        for axis, relative in AXIS_NODES.items())
    return (
        NodeLaunch('servo_axis_sim', 'trajectory',
                   'servo_axis_sim.trajectory_node:TrajectoryNode', TRAJECTORY_NODE, table),
        *axes,
        NodeLaunch('contour_eval', 'contour_evaluator',
                   'contour_eval.contour_evaluator_node:ContourEvaluatorNode', EVALUATOR_NODE,
                   table, respawn=True),
        NodeLaunch('ipso_tuner', 'ipso_tuner', 'ipso_tuner.ipso_tuner_node:IpsoTunerNode',
                   TUNER_NODE, table),
    )


LAUNCH_ARGUMENTS = {
    'namespace': ('/', 'Namespace of the table\'s graph (one table per namespace)'),
    'params_file': ('', 'ROS 2 parameters file of the table (default: the installed '
                        'config/table.yaml of servo_axis_sim)'),
    'real_time_factor': ('1.0', 'Simulated time per wall-clock time of the trajectory; 0 = as '
                                'fast as the axes answer'),
    'samples_per_message': ('1', 'Samples per PathSetpoint message'),
    'pace_by_demand': ('false', 'With real_time_factor 0: the stream stops where the '
                                'evaluator needs no more samples (what xy_tune online does in '
                                'fast mode; without a tuner it stops after circle period 0)'),
    'use_sim_time': ('false', 'Every node uses /clock (set the trajectory\'s publish_clock)'),
    'autostart': ('false', 'The tuner starts one tuning with its parameters once it is up'),
}
"""The launch file's arguments: name -> (default, description)."""


def role_arguments(node: NodeLaunch) -> list[str]:
    """
    Return the node's role parameters as ``-p name:=value`` ROS arguments.

    A string is JSON-quoted: rcl reads a ``-p`` value (and a launch file's parameter dict,
    which launch_ros writes to a temporary YAML file unquoted) as YAML, where a bare ``y`` is
    the boolean true.
    """
    return [token for name, value in node.parameters
            for token in ('-p', f'{name}:={json.dumps(value)}')]


def launch_parameters(node: NodeLaunch, arguments: Mapping[str, str]) -> dict[str, Any]:
    """
    Return the parameters the launch file gives ``node`` besides the params file.

    Parameters
    ----------
    node : NodeLaunch
        One node of :func:`graph_nodes`.
    arguments : mapping of str to str
        The launch arguments' values (:data:`LAUNCH_ARGUMENTS`), as text.

    Returns
    -------
    dict
        Parameter name -> value: ``use_sim_time``, and the trajectory's pacing (and
        ``publish_clock`` with ``use_sim_time``: the nodes' sim-time clocks need it) or the
        tuner's ``autostart``. The role parameters go as :func:`role_arguments`.

    """
    parameters: dict[str, Any] = {'use_sim_time': _boolean(arguments['use_sim_time'])}
    if node.name == TRAJECTORY_NODE:
        parameters['real_time_factor'] = float(arguments['real_time_factor'])
        parameters['samples_per_message'] = int(arguments['samples_per_message'])
        parameters['pace_by_demand'] = _boolean(arguments['pace_by_demand'])
        if parameters['use_sim_time']:
            parameters['publish_clock'] = True
    if node.name == TUNER_NODE:
        parameters['autostart'] = _boolean(arguments['autostart'])
    return parameters


def _boolean(text: str) -> bool:
    if text.lower() not in ('true', 'false'):
        raise ValueError(f'expected true or false, got {text!r}')
    return text.lower() == 'true'
