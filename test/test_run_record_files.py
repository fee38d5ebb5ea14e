"""
The run directory's own files: result.json with launch.json, the params file the tuner node
writes, strict JSON, new run directories and the refusal of a finished run (no ROS).
"""

import json
import math

import numpy as np
import pytest
import yaml

from ipso_tuner import run_log
from ipso_tuner.run_log import (default_run_dir, read_result, resume_header, write_json,
                                write_params_file)
from ipso_tuner.session import TuningSession
from ipso_tuner.swarm import SwarmOptions
from xy_tune_common.gains import GainBounds
from xy_tune_common.params_file import node_parameters, read_params_file


def test_launch_json_adds_its_entries_and_the_model_margins_to_the_record(tmp_path):
    result = {'outcome': 'succeeded', 'initial': {'gains': 'g0'}, 'best': {'gains': 'g1'},
              'wall_time_s': 3.0}
    launch = {'graph': 'processes', 'command_wall_time_s': 9.5, 'warnings': ['w'],
              'model_margins': {'initial': {'margins': 'm0'},
                                'best': {'margins': 'm1', 'margin_check': 'c1'}}}
    (tmp_path / 'result.json').write_text(json.dumps(result))
    (tmp_path / 'launch.json').write_text(json.dumps(launch))
    assert read_result(tmp_path) == {
        'outcome': 'succeeded', 'wall_time_s': 3.0, 'graph': 'processes',
        'command_wall_time_s': 9.5, 'warnings': ['w'],
        'initial': {'gains': 'g0', 'margins': 'm0'},
        'best': {'gains': 'g1', 'margins': 'm1', 'margin_check': 'c1'}}
    # Neither file is changed by reading.
    assert json.loads((tmp_path / 'result.json').read_text()) == result
    assert json.loads((tmp_path / 'launch.json').read_text()) == launch


def test_a_record_without_launch_json_or_its_margins_is_the_result(tmp_path):
    result = {'outcome': 'canceled', 'best': None}
    (tmp_path / 'result.json').write_text(json.dumps(result))
    assert read_result(tmp_path) == result
    (tmp_path / 'launch.json').write_text(json.dumps({'graph': 'in-process'}))
    assert read_result(tmp_path) == {**result, 'graph': 'in-process'}
    # Margins of a record without a best: only those it has.
    (tmp_path / 'launch.json').write_text(json.dumps(
        {'model_margins': {'best': {'margins': 'm1'}}}))
    assert read_result(tmp_path) == result


def test_strict_json_has_no_nan_and_plain_numbers(tmp_path):
    path = tmp_path / 'doc.json'
    write_json(path, {'a': math.nan, 'b': [np.float64(1.5), np.inf], 'c': np.arange(3),
                      'd': np.int64(4), 'e': (1, -math.inf)})
    text = path.read_text(encoding='utf-8')
    assert json.loads(text) == {'a': None, 'b': [1.5, None], 'c': [0, 1, 2], 'd': 4,
                                'e': [1, None]}
    assert 'NaN' not in text and 'Infinity' not in text and text.endswith('\n')
    assert [p.name for p in tmp_path.iterdir()] == ['doc.json']


def test_the_params_file_the_node_writes_reads_back_as_written(tmp_path):
    sections = {'/m1/y/axis_sim': {'ros__parameters': {
        'axis': 'y', 'kpp': np.float64(480.0), 'compliant_screw': True, 'seed': 7,
        'position_feedback': 'motor_encoder'}},
        '/m1/trajectory': {'ros__parameters': {'radius': 10.0, 'hold': False}}}
    path = write_params_file(tmp_path / 'tuned_params.yaml', sections,
                             header='The parameters after the run, read from the nodes.')
    text = path.read_text(encoding='utf-8')
    assert text.startswith('# The parameters after the run, read from the nodes.\n')
    # Every string quoted: rcl would read a bare y as a boolean.
    assert "'axis': 'y'" in text and "'position_feedback': 'motor_encoder'" in text
    assert list(yaml.safe_load(text)) == ['/m1/y/axis_sim', '/m1/trajectory']
    entries = read_params_file(path)
    assert node_parameters(entries, '/m1/y/axis_sim')[0] == {
        'axis': 'y', 'kpp': 480.0, 'compliant_screw': True, 'seed': 7,
        'position_feedback': 'motor_encoder'}
    assert node_parameters(entries, '/m1/trajectory')[0] == {'radius': 10.0, 'hold': False}
    # 60 words of 4 letters wrapped at 96: 19 words (94 characters) a line, so the comment
    # lines are '# ' and 19, 19, 19 and 3 words.
    long = write_params_file(tmp_path / 'long.yaml', sections, header='word ' * 60)
    comments = [line for line in long.read_text().splitlines() if line.startswith('#')]
    assert [len(line) for line in comments] == [96, 96, 96, 16]
    bare = write_params_file(tmp_path / 'bare.yaml', sections)
    assert not bare.read_text().startswith('#')


def test_a_new_run_directory_is_never_one_that_exists(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(run_log.time, 'strftime', lambda _: '20261222-050000')
    first = default_run_dir()
    assert first.as_posix() == 'runs/20261222-050000'
    for name in ('20261222-050000', '20261222-050000-2', '20261222-050000-3'):
        (tmp_path / 'runs' / name).mkdir(parents=True)
    assert default_run_dir().as_posix() == 'runs/20261222-050000-4'


def test_resume_of_a_finished_run_is_refused_with_its_count(tmp_path):
    session = TuningSession.new(mode='offline', algorithm='pso', seed=1, generations=1,
                                particles=1, bounds={'x': GainBounds(), 'y': GainBounds()},
                                options=SwarmOptions(), output_dir=tmp_path)
    session.checkpoint()
    session.close()
    (tmp_path / 'result.json').write_text(json.dumps({'outcome': 'succeeded',
                                                      'evaluations': 301}))
    with pytest.raises(ValueError, match=r'that run finished \(301 evaluations, outcome '
                                         r'succeeded\); nothing to resume'):
        resume_header(tmp_path)
