"""The residual lab policy (``ControlNODEConfig.base_law="backlash_inverse"``): its base law run
per episode in the training plant (``JacobianPolicy.act_rows`` / ``reset_rows``), the untrained
policy being exactly that law, its training and its checkpoint, and the errors it raises."""

import numpy as np
import pytest
import torch

from tdcr_lib import Regime, RobotSpec, ShapeNODE
from tdcr_lib import trajectories as tr
from tdcr_lib.control.control_lab import (
    LabEpisodes,
    lab_policy_config,
    residual_lab_config,
    target_curves,
    train_lab_control_node,
)
from tdcr_lib.control.control_node import ControlNODE, ControlNODEConfig
from tdcr_lib.control.controllers import JacobianPolicy
from tdcr_lib.control.tracking import track
from tdcr_lib.experiments import study
from tdcr_lib.learning.checkpoint import load_checkpoint
from tdcr_lib.pretrained import model_from_checkpoint
from tdcr_lib.robots.robot import Observation, SimRobot

SPEC = RobotSpec.paper(3)
B = torch.as_tensor(SPEC.action_bounds, dtype=torch.float64)
REGIME = Regime.lab()


def residual_model(**kw):
    return lab_policy_config(hidden=(16, 16), base_law="backlash_inverse", rate=0.05, **kw)


@pytest.fixture(scope="module")
def prior_model():
    return ShapeNODE(SPEC, solver="lie_euler")  # untrained = the prior


def law(model=None, **kw):
    base = dict(
        gain=0.3,
        compensate=True,
        dt=0.1,
        servo_tau=0.15,
        speed_limits=REGIME.speed_limits(3),
        latency=1,
        backlash=2e-4,
    )
    return JacobianPolicy(SPEC, model, **{**base, **kw})


def sequence(n_steps=6, batch=2, seed=0):
    gen = torch.Generator().manual_seed(seed)
    qs = [(torch.rand(batch, 9, generator=gen, dtype=torch.float64) * 2 - 1) * 0.2 * B]
    for _ in range(n_steps - 1):
        qs.append(qs[-1] + (torch.rand(batch, 9, generator=gen, dtype=torch.float64) - 0.5) * 0.02 * B)
    tips = [
        torch.tensor([[0.0, 0.0, 0.14]]).repeat(batch, 1) + 0.003 * torch.randn(batch, 3, generator=gen) for _ in qs
    ]
    goals = [torch.tensor([[0.01, 0.0, 0.14]]).repeat(batch, 1) + 0.001 * k for k in range(n_steps)]
    return qs, [t.double() for t in tips], [g.double().unsqueeze(1) for g in goals]


def test_act_rows_is_act_on_seen_rows_and_skip_on_the_others():
    qs, tips, goals = sequence()
    seen_at = [True, True, False, True, False, False]
    whole, rows = law(), law()
    for q, x, g, s in zip(qs, tips, goals, seen_at):
        obs = Observation(tip=x if s else None, points=None, actions=q, time=0.0)
        a = whole.act(obs, g) if s else whole.skip(obs, g)
        b = rows.act_rows(q, x, torch.full((2,), s), g)
        assert torch.equal(a, b)
    # a mixed batch: each row as the same law run on that row alone
    alone = [law(), law()]
    mixed = law()
    for k, (q, x, g) in enumerate(zip(qs, tips, goals)):
        seen = torch.tensor([True, k % 2 == 0]) if k else torch.tensor([True, True])
        c = mixed.act_rows(q, x, seen, g)
        for i, pol in enumerate(alone):
            obs = Observation(tip=x[i : i + 1] if seen[i] else None, points=None, actions=q[i : i + 1], time=0.0)
            ci = pol.act(obs, g[i : i + 1]) if seen[i] else pol.skip(obs, g[i : i + 1])
            assert torch.allclose(c[i : i + 1], ci, atol=1e-15, rtol=0)


