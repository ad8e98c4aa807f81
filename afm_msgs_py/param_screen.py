r"""Screen a ROS parameter file before anything expands it: one verdict for nodes and tools.

rcl (``rcl_yaml_param_parser``) reads a parameter file through libyaml's events
and refuses anchors and aliases ("Will not support aliasing").  PyYAML's
composer, which the offline tools and the nodes' own pre-checks use, expands
them -- a "billion laughs" file of a few hundred bytes then grows without bound
-- and recurses once per nesting level (10,000 levels: ``RecursionError``).
:func:`read_parameter_file` opens only a regular file (a FIFO would hang the
reader, ``/dev/zero`` never ends) and reads at most
:data:`MAX_PARAMETER_FILE_BYTES`; :func:`screen_parameter_text` then reads only
the event stream (libyaml's, when PyYAML has it), in a loop, before any of that.
Refused, each with one line saying what was wrong and what is accepted:

* a file over :data:`MAX_PARAMETER_FILE_BYTES`, not UTF-8 text, empty, or not YAML;
* more than one YAML document (``---``): rcl reads one;
* nested deeper than :data:`MAX_NESTING`, or an anchor or alias;
* anything but a mapping of node names (and namespaces) to ``ros__parameters``
  sections: a bare ``42``, a node whose section is a number or a list;
* more than :data:`MAX_KEYS` names, or an array of more than
  :data:`MAX_ARRAY_ITEMS` items: rcl and a node's declarations take seconds per
  hundred thousand, so such a file is refused before them;
* an array that mixes types by rcl's rules (:func:`rcl_scalar`: ``[1, 2.0]`` is an
  integer and a double), or holds a list or mapping.

The nodes run it before rcl sees the file, the tools before they compose it, so both
refuse the same files with the same words.  A value an error line quotes is cut to
:data:`afm_msgs_py.text.QUOTE_LIMIT` characters.

rcl types a plain scalar (``parse.c: get_value``) as :func:`rcl_scalar` does:

1. quoted scalars are strings;
2. ``Y y yes Yes YES true True TRUE on On ON`` (and the ``N ... OFF`` forms) are bools;
3. anything C ``strtol(s, 0)`` reads whole is an int64 (so ``0x1F`` and octal ``010``);
4. anything ``strtod`` reads whole, or ``.inf``/``.nan`` forms, is a double;
5. everything else is a string.

Examples
--------
>>> screen_parameter_text('a: &x 1\nb: *x\n', 'p.yaml')  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
afm_msgs_py.errors.ParameterTextError: parameter file p.yaml, line 1: a YAML anchor (&x); ...
>>> mixed = 'n:\n  ros__parameters:\n    x: [1, 2.0]\n'
>>> screen_parameter_text(mixed, 'p.yaml')  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
afm_msgs_py.errors.ParameterTextError: parameter file p.yaml, line 3: the array x mixes ...
>>> rcl_scalar('010', False), rcl_scalar('1.03e7', False), rcl_scalar('yes', True)
(8, 10300000.0, 'yes')
"""

from __future__ import annotations

import math
import os
import re
import stat
import sys
from typing import Any, List, Optional, Union

import yaml

from afm_msgs_py.errors import ParameterTextError
from afm_msgs_py.text import excerpt

__all__ = ['MAX_PARAMETER_FILE_BYTES', 'MAX_NESTING', 'MAX_KEYS', 'MAX_ARRAY_ITEMS',
           'read_parameter_file', 'screen_parameter_text', 'compose_parameter_text',
           'rcl_scalar', 'rcl_type_name']

#: A parameter file of this suite is a few kB; rcl takes minutes over a huge one and ignores
#: SIGINT meanwhile, so a larger file is refused before rcl (or a tool) reads it.
MAX_PARAMETER_FILE_BYTES = 1 << 20

#: Mappings and sequences inside one another: a node, ``ros__parameters`` and a few
#: parameter namespaces need well under ten.
MAX_NESTING = 64

