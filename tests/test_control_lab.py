"""The lab Control-NODE: its inputs, its training plant, its training signal, checkpoints and
the closed-loop interface on the lab-regime robot."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from tdcr_lib import Regime, RobotSpec, ShapeNODE
from tdcr_lib import trajectories as tr
from tdcr_lib.control.control_lab import (
    REMOVED_AT,
    LabEpisodes,
    LabTrainConfig,
    lab_policy_config,
    target_curves,
    train_lab_control_node,
)
from tdcr_lib.control.control_node import ControlNODE, ControlNODEConfig, prior_dls_steps
from tdcr_lib.control.controllers import JacobianPolicy
from tdcr_lib.control.tracking import track
from tdcr_lib.learning.checkpoint import load_checkpoint
from tdcr_lib.pretrained import model_from_checkpoint
from tdcr_lib.robots.robot import Observation, SimRobot
from tdcr_lib.rods.prior import prior_closed_form

SPEC = RobotSpec.paper(3)
B = torch.as_tensor(SPEC.action_bounds, dtype=torch.float64)


@pytest.fixture(scope="module")
def prior_model():
    return ShapeNODE(SPEC, solver="lie_euler")  # untrained = the prior


def test_config_validation_names_the_bad_value():
    with pytest.raises(ValueError, match="variant must be 'paper', 'lab' or 'obstacle', got 'lba'"):
        ControlNODEConfig(variant="lba")
    with pytest.raises(ValueError, match="needs a lab-variant policy"):
        LabTrainConfig(model=ControlNODEConfig())
    with pytest.raises(ValueError, match="tau_range"):
        LabTrainConfig(tau_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="frame_loss"):
        LabTrainConfig(frame_loss=1.0)


def test_prior_dls_steps_match_the_jacobian_controller():
    gen = torch.Generator().manual_seed(0)
    q = (torch.rand(3, 9, generator=gen, dtype=torch.float64) * 2 - 1) * B * 0.5
    err = 0.003 * torch.randn(3, 2, 3, generator=gen, dtype=torch.float64)
    got = prior_dls_steps(q, err, SPEC)
    ref = JacobianPolicy(SPEC, lambda a: prior_closed_form(a, SPEC))
    _, jac = ref._tip_and_jacobian(q)
    for j in range(2):
        np.testing.assert_allclose(got[:, j].numpy(), ref._solve(jac, err[:, j]).numpy(), rtol=1e-5, atol=1e-9)
    # at the bounds the stencil stays inside them (no error), and the step is finite
    assert torch.isfinite(prior_dls_steps(B.expand(2, -1).clone(), err[:2], SPEC)).all()


def test_lab_step_keeps_commands_in_bounds_and_checks_the_preview():
    cfg = lab_policy_config(hidden=(32, 32))
    policy = ControlNODE(SPEC, cfg, dtype=torch.float64, seed=1)
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(20.0)  # saturate the outputs
    n = 4
    q = (B * 0.99).expand(n, -1)
    args = dict(
        shape_in=torch.zeros(n, 30, dtype=torch.float64),
        tip_model=torch.zeros(n, 3, dtype=torch.float64),
        bias=torch.zeros(n, 3, dtype=torch.float64),
        seen=torch.ones(n, 1, dtype=torch.float64),
        q=q,
        command=q.clone(),
        z=torch.zeros(n, cfg.n_aug, dtype=torch.float64),
    )
    c, z = policy.step_lab(preview=0.01 * torch.randn(n, cfg.horizon, 3, dtype=torch.float64), **args)
    assert (c.abs() <= B + 1e-15).all() and ((c - q).abs() <= cfg.rate * B + 1e-12).all()
    assert z.shape == (n, cfg.n_aug) and (z.abs() <= 1).all()
    with pytest.raises(ValueError, match=f"takes {cfg.horizon} preview targets, got 2"):
        policy.step_lab(preview=torch.zeros(n, 2, 3, dtype=torch.float64), **args)


def test_target_curves_are_reachable_and_at_the_drawn_speeds(prior_model):
    gen = torch.Generator().manual_seed(0)
    curves = target_curves(prior_model, 32, 60, dt=0.1, speed_range=(0.01, 0.02), gen=gen)
    assert curves.shape == (32, 60, 3) and torch.isfinite(curves).all()
    speed = (curves[:, 1:] - curves[:, :-1]).norm(dim=-1) / 0.1
    # arc-length re-timing: every step moves at the drawn speed (chords a little shorter on bends)
    assert 0.008 < float(speed.median()) < 0.021 and float(speed.max()) < 0.0205
    # reachable: every point is the model's tip at some action within the bounds, so it lies in its workspace
    assert float(curves[..., 2].min()) > -0.05 and float(curves.norm(dim=-1).max()) < SPEC.n_segments * (
        SPEC.l0 + SPEC.extension_bound
    )


def test_paused_curves_stop_and_go_on_at_full_speed(prior_model):
    """``pause_fraction``: those curves hold still for 3-10 periods at a time and move again at the
    drawn speed, the others are untouched; the default is the shipped recipe's fraction."""
    from tdcr_lib.control.control_lab import paused_clock

    clock = paused_clock(64, 120, 0.5, (3, 10), gen=torch.Generator().manual_seed(1))
    steps = torch.diff(clock, dim=1)
    assert clock[:, 0].eq(0).all() and ((steps == 0) | (steps == 1)).all()
    stopped = (steps == 0).any(1)
    assert 16 < int(stopped.sum()) < 48  # about half the curves
    assert (clock[~stopped] == torch.arange(120.0)).all()
    for row in steps[stopped]:  # every stop lasts at least 3 periods (overlaps merge; the curve's end cuts one)
        value, count = torch.unique_consecutive(row, return_counts=True)
        held = count[value == 0][: -1 if row[-1] == 0 else None]
        assert (held >= 3).all()
    with pytest.raises(ValueError, match="pause fraction"):
        paused_clock(4, 20, 0.0, (3, 10), gen=torch.Generator())
    with pytest.raises(ValueError, match="pause_fraction"):
        LabTrainConfig(pause_fraction=1.5)

    def curves(fraction, seed=0):
        gen = torch.Generator().manual_seed(seed)
        out = target_curves(prior_model, 16, 60, dt=0.1, speed_range=(0.01, 0.02), gen=gen, pause_fraction=fraction)
        return out, gen.initial_seed(), torch.rand(1, generator=gen)

    plain, _, after = curves(0.0)
    default = target_curves(prior_model, 16, 60, dt=0.1, speed_range=(0.01, 0.02), gen=torch.Generator().manual_seed(0))
    assert torch.equal(curves(LabTrainConfig().pause_fraction)[0], default)  # the default is the shipped recipe's
    assert not torch.equal(plain, default)
    paused, _, after_paused = curves(1.0)
    assert not torch.equal(after, after_paused)  # the pauses were drawn from the same stream
    speed = (paused[:, 1:] - paused[:, :-1]).norm(dim=-1) / 0.1
    assert float((speed < 1e-9).float().mean()) > 0.1  # held periods
    moving = speed[speed > 1e-9]
    assert 0.008 < float(moving.median()) < 0.021  # and the rest at the drawn speed, from the first period on


