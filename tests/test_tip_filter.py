"""TipFilter: each tracked tip weighted by the tracker's noise estimate against a model's tip;
ViewNoise, the tracker's estimate; tip_std through the twin and the safety layer."""

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec
from tdcr_lib.robots.hardware import SafetyLayer
from tdcr_lib.robots.hardware.aruco import ViewNoise
from tdcr_lib.robots.robot import Observation, Robot
from tdcr_lib.robots.tip_filter import TipFilter
from tdcr_lib.rods.prior import prior_closed_form

SPEC = RobotSpec.paper(3)


def model(actions):
    return prior_closed_form(actions, SPEC)


class Scripted(Robot):
    """A robot whose encoders stay at ``q`` and whose frames are the model's tip plus scripted
    offsets, each with a scripted ``tip_std`` (``None`` entries: a lost frame)."""

    def __init__(self, offsets, stds):
        self.spec, self.dt = SPEC, 0.1
        self.q = torch.zeros(1, SPEC.n_actions, dtype=torch.float64)
        self.q[0, 1] = 0.003
        self.offsets, self.stds, self.k = list(offsets), list(stds), 0
        self.applied = []

    def _obs(self):
        off, std = self.offsets[self.k], self.stds[self.k]
        self.k += 1
        if off is None:
            return Observation(tip=None, points=None, actions=self.q.clone(), time=0.1 * self.k)
        tip = model(self.q).tip + torch.as_tensor(off, dtype=torch.float64)
        s = None if std is None else torch.tensor([std], dtype=torch.float64)
        return Observation(tip=tip, points=None, actions=self.q.clone(), time=0.1 * self.k, tip_std=s)

    def reset(self, actions=None):
        self.k = 0
        return self._obs()

    def apply(self, actions):
        self.applied.append(actions)

    def measure(self):
        return self._obs()


def test_view_noise_grows_towards_face_on_and_is_capped():
    v = ViewNoise()
    assert v(45.0) == v(20.0) == pytest.approx(0.00033)
    assert v(10.0) == pytest.approx(2 * 0.00033)
    assert v(1.0) == v(0.0) == pytest.approx(2.24 * 0.00033)
    for bad in (dict(sigma=0.0), dict(face_on=-1.0), dict(max_factor=0.5)):
        with pytest.raises(ValueError, match="ViewNoise"):
            ViewNoise(**bad)


def test_clean_frames_pass_bit_for_bit_and_noisy_ones_move_the_offset_by_their_weight():
    s = 0.00033
    d1, d2 = np.array([1e-3, 0, 0]), np.array([3e-3, 0, 0])
    robot = TipFilter(Scripted([d1, d1, d2, None, d1, d2], [s, s, 2 * s, None, None, s]), model, latency=0)
    first = robot.reset()
    assert torch.equal(first.tip, model(robot.robot.q).tip + torch.as_tensor(d1))  # the first frame sets it
    raw = robot.robot._obs
    robot.robot.k = 1
    clean = robot.measure()
    robot.robot.k = 1
    assert torch.equal(clean.tip, raw().tip)  # as clean as sigma: the observation itself
    robot.robot.k = 2
    noisy = robot.measure()  # twice sigma: a quarter of the way from 1 mm to 3 mm
    base = model(robot.robot.q).tip
    assert (noisy.tip - base)[0, 0].item() == pytest.approx(1.5e-3, abs=1e-12)
    assert noisy.tip_std.item() == pytest.approx(s)
    assert robot.measure().tip is None  # a lost frame passes as lost, the offset held
    assert torch.equal(robot.measure().tip, base + torch.as_tensor(d1))  # no tip_std: weight 1
    assert robot.weights == [1.0, 1.0, 0.25, 1.0]  # a lost frame has no weight
    robot.apply(torch.zeros(1, SPEC.n_actions))
    assert len(robot.robot.applied) == 1  # commands pass through


