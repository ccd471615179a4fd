"""The lab regime: the Regime profiles, the actuation and measurement effects of SimRobot
checked by hand, the classical controllers' variants, servo identification, and checkpoint
integrity."""

import math
import shutil
import zipfile

import numpy as np
import pytest
import torch

from tdcr_lib import Regime, RobotSpec, SimRobot, study, track
from tdcr_lib import trajectories as tr
from tdcr_lib.control.controllers import JacobianPolicy, identify_servo_lag
from tdcr_lib.learning.checkpoint import CheckpointError, load_checkpoint, pretrained_path, seal_checkpoint
from tdcr_lib.robots.regime import CALIB_CENTRE, EFFECTS
from tdcr_lib.robots.robot import Observation

SPEC = RobotSpec.paper(3)
LAB = Regime.lab()


# ---------------------------------------------------------------- Regime
@pytest.mark.parametrize(
    "field,value",
    [
        ("servo_tau", -0.1),
        ("backlash", float("nan")),
        ("dt", float("inf")),
        ("tip_noise", -1e-3),
        ("frame_loss", float("inf")),
        ("latency", -1),
        ("tendon_speed", float("inf")),
        ("calib_offset", -1.0),
    ],
)
def test_a_negative_or_non_finite_field_is_an_error_naming_it(field, value):
    with pytest.raises(ValueError, match=f"Regime.{field}"):
        Regime.lab(**{field: value})


def test_regime_profiles_and_ablation():
    paper = Regime.paper()
    assert paper.quasi_static and not LAB.quasi_static and paper.dt == 0.5 and LAB.dt == 0.1
    assert paper.tip_noise == LAB.tip_noise == 0.00033
    with pytest.raises(ValueError, match="frame_loss must be below 1"):
        Regime.lab(frame_loss=1.0)
    with pytest.raises(ValueError, match="calibration must be"):
        Regime.lab(calibration="perfect")
    with pytest.raises(ValueError, match="unknown effect"):
        LAB.only("wind")
    none = LAB.only()
    assert none.quasi_static and none.dt == LAB.dt and none.frame_loss == 0 and none.calibration == "exact"
    lag = LAB.only("lag")
    assert lag.servo_tau == LAB.servo_tau and lag.tendon_speed == LAB.tendon_speed and lag.latency == 0
    assert LAB.only(*EFFECTS) == LAB.replace(name="+".join(EFFECTS))
    assert LAB.speed_limits(2) == [0.02, 0.01, 0.01, 0.02, 0.01, 0.01]


def test_without_switches_off_only_the_named_effects():
    no_play = LAB.without("backlash")
    assert no_play.backlash == 0 and no_play.name == "lab without backlash"
    assert no_play.replace(backlash=LAB.backlash, name=LAB.name) == LAB  # nothing else changed
    quiet = LAB.without("backlash", "noise")
    assert quiet.tip_noise == 0 and quiet.backlash == 0 and quiet.servo_tau == LAB.servo_tau
    assert quiet.latency == LAB.latency and quiet.calibration == "lab" and quiet.frame_loss == LAB.frame_loss
    no_lag = LAB.without("lag")
    assert no_lag.servo_tau == 0 and no_lag.tendon_speed is None and no_lag.latency == LAB.latency
    assert LAB.without(*EFFECTS).replace(name="none") == LAB.only()
    with pytest.raises(ValueError, match="wind"):
        LAB.without("wind")
    with pytest.raises(ValueError, match="needs effect"):
        LAB.without()


# ---------------------------------------------------------------- SimRobot in the lab
def test_paper_regime_reaches_the_command_and_reports_it():
    robot = SimRobot(SPEC, noise=0.0)
    robot.reset()
    a = torch.zeros(1, 9, dtype=torch.float64)
    a[0, 1] = 0.004
    robot.apply(a)
    obs = robot.measure()
    assert torch.equal(obs.actions, a) and torch.equal(robot.command, a)
    assert torch.allclose(obs.tip, robot.shape.tip, atol=0)


