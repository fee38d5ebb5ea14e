"""
The one tuning driver (``ipso_tuner.tuning_run``) over a scripted objective, without ROS.

The objective here answers each candidate from a script written in the test (a fitness of
its own, a fault, a stop), so every expected record, final gain set and message is written
beside it by hand: the driver's choices (what is recorded in which order, which gains are
left, what the record says, when the axes are brought back) are checked against them, for
the paths the twin never takes (faults, cancels, aborts, refusals).
"""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ipso_tuner.margin_screen import MarginLimits
from ipso_tuner.run_log import Outcome, read_checkpoint
from ipso_tuner.session import TuningSession
from ipso_tuner.swarm import SwarmOptions
from ipso_tuner.tuning_run import (AxisMeasurement, RunAborted, RunCanceled, RunPolicy,
                                   TuningRun, build_screen, check_start, fitness_text,
                                   run_to_end)
from servo_model.loop_margins import LoopMargin, LoopMargins
from xy_tune_common.gains import GainBounds, gains_to_dict

BOUNDS = {'x': GainBounds(kpp=(100.0, 400.0)), 'y': GainBounds(kvi=(0.1, 0.9))}
START = {'x': {'kpp': 150.0, 'kvp': 0.03, 'kvi': 0.5},
         'y': {'kpp': 160.0, 'kvp': 0.04, 'kvi': 0.6}}


class Scripted:
    """
    An objective that answers the n-th candidate with ``script[n]`` (cycling).

    A script entry is a fitness [mm], an ``Outcome``, or an exception to raise.
    """

    def __init__(self, script, batch_size=None, samples_per_candidate=100, measured=()):
        self.batch_size = batch_size
        self.script = list(script)
        self.calls = []          # the rows of every evaluate call
        self.faults = []         # the safe gains after_fault was given
        self.left = []           # (gains, interrupted) of every leave
        self.refuse_leave = ''
        self.started = []
        self.measured = dict(measured)
        self._samples = 0
        self._per = samples_per_candidate
        self._answered = 0

    @property
    def simulated_samples(self):
        return self._samples

    @property
    def sample_period(self):
        return 1e-3

    async def start_gains(self, resumed):
        self.started.append(resumed)
        return START if resumed is None else resumed

    async def measure_axes(self, seed):
        return self.measured

    async def evaluate(self, candidates):
        self.calls.append(np.array(candidates))
        outcomes = []
        for _ in candidates:
            self._answered += 1
            entry = self.script[(self._answered - 1) % len(self.script)]
            if isinstance(entry, BaseException):
                raise entry
            self._samples += self._per
            outcomes.append(entry if isinstance(entry, Outcome)
                            else Outcome('ok', entry, 2.0 * entry))
        return outcomes

    async def after_fault(self, safe_gains):
        self.faults.append(safe_gains)

    async def leave(self, gains, interrupted):
        self.left.append((gains, interrupted))
        return self.refuse_leave


def _session(out, generations=2, particles=2, limits=MarginLimits()):
    return TuningSession.new(mode='online', algorithm='pso', seed=3, generations=generations,
                             particles=particles, bounds=BOUNDS, options=SwarmOptions(),
                             output_dir=out, state={'initial_gains': None, 'safe_gains': None,
                                                    'margin_limits': limits.to_dict()})


def _run(run):
    return run_to_end(run.run())


def _lines(out):
    return [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]


def test_a_run_records_every_candidate_in_order_and_leaves_the_best(tmp_path):
    # Fitness 1.0 (initial), then 0.8, 0.5, 0.9, 0.6 [mm]: the best is the 3rd evaluation.
    objective = Scripted([1.0, 0.8, 0.5, 0.9, 0.6], batch_size=1)
    session = _session(tmp_path)
    end = _run(TuningRun(session, objective))
    lines = _lines(tmp_path)
    assert [(e['evaluation'], e['generation'], e['particle'], e['fitness_mm']) for e in lines] \
        == [(1, 0, 0, 1.0), (2, 1, 0, 0.8), (3, 1, 1, 0.5), (4, 2, 0, 0.9), (5, 2, 1, 0.6)]
    assert [e['contour_error_max_mm'] for e in lines] == [2.0, 1.6, 1.0, 1.8, 1.2]
    assert lines[0]['gains'] == START
    assert end.outcome == 'succeeded'
    assert end.final == {'source': 'best', 'gains': lines[2]['gains']}
    assert objective.left == [(lines[2]['gains'], False)]
    assert end.message == ('5 evaluations; initial fitness 1000 um, best 500 um; the best gains '
                           'applied')
    written = json.loads((tmp_path / 'result.json').read_text())
    assert written == end.result
    assert (written['outcome'], written['final'], written['evaluations']) == \
        ('succeeded', end.final, 5)
    # One candidate per call, as the batch size says; 5 circles of 100 samples at 1 ms.
    assert [len(rows) for rows in objective.calls] == [1, 1, 1, 1, 1]
    assert written['simulated_time_s'] == pytest.approx(0.5)
    assert objective.started == [None] and objective.faults == []


