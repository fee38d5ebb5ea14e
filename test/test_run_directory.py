"""A run never overwrites or mixes another run's data; refusals leave nothing behind."""

import hashlib
import json
from pathlib import Path

import pytest

from xy_tune import cli, outputs
from ipso_tuner.run_log import RunLog, default_run_dir
from xy_tune_common.gains import GainBounds

ROOT = Path(__file__).resolve().parents[1]
TINY = ['--generations', '1', '--particles', '2', '--seed', '3', '--no-figures']


def _snapshot(directory: Path) -> dict[str, str]:
    """Every file below ``directory`` with the SHA-256 of its content."""
    return {str(path.relative_to(directory)): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(directory.rglob('*')) if path.is_file()}


@pytest.fixture(scope='module')
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('runs') / 'finished'
    assert cli.main(['offline', *TINY, '--out', str(out)]) == 0
    assert (out / 'result.json').is_file() and (out / 'evaluations.jsonl').is_file()
    return out


@pytest.mark.parametrize('command', [['offline', *TINY], ['online', *TINY],
                                     ['evaluate', '--gains', '460', '0.03', '0.6', '460',
                                      '0.04', '0.56']])
def test_an_out_directory_holding_a_run_is_refused_and_left_untouched(
        finished_run, command, capsys):
    before = _snapshot(finished_run)
    assert cli.main([*command, '--out', str(finished_run)]) == 2
    error = capsys.readouterr().err
    assert f'--out {finished_run}' in error and 'not empty' in error
    assert 'Traceback' not in error
    assert _snapshot(finished_run) == before


def test_any_non_empty_out_directory_is_refused(tmp_path, capsys):
    (tmp_path / 'notes.txt').write_text('somebody else\'s file\n')
    assert cli.main(['offline', *TINY, '--out', str(tmp_path)]) == 2
    assert 'not empty' in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['notes.txt']


def test_an_empty_out_directory_is_used(tmp_path):
    assert cli.main(['offline', *TINY, '--out', str(tmp_path)]) == 0
    assert (tmp_path / 'result.json').is_file()


def test_an_existing_bag_path_is_refused_before_anything_starts(tmp_path, capsys):
    bag = tmp_path / 'bag'
    bag.mkdir()
    out = tmp_path / 'run'
    assert cli.main(['online', *TINY, '--record', str(bag), '--out', str(out)]) == 2
    error = capsys.readouterr().err
    assert f'--record {bag}' in error and 'exists already' in error
    assert not out.exists() and list(bag.iterdir()) == []


def test_the_compare_run_s_bag_path_is_checked_too(tmp_path, capsys):
    bag = tmp_path / 'bag'
    (tmp_path / 'bag_pso').mkdir()
    out = tmp_path / 'run'
    assert cli.main(['online', *TINY, '--compare', '--record', str(bag),
                     '--out', str(out)]) == 2
    assert f'--record {tmp_path / "bag_pso"}' in capsys.readouterr().err
    assert not out.exists() and not bag.exists()


def test_refused_gains_create_no_evaluate_directory(tmp_path, capsys):
    out = tmp_path / 'evaluation'
    # 2000 1/s is above the axis node's hard limit of kpp.
    assert cli.main(['evaluate', '--gains', '2000', '0.03', '0.6', '460', '0.04', '0.56',
                     '--out', str(out)]) == 2
    assert 'kpp' in capsys.readouterr().err
    assert not out.exists()


def test_the_run_log_refuses_a_directory_that_holds_a_run(finished_run):
    before = _snapshot(finished_run)
    bounds = {axis: GainBounds() for axis in ('x', 'y')}
    with pytest.raises(FileExistsError, match='holds a run already'):
        RunLog(mode='online', algorithm='ipso', seed=0, generations=1, particles=1,
               bounds=bounds, output_dir=finished_run)
    assert _snapshot(finished_run) == before


def test_the_default_run_directory_is_always_new(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = default_run_dir()
    first.mkdir(parents=True)
    second = default_run_dir()
    assert second != first and not second.exists()
    second.mkdir()
    third = default_run_dir()
    assert third not in (first, second) and not third.exists()


def test_a_terminated_offline_run_exits_143_and_leaves_a_canceled_result(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from xy_tune import report_tables
    from ipso_tuner.run_log import read_checkpoint

    out = tmp_path / 'run'
    process = subprocess.Popen(
        [sys.executable, str(ROOT / 'install' / 'xy_tune' / 'lib' / 'xy_tune' / 'xy_tune'),
         'offline', '--generations', '50', '--particles', '6', '--no-figures', '--out', str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and process.poll() is None:
            try:
                if read_checkpoint(out) is not None:
                    break
            except ValueError:  # caught between two writes
                pass
            time.sleep(0.02)
        process.send_signal(signal.SIGTERM)
        _, error = process.communicate(timeout=120.0)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 143, error
    assert 'interrupted (SIGTERM)' in error
    result = json.loads((out / 'result.json').read_text())
    assert result['outcome'] == 'canceled' and f'--resume {out}' in result['message']
    assert 0 < result['evaluations'] < 301
    table = report_tables.gains_table_markdown(result)
    assert 'best so far (IPSO run canceled)' in table and 'after IPSO' not in table


def test_a_bad_seed_is_refused_naming_the_option(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(['offline', '--seed', '-1'])
    assert exit_info.value.code == 2
    assert 'argument --seed: must be an integer from 0 to 2**31-1, got -1' in \
        capsys.readouterr().err


@pytest.mark.parametrize('command', ['offline', 'online'])
def test_bounds_outside_the_axis_limits_are_refused_before_anything_starts(
        tmp_path, capsys, command):
    params = tmp_path / 'wide.yaml'
    params.write_text((ROOT / 'config' / 'table.yaml').read_text()
                      + '\n/ipso_tuner:\n  ros__parameters:\n    bounds.y.kvp: [0.01, 0.5]\n')
    out = tmp_path / 'run'
    assert cli.main([command, *TINY, '--params-file', str(params), '--out', str(out)]) == 2
    error = capsys.readouterr().err
    assert 'bounds.y.kvp = [0.01, 0.5] is outside the range the axis node admits' in error
    assert not out.exists()


def test_compare_exports_the_better_run_s_gains_and_says_which(tmp_path, capsys):
    import yaml

    out = tmp_path / 'run'
    assert cli.main(['offline', '--generations', '2', '--particles', '3', '--seed', '5',
                     '--no-figures', '--compare', '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    runs = [json.loads((out / 'result.json').read_text()),
            json.loads((out / 'compare_pso' / 'result.json').read_text())]
    better = min(runs, key=lambda r: r['best']['fitness_mm'])
    assert f'tuned_params.yaml carries the {better["algorithm"].upper()} run' in printed
    tuned = yaml.safe_load((out / 'tuned_params.yaml').read_text())
    for axis in ('x', 'y'):
        values = tuned[f'/**/{axis}/axis_sim']['ros__parameters']
        assert {g: values[g] for g in ('kpp', 'kvp', 'kvi')} == \
            pytest.approx(outputs.final_gains(better)[axis], rel=1e-9)