def test_servo_lag_and_speed_limit_by_hand():
    regime = LAB.only("lag")
    robot = SimRobot(SPEC, regime=regime, noise=0.0)
    robot.reset()
    c = torch.zeros(1, 9, dtype=torch.float64)
    c[0, 1], c[0, 0] = 0.0005, 0.010  # a small tendon step (lag-limited), a large extension step (speed-limited)
    alpha = 1 - math.exp(-regime.dt / regime.servo_tau)
    robot.apply(c)
    q = robot.measure().actions[0]
    assert q[1].item() == pytest.approx(alpha * 0.0005, rel=1e-12)
    assert q[0].item() == pytest.approx(regime.extension_speed * regime.dt, rel=1e-12)  # 2 mm in 0.1 s
    robot.apply(c)
    q2 = robot.measure().actions[0]
    assert q2[1].item() == pytest.approx(0.0005 * (1 - (1 - alpha) ** 2), rel=1e-12)
    assert torch.equal(robot.command, c)


def test_backlash_is_a_play_operator_on_the_tendons_only():
    b = 0.0004
    robot = SimRobot(SPEC, regime=LAB.only("backlash").replace(backlash=b), noise=0.0)
    robot.reset()
    path = [0.001, 0.002, 0.0019, 0.0017, 0.0015, 0.0018]
    want = [0.0008, 0.0018, 0.0018, 0.0018, 0.0017, 0.0017]  # out = clamp(out_prev, q - b/2, q + b/2)
    for q, w in zip(path, want):
        a = torch.zeros(1, 9, dtype=torch.float64)
        a[0, 1] = q
        a[0, 0] = q  # the extension has no backlash
        robot.apply(a)
        assert robot.rod_actions[0, 1].item() == pytest.approx(w, abs=1e-15)
        assert robot.rod_actions[0, 0].item() == q and robot.actions[0, 1].item() == q


def test_latency_reports_the_tip_of_one_period_ago():
    robot = SimRobot(SPEC, regime=LAB.only("latency"), noise=0.0)
    robot.reset()
    before = robot.shape.tip.clone()
    a = torch.zeros(1, 9, dtype=torch.float64)
    a[0, 2] = 0.005
    robot.apply(a)
    obs = robot.measure()
    assert torch.equal(obs.tip, before) and torch.equal(obs.actions, a)  # old frame, fresh encoders
    now = robot.shape.tip.clone()
    robot.apply(a)
    assert torch.equal(robot.measure().tip, now)


def test_lost_frames_are_seeded_and_near_their_rate():
    regime = LAB.only("frame_loss").replace(frame_loss=0.3)

    def losses(seed):
        robot = SimRobot(SPEC, regime=regime, seed=seed)
        robot.reset()
        out = []
        for _ in range(200):
            robot.apply(torch.zeros(1, 9))
            out.append(robot.measure().tip is None)
        return out

    a, b = losses(3), losses(3)
    assert a == b and 0.2 < np.mean(a) < 0.4 and losses(4) != a


