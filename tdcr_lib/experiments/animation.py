"""The README's animation (``python -m tdcr_lib demo``; ``reproduce`` makes it last): the
obstacle Control-NODE on the digital twin in the lab regime, following the circle past a
sphere, with the rendered camera view and its detected marker beside the true backbone.

Every frame is from one closed-loop run of :func:`~tdcr_lib.control.tracking.track`: the twin
renders the camera image, :class:`~tdcr_lib.robots.hardware.ArucoTracker` finds the marker in it
(its corners are drawn, green; a lost frame is marked), the policy acts on that
measurement, and the true body (from the truth model) is drawn with the obstacle to scale.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["FrameRecorder", "demo_animation"]


class FrameRecorder:
    """A robot that records, after each ``measure()``, the wrapped twin's rendered frame, its
    detection and the true backbone; everything else is the wrapped robot's."""

    def __init__(self, robot) -> None:
        self._robot = robot
        self.frames: list[tuple[np.ndarray, object, np.ndarray]] = []

    def __getattr__(self, name):
        return getattr(self._robot, name)

    def measure(self):
        obs = self._robot.measure()
        self.frames.append(
            (self._robot.last_frame.copy(), self._robot.last_detection, self._robot.shape.points[0].numpy().copy())
        )
        return obs


def _draw(frame: np.ndarray, det, crop: tuple[int, int, int, int], size: int) -> np.ndarray:
    """The camera image cropped to ``crop`` (x0, y0, x1, y1 px) and resized to ``size`` px
    across, with the detected marker's outline."""
    import cv2

    x0, y0, x1, y1 = crop
    img = np.ascontiguousarray(frame[y0:y1, x0:x1, :3])
    scale = size / (x1 - x0)
    img = cv2.resize(img, (size, int(round((y1 - y0) * scale))), interpolation=cv2.INTER_AREA)
    if det is not None:
        pts = ((np.asarray(det.corners, dtype=np.float64) - (x0, y0)) * scale).round().astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], True, (40, 200, 40), 2)
    else:
        cv2.putText(img, "frame lost", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (230, 40, 40), 1)
    return img


def demo_animation(
    path: str | Path,
    *,
    steps: int = 100,
    every: int = 2,
    fps: int = 10,
    seed: int = 0,
    crop: tuple[int, int, int, int] = (60, 20, 580, 460),
    size: int = 260,
) -> Path:
    """Run the demo and write it as a GIF to ``path``: ``steps`` scored periods of the
    circle (10 s at 10 Hz), every ``every``-th period a frame, ``fps`` frames a second, the
    camera image cropped to ``crop`` around the robot and shown ``size`` px across. Returns
    the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from ..control.controllers import identify_servo_lag
    from ..control.tracking import track
    from ..control.trajectories import circle
    from ..pretrained import load_pretrained
    from ..robots.regime import Regime
    from ..robots.sim import SimRobot, TwinRobot
    from ..rods.spec import RobotSpec
    from .study import obstacle_scenarios

    spec = RobotSpec.paper(3)
    traj_name, obstacles = obstacle_scenarios()["circle_above"]
    ref = circle(steps)
    regime = Regime.lab()
    policy = load_pretrained("control_node", n_segments=3, variant="obstacle")
    tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]  # what a policy told its plant is told
    policy.attach(load_pretrained("shape_node", n_segments=3).inference_engine(), regime, servo_tau=tau)
    twin = TwinRobot(spec, regime=regime, seed=seed, obstacles=obstacles)
    try:
        rec = FrameRecorder(twin)
        settle = 50
        track(policy, rec, ref, settle=settle)
    finally:
        twin.close()
    frames = rec.frames[settle:]
    sphere = obstacles[0]
    images = []
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    sx = sphere.center[0] + sphere.radius * np.cos(u) * np.sin(v)
    sy = sphere.center[1] + sphere.radius * np.sin(u) * np.sin(v)
    sz = sphere.center[2] + sphere.radius * np.cos(v)
    tips = np.array([f[2][-1] for f in frames])
    for k in range(0, len(frames), every):
        frame, det, body = frames[k]
        cam = _draw(frame, det, crop, size)
        fig = plt.figure(figsize=(6.6, 3.0), dpi=80)
        ax0 = fig.add_axes([0.0, 0.0, 0.5, 0.9])
        ax0.imshow(cam)
        ax0.set_axis_off()
        ax0.set_title("twin camera, lab regime (green: detected marker)", fontsize=8)
        ax = fig.add_axes([0.5, 0.0, 0.5, 0.9], projection="3d")
        ax.plot_surface(sx * 1e3, sy * 1e3, sz * 1e3, color="tab:green", alpha=0.5, linewidth=0)
        ax.plot(*(ref.T * 1e3), color="0.6", lw=1, ls="--")
        ax.plot(*(tips[: k + 1].T * 1e3), color="tab:red", lw=1.2)
        ax.plot(*(body.T * 1e3), color="tab:blue", lw=3)
        ax.set_xlim(-70, 70)
        ax.set_ylim(-70, 70)
        ax.set_zlim(0, 150)  # noqa: E702
        ax.set_box_aspect((1, 1, 1.07))
        ax.view_init(elev=18, azim=-60 + 0.6 * k)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])  # noqa: E702
        ax.set_title(f"obstacle Control-NODE: true body, tip path, t = {k / 10:.1f} s", fontsize=8)
        fig.canvas.draw()
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]))
        plt.close(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    palette = images[len(images) // 2].quantize(colors=96, method=Image.Quantize.MEDIANCUT)
    frames_p = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    frames_p[0].save(path, save_all=True, append_images=frames_p[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path
