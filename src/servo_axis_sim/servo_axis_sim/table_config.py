"""
Read the table's ROS 2 parameters file into the core dataclasses (no ROS import).

The nodes read ``config/table.yaml`` with ``--ros-args --params-file``; the offline twin reads
the same file here, so both run the same machine. Node keys used: ``/x/axis_sim`` and
``/y/axis_sim`` (:class:`~servo_axis_sim.axis_model.AxisParameters`) and ``/trajectory``
(:class:`~servo_axis_sim.trajectory.CircleTrajectory`), each with ``ros__parameters``; other
nodes' keys are ignored. Every value is validated through
:func:`servo_axis_sim.param_spec.from_mapping`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from servo_axis_sim.axis_model import AxisParameters
from servo_axis_sim.param_spec import field_specs, from_mapping
from servo_axis_sim.trajectory import CircleTrajectory

PACKAGE_NAME = 'servo_axis_sim'
CONFIG_FILE = Path('config') / 'table.yaml'

AXIS_NODE_ONLY_PARAMETERS = frozenset({'axis', 'use_sim_time'})
"""Parameters of the axis nodes that are not plant parameters (ignored here)."""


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
        from ament_index_python.packages import (PackageNotFoundError,
                                                 get_package_share_directory)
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


def _node_parameters(document: Mapping[str, Any], node: str, path: Path) -> dict[str, Any]:
    entry = document.get(node)
    if entry is None:
        raise ValueError(f'{path}: node {node} is missing')
    if not isinstance(entry, Mapping) or not isinstance(entry.get('ros__parameters'), Mapping):
        raise ValueError(f'{path}: node {node} has no ros__parameters mapping')
    return dict(entry['ros__parameters'])


def _build(cls: type, values: Mapping[str, Any], path: Path, node: str) -> Any:
    try:
        return from_mapping(cls, values)
    except ValueError as error:
        raise ValueError(f'{path}: node {node}: {error}') from None


def load_table_config(path: str | Path | None = None) -> TableConfig:
    """
    Read a table parameters file.

    Parameters
    ----------
    path : str or pathlib.Path, optional
        The ROS 2 parameters YAML; :func:`default_config_path` when omitted.

    Returns
    -------
    TableConfig

    Raises
    ------
    ValueError
        Naming the file, the node and the parameter, for a missing node, an unknown
        parameter, a value out of its range or of the wrong type, or an axis node whose
        ``axis`` parameter does not match its name.

    """
    path = Path(path) if path is not None else default_config_path()
    try:
        document = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: not valid YAML: {error}') from None
    if not isinstance(document, Mapping):
        raise ValueError(f'{path}: expected a mapping of node names')
    axes = {}
    for name in ('x', 'y'):
        node = f'/{name}/axis_sim'
        values = _node_parameters(document, node, path)
        if values.get('axis', name) != name:
            raise ValueError(f'{path}: node {node}: axis is {values["axis"]!r}, expected '
                             f'{name!r}')
        plant = {k: v for k, v in values.items() if k not in AXIS_NODE_ONLY_PARAMETERS}
        axes[name] = _build(AxisParameters, plant, path, node)
    values = _node_parameters(document, '/trajectory', path)
    circle_fields = field_specs(CircleTrajectory)
    circle = {k: v for k, v in values.items() if k in circle_fields}
    trajectory = _build(CircleTrajectory, circle, path, '/trajectory')
    return TableConfig(x=axes['x'], y=axes['y'], trajectory=trajectory)
