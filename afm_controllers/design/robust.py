"""H2 and H-infinity design of thesis Chapter 6 with python-control + slycot.

The generalized plant (6.1)-(6.4) is assembled from the lumped-rod design plant
``P(s) = (gamma_r/m) / (s^2 + (c/m) s + k/m)`` (polarization to displacement,
(3.64)) and the weights of Section 6.1 (:class:`Weights`):

    e     = W_r r - P (W_d d + u) - W_n n - W_s s
    e_hat = W_e e,     u_hat = W_u u

where ``P`` also carries the loop's transport delay ``e^{-s tau}`` (the
realtime graph's one period) as its (2, 2) Pade approximant when ``delay`` is
given; with exogenous inputs ``w = [r, d, n, s]``, control ``u``, regulated outputs
``z = [e_hat, u_hat]`` and measurement ``e``.  Before synthesis the standing
assumptions (i)-(v) after (6.30) are checked -- ``(A, B2)`` stabilizable,
``(C2, A)`` detectable, ``D12`` full column rank, ``D21`` full row rank, no
imaginary-axis zeros of ``G12``/``G21`` (sampled along the axis) -- and for H2
``D11 = 0``; the first failure is reported by name (:class:`AssumptionError`).
Synthesis (SLICOT SB10AD, what ``control.hinfsyn`` calls, and SB10HD, what
``control.h2syn`` calls, through slycot) runs in a separate interpreter
(:mod:`afm_controllers.design._synth`) with a time limit (a rank-deficient problem can
make SB10AD loop for ever).  Lengths are
scaled to micrometres inside the design (``length_scale``) so the plant gain
is O(100), and the result is converted
back to SI: the controller maps the error in m to a command in C/m^2.  The
result reports gamma or the closed-loop H2 norm, the closed-loop poles, the
controller order, SLICOT's Riccati condition estimates, and notes on anything
scaled or shifted.  Designs are cached by their parameters.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from typing import List, Tuple

import control
import numpy as np

from afm_controllers.errors import AssumptionError, DesignError, SynthesisTimeout
from afm_controllers.design.statespace import StateSpaceController
from afm_controllers.design.weights import BandPass, Butterworth, PlantParameters, Weights

__all__ = ['BandPass', 'Butterworth', 'Weights', 'PlantParameters', 'Design',
           'generalized_plant', 'check_assumptions', 'design', 'RCOND_WARN']

#: Riccati condition estimates below this make a design suspect (reported).
RCOND_WARN = 1e-8


@dataclass(frozen=True)
class Design:
    """A finished design (continuous controller in SI units) and its report."""

    kind: str
    controller: control.StateSpace
    performance: float                 # gamma (hinf) or closed-loop H2 norm (h2)
    closed_loop_poles: np.ndarray
    rcond: Tuple[float, ...]
    notes: List[str] = field(default_factory=list)

    @property
    def order(self) -> int:
        """Return the controller order."""
        return int(self.controller.nstates)

    @property
    def well_conditioned(self) -> bool:
        """Return whether every Riccati condition estimate is above RCOND_WARN."""
        return bool(all(r > RCOND_WARN for r in self.rcond)) if self.rcond else True

    def discretize(self, dt: float, *, u_min: float = -0.37,
                   u_max: float = 0.37) -> StateSpaceController:
        """Return the controller discretized (Tustin) at the loop period ``dt``."""
        d = control.c2d(self.controller, dt, method='tustin')
        return StateSpaceController(d.A, d.B, d.C, d.D, dt, u_min=u_min, u_max=u_max)

    def summary(self) -> str:
        """Return one line: kind, performance, order, stability, conditioning."""
        stable = bool(np.all(np.real(self.closed_loop_poles) < 0))
        name = 'gamma' if self.kind == 'hinf' else 'H2 norm'
        rc = f'min rcond {min(self.rcond):.2g}' if self.rcond else 'rcond not reported'
        infinite = '' if np.isfinite(self.performance) else \
            ' (infinite: a direct feedthrough or a pole on the axis in the closed loop)'
        return (f'{self.kind}: {name} = {self.performance:.4g}{infinite}, order {self.order}, '
                f'closed loop {"stable" if stable else "UNSTABLE"}, {rc}'
                f'{"" if self.well_conditioned else " (ill-conditioned: check on the stage)"}')


def _labelled(sys: control.StateSpace, inp: str, out: str) -> control.StateSpace:
    sys = control.ss(sys)
    sys.input_labels = [inp]
    sys.output_labels = [out]
    return sys


#: Order of the Pade approximant of the transport delay in the design plant: (2, 2)
#: keeps the phase of ``e^{-s tau}`` to within 1 deg up to ``w tau = 1.72`` (for one
#: period of delay, 0.55 x Nyquist; 13 deg short at Nyquist), for two more controller
#: states.  The sampled margins use the exact ``z^-d``.
PADE_ORDER = 2


def generalized_plant(plant: PlantParameters, weights: Weights,
                      length_scale: float = 1e6, delay: float = 0.0) -> control.StateSpace:
    """Return ``G`` of (6.1)-(6.4): inputs ``[r, d, n, s, u]``, outputs ``[e_hat, u_hat, e]``.

    Lengths (``r``, ``n``, ``s``, ``e``) are in units of ``1/length_scale`` m;
    ``delay`` (s) of transport delay precedes the plant (:data:`PADE_ORDER` Pade).
    """
    P = control.ss(control.tf([plant.gamma_r / plant.m * length_scale],
                              [1.0, plant.c / plant.m, plant.k / plant.m]))
    if delay < 0.0 or not np.isfinite(delay):
        raise DesignError(f'the loop delay must be a finite time >= 0 s, got {delay!r}')
    if delay > 0.0:
        P = control.series(control.ss(control.tf(*control.pade(delay, PADE_ORDER))), P)
    We = control.ss(control.tf([weights.gamma_e], [1.0, weights.eps_e]))
    Wu = control.ss([], [], [], [[weights.Wu]])
    parts = [_labelled(P, 'up', 'y'), _labelled(We, 'e', 'e_hat'), _labelled(Wu, 'u', 'u_hat'),
             _labelled(weights.Wr.system(), 'r', 'rw'), _labelled(weights.Wd.system(), 'd', 'dw'),
             _labelled(weights.Wn.system(), 'n', 'nw'), _labelled(weights.Ws.system(), 's', 'sw'),
             control.summing_junction(inputs=['dw', 'u'], output='up'),
             control.summing_junction(inputs=['rw', '-y', '-nw', '-sw'], output='e')]
    return control.interconnect(parts, inplist=['r', 'd', 'n', 's', 'u'],
                                outlist=['e_hat', 'u_hat', 'e'])


def check_assumptions(G: control.StateSpace, kind: str, nmeas: int = 1,
                      ncon: int = 1) -> None:
    """Raise :class:`AssumptionError` naming the first standing assumption that fails."""
    A, B, C, D = G.A, G.B, G.C, G.D
    n = A.shape[0]
    nw = B.shape[1] - ncon
    nz = C.shape[0] - nmeas
    B1, B2 = B[:, :nw], B[:, nw:]
    C1, C2 = C[:nz], C[nz:]
    D11, D12, D21 = D[:nz, :nw], D[:nz, nw:], D[nz:, :nw]
    tol = 1e-9
    for lam in np.linalg.eigvals(A):
        if lam.real >= -tol * max(1.0, abs(lam)):
            if np.linalg.matrix_rank(np.hstack([A - lam * np.eye(n), B2])) < n:
                raise AssumptionError(f'(i) (A, B2) is not stabilizable: mode {lam:.3g} is '
                                      'uncontrollable from u')
            if np.linalg.matrix_rank(np.vstack([A - lam * np.eye(n), C2])) < n:
                raise AssumptionError(f'(i) (C2, A) is not detectable: mode {lam:.3g} is '
                                      'unobservable from e')
    if np.linalg.matrix_rank(D12) < ncon:
        raise AssumptionError('(ii) D12 does not have full column rank: give W_u a nonzero '
                              'feedthrough')
    if np.linalg.matrix_rank(D21) < nmeas:
        raise AssumptionError('(iii) D21 does not have full row rank: some measurement noise '
                              'weight (W_n or W_s) needs a nonzero feedthrough')
    for w in np.logspace(-3, 6, 91):
        s = 1j * w
        m12 = np.block([[A - s * np.eye(n), B2], [C1, D12]])
        if np.linalg.matrix_rank(m12) < n + ncon:
            raise AssumptionError(f'(iv) G12 loses rank at s = j{w:.3g}: a zero on the '
                                  'imaginary axis')
        m21 = np.block([[A - s * np.eye(n), B1], [C2, D21]])
        if np.linalg.matrix_rank(m21) < n + nmeas:
            raise AssumptionError(f'(v) G21 loses rank at s = j{w:.3g}: a zero on the '
                                  'imaginary axis')
    if kind == 'h2' and np.any(np.abs(D11) > 0):
        raise AssumptionError('h2syn needs D11 = 0: the regulated outputs must not feed '
                              'through from the exogenous inputs')


def h2_norm_by_quadrature(CL: control.StateSpace, points: int = 20001) -> float:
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


def _h2_norm(CL: control.StateSpace, notes: List[str]) -> float:
    with warnings.catch_warnings():
        # A weight pole next to the axis makes the Lyapunov solve singular.
        warnings.simplefilter('ignore', UserWarning)
        norm = float(control.norm(CL, 2))
    if not np.isfinite(norm) and np.all(CL.poles().real < 0) and not np.any(CL.D):
        norm = h2_norm_by_quadrature(CL)
        notes.append('H2 norm by frequency-domain quadrature: the Lyapunov solve was singular '
                     '(a closed-loop pole next to the imaginary axis)')
    return norm


def _run_with_timeout(kind: str, G: control.StateSpace, timeout: float,
                      gamma_backoff: float = 1.0):
    # A separate interpreter, not a fork: a node process has DDS and BLAS threads
    # and a forked child can deadlock on a lock one of them held (seen: hinfsyn
    # never returned inside the controller node); it also keeps SB10AD's possible
    # endless loop killable.
    request = pickle.dumps((kind, G.A, G.B, G.C, G.D, gamma_backoff))
    try:
        proc = subprocess.run([sys.executable, '-m', 'afm_controllers.design._synth'],
                              input=request, capture_output=True, timeout=timeout,
                              check=False)
    except subprocess.TimeoutExpired as err:
        raise SynthesisTimeout(f'{kind} synthesis did not return within {timeout} s') from err
    try:
        result = pickle.loads(proc.stdout)
    except (pickle.UnpicklingError, EOFError, ValueError) as err:
        tail = proc.stderr.decode(errors='replace').strip().splitlines()[-1:] or ['no output']
        raise DesignError(f'{kind} synthesis process failed (exit {proc.returncode}): '
                          f'{tail[0]}') from err
    if result[0] == 'error':
        raise DesignError(f'{kind} synthesis failed: {result[1]}')
    return result[1:]


@lru_cache(maxsize=32)
def design(kind: str, plant: PlantParameters = PlantParameters(),
           weights: Weights = Weights(), *, length_scale: float = 1e6,
           min_pole: float = 0.0, gamma_backoff: float = 1.1,
           timeout: float = 60.0, delay: float = 0.0) -> Design:
    """Design an H2 (``'h2'``) or H-infinity (``'hinf'``) controller.

    ``min_pole`` (rad/s): if the ``W_e`` pole ``eps_e`` is closer to the axis,
    it is moved to ``min_pole`` and a note says so.  ``gamma_backoff`` (H-infinity,
    >= 1): the controller is the suboptimal one at this multiple of the optimal
    gamma (1: the optimum, as ``control.hinfsyn``, whose Riccati solutions are
    near singular).  ``delay`` (s): the loop's transport delay, designed for
    (:func:`generalized_plant`).  Cached by all arguments.
    """
    if kind not in ('h2', 'hinf'):
        raise DesignError(f"unknown design {kind!r}; choose 'h2' or 'hinf'")
    if not 1.0 <= gamma_backoff <= 100.0:
        raise DesignError(f'gamma_backoff must be between 1 and 100, got {gamma_backoff:g}')
    notes = [f'lengths scaled to {1 / length_scale:g} m inside the design']
    if weights.eps_e < min_pole:
        notes.append(f'W_e pole moved from {weights.eps_e:g} to {min_pole:g} rad/s')
        weights = Weights(weights.Ws, weights.Wn, weights.Wr, weights.Wd, weights.gamma_e,
                          min_pole, weights.Wu)
    G = generalized_plant(plant, weights, length_scale, delay)
    if delay > 0.0:
        notes.append(f'designed for a loop delay of {delay:g} s ((2, 2) Pade in the plant)')
    check_assumptions(G, kind)
    (Ak, Bk, Ck, Dk), gamma, gamma_opt, rcond = _run_with_timeout(kind, G, timeout,
                                                                  gamma_backoff)
    K = control.ss(Ak, Bk, Ck, Dk)
    CL = G.lft(K)
    if kind == 'h2':
        performance = _h2_norm(CL, notes)
    else:
        performance = gamma
        if gamma_backoff > 1.0:
            notes.append(f'designed at gamma = {gamma:.4g}, {gamma_backoff:g} x the optimum '
                         f'{gamma_opt:.4g} (suboptimal central controller: at the optimum the '
                         'Riccati solutions are singular)')
    # Back to SI: the controller input e was in 1/length_scale m.
    K = control.ss(Ak, Bk * length_scale, Ck, Dk * length_scale)
    result = Design(kind, K, performance, CL.poles(), rcond, notes)
    if not np.isfinite(performance):
        notes.append('closed-loop norm is infinite: a weight pole on or next to the imaginary '
                     f'axis (W_e at -{weights.eps_e:g} rad/s) stays in the closed loop')
    if not result.well_conditioned:
        notes.append(f'Riccati condition estimate {min(rcond):.2g} < {RCOND_WARN:g}: simulate '
                     'the closed loop on the nonlinear stage before trusting it')
    return result
