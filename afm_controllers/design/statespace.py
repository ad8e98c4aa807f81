"""A discrete-time state-space controller, the form H2 / H-infinity designs run in.

``v_k = C x_k + D e_k``, ``u_k = sat(v_k)`` (clamped to ``[u_min, u_max]``,
C/m^2) and, with observer-based anti-windup (Hanus' conditioning in its
observer form, as Astrom and Wittenmark's *Computer-Controlled Systems* treats windup),

    x_{k+1} = A x_k + B e_k + L (u_k - v_k)

at the loop period.  While the output is not clamped the correction is zero
and the recursion is the design's.  While it is clamped the state runs as an
observer of the command actually applied, ``x+ = (A - L C) x + (B - L D) e +
L u``, and ``L`` is the steady-state Kalman gain of ``(A, C)`` (unit state and
output covariances), so ``A - L C`` is stable: the state stays bounded
whatever the controller's own poles, and it cannot latch at a limit the way a
held state of an open-loop-unstable controller does.  :meth:`StateSpaceController.
match_output` sets the state so the first output equals a given value -- the
bumpless hand-over when a new design replaces a running controller.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Optional

import numpy as np
from numba import njit
from scipy import linalg

from afm_controllers.errors import ControllerError

if TYPE_CHECKING:
    from afm_controllers.design.margins import LoopMargins

__all__ = ['StateSpaceController', 'anti_windup_gain']


@njit(cache=True, nogil=True)
def _step(A, b, c, d, g, x, xn, e, u_min, u_max):
    # v = c x + d e; u = sat(v); x <- A x + b e + g (u - v), g the anti-windup gain L.
    n = x.size
    v = d * e
    for i in range(n):
        v += c[i] * x[i]
    u = u_max if v > u_max else u_min if v < u_min else v
    for i in range(n):
        acc = b[i] * e + g[i] * (u - v)
        for j in range(n):
            acc += A[i, j] * x[j]
        xn[i] = acc
    x[:] = xn
    return v


def anti_windup_gain(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Return ``L``: the steady-state Kalman gain of ``(A, C)``, so ``A - L C`` is stable.

    With unit state and output covariances; raises :class:`ControllerError`
    when ``(A, C)`` is not detectable (no such gain exists).
    """
    n = A.shape[0]
    if n == 0:
        return np.zeros(0)
    try:
        P = linalg.solve_discrete_are(A.T, C.T, np.eye(n), np.eye(1))
    except (linalg.LinAlgError, ValueError) as err:
        raise ControllerError(f'no anti-windup gain: (A, C) of the controller is not '
                              f'detectable ({err})') from err
    gain = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + np.eye(1))
    return np.ascontiguousarray(gain[:, 0])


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
        self.anti_windup = anti_windup_gain(self.A, C)
        self.saturated_steps = 0
        #: The sampled loop's margins on the design plant, when the maker computed them.
        self.margins: Optional['LoopMargins'] = None
        #: gamma (H-infinity) or the closed-loop H2 norm of the design, when there is one.
        self.performance = float('nan')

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

    def kernel_arrays(self):
        """Return ``(A, b, c, d, L, x, scratch)``: what :func:`_step` takes, the state in place."""
        return self.A, self._b, self._c, self._d, self.anti_windup, self.x, self._xn

    def step(self, error: float) -> float:
        """Return the command ``u_k`` (C/m^2) for the error ``e_k`` (m)."""
        e = float(error)
        if not math.isfinite(e):
            raise ControllerError(f'tracking error must be finite, got {error!r}')
        # One compiled call: three numpy products cost more than the state update itself.
        v = _step(self.A, self._b, self._c, self._d, self.anti_windup, self.x, self._xn, e,
                  self.u_min, self.u_max)
        if v > self.u_max or v < self.u_min:
            self.saturated_steps += 1
            return self.u_max if v > self.u_max else self.u_min
        return v
