"""
Tests of the tuning session (ipso_tuner.run_log and offline_run.tune) that kill mutants.

The first mutation run (``scripts/mutation.py``, ``docs/mutation.md``) found parts of the
session no test pinned: the bounds checks and their messages, the evaluation records' JSON,
the checkpoint's format checks, the run log's best tracking, history entries and result
document, its restore, and the resume checks of the offline loop. These tests pin each of them
on a tiny in-memory or temporary run (no ROS, a 2 mm circle, a few evaluations).
"""

import dataclasses
import hashlib
import json
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from xy_tune import offline_run
from ipso_tuner import session as session_module
from xy_tune.offline_run import objective_fingerprint, tune
from ipso_tuner.margin_screen import MarginLimits
from ipso_tuner.run_log import (CHECKPOINT_FORMAT, Evaluation, Outcome, RunLog, read_checkpoint,
                                resume_header, write_checkpoint)
from xy_tune_common.gains import (GainBounds, bounds_matrix, bounds_reason, bounds_to_dict,
                                  gains_to_dict, gains_to_vector)
from ipso_tuner.session import TuningSession
from ipso_tuner.swarm import SwarmOptimizer, SwarmOptions
from ipso_tuner.tuner_config import load_tuner_config
from ipso_tuner.tuning_run import run_to_end
from xy_tune.twin import TwinTuningObjective
from servo_axis_sim.table_config import load_table_config
from servo_axis_sim.trajectory import CircleTrajectory

BOUNDS = {'x': GainBounds(kpp=(100.0, 400.0)), 'y': GainBounds(kvi=(0.1, 0.9))}
GAINS = {'x': {'kpp': 1.0, 'kvp': 2.0, 'kvi': 3.0}, 'y': {'kpp': 4.0, 'kvp': 5.0, 'kvi': 6.0}}


@pytest.fixture(scope='module')
def tiny_table():
    table = load_table_config()
    return dataclasses.replace(table, trajectory=CircleTrajectory(radius=2.0, feed=2400.0,
                                                                  lead_in_time=0.1))


def _log(**kwargs):
    return RunLog(mode='offline', algorithm='pso', seed=kwargs.pop('seed', 7), generations=2,
                  particles=2, bounds=BOUNDS, output_dir=kwargs.pop('output_dir', None))


def _evaluation(number, generation, fitness, status='ok', particle=0):
    return Evaluation(evaluation=number, generation=generation, particle=particle,
                      gains=GAINS, status=status, fitness_mm=fitness,
                      contour_error_max_mm=2.0 * fitness, reason='' if status == 'ok' else 'trip',
                      window_id=number + 10, wall_time_s=0.5 * number)


def test_bounds_reasons_are_exact():
    assert bounds_reason('b', [1.0, 2.0]) is None
    assert bounds_reason('b', [1.0, 2.0], limits=(1.0, 2.0)) is None
    assert bounds_reason('b', [1.0]) == 'b must be two finite numbers [low, high]'
    assert bounds_reason('b', [1.0, math.nan]) == 'b must be two finite numbers [low, high]'
    assert bounds_reason('b', [2.0, 2.0]) == 'b must have low < high, got [2.0, 2.0]'
    outside = 'b = [0.5, 2.0] is outside the range the axis node admits, [1.0, 3.0]'
    assert bounds_reason('b', [0.5, 2.0], limits=(1.0, 3.0)) == outside
    assert bounds_reason('b', [1.0, 4.0], limits=(1.0, 3.0)) == (
        'b = [1.0, 4.0] is outside the range the axis node admits, [1.0, 3.0]')


