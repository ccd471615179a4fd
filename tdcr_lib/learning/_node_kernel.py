"""Compiled forward pass of a ``lie_euler`` Shape-NODE for inference (numba).

At batch 1 (the control loop) a torch forward pass is ~900 tensor operations whose
dispatch overhead, not arithmetic, sets the time (~2-3 ms). This kernel runs the same
map -- the same network, the same splitting step, the same formulas, in float64 --
as compiled code: one BLAS call per layer and step for the whole batch, the
3x3 kinematics as scalar loops. No gradients; ``ShapeNODE.inference_engine()`` wraps it
and ``tests/test_shape_node.py`` checks it against the torch model.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.typed import List

__all__ = ["forward", "as_typed_list"]


def as_typed_list(arrays):
    out = List()
    for a in arrays:
        out.append(np.ascontiguousarray(a))
    return out


@njit(cache=True)
def _se3_exp(w0, w1, w2, v0, v1, v2, out):
    """``[R | p]`` of ``exp([(w, v)])`` into ``out (3, 4)``, the formulas of
    ``shape_node._se3_exp`` (a, b by sinc; c by series below 1e-2 rad)."""
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = math.sqrt(th2 + 1e-30)
    a = math.sin(th) / th if th > 1e-8 else 1.0 - th2 / 6.0
    hth = 0.5 * th
    sh = math.sin(hth) / hth if hth > 1e-8 else 1.0 - hth * hth / 6.0
    b = 0.5 * sh * sh
    if th < 1e-2:
        c = 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0
    else:
        c = (th - math.sin(th)) / (th * th * th)
    hat = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    hat2 = hat @ hat
    for i in range(3):
        pi = 0.0
        for k in range(3):
            eye = 1.0 if i == k else 0.0
            out[i, k] = eye + a * hat[i, k] + b * hat2[i, k]
            pi += (eye + b * hat[i, k] + c * hat2[i, k]) * (v0 if k == 0 else (v1 if k == 1 else v2))
        out[i, 3] = pi


@njit(cache=True)
def forward(
    length,
    u,
    qn,
    mount,
    w_in,
    w_static,
    w_sigma,
    b0,
    hidden_w,
    hidden_b,
    w_last,
    b_last,
    out_scale,
    prior,
    n_steps,
    stride,
    slope,
):
    """Shape-NODE forward (lie_euler).

    ``length (B, n)``, ``u (B, n, 3)`` the prior's segment lengths and curvatures,
    ``qn (B, 3n)`` normalised actions, ``mount (3, 3)``; weights as in ``ShapeNODE``
    (``w_in (D, H)`` permuted and scaled to the cat(R, p, z) input, ``w_static (n + 3n, H)``
    transposed). Returns ``points (B, N, 3)``, ``tip (B, 3)``, ``tip_rotation (B, 3, 3)``."""
    bsz, n = length.shape
    dt = np.float64
    n_in, width = w_in.shape
    a = n_in - 12
    k = n_steps // stride + 1
    points = np.zeros((bsz, n * (k - 1) + 1, 3), dtype=dt)
    state = np.zeros((bsz, n_in), dtype=dt)  # cat(R row-major, p, z)
    for b in range(bsz):
        for i in range(3):
            for c in range(3):
                state[b, 3 * i + c] = mount[i, c]
    static = np.zeros((bsz, n + qn.shape[1]), dtype=dt)
    static[:, n:] = qn
    e = np.zeros((bsz, 3, 4), dtype=dt)
    scale = np.zeros((bsz, out_scale.shape[0]), dtype=dt)
    tmp = np.zeros((3, 4))
    h = 1.0 / n_steps
    col = 1
    for j in range(n):
        static[:, :n] = 0.0
        static[:, j] = 1.0
        c_j = static @ w_static + b0  # (B, H)
        for b in range(bsz):
            step = length[b, j] * h if prior else h
            for m in range(out_scale.shape[0]):
                scale[b, m] = out_scale[m] * step
            if prior:
                _se3_exp(u[b, j, 0] * step, u[b, j, 1] * step, u[b, j, 2] * step, 0.0, 0.0, step, tmp)
                e[b] = tmp
        for i in range(n_steps):
            sig = i * (2.0 * h) - 1.0
            act = state @ w_in + c_j + sig * w_sigma
            act = np.where(act > 0, act, act * slope)
            for layer in range(len(hidden_w)):
                act = act @ hidden_w[layer] + hidden_b[layer]
                act = np.where(act > 0, act, act * slope)
            o = np.tanh(act @ w_last + b_last) * scale  # (dv, du, dz) step
            for b in range(bsz):
                dv0, dv1, dv2 = o[b, 0], o[b, 1], o[b, 2]
                w = np.array([[0.0, -o[b, 5], o[b, 4]], [o[b, 5], 0.0, -o[b, 3]], [-o[b, 4], o[b, 3], 0.0]])
                w2 = w @ w
                rc = np.empty((3, 3))
                pc = np.empty(3)
                for r in range(3):
                    for c in range(3):
                        rc[r, c] = (1.0 if r == c else 0.0) + w[r, c] + 0.5 * w2[r, c]
                    pc[r] = (dv0, dv1, dv2)[r] + 0.5 * (w[r, 0] * dv0 + w[r, 1] * dv1 + w[r, 2] * dv2)
                if prior:
                    er = np.ascontiguousarray(e[b, :, :3])
                    pc = e[b, :, 3] + er @ pc
                    rc = er @ rc
                rot = np.empty((3, 3))
                for r in range(3):
                    for c in range(3):
                        rot[r, c] = state[b, 3 * r + c]
                pos = rot @ pc
                rot = rot @ rc
                for r in range(3):
                    state[b, 9 + r] += pos[r]
                    for c in range(3):
                        state[b, 3 * r + c] = rot[r, c]
                for m in range(a):
                    state[b, 12 + m] += o[b, 6 + m]
            if (i + 1) % stride == 0:
                for b in range(bsz):
                    for r in range(3):
                        points[b, col, r] = state[b, 9 + r]
                col += 1
    tip = np.ascontiguousarray(state[:, 9:12])
    tip_rot = np.ascontiguousarray(state[:, :9]).reshape(bsz, 3, 3)
    return points, tip, tip_rot
