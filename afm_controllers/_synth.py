"""Child-process entry of one H2 / H-infinity synthesis (see :mod:`afm_controllers.robust`).

Reads ``(kind, A, B, C, D, gamma_backoff)`` pickled on stdin, runs the H-infinity
synthesis (SLICOT SB10AD through slycot, see :func:`hinf_backed_off`) or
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


def hinf_backed_off(G, gamma_backoff):
    """Return ``(K, gamma, gamma_opt, rcond)``: H-infinity at ``gamma_backoff gamma_opt``.

    SB10AD first estimates the optimal ``gamma_opt`` by bisection and scanning
    (``job = 3``, what ``control.hinfsyn`` returns), then -- for a back-off
    above 1 -- computes the suboptimal central controller of the Glover-Doyle
    formulas at ``gamma = gamma_backoff gamma_opt`` (``job = 4``).  Near the
    optimum the X- and Y-Riccati solutions blow up (with the thesis's weights
    the infimum ``gamma_opt = 1`` is set by ``d -> u_hat`` at DC, which no
    controller can lower, and X's condition estimate there is 1.6e-22); 10 %
    above it the estimate is 1.6e-5.
    """
    import control
    from slycot import sb10ad
    n, m, p = G.nstates, G.ninputs, G.noutputs
    out = sb10ad(n, m, p, 1, 1, 1e100, G.A, G.B, G.C, G.D)   # as control.hinfsyn
    gamma_opt = float(out[0])
    if gamma_backoff > 1.0:
        out = sb10ad(n, m, p, 1, 1, gamma_backoff * gamma_opt, G.A, G.B, G.C, G.D, job=4)
    K = control.ss(out[1], out[2], out[3], out[4])
    return K, float(out[0]), gamma_opt, tuple(float(r) for r in out[9])


def synthesize(kind, A, B, C, D, gamma_backoff=1.0):
    """Return the result tuple of one synthesis."""
    import control
    G = control.ss(A, B, C, D)
    if kind == 'hinf':
        K, gamma, gamma_opt, rcond = hinf_backed_off(G, gamma_backoff)
        notes = []
        if gamma_backoff > 1.0:
            notes.append(f'designed at gamma = {gamma:.4g}, {gamma_backoff:g} x the optimum '
                         f'{gamma_opt:.4g} (suboptimal central controller: at the optimum the '
                         'Riccati solutions are singular)')
        return ('ok', (K.A, K.B, K.C, K.D), gamma, rcond, G.lft(K).poles(), notes)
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
    kind, A, B, C, D, gamma_backoff = pickle.load(sys.stdin.buffer)
    try:
        result = synthesize(kind, A, B, C, D, gamma_backoff)
    except Exception as err:  # noqa: B902 -- any SLICOT failure goes back as text
        result = ('error', f'{type(err).__name__}: {err}')
    pickle.dump(result, sys.stdout.buffer)
    return 0


if __name__ == '__main__':
    sys.exit(main())
