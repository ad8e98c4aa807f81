"""Compiled inner loops (numba) of the fast forward, inverse and thermal models.

Pure loops over flat arrays; the public, validated API is in
:mod:`afm_stage_sim.hysteresis.hem` and :mod:`afm_stage_sim.hysteresis.thermal`.  Layout shared by
the relay kernels:

* ``thr``: ``[alpha sorted ascending (n), beta sorted ascending (n)]`` with
  ``alpha = Ec - Ee`` (up) and ``beta = -Ec - Ee`` (down) switching fields;
* ``perm``: the flat kernel index of each sorted threshold, same layout;
* ``weight``: ``W_ij`` (flat), ``delta``: the kernel states +-1 (int8, flat);
* ``fs = [E_prev, S]`` with ``S = sum W delta``, ``ist = [ia, jb]`` where
  ``ia = #{alpha <= E_prev}`` and ``jb = #{beta < E_prev}`` (the walk invariant);
* ``lin = [phi, offset, P_R]``: ``P = phi E + offset + P_R S``.
"""

import math

import numpy as np
from numba import njit

STATUS_EXACT = 0
STATUS_SWITCHING_FIELD = 1
STATUS_CLAMPED_LOW = 2
STATUS_CLAMPED_HIGH = 3


@njit(cache=True, nogil=True)
def _walk(e, n, thr, perm, weight, delta, e_prev, S, ia, jb):
    # Move the field from e_prev to e, flipping every kernel whose threshold
    # is crossed (Algorithms 2-4); returns the new (S, ia, jb).
    if e > e_prev:
        while ia < n and thr[ia] <= e:
            r = perm[ia]
            if delta[r] < 0:
                delta[r] = 1
                S += 2.0 * weight[r]
            ia += 1
        while jb < n and thr[n + jb] < e:
            jb += 1
    elif e < e_prev:
        while jb > 0 and thr[n + jb - 1] >= e:
            jb -= 1
            r = perm[n + jb]
            if delta[r] > 0:
                delta[r] = -1
                S -= 2.0 * weight[r]
        while ia > 0 and thr[ia - 1] > e:
            ia -= 1
    return S, ia, jb


@njit(cache=True, nogil=True)
def relay_forward(E, out, thr, perm, weight, delta, fs, ist, lin):
    """Forward model over the samples ``E``; writes ``out`` and updates the state."""
    n = weight.size
    e_prev = fs[0]
    S = fs[1]
    ia = ist[0]
    jb = ist[1]
    phi = lin[0]
    off = lin[1]
    pr = lin[2]
    for k in range(E.size):
        e = E[k]
        S, ia, jb = _walk(e, n, thr, perm, weight, delta, e_prev, S, ia, jb)
        e_prev = e
        out[k] = phi * e + off + pr * S
    fs[0] = e_prev
    fs[1] = S
    ist[0] = ia
    ist[1] = jb


@njit(cache=True, nogil=True)
def relay_forward_one(e, thr, perm, weight, delta, fs, ist, lin):
    """:func:`relay_forward` of one sample: returns ``P`` (scalars in and out)."""
    S, ia, jb = _walk(e, weight.size, thr, perm, weight, delta, fs[0], fs[1], ist[0], ist[1])
    fs[0] = e
    fs[1] = S
    ist[0] = ia
    ist[1] = jb
    return lin[0] * e + lin[1] + lin[2] * S


