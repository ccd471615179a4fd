"""Tip tracking with an ArUco marker: pixels -> marker pose -> tip in the robot base frame.

:class:`ArucoTracker` detects the marker with ``cv2.aruco.ArucoDetector`` (sub-pixel
corner refinement), estimates its pose with ``cv2.solvePnP(..., SOLVEPNP_IPPE_SQUARE)``
(the solver made for one square marker), adds the marker-to-tip offset and maps the
result into the robot base frame with the camera-to-base transform::

    p_tip,base = R_cb (R_cm o + t_cm) + t_cb

``o`` the tip in the marker frame (x right, y up in the printed marker, z out of its
face). A frame without the marker (occluded, out of view, blurred) gives ``None``.

**The tilt ambiguity of one square.** The four corners of one planar square fit two
poses, mirrored about the line of sight; IPPE returns both, ordered by reprojection
error. Seen nearly face-on, or small and noisy, the two errors are close (their ratio
below ``ambiguity_ratio``, or apart by at most ``ambiguity_px``: both within the corner
noise) and image noise alone can rank the wrong one first. The tip
lies half a cube side behind the face, so that pose moves it by millimetres: on the
twin, one such frame put the tip 8.3 mm off during a closed-loop circle (the correct pose
had a reprojection error 1.38 times the wrong one's). Both poses are therefore kept, and
an ambiguous frame takes the one whose tip orientation is nearest a *prior*: the
orientation of the last accepted detection (the tip turns a few degrees per frame, the
mirrored pose is tens of degrees away), within ``prior_frames`` calls of :meth:`detect`,
or one the caller passes (a model's prediction). Without a prior the lower error wins.
With two or more markers in view the joint fit over all their corners (not coplanar) is
started from each of the squarest marker's poses and keeps the better fit.
:meth:`ArucoTracker.reset` forgets the prior (a robot calls it when it is reset).

**Corner accuracy.** Depth comes from the marker's apparent size, so a corner bias of
0.2 px on a 50 px marker at 0.25 m is a 1 mm depth error. The detector's own refinement
(``cornerSubPix``) is built for chessboard saddles and pulls the L-shaped outer corners of
a marker about 0.2 px inward. :func:`refine_corners` (the default, ``refine="edges"``)
instead locates each of the four sides at many points as the mid-level crossing of the
intensity profile across the edge (unbiased under a symmetric blur), fits a line to each
side in undistorted pixel coordinates and intersects adjacent lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calibration import CameraIntrinsics, RigidTransform

__all__ = ["ArucoTracker", "TipDetection", "ViewNoise", "refine_corners", "cube_markers"]


def cube_markers(side: float, first_id: int = 0) -> dict[int, RigidTransform]:
    """Marker poses in the tip frame for a cube of edge ``side`` (m) centred on the tip
    (the backbone's end inside it): ids ``first_id`` (top, facing along the tip tangent),
    ``first_id + 1..4`` (the sides +x, -x, +y, -y, each with its marker's y axis along the
    tangent) and ``first_id + 5`` (the bottom, around the backbone). A closed cube matters:
    through an open face the camera sees the inside of the opposite one, a mirrored
    marker. From any direction one face is within 54.7 degrees of the line of sight,
    so the tracker always has a face it trusts (``max_view_angle`` 55), and where two or
    three are in view their corners fix the pose jointly."""
    a = float(side)
    e1, e2, e3 = np.eye(3)
    h = a / 2
    faces = [
        (np.eye(3), (0, 0, h)),
        (np.column_stack([e2, e3, e1]), (h, 0, 0)),
        (np.column_stack([-e2, e3, -e1]), (-h, 0, 0)),
        (np.column_stack([-e1, e3, e2]), (0, h, 0)),
        (np.column_stack([e1, e3, -e2]), (0, -h, 0)),
        (np.column_stack([e2, e1, -e3]), (0, 0, -h)),
    ]
    return {first_id + k: RigidTransform(R, np.asarray(c, float)) for k, (R, c) in enumerate(faces)}


def refine_corners(
    gray: np.ndarray, corners: np.ndarray, K: np.ndarray, dist: np.ndarray, reach: float = 3.0, step: float = 0.25
) -> np.ndarray | None:
    """Sub-pixel corners of a dark square on a light surround by edge-line fitting.

    ``corners (4, 2)`` the detector's corners in pixels; returns the refined corners in
    *undistorted* pixel coordinates (``K`` applies, no distortion), or ``None`` when an
    edge cannot be located (too small, too blurred). ``reach`` (px) is how far across
    each edge the profile is sampled."""
    import cv2

    img = gray.astype(np.float32)
    c = np.asarray(corners, np.float64).reshape(4, 2)
    side = np.linalg.norm(c - np.roll(c, -1, 0), axis=1)
    if side.min() < 12:
        return None
    reach = min(reach, 0.1 * side.min())  # stay inside the 1-bit black border
    centre = c.mean(0)
    offs = np.arange(-reach, reach + 1e-9, step)
    lines = []
    for k in range(4):
        a, b = c[k], c[(k + 1) % 4]
        t = np.linspace(0.12, 0.88, max(8, int(side[k] / 1.5)))
        pts = a + t[:, None] * (b - a)
        d = (b - a) / side[k]
        n = np.array([-d[1], d[0]])
        if np.dot(centre - a, n) > 0:
            n = -n  # outward: from the black border to the white surround
        samples = pts[:, None, :] + offs[None, :, None] * n  # (P, O, 2)
        prof = cv2.remap(
            img,
            samples[..., 0].astype(np.float32),
            samples[..., 1].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(np.float64)
        lo, hi = prof[:, :3].mean(1), prof[:, -3:].mean(1)
        good = hi - lo > 20.0
        mid = (lo + hi) / 2
        edge = []
        for i in np.nonzero(good)[0]:
            above = np.nonzero(prof[i] >= mid[i])[0]
            if above.size == 0 or above[0] == 0:
                continue
            j = above[0]
            f = (mid[i] - prof[i, j - 1]) / (prof[i, j] - prof[i, j - 1])
            edge.append(pts[i] + (offs[j - 1] + f * step) * n)
        if len(edge) < 5:
            return None
        e = np.asarray(edge)
        if np.abs(dist).max(initial=0) > 0:
            e = cv2.undistortPoints(e.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
        m = e.mean(0)
        _, _, vt = np.linalg.svd(e - m)
        lines.append((m, vt[0]))
    out = []
    for k in range(4):  # corner k joins side k-1 (from corner k-1) and side k (from corner k)
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        A = np.stack([d1, -d2], 1)
        if abs(np.linalg.det(A)) < 1e-6:
            return None
        s_, _ = np.linalg.solve(A, p2 - p1)
        out.append(p1 + s_ * d1)
    return np.asarray(out)


@dataclass(frozen=True)
class ViewNoise:
    """The tracker's estimate of a detection's tip noise (m, std per coordinate) from the
    angle at which its marker is seen: ``sigma`` where the marker is seen at ``face_on``
    degrees or more off its normal, growing as ``face_on / view_angle`` closer to face-on,
    at most ``max_factor`` times ``sigma``. Why: seen nearly face-on, the four corners of a
    small square fix its tilt poorly, and the tip, half a cube's edge behind the face, moves
    with the tilt. The numbers were read off the lab policy's 2965 frames of notebook 05's
    lab-regime runs (a 3-D error RMS of 0.38-0.53 mm beyond 15 degrees, 0.78-0.91 mm at 5-15:
    about twice); notebook 05 now tabulates every row's frames by view angle
    (:func:`~tdcr_lib.experiments.camera_study.tracker_noise_by_view`: 0.21-0.29 mm per
    coordinate beyond 20 degrees, 0.60 below 15). ``sigma`` is the lab's nominal 0.33 mm
    (``Regime.lab().tip_noise``); only the ratio matters to
    :class:`~tdcr_lib.robots.tip_filter.TipFilter`."""

    sigma: float = 0.00033
    face_on: float = 20.0
    max_factor: float = 2.24

    def __post_init__(self) -> None:
        if not (self.sigma > 0 and self.face_on > 0 and self.max_factor >= 1):
            raise ValueError(
                f"ViewNoise needs sigma > 0, face_on > 0 and max_factor >= 1, got "
                f"{self.sigma}, {self.face_on}, {self.max_factor}"
            )

    def __call__(self, view_angle: float) -> float:
        factor = self.face_on / max(float(view_angle), 1e-9)
        return self.sigma * min(max(factor, 1.0), self.max_factor)


@dataclass
class TipDetection:
    tip: np.ndarray
    """Tip position in the robot base frame (m), ``(3,)``."""
    rvec: np.ndarray
    tvec: np.ndarray
    """Marker pose in the camera frame (OpenCV Rodrigues vector, translation in m)."""
    corners: np.ndarray
    """The marker's 4 image corners (px), ``(4, 2)``."""
    reprojection_px: float
    """RMS distance (px) between the detected corners and the posed marker's projection."""
    marker_id: int = 0
    """The marker the tip was found from."""
    view_angle: float = 0.0
    """Degrees between that marker's normal and the line of sight."""
    tip_rotation: np.ndarray | None = None
    """The tip frame's orientation in the camera frame, ``(3, 3)``."""
    ambiguous: bool = False
    """The marker's two IPPE poses fitted about as well (the tracker's ``ambiguity_ratio``
    and ``ambiguity_px``); the one nearest the prior was taken, if there was one."""
    tip_std: float | None = None
    """The tracker's estimate of this tip's noise (m, std per coordinate): its
    :class:`ViewNoise` at ``view_angle``."""


class ArucoTracker:
    """``tracker.detect(frame) -> TipDetection | None``.

    ``marker_length`` (m) is the black square's side; ``dictionary`` a
    ``cv2.aruco.DICT_*`` name; ``marker_id`` the id on the tip (others are ignored);
    ``markers`` instead several markers by id with their poses in the tip frame (e.g.
    :func:`cube_markers`): the one seen most squarely gives the tip;
    ``tip_offset`` (m) the tip in the marker frame; ``camera_to_base`` the camera's pose
    in the base frame (identity: report in the camera frame); ``refine`` ``"edges"``
    (:func:`refine_corners`, the default) or ``"opencv"`` (the detector's ``cornerSubPix``
    corners). Detections whose corner reprojection error exceeds ``max_reprojection_px``,
    or seen more than ``max_view_angle`` degrees off the marker's normal (where the pose
    of a small marker becomes unreliable: on the twin's rendered frames the error grows
    from under 0.8 mm below 50 degrees to 2 mm at 60 and up to 9 mm beyond), are rejected
    (``None``). ``ambiguity_ratio``, ``ambiguity_px`` and ``prior_frames``: the tilt ambiguity (module doc).
    ``view_noise`` (default :class:`ViewNoise`) sets each detection's ``tip_std``."""

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        *,
        marker_length: float = 0.02,
        dictionary: str = "DICT_4X4_50",
        marker_id: int = 0,
        tip_offset=(0.0, 0.0, 0.0),
        camera_to_base: RigidTransform | None = None,
        max_reprojection_px: float = 3.0,
        refine: str = "edges",
        max_view_angle: float = 55.0,
        max_joint_view_angle: float = 70.0,
        markers: dict[int, RigidTransform] | None = None,
        ambiguity_ratio: float = 3.0,
        ambiguity_px: float = 0.1,
        prior_frames: int = 10,
        view_noise: ViewNoise | None = None,
    ) -> None:
        import cv2

        self.view_noise = ViewNoise() if view_noise is None else view_noise
        if not isinstance(self.view_noise, ViewNoise):
            raise TypeError(f"view_noise must be a ViewNoise, got {type(view_noise).__name__}")

        if not ambiguity_ratio >= 1.0:
            raise ValueError(f"ambiguity_ratio must be at least 1, got {ambiguity_ratio}")
        if int(prior_frames) < 0:
            raise ValueError(f"prior_frames must be >= 0, got {prior_frames}")
        if not ambiguity_px >= 0:
            raise ValueError(f"ambiguity_px must be >= 0, got {ambiguity_px}")
        self.ambiguity_ratio, self.ambiguity_px = float(ambiguity_ratio), float(ambiguity_px)
        self.prior_frames = int(prior_frames)
        self._prior: np.ndarray | None = None  # the last accepted tip orientation (camera frame)
        self._prior_age = 0

        if refine not in ("edges", "opencv"):
            raise ValueError(f"refine must be 'edges' or 'opencv', got {refine!r}")
        self.refine = refine
        self.max_view_angle = float(max_view_angle)
        self.max_joint_view_angle = max(float(max_joint_view_angle), self.max_view_angle)
        if not marker_length > 0:
            raise ValueError(f"marker_length must be positive (m), got {marker_length}")
        if not hasattr(cv2.aruco, dictionary):
            raise ValueError(f"unknown ArUco dictionary {dictionary!r} (e.g. DICT_4X4_50, DICT_5X5_100)")
        self.intrinsics, self.marker_length, self.marker_id = intrinsics, float(marker_length), int(marker_id)
        self.dictionary_name = dictionary
        self.dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(self.dictionary, params)
        self.tip_offset = np.asarray(tip_offset, float).reshape(3)
        if markers is None:  # one marker, the tip at tip_offset in its frame
            markers = {self.marker_id: RigidTransform(np.eye(3), -self.tip_offset)}
        if not markers:
            raise ValueError("markers must name at least one marker")
        self.markers = dict(markers)
        # the tip in each marker's frame: o_k = -R_k^T t_k
        self._tip_in_marker = {k: -m.R.T @ m.t for k, m in self.markers.items()}
        self.camera_to_base = camera_to_base or RigidTransform(np.eye(3), np.zeros(3))
        self.max_reprojection_px = float(max_reprojection_px)
        h = self.marker_length / 2  # corner order of the detector and of SOLVEPNP_IPPE_SQUARE
        self._object = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)

    def marker_image(self, pixels: int = 200, border: int = 1, marker_id: int | None = None) -> np.ndarray:
        """Marker ``marker_id`` (default the first) to print or texture, ``pixels`` square,
        with ``border`` bits of black border."""
        import cv2

        mid = self.marker_id if marker_id is None else int(marker_id)
        return cv2.aruco.generateImageMarker(self.dictionary, mid, pixels, borderBits=border)

    def reset(self) -> None:
        """Forget the prior orientation (a new run, a robot moved while unseen)."""
        self._prior, self._prior_age = None, 0

    def detect(self, frame: np.ndarray, *, prior: np.ndarray | None = None) -> TipDetection | None:
        """The tip in ``frame``, or ``None``. ``prior`` (``(3, 3)``, the tip's expected
        orientation in the camera frame) resolves an ambiguous marker pose; default the
        last accepted detection's, if at most ``prior_frames`` calls old."""
        import cv2

        self.intrinsics.check_frame(frame)
        if prior is not None:
            prior = np.asarray(prior, float)
            if prior.shape != (3, 3) or not np.isfinite(prior).all():
                raise ValueError(f"prior must be a finite (3, 3) rotation, got shape {prior.shape}")
        elif self._prior is not None and self._prior_age <= self.prior_frames:
            prior = self._prior
        det = self._detect(frame, prior, cv2)
        if det is None:
            self._prior_age += 1
        else:
            self._prior, self._prior_age = det.tip_rotation, 1
            det.tip_std = self.view_noise(det.view_angle)
        return det

    def _detect(self, frame: np.ndarray, prior: np.ndarray | None, cv2) -> TipDetection | None:
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None:
            return None
        ids = ids.reshape(-1)
        seen = []  # per marker, its candidate poses (the second only when ambiguous)
        for mid in self.markers:
            hits = np.nonzero(ids == mid)[0]
            if len(hits) != 1:  # absent, or ambiguous (two markers with one id)
                continue
            cands = self._pose(gray, corners[hits[0]].reshape(4, 2).astype(np.float64), mid)
            if cands:
                seen.append(self._order(cands, prior))
        if not seen:
            return None
        best = min(seen, key=lambda c: c[0].view_angle)
        if len(seen) == 1:
            return best[0] if best[0].view_angle <= self.max_view_angle else None
        fits = [self._joint_pose([c[0] if c is not best else start for c in seen], start) for start in best]
        fits = [f for f in fits if f is not None]
        return min(fits, key=lambda d: d.reprojection_px) if fits else best[0]

    def _order(self, cands: list[TipDetection], prior: np.ndarray | None) -> list[TipDetection]:
        """The candidates of one marker, the one to trust first: nearest ``prior`` when ambiguous."""
        if len(cands) == 1 or prior is None:
            return cands

        def turn(d: TipDetection) -> float:  # rotation angle between d's tip orientation and the prior
            return float(np.arccos(np.clip((np.trace(prior.T @ d.tip_rotation) - 1) / 2, -1.0, 1.0)))

        return sorted(cands, key=turn)

    def _joint_pose(self, seen: list[TipDetection], best: TipDetection) -> TipDetection | None:
        """One pose of the tip frame from the corners of every trusted marker (8-20 points,
        not coplanar: no single-marker tilt ambiguity), started from ``best`` (a pose of the
        squarest marker); ``None`` if the fit fails or is worse than the threshold."""
        import cv2

        obj = np.concatenate([self._object @ self.markers[d.marker_id].R.T + self.markers[d.marker_id].t for d in seen])
        img = np.concatenate([d.corners for d in seen])
        m = self.markers[best.marker_id]
        R_cm, _ = cv2.Rodrigues(best.rvec)
        R_ct = R_cm @ m.R.T  # camera <- tip
        t_ct = best.tvec - R_ct @ m.t
        rvec0, _ = cv2.Rodrigues(R_ct)
        K = self.intrinsics.K
        ok, rvec, tvec = cv2.solvePnP(
            obj,
            img,
            K,
            None,
            rvec0.copy(),
            t_ct.reshape(3, 1).copy(),
            useExtrinsicGuess=True,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        if not ok:
            return None
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
        if err > self.max_reprojection_px:
            return None
        R_joint, _ = cv2.Rodrigues(rvec)
        return TipDetection(
            self.camera_to_base.apply(tvec.reshape(3)),
            rvec.reshape(3),
            tvec.reshape(3),
            best.corners,
            err,
            best.marker_id,
            best.view_angle,
            R_joint,
        )

    def _pose(self, gray: np.ndarray, img: np.ndarray, mid: int) -> list[TipDetection]:
        """Marker ``mid``'s poses from its corners ``img``: the best IPPE fit, and the
        mirrored one too when it fits within ``ambiguity_ratio`` or ``ambiguity_px`` of it; ``[]``
        if none passes."""
        import cv2

        K, dist = self.intrinsics.K, self.intrinsics.dist
        if self.refine == "edges":
            fine = refine_corners(gray, img, K, dist)
            if fine is None:
                return []
            img, dist = fine, np.zeros(5)  # undistorted pixel coordinates
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(self._object, img, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        out = []
        for rvec, tvec in zip(rvecs[:n], tvecs[:n]):
            proj, _ = cv2.projectPoints(self._object, rvec, tvec, K, dist)
            err = float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - img) ** 2, axis=1))))
            if err > self.max_reprojection_px or tvec[2, 0] <= 0:
                continue
            R, _ = cv2.Rodrigues(rvec)
            sight = -tvec.reshape(3) / np.linalg.norm(tvec)
            angle = float(np.degrees(np.arccos(np.clip(R[:, 2] @ sight, -1.0, 1.0))))
            if angle > self.max_joint_view_angle:
                continue
            p_cam = R @ self._tip_in_marker[mid] + tvec.reshape(3)
            tip_rot = R @ self.markers[mid].R.T  # camera <- tip
            out.append(
                TipDetection(
                    self.camera_to_base.apply(p_cam), rvec.reshape(3), tvec.reshape(3), img, err, mid, angle, tip_rot
                )
            )
        out.sort(key=lambda d: d.reprojection_px)
        if len(out) == 2:
            e0, e1 = out[0].reprojection_px, out[1].reprojection_px
            if e1 <= self.ambiguity_ratio * e0 or e1 - e0 <= self.ambiguity_px:
                out[0].ambiguous = out[1].ambiguous = True
            else:
                out = out[:1]
        return out

    def draw(self, frame: np.ndarray, detection: TipDetection | None, axis_length: float | None = None) -> np.ndarray:
        """A copy of ``frame`` with the detected marker outlined and its axes drawn
        (x red, y green, z blue), and the tip position written on it."""
        import cv2

        out = frame.copy()
        if detection is None:
            cv2.putText(out, "marker not found", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2)
            return out
        cv2.aruco.drawDetectedMarkers(
            out, [detection.corners.reshape(1, 4, 2).astype(np.float32)], np.array([[detection.marker_id]])
        )
        cv2.drawFrameAxes(
            out,
            self.intrinsics.K,
            self.intrinsics.dist,
            detection.rvec,
            detection.tvec,
            axis_length or self.marker_length,
        )
        x, y, z = detection.tip * 1e3
        cv2.putText(out, f"tip {x:.1f} {y:.1f} {z:.1f} mm", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 2)
        return out
