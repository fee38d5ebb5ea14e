"""The benchmark harness of ``scripts/run_benchmarks.py``: budget cap, traces, targets."""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'run_benchmarks.py'


@pytest.fixture(scope='module')
def bench():
    """Import the benchmark script as a module."""
    spec = importlib.util.spec_from_file_location('run_benchmarks', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules['run_benchmarks'] = module
    spec.loader.exec_module(module)
    yield module
    del sys.modules['run_benchmarks']


def values_of_first_column(x):
    """Batch objective returning the first coordinate; NaN marks an infeasible row."""
    return np.asarray(x, dtype=float)[:, 0].copy()


def test_budget_cuts_the_crossing_batch_and_then_refuses(bench):
    objective = bench.BudgetedObjective(values_of_first_column, 5)
    np.testing.assert_array_equal(objective(np.array([[3.0], [4.0], [2.0]])), [3.0, 4.0, 2.0])
    told = objective(np.array([[5.0], [1.0], [0.5]]))
    np.testing.assert_array_equal(told, [5.0, 1.0, math.inf])
    assert objective.nfev == 5
    with pytest.raises(bench.BudgetExhausted):
        objective(np.array([[0.0]]))
    assert objective.best_fitness == 1.0
    np.testing.assert_array_equal(objective.best_x, [1.0])
    np.testing.assert_array_equal(objective.trace(), [3.0, 3.0, 2.0, 2.0, 1.0])


def test_infeasible_is_never_best_and_told_as_configured(bench):
    objective = bench.BudgetedObjective(values_of_first_column, 4, infeasible_value=1e9)
    told = objective(np.array([[np.nan], [2.0], [np.inf], [1.5]]))
    np.testing.assert_array_equal(told, [1e9, 2.0, 1e9, 1.5])
    np.testing.assert_array_equal(objective.trace(), [np.nan, 2.0, 2.0, 1.5])
    nan_told = bench.BudgetedObjective(values_of_first_column, 1, infeasible_value=math.nan)
    assert math.isnan(nan_told(np.array([[np.nan]]))[0])
    assert math.isnan(nan_told.best_fitness) and nan_told.best_x is None


def test_trace_of_a_run_that_stopped_early_carries_its_final_best(bench):
    objective = bench.BudgetedObjective(values_of_first_column, 6)
    objective(np.array([[4.0], [3.0]]))
    np.testing.assert_array_equal(objective.trace(), [4.0, 3.0, 3.0, 3.0, 3.0, 3.0])


def test_evaluations_to_reach(bench):
    trace = [np.nan, 5.0, 3.0, 3.0, 1.0]
    assert bench.evaluations_to_reach(trace, 3.0) == 3
    assert bench.evaluations_to_reach(trace, 10.0) == 2
    assert bench.evaluations_to_reach(trace, 0.5) is None
    assert bench.median_evaluations([3, None, 5]) == 5.0
    assert bench.median_evaluations([None, None, 5]) == math.inf


def test_differential_evolution_sizes_stay_within_budget(bench):
    for generations, particles in ((50, 6), (10, 6), (5, 2)):
        budget = bench.Budget(generations, particles)
        popsize, maxiter = bench.differential_evolution_popsize(budget, 6)
        assert popsize * 6 * (maxiter + 1) <= budget.evaluations
    assert bench.differential_evolution_popsize(bench.Budget(50, 6), 6) == (5, 9)


def test_unit_box_round_trip_and_clip(bench):
    bounds = np.array([[50.0, 500.0], [0.02, 0.06]])
    x = np.array([[95.0, 0.05], [50.0, 0.06]])
    np.testing.assert_allclose(bench.from_unit(bench.to_unit(x, bounds), bounds), x)
    np.testing.assert_array_equal(bench.from_unit([[1.5, -0.5]], bounds), [[500.0, 0.02]])


@pytest.mark.parametrize('optimizer', ['ipso', 'pso', 'random', 'de', 'cma', 'pyswarms'])
def test_every_optimizer_respects_the_budget_on_a_test_function(bench, optimizer):
    # Looked up, not imported: importing pyswarms writes a report.log into the working
    # directory (the harness imports it in a scratch directory).
    if optimizer in ('cma', 'pyswarms') and importlib.util.find_spec(optimizer) is None:
        pytest.skip(f'{optimizer} is not installed (requirements-bench.txt)')
    budget = bench.Budget(5, 6)
    result = bench.run_task(bench.Task('sphere', optimizer, 3, budget))
    assert 0 < result.nfev <= budget.evaluations
    assert result.trace.shape == (budget.evaluations,)
    assert np.all(np.diff(result.trace[np.isfinite(result.trace)]) <= 0.0)
    np.testing.assert_allclose(bench.sphere(result.best_x[None, :]), [result.best_fitness])
    repeated = bench.run_task(bench.Task('sphere', optimizer, 3, budget))
    np.testing.assert_array_equal(repeated.trace, result.trace)


@pytest.mark.parametrize('paired', [True, False])
def test_one_sided_tests_directions(bench, paired):
    rng = np.random.default_rng(5)
    ours = rng.random(30)
    better, worse = bench.one_sided_tests(ours, ours + 0.5, paired=paired)
    assert better < 1e-5 and worse > 0.99
    assert all(math.isnan(p) for p in bench.one_sided_tests(ours, ours, paired=paired))


def test_holm_adjustment_is_step_down_and_monotone(bench):
    # Sorted 0.01, 0.03, 0.04 -> 3 x 0.01, max(0.03, 2 x 0.03), max(0.06, 1 x 0.04).
    np.testing.assert_allclose(bench.holm([0.01, 0.04, 0.03, math.nan])[:3], [0.03, 0.06, 0.06])
    assert math.isnan(bench.holm([0.01, math.nan])[1])
