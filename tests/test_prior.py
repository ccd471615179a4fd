import math

import pytest
import torch

from tdcr_lib import RobotSpec, prior_shape


def random_actions(spec, n, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, spec.n_actions, generator=g, dtype=dtype) * 2 - 1) * spec.action_bounds_tensor(dtype)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_closed_form_matches_masked_ode(n):
    spec = RobotSpec.paper(n)
    a = random_actions(spec, 6, seed=n)
    a[0] = 0.0  # a straight robot in the batch
    a[1, 0::3] = spec.extension_bound  # longest segments set the batch's integration length
    a[2, 0::3] = -spec.extension_bound  # shortest: held (masked) for most of it
    cf = prior_shape(a, spec, method="closed_form")
    ode = prior_shape(a, spec, method="ode", step=2.5e-4)
    assert (cf.points - ode.points).abs().max() < 1e-9
    assert (cf.tip - ode.tip).abs().max() < 1e-9
    assert (cf.tip_rotation - ode.tip_rotation).abs().max() < 1e-8
    assert torch.equal(cf.s, ode.s) or (cf.s - ode.s).abs().max() < 1e-15


def test_ode_converges_at_fourth_order():
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 1)  # one sample, segment ends only: the grid is uniform but for the end
    ref = prior_shape(a, spec, points_per_segment=2)
    errs = [
        (prior_shape(a, spec, points_per_segment=2, method="ode", step=h).points - ref.points).abs().max().item()
        for h in (4e-3, 2e-3, 1e-3)
    ]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.5 < o < 4.5 for o in orders), (errs, orders)


def test_sampling_layout():
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 5)
    sh = prior_shape(a, spec, points_per_segment=7)
    assert sh.points.shape == (5, 3 * 6 + 1, 3)
    lengths = spec.l0 + a[:, 0::3]
    # segment ends sit at the cumulative lengths, samples evenly spaced inside each segment
    torch.testing.assert_close(sh.s[:, 6::6], torch.cumsum(lengths, 1))
    torch.testing.assert_close(sh.s[:, 1] - sh.s[:, 0], lengths[:, 0] / 6)
    torch.testing.assert_close(sh.tip, sh.points[:, -1])
    # inextensible: the chord between neighbours never exceeds the arc
    chord = (sh.points[:, 1:] - sh.points[:, :-1]).norm(dim=-1)
    assert (chord <= (sh.s[:, 1:] - sh.s[:, :-1]) + 1e-12).all()


def test_known_shapes():
    spec = RobotSpec.paper(1)
    sh = prior_shape(torch.zeros(1, 3, dtype=torch.float64), spec)
    torch.testing.assert_close(sh.tip[0], torch.tensor([0, 0, 0.05], dtype=torch.float64))
    # a1 = 15 mm: a circular arc of angle a1/d = 2 rad bending toward +x
    a = torch.tensor([[0.0, 0.015, 0.0]], dtype=torch.float64)
    sh = prior_shape(a, spec)
    r = 0.05 / 2.0
    torch.testing.assert_close(
        sh.tip[0], torch.tensor([r * (1 - math.cos(2)), 0, r * math.sin(2)], dtype=torch.float64)
    )
    rot = sh.tip_rotation[0]
    torch.testing.assert_close(rot @ rot.T, torch.eye(3, dtype=torch.float64))


@pytest.mark.parametrize("method", ["closed_form", "ode"])
def test_gradcheck(method):
    spec = RobotSpec.paper(2)
    a = random_actions(spec, 2, seed=3).requires_grad_(True)
    opts = {"step": 2e-3} if method == "ode" else {}

    def f(x):
        sh = prior_shape(x, spec, points_per_segment=4, method=method, **opts)
        return sh.points, sh.tip_rotation

    assert torch.autograd.gradcheck(f, (a,), eps=1e-7, atol=1e-6, rtol=1e-5)


def test_gradient_finite_at_straight():
    spec = RobotSpec.paper(3)
    a = torch.zeros(2, 9, dtype=torch.float64, requires_grad=True)
    prior_shape(a, spec).points.sum().backward()
    assert torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0


def test_float32_and_batch_independence():
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 8)
    full = prior_shape(a, spec)
    one = prior_shape(a[3:4], spec)
    torch.testing.assert_close(full.points[3:4], one.points)
    f32 = prior_shape(a.float(), spec)
    assert f32.points.dtype == torch.float32
    assert (f32.points.double() - full.points).abs().max() < 1e-6


def test_bad_input():
    spec = RobotSpec.paper(3)
    with pytest.raises(ValueError, match=r"\(B, 9\)"):
        prior_shape(torch.zeros(2, 6), spec)
    bad = torch.zeros(2, 9)
    bad[1, 0] = 0.05
    with pytest.raises(ValueError, match=r"actions\[1, 0\] = 0.05 .*extension"):
        prior_shape(bad, spec)
    with pytest.raises(ValueError, match="points_per_segment"):
        prior_shape(torch.zeros(1, 9), spec, points_per_segment=1)
    with pytest.raises(ValueError, match="unknown prior method"):
        prior_shape(torch.zeros(1, 9), spec, method="euler")
    with pytest.raises(TypeError):
        prior_shape([[0.0] * 9], spec)