def test_a_whole_generation_is_one_call_when_the_objective_takes_batches(tmp_path):
    objective = Scripted([1.0, 0.8, 0.5], batch_size=None)
    _run(TuningRun(_session(tmp_path, particles=3), objective))
    assert [len(rows) for rows in objective.calls] == [1, 3, 3]


def test_a_fault_brings_the_axes_back_with_the_last_safe_gains(tmp_path):
    trip = Outcome('infeasible', reason='x axis tripped')
    silent = Outcome('failed', reason='no answer')
    objective = Scripted([1.0, 0.8, trip, silent, 0.7], batch_size=1)
    end = _run(TuningRun(_session(tmp_path), objective))
    lines = _lines(tmp_path)
    assert [e['status'] for e in lines] == ['ok', 'ok', 'infeasible', 'failed', 'ok']
    assert lines[2]['reason'] == 'x axis tripped' and lines[2]['fitness_mm'] is None
    # Each fault with the gains of the last ok evaluation before it (the 2nd both times).
    assert objective.faults == [lines[1]['gains'], lines[1]['gains']]
    assert end.final['gains'] == lines[4]['gains']  # 0.7 is the best


def test_no_feasible_candidate_restores_the_initial_gains(tmp_path):
    trip = Outcome('infeasible', reason='tripped')
    objective = Scripted([trip], batch_size=1)
    end = _run(TuningRun(_session(tmp_path), objective))
    assert end.final == {'source': 'initial', 'gains': START}
    assert end.message == ('5 evaluations; initial fitness n/a, best n/a; no feasible '
                           'evaluation; the initial gains restored')


def test_initial_gains_no_candidate_beats_are_kept(tmp_path):
    objective = Scripted([0.1, 0.5], batch_size=1)
    end = _run(TuningRun(_session(tmp_path), objective))
    assert end.final == {'source': 'initial', 'gains': START}
    assert end.message.endswith('no candidate beat the initial gains; they are kept')


def test_a_stop_before_a_candidate_cancels_with_the_initial_or_the_best_gains(tmp_path):
    for restore, source in (('initial', 'initial'), ('best', 'best')):
        out = tmp_path / restore
        objective = Scripted([1.0, 0.4, 0.9], batch_size=1)
        told = []
        policy = RunPolicy(restore_on_cancel=restore, stop=lambda: len(told) >= 2,
                           on_evaluation=_appender(told), cancel_reason='stopped by the test')
        end = _run(TuningRun(_session(out), objective, policy))
        assert (end.outcome, len(told)) == ('canceled', 2)
        best = _lines(out)[1]['gains']
        assert end.final == {'source': source, 'gains': START if restore == 'initial' else best}
        words = ('the initial gains restored' if restore == 'initial'
                 else 'the best gains so far applied')
        assert end.message == ('stopped by the test: 2 evaluations; initial fitness 1000 um, '
                               'best 400 um; ' + words)
        # Stopped between two waits: nothing to reset.
        assert objective.left[0][1] is False


def _appender(items):
    async def append(item):
        items.append(item)
    return append


def test_a_cancel_inside_a_wait_ends_canceled_and_says_the_axes_were_interrupted(tmp_path):
    objective = Scripted([1.0, RunCanceled()], batch_size=1)
    end = _run(TuningRun(_session(tmp_path), objective, RunPolicy(cancel_reason='canceled')))
    assert end.outcome == 'canceled' and objective.left == [(START, True)]
    assert json.loads((tmp_path / 'result.json').read_text())['outcome'] == 'canceled'


def test_an_abort_ends_the_run_with_its_reason_and_the_restored_gains(tmp_path):
    objective = Scripted([1.0, RunAborted('the graph went away')], batch_size=1)
    end = _run(TuningRun(_session(tmp_path), objective))
    assert end.outcome == 'aborted' and end.final == {'source': 'initial', 'gains': START}
    assert end.message.startswith('the graph went away: 1 evaluations; ')


def test_an_error_is_recorded_and_raised_only_when_the_caller_asks(tmp_path):
    objective = Scripted([1.0, ValueError('bad row')], batch_size=1)
    end = _run(TuningRun(_session(tmp_path / 'node'), objective))
    assert end.outcome == 'aborted' and end.message.startswith('ValueError: bad row: ')
    objective = Scripted([1.0, ValueError('bad row')], batch_size=1)
    with pytest.raises(ValueError, match='^bad row$'):
        _run(TuningRun(_session(tmp_path / 'twin'), objective,
                       RunPolicy(raise_errors=True)))
    written = json.loads((tmp_path / 'twin' / 'result.json').read_text())
    assert (written['outcome'], written['evaluations']) == ('aborted', 1)


