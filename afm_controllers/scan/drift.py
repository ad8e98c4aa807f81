"""Thermal drift of the tip over the sample, and the sample's tilt.

**Drift.**  A real frame drifts: the tip moves over the sample by nanometres a second
(thermal expansion of the head and the stage), laterally and in height, partly steadily
and partly at random.  At step ``k`` (time ``t_k = k T``)::

    d(t) = v t + w(t)

per axis (``x``, ``y``: the tip's position on the sample; ``z``: the surface's height
under it), ``v`` the steady rate (``drift.x``, ``drift.y``, ``drift.z``, m/s) and ``w`` a
random walk (a Wiener process, ``E[w(t)^2] = sigma^2 t``, ``sigma`` = ``drift.walk``
laterally and ``drift.walk_z`` in height, m/sqrt(s)) drawn from ``drift.seed`` at the
knots ``t = 0, tau, 2 tau, ...`` (``tau`` = :data:`WALK_STEP`: drift is slow) and
interpolated linearly between them.  ``d`` is a function of ``k`` alone, so the scanner
node asking for one step and the offline engine for a block get the same numbers.

**Tilt.**  A sample mounted at a slant adds the plane ``s_x (x - W/2) + s_y (y - L/2)``
(``tilt.x``, ``tilt.y``, m/m; about its centre) to its heights: the sample really is
tilted, so the undistorted image shows it too; the metrics level it
(:mod:`afm_controllers.scan.image_metrics`).  It is added after the tip's dilation, which
a plane of slope ``s`` changes by ``O(R s^2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Tuple

import numpy as np

from afm_controllers.errors import ScanError

__all__ = ['WALK_STEP', 'Drift', 'drift_from', 'tilt_from']

#: Knot spacing of the random walk (s).
WALK_STEP = 0.01


@dataclass(frozen=True)
class Drift:
    """The drift ``d(t) = v t + w(t)`` of the tip over the sample (see the module).

    ``rate = (v_x, v_y, v_z)`` (m/s), ``walk = (sigma_xy, sigma_z)`` (m/sqrt(s)),
    ``duration`` (s) the time the walk is drawn over.

    Examples
    --------
    >>> d = Drift(rate=(1e-9, 0.0, -2e-9), duration=10.0)
    >>> [float(v) for v in d.at(np.array([5.0]))[0]], float(d.at(np.array([5.0]))[2][0])
    ([5e-09], -1e-08)
    """

    rate: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    walk: Tuple[float, float] = (0.0, 0.0)
    seed: int = 5
    duration: float = 0.0
    _knots: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Check the rates and draw the walk's knots."""
        for name, value in zip(('drift.x', 'drift.y', 'drift.z'), self.rate):
            if not math.isfinite(value):
                raise ScanError(f'{name} must be a finite rate (m/s), got {value!r}')
        for name, value in zip(('drift.walk', 'drift.walk_z'), self.walk):
            if not (math.isfinite(value) and value >= 0):
                raise ScanError(f'{name} must be >= 0 (m/sqrt(s)), got {value!r}')
        if self.walk[0] > 0 or self.walk[1] > 0:
            n = int(math.ceil(max(self.duration, 0.0) / WALK_STEP)) + 2
            steps = np.random.default_rng(self.seed).standard_normal((3, n - 1))
            sigma = np.array([self.walk[0], self.walk[0], self.walk[1]])[:, None]
            knots = np.concatenate([np.zeros((3, 1)),
                                    np.cumsum(sigma * math.sqrt(WALK_STEP) * steps, axis=1)],
                                   axis=1)
            object.__setattr__(self, '_knots', knots)

    @property
    def none(self) -> bool:
        """Return whether there is no drift at all."""
        return not any(self.rate) and self._knots is None

    def at(self, t: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(d_x, d_y, d_z)`` (m) at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        out = [v * t for v in self.rate]
        if self._knots is not None:
            grid = np.arange(self._knots.shape[1]) * WALK_STEP
            out = [o + np.interp(t, grid, knots) for o, knots in zip(out, self._knots)]
        return out[0], out[1], out[2]

    def describe(self) -> str:
        """Return one line: the rates and the walk, in nm/s and nm/sqrt(s)."""
        if self.none:
            return 'none'
        v = ', '.join(f'{a} {r * 1e9:g} nm/s' for a, r in zip('xyz', self.rate))
        return (f'{v}; random walk {self.walk[0] * 1e9:g} nm/sqrt(s) laterally, '
                f'{self.walk[1] * 1e9:g} in z (seed {self.seed})')


def drift_from(params: Mapping[str, Any], duration: float) -> Drift:
    """Build the drift of the ``drift.*`` parameters over a scan of ``duration`` s."""
    return Drift(rate=(float(params.get('drift.x', 0.0)), float(params.get('drift.y', 0.0)),
                       float(params.get('drift.z', 0.0))),
                 walk=(float(params.get('drift.walk', 0.0)),
                       float(params.get('drift.walk_z', 0.0))),
                 seed=int(params.get('drift.seed', 5)), duration=duration)


def tilt_from(params: Mapping[str, Any]) -> Tuple[float, float]:
    """Return the sample's tilt ``(s_x, s_y)`` (m/m) of the ``tilt.*`` parameters."""
    return float(params.get('tilt.x', 0.0)), float(params.get('tilt.y', 0.0))
