"""The Control-NODE for the lab rig (``ControlNODEConfig(variant="lab")``): trained MPC-style
(eq. 13) through the frozen Shape-NODE *and* the known part of the lab actuation.

What the policy is trained on, per control period ``dt`` (the notes of
:mod:`tdcr_lib.robots.regime` give the models):

* **known to the lab, built into the training plant**: the servo law
  ``q' = q + clip((1 - exp(-dt / tau)) (c - q), -v dt, v dt)`` with the datasheet speed
  limits ``v`` and a lag ``tau`` around the value identified from one step response
  (:func:`~tdcr_lib.control.controllers.identify_servo_lag`), and a camera frame ``latency``
  periods old;
* **unknown, randomised per episode and never given to the policy**: the true lag
  (``tau_nominal`` times a factor in ``tau_range``), the tendon backlash (a play operator
  of width in ``backlash_range``), a tip payload in ``payload_range`` acting through a
  :class:`PayloadResponse` fitted to a payload calibration (so its pull depends on the
  pose), a tip offset standing in for the model error and the calibration (a constant
  draw, plus a slow random walk as the robot moves), the measurement noise and lost frames.

The rollouts are *episodes*, not isolated ``M``-step snippets: each of the ``batch_size``
episodes follows a smooth reachable target curve (the Shape-NODE's tips along random
smooth action curves, at the tip speeds of the lab's trajectories; a share of them
piecewise linear, with corners) for ``episode_steps`` periods after a hold at its first
point, and every iteration continues every episode by ``rollout`` periods
(truncated back-propagation through time), so the policy trains on the states its own
long closed-loop runs reach, including the transient from a random start. Finished
episodes restart with a fresh draw.

The loss of one iteration, summed over its ``rollout`` periods and averaged over the
batch, is eq. 13 without the terminal term (an episode does not end with the chunk)::

    alpha w_k |x_k - g_k|^2 + beta |c_k - c_(k-1)|^2 + gamma |P_k - P_(k-1)|^2

with ``x_k`` the true tip after the period (the backlash, offset and servo state
included), ``c`` the command, ``P`` the backbone input points, and ``w_k`` =
``hold_weight`` during an episode's hold at its first point (the approach from a random
start, which the tables do not score either), 1 from the first period of the motion on.

Validation: ``n_val`` held-out episodes run closed-loop through the same plant, scored
after the hold and settling as the tracking tables are; the weights with the lowest mean
tip RMSE are kept.

A policy with a ``base_law`` (the residual policy, :func:`residual_lab_config`) is trained by
the same loop with its law run inside every episode
(:meth:`~tdcr_lib.control.controllers.JacobianPolicy.act_rows`: the episode's own rod estimate,
late frames and lost frames, and the band it is told), differentiated through but for its
Jacobian; its command-change term is on the residual's change, its first validation is scored
before any step (the law alone), and ``residual_weight`` can price the residual's size.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import torch
from tqdm.auto import tqdm

from ..learning.optim import cosine_schedule
from ..report import git_commit
from ..robots.robot import tendon_play
from .control_node import ControlNODE, ControlNODEConfig, finish_training, freeze, record_evaluation

__all__ = [
    "LabTrainConfig",
    "REMOVED_OPTIONS",
    "REMOVED_AT",
    "REMOVED_AT_BY_OPTION",
    "removed_at",
    "train_lab_control_node",
    "target_curves",
    "paused_clock",
    "lab_policy_config",
    "residual_lab_config",
    "ABLATIONS",
    "ABLATION_METRIC",
    "ablation_config",
    "LabEpisodes",
    "validate_lab",
    "TRAILING_PLANT",
    "plant_trailing",
    "lab_loss_terms",
    "optimiser_step",
    "LabTraining",
    "PayloadResponse",
    "fit_payload_response",
]

log = logging.getLogger("tdcr_lib.control.control_lab")


def lab_policy_config(**overrides: Any) -> ControlNODEConfig:
    """The lab variant's architecture (the paper's 256@256 MLP)."""
    base = dict(variant="lab", horizon=5, n_aug=8, rate=0.2, hidden=(256, 256))
    return ControlNODEConfig(**{**base, **overrides})


@dataclass(frozen=True)
class LabTrainConfig:
    """Training of the lab Control-NODE; every field is a named knob with its reason."""

    iterations: int = 3000
    batch_size: int = 128
    """Episodes run in parallel."""
    rollout: int = 8
    """Periods per iteration (the back-propagation window, 0.8 s at 10 Hz: longer than the
    servo lag plus the latency, so a command's whole effect is inside it)."""
    lr: float = 5e-4
    """Half the paper's 1e-3: at 1e-3 the episode rollouts destabilised within 200 iterations."""
    lr_final: float = 1e-5
    alpha: float = 5000.0
    """Tip error weight (the paper's)."""
    beta: float = 100.0
    """Command change weight (the paper's, on the command the servos chase)."""
    gamma: float = 20.0
    """Shape change weight: a tenth of the paper's 200, which at the lab's tip speeds
    (2-6 mm per period) costs as much as a millimetre of tracking error and holds the
    robot back; at the paper's quasi-static 0.5 s steps it was a smoothness term."""
    residual_weight: float = 0.0
    """A policy with a ``base_law``: weight of ``|c - c_law|^2``, the residual's size, in the loss (per
    period, like ``beta``). Why: the change term ``beta`` leaves a steady residual free, and the first
    residual policy, trained without this term, kept one that made the tip trail the slow
    trajectories. On its own training plant, with no payload and the tables' tip speeds, it was
    behind the law alone (issue 11's note). The term is meant to make the network leave the law
    only where that pays. A candidate at 1000 tracked as the shipped policy does (0.399 against
    0.395 mm at 10 s; README): too small beside the tracking term. At 10000 beside
    ``payload_zero_fraction`` 0.3 it scored 0.284 mm against 0.301 without it on the selection set
    (README: the residual candidates), still behind the law's 0.200; not in the shipped recipe.
    0: no such term (the only value for a policy without a base law)."""
    payload_zero_fraction: float = 0.0
    """Share of the episodes with no payload (the rest drawn in ``payload_range``). Why: the
    tracking tables run an unloaded rig, and the residual policy trained on the uniform draw
    under-commands there (it trails the path by 0.53 mm on unloaded slow curves of its training
    plant, where its law does not trail), which pays only under a load. On the selection set
    (README: the residual candidates) 0.3 and 0.5 bring its unloaded 10 s error from 0.400 to
    0.301 and 0.259 mm (the law: 0.200) and its 20 g helix from 0.393 to about 0.54 mm (the law:
    0.853), so at 1500 iterations the 20 g / 0 g target (1.25) is missed; at 0.3 and 3000
    iterations (the residual recipe, :func:`residual_lab_config`) it is 0.327 mm at 10 s and 0.334 /
    0.410 mm on the helix (1.23), every target met. 0: the uniform draw alone (no extra random draw;
    the lab recipe)."""
    hold_weight: float = 0.1
    """Weight of the tip error while an episode holds its first point (the approach from a
    random start; its errors of centimetres would otherwise dominate the gradient)."""
    episode_steps: int = 120
    """Periods of each target curve (12 s at 10 Hz)."""
    hold_steps: tuple[int, int] = (40, 60)
    """Range of the periods an episode first holds its first point (the tables settle 50);
    long enough to reach it from a random start, since the motion after it is fully scored."""
    # ---- the plant: what the lab knows
    actuation: bool = True
    """False: train on the quasi-static plant (no lag, no speed limit, no latency, no
    backlash), the ablation row "without the actuator model"."""
    dt: float = 0.1
    tau_nominal: float = 0.15
    """s, the lag the lab identified (notebook 03 identifies it on the robot)."""
    tendon_speed: float = 0.010
    extension_speed: float = 0.020
    """m/s, the datasheet speed limits."""
    latency: int = 1
    quasi_static_fraction: float = 0.0
    """Share of the episodes on the quasi-static plant of the paper's regime (each command
    reached within the period, no speed limit, no backlash, the frame fresh: latency 0), the
    rest on the lab plant. Needs a policy with ``plant_input``, told which plant it acts on
    (``(tau_nominal / dt, latency)``, or ``(0, 0)``). Why: the lab policy, trained on the lab
    plant alone, leads a lag that the paper's robot does not have and oscillates there (4.4 mm
    mean, 44 mm transients in notebook 03's paper-regime table); one policy that knows its
    plant could serve both: at 0.25 and 0.5 it tracks the paper's robot at 0.33 and 0.31 mm (max
    1.9 and 1.8 mm) on the selection seeds and the lab rig as the shipped policy does (README,
    beside notebook 03's paper-regime table). 0: the lab plant only (the shipped recipe)."""
    # ---- the plant: what the lab cannot know (randomised, never an input)
    tau_range: tuple[float, float] = (0.67, 1.33)
    """The true lag is ``tau_nominal`` times a factor drawn in this range per episode."""
    backlash_range: tuple[float, float] = (0.0, 0.0004)
    """m, width of the tendon play operator, drawn per episode."""
    offset_xy: float = 0.002
    """m, std of the constant horizontal tip offset of an episode (calibration, model error)."""
    offset_sag: float = 0.0
    """m, a vertical offset of an episode uniform in [-offset_sag, 0]. The first recipe drew it in
    [-15 mm, 0] as its stand-in for a 0-20 g payload (constant per episode); ``payload_range``
    models the payload now, and 0 leaves it out."""
    offset_drift: float = 0.0001
    """m per period, std of the offset's random walk (the payload's sag changes as the robot
    moves)."""
    payload_range: tuple[float, float] = (0.0, 0.02)
    """kg, the tip payload of an episode, drawn uniformly (never an input). Its effect on the
    true tip is :class:`PayloadResponse`, fitted to a payload calibration (the tip with and
    without a weight at ``payload_poses`` poses), scaled by the mass. Its size depends on the
    pose (the checkpoint's ``payload_response`` record gives the median and the largest
    displacement over the held-out poses; for the shipped policy 20 g moves the tip 11.7 mm at
    the median pose and up to 37 mm, mostly downward), so the effect changes as the robot moves
    and alters what a command does. Its ablation row (``sag_offset``:
    the first recipe's constant ``offset_sag`` stand-in) is in notebook 03's recipe table. (0, 0):
    no payload model."""
    band_error: float = 0.1
    """A policy with a ``base_law`` is told the band a reversal test identified: the episode's
    true band times a factor uniform in ``1 +- band_error`` (the test found 0.196, 0.094 and 0.396
    mm for 0.2, 0.1 and 0.4 on the lab rig). Other policies draw nothing for it."""
    payload_poses: int = 8192
    """Poses of the payload calibration (truth solves with and without the weight)."""
    obs_noise: float = 0.00033
    frame_loss: float = 0.05
    """Probability that a period's frame is lost (the lab loses 2 %; trained at 5 %)."""
    # ---- targets
    corner_fraction: float = 0.3
    """Share of piecewise-linear target curves (corners, as on the square)."""
    speed_range: tuple[float, float] = (0.005, 0.14)
    """m/s, the range of mean tip speeds of the target curves: the lab's tables run 16-63 mm/s at
    the 10 s period and up to 130 mm/s in the 5 s sweep. The first recipe stopped at 70 mm/s (its
    ablation row, ``first_speeds``, is in notebook 03's recipe table)."""
    pause_fraction: float = 0.3
    """Share of the target curves that stop for a few periods and go on at full speed
    (:func:`paused_clock`): more of the starts from rest where the lab tables' max errors occur
    (the tip trails the reference as it leaves rest). 0.3: the shipped recipe, chosen on the lab
    selection set (``lab-candidates --selection``; README, beside notebook 03's targets): every
    pause candidate met the 10 s max error there, no other; 0: none (the recipe before it)."""
    pause_steps: tuple[int, int] = (3, 10)
    """Range of a stop's length, periods."""
    start_fraction: float = 0.3
    """Start actions uniform within this fraction of the bounds (as the tables' starts)."""
    n_pool: int = 2048
    n_val: int = 128
    eval_every: int = 250
    grad_clip: float = 1.0
    seed: int = 0
    model: ControlNODEConfig = field(default_factory=lab_policy_config)

    def __post_init__(self) -> None:
        if self.rollout < 1 or self.episode_steps < self.rollout or self.batch_size < 1:
            raise ValueError(
                f"bad lab training sizes: rollout {self.rollout}, episode {self.episode_steps}, batch {self.batch_size}"
            )
        if self.model.variant not in ("lab", "obstacle"):
            raise ValueError(f"the lab training needs a lab-variant policy, got variant={self.model.variant!r}")
        lo, hi = self.tau_range
        if not (0 < lo <= hi):
            raise ValueError(f"tau_range must be 0 < lo <= hi, got {self.tau_range}")
        if not (0 <= self.pause_fraction <= 1):
            raise ValueError(f"pause_fraction must be in [0, 1], got {self.pause_fraction}")
        if not (0 <= self.quasi_static_fraction <= 1):
            raise ValueError(f"quasi_static_fraction must be in [0, 1], got {self.quasi_static_fraction}")
        if self.quasi_static_fraction > 0 and not (self.model.plant_input and self.actuation):
            raise ValueError(
                f"quasi_static_fraction {self.quasi_static_fraction} needs a policy told its plant "
                "(model plant_input=True) and the lab plant beside it (actuation=True)"
            )
        if self.model.base_law != "none" and (self.quasi_static_fraction > 0 or not self.actuation):
            raise ValueError(
                f"a base-law policy ({self.model.base_law}) trains on the lab plant alone "
                f"(actuation=True, quasi_static_fraction=0), got {self.actuation}, {self.quasi_static_fraction}"
            )
        if not (self.residual_weight >= 0) or (self.residual_weight > 0 and self.model.base_law == "none"):
            raise ValueError(f"residual_weight must be >= 0 and needs a base-law policy, got {self.residual_weight}")
        if not (0 <= self.payload_zero_fraction <= 1):
            raise ValueError(f"payload_zero_fraction must be in [0, 1], got {self.payload_zero_fraction}")
        if not (0 <= self.band_error < 1):
            raise ValueError(f"band_error must be in [0, 1), got {self.band_error}")
        if self.latency < 0 or not (0 <= self.frame_loss < 1):
            raise ValueError(f"bad latency {self.latency} or frame_loss {self.frame_loss}")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["model"] = self.model.to_dict()
        return out


REMOVED_OPTIONS: dict[str, tuple[Any, str]] = {
    "settle_steps": (
        0,
        "periods after the hold still weighted hold_weight; at 20 (the first recipe) the start of the "
        "motion went nearly unweighted and the policy trailed by 2.5 mm there",
    ),
    "start_weight": (
        1.0,
        "extra weight on the tip error over the first start_steps periods of the motion; at 2-4 over "
        "3-5 periods the start's max error fell and the ellipse and the unloaded helix tracked worse",
    ),
    "start_steps": (None, "the periods start_weight weighted (any value is a no-op at start_weight 1)"),
    "ema_decay": (
        0.0,
        "an exponential moving average of the weights; at 0.998 on two seeds the average scored worse "
        "than the raw weights on validation and on the selection set",
    ),
    "episode_norm": (
        0.0,
        "the residual policy's tip term per episode by its own running error level (1 / (m_e + s^2), mean 1 "
        "over the batch), meant to stop the loaded episodes setting the gradient; at s = 0.2 mm it tracked "
        "worse everywhere: 0.433 mm mean at 10 s on the selection set against 0.400 without it, 1.17x its law "
        "on unloaded validation episodes' 0-5 g bin against 1.08x",
    ),
}
"""Training options tried, not in the recipe, and removed: ``name: (no-op value, why it went)``.
The shipped checkpoints record each at its no-op value (the value that trains as the recipe
does now; None: any); README, beside notebook 03's targets, has the tables that decided. The
last commit with one is :func:`removed_at`; check it out to train with it."""

REMOVED_AT = "881b489"
"""The last commit with the first removed options (all but those of :data:`REMOVED_AT_BY_OPTION`)."""

REMOVED_AT_BY_OPTION = {"episode_norm": "e72f147"}
"""The last commit with each option removed later."""


def removed_at(name: str) -> str:
    """The last commit with the removed option ``name`` (:data:`REMOVED_OPTIONS`)."""
    return REMOVED_AT_BY_OPTION.get(name, REMOVED_AT)


ABLATIONS = {
    "no_preview": "the policy sees only the next target (horizon 1), as the paper's",
    "no_actuation": "trained on the quasi-static plant: no lag, speed limit, latency or backlash",
    "no_prior_steps": "without the prior's damped-least-squares step inputs",
    "first_speeds": "target curves at 5-70 mm/s, as the first recipe (not 5-140)",
    "sag_offset": "no payload model: a constant 0-15 mm sag per episode stands in for the payload, as the first recipe",
}
"""The ablation rows of the lab recipe (``python -m tdcr_lib train control_node --variant lab
--ablation NAME``): one ingredient removed each."""

ABLATION_METRIC = {
    "no_preview": "10 s",
    "no_actuation": "10 s",
    "no_prior_steps": "10 s",
    "first_speeds": "5 s",
    "sag_offset": "payload",
}
"""What each ingredient is for, so where its row must be worse than the full recipe: the
10 s tracking (``"10 s"``: mean RMSE at the headline period), the fastest period of the speed
sweep (``"5 s"``: its mean RMSE) or an unknown payload (``"payload"``: the helix's 20 g / 0 g
RMSE ratio)."""


def ablation_config(name: str, base: LabTrainConfig | None = None) -> LabTrainConfig:
    """``base`` (default :class:`LabTrainConfig`) with the ingredient ``name`` of
    :data:`ABLATIONS` removed (``"none"``: ``base`` itself, the reference row)."""
    base = base or LabTrainConfig()
    if name == "none":  # the full recipe (the shipped policy is the ablation table's reference row)
        return base
    if name == "no_preview":
        return replace(base, model=replace(base.model, horizon=1))
    if name == "no_actuation":
        return replace(base, actuation=False)
    if name == "no_prior_steps":
        return replace(base, model=replace(base.model, prior_steps=False))
    if name == "first_speeds":
        return replace(base, speed_range=(0.005, 0.07))
    if name == "sag_offset":
        return replace(base, payload_range=(0.0, 0.0), offset_sag=0.015)
    raise ValueError(f"unknown ablation {name!r}; known: {sorted(ABLATIONS)}")


def residual_lab_config(**overrides: Any) -> LabTrainConfig:
    """The residual lab policy's recipe (``train control_node --variant lab_residual``): the lab
    recipe with a ``base_law="backlash_inverse"`` policy (``ControlNODEConfig.base_law``) whose
    residual moves at most ``rate`` 0.05 of the bounds a period (the lab policy's 0.2 is its whole
    command; the band it corrects is 0.2-0.4 mm, 1-3 % of the tendon bound), and ``gamma`` 0: the
    law sets the motion, and a cost on the shape's change would have the residual brake it; the
    true lag within ``tau_range`` 0.9-1.1 of the nominal: the law is told the lag a step response
    identified, so the true one is off by the identification's error, not the lab recipe's +-33 %
    (a lag unknown within +-33 % is what the plain policy is trained for; on it the law alone
    scores 1.39 mm on the validation episodes, the plain policy 0.91, and 0.70 against 0.85 with
    the lag known); ``payload_zero_fraction`` 0.3, a share of unloaded episodes (on the uniform draw
    the policy under-commands the unloaded rig: the field's doc); 3000 iterations (the first
    residual, 1500 iterations of the uniform draw, still improved over its last 250). Chosen on the
    selection set (README: the residual candidates): the only candidate besides the first to meet
    all 14 targets there, at 0.327 mm mean at 10 s against the first's 0.400."""
    base = dict(
        model=lab_policy_config(base_law="backlash_inverse", rate=0.05),
        gamma=0.0,
        tau_range=(0.9, 1.1),
        payload_zero_fraction=0.3,
        iterations=3000,
    )
    return LabTrainConfig(**{**base, **overrides})


# ---------------------------------------------------------------------------- targets
def target_curves(
    shape_model,
    n: int,
    steps: int,
    *,
    dt: float,
    speed_range=(0.005, 0.07),
    corner_fraction: float = 0.3,
    gen: torch.Generator,
    chunk: int = 4096,
    return_actions: bool = False,
    pause_fraction: float = 0.3,
    pause_steps: tuple[int, int] = (3, 10),
):
    """``(n, steps, 3)`` reachable tip curves: the Shape-NODE's tips along random smooth
    action curves (three sinusoids per channel around a random centre within 30 % of the
    bounds, amplitudes up to 20 % each), a ``corner_fraction`` of them piecewise linear
    between random waypoints (within 50 %),
    each re-timed to a mean tip speed drawn log-uniformly in ``speed_range`` (m/s). A
    ``pause_fraction`` of them stop at random times for ``pause_steps`` periods and go on at
    full speed (:func:`paused_clock`; 0: none, and nothing more is drawn from ``gen``). With
    ``return_actions`` also the action curves re-timed alike ``(n, steps, 3n)``: one body
    that reaches each target (the obstacle training places its obstacles on it)."""
    spec = shape_model.spec
    dtype = shape_model.dtype
    b = torch.as_tensor(spec.action_bounds, dtype=dtype)
    fine = 2 * steps  # sample the curve finely, then re-time it by arc length
    s = torch.linspace(0, 1, fine, dtype=dtype)
    centre = (torch.rand(n, 1, spec.n_actions, generator=gen, dtype=dtype) * 2 - 1) * 0.3 * b
    amp = torch.rand(n, 3, 1, spec.n_actions, generator=gen, dtype=dtype) * 0.2 * b
    freq = 0.5 + 2.5 * torch.rand(n, 3, 1, spec.n_actions, generator=gen, dtype=dtype)
    phase = 2 * math.pi * torch.rand(n, 3, 1, spec.n_actions, generator=gen, dtype=dtype)
    smooth = centre + (amp * torch.sin(2 * math.pi * freq * s[None, None, :, None] + phase)).sum(1)
    n_way = 5
    way = (torch.rand(n, n_way, spec.n_actions, generator=gen, dtype=dtype) * 2 - 1) * 0.5 * b
    pos = s * (n_way - 1)
    i0 = pos.floor().clamp(max=n_way - 2).long()
    frac = (pos - i0)[None, :, None]
    corners = way[:, i0] * (1 - frac) + way[:, i0 + 1] * frac
    is_corner = torch.rand(n, generator=gen) < corner_fraction
    acts = torch.where(is_corner[:, None, None], corners, smooth)
    acts = torch.maximum(torch.minimum(acts, 0.85 * b), -0.85 * b)
    flat = acts.reshape(-1, spec.n_actions)
    with torch.no_grad():
        tips = torch.cat([shape_model(flat[i : i + chunk]).tip for i in range(0, flat.shape[0], chunk)]).reshape(
            n, fine, 3
        )
    # re-time: equal arc-length steps at the drawn speed (the curve repeats back if it is short)
    seg = (tips[:, 1:] - tips[:, :-1]).norm(dim=-1)
    arc = torch.cat((torch.zeros(n, 1, dtype=dtype), torch.cumsum(seg, 1)), 1)
    lo, hi = speed_range
    speed = torch.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * torch.rand(n, 1, generator=gen, dtype=dtype))
    clock = torch.arange(steps, dtype=dtype)[None]
    if pause_fraction > 0:
        clock = paused_clock(n, steps, pause_fraction, pause_steps, gen=gen, dtype=dtype)
    want = speed * dt * clock  # arc length at each period
    total = arc[:, -1:].clamp_min(1e-9)
    want = torch.remainder(want, 2 * total)
    want = torch.where(want > total, 2 * total - want, want)  # back and forth along the curve
    idx = torch.searchsorted(arc.contiguous(), want.contiguous()).clamp(1, fine - 1)
    a0, a1 = arc.gather(1, idx - 1), arc.gather(1, idx)
    w = ((want - a0) / (a1 - a0).clamp_min(1e-12)).unsqueeze(-1)
    p0 = tips.gather(1, (idx - 1).unsqueeze(-1).expand(-1, -1, 3))
    p1 = tips.gather(1, idx.unsqueeze(-1).expand(-1, -1, 3))
    curves = p0 + w * (p1 - p0)
    if not return_actions:
        return curves
    n_a = spec.n_actions
    a0 = acts.gather(1, (idx - 1).unsqueeze(-1).expand(-1, -1, n_a))
    a1 = acts.gather(1, idx.unsqueeze(-1).expand(-1, -1, n_a))
    return curves, a0 + w * (a1 - a0)


