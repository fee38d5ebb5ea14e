"""
Gain vectors, per-axis gain mappings and the search box of one axis (no ROS import).

The optimizer's gain vector is ``[x.kpp, x.kvp, x.kvi, y.kpp, y.kvp, y.kvi]`` (the paper's
X1..X6, Table 1); :func:`gains_to_dict` / :func:`gains_to_vector` convert. :class:`GainBounds`
is the search box of one axis; its fields are the tuner's parameters ``bounds.<axis>.<gain>``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from xy_tune_common.names import AXES, GAIN_NAMES
from xy_tune_common.param_spec import spec

Gains = dict[str, dict[str, float]]
"""Gains of both axes: ``{'x': {'kpp': .., 'kvp': .., 'kvi': ..}, 'y': {...}}``."""


@dataclasses.dataclass(frozen=True)
class GainBounds:
    """Search range of the three gains of one axis (defaults: the paper's Table 1)."""

    kpp: tuple[float, float] = dataclasses.field(default=(50.0, 500.0), metadata=spec(
        'Search range [low, high] of the position-loop gain Kpp', '1/s', 0.0, 1e5, length=2))
    kvp: tuple[float, float] = dataclasses.field(default=(0.02, 0.06), metadata=spec(
        'Search range [low, high] of the velocity-loop proportional gain Kvp', 'V*s/mm',
        0.0, 1e3, length=2))
    kvi: tuple[float, float] = dataclasses.field(default=(0.0, 1.0), metadata=spec(
        'Search range [low, high] of the velocity-loop integral gain Kvi', 'V/mm',
        0.0, 1e5, length=2))


def bounds_reason(name: str, pair: ArrayLike,
                  limits: tuple[float, float] | None = None) -> str | None:
    """
    Say why a ``[low, high]`` search range is not admissible, or return None.

    Parameters
    ----------
    name : str
        Parameter name for the message, e.g. ``'bounds.x.kpp'``.
    pair : array_like, shape (2,)
        The proposed range.
    limits : (float, float), optional
        The range the axis node admits for that gain (from its parameter descriptor).

    Returns
    -------
    str or None

    """
    values = np.asarray(pair, dtype=float)
    if values.shape != (2,) or not np.all(np.isfinite(values)):
        return f'{name} must be two finite numbers [low, high]'
    low, high = float(values[0]), float(values[1])
    if low >= high:
        return f'{name} must have low < high, got [{low}, {high}]'
    if limits is not None and (low < limits[0] or high > limits[1]):
        return (f'{name} = [{low}, {high}] is outside the range the axis node admits, '
                f'[{limits[0]}, {limits[1]}]')
    return None


def bounds_to_dict(bounds: Mapping[str, GainBounds]) -> dict[str, dict[str, list[float]]]:
    """Return ``{axis: {gain: [low, high]}}`` for both axes."""
    return {axis: {gain: list(getattr(bounds[axis], gain)) for gain in GAIN_NAMES}
            for axis in AXES}


def bounds_matrix(bounds: Mapping[str, GainBounds]) -> NDArray[np.float64]:
    """Return the optimizer's search box, shape (6, 2), in the gain-vector order."""
    return np.array([getattr(bounds[axis], gain) for axis in AXES for gain in GAIN_NAMES],
                    dtype=float)


def gains_to_dict(vector: ArrayLike) -> Gains:
    """Map a gain vector of shape (6,) to ``{axis: {gain: value}}``."""
    values = np.asarray(vector, dtype=float).reshape(len(AXES), len(GAIN_NAMES))
    return {axis: {gain: float(values[a, g]) for g, gain in enumerate(GAIN_NAMES)}
            for a, axis in enumerate(AXES)}


def gains_to_vector(gains: Gains) -> NDArray[np.float64]:
    """Inverse of :func:`gains_to_dict`; shape (6,)."""
    return np.array([gains[axis][gain] for axis in AXES for gain in GAIN_NAMES], dtype=float)
