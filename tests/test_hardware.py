"""The hardware layer without hardware: the serial protocol against a fake firmware on a
pseudo-terminal (real pyserial on the host side), the safety layer, calibration files
and chessboard calibration on synthetic views."""

import json
import os
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec
from tdcr_lib.control.tracking import track
from tdcr_lib.robots.hardware import (
    ArucoTracker,
    CalibrationError,
    CameraIntrinsics,
    CameraSource,
    HardwareConfig,
    HardwareRobot,
    MarkerLostError,
    MotorError,
    MotorMap,
    MotorProtocolError,
    MotorTimeoutError,
    RigidTransform,
    SafetyError,
    SafetyLayer,
    TendonMotorDriver,
    calibrate_chessboard,
    connect,
    fit_rigid_transform,
    logitech_like,
)
from tdcr_lib.robots.hardware.fake_firmware import FakeFirmware
from tdcr_lib.robots.hardware.protocol import ProtocolError, crc16, decode, encode
from tdcr_lib.robots.robot import Observation, SimRobot

SPEC = RobotSpec.paper(3)
B = torch.as_tensor(SPEC.action_bounds, dtype=torch.float64)


# ---------------------------------------------------------------- protocol
def test_frames_round_trip_and_bad_frames_are_named():
    assert crc16(b"123456789") == 0x29B1
    frame = encode("MOVE", 17, 0, 1500, -1500)
    assert frame.startswith(b"MOVE 17 0 1500 -1500*") and frame.endswith(b"\n")
    assert decode(frame) == ("MOVE", 17, ["0", "1500", "-1500"])
    assert decode(frame[:-1] + b"\r\n")[0] == "MOVE"
    with pytest.raises(ProtocolError, match="no newline"):
        decode(frame[:-1])
    with pytest.raises(ProtocolError, match="bad checksum"):
        decode(frame.replace(b"1500 ", b"1501 ", 1))
    with pytest.raises(ProtocolError, match="no '\\*XXXX' checksum"):
        decode(b"ACK 3\n")
    with pytest.raises(ProtocolError, match="non-integer sequence"):
        body = b"ACK x"
        decode(body + b"*%04X\n" % crc16(body))
    with pytest.raises(ValueError, match="sequence number"):
        encode("PING", 70000)


# ---------------------------------------------------------------- driver vs fake firmware
def test_driver_moves_reads_and_stops_on_close():
    with FakeFirmware(9) as fw:
        with TendonMotorDriver(fw.port, 9) as drv:
            assert drv.version == "fake-1.0"
            drv.move([10, -20, 30, 0, 0, 0, 0, 0, 5])
            assert fw.moving and drv.read() == [10, -20, 30, 0, 0, 0, 0, 0, 5]
        assert fw.log[-1] == "STOP" and not fw.moving and drv.stopped


@pytest.mark.parametrize(
    "fault,error,message",
    [
        ("bad_checksum", MotorProtocolError, "bad checksum"),
        ("malformed", MotorProtocolError, "checksum"),
        ("truncated", MotorTimeoutError, "incomplete reply"),
        ("wrong_seq", MotorProtocolError, "does not answer MOVE"),
        ("refuse", MotorError, "error 5 \\(motor fault\\)"),
        ("silent", MotorTimeoutError, "no reply from .* to MOVE"),
    ],
)
def test_every_line_fault_is_a_clear_error_and_leaves_the_motors_commanded_to_stop(fault, error, message):
    with FakeFirmware(9, fault=fault, fault_on=("MOVE",), fault_after=1) as fw:
        drv = TendonMotorDriver(fw.port, 9, timeout=0.1)
        drv.move([1] * 9)  # the first MOVE is clean
        assert fw.moving
        with pytest.raises(error, match=message):
            drv.move([2] * 9)
        assert fw.log[-1] == "STOP" and not fw.moving and drv.stopped