def test_reset_rows_restarts_only_the_masked_rows():
    qs, tips, goals = sequence()
    run = law()
    for q, x, g in zip(qs[:4], tips[:4], goals[:4]):
        run.act_rows(q, x, torch.ones(2, dtype=torch.bool), g)
    cont = law()  # the same history, not reset
    for q, x, g in zip(qs[:4], tips[:4], goals[:4]):
        cont.act_rows(q, x, torch.ones(2, dtype=torch.bool), g)
    q_new, tip_new, goal_new = qs[5], tips[5], goals[5]
    run.reset_rows(torch.tensor([True, False]), q_new, tip_new, goal_new[:, 0])
    c = run.act_rows(q_new, tip_new, torch.ones(2, dtype=torch.bool), goal_new)
    fresh = law().act_rows(q_new[:1], tip_new[:1], torch.ones(1, dtype=torch.bool), goal_new[:1])
    kept = cont.act_rows(q_new, tip_new, torch.ones(2, dtype=torch.bool), goal_new)
    assert torch.allclose(c[:1], fresh, atol=1e-15, rtol=0)  # row 0: a fresh law at rest
    assert torch.equal(c[1:], kept[1:])  # row 1: untouched
    # a per-row band is the band of every row
    a, b = law(), law(backlash=0.0)
    b.band_rows = torch.full((2, 1), 2e-4, dtype=torch.float64)
    for q, x, g in zip(qs, tips, goals):
        assert torch.equal(
            a.act_rows(q, x, torch.ones(2, dtype=torch.bool), g), b.act_rows(q, x, torch.ones(2, dtype=torch.bool), g)
        )


def test_the_untrained_residual_policy_is_its_law_in_closed_loop(prior_model):
    policy = ControlNODE(SPEC, residual_model(), seed=0)
    policy.attach(prior_model, REGIME, servo_tau=0.15, backlash=2e-4)
    assert policy.law.backlash == 2e-4 and policy.law.gain == 0.3 and policy.law.jacobian == "central"  # the engine
    ref = tr.circle(15)
    kw = dict(regime=REGIME.replace(frame_loss=0.3), batch=2, seed=3)
    ours = track(policy, SimRobot(SPEC, **kw), ref, settle=5)
    row = study.classical_controller(
        study.COMPENSATED, SPEC, prior_model, gain=0.3, regime=REGIME, servo_tau=0.15, backlash=2e-4
    )  # the classical row of the tables
    base = track(row, SimRobot(SPEC, **kw), ref, settle=5)
    assert ours.held_steps == base.held_steps > 0  # lost frames: both dead-reckon
    assert np.abs(ours.tips - base.tips).max() < 1e-6  # m: the float32 sum of a zero residual
    assert np.abs(ours.actions - base.actions).max() < 1e-6


