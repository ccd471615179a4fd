"""Compiled decision step of the lab Control-NODE for inference (numba).

At batch 1 the torch step (:meth:`ControlNODE.step_lab`) is a few dozen small tensor
operations plus the kinematic prior's closed form at ``2 * 3n`` stencil points for the
damped-least-squares preview steps; dispatch overhead, not arithmetic, sets its time. This
kernel computes the same map -- the same features in the same order, the same prior Jacobian
by central differences of the same closed form, the same network -- as compiled code in
float64. No gradients; :class:`tdcr_lib.control.policy_engine.ControlNODEEngine` wraps it and
``tests/test_policy_engine.py`` checks it against the torch policy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["prior_tip", "prior_dls", "lab_step"]


@njit(cache=True)
def _sinc_scaled(theta, length):
    """``sin(theta) / theta * length`` with the straight rod's limit."""
    if theta < 1e-8:
        return (1.0 - theta * theta / 6.0) * length
    return math.sin(theta) / theta * length


@njit(cache=True)
def prior_tip(a, l0, d, mount, out):
    """The kinematic prior's tip for one action vector ``a (3n,)`` into ``out (3,)``: the
    closed form of :func:`tdcr_lib.rods.prior.prior_closed_form`, each segment's end
    transform chained from the mount."""
    n = a.shape[0] // 3
    rot = mount.copy()
    pos = np.zeros(3)
    r_end = np.empty((3, 3))
    p_end = np.empty(3)
    for j in range(n):
        length = l0 + a[3 * j]
        w0 = a[3 * j + 1] / (length * d)
        w1 = a[3 * j + 2] / (length * d)
        kappa2 = w0 * w0 + w1 * w1
        theta = math.sqrt(kappa2 + 1e-30) * length
        sa = _sinc_scaled(theta, length)  # sin(theta) / kappa
        half = _sinc_scaled(0.5 * theta, length)
        sb = 0.5 * half * half  # (1 - cos theta) / kappa^2
        p_end[0], p_end[1], p_end[2] = sb * w0, sb * w1, sa
        r_end[0, 0] = 1.0 - sb * w0 * w0
        r_end[0, 1] = -sb * w0 * w1
        r_end[1, 0] = -sb * w1 * w0
        r_end[1, 1] = 1.0 - sb * w1 * w1
        r_end[0, 2], r_end[1, 2] = sa * w0, sa * w1
        r_end[2, 0], r_end[2, 1] = -sa * w0, -sa * w1
        r_end[2, 2] = 1.0 - sb * kappa2
        for r in range(3):
            pos[r] += rot[r, 0] * p_end[0] + rot[r, 1] * p_end[1] + rot[r, 2] * p_end[2]
        nxt = np.empty((3, 3))
        for r in range(3):
            for c in range(3):
                nxt[r, c] = rot[r, 0] * r_end[0, c] + rot[r, 1] * r_end[1, c] + rot[r, 2] * r_end[2, c]
        rot = nxt
    for r in range(3):
        out[r] = pos[r]


@njit(cache=True)
def prior_dls(q, errors, bounds, l0, d, mount, damping, fd_step, out):
    """``J+ e`` for each row of ``errors (M, 3)`` into ``out (M, 3n)``, ``J`` the prior's tip
    Jacobian at ``q (3n,)`` by central differences (the stencil kept inside the bounds) and
    ``J+ = J^T (J J^T + damping^2 I)^-1``: :func:`tdcr_lib.control.control_node.prior_dls_steps`."""
    n = q.shape[0]
    a = np.empty(n)
    for i in range(n):
        lim = bounds[i] - 2.0 * fd_step
        a[i] = max(min(q[i], lim), -lim)
    jac = np.empty((3, n))
    tp = np.empty(3)
    tm = np.empty(3)
    x = a.copy()
    for i in range(n):
        x[i] = a[i] + fd_step
        prior_tip(x, l0, d, mount, tp)
        x[i] = a[i] - fd_step
        prior_tip(x, l0, d, mount, tm)
        x[i] = a[i]
        for r in range(3):
            jac[r, i] = (tp[r] - tm[r]) / (2.0 * fd_step)
    g = jac @ jac.T
    for r in range(3):
        g[r, r] += damping * damping
    # the 3x3 inverse by cofactors (g is symmetric positive definite)
    c00 = g[1, 1] * g[2, 2] - g[1, 2] * g[2, 1]
    c01 = g[1, 2] * g[2, 0] - g[1, 0] * g[2, 2]
    c02 = g[1, 0] * g[2, 1] - g[1, 1] * g[2, 0]
    det = g[0, 0] * c00 + g[0, 1] * c01 + g[0, 2] * c02
    inv = np.empty((3, 3))
    inv[0, 0] = c00 / det
    inv[1, 0] = c01 / det
    inv[2, 0] = c02 / det
    inv[0, 1] = (g[0, 2] * g[2, 1] - g[0, 1] * g[2, 2]) / det
    inv[1, 1] = (g[0, 0] * g[2, 2] - g[0, 2] * g[2, 0]) / det
    inv[2, 1] = (g[0, 1] * g[2, 0] - g[0, 0] * g[2, 1]) / det
    inv[0, 2] = (g[0, 1] * g[1, 2] - g[0, 2] * g[1, 1]) / det
    inv[1, 2] = (g[0, 2] * g[1, 0] - g[0, 0] * g[1, 2]) / det
    inv[2, 2] = (g[0, 0] * g[1, 1] - g[0, 1] * g[1, 0]) / det
    for m in range(errors.shape[0]):
        s0 = inv[0, 0] * errors[m, 0] + inv[0, 1] * errors[m, 1] + inv[0, 2] * errors[m, 2]
        s1 = inv[1, 0] * errors[m, 0] + inv[1, 1] * errors[m, 1] + inv[1, 2] * errors[m, 2]
        s2 = inv[2, 0] * errors[m, 0] + inv[2, 1] * errors[m, 1] + inv[2, 2] * errors[m, 2]
        for i in range(n):
            out[m, i] = jac[0, i] * s0 + jac[1, i] * s1 + jac[2, i] * s2


