"""Reference trajectories ``r(t)`` (m) of thesis Chapters 5-7.

* ``crcs``: the constant-ramp-constant-sine reference of Sections 5.2 and 6.2:
  ``r0`` until ``t1``, a ramp to ``r1`` until ``t2``, ``r1`` until ``t3``, then
  ``r1 + amplitude sin(2 pi f (t - t3))``;
* ``triangle`` (Chapter 7): ``offset + amplitude tri(f t)``, 0..1..0 per period;
* ``sine``, ``step`` (``offset`` before ``t1``, ``offset + amplitude`` after),
  ``csv`` (columns ``t,r``, linear, last value held).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from afm_controllers.errors import ControllerError

__all__ = ['REFERENCE_KINDS', 'Reference']

REFERENCE_KINDS = ('crcs', 'triangle', 'sine', 'step', 'csv')


@dataclass(frozen=True)
class Reference:
    """A reference trajectory; call it with a time in s to get metres.

    Examples
    --------
    >>> r = Reference('crcs', r0=0.0, r1=10e-6, t1=0.1, t2=0.2, t3=0.3, amplitude=5e-6,
    ...               frequency=1.0)
    >>> [round(r(t) * 1e6, 3) for t in (0.05, 0.15, 0.25, 0.55)]
    [0.0, 5.0, 10.0, 15.0]
    """

    kind: str = 'crcs'
    r0: float = 0.0
    r1: float = 10.0e-6
    t1: float = 0.1
    t2: float = 0.3
    t3: float = 0.5
    amplitude: float = 5.0e-6
    frequency: float = 1.0
    offset: float = 0.0
    csv_path: str = ''

    def __post_init__(self) -> None:
        """Validate; load the CSV."""
        if self.kind not in REFERENCE_KINDS:
            raise ControllerError(f'unknown reference {self.kind!r}; choose one of '
                                  f'{", ".join(REFERENCE_KINDS)}')
        for name in ('r0', 'r1', 't1', 't2', 't3', 'amplitude', 'frequency', 'offset'):
            if not math.isfinite(getattr(self, name)):
                raise ControllerError(f'reference.{name} must be finite')
        if not 0 <= self.t1 <= self.t2 <= self.t3:
            raise ControllerError('reference times must satisfy 0 <= t1 <= t2 <= t3 (s)')
        if self.frequency <= 0:
            raise ControllerError('reference.frequency must be > 0 Hz')
        if self.kind == 'csv':
            from afm_stage_sim.io.samples import read_columns
            data = read_columns(self.csv_path, ('t', 'r'))
            object.__setattr__(self, '_table', (data['t'], data['r']))

    def __call__(self, t: float) -> float:
        """Return ``r(t)`` in m."""
        k = self.kind
        if k == 'crcs':
            if t < self.t1:
                return self.r0
            if t < self.t2:
                return self.r0 + (self.r1 - self.r0) * (t - self.t1) / (self.t2 - self.t1)
            if t < self.t3:
                return self.r1
            return self.r1 + self.amplitude * math.sin(2.0 * math.pi * self.frequency *
                                                       (t - self.t3))
        if k == 'triangle':
            phase = (t * self.frequency) % 1.0
            return self.offset + self.amplitude * (1.0 - abs(2.0 * phase - 1.0))
        if k == 'sine':
            return self.offset + self.amplitude * math.sin(2.0 * math.pi * self.frequency * t)
        if k == 'step':
            return self.offset + (self.amplitude if t >= self.t1 else 0.0)
        tt, rr = self._table  # type: ignore[attr-defined]
        return float(np.interp(t, tt, rr))

    def sample(self, times: np.ndarray) -> np.ndarray:
        """Return ``r`` at each time (m)."""
        return np.array([self(float(t)) for t in times])
