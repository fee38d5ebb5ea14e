"""
Tests of ipso_tuner.swarm that kill the mutants the other swarm tests let survive.

Each pins a promise of ``docs/ipso.md`` or of a docstring the first mutation run
(``scripts/mutation.py``, ``docs/mutation.md``) found unchecked: the exact error messages, the
defaults, inputs given as ints or None, the state round trip of a generation record, the clip
to the box at the upper bound, and the velocity of a particle that lands exactly on a wall.
"""

import json
import re

import numpy as np
import pytest

from ipso_tuner.swarm import SwarmOptimizer, SwarmOptions, check_bounds, minimize
from ipso_tuner.swarm_state import (BIT_GENERATORS, STATE_FORMAT, generation_from_json,
                                    generation_to_json, solver_from_json, solver_to_json)

BOX = np.array([[0.0, 1.0], [-2.0, 3.0]])


def _solver(**kwargs):
    return SwarmOptimizer(BOX, generations=kwargs.pop('generations', 4),
                          particles=kwargs.pop('particles', 3),
                          rng=np.random.default_rng(kwargs.pop('seed', 1)), **kwargs)


def test_the_defaults_are_those_of_table_1():
    solver = SwarmOptimizer(BOX, rng=np.random.default_rng(0))
    assert (solver.generations, solver.particles, solver.variant) == (50, 6, 'ipso')


def test_one_generation_and_one_particle_are_allowed_and_zero_is_refused():
    solver = SwarmOptimizer(BOX, generations=1, particles=1, rng=np.random.default_rng(0))
    solver.tell([1.0])
    assert solver.done and solver.result().nfev == 1
    for generations, particles in ((0, 3), (3, 0)):
        with pytest.raises(ValueError,
                           match='^generations and particles must be at least 1$'):
            SwarmOptimizer(BOX, generations=generations, particles=particles,
                           rng=np.random.default_rng(0))


def test_error_messages_name_the_problem_exactly():
    solver = _solver(generations=1)
    with pytest.raises(ValueError, match=re.escape('fitness must have shape (3,), got (2,)')):
        solver.tell([1.0, 2.0])
    solver.tell([1.0, 2.0, 3.0])
    for call in (solver.ask, lambda: solver.tell([1.0, 2.0, 3.0])):
        with pytest.raises(RuntimeError, match='^all generations are done$'):
            call()
    with pytest.raises(ValueError, match="^variant must be one of ipso, pso, not 'cma'$"):
        _solver(variant='cma')
    with pytest.raises(TypeError, match=r'numpy.random.default_rng\(seed\)\), not module$'):
        SwarmOptimizer(BOX, rng=np.random)
    with pytest.raises(TypeError, match='an int seed or None, not module$'):
        minimize(lambda x: 0.0, BOX, rng=np.random)


