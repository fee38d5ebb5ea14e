"""Pure-core tests of the X-Y circle simulation and of the table configuration file."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from servo_axis_sim.axis_model import AxisParameters, AxisSimulator
from servo_axis_sim.table_config import TableConfig, default_config_path, load_table_config
from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim import xy_table
from servo_axis_sim.xy_table import simulate_circle

SMALL_CIRCLE = CircleTrajectory(radius=1.0, feed=600.0, lead_in_time=0.05)
BEFORE = [460.0, 0.03, 0.6, 460.0, 0.04, 0.56]


@pytest.fixture(scope='module')
def table():
    return load_table_config()


def test_default_config_loads_and_y_is_heavier(table):
    assert default_config_path().name == 'table.yaml'
    assert table.y.total_inertia > table.x.total_inertia
    assert table.x.feedforward_mode == 'paper'
    assert (table.trajectory.radius, table.trajectory.feed) == (10.0, 600.0)


def test_node_and_core_defaults_are_the_x_axis_of_the_default_table(table):
    # `ros2 run servo_axis_sim axis_sim` without a params file simulates the table's X axis.
    assert AxisParameters() == table.x
    assert CircleTrajectory() == table.trajectory


def test_circle_run_shapes_and_window(table):
    run = simulate_circle(table, [BEFORE, BEFORE], SMALL_CIRCLE, settle_time=0.02, periods=2)
    n = 2 * SMALL_CIRCLE.samples_per_period
    assert run.x_ref.shape == (n,) and run.x_feedback.shape == (2, n)
    assert run.first_seq == SMALL_CIRCLE.circle_start_seq + 20
    block = SMALL_CIRCLE.samples(run.first_seq, n)
    np.testing.assert_array_equal(run.x_ref, block.x)
    np.testing.assert_array_equal(run.y_ref, block.y)
    np.testing.assert_array_equal(run.x_feedback[0], run.x_feedback[1])
    np.testing.assert_array_equal(run.y_following_error, run.y_ref - run.y_feedback)
    assert run.simulated_time == pytest.approx((run.first_seq + n) * 1e-3)
    assert not run.tripped.any() and run.trip_reason == ['', '']


def test_circle_run_equals_two_axis_simulators(table):
    gains = np.array([BEFORE, [300.0, 0.05, 0.0, 200.0, 0.02, 1.0]])
    run = simulate_circle(table, gains, SMALL_CIRCLE, settle_time=0.0)
    total = run.first_seq + SMALL_CIRCLE.samples_per_period
    block = SMALL_CIRCLE.samples(0, total)
    sim = AxisSimulator(table.y, batch_size=2)
    sim.set_gains(gains[:, 3:])
    sim.reset(SMALL_CIRCLE.start_point[1])
    trace = sim.run(block.y, block.vy, block.ay)
    np.testing.assert_array_equal(run.y_feedback, trace.feedback_position[:, run.first_seq:])


def test_the_axes_in_two_threads_give_exactly_what_they_give_one_after_the_other(
        table, monkeypatch):
    # With measurement noise and a tripping candidate: every array and reason bit for bit.
    noisy = TableConfig(x=dataclasses.replace(table.x, measurement_noise=1e-4,
                                              max_following_error=0.1, feedforward_mode='off'),
                        y=dataclasses.replace(table.y, measurement_noise=1e-4))
    gains = [BEFORE, [50.0, 0.02, 0.0] * 2]

    def run():
        return simulate_circle(noisy, gains, SMALL_CIRCLE, settle_time=0.02,
                               rng=np.random.default_rng(5))
    threaded = run()
    monkeypatch.setattr(xy_table, '_axis_threads', lambda: None)
    serial = run()
    assert serial.trip_reason == threaded.trip_reason and any(serial.trip_reason)
    for name in ('x_feedback', 'y_feedback', 'x_table', 'y_table', 'tripped'):
        np.testing.assert_array_equal(getattr(threaded, name), getattr(serial, name))


def test_trip_of_one_candidate_is_reported_per_axis(table):
    strict = dataclasses.replace(table.x, max_following_error=0.1, feedforward_mode='off')
    run = simulate_circle(TableConfig(x=strict, y=table.y), [BEFORE, [50.0, 0.02, 0.0] * 2],
                          SMALL_CIRCLE, settle_time=0.0)
    # Without feedforward the lag is about v/kpp: 0.2 mm at kpp = 50 1/s, 0.03 mm at 460.
    assert list(run.tripped) == [False, True]
    assert run.trip_reason[1] == 'x: following error above max_following_error'


def test_bad_gains_are_refused(table):
    with pytest.raises(ValueError, match='shape'):
        simulate_circle(table, [1.0, 2.0], SMALL_CIRCLE)
    with pytest.raises(ValueError, match='kvp'):
        simulate_circle(table, [460.0, 5.0, 0.6] * 2, SMALL_CIRCLE)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / 'table.yaml'
    path.write_text(text)
    return path


MINIMAL = """
/x/axis_sim:
  ros__parameters: {axis: 'x', kpp: 100}
/y/axis_sim:
  ros__parameters: {axis: 'y', table_mass: 250.0}
/trajectory:
  ros__parameters: {radius: 25.0, real_time_factor: 0.0, samples_per_message: 10,
                    publish_clock: true, max_blocks_in_flight: 4}
/contour_evaluator:
  ros__parameters: {anything: 1}
"""


def test_minimal_file_fills_defaults_and_ignores_node_only_keys(tmp_path):
    config = load_table_config(write(tmp_path, MINIMAL))
    assert config.x.kpp == 100.0 and isinstance(config.x.kpp, float)
    assert config.y.table_mass == 250.0
    assert config.y.kpp == AxisParameters().kpp
    assert config.trajectory.radius == 25.0


@pytest.mark.parametrize('old, new, message', [
    ('kpp: 100', 'kpp: 5000', r'node /x/axis_sim: kpp = 5000.0 is above its maximum'),
    ('kpp: 100', 'kpp: fast', r'node /x/axis_sim: kpp must be a number'),
    ('kpp: 100', 'kp: 100', r'/x/axis_sim: unknown parameter kp \(node /x/axis_sim\)'),
    ("axis: 'y',", "axis: 'x',", r'node /y/axis_sim: axis is'),
    ("axis: 'y',", 'axis: y,', r"axis is True, expected 'y' \(quote it"),
    ('radius: 25.0', 'radius: -1.0', r'node /trajectory: radius = -1.0 is below'),
    ('/y/axis_sim:', '/z/axis_sim:', r'no entry applies to node /y/axis_sim'),
])
def test_bad_files_are_refused_naming_file_node_and_parameter(tmp_path, old, new, message):
    path = write(tmp_path, MINIMAL.replace(old, new))
    with pytest.raises(ValueError, match=message) as error:
        load_table_config(path)
    assert str(path) in str(error.value)
