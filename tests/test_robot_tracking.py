"""The robot interface, the simulated robot, the trajectories and the tracking loop."""

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec, truth_shape
from tdcr_lib import trajectories as tr
from tdcr_lib.control.controllers import JacobianPolicy
from tdcr_lib.control.tracking import track, tracking_errors
from tdcr_lib.robots.robot import RobotError, SimRobot

SPEC = RobotSpec.paper(3)


def test_sim_robot_is_the_truth_model_plus_seeded_noise():
    a = torch.from_numpy(SPEC.sample_actions(2, np.random.default_rng(0)))
    robot = SimRobot(SPEC, payload=0.01, noise=1e-3, batch=2, seed=4)
    robot.reset()
    robot.apply(a)
    obs = robot.measure()
    truth = truth_shape(a, SPEC, payload=0.01)
    assert torch.allclose(robot.shape.points, truth.points, atol=1e-12)
    assert 1e-4 < float((obs.tip - truth.tip).abs().mean()) < 3e-3  # noise of 1 mm std
    assert torch.equal(obs.actions, a) and obs.time == pytest.approx(robot.dt)
    again = SimRobot(SPEC, payload=0.01, noise=1e-3, batch=2, seed=4)
    again.reset()
    again.apply(a)
    assert torch.equal(again.measure().tip, obs.tip)
    tip_only = SimRobot(SPEC, sense_points=False).reset()
    assert tip_only.points is None and tip_only.tip.shape == (1, 3)


def test_sim_robot_rejects_bad_commands_and_keeps_its_state():
    robot = SimRobot(SPEC)
    with pytest.raises(RobotError, match="reset"):
        robot.apply(torch.zeros(1, 9))
    robot.reset()
    before = robot.shape.tip.clone()
    bad = torch.zeros(1, 9)
    bad[0, 4] = 0.02
    with pytest.raises(ValueError, match=r"actions\[0, 4\] = 0.02 m is outside the tendon displacement bound"):
        robot.apply(bad)
    bad[0, 4] = float("nan")
    with pytest.raises(ValueError, match="not finite"):
        robot.apply(bad)
    with pytest.raises(ValueError, match=r"actions must have shape \(1, 9\)"):
        robot.apply(torch.zeros(2, 9))
    assert torch.equal(robot.shape.tip, before)
    for kwargs, msg in (({"payload": -1.0}, "payload"), ({"noise": float("nan")}, "noise"), ({"batch": 0}, "batch")):
        with pytest.raises(ValueError, match=msg):
            SimRobot(SPEC, **kwargs)


# a corner of the action box: segment 3 at its shortest with both tendon pairs pulled, curvature
# times the tendon offset above 1, so the truth model has no static shape (reached by a policy)
CORNER = [0.0196, 0.0069, -0.0043, 0.0157, -0.015, 0.0001, -0.03, 0.015, 0.0146]


@pytest.mark.parametrize("lab", [False, True])
def test_sim_robot_stops_a_segment_at_its_bending_limit(lab):
    """A step into the region without a static shape stops that copy's servos at the last point
    of the step that has one (to 1/1024 of the step); the other copies move as commanded, the
    encoders, rod and shape agree, and a start there is refused."""
    from tdcr_lib.robots.regime import Regime

    corner = torch.tensor([CORNER], dtype=torch.float64)
    with pytest.warns(RuntimeWarning, match="did not converge"):
        assert not bool(truth_shape(corner, SPEC).converged.all())
    start = torch.cat([0.5 * corner, 0.8 * corner])
    command = torch.cat([0.6 * corner, corner])
    robot = SimRobot(SPEC, batch=2, noise=0.0, regime=Regime.lab() if lab else None)
    robot.reset(start)
    for _ in range(30 if lab else 1):  # the lab servos need periods to get there
        robot.apply(command)
    assert robot.limit_steps[0] == 0 and robot.limit_steps[1] >= 1
    rod = robot.rod_actions
    shape = truth_shape(rod, SPEC)
    assert bool(shape.converged.all())
    for name in ("points", "s", "tip", "tip_rotation", "converged", "residual"):  # only the stopped copy re-solved
        assert torch.equal(getattr(robot.shape, name), getattr(shape, name)), name
    if not lab:  # no lag, no backlash: copy 0 is at its command, copy 1 short of it on the straight step
        assert torch.equal(robot.actions[0], command[0])
        f = (robot.actions[1] - start[1]) / (command[1] - start[1])
        assert torch.allclose(f, f[0].expand_as(f)) and 0.5 < float(f[0]) < 1.0
        beyond = start[1] + (float(f[0]) + 2 / 1024) * (command[1] - start[1])
        with pytest.warns(RuntimeWarning, match="did not converge"):
            assert not bool(truth_shape(beyond[None], SPEC).converged.all())
    assert torch.equal(robot.command, command)
    with pytest.raises(RobotError, match="did not converge for robot 0"):
        SimRobot(SPEC).reset(corner)
    robot.reset(start)
    assert int(robot.limit_steps.sum()) == 0
    # a part of the batch solved alone (the stopped copies) names its robots by their batch index
    with pytest.raises(RobotError, match="did not converge for robot 5 "):
        robot._solve(torch.cat([start[:1], corner]), rows=torch.tensor([2, 5]))