def test_a_silent_port_times_out_and_the_firmware_watchdog_stops_the_motors():
    with FakeFirmware(9, fault="silent", fault_on=("READ", "STOP"), watchdog_s=0.15) as fw:
        drv = TendonMotorDriver(fw.port, 9, timeout=0.1)
        drv.move([3] * 9)
        with pytest.raises(MotorTimeoutError, match="no reply .* to READ"):
            drv.read()
        assert fw.log[-1] == "STOP" and not fw.moving  # STOP was commanded (and executed)
        assert not drv.stopped  # ... but could not be acknowledged
        with pytest.raises(MotorTimeoutError):
            drv.stop()
    with FakeFirmware(9, watchdog_s=0.1) as fw:  # the host goes quiet mid-motion
        drv = TendonMotorDriver(fw.port, 9, timeout=0.1)
        drv.move([4] * 9)
        time.sleep(0.35)
        assert not fw.moving and fw.watchdog_trips == 1


def test_no_firmware_at_all_and_a_wrong_channel_count():
    master, slave = os.openpty()
    try:
        with pytest.raises(MotorTimeoutError, match="no reply from .* to PING"):
            TendonMotorDriver(os.ttyname(slave), 9, timeout=0.1)
    finally:
        os.close(master), os.close(slave)
    with pytest.raises(MotorError, match="cannot open serial port"):
        TendonMotorDriver("/dev/does-not-exist", 9)
    with FakeFirmware(6) as fw:
        with pytest.raises(MotorError, match="drives 6 channels, expected 9"):
            TendonMotorDriver(fw.port, 9)


def test_motor_map(tmp_path):
    m = MotorMap.identity(9, limit_um=20_000)
    assert m.channels(np.full(9, 0.001)) == [1000] * 9
    assert np.allclose(m.actions([1000] * 9), 0.001)
    with pytest.raises(MotorError, match="channel 0 target 30000 um is outside its travel"):
        m.channels(np.r_[0.03, np.zeros(8)])
    again = MotorMap.load(m.save(tmp_path / "map.json"))
    assert again == m
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="cannot read a motor map"):
        MotorMap.load(tmp_path / "bad.json")


# ---------------------------------------------------------------- safety layer
class CountingSim(SimRobot):
    def __init__(self, *a, lose=(), **k):
        super().__init__(*a, **k)
        self.stops, self.applied, self.lose = 0, [], set(lose)

    def stop(self):
        self.stops += 1

    def apply(self, actions):
        self.applied.append(torch.as_tensor(actions).clone())
        super().apply(actions)

    def measure(self):
        obs = super().measure()
        if self._steps in self.lose:
            return Observation(tip=None, points=None, actions=obs.actions, time=obs.time)
        return obs


def test_safety_clamps_and_rate_limits_with_reports():
    robot = CountingSim(SPEC)
    with SafetyLayer(robot, max_step=0.1) as safe:
        safe.reset()
        safe.apply(B * 0.05)  # within the rate limit
        safe.apply(B * 2.0)  # out of bounds and too fast
        assert torch.allclose(robot.applied[-1], B * 0.15)
        kinds = safe.summary()
        assert kinds["clamp"] == 1 and kinds["rate_limit"] == 1
        assert "clamped to" in [e for e in safe.events if e.kind == "clamp"][0].detail
    assert robot.stops == 1  # the context manager stopped it


@pytest.mark.parametrize(
    "bad,match",
    [(torch.full((1, 9), float("nan")), "non-finite action nan"), (torch.zeros(1, 7), "actions must have shape")],
)
def test_safety_refuses_nan_and_wrong_shapes_and_stops(bad, match):
    robot = CountingSim(SPEC)
    safe = SafetyLayer(robot)
    safe.reset()
    with pytest.raises(SafetyError, match=match):
        safe.apply(bad)
    assert robot.stops == 1 and len(robot.applied) == 0


def test_lost_marker_holds_then_stops():
    robot = CountingSim(SPEC, dt=0.5, lose={2, 3, 4, 5, 6})
    safe = SafetyLayer(robot, lost_timeout=1.0, blind_s=0.0)  # hold from the first lost frame
    safe.reset()
    step = B * 0.01
    safe.apply(step)
    assert safe.measure().tip is not None
    safe.apply(step * 2)  # step 2: lost from here
    assert safe.measure().tip is None and safe.marker_lost
    safe.apply(step * 3)  # held: the command is ignored
    assert torch.allclose(robot.applied[-1], step * 2)
    safe.measure()  # t = 1.5 s: lost for 0.5 s
    safe.apply(step * 4)
    safe.measure()  # lost for 1.0 s: still within the timeout
    safe.apply(step * 5)
    with pytest.raises(MarkerLostError, match="not measured for 1.50 s"):
        safe.measure()
    assert robot.stops == 1 and safe.summary()["hold"] == 3


