"""Lean fixed-grid ODE solvers for batched states, and dopri5 through torchdiffeq.

The Shape-NODE integrates a short ODE (10 steps per segment) thousands of times per
second, so per-step overhead matters as much as the vector field. These solvers run a
uniform grid on ``[t0, t1]`` for a batch-first state ``y (B, D)`` and return the state at
every grid point. They follow torchdiffeq's definitions exactly, so a result can be
checked against ``torchdiffeq.odeint`` (``tests/test_odesolve.py`` does):

* ``euler``, ``midpoint``;
* ``rk4`` -- the 3/8-rule Runge-Kutta that torchdiffeq's ``rk4`` uses;
* ``explicit_adams`` -- Adams-Bashforth, started with two ``rk4`` steps, order rising
  with the history up to ``max_order - 1`` (one field evaluation per step);
* ``fixed_adams`` -- Adams-Bashforth predictor plus ``corrector_iters`` Adams-Moulton
  corrections (the paper's solver; torchdiffeq's ``implicit_adams``/``fixed_adams``
  iterates the corrector up to 4 times to a tolerance, here the count is fixed so the
  cost is known: 1 + ``corrector_iters`` evaluations per step);
* ``dopri5`` -- adaptive, delegated to ``torchdiffeq.odeint`` (output at the grid).

The field is called as ``field(t, y)`` with ``t`` a Python float.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from fractions import Fraction

import torch

__all__ = ["FIXED_METHODS", "METHODS", "integrate", "adams_coefficients", "evaluations_per_run"]

Field = Callable[[float, torch.Tensor], torch.Tensor]
FIXED_METHODS = ("euler", "midpoint", "rk4", "explicit_adams", "fixed_adams")
METHODS = FIXED_METHODS + ("dopri5",)


def _poly_mul(a: list[Fraction], b: list[Fraction]) -> list[Fraction]:
    out = [Fraction(0)] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out


def _lagrange_integrals(nodes: list[int]) -> list[float]:
    """``int_0^1 L_i(u) du`` for the Lagrange basis on integer ``nodes`` (exact rationals)."""
    weights = []
    for i, xi in enumerate(nodes):
        poly, denom = [Fraction(1)], Fraction(1)
        for j, xj in enumerate(nodes):
            if j != i:
                poly = _poly_mul(poly, [Fraction(-xj), Fraction(1)])
                denom *= xi - xj
        weights.append(float(sum(c / (k + 1) for k, c in enumerate(poly)) / denom))
    return weights


@functools.cache
def adams_coefficients(order: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Adams-Bashforth weights for ``order`` history values (newest first, nodes
    ``0, -1, ..``) and Adams-Moulton weights for ``order + 1`` values (``f(t1)`` first,
    then the history), in units of the step."""
    if order < 1:
        raise ValueError(f"Adams order must be at least 1, got {order}")
    bashforth = tuple(_lagrange_integrals([-k for k in range(order)]))
    moulton = tuple(_lagrange_integrals([1] + [-k for k in range(order)]))
    return bashforth, moulton


def _rk4_step(field: Field, t0: float, h: float, y0: torch.Tensor, k1: torch.Tensor) -> torch.Tensor:
    """torchdiffeq's ``rk4_alt_step_func``: the 3/8 rule. Returns the increment."""
    third = 1.0 / 3.0
    k2 = field(t0 + h * third, y0 + (h * third) * k1)
    k3 = field(t0 + h * 2 * third, y0 + h * (k2 - third * k1))
    k4 = field(t0 + h, y0 + h * (k1 - k2 + k3))
    return (k1 + 3.0 * (k2 + k3) + k4) * (h * 0.125)


def integrate(
    field: Field,
    y0: torch.Tensor,
    n_steps: int,
    method: str = "fixed_adams",
    t0: float = 0.0,
    t1: float = 1.0,
    *,
    corrector_iters: int = 1,
    max_order: int = 4,
    rtol: float = 1e-7,
    atol: float = 1e-9,
) -> list[torch.Tensor]:
    """Solve ``y' = field(t, y)`` from ``y(t0) = y0`` on ``n_steps`` uniform steps to ``t1``.

    ``y0 (B, D)`` -> list of ``n_steps + 1`` states ``(B, D)``, the first being ``y0``.
    ``corrector_iters``/``max_order`` apply to the Adams methods, ``rtol``/``atol`` to
    ``dopri5``."""
    n_steps = int(n_steps)
    if n_steps < 1:
        raise ValueError(f"n_steps must be at least 1, got {n_steps}")
    if method not in METHODS:
        raise ValueError(f"unknown ODE method {method!r}; choose one of {', '.join(METHODS)}")
    h = (t1 - t0) / n_steps
    ts = [t0 + i * h for i in range(n_steps + 1)]
    if method == "dopri5":
        from torchdiffeq import odeint

        grid = torch.tensor(ts, dtype=y0.dtype, device=y0.device)
        sol = odeint(lambda t, y: field(float(t), y), y0, grid, method="dopri5", rtol=rtol, atol=atol)
        return list(sol.unbind(0))
    out = [y0]
    y = y0
    if method == "euler":
        for i in range(n_steps):
            y = y + h * field(ts[i], y)
            out.append(y)
        return out
    if method == "midpoint":
        for i in range(n_steps):
            k1 = field(ts[i], y)
            y = y + h * field(ts[i] + 0.5 * h, y + (0.5 * h) * k1)
            out.append(y)
        return out
    if method == "rk4":
        for i in range(n_steps):
            y = y + _rk4_step(field, ts[i], h, y, field(ts[i], y))
            out.append(y)
        return out
    # Adams family, torchdiffeq's semantics: the history holds f at past grid points
    # (newest first); with fewer than 3 values the step is rk4; the order is the number
    # of history values used, at most max_order - 1.
    if int(max_order) < 4:
        raise ValueError(f"max_order must be at least 4 (below that the method is rk4), got {max_order}")
    if method == "fixed_adams" and int(corrector_iters) < 1:
        raise ValueError(f"corrector_iters must be at least 1, got {corrector_iters}")
    history: list[torch.Tensor] = []
    for i in range(n_steps):
        f0 = field(ts[i], y)
        history.insert(0, f0)
        del history[max_order - 1 :]
        order = len(history)
        if order < 3:
            y = y + _rk4_step(field, ts[i], h, y, f0)
        else:
            bashforth, moulton = adams_coefficients(order)
            dy = h * _weighted(bashforth, history)
            if method == "fixed_adams":
                delta = h * _weighted(moulton[1:], history)
                for _ in range(int(corrector_iters)):
                    dy = (h * moulton[0]) * field(ts[i + 1], y + dy) + delta
            y = y + dy
        out.append(y)
    return out


def _weighted(weights: tuple[float, ...], values: list[torch.Tensor]) -> torch.Tensor:
    acc = weights[0] * values[0]
    for w, v in zip(weights[1:], values[1:]):
        acc = acc + w * v
    return acc


def evaluations_per_run(method: str, n_steps: int, corrector_iters: int = 1) -> int | None:
    """Field evaluations one :func:`integrate` call makes (``None`` for adaptive dopri5)."""
    if method == "euler":
        return n_steps
    if method == "midpoint":
        return 2 * n_steps
    if method == "rk4":
        return 4 * n_steps
    if method in ("explicit_adams", "fixed_adams"):
        startup = min(2, n_steps)
        rest = n_steps - startup
        per = 1 + (corrector_iters if method == "fixed_adams" else 0)
        return 4 * startup + per * rest
    return None
