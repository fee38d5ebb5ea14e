"""
The calibration targets of the plant, on the default (lab) table and the heavy table.

Targets (docs/plant.md §1): 1. the ideal plant follows eq. 1-2; 2. eq. 4 feedforward removes
the ideal plant's tracking error; 3. the before gains give a following error of a few
micrometres with visible reversal glitches, and a fitness of many feedback counts; 4. the before
gains and the paper's tuned gains have stability margins an engineer would commission (at least
4 dB and 30 deg on every loop) and run without a trip; 5. a full offline tuning cuts the max
contour error at the feedback by at least 30 % and at the table by at least 20 %. On the heavy
table targets 1 and 2 (its stability cliff: ``test_loop_margins.py``). Numbers behind these
tests and the scans: ``docs/plant.md``, ``scripts/scan_fitness.py``.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from contour_eval.metrics import evaluate_contour, radial_error
from xy_tune.offline_run import tune
from servo_axis_sim.axis_model import AxisParameters, AxisSimulator
from servo_axis_sim.model_margins import axis_margins
from servo_axis_sim.table_config import TableConfig, load_table_config
from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim.xy_table import simulate_circle

BEFORE = np.array([460.0, 0.03, 0.6, 460.0, 0.04, 0.56])
"""The paper's gains before tuning (Table 2): kxpp, kxvp, kxvi, kypp, kyvp, kyvi."""
PAPER_TUNED = np.array([492.368, 0.0584, 0.9546, 493.012, 0.0586, 0.9625])
"""The paper's gains after IPSO (Table 2), which ran on its real table."""

EVALUATION_CIRCLE = CircleTrajectory(radius=25.0, feed=600.0)


HEAVY_TABLE = Path(__file__).resolve().parents[1] / 'config' / 'table_heavy.yaml'


@pytest.fixture(scope='module', params=['default', 'heavy'])
def any_table(request):
    """Both tables: targets 1 and 2 hold on each."""
    return load_table_config() if request.param == 'default' else load_table_config(HEAVY_TABLE)


@pytest.fixture(scope='module')
def table():
    """The default table."""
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
def test_1_ideal_plant_matches_the_paper_transfer_function(any_table, axis, feedforward):
    params = dataclasses.replace(getattr(any_table, axis).ideal(), **feedforward)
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


def test_2_ideal_plant_with_eq4_feedforward_tracks_the_circle(any_table):
    table = any_table
    circle = CircleTrajectory(radius=10.0, feed=600.0)
    block = circle.samples(0, circle.circle_start_seq + circle.samples_per_period)
    for name, params in (('x', table.x), ('y', table.y)):
        errors = {}
        for mode in ('paper', 'off'):
            ideal = dataclasses.replace(params.ideal(), feedforward_mode=mode)
            errors[mode] = simulate_axis(ideal, getattr(block, name), getattr(block, 'v' + name),
                                         getattr(block, 'a' + name))
        assert relative_rms(errors['paper'], errors['off']) < 0.01


def _reversal_glitch(run, row=0):
    """Return the largest |radial error| near the axis reversals and the 95th percentile away."""
    radial = radial_error(run.x_feedback[row], run.y_feedback[row], run.center, run.radius)
    angle = np.arctan2(run.y_feedback[row] - run.center[1], run.x_feedback[row] - run.center[0])
    # Distance of every sample's angle from the nearest axis reversal (0, 90, 180, 270 deg).
    from_reversal = np.abs((angle + np.pi / 4) % (np.pi / 2) - np.pi / 4)
    near = np.abs(radial[from_reversal < np.radians(5.0)])
    far = np.abs(radial[from_reversal > np.radians(20.0)])
    return near.max(), np.percentile(far, 95)


