"""The digital twin: the rendered camera and the tracker against the known tip, the
marker occluded (dropout through the safety layer), and the closed loop with the camera."""

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec
from tdcr_lib.control.controllers import JacobianPolicy
from tdcr_lib.control.tracking import track
from tdcr_lib.robots.hardware import MarkerLostError, SafetyLayer
from tdcr_lib.robots.sim import TwinRobot, TwinScene, camera_looking_at

SPEC = RobotSpec.paper(3)
BOUNDS = np.asarray(SPEC.action_bounds)


@pytest.fixture(scope="module")
def twin():
    robot = TwinRobot(SPEC, seed=0)
    yield robot
    robot.close()


def test_camera_pose_helper_and_render_intrinsics():
    tf = camera_looking_at((0, 0, 0.36), (0, 0, 0))
    assert np.allclose(tf.R, [[1, 0, 0], [0, -1, 0], [0, 0, -1]]) and np.allclose(tf.t, [0, 0, 0.36])
    K = TwinScene.render_intrinsics((640, 480), 600.0, 2).K
    assert K[0, 2] == 319.75 and K[1, 2] == 239.25
    with pytest.raises(ValueError, match="parallel"):
        camera_looking_at((0, 0, 1), (0, 0, 0), up=(0, 0, 1))


def test_tracker_median_error_under_1mm_across_the_workspace(twin):
    """Rendered 640x480 frames at 40 random poses (actions uniform within 30 % of the
    bounds): the tracked tip against the true tip."""
    rng = np.random.default_rng(7)
    errors, missed = [], 0
    for _ in range(40):
        twin.reset(torch.from_numpy(rng.uniform(-0.3, 0.3, (1, 9)) * BOUNDS))
        obs = twin.measure()
        if obs.tip is None:
            missed += 1
            continue
        errors.append(float((obs.tip - twin.shape.tip).norm()) * 1e3)
    assert missed <= 8, f"marker missed in {missed} of 40 frames"
    assert np.median(errors) < 1.0, f"median tip error {np.median(errors):.3f} mm"


def test_occluded_marker_is_held_then_stopped_by_the_safety_layer(twin):
    safe = SafetyLayer(twin, lost_timeout=1.0)  # dt 0.5 s
    obs = safe.reset()
    assert obs.tip is not None
    twin.scene.occlude(True)
    try:
        held = safe.robot.shape.tip.clone()
        with pytest.raises(MarkerLostError, match="not measured for 1.50 s"):
            track(JacobianPolicy(SPEC), safe, np.array([[0.03, 0.0, 0.12]] * 10), settle=0)
        assert torch.equal(twin.shape.tip, held)  # nothing moved while the marker was lost
        assert safe.summary()["hold"] >= 2
    finally:
        twin.scene.occlude(False)
    assert twin.measure().tip is not None


def test_closed_loop_with_the_camera(twin):
    ref = np.stack([0.03 * np.cos(np.linspace(0, 1, 8)), 0.03 * np.sin(np.linspace(0, 1, 8)), np.full(8, 0.12)], 1)
    res = track(JacobianPolicy(SPEC), SafetyLayer(twin, max_step=0.3), ref, settle=8)
    assert res.held_steps == 0
    assert res.metrics["mean_dist"] < 3.0, res.metrics


def test_the_frame_log_scores_the_tracker_in_the_loop():
    """``frame_log`` records each frame's tracked error beside the same frame judged alone;
    ``tracker_in_loop`` tabulates both (the ambiguity resolution itself: test_hardware)."""
    from tdcr_lib.experiments.camera_study import tracker_in_loop

    log = []
    robot = TwinRobot(SPEC, seed=3, frame_log=log)
    try:
        ref = np.stack([0.03 * np.cos(np.linspace(0, 1, 6)), 0.03 * np.sin(np.linspace(0, 1, 6)), np.full(6, 0.12)], 1)
        track(JacobianPolicy(SPEC), SafetyLayer(robot, max_step=0.3), ref, settle=4)
    finally:
        robot.close()
    assert len(log) >= 10 and {"error_mm", "alone_mm", "ambiguous"} <= set(log[0])
    stats, md = tracker_in_loop(log)
    assert stats["error_mm"]["frames"] == len(log) and stats["error_mm"]["median"] < 1.0
    assert "each frame alone" in md and f"of {len(log)} frames" in md
    with pytest.raises(ValueError, match="empty"):
        tracker_in_loop([])


