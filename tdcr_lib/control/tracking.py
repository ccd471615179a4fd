"""Closed-loop trajectory tracking: any policy on any :class:`~tdcr_lib.robots.robot.Robot`.

A *policy* is an object with ``act(obs, targets) -> actions``: ``obs`` the robot's
:class:`~tdcr_lib.robots.robot.Observation`, ``targets (B, M, 3)`` the next ``M`` reference tip
positions (the desired trajectory over the policy's horizon, the last one repeated at
the end), ``actions (B, 3n)``; optionally ``reset(obs)`` before a run, ``skip(obs, targets) -> actions | None`` on a
step without a tip (``None`` or no ``skip``: the loop holds the last command) and a
``horizon`` attribute (default 1).

:func:`track` runs the loop ``measure -> act -> apply`` over a reference ``targets
(T, 3)`` and returns a :class:`TrackingResult` with the per-axis RMSE/STD in mm.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm.auto import tqdm

from ..robots.obstacles import clearance as body_clearance
from ..robots.robot import Robot

__all__ = ["track", "TrackingResult", "tracking_errors", "along_track_errors", "clearance_metrics"]

log = logging.getLogger("tdcr_lib.control.tracking")


@dataclass
class TrackingResult:
    """One closed-loop run (``B`` robots in parallel), SI units; metrics in mm."""

    targets: np.ndarray
    """Reference ``(T, 3)``."""
    tips: np.ndarray
    """Tip after each step ``(B, T, 3)``: the true tip where the robot exposes it (simulation),
    else the measured one."""
    measured: np.ndarray
    """Measured tip after each step ``(B, T, 3)`` (NaN where the sensor lost it)."""
    actions: np.ndarray
    """The actions the encoders read after each step ``(B, T, 3n)``."""
    shapes: np.ndarray | None
    """True backbone points after each step ``(B, T, N, 3)`` (simulation only)."""
    metrics: dict[str, float] = field(default_factory=dict)
    """:func:`tracking_errors` of ``tips`` against ``targets``."""
    seconds_per_step: float = float("nan")
    """Wall time of one policy decision (``act``), mean over the run."""
    seconds_total: float = float("nan")
    """Wall time of the whole run (reset, settling and scored steps)."""
    held_steps: int = 0
    """Steps on which the tip was not measured (the policy not asked to act: the last
    command held, or the policy's ``skip`` gave one)."""
    clearance: np.ndarray | None = None
    """Where the robot has obstacles and exposes its true shape: the body's clearance from the
    nearest obstacle after each step ``(B, T)`` (m; the minimum over the backbone points, body
    radius included; negative: a collision)."""
    start_clearance: np.ndarray | None = None
    """The same at the start state ``(B,)`` (m), before any control: a start already in
    collision is counted in ``metrics["start_collisions"]`` and logged, not scored silently."""


def tracking_errors(tips: np.ndarray, targets: np.ndarray) -> dict[str, float]:
    """Per-axis RMSE and STD (of the signed error) in mm, pooled over robots and steps,
    and the mean and max Euclidean error. ``tips (B, T, 3)``, ``targets (T, 3)``; steps
    with NaN tips (not measured) are left out."""
    err = (np.asarray(tips) - np.asarray(targets)[None]) * 1e3
    flat = err.reshape(-1, 3)
    flat = flat[np.isfinite(flat).all(1)]  # steps without a measurement (hardware, lost marker)
    if flat.shape[0] == 0:
        return {
            **{f"{k}_{ax}": float("nan") for k in ("rmse", "std") for ax in "xyz"},
            "mean_dist": float("nan"),
            "max_dist": float("nan"),
        }
    out = {}
    for i, ax in enumerate("xyz"):
        out[f"rmse_{ax}"] = float(np.sqrt(np.mean(flat[:, i] ** 2)))
        out[f"std_{ax}"] = float(np.std(flat[:, i]))
    dist = np.linalg.norm(flat, axis=1)
    out["mean_dist"], out["max_dist"] = float(dist.mean()), float(dist.max())
    return out


def along_track_errors(tips: np.ndarray, targets: np.ndarray, *, moving: float = 1e-4) -> dict[str, float]:
    """The tip error split along and across the reference's direction of motion, in mm.

    ``tips (B, T, 3)``; ``targets (T, 3)`` (one reference for every robot) or ``(B, T, 3)``. The
    direction ``u`` at each step is the reference's central difference, and only the steps where
    the reference moves more than ``moving`` metres a step are counted (at rest there is no
    direction). With ``e = tip - target``: ``along_mm``, the mean of ``e . u`` (positive: the tip
    is ahead of the reference, negative: it trails), ``along_rms_mm`` and ``cross_rms_mm``, the
    RMS of ``e . u`` and of the rest of ``e``; ``bias_mm``, the mean over robots of the norm of each
    robot's mean error vector (over all its steps); ``moving_steps``, the steps counted. A
    controller that under-commands a moving target trails it: ``along_mm`` tells that from noise,
    which averages out of it. Steps with NaN tips (not measured) are left out."""
    tips = np.asarray(tips, dtype=float)
    targets = np.asarray(targets, dtype=float)
    if tips.ndim != 3 or tips.shape[-1] != 3:
        raise ValueError(f"tips must be (B, T, 3), got {tips.shape}")
    if targets.shape not in (tips.shape[1:], tips.shape):
        raise ValueError(f"targets must be (T, 3) or (B, T, 3) for tips {tips.shape}, got {targets.shape}")
    if tips.shape[1] < 2:
        raise ValueError(f"along-track errors need at least 2 steps, got {tips.shape[1]}")
    if not np.isfinite(targets).all():
        raise ValueError("targets must be finite")
    if not (np.isfinite(moving) and moving >= 0):
        raise ValueError(f"moving must be a non-negative step length (m), got {moving!r}")
    ref = np.broadcast_to(targets, tips.shape)
    v = np.gradient(ref, axis=1)
    speed = np.linalg.norm(v, axis=-1)
    u = v / np.maximum(speed, 1e-12)[..., None]
    err = (tips - ref) * 1e3
    seen = np.isfinite(err).all(-1)
    keep = seen & (speed > moving)
    along = (err * u).sum(-1)
    cross = err - along[..., None] * u
    count = seen.sum(1)  # (B,)
    mean_vec = np.where(seen[..., None], err, 0.0).sum(1) / np.maximum(count, 1)[:, None]
    bias = np.linalg.norm(mean_vec, axis=-1)[count > 0]
    n = int(keep.sum())
    if n == 0:
        nan = float("nan")
        return {"along_mm": nan, "along_rms_mm": nan, "cross_rms_mm": nan, "bias_mm": nan, "moving_steps": 0}
    return {
        "along_mm": float(along[keep].mean()),
        "along_rms_mm": float(np.sqrt((along[keep] ** 2).mean())),
        "cross_rms_mm": float(np.sqrt((cross[keep] ** 2).sum(-1).mean())),
        "bias_mm": float(np.mean(bias)),
        "moving_steps": n,
    }


def clearance_metrics(clearance: np.ndarray, start_clearance: np.ndarray) -> dict[str, float]:
    """``min_clearance`` (mm, over robots and steps), ``collisions`` (steps with a clearance
    below zero, summed over robots) and ``start_collisions`` (robots that started in one)."""
    return {
        "min_clearance": float(np.min(clearance)) * 1e3,
        "collisions": float(np.sum(clearance < 0)),
        "start_collisions": float(np.sum(np.asarray(start_clearance) < 0)),
    }


def reference_window(targets: torch.Tensor, t: int, horizon: int) -> torch.Tensor:
    """The ``horizon`` reference points from step ``t`` on, the last one repeated past the end."""
    idx = torch.clamp(torch.arange(t, t + horizon), max=targets.shape[0] - 1)
    return targets[idx]


def track(
    policy, robot: Robot, targets, *, start_actions=None, settle: int = 10, progress: bool = False
) -> TrackingResult:
    """Track ``targets (T, 3)`` (m) in closed loop.

    The robot is reset to ``start_actions`` (default straight), then ``settle`` steps
    steer it to ``targets[0]`` (not scored), then one step per reference point. The policy's
    window at each step is the reference as the robot meets it: ``targets[0]`` held over the
    settling steps, so a preview shows the motion only in the last steps before it starts. A step
    whose measurement has no tip (a lost marker or frame) holds the last command without
    asking the policy to act (a policy's ``skip`` may give a dead-reckoned one); wrap the robot
    in :class:`~tdcr_lib.robots.hardware.SafetyLayer` for a timeout. A robot that reports the actions it
    ``last_applied`` (the safety layer: clamped, rate-limited or held) has the loop hold those, and a
    policy with ``command_sent`` (the lab Control-NODE, whose servo model reads its previous
    command) is told them wherever they differ from its command. The robot is stopped on the way
    out, also on an error or Ctrl-C; it is not closed (one connection serves many runs: close
    it, or leave its ``with`` block, when done).

    A robot with ``obstacles`` that exposes its true shape (the simulated robot, the twin) adds
    :func:`clearance_metrics` to the metrics: the body's clearance at every backbone point and
    scored step, and whether a run started in collision (logged as a warning)."""
    ref = torch.as_tensor(np.asarray(targets), dtype=torch.float64)
    if ref.ndim != 2 or ref.shape[1] != 3 or ref.shape[0] < 1:
        raise ValueError(f"targets must be (T, 3) positions in metres, got {tuple(ref.shape)}")
    if not bool(torch.isfinite(ref).all()):
        raise ValueError("targets contain non-finite values")
    horizon = int(getattr(policy, "horizon", 1))

    started = time.perf_counter()
    try:
        obs = robot.reset(start_actions)
        batch = obs.actions.shape[0]
        obstacles = tuple(getattr(robot, "obstacles", ()) or ())
        watch = bool(obstacles) and getattr(robot, "shape", None) is not None
        radius = robot.spec.body_radius
        start_clear = body_clearance(robot.shape.points.numpy(), obstacles, radius).min(-1) if watch else None
        if watch and (start_clear < 0).any():
            log.warning(
                "%d of %d runs start in collision (clearance %.1f mm at the start state)",
                int((start_clear < 0).sum()),
                batch,
                float(start_clear.min()) * 1e3,
            )
        clear = []
        if hasattr(policy, "reset"):
            policy.reset(obs)
        command = obs.actions.clone()
        tips, measured, acts, shapes, spent, held, decided = [], [], [], [], 0.0, 0, 0
        n_steps = settle + ref.shape[0]
        for step in tqdm(range(n_steps), disable=not progress, leave=False, desc="tracking"):
            # the reference as the robot meets it: ref[0] held over the settling steps, then the
            # trajectory; a preview window near the end of the settling shows the start of the motion
            window = ref[torch.clamp(torch.arange(step, step + horizon) - settle, 0, ref.shape[0] - 1)]
            window = window.unsqueeze(0).expand(batch, -1, -1)
            if obs.tip is None:  # the sensor lost the tip: hold the last command, unless the
                held += 1  # policy's skip() dead-reckons one (it is never asked to act)
                blind = policy.skip(obs, window) if hasattr(policy, "skip") else None
                if blind is not None:
                    command = blind
            else:
                t0 = time.perf_counter()
                command = policy.act(obs, window)
                spent, decided = spent + time.perf_counter() - t0, decided + 1
            robot.apply(command)
            sent = getattr(robot, "last_applied", None)  # a safety layer's clamp, rate limit or hold
            if sent is not None and not torch.equal(sent, command.to(sent.dtype)):
                command = sent  # what went out is what the loop holds next, and what the policy is told
                if hasattr(policy, "command_sent"):
                    policy.command_sent(command)
            obs = robot.measure()
            if step >= settle:
                true_shape = getattr(robot, "shape", None)
                seen = obs.tip.numpy() if obs.tip is not None else np.full((batch, 3), np.nan)
                # the true tip where the robot exposes it; on hardware the measured one (NaN where lost)
                tips.append(true_shape.tip.numpy() if true_shape is not None else seen)
                measured.append(seen)
                acts.append(obs.actions.numpy())
                if true_shape is not None:
                    shapes.append(true_shape.points.numpy())
                    if watch:
                        clear.append(body_clearance(shapes[-1], obstacles, radius).min(-1))
    except BaseException as exc:  # an error or Ctrl-C on its way out: stop, without masking it
        try:
            robot.stop()
        except Exception as stop_exc:
            log.error("stop after %s failed: %s", type(exc).__name__, stop_exc)
        raise
    robot.stop()
    tips_a = np.stack(tips, 1)
    metrics = tracking_errors(tips_a, ref.numpy())
    clear_a = np.stack(clear, 1) if watch else None
    if watch:
        metrics.update(clearance_metrics(clear_a, start_clear))
    return TrackingResult(
        targets=ref.numpy(),
        tips=tips_a,
        measured=np.stack(measured, 1),
        actions=np.stack(acts, 1),
        shapes=np.stack(shapes, 1) if shapes else None,
        metrics=metrics,
        seconds_per_step=spent / max(decided, 1),
        held_steps=held,
        seconds_total=time.perf_counter() - started,
        clearance=clear_a,
        start_clearance=start_clear,
    )
