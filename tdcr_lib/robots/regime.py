"""The two settings every experiment runs in: the paper's quasi-static robot and a lab rig.

A :class:`Regime` says how a simulated robot (:class:`~tdcr_lib.robots.robot.SimRobot`, the
twin :class:`~tdcr_lib.robots.sim.TwinRobot`) turns commands into motion and motion into
measurements, per control period ``dt``:

1. **Servo** (each actuator channel ``i``, a position-controlled motor with an encoder)::

       q_(k+1) = q_k + clip((1 - exp(-dt / tau)) (c_k - q_k), -v_i dt, v_i dt)

   with ``c`` the command, ``q`` the encoder reading, ``tau`` the servo's lag and ``v_i``
   its speed limit (tendon channels and extension channels have their own).
2. **Backlash** on the tendon channels: a play operator of dead band ``b`` between the
   encoder and the tendon::

       p = q - b/2  if q - p > b/2;   q + b/2  if q - p < -b/2;   p otherwise

   The rod sees ``p`` (the extension channels pass through); the encoders report ``q``.
3. **Latency**: the tip measurement the controller receives at step ``k`` was taken at
   step ``k - latency``; the encoders are read with the command (fresh).
4. **Tip noise**: Gaussian, ``tip_noise`` per coordinate.
5. **Lost frames**: each frame is lost with probability ``frame_loss`` (the tip ``None``).
6. **Calibration**: ``"exact"`` measures in the true base frame; ``"lab"`` in a base frame
   found by calibration. The twin runs the README's procedure (chessboard intrinsics,
   rigid fit of the camera-to-base transform on jig poses); :class:`SimRobot`, which has no
   camera, applies a fixed rigid error of ``calib_rotation`` (rad, about a seeded random
   axis through :data:`CALIB_CENTRE`) and ``calib_offset`` (m, seeded random direction) to
   the tip it reports, the size of the twin's calibration error.

A controller may know ``dt`` and the speed limits (a lab has them from the motor
datasheet) and the latency (it is measured once); it never reads ``servo_tau``,
``backlash`` or the payload: a lab identifies a nominal lag from a step response
(:func:`tdcr_lib.control.controllers.identify_servo_lag`) and, to know its backlash, measures
it by a reversal test (:func:`tdcr_lib.control.controllers.identify_backlash`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

__all__ = ["Regime", "EFFECTS", "CALIB_CENTRE"]

EFFECTS = ("lag", "latency", "backlash", "calibration", "frame_loss")
"""The lab effects :meth:`Regime.only` switches on one at a time."""


@dataclass(frozen=True)
class Regime:
    """How a simulated robot moves and is measured; see the module doc. SI units."""

    name: str = "paper"
    """A label for tables."""
    dt: float = 0.5
    """Control period (s). Paper regime: 0.5 s, so that its 200-sample trajectories take
    the paper's 100 s period (the S-shape's ``T``); only the clock depends on it there.
    Lab: 0.1 s, a 10 Hz loop that a 30 fps USB camera with ArUco detection sustains."""
    servo_tau: float = 0.0
    """Time constant (s) of each servo's first-order lag; 0: the command is reached within
    the period. Lab: 0.15 s, a position loop of about 1 Hz bandwidth (``tau = 1/(2 pi f)``),
    the order of hobby and small industrial servos (lab-regime notes: 0.1-0.2 s). Hidden
    from controllers."""
    tendon_speed: float | None = None
    """Speed limit (m/s) of each tendon channel; ``None``: no limit. Lab: 10 mm/s, a
    lead-screw tendon actuator (e.g. a 2 mm lead at 300 rpm). Known to controllers."""
    extension_speed: float | None = None
    """Speed limit (m/s) of each extension channel; ``None``: no limit. Lab: 20 mm/s (a
    4 mm lead at 300 rpm). Known to controllers."""
    backlash: float = 0.0
    """Dead band (m) on reversal of each tendon channel. Lab: 0.2 mm, within the
    0.1-0.5 mm that gear play and tendon slack give (lab-regime notes). Hidden."""
    latency: int = 0
    """Control periods between taking the tip measurement and the controller receiving it.
    Lab: 1 (100 ms; a USB webcam frame plus detection is typically 50-100 ms old)."""
    tip_noise: float = 0.00033
    """Std (m) of the Gaussian noise on each reported tip coordinate: 0.33 mm, the paper's
    observation noise (both regimes; the twin's comes from its rendered frames instead)."""
    frame_loss: float = 0.0
    """Probability that a frame is lost (no tip that step). Lab: 2 % (motion blur,
    glare, a dropped USB frame; the notes give 1-5 %)."""
    calibration: str = "exact"
    """``"exact"`` or ``"lab"`` (see the module doc)."""
    calib_rotation: float = 0.0
    """SimRobot's calibration error: rotation (rad) of the reported tip about the base."""
    calib_offset: float = 0.0
    """SimRobot's calibration error: translation (m) of the reported tip."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("name", "calibration"):
                continue
            if f.name in ("tendon_speed", "extension_speed") and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"Regime.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"Regime.{f.name} must be finite and non-negative, got {value!r}")
        if not self.dt > 0:
            raise ValueError(f"Regime.dt must be positive, got {self.dt!r}")
        for name in ("tendon_speed", "extension_speed"):
            if getattr(self, name) == 0:
                raise ValueError(f"Regime.{name} must be positive or None (no limit), got 0")
        if int(self.latency) != self.latency:
            raise ValueError(f"Regime.latency must be a whole number of control periods, got {self.latency!r}")
        if not self.frame_loss < 1:
            raise ValueError(f"Regime.frame_loss must be below 1, got {self.frame_loss!r}")
        if self.calibration not in ("exact", "lab"):
            raise ValueError(f"Regime.calibration must be 'exact' or 'lab', got {self.calibration!r}")
        object.__setattr__(self, "latency", int(self.latency))

    # ------------------------------------------------------------------ profiles
    @classmethod
    def paper(cls, **overrides) -> Regime:
        """The paper's quasi-static robot: each command is reached within the period, the
        measurement is instantaneous, 0.33 mm tip noise. Tables II and III as shipped."""
        return replace(cls(), **overrides)

    @classmethod
    def lab(cls, **overrides) -> Regime:
        """A lab rig at 10 Hz: lagging, speed-limited servos, tendon backlash, a one-period-old
        camera frame, 2 % lost frames and a calibrated (not exact) camera. The values and
        where they come from are in the field docs."""
        base = cls(
            name="lab",
            dt=0.1,
            servo_tau=0.15,
            tendon_speed=0.010,
            extension_speed=0.020,
            backlash=0.0002,
            latency=1,
            tip_noise=0.00033,
            frame_loss=0.02,
            calibration="lab",
            calib_rotation=LAB_CALIB_ROTATION,
            calib_offset=LAB_CALIB_OFFSET,
        )
        return replace(base, **overrides)

    def only(self, *effects: str) -> Regime:
        """This regime's control period and noise with only the named :data:`EFFECTS` on
        (``only()``: none of them), for the ablation of the lab regime."""
        unknown = [e for e in effects if e not in EFFECTS]
        if unknown:
            raise ValueError(f"unknown effect(s) {unknown}; known: {list(EFFECTS)}")
        on = set(effects)
        out = replace(self, name="+".join(effects) if effects else "none")
        if "lag" not in on:
            out = replace(out, servo_tau=0.0, tendon_speed=None, extension_speed=None)
        if "latency" not in on:
            out = replace(out, latency=0)
        if "backlash" not in on:
            out = replace(out, backlash=0.0)
        if "calibration" not in on:
            out = replace(out, calibration="exact", calib_rotation=0.0, calib_offset=0.0)
        if "frame_loss" not in on:
            out = replace(out, frame_loss=0.0)
        return out

    def without(self, *effects: str) -> Regime:
        """This regime with the named :data:`EFFECTS` switched off and the others as they are
        (the complement of :meth:`only`), and with ``"noise"`` also the tip noise: the
        leave-one-out ablation, what each effect costs on top of all the others."""
        known = (*EFFECTS, "noise")
        unknown = [e for e in effects if e not in known]
        if unknown or not effects:
            raise ValueError(f"without() needs effect(s) from {list(known)}, got {list(effects)}")
        out = self.only(*(e for e in EFFECTS if e not in effects))
        if "noise" in effects:
            out = replace(out, tip_noise=0.0)
        return replace(out, name=f"{self.name} without {' + '.join(effects)}")

    def replace(self, **changes) -> Regime:
        """A copy with ``changes`` (validated)."""
        return replace(self, **changes)

    @property
    def quasi_static(self) -> bool:
        """True when commands are reached within the period and measured at once."""
        return (
            self.servo_tau == 0
            and self.tendon_speed is None
            and self.extension_speed is None
            and self.backlash == 0
            and self.latency == 0
        )

    def speed_limits(self, n_segments: int) -> list[float | None]:
        """Per action channel ``(3n,)``: the extension's then the two tendons' limits (m/s)."""
        return [self.extension_speed, self.tendon_speed, self.tendon_speed] * int(n_segments)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


LAB_CALIB_ROTATION = math.radians(0.35)
"""Rotation error (rad) of SimRobot's lab calibration: the mean over seeds 0, 1, 2 of
:func:`tdcr_lib.robots.sim.calibrate_twin` (0.30, 0.70 and 0.04 degrees: the rigid map from the
exact-camera to the calibrated-camera tips); notebook 05 measures it again and prints both."""
LAB_CALIB_OFFSET = 0.00011
"""Translation error (m) of SimRobot's lab calibration, at :data:`CALIB_CENTRE`: the same
three calibrations' mean (0.155, 0.104 and 0.069 mm)."""
CALIB_CENTRE = (0.0, 0.0, 0.12)
"""The point (m) the calibration error rotates about: the centre of the tracking workspace
(the trajectories' plane), where the jig poses lie."""
