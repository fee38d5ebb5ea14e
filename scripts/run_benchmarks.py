#!/usr/bin/env python3
"""``make bench``: IPSO against the optimizers a user would pick instead (issue 7).

Writes ``docs/benchmarks.md`` and its figures ``docs/bench_*.png``; every number in them comes
from the run that wrote them. Sections:

1. optimizer comparison on the tuning problem (offline twin, default table, Table 1 bounds,
   300 evaluations per run, many seeds), with one-sided rank tests (Holm-adjusted);
2. the reference optimum (long multi-start differential evolution) and every optimizer's gap;
3. standard test functions (sphere, Rosenbrock, Rastrigin, Griewank in 6-D);
4. what the tuned gains buy on the evaluation circles, and on perturbed plants;
5. speed of the twin and of the online graph.

Every optimizer run gets a :class:`BudgetedObjective`: it counts the evaluations, refuses any
beyond the budget (the optimizer is then stopped by :class:`BudgetExhausted`), and records the
best-so-far fitness after every evaluation. A run's result is the best feasible evaluation the
wrapper saw, for every optimizer alike. Runs are spread over the cores with ``multiprocessing``;
the twin evaluates a whole swarm / population per call.

Usage: ``python scripts/run_benchmarks.py [--quick] [--out DIR] [--workers N]``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import functools
import importlib.metadata
import logging
import math
import multiprocessing
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BatchFunction = Callable[[FloatArray], FloatArray]
"""A batch objective: candidates of shape (B, d) in real units -> fitness of shape (B,)."""

ROOT = Path(__file__).resolve().parents[1]
WITHIN_FRACTION = 0.05
"""'Within 5 % of the reference optimum' (issue 7): best-so-far <= (1 + 0.05) * reference."""
TIGHT_FRACTION = 1e-4
"""A second, tighter tolerance (0.01 %), for plants whose whole box is within 5 % of the best."""
FITNESS_DIGITS = 7
"""Significant digits of fitness values in micrometres (the optimizers differ in the 5th)."""
GAP_FLOOR_PERCENT = 1e-6
"""Smallest gap drawn in the convergence figure [%]."""
TIME_LIMIT_S = 9 * 60.0
"""The whole run is planned to finish in this time (issue 30: ``make bench`` within 10 minutes
on this 2-core machine)."""
ONE_PERCENT = 0.01
"""'Within 1 % of the best known result' (issue 30's machine-time measure)."""

PAPER_AFTER_GAINS = np.array([492.368, 0.0584, 0.9546, 493.012, 0.0586, 0.9625])
"""Huang et al. (2016) Table 2, 'after IPSO' (their machine, not ours), for comparison."""

FAST_FEED_MM_MIN = 2000.0
MASS_FACTORS = (0.8, 1.2)
FRICTION_FACTORS = (0.7, 1.3)
FRICTION_FIELDS = ('motor_viscous_friction', 'motor_coulomb_friction',
                   'table_viscous_friction', 'table_coulomb_friction')
SPEED_REPEATS = {1: 20, 6: 5, 60: 2, 600: 1}
"""Timed calls per batch size in section 5 (the best of them is reported)."""

REFERENCE_POPSIZE = 15
"""scipy's default ``popsize`` multiplier: 15 * 6 = 90 individuals per generation."""


# --------------------------------------------------------------------------------------------
# The harness: budget cap, best-so-far trace, evaluations to a target.


class BudgetExhausted(Exception):
    """Raised when an optimizer asks for an evaluation after its budget is used up."""


class BudgetedObjective:
    """Count, cap and record the evaluations of a batch objective.

    Parameters
    ----------
    fun : callable
        Batch objective, ``(B, d)`` real units -> ``(B,)``; NaN or inf = infeasible.
    budget : int
        Evaluations allowed.
    infeasible_value : float
        What the optimizer is told for an infeasible candidate (NaN for IPSO/PSO, which
        handle it; +inf for the libraries, which expect a number).

    Notes
    -----
    A batch that would cross the budget is evaluated only up to it; the remaining rows are
    not evaluated, not counted and reported as +inf. The next call raises
    :class:`BudgetExhausted`.
    """

    def __init__(self, fun: BatchFunction, budget: int, *,
                 infeasible_value: float = math.inf) -> None:
        if budget < 1:
            raise ValueError('budget must be at least 1')
        self._fun = fun
        self.budget = int(budget)
        self.infeasible_value = float(infeasible_value)
        self.nfev = 0
        self.best_fitness = math.nan
        self.best_x: FloatArray | None = None
        self._trace = np.full(self.budget, np.nan)
        self._ran = np.zeros(self.budget, dtype=bool)

    def __call__(self, candidates: ArrayLike) -> FloatArray:
        """Evaluate a batch of shape (B, d) (or one candidate, shape (d,)); return (B,)."""
        x = np.atleast_2d(np.asarray(candidates, dtype=float))
        remaining = self.budget - self.nfev
        if remaining <= 0:
            raise BudgetExhausted(f'budget of {self.budget} evaluations used up')
        taken = min(len(x), remaining)
        values = np.asarray(self._fun(x[:taken]), dtype=float).reshape(taken)
        # A screened problem says which rows it ran on the machine (the rest cost nothing).
        ran = getattr(self._fun, 'last_ran', None)
        self._ran[self.nfev:self.nfev + taken] = True if ran is None else ran
        feasible = np.isfinite(values)
        best_so_far = self.best_fitness
        for index in range(taken):
            if feasible[index] and not values[index] >= best_so_far:
                best_so_far = float(values[index])
                self.best_x = x[index].copy()
            self._trace[self.nfev + index] = best_so_far
        self.best_fitness = best_so_far
        self.nfev += taken
        told = np.full(len(x), math.inf)
        told[:taken] = np.where(feasible, values, self.infeasible_value)
        return told

    def trace(self) -> FloatArray:
        """Return the best-so-far fitness after each evaluation, shape (budget,).

        NaN before the first feasible evaluation; evaluations an optimizer left unused (it
        stopped early) carry its final best.
        """
        trace = self._trace.copy()
        if self.nfev:
            trace[self.nfev:] = trace[self.nfev - 1]
        return trace

    def ran(self) -> NDArray[np.bool_]:
        """Return whether each evaluation ran a circle on the machine, shape (budget,)."""
        return self._ran.copy()


def evaluations_to_reach(trace: ArrayLike, target: float) -> int | None:
    """Return the 1-based count of evaluations after which ``trace <= target``, or None.

    Parameters
    ----------
    trace : array_like, shape (n,)
        Best-so-far fitness after each evaluation (NaN = nothing feasible yet).
    target : float
        Fitness to reach.

    Returns
    -------
    int or None
        None when the trace never reaches the target.
    """
    reached = np.flatnonzero(np.asarray(trace, dtype=float) <= target)
    return int(reached[0]) + 1 if reached.size else None


def median_evaluations(counts: Sequence[int | None]) -> float:
    """Return the median of evaluation counts, a run that never reached counting as +inf."""
    return float(np.median([math.inf if c is None else c for c in counts]))


@dataclasses.dataclass(frozen=True)
class MachineClock:
    """
    What the evaluations of a tuning problem cost in machine time.

    Attributes
    ----------
    circle_s : float
        One evaluation that runs: lead-in, settle time and the evaluated period [s].
    measurement_s : float
        Once per tuning, before its first circle: both axes' frequency-response measurements
        (the margin screen's) [s]; 0 without a screen.

    """

    circle_s: float
    measurement_s: float

    def elapsed(self, ran: ArrayLike) -> FloatArray:
        """Return the machine time after each evaluation [s], from whether each ``ran``."""
        return self.measurement_s + self.circle_s * np.cumsum(np.asarray(ran, dtype=float))

    def to_reach(self, trace: ArrayLike, ran: ArrayLike, target: float) -> float:
        """Return the machine time until ``trace <= target`` [s]; inf when never."""
        count = evaluations_to_reach(trace, target)
        return math.inf if count is None else float(self.elapsed(ran)[count - 1])


def quartiles(values: ArrayLike) -> tuple[float, float, float]:
    """Return the 25th, 50th and 75th percentiles (inf counts as the largest value)."""
    data = np.sort(np.atleast_1d(np.asarray(values, dtype=float)))
    # numpy's interpolation between a finite value and inf gives inf or nan: take the
    # nearest-rank quantiles instead, which an inf (never reached) enters as the largest.
    return tuple(float(np.quantile(data, q, method='inverted_cdf')) for q in (0.25, 0.5, 0.75))


def to_unit(x: ArrayLike, bounds: FloatArray) -> FloatArray:
    """Map real units to the unit box, ``(x - lo) / (hi - lo)`` (any leading shape)."""
    return (np.asarray(x, dtype=float) - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0])


def from_unit(u: ArrayLike, bounds: FloatArray) -> FloatArray:
    """Map the unit box to real units, clipped to the box (any leading shape)."""
    x = bounds[:, 0] + np.asarray(u, dtype=float) * (bounds[:, 1] - bounds[:, 0])
    return np.clip(x, bounds[:, 0], bounds[:, 1])


# --------------------------------------------------------------------------------------------
# The optimizers. Each runner drives its optimizer on a BudgetedObjective until the optimizer
# stops or the budget is used up; the result is read from the objective.


@dataclasses.dataclass(frozen=True)
class Budget:
    """Evaluation budget ``generations * particles`` (paper Table 1: 50 * 6 = 300)."""

    generations: int
    particles: int

    @property
    def evaluations(self) -> int:
        """Total evaluations per run."""
        return self.generations * self.particles


def run_swarm(objective: BudgetedObjective, bounds: FloatArray, rng: np.random.Generator,
              budget: Budget, variant: str) -> None:
    """IPSO or standard PSO of ``ipso_tuner.swarm`` with its defaults (Table 1)."""
    from ipso_tuner.swarm import minimize
    minimize(objective, bounds, variant=variant, generations=budget.generations,
             particles=budget.particles, rng=rng, vectorized=True)


def run_random_search(objective: BudgetedObjective, bounds: FloatArray,
                      rng: np.random.Generator, budget: Budget) -> None:
    """Uniform random search in the box, one batch of ``particles`` per generation."""
    for _ in range(budget.generations):
        objective(from_unit(rng.random((budget.particles, len(bounds))), bounds))


