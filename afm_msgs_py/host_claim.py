"""Names one process on this host holds at a time, whatever discovery sees.

Two stages of one name (or on one measurement topic) in one DDS domain would each take
part of the commands.  Discovery finds the other only after its announcements arrive,
which on a loaded host can take longer than any wait a stage can afford before its
first step.  A claim does not wait: each name is a file locked with ``flock`` in a
directory of this user's, keyed by the domain and the network namespace (processes in
different network namespaces do not share a DDS network), so a second claim on the
same host fails at once, naming the holder's PID.  The kernel drops the lock when the
holder ends, however it ends (a crash, SIGKILL): a stale file is claimed afresh.
Across hosts, discovery remains the only witness.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import List, Sequence
from urllib.parse import quote

from afm_msgs_py.errors import ClaimedError

__all__ = ['HostClaim', 'claim', 'claim_directory']


def claim_directory() -> Path:
    """Return this user's directory of claims (``$XDG_RUNTIME_DIR`` or the temp dir)."""
    base = os.environ.get('XDG_RUNTIME_DIR') or tempfile.gettempdir()
    path = Path(base) / f'afm_stage-claims-{os.getuid()}'
    path.mkdir(mode=0o700, exist_ok=True)
    return path


def _network_namespace() -> str:
    try:
        return str(os.stat('/proc/self/ns/net').st_ino)
    except OSError:                     # not Linux: one network
        return 'host'


class HostClaim:
    """Held names; :meth:`release` (or the process's end) gives them up."""

    def __init__(self, held: List[tuple]) -> None:
        """``held``: ``(path, fd)`` of each locked file."""
        self._held = held

    def release(self) -> None:
        """Give up every name (removing its file while still holding it)."""
        for path, fd in self._held:
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass
            os.close(fd)
        self._held = []


def _lock(path: Path, name: str) -> int:
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors='replace').strip()
            os.close(fd)
            raise ClaimedError(name, holder) from None
        # A holder that released (and removed the file) between our open and lock left
        # us an orphan: lock the file that is there now instead.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f'{os.getpid()}\n'.encode(), 0)
            return fd
        os.close(fd)


def claim(domain_id: int, names: Sequence[str]) -> HostClaim:
    """Claim each of ``names`` in DDS domain ``domain_id``; raise if one is held.

    Raises :class:`~afm_msgs_py.errors.ClaimedError` (naming the name and the holder's
    PID) if another process on this host, in the same domain and network namespace,
    holds one of them; the names claimed before it are given up again.

    Examples
    --------
    >>> held = claim(231, ['/doc/stage_sim'])
    >>> try:
    ...     claim(231, ['/doc/stage_sim'])
    ... except Exception as err:
    ...     print(type(err).__name__, str(err).startswith('/doc/stage_sim is held by PID'))
    ClaimedError True
    >>> held.release()
    """
    directory = claim_directory()
    prefix = f'domain{int(domain_id)}-net{_network_namespace()}-'
    held: List[tuple] = []
    try:
        for name in names:
            path = directory / (prefix + quote(name, safe='') + '.lock')
            held.append((path, _lock(path, name)))
    except BaseException:
        HostClaim(held).release()
        raise
    return HostClaim(held)
