"""
The tuner's parameters as pure dataclasses, and reading them from a params file.

The ``ipso_tuner`` node declares these fields as its ROS parameters (through
:mod:`xy_tune_common.ros_parameters`); ``xy_tune offline`` reads the same ``/ipso_tuner``
section of the same params file here, so both tune with the same settings, constants and
bounds. No ROS import.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ipso_tuner.swarm import VARIANTS, SwarmOptions
from xy_tune_common.gains import GainBounds, bounds_reason
from xy_tune_common.names import AXES, GAIN_NAMES
from xy_tune_common.param_spec import field_specs, from_mapping, spec
from xy_tune_common.params_file import (is_ros_own_parameter, join_name, node_parameters,
                                        read_params_file)

NODE_NAME = 'ipso_tuner'
"""Name of the tuner node relative to the table's namespace."""
RESTORE_CHOICES = ('initial', 'best')
OBJECTIVES = ('feedback', 'table')


@dataclasses.dataclass(frozen=True)
class TunerSettings:
    """Node-level settings of the tuner; the field names are ROS parameters."""

    algorithm: str = dataclasses.field(default='ipso', metadata=spec(
        'Optimizer: ipso (the paper\'s improved PSO) or pso (standard PSO)', '',
        choices=VARIANTS))
    generations: int = dataclasses.field(default=50, metadata=spec(
        'Number of generations N (Table 1)', 'generations', 1, 100000))
    particles: int = dataclasses.field(default=6, metadata=spec(
        'Swarm size L (Table 1)', 'particles', 1, 10000))
    seed: int = dataclasses.field(default=0, metadata=spec(
        'Seed of the optimizer\'s random generator (numpy default_rng)', '-', 0, 2 ** 31 - 1))
    x_axis_node: str = dataclasses.field(default='x/axis_sim', metadata=spec(
        'Name of the X axis node whose kpp, kvp, kvi are tuned (relative to this node\'s '
        'namespace, or absolute)', '', read_only=True))
    y_axis_node: str = dataclasses.field(default='y/axis_sim', metadata=spec(
        'Name of the Y axis node whose kpp, kvp, kvi are tuned (relative to this node\'s '
        'namespace, or absolute)', '', read_only=True))
    evaluator_action: str = dataclasses.field(
        default='contour_evaluator/evaluate_window', metadata=spec(
            'EvaluateWindow action of the contour evaluator (relative to this node\'s '
            'namespace, or absolute)', '', read_only=True))
    settle_samples: int = dataclasses.field(default=200, metadata=spec(
        'Samples skipped after a gain switch before the evaluated period starts', 'samples',
        0, 1000000))
    result_timeout: float = dataclasses.field(default=60.0, metadata=spec(
        'Wall-clock time to wait for the result of one requested window', 's', 0.01, 86400.0))
    service_timeout: float = dataclasses.field(default=10.0, metadata=spec(
        'Wall-clock time to wait for a parameter or service answer of a running node (how '
        'soon a dead node is noticed)', 's', 0.01, 3600.0))
    startup_timeout: float = dataclasses.field(default=30.0, metadata=spec(
        'Wall-clock time to wait at the start of a tuning for the axis nodes and the '
        'evaluator to be available and for the axes\' first answer (nodes that are still '
        'starting)', 's', 0.01, 3600.0))
    retries: int = dataclasses.field(default=2, metadata=spec(
        'Further attempts after a missing or refused window before an evaluation is failed',
        'attempts', 0, 100))
    output_dir: str = dataclasses.field(default='', metadata=spec(
        'Directory for evaluations.jsonl and result.json; empty = runs/<timestamp>', ''))
    restore_on_cancel: str = dataclasses.field(default='initial', metadata=spec(
        'Gains left on the axes after a cancel or abort: initial (before the tuning) or best '
        '(best so far)', '', choices=RESTORE_CHOICES))
    autostart: bool = dataclasses.field(default=False, metadata=spec(
        'Start one tuning with the node\'s parameters as soon as the action server is up', '',
        read_only=True))
    write_tuned_params: bool = dataclasses.field(default=True, metadata=spec(
        'At the end of a run that set its final gains, write output_dir/tuned_params.yaml: '
        'every parameter of both axis nodes and the trajectory as they are then (xy_tune '
        'apply reads it); '
        'false where the caller writes its own (xy_tune online: its params file with the '
        'final gains)', ''))
    resume: bool = dataclasses.field(default=False, metadata=spec(
        'A Tune goal continues the run recorded in output_dir/checkpoint.json (optimizer '
        'state, evaluations done) instead of starting a new one; without a checkpoint there '
        'it starts a new run', ''))
    objective: str = dataclasses.field(default='feedback', metadata=spec(
        'What the fitness measures: feedback = the loop\'s position feedback (the paper\'s '
        'eq. 11, what the drive sees), table = the table position of a linear scale or other '
        'table-side measurement', '', choices=OBJECTIVES))
    trajectory_node: str = dataclasses.field(default='trajectory', metadata=spec(
        'Name of the trajectory node whose hold parameter stops the path while the axes are '
        'measured (relative to this node\'s namespace, or absolute)', '', read_only=True))
    min_gain_margin_db: float = dataclasses.field(default=0.0, metadata=spec(
        'Least gain margin of every loop of both axes, predicted from their measured '
        'frequency responses before a candidate is set; below it the candidate is unsafe and '
        'never set (0 = off; the axes are measured at the start of the tuning when a limit '
        'is set)', 'dB', 0.0, 60.0))
    min_phase_margin_deg: float = dataclasses.field(default=0.0, metadata=spec(
        'Least phase margin of every loop of both axes, as min_gain_margin_db (0 = off)',
        'deg', 0.0, 89.0))
    margin_guard_db: float = dataclasses.field(default=0.5, metadata=spec(
        'Guard band added to min_gain_margin_db by the screen: a candidate runs only if its '
        'predicted gain margins hold the limit plus this (the measured plant scatters about '
        'the physical one by up to 0.3 dB, docs/plant.md §7a)', 'dB', 0.0, 20.0))
    margin_guard_deg: float = dataclasses.field(default=2.0, metadata=spec(
        'Guard band added to min_phase_margin_deg by the screen, as margin_guard_db (the '
        'measured phase margins scatter by -1.2 to +2.0 deg about the physical plant\'s)',
        'deg', 0.0, 30.0))
    stop_when_stalled: int = dataclasses.field(default=0, metadata=spec(
        'Stop a tuning after a generation once its best fitness improved by less than '
        'stall_tolerance over the last this many generations (the optimizer\'s proposals are '
        'unchanged, so the run is the first generations of the full one); 0 = off, the '
        'paper\'s fixed budget (docs/benchmarks.md measures the machine time it saves)',
        'generations', 0, 10000))
    stall_tolerance: float = dataclasses.field(default=0.001, metadata=spec(
        'Least relative improvement of the best fitness over stop_when_stalled generations '
        'that lets a tuning go on (0.001 = 0.1 % of the best then)', '-', 1e-9, 0.5))
    max_lossy_windows: int = dataclasses.field(default=0, metadata=spec(
        'Stop a tuning (aborted, with the reason) after this many windows in a row lost '
        'setpoint or feedback samples: a graph that cannot keep up with a real-time stream '
        'would lose every later one too; 0 = never (xy_tune online sets 3 in real time)', '-',
        0, 1000))
    measurement_timeout: float = dataclasses.field(default=300.0, metadata=spec(
        'Wall-clock time one axis measurement may take, start-up refusals while the axis '
        'comes to a standstill included', 's', 1.0, 86400.0))
    reconnect_timeout: float = dataclasses.field(default=60.0, metadata=spec(
        'Wall-clock time to keep waiting for a vanished axis node or evaluator (and trying '
        'the evaluation again) before the evaluation is recorded as failed', 's',
        0.01, 86400.0))


