"""The displacement sensor of thesis Figure 6.1: ``y = u + s + n``.

* ``s``: line noise at 60 Hz, "to simulate electromagnetic disturbances"
  (Section 6.1), ``s(t) = sum_h a_h sin(2 pi h f_line t + phi_h)`` with the
  fundamental amplitude and optional harmonics (m);
* ``n``: high-frequency noise "attributed to the sensing device": white
  Gaussian noise through a Butterworth high-pass at ``noise_corner`` (150 Hz by
  default, the corner of the thesis's ``W_n``), scaled so its stationary RMS is
  ``noise_rms`` (m);
* optional quantization to a resolution ``quantization`` (m).

Noise enters the published measurement only, never the plant state.  The
random stream is drawn in fixed blocks from ``numpy.random.default_rng(seed)``
so a run is reproducible sample for sample, whatever asks for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import List, Tuple

import numpy as np
from afm_stage_sim.errors import ModelError
from afm_stage_sim.plant.highpass import butterworth_highpass_sos, sosfilt

__all__ = ['SensorParameters', 'Sensor']

_BLOCK = 4096


def _nonnegative(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not np.isfinite(value) or value < 0:
        raise ModelError(f'sensor.{name} must be a finite number >= 0, got {value!r}')
    return float(value)


@dataclass(frozen=True)
class SensorParameters:
    """Sensor noise (SI units).

    Attributes
    ----------
    line_amplitude : float
        Amplitude of the 60 Hz component ``s`` (m).
    line_frequency : float
        Line frequency (Hz).
    line_phase : float
        Phase of the fundamental (rad).
    line_harmonics : tuple of float
        Amplitudes (m) of harmonics 2, 3, ... of the line frequency.
    noise_rms : float
        Stationary RMS of the high-frequency noise ``n`` (m).
    noise_corner : float
        High-pass corner of ``n`` (Hz).
    noise_order : int
        Butterworth order of the high-pass.
    quantization : float
        Resolution of the output (m); 0 for none.
    seed : int
        Seed of the noise stream.
    """

    line_amplitude: float = 0.0
    line_frequency: float = 60.0
    line_phase: float = 0.0
    line_harmonics: Tuple[float, ...] = field(default_factory=tuple)
    noise_rms: float = 0.0
    noise_corner: float = 150.0
    noise_order: int = 2
    quantization: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        """Validate ranges."""
        for name in ('line_amplitude', 'noise_rms', 'quantization', 'line_phase'):
            if name != 'line_phase':
                _nonnegative(name, getattr(self, name))
        if not np.isfinite(self.line_phase):
            raise ModelError(f'sensor.line_phase must be finite, got {self.line_phase!r}')
        for name in ('line_frequency', 'noise_corner'):
            value = _nonnegative(name, getattr(self, name))
            if value == 0:
                raise ModelError(f'sensor.{name} must be > 0 Hz, got {value!r}')
        for i, a in enumerate(self.line_harmonics):
            _nonnegative(f'line_harmonics[{i}]', a)
        if isinstance(self.noise_order, bool) or not isinstance(self.noise_order, int) or \
                not 1 <= self.noise_order <= 8:
            raise ModelError(f'sensor.noise_order must be an integer in 1..8, got '
                             f'{self.noise_order!r}')
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ModelError(f'sensor.seed must be an integer >= 0, got {self.seed!r}')

    def with_values(self, **changes) -> 'SensorParameters':
        """Return a copy with some fields changed (validated)."""
        return replace(self, **changes)


class Sensor:
    """Noise samples at a fixed sample period, one call per control step.

    Parameters
    ----------
    params : SensorParameters
    period : float
        Sample period (s); ``noise_corner`` must be below the Nyquist frequency.

    Examples
    --------
    >>> sensor = Sensor(SensorParameters(noise_rms=1e-8, seed=3), period=1e-4)
    >>> noise = [sensor.noise(k) for k in range(20000)]
    >>> round(float(np.std(noise)) / 1e-8, 1)
    1.0
    """

    def __init__(self, params: SensorParameters, period: float) -> None:
        if not period > 0:
            raise ModelError(f'sensor period must be > 0 s, got {period!r}')
        self.period = float(period)
        self._params = params
        self._rng = np.random.default_rng(params.seed)
        self._sos, self._white_scale = self._design(params)
        self._zi = np.zeros((self._sos.shape[0], 2))
        # A list: one item of it is read per step, faster than an array item.
        self._block: List[float] = []
        self._pos = 0
        self._set_line(params)

    def _design(self, p: SensorParameters):
        nyquist = 0.5 / self.period
        if p.noise_corner >= nyquist:
            raise ModelError(f'sensor.noise_corner = {p.noise_corner} Hz must be below the '
                             f'Nyquist frequency {nyquist} Hz of the control period')
        sos = butterworth_highpass_sos(p.noise_order, p.noise_corner, 1.0 / self.period)
        impulse = np.zeros(1 << 16)
        impulse[0] = 1.0
        gain = float(np.sqrt(np.sum(sosfilt(sos, impulse, np.zeros((sos.shape[0], 2)))[0] ** 2)))
        return sos, p.noise_rms / gain

    def _set_line(self, p: SensorParameters) -> None:
        amps = (p.line_amplitude,) + tuple(p.line_harmonics)
        self._line = [(a, 2.0 * np.pi * p.line_frequency * (h + 1), p.line_phase * (h + 1))
                      for h, a in enumerate(amps) if a > 0]

    @property
    def params(self) -> SensorParameters:
        """Return the current parameters."""
        return self._params

    def set_params(self, params: SensorParameters) -> None:
        """Change levels live; the random stream and filter state continue."""
        old = self._params
        if (params.noise_corner, params.noise_order) != (old.noise_corner, old.noise_order):
            self._sos, _ = self._design(params)
            self._zi = np.zeros((self._sos.shape[0], 2))
            self._block = []
            self._pos = 0
        _, self._white_scale = self._design(params)
        self._params = params
        self._set_line(params)

    def _next_filtered_unit(self) -> float:
        if self._pos >= len(self._block):
            white = self._rng.standard_normal(_BLOCK)
            block, self._zi = sosfilt(self._sos, white, self._zi)
            self._block = block.tolist()
            self._pos = 0
        value = self._block[self._pos]
        self._pos += 1
        return value

    @property
    def white_scale(self) -> float:
        """Return the factor (m) from the filtered unit stream to ``n``."""
        return self._white_scale

    @property
    def line_components(self) -> np.ndarray:
        """Return the line noise as rows ``(amplitude m, omega rad/s, phase rad)``."""
        return np.array(self._line, dtype=float).reshape(-1, 3)

    def upcoming_units(self, count: int) -> np.ndarray:
        """Return the next ``count`` filtered unit samples without consuming them.

        What :meth:`noise` will scale for the next ``count`` steps, for a
        compiled loop that makes the noise itself; :meth:`skip_units` then
        consumes what it used.  Blocks are drawn as :meth:`noise` draws them, so
        the stream is the same sample for sample.
        """
        while len(self._block) - self._pos < count:
            white = self._rng.standard_normal(_BLOCK)
            block, self._zi = sosfilt(self._sos, white, self._zi)
            if self._pos:
                del self._block[:self._pos]
                self._pos = 0
            self._block.extend(block.tolist())
        return np.array(self._block[self._pos:self._pos + count])

    def skip_units(self, count: int) -> None:
        """Consume ``count`` samples of the stream (after :meth:`upcoming_units`)."""
        if not 0 <= count <= len(self._block) - self._pos:
            raise ModelError(f'cannot skip {count} noise samples: {len(self._block) - self._pos} '
                             'are drawn')
        self._pos += count

    def noise(self, step: int) -> float:
        """Return ``s + n`` (m) for control step ``step`` (time ``step * period``)."""
        t = step * self.period
        s = 0.0
        for amp, omega, phase in self._line:
            s += amp * math.sin(omega * t + phase)
        # The stream advances every step, even at zero RMS, so changing the level
        # live does not shift later samples.
        return s + self._white_scale * self._next_filtered_unit()

    def measure(self, displacement: float, step: int) -> float:
        """Return the measurement ``y = u + s + n`` (quantized if configured)."""
        y = displacement + self.noise(step)
        q = self._params.quantization
        return q * round(y / q) if q > 0 else y