def test_training_plant_applies_the_servo_limits_and_restarts_episodes(prior_model):
    cfg = LabTrainConfig(
        batch_size=8, episode_steps=12, hold_steps=(2, 2), n_pool=8, model=lab_policy_config(hidden=(16, 16))
    )
    policy = ControlNODE(SPEC, cfg.model)
    gen = torch.Generator().manual_seed(0)
    pool = target_curves(prior_model, 8, 20, dt=cfg.dt, gen=gen)
    ep = LabEpisodes(policy, prior_model, cfg, pool, gen, 8, stagger=False)
    for _ in range(3):
        q = ep.state["q"].clone()
        ep.step()
        assert ((ep.state["q"] - q).abs() <= ep.vmax + 1e-8).all()  # the datasheet speed limit per period (float32)
        # the tendon play operator: the rod within half the drawn backlash of the encoders
        gap = (ep.state["rod"] - ep.state["q"]).abs()[:, ep.tendon]
        assert (gap <= ep.state["play"] / 2 + 1e-8).all()
    ep.state["t"][:] = 14
    ep.detach()
    assert (ep.state["t"] == 0).all() and not ep.state["q"].requires_grad


def test_the_motion_is_weighted_from_its_first_period(prior_model):
    """The hold (the approach from a random start) at ``hold_weight``, every period of the motion
    at 1, from its first: the tables score the motion from its first period too."""
    gen = torch.Generator().manual_seed(0)
    pool = target_curves(prior_model, 4, 20, dt=0.1, gen=gen)
    cfg = LabTrainConfig(
        batch_size=4, episode_steps=12, hold_steps=(3, 3), n_pool=4, model=lab_policy_config(hidden=(16, 16))
    )
    ep = LabEpisodes(ControlNODE(SPEC, cfg.model), prior_model, cfg, pool, gen, 4, stagger=False)
    seen = []
    for t in range(7):  # hold for 3 periods, then the motion
        ep.state["t"][:] = t
        w, scored = ep.weights()
        assert bool(scored[0]) == (t >= 3)
        seen.append(float(w[0]))
    assert seen == pytest.approx([cfg.hold_weight] * 3 + [1.0] * 4)


