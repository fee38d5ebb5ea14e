"""
Margin-constrained tuning on the twin: ``xy_tune offline --min-gain-margin --min-phase-margin``.

The search box is the axis nodes' hard limits, where the unconstrained optimum sits on a
stability cliff: the screen must keep every candidate that runs, and the final gains, above
the limits, and cost the unsafe ones no circle.
"""


import numpy as np
import pytest

from xy_tune import cli, outputs
from ipso_tuner.margin_screen import measurement_seed
from ipso_tuner.tuner_config import hard_limit_bounds_section, load_tuner_config
from ipso_tuner.tuning_run import run_to_end
from xy_tune.twin import TwinObjective, TwinTuningObjective, table_margins
from ipso_tuner.run_log import read_result
from servo_axis_sim import frequency_response
from servo_axis_sim.axis_model import AxisSimulator
from servo_axis_sim.table_config import load_table_config
from servo_model.measurement import TUNING_MEASUREMENT
from test_reliability_resume import StopAfter, _comparable, _records
from test_xy_tune import small_circle  # noqa: F401 - the module-scoped fixture

LIMITS = ['--min-gain-margin', '6', '--min-phase-margin', '30']
LOOPS = ('velocity_loop', 'position_loop')


@pytest.fixture(scope='module')
def hard_box(small_circle, tmp_path_factory):  # noqa: F811 - the imported fixture
    """The small circle, searched over the axis nodes' whole gain ranges."""
    path = tmp_path_factory.mktemp('params') / 'hard_box.yaml'
    table = load_table_config(small_circle)
    path.write_text(small_circle.read_text()
                    + hard_limit_bounds_section({'x': table.x, 'y': table.y}))
    return path


def test_the_hard_box_is_every_gain_the_axis_nodes_admit(hard_box):
    # AxisParameters: kpp 1-1000 1/s, kvp 0.001-0.1 V*s/mm, kvi 0-5 V/mm.
    for bounds in load_tuner_config(hard_box).bounds.values():
        assert (bounds.kpp, bounds.kvp, bounds.kvi) == ((1.0, 1000.0), (0.001, 0.1),
                                                        (0.0, 5.0))


def _run(params_file, out, *extra, generations=4, particles=5):
    return cli.main(['offline', '--generations', str(generations), '--particles',
                     str(particles), '--seed', '2', '--no-figures', '--params-file',
                     str(params_file), '--out', str(out), *extra])


def _margin(value):
    # "inf": no crossover (meets any limit); null: not read (below any limit).
    return float('nan') if value is None else float(value)


def _meets(margins, gain_db=6.0, phase_deg=30.0):
    return all(_margin(m[loop]['gain_margin_db']) >= gain_db
               and _margin(m[loop]['phase_margin_deg']) >= phase_deg
               for m in margins.values() for loop in LOOPS)


def test_unsafe_candidates_never_run_and_every_run_one_and_the_best_meet_the_limits(
        hard_box, tmp_path):
    assert _run(hard_box, tmp_path / 'safe', *LIMITS) == 0
    assert _run(hard_box, tmp_path / 'free') == 0
    records = _records(tmp_path / 'safe')
    unsafe = [r for r in records if r['status'] == 'unsafe']
    ran = [r for r in records if r['status'] != 'unsafe']
    assert unsafe and ran
    for record in unsafe:
        assert record['fitness_mm'] is None and record['window_id'] == 0
        assert record['reason'].startswith('predicted margins below the limits: ')
        assert not _meets(record['predicted_margins'])
    assert all(_meets(r['predicted_margins']) for r in ran)
    # Against the model of the physical plant, independent of the measurement: nothing that
    # ran tripped, and with the screen's guard band (0.5 dB, 2 deg by default) every candidate
    # that ran holds the limits themselves on it.
    assert all(r['status'] == 'ok' for r in ran), [r['reason'] for r in ran]
    for record in ran:
        gains = [record['gains'][axis][g] for axis in 'xy' for g in ('kpp', 'kvp', 'kvi')]
        modelled = table_margins(load_table_config(hard_box), gains)
        assert _meets(modelled), (gains, modelled)
    result = read_result(tmp_path / 'safe')
    assert result['margin_limits'] == {'min_gain_margin_db': 6.0, 'min_phase_margin_deg': 30.0,
                                       'margin_guard_db': 0.5, 'margin_guard_deg': 2.0}
    assert _meets(result['best']['predicted_margins'], 6.5, 32.0)
    check = result['best']['margin_check']
    assert check['holds'] is True
    assert check['phase_margin_slack_deg'] >= 0.0 and check['gain_margin_slack_db'] >= 0.0
    # Without the screen this box's best is on the cliff: below the limits.
    free = read_result(tmp_path / 'free')
    assert not _meets({axis: free['best']['margins'][axis] for axis in 'xy'})
    assert all(r['predicted_margins'] is None for r in _records(tmp_path / 'free'))
    # Machine time: both axes' measurement, then one circle per candidate that ran.
    per_circle = free['simulated_time_s'] / free['evaluations']
    measurement = 2 * TUNING_MEASUREMENT.samples(8) * 1e-3
    assert result['simulated_time_s'] == pytest.approx(measurement + len(ran) * per_circle,
                                                       rel=1e-9)
    history = [p['status'] for generation in result['history'] for p in generation['particles']]
    assert history.count('unsafe') == len(unsafe)