@njit(cache=True, nogil=True)
def _invert_one(target, n, thr, perm, weight, delta, e_prev, S, ia, jb, phi, off, pr, e_lo, e_hi):
    # One target of Algorithms 5-7 from the state (e_prev, S, ia, jb); flips the
    # kernels passed on the way and returns (e, status, S, ia, jb).  The caller
    # settles the state at e with _walk.
    p_cur = phi * e_prev + off + pr * S
    st = STATUS_EXACT
    e = e_prev
    if target > p_cur:
        start = e_prev
        while True:
            nxt = thr[ia] if ia < n else np.inf
            if nxt > e_hi:
                if target <= phi * e_hi + off + pr * S:
                    e = max((target - off - pr * S) / phi, start)
                else:
                    e = e_hi
                    st = STATUS_CLAMPED_HIGH
                break
            if target < phi * nxt + off + pr * S:
                e = min(max((target - off - pr * S) / phi, start), np.nextafter(nxt, -np.inf))
                break
            r = perm[ia]
            if delta[r] < 0:
                delta[r] = 1
                S += 2.0 * weight[r]
            ia += 1
            start = nxt
            p_at = phi * nxt + off + pr * S
            if target <= p_at:
                e = nxt
                if target < p_at:
                    st = STATUS_SWITCHING_FIELD
                break
    elif target < p_cur:
        start = e_prev
        while True:
            nxt = thr[n + jb - 1] if jb > 0 else -np.inf
            if nxt < e_lo:
                if target >= phi * e_lo + off + pr * S:
                    e = min((target - off - pr * S) / phi, start)
                else:
                    e = e_lo
                    st = STATUS_CLAMPED_LOW
                break
            if target > phi * nxt + off + pr * S:
                e = max(min((target - off - pr * S) / phi, start), np.nextafter(nxt, np.inf))
                break
            jb -= 1
            r = perm[n + jb]
            if delta[r] > 0:
                delta[r] = -1
                S -= 2.0 * weight[r]
            start = nxt
            p_at = phi * nxt + off + pr * S
            if target >= p_at:
                e = nxt
                if target > p_at:
                    st = STATUS_SWITCHING_FIELD
                break
    return e, st, S, ia, jb


@njit(cache=True, nogil=True)
def relay_inverse(P, E_out, status, thr, perm, weight, delta, fs, ist, lin, e_lo, e_hi, clamp):
    """Inverse model (Algorithms 5-7): fields reaching the targets ``P``.

    Between switching events ``P`` is affine in ``E`` with slope ``phi``, so each
    piece is solved exactly.  A target inside a jump gets the switching field.
    Returns -1, or the index of the first unreachable target when ``clamp`` is
    false (the state is then partly advanced; the caller restores it).
    """
    n = weight.size
    e_prev = fs[0]
    S = fs[1]
    ia = ist[0]
    jb = ist[1]
    phi = lin[0]
    off = lin[1]
    pr = lin[2]
    for k in range(P.size):
        e, st, S, ia, jb = _invert_one(P[k], n, thr, perm, weight, delta, e_prev, S, ia, jb,
                                       phi, off, pr, e_lo, e_hi)
        if st >= STATUS_CLAMPED_LOW and not clamp:
            fs[0] = e_prev
            fs[1] = S
            ist[0] = ia
            ist[1] = jb
            return k
        # Settle every threshold at e itself (ties) and the other pointer.
        S, ia, jb = _walk(e, n, thr, perm, weight, delta, e_prev, S, ia, jb)
        e_prev = e
        E_out[k] = e
        status[k] = st
    fs[0] = e_prev
    fs[1] = S
    ist[0] = ia
    ist[1] = jb
    return -1


@njit(cache=True, nogil=True)
def relay_inverse_one(target, thr, perm, weight, delta, fs, ist, lin, e_lo, e_hi):
    """:func:`relay_inverse` of one target, clamping: returns ``(field, status)``.

    The streaming path's form: scalars in and out, so a call unboxes no
    one-sample buffers.
    """
    n = weight.size
    e_prev = fs[0]
    e, st, S, ia, jb = _invert_one(target, n, thr, perm, weight, delta, e_prev, fs[1], ist[0],
                                   ist[1], lin[0], lin[1], lin[2], e_lo, e_hi)
    S, ia, jb = _walk(e, n, thr, perm, weight, delta, e_prev, S, ia, jb)
    fs[0] = e
    fs[1] = S
    ist[0] = ia
    ist[1] = jb
    return e, st


@njit(cache=True, nogil=True)
def _interp(table, mu, mu0, inv_h):
    # Linear interpolation on a uniform grid; the caller keeps mu inside it.
    t = (mu - mu0) * inv_h
    i = int(t)
    if i >= table.size - 1:
        return table[table.size - 1]
    f = t - i
    return table[i] + f * (table[i + 1] - table[i])


