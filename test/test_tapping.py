"""Tapping mode's envelope against the full integration of the driven lever."""

import math

import numpy as np
import pytest

from afm_controllers.errors import ScanError
from afm_controllers.scan.tapping import (Detector, Envelope, Lever, integrate, lock_in,
                                          tip_force)

LEVER = Lever()                          # 300 kHz, Q = 400, 40 N/m, A_0 = 20 nm
TAU = LEVER.time_constant
SETPOINT = 0.8 * LEVER.free_amplitude    # the gap that holds A_sp / A_0 = 0.8


def _gap(t):
    # Ringing up over the surface, then lifted off by a step down of the sample.
    return SETPOINT if t < 6 * TAU else 1e-6


@pytest.fixture(scope='module')
def demodulated():
    t, z = integrate(LEVER, _gap, 10 * TAU)
    return lock_in(LEVER, t, z)


def test_the_free_lever_oscillates_at_its_free_amplitude_90_degrees_behind():
    t, z = integrate(LEVER, lambda t: 1e-6, 6 * TAU, points_per_cycle=32)
    tc, A, phi = lock_in(LEVER, t, z)
    free = tc > 5 * TAU
    assert np.mean(A[free]) == pytest.approx(LEVER.free_amplitude, rel=0.01)
    assert np.degrees(np.mean(phi[free])) == pytest.approx(90.0, abs=1.0)


def test_on_the_surface_the_steady_amplitude_and_phase_are_the_envelopes(demodulated):
    tc, A, phi = demodulated
    on = (tc > 5.5 * TAU) & (tc < 6 * TAU)
    steady = float(LEVER.steady_amplitude(np.array([SETPOINT]))[0])
    assert np.mean(A[on]) == pytest.approx(steady, rel=0.02)
    # A conservative contact: sin(phi) = A / A_0 (Cleveland's (6) without dissipation).
    assert np.degrees(np.mean(phi[on])) == pytest.approx(
        math.degrees(float(LEVER.phase(np.mean(A[on])))), abs=1.0)


def test_lifted_off_the_amplitude_grows_back_with_the_time_constant(demodulated):
    tc, A, _ = demodulated
    after = (tc > 6.2 * TAU)
    A0 = LEVER.free_amplitude
    slope = np.polyfit(tc[after] - 6 * TAU, np.log((A0 - A[after]) / (A0 - SETPOINT)), 1)[0]
    assert -1.0 / slope == pytest.approx(TAU, rel=0.10)
    # The envelope, stepped at the z loop's period, follows the same curve.
    env = Envelope(LEVER, period=1e-5)
    env.run(np.array([SETPOINT]))
    steps = int(round(2 * TAU / 1e-5))
    grown = env.run(np.full(steps, 1e-6))[-1]
    assert grown == pytest.approx(A0 - (A0 - SETPOINT) * math.exp(-steps * 1e-5 / TAU),
                                  rel=1e-9)
    full = np.interp(6 * TAU + steps * 1e-5, tc, A)
    assert grown == pytest.approx(full, rel=0.02)


def test_the_force_is_dmt_continuous_at_contact_and_repulsive_inside():
    a0 = LEVER.contact_distance
    f = tip_force(LEVER, np.array([a0 * (1 + 1e-9), a0, a0 - 0.1e-9, 10e-9]))
    assert f[0] == pytest.approx(f[1], rel=1e-6)
    assert f[2] > f[1] and f[1] < 0 < f[2] + 0 * f[3]
    assert f[3] < 0 and abs(f[3]) < abs(f[1])


@pytest.mark.parametrize('kwargs, match', [
    (dict(frequency=0.0), r'tapping.frequency must be a positive finite number Hz, got 0.0'),
    (dict(quality=0.5), r'tapping.quality must be >= 1'),
    (dict(spring_constant=-1.0), r'tapping.spring_constant must be a positive finite number'),
    (dict(free_amplitude=math.nan), r'tapping.free_amplitude must be a positive finite'),
    (dict(hamaker=-1e-20), r'tapping.hamaker must be >= 0 J'),
])
def test_bad_lever_parameters_are_refused_naming_what_is_accepted(kwargs, match):
    with pytest.raises(ScanError, match=match):
        Lever(**kwargs)


def test_the_detector_lags_by_its_bandwidth_and_adds_its_noise():
    det = Detector(bandwidth=2e3, period=1e-5, start=20e-9)
    out = det.run(np.full(2000, 16e-9))
    # A first-order low-pass: 63% of the step in 1 / (2 pi f_d).
    at = int(round(1.0 / (2 * math.pi * 2e3) / 1e-5))
    assert (20e-9 - out[at - 1]) / 4e-9 == pytest.approx(1 - math.exp(-1), rel=0.02)
    noisy = Detector(bandwidth=2e3, period=1e-5, noise_rms=0.1e-9, seed=3, start=16e-9)
    assert np.std(noisy.run(np.full(20000, 16e-9))) == pytest.approx(0.1e-9, rel=0.05)
    with pytest.raises(ScanError, match='tapping.detector_bandwidth must be > 0'):
        Detector(bandwidth=0.0, period=1e-5)
