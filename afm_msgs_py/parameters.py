"""Parameters as the nodes declare them and as parameter files hold them (no rclpy).

:class:`ParameterSpec` is one declared parameter (default, description with
its SI unit, range, read-only flag): every node's schema is a tuple of them,
and :mod:`afm_msgs_py.ros.node` declares such a schema on a live node.
:func:`format_parameter_file` writes values as a ROS 2 parameter file that
rcl reads back to the same types.
"""

from __future__ import annotations

import array
import math
import numbers
from dataclasses import dataclass
from typing import Any, List, Mapping, Optional, Tuple

from afm_msgs_py.text import excerpt

__all__ = ['ParameterSpec', 'check_against', 'check_named', 'plain_value',
           'format_parameter_file']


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


def plain_value(value: Any) -> Any:
    """Return ``value`` as the plain Python type a parameter file would give.

    The parameter services hand a node ``array.array`` for a double array
    (``ros2 param set``, ``ros2 param load``); numpy gives numpy scalars and
    arrays.  Sequences become lists, numbers ``int``/``float``, ``bool`` stays.
    """
    if isinstance(value, (list, tuple, array.array)) or type(value).__module__ == 'numpy' \
            and hasattr(value, 'tolist'):
        value = value.tolist() if hasattr(value, 'tolist') else list(value)
        return [plain_value(v) for v in value] if isinstance(value, list) else value
    if isinstance(value, bool) or not isinstance(value, numbers.Number):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    return float(value)  # type: ignore[arg-type]


def _a(type_name: str) -> str:
    return ('an ' if type_name[0] in 'aeiou' else 'a ') + type_name


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, list) and value:
        for kind, name in ((bool, 'bools'), (int, 'integers'), (float, 'doubles'),
                           (str, 'strings')):
            # bool is an int: an array of bools is not one of integers.
            if all(isinstance(v, kind) and (kind is bool or not isinstance(v, bool))
                   for v in value):
                return f'array of {name}'
        return 'mixed array'
    return 'array of doubles'


def check_against(spec: ParameterSpec, value: Any) -> Optional[str]:
    """Return why ``value`` does not fit ``spec`` (type, choices, range), or ``None``.

    Accepts what the parameter services deliver (``array.array``, numpy
    scalars) as the values a parameter file gives.

    Examples
    --------
    >>> import array
    >>> spec = ParameterSpec('sensor.line_harmonics', [0.0], 'amplitudes, m', low=0.0)
    >>> check_against(spec, array.array('d', [0.0])) is None
    True
    >>> check_against(spec, [-1.0])
    'sensor.line_harmonics = -1.0 is outside [0.0, None] (amplitudes, m)'
    >>> check_against(ParameterSpec('a', 1.0, 'a gain'), 2)[:40]
    'a must be a double (a gain), got the int'
    """
    name = spec.name
    value = plain_value(value)
    want = _type_name(spec.default)
    got = _type_name(value)
    if value == [] and want.startswith('array'):
        got = want
    if got != want and 'double' in want and 'integer' in got:
        # As rcl and the nodes: a number without a point or an exponent is an integer.
        return (f'{name} must be {_a(want)} ({spec.description}), got the integer '
                f'{"value" if got == "integer" else "array"} {excerpt(value)}: a number without a '
                'decimal point or exponent is an integer to rcl; write it as 1.0, not 1')
    if got != want:
        return f'{name} must be {_a(want)} ({spec.description}), got {excerpt(value)}'
    if spec.choices and value not in spec.choices:
        return f'{name} must be one of {", ".join(spec.choices)}, got {excerpt(value)}'
    items: List[Any] = list(value) if isinstance(value, list) else [value]
    if want in ('double', 'integer', 'array of doubles', 'array of integers'):
        for v in items:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                return f'{name} must be finite numbers, got {excerpt(value)}'
            if spec.low is not None and v < spec.low or spec.high is not None and v > spec.high:
                return (f'{name} = {excerpt(v)} is outside [{spec.low}, {spec.high}] '
                        f'({spec.description})')
    return None


def check_named(specs: Mapping[str, ParameterSpec], name: str, value: Any) -> Optional[str]:
    """Return why ``value`` is not acceptable for parameter ``name`` of ``specs``, or ``None``."""
    spec = specs.get(name)
    if spec is None:
        return f'unknown parameter {name}'
    return check_against(spec, value)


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
