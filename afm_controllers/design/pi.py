"""On/off, P and PI control laws of thesis Section 5.1, in discrete time.

* on/off (5.1): ``u = u_min`` for ``e < 0``, ``u_max`` for ``e > 0``;
* P (5.2)-(5.4): ``u_0 + K_c e`` inside the band ``|e| < e_0``, ``u_min`` /
  ``u_max`` outside, continuous when ``u_min = u_0 - K_c e_0`` and
  ``u_max = u_0 + K_c e_0``;
* PI (5.6)-(5.7): ``K_c (e + (1/T_i) int e dt)`` inside the band, with the
  integral ``u_I = (K_c/T_i) int e dt`` in place of ``u_0`` (5.7).

``e = r - y`` is the tracking error (m) and ``u`` the command in polarization
units (C/m^2) that the inverse filter turns into a field.  Beyond the thesis:

* anti-windup by clamping: the integral grows only until the output meets
  ``u_min``/``u_max`` and is frozen while the error is outside the band, so it
  never runs away while the output is saturated;
* bumpless gain changes: :meth:`PIController.set_gains` re-bases ``u_I`` so
  the next output continues from the last one.

The integral uses the backward rectangle rule at the control period ``dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Optional, Tuple

from afm_controllers.errors import ControllerError

if TYPE_CHECKING:
    import control
    import numpy as np

    from afm_controllers.design.margins import LoopMargins

__all__ = ['PIGains', 'PIController', 'LAWS']

#: Control laws of :class:`PIController`.
LAWS = ('pi', 'p', 'onoff')


def _finite(name: str, value: float, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value) or (positive and value <= 0):
        raise ControllerError(f'{name} must be a finite number{" > 0" if positive else ""}, '
                              f'got {value!r}')
    return float(value)


@dataclass(frozen=True)
class PIGains:
    """Gains and limits of (5.1)-(5.7).

    Defaults are tuned for the default stage (not the thesis's values, which
    are in its own units): ``K_c = 300`` keeps the loop gain at the 3.9 kHz rod
    resonance (amplified 10x by its 0.05 damping ratio) below 0.35, and
    ``T_i = 1e-4 s`` puts the integral crossover near 50 Hz.  ``e_0 = 1e-4 m``
    is beyond the stage's travel, so the band only matters if narrowed.

    Attributes
    ----------
    law : {'pi', 'p', 'onoff'}
    Kc : float
        Proportional gain ``K_c`` (C/m^2 per m).
    Ti : float
        Reset time ``T_i`` (s).
    e0 : float
        Half-width of the proportional band ``e_0`` (m).
    u0 : float
        P law: output at zero error ``u_0`` (C/m^2); PI: initial integral.
    u_min, u_max : float
        Output limits (C/m^2).
    """

    law: str = 'pi'
    Kc: float = 300.0
    Ti: float = 1.0e-4
    e0: float = 1.0e-4
    u0: float = 0.0
    u_min: float = -0.37
    u_max: float = 0.37

    def __post_init__(self) -> None:
        """Validate ranges."""
        if self.law not in LAWS:
            raise ControllerError(f"unknown controller law {self.law!r}; choose one of "
                                  f"{', '.join(LAWS)}")
        _finite('Kc', self.Kc, positive=True)
        _finite('Ti', self.Ti, positive=True)
        _finite('e0', self.e0, positive=True)
        _finite('u0', self.u0)
        if not _finite('u_min', self.u_min) < _finite('u_max', self.u_max):
            raise ControllerError(f'u_min = {self.u_min} must be below u_max = {self.u_max}')

    def with_values(self, **changes) -> 'PIGains':
        """Return a copy with some fields changed (validated)."""
        return replace(self, **changes)


class PIController:
    """Discrete-time on/off, P or PI controller.

    Examples
    --------
    >>> pi = PIController(PIGains(Kc=1e3, Ti=1e-3), dt=1e-4)
    >>> round(pi.step(1e-6), 6)         # K_c (e + dt/T_i e) = 1e3 * 1.1e-6
    0.0011
    """

    def __init__(self, gains: PIGains, dt: float) -> None:
        self.dt = _finite('dt', dt, positive=True)
        self.gains = gains
        self.integral = gains.u0          # u_I of (5.7), in C/m^2
        self.output = gains.u0
        self.saturated_steps = 0
        #: The sampled loop's margins on the design plant, when the maker computed them.
        self.margins: Optional['LoopMargins'] = None

    def linear_law(self) -> Optional['control.StateSpace']:
        """Return the law inside its band and limits as a discrete system (``None``: on/off).

        PI: ``I_k = I_{k-1} + K_c dt/T_i e_k``, ``u_k = I_k + K_c e_k``, i.e. the
        state ``I_{k-1}`` with ``A = 1``, ``B = K_c dt/T_i``, ``C = 1``,
        ``D = K_c (1 + dt/T_i)``; P: the gain ``K_c``.
        """
        import control
        law = self.law_matrices()
        if law is None:
            return None
        if law[0].size == 0:
            return control.ss([], [], [], law[3], self.dt)
        return control.ss(*law, self.dt)

    def law_matrices(self) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Return :meth:`linear_law`'s ``(A, B, C, D)`` (``None``: on/off), no python-control."""
        import numpy as np
        g = self.gains
        if g.law == 'onoff':
            return None
        if g.law == 'p':
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[g.Kc]])
        a = g.Kc * self.dt / g.Ti
        return np.array([[1.0]]), np.array([[a]]), np.array([[1.0]]), np.array([[g.Kc + a]])

    def reset(self) -> None:
        """Clear the integral to ``u0``."""
        self.integral = self.gains.u0
        self.output = self.gains.u0
        self.saturated_steps = 0

    def set_gains(self, gains: PIGains) -> None:
        """Switch gains bumplessly: the next output continues from the last one."""
        old = self.gains
        self.gains = gains
        if gains.law == 'pi' and old.law == 'pi':
            # Keep u = u_I + K_c e continuous for the error that produced it.
            last_e = (self.output - self.integral) / old.Kc
            self.integral = self.output - gains.Kc * last_e
        elif gains.law == 'pi':
            self.integral = self.output

    def match_output(self, u: float, error: float = 0.0) -> None:
        """Set ``u_I`` so the next :meth:`step` with ``error`` returns ``u`` (bumpless switch-in).

        ``u_k = u_I + K_c (1 + dt/T_i) e_k`` inside the limits, so
        ``u_I = u - K_c (1 + dt/T_i) e``; P and on/off hold no state to set.
        """
        g = self.gains
        self.output = u
        if g.law == 'pi':
            self.integral = u - g.Kc * (1.0 + self.dt / g.Ti) * error

    def step(self, error: float) -> float:
        """Return the command ``u_k`` (C/m^2) for the error ``e_k = r_k - y_k`` (m)."""
        e = float(error)
        if not math.isfinite(e):
            raise ControllerError(f'tracking error must be finite, got {error!r}')
        g = self.gains
        if g.law == 'onoff':
            u = g.u_max if e > 0 else g.u_min if e < 0 else self.output
        elif e >= g.e0:
            u = g.u_max
        elif e <= -g.e0:
            u = g.u_min
        elif g.law == 'p':
            u = min(max(g.u0 + g.Kc * e, g.u_min), g.u_max)
        else:
            candidate = self.integral + g.Kc * self.dt / g.Ti * e
            # Anti-windup: integrate only up to where the output meets its limit.
            if e > 0 and candidate + g.Kc * e > g.u_max:
                candidate = max(self.integral, g.u_max - g.Kc * e)
            elif e < 0 and candidate + g.Kc * e < g.u_min:
                candidate = min(self.integral, g.u_min - g.Kc * e)
            self.integral = candidate
            u = min(max(self.integral + g.Kc * e, g.u_min), g.u_max)
        if u in (g.u_min, g.u_max):
            self.saturated_steps += 1
        self.output = u
        return u
