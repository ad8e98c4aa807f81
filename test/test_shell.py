"""Cylindrical shell of Sections 2.5.2 and 3.5: convergence, physics, stepping, parameters."""

import json
import math

import numpy as np
import pytest
from scipy import linalg
from scipy.optimize import brentq

from afm_stage_sim.cli.modes import main as modes_main
from afm_stage_sim.errors import ModelError, ParameterFileError
from afm_stage_sim.plant.rod import Rod, RodParameters
from afm_stage_sim.plant.schema import stage_from_parameters
from afm_stage_sim.plant.shell import (Shell, ShellParameters, shell_frequencies,
                                       shell_matrices, static_tip_displacement)

P0 = 0.37
DEFAULT_SPLINES = 8


def first_axial(p, splines):
    return shell_frequencies(p, splines, (0,), 1)[0][1]


def test_spline_refinement_converges_monotonically():
    p = ShellParameters()
    # Doubling the intervals nests the spline spaces, so the Rayleigh-Ritz
    # frequency can only fall.
    f = [first_axial(p, n) for n in (2, 4, 8, 16, 32, 64)]
    assert np.all(np.diff(f) < 0)
    assert abs(f[-1] - first_axial(p, DEFAULT_SPLINES)) < 5e-3 * f[-1]
    assert abs(first_axial(p, 2 * DEFAULT_SPLINES) - first_axial(p, DEFAULT_SPLINES)) < \
        5e-3 * f[-1]


def membrane_axisymmetric(p, wavenumber):
    """Lower branch of the membrane shell's axisymmetric dispersion relation, Hz.

    ``(c^2 k^2 - w^2)(c^2/R^2 - w^2) = nu^2 c^4 k^2 / R^2`` with
    ``c^2 = Y / (rho (1 - nu^2))``.
    """
    c2 = p.youngs_modulus / (p.density * (1 - p.poisson_ratio ** 2))
    a, b = c2 * wavenumber ** 2, c2 / p.radius ** 2
    # w^4 - (a + b) w^2 + a b (1 - nu^2) = 0
    disc = math.sqrt((a + b) ** 2 - 4 * a * b * (1 - p.poisson_ratio ** 2))
    return math.sqrt(0.5 * (a + b - disc)) / (2 * math.pi)


def test_axisymmetric_frequencies_follow_the_membrane_dispersion_relation():
    # No tip mass: the fixed-free axial modes have k_j l = (2j - 1) pi / 2.
    p = ShellParameters(tip_mass=0.0)
    found = shell_frequencies(p, 64, (0,), 4)
    for j, (n, f) in enumerate(found, 1):
        expected = membrane_axisymmetric(p, (2 * j - 1) * math.pi / (2 * p.length))
        assert n == 0
        assert f == pytest.approx(expected, rel=1e-2)
    # The fourth mode is at 0.74 of the ring frequency: the curvature's coupling
    # has made it 6% lower than a rod's, so the comparison above discriminates.
    rod = 7 * math.sqrt(p.youngs_modulus / p.density) / (4 * p.length)
    assert found[3][1] < 0.95 * rod


def test_far_below_the_ring_frequency_the_shell_is_a_rod_of_area_2_pi_r_h():
    p = ShellParameters()
    assert first_axial(p, 64) < 0.05 * p.ring_frequency
    area = p.area
    ratio = p.density * area * p.length / p.tip_mass
    bl = brentq(lambda x: x * np.tan(x) - ratio, 1e-6, np.pi / 2 - 1e-9)
    rod = bl * math.sqrt(p.youngs_modulus / p.density) / (2 * math.pi * p.length)
    assert first_axial(p, DEFAULT_SPLINES) == pytest.approx(rod, rel=1e-2)
    # The same rod in the rod model gives the same frequency too.
    r = Rod(RodParameters(youngs_modulus=p.youngs_modulus, density=p.density, area=area,
                          length=p.length, tip_mass=p.tip_mass, kelvin_voigt_damping=0.0,
                          tip_damping=0.0), 1e-5, 1, model='complete', elements=64)
    assert first_axial(p, DEFAULT_SPLINES) == pytest.approx(r.first_resonance(), rel=1e-2)