def test_limits_no_candidate_reaches_leave_the_search_as_it_was(
        small_circle, tmp_path):  # noqa: F811
    assert _run(small_circle, tmp_path / 'loose', '--min-gain-margin', '1', '--min-phase-margin',
                '5') == 0
    assert _run(small_circle, tmp_path / 'free') == 0
    loose, free = _records(tmp_path / 'loose'), _records(tmp_path / 'free')
    for record in loose:
        assert record.pop('predicted_margins') is not None
    assert loose == [{k: v for k, v in r.items() if k != 'predicted_margins'} for r in free]


@pytest.mark.parametrize('stop_after', [2])
def test_a_constrained_run_resumes_bit_for_bit(hard_box, tmp_path, monkeypatch, stop_after):
    whole, resumed = tmp_path / 'whole', tmp_path / 'resumed'
    assert _run(hard_box, whole, *LIMITS) == 0
    assert _run(hard_box, tmp_path / 'again', *LIMITS) == 0
    assert _records(tmp_path / 'again') == _records(whole)
    monkeypatch.setattr(outputs, 'ProgressBar', lambda total: StopAfter(total, stop_after))
    assert _run(hard_box, resumed, *LIMITS) == 130
    monkeypatch.undo()
    assert cli.main(['offline', '--resume', str(resumed), '--no-figures',
                     '--params-file', str(hard_box)]) == 0
    assert _records(resumed) == _records(whole)
    assert _comparable(resumed) == {**_comparable(whole), 'resumed': 1}


def test_axes_whose_own_gains_are_below_the_limits_are_refused_before_anything_is_written(
        small_circle, tmp_path, capsys):  # noqa: F811
    # The default gains have 45-47 deg of velocity-loop phase margin.
    assert _run(small_circle, tmp_path / 'run', '--min-phase-margin', '60') == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("xy_tune offline: error: the axes' gains are below the margin "
                            'limits on the measured plants (x velocity loop ')
    assert '\n' not in error
    assert not (tmp_path / 'run').exists()


@pytest.mark.parametrize('mode', ['offline', 'online'])
@pytest.mark.parametrize('arguments, message', [
    (['--min-phase-margin', '89.5'], 'min_phase_margin_deg = 89.5 is above its maximum 89.0'),
    (['--min-gain-margin', '70'], 'min_gain_margin_db = 70.0 is above its maximum 60.0'),
    (['--min-gain-margin', '-3'], 'must be'),
])
def test_limits_out_of_the_tuner_s_range_are_refused_in_one_line_before_anything_starts(
        small_circle, tmp_path, capsys, mode, arguments, message):  # noqa: F811
    try:
        code = cli.main([mode, '--params-file', str(small_circle), '--out',
                         str(tmp_path / 'run'), *arguments])
    except SystemExit as exit_:  # argparse's refusal of the value
        code = exit_.code
    assert code == 2
    # One line saying why (argparse puts its usage above it).
    assert message in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / 'run').exists()


def test_resume_keeps_the_run_s_limits(tmp_path, capsys):
    with pytest.raises(SystemExit) as refusal:
        cli.main(['offline', '--resume', str(tmp_path), *LIMITS])
    assert refusal.value.code == 2
    assert 'keeps the run\'s margin limits' in capsys.readouterr().err


def _axis_gains(message):
    return (message.gains.kpp, message.gains.kvp, message.gains.kvi)