def test_train_cli_overrides_the_lab_recipe():
    from tdcr_lib.__main__ import train_overrides
    from tdcr_lib.control.control_obstacle import ObstacleTrainConfig

    cfg = train_overrides(LabTrainConfig(), ["pause_fraction=0.5", "hold_weight=0.2", "iterations=7"])
    assert (cfg.pause_fraction, cfg.hold_weight, cfg.iterations) == (0.5, 0.2, 7) and cfg.model.variant == "lab"
    with pytest.raises(SystemExit, match="'clearance_far' is not a numeric field"):  # an obstacle-policy key
        train_overrides(LabTrainConfig(), ["clearance_far=0.05"])
    with pytest.raises(SystemExit, match=r"pause_fraction must be in \[0, 1\], got 2.0"):
        train_overrides(LabTrainConfig(), ["pause_fraction=2"])
    ranged = train_overrides(LabTrainConfig(), ["speed_range=0.005,0.07", "hold_steps=30,40"])  # KEY=LO,HI
    assert ranged.speed_range == (0.005, 0.07) and ranged.hold_steps == (30, 40)
    assert type(ranged.hold_steps[0]) is int
    with pytest.raises(SystemExit, match="speed_range is a range, give speed_range=LO,HI"):
        train_overrides(LabTrainConfig(), ["speed_range=0.07"])
    with pytest.raises(SystemExit, match="tau_range must be 0 < lo <= hi"):
        train_overrides(LabTrainConfig(), ["tau_range=1.2,0.8"])
    mixed = train_overrides(LabTrainConfig(), ["quasi_static_fraction=0.25"])  # the mixed plant: told its plant
    assert mixed.quasi_static_fraction == 0.25 and mixed.model.plant_input
    for cfg, key in ((LabTrainConfig(), "start_weight"), (ObstacleTrainConfig(), "ema_decay")):  # removed options
        with pytest.raises(SystemExit, match=f"'{key}' was removed after commit {REMOVED_AT}.*check out {REMOVED_AT}"):
            train_overrides(cfg, [f"{key}=2"])
        with pytest.raises(TypeError, match=key):
            type(cfg)(**{key: 2})
    from tdcr_lib.control.control_lab import removed_at

    with pytest.raises(SystemExit, match="'episode_norm' was removed after commit e72f147.*check out e72f147"):
        train_overrides(LabTrainConfig(), ["episode_norm=0.0002"])  # removed later than the others
    assert removed_at("episode_norm") == "e72f147" and removed_at("start_weight") == REMOVED_AT


def test_training_learns_to_track_and_checkpoints(prior_model, tmp_path):
    cfg = LabTrainConfig(
        iterations=40,
        batch_size=32,
        rollout=4,
        lr=3e-3,
        eval_every=20,
        n_pool=32,
        n_val=4,
        episode_steps=30,
        hold_steps=(5, 10),
        payload_poses=64,
        model=lab_policy_config(hidden=(64, 64)),
    )
    from tdcr_lib.control.control_lab import validate_lab

    untrained = ControlNODE(SPEC, cfg.model, seed=cfg.seed)
    val_pool = target_curves(
        prior_model, 4, cfg.episode_steps + cfg.model.horizon + 1, dt=cfg.dt, gen=torch.Generator().manual_seed(30_000)
    )
    before = validate_lab(untrained, prior_model, cfg, val_pool)
    policy, hist = train_lab_control_node(prior_model, cfg, progress=False, checkpoint=tmp_path / "lab.pt")
    assert hist["iteration"] == [20, 40]
    assert hist["best_val_tip_error_mm"] < 0.5 * before  # the untrained policy barely moves: tens of mm
    record = load_checkpoint(tmp_path / "lab.pt", "control_node")
    again = model_from_checkpoint(record)
    assert again.config.variant == "lab" and again.latency == 1
    assert record["train_config"]["tau_nominal"] == 0.15 and "validation" in record
    assert all(torch.equal(a, b) for a, b in zip(again.parameters(), policy.parameters()))
    # closed loop on the lab-regime truth robot, through track(), lost frames included
    again.shape_model = prior_model
    robot = SimRobot(SPEC, regime=Regime.lab().replace(frame_loss=0.3), batch=2, seed=3)
    res = track(again, robot, tr.circle(12), settle=5)
    assert res.held_steps > 0 and np.isfinite(res.tips).all() and res.actions.shape == (2, 12, 9)


