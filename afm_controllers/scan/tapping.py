"""The cantilever in tapping (amplitude-modulation) mode: its amplitude and phase over a sample.

The lever is a driven oscillator (Garcia and Perez, Surf. Sci. Rep. 47, 2002, eq. 2)

    m z'' + (m omega_0 / Q) z' + k_c z = F_0 cos(omega t) + F_ts(d),        (1)

``z`` the tip's deflection, ``omega_0 = 2 pi f_0``, ``m = k_c / omega_0^2``, driven at
resonance, ``omega = omega_0``; free, it oscillates at ``A_0 = Q F_0 / k_c`` (2) with the
phase lag ``phi = 90 deg``.  ``d = D + z`` is the tip-sample distance, ``D`` the gap between
the lever's rest position and the surface under the tip.  The tip-sample force is DMT's
(3): out of contact the van der Waals attraction ``-H R / (6 d^2)`` (``d >= a_0``); in
contact ``-H R / (6 a_0^2) + (4/3) E* sqrt(R) (a_0 - d)^(3/2)``.

Integrating (1) at ``f_0`` = 300 kHz for a whole image is out of reach (some 10^9 steps), so
the z loop sees the amplitude's slow dynamics, the envelope (:class:`Envelope`):

* **on the surface** the amplitude is held at ``A_ss(D) = min(A_0, D)`` (4), the hard-wall
  limit of the amplitude-distance curve (the indentation and the attraction change it by
  0.1% for the default lever, tested against (1)).  Not modelled: a sudden step up knocks
  the lever out of phase with its drive, and the amplitude collapses below the gap before
  it recovers over ``tau`` (integrated: free at 20 nm onto a 16 nm gap, the amplitude falls
  to 4 nm within ``tau`` and is back at 14 nm after ``2 tau``);
* **lifted off**, the amplitude grows back as a free oscillator's,
  ``dA/dt = (A_0 - A) / tau``, ``tau = 2 Q / omega_0`` (5) -- the slow direction, the
  parachuting of tapping mode (Sulchek et al., Rev. Sci. Instrum. 71, 2000);
* the **detector** (:class:`Detector`): the instrument's RMS or lock-in amplitude, its
  output a first-order low-pass of the amplitude at its bandwidth ``f_d``,
  ``a_{k+1} = a_k + (1 - exp(-2 pi f_d T)) (A_k - a_k)`` (7), plus white noise;
* the **phase** from the energy the tip dissipates per tap, ``E_dis`` (Cleveland et al.,
  Appl. Phys. Lett. 72, 1998, eq. 3): ``sin(phi) = A / A_0 + Q E_dis / (pi k_c A A_0)`` (6);
  a conservative contact gives ``sin(phi) = A / A_0``.

In the scan (:class:`TappingCantilever`, :func:`tapping_step`) the lever's rest position
is the tube's free end, ``z_k + z_a`` (``cantilever.approach``) above the sample's zero
level, so the gap under the tip at its true position is ``D_k = z_k + z_a - h_k``.  Each
z-loop period the envelope steps (4)-(5), the detector (7) reads it, and the z
controller answers ``e_k = A_sp - a_k`` (``controller.error_sign`` 1: a step up lowers
the amplitude and must retract the tube, ``z`` rising with ``e``), ``A_sp = r_sp A_0``
(``tapping.setpoint``, the ratio).  Where the loop keeps up ``D_k = A_sp`` and the height
image ``z_k + z_a - A_sp`` is the sample.  Two states are flagged: **free** when the
grown amplitude falls short of the gap (the tip no longer taps: lost contact after a step
down, the lever ringing up with ``tau`` while the tube descends only as fast as the
error ``A_sp - A_0`` drives it: the parachuting of tapping mode), and **pinned** when the
gap is closed (``D_k <= 0``: the tip pressed into the sample, the amplitude 0, the error
stuck at ``A_sp`` whatever the step's height).  The phase image is (6) at the detector's
reading, with ``E_dis`` (``tapping.dissipation``) while the tip taps.

:func:`integrate` solves (1) with (3) (``scipy.integrate.solve_ivp``) and
:func:`lock_in` demodulates its deflection as the instrument's lock-in does: the two are
the reference the envelope is tested against (``test/test_tapping.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Dict, Mapping, Tuple

import numpy as np

from afm_controllers.errors import ScanError

__all__ = ['Lever', 'Envelope', 'Detector', 'TappingCantilever', 'tapping_step', 'tip_force',
           'integrate', 'lock_in']


@dataclass(frozen=True)
class Lever:
    """A tapping-mode lever and the tip-sample force it meets.

    Examples
    --------
    >>> lever = Lever()
    >>> round(lever.time_constant * 1e3, 3)              # tau = 2 Q / omega_0, ms
    0.424
    >>> lever.steady_amplitude(np.array([10e-9, 30e-9])) * 1e9
    array([10., 20.])
    """

    #: ``f_0``, Hz.
    frequency: float = 300e3
    #: ``Q``.
    quality: float = 400.0
    #: ``k_c``, N/m.
    spring_constant: float = 40.0
    #: ``A_0``, the free amplitude, m.
    free_amplitude: float = 20e-9
    #: ``R``, the tip radius of the force (3), m.
    tip_radius: float = 10e-9
    #: ``E*``, the effective tip-sample modulus, Pa.
    modulus: float = 100e9
    #: ``H``, the Hamaker constant, J.
    hamaker: float = 1e-19
    #: ``a_0``, the intermolecular distance, m.
    contact_distance: float = 0.165e-9

    def __post_init__(self) -> None:
        """Refuse a lever that cannot oscillate, naming the parameter."""
        for name, unit in (('frequency', 'Hz'), ('quality', ''), ('spring_constant', 'N/m'),
                           ('free_amplitude', 'm'), ('tip_radius', 'm'), ('modulus', 'Pa'),
                           ('contact_distance', 'm')):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ScanError(f'tapping.{name} must be a positive finite number '
                                f'{unit}, got {value!r}'.replace(' ,', ','))
        if not (math.isfinite(self.hamaker) and self.hamaker >= 0):
            raise ScanError(f'tapping.hamaker must be >= 0 J, got {self.hamaker!r}')
        if self.quality < 1.0:
            raise ScanError(f'tapping.quality must be >= 1 (a lever that rings), got '
                            f'{self.quality!r}')

    @property
    def omega(self) -> float:
        """Return ``omega_0`` (rad/s)."""
        return 2.0 * math.pi * self.frequency

    @property
    def mass(self) -> float:
        """Return the effective mass ``k_c / omega_0^2`` (kg)."""
        return self.spring_constant / self.omega ** 2

    @property
    def drive_force(self) -> float:
        """Return ``F_0 = k_c A_0 / Q`` (N), the drive that gives ``A_0`` at resonance (2)."""
        return self.spring_constant * self.free_amplitude / self.quality

    @property
    def time_constant(self) -> float:
        """Return ``tau = 2 Q / omega_0`` (s), the amplitude's response time (5)."""
        return 2.0 * self.quality / self.omega

    def steady_amplitude(self, gap: np.ndarray) -> np.ndarray:
        """Return ``A_ss = min(A_0, D)`` (m) over gaps ``D`` (m), clipped at 0 (4)."""
        return np.clip(np.asarray(gap, dtype=float), 0.0, self.free_amplitude)

    def phase(self, amplitude: np.ndarray, dissipation: Any = 0.0) -> np.ndarray:
        """Return the phase lag ``phi`` (rad) of (6) at ``amplitude`` (m), ``E_dis`` in J.

        ``dissipation``: one ``E_dis`` or one per amplitude.
        """
        A = np.maximum(np.asarray(amplitude, dtype=float), 1e-30)
        s = A / self.free_amplitude + self.quality * dissipation / (
            math.pi * self.spring_constant * A * self.free_amplitude)
        return np.arcsin(np.clip(s, -1.0, 1.0))


