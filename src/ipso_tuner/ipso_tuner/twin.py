"""
The offline digital twin: gain sets -> the paper's fitness, without ROS.

The same cores as the node graph: :func:`servo_axis_sim.xy_table.simulate_circle` runs both
axes on the circle for a whole batch of gain sets at once, :mod:`contour_eval.metrics`
computes the fitness (eq. 11 as RMS tracking error) and the contour error. Each evaluation
starts at rest at the circle's start point, runs the lead-in and a settle time with the
candidate's gains, then evaluates one full period (see ``docs/architecture.md``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contour_eval.metrics import ContourMetrics, evaluate_contour
from ipso_tuner.run_log import gains_to_dict
from servo_axis_sim.table_config import TableConfig
from servo_axis_sim.xy_table import CircleRun, simulate_circle

FloatArray = NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class GainEvaluation:
    """
    A batch of gain sets evaluated on one circle period.

    Attributes
    ----------
    gains : ndarray, shape (B, 6)
        ``[kxpp, kxvp, kxvi, kypp, kyvp, kyvi]`` per row [1/s, V*s/mm, V/mm].
    fitness : ndarray, shape (B,)
        RMS tracking error of eq. 11 [mm]; NaN where infeasible.
    feasible : ndarray of bool, shape (B,)
        False where an axis tripped.
    reasons : list of str
        Why each infeasible row is infeasible ('' where feasible).
    metrics : ContourMetrics
        All metrics, arrays of shape (B,) (NaN where infeasible).
    run : CircleRun
        The simulated samples.
    table : TableConfig
        The table and circle simulated.

    """

    gains: FloatArray
    fitness: FloatArray
    feasible: NDArray[np.bool_]
    reasons: list[str]
    metrics: ContourMetrics
    run: CircleRun
    table: TableConfig

    def samples(self, index: int = 0) -> tuple[FloatArray, ...]:
        """Return ``(t_s, x_ref_mm, y_ref_mm, x_mm, y_mm)`` of one row, each shape (N,)."""
        run = self.run
        t = (run.first_seq + np.arange(run.x_ref.shape[-1])) * self.table.trajectory.sample_period
        return t, run.x_ref, run.y_ref, run.x_feedback[index], run.y_feedback[index]

    def samples_table(self, index: int = 0) -> dict[str, FloatArray]:
        """Return the samples of one row as a column mapping (the samples.csv columns)."""
        return dict(zip(('t_s', 'x_ref_mm', 'y_ref_mm', 'x_mm', 'y_mm'), self.samples(index)))

    def metrics_dict(self, index: int = 0) -> dict[str, Any]:
        """Return one row's metrics with units in the key names (``metrics.json``)."""
        m = {name: float(np.asarray(value)[index])
             for name, value in self.metrics.as_dict().items()}
        return {
            'gains': gains_to_dict(self.gains[index]),
            'feasible': bool(self.feasible[index]),
            'reason': self.reasons[index],
            'fitness_mm': m['fitness'],
            'contour_error_max_mm': m['contour_error_max'],
            'contour_error_rms_mm': m['contour_error_rms'],
            'circular_deviation_mm': m['circular_deviation'],
            'worst_contour_angle_rad': m['worst_contour_angle'],
            'follow_error_max_mm': {'x': m['follow_error_max_x'], 'y': m['follow_error_max_y']},
            'follow_error_rms_mm': {'x': m['follow_error_rms_x'], 'y': m['follow_error_rms_y']},
            'plant_constant_E_V_s2_per_mm': {'x': self.table.x.plant_constant(),
                                             'y': self.table.y.plant_constant()},
            'circle': {'radius_mm': self.table.trajectory.radius,
                       'feed_mm_min': self.table.trajectory.feed},
        }


def evaluate_gains(table: TableConfig, gains: ArrayLike, *,
                   settle_time: float | None = None) -> GainEvaluation:
    """
    Simulate gain sets on the table's circle and compute their metrics.

    Parameters
    ----------
    table : TableConfig
        Both axes' plant and drive, and the circle.
    gains : array_like, shape (6,) or (B, 6)
        Gain sets ``[kxpp, kxvp, kxvi, kypp, kyvp, kyvi]``.
    settle_time : float, optional
        Time with the candidate gains after the lead-in before the evaluated period [s];
        None = the simulator's default.

    Returns
    -------
    GainEvaluation

    """
    gains = np.atleast_2d(np.asarray(gains, dtype=float))
    options = {} if settle_time is None else {'settle_time': settle_time}
    run = simulate_circle(table, gains, table.trajectory, **options)
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    feasible = ~np.asarray(run.tripped, dtype=bool)
    invalid = ContourMetrics.invalid(shape=feasible.shape)
    metrics = ContourMetrics(**{name: np.where(feasible, value, invalid.as_dict()[name])
                                for name, value in metrics.as_dict().items()})
    reasons = [reason if not ok else '' for reason, ok in zip(run.trip_reason, feasible)]
    return GainEvaluation(gains=gains, fitness=np.asarray(metrics.fitness, dtype=float),
                          feasible=feasible, reasons=reasons, metrics=metrics, run=run,
                          table=table)


class TwinObjective:
    """
    The tuning objective on the twin, for :func:`ipso_tuner.swarm.minimize` (vectorized).

    Parameters
    ----------
    table : TableConfig
        The simulated table and tuning circle.
    settle_time : float, optional
        See :func:`evaluate_gains`.

    Attributes
    ----------
    nfev : int
        Gain sets evaluated so far.
    simulated_samples : int
        Simulated motion so far, summed over the gain sets [samples of ``Ts``]; lead-in,
        settle time and evaluated period of every gain set.
    last : GainEvaluation or None
        The most recent batch.

    """

    def __init__(self, table: TableConfig, *, settle_time: float | None = None) -> None:
        self.table = table
        self.settle_time = settle_time
        self.nfev = 0
        self.simulated_samples = 0
        self.last: GainEvaluation | None = None

    @property
    def simulated_time_s(self) -> float:
        """Simulated motion so far, summed over the gain sets [s]."""
        # One rounding, of the exact sample count.
        return self.simulated_samples * self.table.trajectory.sample_period

    def evaluate(self, gains: ArrayLike) -> GainEvaluation:
        """Evaluate a batch of gain sets (shape (B, 6)) and keep the counts."""
        evaluation = evaluate_gains(self.table, gains, settle_time=self.settle_time)
        run = evaluation.run
        self.nfev += len(evaluation.fitness)
        # Whole samples, not seconds: an integer sum does not depend on how a run was split
        # into batches or resumed, so the time in result.json is the same bit for bit.
        self.simulated_samples += len(evaluation.fitness) * (run.first_seq
                                                             + run.x_ref.shape[-1])
        self.last = evaluation
        return evaluation

    def __call__(self, gains: ArrayLike) -> FloatArray:
        """Return the fitness (shape (B,), NaN = infeasible) of a batch of gain sets."""
        return self.evaluate(gains).fitness