def test_the_residual_policy_refuses_what_it_cannot_act_on(prior_model):
    with pytest.raises(ValueError, match="base_law must be 'none' or 'backlash_inverse', got 'pid'"):
        ControlNODEConfig(variant="lab", base_law="pid")
    with pytest.raises(ValueError, match="'offset_inverse' .* removed after commit bf6e844.*check out bf6e844"):
        ControlNODEConfig(variant="lab", base_law="offset_inverse")  # tried, not in the recipe: where to find it
    with pytest.raises(ValueError, match="for the lab variant without plant_input, got variant='paper'"):
        ControlNODEConfig(variant="paper", base_law="backlash_inverse")
    with pytest.raises(ValueError, match="base_gain must be positive, got -1"):
        ControlNODEConfig(variant="lab", base_law="backlash_inverse", base_gain=-1)
    policy = ControlNODE(SPEC, residual_model())
    with pytest.raises(ValueError, match=r"attach\(\.\.\., backlash=value >= 0\), got None"):
        policy.attach(prior_model, REGIME, servo_tau=0.15)
    with pytest.raises(ValueError, match=r"servo_tau=value >= 0\), got nan"):
        policy.attach(prior_model, REGIME, servo_tau=float("nan"), backlash=2e-4)
    policy.shape_model = prior_model  # set without attach: no law
    obs = Observation(
        tip=torch.tensor([[0.0, 0.0, 0.14]]).double(), points=None, actions=torch.zeros(1, 9).double(), time=0.0
    )
    with pytest.raises(RuntimeError, match="acts on the backlash inverse: attach"):
        policy.act(obs, torch.zeros(1, 5, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="acts on a base law: attach"):
        policy.inference_engine(prior_model)
    with pytest.raises(ValueError, match="jacobian_net is for a policy with a base law"):
        ControlNODE(SPEC, lab_policy_config()).attach(prior_model, REGIME, jacobian_net=lambda a: a)
    z = torch.zeros(1, 9)
    with pytest.raises(
        ValueError, match=r"takes its law's command \(B, 3n\) and the band \(B, 1\), got \[None, None\]"
    ):
        policy.step_lab(
            torch.zeros(1, 30),
            torch.zeros(1, 3),
            torch.zeros(1, 3),
            torch.ones(1, 1),
            torch.zeros(1, 5, 3),
            z,
            z,
            torch.zeros(1, 8),
        )
    with pytest.raises(ValueError, match="trains on the lab plant alone"):
        residual_lab_config(actuation=False)
    with pytest.raises(ValueError, match=r"band_error must be in \[0, 1\), got 1.5"):
        residual_lab_config(band_error=1.5)
    with pytest.raises(ValueError, match="act_rows is the compensated law's"):
        JacobianPolicy(SPEC).act_rows(
            z.double(), torch.zeros(1, 3), torch.ones(1, dtype=torch.bool), torch.zeros(1, 1, 3)
        )


def test_the_training_plant_tells_each_episode_its_band_and_the_law_its_rows(prior_model):
    cfg = residual_lab_config(batch_size=8, episode_steps=12, hold_steps=(2, 2), n_pool=8, model=residual_model())
    policy = ControlNODE(SPEC, cfg.model)
    gen = torch.Generator().manual_seed(0)
    pool = target_curves(prior_model, 8, 20, dt=cfg.dt, gen=gen)
    ep = LabEpisodes(policy, prior_model, cfg, pool, gen, 8, stagger=False)
    st = ep.state
    ratio = st["band"] / st["play"].clamp_min(1e-12)
    assert ((ratio - 1).abs() <= cfg.band_error + 1e-6).all()  # told within the identification's error
    assert torch.equal(ep.law.band_rows, st["band"].double())
    assert ((st["tau"] / cfg.tau_nominal - 1).abs() <= 0.1 + 1e-6).all()  # the lag known within 10 %
    loss = 0
    for _ in range(3):
        before = ep.state["residual"].detach().clone()
        err, dc, dp, w = ep.step()
        loss = loss + (err.pow(2).sum(-1) * w).sum()
        # the command-change term is the residual's change, not the law's step
        assert torch.allclose(dc.detach(), ep.state["residual"].detach() - before)
    loss.backward()  # through the plant and the law to the residual's weights
    grads = [p.grad for p in policy.parameters()]
    assert grads[-2] is not None and grads[-2][:9].abs().sum() > 0  # the command rows start at 0 and learn
    ep.state["t"][:] = 14
    ep.detach()
    assert all(not h.requires_grad for h in ep.law._q_hist) and not ep.law._rod.requires_grad
    assert (ep.state["t"] == 0).all()


def test_residual_training_scores_its_law_first_and_checkpoints(prior_model, tmp_path):
    cfg = residual_lab_config(
        iterations=6,
        batch_size=8,
        rollout=2,
        eval_every=3,
        n_pool=8,
        n_val=4,
        episode_steps=12,
        hold_steps=(2, 3),
        payload_poses=64,
        model=residual_model(),
    )
    policy, hist = train_lab_control_node(prior_model, cfg, progress=False, checkpoint=tmp_path / "res.pt")
    assert hist["iteration"] == [1, 3, 6]  # the first: (nearly) the law, the row the residual must beat
    assert hist["best_val_tip_error_mm"] == min(hist["val_tip_error_mm"])
    assert policy.layers[-1].weight[:9].abs().sum() > 0
    record = load_checkpoint(tmp_path / "res.pt", "control_node")
    again = model_from_checkpoint(record)
    assert again.config.base_law == "backlash_inverse" and again.config.base_gain == 0.3
    assert record["train_config"]["tau_range"] == (0.9, 1.1) and record["train_config"]["gamma"] == 0.0
    assert all(torch.equal(a, b) for a, b in zip(again.parameters(), policy.parameters()))


def test_train_cli_names_where_the_removed_base_law_is():
    from tdcr_lib.__main__ import train_overrides

    for item in ("base_law=offset_inverse", "base_gain=0.5"):
        with pytest.raises(SystemExit, match="removed after commit bf6e844.*check out bf6e844 to train it"):
            train_overrides(residual_lab_config(), [item])


def test_law_alone_commands_exactly_the_law_and_leaves_the_policy_as_it_was():
    """The diagnostic copy of a residual policy: every step its command is the law's (the residual's
    outputs zeroed), its weights are its own, the trained policy is untouched; a policy without a
    base law has no law to be alone."""
    policy = ControlNODE(SPEC, residual_model(), seed=0)
    with torch.no_grad():
        policy.layers[-1].weight.normal_(0, 0.1)  # a "trained" residual
    before = [p.clone() for p in policy.parameters()]
    alone = policy.law_alone()
    assert all(torch.equal(a, b) for a, b in zip(before, policy.parameters()))
    assert alone.shape_model is None and alone.law is None
    gen = torch.Generator().manual_seed(1)
    n, k = 4, policy.config.n_shape_points
    q = (torch.rand(n, 9, generator=gen, dtype=torch.float64) * 2 - 1) * 0.2 * B
    law_c = q + (torch.rand(n, 9, generator=gen, dtype=torch.float64) - 0.5) * 0.01 * B
    args = (
        torch.rand(n, 3 * k, generator=gen, dtype=torch.float64) * 0.1,
        torch.tensor([[0.0, 0.0, 0.14]]).repeat(n, 1).double(),
        torch.zeros(n, 3, dtype=torch.float64),
        torch.ones(n, 1, dtype=torch.float64),
        torch.full((n, policy.config.horizon, 3), 0.14, dtype=torch.float64),
        q,
        q.clone(),
        torch.zeros(n, policy.config.n_aug, dtype=torch.float64),
    )
    policy, alone = policy.double(), alone.double()
    c_alone, _ = alone.step_lab(*args, law=law_c, band=torch.full((n, 1), 2e-4, dtype=torch.float64))
    c_trained, _ = policy.step_lab(*args, law=law_c, band=torch.full((n, 1), 2e-4, dtype=torch.float64))
    assert torch.allclose(c_alone, law_c.clamp(-B, B), atol=1e-12)
    assert (c_trained - law_c).abs().max() > 1e-6  # the trained copy does leave its law
    with pytest.raises(ValueError, match="no.*base law|has none"):
        ControlNODE(SPEC, lab_policy_config(hidden=(16, 16)), seed=0).law_alone()


def test_the_shipped_residual_trails_where_its_law_does_not_on_the_training_plant():
    """``plant_trailing`` on the residual recipe's plant, unloaded smooth curves at the 10 s
    tables' speeds (:data:`TRAILING_PLANT`): the shipped residual's tip is behind the reference
    along the path by more than a tenth of a millimetre more than its law's, which does not trail
    (README: why the residual loses unloaded); the RMSE is validate_lab's scoring."""
    from dataclasses import replace

    from tdcr_lib import load_pretrained
    from tdcr_lib.control.control_lab import TRAILING_PLANT, plant_trailing, validate_lab

    shape = load_pretrained("shape_node", n_segments=3)
    policy = load_pretrained("control_node", n_segments=3, variant="lab_residual")
    cfg = replace(residual_lab_config(**TRAILING_PLANT), payload_zero_fraction=1.0, payload_range=(0.0, 0.0), n_val=16)
    law_only = plant_trailing(policy.law_alone(), shape, cfg)
    ours = plant_trailing(policy, shape, cfg)
    assert set(ours) >= {"along_mm", "along_rms_mm", "cross_rms_mm", "bias_mm", "moving_steps", "rmse_mm"}
    assert ours["moving_steps"] == law_only["moving_steps"] > 16 * 100
    assert abs(law_only["along_mm"]) < 0.1 and ours["along_mm"] < law_only["along_mm"] - 0.1
    length = cfg.episode_steps + cfg.model.horizon + 1
    kw = dict(dt=cfg.dt, speed_range=cfg.speed_range, corner_fraction=0.0, pause_fraction=0.0)
    pool = target_curves(shape, cfg.n_val, length, gen=torch.Generator().manual_seed(30_000 + cfg.seed), **kw)
    assert ours["rmse_mm"] == pytest.approx(validate_lab(policy, shape, cfg, pool), rel=1e-6)  # float32 sums
