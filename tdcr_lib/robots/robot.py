"""The robot interface every experiment drives, and the simulated robot.

A :class:`Robot` is commanded with actions and observed through its sensors::

    obs = robot.reset()              # actions to zero (or given), first measurement
    robot.apply(actions)             # (B, 3n) metres, checked against the bounds
    obs = robot.measure()            # Observation: tip, backbone points if sensed, time

Robots are batch-first: a :class:`SimRobot` can be ``B`` independent copies stepped
together (the truth solves run in parallel); hardware is ``B = 1``. Every robot is a
context manager whose exit calls :meth:`Robot.close`: stop (hardware: motors stopped),
then release (hardware: port and camera closed). A run (:func:`~tdcr_lib.control.tracking.track`)
only stops it, so one connection serves many runs.

:class:`SimRobot` runs the tendon-mechanics truth model (:func:`tdcr_lib.truth_shape`)
with an optional tip payload the controller is not told about, and Gaussian measurement
noise on what it reports.
"""

from __future__ import annotations

import abc
import dataclasses
import logging
import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from ..rods.shape import Shape
from ..rods.spec import RobotSpec, check_actions
from ..rods.truth import truth_shape
from .obstacles import check_obstacles
from .regime import CALIB_CENTRE, Regime

__all__ = ["Observation", "Robot", "SimRobot", "RobotError", "as_robot_actions", "tendon_play"]


def tendon_play(rod: torch.Tensor, q: torch.Tensor, band, tendon: torch.Tensor) -> torch.Tensor:
    """The tendon backlash of :mod:`~tdcr_lib.robots.regime` (2), a play operator of dead band
    ``band`` (m; a float or a tensor that broadcasts, e.g. ``(B, 1)``): where the rod at ``rod``
    is after the encoders move to ``q``, on the channels of ``tendon`` (the others follow ``q``).
    The simulator, the lab policy's training plant and the classical backlash inverse share it."""
    half = band / 2
    return torch.where(tendon, torch.minimum(torch.maximum(rod, q - half), q + half), q)


log = logging.getLogger("tdcr_lib.robots.robot")


class RobotError(RuntimeError):
    """The robot could not do what it was asked (a failed solve, a lost sensor...)."""


def as_robot_actions(actions, spec: RobotSpec, batch: int) -> torch.Tensor:
    """``actions`` as a float64 CPU tensor ``(batch, 3n)`` (a single ``(3n,)`` vector is
    taken as batch 1), checked against the bounds (:func:`~tdcr_lib.rods.spec.check_actions`
    names the bad value)."""
    a = torch.as_tensor(actions, dtype=torch.float64).detach().cpu()
    if a.ndim == 1:
        a = a.unsqueeze(0)
    if a.shape != (batch, spec.n_actions):
        raise ValueError(f"actions must have shape ({batch}, {spec.n_actions}) for this robot, got {tuple(a.shape)}")
    check_actions(a, spec)
    return a


@dataclass
class Observation:
    """What a robot's sensors report at one instant (batch-first, SI units)."""

    tip: torch.Tensor | None
    """Measured tip position ``(B, 3)`` (m); ``None`` when the sensor lost it."""
    points: torch.Tensor | None
    """Measured backbone points ``(B, N, 3)`` (m) where the sensor gives them, else ``None``."""
    actions: torch.Tensor
    """The actions the encoders read ``(B, 3n)`` (m): where the actuators are, which on a
    lagging rig is not the last command."""
    time: float
    """Seconds since :meth:`Robot.reset`."""
    obstacles: tuple = ()
    """The static obstacles of the robot's world (:mod:`tdcr_lib.robots.obstacles`), as the lab
    measured them once (as it measures its camera); empty for a free workspace."""
    tip_std: torch.Tensor | None = None
    """The sensor's own estimate of each tip's noise ``(B,)`` (m, std per coordinate), where it
    reports one (the marker tracker: it grows where a marker is seen nearly face-on, see
    :class:`~tdcr_lib.robots.hardware.aruco.ViewNoise`); ``None``: not reported, or no tip."""


