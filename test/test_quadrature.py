"""Composite 4-point Gauss-Legendre rule of Section 3.1."""

import numpy as np
import pytest

from afm_stage_sim.errors import QuadratureError
from afm_stage_sim.hysteresis.quadrature import composite_gauss_legendre_4


@pytest.mark.parametrize('n', [4, 24, 80])
def test_integrates_polynomials_of_degree_7_per_subinterval(n):
    x, w = composite_gauss_legendre_4(-2.0, 3.0, n)
    assert x.size == w.size == n
    assert np.all(np.diff(x) > 0)
    assert w.sum() == pytest.approx(5.0, rel=1e-14)
    # Degree 7 is exact for a 4-point rule on each subinterval.
    assert w @ x**7 == pytest.approx((3.0**8 - 2.0**8) / 8, rel=1e-12)


def test_nodes_are_symmetric_on_a_symmetric_interval():
    x, w = composite_gauss_legendre_4(-6e5, 6e5, 80)
    np.testing.assert_allclose(x, -x[::-1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(w, w[::-1], rtol=1e-14)


@pytest.mark.parametrize('n, lo, hi, match', [
    (10, 0.0, 1.0, 'multiple of 4'),
    (0, 0.0, 1.0, 'multiple of 4'),
    (8.0, 0.0, 1.0, 'integer'),
    (True, 0.0, 1.0, 'integer'),
    (8, 1.0, 1.0, 'lower < upper'),
    (8, 0.0, np.inf, 'finite'),
])
def test_bad_specifications_are_refused(n, lo, hi, match):
    with pytest.raises(QuadratureError, match=match):
        composite_gauss_legendre_4(lo, hi, n)
