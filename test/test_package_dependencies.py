"""Every package.xml declares what its Python modules import, and nothing else."""

import ast
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PYTHON_PACKAGES = ('xy_tune_common', 'servo_model', 'servo_axis_sim', 'contour_eval', 'ipso_tuner',
                   'xy_tune')
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'numba': 'python3-numba',
               'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
               'rosbags': 'python3-rosbags-pip'}
"""Third-party Python modules -> their rosdep keys (rosbags has only a pip key)."""
RUNTIME_ONLY = {'rosidl_default_runtime'}


def _imports(package: str) -> set[str]:
    modules = set()
    sources = [*(SRC / package / package).glob('*.py'), *(SRC / package / 'launch').glob('*.py')]
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                modules.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules.add(node.module.split('.')[0])
    return {m for m in modules if m not in sys.stdlib_module_names and m != package}


def _declared(package: str) -> set[str]:
    root = ElementTree.parse(SRC / package / 'package.xml').getroot()
    return {element.text.strip() for tag in ('depend', 'exec_depend')
            for element in root.iter(tag)}


@pytest.mark.parametrize('package', PYTHON_PACKAGES)
def test_run_dependencies_are_the_imports(package):
    needed = {ROSDEP_KEYS.get(module, module) for module in _imports(package)}
    assert _declared(package) == needed


def test_the_interfaces_declare_what_their_definitions_use():
    declared = _declared('interfaces_msgs')
    used = set()
    for path in (SRC / 'interfaces_msgs').glob('*/*.*'):
        if path.suffix in ('.msg', '.srv', '.action'):
            for line in path.read_text().splitlines():
                field = line.split('#')[0].split()
                if field and '/' in field[0]:
                    used.add(field[0].split('/')[0])
    # An action needs action_msgs (goal ids, status) besides its fields' packages.
    used.add('action_msgs')
    assert declared - RUNTIME_ONLY == used
