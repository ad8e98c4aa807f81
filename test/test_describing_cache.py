"""The describing table: shared by every design on one stage and filter, computed once."""

import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest

from afm_controllers.design import describing_cache
from afm_controllers.design.describing import (describe_loop, describing_table,
                                               hysteresis_through_filter)
from afm_controllers.errors import DesignError
from afm_controllers.filters.inverse_filter import InverseFilter
from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters

DT = 1e-4
RANGE = (-0.37, 0.37)


def _model(thermal=True, c=0.239):
    return HysteresisModel.lognormal_normal(
        eta=1.03e7, Ec_bar=7.58e5, c=c, b=2.98e10, C=1.42e-12, N_i=8, N_j=8,
        thermal=ThermalParameters(beta=0.005, tau=1e-3) if thermal else None)


def _filter(model):
    return InverseFilter('model', model=model, period=DT)


def test_threads_give_each_value_a_single_thread_gives():
    nl = hysteresis_through_filter(_model(), _filter(_model(c=0.3)))
    one = describing_table(nl, command_range=RANGE, dt=DT, biases=3, workers=1)
    two = describing_table(nl, command_range=RANGE, dt=DT, biases=3, workers=2)
    assert np.array_equal(one.values, two.values)


def test_a_verdict_from_the_table_is_the_verdict_from_the_nonlinearity():
    nl = hysteresis_through_filter(_model(), None)
    L = control.ss([], [], [], [[0.5]], DT)
    flat = dict(command_range=RANGE, plant_response=lambda f: np.ones_like(f), biases=3)
    direct = describe_loop(L, nl, **flat)
    table = describing_table(nl, command_range=RANGE, dt=DT, biases=3)
    assert describe_loop(L, table=table, **flat) == direct
    with pytest.raises(DesignError, match=r'made for period 0.0001 s .* not 0.001 s'):
        describe_loop(control.ss([], [], [], [[0.5]], 1e-3), table=table, **flat)


def test_the_key_follows_the_stage_the_filter_and_the_loop(monkeypatch):
    truth, filt = _model(), _filter(_model(c=0.3))
    key = describing_cache.table_key(truth, filt, RANGE, DT)
    assert describing_cache.table_key(_model(), _filter(_model(c=0.3)), RANGE, DT) == key
    for other in [(_model(c=0.25), filt, RANGE, DT), (truth, _filter(_model()), RANGE, DT),
                  (truth, None, RANGE, DT), (truth, filt, (-0.3, 0.3), DT),
                  (truth, filt, RANGE, 2 * DT), (_model(thermal=False), filt, RANGE, DT)]:
        assert describing_cache.table_key(*other) != key


LOAD = '''
import sys, numpy as np
from test_describing_cache import _model, _filter, RANGE, DT
from afm_controllers.design import describing_cache
t = describing_cache.cached_table(_model(), _filter(_model(c=0.3)), RANGE, DT)
np.save(sys.argv[1], t.values)
'''


def test_a_table_computed_once_is_read_back_by_the_next_process(tmp_path):
    cache = tmp_path / 'cache'
    env = {'AFM_STAGE_CACHE': str(cache), 'PYTHONPATH': str(Path(__file__).parent)}
    for run in ('first', 'second'):
        subprocess.run([sys.executable, '-c', LOAD, str(tmp_path / run)], check=True,
                       env=dict(__import__('os').environ, **env), timeout=300)
    files = list((cache / 'describing').glob('*.npz'))
    assert len(files) == 1
    assert np.array_equal(np.load(tmp_path / 'first.npy'), np.load(tmp_path / 'second.npy'))
    # A damaged entry is computed again and replaced, not trusted.
    files[0].write_bytes(b'not a table')
    subprocess.run([sys.executable, '-c', LOAD, str(tmp_path / 'third')], check=True,
                   env=dict(__import__('os').environ, **env), timeout=300)
    assert np.array_equal(np.load(tmp_path / 'first.npy'), np.load(tmp_path / 'third.npy'))
    assert files[0].read_bytes()[:2] == b'PK'          # replaced by a whole .npz again


def test_with_the_cache_off_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.setenv('AFM_STAGE_CACHE', 'off')
    monkeypatch.setattr(describing_cache, '_MEMORY', {})
    table = describing_cache.cached_table(_model(), None, RANGE, DT)
    assert table.values.shape == (7, 16, 10)
    assert describing_cache.table_folder() is None
