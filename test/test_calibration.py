"""The five calibration targets of the plant (issue 3), on the default table.

Numbers behind these tests and the full scan: ``docs/plant.md``, ``scripts/scan_fitness.py``.
"""

import dataclasses

import numpy as np
import pytest
from scipy import signal

from contour_eval.metrics import evaluate_contour, radial_error
from servo_axis_sim.axis_model import AxisParameters, AxisSimulator
from servo_axis_sim.table_config import TableConfig, load_table_config
from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim.xy_table import simulate_circle

BEFORE = np.array([460.0, 0.03, 0.6, 460.0, 0.04, 0.56])
"""The paper's gains before tuning (Table 2): kxpp, kxvp, kxvi, kypp, kyvp, kyvi."""
CORNER = np.array([500.0, 0.06, 1.0, 500.0, 0.06, 1.0])
"""All gains at the maxima of the paper's bounds (Table 1)."""
GOOD_FITNESS = np.array([500.0, 0.045, 1.0, 500.0, 0.05, 1.0])
"""Near the best eq. 11 fitness on the R = 10 mm tuning circle (scripts/scan_fitness.py)."""
GOOD_CONTOUR = np.array([500.0, 0.045, 0.0, 500.0, 0.05, 0.0])
"""Near the smallest max contour error on the R = 25 mm circle (scripts/scan_fitness.py)."""

EVALUATION_CIRCLE = CircleTrajectory(radius=25.0, feed=600.0)


@pytest.fixture(scope='module')
def table():
    return load_table_config()


def paper_transfer_function(params: AxisParameters) -> signal.TransferFunction:
    """Return eq. 1-2, command to feedback, of an axis with its gains and feedforward."""
    return signal.TransferFunction(*params.paper_transfer_function())


def simulate_axis(params: AxisParameters, x, v, a):
    sim = AxisSimulator(params)
    sim.reset(x[0])
    return sim.run(x, v, a).following_error[0]


def relative_rms(difference, reference):
    return np.sqrt(np.mean(difference ** 2)) / np.sqrt(np.mean(reference ** 2))


@pytest.mark.parametrize('feedforward', [dict(feedforward_mode='off'),
                                         dict(feedforward_mode='manual', kvf=0.5, kaf=0.0)])
@pytest.mark.parametrize('axis', ['x', 'y'])
def test_1_ideal_plant_matches_the_paper_transfer_function(table, axis, feedforward):
    params = dataclasses.replace(getattr(table, axis).ideal(), **feedforward)
    if params.feedforward_mode == 'manual':
        params = dataclasses.replace(params, kaf=0.5 * params.plant_constant())
    system = paper_transfer_function(params)
    # Step of 10 um at sample 1, 0.2 s; a step has no velocity or acceleration samples, so
    # the feedforward paths carry nothing.
    no_feedforward = dataclasses.replace(params, feedforward_mode='off')
    n = 200
    step = np.where(np.arange(n) >= 1, 0.01, 0.0)
    t = np.arange(n) * 1e-3
    _, response, _ = signal.lsim(paper_transfer_function(no_feedforward), step, t)
    error_sim = simulate_axis(no_feedforward, step, np.zeros(n), np.zeros(n))
    assert relative_rms(error_sim - (step - response), step - response) < 0.05
    # Circle R = 10 mm at 600 mm/min, one period after the lead-in.
    circle = CircleTrajectory(radius=10.0, feed=600.0)
    total = circle.circle_start_seq + circle.samples_per_period
    block = circle.samples(0, total)
    x, v, a = (getattr(block, name + axis) if name else getattr(block, axis)
               for name in ('', 'v', 'a'))
    t = np.arange(total) * 1e-3
    _, response, _ = signal.lsim(system, x - x[0], t)
    error_tf = (x - x[0]) - response
    error_sim = simulate_axis(params, x, v, a)
    # Target 1 asks for 5 %; the circle agrees to 1e-4 (docs/plant.md §4), so hold it to that
    # order and a regression of the drive's timing shows.
    assert relative_rms(error_sim - error_tf, error_tf) < 1e-3


def test_2_ideal_plant_with_eq4_feedforward_tracks_the_circle(table):
    circle = CircleTrajectory(radius=10.0, feed=600.0)
    block = circle.samples(0, circle.circle_start_seq + circle.samples_per_period)
    for params in (table.x, table.y):
        errors = {}
        for mode in ('paper', 'off'):
            ideal = dataclasses.replace(params.ideal(), feedforward_mode=mode)
            name = 'x' if params is table.x else 'y'
            errors[mode] = simulate_axis(ideal, getattr(block, name), getattr(block, 'v' + name),
                                         getattr(block, 'a' + name))
        assert relative_rms(errors['paper'], errors['off']) < 0.01


