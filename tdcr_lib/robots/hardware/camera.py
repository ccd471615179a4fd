"""Camera sources behind one small interface.

A :class:`CameraSource` returns ``(frame, t)``: a BGR ``uint8`` image ``(H, W, 3)`` and
its timestamp in seconds. Implementations: :class:`OpenCVCamera` (a device index or a
stream URL through ``cv2.VideoCapture``), :class:`VideoFileCamera` (replay of a recorded
video, timestamps from its frame rate) and, in :mod:`tdcr_lib.robots.sim`, the rendered
camera of the digital twin. A source that cannot deliver raises :class:`CameraError`
naming the source; it never returns an empty frame.
"""

from __future__ import annotations

import abc
import time
from pathlib import Path

import numpy as np

__all__ = ["CameraSource", "CameraError", "OpenCVCamera", "VideoFileCamera"]


class CameraError(RuntimeError):
    """The camera could not be opened or did not deliver a frame."""


class CameraSource(abc.ABC):
    """``frame, t = camera.read()``; a context manager that releases the device."""

    width: int
    height: int

    @abc.abstractmethod
    def read(self) -> tuple[np.ndarray, float]:
        """The next frame (BGR uint8, ``(H, W, 3)``) and its time (s)."""

    def close(self) -> None:
        """Release the device."""

    def __enter__(self) -> CameraSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_frame(frame, source: str) -> np.ndarray:
    if frame is None or not isinstance(frame, np.ndarray) or frame.size == 0:
        raise CameraError(f"{source} delivered no frame")
    if frame.ndim == 2:
        frame = np.repeat(frame[:, :, None], 3, axis=2)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise CameraError(f"{source} delivered a {frame.dtype} frame of shape {frame.shape}, expected uint8 (H, W, 3)")
    return frame


class OpenCVCamera(CameraSource):
    """A camera through ``cv2.VideoCapture``: ``device`` an index (``0``) or a URL/path
    of a stream; the requested ``width``/``height``/``fps`` are asked for, and the size the
    device actually delivers is checked against them (a calibration is only valid at
    the size it was made at)."""

    def __init__(
        self, device: int | str = 0, *, width: int = 640, height: int = 480, fps: float = 30.0, clock=time.monotonic
    ) -> None:
        import cv2

        self.device, self._clock = device, clock
        self._cap = cv2.VideoCapture(device)
        if not self._cap.isOpened():
            raise CameraError(
                f"cannot open camera {device!r} (cv2.VideoCapture failed; check the index/URL and permissions)"
            )
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._cap.set(cv2.CAP_PROP_FPS, fps)
        frame, _ = self.read()
        self.height, self.width = frame.shape[:2]
        if (self.width, self.height) != (width, height):
            self.close()
            raise CameraError(f"camera {device!r} delivers {self.width}x{self.height}, asked for {width}x{height}")

    def read(self) -> tuple[np.ndarray, float]:
        ok, frame = self._cap.read()
        if not ok:
            raise CameraError(f"camera {self.device!r} delivered no frame (unplugged?)")
        return _check_frame(frame, f"camera {self.device!r}"), self._clock()

    def close(self) -> None:
        self._cap.release()


class VideoFileCamera(CameraSource):
    """Replay of a video file; ``t`` is the frame index over the file's frame rate (or
    ``fps`` if given). At the end it raises :class:`CameraError`, or starts over with
    ``loop=True``."""

    def __init__(self, path: str | Path, *, loop: bool = False, fps: float | None = None) -> None:
        import cv2

        self.path, self.loop = Path(path), bool(loop)
        if not self.path.is_file():
            raise CameraError(f"video file {self.path} does not exist")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise CameraError(f"cannot decode video file {self.path}")
        self.fps = float(fps or self._cap.get(cv2.CAP_PROP_FPS) or 30.0)
        self.width = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._index = 0

    def read(self) -> tuple[np.ndarray, float]:
        import cv2

        ok, frame = self._cap.read()
        if not ok and self.loop and self._index > 0:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        if not ok:
            raise CameraError(f"video file {self.path} ended after {self._index} frames")
        t = self._index / self.fps
        self._index += 1
        return _check_frame(frame, f"video file {self.path}"), t

    def close(self) -> None:
        self._cap.release()
