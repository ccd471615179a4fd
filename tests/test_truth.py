"""The checks of ../shared/physics-notes.md §4 on the tendon-mechanics truth model."""

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec, prior_shape, solve_rod, tendon_tensions, truth_shape

NO_GRAVITY = dict(gravity=(0.0, 0.0, 0.0))
HORIZONTAL = (0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0)  # base axis e3 -> world +x


def lengths(spec, b=1):
    return np.full((b, spec.n_segments), spec.l0)


def zeros_tau(spec, b=1):
    return np.zeros((b, spec.n_segments, 4))


def random_actions(spec, n, seed=0):
    return torch.from_numpy(spec.sample_actions(n, np.random.default_rng(seed)))


def test_1_zero_tension_no_gravity_is_straight():
    spec = RobotSpec.paper(3, **NO_GRAVITY)
    sol = solve_rod(lengths(spec), zeros_tau(spec), spec)
    assert sol.converged.all()
    np.testing.assert_allclose(sol.points[0, -1], [0, 0, 0.15], atol=1e-12)
    np.testing.assert_allclose(sol.tip_rotation[0], np.eye(3), atol=1e-12)


@pytest.mark.parametrize("tau", [0.5, 2.0, 8.0])
def test_2_one_tendon_bends_only_its_segment(tau):
    spec = RobotSpec.paper(3, **NO_GRAVITY, pretension=0.0)
    t = zeros_tau(spec)
    t[0, 0, 0] = tau  # tendon 0 of segment 1 sits at r = (d, 0, 0)
    sol = solve_rod(lengths(spec), t, spec, points_per_segment=11)
    assert sol.converged.all()
    ea = spec.youngs_modulus * spec.area
    u = tau * spec.d / spec.bending_stiffness  # per rest length
    v3 = 1.0 - tau / ea  # axial compression
    m = sol.base_wrench[0, 3:] / spec.bending_stiffness
    np.testing.assert_allclose(m, [0, u, 0], atol=1e-10)
    s = np.linspace(0, spec.l0, 11)
    arc = v3 * np.stack([(1 - np.cos(u * s)) / u, 0 * s, np.sin(u * s) / u], 1)
    np.testing.assert_allclose(sol.points[0, :11], arc, atol=1e-9)
    # segments 2..n straight along the tangent at the end of segment 1
    tangent = np.array([np.sin(u * spec.l0), 0.0, np.cos(u * spec.l0)])
    rest = sol.points[0, 10:] - sol.points[0, 10]
    expected = (sol.s[0, 10:] - sol.s[0, 10])[:, None] * tangent
    np.testing.assert_allclose(rest, expected, atol=1e-9)


def test_3_small_tip_load_beam_theory():
    spec = RobotSpec.paper(3, **NO_GRAVITY, pretension=0.0)
    length = 0.15
    ei, ga = spec.bending_stiffness, spec.shear_modulus * spec.area
    p = 1e-4 * 3 * ei / length**2  # deflection of 1e-4 L: linear regime
    sol = solve_rod(lengths(spec), zeros_tau(spec), spec, tip_force=[[p, 0.0, 0.0]], steps_per_segment=20)
    delta = p * length**3 / (3 * ei) + p * length / ga
    assert sol.points[0, -1, 0] == pytest.approx(delta, rel=1e-4)


def test_4_large_deflection_elastica():
    spec = RobotSpec.paper(3, **NO_GRAVITY, pretension=0.0)
    length = 0.15
    p = spec.bending_stiffness / length**2  # P L^2 / EI = 1
    sol = solve_rod(lengths(spec), zeros_tau(spec), spec, tip_force=[[p, 0.0, 0.0]], steps_per_segment=30)
    tip = sol.points[0, -1]
    assert tip[0] / length == pytest.approx(0.3017, abs=3e-4)
    assert (length - tip[2]) / length == pytest.approx(0.0564, abs=3e-4)


