"""Static obstacles in the robot's world, and the clearance of its body from them.

Two kinds, both in the base frame (m):

* :class:`Sphere` ``(center, radius)``;
* :class:`Cylinder` ``(center_xy, radius, z_min, z_max)``: a vertical post with flat caps
  (a table leg, a tube holder), by default standing on the base plane.

The robot's body is its backbone thickened by ``RobotSpec.body_radius`` (the spacer
disks). The *clearance* of a backbone point ``p`` is the distance from the body's surface
to the obstacle's surface::

    clearance(p) = sdf(p) - body_radius

with ``sdf`` the obstacle's exact signed distance (negative inside): for a sphere
``|p - c| - r``; for the capped cylinder ``|max((d_r, d_z), 0)| + min(max(d_r, d_z), 0)``
with ``d_r = |p_xy - c_xy| - r`` and ``d_z = max(z_min - z, z - z_max)``. A clearance
below zero is a collision.

For batched, differentiable use (the training loss, the policy's inputs, the null-space
controller) obstacles are packed into a tensor ``(B, K, 6)`` of rows
``(x, y, z_lo, z_hi, radius, kind)`` (:func:`pack`): ``kind = 0`` a sphere (``z_lo = z_hi
= z``), ``1`` a capped cylinder. :func:`signed_distance` and :func:`nearest` work on it,
batch-first, with no loop over the batch.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "Sphere",
    "Cylinder",
    "Obstacle",
    "from_dict",
    "pack",
    "signed_distance",
    "nearest",
    "clearance",
    "check_obstacles",
    "ROW",
]

ROW = ("x", "y", "z_lo", "z_hi", "radius", "kind")
"""The columns of a packed obstacle row."""


def _finite_vector(value, n: int, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {n} numbers (m), got {value!r}") from None
    if arr.size != n:
        raise ValueError(f"{name} must be {n} numbers (m), got {arr.size}: {arr.tolist()}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


def _positive(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number (m), got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be positive and finite (m), got {value}")
    return v


def _moved_xy(xy, turn: float, shift) -> np.ndarray:
    """``xy`` turned by ``turn`` rad about the robot's axis (z), then shifted by ``shift[:2]``."""
    xy = np.asarray(xy, dtype=float)
    if turn:
        xy = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]]) @ xy
    return xy + np.asarray(shift, dtype=float)[:2]


