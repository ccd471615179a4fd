"""The Control-NODE: shapes, bounds, training signal, checkpoints and the closed-loop interface."""

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec, ShapeNODE
from tdcr_lib import trajectories as tr
from tdcr_lib.control.control_node import (
    ControlNODE,
    ControlNODEConfig,
    ControlTrainConfig,
    shape_indices,
    train_control_node,
)
from tdcr_lib.control.tracking import track
from tdcr_lib.learning.checkpoint import load_checkpoint
from tdcr_lib.pretrained import model_from_checkpoint
from tdcr_lib.robots.robot import Observation, SimRobot

SPEC = RobotSpec.paper(3)


def test_shape_indices_skip_the_base_and_end_at_the_tip():
    assert shape_indices(31, 10) == [3, 6, 9, 12, 15, 18, 21, 24, 27, 30]
    with pytest.raises(ValueError, match="cannot pick 40 shape points from 31"):
        shape_indices(31, 40)


def test_step_keeps_actions_in_bounds_and_rate_limited():
    policy = ControlNODE(SPEC, dtype=torch.float64, seed=1)
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(20.0)  # saturate the outputs
    b = torch.as_tensor(SPEC.action_bounds, dtype=torch.float64)
    q = b * 0.99
    shape = torch.zeros(4, 30, dtype=torch.float64)
    goal = torch.randn(4, 3, dtype=torch.float64)
    q_next, z = policy.step(
        shape, torch.zeros(4, 3, dtype=torch.float64), q.expand(4, -1), goal, torch.zeros(4, 4, dtype=torch.float64)
    )
    assert (q_next.abs() <= b + 1e-15).all()
    assert ((q_next - q).abs() <= policy.config.rate * b + 1e-12).all()
    assert z.shape == (4, 4)


def test_training_reduces_the_tip_error_and_checkpoints(tmp_path):
    shape_model = ShapeNODE(SPEC, solver="lie_euler")  # untrained = the prior: enough to learn to steer
    cfg = ControlTrainConfig(
        iterations=60, batch_size=64, eval_every=30, model=ControlNODEConfig(horizon=2, hidden=(64, 64))
    )
    policy, hist = train_control_node(shape_model, cfg, progress=False, checkpoint=tmp_path / "p.pt")
    assert hist["iteration"] == [30, 60]
    first_loss = hist["loss"][0]
    assert hist["loss"][-1] < first_loss
    # the policy acts in closed loop on the truth robot through the track() interface
    policy.shape_model = shape_model.inference_engine()
    res = track(policy, SimRobot(SPEC, noise=0.0), tr.circle(8), settle=5)
    assert res.actions.shape == (1, 8, 9) and np.isfinite(res.tips).all()
    record = load_checkpoint(tmp_path / "p.pt", "control_node")
    again = model_from_checkpoint(record)
    assert all(torch.equal(a, b) for a, b in zip(again.parameters(), policy.parameters()))
    assert record["model_config"]["horizon"] == 2


def test_act_needs_a_shape_model_and_a_tip():
    policy = ControlNODE(SPEC)
    obs = Observation(tip=torch.zeros(1, 3), points=None, actions=torch.zeros(1, 9), time=0.0)
    with pytest.raises(RuntimeError, match="set policy.shape_model"):
        policy.act(obs, torch.zeros(1, 1, 3))
    policy.shape_model = ShapeNODE(SPEC, solver="lie_euler")
    with pytest.raises(ValueError, match="no tip position"):
        policy.act(Observation(tip=None, points=None, actions=torch.zeros(1, 9), time=0.0), torch.zeros(1, 1, 3))
    assert policy.act(obs, torch.zeros(1, 1, 3)).shape == (1, 9)
    with pytest.raises(ValueError, match="rate must be in"):
        ControlNODEConfig(rate=0.0)


def test_augmented_state_stays_bounded_over_a_long_run():
    """The leaky augmented ODE keeps z in [-1, 1] however many steps (the unbounded
    variant, aug_leak=0, integrates and leaves the training range)."""
    policy = ControlNODE(SPEC, dtype=torch.float64, seed=3)
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(5.0)
    args = (torch.zeros(2, 30, dtype=torch.float64), torch.zeros(2, 3, dtype=torch.float64))
    q = torch.zeros(2, 9, dtype=torch.float64)
    goal = torch.full((2, 3), 0.1, dtype=torch.float64)
    z = torch.zeros(2, 4, dtype=torch.float64)
    z_free = z.clone()
    free = ControlNODE(SPEC, dtype=torch.float64, seed=3, aug_leak=0.0)
    free.load_state_dict(policy.state_dict())
    with torch.no_grad():
        for _ in range(100):
            q, z = policy.step(*args, q, goal, z)
            _, z_free = free.step(*args, torch.zeros(2, 9, dtype=torch.float64), goal, z_free)
    assert z.abs().max() <= 1.0
    assert z_free.abs().max() > 5.0
    with pytest.raises(ValueError, match="aug_leak must be in"):
        ControlNODEConfig(aug_leak=1.5)


def test_the_shipped_policy_loads_and_tracks_on_the_truth_robot():
    """data/models/control_node_3seg.pt: loaded with weights_only, its recorded training
    (the paper's 10k iterations) and a short closed-loop arc on the truth robot."""
    import tdcr_lib

    policy = tdcr_lib.load_pretrained("control_node", n_segments=3)
    meta = policy.checkpoint_metadata
    assert meta["train_config"]["iterations"] == 10_000 and meta["model_config"]["horizon"] == 3
    assert meta["metrics"]["best_val_tip_error_mm"] < 1.0
    policy.shape_model = tdcr_lib.load_pretrained("shape_node", n_segments=3).inference_engine()
    ref = tr.circle(200)[:40]
    res = tdcr_lib.track(policy, tdcr_lib.SimRobot(SPEC, noise=0.00033, seed=5), ref)
    assert max(res.metrics[f"rmse_{a}"] for a in "xyz") < 1.0, res.metrics
