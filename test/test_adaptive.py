"""The adaptive model inverse (the thesis's Chapter 8 future work) on a drifting stage."""

import numpy as np
import pytest

from afm_controllers.loop import adaptive
from afm_controllers.cli import adaptive as adaptive_cli
from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
from afm_stage_sim.plant.schema import stage_from_parameters
from test_chapter7 import small_params


@pytest.mark.slow
def test_the_adaptive_inverse_keeps_the_accuracy_the_fixed_one_loses_to_drift(tmp_path):
    params = select_node(load_parameter_file(str(small_params(tmp_path))), 'stage_sim')
    params['drift.heating'] = 1e-5             # ten times the default: drift within a few runs
    result = adaptive.run_adaptive(lambda: stage_from_parameters(params), runs=5, N=32)
    assert result.temperature[-1] > result.temperature[0] > 0.0       # the stack heats
    assert result.fixed[-1] > result.fixed[0]                          # the fixed one degrades
    assert result.adaptive[-1] < 0.6 * result.fixed[-1]                # the adaptive one recovers
    assert len(result.update_seconds) == 5 and max(result.update_seconds) < 30.0


def test_an_update_that_fails_or_fits_worse_keeps_the_running_model():
    params = select_node(load_parameter_file('config/chapter7.yaml'), 'stage_sim')
    model = stage_from_parameters(params).model
    inverse = adaptive.AdaptiveInverse(model, gain=1e-4, E_max=3e6, N=16)
    before = inverse.filter
    inverse.follow(np.zeros(5))
    inverse.start_update()                      # nothing observed: the fit cannot run
    inverse.wait()
    inverse.follow(np.zeros(5))                 # the swap point: the failure is kept out
    assert inverse.filter is before and inverse.model is model
    assert inverse.refusals and inverse.refusals[0].startswith('update failed: ')
    inverse.close()


def test_afm_adaptive_refuses_bad_arguments_with_one_line(tmp_path, capsys):
    assert adaptive_cli.main(['--params', str(tmp_path / 'none.yaml'), '--output',
                              str(tmp_path / 'o')]) == 2
    assert capsys.readouterr().err.startswith('afm-adaptive: error: ')
    with pytest.raises(SystemExit) as exit_info:
        adaptive_cli.main(['--params', 'x', '--output', 'y', '--runs', '0'])
    assert exit_info.value.code == 2
    assert '--runs must be >= 1' in capsys.readouterr().err
