"""The Shape-NODE: equal to the prior at initialisation, batch- and dtype-correct,
differentiable, trainable, and loud about bad input."""

import numpy as np
import pytest
import torch
from torchdiffeq import odeint

from tdcr_lib import RobotSpec, ShapeNODE, prior_shape
from tdcr_lib.learning.shape_node import SOLVERS, ShapeNODEConfig
from tdcr_lib.rods.prior import segment_curvatures

F64 = torch.float64


def _actions(spec, n, seed=0):
    return torch.from_numpy(spec.sample_actions(n, np.random.default_rng(seed)))


def _reference_prior(actions, spec, method, steps, k=11, **tol):
    """The prior ``T' = T [xi]`` integrated by torchdiffeq in arc length, one sample at a
    time on its own grid (a deliberately independent, loop-over-the-batch reference)."""
    length, u = segment_curvatures(actions, spec)
    hat = lambda w: torch.tensor([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], dtype=F64)  # noqa
    out = []
    stride = steps // (k - 1)
    for b in range(actions.shape[0]):
        top = torch.cat(
            (torch.as_tensor(spec.mount_rotation, dtype=F64).reshape(3, 3), torch.zeros(3, 1, dtype=F64)), 1
        )
        y = top.reshape(1, 12)
        pts = [y[0, [3, 7, 11]]]
        for j in range(spec.n_segments):
            xi = torch.cat((hat(u[b, j]), torch.tensor([[0.0], [0.0], [1.0]], dtype=F64)), 1)  # [hat(u) | e3]

            def f(t, y, xi=xi):
                return (y.view(-1, 3, 4)[:, :, :3] @ xi).reshape(-1, 12)

            grid = torch.linspace(0.0, float(length[b, j]), steps + 1, dtype=F64)
            sol = odeint(f, y, grid, method=method, options={"max_order": 4} if "adams" in method else {}, **tol)
            pts += [sol[i, 0, [3, 7, 11]] for i in range(stride, steps + 1, stride)]
            y = sol[-1]
        out.append(torch.stack(pts))
    return torch.stack(out)


@pytest.mark.parametrize(
    "solver, tol", [("rk4", {}), ("explicit_adams", {}), ("fixed_adams", {"rtol": 1e9, "atol": 1e9})]
)
def test_init_equals_prior_integrated_by_the_same_solver(solver, tol):
    spec = RobotSpec.paper(3)
    a = _actions(spec, 6)
    model = ShapeNODE(spec, dtype=F64, solver=solver)
    with torch.no_grad():
        pts = model(a).points
    ref = _reference_prior(a, spec, solver, 10, **tol)
    assert (pts - ref).norm(dim=-1).max() < 1e-9


@pytest.mark.parametrize(
    "solver, steps, tol_m",
    [
        ("lie_euler", 10, 1e-12),
        ("rk4", 10, 2e-5),
        ("fixed_adams", 10, 2e-4),
        ("fixed_adams", 40, 2e-6),
        ("dopri5", 10, 1e-7),
    ],
)
def test_init_equals_closed_form_to_solver_accuracy(solver, steps, tol_m):
    spec = RobotSpec.paper(4)
    a = _actions(spec, 32, seed=1)
    model = ShapeNODE(spec, dtype=F64, solver=solver, steps_per_segment=steps)
    with torch.no_grad():
        shape = model(a)
    ref = prior_shape(a, spec)
    assert (shape.points - ref.points).norm(dim=-1).max() < tol_m
    assert torch.allclose(shape.s, ref.s, atol=1e-15)
    assert torch.allclose(shape.tip, ref.tip, atol=tol_m)
    assert torch.allclose(shape.tip_rotation, ref.tip_rotation, atol=50 * tol_m / spec.l0)


def _random_weights(model, seed=3, scale=0.3):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g, dtype=p.dtype) * scale / max(1, p.shape[-1]) ** 0.5)
    return model


