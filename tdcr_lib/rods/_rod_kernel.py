"""Compiled kernels of the tendon-mechanics truth model (numba).

Static Cosserat rod with tendons (Rucker & Webster 2011; ``../shared/physics-notes.md``
§2), solved by shooting: the unknown base wrench ``x = (n_b(0), 100 m_b(0))`` is found by
Newton's method (finite-difference Jacobian, then Broyden updates, backtracking line
search) so that the tip boundary conditions hold. Each sample is an independent
compiled solve; ``solve_batch`` runs them in parallel over the batch with ``prange``
(compiled, not a Python loop).

State along the arc: ``y = (p, R (row-major), n_b, m_b)``, 18 numbers; body-frame
internal force/moment of the backbone alone. Arrays are float64.

Why numba: each solve is ~10^4 evaluations of a 6x6 linear system per tendon set, a
sequence of tiny dependent operations. Batched torch spends its time in per-operation
overhead (about 15 solves/s in a batch of 1,000); compiled scalar code runs the same
algorithm over two orders of magnitude faster.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

MOMENT_SCALE = 100.0  # moments enter unknowns and residuals multiplied by this (1/m)


@njit(cache=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True)
def _assemble(y, r, tau, first, last, kse, kbt, mat, ab):
    """Fill the 6x6 matrix ``[[Kse + A, G], [B, Kbt + H]]`` in ``mat`` and the tendon
    terms ``(a, b)`` in ``ab`` for tendons ``first .. last-1`` at state ``y``.

    Uses ``W A_i W^T`` with ``W = [I; r_i^]``, ``A_i = tau_i/|p_i'| (I - t t^T)``."""
    v0 = y[12] / kse[0]
    v1 = y[13] / kse[1]
    v2 = y[14] / kse[2] + 1.0
    u0 = y[15] / kbt[0]
    u1 = y[16] / kbt[1]
    u2 = y[17] / kbt[2]
    for i in range(6):
        for j in range(6):
            mat[i, j] = 0.0
        ab[i] = 0.0
    s_al = 0.0
    s_ax = 0.0
    s_ay = 0.0
    s_axx = 0.0
    s_axy = 0.0
    s_ayy = 0.0
    q = np.empty(6)
    for i in range(first, last):
        rx = r[i, 0]
        ry = r[i, 1]
        # p_i' = u x r + v  (r has no z component)
        p0 = -u2 * ry + v0
        p1 = u2 * rx + v1
        p2 = u0 * ry - u1 * rx + v2
        nrm = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        t0 = p0 / nrm
        t1 = p1 / nrm
        t2 = p2 / nrm
        al = tau[i] / nrm
        w0, w1, w2 = _cross(u0, u1, u2, p0, p1, p2)
        tw = t0 * w0 + t1 * w1 + t2 * w2
        a0 = al * (w0 - t0 * tw)
        a1 = al * (w1 - t1 * tw)
        a2 = al * (w2 - t2 * tw)
        ab[0] += a0
        ab[1] += a1
        ab[2] += a2
        ab[3] += ry * a2
        ab[4] += -rx * a2
        ab[5] += rx * a1 - ry * a0
        s_al += al
        s_ax += al * rx
        s_ay += al * ry
        s_axx += al * rx * rx
        s_axy += al * rx * ry
        s_ayy += al * ry * ry
        q[0] = t0
        q[1] = t1
        q[2] = t2
        q[3] = ry * t2
        q[4] = -rx * t2
        q[5] = rx * t1 - ry * t0
        for a in range(6):
            qa = al * q[a]
            for b in range(a, 6):
                mat[a, b] -= qa * q[b]
    # sum_i al_i W W^T, W W^T = [[I, -r^], [r^, r r^T-ish]] for r = (rx, ry, 0)
    mat[0, 0] += s_al + kse[0]
    mat[1, 1] += s_al + kse[1]
    mat[2, 2] += s_al + kse[2]
    mat[0, 5] += -s_ay
    mat[1, 5] += s_ax
    mat[2, 3] += s_ay
    mat[2, 4] += -s_ax
    mat[3, 3] += s_ayy + kbt[0]
    mat[3, 4] += -s_axy
    mat[4, 4] += s_axx + kbt[1]
    mat[5, 5] += s_axx + s_ayy + kbt[2]
    for a in range(6):
        for b in range(a):
            mat[a, b] = mat[b, a]


