"""Child-process entry of one H2 / H-infinity synthesis (see :mod:`afm_controllers.design.robust`).

Reads ``(kind, A, B, C, D, gamma_backoff)`` pickled on stdin, calls SLICOT through
slycot -- SB10AD for H-infinity (:func:`hinf_backed_off`), SB10HD for H2 (what
``control.h2syn`` calls) -- and writes ``('ok', (Ak, Bk, Ck, Dk), gamma,
gamma_opt, rcond)`` or ``('error', message)`` pickled on stdout.  A separate
interpreter (not a fork) so a node's DDS/BLAS threads cannot deadlock it and a
script without a ``__main__`` guard is not re-imported.  It imports numpy and
slycot only: ``import control`` alone (matplotlib, scipy.signal) was most of the
child's start (docs/benchmarks.md, choices in the code); the closed loop, its
poles and its norm are computed by the parent, which has python-control loaded
already.
"""

import pickle
import sys

#: Upper bounds tried, in order, for the first one SB10AD accepts as admissible.
GAMMA_BRACKET = (1e1, 1e2, 1e4, 1e8, 1e16, 1e32, 1e64, 1e100)


def admissible_gamma(n, m, p, A, B, C, D):
    """Return the smallest of :data:`GAMMA_BRACKET` with an admissible controller.

    ``control.hinfsyn`` starts SB10AD at ``gamma = 1e100`` with bisection and
    then scanning (``job = 3``): about 330 halvings reach the thesis's
    ``gamma_opt = 1`` (2.4 s), and the scan down in fixed steps grows with
    gamma (25 s at ``gamma_opt = 2000``).  Admissibility is monotone in gamma
    (the Riccati solutions exist for every gamma above the optimum), so one
    suboptimal solve (``job = 4``, ~0.02 s) per bracket finds a start two to
    99 decades lower and bisection alone (``job = 1``) finishes.  The last
    entry is ``hinfsyn``'s own start: if even that is not admissible, SB10AD's
    bisection reports why.
    """
    from slycot import sb10ad
    from slycot.exceptions import SlycotArithmeticError
    for gamma in GAMMA_BRACKET[:-1]:
        try:
            sb10ad(n, m, p, 1, 1, gamma, A, B, C, D, job=4)
        except SlycotArithmeticError:
            continue
        return gamma
    return GAMMA_BRACKET[-1]


def hinf_backed_off(A, B, C, D, gamma_backoff):
    """Return ``((Ak, Bk, Ck, Dk), gamma, gamma_opt, rcond)`` at ``gamma_backoff gamma_opt``.

    SB10AD first estimates the optimal ``gamma_opt`` by bisection (``job = 1``)
    from :func:`admissible_gamma`, then
    -- for a back-off above 1 -- computes the suboptimal central controller of
    the Glover-Doyle formulas at ``gamma = gamma_backoff gamma_opt``
    (``job = 4``).  Near the optimum the X- and Y-Riccati solutions blow up
    (with the thesis's weights the infimum ``gamma_opt = 1`` is set by
    ``d -> u_hat`` at DC, which no controller can lower, and X's condition
    estimate there is 1.6e-22); 10 % above it the estimate is 1.6e-5.
    """
    from slycot import sb10ad
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    out = sb10ad(n, m, p, 1, 1, admissible_gamma(n, m, p, A, B, C, D), A, B, C, D, job=1)
    gamma_opt = float(out[0])
    if gamma_backoff > 1.0:
        out = sb10ad(n, m, p, 1, 1, gamma_backoff * gamma_opt, A, B, C, D, job=4)
    return (out[1], out[2], out[3], out[4]), float(out[0]), gamma_opt, \
        tuple(float(r) for r in out[9])


def synthesize(kind, A, B, C, D, gamma_backoff=1.0):
    """Return the result tuple of one synthesis."""
    if kind == 'hinf':
        return ('ok',) + hinf_backed_off(A, B, C, D, gamma_backoff)
    from slycot import sb10hd
    out = sb10hd(A.shape[0], B.shape[1], C.shape[0], 1, 1, A, B, C, D)
    # SB10HD's estimates (control.h2syn drops them): TU, TY, X- and Y-Riccati.
    return ('ok', (out[0], out[1], out[2], out[3]), float('nan'), float('nan'),
            tuple(float(r) for r in out[4]))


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
