"""The digital twin: a headless PyBullet scene of the robot with a camera and an ArUco
marker on the tip, and :class:`TwinRobot`, whose body is the truth model and whose
measurement is the *rendered camera* run through the real vision pipeline::

    apply(actions) -> truth shape -> scene updated -> render 640x480 -> ArucoTracker -> tip

The scene (``pybullet.DIRECT``, CPU tiny renderer): a base mount, the backbone drawn as
a chain of spheres along the truth shape, a spacer disk at every segment end, a marker
cube centred on the tip with a marker on each of its six faces (from any direction one face is
within 55 degrees of the line of sight; the tracker uses the squarest), optional obstacles,
and the camera. The paper mounts its camera at the robot's base; here it sits
on a mast of the base frame, ``camera_height`` above the base plate, looking down the
robot's axis, so the marker on the tip cap faces it across the workspace. Any pose works:
the tracker is given the same camera-to-base transform the renderer used.
"""

from __future__ import annotations

import copy
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..rods.shape import Shape
from ..rods.spec import RobotSpec
from .hardware.aruco import ArucoTracker, cube_markers
from .hardware.calibration import CameraIntrinsics, RigidTransform, logitech_like
from .hardware.camera import CameraSource
from .obstacles import Sphere, check_obstacles
from .regime import Regime
from .robot import Observation, Robot, SimRobot

__all__ = [
    "TwinScene",
    "TwinCamera",
    "TwinRobot",
    "TwinCalibration",
    "calibrate_twin",
    "chessboard_pose",
    "camera_looking_at",
]

_AWAY = np.array([50.0, 50.0, 50.0])
"""Where hidden bodies go: outside the camera's view frustum (they cost no render time)."""
CHESSBOARD_PATTERN = (9, 6)
"""Inner corners (columns, rows) of the twin's calibration chessboard."""
CHESSBOARD_SQUARE = 0.015
"""Its squares (m): 15 mm, so that the whole board fits the view at 0.2-0.3 m."""
CUBE_MARGIN = 1.4
"""Cube edge over marker side: a white quiet zone of 0.2 marker sides around each marker."""


def camera_looking_at(eye, target, up=(0.0, 1.0, 0.0)) -> RigidTransform:
    """Camera-to-base transform of a camera at ``eye`` looking at ``target`` (OpenCV
    axes: x right, y down, z forward)."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-9:
        raise ValueError(f"camera up {up.tolist()} is parallel to the viewing direction")
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    return RigidTransform(np.stack([r, d, f], axis=1), eye)


def _quat_from_matrix(R: np.ndarray) -> list[float]:
    """(x, y, z, w) quaternion of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()


