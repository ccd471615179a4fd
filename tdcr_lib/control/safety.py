"""A whole-body clearance filter on any policy's command, through the Shape-NODE.

A learned policy trades clearance against tracking through the weights of its loss, and where
the reference itself runs through an obstacle that trade ends inside it (notebook 04, section 9;
:attr:`~tdcr_lib.control.control_obstacle.ObstacleTrainConfig.contact_weight`). A safety filter
makes clearance a constraint instead of a cost: the policy proposes the command ``c0``, the
filter sends the command nearest to it whose modelled body keeps the margin ``m`` from every
obstacle,

    min |c - c0|^2   subject to   c_i(c) >= m   for every backbone point i,

with ``c_i(c)`` the clearance (body radius included) of point ``i`` of the shape model's
backbone at ``c`` (any shape model callable, e.g. the Shape-NODE's compiled engine). The
constraints are linearised at the **last command sent** ``q`` (which kept the margin), not at
the proposal: ``c_i(q) + g_i . (c - q) >= m`` with ``g_i = d c_i / d c`` by central
differences, for the points within ``margin + band`` at ``q`` or inside the margin at the
proposal. A point already inside the margin at ``q`` (a start there, or a point near the
robot's fixed base, which no command moves) is held at its clearance, ``g_i . (c - q) >= 0``,
instead of being pushed out, so ``c = q`` always meets the constraints. (A first version asked
those points for the whole margin: for a base point, whose ``g_i`` is near zero, that sent the
command far off, and with a post 22 mm from the robot's axis the robot stayed where it
started.) Where no point is that near, or the proposal's modelled body keeps the margin (the
exact check) and meets the linearised constraints (it stays on the side of the obstacle it
came from), the command passes unchanged, so the filter costs nothing away from obstacles.
Otherwise the quadratic programme is solved by Hildreth's dual coordinate ascent (``sweeps``
passes over the constraints, batch-first). Linearising at the proposal instead would let the command jump
from one side of an obstacle to the other as the reference crosses its centre, the servos
carrying the real body through it on the way (a first version did: 4 collision steps on the
circle through an 8 mm sphere, against 0 with the anchor at the last command); so would passing
a proposal that is clear on the obstacle's far side (2 collision steps at another position). The tip's
motion along the obstacle's surface, every direction the constraints leave free, stays the
policy's. The modelled body is the commanded one; the servo lag, backlash and the model's
error on the true body are what the margin is for.

The filter wraps a policy (``ClearanceFilter(policy, shape_model, spec)``) and is itself one
(``reset`` / ``act`` / ``skip``, every other attribute the wrapped policy's). It tells a policy
that keeps its last command (the lab Control-NODE's servo model) what was sent instead, through
``policy.command_sent(c)``. ``steps_filtered`` counts the steps it changed since the last reset.
"""

from __future__ import annotations

import math

import torch

from ..robots.obstacles import pack, signed_distance
from ..robots.robot import Observation
from ..rods.differences import central_difference, central_stencil

__all__ = ["ClearanceFilter"]