@njit(cache=True)
def _spd_solve(mat, rhs):
    """Solve ``mat z = rhs`` in place (Cholesky, 6x6 SPD); ``rhs`` becomes ``z``.
    Returns False if the matrix is not positive definite."""
    for j in range(6):
        s = mat[j, j]
        for k in range(j):
            s -= mat[j, k] * mat[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        mat[j, j] = d
        for i in range(j + 1, 6):
            s = mat[i, j]
            for k in range(j):
                s -= mat[i, k] * mat[j, k]
            mat[i, j] = s / d
    for i in range(6):
        s = rhs[i]
        for k in range(i):
            s -= mat[i, k] * rhs[k]
        rhs[i] = s / mat[i, i]
    for i in range(5, -1, -1):
        s = rhs[i]
        for k in range(i + 1, 6):
            s -= mat[k, i] * rhs[k]
        rhs[i] = s / mat[i, i]
    return True


@njit(cache=True)
def _rhs(y, dy, r, tau, first, last, kse, kbt, fw, mat, ab, z):
    """Arc-length derivative of the rod state ``y`` (18) into ``dy``."""
    n0, n1, n2 = y[12], y[13], y[14]
    m0, m1, m2 = y[15], y[16], y[17]
    v0 = n0 / kse[0]
    v1 = n1 / kse[1]
    v2 = n2 / kse[2] + 1.0
    u0 = m0 / kbt[0]
    u1 = m1 / kbt[1]
    u2 = m2 / kbt[2]
    _assemble(y, r, tau, first, last, kse, kbt, mat, ab)
    # R^T f (distributed force, world frame)
    fb0 = y[3] * fw[0] + y[6] * fw[1] + y[9] * fw[2]
    fb1 = y[4] * fw[0] + y[7] * fw[1] + y[10] * fw[2]
    fb2 = y[5] * fw[0] + y[8] * fw[1] + y[11] * fw[2]
    c0, c1, c2 = _cross(u0, u1, u2, n0, n1, n2)
    z[0] = -c0 - fb0 - ab[0]
    z[1] = -c1 - fb1 - ab[1]
    z[2] = -c2 - fb2 - ab[2]
    c0, c1, c2 = _cross(u0, u1, u2, m0, m1, m2)
    e0, e1, e2 = _cross(v0, v1, v2, n0, n1, n2)
    z[3] = -c0 - e0 - ab[3]
    z[4] = -c1 - e1 - ab[4]
    z[5] = -c2 - e2 - ab[5]
    if not _spd_solve(mat, z):
        for i in range(18):
            dy[i] = np.nan
        return
    for i in range(3):
        ri0 = y[3 + 3 * i]
        ri1 = y[4 + 3 * i]
        ri2 = y[5 + 3 * i]
        dy[i] = ri0 * v0 + ri1 * v1 + ri2 * v2
        dy[3 + 3 * i] = ri1 * u2 - ri2 * u1
        dy[4 + 3 * i] = -ri0 * u2 + ri2 * u0
        dy[5 + 3 * i] = ri0 * u1 - ri1 * u0
    dy[12] = kse[0] * z[0]
    dy[13] = kse[1] * z[1]
    dy[14] = kse[2] * z[2]
    dy[15] = kbt[0] * z[3]
    dy[16] = kbt[1] * z[4]
    dy[17] = kbt[2] * z[5]


@njit(cache=True)
def _tangent(y, rx, ry, kse, kbt):
    """Body-frame unit tangent of a tendon at offset (rx, ry, 0) at state ``y``."""
    v0 = y[12] / kse[0]
    v1 = y[13] / kse[1]
    v2 = y[14] / kse[2] + 1.0
    u0 = y[15] / kbt[0]
    u1 = y[16] / kbt[1]
    u2 = y[17] / kbt[2]
    p0 = -u2 * ry + v0
    p1 = u2 * rx + v1
    p2 = u0 * ry - u1 * rx + v2
    nrm = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    return p0 / nrm, p1 / nrm, p2 / nrm


@njit(cache=True)
def _termination_loads(y, r, tau, first, last, kse, kbt):
    """Body-frame force and moment that tendons ``first .. last-1`` apply where they
    terminate: ``F_i = -tau_i t_i^-`` at offset ``r_i``. Returns (f0, f1, f2, m0, m1, m2)."""
    f0 = 0.0
    f1 = 0.0
    f2 = 0.0
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    for i in range(first, last):
        t0, t1, t2 = _tangent(y, r[i, 0], r[i, 1], kse, kbt)
        a0 = -tau[i] * t0
        a1 = -tau[i] * t1
        a2 = -tau[i] * t2
        f0 += a0
        f1 += a1
        f2 += a2
        c0, c1, c2 = _cross(r[i, 0], r[i, 1], 0.0, a0, a1, a2)
        m0 += c0
        m1 += c1
        m2 += c2
    return f0, f1, f2, m0, m1, m2


@njit(cache=True)
def _disk_jump(y, r, tau, j_end, n_tendons, kse, kbt, mat, ab, work, tpre):
    """Point loads at the disk ending segment ``j_end`` (not the tip): tendons of that
    segment terminate (``F = -tau t^-``); tendons of distal segments pass and are
    kinked (``F = tau (t^+ - t^-)``). Solves ``n^+ = n^- - sum F``,
    ``m^+ = m^- - sum r x F`` for the state after the jump by Newton (the Jacobian is the
    same SPD matrix as in the rod equations, over the passing tendons)."""
    first_end = 4 * j_end
    first_pass = first_end + 4
    # loads of the ending tendons and pre-jump tangents of the passing ones (body frame)
    fe0, fe1, fe2, me0, me1, me2 = _termination_loads(y, r, tau, first_end, first_pass, kse, kbt)
    for i in range(first_pass, n_tendons):
        t0, t1, t2 = _tangent(y, r[i, 0], r[i, 1], kse, kbt)
        tpre[i, 0] = t0
        tpre[i, 1] = t1
        tpre[i, 2] = t2
    nm0 = y[12]
    nm1 = y[13]
    nm2 = y[14]
    mm0 = y[15]
    mm1 = y[16]
    mm2 = y[17]
    # convergence floor: a few ulps of the largest force in play
    floor = 0.0
    for i in range(first_end, n_tendons):
        floor += tau[i]
    floor = 1e-14 * (floor + abs(nm0) + abs(nm1) + abs(nm2) + MOMENT_SCALE * (abs(mm0) + abs(mm1) + abs(mm2)) + 1.0)
    gprev = np.inf
    # initial guess: no kink
    y[12] = nm0 - fe0
    y[13] = nm1 - fe1
    y[14] = nm2 - fe2
    y[15] = mm0 - me0
    y[16] = mm1 - me1
    y[17] = mm2 - me2
    for it in range(30):
        # residual g = (n+, m+) - (n-, m-) + sum F_end + sum F_pass(+)
        g0 = y[12] - nm0 + fe0
        g1 = y[13] - nm1 + fe1
        g2 = y[14] - nm2 + fe2
        g3 = y[15] - mm0 + me0
        g4 = y[16] - mm1 + me1
        g5 = y[17] - mm2 + me2
        for i in range(first_pass, n_tendons):
            t0, t1, t2 = _tangent(y, r[i, 0], r[i, 1], kse, kbt)
            f0 = tau[i] * (t0 - tpre[i, 0])
            f1 = tau[i] * (t1 - tpre[i, 1])
            f2 = tau[i] * (t2 - tpre[i, 2])
            g0 += f0
            g1 += f1
            g2 += f2
            c0, c1, c2 = _cross(r[i, 0], r[i, 1], 0.0, f0, f1, f2)
            g3 += c0
            g4 += c1
            g5 += c2
        gmax = max(abs(g0), abs(g1), abs(g2), MOMENT_SCALE * max(abs(g3), abs(g4), abs(g5)))
        if gmax <= floor or first_pass >= n_tendons:
            return True
        if it > 0 and not gmax < 0.5 * gprev and gmax < 1e3 * floor:
            return True  # at the rounding floor
        gprev = gmax
        # Jacobian in (v, u): K + sum W A W^T over passing tendons; unknowns (n, m) = K (v-e3, u)
        _assemble(y, r, tau, first_pass, n_tendons, kse, kbt, mat, ab)
        work[0] = g0
        work[1] = g1
        work[2] = g2
        work[3] = g3
        work[4] = g4
        work[5] = g5
        if not _spd_solve(mat, work):
            return False
        y[12] -= kse[0] * work[0]
        y[13] -= kse[1] * work[1]
        y[14] -= kse[2] * work[2]
        y[15] -= kbt[0] * work[3]
        y[16] -= kbt[1] * work[4]
        y[17] -= kbt[2] * work[5]
    return False


@njit(cache=True)
def _integrate(
    x,
    seg_len,
    r,
    tau,
    n_seg,
    kse,
    kbt,
    fw,
    f_tip,
    m_tip,
    rmount,
    steps,
    record_every,
    points,
    p_int,
    rtip,
    buf,
    mat,
    ab,
    z,
    tpre,
    res,
):
    """Integrate from the base wrench ``x`` (6, scaled) to the tip; write the 6 scaled tip
    residuals into ``res``. With ``record_every > 0``, also store backbone points every
    ``record_every`` steps into ``points`` (N, 3), the tip rotation into ``rtip`` and
    ``integral p ds`` into ``p_int``. Returns False if the state became non-finite."""
    y = buf[0]
    k1 = buf[1]
    k2 = buf[2]
    k3 = buf[3]
    k4 = buf[4]
    tmp = buf[5]
    n_tendons = 4 * n_seg
    for i in range(3):
        y[i] = 0.0
    for i in range(9):
        y[3 + i] = rmount[i // 3, i % 3]
    for i in range(3):
        y[12 + i] = x[i]
        y[15 + i] = x[3 + i] / MOMENT_SCALE
    ip0 = 0.0
    ip1 = 0.0
    ip2 = 0.0
    out = 0
    if record_every > 0:
        points[0, 0] = 0.0
        points[0, 1] = 0.0
        points[0, 2] = 0.0
        out = 1
    for j in range(n_seg):
        first = 4 * j
        h = seg_len[j] / steps
        for st in range(steps):
            _rhs(y, k1, r, tau, first, n_tendons, kse, kbt, fw, mat, ab, z)
            for i in range(18):
                tmp[i] = y[i] + 0.5 * h * k1[i]
            _rhs(tmp, k2, r, tau, first, n_tendons, kse, kbt, fw, mat, ab, z)
            for i in range(18):
                tmp[i] = y[i] + 0.5 * h * k2[i]
            _rhs(tmp, k3, r, tau, first, n_tendons, kse, kbt, fw, mat, ab, z)
            for i in range(18):
                tmp[i] = y[i] + h * k3[i]
            _rhs(tmp, k4, r, tau, first, n_tendons, kse, kbt, fw, mat, ab, z)
            # integral of p: Simpson-consistent RK4 quadrature with the stage positions
            if record_every > 0:
                for i in range(3):
                    pa = y[i]
                    pb = y[i] + 0.5 * h * k1[i]
                    pc = y[i] + 0.5 * h * k2[i]
                    pd = y[i] + h * k3[i]
                    val = h / 6.0 * (pa + 2.0 * pb + 2.0 * pc + pd)
                    if i == 0:
                        ip0 += val
                    elif i == 1:
                        ip1 += val
                    else:
                        ip2 += val
            for i in range(18):
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if not math.isfinite(y[14] + y[17] + y[0]):
                for i in range(6):
                    res[i] = np.nan
                return False
            if record_every > 0 and (st + 1) % record_every == 0:
                points[out, 0] = y[0]
                points[out, 1] = y[1]
                points[out, 2] = y[2]
                out += 1
        if j < n_seg - 1:
            if not _disk_jump(y, r, tau, j, n_tendons, kse, kbt, mat, ab, z, tpre):
                for i in range(6):
                    res[i] = np.nan
                return False
    # tip: n(L-) = sum F_end + R^T F_ext, m(L-) = sum r x F_end + R^T M_ext (body frame)
    g0 = y[12]
    g1 = y[13]
    g2 = y[14]
    g3 = y[15]
    g4 = y[16]
    g5 = y[17]
    f0, f1, f2, c0, c1, c2 = _termination_loads(y, r, tau, 4 * (n_seg - 1), n_tendons, kse, kbt)
    g0 -= f0
    g1 -= f1
    g2 -= f2
    g3 -= c0
    g4 -= c1
    g5 -= c2
    for i in range(3):
        fb = y[3 + i] * f_tip[0] + y[6 + i] * f_tip[1] + y[9 + i] * f_tip[2]
        mb = y[3 + i] * m_tip[0] + y[6 + i] * m_tip[1] + y[9 + i] * m_tip[2]
        if i == 0:
            g0 -= fb
            g3 -= mb
        elif i == 1:
            g1 -= fb
            g4 -= mb
        else:
            g2 -= fb
            g5 -= mb
    res[0] = g0
    res[1] = g1
    res[2] = g2
    res[3] = MOMENT_SCALE * g3
    res[4] = MOMENT_SCALE * g4
    res[5] = MOMENT_SCALE * g5
    if record_every > 0:
        for i in range(9):
            rtip[i // 3, i % 3] = y[3 + i]
        p_int[0] = ip0
        p_int[1] = ip1
        p_int[2] = ip2
    return math.isfinite(g0 + g1 + g2 + g3 + g4 + g5)


@njit(cache=True)
def _norm_inf(v):
    m = 0.0
    for i in range(v.shape[0]):
        a = abs(v[i])
        if not a <= m:  # also catches NaN
            m = a if math.isfinite(a) else np.inf
    return m


@njit(cache=True)
def _dense_solve(a, b, out):
    """Solve the 6x6 system ``a out = b`` by Gaussian elimination with partial pivoting."""
    m = np.empty((6, 7))
    for i in range(6):
        for j in range(6):
            m[i, j] = a[i, j]
        m[i, 6] = b[i]
    for c in range(6):
        p = c
        for i in range(c + 1, 6):
            if abs(m[i, c]) > abs(m[p, c]):
                p = i
        if m[p, c] == 0.0 or not math.isfinite(m[p, c]):
            return False
        if p != c:
            for j in range(7):
                tmpv = m[c, j]
                m[c, j] = m[p, j]
                m[p, j] = tmpv
        for i in range(c + 1, 6):
            f = m[i, c] / m[c, c]
            for j in range(c, 7):
                m[i, j] -= f * m[c, j]
    for i in range(5, -1, -1):
        s = m[i, 6]
        for j in range(i + 1, 6):
            s -= m[i, j] * out[j]
        out[i] = s / m[i, i]
    return True


@njit(cache=True)
def _newton(
    x,
    seg_len,
    r,
    tau,
    n_seg,
    kse,
    kbt,
    fw,
    f_tip,
    m_tip,
    rmount,
    steps,
    tol,
    max_iter,
    ws,
    mat,
    ab,
    z,
    tpre,
    jac,
    res,
    res_new,
    x_new,
    dx,
    dummy_pts,
    dummy3,
    dummy33,
):
    """Shooting by Newton's method from ``x`` (updated in place). Returns
    ``(converged, residual_inf_norm, n_integrations)``."""
    nint = 1
    ok = _integrate(
        x,
        seg_len,
        r,
        tau,
        n_seg,
        kse,
        kbt,
        fw,
        f_tip,
        m_tip,
        rmount,
        steps,
        0,
        dummy_pts,
        dummy3,
        dummy33,
        ws,
        mat,
        ab,
        z,
        tpre,
        res,
    )
    rn = _norm_inf(res) if ok else np.inf
    if not rn < np.inf:
        return False, rn, nint
    need_jac = True
    for it in range(max_iter):
        if rn < tol:
            return True, rn, nint
        if need_jac:
            for c in range(6):
                for i in range(6):
                    x_new[i] = x[i]
                hstep = 1e-7 * max(1.0, abs(x[c]))
                x_new[c] = x[c] + hstep
                _integrate(
                    x_new,
                    seg_len,
                    r,
                    tau,
                    n_seg,
                    kse,
                    kbt,
                    fw,
                    f_tip,
                    m_tip,
                    rmount,
                    steps,
                    0,
                    dummy_pts,
                    dummy3,
                    dummy33,
                    ws,
                    mat,
                    ab,
                    z,
                    tpre,
                    res_new,
                )
                nint += 1
                for i in range(6):
                    jac[i, c] = (res_new[i] - res[i]) / hstep
            need_jac = False
        for i in range(6):
            z[i] = -res[i]
        if not _dense_solve(jac, z, dx):
            return False, rn, nint
        lam = 1.0
        accepted = False
        for _ls in range(10):
            for i in range(6):
                x_new[i] = x[i] + lam * dx[i]
            ok = _integrate(
                x_new,
                seg_len,
                r,
                tau,
                n_seg,
                kse,
                kbt,
                fw,
                f_tip,
                m_tip,
                rmount,
                steps,
                0,
                dummy_pts,
                dummy3,
                dummy33,
                ws,
                mat,
                ab,
                z,
                tpre,
                res_new,
            )
            nint += 1
            rn_new = _norm_inf(res_new) if ok else np.inf
            if rn_new < (1.0 - 1e-4 * lam) * rn:
                accepted = True
                break
            lam *= 0.5
        if not accepted:
            if it > 0:
                need_jac = True  # a stale Broyden Jacobian: refresh it and try again
                continue
            return False, rn, nint
        # Broyden update with s = x_new - x, y = res_new - res
        ss = 0.0
        for i in range(6):
            dx[i] = x_new[i] - x[i]
            ss += dx[i] * dx[i]
        if ss > 0.0:
            for i in range(6):
                js = 0.0
                for c in range(6):
                    js += jac[i, c] * dx[c]
                corr = (res_new[i] - res[i] - js) / ss
                for c in range(6):
                    jac[i, c] += corr * dx[c]
        if rn_new > 0.2 * rn:
            need_jac = True  # slow progress: a fresh Jacobian next time
        for i in range(6):
            x[i] = x_new[i]
            res[i] = res_new[i]
        rn = rn_new
    return rn < tol, rn, nint


@njit(cache=True)
def _initial_guess(x, seg_len, tau, r, n_seg, f_tip, m_tip, fw, rmount):
    """Base wrench of the straight rod: tendon pulls, weight and tip loads (body frame)."""
    length = 0.0
    for j in range(n_seg):
        length += seg_len[j]
    # world-frame force carried at the base: all loads distal to it
    fwx = fw[0] * length + f_tip[0]
    fwy = fw[1] * length + f_tip[1]
    fwz = fw[2] * length + f_tip[2]
    # straight rod along the mount's z axis: moment of the distributed and tip loads
    ax = rmount[0, 2]
    ay = rmount[1, 2]
    az = rmount[2, 2]
    c0, c1, c2 = _cross(ax, ay, az, fw[0], fw[1], fw[2])
    d0, d1, d2 = _cross(ax, ay, az, f_tip[0], f_tip[1], f_tip[2])
    mwx = 0.5 * length * length * c0 + length * d0 + m_tip[0]
    mwy = 0.5 * length * length * c1 + length * d1 + m_tip[1]
    mwz = 0.5 * length * length * c2 + length * d2 + m_tip[2]
    for i in range(3):
        x[i] = rmount[0, i] * fwx + rmount[1, i] * fwy + rmount[2, i] * fwz
        x[3 + i] = MOMENT_SCALE * (rmount[0, i] * mwx + rmount[1, i] * mwy + rmount[2, i] * mwz)
    for i in range(4 * n_seg):
        x[2] -= tau[i]
        # -tau r x e3 = -tau (ry, -rx, 0)
        x[3] -= MOMENT_SCALE * tau[i] * r[i, 1]
        x[4] += MOMENT_SCALE * tau[i] * r[i, 0]


@njit(cache=True, parallel=True)
def solve_batch(
    seg_len,
    tau,
    r,
    kse,
    kbt,
    f_line,
    f_tip,
    m_tip,
    rmount,
    steps,
    record_every,
    tol,
    max_iter,
    continuation,
    x_out,
    points,
    p_int,
    rtip,
    residual,
    converged,
    n_integrations,
):
    """Solve every sample of the batch (parallel over samples).

    seg_len (B, n), tau (B, 4n), r (4n, 2), f_line (3) distributed load (N/m, world),
    f_tip (B, 3), m_tip (B, 3) world tip loads; outputs x_out (B, 6), points (B, N, 3),
    p_int (B, 3), rtip (B, 3, 3), residual (B,), converged (B,), n_integrations (B,)."""
    bsz = seg_len.shape[0]
    n_seg = seg_len.shape[1]
    for b in prange(bsz):
        ws = np.empty((6, 18))
        mat = np.empty((6, 6))
        ab = np.empty(6)
        z = np.empty(6)
        tpre = np.empty((4 * n_seg, 3))
        jac = np.empty((6, 6))
        res = np.empty(6)
        res_new = np.empty(6)
        x_new = np.empty(6)
        dx = np.empty(6)
        dpts = np.empty((1, 3))
        d3 = np.empty(3)
        d33 = np.empty((3, 3))
        x = np.empty(6)
        fw = np.empty(3)
        ft = np.empty(3)
        mt = np.empty(3)
        for i in range(3):
            fw[i] = f_line[i]
            ft[i] = f_tip[b, i]
            mt[i] = m_tip[b, i]
        _initial_guess(x, seg_len[b], tau[b], r, n_seg, ft, mt, fw, rmount)
        ok, rn, nint = _newton(
            x,
            seg_len[b],
            r,
            tau[b],
            n_seg,
            kse,
            kbt,
            fw,
            ft,
            mt,
            rmount,
            steps,
            tol,
            max_iter,
            ws,
            mat,
            ab,
            z,
            tpre,
            jac,
            res,
            res_new,
            x_new,
            dx,
            dpts,
            d3,
            d33,
        )
        total = nint
        # continuation in the external loads (gravity, payload, tip force) if needed
        n_stages = 4
        while not ok and continuation and n_stages <= 64:
            for i in range(3):
                fw[i] = 0.0
                ft[i] = 0.0
                mt[i] = 0.0
            _initial_guess(x, seg_len[b], tau[b], r, n_seg, ft, mt, fw, rmount)
            for stage in range(n_stages + 1):
                lam = stage / n_stages
                for i in range(3):
                    fw[i] = lam * f_line[i]
                    ft[i] = lam * f_tip[b, i]
                    mt[i] = lam * m_tip[b, i]
                ok, rn, nint = _newton(
                    x,
                    seg_len[b],
                    r,
                    tau[b],
                    n_seg,
                    kse,
                    kbt,
                    fw,
                    ft,
                    mt,
                    rmount,
                    steps,
                    tol,
                    max_iter,
                    ws,
                    mat,
                    ab,
                    z,
                    tpre,
                    jac,
                    res,
                    res_new,
                    x_new,
                    dx,
                    dpts,
                    d3,
                    d33,
                )
                total += nint
                if not ok:
                    break
            n_stages *= 4
        for i in range(3):  # the shape is always reported under the full loads
            fw[i] = f_line[i]
            ft[i] = f_tip[b, i]
            mt[i] = m_tip[b, i]
        _integrate(
            x,
            seg_len[b],
            r,
            tau[b],
            n_seg,
            kse,
            kbt,
            fw,
            ft,
            mt,
            rmount,
            steps,
            record_every,
            points[b],
            p_int[b],
            rtip[b],
            ws,
            mat,
            ab,
            z,
            tpre,
            res,
        )
        rn = _norm_inf(res)
        for i in range(6):
            x_out[b, i] = x[i]
        residual[b] = rn
        converged[b] = ok and rn < tol
        n_integrations[b] = total