@dataclasses.dataclass(frozen=True)
class TunerConfig:
    """
    Everything a tuning needs besides the table: settings, optimizer constants, bounds.

    Attributes
    ----------
    settings : TunerSettings
    options : SwarmOptions
    bounds : dict of axis -> GainBounds

    """

    settings: TunerSettings = dataclasses.field(default_factory=TunerSettings)
    options: SwarmOptions = dataclasses.field(default_factory=SwarmOptions)
    bounds: dict[str, GainBounds] = dataclasses.field(
        default_factory=lambda: {axis: GainBounds() for axis in AXES})

    def settle_time(self, sample_period: float) -> float:
        """Return the settle time after a gain switch [s] (``settle_samples`` samples of Ts)."""
        return self.settings.settle_samples * sample_period


def check_bounds_against_axes(config: TunerConfig, axes: Mapping[str, Any]) -> None:
    """
    Refuse search bounds that leave an axis's hard gain limits (before any node starts).

    The axis nodes refuse gains outside their limits (the ranges of ``kpp``, ``kvp``, ``kvi``
    of each axis's ``gain_limits``, shape (3, 2), e.g.
    :class:`servo_axis_sim.axis_model.AxisParameters`), and the tuner refuses bounds outside
    them when a tuning starts; ``xy_tune`` checks the same before it starts a graph.

    Raises
    ------
    ValueError
        Naming the bound and the admitted range.

    """
    for axis in AXES:
        limits = axes[axis].gain_limits
        for index, gain in enumerate(GAIN_NAMES):
            reason = bounds_reason(f'bounds.{axis}.{gain}', getattr(config.bounds[axis], gain),
                                   (float(limits[index, 0]), float(limits[index, 1])))
            if reason:
                raise ValueError(reason)


