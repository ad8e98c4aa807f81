"""Robustness of a sampled control loop: margins and the stable interval of plant gain.

The loop the nodes run is sampled: the controller is a discrete recursion at
the loop period ``dt`` (Tustin for H2/H-infinity, the PI law's own
recursion), the plant is the lumped rod (3.63)-(3.68) driven through a
zero-order hold, and in the realtime graph one more period late: a round trip
through stage, controller and filter takes about one period, so the stage applies
the command computed from the previous measurement.  ``delay_steps`` ``d`` puts
that transport delay in the loop as ``z^-d``.  What the hysteresis does to that loop, seen from the
controller, is a plant gain ``k`` that moves with the operating point: the
small-signal slope of the truth's ``P(E)`` times the filter's ``dE/du``
(:func:`hysteresis_gain_span`).  A design is robust to the hysteresis when the
closed loop ``1 + k L(z)`` is stable for every ``k`` of that span.

:func:`loop_margins` returns, for the loop transfer ``L(z) = z^-d P(z) C(z)``:

* the interval ``(k_low, k_high)`` around ``k = 1`` of constant plant gains
  for which the closed loop is stable -- its ends are the lower and upper gain
  margins.  The closed-loop poles cross the unit circle only where
  ``k L(e^{jw dt}) = -1``, so the candidates are ``k = -1 / L`` at the
  frequencies where ``L`` is real and negative; stability between them is
  decided by the eigenvalues of the closed-loop matrix;
* the phase margin at every unity-gain crossover (the smallest);
* the symmetric disk margin ``alpha = 2 / max_w |S - T|`` with
  ``S = 1/(1+L)`` and ``T = L/(1+L)``, which
  guarantees stability for simultaneous gain changes in
  ``[(2 - alpha)/(2 + alpha), (2 + alpha)/(2 - alpha)]`` and phase changes of
  ``+-2 arctan(alpha/2)`` (Seiler, Packard, Gahinet, "An introduction to disk
  margins", IEEE Control Systems Magazine, 2020);
* the controller's own unstable poles, in Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional, Tuple

import numpy as np

from afm_controllers.errors import ControllerError, DesignError

# python-control (with the matplotlib and scipy.signal it loads) is slow to import:
# loaded where a loop is built, so a controller whose design comes from the cache
# (afm_controllers.design_cache) starts without it.
if TYPE_CHECKING:
    import control

__all__ = ['LoopMargins', 'zoh_rod', 'zoh_rod_matrices', 'LoopResponse', 'sampled_loop',
           'loop_margins', 'margins_of_loop',
           'stable_gain_interval', 'hysteresis_gain_span', 'filter_gain_span',
           'check_delay_steps']

#: Frequency points of the loop's response on ``(0, pi/dt)``, log spaced.
_POINTS = 20001


def check_delay_steps(delay_steps: int) -> int:
    """Return ``delay_steps`` as an int; refuse anything but a whole number in 0..100."""
    if isinstance(delay_steps, bool) or not isinstance(delay_steps, (int, np.integer)) or \
            not 0 <= delay_steps <= 100:
        raise ControllerError(f'delay_steps must be a whole number of periods in 0..100, got '
                              f'{delay_steps!r}')
    return int(delay_steps)


@dataclass(frozen=True)
class LoopMargins:
    """Margins of a sampled loop ``L(z)`` (plant gain and phase at the controller's input).

    ``gain_interval`` is the interval of constant plant gains ``k`` around 1
    for which the closed loop ``1 + k L`` is stable (``inf`` if unbounded
    above); its ends are the lower and upper gain margins (ratios).
    ``phase_margin`` (deg) is the smallest over the unity-gain crossovers (inf
    if none); ``disk_margin`` the symmetric disk margin ``alpha``;
    ``unstable_controller_poles`` the frequencies (Hz) of the controller's
    poles outside the unit circle; ``delay_steps`` the periods of transport delay
    ``L`` includes (``z^-d``).
    """

    gain_interval: Tuple[float, float]
    phase_margin: float
    disk_margin: float
    unstable_controller_poles: Tuple[float, ...]
    delay_steps: int = 0

    def covers(self, span: Tuple[float, float]) -> bool:
        """Return whether every plant gain of ``span = (low, high)`` keeps the loop stable."""
        return self.gain_interval[0] < span[0] and span[1] < self.gain_interval[1]

    def summary(self) -> str:
        """Return one line: the stable interval, gain and phase margins, disk margin, poles."""
        low, high = self.gain_interval
        db = (lambda g: f'{20 * math.log10(g):+.1f} dB' if 0 < g < math.inf else
              ('-inf dB' if g == 0 else '+inf dB'))
        poles = ', '.join(f'{f:.3g}' for f in self.unstable_controller_poles) or 'none'
        delay = (f'with a loop delay of {self.delay_steps} period'
                 f'{"s" if self.delay_steps > 1 else ""}' if self.delay_steps else
                 'with no loop delay')
        return (f'{delay}: stable for plant gain k in ({low:.3g}, {high:.3g}) (gain margins '
                f'{db(low)}, {db(high)}), phase margin {self.phase_margin:.1f} deg, disk margin '
                f'{self.disk_margin:.3g}, unstable controller poles (Hz): {poles}')


def zoh_rod(plant, dt: float) -> control.StateSpace:
    """Return the rod ``m u'' + c u' + k u = gamma_r P`` held over each period ``dt`` (ZOH).

    ``plant`` is a :class:`~afm_controllers.design.robust.PlantParameters`: the sampled
    plant every margin and the describing function's verdict look at.
    """
    import control
    rod = control.ss(control.tf([plant.gamma_r], [plant.m, plant.c, plant.k]))
    return control.c2d(rod, dt, method='zoh')


def zoh_rod_matrices(plant, dt: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(A_d, B_d, C)`` of the rod (3.63)-(3.68) held over each period ``dt`` (ZOH).

    The state is ``(u, u')``; ``A_d = e^{A dt}`` and ``B_d = int_0^dt e^{A s} ds B``
    from one matrix exponential of ``[[A, B], [0, 0]] dt`` (Van Loan): the same
    transfer function as :func:`zoh_rod` without python-control (``D = 0``).
    """
    from scipy.linalg import expm
    a = np.array([[0.0, 1.0], [-plant.k / plant.m, -plant.c / plant.m]])
    b = np.array([[0.0], [plant.gamma_r / plant.m]])
    block = np.zeros((3, 3))
    block[:2, :2], block[:2, 2:] = a * dt, b * dt
    e = expm(block)
    return e[:2, :2], e[:2, 2:], np.array([[1.0, 0.0]])


def _siso_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                   z: np.ndarray) -> np.ndarray:
    """Return ``C (zI - A)^-1 B + D`` of a SISO system at each point of ``z``."""
    z = np.asarray(z, dtype=complex)
    flat = z.ravel()
    n = A.shape[0]
    if n == 0:
        return np.full(z.shape, complex(D[0, 0]))
    M = flat[:, None, None] * np.eye(n) - A[None, :, :]
    x = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (flat.size, n, 1)))
    return ((C @ x)[:, 0, 0] + D[0, 0]).reshape(z.shape)


