"""The params-file reader against hand-computed merges and against what live rclpy nodes get.

The expected parameters below are worked out by hand from rcl's rules (one parameter table per
node name, in the order the names first appear over all files; every matching table applies in
that order, later ones winning parameter by parameter; ``*`` one token, ``**`` any number). The
live nodes are plain rclpy nodes that declare whatever their overrides hold, each in its own
Context initialised with ``--ros-args --params-file ...`` (rclpy.init(args=...)) or given the
files as its own ``cli_args``: rcl's parser and rclpy's matching are the reference.
"""

import contextlib

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from xy_tune.graph import release_context
from xy_tune_common.params_file import (matching_entries, merge_entries, node_parameters,
                                        read_params_file)

ROS_OWN = ('use_sim_time', 'start_type_description_service')

FIRST = """\
/**:
  ros__parameters:
    a: 1
    b: 'one'
    shared: 1.5
/m1/*:
  ros__parameters:
    a: 2
    star: true
m1:
  x:
    node:
      ros__parameters:
        c: 3
        nested:
          deep: 4.0
/**/node:
  ros__parameters:
    a: 6
    f: 010
/**:
  ros__parameters:
    d: 5
    a: 11
"""
"""The second ``/**`` is the same table as the first: it adds ``d`` and sets ``a`` there,
before ``/m1/*`` and ``/**/node``; ``b`` and ``shared`` stay."""

SECOND = """\
/m1/x/node:
  ros__parameters:
    c: 30
/**:
  ros__parameters:
    a: 7
    g: 0x10
/**/node:
  ros__parameters:
    e: 'later'
    h: yes
    i: 1_000
    j: .5
"""
"""A later file: its ``/**`` and ``/**/node`` merge into the first file's tables, in their
places (so ``/**/node``'s ``a: 6`` still beats ``/**``'s ``a: 7``)."""

# By hand, node by node (FIRST then SECOND).
_EVERYWHERE = {'a': 7, 'b': 'one', 'shared': 1.5, 'd': 5, 'g': 16}
_NODE = {'a': 6, 'f': 8, 'e': 'later', 'h': True, 'i': '1_000', 'j': 0.5}
EXPECTED_BOTH = {
    '/m1/x/node': {**_EVERYWHERE, **_NODE, 'c': 30, 'nested.deep': 4.0},
    '/m1/node': {**_EVERYWHERE, 'star': True, **_NODE},
    '/node': {**_EVERYWHERE, **_NODE},
    '/m1/x': {**_EVERYWHERE, 'a': 2, 'star': True},
    '/other/x/thing': dict(_EVERYWHERE),
}
EXPECTED_FIRST = {
    '/m1/x/node': {'a': 6, 'b': 'one', 'shared': 1.5, 'd': 5, 'c': 3, 'nested.deep': 4.0,
                   'f': 8},
    '/m1/node': {'a': 6, 'b': 'one', 'shared': 1.5, 'd': 5, 'star': True, 'f': 8},
    '/m1/x': {'a': 2, 'b': 'one', 'shared': 1.5, 'd': 5, 'star': True},
    '/other/x/thing': {'a': 11, 'b': 'one', 'shared': 1.5, 'd': 5},
}


def _split(fully_qualified_name):
    namespace, _, name = fully_qualified_name.rpartition('/')
    return namespace or '/', name


@contextlib.contextmanager
def _context(args):
    context = Context()
    rclpy.init(args=['params_file_test', *args], context=context)
    try:
        yield context
    finally:
        release_context(context)


def _live_parameters(context, fully_qualified_name, cli_args=None, overrides=()):
    """Return what a node of that name gets from its overrides (ROS's own left out)."""
    namespace, name = _split(fully_qualified_name)
    node = Node(name, namespace=namespace, context=context, cli_args=cli_args,
                parameter_overrides=list(overrides), allow_undeclared_parameters=True,
                automatically_declare_parameters_from_overrides=True)
    try:
        assert node.get_fully_qualified_name() == fully_qualified_name
        return {name: node.get_parameter(name).value
                for name in node.list_parameters([], 0).names if name not in ROS_OWN}
    finally:
        node.destroy_node()


