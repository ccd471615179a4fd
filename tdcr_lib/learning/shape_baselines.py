"""The comparison study's baseline shape models (paper §V): networks that map a robot's
actions to its backbone without the Cosserat prior, trained by the same code, on the same
data, split, loss and iteration budget as the Shape-NODE (:func:`~tdcr_lib.learning.shape_training.train_shape_node`).

* :class:`ShapeMLP` -- the *end-to-end* model: one multilayer perceptron from the
  normalised actions ``q / q_max`` to every backbone point at once::

      p(q) = p_rest + R (W_L sigma(... sigma(W_1 q / q_max)))

  with ``p_rest`` the straight rod at rest and ``R`` the robot's reach (so the outputs are
  of order one). It knows nothing of the backbone being a curve.

* :class:`ShapeRNN` -- the *recurrent* model: a GRU that steps along the arc length, one
  sample point per step. Its input at step ``i`` is the normalised actions, the one-hot
  segment of the step and the position ``sigma`` in the segment; its output is the step
  to the next point, scaled by the longest step of the segment::

      h_i = GRU(h_(i-1), [q / q_max, e_j, sigma_i]),   p_(i+1) = p_i + (L_max / (K - 1)) W h_i

  so the backbone is continuous by construction and starts at the base, as in a rod
  model, but with no rod mechanics.

Both return a :class:`~tdcr_lib.rods.shape.Shape` at the datasets' sample layout, like the
Shape-NODE, so every trainer, controller and table takes them unchanged. They predict
positions only: ``tip_rotation`` is the frame whose z axis is the last chord of the
backbone (the mount's x axis projected off it), which is what a camera on the tip can
check; the study never scores it. The plain neural ODE of the ablation is
``ShapeNODEConfig(prior=False)``, not here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from ..rods.prior import sample_arc_lengths, segment_curvatures
from ..rods.shape import Shape
from ..rods.spec import RobotSpec
from .shape_node import NetworkConfig, prepare_actions

__all__ = [
    "ShapeMLP",
    "ShapeMLPConfig",
    "ShapeRNN",
    "ShapeRNNConfig",
    "ARCHITECTURES",
    "shape_model_config",
    "build_shape_model",
]


@dataclass(frozen=True)
class ShapeMLPConfig(NetworkConfig):
    """Architecture of :class:`ShapeMLP` (saved in every checkpoint)."""

    architecture = "mlp"
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths (LeakyReLU): the Shape-NODE's 256@256, which here holds more weights
    (91k against 76k: its output is every point at once)."""
    points_per_segment: int = 11
    """Backbone samples per segment, both ends included (the datasets' layout)."""
    negative_slope: float = 0.01
    """LeakyReLU slope."""

    def __post_init__(self) -> None:
        if self.points_per_segment < 2:
            raise ValueError(f"points_per_segment must be at least 2, got {self.points_per_segment}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"bad architecture: hidden={self.hidden}")

    def to_dict(self) -> dict[str, Any]:
        return {"architecture": self.architecture, **super().to_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        data = dict(data)
        arch = data.pop("architecture", cls.architecture)
        if arch != cls.architecture:
            raise ValueError(f"{cls.__name__} cannot load a {arch!r} config")
        return super().from_dict(data)


@dataclass(frozen=True)
class ShapeRNNConfig(ShapeMLPConfig):
    """Architecture of :class:`ShapeRNN` (saved in every checkpoint)."""

    architecture = "rnn"
    hidden: tuple[int, ...] = (192,)
    """GRU width per layer (one entry per stacked layer). One layer of 192 holds about
    120k weights, more than the Shape-NODE's network (75k)."""


def _chord_frame(points: torch.Tensor, mount: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)``: z along the last chord of ``points (B, N, 3)``, x the mount's x axis
    made orthogonal to it (Gram-Schmidt)."""
    z = points[:, -1] - points[:, -2]
    z = z / z.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    ex = mount[:, 0].expand_as(z)
    x = ex - (ex * z).sum(-1, keepdim=True) * z
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.stack((x, torch.cross(z, x, dim=-1), z), dim=-1)


class _Baseline(nn.Module):
    """What both baselines share: input scaling, the arc-length layout, the output Shape."""

    config_class = ShapeMLPConfig

    def __init__(
        self,
        spec: RobotSpec,
        config=None,
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        seed: int = 0,
        **overrides: Any,
    ) -> None:
        super().__init__()
        if not isinstance(spec, RobotSpec):
            raise TypeError(f"spec must be a RobotSpec, got {type(spec).__name__}")
        config = self.config_class() if config is None else config
        if type(config) is not self.config_class:
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got {type(config).__name__}")
        if overrides:
            config = self.config_class.from_dict({**config.to_dict(), **overrides})
        self.spec, self.config = spec, config
        like = dict(dtype=dtype, device=device)
        self.register_buffer("action_scale", 1.0 / torch.as_tensor(spec.action_bounds, **like), persistent=False)
        self.register_buffer("mount", torch.as_tensor(spec.mount_rotation, **like).reshape(3, 3), persistent=False)
        with torch.random.fork_rng(devices=[]):  # explicit seed, global RNG untouched
            torch.manual_seed(int(seed))
            self._build(spec, config, like)

    @property
    def dtype(self) -> torch.dtype:
        return next(self.parameters()).dtype

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def _layout(self, q: torch.Tensor) -> torch.Tensor:
        length, _ = segment_curvatures(q, self.spec)
        sigma = torch.linspace(0.0, 1.0, self.config.points_per_segment, dtype=q.dtype, device=q.device)
        return sample_arc_lengths(length, sigma)[1]

    def _shape(self, points: torch.Tensor, s: torch.Tensor) -> Shape:
        rot = _chord_frame(points, self.mount.unsqueeze(0))
        return Shape(
            points=points, s=s, tip=points[:, -1], tip_rotation=rot, points_per_segment=self.config.points_per_segment
        )


class ShapeMLP(_Baseline):
    """End-to-end model (module doc): ``model(actions (B, 3n)) -> Shape`` (m)."""

    config_class = ShapeMLPConfig

    def _build(self, spec: RobotSpec, config: ShapeMLPConfig, like: dict) -> None:
        n_points = spec.n_segments * (config.points_per_segment - 1) + 1
        dims = [spec.n_actions, *config.hidden, 3 * (n_points - 1)]
        self.layers = nn.ModuleList(nn.Linear(i, o, **like) for i, o in zip(dims[:-1], dims[1:]))
        self.reach = float(spec.n_segments * (spec.l0 + spec.extension_bound))
        rest_s = torch.linspace(0.0, spec.n_segments * spec.l0, n_points, **like)
        rest = torch.zeros(n_points, 3, **like)
        rest[:, 2] = rest_s  # the straight rod along the base z axis, before the mount
        self.register_buffer(
            "rest", rest @ torch.as_tensor(spec.mount_rotation, **like).reshape(3, 3).T, persistent=False
        )

    def forward(self, actions: torch.Tensor) -> Shape:
        q = prepare_actions(actions, self.spec, self.dtype, self.device)
        x = q * self.action_scale
        for layer in self.layers[:-1]:
            x = nn.functional.leaky_relu(layer(x), self.config.negative_slope)
        out = self.layers[-1](x).view(q.shape[0], -1, 3) * self.reach
        points = torch.cat((self.rest[:1].expand(q.shape[0], 1, 3), self.rest[1:] + out), 1)
        return self._shape(points, self._layout(q))


class ShapeRNN(_Baseline):
    """Recurrent model along the arc length (module doc): ``model(actions (B, 3n)) -> Shape`` (m)."""

    config_class = ShapeRNNConfig

    def _build(self, spec: RobotSpec, config: ShapeRNNConfig, like: dict) -> None:
        n, k = spec.n_segments, config.points_per_segment
        if len(set(config.hidden)) != 1:
            raise ValueError(f"ShapeRNN stacks GRU layers of one width, got hidden={config.hidden}")
        self.gru = nn.GRU(
            spec.n_actions + n + 1, config.hidden[0], num_layers=len(config.hidden), batch_first=True, **like
        )
        self.head = nn.Linear(config.hidden[0], 3, **like)
        # per step: the segment one-hot and sigma of the point the step starts from
        steps = torch.arange(n * (k - 1))
        seg = steps // (k - 1)
        sig = (steps % (k - 1)).to(like["dtype"]) / (k - 1)
        self.register_buffer(
            "step_code", torch.cat((torch.eye(n, **like)[seg], sig.unsqueeze(-1).to(**like)), 1), persistent=False
        )
        self.step_len = float((spec.l0 + spec.extension_bound) / (k - 1))

    def forward(self, actions: torch.Tensor) -> Shape:
        q = prepare_actions(actions, self.spec, self.dtype, self.device)
        bsz, steps = q.shape[0], self.step_code.shape[0]
        x = torch.cat(
            (
                (q * self.action_scale).unsqueeze(1).expand(bsz, steps, -1),
                self.step_code.unsqueeze(0).expand(bsz, steps, -1),
            ),
            2,
        )
        h, _ = self.gru(x)
        delta = self.head(h) * self.step_len  # (B, steps, 3)
        points = torch.cat((q.new_zeros(bsz, 1, 3), torch.cumsum(delta, 1)), 1)
        return self._shape(points, self._layout(q))


ARCHITECTURES = {"node": None, "mlp": (ShapeMLP, ShapeMLPConfig), "rnn": (ShapeRNN, ShapeRNNConfig)}
"""Shape model architectures by name: ``node`` (the Shape-NODE, or with ``prior=False`` the
plain neural ODE), ``mlp`` (end-to-end) and ``rnn`` (recurrent)."""


def shape_model_config(data: dict[str, Any]):
    """The config a checkpoint's ``model_config`` dict describes (no ``architecture``
    entry: the Shape-NODE's, as every checkpoint before the baselines)."""
    from .shape_node import ShapeNODEConfig

    arch = data.get("architecture", "node")
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown shape model architecture {arch!r}; choose one of {', '.join(ARCHITECTURES)}")
    return ShapeNODEConfig.from_dict(data) if arch == "node" else ARCHITECTURES[arch][1].from_dict(data)


def build_shape_model(
    spec: RobotSpec,
    config,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    seed: int = 0,
) -> nn.Module:
    """A fresh shape model for ``config`` (a ShapeNODEConfig, ShapeMLPConfig or ShapeRNNConfig)."""
    from .shape_node import ShapeNODE, ShapeNODEConfig

    if isinstance(config, ShapeNODEConfig):
        return ShapeNODE(spec, config, dtype=dtype, device=device, seed=seed)
    for cls, cfg_cls in (v for v in ARCHITECTURES.values() if v):
        if type(config) is cfg_cls:
            return cls(spec, config, dtype=dtype, device=device, seed=seed)
    raise TypeError(f"not a shape model config: {type(config).__name__}")
