"""The kinematic prior: a Cosserat rod with constant curvature per segment.

Paper eqs. (1)-(3): ``T' = T [xi]``, ``xi = (u, e3)``, ``u = (ux, uy, 0)`` constant on each
segment, inextensible and unshearable. Two paths compute the same shape:

* :func:`prior_closed_form` -- the exact matrix exponential of the constant twist
  (``../shared/physics-notes.md`` §1), a handful of batched tensor operations;
* :func:`prior_ode` -- a torchdiffeq integration of ``T' = T [xi]`` in the paper's style:
  the whole batch is integrated to the batch's largest segment length and each sample's
  state is held (masked) past its own length. The solver grid contains every sample's
  own sample points and segment end, and torchdiffeq's ``perturb`` option evaluates the
  mask from the correct side of each grid point, so no length is rounded to ``ds``.

Both are differentiable in the actions.
"""

from __future__ import annotations

import torch
from torchdiffeq import odeint

from .shape import Shape
from .spec import RobotSpec, check_actions

__all__ = ["prior_shape", "prior_closed_form", "prior_ode", "segment_curvatures"]

_SERIES = 1e-4  # below this theta^2 the trigonometric ratios use their Taylor series


def segment_curvatures(actions: torch.Tensor, spec: RobotSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """Segment lengths ``(B, n)`` (m) and curvatures ``(B, n, 3)`` (1/m) of the actions
    ``(B, 3n)`` (m): ``l = l0 + a0``, ``ux = -a2 / (l d)``, ``uy = a1 / (l d)``, ``uz = 0``."""
    a = actions.reshape(actions.shape[0], spec.n_segments, 3)
    length = spec.l0 + a[..., 0]
    scale = 1.0 / (length * spec.d)
    u = torch.stack((-a[..., 2] * scale, a[..., 1] * scale, torch.zeros_like(length)), dim=-1)
    return length, u


def _ratios(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``sin t / t``, ``(1 - cos t) / t^2``, ``(t - sin t) / t^3`` as functions of ``t^2``
    (even functions, so no square root and a finite gradient at ``t = 0``)."""
    small = theta2 < _SERIES
    x = torch.where(small, torch.ones_like(theta2), theta2)
    t = torch.sqrt(x)
    sin_t, cos_t = torch.sin(t), torch.cos(t)
    f1 = sin_t / t
    f2 = (1.0 - cos_t) / x
    f3 = (t - sin_t) / (x * t)
    y = torch.where(small, theta2, torch.zeros_like(theta2))
    s1 = 1.0 - y / 6.0 * (1.0 - y / 20.0 * (1.0 - y / 42.0))
    s2 = 0.5 - y / 24.0 * (1.0 - y / 30.0 * (1.0 - y / 56.0))
    s3 = 1.0 / 6.0 - y / 120.0 * (1.0 - y / 42.0 * (1.0 - y / 72.0))
    return torch.where(small, s1, f1), torch.where(small, s2, f2), torch.where(small, s3, f3)


def _hat(u: torch.Tensor) -> torch.Tensor:
    """Skew matrix of ``u (..., 3)`` -> ``(..., 3, 3)``."""
    z = torch.zeros_like(u[..., 0])
    return torch.stack((z, -u[..., 2], u[..., 1],
                        u[..., 2], z, -u[..., 0],
                        -u[..., 1], u[..., 0], z), dim=-1).reshape(*u.shape, 3)


def _mount(spec: RobotSpec, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(spec.mount_rotation, dtype=like.dtype, device=like.device).reshape(3, 3)


def _arc_lengths(length: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Local sample arc lengths ``(B, n, K)`` and global rest arc length ``(B, N)``."""
    sigma = torch.linspace(0.0, 1.0, k, dtype=length.dtype, device=length.device)
    local = length[..., None] * sigma  # (B, n, K)
    start = torch.cumsum(length, dim=1) - length  # (B, n)
    glob = (start[..., None] + local)[:, :, 1:].reshape(length.shape[0], -1)
    glob = torch.cat((torch.zeros_like(glob[:, :1]), glob), dim=1)
    return local, glob


def _check(actions: torch.Tensor, spec: RobotSpec, points_per_segment: int) -> None:
    if not isinstance(actions, torch.Tensor):
        raise TypeError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
    if not actions.is_floating_point():
        raise TypeError(f"actions must be floating point, got {actions.dtype}")
    if int(points_per_segment) < 2:
        raise ValueError(f"points_per_segment must be at least 2 (both ends), got {points_per_segment}")
    check_actions(actions, spec)


def prior_closed_form(actions: torch.Tensor, spec: RobotSpec, points_per_segment: int = 11) -> Shape:
    """Exact constant-curvature shape. ``actions (B, 3n)`` (m) -> :class:`Shape`."""
    _check(actions, spec, points_per_segment)
    bsz, n, k = actions.shape[0], spec.n_segments, int(points_per_segment)
    length, u = segment_curvatures(actions, spec)
    local, s = _arc_lengths(length, k)  # (B, n, K)
    ux, uy = u[..., 0:1], u[..., 1:2]  # (B, n, 1)
    kappa2 = ux * ux + uy * uy
    f1, f2, f3 = _ratios(kappa2 * local * local)
    a = f1 * local  # sin(ks)/k
    b = f2 * local * local  # (1 - cos ks)/k^2
    c = f3 * local * local * local * kappa2  # (ks - sin ks)/k
    # p = s e3 + b u^ e3 + c' u^2 e3 with u^ e3 = (uy, -ux, 0), u^2 e3 = (0, 0, -k^2).
    p = torch.stack((b * uy, -b * ux, local - c), dim=-1)  # (B, n, K, 3)
    # R = I + a u^ + b u^2, u^2 = u u^T - k^2 I (uz = 0).
    r = torch.stack((1.0 - b * uy * uy, b * ux * uy, a * uy,
                     b * ux * uy, 1.0 - b * ux * ux, -a * ux,
                     -a * uy, a * ux, 1.0 - b * kappa2.expand_as(b)), dim=-1)
    r = r.reshape(bsz, n, k, 3, 3)
    rot = _mount(spec, actions).expand(bsz, 3, 3)
    pos = torch.zeros(bsz, 3, dtype=actions.dtype, device=actions.device)
    pieces = []
    for j in range(n):  # segments chain: T_world(j+1 start) = T_world(j start) T_j(l_j)
        world = pos[:, None, :] + torch.einsum("bij,bkj->bki", rot, p[:, j])
        pieces.append(world if j == 0 else world[:, 1:])
        pos = world[:, -1]
        rot = rot @ r[:, j, -1]
    points = torch.cat(pieces, dim=1)
    return Shape(points=points, s=s, tip=pos, tip_rotation=rot, points_per_segment=k)


def prior_ode(actions: torch.Tensor, spec: RobotSpec, points_per_segment: int = 11,
              step: float | None = None, method: str = "rk4") -> Shape:
    """Integrate ``T' = T [xi]`` with torchdiffeq, batch-wide and masked.

    ``actions (B, 3n)`` (m) -> :class:`Shape`. ``step`` (m, default ``spec.ds``) bounds
    the solver's step; the grid also holds every sample's own sample points. ``method``
    is any fixed-grid torchdiffeq method (``rk4``, ``midpoint``, ``euler``,
    ``implicit_adams``/``fixed_adams``).
    """
    _check(actions, spec, points_per_segment)
    step = spec.ds if step is None else float(step)
    if not step > 0:
        raise ValueError(f"step must be positive, got {step}")
    bsz, k = actions.shape[0], int(points_per_segment)
    length, u = segment_curvatures(actions, spec)
    local, s = _arc_lengths(length, k)
    hats = _hat(u)  # (B, n, 3, 3)
    state = torch.cat((torch.zeros(bsz, 3, dtype=actions.dtype, device=actions.device),
                       _mount(spec, actions).expand(bsz, 3, 3).reshape(bsz, 9)), dim=1)
    pieces = []
    for j in range(spec.n_segments):  # each segment's end state starts the next
        seg_len, hat = length[:, j], hats[:, j]
        wanted = local[:, j, 1:].reshape(-1)  # every sample's own points, ends included
        top = seg_len.detach().max()
        uniform = torch.arange(0.0, float(top) + step, step, dtype=actions.dtype, device=actions.device)
        grid, _ = torch.sort(torch.cat((uniform[uniform < top], wanted)))
        keep = torch.ones_like(grid, dtype=torch.bool)
        keep[1:] = grid[1:] > grid[:-1]  # drop exact duplicates (solvers need increasing t)
        grid = grid[keep]

        def field(t: torch.Tensor, y: torch.Tensor, seg_len=seg_len, hat=hat) -> torch.Tensor:
            # Masking: samples past their own length are held (derivative zero).
            mask = (t < seg_len).to(y.dtype)[:, None]
            rot = y[:, 3:].reshape(-1, 3, 3)
            return torch.cat((rot[:, :, 2], (rot @ hat).reshape(-1, 9)), dim=1) * mask

        options = {"perturb": True}
        sol = odeint(field, state, grid, method=method, options=options)  # (G, B, 12)
        idx = torch.searchsorted(grid.detach(), local[:, j].detach().contiguous())  # (B, K)
        picked = torch.gather(sol.permute(1, 0, 2), 1, idx[..., None].expand(-1, -1, 12))
        pieces.append(picked[:, :, :3] if j == 0 else picked[:, 1:, :3])
        state = sol[-1]
    points = torch.cat(pieces, dim=1)
    return Shape(points=points, s=s, tip=state[:, :3], tip_rotation=state[:, 3:].reshape(bsz, 3, 3),
                 points_per_segment=k)


def prior_shape(actions: torch.Tensor, spec: RobotSpec, points_per_segment: int = 11,
                method: str = "closed_form", **ode_options) -> Shape:
    """The kinematic prior's shape for ``actions (B, 3n)`` (m).

    ``method="closed_form"`` (default, exact) or ``"ode"`` (torchdiffeq, batch-wide
    masking; ``ode_options`` go to :func:`prior_ode`).
    """
    if method == "closed_form":
        if ode_options:
            raise ValueError(f"options {sorted(ode_options)} only apply to method='ode'")
        return prior_closed_form(actions, spec, points_per_segment)
    if method == "ode":
        return prior_ode(actions, spec, points_per_segment, **ode_options)
    raise ValueError(f"unknown prior method {method!r}; use 'closed_form' or 'ode'")