def test_lab_act_pairs_the_late_frame_with_the_old_encoders():
    policy = ControlNODE(SPEC, lab_policy_config(hidden=(8, 8)), dtype=torch.float64)
    seen = []
    policy.shape_model = lambda q: prior_closed_form(q, SPEC)
    orig = policy.step_lab

    def spy(shape_in, tip_model, bias, flag, preview, q, command, z, obstacles=None, plant=None):
        seen.append((bias.clone(), flag.clone()))
        return orig(shape_in, tip_model, bias, flag, preview, q, command, z, obstacles, plant)

    policy.step_lab = spy
    q0 = torch.zeros(1, 9, dtype=torch.float64)
    q1 = q0.clone()
    q1[0, 1] = 0.004
    tip0 = prior_closed_form(q0, SPEC).tip
    window = torch.zeros(1, policy.config.horizon, 3, dtype=torch.float64)
    policy.act(Observation(tip=tip0, points=None, actions=q0, time=0.0), window)
    # the next frame still shows the robot at q0 (one period late): the bias stays zero
    policy.act(Observation(tip=tip0 + 0.001, points=None, actions=q1, time=0.1), window)
    np.testing.assert_allclose(seen[1][0].numpy(), np.full((1, 3), 0.001), atol=1e-12)
    # a lost frame: the bias is held and the policy is told
    cmd = policy.skip(Observation(tip=None, points=None, actions=q1, time=0.2), window)
    assert cmd.shape == (1, 9) and float(seen[2][1]) == 0.0
    np.testing.assert_allclose(seen[2][0].numpy(), seen[1][0].numpy())
    with pytest.raises(ValueError, match="no tip position"):
        policy.act(Observation(tip=None, points=None, actions=q1, time=0.2), window)


def test_the_payload_calibration_and_its_effect_on_the_training_plant(prior_model):
    """The payload response fitted to truth solves with and without 20 g (a lab's calibration
    with a weight) predicts held-out poses far better than assuming no effect, and each episode's
    true tip is the model's tip moved by its offset plus its payload's share of the response."""
    from tdcr_lib.control.control_lab import fit_payload_response

    response, stats = fit_payload_response(SPEC, mass=0.02, poses=1024, steps=1500, seed=0, dtype=prior_model.dtype)
    assert stats["median_mm"] < 0.25 * stats["effect_median_mm"], stats  # 1.5 of 10.7 mm (8192 poses: 0.7)
    assert stats["effect_max_mm"] > 5.0  # 20 g moves this robot's tip by millimetres to centimetres
    with pytest.raises(ValueError, match="payload calibration"):
        fit_payload_response(SPEC, poses=4)
    cfg = LabTrainConfig(
        payload_range=(0.0, 0.02),
        batch_size=6,
        episode_steps=12,
        hold_steps=(2, 2),
        n_pool=8,
        model=lab_policy_config(hidden=(16, 16)),
    )
    gen = torch.Generator().manual_seed(0)
    pool = target_curves(prior_model, 8, 20, dt=cfg.dt, gen=gen)
    ep = LabEpisodes(ControlNODE(SPEC, cfg.model), prior_model, cfg, pool, gen, 6, stagger=False, payload=response)
    mass = ep.state["mass"]
    assert mass.shape == (6, 1) and (mass >= 0).all() and (mass <= 1).all()
    ep.step()
    with torch.no_grad():
        expect = prior_model(ep.state["rod"]).tip + ep.state["offset"] + mass * response(ep.state["rod"])
    assert torch.allclose(ep.state["true"][-1], expect)
    off = LabEpisodes(
        ControlNODE(SPEC, cfg.model),
        prior_model,
        replace(cfg, payload_range=(0.0, 0.0)),
        pool,
        gen,
        6,
        stagger=False,
        payload=response,
    )
    assert off.payload is None  # (0, 0): no payload model