def differential_evolution_popsize(budget: Budget, dimensions: int) -> tuple[int, int]:
    """Return ``(popsize, maxiter)`` for scipy's DE within the budget.

    scipy evaluates ``popsize * d`` individuals initially and per generation, so a run costs
    ``popsize * d * (maxiter + 1)``. ``popsize`` is the largest multiplier (at most scipy's
    default 15) that leaves at least ``budget.generations / 5`` generations (10 of 50), and
    ``maxiter`` the most generations that fit.
    """
    total = budget.evaluations
    for popsize in range(REFERENCE_POPSIZE, 0, -1):
        generations = total // (popsize * dimensions)
        if generations >= max(2, budget.generations // 5):
            return popsize, generations - 1
    return 1, max(total // dimensions - 1, 0)


def run_differential_evolution(objective: BudgetedObjective, bounds: FloatArray,
                               rng: np.random.Generator, budget: Budget) -> None:
    """Run scipy ``differential_evolution``, defaults except popsize/maxiter, polish off."""
    from scipy.optimize import differential_evolution
    popsize, maxiter = differential_evolution_popsize(budget, len(bounds))
    differential_evolution(lambda x: objective(x.T), bounds, popsize=popsize,
                           maxiter=maxiter, polish=False, vectorized=True,
                           updating='deferred', rng=rng)


def run_reference_de(objective: BudgetedObjective, bounds: FloatArray,
                     rng: np.random.Generator, generations: int) -> None:
    """Long DE run for the reference optimum: scipy defaults, tol 0 (runs all generations)."""
    from scipy.optimize import differential_evolution
    differential_evolution(lambda x: objective(x.T), bounds, popsize=REFERENCE_POPSIZE,
                           maxiter=generations - 1, tol=0.0, polish=False, vectorized=True,
                           updating='deferred', rng=rng)


CMA_SIGMA0 = 0.3
"""Initial step size in the unit box: cma's docs ask for x0 +- 3 sigma0 to cover the optimum."""


def run_cma(objective: BudgetedObjective, bounds: FloatArray, rng: np.random.Generator,
            budget: Budget) -> None:
    """CMA-ES (``cma``) ask/tell in the unit box, default population, bounds [0, 1]."""
    import cma
    dimensions = len(bounds)
    options = {'bounds': [0.0, 1.0], 'maxfevals': budget.evaluations,
               'seed': int(rng.integers(1, 2 ** 31 - 1)), 'verbose': -9, 'verb_disp': 0,
               'verb_log': 0}
    strategy = cma.CMAEvolutionStrategy(rng.random(dimensions), CMA_SIGMA0, options)
    while not strategy.stop():
        candidates = strategy.ask()
        fitness = objective(from_unit(np.array(candidates), bounds))
        strategy.tell(candidates, fitness.tolist())


PYSWARMS_OPTIONS = {'c1': 1.49618, 'c2': 1.49618, 'w': 0.7298}
"""Clerc and Kennedy's constriction setting, the standard PSO parameters (pyswarms has no
defaults for them, and its documented example's c1 = 0.5, c2 = 0.3, w = 0.9 is not a tuned
setting)."""


def run_pyswarms(objective: BudgetedObjective, bounds: FloatArray, rng: np.random.Generator,
                 budget: Budget) -> None:
    """Run pyswarms ``GlobalBestPSO`` in the unit box with the constriction setting."""
    logging.getLogger('pyswarms').setLevel(logging.WARNING)
    # pyswarms draws from numpy's legacy global generator and takes no Generator: seed it
    # from this run's generator (each run is in its own worker call, nothing else uses it).
    np.random.seed(int(rng.integers(0, 2 ** 32 - 1)))
    dimensions = len(bounds)
    # Its Reporters open report.log in the working directory, on import and when the
    # optimizer is built, with no option against it: do both in a scratch directory.
    with tempfile.TemporaryDirectory() as scratch, contextlib.chdir(scratch):
        from pyswarms.single import GlobalBestPSO
        optimizer = GlobalBestPSO(n_particles=budget.particles, dimensions=dimensions,
                                  options=dict(PYSWARMS_OPTIONS),
                                  bounds=(np.zeros(dimensions), np.ones(dimensions)))
    optimizer.optimize(lambda u: objective(from_unit(u, bounds)), iters=budget.generations,
                       verbose=False)


def run_nelder_mead(objective: BudgetedObjective, bounds: FloatArray, start: FloatArray,
                    budget: Budget) -> None:
    """Run scipy Nelder-Mead in the unit box from ``start`` (real units), defaults, maxfev."""
    from scipy.optimize import minimize
    minimize(lambda u: float(objective(from_unit(u, bounds)[None])[0]), to_unit(start, bounds),
             method='Nelder-Mead', bounds=[(0.0, 1.0)] * len(bounds),
             options={'maxfev': budget.evaluations})


@dataclasses.dataclass(frozen=True)
class OptimizerSpec:
    """An optimizer of the comparison and the settings it runs with."""

    key: str
    label: str
    settings: str
    infeasible_value: float


OPTIMIZERS = {spec.key: spec for spec in (
    OptimizerSpec('ipso', 'IPSO (ours)',
                  '`ipso_tuner.swarm`, variant ipso, all defaults (Table 1; docs/ipso.md)',
                  math.nan),
    OptimizerSpec('pso', 'standard PSO (ours)',
                  '`ipso_tuner.swarm`, variant pso, defaults (w 0.9 -> 0.4, c1 = c2 = 2.0)',
                  math.nan),
    OptimizerSpec('random', 'random search',
                  'uniform in the box, batches of L candidates', math.inf),
    OptimizerSpec('de', 'scipy differential_evolution',
                  'defaults (best1bin, mutation (0.5, 1), recombination 0.7, latin hypercube '
                  'init, tol 0.01) except popsize/maxiter sized to the budget, polish=False, '
                  "vectorized=True, updating='deferred'", math.inf),
    OptimizerSpec('cma', 'CMA-ES (cma)',
                  f'default population 4 + 3 ln d, x0 uniform in the unit box, sigma0 '
                  f'{CMA_SIGMA0}, bounds [0, 1] (BoundTransform), maxfevals = budget',
                  math.inf),
    OptimizerSpec('pyswarms', 'pyswarms GlobalBestPSO',
                  f'L particles, options {PYSWARMS_OPTIONS} (constriction setting), defaults '
                  "otherwise (bh_strategy 'periodic', no velocity clamp), unit box",
                  math.inf),
    OptimizerSpec('nelder-mead', 'Nelder-Mead from the "before" gains',
                  'scipy defaults (initial simplex +5 %, xatol = fatol = 1e-4), bounds [0, 1], '
                  'maxfev = budget; deterministic, so one run', math.inf),
)}
TWIN_OPTIMIZERS = ('ipso', 'pso', 'random', 'de', 'cma', 'pyswarms', 'nelder-mead')
WIDE_OPTIMIZERS = ('ipso', 'pso', 'random', 'de', 'cma', 'nelder-mead')
PROBLEM_OPTIMIZERS = {'twin': TWIN_OPTIMIZERS, 'wide': WIDE_OPTIMIZERS}
TEST_FUNCTION_OPTIMIZERS = ('ipso', 'pso', 'pyswarms', 'random')


# --------------------------------------------------------------------------------------------
# The problems.


def sphere(x: FloatArray) -> FloatArray:
    """Sphere ``sum x^2``, minimum 0 at 0; ``x`` of shape (B, d) -> (B,)."""
    return np.sum(x * x, axis=1)


def rosenbrock(x: FloatArray) -> FloatArray:
    """Rosenbrock ``sum 100 (x_{i+1} - x_i^2)^2 + (1 - x_i)^2``, minimum 0 at 1; (B, d) -> (B,)."""
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=1)


def rastrigin(x: FloatArray) -> FloatArray:
    """Rastrigin ``10 d + sum x^2 - 10 cos(2 pi x)``, minimum 0 at 0; (B, d) -> (B,)."""
    return 10.0 * x.shape[1] + np.sum(x * x - 10.0 * np.cos(2.0 * np.pi * x), axis=1)


def griewank(x: FloatArray) -> FloatArray:
    """Griewank ``1 + sum x^2 / 4000 - prod cos(x_i / sqrt(i))``, minimum 0 at 0; (B, d)."""
    index = np.sqrt(np.arange(1, x.shape[1] + 1))
    return 1.0 + np.sum(x * x, axis=1) / 4000.0 - np.prod(np.cos(x / index), axis=1)


@dataclasses.dataclass(frozen=True)
class TestFunction:
    """A standard test function and its usual box in the PSO literature."""

    name: str
    low: float
    high: float
    function: BatchFunction

    def bounds(self, dimensions: int) -> FloatArray:
        """Return the box, shape (d, 2)."""
        return np.tile([self.low, self.high], (dimensions, 1))


TEST_FUNCTIONS = {f.name: f for f in (
    TestFunction('sphere', -100.0, 100.0, sphere),
    TestFunction('rosenbrock', -30.0, 30.0, rosenbrock),
    TestFunction('rastrigin', -5.12, 5.12, rastrigin),
    TestFunction('griewank', -600.0, 600.0, griewank),
)}
TEST_DIMENSIONS = 6


@functools.cache
def twin_objective() -> Any:
    """Return the objective of ``xy_tune offline`` on the default table (one per process)."""
    from ipso_tuner.tuner_config import load_tuner_config
    from xy_tune.twin import TwinObjective
    from servo_axis_sim.table_config import load_table_config
    table = load_table_config()
    # The tuner's own settle time after a gain switch, so the problem is exactly the tuning's.
    return TwinObjective(table, settle_time=load_tuner_config(None).settle_time(
        table.trajectory.sample_period))


@functools.cache
def tuning_bounds() -> FloatArray:
    """Return the tuner's default search box (paper Table 1), shape (6, 2)."""
    from xy_tune_common.gains import GainBounds, bounds_matrix
    return bounds_matrix({'x': GainBounds(), 'y': GainBounds()})


def before_gains() -> FloatArray:
    """Return the default table's gains (the paper's Table 2 'before'), shape (6,)."""
    from servo_axis_sim.table_config import load_table_config
    table = load_table_config()
    return np.array([getattr(axis, gain) for axis in (table.x, table.y)
                     for gain in ('kpp', 'kvp', 'kvi')])


WIDE_LIMITS = (6.0, 30.0)
"""The wide-box problem's least margins [dB, deg] (``--min-gain-margin 6 --min-phase-margin
30``), with the screen's default guard band on top (``TunerSettings.margin_guard_db/deg``)."""
SCREEN_SEED = 0
"""The seed of the measurement the wide-box screen is built from (one for every run)."""


class ScreenedTwin:
    """
    The constrained wide-box problem: the twin behind the tuner's margin screen.

    Candidates are screened first, as ``xy_tune offline --min-gain-margin 6
    --min-phase-margin 30`` screens them (:class:`ipso_tuner.margin_screen.MarginScreen` on
    both axes' simulated measurements, :func:`ipso_tuner.tuning_run.build_screen`); an
    unsafe one is never run (NaN, infeasible, to the optimizer) and costs no machine time.

    Attributes
    ----------
    screen : MarginScreen
    measurement_samples : int
        Machine motion of both axes' measurements [command samples]; once per tuning.
    last_ran : ndarray of bool, shape (B,)
        Which rows of the last call ran a circle.

    """

    def __init__(self) -> None:
        from ipso_tuner.margin_screen import MarginLimits
        from ipso_tuner.tuner_config import load_tuner_config
        from ipso_tuner.tuning_run import build_screen, run_to_end
        from xy_tune.twin import TwinTuningObjective
        self.twin = twin_objective()
        limits = MarginLimits.chosen(load_tuner_config(None).settings, *WIDE_LIMITS)
        self.limits = limits
        self.screen, self.measurement_samples = run_to_end(
            build_screen(TwinTuningObjective(self.twin), limits, SCREEN_SEED))
        self.last_ran = np.zeros(0, dtype=bool)

    def __call__(self, candidates: FloatArray) -> FloatArray:
        """Return the fitness of the safe rows of ``candidates`` (B, 6); NaN for the rest."""
        rows = np.atleast_2d(candidates)
        safe = self.screen.screen(rows).safe
        values = np.full(len(rows), math.nan)
        if safe.any():
            values[safe] = self.twin(rows[safe])
        self.last_ran = safe
        return values


@functools.cache
def screened_twin() -> ScreenedTwin:
    """Return the wide-box problem's objective (one per process)."""
    return ScreenedTwin()


@functools.cache
def hard_limit_bounds() -> FloatArray:
    """Return the axes' hard-limit box (what the axis nodes admit), shape (6, 2)."""
    from servo_axis_sim.table_config import load_table_config
    table = load_table_config()
    return np.vstack([table.x.gain_limits, table.y.gain_limits]).astype(float)


TUNING_PROBLEMS = ('wide', 'twin')
"""The two tuning problems: the constrained wide box (the headline) and the Table 1 box."""


def problem(name: str) -> tuple[BatchFunction, FloatArray]:
    """Return ``(batch objective, bounds)`` of ``'twin'``, ``'wide'`` or a test function."""
    if name == 'twin':
        return twin_objective(), tuning_bounds()
    if name == 'wide':
        return screened_twin(), hard_limit_bounds()
    test_function = TEST_FUNCTIONS[name]
    return test_function.function, test_function.bounds(TEST_DIMENSIONS)


# --------------------------------------------------------------------------------------------
# Running the tasks.


@dataclasses.dataclass(frozen=True)
class Task:
    """One optimizer run: problem, optimizer key, seed, budget (reference: DE generations)."""

    problem: str
    optimizer: str
    seed: int
    budget: Budget
    reference_generations: int = 0


@dataclasses.dataclass(frozen=True)
class RunResult:
    """The outcome of one task (see :class:`BudgetedObjective`)."""

    task: Task
    trace: FloatArray
    best_fitness: float
    best_x: FloatArray | None
    nfev: int
    wall_s: float
    ran: NDArray[np.bool_]


def run_task(task: Task) -> RunResult:
    """Run one task in this process and return its result."""
    fun, bounds = problem(task.problem)
    if task.optimizer == 'de-reference':
        evaluations = REFERENCE_POPSIZE * len(bounds) * task.reference_generations
        objective = BudgetedObjective(fun, evaluations)
    else:
        spec = OPTIMIZERS[task.optimizer]
        objective = BudgetedObjective(fun, task.budget.evaluations,
                                      infeasible_value=spec.infeasible_value)
    rng = np.random.default_rng(task.seed)
    start = time.perf_counter()
    try:
        if task.optimizer in ('ipso', 'pso'):
            run_swarm(objective, bounds, rng, task.budget, task.optimizer)
        elif task.optimizer == 'random':
            run_random_search(objective, bounds, rng, task.budget)
        elif task.optimizer == 'de':
            run_differential_evolution(objective, bounds, rng, task.budget)
        elif task.optimizer == 'cma':
            run_cma(objective, bounds, rng, task.budget)
        elif task.optimizer == 'pyswarms':
            run_pyswarms(objective, bounds, rng, task.budget)
        elif task.optimizer == 'nelder-mead':
            run_nelder_mead(objective, bounds, before_gains(), task.budget)
        else:
            run_reference_de(objective, bounds, rng, task.reference_generations)
    except BudgetExhausted:
        pass
    return RunResult(task, objective.trace(), objective.best_fitness, objective.best_x,
                     objective.nfev, time.perf_counter() - start, objective.ran())


def run_all(tasks: Sequence[Task], workers: int) -> list[RunResult]:
    """Run tasks on ``workers`` processes (forked after the twin is compiled and loaded)."""
    results = []
    context = multiprocessing.get_context('fork')
    with context.Pool(workers) as pool:
        for done, result in enumerate(pool.imap_unordered(run_task, tasks), start=1):
            results.append(result)
            if done % 20 == 0 or done == len(tasks) or result.task.optimizer == 'de-reference':
                print(f'  {done}/{len(tasks)} runs done ({result.task.optimizer} seed '
                      f'{result.task.seed}: {result.wall_s:.0f} s)', flush=True)
    return results


# --------------------------------------------------------------------------------------------
# Statistics.


@dataclasses.dataclass(frozen=True)
class Summary:
    """Final-fitness statistics of one optimizer over its runs."""

    runs: int
    median: float
    q25: float
    q75: float
    best: float
    worst: float
    median_nfev: float
    median_to_target: float
    reached: int
    median_to_tight: float
    reached_tight: int


def summarize(results: Sequence[RunResult], reference: float) -> Summary:
    """Summarize runs against the reference optimum (both tolerances)."""
    finals = np.array([r.best_fitness for r in results])
    counts = [evaluations_to_reach(r.trace, reference * (1 + WITHIN_FRACTION))
              for r in results]
    tight = [evaluations_to_reach(r.trace, reference * (1 + TIGHT_FRACTION)) for r in results]
    return Summary(len(results), float(np.median(finals)), float(np.quantile(finals, 0.25)),
                   float(np.quantile(finals, 0.75)), float(np.min(finals)),
                   float(np.max(finals)), float(np.median([r.nfev for r in results])),
                   median_evaluations(counts), sum(c is not None for c in counts),
                   median_evaluations(tight), sum(c is not None for c in tight))


PAIRED_WITH_IPSO = frozenset({'pso'})
"""Optimizers whose run with a seed shares IPSO's initial swarm (same generator, same first
draws): only their comparison is paired by seed."""


def one_sided_tests(ours: ArrayLike, theirs: ArrayLike, *, paired: bool) -> tuple[float, float]:
    """
    Return the p-values of "ours is lower" and "ours is higher".

    Parameters
    ----------
    ours : array_like, shape (n,)
        IPSO's final fitness per seed.
    theirs : array_like, shape (n,) or scalar
        The other optimizer's final fitness per seed, or the single value of a deterministic
        optimizer (then the one-sample signed-rank test of ``ours - theirs`` against 0).
    paired : bool
        Runs with the same seed are pairs (signed-rank test); otherwise the samples are
        independent (Mann-Whitney U test).

    Returns
    -------
    p_lower, p_higher : float
        NaN when every value is equal.

    """
    from scipy.stats import mannwhitneyu, wilcoxon
    a, b = rank_worst_last(np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float))
    if np.all(a == b):
        return math.nan, math.nan
    if b.ndim == 0 or paired:
        b = np.broadcast_to(b, a.shape)
        return (float(wilcoxon(a, b, alternative='less').pvalue),
                float(wilcoxon(a, b, alternative='greater').pvalue))
    return (float(mannwhitneyu(a, b, alternative='less').pvalue),
            float(mannwhitneyu(a, b, alternative='greater').pvalue))