def hard_limit_bounds_section(axes: Mapping[str, Any]) -> str:
    """
    Return a tuner params-file section whose search box is every axis node's hard limits.

    Appended to a table's params file, it widens the tuning to all the gains the axis nodes
    admit (:attr:`~servo_axis_sim.axis_model.AxisParameters.gain_limits`): the box in which
    margin-constrained tuning is shown (``scripts/safe_tuning_comparison.py``).
    """
    lines = ['', f'/{NODE_NAME}:', '  ros__parameters:', '    bounds:']
    for axis in AXES:
        limits = axes[axis].gain_limits
        ranges = ', '.join(f'{gain}: [{float(limits[i, 0])!r}, {float(limits[i, 1])!r}]'
                           for i, gain in enumerate(GAIN_NAMES))
        lines.append(f'      {axis}: {{{ranges}}}')
    return '\n'.join(lines) + '\n'


def load_tuner_config(path: str | Path | None, namespace: str = '/') -> TunerConfig:
    """
    Read the parameters a params file gives the tuner node in ``namespace``.

    Parameters
    ----------
    path : path or None
        The params file; None, or a file none of whose entries applies to
        ``<namespace>/ipso_tuner`` (rcl's rules, :mod:`xy_tune_common.params_file`), gives
        the defaults (the paper's Table 1).
    namespace : str
        The table's namespace.

    Returns
    -------
    TunerConfig

    Raises
    ------
    ValueError
        Naming the file and the parameter that is unknown or inadmissible.

    """
    if path is None:
        return TunerConfig()
    node = join_name(namespace, NODE_NAME)
    values, sources = node_parameters(read_params_file(path), node)
    groups: dict[str, dict[str, Any]] = {'settings': {}, 'options': {},
                                         **{axis: {} for axis in AXES}}
    settings_names, option_names = field_specs(TunerSettings), field_specs(SwarmOptions)
    for name, value in values.items():
        axis, _, gain = name.removeprefix('bounds.').partition('.')
        if name in settings_names:
            groups['settings'][name] = value
        elif name in option_names:
            groups['options'][name] = value
        elif name.startswith('bounds.') and axis in AXES:
            groups[axis][gain] = tuple(value) if isinstance(value, list) else value
        elif not is_ros_own_parameter(name):
            raise ValueError(f'{sources[name]}: unknown parameter {name} (node {node})')
    for axis in AXES:
        for gain, pair in groups[axis].items():
            reason = bounds_reason(f'bounds.{axis}.{gain}', pair)
            if reason:
                raise ValueError(f'{path}: {node}: {reason}')
    try:
        return TunerConfig(settings=from_mapping(TunerSettings, groups['settings']),
                           options=from_mapping(SwarmOptions, groups['options']),
                           bounds={axis: from_mapping(GainBounds, groups[axis])
                                   for axis in AXES})
    except ValueError as error:
        raise ValueError(f'{path}: {node}: {error}') from None
