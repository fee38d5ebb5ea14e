"""``xy_tune``: online (in-process and as processes), offline, evaluate, on short runs."""

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from graph_client import lose_goal_answers
from interfaces_msgs.action import Tune
from interfaces_msgs.msg import AxisFeedback, EvaluationRecord
from xy_tune import cli
from xy_tune.outputs import FAST_SAMPLES_PER_MESSAGE
from ipso_tuner.tuner_config import TunerSettings
from xy_tune.tuned_params import with_entry_values
from ipso_tuner.run_log import read_result
from xy_tune_common.names import GAIN_NAMES

ROOT = Path(__file__).resolve().parents[1]
SHORT = ['--generations', '3', '--particles', '3', '--seed', '7', '--no-figures']


@pytest.fixture(scope='module')
def small_circle(tmp_path_factory) -> Path:
    """The default table on a small, fast circle (R = 2 mm, 2400 mm/min: 0.31 s period)."""
    path = tmp_path_factory.mktemp('params') / 'small.yaml'
    path.write_text(with_entry_values((ROOT / 'config' / 'table.yaml').read_text(),
                                      '/**/trajectory', {'radius': 2.0, 'feed': 2400.0}))
    return path


@pytest.fixture(scope='module')
def soft_start(small_circle, tmp_path_factory) -> Path:
    """The small circle, with the axes starting at kpp = 100 1/s: a candidate beats them."""
    text, count = re.subn(r'(?m)^(    kpp: )[0-9.]+', r'\g<1>100.0', small_circle.read_text())
    assert count == 2
    path = tmp_path_factory.mktemp('params') / 'soft_start.yaml'
    path.write_text(text)
    return path


def _check_run_directory(out: Path, generations: int = 3, particles: int = 3) -> dict:
    result = read_result(out)
    lines = (out / 'evaluations.jsonl').read_text().splitlines()
    records = [json.loads(line) for line in lines]
    # One evaluation of the initial gains (generation 0), then N x L candidates.
    assert result['evaluations'] == len(records) == 1 + generations * particles
    assert [r['evaluation'] for r in records] == list(range(1, len(records) + 1))
    assert len(result['history']) == generations
    assert [h['generation'] for h in result['history']] == list(range(1, generations + 1))
    assert all(len(h['particles']) == particles for h in result['history'])
    # Initial: the first evaluation; best: the lowest feasible fitness of all, the initial one
    # included (a best that is always <= the initial would hold for any choice).
    keys = ('gains', 'fitness_mm', 'evaluation')
    best = min((r for r in records if r['status'] == 'ok'), key=lambda r: r['fitness_mm'])
    for which, record in (('initial', records[0]), ('best', best)):
        assert {key: result[which][key] for key in keys} == {key: record[key] for key in keys}
    for axis in ('x', 'y'):
        for gain, (low, high) in result['bounds'][axis].items():
            for record in records[1:]:
                assert low <= record['gains'][axis][gain] <= high
    return result


def test_offline_tuning_writes_a_consistent_run_directory(small_circle, tmp_path):
    out = tmp_path / 'offline'
    assert cli.main(['offline', *SHORT, '--params-file', str(small_circle),
                     '--out', str(out)]) == 0
    result = _check_run_directory(out)
    assert result['mode'] == 'offline'
    assert result['algorithm'] == 'ipso'


def test_an_offline_run_without_figures_never_imports_matplotlib(small_circle, tmp_path):
    # --no-figures is the fast path: the report page drew its search-space figure anyway
    # (matplotlib's import and the figure: 1.1-1.5 s of a 4.9-5.4 s offline run).
    out = tmp_path / 'run'
    arguments = ['offline', *SHORT, '--params-file', str(small_circle), '--out', str(out)]
    script = ('import sys; from xy_tune import cli; '
              f'code = cli.main({arguments!r}); '
              'print("matplotlib" in sys.modules); sys.exit(code)')
    completed = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                               timeout=300, check=False)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip().splitlines()[-1] == 'False'
    assert 'Not drawn: the run had --no-figures' in (out / 'report.html').read_text()