@njit(cache=True, nogil=True)
def thermal_forward(E, dt, out, ec, ee, weight, x, prm, g_tab, g_meta, r_tab, r_meta):
    """Thermally activated kernels (2.9)-(2.14), backward Euler in ``x_+``.

    ``prm = [eta, P_R, beta, tau, mu_quiet, x_snap]``; ``g_tab`` tabulates
    ``g(mu) = 1/(sqrt(pi) erfcx(-mu)) - max(-mu, 0)`` on ``[g_meta[0], mu_quiet]``
    and ``r_tab`` the rate fraction ``r(mu)`` on ``[0, mu_quiet]``.  A fraction
    within ``x_snap`` of 1 (0) that moves only towards it is set to 1 (0): the
    rounded recursion stalls short of the bound (``thermal.X_SNAP``).
    """
    eta = prm[0]
    pr = prm[1]
    beta = prm[2]
    inv_tau = 1.0 / prm[3]
    mq = prm[4]
    snap = prm[5]
    snap_hi = 1.0 - snap
    inv_eta = 1.0 / eta
    inv_eb = 1.0 / (eta * beta)
    g0 = g_meta[0]
    g_ih = g_meta[1]
    r_ih = r_meta[1]
    n = weight.size
    for k in range(E.size):
        e = E[k]
        h = dt[k]
        total = 0.0
        for m in range(n):
            eloc = e + ee[m]
            mu_p = (eloc + ec[m]) * inv_eb
            mu_n = (eloc - ec[m]) * inv_eb
            xp = x[m]
            if mu_p > mq and mu_n < -mq:
                # Both barriers high: rates and well corrections vanish.
                total += weight[m] * (eloc * inv_eta + pr * (2.0 * xp - 1.0))
                continue
            # Positive well: mean correction and rate to the negative well.
            if mu_p >= mq:
                gp = 0.0
                rp = 0.0
            else:
                if mu_p < g0:
                    z = -mu_p
                    gp = 0.5 / z - 0.5 / z ** 3 + 1.25 / z ** 5
                else:
                    gp = _interp(g_tab, mu_p, g0, g_ih)
                gp += max(-mu_p, 0.0)
                rp = 1.0 if mu_p < 0.0 else _interp(r_tab, mu_p, 0.0, r_ih)
            nm = -mu_n
            if nm >= mq:
                gn = 0.0
                rn = 0.0
            else:
                if nm < g0:
                    z = -nm
                    gn = 0.5 / z - 0.5 / z ** 3 + 1.25 / z ** 5
                else:
                    gn = _interp(g_tab, nm, g0, g_ih)
                gn += max(-nm, 0.0)
                rn = 1.0 if nm < 0.0 else _interp(r_tab, nm, 0.0, r_ih)
            p_pm = rp * inv_tau
            p_mp = rn * inv_tau
            xp = (xp + h * p_mp) / (1.0 + h * (p_mp + p_pm))
            if p_pm == 0.0 and p_mp > 0.0 and xp >= snap_hi:
                xp = 1.0
            elif p_mp == 0.0 and p_pm > 0.0 and xp <= snap:
                xp = 0.0
            x[m] = xp
            lin = eloc * inv_eta
            p_pos = pr + lin + beta * gp
            p_neg = -pr + lin - beta * gn
            total += weight[m] * (xp * p_pos + (1.0 - xp) * p_neg)
        out[k] = total


@njit(cache=True, nogil=True)
def _thermal_wake(r, weight, ee, x, pos, active, ist, agg):
    # Move a frozen kernel back to the active list, taking its share out of the sums.
    if pos[r] < 0:
        na = ist[2]
        active[na] = r
        pos[r] = na
        ist[2] = na + 1
        w = weight[r]
        agg[0] -= w
        agg[1] -= w * ee[r]
        agg[2] -= w * (2.0 * x[r] - 1.0)


