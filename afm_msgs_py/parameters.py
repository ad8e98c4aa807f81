"""Parameters as the nodes declare them and as parameter files hold them (no rclpy).

:class:`ParameterSpec` is one declared parameter (default, description with
its SI unit, range, read-only flag): every node's schema is a tuple of them,
and :mod:`afm_msgs_py.ros.node` declares such a schema on a live node.
:func:`format_parameter_file` writes values as a ROS 2 parameter file that
rcl reads back to the same types.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Optional, Tuple

__all__ = ['ParameterSpec', 'format_parameter_file']


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: name, default, description (with unit), read-only flag and range.

    ``low``/``high`` bound numbers (inclusive), ``choices`` strings; nodes put
    them in the ``ParameterDescriptor`` and refuse values outside them.
    """

    name: str
    default: Any
    description: str
    read_only: bool = True
    low: Optional[float] = None
    high: Optional[float] = None
    choices: Tuple[str, ...] = ()


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        # repr round-trips; rcl's strtod reads '1.03e+07' and '1e-05' alike.
        return repr(value)
    if isinstance(value, list):
        return '[' + ', '.join(_fmt(v) for v in value) + ']'
    if isinstance(value, str):
        # Quoted: rcl reads a quoted scalar as a string whatever it looks like.
        return "'" + value.replace("'", "''") + "'"
    if not isinstance(value, int):
        raise TypeError(f'cannot write {value!r} as a ROS parameter value')
    return str(value)


def format_parameter_file(node: str, params: Mapping[str, Any], header: str = '') -> str:
    """Text of a ROS 2 parameter file with one node section and nested namespaces."""
    lines = [f'# {line}' for line in header.splitlines()]
    lines += [f'{node}:', '  ros__parameters:']
    opened: list = []
    for name in sorted(params):
        parts = name.split('.')
        ns, leaf = parts[:-1], parts[-1]
        common = 0
        while common < min(len(ns), len(opened)) and ns[common] == opened[common]:
            common += 1
        for depth in range(common, len(ns)):
            lines.append('    ' + '  ' * depth + f'{ns[depth]}:')
        opened = ns
        lines.append('    ' + '  ' * len(ns) + f'{leaf}: {_fmt(params[name])}')
    return '\n'.join(lines) + '\n'
