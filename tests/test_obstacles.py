"""Obstacles: geometry, bad input, the robots and track()'s clearance metrics, the paper's
term (inert), the clearance term, the null-space Jacobian and the obstacle policy."""

import math

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec, SimRobot, track
from tdcr_lib.control.control_lab import lab_policy_config
from tdcr_lib.control.control_node import ControlNODE
from tdcr_lib.control.control_obstacle import (
    ObstacleTrainConfig,
    clearance_loss,
    obstacle_policy_config,
    paper_obstacle_term,
    widen_from,
)
from tdcr_lib.control.controllers import JacobianPolicy
from tdcr_lib.robots.obstacles import Cylinder, Sphere, clearance, from_dict, nearest, pack, signed_distance
from tdcr_lib.robots.robot import Observation
from tdcr_lib.rods.prior import prior_shape

SPEC = RobotSpec.paper(3)


def test_sphere_and_cylinder_distances_are_exact():
    s = Sphere((0.0, 0.0, 0.1), 0.01)
    c = Cylinder((0.02, 0.0), 0.005, z_max=0.05)
    pts = np.array([[0, 0, 0.12], [0.02, 0, 0.06], [0.03, 0, 0.03], [0.03, 0, 0.07], [0.02, 0, 0.04]])
    assert np.allclose(s.distance(pts[:1]), 0.01)
    assert np.allclose(c.distance(pts[1:]), [0.01, 0.005, math.hypot(0.005, 0.02), -0.005])
    d, n = nearest(torch.tensor(pts).unsqueeze(0), pack([s, c]))
    assert torch.allclose(
        d[0],
        torch.tensor([0.01, 0.01, 0.005, min(math.hypot(0.005, 0.02), 0.0324), -0.005], dtype=torch.float64),
        atol=2e-4,
    )
    assert torch.allclose(n[0, 2], torch.tensor([1.0, 0, 0], dtype=torch.float64))  # beside the post: radial
    assert torch.allclose(n[0].norm(dim=-1), torch.ones(5, dtype=torch.float64))
    assert np.allclose(clearance(pts, [s, c], 0.009), np.minimum(s.distance(pts), c.distance(pts)) - 0.009)
    assert np.isinf(clearance(pts, [], 0.009)).all()


def test_signed_distance_gradient_is_the_outward_normal():
    p = torch.tensor([[[0.013, -0.004, 0.11]]], dtype=torch.float64, requires_grad=True)
    o = pack([Sphere((0.0, 0.0, 0.1), 0.01)])
    signed_distance(p, o).sum().backward()
    _, n = nearest(p.detach(), o)
    assert torch.allclose(p.grad[0, 0], n[0, 0])


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda: Sphere((0.0, float("nan"), 0.1), 0.01), "finite"),
        (lambda: Sphere((0.0, 0.0, 0.1), 0.0), "positive"),
        (lambda: Sphere((0.0, 0.0, 0.1), -0.01), "positive"),
        (lambda: Sphere((0.0, 0.0), 0.01), "3 numbers"),
        (lambda: Cylinder((0.0, float("inf")), 0.01, z_max=0.1), "finite"),
        (lambda: Cylinder((0.0, 0.0), 0.0, z_max=0.1), "positive"),
        (lambda: Cylinder((0.0, 0.0), 0.01, z_max=0.0), "above"),
        (lambda: from_dict({"kind": "cube", "center": [0, 0, 0]}), "kind"),
    ],
)
def test_bad_obstacles_are_value_errors_naming_the_value(bad, match):
    with pytest.raises(ValueError, match=match):
        bad()


def test_robot_reports_its_obstacles_and_rejects_others():
    obst = (Sphere((0.03, 0.0, 0.08), 0.01),)
    robot = SimRobot(SPEC, obstacles=obst)
    assert robot.reset().obstacles == obst
    with pytest.raises(TypeError, match="Sphere or a Cylinder"):
        SimRobot(SPEC, obstacles=[(0.0, 0.0, 0.1)])
    with pytest.raises(ValueError, match="body_radius"):
        RobotSpec.paper(3, body_radius=0.005)


class _Hold:
    def act(self, obs, targets):
        return obs.actions


