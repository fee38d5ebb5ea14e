"""
The launch file starts the graph ``xy_tune online --processes`` starts.

``launch`` and ``launch_ros`` cannot be installed here (not on PyPI), so the launch file runs
against stand-ins of the few classes it uses, which record what it asks for; that is compared
with the process graph's command lines for the same table namespace.
"""

import importlib.util
import json
import sys
import types
from pathlib import Path

import pytest

from xy_tune.graph import ros_arguments
from xy_tune.graph_description import LAUNCH_ARGUMENTS, graph_nodes
from xy_tune.outputs import install_base

LAUNCH_FILE = Path(__file__).resolve().parents[1] / 'src' / 'xy_tune' / 'launch' / \
    'xy_tune.launch.py'


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration(_Recorded):
    def perform(self, context):
        return context[self.args[0]]


@pytest.fixture
def launch_module(monkeypatch):
    """Import the launch file with stand-ins for launch and launch_ros."""
    stand_ins = {
        'launch': {'LaunchDescription': _Recorded},
        'launch.actions': {'DeclareLaunchArgument': _Recorded, 'OpaqueFunction': _Recorded},
        'launch.substitutions': {'LaunchConfiguration': _LaunchConfiguration},
        'launch_ros': {}, 'launch_ros.actions': {'Node': _Recorded},
    }
    for name, members in stand_ins.items():
        module = types.ModuleType(name)
        module.__dict__.update(members)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('xy_tune_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _launched(module, **arguments):
    description = module.generate_launch_description()
    actions = description.args[0]
    declared = {a.args[0]: a.kwargs['default_value'] for a in actions[:-1]}
    assert declared == {name: default for name, (default, _) in LAUNCH_ARGUMENTS.items()}
    (function,) = actions[-1:]
    return function.kwargs['function']({**declared, **arguments})


def _parameters(arguments: list[str]) -> dict[str, str]:
    return dict(arguments[i + 1].split(':=', 1) for i, a in enumerate(arguments) if a == '-p')


def _remappings(arguments: list[str]) -> list[tuple[str, str]]:
    return [tuple(arguments[i + 1].split(':=', 1)) for i, a in enumerate(arguments)
            if a == '-r' and not arguments[i + 1].startswith('__ns:=')]


@pytest.mark.parametrize('namespace', ['/', '/machine1'])
def test_the_launch_file_starts_the_process_graph(launch_module, namespace, tmp_path):
    params_file = tmp_path / 'table.yaml'
    nodes = _launched(launch_module, namespace=namespace, params_file=str(params_file),
                      real_time_factor='0.0', samples_per_message='1000', autostart='true',
                      pace_by_demand='true')
    processes = graph_nodes(namespace)
    assert len(nodes) == len(processes) == 5
    for node, launch in zip(nodes, processes):
        command = ros_arguments(launch, params_file, {})
        kwargs = node.kwargs
        assert (kwargs['package'], kwargs['executable']) == (launch.package, launch.executable)
        assert kwargs['namespace'] == launch.namespace
        assert kwargs['namespace'] == '/' or f'__ns:={kwargs["namespace"]}' in command
        assert kwargs['name'] == launch.name
        assert kwargs['remappings'] == _remappings(command)
        assert kwargs['respawn'] == launch.respawn and (kwargs['respawn_delay'] > 0) \
            == launch.respawn
        file, extra = kwargs['parameters']
        assert file == str(params_file) and str(params_file) in command
        # The role parameters (axis: 'x') are the command line's -p values, quoted as JSON
        # (a bare y would be YAML's true), in the launch file as ros_arguments.
        assert _parameters(kwargs['ros_arguments']) == _parameters(command) == {
            name: json.dumps(value) for name, value in launch.parameters}
        assert not set(extra) & {name for name, _ in launch.parameters}
        assert extra['use_sim_time'] is False
    assert [n.kwargs['namespace'] for n in nodes] == [
        namespace, f'{namespace.rstrip("/")}/x', f'{namespace.rstrip("/")}/y', namespace,
        namespace]
    trajectory, tuner = nodes[0].kwargs['parameters'][1], nodes[-1].kwargs['parameters'][1]
    assert trajectory['real_time_factor'] == 0.0 and trajectory['samples_per_message'] == 1000
    assert trajectory['pace_by_demand'] is True
    assert tuner['autostart'] is True
    for axis_node in nodes[1:3]:
        assert axis_node.kwargs['remappings'] == [
            (topic, f'{namespace.rstrip("/")}/{topic}')
            for topic in ('path_setpoint', 'diagnostics')]


def test_the_launch_file_is_installed():
    installed = install_base() / 'xy_tune' / 'share' / 'xy_tune' / 'launch' / \
        LAUNCH_FILE.name
    assert installed.resolve().read_text() == LAUNCH_FILE.read_text()
