"""Weighting each tracked tip by the tracker's own noise estimate.

A camera frame tells where the tip was ``latency`` periods ago. A shape model at the encoder
reading of that moment says where it should have been; their difference is the *offset*
``b = tip_measured - tip_model``, which changes slowly (a payload's sag, the tendons' play, the
calibration's error, the model's own error) while the frame's noise changes from frame to
frame. :class:`TipFilter` keeps a running offset and moves it towards each frame's offset by the
inverse-variance weight

    b <- b + w (b_frame - b),    w = min(1, (sigma / tip_std)^2),

where ``tip_std`` is the sensor's estimate of that frame's noise
(:attr:`~tdcr_lib.robots.robot.Observation.tip_std`, from
:class:`~tdcr_lib.robots.hardware.aruco.ViewNoise`) and ``sigma`` the noise every frame has anyway
(the lab's nominal 0.33 mm). It reports ``tip_model + b``: a frame as noisy as ``sigma`` passes
unchanged (the observation itself, bit for bit), and a frame seen nearly face-on, twice as noisy,
moves the offset by a quarter of what it shows. So a controller designed for (or trained on)
``sigma``-noise frames sees that noise, and not the tracker's near-face-on outliers. It is a
measurement layer, in front of every controller alike: wrap the robot before the safety layer,
``SafetyLayer(TipFilter(robot, model, latency=...))``.

Any model ``model(actions (B, 3n)) -> Shape`` serves (the Shape-NODE, or the Cosserat prior);
the filter needs only its tip, and only its changes over a few periods matter, since the offset
absorbs its constant error. A :class:`~tdcr_lib.learning.shape_node.ShapeNODE` (``lie_euler``
solver) is run through its compiled inference engine (float64, about 0.7 ms a call at batch 1
against 5 ms for the module's float32 forward; the two tips agree to ~1e-8 m), since the filter
runs once a control period, in front of a controller that runs the model again.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import replace

import torch

from .robot import Observation, Robot

__all__ = ["TipFilter"]


class TipFilter(Robot):
    """``TipFilter(robot, model, latency=1, sigma=0.00033)``: the robot, its tips weighted by
    their ``tip_std`` against the model's tip (module doc). ``latency`` (periods) pairs each
    frame with the encoder reading of the moment it shows (the lab identifies it, as the
    compensated Jacobian is told it). Everything else passes through; after :meth:`reset` the
    first frame sets the offset."""

    def __init__(self, robot: Robot, model: Callable, *, latency: int = 1, sigma: float = 0.00033) -> None:
        if not isinstance(robot, Robot):
            raise TypeError(f"TipFilter wraps a Robot, got {type(robot).__name__}")
        if not callable(model):
            raise TypeError(f"model must map actions to a Shape, got {type(model).__name__}")
        if int(latency) < 0:
            raise ValueError(f"latency must be >= 0 periods, got {latency}")
        if not sigma > 0:
            raise ValueError(f"sigma must be positive (m), got {sigma}")
        self.robot, self.model, self.latency, self.sigma = robot, model, int(latency), float(sigma)
        self._tip_of = self._compiled(model)
        self.spec, self.dt = robot.spec, robot.dt
        self._tips: deque[torch.Tensor] = deque(maxlen=self.latency + 1)
        self._offset: torch.Tensor | None = None
        self.weights: list[float] = []
        """The weight ``w`` of every frame since :meth:`reset` (the smallest over the batch)."""

    def __getattr__(self, name: str):
        # the wrapped robot's other attributes (``shape``, ``regime``, ``last_frame``, ...)
        if name == "robot":
            raise AttributeError(name)
        return getattr(self.robot, name)

    @staticmethod
    def _compiled(model: Callable) -> Callable | None:
        """The model's compiled inference engine where it has one (a lie_euler Shape-NODE).

        Duck-typed: the robots layer does not import the learning layer above it.
        """
        solver = getattr(getattr(model, "config", None), "solver", None)
        if isinstance(model, torch.nn.Module) and solver == "lie_euler" and hasattr(model, "inference_engine"):
            return model.inference_engine()
        return None

    def _model_tip(self, actions: torch.Tensor) -> torch.Tensor:
        if self._tip_of is not None:
            return self._tip_of(actions).tip
        with torch.no_grad():
            p = next(iter(self.model.parameters()), None) if isinstance(self.model, torch.nn.Module) else None
            q = actions.to(p.dtype if p is not None else torch.float64)
            return self.model(q).tip.detach().to(torch.float64).cpu()

    def _filter(self, obs: Observation) -> Observation:
        self._tips.append(self._model_tip(obs.actions))
        if obs.tip is None:
            return obs
        then = self._tips[0]  # the model's tip at the moment the frame shows
        frame = obs.tip.to(torch.float64) - then
        if obs.tip_std is None:
            w = torch.ones(frame.shape[0], dtype=torch.float64)
        else:
            std = obs.tip_std.to(torch.float64).reshape(-1)
            if not bool(torch.isfinite(std).all()) or bool((std <= 0).any()):
                raise ValueError(f"tip_std must be positive and finite (m), got {std.tolist()}")
            w = torch.clamp((self.sigma / std) ** 2, max=1.0)
        self.weights.append(float(w.min()))
        if self._offset is None or bool((w >= 1).all()):
            self._offset = frame
            return obs  # a frame as clean as sigma: the observation as it came
        self._offset = self._offset + w.unsqueeze(-1) * (frame - self._offset)
        return replace(obs, tip=then + self._offset, tip_std=torch.full_like(w, self.sigma))

    def reset(self, actions: torch.Tensor | None = None) -> Observation:
        self._tips.clear()
        self._offset, self.weights = None, []
        return self._filter(self.robot.reset(actions))

    def apply(self, actions: torch.Tensor) -> None:
        self.robot.apply(actions)

    def measure(self) -> Observation:
        return self._filter(self.robot.measure())

    def stop(self) -> None:
        self.robot.stop()

    def release(self) -> None:
        self.robot.release()

    def close(self) -> None:
        self.robot.close()