@pytest.mark.graph
def test_online_no_unsafe_candidate_s_gains_ever_reach_an_axis(hard_box, tmp_path):
    from xy_tune.bag_recorder import read_bag

    out, bag = tmp_path / 'run', tmp_path / 'bag'
    assert cli.main(['online', '--fast', '--generations', '3', '--particles', '4',
                     '--seed', '2', '--no-figures', '--params-file', str(hard_box),
                     '--out', str(out), '--record', str(bag), *LIMITS]) == 0
    records = _records(out)
    unsafe = [r for r in records if r['status'] == 'unsafe']
    assert unsafe and any(r['status'] == 'ok' for r in records)
    assert all(_meets(r['predicted_margins']) for r in records if r['status'] != 'unsafe')
    messages = read_bag(bag, topics=['/x/axis_feedback', '/y/axis_feedback',
                                     '/evaluation_record'])
    only_unsafe = 0
    for axis in 'xy':
        ran = {_axis_gains(m) for _, m in messages[f'/{axis}/axis_feedback']}
        allowed = {tuple(r['gains'][axis][g] for g in ('kpp', 'kvp', 'kvi'))
                   for r in records if r['status'] != 'unsafe'}
        # An axis runs only with gains of candidates that were screened safe (or the
        # initial ones); the gains of an unsafe candidate (one axis may share them with a
        # safe one at a corner of the box) never.
        never = {tuple(r['gains'][axis][g] for g in ('kpp', 'kvp', 'kvi'))
                 for r in unsafe} - allowed
        assert ran <= allowed and not ran & never
        only_unsafe += len(never)
    assert only_unsafe > 0
    published = [(m.evaluation, m.status, m.window_id) for _, m in messages['/evaluation_record']]
    assert [(e, s) for e, s, _ in published if s == 3] == \
        [(r['evaluation'], 3) for r in unsafe]
    assert all(w == 0 for _, s, w in published if s == 3)
    result = read_result(out)
    assert result['margin_limits'] == {'min_gain_margin_db': 6.0, 'min_phase_margin_deg': 30.0,
                                       'margin_guard_db': 0.5, 'margin_guard_deg': 2.0}
    assert _meets(result['best']['predicted_margins'], 6.5, 32.0)
    assert result['best']['margin_check']['holds'] is True
    # The machine time counts both axes' measurements (64 periods of 0.512 s each).
    assert result['simulated_time_s'] > 2 * TUNING_MEASUREMENT.samples(8) * 1e-3


@pytest.mark.graph
def test_online_axes_whose_gains_are_below_the_limits_end_the_run_with_the_reason(
        small_circle, tmp_path, capfd):  # noqa: F811
    out = tmp_path / 'run'
    assert cli.main(['online', '--fast', '--generations', '2', '--particles', '2',
                     '--no-figures', '--params-file', str(small_circle), '--out', str(out),
                     '--min-phase-margin', '60']) == 1
    error = capfd.readouterr().err.strip().splitlines()[-1]
    assert "the axes' gains are below the margin limits on the measured plants (x velocity " \
           'loop' in error
    assert '--resume' not in error  # nothing was evaluated: nothing to continue
    result = read_result(out)
    assert result['outcome'] == 'aborted' and result['evaluations'] == 0
    # The axes were measured (their machine time counted: 2 x 64 periods of 0.512 s) and
    # keep their own gains.
    assert result['simulated_time_s'] == pytest.approx(2 * TUNING_MEASUREMENT.samples(8) * 1e-3)
    assert result['final']['source'] == 'initial'


@pytest.mark.graph
def test_online_a_measurement_whose_goal_answer_is_lost_still_gives_its_result(
        small_circle, tmp_path, capfd, monkeypatch):  # noqa: F811
    # The axis runs the measurement, its answer to the goal never arrives; its feedback shows
    # it runs, and the result is asked for by the goal's id.
    from interfaces_msgs.action import MeasureFrequencyResponse
    from graph_client import lose_goal_answers
    from xy_tune_common import goals

    monkeypatch.setattr(goals, 'GOAL_ANSWER_GRACE_S', 0.2)
    lose_goal_answers(monkeypatch, MeasureFrequencyResponse.Goal)
    out = tmp_path / 'run'
    # The run of the test above: it ends on the measured margins, which it cannot have without
    # both measurements' results.
    assert cli.main(['online', '--fast', '--generations', '2', '--particles', '2',
                     '--no-figures', '--params-file', str(small_circle), '--out', str(out),
                     '--min-phase-margin', '60']) == 1
    error = capfd.readouterr().err.strip().splitlines()[-1]
    assert "the axes' gains are below the margin limits on the measured plants" in error
    result = read_result(out)
    assert result['simulated_time_s'] == pytest.approx(2 * TUNING_MEASUREMENT.samples(8) * 1e-3)


def test_offline_measures_each_axis_with_the_test_signal_the_online_goal_asks_for(monkeypatch):
    # Online, the tuner sends measurement_seed(seed, axis) in the axis node's goal and the node
    # builds its DriveMeasurement with default_rng(goal.seed); offline must excite the same.
    excitations = []

    class Recording(frequency_response.DriveMeasurement):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            excitations.append(self.excitation)
    monkeypatch.setattr(frequency_response, 'DriveMeasurement', Recording)
    table = load_table_config()
    run_to_end(TwinTuningObjective(TwinObjective(table)).measure_axes(5))
    monkeypatch.undo()
    for axis, offline in zip(('x', 'y'), excitations, strict=True):
        params = getattr(table, axis)
        online = frequency_response.DriveMeasurement(
            AxisSimulator(params), 0.0, rng=np.random.default_rng(measurement_seed(5, axis)),
            **TUNING_MEASUREMENT.as_kwargs(params))
        np.testing.assert_array_equal(offline, online.excitation)
    assert len({measurement_seed(seed, axis) for seed in range(4) for axis in 'xy'}) == 8