@pytest.mark.parametrize("prior", [True, False])
def test_batch_rows_are_independent(prior):
    """No mixing across the batch: each row alone gives the same result as in the batch."""
    spec = RobotSpec.paper(2)
    a = _actions(spec, 5)
    model = _random_weights(ShapeNODE(spec, dtype=F64, prior=prior, solver="lie_euler"))
    with torch.no_grad():
        full = model(a).points
        alone = torch.cat([model(a[i : i + 1]).points for i in range(5)])
    assert torch.allclose(full, alone, atol=1e-13)


def test_trained_weights_agree_across_solvers_as_the_step_shrinks():
    """With non-zero weights the generic solvers converge to one ODE solution (the
    vector field is well defined), and lie_euler approaches it at first order."""
    spec = RobotSpec.paper(2)
    a = _actions(spec, 8)
    base = _random_weights(ShapeNODE(spec, dtype=F64, solver="dopri5", rtol=1e-10, atol=1e-12))
    with torch.no_grad():
        ref = base(a).points
        errs = {}
        for solver, steps in (("rk4", 20), ("fixed_adams", 40), ("lie_euler", 10), ("lie_euler", 40)):
            m = ShapeNODE(spec, dtype=F64, solver=solver, steps_per_segment=steps)
            m.load_state_dict(base.state_dict())
            errs[(solver, steps)] = float((m(a).points - ref).norm(dim=-1).max())
    assert errs[("rk4", 20)] < 1e-6 and errs[("fixed_adams", 40)] < 1e-6, errs
    ratio = errs[("lie_euler", 10)] / errs[("lie_euler", 40)]
    assert 2.5 < ratio < 6, errs  # first order: 4x the steps, ~4x smaller error


def test_float32_and_float64_agree_and_outputs_keep_dtype():
    spec = RobotSpec.paper(3)
    a = _actions(spec, 16)
    m64 = _random_weights(ShapeNODE(spec, dtype=F64))
    m32 = ShapeNODE(spec, dtype=torch.float32)
    m32.load_state_dict({k: v.float() for k, v in m64.state_dict().items()})
    with torch.no_grad():
        p64, p32 = m64(a).points, m32(a.float()).points
    assert p32.dtype == torch.float32 and p64.dtype == F64
    assert (p64 - p32.double()).abs().max() < 2e-6  # metres


@pytest.mark.parametrize("solver, prior", [("lie_euler", True), ("lie_euler", False), ("fixed_adams", True)])
def test_gradients_are_exact(solver, prior):
    spec = RobotSpec.paper(2)
    model = _random_weights(ShapeNODE(spec, dtype=F64, hidden=(4, 4), n_aug=1, solver=solver, prior=prior))
    a = _actions(spec, 2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: model(x).points, (a,), eps=1e-7, atol=1e-6)
    params = list(model.parameters())
    flat = torch.cat([p.detach().reshape(-1) for p in params]).requires_grad_(True)

    def of_weights(w):
        chunks = torch.split(w, [p.numel() for p in params])
        tensors = {name: c.view_as(p) for (name, p), c in zip(model.named_parameters(), chunks)}
        return torch.func.functional_call(model, tensors, (a.detach(),)).points

    assert torch.autograd.gradcheck(of_weights, (flat,), eps=1e-7, atol=1e-6)
    loss = model(a.detach()).points.square().sum()
    loss.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


def test_zero_initial_last_layer_still_learns():
    """The untrained model is the prior, yet the first optimiser step moves every layer."""
    spec = RobotSpec.paper(1)
    model = ShapeNODE(spec, dtype=F64)
    a = _actions(spec, 8)
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    before = [p.detach().clone() for p in model.parameters()]
    for _ in range(2):
        loss = (model(a).points - 1e-3).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert all((p - b).abs().max() > 0 for p, b in zip(model.parameters(), before))


def test_straight_rod_and_mount_rotation():
    spec = RobotSpec.paper(2).replace(mount_rotation=(1.0, 0, 0, 0, -1.0, 0, 0, 0, -1.0))  # base down
    model = ShapeNODE(spec, dtype=F64)
    with torch.no_grad():
        shape = model(torch.zeros(1, 6, dtype=F64))
    assert torch.allclose(shape.tip, torch.tensor([[0.0, 0.0, -2 * spec.l0]], dtype=F64), atol=1e-15)