@pytest.fixture
def files(tmp_path):
    first, second = tmp_path / 'first.yaml', tmp_path / 'second.yaml'
    first.write_text(FIRST)
    second.write_text(SECOND)
    return first, second


def test_the_reader_gives_the_hand_computed_parameters(files):
    first, second = files
    both = read_params_file(first) + read_params_file(second)
    for node, expected in EXPECTED_BOTH.items():
        assert node_parameters(both, node)[0] == expected, node
    for node, expected in EXPECTED_FIRST.items():
        assert node_parameters(read_params_file(first), node)[0] == expected, node


def test_a_repeated_name_is_one_entry_in_its_first_place(files):
    first, second = files
    entries = read_params_file(first)
    # The file's repeated /** key is merged by the reader: four entries, /** first and whole.
    assert [e.node for e in entries] == ['/**', '/m1/*', '/m1/x/node', '/**/node']
    assert entries[0].parameters == {'a': 11, 'b': 'one', 'shared': 1.5, 'd': 5}
    merged = merge_entries(entries + read_params_file(second))
    assert [e.name for e in merged] == ['/**', '/m1/*', 'm1/x/node', '/**/node', '/m1/x/node']
    assert merged[0].parameters == {'a': 7, 'b': 'one', 'shared': 1.5, 'd': 5, 'g': 16}
    assert merged[3].parameters == {'a': 6, 'f': 8, **{k: _NODE[k] for k in 'ehij'}}
    assert [e.node for e in matching_entries(merged, '/m1/node')] == ['/**', '/m1/*', '/**/node']
    values, sources = node_parameters(merged, '/m1/x/node')
    assert sources['a'].endswith('first.yaml: /**/node')  # the table's first file
    assert sources['c'] == f'{second}: /m1/x/node' and sources['g'].endswith(': /**')


@pytest.mark.graph
def test_live_nodes_of_a_context_get_what_the_reader_gives(files):
    first, second = files
    both = read_params_file(first) + read_params_file(second)
    with _context(['--ros-args', '--params-file', str(first),
                   '--params-file', str(second)]) as context:
        for node, expected in EXPECTED_BOTH.items():
            live = _live_parameters(context, node)
            assert live == expected, node
            assert node_parameters(both, node)[0] == live, node


@pytest.mark.graph
def test_a_node_s_own_params_files_give_what_the_reader_gives(files, ros_context):
    first, second = files
    for node, expected in EXPECTED_FIRST.items():
        live = _live_parameters(ros_context, node, ['--ros-args', '--params-file', str(first)])
        assert live == expected == node_parameters(read_params_file(first), node)[0], node
    # In the other order SECOND's tables come first and FIRST's /** merges into SECOND's
    # (a: 11), /**/node too (a: 6); /m1/* now comes after /**/node: its a: 2 wins.
    node = '/m1/node'
    live = _live_parameters(ros_context, node, ['--ros-args', '--params-file', str(second),
                                                '--params-file', str(first)])
    reversed_entries = read_params_file(second) + read_params_file(first)
    assert live == node_parameters(reversed_entries, node)[0]
    assert (live['a'], live['star'], live['g'], live['d']) == (2, True, 16, 5)


@pytest.mark.graph
def test_explicit_overrides_beat_every_params_file_entry(files):
    """rclpy's order, which the graph launcher relies on: parameter_overrides over the files."""
    first, _ = files
    with _context(['--ros-args', '--params-file', str(first)]) as context:
        live = _live_parameters(context, '/m1/x/node',
                                overrides=[Parameter('a', value=99), Parameter('z', value='z')])
    assert live == {**EXPECTED_FIRST['/m1/x/node'], 'a': 99, 'z': 'z'}