class ClearanceFilter:
    """The clearance filter of the module doc around ``policy``.

    ``shape_model`` maps actions ``(B, 3n)`` (float64) to a shape with ``points (B, N, 3)``;
    ``margin`` (m) is the least modelled clearance; the points within ``margin + band`` (m) of an
    obstacle at the last command are constrained; ``sweeps`` passes of Hildreth's method;
    ``fd_step`` (m) the central differences' step."""

    def __init__(
        self,
        policy,
        shape_model,
        spec,
        *,
        margin: float = 0.010,
        band: float = 0.020,
        sweeps: int = 20,
        fd_step: float = 1e-5,
    ) -> None:
        if not (math.isfinite(margin) and margin >= 0 and math.isfinite(band) and band >= 0):
            raise ValueError(f"margin and band must be non-negative distances (m), got {margin} and {band}")
        if int(sweeps) < 1:
            raise ValueError(f"sweeps must be at least 1, got {sweeps}")
        if not (math.isfinite(fd_step) and fd_step > 0):
            raise ValueError(f"fd_step must be positive, got {fd_step}")
        self.policy, self.model, self.spec = policy, shape_model, spec
        self.margin, self.band, self.sweeps, self.fd_step = float(margin), float(band), int(sweeps), float(fd_step)
        self._anchor = None
        # the filtered command stays two difference steps inside the bounds, where the stencil is defined
        self.bounds = torch.as_tensor(spec.action_bounds, dtype=torch.float64) - 2 * fd_step
        self.steps_filtered = 0

    def __getattr__(self, name: str):  # horizon, latency, shape_model, ...: the wrapped policy's
        if name == "policy":
            raise AttributeError(name)
        return getattr(self.policy, name)

    # ------------------------------------------------------------------ the policy protocol
    def reset(self, obs: Observation | None) -> None:
        self.steps_filtered = 0
        self._anchor = None if obs is None else obs.actions.to(torch.float64).clone()
        self.policy.reset(obs)

    def act(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor:
        return self._send(obs, self.policy.act(obs, targets))

    def skip(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor | None:
        c = self.policy.skip(obs, targets) if hasattr(self.policy, "skip") else None
        return None if c is None else self._send(obs, c)

    def command_sent(self, command: torch.Tensor) -> None:
        """The command that went out instead of the filtered one (a safety layer downstream
        changed it): the next filter step is anchored there, and the policy is told."""
        self._anchor = torch.as_tensor(command, dtype=torch.float64).clone()
        if hasattr(self.policy, "command_sent"):
            self.policy.command_sent(command)

    # ------------------------------------------------------------------ the filter
    def _send(self, obs: Observation, command: torch.Tensor) -> torch.Tensor:
        anchor = self._anchor
        if anchor is None or anchor.shape != command.shape:
            anchor = obs.actions.to(torch.float64)
        c = command
        if obs.obstacles:
            c, changed = self.filter(command, pack(obs.obstacles, command.shape[0]), anchor)
            if changed:
                self.steps_filtered += 1
                if hasattr(self.policy, "command_sent"):
                    self.policy.command_sent(c)
        self._anchor = c.to(torch.float64).clone()
        return c

    def clearances(self, commands: torch.Tensor, obstacles: torch.Tensor) -> torch.Tensor:
        """The modelled clearance (m) of every backbone point: ``commands (B', 3n)`` with packed
        ``obstacles (B', K, 6)`` -> ``(B', N)``."""
        points = self.model(commands).points.to(torch.float64)
        return signed_distance(points, obstacles).amin(-1) - self.spec.body_radius

    def filter(self, command: torch.Tensor, obstacles: torch.Tensor, anchor: torch.Tensor) -> tuple[torch.Tensor, bool]:
        """The filtered command ``(B, 3n)`` for packed ``obstacles (B, K, 6)``, the constraints
        linearised at ``anchor (B, 3n)`` (the last command sent), and whether any robot's
        command changed."""
        c0 = command.to(torch.float64)
        n = self.spec.n_actions
        for name, t in (("command", c0), ("anchor", anchor)):
            if t.ndim != 2 or t.shape[-1] != n or not bool(torch.isfinite(t).all()):
                raise ValueError(
                    f"the {name} must be finite (B, {n}), got {tuple(t.shape)} "
                    f"with {int((~torch.isfinite(t)).sum())} non-finite entries"
                )
        obst = obstacles.to(torch.float64)
        inside = torch.maximum(torch.minimum(c0, self.bounds), -self.bounds)
        short = self.clearances(inside, obst) < self.margin  # (B, N): the proposal's body in the margin
        q = torch.maximum(torch.minimum(anchor.to(torch.float64), self.bounds), -self.bounds)
        clear = self.clearances(q, obst)  # (B, N)
        near = (clear < self.margin + self.band) | short
        if not bool(near.any()):
            return command, False
        x = central_stencil(q, self.fd_step, centre=True)
        cl = self.clearances(x, obst.repeat_interleave(2 * n + 1, 0))
        g = central_difference(cl, n, self.fd_step, centre=True).transpose(1, 2)  # (B, N, n)
        # g_i . (c - q) >= need_i for the near points: a point outside the margin may approach it, one
        # already inside (a start there, or a point near the fixed base that no command moves) may not
        # come closer; d = 0 always meets them, so the programme is feasible
        need = torch.clamp(self.margin - clear, max=0.0)
        d = c0 - q
        linear_ok = ((g @ d.unsqueeze(-1)).squeeze(-1) >= need).logical_or(~near).all()
        if not bool(short.any()) and bool(linear_ok):  # clear, and on the side of the obstacle it came from
            return command, False
        # Hildreth's dual coordinate ascent: the nearest d to the proposal on the constraints' side
        lam = torch.zeros_like(clear)
        gg = g.pow(2).sum(-1).clamp_min(1e-12)
        on = near.to(torch.float64)
        for _ in range(self.sweeps):
            for i in range(clear.shape[1]):
                gap = (need[:, i] - (g[:, i] * d).sum(-1)) / gg[:, i]
                new = (lam[:, i] + gap).clamp_min(0) * on[:, i]
                d = d + (new - lam[:, i]).unsqueeze(-1) * g[:, i]
                lam[:, i] = new
        c = torch.maximum(torch.minimum(q + d, self.bounds), -self.bounds)
        return c.to(command.dtype), True