@pytest.mark.parametrize("name", sorted(tr.TRAJECTORIES))
def test_trajectories_are_the_papers_and_reachable(name):
    ref = tr.TRAJECTORIES[name](200)
    assert ref.shape == (200, 3) and np.allclose(ref[:, 2], tr.DEFAULT_HEIGHT)
    r = np.hypot(ref[:, 0], ref[:, 1])
    assert r.max() <= 0.06 + 1e-12
    # every point is inside the workspace: damped least squares on the prior reaches it
    from tdcr_lib import prior_shape
    from tdcr_lib.robots.robot import Observation

    goal = torch.from_numpy(ref[::10])
    policy = JacobianPolicy(SPEC)
    a = torch.zeros(goal.shape[0], 9, dtype=torch.float64)
    for _ in range(30):
        tip = prior_shape(a, SPEC).tip
        a = policy.act(Observation(tip=tip, points=None, actions=a, time=0.0), goal.unsqueeze(1))
    assert (prior_shape(a, SPEC).tip - goal).norm(dim=-1).max() < 1e-4
    assert (a.abs() < torch.as_tensor(SPEC.action_bounds)).all()


def test_trajectory_definitions():
    c = tr.circle(100)
    assert np.allclose(np.hypot(c[:, 0], c[:, 1]), 0.05)
    s = tr.s_shape(100)
    t = np.arange(100)
    assert np.allclose(s[:, 0], 0.03 * np.cos(2 * np.pi * t / 100)) and np.allclose(
        s[:, 1], 0.05 * np.sin(4 * np.pi * t / 100)
    )
    q = tr.square(100)
    assert np.allclose(np.abs(q[:, :2]).max(1), 0.03)  # on the perimeter of the 60 mm square
    h = tr.helix(50)
    assert h[0, 2] == pytest.approx(0.10) and h[-1, 2] == pytest.approx(0.13)
    with pytest.raises(ValueError, match="at least 2 samples"):
        tr.circle(1)


def test_tracking_errors_by_hand():
    tips = np.zeros((1, 2, 3))
    tips[0, :, 0] = [1e-3, -1e-3]
    m = tracking_errors(tips, np.zeros((2, 3)))
    assert m["rmse_x"] == pytest.approx(1.0) and m["std_x"] == pytest.approx(1.0) and m["rmse_y"] == 0.0


def test_jacobian_policy_tracks_a_circle_in_closed_loop_despite_model_error():
    """The prior misses the truth robot's tip by ~5 mm; feedback on the measured tip
    removes that: the closed loop tracks to within the measurement noise."""
    robot = SimRobot(SPEC, noise=0.0, batch=2, seed=0)
    res = track(JacobianPolicy(SPEC), robot, tr.circle(40))
    assert res.tips.shape == (2, 40, 3) and res.actions.shape == (2, 40, 9) and res.shapes.shape[:2] == (2, 40)
    assert max(res.metrics[f"rmse_{ax}"] for ax in "xyz") < 1.0, res.metrics
    open_loop = np.linalg.norm(res.tips[:, :1] - res.targets[:1], axis=-1)
    assert open_loop.max() < 2e-3


