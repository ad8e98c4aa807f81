"""A run a watchdog touched never passes as clean; one that merely stalled stays the same run.

``launch_scan.sh`` runs a small scan on the graph; mid-scan (at the stages' first progress
line) the test pauses the scanner with SIGSTOP (the stages then hear no command) and
resumes it with SIGCONT:

* ``watchdog.lockstep: hold`` (the default), paused past ``watchdog.timeout``: the
  stages hold their step, the image equals the offline engine's bit for bit, and the
  stall is counted and said (a WARNING, ``metrics.json``, ``report.md``);
* ``ramp``, paused past the timeout: the watchdog steps the stages, the script exits 3,
  the image differs from the offline one and every record says the run was touched;
* ``ramp``, paused for less than the timeout: nothing intervenes, exit 0, bit-equal.
"""

import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.scan.gwyddion import read_gwy
from afm_msgs_py.bag.runs import read_run
from afm_msgs_py.parameters import format_parameter_file
from afm_stage_sim.io.parameter_file import load_parameter_file
from test_recording_graph import Script, stop_leftover_scripts  # noqa: F401 (autouse)
from test_scan_graph import REPO, offline

pytestmark = pytest.mark.ros

#: Two lines of 32 pixels at 20 lines/s, 0.1 s of lead-in: 2,000 steps per axis, long
#: enough for the pause to fall mid-scan (at the stages' first progress line, 5%).
SHORT = ['--lines', '2', '--pixels', '32', '--line-rate', '20', '--size', '10e-6',
         '--set', 'scan.lead_in=0.1']


def _params(tmp_path, lockstep, timeout):
    sections = load_parameter_file(str(REPO / 'config' / 'scan.yaml'))
    for axis in ('x', 'y'):
        sections[f'/{axis}/stage_sim'].update({'watchdog.lockstep': lockstep,
                                               'watchdog.timeout': timeout})
    path = tmp_path / 'scan.yaml'
    path.write_text(''.join(format_parameter_file(n, v) for n, v in sections.items()))
    return path


def _scanner(run):
    for pid in run.nodes:
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as fh:
                if any(a.endswith(b'/scanner') for a in fh.read().split(b'\0')[:2]):
                    return pid
        except OSError:
            continue
    raise AssertionError(f'no scanner among {run.nodes}:\n{run.output}')


def _scan_paused(tmp_path, params, pause):
    """Run the scan, SIGSTOP the scanner for ``pause`` s after its first line; return it."""
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    run = Script('launch_scan.sh', '--bag', str(bag), '--output', str(out), '--params',
                 str(params), '--controller', 'pi', *SHORT)
    run.wait_for('scanning')
    scanner = _scanner(run)
    # The stages' first progress line (5% of their steps): the scan runs.
    logs = Path(re.search(r'logs in (\S+)', run.output).group(1))
    deadline = time.monotonic() + 120
    while not any('progress: ' in (logs / f'stage_{axis}.log').read_text(errors='replace')
                  for axis in 'xy'):
        assert time.monotonic() < deadline, f'the scan did not start:\n{run.output}'
        time.sleep(0.2)      # polling the stages' logs: the script offers no other signal
    os.kill(scanner, signal.SIGSTOP)
    time.sleep(pause)        # the pause under test: a wall-clock interval, not a sync
    os.kill(scanner, signal.SIGCONT)
    status = run.finish(timeout=300)
    assert run.orphans() == [] and 'Traceback' not in run.output, run.output
    metrics = json.loads((out / 'metrics.json').read_text())
    report = (out / 'report.md').read_text()
    return status, run.output, metrics, report, read_gwy(str(out / 'scan.gwy'))


def _equal(ours, theirs):
    return all(np.array_equal(a.values, b.values) for a, b in zip(ours, theirs))


def test_a_stall_past_the_timeout_is_held_counted_and_leaves_the_run_bit_equal(tmp_path):
    params = _params(tmp_path, 'hold', 1.0)
    status, output, metrics, report, image = _scan_paused(tmp_path, params, 3.0)
    assert status == 0, output
    assert _equal(image, offline(tmp_path, '--params', str(params), '--controller', 'pi',
                                 *SHORT))
    assert metrics['touched'] is False
    stalls = [i for i in metrics['interventions'] if 'stall(s)' in i]
    assert stalls and all('held' in i for i in stalls), metrics['interventions']
    # The axes step independently: one may have ended its raster before the pause.
    held = re.findall(r'afm-scan: WARNING: /[xy]/stage_sim: \d+ stall\(s\), ([\d.]+) s in '
                      'all, held', output)
    assert held and max(map(float, held)) >= 3.0 - 1.0, output   # the pause, less the timeout
    assert 'stall(s)' in report and 'TOUCHED' not in output + report


def test_a_watchdog_that_stepped_the_run_marks_it_touched_everywhere(tmp_path):
    params = _params(tmp_path, 'ramp', 1.0)
    status, output, metrics, report, image = _scan_paused(tmp_path, params, 3.0)
    assert status == 3, output
    assert metrics['touched'] is True
    assert any('the watchdog stepped' in i for i in metrics['interventions'])
    # The axes step independently: either may be the one whose watchdog stepped (an axis
    # that ended its raster before the pause is never touched).
    touched = re.findall(r'afm-scan: WARNING: TOUCHED: (/[xy])/stage_sim: the watchdog '
                         r'stepped', output)
    assert touched, output
    assert 'TOUCHED' in report and 'not the run the offline engine makes' in report
    assert not _equal(image, offline(tmp_path, '--params', str(params), '--controller', 'pi',
                                     *SHORT))
    # The bag holds the record too: the touched stages' last counters say so, the others not.
    for axis in ('/x', '/y'):
        steps = int(read_run(tmp_path / 'bag', namespace=axis).counters['stage_sim']
                    ['watchdog_steps'])
        assert (steps >= 1) == (axis in touched), (axis, steps, output)


def test_a_stall_shorter_than_the_watchdog_leaves_the_run_bit_equal(tmp_path):
    params = _params(tmp_path, 'ramp', 5.0)
    status, output, metrics, report, image = _scan_paused(tmp_path, params, 0.5)
    assert status == 0, output
    assert metrics['touched'] is False and not any('stall' in i or 'watchdog' in i
                                                   for i in metrics['interventions'])
    assert _equal(image, offline(tmp_path, '--params', str(params), '--controller', 'pi',
                                 *SHORT))
