"""
Which package may import which, and which modules stay free of ROS (docs/architecture.md).

Read from the sources (every ``import`` and ``from ... import``, also inside functions) and
checked once more by importing the ROS-free cores in a fresh interpreter and looking at what
it loaded.
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PROJECT = ('xy_tune_common', 'servo_model', 'contour_eval', 'servo_axis_sim', 'ipso_tuner',
           'xy_tune', 'interfaces_msgs')

ALLOWED = {
    'xy_tune_common': set(),
    'servo_model': set(),
    'contour_eval': {'xy_tune_common', 'interfaces_msgs'},
    'servo_axis_sim': {'servo_model', 'xy_tune_common', 'interfaces_msgs'},
    # The tuner runs against any axis nodes that implement the interfaces: no simulator, no
    # evaluator code, no command line.
    'ipso_tuner': {'servo_model', 'xy_tune_common', 'interfaces_msgs'},
    'xy_tune': {'ipso_tuner', 'servo_axis_sim', 'servo_model', 'contour_eval',
                'xy_tune_common', 'interfaces_msgs'},
}
"""Package -> the project's packages it may import (besides itself)."""

ROS_FREE = (
    'xy_tune_common.gains', 'xy_tune_common.names', 'xy_tune_common.param_spec',
    'xy_tune_common.params_file',
    'servo_model.loop_margins', 'servo_model.measurement',
    'contour_eval.metrics', 'contour_eval.window_assembler',
    'servo_axis_sim.axis_model', 'servo_axis_sim.model_margins',
    'servo_axis_sim.frequency_response', 'servo_axis_sim.trajectory', 'servo_axis_sim.xy_table',
    'servo_axis_sim.table_config',
    'ipso_tuner.swarm', 'ipso_tuner.swarm_state', 'ipso_tuner.session', 'ipso_tuner.run_log',
    'ipso_tuner.tuning_run', 'ipso_tuner.margin_screen', 'ipso_tuner.tuner_config',
    'ipso_tuner.measurement_result',
    'xy_tune.twin', 'xy_tune.report_samples', 'xy_tune.report_tables', 'xy_tune.report_page',
)
"""The pure cores: plain numpy / scipy modules, no rclpy and no ROS message package."""

ROS_MODULES = ('rclpy', 'rosidl_runtime_py', 'interfaces_msgs', 'rcl_interfaces',
               'action_msgs', 'std_msgs', 'std_srvs', 'diagnostic_msgs')


def _modules(package: str) -> dict[str, Path]:
    root = SRC / package / package
    return {f'{package}.{path.stem}': path for path in sorted(root.glob('*.py'))}


def _imports(path: Path, module: str) -> set[str]:
    """Return the top-level names of everything ``path`` imports (relative ones resolved)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            names.add(module.split('.')[0] if node.level else node.module.split('.')[0])
    return names


def test_the_packages_are_the_ones_the_rules_name():
    python_packages = {path.parent.parent.name for path in SRC.glob('*/*/__init__.py')
                       if path.parent.name == path.parent.parent.name}
    assert python_packages == set(ALLOWED)


@pytest.mark.parametrize('package', sorted(ALLOWED))
def test_a_package_imports_only_what_its_rule_allows(package):
    offending = {}
    for module, path in _modules(package).items():
        project = {name for name in _imports(path, module) if name in PROJECT} - {package}
        if project - ALLOWED[package]:
            offending[module] = sorted(project - ALLOWED[package])
    assert offending == {}


def test_the_tuner_node_package_reaches_neither_the_simulator_nor_the_command_line():
    # Through any chain of its own imports: the closure over the project's modules.
    reached, todo = set(), [m for m in _modules('ipso_tuner')]
    every = {m: p for package in ALLOWED for m, p in _modules(package).items()}
    while todo:
        module = todo.pop()
        if module in reached:
            continue
        reached.add(module)
        for node in ast.walk(ast.parse(every[module].read_text(encoding='utf-8'))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module in every:
                todo.append(node.module)
            elif isinstance(node, ast.ImportFrom) and node.module in ALLOWED:
                todo.extend(f'{node.module}.{alias.name}' for alias in node.names
                            if f'{node.module}.{alias.name}' in every)
    packages = {module.split('.')[0] for module in reached}
    assert packages <= {'ipso_tuner', 'servo_model', 'xy_tune_common'}, sorted(packages)


@pytest.mark.parametrize('module', ROS_FREE)
def test_a_core_module_has_no_ros_import_in_its_source(module):
    package = module.split('.')[0]
    assert not _imports(_modules(package)[module], module) & set(ROS_MODULES)


def test_the_cores_load_no_ros_module_when_imported():
    code = ('import importlib, json, sys\n'
            f'for name in {list(ROS_FREE)!r}:\n'
            '    importlib.import_module(name)\n'
            'print(json.dumps(sorted({m.split(".")[0] for m in sys.modules})))')
    loaded = set(json.loads(subprocess.run([sys.executable, '-c', code], check=True,
                                           capture_output=True, text=True).stdout))
    assert not loaded & set(ROS_MODULES), sorted(loaded & set(ROS_MODULES))