@pytest.mark.graph
def test_real_time_as_processes_holds_the_stream(small_circle, tmp_path):
    # 10 samples per message at 1 kHz, each node its own process (in one process real time
    # is refused, test_reliability_inputs.py): every evaluation is ok.
    out = tmp_path / 'real_time'
    assert cli.main(['online', '--generations', '1', '--particles', '2', '--seed', '4',
                     '--real-time-factor', '1', '--processes', '--no-figures',
                     '--params-file', str(small_circle), '--out', str(out)]) == 0
    result = read_result(out)
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    assert result['outcome'] == 'succeeded' and result['graph'] == 'processes'
    assert len(records) == result['evaluations'] == 3
    assert [r['status'] for r in records] == ['ok'] * 3, [r['reason'] for r in records]


def test_a_lost_answer_to_the_tune_goal_is_recovered_from_the_goal_s_feedback(
        small_circle, tmp_path, monkeypatch):
    # The tuner runs the goal, its feedback arrives, its answer never does.
    lose_goal_answers(monkeypatch, Tune.Goal)
    out = tmp_path / 'run'
    assert cli.main(['online', '--fast', '--generations', '1', '--particles', '2',
                     '--seed', '4', '--no-figures', '--params-file', str(small_circle),
                     '--out', str(out)]) == 0
    result = read_result(out)
    assert result['outcome'] == 'succeeded' and result['evaluations'] == 3
    assert any('answer to the Tune goal was lost' in line for line in result['warnings'])


@pytest.fixture(scope='module')
def online_in_process(small_circle, tmp_path_factory) -> Path:
    """The run directory of a short online tuning in one process, in fast mode."""
    out = tmp_path_factory.mktemp('online') / 'run'
    assert cli.main(['online', *SHORT, '--params-file', str(small_circle),
                     '--out', str(out)]) == 0
    return out


def test_online_tuning_in_process_matches_the_offline_schedule(
        small_circle, online_in_process, tmp_path):
    online, offline = online_in_process, tmp_path / 'offline'
    assert cli.main(['offline', *SHORT, '--params-file', str(small_circle),
                     '--out', str(offline)]) == 0
    online_result = _check_run_directory(online)
    offline_result = _check_run_directory(offline)
    assert online_result['mode'] == 'online'
    assert online_result['graph'] == 'in-process'
    # The paper's schedule for N = 3 (docs/ipso.md), written out: w = 0.9 - 0.5 t/N,
    # c1 = 2.5 - 2 t/N, c2 = 0.5 + 2 t/N, vmax_scale = max(0.8 - (t/N)^1.2, 0.05).
    for run in (online_result, offline_result):
        fraction = np.arange(1, 4) / 3.0
        np.testing.assert_allclose([h['w'] for h in run['history']], 0.9 - 0.5 * fraction,
                                   rtol=1e-12)
        np.testing.assert_allclose([h['c1'] for h in run['history']], 2.5 - 2.0 * fraction,
                                   rtol=1e-12)
        np.testing.assert_allclose([h['c2'] for h in run['history']], 0.5 + 2.0 * fraction,
                                   rtol=1e-12)
        np.testing.assert_allclose([h['vmax_scale'] for h in run['history']],
                                   np.maximum(0.8 - fraction ** 1.2, 0.05), rtol=1e-12)
    # Same seed, same first generation: drawn before any fitness is known.
    np.testing.assert_array_equal(
        [[p['gains'][a][g] for a in 'xy' for g in ('kpp', 'kvp', 'kvi')]
         for p in online_result['history'][0]['particles']],
        [[p['gains'][a][g] for a in 'xy' for g in ('kpp', 'kvp', 'kvi')]
         for p in offline_result['history'][0]['particles']])
    # Both are the same optimizer throughout: fed the fitness values each run recorded, a
    # fresh one with the seed and the params file's options asks exactly the candidates that
    # run evaluated (the later generations differ between the runs, the fitness does).
    for out in (online, offline):
        asked, recorded = _replay(out, small_circle)
        np.testing.assert_array_equal(asked, recorded)


def _replay(out, params_file):
    """Feed a run's recorded fitness values to a fresh optimizer; return (asked, recorded)."""
    from xy_tune_common.gains import GainBounds, bounds_matrix
    from ipso_tuner.swarm import SwarmOptimizer
    from ipso_tuner.tuner_config import load_tuner_config

    result = read_result(out)
    bounds = {axis: GainBounds(**{gain: tuple(pair) for gain, pair in gains.items()})
              for axis, gains in result['bounds'].items()}
    solver = SwarmOptimizer(bounds_matrix(bounds), variant=result['algorithm'],
                            generations=result['generations'], particles=result['particles'],
                            rng=np.random.default_rng(result['seed']),
                            options=load_tuner_config(params_file).options)
    asked, recorded = [], []
    for entry in result['history']:
        asked.append(solver.ask())
        recorded.append([[p['gains'][a][g] for a in 'xy' for g in GAIN_NAMES]
                         for p in entry['particles']])
        solver.tell([math.nan if p['fitness_mm'] is None else p['fitness_mm']
                     for p in entry['particles']])
    return np.array(asked), np.array(recorded)


