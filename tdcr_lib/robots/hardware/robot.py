"""The real robot behind the :class:`~tdcr_lib.robots.robot.Robot` interface, and a config file
that names its parts.

:class:`HardwareRobot` = a :class:`~.motors.TendonMotorDriver` (actions -> channel
targets through a :class:`~.motors.MotorMap`), a :class:`~.camera.CameraSource` and an
:class:`~.aruco.ArucoTracker`. It paces itself to one step per ``dt`` seconds. Drive it
through :class:`~.safety.SafetyLayer`; :func:`connect` builds both from a JSON file::

    {"port": "/dev/ttyACM0", "camera": 0, "intrinsics": "camera.json",
     "camera_to_base": "camera_to_base.json", "marker_length": 0.02, "dt": 0.1}

(relative paths are relative to the config file; every key is listed in
:class:`HardwareConfig`). ``stop()`` commands STOP; any motor error has already
commanded it. The port and the camera are opened once, by :func:`connect`, and serve
every run; ``close()`` (or leaving the ``with`` block) stops the motors and closes both.
:attr:`Observation.actions` is read from the motors' encoders every step.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from ...rods.spec import RobotSpec
from ..obstacles import check_obstacles, from_dict
from ..robot import Observation, Robot, RobotError, as_robot_actions
from .aruco import ArucoTracker, cube_markers
from .calibration import CameraIntrinsics, RigidTransform
from .camera import CameraSource, OpenCVCamera
from .motors import MotorMap, TendonMotorDriver
from .safety import SafetyLayer

__all__ = ["HardwareRobot", "HardwareConfig", "connect"]

log = logging.getLogger("tdcr_lib.robots.hardware.robot")


class HardwareRobot(Robot):
    """``HardwareRobot(spec, driver, camera, tracker, motor_map=None, dt=0.1)``; batch 1."""

    def __init__(
        self,
        spec: RobotSpec,
        driver: TendonMotorDriver,
        camera: CameraSource,
        tracker: ArucoTracker,
        *,
        motor_map: MotorMap | None = None,
        dt: float = 0.1,
        settle_s: float = 1.0,
        clock=time.monotonic,
        sleep=time.sleep,
        obstacles=(),
    ) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.spec, self.driver, self.camera, self.tracker = spec, driver, camera, tracker
        self.obstacles = check_obstacles(obstacles)  # measured once by the lab, reported every step
        self.motor_map = motor_map or MotorMap.identity(spec.n_actions)
        if self.motor_map.n_channels != driver.n_channels:
            raise ValueError(f"the motor map has {self.motor_map.n_channels} channels, the driver {driver.n_channels}")
        self.dt, self.settle_s, self._clock, self._sleep = float(dt), float(settle_s), clock, sleep
        self._actions = torch.zeros(1, spec.n_actions, dtype=torch.float64)
        self._t0: float | None = None
        self._closed = False
        self._last_apply: float | None = None
        self.last_frame: np.ndarray | None = None
        self.last_detection = None

    def _as_actions(self, actions) -> torch.Tensor:
        return as_robot_actions(actions, self.spec, 1)

    def _command(self, a: torch.Tensor) -> None:
        try:
            targets = self.motor_map.channels(a[0].numpy())
        except Exception:  # a target outside a channel's travel: stop what is running
            self.stop_quietly()
            raise
        self.driver.move(targets)  # on any line error the driver has commanded STOP
        self._actions = a

    def reset(self, actions: torch.Tensor | None = None) -> Observation:
        a = self._as_actions(torch.zeros(1, self.spec.n_actions) if actions is None else actions)
        self._command(a)
        self._sleep(self.settle_s)
        self._t0 = self._last_apply = self._clock()
        if hasattr(self.tracker, "reset"):  # a new run: no prior orientation from the last one
            self.tracker.reset()
        return self.measure()

    def apply(self, actions: torch.Tensor) -> None:
        if self._t0 is None:
            raise RobotError("reset() the robot before applying actions")
        a = self._as_actions(actions)
        wait = self._last_apply + self.dt - self._clock()
        if wait > 0:
            self._sleep(wait)
        self._command(a)
        self._last_apply = self._clock()

    def measure(self) -> Observation:
        """The tracked tip in the latest frame and the encoders (``READ``, through the motor
        map's inverse): where the motors are, not the last command."""
        frame, t = self.camera.read()
        det = self.tracker.detect(frame)
        self.last_frame, self.last_detection = frame, det
        tip = None if det is None else torch.as_tensor(det.tip, dtype=torch.float64).unsqueeze(0)
        std = getattr(det, "tip_std", None)
        return Observation(
            tip=tip,
            points=None,
            actions=self.readback(),
            time=self._clock() - (self._t0 if self._t0 is not None else self._clock()),
            obstacles=self.obstacles,
            tip_std=None if std is None else torch.tensor([float(std)], dtype=torch.float64),
        )

    def readback(self) -> torch.Tensor:
        """The actions the motors report having reached (through the motor map's inverse)."""
        return torch.as_tensor(self.motor_map.actions(self.driver.read()), dtype=torch.float64).unsqueeze(0)

    def stop(self) -> None:
        self.driver.stop()

    def stop_quietly(self) -> None:
        try:
            self.driver.stop()
        except Exception as exc:  # the line is down: the firmware watchdog stops the motors
            log.error("could not confirm STOP: %s", exc)

    def release(self) -> None:
        """Close the serial port (after one more STOP) and the camera; :meth:`close` stops
        first."""
        try:
            self.driver.close()
        finally:
            self.camera.close()
            self._closed = True

    def close(self) -> None:
        """Stop the motors, then close the port and the camera; a second call does nothing
        (the motors were stopped by the first)."""
        if not self._closed:
            super().close()


@dataclass(frozen=True)
class HardwareConfig:
    """Everything :func:`connect` needs, from a JSON file (SI units)."""

    port: str
    """Serial port of the motor controller (or a pyserial URL)."""
    intrinsics: str
    """Camera intrinsics file (:meth:`CameraIntrinsics.save`)."""
    camera_to_base: str
    """Camera pose in the base frame (:meth:`RigidTransform.save`)."""
    camera: int | str = 0
    n_segments: int = 3
    baudrate: int = 115200
    timeout: float = 0.2
    width: int = 640
    height: int = 480
    fps: float = 30.0
    motor_map: str | None = None
    """:meth:`MotorMap.save` file; default one channel per action, micrometres."""
    marker_length: float = 0.02
    """Side of each marker's black square (m)."""
    marker_layout: str = "single"
    """``"single"``: one marker, id ``marker_id``, the tip at ``tip_offset`` in its frame;
    ``"cube"``: six markers (ids ``marker_id`` .. ``marker_id + 5``) on a cube of edge
    ``cube_side`` centred on the tip, as :func:`~.aruco.cube_markers` lays them out."""
    cube_side: float = 0.028
    marker_id: int = 0
    dictionary: str = "DICT_4X4_50"
    tip_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dt: float = 0.1
    settle_s: float = 1.0
    max_step: float = 0.2
    lost_timeout: float = 1.0
    blind_s: float | None = None
    """s into a loss of the marker during which commands still pass (:class:`~.safety.SafetyLayer`;
    None: :data:`~.safety.BLIND_S`, 0.3 s, or ``lost_timeout`` where that is shorter)."""
    obstacles: tuple = ()
    """The workspace's static obstacles as the lab measured them, each a dict
    ``{"kind": "sphere", "center": [x, y, z], "radius": r}`` or ``{"kind": "cylinder",
    "center_xy": [x, y], "radius": r, "z_max": h}`` (m, base frame)."""

    @classmethod
    def load(cls, path: str | Path) -> HardwareConfig:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read the hardware config {path}: {exc}") from None
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"{path}: unknown key(s) {unknown}; known: {sorted(names)}")
        missing = [n for n in ("port", "intrinsics", "camera_to_base") if n not in data]
        if missing:
            raise ValueError(f"{path}: missing required key(s) {missing}")
        for key in ("intrinsics", "camera_to_base", "motor_map"):
            if data.get(key) is not None and not Path(data[key]).is_absolute():
                data[key] = str(path.parent / data[key])
        if "tip_offset" in data:
            data["tip_offset"] = tuple(float(v) for v in data["tip_offset"])
        if "obstacles" in data:
            try:
                data["obstacles"] = tuple(from_dict(o) for o in data["obstacles"])
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path}: bad obstacle: {exc}") from None
        return cls(**data)


