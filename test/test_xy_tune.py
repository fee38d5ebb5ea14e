"""``xy_tune``: online (in-process and as processes), offline, evaluate, on short runs."""

import dataclasses
import json
import math
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ipso_tuner import xy_tune

ROOT = Path(__file__).resolve().parents[1]
SHORT = ['--generations', '3', '--particles', '3', '--seed', '7', '--no-figures']


@pytest.fixture(scope='module')
def small_circle(tmp_path_factory) -> Path:
    """The default table on a small, fast circle (R = 2 mm, 2400 mm/min: 0.31 s period)."""
    # Edited as text: a YAML dump would write `axis: y` unquoted, which the ROS params-file
    # parser reads as a boolean.
    text = (ROOT / 'config' / 'table.yaml').read_text()
    section = text.index('/trajectory:')
    text = text[:section] + re.sub(r'radius: [0-9.]+', 'radius: 2.0', re.sub(
        r'feed: [0-9.]+', 'feed: 2400.0', text[section:]))
    path = tmp_path_factory.mktemp('params') / 'small.yaml'
    path.write_text(text)
    return path


def _check_run_directory(out: Path, generations: int = 3, particles: int = 3) -> dict:
    result = json.loads((out / 'result.json').read_text())
    lines = (out / 'evaluations.jsonl').read_text().splitlines()
    records = [json.loads(line) for line in lines]
    # One evaluation of the initial gains (generation 0), then N x L candidates.
    assert result['evaluations'] == len(records) == 1 + generations * particles
    assert [r['evaluation'] for r in records] == list(range(1, len(records) + 1))
    assert len(result['history']) == generations
    assert [h['generation'] for h in result['history']] == list(range(1, generations + 1))
    assert all(len(h['particles']) == particles for h in result['history'])
    assert result['best']['fitness_mm'] <= result['initial']['fitness_mm']
    for axis in ('x', 'y'):
        for gain, (low, high) in result['bounds'][axis].items():
            for record in records[1:]:
                assert low <= record['gains'][axis][gain] <= high
    return result


def test_offline_tuning_writes_a_consistent_run_directory(small_circle, tmp_path):
    out = tmp_path / 'offline'
    assert xy_tune.main(['offline', *SHORT, '--params-file', str(small_circle),
                         '--out', str(out)]) == 0
    result = _check_run_directory(out)
    assert result['mode'] == 'offline'
    assert result['algorithm'] == 'ipso'


def test_online_tuning_in_process_matches_the_offline_schedule(small_circle, tmp_path):
    online, offline = tmp_path / 'online', tmp_path / 'offline'
    assert xy_tune.main(['online', *SHORT, '--params-file', str(small_circle),
                         '--out', str(online)]) == 0
    assert xy_tune.main(['offline', *SHORT, '--params-file', str(small_circle),
                         '--out', str(offline)]) == 0
    online_result = _check_run_directory(online)
    offline_result = _check_run_directory(offline)
    assert online_result['mode'] == 'online'
    assert online_result['graph'] == 'in-process'
    for name in ('w', 'c1', 'c2', 'vmax_scale'):
        assert [h[name] for h in online_result['history']] == \
            [h[name] for h in offline_result['history']]
    # Same seed, same first generation: drawn before any fitness is known.
    np.testing.assert_array_equal(
        [[p['gains'][a][g] for a in 'xy' for g in ('kpp', 'kvp', 'kvi')]
         for p in online_result['history'][0]['particles']],
        [[p['gains'][a][g] for a in 'xy' for g in ('kpp', 'kvp', 'kvi')]
         for p in offline_result['history'][0]['particles']])


@pytest.mark.graph
def test_online_tuning_with_one_process_per_node(small_circle, tmp_path):
    out = tmp_path / 'processes'
    command = [str(ROOT / 'install' / 'ipso_tuner' / 'lib' / 'ipso_tuner' / 'xy_tune'),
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


def test_evaluate_writes_metrics_and_samples(tmp_path):
    out = tmp_path / 'evaluate'
    gains = ['460', '0.03', '0.6', '460', '0.04', '0.56']
    assert xy_tune.main(['evaluate', '--gains', *gains, '--radius', '5', '--feed', '1200',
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
    assert xy_tune.main(['offline', *SHORT, '--params-file', str(bad),
                         '--out', str(tmp_path / 'out')]) == 2
    error = capsys.readouterr().err
    assert 'kpp' in error and 'Traceback' not in error


def test_evaluate_on_the_ideal_plant_matches_the_paper_transfer_function(tmp_path):
    from scipy import signal

    from servo_axis_sim.table_config import load_table_config
    from servo_axis_sim.trajectory import CircleTrajectory

    out = tmp_path / 'ideal'
    gains = [460.0, 0.03, 0.6, 460.0, 0.04, 0.56]
    assert xy_tune.main(['evaluate', '--gains', *map(str, gains), '--plant', 'ideal',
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


def test_a_recorded_bag_holds_every_evaluation_and_redraws_the_report(small_circle, tmp_path):
    from ipso_tuner.bag_recorder import read_bag

    out, bag = tmp_path / 'run', tmp_path / 'bag'
    assert xy_tune.main(['online', *SHORT, '--params-file', str(small_circle), '--out', str(out),
                         '--record', str(bag)]) == 0
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    messages = read_bag(bag)
    recorded = messages['/evaluation_record']
    assert [m.evaluation for _, m in recorded] == [r['evaluation'] for r in records]
    assert [m.fitness for _, m in recorded] == pytest.approx(
        [r['fitness_mm'] for r in records], nan_ok=True)
    assert (bag / 'metadata.yaml').is_file()
    assert xy_tune.main(['report', str(bag), '--out', str(tmp_path / 'report')]) == 0
    assert (tmp_path / 'report' / 'fig3_best_fitness.png').stat().st_size > 10_000
