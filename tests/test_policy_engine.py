"""The lab Control-NODE's compiled engine: the same decision as the torch policy, step by step
and in closed loop on the lab-regime robot, and clear errors on bad input."""

import numpy as np
import pytest
import torch

from tdcr_lib import Regime, RobotSpec, ShapeNODE, load_pretrained
from tdcr_lib import trajectories as tr
from tdcr_lib.control import _policy_kernel
from tdcr_lib.control.control_lab import lab_policy_config
from tdcr_lib.control.control_node import PRIOR_DLS_DAMPING, PRIOR_FD_STEP, ControlNODE, prior_dls_steps
from tdcr_lib.control.tracking import track
from tdcr_lib.robots.robot import Observation, SimRobot

SPEC = RobotSpec.paper(3)
BOUNDS = torch.as_tensor(SPEC.action_bounds, dtype=torch.float64)


@pytest.fixture(scope="module")
def shape_node():
    return load_pretrained("shape_node", n_segments=3)


def _inputs(batch, seed, shape_engine):
    rng = np.random.default_rng(seed)
    q = torch.from_numpy(SPEC.sample_actions(batch, rng))
    tip = shape_engine(q).tip + torch.from_numpy(rng.normal(0, 0.002, (batch, 3)))
    window = tip.unsqueeze(1) + torch.from_numpy(rng.normal(0, 0.005, (batch, 5, 3)))
    return q, tip, window


