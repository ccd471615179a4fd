"""Baseline controllers (policies for :func:`tdcr_lib.tracking.track`).

:class:`JacobianPolicy` is the classical model-based feedback controller: damped least
squares on the tip Jacobian of a differentiable shape model (the prior, or a trained
Shape-NODE), driven by the *measured* tip error::

    a_(k+1) = clip(a_k + J^T (J J^T + lambda^2 I)^-1 (g_k - x_k)),   J = d tip / d a at a_k

It is the reference the learned policy is compared with, and it exercises the tracking
loop without any training.
"""

from __future__ import annotations

from typing import Callable

import torch

from .prior import prior_shape
from .robot import Observation
from .spec import RobotSpec

__all__ = ["JacobianPolicy"]


class JacobianPolicy:
    """Resolved-rate damped-least-squares tip control on ``model`` (default: the prior).

    ``model(actions (B, 3n)) -> Shape`` must be differentiable. ``gain`` scales the step
    (1: go for the target in one step), ``damping`` (m) is ``lambda``; actions are kept
    ``margin`` (fraction) inside the bounds."""

    horizon = 1

    def __init__(self, spec: RobotSpec, model: Callable | None = None, *, gain: float = 1.0,
                 damping: float = 0.005, margin: float = 0.02) -> None:
        self.spec = spec
        self.model = model if model is not None else (lambda a: prior_shape(a, spec))
        self.gain, self.damping = float(gain), float(damping)
        self.bounds = torch.as_tensor(spec.action_bounds, dtype=torch.float64) * (1.0 - margin)

    def act(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor:
        """``targets (B, M, 3)``: the first is the next goal. Returns ``(B, 3n)``."""
        if obs.tip is None:
            raise ValueError("JacobianPolicy needs a measured tip; the observation has none")
        a = obs.actions.to(torch.float64)
        params = next(iter(getattr(self.model, "parameters", lambda: iter(()))()), None)
        dtype = params.dtype if params is not None else torch.float64

        def tip(x):
            return self.model(x.to(dtype)).tip.to(torch.float64).sum(0)

        jac = torch.autograd.functional.jacobian(tip, a).permute(1, 0, 2)  # (B, 3, 3n)
        err = (targets[:, 0].to(torch.float64) - obs.tip.to(torch.float64)).unsqueeze(-1)  # (B, 3, 1)
        jjt = jac @ jac.transpose(1, 2) + self.damping ** 2 * torch.eye(3, dtype=torch.float64)
        step = jac.transpose(1, 2) @ torch.linalg.solve(jjt, err)
        return torch.maximum(torch.minimum(a + self.gain * step.squeeze(-1), self.bounds), -self.bounds)