def test_5_uniform_load():
    g = 0.0981  # weak gravity: linear regime
    spec = RobotSpec.paper(3, pretension=0.0, gravity=(0.0, 0.0, -g), mount_rotation=HORIZONTAL)
    length = 0.15
    w = spec.line_density * g
    sol = solve_rod(lengths(spec), zeros_tau(spec), spec, steps_per_segment=20)
    ei, ga = spec.bending_stiffness, spec.shear_modulus * spec.area
    delta = w * length**4 / (8 * ei) + w * length**2 / (2 * ga)
    assert sol.points[0, -1, 0] == pytest.approx(length, rel=1e-4)
    assert -sol.points[0, -1, 2] == pytest.approx(delta, rel=1e-3)


def _base_tangents(spec, sol):
    """World-frame unit tangent of every tendon at the base, (B, 4n, 3)."""
    n, m = sol.base_wrench[:, :3], sol.base_wrench[:, 3:]
    ga, ea = spec.shear_modulus * spec.area, spec.youngs_modulus * spec.area
    v = n / np.array([ga, ga, ea]) + np.array([0, 0, 1.0])
    u = m / np.array([spec.bending_stiffness, spec.bending_stiffness, 2 * spec.shear_modulus * spec.second_moment])
    theta = spec.tendon_angles().reshape(-1)
    r = spec.d * np.stack([np.cos(theta), np.sin(theta), 0 * theta], 1)
    pb = np.cross(u[:, None], r[None]) + v[:, None]
    rmount = np.asarray(spec.mount_rotation).reshape(3, 3)
    return (pb / np.linalg.norm(pb, axis=-1, keepdims=True)) @ rmount.T, r @ rmount.T


@pytest.mark.parametrize("payload", [0.0, 0.02])
def test_6_global_equilibrium(payload):
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 16, seed=6)
    tau = tendon_tensions(a.numpy(), spec)
    seg = spec.l0 + a.numpy()[:, 0::3]
    f_ext = np.array([0.05, -0.02, 0.01])
    # 80 RK4 steps per segment: the balance then holds to ~1e-10 (the error falls as h^4)
    sol = solve_rod(seg, tau, spec, payload=payload, tip_force=np.tile(f_ext, (16, 1)), steps_per_segment=80)
    assert sol.converged.all()
    g = np.asarray(spec.gravity)
    rmount = np.asarray(spec.mount_rotation).reshape(3, 3)
    t0, r0 = _base_tangents(spec, sol)
    taus = tau.reshape(16, -1)
    tip_load = payload * g + f_ext
    force = spec.line_density * seg.sum(1)[:, None] * g + tip_load - (taus[..., None] * t0).sum(1)
    moment = (
        np.cross(sol.p_integral, spec.line_density * g)
        + np.cross(sol.points[:, -1], tip_load)
        - (taus[..., None] * np.cross(r0, t0)).sum(1)
    )
    np.testing.assert_allclose(sol.base_wrench[:, :3] @ rmount.T, force, atol=1e-9)
    np.testing.assert_allclose(sol.base_wrench[:, 3:] @ rmount.T, moment, atol=1e-9)


def test_7_maxwell_betti_symmetric_compliance():
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 3, seed=7)
    tau = tendon_tensions(a.numpy(), spec)
    seg = spec.l0 + a.numpy()[:, 0::3]
    h = 1e-3
    comp = np.zeros((3, 3, 3))
    for j in range(3):
        df = np.zeros((3, 3))
        df[:, j] = h
        plus = solve_rod(seg, tau, spec, tip_force=df, steps_per_segment=40, tol=1e-11)
        minus = solve_rod(seg, tau, spec, tip_force=-df, steps_per_segment=40, tol=1e-11)
        assert plus.converged.all() and minus.converged.all()
        comp[:, :, j] = (plus.points[:, -1] - minus.points[:, -1]) / (2 * h)
    asym = np.abs(comp - comp.transpose(0, 2, 1)).max(axis=(1, 2))
    scale = np.abs(comp).max(axis=(1, 2))
    assert (asym < 1e-4 * scale).all(), (asym, scale)


def test_8_no_gravity_full_coupling_matches_prior():
    spec = RobotSpec.paper(3, **NO_GRAVITY, coupling=1.0)
    a = random_actions(spec, 400, seed=8)
    a8 = a.clone()
    a8[:, 0::3] = 0
    a8[:, 1::3] *= 8 / 15
    a8[:, 2::3] *= 8 / 15
    err8 = (truth_shape(a8, spec).points - prior_shape(a8, spec).points).norm(dim=-1).max(1).values
    assert err8.mean() < 1.5e-4 and err8.max() < 3e-4  # ~0.1 mm: axial compression only
    err = (truth_shape(a, spec).tip - prior_shape(a, spec).tip).norm(dim=-1)
    assert err.max() < 1e-3