def test_track_scores_clearance_and_reports_a_start_in_collision(caplog):
    straight = prior_shape(torch.zeros(1, 9, dtype=torch.float64), SPEC).points[0].numpy()
    inside = Sphere(tuple(straight[15]), 0.005)  # on the straight body: a start in collision
    beside = Sphere(tuple(straight[15] + [0.024, 0, 0]), 0.01)  # 24 mm from the axis: 5 mm clear
    ref = np.tile(straight[-1], (5, 1))
    r = track(_Hold(), SimRobot(SPEC, obstacles=[inside]), ref, settle=0)
    assert r.metrics["start_collisions"] == 1 and r.metrics["collisions"] == 5
    assert "start in collision" in caplog.text
    r = track(_Hold(), SimRobot(SPEC, obstacles=[beside]), ref, settle=0)
    assert r.metrics["collisions"] == 0 and r.metrics["start_collisions"] == 0
    assert r.metrics["min_clearance"] == pytest.approx(24 - 10 - 9, abs=0.2)  # mm
    assert r.clearance.shape == (1, 5)
    assert "min_clearance" not in track(_Hold(), SimRobot(SPEC), ref, settle=0).metrics


def test_the_papers_term_has_zero_gradient_wrt_the_policy():
    """The paper's ``100 * lt(||o - p||^2, 0.01)`` gives the policy's weights no gradient."""
    policy = ControlNODE(SPEC, obstacle_policy_config(), dtype=torch.float64, seed=0)
    q = torch.zeros(4, 9, dtype=torch.float64)
    shape = prior_shape(q, SPEC, points_per_segment=11)
    obst = pack([Sphere((0.01, 0.0, 0.08), 0.01)], 4)
    k = policy.config.n_shape_points
    c, _ = policy.step_lab(
        policy.points_input(shape.points),
        shape.tip,
        torch.zeros(4, 3, dtype=torch.float64),
        torch.ones(4, 1, dtype=torch.float64),
        shape.tip.unsqueeze(1).repeat(1, 5, 1),
        q,
        q,
        torch.zeros(4, 8, dtype=torch.float64),
        obst,
    )
    body = prior_shape(c, SPEC).points
    term = paper_obstacle_term(body, obst[:, 0, :3])
    assert float(term.mean()) > 0  # it fires: the body is within 10 cm of the centre
    assert term.grad_fn is None  # ... and is cut off from the graph: lt() has no derivative
    tip_loss = 5000 * (prior_shape(c, SPEC).tip - 0.001).pow(2).sum(-1).mean()
    params = list(policy.parameters())
    g_tip = torch.autograd.grad(tip_loss, params, retain_graph=True)
    g_with = torch.autograd.grad(tip_loss + term.mean(), params, retain_graph=True)
    assert all(torch.equal(a, b) for a, b in zip(g_tip, g_with))  # adding it changes no gradient
    hinge = clearance_loss(body, obst, SPEC.body_radius, margin=0.01, softness=0.002)
    grads = torch.autograd.grad(hinge.mean(), params)
    assert sum(float(g.abs().sum()) for g in grads) > 0  # ours does shape the policy
    assert k == 10


def _lab_step_args(policy):
    """``step_lab``'s arguments for 3 robots near the straight pose (no bias, frames seen,
    targets 3 mm off, the servos at their commands)."""
    q = 0.002 * torch.randn(3, 9, dtype=torch.float64)
    shape = prior_shape(q, SPEC, points_per_segment=11)
    args = (
        policy.points_input(shape.points),
        shape.tip,
        torch.zeros(3, 3, dtype=torch.float64),
        torch.ones(3, 1, dtype=torch.float64),
        shape.tip.unsqueeze(1).repeat(1, 5, 1) + 0.003,
        q,
        q,
        torch.zeros(3, 8, dtype=torch.float64),
    )
    return args


def test_widened_policy_acts_as_the_lab_policy_until_trained():
    lab = ControlNODE(SPEC, lab_policy_config(), dtype=torch.float64, seed=3)
    obst = ControlNODE(SPEC, obstacle_policy_config(), dtype=torch.float64, seed=0)
    widen_from(obst, lab)
    args = _lab_step_args(lab)
    a, _ = lab.step_lab(*args)
    b, _ = obst.step_lab(*args, pack([Sphere((0.01, 0.0, 0.08), 0.01)], 3))
    assert torch.allclose(a, b)
    with pytest.raises(ValueError, match="packed obstacles"):
        obst.step_lab(*args)


