"""The closed loop of Figure 6.1 on the cylindrical shell, from the shipped configuration."""

import re

import pytest

from afm_controllers.cli.sim import main as afm_sim
from afm_controllers.schema import make_controller
from afm_stage_sim.plant.schema import stage_from_parameters

CONFIG = 'config/closed_loop_shell.yaml'


@pytest.mark.parametrize('kind', ['hinf', 'pi'])
def test_the_shipped_shell_loop_tracks_the_reference_within_0_2_um(kind, tmp_path, capsys):
    assert afm_sim(['--params', CONFIG, '--controller', kind, '--duration', '6', '--after',
                    '3', '--output', str(tmp_path / 'run.csv'), '--quiet']) == 0
    out = capsys.readouterr().out
    worst = float(re.search(r'max ([0-9.]+) um', out).group(1))
    assert worst < 0.2
    # Designed for the shell (its one-mode plant), with margins that cover the hysteresis.
    assert "design plant (the stage's shell, 8 splines, 4139 Hz)" in out
    assert 'stable with frozen gains over the hysteresis gain span' in out
    assert 'phase margin' in out


def test_plant_source_stage_needs_the_stage_and_takes_its_plant():
    stage = stage_from_parameters({'actuator': 'shell', 'hysteresis.N_i': 8,
                                   'hysteresis.N_j': 8})
    params = {'controller.type': 'pi', 'plant.source': 'stage'}
    with pytest.raises(ValueError, match='plant.source is stage, but no stage actuator'):
        make_controller(params)
    ctl, report = make_controller(params, actuator=stage.actuator)
    m, c, k, gamma_r = stage.actuator.design_plant()
    assert f'k = {k:.4g} N/m' in report
    rod_ctl, rod_report = make_controller({'controller.type': 'pi'})
    assert 'design plant (plant.*): m = 0.0505 kg' in rod_report
    # The sampled-loop margins are those of the shell's plant, not the rod's.
    assert ctl.margins.gain_interval != rod_ctl.margins.gain_interval


def test_a_shell_run_is_recorded_and_compared_with_a_rod_run(tmp_path, capsys):
    from afm_controllers.cli.compare import main as compare
    from afm_msgs_py.bag.reader import BagReader
    bag = tmp_path / 'shell_pi'
    assert afm_sim(['--params', CONFIG, '--controller', 'pi', '--duration', '0.4', '--after',
                    '0.2', '--bag', str(bag), '--quiet']) == 0
    assert "actuator: 'shell'" in BagReader(bag).parameters()['/stage_sim']
    out = tmp_path / 'cmp'
    assert compare([str(bag), 'bags/pi_model_crcs', '--after', '0.2', '--output', str(out)]) == 0
    table = capsys.readouterr().out
    assert 'shell_pi' in table and 'pi_model_crcs' in table
    assert (out / 'report.md').is_file() and (out / 'tracking.png').is_file()
