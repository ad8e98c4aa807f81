"""The H2/H-infinity design's weights (Section 6.1) and design plant (3.64), as plain data.

:class:`Weights` holds the six weights of the generalized plant (6.1)-(6.4),
:class:`PlantParameters` the lumped-rod plant ``m u'' + c u' + k u = gamma_r P``.
They live apart from :mod:`afm_controllers.design.robust` so that the parameter schemas
take their defaults from them (one source for each default) without importing
python-control, which only :meth:`BandPass.system` and
:meth:`Butterworth.system` load.

Examples
--------
>>> Weights().Wd.gain, PlantParameters().k
(0.03, 30000000.0)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from afm_controllers.errors import DesignError

if TYPE_CHECKING:
    import control

__all__ = ['BandPass', 'Butterworth', 'Weights', 'PlantParameters']


@dataclass(frozen=True)
class BandPass:
    """Chebyshev type-I band-pass weight: ``order`` poles between ``low`` and ``high`` Hz."""

    order: int = 6
    low: float = 55.0
    high: float = 65.0
    ripple_db: float = 1.0
    gain: float = 1.0

    def system(self) -> 'control.StateSpace':
        """Return the weight as a continuous state-space system."""
        if self.order % 2 or self.order < 2:
            raise DesignError(f'band-pass weight order must be even and >= 2, got {self.order}')
        if not 0 < self.low < self.high:
            raise DesignError(f'band-pass weight needs 0 < low < high Hz, got {self.low}, '
                              f'{self.high}')
        import control
        from scipy import signal
        b, a = signal.cheby1(self.order // 2, self.ripple_db,
                             [2 * np.pi * self.low, 2 * np.pi * self.high], 'bandpass',
                             analog=True)
        return control.ss(control.tf(self.gain * b, a))


@dataclass(frozen=True)
class Butterworth:
    """Butterworth weight: ``kind`` 'lowpass' or 'highpass' at ``corner`` Hz."""

    order: int = 2
    corner: float = 150.0
    kind: str = 'highpass'
    gain: float = 1.0

    def system(self) -> 'control.StateSpace':
        """Return the weight as a continuous state-space system."""
        if self.kind not in ('lowpass', 'highpass') or self.order < 1 or self.corner <= 0:
            raise DesignError(f'Butterworth weight needs kind lowpass|highpass, order >= 1 and '
                              f'corner > 0 Hz; got {self.kind}, {self.order}, {self.corner}')
        import control
        from scipy import signal
        b, a = signal.butter(self.order, 2 * np.pi * self.corner, self.kind, analog=True)
        return control.ss(control.tf(self.gain * b, a))


@dataclass(frozen=True)
class Weights:
    """The six weights of Section 6.1, in the design's units.

    The design weighs lengths (``r``, ``n``, ``s``, ``e``) in micrometres
    (``length_scale``) and the command ``u`` and disturbance ``d`` in C/m^2.
    The thesis's problem in these units is ``W_u = 5`` and a ``W_d`` gain of
    ``1e-6`` (its ``W_u = 5e-6`` in SI, with every length weight scaled alike);
    on this stage that design is stable only for plant gains of about 0.9-1.2,
    far inside what the hysteresis presents.  The defaults keep the thesis's
    shapes and choose ``W_u = 1`` and a ``W_d`` gain of ``0.03`` by the
    robustness criterion of :mod:`afm_controllers.design.margins`: open-loop stable
    controllers whose sampled loops stay stable over the hysteresis's
    small-signal gain span even without an inverse filter.  ``W_n``'s corner is
    50 Hz instead of 150 Hz: the sensor noise is weighted from below the 60 Hz
    line, so the controller rolls off past the loop's bandwidth and the loop keeps
    its damping against the hysteresis's lag; with 150 Hz both designs limit-cycle
    at about 80 Hz without an inverse filter (the describing-function verdict,
    :mod:`afm_controllers.design.describing`; ``docs/closed_loop.md``).
    """

    Ws: BandPass = BandPass(6, 55.0, 65.0)
    Wn: Butterworth = Butterworth(2, 50.0, 'highpass')
    Wr: BandPass = BandPass(6, 0.125, 0.375)
    Wd: Butterworth = Butterworth(2, 10.0, 'lowpass', 0.03)
    gamma_e: float = 10.0
    eps_e: float = 1e-8
    Wu: float = 1.0


@dataclass(frozen=True)
class PlantParameters:
    """Lumped-rod design plant ``m u'' + c u' + k u = gamma_r P`` (SI)."""

    m: float = 0.0505
    c: float = 123.0
    k: float = 3.0e7
    gamma_r: float = 3243.0

    @classmethod
    def from_rod(cls, rod) -> 'PlantParameters':
        """Return the plant of an :class:`afm_stage_sim.plant.rod.RodParameters`."""
        m, c, k, g = rod.lumped
        return cls(m, c, k, g)