@pytest.mark.parametrize('changes', [{}, {'radius': 6e-3, 'thickness': 2.5e-4},
                                     {'poisson_ratio': 0.0}, {'length': 0.02}])
def test_static_tip_displacement_matches_the_closed_form(changes):
    p = ShellParameters(**changes)
    shell = Shell(p, 1e-4, 10, splines=DEFAULT_SPLINES)
    assert shell.static_gain == pytest.approx(static_tip_displacement(p), rel=1e-3)
    for _ in range(4000):           # and the stepped shell settles there
        u = shell.step(P0)
    assert u == pytest.approx(P0 * shell.static_gain, rel=1e-6)


def test_default_travel_covers_the_closed_loop_reference():
    assert 0.37 * Shell(ShellParameters(), 1e-4).static_gain > 30e-6


def modal_step_response(p, splines, t, P):
    """Tip displacement after a polarization step, by modal superposition (exact in time)."""
    m = shell_matrices(p, splines, 0)
    omega2, phi = linalg.eigh(m.stiffness, m.mass)         # phi^T Q phi = I
    omega = np.sqrt(omega2)
    alpha = p.kelvin_voigt_damping / p.youngs_modulus          # C = alpha K: modes decouple
    zeta = 0.5 * alpha * omega
    force = phi.T @ m.force * P
    u = np.zeros_like(t)
    for w, z, f, tip in zip(omega, zeta, force, phi.T @ m.tip):
        static = f / w ** 2
        if z < 1:
            wd = w * math.sqrt(1 - z * z)
            ring = np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)
            q = static * (1 - np.exp(-z * w * t) * ring)
        else:                                                  # overdamped
            s1, s2 = -w * (z - math.sqrt(z * z - 1)), -w * (z + math.sqrt(z * z - 1))
            q = static * (1 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2))
        u += tip * q
    return u


@pytest.mark.parametrize('integrator, order', [('trapezoid', 2), ('backward_euler', 1)])
def test_time_response_converges_to_the_modal_solution(integrator, order):
    p = ShellParameters()
    period = 1e-4
    t = np.arange(1, 51) * period
    exact = modal_step_response(p, DEFAULT_SPLINES, t, P0)
    assert np.max(exact) > 1.05 * P0 * static_tip_displacement(p)   # it rings: a real test
    errors = []
    for substeps in (80, 160, 320):
        shell = Shell(p, period, substeps, splines=DEFAULT_SPLINES, integrator=integrator)
        stepped = np.array([shell.step(P0) for _ in t])
        errors.append(np.max(np.abs(stepped - exact)) / (P0 * shell.static_gain))
    # Each halving of the sub-step divides the error by 2^order (within 20%).
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 0.8 * 2 ** order)
    assert errors[-1] < (1e-4 if order == 2 else 5e-2)


def test_design_plant_keeps_the_static_gain_and_the_first_mode():
    shell = Shell(ShellParameters(), 1e-4)
    m, c, k, gamma_r = shell.design_plant()
    assert gamma_r / k == pytest.approx(shell.static_gain, rel=1e-12)
    assert math.sqrt(k / m) / (2 * math.pi) == pytest.approx(
        shell.natural_frequencies(1)[0], rel=1e-3)
    assert 0.03 < c / (2 * math.sqrt(k * m)) < 0.08          # the stated damping ratio
    rod = Rod(RodParameters(), 1e-4)
    assert rod.design_plant() == RodParameters().lumped       # unchanged for the rod


def test_higher_fourier_modes_are_not_driven_by_a_uniform_polarization():
    for n in (1, 2, 5):
        m = shell_matrices(ShellParameters(), DEFAULT_SPLINES, n)
        assert not np.any(m.force)
        assert m.mass.shape[0] == 3 * DEFAULT_SPLINES + 5      # U, V, W


