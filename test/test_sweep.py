"""afm-sweep: grids and draws on Dask, equal to the offline engine, interruptible, resumable."""

import csv
import gc
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.cli.sweep import main as sweep
from afm_controllers.loop.engine import build_loop, loop_steps, simulate
from afm_controllers.loop.metrics import loop_figures
from afm_controllers.study.sweep import Study, SweepError, parse_draw, parse_set
from afm_stage_sim.io.progress import progress  # noqa: F401 - the bar the command uses

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / 'config' / 'closed_loop.yaml')
BIN = Path(sys.executable).parent
SHORT = ['--duration', '0.3', '--after', '0.1']


def rows(folder):
    with open(Path(folder) / 'results.csv', newline='') as fh:
        return list(csv.DictReader(fh))


def serial(values, controller='pi', duration=0.3, after=0.1):
    """Run the offline engine in this process, as afm-sim does, with ``values`` set."""
    study = Study(load_closed_loop(CONFIG), duration=duration, after=after, controller=controller)
    sections = study.sections_for(type('R', (), {'values': values})())
    parts = build_loop(sections, controller=controller)
    run = simulate(parts, loop_steps(duration, after, parts.stage.period))
    return loop_figures(run, parts.controller, parts.stage.period, after)


@pytest.mark.parametrize('text, match', [
    ('controller.Kx=1,2', "unknown parameter 'controller.Kx'; did you mean controller.Kc"),
    ('controller.Kc', 'expected NAME=V1,V2'),
    ('controller.Kc=1,-5', r'controller.Kc = -5.0 is outside'),
    ('controller.type=pi,pid', 'controller.type must be one of'),
    ('controller.Kc=2,2', 'a value is given twice'),
    ('design.gain_span=1,2', 'array parameters cannot be swept'),
    ('hysteresis.N_i=24.5', 'hysteresis.N_i must be an integer'),
])
def test_bad_set_values_are_refused_with_the_reason(text, match):
    with pytest.raises(SweepError, match=match):
        parse_set(text)


@pytest.mark.parametrize('text, match', [
    ('hysteresis.eta=gamma(1,2)', "unknown distribution 'gamma'"),
    ('hysteresis.eta=normal(1)', 'takes two finite numbers'),
    ('hysteresis.eta=normal(1e7,-1)', 'needs a positive spread'),
    ('hysteresis.eta=uniform(2,1)', 'needs low < high'),
    ('sensor.seed=normal(1,2)', 'draw it with randint'),
    ('hysteresis.eta=randint(1,5)', 'draw it with normal, lognormal or uniform'),
    ('hysteresis.eta', 'expected NAME=DIST'),
])
def test_bad_draws_are_refused_with_the_reason(text, match):
    with pytest.raises(SweepError, match=match):
        parse_draw(text)


def test_draws_are_reproducible_checked_and_shared_by_the_grid():
    base = load_closed_loop(CONFIG)
    draws = [parse_draw('hysteresis.eta=lognormal(1.03e7,0.1)'),
             parse_draw('sensor.seed=randint(0,99)')]
    one = Study(base, grid=[parse_set('controller.Kc=200,300')], draws=draws, n_draws=5, seed=3)
    again = Study(base, grid=[parse_set('controller.Kc=200,300')], draws=draws, n_draws=5,
                  seed=3)
    assert [r.values for r in one.runs()] == [r.values for r in again.runs()]
    assert len(one.runs()) == 10 and len({r.key for r in one.runs()}) == 10
    etas = [r.values['hysteresis.eta'] for r in one.runs()]
    assert etas[:5] == etas[5:]                       # common random numbers
    assert np.std(np.log(etas[:5])) > 0.01
    other = Study(base, draws=draws, n_draws=5, seed=4).runs()
    assert [r.values for r in other] != [r.values for r in one.runs()[:5]]
    # A draw outside the parameter's range is refused before anything runs.
    with pytest.raises(SweepError, match=r'draw \d+ of --draw sensor.noise_rms: .* outside'):
        Study(base, draws=[parse_draw('sensor.noise_rms=normal(1e-8,1e-8)')], n_draws=50)
    with pytest.raises(SweepError, match='varied twice'):
        Study(base, grid=[parse_set('sensor.seed=1,2')], draws=draws, n_draws=1)
    with pytest.raises(SweepError, match='--draw needs --draws'):
        Study(base, draws=draws)