class Envelope:
    """The amplitude's slow dynamics (4)-(5), stepped at the z loop's period.

    Examples
    --------
    >>> env = Envelope(Lever(), period=1e-4)
    >>> [round(float(a) * 1e9, 2) for a in env.run(np.array([16e-9, 16e-9, 1e-6, 1e-6]))]
    [16.0, 16.0, 16.84, 17.5]
    """

    def __init__(self, lever: Lever, period: float) -> None:
        """Start free (``A = A_0``); each step lasts ``period`` s."""
        if not (math.isfinite(period) and period > 0):
            raise ScanError(f'the envelope\'s period must be > 0 s, got {period!r}')
        self.lever = lever
        self.period = float(period)
        #: The fraction of the way to ``A_0`` a free lever grows in one period (5).
        self.growth = -math.expm1(-self.period / lever.time_constant)
        self.amplitude = lever.free_amplitude

    def run(self, gap: np.ndarray) -> np.ndarray:
        """Return the amplitude (m) at the end of each step over the gaps ``D`` (m)."""
        D = np.asarray(gap, dtype=float)
        out = np.empty(D.size)
        A, A0, g = self.amplitude, self.lever.free_amplitude, self.growth
        for k, d in enumerate(D.tolist()):
            A = min(A + g * (A0 - A), max(d, 0.0))
            out[k] = A
        self.amplitude = A
        return out