def test_lost_marker_passes_commands_for_blind_s_then_holds_then_stops():
    """With ``blind_s``, a controller's dead-reckoned commands go out (rate-limited) for the
    first ``blind_s`` seconds of a loss; then the layer holds them; the timeout still stops."""
    robot = CountingSim(SPEC, dt=0.5, lose={2, 3, 4, 5, 6})
    safe = SafetyLayer(robot, lost_timeout=1.0, blind_s=0.5, max_step=0.1)
    safe.reset()
    step = B * 0.01
    safe.apply(step)
    safe.measure()
    safe.apply(step * 2)
    assert safe.measure().tip is None  # t = 1.0 s, lost from here
    safe.apply(B * 2.0)  # lost for 0 s: passes, still clamped and rate-limited
    assert torch.allclose(robot.applied[-1], step * 2 + B * 0.1)
    safe.measure()  # t = 1.5 s: lost for 0.5 s = blind_s: held from here
    safe.apply(step * 5)
    assert torch.allclose(robot.applied[-1], step * 2 + B * 0.1)
    safe.measure()  # lost for 1.0 s
    safe.apply(step * 6)
    with pytest.raises(MarkerLostError, match="not measured for 1.50 s"):
        safe.measure()
    assert robot.stops == 1 and safe.summary()["hold"] == 2


class Greedy:
    """A policy that asks for far more than the rate limit every step (a dead-reckoned
    ``skip`` too) and records what it is told went out."""

    horizon = 1

    def __init__(self, reach=0.5):
        self.sent, self.asked, self.reach = [], [], reach

    def act(self, obs, window):
        self.asked.append(obs.actions + B * self.reach)
        return self.asked[-1].clone()

    def skip(self, obs, window):
        return self.act(obs, window)

    def command_sent(self, command):
        self.sent.append(command.clone())


def test_track_tells_the_policy_what_the_safety_layer_sent_and_holds_it():
    """Through the safety layer the loop holds what went out (rate-limited, or held after
    ``blind_s``) and tells a policy with ``command_sent`` every time it differs from its
    command; straight onto the robot (nothing reports what it applied) nothing is told."""
    robot = CountingSim(SPEC, dt=0.5, lose={4, 5})
    policy = Greedy()
    safe = SafetyLayer(robot, max_step=0.1, lost_timeout=1.0, blind_s=0.5)
    track(policy, safe, np.full((4, 3), [0.0, 0.0, 0.2]), settle=2)
    assert len(policy.sent) == len(robot.applied) == 6  # every step was rate-limited or held
    for told, applied, asked in zip(policy.sent, robot.applied, policy.asked, strict=False):
        assert torch.equal(told, applied) and not torch.equal(told, asked)
    assert safe.summary()["hold"] == 1  # the last step: lost for 0.5 s, the command held
    assert torch.equal(robot.applied[5], robot.applied[4]) and torch.equal(policy.sent[5], robot.applied[4])
    direct = Greedy(reach=0.1)
    track(direct, CountingSim(SPEC, dt=0.5), np.full((4, 3), [0.0, 0.0, 0.2]), settle=2)
    assert direct.sent == []


@pytest.mark.parametrize("blind", [-0.1, 1.5, float("nan")])
def test_blind_s_outside_the_timeout_is_refused_by_value(blind):
    with pytest.raises(ValueError, match="blind_s must be in"):
        SafetyLayer(CountingSim(SPEC), lost_timeout=1.0, blind_s=blind)


def test_marker_found_again_resumes():
    robot = CountingSim(SPEC, dt=0.5, lose={1})
    safe = SafetyLayer(robot, lost_timeout=1.0, blind_s=0.0)
    safe.reset()
    safe.apply(B * 0.01)
    assert safe.measure().tip is None
    safe.apply(B * 0.02)  # held
    assert safe.measure().tip is not None and not safe.marker_lost
    safe.apply(B * 0.03)
    assert torch.allclose(robot.applied[-1], B * 0.03)
    assert "marker_found" in safe.summary()