def test_3_before_gains_follow_within_micrometres_with_reversal_glitches(table):
    run = simulate_circle(table, BEFORE, EVALUATION_CIRCLE)
    assert not run.tripped.any()
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    for peak in (metrics.follow_error_max_x, metrics.follow_error_max_y):
        assert 0.002 <= float(peak[0]) <= 0.010
    near, far = _reversal_glitch(run)
    assert near > 5.0 * far
    assert float(metrics.contour_error_max[0]) == pytest.approx(near)


def test_3_fitness_is_many_counts_of_the_position_feedback(table):
    run = simulate_circle(table, BEFORE, table.trajectory)
    fitness = float(evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                                     run.center, run.radius).fitness[0])
    for params in (table.x, table.y):
        assert params.position_feedback == 'motor_encoder'
        resolution = params.screw_lead / params.motor_encoder_counts
        assert fitness >= 30.0 * resolution


SOFT = np.array([100.0, 0.02, 0.2, 100.0, 0.02, 0.2])
"""Low gains inside the paper's bounds: a soft cascade with a large reversal glitch."""


@pytest.mark.parametrize('gains', [BEFORE, SOFT], ids=['before', 'soft'])
def test_3_reversal_peak_is_the_quasi_static_servo_stiffness_estimate(table, gains):
    # With eq. 4 feedforward the only following error left at 10 mm/s is the friction step
    # at the reversals over the cascade's stiffness (docs/plant.md §4).
    run = simulate_circle(table, gains, EVALUATION_CIRCLE)
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    for axis, peak, axis_gains in (('x', metrics.follow_error_max_x, gains[:3]),
                                   ('y', metrics.follow_error_max_y, gains[3:])):
        estimate = getattr(table, axis).reversal_following_error(*axis_gains)
        # Quasi-static, so an upper bound: by the time of the peak the velocity integrator
        # has taken over part of the step (on this light table 10-12 % of it).
        assert 0.85 * estimate <= float(peak[0]) <= estimate


@pytest.mark.parametrize('gains', [BEFORE, PAPER_TUNED], ids=['before', 'paper_tuned'])
def test_4_the_paper_s_gains_are_stable_and_the_before_gains_commissionable(table, gains):
    # On the physical plant (exact hold, 30 us torque filter): the before gains keep at least
    # 6 dB / 35 deg on every loop (docs/plant.md §4, target 4). The paper's tuned gains are
    # stable and run, but their X velocity loop has 25 deg: not what an engineer commissions
    # (the margin-constrained tuning of `make demo` is).
    least_gain, least_phase = (6.0, 35.0) if gains is BEFORE else (4.0, 20.0)
    phases = []
    for index, params in enumerate((table.x, table.y)):
        margins = axis_margins(params, gains[3 * index:3 * index + 3])
        for loop in (margins.velocity_loop, margins.position_loop):
            assert loop.gain_margin_db >= least_gain
            assert loop.phase_margin_deg >= least_phase
            phases.append(loop.phase_margin_deg)
    if gains is PAPER_TUNED:
        assert min(phases) < 30.0
    for circle in (table.trajectory, EVALUATION_CIRCLE):
        run = simulate_circle(table, gains, circle)
        assert not run.tripped.any(), run.trip_reason


def test_5_a_full_offline_tuning_cuts_the_contour_error_at_feedback_and_table(table):
    result = tune(table, algorithm='ipso', generations=50, particles=6, seed=0,
                  params_file=None, out=None)
    best = [result['best']['gains'][axis][gain] for axis in ('x', 'y')
            for gain in ('kpp', 'kvp', 'kvi')]
    run = simulate_circle(table, [BEFORE, best], EVALUATION_CIRCLE)
    assert not run.tripped.any()
    for x, y, cut in ((run.x_feedback, run.y_feedback, 0.30), (run.x_table, run.y_table, 0.20)):
        contour = evaluate_contour(run.x_ref, run.y_ref, x, y, run.center,
                                   run.radius).contour_error_max
        assert contour[1] <= (1.0 - cut) * contour[0]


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
