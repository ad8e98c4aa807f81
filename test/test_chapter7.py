"""The thesis's Chapter 7 open-loop inverse experiment on the virtual stage."""

from pathlib import Path

import numpy as np
import pytest

from afm_controllers.loop import open_loop
from afm_controllers.cli import chapter7
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
from afm_stage_sim.plant.schema import stage_from_parameters

ROOT = Path(__file__).resolve().parents[1]


def small_params(tmp_path, **changes):
    """config/chapter7.yaml with a coarser truth (N = 32) for test time."""
    text = (ROOT / 'config' / 'chapter7.yaml').read_text()
    text = text.replace('N_i: 80', 'N_i: 32').replace('N_j: 80', 'N_j: 32')
    for old, new in changes.items():
        text = text.replace(old, new)
    path = tmp_path / 'chapter7.yaml'
    path.write_text(text)
    return path


def test_a_triangle_rises_and_falls_linearly_between_zero_and_its_amplitude():
    tri = open_loop.triangle(2.0, 3.0, 2, 0.01)
    assert tri.size == 100 and tri.min() == 0.0 and tri.max() == pytest.approx(3.0)
    np.testing.assert_allclose(np.abs(np.diff(tri[:25])), 3.0 / 25, rtol=1e-12)


def test_per_run_identification_recovers_a_rate_independent_stage(tmp_path):
    params = select_node(load_parameter_file(str(small_params(tmp_path, **{
        'enabled: true             # runs': 'enabled: false            # runs'}))), 'stage_sim')
    params = {k: v for k, v in params.items() if not k.startswith('hysteresis.thermal')}
    stage = stage_from_parameters(params)
    gain = stage.actuator.static_gain
    runs = [open_loop.drive(stage, open_loop.triangle(f, 3e6, 2, stage.period))
            for f in (2.79, 27.9)]
    fit = open_loop.identify_from_runs([(r['time'], r['field'], r['measurement']) for r in runs],
                                       gain, which=1, N=32)
    assert fit.converged
    # The fit's grid (Ee_max 1.2 MV/m) is not the truth's (1.1 MV/m): ~0.5 um at N = 32.
    assert fit.residual * gain < 0.5e-6


@pytest.mark.slow
def test_afm_chapter7_records_identifies_and_tracks_with_the_model_inverse(tmp_path, capsys):
    from rosbags.highlevel import AnyReader
    out = tmp_path / 'chapter7'
    argv = ['--params', str(small_params(tmp_path)), '--output', str(out), '--N', '32',
            '--thermal-N', '16']
    assert chapter7.main(argv) == 0
    for frequency in ('0.279', '2.79', '27.9'):
        with AnyReader([out / 'bags' / f'identification_{frequency}Hz']) as reader:
            assert reader.message_count > 1000       # an independent reader sees the run
        model = model_from_parameters(select_node(load_parameter_file(
            str(out / f'model_{frequency}Hz.yaml')), 'inverse_filter'))
        assert model.density == 'general' and model.thermal is None
    thermal = model_from_parameters(select_node(load_parameter_file(
        str(out / 'model_thermal.yaml')), 'inverse_filter'))
    assert thermal.thermal is not None and thermal.shape == (16, 16)
    text = (out / 'table.md').read_text()
    assert '40.56, 0.7934, 3.1425' in text                     # the thesis's first column
    rows = [line.split('|') for line in text.splitlines() if line.startswith('| 0.279 |')
            or line.startswith('| 2.79 |')]
    assert len(rows) == 4
    assert all(float(row[5]) < 0.3 for row in rows)            # model beats linear >= 3x there
    rows = [line.split('|') for line in text.splitlines() if line.startswith('| 27.9 |')]
    # One thermal model for all rates beats linear scaling at 27.9 Hz too, where the
    # rate-independent model is not much better than linear (ratio ~0.8).
    assert len(rows) == 2 and all(float(row[8].split()[0]) < 0.3 for row in rows)
    assert 'Repeatability' in text and (out / 'repeatability.png').stat().st_size > 10_000
    assert chapter7.main(argv) == 2                            # no overwrite without --force
    assert 'refusing to overwrite' in capsys.readouterr().err


@pytest.mark.parametrize('params, match', [
    ('missing.yaml', 'missing.yaml'),
])
def test_afm_chapter7_refuses_bad_input_with_one_line(tmp_path, capsys, params, match):
    assert chapter7.main(['--params', str(tmp_path / params), '--output',
                          str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err
    assert err.startswith('afm-chapter7: error: ') and match in err
