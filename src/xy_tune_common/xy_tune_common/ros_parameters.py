"""
Map core dataclasses with :mod:`xy_tune_common.param_spec` metadata onto ROS parameters.

Used by every node of the graph: each specified field becomes a declared parameter with a
``ParameterDescriptor`` (description with unit, ``FloatingPointRange``/``IntegerRange``), and
:func:`check_parameters` gives the reason a set is refused, for an on-set-parameters callback.

An integer given for a double parameter is taken as that double, both at start-up
(``-p radius:=5``, ``radius: 5`` in a params file) and later through the parameter services
(``ros2 param set /x/axis_sim kpp 300``); rclpy alone refuses it for having the wrong type.
"""

from __future__ import annotations

import difflib
import math
import weakref
from collections.abc import Iterable, Sequence
from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from xy_tune_common.param_spec import ParamSpec, check_value, field_specs
from xy_tune_common.params_file import node_parameters, read_params_file, unknown_parameters

_INTEGER_TO_DOUBLE = {
    Parameter.Type.INTEGER: (Parameter.Type.DOUBLE, float),
    Parameter.Type.INTEGER_ARRAY: (Parameter.Type.DOUBLE_ARRAY, lambda v: [float(x) for x in v]),
}
"""Integer parameter type -> the double type that accepts it, and the value conversion."""

_CONVERTING_NODES: weakref.WeakSet[Node] = weakref.WeakSet()
"""Nodes that have the integer-to-double pre-set callback (rclpy concatenates the lists that
several pre-set callbacks return, so a node must have it once)."""