def test_widened_plant_told_policy_keeps_its_plant_columns():
    """A lab policy told its plant widens into an obstacle policy told its plant: the clearance
    columns go in before the plant input's, so both act alike on every plant, and the plant
    input still moves the command. A policy told its plant does not widen into one that is not."""
    lab = ControlNODE(SPEC, lab_policy_config(plant_input=True), dtype=torch.float64, seed=3)
    obst = ControlNODE(SPEC, obstacle_policy_config(plant_input=True), dtype=torch.float64, seed=0)
    with torch.no_grad():  # make the plant columns matter, as a trained policy's do
        lab.layers[0].weight[:, -2:] = torch.randn_like(lab.layers[0].weight[:, -2:])
    widen_from(obst, lab)
    args = _lab_step_args(lab)
    packed = pack([Sphere((0.01, 0.0, 0.08), 0.01)], 3)
    for tau_dt, latency in ((0.0, 0.0), (1.5, 1.0)):
        plant = torch.tensor([[tau_dt, latency]], dtype=torch.float64).expand(3, 2)
        a, _ = lab.step_lab(*args, plant=plant)
        b, _ = obst.step_lab(*args, packed, plant=plant)
        assert torch.allclose(a, b)
    qs = torch.zeros(3, 2, dtype=torch.float64)
    assert not torch.allclose(lab.step_lab(*args, plant=qs)[0], lab.step_lab(*args, plant=qs + 1.0)[0])
    with pytest.raises(ValueError, match="plant_input"):
        widen_from(ControlNODE(SPEC, obstacle_policy_config(), dtype=torch.float64), lab)


def test_proximity_input_is_zero_in_free_space_and_grows_near_an_obstacle():
    lab = ControlNODE(SPEC, lab_policy_config(), dtype=torch.float64, seed=3)
    obst = ControlNODE(SPEC, obstacle_policy_config(), dtype=torch.float64, seed=0)
    assert obst.config.clearance_input == "proximity"
    widen_from(obst, lab)
    with torch.no_grad():  # a fine-tuning that changed the new columns: free space must not see them
        obst.layers[0].weight[:, -40:] = torch.randn_like(obst.layers[0].weight[:, -40:])
    args = _lab_step_args(lab)
    pts, bias = args[0], args[2]
    free = pack([], 3)
    far = pack([Sphere((0.2, 0.0, 0.08), 0.01)], 3)  # 20 cm away: beyond clearance_far
    near = pack([Sphere((0.025, 0.0, 0.05), 0.005)], 3)
    assert torch.count_nonzero(obst.clearance_features(pts, bias, free)) == 0
    assert torch.count_nonzero(obst.clearance_features(pts, bias, far)) == 0  # nothing near reads as nothing
    x = obst.clearance_features(pts, bias, near)
    far_m = obst.config.clearance_far
    c = (nearest(pts.reshape(3, 10, 3), near)[0] - SPEC.body_radius).clamp(max=far_m)
    assert torch.allclose(x[:, :10], (far_m - c) / 0.02) and bool((x[:, :10] > 0).any())
    assert torch.allclose(x[:, 10:].reshape(3, 10, 3).norm(dim=-1), (far_m - c) / far_m)
    assert torch.allclose(lab.step_lab(*args)[0], obst.step_lab(*args, free)[0])
    assert not torch.allclose(lab.step_lab(*args)[0], obst.step_lab(*args, near)[0])
    old = ControlNODE(SPEC, obstacle_policy_config(clearance_input="clearance"), dtype=torch.float64, seed=0)
    assert old.config.clearance_input == "clearance"  # the first encoding: nothing near reads far / scale
    first = old.clearance_features(pts, bias, free)[:, :10]
    assert torch.allclose(first, torch.full((3, 10), old.config.clearance_far / 0.02, dtype=torch.float64))
    with pytest.raises(ValueError, match="clearance_input"):
        obstacle_policy_config(clearance_input="magic")


