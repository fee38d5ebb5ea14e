"""
When a tuning may stop before its budget: the stall rule (``--stop-when-stalled G``).

On a machine every evaluation is a circle of machine time. A run whose best has improved by
less than a stated fraction over its last ``G`` generations has, on the benchmark problems
(docs/benchmarks.md, "Stopping when stalled"), little left to gain, so a user may trade the
rest of the budget for machine time. The rule is off by default: the paper runs its fixed
budget (Table 1, N = 50 generations).

The rule only ends a run early; it never changes what the optimizer proposes. A stopped run
is therefore exactly the first generations of the full run with the same seed, which is how
the benchmark measures it on full runs' records.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from ipso_tuner.tuner_config import TunerSettings
from xy_tune_common.param_spec import refuse_out_of_range


@dataclasses.dataclass(frozen=True)
class StallRule:
    """
    Stop once the run's best improved by less than ``tolerance`` over ``generations``.

    Attributes
    ----------
    generations : int
        ``G``, the generations looked back over; 0 turns the rule off.
    tolerance : float
        The least relative improvement over ``G`` generations that lets the run go on
        (a fraction of the best ``G`` generations earlier; 0.001 = 0.1 %). Must be > 0.

    """

    generations: int = 0
    tolerance: float = 0.001

    def __post_init__(self) -> None:
        """Refuse a negative look-back and a tolerance that is not a positive fraction."""
        if isinstance(self.generations, bool) or not isinstance(self.generations, int) \
                or self.generations < 0:
            raise ValueError(f'the stall look-back must be 0 (off) or more generations, got '
                             f'{self.generations!r}')
        if not (math.isfinite(self.tolerance) and 0.0 < self.tolerance < 1.0):
            raise ValueError(f'the stall tolerance must be a fraction above 0 and below 1, '
                             f'got {self.tolerance!r}')

    @classmethod
    def chosen(cls, settings: TunerSettings, generations: int | None,
               tolerance: float | None) -> StallRule:
        """
        Return the rule of ``xy_tune``'s options, or where None the tuner's parameters.

        Raises
        ------
        ValueError
            For values the tuner node would refuse, before anything starts.

        """
        values = {'stop_when_stalled': settings.stop_when_stalled
                  if generations is None else int(generations),
                  'stall_tolerance': settings.stall_tolerance
                  if tolerance is None else float(tolerance)}
        refuse_out_of_range(TunerSettings, values)
        return cls(values['stop_when_stalled'], values['stall_tolerance'])

    @property
    def active(self) -> bool:
        """Whether the rule can stop a run."""
        return self.generations > 0

    def stalled(self, bests: Sequence[float]) -> bool:
        """
        Say whether a run with this best-so-far history has stalled.

        Parameters
        ----------
        bests : sequence of float, length g + 1
            The run's best fitness after each generation so far: ``bests[0]`` before the
            first (the initial gains' evaluation; inf or NaN when there is none),
            ``bests[g]`` after generation ``g`` [any unit; NaN or inf: nothing feasible yet].

        Returns
        -------
        bool
            True when ``g >= G`` and ``bests[g - G] - bests[g] < tolerance * bests[g - G]``
            with a finite ``bests[g - G]``.

        """
        if not self.active or len(bests) <= self.generations:
            return False
        before, now = float(bests[-1 - self.generations]), float(bests[-1])
        if not math.isfinite(before):
            return False
        return before - now < self.tolerance * abs(before)

    def stop_generation(self, bests: Sequence[float]) -> int | None:
        """
        Return the generation after which the rule stops a run of history ``bests``, or None.

        ``bests`` as for :meth:`stalled`, over a whole run; the first ``g`` at which
        ``stalled(bests[:g + 1])`` holds.
        """
        for generation in range(self.generations, len(bests)):
            if self.stalled(bests[:generation + 1]):
                return generation
        return None

    def describe(self) -> str:
        """Return the rule in words (``'off'`` when inactive)."""
        if not self.active:
            return 'off'
        return (f'the best improved by less than {self.tolerance:.3g} (relative) over the '
                f'last {self.generations} generations')

    def to_dict(self) -> dict[str, float | int]:
        """Return the rule as plain numbers (checkpoint, ``result.json``)."""
        return {'generations': self.generations, 'tolerance': self.tolerance}
