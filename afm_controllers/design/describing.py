"""Describing-function analysis: the hysteresis as the loop's nonlinearity, with its lag.

The frozen-gain interval of :mod:`afm_controllers.design.margins` sees the
hysteresis as a plant gain ``k`` that moves with the operating point; it does
not see that the hysteresis *lags*: on a loop of amplitude ``a`` the
polarization's first harmonic trails the command's.  That lag, added to the
loop's own phase, can close a limit cycle the frozen-gain interval calls
impossible.  This module finds those cycles by harmonic balance.

The describing function of the nonlinearity ``u -> P`` (the command through the
inverse filter into the truth's hysteresis) at bias ``b``, amplitude ``a`` and
frequency ``f`` is the first harmonic of the periodic response to
``u = b + a sin(theta)``, ``theta = 2 pi f t``, over the input's amplitude:

``N(a, b, f) = (1 / (pi a)) int_0^{2 pi} P(theta) (sin theta + j cos theta) d theta``

computed numerically on the settled last cycle of a few (thermal activation makes
``N`` depend on ``f``; the relay kernels alone do not).  A sinusoid of
amplitude ``a`` can persist in the loop ``L(z)`` (plant and controller, the
transfer the margins use) when the harmonic balance ``1 + N(a, b, f) L(e^{j 2 pi f dt})
= 0`` holds.  For each bias and amplitude the quasi-linear loop ``N L`` is
tested as a frequency response: its curve ``N(a, b, f) L`` (``N`` interpolated in
``log f`` between its computed frequencies) must cross the real axis left of -1
as often, net, as the nominal loop's (``N = 1``, stable): the Nyquist criterion
on the half contour.
Where the count differs, the quasi-linear loop is unstable at that amplitude, so
the balance is met between it and the neighbouring amplitude: a limit cycle
there, reported with its frequency (where ``|1 + N L|`` is least) and its
displacement ``|N| a |P_rod(f)|``.

A describing function is an approximation (the first harmonic only; the loop is
assumed to filter the rest), so :func:`describe_loop` asks more than the balance:
``|1 + N L|`` must stay above :data:`DF_MARGIN` on the whole grid, so a loop the
grid just misses is not called safe.  The verdict is held against the offline
engine on references beyond the ones it was tuned on (``test/test_describing.py``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, List, Optional, Sequence, Tuple, Union

import numpy as np

from afm_controllers.errors import DesignError

if TYPE_CHECKING:
    import control

__all__ = ['DF_MARGIN', 'LimitCycle', 'DescribingVerdict', 'DescribingTable',
           'describing_function', 'describing_table', 'hysteresis_through_filter',
           'describe_loop', 'describe_controller']

#: Least ``|1 + N L|`` over the grid a loop must keep to be called free of limit cycles:
#: the describing function's first-harmonic approximation and the grid's spacing
#: both blur the balance (docs/closed_loop.md, robustness to the hysteresis).
DF_MARGIN = 0.15

#: A response to a command ``u`` (array, C/m^2) sampled every ``dt`` s, from a fresh state.
Nonlinearity = Callable[[np.ndarray, float], np.ndarray]


@dataclass(frozen=True)
class LimitCycle:
    """A sinusoid the harmonic balance lets persist in the loop.

    ``frequency`` (Hz); ``bias`` and ``amplitude`` of the command (C/m^2) of the
    grid point, next to an edge of the amplitudes where the quasi-linear loop is
    unstable, where ``|1 + N L|`` is least; ``displacement`` the amplitude it moves
    the stage (m); ``gain`` and ``phase`` (deg) of ``N`` there.
    """

    frequency: float
    bias: float
    amplitude: float
    displacement: float
    gain: float
    phase: float

    def describe(self) -> str:
        """Return one line: frequency, displacement and the hysteresis's gain and lag."""
        return (f'{self.frequency:.3g} Hz, +-{self.displacement * 1e6:.2g} um (command '
                f'{self.bias:+.3g} +- {self.amplitude:.3g} C/m^2, describing function gain '
                f'{self.gain:.3g} at {self.phase:.0f} deg)')