def test_contact_hinge_steepens_the_clearance_term_only_near_contact():
    """The slope along the outward normal: ``-(w_clear + w_contact)`` inside the body, the two
    softplus slopes between, and nothing well outside the margin."""
    from tdcr_lib.control.control_obstacle import clearance_penalty

    cfg = ObstacleTrainConfig(clear_weight=10.0, contact_weight=1000.0, contact_margin=0.005, margin=0.010)
    obst = pack([Sphere((0.0, 0.0, 0.0), 0.008)], 1).to(torch.float64)
    br = SPEC.body_radius
    slopes = {}
    for c in (0.030, 0.0085, -0.004):  # clearance of the one point: far, in the margin, in the body
        x = torch.tensor([[[0.008 + br + c, 0.0, 0.0]]], dtype=torch.float64, requires_grad=True)
        (g,) = torch.autograd.grad(clearance_penalty(cfg, x, obst, br).sum(), x)
        slopes[c] = float(g[0, 0, 0])
    assert abs(slopes[0.030]) < 0.01  # 0.1 % of the margin slope (the softplus tails)
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))  # noqa: E731  # softplus' derivative
    in_margin = 10.0 * sig((0.010 - 0.0085) / 0.002) + 1000.0 * sig((0.005 - 0.0085) / 0.002)
    assert slopes[0.0085] == pytest.approx(-in_margin, rel=1e-6) and 10.0 < in_margin < 200.0
    assert slopes[-0.004] == pytest.approx(-1010.0, rel=0.02)
    off = ObstacleTrainConfig(clear_weight=10.0)  # contact_weight 0: the margin's hinge alone
    x = torch.tensor([[[0.008 + br - 0.004, 0.0, 0.0]]], dtype=torch.float64)
    alone = clearance_loss(x, obst, br, margin=0.010, softness=off.softness)
    assert torch.allclose(clearance_penalty(off, x, obst, br), 10.0 * alone)


def test_obstacle_config_checks_its_terms():
    with pytest.raises(ValueError, match="clearance_term"):
        ObstacleTrainConfig(clearance_term="magic")
    with pytest.raises(ValueError, match="contact_margin 0.02"):
        ObstacleTrainConfig(contact_margin=0.02)
    with pytest.raises(ValueError, match="contact_weight -1"):
        ObstacleTrainConfig(contact_weight=-1.0)
    with pytest.raises(ValueError, match="obstacle-variant"):
        ObstacleTrainConfig(model=lab_policy_config())


def test_null_space_avoidance_pushes_the_body_away_and_keeps_the_tip():
    straight = prior_shape(torch.zeros(1, 9, dtype=torch.float64), SPEC).points[0]
    obst = (Sphere(tuple((straight[12] + torch.tensor([0.016, 0.002, 0.0])).tolist()), 0.01),)
    q = torch.zeros(1, 9, dtype=torch.float64)
    tip = prior_shape(q, SPEC).tip
    obs = Observation(tip=tip, points=None, actions=q, time=0.0, obstacles=obst)
    goal = tip.unsqueeze(1)
    plain = JacobianPolicy(SPEC).act(obs, goal)
    avoid = JacobianPolicy(SPEC, avoid=True, avoid_gain=0.002).act(obs, goal)
    assert torch.allclose(plain, q, atol=1e-12)  # on target: the tip law does nothing
    moved = prior_shape(avoid, SPEC)
    before = clearance(prior_shape(q, SPEC).points.numpy(), obst, SPEC.body_radius).min()
    after = clearance(moved.points.numpy(), obst, SPEC.body_radius).min()
    assert after > before + 1e-4  # the body moved away ...
    assert float((moved.tip - tip).norm()) < 0.2 * float(
        (moved.points - prior_shape(q, SPEC).points).norm(dim=-1).max()
    )
    with pytest.raises(ValueError, match="feedback"):
        JacobianPolicy(SPEC, avoid=True, feedback=False)


