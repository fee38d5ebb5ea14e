"""
``xy_tune online --processes`` under faults: an axis process killed, Ctrl-C of ``xy_tune``.

Each test starts ``xy_tune`` in its own session and kills that whole process group in
``finally``; the node processes also get SIGTERM when ``xy_tune`` dies (PR_SET_PDEATHSIG).
"""

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from test_reliability_resume import checkpoint_evaluations
from test_xy_tune import small_circle  # noqa: F401 - the module-scoped fixture
from ipso_tuner.run_log import read_result

ROOT = Path(__file__).resolve().parents[1]
XY_TUNE = ROOT / 'install' / 'xy_tune' / 'lib' / 'xy_tune' / 'xy_tune'
POLL_S = 0.02
MAX_POLLS = 15000
TUNER_SECTION = """
/ipso_tuner:
  ros__parameters:
    settle_samples: 50
    result_timeout: 3.0
    service_timeout: 2.0
"""


@pytest.fixture
def quick_timeouts(small_circle, tmp_path):  # noqa: F811 - the imported fixture
    """The small circle, with tuner timeouts short enough to notice a dead node quickly."""
    path = tmp_path / 'quick.yaml'
    path.write_text(small_circle.read_text() + TUNER_SECTION)
    return path


def _wait_for(process, condition):
    for _ in range(MAX_POLLS):
        if condition():
            return
        if process.poll() is not None:
            pytest.fail(f'xy_tune exited early: {process.communicate()[0]}')
        time.sleep(POLL_S)
    pytest.fail('the run never got there')


def _children(pid):
    """Return {command line: pid} of the direct children of ``pid``."""
    children = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
            command = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
            children[command] = int(entry.name)
    return children


def _assert_last_gains_are_the_initial_ones(out, result):
    """The last gains each axis node logged are the run's initial ones."""
    for axis in ('x', 'y'):
        log = (out / 'node_logs' / f'{axis}_axis_sim.log').read_text()
        kpp, kvp, kvi = (float(v) for v in re.findall(
            r'gains kpp=(\S+) kvp=(\S+) kvi=(\S+)', log)[-1])
        initial = result['initial']['gains'][axis]
        assert (kpp, kvp, kvi) == pytest.approx((initial['kpp'], initial['kvp'],
                                                 initial['kvi']), rel=1e-5)


def _start(arguments):
    return subprocess.Popen([str(XY_TUNE), 'online', '--processes', *arguments],
                            env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _stop(process):
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
    process.wait()


@pytest.mark.graph
def test_an_axis_process_killed_mid_tuning_comes_back_and_nothing_is_lost(quick_timeouts,
                                                                          tmp_path):
    out = tmp_path / 'run'
    generations, particles = 3, 3
    process = _start(['--generations', str(generations), '--particles', str(particles),
                      '--seed', '7', '--no-figures', '--params-file', str(quick_timeouts),
                      '--out', str(out)])
    try:
        _wait_for(process, lambda: checkpoint_evaluations(out) >= 3)
        (x_axis,) = [pid for command, pid in _children(process.pid).items()
                     if '__ns:=/x' in command]
        os.kill(x_axis, signal.SIGKILL)
        output, _ = process.communicate(timeout=600)
    finally:
        _stop(process)
    assert process.returncode == 0, output
    result = read_result(out)
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    total = 1 + generations * particles
    assert result['outcome'] == 'succeeded' and result['evaluations'] == total
    assert [r['evaluation'] for r in records] == list(range(1, total + 1))
    assert sorted((r['generation'], r['particle']) for r in records) == \
        [(0, 0)] + [(g, p) for g in range(1, generations + 1) for p in range(particles)]
    # The axis really died and came back; the tuner noticed and evaluated again.
    axis_log = (out / 'node_logs' / 'x_axis_sim.log').read_text()
    assert len(re.findall(r'run starts at sample', axis_log)) == 2
    tuner_log = (out / 'node_logs' / 'ipso_tuner.log').read_text()
    assert 'candidate again' in tuner_log
    # No candidate was given up on: the killed axis cost time, not an evaluation.
    assert all(r['status'] == 'ok' for r in records), [r['reason'] for r in records]


@pytest.mark.graph
def test_ctrl_c_of_xy_tune_cancels_and_leaves_the_initial_gains(quick_timeouts, tmp_path):
    out = tmp_path / 'run'
    process = _start(['--generations', '40', '--particles', '3', '--seed', '3', '--no-figures',
                      '--params-file', str(quick_timeouts), '--out', str(out)])
    try:
        _wait_for(process, lambda: checkpoint_evaluations(out) >= 4)
        # What a Ctrl-C at the terminal does: the node processes are in their own sessions,
        # so only xy_tune gets it.
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=300)
    finally:
        _stop(process)
    assert process.returncode == 130, output
    result = read_result(out)
    records = (out / 'evaluations.jsonl').read_text().splitlines()
    assert result['outcome'] == 'canceled'
    # xy_tune completes a canceled run's result.json as a finished one's.
    assert (result['graph'], result['namespace'], result['mode']) == ('processes', '/', 'online')
    assert result['evaluations'] == len(records) < 1 + 40 * 3
    assert result['final'] == {'source': 'initial', 'gains': result['initial']['gains']}
    assert 'the initial gains restored' in result['message']
    # The last gains each axis was set to (and ran with, unless the stream stood still after
    # the restore) are the initial ones.
    _assert_last_gains_are_the_initial_ones(out, result)


@pytest.mark.graph
@pytest.mark.parametrize('stop', [signal.SIGTERM, signal.SIGINT])
def test_a_tuner_process_stopped_mid_tuning_restores_the_gains_and_finishes_its_record(
        quick_timeouts, tmp_path, stop):
    out = tmp_path / 'run'
    process = _start(['--generations', '40', '--particles', '3', '--seed', '3', '--no-figures',
                      '--params-file', str(quick_timeouts), '--out', str(out)])
    try:
        _wait_for(process, lambda: checkpoint_evaluations(out) >= 4)
        (tuner,) = [pid for command, pid in _children(process.pid).items()
                    if 'ipso_tuner/ipso_tuner' in command]
        os.kill(tuner, stop)
        output, _ = process.communicate(timeout=300)
    finally:
        _stop(process)
    # xy_tune says the tuning did not finish; the tuner's own record is complete.
    assert process.returncode != 0, output
    result = read_result(out)
    assert result['outcome'] == 'canceled', result['message']
    assert f'the tuner node was stopped ({stop.name})' in result['message']
    assert 'the initial gains restored' in result['message']
    assert result['final'] == {'source': 'initial', 'gains': result['initial']['gains']}
    tuner_log = (out / 'node_logs' / 'ipso_tuner.log').read_text()
    assert 'Traceback' not in tuner_log and 'context is invalid' not in tuner_log, tuner_log
    assert f'{stop.name}: stopping the tuning first' in tuner_log
    _assert_last_gains_are_the_initial_ones(out, result)
