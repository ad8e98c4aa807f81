"""File paths given as parameters: where a relative path in a parameter file points.

A ROS user runs nodes from any directory, with a parameter file from the
source tree or from the install's ``share/afm_stage/config``.  So a path
parameter (:data:`PATH_PARAMETERS`) resolves as:

* absolute: as given;
* ``package://afm_stage/...``: against the package's share directory (the
  installed one, or this source tree when the package is not installed in an
  ament prefix, where ``config/`` sits as it does in ``share/afm_stage``);
* relative, set by a parameter file: against that file's directory;
* relative, set on the command line (``-p``): against the working directory,
  as any command-line path.

Which file set a value a node holds, and so which directory a relative path
is relative to, is :func:`afm_stage_sim.io.parameter_file.resolve_parameter_paths`'s.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Union

from afm_stage_sim.errors import ParameterFileError

__all__ = ['PATH_PARAMETERS', 'PACKAGE', 'resolve_path', 'portable_path', 'package_share']

#: Parameters whose string value is a file path (relative ones are resolved).
PATH_PARAMETERS = ('filter.model_params', 'reference.csv_path', 'waveform.csv_path',
                   'sample.file')
PACKAGE = 'afm_stage'
_SCHEME = 'package://'


def package_share(package: str = PACKAGE) -> Path:
    """Return the package's share directory, or the source tree outside an ament prefix."""
    if package != PACKAGE:
        raise ParameterFileError(f'package://{package}/...: only package://{PACKAGE}/ paths '
                                 'are known here')
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(package))
    except (ImportError, LookupError, ValueError, OSError):     # not in an ament prefix
        return Path(__file__).resolve().parents[2]


def resolve_path(value: str, base: Optional[Union[str, os.PathLike]] = None) -> str:
    """Return ``value`` resolved: absolute, ``package://``, or relative to ``base``.

    Examples
    --------
    >>> resolve_path('filter.yaml', '/opt/configs')
    '/opt/configs/filter.yaml'
    >>> resolve_path('/abs/model.yaml', '/opt/configs')
    '/abs/model.yaml'
    >>> resolve_path('')
    ''
    """
    if not value:
        return value
    if value.startswith(_SCHEME):
        package, _, rest = value[len(_SCHEME):].partition('/')
        if not rest:
            raise ParameterFileError(f'{value}: expected package://{PACKAGE}/<path>')
        return str(package_share(package) / rest)
    if os.path.isabs(value) or base is None:
        return value
    return os.path.normpath(os.path.join(os.fspath(base), value))


def portable_path(path: str) -> str:
    """Return a resolved ``path`` in a form that means the same from any directory.

    ``package://afm_stage/<rest>`` inside the package's share directory (so a
    node's dump still starts it after a reinstall elsewhere), else absolute.

    Examples
    --------
    >>> portable_path('/opt/configs/filter.yaml')
    '/opt/configs/filter.yaml'
    >>> portable_path('package://afm_stage/config/scan.yaml')
    'package://afm_stage/config/scan.yaml'
    """
    if not path or path.startswith(_SCHEME):
        return path
    full = os.path.abspath(path)
    try:
        rest = Path(full).relative_to(package_share())
    except ValueError:
        return full
    return f'{_SCHEME}{PACKAGE}/{rest.as_posix()}'