def test_ctrl_c_ends_the_run_canceled_then_comes_through(tmp_path):
    objective = Scripted([1.0, KeyboardInterrupt()], batch_size=1)
    with pytest.raises(KeyboardInterrupt):
        _run(TuningRun(_session(tmp_path), objective, RunPolicy(cancel_reason='interrupted')))
    written = json.loads((tmp_path / 'result.json').read_text())
    assert (written['outcome'], written['final']['source']) == ('canceled', 'initial')


def test_final_gains_an_axis_refuses_abort_the_run_as_unknown(tmp_path):
    objective = Scripted([1.0, 0.5], batch_size=1)
    objective.refuse_leave = '/x/axis_sim refused the gains: kpp out of range'
    end = _run(TuningRun(_session(tmp_path), objective))
    assert end.outcome == 'aborted' and end.final['source'] == 'unknown'
    assert end.message.endswith('setting the final gains failed: /x/axis_sim refused the '
                                'gains: kpp out of range')


def test_a_twin_leaves_no_gains_and_its_record_says_no_final(tmp_path):
    objective = Scripted([1.0, 0.5], batch_size=None)
    end = _run(TuningRun(_session(tmp_path), objective, leaves_gains=False))
    assert end.final is None and objective.left == [] and 'final' not in end.result
    assert end.message == '5 evaluations; initial fitness 1000 um, best 500 um'


def test_the_caller_s_message_and_annotations_go_into_the_record(tmp_path):
    policy = RunPolicy(ending_message=lambda outcome, reason, summary:
                       f'{outcome}|{reason}|{summary}',
                       annotate=lambda document: document.update(namespace='/m1'))
    end = _run(TuningRun(_session(tmp_path), Scripted([1.0], batch_size=1), policy))
    written = json.loads((tmp_path / 'result.json').read_text())
    assert written['message'] == end.message == 'succeeded||' + (
        '5 evaluations; initial fitness 1000 um, best 1000 um; no candidate beat the initial '
        'gains; they are kept')
    assert written['namespace'] == '/m1'


def test_checkpoints_follow_every_evaluation_or_every_generation(tmp_path):
    seen = []

    def checkpointed_evaluations(out):
        async def note(_):
            checkpoint = read_checkpoint(out)
            seen.append(0 if checkpoint is None else len(checkpoint['log']['evaluations']))
        return note
    out = tmp_path / 'each'
    _run(TuningRun(_session(out), Scripted([1.0], batch_size=1),
                   RunPolicy(on_evaluation=checkpointed_evaluations(out))))
    assert seen == [1, 2, 3, 4, 5]
    seen.clear()
    out = tmp_path / 'generation'
    generations = []
    _run(TuningRun(_session(out), Scripted([1.0], batch_size=1),
                   RunPolicy(checkpoint_interval_s=3600.0,
                             on_evaluation=checkpointed_evaluations(out),
                             on_generation=_appender(generations))))
    # Only the first told state (the initial gains') and the last generation are written
    # within the hour; an evaluation sees the checkpoint of before its generation.
    assert seen == [0, 1, 1, 1, 1]
    assert [None if g is None else g.generation for g in generations] == [None, 1, 2]
    assert len(read_checkpoint(out)['log']['evaluations']) == 5


def test_a_stop_raised_by_the_generation_report_keeps_what_was_told(tmp_path):
    async def stop_after_first(record):
        if record is not None and record.generation == 1:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        _run(TuningRun(_session(tmp_path), Scripted([1.0], batch_size=1),
                       RunPolicy(checkpoint_interval_s=3600.0, on_generation=stop_after_first)))
    # The generation told when the stop came is in the checkpoint although the hour is not up.
    checkpoint = read_checkpoint(tmp_path)
    assert checkpoint['solver']['generation'] == 1 and len(checkpoint['log']['evaluations']) == 3


def _margins(gain_margin_db):
    loop = LoopMargin(gain_margin_db=gain_margin_db, phase_margin_deg=45.0, crossover_hz=40.0,
                      bandwidth_hz=60.0, phase_crossover_hz=150.0, gain_crossovers_hz=(40.0,),
                      sensitivity_peak=1.4)
    return LoopMargins(velocity_loop=loop, position_loop=loop)


class _Screen:
    """Unsafe where the candidate's x kpp is above 300 1/s."""

    def screen(self, rows):
        rows = np.atleast_2d(rows)
        safe = rows[:, 0] <= 300.0
        return SimpleNamespace(safe=safe, margins=[{'x': _margins(9.0), 'y': _margins(8.0)}
                                                   for _ in rows],
                               reasons=['' if ok else 'x velocity_loop gain margin 2.0 dB < 6.0'
                                        for ok in safe])


