"""``afm-sweep``: a grid and Monte Carlo study of the closed loop on Dask.

Each run is one Dask task calling the offline engine (what ``afm-sim`` runs)
with the base file's parameters and that run's values; see
:mod:`afm_controllers.study.sweep` for the grid, the draws and the parameter names,
and :mod:`afm_controllers.study.sweep_store` for the results folder and resuming.
Without ``--scheduler`` a ``LocalCluster`` of ``--workers`` processes (default:
the core count) runs them, on the loopback and over TLS with credentials of its
own; with ``--scheduler`` an existing cluster does (``dask scheduler``, ``dask
worker`` on other machines, each with this package installed and the parameter
file's paths readable): ``tls://HOST:PORT`` with ``--tls-ca-file``,
``--tls-cert`` and ``--tls-key`` (``--tls-credentials DIR`` writes a set), or
plain ``tcp://`` on the loopback (elsewhere only with ``--insecure``); see
:mod:`afm_controllers.study.sweep_cluster`.  Every value is checked before anything
is submitted: exit 2 with one line.  Ctrl-C cancels
what is queued, keeps the finished rows (exit 130); the same command resumes.
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
import time
from typing import Any, Dict, List, Optional

from afm_controllers.errors import ControllerError
from afm_controllers.schema import CONTROLLER_TYPES
from afm_controllers.study.sweep import (Run, Study, SweepError, parse_draw, parse_set, run_one,
                                         study_kind)
from afm_controllers.study.sweep_cluster import (check_address, connect, local_cluster,
                                                 quiet_heartbeats, tls_security,
                                                 write_credentials)
from afm_controllers.study.sweep_report import write_report
from afm_controllers.study.sweep_store import ResultsFolder
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main', 'parser']


def parser() -> argparse.ArgumentParser:
    """Return the command line of ``afm-sweep``."""
    p = argparse.ArgumentParser(prog='afm-sweep', description=__doc__.split('\n')[0])
    p.add_argument('--params', required=True, help='base closed-loop parameter file, or a '
                   'scan file (config/scan.yaml: a study of virtual scans)')
    p.add_argument('--controller', choices=CONTROLLER_TYPES + ('none',),
                   help='override controller.type (none: open-loop scans)')
    p.add_argument('--filter', choices=('model', 'linear', 'none'), help='override filter.type')
    p.add_argument('--set', action='append', default=[], metavar='NAME=V1,V2,...',
                   help='grid values of one parameter (repeat: the cartesian product)')
    p.add_argument('--draw', action='append', default=[], metavar='NAME=DIST(a,b)',
                   help='Monte Carlo draws of one parameter: normal(mean,std), '
                   'lognormal(median,sigma), uniform(low,high), randint(low,high)')
    p.add_argument('--draws', type=int, default=0, help='draws per grid point')
    p.add_argument('--seed', type=int, default=0, help='seed of the draws')
    p.add_argument('--duration', type=float, help='simulated seconds per run (default 4)')
    p.add_argument('--after', type=float, help='errors from this time on, s (default 2)')
    p.add_argument('--output', required=True, help='results folder (resumed if it holds '
                   'this study)')
    where = p.add_mutually_exclusive_group()
    where.add_argument('--scheduler', metavar='ADDRESS', help='run on this Dask scheduler: '
                       'tls://host:port with the --tls-* files, or tcp://127.0.0.1:port')
    where.add_argument('--workers', type=int, help='local cluster size (default: the cores)')
    tls = p.add_argument_group('a TLS scheduler (the files dask scheduler and dask worker '
                               'were given)')
    tls.add_argument('--tls-ca-file', metavar='PEM', help='CA certificate(s)')
    tls.add_argument('--tls-cert', metavar='PEM', help='this client\'s certificate')
    tls.add_argument('--tls-key', metavar='PEM', help='this client\'s private key')
    tls.add_argument('--insecure', action='store_true', help='allow a plain tcp:// '
                     'scheduler on another host (unauthenticated: anyone who can reach it '
                     'can run code there)')
    tls.add_argument('--tls-credentials', metavar='DIR', action=_WriteCredentials,
                     help='write a new ca.pem, cert.pem and key.pem for a TLS cluster into '
                     'DIR and exit')
    p.add_argument('--retries', type=int, default=1, help='re-runs of a task whose worker '
                   'failed (a run whose parameters fail is a row, not retried)')
    p.add_argument('--force', action='store_true', help='start over in --output')
    add_progress_options(p)
    return p


class _WriteCredentials(argparse.Action):
    """``--tls-credentials DIR``: write the files and exit, as ``--version`` would."""

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            paths = write_credentials(str(values))
        except SweepError as err:
            parser.exit(2, f'afm-sweep: error: {err}\n')
        print(f'afm-sweep: wrote {paths["ca"]}, {paths["cert"]} and {paths["key"]} '
              '(owner-only); give them to dask scheduler, dask worker and afm-sweep as '
              '--tls-ca-file, --tls-cert and --tls-key')
        parser.exit(0)


def _study(args: argparse.Namespace) -> Study:
    from afm_controllers.loop.engine import load_closed_loop
    from afm_stage_sim.io.parameter_file import load_parameter_file
    if args.draws < 0 or args.retries < 0:
        raise SweepError('--draws and --retries must be >= 0')
    if args.workers is not None and args.workers < 1:
        raise SweepError(f'--workers must be >= 1, got {args.workers}')
    sections = load_parameter_file(args.params)
    kind = study_kind(sections)
    if kind == 'scan':
        if args.duration is not None or args.after is not None:
            raise SweepError('--duration and --after are for closed-loop studies: a scan '
                             'lasts as long as its raster (scan.lines, scan.line_rate)')
        if args.controller == 'none':
            sections['/scanner'] = dict(sections['/scanner'], **{'scan.drive': 'open_loop'})
    else:
        sections = load_closed_loop(args.params)
        if args.controller == 'none':
            raise SweepError('--controller none (open loop) is for scan studies')
    return Study(sections, grid=[parse_set(s, kind) for s in args.set],
                 draws=[parse_draw(d, kind) for d in args.draw], n_draws=args.draws,
                 seed=args.seed, duration=4.0 if args.duration is None else args.duration,
                 after=2.0 if args.after is None else args.after,
                 controller=None if args.controller == 'none' else args.controller,
                 filter_kind=args.filter)


def _security(args: argparse.Namespace):
    """Return the ``--tls-*`` files' ``Security`` (or None), once ``--scheduler`` is checked."""
    security = tls_security(args.tls_ca_file, args.tls_cert, args.tls_key)
    if args.scheduler:
        check_address(args.scheduler, security, allow_insecure=args.insecure)
    elif security is not None or args.insecure:
        raise SweepError('--tls-* and --insecure are for --scheduler; the local cluster '
                         'makes credentials of its own')
    return security


