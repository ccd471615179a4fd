"""Camera calibration: intrinsics and distortion (OpenCV), the camera-to-base transform,
both saved and loaded as JSON files a lab can read and edit.

* :func:`calibrate_chessboard`: ``cv2.findChessboardCorners`` + ``cornerSubPix`` +
  ``cv2.calibrateCamera`` over views of a printed chessboard; returns
  :class:`CameraIntrinsics` and the RMS reprojection error (px).
* :class:`RigidTransform`: the pose of the camera in the robot's base frame,
  ``p_base = R p_cam + t``. :func:`fit_rigid_transform` finds it from matched points
  (e.g. the tracked marker at a few known tip positions) by the Kabsch/Umeyama SVD
  solution; the twin knows it exactly.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "CameraIntrinsics",
    "RigidTransform",
    "CalibrationError",
    "calibrate_chessboard",
    "fit_rigid_transform",
    "logitech_like",
]


class CalibrationError(ValueError):
    """A calibration file or calibration input that cannot be used (the message says why)."""


def _matrix(value, shape, name, path) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: {name} is not numeric: {value!r}") from None
    if m.shape != shape:
        raise CalibrationError(f"{path}: {name} has shape {m.shape}, expected {shape}")
    if not np.isfinite(m).all():
        raise CalibrationError(f"{path}: {name} has non-finite values")
    return m


def _read_json(path: str | Path, kind: str) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{kind} file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{kind} file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("kind") != kind:
        raise CalibrationError(
            f"{path} is not a {kind} file (its 'kind' is {data.get('kind') if isinstance(data, dict) else None!r})"
        )
    return data


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics ``K (3, 3)``, OpenCV distortion ``dist`` (k1 k2 p1 p2 k3 ...), the
    image size ``(width, height)`` they hold for, and the RMS reprojection error (px) of the
    calibration that produced them (``nan`` for nominal values)."""

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float = float("nan")
    views: int = 0
    """Chessboard views the calibration used (0 for nominal values)."""

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(
                f"intrinsics K must be a finite 3x3 matrix with positive focal lengths, got {K.tolist()}"
            )
        if int(self.image_size[0]) <= 0 or int(self.image_size[1]) <= 0:
            raise CalibrationError(f"image size must be positive, got {self.image_size}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=float).reshape(-1))
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps(
                {
                    "kind": "camera_intrinsics",
                    "K": self.K.tolist(),
                    "dist": self.dist.tolist(),
                    "image_size": list(self.image_size),
                    "rms_px": self.rms_px,
                    "views": self.views,
                },
                indent=1,
            )
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> CameraIntrinsics:
        data = _read_json(path, "camera_intrinsics")
        try:
            size = tuple(int(v) for v in data["image_size"])
            dist = np.asarray(data["dist"], dtype=float).reshape(-1)
            if len(size) != 2 or dist.size not in (0, 4, 5, 8, 12, 14) or not np.isfinite(dist).all():
                raise ValueError(f"image_size {data['image_size']} / dist {data['dist']}")
            return cls(
                _matrix(data["K"], (3, 3), "K", path),
                dist,
                size,
                float(data.get("rms_px", float("nan"))),
                int(data.get("views", 0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: bad camera intrinsics ({exc})") from None

    def check_frame(self, frame: np.ndarray) -> None:
        h, w = frame.shape[:2]
        if (w, h) != self.image_size:
            raise CalibrationError(
                f"frame is {w}x{h} but the calibration is for {self.image_size[0]}x{self.image_size[1]}"
            )


def logitech_like(width: int = 640, height: int = 480) -> CameraIntrinsics:
    """Nominal intrinsics of a Logitech C920-class webcam at 640x480 (focal length about
    600 px, no distortion), the principal point at the image centre in OpenCV's pixel
    convention (pixel centres at integers: ``((w - 1) / 2, (h - 1) / 2)``); scaled for
    other sizes."""
    f = 600.0 * width / 640.0
    return CameraIntrinsics(
        np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]]), np.zeros(5), (width, height)
    )


@dataclass(frozen=True)
class RigidTransform:
    """``p_to = R p_from + t`` (here: camera -> robot base)."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        R, t = np.asarray(self.R, float), np.asarray(self.t, float).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise CalibrationError(f"a rigid transform needs finite R (3, 3) and t (3,), got {R.shape}, {t.shape}")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise CalibrationError(
                f"R is not a rotation matrix (R^T R - I max {np.abs(R.T @ R - np.eye(3)).max():.2e}, "
                f"det {np.linalg.det(R):.4f})"
            )
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    def apply(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p, float) @ self.R.T + self.t

    def inverse(self) -> RigidTransform:
        return RigidTransform(self.R.T, -self.R.T @ self.t)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps(
                {"kind": "rigid_transform", "frames": "camera -> base", "R": self.R.tolist(), "t": self.t.tolist()},
                indent=1,
            )
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> RigidTransform:
        data = _read_json(path, "rigid_transform")
        try:
            return cls(_matrix(data["R"], (3, 3), "R", path), _matrix(data["t"], (3,), "t", path))
        except KeyError as exc:
            raise CalibrationError(f"{path}: missing {exc}") from None


def fit_rigid_transform(points_from: np.ndarray, points_to: np.ndarray) -> tuple[RigidTransform, float]:
    """Least-squares rotation and translation with ``points_to ~ R points_from + t``
    (Kabsch); returns the transform and the RMS residual (m). Needs 3+ non-collinear pairs."""
    a, b = np.asarray(points_from, float), np.asarray(points_to, float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 3:
        raise CalibrationError(f"need matched (N >= 3, 3) point sets, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise CalibrationError("point sets contain non-finite values")
    ca, cb = a.mean(0), b.mean(0)
    u, s, vt = np.linalg.svd((a - ca).T @ (b - cb))
    if s[1] < 1e-9 * max(s[0], 1e-300):
        raise CalibrationError("the points are (nearly) collinear: the rotation is not determined")
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    tf = RigidTransform(R, cb - R @ ca)
    return tf, float(np.sqrt(np.mean(np.sum((tf.apply(a) - b) ** 2, axis=1))))


def calibrate_chessboard(
    images: Sequence[np.ndarray], pattern: tuple[int, int] = (9, 6), square: float = 0.025, *, min_views: int = 5
) -> CameraIntrinsics:
    """Intrinsics from views of a chessboard with ``pattern`` inner corners (columns,
    rows) and ``square`` (m) squares. Views where the board is not found are skipped;
    fewer than ``min_views`` usable views is an error."""
    import cv2

    if not images:
        raise CalibrationError("no calibration images")
    obj = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * square
    obj_pts, img_pts, size = [], [], None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    for i, img in enumerate(images):
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise CalibrationError(f"image {i} is {gray.shape[1]}x{gray.shape[0]}, the first was {size[0]}x{size[1]}")
        found, corners = cv2.findChessboardCorners(
            gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not found:
            continue
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
        obj_pts.append(obj)
        img_pts.append(corners)
    if len(obj_pts) < min_views:
        raise CalibrationError(
            f"the {pattern[0]}x{pattern[1]} chessboard was found in {len(obj_pts)} of "
            f"{len(images)} images; need at least {min_views}"
        )
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    return CameraIntrinsics(K, dist.reshape(-1), size, float(rms), len(obj_pts))