def test_calibration_error_is_a_fixed_rigid_map_of_the_lab_size():
    robot = SimRobot(SPEC, regime=LAB.only("calibration"), noise=0.0, batch=3, seed=1)
    robot.reset(torch.from_numpy(SPEC.sample_actions(3, np.random.default_rng(0))) * 0.3)
    obs = robot.measure()
    R, t = robot._calib
    c = torch.tensor(CALIB_CENTRE, dtype=torch.float64)
    assert torch.allclose(obs.tip, ((R @ (robot.shape.tip - c).unsqueeze(-1)).squeeze(-1) + c + t), atol=1e-15)
    angle = torch.arccos(((R.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1))
    assert torch.allclose(angle, torch.full((3,), LAB.calib_rotation, dtype=torch.float64), atol=1e-9)
    assert torch.allclose(t.norm(dim=1), torch.full((3,), LAB.calib_offset, dtype=torch.float64))
    assert 0 < (obs.tip - robot.shape.tip).norm(dim=1).max() < 1e-3


def test_identify_servo_lag_recovers_the_time_constant_and_sees_none_in_the_paper_regime():
    for tau in (0.1, 0.2):
        ident = identify_servo_lag(SimRobot(SPEC, regime=LAB.replace(servo_tau=tau)))
        assert ident["tau"] == pytest.approx(tau, rel=1e-3) and ident["residual"] < 1e-8
    assert identify_servo_lag(SimRobot(SPEC))["tau"] == 0.0
    with pytest.raises(ValueError, match="channels"):
        identify_servo_lag(SimRobot(SPEC), channels=[12])


# ---------------------------------------------------------------- controllers
def _obs(q, tip):
    return Observation(tip=tip, points=None, actions=q, time=0.0)


def test_feedforward_with_unit_gain_is_plain_feedback_and_differs_below_it():
    q = torch.zeros(2, 9, dtype=torch.float64)
    tip = torch.tensor([[0.001, 0.0, 0.149], [0.0, 0.002, 0.148]], dtype=torch.float64)
    g1 = torch.tensor([[[0.002, 0.0, 0.15]]] * 2, dtype=torch.float64)
    g2 = g1 + 0.001
    plain, ff = JacobianPolicy(SPEC), JacobianPolicy(SPEC, feedforward=True)
    for g in (g1, g2):
        assert torch.allclose(plain.act(_obs(q, tip), g), ff.act(_obs(q, tip), g), atol=1e-15)
    half, half_ff = JacobianPolicy(SPEC, gain=0.5), JacobianPolicy(SPEC, gain=0.5, feedforward=True)
    half.act(_obs(q, tip), g1), half_ff.act(_obs(q, tip), g1)
    assert not torch.allclose(half.act(_obs(q, tip), g2), half_ff.act(_obs(q, tip), g2))


def test_central_differences_match_autograd():
    from tdcr_lib import prior_shape

    a = torch.from_numpy(SPEC.sample_actions(2, np.random.default_rng(1))) * 0.3
    auto = JacobianPolicy(SPEC)._tip_and_jacobian(a)[1]
    fd = JacobianPolicy(SPEC, lambda x: prior_shape(x, SPEC), jacobian="central")._tip_and_jacobian(a)[1]
    assert torch.allclose(auto, fd, atol=1e-6)


def test_compensation_beats_plain_feedback_on_the_lab_rig_and_open_loop_never_reads_the_camera():
    ref = tr.circle(60)
    start = torch.zeros(2, 9, dtype=torch.float64)
    runs = {}
    for name in ("Jacobian (prior)", study.COMPENSATED, study.OPEN_LOOP):
        ctrl = study.classical_controller(name, SPEC, None, regime=LAB, servo_tau=LAB.servo_tau)  # None: the prior
        runs[name] = track(ctrl, SimRobot(SPEC, regime=LAB, batch=2, seed=2), ref, start_actions=start, settle=30)
    mean = {k: float(np.mean([r.metrics[f"rmse_{a}"] for a in "xyz"])) for k, r in runs.items()}
    assert mean[study.COMPENSATED] < 0.8 * mean["Jacobian (prior)"] < mean[study.OPEN_LOOP], mean
    with pytest.raises(ValueError, match="dt"):
        JacobianPolicy(SPEC, compensate=True, servo_tau=0.1)
    blind = JacobianPolicy(SPEC, feedback=False)
    blind.reset(_obs(torch.zeros(1, 9, dtype=torch.float64), None))
    out = blind.act(_obs(torch.zeros(1, 9, dtype=torch.float64), None), torch.tensor([[[0.01, 0.0, 0.14]]]))
    assert out.shape == (1, 9) and torch.isfinite(out).all()


def test_a_lost_frame_holds_the_last_command_not_the_encoders():
    class Recorder:
        horizon = 1

        def __init__(self):
            self.asked = 0

        def act(self, obs, targets):
            self.asked += 1
            a = torch.zeros_like(obs.actions)
            a[:, 1] = 0.003
            return a

    robot = SimRobot(SPEC, regime=LAB.only("lag", "frame_loss").replace(frame_loss=0.5), seed=0)
    commands = []
    apply = robot.apply
    robot.apply = lambda a: (commands.append(torch.as_tensor(a).clone()), apply(a))[1]
    policy = Recorder()
    res = track(policy, robot, tr.circle(20), settle=0)
    assert res.held_steps > 3 and policy.asked == 20 - res.held_steps
    want = torch.zeros(1, 9, dtype=torch.float64)
    want[0, 1] = 0.003
    first = next(i for i, c in enumerate(commands) if torch.equal(c, want))
    assert all(not c.any() for c in commands[:first])  # lost before the first decision: the reset pose held
    assert all(torch.equal(c, want) for c in commands[first:])  # held steps repeat the command, not the encoders
    assert res.actions[0, 0, 1] < 0.003  # the encoders lag behind it


# ---------------------------------------------------------------- checkpoints
def _flip_a_weight_byte(path):
    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    raw = bytearray(path.read_bytes())
    name_len, extra_len = (
        int.from_bytes(raw[info.header_offset + k : info.header_offset + k + 2], "little") for k in (26, 28)
    )
    at = info.header_offset + 30 + name_len + extra_len + info.file_size // 2
    raw[at] ^= 0x10
    path.write_bytes(bytes(raw))


def test_a_flipped_byte_in_the_weights_is_refused_naming_the_file(tmp_path):
    src = pretrained_path("control_node", 3)
    assert load_checkpoint(src)["weights_sha256"]
    bad = tmp_path / "flipped.pt"
    shutil.copy(src, bad)
    _flip_a_weight_byte(bad)
    assert torch.load(bad, weights_only=True)["state_dict"]  # torch itself reads it without complaint
    with pytest.raises(CheckpointError, match=r"flipped\.pt: the weights do not match their recorded sha256"):
        load_checkpoint(bad)
    legacy = tmp_path / "legacy.pt"
    record = torch.load(src, weights_only=True)
    del record["weights_sha256"]
    torch.save(record, legacy)
    with pytest.raises(CheckpointError, match="legacy.pt: no weights_sha256"):
        load_checkpoint(legacy)
    assert seal_checkpoint(legacy) == load_checkpoint(src)["weights_sha256"]
    assert load_checkpoint(legacy)["git_commit"] == load_checkpoint(src)["git_commit"]


def test_a_policy_records_the_shape_model_it_was_trained_through_only_from_that_very_file(tmp_path):
    from tdcr_lib.learning.checkpoint import seal_shape_model

    shape_src = pretrained_path("shape_node", 3)
    shape = load_checkpoint(shape_src)
    legacy = tmp_path / "policy.pt"
    record = torch.load(pretrained_path("control_node", 3), weights_only=True)
    record.pop("shape_model_sha256", None)  # as policies were written before they recorded it
    record["shape_node"] = shape["created"]
    torch.save(record, legacy)
    assert seal_shape_model(legacy, shape_src) == shape["weights_sha256"]
    after = load_checkpoint(legacy)
    assert after["shape_model_sha256"] == shape["weights_sha256"] and after["git_commit"] == record["git_commit"]
    assert seal_shape_model(legacy, shape_src) == shape["weights_sha256"]  # again: only checked
    other = tmp_path / "other.pt"
    record["shape_node"] = "2000-01-01T00:00:00+00:00"  # trained through some other file
    torch.save(record, other)
    with pytest.raises(CheckpointError, match="not the file it was trained through"):
        seal_shape_model(other, shape_src)
    assert "shape_model_sha256" not in torch.load(other, weights_only=True)
    with pytest.raises(CheckpointError, match="other weights"):
        seal_shape_model(legacy, pretrained_path("shape_node", 3, "plain"))


# ---------------------------------------------------------------- backlash: identification and inverse
def test_identify_backlash_recovers_the_band_through_the_noisy_late_camera():
    from tdcr_lib.control.controllers import identify_backlash

    for band in (0.0002, 0.0004):
        ident = identify_backlash(SimRobot(SPEC, regime=LAB.replace(backlash=band)), channels=[4])
        assert ident["band"] == pytest.approx(band, abs=2e-5), ident["bands"]
        assert ident["channels"] == [4] and min(ident["gains"]) > 1  # the tip moves faster than the tendon
    assert identify_backlash(SimRobot(SPEC, regime=LAB.without("backlash")), channels=[1])["band"] < 2e-5


class _Blind:
    """A robot whose camera never sees the marker, counting its stops."""

    def __init__(self):
        self.robot, self.stops = SimRobot(SPEC, regime=LAB), 0
        self.spec, self.dt = self.robot.spec, self.robot.dt

    def reset(self, *a):
        return self.robot.reset(*a)

    def apply(self, c):
        self.robot.apply(c)

    def measure(self):
        obs = self.robot.measure()
        return Observation(tip=None, points=None, actions=obs.actions, time=obs.time)

    def stop(self):
        self.stops += 1
        self.robot.stop()


def test_identify_backlash_names_a_lost_marker_and_bad_arguments_and_stops_the_robot():
    from tdcr_lib.control.controllers import identify_backlash

    blind = _Blind()
    with pytest.raises(RuntimeError, match="no tip in 6 frames on channel 2"):
        identify_backlash(blind, channels=[2])
    assert blind.stops == 1
    with pytest.raises(ValueError, match="tendon action indices"):
        identify_backlash(SimRobot(SPEC), channels=[0])  # an extension channel has no tendon
    with pytest.raises(ValueError, match="span 0.003, amplitude 0.002"):
        identify_backlash(SimRobot(SPEC), span=0.003)
    with pytest.raises(RuntimeError, match="no motion past a band"):  # a band wider than the span
        identify_backlash(
            SimRobot(SPEC, regime=LAB.replace(backlash=0.0008)), channels=[1], span=0.0008, amplitude=0.002
        )


def test_backlash_inverse_commands_the_encoder_past_the_band_on_the_side_the_rod_moves_to():
    b, half = 0.0004, 0.0002
    kw = dict(compensate=True, dt=0.1, servo_tau=0.0, latency=0, damping=0.005)
    inv, plain = JacobianPolicy(SPEC, backlash=b, **kw), JacobianPolicy(SPEC, **kw)
    q0 = torch.zeros(1, 9, dtype=torch.float64)
    q1 = q0.clone()
    q1[0, [1, 2, 4, 5, 7, 8]] = torch.tensor([1e-3, -1e-3, 1e-3, -1e-3, 1e-3, -1e-3], dtype=torch.float64)
    tendon = torch.tensor([j % 3 != 0 for j in range(9)])
    rod = torch.where(tendon, q1 - half * torch.sign(q1), q1)  # the rod trails the encoders by half the band
    tip = torch.tensor([[0.0, 0.0, 0.15]], dtype=torch.float64)
    goal = torch.tensor([[[0.004, -0.003, 0.149]]], dtype=torch.float64)
    inv.act(_obs(q0, tip), goal), plain.act(_obs(q0, tip), goal)
    c_inv = inv.act(_obs(q1, tip), goal)
    c_plain = plain.act(_obs(rod, tip), goal)  # the same law on the rod's position
    step = c_plain - rod
    expect = torch.where(tendon, c_plain + torch.sign(step) * half, c_plain)
    assert torch.allclose(c_inv, expect, atol=1e-12)
    moved = (c_inv - q1)[0, tendon]
    continued, reversed_ = (
        (torch.sign(step) == torch.sign(q1))[0, tendon],
        (torch.sign(step) == -torch.sign(q1))[0, tendon],
    )
    assert continued.any() and reversed_.any()  # the goal moves some tendons on and takes others back
    # on: the encoder moves by the rod's step; back: it first crosses the whole band
    assert torch.allclose(moved[continued], step[0, tendon][continued], atol=1e-12)
    assert torch.allclose(
        moved[reversed_], step[0, tendon][reversed_] - b * torch.sign(q1[0, tendon][reversed_]), atol=1e-12
    )
    with pytest.raises(ValueError, match="needs compensate=True"):
        JacobianPolicy(SPEC, backlash=b)
    with pytest.raises(ValueError, match="backlash must be a dead band"):
        JacobianPolicy(SPEC, backlash=-b, **kw)
    with pytest.raises(ValueError, match="compensated row only"):
        study.classical_controller(study.UNCOMPENSATED[0], SPEC, None, backlash=b)


def test_backlash_inverse_tracks_better_than_the_compensated_law_on_a_rig_with_backlash():
    from tdcr_lib.control.controllers import identify_backlash

    rig = LAB.replace(backlash=0.0003, tip_noise=0.0, frame_loss=0.0)
    band = identify_backlash(SimRobot(SPEC, regime=rig), channels=[1])["band"]
    tau = identify_servo_lag(SimRobot(SPEC, regime=rig))["tau"]
    ref = {"circle": study.trajectories_at(10.0, rig.dt)["circle"][:60]}
    rows = {
        name: study.classical_controller(study.COMPENSATED, SPEC, None, regime=rig, servo_tau=tau, backlash=b)
        for name, b in (("plain", 0.0), ("inverse", band))
    }
    ev = study.evaluate(
        rows, ref, lambda b, s: SimRobot(SPEC, batch=b, seed=s, regime=rig), spec=SPEC, n_runs=2, seed=3
    )
    assert ev.summary("inverse")[0] < 0.7 * ev.summary("plain")[0], (ev.summary("inverse"), ev.summary("plain"))