@pytest.mark.graph
def test_online_tuning_with_one_process_per_node(small_circle, online_in_process, tmp_path):
    out = tmp_path / 'processes'
    command = [str(ROOT / 'install' / 'xy_tune' / 'lib' / 'xy_tune' / 'xy_tune'),
               'online', '--processes', *SHORT, '--params-file', str(small_circle),
               '--out', str(out)]
    completed = subprocess.run(command, capture_output=True, text=True, timeout=300,
                               env=dict(os.environ))
    assert completed.returncode == 0, completed.stdout + completed.stderr
    result = _check_run_directory(out)
    assert result['graph'] == 'processes'
    assert sorted(p.name for p in (out / 'node_logs').iterdir()) == [
        'contour_evaluator.log', 'ipso_tuner.log', 'trajectory.log', 'x_axis_sim.log',
        'y_axis_sim.log']
    # Fast mode paces the stream by the evaluator's demand, so the simulated table stands still
    # whenever the tuner works: the same run in one process has the very same samples, so the
    # same windows, fitness values and simulated time, whatever the processes' latencies.
    in_process = read_result(online_in_process)
    keys = ('gains', 'status', 'fitness_mm', 'contour_error_max_mm', 'window_id')
    assert [{key: json.loads(line)[key] for key in keys}
            for line in (out / 'evaluations.jsonl').read_text().splitlines()] == \
        [{key: json.loads(line)[key] for key in keys}
         for line in (online_in_process / 'evaluations.jsonl').read_text().splitlines()]
    assert result['simulated_time_s'] == in_process['simulated_time_s']
    # The count from the first window's first sample to the last one's last: each window
    # after the first adds its settle time and one period (the small circle's 314 samples).
    settle, period = TunerSettings().settle_samples, 314
    assert result['simulated_time_s'] == pytest.approx(
        (result['evaluations'] * (settle + period) - settle) * 1e-3, rel=1e-12)


def test_evaluate_writes_metrics_and_samples(tmp_path):
    out = tmp_path / 'evaluate'
    gains = ['460', '0.03', '0.6', '460', '0.04', '0.56']
    assert cli.main(['evaluate', '--gains', *gains, '--radius', '5', '--feed', '1200',
                     '--out', str(out)]) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    for key in ('fitness_mm', 'contour_error_max_mm', 'contour_error_rms_mm'):
        assert math.isfinite(metrics[key]) and metrics[key] > 0
    assert set(metrics['follow_error_max_mm']) == {'x', 'y'}
    assert metrics['plant_constant_E_V_s2_per_mm']['y'] > \
        metrics['plant_constant_E_V_s2_per_mm']['x']
    # Ground truth at the table beside the loop feedback: the table lags the motor encoder by
    # the screw's elastic lost motion, so its contour error is the larger one here.
    assert metrics['table']['contour_error_max_mm'] > metrics['contour_error_max_mm']
    assert set(metrics['table']['follow_error_max_mm']) == {'x', 'y'}
    for axis in ('x', 'y'):
        for loop in ('velocity_loop', 'position_loop'):
            margin = metrics['margins'][axis][loop]
            assert margin['gain_margin_db'] > 0.0 and margin['phase_margin_deg'] > 0.0
            assert margin['crossover_hz'] > 0.0
    samples = np.loadtxt(out / 'samples.csv', delimiter=',', skiprows=1)
    assert samples.shape[1] == 7
    radius = np.hypot(samples[:, 1], samples[:, 2])
    np.testing.assert_allclose(radius, 5.0, rtol=1e-9)
    # Table columns: the scale reading, within a few micrometres of the feedback.
    np.testing.assert_allclose(samples[:, 5:7], samples[:, 3:5], atol=0.01)
    assert not np.array_equal(samples[:, 5:7], samples[:, 3:5])


