"""afm-identify-stage: an inverse-filter model identified from recorded open-loop runs."""

from pathlib import Path

import pytest

from afm_controllers.cli import identify_stage
from afm_controllers.schema import make_filter
from afm_stage_sim.hysteresis.schema import model_from_parameters
from afm_stage_sim.io.parameter_file import load_parameter_file, select_node

ROOT = Path(__file__).resolve().parents[1]


def small_truth(tmp_path):
    """config/closed_loop.yaml with a coarser truth (N = 16) for test time."""
    text = (ROOT / 'config' / 'closed_loop.yaml').read_text()
    path = tmp_path / 'closed_loop.yaml'
    path.write_text(text.replace('N_i: 80', 'N_i: 16').replace('N_j: 80', 'N_j: 16'))
    return path


@pytest.mark.slow
def test_identifies_a_thermal_filter_model_from_bags_an_independent_reader_sees(tmp_path,
                                                                                capsys):
    from rosbags.highlevel import AnyReader
    out, bags = tmp_path / 'filter.yaml', tmp_path / 'bags'
    argv = ['--params', str(small_truth(tmp_path)), '--output', str(out), '--N', '8',
            '--bags', str(bags)]
    assert identify_stage.main(argv) == 0
    for frequency in ('0.279', '2.79', '27.9'):
        with AnyReader([bags / f'identification_{frequency}Hz']) as reader:
            assert reader.message_count > 1000
    text = out.read_text()
    assert text.startswith('# identified by afm-identify-stage') and 'converged' in text
    model = model_from_parameters(select_node(load_parameter_file(str(out)), 'inverse_filter'))
    assert model.thermal is not None and model.shape == (8, 8) and model.density == 'general'
    # The file is what filter.model_params reads: a rate-dependent model-inverse filter.
    filt = make_filter({'filter.type': 'model', 'filter.model_params': str(out)})
    assert filt.rate_dependent and 0.0 < filt.step(0.005) < 3e6 and filt.clamp_count == 0
    assert 'residual (4.1) R = ' in capsys.readouterr().out
    assert identify_stage.main(argv + ['--force']) == 2       # the bag folder exists now
    assert 'bag folder' in capsys.readouterr().err


@pytest.mark.parametrize('make, extra, match', [
    (lambda tmp: None, ['--params', 'missing.yaml'], 'missing.yaml'),
    (lambda tmp: (tmp / 'filter.yaml').write_text('x'), [], 'refusing to overwrite'),
    (lambda tmp: (tmp / 'bags').mkdir(), ['--bags', 'BAGS'], 'bag folder'),
    (lambda tmp: None, ['--minor-loop', '1e5', '2e6', '--rate-independent'],
     '--rate-independent fits the slowest run alone: give one'),
    (lambda tmp: None, ['--minor-loop', '2e6', '1e5'], '--minor-loop needs 0 <= LOW < HIGH'),
])
def test_refuses_bad_input_with_one_line_and_writes_nothing(tmp_path, capsys, make, extra,
                                                            match):
    make(tmp_path)
    argv = ['--params', str(small_truth(tmp_path)), '--output', str(tmp_path / 'filter.yaml')]
    argv += [str(tmp_path / 'bags') if a == 'BAGS' else a for a in extra]
    assert identify_stage.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith('afm-identify-stage: error: ') and match in err
    assert err.count('\n') == 1
