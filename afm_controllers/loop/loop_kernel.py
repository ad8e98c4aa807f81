"""The offline closed loop of Figure 6.1 compiled whole: stage, filter, controller, one kernel.

:func:`afm_controllers.loop.loop.run_closed_loop` steps the loop in Python, one call per
part and period; that call path cost as much as the model arithmetic itself
(docs/benchmarks.md, choices in the code).
:func:`run_compiled` runs the same periods in one numba call per block, with the same
arithmetic in the same order, so the arrays it returns equal the Python loop's bit
for bit (tested), for the configurations it covers:

* the truth: thermal hysteresis (2.9)-(2.14) stepped by the packed kernel of
  :mod:`afm_stage_sim.hysteresis.thermal`, amplifier limits, a two-state actuator
  (the lumped rod's lifted trapezoid step, (3.61)-(3.62)), no drift, and the sensor
  ``y = u + s + n`` (Section 6.1) without quantization: the line noise ``s`` is
  computed here, the high-pass noise ``n`` is the sensor's own stream, drawn ahead
  and consumed as used;
* the controller: a :class:`~afm_controllers.design.statespace.StateSpaceController`
  (H2 / H-infinity with anti-windup), the PI or P law of
  :class:`~afm_controllers.design.pi.PIController` (5.7), or the scan's open-loop
  feed-forward;
* the filter: the thermal model's inverse (Algorithm 7's bracketing, one target a
  period), the linear filter, or none (the command drives the rod as ``P``).

:func:`compiled_plan` says whether a loop is covered; ``run_closed_loop`` falls back
to Python otherwise.  Anything unusual inside a block (a non-finite error,
command or field) ends the block early; the Python loop then takes that period and
raises what it always raised.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Optional

import numpy as np
from numba import njit

from afm_controllers.design.pi import PIController
from afm_controllers.design.statespace import StateSpaceController, _step
from afm_stage_sim.hysteresis.hem import InverseStatus
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis, forward_kernel, inverse_kernel
from afm_stage_sim.plant.stage import Stage

__all__ = ['CompiledPlan', 'PackedParts', 'compiled_plan', 'commit_parts', 'pack_parts',
           'part_kinds', 'run_compiled', 'stage_covered']

# Kinds of controller and filter the kernel steps.
_CTL_STATE_SPACE, _CTL_FEED_FORWARD, _CTL_PI, _CTL_P = 0, 1, 2, 3
_FILTER_MODEL, _FILTER_LINEAR, _FILTER_NONE = 0, 1, 2
_CLAMPED_LOW = int(InverseStatus.CLAMPED_LOW)
_CLAMPED_HIGH = int(InverseStatus.CLAMPED_HIGH)

# Rows of the block's output, in ClosedLoopRun's order without temperature (constant
# without drift, filled in by the caller).
ROWS = ('time', 'reference', 'measurement', 'displacement', 'command', 'field', 'velocity',
        'polarization', 'clamped')

# st: [u, v, y, P, field]; ist: [step, period_ns, stage clamped, controller saturated,
# feed-forward position, filter clamped]; prm: [period, white_scale, E_min, E_max,
# u_min, u_max, filter E_min, E_max, P_max, inverse e_lo, e_hi, p_tol, e_tol,
# filter E_offset].


@njit(cache=True, nogil=True, inline='always')
def _pi_law(err, pi, p_only, ist):
    # PIController.step, pi = [K_c, dt, T_i, u_min, u_max, e0, u0, integral, output].
    if err >= pi[5]:
        u = pi[4]
    elif err <= -pi[5]:
        u = pi[3]
    elif p_only:
        u = min(max(pi[6] + pi[0] * err, pi[3]), pi[4])
    else:
        candidate = pi[7] + pi[0] * pi[1] / pi[2] * err
        if err > 0 and candidate + pi[0] * err > pi[4]:
            candidate = max(pi[7], pi[4] - pi[0] * err)
        elif err < 0 and candidate + pi[0] * err < pi[3]:
            candidate = min(pi[7], pi[3] - pi[0] * err)
        pi[7] = candidate
        u = min(max(pi[7] + pi[0] * err, pi[3]), pi[4])
    if u == pi[3] or u == pi[4]:
        ist[3] += 1
    pi[8] = u
    return u


@njit(cache=True, nogil=True, inline='always')
def _command(ctl_kind, err, k, A, b, c, d, g, x, xn, u_min, u_max, ff, pi, ist):
    # The controller's u_k (C/m^2); NaN, with no state touched, for a non-finite error.
    if ctl_kind == _CTL_FEED_FORWARD:
        return ff[ist[4] + k]
    if not math.isfinite(err):
        return math.nan
    if ctl_kind != _CTL_STATE_SPACE:
        return _pi_law(err, pi, ctl_kind == _CTL_P, ist)
    v = _step(A, b, c, d, g, x, xn, err, u_min, u_max)
    if v > u_max or v < u_min:
        ist[3] += 1
        return u_max if v > u_max else u_min
    return v


@njit(cache=True, nogil=True, inline='always')
def _filter_field(f_kind, u, prm, one_e, one_dt, one_out, one_status, one_trials, f_fb, f_ib,
                  f_g, f_r, ist):
    # InverseFilter.step: the model's inverse (clamped targets counted) or linear scaling.
    if f_kind == _FILTER_MODEL:
        one_e[0] = u
        inverse_kernel(one_e, one_dt, one_out, one_status, one_trials, f_fb, f_ib, f_g, f_r,
                       prm[9], prm[10], prm[11], prm[12])
        if one_status[0] == _CLAMPED_LOW or one_status[0] == _CLAMPED_HIGH:
            ist[5] += 1
        return one_out[0]
    field = prm[13] + u * prm[7] / prm[8]
    if field > prm[7]:
        ist[5] += 1
        return prm[7]
    if field < prm[6]:
        ist[5] += 1
        return prm[6]
    return field


@njit(cache=True, nogil=True, inline='always')
def _scratch(period):
    # The one-element buffers the filter's and the truth's kernels step a period through,
    # and the empty ones for what a loop does not keep.
    return (np.empty(1), np.full(1, period), np.empty(1), np.zeros(1, dtype=np.int8),
            np.zeros(1, dtype=np.int64), np.empty(0, dtype=np.int64), np.empty((0, 0)))


@njit(cache=True, nogil=True, inline='always')
def _polarization(f_kind, u, prm, one_e, one_dt, one_out, one_status, one_trials, f_fb, f_ib,
                  f_g, f_r, t_fb, t_ib, t_g, t_r, no_keep, no_rows, ist):
    # The filter's field for u, then Stage.advance: the amplifier's limits and the
    # truth's thermal step.  Returns (ok, field commanded, field held, P, clamped); not
    # ok for a non-finite field, nothing stepped.  Without a filter u drives as P.
    if f_kind == _FILTER_NONE:
        return True, math.nan, math.nan, u, 0.0
    field = _filter_field(f_kind, u, prm, one_e, one_dt, one_out, one_status, one_trials,
                          f_fb, f_ib, f_g, f_r, ist)
    if not math.isfinite(field):
        return False, field, field, math.nan, 0.0
    e = field
    clamped = 0.0
    if e < prm[2]:
        e = prm[2]
        clamped = 1.0
    elif e > prm[3]:
        e = prm[3]
        clamped = 1.0
    if clamped:
        ist[2] += 1
    one_e[0] = e
    forward_kernel(one_e, one_dt, one_out, t_fb, t_ib, t_g, t_r, no_keep, no_rows)
    return True, field, e, one_out[0], clamped


@njit(cache=True, nogil=True, inline='always')
def _line_noise(line, ts):
    # s(t) of Sensor.noise: the 60 Hz fundamental and its harmonics (m).
    s = 0.0
    for h in range(line.shape[0]):
        s += line[h, 0] * math.sin(line[h, 1] * ts + line[h, 2])
    return s


@njit(cache=True, nogil=True)
def _block(ref, units, line, rod, prm, st, ist, out, ctl_kind, A, b, c, d, g, x, xn, ff,
           pi, t_fb, t_ib, t_g, t_r, f_kind, f_fb, f_ib, f_g, f_r):
    # One period is run_closed_loop's body with Stage.advance, Sensor.measure and the
    # parts' step() inlined, in their order of operations.  Returns the periods done.
    period = prm[0]
    white = prm[1]
    a00, a01, a10, a11, b0, b1 = rod[0], rod[1], rod[2], rod[3], rod[4], rod[5]
    ru, rv, y, p_last, f_last = st[0], st[1], st[2], st[3], st[4]
    step = ist[0]
    period_ns = ist[1]
    one_e, one_dt, one_out, one_status, one_trials, no_keep, no_rows = _scratch(period)
    done = 0
    for k in range(ref.size):
        t = step * period_ns * 1e-9
        r = ref[k]
        u = _command(ctl_kind, r - y, k, A, b, c, d, g, x, xn, prm[4], prm[5], ff, pi, ist)
        if not math.isfinite(u):
            break
        ok, field, e, P, clamped = _polarization(
            f_kind, u, prm, one_e, one_dt, one_out, one_status, one_trials, f_fb, f_ib, f_g,
            f_r, t_fb, t_ib, t_g, t_r, no_keep, no_rows, ist)
        if not ok:
            break
        f_last = e
        out[0, k] = t
        out[1, k] = r
        out[2, k] = y
        out[3, k] = ru
        out[4, k] = u
        out[5, k] = field
        out[6, k] = rv
        out[7, k] = p_last
        out[8, k] = clamped
        p_last = P
        # The lumped rod's lifted step, then the sensor y = u + s + n.
        u_new = a00 * ru + a01 * rv + b0 * P
        rv = a10 * ru + a11 * rv + b1 * P
        ru = u_new
        step += 1
        y = ru + (_line_noise(line, step * period) + white * units[k])
        done += 1
    st[0] = ru
    st[1] = rv
    st[2] = y
    st[3] = p_last
    st[4] = f_last
    ist[0] = step
    if ctl_kind == _CTL_FEED_FORWARD:
        ist[4] += done
    return done


class CompiledPlan(NamedTuple):
    """How :func:`run_compiled` steps a loop: which controller and which filter kernel."""

    controller_kind: int
    filter_kind: int


def stage_covered(stage: Stage, *, two_state: bool = True) -> bool:
    """Return whether the kernels step this stage: thermal truth, no drift, no quantization.

    ``two_state``: the lateral kernel's actuator must also be the two-state lumped rod
    (the z loop's steps any linear actuator).
    """
    actuator = getattr(stage, 'actuator', None)
    if type(stage) is not Stage or stage.drift.enabled or \
            not isinstance(stage.hysteresis, ThermalHysteresis) or \
            stage.sensor.params.quantization > 0:
        return False
    return not two_state or getattr(actuator, 'scalar_coefficients', None) is not None


def part_kinds(controller: Any, inverse_filter: Any) -> Optional[CompiledPlan]:
    """Return the kernel kinds of a controller and a filter, or None when one is not covered."""
    if isinstance(controller, StateSpaceController):
        ctl = _CTL_STATE_SPACE
    elif isinstance(controller, PIController) and controller.gains.law in ('pi', 'p'):
        ctl = _CTL_PI if controller.gains.law == 'pi' else _CTL_P
    elif hasattr(controller, 'kernel_values'):
        ctl = _CTL_FEED_FORWARD         # the scan's open-loop drive
    else:
        return None
    from afm_controllers.filters.inverse_filter import InverseFilter
    if inverse_filter is None:
        kind = _FILTER_NONE
    elif type(inverse_filter) is not InverseFilter:
        return None        # an adaptive filter observes each measurement
    elif inverse_filter.kind == 'model' and inverse_filter.rate_dependent:
        kind = _FILTER_MODEL
    elif inverse_filter.kind == 'linear':
        kind = _FILTER_LINEAR
    else:
        return None
    return CompiledPlan(ctl, kind)


def compiled_plan(stage: Stage, controller: Any, inverse_filter: Any) -> Optional[CompiledPlan]:
    """Return how the compiled kernel runs this loop, or None when it does not cover it."""
    if not stage_covered(stage):
        return None
    return part_kinds(controller, inverse_filter)


class PackedParts(NamedTuple):
    """A controller's and a filter's state and constants as the kernels take them."""

    controller: tuple       # (A, b, c, d, g, x, xn) of a state-space law, else empty
    u_limits: tuple
    feed_forward: np.ndarray
    feed_forward_at: int
    pi: np.ndarray          # [K_c, dt, T_i, u_min, u_max, e0, u0, integral, output]
    filter_arrays: tuple
    inverse: tuple          # (e_lo, e_hi, p_tol, e_tol) of the model's inverse
    filter_limits: tuple    # (E_min, E_max, P_max)
    filter_offset: float    # a linear filter's E_offset


def pack_parts(plan: CompiledPlan, controller: Any, inverse_filter: Any,
               truth: Any) -> PackedParts:
    """Return the kernels' view of the controller and filter of ``plan``.

    ``truth`` (the stage's thermal kernel view) stands in for the filter's arrays
    where the kernel does not read them but needs arrays of their types.
    """
    empty = np.zeros(0)
    ss: tuple = (np.zeros((0, 0)), empty, empty, 0.0, empty, empty, empty)
    u_lim = (-np.inf, np.inf)
    ff, ff_pos, pi = empty, 0, empty
    if plan.controller_kind == _CTL_STATE_SPACE:
        A, b, c, d, g, x, xn = controller.kernel_arrays()
        ss = (A, b, c, float(d), g, x, xn)
        u_lim = (controller.u_min, controller.u_max)
    elif plan.controller_kind == _CTL_FEED_FORWARD:
        ff, ff_pos = controller.kernel_values()
    else:
        gains = controller.gains
        pi = np.array([gains.Kc, controller.dt, gains.Ti, gains.u_min, gains.u_max, gains.e0,
                       gains.u0, controller.integral, controller.output])
    if plan.filter_kind == _FILTER_MODEL:
        view = inverse_filter.thermal_kernel_view()
        f_arrays = (view.fb, view.ib, view.g_tab, view.r_tab)
        inverse = (view.e_lo, view.e_hi, view.p_tol, view.e_tol)
    else:
        f_arrays = tuple(truth[:4])
        inverse = (0.0, 0.0, 0.0, 0.0)
    f_lim = (inverse_filter.E_min, inverse_filter.E_max, inverse_filter.P_max) \
        if inverse_filter is not None else (0.0, 0.0, 1.0)
    offset = float(getattr(inverse_filter, 'E_offset', 0.0))
    return PackedParts(ss, u_lim, ff, ff_pos, pi, f_arrays, inverse, f_lim, offset)


def kernel_constants(stage: Stage, packed: PackedParts) -> np.ndarray:
    """Return a block's ``prm``: the stage's, the controller's and the filter's constants."""
    limits = stage.limits
    return np.array((stage.period, stage.sensor.white_scale, limits.E_min, limits.E_max) +
                    packed.u_limits + packed.filter_limits + packed.inverse +
                    (packed.filter_offset,))


def commit_parts(plan: CompiledPlan, controller: Any, inverse_filter: Any, packed: PackedParts,
                 ist: np.ndarray) -> None:
    """Write back what a kernel block did to the controller and filter (``ist`` its counters)."""
    if plan.controller_kind == _CTL_FEED_FORWARD:
        controller.kernel_advance(int(ist[4]) - packed.feed_forward_at)
    else:
        controller.saturated_steps += int(ist[3])
    if packed.pi.size:
        controller.integral, controller.output = float(packed.pi[7]), float(packed.pi[8])
    if inverse_filter is not None:
        inverse_filter.clamp_count += int(ist[5])


def run_compiled(plan: CompiledPlan, stage: Stage, controller: Any, inverse_filter: Any,
                 reference: np.ndarray, out: np.ndarray) -> int:
    """Run ``reference.size`` periods into ``out`` (rows :data:`ROWS`); return the periods done.

    Fewer than asked means the next period needs the Python loop (it raises
    for a non-finite value); every part's state is where the last period left it.
    """
    n = reference.size
    sensor = stage.sensor
    hysteresis = stage.hysteresis
    assert isinstance(hysteresis, ThermalHysteresis)        # compiled_plan checked it
    truth = hysteresis.kernel_view()
    rod = np.array(stage.actuator.scalar_coefficients)
    packed = pack_parts(plan, controller, inverse_filter, truth)
    if plan.controller_kind == _CTL_FEED_FORWARD:
        # The kernel does not check bounds: past the commands, the Python loop raises.
        n = min(n, packed.feed_forward.size - packed.feed_forward_at)
    units = sensor.upcoming_units(n)
    prm = kernel_constants(stage, packed)
    act = stage.actuator
    st = np.array([act.displacement, act.velocity, stage.measurement, stage.polarization,
                   stage.field])
    ist = np.array([stage.step_index, int(round(stage.period * 1e9)), 0, 0,
                    packed.feed_forward_at, 0], dtype=np.int64)
    A, b, c, d, g, x, xn = packed.controller
    f_fb, f_ib, f_g, f_r = packed.filter_arrays
    done = _block(np.ascontiguousarray(reference[:n], dtype=float), units, sensor.line_components,
                  rod, prm, st, ist, out, plan.controller_kind, A, b, c, d, g, x, xn,
                  packed.feed_forward, packed.pi, truth.fb, truth.ib, truth.g_tab, truth.r_tab,
                  plan.filter_kind, f_fb, f_ib, f_g, f_r)
    sensor.skip_units(done)
    act.state = st[:2]
    stage.commit_steps(done, polarization=st[3], field=st[4], measurement=st[2],
                       clamped=int(ist[2]))
    commit_parts(plan, controller, inverse_filter, packed, ist)
    return int(done)
