"""The README stays true: its node reference is what the nodes declare, its commands exist."""

import importlib.util
import json
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _node_reference():
    spec = importlib.util.spec_from_file_location('node_reference',
                                                  ROOT / 'scripts' / 'node_reference.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_node_reference_matches_the_live_nodes():
    reference = _node_reference()
    readme = (ROOT / 'README.md').read_text()
    assert reference.readme_block(readme) == reference.generate(), \
        'README is stale: run `python scripts/node_reference.py --write`'


def test_readme_commands_are_make_targets_and_ci_runs_the_test_command():
    readme = (ROOT / 'README.md').read_text()
    makefile = (ROOT / 'Makefile').read_text()
    for target in re.findall(r'^make (\w+)', readme, flags=re.MULTILINE):
        assert re.search(rf'^{target}:', makefile, flags=re.MULTILINE), target
    assert 'make test' in (ROOT / '.ci' / 'run').read_text()


def _node_by_node_commands(readme: str) -> list[list[str]]:
    """The README's node-by-node block: one argument list per `ros2 run` line."""
    import shlex

    block = readme.split('or node by node', 1)[1].split('```bash', 1)[1].split('```', 1)[0]
    return [shlex.split(line) for line in block.splitlines() if line.startswith('ros2 run ')]


@pytest.mark.graph
def test_the_readme_node_by_node_commands_run_a_tuning_as_written(tmp_path):
    # `ros2 run PKG EXE ARGS` is the installed executable with ARGS (no ros2 CLI here); the
    # table goes into a namespace of the test's own, and the tuning is made short.
    commands = _node_by_node_commands((ROOT / 'README.md').read_text())
    assert [c[2:4] for c in commands] == [['servo_axis_sim', 'trajectory'],
                                          ['servo_axis_sim', 'axis_sim'],
                                          ['servo_axis_sim', 'axis_sim'],
                                          ['contour_eval', 'contour_evaluator'],
                                          ['ipso_tuner', 'ipso_tuner']]
    out = tmp_path / 'run'
    processes = []
    try:
        for command in commands:
            package, executable, *arguments = command[2:]
            arguments = [a.replace('/machine1', '/readme_table') for a in arguments]
            if executable == 'ipso_tuner':
                arguments += ['-p', 'generations:=2', '-p', 'particles:=2',
                              '-p', f'output_dir:={out}']
            processes.append(subprocess.Popen(
                [str(ROOT / 'install' / package / 'lib' / package / executable), *arguments],
                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                start_new_session=True))
        for _ in range(6000):
            # The node's run directory is complete with its tuned_params.yaml, the last file.
            if (out / 'tuned_params.yaml').exists() or any(p.poll() is not None
                                                           for p in processes):
                break
            time.sleep(0.05)
        # The node's run applies to the running table as xy_tune's runs do.
        applied = subprocess.run(
            [str(ROOT / 'install' / 'xy_tune' / 'lib' / 'xy_tune' / 'xy_tune'), 'apply',
             str(out), '--namespace', '/readme_table'], cwd=ROOT, capture_output=True,
            text=True, timeout=120, check=False)
    finally:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        outputs = [process.communicate(timeout=60)[0] for process in processes]
    assert [p.returncode for p in processes] == [0] * 5, outputs
    result = json.loads((out / 'result.json').read_text())
    assert result['outcome'] == 'succeeded' and result['evaluations'] == 1 + 2 * 2, result
    assert result['namespace'] == '/readme_table'
    # What the node wrote is the axes' whole parameter set with the final gains, by their
    # names in the table's namespace, and what apply sets is those gains.
    tuned = yaml.safe_load((out / 'tuned_params.yaml').read_text())
    assert set(tuned) == {'/readme_table/x/axis_sim', '/readme_table/y/axis_sim',
                          '/readme_table/trajectory'}
    for axis in 'xy':
        held = tuned[f'/readme_table/{axis}/axis_sim']['ros__parameters']
        assert {gain: held[gain] for gain in ('kpp', 'kvp', 'kvi')} == \
            result['final']['gains'][axis]
        assert held['axis'] == axis and 'screw_lead' in held and 'use_sim_time' not in held
    assert applied.returncode == 0, applied.stdout + applied.stderr
    final = result['final']['gains']
    assert f"/readme_table/x/axis_sim: kpp {final['x']['kpp']:.6g}" in applied.stdout
