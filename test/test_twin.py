"""The offline twin: table-side metrics, the table objective, reproducible measurement noise."""

import dataclasses

import numpy as np
import pytest

from contour_eval.metrics import evaluate_contour
from xy_tune.offline_run import tune
from xy_tune.twin import TwinObjective, evaluate_gains
from servo_axis_sim.table_config import load_table_config
from servo_axis_sim.trajectory import CircleTrajectory

GAINS = np.array([[460.0, 0.03, 0.6, 460.0, 0.04, 0.56],
                  [300.0, 0.04, 0.3, 350.0, 0.045, 0.4],
                  [500.0, 0.05, 0.9, 480.0, 0.055, 1.0]])


@pytest.fixture(scope='module')
def small_table():
    table = load_table_config()
    return dataclasses.replace(table, trajectory=CircleTrajectory(radius=2.0, feed=2400.0,
                                                                  lead_in_time=0.1))


@pytest.fixture(scope='module')
def noisy_table(small_table):
    return dataclasses.replace(
        small_table, x=dataclasses.replace(small_table.x, measurement_noise=2e-5),
        y=dataclasses.replace(small_table.y, measurement_noise=2e-5))


def test_table_metrics_are_those_of_the_table_position(small_table):
    evaluation = evaluate_gains(small_table, GAINS, settle_time=0.05)
    run = evaluation.run
    table = evaluate_contour(run.x_ref, run.y_ref, run.x_table, run.y_table, run.center,
                             run.radius)
    np.testing.assert_array_equal(evaluation.table_metrics.contour_error_max,
                                  table.contour_error_max)
    # The table is read by a 50 nm scale, the feedback by the 9.5 nm motor encoder.
    np.testing.assert_array_equal(run.x_table, 5e-5 * np.round(run.x_table / 5e-5))
    assert not np.allclose(evaluation.table_metrics.fitness, evaluation.metrics.fitness)
    on_table = evaluate_gains(small_table, GAINS, settle_time=0.05, objective='table')
    np.testing.assert_array_equal(on_table.fitness, evaluation.table_metrics.fitness)
    np.testing.assert_array_equal(evaluation.fitness, evaluation.metrics.fitness)
    with pytest.raises(ValueError, match='objective'):
        evaluate_gains(small_table, GAINS, objective='ballbar')


def test_measurement_noise_does_not_depend_on_how_evaluations_are_batched(noisy_table):
    whole = TwinObjective(noisy_table, settle_time=0.05, seed=4)
    split = TwinObjective(noisy_table, settle_time=0.05, seed=4)
    at_once = whole(GAINS)
    one_by_one = np.concatenate([split(GAINS[:1]), split(GAINS[1:])])
    np.testing.assert_array_equal(at_once, one_by_one)
    other_seed = TwinObjective(noisy_table, settle_time=0.05, seed=5)(GAINS)
    assert not np.array_equal(at_once, other_seed)
    quiet = TwinObjective(dataclasses.replace(
        noisy_table, x=dataclasses.replace(noisy_table.x, measurement_noise=0.0),
        y=dataclasses.replace(noisy_table.y, measurement_noise=0.0)), settle_time=0.05)(GAINS)
    # The noise enters the loop (through kpp) and the measured error alike.
    assert np.all(at_once != quiet)


def test_a_noisy_offline_run_is_reproducible(noisy_table):
    options = dict(algorithm='ipso', generations=3, particles=3, seed=2, params_file=None)
    first = tune(noisy_table, out=None, **options)
    second = tune(noisy_table, out=None, **options)
    assert first['history'] == second['history']
    assert first['best'] == second['best']