def test_track_rejects_bad_targets_and_stops_the_robot():
    class Recorder(SimRobot):
        stopped = False

        def stop(self):
            Recorder.stopped = True

    class Broken(JacobianPolicy):
        def act(self, obs, targets):
            raise RuntimeError("policy failed")

    with pytest.raises(ValueError, match=r"targets must be \(T, 3\)"):
        track(JacobianPolicy(SPEC), SimRobot(SPEC), np.zeros((5, 2)))
    with pytest.raises(RuntimeError, match="policy failed"):
        track(Broken(SPEC), Recorder(SPEC), tr.circle(5))
    assert Recorder.stopped


def test_track_previews_the_reference_as_the_robot_meets_it():
    """Over the settling steps the reference is its first point held: a preview window shows
    the motion only in the last ``horizon - 1`` steps before it starts."""

    class Recorder:
        horizon = 3

        def __init__(self):
            self.windows = []

        def act(self, obs, targets):
            self.windows.append(targets[0].clone())
            return obs.actions

    ref = np.stack([np.array([0.0, 0.0, 0.15]) + k * np.array([0.001, 0.0, 0.0]) for k in range(6)])
    rec = Recorder()
    track(rec, SimRobot(RobotSpec.paper(3), noise=0.0), ref, settle=4)
    w = torch.stack(rec.windows).numpy()  # (settle + T, horizon, 3)
    assert w.shape == (10, 3, 3)
    # window k holds the targets of steps k, k+1, k+2; the first scored step (k = 4) aims at ref[0]
    np.testing.assert_allclose(w[:3], np.broadcast_to(ref[0], (3, 3, 3)))  # held: no motion in view
    np.testing.assert_allclose(w[3], [ref[0], ref[0], ref[1]])  # the motion comes into view
    np.testing.assert_allclose(w[4], ref[:3])  # the first scored step
    np.testing.assert_allclose(w[5], ref[1:4])
    np.testing.assert_allclose(w[-1], [ref[5], ref[5], ref[5]])  # the last point repeated


def test_along_track_errors_split_a_trailing_tip_from_its_sideways_offset():
    """A tip 0.5 mm behind a reference moving along x and 0.2 mm beside it: along -0.5, across 0.2,
    the bias their norm; ahead is positive; the steps at rest and the unmeasured ones are left out;
    (B, T, 3) references are accepted; bad input is refused by name."""
    from tdcr_lib.control.tracking import along_track_errors

    t = np.arange(20) * 0.004  # 4 mm a step along x
    ref = np.stack([t, np.zeros_like(t), np.full_like(t, 0.1)], -1)
    tips = np.repeat((ref + [-0.0005, 0.0002, 0.0])[None], 2, 0)
    out = along_track_errors(tips, ref)
    assert out["along_mm"] == pytest.approx(-0.5) and out["along_rms_mm"] == pytest.approx(0.5)
    assert out["cross_rms_mm"] == pytest.approx(0.2) and out["moving_steps"] == 40
    assert out["bias_mm"] == pytest.approx(np.hypot(0.5, 0.2))
    ahead = along_track_errors(np.repeat((ref + [0.0003, 0.0, 0.0])[None], 2, 0), np.repeat(ref[None], 2, 0))
    assert ahead["along_mm"] == pytest.approx(0.3)
    held = ref.copy()
    held[10:] = held[10]  # the reference stops at step 10: the steps after it have no direction
    lost = tips.copy()
    lost[0, 3] = np.nan
    part = along_track_errors(lost, held)
    assert part["moving_steps"] == 2 * 11 - 1 and part["along_mm"] == pytest.approx(-0.5)
    rest = along_track_errors(tips, np.repeat(ref[:1], 20, 0))
    assert rest["moving_steps"] == 0 and np.isnan(rest["along_mm"])
    with pytest.raises(ValueError, match=r"tips must be \(B, T, 3\)"):
        along_track_errors(tips[0], ref)
    with pytest.raises(ValueError, match="targets must be"):
        along_track_errors(tips, ref[:5])
    with pytest.raises(ValueError, match="finite"):
        along_track_errors(tips, np.where(np.arange(20)[:, None] == 3, np.nan, ref))
    with pytest.raises(ValueError, match="moving"):
        along_track_errors(tips, ref, moving=-1.0)
