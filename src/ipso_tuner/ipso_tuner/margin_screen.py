"""
Stability margins as constraints of the search: candidates screened before they run (no ROS).

A :class:`MarginScreen` holds each axis' measured plant (a drive measurement,
:mod:`servo_model.measurement`, read on its coherent band) and the least margins a
candidate must keep. :meth:`MarginScreen.screen` predicts the margins of both loops of both
axes for a batch of candidates with the same code as the model-based margins
(:func:`servo_model.loop_margins.loop_margins_batch`) and says which candidates fall below
the limits: those are ``unsafe``, never set on an axis, cost no circle and are told to the
optimizer as infeasible. The optimizer knows nothing of it; the tuning session records what
it says.

The velocity loop is read with the position loop closed, the position loop with the velocity
loop closed; a loop without a crossover on the measured band has an infinite margin there
(the position loop of a low ``kpp`` crosses over below the band, where its phase margin is
that of a P loop around an integrator, about 90 deg).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ipso_tuner.tuner_config import TunerSettings
from servo_model.loop_margins import LoopMargins, PlantResponse, loop_margins_batch
from xy_tune_common.names import AXES
from xy_tune_common.param_spec import refuse_out_of_range

LOOPS = ('velocity_loop', 'position_loop')


@dataclasses.dataclass(frozen=True)
class MarginLimits:
    """
    Least stability margins of every loop of every axis.

    Attributes
    ----------
    min_gain_margin_db : float
        Least gain margin [dB]; 0 = not constrained.
    min_phase_margin_deg : float
        Least phase margin [deg]; 0 = not constrained.
    margin_guard_db, margin_guard_deg : float
        Guard band the screen adds to each limit that is set [dB, deg]: a predicted margin
        must hold the limit plus the guard, so that the scatter of a measured plant about
        the physical one cannot let a candidate below the limit run.

    """

    min_gain_margin_db: float = 0.0
    min_phase_margin_deg: float = 0.0
    margin_guard_db: float = 0.0
    margin_guard_deg: float = 0.0

    def __post_init__(self) -> None:
        """Refuse negative or non-finite limits, and a phase margin of 90 deg or more."""
        for name in ('margin_guard_db', 'margin_guard_deg'):
            guard = getattr(self, name)
            if not (math.isfinite(guard) and guard >= 0.0):
                raise ValueError(f'the {name} must be 0 or more, got {guard}')
        if not (math.isfinite(self.min_gain_margin_db) and self.min_gain_margin_db >= 0.0):
            raise ValueError(f'the least gain margin must be 0 dB (off) or more, got '
                             f'{self.min_gain_margin_db}')
        if not (math.isfinite(self.min_phase_margin_deg)
                and 0.0 <= self.min_phase_margin_deg < 90.0):
            raise ValueError(f'the least phase margin must be 0 deg (off) to below 90 deg, '
                             f'got {self.min_phase_margin_deg}')

    @classmethod
    def chosen(cls, settings: TunerSettings, min_gain_margin_db: float | None,
               min_phase_margin_deg: float | None) -> MarginLimits:
        """
        Return the limits of ``xy_tune``'s options, or where None the tuner's parameters.

        Raises
        ------
        ValueError
            For limits out of range, before anything starts.

        """
        values = {'min_gain_margin_db': settings.min_gain_margin_db
                  if min_gain_margin_db is None else float(min_gain_margin_db),
                  'min_phase_margin_deg': settings.min_phase_margin_deg
                  if min_phase_margin_deg is None else float(min_phase_margin_deg),
                  'margin_guard_db': settings.margin_guard_db,
                  'margin_guard_deg': settings.margin_guard_deg}
        # The tuner node's own range: what the node would refuse is refused here first.
        refuse_out_of_range(TunerSettings, values)
        return cls(**values)

    @property
    def active(self) -> bool:
        """Whether any limit is set."""
        return self.min_gain_margin_db > 0.0 or self.min_phase_margin_deg > 0.0

    def violations(self, margins: Mapping[str, LoopMargins]) -> list[str]:
        """
        Say which margins of ``{axis: LoopMargins}`` fall below the limits.

        A margin that is NaN counts as below (it could not be read).

        Returns
        -------
        list of str
            One phrase per violation, e.g. ``'x velocity loop 4.1 dB < 6 dB'``; empty when
            every margin meets the limits.

        """
        found = []
        for axis, loops in margins.items():
            for loop in LOOPS:
                margin = getattr(loops, loop)
                name = f'{axis} {loop.replace("_", " ")}'
                for value, limit, guard, unit in (
                        (margin.gain_margin_db, self.min_gain_margin_db, self.margin_guard_db,
                         'dB'),
                        (margin.phase_margin_deg, self.min_phase_margin_deg,
                         self.margin_guard_deg, 'deg')):
                    if limit > 0.0 and not value >= limit + guard:
                        band = f' + {guard:g} {unit} guard' if guard > 0.0 else ''
                        found.append(f'{name} {value:.1f} {unit} < {limit:g} {unit}{band}')
        return found

    def slack(self, margins: Mapping[str, Mapping[str, Mapping[str, float]]]) -> dict[str, Any]:
        """
        Say by how much margins (``{axis: {loop: {gain_margin_db, ...}}}``) hold the limits.

        Without the guard band: this is the check of a run's final gains on the plant model.

        Returns
        -------
        dict
            ``holds`` (every set limit met), and per limit that is set the least margin over
            the loops less the limit (``gain_margin_slack_db``, ``phase_margin_slack_deg``;
            negative: below it) and the loop it is on.

        """
        report: dict[str, Any] = {'holds': True}
        for key, limit, label in (('gain_margin_db', self.min_gain_margin_db, 'gain_margin'),
                                  ('phase_margin_deg', self.min_phase_margin_deg,
                                   'phase_margin')):
            if limit <= 0.0:
                continue
            values = {f'{axis} {loop.replace("_", " ")}': float(margins[axis][loop][key])
                      for axis in AXES for loop in LOOPS}
            worst = min(values, key=lambda name: values[name])
            unit = key.rsplit('_', 1)[1]
            report[f'{label}_slack_{unit}'] = values[worst] - limit
            report[f'{label}_worst_loop'] = worst
            report['holds'] = report['holds'] and values[worst] >= limit
        return report

    def to_dict(self) -> dict[str, float]:
        """Return the limits as plain floats."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ScreenResult:
    """
    What the screen says of a batch of ``G`` candidates.

    Attributes
    ----------
    safe : ndarray of bool, shape (G,)
        Whether every margin meets the limits.
    margins : list of dict, length G
        Predicted ``{axis: LoopMargins}`` of each candidate.
    reasons : list of str, length G
        Why a candidate is unsafe (the violations, ``'; '``-joined); empty when safe.

    """

    safe: NDArray[np.bool_]
    margins: list[dict[str, LoopMargins]]
    reasons: list[str]


