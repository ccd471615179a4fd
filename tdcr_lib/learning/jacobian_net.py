"""A network fitted to the Shape-NODE's tip Jacobian, for a control law's decision step.

A resolved-rate law on the Shape-NODE (:class:`~tdcr_lib.control.controllers.JacobianPolicy`,
the backlash inverse that the residual lab policy acts on) needs the tip Jacobian
``J = d tip / d a`` (``3 x 3n``) at its rod estimate every control period. By central
differences that is the Shape-NODE's compiled engine at ``2 * 3n + 1`` points: about 4 ms at
batch 1, most of the residual policy's decision step. :class:`JacobianNet` learns the map
``a -> J`` from the Shape-NODE itself:

    J_hat(a) = S * MLP(a / b),

an MLP (SiLU) on the actions over their bounds ``b``, its ``3 * 3n`` outputs scaled entry by
entry by ``S``, the mean ``|J|`` of that entry over the training set, so that the loss (the mean
squared error of the scaled entries) weighs every entry by its own size. The training set is the
Shape-NODE's central-difference Jacobians (the law's own stencil, :func:`central_jacobians`) at
actions drawn uniformly inside the law's clip (``1 - margin`` of the bounds), made on demand by
:func:`train_jacobian_net`; nothing but the shipped Shape-NODE goes in. It is scored by the
relative error ``|J_hat - J|_F / |J|_F`` on held-out actions (median, 95th percentile, max), the
weights with the lowest held-out mean kept. Why a fitted Jacobian and not the kinematic prior's
closed form, which is as cheap: the law on the prior's Jacobian tracks markedly worse than on the
Shape-NODE's (README). What the fitted one changes in the closed loop is what
:func:`~tdcr_lib.experiments.control_study.fitted_jacobian_check` (``python -m tdcr_lib
jacobian-check``) measures.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from ..rods.differences import central_difference, central_stencil
from ..rods.spec import RobotSpec

__all__ = [
    "JacobianNetConfig",
    "JacobianTrainConfig",
    "JacobianNet",
    "central_jacobians",
    "jacobian_errors",
    "train_jacobian_net",
    "STORAGE_DTYPE",
]

log = logging.getLogger("tdcr_lib.learning.jacobian_net")


@dataclass(frozen=True)
class JacobianNetConfig:
    """The network: ``depth`` hidden layers of ``width`` SiLU units."""

    width: int = 256
    depth: int = 3

    def __post_init__(self) -> None:
        if int(self.width) < 1 or int(self.depth) < 1:
            raise ValueError(f"width and depth must be >= 1, got {self.width}, {self.depth}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> JacobianNetConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown JacobianNetConfig fields {sorted(unknown)}")
        return cls(**d)


@dataclass(frozen=True)
class JacobianTrainConfig:
    """The fit: ``n_train`` + ``n_val`` actions, ``iterations`` Adam steps of ``batch_size`` on
    a one-cycle schedule peaking at ``lr`` after ``warmup`` of the run; held-out error every
    ``eval_every`` steps. ``fd_step`` (m) is the central differences' step (the law's), ``margin``
    the share of the bounds the actions keep clear of (the law's clip)."""

    n_train: int = 36_000
    n_val: int = 4_000
    iterations: int = 20_000
    batch_size: int = 512
    lr: float = 2e-3
    warmup: float = 0.05
    eval_every: int = 1000
    fd_step: float = 1e-6
    margin: float = 0.02
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("n_train", "n_val", "iterations", "batch_size", "eval_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (self.lr > 0 and 0 < self.warmup < 1 and self.fd_step > 0 and 0 <= self.margin < 1):
            raise ValueError(
                f"need lr > 0, 0 < warmup < 1, fd_step > 0, 0 <= margin < 1; got {self.lr}, {self.warmup}, "
                f"{self.fd_step}, {self.margin}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class JacobianNet(nn.Module):
    """``J_hat(a)`` of the module doc: ``forward(actions (B, 3n)) -> (B, 3, 3n)``."""

    def __init__(
        self,
        spec: RobotSpec,
        config: JacobianNetConfig | None = None,
        *,
        scale: torch.Tensor | None = None,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.spec, self.config = spec, config or JacobianNetConfig()
        n = spec.n_actions
        like = dict(dtype=dtype, device=device)
        dims = [n] + [self.config.width] * self.config.depth + [3 * n]
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self.layers = nn.ModuleList(nn.Linear(i, o, **like) for i, o in zip(dims[:-1], dims[1:]))
        self.register_buffer("bounds", spec.action_bounds_tensor(**like))
        s = torch.ones(3, n, **like) if scale is None else torch.as_tensor(scale, **like)
        if s.shape != (3, n) or not bool(torch.isfinite(s).all()) or not bool((s > 0).all()):
            raise ValueError(f"scale must be positive and finite with shape (3, {n}), got {tuple(s.shape)}")
        self.register_buffer("scale", s.clone())

    @property
    def dtype(self) -> torch.dtype:
        return self.layers[0].weight.dtype

    def forward(self, actions: torch.Tensor) -> torch.Tensor:
        n = self.spec.n_actions
        if actions.ndim != 2 or actions.shape[1] != n:
            raise ValueError(f"actions must have shape (B, {n}), got {tuple(actions.shape)}")
        if not bool(torch.isfinite(actions).all()):
            raise ValueError("actions contain non-finite values")
        x = actions.to(self.dtype) / self.bounds
        for layer in self.layers[:-1]:
            x = nn.functional.silu(layer(x))
        return self.layers[-1](x).reshape(-1, 3, n) * self.scale


def central_jacobians(
    model: Callable, actions: torch.Tensor, fd_step: float = 1e-6, *, chunk: int = 400, progress: bool = False
) -> torch.Tensor:
    """``d tip / d a`` ``(B, 3, 3n)`` of ``model(actions) -> Shape`` (the Shape-NODE's engine) at
    ``actions (B, 3n)`` by central differences of step ``fd_step`` (m), ``chunk`` actions (and
    their ``2 * 3n`` neighbours) a call: the stencil of the law's ``jacobian="central"``."""
    a = torch.as_tensor(actions, dtype=torch.float64)
    b, n = a.shape
    out = torch.empty(b, 3, n, dtype=torch.float64)
    starts = range(0, b, chunk)
    for i in tqdm(starts, desc="Shape-NODE Jacobians", disable=not progress, leave=False):
        tips = model(central_stencil(a[i : i + chunk], fd_step)).tip.to(torch.float64)
        out[i : i + chunk] = central_difference(tips, n, fd_step).transpose(1, 2)
    return out


def jacobian_errors(net: JacobianNet, actions: torch.Tensor, jacobians: torch.Tensor) -> dict[str, float]:
    """``net``'s relative error ``|J_hat - J|_F / |J|_F`` at ``actions`` against ``jacobians``:
    its mean, median, 95th percentile and max."""
    with torch.no_grad():
        e = (net(actions).to(torch.float64) - jacobians).norm(dim=(1, 2)) / jacobians.norm(dim=(1, 2))
    return {
        "mean": float(e.mean()),
        "median": float(e.median()),
        "p95": float(e.quantile(0.95)),
        "max": float(e.max()),
    }


def train_jacobian_net(
    shape_node,
    config: JacobianTrainConfig | None = None,
    net_config: JacobianNetConfig | None = None,
    *,
    checkpoint=None,
    progress: bool = True,
) -> tuple[JacobianNet, dict[str, Any]]:
    """Fit a :class:`JacobianNet` to ``shape_node``'s Jacobians (module doc), in float32 on CPU or
    CUDA (where the Shape-NODE's own engine, on CPU, makes the data); the best held-out weights
    are kept and returned as a float64 network. With ``checkpoint`` (a path) it is saved with its
    provenance (configs, metrics, the Shape-NODE's weights digest, git commit). Returns
    ``(net, metrics)``: the held-out errors of the kept weights, the loss log, the times."""
    from .checkpoint import save_checkpoint

    cfg, net_cfg = config or JacobianTrainConfig(), net_config or JacobianNetConfig()
    spec = shape_node.spec
    t_start = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    n_all = cfg.n_train + cfg.n_val
    bounds = spec.action_bounds_tensor(dtype=torch.float64)
    actions = torch.as_tensor(rng.uniform(-1.0, 1.0, size=(n_all, spec.n_actions))) * bounds * (1 - cfg.margin)
    jac = central_jacobians(shape_node.inference_engine(), actions, cfg.fd_step, progress=progress)
    t_data = time.perf_counter() - t_start
    a_tr, j_tr, a_val, j_val = actions[: cfg.n_train], jac[: cfg.n_train], actions[cfg.n_train :], jac[cfg.n_train :]
    scale = j_tr.abs().mean(0)
    device = next(shape_node.parameters()).device
    net = JacobianNet(spec, net_cfg, scale=scale, seed=cfg.seed, dtype=torch.float32, device=device)
    x_tr = a_tr.to(device, torch.float32)
    y_tr = (j_tr / scale).to(device, torch.float32)
    val_net = JacobianNet(spec, net_cfg, scale=scale, dtype=torch.float64)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.iterations, pct_start=cfg.warmup)
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed)
    history: dict[str, list] = {"iteration": [], "loss": [], "val_mean": [], "val_median": []}
    best, best_state, running = math.inf, None, 0.0
    bar = tqdm(range(cfg.iterations), desc="JacobianNet", disable=not progress)
    for it in bar:
        idx = torch.randint(0, cfg.n_train, (cfg.batch_size,), generator=gen).to(device)
        pred = net(x_tr[idx]) / net.scale
        loss = (pred - y_tr[idx]).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running += float(loss.detach())
        if (it + 1) % cfg.eval_every == 0 or it + 1 == cfg.iterations:
            val_net.load_state_dict({k: v.detach().cpu().double() for k, v in net.state_dict().items()})
            err = jacobian_errors(val_net, a_val, j_val)
            n_avg = cfg.eval_every if (it + 1) % cfg.eval_every == 0 else (it + 1) % cfg.eval_every
            for k, v in (("iteration", it + 1), ("loss", running / n_avg), ("val_mean", err["mean"])):
                history[k].append(v)
            history["val_median"].append(err["median"])
            log.info(
                "it %d: loss %.3e, held-out relative error mean %.4f median %.4f",
                it + 1,
                running / n_avg,
                err["mean"],
                err["median"],
            )
            bar.set_postfix(loss=f"{running / n_avg:.2e}", val_median=f"{err['median']:.4f}")
            running = 0.0
            if err["mean"] < best:
                best, best_state = err["mean"], {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    out = JacobianNet(spec, net_cfg, scale=scale, dtype=torch.float64)
    out.load_state_dict({k: v.double() for k, v in best_state.items()})
    metrics = {
        **{f"val_{k}": v for k, v in jacobian_errors(out, a_val, j_val).items()},
        "history": history,
        "seconds_data": t_data,
        "seconds_total": time.perf_counter() - t_start,
        "iterations": cfg.iterations,
    }
    if checkpoint is not None:
        meta = getattr(shape_node, "checkpoint_metadata", None) or {}
        save_checkpoint(
            checkpoint,
            _storage(out),
            "jacobian_net",
            model_config=net_cfg.to_dict(),
            spec=spec,
            metrics=metrics,
            train_config=cfg.to_dict(),
            dataset={
                "source": "the Shape-NODE's central-difference tip Jacobians at uniform actions",
                "n_train": cfg.n_train,
                "n_val": cfg.n_val,
            },
            extra={"shape_model_sha256": meta.get("weights_sha256", "")},
        )
    out.checkpoint_metadata = {"metrics": metrics, "model_config": net_cfg.to_dict(), "train_config": cfg.to_dict()}
    return out.eval(), metrics


STORAGE_DTYPE = torch.float16
"""The dtype a checkpoint stores the weights in. Why half precision: ``data/`` is capped at
30 MB and this network's 141k weights take 0.56 MB in float32; rounding them to float16 moved the
held-out relative error of a fit of this architecture by 1e-5 (median 0.01278 -> 0.01279), against
the fit's own 1.3 % (the tests check a short fit's stays within 1e-3).
:func:`~tdcr_lib.pretrained.load_pretrained` widens them to float64."""


def _storage(net: JacobianNet) -> JacobianNet:
    """The copy of ``net`` a checkpoint stores, its weights in :data:`STORAGE_DTYPE`."""
    copy = JacobianNet(net.spec, net.config, scale=net.scale.float(), dtype=torch.float32)
    copy.load_state_dict({k: v.float() for k, v in net.state_dict().items()})
    return copy.to(STORAGE_DTYPE)