def test_prior_dls_kernel_equals_the_torch_steps():
    rng = np.random.default_rng(0)
    q = SPEC.sample_actions(6, rng)
    q[0] = SPEC.action_bounds  # at the bounds: the stencil is kept inside
    q[1] = 0.0  # straight: the series branch of the closed form
    err = rng.normal(0, 0.005, (6, 5, 3))
    ref = prior_dls_steps(torch.from_numpy(q), torch.from_numpy(err), SPEC).numpy()
    mount = np.asarray(SPEC.mount_rotation, dtype=np.float64).reshape(3, 3)
    out = np.empty((5, 9))
    for b in range(6):
        _policy_kernel.prior_dls(
            q[b], err[b], SPEC.action_bounds, SPEC.l0, SPEC.d, mount, PRIOR_DLS_DAMPING, PRIOR_FD_STEP, out
        )
        np.testing.assert_allclose(out, ref[b], rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("latency, plant", [(1, False), (2, False), (1, True), (0, True)])
def test_engine_step_equals_the_float64_torch_policy(shape_node, latency, plant):
    """A float64 policy with untrained weights (every input matters): seen frames, a lost
    frame, a command changed on its way out (``command_sent``) and a batch of three give the
    torch step's commands to float64 rounding; a policy
    told its plant (``plant_input``) gets the same plant input in the engine."""
    policy = ControlNODE(SPEC, lab_policy_config(plant_input=plant), dtype=torch.float64, seed=4)
    regime = Regime.lab().replace(latency=latency) if latency else Regime.paper()
    policy.attach(shape_node.inference_engine(), regime, servo_tau=0.15 if latency else 0.0)
    engine = policy.inference_engine(shape_node)
    assert engine.latency == latency and engine.horizon == policy.horizon == 5
    q, tip, window = _inputs(3, 1, policy.shape_model)
    for t in range(8):
        obs = Observation(tip=None if t == 4 else tip, points=None, actions=q, time=0.1 * t)
        a = policy.skip(obs, window) if t == 4 else policy.act(obs, window)
        b = engine.skip(obs, window) if t == 4 else engine.act(obs, window)
        assert b.dtype == torch.float64 and b.shape == (3, 9)
        torch.testing.assert_close(b, a, rtol=0, atol=1e-12)
        if t == 5:  # a safety layer sent less than the command: both servo models are told
            a = 0.9 * a
            policy.command_sent(a)
            engine.command_sent(a)
        q, tip = a, policy.shape_model(a).tip + 0.001 * (t % 3)


@pytest.mark.parametrize("fitted", [False, True])
def test_engine_runs_the_residual_policy_with_its_law(shape_node, fitted):
    """A residual policy (``base_law``) in the engine: its own copy of the attached law (central
    differences on the Shape-NODE, or a fitted ``jacobian_net``) acts beside the compiled step, and
    the commands are the float64 torch policy's, over seen and lost frames and a changed command."""
    from tdcr_lib.learning.jacobian_net import JacobianNet, JacobianNetConfig

    policy = ControlNODE(SPEC, lab_policy_config(base_law="backlash_inverse", rate=0.05), dtype=torch.float64, seed=4)
    with torch.no_grad():  # a residual that is not zero, so that every input matters
        policy.layers[-1].weight.normal_(0.0, 0.05)
        policy.layers[-1].bias.normal_(0.0, 0.05)
    net = JacobianNet(SPEC, JacobianNetConfig(width=16, depth=1), seed=1) if fitted else None
    policy.attach(shape_node.inference_engine(), Regime.lab(), servo_tau=0.15, backlash=2e-4, jacobian_net=net)
    assert policy.law.jacobian_net is net
    engine = policy.inference_engine(shape_node)
    q, tip, window = _inputs(3, 1, policy.shape_model)
    for t in range(8):
        obs = Observation(tip=None if t == 4 else tip, points=None, actions=q, time=0.1 * t)
        a = policy.skip(obs, window) if t == 4 else policy.act(obs, window)
        b = engine.skip(obs, window) if t == 4 else engine.act(obs, window)
        torch.testing.assert_close(b, a, rtol=0, atol=1e-12)
        if t == 5:
            a = 0.9 * a
            policy.command_sent(a)
            engine.command_sent(a)
        q, tip = a, policy.shape_model(a).tip + 0.001 * (t % 3)
    engine.reset()  # the engine's law starts again too: the first step after a reset repeats
    obs = Observation(tip=tip, points=None, actions=q, time=0.0)
    first = engine.act(obs, window)
    engine.reset()
    torch.testing.assert_close(engine.act(obs, window), first, rtol=0, atol=0)


def test_engine_equals_the_shipped_policy_within_float32_rounding(shape_node):
    policy = load_pretrained("control_node", n_segments=3, variant="lab")
    policy.shape_model = shape_node.inference_engine()
    engine = policy.inference_engine(shape_node.inference_engine())
    assert engine.checkpoint_metadata["git_commit"] == policy.checkpoint_metadata["git_commit"]
    q, tip, window = _inputs(4, 2, policy.shape_model)
    for t in range(10):
        obs = Observation(tip=tip, points=None, actions=q, time=0.1 * t)
        a, b = policy.act(obs, window), engine.act(obs, window)
        assert ((a - b).abs() / BOUNDS).max() < 2e-6  # float32 rounding of the torch policy
        q, tip = b, policy.shape_model(b).tip


def test_engine_tracks_like_the_torch_policy_in_closed_loop(shape_node):
    """The shipped lab policy on the lab-regime truth robot (lag, backlash, late and lost
    frames): the engine's run is the torch policy's run."""
    policy = load_pretrained("control_node", n_segments=3, variant="lab")
    policy.shape_model = shape_node.inference_engine()
    engine = policy.inference_engine(shape_node)
    regime = Regime.lab().replace(frame_loss=0.2)
    runs = [track(p, SimRobot(SPEC, regime=regime, batch=2, seed=5), tr.circle(40), settle=5) for p in (policy, engine)]
    assert runs[0].held_steps == runs[1].held_steps > 0
    assert np.abs(runs[0].tips - runs[1].tips).max() < 1e-5  # m: float32 rounding, not a different run
    for key in ("rmse_x", "rmse_y", "rmse_z", "max_dist"):
        assert abs(runs[0].metrics[key] - runs[1].metrics[key]) < 0.01  # mm
    assert runs[0].metrics["mean_dist"] < 3.0  # it tracks (mm)


def test_engine_refuses_bad_input(shape_node):
    lab = ControlNODE(SPEC, lab_policy_config(), seed=0)
    with pytest.raises(ValueError, match="implements the lab policy, this one is the 'paper' variant"):
        ControlNODE(SPEC, seed=0).inference_engine(shape_node)
    with pytest.raises(TypeError, match="shape_model must be a ShapeNODE or its inference_engine"):
        lab.inference_engine(lambda q: q)
    with pytest.raises(ValueError, match="shape model is for 2 segments, the policy for 3"):
        lab.inference_engine(ShapeNODE(RobotSpec.paper(2), solver="lie_euler"))
    engine = lab.inference_engine(shape_node)
    q, tip, window = _inputs(1, 3, shape_node.inference_engine())
    assert engine.skip(Observation(tip=None, points=None, actions=q, time=0.0), window) is None  # nothing seen yet
    engine.command_sent(q)  # before the first step: nothing to correct
    engine.act(Observation(tip=torch.zeros(1, 3), points=None, actions=q, time=0.0), window)
    with pytest.raises(ValueError, match=r"command_sent needs a finite \(1, 9\) command"):
        engine.command_sent(torch.zeros(1, 8))
    with pytest.raises(ValueError, match="command_sent needs a finite"):
        engine.command_sent(torch.full((1, 9), float("nan")))
    engine.reset()
    with pytest.raises(ValueError, match="no tip position"):
        engine.act(Observation(tip=None, points=None, actions=q, time=0.0), window)
    bad = q.clone()
    bad[0, 4] = float("nan")
    with pytest.raises(ValueError, match=r"actions\[0, 4\] is nan"):
        engine.act(Observation(tip=tip, points=None, actions=bad, time=0.0), window)
    far = q.clone()
    far[0, 1] = 1.0
    with pytest.raises(ValueError, match="outside the tendon displacement bound"):
        engine.act(Observation(tip=tip, points=None, actions=far, time=0.0), window)
    with pytest.raises(ValueError, match=r"targets must have shape \(1, 5, 3\), got \(1, 3, 3\)"):
        engine.act(Observation(tip=tip, points=None, actions=q, time=0.0), window[:, :3])
    with pytest.raises(ValueError, match="targets contain non-finite"):
        engine.act(Observation(tip=tip, points=None, actions=q, time=0.0), window * float("nan"))
    with pytest.raises(ValueError, match="measured tip must be finite"):
        engine.act(Observation(tip=tip * float("inf"), points=None, actions=q, time=0.0), window)
