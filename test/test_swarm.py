"""Tests of ipso_tuner.swarm: the paper's schedules, bests, bounds, reproducibility, state."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ipso_tuner.swarm import (SwarmOptimizer, SwarmOptions, check_bounds, minimize, schedule)
from ipso_tuner.swarm_state import solver_from_json, solver_to_json

DIM = 6
SEEDS = range(7)
TABLE1_BOUNDS = [[50.0, 500.0], [0.02, 0.06], [0.0, 1.0]] * 2


def sphere(x):
    """Shifted sphere, minimum 0 at x = 0.3; x of shape (L, d)."""
    return np.sum((x - 0.3) ** 2, axis=1)


def rosenbrock(x):
    """Rosenbrock, minimum 0 at x = 1; x of shape (L, d)."""
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=1)


def rastrigin(x):
    """Rastrigin, minimum 0 at x = 0; x of shape (L, d)."""
    return 10.0 * x.shape[1] + np.sum(x ** 2 - 10.0 * np.cos(2.0 * np.pi * x), axis=1)


PROBLEMS = {'sphere': (sphere, [[-5.0, 5.0]] * DIM),
            'rosenbrock': (rosenbrock, [[-2.0, 2.0]] * DIM),
            'rastrigin': (rastrigin, [[-5.12, 5.12]] * DIM)}


@pytest.mark.parametrize('t', [1, 10, 25, 41, 42, 49, 50])
def test_ipso_schedule_matches_the_paper_formulas(t):
    options = SwarmOptions()
    n = 50
    got = schedule(t, n, 'ipso', options)
    assert got.w == pytest.approx(0.9 - 0.5 * t / n)
    assert got.c1 == pytest.approx((0.5 - 2.5) * t / n + 2.5)
    assert got.c2 == pytest.approx((2.5 - 0.5) * t / n + 0.5)
    assert got.vmax_scale == pytest.approx(max(0.8 - (t / n) ** 1.2, 0.05))


def test_ipso_velocity_scale_is_floored_where_the_formula_turns_negative():
    options = SwarmOptions(vmax_scale_min=0.02)
    assert 0.8 - (45 / 50) ** 1.2 < 0.0
    assert schedule(45, 50, 'ipso', options).vmax_scale == 0.02
    assert schedule(20, 50, 'ipso', options).vmax_scale == pytest.approx(0.8 - 0.4 ** 1.2)


@pytest.mark.parametrize('t', [1, 17, 49])
def test_pso_schedule_has_constant_coefficients_and_full_vmax(t):
    got = schedule(t, 50, 'pso', SwarmOptions())
    assert (got.c1, got.c2, got.vmax_scale) == (2.0, 2.0, 1.0)
    assert got.w == pytest.approx(0.9 - 0.5 * t / 50)


def test_history_records_the_schedule_of_each_generation():
    result = minimize(sphere, PROBLEMS['sphere'][1], generations=5, particles=3, rng=1,
                      vectorized=True)
    assert [r.generation for r in result.history] == [1, 2, 3, 4, 5]
    # The paper's formulas for N = 5, not the schedule function the optimizer itself calls.
    fraction = np.arange(1, 6) / 5.0
    np.testing.assert_allclose([r.w for r in result.history], 0.9 - 0.5 * fraction,
                               rtol=1e-12)
    np.testing.assert_allclose([r.c1 for r in result.history], 2.5 - 2.0 * fraction,
                               rtol=1e-12)
    np.testing.assert_allclose([r.c2 for r in result.history], 0.5 + 2.0 * fraction,
                               rtol=1e-12)
    np.testing.assert_allclose([r.vmax_scale for r in result.history],
                               np.maximum(0.8 - fraction ** 1.2, 0.05), rtol=1e-12)


@pytest.mark.parametrize('variant', ['ipso', 'pso'])
def test_global_best_never_gets_worse_and_is_the_best_evaluation(variant):
    result = minimize(rastrigin, PROBLEMS['rastrigin'][1], variant=variant, generations=30,
                      rng=3, vectorized=True)
    best = np.array([r.best_fitness for r in result.history])
    assert np.all(np.diff(best) <= 0.0)
    every = np.concatenate([r.fitness for r in result.history])
    assert result.fun == every.min()
    np.testing.assert_array_equal(rastrigin(result.x[None, :]), [result.fun])
    assert result.nfev == 30 * 6 and result.nit == 30 and result.success


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), variant=st.sampled_from(['ipso', 'pso']),
       bound_velocity=st.sampled_from(['zero', 'keep']),
       vmax_fraction=st.floats(0.01, 1.0))
def test_candidates_never_leave_the_bounds(seed, variant, bound_velocity, vmax_fraction):
    box = np.array(TABLE1_BOUNDS)
    # A linear objective drives the swarm into a corner of the box, against the bounds.
    result = minimize(lambda x: -x.sum(axis=1) / box[:, 1].sum(), box, variant=variant,
                      generations=12, rng=seed, vectorized=True,
                      bound_velocity=bound_velocity, vmax_fraction=vmax_fraction)
    for record in result.history:
        assert np.all(record.positions >= box[:, 0]) and np.all(record.positions <= box[:, 1])


def test_same_seed_gives_bit_identical_results():
    def run():
        return minimize(rosenbrock, PROBLEMS['rosenbrock'][1], generations=20, rng=11,
                        vectorized=True)
    first, second = run(), run()
    np.testing.assert_array_equal(first.x, second.x)
    assert first.fun == second.fun
    for a, b in zip(first.history, second.history):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.fitness, b.fitness)


def test_vectorized_and_pointwise_objectives_agree():
    box = PROBLEMS['sphere'][1]
    batched = minimize(sphere, box, generations=8, rng=5, vectorized=True)
    pointwise = minimize(lambda x: float(sphere(x[None, :])[0]), box, generations=8, rng=5)
    np.testing.assert_array_equal(batched.x, pointwise.x)


@pytest.mark.parametrize('variant', ['ipso', 'pso'])
@pytest.mark.parametrize('name', sorted(PROBLEMS))
def test_both_variants_beat_random_search_at_equal_budget(name, variant):
    fun, box = PROBLEMS[name]
    box = np.array(box)
    swarm = [minimize(fun, box, variant=variant, rng=seed, vectorized=True).fun
             for seed in SEEDS]
    budget = 50 * 6
    random_search = []
    for seed in SEEDS:
        rng = np.random.default_rng(1000 + seed)
        random_search.append(fun(box[:, 0] + rng.random((budget, DIM)) * np.ptp(box, axis=1))
                             .min())
    assert np.median(swarm) < np.median(random_search)


def test_infeasible_evaluations_never_become_a_best():
    box = PROBLEMS['sphere'][1]

    def fun(x):
        # Everything near the optimum "trips": the best feasible value is >= 1.
        value = sphere(x)
        return np.where(value < 1.0, np.nan, value)

    result = minimize(fun, box, generations=25, rng=2, vectorized=True)
    assert result.success and result.fun >= 1.0
    assert any(np.isnan(r.fitness).any() for r in result.history)
    assert sphere(result.x[None, :])[0] >= 1.0


def test_feasible_mask_overrides_a_finite_fitness():
    solver = SwarmOptimizer(PROBLEMS['sphere'][1], particles=4, generations=3,
                            rng=np.random.default_rng(0))
    candidates = solver.ask()
    record = solver.tell([0.0, 5.0, 6.0, 7.0], feasible=[False, True, True, True])
    assert record.best_fitness == 5.0
    np.testing.assert_array_equal(record.best_x, candidates[1])
    assert np.isnan(record.fitness[0])


def test_an_all_infeasible_generation_changes_no_best_and_the_run_goes_on():
    solver = SwarmOptimizer(PROBLEMS['sphere'][1], particles=3, generations=4,
                            rng=np.random.default_rng(0))
    solver.ask()
    first = solver.tell([np.nan, np.inf, np.nan])
    assert np.isnan(first.best_fitness) and np.all(np.isnan(first.best_x))
    solver.ask()
    solver.tell([3.0, 2.0, 4.0])
    solver.ask()
    third = solver.tell([np.nan, np.nan, np.nan])
    assert third.best_fitness == 2.0
    solver.ask()
    solver.tell([-np.inf, np.nan, np.nan])
    result = solver.result()
    assert solver.done and result.fun == 2.0 and result.nfev == 12


def test_a_run_without_any_feasible_evaluation_reports_no_success():
    result = minimize(lambda x: np.full(len(x), np.nan), PROBLEMS['sphere'][1],
                      generations=3, particles=2, rng=0, vectorized=True)
    assert not result.success and np.isnan(result.fun) and np.all(np.isnan(result.x))
    assert 'no evaluation was feasible' in result.message


@pytest.mark.parametrize('variant', ['ipso', 'pso'])
@pytest.mark.parametrize('stop_after', [0, 1, 7])
def test_state_round_trip_continues_bit_identically(variant, stop_after):
    fun, box = PROBLEMS['rastrigin']
    generations = 12

    def fitness(x):
        # Infeasible evaluations exercise the NaN/None encoding of the state.
        value = fun(x)
        return np.where(value > 60.0, np.nan, value)

    uninterrupted = minimize(fitness, box, variant=variant, generations=generations, rng=9,
                             vectorized=True)
    solver = SwarmOptimizer(box, variant=variant, generations=generations,
                            rng=np.random.default_rng(9))
    for _ in range(stop_after):
        solver.tell(fitness(solver.ask()))
    state = json.loads(json.dumps(solver_to_json(solver), allow_nan=False))
    resumed = solver_from_json(state)
    while not resumed.done:
        resumed.tell(fitness(resumed.ask()))
    result = resumed.result()
    np.testing.assert_array_equal(result.x, uninterrupted.x)
    assert result.fun == uninterrupted.fun and result.nfev == uninterrupted.nfev
    assert len(result.history) == generations
    for a, b in zip(result.history, uninterrupted.history):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.fitness, b.fitness)
        assert (a.w, a.c1, a.c2, a.vmax_scale, a.best_fitness) == \
            (b.w, b.c1, b.c2, b.vmax_scale, b.best_fitness)


def test_callback_can_stop_the_run():
    result = minimize(sphere, PROBLEMS['sphere'][1], generations=10, rng=0, vectorized=True,
                      callback=lambda record: record.generation == 3)
    assert result.nit == 3 and result.nfev == 18 and 'callback' in result.message


def test_the_first_generation_is_uniform_in_the_box_and_ask_repeats():
    box = np.array(TABLE1_BOUNDS)
    rng = np.random.default_rng(4)
    expected = box[:, 0] + np.random.default_rng(4).random((6, 6)) * (box[:, 1] - box[:, 0])
    solver = SwarmOptimizer(box, rng=rng)
    np.testing.assert_allclose(solver.ask(), expected, rtol=1e-15)
    np.testing.assert_array_equal(solver.ask(), solver.ask())


def test_zero_mode_stops_the_velocity_at_a_bound_and_keep_mode_does_not():
    for mode, expect_zero in (('zero', True), ('keep', False)):
        solver = SwarmOptimizer([[0.0, 1.0]], particles=1, generations=3,
                                rng=np.random.default_rng(0),
                                options=SwarmOptions(bound_velocity=mode, vmax_fraction=1.0))
        state = solver_to_json(solver)
        # One particle is its own personal and global best: only inertia moves it, outwards.
        state['positions'], state['velocities'] = [[0.95]], [[0.5]]
        solver = solver_from_json(state)
        solver.tell([1.0])
        assert solver.ask()[0, 0] == 1.0
        assert (solver_to_json(solver)['velocities'][0][0] == 0.0) == expect_zero


@pytest.mark.parametrize('bounds, reason', [
    ([[1.0, 1.0]], 'low >= high'),
    ([[2.0, 1.0]], 'low >= high'),
    ([[0.0, np.inf]], 'finite'),
    ([0.0, 1.0], 'shape'),
])
def test_bad_bounds_are_refused(bounds, reason):
    with pytest.raises(ValueError, match=reason):
        check_bounds(bounds)


def test_bad_options_and_variant_are_refused():
    with pytest.raises(ValueError, match='vmax_fraction'):
        minimize(sphere, [[0.0, 1.0]], vmax_fraction=0.0, rng=0)
    with pytest.raises(ValueError, match='unknown'):
        minimize(sphere, [[0.0, 1.0]], vmax_frac=0.5, rng=0)
    with pytest.raises(ValueError, match='variant'):
        minimize(sphere, [[0.0, 1.0]], variant='ga', rng=0)


def test_a_run_evaluates_exactly_n_generations_and_updates_n_minus_1_times():
    # docs/ipso.md "Stopping rule": N generations (Fig. 3: 50; 6 x 50 = 300 evaluations),
    # not the N + 1 of a literal reading of the paper's "If g>N" (step 6).
    box = np.array(TABLE1_BOUNDS)
    rng = np.random.default_rng(8)
    result = minimize(lambda x: np.sum((x - box[:, 0]) ** 2, axis=1), box, rng=rng,
                      vectorized=True)
    assert (result.nit, result.nfev) == (50, 300)
    assert [r.generation for r in result.history] == list(range(1, 51))
    # Initial positions and velocities, then r1 and r2 for each of the N - 1 = 49 updates.
    reference = np.random.default_rng(8)
    for _ in range(2 + 2 * 49):
        reference.random((6, 6))
    assert rng.bit_generator.state == reference.bit_generator.state


@pytest.mark.parametrize('name', ['PCG64', 'PCG64DXSM', 'MT19937', 'Philox', 'SFC64'])
def test_state_round_trip_works_for_every_bit_generator(name):
    fun, box = PROBLEMS['sphere']

    def solver():
        bit_generator = getattr(np.random, name)(21)
        return SwarmOptimizer(box, generations=6, rng=np.random.Generator(bit_generator))

    uninterrupted, interrupted = solver(), solver()
    while not uninterrupted.done:
        uninterrupted.tell(sphere(uninterrupted.ask()))
    for _ in range(3):
        interrupted.tell(sphere(interrupted.ask()))
    state = json.loads(json.dumps(solver_to_json(interrupted), allow_nan=False))
    resumed = solver_from_json(state)
    assert solver_to_json(resumed)['rng_state']['bit_generator'] == name
    while not resumed.done:
        resumed.tell(sphere(resumed.ask()))
    for a, b in zip(resumed.history, uninterrupted.history):
        np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(resumed.best_x, uninterrupted.best_x)


def test_an_unknown_bit_generator_in_a_state_is_refused():
    state = solver_to_json(SwarmOptimizer([[0.0, 1.0]], rng=np.random.default_rng(0)))
    state['rng_state']['bit_generator'] = 'RandomState'
    with pytest.raises(ValueError, match='unknown bit generator'):
        solver_from_json(state)


@pytest.mark.parametrize('rng', [np.random, 0, None, np.random.PCG64(0)])
def test_the_solver_takes_only_a_generator(rng):
    with pytest.raises(TypeError, match='numpy.random.Generator'):
        SwarmOptimizer([[0.0, 1.0]], rng=rng)


@pytest.mark.parametrize('rng', [np.random, True, 1.5, 'seed'])
def test_minimize_refuses_an_rng_that_is_no_generator_seed_or_none(rng):
    with pytest.raises(TypeError, match='Generator, an int seed or None'):
        minimize(sphere, [[0.0, 1.0]], generations=2, rng=rng, vectorized=True)


def test_minimize_takes_a_seed_like_a_generator_of_that_seed():
    box = PROBLEMS['sphere'][1]
    by_generator = minimize(sphere, box, generations=4, rng=np.random.default_rng(6),
                            vectorized=True)
    for seed in (6, np.int64(6)):
        by_seed = minimize(sphere, box, generations=4, rng=seed, vectorized=True)
        np.testing.assert_array_equal(by_seed.x, by_generator.x)
    assert minimize(sphere, box, generations=2, rng=None, vectorized=True).nfev == 12


@pytest.mark.parametrize('fields, reason', [
    ({'vmax_fraction': -1.0}, 'vmax_fraction = -1.0 is below its minimum'),
    ({'w_min': 5.0}, 'w_min = 5.0 is above its maximum'),
    ({'bound_velocity': 'bounce'}, 'bound_velocity must be one of'),
    ({'w_min': 0.95}, 'w_min = 0.95 must not exceed w_max = 0.9'),
    ({'w_max': 0.3}, 'w_min = 0.4 must not exceed w_max = 0.3'),
])
def test_options_built_directly_are_validated(fields, reason):
    with pytest.raises(ValueError, match=reason):
        SwarmOptions(**fields)


def test_options_take_an_int_for_a_float_and_allow_a_constant_inertia():
    options = SwarmOptions(w_max=1, w_min=1)
    assert isinstance(options.w_max, float) and options.w_max == options.w_min == 1.0