class Robot(abc.ABC):
    """The interface of the simulated robot, the digital twin and the hardware."""

    spec: RobotSpec
    dt: float
    """Seconds per control step."""

    @abc.abstractmethod
    def reset(self, actions: torch.Tensor | None = None) -> Observation:
        """Go to ``actions`` ``(B, 3n)`` (default zero: straight) and measure."""

    @abc.abstractmethod
    def apply(self, actions: torch.Tensor) -> None:
        """Command ``actions`` ``(B, 3n)`` (m) and advance one control step."""

    @abc.abstractmethod
    def measure(self) -> Observation:
        """The current measurement."""

    def stop(self) -> None:
        """Stop all motion (hardware: motors stopped). Simulated robots do nothing."""

    def release(self) -> None:
        """Free what the robot holds (hardware: the serial port and the camera; the twin:
        its scene). Simulated robots hold nothing."""

    def close(self) -> None:
        """Stop, then release (also when the stop fails)."""
        try:
            self.stop()
        finally:
            self.release()

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # an error (or Ctrl-C) is on its way out: stop and release, and do not mask it
            self.close()
        except Exception as close_exc:
            log.error("closing the robot after %s failed: %s", exc_type.__name__, close_exc)


class SimRobot(Robot):
    """The truth model as a robot, in a :class:`~tdcr_lib.robots.regime.Regime`.

    ``payload`` (kg) hangs on the tip, unknown to any controller. ``regime`` (default
    :meth:`Regime.paper`) sets the control period, the servos (lag, speed limits), the
    tendon backlash, the measurement latency, the tip noise, lost frames and the
    calibration error; ``noise`` (m), when given, replaces the regime's tip noise (the
    std of Gaussian noise on each reported tip coordinate; ``points_noise`` on each
    backbone point, default the same). ``batch`` independent copies are stepped together;
    ``seed`` makes every random effect reproducible (noise, lost frames and the calibration
    error each from its own stream); ``sense_points=False`` reports the tip only, like a
    camera on a marker. A lost frame loses the tip of every copy in the batch (one camera
    clock); run ``batch=1`` for independent losses.

    :attr:`Observation.actions` is what the encoders read (the servos' positions), not the
    last command; :attr:`command` is the last command.

    ``obstacles`` (:class:`~tdcr_lib.robots.obstacles.Sphere`, :class:`~tdcr_lib.robots.obstacles.Cylinder`)
    are reported in every :class:`Observation`; the truth model does not collide with them
    (the body passes through), so :func:`~tdcr_lib.control.tracking.track` counts every step a real
    robot would have hit one.

    **Bending limit.** Near the corners of the action box (a short segment with both tendon
    pairs pulled far) the commanded curvature times the tendon offset reaches 1: the inner
    tendon would need a negative length, and the truth model has no static shape there. A
    real segment stops bending (its disks close up) and its motors stall against the tension.
    So when :meth:`apply` moves a copy into that region, the copy's servos stop at the last
    point of their step that has a shape (bisection along the step, to 1/1024 of it): the
    encoders and the rod stay there and the command stays what was asked.
    :attr:`limit_steps` counts, per copy, the periods it spent stopped this way since
    :meth:`reset` (a start there is refused: :class:`RobotError`).
    """

    def __init__(
        self,
        spec: RobotSpec,
        payload: float = 0.0,
        noise: float | None = None,
        *,
        regime: Regime | None = None,
        batch: int = 1,
        seed: int = 0,
        dt: float | None = None,
        sense_points: bool = True,
        points_noise: float | None = None,
        points_per_segment: int = 11,
        obstacles=(),
    ) -> None:
        if not isinstance(spec, RobotSpec):
            raise TypeError(f"spec must be a RobotSpec, got {type(spec).__name__}")
        regime = Regime.paper() if regime is None else regime
        if not isinstance(regime, Regime):
            raise TypeError(f"regime must be a Regime, got {type(regime).__name__}")
        if not (np.isfinite(payload) and payload >= 0):
            raise ValueError(f"payload must be a non-negative mass in kg, got {payload}")
        for name, value in (("noise", noise), ("points_noise", points_noise)):
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative standard deviation in m, got {value}")
        if int(batch) < 1:
            raise ValueError(f"batch must be at least 1, got {batch}")
        if dt is not None:
            if not dt > 0:
                raise ValueError(f"dt must be positive, got {dt}")
            regime = regime.replace(dt=float(dt))
        if noise is not None:
            regime = regime.replace(tip_noise=float(noise))
        self.spec, self.regime, self.payload = spec, regime, float(payload)
        self.obstacles = check_obstacles(obstacles)
        self.noise = regime.tip_noise
        self.points_noise = self.noise if points_noise is None else float(points_noise)
        self.batch, self.dt, self.sense_points = int(batch), regime.dt, bool(sense_points)
        self.points_per_segment = int(points_per_segment)
        self._seed = int(seed)
        self._rng = torch.Generator().manual_seed(self._seed)
        self._shape: Shape | None = None
        n = spec.n_actions
        self._q = torch.zeros(self.batch, n, dtype=torch.float64)  # encoders
        self._command = self._q.clone()
        self._rod = self._q.clone()  # what the rod sees (after backlash)
        self._history: list[Shape] = []
        self._steps = 0
        self.limit_steps = torch.zeros(self.batch, dtype=torch.long)
        """Per copy, the periods since :meth:`reset` that its servos stopped at the bending limit."""
        self._bounds = torch.as_tensor(spec.action_bounds, dtype=torch.float64)
        limits = regime.speed_limits(spec.n_segments)
        self._vmax = torch.tensor([np.inf if v is None else v for v in limits], dtype=torch.float64)
        self._tendon = spec.tendon_mask
        self._calib = self._calibration_error()
        self._calib_centre = torch.tensor(CALIB_CENTRE, dtype=torch.float64)

    # ------------------------------------------------------------------ state
    @property
    def shape(self) -> Shape:
        """The true (noise-free) current shape."""
        if self._shape is None:
            raise RobotError("the robot has not been reset")
        return self._shape

    @property
    def actions(self) -> torch.Tensor:
        """What the encoders read ``(B, 3n)`` (m)."""
        return self._q.clone()

    @property
    def rod_actions(self) -> torch.Tensor:
        """What the rod sees ``(B, 3n)`` (m): the encoders after the tendon backlash. A real
        robot has no sensor for it; shown here to explain the backlash."""
        return self._rod.clone()

    @property
    def command(self) -> torch.Tensor:
        """The last command ``(B, 3n)`` (m)."""
        return self._command.clone()

    @property
    def time(self) -> float:
        """Seconds since :meth:`reset`."""
        return self._steps * self.dt

    @property
    def sensed_shape(self) -> Shape:
        """The true shape the sensor sees now: ``regime.latency`` periods old."""
        if not self._history:
            raise RobotError("the robot has not been reset")
        return self._history[0]

    def _as_actions(self, actions) -> torch.Tensor:
        return as_robot_actions(actions, self.spec, self.batch)

    def _calibration_error(self):
        """Per copy, the rigid error ``(R (B,3,3), t (B,3))`` of the lab calibration, or ``None``."""
        r = self.regime
        if r.calibration != "lab" or (r.calib_rotation == 0 and r.calib_offset == 0):
            return None
        gen = torch.Generator().manual_seed(self._seed + 7_919)
        axis = torch.randn(self.batch, 3, generator=gen, dtype=torch.float64)
        axis = axis / axis.norm(dim=1, keepdim=True)
        offset = torch.randn(self.batch, 3, generator=gen, dtype=torch.float64)
        offset = r.calib_offset * offset / offset.norm(dim=1, keepdim=True)
        k = torch.zeros(self.batch, 3, 3, dtype=torch.float64)  # Rodrigues: R = exp(theta [axis]x)
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        k = k - k.transpose(1, 2)
        th = r.calib_rotation
        R = torch.eye(3, dtype=torch.float64) + math.sin(th) * k + (1 - math.cos(th)) * (k @ k)
        return R, offset

    def _truth(self, actions: torch.Tensor) -> Shape:
        with warnings.catch_warnings():  # an unconverged solve is flagged in Shape.converged
            warnings.simplefilter("ignore")
            return truth_shape(actions, self.spec, payload=self.payload, points_per_segment=self.points_per_segment)

    def _solve(self, actions: torch.Tensor, rows: torch.Tensor | None = None) -> Shape:
        """The truth shapes at ``actions``; ``rows``: the copies of the batch they are (default
        all), so that an error names the robot's index in the batch."""
        shape = self._truth(actions)
        if not bool(shape.converged.all()):
            bad = int(torch.nonzero(~shape.converged)[0, 0])
            robot = bad if rows is None else int(rows[bad])
            raise RobotError(
                f"the truth model did not converge for robot {robot} at actions "
                f"{actions[bad].tolist()}; the robot keeps its previous state"
            )
        return shape

    def _stop_at_limit(self, q: torch.Tensor, rod: torch.Tensor, shape: Shape):
        """Encoders, rod and shape after one period toward ``q`` (rod ``rod``, its shape
        ``shape``), with each copy whose rod has no static shape stopped at the bending limit
        (class doc): bisection on the fraction of the servos' step, the rod through the
        backlash at each trial, so the stopped encoders, rod and shape agree."""
        bad = ~shape.converged
        if not bool(bad.any()):
            return q, rod, shape
        q0, dq = self._q[bad], q[bad] - self._q[bad]
        play_state = self._rod[bad]
        lo = torch.zeros(int(bad.sum()), 1, dtype=torch.float64)  # fraction 0: where it was (has a shape)
        hi = torch.ones_like(lo)
        for _ in range(10):
            mid = (lo + hi) / 2
            trial = self._play(q0 + mid * dq, rod=play_state)
            ok = self._truth(trial).converged[:, None]
            lo, hi = torch.where(ok, mid, lo), torch.where(ok, hi, mid)
        q = q.clone()
        q[bad] = q0 + lo * dq
        rod = rod.clone()
        rod[bad] = self._play(q[bad], rod=play_state)
        self.limit_steps[bad] += 1
        if int(self.limit_steps.sum()) == int(bad.sum()):
            log.warning("a commanded segment bends past its limit; the servos stop there (SimRobot: bending limit)")
        # only the stopped copies are solved again: the truth model solves each copy on its own
        # (the same rows come out whether it is given the whole batch or a part)
        stopped = self._solve(rod[bad], rows=torch.nonzero(bad)[:, 0])
        merged = {}
        for f in dataclasses.fields(shape):  # every tensor of the Shape, as Shape.__getitem__ selects them
            value = getattr(shape, f.name)
            if isinstance(value, torch.Tensor):
                value = value.clone()
                value[bad] = getattr(stopped, f.name).to(value.dtype)
                merged[f.name] = value
        return q, rod, dataclasses.replace(shape, **merged)

    def _servo(self, command: torch.Tensor) -> torch.Tensor:
        """The encoders after one period toward ``command`` (module doc of :mod:`~tdcr_lib.robots.regime`, 1)."""
        r = self.regime
        if r.servo_tau == 0 and r.tendon_speed is None and r.extension_speed is None:
            return command.clone()
        alpha = 1.0 if r.servo_tau == 0 else 1.0 - math.exp(-r.dt / r.servo_tau)
        step = alpha * (command - self._q)
        lim = self._vmax * r.dt
        return self._q + torch.maximum(torch.minimum(step, lim), -lim)

    def _play(self, q: torch.Tensor, rod: torch.Tensor | None = None) -> torch.Tensor:
        """The tendon displacement after the backlash (play operator, 2), within the bounds,
        from the rod's position ``rod`` (default the current one)."""
        b = self.regime.backlash
        if b == 0:
            return q.clone()
        out = tendon_play(self._rod if rod is None else rod, q, b, self._tendon)
        return torch.maximum(torch.minimum(out, self._bounds), -self._bounds)

    # ------------------------------------------------------------------ interface
    def reset(self, actions: torch.Tensor | None = None) -> Observation:
        """Put the robot at ``actions`` (default straight) at rest, tendons taut, and measure."""
        a = self._as_actions(torch.zeros(self.batch, self.spec.n_actions) if actions is None else actions)
        self._rng = torch.Generator().manual_seed(self._seed)
        self._loss_rng = np.random.default_rng([self._seed, 104_729])
        self._shape, self._q, self._command, self._rod, self._steps = self._solve(a), a, a.clone(), a.clone(), 0
        self.limit_steps = torch.zeros(self.batch, dtype=torch.long)
        self._history = [self._shape] * (self.regime.latency + 1)
        return self.measure()

    def apply(self, actions: torch.Tensor) -> None:
        """Command ``actions`` and advance one control period."""
        if self._shape is None:
            raise RobotError("reset() the robot before applying actions")
        c = self._as_actions(actions)
        q = self._servo(c)
        rod = self._play(q)
        q, rod, shape = self._stop_at_limit(q, rod, self._truth(rod))
        self._shape, self._q, self._rod, self._command = shape, q, rod, c
        self._history = self._history[1:] + [shape]
        self._steps += 1

    def measure(self) -> Observation:
        seen = self.sensed_shape
        tip = seen.tip + self.noise * torch.randn(seen.tip.shape, generator=self._rng, dtype=torch.float64)
        points = None
        if self.sense_points:
            points = seen.points + self.points_noise * torch.randn(
                seen.points.shape, generator=self._rng, dtype=torch.float64
            )
        if self._calib is not None:  # p -> R (p - c) + c + t
            (R, t), c = self._calib, self._calib_centre
            tip = (R @ (tip - c).unsqueeze(-1)).squeeze(-1) + c + t
            if points is not None:
                points = (points - c) @ R.transpose(1, 2) + c + t.unsqueeze(1)
        if self.regime.frame_loss > 0 and self._loss_rng.random() < self.regime.frame_loss:
            tip = points = None
        return Observation(tip=tip, points=points, actions=self._q.clone(), time=self.time, obstacles=self.obstacles)