class MarginScreen:
    """
    Predict the margins of candidates on measured plants and screen them against limits.

    Parameters
    ----------
    plants : mapping of axis -> PlantResponse
        The measured plant of each axis (``'x'``, ``'y'``).
    computation_delay : mapping of axis -> bool
        Whether each axis' drive applies its output one loop cycle late.
    limits : MarginLimits
        The least margins.

    """

    def __init__(self, plants: Mapping[str, PlantResponse],
                 computation_delay: Mapping[str, bool], limits: MarginLimits) -> None:
        if set(plants) != set(AXES) or set(computation_delay) != set(AXES):
            raise ValueError(f'a plant and a computation delay for each of {AXES}')
        self.plants = dict(plants)
        self.computation_delay = dict(computation_delay)
        self.limits = limits

    def predict(self, candidates: ArrayLike) -> list[dict[str, LoopMargins]]:
        """
        Return the predicted margins of every candidate.

        Parameters
        ----------
        candidates : array_like, shape (G, 6)
            ``[x.kpp 1/s, x.kvp V*s/mm, x.kvi V/mm, y.kpp, y.kvp, y.kvi]`` per candidate.

        Returns
        -------
        list of dict of axis -> LoopMargins, length G

        """
        rows = np.atleast_2d(np.asarray(candidates, dtype=np.float64))
        if rows.ndim != 2 or rows.shape[1] != 3 * len(AXES):
            raise ValueError(f'candidates must have shape (G, 6), got {rows.shape}')
        per_axis = {axis: loop_margins_batch(self.plants[axis], rows[:, 3 * i:3 * i + 3],
                                             computation_delay=self.computation_delay[axis])
                    for i, axis in enumerate(AXES)}
        return [{axis: per_axis[axis][g] for axis in AXES} for g in range(rows.shape[0])]

    def start_refusal(self, gains: ArrayLike) -> str:
        """
        Say why a run may not start from the axes' gains (shape (6,)), or return ''.

        A run that starts from gains below the limits could not keep them: its initial
        evaluation, and the gains it restores, would be unsafe.
        """
        reason = self.screen(np.asarray(gains, dtype=np.float64)[None]).reasons[0]
        if not reason:
            return ''
        return (f"the axes' gains are below the margin limits on the measured plants "
                f'({reason}): start from safer gains or lower the limits')

    def screen(self, candidates: ArrayLike) -> ScreenResult:
        """Predict the margins of ``candidates`` (G, 6) and say which are safe."""
        margins = self.predict(candidates)
        violations = [self.limits.violations(m) for m in margins]
        return ScreenResult(safe=np.array([not v for v in violations], dtype=bool),
                            margins=margins, reasons=['; '.join(v) for v in violations])


def measurement_seed(seed: int, axis: str) -> int:
    """
    Return the seed of an axis's frequency-response test signal in a tuning run with ``seed``.

    The online tuner sends it in the axis node's ``MeasureFrequencyResponse`` goal, whose
    phases come from ``numpy.random.default_rng(goal.seed)``; the offline run measures the
    twin with the same generator, so both measure an axis with the same test signal.

    Parameters
    ----------
    seed : int
        The run's seed (>= 0).
    axis : str
        ``'x'`` or ``'y'``.

    Returns
    -------
    int

    """
    return seed * len(AXES) + AXES.index(axis)


def margins_to_dict(margins: Mapping[str, LoopMargins]) -> dict[str, Any]:
    """Return ``{axis: {loop: {gain_margin_db, phase_margin_deg, ...}}}`` of plain floats."""
    return {axis: loops.to_dict() for axis, loops in margins.items()}
