"""Where a sweep runs: a local Dask cluster, or a running scheduler, reached safely.

Dask's wire protocol unpickles what it is sent, so whoever can reach a scheduler or
a worker can run code as the user who started it.  This module keeps that
surface closed by default:

- :func:`local_cluster` listens on ``127.0.0.1`` only, and over TLS with
  credentials made for that cluster alone (``Security.temporary``: a key and a
  self-signed certificate held in memory, never written), so neither another
  machine nor another user of this one can submit work to it.  Its HTTP servers
  serve no routes (no dashboard) and listen on loopback ports the system picks.
- :func:`connect` reaches a running scheduler over ``tls://`` with the CA,
  certificate and key the user gives, or over plain ``tcp://`` on the loopback
  only; plain ``tcp://`` to another host is refused unless asked for
  (``allow_insecure``), since it is unauthenticated.
- :func:`write_credentials` writes a key and certificate that a scheduler, its
  workers and ``afm-sweep`` can share (``dask scheduler --protocol tls
  --tls-ca-file ... --tls-cert ... --tls-key ...``).

Examples
--------
>>> tls_security(None, None, None) is None
True
>>> is_loopback('tcp://127.0.0.1:8786'), is_loopback('tcp://192.0.2.7:8786')
(True, False)
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import os
import signal
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

from afm_controllers.study.sweep import SweepError

__all__ = ['CREDENTIAL_FILES', 'check_address', 'connect', 'is_loopback', 'local_cluster',
           'quiet_heartbeats', 'tls_security', 'write_credentials']

#: One thread of BLAS per worker process: the workers are the parallelism.
_WORKER_ENV = {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}

#: The files :func:`write_credentials` writes: CA, certificate, key.
CREDENTIAL_FILES = ('ca.pem', 'cert.pem', 'key.pem')


def local_cluster(workers: int, tls: bool = True):
    """Start a ``LocalCluster`` of ``workers`` one-thread processes on the loopback.

    Parameters
    ----------
    workers : int
        Worker processes, one thread each.
    tls : bool
        Encrypt and authenticate every connection with temporary credentials
        (the default); ``False`` is plain TCP on the loopback, for benchmarks.

    The workers ignore SIGINT: a terminal's Ctrl-C reaches the whole process group,
    and this process, not each worker, handles it.
    """
    import shutil
    import tempfile
    import weakref

    import dask
    from distributed import LocalCluster
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The workers' scratch space is this cluster's own, removed with it (Dask's default
    # leaves /tmp/dask-scratch-space and its lock files behind).
    scratch = tempfile.mkdtemp(prefix='afm-sweep-dask-')
    try:
        # No routes: the scheduler always starts an HTTP server, even without a dashboard.
        # The scheduler and nannies take their own scratch from temporary-directory.
        with dask.config.set({'distributed.scheduler.http.routes': [],
                              'temporary-directory': scratch}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   host='127.0.0.1', scheduler_port=0,
                                   dashboard_address='127.0.0.1:0',
                                   scheduler_kwargs={'dashboard': False},
                                   security=True if tls else None, local_directory=scratch,
                                   silence_logs=logging.ERROR, env=_WORKER_ENV)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
    weakref.finalize(cluster, shutil.rmtree, scratch, True)
    return cluster


class _HeartbeatLost(logging.Filter):
    """Drop a local worker's "failed to communicate during heartbeat" traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        """Return False for the heartbeat failure, True for everything else."""
        message = record.getMessage()
        return not message.startswith('Failed to communicate with scheduler during heartbeat')


def _install_heartbeat_filter(dask_worker: Any = None) -> None:
    logging.getLogger('distributed.worker').addFilter(_HeartbeatLost())


def quiet_heartbeats(client: Any) -> None:
    """Keep a local cluster's workers from printing a traceback when the sweep ends early.

    On a Ctrl-C the sweep closes its scheduler while a worker may be in a heartbeat;
    the worker then logs the closed stream with a traceback, on the terminal the user
    pressed Ctrl-C in.  On the loopback that only means this process is ending, so
    the workers drop that one message (every other log line stays).
    """
    client.run(_install_heartbeat_filter)


def is_loopback(address: str) -> bool:
    """Return whether a Dask address (``tcp://HOST:PORT``) is on the loopback."""
    from distributed.comm.addressing import parse_address, parse_host_port
    _, location = parse_address(address)
    host = parse_host_port(location)[0] if location else ''
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:        # a host name: it may resolve anywhere
        return False