@pytest.mark.parametrize('args, match', [
    (['--set', 'controller.Kx=1'], "unknown parameter 'controller.Kx'"),
    (['--set', 'controller.Kc=1', '--after', '5'], r'--after = 5.0 s must lie in'),
    (['--set', 'amplifier.E_min=4.0e6'], 'the first run .* cannot be built'),
    (['--workers', '0'], '--workers must be >= 1'),
    (['--draw', 'hysteresis.eta=normal(1e7,1e5)'], '--draw needs --draws'),
    (['--scheduler', 'tcp://127.0.0.1:9'], 'cannot reach the Dask scheduler tcp://127.0.0.1:9'),
    (['--scheduler', 'tcp://192.0.2.1:8786'], 'plain TCP to another host: .* Use a tls://'),
    (['--scheduler', 'worker.example.org:8786'], 'plain TCP to another host'),
    (['--scheduler', 'tls://127.0.0.1:9'], 'is a TLS scheduler: give --tls-ca-file, --tls-cert'),
    (['--scheduler', 'tcp://127.0.0.1:9', '--tls-ca-file', CONFIG, '--tls-cert', CONFIG,
      '--tls-key', CONFIG], r'--tls-\* given, but tcp://127.0.0.1:9 is not a tls://'),
    (['--tls-cert', CONFIG], 'TLS needs all of .* missing --tls-ca-file, --tls-key'),
    (['--scheduler', 'tls://127.0.0.1:9', '--tls-ca-file', '/nonexistent/ca.pem',
      '--tls-cert', CONFIG, '--tls-key', CONFIG], '--tls-ca-file /nonexistent/ca.pem: cannot'),
    (['--insecure'], '--tls-\\* and --insecure are for --scheduler'),
])
def test_bad_input_exits_2_with_one_line_and_starts_nothing(tmp_path, capsys, args, match):
    out = tmp_path / 'study'
    assert sweep(['--params', CONFIG, '--output', str(out), *SHORT, *args]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('afm-sweep: error:')
    assert pytest.importorskip('re').search(match, err)
    assert not out.exists()


def test_a_local_cluster_leaves_no_temporary_files(tmp_path):
    # Dask's default scratch (dask-scratch-space and its locks) outlived every study.
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    proc = subprocess.run([str(BIN / 'afm-sweep'), '--params', CONFIG, '--output',
                           str(tmp_path / 'grid'), *SHORT, '--controller', 'pi', '--set',
                           'controller.Kc=200,300', '--workers', '2', '--quiet'],
                          env=dict(os.environ, TMPDIR=str(tmp)), capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert len(rows(tmp_path / 'grid')) == 2
    assert sorted(p.name for p in tmp.iterdir()) == []


def test_local_cluster_rows_equal_the_offline_engine_and_failures_are_rows(tmp_path, capsys):
    out = tmp_path / 'grid'
    # E_min = 3.5e6 is above E_max = 3e6: that run cannot be built and is a row with its error.
    rc = sweep(['--params', CONFIG, '--output', str(out), *SHORT, '--controller', 'pi',
                '--set', 'controller.Kc=200,300', '--set', 'amplifier.E_min=-3.0e6,3.5e6',
                '--workers', '2', '--quiet'])
    assert rc == 1, capsys.readouterr()
    got = rows(out)
    assert len(got) == 4
    assert [r['controller.Kc'] for r in got] == ['200.0', '200.0', '300.0', '300.0']
    for row in got:
        assert row['worker'].startswith('tls://127.0.0.1:')
        if row['amplifier.E_min'] == '3500000.0':
            assert 'E_min' in row['error'] and row['max_error_m'] == 'nan'
            continue
        assert row['error'] == ''
        expected = serial({'controller.Kc': float(row['controller.Kc'])})
        for name, value in expected.items():
            assert float(row[name]) == pytest.approx(value, rel=1e-12, nan_ok=True), name
    import pyarrow.parquet as pq
    table = pq.read_table(out / 'results.parquet').to_pylist()
    assert [r['run'] for r in table] == [r['run'] for r in got]
    assert (out / 'report.md').read_text().count('failed') >= 1
    assert (out / 'plots' / 'error_vs_controller_Kc.png').stat().st_size > 1000
    # A row equals afm-sim run with those parameters.
    text = Path(CONFIG).read_text().replace('      type: hinf', '      type: pi\n      Kc: 300.0')
    text = text.replace('model_params: filter_thermal_n24.yaml',
                        f'model_params: {ROOT}/config/filter_thermal_n24.yaml')
    config = tmp_path / 'kc300.yaml'
    config.write_text(text)
    from afm_controllers.cli.sim import main as afm_sim
    assert afm_sim(['--params', str(config), *SHORT, '--output', str(tmp_path / 'r.csv'),
                    '--quiet']) == 0
    printed = capsys.readouterr().out
    row = next(r for r in got if r['controller.Kc'] == '300.0' and not r['error'])
    assert f'max {float(row["max_error_m"]) * 1e6:.3f} um' in printed
    # Another study in the same folder is refused; --force starts over.
    assert sweep(['--params', CONFIG, '--output', str(out), '--duration', '0.4', '--after',
                  '0.1', '--set', 'controller.Kc=200']) == 2
    assert 'holds another study' in capsys.readouterr().err
    # A refused --force removes nothing.
    assert sweep(['--params', CONFIG, '--output', str(out), *SHORT, '--set',
                  'controller.Kx=200', '--force']) == 2
    assert len(rows(out)) == 4


def start(argv, log, sigint=signal.SIG_DFL, scratch=None):
    """Start a process in its own session with SIGINT at its default, as from a terminal.

    ``sigint=signal.SIG_IGN``: as a shell's ``&`` starts it.  ``scratch``: a folder for
    Dask's temporary files (its default, /tmp/dask-scratch-space, outlives the test).
    """
    env = dict(os.environ, DASK_TEMPORARY_DIRECTORY=str(scratch)) if scratch else None
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, sigint),
                            cwd=str(ROOT), env=env)