def rank_worst_last(*samples: FloatArray) -> list[FloatArray]:
    """
    Return the samples with every NaN or inf (a run with nothing feasible, a target never
    reached) replaced by twice the largest finite value of all of them.

    The rank tests use only the order (and for the signed-rank test the order of the
    differences' sizes), so such a run ranks worst, and two of them are a tie.
    """
    finite = np.concatenate([s[np.isfinite(s)].ravel() for s in samples])
    cap = 2.0 * float(np.max(np.abs(finite))) if finite.size else 1.0
    return [np.where(np.isfinite(s), s, cap) for s in samples]


def holm(p_values: Sequence[float]) -> list[float]:
    """
    Return Holm's step-down adjusted p-values of one family of tests (NaN stays NaN).

    scipy has only the false-discovery-rate adjustments (``false_discovery_control``); the
    claims here are per comparison, so the family-wise error rate is what must be held.
    """
    values = np.asarray(p_values, dtype=float)
    finite = np.flatnonzero(np.isfinite(values))
    order = finite[np.argsort(values[finite])]
    adjusted = np.full(values.shape, math.nan)
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * values[index]))
        adjusted[index] = running
    return adjusted.tolist()


def median_difference(ours: ArrayLike, theirs: ArrayLike, *, paired: bool) -> float:
    """
    Return the effect size: the median of ``ours - theirs`` (paired) or of the medians.

    Paired, over the pairs where both runs found something feasible (NaN if none); unpaired,
    NaN unless both medians are finite (a run with nothing feasible counts as the worst).
    """
    a = np.nan_to_num(np.asarray(ours, dtype=float), nan=math.inf)
    b = np.nan_to_num(np.asarray(theirs, dtype=float), nan=math.inf)
    if paired:
        b = np.broadcast_to(b, a.shape)
        both = np.isfinite(a) & np.isfinite(b)
        return float(np.median(a[both] - b[both])) if both.any() else math.nan
    difference = quartiles(a)[1] - quartiles(b)[1]
    return float(difference) if math.isfinite(difference) else math.nan


def twin_tests(results: Sequence[RunResult],
               problem_name: str = 'twin') -> dict[str, tuple[float, float, float]]:
    """Return, per optimizer of a tuning problem, (median IPSO - it [mm], Holm p lower, higher).

    One Holm family per problem.
    """
    ipso = by_seed(select(results, problem_name, 'ipso'))
    raw = {}
    for key in PROBLEM_OPTIMIZERS[problem_name][1:]:
        runs = select(results, problem_name, key)
        theirs = runs[0].best_fitness if key == 'nelder-mead' else by_seed(runs)
        paired = key in PAIRED_WITH_IPSO
        raw[key] = (median_difference(ipso, theirs, paired=paired),
                    *one_sided_tests(ipso, theirs, paired=paired))
    adjusted = holm([p for _, *pair in raw.values() for p in pair])
    return {key: (difference, adjusted[2 * i], adjusted[2 * i + 1])
            for i, (key, (difference, _, _)) in enumerate(raw.items())}


def by_seed(results: Sequence[RunResult]) -> FloatArray:
    """Return the final fitness of runs ordered by seed."""
    return np.array([r.best_fitness for r in sorted(results, key=lambda r: r.task.seed)])


def select(results: Sequence[RunResult], problem_name: str, optimizer: str) -> list[RunResult]:
    """Return the runs of one optimizer on one problem, ordered by seed."""
    return sorted((r for r in results
                   if r.task.problem == problem_name and r.task.optimizer == optimizer),
                  key=lambda r: r.task.seed)


# --------------------------------------------------------------------------------------------
# Formatting.


def fmt(value: float, digits: int = 4, *, keep_zeros: bool = False) -> str:
    """Format a number with ``digits`` significant digits (trailing zeros kept or not)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return 'n/a'
    if math.isinf(value):
        return 'inf'
    text = f'{value:#.{digits}g}' if keep_zeros else f'{value:.{digits}g}'
    return text[1:] if text.startswith('-') and float(text) == 0.0 else text


def fmt_um(value_mm: float) -> str:
    """Format a fitness given in mm as micrometres with :data:`FITNESS_DIGITS` digits."""
    return fmt(1e3 * value_mm, FITNESS_DIGITS, keep_zeros=True)


def fmt_p(value: float) -> str:
    """Format a p-value."""
    return 'n/a' if math.isnan(value) else f'{value:.2g}'


def gap_percent(value: float, reference: float) -> float:
    """Return ``100 * (value - reference) / reference``."""
    return 100.0 * (value - reference) / reference


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Return a markdown table."""
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(row) + ' |' for row in rows]
    return '\n'.join(lines)


