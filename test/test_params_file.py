"""The params-file reader follows rcl's rules: the nodes and the twin read every file alike."""

import dataclasses
from pathlib import Path

import pytest
import yaml

from ipso_tuner.ipso_tuner_node import IpsoTunerNode
from ipso_tuner.tuner_config import TunerSettings, load_tuner_config
from servo_axis_sim.axis_sim_node import AxisSimNode
from xy_tune_common.params_file import (join_name, node_name_matches, node_parameters,
                                        read_params_file)
from servo_axis_sim.table_config import load_table_config
from servo_axis_sim.trajectory_node import TrajectoryNode

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('pattern, name, expected', [
    ('/**', '/x/axis_sim', True), ('/**', '/trajectory', True),
    ('/**/axis_sim', '/x/axis_sim', True), ('/**/axis_sim', '/m1/x/axis_sim', True),
    ('/**/x/axis_sim', '/x/axis_sim', True), ('/**/x/axis_sim', '/m1/x/axis_sim', True),
    ('/**/x/axis_sim', '/m1/y/axis_sim', False), ('/*/axis_sim', '/x/axis_sim', True),
    ('/*/axis_sim', '/m1/x/axis_sim', False), ('/x/axis_sim', '/x/axis_sim', True),
    ('/x/axis_sim', '/m1/x/axis_sim', False), ('/m1/**', '/m1/x/axis_sim', True),
    ('/m1/**', '/m2/x/axis_sim', False), ('/*', '/trajectory', True),
    ('/*', '/x/axis_sim', False), ('/x/axis*', '/x/axis_sim', False),
])
def test_node_names_match_as_rcl_wildcards(pattern, name, expected):
    assert node_name_matches(pattern, name) is expected


def test_entries_apply_in_file_order_and_nested_keys_are_namespaces(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters: {kpp: 100.0, kvp: 0.02}\n'
                    'm1:\n  x:\n    axis_sim:\n      ros__parameters: {kpp: 200.0}\n'
                    '/**/axis_sim:\n  ros__parameters: {kvp: 0.05, bounds: {x: {kpp: [1, 2]}}}\n')
    entries = read_params_file(path)
    assert [e.node for e in entries] == ['/**', '/m1/x/axis_sim', '/**/axis_sim']
    values, sources = node_parameters(entries, '/m1/x/axis_sim')
    assert values == {'kpp': 200.0, 'kvp': 0.05, 'bounds.x.kpp': [1, 2]}
    assert sources['kvp'].endswith(': /**/axis_sim')
    assert node_parameters(entries, '/m2/x/axis_sim')[0]['kpp'] == 100.0
    assert join_name('/m1', 'x/axis_sim') == '/m1/x/axis_sim'
    assert join_name('/m1', '/x/axis_sim') == '/x/axis_sim'
    assert join_name('/', 'trajectory') == '/trajectory'


def _table_text() -> str:
    return (ROOT / 'config' / 'table.yaml').read_text() + '\n'


def _nested(namespace: str, entry: dict) -> dict:
    """Return ``entry`` inside one mapping level per token of ``namespace``."""
    for token in reversed([t for t in namespace.split('/') if t]):
        entry = {token: entry}
    return entry


FILES = {
    'exact keys': lambda ns: _table_text().replace('/**/x/axis_sim:', f'{ns}/x/axis_sim:'),
    'wildcard keys': lambda ns: _table_text(),
    'a /** entry overridden by a later one': lambda ns: (
        '/**:\n  ros__parameters:\n    use_sim_time: false\n'
        + _table_text() + '/**/x/axis_sim:\n  ros__parameters:\n    kpp: 300.0\n'
        '    table_mass: 35.0\n'),
    'a /* entry: one namespace level': lambda ns: _table_text() + (
        '/*/x/axis_sim:\n  ros__parameters:\n    kvi: 0.7\n'),
    'a key repeated in the file (merged, not replaced)': lambda ns: _table_text() + (
        '/**/y/axis_sim:\n  ros__parameters:\n    kpp: 300.0\n    kvi: 6e-1\n'),
    'rcl\'s scalars: 1e3, 010, yes': lambda ns: _table_text() + (
        f'{ns}/x/axis_sim:\n  ros__parameters:\n    kpp: 4.5e2\n    seed: 010\n'
        f'    compliant_screw: yes\n'),
    'the tuner in a nested mapping': lambda ns: _table_text() + yaml.safe_dump(
        _nested(ns, {'ipso_tuner': {'ros__parameters': {
            'algorithm': 'pso', 'bounds': {'x': {'kpp': [60.0, 450.0]}}}}})),
}


def _node_values(node, names):
    return {name: node.get_parameter(name).value for name in names}


def _as_plain(value):
    return [float(v) for v in value] if hasattr(value, 'tolist') or isinstance(
        value, (list, tuple)) else value