def paused_clock(
    n: int, steps: int, fraction: float, pause_steps: tuple[int, int], *, gen: torch.Generator, dtype=torch.float64
) -> torch.Tensor:
    """``(n, steps)``: the periods of motion before each period (the clock a curve is re-timed
    by). A ``fraction`` of the ``n`` curves stop at ``steps // 20`` random periods (overlaps
    merge) for a length drawn in ``pause_steps`` each, and go on at full speed: the start from
    rest that every table's motion begins with, several times per episode instead of once. The
    others run ``0, 1, ..., steps - 1``."""
    lo, hi = pause_steps
    if not (0 < fraction <= 1) or not (1 <= lo <= hi):
        raise ValueError(f"pause fraction must be in (0, 1] and 1 <= lo <= hi periods, got {fraction}, {pause_steps}")
    k = max(1, steps // 20)
    at = torch.randint(0, steps, (n, k, 1), generator=gen)
    length = torch.randint(lo, hi + 1, (n, k, 1), generator=gen)
    t = torch.arange(steps)
    paused = ((t >= at) & (t < at + length)).any(1)
    pausing = torch.rand(n, 1, generator=gen) < fraction
    moving = (~(paused & pausing)).to(dtype)
    return torch.cumsum(moving, 1) - moving


# ---------------------------------------------------------------------------- the payload
class PayloadResponse(torch.nn.Module):
    """``response(actions (B, 3n)) -> (B, 3)``: how far a tip payload of ``mass`` kg moves the
    tip (m) at those actions, an MLP (two tanh layers of ``hidden``) on the actions scaled by
    their bounds. Fitted by :func:`fit_payload_response`; the lab training scales it by
    ``m / mass`` for an episode's payload ``m`` (the response is close to linear in the mass
    over 0-20 g: at 10 g it is half the 20 g one within 0.5 mm at the 95th percentile)."""

    def __init__(self, spec, mass: float, hidden: int = 128, dtype=torch.float64) -> None:
        super().__init__()
        self.mass = float(mass)
        self.register_buffer("bounds", torch.as_tensor(spec.action_bounds, dtype=dtype))
        n = spec.n_actions
        self.net = torch.nn.Sequential(
            torch.nn.Linear(n, hidden),
            torch.nn.Tanh(),
            torch.nn.Linear(hidden, hidden),
            torch.nn.Tanh(),
            torch.nn.Linear(hidden, 3),
        ).to(dtype)

    def forward(self, actions: torch.Tensor) -> torch.Tensor:
        return self.net(actions / self.bounds) * 0.01  # the net works in centimetres


def fit_payload_response(
    spec,
    *,
    mass: float = 0.02,
    poses: int = 8192,
    steps: int = 3000,
    fraction: float = 0.6,
    seed: int = 0,
    dtype=torch.float64,
) -> tuple[PayloadResponse, dict[str, float]]:
    """The payload calibration a lab makes once: the tip with and without a ``mass`` kg weight
    at ``poses`` random poses (actions uniform within ``fraction`` of the bounds; here solved
    on the truth robot, the stand-in for the physical one), and a :class:`PayloadResponse`
    fitted to the difference (Adam, batches of 1024, ``steps`` steps; an eighth of the poses
    held out). Returns the response and its held-out error (mm: median, 95th percentile, max)."""
    from ..rods.truth import truth_shape

    if poses < 16 or not mass > 0:
        raise ValueError(f"the payload calibration needs >= 16 poses and a positive mass, got {poses}, {mass}")
    gen = torch.Generator().manual_seed(10_000 + seed)
    bounds = torch.as_tensor(spec.action_bounds, dtype=torch.float64)
    actions = (torch.rand(poses, spec.n_actions, generator=gen, dtype=torch.float64) * 2 - 1) * fraction * bounds
    threads = torch.get_num_threads()
    with torch.no_grad():
        delta = (truth_shape(actions, spec, payload=mass).tip - truth_shape(actions, spec).tip).to(dtype)
    # numba's parallel solve sets the OpenMP pool it shares with torch to its own thread count:
    # left there, torch's ops run on more threads than it was given (a 2-core run of the lab
    # training slowed from 0.44 to 15-20 s per iteration beside another job)
    torch.set_num_threads(threads)
    actions = actions.to(dtype)
    torch.manual_seed(seed)
    response = PayloadResponse(spec, mass, dtype=dtype)
    n_val = max(poses // 8, 1)
    (x, y), (xv, yv) = (actions[n_val:], delta[n_val:]), (actions[:n_val], delta[:n_val])
    opt = torch.optim.Adam(response.parameters(), lr=3e-3)
    sched = cosine_schedule(opt, 3e-3, 1e-4, steps)
    for _ in range(steps):
        idx = torch.randint(0, x.shape[0], (min(1024, x.shape[0]),), generator=gen)
        loss = ((response(x[idx]) - y[idx]) * 100).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        err = (response(xv) - yv).norm(dim=-1) * 1e3
        size = yv.norm(dim=-1) * 1e3
    for p in response.parameters():
        p.requires_grad_(False)
    stats = {
        "median_mm": float(err.median()),
        "p95_mm": float(err.quantile(0.95)),
        "max_mm": float(err.max()),
        "effect_median_mm": float(size.median()),
        "effect_max_mm": float(size.max()),
    }
    log.info("payload response (%g g, %d poses): held-out error %s", mass * 1e3, poses, stats)
    return response, stats


# ---------------------------------------------------------------------------- the plant
class LabEpisodes:
    """``B`` episodes through the training plant; all state batch-first tensors."""

    def __init__(
        self,
        policy: ControlNODE,
        shape_model,
        cfg: LabTrainConfig,
        pool: torch.Tensor,
        gen: torch.Generator,
        batch: int,
        stagger: bool,
        obstacles=None,
        payload: PayloadResponse | None = None,
    ) -> None:
        """``obstacles(traj (n,), gen) -> (n, K, 6)``, when given, draws each new episode's
        packed obstacles (the obstacle training), given to the policy every period.
        ``payload``: the payload response (:func:`fit_payload_response`); each episode's
        payload is drawn in ``cfg.payload_range``."""
        self.policy, self.model, self.cfg, self.pool, self.gen = policy, shape_model, cfg, pool, gen
        self.payload = payload if cfg.payload_range[1] > 0 else None
        self.draw_obstacles = obstacles
        self.last_points: torch.Tensor | None = None
        spec = shape_model.spec
        self.dtype = dtype = shape_model.dtype
        self.bounds = torch.as_tensor(spec.action_bounds, dtype=dtype)
        self.tendon = spec.tendon_mask
        limits = [cfg.extension_speed, cfg.tendon_speed, cfg.tendon_speed] * spec.n_segments
        self.vmax = torch.tensor(limits, dtype=dtype) * cfg.dt
        self.batch = batch
        self.latency = cfg.latency if cfg.actuation else 0
        self.mixed = cfg.quasi_static_fraction > 0  # some episodes on the quasi-static plant
        self.law = None  # a residual policy's base law, one row per episode
        if policy.config.base_law != "none":
            from .controllers import JacobianPolicy

            self.law = JacobianPolicy(
                spec,
                shape_model,
                gain=policy.config.base_gain,
                compensate=True,
                dt=cfg.dt,
                servo_tau=cfg.tau_nominal,
                speed_limits=[cfg.extension_speed, cfg.tendon_speed, cfg.tendon_speed] * spec.n_segments,
                latency=self.latency,
            )
        self.state: dict[str, torch.Tensor] = {}
        self._reset(torch.ones(batch, dtype=torch.bool))
        if stagger:  # spread the episodes over their length so that resets do not come together
            self.state["t"] = torch.randint(0, cfg.episode_steps, (batch,), generator=gen)

    def _rand(self, *shape) -> torch.Tensor:
        return torch.rand(*shape, generator=self.gen, dtype=self.dtype)

    def _sag(self, rod: torch.Tensor, mass: torch.Tensor) -> torch.Tensor:
        """The payload's tip displacement (B, 3) at the rod's actions (zero without a model)."""
        if self.payload is None:
            return rod.new_zeros(rod.shape[0], 3)
        return mass * self.payload(rod)

    def _reset(self, mask: torch.Tensor) -> None:
        cfg, n = self.cfg, int(mask.sum())
        if n == 0:
            return
        q0 = (self._rand(n, self.bounds.shape[0]) * 2 - 1) * self.bounds * cfg.start_fraction
        traj = torch.randint(0, self.pool.shape[0], (n,), generator=self.gen)
        hold = torch.randint(cfg.hold_steps[0], cfg.hold_steps[1] + 1, (n,), generator=self.gen)
        lo, hi = cfg.tau_range
        tau = cfg.tau_nominal * (lo + (hi - lo) * self._rand(n, 1))
        play = cfg.backlash_range[0] + (cfg.backlash_range[1] - cfg.backlash_range[0]) * self._rand(n, 1)
        offset = torch.cat(
            (
                cfg.offset_xy * torch.randn(n, 2, generator=self.gen, dtype=self.dtype),
                -cfg.offset_sag * self._rand(n, 1),
            ),
            1,
        )
        mass = q0.new_zeros(n, 1)  # without a payload model no draw: the episodes' random stream is the first recipe's
        if self.payload is not None:
            lo_m, hi_m = cfg.payload_range
            mass = (lo_m + (hi_m - lo_m) * self._rand(n, 1)) / self.payload.mass
            if cfg.payload_zero_fraction > 0:
                mass = torch.where(self._rand(n, 1) < cfg.payload_zero_fraction, 0.0, mass)
        with torch.no_grad():
            shape = self.model(q0)
            sag = self._sag(q0, mass)
        new = {
            "q": q0,
            "rod": q0.clone(),
            "command": q0.clone(),
            "z": q0.new_zeros(n, self.policy.config.n_aug),
            "tau": tau,
            "play": play,
            "offset": offset,
            "traj": traj,
            "hold": hold,
            "t": torch.zeros(n, dtype=torch.long),
            "bias": offset.clone(),
            "tips": shape.tip.unsqueeze(0).repeat(self.latency + 1, 1, 1),  # model tip at the encoders, oldest first
            "true": (shape.tip + offset + sag).unsqueeze(0).repeat(self.latency + 1, 1, 1),  # true tip history
            "mass": mass,  # the payload over the response's mass
            "points": self.policy.points_input(shape.points),
        }
        if self.policy.config.plant_input:  # what the policy is told: (tau / dt, latency) of its plant
            lab = (cfg.tau_nominal / cfg.dt, float(self.latency)) if cfg.actuation else (0.0, 0.0)
            new["plant"] = torch.tensor(lab, dtype=self.dtype).repeat(n, 1)
        if self.mixed:
            qs = self._rand(n) < cfg.quasi_static_fraction
            new["qs"] = qs
            new["play"] = torch.where(qs.unsqueeze(1), 0.0, play)
            new["plant"] = torch.where(qs.unsqueeze(1), 0.0, new["plant"])
        if self.draw_obstacles is not None:
            new["obstacles"] = self.draw_obstacles(traj, self.gen)
        if self.law is not None:  # the band a reversal test would find, and the residual so far
            new["band"] = play * (1 + cfg.band_error * (2 * self._rand(n, 1) - 1))
            new["residual"] = torch.zeros_like(q0)
        if not self.state:
            self.state = new
        else:
            for k, v in new.items():
                old = self.state[k]
                if old.ndim == 3 and k in ("tips", "true"):
                    old = old.clone()
                    old[:, mask] = v
                else:
                    old = old.clone()
                    old[mask] = v
                self.state[k] = old
        if self.law is not None:  # the new episodes' law at rest, its rod centred, its frame the true tip
            st = self.state
            self.law.band_rows = st["band"].to(torch.float64)
            self.law.reset_rows(mask, st["q"], st["true"][-1], self.targets(1)[:, 0])

    def targets(self, extra: int) -> torch.Tensor:
        """``(B, extra, 3)`` targets from each episode's current period on (held first point,
        then the curve; the last point repeated past the end)."""
        st = self.state
        k = st["t"][:, None] + torch.arange(extra)[None] - st["hold"][:, None]
        k = k.clamp(0, self.pool.shape[1] - 1)
        return self.pool[st["traj"][:, None], k]

    def weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        st = self.state
        scored = st["t"] >= st["hold"]  # the motion is scored from its first period, as the tables score it
        w = torch.where(scored, 1.0, self.cfg.hold_weight)
        return w.to(self.dtype), scored

    def step(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One period; returns (true tip error vector (B, 3), command change (B, 3n), shape
        change (B, 3k), weights (B,)) and advances the episodes."""
        cfg, st, policy, B = self.cfg, self.state, self.policy, self.batch
        q = st["q"]
        with torch.no_grad():  # the observation: the model at the fresh encoders, the late frame
            obs_shape = self.model(q.detach())
            tip_model = obs_shape.tip
            rows = torch.arange(B)
            # the history's index of the frame: 0, the oldest (``latency`` periods old), or the newest
            fi = st["qs"].long() * self.latency if self.mixed else None
            late = st["true"][fi, rows] if self.mixed else st["true"][0]
            frame = late.detach() + cfg.obs_noise * torch.randn(B, 3, generator=self.gen, dtype=self.dtype)
            seen = (self._rand(B) >= cfg.frame_loss).to(self.dtype).unsqueeze(1)
            tips = torch.cat((st["tips"][1:], tip_model.unsqueeze(0)), 0)
            bias = torch.where(seen > 0, frame - (tips[fi, rows] if self.mixed else tips[0]), st["bias"])
        preview = self.targets(policy.config.horizon)
        law = None
        if self.law is not None:  # differentiated through, but for its Jacobian (a feature)
            law = self.law.act_rows(q, frame, seen.squeeze(1) > 0, preview)
        c, z = policy.step_lab(
            policy.points_input(obs_shape.points),
            tip_model,
            bias,
            seen,
            preview,
            q,
            st["command"],
            st["z"],
            st.get("obstacles"),
            st.get("plant"),
            **({} if law is None else {"law": law, "band": st["band"]}),
        )
        if cfg.actuation:
            alpha = 1.0 - torch.exp(-cfg.dt / st["tau"])
            q_new = q + torch.maximum(torch.minimum(alpha * (c - q), self.vmax), -self.vmax)
            if self.mixed:  # the quasi-static episodes reach the command (their play is 0)
                q_new = torch.where(st["qs"].unsqueeze(1), c, q_new)
            rod = tendon_play(st["rod"], q_new, st["play"], self.tendon)
            rod = torch.maximum(torch.minimum(rod, self.bounds), -self.bounds)
        else:
            q_new, rod = c, c
        shape = self.model(rod)
        offset = st["offset"] + cfg.offset_drift * torch.randn(B, 3, generator=self.gen, dtype=self.dtype)
        moved = offset + self._sag(rod, st["mass"])
        true_tip = shape.tip + moved
        frac = (shape.s / shape.s[:, -1:]).unsqueeze(-1)  # the offset grows along the body, as a payload's sag
        self.last_points = shape.points + frac * moved.unsqueeze(1)  # the true body (the obstacle loss)
        points = policy.points_input(shape.points)
        err = true_tip - preview[:, 0]
        dc = c - st["command"]
        if law is not None:  # a residual policy pays for changing its residual, not for the law's steps
            residual = c - law.to(c.dtype)
            dc = residual - st["residual"]
            st["residual"] = residual
        dp = points - st["points"]
        w, _ = self.weights()
        true_hist = torch.cat((st["true"][1:], true_tip.unsqueeze(0)), 0)
        st.update(
            q=q_new,
            rod=rod,
            command=c,
            z=z,
            bias=bias,
            tips=tips,
            true=true_hist,
            points=points,
            offset=offset,
            t=st["t"] + 1,
        )
        return err, dc, dp, w

    def detach(self) -> None:
        for k, v in self.state.items():
            if v.is_floating_point():
                self.state[k] = v.detach()
        if self.law is not None:
            self.law.detach_state()
        done = self.state["t"] >= self.state["hold"] + self.cfg.episode_steps
        self._reset(done)


def validate_lab(
    policy, shape_model, cfg: LabTrainConfig, val_pool: torch.Tensor, obstacles=None, on_step=None, payload=None
) -> float:
    """Mean tip RMSE (mm, over axes) of held-out closed-loop episodes, scored as the tables are.
    ``obstacles`` (the episodes' obstacle draw, see :class:`LabEpisodes`); ``on_step(episodes,
    scored)`` is called after every period (the obstacle training's clearance record)."""
    gen = torch.Generator().manual_seed(20_000 + cfg.seed)
    ep = LabEpisodes(
        policy,
        shape_model,
        replace(cfg, hold_steps=(50, 50)),
        val_pool,
        gen,
        val_pool.shape[0],
        False,
        obstacles=obstacles,
        payload=payload,
    )
    ep.state["traj"] = torch.arange(val_pool.shape[0])
    if obstacles is not None:  # the draw made at construction was for random curves: redraw for these
        ep.state["obstacles"] = obstacles(ep.state["traj"], gen)
    sq, count = torch.zeros(3, dtype=ep.dtype), 0
    with torch.no_grad():
        for _ in range(50 + cfg.episode_steps):
            _, scored = ep.weights()
            err, _, _, _ = ep.step()
            sq = sq + (err[scored] ** 2).sum(0)
            count += int(scored.sum())
            if on_step is not None:
                on_step(ep, scored)
    return float(torch.sqrt(sq / max(count, 1)).mean()) * 1e3


TRAILING_PLANT: dict[str, Any] = {
    "corner_fraction": 0.0,
    "pause_fraction": 0.0,
    "offset_drift": 0.0,
    "speed_range": (0.016, 0.063),
}
"""The training plant of :func:`plant_trailing` (``LabTrainConfig`` fields over the recipe's):
smooth curves, no corners and no stops, at the mean tip speeds of the 10 s tables (16-63 mm/s),
the episode's offset constant. What is left is the lag, the play, the late and noisy frame and
the payload, so a steady error along the path is the policy's, not the curve's."""


def plant_trailing(
    policy, shape_model, cfg: LabTrainConfig, *, payload: PayloadResponse | None = None
) -> dict[str, float]:
    """``policy`` on ``cfg``'s held-out episodes (:func:`validate_lab`'s, on the same curves
    and random streams), its tip error split along and across each target curve
    (:func:`~tdcr_lib.control.tracking.along_track_errors`, mm) with its RMSE (``rmse_mm``,
    mean over axes, as :func:`validate_lab` scores it). ``payload``: the payload response the
    episodes draw their loads through (``cfg.payload_range``; ``cfg.payload_zero_fraction`` 1
    for none). Where the training plant tells why a residual trails: run it and its
    :meth:`~tdcr_lib.control.control_node.ControlNODE.law_alone` on the same episodes."""
    from .tracking import along_track_errors

    length = cfg.episode_steps + cfg.model.horizon + 1
    kw = dict(dt=cfg.dt, speed_range=cfg.speed_range, corner_fraction=cfg.corner_fraction)
    kw.update(pause_fraction=cfg.pause_fraction, pause_steps=cfg.pause_steps)
    val_pool = target_curves(shape_model, cfg.n_val, length, gen=torch.Generator().manual_seed(30_000 + cfg.seed), **kw)
    policy.latency = cfg.latency if cfg.actuation else 0
    gen = torch.Generator().manual_seed(20_000 + cfg.seed)
    ep = LabEpisodes(
        policy, shape_model, replace(cfg, hold_steps=(50, 50)), val_pool, gen, val_pool.shape[0], False, payload=payload
    )
    ep.state["traj"] = torch.arange(val_pool.shape[0])
    errs, refs = [], []
    with torch.no_grad():
        for _ in range(50 + cfg.episode_steps):
            _, scored = ep.weights()
            goal = ep.targets(1)[:, 0]
            err, _, _, _ = ep.step()
            if bool(scored.all()):  # every episode holds 50 periods: all are scored together
                errs.append(err)
                refs.append(goal)
    if not errs:
        raise ValueError(f"no scored period: episode_steps must be >= 1, got {cfg.episode_steps}")
    err, ref = torch.stack(errs, 1).double(), torch.stack(refs, 1).double()  # (B, T, 3)
    out = along_track_errors((ref + err).numpy(), ref.numpy())
    out["rmse_mm"] = float(err.pow(2).mean((0, 1)).sqrt().mean()) * 1e3
    return out


def lab_loss_terms(
    cfg: LabTrainConfig, err: torch.Tensor, dc: torch.Tensor, dp: torch.Tensor, w: torch.Tensor
) -> torch.Tensor:
    """The lab loss of one period per episode ``(B,)`` (module doc)."""
    return cfg.alpha * w * err.pow(2).sum(-1) + cfg.beta * dc.pow(2).sum(-1) + cfg.gamma * dp.pow(2).sum(-1)


def optimiser_step(
    policy, opt, sched, loss: torch.Tensor, episodes: LabEpisodes, cfg: LabTrainConfig, it: int, name: str
) -> float:
    """Back-propagate ``loss`` through the chunk, step (gradient clipped) and continue the
    episodes; returns the loss, refusing a non-finite one."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
    opt.step()
    sched.step()
    episodes.detach()
    value = float(loss.detach())
    if not math.isfinite(value):
        raise FloatingPointError(f"{name} training diverged at iteration {it} (loss {value})")
    return value


@dataclass
class LabTraining:
    """What both lab-rig trainings (this module's and the obstacle policy's) set up the same
    way: the policy (seeded by ``cfg.seed``), the episode generator, the training and
    held-out target pools (``actions``: the action curves behind them, when asked for), the
    commit and the start time."""

    policy: ControlNODE
    gen: torch.Generator
    pool: torch.Tensor
    val_pool: torch.Tensor
    actions: tuple[torch.Tensor, torch.Tensor] | None
    commit: str
    t0: float
    payload: PayloadResponse | None = None
    payload_fit: dict[str, float] | None = None

    @classmethod
    def start(cls, shape_model, cfg: LabTrainConfig, *, with_actions: bool = False) -> LabTraining:
        freeze(shape_model)
        policy = ControlNODE(shape_model.spec, cfg.model, dtype=shape_model.dtype, seed=cfg.seed)
        policy.latency = cfg.latency if cfg.actuation else 0
        gen = torch.Generator().manual_seed(cfg.seed)
        commit, t0 = git_commit(), time.perf_counter()
        length = cfg.episode_steps + cfg.model.horizon + 1
        kw = dict(dt=cfg.dt, speed_range=cfg.speed_range, corner_fraction=cfg.corner_fraction)
        kw.update(pause_fraction=cfg.pause_fraction, pause_steps=cfg.pause_steps)
        if with_actions:
            kw["return_actions"] = True
        pool = target_curves(shape_model, cfg.n_pool, length, gen=gen, **kw)
        val_pool = target_curves(
            shape_model, cfg.n_val, length, gen=torch.Generator().manual_seed(30_000 + cfg.seed), **kw
        )
        actions = (pool[1], val_pool[1]) if with_actions else None
        if with_actions:
            pool, val_pool = pool[0], val_pool[0]
        payload = payload_fit = None
        if cfg.payload_range[1] > 0:
            payload, payload_fit = fit_payload_response(
                shape_model.spec,
                mass=cfg.payload_range[1],
                poses=cfg.payload_poses,
                steps=3000 if cfg.payload_poses >= 4096 else 300,
                seed=cfg.seed,
                dtype=shape_model.dtype,
            )
        log.info(
            "target pools: %d train, %d validation curves of %d periods (%.1f s)",
            cfg.n_pool,
            cfg.n_val,
            length,
            time.perf_counter() - t0,
        )
        return cls(policy, gen, pool, val_pool, actions, commit, t0, payload, payload_fit)

    def run(
        self,
        episodes: LabEpisodes,
        cfg: LabTrainConfig,
        history: dict[str, Any],
        *,
        name: str,
        period_loss,
        validate,
        evaluate_first: bool = False,
        progress: bool = True,
    ) -> tuple[float, dict | None]:
        """The training loop: each iteration sums ``period_loss(episodes)`` (``(B,)``, one
        period each) over ``cfg.rollout`` periods, takes one clipped Adam step on a cosine
        schedule and continues the episodes; every ``cfg.eval_every`` iterations (and the
        last, and with ``evaluate_first`` the first) ``validate() -> (score, message)`` is
        recorded and logged. Returns ``(best score, its state_dict)``."""
        policy = self.policy
        opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
        sched = cosine_schedule(opt, cfg.lr, cfg.lr_final, cfg.iterations)
        best, best_state, window = math.inf, None, []
        bar = tqdm(range(1, cfg.iterations + 1), desc=f"Control-NODE ({name})", disable=not progress, leave=False)
        for it in bar:
            loss = torch.zeros((), dtype=episodes.dtype)
            for _ in range(cfg.rollout):
                loss = loss + period_loss(episodes).mean()
            window.append(optimiser_step(policy, opt, sched, loss, episodes, cfg, it, f"{name} Control-NODE"))
            if it % cfg.eval_every == 0 or it == cfg.iterations or (evaluate_first and it == 1):
                val, message = validate()
                if record_evaluation(history, it, window, val, self.t0, bar) < best:
                    best, best_state = val, copy.deepcopy(policy.state_dict())
                window = []
                log.info("it %d: loss %.5f, %s", it, history["loss"][-1], message)
        bar.close()
        return best, best_state


def train_lab_control_node(
    shape_model, config: LabTrainConfig | None = None, *, progress: bool = True, checkpoint=None
) -> tuple[ControlNODE, dict[str, Any]]:
    """Train the lab Control-NODE through the frozen ``shape_model`` (module doc); returns
    ``(policy, history)``; the weights with the best validation RMSE are kept."""
    cfg = config or LabTrainConfig()
    run = LabTraining.start(shape_model, cfg)
    policy = run.policy
    episodes = LabEpisodes(
        policy, shape_model, cfg, run.pool, run.gen, cfg.batch_size, stagger=True, payload=run.payload
    )
    history: dict[str, Any] = {"iteration": [], "loss": [], "val_tip_error_mm": [], "seconds": []}

    def validate():
        val = validate_lab(policy, shape_model, cfg, run.val_pool, payload=run.payload)
        return val, f"validation RMSE {val:.3f} mm"

    def period_loss(ep):
        terms = lab_loss_terms(cfg, *ep.step())
        if cfg.residual_weight > 0:  # the residual's size (a base-law policy)
            terms = terms + cfg.residual_weight * ep.state["residual"].pow(2).sum(-1)
        return terms

    best, best_state = run.run(
        episodes,
        cfg,
        history,
        name="lab",
        period_loss=period_loss,
        validate=validate,
        evaluate_first=cfg.model.base_law != "none",  # the untrained residual policy is its law: a row to beat
        progress=progress,
    )
    extra = {
        "latency": policy.latency,
        "validation": "mean tip RMSE over axes (mm), held-out episodes through the training plant",
        **({"payload_response": run.payload_fit} if run.payload_fit is not None else {}),
    }
    finish_training(
        policy,
        history,
        best,
        best_state,
        run.t0,
        cfg,
        shape_model,
        checkpoint,
        run.commit,
        extra=extra,
    )
    return policy, history
