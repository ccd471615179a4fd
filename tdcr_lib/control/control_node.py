"""The Control-NODE: a shape-aware policy trained MPC-style through a frozen Shape-NODE
(paper §II-C, eq. 13, Table IV).

The policy is an augmented neural ODE *in time* whose state is the robot's action ``q``
plus ``n_aug`` augmented dimensions ``z``. One control step is one Euler step of::

    q' = r * b * tanh(pi_theta(P, x, q, g, z))[:3n],    z' = tanh(pi_theta(...))[3n:] - z

``P`` the backbone downsampled to ``n_shape_points`` points (from the Shape-NODE), ``x``
the (measured) tip, ``g`` the next target, ``b`` the action bounds and ``r`` the largest
action change per step as a fraction of them; ``q`` is kept inside the bounds. The ``-z``
leak keeps ``z`` in [-1, 1] however long the run: without it ``z`` integrates a
bounded rate and leaves the range seen in the ``M``-step training rollouts within tens of
steps, and a 400-step closed-loop run degrades from 0.4 mm to 9 mm tip error. Because
the policy outputs an action *rate* driven by the tip error it sees, it acts on the
measured tip in closed loop: a model error shows up as a tip error and is corrected on the
next step, as integral action would.

Training (:func:`train_control_node`), each iteration: random reset actions, their shapes
from the Shape-NODE, targets made by perturbing the reached tip over the ``M``-step
horizon, then the policy rolled out ``M`` steps through the Shape-NODE with Gaussian
observation noise, minimising eq. 13::

    sum_k a|x_k - g_k|^2 + b|q_k - q_(k-1)|^2 + c|P_k - P_(k-1)|^2  +  l|x_M - g_M|^2
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from ..learning.optim import cosine_schedule
from ..learning.shape_node import NetworkConfig
from ..report import checkpoint_machine, git_commit
from ..robots.robot import Observation
from ..rods.differences import central_difference, central_stencil
from ..rods.spec import RobotSpec

__all__ = [
    "ControlNODE",
    "ControlNODEConfig",
    "ControlTrainConfig",
    "train_control_node",
    "shape_indices",
    "prior_dls_steps",
]

log = logging.getLogger("tdcr_lib.control.control_node")


PRIOR_DLS_DAMPING = 0.005
"""m, the damping of the lab policy's prior DLS step inputs (:func:`prior_dls_steps`)."""
PRIOR_FD_STEP = 1e-6
"""m, the central-difference step of the prior's tip Jacobian in :func:`prior_dls_steps`."""


REMOVED_BASE_LAW_AT = "bf6e844"
"""The last commit with ``base_law="offset_inverse"``."""
REMOVED_BASE_LAW = (
    "(the residual on the offset-filtered backlash inverse, reading its frames through the model as its law) "
    f"was tried and removed after commit {REMOVED_BASE_LAW_AT}: on the selection set it tracked at 0.347 mm "
    "mean at 10 s against the shipped residual's 0.327 and its own law's 0.162, and lost the payload target "
    "(20 g / 0 g 1.357 against 1.228; README, the residual candidates)"
)
"""Why ``base_law="offset_inverse"`` went (the error a config or checkpoint asking for it raises)."""

LAW_STEP_SCALE = 0.2
"""Normalisation of a residual policy's law-step input ``c_law - q``, a fraction of the bounds."""
BAND_SCALE = 0.0004
"""m, normalisation of a residual policy's band input (the training's largest band)."""


def prior_dls_steps(
    q: torch.Tensor,
    errors: torch.Tensor,
    spec: RobotSpec,
    damping: float = PRIOR_DLS_DAMPING,
    fd_step: float = PRIOR_FD_STEP,
) -> torch.Tensor:
    """``J+ e`` for each of ``errors (B, M, 3)`` (m) with ``J`` the kinematic prior's tip
    Jacobian at ``q (B, 3n)`` (central differences of the closed form, float64) and
    ``J+ = J^T (J J^T + damping^2 I)^-1``; returns ``(B, M, 3n)`` in ``q``'s dtype. No
    gradient flows through it (a feature, like the observation)."""
    from ..rods.prior import prior_closed_form

    with torch.no_grad():
        n = q.shape[1]
        lim = torch.as_tensor(spec.action_bounds, dtype=torch.float64, device=q.device) - 2 * fd_step
        a = torch.maximum(torch.minimum(q.to(torch.float64), lim), -lim)  # keep the stencil inside the bounds
        tips = prior_closed_form(central_stencil(a, fd_step), spec, points_per_segment=2).tip
        jac = central_difference(tips, n, fd_step).transpose(1, 2)  # (B, 3, n)
        jjt = jac @ jac.transpose(1, 2) + damping**2 * torch.eye(3, dtype=torch.float64, device=q.device)
        sol = torch.linalg.solve(jjt, errors.to(torch.float64).transpose(1, 2))  # (B, 3, M)
        return (jac.transpose(1, 2) @ sol).transpose(1, 2).to(q.dtype)