class TwinScene:
    """The PyBullet scene of one robot. The camera: ``image_size`` and ``focal_px``
    (default 640x480 at 600 px, a Logitech C920-class webcam; no distortion, the principal
    point where the renderer puts it, see :meth:`render_intrinsics`) at ``camera_to_base``
    (default: 0.36 m above the base, looking down)."""

    def __init__(
        self,
        spec: RobotSpec,
        *,
        image_size: tuple[int, int] = (640, 480),
        focal_px: float = 600.0,
        camera_to_base: RigidTransform | None = None,
        marker_length: float = 0.02,
        marker_id: int = 0,
        dictionary: str = "DICT_4X4_50",
        points_per_segment: int = 21,
        pixel_noise: float = 2.0,
        blur_px: float = 0.7,
        supersample: int = 1,
        seed: int = 0,
    ) -> None:
        import pybullet
        from pybullet_utils.bullet_client import BulletClient

        self.spec, self.points_per_segment = spec, int(points_per_segment)
        self.pixel_noise, self.blur_px, self.supersample = float(pixel_noise), float(blur_px), int(supersample)
        if self.supersample < 1:
            raise ValueError(f"supersample must be >= 1, got {supersample}")
        self.intrinsics = self.render_intrinsics(image_size, focal_px, self.supersample)
        self.camera_to_base = camera_to_base or camera_looking_at((0.0, 0.0, 0.36), (0.0, 0.0, 0.0))
        self._rng = np.random.default_rng(seed)
        self.dictionary = dictionary
        self._p = BulletClient(connection_mode=pybullet.DIRECT)
        self._pb = pybullet
        self._tmp = tempfile.TemporaryDirectory(prefix="tdcr_twin_")
        p = self._p
        # the base mount (small: the tiny renderer's cost grows with the pixels an object
        # covers, and a 160 mm base plate doubled the render time)
        mount = p.createVisualShape(
            pybullet.GEOM_CYLINDER, radius=spec.d + 0.004, length=0.008, rgbaColor=[0.55, 0.55, 0.6, 1]
        )
        p.createMultiBody(0, -1, mount, basePosition=[0, 0, -0.004])
        # backbone spheres and spacer disks
        n_pts = spec.n_segments * (self.points_per_segment - 1) + 1
        ball = p.createVisualShape(pybullet.GEOM_SPHERE, radius=0.0022, rgbaColor=[0.2, 0.35, 0.8, 1])
        self._balls = [p.createMultiBody(0, -1, ball) for _ in range(n_pts)]
        disk = p.createVisualShape(
            pybullet.GEOM_CYLINDER, radius=spec.body_radius, length=0.002, rgbaColor=[0.85, 0.85, 0.85, 1]
        )
        self._disks = [p.createMultiBody(0, -1, disk, basePosition=_AWAY.tolist()) for _ in range(spec.n_segments)]
        # the marker cube on the tip: six textured quads, each a marker in
        # a white quiet zone
        import cv2

        self.marker_length = float(marker_length)
        self.cube_side = CUBE_MARGIN * self.marker_length
        self.markers = cube_markers(self.cube_side, first_id=marker_id)
        tracker = ArucoTracker(
            logitech_like(), marker_length=marker_length, dictionary=dictionary, markers=self.markers
        )
        px = 280
        margin = int(round(px * (1 - 1 / CUBE_MARGIN) / 2))
        half = self.cube_side / 2
        obj_path = Path(self._tmp.name) / "face.obj"
        obj_path.write_text(_grid_quad_obj(half, 12))
        self._faces = {}
        for mid in self.markers:
            tex = np.full((px, px), 255, np.uint8)
            tex[margin : px - margin, margin : px - margin] = tracker.marker_image(px - 2 * margin, marker_id=mid)
            tex_path = Path(self._tmp.name) / f"marker_{mid}.png"
            cv2.imwrite(str(tex_path), cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR))
            quad = p.createVisualShape(pybullet.GEOM_MESH, fileName=str(obj_path), meshScale=[1, 1, 1])
            body = p.createMultiBody(0, -1, quad)
            p.changeVisualShape(body, -1, textureUniqueId=p.loadTexture(str(tex_path)), rgbaColor=[1, 1, 1, 1])
            self._faces[mid] = body
        self._obstacles: list[int] = []
        self._occluder: int | None = None
        self._board: int | None = None
        self._view, self._proj = self._matrices()
        self.shape: Shape | None = None

    # ------------------------------------------------------------------ camera
    @staticmethod
    def render_intrinsics(image_size: tuple[int, int], focal_px: float, supersample: int) -> CameraIntrinsics:
        """The exact pinhole model of the rendered frames, in OpenCV's pixel convention.
        The tiny renderer samples pixel ``(i, r)`` at GL coordinates ``(i, H - 1 - r)``
        (measured on rendered edges), so at ``s``-times supersampling and area averaging
        ``cx = W/2 - (s - 1)/(2 s)`` and ``cy = H/2 - (s + 1)/(2 s)``."""
        (w, h), s, f = (int(image_size[0]), int(image_size[1])), int(supersample), float(focal_px)
        if w <= 0 or h <= 0 or not f > 0:
            raise ValueError(f"image size {image_size} and focal length {focal_px} px must be positive")
        K = np.array([[f, 0, w / 2 - (s - 1) / (2 * s)], [0, f, h / 2 - (s + 1) / (2 * s)], [0, 0, 1]])
        return CameraIntrinsics(K, np.zeros(5), (w, h))

    def _matrices(self):
        (w, h), K = self.intrinsics.image_size, self.intrinsics.K
        T = self.camera_to_base
        eye, fwd, down = T.t, T.R[:, 2], T.R[:, 1]
        view = self._p.computeViewMatrix(eye.tolist(), (eye + fwd).tolist(), (-down).tolist())
        fov = float(np.degrees(2 * np.arctan(h / (2 * K[1, 1]))))
        proj = self._p.computeProjectionMatrixFOV(fov, w / h, 0.01, 2.0)
        return view, proj

    def tracker(self, **overrides) -> ArucoTracker:
        """An :class:`ArucoTracker` for this scene's camera and marker cube."""
        kw = dict(
            marker_length=self.marker_length,
            dictionary=self.dictionary,
            markers=self.markers,
            camera_to_base=self.camera_to_base,
        )
        kw.update(overrides)
        return ArucoTracker(self.intrinsics, **kw)

    def render(self) -> np.ndarray:
        """The camera frame (BGR uint8, H x W x 3): rendered (at ``supersample`` times the
        resolution and area-averaged if above 1), blurred by a Gaussian point-spread
        function of ``blur_px`` and with Gaussian sensor noise of ``pixel_noise`` grey levels."""
        import cv2

        (w, h), s = self.intrinsics.image_size, self.supersample
        img = self._p.getCameraImage(
            w * s,
            h * s,
            self._view,
            self._proj,
            renderer=self._pb.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=[0.3, 0.4, 1.0],
            lightAmbientCoeff=0.7,
            lightDiffuseCoeff=0.4,
            lightSpecularCoeff=0.0,
        )[2]
        rgb = np.asarray(img, np.uint8).reshape(h * s, w * s, 4)[:, :, 2::-1]
        if s > 1:  # average s x s samples per pixel, as a lens and sensor integrate (no aliased edges)
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        if self.blur_px > 0:  # the lens: a Gaussian point-spread function (no real camera is pixel-sharp)
            rgb = cv2.GaussianBlur(np.ascontiguousarray(rgb), (0, 0), self.blur_px)
        if self.pixel_noise > 0:  # sensor noise on the luminance (the same in the three channels)
            noise = self._rng.standard_normal((h, w, 1), dtype=np.float32) * np.float32(self.pixel_noise)
            rgb = np.clip(rgb.astype(np.float32) + noise, 0, 255).astype(np.uint8)
        return np.ascontiguousarray(rgb)

    # ------------------------------------------------------------------ scene
    def update(self, shape: Shape, index: int = 0) -> None:
        """Draw sample ``index`` of ``shape`` (the truth shape, ``points_per_segment`` per segment)."""
        pts = shape.points[index].detach().cpu().numpy().astype(float)
        if pts.shape[0] != len(self._balls):
            raise ValueError(
                f"the scene draws {len(self._balls)} backbone points, the shape has {pts.shape[0]} "
                f"(use points_per_segment={self.points_per_segment})"
            )
        p = self._p
        inside = np.linalg.norm(pts - pts[-1], axis=1) < 0.9 * self.cube_side  # the end of the backbone, in the cap
        for b, x, hide in zip(self._balls, pts, inside):
            p.resetBasePositionAndOrientation(b, (x if not hide else _AWAY).tolist(), [0, 0, 0, 1])
        k = self.points_per_segment - 1
        for j, dsk in enumerate(self._disks[:-1]):  # the last spacer is the tip, inside the cap
            end = (j + 1) * k
            tangent = pts[end] - pts[end - 1]
            p.resetBasePositionAndOrientation(dsk, pts[end].tolist(), _quat_from_matrix(_frame_z(tangent)))
        R = shape.tip_rotation[index].detach().cpu().numpy().astype(float)
        for mid, body in self._faces.items():
            m = self.markers[mid]
            p.resetBasePositionAndOrientation(body, (pts[-1] + R @ m.t).tolist(), _quat_from_matrix(R @ m.R))
        self.shape = shape

    def hide_robot(self) -> None:
        """Move the robot's body and marker cube out of view (until the next :meth:`update`)."""
        for b in [*self._balls, *self._disks, *self._faces.values()]:
            self._p.resetBasePositionAndOrientation(b, _AWAY.tolist(), [0, 0, 0, 1])

    def show_chessboard(
        self,
        pose: RigidTransform | None,
        pattern: tuple[int, int] = CHESSBOARD_PATTERN,
        square: float = CHESSBOARD_SQUARE,
    ) -> None:
        """Put a printed chessboard (``pattern`` inner corners, ``square`` m squares, one white
        square of margin) at ``pose`` (board-to-base; the board in its x-y plane, facing +z),
        or take it away with ``None``."""
        p = self._p
        if self._board is None:
            import cv2

            cols, rows = pattern[0] + 1, pattern[1] + 1
            px = 40
            tex = np.full(((rows + 2) * px, (cols + 2) * px), 255, np.uint8)
            for r in range(rows):
                for c in range(cols):
                    if (r + c) % 2 == 0:
                        tex[(r + 1) * px : (r + 2) * px, (c + 1) * px : (c + 2) * px] = 0
            tex_path = Path(self._tmp.name) / "chessboard.png"
            cv2.imwrite(str(tex_path), cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR))
            obj_path = Path(self._tmp.name) / "board.obj"
            obj_path.write_text(_grid_quad_obj((cols + 2) * square / 2, 16, (rows + 2) * square / 2))
            vis = p.createVisualShape(self._pb.GEOM_MESH, fileName=str(obj_path), meshScale=[1, 1, 1])
            self._board = p.createMultiBody(0, -1, vis, basePosition=_AWAY.tolist())
            p.changeVisualShape(self._board, -1, textureUniqueId=p.loadTexture(str(tex_path)), rgbaColor=[1, 1, 1, 1])
        if pose is None:
            p.resetBasePositionAndOrientation(self._board, _AWAY.tolist(), [0, 0, 0, 1])
        else:
            p.resetBasePositionAndOrientation(self._board, pose.t.tolist(), _quat_from_matrix(pose.R))

    def marker_pose(self, marker_id: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(centre, R)`` of a marker (default the top one) in the base frame."""
        body = self._faces[min(self._faces) if marker_id is None else marker_id]
        pos, quat = self._p.getBasePositionAndOrientation(body)
        return np.asarray(pos), np.asarray(self._p.getMatrixFromQuaternion(quat)).reshape(3, 3)

    def add_sphere(self, centre, radius: float, rgba=(0.3, 0.75, 0.3, 1.0)) -> int:
        """A sphere obstacle (drawn only: the truth model does not collide)."""
        return self.add_obstacle(Sphere(centre, radius), rgba)

    def add_obstacle(self, obstacle, rgba=(0.3, 0.75, 0.3, 1.0)) -> int:
        """Draw a :class:`~tdcr_lib.robots.obstacles.Sphere` or :class:`~tdcr_lib.robots.obstacles.Cylinder`
        (the truth model does not collide with it)."""
        (obstacle,) = check_obstacles([obstacle])
        if isinstance(obstacle, Sphere):
            vis = self._p.createVisualShape(self._pb.GEOM_SPHERE, radius=obstacle.radius, rgbaColor=list(rgba))
        else:
            vis = self._p.createVisualShape(
                self._pb.GEOM_CYLINDER,
                radius=obstacle.radius,
                length=obstacle.z_max - obstacle.z_min,
                rgbaColor=list(rgba),
            )
        body = self._p.createMultiBody(0, -1, vis, basePosition=list(map(float, obstacle.center)))
        self._obstacles.append(body)
        return body

    def clear_obstacles(self) -> None:
        """Remove every obstacle added by :meth:`add_obstacle`."""
        for body in self._obstacles:
            self._p.removeBody(body)
        self._obstacles = []

    def occlude(self, on: bool = True) -> None:
        """Put (or take away) a card between the camera and the workspace: the marker is not seen."""
        if on and self._occluder is None:
            vis = self._p.createVisualShape(
                self._pb.GEOM_BOX, halfExtents=[0.15, 0.15, 0.001], rgbaColor=[0.3, 0.25, 0.2, 1]
            )
            mid = self.camera_to_base.t + 0.05 * self.camera_to_base.R[:, 2]
            self._occluder = self._p.createMultiBody(
                0, -1, vis, basePosition=mid.tolist(), baseOrientation=_quat_from_matrix(self.camera_to_base.R)
            )
        elif not on and self._occluder is not None:
            self._p.removeBody(self._occluder)
            self._occluder = None

    def close(self) -> None:
        try:
            self._p.disconnect()
        except Exception:  # already disconnected
            pass
        self._tmp.cleanup()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


def _grid_quad_obj(half: float, n: int, half_y: float | None = None) -> str:
    """A rectangle ``2 half`` by ``2 half_y`` (default square) in the x-y plane facing +z, as an OBJ mesh of ``n x n``
    cells with texture coordinates. The tiny renderer interpolates texture coordinates
    affinely within a triangle; on a two-triangle quad seen at a slant that bends the
    marker's straight edges at the diagonal (and the detector loses it), on a fine grid
    the bend is negligible."""
    lines = []
    for j in range(n + 1):
        for i in range(n + 1):
            u, v = i / n, j / n
            lines.append(f"v {(2 * u - 1) * half:.9g} {(2 * v - 1) * (half if half_y is None else half_y):.9g} 0")
            lines.append(f"vt {u:.9g} {v:.9g}")
    lines.append("vn 0 0 1")
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i + 1
            b, c, d = a + 1, a + n + 2, a + n + 1
            lines.append(f"f {a}/{a}/1 {b}/{b}/1 {c}/{c}/1")
            lines.append(f"f {a}/{a}/1 {c}/{c}/1 {d}/{d}/1")
    return "\n".join(lines) + "\n"


def _frame_z(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector along ``z``."""
    z = z / np.linalg.norm(z)
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


class TwinCamera(CameraSource):
    """The twin's camera as a :class:`~tdcr_lib.robots.hardware.camera.CameraSource`; ``t`` is
    the twin's clock."""

    def __init__(self, scene: TwinScene, clock=lambda: 0.0) -> None:
        self.scene, self._clock = scene, clock
        self.width, self.height = scene.intrinsics.image_size

    def read(self) -> tuple[np.ndarray, float]:
        return self.scene.render(), float(self._clock())


@dataclass
class TwinCalibration:
    """What :func:`calibrate_twin` found, the README's lab procedure run on the twin."""

    intrinsics: CameraIntrinsics
    """From :func:`~tdcr_lib.robots.hardware.calibrate_chessboard` on rendered chessboard views."""
    camera_to_base: RigidTransform
    """From :func:`~tdcr_lib.robots.hardware.fit_rigid_transform` on tracked jig poses."""
    reprojection_rms: float
    """Chessboard reprojection RMS (px)."""
    rigid_residual: float
    """RMS residual of the rigid fit (m)."""
    views: int
    """Chessboard views in which the board was found (of ``views_shown``)."""
    views_shown: int
    jig_poses: int
    check: dict
    """On ``check_poses`` other poses, the tracked tip against the true tip with the
    calibrated and with the exact camera model (mm): ``bias`` (mean error vector),
    ``bias_norm``, ``rmse`` (Euclidean), ``median``; keys suffixed ``_exact`` for the
    exact model; the calibration's own error, without the tracker noise both share:
    ``rotation_deg`` and ``offset_mm`` (at the poses' centroid) of the rigid map from the
    exact-model to the calibrated-model tips, and ``difference_rms_mm`` between them."""

    def summary(self) -> dict[str, float]:
        c = self.check
        return {
            "reprojection_rms_px": self.reprojection_rms,
            "rigid_residual_mm": self.rigid_residual * 1e3,
            "views": self.views,
            "jig_poses": self.jig_poses,
            "tip_bias_mm": c["bias_norm"],
            "tip_rmse_mm": c["rmse"],
            "tip_rmse_exact_mm": c["rmse_exact"],
            "rotation_deg": c["rotation_deg"],
            "offset_mm": c["offset_mm"],
            "difference_rms_mm": c["difference_rms_mm"],
        }


def chessboard_pose(scene: TwinScene, rng: np.random.Generator) -> RigidTransform:
    """A random pose of the calibration board in front of the scene's camera, as a person
    holds it: 0.22-0.32 m away, within 20 mm of the optical axis, tilted up to 30 degrees,
    turned any way in its plane."""
    from scipy.spatial.transform import Rotation

    eye, R_cam = scene.camera_to_base.t, scene.camera_to_base.R
    dist = rng.uniform(0.22, 0.32)
    centre = eye + dist * R_cam[:, 2] + R_cam[:, :2] @ rng.uniform(-0.02, 0.02, 2)
    tilt = Rotation.from_rotvec(np.r_[rng.uniform(-1, 1, 2) * np.radians(30) / np.sqrt(2), 0.0])
    spin = Rotation.from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)])
    facing = R_cam @ np.diag([1.0, -1.0, -1.0])  # the board's +z toward the camera
    return RigidTransform(facing @ (tilt * spin).as_matrix(), centre)