KEYS_AND_NUMBERS = """\
machine:
  y:
    node:
      ros__parameters:
        on: 1
        negative_octal: -010
        positive_octal: +010
        two_digit_octal: 07
"""

READ_AS_RCL = {
    # rcl reads every key as text (the node /machine/y/node, a parameter called on; YAML 1.1
    # would read y and on as booleans), and an integer as strtol(text, NULL, 0) does: a 0
    # after the sign makes it octal.
    'keys that look boolean, signed and short octals': (
        KEYS_AND_NUMBERS, '/machine/y/node',
        {'on': 1, 'negative_octal': -8, 'positive_octal': 8, 'two_digit_octal': 7}),
    # A key repeated in one file with its value's kind changing (a YAML loader would keep the
    # last value only).
    'a mapping, then a scalar of its name': (
        '/**:\n  ros__parameters:\n    a:\n      b: 1\n    a: 3\n', '/n', {'a.b': 1, 'a': 3}),
    'the same in a repeated entry': (
        '/**:\n  ros__parameters:\n    a:\n      b: 1\n/**:\n  ros__parameters:\n    a: 3\n',
        '/n', {'a.b': 1, 'a': 3}),
    'a scalar, then a mapping of its name': (
        '/**:\n  ros__parameters:\n    a: 3\n    a:\n      b: 1\n', '/n', {'a.b': 1}),
    'two mappings': (
        '/**:\n  ros__parameters:\n    a: {b: 1, c: 2}\n    a: {c: 4, d: 5}\n', '/n',
        {'a.b': 1, 'a.c': 4, 'a.d': 5}),
}
"""File text, node, and the node's parameters worked out by hand as rcl gives them."""


@pytest.mark.graph
@pytest.mark.parametrize('name', sorted(READ_AS_RCL))
def test_the_reader_and_a_live_node_give_the_hand_worked_parameters(tmp_path, name):
    text, node, expected = READ_AS_RCL[name]
    path = tmp_path / 'file.yaml'
    path.write_text(text)
    assert node_parameters(read_params_file(path), node)[0] == expected
    with _context(['--ros-args', '--params-file', str(path)]) as context:
        assert _live_parameters(context, node) == expected


BAD_FILES = {
    'not YAML': ('/**:\n  ros__parameters: {a: [1, 2\n', 'not valid YAML'),
    'a list, not node names': ('- a\n- b\n', 'expected a mapping of node names'),
    'a value where a node belongs': ('/**:\n  ros__parameters:\n    a: 1\n/x: 5\n',
                                     '/x: expected a mapping of node names to ros__parameters'),
    'ros__parameters not a mapping': ('/**:\n  ros__parameters: 3\n',
                                      r'/\*\*/ros__parameters: expected a mapping'),
    'ros__parameters, then a value of that name': (
        '/**:\n  ros__parameters:\n    a: 1\n  ros__parameters: 5\n',
        r'/\*\*/ros__parameters: expected a mapping'),
    'a value under an empty name': ("'': 5\n",
                                    ': /: expected a mapping of node names to ros__parameters'),
    'a list as a key': ('/**:\n  ros__parameters:\n    ? [a, b]\n    : 1\n',
                        'not valid YAML: a key that is a list or a mapping is no name\n'
                        '  in "<unicode string>", line 3, column 7'),
}


@pytest.mark.graph
@pytest.mark.parametrize('name', sorted(BAD_FILES))
def test_a_file_rcl_refuses_is_refused_naming_it(tmp_path, name):
    text, message = BAD_FILES[name]
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as refused:
        read_params_file(path)
    assert str(path) in str(refused.value)
    context = Context()
    try:
        with pytest.raises(Exception, match='params file'):  # rclpy's RCLError
            rclpy.init(args=['params_file_test', '--ros-args', '--params-file', str(path)],
                       context=context)
    finally:
        release_context(context)


def test_a_missing_file_is_an_os_error(tmp_path):
    with pytest.raises(OSError):
        read_params_file(tmp_path / 'absent.yaml')
