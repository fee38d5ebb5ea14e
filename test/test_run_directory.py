"""A run never overwrites or mixes another run's data; refusals leave nothing behind."""

import hashlib
from pathlib import Path

import pytest

from ipso_tuner import outputs, xy_tune
from ipso_tuner.run_log import RunLog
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
    assert xy_tune.main(['offline', *TINY, '--out', str(out)]) == 0
    assert (out / 'result.json').is_file() and (out / 'evaluations.jsonl').is_file()
    return out


@pytest.mark.parametrize('command', [['offline', *TINY], ['online', *TINY],
                                     ['evaluate', '--gains', '460', '0.03', '0.6', '460',
                                      '0.04', '0.56']])
def test_an_out_directory_holding_a_run_is_refused_and_left_untouched(
        finished_run, command, capsys):
    before = _snapshot(finished_run)
    assert xy_tune.main([*command, '--out', str(finished_run)]) == 2
    error = capsys.readouterr().err
    assert f'--out {finished_run}' in error and 'not empty' in error
    assert 'Traceback' not in error
    assert _snapshot(finished_run) == before


def test_any_non_empty_out_directory_is_refused(tmp_path, capsys):
    (tmp_path / 'notes.txt').write_text('somebody else\'s file\n')
    assert xy_tune.main(['offline', *TINY, '--out', str(tmp_path)]) == 2
    assert 'not empty' in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['notes.txt']


def test_an_empty_out_directory_is_used(tmp_path):
    assert xy_tune.main(['offline', *TINY, '--out', str(tmp_path)]) == 0
    assert (tmp_path / 'result.json').is_file()


def test_an_existing_bag_path_is_refused_before_anything_starts(tmp_path, capsys):
    bag = tmp_path / 'bag'
    bag.mkdir()
    out = tmp_path / 'run'
    assert xy_tune.main(['online', *TINY, '--record', str(bag), '--out', str(out)]) == 2
    error = capsys.readouterr().err
    assert f'--record {bag}' in error and 'exists already' in error
    assert not out.exists() and list(bag.iterdir()) == []


def test_the_compare_run_s_bag_path_is_checked_too(tmp_path, capsys):
    bag = tmp_path / 'bag'
    (tmp_path / 'bag_pso').mkdir()
    out = tmp_path / 'run'
    assert xy_tune.main(['online', *TINY, '--compare', '--record', str(bag),
                         '--out', str(out)]) == 2
    assert f'--record {tmp_path / "bag_pso"}' in capsys.readouterr().err
    assert not out.exists() and not bag.exists()


def test_refused_gains_create_no_evaluate_directory(tmp_path, capsys):
    out = tmp_path / 'evaluation'
    # 2000 1/s is above the axis node's hard limit of kpp.
    assert xy_tune.main(['evaluate', '--gains', '2000', '0.03', '0.6', '460', '0.04', '0.56',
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
    first = outputs.default_run_dir()
    first.mkdir(parents=True)
    second = outputs.default_run_dir()
    assert second != first and not second.exists()
    second.mkdir()
    third = outputs.default_run_dir()
    assert third not in (first, second) and not third.exists()