def calibrate_twin(
    scene: TwinScene,
    *,
    views: int = 15,
    jig_poses: int = 12,
    check_poses: int = 20,
    payload: float = 0.0,
    seed: int = 0,
) -> TwinCalibration:
    """Calibrate the twin's camera as a lab calibrates its own (README, "Calibration"):

    1. ``views`` renders of a printed chessboard (9 x 6 inner corners, 15 mm squares) held at
       0.22-0.32 m from the camera, tilted up to 30 degrees, the robot out of view ->
       :func:`calibrate_chessboard` -> intrinsics (with distortion) and the reprojection RMS;
    2. the tip at ``jig_poses`` known positions (actions within 30 % of the bounds; a jig
       fixes the tip, the truth model gives where) tracked in the camera frame with those
       intrinsics -> :func:`fit_rigid_transform` -> camera-to-base and its residual;
    3. ``check_poses`` further poses tracked with the calibrated and with the exact model,
       against the true tip: the tip bias that the calibration leaves."""
    from scipy.spatial.transform import Rotation

    from .hardware.calibration import calibrate_chessboard, fit_rigid_transform

    rng = np.random.default_rng(seed)
    spec = scene.spec
    images = []
    scene.hide_robot()
    for _ in range(int(views)):
        scene.show_chessboard(chessboard_pose(scene, rng))
        images.append(scene.render())
    scene.show_chessboard(None)
    intr = calibrate_chessboard(images, CHESSBOARD_PATTERN, CHESSBOARD_SQUARE)
    bounds = np.asarray(spec.action_bounds)
    sim = SimRobot(spec, payload, noise=0.0, sense_points=False, points_per_segment=scene.points_per_segment)

    def tracked(tracker, n):
        cam, true = [], []
        for _ in range(n):
            sim.reset(torch.from_numpy(rng.uniform(-0.3, 0.3, (1, spec.n_actions)) * bounds))
            scene.update(sim.shape)
            tracker.reset()  # unrelated poses: no prior orientation
            det = tracker.detect(scene.render())
            if det is not None:
                cam.append(det.tip)
                true.append(sim.shape.tip[0].numpy())
        return np.asarray(cam), np.asarray(true)

    in_camera = scene.tracker(camera_to_base=RigidTransform(np.eye(3), np.zeros(3)))
    in_camera = ArucoTracker(
        intr, marker_length=in_camera.marker_length, dictionary=scene.dictionary, markers=scene.markers
    )
    cam, base = tracked(in_camera, int(jig_poses))
    if len(cam) < 4:
        raise RuntimeError(f"the marker was found in {len(cam)} of {jig_poses} jig poses; need 4")
    cam_to_base, resid = fit_rigid_transform(cam, base)
    calibrated = ArucoTracker(
        intr,
        marker_length=in_camera.marker_length,
        dictionary=scene.dictionary,
        markers=scene.markers,
        camera_to_base=cam_to_base,
    )
    exact = scene.tracker()
    check: dict = {}
    errs = {"": [], "_exact": []}
    exact_pts, cal_pts = [], []
    for _ in range(int(check_poses)):
        sim.reset(torch.from_numpy(rng.uniform(-0.3, 0.3, (1, spec.n_actions)) * bounds))
        scene.update(sim.shape)
        frame = scene.render()
        calibrated.reset(), exact.reset()  # unrelated poses: no prior orientation
        d_cal, d_ex = calibrated.detect(frame), exact.detect(frame)
        if d_cal is None or d_ex is None:
            continue
        truth = sim.shape.tip[0].numpy()
        errs[""].append((d_cal.tip - truth) * 1e3)
        errs["_exact"].append((d_ex.tip - truth) * 1e3)
        exact_pts.append(d_ex.tip)
        cal_pts.append(d_cal.tip)
    for suffix, e in errs.items():
        e = np.asarray(e)
        check["bias" + suffix] = e.mean(0).tolist()
        check["bias_norm" + suffix] = float(np.linalg.norm(e.mean(0)))
        check["rmse" + suffix] = float(np.sqrt(np.mean(np.sum(e**2, 1))))
        check["median" + suffix] = float(np.median(np.linalg.norm(e, axis=1)))
    # the calibration's own error, without the tracker noise both models share: the rigid map
    # from the exact-model tips to the calibrated-model tips, about the poses' centroid
    exact_pts, cal_pts = np.asarray(exact_pts), np.asarray(cal_pts)
    err_map, _ = fit_rigid_transform(exact_pts, cal_pts)
    centre = exact_pts.mean(0)
    check["rotation_deg"] = float(np.degrees(Rotation.from_matrix(err_map.R).magnitude()))
    check["offset_mm"] = float(np.linalg.norm(err_map.apply(centre) - centre) * 1e3)
    check["difference_rms_mm"] = float(np.sqrt(np.mean(np.sum((cal_pts - exact_pts) ** 2, 1))) * 1e3)
    check["poses"] = len(exact_pts)
    return TwinCalibration(
        intr,
        cam_to_base,
        float(intr.rms_px),
        resid,
        views=intr.views,
        views_shown=len(images),
        jig_poses=len(cam),
        check=check,
    )