def test_obstacle_training_runs_and_ships_a_loadable_policy(tmp_path):
    from tdcr_lib import load_pretrained
    from tdcr_lib.control.control_obstacle import ObstacleDraw, train_obstacle_control_node
    from tdcr_lib.learning.checkpoint import load_checkpoint
    from tdcr_lib.pretrained import model_from_checkpoint

    sn = load_pretrained("shape_node", n_segments=3)
    cfg = ObstacleTrainConfig(
        iterations=2, batch_size=8, n_pool=32, n_val=8, eval_every=1, rollout=2, payload_poses=256
    )
    assert cfg.speed_range == (0.005, 0.14) and cfg.payload_range == (0.0, 0.02)  # the lab recipe's episodes
    path = tmp_path / "obst.pt"
    policy, hist = train_obstacle_control_node(sn, cfg, progress=False, checkpoint=path)
    assert len(hist["val_rmse_mm"]) == 2 and all(np.isfinite(hist["loss"]))
    back = model_from_checkpoint(load_checkpoint(path, "control_node"))
    assert back.config.variant == "obstacle" and back.latency == 1
    start = load_pretrained("control_node", n_segments=3, variant="lab")  # it starts from the shipped lab policy
    assert back.checkpoint_metadata["init_policy_sha256"] == start.checkpoint_metadata["weights_sha256"]
    assert back.checkpoint_metadata["obstacle_history"]["val_colliding_episodes"] == hist["val_colliding_episodes"]
    assert back.checkpoint_metadata["payload_response"]["effect_max_mm"] > 5.0  # the payload model was fitted and used
    # the draws: obstacles on the body, off the reference by the configured clearance
    from tdcr_lib.control.control_lab import target_curves

    pool, acts = target_curves(sn, 16, 40, dt=0.1, gen=torch.Generator().manual_seed(1), return_actions=True)
    rows = ObstacleDraw(sn, replace_cfg(cfg), pool, acts)(torch.arange(16), torch.Generator().manual_seed(2))
    real = rows[:, 0, 0] < 1.0
    assert rows.shape == (16, 1, 6) and bool(real.any())
    ref_clear = signed_distance(pool, rows.to(pool.dtype)).amin((1, 2)) - SPEC.body_radius
    assert bool((ref_clear[real] >= cfg.reference_clearance - 1e-9).all())
    # the share on the reference: the target passes through the obstacle
    rows = ObstacleDraw(sn, replace_cfg(cfg, through_fraction=1.0), pool, acts)(
        torch.arange(16), torch.Generator().manual_seed(2)
    )
    assert bool((signed_distance(pool, rows.to(pool.dtype)).amin((1, 2)) < 0).all())


def test_a_plant_told_obstacle_policy_fine_tunes_from_a_plant_told_lab_policy_and_deploys(tmp_path):
    """The obstacle training starts from a lab policy told its plant (widened, its plant columns
    kept), runs part of its episodes on the quasi-static plant, and the obstacle study deploys
    the checkpoint told the lag it identifies on each regime's robot: about tau / dt = 1.5 and
    latency 1 in the lab regime, (0, 0) on the paper's robot."""
    from tdcr_lib import Regime, load_pretrained
    from tdcr_lib.control.control_obstacle import obstacle_policy_config, train_obstacle_control_node
    from tdcr_lib.experiments.obstacle_study import _policy

    sn = load_pretrained("shape_node", n_segments=3)
    lab = ControlNODE(SPEC, lab_policy_config(plant_input=True), seed=1)
    cfg = ObstacleTrainConfig(
        iterations=2,
        batch_size=8,
        n_pool=32,
        n_val=8,
        eval_every=1,
        rollout=2,
        payload_poses=256,
        quasi_static_fraction=0.5,
        model=obstacle_policy_config(plant_input=True),
    )
    path = tmp_path / "obst_plant.pt"
    _, hist = train_obstacle_control_node(sn, cfg, init_policy=lab, progress=False, checkpoint=path)
    assert len(hist["val_rmse_mm"]) == 2 and all(np.isfinite(hist["loss"]))
    engine = sn.inference_engine()
    on_lab = _policy(SPEC, engine, Regime.lab(), "obstacle", path)
    assert on_lab.config.plant_input and on_lab.plant[1] == 1.0
    assert on_lab.plant[0] == pytest.approx(Regime.lab().servo_tau / Regime.lab().dt, abs=0.1)
    assert _policy(SPEC, engine, Regime.paper(), "obstacle", path).plant == (0.0, 0.0)
    with pytest.raises(ValueError, match="plant_input"):  # a lab policy not told its plant does not widen into it
        train_obstacle_control_node(sn, cfg, init_policy=ControlNODE(SPEC, lab_policy_config()), progress=False)


def replace_cfg(cfg, **kw):
    from dataclasses import replace

    return replace(cfg, obstacle_fraction=1.0, episode_steps=30, **{"through_fraction": 0.0, **kw})


