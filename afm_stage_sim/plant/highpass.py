"""The sensor's Butterworth high-pass: its design and its filtering, without ``scipy.signal``.

The sensor noise ``n`` is white Gaussian noise through a digital Butterworth
high-pass (:mod:`afm_stage_sim.plant.sensor`).  ``scipy.signal`` designs and
runs that filter in two calls, but importing it costs every node start about
1.2-1.5 s (``afm-startup-bench``), most of a node's start-up; the filter itself is
a few lines:

* :func:`butterworth_highpass_sos` -- the analog prototype's poles
  ``p_k = -exp(j pi m / (2 N))``, ``m = -N+1, -N+3, ..., N-1``, moved to the
  high-pass at the prewarped corner ``w_c = 2 f_s tan(pi f_c / f_s)``
  (``s -> w_c / s``: poles ``w_c / p_k``, ``N`` zeros at ``s = 0``), then to ``z``
  by the bilinear transform ``z = (2 f_s + s) / (2 f_s - s)`` (zeros at
  ``z = 1``), as second-order sections: conjugate pole pairs, the real pole of an
  odd order in a first-order section, the gain in the first section -- the
  steps of ``scipy.signal.butter(N, f_c, 'highpass', fs=f_s, output='sos')``;
* :func:`sosfilt` -- the sections in cascade, each in transposed direct form II,
  in ``scipy.signal.sosfilt``'s order of operations, compiled by numba.

``test/test_sensor_stage.py`` holds both to ``scipy.signal``.
"""

from __future__ import annotations

import math
from typing import Tuple

import numpy as np
from numba import njit

from afm_stage_sim.errors import ModelError

__all__ = ['butterworth_highpass_sos', 'sosfilt']


def butterworth_highpass_sos(order: int, corner: float, fs: float) -> np.ndarray:
    """Return the ``(sections, 6)`` array ``[b0, b1, b2, 1, a1, a2]`` of the high-pass.

    ``order`` 1..8, ``corner`` (Hz) below the Nyquist frequency ``fs / 2``.

    Examples
    --------
    >>> sos = butterworth_highpass_sos(2, 150.0, 1e4)
    >>> sos.shape, float(sos[:, :3].sum())      # a zero pair at z = 1: b0 + b1 + b2 = 0
    ((1, 6), 0.0)
    """
    if not 1 <= order <= 8 or not 0.0 < corner < 0.5 * fs:
        raise ModelError(f'a Butterworth high-pass needs order 1..8 and 0 < corner < fs/2, '
                         f'got order {order}, corner {corner} Hz, fs {fs} Hz')
    m = np.arange(-order + 1, order, 2)
    prototype = -np.exp(1j * np.pi * m / (2 * order))
    # In frequencies normalized to Nyquist, as scipy.signal.butter computes it (f_s = 2).
    warped = 4.0 * math.tan(math.pi * (2.0 * corner / fs) / 2.0)
    poles_s = warped / prototype
    gain = float(np.real(1.0 / np.prod(-prototype)))        # s -> w_c/s: prod(-z)/prod(-p)
    poles = (4.0 + poles_s) / (4.0 - poles_s)
    gain *= float(np.real(4.0 ** order / np.prod(4.0 - poles_s)))   # bilinear, zeros at 0
    # Upper-half-plane poles of each conjugate pair, and the real one of an odd order.
    pairs = sorted((p for p in poles if p.imag > 1e-12 * abs(p)), key=lambda p: -abs(p))
    real = [p.real for p in poles if abs(p.imag) <= 1e-12 * abs(p)]
    sections = []
    for p in real:                             # first order: (1 - z^-1) / (1 - p z^-1)
        sections.append([1.0, -1.0, 0.0, 1.0, -p, 0.0])
    for p in reversed(pairs):                  # (1 - z^-1)^2 / (1 - 2 Re p z^-1 + |p|^2 z^-2)
        sections.append([1.0, -2.0, 1.0, 1.0, -2.0 * p.real, abs(p) ** 2])
    sos = np.array(sections, dtype=float)
    sos[0, :3] *= gain
    return sos


def sosfilt(sos: np.ndarray, x: np.ndarray,
            zi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Return ``(y, zf)``: ``x`` through the sections ``sos`` from the state ``zi``.

    ``zi`` is ``(sections, 2)``, as ``scipy.signal.sosfilt``'s; ``zf`` the state after.
    """
    y = np.ascontiguousarray(x, dtype=float).copy()
    zf = np.ascontiguousarray(zi, dtype=float).copy()
    _cascade(np.ascontiguousarray(sos, dtype=float), y, zf)
    return y, zf


@njit(cache=True)
def _cascade(sos, y, z):  # pragma: no cover - compiled
    for i in range(y.size):
        x_cur = y[i]
        for s in range(sos.shape[0]):
            x_new = sos[s, 0] * x_cur + z[s, 0]
            z[s, 0] = sos[s, 1] * x_cur - sos[s, 4] * x_new + z[s, 1]
            z[s, 1] = sos[s, 2] * x_cur - sos[s, 5] * x_new
            x_cur = x_new
        y[i] = x_cur
