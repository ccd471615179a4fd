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

import functools

import torch
from torchdiffeq import odeint

from .shape import Shape
from .spec import RobotSpec, check_actions

__all__ = ["prior_shape", "prior_closed_form", "prior_ode", "segment_curvatures", "sample_arc_lengths"]


def _length_and_bend(actions: torch.Tensor, spec: RobotSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """The action convention, once: segment lengths ``l = l0 + a0`` ``(B, n)`` (m) and
    ``w = (a1, a2) / (l d) = (uy, -ux)`` ``(B, n, 2)`` (1/m), i.e. ``u^ e3``."""
    a = actions.reshape(actions.shape[0], spec.n_segments, 3)
    length = a[..., 0] + spec.l0
    return length, a[..., 1:] / (length * spec.d).unsqueeze(-1)


def segment_curvatures(actions: torch.Tensor, spec: RobotSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """Segment lengths ``(B, n)`` (m) and curvatures ``(B, n, 3)`` (1/m) of the actions
    ``(B, 3n)`` (m): ``l = l0 + a0``, ``ux = -a2 / (l d)``, ``uy = a1 / (l d)``, ``uz = 0``."""
    length, w = _length_and_bend(actions, spec)
    return length, torch.stack((-w[..., 1], w[..., 0], torch.zeros_like(length)), dim=-1)


def _hat(u: torch.Tensor) -> torch.Tensor:
    """Skew matrix of ``u (..., 3)`` -> ``(..., 3, 3)``."""
    z = torch.zeros_like(u[..., 0])
    return torch.stack((z, -u[..., 2], u[..., 1], u[..., 2], z, -u[..., 0], -u[..., 1], u[..., 0], z), dim=-1).reshape(
        *u.shape, 3
    )


def sample_arc_lengths(length: torch.Tensor, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The sampling layout shared by every model: for segment lengths ``(B, n)`` and the
    normalised sample positions ``sigma (K,)`` (0 .. 1), the arc length within each
    segment ``(B, n, K)`` and the rest arc length of each backbone point ``(B, N)``,
    ``N = n (K - 1) + 1`` (segments share their boundary point)."""
    local = length.unsqueeze(-1) * sigma  # (B, n, K)
    start = torch.cumsum(length, dim=1) - length  # (B, n)
    glob = (start.unsqueeze(-1) + local)[:, :, 1:].reshape(length.shape[0], -1)
    return local, torch.cat((torch.zeros_like(glob[:, :1]), glob), dim=1)


@functools.lru_cache(maxsize=64)
def _constants(spec: RobotSpec, k: int, dtype: torch.dtype, device: torch.device):
    """Per-call constants of the closed form, cached (at batch 1 every tensor op counts)."""
    like = dict(dtype=dtype, device=device)
    return (
        torch.linspace(0.0, 1.0, k, **like),
        torch.tensor([1.0 / torch.pi, 0.5 / torch.pi], **like),
        torch.eye(2, **like),
        torch.as_tensor(spec.mount_rotation, **like).reshape(3, 3),
    )


def _check(actions: torch.Tensor, spec: RobotSpec, points_per_segment: int) -> None:
    if not isinstance(actions, torch.Tensor):
        raise TypeError(f"actions must be a torch.Tensor, got {type(actions).__name__}")
    if not actions.is_floating_point():
        raise TypeError(f"actions must be floating point, got {actions.dtype}")
    if int(points_per_segment) < 2:
        raise ValueError(f"points_per_segment must be at least 2 (both ends), got {points_per_segment}")
    check_actions(actions, spec)


def prior_closed_form(actions: torch.Tensor, spec: RobotSpec, points_per_segment: int = 11) -> Shape:
    """Exact constant-curvature shape. ``actions (B, 3n)`` (m) -> :class:`Shape`.

    With ``w = u^ e3 = (uy, -ux, 0)``, ``kappa = |u|``, ``theta = kappa s``:
    ``p(s) = ((1 - cos theta)/kappa^2) w + (sin theta / kappa) e3`` and
    ``R(s) = I + (sin theta/kappa) u^ + ((1 - cos theta)/kappa^2) u^2`` (notes §1), written
    with ``sinc`` so that the straight rod needs no special case and has finite gradients.
    Written for few tensor operations: at batch 1 the cost is dispatch overhead."""
    _check(actions, spec, points_per_segment)
    bsz, n, k = actions.shape[0], spec.n_segments, int(points_per_segment)
    like = dict(dtype=actions.dtype, device=actions.device)
    sigma, halves, eye2, mount = _constants(spec, k, actions.dtype, actions.device)
    length, w = _length_and_bend(actions, spec)  # (B, n), (B, n, 2) = (uy, -ux)
    kappa2 = (w * w).sum(-1)
    local, s = sample_arc_lengths(length, sigma)  # (B, n, K) arc length within each segment
    theta = torch.sqrt(kappa2 + 1e-30).unsqueeze(-1) * local  # tiny floor: finite gradient at 0
    sc = torch.sinc(theta.unsqueeze(-1) * halves) * local.unsqueeze(-1)
    a = sc[..., 0]  # sin(theta)/kappa
    b = 0.5 * sc[..., 1] * sc[..., 1]  # (1 - cos theta)/kappa^2
    p = torch.cat((b.unsqueeze(-1) * w.unsqueeze(-2), a.unsqueeze(-1)), -1)  # (B, n, K, 3)
    ae, be = a[..., -1:], b[..., -1:]  # segment ends, (B, n, 1)
    aw = ae * w
    top = torch.cat((eye2 - be.unsqueeze(-1) * (w.unsqueeze(-1) * w.unsqueeze(-2)), aw.unsqueeze(-1)), -1)
    r_end = torch.cat((top, torch.cat((-aw, 1.0 - be * kappa2.unsqueeze(-1)), -1).unsqueeze(-2)), -2)
    # Chain: T_world(j+1 start) = T_world(j start) T_j(l_j). The 3x3 products are broadcast
    # multiply-and-sum: for tiny matrices several times cheaper than batched matmul.
    rot = mount.expand(bsz, 3, 3)
    pos = torch.zeros(bsz, 3, **like)
    starts_r, starts_p = [], []
    p_end = p[:, :, -1]
    for j in range(n):
        starts_r.append(rot)
        starts_p.append(pos)
        pos = pos + (rot * p_end[:, j].unsqueeze(-2)).sum(-1)
        rot = (rot.unsqueeze(-1) * r_end[:, j].unsqueeze(-3)).sum(-2)
    world = p @ torch.stack(starts_r, 1).transpose(-1, -2) + torch.stack(starts_p, 1).unsqueeze(2)
    points = torch.cat((world[:, 0, :1], world[:, :, 1:].reshape(bsz, n * (k - 1), 3)), 1)
    return Shape(points=points, s=s, tip=pos, tip_rotation=rot, points_per_segment=k)


def prior_ode(
    actions: torch.Tensor, spec: RobotSpec, points_per_segment: int = 11, step: float | None = None, method: str = "rk4"
) -> Shape:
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
    sigma, _, _, mount = _constants(spec, k, actions.dtype, actions.device)
    local, s = sample_arc_lengths(length, sigma)
    hats = _hat(u)  # (B, n, 3, 3)
    state = torch.cat(
        (torch.zeros(bsz, 3, dtype=actions.dtype, device=actions.device), mount.expand(bsz, 3, 3).reshape(bsz, 9)),
        dim=1,
    )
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
    return Shape(
        points=points, s=s, tip=state[:, :3], tip_rotation=state[:, 3:].reshape(bsz, 3, 3), points_per_segment=k
    )


def prior_shape(
    actions: torch.Tensor, spec: RobotSpec, points_per_segment: int = 11, method: str = "closed_form", **ode_options
) -> Shape:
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