def _parameter_type(default: Any) -> int:
    if isinstance(default, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(default, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(default, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(default, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(default, (list, tuple)) and all(isinstance(v, str) for v in default) \
            and default:
        return ParameterType.PARAMETER_STRING_ARRAY
    return ParameterType.PARAMETER_DOUBLE_ARRAY


def descriptor(name: str, param: ParamSpec, default: Any) -> ParameterDescriptor:
    """
    Build the ``ParameterDescriptor`` of one parameter from its spec.

    Parameters
    ----------
    name : str
        Full parameter name.
    param : ParamSpec
        Its spec.
    default : object
        Its default value (gives the type).

    Returns
    -------
    rcl_interfaces.msg.ParameterDescriptor

    """
    ptype = _parameter_type(default)
    text = param.full_description()
    if param.choices:
        text += f' (one of: {", ".join(param.choices)})'
    if param.length is not None:
        text += f' ({param.length} elements)'
    desc = ParameterDescriptor(name=name, type=ptype, description=text,
                               read_only=param.read_only)
    if param.low is not None and param.high is not None:
        if ptype == ParameterType.PARAMETER_INTEGER:
            desc.integer_range = [IntegerRange(from_value=int(param.low),
                                               to_value=int(param.high), step=0)]
        elif ptype in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY) \
                and math.isfinite(param.low) and math.isfinite(param.high):
            desc.floating_point_range = [FloatingPointRange(from_value=float(param.low),
                                                            to_value=float(param.high),
                                                            step=0.0)]
    return desc


def as_declared_type(parameter: Parameter, declared_type: int) -> Parameter:
    """
    Return an integer (array) parameter as the double (array) its declared type asks for.

    Parameters
    ----------
    parameter : rclpy.parameter.Parameter
        A proposed value.
    declared_type : int
        The ``ParameterType`` the parameter was declared with.

    Returns
    -------
    rclpy.parameter.Parameter
        The converted parameter, or ``parameter`` itself when no conversion applies (another
        type is left for the type check to refuse).

    """
    target = _INTEGER_TO_DOUBLE.get(parameter.type_)
    if target is None or target[0].value != declared_type:
        return parameter
    double_type, convert = target
    return Parameter(parameter.name, double_type, convert(parameter.value))


def accept_integers_for_doubles(node: Node) -> None:
    """
    Make the parameter services take an integer for a double parameter of ``node``.

    Registers (once per node) a pre-set-parameters callback that converts each integer value
    proposed for a declared double (array) parameter; declaration does not call it.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose parameter sets are converted.

    """
    if node in _CONVERTING_NODES:
        return
    _CONVERTING_NODES.add(node)

    def convert(parameters: list[Parameter]) -> list[Parameter]:
        return [as_declared_type(p, node.describe_parameter(p.name).type)
                if node.has_parameter(p.name) else p for p in parameters]

    node.add_pre_set_parameters_callback(convert)


def declare_dataclass_parameters(node: Node, instance: Any, *, prefix: str = '') -> None:
    """
    Declare one ROS parameter per specified field of a dataclass instance.

    Parameters
    ----------
    node : rclpy.node.Node
        The node to declare on. Values given with ``--ros-args -p`` or a params file override
        the instance's values; they must pass the range checks, else declaration raises. An
        integer override of a double parameter is taken as that double, and so is an integer
        set later through the parameter services (:func:`accept_integers_for_doubles`).
    instance : dataclass instance
        Supplies the defaults (and the types).
    prefix : str
        Prepended to every field name, e.g. ``'bounds.'``.

    """
    accept_integers_for_doubles(node)
    for name, (_, param) in field_specs(type(instance)).items():
        default = getattr(instance, name)
        value = list(default) if isinstance(default, tuple) else default
        full = prefix + name
        desc = descriptor(full, param, default)
        # rclpy has no public access to the start-up overrides (rcl's parsed -p and
        # --params-file values, merged with the constructor's parameter_overrides), and
        # declare_parameter refuses an integer one for a double parameter: convert it in the
        # node's override table, which declare_parameter reads.
        override = node._parameter_overrides.get(full)
        if override is not None:
            node._parameter_overrides[full] = as_declared_type(override, desc.type)
        declared = node.declare_parameter(full, value, desc).value
        # rclpy checks a start-up value against the descriptor's numeric range only; the
        # spec's choices and lengths are checked here, so that a node refuses at start-up what
        # its on-set callback would refuse later (e.g. algorithm:=ga).
        if hasattr(declared, 'tolist'):
            declared = declared.tolist()
        reason = check_value(full, param, declared, default)
        if reason:
            raise ValueError(reason)


def _ros_argument_values(args: Sequence[str], flags: tuple[str, ...]) -> list[str]:
    """Return the token after each of ``flags`` inside ``--ros-args ... [--]``, in order."""
    values, inside = [], False
    for index, token in enumerate(args):
        if token == '--ros-args':
            inside = True
        elif token == '--':
            inside = False
        elif inside and token in flags and index + 1 < len(args):
            values.append(args[index + 1])
    return values


def params_files_in(args: Sequence[str]) -> list[str]:
    """Return the ``--params-file`` paths of the ROS arguments in ``args``, in order."""
    return _ros_argument_values(args, ('--params-file',))


def unknown_start_up_parameters(node: Node, args: Sequence[str]) -> list[str]:
    """
    Return a reason for every params-file entry of ``node`` that it does not declare.

    The files are read by :mod:`xy_tune_common.params_file`, the loader the twin and
    ``xy_tune`` use, with the node's fully qualified name; rclpy's own parameters are allowed.

    Parameters
    ----------
    node : rclpy.node.Node
        The node, after it declared its parameters.
    args : sequence of str
        The process's command line (its ``--ros-args`` give the params files).

    Returns
    -------
    list of str
        ``'<file>: <entry>: unknown parameter <name>'``, empty when every key is known.

    """
    entries = [entry for path in params_files_in(args) for entry in read_params_file(path)]
    values, sources = node_parameters(entries, node.get_fully_qualified_name())
    for name in overrides_in(args):
        sources.setdefault(name, f'-p {name}:=...')
        values.setdefault(name, None)
    declared = [name for name in values if node.has_parameter(name)]
    return [f'{sources[name]}: unknown parameter {name} (node '
            f'{node.get_fully_qualified_name()}){_closest_hint(node, name)}'
            for name in unknown_parameters(values, declared)]


def overrides_in(args: Sequence[str]) -> list[str]:
    """Return the parameter names of the ``-p`` / ``--param`` overrides in ``args``, in order."""
    return [assignment.split(':=', 1)[0]
            for assignment in _ros_argument_values(args, ('-p', '--param'))
            if ':=' in assignment]


def _closest_hint(node: Node, name: str) -> str:
    """Return ``'; did you mean kpp?'`` for the declared name closest to ``name``, or ''."""
    declared = list(node.get_parameters_by_prefix(''))
    close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
    return f'; did you mean {close[0]}?' if close else ''


QUOTING_HINT = ("rcl reads an unquoted value as YAML: y, n, yes, no, on, off, true and false "
                "are booleans and digits numbers; quote a string, e.g. -p \"axis:='y'\"")
"""Said with a start-up value of the wrong type (the README's own ``-p axis:=y`` once)."""


def read_dataclass_parameters(node: Node, cls: type, *, prefix: str = '') -> dict[str, Any]:
    """
    Read the current values of the parameters declared for ``cls``.

    Returns
    -------
    dict
        Field name -> value (arrays as tuples of float).

    """
    values = {}
    for name in field_specs(cls):
        value = node.get_parameter(prefix + name).value
        values[name] = tuple(float(v) for v in value) if isinstance(value, (list, tuple)) \
            or hasattr(value, 'tolist') else value
    return values


def check_parameters(parameters: Iterable[Parameter], cls: type, defaults: Any, *,
                     prefix: str = '') -> SetParametersResult:
    """
    Validate a parameter set against the specs of ``cls``.

    Parameters that do not belong to ``cls`` (other names) are left alone. This is meant to be
    called from an on-set-parameters callback; a refusal leaves every parameter unchanged.

    Parameters
    ----------
    parameters : iterable of rclpy.parameter.Parameter
        The proposed parameters.
    cls : type
        The dataclass whose fields are parameters.
    defaults : instance of cls
        Gives each parameter's type.
    prefix : str
        The prefix the fields were declared with.

    Returns
    -------
    rcl_interfaces.msg.SetParametersResult
        ``successful=False`` with a reason naming the parameter when any value is refused.

    """
    specs = field_specs(cls)
    for parameter in parameters:
        if not parameter.name.startswith(prefix):
            continue
        name = parameter.name[len(prefix):]
        if name not in specs:
            continue
        value = parameter.value
        if hasattr(value, 'tolist'):
            value = value.tolist()
        default = getattr(defaults, name)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        reason = check_value(parameter.name, specs[name][1], value, default)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
    return SetParametersResult(successful=True)