class Detector:
    """The amplitude detector (7): a first-order low-pass at ``bandwidth`` Hz, plus noise.

    Examples
    --------
    >>> det = Detector(bandwidth=1e3, period=1e-4, noise_rms=0.0, seed=1, start=20e-9)
    >>> [round(float(a) * 1e9, 3) for a in det.run(np.full(3, 16e-9))]
    [18.134, 17.138, 16.607]
    """

    def __init__(self, bandwidth: float, period: float, *, noise_rms: float = 0.0,
                 seed: int = 0, start: float = 0.0) -> None:
        """Start at ``start`` (m); ``noise_rms`` (m) drawn in step order from ``seed``."""
        for name, value in (('detector_bandwidth', bandwidth), ('period', period)):
            if not (math.isfinite(value) and value > 0):
                raise ScanError(f'tapping.{name} must be > 0, got {value!r}')
        if not (math.isfinite(noise_rms) and noise_rms >= 0):
            raise ScanError(f'tapping.noise_rms must be >= 0 m, got {noise_rms!r}')
        self.gain = -math.expm1(-2.0 * math.pi * bandwidth * period)
        self.noise_rms = float(noise_rms)
        self._rng = np.random.default_rng(seed)
        self.state = float(start)

    def run(self, amplitude: np.ndarray) -> np.ndarray:
        """Return the readings (m) of the amplitudes ``A_k`` (m), one per step."""
        A = np.asarray(amplitude, dtype=float)
        out = np.empty(A.size)
        a, g = self.state, self.gain
        for k, value in enumerate(A.tolist()):
            a += g * (value - a)
            out[k] = a
        self.state = a
        if self.noise_rms > 0:
            out += self.noise_rms * self._rng.standard_normal(A.size)
        return out


def tapping_step(gap: float, amplitude: float, detected: float, free_amplitude: float,
                 growth: float, gain: float) -> Tuple[float, float, bool, bool]:
    """Return one period's ``(A, a, free, pinned)`` from the gap ``D`` (m) and the last ``A, a``.

    The envelope (4)-(5) grows the amplitude by ``growth`` of the way to ``A_0`` and caps
    it at the gap; the detector (7) moves ``gain`` of the way to it.  The compiled z
    loop (:mod:`afm_controllers.scan.z_kernel`) does the same operations in this order.

    Examples
    --------
    >>> A, a, free, pinned = tapping_step(-5e-9, 20e-9, 20e-9, 20e-9, 0.1, 0.5)
    >>> A, round(a * 1e9, 3), free, pinned            # pressed into the sample
    (0.0, 10.0, False, True)
    """
    grown = amplitude + growth * (free_amplitude - amplitude)
    cap = gap if gap > 0.0 else 0.0
    A = cap if cap < grown else grown
    detected = detected + gain * (A - detected)
    return A, detected, cap > grown, gap <= 0.0


