"""Read ROS 2 parameter files exactly as rcl does, without ROS.

The nodes get their parameters from ``rcl_yaml_param_parser``; the offline
tools must read the same file the same way.  PyYAML's safe loader does not: it
reads ``1.03e7`` as a string (YAML 1.1 wants ``1.03e+7``), ``010`` as 8 and
``yes`` as a bool in a quoted context.  This module composes the YAML node tree
with PyYAML and types every scalar by rcl's rules (``parse.c: get_value``;
:func:`afm_msgs_py.param_screen.rcl_scalar`, which the screen applies too): quoted
scalars are strings, then bools, ``strtol`` int64s (``010`` is octal), ``strtod``
doubles, and everything else a string.

Sequences must be homogeneous (rcl refuses mixed arrays).  The layout is
``[namespace:] node: ros__parameters: {...}``; nested mappings become dotted
names (``hysteresis: {eta: 1}`` -> ``hysteresis.eta``).

A node learns which file set a value from its command line
(:func:`parameter_files`: the ``--params-file`` arguments, later files overriding
earlier ones, as rcl applies them), and so where a relative path it holds points
(:func:`resolve_parameter_paths`, by the rules of :mod:`afm_stage_sim.io.paths`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import yaml

from afm_msgs_py.errors import ParameterTextError
from afm_msgs_py.param_screen import (compose_parameter_text, rcl_scalar,
                                      read_parameter_file)
from afm_stage_sim.errors import ParameterFileError
from afm_stage_sim.io.paths import PATH_PARAMETERS, resolve_path

__all__ = ['load_parameter_file', 'parse_parameters', 'select_node', 'parameter_files',
           'resolve_parameter_paths']


def _scalar(node: yaml.ScalarNode, where: str) -> Any:
    value = rcl_scalar(node.value, node.style in ("'", '"'))
    if value is None:
        raise ParameterFileError(f'{where}: no value at line {node.start_mark.line + 1}')
    return value


def _value(node: yaml.Node, where: str) -> Any:
    if isinstance(node, yaml.ScalarNode):
        return _scalar(node, where)
    if isinstance(node, yaml.SequenceNode):
        items = [_value(item, f'{where}[{i}]') for i, item in enumerate(node.value)]
        if any(isinstance(v, (list, dict)) for v in items):
            raise ParameterFileError(f'{where}: nested sequences are not ROS parameters')
        kinds = {type(v) for v in items}
        if len(kinds) > 1:
            raise ParameterFileError(
                f'{where}: sequence mixes types {sorted(k.__name__ for k in kinds)}; a ROS '
                'array parameter holds one type (write 1.0, not 1, in a list of doubles)')
        return items
    raise ParameterFileError(f'{where}: unexpected YAML mapping inside a value')


def _flatten(node: yaml.MappingNode, prefix: str, out: Dict[str, Any]) -> None:
    for key_node, val_node in node.value:
        key = f'{prefix}{key_node.value}'
        if isinstance(val_node, yaml.MappingNode):
            _flatten(val_node, key + '.', out)
        else:
            out[key] = _value(val_node, key)


def _nodes(node: yaml.Node, namespace: str, out: Dict[str, Dict[str, Any]]) -> None:
    if not isinstance(node, yaml.MappingNode):
        raise ParameterFileError('a ROS parameter file maps node names to '
                                 '"ros__parameters:" sections')
    for key_node, val_node in node.value:
        name = str(key_node.value)
        if name == 'ros__parameters':
            if not isinstance(val_node, yaml.MappingNode):
                raise ParameterFileError(f'{namespace or "/"}: ros__parameters must be a mapping')
            params: Dict[str, Any] = {}
            _flatten(val_node, '', params)
            out.setdefault(namespace, {}).update(params)
        else:
            full = name if name.startswith('/') else f'{namespace}/{name}'
            _nodes(val_node, full.replace('//', '/'), out)


def parse_parameters(text: str, source: str = '<string>') -> Dict[str, Dict[str, Any]]:
    r"""Parse parameter-file text; returns ``{node_name: {param: value}}``.

    Node names are as written (``/stage_sim`` or ``/**``), with a leading slash.

    Examples
    --------
    >>> parse_parameters('stage_sim:\n  ros__parameters:\n    eta: 1.03e7\n')
    {'/stage_sim': {'eta': 10300000.0}}
    """
    try:
        root = compose_parameter_text(text, source)
    except ParameterTextError as err:
        raise ParameterFileError(str(err)) from err
    if root is None:
        raise ParameterFileError(f'{source}: the file is empty; expected '
                                 '"node_name: ros__parameters: ..."')
    out: Dict[str, Dict[str, Any]] = {}
    try:
        _nodes(root, '', out)
    except ParameterFileError as err:
        raise ParameterFileError(f'{source}: {err}') from None
    if not out:
        raise ParameterFileError(f'{source}: no "ros__parameters" section found')
    return out


def load_parameter_file(path: str, *, resolve_paths: bool = True) -> Dict[str, Dict[str, Any]]:
    """Read a ROS 2 parameter file as rcl does; see :func:`parse_parameters`.

    With ``resolve_paths`` the file-path parameters
    (:data:`afm_stage_sim.io.paths.PATH_PARAMETERS`) are resolved as the nodes
    resolve them: relative to the file's directory, ``package://`` against the
    package's share directory.
    """
    try:
        text = read_parameter_file(path)
    except ParameterTextError as err:
        raise ParameterFileError(str(err)) from err
    params = parse_parameters(text, source=str(path))
    if resolve_paths:
        base = os.path.dirname(os.path.abspath(os.fspath(path)))
        for section in params.values():
            for name in PATH_PARAMETERS:
                if isinstance(section.get(name), str):
                    section[name] = resolve_path(section[name], base)
    return params


def select_node(params: Dict[str, Dict[str, Any]], node: Optional[str] = None,
                prefix: str = 'hysteresis.') -> Dict[str, Any]:
    """Pick one node's parameters.

    With ``node`` (``stage_sim`` or ``/stage_sim``) that section; otherwise the
    first section that has a parameter starting with ``prefix``.
    """
    if node is not None:
        key = node if node.startswith('/') else f'/{node}'
        if key not in params:
            raise ParameterFileError(f'no section for node {key}; the file has '
                                     f'{", ".join(params)}')
        return params[key]
    for section in params.values():
        if any(k.startswith(prefix) for k in section):
            return section
    raise ParameterFileError(f'no node section has "{prefix.rstrip(".")}" parameters; '
                             f'sections: {", ".join(params)}')


def parameter_files(argv: Sequence[str]) -> List[str]:
    """Return the ``--params-file`` arguments of a ROS command line, in order."""
    files: List[str] = []
    inside = False
    for i, arg in enumerate(argv):
        if arg == '--ros-args':
            inside = True
        elif arg == '--':
            inside = False
        elif inside and arg == '--params-file' and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def resolve_parameter_paths(values: Mapping[str, object], node: str,
                            argv: Sequence[str]) -> Dict[str, object]:
    """Return ``values`` with each relative path parameter resolved where it was set.

    ``node`` is the node's fully qualified name (``/inverse_filter``); a value
    equal to what the last parameter file setting it for this node (or for
    ``/**``) holds is resolved against that file's directory, any other against
    the working directory.
    """
    out = dict(values)
    files = parameter_files(argv)
    sections = []
    for path in files:
        try:
            sections.append((path, load_parameter_file(path, resolve_paths=False)))
        except ParameterFileError:
            continue                      # rcl read it, or the node would not run
    for name in PATH_PARAMETERS:
        value = out.get(name)
        if not isinstance(value, str) or not value:
            continue
        base = None
        for path, params in sections:
            for key in ('/**', node):
                if params.get(key, {}).get(name) == value:
                    base = Path(path).resolve().parent
        out[name] = resolve_path(value, base if base is not None else Path.cwd())
    return out
