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
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contour_eval.metrics import ContourMetrics, evaluate_contour
from ipso_tuner.margin_screen import measurement_seed
from ipso_tuner.run_log import Outcome
from ipso_tuner.tuner_config import OBJECTIVES
from ipso_tuner.tuning_run import AxisMeasurement
from servo_axis_sim.frequency_response import simulate_measurement
from servo_model.measurement import TUNING_MEASUREMENT
from servo_axis_sim.model_margins import axis_margins, closed_loop_spectral_radius
from servo_axis_sim.table_config import TableConfig
from servo_axis_sim.xy_table import CircleRun, simulate_circle
from xy_tune_common.gains import Gains, gains_to_dict
from xy_tune_common.names import AXES, GAIN_NAMES

FloatArray = NDArray[np.float64]

SAMPLES_CSV_COLUMNS = ('t_s', 'x_ref_mm', 'y_ref_mm', 'x_mm', 'y_mm', 'x_table_mm', 'y_table_mm')
"""Columns of ``samples.csv``: time [s], command, feedback and table position [mm]."""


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
        All metrics at the loop feedback, arrays of shape (B,) (NaN where infeasible).
    table_metrics : ContourMetrics
        The same at the table (the linear-scale reading of the table position).
    objective : {'feedback', 'table'}
        Which of the two ``fitness`` is taken from.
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
    table_metrics: ContourMetrics
    objective: str
    run: CircleRun
    table: TableConfig

    def samples(self, index: int = 0) -> tuple[FloatArray, ...]:
        """
        Return one row's samples, each shape (N,).

        ``(t_s, x_ref_mm, y_ref_mm, x_mm, y_mm, x_table_mm, y_table_mm)``: time, command,
        loop feedback and the table's linear-scale reading.
        """
        run = self.run
        t = (run.first_seq + np.arange(run.x_ref.shape[-1])) * self.table.trajectory.sample_period
        return (t, run.x_ref, run.y_ref, run.x_feedback[index], run.y_feedback[index],
                run.x_table[index], run.y_table[index])

    def samples_table(self, index: int = 0) -> dict[str, FloatArray]:
        """Return the samples of one row as a column mapping (the samples.csv columns)."""
        return dict(zip(SAMPLES_CSV_COLUMNS, self.samples(index)))

    def metrics_dict(self, index: int = 0) -> dict[str, Any]:
        """
        Return one row's metrics with units in the key names (``metrics.json``).

        The top-level contour and following errors are those of the loop feedback (what the
        drive and the paper's tuner see); ``table`` holds the same at the table, and
        ``margins`` the stability margins of both loops of both axes with the row's gains.
        """
        m = {name: float(np.asarray(value)[index])
             for name, value in self.metrics.as_dict().items()}
        table = {name: float(np.asarray(value)[index])
                 for name, value in self.table_metrics.as_dict().items()}
        return {
            'gains': gains_to_dict(self.gains[index]),
            'feasible': bool(self.feasible[index]),
            'reason': self.reasons[index],
            'objective': self.objective,
            'fitness_mm': float(self.fitness[index]),
            'feedback_fitness_mm': m['fitness'],
            'contour_error_max_mm': m['contour_error_max'],
            'contour_error_rms_mm': m['contour_error_rms'],
            'circular_deviation_mm': m['circular_deviation'],
            'worst_contour_angle_rad': m['worst_contour_angle'],
            'follow_error_max_mm': {'x': m['follow_error_max_x'], 'y': m['follow_error_max_y']},
            'follow_error_rms_mm': {'x': m['follow_error_rms_x'], 'y': m['follow_error_rms_y']},
            'table': {
                'fitness_mm': table['fitness'],
                'contour_error_max_mm': table['contour_error_max'],
                'contour_error_rms_mm': table['contour_error_rms'],
                'circular_deviation_mm': table['circular_deviation'],
                'follow_error_max_mm': {'x': table['follow_error_max_x'],
                                        'y': table['follow_error_max_y']},
            },
            'margins': table_margins(self.table, self.gains[index]),
            'plant_constant_E_V_s2_per_mm': {'x': self.table.x.plant_constant(),
                                             'y': self.table.y.plant_constant()},
            'circle': {'radius_mm': self.table.trajectory.radius,
                       'feed_mm_min': self.table.trajectory.feed},
        }