def test_bounds_and_gains_keep_the_axis_and_gain_order():
    assert bounds_to_dict(BOUNDS) == {
        'x': {'kpp': [100.0, 400.0], 'kvp': [0.02, 0.06], 'kvi': [0.0, 1.0]},
        'y': {'kpp': [50.0, 500.0], 'kvp': [0.02, 0.06], 'kvi': [0.1, 0.9]}}
    box = bounds_matrix(BOUNDS)
    assert box.dtype == np.float64
    integral = {axis: GainBounds(kpp=(100, 400), kvp=(0, 1), kvi=(0, 2)) for axis in 'xy'}
    assert bounds_matrix(integral).dtype == np.float64
    np.testing.assert_array_equal(box, [[100, 400], [0.02, 0.06], [0, 1], [50, 500],
                                        [0.02, 0.06], [0.1, 0.9]])
    assert gains_to_dict([1, 2, 3, 4, 5, 6]) == GAINS
    assert all(type(v) is float for axis in gains_to_dict(range(6)).values()
               for v in axis.values())
    np.testing.assert_array_equal(gains_to_vector(GAINS), np.arange(1.0, 7.0))
    assert gains_to_vector({a: {g: int(v) for g, v in d.items()}
                            for a, d in GAINS.items()}).dtype == np.float64


def test_an_evaluation_is_strict_json_and_round_trips():
    evaluation = _evaluation(3, 1, 0.25)
    assert evaluation.ok
    tripped = _evaluation(4, 2, math.nan, status='infeasible')
    assert Evaluation.from_dict(json.loads(json.dumps(tripped.to_dict()))).reason == 'trip'
    assert evaluation.to_dict() == {
        'evaluation': 3, 'generation': 1, 'particle': 0, 'gains': GAINS, 'status': 'ok',
        'fitness_mm': 0.25, 'contour_error_max_mm': 0.5, 'reason': '', 'window_id': 13,
        'wall_time_s': 1.5, 'predicted_margins': None}
    assert Evaluation.from_dict(json.loads(json.dumps(evaluation.to_dict()))) == evaluation
    loop = {'gain_margin_db': 4.5, 'phase_margin_deg': math.inf, 'crossover_hz': math.nan,
            'bandwidth_hz': -math.inf}
    unsafe = Evaluation(evaluation=2, generation=1, particle=1, gains=GAINS, status='unsafe',
                        reason='predicted margins below the limits: x velocity loop 4.5 dB < 6 dB',
                        predicted_margins={'x': {'velocity_loop': loop}})
    data = json.loads(json.dumps(unsafe.to_dict(), allow_nan=False))
    assert data['predicted_margins'] == {'x': {'velocity_loop': {
        'gain_margin_db': 4.5, 'phase_margin_deg': 'inf', 'crossover_hz': None,
        'bandwidth_hz': '-inf'}}}
    again = Evaluation.from_dict(data)
    assert not again.ok and again.status == 'unsafe'
    margins = again.predicted_margins['x']['velocity_loop']
    assert margins['phase_margin_deg'] == math.inf and margins['bandwidth_hz'] == -math.inf
    assert math.isnan(margins['crossover_hz'])
    assert again.to_dict() == unsafe.to_dict()
    failed = Evaluation(evaluation=1, generation=0, particle=2, gains=GAINS, status='failed')
    data = failed.to_dict()
    assert (data['fitness_mm'], data['contour_error_max_mm'], data['wall_time_s']) == (
        None, None, None)
    assert (data['reason'], data['window_id']) == ('', 0)
    again = Evaluation.from_dict(json.loads(json.dumps(data, allow_nan=False)))
    assert math.isnan(again.fitness_mm) and math.isnan(again.wall_time_s)
    assert (again.status, again.particle, again.generation) == ('failed', 2, 0)
    assert not failed.ok
    assert not _evaluation(1, 1, math.inf).ok
    assert not _evaluation(1, 1, 0.1, status='infeasible').ok