def test_twin_draws_its_obstacles_and_takes_them_out_of_a_shared_scene():
    pytest.importorskip("pybullet")
    from tdcr_lib.robots.sim import TwinRobot, TwinScene

    scene = TwinScene(SPEC)
    try:
        obst = (Sphere((0.03, 0.0, 0.08), 0.01), Cylinder((-0.03, 0.0), 0.006, z_max=0.06))
        twin = TwinRobot(SPEC, scene=scene, obstacles=obst)
        assert len(scene._obstacles) == 2 and twin.reset().obstacles == obst
        twin.close()
        assert scene._obstacles == []
    finally:
        scene.close()


def test_evaluate_draws_starts_clear_of_the_obstacles():
    from tdcr_lib import study

    straight = prior_shape(torch.zeros(1, 9, dtype=torch.float64), SPEC).points[0].numpy()
    ref = np.tile(straight[-1], (3, 1))
    near = (Sphere(tuple(straight[15] + [0.02, 0, 0]), 0.008),)  # 3 mm from the straight body: some starts hit it
    make = lambda b, s: SimRobot(SPEC, batch=b, seed=s, obstacles=near)  # noqa: E731
    ev = study.evaluate(
        {"hold": _Hold()},
        {"here": ref},
        make,
        spec=SPEC,
        n_runs=4,
        seed=0,
        settle_s=0.0,
        progress=False,
        obstacles=near,
    )
    start = ev.cell("hold", "here").results[0].start_clearance
    assert (start >= 0.005).all() and ev.cell("hold", "here").start_collisions == 0
    on_axis = (Sphere(tuple(straight[15]), 0.01),)
    with pytest.raises(RuntimeError, match="no start state"):
        study.evaluate(
            {"hold": _Hold()},
            {"here": ref},
            make,
            spec=SPEC,
            n_runs=2,
            seed=0,
            settle_s=0.0,
            progress=False,
            obstacles=on_axis,
            start_fraction=0.01,
        )


def test_train_cli_overrides_name_bad_keys_and_values():
    from tdcr_lib.__main__ import train_overrides

    cfg = train_overrides(ObstacleTrainConfig(), ["clear_weight=30", "clearance_far=0.05", "iterations=5"])
    assert (cfg.clear_weight, cfg.model.clearance_far, cfg.iterations) == (30.0, 0.05, 5)
    assert cfg.model.variant == "obstacle" and cfg.model.clearance_input == "proximity"
    for bad, match in (("magic=1", "'magic' is not a numeric field"), ("clear_weight=abc", "clear_weight=abc")):
        with pytest.raises(SystemExit, match=match):
            train_overrides(ObstacleTrainConfig(), [bad])
    with pytest.raises(SystemExit, match="contact_margin 0.5"):
        train_overrides(ObstacleTrainConfig(), ["contact_margin=0.5"])