def fmt_gains(gains: FloatArray | None) -> str:
    """Format a gain vector ``[kxpp, kxvp, kxvi, kypp, kyvp, kyvi]``."""
    if gains is None:
        return 'n/a'
    return ', '.join(fmt(float(g), 4) for g in gains)


# --------------------------------------------------------------------------------------------
# Machine and revision.


def machine_description() -> dict[str, str]:
    """Return nproc, CPU model, Python and library versions, git revision."""
    import numba
    import scipy
    cpu = 'unknown'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    versions = {'python': platform.python_version(), 'numpy': np.__version__,
                'scipy': scipy.__version__, 'numba': numba.__version__}
    for name in ('cma', 'pyswarms'):
        # From the distribution's metadata: importing pyswarms writes a report.log.
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = 'not installed'
    return {'nproc': str(os.cpu_count()), 'cpu': cpu, 'versions': ', '.join(
        f'{k} {v}' for k, v in versions.items()), 'git': git_revision()}


def git_revision() -> str:
    """Return ``git rev-parse --short HEAD``, plus ' dirty' when the tree has changes."""
    try:
        revision = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT,
                                  capture_output=True, text=True, check=True).stdout.strip()
        status = subprocess.run(['git', 'status', '--porcelain'], cwd=ROOT,
                                capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown (not a git checkout)'
    return revision + (' dirty' if status else '')


# --------------------------------------------------------------------------------------------
# Section 4: what the gains buy.


def circle_table(radius: float, feed: float, plant: Any | None = None) -> Any:
    """Return the default table (or ``plant``) with a circle of ``radius`` mm at ``feed``."""
    from servo_axis_sim.table_config import load_table_config
    base = plant if plant is not None else load_table_config()
    trajectory = dataclasses.replace(base.trajectory, radius=radius, feed=feed)
    return dataclasses.replace(base, trajectory=trajectory)


def fixed_feedforward(axis: Any, **changes: Any) -> Any:
    """Return ``axis`` with ``changes`` applied and its feedforward frozen at the nominal one.

    The paper's feedforward is computed from the plant model (eq. 4); a controller does not
    learn that the real mass or friction differ, so the perturbed plants keep the nominal
    ``kvf``, ``kaf`` (manual mode).
    """
    kvf, kaf = axis.feedforward_gains()
    return dataclasses.replace(axis, feedforward_mode='manual', kvf=kvf, kaf=kaf, **changes)


def perturbed_plants() -> list[tuple[str, Any]]:
    """Return ``(label, TableConfig)``: nominal, table mass and friction varied (both axes)."""
    from servo_axis_sim.table_config import load_table_config
    table = load_table_config()
    plants = [('nominal', dataclasses.replace(table, x=fixed_feedforward(table.x),
                                              y=fixed_feedforward(table.y)))]
    for factor in MASS_FACTORS:
        plants.append((f'table mass {factor - 1:+.0%}', dataclasses.replace(
            table, x=fixed_feedforward(table.x, table_mass=table.x.table_mass * factor),
            y=fixed_feedforward(table.y, table_mass=table.y.table_mass * factor))))
    for factor in FRICTION_FACTORS:
        plants.append((f'friction {factor - 1:+.0%}', dataclasses.replace(
            table, x=fixed_feedforward(table.x, **{f: getattr(table.x, f) * factor
                                                   for f in FRICTION_FIELDS}),
            y=fixed_feedforward(table.y, **{f: getattr(table.y, f) * factor
                                            for f in FRICTION_FIELDS}))))
    return plants


METRIC_COLUMNS = (('fitness', 'fitness [um]'), ('contour_error_max', 'contour max [um]'),
                  ('contour_error_rms', 'contour RMS [um]'),
                  ('follow_error_max_x', 'follow max X [um]'),
                  ('follow_error_max_y', 'follow max Y [um]'))


def gains_section(gain_sets: Sequence[tuple[str, FloatArray]],
                  out: Path) -> tuple[str, list[Path]]:
    """Evaluate gain sets on the circles and perturbed plants; return markdown and figures."""
    from xy_tune.outputs import EVALUATION_FEED_MM_MIN, EVALUATION_RADIUS_MM
    from xy_tune.twin import evaluate_gains
    from servo_axis_sim.table_config import load_table_config

    tuning = load_table_config().trajectory
    circles = [(tuning.radius, tuning.feed, 'tuning circle'),
               (EVALUATION_RADIUS_MM, EVALUATION_FEED_MM_MIN, 'evaluation circle'),
               (EVALUATION_RADIUS_MM, FAST_FEED_MM_MIN, 'faster feed')]
    labels = [label for label, _ in gain_sets]
    gains = np.array([g for _, g in gain_sets])
    parts = []
    evaluations = {}
    for radius, feed, name in circles:
        evaluation = evaluate_gains(circle_table(radius, feed), gains)
        evaluations[(radius, feed)] = evaluation
        rows = []
        for i, label in enumerate(labels):
            metrics = evaluation.metrics.as_dict()
            cells = [label]
            if evaluation.feasible[i]:
                cells += [fmt_um(float(metrics[key][i])) if key == 'fitness'
                          else fmt(1e3 * float(metrics[key][i])) for key, _ in METRIC_COLUMNS]
            else:
                cells += [f'tripped: {evaluation.reasons[i]}'] + [''] * (len(METRIC_COLUMNS) - 1)
            rows.append(cells)
        parts.append(f'**R = {fmt(radius)} mm, {fmt(feed)} mm/min ({name})**\n\n'
                     + table(['gains'] + [c for _, c in METRIC_COLUMNS], rows))
    # The figure leaves the paper's own gains out: on this plant they may oscillate at a
    # scale that hides the others (their numbers are in the tables).
    figure = plot_contour_errors(evaluations, labels[:3], out)

    robust_rows = []
    before_index, ipso_index = 0, labels.index('IPSO (median run)')
    for plant_label, plant in perturbed_plants():
        for radius, feed, _ in circles[1:]:
            evaluation = evaluate_gains(circle_table(radius, feed, plant),
                                        gains[[before_index, ipso_index]])
            fitness = evaluation.metrics.fitness
            contour = 1e3 * evaluation.metrics.contour_error_max
            robust_rows.append([plant_label, fmt(feed), fmt_um(float(fitness[0])),
                                fmt_um(float(fitness[1])),
                                fmt(-gap_percent(float(fitness[1]), float(fitness[0])), 3),
                                fmt(float(contour[0])), fmt(float(contour[1])),
                                fmt(-gap_percent(float(contour[1]), float(contour[0])), 3)])
    parts.append('**Robustness** (R = 25 mm; the same gains on perturbed plants, both axes; '
                 'feedforward kept at the nominal plant\'s eq. 4 values; "reduction" = how much '
                 'lower the IPSO gains\' value is than the before gains\', in %)\n\n'
                 + table(['plant', 'feed [mm/min]', 'fitness before [um]', 'fitness IPSO [um]',
                          'fitness reduction [%]', 'contour max before [um]',
                          'contour max IPSO [um]', 'contour max reduction [%]'], robust_rows))
    return '\n\n'.join(parts), [figure]


def plot_contour_errors(evaluations: dict[tuple[float, float], Any], labels: Sequence[str],
                        out: Path) -> Path:
    """Plot the radial (contour) error over the angle for each gain set and circle."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from contour_eval.metrics import radial_error

    keys = [key for key in evaluations if key[0] != min(k[0] for k in evaluations)] \
        or list(evaluations)
    fig, axes = plt.subplots(1, len(keys), figsize=(5.5 * len(keys), 4), squeeze=False)
    for ax, key in zip(axes[0], keys):
        evaluation = evaluations[key]
        run = evaluation.run
        for i, label in enumerate(labels):
            if not evaluation.feasible[i]:
                continue
            _, _, _, x, y, *_ = evaluation.samples(i)
            angle = np.degrees(np.unwrap(np.arctan2(y - run.center[1], x - run.center[0])))
            ax.plot(angle - angle[0], 1e3 * radial_error(x, y, run.center, run.radius),
                    label=label, lw=0.9)
        ax.set_title(f'R = {fmt(key[0])} mm, {fmt(key[1])} mm/min')
        ax.set_xlabel('angle along the circle [deg]')
        ax.set_ylabel('contour (radial) error [um]')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / 'bench_contour_error.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# Section 5: speed.


def twin_speed(batches: Sequence[int]) -> list[tuple[int, float, float]]:
    """Return ``(batch, evaluations/s, simulated s per wall s)`` of the twin, one process."""
    objective = twin_objective()
    bounds = tuning_bounds()
    rng = np.random.default_rng(0)
    rows = []
    for batch in batches:
        gains = from_unit(rng.random((batch, len(bounds))), bounds)
        best = math.inf
        for _ in range(SPEED_REPEATS.get(batch, 1)):
            start = time.perf_counter()
            objective(gains)
            best = min(best, time.perf_counter() - start)
        simulated = batch * objective.last.run.simulated_time
        rows.append((batch, batch / best, simulated / best))
    return rows


def online_speed(processes: bool, generations: int, particles: int,
                 timeout_s: float) -> tuple[str, str]:
    """Run ``xy_tune online --fast``; return (real-time factor text, note)."""
    executable = shutil.which('xy_tune')
    mode = '--processes' if processes else 'in-process'
    if executable is None:
        return 'not measured', 'xy_tune is not on PATH (source env.sh first)'
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with tempfile.TemporaryDirectory(prefix='xy_bench_online_') as tmp:
        out = Path(tmp) / 'run'
        env.setdefault('ROS_LOG_DIR', str(Path(tmp) / 'ros_log'))
        command = [executable, 'online', '--fast', '--generations', str(generations),
                   '--particles', str(particles), '--seed', '0', '--no-figures',
                   '--out', str(out), '--timeout', str(timeout_s)]
        if processes:
            command.append('--processes')
        try:
            done = subprocess.run(command, env=env, capture_output=True, text=True,
                                  timeout=timeout_s + 60.0)
        except subprocess.TimeoutExpired:
            return 'not measured', f'{mode}: no result within {timeout_s + 60:.0f} s'
        result_file = out / 'result.json'
        if done.returncode != 0 or not result_file.is_file():
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ['no output']
            return 'not measured', f'{mode}: exit code {done.returncode}: {tail[0][:200]}'
        from ipso_tuner.run_log import read_result

        # The command's wall time (graph start-up included), as this figure always was.
        result = read_result(out)
    wall = float(result['command_wall_time_s'])
    simulated = float(result['simulated_time_s'])
    return (fmt(simulated / wall, 3),
            f'{result.get("evaluations", "?")} evaluations, {fmt(simulated, 4)} s simulated '
            f'in {fmt(wall, 4)} s wall')


# --------------------------------------------------------------------------------------------
# Figures.


def plot_median_band(ax: Any, x: FloatArray, curves: FloatArray, label: str) -> None:
    """Draw the median of ``curves`` (runs, len(x)) over ``x`` with its interquartile band."""
    with np.errstate(all='ignore'):
        median = np.nanmedian(curves, axis=0)
        low, high = np.nanquantile(curves, [0.25, 0.75], axis=0)
    line, = ax.plot(x, median, label=f'{label} (n={len(curves)})', lw=1.2)
    if len(curves) > 1:
        ax.fill_between(x, low, high, color=line.get_color(), alpha=0.15)


def plot_convergence(groups: Sequence[tuple[str, Sequence[RunResult]]], reference: float | None,
                     path: Path, title: str, ax: Any = None) -> None:
    """Plot the median best-so-far with an IQR band per optimizer (log axis).

    With a ``reference``, the gap to it in % is plotted (floored at ``GAP_FLOOR_PERCENT`` so
    the run that found it stays on the log axis); without, the fitness itself.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(8, 5))
    for label, runs in groups:
        traces = np.array([r.trace for r in runs])
        if reference is not None:
            traces = np.maximum(gap_percent(traces, reference), GAP_FLOOR_PERCENT)
        plot_median_band(ax, np.arange(1, traces.shape[1] + 1), traces, label)
    if reference is not None:
        for fraction, style in ((WITHIN_FRACTION, '--'), (TIGHT_FRACTION, ':')):
            ax.axhline(100 * fraction, color='k', ls=style, lw=0.8,
                       label=f'reference + {fmt(100 * fraction)} %')
    ax.set_yscale('log')
    ax.set_xlabel('evaluations')
    ax.set_ylabel('best-so-far gap to the reference optimum [%]' if reference is not None
                  else 'best fitness so far')
    ax.set_title(title)
    ax.grid(alpha=0.3, which='both')
    ax.legend(fontsize=7)
    if own:
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


