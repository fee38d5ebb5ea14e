"""
Map core dataclasses with :mod:`servo_axis_sim.param_spec` metadata onto ROS parameters.

Used by every node of the graph: each specified field becomes a declared parameter with a
``ParameterDescriptor`` (description with unit, ``FloatingPointRange``/``IntegerRange``), and
:func:`check_parameters` gives the reason a set is refused, for an on-set-parameters callback.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

from servo_axis_sim.param_spec import ParamSpec, check_value, field_specs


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


def declare_dataclass_parameters(node: Node, instance: Any, *, prefix: str = '') -> None:
    """
    Declare one ROS parameter per specified field of a dataclass instance.

    Parameters
    ----------
    node : rclpy.node.Node
        The node to declare on. Values given with ``--ros-args -p`` or a params file override
        the instance's values; they must pass the range checks, else declaration raises.
    instance : dataclass instance
        Supplies the defaults (and the types).
    prefix : str
        Prepended to every field name, e.g. ``'bounds.'``.

    """
    for name, (_, param) in field_specs(type(instance)).items():
        default = getattr(instance, name)
        value = list(default) if isinstance(default, tuple) else default
        full = prefix + name
        node.declare_parameter(full, value, descriptor(full, param, default))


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