def test_discretisation_converged():
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 50, seed=9)
    coarse = truth_shape(a, spec, payload=0.02)
    fine = truth_shape(a, spec, payload=0.02, steps_per_segment=100)
    assert (coarse.points - fine.points).norm(dim=-1).max() < 5e-5  # 10 RK4 steps: < 50 um


def test_calibration_targets():
    """The calibrated defaults: mean prior-vs-truth tip gap 3-10 mm at 0 g; all converge 0-20 g."""
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 500, seed=10)
    prior = prior_shape(a, spec)
    for payload in (0.0, 0.005, 0.01, 0.02):
        sh = truth_shape(a, spec, payload=payload)
        assert sh.converged.all(), payload
        gap = (sh.tip - prior.tip).norm(dim=-1)
        if payload == 0.0:
            assert 3e-3 < gap.mean() < 10e-3, gap.mean()


def test_truth_shape_api():
    spec = RobotSpec.paper(2)
    a = random_actions(spec, 4).float()
    sh = truth_shape(a, spec, payload=torch.tensor([0.0, 0.005, 0.01, 0.02]))
    assert sh.points.dtype == torch.float32 and sh.points.shape == (4, 21, 3)
    assert sh.converged.dtype == torch.bool and sh.converged.all()
    assert (sh.residual < 1e-8).all()
    # heavier payload sags further (base upright, gravity -z)
    assert (sh.tip[1:, 2] < truth_shape(a[1:], spec).tip[:, 2]).all()
    # each sample is solved on its own: batch composition does not change results
    torch.testing.assert_close(truth_shape(a[2:3], spec, payload=0.01).points, sh.points[2:3])


def test_truth_bad_input():
    spec = RobotSpec.paper(3)
    with pytest.raises(ValueError, match=r"\(B, 9\)"):
        truth_shape(torch.zeros(2, 8), spec)
    bad = torch.zeros(2, 9)
    bad[0, 2] = -0.03
    with pytest.raises(ValueError, match=r"actions\[0, 2\]"):
        truth_shape(bad, spec)
    with pytest.raises(ValueError, match="payload"):
        truth_shape(torch.zeros(2, 9), spec, payload=-0.01)
    with pytest.raises(ValueError, match="payload"):
        truth_shape(torch.zeros(2, 9), spec, payload=float("nan"))
    with pytest.raises(ValueError, match="tip_force"):
        truth_shape(torch.zeros(2, 9), spec, tip_force=torch.zeros(3, 3))
    with pytest.raises(ValueError, match="tensions"):
        solve_rod(lengths(spec), -np.ones((1, 3, 4)), spec)


def test_unconverged_is_flagged_not_nan():
    spec = RobotSpec.paper(3)
    a = random_actions(spec, 4)
    with pytest.warns(RuntimeWarning, match="did not converge"):
        sh = truth_shape(a, spec, payload=0.02, max_iter=0, tol=1e-30)
    assert not sh.converged.any()
    assert torch.isfinite(sh.points).all()


def test_the_batched_solve_runs_on_torchs_thread_count():
    """The rod solve's numba pool follows torch's thread count (a process held to one thread
    does not start one numba thread per core), and the solution does not depend on it."""
    import numba

    from tdcr_lib.rods.truth import kernel_threads

    spec = RobotSpec.paper(3)
    a = random_actions(spec, 4)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        assert kernel_threads() == 1
        one = truth_shape(a, spec, payload=0.01)
        assert numba.get_num_threads() == 1
        torch.set_num_threads(max(2, before))
        assert kernel_threads() == min(numba.config.NUMBA_NUM_THREADS, max(2, before))
        many = truth_shape(a, spec, payload=0.01)
        assert numba.get_num_threads() == kernel_threads()
    finally:
        torch.set_num_threads(before)
    assert torch.equal(one.points, many.points)