def stop(*procs):
    """SIGINT each process group at once, then wait (SIGKILL after 20 s)."""
    running = [p for p in procs if p.poll() is None]
    for proc in running:
        os.killpg(proc.pid, signal.SIGINT)
    for proc in running:
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_the_local_cluster_listens_on_the_loopback_and_admits_only_its_own_credentials():
    import psutil
    from distributed import Client
    from distributed.security import Security

    from afm_controllers.study.sweep_cluster import local_cluster
    me = psutil.Process()
    with local_cluster(2) as cluster:
        assert cluster.scheduler_address.startswith('tls://127.0.0.1:')
        with Client(cluster, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
            assert client.submit(sum, [1, 2], pure=False).result() == 3
        processes = [me] + me.children(recursive=True)
        listening = [c.laddr for p in processes for c in p.net_connections(kind='inet')
                     if c.status == psutil.CONN_LISTEN]
        # The scheduler (TLS and HTTP), two nannies, two workers (TLS and HTTP each).
        assert len(listening) >= 5
        assert {addr.ip for addr in listening} == {'127.0.0.1'}, listening
        assert all(addr.port != 8787 for addr in listening)
        # Another user of this machine: no credentials, or credentials of their own.
        for security in (None, Security.temporary()):
            with pytest.raises((OSError, TimeoutError, TypeError)):
                Client(cluster.scheduler_address, timeout=3, security=security)
            # A client that failed to start is garbage in a reference cycle, and its
            # __del__ stops the shared loop runner: collected inside the next client's
            # start it deadlocks there (seen in CI), so collect it here.
            gc.collect()


def test_tls_credentials_are_written_owner_only_and_never_over_a_file(tmp_path, capsys):
    folder = tmp_path / 'tls'
    with pytest.raises(SystemExit) as done:
        sweep(['--tls-credentials', str(folder)])
    assert done.value.code == 0
    assert '--tls-ca-file, --tls-cert and --tls-key' in capsys.readouterr().out
    assert oct((folder / 'key.pem').stat().st_mode & 0o777) == '0o600'
    assert 'BEGIN CERTIFICATE' in (folder / 'cert.pem').read_text()
    before = (folder / 'key.pem').read_bytes()
    with pytest.raises(SystemExit) as again:
        sweep(['--tls-credentials', str(folder)])
    assert again.value.code == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'ca.pem exists: remove it or choose another folder' in err
    assert (folder / 'key.pem').read_bytes() == before


@pytest.fixture
def dask_cluster(tmp_path):
    """Start a TLS ``dask scheduler`` and two ``dask worker`` processes on localhost.

    Yields the address, the worker addresses and the ``--tls-*`` options.
    """
    with pytest.raises(SystemExit) as made:
        sweep(['--tls-credentials', str(tmp_path / 'tls')])
    assert made.value.code == 0
    tls = []
    for option, name in (('--tls-ca-file', 'ca.pem'), ('--tls-cert', 'cert.pem'),
                         ('--tls-key', 'key.pem')):
        tls += [option, str(tmp_path / 'tls' / name)]
    info = tmp_path / 'scheduler.json'
    log = open(tmp_path / 'dask.log', 'w')
    procs = [start([str(BIN / 'dask'), 'scheduler', '--scheduler-file', str(info), '--host',
                    '127.0.0.1', '--port', '0', '--protocol', 'tls', *tls, '--no-dashboard',
                    '--dashboard-address', '127.0.0.1:0'], log, scratch=tmp_path)]
    try:
        deadline = time.monotonic() + 60
        while not info.exists():
            assert time.monotonic() < deadline, (tmp_path / 'dask.log').read_text()
            time.sleep(0.1)       # polling a file the scheduler writes: it has no other signal
        for name in ('w1', 'w2'):
            procs.append(start([str(BIN / 'dask'), 'worker', '--scheduler-file', str(info),
                                '--nthreads', '1', '--no-dashboard', '--name', name,
                                '--host', '127.0.0.1', *tls], log, scratch=tmp_path))
        from distributed import Client

        from afm_controllers.study.sweep_cluster import tls_security
        address = json.loads(info.read_text())['address']
        with Client(address, timeout=30, security=tls_security(*tls[1::2])) as client:
            client.wait_for_workers(2, timeout=60)
            workers = set(client.scheduler_info()['workers'])
        yield address, workers, tls
    finally:
        stop(*procs[1:])          # the workers first, so none waits for a scheduler gone
        stop(procs[0])
        log.close()


def test_a_running_scheduler_with_two_workers_returns_the_serial_rows(tmp_path, dask_cluster):
    address, workers, tls = dask_cluster
    assert address.startswith('tls://127.0.0.1:')
    out = tmp_path / 'remote'
    assert sweep(['--params', CONFIG, '--output', str(out), *SHORT, '--controller', 'pi',
                  '--set', 'controller.Kc=150,350', '--draw', 'sensor.seed=randint(0,999)',
                  '--draws', '2', '--seed', '7', '--scheduler', address, *tls,
                  '--quiet']) == 0
    got = rows(out)
    assert len(got) == 4 and {r['draw'] for r in got} == {'0', '1'}
    for row in got:
        assert row['worker'] in workers
        expected = serial({'controller.Kc': float(row['controller.Kc']),
                           'sensor.seed': int(row['sensor.seed'])})
        assert float(row['max_error_m']) == pytest.approx(expected['max_error_m'], rel=1e-12)
        assert float(row['rms_error_m']) == pytest.approx(expected['rms_error_m'], rel=1e-12)
    report = (out / 'report.md').read_text()
    assert 'Max error over 4 runs (2 draws of sensor.seed' in report
    for plot in ('max_error_histogram.png', 'error_vs_sensor_seed.png',
                 'error_vs_controller_Kc.png'):
        assert (out / 'plots' / plot).stat().st_size > 1000


# Every way of stopping keeps the rows; resuming is the same command whatever stopped it,
# so one case runs it (a second cluster and six more runs each).
@pytest.mark.parametrize('started, stop_signal, resume', [
    (signal.SIG_DFL, signal.SIGINT, True), (signal.SIG_IGN, signal.SIGINT, False),
    (signal.SIG_DFL, signal.SIGTERM, False)], ids=['Ctrl-C', 'SIGINT after &', 'SIGTERM'])
def test_ctrl_c_keeps_the_finished_rows_and_the_same_command_resumes(tmp_path, started,
                                                                     stop_signal, resume):
    out = tmp_path / 'interrupted'
    argv = [str(BIN / 'afm-sweep'), '--params', CONFIG, '--output', str(out), '--duration',
            '0.4', '--after', '0.1', '--controller', 'pi', '--set',
            'controller.Kc=100,150,200,250,300,350,400,450', '--workers', '2', '--quiet']
    log_path = tmp_path / 'sweep.log'
    with open(log_path, 'w') as log:
        proc = start(argv, log, started)
        try:
            deadline = time.monotonic() + 120
            while not (out / 'results.csv').exists() or len(rows(out)) < 2:
                assert proc.poll() is None, log_path.read_text()
                assert time.monotonic() < deadline, 'no run finished'
                time.sleep(0.1)   # polling the journal: the stimulus is the second row on disk
            if stop_signal == signal.SIGINT:     # a terminal's Ctrl-C: the whole group
                os.killpg(proc.pid, signal.SIGINT)
            else:                                 # `kill PID`: the command only
                os.kill(proc.pid, signal.SIGTERM)
            assert proc.wait(timeout=60) == 130
        finally:
            stop(proc)
    text = log_path.read_text()
    assert 'interrupted: kept' in text and 'Traceback' not in text
    kept = rows(out)
    assert 2 <= len(kept) < 8
    assert (out / 'results.parquet').exists() and (out / 'report.md').exists()
    assert all(r['error'] == '' for r in kept)
    if not resume:
        return
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=str(ROOT))
    assert done.returncode == 0, done.stderr
    assert f'resuming {out}: {len(kept)} of 8 runs done' in done.stderr
    final = rows(out)
    assert len(final) == 8 and len({r['run'] for r in final}) == 8
    for before in kept:                              # the kept rows were not re-run
        assert next(r for r in final if r['run'] == before['run']) == before


