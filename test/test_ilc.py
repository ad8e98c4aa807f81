"""Iterative learning control: the convergence verdict (4) against the learning run."""

import dataclasses

import control
import numpy as np
import pytest
from scipy import signal

from afm_controllers.design.margins import sampled_loop
from afm_controllers.design.robust import PlantParameters, design
from afm_controllers.loop.ilc import (IlcError, Learner, complementary_sensitivity,
                                      harmonics, learning_filter, robustness_filter, verdict)

DT = 1e-4
N = 500                                   # a line at 20 lines/s
PLANT = PlantParameters()


@pytest.fixture(scope='module')
def law():
    ctl = design('hinf').discretize(DT)
    return control.ss(ctl.A, ctl.B, ctl.C, ctl.D, DT)


def _loop(law, plant):
    return control.feedback(sampled_loop(law, plant, DT), 1)


def _triangle():
    phase = np.arange(N) / N
    return 10e-6 * (1.0 - 2.0 * np.abs(2.0 * phase - 1.0))       # +-10 um, one line


def _run(T_true, learner, periods):
    """Run ``periods`` lines of the true loop with the learner; return each line's error."""
    A, B, C, D = (np.asarray(m) for m in (T_true.A, T_true.B, T_true.C, T_true.D))
    r = _triangle()
    x = np.zeros(A.shape[0])
    errors = []
    for _ in range(periods):
        u = r + learner.feedforward
        _, y, states = signal.dlsim((A, B, C, D, DT), u, x0=x)
        x = A @ states[-1] + B[:, 0] * u[-1]          # the state entering the next line
        e = r - y[:, 0]
        errors.append(e)
        learner.learn(e)
    return np.array(errors)


def _law(law, model_plant, kind='model', alpha=1.0, cutoff=1000.0):
    w = harmonics(N, DT)
    T_model = complementary_sensitivity(sampled_loop(law, model_plant, DT), w, DT)
    Q = robustness_filter(w, cutoff)
    L = learning_filter(kind, alpha, T_model, Q)
    return w, T_model, L, Q


def test_with_the_right_model_the_error_falls_to_the_limit_the_theory_predicts(law):
    w, T, L, Q = _law(law, PLANT)
    said = verdict(T, L, Q, w, alpha=1.0)
    assert said.convergent and said.radius < 0.5
    errors = _run(_loop(law, PLANT), Learner(L, Q, N), 30)
    rms = np.sqrt(np.mean(errors ** 2, axis=1))
    assert rms[-1] < 0.01 * rms[0]
    # The limit of (3): e_inf = (1 - T)(1 - Q) / (1 - Q (1 - L T)) r, per harmonic.
    R = np.fft.rfft(_triangle())
    limit = np.fft.irfft((1 - T) * (1 - Q) / (1 - Q * (1 - L * T)) * R, n=N)
    assert np.sqrt(np.mean((errors[-1] - limit) ** 2)) < 0.05 * np.sqrt(np.mean(limit ** 2))
    # rho is the factor of a period in the periodic steady state; each change of the
    # feedforward also starts the loop's own transient, which sets the pace line to line.
    assert rms[10] / rms[5] > said.radius ** 5


@pytest.mark.parametrize('truth, converges', [
    (dataclasses.replace(PLANT, gamma_r=2 * PLANT.gamma_r), True),       # plant gain x 2
    (dataclasses.replace(PLANT, k=0.64 * PLANT.k), True),                # resonance -20 %
    (dataclasses.replace(PLANT, gamma_r=4 * PLANT.gamma_r), None),       # what it says
], ids=['gain x2', 'resonance -20%', 'gain x4'])
def test_with_a_wrong_model_the_truths_verdict_says_what_the_run_does(law, truth, converges):
    w, T_model, L, Q = _law(law, PLANT)
    T_true = complementary_sensitivity(sampled_loop(law, truth, DT), w, DT)
    said = verdict(T_true, L, Q, w, alpha=1.0)
    if converges is not None:
        assert said.convergent is converges
    errors = _run(_loop(law, truth), Learner(L, Q, N), 40)
    rms = np.sqrt(np.mean(errors ** 2, axis=1))
    if said.convergent:
        assert rms[-1] < 0.25 * rms[0]
    else:
        assert rms[-1] > 10 * rms[5]                     # grows as rho^j
    # (5): a model error within the tolerated bound at every harmonic always converges.
    error = np.max(np.abs(T_true / T_model - 1.0))
    model = verdict(T_model, L, Q, w, alpha=1.0)
    if error < model.tolerated_error:
        assert said.convergent


def test_a_gain_only_law_the_verdict_calls_divergent_diverges(law):
    w, T, L, Q = _law(law, PLANT, kind='gain', alpha=3.0, cutoff=3000.0)
    said = verdict(T, L, Q, w)
    assert not said.convergent and 'DIVERGENT' in said.describe()
    errors = _run(_loop(law, PLANT), Learner(L, Q, N), 30)
    rms = np.sqrt(np.mean(errors ** 2, axis=1))
    assert rms[-1] > 10 * rms[0]
    # The same law with a gain the verdict accepts converges.
    w, T, L, Q = _law(law, PLANT, kind='gain', alpha=0.5, cutoff=300.0)
    assert verdict(T, L, Q, w).convergent
    rms = np.sqrt(np.mean(_run(_loop(law, PLANT), Learner(L, Q, N), 30) ** 2, axis=1))
    assert rms[-1] < 0.5 * rms[0]


@pytest.mark.parametrize('call, match', [
    (lambda: harmonics(1, DT), 'a whole number of steps >= 2'),
    (lambda: harmonics(500, -1.0), r'feedforward.period must be a finite number > 0 \(s\)'),
    (lambda: robustness_filter(harmonics(8, DT), 0.0), 'feedforward.cutoff must be'),
    (lambda: learning_filter('secant', 1.0, np.ones(5)), 'feedforward.learning must be one'),
    (lambda: learning_filter('model', float('nan'), np.ones(5)), 'feedforward.alpha'),
    (lambda: learning_filter('model', 1.0, np.zeros(5)), 'vanishes at a harmonic'),
    (lambda: Learner(np.ones(3), np.ones(4), 4), 'a period of 4 steps has 3 harmonics'),
    (lambda: Learner(np.ones(3), np.ones(3), 4).learn(np.ones(3)), "error has 4 steps"),
    (lambda: Learner(np.ones(3), np.ones(3), 4).learn(np.array([1, np.nan, 0, 0])),
     'not finite'),
])
def test_bad_learning_parameters_are_refused_naming_what_is_accepted(call, match):
    with pytest.raises(IlcError, match=match):
        call()