def test_a_malformed_params_file_fails_with_one_line(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/x/axis_sim:\n  ros__parameters:\n    kpp: -5.0\n')
    assert cli.main(['offline', *SHORT, '--params-file', str(bad),
                     '--out', str(tmp_path / 'out')]) == 2
    error = capsys.readouterr().err
    assert 'kpp' in error and 'Traceback' not in error


def test_evaluate_on_the_ideal_plant_matches_the_paper_transfer_function(tmp_path):
    from scipy import signal

    from servo_axis_sim.table_config import load_table_config
    from servo_axis_sim.trajectory import CircleTrajectory

    out = tmp_path / 'ideal'
    gains = [460.0, 0.03, 0.6, 460.0, 0.04, 0.56]
    assert cli.main(['evaluate', '--gains', *map(str, gains), '--plant', 'ideal',
                     '--feedforward', 'off', '--radius', '5', '--feed', '1200',
                     '--out', str(out)]) == 0
    samples = np.loadtxt(out / 'samples.csv', delimiter=',', skiprows=1)
    table = load_table_config()
    circle = CircleTrajectory(radius=5.0, feed=1200.0)
    first = int(round(samples[0, 0] / circle.sample_period))
    stream = circle.samples(0, first + len(samples))
    t = np.arange(first + len(samples)) * circle.sample_period
    for column, (axis, params) in enumerate((('x', table.x), ('y', table.y))):
        ideal = dataclasses.replace(params.ideal(), feedforward_mode='off',
                                    kpp=gains[3 * column], kvp=gains[3 * column + 1],
                                    kvi=gains[3 * column + 2])
        command = getattr(stream, axis)
        _, response, _ = signal.lsim(signal.TransferFunction(*ideal.paper_transfer_function()),
                                     command - command[0], t)
        expected = (command - command[0] - response)[first:]
        simulated = samples[:, 1 + column] - samples[:, 3 + column]
        difference = np.sqrt(np.mean((simulated - expected) ** 2))
        assert difference < 0.05 * np.sqrt(np.mean(expected ** 2))


def _stamp_ns(message) -> int:
    return message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec


def _triple(gains) -> tuple:
    return (gains.kpp, gains.kvp, gains.kvi)


def _nan_or(value):
    """Return a recorded float as evaluations.jsonl writes it: NaN as None."""
    return None if math.isnan(value) else value


CHECKED_STREAMS = ('/path_setpoint', '/x/axis_feedback', '/y/axis_feedback', '/contour_result',
                   '/evaluation_record', '/sample_demand', '/diagnostics')
"""The recorded topics :func:`_check_streams` compares with each other and the run directory."""


def _check_streams(messages: dict, records: list, sample_period: float = 0.001) -> None:
    """Check every recorded stream against the others and against evaluations.jsonl."""
    setpoints = [m for _, m in messages['/path_setpoint']]
    sizes = [len(m.x) for m in setpoints]
    # The stream is contiguous from sample 0, in order, each sample once.
    assert [m.first_seq for m in setpoints] == [0, *np.cumsum(sizes)[:-1]]
    # Full blocks, except the ones the stream paused after: they end on a demanded sample or
    # at the end of period 0, which is always published.
    demands = [m.last_seq for _, m in messages['/sample_demand']]
    shortened = [m.first_seq + len(m.x) - 1 for m in setpoints
                 if len(m.x) != FAST_SAMPLES_PER_MESSAGE]
    period_0_end = setpoints[0].circle_start_seq + setpoints[0].samples_per_period - 1
    assert shortened and set(shortened) <= {*demands, period_0_end}
    assert all(0 < size <= FAST_SAMPLES_PER_MESSAGE for size in sizes)
    for m in setpoints:
        assert _stamp_ns(m) == m.first_seq * 1_000_000
        assert (m.radius, m.sample_period) == (2.0, sample_period)
        # The feed rounded to a whole number of samples per period.
        assert m.feed == pytest.approx(2400.0, rel=1e-3)
        assert m.feed / 60.0 * m.samples_per_period * sample_period == \
            pytest.approx(2.0 * math.pi * 2.0, rel=1e-12)
    start = setpoints[0].circle_start_seq
    x = np.concatenate([m.x for m in setpoints])
    y = np.concatenate([m.y for m in setpoints])
    # On the circle after the lead-in (the small circle's geometry, not the trajectory core's).
    np.testing.assert_allclose(np.hypot(x[start:] - setpoints[0].center_x,
                                        y[start:] - setpoints[0].center_y), 2.0, rtol=1e-12)

    by_gains = {axis: {tuple(r['gains'][axis][g] for g in GAIN_NAMES) for r in records}
                for axis in 'xy'}
    for axis, command in (('x', x), ('y', y)):
        feedback = [m for _, m in messages[f'/{axis}/axis_feedback']]
        # Each block answers the setpoint block of its first_seq; the last few setpoint
        # blocks may be unanswered when the recording stops (flow control keeps at most
        # max_blocks_in_flight = 4 in flight).
        assert [m.first_seq for m in feedback] == [m.first_seq for m in setpoints[:len(feedback)]]
        assert 0 <= len(setpoints) - len(feedback) <= 4
        assert {m.axis for m in feedback} == {axis}
        for m in feedback:
            assert _stamp_ns(m) == m.first_seq * 1_000_000 and m.sample_period == sample_period
            window = slice(m.first_seq, m.first_seq + len(m.command_position))
            np.testing.assert_array_equal(m.command_position, command[window])
            np.testing.assert_array_equal(m.following_error,
                                          m.command_position - m.feedback_position)
            assert len(m.table_position) == len(m.velocity) == len(m.command_position)
            # Only gains the tuner set (the initial ones or a candidate's) ever ran.
            assert _triple(m.gains) in by_gains[axis], (axis, m.first_seq, m.gains)
        revisions = [m.gain_revision for m in feedback]
        changed = [_triple(a.gains) != _triple(b.gains) for a, b in zip(feedback, feedback[1:])]
        assert list(np.diff(revisions)) == [int(c) for c in changed]
        tripped = any(m.status == AxisFeedback.STATUS_TRIPPED for m in feedback)
        assert tripped == any(f'{axis} axis tripped' in r['reason'] for r in records)

    results = [m for _, m in messages['/contour_result']]
    periodic = [m for m in results if m.window_id == 0]
    requested = {m.window_id: m for m in results if m.window_id != 0}
    assert [m.period_index for m in periodic] == list(range(len(periodic))) and periodic
    assert len(requested) == len([m for m in results if m.window_id != 0])
    fb = {axis: np.concatenate([m.feedback_position
                                for _, m in messages[f'/{axis}/axis_feedback']])
          for axis in 'xy'}
    for m in results:
        assert _stamp_ns(m) == m.last_seq * 1_000_000
    for record in records:
        result = requested[record['window_id']]
        # The demand named the window's last sample before the window began: nothing was
        # simulated past it before the tuner's next gains.
        assert result.last_seq in demands
        assert (_triple(result.gains_x), _triple(result.gains_y)) == tuple(
            tuple(record['gains'][axis][g] for g in GAIN_NAMES) for axis in 'xy')
        assert result.valid == (record['status'] == 'ok'), (record, result.reason)
        assert _nan_or(result.fitness) == record['fitness_mm']
        assert _nan_or(result.contour_error_max) == record['contour_error_max_mm']
        if record['status'] != 'ok':
            continue
        # The window's numbers from its samples in the bag, by the formulas of the messages.
        window = slice(result.first_seq, result.last_seq + 1)
        assert result.sample_count == result.last_seq + 1 - result.first_seq
        ex, ey = x[window] - fb['x'][window], y[window] - fb['y'][window]
        assert result.fitness == pytest.approx(np.sqrt(np.mean(ex ** 2 + ey ** 2)), rel=1e-9)
        radial = np.hypot(fb['x'][window] - setpoints[0].center_x,
                          fb['y'][window] - setpoints[0].center_y) - 2.0
        assert result.contour_error_max == pytest.approx(np.max(np.abs(radial)), rel=1e-9)

    evaluation_records = [m for _, m in messages['/evaluation_record']]
    assert len(evaluation_records) == len(records)
    codes = {'ok': EvaluationRecord.STATUS_OK, 'infeasible': EvaluationRecord.STATUS_INFEASIBLE,
             'failed': EvaluationRecord.STATUS_FAILED}
    for message, record in zip(evaluation_records, records):
        assert (message.evaluation, message.generation, message.particle, message.window_id,
                message.status, message.reason) == (
            record['evaluation'], record['generation'], record['particle'],
            record['window_id'], codes[record['status']], record['reason'])
        assert (_nan_or(message.fitness), _nan_or(message.contour_error_max)) == (
            record['fitness_mm'], record['contour_error_max_mm'])
        assert (_triple(message.gains_x), _triple(message.gains_y)) == tuple(
            tuple(record['gains'][axis][g] for g in GAIN_NAMES) for axis in 'xy')

    # /diagnostics: the axes' and the evaluator's status agrees with what they published.
    statuses = [s for _, m in messages['/diagnostics'] for s in m.status]
    assert {s.name for s in statuses} >= {'/x/axis_sim', '/y/axis_sim', '/contour_evaluator',
                                          '/ipso_tuner'}
    feedback = {axis: [m for _, m in messages[f'/{axis}/axis_feedback']] for axis in 'xy'}
    tripped = {axis: any(m.status == AxisFeedback.STATUS_TRIPPED for m in feedback[axis])
               for axis in 'xy'}
    for axis in 'xy':
        reports = [s for s in statuses if s.name == f'/{axis}/axis_sim']
        values = [{kv.key: kv.value for kv in s.values} for s in reports]
        answered = [int(v['samples_answered']) for v in values]
        assert answered == sorted(answered) and answered[-1] <= sum(
            len(m.command_position) for m in feedback[axis])
        for status, value in zip(reports, values):
            assert (status.level == 2) == (value['tripped'] == 'True')
            assert value['tripped'] != 'True' or tripped[axis]
    invalid = sum(1 for _, m in messages['/contour_result'] if not m.valid)
    requested = sum(1 for _, m in messages['/contour_result'] if not m.valid and m.window_id)
    evaluator = [{kv.key: kv.value for kv in s.values} for s in statuses
                 if s.name == '/contour_evaluator']
    assert int(evaluator[-1]['invalid_windows']) <= invalid
    assert int(evaluator[-1]['invalid_requested_windows']) <= requested


def test_a_recorded_bag_holds_every_stream_and_redraws_the_report(soft_start, tmp_path):
    from xy_tune import report, report_bag
    from xy_tune.bag_recorder import read_bag

    out, bag = tmp_path / 'run', tmp_path / 'bag'
    started_ns = time.time_ns()
    assert cli.main(['online', *SHORT, '--params-file', str(soft_start), '--out', str(out),
                     '--record', str(bag)]) == 0
    ended_ns = time.time_ns()
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    result = _check_run_directory(out)
    # Else Fig. 4 and Table 2 would compare the initial window with itself.
    assert result['best']['evaluation'] != 1, 'no candidate beat the initial gains'
    messages = read_bag(bag)
    # Every stream in the bag is checked below: a stream recorded but not checked fails here.
    assert set(messages) == set(CHECKED_STREAMS)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert {entry['topic_metadata']['name']: entry['message_count']
            for entry in info['topics_with_message_count']} == {
        topic: len(stream) for topic, stream in messages.items()}
    for topic, stream in messages.items():
        received = [timestamp for timestamp, _ in stream]
        assert received == sorted(received) and started_ns < received[0], topic
        assert received[-1] < ended_ns, topic
    _check_streams(messages, records)

    # The report of the real bag: every figure, and Table 2 with the run's initial and best
    # gains and the errors of their own evaluation windows.
    rebuilt = report_bag.run_from_bag(messages)
    for which in ('initial', 'best'):
        assert rebuilt[which]['gains'] == result[which]['gains']
        assert rebuilt[which]['fitness_mm'] == result[which]['fitness_mm']
    assert [h['best_fitness_mm'] for h in rebuilt['history']] == \
        [h['best_fitness_mm'] for h in result['history']]
    drawn = tmp_path / 'report'
    assert cli.main(['report', str(bag), '--out', str(drawn)]) == 0
    for name in (report.FIG3_FILE, report.FIG4A_FILE, report.FIG4B_FILE, report.FIG4C_FILE):
        data = (drawn / name).read_bytes()
        assert data.startswith(b'\x89PNG\r\n\x1a\n') and len(data) > 10_000, name
    table = (drawn / report.TABLE2_FILE).read_text()
    assert f'| KXpp [1/s] | {result["initial"]["gains"]["x"]["kpp"]:.6g} | ' \
        f'{result["best"]["gains"]["x"]["kpp"]:.6g} |' in table
    initial_um, best_um = (1000.0 * result[which]['fitness_mm'] for which in ('initial', 'best'))
    assert f'| RMS tracking error, at the feedback | {initial_um:.3g} | {best_um:.3g} |' in table