def test_each_ablation_removes_one_ingredient_and_names_where_it_acts():
    from tdcr_lib.control.control_lab import ABLATION_METRIC, ABLATIONS, ablation_config
    from tdcr_lib.experiments.control_study import RECIPE_COLUMN

    full = LabTrainConfig()
    assert set(ABLATION_METRIC) == set(ABLATIONS) and set(ABLATION_METRIC.values()) <= set(RECIPE_COLUMN)
    assert ablation_config("none") == full
    changed = {}
    for name in ABLATIONS:
        cfg = ablation_config(name)
        diff = {k for k, v in cfg.to_dict().items() if v != full.to_dict()[k]}
        diff |= {f"model.{k}" for k, v in cfg.model.to_dict().items() if v != full.model.to_dict()[k]}
        changed[name] = diff - {"model"}
    assert changed == {
        "no_preview": {"model.horizon"},
        "no_actuation": {"actuation"},
        "no_prior_steps": {"model.prior_steps"},
        "first_speeds": {"speed_range"},
        "sag_offset": {"payload_range", "offset_sag"},
    }
    assert ablation_config("first_speeds").speed_range == (0.005, 0.07)
    assert ablation_config("sag_offset").payload_range == (0.0, 0.0) and ablation_config("sag_offset").offset_sag > 0
    with pytest.raises(ValueError, match="unknown ablation"):
        ablation_config("no_such_thing")


def test_lab_candidates_score_the_shipped_policy_as_notebook_03_does():
    """``python -m tdcr_lib lab-candidates shipped`` gives notebook 03's 10 s cells of the shipped
    lab policy (its committed table, the same seeds), so candidates scored with it compare."""
    import csv

    from tdcr_lib import load_pretrained
    from tdcr_lib.experiments.control_study import score_lab_candidates
    from tdcr_lib.report import repo_root

    table = score_lab_candidates(SPEC, load_pretrained("shape_node", n_segments=3), Regime.lab(), ["shipped"])
    row = [line for line in table.splitlines() if line.startswith("| shipped |")]
    assert len(row) == 1
    cells = [c.strip() for c in row[0].strip("|").split("|")][1:5]
    with open(repo_root() / "figures" / "table_trajectory_tracking_lab.csv") as f:
        ours = {r["trajectory"]: r for r in csv.DictReader(f) if r["controller"] == "Control-NODE (lab)"}
    for cell, t in zip(cells, ("circle", "square", "s_shape", "ellipse")):
        assert cell == f"{float(ours[t]['mean_rmse_mm']):.3f} / {float(ours[t]['max_error_mm']):.2f}", (t, cell)
    late = float(row[0].strip("|").split("|")[-1])  # the max error after the start of the motion
    assert "10 s max after the first 1 s" in table and late <= max(float(ours[t]["max_error_mm"]) for t in ours)
    with pytest.raises(Exception, match="nothing.pt"):
        score_lab_candidates(SPEC, load_pretrained("shape_node", n_segments=3), Regime.lab(), ["nothing.pt"])


def test_lab_selection_set_scores_candidates_against_the_targets():
    """``lab-candidates --selection``: the candidates (a residual policy among them, told the band
    a reversal test finds) beside the classical rows tuned on the selection seeds, and the two
    backlash-inverse rows (frames as measured, through the model) last; each row's 'targets met'
    agreeing with its own numbers (0.7, 1.0 and 3 mm per trajectory, 5 mm at the fast period,
    1.25 for the payload); the set's seeds are none of notebook 03's."""
    from tdcr_lib import load_pretrained
    from tdcr_lib.experiments.control_study import (
        BACKLASH_INVERSE,
        OFFSET_INVERSE,
        SELECTION_SEED,
        lab_selection_set,
    )
    from tdcr_lib.experiments.study import LAB_POLICY_TARGETS as lim
    from tdcr_lib.learning.checkpoint import pretrained_path

    assert SELECTION_SEED >= 1000  # notebook 03 uses 0, 5, 100 and 200
    residual = str(pretrained_path("control_node", n_segments=3, variant="lab_residual"))
    table = lab_selection_set(
        SPEC,
        load_pretrained("shape_node", n_segments=3),
        Regime.lab(),
        ["shipped", residual],
        n_runs=1,
        n_tune_runs=1,
        gains=(1.0,),
        helix_runs=1,
        period=3.0,
        fast_period=2.0,
        inverse_gains=(0.3,),
        progress=False,
    )
    lines = table.splitlines()
    assert "targets met" in lines[0] and len(lines) == 6
    names = []
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        names.append(cells[0])
        per = [[float(x) for x in c.split(" / ")] for c in cells[1:5]]
        assert all(np.isfinite(v).all() and min(v) > 0 for v in per)
        fast_max, ratio = float(cells[9]), float(cells[11])
        light, heavy = (float(x) for x in cells[10].split(" / "))
        assert ratio == pytest.approx(heavy / light, abs=2e-3)
        met = sum(u <= lim["to_uncompensated"] for u, _, _ in per)
        met += sum(r <= lim["to_compensated"] for _, r, _ in per)
        met += sum(m <= lim["max_error_mm"] for _, _, m in per)
        met += (fast_max <= lim["fast_max_error_mm"]) + (ratio <= lim["payload_ratio"])
        assert cells[12] == f"{met} of 14"
        assert float(cells[5]) == pytest.approx(max(u for u, _, _ in per), abs=1e-3)
    assert names == ["shipped", residual, f"{BACKLASH_INVERSE}, K = 0.3", f"{OFFSET_INVERSE}, K = 0.3"]


