"""Classical controllers (policies for :func:`tdcr_lib.control.tracking.track`), the baselines every
tracking table puts beside the learned policy.

:class:`JacobianPolicy` is resolved-rate control on the tip Jacobian ``J = d tip / d a`` of a
differentiable shape model (the prior, or a trained Shape-NODE), with damped least squares
``J+ = J^T (J J^T + lambda^2 I)^-1``. At step ``k`` the policy gets the encoders ``q``, the
measured tip ``x`` and the reference ``g_k`` (the next target; ``g_(k-1)`` the previous one):

* plain feedback (default)::

      c = q + K J+ (g_k - x)

* ``feedforward=True``, the reference velocity fed forward::

      c = q + J+ ((g_k - g_(k-1)) + K (g_(k-1) - x))

* ``compensate=True`` (with feedforward): the tip is predicted over the measurement
  latency from the encoders' motion, ``x_now = x + J (q - q_then)``, and a nominal
  first-order servo lag ``tau`` (identified from a step response,
  :func:`identify_servo_lag`) is inverted, the step kept within the servos' speed limits::

      d = clip(J+ ((g_k - g_(k-1)) + K (g_(k-1) - x_now)), -v dt, v dt),   c = q + d / (1 - exp(-dt / tau))

* ``backlash=b`` (with ``compensate``): a backlash inverse for a dead band ``b`` (m) a lab has
  identified (:func:`identify_backlash`). The rod's position ``p`` is estimated from the
  encoders by the same play operator the rig has (``p = clip(p, q - b/2, q + b/2)`` on the
  tendon channels), the model is evaluated there (``x_now = x + J (p - p_then)``), the law's
  step ``d`` is read as the rod's motion, and on a tendon channel the encoder is commanded past
  the band on the side it moves to: ``q_target = p + d + sign(d) b/2``. The speed limit and the
  lag inverse then act on ``q_target - q``. This is the classical compensation of a known
  backlash (an inverse of the play operator); it cannot know which side of the band the rod
  starts on and takes it centred.

* ``offset_weight=w < 1`` (with ``compensate``): the frame is read through the model. Each
  frame ``x`` is paired with the model's tip at the rod estimate of the moment it shows,
  ``f(p_then)``; their difference, the offset (a payload's sag, the calibration's and the
  model's error), changes slowly while the camera's noise changes every frame, so a running
  offset moves toward each frame's by ``w``, ``o <- o + w ((x - f(p_then)) - o)`` (the first
  frame sets it), and the law acts on ``f(p_then) + o`` in place of ``x``. ``w = 1`` is the
  frame as measured. Pairing at the rod estimate, not the encoders, matters: the encoders'
  offset jumps by the band at every reversal. It costs one more model evaluation a step. With
  ``offset_gate=c`` the weight grows with the innovation ``r = (x - f(p_then)) - o`` against
  the camera's nominal noise ``offset_noise`` (sigma), ``w_k = clip((|r| / (c sigma))^2, w, 1)``:
  a change the noise cannot explain (a payload's sag moving with the pose) is taken at once,
  frame-to-frame noise only by about ``3 / c^2``.

* ``feedback=False``: the paper's open-loop baseline. It never reads the measurement: it
  integrates its own commands, ``c_k = c_(k-1) + J+ (g_k - f(c_(k-1)))``, with ``f`` the
  model's tip (which is ``J+ dx_ref`` once the model's tip is on the reference).

* ``avoid=True`` (with any feedback variant): whole-body obstacle avoidance by redundancy
  resolution, the standard approach for continuum robots. The model's backbone points
  ``p_i(q)`` at the encoders give a repulsive potential on their clearances ``c_i`` from the
  obstacles of :attr:`Observation.obstacles` (body radius included),
  ``U(q) = sum_i 0.5 max(0, d_0 - c_i)^2`` (m^2) with the influence distance ``d_0``, and its
  gradient is projected into the tip Jacobian's null space, so that it bends the body away
  without moving the tip (to first order)::

      c = q + step + (I - J+ J) (-k_o grad_q U)

  ``grad_q U`` by central differences over the same stencil as the Jacobian (or autograd).

Commands are kept ``margin`` (fraction) inside the bounds. The Jacobian comes from
autograd (a differentiable torch model, the prior) or from central differences
(``jacobian="central"``: any callable, e.g. the Shape-NODE's compiled engine, which is
float64 and 2-3x faster at these batch sizes), or from a network fitted to the model's Jacobian
(``jacobian_net``, :class:`~tdcr_lib.learning.jacobian_net.JacobianNet`: one small pass where
central differences run the model at ``2 * 3n + 1`` points; the feedback laws only).

On a step without a measured tip (a lost frame) :func:`~tdcr_lib.control.tracking.track` calls
:meth:`JacobianPolicy.skip`: the uncompensated and open-loop variants return ``None`` (the
loop holds the last command); the compensated one dead-reckons, the tip predicted from the
last frame and the encoders' motion since it was taken, ``x_now = x_last + J (q - q_last)``,
and acts on that.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch

from ..robots.robot import Observation, Robot, tendon_play
from ..rods.differences import central_difference, central_stencil
from ..rods.prior import prior_shape
from ..rods.spec import RobotSpec

__all__ = [
    "JacobianPolicy",
    "jacobian_model",
    "compensated_law",
    "identify_servo_lag",
    "ServoIdentification",
    "identify_backlash",
    "BacklashIdentification",
]


class JacobianPolicy:
    """Resolved-rate damped-least-squares tip control on ``model`` (default: the prior);
    see the module doc for the variants.

    ``model(actions (B, 3n)) -> Shape`` must be differentiable. ``gain`` is ``K``,
    ``damping`` (m) is ``lambda``. ``compensate=True`` needs ``dt`` (s), ``servo_tau`` (s, the
    nominal lag) and optionally ``speed_limits`` (m/s per channel, ``None`` entries for none)
    and ``latency`` (control periods) -- what a lab knows from its datasheet and one step
    response, never the simulator's hidden values; ``backlash`` (m, default none) the dead
    band a reversal test identified (:func:`identify_backlash`)."""

    horizon = 1

    def __init__(
        self,
        spec: RobotSpec,
        model: Callable | None = None,
        *,
        gain: float = 1.0,
        damping: float = 0.005,
        margin: float = 0.02,
        feedforward: bool = False,
        feedback: bool = True,
        compensate: bool = False,
        dt: float | None = None,
        servo_tau: float | None = None,
        speed_limits: Sequence[float | None] | None = None,
        latency: int = 1,
        backlash: float = 0.0,
        jacobian: str = "autograd",
        fd_step: float = 1e-6,
        jacobian_net: Callable | None = None,
        avoid: bool = False,
        avoid_gain: float = 0.004,
        avoid_distance: float = 0.015,
        offset_weight: float = 1.0,
        offset_gate: float | None = None,
        offset_noise: float = 0.00033,
    ) -> None:
        if not (math.isfinite(gain) and gain > 0):
            raise ValueError(f"gain must be positive, got {gain}")
        if jacobian not in ("autograd", "central"):
            raise ValueError(f"jacobian must be 'autograd' or 'central', got {jacobian!r}")
        if not fd_step > 0:
            raise ValueError(f"fd_step must be positive (m), got {fd_step}")
        if jacobian_net is not None and (not feedback or avoid):
            raise ValueError(
                "jacobian_net gives the Jacobian only: the open loop needs the model's tip and avoid its "
                "backbone, so neither runs on it"
            )
        if avoid:
            if not feedback:
                raise ValueError("avoid=True needs feedback (the open-loop baseline reads no observation)")
            if not (math.isfinite(avoid_gain) and avoid_gain > 0):
                raise ValueError(f"avoid_gain must be positive, got {avoid_gain}")
            if not (math.isfinite(avoid_distance) and avoid_distance > 0):
                raise ValueError(f"avoid_distance must be positive (m), got {avoid_distance}")
        if compensate:
            if not feedback:
                raise ValueError("compensate=True needs feedback (the open-loop baseline has nothing to compensate)")
            if dt is None or not dt > 0:
                raise ValueError(f"compensate=True needs the control period dt > 0 (s), got {dt}")
            if servo_tau is None or not (math.isfinite(servo_tau) and servo_tau >= 0):
                raise ValueError(f"compensate=True needs a nominal servo_tau >= 0 (s), got {servo_tau}")
            if int(latency) < 0:
                raise ValueError(f"latency must be >= 0 control periods, got {latency}")
        if not (math.isfinite(backlash) and backlash >= 0):
            raise ValueError(f"backlash must be a dead band >= 0 (m), got {backlash}")
        if not (math.isfinite(offset_weight) and 0 < offset_weight <= 1):
            raise ValueError(f"offset_weight must be in (0, 1] (1: each frame as measured), got {offset_weight!r}")
        if offset_weight < 1 and not compensate:
            raise ValueError(
                f"offset_weight={offset_weight} needs compensate=True (it filters the compensated law's frames)"
            )
        if offset_gate is not None:
            if not (math.isfinite(offset_gate) and offset_gate > 0):
                raise ValueError(f"offset_gate must be a positive multiple of the noise, got {offset_gate!r}")
            if offset_weight >= 1:
                raise ValueError("offset_gate needs offset_weight < 1 (the weight of an innovation the noise explains)")
        if not (math.isfinite(offset_noise) and offset_noise > 0):
            raise ValueError(f"offset_noise must be a positive distance (m), got {offset_noise!r}")
        if backlash > 0 and not compensate:
            raise ValueError(f"backlash={backlash} needs compensate=True (the inverse acts on the compensated law)")
        self.spec = spec
        self.model = model if model is not None else (lambda a: prior_shape(a, spec))
        self.gain, self.damping = float(gain), float(damping)
        self.feedforward, self.feedback, self.compensate = (
            bool(feedforward or compensate),
            bool(feedback),
            bool(compensate),
        )
        self.dt, self.servo_tau, self.latency = dt, servo_tau, int(latency)
        self.backlash = float(backlash)
        self.offset_weight = float(offset_weight)
        self.offset_gate = None if offset_gate is None else float(offset_gate)
        self.offset_noise = float(offset_noise)
        self.band_rows: torch.Tensor | None = None
        """``(B, 1)`` m, a dead band per row in place of ``backlash`` (the lab training plant's
        episodes, each with its own identified band); None: ``backlash`` for every row."""
        self._tendon = spec.tendon_mask
        self.jacobian, self.fd_step = jacobian, float(fd_step)
        self.jacobian_net = jacobian_net
        """``jacobian_net(a (B, 3n)) -> (B, 3, 3n)`` in place of the model's Jacobian (a
        :class:`~tdcr_lib.learning.jacobian_net.JacobianNet` fitted to the Shape-NODE's: one small
        network pass instead of the model at ``2 * 3n + 1`` points); None: the model's."""
        self.avoid, self.avoid_gain, self.avoid_distance = bool(avoid), float(avoid_gain), float(avoid_distance)
        self._obstacles, self._grad_u = None, None
        n = spec.n_actions
        if speed_limits is not None and len(speed_limits) != n:
            raise ValueError(f"speed_limits must have {n} entries (one per action), got {len(speed_limits)}")
        self.speed_limits = (
            None
            if speed_limits is None
            else torch.tensor([np.inf if v is None else float(v) for v in speed_limits], dtype=torch.float64)
        )
        self.bounds = torch.as_tensor(spec.action_bounds, dtype=torch.float64) * (1.0 - margin)
        params = next(iter(getattr(self.model, "parameters", lambda: iter(()))()), None)
        self._dtype = params.dtype if params is not None else torch.float64
        self.reset(None)

    def reset(self, obs: Observation | None) -> None:
        """Forget the previous target, the encoder history and (open loop) the command."""
        self._prev_goal: torch.Tensor | None = None
        self._q_hist: list[torch.Tensor] = []
        self._anchor: tuple[torch.Tensor, torch.Tensor] | None = None
        self._rod: torch.Tensor | None = None
        self._offset: torch.Tensor | None = None
        self._command = None if obs is None else obs.actions.to(torch.float64).clone()

    def _rod_estimate(self, q: torch.Tensor) -> torch.Tensor:
        """Where the rod is (``backlash > 0``): the play operator on the encoders ``q``, started
        centred in the band; the encoders themselves without a backlash."""
        if not self._inverts_backlash:
            return q
        if self._rod is None or self._rod.shape != q.shape:
            self._rod = q.clone()
        self._rod = tendon_play(self._rod, q, self._band, self._tendon)
        return self._rod.clone()

    @property
    def _inverts_backlash(self) -> bool:
        return self.band_rows is not None or self.backlash > 0

    @property
    def _band(self):
        return self.band_rows if self.band_rows is not None else self.backlash

    def act_rows(self, q: torch.Tensor, frame: torch.Tensor, seen: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """The compensated law on a batch whose rows lost their frames independently (the lab
        training plant): ``q (B, 3n)`` the encoders, ``frame (B, 3)`` the measured tips,
        ``seen (B,)`` True where the frame arrived. A seen row acts as :meth:`act`, the others
        as :meth:`skip` (dead-reckoned from their last frame); all rows seen or none is
        :meth:`act` or :meth:`skip` on the whole batch. Returns the command ``(B, 3n)``."""
        if not self.compensate:
            raise ValueError("act_rows is the compensated law's (compensate=True)")
        return self._compensated(q.to(torch.float64), frame.to(torch.float64), seen, targets)

    def _compensated(
        self, q: torch.Tensor, frame: torch.Tensor, seen: torch.Tensor, targets: torch.Tensor
    ) -> torch.Tensor:
        """The compensated step (module doc) of :meth:`act` (every row seen), :meth:`skip` (none)
        and :meth:`act_rows`: the rod estimate, the tip now from each row's last frame and the
        rod's motion since, then the law."""
        p = self._rod_estimate(q)
        _, jac = self._tip_and_jacobian(p)
        self._remember(p)
        then = self._q_hist[0]
        if self.offset_weight < 1:
            frame = self._through_model(frame, then, seen)
        if self._anchor is None or self._anchor[0].shape != frame.shape:
            x_a, p_a = frame.clone(), then
        else:
            s = seen.reshape(-1, 1).to(torch.bool)
            x_a, p_a = torch.where(s, frame, self._anchor[0]), torch.where(s, then, self._anchor[1])
        self._anchor = (x_a, p_a)
        x = x_a + (jac @ (p - p_a).unsqueeze(-1)).squeeze(-1)
        return self._law(q, x, jac, targets, rod=p)

    def _model_tip(self, a: torch.Tensor) -> torch.Tensor:
        return self.model(a.to(self._dtype)).tip.to(torch.float64)

    def _through_model(self, frame: torch.Tensor, then: torch.Tensor, seen: torch.Tensor) -> torch.Tensor:
        """``offset_weight``'s frame (module doc): the model's tip at ``then`` (the rod estimate
        of the frame's moment) plus the running offset, moved toward this frame's on the rows
        ``seen``. The rows not seen keep their offset (their frame is not read)."""
        tip_then = self._model_tip(then)
        raw = frame.to(torch.float64) - tip_then
        if self._offset is None or self._offset.shape != raw.shape:
            self._offset = raw
        else:
            s = seen.reshape(-1, 1).to(torch.bool)
            r = raw - self._offset
            w = self.offset_weight
            if self.offset_gate is not None:  # an innovation the noise cannot explain is taken at once
                w = ((r.norm(dim=-1, keepdim=True) / (self.offset_gate * self.offset_noise)) ** 2).clamp(w, 1.0)
            self._offset = torch.where(s, self._offset + w * r, self._offset)
        return tip_then + self._offset

    def detach_state(self) -> None:
        """Cut the autograd history of the carried state (the lab training's truncated
        back-propagation: the law is differentiated through within a chunk, not across)."""
        d = lambda t: None if t is None else t.detach()  # noqa: E731
        self._rod, self._prev_goal = d(self._rod), d(self._prev_goal)
        self._q_hist = [h.detach() for h in self._q_hist]
        if self._anchor is not None:
            self._anchor = (self._anchor[0].detach(), self._anchor[1].detach())
        self._offset = d(self._offset)

    def reset_rows(self, mask: torch.Tensor, q: torch.Tensor, tip: torch.Tensor, goal: torch.Tensor) -> None:
        """Restart the rows of ``mask (B,)`` (new episodes of the training plant) at rest at the
        encoders ``q (B, 3n)``, the rod centred on them, with the last frame ``tip (B, 3)`` and
        the previous target ``goal (B, 3)`` (no reference velocity fed forward at the start).
        Only the masked rows of ``q``, ``tip`` and ``goal`` are read."""
        m = mask.reshape(-1, 1).to(torch.bool)
        q, tip, goal = q.to(torch.float64), tip.to(torch.float64), goal.to(torch.float64)
        if self._prev_goal is not None and self._prev_goal.shape == goal.shape:
            self._prev_goal = torch.where(m, goal, self._prev_goal)
        if self._rod is not None and self._rod.shape == q.shape:
            self._rod = torch.where(m, q, self._rod)
        self._q_hist = [torch.where(m, q, h) for h in self._q_hist]
        if self._anchor is not None and self._anchor[0].shape == tip.shape:
            self._anchor = (torch.where(m, tip, self._anchor[0]), torch.where(m, q, self._anchor[1]))
        if self._offset is not None and self._offset.shape == tip.shape:  # the restart's frame sets the offset
            self._offset = torch.where(m, tip - self._model_tip(q), self._offset)

    def skip(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor | None:
        """A step without a tip: ``None`` (hold the last command), or for the compensated
        variant a command on the dead-reckoned tip (module doc)."""
        if not self.compensate or self._anchor is None:
            return None
        q = obs.actions.to(torch.float64)
        self._set_obstacles(obs, q.shape[0])
        return self._compensated(q, self._anchor[0], torch.zeros(q.shape[0], dtype=torch.bool), targets)

    def _remember(self, q: torch.Tensor) -> None:
        self._q_hist = (self._q_hist + [q.clone()])[-(self.latency + 1) :]

    def _potential(self, points: torch.Tensor, obstacles: torch.Tensor) -> torch.Tensor:
        """``U`` of the module doc for backbones ``points (B', N, 3)`` and packed ``obstacles (B', K, 6)``."""
        from ..robots.obstacles import signed_distance

        clear = signed_distance(points, obstacles).amin(-1) - self.spec.body_radius  # (B', N)
        return 0.5 * (self.avoid_distance - clear).clamp_min(0).pow(2).sum(-1)

    def _tip_and_jacobian(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The model's tip ``(B, 3)`` and Jacobian ``(B, 3, 3n)`` at ``a (B, 3n)``; with
        ``avoid`` and obstacles, also stores ``grad_q U`` ``(B, 3n)`` in ``self._grad_u``."""
        obst = self._obstacles if self.avoid else None
        if self.jacobian_net is not None:  # the law reads no tip from the model (feedback, no avoid)
            with torch.no_grad():
                jac = self.jacobian_net(a.to(torch.float64)).to(torch.float64)
            return torch.full((a.shape[0], 3), math.nan, dtype=torch.float64), jac
        if self.jacobian == "central":
            b, n = a.shape
            shape = self.model(central_stencil(a, self.fd_step, centre=True).to(self._dtype))
            tips = shape.tip.to(torch.float64)
            jac = central_difference(tips, n, self.fd_step, centre=True).transpose(1, 2)
            if obst is not None:
                pts = shape.points.to(torch.float64)
                u = self._potential(pts, obst.repeat_interleave(2 * n + 1, 0))
                self._grad_u = central_difference(u, n, self.fd_step, centre=True)
            return tips.reshape(b, 2 * n + 1, 3)[:, 0], jac
        a = a.detach().requires_grad_(True)
        with torch.enable_grad():
            shape = self.model(a.to(self._dtype))
            tip = shape.tip.to(torch.float64)
            rows = [torch.autograd.grad(tip[:, i].sum(), a, retain_graph=True)[0] for i in range(3)]
            if obst is not None:
                u = self._potential(shape.points.to(torch.float64), obst)
                self._grad_u = torch.autograd.grad(u.sum(), a)[0]
        return tip.detach(), torch.stack(rows, 1)

    def _set_obstacles(self, obs: Observation, batch: int) -> None:
        from ..robots.obstacles import pack

        self._obstacles = pack(obs.obstacles, batch) if self.avoid and obs.obstacles else None
        self._grad_u = None

    def _solve(self, jac: torch.Tensor, err: torch.Tensor) -> torch.Tensor:
        jjt = jac @ jac.transpose(1, 2) + self.damping**2 * torch.eye(3, dtype=torch.float64)
        return (jac.transpose(1, 2) @ torch.linalg.solve(jjt, err.unsqueeze(-1))).squeeze(-1)

    def _clip(self, a: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(a, self.bounds), -self.bounds)

    def act(self, obs: Observation, targets: torch.Tensor) -> torch.Tensor:
        """``targets (B, M, 3)``: the first is the next goal. Returns ``(B, 3n)``."""
        if not self.feedback:  # open loop: the model's own tip, never the measurement
            goal = targets[:, 0].to(torch.float64)
            c = obs.actions.to(torch.float64) if self._command is None else self._command
            tip, jac = self._tip_and_jacobian(c)
            self._command = self._clip(c + self._solve(jac, goal - tip))
            return self._command.clone()
        if obs.tip is None:
            raise ValueError("JacobianPolicy needs a measured tip; the observation has none")
        q = obs.actions.to(torch.float64)
        x = obs.tip.to(torch.float64)
        self._set_obstacles(obs, q.shape[0])
        if self.compensate:  # the tip now, from the encoders' (rod's) motion since the frame was taken
            return self._compensated(q, x, torch.ones(q.shape[0], dtype=torch.bool), targets)
        _, jac = self._tip_and_jacobian(q)
        return self._law(q, x, jac, targets, rod=q)

    def _law(
        self,
        q: torch.Tensor,
        x: torch.Tensor,
        jac: torch.Tensor,
        targets: torch.Tensor,
        rod: torch.Tensor,
    ) -> torch.Tensor:
        """The feedback law of the module doc on the tip ``x`` (measured, or predicted); ``rod``:
        the rod position the step moves (the encoders ``q`` themselves without a backlash)."""
        goal = targets[:, 0].to(torch.float64)
        prev = goal if self._prev_goal is None or self._prev_goal.shape != goal.shape else self._prev_goal
        self._prev_goal = goal.clone()
        if self.feedforward:
            err = (goal - prev) + self.gain * (prev - x)
        else:
            err = self.gain * (goal - x)
        step = self._solve(jac, err)
        if self._obstacles is not None and self._grad_u is not None:  # the null-space push away
            push = -self.avoid_gain * self._grad_u
            step = step + push - self._solve(jac, (jac @ push.unsqueeze(-1)).squeeze(-1))
        if self.compensate:
            if self._inverts_backlash:  # the encoder past the band on the side the rod moves to
                half = self._band / 2
                target = rod + step + torch.sign(step) * half
                step = torch.where(self._tendon, torch.where(step == 0, q, target) - q, step)
            if self.speed_limits is not None:
                lim = self.speed_limits * self.dt
                step = torch.maximum(torch.minimum(step, lim), -lim)
            if self.servo_tau > 0:
                step = step / (1.0 - math.exp(-self.dt / self.servo_tau))
        return self._clip(q + step)


def jacobian_model(shape_model) -> tuple[Callable, dict]:
    """``(model, JacobianPolicy keywords)`` for a law on ``shape_model``: its compiled engine with
    the Jacobian by central differences where it has one (packing the weights takes a millisecond;
    float64 and 2-3x faster at these batch sizes); autograd on a torch module and on ``None`` (the
    prior); central differences on any other callable (an engine itself, which autograd cannot
    differentiate)."""
    if hasattr(shape_model, "inference_engine"):
        return shape_model.inference_engine(), {"jacobian": "central"}
    if shape_model is not None and not isinstance(shape_model, torch.nn.Module):
        return shape_model, {"jacobian": "central"}
    return shape_model, {}


def compensated_law(
    spec: RobotSpec, model, regime, *, gain: float, servo_tau: float, backlash: float = 0.0, **kw
) -> JacobianPolicy:
    """The compensated Jacobian on ``model`` given what a lab knows of ``regime`` (its period,
    speed limits and latency) and what it identified: the nominal lag ``servo_tau`` (s) and, for
    the backlash inverse, the band ``backlash`` (m). The tables' row and the residual policy's law."""
    return JacobianPolicy(
        spec,
        model,
        gain=gain,
        compensate=True,
        dt=regime.dt,
        servo_tau=servo_tau,
        speed_limits=regime.speed_limits(spec.n_segments),
        latency=regime.latency,
        backlash=backlash,
        **kw,
    )


class ServoIdentification(dict):
    """What :func:`identify_servo_lag` found: ``tau`` (s), ``residual`` (m, RMS of the fit),
    ``channels``, ``step`` (m), ``dt`` (s), and the recorded ``response`` (steps x channels)."""


def identify_servo_lag(
    robot: Robot, *, channels: Sequence[int] | None = None, step: float = 0.0005, n_steps: int = 12
) -> ServoIdentification:
    """A nominal first-order servo lag from a step response, the way a lab identifies it once:
    from rest at zero, command a step of ``step`` (m, small enough that no speed limit is
    reached) on each of ``channels`` (default: every tendon channel), read the encoders
    (:attr:`Observation.actions`) for ``n_steps`` periods and fit
    ``q_k = step (1 - exp(-k dt / tau))`` by least squares over ``tau``. The same code runs on
    the simulated robot, the twin and the hardware. The robot is stopped afterwards."""
    from scipy.optimize import minimize_scalar

    spec = robot.spec
    chans = spec.tendon_channels if channels is None else [int(c) for c in channels]
    if not chans or any(not 0 <= c < spec.n_actions for c in chans):
        raise ValueError(f"channels must be action indices in [0, {spec.n_actions}), got {channels}")
    bounds = np.asarray(spec.action_bounds)
    if not (0 < step < 0.5 * bounds[chans].min()):
        raise ValueError(f"step must be positive and below half the channels' bounds, got {step}")
    try:
        obs = robot.reset()
        batch = obs.actions.shape[0]
        cmd = torch.zeros(batch, spec.n_actions, dtype=torch.float64)
        cmd[:, chans] = step
        resp = []
        for _ in range(int(n_steps)):
            robot.apply(cmd)
            resp.append(robot.measure().actions[:, chans].to(torch.float64).mean(0).numpy())
    finally:
        robot.stop()
    resp = np.asarray(resp)  # (n_steps, channels)
    k = np.arange(1, resp.shape[0] + 1)[:, None]
    dt = float(robot.dt)

    def sse(tau):
        return float(np.sum((resp - step * (1 - np.exp(-k * dt / tau))) ** 2))

    if np.allclose(resp, step, atol=1e-9 * step):  # reached within one period: no lag to see
        tau = 0.0
    else:
        tau = float(minimize_scalar(sse, bounds=(1e-3, 10.0), method="bounded").x)
    resid = math.sqrt(sse(tau) / resp.size) if tau > 0 else float(np.sqrt(np.mean((resp - step) ** 2)))
    return ServoIdentification(tau=tau, residual=resid, channels=chans, step=step, dt=dt, response=resp.tolist())


class BacklashIdentification(dict):
    """What :func:`identify_backlash` found: ``band`` (m, the median over channels), per channel
    ``bands`` (m), ``gains`` (m of tip per m of encoder past the band), ``residuals`` (m, RMS of
    each fit), ``channels``, ``span`` (m), and the recorded reversals ``reversal`` (encoder
    travel, m) and ``response`` (tip travel along the motion, m; channels x points)."""


def identify_backlash(
    robot: Robot,
    *,
    channels: Sequence[int] | None = None,
    amplitude: float = 0.002,
    span: float = 0.001,
    n_points: int = 21,
    settle: int = 8,
    frames: int = 6,
) -> BacklashIdentification:
    """A tendon's dead band from a reversal test, the way a lab identifies it once, with the
    camera: for each of ``channels`` (default every tendon channel) in turn, from rest pull the
    tendon to ``amplitude`` (m) and hold (the rod then trails the encoder by half the band),
    then let it back in ``n_points`` even steps over ``span`` (m); after each step wait
    ``settle`` periods (the servo's lag and the camera's latency) and average the tip over
    ``frames`` frames (lost frames skipped). The tip does not move until the encoder has come
    back by the band ``b``, then moves with it: the travel along the motion is fitted by least
    squares as ``y = k max(0, s - b)`` over ``b`` (``k`` linear). The camera's calibration
    error is a fixed offset and cancels in the travel. The same code runs on the simulated
    robot, the twin and the hardware; the robot is stopped afterwards, also on an error."""
    from scipy.optimize import minimize_scalar

    spec = robot.spec
    chans = spec.tendon_channels if channels is None else [int(c) for c in channels]
    if not chans or any(c not in spec.tendon_channels for c in chans):
        raise ValueError(f"channels must be tendon action indices {spec.tendon_channels}, got {channels}")
    bounds = np.asarray(spec.action_bounds)
    if not (0 < span < amplitude < 0.9 * bounds[chans].min()):
        raise ValueError(
            f"need 0 < span < amplitude < 0.9 x the channels' bounds ({0.9 * bounds[chans].min():.4g} m), "
            f"got span {span}, amplitude {amplitude}"
        )
    if int(n_points) < 5 or int(settle) < 1 or int(frames) < 1:
        raise ValueError(f"need n_points >= 5, settle >= 1, frames >= 1; got {n_points}, {settle}, {frames}")
    travel = np.linspace(0.0, span, int(n_points))
    responses = []
    try:
        for c in chans:
            obs = robot.reset()
            cmd = torch.zeros(obs.actions.shape[0], spec.n_actions, dtype=torch.float64)
            tips = []
            for i, s in enumerate(travel):
                cmd[:, c] = amplitude - s
                for _ in range(int(settle) * (2 if i == 0 else 1)):
                    robot.apply(cmd)
                    robot.measure()
                seen = []
                for _ in range(int(frames)):
                    robot.apply(cmd)
                    tip = robot.measure().tip
                    if tip is not None:
                        seen.append(tip.to(torch.float64).mean(0).numpy())
                if not seen:
                    raise RuntimeError(
                        f"identify_backlash: no tip in {frames} frames on channel {c} at travel {s * 1e3:.3f} mm "
                        "(marker lost?)"
                    )
                tips.append(np.mean(seen, 0))
            tips = np.asarray(tips)
            move = tips - tips[0]
            direction = move[-1] / max(np.linalg.norm(move[-1]), 1e-12)
            responses.append(move @ direction)
    finally:
        robot.stop()
    bands, gains, resid = [], [], []
    for c, y in zip(chans, responses):

        def fit(b, y=y):
            f = np.maximum(0.0, travel - b)
            k = float(f @ y) / max(float(f @ f), 1e-30)
            return float(np.sum((y - k * f) ** 2)), k

        grid = np.linspace(0.0, span * 0.8, 161)
        b0 = grid[int(np.argmin([fit(b)[0] for b in grid]))]
        step = grid[1] - grid[0]
        b = float(minimize_scalar(lambda b: fit(b)[0], bounds=(max(0.0, b0 - step), b0 + step), method="bounded").x)
        sse, k = fit(b)
        if b >= 0.75 * span or k <= 0:
            raise RuntimeError(
                f"identify_backlash: channel {c} shows no motion past a band within the span "
                f"({span * 1e3:.3f} mm; fitted band {b * 1e3:.3f} mm, gain {k:.3g}); use a larger span"
            )
        bands.append(b)
        gains.append(k)
        resid.append(math.sqrt(sse / len(y)))
    return BacklashIdentification(
        band=float(np.median(bands)),
        bands=bands,
        gains=gains,
        residuals=resid,
        channels=chans,
        span=span,
        reversal=travel.tolist(),
        response=[np.asarray(y).tolist() for y in responses],
    )