@dataclass(frozen=True)
class DescribingVerdict:
    """The outcome of :func:`describe_loop`.

    ``cycles``: the predicted limit cycles, the largest displacement first;
    ``closest``: the least ``|1 + N L|`` over the grid and where (a
    :class:`LimitCycle` at the nearest approach, frequency and amplitude of it).
    """

    cycles: Tuple[LimitCycle, ...]
    closest: float
    closest_at: LimitCycle
    margin: float = DF_MARGIN
    #: The quasi-linear loop is unstable at the grid's smallest amplitude (at some bias):
    #: the smallest oscillation grows.
    grows_from_rest: bool = False

    @property
    def robust(self) -> bool:
        """Return whether no limit cycle is predicted and the balance keeps its margin."""
        return not self.cycles and not self.grows_from_rest and self.closest >= self.margin

    def summary(self) -> str:
        """Return the verdict in one sentence (what the report prints)."""
        grows = ('; the smallest oscillations grow (unstable at the least amplitude '
                 'checked)' if self.grows_from_rest else '')
        if self.cycles:
            c = self.cycles[0]
            low = min(x.frequency for x in self.cycles)
            high = max(x.frequency for x in self.cycles)
            where = f'{low:.3g} Hz' if len(self.cycles) == 1 else \
                f'{len(self.cycles)} limit cycles, {low:.3g}-{high:.3g} Hz; the largest'
            return (f'describing function of the hysteresis through the filter predicts '
                    f'{"a limit cycle" if len(self.cycles) == 1 else where}'
                    f'{" at " + c.describe() if len(self.cycles) == 1 else ": " + c.describe()}'
                    f'{grows}')
        if self.grows_from_rest:
            return 'describing function: no limit cycle found' + grows
        near = self.closest_at
        if self.closest < self.margin:
            return (f'describing function: no limit cycle, but |1 + N L| comes to '
                    f'{self.closest:.2g} (< {self.margin:g}) at {near.frequency:.3g} Hz, '
                    f'+-{near.displacement * 1e6:.2g} um: too close to call')
        return (f'describing function: no limit cycle (|1 + N L| >= {self.closest:.2g}, '
                f'least at {near.frequency:.3g} Hz)')


