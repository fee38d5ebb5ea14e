"""Every refusal of a run directory or output path, each on its own (outputs.py, run_log.py,
tuned_params.py): the refusal's error, and nothing written or changed where it refused."""

import hashlib
import json
import os
from pathlib import Path

import pytest

from ipso_tuner import run_log
from xy_tune import cli, outputs, tuned_params
from ipso_tuner.run_log import (TUNED_PARAMS_FILE, RunLog, default_run_dir, read_checkpoint,
                                resume_header, write_checkpoint)
from xy_tune_common.gains import GainBounds

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / 'config' / 'table.yaml'
TINY = ['--generations', '1', '--particles', '2', '--seed', '3', '--no-figures']
BOUNDS = {axis: GainBounds() for axis in ('x', 'y')}


def snapshot(directory: Path) -> dict[str, str]:
    """Every entry below ``directory``: files with the SHA-256 of their content."""
    return {str(path.relative_to(directory)): hashlib.sha256(path.read_bytes()).hexdigest()
            if path.is_file() else 'dir' for path in sorted(directory.rglob('*'))}


def new_log(output_dir):
    return RunLog(mode='offline', algorithm='ipso', seed=0, generations=1, particles=1,
                  bounds=BOUNDS, output_dir=output_dir)


@pytest.mark.parametrize('name', ['evaluations.jsonl', 'result.json', 'checkpoint.json'])
def test_the_run_log_refuses_a_directory_holding_any_one_run_file(tmp_path, name):
    (tmp_path / name).write_text('{"from": "another run"}\n')
    before = snapshot(tmp_path)
    with pytest.raises(FileExistsError, match=rf'holds a run already \({name}\)'):
        new_log(tmp_path)
    assert snapshot(tmp_path) == before


def test_the_run_log_takes_a_new_or_empty_directory(tmp_path):
    for directory in (tmp_path / 'new' / 'deeper', tmp_path):
        log = new_log(directory)
        log.close()
        assert (directory / 'evaluations.jsonl').read_text() == ''


def test_the_run_log_never_truncates_a_log_that_appears_after_its_check(tmp_path, monkeypatch):
    # The check sees nothing (as when another run creates its log just after the check);
    # the exclusive creation of evaluations.jsonl must still refuse.
    monkeypatch.setattr(run_log, 'RUN_FILES', ())
    (tmp_path / 'evaluations.jsonl').write_text('{"evaluation": 1}\n')
    with pytest.raises(FileExistsError):
        new_log(tmp_path)
    assert (tmp_path / 'evaluations.jsonl').read_text() == '{"evaluation": 1}\n'


def test_a_new_run_directory_must_be_new_or_empty(tmp_path):
    outputs.check_new_run_dir(tmp_path / 'absent')
    outputs.check_new_run_dir(tmp_path)
    (tmp_path / 'a_file').write_text('x')
    with pytest.raises(ValueError, match=r'--out .*a_file: is a file, not a run directory'):
        outputs.check_new_run_dir(tmp_path / 'a_file')
    with pytest.raises(ValueError, match=r'--resume-out .*: the directory is not empty'):
        outputs.check_new_run_dir(tmp_path, '--resume-out')
    (tmp_path / 'a_file').unlink()
    (tmp_path / 'sub').mkdir()  # an empty sub-directory is something too
    with pytest.raises(ValueError, match='not empty'):
        outputs.check_new_run_dir(tmp_path)


@pytest.mark.parametrize('command', ['offline', 'evaluate'])
def test_an_out_path_that_is_a_file_is_refused_and_kept(tmp_path, capsys, command):
    path = tmp_path / 'notes.txt'
    path.write_text('somebody else\'s file\n')
    arguments = [*TINY, '--params-file', str(TABLE)] if command == 'offline' else [
        '--gains', '460', '0.03', '0.6', '460', '0.04', '0.56', '--plant', str(TABLE)]
    assert cli.main([command, *arguments, '--out', str(path)]) == 2
    assert 'is a file, not a run directory' in capsys.readouterr().err
    assert path.read_text() == 'somebody else\'s file\n'


def test_an_existing_output_path_is_refused_even_a_dangling_link(tmp_path):
    outputs.check_new_path(tmp_path / 'absent', '--record')
    (tmp_path / 'file').write_text('x')
    (tmp_path / 'dir').mkdir()
    os.symlink(tmp_path / 'nowhere', tmp_path / 'link')
    for name in ('file', 'dir', 'link'):
        with pytest.raises(ValueError, match=rf'--record .*{name}: exists already'):
            outputs.check_new_path(tmp_path / name, '--record')
    assert (tmp_path / 'link').is_symlink() and (tmp_path / 'file').read_text() == 'x'


def test_the_default_run_directory_skips_every_existing_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(run_log.time, 'strftime', lambda _format: '20261222-010203')
    made = []
    for _ in range(3):
        path = default_run_dir()
        assert not path.exists()
        path.mkdir(parents=True)
        made.append(path.name)
    assert made == ['20261222-010203', '20261222-010203-2', '20261222-010203-3']


def test_a_checkpoint_that_is_not_one_is_refused(tmp_path):
    assert read_checkpoint(tmp_path) is None
    path = tmp_path / run_log.CHECKPOINT_NAME
    path.write_text('{"format": "xy-servo-tune-checkpoint-1", "solver": {')
    with pytest.raises(ValueError, match='not valid JSON'):
        read_checkpoint(tmp_path)
    for document in ({'format': 'something-else-1'}, ['xy-servo-tune-checkpoint-1'], {}):
        path.write_text(json.dumps(document))
        with pytest.raises(ValueError, match='not a checkpoint of format '
                                             'xy-servo-tune-checkpoint-1'):
            read_checkpoint(tmp_path)
    write_checkpoint(tmp_path, {'state': 1}, {'header': {'seed': 5}})
    assert read_checkpoint(tmp_path)['solver'] == {'state': 1}
    assert resume_header(tmp_path) == {'seed': 5}


@pytest.mark.parametrize('command', ['offline', 'online'])
def test_resuming_a_directory_without_a_checkpoint_is_refused(tmp_path, capsys, command):
    (tmp_path / 'result.json').write_text('{"outcome": "succeeded"}\n')
    before = snapshot(tmp_path)
    with pytest.raises(ValueError, match=r'--resume .*: no checkpoint.json there'):
        resume_header(tmp_path)
    assert cli.main([command, '--no-figures', '--params-file', str(TABLE),
                     '--resume', str(tmp_path)]) == 2
    assert 'no checkpoint.json there (nothing to resume)' in capsys.readouterr().err
    assert snapshot(tmp_path) == before


def test_tuned_params_that_do_not_read_back_are_refused_and_not_left(tmp_path, monkeypatch):
    gains = {'x': {'kpp': 480.0, 'kvp': 0.055, 'kvi': 0.95},
             'y': {'kpp': 490.0, 'kvp': 0.058, 'kvi': 0.97}}
    path = tmp_path / TUNED_PARAMS_FILE
    written = tuned_params.write_tuned_params(path, TABLE, gains)
    assert written == path and path.is_file()
    path.unlink()
    # An export that loses the gains (here: the table's text as it was) must not be written.
    monkeypatch.setattr(tuned_params, 'tuned_params_text',
                        lambda params_file, *_args, **_kwargs: params_file.read_text())
    with pytest.raises(ValueError, match='the x gains read back as'):
        tuned_params.write_tuned_params(path, TABLE, gains)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