class LoopResponse:
    """``L(z) = z^-d P(z) C(z)`` evaluated from matrices: :func:`sampled_loop`'s response.

    ``law`` is the controller's ``(A, B, C, D)`` (discrete, at ``dt``); what the
    describing-function verdict needs of the loop (its ``dt`` and ``L(z)``), without
    building it in python-control, whose import costs a start-up about a second
    (docs/benchmarks.md, choices in the code).  Tested equal to :func:`sampled_loop`.
    """

    def __init__(self, law: Tuple[np.ndarray, ...], plant, dt: float,
                 delay_steps: int = 0) -> None:
        A, B, C, D = (np.asarray(m, dtype=float) for m in law)
        n = A.shape[0] if A.ndim == 2 else -1
        if A.shape != (n, n) or B.shape != (n, 1) or C.shape != (1, n) or D.shape != (1, 1):
            raise DesignError(f'a loop response needs a SISO law (A n x n, B n x 1, C 1 x n, '
                              f'D 1 x 1), got shapes {A.shape}, {B.shape}, {C.shape}, '
                              f'{D.shape}')
        self.law = (A, B, C, D)
        self.rod = zoh_rod_matrices(plant, dt)
        self.dt = float(dt)
        self.delay_steps = check_delay_steps(delay_steps)

    def rod_response(self, z: np.ndarray) -> np.ndarray:
        """Return the ZOH rod's ``P(z)`` (m per C/m^2)."""
        A, B, C = self.rod
        return _siso_response(A, B, C, np.zeros((1, 1)), z)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Return ``L(z)``."""
        z = np.asarray(z, dtype=complex)
        A, B, C, D = self.law
        return z ** -self.delay_steps * self.rod_response(z) * _siso_response(A, B, C, D, z)


def sampled_loop(controller: control.StateSpace, plant, dt: float,
                 delay_steps: int = 0) -> control.StateSpace:
    """Return ``L(z) = z^-d P(z) C(z)``: the controller (discrete, at ``dt``) and the ZOH rod.

    ``controller`` maps the error (m) to the command (C/m^2); ``plant`` is a
    :class:`~afm_controllers.design.robust.PlantParameters` (``m u'' + c u' + k u =
    gamma_r P``); ``delay_steps`` ``d`` periods of transport delay (0: lockstep).
    """
    import control
    d = check_delay_steps(delay_steps)
    if not (isinstance(controller, control.StateSpace) and controller.isdtime(strict=True)):
        raise DesignError('controller must be a discrete-time state-space system')
    if not math.isclose(float(controller.dt), dt, rel_tol=1e-9):
        raise DesignError(f'controller sampled at {controller.dt} s, loop at {dt} s')
    loop = control.series(controller, zoh_rod(plant, dt))
    if d:
        loop = control.series(control.ss(control.tf([1.0], [1.0] + [0.0] * d, dt)), loop)
    return loop


def _closed_loop_stable(L: control.StateSpace, k: float) -> bool:
    d = 1.0 + k * float(L.D[0, 0])
    if d == 0.0:
        return False
    A = L.A - (k / d) * (L.B @ L.C)
    return bool(np.max(np.abs(np.linalg.eigvals(A)), initial=0.0) < 1.0)


def _response(L: control.StateSpace, w: np.ndarray) -> np.ndarray:
    return np.asarray(L(np.exp(1j * w * float(L.dt)))).ravel()


def stable_gain_interval(L: control.StateSpace) -> Tuple[float, float]:
    """Return ``(k_low, k_high)``: the constant plant gains around 1 with ``1 + k L`` stable.

    ``(nan, nan)`` when the nominal loop ``k = 1`` is unstable.
    """
    return _stable_interval(L, _response(L, _frequencies(L)))


def _frequencies(L: control.StateSpace) -> np.ndarray:
    return np.geomspace(1e-3, math.pi / float(L.dt) * (1 - 1e-9), _POINTS)


def _stable_interval(L: control.StateSpace, H: np.ndarray) -> Tuple[float, float]:
    crossings = np.flatnonzero(np.signbit(H.imag[:-1]) != np.signbit(H.imag[1:]))
    ks = []
    for i in crossings:
        # Linear interpolation of the real-axis crossing between the two samples.
        a, b = H[i], H[i + 1]
        s = a.imag / (a.imag - b.imag)
        re = a.real + s * (b.real - a.real)
        if re < 0:
            ks.append(-1.0 / re)
    # The response at w = 0 and w = pi/dt is real: they are candidates too.
    for edge in (H[0], H[-1]):
        if edge.real < 0:
            ks.append(-1.0 / edge.real)
    ks = sorted(k for k in ks if k > 0)
    if not _closed_loop_stable(L, 1.0):
        return (math.nan, math.nan)
    below = [k for k in ks if k < 1.0][::-1]      # outwards from k = 1
    above = [k for k in ks if k > 1.0]
    # Stability changes only at a candidate: probe each segment beyond the nominal one.
    low = 0.0
    for j, k in enumerate(below):
        probe = math.sqrt(k * below[j + 1]) if j + 1 < len(below) else k / 2
        if not _closed_loop_stable(L, probe):
            low = k
            break
    high = math.inf
    for j, k in enumerate(above):
        probe = math.sqrt(k * above[j + 1]) if j + 1 < len(above) else 2 * k
        if not _closed_loop_stable(L, probe):
            high = k
            break
    return (low, high)


def loop_margins(controller: control.StateSpace, plant, dt: float,
                 delay_steps: int = 0) -> LoopMargins:
    """Return the :class:`LoopMargins` of ``controller`` (discrete, at ``dt``) on ``plant``.

    ``delay_steps`` periods of transport delay are in the loop (:func:`sampled_loop`).
    """
    return margins_of_loop(sampled_loop(controller, plant, dt, delay_steps), controller,
                           delay_steps=delay_steps)


def margins_of_loop(L: control.StateSpace,
                    controller: Optional[control.StateSpace] = None, *,
                    delay_steps: int = 0) -> LoopMargins:
    """Return the :class:`LoopMargins` of a discrete loop transfer ``L`` (SISO).

    ``controller``, if given, supplies the poles reported as unstable;
    ``delay_steps`` is what ``L`` includes of transport delay (reported).

    Examples
    --------
    A constant loop gain ``c``: stable for ``k c > -1``, and the disk margin is
    ``2 (1 + c) / |1 - c|``.

    >>> import control
    >>> m = margins_of_loop(control.ss([], [], [], [[0.5]], 1e-3))
    >>> m.gain_interval, round(m.disk_margin, 6)
    ((0.0, inf), 6.0)
    """
    dt = float(L.dt)
    H = _response(L, _frequencies(L))      # one response for the interval and the margins
    interval = _stable_interval(L, H)
    mag = np.abs(H)
    cross = np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) <= 0.0)
    phases = [180.0 - abs(math.degrees(float(np.angle(H[i])))) for i in cross]
    phase_margin = min(phases) if phases else math.inf
    with np.errstate(divide='ignore', invalid='ignore'):
        peak = float(np.nanmax(np.abs((1.0 - H) / (1.0 + H))))
    disk = 2.0 / peak if peak > 0 else math.inf
    poles = np.linalg.eigvals(controller.A) if controller is not None and \
        controller.nstates else np.array([])
    unstable = sorted(abs(np.log(p)) / (2 * math.pi * dt) for p in poles if abs(p) > 1.0)
    return LoopMargins(interval, phase_margin, disk, tuple(float(f) for f in unstable),
                       int(delay_steps))


#: Secant slopes of ``P(E)`` over field steps of this fraction of ``E_max``: the
#: small-signal gain a loop sees, averaged over a field step it actually takes
#: (a relay model's slope is a sum of jumps, infinite at a switching field).
SLOPE_WINDOW = 0.02


def _slopes(model, E_max: float) -> Tuple[float, float]:
    """Return ``(reversible, largest)`` secant slope of ``P(E)`` (C/m^2 per V/m).

    Over the Figure 4.1 loop family at amplitude ``E_max`` (major loop, Rayleigh
    loop, biased minor loops), with the relay (rate-independent) kernels: the
    reversible slope is the model's ``phi`` (3.14), the largest is the steepest
    secant over :data:`SLOPE_WINDOW` ``E_max``.
    """
    from afm_stage_sim.hysteresis.hem import RelayHysteresis
    from afm_stage_sim.plant.waveforms import loop_family
    relay = model.with_thermal(None)
    _, E, _ = loop_family(E_max=E_max, samples_per_period=4000)
    P = RelayHysteresis(relay).run(E)
    step = SLOPE_WINDOW * E_max
    keep = [0]
    for i in range(1, E.size):
        if abs(E[i] - E[keep[-1]]) >= step:
            keep.append(i)
    index = np.asarray(keep)
    slopes = np.diff(P[index]) / np.diff(E[index])
    return float(relay.slope), float(np.max(slopes))


def hysteresis_gain_span(truth, filter_kind: str, filter_model=None, *, E_max: float,
                         P_max: float = 0.375) -> Tuple[float, float]:
    """Return the span of small-signal plant gain the hysteresis presents to the controller.

    The controller's command ``u`` (C/m^2) reaches the rod as the truth's
    polarization ``P(E)`` with ``E`` from the inverse filter, so the loop's plant
    gain is ``dP/du``:

    * ``linear`` (``E = u E_max / P_max``): the truth's slope times
      ``E_max / P_max``, from its reversible slope (right after a reversal, on
      the flat parts) to its steepest secant;
    * ``model``: the truth's slope over the model's, where both are in the same
      regime: the ratio of their reversible slopes and of their steepest
      secants (an exact model gives 1);
    * ``none``: the command is the polarization, ``(1, 1)``.

    ``truth`` and ``filter_model`` are :class:`~afm_stage_sim.hysteresis.model.
    HysteresisModel`; ``E_max`` is the amplifier's limit (V/m).
    """
    if filter_kind == 'none':
        return (1.0, 1.0)
    rev, steep = _slopes(truth, E_max)
    if filter_kind == 'linear':
        return (rev * E_max / P_max, steep * E_max / P_max)
    if filter_kind != 'model' or filter_model is None:
        raise DesignError(f"hysteresis_gain_span needs filter 'linear', 'none' or 'model' with "
                          f'its model, got {filter_kind!r}')
    model_rev, model_steep = _slopes(filter_model, E_max)
    ratios = (rev / model_rev, steep / model_steep, 1.0)
    return (min(ratios), max(ratios))


def filter_gain_span(stage, inverse_filter) -> Tuple[float, float]:
    """Return :func:`hysteresis_gain_span` of a stage's truth seen through a filter object.

    ``inverse_filter`` is an :class:`~afm_controllers.filters.inverse_filter.InverseFilter`
    (or the adaptive filter, which inverts its model like ``model``), or
    ``None``: no filter, the command drives the rod as a polarization.
    """
    if inverse_filter is None:
        return (1.0, 1.0)
    kind = getattr(inverse_filter, 'kind', 'model')
    model = inverse_filter.model if kind == 'model' else None
    return hysteresis_gain_span(stage.model, kind, model, E_max=float(inverse_filter.E_max),
                                P_max=float(getattr(inverse_filter, 'P_max', 0.375)))
