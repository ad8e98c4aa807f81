"""Child-process entry of one H2 / H-infinity synthesis (see :mod:`afm_controllers.robust`).

Reads ``(kind, A, B, C, D)`` pickled on stdin, runs ``control.hinfsyn`` or
``control.h2syn`` and writes ``('ok', (Ak, Bk, Ck, Dk), performance, rcond,
closed_loop_poles)`` or ``('error', message)`` pickled on stdout.  A separate
interpreter (not a fork) so a node's DDS/BLAS threads cannot deadlock it and a
script without a ``__main__`` guard is not re-imported.
"""

import pickle
import sys
import warnings


def synthesize(kind, A, B, C, D):
    """Return the result tuple of one synthesis."""
    import control
    G = control.ss(A, B, C, D)
    if kind == 'hinf':
        K, CL, gamma, rcond = control.hinfsyn(G, 1, 1)
        return ('ok', (K.A, K.B, K.C, K.D), float(gamma), tuple(float(r) for r in rcond),
                CL.poles())
    K = control.h2syn(G, 1, 1)
    CL = G.lft(K)
    with warnings.catch_warnings():
        # A weight pole at the axis makes the norm infinite; the caller reports it.
        warnings.simplefilter('ignore', UserWarning)
        norm = float(control.norm(CL, 2))
    return ('ok', (K.A, K.B, K.C, K.D), norm, (), CL.poles())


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