def test_the_checkpoint_is_replaced_whole_and_its_format_is_checked(tmp_path):
    assert read_checkpoint(tmp_path) is None
    path = write_checkpoint(tmp_path, {'s': 1}, {'header': {'seed': 3}}, resumed=2)
    assert path == tmp_path / 'checkpoint.json'
    assert json.loads(path.read_text()) == {'format': CHECKPOINT_FORMAT, 'solver': {'s': 1},
                                            'log': {'header': {'seed': 3}}, 'resumed': 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ['checkpoint.json']
    assert read_checkpoint(tmp_path)['resumed'] == 2
    assert resume_header(tmp_path) == {'seed': 3}
    with pytest.raises(ValueError, match='not allowed|Out of range'):
        write_checkpoint(tmp_path, {'s': math.nan}, {})
    path.write_text('{"format": "other"}')
    with pytest.raises(ValueError, match=f'checkpoint.json: not a checkpoint of format '
                                         f'{CHECKPOINT_FORMAT}$'):
        read_checkpoint(tmp_path)
    path.write_text('[1]')
    with pytest.raises(ValueError, match='not a checkpoint of format'):
        read_checkpoint(tmp_path)
    path.write_text('{"format": ')
    with pytest.raises(ValueError, match=r'checkpoint.json: not valid JSON \(Expecting'):
        read_checkpoint(tmp_path)
    path.unlink()
    with pytest.raises(ValueError, match=f'^--resume {tmp_path}: no checkpoint.json there '
                                         r'\(nothing to resume\)$'):
        resume_header(tmp_path)


def test_the_run_log_tracks_the_initial_and_the_strictly_best_evaluation():
    log = _log()
    assert (log.initial, log.best, log.evaluations, log.output_dir) == (None, None, 0, None)
    initial = _evaluation(1, 0, 0.5)
    log.add(initial)
    log.add(_evaluation(2, 1, 0.5, particle=0))
    log.add(_evaluation(3, 1, 0.1, status='infeasible', particle=1))
    assert log.initial is initial and log.best is initial and log.evaluations == 3
    better = _evaluation(4, 2, 0.4)
    log.add(better)
    log.add(_evaluation(5, 2, 0.4, particle=1))
    assert log.best is better and log.initial is initial
    assert [e.evaluation for e in log.evaluations_of(1)] == [2, 3]
    assert log.evaluations_of(3) == []
    assert log.header == {'mode': 'offline', 'algorithm': 'pso', 'seed': 7, 'generations': 2,
                          'particles': 2, 'bounds': bounds_to_dict(BOUNDS)}
    header = log.header
    header['seed'] = 99
    assert log.header['seed'] == 7


def test_history_entries_and_the_result_document():
    log = _log()
    solver = SwarmOptimizer(bounds_matrix(BOUNDS), variant='pso', generations=2, particles=2,
                            rng=np.random.default_rng(0))
    log.add(_evaluation(1, 0, 0.5))
    log.add(_evaluation(2, 1, 0.3, particle=0))
    log.add(_evaluation(3, 1, math.nan, status='infeasible', particle=1))
    record = solver.tell([0.3, math.nan])
    entry = log.add_generation(record)
    assert entry == {'generation': 1, 'w': record.w, 'c1': record.c1, 'c2': record.c2,
                     'vmax_scale': record.vmax_scale, 'best_fitness_mm': 0.3,
                     'particles': [{'gains': GAINS, 'fitness_mm': 0.3, 'status': 'ok'},
                                   {'gains': GAINS, 'fitness_mm': None,
                                    'status': 'infeasible'}]}
    result = log.result(wall_time_s=2, simulated_time_s=math.inf, outcome='canceled',
                        message='stop', final={'source': 'best'}, resumed=1)
    assert result == {**log.header, 'evaluations': 3,
                      'initial': {'gains': GAINS, 'fitness_mm': 0.5, 'evaluation': 1},
                      'best': {'gains': GAINS, 'fitness_mm': 0.3, 'evaluation': 2},
                      'history': [entry], 'wall_time_s': 2.0, 'simulated_time_s': None,
                      'outcome': 'canceled', 'message': 'stop', 'resumed': 1,
                      'final': {'source': 'best'}}
    plain = _log().result(wall_time_s=1.0, simulated_time_s=3.0)
    assert (plain['outcome'], plain['message'], plain['resumed'], plain['initial'],
            plain['best'], plain['simulated_time_s']) == ('succeeded', '', 0, None, None, 3.0)
    assert 'final' not in plain
    assert type(plain['wall_time_s']) is float and type(result['resumed']) is int


def test_a_run_directory_gets_every_line_and_the_result(tmp_path):
    out = tmp_path / 'run' / 'deep'
    log = _log(output_dir=out)
    assert log.output_dir == out
    log.add(_evaluation(1, 0, 0.5))
    # Flushed at once: a run killed now keeps the line.
    assert json.loads((out / 'evaluations.jsonl').read_text()) == _evaluation(1, 0,
                                                                              0.5).to_dict()
    log.add(_evaluation(2, 1, math.nan, status='failed'))
    path = log.write_result(log.result(wall_time_s=1.0, simulated_time_s=2.0))
    assert path == out / 'result.json'
    text = path.read_text()
    assert text.endswith('}\n') and text.startswith('{\n  "mode": "offline"')
    assert json.loads(text) == log.result(wall_time_s=1.0, simulated_time_s=2.0)
    log.close()
    log.close()
    lines = (out / 'evaluations.jsonl').read_text().splitlines()
    assert [json.loads(line)['status'] for line in lines] == ['ok', 'failed']
    assert 'NaN' not in ''.join(lines)
    assert _log().write_result({'mode': 'offline'}) is None
    with pytest.raises(FileExistsError, match=f'^{out} holds a run already '
                                              r'\(evaluations.jsonl, result.json\); a new run'):
        _log(output_dir=out)


def test_a_restored_log_drops_what_came_after_its_checkpoint(tmp_path):
    log = _log(output_dir=tmp_path)
    for evaluation in (_evaluation(1, 0, 0.5), _evaluation(2, 1, 0.2)):
        log.add(evaluation)
    state = json.loads(json.dumps(log.to_dict()))
    log.add(_evaluation(3, 1, 0.1, particle=1))
    log.close()
    restored = RunLog.restore(state, tmp_path)
    assert restored.header == log.header and restored.output_dir == tmp_path
    assert restored.evaluations == 2 and restored.best.evaluation == 2
    assert restored.initial.evaluation == 1
    restored.add(_evaluation(3, 1, 0.3, particle=1))
    restored.close()
    lines = [json.loads(line) for line in
             (tmp_path / 'evaluations.jsonl').read_text().splitlines()]
    assert [line['fitness_mm'] for line in lines] == [0.5, 0.2, 0.3]
    assert restored.to_dict()['history'] == [] and restored.best.evaluation == 2
    memory = RunLog.restore(state, None)
    assert memory.output_dir is None and memory.evaluations == 2
    memory.add(_evaluation(3, 1, 0.1))
    assert memory.best.evaluation == 3


def test_the_objective_fingerprint_names_every_setting(tiny_table):
    config = load_tuner_config(None)
    first = objective_fingerprint(tiny_table, config)
    settings = first['settings']
    assert settings['trajectory.radius'] == 2.0 and settings['settle_samples'] == 200
    assert settings['objective'] == 'feedback'
    assert json.dumps(settings, allow_nan=False)
    other = objective_fingerprint(dataclasses.replace(
        tiny_table, x=dataclasses.replace(tiny_table.x, table_mass=31.0)), config)
    assert other['sha256'] != first['sha256'] and len(first['sha256']) == 64
    assert other['settings']['x.table_mass'] == 31.0
    canonical = json.dumps(settings, sort_keys=True, separators=(',', ':'))
    assert first['sha256'] == hashlib.sha256(canonical.encode('utf-8')).hexdigest()
    assert offline_run._flat('', {'a': {'b': math.inf, 'c': (1, 2)}, 'd': 1.5}) == {
        'a.b': 'inf', 'a.c': [1, 2], 'd': 1.5}


def test_a_resume_names_up_to_three_differences(tmp_path):
    fingerprint = {'sha256': 'new', 'settings': {'a': 1, 'b': 2, 'c': 3, 'd': 4, 'e': 5}}
    stored = {'sha256': 'old', 'settings': {'a': 0, 'b': 0, 'c': 0, 'd': 0, 'e': 5}}
    checkpoint = {'log': {'header': {'mode': 'offline'}}, 'objective': stored}
    with pytest.raises(ValueError) as error:
        offline_run._check_resumable(checkpoint, fingerprint, tmp_path)
    assert str(error.value) == (
        f"--resume {tmp_path}: the params file does not describe the run's table, circle and "
        'settle time (differing: a (run 0, now 1), b (run 0, now 2), c (run 0, now 3) and 1 '
        "more); resume with the run's own params file")
    three = {**stored, 'settings': {**stored['settings'], 'd': 4}}
    with pytest.raises(ValueError, match=r'now 3\)\); resume'):
        offline_run._check_resumable({**checkpoint, 'objective': three}, fingerprint, tmp_path)
    same_text = {'sha256': 'old', 'settings': fingerprint['settings']}
    with pytest.raises(ValueError, match=r'\(differing: the SHA-256\)'):
        offline_run._check_resumable({**checkpoint, 'objective': same_text}, fingerprint,
                                     tmp_path)
    offline_run._check_resumable({**checkpoint, 'objective': {'sha256': 'new'}}, fingerprint,
                                 tmp_path)
    for objective in (None, {'settings': {}}):
        with pytest.raises(ValueError, match=f'^--resume {tmp_path}: the checkpoint has no '
                                             r'objective fingerprint \(written by an older '
                                             r'version\); start a new run$'):
            offline_run._check_resumable({**checkpoint, 'objective': objective}, fingerprint,
                                         tmp_path)
    with pytest.raises(ValueError, match=f"^--resume {tmp_path}: the checkpoint is of a run "
                                         "in mode 'online', not 'offline'; resume it with"):
        offline_run._check_resumable({'log': {'header': {'mode': 'online'}}}, fingerprint,
                                     tmp_path)


def test_a_tiny_offline_tuning_records_every_evaluation_in_order(tiny_table, tmp_path):
    out = tmp_path / 'run'
    result = tune(tiny_table, algorithm='pso', generations=2, particles=2, seed=4,
                  params_file=None, out=out)
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    assert [(r['evaluation'], r['generation'], r['particle']) for r in records] == [
        (1, 0, 0), (2, 1, 0), (3, 1, 1), (4, 2, 0), (5, 2, 1)]
    assert all(r['status'] == 'ok' and r['reason'] == '' for r in records)
    assert all(r['contour_error_max_mm'] > 0.0 and r['wall_time_s'] >= 0.0 for r in records)
    initial = [getattr(axis, name) for axis in (tiny_table.x, tiny_table.y)
               for name in ('kpp', 'kvp', 'kvi')]
    np.testing.assert_array_equal(gains_to_vector(records[0]['gains']), initial)
    assert json.loads((out / 'result.json').read_text()) == result
    # The twin has no axes: no final gains in its record.
    assert 'final' not in result
    assert (result['evaluations'], result['algorithm'], result['seed'], result['mode'],
            result['objective'], result['resumed'], result['outcome']) == (
        5, 'pso', 4, 'offline', 'feedback', 0, 'succeeded')
    assert [h['generation'] for h in result['history']] == [1, 2]
    best = min(records, key=lambda r: r['fitness_mm'])
    summary = {key: result['best'][key] for key in ('gains', 'fitness_mm', 'evaluation')}
    assert summary == {'gains': best['gains'], 'fitness_mm': best['fitness_mm'],
                       'evaluation': best['evaluation']}
    assert result['simulated_time_s'] > 0.0
    checkpoint = read_checkpoint(out)
    assert checkpoint['solver']['generation'] == 2 and checkpoint['resumed'] == 0
    assert len(checkpoint['log']['evaluations']) == 5
    assert checkpoint['objective'] == objective_fingerprint(tiny_table, load_tuner_config(None))
    assert checkpoint['simulated_samples'] > 0 and checkpoint['wall_time_s'] >= 0.0
    in_memory = tune(tiny_table, algorithm='pso', generations=2, particles=2, seed=4,
                     params_file=None, out=None)
    assert in_memory['history'] == result['history'] and in_memory['best'] == result['best']


def test_each_evaluation_of_a_batch_is_recorded_with_its_status_and_particle():
    log = _log()
    solver = SwarmOptimizer(bounds_matrix(BOUNDS), variant='pso', generations=2, particles=2,
                            rng=np.random.default_rng(0))
    batch = SimpleNamespace(
        fitness=np.array([0.5, np.nan]), feasible=np.array([True, False]),
        gains=np.arange(12.0).reshape(2, 6), reasons=['', 'x axis tripped'],
        metrics=SimpleNamespace(contour_error_max=np.array([1.5, np.nan])))
    twin = TwinTuningObjective(SimpleNamespace(simulated_samples=0, evaluate=lambda _: batch))
    outcomes = run_to_end(twin.evaluate(batch.gains))
    assert outcomes[0] == Outcome('ok', 0.5, 1.5, '')
    assert (outcomes[1].status, outcomes[1].reason) == ('infeasible', 'x axis tripped')
    assert math.isnan(outcomes[1].fitness_mm) and math.isnan(outcomes[1].contour_error_max_mm)
    session = TuningSession(solver, log)
    for particle, row in ((1, 0), (0, 1)):
        session.record_outcome(3, particle, gains_to_dict(batch.gains[row]), outcomes[row])
    first, second = log.evaluations_of(3)
    assert (first.evaluation, first.particle, first.status, first.fitness_mm,
            first.contour_error_max_mm, first.reason) == (1, 1, 'ok', 0.5, 1.5, '')
    assert (second.evaluation, second.particle, second.status, second.reason) == (
        2, 0, 'infeasible', 'x axis tripped')
    assert second.gains == gains_to_dict(np.arange(6.0, 12.0))
    assert 0.0 <= first.wall_time_s <= second.wall_time_s


def test_a_finished_run_directory_is_not_resumed_by_default_and_times_are_spent(tiny_table,
                                                                                tmp_path):
    before = time.monotonic()
    result = tune(tiny_table, algorithm='pso', generations=1, particles=1, seed=1,
                  params_file=None, out=tmp_path)
    elapsed = time.monotonic() - before
    assert 0.0 <= result['wall_time_s'] <= elapsed
    assert result['namespace'] == '/'
    with pytest.raises(FileExistsError, match='holds a run already'):
        tune(tiny_table, algorithm='pso', generations=1, particles=1, seed=1,
             params_file=None, out=tmp_path)


def test_the_settle_samples_of_the_params_file_enter_the_evaluation(tiny_table, tmp_path):
    params = tmp_path / 'settle.yaml'
    params.write_text('/ipso_tuner:\n  ros__parameters:\n    settle_samples: 50\n')
    options = dict(algorithm='pso', generations=1, particles=1, seed=1, out=None)
    default = tune(tiny_table, params_file=None, **options)
    short = tune(tiny_table, params_file=params, **options)
    assert short['initial']['fitness_mm'] != default['initial']['fitness_mm']


def _session(tmp_path=None, **kwargs):
    return TuningSession.new(mode='offline', algorithm='pso', seed=3, generations=2,
                             particles=3, bounds=BOUNDS, options=SwarmOptions(),
                             output_dir=tmp_path, **kwargs)


def _candidate_evaluation(number, generation, particle, status='ok'):
    evaluation = _evaluation(number, generation, 0.1 * number, status, particle)
    return dataclasses.replace(evaluation, fitness_mm=0.1 * number if status == 'ok' else math.nan)


def test_a_new_session_asks_the_whole_generation_and_counts_the_run(tmp_path):
    state = {'initial': {'kpp': 1.0}}
    session = _session(tmp_path / 'run', state=state)
    state['initial'] = 'changed'
    assert session.state == {'initial': {'kpp': 1.0}}
    assert (session.total, session.done, session.resumed, session.simulated_samples) \
        == (7, False, 0, 0)
    twin = SwarmOptimizer(bounds_matrix(BOUNDS), variant='pso', generations=2, particles=3,
                          rng=np.random.default_rng(3), options=SwarmOptions())
    pending = session.pending()
    assert [(g, p) for g, p, _ in pending] == [(1, 0), (1, 1), (1, 2)]
    np.testing.assert_array_equal(np.stack([c for _, _, c in pending]), twin.ask())
    assert TuningSession.read(None) is None and TuningSession.read(tmp_path / 'run') is None
    memory = _session()
    assert memory.checkpoint() is None \
        and memory.log.write_result(memory.result(sample_period=1e-3)) is None
    session.close()


def test_a_generation_is_told_only_when_complete_and_infeasible_as_nan(tmp_path):
    session = _session(tmp_path / 'run')
    session.log.add(_evaluation(0, 0, 1.0))
    for particle in (2, 0):
        session.log.add(_candidate_evaluation(particle + 1, 1, particle))
    with pytest.raises(RuntimeError, match=r'^generation 1 is not complete: particles '
                                           r'\[0, 2\] evaluated$'):
        session.tell()
    assert [(g, p) for g, p, _ in session.pending()] == [(1, 1)]
    session.log.add(_candidate_evaluation(2, 1, 1, status='infeasible'))
    record = session.tell()
    np.testing.assert_array_equal(record.fitness, [0.1 * 1, math.nan, 0.1 * 3])
    assert record.generation == 1 and session.solver.generation == 1
    assert [(g, p) for g, p, _ in session.pending()] == [(2, 0), (2, 1), (2, 2)]
    session.close()


def test_the_checkpoint_carries_the_session_and_a_resume_continues_it(tmp_path, monkeypatch):
    clock = SimpleNamespace(now=1000.0)
    monkeypatch.setattr(session_module, 'time', SimpleNamespace(monotonic=lambda: clock.now))
    out = tmp_path / 'run'
    session = _session(out, state={'fingerprint': 'abc'})
    session.log.add(_evaluation(0, 0, 1.0))
    session.log.add(_candidate_evaluation(1, 1, 0))
    session.simulated_samples += 500
    clock.now += 2.5
    assert session.checkpoint() == out / 'checkpoint.json'
    session.close()
    checkpoint = TuningSession.read(out)
    assert checkpoint == read_checkpoint(out)
    assert (checkpoint['resumed'], checkpoint['simulated_samples'], checkpoint['fingerprint']) \
        == (0, 500, 'abc')
    assert checkpoint['wall_time_s'] == 2.5
    checkpoint['wall_time_s'] = 100.0
    again = TuningSession.resume(checkpoint, out)
    clock.now += 1.5
    assert (again.resumed, again.simulated_samples) == (1, 500)
    assert again.state == {'fingerprint': 'abc'}
    assert again.wall_time_s == 101.5
    assert [(g, p) for g, p, _ in again.pending()] == [(1, 1), (1, 2)]
    result = again.result(sample_period=2e-3, outcome='canceled', message='stop',
                          final={'source': 'best'})
    assert (result['simulated_time_s'], result['resumed'], result['outcome']) \
        == (1.0, 1, 'canceled')
    assert (result['message'], result['final'], result['evaluations']) \
        == ('stop', {'source': 'best'}, 2)
    assert result['wall_time_s'] == 101.5
    path = again.log.write_result(again.result(sample_period=2e-3, outcome='aborted',
                                               message='m', final={'source': 'initial'}))
    written = json.loads(path.read_text())
    assert path == out / 'result.json'
    assert (written['simulated_time_s'], written['resumed'], written['outcome'],
            written['message'], written['final']) == (1.0, 1, 'aborted', 'm',
                                                      {'source': 'initial'})
    assert written['wall_time_s'] == 101.5
    again.close()
    plain = again.log.write_result(again.result(sample_period=2e-3))
    written = json.loads(plain.read_text())
    assert (written['outcome'], written['message'], 'final' in written) == ('succeeded', '', False)
    default = again.result(sample_period=2e-3)
    assert (default['outcome'], default['message'], 'final' in default) == ('succeeded', '', False)
    bare = {k: v for k, v in read_checkpoint(out).items()
            if k not in ('wall_time_s', 'simulated_samples')}
    fresh = TuningSession.resume(bare, out)
    assert fresh.simulated_samples == 0 and fresh.wall_time_s == 0.0
    fresh.close()


def test_the_objective_and_the_optimizer_options_of_the_params_file_are_used(tiny_table,
                                                                             tmp_path):
    options = dict(algorithm='pso', generations=2, particles=2, seed=1)
    runs = {}
    for name, text in (('default', ''), ('table', '    objective: table\n'),
                       ('options', '    pso_c1: 0.5\n    pso_c2: 0.5\n    vmax_fraction: 0.05\n')):
        params = tmp_path / f'{name}.yaml'
        params.write_text('/ipso_tuner:\n  ros__parameters:\n' + (text or '    seed: 1\n'))
        out = tmp_path / name
        runs[name] = tune(tiny_table, params_file=params, out=out, **options)
        runs[name]['lines'] = [json.loads(line) for line
                               in (out / 'evaluations.jsonl').read_text().splitlines()]
    assert runs['table']['objective'] == 'table'
    assert runs['table']['initial']['fitness_mm'] != runs['default']['initial']['fitness_mm']
    second = {name: [r['gains'] for r in run['lines'] if r['generation'] == 2]
              for name, run in runs.items()}
    first = {name: [r['gains'] for r in run['lines'] if r['generation'] == 1]
             for name, run in runs.items()}
    assert first['options'] == first['default'] and second['options'] != second['default']


def test_the_progress_gets_the_best_fitness_after_every_generation(tiny_table):
    calls = []
    progress = SimpleNamespace(update=lambda done, best: calls.append((done, best)))
    result = tune(tiny_table, algorithm='pso', generations=2, particles=2, seed=4,
                  params_file=None, out=None, progress=progress)
    assert [done for done, _ in calls] == [1, 3, 5]
    assert calls[0][1] == result['initial']['fitness_mm']
    assert calls[-1][1] == result['best']['fitness_mm']
    assert all(math.isfinite(best) for _, best in calls)
    assert (result['outcome'], result['message']) == ('succeeded', '')


def test_a_checkpoint_fingerprint_without_settings_differs_in_every_setting(tmp_path):
    checkpoint = {'log': {'header': {'mode': 'offline'}}, 'objective': {'sha256': 'old'}}
    fingerprint = {'sha256': 'new', 'settings': {'radius_mm': 2.0}}
    with pytest.raises(ValueError, match=r'\(differing: radius_mm \(run None, now 2\.0\)\); '):
        offline_run._check_resumable(checkpoint, fingerprint, tmp_path)


@pytest.mark.parametrize('error, outcome, verb', [(KeyboardInterrupt, 'canceled', 'interrupted'),
                                                  (RuntimeError, 'aborted', 'aborted')])
def test_a_tuning_stopped_by_an_exception_leaves_its_outcome_and_how_to_resume(
        tiny_table, tmp_path, error, outcome, verb):
    def update(done, best):
        if done > 1:
            raise error('stop')

    out = tmp_path / 'run'
    with pytest.raises(error):
        tune(tiny_table, algorithm='pso', generations=2, particles=2, seed=4, params_file=None,
             out=out, progress=SimpleNamespace(update=update))
    result = json.loads((out / 'result.json').read_text())
    assert (result['outcome'], result['evaluations']) == (outcome, 3)
    assert result['message'] == f'{verb} after 3 evaluations; continue it with --resume {out}'


def test_a_tuning_without_a_feasible_evaluation_shows_no_best(tiny_table):
    x = dataclasses.replace(tiny_table.x, max_velocity=1.0)
    calls = []
    result = tune(dataclasses.replace(tiny_table, x=x), algorithm='pso', generations=1,
                  particles=2, seed=4, params_file=None, out=None,
                  progress=SimpleNamespace(update=lambda done, best: calls.append((done, best))))
    assert result['best'] is None and result['outcome'] == 'succeeded'
    assert [done for done, _ in calls] == [1, 3] and all(math.isnan(b) for _, b in calls)


def test_a_checkpoint_without_margin_limits_resumes_unconstrained(tiny_table, tmp_path):
    # Written before the limits were kept in checkpoints: resumed as the unconstrained run.
    out = tmp_path / 'run'
    tune(tiny_table, algorithm='pso', generations=1, particles=2, seed=2, params_file=None,
         out=out)
    checkpoint = json.loads((out / 'checkpoint.json').read_text())
    del checkpoint['margin_limits']
    (out / 'checkpoint.json').write_text(json.dumps(checkpoint))
    result = tune(tiny_table, algorithm='pso', generations=1, particles=2, seed=2,
                  params_file=None, out=out, resume=True)
    assert (result['resumed'], result['outcome'], result['evaluations']) == (1, 'succeeded', 3)
    assert not MarginLimits(**result.get('margin_limits', {})).active


def test_the_tuner_entries_of_the_table_s_namespace_decide_the_settle_time(tiny_table, tmp_path):
    params = tmp_path / 'tuner.yaml'
    params.write_text('/m1/ipso_tuner:\n  ros__parameters:\n    settle_samples: 123\n')
    out = tmp_path / 'run'
    tune(tiny_table, algorithm='pso', generations=1, particles=1, seed=1, params_file=params,
         out=out, namespace='/m1')
    settings = read_checkpoint(out)['objective']['settings']
    assert settings['settle_samples'] == 123
