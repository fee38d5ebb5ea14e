"""
Read ROS 2 parameters files by rcl's rules (no ROS import).

One reader for everything that looks into a params file without being a node: the offline
twin's table (:mod:`servo_axis_sim.table_config`), the tuner's settings
(:mod:`ipso_tuner.tuner_config`), ``xy_tune``'s checks before it starts anything, and every
node executable's start-up check for unknown keys. It gives a node the parameters rcl gives
it:

* a file is a mapping of node names to ``ros__parameters``; the node name is the path of keys
  above ``ros__parameters`` joined by ``/`` (``/x/axis_sim:`` and ``x: {axis_sim: ...}`` are
  the same node), with a leading ``/`` added where it is missing;
* a name may use the wildcards of ROS 2 remapping: ``*`` matches one token of the node's
  fully qualified name, ``**`` zero or more (``/**`` every node, ``/**/axis_sim`` every node
  called ``axis_sim`` in any namespace); other names match the fully qualified name exactly;
* entries with the same name (the text of the key, as written) are one entry, merged where
  the name first appears (in a file, or in the first of several files), the later values
  winning, as rcl keeps one parameter table per name; a key repeated in one mapping merges
  the same way (a YAML loader would keep only the last), except that a scalar after a mapping
  of the same name is kept beside the mapping's names (``a: {b: 1}`` then ``a: 3`` is ``a.b``
  and ``a``, as rcl has it);
* every entry that matches applies, in that order: a later entry overrides an earlier one
  parameter by parameter;
* a value is typed as rcl types it: a quoted scalar is a string; a plain one is a bool when
  rcl says so (``true``, ``yes``, ``on``, ``y`` and their capitalized forms, and the false
  ones), else an integer as ``strtol`` reads it (``010`` is 8, ``0x10`` 16), else a double as
  ``strtod`` reads it (``1e3``, ``.5``, ``nan``, ``.inf``), else a string (``1_000``,
  ``2024-01-01``);
* nested mappings inside ``ros__parameters`` are parameter namespaces: ``bounds: {x: {kpp:
  [...]}}`` is the parameter ``bounds.x.kpp``.

The rules are those of ``rcl_yaml_param_parser`` and of rclpy's matching of parameter
overrides to a node (``test/test_params_file.py`` compares them with live nodes).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

PARAMETERS_KEY = 'ros__parameters'

ROS_OWN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
"""Parameters rclpy declares on every node; a params file may set them for any node."""

ROS_OWN_PREFIXES = ('qos_overrides.',)
"""Parameter name prefixes that rclpy reads itself (QoS overrides of publishers)."""


@dataclasses.dataclass(frozen=True)
class ParamsEntry:
    """
    One node entry of a parameters file.

    Attributes
    ----------
    node : str
        The node name pattern, e.g. ``/x/axis_sim``, ``/**`` or ``/**/trajectory``.
    parameters : dict
        Parameter name (dotted) -> value.
    source : str
        The file it comes from (for messages).
    name : str
        The name as written (its keys joined by ``/``): entries of one name are one.

    """

    node: str
    parameters: dict[str, Any]
    source: str
    name: str = ''


_TRUE = frozenset({'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'})
_FALSE = frozenset({'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF'})
_STRTOL = re.compile(r'[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
_STRTOD = re.compile(r'[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan)', re.IGNORECASE)
_YAML_SPECIAL = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan, '.inf': math.inf,
                 '.Inf': math.inf, '.INF': math.inf, '+.inf': math.inf, '-.inf': -math.inf,
                 '-.Inf': -math.inf, '-.INF': -math.inf}


def rcl_scalar(text: str) -> Any:
    """Return a plain (unquoted) YAML scalar typed as rcl's parser types it."""
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    if _STRTOL.fullmatch(text):
        return int(text, 16 if 'x' in text.lower() else 8 if text.lstrip('+-')[:1] == '0'
                   and len(text.lstrip('+-')) > 1 else 10)
    if text in _YAML_SPECIAL:
        return _YAML_SPECIAL[text]
    if _STRTOD.fullmatch(text):
        return float(text)
    return text