@njit(cache=True, nogil=True)
def thermal_forward_sparse(E, dt, out, ec, ee, weight, x, prm, g_tab, g_meta, r_tab, r_meta,
                           thr, perm, up_k, dn_k, pos, active, ist, agg, keep, rows):
    """:func:`thermal_forward` visiting only kernels that can change.

    A kernel is *frozen* when nothing in it can move: both barriers high
    (``dn_k < E < up_k``), or fully positive (``x_+ == 1``) with the positive
    barrier high (``E > dn_k``), or fully negative (``x_+ == 0``) with the
    negative barrier high (``E < up_k``).  Its output is then
    ``w (E_loc/eta + P_R (2 x_+ - 1))`` and sits in three running sums
    ``agg = [sum w, sum w Ee, sum w (2 x_+ - 1)]``.  ``up_k``/``dn_k`` are the
    fields ``Ec - Ee - d`` and ``-Ec - Ee + d`` with ``d`` a little more than
    ``mu_quiet eta beta``; a field crossing them (sorted in ``thr``/``perm`` as
    for the relays, pointers ``ist[0:2]``) wakes the kernel, and an active
    kernel freezes as soon as its condition holds.  Same results as the dense
    loop up to summation order.

    ``keep`` (ascending sample indices, may be empty) selects samples whose
    per-kernel outputs ``x_+ <P_+> + (1 - x_+) <P_->`` (2.14), unweighted, are
    written to ``rows[keep position, kernel]`` -- the regressors of the thermal
    identification, which are linear in the weights for fixed ``eta, beta, tau``.

    The per-kernel update is written out again here rather than shared with
    :func:`thermal_forward` through a helper: a numba helper returning a tuple
    doubled the time per sample (docs/benchmarks.md, choices in the code).
    """
    eta = prm[0]
    pr = prm[1]
    beta = prm[2]
    inv_tau = 1.0 / prm[3]
    mq = prm[4]
    snap = prm[5]
    snap_hi = 1.0 - snap
    inv_eta = 1.0 / eta
    inv_eb = 1.0 / (eta * beta)
    g0 = g_meta[0]
    g_ih = g_meta[1]
    r_ih = r_meta[1]
    n = weight.size
    kp = 0
    for k in range(E.size):
        e = E[k]
        h = dt[k]
        record = kp < keep.size and keep[kp] == k
        e_prev = agg[3]
        ia = ist[0]
        jb = ist[1]
        if e > e_prev:
            while ia < n and thr[ia] <= e:
                _thermal_wake(perm[ia], weight, ee, x, pos, active, ist, agg)
                ia += 1
            while jb < n and thr[n + jb] < e:
                jb += 1
        elif e < e_prev:
            while jb > 0 and thr[n + jb - 1] >= e:
                jb -= 1
                _thermal_wake(perm[n + jb], weight, ee, x, pos, active, ist, agg)
            while ia > 0 and thr[ia - 1] > e:
                ia -= 1
        ist[0] = ia
        ist[1] = jb
        agg[3] = e
        total = 0.0
        i = 0
        while i < ist[2]:
            m = active[i]
            eloc = e + ee[m]
            mu_p = (eloc + ec[m]) * inv_eb
            mu_n = (eloc - ec[m]) * inv_eb
            xp = x[m]
            if mu_p >= mq:
                gp = 0.0
                rp = 0.0
            else:
                if mu_p < g0:
                    z = -mu_p
                    gp = 0.5 / z - 0.5 / z ** 3 + 1.25 / z ** 5
                else:
                    gp = _interp(g_tab, mu_p, g0, g_ih)
                gp += max(-mu_p, 0.0)
                rp = 1.0 if mu_p < 0.0 else _interp(r_tab, mu_p, 0.0, r_ih)
            nm = -mu_n
            if nm >= mq:
                gn = 0.0
                rn = 0.0
            else:
                if nm < g0:
                    z = -nm
                    gn = 0.5 / z - 0.5 / z ** 3 + 1.25 / z ** 5
                else:
                    gn = _interp(g_tab, nm, g0, g_ih)
                gn += max(-nm, 0.0)
                rn = 1.0 if nm < 0.0 else _interp(r_tab, nm, 0.0, r_ih)
            p_pm = rp * inv_tau
            p_mp = rn * inv_tau
            xp = (xp + h * p_mp) / (1.0 + h * (p_mp + p_pm))
            if p_pm == 0.0 and p_mp > 0.0 and xp >= snap_hi:
                xp = 1.0
            elif p_mp == 0.0 and p_pm > 0.0 and xp <= snap:
                xp = 0.0
            x[m] = xp
            above = e > dn_k[m]
            below = e < up_k[m]
            if (above and (below or xp == 1.0)) or (below and xp == 0.0):
                w = weight[m]
                agg[0] += w
                agg[1] += w * ee[m]
                agg[2] += w * (2.0 * xp - 1.0)
                last = active[ist[2] - 1]
                active[i] = last
                pos[last] = i
                pos[m] = -1
                ist[2] -= 1
                continue
            lin = eloc * inv_eta
            p_pos = pr + lin + beta * gp
            p_neg = -pr + lin - beta * gn
            kout = xp * p_pos + (1.0 - xp) * p_neg
            total += weight[m] * kout
            if record:
                rows[kp, m] = kout
            i += 1
        out[k] = total + (e * agg[0] + agg[1]) / eta + pr * agg[2]
        if record:
            for m in range(n):
                if pos[m] < 0:
                    rows[kp, m] = (e + ee[m]) / eta + pr * (2.0 * x[m] - 1.0)
            kp += 1