def test_recorded_frames_replay_through_the_video_camera(twin, tmp_path):
    """Frames of the twin written to a video file, read back by VideoFileCamera, tracked:
    the replay path a lab uses to re-run the tracker offline."""
    import cv2

    from tdcr_lib.robots.hardware import CameraError, VideoFileCamera

    path = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    assert writer.isOpened()
    truth = []
    for k in range(5):
        twin.reset(torch.from_numpy(np.full((1, 9), 0.05 * k) * BOUNDS))
        twin.measure()
        writer.write(twin.last_frame)
        truth.append(twin.shape.tip[0].numpy())
    writer.release()
    with VideoFileCamera(path) as cam:
        assert (cam.width, cam.height) == (640, 480)
        for k in range(5):
            frame, t = cam.read()
            assert t == pytest.approx(k / 30.0)
            det = twin.tracker.detect(frame)
            assert det is not None and np.linalg.norm(det.tip - truth[k]) < 2e-3  # JPEG-compressed frames
        with pytest.raises(CameraError, match="ended after 5 frames"):
            cam.read()


def test_obstacles_are_drawn(twin):
    twin.reset()
    before = twin.scene.render().astype(int)
    twin.scene.add_sphere((0.0, 0.04, 0.08), 0.01)
    after = twin.scene.render().astype(int)
    assert np.abs(after - before).max() > 100  # the sphere shows in the frame
    twin.scene.clear_obstacles()
    assert np.abs(twin.scene.render().astype(int) - before).max() < 30  # only sensor noise left


def test_the_twin_calibrated_as_a_lab_does_and_driven_in_the_lab_regime():
    """calibrate_twin: chessboard intrinsics near the renderer's, a rigid fit of jig poses;
    the lab twin renders the one-period-old shape, reads fresh encoders, and is tracked with
    the calibrated camera."""
    from tdcr_lib import Regime
    from tdcr_lib.robots.sim import calibrate_twin

    scene = TwinScene(SPEC, seed=1)
    calib = calibrate_twin(scene, views=12, jig_poses=8, check_poses=8, seed=1)
    K, K0 = calib.intrinsics.K, scene.intrinsics.K
    assert calib.views >= 10 and calib.reprojection_rms < 0.5
    assert abs(K[0, 0] - K0[0, 0]) < 6 and abs(K[0, 2] - K0[0, 2]) < 4 and abs(K[1, 2] - K0[1, 2]) < 4
    assert calib.rigid_residual < 1e-3 and calib.check["rmse"] < 2.0 and calib.check["poses"] >= 6
    lab = Regime.lab(frame_loss=0.0)
    twin = TwinRobot(SPEC, regime=lab, scene=scene, calibration=calib, seed=1)
    assert twin.tracker.camera_to_base is calib.camera_to_base
    twin.reset()
    before = twin.shape.tip.clone()
    a = torch.zeros(1, 9, dtype=torch.float64)
    a[0, 1] = 0.004
    twin.apply(a)
    obs = twin.measure()
    assert obs.actions[0, 1].item() < 0.004  # the servo lags the command
    assert (obs.tip - before).norm() < 2e-3 < (twin.shape.tip - before).norm()  # the frame shows the old pose
    twin.close()  # a shared scene stays open
    scene.render()
    scene.close()


def test_twin_selection_set_scores_candidates_with_the_camera_in_the_loop():
    """``lab-candidates --selection --twin``: the candidates and the classical rows on the
    calibrated twin in the lab regime, through the safety layer, on the selection seeds, the two
    backlash-inverse rows (the band identified on the twin) last; a row's 'targets met' agrees with its
    own numbers (0.7, 1.0 and 3 mm per trajectory)."""
    from tdcr_lib import load_pretrained
    from tdcr_lib.experiments.camera_study import TWIN_SELECTION_SEED, twin_selection_set
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, OFFSET_INVERSE
    from tdcr_lib.experiments.study import LAB_POLICY_TARGETS as lim

    assert TWIN_SELECTION_SEED >= 1000  # notebook 05 uses 0, 1 and 100
    table = twin_selection_set(
        SPEC,
        load_pretrained("shape_node", n_segments=3),
        ["shipped"],
        n_runs=1,
        period=2.0,
        gains=(1.0,),
        trajectories=("circle",),
        inverse_gains=(0.3,),
        log=lambda *a: None,
    )
    lines = table.splitlines()
    assert "targets met" in lines[0] and "Circle" in lines[0] and len(lines) == 5
    assert lines[3].startswith(f"| {BACKLASH_INVERSE}, K = 0.3 |")  # the laws a residual acts on, last
    assert lines[4].startswith(f"| {OFFSET_INVERSE}, K = 0.3 |")
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[0] == "shipped"
    unc, comp, peak = (float(x) for x in cells[1].split(" / "))
    assert min(unc, comp, peak) > 0 and np.isfinite([unc, comp, peak]).all()
    met = (unc <= lim["to_uncompensated"]) + (comp <= lim["to_compensated"]) + (peak <= lim["max_error_mm"])
    assert cells[-2] == f"{met} of 3"
    assert "max after the first 1 s" in lines[0] and 0 < float(cells[-1]) <= peak  # the start left out