def test_the_offset_pairs_each_frame_with_the_encoders_it_shows():
    """latency 1: a frame is compared with the model at the previous encoder reading."""
    s = 0.00033
    inner = Scripted([[0, 0, 0]] * 3, [s, 2 * s, 2 * s])
    robot = TipFilter(inner, model, latency=1)
    robot.reset()
    q0 = inner.q.clone()
    inner.q = inner.q.clone()
    inner.q[0, 1] = 0.006  # the encoders moved; the scripted frame follows the new pose
    obs = robot.measure()
    # offset of that frame against the model one period back, weighted by a quarter
    jump = model(inner.q).tip - model(q0).tip
    assert torch.allclose(obs.tip, model(q0).tip + 0.25 * jump, atol=1e-12)


def test_bad_settings_and_bad_noise_are_errors():
    inner = Scripted([[0, 0, 0]], [float("nan")])
    with pytest.raises(TypeError, match="wraps a Robot"):
        TipFilter(object(), model)
    with pytest.raises(TypeError, match="model"):
        TipFilter(inner, 3)
    with pytest.raises(ValueError, match="latency"):
        TipFilter(inner, model, latency=-1)
    with pytest.raises(ValueError, match="sigma"):
        TipFilter(inner, model, sigma=0)
    with pytest.raises(ValueError, match="tip_std"):
        TipFilter(inner, model).reset()


def test_safety_layer_keeps_tip_std_and_drops_it_with_the_tip():
    s = 0.00033
    layer = SafetyLayer(Scripted([[0, 0, 0], [0, 0, 99.0]], [2 * s, 2 * s]))
    assert layer.reset().tip_std.item() == pytest.approx(2 * s)
    bad = layer.measure()  # beyond the reach: no tip, and so no noise estimate
    assert bad.tip is None and bad.tip_std is None


def test_the_twin_reports_the_trackers_noise_and_filters_through_the_safety_layer():
    from tdcr_lib.robots.sim import TwinRobot

    twin = TwinRobot(SPEC, seed=0)
    robot = SafetyLayer(TipFilter(twin, model, latency=twin.regime.latency))
    try:
        obs = robot.reset()
        det = twin.last_detection
        assert det is not None and det.tip_std == pytest.approx(ViewNoise()(det.view_angle))
        assert obs.tip_std is not None and torch.equal(robot.shape.tip, twin.shape.tip)  # passed through
        assert (obs.tip - twin.shape.tip).norm() < 2e-3
    finally:
        robot.close()


def test_tracker_noise_by_view_bins_the_frame_log():
    from tdcr_lib.experiments.camera_study import tracker_noise_by_view

    log = [{"error_mm": 0.5, "view_angle": 45.0}] * 30 + [{"error_mm": 1.0, "view_angle": 8.0}] * 10
    log += [{"error_mm": float("nan"), "view_angle": float("nan")}]  # a frame without a tip
    rows, md = tracker_noise_by_view(log)
    assert [r["bin"] for r in rows] == ["0-10", "40-90"] and [r["frames"] for r in rows] == [10, 30]
    assert rows[0]["std_mm"] == pytest.approx(1 / np.sqrt(3)) and rows[1]["std_mm"] == pytest.approx(0.5 / np.sqrt(3))
    # 8 degrees: 20 / 8 = 2.5 times sigma, capped at 2.24
    assert rows[0]["estimate_mm"] == pytest.approx(0.33 * 2.24) and rows[1]["estimate_mm"] == pytest.approx(0.33)
    assert "ViewNoise" in md
    with pytest.raises(ValueError, match="no frame"):
        tracker_noise_by_view([{"error_mm": float("nan"), "view_angle": float("nan")}])


def test_a_shape_node_runs_through_its_compiled_engine_with_the_same_tips():
    from tdcr_lib.pretrained import load_pretrained

    shape = load_pretrained("shape_node", n_segments=3)
    inner = Scripted([np.zeros(3)] * 4, [0.00033] * 4)
    robot = TipFilter(inner, shape, latency=1)
    assert robot._tip_of is not None
    q = inner.q.clone()
    with torch.no_grad():
        module_tip = shape(q.float()).tip.double()
    assert torch.allclose(robot._model_tip(q), module_tip, atol=1e-7)  # float32 module against float64 engine
    assert robot._model_tip(q).dtype == torch.float64
    assert TipFilter(inner, model)._tip_of is None  # any other model is called as it is
