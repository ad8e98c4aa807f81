"""Check an output path before the work that fills it: never overwrite, never fail late.

A tool that runs for seconds or minutes and then cannot write its result (a
missing or read-only folder) has wasted the run; one that replaces an existing
file has lost something recorded.  :func:`check_output_file` refuses both up
front, with what was wrong and what is accepted.

Examples
--------
>>> check_output_file('/no/such/folder/run.csv')
Traceback (most recent call last):
...
afm_stage_sim.errors.OutputError: cannot write /no/such/folder/run.csv: its folder \
/no/such/folder does not exist (create it, or choose another)
"""

from __future__ import annotations

import os
import sys
from typing import Union

from afm_stage_sim.errors import OutputError

__all__ = ['check_output_file', 'refuse_unconverged']


def check_output_file(path: Union[str, 'os.PathLike[str]'], *, overwrite: bool = False) -> None:
    """Refuse ``path`` as an output file unless it can be written (and is new, or ``overwrite``).

    Raises
    ------
    FileExistsError
        ``path`` exists and not ``overwrite`` (the tools' ``--force``).
    OutputError
        Its folder does not exist, is not a folder, or is not writable.
    """
    name = os.fspath(path)
    if os.path.exists(name) and not overwrite:
        raise FileExistsError(f'{name} exists; refusing to overwrite it (use --force)')
    folder = os.path.dirname(os.path.abspath(name))
    if not os.path.isdir(folder):
        what = 'is not a folder' if os.path.exists(folder) else 'does not exist'
        raise OutputError(f'cannot write {name}: its folder {folder} {what} (create it, or '
                          'choose another)')
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f'cannot write {name}: its folder {folder} is not writable by this '
                          'user (choose another)')


def refuse_unconverged(tool: str, converged: bool, message: str, output: str,
                       write_anyway: bool) -> bool:
    """Return True (having said why on stderr) if a fit's model must not be written.

    A model from a fit that did not converge is written only when asked
    (``--write-unconverged``), never silently as a usable file.
    """
    if converged or write_anyway:
        return False
    print(f'{tool}: the fit did NOT converge ({message}); nothing written to {output} '
          '(--write-unconverged writes its best model anyway)', file=sys.stderr)
    return True
