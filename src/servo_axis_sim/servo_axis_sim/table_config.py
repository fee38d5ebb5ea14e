"""
Read the table's ROS 2 parameters file into the core dataclasses (no ROS import).

The nodes read ``config/table.yaml`` with ``--ros-args --params-file``; the offline twin reads
the same file here, with the same rules (:mod:`xy_tune_common.params_file`: exact names,
``*`` and ``**`` wildcards, later entries override), so both run the same machine. The nodes:
``<ns>/x/axis_sim`` and ``<ns>/y/axis_sim``
(:class:`~servo_axis_sim.axis_model.AxisParameters` and the node settings) and
``<ns>/trajectory`` (:class:`~servo_axis_sim.trajectory.CircleTrajectory` and its publishing
settings); other nodes' entries are ignored. Every value is validated through
:func:`xy_tune_common.param_spec.from_mapping`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from servo_axis_sim.axis_model import AxisParameters
from servo_axis_sim.node_settings import (AxisNodeSettings, PublishingSettings,
                                          TRAJECTORY_LIST_PARAMETERS)
from xy_tune_common.names import AXIS_NODES, TRAJECTORY_NODE
from xy_tune_common.param_spec import field_specs, from_mapping
from xy_tune_common.params_file import (ParamsEntry, join_name, matching_entries,
                                        node_parameters, read_params_file, unknown_parameters)
from servo_axis_sim.trajectory import CircleTrajectory

PACKAGE_NAME = 'servo_axis_sim'
CONFIG_FILE = Path('config') / 'table.yaml'


@dataclasses.dataclass(frozen=True)
class TableConfig:
    """
    The simulated X-Y table: both axes and the circle test.

    Attributes
    ----------
    x, y : AxisParameters
        The X axis and the (heavier) Y axis that carries it.
    trajectory : CircleTrajectory
        The circle the interpolator runs.

    Notes
    -----
    The field defaults are the classes' own (two copies of the default table's X axis);
    :func:`load_table_config` gives the default table with its heavier Y axis.

    """

    x: AxisParameters = dataclasses.field(default_factory=AxisParameters)
    y: AxisParameters = dataclasses.field(default_factory=AxisParameters)
    trajectory: CircleTrajectory = dataclasses.field(default_factory=CircleTrajectory)


def default_config_path() -> Path:
    """
    Return the default ``config/table.yaml``.

    Looks in the installed share directory of ``servo_axis_sim`` first, then in the source
    tree (the workspace root three levels above this package).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    FileNotFoundError
        When neither exists.

    """
    candidates = []
    try:
        from ament_index_python.packages import (PackageNotFoundError, get_package_share_directory)
        try:
            candidates.append(Path(get_package_share_directory(PACKAGE_NAME)) / CONFIG_FILE)
        except (PackageNotFoundError, OSError):  # not installed / no AMENT_PREFIX_PATH
            pass
    except ImportError:
        pass
    candidates.append(Path(__file__).resolve().parents[3] / CONFIG_FILE)
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(
        f'no {CONFIG_FILE} found; looked at {", ".join(str(p) for p in candidates)}')


def _entry_parameters(entries: list[ParamsEntry], node: str, path: Path,
                      allowed: set[str]) -> dict[str, Any]:
    """Return the parameters the node ``node`` gets from ``entries``, refusing unknown ones."""
    if not matching_entries(entries, node):
        raise ValueError(f'{path}: no entry applies to node {node}')
    values, sources = node_parameters(entries, node)
    unknown = unknown_parameters(values, allowed)
    if unknown:
        raise ValueError(f'{sources[unknown[0]]}: unknown parameter {unknown[0]} (node {node})')
    return values


def _build(cls: type, values: Mapping[str, Any], path: Path, node: str) -> Any:
    try:
        return from_mapping(cls, values)
    except ValueError as error:
        raise ValueError(f'{path}: node {node}: {error}') from None


def load_table_config(path: str | Path | None = None, namespace: str = '/') -> TableConfig:
    """
    Read a table parameters file as the table's nodes in ``namespace`` would.

    Parameters
    ----------
    path : str or pathlib.Path, optional
        The ROS 2 parameters YAML; :func:`default_config_path` when omitted.
    namespace : str
        The namespace of the table's graph: its axis nodes are ``<namespace>/x/axis_sim``
        and ``<namespace>/y/axis_sim``, its trajectory ``<namespace>/trajectory``; the
        file's entries apply to them by rcl's rules (:mod:`xy_tune_common.params_file`).

    Returns
    -------
    TableConfig

    Raises
    ------
    ValueError
        Naming the file, the node and the parameter, for a node no entry applies to, an
        unknown parameter, a value out of its range or of the wrong type, or an axis node
        whose ``axis`` parameter does not match its name.

    """
    path = Path(path) if path is not None else default_config_path()
    entries = read_params_file(path)
    axis_allowed = set(field_specs(AxisParameters)) | set(field_specs(AxisNodeSettings))
    axes = {}
    for name, relative in AXIS_NODES.items():
        node = join_name(namespace, relative)
        values = _entry_parameters(entries, node, path, axis_allowed)
        if values.get('axis', name) != name:
            hint = (f' (quote it, axis: \'{name}\': rcl reads a bare {name} as a boolean)'
                    if isinstance(values['axis'], bool) else '')
            raise ValueError(f'{path}: node {node}: axis is {values["axis"]!r}, expected '
                             f'{name!r}{hint}')
        plant = {k: v for k, v in values.items() if k in field_specs(AxisParameters)}
        axes[name] = _build(AxisParameters, plant, path, node)
    node = join_name(namespace, TRAJECTORY_NODE)
    circle_fields = field_specs(CircleTrajectory)
    values = _entry_parameters(entries, node, path,
                               set(circle_fields) | set(field_specs(PublishingSettings))
                               | set(TRAJECTORY_LIST_PARAMETERS))
    circle = {k: v for k, v in values.items() if k in circle_fields}
    trajectory = _build(CircleTrajectory, circle, path, node)
    return TableConfig(x=axes['x'], y=axes['y'], trajectory=trajectory)