@pytest.mark.graph
@pytest.mark.parametrize('namespace', ['/', '/machine1'])
@pytest.mark.parametrize('name', sorted(FILES))
def test_nodes_and_twin_read_every_file_alike(ros_context, tmp_path, namespace, name):
    path = tmp_path / 'params.yaml'
    path.write_text(FILES[name](namespace.rstrip('/')))
    table = load_table_config(path, namespace)
    tuner = load_tuner_config(path, namespace)
    arguments = ['--ros-args', '--params-file', str(path)]
    nodes = []
    try:
        for axis in ('x', 'y'):
            node = AxisSimNode(context=ros_context, namespace=join_name(namespace, axis),
                               cli_args=arguments)
            nodes.append(node)
            expected = dataclasses.asdict(getattr(table, axis))
            assert _node_values(node, expected) == expected, (axis, name)
        trajectory = TrajectoryNode(context=ros_context, namespace=namespace, cli_args=arguments)
        nodes.append(trajectory)
        circle = dataclasses.asdict(table.trajectory)
        assert _node_values(trajectory, circle) == circle
        tuner_node = IpsoTunerNode(context=ros_context, namespace=namespace, cli_args=arguments)
        nodes.append(tuner_node)
        settings = dataclasses.asdict(tuner.settings)
        assert _node_values(tuner_node, settings) == settings
        for axis, bounds in tuner.bounds.items():
            for gain, pair in dataclasses.asdict(bounds).items():
                live = _as_plain(tuner_node.get_parameter(f'bounds.{axis}.{gain}').value)
                assert live == [float(v) for v in pair]
    finally:
        for node in nodes:
            node.destroy_node()
    if name == 'a /** entry overridden by a later one':
        assert table.x.kpp == 300.0 and table.x.table_mass == 35.0
    if name == 'a /* entry: one namespace level':
        # /*/x/axis_sim is /machine1/x/axis_sim, not /x/axis_sim (one token for the *).
        assert table.x.kvi == (0.6 if namespace == '/' else 0.7)
    if name == 'a key repeated in the file (merged, not replaced)':
        assert (table.y.kpp, table.y.kvi, table.y.table_mass) == (300.0, 0.6, 60.0)
    if name == 'rcl\'s scalars: 1e3, 010, yes':
        assert (table.x.kpp, table.x.seed, table.x.compliant_screw) == (450.0, 8, True)
    if name == 'the tuner in a nested mapping':
        assert tuner.settings.algorithm == 'pso' and tuner.bounds['x'].kpp == (60.0, 450.0)


@pytest.mark.graph
def test_a_file_written_from_the_live_nodes_is_a_table_for_the_twin(ros_context, tmp_path):
    """What ``ros2 param dump`` writes: every declared parameter, ROS's own included."""
    arguments = ['--ros-args', '--params-file', str(ROOT / 'config' / 'table.yaml')]
    nodes = [AxisSimNode(context=ros_context, namespace='x', cli_args=arguments),
             AxisSimNode(context=ros_context, namespace='y', cli_args=arguments),
             TrajectoryNode(context=ros_context, cli_args=arguments),
             IpsoTunerNode(context=ros_context, cli_args=arguments)]
    try:
        dump = {}
        for node in nodes:
            values = {}
            for name in node.list_parameters([], 0).names:
                value = node.get_parameter(name).value
                values[name] = value.tolist() if hasattr(value, 'tolist') else (
                    list(value) if isinstance(value, tuple) else value)
            dump[node.get_fully_qualified_name()] = {'ros__parameters': values}
    finally:
        for node in nodes:
            node.destroy_node()
    assert 'start_type_description_service' in dump['/x/axis_sim']['ros__parameters']
    assert 'fault_drop_fraction' in dump['/x/axis_sim']['ros__parameters']
    path = tmp_path / 'dump.yaml'

    class Quoting(yaml.SafeDumper):
        """Quote every string: rcl reads a bare ``y`` as true (PyYAML leaves it bare)."""

    Quoting.add_representer(str, lambda dumper, text: dumper.represent_scalar(
        'tag:yaml.org,2002:str', text, style="'"))
    path.write_text(yaml.dump(dump, Dumper=Quoting))
    assert load_table_config(path) == load_table_config(ROOT / 'config' / 'table.yaml')
    assert load_tuner_config(path).settings == TunerSettings()


def test_unknown_keys_are_refused_naming_the_file_and_entry(tmp_path):
    path = tmp_path / 'typo.yaml'
    path.write_text(_table_text() + '/**/x/axis_sim:\n  ros__parameters:\n    kppp: 300.0\n')
    with pytest.raises(ValueError, match=r'typo.yaml: /\*\*/x/axis_sim: unknown parameter kppp'):
        load_table_config(path)
    path.write_text(_table_text() + '/**/ipso_tuner:\n  ros__parameters:\n    algorithm: ga\n')
    with pytest.raises(ValueError, match='algorithm must be one of ipso, pso'):
        load_tuner_config(path)


@pytest.mark.graph
def test_a_name_repeated_in_a_later_file_merges_where_it_first_appeared(ros_context, tmp_path):
    first, second = tmp_path / 'first.yaml', tmp_path / 'second.yaml'
    first.write_text(_table_text() + '/x/axis_sim:\n  ros__parameters:\n    kvi: 0.1\n'
                     '/**/axis_sim:\n  ros__parameters:\n    kvi: 0.2\n')
    second.write_text('/x/axis_sim:\n  ros__parameters:\n    kvi: 0.3\n')
    node = AxisSimNode(context=ros_context, namespace='x', cli_args=[
        '--ros-args', '--params-file', str(first), '--params-file', str(second)])
    try:
        live = node.get_parameter('kvi').value
    finally:
        node.destroy_node()
    entries = read_params_file(first) + read_params_file(second)
    # /x/axis_sim's later value merges into its first place, before /**/axis_sim: 0.2 wins.
    assert node_parameters(entries, '/x/axis_sim')[0]['kvi'] == live == 0.2