def connect(
    config: str | Path | HardwareConfig,
    spec: RobotSpec | None = None,
    *,
    camera: CameraSource | None = None,
    driver: TendonMotorDriver | None = None,
    tip_filter=None,
    latency: int = 1,
) -> SafetyLayer:
    """The lab robot from its config, wrapped in the safety layer. ``camera``/``driver``
    replace the configured ones (a recorded video, a fake firmware). ``tip_filter`` (a shape
    model, e.g. the Shape-NODE) puts :class:`~tdcr_lib.robots.tip_filter.TipFilter` between
    the robot and the safety layer, pairing each frame with the encoders ``latency`` periods
    old (the camera latency the controllers are told)."""
    cfg = config if isinstance(config, HardwareConfig) else HardwareConfig.load(config)
    spec = spec or RobotSpec.paper(cfg.n_segments)
    intrinsics = CameraIntrinsics.load(cfg.intrinsics)
    if cfg.marker_layout not in ("single", "cube"):
        raise ValueError(f"marker_layout must be 'single' or 'cube', got {cfg.marker_layout!r}")
    markers = cube_markers(cfg.cube_side, cfg.marker_id) if cfg.marker_layout == "cube" else None
    tracker = ArucoTracker(
        intrinsics,
        marker_length=cfg.marker_length,
        marker_id=cfg.marker_id,
        dictionary=cfg.dictionary,
        tip_offset=cfg.tip_offset,
        markers=markers,
        camera_to_base=RigidTransform.load(cfg.camera_to_base),
    )
    motor_map = MotorMap.load(cfg.motor_map) if cfg.motor_map else MotorMap.identity(spec.n_actions)
    drv = driver or TendonMotorDriver(cfg.port, motor_map.n_channels, baudrate=cfg.baudrate, timeout=cfg.timeout)
    try:
        cam = camera or OpenCVCamera(cfg.camera, width=cfg.width, height=cfg.height, fps=cfg.fps)
    except Exception:
        drv.close()
        raise
    robot = HardwareRobot(
        spec, drv, cam, tracker, motor_map=motor_map, dt=cfg.dt, settle_s=cfg.settle_s, obstacles=cfg.obstacles
    )
    if tip_filter is not None:
        from ..tip_filter import TipFilter

        robot = TipFilter(robot, tip_filter, latency=latency)
    return SafetyLayer(robot, max_step=cfg.max_step, lost_timeout=cfg.lost_timeout, blind_s=cfg.blind_s)
