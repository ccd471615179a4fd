"""Central differences in the actions: the one stencil every Jacobian by differences uses.

A model of the rod maps actions ``a (B, 3n)`` to a shape; its tip Jacobian (the feedback laws'
``J``), the gradient of an obstacle potential and the clearances' gradients of the safety layer
are all taken the same way: evaluate at ``a +- h e_i`` for every action ``i`` (and, where the
caller also needs the value there, at ``a`` itself) in one batched call, then

    d f / d a_i  ~  (f(a + h e_i) - f(a - h e_i)) / (2 h),

with error ``O(h^2)``. :func:`central_stencil` lays the points out, :func:`central_difference`
reads the derivatives back from the values at them.
"""

from __future__ import annotations

import torch

__all__ = ["central_stencil", "central_difference"]


def central_stencil(actions: torch.Tensor, step: float, *, centre: bool = False) -> torch.Tensor:
    """The points of the central stencil around each row of ``actions (B, n)``: per row,
    ``a`` itself when ``centre``, then ``a + step e_1 .. a + step e_n``, then ``a - step e_1 ..
    a - step e_n``; returns ``(B * (2n + centre), n)`` in ``actions``' dtype and device."""
    if actions.ndim != 2:
        raise ValueError(f"actions must be (B, n), got shape {tuple(actions.shape)}")
    if not step > 0:
        raise ValueError(f"the stencil step must be positive, got {step!r}")
    n = actions.shape[1]
    a = actions.unsqueeze(1)
    eye = step * torch.eye(n, dtype=actions.dtype, device=actions.device)
    parts = [a + eye, a - eye]
    if centre:
        parts.insert(0, a)
    return torch.cat(parts, 1).reshape(-1, n)


def central_difference(values: torch.Tensor, n: int, step: float, *, centre: bool = False) -> torch.Tensor:
    """``d f / d a`` ``(B, n, ...)`` from ``values (B * (2n + centre), ...)``, a function's values
    at :func:`central_stencil`'s points (same ``n``, ``step`` and ``centre``). The centre's values,
    where laid out, are ``values.reshape(B, 2n + 1, ...)[:, 0]``."""
    k = 2 * n + int(centre)
    if values.shape[0] % k:
        raise ValueError(f"{values.shape[0]} values do not fill stencils of {k} points (n = {n}, centre = {centre})")
    v = values.reshape(values.shape[0] // k, k, *values.shape[1:])
    c = int(centre)
    return (v[:, c : c + n] - v[:, c + n :]) / (2 * step)
