"""Child-process entry of one H2 / H-infinity synthesis (see :mod:`afm_controllers.robust`).

Reads ``(kind, A, B, C, D)`` pickled on stdin, runs ``control.hinfsyn`` or
``control.h2syn`` and writes ``('ok', (Ak, Bk, Ck, Dk), performance, rcond,
closed_loop_poles, notes)`` or ``('error', message)`` pickled on stdout.  A separate
interpreter (not a fork) so a node's DDS/BLAS threads cannot deadlock it and a
script without a ``__main__`` guard is not re-imported.
"""

import pickle
import sys
import warnings

import numpy as np


def h2_norm_by_quadrature(CL, points=20001):
    """Return ``||T||_2 = [1/pi int_0^inf ||T(jw)||_F^2 dw]^(1/2)`` by the trapezoid rule.

    On a log grid three decades beyond the slowest and fastest closed-loop
    poles; for a stable, strictly proper ``T`` whose Lyapunov solve is singular
    (a pole next to the axis that ``w`` does not excite).
    """
    speeds = np.abs(CL.poles())
    speeds = speeds[speeds > 0]
    w = np.logspace(np.log10(speeds.min()) - 3, np.log10(speeds.max()) + 3, points)
    response = np.abs(CL(1j * w)) ** 2
    return float(np.sqrt(np.trapezoid(response.reshape(-1, w.size).sum(axis=0), w) / np.pi))


def synthesize(kind, A, B, C, D):
    """Return the result tuple of one synthesis."""
    import control
    G = control.ss(A, B, C, D)
    if kind == 'hinf':
        K, CL, gamma, rcond = control.hinfsyn(G, 1, 1)
        return ('ok', (K.A, K.B, K.C, K.D), float(gamma), tuple(float(r) for r in rcond),
                CL.poles(), [])
    K = control.h2syn(G, 1, 1)
    CL = G.lft(K)
    notes = []
    with warnings.catch_warnings():
        # A weight pole next to the axis makes the Lyapunov solve singular.
        warnings.simplefilter('ignore', UserWarning)
        norm = float(control.norm(CL, 2))
    if not np.isfinite(norm) and np.all(CL.poles().real < 0) and not np.any(CL.D):
        norm = h2_norm_by_quadrature(CL)
        notes.append('H2 norm by frequency-domain quadrature: the Lyapunov solve was singular '
                     '(a closed-loop pole next to the imaginary axis)')
    return ('ok', (K.A, K.B, K.C, K.D), norm, (), CL.poles(), notes)


def main() -> int:
    """Run one request from stdin."""
    kind, A, B, C, D = pickle.load(sys.stdin.buffer)
    try:
        result = synthesize(kind, A, B, C, D)
    except Exception as err:  # noqa: B902 -- any SLICOT failure goes back as text
        result = ('error', f'{type(err).__name__}: {err}')
    pickle.dump(result, sys.stdout.buffer)
    return 0


if __name__ == '__main__':
    sys.exit(main())
