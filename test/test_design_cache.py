"""The design cache: a controller designed before starts without python-control, unchanged."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afm_controllers.design_cache import cache_folder
from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.schema import make_controller

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = str(ROOT / 'config' / 'closed_loop.yaml')

_START = '''
import json, sys
import numpy as np
from afm_controllers.loop.engine import load_closed_loop
from afm_controllers.schema import make_controller
values = dict(load_closed_loop(sys.argv[1])['controller'], control_period=1e-4,
              **json.loads(sys.argv[2]))
ctl, report = make_controller(values, cache=True)
errors = np.random.default_rng(0).normal(0.0, 1e-6, 200)
print(json.dumps(dict(control='control' in sys.modules, report=report,
                      steps=[ctl.step(float(e)) for e in errors],
                      interval=[float(v) for v in ctl.margins.gain_interval]
                      if ctl.margins else None)))
'''


def _start(cache, **changes):
    """Make the shipped controller (with ``changes``) in a fresh process, as a node starts."""
    env = dict(os.environ, AFM_STAGE_CACHE=str(cache))
    out = subprocess.run([sys.executable, '-c', _START, SHIPPED, json.dumps(changes)],
                         capture_output=True, text=True, env=env, check=True, timeout=120)
    return json.loads(out.stdout)


@pytest.mark.parametrize('kind', ['hinf', 'pi'])
def test_a_second_start_designs_nothing_and_needs_no_python_control(tmp_path, kind):
    first = _start(tmp_path, **{'controller.type': kind})
    second = _start(tmp_path, **{'controller.type': kind})
    assert first['control'] and not second['control']
    assert 'design from the cache' not in first['report']
    assert second['report'].startswith(first['report'])
    assert 'design from the cache' in second['report']
    # The same controller: its steps bit for bit, its margins exactly.
    assert second['steps'] == first['steps'] and second['interval'] == first['interval']


def test_a_changed_parameter_or_delay_is_a_new_design(tmp_path, monkeypatch):
    monkeypatch.setenv('AFM_STAGE_CACHE', str(tmp_path))
    values = dict(load_closed_loop(SHIPPED)['controller'], control_period=1e-4,
                  **{'controller.type': 'pi'})
    make_controller(values, cache=True)
    _, report = make_controller(dict(values, **{'controller.Kc': 200.0}), cache=True)
    assert 'design from the cache' not in report and 'Kc = 200' in report
    _, report = make_controller(values, cache=True, stage_mode='realtime')
    assert 'design from the cache' not in report and 'loop delay 1 period' in report
    assert len(list(cache_folder().glob('*.npz'))) == 3
    _, report = make_controller(dict(values, **{'controller.Kc': 200.0}), cache=True)
    assert 'design from the cache' in report


def test_an_unreadable_entry_is_designed_again_and_replaced(tmp_path, monkeypatch):
    monkeypatch.setenv('AFM_STAGE_CACHE', str(tmp_path))
    values = {'controller.type': 'pi', 'control_period': 1e-4}
    make_controller(values, cache=True)
    (entry,) = cache_folder().glob('*.npz')
    entry.write_bytes(entry.read_bytes()[:100])         # a write cut short
    ctl, report = make_controller(values, cache=True)
    assert 'design from the cache' not in report and ctl.margins is not None
    ctl, report = make_controller(values, cache=True)
    assert 'design from the cache' in report
    assert not list(cache_folder().glob('*.tmp'))      # no half-written file left


def test_the_cache_off_or_unwritable_still_designs(tmp_path, monkeypatch):
    monkeypatch.setenv('AFM_STAGE_CACHE', 'off')
    assert cache_folder() is None
    ctl, report = make_controller({'controller.type': 'pi', 'control_period': 1e-4},
                                  cache=True)
    assert ctl.margins is not None and 'design from the cache' not in report
    blocked = tmp_path / 'a_file'          # no folder can be made under it, even by root
    blocked.write_text('')
    monkeypatch.setenv('AFM_STAGE_CACHE', str(blocked))
    ctl, _ = make_controller({'controller.type': 'pi', 'control_period': 1e-4}, cache=True)
    assert np.isfinite(ctl.step(1e-6))