def shape_indices(n_points: int, k: int) -> list[int]:
    """``k`` backbone point indices evenly spread over points ``1 .. n_points - 1`` (the
    base is fixed, so it carries no information)."""
    if k < 1 or k > n_points - 1:
        raise ValueError(f"cannot pick {k} shape points from {n_points} (base excluded)")
    return [int(round(v)) for v in np.linspace(0, n_points - 1, k + 1)[1:]]


@dataclass(frozen=True)
class ControlNODEConfig(NetworkConfig):
    """Architecture of a :class:`ControlNODE` (saved in every checkpoint)."""

    horizon: int = 3
    """M, control steps per training rollout (and the targets the policy is given)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths (paper: 256@256, LeakyReLU, Tanh output)."""
    n_aug: int = 4
    """Augmented state dimensions carried from step to step."""
    n_shape_points: int = 10
    """Backbone points of the shape input (paper: 10)."""
    rate: float = 0.15
    """Largest action change per control step, as a fraction of the action bounds."""
    error_scale: float = 0.01
    """Normalisation (m) of the tip error input ``g - x``."""
    negative_slope: float = 0.01
    aug_leak: float = 1.0
    """The augmented state follows ``z' = (tanh(pi)_z - z) * aug_leak`` (Euler step 1), so
    it stays in [-1, 1] over a run of any length; 0 gives the unbounded ``z' = tanh(pi)_z``."""

    variant: str = "paper"
    """``"paper"``: the paper's policy (next target only, action-rate output on the measured
    tip). ``"lab"``: the policy for a rig whose servos lag and whose camera is late
    (:mod:`tdcr_lib.control.control_lab`): it sees ``horizon`` preview targets, the Shape-NODE's tip
    at the fresh encoders, the model's bias measured on the late frame, whether the frame
    arrived, and its own pending command. ``"obstacle"``: the lab variant plus, for each of
    the ``n_shape_points`` body points, its clearance from the nearest obstacle and the
    direction away from it (:mod:`tdcr_lib.control.control_obstacle`)."""
    bias_scale: float = 0.01
    """Normalisation (m) of the lab variant's bias input ``x_meas - f(q_frame)``."""
    prior_steps: bool = True
    """Lab variant: also give the policy, for each preview target, the damped-least-squares
    action step ``J+ (g_j - x_est)`` on the kinematic prior's tip Jacobian at the encoders
    (5 mm damping, central differences of the closed form): the direction in action space
    that the network would otherwise have to learn as an inverse of the whole workspace."""

    plant_input: bool = False
    """Lab variant: also give the policy what the lab knows of its actuation, ``(tau / dt,
    latency)`` (the identified servo lag over the control period, the camera latency in
    periods; ``(0, 0)`` on a quasi-static robot), so that one policy can serve the lab rig and
    the paper's quasi-static robot (trained on both: ``LabTrainConfig.quasi_static_fraction``).
    Set by :meth:`ControlNODE.attach` from the regime and the identified lag. False: the
    shipped lab policy, which knows only its training plant."""

    base_law: str = "none"
    """Lab variant: ``"none"``, the policy's command is its own, ``q + r b tanh(pi)``;
    ``"backlash_inverse"``, a residual policy on the strongest classical law of the lab rig,
    the compensated Jacobian with the identified backlash inverted
    (:class:`~tdcr_lib.control.controllers.JacobianPolicy` with ``compensate`` and ``backlash``
    on the Shape-NODE, gain ``base_gain``): the command is ``c_law + r b tanh(pi)``, and the
    network also sees the law's step ``c_law - q`` and the identified band. Why: that law tracks
    the lab rig at half the plain policy's error (README, notebook 03), so the network starts from
    its precision (its last layer's command rows start at zero: the untrained policy *is* the
    law) and learns only what the law leaves: the coming targets, the payload, the band's error.
    The policy is told the band a reversal test identified and the servo lag a step response
    identified (:meth:`ControlNODE.attach`)."""
    base_gain: float = 0.3
    """``K`` of the base law (the lowest-error gain of the backlash inverse on the helix tuning runs,
    0.187 mm against 0.213 at the shared grid's lowest, 0.5)."""

    clearance_scale: float = 0.02
    """Obstacle variant: normalisation (m) of the clearance inputs."""
    clearance_far: float = 0.05
    """Obstacle variant: clearances beyond this (m) count as nothing near (``"clearance"``
    inputs give them as this, ``"proximity"`` inputs as zero; a free workspace reads the same)."""
    clearance_input: str = "clearance"
    """Obstacle variant, how a body point's obstacle is encoded (:meth:`ControlNODE.clearance_features`):
    ``"clearance"``, its clearance clamped at ``clearance_far`` and the unit direction away from
    it (a free workspace reads ``clearance_far``, a non-zero input); ``"proximity"``, how far it
    is inside ``clearance_far`` and the direction scaled by the same: every input is exactly 0
    when nothing is within ``clearance_far``, so a policy widened from the lab policy stays the
    lab policy's function of its inputs there, whatever the fine-tuning does to the new columns."""

    def __post_init__(self) -> None:
        if self.variant not in ("paper", "lab", "obstacle"):
            raise ValueError(f"variant must be 'paper', 'lab' or 'obstacle', got {self.variant!r}")
        if not (0 <= self.aug_leak <= 1):
            raise ValueError(f"aug_leak must be in [0, 1], got {self.aug_leak}")
        if self.horizon < 1 or self.n_aug < 0 or self.n_shape_points < 1 or not self.hidden:
            raise ValueError(f"bad Control-NODE architecture: {self}")
        if not (0 < self.rate <= 1):
            raise ValueError(f"rate must be in (0, 1], got {self.rate}")
        if self.base_law == "offset_inverse":
            raise ValueError(
                f"base_law='offset_inverse' {REMOVED_BASE_LAW}; check out {REMOVED_BASE_LAW_AT} to load or train it"
            )
        if self.base_law not in ("none", "backlash_inverse"):
            raise ValueError(f"base_law must be 'none' or 'backlash_inverse', got {self.base_law!r}")
        if self.base_law != "none" and (self.variant != "lab" or self.plant_input):
            raise ValueError(
                f"base_law={self.base_law!r} is for the lab variant without plant_input, "
                f"got variant={self.variant!r}, plant_input={self.plant_input}"
            )
        if not (math.isfinite(self.base_gain) and self.base_gain > 0):
            raise ValueError(f"base_gain must be positive, got {self.base_gain}")
        if self.clearance_input not in ("clearance", "proximity"):
            raise ValueError(f"clearance_input must be 'clearance' or 'proximity', got {self.clearance_input!r}")