def _client(args: argparse.Namespace, security):
    """Return ``(client, cluster or None, worker count)``."""
    from distributed import Client
    if args.scheduler:
        client, workers = connect(args.scheduler, security, allow_insecure=args.insecure)
        return client, None, workers
    workers = args.workers or os.cpu_count() or 1
    cluster = local_cluster(workers)
    client = Client(cluster)
    quiet_heartbeats(client)
    return client, cluster, workers


def _submit(client, study: Study, runs: List[Run], retries: int) -> Dict[Any, Run]:
    futures = {}
    for run in runs:
        future = client.submit(run_one, study.sections_for(run), study.duration, study.after,
                               study.controller, study.filter_kind, key=f'afm-sweep-{run.key}',
                               retries=retries, pure=False)
        futures[future] = run
    return futures


def main(argv: Optional[List[str]] = None) -> int:
    """Run the study; exit 0, 1 if a run failed, 2 on bad input, 130 when interrupted.

    SIGINT and SIGTERM both interrupt it as Ctrl-C does: the finished rows are kept,
    the tables and the report written, and the same command resumes.
    """
    # Started with '&', a command inherits SIGINT ignored; SIGTERM would end it at once.
    previous = (signal.signal(signal.SIGINT, signal.default_int_handler),
                signal.signal(signal.SIGTERM, _interrupt))
    try:
        return _main(argv)
    except KeyboardInterrupt:
        # Before the runs (checking, starting the cluster) or while writing the tables:
        # the journal holds every finished row.
        print('afm-sweep: interrupted', file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f'signal {signum}')


def _main(argv: Optional[List[str]]) -> int:
    args = parser().parse_args(argv)
    command = 'afm-sweep ' + ' '.join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    try:
        security = _security(args)
        study = _study(args)
        folder = ResultsFolder(args.output, study, force=args.force)
        runs = study.runs()
        pending = folder.pending(runs)
        if pending:
            study.check_first()
    except (SweepError, AfmStageError, ControllerError) as err:
        print(f'afm-sweep: error: {err}', file=sys.stderr)
        return 2
    resumed = len(runs) - len(pending)
    start = time.monotonic()
    client, cluster, workers = None, None, 0
    if pending:
        try:
            client, cluster, workers = _client(args, security)
        except SweepError as err:
            print(f'afm-sweep: error: {err}', file=sys.stderr)
            return 2
    folder.start()          # only now: a refused command leaves the folder as it was
    if resumed:
        print(f'afm-sweep: resuming {args.output}: {resumed} of {len(runs)} runs done',
              file=sys.stderr)
    interrupted = False
    if client is not None:
        interrupted = _run(client, study, folder, pending, args)
        client.close()
        if cluster is not None:
            cluster.close()
    folder.write_tables(runs)
    report = write_report(args.output, study, folder.ordered(runs), len(runs), command)
    rows = folder.ordered(runs)
    failed = sum(1 for r in rows if r['error'])
    where = args.scheduler or f'a local cluster of {workers} workers'
    summary = (f'{len(rows)} of {len(runs)} runs ({resumed} resumed, {failed} failed) in '
               f'{time.monotonic() - start:.1f} s on {where if pending else "nothing"}; '
               f'{args.output}/results.csv, results.parquet, {os.path.basename(report)}')
    if interrupted:
        print(f'afm-sweep: interrupted: kept {len(rows)} finished runs of {len(runs)}; run the '
              'same command to resume', file=sys.stderr)
        print(summary)
        return 130
    print(summary)
    return 1 if failed else 0


def _run(client, study: Study, folder: ResultsFolder, pending: List[Run],
         args: argparse.Namespace) -> bool:
    """Submit ``pending`` and journal each row as it finishes; return True if interrupted."""
    from distributed import as_completed
    futures = _submit(client, study, pending, args.retries)
    bar = progress(len(pending), 'afm-sweep', enabled=progress_enabled(args), unit='run')
    try:
        for future in as_completed(futures):
            run = futures[future]
            try:
                result = future.result()
            except Exception as err:  # noqa: BLE001 - a lost worker or a bug: the row says so
                result = {'error': f'failed after {args.retries} retries: '
                                   f'{type(err).__name__}: {err}', 'worker': ''}
            folder.add(run, result)
            bar.update(1)
    except KeyboardInterrupt:
        client.cancel(list(futures))
        return True
    finally:
        bar.close()
    return False


if __name__ == '__main__':
    sys.exit(main())
