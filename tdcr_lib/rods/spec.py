"""The robot specification: geometry, actuation bounds, materials and loading.

Everything is SI (m, rad, N, kg). One :class:`RobotSpec` describes one robot; both rod
models (the kinematic prior and the tendon-mechanics truth) read it, and so does every
learned model later, so a checkpoint or dataset carries its spec and can be checked
against the robot it is used with.

Action convention (the authors' public code, ``../shared/physics-notes.md`` §1): per
segment ``j`` three numbers ``(a0, a1, a2)`` at indices ``3j .. 3j+2``:

* ``a0`` -- extension of the segment's rest length (m), ``l = l0 + a0``;
* ``a1, a2`` -- tendon displacements (m), giving the constant curvature
  ``ux = -a2 / (l d)``, ``uy = a1 / (l d)``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["RobotSpec", "check_actions"]

_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class RobotSpec:
    """A multi-segment tendon-driven continuum robot.

    Defaults are the study's robots (``RobotSpec.paper(n)``); the mechanical defaults
    were calibrated so that the kinematic prior misses the truth's tip by 3-10 mm on
    average for the three-segment robot (see ``notebooks/01_cosserat_models.ipynb``).
    """

    n_segments: int = 3
    """Number of segments, 1-4."""
    l0: float = 0.050
    """Rest length of every segment at zero extension (m)."""
    d: float = 0.0075
    """Radial offset of the tendons from the backbone (m)."""
    ds: float = 0.005
    """Arc-length step of the learned models' ODE solvers (m)."""
    extension_bound: float = 0.030
    """Bound on the extension action ``|a0|`` (m); must stay below ``l0``."""
    tendon_bound: float = 0.015
    """Bound on each tendon displacement action ``|a1|, |a2|`` (m)."""

    backbone_radius: float = 0.0007
    """Radius of the solid round backbone (m)."""
    youngs_modulus: float = 60e9
    """Young's modulus of the backbone (Pa); nitinol."""
    poisson_ratio: float = 0.3
    """Poisson's ratio of the backbone."""
    backbone_density: float = 6450.0
    """Density of the backbone (kg/m^3); nitinol."""
    disk_mass: float = 0.0002
    """Mass of one spacer disk (kg); disks are smeared into the line density."""
    disk_spacing: float = 0.010
    """Distance between spacer disks (m)."""
    body_radius: float = 0.009
    """Radius of the body around the backbone (m): the spacer disks, which carry the tendons
    at ``d`` and so reach past it. An obstacle must clear this, not the backbone line
    (:mod:`tdcr_lib.robots.obstacles`)."""

    tendon_twist: float = math.pi / 6
    """Rotation of each segment's tendon pattern about the backbone relative to the
    previous segment's (rad). Each segment has four tendons at 90 degrees; tendon k of
    segment j sits at angle ``j * tendon_twist + k * pi / 2``."""
    pretension: float = 0.5
    """Tension every tendon carries at zero action (N)."""
    coupling: float = 0.98
    """Inter-segment coupling compensation ``beta`` of the tension mapping: segment j's
    commanded moment is ``EI (u_j - beta u_(j+1))``. ``beta = 1`` cancels the bending
    that distal tendons cause in proximal segments exactly (the prior's assumption);
    ``beta < 1`` leaves some of it, a mismatch the learned model has to learn."""
    mount_rotation: tuple[float, ...] = _IDENTITY
    """Orientation of the base frame in the world, row-major 3x3 (default: base up)."""
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    """Gravitational acceleration in the world frame (m/s^2)."""

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        if isinstance(self.n_segments, bool) or not isinstance(self.n_segments, (int, np.integer)):
            raise ValueError(f"RobotSpec.n_segments must be an integer 1-4, got {self.n_segments!r}")
        if not 1 <= int(self.n_segments) <= 4:
            raise ValueError(f"RobotSpec.n_segments must be 1-4, got {self.n_segments}")
        object.__setattr__(self, "n_segments", int(self.n_segments))
        positive = [
            "l0",
            "d",
            "ds",
            "extension_bound",
            "tendon_bound",
            "backbone_radius",
            "youngs_modulus",
            "backbone_density",
            "disk_spacing",
            "body_radius",
        ]
        non_negative = ["disk_mass", "pretension", "coupling"]
        for name in positive + non_negative + ["poisson_ratio", "tendon_twist"]:
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"RobotSpec.{name} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"RobotSpec.{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"RobotSpec.{name} must be positive, got {getattr(self, name)}")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ValueError(f"RobotSpec.{name} must be non-negative, got {getattr(self, name)}")
        if not -1.0 < self.poisson_ratio < 0.5:
            raise ValueError(f"RobotSpec.poisson_ratio must lie in (-1, 0.5), got {self.poisson_ratio}")
        if self.extension_bound >= self.l0:
            raise ValueError(
                f"RobotSpec.extension_bound ({self.extension_bound}) must be below l0 ({self.l0}) "
                "so that every segment keeps a positive length"
            )
        if self.ds > self.l0 - self.extension_bound:
            raise ValueError(
                f"RobotSpec.ds ({self.ds}) must not exceed the shortest segment "
                f"length l0 - extension_bound ({self.l0 - self.extension_bound})"
            )
        if self.backbone_radius >= self.d:
            raise ValueError(
                f"RobotSpec.backbone_radius ({self.backbone_radius}) must be below the tendon offset d ({self.d})"
            )
        if self.body_radius <= self.d:
            raise ValueError(
                f"RobotSpec.body_radius ({self.body_radius}) must exceed the tendon offset d "
                f"({self.d}): the spacer disks carry the tendons"
            )
        if self.coupling > 1.0:
            raise ValueError(f"RobotSpec.coupling must lie in [0, 1], got {self.coupling}")
        mount = _vector(self, "mount_rotation", 9)
        r = np.asarray(mount).reshape(3, 3)
        if np.abs(r @ r.T - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0:
            raise ValueError(f"RobotSpec.mount_rotation must be a rotation matrix, got {r.tolist()}")
        object.__setattr__(self, "mount_rotation", mount)
        object.__setattr__(self, "gravity", _vector(self, "gravity", 3))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def paper(cls, n_segments: int = 3, **overrides: Any) -> RobotSpec:
        """The study's robot with ``n_segments`` segments (1-4); fields may be overridden."""
        return cls(n_segments=n_segments, **overrides)

    def replace(self, **changes: Any) -> RobotSpec:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dictionary of every field."""
        out = dataclasses.asdict(self)
        out["mount_rotation"] = list(self.mount_rotation)
        out["gravity"] = list(self.gravity)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RobotSpec:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown RobotSpec fields: {unknown}")
        kwargs = dict(data)
        for name in ("mount_rotation", "gravity"):
            if name in kwargs:
                kwargs[name] = tuple(kwargs[name])
        return cls(**kwargs)

    # ------------------------------------------------------------------ derived
    @property
    def n_actions(self) -> int:
        """Length of the action vector, ``3 * n_segments``."""
        return 3 * self.n_segments

    @property
    def tendon_channels(self) -> list[int]:
        """The action indices that are tendon displacements (index ``3 i`` of segment ``i`` is its
        extension, ``3 i + 1`` and ``3 i + 2`` its tendons)."""
        return [j for j in range(self.n_actions) if j % 3 != 0]

    @property
    def tendon_mask(self) -> torch.Tensor:
        """``(3n,)`` bool, True on the :attr:`tendon_channels`."""
        mask = torch.zeros(self.n_actions, dtype=torch.bool)
        mask[self.tendon_channels] = True
        return mask

    @property
    def action_bounds(self) -> np.ndarray:
        """Per-action symmetric bound, shape ``(3n,)`` (m)."""
        per_segment = [self.extension_bound, self.tendon_bound, self.tendon_bound]
        return np.asarray(per_segment * self.n_segments, dtype=np.float64)

    def action_bounds_tensor(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """:attr:`action_bounds` as a tensor, shape ``(3n,)``."""
        return torch.as_tensor(self.action_bounds, dtype=dtype, device=device)

    @property
    def area(self) -> float:
        """Cross-section area of the backbone (m^2)."""
        return math.pi * self.backbone_radius**2

    @property
    def second_moment(self) -> float:
        """Second moment of area I of the backbone (m^4)."""
        return math.pi * self.backbone_radius**4 / 4.0

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)) (Pa)."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def bending_stiffness(self) -> float:
        """EI (N m^2)."""
        return self.youngs_modulus * self.second_moment

    @property
    def line_density(self) -> float:
        """Mass per unit length with the spacer disks smeared in (kg/m)."""
        return self.backbone_density * self.area + self.disk_mass / self.disk_spacing

    @property
    def rest_length(self) -> float:
        """Total length at zero extension (m)."""
        return self.n_segments * self.l0

    def buckling_load(self, length: float | None = None) -> float:
        """Euler buckling load of the upright clamped-free rod, ``pi^2 EI / (4 L^2)`` (N)."""
        length = self.rest_length if length is None else float(length)
        return math.pi**2 * self.bending_stiffness / (4.0 * length**2)

    def tendon_angles(self) -> np.ndarray:
        """Angle of every tendon, shape ``(n, 4)`` (rad)."""
        j = np.arange(self.n_segments)[:, None]
        k = np.arange(4)[None, :]
        return j * self.tendon_twist + k * (math.pi / 2)

    def sample_actions(self, n: int, generator: np.random.Generator) -> np.ndarray:
        """``n`` actions drawn uniformly within the bounds, shape ``(n, 3n_seg)``."""
        bounds = self.action_bounds
        return generator.uniform(-1.0, 1.0, size=(int(n), self.n_actions)) * bounds


def _vector(spec: RobotSpec, name: str, size: int) -> tuple[float, ...]:
    value = getattr(spec, name)
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"RobotSpec.{name} must be {size} numbers, got {value!r}") from None
    if arr.size != size:
        raise ValueError(f"RobotSpec.{name} must have {size} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"RobotSpec.{name} must be finite, got {arr.tolist()}")
    return tuple(float(x) for x in arr)


def check_actions(actions: Any, spec: RobotSpec, *, atol: float = 1e-9) -> None:
    """Raise ``ValueError`` naming the bad value unless ``actions`` is a finite ``(B, 3n)``
    array within the spec's bounds (a tolerance ``atol`` in metres is allowed)."""
    shape = tuple(actions.shape)
    if len(shape) != 2 or shape[1] != spec.n_actions:
        raise ValueError(
            f"actions must have shape (B, {spec.n_actions}) for a {spec.n_segments}-segment robot, got {shape}"
        )
    if shape[0] == 0:
        raise ValueError("actions is an empty batch (B = 0)")
    if isinstance(actions, torch.Tensor):  # fast path: one fused check, details only on failure
        bounds = torch.as_tensor(spec.action_bounds, dtype=actions.dtype, device=actions.device)
        if bool(((actions.detach().abs() - bounds) <= atol).all()):
            return
    a = actions.detach().cpu().numpy() if isinstance(actions, torch.Tensor) else np.asarray(actions)
    finite = np.isfinite(a)
    if not finite.all():
        b, i = map(int, np.argwhere(~finite)[0])
        raise ValueError(f"actions[{b}, {i}] is {a[b, i]} (not finite)")
    excess = np.abs(a) - spec.action_bounds[None, :]
    if (excess > atol).any():
        b, i = map(int, np.unravel_index(np.argmax(excess), excess.shape))
        kind = "extension" if i % 3 == 0 else "tendon displacement"
        raise ValueError(
            f"actions[{b}, {i}] = {a[b, i]:.6g} m is outside the {kind} bound "
            f"+-{spec.action_bounds[i]:.6g} m (segment {i // 3}, component {i % 3})"
        )
