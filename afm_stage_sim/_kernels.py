"""Compiled inner loops (numba) of the fast forward, inverse and thermal models.

Pure loops over flat arrays; the public, validated API is in
:mod:`afm_stage_sim.hem` and :mod:`afm_stage_sim.thermal`.  Layout shared by
the relay kernels:

* ``thr``: ``[alpha sorted ascending (n), beta sorted ascending (n)]`` with
  ``alpha = Ec - Ee`` (up) and ``beta = -Ec - Ee`` (down) switching fields;
* ``perm``: the flat kernel index of each sorted threshold, same layout;
* ``weight``: ``W_ij`` (flat), ``delta``: the kernel states +-1 (int8, flat);
* ``fs = [E_prev, S]`` with ``S = sum W delta``, ``ist = [ia, jb]`` where
  ``ia = #{alpha <= E_prev}`` and ``jb = #{beta < E_prev}`` (the walk invariant);
* ``lin = [phi, offset, P_R]``: ``P = phi E + offset + P_R S``.
"""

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
        target = P[k]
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

    ``prm = [eta, P_R, beta, tau, mu_quiet]``; ``g_tab`` tabulates
    ``g(mu) = 1/(sqrt(pi) erfcx(-mu)) - max(-mu, 0)`` on ``[g_meta[0], mu_quiet]``
    and ``r_tab`` the rate fraction ``r(mu)`` on ``[0, mu_quiet]``.
    """
    eta = prm[0]
    pr = prm[1]
    beta = prm[2]
    inv_tau = 1.0 / prm[3]
    mq = prm[4]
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
                total += weight[m] * (eloc / eta + pr * (2.0 * xp - 1.0))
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
            x[m] = xp
            lin = eloc / eta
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
                           thr, perm, up_k, dn_k, pos, active, ist, agg):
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

    The per-kernel update is written out again here rather than shared with
    :func:`thermal_forward` through a helper: measured, a numba helper returning
    a tuple doubled the time per sample (22 -> 44 us at N = 80).
    """
    eta = prm[0]
    pr = prm[1]
    beta = prm[2]
    inv_tau = 1.0 / prm[3]
    mq = prm[4]
    inv_eb = 1.0 / (eta * beta)
    g0 = g_meta[0]
    g_ih = g_meta[1]
    r_ih = r_meta[1]
    n = weight.size
    for k in range(E.size):
        e = E[k]
        h = dt[k]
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
            lin = eloc / eta
            p_pos = pr + lin + beta * gp
            p_neg = -pr + lin - beta * gn
            total += weight[m] * (xp * p_pos + (1.0 - xp) * p_neg)
            i += 1
        out[k] = total + (e * agg[0] + agg[1]) / eta + pr * agg[2]