def test_implausible_tip_counts_as_lost():
    class Far(CountingSim):
        def measure(self):
            obs = super().measure()
            return Observation(
                tip=torch.full((1, 3), 5.0, dtype=torch.float64), points=None, actions=obs.actions, time=obs.time
            )

    safe = SafetyLayer(Far(SPEC))
    assert safe.reset().tip is None and safe.summary()["implausible_tip"] == 1


# ---------------------------------------------------------------- hardware robot, end to end with a fake rig
class StillCamera(CameraSource):
    """Frames of the twin at fixed poses would need pybullet; a blank frame: the marker is
    never seen (the lost-marker path)."""

    width, height = 640, 480

    def __init__(self):
        self.closed = False

    def read(self):
        return np.full((480, 640, 3), 255, np.uint8), time.monotonic()

    def close(self):
        self.closed = True


class FixedTracker:
    """The marker always seen at the straight pose."""

    def detect(self, frame):
        return type("Detection", (), {"tip": np.array([0.0, 0.0, 0.15])})()


def _files(tmp_path, port):
    logitech_like().save(tmp_path / "cam.json")
    RigidTransform(np.eye(3), np.zeros(3)).save(tmp_path / "base.json")
    cfg = {
        "port": port,
        "intrinsics": "cam.json",
        "camera_to_base": "base.json",
        "dt": 0.01,
        "settle_s": 0.0,
        "lost_timeout": 0.05,
        "timeout": 0.1,
    }
    (tmp_path / "robot.json").write_text(json.dumps(cfg))
    return tmp_path / "robot.json"


def test_connect_runs_the_rig_and_ctrl_c_stops_the_motors(tmp_path):
    class Interrupting:
        def act(self, obs, targets):
            raise KeyboardInterrupt

    with FakeFirmware(9) as fw:
        safe = connect(_files(tmp_path, fw.port), SPEC, camera=StillCamera())
        assert isinstance(safe.robot, HardwareRobot)
        assert safe.blind_s == 0.05  # the default blind window, cut to the config's shorter timeout
        with pytest.raises(MarkerLostError):  # a blank camera: hold, then stop
            track(Interrupting(), safe, np.array([[0.0, 0.0, 0.15]] * 20), settle=0)
        assert fw.log[-1] == "STOP" and not fw.moving

    with FakeFirmware(9) as fw:
        robot = HardwareRobot(SPEC, TendonMotorDriver(fw.port, 9), StillCamera(), FixedTracker(), dt=0.01, settle_s=0.0)
        with pytest.raises(KeyboardInterrupt):
            track(Interrupting(), SafetyLayer(robot), np.array([[0.0, 0.0, 0.15]] * 5), settle=0)
        assert fw.log[-3:] == ["MOVE", "READ", "STOP"] and not fw.moving  # reset moved and read, Ctrl-C stopped


def test_one_connection_serves_many_runs_and_closing_stops_and_releases(tmp_path):
    class Still:
        def act(self, obs, targets):
            return obs.actions

    with FakeFirmware(9) as fw:
        path = _files(tmp_path, fw.port)
        cameras = []
        for _attempt in range(2):  # a second connect() after the first one closed
            cameras.append(StillCamera())
            with connect(path, SPEC, camera=cameras[-1]) as robot:
                robot.robot.tracker = FixedTracker()
                opened = fw.log.count("PING")
                for _ in range(3):  # three runs on one connection: the port stays open
                    res = track(Still(), robot, np.array([[0.0, 0.0, 0.15]] * 4), settle=0)
                    assert res.tips.shape == (1, 4, 3) and robot.robot.driver._ser.is_open
                assert fw.log.count("PING") == opened  # no reconnect between runs
                assert fw.log[-1] == "STOP"
            assert not robot.robot.driver._ser.is_open and cameras[-1].closed and not fw.moving
            robot.close()  # twice is harmless
        assert fw.log.count("PING") == 2


def test_observation_actions_are_the_encoders_read_from_the_motors():
    with FakeFirmware(9) as fw:
        robot = HardwareRobot(SPEC, TendonMotorDriver(fw.port, 9), StillCamera(), FixedTracker(), dt=0.01, settle_s=0.0)
        robot.reset()
        a = torch.zeros(1, 9, dtype=torch.float64)
        a[0, 1] = 0.0025
        robot.apply(a)
        fw.positions[1] = 2000  # the motor is still on its way: 2.0 of 2.5 mm
        obs = robot.measure()
        assert obs.actions[0, 1].item() == pytest.approx(0.002) and fw.log[-1] == "READ"
        robot.close()
        assert fw.log[-1] == "STOP"