#: Names in one file, every section's: the scan file, the largest shipped, has under 200.
MAX_KEYS = 4096

#: Items of one array: the largest of the suite is a joint density, ``N_i * N_j`` values
#: (80 x 80 = 6,400 shipped); 65,536 is a 256 x 256 density.
MAX_ARRAY_ITEMS = 65536

#: libyaml's loader when PyYAML has it: the events and the composing both run in C.
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def read_parameter_file(path: Union[str, 'os.PathLike[str]']) -> str:
    """Return the text of the parameter file ``path``, for :func:`compose_parameter_text`.

    Raises
    ------
    ParameterTextError
        The file is missing or unreadable, not a regular file (a directory, FIFO or
        device), larger than :data:`MAX_PARAMETER_FILE_BYTES`, or not UTF-8.
    """
    name = os.fspath(path)
    too_large = (f'parameter file {name} is larger than {MAX_PARAMETER_FILE_BYTES:,} bytes; '
                 'a parameter file of this suite is a few kB (is it the right file?)')
    try:
        mode = os.stat(name).st_mode
        if not stat.S_ISREG(mode):
            kind = ('a directory' if stat.S_ISDIR(mode) else 'a FIFO' if stat.S_ISFIFO(mode)
                    else 'a device' if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                    else 'a socket' if stat.S_ISSOCK(mode) else 'not a regular file')
            raise ParameterTextError(f'parameter file {name} is {kind}; a parameter file is '
                                     'a regular YAML file')
        size = os.path.getsize(name)
        if size > MAX_PARAMETER_FILE_BYTES:
            raise ParameterTextError(
                f'parameter file {name} is {size:,} bytes; a parameter file of this suite is '
                f'at most {MAX_PARAMETER_FILE_BYTES:,} (is it the right file?)')
        with open(name, 'rb') as fh:
            raw = fh.read(MAX_PARAMETER_FILE_BYTES + 1)     # it may grow after the stat
    except OSError as err:
        raise ParameterTextError(f'cannot read parameter file {name}: '
                                 f'{err.strerror or err}') from err
    if len(raw) > MAX_PARAMETER_FILE_BYTES:
        raise ParameterTextError(too_large)
    try:
        text = raw.decode('utf-8')
    except UnicodeDecodeError as err:
        raise ParameterTextError(
            f'parameter file {name} is not UTF-8 text (byte 0x{raw[err.start]:02x} at offset '
            f'{err.start:,}); a ROS parameter file is YAML text') from err
    return text


def compose_parameter_text(text: str, source: str = '<string>') -> yaml.Node:
    """Return the YAML node tree of ``text`` once :func:`screen_parameter_text` passes it.

    Screened, it holds no alias to expand and its nesting is bounded: composing
    (which recurses once per level) is safe and quick.
    """
    screen_parameter_text(text, source)
    return yaml.compose(text, Loader=_LOADER)


def rcl_scalar(text: str, quoted: bool) -> Any:
    """Return a scalar's value as rcl types it (the module docstring's rules).

    ``None`` for an empty plain scalar, which rcl refuses ("no value").
    """
    if quoted:
        return text
    if text == '':
        return None
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    m = _INT_RE.fullmatch(text)
    if m:
        body = text.strip()
        sign = -1 if body.startswith('-') else 1
        digits = body.lstrip('+-')
        if digits[:2] in ('0x', '0X'):
            value = int(digits, 16)
        elif len(digits) > 1 and digits[0] == '0':
            value = int(digits, 8)
        else:
            value = int(digits)
        value *= sign
        if _INT64[0] <= value <= _INT64[1]:
            return value
        # strtol overflows (ERANGE); rcl then tries strtod, which succeeds.
        return float(value)
    if text in _SPECIAL_FLOATS:
        return _SPECIAL_FLOATS[text]
    if _FLOAT_RE.fullmatch(text):
        body = text.strip()
        low = body.lower().lstrip('+-')
        if low.startswith('0x'):
            fval = float.fromhex(body)
        elif low.startswith('nan'):
            fval = math.nan
        else:
            fval = float(body.split('(')[0])
        # strtod reports ERANGE on overflow and on underflow (a nonzero number
        # that becomes 0 or subnormal); rcl then falls through to a string.
        mantissa = re.split('[eEpP]', low)[0]
        underflow = (fval == 0.0 and re.search('[1-9a-f]', mantissa.replace('0x', '')) is not
                     None) or 0.0 < abs(fval) < sys.float_info.min
        if (math.isinf(fval) and not low.startswith('inf')) or underflow:
            return text
        return fval
    return text