@njit(cache=True)
def lab_step(
    q,
    shape_pts,
    tip_model,
    bias,
    seen,
    preview,
    command,
    z,
    weights,
    biases,
    slope,
    reach,
    error_scale,
    bias_scale,
    rate,
    bounds,
    leak,
    prior_steps,
    l0,
    d,
    mount,
    damping,
    fd_step,
    plant,
    law,
    band,
    law_scale,
    band_scale,
):
    """One step of the lab policy for a batch: ``q (B, 3n)`` the encoders, ``shape_pts (B, k, 3)``
    the Shape-NODE's downsampled backbone, ``tip_model (B, 3)`` its tip, ``bias (B, 3)``,
    ``seen (B,)`` 1 or 0, ``preview (B, M, 3)``, ``command (B, 3n)``, ``z (B, a)``; the
    network's transposed ``weights`` and ``biases`` (typed lists); ``plant (p,)`` the plant input,
    the same for every row (empty for a policy without one); ``law (B, 3n)`` the base law's
    command of a residual policy (shape ``(0, 0)`` for none), its identified ``band`` (m) and the
    scales of those two inputs. Returns the next command (the law's, or the encoders, plus the
    network's step, within the bounds) and ``z``: :meth:`ControlNODE.step_lab` and ``_head``."""
    residual = law.shape[0] > 0
    bsz, n = q.shape
    k = shape_pts.shape[1]
    m_h = preview.shape[1]
    n_aug = z.shape[1]
    n_in = weights[0].shape[0]
    x = np.zeros((bsz, n_in))
    steps = np.empty((m_h, n))
    err = np.empty((m_h, 3))
    for b in range(bsz):
        col = 0
        for p in range(k):
            for r in range(3):
                x[b, col] = shape_pts[b, p, r] / reach
                col += 1
        for r in range(3):
            x[b, col] = tip_model[b, r] / reach
            col += 1
        for r in range(3):
            x[b, col] = bias[b, r] / bias_scale
            col += 1
        x[b, col] = seen[b]
        col += 1
        for m in range(m_h):
            for r in range(3):
                err[m, r] = preview[b, m, r] - (tip_model[b, r] + bias[b, r])
                x[b, col] = err[m, r] / error_scale
                col += 1
        for i in range(n):
            x[b, col] = q[b, i] / bounds[i]
            col += 1
        for i in range(n):
            x[b, col] = (command[b, i] - q[b, i]) / (rate * bounds[i])
            col += 1
        for i in range(n_aug):
            x[b, col] = z[b, i]
            col += 1
        if prior_steps:
            prior_dls(q[b], err, bounds, l0, d, mount, damping, fd_step, steps)
            for m in range(m_h):
                for i in range(n):
                    x[b, col] = steps[m, i] / (rate * bounds[i])
                    col += 1
        for i in range(plant.shape[0]):
            x[b, col] = plant[i]
            col += 1
        if residual:
            for i in range(n):
                x[b, col] = (law[b, i] - q[b, i]) / (law_scale * bounds[i])
                col += 1
            x[b, col] = band / band_scale
            col += 1
        if col != n_in:
            raise ValueError("the features do not match the network's input width")
    act = x
    last = len(weights) - 1
    for layer in range(last):
        act = act @ weights[layer] + biases[layer]
        act = np.where(act > 0, act, act * slope)
    out = np.tanh(act @ weights[last] + biases[last])
    q_next = np.empty((bsz, n))
    z_next = np.empty((bsz, n_aug))
    for b in range(bsz):
        for i in range(n):
            base = law[b, i] if residual else q[b, i]
            v = base + rate * bounds[i] * out[b, i]
            q_next[b, i] = max(min(v, bounds[i]), -bounds[i])
        for i in range(n_aug):
            if leak == 0.0:
                z_next[b, i] = z[b, i] + out[b, n + i]
            else:
                z_next[b, i] = (1.0 - leak) * z[b, i] + leak * out[b, n + i]
    return q_next, z_next