def test_connect_builds_the_cube_tracker(tmp_path):
    path = _files(tmp_path, "unused")
    cfg = json.loads(path.read_text())
    cfg.update(marker_layout="cube", cube_side=0.028)
    path.write_text(json.dumps(cfg))
    with FakeFirmware(9) as fw:
        safe = connect(replace(HardwareConfig.load(path), port=fw.port), SPEC, camera=StillCamera())
        assert sorted(safe.robot.tracker.markers) == [0, 1, 2, 3, 4, 5]
        safe.robot.close()
        assert fw.log[-1] == "STOP"
    with FakeFirmware(9) as fw:  # with the tip filter between the robot and the safety layer
        from tdcr_lib.robots.tip_filter import TipFilter
        from tdcr_lib.rods.prior import prior_closed_form

        safe = connect(
            replace(HardwareConfig.load(path), port=fw.port),
            SPEC,
            camera=StillCamera(),
            tip_filter=lambda a: prior_closed_form(a, SPEC),
            latency=2,
        )
        assert isinstance(safe.robot, TipFilter) and safe.robot.latency == 2
        assert sorted(safe.robot.tracker.markers) == [0, 1, 2, 3, 4, 5]  # the robot's attributes pass through
        safe.close()
        assert fw.log[-1] == "STOP"
    cfg["marker_layout"] = "ring"
    path.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="marker_layout must be"):
        connect(path, SPEC, camera=StillCamera())


def test_hardware_config_errors(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps({"port": "x", "intrinsics": "a", "camera_to_base": "b", "speed": 3}))
    with pytest.raises(ValueError, match="unknown key\\(s\\) \\['speed'\\]"):
        HardwareConfig.load(tmp_path / "c.json")
    (tmp_path / "d.json").write_text(json.dumps({"port": "x"}))
    with pytest.raises(ValueError, match="missing required key"):
        HardwareConfig.load(tmp_path / "d.json")


# ---------------------------------------------------------------- calibration
def test_calibration_files_round_trip_and_corrupt_files_are_named(tmp_path):
    cam = logitech_like()
    again = CameraIntrinsics.load(cam.save(tmp_path / "cam.json"))
    assert np.array_equal(again.K, cam.K) and again.image_size == (640, 480)
    tf = RigidTransform(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]), np.array([0.1, 0.2, 0.3]))
    back = RigidTransform.load(tf.save(tmp_path / "tf.json"))
    assert np.allclose(back.apply([1, 2, 3]), tf.apply([1, 2, 3]))
    assert np.allclose(tf.inverse().apply(tf.apply([1, 2, 3])), [1, 2, 3])
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        CameraIntrinsics.load(tmp_path / "bad.json")
    with pytest.raises(CalibrationError, match="is not a camera_intrinsics file"):
        CameraIntrinsics.load(tmp_path / "tf.json")
    data = json.loads((tmp_path / "cam.json").read_text())
    data["K"] = [[1, 0], [0, 1]]
    (tmp_path / "k.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="K has shape \\(2, 2\\)"):
        CameraIntrinsics.load(tmp_path / "k.json")
    data = json.loads((tmp_path / "tf.json").read_text())
    data["R"] = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]
    (tmp_path / "r.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="not a rotation"):
        RigidTransform.load(tmp_path / "r.json")
    with pytest.raises(CalibrationError, match="does not exist"):
        RigidTransform.load(tmp_path / "none.json")


def test_fit_rigid_transform_recovers_a_known_pose():
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [20, -35, 110], degrees=True).as_matrix()
    tf = RigidTransform(R, np.array([0.05, -0.02, 0.36]))
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (12, 3))
    fit, rms = fit_rigid_transform(pts, tf.apply(pts))
    assert rms < 1e-12 and np.allclose(fit.R, R) and np.allclose(fit.t, tf.t)
    with pytest.raises(CalibrationError, match="collinear"):
        fit_rigid_transform(np.outer(np.arange(4), [1, 0, 0.0]), np.outer(np.arange(4), [0, 1, 0.0]))