SCAN = str(ROOT / 'config' / 'scan.yaml')
SCAN_SMALL = ['--set', 'scan.lines=4', '--set', 'scan.pixels=32', '--set', 'scan.size_x=10e-6',
              '--set', 'scan.size_y=10e-6', '--set', 'scan.lead_in=0.2']


@pytest.mark.parametrize('name, section', [
    ('scan.line_rate', '/scanner'),
    ('sample.pitch', '/scanner'),
    ('x.controller.Kc', '/x/controller'),
    ('y.hysteresis.eta', '/y/stage_sim'),
    ('controller.Kc', '/*/controller'),
    ('z.controller.Ti', '/z/controller'),
    ('tapping.quality', '/scanner'),
    ('feedforward.alpha', '/scanner'),
])
def test_scan_study_names_find_their_node(name, section):
    from afm_controllers.study.sweep import section_of
    assert section_of(name, 'scan')[0] == section


@pytest.mark.parametrize('text, match', [
    ('reference.r0=0.0', "a scan's references are its raster's"),
    ('x.controler.Kc=1.0', "unknown scan parameter 'x.controler.Kc'"),
    ('scan.line_rate=-1', r'scan.line_rate = -1.0 is outside'),
])
def test_bad_scan_study_values_are_refused(text, match):
    with pytest.raises(SweepError, match=match):
        parse_set(text, 'scan')


