"""``xy_tune frf``: the plant measured through the axis node, written beside the model."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')

from xy_tune import cli  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def frictionless_table(tmp_path):
    """The default table with the Y axis's Coulomb and Stribeck friction off."""
    text = (ROOT / 'config' / 'table.yaml').read_text()
    y_entry = text.index('/**/y/axis_sim:')
    head, tail = text[:y_entry], text[y_entry:]
    for old, new in (('motor_coulomb_friction: 0.12', 'motor_coulomb_friction: 0.0'),
                     ('table_coulomb_friction: 40.0', 'table_coulomb_friction: 0.0'),
                     ('stribeck_ratio: 1.3', 'stribeck_ratio: 1.0')):
        assert old in tail
        tail = tail.replace(old, new, 1)
    path = tmp_path / 'frictionless.yaml'
    path.write_text(head + tail)
    return path


def test_the_measurement_through_the_axis_node_is_the_model_without_friction(tmp_path):
    out = tmp_path / 'frf'
    code = cli.main(['frf', '--axis', 'y', '--periods', '16', '--seed', '2',
                     '--params-file', str(frictionless_table(tmp_path)), '--out', str(out)])
    assert code == 0
    frf = json.loads((out / 'frf.json').read_text())
    frequency = np.array(frf['frequency_hz'])
    assert frf['axis'] == 'y' and frequency[0] == pytest.approx(11.72, abs=0.01)
    for name in ('magnitude_db', 'phase_deg', 'coherence', 'model_magnitude_db',
                 'model_phase_deg'):
        assert len(frf[name]) == frequency.size, name
    assert 0.0 < frf['peak_motion_mm'] < 0.03
    # The Y axis's mode is at 139 Hz: below it the measurement is the model.
    band = (frequency >= 60.0) & (frequency <= 110.0)
    magnitude = np.array(frf['magnitude_db']) - np.array(frf['model_magnitude_db'])
    phase = np.array(frf['phase_deg']) - np.array(frf['model_phase_deg'])
    assert np.max(np.abs(magnitude[band])) < 0.75
    assert np.max(np.abs((phase[band] + 180.0) % 360.0 - 180.0)) < 4.0
    measured, model = (frf['margins'][where]['velocity_loop'] for where in ('measured', 'model'))
    assert measured['gain_margin_db'] == pytest.approx(model['gain_margin_db'], abs=0.5)
    assert measured['phase_margin_deg'] == pytest.approx(model['phase_margin_deg'], abs=3.0)
    assert (out / 'frf_bode.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_an_out_directory_holding_something_is_refused_and_left_untouched(tmp_path, capsys):
    out = tmp_path / 'full'
    out.mkdir()
    (out / 'frf.json').write_text('{"earlier": true}\n')
    before = hashlib.sha256((out / 'frf.json').read_bytes()).hexdigest()
    assert cli.main(['frf', '--axis', 'x', '--out', str(out)]) == 2
    assert 'not empty' in capsys.readouterr().err
    assert hashlib.sha256((out / 'frf.json').read_bytes()).hexdigest() == before
    assert sorted(p.name for p in out.iterdir()) == ['frf.json']


def test_beside_a_running_axis_of_the_namespace_frf_refuses_and_starts_no_second_node(
        ros_context, tmp_path, capsys):
    from servo_axis_sim.axis_sim_node import AxisSimNode

    running = AxisSimNode(context=ros_context, namespace='/m1/x')
    try:
        out = tmp_path / 'frf'
        assert cli.main(['frf', '--axis', 'x', '--namespace', '/m1', '--out', str(out)]) == 2
        error = capsys.readouterr().err
        assert 'graph runs already in namespace /m1 (/m1/x/axis_sim)' in error, error
        assert 'Traceback' not in error and not out.exists()
    finally:
        running.destroy_node()
