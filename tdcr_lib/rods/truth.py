"""The truth robot: a static Cosserat rod with tendons, gravity and payload.

Rucker & Webster (2011) tendon mechanics (``../shared/physics-notes.md`` §2-3), solved by
batched shooting with Newton's method in compiled kernels (:mod:`._rod_kernel`). It stands
in for the physical robot: the kinematic prior ignores gravity, payload, backbone
compression and the coupling between segments, so the prior misses it by a few
millimetres and a learned model has a real mismatch to learn.

Actuation is **tension control**: the actions are mapped to tendon tensions that would
produce the prior's commanded curvatures on a weightless robot (notes §3). Tension
control keeps the shooting problem at six unknowns whatever the number of segments and
tendons (displacement control adds one unknown per tendon and slack complementarity),
and it makes the prior the exact zero-load limit of the truth when ``coupling = 1``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from . import _rod_kernel as kernel
from .prior import sample_arc_lengths, segment_curvatures
from .shape import Shape
from .spec import RobotSpec, check_actions

__all__ = ["truth_shape", "tendon_tensions", "solve_rod", "RodSolution", "kernel_threads"]


def tendon_tensions(actions: np.ndarray, spec: RobotSpec) -> np.ndarray:
    """Tendon tensions ``(B, n, 4)`` (N) for ``actions (B, 3n)`` (m).

    Segment j's commanded moment is ``M_j = EI (u_j - beta u_(j+1))`` with the prior's
    curvatures ``u``; it is split over the two antagonistic pairs (a tendon at angle
    ``theta`` gives the moment ``tau d (-sin theta, cos theta, 0)``): the puller of each
    pair carries ``pretension + max(c, 0)``, its opposite ``pretension + max(-c, 0)``."""
    a = torch.as_tensor(np.asarray(actions, dtype=np.float64))
    _, u = segment_curvatures(a, spec)
    u = u[..., :2].numpy()  # (B, n, 2)
    distal = np.zeros_like(u)
    distal[:, :-1] = u[:, 1:]
    moment = spec.bending_stiffness * (u - spec.coupling * distal)  # (B, n, 2)
    theta = spec.tendon_angles()  # (n, 4)
    direction = np.stack((-np.sin(theta[:, :2]), np.cos(theta[:, :2])), axis=-1)  # (n, 2, 2)
    c = np.einsum("bnx,nkx->bnk", moment, direction) / spec.d  # (B, n, 2)
    tau = np.empty(u.shape[:2] + (4,))
    tau[..., 0:2] = spec.pretension + np.maximum(c, 0.0)
    tau[..., 2:4] = spec.pretension + np.maximum(-c, 0.0)
    return tau


@dataclass
class RodSolution:
    """Raw output of :func:`solve_rod` (NumPy, float64, SI)."""

    points: np.ndarray  # (B, N, 3)
    s: np.ndarray  # (B, N) rest arc length
    tip_rotation: np.ndarray  # (B, 3, 3)
    base_wrench: np.ndarray  # (B, 6): body-frame n(0) (N), m(0) (N m)
    p_integral: np.ndarray  # (B, 3): integral of p ds along the rest arc (m^2)
    residual: np.ndarray  # (B,)
    converged: np.ndarray  # (B,) bool
    n_integrations: np.ndarray  # (B,)


def kernel_threads() -> int:
    """The threads the batched rod solve runs on: torch's thread count (``OMP_NUM_THREADS``, or
    ``torch.set_num_threads``), at most numba's pool. Why: numba otherwise starts one thread per
    core for its ``prange`` however many threads the process was given, and a process held to one
    thread beside other work then oversubscribes the cores (a FAST notebook 03 beside a training
    process once ran its 60-iteration lab-policy cell, about 60 s alone, past a 1500 s timeout;
    stop 46 put it down to this, in the payload calibration's solves)."""
    import numba

    return max(1, min(int(numba.config.NUMBA_NUM_THREADS), torch.get_num_threads()))


def _as_batch(value, bsz: int, name: str, width: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if width is None:
        arr = np.broadcast_to(arr, (bsz,)) if arr.ndim == 0 else arr
        want = (bsz,)
    else:
        arr = np.broadcast_to(arr, (bsz, width)) if arr.shape == (width,) else arr
        want = (bsz, width)
    if arr.shape != want:
        raise ValueError(f"{name} must have shape {want} (or broadcast to it), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name}[{', '.join(map(str, bad))}] is {arr[tuple(bad)]} (not finite)")
    return np.ascontiguousarray(arr)


def solve_rod(
    seg_lengths: np.ndarray,
    tensions: np.ndarray,
    spec: RobotSpec,
    *,
    payload=0.0,
    tip_force=None,
    tip_moment=None,
    points_per_segment: int = 11,
    steps_per_segment: int = 10,
    tol: float = 1e-9,
    max_iter: int = 30,
    continuation: bool = True,
) -> RodSolution:
    """Solve the tendon rod for given segment rest lengths ``(B, n)`` (m) and tendon
    tensions ``(B, n, 4)`` (N), with gravity from the spec, a tip payload (kg, scalar or
    ``(B,)``) and optional world-frame tip force ``(B, 3)`` (N) and moment ``(B, 3)`` (N m).

    ``steps_per_segment`` RK4 steps per segment (rounded up to a multiple of
    ``points_per_segment - 1``); ``tol`` on the boundary residual (N, moments x100/m)."""
    seg_lengths = np.asarray(seg_lengths, dtype=np.float64)
    if seg_lengths.ndim != 2 or seg_lengths.shape[1] != spec.n_segments:
        raise ValueError(f"seg_lengths must be (B, {spec.n_segments}), got {seg_lengths.shape}")
    bsz = seg_lengths.shape[0]
    if not np.all(np.isfinite(seg_lengths)) or (seg_lengths <= 0).any():
        raise ValueError(f"seg_lengths must be positive and finite, got min {seg_lengths.min()}")
    tensions = np.asarray(tensions, dtype=np.float64)
    if tensions.shape != (bsz, spec.n_segments, 4):
        raise ValueError(f"tensions must be (B, {spec.n_segments}, 4), got {tensions.shape}")
    if not np.all(np.isfinite(tensions)) or (tensions < 0).any():
        raise ValueError("tensions must be finite and non-negative (a tendon cannot push)")
    payload = _as_batch(payload, bsz, "payload", None)
    if (payload < 0).any():
        raise ValueError(f"payload must be non-negative (kg), got {payload.min()}")
    k = int(points_per_segment)
    if k < 2:
        raise ValueError(f"points_per_segment must be at least 2, got {points_per_segment}")
    if int(steps_per_segment) < 1:
        raise ValueError(f"steps_per_segment must be positive, got {steps_per_segment}")
    every = math.ceil(int(steps_per_segment) / (k - 1))
    steps = every * (k - 1)
    g = np.asarray(spec.gravity)
    f_tip = payload[:, None] * g[None, :]
    if tip_force is not None:
        f_tip = f_tip + _as_batch(tip_force, bsz, "tip_force", 3)
    m_tip = np.zeros((bsz, 3)) if tip_moment is None else _as_batch(tip_moment, bsz, "tip_moment", 3)
    theta = spec.tendon_angles().reshape(-1)
    r = np.ascontiguousarray(spec.d * np.stack((np.cos(theta), np.sin(theta)), axis=1))
    ga = spec.shear_modulus * spec.area
    kse = np.array([ga, ga, spec.youngs_modulus * spec.area])
    kbt = np.array([spec.bending_stiffness, spec.bending_stiffness, 2.0 * spec.shear_modulus * spec.second_moment])
    f_line = spec.line_density * g
    rmount = np.asarray(spec.mount_rotation).reshape(3, 3)
    n_points = spec.n_segments * (k - 1) + 1
    out = dict(
        x=np.zeros((bsz, 6)),
        points=np.zeros((bsz, n_points, 3)),
        p_int=np.zeros((bsz, 3)),
        rtip=np.zeros((bsz, 3, 3)),
        residual=np.zeros(bsz),
        converged=np.zeros(bsz, dtype=np.bool_),
        nint=np.zeros(bsz, dtype=np.int64),
    )
    import numba

    numba.set_num_threads(kernel_threads())
    kernel.solve_batch(
        np.ascontiguousarray(seg_lengths),
        np.ascontiguousarray(tensions.reshape(bsz, -1)),
        r,
        kse,
        kbt,
        f_line,
        np.ascontiguousarray(f_tip),
        m_tip,
        rmount,
        steps,
        every,
        float(tol),
        int(max_iter),
        bool(continuation),
        out["x"],
        out["points"],
        out["p_int"],
        out["rtip"],
        out["residual"],
        out["converged"],
        out["nint"],
    )
    x = out["x"].copy()
    x[:, 3:] /= kernel.MOMENT_SCALE
    _, s = sample_arc_lengths(torch.from_numpy(seg_lengths), torch.linspace(0.0, 1.0, k, dtype=torch.float64))
    s = s.numpy()
    return RodSolution(
        points=out["points"],
        s=s,
        tip_rotation=out["rtip"],
        base_wrench=x,
        p_integral=out["p_int"],
        residual=out["residual"],
        converged=out["converged"],
        n_integrations=out["nint"],
    )


def truth_shape(
    actions: torch.Tensor,
    spec: RobotSpec,
    payload=0.0,
    tip_force=None,
    *,
    points_per_segment: int = 11,
    steps_per_segment: int = 10,
    tol: float = 1e-9,
    max_iter: int = 30,
) -> Shape:
    """The truth robot's static shape under ``actions (B, 3n)`` (m).

    ``payload``: tip mass (kg), scalar or ``(B,)``; ``tip_force``: optional world-frame
    tip force ``(B, 3)`` (N). Returns a :class:`Shape` in the dtype/device of
    ``actions`` with ``converged (B,)`` and ``residual (B,)``. A sample whose Newton
    iteration fails is retried with continuation in the external loads; one that still
    fails is flagged ``converged = False`` (and warned about), never silently NaN.
    Not differentiable (it is the robot, not a model)."""
    if not isinstance(actions, torch.Tensor):
        raise TypeError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
    check_actions(actions, spec)
    a = actions.detach().to("cpu", torch.float64).numpy()
    length, _ = segment_curvatures(torch.from_numpy(a), spec)
    if isinstance(payload, torch.Tensor):
        payload = payload.detach().cpu().numpy()
    if isinstance(tip_force, torch.Tensor):
        tip_force = tip_force.detach().cpu().numpy()
    sol = solve_rod(
        length.numpy(),
        tendon_tensions(a, spec),
        spec,
        payload=payload,
        tip_force=tip_force,
        points_per_segment=points_per_segment,
        steps_per_segment=steps_per_segment,
        tol=tol,
        max_iter=max_iter,
    )
    bad = ~sol.converged
    if bad.any():
        idx = np.flatnonzero(bad)
        warnings.warn(
            f"truth_shape: {bad.sum()} of {len(bad)} samples did not converge "
            f"(indices {idx[:10].tolist()}, residual up to {sol.residual[bad].max():.3g}); "
            "they are flagged in Shape.converged",
            RuntimeWarning,
            stacklevel=2,
        )
    like = dict(dtype=actions.dtype, device=actions.device)
    return Shape(
        points=torch.as_tensor(sol.points, **like),
        s=torch.as_tensor(sol.s, **like),
        tip=torch.as_tensor(sol.points[:, -1], **like),
        tip_rotation=torch.as_tensor(sol.tip_rotation, **like),
        points_per_segment=int(points_per_segment),
        converged=torch.as_tensor(sol.converged, device=actions.device),
        residual=torch.as_tensor(sol.residual, **like),
    )
