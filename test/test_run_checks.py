"""``afm-sim`` and ``afm-scan`` say when a run cannot mean what they print.

Each case changes the shipped closed loop in one way and runs ``afm-sim``: a reference above
the Nyquist frequency or beyond the stage's travel is refused (exit 2, one line, no run);
a loop pinned at its limits or a reference far above the loop's bandwidth runs with a
``WARNING`` that the run itself bears out; the shipped loop runs without one.
"""

from pathlib import Path

import numpy as np
import pytest

from afm_controllers.cli import sim as sim_cli
from afm_controllers.loop.engine import build_loop
from afm_controllers.loop.run_checks import stage_travel
from afm_msgs_py.parameters import format_parameter_file
from afm_stage_sim.io.parameter_file import load_parameter_file
from afm_stage_sim.io.samples import read_columns

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / 'config' / 'closed_loop.yaml'


def _variant(tmp_path, changes):
    """Write the shipped closed loop with ``{node: {name: value}}`` changed; return its path."""
    sections = {k.lstrip('/'): v for k, v in load_parameter_file(str(SHIPPED)).items()}
    for node, values in changes.items():
        sections[node].update(values)
    path = tmp_path / 'loop.yaml'
    path.write_text(''.join(format_parameter_file(n, v) for n, v in sections.items()))
    return path


def _sim(path, tmp_path, capsys, duration=1.0, after=0.5):
    out = tmp_path / 'run.csv'
    status = sim_cli.main(['--params', str(path), '--controller', 'pi', '--duration',
                           str(duration), '--after', str(after), '--output', str(out),
                           '--quiet'])
    printed = capsys.readouterr()
    return status, printed, (read_columns(str(out), ('t', 'r', 'u_true', 'command', 'field'))
                             if out.exists() else None)


def _sine(frequency, amplitude=5e-6, offset=15e-6, **controller):
    return {'reference': {'reference.kind': 'sine', 'reference.offset': offset,
                          'reference.amplitude': amplitude, 'reference.frequency': frequency},
            'controller': controller}


@pytest.mark.parametrize('frequency', [5000.0, 1e5, 123456.0])
def test_a_reference_above_the_nyquist_frequency_is_refused_before_the_run(
        tmp_path, capsys, frequency):
    path = _variant(tmp_path, _sine(frequency))
    status, printed, run = _sim(path, tmp_path, capsys)
    assert status == 2 and run is None
    assert printed.err.count('\n') == 1
    assert f'reference.frequency = {frequency:g} Hz is above the loop\'s Nyquist frequency, ' \
        '5000 Hz' in printed.err
    # What it says it aliases to is what sampling at 10 kHz makes of it.
    alias = abs(frequency - 1e4 * round(frequency / 1e4))
    assert f'it is a {alias:g} Hz signal' in printed.err


@pytest.mark.parametrize('offset, amplitude', [(30e-6, 30e-6), (-45e-6, 1e-6), (15e-6, 40e-6)])
def test_a_reference_beyond_the_stages_travel_is_refused(tmp_path, capsys, offset, amplitude):
    path = _variant(tmp_path, _sine(1.0, amplitude, offset))
    sections = {k.lstrip('/'): v for k, v in load_parameter_file(str(path)).items()}
    parts = build_loop(sections, controller='pi')
    low, high = stage_travel(parts.stage, parts.controller_params)
    assert offset - amplitude < low or offset + amplitude > high     # the case is beyond it
    status, printed, run = _sim(path, tmp_path, capsys)
    assert status == 2 and run is None and printed.err.count('\n') == 1
    assert 'beyond the stage\'s travel' in printed.err
    assert f'{low * 1e6:.3f} to {high * 1e6:.3f} um' in printed.err


def test_a_loop_pinned_at_its_limits_is_warned_and_the_run_bears_it_out(tmp_path, capsys):
    path = _variant(tmp_path, _sine(5.0, **{'controller.Kc': 1e12}))
    status, printed, run = _sim(path, tmp_path, capsys)
    assert status == 0
    warnings = [line for line in printed.err.splitlines() if 'WARNING' in line]
    assert any('the loop sat at its limits' in w for w in warnings), printed.err
    share = int(next(w for w in warnings if 'sat at' in w).split('% of the run')[0]
                .rsplit(' ', 1)[1])
    keep = run['t'] >= 0.5
    limits = (np.min(run['command']), np.max(run['command']))
    pinned = np.mean(np.isclose(run['command'][keep], limits[0], rtol=0, atol=1e-9)
                     | np.isclose(run['command'][keep], limits[1], rtol=0, atol=1e-9))
    assert share > 50 and abs(share - 100 * pinned) <= 1.0


def test_a_reference_far_above_the_bandwidth_is_warned_untracked(tmp_path, capsys):
    path = _variant(tmp_path, _sine(2000.0, amplitude=1e-6))
    status, printed, run = _sim(path, tmp_path, capsys, duration=0.2, after=0.1)
    assert status == 0
    assert 'WARNING: the reference is not tracked' in printed.err, printed.err
    keep = run['t'] >= 0.1
    error = run['r'][keep] - run['u_true'][keep]
    variation = np.std(run['r'][keep])
    assert np.sqrt(np.mean(error ** 2)) >= 0.7 * variation


@pytest.mark.parametrize('changes', [{}, _sine(10.0)], ids=['shipped', '10 Hz sine'])
def test_a_loop_that_tracks_runs_without_a_warning(tmp_path, capsys, changes):
    path = _variant(tmp_path, changes)
    status, printed, run = _sim(path, tmp_path, capsys, duration=3.0, after=2.0)
    assert status == 0 and 'WARNING' not in printed.err, printed.err


SCAN_ARGS = ['--controller', 'pi', '--lines', '4', '--pixels', '32', '--line-rate', '20',
             '--size', '10e-6', '--set', 'scan.lead_in=0.2', '--quiet', '--workers', '1']


@pytest.mark.parametrize('kc, warned', [(1e12, True), (None, False)], ids=['Kc 1e12', 'shipped'])
def test_afm_scan_warns_of_an_axis_pinned_at_its_limits_as_the_run_counts_it(
        tmp_path, capsys, kc, warned):
    import json
    from afm_controllers.cli import scan as scan_cli
    sections = load_parameter_file(str(ROOT / 'config' / 'scan.yaml'))
    if kc is not None:
        sections['/x/controller']['controller.Kc'] = kc
    path = tmp_path / 'scan.yaml'
    path.write_text(''.join(format_parameter_file(n, v) for n, v in sections.items()))
    status = scan_cli.main(['--params', str(path), *SCAN_ARGS, '--output', str(tmp_path / 'o')])
    err = capsys.readouterr().err
    assert status == 0, err
    metrics = json.loads((tmp_path / 'o' / 'metrics.json').read_text())
    share = metrics['x_saturated_steps'] / metrics['steps']
    assert (share > 0.5) == warned and ('WARNING: the x loop sat at its limits' in err) == warned
    assert ('the x loop sat at its limits' in ' '.join(metrics['warnings'])) == warned
    assert 'the y loop' not in err