class _RclLoader(yaml.SafeLoader):
    """Plain scalars typed by :func:`rcl_scalar`, keys as strings, repeated keys merged."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        merged: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                # rcl reads every key as a node or parameter name: text, never a list or map.
                raise yaml.constructor.ConstructorError(
                    None, None, 'a key that is a list or a mapping is no name',
                    key_node.start_mark)
            key = key_node.value
            value = self.construct_object(value_node, deep=True)
            merged[key] = _combined(merged[key], value) if key in merged else value
        return merged


_ITSELF = object()
"""The key under which a mapping keeps a later scalar of its own name (rcl keeps both)."""


def _combined(first: Any, second: Any) -> Any:
    """
    Return the value of a key repeated in one file as rcl keeps it.

    Two mappings merge, the later values winning; a scalar after a mapping is kept beside the
    mapping's names (``a: {b: 1}`` then ``a: 3`` gives rcl both ``a.b`` and ``a``); anything
    else is the later value (``a: 3`` then ``a: {b: 1}`` gives rcl ``a.b`` only).
    """
    if isinstance(first, dict) and isinstance(second, dict):
        out = dict(first)
        for key, value in second.items():
            out[key] = _combined(out[key], value) if key in out else value
        return out
    if isinstance(first, dict):
        return {**first, _ITSELF: second}
    return second


# Every plain scalar goes to rcl_scalar (a quoted one stays a string, as in rcl).
_RclLoader.yaml_implicit_resolvers = {}
_RclLoader.add_implicit_resolver('tag:rcl,plain', re.compile(r'.*', re.DOTALL), None)
_RclLoader.add_constructor('tag:rcl,plain',
                           lambda loader, node: rcl_scalar(loader.construct_scalar(node)))
_RclLoader.add_constructor('tag:yaml.org,2002:map', _RclLoader.construct_mapping)


def is_ros_own_parameter(name: str) -> bool:
    """Return whether rclpy itself declares or reads the parameter ``name``."""
    return name in ROS_OWN_PARAMETERS or name.startswith(ROS_OWN_PREFIXES)


def _flatten(values: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in values.items():
        if key is _ITSELF:
            flat[prefix.rstrip('.')] = value
        elif isinstance(value, Mapping):
            flat.update(_flatten(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


def _collect(tree: Mapping[Any, Any], path: list[str], source: str,
             entries: list[ParamsEntry]) -> None:
    for key, value in tree.items():
        # A scalar kept beside a mapping (_combined) is no node entry, and no parameter
        # either where it would be ros__parameters itself: rcl refuses both files.
        if not isinstance(value, Mapping) or key is _ITSELF \
                or (key == PARAMETERS_KEY and _ITSELF in value):
            name = '/'.join(path + ([] if key is _ITSELF else [str(key)]))
            raise ValueError(f'{source}: {name or "/"}: expected a mapping of node names to '
                             f'{PARAMETERS_KEY}')
        if key == PARAMETERS_KEY:
            tokens = [token for part in path for token in str(part).split('/') if token]
            entries.append(ParamsEntry('/' + '/'.join(tokens), _flatten(value), source,
                                       '/'.join(path)))
        else:
            _collect(value, path + [str(key)], source, entries)


def read_params_file(path: str | Path) -> list[ParamsEntry]:
    """
    Return the node entries of a parameters file, in the file's order.

    Parameters
    ----------
    path : str or pathlib.Path
        The YAML file.

    Returns
    -------
    list of ParamsEntry

    Raises
    ------
    ValueError
        For a file that is not YAML or not a parameters file (naming the file).
    OSError
        When the file cannot be read.

    """
    text = Path(path).read_text()
    try:
        document = yaml.load(text, Loader=_RclLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as error:
        raise ValueError(f'{path}: not valid YAML: {error}') from None
    if not isinstance(document, Mapping):
        raise ValueError(f'{path}: expected a mapping of node names')
    entries: list[ParamsEntry] = []
    _collect(document, [], str(path), entries)
    return entries


def _match_tokens(pattern: Sequence[str], name: Sequence[str]) -> bool:
    if not pattern:
        return not name
    head, rest = pattern[0], pattern[1:]
    if head == '**':
        return any(_match_tokens(rest, name[skip:]) for skip in range(len(name) + 1))
    if not name:
        return False
    return (head == '*' or head == name[0]) and _match_tokens(rest, name[1:])


def node_name_matches(pattern: str, fully_qualified_name: str) -> bool:
    """
    Return whether a params-file node name applies to a node.

    Parameters
    ----------
    pattern : str
        The entry's node name, with ``*`` / ``**`` wildcards allowed as whole tokens.
    fully_qualified_name : str
        The node's namespace and name, e.g. ``/machine1/x/axis_sim``.

    """
    return _match_tokens([t for t in pattern.split('/') if t],
                         [t for t in fully_qualified_name.split('/') if t])


def node_parameters(entries: Iterable[ParamsEntry], fully_qualified_name: str
                    ) -> tuple[dict[str, Any], dict[str, str]]:
    """
    Return the parameters a node gets from parameter-file entries, and where each came from.

    Parameters
    ----------
    entries : iterable of ParamsEntry
        From :func:`read_params_file`, several files concatenated in their order.
    fully_qualified_name : str
        The node's fully qualified name.

    Returns
    -------
    values : dict
        Parameter name -> value, later entries overriding earlier ones.
    sources : dict
        Parameter name -> ``'<file>: <entry node name>'`` of the entry that set it.

    """
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for entry in merge_entries(entries):
        if node_name_matches(entry.node, fully_qualified_name):
            values.update(entry.parameters)
            sources.update({name: f'{entry.source}: {entry.node}' for name in entry.parameters})
    return values, sources


def merge_entries(entries: Iterable[ParamsEntry]) -> list[ParamsEntry]:
    """
    Return the entries with one entry per name, where the name first appears.

    The parameters of a later entry of the same name update the first one's (rcl keeps one
    parameter table per node name, in the order the names first appear).
    """
    merged: dict[str, ParamsEntry] = {}
    for entry in entries:
        key = entry.name or entry.node
        first = merged.get(key)
        merged[key] = entry if first is None else dataclasses.replace(
            first, parameters={**first.parameters, **entry.parameters})
    return list(merged.values())


def matching_entries(entries: Iterable[ParamsEntry], fully_qualified_name: str
                     ) -> list[ParamsEntry]:
    """Return the entries that apply to a node, in order (merged by name)."""
    return [e for e in merge_entries(entries) if node_name_matches(e.node, fully_qualified_name)]


def join_name(namespace: str, name: str) -> str:
    """
    Return the fully qualified name of ``name`` in ``namespace`` (``name`` may be absolute).

    ``join_name('/machine1', 'x/axis_sim')`` is ``'/machine1/x/axis_sim'``;
    ``join_name('/machine1', '/x/axis_sim')`` is ``'/x/axis_sim'``.
    """
    if name.startswith('/'):
        return '/' + '/'.join(t for t in name.split('/') if t)
    return '/' + '/'.join(t for t in f'{namespace}/{name}'.split('/') if t)


def unknown_parameters(values: Mapping[str, Any], known: Iterable[str]) -> list[str]:
    """Return the names in ``values`` that are neither in ``known`` nor rclpy's own, sorted."""
    allowed = set(known)
    return sorted(name for name in values
                  if name not in allowed and not is_ros_own_parameter(name))
