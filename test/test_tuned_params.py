"""tuned_params.yaml: the run's params file with the final gains, everything else kept."""

import json
from pathlib import Path

import pytest

from xy_tune import cli
from ipso_tuner.run_log import TUNED_PARAMS_FILE
from xy_tune.tuned_params import (tuned_params_text, with_entry_values,
                                  write_tuned_params)
from servo_axis_sim.table_config import load_table_config

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / 'config' / 'table.yaml'
GAINS = {'x': {'kpp': 487.5, 'kvp': 0.0512, 'kvi': 0.875},
         'y': {'kpp': 455.25, 'kvp': 0.0433, 'kvi': 0.6125}}


def _gains(table, axis):
    return {name: getattr(getattr(table, axis), name) for name in ('kpp', 'kvp', 'kvi')}


def test_the_gain_lines_change_and_nothing_else(tmp_path):
    path = write_tuned_params(tmp_path / TUNED_PARAMS_FILE, TABLE, GAINS, note='a note')
    before, after = TABLE.read_text().splitlines(), path.read_text().splitlines()
    assert after[0] == '# a note' and len(after) == len(before) + 1
    changed = [(old, new) for old, new in zip(before, after[1:]) if old != new]
    assert len(changed) == 6
    for old, new in changed:
        name = old.split(':')[0].strip()
        assert name in ('kpp', 'kvp', 'kvi') and new.split(':')[0].strip() == name
        # The comment (the value's source) stays.
        assert old.split('#', 1)[1] == new.split('#', 1)[1]
    table = load_table_config(path)
    assert _gains(table, 'x') == GAINS['x'] and _gains(table, 'y') == GAINS['y']
    original = load_table_config(TABLE)
    assert table.x.table_mass == original.x.table_mass and table.trajectory == original.trajectory


def test_gains_from_a_wildcard_or_nested_entry_are_overridden_by_an_appended_one(tmp_path):
    source = tmp_path / 'nested.yaml'
    text = TABLE.read_text()
    # Both axes' kpp from one /**/axis_sim entry, Y's kvp in the nested form of a namespace.
    text = text.replace('    kpp: 460.0                  # [1/s] paper Table 2, before\n', '', 2)
    text = '/**/axis_sim:\n  ros__parameters:\n    kpp: 400.0\n' + text
    text += 'machine1:\n  y:\n    axis_sim:\n      ros__parameters: {kvp: 0.035}\n'
    source.write_text(text)
    for namespace in ('/', '/machine1'):
        result = tuned_params_text(source, GAINS, namespace)
        assert 'Tuned gains (they override the entries above)' in result
        path = write_tuned_params(tmp_path / 'tuned.yaml', source, GAINS, namespace)
        table = load_table_config(path, namespace)
        assert _gains(table, 'x') == GAINS['x'] and _gains(table, 'y') == GAINS['y']
        assert load_table_config(path, namespace).x.table_mass == 30.0


def test_every_run_writes_it_and_it_runs(tmp_path):
    out = tmp_path / 'run'
    assert cli.main(['offline', '--generations', '2', '--particles', '3', '--seed', '1',
                     '--no-figures', '--out', str(out)]) == 0
    result = json.loads((out / 'result.json').read_text())
    tuned = load_table_config(out / TUNED_PARAMS_FILE)
    assert _gains(tuned, 'x') == result['best']['gains']['x']
    assert _gains(tuned, 'y') == result['best']['gains']['y']
    # The tuned file is a params file for the next run: its initial gains are the tuned ones.
    again = tmp_path / 'again'
    assert cli.main(['offline', '--generations', '1', '--particles', '2', '--no-figures',
                     '--params-file', str(out / TUNED_PARAMS_FILE), '--out',
                     str(again)]) == 0
    assert json.loads((again / 'result.json').read_text())['initial']['gains'] == \
        result['best']['gains']


def test_gains_of_an_exact_entry_that_a_shared_one_sets_go_into_that_entry(tmp_path):
    source = tmp_path / 'exact.yaml'
    kpp_line = '    kpp: 460.0                  # [1/s] paper Table 2, before\n'
    text = TABLE.read_text().replace(kpp_line, '', 2)
    # kpp from a shared entry before both axes', and an exact /x/axis_sim entry of its own.
    source.write_text('/**/axis_sim:\n  ros__parameters:\n    kpp: 400.0\n' + text
                      + '/x/axis_sim:\n  ros__parameters:\n    table_mass: 31.0\n')
    path = write_tuned_params(tmp_path / 'tuned.yaml', source, GAINS)
    table = load_table_config(path)
    assert _gains(table, 'x') == GAINS['x'] and _gains(table, 'y') == GAINS['y']
    assert table.x.table_mass == 31.0
    assert not (tmp_path / 'tuned.yaml.tmp').exists()