def rcl_type_name(value: Any) -> str:
    """Return the ROS parameter type of a :func:`rcl_scalar` value: ``bool``, ``integer``, ..."""
    return {bool: 'bool', int: 'integer', float: 'double', str: 'string'}[type(value)]


_TRUE = {'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'}
_FALSE = {'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF'}
_SPECIAL_FLOATS = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan,
                   '.inf': math.inf, '.Inf': math.inf, '.INF': math.inf,
                   '+.inf': math.inf, '+.Inf': math.inf, '+.INF': math.inf,
                   '-.inf': -math.inf, '-.Inf': -math.inf, '-.INF': -math.inf}
# strtol(base 0): optional space and sign, then hex, octal or decimal digits.
_INT_RE = re.compile(r'\s*[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
# strtod: decimal with optional exponent, hex float, inf/infinity, nan(...).
_FLOAT_RE = re.compile(
    r'\s*[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?'
    r'|0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)([pP][+-]?\d+)?'
    r'|[iI][nN][fF]([iI][nN][iI][tT][yY])?|[nN][aA][nN](\([0-9A-Za-z_]*\))?)')
_INT64 = (-(2 ** 63), 2 ** 63 - 1)

_SECTION = ('expected "node_name: ros__parameters: {name: value}" (namespaces may hold '
            'node names)')


class _Frame:
    """One open mapping or sequence of the event walk."""

    __slots__ = ('mapping', 'name', 'parameters', 'pending', 'items', 'kind')

    def __init__(self, mapping: bool, name: str, parameters: bool) -> None:
        self.mapping = mapping
        self.name = name                    # the dotted parameter name this frame is the value of
        self.parameters = parameters        # inside a ros__parameters section
        self.pending: Optional[str] = None  # a mapping's key read, its value not yet
        self.items = 0                      # a sequence's items so far
        self.kind: Optional[str] = None     # and their rcl type


def screen_parameter_text(text: str, source: str = '<string>') -> str:
    """Return ``text`` if it may be composed as a ROS parameter file, else refuse it.

    Walks the YAML event stream once, without building anything, and stops at the
    first problem (so a huge array costs no more than its first
    :data:`MAX_ARRAY_ITEMS` items).

    Raises
    ------
    ParameterTextError
        Empty, not YAML (with its line and column), more than one document, nested
        deeper than :data:`MAX_NESTING`, an anchor or alias (with its line), not a
        mapping of node sections, too many names or array items, or a mixed array.
    """
    where = f'parameter file {source}'
    empty = ParameterTextError(f'{where} is empty; expected "node_name: ros__parameters: '
                               '{name: value}"')
    if not text.strip():
        raise empty

    def refuse(event: yaml.Event, what: str) -> ParameterTextError:
        return ParameterTextError(f'{where}, line {event.start_mark.line + 1}: {what}')

    stack: List[_Frame] = []
    content, documents, keys, sections = False, 0, 0, 0
    try:
        for event in yaml.parse(text, Loader=_LOADER):
            if isinstance(event, yaml.DocumentStartEvent):
                documents += 1
                if documents > 1:
                    raise refuse(event, 'a second YAML document (---); rcl reads a parameter '
                                 'file as one document: put every node section in one')
                continue
            content = content or isinstance(event, yaml.NodeEvent)
            anchor = getattr(event, 'anchor', None)
            if anchor is not None:
                kind = 'alias (*' if isinstance(event, yaml.AliasEvent) else 'anchor (&'
                raise refuse(event, f'a YAML {kind}{excerpt(anchor, 60)[1:-1]}); rcl refuses '
                             'anchors and aliases ("Will not support aliasing"): write each '
                             'value out')
            if isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                stack.pop()
                continue
            if not isinstance(event, yaml.NodeEvent):
                continue
            parent: Optional[_Frame] = stack[-1] if stack else None
            opens = isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent))
            shown = 'a list' if isinstance(event, yaml.SequenceStartEvent) else \
                excerpt(str(getattr(event, 'value', '')))[1:-1]
            if parent is None:                          # the document's root
                if not isinstance(event, yaml.MappingStartEvent):
                    raise refuse(event, f'the file holds {shown}, not node sections; '
                                 + _SECTION)
                name, parameters = '', False
            elif parent.mapping and parent.pending is None:     # a key
                if not isinstance(event, yaml.ScalarEvent):
                    raise refuse(event, 'a mapping key that is not a name; ' + _SECTION)
                keys += 1
                if keys > MAX_KEYS:
                    raise refuse(event, f'more than {MAX_KEYS:,} names; a parameter file of '
                                 'this suite holds a few hundred (is it the right file?)')
                parent.pending = event.value
                continue
            elif parent.mapping:                        # the value of parent.pending
                key = str(parent.pending)
                parent.pending = None
                name = f'{parent.name}.{key}' if parent.name else key
                parameters = parent.parameters
                if not parameters and key == 'ros__parameters':
                    if not isinstance(event, yaml.MappingStartEvent):
                        raise refuse(event, f'ros__parameters is {shown}; it must be a mapping '
                                     'of names to values')
                    sections += 1
                    name, parameters = '', True
                elif not parameters and not isinstance(event, yaml.MappingStartEvent):
                    raise refuse(event, f'{excerpt(key, 60)[1:-1]} is {shown}, not a node '
                                 f'section; {_SECTION}')
            else:                                       # an item of an array
                label = excerpt(parent.name, 60)[1:-1]
                if opens:
                    raise refuse(event, f'the array {label} holds a list or mapping; a ROS '
                                 'array parameter holds values of one type')
                parent.items += 1
                if parent.items > MAX_ARRAY_ITEMS:
                    raise refuse(event, f'the array {label} has more than '
                                 f'{MAX_ARRAY_ITEMS:,} items; the largest array a node of '
                                 'this suite takes is a joint density of N_i * N_j values')
                value = rcl_scalar(event.value, event.style in ("'", '"'))
                item = None if value is None else rcl_type_name(value)
                if item is not None and parent.kind not in (None, item):
                    raise refuse(event, f'the array {label} mixes types {parent.kind} and '
                                 f'{item}; a ROS array holds one type (write 1.0, not 1, in a '
                                 'list of doubles)')
                parent.kind = parent.kind or item
                continue
            if opens:
                stack.append(_Frame(isinstance(event, yaml.MappingStartEvent), name,
                                    parameters))
                if len(stack) > MAX_NESTING:
                    raise refuse(event, f'nested more than {MAX_NESTING} levels deep; a '
                                 'parameter file nests a node, ros__parameters and a few '
                                 'namespaces')
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        what = getattr(err, 'problem', None) or str(err).splitlines()[0]
        lines = text.splitlines()
        line = lines[mark.line] if mark and mark.line < len(lines) else ''
        hint = 'indent with spaces, not tabs' if '\t' in line else 'expected YAML text'
        raise ParameterTextError(f'{where} is not valid YAML{at}: {excerpt(what)[1:-1]} '
                                 f'({hint}; ROS parameter files are YAML)') from err
    if not content:                         # comments only
        raise empty
    if not sections:
        raise ParameterTextError(f'{where} has no "ros__parameters" section; {_SECTION}')
    return text