def plot_test_functions(results: Sequence[RunResult], path: Path) -> None:
    """Plot the convergence on the four test functions, 2 x 2."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for ax, name in zip(axes.ravel(), TEST_FUNCTIONS):
        groups = [(OPTIMIZERS[key].label, select(results, name, key))
                  for key in TEST_FUNCTION_OPTIMIZERS]
        plot_convergence(groups, None, path, f'{name} (6-D)', ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# The run.


@dataclasses.dataclass(frozen=True)
class Plan:
    """Sizes of a benchmark run."""

    seeds: int
    budget: Budget
    reference_starts: int
    reference_wall_s: float
    reference_min_generations: int
    other_sections_s: float
    speed_batches: tuple[int, ...]
    online_generations: int
    online_particles: int
    online_timeout_s: float


FULL = Plan(seeds=30, budget=Budget(50, 6), reference_starts=2, reference_wall_s=120.0,
            reference_min_generations=10, other_sections_s=90.0,
            speed_batches=(1, 6, 60, 600), online_generations=2, online_particles=3,
            online_timeout_s=300.0)
QUICK = Plan(seeds=3, budget=Budget(10, 6), reference_starts=2, reference_wall_s=6.0,
             reference_min_generations=3, other_sections_s=20.0,
             speed_batches=(1, 6, 60), online_generations=1, online_particles=2,
             online_timeout_s=120.0)


def reference_wall_time(plan: Plan, seconds_per_evaluation: float, workers: int,
                        comparison_evaluations: int) -> float:
    """Return the wall time [s] the reference runs may take.

    ``plan.reference_wall_s``, or less when the comparison runs (``comparison_evaluations``
    on the twin, ``workers`` in parallel) plus ``plan.other_sections_s`` would otherwise
    exceed :data:`TIME_LIMIT_S`; at least a tenth of the planned time.
    """
    rest = comparison_evaluations * seconds_per_evaluation / workers + plan.other_sections_s
    return float(np.clip(TIME_LIMIT_S - rest, plan.reference_wall_s / 10,
                         plan.reference_wall_s))


def reference_generations(plan: Plan, wall_s: float, seconds_per_evaluation: float,
                          workers: int) -> int:
    """Return DE generations per reference start that fit ``wall_s``.

    Sized from the measured cost of one evaluation: ``starts`` runs of each tuning problem
    share ``workers`` cores.
    At least ``plan.reference_min_generations``, at most 200.
    """
    per_start = (wall_s * workers / (plan.reference_starts * len(TUNING_PROBLEMS))
                 / seconds_per_evaluation)
    generations = int(per_start // (REFERENCE_POPSIZE * len(tuning_bounds())))
    return int(np.clip(generations, plan.reference_min_generations, 200))


def build_tasks(plan: Plan, generations: int) -> list[Task]:
    """Return every run, the longest first (they are scheduled in this order)."""
    tasks = [Task(name, 'de-reference', 1000 + seed, plan.budget, generations)
             for name in TUNING_PROBLEMS for seed in range(plan.reference_starts)]
    for name in TUNING_PROBLEMS:
        for key in PROBLEM_OPTIMIZERS[name]:
            seeds = 1 if key == 'nelder-mead' else plan.seeds
            tasks += [Task(name, key, seed, plan.budget) for seed in range(seeds)]
    for name in TEST_FUNCTIONS:
        tasks += [Task(name, key, seed, plan.budget)
                  for key in TEST_FUNCTION_OPTIMIZERS for seed in range(plan.seeds)]
    return tasks


def comparison_section(results: Sequence[RunResult], reference: float,
                       tests: dict[str, tuple[float, float, float]]
                       ) -> tuple[str, dict[str, Summary]]:
    """Return the markdown of the Table 1 box's optimizer table and the summaries."""
    rows = []
    summaries = {}
    for key in TWIN_OPTIMIZERS:
        runs = select(results, 'twin', key)
        summary = summarize(runs, reference)
        summaries[key] = summary
        difference, p_less, p_greater = tests.get(key, (math.nan, math.nan, math.nan))
        rows.append([OPTIMIZERS[key].label, str(summary.runs), fmt_um(summary.median),
                     f'{fmt_um(summary.q25)} - {fmt_um(summary.q75)}',
                     fmt_um(summary.best), fmt_um(summary.worst),
                     fmt(gap_percent(summary.median, reference), 3),
                     fmt(gap_percent(summary.best, reference), 3),
                     fmt(gap_percent(summary.worst, reference), 3),
                     reached_text(summary.median_to_target, summary.reached, summary.runs),
                     reached_text(summary.median_to_tight, summary.reached_tight, summary.runs),
                     fmt(summary.median_nfev), fmt(difference * 1e6, 3),
                     fmt(difference / encoder_count_mm(), 3), fmt_p(p_less),
                     fmt_p(p_greater)])
    header = ['optimizer', 'runs', 'median [um]', 'IQR [um]', 'best [um]', 'worst [um]',
              'median gap [%]', 'best gap [%]', 'worst gap [%]',
              'evals to ref + 5 % (median; runs reached)',
              'evals to ref + 0.01 % (median; runs reached)', 'evals used (median)',
              'IPSO - it, median [nm]', 'IPSO - it [encoder counts]', 'p (IPSO < it), Holm',
              'p (IPSO > it), Holm']
    return table(header, rows), summaries


def encoder_count_mm() -> float:
    """Return the default table's position-feedback resolution (one encoder count) [mm]."""
    from servo_axis_sim.table_config import load_table_config
    axis = load_table_config().x
    return axis.screw_lead / axis.motor_encoder_counts


def reached_text(median: float, reached: int, runs: int) -> str:
    """Format a median evaluation count with how many runs reached the target."""
    count = fmt(median) if math.isfinite(median) else 'not reached'
    return f'{count} ({reached}/{runs})'


def verdict(summaries: dict[str, Summary],
            tests: dict[str, tuple[float, float, float]]) -> str:
    """Return a plain-language statement of how IPSO compares, from :func:`twin_tests`."""
    lines = []
    for key, (difference, p_less, p_greater) in tests.items():
        label = OPTIMIZERS[key].label
        if p_less < 0.05:
            word = 'IPSO is **better** than'
        elif p_greater < 0.05:
            word = 'IPSO is **worse** than'
        else:
            word = 'no significant difference (5 % family-wise level) between IPSO and'
        relative = 100.0 * difference / summaries[key].median
        lines.append(f'- {word} {label}: median final fitness {fmt_um(summaries["ipso"].median)} '
                     f'vs {fmt_um(summaries[key].median)} um, IPSO - it '
                     f'{fmt(difference * 1e6, 3)} nm ({fmt(relative, 2)} %, '
                     f'{fmt(difference / encoder_count_mm(), 3)} encoder counts); Holm-adjusted '
                     f'p = {fmt_p(p_less)} for IPSO lower, {fmt_p(p_greater)} for IPSO higher.')
    return '\n'.join(lines)


def test_function_section(results: Sequence[RunResult]) -> str:
    """Return the markdown table of section 3 (one Holm family over all its comparisons)."""
    cells = []
    for name, function in TEST_FUNCTIONS.items():
        ipso = by_seed(select(results, name, 'ipso'))
        for key in TEST_FUNCTION_OPTIMIZERS:
            finals = by_seed(select(results, name, key))
            p_pair = ((math.nan, math.nan) if key == 'ipso' else
                      one_sided_tests(ipso, finals, paired=key in PAIRED_WITH_IPSO))
            cells.append((name, function, key, finals, p_pair))
    adjusted = holm([p for *_, pair in cells for p in pair])
    rows = []
    for index, (name, function, key, finals, _) in enumerate(cells):
        rows.append([f'{name} [{fmt(function.low)}, {fmt(function.high)}]^6',
                     OPTIMIZERS[key].label, str(len(finals)), fmt(float(np.median(finals))),
                     f'{fmt(float(np.quantile(finals, 0.25)))} - '
                     f'{fmt(float(np.quantile(finals, 0.75)))}',
                     fmt(float(np.min(finals))), fmt(float(np.max(finals))),
                     fmt_p(adjusted[2 * index]), fmt_p(adjusted[2 * index + 1])])
    return table(['function, box', 'optimizer', 'runs', 'median', 'IQR', 'best', 'worst',
                  'p (IPSO < it), Holm', 'p (IPSO > it), Holm'], rows)


