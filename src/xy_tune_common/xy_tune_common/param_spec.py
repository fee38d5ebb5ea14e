"""
Parameter metadata carried by the core dataclasses (no ROS import).

Every configurable field of a core dataclass is declared as
``name: float = field(default=..., metadata=spec('what it is', 'unit', low, high))``.
The nodes turn that metadata into ROS ``ParameterDescriptor`` objects
(:mod:`xy_tune_common.ros_parameters`), the offline twin validates YAML files with it: one
source of truth for names, units, ranges and the reason a value is refused.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

T = TypeVar('T')

SPEC_KEY = 'xy_servo_tune_spec'


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """
    Description, unit and admissible values of one parameter.

    Parameters
    ----------
    description : str
        What the parameter means, in a sentence.
    unit : str
        Physical unit, e.g. ``'mm'``, ``'1/s'``; ``'-'`` for dimensionless, ``''`` for text.
    low, high : float or None
        Inclusive range of a numeric parameter (of every element of an array parameter).
    choices : tuple of str, optional
        Admissible values of a text parameter.
    length : int or None
        Required number of elements of an array parameter.

    """

    description: str
    unit: str = '-'
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    length: int | None = None
    read_only: bool = False

    def full_description(self) -> str:
        """Return the description with its unit appended, as shown by ``ros2 param describe``."""
        return f'{self.description} [{self.unit}]' if self.unit else self.description


def spec(description: str, unit: str = '-', low: float | None = None,
         high: float | None = None, *, choices: Sequence[str] = (),
         length: int | None = None, read_only: bool = False) -> dict[str, ParamSpec]:
    """
    Build the ``metadata`` mapping of a dataclass field.

    Returns
    -------
    dict
        ``{SPEC_KEY: ParamSpec(...)}``, to pass as ``dataclasses.field(metadata=...)``.

    """
    return {SPEC_KEY: ParamSpec(description, unit, low, high, tuple(choices), length,
                                read_only)}


def field_specs(cls: type) -> dict[str, tuple[dataclasses.Field, ParamSpec]]:
    """
    Return the specified fields of a dataclass, in declaration order.

    Parameters
    ----------
    cls : type
        A dataclass whose fields carry :func:`spec` metadata.

    Returns
    -------
    dict
        Field name -> (field, spec) for every field that has a spec.

    """
    return {f.name: (f, f.metadata[SPEC_KEY]) for f in dataclasses.fields(cls)
            if SPEC_KEY in f.metadata}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_value(name: str, param: ParamSpec, value: Any, expected: Any) -> str | None:
    """
    Say why ``value`` is not admissible for a parameter, or return None.

    Parameters
    ----------
    name : str
        Parameter name, used in the message.
    param : ParamSpec
        The parameter's spec.
    value : object
        The proposed value.
    expected : object
        The default value; its Python type is the parameter's type (``float``, ``int``,
        ``bool``, ``str``, or a tuple/list of floats for an array parameter).

    Returns
    -------
    str or None
        A reason a user can read, naming the parameter, or None when the value is fine.

    """
    if isinstance(expected, bool):
        return None if isinstance(value, bool) else f'{name} must be true or false'
    if isinstance(expected, str):
        if isinstance(value, bool):
            # YAML 1.1 (rcl's parameter files, ros2 param set) reads unquoted off/on/no/yes
            # as booleans, and feedforward_mode has the choice 'off'.
            return (f'{name} must be a string, got the boolean {value}: YAML reads unquoted '
                    "off/on/no/yes as booleans, quote the value (e.g. 'off')")
        if not isinstance(value, str):
            return f'{name} must be a string'
        if param.choices and value not in param.choices:
            return f'{name} must be one of {", ".join(param.choices)}, not {value!r}'
        return None
    if isinstance(expected, (list, tuple)):
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            return f'{name} must be an array of numbers'
        if param.length is not None and len(value) != param.length:
            return f'{name} must have {param.length} elements, got {len(value)}'
        for element in value:
            reason = _check_number(name, param, element, integer=False)
            if reason:
                return reason
        return None
    return _check_number(name, param, value, integer=isinstance(expected, int))


def _check_number(name: str, param: ParamSpec, value: Any, *, integer: bool) -> str | None:
    if not _is_number(value):
        return f'{name} must be {"an integer" if integer else "a number"}, got {value!r}'
    if integer and not isinstance(value, int):
        return f'{name} must be an integer, got {value!r}'
    if not math.isfinite(value):
        return f'{name} must be finite, got {value}'
    unit = f' {param.unit}' if param.unit not in ('', '-') else ''
    if param.low is not None and value < param.low:
        return f'{name} = {value} is below its minimum {param.low}{unit}'
    if param.high is not None and value > param.high:
        return f'{name} = {value} is above its maximum {param.high}{unit}'
    return None


def from_mapping(cls: type[T], values: Mapping[str, Any], *, base: T | None = None) -> T:
    """
    Build a dataclass instance from a mapping, validating every specified field.

    Parameters
    ----------
    cls : type
        The dataclass.
    values : Mapping
        Field name -> value; names that are not fields of ``cls`` are refused.
    base : instance of cls, optional
        Values for the fields missing from ``values`` (else the field defaults).

    Returns
    -------
    instance of cls

    Raises
    ------
    ValueError
        Naming the first unknown or inadmissible parameter and the reason.

    """
    base = base if base is not None else cls()
    specs = field_specs(cls)
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise ValueError(f'unknown parameter(s) for {cls.__name__}: {", ".join(unknown)}')
    changes = {}
    for name, value in values.items():
        default = getattr(base, name)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        reason = check_value(name, specs[name][1], value, default)
        if reason:
            raise ValueError(reason)
        changes[name] = tuple(float(v) for v in value) if isinstance(default, tuple) else value
    return dataclasses.replace(base, **changes)


def validate_fields(instance: Any) -> None:
    """
    Check every specified field of a frozen dataclass instance, from its ``__post_init__``.

    An int given for a float field is converted in place (YAML and ``-p`` give ``1`` for
    ``1.0``).

    Raises
    ------
    ValueError
        Naming the first inadmissible field and the reason.

    """
    for name, (fld, param) in field_specs(type(instance)).items():
        value = getattr(instance, name)
        if isinstance(fld.default, float) and isinstance(value, int) \
                and not isinstance(value, bool):
            value = float(value)
            object.__setattr__(instance, name, value)
        reason = check_value(name, param, value, fld.default)
        if reason:
            raise ValueError(reason)


def to_mapping(instance: Any) -> dict[str, Any]:
    """Return the specified fields of a dataclass instance as plain Python values."""
    return {name: getattr(instance, name) for name in field_specs(type(instance))}


def refuse_out_of_range(cls: type, values: Mapping[str, Any]) -> None:
    """
    Refuse values a node would refuse for its parameters of the same names.

    Parameters
    ----------
    cls : type
        The dataclass whose fields carry the parameters' specs (e.g. ``TunerSettings``).
    values : mapping of str -> object
        Parameter name -> proposed value.

    Raises
    ------
    ValueError
        With :func:`check_value`'s reason for the first value that is not admissible.

    """
    specs = field_specs(cls)
    for name, value in values.items():
        field, param = specs[name]
        reason = check_value(name, param, value, field.default)
        if reason:
            raise ValueError(reason)