@pytest.mark.parametrize('changes, match', [
    ({'thickness': 4e-3}, 'shell.thickness .* must be below shell.radius'),
    ({'poisson_ratio': 0.5}, 'shell.poisson_ratio must be below 0.5'),
    ({'radius': -1.0}, 'shell.radius'),
    ({'tip_mass': float('nan')}, 'shell.tip_mass must be a finite number'),
])
def test_bad_shell_parameters_are_refused(changes, match):
    with pytest.raises(ModelError, match=match):
        ShellParameters(**changes)


@pytest.mark.parametrize('params, match', [
    ({'actuator': 'beam'}, "actuator"),
    ({'actuator': 'rod', 'shell.radius': 4e-3}, 'shell.radius set, but actuator is rod'),
    ({'actuator': 'shell', 'rod.tip_mass': 0.1}, 'rod.tip_mass set, but actuator is shell'),
    ({'actuator': 'shell', 'shell.splines': 0}, 'shell.splines'),
    ({'actuator': 'shell', 'shell.fourier_modes': [0, -1]}, 'shell.fourier_modes'),
    ({'actuator': 'shell', 'shell.integrator': 'rk4'}, 'shell.integrator'),
])
def test_stage_parameters_refuse_bad_or_ineffective_actuator_settings(params, match):
    with pytest.raises((ParameterFileError, ModelError), match=match):
        stage_from_parameters(dict(params, **{'hysteresis.N_i': 8, 'hysteresis.N_j': 8}))


def test_stage_on_the_shell_steps_block_and_single_alike():
    params = {'actuator': 'shell', 'hysteresis.N_i': 16, 'hysteresis.N_j': 16,
              'sensor.noise_rms': 1e-8}
    one, block = stage_from_parameters(params), stage_from_parameters(params)
    assert one.actuator.kind == 'shell'
    E = 2.5e6 * np.sin(np.linspace(0, 6 * np.pi, 600))
    singles = [one.advance(e) for e in E]
    assert block.advance_block(E) == singles
    travel = np.ptp([s.displacement for s in singles])
    assert 60e-6 < travel < 90e-6             # +-40 um at +-0.37 C/m^2


def write_section(tmp_path, text):
    path = tmp_path / 'stage.yaml'
    path.write_text(text)
    return str(path)


def test_afm_modes_prints_both_actuators(tmp_path, capsys):
    shell = write_section(tmp_path, 'stage_sim:\n  ros__parameters:\n    actuator: shell\n'
                          '    shell:\n      fourier_modes: [0, 2]\n')
    assert modes_main(['--params', shell, '--count', '4', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['actuator'] == 'shell'
    assert len(report['frequencies_hz']) == 4 and report['frequencies_hz'] == \
        sorted(report['frequencies_hz'])
    assert set(report['fourier_modes']) <= {0, 2} and report['fourier_modes'][0] == 0
    assert report['static_gain'] == pytest.approx(
        static_tip_displacement(ShellParameters()), rel=1e-3)
    rod = write_section(tmp_path / '..', 'stage_sim:\n  ros__parameters:\n    rod:\n'
                        '      model: complete\n')
    assert modes_main(['--params', rod, '--count', '3', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['actuator'] == 'rod' and len(report['frequencies_hz']) == 3
    assert report['static_gain'] == pytest.approx(RodParameters().static_gain)
    assert modes_main(['--params', rod]) == 0
    assert 'mode 1:' in capsys.readouterr().out


@pytest.mark.parametrize('text, args, match', [
    ('stage_sim:\n  ros__parameters:\n    actuator: tube\n', [], 'actuator'),
    ('stage_sim:\n  ros__parameters:\n    shell:\n      radius: 1.0e-3\n', [],
     'shell.radius set, but actuator is rod'),
    ('stage_sim:\n  ros__parameters:\n    actuator: shell\n', ['--count', '0'], '--count'),
    ('stage_sim:\n  ros__parameters:\n    actuator: shell\n', ['--node', 'x'], 'no section'),
])
def test_afm_modes_refuses_bad_input_with_one_line(tmp_path, capsys, text, args, match):
    assert modes_main(['--params', write_section(tmp_path, text), *args]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('afm-modes: error:')
    assert pytest.importorskip('re').search(match, err)