class TwinRobot(Robot):
    """The digital twin, batch 1: truth mechanics (with an unknown tip ``payload``, kg)
    for the body, the rendered camera and :class:`ArucoTracker` for the measurement, in a
    :class:`~tdcr_lib.robots.regime.Regime` (default the paper's): the servos, backlash and
    latency act as in :class:`SimRobot` (the frame is rendered from the shape
    ``regime.latency`` periods old), frames are lost with ``regime.frame_loss``, and the
    tip noise comes from the rendered frames, not from ``regime.tip_noise``. With
    ``regime.calibration == "lab"`` the tracker uses a :class:`TwinCalibration`
    (``calibration``, or one made by :func:`calibrate_twin` on construction), not the
    renderer's exact camera.

    ``measure()`` reports the tracked tip (``None`` when the marker is not found) and no
    backbone points, like the real rig; :attr:`shape` is the true shape, :attr:`last_frame`
    the last rendered image and :attr:`last_detection` its detection. ``close()`` releases
    the scene if the twin made it (pass ``scene=`` to share one). With ``frame_log`` (a list)
    every frame that reaches the tracker appends the tracked tip's error against the true tip
    (mm, NaN when not found), the error of the same tracker judging that frame alone (the
    lower-error pose of an ambiguous marker, no prior), whether the marker was ambiguous and
    the angle it was seen at: :func:`~tdcr_lib.experiments.camera_study.tracker_in_loop` and
    :func:`~tdcr_lib.experiments.camera_study.tracker_noise_by_view` tabulate them."""

    def __init__(
        self,
        spec: RobotSpec,
        payload: float = 0.0,
        *,
        regime: Regime | None = None,
        dt: float | None = None,
        seed: int = 0,
        scene: TwinScene | None = None,
        calibration: TwinCalibration | None = None,
        obstacles=(),
        frame_log: list | None = None,
        **scene_kwargs,
    ) -> None:
        regime = Regime.paper() if regime is None else regime
        if not isinstance(regime, Regime):
            raise TypeError(f"regime must be a Regime, got {type(regime).__name__}")
        if dt is not None:
            regime = regime.replace(dt=float(dt))
        self.spec, self.regime, self.dt, self.payload = spec, regime, regime.dt, float(payload)
        self._owns_scene = scene is None
        self.scene = scene or TwinScene(spec, seed=seed, **scene_kwargs)
        body = regime.replace(tip_noise=0.0, frame_loss=0.0, calibration="exact", calib_rotation=0.0, calib_offset=0.0)
        self.obstacles = check_obstacles(obstacles)
        self._sim = SimRobot(
            spec,
            payload,
            regime=body,
            batch=1,
            seed=seed,
            sense_points=False,
            points_per_segment=self.scene.points_per_segment,
            obstacles=self.obstacles,
        )
        self.calibration = None
        if regime.calibration == "lab":
            self.calibration = calibration or calibrate_twin(self.scene, payload=payload, seed=seed)
            c = self.calibration
            self.tracker = ArucoTracker(
                c.intrinsics,
                marker_length=self.scene.marker_length,
                dictionary=self.scene.dictionary,
                markers=self.scene.markers,
                camera_to_base=c.camera_to_base,
            )
        else:
            self.tracker = self.scene.tracker()
        self.camera = TwinCamera(self.scene, clock=lambda: self._sim.time)
        self._drawn = [self.scene.add_obstacle(o) for o in self.obstacles]  # in the rendered image
        self._seed = int(seed)
        self._loss_rng = np.random.default_rng([self._seed, 104_729])
        self.last_frame: np.ndarray | None = None
        self.last_detection = None
        self.frame_log = frame_log
        if frame_log is not None:  # the same tracker judging each frame alone: never ambiguous, no prior
            self._alone = copy.copy(self.tracker)
            self._alone.ambiguity_ratio, self._alone.ambiguity_px = 1.0, 0.0
            self._alone.reset()

    @property
    def shape(self) -> Shape:
        return self._sim.shape

    @property
    def actions(self) -> torch.Tensor:
        return self._sim.actions

    def reset(self, actions: torch.Tensor | None = None) -> Observation:
        self._sim.reset(actions)
        self._loss_rng = np.random.default_rng([self._seed, 104_729])
        self.tracker.reset()  # a new run: no prior orientation from the last one
        return self.measure()

    def apply(self, actions: torch.Tensor) -> None:
        self._sim.apply(actions)

    def measure(self) -> Observation:
        self.scene.update(self._sim.sensed_shape)
        frame, t = self.camera.read()
        dropped = self.regime.frame_loss > 0 and self._loss_rng.random() < self.regime.frame_loss
        det = None if dropped else self.tracker.detect(frame)  # a dropped frame (USB, exposure) never reaches it
        self.last_frame, self.last_detection = frame, det
        if self.frame_log is not None and not dropped:
            truth = self._sim.sensed_shape.tip[0].numpy()
            alone = self._alone.detect(frame)
            self.frame_log.append(
                {
                    "error_mm": np.nan if det is None else float(np.linalg.norm(det.tip - truth) * 1e3),
                    "alone_mm": np.nan if alone is None else float(np.linalg.norm(alone.tip - truth) * 1e3),
                    "ambiguous": det is not None and det.ambiguous,
                    "view_angle": np.nan if det is None else float(det.view_angle),
                }
            )
        tip = None if det is None else torch.as_tensor(det.tip, dtype=torch.float64).unsqueeze(0)
        std = None if det is None or det.tip_std is None else torch.tensor([det.tip_std], dtype=torch.float64)
        return Observation(
            tip=tip, points=None, actions=self._sim.actions, time=t, obstacles=self.obstacles, tip_std=std
        )

    def release(self) -> None:
        """Close the scene if this twin made it (else take this twin's obstacles out of it)."""
        if self._owns_scene:
            self.scene.close()
        else:
            for body in self._drawn:
                self.scene._p.removeBody(body)
                self.scene._obstacles.remove(body)
            self._drawn = []