def test_entry_values_are_edited_in_place_as_floats_and_a_missing_one_is_refused():
    text = (ROOT / 'config' / 'table.yaml').read_text()
    edited = with_entry_values(text, '/**/trajectory', {'radius': 2, 'feed': 2400.0})
    changed = [(old, new) for old, new in zip(text.splitlines(), edited.splitlines())
               if old != new]
    assert [new.split('#')[0].strip() for _, new in changed] == ['radius: 2.0', 'feed: 2400.0']
    assert all(old.split('#')[1] == new.split('#')[1] for old, new in changed)
    assert len(edited.splitlines()) == len(text.splitlines()) and edited.endswith('\n')
    with pytest.raises(ValueError, match='no entry /\\*\\*/trajectory with a one-line rim'):
        with_entry_values(text, '/**/trajectory', {'rim': 1.0})


def _changed_gain_lines(before: str, after: str) -> dict[str, list[str]]:
    """Gain name -> the values of the lines that differ, each as the text after the colon."""
    changed: dict[str, list[str]] = {}
    for old, new in zip(before.splitlines(), after.splitlines()):
        if old != new:
            name, value = new.split('#')[0].split(':')
            changed.setdefault(name.strip(), []).append(value.strip())
    return changed


# GAINS in the file's order (X's section before Y's), as repr writes them.
IN_PLACE = {'kpp': ['487.5', '455.25'], 'kvp': ['0.0512', '0.0433'], 'kvi': ['0.875', '0.6125']}


def test_by_default_the_root_namespace_entries_are_edited_in_place_without_a_note(tmp_path):
    # Entries of the root namespace's axis nodes only: the default namespace must be '/'.
    source = tmp_path / 'root.yaml'
    text = TABLE.read_text().replace('/**/x/axis_sim:', '/x/axis_sim:')
    source.write_text(text.replace('/**/y/axis_sim:', '/y/axis_sim:'))
    result = tuned_params_text(source, GAINS)
    assert len(result.splitlines()) == len(source.read_text().splitlines())
    assert result.splitlines()[0] == source.read_text().splitlines()[0]
    assert _changed_gain_lines(source.read_text(), result) == IN_PLACE


def test_a_file_in_a_directory_whose_name_holds_a_colon_is_still_edited_in_place(tmp_path):
    # Where a value came from is '<file>: <entry>'; only the last ': ' separates the two.
    source = tmp_path / 'machine: 1' / 'table.yaml'
    source.parent.mkdir()
    source.write_text(TABLE.read_text())
    result = tuned_params_text(source, GAINS, '/')
    assert 'Tuned gains' not in result
    assert _changed_gain_lines(TABLE.read_text(), result) == IN_PLACE


def test_axes_whose_file_sets_no_gains_get_an_entry_of_their_own(tmp_path):
    source = tmp_path / 'no_gains.yaml'
    kept = [line for line in TABLE.read_text().splitlines()
            if line.split(':')[0].strip() not in ('kpp', 'kvp', 'kvi')]
    source.write_text('\n'.join(kept) + '\n')
    result = tuned_params_text(source, GAINS, '/')
    appended = result.split('# Tuned gains (they override the entries above).\n')[1]
    assert appended.splitlines() == [
        '/x/axis_sim:', '  ros__parameters:',
        '    kpp: 487.5', '    kvp: 0.0512', '    kvi: 0.875',
        '/y/axis_sim:', '  ros__parameters:',
        '    kpp: 455.25', '    kvp: 0.0433', '    kvi: 0.6125']
    path = write_tuned_params(tmp_path / 'tuned.yaml', source, GAINS)
    table = load_table_config(path)
    assert _gains(table, 'x') == GAINS['x'] and _gains(table, 'y') == GAINS['y']


def test_gains_that_a_later_wildcard_entry_would_override_are_refused_and_nothing_written(
        tmp_path):
    # X has an exact entry before everything: rcl merges its tuned gains into that first
    # place, and the /**/axis_sim entry at the end would still win over them for kpp.
    source = tmp_path / 'late_wildcard.yaml'
    source.write_text('/x/axis_sim:\n  ros__parameters:\n    table_mass: 30.0\n'
                      + TABLE.read_text()
                      + '/**/axis_sim:\n  ros__parameters:\n    kpp: 400.0\n')
    target = tmp_path / 'tuned.yaml'
    with pytest.raises(ValueError) as refusal:
        write_tuned_params(target, source, GAINS)
    assert str(refusal.value) == (
        f"{target}: the x gains read back as {{'kpp': 400.0, 'kvp': 0.0512, 'kvi': 0.875}}, "
        f"not {{'kpp': 487.5, 'kvp': 0.0512, 'kvi': 0.875}} (a later wildcard entry of "
        f"{source} sets them)")
    assert not target.exists() and not (tmp_path / 'tuned.yaml.tmp').exists()