def test_attach_sets_the_shape_model_and_the_regimes_latency():
    """``ControlNODE.attach``: the policy acts through the given model with the regime's latency
    (1 period on the lab rig, 0 on the quasi-static robot) and is returned for chaining."""
    policy = ControlNODE(SPEC, lab_policy_config())
    engine = object()
    assert policy.attach(engine, Regime.paper()) is policy
    assert policy.shape_model is engine and policy.latency == Regime.paper().latency == 0
    assert policy.attach(engine, Regime.lab()).latency == Regime.lab().latency == 1


def test_a_policy_told_its_plant_gets_it_from_attach_and_refuses_without():
    """``plant_input``: the policy takes ``(tau / dt, latency)``, the identified lag over the
    period and the camera latency, set by ``attach`` from the regime (``(0, 0)`` on the paper's
    quasi-static robot); without it, or with a bad lag or a wrong shape, a clear error."""
    from tdcr_lib.robots.robot import SimRobot

    policy = ControlNODE(SPEC, lab_policy_config(hidden=(16, 16), plant_input=True), dtype=torch.float64)
    plain = ControlNODE(SPEC, lab_policy_config(hidden=(16, 16)), dtype=torch.float64)
    assert policy.layers[0].in_features == plain.layers[0].in_features + 2
    with pytest.raises(ValueError, match="servo_tau=s >= 0\\), got None"):
        policy.attach(object(), Regime.lab())
    with pytest.raises(ValueError, match="got nan"):
        policy.attach(object(), Regime.lab(), servo_tau=float("nan"))
    assert policy.attach(object(), Regime.lab(), servo_tau=0.15).plant == pytest.approx((1.5, 1.0))
    assert policy.attach(object(), Regime.paper(), servo_tau=0.0).plant == (0.0, 0.0)
    assert plain.attach(object(), Regime.lab()).plant is None  # the shipped kind is told nothing
    n = 2
    args = dict(
        shape_in=torch.zeros(n, 30, dtype=torch.float64),
        tip_model=torch.zeros(n, 3, dtype=torch.float64),
        bias=torch.zeros(n, 3, dtype=torch.float64),
        seen=torch.ones(n, 1, dtype=torch.float64),
        preview=torch.zeros(n, 5, 3, dtype=torch.float64),
        q=torch.zeros(n, 9, dtype=torch.float64),
        command=torch.zeros(n, 9, dtype=torch.float64),
        z=torch.zeros(n, 8, dtype=torch.float64),
    )
    with pytest.raises(ValueError, match=r"plant \(B, 2\) = \(tau / dt, latency\), got \(2, 3\)"):
        policy.step_lab(**args, plant=torch.zeros(n, 3, dtype=torch.float64))
    lab, _ = policy.step_lab(**args, plant=torch.tensor([[1.5, 1.0]] * n, dtype=torch.float64))
    qs, _ = policy.step_lab(**args, plant=torch.zeros(n, 2, dtype=torch.float64))
    assert not torch.equal(lab, qs)  # the plant is an input the decision depends on
    # closed loop through act(): the features come from attach
    policy.attach(ShapeNODE(SPEC, solver="lie_euler"), Regime.lab(), servo_tau=0.15)
    robot = SimRobot(SPEC, regime=Regime.lab(), batch=2, seed=0)
    res = track(policy, robot, tr.circle(6), settle=2)
    assert np.isfinite(res.tips).all()
    unattached = ControlNODE(SPEC, lab_policy_config(hidden=(16, 16), plant_input=True), dtype=torch.float64)
    with pytest.raises(ValueError, match="told its plant: attach"):
        unattached.inference_engine(ShapeNODE(SPEC, solver="lie_euler"))
    with pytest.raises(ValueError, match="quasi_static_fraction 0.5 needs a policy told its plant"):
        LabTrainConfig(quasi_static_fraction=0.5)
    with pytest.raises(ValueError, match="quasi_static_fraction must be in"):
        LabTrainConfig(quasi_static_fraction=1.5, model=lab_policy_config(plant_input=True))


