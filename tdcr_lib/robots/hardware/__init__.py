"""The hardware layer: what a lab plugs its robot into.

* :mod:`.camera`: camera sources (an OpenCV device or stream, a video file; the twin's
  rendered camera lives in :mod:`tdcr_lib.robots.sim`);
* :mod:`.calibration`: intrinsics from chessboard views, the camera-to-base transform,
  both as JSON files;
* :mod:`.aruco`: :class:`ArucoTracker`, the tip position from a marker;
* :mod:`.protocol`, :mod:`.motors`: the tendon-motor serial protocol and its driver;
  :mod:`.fake_firmware`, a reference firmware on a pseudo-terminal;
* :mod:`.safety`: :class:`SafetyLayer`, which every robot is driven through;
* :mod:`.robot`: :class:`HardwareRobot` (camera + tracker + motors behind the
  :class:`~tdcr_lib.robots.robot.Robot` interface) and :func:`connect` (from a config file).
"""

from .aruco import ArucoTracker, TipDetection, refine_corners
from .calibration import (
    CalibrationError,
    CameraIntrinsics,
    RigidTransform,
    calibrate_chessboard,
    fit_rigid_transform,
    logitech_like,
)
from .camera import CameraError, CameraSource, OpenCVCamera, VideoFileCamera
from .motors import MotorError, MotorMap, MotorProtocolError, MotorTimeoutError, TendonMotorDriver
from .protocol import ProtocolError
from .robot import HardwareConfig, HardwareRobot, connect
from .safety import BLIND_S, MarkerLostError, SafetyError, SafetyEvent, SafetyLayer

__all__ = [
    "ArucoTracker",
    "TipDetection",
    "refine_corners",
    "CalibrationError",
    "CameraIntrinsics",
    "RigidTransform",
    "calibrate_chessboard",
    "fit_rigid_transform",
    "logitech_like",
    "CameraError",
    "CameraSource",
    "OpenCVCamera",
    "VideoFileCamera",
    "MotorError",
    "MotorMap",
    "MotorProtocolError",
    "MotorTimeoutError",
    "TendonMotorDriver",
    "ProtocolError",
    "MarkerLostError",
    "SafetyError",
    "SafetyEvent",
    "SafetyLayer",
    "BLIND_S",
    "HardwareRobot",
    "HardwareConfig",
    "connect",
]
