"""
Export a run's result as a params file: the table's file with the tuned gains in it (no ROS).

``tuned_params.yaml`` in every run directory is the params file the run used, text for text
(comments, order and every other value kept), with ``kpp``, ``kvp`` and ``kvi`` of both axis
nodes replaced by the run's final gains. It is ready for ``--params-file`` of ``xy_tune`` and of
the node executables. The value is replaced where the entry that gives the axis node its gain
(by rcl's rules: the last matching entry that sets it) is a top-level key with a one-line
``name: value`` under ``ros__parameters`` and applies to no other node of the table (so in
the default table, keyed ``/**/x/axis_sim`` and ``/**/y/axis_sim``, the gain lines are edited);
when the gain comes from nowhere, from an entry for several nodes (``/**``) or from a form
that is not edited in place (a nested or flow mapping), an entry for that axis node is
appended, which overrides everything above it. The written file is read back with the twin's
reader and must give exactly the final gains.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

from xy_tune.graph_description import graph_nodes
from xy_tune_common.names import AXIS_NODES, GAIN_NAMES
from xy_tune_common.params_file import (join_name, node_name_matches, node_parameters,
                                        read_params_file)
from servo_axis_sim.table_config import load_table_config


Gains = Mapping[str, Mapping[str, float]]


def _section_span(lines: list[str], key: str) -> tuple[int, int] | None:
    """Return the line range of the top-level entry ``key:`` (header excluded), or None."""
    header = re.compile(rf'^{re.escape(key)}\s*:\s*(#.*)?$')
    starts = [i for i, line in enumerate(lines) if header.match(line)]
    if not starts:
        return None
    start = starts[-1] + 1
    end = next((i for i in range(start, len(lines))
                if lines[i] and not lines[i][0].isspace() and not lines[i].startswith('#')),
               len(lines))
    return start, end


def _replace_value(lines: list[str], span: tuple[int, int], name: str, value: float) -> bool:
    pattern = re.compile(rf'^(\s+{re.escape(name)}\s*:\s*)([^#\s][^#]*?)(\s*(#.*)?)$')
    for index in range(*span):
        match = pattern.match(lines[index])
        if match:
            lines[index] = f'{match.group(1)}{value!r}{match.group(3)}'
            return True
    return False


def with_entry_values(text: str, key: str, values: Mapping[str, float]) -> str:
    """
    Return params-file text with ``values`` set in its top-level entry ``key``, in place.

    The same editing as the tuned gains: the entry's one-line ``name: value`` lines get the
    new values (as floats, which a double parameter needs), comments and every other line kept.

    Parameters
    ----------
    text : str
        The params file's text.
    key : str
        The entry as written in the file, e.g. ``/**/trajectory``.
    values : mapping
        Parameter name -> new value.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        When the entry is missing or has no one-line value for one of ``values``.

    """
    lines = text.splitlines()
    span = _section_span(lines, key)
    missing = [name for name, value in values.items()
               if span is None or not _replace_value(lines, span, name, float(value))]
    if missing:
        raise ValueError(f'the params file has no entry {key} with a one-line '
                         f'{", ".join(missing)}')
    return '\n'.join(lines) + ('\n' if text.endswith('\n') else '')


def tuned_params_text(params_file: Path, gains: Gains, namespace: str = '/',
                      note: str = '') -> str:
    """
    Return the text of ``params_file`` with both axes' gains replaced by ``gains``.

    Parameters
    ----------
    params_file : Path
        The params file the run used.
    gains : mapping
        ``{'x': {'kpp': ..., 'kvp': ..., 'kvi': ...}, 'y': {...}}`` [1/s, V*s/mm, V/mm].
    namespace : str
        The table's namespace (which entries apply to its axis nodes).
    note : str
        A comment line put at the top (e.g. where the gains come from).

    Returns
    -------
    str

    Raises
    ------
    ValueError
        When the edited text does not give the axis nodes exactly ``gains`` (never expected).

    """
    text = params_file.read_text()
    lines = text.splitlines()
    entries = read_params_file(params_file)
    appended = []
    table_nodes = [launch.key for launch in graph_nodes(namespace)]
    for axis, relative in AXIS_NODES.items():
        node = join_name(namespace, relative)
        _, sources = node_parameters(entries, node)
        missing = {}
        for name in GAIN_NAMES:
            value = float(gains[axis][name])
            source = sources.get(name)
            key = source.rsplit(': ', 1)[1] if source else None
            # An entry that applies to no other node of the table is edited; one that also
            # gives another node (the other axis) its value is overridden by an appended entry.
            alone = key is not None and not any(
                node_name_matches(key, other) for other in table_nodes if other != node)
            span = _section_span(lines, key) if alone else None
            if span is None or not _replace_value(lines, span, name, value):
                missing[name] = value
        if not missing:
            continue
        values = [f'    {name}: {value!r}' for name, value in missing.items()]
        own = _section_span(lines, node)
        if own is not None:
            # An entry of exactly this name exists: rcl merges a repeated name into its first
            # place, so the gains go into that entry (after its ros__parameters line).
            header = next(i for i in range(*own) if lines[i].strip() == 'ros__parameters:')
            lines[header + 1:header + 1] = values
        else:
            appended += [f'{node}:', '  ros__parameters:', *values]
    out = '\n'.join(([f'# {note}'] if note else []) + lines)
    if appended:
        out += '\n\n# Tuned gains (they override the entries above).\n' + '\n'.join(appended)
    return out + '\n'


def write_tuned_params(path: Path, params_file: Path, gains: Gains, namespace: str = '/',
                       note: str = '') -> Path:
    """
    Write :func:`tuned_params_text` to ``path`` atomically and check it reads back.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        When the written file does not give the axes ``gains``; nothing is left at ``path``.

    """
    tmp = path.with_suffix(path.suffix + '.tmp')
    try:
        tmp.write_text(tuned_params_text(params_file, gains, namespace, note))
        table = load_table_config(tmp, namespace)
        for axis in AXIS_NODES:
            read_back = {name: getattr(getattr(table, axis), name) for name in GAIN_NAMES}
            wanted = {name: float(gains[axis][name]) for name in GAIN_NAMES}
            if read_back != wanted:
                raise ValueError(f'{path}: the {axis} gains read back as {read_back}, not '
                                 f'{wanted} (a later wildcard entry of {params_file} sets them)')
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
