"""Iterative learning control of a repeated reference: a feedforward learned period by period.

A raster's fast axis repeats its reference every line, ``N`` control periods (trace and
retrace).  Injected into the closed loop's reference (closed-loop injection), a
feedforward ``v_j`` of period ``j`` gives, for a linear loop in its periodic steady state,

    y_j = T (r + v_j) + d,        e_j = r - y_j = (1 - T) r - T v_j - d              (1)

``T = L / (1 + L)`` the sampled complementary sensitivity (``L`` the loop,
:func:`afm_controllers.design.margins.sampled_loop`), ``d`` what repeats besides.  The
learning law (Bristow, Tharayil and Alleyne, IEEE Control Syst. Mag. 26, 2006, eq. 4;
Tien, Zou and Devasia, IEEE Trans. Control Syst. Technol. 13, 2005) is

    v_{j+1} = Q (v_j + L_l e_j),                                                      (2)

applied per harmonic of the period, ``omega_m = 2 pi m / (N T_s)`` (a period's discrete
Fourier transform: zero-phase and non-causal over the period, as a line already scanned
allows).  Substituting (1) into (2),

    v_{j+1} = Q (1 - L_l T) v_j + Q L_l ((1 - T) r - d),                              (3)

so the learning converges, from any start, exactly when the spectral radius of each
harmonic's factor is below one:

    rho = max_m |Q_m (1 - L_{l,m} T_m)| < 1.                                         (4)

Its limit is ``e_inf = (1 - T)(1 - Q)/(1 - Q (1 - L_l T)) r`` (from (1) and (3)): where
``Q = 1`` the error goes to zero; above ``Q``'s cut-off the loop is left alone.

* **Learning filters** ``L_l``: ``model``, ``alpha / T^`` with ``T^`` the model's
  complementary sensitivity (the plant inversion of Tien, Zou and Devasia), or ``gain``,
  ``alpha`` alone (model-free: convergent where ``|1 - alpha T| < 1``).
* **Robustness filter** ``Q``: zero-phase, ``Q_m = 1 / (1 + (omega_m / omega_c)^(2n))``
  (a Butterworth's squared magnitude, ``n = 2``), ``omega_c`` its cut-off.
* **What the model may be wrong by**: with the truth ``T = T^ (1 + Delta)``, (4) holds
  for the model-based filter where ``|1 - alpha (1 + Delta_m)| < 1 / Q_m``, so for every
  ``|Delta_m| < (1 / Q_m - |1 - alpha|) / alpha`` (5): the verdict states the smallest such
  bound over the harmonics, the multiplicative model error the law is certain to tolerate.

:func:`verdict` evaluates (4) and (5); :class:`Learner` applies (2) period by period.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from afm_controllers.errors import ControllerError

__all__ = ['LEARNING_FILTERS', 'IlcError', 'IlcVerdict', 'harmonics', 'robustness_filter',
           'learning_filter', 'verdict', 'Learner', 'complementary_sensitivity']

#: The learning filters ``L_l`` of (2).
LEARNING_FILTERS = ('model', 'gain')


class IlcError(ControllerError):
    """A learning law that cannot be built: a bad period, gain, cut-off or filter."""


def _check(name: str, value: float, unit: str, *, low: float = 0.0) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise IlcError(f'feedforward.{name} must be a number ({unit}), got {value!r}') from err
    if not (math.isfinite(v) and v > low):
        raise IlcError(f'feedforward.{name} must be a finite number > {low:g} ({unit}), got '
                       f'{value!r}')
    return v


def harmonics(period_steps: int, dt: float) -> np.ndarray:
    """Return the harmonics ``omega_m`` (rad/s) of a period of ``period_steps`` samples.

    ``m = 0 .. N // 2``: the frequencies of ``numpy.fft.rfft`` over one period.

    Examples
    --------
    >>> harmonics(4, 0.25) / (2 * np.pi)          # a 1 s period: 0, 1 and 2 Hz
    array([0., 1., 2.])
    """
    if isinstance(period_steps, bool) or not isinstance(period_steps, (int, np.integer)) \
            or period_steps < 2:
        raise IlcError(f'a learned period needs a whole number of steps >= 2, got '
                       f'{period_steps!r}')
    _check('period', dt, 's')
    return 2.0 * np.pi * np.fft.rfftfreq(int(period_steps), d=dt)


def robustness_filter(omega: np.ndarray, cutoff: float, order: int = 2) -> np.ndarray:
    """Return ``Q_m = 1 / (1 + (omega_m / omega_c)^(2n))`` of :mod:`this module <.ilc>`.

    ``cutoff`` ``omega_c / 2 pi`` in Hz.
    """
    fc = _check('cutoff', cutoff, 'Hz')
    return 1.0 / (1.0 + (np.asarray(omega) / (2.0 * np.pi * fc)) ** (2 * order))


#: Below this ``Q_m`` a harmonic is out of the learning's band: nothing is learned there (what
#: it would add is under 1% of what it learns, and the loop may vanish there).
BAND_EDGE = 1e-2


def learning_filter(kind: str, alpha: float, model: np.ndarray,
                    Q: Optional[np.ndarray] = None) -> np.ndarray:
    """Return ``L_l`` per harmonic: ``alpha / T^_m`` (``model``) or ``alpha`` (``gain``).

    ``model``: ``T^_m``, the model's complementary sensitivity at the harmonics (its
    length sets the result's).  ``Q``: the robustness filter; where ``Q_m`` <
    :data:`BAND_EDGE` the harmonic is out of band and ``L_l`` is 0 (a model that vanishes
    there, as a sampled loop does near Nyquist, need not be inverted).
    """
    a = _check('alpha', alpha, '')
    if kind not in LEARNING_FILTERS:
        raise IlcError(f'feedforward.learning must be one of {", ".join(LEARNING_FILTERS)}, '
                       f'got {kind!r}')
    T = np.asarray(model, dtype=complex)
    band = np.ones(T.shape, dtype=bool) if Q is None else np.asarray(Q) >= BAND_EDGE
    out = np.zeros(T.shape, dtype=complex)
    if kind == 'gain':
        out[band] = a
        return out
    if np.any(np.abs(T[band]) < 1e-9):
        raise IlcError('the model\'s complementary sensitivity vanishes at a harmonic in the '
                       'learning\'s band: model-based learning cannot invert it; lower '
                       'feedforward.cutoff or use feedforward.learning gain')
    out[band] = a / T[band]
    return out


@dataclass(frozen=True)
class IlcVerdict:
    """What (4) and (5) say of a learning law, on a loop ``T``."""

    #: ``rho`` of (4): the largest ``|Q (1 - L_l T)|`` over the harmonics.
    radius: float
    #: The harmonic (Hz) where it is largest.
    worst_frequency: float
    #: (5): the multiplicative model error every harmonic tolerates (model-based only;
    #: NaN for the gain-only filter, which has no model to be wrong).
    tolerated_error: float

    @property
    def convergent(self) -> bool:
        """Return whether (4) holds: the learning converges from any start."""
        return self.radius < 1.0

    def describe(self) -> str:
        """Return the verdict as one line."""
        state = 'convergent' if self.convergent else 'DIVERGENT'
        line = (f'learning {state}: rho = {self.radius:.3f} (at {self.worst_frequency:.4g} Hz; '
                'converges where < 1)')
        if math.isfinite(self.tolerated_error):
            line += f'; tolerates model errors up to {100 * self.tolerated_error:.0f} %'
        return line


def verdict(T: np.ndarray, learning: np.ndarray, Q: np.ndarray, omega: np.ndarray, *,
            alpha: Optional[float] = None) -> IlcVerdict:
    """Return the verdict of (4) on the loop ``T`` (per harmonic), and (5) given ``alpha``.

    Pass the model's ``T^`` for the verdict a user gets before running; the truth's ``T``
    says what will really happen (the simulator knows it).

    Examples
    --------
    >>> w = harmonics(8, 1e-3)
    >>> T = np.full(w.shape, 0.5 + 0j)                 # a loop at half its reference
    >>> v = verdict(T, learning_filter('model', 1.0, T), np.ones(w.shape), w, alpha=1.0)
    >>> round(v.radius, 12), v.convergent, round(v.tolerated_error, 3)
    (0.0, True, 1.0)
    """
    T = np.asarray(T, dtype=complex)
    factor = np.abs(np.asarray(Q) * (1.0 - np.asarray(learning) * T))
    i = int(np.argmax(factor))
    tolerated = math.nan
    if alpha is not None:
        with np.errstate(divide='ignore'):
            bound = (1.0 / np.asarray(Q, dtype=float) - abs(1.0 - alpha)) / alpha
        tolerated = float(np.min(bound))
    return IlcVerdict(float(factor[i]), float(omega[i] / (2.0 * np.pi)), tolerated)


class Learner:
    """Apply (2) period by period: the feedforward of the next period from this one's error.

    Examples
    --------
    >>> learner = Learner(np.ones(3, dtype=complex), np.ones(3), period_steps=4)
    >>> learner.feedforward                            # nothing learned yet
    array([0., 0., 0., 0.])
    >>> learner.learn(np.array([1.0, 0.0, -1.0, 0.0]))
    >>> learner.feedforward                            # Q = L_l = 1: v_1 = e_0
    array([ 1.,  0., -1.,  0.])
    """

    def __init__(self, learning: np.ndarray, Q: np.ndarray, period_steps: int) -> None:
        """Hold ``L_l`` and ``Q`` per harmonic of a period of ``period_steps`` samples."""
        n = int(period_steps)
        if np.shape(learning) != (n // 2 + 1,) or np.shape(Q) != (n // 2 + 1,):
            raise IlcError(f'a period of {n} steps has {n // 2 + 1} harmonics; the filters '
                           f'have {np.shape(learning)} and {np.shape(Q)}')
        self.learning = np.asarray(learning, dtype=complex)
        self.Q = np.asarray(Q, dtype=float)
        self.period_steps = n
        self._V = np.zeros(n // 2 + 1, dtype=complex)
        #: Periods learned from.
        self.periods = 0

    @property
    def feedforward(self) -> np.ndarray:
        """Return ``v_j``, the next period's feedforward, one value per step (m)."""
        return np.fft.irfft(self._V, n=self.period_steps)

    def learn(self, error: np.ndarray) -> None:
        """Take period ``j``'s error ``e_j = r - y_j`` (m, one per step); update ``v``."""
        e = np.asarray(error, dtype=float)
        if e.shape != (self.period_steps,):
            raise IlcError(f'a period\'s error has {self.period_steps} steps, got {e.shape}')
        if not np.all(np.isfinite(e)):
            raise IlcError('a period\'s error is not finite: nothing learned from it')
        self._V = self.Q * (self._V + self.learning * np.fft.rfft(e))
        self.periods += 1


def complementary_sensitivity(loop: Callable[[np.ndarray], np.ndarray], omega: np.ndarray,
                              dt: float) -> np.ndarray:
    """Return ``T = L / (1 + L)`` at ``z = exp(j omega dt)`` from ``loop(z)`` (``L(z)``)."""
    with np.errstate(divide='ignore', invalid='ignore'), warnings.catch_warnings():
        # python-control warns of the same pole at z = 1 (the integrator), handled below.
        warnings.filterwarnings('ignore', 'singular matrix in frequency response')
        L = np.asarray(loop(np.exp(1j * np.asarray(omega) * dt)), dtype=complex)
        T = L / (1.0 + L)
    # An integrator's pole at z = 1 makes L infinite at 0 Hz, where the loop follows: T = 1.
    return np.where(np.isfinite(L), T, 1.0 + 0j)