def test_an_unsafe_candidate_is_recorded_and_never_evaluated(tmp_path):
    objective = Scripted([1.0, 0.5], batch_size=None)
    run = TuningRun(_session(tmp_path, particles=4), objective, screen=_Screen())
    _run(run)
    lines = _lines(tmp_path)
    evaluated = np.concatenate(objective.calls)
    assert np.all(evaluated[:, 0] <= 300.0)
    unsafe = [e for e in lines if e['status'] == 'unsafe']
    assert unsafe and all(e['gains']['x']['kpp'] > 300.0 for e in unsafe)
    assert all(e['reason'] == 'predicted margins below the limits: x velocity_loop gain margin '
                              '2.0 dB < 6.0' and e['fitness_mm'] is None for e in unsafe)
    assert len(evaluated) + len(unsafe) == len(lines) == 1 + 2 * 4
    # In particle order within each generation, whichever were evaluated.
    assert [(e['generation'], e['particle']) for e in lines] == \
        [(0, 0)] + [(g, p) for g in (1, 2) for p in range(4)]
    assert all(e['predicted_margins']['x']['velocity_loop']['gain_margin_db'] == 9.0
               for e in lines)


def test_the_measurements_count_as_machine_time_and_a_start_below_the_limits_is_refused(
        tmp_path):
    from servo_model.loop_margins import PlantResponse

    frequency = np.geomspace(1.0, 4000.0, 400)
    s = 2j * np.pi * frequency
    # A rigid axis at the drive output: velocity 100 / s mm/s per V, position its integral.
    plant = PlantResponse(frequency_hz=frequency, motor_velocity=100.0 / s,
                          position_feedback=100.0 / s ** 2, table_position=None,
                          drive_period=1.25e-4)
    measured = {axis: AxisMeasurement(plant, True, 1000 * (i + 1))
                for i, axis in enumerate('xy')}
    objective = Scripted([1.0], batch_size=1, measured=measured)
    screen, samples = run_to_end(build_screen(objective, MarginLimits(6.0, 30.0), 3))
    assert samples == 3000
    # kvp 100 V*s/mm on a plant of 100 / s: a crossover far beyond any phase left.
    greedy = {axis: dict(gains, kvp=100.0) for axis, gains in START.items()}
    with pytest.raises(RunAborted, match='below the margin limits'):
        check_start(screen, greedy)
    session = _session(tmp_path, limits=MarginLimits(6.0, 30.0))
    session.state['initial_gains'] = session.state['safe_gains'] = greedy
    end = _run(TuningRun(session, objective))
    assert end.outcome == 'aborted' and 'below the margin limits' in end.message
    # The two measurements (3000 samples at 1 ms) are the run's machine time.
    assert end.result['simulated_time_s'] == pytest.approx(3.0)
    assert objective.calls == []


def test_a_coroutine_that_suspends_is_not_run_to_its_end():
    class Suspends:
        def __await__(self):
            yield

    async def waits():
        await Suspends()
    with pytest.raises(RuntimeError, match='^the tuning suspended: its objective is not '
                                           'synchronous$'):
        run_to_end(waits())


def test_fitness_text_is_in_micrometres():
    assert (fitness_text(3.352e-4), fitness_text(math.nan)) == ('0.3352 um', 'n/a')
    assert gains_to_dict(np.arange(6.0))['y']['kvi'] == 5.0


def test_a_run_that_ends_before_it_read_the_axes_leaves_them_unchanged(tmp_path):
    class Unreachable(Scripted):
        async def start_gains(self, resumed):
            raise RunAborted('the axis nodes are not all available after 30 s')
    objective = Unreachable([1.0])
    end = _run(TuningRun(_session(tmp_path), objective))
    assert end.outcome == 'aborted' and end.final == {'source': 'unchanged', 'gains': None}
    assert end.message == ('the axis nodes are not all available after 30 s: 0 evaluations; '
                           'initial fitness n/a, best n/a; the gains were not changed')
    assert objective.left == [] and objective.calls == []


def test_a_record_that_cannot_be_written_says_so_in_the_ending(tmp_path, monkeypatch):
    session = _session(tmp_path)

    def refuse(document):
        raise OSError('No space left on device')
    monkeypatch.setattr(session.log, 'write_result', refuse)
    end = _run(TuningRun(session, Scripted([1.0], batch_size=1)))
    assert end.outcome == 'succeeded'
    assert end.message.endswith('; result.json could not be written: No space left on device')
    with pytest.raises(OSError, match='No space left'):
        session = _session(tmp_path / 'twin')
        monkeypatch.setattr(session.log, 'write_result', refuse)
        _run(TuningRun(session, Scripted([1.0], batch_size=1), RunPolicy(raise_errors=True)))
