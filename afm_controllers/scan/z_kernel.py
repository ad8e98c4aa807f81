"""The z loop of contact mode compiled whole: tube, filter, controller and cantilever, one kernel.

:class:`afm_controllers.scan.z_loop.ZLoop` steps the z axis in Python, one call per part
and period; :func:`run_z_compiled` runs the same periods in one numba call per block,
in the same order of operations (the inline parts of
:mod:`afm_controllers.loop.loop_kernel`: the thermal truth (2.9)-(2.14), the amplifier's
limits, the controller's law, the filter's inverse).  What differs from the lateral
kernel: the actuator is any linear one (the tube's shell of Sections 2.5.2 and 3.5, a
lifted step ``y <- [A_d B_d] [y; P]`` of
:func:`afm_stage_sim.plant.rod.lifted_product`, which the Python loop calls too: the
two give the same numbers bit for bit), and the controller's
error is the lever's: in contact (:mod:`afm_controllers.scan.contact`) ``e_k = d_k -
delta_sp`` from the reading of ``h_k - (z_k + z_a)`` while in contact; in tapping mode
(:mod:`afm_controllers.scan.tapping`) ``e_k = A_sp - a_k`` from the envelope (4)-(5) over
the gap ``z_k + z_a - h_k`` and the detector (7), as :func:`~afm_controllers.scan.tapping.
tapping_step` steps them.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np
from numba import njit

from afm_controllers.loop.loop_kernel import (CompiledPlan, _command, _line_noise,
                                              _polarization, _scratch, commit_parts,
                                              kernel_constants, pack_parts, part_kinds,
                                              stage_covered)
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
from afm_stage_sim.plant.rod import lifted_product
from afm_stage_sim.plant.stage import Stage

__all__ = ['Z_ROWS', 'z_plan', 'run_z_compiled']

#: Rows of a z block's output.
Z_ROWS = ('time', 'deflection', 'free', 'measurement', 'displacement', 'command', 'field',
          'clamped', 'pinned')


@njit(cache=True, nogil=True)
def _z_block(h, units, lever, line, lifted, ys, tip, prm, cprm, st, ist, out, ctl_kind, A, b,
             c, d, g, x, xn, ff, pi, t_fb, t_ib, t_g, t_r, f_kind, f_fb, f_ib, f_g, f_r,
             has_zff, zff):
    # One period: the lever reads the cantilever at t_k, the controller answers its
    # error (plus the line-to-line feedforward, when learned), the filter and the truth
    # give P, the tube steps, its sensor reads.
    period = prm[0]
    white = prm[1]
    setpoint, approach, pull_off, lever_rms = cprm[0], cprm[1], cprm[2], cprm[3]
    sign, tapping, A0, growth, gain = cprm[4], cprm[5] > 0.5, cprm[6], cprm[7], cprm[8]
    y, p_last, f_last, contact = st[0], st[1], st[2], st[3] > 0.5
    amp, det = st[4], st[5]
    step = ist[0]
    period_ns = ist[1]
    n_state = ys.size
    nxt = np.empty(n_state)
    one_e, one_dt, one_out, one_status, one_trials, no_keep, no_rows = _scratch(period)
    done = 0
    for k in range(h.size):
        t = step * period_ns * 1e-9
        z = ys[tip]
        # The lever's state before this period: kept if the period is left to Python.
        amp0, det0, contact0 = amp, det, contact
        pinned = False
        if tapping:
            # tapping_step's operations, in its order.
            gap = z + approach - h[k]
            grown = amp + growth * (A0 - amp)
            cap = gap if gap > 0.0 else 0.0
            amp = cap if cap < grown else grown
            det = det + gain * (amp - det)
            contact = not cap > grown
            pinned = gap <= 0.0
            reading = det + lever_rms * lever[k]
        else:
            bend = h[k] - (z + approach)
            contact = bend > pull_off if contact else bend > 0.0
            reading = (bend if contact else 0.0) + lever_rms * lever[k]
        u = _command(ctl_kind, sign * (setpoint - reading), k, A, b, c, d, g, x, xn, prm[4],
                     prm[5], ff, pi, ist)
        if has_zff:
            u = u + zff[k]
        if not math.isfinite(u):
            amp, det, contact = amp0, det0, contact0
            break
        ok, field, e, P, clamped = _polarization(
            f_kind, u, prm, one_e, one_dt, one_out, one_status, one_trials, f_fb, f_ib, f_g,
            f_r, t_fb, t_ib, t_g, t_r, no_keep, no_rows, ist)
        if not ok:
            amp, det, contact = amp0, det0, contact0
            break
        f_last = e
        out[0, k] = t
        out[1, k] = reading
        out[2, k] = 0.0 if contact else 1.0
        out[3, k] = y
        out[4, k] = z
        out[5, k] = u
        out[6, k] = field
        out[7, k] = clamped
        out[8, k] = 1.0 if pinned else 0.0
        p_last = P
        lifted_product(lifted, ys, P, nxt)
        ys[:] = nxt
        step += 1
        y = ys[tip] + (_line_noise(line, step * period) + white * units[k])
        done += 1
    st[0] = y
    st[1] = p_last
    st[2] = f_last
    st[3] = 1.0 if contact else 0.0
    st[4] = amp
    st[5] = det
    ist[0] = step
    if ctl_kind == 1:
        ist[4] += done
    return done


def z_plan(stage: Stage, controller: Any, inverse_filter: Any) -> Optional[CompiledPlan]:
    """Return how :func:`run_z_compiled` runs this z loop, or None when it does not cover it."""
    if not stage_covered(stage, two_state=False):
        return None
    return part_kinds(controller, inverse_filter)


def run_z_compiled(plan: CompiledPlan, stage: Stage, controller: Any, inverse_filter: Any,
                   heights: np.ndarray, lever: np.ndarray, cantilever: np.ndarray,
                   state: np.ndarray, out: np.ndarray,
                   feedforward: Optional[np.ndarray] = None) -> int:
    """Run ``heights.size`` periods into ``out`` (rows :data:`Z_ROWS`).

    ``lever`` holds the lever's unit noise draws, ``cantilever`` the lever's
    ``kernel_constants``, ``state`` ``[in contact, A, a]`` (updated), ``feedforward`` the
    command added to the controller's at each period (:mod:`.z_feedforward`), if any.
    Return the periods done; fewer than asked means the next period needs the Python loop.
    """
    n = heights.size
    sensor = stage.sensor
    hysteresis = stage.hysteresis
    assert isinstance(hysteresis, ThermalHysteresis)       # z_plan checked it
    truth = hysteresis.kernel_view()
    packed = pack_parts(plan, controller, inverse_filter, truth)
    act = stage.actuator
    units = sensor.upcoming_units(n)
    prm = kernel_constants(stage, packed)
    ys = act.state
    st = np.array([stage.measurement, stage.polarization, stage.field, state[0], state[1],
                   state[2]])
    ist = np.array([stage.step_index, int(round(stage.period * 1e9)), 0, 0,
                    packed.feed_forward_at, 0], dtype=np.int64)
    A, b, c, d, g, x, xn = packed.controller
    f_fb, f_ib, f_g, f_r = packed.filter_arrays
    done = _z_block(np.ascontiguousarray(heights, dtype=float), units, lever,
                    sensor.line_components, act.lifted_step, ys, act.tip_index, prm,
                    np.asarray(cantilever, dtype=float), st, ist, out, plan.controller_kind,
                    A, b, c, d, g, x, xn, packed.feed_forward, packed.pi, truth.fb, truth.ib,
                    truth.g_tab, truth.r_tab, plan.filter_kind, f_fb, f_ib, f_g, f_r,
                    feedforward is not None,
                    np.zeros(1) if feedforward is None
                    else np.ascontiguousarray(feedforward, dtype=float))
    sensor.skip_units(done)
    act.state = ys
    stage.commit_steps(done, polarization=st[1], field=st[2], measurement=st[0],
                       clamped=int(ist[2]))
    commit_parts(plan, controller, inverse_filter, packed, ist)
    state[:] = st[3:6]
    return int(done)
