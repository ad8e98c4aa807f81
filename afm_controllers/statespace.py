"""A discrete-time state-space controller, the form H2 / H-infinity designs run in.

``x_{k+1} = A x_k + B e_k``, ``u_k = C x_k + D e_k`` at the loop period, the
output clamped to ``[u_min, u_max]`` (C/m^2); while it is clamped the state is
held (anti-windup by conditional update).  :meth:`StateSpaceController.
match_output` sets the state so the first output equals a given value -- the
bumpless hand-over when a new design replaces a running controller.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from afm_controllers.errors import ControllerError

__all__ = ['StateSpaceController']


@njit(cache=True, nogil=True)
def _step(A, b, c, d, x, xn, e, u_min, u_max):
    # u = c x + d e; if inside the limits, x <- A x + b e (else hold x).
    n = x.size
    u = d * e
    for i in range(n):
        u += c[i] * x[i]
    if u > u_max or u < u_min:
        return u
    for i in range(n):
        acc = b[i] * e
        for j in range(n):
            acc += A[i, j] * x[j]
        xn[i] = acc
    x[:] = xn
    return u


class StateSpaceController:
    """Run a discrete SISO state-space controller (error in m, command in C/m^2).

    Examples
    --------
    >>> import numpy as np
    >>> k = StateSpaceController(np.array([[1.0]]), np.array([[1e-4]]), np.array([[1.0]]),
    ...                          np.array([[0.0]]), dt=1e-4)
    >>> k.step(1.0), k.step(1.0)
    (0.0, 0.0001)
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float,
                 *, u_min: float = -0.37, u_max: float = 0.37) -> None:
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A, B, C, D))
        n = A.shape[0]
        if A.shape != (n, n) or B.shape != (n, 1) or C.shape != (1, n) or D.shape != (1, 1):
            raise ControllerError(f'controller matrices must be SISO with A {n}x{n}, B {n}x1, '
                                  f'C 1x{n}, D 1x1; got {A.shape}, {B.shape}, {C.shape}, '
                                  f'{D.shape}')
        if not all(np.all(np.isfinite(m)) for m in (A, B, C, D)):
            raise ControllerError('controller matrices must be finite')
        if not u_min < u_max:
            raise ControllerError(f'u_min = {u_min} must be below u_max = {u_max}')
        self.B, self.C, self.D = B, C, D
        self.dt = float(dt)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.x = np.zeros(n)
        self._xn = np.zeros(n)
        self.A = np.ascontiguousarray(A)
        self._b = np.ascontiguousarray(B[:, 0])
        self._c = np.ascontiguousarray(C[0])
        self._d = float(D[0, 0])
        self.saturated_steps = 0

    @property
    def order(self) -> int:
        """Return the number of controller states."""
        return self.A.shape[0]

    def reset(self) -> None:
        """Zero the state."""
        self.x[:] = 0.0

    def match_output(self, u: float, error: float = 0.0) -> None:
        """Choose the least-norm state with ``C x + D e = u`` (bumpless switch-in)."""
        c = self._c
        norm = float(c @ c)
        self.x[:] = c * ((u - self._d * error) / norm) if norm > 0 else 0.0

    def step(self, error: float) -> float:
        """Return the command ``u_k`` (C/m^2) for the error ``e_k`` (m)."""
        e = float(error)
        if not math.isfinite(e):
            raise ControllerError(f'tracking error must be finite, got {error!r}')
        # One compiled call: three numpy products cost more than the state update itself.
        u = _step(self.A, self._b, self._c, self._d, self.x, self._xn, e, self.u_min,
                  self.u_max)
        if u > self.u_max or u < self.u_min:
            # Anti-windup: the state was held while the output is at a limit, so an
            # unreachable demand cannot grow it without bound.
            self.saturated_steps += 1
            return self.u_max if u > self.u_max else self.u_min
        return u