def test_a_scan_study_row_is_afm_scans_metrics(tmp_path, capsys):
    # Each row is afm-scan with those values: the same image metrics, to the bit.
    out = tmp_path / 'study'
    assert sweep(['--params', SCAN, '--controller', 'pi', '--set', 'scan.line_rate=10,20',
                  *SCAN_SMALL, '--output', str(out), '--workers', '2']) == 0
    got = rows(out)
    assert len(got) == 2 and not any(r['error'] for r in got)
    from afm_controllers.cli.scan import main as afm_scan
    scan_out = tmp_path / 'scan'
    capsys.readouterr()
    assert afm_scan(['--params', SCAN, '--controller', 'pi', '--line-rate', '20', '--lines', '4',
                     '--pixels', '32', '--size', '10e-6', '--set', 'scan.lead_in=0.2',
                     '--output', str(scan_out), '--workers', '1']) == 0
    metrics = json.loads((scan_out / 'metrics.json').read_text())
    row = next(r for r in got if float(r['scan.line_rate']) == 20.0)
    for name in ('x_feature_error_max_m', 'trace_retrace_offset_m', 'height_rms_error_m'):
        assert float(row[name]) == metrics[name], name
    assert '## Failed runs' not in (out / 'report.md').read_text()
    # A closed-loop option that means nothing for a scan is refused.
    assert sweep(['--params', SCAN, '--duration', '1', '--output', str(tmp_path / 'x')]) == 2
    assert 'a scan lasts as long as its raster' in capsys.readouterr().err


def test_a_z_loop_study_varies_the_tube_and_is_headed_by_its_figures(tmp_path, capsys):
    out = tmp_path / 'z'
    small = [a.replace('scan.pixels=32', 'scan.pixels=64') for a in SCAN_SMALL]
    assert sweep(['--params', SCAN, '--set', 'scan.z_loop=true', '--set', 'scan.line_rate=5',
                  '--set', 'z.controller.Ti=1.7e-5,6.8e-5', *small, '--output', str(out),
                  '--workers', '2']) == 0
    got = sorted(rows(out), key=lambda r: float(r['z.controller.Ti']))
    assert len(got) == 2 and not any(r['error'] for r in got)
    # A quarter of the integral gain: the edges widen, as the scan itself measures them.
    fast, slow = (float(r['edge_width_up_m']) for r in got)
    assert slow > 1.5 * fast
    assert all(float(r['free_intervals']) > 0 for r in got)
    assert 'parachuting, longest (um)' in (out / 'report.md').read_text()
    # A cantilever that cannot press is refused before anything is submitted.
    assert sweep(['--params', SCAN, '--set', 'scan.z_loop=true', '--set',
                  'cantilever.setpoint=0', *SCAN_SMALL, '--output', str(tmp_path / 'bad')]) == 2
    assert 'cantilever.setpoint = 0' in capsys.readouterr().err