def median_run(runs: Sequence[RunResult]) -> RunResult:
    """Return the run whose final fitness is the median (lower median for even counts)."""
    ordered = sorted(runs, key=lambda r: r.best_fitness)
    return ordered[(len(ordered) - 1) // 2]


# --------------------------------------------------------------------------------------------
# Machine time, the wide box and the stall rule (issue 30).


def problem_clock(problem_name: str) -> MachineClock:
    """Return the machine-time costs of a tuning problem (in this process)."""
    twin = twin_objective()
    before = (twin.simulated_samples, twin.nfev)
    twin(before_gains()[None])
    circle_samples = (twin.simulated_samples - before[0]) / (twin.nfev - before[1])
    period = twin.table.trajectory.sample_period
    measurement = screened_twin().measurement_samples if problem_name == 'wide' else 0
    return MachineClock(circle_samples * period, measurement * period)


def final_margins(runs: Sequence[RunResult]) -> tuple[float, float, int]:
    """
    Return the smallest gain and phase margins of the runs' final gains, and how many fail.

    The margins are the modelled plant's (:func:`xy_tune.twin.table_margins`, both loops of
    both axes), not the screen's prediction: what the physical table would have. A run fails
    when a margin is below :data:`WIDE_LIMITS` or its closed loop is unstable.
    """
    from xy_tune.twin import table_margins
    from servo_axis_sim.table_config import load_table_config
    table = load_table_config()
    smallest_gain, smallest_phase, failing = math.inf, math.inf, 0
    for run in runs:
        if run.best_x is None:
            continue
        margins = table_margins(table, run.best_x)
        loops = [margins[axis][loop] for axis in ('x', 'y')
                 for loop in ('velocity_loop', 'position_loop')]
        gain = min(loop['gain_margin_db'] for loop in loops)
        phase = min(loop['phase_margin_deg'] for loop in loops)
        stable = all(margins[axis]['stable'] for axis in ('x', 'y'))
        smallest_gain, smallest_phase = min(smallest_gain, gain), min(smallest_phase, phase)
        failing += int(not stable or gain < WIDE_LIMITS[0] or phase < WIDE_LIMITS[1])
    return smallest_gain, smallest_phase, failing


def fmt_quartiles(values: ArrayLike, digits: int = 3) -> str:
    """Format ``median (q25 - q75; reached/runs)`` of machine times (inf = never reached)."""
    q25, median, q75 = quartiles(values)
    finite = int(np.sum(np.isfinite(values)))
    return (f'{fmt(median, digits)} ({fmt(q25, digits)} - {fmt(q75, digits)}; '
            f'{finite}/{len(values)})')


def machine_times(runs: Sequence[RunResult], clock: MachineClock, reference: float,
                  fraction: float) -> FloatArray:
    """Return each run's machine time to within ``fraction`` of ``reference`` [s]."""
    return np.array([clock.to_reach(r.trace, r.ran, reference * (1 + fraction)) for r in runs])


def wide_section(results: Sequence[RunResult], reference: float, clock: MachineClock,
                 tests: dict[str, tuple[float, float, float]]) -> str:
    """Return the markdown table of the constrained wide-box comparison."""
    rows = []
    for key in WIDE_OPTIMIZERS:
        runs = select(results, 'wide', key)
        # A run that found nothing the screen let run and the table held counts as worst.
        finals = np.nan_to_num(np.array([r.best_fitness for r in runs]), nan=math.inf)
        q25, median, q75 = quartiles(finals)
        circles = [int(r.ran[:r.nfev].sum()) for r in runs]
        refused = [r.nfev - c for r, c in zip(runs, circles)]
        used = [float(clock.elapsed(r.ran)[r.nfev - 1]) for r in runs]
        difference, p_less, p_greater = tests.get(key, (math.nan, math.nan, math.nan))
        gain, phase, failing = final_margins(runs)
        empty = int(np.sum(~np.isfinite(finals)))
        rows.append([
            OPTIMIZERS[key].label, str(len(runs)), fmt_um(median),
            f'{fmt_um(q25)} - {fmt_um(q75)}', fmt_um(float(np.max(finals))),
            fmt(gap_percent(median, reference), 3),
            fmt(float(np.median(circles))), fmt(float(np.median(refused))),
            fmt_quartiles(machine_times(runs, clock, reference, ONE_PERCENT)),
            fmt_quartiles(machine_times(runs, clock, reference, WITHIN_FRACTION)),
            fmt_quartiles(machine_times(runs, clock, reference, WIDE_LOOSE_FRACTION)),
            f'{empty}/{len(runs)}', fmt(float(np.median(used)), 4), fmt(difference * 1e6, 3),
            fmt_p(p_less), fmt_p(p_greater), f'{gain:.2f} dB / {phase:.1f} deg',
            f'{failing}/{len(runs)}'])
    return table(['optimizer', 'runs', 'median [um]', 'IQR [um]', 'worst [um]',
                  'median gap [%]', 'circles run (median)', 'refused by the screen (median)',
                  'machine s to best + 1 %: median (IQR; runs reached)',
                  'machine s to best + 5 %: median (IQR; runs reached)',
                  f'machine s to best + {fmt(100 * WIDE_LOOSE_FRACTION)} %: median (IQR; '
                  f'runs reached)', 'runs with nothing safe and feasible',
                  'machine s used (median)', 'IPSO - it, median [nm]', 'p (IPSO < it), Holm',
                  'p (IPSO > it), Holm', 'final gains: smallest model margins (all runs)',
                  'runs below 6 dB / 30 deg'], rows)


WIDE_LOOSE_FRACTION = 0.25
"""A looser target on the wide box, where few runs of the budget get within 5 % of the best
known result (found by runs tens of times as long)."""
STALL_SETTINGS = ((5, 1e-3), (10, 1e-3), (15, 1e-3), (5, 1e-2), (10, 1e-2), (15, 1e-2))
"""The ``(G, tolerance)`` settings of the stall rule that are measured."""
STALL_GIVE_UP_LIMIT = 0.01
"""The recommended stall setting gives up at most this fraction of final fitness in any run."""


def stall_effect(run: RunResult, rule: Any, particles: int,
                 clock: MachineClock) -> tuple[bool, float, float]:
    """
    Return (stopped, machine time saved, fitness given up) of ``rule`` on a full run.

    The rule never changes what the optimizer proposes, so the stopped run is the full run's
    first generations: it is read off the full run's record. The saving and the loss are
    fractions of the full run's machine time and final fitness. The benchmark's runs have no
    initial evaluation (a tuning's generation 0), so the history starts at generation 1.
    """
    generations = run.nfev // particles
    bests = [math.inf] + [float(run.trace[g * particles - 1]) for g in range(1, generations + 1)]
    stop = rule.stop_generation(bests)
    if stop is None:
        return False, 0.0, 0.0
    elapsed = clock.elapsed(run.ran)
    saved = 1.0 - elapsed[stop * particles - 1] / elapsed[run.nfev - 1]
    given_up = bests[stop] / run.best_fitness - 1.0
    return True, float(saved), float(given_up)


def stall_section(results: Sequence[RunResult], clocks: dict[str, MachineClock],
                  particles: int) -> tuple[str, str]:
    """Return the stall-rule table and the recommendation, over IPSO and PSO on both problems."""
    from ipso_tuner.stopping import StallRule
    rows, worst, saving = [], {}, {}
    for generations, tolerance in STALL_SETTINGS:
        rule = StallRule(generations, tolerance)
        for name in TUNING_PROBLEMS:
            for key in ('ipso', 'pso'):
                effects = [stall_effect(r, rule, particles, clocks[name])
                           for r in select(results, name, key)]
                stopped = sum(e[0] for e in effects)
                saved = np.array([e[1] for e in effects])
                lost = np.array([e[2] for e in effects])
                setting = (name, generations, tolerance)
                worst[setting] = max(worst.get(setting, 0.0), float(lost.max()))
                if key == 'ipso':
                    saving[setting] = float(np.median(saved))
                rows.append([f'{generations}', fmt(tolerance), PROBLEM_LABELS[name],
                             OPTIMIZERS[key].label, f'{stopped}/{len(effects)}',
                             f'{fmt(100 * float(np.median(saved)), 3)} '
                             f'({fmt(100 * float(np.quantile(saved, 0.25)), 3)} - '
                             f'{fmt(100 * float(np.quantile(saved, 0.75)), 3)})',
                             fmt(100 * float(np.median(lost)), 3),
                             fmt(100 * float(lost.max()), 3)])
    text = table(['G [generations]', 'tolerance', 'problem', 'optimizer', 'runs stopped',
                  'machine time saved, median (IQR) [%]', 'fitness given up, median [%]',
                  'fitness given up, worst run [%]'], rows)
    limit = fmt(100 * STALL_GIVE_UP_LIMIT)
    words = [f'The rule for choosing: of the measured settings, the one that saves IPSO\'s '
             f'median run the most machine time while no run of IPSO or PSO gives up more than '
             f'{limit} % of its full-budget fitness.']
    for name in TUNING_PROBLEMS:
        admissible = [(g, t) for g, t in STALL_SETTINGS
                      if worst[(name, g, t)] <= STALL_GIVE_UP_LIMIT and saving[(name, g, t)] > 0]
        if not admissible:
            words.append(f'- {PROBLEM_LABELS[name]}: none; keep the rule off (the fixed '
                         f'budget).')
            continue
        g, t = max(admissible, key=lambda setting: saving[(name, *setting)])
        words.append(f'- {PROBLEM_LABELS[name]}: `--stop-when-stalled {g} --stall-tolerance '
                     f'{fmt(t)}` saves IPSO a median {fmt(100 * saving[(name, g, t)], 3)} % of '
                     f'the machine time; worst fitness given up '
                     f'{fmt(100 * worst[(name, g, t)], 3)} %.')
    return text, '\n'.join(words)


PROBLEM_LABELS = {'wide': 'wide box, 6 dB / 30 deg', 'twin': 'Table 1 box'}


def paired_machine_test(ours: FloatArray, theirs: FloatArray) -> tuple[float, float]:
    """
    Return the one-sided signed-rank p-values of IPSO's machine times lower / higher.

    A run that never got within the tolerance counts as longer than any that did
    (:func:`rank_worst_last`, inside :func:`one_sided_tests`).
    """
    return one_sided_tests(ours, theirs, paired=True)


def ipso_against_pso(results: Sequence[RunResult], references: dict[str, float],
                     clocks: dict[str, MachineClock],
                     tests: dict[str, dict[str, tuple[float, float, float]]]) -> str:
    """Return the paper's claim answered on both problems: fitness and machine time."""
    lines, raw = [], []
    for name in TUNING_PROBLEMS:
        times = {key: machine_times(select(results, name, key), clocks[name],
                                    references[name], ONE_PERCENT) for key in ('ipso', 'pso')}
        raw.append((name, times, *paired_machine_test(times['ipso'], times['pso'])))
    adjusted = holm([p for *_, p_less, p_greater in raw for p in (p_less, p_greater)])
    for index, (name, times, _, _) in enumerate(raw):
        difference, p_less, p_greater = tests[name]['pso']
        ipso_final, pso_final = (
            quartiles(np.nan_to_num(by_seed(select(results, name, key)), nan=math.inf))[1]
            for key in ('ipso', 'pso'))
        if p_less < 0.05:
            fitness_word = 'IPSO ends **lower** (better)'
        elif p_greater < 0.05:
            fitness_word = 'IPSO ends **higher** (worse)'
        else:
            fitness_word = 'no significant difference in final fitness'
        t_less, t_greater = adjusted[2 * index], adjusted[2 * index + 1]
        if t_less < 0.05:
            time_word = 'IPSO needs **less** machine time'
        elif t_greater < 0.05:
            time_word = 'IPSO needs **more** machine time'
        else:
            time_word = 'no significant difference in machine time'
        lines.append(
            f'- {PROBLEM_LABELS[name]}: {fitness_word} (median {fmt_um(ipso_final)} vs '
            f'{fmt_um(pso_final)} um, paired median difference {fmt(difference * 1e6, 3)} nm; '
            f'Holm-adjusted p = {fmt_p(p_less)} lower, {fmt_p(p_greater)} higher); '
            f'{time_word} to get within 1 % of the best known result (median '
            f'{fmt(quartiles(times["ipso"])[1], 4)} s vs {fmt(quartiles(times["pso"])[1], 4)} '
            f's; runs that got there {int(np.isfinite(times["ipso"]).sum())} vs '
            f'{int(np.isfinite(times["pso"]).sum())} of {len(times["ipso"])}; paired '
            f'signed-rank, Holm over the two problems: p = {fmt_p(t_less)} lower, '
            f'{fmt_p(t_greater)} higher).')
    return '\n'.join(lines)


def plot_machine_convergence(groups: Sequence[tuple[str, Sequence[RunResult]]],
                             reference: float, clock: MachineClock, path: Path,
                             title: str) -> None:
    """Plot the median best-so-far gap against machine seconds, IQR band, per optimizer."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 5))
    longest = max(float(clock.elapsed(r.ran)[-1]) for _, runs in groups for r in runs)
    grid = np.linspace(clock.measurement_s, longest, 400)
    for label, runs in groups:
        gaps = []
        for run in runs:
            elapsed = clock.elapsed(run.ran)
            # The best-so-far once the machine has run for t: the last evaluation done by t.
            index = np.searchsorted(elapsed, grid, side='right') - 1
            values = np.where(index >= 0, run.trace[np.maximum(index, 0)], np.nan)
            gaps.append(np.maximum(gap_percent(values, reference), GAP_FLOOR_PERCENT))
        plot_median_band(ax, grid, np.array(gaps), label)
    for fraction, style in ((WITHIN_FRACTION, '--'), (ONE_PERCENT, ':')):
        ax.axhline(100 * fraction, color='k', ls=style, lw=0.8,
                   label=f'best known + {fmt(100 * fraction)} %')
    ax.set_yscale('log')
    ax.set_xlabel('machine time [s] (circles run, the screen\'s measurements included)')
    ax.set_ylabel('best-so-far gap to the best known result [%]')
    ax.set_title(title)
    ax.grid(alpha=0.3, which='both')
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmarks and write the report; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true',
                        help='smoke run: 3 seeds, 60-evaluation budget, short reference; '
                             'writes to a temporary directory unless --out is given')
    parser.add_argument('--out', type=Path, default=None,
                        help='directory for benchmarks.md and bench_*.png (default: docs/)')
    parser.add_argument('--workers', type=int, default=os.cpu_count() or 1,
                        help='worker processes (default: all cores)')
    args = parser.parse_args(argv)
    plan = QUICK if args.quick else FULL
    out = args.out or (Path(tempfile.mkdtemp(prefix='xy_bench_quick_')) if args.quick
                       else ROOT / 'docs')
    out.mkdir(parents=True, exist_ok=True)
    command = 'python scripts/run_benchmarks.py' + (' ' + ' '.join(sys.argv[1:])
                                                    if argv is None and sys.argv[1:] else '')
    started = time.perf_counter()
    date = datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')
    load_before = os.getloadavg()[0]
    machine = machine_description()
    section_times = {}

    print('measuring the twin (compiling on first use) ...', flush=True)
    objective = twin_objective()
    bounds = tuning_bounds()
    objective(from_unit(np.full((1, len(bounds)), 0.5), bounds))
    calibration = from_unit(np.random.default_rng(0).random((2 * plan.budget.particles,
                                                             len(bounds))), bounds)
    start = time.perf_counter()
    objective(calibration)
    cost = (time.perf_counter() - start) / len(calibration)
    # The wide box's unsafe candidates cost no simulation: counted as run, a bound.
    comparison_evaluations = sum(t.budget.evaluations for t in build_tasks(plan, 0)
                                 if t.problem in TUNING_PROBLEMS
                                 and t.optimizer != 'de-reference')
    reference_wall_s = reference_wall_time(plan, cost, args.workers, comparison_evaluations)
    generations = reference_generations(plan, reference_wall_s, cost, args.workers)
    reference_evaluations = REFERENCE_POPSIZE * len(bounds) * generations
    tasks = build_tasks(plan, generations)
    twin_evaluations = comparison_evaluations + (plan.reference_starts * len(TUNING_PROBLEMS)
                                                 * reference_evaluations)
    predicted_s = twin_evaluations * cost / args.workers
    print(f'  {1e3 * cost:.1f} ms per evaluation (batch {len(calibration)}); '
          f'{len(tasks)} runs, {twin_evaluations} twin evaluations, predicted '
          f'{predicted_s / 60:.1f} min on {args.workers} workers', flush=True)

    start = time.perf_counter()
    results = run_all(tasks, args.workers)
    section_times['optimizer runs (sections 1-3)'] = time.perf_counter() - start

    reference_runs = select(results, 'twin', 'de-reference')
    reference_de = min(r.best_fitness for r in reference_runs)
    twin_runs = [r for r in results if r.task.problem == 'twin']
    best_run = min(twin_runs, key=lambda r: r.best_fitness)
    reference = best_run.best_fitness
    tests = twin_tests(results)
    comparison, summaries = comparison_section(results, reference, tests)

    # The constrained wide box (issue 30): machine time, the stall rule, IPSO against PSO.
    clocks = {name: problem_clock(name) for name in TUNING_PROBLEMS}
    wide_runs = [r for r in results if r.task.problem == 'wide']
    wide_best = min(wide_runs, key=lambda r: r.best_fitness)
    wide_reference = wide_best.best_fitness
    wide_reference_runs = select(results, 'wide', 'de-reference')
    problem_tests = {name: twin_tests(results, name) for name in TUNING_PROBLEMS}
    wide_markdown = wide_section(results, wide_reference, clocks['wide'], problem_tests['wide'])
    stall_markdown, stall_recommendation = stall_section(results, clocks,
                                                         plan.budget.particles)
    claim_markdown = ipso_against_pso(results, {'wide': wide_reference, 'twin': reference},
                                      clocks, problem_tests)
    plot_machine_convergence([(OPTIMIZERS[k].label, select(results, 'wide', k))
                              for k in WIDE_OPTIMIZERS], wide_reference, clocks['wide'],
                             out / 'bench_wide_convergence.png',
                             f'Wide box, margins >= {fmt(WIDE_LIMITS[0])} dB / '
                             f'{fmt(WIDE_LIMITS[1])} deg, budget {plan.budget.evaluations}')
    wide_found_by = OPTIMIZERS.get(wide_best.task.optimizer)
    wide_source = ('the long DE runs' if wide_found_by is None
                   else f'a {wide_found_by.label} run (seed {wide_best.task.seed})')
    screen = screened_twin()
    wide_box = hard_limit_bounds()

    plot_convergence([(OPTIMIZERS[k].label, select(results, 'twin', k))
                      for k in TWIN_OPTIMIZERS], reference, out / 'bench_convergence.png',
                     f'Tuning problem (twin, default table), budget {plan.budget.evaluations}')
    plot_test_functions(results, out / 'bench_test_functions.png')

    print('section 4: what the gains buy ...', flush=True)
    start = time.perf_counter()
    ipso_median = median_run(select(results, 'twin', 'ipso'))
    gain_sets = [('before (Table 2)', before_gains()), ('IPSO (median run)', ipso_median.best_x),
                 ('reference optimum', best_run.best_x),
                 ('paper\'s "after" (Table 2)', PAPER_AFTER_GAINS)]
    gains_markdown, _ = gains_section(gain_sets, out)
    section_times['what the gains buy (section 4)'] = time.perf_counter() - start

    print('section 5: speed ...', flush=True)
    start = time.perf_counter()
    speed_rows = [[str(b), fmt(rate, 3), fmt(1e3 / rate, 3), fmt(rtf, 3)]
                  for b, rate, rtf in twin_speed(plan.speed_batches)]
    online_rows = []
    for processes in (False, True):
        rtf, note = online_speed(processes, plan.online_generations, plan.online_particles,
                                 plan.online_timeout_s)
        online_rows.append(['`xy_tune online --fast' + (' --processes`' if processes else '`'),
                            rtf, note])
    section_times['speed (section 5)'] = time.perf_counter() - start
    total = time.perf_counter() - started

    load_after = os.getloadavg()[0]
    tuning = load_tuning()
    reference_rows = [[str(r.task.seed), fmt_um(r.best_fitness), str(r.nfev),
                       fmt_gains(r.best_x), fmt(r.wall_s, 3)] for r in reference_runs]
    de_popsize, de_maxiter = differential_evolution_popsize(plan.budget, len(bounds))
    de_individuals = de_popsize * len(bounds)
    settings_rows = [[OPTIMIZERS[k].label, OPTIMIZERS[k].settings] for k in TWIN_OPTIMIZERS]
    worst_gap = max(gap_percent(s.worst, reference) for s in summaries.values())
    found_by = OPTIMIZERS.get(best_run.task.optimizer)
    reference_source = (
        'the long DE runs' if found_by is None
        else f'a {found_by.label} run (seed {best_run.task.seed}) of the comparison, lower '
             f'than the long DE runs\' best {fmt_um(reference_de)} um')
    budget_note = (' (the paper\'s Table 1: N = 50 generations x L = 6 particles)'
                   if plan.budget == FULL.budget else ' (a smoke-run budget, not Table 1)')
    lines = ['# Benchmarks: IPSO against the optimizers a user would pick instead', '']
    if args.quick:
        lines += ['> **QUICK SMOKE RUN** (`--quick`): few seeds, a small budget and a short '
                  'reference run. These numbers are not the benchmark.', '']
    lines += [
        f'Generated by `{command}` (what `make bench` runs) on {date}. Every number and '
        f'figure on this page comes from that run.',
        '',
        f'- Machine: {machine["nproc"]} cores, {machine["cpu"]}; {machine["versions"]}.',
        f'- Git revision: `{machine["git"]}`.',
        f'- Wall time: {total / 60:.1f} min with {args.workers} worker processes ('
        + '; '.join(f'{k}: {v:.0f} s' for k, v in section_times.items())
        + f'). 1-minute load average {load_before:.2f} at the start, {load_after:.2f} at the '
        f'end (other processes on the machine slow the timings of section 5 down).',
        '',
        f'Fitness is the twin\'s eq. 11 as an RMS tracking error (`xy_tune.twin.'
        f'TwinObjective`: default table `config/table.yaml`, tuning circle R = '
        f'{fmt(tuning.radius)} mm at {fmt(tuning.feed)} mm/min, search box of Table 1), '
        f'given in micrometres (um). Lower is better.',
        '',
        '## How the comparison is run',
        '',
        f'- Budget: {plan.budget.evaluations} evaluations per run{budget_note} for every '
        f'optimizer, enforced by a wrapper that counts every evaluation and refuses any beyond '
        f'the budget (a batch that crosses it is cut at the budget). A run\'s result is the '
        f'best feasible evaluation the wrapper saw, for every optimizer alike.',
        f'- Seeds 0 .. {plan.seeds - 1}, `numpy.random.default_rng(seed)` per run. `cma` and '
        f'`pyswarms` draw '
        f'from numpy\'s legacy global generator; each run seeds it from its own generator '
        f'(`cma` through its `seed` option).',
        '- Infeasible evaluations (an axis tripped) are NaN to IPSO/PSO, which never make them '
        'a best, and +inf to the libraries.',
        '- CMA-ES, pyswarms and Nelder-Mead search the unit box mapped linearly onto the gain '
        'box (the map IPSO uses internally): the gains\' ranges differ by four orders of '
        'magnitude, CMA-ES needs one step size for all variables, and pyswarms draws its '
        'initial velocities uniformly in [0, 1) per dimension whatever the box. DE scales the '
        'box itself and gets the gains\' box directly.',
        f'- DE within the budget: popsize {de_popsize} ({de_individuals} individuals) and '
        f'maxiter {de_maxiter}, i.e. {de_individuals} x ({de_maxiter} + 1) = '
        f'{de_individuals * (de_maxiter + 1)} evaluations. scipy\'s default popsize 15 '
        f'({15 * len(bounds)} individuals) would leave '
        f'{plan.budget.evaluations // (15 * len(bounds))} generations in the budget; the '
        f'rule (the largest popsize <= 15 that leaves at least '
        f'{max(2, plan.budget.generations // 5)} generations) is fixed in the script, not '
        f'tuned.',
        '- Statistics, one-sided, both directions reported ("IPSO\'s final fitness is lower" / '
        '"higher"): IPSO and our standard PSO with the same seed start from the same swarm, so '
        'that comparison is paired (`scipy.stats.wilcoxon`, signed-rank); every other '
        'optimizer\'s runs are independent of IPSO\'s (`scipy.stats.mannwhitneyu`). '
        'Nelder-Mead is deterministic (fixed start, deterministic twin), so it ran once, and '
        'its test is the one-sample signed-rank test of IPSO\'s final values against its '
        'single value. The p-values are Holm-adjusted within each family (the twin '
        'comparisons; the test-function comparisons), so a "better"/"worse" below holds at '
        'the 5 % family-wise level; the effect size is the median difference (paired) or the '
        'difference of the medians, in nm.',
        '',
        table(['optimizer', 'settings'], settings_rows),
        '',
        '## The problem a user has: margin-constrained tuning of the wide box',
        '',
        f'The axes\' hard-limit box (every gain the axis nodes admit: kpp '
        f'{fmt(wide_box[0, 0])} .. {fmt(wide_box[0, 1])} 1/s, kvp {fmt(wide_box[1, 0])} .. '
        f'{fmt(wide_box[1, 1])} V*s/mm, kvi {fmt(wide_box[2, 0])} .. {fmt(wide_box[2, 1])} '
        f'V/mm on both axes; `tuner_config.hard_limit_bounds_section`), the default table, and '
        f'the margin screen of `xy_tune offline --min-gain-margin {fmt(WIDE_LIMITS[0])} '
        f'--min-phase-margin {fmt(WIDE_LIMITS[1])}`: every candidate\'s margins (both loops, '
        f'both axes) are predicted on both axes\' simulated frequency-response measurements '
        f'(seed {SCREEN_SEED}, the same screen for every run) and it runs only if they hold '
        f'the limits plus the guard band ({fmt(screen.limits.margin_guard_db)} dB / '
        f'{fmt(screen.limits.margin_guard_deg)} deg). A refused candidate is an evaluation '
        f'proposed (it counts against the budget of {plan.budget.evaluations}, NaN to '
        f'IPSO/PSO and +inf to the libraries, like a trip) but costs no machine time. pyswarms '
        f'is left out here (it was last on the Table 1 box).',
        '',
        f'Machine time = the measurements ({fmt(clocks["wide"].measurement_s, 4)} s, both '
        f'axes, once per tuning) plus {fmt(clocks["wide"].circle_s, 4)} s per circle run '
        f'(lead-in, settle time and the evaluated period). The best known result is '
        f'**{fmt_um(wide_reference)} um**, found by {wide_source} (gains '
        f'{fmt_gains(wide_best.best_x)}); the long DE runs\' best: '
        + ', '.join(f'{fmt_um(r.best_fitness)} um (seed {r.task.seed}, {r.nfev} evaluations)'
                    for r in wide_reference_runs) + '.',
        '',
        '![machine-time convergence](bench_wide_convergence.png)',
        '',
        'Median best-so-far gap to the best known result against machine seconds; band: '
        'interquartile range over the seeds; dashed: + 5 %; dotted: + 1 %.',
        '',
        wide_markdown,
        '',
        'Machine s to best + 1 %: the machine time after which the run\'s best-so-far is '
        'within 1 % of the best known result (a run that never got there counts as longer '
        'than any; the median and quartiles are nearest-rank). The final gains\' margins are '
        'the modelled plant\'s (`xy_tune.twin.table_margins`), not the screen\'s prediction, '
        'over all runs of the optimizer; "runs below" counts final gains below 6 dB / 30 deg '
        'or unstable. The p-values are one Holm family for this problem (paired for PSO, '
        'Mann-Whitney for the others, one-sample for Nelder-Mead); a run with nothing safe '
        'and feasible ranks worst, and the effect size is over the pairs where both found '
        'something (paired) or the difference of the medians when both are finite. CMA-ES '
        'stops by itself (cma\'s `tolflatfitness`) when its first generations are all '
        'refused (+inf). A tuning (`xy_tune offline` with these limits) evaluates the axes\' '
        'own gains first and keeps them when it finds nothing better; the runs here do not, '
        'so "nothing safe and feasible" is what the optimizer itself found in its budget.',
        '',
        '## IPSO against standard PSO, on both problems (the paper\'s claim)',
        '',
        claim_markdown,
        '',
        '## Stopping when stalled (`--stop-when-stalled G --stall-tolerance F`)',
        '',
        'The rule (`ipso_tuner.stopping.StallRule`) stops a run after the first generation at '
        'which its best improved by less than the tolerance (relative) over the last G '
        'generations; it never changes what the optimizer proposes, so each row below is read '
        'off the full runs of the comparison (a stopped run is exactly their first '
        'generations; `test/test_stopping.py` checks that of the real `xy_tune offline`). '
        'Saved = the share of the full run\'s machine time not spent; given up = how much '
        'higher the stopped run\'s best is than the full run\'s final best.',
        '',
        stall_markdown,
        '',
        stall_recommendation,
        '',
        '## 1. Optimizer comparison on the paper\'s problem (Table 1 box, no margin limits)',
        '',
        '![convergence](bench_convergence.png)',
        '',
        'Median best-so-far fitness against evaluations; band: interquartile range over the '
        'seeds; dashed: the reference optimum (section 2); dotted: reference + 5 %.',
        '',
        comparison,
        '',
        'gap = (fitness - reference) / reference. "evals to ref + 5 %" = evaluations after '
        'which the best-so-far is within 5 % of the reference optimum (issue 7\'s measure), '
        'median over the runs, a run that never got there counting as infinite; '
        '"ref + 0.01 %" the same with a 0.01 % tolerance.',
        '',
        f'Every run of every optimizer ended within {fmt(worst_gap, 3)} % of the reference '
        f'optimum.'
        + (' On this plant the whole of the 5 % criterion is met almost at once, so it does '
           'not separate the optimizers; the 0.01 % column (added for that reason) and the '
           'final values do.' if worst_gap < 100 * WITHIN_FRACTION else ''),
        '',
        verdict(summaries, tests),
        '',
        '## 2. Reference optimum',
        '',
        f'Differential evolution with scipy\'s defaults (best1bin, popsize {REFERENCE_POPSIZE} '
        f'x 6 = {REFERENCE_POPSIZE * 6} individuals, mutation (0.5, 1), recombination 0.7), '
        f'tol = 0 so that every generation runs, no polish: {plan.reference_starts} starts x '
        f'{generations} generations = {reference_evaluations} evaluations per start, '
        f'{plan.reference_starts * reference_evaluations} in all. Sized from the twin\'s '
        f'measured cost in this run, {1e3 * cost:.1f} ms per evaluation, to about '
        f'{reference_wall_s:.0f} s on {args.workers} workers (planned '
        f'{plan.reference_wall_s:.0f} s, less if the whole run would exceed '
        f'{TIME_LIMIT_S / 60:.0f} min, but at least {plan.reference_min_generations} '
        f'generations).',
        '',
        table(['seed', 'best fitness [um]', 'evaluations',
               'gains [kxpp, kxvp, kxvi, kypp, kyvp, kyvi]', 'wall [s]'], reference_rows),
        '',
        f'Reference optimum used on this page: **{fmt_um(reference)} um**, found by '
        f'{reference_source}; gains {fmt_gains(best_run.best_x)}. It is the lowest fitness '
        f'any evaluation of this benchmark reached; the true optimum can only be lower.',
        '',
        f'## 3. Standard test functions (6-D, {plan.budget.evaluations} evaluations, '
        f'{plan.seeds} seeds)',
        '',
        'The usual boxes of the PSO literature (Shi & Eberhart 1999: sphere [-100, 100], '
        'Rosenbrock [-30, 30], Rastrigin [-5.12, 5.12], Griewank [-600, 600]); the minimum of '
        'each is 0. Same optimizer settings as in section 1; random search for scale.',
        '',
        '![test functions](bench_test_functions.png)',
        '',
        test_function_section(results),
        '',
        '## 4. What the tuned gains buy',
        '',
        f'Gain sets [kxpp, kxvp, kxvi, kypp, kyvp, kyvi]: **before** = the default table\'s, '
        f'the paper\'s Table 2 "before" ({fmt_gains(before_gains())}); **IPSO (median run)** '
        f'= the best gains of the IPSO run with the median final fitness (seed '
        f'{ipso_median.task.seed}: {fmt_gains(ipso_median.best_x)}); **reference optimum** as '
        f'in section 2; the **paper\'s "after"** gains, tuned on their machine, not on ours. '
        f'Values in um; fitness = RMS tracking error of eq. 11, contour = radial error.',
        '',
        gains_markdown,
        '',
        '![contour error](bench_contour_error.png)',
        '',
        'Radial error along the circle for the first three gain sets (the paper\'s own '
        'gains are left out of the figure; their numbers are in the tables).',
        '',
        '## 5. Speed',
        '',
        'Offline twin in one process (`TwinObjective`, best of several calls per batch size; '
        'real-time factor = simulated seconds per wall second):',
        '',
        table(['batch', 'evaluations/s', 'ms per evaluation', 'real-time factor'], speed_rows),
        '',
        f'Online graph in fast mode (real_time_factor 0 with flow control), a short tuning of '
        f'{plan.online_generations} x {plan.online_particles} evaluations plus the initial '
        f'gains\' evaluation; real-time factor = simulated time / wall time of the whole command, '
        f'graph start-up and shut-down included:',
        '',
        table(['command', 'real-time factor', 'run'], online_rows),
        '',
    ]
    text = '\n'.join(lines)
    (out / 'benchmarks.md').write_text(text)
    print(f'wrote {out / "benchmarks.md"} ({total / 60:.1f} min)')
    return 0


def load_tuning() -> Any:
    """Return the default table's tuning circle."""
    from servo_axis_sim.table_config import load_table_config
    return load_table_config().trajectory


if __name__ == '__main__':
    sys.exit(main())