def test_bad_input_is_named():
    spec = RobotSpec.paper(2)
    model = ShapeNODE(spec)
    with pytest.raises(ValueError, match=r"actions must have shape \(B, 6\)"):
        model(torch.zeros(3, 9))
    bad = torch.zeros(2, 6)
    bad[1, 4] = float("nan")
    with pytest.raises(ValueError, match=r"actions\[1, 4\] is nan"):
        model(bad)
    bad[1, 4] = 0.5
    with pytest.raises(ValueError, match=r"actions\[1, 4\] = 0.5 m is outside"):
        model(bad)
    with pytest.raises(TypeError, match="floating point"):
        model(torch.zeros(2, 6, dtype=torch.int64))
    with pytest.raises(ValueError, match="unknown solver 'adams'"):
        ShapeNODE(spec, solver="adams")
    with pytest.raises(ValueError, match=r"steps_per_segment \(15\) must be a positive multiple"):
        ShapeNODEConfig(steps_per_segment=15)
    with pytest.raises(ValueError, match="unknown ShapeNODEConfig fields: \\['widht'\\]"):
        ShapeNODEConfig.from_dict({"widht": 3})


def test_every_solver_runs_and_reports_its_cost():
    spec = RobotSpec.paper(1)
    a = _actions(spec, 3)
    for solver in SOLVERS:
        m = ShapeNODE(spec, dtype=F64, solver=solver)
        with torch.no_grad():
            assert torch.isfinite(m(a).points).all()
        n = m.evaluations_per_forward()
        assert (n is None) == (solver == "dopri5")
    assert ShapeNODE(spec, solver="lie_euler").evaluations_per_forward() == 10
    assert ShapeNODE(RobotSpec.paper(3), solver="fixed_adams").evaluations_per_forward() == 3 * (8 + 8 * 2)


def test_same_seed_same_weights():
    spec = RobotSpec.paper(2)
    a, b, c = ShapeNODE(spec, seed=5), ShapeNODE(spec, seed=5), ShapeNODE(spec, seed=6)
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters()))
    assert not torch.equal(a.layers[0].weight, c.layers[0].weight)


@pytest.mark.parametrize("prior", [True, False])
def test_compiled_engine_equals_the_torch_model(prior):
    spec = RobotSpec.paper(3)
    a = _actions(spec, 9, seed=4)
    model = _random_weights(ShapeNODE(spec, dtype=F64, solver="lie_euler", prior=prior))
    engine = model.inference_engine()
    with torch.no_grad():
        ref = model(a)
    got = engine(a)
    for name in ("points", "s", "tip", "tip_rotation"):
        assert torch.allclose(getattr(got, name), getattr(ref, name), atol=1e-13, rtol=0), name
    # a float32 model: the engine runs its weights in float64, within float32 rounding
    m32 = ShapeNODE(spec, dtype=torch.float32, solver="lie_euler", prior=prior)
    m32.load_state_dict({k: v.float() for k, v in model.state_dict().items()})
    with torch.no_grad():
        r32 = m32(a.float()).points.double()
    assert (m32.inference_engine()(a).points - r32).abs().max() < 2e-6
    assert (engine(a[:1]).points - ref.points[:1]).abs().max() < 1e-13  # batch 1, the control loop's case


def test_engine_refuses_other_solvers_and_bad_actions():
    spec = RobotSpec.paper(2)
    with pytest.raises(ValueError, match="implements the lie_euler solver, the model uses 'rk4'"):
        ShapeNODE(spec, solver="rk4").inference_engine()
    engine = ShapeNODE(spec, solver="lie_euler").inference_engine()
    with pytest.raises(ValueError, match=r"actions\[0, 0\] = 0.9 m is outside"):
        engine(torch.tensor([[0.9, 0, 0, 0, 0, 0]]))
