"""Identification on data it has not seen: truths outside the fitted family, held-out loops.

The records are :mod:`afm_stage_sim.identification.unseen`'s: an irregular general-density
truth and Table 4.1's two-population joint truth, both at N = 120, with 1e-3 C/m^2 noise;
the held-out record is a decaying biased sine the training loops do not contain.
"""

import numpy as np
import pytest

from afm_stage_sim.identification import estimators as identify
from afm_stage_sim.identification import unseen

NOISE = unseen.GENERAL_TRUTH['noise']


@pytest.mark.parametrize('truth, fit', [
    (unseen.general_truth, lambda E, P: identify.fit_joint(E, P, N=48)),
    (unseen.joint_truth, lambda E, P: identify.fit_general(E, P, N=80)),
], ids=['general truth, joint N = 48', 'joint truth, general N = 80'])
def test_a_fit_of_a_truth_outside_its_family_converges_and_predicts_held_out_loops(truth,
                                                                                   fit):
    model = truth()
    train = unseen.training_record(model, samples_per_period=500)      # 5,876 samples
    held = unseen.held_out_record(model)
    result = fit(train['E'], train['P'])
    assert result.converged, result.message
    # On its own data a fit cannot beat the noise by much, nor may it miss the truth's
    # shape by much more (the lognormal/normal fit it starts from: 5x the noise).
    assert 0.9 * NOISE < result.residual < 1.8 * NOISE
    # On loops it has not seen it predicts within 1.5% of the record's range (here 0.7%
    # and 1.0%; a general fit stopped before converging: 3.3%).
    assert unseen.held_out_residual(result.model, held) < 0.015 * np.ptp(held['P'])


def test_the_joint_fit_says_converged_only_where_its_value_has_its_minimum():
    model = unseen.general_truth()
    train = unseen.training_record(model, samples_per_period=500)
    E, P = train['E'], train['P']
    result = identify.fit_joint(E, P, N=24)
    assert result.converged, result.message
    eta = result.parameters['eta']
    # The value V(eta) with the densities refitted: no eta 2% away does better.
    for other in (0.98 * eta, 1.02 * eta):
        assert identify.fit_joint(E, P, N=24, eta=other).residual >= result.residual * (1 - 1e-6)
