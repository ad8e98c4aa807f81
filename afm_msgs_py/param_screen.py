r"""Screen a ROS parameter file before anything expands it: one verdict for nodes and tools.

rcl (``rcl_yaml_param_parser``) reads a parameter file through libyaml's events
and refuses anchors and aliases ("Will not support aliasing").  PyYAML's
composer, which the offline tools and the nodes' own pre-checks use, expands
them -- a "billion laughs" file of a few hundred bytes then grows without bound
-- and recurses once per nesting level (10,000 levels: ``RecursionError``).
:func:`screen_parameter_text` reads only the event stream (libyaml's, when
PyYAML has it), in a loop, before any of that: a file over
:data:`MAX_PARAMETER_FILE_BYTES`, one that is not UTF-8 text, empty, not YAML,
nested deeper than :data:`MAX_NESTING`, or using an anchor or alias is refused
with one line saying what was wrong and what is accepted.  The nodes run it
before rcl sees the file, the tools before they compose it, so both refuse the
same files with the same words.

Examples
--------
>>> screen_parameter_text('a: &x 1\nb: *x\n', 'p.yaml')  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
afm_msgs_py.errors.ParameterTextError: parameter file p.yaml, line 1: a YAML anchor (&x); ...
"""

from __future__ import annotations

import os
from typing import Union

import yaml

from afm_msgs_py.errors import ParameterTextError

__all__ = ['MAX_PARAMETER_FILE_BYTES', 'MAX_NESTING', 'read_parameter_file',
           'screen_parameter_text', 'compose_parameter_text']

#: A parameter file of this suite is a few kB; rcl takes minutes over a huge one and ignores
#: SIGINT meanwhile, so a larger file is refused before rcl (or a tool) reads it.
MAX_PARAMETER_FILE_BYTES = 1 << 20

#: Mappings and sequences inside one another: a node, ``ros__parameters`` and a few
#: parameter namespaces need well under ten.
MAX_NESTING = 64

#: libyaml's loader when PyYAML has it: the events and the composing both run in C.
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def read_parameter_file(path: Union[str, 'os.PathLike[str]']) -> str:
    """Return the text of the parameter file ``path``, for :func:`compose_parameter_text`.

    Raises
    ------
    ParameterTextError
        The file is missing or unreadable, larger than
        :data:`MAX_PARAMETER_FILE_BYTES`, or not UTF-8.
    """
    name = os.fspath(path)
    try:
        size = os.path.getsize(name)
        if size > MAX_PARAMETER_FILE_BYTES:
            raise ParameterTextError(
                f'parameter file {name} is {size:,} bytes; a parameter file of this suite is '
                f'at most {MAX_PARAMETER_FILE_BYTES:,} (is it the right file?)')
        with open(name, 'rb') as fh:
            raw = fh.read()
    except OSError as err:
        raise ParameterTextError(f'cannot read parameter file {name}: '
                                 f'{err.strerror or err}') from err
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


def screen_parameter_text(text: str, source: str = '<string>') -> str:
    """Return ``text`` if it may be composed as a ROS parameter file, else refuse it.

    Walks the YAML event stream once, without building anything.

    Raises
    ------
    ParameterTextError
        Empty, not YAML (with its line and column), nested deeper than
        :data:`MAX_NESTING`, or an anchor or alias (with its line).
    """
    where = f'parameter file {source}'
    empty = ParameterTextError(f'{where} is empty; expected "node_name: ros__parameters: '
                               '{name: value}"')
    if not text.strip():
        raise empty
    depth, content = 0, False
    try:
        for event in yaml.parse(text, Loader=_LOADER):
            content = content or isinstance(event, yaml.NodeEvent)
            anchor = getattr(event, 'anchor', None)
            if anchor is not None:
                kind = 'alias (*' if isinstance(event, yaml.AliasEvent) else 'anchor (&'
                raise ParameterTextError(
                    f'{where}, line {event.start_mark.line + 1}: a YAML {kind}{anchor}); rcl '
                    'refuses anchors and aliases ("Will not support aliasing"): write each '
                    'value out')
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > MAX_NESTING:
                    raise ParameterTextError(
                        f'{where}, line {event.start_mark.line + 1}: nested more than '
                        f'{MAX_NESTING} levels deep; a parameter file nests a node, '
                        'ros__parameters and a few namespaces')
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        what = getattr(err, 'problem', None) or str(err).splitlines()[0]
        lines = text.splitlines()
        line = lines[mark.line] if mark and mark.line < len(lines) else ''
        hint = 'indent with spaces, not tabs' if '\t' in line else 'expected YAML text'
        raise ParameterTextError(f'{where} is not valid YAML{at}: {what} ({hint}; ROS '
                                 'parameter files are YAML)') from err
    if not content:                         # comments only
        raise empty
    return text