class ControlNODE(nn.Module):
    """The policy for robot ``spec``. :meth:`step` is one control step on tensors;
    :meth:`act` is the closed-loop interface of :func:`tdcr_lib.track` (it estimates the
    current shape with ``shape_model`` and carries ``z`` between calls)."""

    def __init__(
        self,
        spec: RobotSpec,
        config: ControlNODEConfig | None = None,
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        seed: int = 0,
        **overrides: Any,
    ) -> None:
        super().__init__()
        config = config or ControlNODEConfig()
        if overrides:
            config = ControlNODEConfig.from_dict({**config.to_dict(), **overrides})
        self.spec, self.config = spec, config
        n_q = spec.n_actions
        if config.variant in ("lab", "obstacle"):  # P, f(q), bias, frame flag, preview errors, q, command, z
            n_in = 3 * config.n_shape_points + 3 + 3 + 1 + 3 * config.horizon + 2 * n_q + config.n_aug
            n_in += n_q * config.horizon if config.prior_steps else 0
            n_in += 4 * config.n_shape_points if config.variant == "obstacle" else 0  # clearance, direction
            n_in += 2 if config.plant_input else 0  # tau / dt, latency
            n_in += n_q + 1 if config.base_law != "none" else 0  # the law's step, the band
        else:  # P, x, g, g - x, q, z
            n_in = 3 * config.n_shape_points + 3 + 3 + 3 + n_q + config.n_aug
        dims = [n_in, *config.hidden, n_q + config.n_aug]
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self.layers = nn.ModuleList(
                nn.Linear(i, o, dtype=dtype, device=device) for i, o in zip(dims[:-1], dims[1:])
            )
            if config.base_law != "none":  # the untrained residual adds nothing: the policy is the law
                with torch.no_grad():
                    self.layers[-1].weight[:n_q].zero_()
                    self.layers[-1].bias[:n_q].zero_()
        like = dict(dtype=dtype, device=device)
        self.register_buffer("bounds", torch.as_tensor(spec.action_bounds, **like), persistent=False)
        self.reach = spec.n_segments * (spec.l0 + spec.extension_bound)
        self.horizon = config.horizon
        self.shape_model = None
        self.latency = 1
        """Lab variant: control periods between the frame and the encoders it is paired
        with (the rig's known camera latency; 0 for a quasi-static robot)."""
        self.plant: tuple[float, float] | None = None
        """Lab variant with ``plant_input``: ``(tau / dt, latency)`` of the robot it acts on
        (:meth:`attach`)."""
        self.law = None
        """With a ``base_law``: the :class:`~tdcr_lib.control.controllers.JacobianPolicy` it acts
        on (:meth:`attach` builds it)."""
        self._z: torch.Tensor | None = None
        self._lab_state: dict[str, Any] | None = None

    @property
    def dtype(self) -> torch.dtype:
        return self.layers[0].weight.dtype

    def law_alone(self) -> ControlNODE:
        """A residual policy (a ``base_law``) with its residual's outputs zeroed: a copy that
        commands exactly its law, inside the same plant, state and bounds, as the untrained
        residual does. A diagnostic (what the residual adds on the same episodes). The copy
        shares no weights or state with this policy and is not attached: :meth:`attach` it as
        this one is before a closed loop."""
        if self.config.base_law == "none":
            raise ValueError("law_alone is for a policy with a base law; this one has none")
        held = self.shape_model, self.law, self._lab_state
        self.shape_model = self.law = self._lab_state = None
        try:
            twin = copy.deepcopy(self)
        finally:
            self.shape_model, self.law, self._lab_state = held
        n_q = self.spec.n_actions
        with torch.no_grad():
            twin.layers[-1].weight[:n_q].zero_()
            twin.layers[-1].bias[:n_q].zero_()
        return twin

    def attach(
        self,
        shape_model,
        regime,
        *,
        servo_tau: float | None = None,
        backlash: float | None = None,
        jacobian_net=None,
    ) -> ControlNODE:
        """Act through ``shape_model`` (a Shape-NODE or its ``inference_engine()``) on a robot
        in ``regime``, told its camera latency (periods; 0 for a quasi-static robot): how every
        notebook deploys a lab-variant policy. A policy with ``plant_input`` is also told the
        servo lag ``servo_tau`` (s) the lab identified (never the regime's true one), as
        ``servo_tau / regime.dt``. A policy with a ``base_law`` is told the identified
        ``servo_tau`` and ``backlash`` (m, :func:`~tdcr_lib.control.controllers.identify_backlash`)
        and builds its law on ``shape_model`` (its compiled engine, Jacobian by central
        differences, where it has one: as the classical row is built), or with ``jacobian_net`` (a
        :class:`~tdcr_lib.learning.jacobian_net.JacobianNet`) on that network's Jacobian. Returns the
        policy."""
        if jacobian_net is not None and self.config.base_law == "none":
            raise ValueError("jacobian_net is for a policy with a base law (the residual policy's law)")
        self.shape_model, self.latency = shape_model, int(regime.latency)
        if self.config.base_law != "none":
            from .controllers import compensated_law, jacobian_model

            for name, v in (("servo_tau", servo_tau), ("backlash", backlash)):
                if v is None or not (math.isfinite(v) and v >= 0):
                    raise ValueError(
                        f"this policy acts on the backlash inverse: attach(..., {name}=value >= 0), got {v!r}"
                    )
            model, kw = jacobian_model(shape_model)
            self.law = compensated_law(
                self.spec,
                model,
                regime,
                gain=self.config.base_gain,
                servo_tau=float(servo_tau),
                backlash=float(backlash),
                jacobian_net=jacobian_net,
                **kw,
            )
        if self.config.plant_input:
            if servo_tau is None or not (math.isfinite(servo_tau) and servo_tau >= 0):
                raise ValueError(
                    f"this policy is told the identified servo lag: attach(..., servo_tau=s >= 0), got {servo_tau!r}"
                )
            self.plant = (float(servo_tau) / float(regime.dt), float(regime.latency))
        return self

    def plant_features(self, batch: int) -> torch.Tensor | None:
        """``(batch, 2)`` the plant input (None for a policy without one)."""
        if not self.config.plant_input:
            return None
        if self.plant is None:
            raise RuntimeError("this policy is told its plant: attach(shape_model, regime, servo_tau=...) first")
        return torch.tensor(self.plant, dtype=self.dtype, device=self.bounds.device).expand(batch, 2)

    def shape_point_indices(self, n_points: int) -> list[int]:
        """The backbone points of the shape input, from a backbone of ``n_points``."""
        return shape_indices(n_points, self.config.n_shape_points)

    def points_input(self, points: torch.Tensor) -> torch.Tensor:
        """``(B, N, 3)`` backbone -> ``(B, 3 k)`` the downsampled shape input."""
        return points[:, self.shape_point_indices(points.shape[1])].reshape(points.shape[0], -1)

    def step(
        self, shape_in: torch.Tensor, tip: torch.Tensor, q: torch.Tensor, goal: torch.Tensor, z: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One control step. ``shape_in (B, 3k)``, ``tip (B, 3)``, ``q (B, 3n)``,
        ``goal (B, 3)`` (m), ``z (B, a)`` -> next ``(q, z)``."""
        cfg = self.config
        x = torch.cat(
            (
                shape_in / self.reach,
                tip / self.reach,
                goal / self.reach,
                (goal - tip) / cfg.error_scale,
                q / self.bounds,
                z,
            ),
            1,
        )
        return self._head(x, q, z)

    def _head(self, x: torch.Tensor, q: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The MLP on the inputs ``x``, then the Euler step of both variants: the action
        ``q + r b tanh(pi)_q`` within the bounds, and the leaky augmented state."""
        cfg = self.config
        for layer in self.layers[:-1]:
            x = nn.functional.leaky_relu(layer(x), cfg.negative_slope)
        out = torch.tanh(self.layers[-1](x))
        n_q = self.spec.n_actions
        q_next = q + cfg.rate * self.bounds * out[:, :n_q]
        q_next = torch.maximum(torch.minimum(q_next, self.bounds), -self.bounds)
        leak = cfg.aug_leak
        z_next = z + out[:, n_q:] if leak == 0 else (1 - leak) * z + leak * out[:, n_q:]
        return q_next, z_next

    def step_lab(
        self,
        shape_in: torch.Tensor,
        tip_model: torch.Tensor,
        bias: torch.Tensor,
        seen: torch.Tensor,
        preview: torch.Tensor,
        q: torch.Tensor,
        command: torch.Tensor,
        z: torch.Tensor,
        obstacles: torch.Tensor | None = None,
        plant: torch.Tensor | None = None,
        law: torch.Tensor | None = None,
        band: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of the lab variant. ``shape_in (B, 3k)`` and ``tip_model (B, 3)``: the
        Shape-NODE at the encoders ``q (B, 3n)``; ``bias (B, 3)``: the measured tip minus the
        model's tip at the encoders the frame belongs to (held over lost frames);
        ``seen (B, 1)``: 1 where this step's frame arrived; ``preview (B, M, 3)``: the next
        ``M`` targets; ``command (B, 3n)``: the last command (the servos still move toward
        it). Returns the next command ``q + r b tanh(pi)`` (within the bounds) and ``z``.
        The obstacle variant also takes the packed ``obstacles (B, K, 6)``
        (:func:`tdcr_lib.robots.obstacles.pack`; ``K = 0`` for none). A policy with
        ``plant_input`` takes ``plant (B, 2)``, ``(tau / dt, latency)`` per row. A policy with a
        ``base_law`` takes the law's command ``law (B, 3n)`` (gradients flow through it) and the
        identified band ``band (B, 1)`` (m), and returns ``law + r b tanh(pi)``."""
        cfg = self.config
        if preview.shape[1] != cfg.horizon:
            raise ValueError(f"the lab policy takes {cfg.horizon} preview targets, got {preview.shape[1]}")
        est = (tip_model + bias).unsqueeze(1)  # the best estimate of the tip now
        rel = (preview - est) / cfg.error_scale
        feats = [
            shape_in / self.reach,
            tip_model / self.reach,
            bias / cfg.bias_scale,
            seen,
            rel.reshape(q.shape[0], -1),
            q / self.bounds,
            (command - q) / (cfg.rate * self.bounds),
            z,
        ]
        if cfg.prior_steps:
            steps = prior_dls_steps(q.detach(), (preview - est).detach(), self.spec)
            feats.append((steps / (cfg.rate * self.bounds)).reshape(q.shape[0], -1))
        if cfg.variant == "obstacle":
            if obstacles is None:
                raise ValueError("the obstacle policy needs the packed obstacles (B, K, 6); K = 0 for none")
            feats.append(self.clearance_features(shape_in, bias, obstacles))
        if cfg.plant_input:
            if plant is None or plant.shape != (q.shape[0], 2):
                got = None if plant is None else tuple(plant.shape)
                raise ValueError(f"this policy takes its plant (B, 2) = (tau / dt, latency), got {got}")
            feats.append(plant.to(q.dtype))
        base = q
        if cfg.base_law != "none":
            if law is None or band is None or law.shape != q.shape or band.shape != (q.shape[0], 1):
                got = [None if t is None else tuple(t.shape) for t in (law, band)]
                raise ValueError(f"this residual policy takes its law's command (B, 3n) and the band (B, 1), got {got}")
            base = law.to(q.dtype)
            feats += [(base - q).detach() / (LAW_STEP_SCALE * self.bounds), band.to(q.dtype) / BAND_SCALE]
        return self._head(torch.cat(feats, 1), base, z)

    def clearance_features(self, shape_in: torch.Tensor, bias: torch.Tensor, obstacles: torch.Tensor) -> torch.Tensor:
        """The obstacle variant's input ``(B, 4k)``: for each of the ``k`` body points, with
        ``c`` its clearance from the nearest obstacle (the body radius taken off) clamped at
        ``clearance_far`` and ``n`` the unit direction away from it, ``c / clearance_scale`` and
        ``n`` (``clearance_input="clearance"``), or ``(far - c) / clearance_scale`` and
        ``n (far - c) / far`` (``"proximity"``: zero with nothing within ``far``). The points are
        the Shape-NODE's at the encoders moved by the measured tip bias in proportion to their
        place along the body (a payload's sag grows toward the tip). An observation: no
        gradient flows through it."""
        from ..robots.obstacles import nearest

        cfg = self.config
        with torch.no_grad():
            b, k = shape_in.shape[0], cfg.n_shape_points
            frac = torch.arange(1, k + 1, dtype=shape_in.dtype, device=shape_in.device) / k
            pts = shape_in.reshape(b, k, 3) + frac[None, :, None] * bias.unsqueeze(1)
            d, n = nearest(pts, obstacles.to(pts.dtype), far=1.0)
            c = (d - self.spec.body_radius).clamp(max=cfg.clearance_far)
            if cfg.clearance_input == "clearance":
                return torch.cat((c / cfg.clearance_scale, n.reshape(b, -1)), 1)
            near = cfg.clearance_far - c
            return torch.cat(
                (near / cfg.clearance_scale, (n * (near / cfg.clearance_far).unsqueeze(-1)).reshape(b, -1)), 1
            )

    def inference_engine(self, shape_model):
        """A compiled (numba, float64, CPU) copy of the lab policy and its Shape-NODE
        (``shape_model``: a :class:`~tdcr_lib.learning.shape_node.ShapeNODE` or its
        ``inference_engine()``) for the control loop of a rig: the same ``act``/``skip``
        interface and decision, without the torch step's per-operation overhead
        (:class:`~tdcr_lib.control.policy_engine.ControlNODEEngine`). Only the lab variant; a
        residual policy (a ``base_law``) runs its attached law in torch beside it (on a
        ``jacobian_net``, :meth:`attach`, that law costs a tenth of a millisecond)."""
        from .policy_engine import ControlNODEEngine

        return ControlNODEEngine(
            self,
            shape_model,
            damping=PRIOR_DLS_DAMPING,
            fd_step=PRIOR_FD_STEP,
            law_scale=LAW_STEP_SCALE,
            band_scale=BAND_SCALE,
        )

    # ------------------------------------------------------------------ closed loop
    def reset(self, obs: Observation) -> None:
        self._z = None
        self._lab_state = None
        if self.law is not None:
            self.law.reset(obs)

    def command_sent(self, command: torch.Tensor) -> None:
        """The command that went out instead of this policy's last one (a safety filter,
        :class:`~tdcr_lib.control.safety.ClearanceFilter`, changed it): the lab variants' servo
        model reads it as the previous command. The paper variant keeps no command."""
        st = getattr(self, "_lab_state", None)
        if st is not None:
            if command.shape != st["command"].shape:
                raise ValueError(f"command_sent needs {tuple(st['command'].shape)}, got {tuple(command.shape)}")
            st["command"] = command.to(st["command"].dtype)

    def skip(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor | None:
        """A step without a frame: the paper variant holds the last command (``None``); the
        lab variant acts on its held bias, told that the frame is missing."""
        if self.config.variant == "paper" or self._lab_state is None:
            return None
        return self._act_lab(obs, targets, seen=False)

    def _act_lab(self, obs: Observation, targets: torch.Tensor, seen: bool) -> torch.Tensor:
        q = obs.actions.to(self.dtype)
        st = self._lab_state
        if st is None or st["z"].shape[0] != q.shape[0]:
            st = self._lab_state = {
                "z": q.new_zeros(q.shape[0], self.config.n_aug),
                "command": q.clone(),
                "tips": [],
                "bias": q.new_zeros(q.shape[0], 3),
            }
        with torch.no_grad():
            shape = self.shape_model(q.double() if not isinstance(self.shape_model, nn.Module) else q)
            tip_model = shape.tip.to(self.dtype)
            st["tips"] = (st["tips"] + [tip_model])[-(self.latency + 1) :]
            if seen:  # the frame shows the robot ``latency`` periods ago: pair it with the model's tip then
                st["bias"] = obs.tip.to(self.dtype) - st["tips"][0]
            flag = q.new_full((q.shape[0], 1), 1.0 if seen else 0.0)
            obst = None
            if self.config.variant == "obstacle":
                from ..robots.obstacles import pack

                obst = pack(obs.obstacles, q.shape[0], dtype=self.dtype, device=q.device)
            residual = {}
            if self.config.base_law != "none":  # the law's command and the band, for a residual policy
                residual = dict(zip(("law", "band"), self._law_command(obs, targets, seen)))
            c, st["z"] = self.step_lab(
                self.points_input(shape.points.to(self.dtype)),
                tip_model,
                st["bias"],
                flag,
                targets.to(self.dtype),
                q,
                st["command"],
                st["z"],
                obst,
                self.plant_features(q.shape[0]),
                **residual,
            )
            st["command"] = c
        return c.double()

    def _law_command(self, obs: Observation, targets: torch.Tensor, seen: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """The base law's command ``(B, 3n)`` for this step (dead-reckoned without a frame; the
        encoders held before its first frame) and the band ``(B, 1)``, in the policy's dtype."""
        if self.law is None:
            raise RuntimeError(
                "this policy acts on the backlash inverse: attach(shape_model, regime, servo_tau=, backlash=) first"
            )
        c = self.law.act(obs, targets) if seen else self.law.skip(obs, targets)
        if c is None:
            c = obs.actions.to(torch.float64)
        band = torch.full((c.shape[0], 1), self.law.backlash, dtype=self.dtype, device=c.device)
        return c.to(self.dtype), band

    def act(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor:
        """Closed-loop step: ``targets (B, M, 3)``, the first is the next goal."""
        if self.config.variant in ("lab", "obstacle"):
            if self.shape_model is None:
                raise RuntimeError("set policy.shape_model (a Shape-NODE or its inference engine) before act()")
            if obs.tip is None:
                raise ValueError("the observation has no tip position (marker lost?)")
            return self._act_lab(obs, targets, seen=True)
        if self.shape_model is None:
            raise RuntimeError("set policy.shape_model (a Shape-NODE or its inference engine) before act()")
        if obs.tip is None:
            raise ValueError("the observation has no tip position (marker lost?)")
        q = obs.actions.to(self.dtype)
        with torch.no_grad():
            shape = self.shape_model(q.double() if not isinstance(self.shape_model, nn.Module) else q)
            if self._z is None or self._z.shape[0] != q.shape[0]:
                self._z = q.new_zeros(q.shape[0], self.config.n_aug)
            q_next, self._z = self.step(
                self.points_input(shape.points.to(self.dtype)),
                obs.tip.to(self.dtype),
                q,
                targets[:, 0].to(self.dtype),
                self._z,
            )
        return q_next.double()


@dataclass(frozen=True)
class ControlTrainConfig:
    """Control-NODE training; defaults are the paper's (Table IV) where it gives them."""

    iterations: int = 10_000
    batch_size: int = 256
    lr: float = 1e-3
    lr_final: float = 1e-5
    """Cosine decay to this (the paper states no schedule)."""
    alpha: float = 5000.0
    beta: float = 100.0
    gamma: float = 200.0
    lam: float = 1000.0
    """Eq. 13 weights: tip error, action change, shape change, terminal tip error."""
    target_speed: float = 0.0
    """Std (m per step) of a per-rollout constant target velocity (moving targets, as
    along a trajectory), added to the random steps; off by default."""
    obs_noise: float = 0.00033
    """Std (m) of the Gaussian noise on the observed tip and shape (paper)."""
    reset_fraction: float = 0.8
    """Reset actions uniform within this fraction of the bounds."""
    target_offset: float = 0.004
    """Std (m) of the first target's offset from the reached tip."""
    target_step: float = 0.003
    """Std (m) of each further target's step along the horizon."""
    seed: int = 0
    eval_every: int = 500
    grad_clip: float = 1.0
    model: ControlNODEConfig = field(default_factory=ControlNODEConfig)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["model"] = self.model.to_dict()
        return out


def _rollout(
    policy: ControlNODE,
    shape_model,
    q0: torch.Tensor,
    start,
    targets: torch.Tensor,
    cfg: ControlTrainConfig,
    gen: torch.Generator | None,
):
    """Eq. 13 over one horizon from actions ``q0`` with Shape-NODE shape ``start``;
    returns (loss, final tip error (B,), final actions (B, 3n) detached)."""
    pts, tip, q = start.points, start.tip, q0
    z = q0.new_zeros(q0.shape[0], policy.config.n_aug)
    loss = q0.new_zeros(())
    prev_in = policy.points_input(pts)
    noise = lambda t: t + cfg.obs_noise * torch.randn(t.shape, generator=gen, dtype=t.dtype) if gen is not None else t  # noqa: E731
    for k in range(targets.shape[1]):
        q_next, z = policy.step(noise(prev_in), noise(tip), q, targets[:, k], z)
        shape = shape_model(q_next)
        shape_in = policy.points_input(shape.points)
        loss = (
            loss
            + (
                cfg.alpha * (shape.tip - targets[:, k]).pow(2).sum(-1)
                + cfg.beta * (q_next - q).pow(2).sum(-1)
                + cfg.gamma * (shape_in - prev_in).pow(2).sum(-1)
            ).mean()
        )
        q, tip, prev_in = q_next, shape.tip, shape_in
    loss = loss + cfg.lam * (tip - targets[:, -1]).pow(2).sum(-1).mean()
    return loss, (tip - targets[:, -1]).norm(dim=-1), q.detach()


def _sample(
    spec: RobotSpec,
    shape_model,
    cfg: ControlTrainConfig,
    batch: int,
    gen: torch.Generator,
    dtype: torch.dtype,
    horizon: int,
):
    """Random reset actions, their Shape-NODE shapes, and targets: the reached tip plus an
    offset, a constant per-rollout velocity and random steps."""
    bounds = torch.as_tensor(spec.action_bounds, dtype=dtype)
    q0 = (torch.rand(batch, spec.n_actions, generator=gen, dtype=dtype) * 2 - 1) * bounds * cfg.reset_fraction
    with torch.no_grad():
        start = shape_model(q0)
    steps = torch.randn(batch, horizon, 3, generator=gen, dtype=dtype) * cfg.target_step
    steps = steps + torch.randn(batch, 1, 3, generator=gen, dtype=dtype) * cfg.target_speed
    steps[:, 0] = torch.randn(batch, 3, generator=gen, dtype=dtype) * cfg.target_offset
    return q0, start, start.tip.unsqueeze(1) + torch.cumsum(steps, 1)


def train_control_node(
    shape_model, config: ControlTrainConfig | None = None, *, progress: bool = True, checkpoint=None
) -> tuple[ControlNODE, dict[str, Any]]:
    """Train a Control-NODE through the frozen ``shape_model`` (a trained Shape-NODE);
    returns ``(policy, history)``. The policy with the lowest validation terminal tip
    error (a fixed, seeded set of 1,024 rollouts) is kept."""
    cfg = config or ControlTrainConfig()
    spec = shape_model.spec
    dtype = shape_model.dtype
    freeze(shape_model)
    policy = ControlNODE(spec, cfg.model, dtype=dtype, seed=cfg.seed)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    sched = cosine_schedule(opt, cfg.lr, cfg.lr_final, cfg.iterations)
    gen = torch.Generator().manual_seed(cfg.seed)
    val_gen = torch.Generator().manual_seed(10_000 + cfg.seed)
    val_q0, val_start, val_targets = _sample(spec, shape_model, cfg, 1024, val_gen, dtype, cfg.model.horizon)
    history: dict[str, Any] = {"iteration": [], "loss": [], "val_tip_error_mm": [], "seconds": []}
    best, best_state, window = math.inf, None, []
    commit = git_commit()  # the code that trains, recorded before anything can change it
    t0 = time.perf_counter()
    bar = tqdm(range(1, cfg.iterations + 1), desc="Control-NODE", disable=not progress, leave=False)
    for it in bar:
        q0, start, targets = _sample(spec, shape_model, cfg, cfg.batch_size, gen, dtype, cfg.model.horizon)
        loss, _, _ = _rollout(policy, shape_model, q0, start, targets, cfg, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
        opt.step()
        sched.step()
        window.append(float(loss.detach()))
        if it % cfg.eval_every == 0 or it == cfg.iterations:
            with torch.no_grad():
                _, err, _ = _rollout(policy, shape_model, val_q0, val_start, val_targets, cfg, None)
            val = float(err.mean()) * 1e3
            if record_evaluation(history, it, window, val, t0, bar) < best:
                best, best_state = val, copy.deepcopy(policy.state_dict())
            window = []
            log.info("it %d: loss %.5f, val terminal tip error %.3f mm", it, history["loss"][-1], val)
    bar.close()
    finish_training(policy, history, best, best_state, t0, cfg, shape_model, checkpoint, commit)
    return policy, history


def freeze(shape_model):
    """``shape_model`` without gradients, in eval mode (every policy trains through it frozen)."""
    for p in shape_model.parameters():
        p.requires_grad_(False)
    return shape_model.eval()


def record_evaluation(history: dict[str, Any], it: int, window: list[float], val: float, t0: float, bar) -> float:
    """Append one evaluation (iteration, mean loss since the last one, validation error,
    seconds) to ``history`` and the progress bar; returns ``val``."""
    history["iteration"].append(it)
    history["loss"].append(float(np.mean(window)))
    history["val_tip_error_mm"].append(val)
    history["seconds"].append(time.perf_counter() - t0)
    bar.set_postfix(loss=f"{history['loss'][-1]:.4f}", val_mm=f"{val:.3f}")
    return val


def finish_training(
    policy: ControlNODE,
    history: dict[str, Any],
    best: float,
    best_state,
    t0: float,
    cfg,
    shape_model,
    checkpoint,
    commit: str,
    extra: dict[str, Any] | None = None,
) -> None:
    """Keep the best weights, time the run into ``history`` and, if ``checkpoint`` is a path,
    save the policy with its provenance (``cfg`` is the training config: ``.model``,
    ``.iterations``, ``.to_dict()``)."""
    elapsed = time.perf_counter() - t0
    policy.load_state_dict(best_state)
    policy.eval()
    history.update(best_val_tip_error_mm=best, seconds_total=elapsed, seconds_per_iteration=elapsed / cfg.iterations)
    if checkpoint is None:
        return
    from ..learning.checkpoint import save_checkpoint

    save_checkpoint(
        checkpoint,
        policy,
        "control_node",
        model_config=cfg.model.to_dict(),
        spec=policy.spec,
        metrics={
            "best_val_tip_error_mm": best,
            "seconds_total": elapsed,
            "seconds_per_iteration": elapsed / cfg.iterations,
        },
        train_config=cfg.to_dict(),
        extra={
            "history": history_plain(history),
            "machine": checkpoint_machine(),
            "shape_node": getattr(shape_model, "checkpoint_metadata", {}).get("created", "untracked"),
            "shape_model_sha256": getattr(shape_model, "checkpoint_metadata", {}).get("weights_sha256", "untracked"),
            "git_commit": commit,
            **(extra or {}),
        },
    )


def history_plain(history: dict[str, Any]) -> dict[str, list]:
    return {k: list(history[k]) for k in ("iteration", "loss", "val_tip_error_mm", "seconds")}