def describing_function(nonlinearity: Nonlinearity, bias: float, amplitude: float,
                        frequency: float, *, samples: int = 64, cycles: int = 3) -> complex:
    """Return ``N(a, b, f)``: the first harmonic of the response over the amplitude.

    The command ramps from 0 to ``bias`` over a quarter cycle, then runs
    ``cycles`` periods of ``bias + amplitude sin(2 pi f t)`` at ``samples`` per
    period; the last period (settled: the relay kernels repeat after one, the
    thermal relaxation within a few ``tau``) gives the harmonic.  Every call
    starts the nonlinearity afresh: a hysteresis is not quite a Preisach operator
    (its reversible part and creep), so a run of growing amplitudes would not
    answer each as a fresh start does (up to 50% apart on a biased loop).

    Examples
    --------
    A linear gain of 2 has ``N = 2``; a relay ``sign(u)`` has ``4 / (pi a)``.

    >>> round(describing_function(lambda u, dt: 2 * u, 0.0, 0.5, 10.0).real, 9)
    2.0
    >>> n = describing_function(lambda u, dt: np.sign(u), 0.0, 1.0, 10.0, samples=4000)
    >>> round(abs(n), 3), round(4 / math.pi, 3)
    (1.273, 1.273)
    """
    if not (amplitude > 0 and frequency > 0 and samples >= 8 and cycles >= 1):
        raise DesignError(f'describing function needs amplitude > 0, frequency > 0 Hz, '
                          f'samples >= 8 and cycles >= 1, got {amplitude!r}, {frequency!r}, '
                          f'{samples!r}, {cycles!r}')
    dt = 1.0 / (frequency * samples)
    # The same phases every cycle (not 2 pi k growing): no rounding between cycles.
    phase = 2.0 * math.pi * np.arange(samples) / samples
    ramp = np.linspace(0.0, bias, max(2, samples // 4))
    command = np.concatenate([ramp, bias + amplitude * np.tile(np.sin(phase), cycles)])
    response = np.asarray(nonlinearity(command, dt), dtype=float)
    last = response[-samples:]
    # Creep (thermal activation) still drifting after the ramp would leak into the
    # harmonic: the drift over the last period is removed as a straight line.
    drift = last[-1] - response[-samples - 1]
    last = last - drift * np.arange(1, samples + 1) / samples
    return complex(2.0 * np.mean(last * np.sin(phase)),
                   2.0 * np.mean(last * np.cos(phase))) / amplitude


def hysteresis_through_filter(truth, inverse_filter) -> Nonlinearity:
    """Return the nonlinearity ``u -> P``: the command through the filter into the truth.

    ``truth`` is the stage's :class:`~afm_stage_sim.hysteresis.model.HysteresisModel`
    (thermal activation, if it has it, at the call's ``dt``); ``inverse_filter`` an
    :class:`~afm_controllers.filters.inverse_filter.InverseFilter` (or the adaptive
    filter, judged by the model it inverts now), copied fresh for every call, or ``None``
    (the command is the polarization).
    """
    from afm_stage_sim.hysteresis.hem import RelayHysteresis
    from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
    if inverse_filter is None:
        return lambda u, dt: np.asarray(u, dtype=float)
    # The adaptive filter wraps the InverseFilter of its current model (and a worker
    # thread, which cannot be copied): it is judged by that model.
    prototype = copy.deepcopy(getattr(inverse_filter, 'filter', inverse_filter))
    kind = getattr(prototype, 'kind', 'model')

    def respond(u: np.ndarray, dt: float) -> np.ndarray:
        if kind == 'linear':
            field = prototype.linear_fields(u)
        elif getattr(prototype, 'rate_dependent', False):
            # The thermal inverse in one compiled call: the filter's own steps, batched.
            limits = (prototype.E_min, prototype.E_max)
            field = ThermalHysteresis(prototype.model, field_limits=limits).inverse(u, dt).field
        else:
            filt = copy.deepcopy(prototype)
            filt.period = dt
            field = np.array([filt.step(float(x)) for x in u])
        if truth.thermal is not None:
            return ThermalHysteresis(truth).run(field, dt)
        return RelayHysteresis(truth).run(field)
    return respond


def _phase_crossings(G: np.ndarray) -> Tuple[int, int]:
    """Return the net crossings of the real axis left of -1 by ``G``, and the nearest to -1.

    A crossing counts +1 when ``Im G`` rises through 0 there, -1 when it falls: for
    an open-loop stable ``L`` the closed loop ``1 + G`` is stable when the net count
    is zero (the Nyquist criterion on the half contour ``0 < w < pi / dt``).  The
    second value is the index of the negative real-axis crossing nearest to -1 (where
    the harmonic balance is closest to met), or -1 if ``G`` never crosses there.
    """
    im = G.imag
    i = np.flatnonzero(np.signbit(im[:-1]) != np.signbit(im[1:]))
    s = im[i] / (im[i] - im[i + 1])
    re = G.real[i] + s * (G.real[i + 1] - G.real[i])
    left = re < -1.0
    negative = np.flatnonzero(re < 0.0)
    nearest = int(i[negative[np.argmin(np.abs(re[negative] + 1.0))]]) if negative.size else -1
    return int(np.sum(np.sign(im[i + 1][left] - im[i][left]))), nearest


@dataclass(frozen=True)
class DescribingTable:
    """``N(a, b, f)`` of one nonlinearity on a grid: all a verdict on any loop with it needs.

    ``values[i, j, k]`` is :func:`describing_function` at ``biases[i]``,
    ``amplitudes[j]``, ``frequencies[k]`` (C/m^2, C/m^2, Hz); ``command_range`` and ``dt``
    (s, the loop's period) are what the grid was made for.  The table depends on the
    hysteresis and the filter, not on the controller: every design judged against the
    same stage and filter shares it (:mod:`afm_controllers.design.describing_cache`).
    """

    biases: np.ndarray
    amplitudes: np.ndarray
    frequencies: np.ndarray
    values: np.ndarray
    command_range: Tuple[float, float]
    dt: float


def _grid(command_range: Tuple[float, float], dt: float, biases: int,
          amplitudes: Sequence[float], frequencies: Sequence[float]):
    low, high = (float(v) for v in command_range)
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise DesignError(f'command_range must be (low, high) with low < high, got '
                          f'{command_range!r}')
    nyquist = 0.5 / dt
    half = 0.5 * (high - low)
    amps = np.sort(np.asarray(amplitudes if len(amplitudes) else
                              np.geomspace(0.01, 1.0, 16) * half, dtype=float))
    freqs = np.asarray(frequencies if len(frequencies) else
                       np.geomspace(2.0, 0.9 * nyquist, 10), dtype=float)
    centre = 0.5 * (low + high)
    bias_grid = np.linspace(centre - 0.75 * half, centre + 0.75 * half, biases) \
        if biases > 1 else np.array([centre])
    return bias_grid, amps, freqs


def describing_table(nonlinearity: Nonlinearity, *, command_range: Tuple[float, float],
                     dt: float, biases: int = 7, amplitudes: Sequence[float] = (),
                     frequencies: Sequence[float] = (),
                     workers: Optional[int] = None) -> DescribingTable:
    """Return the :class:`DescribingTable` of ``nonlinearity`` for a loop of period ``dt``.

    The grid is :func:`describe_loop`'s: ``biases`` points across ``command_range``,
    amplitudes from 1% to 100% of half its width, 10 frequencies from 2 Hz to 0.45 /
    ``dt`` (log spaced) unless given.  The grid's points are independent runs from a
    fresh state, computed on ``workers`` threads (default: one per core; the hysteresis
    kernels release the GIL); each value is the one a single thread computes.

    Examples
    --------
    >>> t = describing_table(lambda u, dt: 2 * u, command_range=(-1.0, 1.0), dt=1e-3,
    ...                      biases=3)
    >>> t.values.shape, bool(np.allclose(t.values, 2.0))
    ((3, 16, 10), True)
    """
    import os
    from concurrent.futures import ThreadPoolExecutor
    from itertools import product
    bias_grid, amps, freqs = _grid(command_range, dt, biases, amplitudes, frequencies)
    points = list(product(bias_grid, amps, freqs))

    def one(point: Tuple[float, float, float]) -> complex:
        return describing_function(nonlinearity, *point)
    count = workers or os.cpu_count() or 1
    if count > 1:
        with ThreadPoolExecutor(max_workers=count) as pool:
            flat = list(pool.map(one, points))
    else:
        flat = [one(p) for p in points]
    values = np.array(flat, dtype=complex).reshape(len(bias_grid), len(amps), len(freqs))
    low, high = (float(v) for v in command_range)
    return DescribingTable(bias_grid, amps, freqs, values, (low, high), float(dt))


def describe_loop(L: control.StateSpace, nonlinearity: Optional[Nonlinearity] = None, *,
                  command_range: Tuple[float, float],
                  plant_response: Callable[[np.ndarray], np.ndarray],
                  biases: int = 7, amplitudes: Sequence[float] = (),
                  frequencies: Sequence[float] = (), margin: float = DF_MARGIN,
                  points: int = 4000,
                  table: Optional[DescribingTable] = None) -> DescribingVerdict:
    """Return the :class:`DescribingVerdict` of the sampled loop ``L`` with ``nonlinearity``.

    ``L`` is the discrete loop transfer (:func:`~afm_controllers.design.margins.sampled_loop`);
    ``nonlinearity`` maps the command to the polarization the rod sees
    (:func:`hysteresis_through_filter`); ``command_range`` ``(u_min, u_max)`` the
    commands the controller may give (C/m^2): ``biases`` points across it and, by
    default, amplitudes from 1% to 100% of half its width; ``plant_response(f)`` the
    rod's response (m per C/m^2) at ``f`` Hz, for the displacement of a cycle.
    ``frequencies`` (Hz) are where ``N`` is computed (default 10 from 2 Hz to 0.45 /
    ``dt``, log spaced), interpolated in ``log f`` between them on ``points``
    frequencies of ``L``.  ``table``: ``N`` on that grid computed before
    (:func:`describing_table`, for the same ``command_range`` and period), in place of
    ``nonlinearity``: the verdict then costs only the loop's frequency response.

    Examples
    --------
    A loop with a real gain of 0.5 and a nonlinearity of gain 1 keeps ``|1 + N L| =
    1.5`` everywhere: robust.

    >>> import control
    >>> L = control.ss([], [], [], [[0.5]], 1e-3)
    >>> v = describe_loop(L, lambda u, dt: u, command_range=(-1.0, 1.0),
    ...                   plant_response=lambda f: np.ones_like(f), biases=3)
    >>> v.robust, round(v.closest, 6)
    (True, 1.5)
    """
    dt = float(L.dt)
    if table is None:
        if nonlinearity is None:
            raise DesignError('describe_loop needs the nonlinearity or its describing table')
        table = describing_table(nonlinearity, command_range=command_range, dt=dt,
                                 biases=biases, amplitudes=amplitudes, frequencies=frequencies)
    elif table.dt != dt or table.command_range != tuple(float(v) for v in command_range):
        raise DesignError(f'the describing table was made for period {table.dt:g} s and '
                          f'commands {table.command_range}, not {dt:g} s and '
                          f'{tuple(command_range)}')
    nyquist = 0.5 / dt
    amps, freqs = table.amplitudes, table.frequencies
    f = np.geomspace(1e-3, nyquist * (1 - 1e-9), points)
    H = np.asarray(L(np.exp(2j * math.pi * f * dt))).ravel()
    rod = np.abs(np.asarray(plant_response(f), dtype=complex))
    nominal = _phase_crossings(H)[0]
    where = np.clip(np.log(f), math.log(freqs[0]), math.log(freqs[-1]))
    cycles: List[Tuple[float, LimitCycle]] = []
    grows = False
    best: Tuple[float, Optional[LimitCycle]] = (math.inf, None)
    for ib, b in enumerate(table.biases):
        counts: List[int] = []
        closest: List[Tuple[float, LimitCycle]] = []
        for ia, a in enumerate(amps):
            N_at = table.values[ib, ia]
            N = np.interp(where, np.log(freqs), N_at.real) + \
                1j * np.interp(where, np.log(freqs), N_at.imag)
            balance = 1.0 + N * H
            count, i = _phase_crossings(N * H)
            if i < 0:
                i = int(np.argmin(np.abs(balance)))
            here = LimitCycle(float(f[i]), float(b), float(a), float(abs(N[i]) * a * rod[i]),
                              float(abs(N[i])), math.degrees(float(np.angle(N[i]))))
            counts.append(count)
            closest.append((float(abs(balance[i])), here))
            k = int(np.argmin(np.abs(balance)))
            if abs(balance[k]) < best[0]:
                best = (float(abs(balance[k])), LimitCycle(
                    float(f[k]), float(b), float(a), float(abs(N[k]) * a * rod[k]),
                    float(abs(N[k])), math.degrees(float(np.angle(N[k])))))
        grows = grows or counts[0] != nominal
        for j in range(1, len(amps)):
            # The balance is met between two amplitudes whose crossing counts differ:
            # a cycle there, at the nearer approach.
            if counts[j] != counts[j - 1]:
                cycles.append(min(closest[j - 1:j + 1], key=lambda c: c[0]))
    assert best[1] is not None
    cycles.sort(key=lambda c: (-c[1].displacement, c[0]))
    return DescribingVerdict(tuple(c for _, c in cycles), best[0], best[1], margin, grows)


def describe_controller(law: Union[control.StateSpace, Tuple[np.ndarray, ...]], plant,
                        dt: float, delay_steps: int,
                        nonlinearity: Optional[Nonlinearity],
                        command_range: Tuple[float, float], *,
                        table: Optional[DescribingTable] = None) -> DescribingVerdict:
    """Return the :class:`DescribingVerdict` of a discrete controller on the ZOH rod.

    ``law`` is the controller's linear law (discrete, at ``dt``): a
    ``control.StateSpace`` or its ``(A, B, C, D)``; ``plant`` the
    :class:`~afm_controllers.design.weights.PlantParameters` it was designed for,
    ``delay_steps`` the loop's transport delay: the loop of
    :func:`~afm_controllers.design.margins.sampled_loop`, the one the margins use,
    evaluated from the matrices (:class:`~afm_controllers.design.margins.LoopResponse`),
    so that judging a design needs no python-control.
    ``table``: the nonlinearity's :class:`DescribingTable`, computed before (shared by
    every design on one stage and filter: :mod:`afm_controllers.design.describing_cache`).
    The offline engine and the controller node both judge through here.
    """
    from afm_controllers.design.margins import LoopResponse
    if isinstance(law, tuple):
        matrices = law
    else:
        if not (law.isdtime(strict=True) and math.isclose(float(law.dt), dt, rel_tol=1e-9)):
            raise DesignError(f'controller must be discrete at the loop period {dt} s, got '
                              f'dt = {law.dt}')
        matrices = (law.A, law.B, law.C, law.D)
    loop = LoopResponse(matrices, plant, dt, delay_steps)

    def rod_response(f: np.ndarray) -> np.ndarray:
        return loop.rod_response(np.exp(2j * math.pi * np.asarray(f) * dt))

    return describe_loop(loop, nonlinearity, command_range=command_range,
                         plant_response=rod_response, table=table)