def table_margins(table: TableConfig, gains: ArrayLike) -> dict[str, Any]:
    """
    Return the stability margins of both axes for one gain set (``metrics.json`` layout).

    Parameters
    ----------
    table : TableConfig
        Both axes' plant and drive.
    gains : array_like, shape (6,)
        ``[kxpp, kxvp, kxvi, kypp, kyvp, kyvi]`` [1/s, V*s/mm, V/mm].

    Returns
    -------
    dict
        ``{'x': {...}, 'y': {...}}``, each :meth:`LoopMargins.to_dict` of the axis's linearized
        velocity and position loops (:mod:`servo_axis_sim.model_margins`) and ``stable``: the
        linearized closed loop's eigenvalues all inside the unit circle.

    """
    vector = np.asarray(gains, dtype=float)
    margins = {}
    for index, (axis, params) in enumerate((('x', table.x), ('y', table.y))):
        axis_gains = tuple(vector[3 * index:3 * index + 3])
        # Positive margins alone do not prove stability (a loop can encircle -1 with both
        # positive): the closed loop's eigenvalues do.
        margins[axis] = {**axis_margins(params, axis_gains).to_dict(),
                         'stable': closed_loop_spectral_radius(params, axis_gains) < 1.0}
    return margins


def _masked(metrics: ContourMetrics, feasible: NDArray[np.bool_]) -> ContourMetrics:
    """Return ``metrics`` with NaN wherever a row is infeasible."""
    invalid = ContourMetrics.invalid(shape=feasible.shape).as_dict()
    return ContourMetrics(**{name: np.where(feasible, value, invalid[name])
                             for name, value in metrics.as_dict().items()})