# Packed state of one thermal model: a call unboxes 9 arrays instead of 23 (numba
# unboxes each array argument of a call from Python, docs/benchmarks.md).  With n kernels:
#   fb = [ec | ee | weight | x | up_k | dn_k | thr (2n) | agg (4) | prm (6) | g_meta (2) |
#         r_meta (2) | hint (6)]
#   ib = [perm (2n) | pos | active | ist (3)]
# hint = [P at the current state (NaN: unknown), the last inverse step's slope dP/dE
# (0: unknown), its creep, and three floats of scratch]: the inverse's first guess, and
# its step's one-sample arrays without an allocation a call.
PACKED_FLOAT_EXTRA = 20
PACKED_INT_EXTRA = 3


@njit(cache=True, nogil=True, inline='always')
def _unpack(fb, ib):
    n = (ib.size - PACKED_INT_EXTRA) // 4
    t = 8 * n
    return (fb[0:n], fb[n:2 * n], fb[2 * n:3 * n], fb[3 * n:4 * n], fb[4 * n:5 * n],
            fb[5 * n:6 * n], fb[6 * n:t], fb[t:t + 4], fb[t + 4:t + 10], fb[t + 10:t + 12],
            fb[t + 12:t + 14], ib[0:2 * n], ib[2 * n:3 * n], ib[3 * n:4 * n],
            ib[4 * n:4 * n + 3], fb[t + 14:t + 20])


@njit(cache=True, nogil=True)
def thermal_forward_packed(E, dt, out, fb, ib, g_tab, r_tab, keep, rows):
    """:func:`thermal_forward_sparse` on the packed state ``fb``, ``ib`` (layout above)."""
    ec, ee, weight, x, up_k, dn_k, thr, agg, prm, g_meta, r_meta, perm, pos, active, ist, \
        hint = _unpack(fb, ib)
    thermal_forward_sparse(E, dt, out, ec, ee, weight, x, prm, g_tab, g_meta, r_tab, r_meta,
                           thr, perm, up_k, dn_k, pos, active, ist, agg, keep, rows)
    if E.size:
        hint[0] = out[E.size - 1]


@njit(cache=True, nogil=True, inline='always')
def _thermal_output(e, h, xm, ecm, eem, inv_eta, pr, beta, inv_tau, mq, snap, inv_eb,
                    g_tab, g0, g_ih, r_tab, r_ih):
    # One kernel's output (2.14) after a step of h at field e from x_+ = xm,
    # without writing the state (the inverse's trial steps).  The forward loops
    # keep their own copy of this update: sharing it there as an inlined helper
    # returning (x_+, output) doubled their time per sample (docs/benchmarks.md).
    eloc = e + eem
    mu_p = (eloc + ecm) * inv_eb
    mu_n = (eloc - ecm) * inv_eb
    if mu_p >= mq:
        gp = 0.0
        rp = 0.0
    else:
        if mu_p < g0:
            z = -mu_p
            gp = 0.5 / z - 0.5 / z ** 3 + 1.25 / z ** 5
        else:
            gp = _interp(g_tab, mu_p, g0, g_ih)
        gp += max(-mu_p, 0.0)
        rp = 1.0 if mu_p < 0.0 else _interp(r_tab, mu_p, 0.0, r_ih)
    nm = -mu_n
    if nm >= mq:
        gn = 0.0
        rn = 0.0
    else:
        if nm < g0:
            z = -nm
            gn = 0.5 / z - 0.5 / z ** 3 + 1.25 / z ** 5
        else:
            gn = _interp(g_tab, nm, g0, g_ih)
        gn += max(-nm, 0.0)
        rn = 1.0 if nm < 0.0 else _interp(r_tab, nm, 0.0, r_ih)
    p_pm = rp * inv_tau
    p_mp = rn * inv_tau
    xp = (xm + h * p_mp) / (1.0 + h * (p_mp + p_pm))
    if p_pm == 0.0 and p_mp > 0.0 and xp >= 1.0 - snap:
        xp = 1.0
    elif p_mp == 0.0 and p_pm > 0.0 and xp <= snap:
        xp = 0.0
    lin = eloc * inv_eta
    return xp * (pr + lin + beta * gp) + (1.0 - xp) * (-pr + lin - beta * gn)


