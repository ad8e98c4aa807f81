"""Field waveforms of the thesis's experiments (V/m versus s).

:func:`loop_family` builds the excitation of Figure 4.1 (PZT5H at 0.2 Hz):
a symmetric major loop, a Rayleigh (small symmetric) loop and five biased
minor loops.  The thesis shows the data but not the program; the choice here
(documented, reproducible) is: every loop starts and ends at ``E = 0``, is a
cosine-shaped excursion at ``frequency``, the Rayleigh loop has amplitude
``0.3 E_max``, and the five minor loops, each entered from negative saturation,
have half-width ``0.3 E_max`` and centres ``0, 0.1, 0.2, 0.3, 0.4`` of
``E_max`` (nested, positively biased, reaching into the switching region).
"""

from __future__ import annotations

from typing import List, Tuple

import numpy as np

__all__ = ['sine', 'loop_family']


def sine(amplitude: float, frequency: float, periods: float, rate: float,
         bias: float = 0.0) -> Tuple[np.ndarray, np.ndarray]:
    """``E(t) = bias + amplitude sin(2 pi f t)`` sampled at ``rate`` Hz."""
    t = np.arange(int(round(periods * rate / frequency)) + 1) / rate
    return t, bias + amplitude * np.sin(2.0 * np.pi * frequency * t)


def loop_family(E_max: float = 2.5e6, frequency: float = 0.2,
                samples_per_period: int = 1000) -> Tuple[np.ndarray, np.ndarray, List[slice]]:
    """Field history of Figure 4.1; returns ``t`` (s), ``E`` (V/m) and one slice per loop.

    The slices select, in order: major loop, Rayleigh loop, minor loops 1-5
    (each its closing period, after the history that precedes it).
    """
    rate = samples_per_period * frequency
    pieces: List[np.ndarray] = []
    loops: List[slice] = []
    n = 0

    def add(segment: np.ndarray, record: bool) -> None:
        nonlocal n
        pieces.append(segment)
        if record:
            loops.append(slice(n, n + segment.size))
        n += segment.size

    phase = np.arange(samples_per_period) / samples_per_period
    major = E_max * np.sin(2.0 * np.pi * phase)
    add(major, False)                        # first cycle from the depoled state
    add(major, True)                         # the closed major loop
    add(0.3 * E_max * np.sin(2.0 * np.pi * phase), True)
    quarter = samples_per_period // 4
    half_width = 0.3 * E_max
    for centre in (0.0, 0.1, 0.2, 0.3, 0.4):
        # From negative saturation up to the loop's lower end, one closed
        # cosine loop between lo and lo + 2 half_width, then back to 0.
        lo = (centre - 0.3) * E_max
        add(np.linspace(0.0, -E_max, quarter, endpoint=False), False)
        add(np.linspace(-E_max, lo, quarter, endpoint=False), False)
        add(lo + half_width * (1.0 - np.cos(2.0 * np.pi * phase)), True)
        add(np.linspace(lo, 0.0, quarter, endpoint=False), False)
    E = np.concatenate(pieces + [np.zeros(1)])
    t = np.arange(E.size) / rate
    return t, E, loops


#: Waveform kinds of :class:`FieldWaveform`.
WAVEFORM_KINDS = ('triangle', 'sine', 'loop_family', 'csv', 'constant')


class FieldWaveform:
    """A field waveform ``E(t)`` (V/m) of one of :data:`WAVEFORM_KINDS`.

    * ``triangle``: ``offset + amplitude * tri(f t)``, rising from 0 to 1 and back
      each period: the 0..E_max triangles of thesis Chapter 7 at 0.279, 2.79,
      27.9 Hz;
    * ``sine``: ``offset + amplitude * sin(2 pi f t)``;
    * ``loop_family``: :func:`loop_family` with ``E_max = amplitude`` at ``f``;
    * ``csv``: columns ``t,E`` of ``csv_path``, linear between rows, the last
      value held after the end;
    * ``constant``: ``offset``.

    After ``duration`` seconds (if > 0) the waveform returns ``offset``.

    Examples
    --------
    >>> w = FieldWaveform('triangle', amplitude=2e6, frequency=1.0)
    >>> [w(t) for t in (0.0, 0.25, 0.5, 1.0)]
    [0.0, 1000000.0, 2000000.0, 0.0]
    """

    def __init__(self, kind: str, *, amplitude: float = 0.0, frequency: float = 1.0,
                 offset: float = 0.0, duration: float = 0.0, csv_path: str = '') -> None:
        if kind not in WAVEFORM_KINDS:
            raise ValueError(f'unknown waveform {kind!r}; choose one of '
                             f'{", ".join(WAVEFORM_KINDS)}')
        if not np.isfinite(amplitude) or not np.isfinite(offset) or not frequency > 0:
            raise ValueError('waveform amplitude and offset must be finite and frequency > 0 Hz')
        self.kind = kind
        self.amplitude = float(amplitude)
        self.frequency = float(frequency)
        self.offset = float(offset)
        self.duration = float(duration)
        self._table = None
        if kind == 'loop_family':
            t, E, _ = loop_family(E_max=self.amplitude, frequency=self.frequency,
                                  samples_per_period=4000)
            self._table = (t, E)
        elif kind == 'csv':
            from afm_stage_sim.io.samples import read_columns
            data = read_columns(csv_path, ('t', 'E'))
            if np.any(np.diff(data['t']) <= 0):
                raise ValueError(f'{csv_path}: column t must increase strictly')
            self._table = (data['t'], data['E'])

    def __call__(self, t: float) -> float:
        """Return ``E(t)`` (V/m) at time ``t`` (s)."""
        if self.duration > 0 and t >= self.duration:
            return self.offset
        if self.kind == 'triangle':
            phase = (t * self.frequency) % 1.0
            return self.offset + self.amplitude * (1.0 - abs(2.0 * phase - 1.0))
        if self.kind == 'sine':
            return self.offset + self.amplitude * float(np.sin(2.0 * np.pi * self.frequency * t))
        if self.kind == 'constant':
            return self.offset
        assert self._table is not None
        tt, ee = self._table
        return float(np.interp(t, tt, ee))

    def sample(self, times: np.ndarray) -> np.ndarray:
        """Return ``E`` at each of ``times`` (s)."""
        return np.array([self(float(t)) for t in times])
