"""The Shape-NODE: an augmented neural ODE along arc length, the Cosserat prior plus a
learned correction (paper §II-B, Table IV).

State, per sample: the top three rows of the frame ``T = [R p; 0 1]`` (12 numbers, stored
row-major as ``[R | p]``) plus ``n_aug`` augmented dimensions ``z`` that the network may
use as memory along the backbone. Vector field, on segment ``j`` of length ``L_j``::

    T' = T [xi],  xi = (u_j + du, e3 + dv)      (prior kinematics + learned strains)
    z' = dz,      (dv, du, dz) = c * tanh(MLP(s, T, z, q))

``u_j`` is the prior's constant curvature, ``q`` the robot's actions; ``dv`` and ``du``
are body-frame corrections to the prior's strain and curvature (so ``R`` stays a rotation
in exact arithmetic) and ``c`` fixed output scales. The last layer starts at zero, so an
untrained model *is* the prior integrated by the chosen solver; training learns only the
mismatch.

Integration variable. The paper integrates every sample of a batch in ``s`` to the
batch's longest segment and holds each sample's state past its own length (masking).
Here each segment is integrated in its normalised arc length ``sigma = s / L_j`` over
``[0, 1]``: the same ODE under the change of variable ``d/dsigma = L_j d/ds``, so no
mask is needed, every sample takes the same number of steps, and every sample point
``sigma = k / (K - 1)`` is a grid point (no interpolation). ``prior.prior_ode`` keeps the
paper's masked scheme; notebook 02 compares the two.

The network sees every action of the robot, not only the segment's own: the mismatch on
a proximal segment depends on the distal segments (their weight and their tendons'
coupling), and the integration runs proximal to distal, so the state cannot carry it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from ..rods.prior import sample_arc_lengths, segment_curvatures
from ..rods.shape import Shape
from ..rods.spec import RobotSpec, check_actions
from . import odesolve

__all__ = ["ShapeNODE", "ShapeNODEConfig", "ShapeNODEEngine", "SOLVERS"]

SOLVERS = ("lie_euler",) + odesolve.METHODS
"""``lie_euler`` (one network evaluation per step, exact on the prior) and the generic
solvers of :mod:`tdcr_lib.learning.odesolve`."""

# hat(w) = (w @ _GENERATORS).view(3, 3): the skew matrix as one matmul
_GENERATORS = torch.tensor(
    [[0, 0, 0, 0, 0, -1, 0, 1, 0], [0, 0, 1, 0, 0, 0, -1, 0, 0], [0, -1, 0, 1, 0, 0, 0, 0, 0]], dtype=torch.float64
)


class NetworkConfig:
    """``to_dict``/``from_dict`` for the frozen config dataclasses of the two networks
    (``hidden`` is a tuple in the config, a list in a checkpoint)."""

    def to_dict(self) -> dict[str, Any]:
        out = {name: getattr(self, name) for name in self.__dataclass_fields__}
        out["hidden"] = list(self.hidden)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown {cls.__name__} fields: {unknown}")
        kwargs = dict(data)
        if "hidden" in kwargs:
            kwargs["hidden"] = tuple(int(h) for h in kwargs["hidden"])
        return cls(**kwargs)


@dataclass(frozen=True)
class ShapeNODEConfig(NetworkConfig):
    """Architecture and solver of a :class:`ShapeNODE` (saved in every checkpoint)."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths (paper: 256@256, LeakyReLU)."""
    n_aug: int = 4
    """Augmented state dimensions beyond the 12 of the frame."""
    prior: bool = True
    """Prior kinematics plus correction (the Shape-NODE); ``False`` gives the plain
    neural ODE of the ablation: the network alone is the vector field."""
    solver: str = "fixed_adams"
    """One of :data:`SOLVERS`: fixed_adams (paper), lie_euler, explicit_adams, rk4, midpoint,
    euler, dopri5."""
    steps_per_segment: int = 10
    """Solver steps per segment; a multiple of ``points_per_segment - 1``."""
    points_per_segment: int = 11
    """Backbone samples per segment, both ends included (the datasets' layout)."""
    corrector_iters: int = 1
    """Adams-Moulton corrections per step (fixed_adams only)."""
    max_order: int = 4
    """Highest Adams order plus one (torchdiffeq's ``max_order``)."""
    strain_scale: float = 0.05
    """Bound of the learned strain correction ``dv`` (dimensionless)."""
    curvature_scale: float = 5.0
    """Bound of the learned curvature correction ``du`` (1/m)."""
    aug_scale: float = 1.0
    """Bound of ``dz/dsigma``."""
    negative_slope: float = 0.01
    """LeakyReLU slope."""
    rtol: float = 1e-7
    atol: float = 1e-9
    """dopri5 tolerances."""

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {', '.join(SOLVERS)}")
        if self.points_per_segment < 2:
            raise ValueError(f"points_per_segment must be at least 2, got {self.points_per_segment}")
        if self.steps_per_segment < 1 or self.steps_per_segment % (self.points_per_segment - 1):
            raise ValueError(
                f"steps_per_segment ({self.steps_per_segment}) must be a positive multiple of "
                f"points_per_segment - 1 ({self.points_per_segment - 1}) so that every "
                f"sample point is a grid point"
            )
        if self.n_aug < 0 or not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"bad architecture: hidden={self.hidden}, n_aug={self.n_aug}")
        for name in ("strain_scale", "curvature_scale", "aug_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


def prepare_actions(actions: torch.Tensor, spec: RobotSpec, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``actions`` checked for a shape model of ``spec`` on ``device`` (a floating-point tensor
    there, of shape ``(B, 3n)``, finite and within bounds) and cast to ``dtype``; every shape
    model's input check."""
    if not isinstance(actions, torch.Tensor):
        raise TypeError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
    if not actions.is_floating_point():
        raise TypeError(f"actions must be floating point, got {actions.dtype}")
    if actions.device != device:
        raise ValueError(f"actions are on {actions.device} but the model is on {device}")
    check_actions(actions, spec)
    return actions.to(dtype)


class ShapeNODE(nn.Module):
    """Shape-NODE for the robot ``spec``: ``model(actions (B, 3n)) -> Shape`` (m).

    ``config`` (or keyword overrides of :class:`ShapeNODEConfig`) sets the architecture
    and the solver; ``dtype``/``device`` place the parameters (float32 trains fastest on
    a CPU; float64 reproduces the prior to 1e-12). Actions are cast to the model's dtype
    and must already be on its device. ``seed`` makes the initial weights."""

    def __init__(
        self,
        spec: RobotSpec,
        config: ShapeNODEConfig | None = None,
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        seed: int = 0,
        **overrides: Any,
    ) -> None:
        super().__init__()
        if not isinstance(spec, RobotSpec):
            raise TypeError(f"spec must be a RobotSpec, got {type(spec).__name__}")
        config = ShapeNODEConfig() if config is None else config
        if overrides:
            config = ShapeNODEConfig.from_dict({**config.to_dict(), **overrides})
        self.spec, self.config = spec, config
        n, a = spec.n_segments, config.n_aug
        self.state_dim = 12 + a
        self.in_static = n + spec.n_actions  # segment one-hot + normalised actions
        lie = config.solver == "lie_euler"
        out_dim = (6 + a) if (config.prior or lie) else self.state_dim
        dims = [self.state_dim + self.in_static + 1, *config.hidden, out_dim]
        with torch.random.fork_rng(devices=[]):  # explicit seed, global RNG untouched
            torch.manual_seed(int(seed))
            self.layers = nn.ModuleList(
                nn.Linear(i, o, dtype=dtype, device=device) for i, o in zip(dims[:-1], dims[1:])
            )
        nn.init.zeros_(self.layers[-1].weight)  # the untrained model is the prior
        nn.init.zeros_(self.layers[-1].bias)
        like = dict(dtype=dtype, device=device)
        reach = n * (spec.l0 + spec.extension_bound)
        # input scaling of the state (folded into the first layer's weight per call)
        col = torch.ones(self.state_dim, **like)
        col[[3, 7, 11]] = 1.0 / reach
        self.register_buffer("state_scale", col, persistent=False)
        self.register_buffer("action_scale", 1.0 / torch.as_tensor(spec.action_bounds, **like), persistent=False)
        seg_reach = spec.l0 + spec.extension_bound
        if config.prior:
            scale = [config.strain_scale] * 3 + [config.curvature_scale] * 3 + [config.aug_scale] * a
        elif lie:  # the whole twist per unit sigma: (v, w) up to the longest segment, 4 rad
            scale = [seg_reach] * 3 + [4.0] * 3 + [config.aug_scale] * a
        else:  # d[R|p]/dsigma directly: rotation rates up to 4 rad, lengths up to the longest segment
            scale = ([4.0] * 3 + [seg_reach]) * 3 + [config.aug_scale] * a
        self.register_buffer("out_scale", torch.tensor(scale, **like), persistent=False)
        self.register_buffer("generators", _GENERATORS.to(**like), persistent=False)
        self.register_buffer("eye3", torch.eye(3, **like), persistent=False)
        self.register_buffer("e3", torch.tensor([0.0, 0.0, 1.0], **like), persistent=False)
        order = [0, 1, 2, 4, 5, 6, 8, 9, 10, 3, 7, 11] + list(range(12, self.state_dim))
        self.register_buffer("_lie_order", torch.tensor(order), persistent=False)
        self.register_buffer("mount", torch.as_tensor(spec.mount_rotation, **like).reshape(3, 3), persistent=False)

    # ------------------------------------------------------------------ helpers
    @property
    def dtype(self) -> torch.dtype:
        return self.layers[0].weight.dtype

    @property
    def device(self) -> torch.device:
        return self.layers[0].weight.device

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"segments={self.spec.n_segments}, prior={c.prior}, n_aug={c.n_aug}, solver={c.solver}, "
            f"steps_per_segment={c.steps_per_segment}"
        )

    def _prepare(self, actions: torch.Tensor) -> torch.Tensor:
        return prepare_actions(actions, self.spec, self.dtype, self.device)

    # ------------------------------------------------------------------ forward
    def forward(self, actions: torch.Tensor) -> Shape:
        """Backbone shape of ``actions (B, 3n)`` (m): a :class:`Shape` with
        ``points (B, n (K - 1) + 1, 3)`` at the dataset's sample layout."""
        q = self._prepare(actions)
        cfg, spec = self.config, self.spec
        bsz, n, k = q.shape[0], spec.n_segments, cfg.points_per_segment
        length, u = segment_curvatures(q, spec)  # (B, n), (B, n, 3)
        first = self.layers[0]
        w_state = first.weight[:, : self.state_dim] * self.state_scale  # (H, D)
        w_static = first.weight[:, self.state_dim : self.state_dim + self.in_static]
        w_sigma = first.weight[:, -1]
        w_state_t = w_state.t()
        qn = q * self.action_scale
        eye_n = torch.eye(n, dtype=q.dtype, device=q.device)
        gens = self.generators
        e3 = self.e3.expand(bsz, 3)
        stride = cfg.steps_per_segment // (k - 1)
        # the lie path carries R (B, 3, 3), p (B, 3), z (B, a) apart and feeds the network
        # cat(R, p, z): the first layer's rows are permuted to the [R | p] row-major layout
        w_lie = w_state_t.index_select(0, self._lie_order)
        rot = self.mount.expand(bsz, 3, 3)
        pos = q.new_zeros(bsz, 3)
        z = q.new_zeros(bsz, cfg.n_aug)
        pieces = []
        for j in range(n):
            static = torch.cat((eye_n[j].expand(bsz, n), qn), 1)
            c_j = torch.addmm(first.bias, static, w_static.t())  # (B, H), constant on the segment
            seg_len = length[:, j : j + 1]
            if cfg.solver == "lie_euler":
                rot, pos, z, positions = self._lie_euler(rot, pos, z, c_j, w_sigma, w_lie, u[:, j], seg_len)
            else:
                base = torch.cat((e3, u[:, j]), 1) if cfg.prior else None

                def field(t: float, y: torch.Tensor, c_j=c_j, seg_len=seg_len, base=base) -> torch.Tensor:
                    o = self._network(t, y, c_j, w_sigma, w_state_t)
                    if base is None:  # plain neural ODE: the network is the whole field
                        return o
                    vw = base + o[:, :6]  # (e3 + dv, u + du)
                    hat = (vw[:, 3:] @ gens).view(-1, 3, 3)
                    xi = torch.cat((hat, vw[:, :3].unsqueeze(-1)), 2)  # (B, 3, 4) = [hat(w) | v]
                    d_top = torch.bmm(y[:, :12].view(-1, 3, 4)[:, :, :3], xi).reshape(-1, 12)
                    return torch.cat((d_top, o[:, 6:]), 1) * seg_len

                y0 = torch.cat((torch.cat((rot, pos.unsqueeze(-1)), 2).reshape(bsz, 12), z), 1)
                states = odesolve.integrate(
                    field,
                    y0,
                    cfg.steps_per_segment,
                    cfg.solver,
                    corrector_iters=cfg.corrector_iters,
                    max_order=cfg.max_order,
                    rtol=cfg.rtol,
                    atol=cfg.atol,
                )
                positions = [st[:, [3, 7, 11]] for st in states]
                top = states[-1][:, :12].view(bsz, 3, 4)
                rot, pos, z = top[:, :, :3], top[:, :, 3], states[-1][:, 12:]
            pieces.append(torch.stack(positions[(0 if j == 0 else stride) :: stride], 1))  # (B, K or K-1, 3)
        sigma = torch.linspace(0.0, 1.0, k, dtype=q.dtype, device=q.device)
        _, s = sample_arc_lengths(length, sigma)
        return Shape(points=torch.cat(pieces, 1), s=s, tip=pos, tip_rotation=rot, points_per_segment=k)

    def _network(
        self, t: float, y: torch.Tensor, c_j: torch.Tensor, w_sigma: torch.Tensor, w_state_t: torch.Tensor
    ) -> torch.Tensor:
        """``c * tanh(MLP(sigma, y, static))`` with the first layer split: ``c_j`` holds
        the segment-constant part (segment one-hot, actions, bias)."""
        slope = self.config.negative_slope
        h = torch.addmm(torch.add(c_j, w_sigma, alpha=2.0 * t - 1.0), y, w_state_t)
        h = nn.functional.leaky_relu(h, slope)
        for layer in self.layers[1:-1]:
            h = nn.functional.leaky_relu(layer(h), slope)
        return torch.tanh(self.layers[-1](h)) * self.out_scale

    def _lie_euler(
        self,
        rot: torch.Tensor,
        pos: torch.Tensor,
        z: torch.Tensor,
        c_j: torch.Tensor,
        w_sigma: torch.Tensor,
        w_in: torch.Tensor,
        u_j: torch.Tensor,
        seg_len: torch.Tensor,
    ):
        """One segment by a Lie-group splitting step: one network evaluation per step, the
        prior's exact SE(3) step, then the learned correction's::

            T_{i+1} = T_i E_j C_i,  E_j = exp(hL [(u_j, e3)]),  C_i = I + X_i + X_i^2 / 2,
            X_i = hL [(du_i, dv_i)],  z_{i+1} = z_i + hL dz_i

        ``E_j`` is the closed form, the same on every step of the segment, so with the
        correction zero this is the prior to rounding. The correction enters to first
        order in ``h`` (Lie-Trotter) and its exponential to second order (|X| <= 0.04 at
        the output bounds, so ``C`` is a rotation to ~1e-5); the model is trained
        through this same map. The plain model (``prior=False``) has ``E = I`` and takes its
        whole twist per unit ``sigma`` from the network.

        ``rot (B, 3, 3)``, ``pos (B, 3)``, ``z (B, a)`` -> the segment-end values and the
        positions at every grid point (list of ``(B, 3)``)."""
        n_steps, cfg = self.config.steps_per_segment, self.config
        h = 1.0 / n_steps
        bsz = rot.shape[0]
        if cfg.prior:
            step = seg_len * h  # (B, 1) arc length per step
            e = _se3_exp(u_j * step, self.e3.expand(bsz, 3) * step, self.generators)  # (B, 3, 4)
            e_rot, e_pos = e[:, :, :3], e[:, :, 3:]
        else:
            step, e_rot = seg_len.new_full((1, 1), h), None
        # Written for few tensor operations per step, with no slicing in the loop (each op
        # costs ~4 us at small batch, and a slice's backward fills a zero tensor): the
        # sigma term of the first layer and the output scale times the step are folded in
        # once per segment.
        sig = torch.arange(n_steps, dtype=rot.dtype, device=rot.device) * (2.0 * h) - 1.0
        firsts = (c_j.unsqueeze(0) + sig[:, None, None] * w_sigma).unbind(0)  # steps x (B, H)
        scale = self.out_scale * step  # (B, out) or (1, out)
        slope, hidden, last = cfg.negative_slope, self.layers[1:-1], self.layers[-1]
        gens, eye, a = self.generators, self.eye3, cfg.n_aug
        pos = pos.unsqueeze(-1)  # (B, 3, 1) in the loop: bmm, not broadcasting, is fast here
        positions = [pos]
        for i in range(n_steps):
            x = torch.cat((rot.reshape(bsz, 9), pos.view(bsz, 3), z), 1)
            act = nn.functional.leaky_relu_(torch.addmm(firsts[i], x, w_in), slope)
            for layer in hidden:
                act = nn.functional.leaky_relu_(layer(act), slope)
            o = torch.tanh(last(act)) * scale  # (dv, du, dz) hL
            dv, du, dz = o.split((3, 3, a), 1)
            w = (du @ gens).view(bsz, 3, 3)  # hat(du) hL
            c_rot = torch.add(w, torch.bmm(w, w), alpha=0.5) + eye
            c_pos = torch.baddbmm(dv.unsqueeze(-1), w, dv.unsqueeze(-1), alpha=0.5)  # (B, 3, 1)
            if e_rot is not None:  # E C
                c_pos = torch.baddbmm(e_pos, e_rot, c_pos)
                c_rot = torch.bmm(e_rot, c_rot)
            pos = torch.baddbmm(pos, rot, c_pos)
            rot = torch.bmm(rot, c_rot)
            z = z + dz
            positions.append(pos)
        return rot, pos.squeeze(-1), z, [p.squeeze(-1) for p in positions]

    def evaluations_per_forward(self) -> int | None:
        """Network evaluations in one forward pass (``None`` for dopri5)."""
        if self.config.solver == "lie_euler":
            return self.config.steps_per_segment * self.spec.n_segments
        per = odesolve.evaluations_per_run(
            self.config.solver, self.config.steps_per_segment, self.config.corrector_iters
        )
        return None if per is None else per * self.spec.n_segments

    def inference_engine(self) -> ShapeNODEEngine:
        """A compiled (numba, float64, CPU) forward pass of the current weights, for
        small batches without gradients, e.g. the control loop: ``engine(actions) ->
        Shape`` (float64). Only the ``lie_euler`` solver. The weights are copied: later
        changes to the model do not reach the engine."""
        return ShapeNODEEngine(self)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def _se3_exp(w: torch.Tensor, v: torch.Tensor, generators: torch.Tensor) -> torch.Tensor:
    """``exp([xi])`` of twists ``(w, v)`` ``(B, 3)`` each (already times the step) as the
    top rows ``[R | p]`` ``(B, 3, 4)``: ``R = I + a W + b W^2``, ``p = (I + b W + c W^2) v``
    with ``W = hat(w)``, ``theta = |w|``, ``a = sin(theta)/theta``, ``b = (1 - cos theta)/theta^2``,
    ``c = (theta - sin theta)/theta^3`` (a series below 1e-2 rad; finite gradients at 0)."""
    th2 = (w * w).sum(-1, keepdim=True)
    th = torch.sqrt(th2 + 1e-30)
    a = torch.sinc(th / torch.pi)
    b = 0.5 * torch.sinc(th / (2 * torch.pi)) ** 2
    small = th < 1e-2
    th_safe = torch.where(small, torch.ones_like(th), th)
    c = torch.where(small, 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0, (th_safe - torch.sin(th_safe)) / th_safe**3)
    hat = (w @ generators).view(-1, 3, 3)
    hat2 = torch.bmm(hat, hat)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    rot = eye + a.unsqueeze(-1) * hat + b.unsqueeze(-1) * hat2
    vmat = eye + b.unsqueeze(-1) * hat + c.unsqueeze(-1) * hat2
    p = torch.bmm(vmat, v.unsqueeze(-1))
    return torch.cat((rot, p), 2)


class ShapeNODEEngine:
    """Compiled inference of a :class:`ShapeNODE` (see :meth:`ShapeNODE.inference_engine`)."""

    def __init__(self, model: ShapeNODE) -> None:
        from . import _node_kernel

        cfg = model.config
        if cfg.solver != "lie_euler":
            raise ValueError(f"the inference engine implements the lie_euler solver, the model uses {cfg.solver!r}")
        self.spec, self.config = model.spec, cfg
        f64 = lambda t: np.ascontiguousarray(t.detach().cpu().double().numpy())  # noqa: E731
        first = model.layers[0]
        d = model.state_dim
        w_state_t = (first.weight[:, :d] * model.state_scale).t()
        self._w = dict(
            w_in=f64(w_state_t.index_select(0, model._lie_order)),
            w_static=f64(first.weight[:, d : d + model.in_static].t()),
            w_sigma=f64(first.weight[:, -1]),
            b0=f64(first.bias),
            hidden_w=_node_kernel.as_typed_list([f64(l.weight.t()) for l in model.layers[1:-1]]),
            hidden_b=_node_kernel.as_typed_list([f64(l.bias) for l in model.layers[1:-1]]),
            w_last=f64(model.layers[-1].weight.t()),
            b_last=f64(model.layers[-1].bias),
            out_scale=f64(model.out_scale),
        )
        self._mount = np.ascontiguousarray(np.asarray(model.spec.mount_rotation, dtype=np.float64).reshape(3, 3))
        self._scale = np.ascontiguousarray(1.0 / np.asarray(model.spec.action_bounds, dtype=np.float64))
        self._kernel = _node_kernel.forward

    def __call__(self, actions: torch.Tensor) -> Shape:
        """``actions (B, 3n)`` (m; tensor or array) -> :class:`Shape` (float64, CPU)."""
        a = torch.as_tensor(actions).detach().to("cpu", torch.float64)
        check_actions(a, self.spec)
        length, u = segment_curvatures(a, self.spec)
        points, tip, rot = self._forward(a.numpy(), length.numpy(), u.numpy())
        k = self.config.points_per_segment
        _, s = sample_arc_lengths(length, torch.linspace(0.0, 1.0, k, dtype=torch.float64))
        return Shape(
            points=torch.from_numpy(points),
            s=s,
            tip=torch.from_numpy(tip),
            tip_rotation=torch.from_numpy(rot),
            points_per_segment=k,
        )

    def arrays(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The forward pass on a float64 array ``actions (B, 3n)`` that the caller has already
        checked (:func:`~tdcr_lib.rods.spec.check_actions`): ``points (B, N, 3)``, ``tip (B, 3)``
        and ``tip_rotation (B, 3, 3)`` as arrays, without building a :class:`Shape` (the
        compiled policy's path, where each tensor operation counts)."""
        a = np.ascontiguousarray(actions, dtype=np.float64)
        length, u = segment_curvatures(torch.from_numpy(a), self.spec)  # shares a's memory
        return self._forward(a, length.numpy(), u.numpy())

    def _forward(self, a: np.ndarray, length: np.ndarray, u: np.ndarray):
        cfg = self.config
        k = cfg.points_per_segment
        return self._kernel(
            np.ascontiguousarray(length),
            np.ascontiguousarray(u),
            a * self._scale,
            self._mount,
            prior=cfg.prior,
            n_steps=cfg.steps_per_segment,
            stride=cfg.steps_per_segment // (k - 1),
            slope=cfg.negative_slope,
            **self._w,
        )