def evaluate_gains(table: TableConfig, gains: ArrayLike, *,
                   settle_time: float | None = None, objective: str = 'feedback',
                   rng: Sequence[np.random.Generator] | None = None) -> GainEvaluation:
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
    objective : {'feedback', 'table'}
        Fitness at the loop feedback (the paper's eq. 11, default) or at the table.
    rng : sequence of B numpy.random.Generator, optional
        One measurement-noise generator per gain set; needed only when an axis has
        ``measurement_noise > 0``.

    Returns
    -------
    GainEvaluation

    """
    if objective not in OBJECTIVES:
        raise ValueError(f'objective must be one of {OBJECTIVES}, not {objective!r}')
    gains = np.atleast_2d(np.asarray(gains, dtype=float))
    options = {} if settle_time is None else {'settle_time': settle_time}
    if rng is None and (table.x.measurement_noise > 0.0 or table.y.measurement_noise > 0.0):
        # A fixed evaluation (xy_tune evaluate, the before/after circles) draws its noise
        # from the axes' own seeds, row by row: the same gains give the same samples.
        rng = [np.random.default_rng([table.x.seed, table.y.seed, row])
               for row in range(gains.shape[0])]
    run = simulate_circle(table, gains, table.trajectory, rng=rng, **options)
    feasible = ~np.asarray(run.tripped, dtype=bool)
    metrics, table_metrics = (_masked(evaluate_contour(run.x_ref, run.y_ref, x, y, run.center,
                                                       run.radius), feasible)
                              for x, y in ((run.x_feedback, run.y_feedback),
                                           (run.x_table, run.y_table)))
    reasons = [reason if not ok else '' for reason, ok in zip(run.trip_reason, feasible)]
    chosen = metrics if objective == 'feedback' else table_metrics
    return GainEvaluation(gains=gains, fitness=np.asarray(chosen.fitness, dtype=float),
                          feasible=feasible, reasons=reasons, metrics=metrics,
                          table_metrics=table_metrics, objective=objective, run=run,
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
    objective : {'feedback', 'table'}
        See :func:`evaluate_gains`.
    seed : int
        With measurement noise on an axis: evaluation ``i`` (0-based, counted over the
        whole run, :attr:`nfev`) draws its noise from ``default_rng([seed, i])``, so a run
        is reproducible bit for bit and a resumed one (``nfev`` restored) continues it.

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

    def __init__(self, table: TableConfig, *, settle_time: float | None = None,
                 objective: str = 'feedback', seed: int = 0) -> None:
        self.table = table
        self.settle_time = settle_time
        self.objective = objective
        self.seed = seed
        self._noisy = table.x.measurement_noise > 0.0 or table.y.measurement_noise > 0.0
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
        rows = np.atleast_2d(np.asarray(gains, dtype=float)).shape[0]
        rng = [np.random.default_rng([self.seed, self.nfev + row]) for row in range(rows)] \
            if self._noisy else None
        evaluation = evaluate_gains(self.table, gains, settle_time=self.settle_time,
                                    objective=self.objective, rng=rng)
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


class TwinTuningObjective:
    """
    The twin as the tuning driver's objective (:class:`ipso_tuner.tuning_run.TuningObjective`).

    A whole generation is one batched simulation; the measurement for the margin screen is
    the axis node's own code (:func:`servo_axis_sim.frequency_response.simulate_measurement`
    with :data:`~servo_model.measurement.TUNING_MEASUREMENT`), its test signal's
    phases from ``default_rng(measurement_seed(seed, axis))`` as the graph's. There are no
    axes to bring back or leave gains on.

    Parameters
    ----------
    objective : TwinObjective
        The batched objective (its noise count ``nfev`` restored for a resumed run; its
        simulated motion counts this session's circles).

    """

    batch_size = None

    def __init__(self, objective: TwinObjective) -> None:
        self.objective = objective

    @property
    def simulated_samples(self) -> int:
        """Motion of the circles simulated by this session [command samples]."""
        return self.objective.simulated_samples

    @property
    def sample_period(self) -> float:
        """The table's command sample period Ts [s]."""
        return self.objective.table.trajectory.sample_period

    async def start_gains(self, resumed: Gains | None) -> Gains:
        """Return the table's own gains (the twin holds no other)."""
        table = self.objective.table
        return {axis: {gain: float(getattr(getattr(table, axis), gain)) for gain in GAIN_NAMES}
                for axis in AXES}

    async def measure_axes(self, seed: int) -> dict[str, AxisMeasurement]:
        """Measure both simulated axes as the graph's tuner measures the axis nodes."""
        table, measured = self.objective.table, {}
        for axis in AXES:
            params = getattr(table, axis)
            result = simulate_measurement(
                params, **TUNING_MEASUREMENT.as_kwargs(params),
                sample_period=table.trajectory.sample_period,
                rng=np.random.default_rng(measurement_seed(seed, axis)))
            measured[axis] = AxisMeasurement(
                result.coherent_plant(), params.computation_delay,
                TUNING_MEASUREMENT.samples(params.loop_rate_multiple))
        return measured

    async def evaluate(self, candidates: NDArray[np.float64]) -> list[Outcome]:
        """Simulate the candidates in one batch."""
        evaluation = self.objective.evaluate(candidates)
        return [Outcome('ok' if evaluation.feasible[row] else 'infeasible',
                        fitness_mm=float(evaluation.fitness[row]),
                        contour_error_max_mm=float(evaluation.metrics.contour_error_max[row]),
                        reason=evaluation.reasons[row])
                for row in range(len(evaluation.fitness))]

    async def after_fault(self, safe_gains: Gains) -> None:
        """Nothing: each simulated circle starts from rest."""

    async def leave(self, gains: Gains, interrupted: bool) -> str:
        """Nothing to set: the twin's gains go to a run directory, not to axes."""
        return ''
