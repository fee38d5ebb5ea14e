"""``xy_tune apply``: a run's final gains onto the running axes, refused on another plant."""

import json
import threading
from pathlib import Path

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from xy_tune import cli
from servo_axis_sim.axis_sim_node import AxisSimNode

TABLE = Path(__file__).resolve().parents[1] / 'config' / 'table.yaml'


@pytest.fixture(scope='module')
def soft_table(tmp_path_factory):
    """The default table with soft initial gains (kpp 100 1/s): the tuning improves them."""
    path = tmp_path_factory.mktemp('apply') / 'soft.yaml'
    path.write_text(TABLE.read_text().replace('kpp: 460.0 ', 'kpp: 100.0 '))
    return path


@pytest.fixture(scope='module')
def finished_run(tmp_path_factory, soft_table):
    out = tmp_path_factory.mktemp('apply') / 'run'
    assert cli.main(['offline', '--generations', '2', '--particles', '3', '--seed', '4',
                     '--params-file', str(soft_table), '--no-figures', '--out',
                     str(out)]) == 0
    return out


@pytest.fixture
def live_axes(ros_context, soft_table):
    """Start the table's two axis nodes (spun in a thread); yield a function making them."""
    executor = SingleThreadedExecutor(context=ros_context)
    nodes, threads = [], []

    def start(**overrides):
        for axis in ('x', 'y'):
            node = AxisSimNode(context=ros_context, namespace=axis, cli_args=[
                '--ros-args', '--params-file', str(soft_table)], parameter_overrides=[
                Parameter(name, value=value) for name, value in overrides.get(axis, {}).items()])
            nodes.append(node)
            executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True)
        thread.start()
        threads.append(thread)
        return {node.get_namespace().strip('/'): node for node in nodes}
    try:
        yield start
    finally:
        executor.shutdown()
        for thread in threads:
            thread.join(timeout=30.0)
        for node in nodes:
            node.destroy_node()


def _gains(node):
    return {name: node.get_parameter(name).value for name in ('kpp', 'kvp', 'kvi')}


@pytest.mark.graph
def test_the_final_gains_go_onto_the_axes(finished_run, live_axes, capsys):
    axes = live_axes()
    result = json.loads((finished_run / 'result.json').read_text())
    assert result['best']['evaluation'] > 1, 'the initial gains stayed best: nothing to show'
    assert _gains(axes['x']) == result['initial']['gains']['x']
    assert cli.main(['apply', str(finished_run)]) == 0
    for axis in ('x', 'y'):
        assert _gains(axes[axis]) == result['best']['gains'][axis]
    assert '/x/axis_sim: kpp' in capsys.readouterr().out


@pytest.mark.graph
def test_another_plant_is_refused_with_the_differences(finished_run, live_axes, capsys):
    axes = live_axes(x={'table_mass': 35.0})
    before = {axis: _gains(node) for axis, node in axes.items()}
    assert cli.main(['apply', str(finished_run)]) == 1
    error = capsys.readouterr().err
    assert 'x.table_mass (run 30.0, axis 35.0)' in error and 'nothing was set' in error
    assert {axis: _gains(node) for axis, node in axes.items()} == before