@dataclass(frozen=True)
class Sphere:
    """A sphere of ``radius`` (m) at ``center`` (m, base frame)."""

    center: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _finite_vector(self.center, 3, "Sphere.center"))
        object.__setattr__(self, "radius", _positive(self.radius, "Sphere.radius"))

    def row(self) -> tuple[float, ...]:
        x, y, z = self.center
        return (x, y, z, z, self.radius, 0.0)

    def moved(self, shift=(0.0, 0.0, 0.0), *, turn: float = 0.0) -> Sphere:
        """This sphere turned by ``turn`` rad about the robot's axis (z), then shifted by ``shift`` (m)."""
        x, y = _moved_xy(self.center[:2], turn, shift)
        return Sphere((x, y, self.center[2] + float(shift[2])), self.radius)

    def distance(self, points) -> np.ndarray:
        """Signed distance (m) of ``points (..., 3)`` to the surface."""
        return _sdf_np(points, self.row())

    def to_dict(self) -> dict:
        return {"kind": "sphere", "center": list(self.center), "radius": self.radius}


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder with flat caps: axis through ``center_xy`` (m), ``radius`` (m),
    from ``z_min`` to ``z_max`` (m; default from the base plane up)."""

    center_xy: tuple[float, float]
    radius: float
    z_max: float
    z_min: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_xy", _finite_vector(self.center_xy, 2, "Cylinder.center_xy"))
        object.__setattr__(self, "radius", _positive(self.radius, "Cylinder.radius"))
        lo, hi = _finite_vector((self.z_min, self.z_max), 2, "Cylinder (z_min, z_max)")
        if not hi > lo:
            raise ValueError(f"Cylinder.z_max ({hi}) must be above z_min ({lo})")
        object.__setattr__(self, "z_min", lo)
        object.__setattr__(self, "z_max", hi)

    @property
    def center(self) -> tuple[float, float, float]:
        """The centre of the cylinder (m)."""
        return (*self.center_xy, 0.5 * (self.z_min + self.z_max))

    def row(self) -> tuple[float, ...]:
        x, y = self.center_xy
        return (x, y, self.z_min, self.z_max, self.radius, 1.0)

    def moved(self, shift=(0.0, 0.0, 0.0), *, turn: float = 0.0) -> Cylinder:
        """This post turned by ``turn`` rad about the robot's axis (z), then shifted by ``shift``
        (m): it stands on its base, so its top moves by ``shift[2]`` and its foot stays."""
        x, y = _moved_xy(self.center_xy, turn, shift)
        return Cylinder((x, y), self.radius, z_max=self.z_max + float(shift[2]), z_min=self.z_min)

    def distance(self, points) -> np.ndarray:
        return _sdf_np(points, self.row())

    def to_dict(self) -> dict:
        return {
            "kind": "cylinder",
            "center_xy": list(self.center_xy),
            "radius": self.radius,
            "z_min": self.z_min,
            "z_max": self.z_max,
        }


Obstacle = Sphere | Cylinder


def from_dict(data: dict) -> Sphere | Cylinder:
    """The inverse of ``to_dict``: ``{"kind": "sphere", "center", "radius"}`` or
    ``{"kind": "cylinder", "center_xy", "radius", "z_max"[, "z_min"]}``."""
    if not isinstance(data, dict):
        raise TypeError(f"an obstacle must be a dict with a 'kind', got {data!r}")
    d = dict(data)
    kind = d.pop("kind", None)
    cls = {"sphere": Sphere, "cylinder": Cylinder}.get(kind)
    if cls is None:
        raise ValueError(f"obstacle kind must be 'sphere' or 'cylinder', got {kind!r}")
    try:
        return cls(**d)
    except TypeError as exc:
        raise ValueError(f"bad {kind} obstacle {data!r}: {exc}") from None


def check_obstacles(obstacles: Iterable | None) -> tuple:
    """``obstacles`` as a tuple of :class:`Sphere` / :class:`Cylinder`; anything else is a
    ``TypeError`` naming it."""
    out = tuple(obstacles or ())
    for i, o in enumerate(out):
        if not isinstance(o, (Sphere, Cylinder)):
            raise TypeError(f"obstacles[{i}] must be a Sphere or a Cylinder, got {type(o).__name__}: {o!r}")
    return out


def pack(
    obstacles: Sequence, batch: int = 1, *, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
) -> torch.Tensor:
    """The obstacles (the same for every robot of the batch) as a ``(batch, K, 6)`` tensor of
    :data:`ROW` rows; ``K = 0`` for none."""
    rows = [o.row() for o in check_obstacles(obstacles)]
    t = torch.tensor(rows, dtype=dtype, device=device).reshape(len(rows), 6)
    return t.unsqueeze(0).expand(int(batch), -1, -1)


def _parts(points: torch.Tensor, obs: torch.Tensor):
    """Per point and obstacle: the vector from the obstacle's axis point nearest to the point
    (radial part, axial part) and the sdf. ``points (B, N, 3)``, ``obs (B, K, 6)``."""
    p = points.unsqueeze(2)  # (B, N, 1, 3)
    o = obs.unsqueeze(1)  # (B, 1, K, 6)
    lo, hi, r, kind = o[..., 2], o[..., 3], o[..., 4], o[..., 5]
    dxy = p[..., :2] - o[..., :2]  # (B, N, K, 2)
    z = p[..., 2].expand(-1, -1, obs.shape[1])  # (B, N, K)
    rad = torch.sqrt((dxy**2).sum(-1) + 1e-18)
    # sphere (kind 0; a vertical capsule in general): distance to the axis segment minus r
    zc = torch.minimum(torch.maximum(z, lo), hi)
    dz_seg = z - zc
    d_sphere = torch.sqrt(rad**2 + dz_seg**2 + 1e-18) - r
    # capped cylinder (kind 1)
    d_r = rad - r
    d_z = torch.maximum(lo - z, z - hi)
    outside = torch.sqrt(d_r.clamp_min(0) ** 2 + d_z.clamp_min(0) ** 2 + 1e-18)
    inside = torch.minimum(torch.maximum(d_r, d_z), torch.zeros_like(d_r))
    d_cyl = torch.where((d_r > 0) | (d_z > 0), outside, inside)
    sdf = torch.where(kind > 0.5, d_cyl, d_sphere)
    return dxy, rad, z, dz_seg, d_r, d_z, kind, sdf


def signed_distance(points: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
    """Signed distance (m) of every backbone point to every obstacle's surface:
    ``points (B, N, 3)``, ``obs (B, K, 6)`` -> ``(B, N, K)``. Differentiable in ``points``."""
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    if obs.ndim != 3 or obs.shape[-1] != 6 or obs.shape[0] != points.shape[0]:
        raise ValueError(f"obstacles must be packed (B={points.shape[0]}, K, 6), got {tuple(obs.shape)}")
    return _parts(points, obs.to(points.dtype))[-1]


def nearest(points: torch.Tensor, obs: torch.Tensor, *, far: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """For every backbone point, the signed distance to the nearest obstacle ``(B, N)`` (m)
    and the unit direction ``(B, N, 3)`` in which that distance grows (the outward normal of
    the nearest surface point). With no obstacle (``K = 0``) the distance is ``far`` and the
    direction zero."""
    b, n, _ = points.shape
    if obs.shape[1] == 0:
        return points.new_full((b, n), far), points.new_zeros(b, n, 3)
    dxy, rad, z, dz_seg, d_r, d_z, kind, sdf = _parts(points, obs.to(points.dtype))
    on_axis = (rad < 1e-8).unsqueeze(-1)  # any horizontal direction leaves the axis: take x
    unit_xy = torch.where(
        on_axis, torch.tensor([1.0, 0.0], dtype=points.dtype, device=points.device), dxy / rad.unsqueeze(-1)
    )
    # sphere: along (dxy, dz_seg)
    v_s = torch.cat((dxy, dz_seg.unsqueeze(-1)), -1)
    v_s = v_s / v_s.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    # cylinder: outside, the clamped (d_r, d_z) combination; inside, the nearer face
    zsign = torch.where(z > 0.5 * (obs[..., 2] + obs[..., 3]).unsqueeze(1), 1.0, -1.0).to(points.dtype)
    qr, qz = d_r.clamp_min(0), d_z.clamp_min(0)
    out_v = torch.cat((qr.unsqueeze(-1) * unit_xy, (qz * zsign).unsqueeze(-1)), -1)
    in_v = torch.where(
        (d_r >= d_z).unsqueeze(-1),
        torch.cat((unit_xy, torch.zeros_like(z).unsqueeze(-1)), -1),
        torch.cat((torch.zeros_like(dxy), zsign.unsqueeze(-1)), -1),
    )
    v_c = torch.where(((d_r > 0) | (d_z > 0)).unsqueeze(-1), out_v, in_v)
    v_c = v_c / v_c.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    v = torch.where((kind > 0.5).unsqueeze(-1), v_c, v_s)
    d, k = sdf.min(-1)
    return d, torch.gather(v, 2, k[..., None, None].expand(b, n, 1, 3)).squeeze(2)


def clearance(points, obstacles: Sequence, body_radius: float) -> np.ndarray:
    """Clearance (m) of the body around ``points (..., N, 3)`` from the nearest of
    ``obstacles``: ``(..., N)``; ``+inf`` where there are none."""
    pts = np.asarray(points, dtype=np.float64)
    obstacles = check_obstacles(obstacles)
    if not obstacles:
        return np.full(pts.shape[:-1], np.inf)
    return np.min([o.distance(pts) for o in obstacles], axis=0) - float(body_radius)


def _sdf_np(points, row) -> np.ndarray:
    pts = torch.as_tensor(np.asarray(points, dtype=np.float64))
    flat = pts.reshape(1, -1, 3)
    sdf = _parts(flat, torch.tensor(row, dtype=torch.float64).reshape(1, 1, 6))[-1]
    return sdf.reshape(pts.shape[:-1]).numpy()
