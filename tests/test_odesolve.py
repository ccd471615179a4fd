"""The lean fixed-grid solvers against torchdiffeq and against exact solutions."""

import math

import numpy as np
import pytest
import torch
from torchdiffeq import odeint

from tdcr_lib import odesolve


def _field(t, y):
    """A non-linear, time-dependent test system (B, 3)."""
    return torch.stack((y[:, 1], -torch.sin(y[:, 0]) + 0.1 * math.cos(t), y[:, 0] * y[:, 1]), dim=1)


Y0 = torch.tensor([[0.3, -0.2, 0.1], [1.0, 0.5, -0.4]], dtype=torch.float64)


@pytest.mark.parametrize(
    "method, options, tol",
    [
        ("euler", {}, {}),
        ("midpoint", {}, {}),
        ("rk4", {}, {}),
        ("explicit_adams", {"max_order": 4}, {}),
        # torchdiffeq iterates the corrector to a tolerance; a huge tolerance makes it stop
        # after exactly one correction, which is our corrector_iters=1
        ("fixed_adams", {"max_order": 4}, {"rtol": 1e9, "atol": 1e9}),
    ],
)
def test_matches_torchdiffeq(method, options, tol):
    grid = torch.linspace(0.0, 2.0, 21, dtype=torch.float64)
    ref = odeint(_field, Y0, grid, method=method, options=options, **tol)
    ours = torch.stack(odesolve.integrate(_field, Y0, 20, method, t0=0.0, t1=2.0, max_order=4))
    assert torch.allclose(ours, ref, atol=1e-13, rtol=0)


def test_adams_coefficients_match_torchdiffeq_tables():
    from torchdiffeq._impl import fixed_adams as fa

    for order in range(1, 9):
        bash, moul = odesolve.adams_coefficients(order)
        np.testing.assert_allclose(bash, fa._BASHFORTH_DIVISOR[order].numpy(), rtol=1e-12)
        np.testing.assert_allclose(moul, fa._MOULTON_DIVISOR[order + 1].numpy(), rtol=1e-12)


@pytest.mark.parametrize(
    "method, order", [("euler", 1), ("midpoint", 2), ("rk4", 4), ("fixed_adams", 4), ("explicit_adams", 3)]
)
def test_convergence_order(method, order):
    """y' = A y, rotation: exact solution known; the observed order is fitted."""
    a = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=torch.float64)
    y0 = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    exact = torch.tensor([[math.cos(3.0), math.sin(3.0)]], dtype=torch.float64)
    errs, steps = [], [40, 80, 160, 320]
    for n in steps:
        y = odesolve.integrate(lambda t, y: y @ a.T, y0, n, method, t1=3.0, max_order=4)[-1]
        errs.append(float((y - exact).norm()))
    slope = -np.polyfit(np.log(steps), np.log(errs), 1)[0]
    assert slope == pytest.approx(order, abs=0.25), (method, errs)


def test_dopri5_delegates_and_is_accurate():
    a = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=torch.float64)
    ys = odesolve.integrate(
        lambda t, y: y @ a.T,
        torch.tensor([[1.0, 0.0]], dtype=torch.float64),
        4,
        "dopri5",
        t1=math.pi,
        rtol=1e-10,
        atol=1e-12,
    )
    assert len(ys) == 5
    assert torch.allclose(ys[-1], torch.tensor([[-1.0, 0.0]], dtype=torch.float64), atol=1e-8)


def test_evaluation_counts_are_what_the_solver_does():
    for method in odesolve.FIXED_METHODS:
        calls = []

        def f(t, y, calls=calls):
            calls.append(t)
            return -y

        odesolve.integrate(f, torch.ones(1, 1), 10, method, corrector_iters=2)
        assert len(calls) == odesolve.evaluations_per_run(method, 10, corrector_iters=2), method


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown ODE method 'adams'"):
        odesolve.integrate(_field, Y0, 10, "adams")
    with pytest.raises(ValueError, match="n_steps must be at least 1, got 0"):
        odesolve.integrate(_field, Y0, 0)
    with pytest.raises(ValueError, match="corrector_iters must be at least 1"):
        odesolve.integrate(_field, Y0, 10, "fixed_adams", corrector_iters=0)
    with pytest.raises(ValueError, match="max_order must be at least 4"):
        odesolve.integrate(_field, Y0, 10, "explicit_adams", max_order=3)
