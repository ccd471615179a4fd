"""The robot interface every experiment drives, and the simulated robot.

A :class:`Robot` is commanded with actions and observed through its sensors::

    obs = robot.reset()              # actions to zero (or given), first measurement
    robot.apply(actions)             # (B, 3n) metres, checked against the bounds
    obs = robot.measure()            # Observation: tip, backbone points if sensed, time

Robots are batch-first: a :class:`SimRobot` can be ``B`` independent copies stepped
together (the truth solves run in parallel); hardware is ``B = 1``. Every robot is a
context manager whose exit calls :meth:`Robot.stop` (hardware: motors stopped).

:class:`SimRobot` runs the tendon-mechanics truth model (:func:`tdcr_lib.truth_shape`)
with an optional tip payload the controller is not told about, and Gaussian measurement
noise on what it reports.
"""

from __future__ import annotations

import abc
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from .shape import Shape
from .spec import RobotSpec, check_actions
from .truth import truth_shape

__all__ = ["Observation", "Robot", "SimRobot", "RobotError", "as_robot_actions"]


class RobotError(RuntimeError):
    """The robot could not do what it was asked (a failed solve, a lost sensor...)."""


def as_robot_actions(actions, spec: RobotSpec, batch: int) -> torch.Tensor:
    """``actions`` as a float64 CPU tensor ``(batch, 3n)`` (a single ``(3n,)`` vector is
    taken as batch 1), checked against the bounds (:func:`~tdcr_lib.spec.check_actions`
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
    """The actions currently applied ``(B, 3n)`` (m): known to the robot, not measured."""
    time: float
    """Seconds since :meth:`Robot.reset`."""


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

    def __enter__(self) -> "Robot":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class SimRobot(Robot):
    """The truth model as a robot.

    ``payload`` (kg) hangs on the tip, unknown to any controller. ``noise`` (m) is the
    standard deviation of Gaussian noise on each reported tip coordinate and backbone
    point (``points_noise`` separately, default the same). ``batch`` independent copies
    are stepped together; ``seed`` makes the noise reproducible; ``dt`` is the control
    period (s). ``sense_points=False`` reports the tip only, like a camera on a marker.
    """

    def __init__(self, spec: RobotSpec, payload: float = 0.0, noise: float = 0.0, *, batch: int = 1,
                 seed: int = 0, dt: float = 0.5, sense_points: bool = True,
                 points_noise: float | None = None, points_per_segment: int = 11) -> None:
        if not isinstance(spec, RobotSpec):
            raise TypeError(f"spec must be a RobotSpec, got {type(spec).__name__}")
        if not (np.isfinite(payload) and payload >= 0):
            raise ValueError(f"payload must be a non-negative mass in kg, got {payload}")
        for name, value in (("noise", noise), ("points_noise", points_noise)):
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative standard deviation in m, got {value}")
        if int(batch) < 1:
            raise ValueError(f"batch must be at least 1, got {batch}")
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.spec, self.payload, self.noise = spec, float(payload), float(noise)
        self.points_noise = self.noise if points_noise is None else float(points_noise)
        self.batch, self.dt, self.sense_points = int(batch), float(dt), bool(sense_points)
        self.points_per_segment = int(points_per_segment)
        self._seed = int(seed)
        self._rng = torch.Generator().manual_seed(self._seed)
        self._shape: Shape | None = None
        self._actions = torch.zeros(self.batch, spec.n_actions, dtype=torch.float64)
        self._steps = 0

    # ------------------------------------------------------------------ state
    @property
    def shape(self) -> Shape:
        """The true (noise-free) current shape."""
        if self._shape is None:
            raise RobotError("the robot has not been reset")
        return self._shape

    @property
    def actions(self) -> torch.Tensor:
        return self._actions.clone()

    def _as_actions(self, actions) -> torch.Tensor:
        return as_robot_actions(actions, self.spec, self.batch)

    def _solve(self, actions: torch.Tensor) -> Shape:
        with warnings.catch_warnings():  # an unconverged solve raises below, naming the sample
            warnings.simplefilter("ignore")
            shape = truth_shape(actions, self.spec, payload=self.payload,
                                points_per_segment=self.points_per_segment)
        if not bool(shape.converged.all()):
            bad = int(torch.nonzero(~shape.converged)[0, 0])
            raise RobotError(f"the truth model did not converge for robot {bad} at actions "
                             f"{actions[bad].tolist()}; the robot keeps its previous state")
        return shape

    # ------------------------------------------------------------------ interface
    def reset(self, actions: torch.Tensor | None = None) -> Observation:
        a = self._as_actions(torch.zeros(self.batch, self.spec.n_actions) if actions is None else actions)
        self._rng = torch.Generator().manual_seed(self._seed)
        self._shape, self._actions, self._steps = self._solve(a), a, 0
        return self.measure()

    def apply(self, actions: torch.Tensor) -> None:
        if self._shape is None:
            raise RobotError("reset() the robot before applying actions")
        a = self._as_actions(actions)
        self._shape, self._actions = self._solve(a), a
        self._steps += 1

    def measure(self) -> Observation:
        shape = self.shape
        tip = shape.tip + self.noise * torch.randn(shape.tip.shape, generator=self._rng, dtype=torch.float64)
        points = None
        if self.sense_points:
            points = shape.points + self.points_noise * torch.randn(shape.points.shape, generator=self._rng,
                                                                    dtype=torch.float64)
        return Observation(tip=tip, points=points, actions=self._actions.clone(), time=self._steps * self.dt)