def test_bounds_are_float_and_a_box_without_dimensions_or_with_three_columns_is_refused():
    box = check_bounds([[0, 1], [2, 5]])
    assert box.dtype == np.float64
    np.testing.assert_array_equal(box, [[0.0, 1.0], [2.0, 5.0]])
    for bad in (np.empty((0, 2)), [[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]):
        with pytest.raises(ValueError, match=r'^bounds must have shape \(d, 2\)'):
            check_bounds(bad)
    with pytest.raises(ValueError, match='^bounds must be finite$'):
        check_bounds([[0.0, np.inf]])


def test_fitness_given_as_none_or_ints_and_feasibility_as_ints_or_a_column():
    as_floats, as_given = _solver(), _solver()
    as_floats.tell([np.nan, 1.0, 2.0], feasible=[True, False, True])
    as_given.tell([None, 1, 2], feasible=[1, 0, 1])
    np.testing.assert_array_equal(as_given.ask(), as_floats.ask())
    assert as_given.best_fitness == 2.0
    column = _solver()
    column.tell([np.nan, 1.0, 2.0], feasible=[[True], [False], [True]])
    np.testing.assert_array_equal(column.ask(), as_floats.ask())


def test_a_run_without_a_feasible_evaluation_says_so_in_its_message():
    solver = _solver(generations=2)
    solver.tell([np.nan] * 3)
    assert solver.result().message == '1 of 2 generations completed; no evaluation was feasible'
    solver.tell([1.0, np.nan, np.nan])
    assert solver.result().message == '2 of 2 generations completed'


def test_a_generation_record_round_trips_through_json_field_by_field():
    solver = _solver()
    record = solver.tell([3.0, np.nan, 1.0])
    again = generation_from_json(json.loads(json.dumps(generation_to_json(record))))
    assert isinstance(again.generation, int) and again.generation == record.generation == 1
    for name in ('w', 'c1', 'c2', 'vmax_scale', 'best_fitness'):
        assert getattr(again, name) == getattr(record, name)
    for name in ('positions', 'fitness', 'best_x'):
        np.testing.assert_array_equal(getattr(again, name), getattr(record, name))
    np.testing.assert_array_equal(record.best_x, record.positions[2])
    # JSON written by hand may hold ints; the record still holds float arrays.
    data = {**generation_to_json(record), 'best_x': [0, 1], 'positions': [[0, 1]] * 3,
            'fitness': [1, None, 2]}
    typed = generation_from_json(data)
    for name in ('best_x', 'positions', 'fitness'):
        assert getattr(typed, name).dtype == np.float64


def test_a_state_with_integer_positions_continues_like_the_same_state_in_floats():
    solver = _solver(generations=6)
    state = solver_to_json(solver)
    corner = [[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]]
    state.update(positions=corner, velocities=[[0.0, 0.0]] * 3,
                 personal_best_positions=corner)
    integral = [[int(v) for v in row] for row in corner]
    integers = {**state, 'positions': integral, 'velocities': [[0, 0]] * 3,
                'personal_best_positions': integral}
    runs = [solver_from_json(s) for s in (state, integers)]
    fitness = np.random.default_rng(5).random((6, 3))
    for f in fitness:
        records = [r.tell(f) for r in runs]
        np.testing.assert_array_equal(records[1].positions, records[0].positions)
    assert json.dumps(solver_to_json(runs[1])) == json.dumps(solver_to_json(runs[0]))


def test_state_errors_name_the_format_and_the_known_bit_generators():
    state = solver_to_json(_solver())
    with pytest.raises(ValueError, match=f'^not a swarm state of format {STATE_FORMAT}$'):
        solver_from_json({**state, 'format': 'other'})
    bad = {**state, 'rng_state': {**state['rng_state'], 'bit_generator': 'Xoshiro'}}
    with pytest.raises(ValueError, match=re.escape(
            f"unknown bit generator 'Xoshiro'; known: {', '.join(BIT_GENERATORS)}")):
        solver_from_json(bad)
    assert BIT_GENERATORS[:2] == ('PCG64', 'PCG64DXSM')


def test_a_particle_on_the_upper_wall_maps_exactly_to_the_upper_bound():
    # For this box low + 1.0 * (high - low) rounds to one ulp above high.
    low, high = 357.79519670907024, 934.0435159562497
    assert low + 1.0 * (high - low) > high
    solver = SwarmOptimizer([[low, high]], generations=2, particles=1,
                            rng=np.random.default_rng(0))
    state = solver_to_json(solver)
    state['positions'] = [[1.0]]
    assert solver_from_json(state).ask()[0, 0] == high


def test_a_particle_that_lands_exactly_on_a_wall_keeps_its_velocity():
    # PSO (velocity scale 1) with a velocity limit of 1/4: from 1/4 and 3/4 a full step lands
    # exactly on 0 and 1, which is inside the box, so the velocity is not zeroed.
    solver = SwarmOptimizer([[0.0, 1.0], [0.0, 1.0]], variant='pso', generations=3,
                            particles=1, rng=np.random.default_rng(0),
                            options=SwarmOptions(vmax_fraction=0.25))
    state = solver_to_json(solver)
    state.update(positions=[[0.25, 0.75]], velocities=[[-10.0, 10.0]],
                 personal_best_positions=[[0.25, 0.75]], personal_best_fitness=[1.0],
                 global_best_position=[0.25, 0.75], global_best_fitness=1.0)
    solver = solver_from_json(state)
    solver.tell([2.0])
    moved = solver_to_json(solver)
    assert moved['positions'] == [[0.0, 1.0]]
    assert moved['velocities'] == [[-0.25, 0.25]]


def test_minimize_uses_the_particles_it_is_given():
    result = minimize(lambda x: float(np.sum(x ** 2)), BOX, generations=2, particles=4, rng=3)
    assert result.nfev == 8 and result.nit == 2
    assert all(record.positions.shape == (4, 2) for record in result.history)