def test_3_before_gains_reversal_glitch_on_the_default_table(table):
    run = simulate_circle(table, BEFORE, EVALUATION_CIRCLE)
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    radial = radial_error(run.x_feedback[0], run.y_feedback[0], run.center, run.radius)
    angle = np.arctan2(run.y_feedback[0] - run.center[1], run.x_feedback[0] - run.center[0])
    # Distance of every sample's angle from the nearest axis reversal (0, 90, 180, 270 deg).
    from_reversal = np.abs((angle + np.pi / 4) % (np.pi / 2) - np.pi / 4)
    near = np.abs(radial[from_reversal < np.radians(5.0)])
    far = np.abs(radial[from_reversal > np.radians(20.0)])
    assert near.max() > 5.0 * np.percentile(far, 95)
    assert float(metrics.contour_error_max[0]) == pytest.approx(near.max())


SOFT = np.array([100.0, 0.02, 0.2, 100.0, 0.02, 0.2])
"""Low gains inside the paper's bounds: a soft cascade with a large reversal glitch."""


@pytest.mark.parametrize('gains', [BEFORE, SOFT], ids=['before', 'soft'])
def test_3_reversal_peak_is_the_quasi_static_servo_stiffness_estimate(table, gains):
    # Why target 3's 5-50 um cannot hold on this plant with eq. 4 feedforward: the only
    # following error left at 10 mm/s is the friction step at the reversals over the
    # cascade's stiffness (docs/plant.md §4), and the simulator agrees with that estimate.
    run = simulate_circle(table, gains, EVALUATION_CIRCLE)
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    for axis, peak, axis_gains in (('x', metrics.follow_error_max_x, gains[:3]),
                                   ('y', metrics.follow_error_max_y, gains[3:])):
        estimate = getattr(table, axis).reversal_following_error(*axis_gains)
        assert float(peak[0]) == pytest.approx(estimate, rel=0.1)


@pytest.mark.parametrize('variant', [{'transport_delay': True}, {'feedforward_mode': 'off'}])
def test_3_before_gains_following_error_in_the_order_of_the_paper(table, variant):
    # With eq. 4 feedforward and the stiff loops the paper's gains imply, the default table
    # follows within about 0.3 um (docs/plant.md). The paper's Fig. 4 magnitude (20-40 um)
    # is the lag of a 1 ms CNC-to-drive cycle (v * Ts) or of a loop without effective
    # feedforward (v / Kpp): both are reproduced here.
    varied = dataclasses.replace(table, x=dataclasses.replace(table.x, **variant),
                                 y=dataclasses.replace(table.y, **variant))
    run = simulate_circle(varied, BEFORE, EVALUATION_CIRCLE)
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    for peak in (metrics.follow_error_max_x, metrics.follow_error_max_y):
        assert 0.005 <= float(peak[0]) <= 0.050


def test_4_corner_of_the_bounds_is_not_the_best_point(table):
    # At kvp = 0.06 the velocity loop is unstable (its crossover is above the axial mode,
    # where the encoder sees only the motor-side inertia): the drive chatters between its
    # torque limits and the I2t monitor trips it, so the corner is not even feasible.
    run = simulate_circle(table, [CORNER, GOOD_FITNESS, BEFORE], table.trajectory)
    assert run.tripped.tolist() == [True, False, False]
    assert 'I2t overload' in run.trip_reason[0]
    fitness = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius).fitness
    assert fitness[1] <= fitness[2]


def test_5_best_gains_cut_max_contour_error_by_30_percent(table):
    run = simulate_circle(table, [BEFORE, GOOD_CONTOUR, GOOD_FITNESS], EVALUATION_CIRCLE)
    assert not run.tripped.any()
    contour = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius).contour_error_max
    assert contour[1] <= 0.7 * contour[0]
    assert contour[2] < contour[0]


def test_linear_scale_feedback_is_more_demanding(table):
    # Closing the position loop on the scale puts the axial mode inside it: the paper's
    # before gains are unstable there, low position gains are not (docs/plant.md).
    scale = TableConfig(x=dataclasses.replace(table.x, position_feedback='linear_scale'),
                        y=dataclasses.replace(table.y, position_feedback='linear_scale'))
    small = CircleTrajectory(radius=2.0, feed=600.0, lead_in_time=0.1)
    run = simulate_circle(scale, [BEFORE, [50.0, 0.06, 0.0] * 2], small, settle_time=0.2)
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    assert metrics.contour_error_max[0] > 10.0 * metrics.contour_error_max[1]
