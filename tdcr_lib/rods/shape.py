"""The backbone shape returned by every rod model and learned model."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

__all__ = ["Shape"]


@dataclass
class Shape:
    """A batch of backbone shapes in the world frame.

    Each segment is sampled at ``points_per_segment`` (K) evenly spaced arc lengths of
    its own length, both ends included; consecutive segments share their boundary point,
    so ``N = n_segments * (K - 1) + 1``.
    """

    points: torch.Tensor
    """Backbone points, ``(B, N, 3)`` (m)."""
    s: torch.Tensor
    """Arc length of each point along the undeformed (rest) backbone, ``(B, N)`` (m)."""
    tip: torch.Tensor
    """Tip position, ``(B, 3)`` (m); equals ``points[:, -1]``."""
    tip_rotation: torch.Tensor
    """Tip frame orientation, ``(B, 3, 3)``; its third column is the backbone tangent."""
    points_per_segment: int
    """K, the number of samples per segment (both ends included)."""
    converged: torch.Tensor | None = None
    """``(B,)`` bool: the solver met its tolerance (truth model only)."""
    residual: torch.Tensor | None = None
    """``(B,)`` final boundary-condition residual, N (moments scaled by 100/m; truth only)."""

    def __post_init__(self) -> None:
        b, n, three = self.points.shape
        if three != 3:
            raise ValueError(f"Shape.points must be (B, N, 3), got {tuple(self.points.shape)}")
        for name, want in (("s", (b, n)), ("tip", (b, 3)), ("tip_rotation", (b, 3, 3))):
            got = tuple(getattr(self, name).shape)
            if got != want:
                raise ValueError(f"Shape.{name} must be {want}, got {got}")

    @property
    def batch_size(self) -> int:
        return self.points.shape[0]

    @property
    def n_segments(self) -> int:
        return (self.points.shape[1] - 1) // (self.points_per_segment - 1)

    def segment_points(self, j: int) -> torch.Tensor:
        """Points of segment ``j`` (both ends), ``(B, K, 3)``."""
        k = self.points_per_segment - 1
        return self.points[:, j * k : (j + 1) * k + 1]

    def to(self, *args, **kwargs) -> Shape:
        """Move every tensor, as ``torch.Tensor.to`` (floating tensors change dtype)."""
        changes = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                if v.is_floating_point():
                    changes[f.name] = v.to(*args, **kwargs)
                else:
                    device = kwargs.get("device", next((a for a in args if isinstance(a, (str, torch.device))), None))
                    changes[f.name] = v.to(device) if device is not None else v
        return replace(self, **changes)

    def detach(self) -> Shape:
        return replace(
            self,
            **{
                f.name: getattr(self, f.name).detach()
                for f in fields(self)
                if isinstance(getattr(self, f.name), torch.Tensor)
            },
        )

    def __getitem__(self, index) -> Shape:
        """Select samples of the batch (an int keeps the batch dimension)."""
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return replace(
            self,
            **{
                f.name: getattr(self, f.name)[index]
                for f in fields(self)
                if isinstance(getattr(self, f.name), torch.Tensor)
            },
        )