def tls_security(ca_file: Optional[str], cert: Optional[str], key: Optional[str]):
    """Return the client ``Security`` of three PEM files, or None if none is given.

    Raises
    ------
    SweepError
        If only some are given, or one cannot be read.
    """
    given = {'--tls-ca-file': ca_file, '--tls-cert': cert, '--tls-key': key}
    if not any(given.values()):
        return None
    missing = [name for name, value in given.items() if not value]
    if missing:
        raise SweepError(f'TLS needs all of --tls-ca-file, --tls-cert and --tls-key; missing '
                         f'{", ".join(missing)}')
    for name, value in given.items():
        if not os.access(str(value), os.R_OK):
            raise SweepError(f'{name} {value}: cannot read it')
    from distributed.security import Security
    return Security(tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key,
                    require_encryption=True)


def connect(address: str, security: Any = None, allow_insecure: bool = False,
            worker_wait: float = 60.0) -> Tuple[Any, int]:
    """Return ``(client, worker count)`` of a running scheduler, once it has a worker.

    Raises
    ------
    SweepError
        If :func:`check_address` refuses the address, or it is unreachable, or it
        has no worker for ``worker_wait`` seconds.
    """
    from distributed import Client
    check_address(address, security, allow_insecure)
    try:
        client = Client(address, timeout=10, security=security)
    except (OSError, TimeoutError) as err:
        raise SweepError(f'cannot reach the Dask scheduler {address}: {err}') from err
    try:
        client.wait_for_workers(1, timeout=worker_wait)
    except TimeoutError as err:
        client.close()
        raise SweepError(f'the Dask scheduler {address} has had no worker for '
                         f'{worker_wait:g} s (start one: dask worker {address})') from err
    return client, len(client.scheduler_info()['workers'])


def check_address(address: str, security: Any = None, allow_insecure: bool = False) -> None:
    """Refuse a scheduler address that is unsafe or does not match ``security``.

    Raises
    ------
    SweepError
        If the address is plain TCP to another host without ``allow_insecure``, or
        TLS without ``security``, or ``security`` is given for a non-TLS address.
    """
    from distributed.comm.addressing import parse_address
    try:
        scheme = parse_address(address)[0]
    except ValueError as err:
        raise SweepError(f'--scheduler {address!r}: {err} (accepted: tls://HOST:PORT, '
                         'tcp://HOST:PORT)') from err
    if scheme == 'tls' and security is None:
        raise SweepError(f'{address} is a TLS scheduler: give --tls-ca-file, --tls-cert and '
                         '--tls-key')
    if scheme != 'tls' and security is not None:
        raise SweepError(f'--tls-* given, but {address} is not a tls:// address')
    if scheme == 'tcp' and not allow_insecure and not is_loopback(address):
        raise SweepError(
            f'{address} is plain TCP to another host: Dask runs whatever it is sent, so '
            'anyone on that network could run code on the cluster. Use a tls:// scheduler '
            'with --tls-ca-file, --tls-cert and --tls-key (afm-sweep --tls-credentials DIR '
            'writes them), or pass --insecure on a network you trust')


def write_credentials(folder: str) -> Dict[str, str]:
    """Write a new key and self-signed certificate for a TLS cluster into ``folder``.

    The certificate is its own CA, as ``Security.temporary``'s is: any process that
    holds ``key.pem`` can join, none other can.  Existing files are never replaced.

    Returns
    -------
    dict
        ``{'ca': path, 'cert': path, 'key': path}``.

    Raises
    ------
    SweepError
        If a file is there already or the folder cannot be written.
    """
    from distributed.security import Security
    paths = [Path(folder) / name for name in CREDENTIAL_FILES]
    for path in paths:
        if path.exists():
            raise SweepError(f'{path} exists: remove it or choose another folder')
    temporary = Security.temporary()
    contents = (temporary.tls_ca_file, temporary.tls_client_cert, temporary.tls_client_key)
    written = []
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
        for path, text in zip(paths, contents):
            # The key is readable by its owner only; 'x' refuses a file that appeared meanwhile.
            mode = 0o600 if path.name == 'key.pem' else 0o644
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
            written.append(path)
            with os.fdopen(fd, 'w') as out:
                out.write(text)
    except OSError as err:
        for path in written:
            with contextlib.suppress(OSError):
                path.unlink()
        raise SweepError(f'cannot write the credentials into {folder}: {err}') from err
    return dict(zip(('ca', 'cert', 'key'), (str(p) for p in paths)))