@njit(cache=True, nogil=True)
def _thermal_trial(e, h, ec, ee, weight, x, prm, g_tab, g_meta, r_tab, r_meta,
                   thr, perm, pos, active, ist, agg):
    # P after one step of h at field e from the current sparse state, which is
    # left as it is: the active kernels, the frozen ones the move from the last
    # field would wake (a contiguous run of the sorted wake-up fields), and the
    # frozen sums without those.
    eta = prm[0]
    pr = prm[1]
    beta = prm[2]
    inv_tau = 1.0 / prm[3]
    mq = prm[4]
    snap = prm[5]
    inv_eta = 1.0 / eta
    inv_eb = 1.0 / (eta * beta)
    g0 = g_meta[0]
    g_ih = g_meta[1]
    r_ih = r_meta[1]
    n = weight.size
    s0 = agg[0]
    s1 = agg[1]
    s2 = agg[2]
    total = 0.0
    e_prev = agg[3]
    if e > e_prev:
        ia = ist[0]
        while ia < n and thr[ia] <= e:
            r = perm[ia]
            if pos[r] < 0:
                w = weight[r]
                s0 -= w
                s1 -= w * ee[r]
                s2 -= w * (2.0 * x[r] - 1.0)
                total += w * _thermal_output(e, h, x[r], ec[r], ee[r], inv_eta, pr, beta, inv_tau,
                                             mq, snap, inv_eb, g_tab, g0, g_ih, r_tab, r_ih)
            ia += 1
    elif e < e_prev:
        jb = ist[1]
        while jb > 0 and thr[n + jb - 1] >= e:
            jb -= 1
            r = perm[n + jb]
            if pos[r] < 0:
                w = weight[r]
                s0 -= w
                s1 -= w * ee[r]
                s2 -= w * (2.0 * x[r] - 1.0)
                total += w * _thermal_output(e, h, x[r], ec[r], ee[r], inv_eta, pr, beta, inv_tau,
                                             mq, snap, inv_eb, g_tab, g0, g_ih, r_tab, r_ih)
    for i in range(ist[2]):
        m = active[i]
        total += weight[m] * _thermal_output(e, h, x[m], ec[m], ee[m], inv_eta, pr, beta, inv_tau,
                                             mq, snap, inv_eb, g_tab, g0, g_ih, r_tab, r_ih)
    return total + (e * s0 + s1) / eta + pr * s2


