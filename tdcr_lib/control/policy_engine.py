"""The lab Control-NODE's compiled decision step, for the control loop of a rig.

``policy.inference_engine(shape_model)`` copies a lab :class:`~tdcr_lib.control.control_node.ControlNODE`'s
weights into a :class:`ControlNODEEngine`: the same closed-loop interface (``reset``, ``act``,
``skip``, ``horizon``, ``latency``) and the same decision, computed by the Shape-NODE's
compiled engine and a compiled policy step (:mod:`._policy_kernel`) in float64 instead of torch
operations in float32. At batch 1 that is the difference between the torch step's dispatch
overhead and the arithmetic (``python -m tdcr_lib bench --only control_node`` measures both).

The two agree to float32 rounding: on the same inputs the commands differ by about 1e-7 of
the action bounds (``tests/test_policy_engine.py``). The project's tables are computed with the
torch policy; the engine is the path for a real control loop, where the decision time counts.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from ..robots.robot import Observation
from ..rods.spec import check_actions

__all__ = ["ControlNODEEngine"]


class ControlNODEEngine:
    """Compiled inference of a lab :class:`ControlNODE` with its Shape-NODE (see
    :meth:`ControlNODE.inference_engine`). The weights are copied: later changes to the
    policy or the shape model do not reach the engine. CPU, float64, no gradients. (``policy`` is
    not imported here: ``control_node`` builds the engine.)"""

    def __init__(
        self,
        policy: Any,
        shape_model: Any,
        *,
        damping: float,
        fd_step: float,
        law_scale: float = 0.0,
        band_scale: float = 0.0,
    ) -> None:
        from ..learning._node_kernel import as_typed_list
        from ..learning.shape_node import ShapeNODE, ShapeNODEEngine
        from . import _policy_kernel

        cfg = policy.config
        if cfg.variant != "lab":
            raise ValueError(
                f"the compiled engine implements the lab policy, this one is the {cfg.variant!r} variant "
                "(use its act(); the paper policy's torch step meets its time target)"
            )
        if cfg.base_law != "none" and policy.law is None:
            raise ValueError(
                "this policy acts on a base law: attach(shape_model, regime, servo_tau=, backlash=) before the engine"
            )
        if cfg.plant_input and policy.plant is None:
            raise ValueError(
                "this policy is told its plant: attach(shape_model, regime, servo_tau=...) before the engine"
            )
        if isinstance(shape_model, ShapeNODE):
            shape_model = shape_model.inference_engine()
        if not isinstance(shape_model, ShapeNODEEngine):
            raise TypeError(
                f"shape_model must be a ShapeNODE or its inference_engine(), got {type(shape_model).__name__}"
            )
        if shape_model.spec.n_segments != policy.spec.n_segments:
            raise ValueError(
                f"the shape model is for {shape_model.spec.n_segments} segments, "
                f"the policy for {policy.spec.n_segments}"
            )
        self.spec, self.config = policy.spec, cfg
        self.horizon, self.latency = policy.horizon, policy.latency
        self.checkpoint_metadata = getattr(policy, "checkpoint_metadata", None)
        self.shape_model = shape_model
        f64 = lambda t: np.ascontiguousarray(t.detach().cpu().double().numpy())  # noqa: E731
        self._weights = as_typed_list([f64(layer.weight.t()) for layer in policy.layers])
        self._biases = as_typed_list([f64(layer.bias) for layer in policy.layers])
        n_points = shape_model.spec.n_segments * (shape_model.config.points_per_segment - 1) + 1
        self._idx = np.asarray(policy.shape_point_indices(n_points))
        spec = self.spec
        self._const = dict(
            slope=float(cfg.negative_slope),
            reach=float(policy.reach),
            error_scale=float(cfg.error_scale),
            bias_scale=float(cfg.bias_scale),
            rate=float(cfg.rate),
            bounds=np.ascontiguousarray(spec.action_bounds, dtype=np.float64),
            leak=float(cfg.aug_leak),
            prior_steps=bool(cfg.prior_steps),
            l0=float(spec.l0),
            d=float(spec.d),
            mount=np.ascontiguousarray(np.asarray(spec.mount_rotation, dtype=np.float64).reshape(3, 3)),
            damping=float(damping),  # the prior DLS step inputs' constants, from control_node
            fd_step=float(fd_step),
            # the plant input (tau / dt, latency), copied as the weights are
            plant=np.asarray(policy.plant if cfg.plant_input else (), dtype=np.float64),
        )
        # a residual policy's two extra inputs, scaled by control_node's constants (passed in: no import back)
        if cfg.base_law != "none" and not (law_scale > 0 and band_scale > 0):
            raise ValueError(f"a residual policy needs law_scale and band_scale > 0, got {law_scale}, {band_scale}")
        self._const.update(law_scale=float(law_scale), band_scale=float(band_scale))
        self._law = None
        if cfg.base_law != "none":  # the residual policy's law, its own copy (reset() gives it fresh state)
            self._law = copy.copy(policy.law)
            self._law.reset(None)
        self._step = _policy_kernel.lab_step
        self._state: dict[str, Any] | None = None

    def reset(self, obs: Observation | None = None) -> None:
        self._state = None
        if self._law is not None:
            self._law.reset(obs)

    def act(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor:
        """Closed-loop step: ``targets (B, M, 3)`` (m), the first is the next goal -> the
        command ``(B, 3n)`` (float64), as :meth:`ControlNODE.act`."""
        if obs.tip is None:
            raise ValueError("the observation has no tip position (marker lost?)")
        return self._act(obs, targets, seen=True)

    def command_sent(self, command: torch.Tensor) -> None:
        """The command that went out instead of the last one (a safety layer or filter changed
        it): the servo model reads it as the previous command, as :meth:`ControlNODE.command_sent`."""
        st = self._state
        if st is not None:
            c = np.asarray(torch.as_tensor(command).detach().cpu().numpy(), dtype=np.float64)
            if c.shape != st["command"].shape or not np.isfinite(c).all():
                raise ValueError(f"command_sent needs a finite {st['command'].shape} command, got {c}")
            st["command"] = c.copy()

    def skip(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor | None:
        """A step without a frame: act on the held bias, told that the frame is missing
        (``None`` before the first frame: hold the command)."""
        if self._state is None:
            return None
        return self._act(obs, targets, seen=False)

    def _act(self, obs: Observation, targets: torch.Tensor, seen: bool) -> torch.Tensor:
        check_actions(obs.actions, self.spec)
        q = np.ascontiguousarray(torch.as_tensor(obs.actions).detach().cpu().numpy(), dtype=np.float64)
        bsz = q.shape[0]
        g = np.ascontiguousarray(torch.as_tensor(targets).detach().cpu().numpy(), dtype=np.float64)
        if g.shape != (bsz, self.horizon, 3):
            raise ValueError(f"targets must have shape ({bsz}, {self.horizon}, 3), got {tuple(g.shape)}")
        if not np.isfinite(g).all():
            raise ValueError("targets contain non-finite values")
        st = self._state
        if st is None or st["z"].shape[0] != bsz:
            st = self._state = {
                "z": np.zeros((bsz, self.config.n_aug)),
                "command": q.copy(),
                "tips": [],
                "bias": np.zeros((bsz, 3)),
            }
        points, tip_model, _ = self.shape_model.arrays(q)
        st["tips"] = (st["tips"] + [tip_model])[-(self.latency + 1) :]
        if seen:  # the frame shows the robot ``latency`` periods ago: pair it with the model's tip then
            tip = np.asarray(torch.as_tensor(obs.tip).detach().cpu().numpy(), dtype=np.float64)
            if tip.shape != (bsz, 3) or not np.isfinite(tip).all():
                raise ValueError(f"the measured tip must be finite with shape ({bsz}, 3), got {tip}")
            st["bias"] = tip - st["tips"][0]
        flag = np.full(bsz, 1.0 if seen else 0.0)
        law, band = np.zeros((0, 0)), 0.0
        if self._law is not None:  # the law's command this step (dead-reckoned without a frame), as the torch policy
            c = self._law.act(obs, targets) if seen else self._law.skip(obs, targets)
            law = q.copy() if c is None else np.ascontiguousarray(c.detach().cpu().numpy(), dtype=np.float64)
            band = float(self._law.backlash)
        command, st["z"] = self._step(
            q,
            np.ascontiguousarray(points[:, self._idx]),
            tip_model,
            st["bias"],
            flag,
            g,
            st["command"],
            st["z"],
            self._weights,
            self._biases,
            law=law,
            band=band,
            **self._const,
        )
        st["command"] = command
        return torch.from_numpy(command.copy())