def test_train_cli_runs_the_overrides_through_python_m():
    """``python -m tdcr_lib train control_node --variant obstacle`` reaches the overrides (as the
    README runs it, where a helper defined below the entry point would not exist yet)."""
    import subprocess
    import sys

    base = [sys.executable, "-m", "tdcr_lib", "train", "control_node", "--variant", "obstacle", "--set"]
    bad = subprocess.run(base + ["magic=1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "'magic' is not a numeric field" in bad.stderr, bad.stderr[-500:]
    no_out = subprocess.run(base + ["clear_weight=30"], capture_output=True, text=True, timeout=120)
    assert no_out.returncode != 0 and "give --out" in no_out.stderr, no_out.stderr[-500:]
    # a repeated --set adds to the first: the bad field in the first one is still read
    twice = subprocess.run(base + ["magic=1", "--set", "clear_weight=30"], capture_output=True, text=True, timeout=120)
    assert twice.returncode != 0 and "'magic' is not a numeric field" in twice.stderr, twice.stderr[-500:]


def test_place_obstacle_moves_an_obstacle_into_every_run_and_keeps_it_off_the_reference():
    from tdcr_lib.experiments.obstacle_study import place_obstacle

    # two runs of a straight vertical body at x = 0 and x = 2 mm; the reference at the top, 60 mm over
    z = np.linspace(0.0, 0.12, 25)
    body = np.stack([np.stack([np.full_like(z, x), np.zeros_like(z), z], -1) for x in (0.0, 0.002)])
    bodies = np.repeat(body[:, None], 3, axis=1)  # (R=2, T=3, N, 3)
    ref = np.array([[0.06, 0.0, 0.12]] * 3)
    far = Sphere((0.03, 0.0, 0.05), 0.008)  # 30 mm from the axis: the body misses it by 13 mm
    moved, move, runs = place_obstacle(far, bodies, ref, 0.009, depth=0.0035, reach=0.02, step=0.001)
    assert bool((runs <= -0.0035).all()) and runs.shape == (2,)
    assert float(moved.distance(ref).min()) - 0.009 >= 0.025
    # the smallest such move on the 1 mm grid: 17 mm straight at the body (the run at x = 0 needs
    # the centre within 8 + 9 - 3.5 = 13.5 mm of its axis)
    assert np.allclose(move, [-0.017, 0.0, 0.0]), move
    # a body leaning toward +x (x = z / 4) and a post beside its top, 10 mm clear of it
    lean = np.stack([z / 4, np.zeros_like(z), z], -1)[None, None].repeat(3, axis=1)  # (1, 3, N, 3)
    post = Cylinder((0.05, 0.0), 0.006, z_max=0.10)
    moved, move, runs = place_obstacle(post, lean, ref + [0.0, 0.1, 0.0], 0.009, depth=0.002)
    assert isinstance(moved, Cylinder) and moved.z_min == 0.0  # a post moves its top, its foot stays
    assert float(runs.max()) <= -0.002 and float(np.hypot(*moved.center_xy)) - 0.015 >= 0.010  # the base keeps 10 mm
    # beside a straight body a post stands as near the fixed base (the bodies' first point) as the body
    with pytest.raises(ValueError, match="the base 10 mm"):
        place_obstacle(Cylinder((0.03, 0.0), 0.006, z_max=0.05), bodies, ref, 0.009, depth=0.002)
    with pytest.raises(ValueError, match="no move"):
        place_obstacle(far, bodies, ref, 0.009, depth=0.004, reach=0.005)
    with pytest.raises(ValueError, match="bodies must be"):
        place_obstacle(far, bodies[0], ref, 0.009)
    bad = bodies.copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        place_obstacle(far, bad, ref, 0.009)


def test_obstacles_move_about_the_robots_axis():
    """``moved``: turned about z, then shifted; a post's foot stays on its base."""
    s = Sphere((0.03, 0.0, 0.07), 0.01).moved((0.001, 0.002, -0.004), turn=np.pi / 2)
    assert np.allclose(s.center, (0.001, 0.032, 0.066)) and s.radius == 0.01
    p = Cylinder((0.0, -0.02), 0.006, z_max=0.076).moved((0.0, 0.0, 0.005), turn=np.pi)
    assert np.allclose(p.center_xy, (0.0, 0.02)) and p.z_min == 0.0 and np.isclose(p.z_max, 0.081)
    assert Sphere((0.01, 0.02, 0.03), 0.005).moved() == Sphere((0.01, 0.02, 0.03), 0.005)


def test_wins_says_who_collides_in_the_paper_regime():
    """The "which approach wins where" text names a controller that collides instead of saying
    that both keep clear (the paper-regime line once said so beside 19 collision steps)."""
    from types import SimpleNamespace

    from tdcr_lib.experiments import obstacle_study as obs

    def ev(c_coll, d_coll, c_rmse=2.0, d_rmse=0.2):
        cells = {
            obs.CLEARANCE: SimpleNamespace(mean_rmse=c_rmse, min_clearance=-6.8 if c_coll else 10.0, collisions=c_coll),
            obs.AVOIDING: SimpleNamespace(mean_rmse=d_rmse, min_clearance=10.5, collisions=d_coll),
        }
        return SimpleNamespace(trajectories=["circle"], controllers=list(cells), cell=lambda c, t: cells[c])

    lab = {"circle_above": ev(0, 0, 0.5, 0.54)}
    text = obs.wins(lab, {"circle_above": ev(19, 0), "square_post": ev(0, 0)})
    assert "tracking won by the clearance policy (0.500 vs 0.540 mm)" in text
    assert "the clearance policy collides in Circle above a sphere; the Jacobian collides nowhere (19 and 0" in text
    assert "both keep clear" not in text
    assert "both keep clear (0 and 0 collision steps)" in obs.wins(lab, {"circle_above": ev(0, 0)})
