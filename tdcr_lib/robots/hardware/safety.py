"""The safety layer every robot (hardware, twin, simulation) is driven through.

:class:`SafetyLayer` wraps a :class:`~tdcr_lib.robots.robot.Robot` and is one itself:

* **NaN/shape guard**: actions of the wrong shape or with non-finite values are refused
  with an error naming them; the robot is stopped first.
* **Bounds**: actions outside the robot's bounds are clamped, and every clamp is
  reported (a :class:`SafetyEvent` in :attr:`SafetyLayer.events` and a log warning).
* **Rate limit**: no action moves more than ``max_step`` (a fraction of its bound) per
  control step; limited steps are reported the same way.
* **Lost marker**: while the measurement has no tip (marker not seen) or an implausible
  one (farther from the base than the robot can reach), commands still pass (clamped and
  rate-limited) for the first ``blind_s`` seconds of the loss, so a controller that
  dead-reckons the tip on its encoders (its ``skip``, :mod:`~tdcr_lib.control.tracking`)
  rides out a dropped frame; after that the layer *holds* the last applied actions
  whatever is commanded, and after ``lost_timeout`` seconds of loss it stops the robot and
  raises :class:`MarkerLostError`. ``blind_s = 0`` holds from the first lost frame; the
  default :data:`BLIND_S` (0.3 s) rides out up to three lost frames at 10 Hz.
* **What went out**: :attr:`SafetyLayer.last_applied` is the actions last sent, so that a
  controller that models its servos (the lab Control-NODE) is told a command the layer
  changed (:func:`~tdcr_lib.control.tracking.track` does that).
* **Stop on exit**: as a context manager it stops the robot on any exit, including an
  exception or Ctrl-C (``KeyboardInterrupt``), and then releases it (on hardware the
  serial port and the camera are closed).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import torch

from ..robot import Observation, Robot, RobotError

__all__ = ["SafetyLayer", "SafetyError", "MarkerLostError", "SafetyEvent", "BLIND_S"]

BLIND_S = 0.3
"""s, how long into a loss of the marker commands still pass (three frames at the lab's 10 Hz).
On the twin in the lab regime (the twin selection seeds, 5 runs per trajectory at the 10 s
period), holding from the first lost frame instead left 3.1-3.6 mm spikes right after one or two
lost frames that the lab Control-NODE and the compensated Jacobian dead-reckon through on the
simulated robot (which has no safety layer). A controller without a ``skip`` gets the last command
held by :func:`~tdcr_lib.control.tracking.track` either way."""

log = logging.getLogger("tdcr_lib.robots.hardware.safety")


class SafetyError(RobotError):
    """A command the safety layer refused; the robot has been stopped."""


class MarkerLostError(SafetyError):
    """The tip was not measured for longer than the timeout; the robot has been stopped."""


@dataclass(frozen=True)
class SafetyEvent:
    time: float
    kind: str
    """``"clamp"``, ``"rate_limit"``, ``"hold"``, ``"marker_lost"``, ``"marker_found"``,
    ``"implausible_tip"`` or ``"stop"``."""
    detail: str


class SafetyLayer(Robot):
    """``SafetyLayer(robot, max_step=0.2, lost_timeout=1.0, blind_s=None)``; see the module doc.
    ``blind_s`` None: :data:`BLIND_S`, or ``lost_timeout`` where that is shorter."""

    def __init__(
        self,
        robot: Robot,
        *,
        max_step: float = 0.2,
        lost_timeout: float = 1.0,
        blind_s: float | None = None,
        reach_margin: float = 1.1,
    ) -> None:
        if not isinstance(robot, Robot):
            raise TypeError(f"SafetyLayer wraps a Robot, got {type(robot).__name__}")
        if not (0 < max_step <= 2):
            raise ValueError(f"max_step must be a fraction of the bounds in (0, 2], got {max_step}")
        if not lost_timeout >= 0:
            raise ValueError(f"lost_timeout must be >= 0 s, got {lost_timeout}")
        if blind_s is None:
            blind_s = min(BLIND_S, lost_timeout)
        if not (0 <= blind_s <= lost_timeout):
            raise ValueError(f"blind_s must be in [0, lost_timeout = {lost_timeout}] s, got {blind_s}")
        self.blind_s = float(blind_s)
        self.robot, self.spec, self.dt = robot, robot.spec, robot.dt
        self.max_step, self.lost_timeout = float(max_step), float(lost_timeout)
        self.reach = reach_margin * robot.spec.n_segments * (robot.spec.l0 + robot.spec.extension_bound)
        self.bounds = torch.as_tensor(robot.spec.action_bounds, dtype=torch.float64)
        self.events: list[SafetyEvent] = []
        self._last: torch.Tensor | None = None
        self._lost_since: float | None = None
        self._time = 0.0

    @property
    def shape(self):
        """The wrapped robot's true shape where it has one (simulation, twin), else ``None``."""
        return getattr(self.robot, "shape", None)

    @property
    def obstacles(self) -> tuple:
        """The wrapped robot's obstacles (so that ``track()`` scores the clearance through the layer)."""
        return tuple(getattr(self.robot, "obstacles", ()) or ())

    @property
    def marker_lost(self) -> bool:
        return self._lost_since is not None

    @property
    def last_applied(self) -> torch.Tensor | None:
        """The actions last sent to the robot ``(B, 3n)`` (after the clamp, the rate limit or the
        hold), ``None`` before :meth:`reset`: :func:`~tdcr_lib.control.tracking.track` tells the
        policy (its ``command_sent``) where they differ from its command."""
        return None if self._last is None else self._last.clone()

    def _event(self, kind: str, detail: str) -> None:
        self.events.append(SafetyEvent(self._time, kind, detail))
        (log.info if kind in ("marker_found", "stop") else log.warning)("%s at t=%.2f s: %s", kind, self._time, detail)

    def _refuse(self, message: str) -> None:
        self.stop()
        raise SafetyError(message + "; robot stopped")

    def _checked(self, actions) -> torch.Tensor:
        a = torch.as_tensor(actions, dtype=torch.float64).detach().cpu()
        if a.ndim == 1:
            a = a.unsqueeze(0)
        n = self.spec.n_actions
        if a.ndim != 2 or a.shape[1] != n or (self._last is not None and a.shape[0] != self._last.shape[0]):
            rows = "B" if self._last is None else self._last.shape[0]
            self._refuse(f"actions must have shape ({rows}, {n}), got {tuple(a.shape)}")
        bad = ~torch.isfinite(a)
        if bad.any():
            r, c = (int(v) for v in torch.nonzero(bad)[0])
            self._refuse(f"non-finite action {a[r, c].item()} (robot {r}, action {c})")
        over = a.abs() > self.bounds
        if over.any():
            r, c = (int(v) for v in torch.nonzero(over)[0])
            self._event(
                "clamp",
                f"{int(over.sum())} action(s) outside the bounds, e.g. action {c} = "
                f"{a[r, c].item():.6g} m clamped to +-{self.bounds[c].item():.6g} m",
            )
            a = torch.maximum(torch.minimum(a, self.bounds), -self.bounds)
        return a

    # ------------------------------------------------------------------ Robot
    def reset(self, actions: torch.Tensor | None = None) -> Observation:
        a = None if actions is None else self._checked(actions)
        self._lost_since, self.events = None, []
        obs = self.robot.reset(a)
        self._last = obs.actions.to(torch.float64).clone()
        return self._watch(obs)

    def apply(self, actions: torch.Tensor) -> None:
        if self._last is None:
            raise RobotError("reset() the robot before applying actions")
        a = self._checked(actions)
        lost_for = None if self._lost_since is None else self._time - self._lost_since
        if lost_for is not None and lost_for >= self.blind_s - 1e-9:  # 1e-9: frame times are sums of dt
            self._event("hold", f"marker lost for {lost_for:.2f} s: holding the last actions, not the command")
            a = self._last
        step = self.max_step * self.bounds
        delta = a - self._last
        if (delta.abs() > step + 1e-15).any():
            c = int(torch.nonzero(delta.abs() > step + 1e-15)[0, 1])
            self._event(
                "rate_limit",
                f"action {c} asked to move {delta[:, c].abs().max().item():.6g} m in one "
                f"step, limited to {step[c].item():.6g} m",
            )
            a = self._last + torch.maximum(torch.minimum(delta, step), -step)
        self.robot.apply(a)
        self._last = a.clone()

    def _watch(self, obs: Observation) -> Observation:
        self._time = obs.time
        tip = obs.tip
        if tip is not None:
            if not bool(torch.isfinite(tip).all()):
                self._event("implausible_tip", f"non-finite tip {tip.tolist()}")
                tip = None
            elif bool((tip.norm(dim=-1) > self.reach).any()):
                self._event("implausible_tip", f"tip {tip.tolist()} is beyond the robot's reach {self.reach:.3f} m")
                tip = None
        if tip is None:
            if self._lost_since is None:
                self._lost_since = obs.time
                self._event("marker_lost", "no tip measurement")
            elif obs.time - self._lost_since > self.lost_timeout:
                self.stop()
                raise MarkerLostError(
                    f"tip not measured for {obs.time - self._lost_since:.2f} s (timeout "
                    f"{self.lost_timeout:.2f} s); robot stopped"
                )
        elif self._lost_since is not None:
            self._event("marker_found", f"tip measured again after {obs.time - self._lost_since:.2f} s")
            self._lost_since = None
        return replace(obs, tip=tip, tip_std=obs.tip_std if tip is not None else None)

    def measure(self) -> Observation:
        return self._watch(self.robot.measure())

    def stop(self) -> None:
        self._event("stop", "robot stopped")
        self.robot.stop()

    def release(self) -> None:
        """Release the wrapped robot (hardware: the port and the camera are closed)."""
        self.robot.release()

    def close(self) -> None:
        """Stop and release the wrapped robot (its own :meth:`~tdcr_lib.robots.robot.Robot.close`)."""
        self._event("stop", "robot stopped and released")
        self.robot.close()

    def summary(self) -> dict[str, int]:
        """Event counts by kind."""
        out: dict[str, int] = {}
        for e in self.events:
            out[e.kind] = out.get(e.kind, 0) + 1
        return out