def _positive(name: str, value: float, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ScanError(f'tapping.{name} must be a number ({unit}), got {value!r}') from err
    if not (math.isfinite(v) and v > 0):
        raise ScanError(f'tapping.{name} must be a positive finite number ({unit}), got '
                        f'{value!r}')
    return v


@dataclass(frozen=True)
class TappingCantilever:
    """The lever of tapping mode as the z loop sees it; see the module docstring.

    Parameters
    ----------
    lever : Lever
        ``f_0``, ``Q``, ``k_c`` and ``A_0`` (``tapping.frequency``, ...).
    setpoint_ratio : float
        ``r_sp = A_sp / A_0``, the amplitude held, in (0, 1).
    approach : float
        ``z_a``, the lever's rest position above the sample's zero level with the tube at
        rest, m (``cantilever.approach``, shared with contact mode).
    detector_bandwidth : float
        ``f_d``, the amplitude detector's bandwidth, Hz (7).
    noise_rms : float
        The detector's white noise, RMS, m.
    seed : int
        The detector noise's seed.
    dissipation : float
        ``E_dis``, the energy the tip dissipates per tap, J (>= 0), for the phase (6).

    Examples
    --------
    >>> probe = TappingCantilever(Lever(), setpoint_ratio=0.8)
    >>> round(probe.setpoint * 1e9, 3), probe.error_sign, round(probe.height_offset * 1e9, 3)
    (16.0, 1, -16.0)
    """

    lever: Lever = Lever()
    setpoint_ratio: float = 0.8
    approach: float = 0.0
    detector_bandwidth: float = 5e3
    noise_rms: float = 0.05e-9
    seed: int = 11
    dissipation: float = 0.0

    #: The scan mode this lever images.
    mode = 'tapping'
    #: ``controller.error_sign`` of the z controller: ``e = A_sp - a``.
    error_sign = 1

    def __post_init__(self) -> None:
        """Refuse a setpoint, detector or noise the loop cannot run with, naming it."""
        r = self.setpoint_ratio
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 0.0 < r < 1.0):
            raise ScanError(f'tapping.setpoint must be a ratio A_sp / A_0 in (0, 1), got {r!r}')
        _positive('detector_bandwidth', self.detector_bandwidth, 'Hz')
        for name in ('noise_rms', 'dissipation'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ScanError(f'tapping.{name} must be >= 0 '
                                f'({"m" if name == "noise_rms" else "J"}), got {value!r}')
        if not math.isfinite(self.approach):
            raise ScanError(f'cantilever.approach must be finite (m), got {self.approach!r}')
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ScanError(f'tapping.seed must be a whole number >= 0, got {self.seed!r}')

    @property
    def setpoint(self) -> float:
        """Return ``A_sp = r_sp A_0`` (m), the amplitude the z loop holds."""
        return self.setpoint_ratio * self.lever.free_amplitude

    @property
    def height_offset(self) -> float:
        """Return ``z_a - A_sp`` (m): the height image is ``z + z_a - A_sp``."""
        return self.approach - self.setpoint

    def kernel_constants(self, period: float) -> np.ndarray:
        """Return the z kernel's lever constants for a loop of ``period`` s.

        ``[A_sp, z_a, 0, noise, error_sign, 1 (tapping), A_0, growth (5), detector gain (7)]``.
        """
        lever = self.lever
        growth = -math.expm1(-period / lever.time_constant)
        gain = -math.expm1(-2.0 * math.pi * self.detector_bandwidth * period)
        return np.array([self.setpoint, self.approach, 0.0, self.noise_rms,
                         float(self.error_sign), 1.0, lever.free_amplitude, growth, gain])

    def start(self) -> Tuple[float, float]:
        """Return the envelope's and the detector's state before the first step: free."""
        return self.lever.free_amplitude, self.lever.free_amplitude

    def imaged(self, gain: float, run: Mapping[str, np.ndarray]) -> Dict[str, np.ndarray]:
        """Return what the images take of the z loop's steps (both engines call this).

        ``height`` the command (C/m^2) through the tube's static ``gain`` plus ``z_a -
        A_sp``, ``height_sensor`` the tube's sensor plus the same, ``amplitude`` the
        detector's reading minus ``A_sp`` (the error image), ``phase`` (6) at that reading
        (rad), ``free`` and ``pinned`` 1 where the tip did not tap or was pressed in.
        """
        offset = self.height_offset
        reading = np.asarray(run['deflection'])
        free = np.asarray(run['free'])
        return {'height': gain * np.asarray(run['command']) + offset,
                'height_sensor': np.asarray(run['measurement']) + offset,
                'amplitude': reading - self.setpoint,
                'phase': self.lever.phase(reading, self.dissipation * (free < 0.5)),
                'free': free, 'pinned': np.asarray(run['pinned'])}

    def describe(self) -> str:
        """Return a one-line summary for reports."""
        lever = self.lever
        return (f'tapping lever {lever.frequency / 1e3:g} kHz, Q {lever.quality:g}, '
                f'{lever.spring_constant:g} N/m, A_0 {lever.free_amplitude * 1e9:g} nm at '
                f'setpoint {self.setpoint_ratio:g} ({self.setpoint * 1e9:.3g} nm), '
                f'tau {lever.time_constant * 1e3:.3g} ms; detector {self.detector_bandwidth:g} '
                f'Hz, noise {self.noise_rms * 1e9:g} nm RMS')


def tip_force(lever: Lever, distance: np.ndarray) -> np.ndarray:
    """Return the DMT tip-sample force (N) of (3) at tip-sample distances ``d`` (m)."""
    d = np.asarray(distance, dtype=float)
    a0, R = lever.contact_distance, lever.tip_radius
    attraction = lever.hamaker * R / 6.0
    out_of_contact = -attraction / np.maximum(d, a0) ** 2
    indentation = np.maximum(a0 - d, 0.0)
    return np.where(d >= a0, out_of_contact,
                    -attraction / a0 ** 2 + 4.0 / 3.0 * lever.modulus * math.sqrt(R)
                    * indentation ** 1.5)


def integrate(lever: Lever, gap: Callable[[float], float], duration: float, *,
              points_per_cycle: int = 64) -> Tuple[np.ndarray, np.ndarray]:
    """Solve (1) with (3) from rest over ``duration`` s; return ``(t, z)`` sampled.

    ``gap(t)``: the gap ``D`` (m) at time ``t``; the tip-sample distance is ``D + z``.
    Started at rest it takes some ``5 tau`` to ring up; the samples are ``points_per_cycle``
    a drive period.
    """
    from scipy.integrate import solve_ivp
    w, Q, m = lever.omega, lever.quality, lever.mass
    F0 = lever.drive_force

    def rhs(t: float, state: np.ndarray) -> list:
        z, v = state
        force = F0 * math.cos(w * t) + float(tip_force(lever, gap(t) + z))
        return [v, (force - m * w / Q * v - lever.spring_constant * z) / m]

    cycle = 1.0 / lever.frequency
    t = np.arange(0.0, duration, cycle / points_per_cycle)
    sol = solve_ivp(rhs, (0.0, float(t[-1])), [0.0, 0.0], t_eval=t, method='DOP853',
                    rtol=1e-8, atol=1e-14, max_step=cycle / 16)
    if not sol.success:
        raise ScanError(f'the lever\'s integration failed: {sol.message}')
    return sol.t, sol.y[0]


def lock_in(lever: Lever, t: np.ndarray, z: np.ndarray, cycles: int = 4) -> \
        Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Demodulate ``z`` at the drive: amplitude (m) and phase lag (rad) over windows.

    Each window is ``cycles`` whole drive periods; returns ``(t_centre, A, phi)``, ``phi``
    the lag of ``z`` behind the drive ``cos(omega t)`` (90 deg free at resonance).
    """
    per = int(round(cycles / lever.frequency / (t[1] - t[0])))
    n = (t.size // per) * per
    c = np.cos(lever.omega * t[:n]).reshape(-1, per)
    s = np.sin(lever.omega * t[:n]).reshape(-1, per)
    zz = z[:n].reshape(-1, per)
    X, Y = 2.0 * np.mean(zz * c, axis=1), 2.0 * np.mean(zz * s, axis=1)
    return t[:n].reshape(-1, per).mean(axis=1), np.hypot(X, Y), np.arctan2(Y, X)
