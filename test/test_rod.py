"""Rod models of Sections 2.5.1 and 3.4: agreement, convergence, integrators."""

import numpy as np
import pytest

from afm_stage_sim.errors import ModelError
from afm_stage_sim.plant.rod import (Rod, RodParameters, complete_rod_matrices,
                                     lumped_rod_matrices, step_matrices)

P0 = 0.3


def sine_response(rod, frequency, periods=6):
    """Tip displacement amplitude over the last period of a polarization sine."""
    n = int(round(periods / (frequency * rod.period)))
    t = np.arange(n) * rod.period
    u = np.array([rod.step(P0 * np.sin(2 * np.pi * frequency * tk)) for tk in t])
    last = u[-int(round(1 / (frequency * rod.period))):]
    return 0.5 * np.ptp(last)


def test_static_gain_is_gamma_r_over_k_for_both_models():
    p = RodParameters()
    for model in ('lumped', 'complete'):
        rod = Rod(p, 1e-4, 10, model=model, elements=12)
        for _ in range(3000):
            u = rod.step(P0)
        assert u == pytest.approx(P0 * p.static_gain, rel=1e-9)
    assert p.static_gain * 0.37 == pytest.approx(40e-6, rel=0.01)   # ~40 um travel


@pytest.mark.parametrize('frequency', [1.0, 10.0, 100.0])
def test_lumped_and_complete_rod_agree_at_low_frequency(frequency):
    p = RodParameters()
    lumped = sine_response(Rod(p, 1e-4, 10), frequency)
    complete = sine_response(Rod(p, 1e-4, 10, model='complete', elements=16), frequency)
    assert complete == pytest.approx(lumped, rel=1e-3)
    assert lumped == pytest.approx(P0 * p.static_gain, rel=1e-2)


def test_complete_rod_first_resonance_converges_as_elements_grow():
    p = RodParameters(tip_mass=0.005)       # a lighter tip makes the rod's own mass matter
    f = [Rod(p, 1e-5, 1, model='complete', elements=n).first_resonance()
         for n in (1, 2, 4, 8, 16, 32, 64)]
    steps = np.abs(np.diff(f))
    assert np.all(steps[1:] < steps[:-1])                 # monotone convergence
    assert steps[-1] < 1e-4 * f[-1]
    # Fixed-free rod with a tip mass: tan(beta l) * beta l = rho A l / M_l.
    from scipy.optimize import brentq
    ratio = p.density * p.area * p.length / p.tip_mass
    bl = brentq(lambda x: x * np.tan(x) - ratio, 1e-6, np.pi / 2 - 1e-9)
    c = np.sqrt(p.youngs_modulus / p.density)
    assert f[-1] == pytest.approx(bl * c / (2 * np.pi * p.length), rel=1e-3)


def test_lifted_step_equals_explicit_substeps():
    p = RodParameters()
    A, B, out = complete_rod_matrices(p, 6)
    A_s, B_s = step_matrices(A, B, 1e-5)
    y = np.zeros(A.shape[0])
    rod = Rod(p, 1e-4, 10, model='complete', elements=6)
    rng = np.random.default_rng(0)
    for P in rng.uniform(-0.4, 0.4, 200):
        for _ in range(10):
            y = A_s @ y + B_s * P
        u = rod.step(P)
        assert u == pytest.approx(float(out @ y), rel=1e-12, abs=1e-18)


def test_trapezoid_and_backward_euler_converge_to_each_other():
    p = RodParameters()
    trap = sine_response(Rod(p, 1e-4, 10, integrator='trapezoid'), 50.0)
    euler = sine_response(Rod(p, 1e-4, 200, integrator='backward_euler'), 50.0)
    assert euler == pytest.approx(trap, rel=2e-3)


def test_lumped_matrices_match_3_66():
    p = RodParameters()
    A, B, _ = lumped_rod_matrices(p)
    m, c, k, g = p.lumped
    np.testing.assert_allclose(A, [[0, 1], [-k / m, -c / m]])
    np.testing.assert_allclose(B, [0, g / m])


@pytest.mark.parametrize('kwargs, match', [
    ({'youngs_modulus': -1.0}, 'rod.youngs_modulus must be a finite number > 0'),
    ({'tip_mass': float('nan')}, 'rod.tip_mass must be a finite number >= 0'),
])
def test_bad_rod_parameters_are_refused(kwargs, match):
    with pytest.raises(ModelError, match=match):
        RodParameters(**kwargs)


@pytest.mark.parametrize('kwargs, match', [
    ({'model': 'beam'}, "unknown rod.model 'beam'"),
    ({'substeps': 0}, 'rod.substeps must be an integer >= 1'),
    ({'integrator': 'rk4'}, "unknown rod.integrator 'rk4'; choose one of trapezoid"),
    ({'model': 'complete', 'elements': 0}, 'rod.elements must be an integer >= 1'),
])
def test_bad_rod_options_are_refused(kwargs, match):
    with pytest.raises(ModelError, match=match):
        Rod(RodParameters(), 1e-4, **kwargs)