def _chessboard_views(K, pattern=(9, 6), square=0.02, n=10, seed=0):
    import cv2
    from scipy.spatial.transform import Rotation

    px = 40  # board texture: pixels per square, one square of margin
    cols, rows = pattern[0] + 1, pattern[1] + 1
    board = np.full(((rows + 2) * px, (cols + 2) * px), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                board[(r + 1) * px : (r + 2) * px, (c + 1) * px : (c + 2) * px] = 0
    # board pixel (u, v) -> board metres, the first inner corner at the origin
    S = np.array([[square / px, 0, -2 * square], [0, square / px, -2 * square], [0, 0, 1]])
    rng = np.random.default_rng(seed)
    views = []
    for _ in range(n):
        R = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
        t = np.array([rng.uniform(-0.06, -0.02), rng.uniform(-0.05, -0.02), rng.uniform(0.3, 0.4)])
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ S
        img = cv2.warpPerspective(board, H, (640, 480), flags=cv2.INTER_AREA, borderValue=255)
        views.append(img)
    return views


def test_chessboard_calibration_recovers_the_intrinsics():
    K = np.array([[610.0, 0, 322.0], [0, 605.0, 236.0], [0, 0, 1]])
    cam = calibrate_chessboard(_chessboard_views(K), (9, 6), 0.02)
    assert cam.rms_px < 0.5
    assert abs(cam.K[0, 0] - 610) / 610 < 0.01 and abs(cam.K[1, 1] - 605) / 605 < 0.01
    assert abs(cam.K[0, 2] - 322) < 3 and abs(cam.K[1, 2] - 236) < 3
    with pytest.raises(CalibrationError, match="found in 0 of 2 images"):
        calibrate_chessboard([np.full((480, 640), 255, np.uint8)] * 2)


def test_camera_sources_name_what_is_missing(tmp_path):
    from tdcr_lib.robots.hardware import CameraError, OpenCVCamera, VideoFileCamera

    with pytest.raises(CameraError, match="does not exist"):
        VideoFileCamera(tmp_path / "none.avi")
    (tmp_path / "junk.avi").write_bytes(b"not a video")
    with pytest.raises(CameraError, match="cannot decode video file"):
        VideoFileCamera(tmp_path / "junk.avi")
    with pytest.raises(CameraError, match="cannot open camera"):
        OpenCVCamera(str(tmp_path / "no_such_stream.mjpg"))


def test_a_target_outside_the_travel_stops_the_motors():
    with FakeFirmware(9) as fw:
        robot = HardwareRobot(
            SPEC,
            TendonMotorDriver(fw.port, 9),
            StillCamera(),
            FixedTracker(),
            motor_map=MotorMap.identity(9, limit_um=5_000),
            dt=0.001,
            settle_s=0.0,
        )
        assert robot.reset().tip is not None
        robot.apply(B * 0.1)  # 3 mm extension: within the 5 mm travel
        assert fw.moving
        with pytest.raises(MotorError, match="outside its travel"):
            robot.apply(B * 0.3)  # 9 mm: the map refuses before anything is sent
        assert fw.log[-1] == "STOP" and not fw.moving


def test_config_obstacles_reach_every_observation(tmp_path):
    from tdcr_lib.robots.obstacles import Cylinder, Sphere

    path = _files(tmp_path, "unused")
    cfg = json.loads(path.read_text())
    cfg["obstacles"] = [
        {"kind": "sphere", "center": [0.03, 0.0, 0.08], "radius": 0.01},
        {"kind": "cylinder", "center_xy": [-0.03, 0.0], "radius": 0.006, "z_max": 0.06},
    ]
    path.write_text(json.dumps(cfg))
    loaded = HardwareConfig.load(path)
    assert loaded.obstacles == (Sphere((0.03, 0.0, 0.08), 0.01), Cylinder((-0.03, 0.0), 0.006, z_max=0.06))
    with FakeFirmware(9) as fw:
        safe = connect(replace(loaded, port=fw.port), SPEC, camera=StillCamera())
        assert safe.measure().obstacles == loaded.obstacles
        safe.close()
    cfg["obstacles"] = [{"kind": "sphere", "center": [0.03, float("nan"), 0.08], "radius": 0.01}]
    path.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="bad obstacle.*finite"):
        HardwareConfig.load(path)