@njit(cache=True, nogil=True)
def thermal_inverse_sparse(P, dt, E_out, status, trials, ec, ee, weight, x, prm, g_tab, g_meta,
                           r_tab, r_meta, thr, perm, up_k, dn_k, pos, active, ist, agg,
                           e_lo, e_hi, p_tol, e_tol, hint):
    """Inverse of one thermal step per target: the field ``E_k`` with ``P(E_k) = P_k``.

    For a step of ``dt`` from a given state, ``P`` is strictly increasing in
    ``E`` (both well means and ``x_+`` increase with it), so each target has at
    most one field in ``[e_lo, e_hi]``.  The first trial is the last field moved
    by ``(P_k - P - c) / s``: ``P`` the polarization at the current state, ``s``
    and ``c`` the last step's slope ``dP/dE`` and creep (what ``P`` moved that
    the field did not), kept in ``hint``; unknown (after a state is set), the
    last field with the reversible slope ``sum(W)/eta``.  Then secant steps to
    ``|P(E) - P_k| <= p_tol``, kept inside the bracket once trials on both
    sides give one, bisection when they leave it or stall; not bracketed after
    two secant steps, the step grows fourfold from the reversible-slope
    estimate until the bracket or the limit.  ``P`` jumps where a kernel's
    switching rate jumps to ``1/tau`` past its coercive field (2.9); a target
    inside such a jump ends with a bracket narrower than ``e_tol`` and gets the
    nearer side and status ``SWITCHING_FIELD``.  Trial steps leave the state
    untouched (:func:`_thermal_trial`), then the step is taken at ``E_k``.  An
    unreachable target gets the limit and a clamped status.  ``trials[k]`` counts the trial steps.
    """
    eta = prm[0]
    one_e = hint[3:4]
    one_dt = hint[4:5]
    one_out = hint[5:6]
    no_keep = ist[0:0]
    no_rows = hint[0:0].reshape((0, 0))
    slope_rev = 0.0         # sum(W)/eta, summed when first needed
    for k in range(P.size):
        h = dt[k]
        target = P[k]
        e_last = agg[3]
        known = math.isfinite(hint[0]) and hint[1] > 0.0
        if not known and slope_rev == 0.0:
            slope_rev = weight.sum() / eta
        s = hint[1] if known else slope_rev
        e = e_last + (target - hint[0] - hint[2]) / s if known else e_last
        e = min(max(e, e_lo), e_hi)
        lo = e_lo
        hi = e_hi
        f_lo = -math.inf        # P(lo) - target, known once have_lo
        f_hi = math.inf
        have_lo = False
        have_hi = False
        e_p = 0.0               # the previous trial, for the secant
        f_p = 0.0
        count = 0
        st = STATUS_EXACT
        while True:
            f = _thermal_trial(e, h, ec, ee, weight, x, prm, g_tab, g_meta, r_tab, r_meta,
                               thr, perm, pos, active, ist, agg) - target
            count += 1
            if abs(f) <= p_tol:
                break
            if f < 0.0:
                if e >= e_hi:
                    st = STATUS_CLAMPED_HIGH
                    break
                lo, f_lo, have_lo = e, f, True
            else:
                if e <= e_lo:
                    st = STATUS_CLAMPED_LOW
                    break
                hi, f_hi, have_hi = e, f, True
            bracketed = have_lo and have_hi
            if (bracketed and hi - lo <= e_tol) or count >= 200:
                # A jump inside the bracket: the nearer side, as the relay
                # inverse returns the switching field.
                e = hi if f_hi <= -f_lo else lo
                st = STATUS_SWITCHING_FIELD
                break
            if count > 1 and f != f_p and e != e_p and (f - f_p) / (e - e_p) > 0.0:
                s = (f - f_p) / (e - e_p)
            e_p, f_p = e, f
            e_next = e - f / s
            if bracketed:
                if count > 6 or not lo < e_next < hi:
                    e_next = 0.5 * (lo + hi)
            elif count > 3:
                if slope_rev == 0.0:
                    slope_rev = weight.sum() / eta
                e_next = e - f / slope_rev * 4.0 ** (count - 3)
            e = min(max(e_next, e_lo), e_hi)
        if st == STATUS_CLAMPED_LOW:
            e = e_lo
        elif st == STATUS_CLAMPED_HIGH:
            e = e_hi
        one_e[0] = e
        one_dt[0] = h
        thermal_forward_sparse(one_e, one_dt, one_out, ec, ee, weight, x, prm, g_tab, g_meta,
                               r_tab, r_meta, thr, perm, up_k, dn_k, pos, active, ist, agg,
                               no_keep, no_rows)
        if st == STATUS_EXACT and count > 1:
            p_was = hint[0]
            hint[2] = target - p_was - s * (e - e_last) if math.isfinite(p_was) else 0.0
            hint[1] = s
        elif st != STATUS_EXACT:
            hint[1] = 0.0
            hint[2] = 0.0
        hint[0] = one_out[0]
        E_out[k] = e
        status[k] = st
        trials[k] = count


@njit(cache=True, nogil=True)
def thermal_inverse_packed(P, dt, E_out, status, trials, fb, ib, g_tab, r_tab, e_lo, e_hi,
                           p_tol, e_tol):
    """:func:`thermal_inverse_sparse` on the packed state ``fb``, ``ib``."""
    ec, ee, weight, x, up_k, dn_k, thr, agg, prm, g_meta, r_meta, perm, pos, active, ist, \
        hint = _unpack(fb, ib)
    thermal_inverse_sparse(P, dt, E_out, status, trials, ec, ee, weight, x, prm, g_tab, g_meta,
                           r_tab, r_meta, thr, perm, up_k, dn_k, pos, active, ist, agg, e_lo,
                           e_hi, p_tol, e_tol, hint)