def test_quasi_static_episodes_reach_the_command_and_see_a_fresh_frame(prior_model):
    """``quasi_static_fraction``: those episodes reach each command within the period (no lag, no
    speed limit, no play) and pair a fresh frame with the fresh encoders; the others keep the
    lab plant (servo law, one-period-old frame); each is told its plant."""
    cfg = LabTrainConfig(
        batch_size=64,
        episode_steps=12,
        hold_steps=(2, 2),
        n_pool=8,
        obs_noise=0.0,
        frame_loss=0.0,
        offset_drift=0.001,  # a moving offset tells a fresh frame from a late one
        payload_range=(0.0, 0.0),
        quasi_static_fraction=0.5,
        model=lab_policy_config(hidden=(16, 16), plant_input=True),
    )
    policy = ControlNODE(SPEC, cfg.model, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    pool = target_curves(prior_model, 8, 20, dt=cfg.dt, gen=gen)
    ep = LabEpisodes(policy, prior_model, cfg, pool, gen, 64, stagger=False)
    qs = ep.state["qs"]
    assert 16 < int(qs.sum()) < 48
    assert (ep.state["plant"][qs] == 0).all() and (ep.state["plant"][~qs] == torch.tensor([1.5, 1.0])).all()
    assert (ep.state["play"][qs] == 0).all()
    for k in range(3):
        true, q = ep.state["true"].clone(), ep.state["q"].clone()
        with torch.no_grad():
            model_now = prior_model(q).tip
            ep.step()
        st = ep.state
        assert torch.allclose(st["q"][qs], st["command"][qs])  # reached within the period
        assert not torch.allclose(st["q"][~qs], st["command"][~qs])  # the servo law lags
        # the bias the policy acted on: the fresh frame less the fresh model tip, or the late pair
        fresh = true[-1] - model_now
        assert torch.allclose(st["bias"][qs], fresh[qs])
        late = true[0] - st["tips"][0]
        assert torch.allclose(st["bias"][~qs], late[~qs])
        if k > 0:  # (the histories start as repeats of the start: one late frame shows the start)
            assert not torch.allclose(st["bias"][~qs], fresh[~qs])
    assert (ep.state["qs"] == qs).all()  # an episode keeps its plant


def test_a_mixed_plant_training_checkpoints_and_scores_in_the_paper_regime(prior_model, tmp_path):
    """A policy trained on both plants keeps ``plant_input`` through its checkpoint, and
    ``paper_selection_set`` (``lab-candidates --selection --paper``) scores it and the shipped
    policy in the paper regime beside the best feedback law and open loop, its 'targets met'
    agreeing with its own numbers (1.1x each, 2 mm)."""
    from tdcr_lib import load_pretrained
    from tdcr_lib.experiments.control_study import paper_selection_set
    from tdcr_lib.experiments.study import LAB_POLICY_TARGETS as lim

    cfg = LabTrainConfig(
        iterations=4,
        batch_size=8,
        rollout=2,
        eval_every=2,
        n_pool=8,
        n_val=4,
        episode_steps=10,
        hold_steps=(2, 3),
        payload_poses=64,
        quasi_static_fraction=0.5,
        model=lab_policy_config(hidden=(16, 16), plant_input=True),
    )
    train_lab_control_node(prior_model, cfg, progress=False, checkpoint=tmp_path / "mixed.pt")
    record = load_checkpoint(tmp_path / "mixed.pt", "control_node")
    assert record["model_config"]["plant_input"] and record["train_config"]["quasi_static_fraction"] == 0.5
    table = paper_selection_set(
        SPEC,
        load_pretrained("shape_node", n_segments=3),
        ["shipped", str(tmp_path / "mixed.pt")],
        n_runs=1,
        n_tune_runs=1,
        gains=(1.0,),
        n_points=12,
    )
    lines = table.splitlines()
    assert "targets met" in lines[0] and len(lines) == 6
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    fb, ol = float(rows[2][1]), float(rows[3][1])
    for row in rows[:2]:
        m, peak = float(row[1]), float(row[2])
        assert float(row[3]) == pytest.approx(m / fb, abs=0.006) and float(row[4]) == pytest.approx(m / ol, abs=0.06)
        met = (
            (m / fb <= lim["paper_to_baseline"])
            + (m / ol <= lim["paper_to_baseline"])
            + (peak <= lim["paper_max_error_mm"])
        )
        assert row[5] == f"{met} of 3"
    assert "best feedback" in rows[2][0] and rows[3][0] == "open-loop J+ (Shape-NODE)"


def test_payload_zero_fraction_leaves_that_share_of_the_episodes_unloaded(prior_model):
    with pytest.raises(ValueError, match="payload_zero_fraction must be in \\[0, 1\\], got 1.5"):
        LabTrainConfig(payload_zero_fraction=1.5)
    from tdcr_lib.control.control_lab import PayloadResponse

    response = PayloadResponse(SPEC, mass=0.02, hidden=8)  # its values do not matter here, only the draw
    gen = torch.Generator().manual_seed(0)
    pool = target_curves(prior_model, 8, 20, dt=0.1, gen=gen)
    masses = {}
    for frac in (0.0, 0.5, 1.0):
        cfg = LabTrainConfig(
            batch_size=64,
            episode_steps=12,
            n_pool=8,
            payload_zero_fraction=frac,
            model=lab_policy_config(hidden=(16, 16)),
        )
        ep = LabEpisodes(ControlNODE(SPEC, cfg.model), prior_model, cfg, pool, gen, 64, stagger=False, payload=response)
        masses[frac] = ep.state["mass"].squeeze(1)
    assert (masses[0.0] > 0).all() and (masses[1.0] == 0).all()
    zero = float((masses[0.5] == 0).float().mean())
    assert 0.3 < zero < 0.7 and (masses[0.5][masses[0.5] > 0] <= 1).all()


def test_trailing_table_splits_the_residual_and_its_law_along_the_path():
    """``python -m tdcr_lib trailing``: the shipped residual and the two backlash-inverse rows on
    the robot (RMSE as the selection set scores them, the along-track mean signed), and on the
    training plant the residual beside its law alone, unloaded and under the 0-20 g draw; a bad
    trajectory name or no checkpoint is refused by name."""
    from tdcr_lib import load_pretrained
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, OFFSET_INVERSE, trailing_table
    from tdcr_lib.learning.checkpoint import pretrained_path

    shape = load_pretrained("shape_node", n_segments=3)
    residual = pretrained_path("control_node", n_segments=3, variant="lab_residual")
    md = trailing_table(
        SPEC,
        shape,
        Regime.lab(),
        [residual],
        n_runs=1,
        n_tune_runs=1,
        helix_runs=1,
        period=3.0,
        inverse_gains=(0.3,),
        plant_episodes=4,
        payload_poses=16,
        trajectories=("circle",),
        progress=False,
    )
    robot, plant = md.split("On the training plant")
    rows = [line for line in robot.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [r.split("|")[1].strip() for r in rows] == [
        "residual lab policy (shipped)",
        f"{BACKLASH_INVERSE}, K = 0.3",
        f"{OFFSET_INVERSE}, K = 0.3",
    ]
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")][1:]
        assert len(cells) == 8 and all(np.isfinite(float(c)) for c in cells)
        assert cells[1][0] in "+-" and float(cells[0]) > 0 and float(cells[5]) > 0
    prows = [line for line in plant.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [r.split("|")[1].strip() for r in prows] == [
        "its law alone (backlash_inverse, K = 0.3)",
        "residual lab policy (shipped)",
    ]
    with pytest.raises(ValueError, match="unknown trajectories.*'spiral'"):
        trailing_table(SPEC, shape, Regime.lab(), [residual], trajectories=("spiral",))
    with pytest.raises(ValueError, match="at least one checkpoint"):
        trailing_table(SPEC, shape, Regime.lab(), [])