# ---------------------------------------------------------------- the tilt ambiguity
def _marker_frames(tracker, rotations, t, seed):
    """Frames of ``tracker``'s marker (a 14 mm square, 27 px at 0.32 m) at each pose, blurred
    and with 4 grey levels of sensor noise; the true tip of each."""
    import cv2

    K, L, px, margin = tracker.intrinsics.K, tracker.marker_length, 400, 60
    tex = np.full((px + 2 * margin,) * 2, 255, np.uint8)
    tex[margin:-margin, margin:-margin] = tracker.marker_image(px)
    side = L * tex.shape[0] / px  # the textured square (m), quiet zone included
    A = np.array([[side / tex.shape[1], 0, -side / 2], [0, -side / tex.shape[0], side / 2], [0, 0, 1]])
    rng = np.random.default_rng(seed)
    frames, tips = [], []
    for R in rotations:
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ A  # texture pixel -> image pixel
        img = cv2.warpPerspective(tex, H, (640, 480), flags=cv2.INTER_AREA, borderValue=255).astype(float)
        img = cv2.GaussianBlur(img, (0, 0), 0.8) + rng.normal(0, 4.0, img.shape)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        tips.append(R @ (-tracker.markers[0].t) + t)
    return frames, tips


def _facing(tilt_deg, azimuth):
    """A marker facing the camera, tilted ``tilt_deg`` from face-on towards ``azimuth``."""
    from scipy.spatial.transform import Rotation

    tilt = [180 + tilt_deg * np.cos(azimuth), tilt_deg * np.sin(azimuth), 30]
    return Rotation.from_euler("xyz", tilt, degrees=True).as_matrix()


def test_a_near_face_on_marker_is_resolved_by_the_prior_orientation():
    """Nearly face-on, a small noisy marker's mirrored pose often fits its corners better
    than the true one and moves the tip 5-9 mm (the tip is 12.5 mm behind the face). With
    the tip's orientation as a prior (given, or tracked from the frames before) the tracker
    keeps the true pose; the frames it still misses by over 2 mm are depth errors, which the
    prior does not change."""
    intr = CameraIntrinsics(np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]), np.zeros(5), (640, 480))
    tracker = ArucoTracker(intr, marker_length=0.014, tip_offset=(0, 0, -0.0125))
    t = np.array([0.01, -0.01, 0.32])
    rotations = [_facing(tilt, az) for tilt in (10, 14, 18) for az in range(40)]
    frames, tips = _marker_frames(tracker, rotations, t, seed=0)
    alone, given = [], []
    for frame, tip, R in zip(frames, tips, rotations):
        tracker.reset()
        alone.append(np.linalg.norm(tracker.detect(frame).tip - tip))
        tracker.reset()
        given.append(np.linalg.norm(tracker.detect(frame, prior=R).tip - tip))
    alone, given = np.array(alone), np.array(given)
    assert (alone > 4e-3).sum() >= 6, f"only {(alone > 4e-3).sum()} mirrored frames: the test lost its point"
    print(f"mirrored: {(alone > 4e-3).sum()} of {len(alone)} alone, {(given > 4e-3).sum()} with the true prior")
    assert given.max() < 4e-3, f"{(given > 4e-3).sum()} frames still mirrored with the true prior"
    # tracked: a marker turning slowly from an unambiguous 30 degrees to 8 degrees off face-on
    path = [_facing(tilt, 0.8 + 0.05 * k) for k, tilt in enumerate(np.linspace(30, 8, 80))]
    frames, tips = _marker_frames(tracker, path, t, seed=1)
    tracker.reset()
    tracked = np.array([np.linalg.norm(tracker.detect(f).tip - p) for f, p in zip(frames, tips)])
    fresh = []
    for f, p in zip(frames, tips):
        tracker.reset()
        fresh.append(np.linalg.norm(tracker.detect(f).tip - p))
    assert max(fresh) > 4e-3 and tracked.max() < 4e-3, (max(fresh), tracked.max())
    with pytest.raises(ValueError, match="prior must be a finite"):
        tracker.detect(frames[0], prior=np.eye(2))
