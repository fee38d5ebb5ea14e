"""
A killed tuning resumes from its checkpoint: exactly offline, every evaluation once online.

Offline the twin is deterministic, so a run killed at any point and resumed with ``xy_tune
offline --resume`` ends with exactly the uninterrupted run's result. Online a candidate's
fitness depends on the table's state when its window starts (the phase on the circle, the
previous gains), which depends on wall-clock scheduling, so two uninterrupted online runs with
the same seed already differ in their fitness values; what is proved online is that the resumed
run continues the optimizer exactly (replaying the recorded fitness values through a fresh
optimizer with the seed gives every recorded candidate bit for bit) and records every
evaluation exactly once.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from xy_tune import cli, offline_run, outputs
from ipso_tuner.run_log import read_checkpoint
from xy_tune_common.gains import bounds_matrix, gains_to_vector
from ipso_tuner.swarm import SwarmOptimizer
from ipso_tuner.tuner_config import TunerSettings, load_tuner_config
from test_xy_tune import small_circle  # noqa: F401 - the module-scoped fixture

ROOT = Path(__file__).resolve().parents[1]
XY_TUNE = ROOT / 'install' / 'xy_tune' / 'lib' / 'xy_tune' / 'xy_tune'
POLL_S = 0.01
MAX_POLLS = 30000


def _records(out):
    """Return evaluations.jsonl without the wall-clock times."""
    lines = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    for line in lines:
        line.pop('wall_time_s')
    return lines


def _comparable(out):
    """Return result.json without its only wall-clock field."""
    result = json.loads((out / 'result.json').read_text())
    result.pop('wall_time_s')
    return result


def _kill_when(process, condition):
    """SIGKILL ``process`` as soon as ``condition()`` holds; True if it was still running."""
    try:
        for _ in range(MAX_POLLS):
            if process.poll() is not None:
                return False
            if condition():
                process.kill()
                process.wait()
                return True
            time.sleep(POLL_S)
        pytest.fail('the run never reached the point to kill it at')
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def checkpoint_evaluations(out):
    """Return the evaluations the run in ``out`` has checkpointed (0 before any, or mid-write)."""
    try:
        checkpoint = read_checkpoint(out)
    except ValueError:
        return 0
    return 0 if checkpoint is None else len(checkpoint['log']['evaluations'])


def logged_evaluations(out):
    """Return the lines of ``evaluations.jsonl`` in ``out`` (0 before the file exists)."""
    try:
        return (out / 'evaluations.jsonl').read_text().count('\n')
    except FileNotFoundError:
        return 0


class StopAfter(outputs.ProgressBar):
    """A progress bar that interrupts the run after ``generations`` generations."""

    def __init__(self, total, generations):
        super().__init__(total)
        self.left = generations

    def update(self, done, best_fitness):
        """Count a generation (not the initial evaluation); interrupt after the last one."""
        if done == 1:
            return
        self.left -= 1
        if self.left == 0:
            raise KeyboardInterrupt


@pytest.mark.parametrize('stop_after', [1, 3])
def test_offline_resume_gives_exactly_the_uninterrupted_result(
        small_circle, tmp_path, monkeypatch, stop_after):  # noqa: F811
    arguments = ['--generations', '4', '--particles', '3', '--seed', '11', '--no-figures',
                 '--params-file', str(small_circle)]
    whole, resumed = tmp_path / 'whole', tmp_path / 'resumed'
    assert cli.main(['offline', *arguments, '--out', str(whole)]) == 0

    monkeypatch.setattr(outputs, 'ProgressBar', lambda total: StopAfter(total, stop_after))
    assert cli.main(['offline', *arguments, '--out', str(resumed)]) == 130
    monkeypatch.undo()
    # Checkpoints are written at most once a second (offline_run.CHECKPOINT_INTERVAL_S), and
    # when a stop ends the run: then the last generation told is in it.
    assert read_checkpoint(resumed)['solver']['generation'] == stop_after
    # What a kill in the middle of a write leaves: a line after the checkpoint, half a line.
    with open(resumed / 'evaluations.jsonl', 'a') as stream:
        stream.write('{"evaluation": 99, "generation": 9}\n{"evaluat')

    assert cli.main(['offline', '--resume', str(resumed), '--no-figures',
                     '--params-file', str(small_circle)]) == 0
    assert _records(resumed) == _records(whole)
    # Everything but the wall clock, simulated_time_s too, bit for bit; and the resume count.
    assert _comparable(resumed) == {**_comparable(whole), 'resumed': 1}


def test_offline_run_killed_by_sigkill_resumes_to_the_same_result(
        small_circle, tmp_path):  # noqa: F811
    arguments = ['--generations', '25', '--particles', '4', '--seed', '5', '--no-figures',
                 '--params-file', str(small_circle)]
    whole, killed = tmp_path / 'whole', tmp_path / 'killed'
    environment = {**os.environ, 'PYTHONUNBUFFERED': '1'}
    process = subprocess.Popen([sys.executable, str(XY_TUNE), 'offline', *arguments, '--out',
                                str(killed)], env=environment, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    # Killed after generation 2's evaluations are logged: the checkpoint (the initial
    # evaluation's, or a later one) lies before some of the logged lines.
    assert _kill_when(process, lambda: logged_evaluations(killed) >= 1 + 2 * 4
                      and checkpoint_evaluations(killed) >= 1), \
        'the run finished before it could be killed'
    assert not (killed / 'result.json').exists()
    assert cli.main(['offline', *arguments, '--out', str(whole)]) == 0
    assert cli.main(['offline', '--resume', str(killed), '--no-figures',
                     '--params-file', str(small_circle)]) == 0
    assert _records(killed) == _records(whole)
    assert _comparable(killed) == {**_comparable(whole), 'resumed': 1}


def _interrupted_run(params_file, out, monkeypatch):
    """Start an offline run in ``out`` and interrupt it after generation 1."""
    monkeypatch.setattr(outputs, 'ProgressBar', lambda total: StopAfter(total, 1))
    assert cli.main(['offline', '--generations', '3', '--particles', '2', '--seed', '3',
                     '--no-figures', '--params-file', str(params_file), '--out',
                     str(out)]) == 130
    monkeypatch.undo()


def _files(out):
    return {path.name: path.read_bytes() for path in sorted(out.iterdir())}


@pytest.mark.parametrize('edit, named', [
    (lambda text: text.replace('table_mass: 30.0', 'table_mass: 32.0', 1),
     'x.table_mass (run 30.0, now 32.0)'),
    (lambda text: text.replace('radius: 2.0', 'radius: 3.0'),
     'trajectory.radius (run 2.0, now 3.0)'),
    (lambda text: text + '\n/ipso_tuner:\n  ros__parameters:\n    settle_samples: 150\n',
     'settle_samples (run 200, now 150)'),
])
def test_offline_resume_with_another_plant_or_settle_time_is_refused(
        small_circle, tmp_path, monkeypatch, capsys, edit, named):  # noqa: F811
    out = tmp_path / 'run'
    _interrupted_run(small_circle, out, monkeypatch)
    other = tmp_path / 'other.yaml'
    other.write_text(edit(small_circle.read_text()))
    before = _files(out)
    capsys.readouterr()
    assert cli.main(['offline', '--resume', str(out), '--no-figures',
                     '--params-file', str(other)]) == 2
    error = capsys.readouterr().err
    assert named in error and 'Traceback' not in error and len(error.splitlines()) == 1
    assert _files(out) == before
    assert cli.main(['offline', '--resume', str(out), '--no-figures',
                     '--params-file', str(small_circle)]) == 0


def test_offline_resume_of_an_online_checkpoint_is_refused(
        small_circle, tmp_path, monkeypatch, capsys):  # noqa: F811
    out = tmp_path / 'run'
    _interrupted_run(small_circle, out, monkeypatch)
    # What the tuner node writes: mode online, no simulated time, no objective fingerprint.
    checkpoint = read_checkpoint(out)
    checkpoint['log']['header']['mode'] = 'online'
    for key in ('simulated_samples', 'objective'):
        checkpoint.pop(key)
    (out / 'checkpoint.json').write_text(json.dumps(checkpoint))
    before = _files(out)
    capsys.readouterr()
    assert cli.main(['offline', '--resume', str(out), '--no-figures',
                     '--params-file', str(small_circle)]) == 2
    error = capsys.readouterr().err
    assert "a run in mode 'online', not 'offline'" in error and 'Traceback' not in error
    assert _files(out) == before


@pytest.mark.parametrize('mode', ['offline', 'online'])
def test_resume_of_a_finished_run_is_refused_and_leaves_it_as_it_was(
        small_circle, tmp_path, monkeypatch, capsys, mode):  # noqa: F811
    out = tmp_path / 'run'
    _interrupted_run(small_circle, out, monkeypatch)
    assert cli.main(['offline', '--resume', str(out), '--no-figures',
                     '--params-file', str(small_circle)]) == 0
    finished = json.loads((out / 'result.json').read_text())
    assert finished['outcome'] == 'succeeded' and finished['simulated_time_s'] > 0.0
    before = _files(out)
    capsys.readouterr()
    # Checked before any graph starts: online refuses it too, with the same line.
    assert cli.main([mode, '--resume', str(out), '--no-figures', '--generations', '5',
                     '--params-file', str(small_circle)]) == 2
    error = capsys.readouterr().err
    assert 'that run finished' in error and 'start a new run with --out' in error
    assert 'Traceback' not in error and len(error.splitlines()) == 1
    assert _files(out) == before


def test_resume_without_a_checkpoint_is_a_usage_error(tmp_path, capsys):
    assert cli.main(['offline', '--resume', str(tmp_path)]) == 2
    error = capsys.readouterr().err
    assert 'no checkpoint.json' in error and 'Traceback' not in error


def _replay(out, params_file):
    """Feed the recorded fitness values to a fresh optimizer; return (asked, recorded)."""
    result = json.loads((out / 'result.json').read_text())
    config = load_tuner_config(params_file)
    solver = SwarmOptimizer(bounds_matrix(config.bounds), variant=result['algorithm'],
                            generations=result['generations'], particles=result['particles'],
                            rng=np.random.default_rng(result['seed']), options=config.options)
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    asked, recorded = [], []
    for generation in range(1, result['generations'] + 1):
        lines = sorted((r for r in records if r['generation'] == generation),
                       key=lambda r: r['particle'])
        asked.append(solver.ask())
        recorded.append(np.array([gains_to_vector(r['gains']) for r in lines]))
        solver.tell([np.nan if r['fitness_mm'] is None else r['fitness_mm'] for r in lines])
    return np.array(asked), np.array(recorded)


@pytest.mark.graph
def test_online_tuner_killed_mid_generation_resumes_and_records_every_evaluation_once(
        small_circle, tmp_path):  # noqa: F811
    generations, particles = 3, 3
    out = tmp_path / 'online'
    process = subprocess.Popen(
        [str(XY_TUNE), 'online', '--generations', str(generations), '--particles',
         str(particles), '--seed', '4', '--no-figures', '--params-file', str(small_circle),
         '--out', str(out)], env=dict(os.environ), stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        # Killed inside generation 2: after the initial, 3 candidates and one more.
        assert _kill_when(process, lambda: checkpoint_evaluations(out) >= 1 + particles + 1)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    before = read_checkpoint(out)
    assert not (out / 'result.json').exists()

    assert cli.main(['online', '--resume', str(out), '--no-figures',
                     '--params-file', str(small_circle)]) == 0
    result = json.loads((out / 'result.json').read_text())
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    total = 1 + generations * particles
    assert result['outcome'] == 'succeeded' and result['resumed'] == 1
    assert result['evaluations'] == total
    assert [r['evaluation'] for r in records] == list(range(1, total + 1))
    assert sorted((r['generation'], r['particle']) for r in records) == \
        [(0, 0)] + [(g, p) for g in range(1, generations + 1) for p in range(particles)]
    # The evaluations recorded before the kill are kept as they were, not repeated.
    for kept, now in zip(before['log']['evaluations'], records):
        assert kept == now
    assert [h['generation'] for h in result['history']] == list(range(1, generations + 1))
    # Machine time: each session counts from its first window's first sample to its last
    # window's last (the stream stands still between windows), so each leaves out its first
    # settle time; the killed session's count is its checkpoint's (up to its last record).
    settle, period = TunerSettings().settle_samples, 314
    assert result['simulated_time_s'] == pytest.approx(
        (total * (settle + period) - 2 * settle) * 1e-3, rel=1e-12)
    asked, recorded = _replay(out, small_circle)
    np.testing.assert_array_equal(asked, recorded)
    best = min((r for r in records if r['status'] == 'ok'), key=lambda r: r['fitness_mm'])
    assert result['final'] == {'source': 'initial' if best['generation'] == 0 else 'best',
                               'gains': best['gains']}


def test_offline_resume_with_measurement_noise_gives_exactly_the_uninterrupted_result(
        small_circle, tmp_path, monkeypatch):  # noqa: F811
    noisy = tmp_path / 'noisy.yaml'
    noisy.write_text(small_circle.read_text().replace('measurement_noise: 0.0',
                                                      'measurement_noise: 2.0e-5'))
    assert 'measurement_noise: 2.0e-5' in noisy.read_text()
    arguments = ['--generations', '3', '--particles', '3', '--seed', '5', '--no-figures',
                 '--params-file', str(noisy)]
    whole, resumed = tmp_path / 'whole', tmp_path / 'resumed'
    assert cli.main(['offline', *arguments, '--out', str(whole)]) == 0
    monkeypatch.setattr(outputs, 'ProgressBar', lambda total: StopAfter(total, 2))
    assert cli.main(['offline', *arguments, '--out', str(resumed)]) == 130
    monkeypatch.undo()
    assert cli.main(['offline', '--resume', str(resumed), '--no-figures',
                     '--params-file', str(noisy)]) == 0
    assert _records(resumed) == _records(whole)
    assert _comparable(resumed) == {**_comparable(whole), 'resumed': 1}


@pytest.mark.parametrize('interval, expected', [(1e9, [1, 1, 1, 7]), (0.0, [1, 3, 5, 7])])
def test_offline_checkpoints_its_first_evaluation_then_at_most_once_per_interval_and_its_last(
        small_circle, tmp_path, monkeypatch, interval, expected):  # noqa: F811
    # What each progress update (after the initial evaluation and each generation) finds
    # checkpointed: with an interval longer than the run only the initial evaluation and the
    # finished run; with none, every generation.
    out = tmp_path / 'run'
    seen = []

    class Watching(outputs.ProgressBar):
        def update(self, done, best_fitness):
            seen.append(checkpoint_evaluations(out))
            super().update(done, best_fitness)
    monkeypatch.setattr(offline_run, 'CHECKPOINT_INTERVAL_S', interval)
    monkeypatch.setattr(outputs, 'ProgressBar', Watching)
    assert cli.main(['offline', '--generations', '3', '--particles', '2', '--seed', '3',
                     '--no-figures', '--params-file', str(small_circle), '--out',
                     str(out)]) == 0
    assert seen == expected
