"""The obstacle-aware Control-NODE (``ControlNODEConfig(variant="obstacle")``): the lab
policy plus a differentiable whole-body clearance term in eq. 13, trained MPC-style through
the frozen Shape-NODE and the lab actuation of :mod:`tdcr_lib.control.control_lab`.

**Inputs.** Everything the lab policy sees, plus, for each of its ``k`` body points, how far
the nearest obstacle is inside ``clearance_far`` (35 mm) and the direction away from it scaled
by the same (``clearance_input="proximity"``,
:meth:`~tdcr_lib.control.control_node.ControlNODE.clearance_features`), computed from the obstacles
of :attr:`Observation.obstacles` (a lab measures them once). Because the obstacle enters
as geometry relative to the body, not as an identity, one policy serves spheres and
vertical posts anywhere in the region it was trained on. The inputs are exactly zero when
nothing is within 35 mm, so in a free workspace the policy is the lab policy's network with
fine-tuned weights, not one that also reads a constant from columns the fine-tuning changed:
the first encoding (the clamped clearance itself, 2.5 for "nothing near"; the file shipped at
commit 86d6d1d) tracked the circle and the square with no obstacle at 0.617 and 0.605 mm
against the lab policy's 0.468 and 0.457 (:func:`~tdcr_lib.experiments.obstacle_study.run_free`,
lab regime, 5 runs), 1.32x.

**The clearance term.** On the true body after each period (the Shape-NODE's backbone at
the rod's actions, moved by the episode's tip offset in proportion to arc length), with
``c_i`` the clearance of backbone point ``i`` (body radius included, negative inside)::

    L_clear = sum_i s * [w_clear softplus((m - c_i) / s) + w_contact softplus((m_c - c_i) / s)]

a soft hinge: zero gradient far away, a slope of ``w_clear`` per metre of intrusion into
the margin ``m``, steepening by ``w_contact`` inside ``m_c < m`` (near contact), smooth over
``s``. It is added to the lab loss (tip, command change and
shape change terms, :mod:`tdcr_lib.control.control_lab`).

**The paper's term**, for comparison (``clearance_term="paper"``), is its binary
``100 * torch.lt(||o - p(S)||^2, 0.01)`` on the backbone points (mean over the points):
a step function of the shape, whose gradient with respect to the policy's weights is
exactly zero wherever it is defined, so a policy trained with it learns nothing from it
(:func:`paper_obstacle_term`; a test checks the zero gradient). As written it also fires
within 10 cm of the obstacle's centre (``||.||^2 < 0.01 m^2``), not the 1 cm the text
says; its public code compares a distance with 0.01 (1 cm).

**Episodes.** The lab training's episodes (smooth and cornered target curves at the lab's
speeds, a hold from a random start, truncated BPTT through the randomised actuation), each
with one obstacle with probability ``obstacle_fraction``: a sphere, or with probability
``cylinder_fraction`` a vertical post from the base plane, placed *on the body* that
generated the episode's target curve at a random period and arc fraction, shifted
sideways by up to its radius plus the body radius, so that the natural motion would hit
it; a draw whose reference passes within ``reference_clearance`` of the obstacle is
replaced (up to ``tries`` times, then the episode has none). A ``through_fraction`` of the
obstacles sit on the reference instead, so that the policy learns to keep clear before it
tracks. That is the documented region: obstacles that meet the body of a reachable reference between ``arc_range`` of
its length, radii within ``sphere_radius`` / ``cylinder_radius``.

**Start.** The weights start from the shipped lab policy (``init="lab"``), its first layer
widened by zero columns for the clearance inputs: at iteration 0 the policy is the lab
policy exactly, and the training teaches it to avoid without relearning to track.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import torch

from ..robots.obstacles import signed_distance
from .control_lab import (
    LabEpisodes,
    LabTrainConfig,
    LabTraining,
    lab_loss_terms,
    lab_policy_config,
    validate_lab,
)
from .control_node import ControlNODE, ControlNODEConfig, finish_training

__all__ = [
    "ObstacleTrainConfig",
    "train_obstacle_control_node",
    "obstacle_policy_config",
    "paper_obstacle_term",
    "clearance_loss",
    "clearance_penalty",
    "widen_from",
    "CLEARANCE_TERMS",
    "HINGE_FIELDS",
]

log = logging.getLogger("tdcr_lib.control.control_obstacle")

CLEARANCE_TERMS = {
    "hinge": "the differentiable soft hinge on every backbone point's clearance (ours)",
    "paper": "the paper's binary 100 * lt(||o - p||^2, 0.01) (zero gradient)",
    "none": "no obstacle term (the same episodes, tracking loss only)",
}

HINGE_FIELDS = ("clear_weight", "margin", "softness", "contact_weight", "contact_margin")
"""The :class:`ObstacleTrainConfig` fields only the hinge reads: a training with the paper's term
or none never does (its validation scores clearance at a fixed 5 mm), so they do not change it."""


OBSTACLE_FAR = 0.035
"""m, the shipped obstacle policy's ``clearance_far``: the proximity inputs start 35 mm from an
obstacle. Picked among four candidate trainings (50 or 35 mm, ``clear_weight`` 30 or 10) on
obstacle positions that no table of notebook 04 uses: at either weight it tracked better than
the 50 mm one (the numbers are in issue 12's notes; the candidates were not kept)."""


def obstacle_policy_config(**overrides: Any) -> ControlNODEConfig:
    """The obstacle variant's architecture: the lab policy's, with the proximity inputs."""
    return lab_policy_config(
        **{"variant": "obstacle", "clearance_input": "proximity", "clearance_far": OBSTACLE_FAR, **overrides}
    )


def paper_obstacle_term(points: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """The paper's obstacle term, ``100 * lt(||o - p||^2, 0.01)`` averaged over the backbone
    points ``(B, N, 3)`` for obstacle centres ``(B, 3)``: ``(B,)``. Piecewise constant in
    ``points``: its gradient is zero."""
    d2 = (centres.unsqueeze(1) - points).pow(2).sum(-1)
    return (100.0 * torch.lt(d2, 0.01).to(points.dtype)).mean(-1)


def clearance_loss(
    points: torch.Tensor, obstacles: torch.Tensor, body_radius: float, *, margin: float, softness: float
) -> torch.Tensor:
    """``sum_i s softplus((m - c_i) / s)`` over the backbone points ``(B, N, 3)`` for packed
    ``obstacles (B, K, 6)``: ``(B,)`` (m)."""
    c = signed_distance(points, obstacles).amin(-1) - body_radius
    return (softness * torch.nn.functional.softplus((margin - c) / softness)).sum(-1)


def clearance_penalty(cfg: ObstacleTrainConfig, points: torch.Tensor, obstacles: torch.Tensor, body_radius: float):
    """The weighted clearance term of eq. 13 (module doc): the margin's hinge times
    ``clear_weight`` plus, with ``contact_weight``, the hinge at ``contact_margin``: ``(B,)``."""
    out = cfg.clear_weight * clearance_loss(points, obstacles, body_radius, margin=cfg.margin, softness=cfg.softness)
    if cfg.contact_weight > 0:
        out = out + cfg.contact_weight * clearance_loss(
            points, obstacles, body_radius, margin=cfg.contact_margin, softness=cfg.softness
        )
    return out


@dataclass(frozen=True)
class ObstacleTrainConfig(LabTrainConfig):
    """The obstacle policy's training: the lab recipe (every field of :class:`LabTrainConfig`)
    and the obstacle terms below."""

    iterations: int = 2000
    """Fine-tuning from the lab policy (``init``): it tracks already. A first run of 1200 at
    lr 2e-4 still improved its validation score at the end (3.0, from 12 at the start)."""
    lr: float = 3e-4
    """Below the lab training's 5e-4: a fine-tuning that should not forget the tracking."""
    clearance_term: str = "hinge"
    """One of :data:`CLEARANCE_TERMS`."""
    clear_weight: float = 5.0
    """``w_clear`` (per metre of intrusion, summed over the backbone points): 5 mm into the
    margin at one point costs as much as a 2.2 mm tip error in the 5000 |e|^2 term, at three
    points as much as 3.9 mm. Picked on
    obstacle positions no table of notebook 04 uses (:func:`~tdcr_lib.experiments.obstacle_study.selection_set`,
    ``python -m tdcr_lib obstacle-selection``). On the third lab recipe's fine-tune: 5 against the
    earlier 10 tracked at 0.489 against 0.506 mm (mean RMSE; worst ratio to the obstacle-free
    policy 1.30 against 1.39) at the same least clearance (10.1 mm, 0 collisions); through an
    obstacle on the reference both collide (-14 and -13 mm, 10 and 9 steps; neither keeps clear:
    :class:`~tdcr_lib.control.safety.ClearanceFilter`); with ``obstacle_fraction`` 0.5 instead it
    tracked at 0.514 mm. On the second recipe's, 10 against 30: 0.498 against 0.550 mm at the same
    clearance (issue 12's notes), with :data:`OBSTACLE_FAR`."""
    paper_weight: float = 1.0
    """Weight of the paper's term when ``clearance_term="paper"`` (its own factor 100 inside)."""
    margin: float = 0.010
    """m, the clearance below which the hinge acts: 5 mm of target plus 5 mm for the model's
    error on the body and the servo and camera effects it cannot see."""
    softness: float = 0.002
    """m, the hinge's smoothing width."""
    contact_weight: float = 0.0
    """``w_contact``: the hinge's extra slope (per metre, per backbone point) inside
    ``contact_margin``, added to ``w_clear``'s. The margin's hinge alone is a trade with the
    tracking term, and with an obstacle on the reference that trade ends inside it: the tip
    error ``d`` costs ``alpha d^2``, so the tip stops where ``2 alpha d`` equals the hinge's
    slope times the points it acts on, a few mm from the centre (``w_clear`` 30: d ~ 6 mm, inside
    an 8 mm sphere and the 9 mm body). Keeping clear wins once the slope near contact exceeds
    ``2 alpha (r + body radius + contact_margin)`` for the largest radius trained on,
    ``2 * 5000 * 0.028`` = 280 per metre. That is the optimum; the training does not reach it:
    with ``clear_weight`` 10 and ``contact_weight`` 1000 or 400 the held-out tip RMSE was 4.5 and
    2.6 mm after 1000 iterations (1.2 mm without), and the 13-14 of 94 held-out episodes
    through their obstacle still collided (issue 12's notes). Off by default."""
    contact_margin: float = 0.005
    """m, the clearance below which ``contact_weight`` acts (the targets' 5 mm)."""
    obstacle_fraction: float = 0.75
    """Share of episodes with an obstacle (the rest keep the free-workspace tracking)."""
    cylinder_fraction: float = 0.3
    """Share of the obstacles that are vertical posts (the rest spheres)."""
    sphere_radius: tuple[float, float] = (0.006, 0.014)
    cylinder_radius: tuple[float, float] = (0.005, 0.010)
    arc_range: tuple[float, float] = (0.25, 0.85)
    """Where along the generating body (fraction of its length) an obstacle is placed."""
    reference_clearance: float = 0.010
    """m, the least clearance the episode's reference tip keeps from its obstacle (body radius
    included): a reference that the tip can follow without touching it."""
    tries: int = 4
    through_fraction: float = 0.15
    """Share of the obstacles put *on* the reference instead (a sphere centred on the target tip
    at a random period): no tip can both track and keep clear there, and these episodes teach
    that clearance comes first. A first shipped version without them tracked straight through
    such an obstacle (notebook 04, section 9)."""
    eval_every: int = 100
    # the target speeds (5-140 mm/s), the payload model and the pauses are the lab recipe's (its
    # third version, from which the policy is fine-tuned): a fine-tuning on the first recipe's
    # speeds (5-70 mm/s) and constant 0-15 mm sag, as the obstacle policy at 7cdf74f was, tracked
    # the square with no obstacle at 1.15x the lab policy (README, obstacle avoidance)
    init: str = "lab"
    """``"lab"``: start from the shipped lab policy (:func:`widen_from`); ``"scratch"``: seeded init."""
    model: ControlNODEConfig = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.model is None:
            object.__setattr__(self, "model", obstacle_policy_config())
        super().__post_init__()
        if self.model.variant != "obstacle":
            raise ValueError(f"the obstacle training needs an obstacle-variant policy, got {self.model.variant!r}")
        if self.clearance_term not in CLEARANCE_TERMS:
            raise ValueError(f"clearance_term must be one of {sorted(CLEARANCE_TERMS)}, got {self.clearance_term!r}")
        if self.init not in ("lab", "scratch"):
            raise ValueError(f"init must be 'lab' or 'scratch', got {self.init!r}")
        if not (
            self.margin > 0
            and self.softness > 0
            and 0 <= self.obstacle_fraction <= 1
            and self.contact_weight >= 0
            and 0 <= self.contact_margin <= self.margin
        ):
            raise ValueError(
                f"bad obstacle terms: margin {self.margin}, softness {self.softness}, "
                f"obstacle_fraction {self.obstacle_fraction}, contact_weight {self.contact_weight}, "
                f"contact_margin {self.contact_margin} (needs 0 <= contact_margin <= margin)"
            )


def widen_from(policy: ControlNODE, lab_policy: ControlNODE) -> None:
    """Copy ``lab_policy``'s weights into the obstacle ``policy``: the first layer's extra
    input columns (the clearance inputs, after the prior steps and before the plant input of a
    policy told its plant) are zero, so the two act alike until trained."""
    if policy.config.plant_input != lab_policy.config.plant_input:
        raise ValueError(
            f"cannot widen a policy with plant_input={lab_policy.config.plant_input} into one with "
            f"plant_input={policy.config.plant_input}: both must take the plant input or neither"
        )
    src, dst = lab_policy.state_dict(), policy.state_dict()
    w = dst["layers.0.weight"]
    n_lab = src["layers.0.weight"].shape[1]
    if src.keys() != dst.keys() or w.shape[1] <= n_lab or w.shape[0] != src["layers.0.weight"].shape[0]:
        raise ValueError(
            f"cannot widen a policy with first layer {tuple(src['layers.0.weight'].shape)} "
            f"into one with {tuple(w.shape)}"
        )
    tail = 2 if policy.config.plant_input else 0  # the plant input's columns stay last
    new = {k: v.clone().to(w.dtype) for k, v in src.items()}
    first = torch.zeros_like(w)
    first[:, : n_lab - tail] = src["layers.0.weight"][:, : n_lab - tail]
    if tail:
        first[:, -tail:] = src["layers.0.weight"][:, -tail:]
    new["layers.0.weight"] = first
    policy.load_state_dict(new)


class ObstacleDraw:
    """Draws each new episode's obstacle (module doc): ``draw(traj (n,), gen) -> (n, 1, 6)``."""

    FAR = 10.0
    """m: where "no obstacle" is put (beyond any clearance input's range)."""

    def __init__(self, shape_model, cfg: ObstacleTrainConfig, pool: torch.Tensor, actions: torch.Tensor) -> None:
        self.model, self.cfg, self.pool, self.actions = shape_model, cfg, pool, actions
        self.br = shape_model.spec.body_radius

    def __call__(self, traj: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        cfg, n = self.cfg, traj.shape[0]
        dt = self.pool.dtype
        rand = lambda *s: torch.rand(*s, generator=gen, dtype=dt)  # noqa: E731
        rows = torch.zeros(n, 6, dtype=dt)
        rows[:, 0], rows[:, 4] = self.FAR, 0.01
        done = rand(n) >= cfg.obstacle_fraction  # these episodes keep the free workspace
        for _ in range(cfg.tries):
            j = torch.randint(0, cfg.episode_steps, (n,), generator=gen)
            with torch.no_grad():
                body = self.model(self.actions[traj, j]).points  # (n, N, 3)
            n_pts = body.shape[1]
            u = cfg.arc_range[0] + (cfg.arc_range[1] - cfg.arc_range[0]) * rand(n)
            i = (u * (n_pts - 1)).round().long().clamp(1, n_pts - 2)
            ar = torch.arange(n)
            p = body[ar, i]
            t = body[ar, i + 1] - body[ar, i - 1]
            t = t / t.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            v = torch.randn(n, 3, generator=gen, dtype=dt)
            v = v - (v * t).sum(-1, keepdim=True) * t
            v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            cyl = rand(n) < cfg.cylinder_fraction
            r_s = cfg.sphere_radius[0] + (cfg.sphere_radius[1] - cfg.sphere_radius[0]) * rand(n)
            r_c = cfg.cylinder_radius[0] + (cfg.cylinder_radius[1] - cfg.cylinder_radius[0]) * rand(n)
            r = torch.where(cyl, r_c, r_s)
            c = p + (rand(n) * (r + self.br)).unsqueeze(-1) * v
            top = c[:, 2] + (-0.01 + 0.03 * rand(n))
            cand = torch.stack(
                (
                    c[:, 0],
                    c[:, 1],
                    torch.where(cyl, torch.zeros_like(top), c[:, 2]),
                    torch.where(cyl, top, c[:, 2]),
                    r,
                    cyl.to(dt),
                ),
                1,
            )
            ref_clear = signed_distance(self.pool[traj], cand.unsqueeze(1)).amin((1, 2)) - self.br
            ok = (~done) & (ref_clear >= cfg.reference_clearance) & (cyl.logical_not() | (top > 0.02))
            rows[ok] = cand[ok]
            done = done | ok
        # a share on the reference itself: a sphere centred on the target at a random period
        through = rand(n) < cfg.through_fraction * cfg.obstacle_fraction
        if bool(through.any()):
            k = torch.randint(10, cfg.episode_steps, (n,), generator=gen)  # along the curve, past its start
            g = self.pool[traj, k]
            r_s = cfg.sphere_radius[0] + (cfg.sphere_radius[1] - cfg.sphere_radius[0]) * rand(n)
            on = torch.stack((g[:, 0], g[:, 1], g[:, 2], g[:, 2], r_s, torch.zeros_like(r_s)), 1)
            rows[through] = on[through]
        return rows.unsqueeze(1)


def train_obstacle_control_node(
    shape_model,
    config: ObstacleTrainConfig | None = None,
    *,
    init_policy: ControlNODE | None = None,
    progress: bool = True,
    checkpoint=None,
) -> tuple[ControlNODE, dict[str, Any]]:
    """Train the obstacle Control-NODE through the frozen ``shape_model`` (module doc);
    ``init_policy`` is the lab policy to start from (``config.init == "lab"``; default the
    shipped one). Returns ``(policy, history)``; the weights with the best validation score
    (tip RMSE in mm plus the mean shortfall of the episodes' least clearance below 5 mm, in
    mm, over the scored periods after the hold, as the tables score a run) are kept."""
    cfg = config or ObstacleTrainConfig()
    run = LabTraining.start(shape_model, cfg, with_actions=True)
    policy = run.policy
    if cfg.init == "lab":
        if init_policy is None:
            from ..pretrained import load_pretrained

            init_policy = load_pretrained("control_node", n_segments=shape_model.spec.n_segments, variant="lab")
        widen_from(policy, init_policy)
    draw = ObstacleDraw(shape_model, cfg, run.pool, run.actions[0])
    val_draw = ObstacleDraw(shape_model, cfg, run.val_pool, run.actions[1])
    episodes = LabEpisodes(
        policy, shape_model, cfg, run.pool, run.gen, cfg.batch_size, stagger=True, obstacles=draw, payload=run.payload
    )
    br = shape_model.spec.body_radius
    history: dict[str, Any] = {
        "iteration": [],
        "loss": [],
        "val_tip_error_mm": [],
        "seconds": [],
        "val_rmse_mm": [],
        "val_min_clearance_mm": [],
        "val_colliding_episodes": [],
        "val_shortfall_mm": [],
    }

    def period_loss(ep: LabEpisodes) -> torch.Tensor:
        terms = lab_loss_terms(cfg, *ep.step())
        obst = ep.state["obstacles"]
        if cfg.clearance_term == "hinge":
            terms = terms + clearance_penalty(cfg, ep.last_points, obst, br)
        elif cfg.clearance_term == "paper":
            terms = terms + cfg.paper_weight * paper_obstacle_term(ep.last_points, obst[:, 0, :3])
        return terms

    def validate():
        least = torch.full((cfg.n_val,), math.inf, dtype=shape_model.dtype)

        def record(ep, scored):  # the scored periods only, as track() scores a run
            c = signed_distance(ep.last_points, ep.state["obstacles"]).amin((1, 2)) - br
            least.copy_(torch.where(scored, torch.minimum(least, c), least))

        rmse = validate_lab(
            policy, shape_model, cfg, run.val_pool, obstacles=val_draw, on_step=record, payload=run.payload
        )
        has = torch.isfinite(least) & (least < 1.0)  # episodes with an obstacle
        shortfall = float((0.005 - least[has]).clamp_min(0).mean()) * 1e3 if bool(has.any()) else 0.0
        history["val_rmse_mm"].append(rmse)
        history["val_min_clearance_mm"].append(float(least[has].min()) * 1e3 if bool(has.any()) else math.nan)
        history["val_colliding_episodes"].append(int((least[has] < 0).sum()))
        history["val_shortfall_mm"].append(shortfall)
        return rmse + shortfall, (
            f"validation RMSE {rmse:.3f} mm, least clearance {history['val_min_clearance_mm'][-1]:.1f} mm, "
            f"{history['val_colliding_episodes'][-1]} of {int(has.sum())} colliding"
        )

    best, best_state = run.run(
        episodes,
        cfg,
        history,
        name="obstacle",
        period_loss=period_loss,
        validate=validate,
        evaluate_first=True,
        progress=progress,
    )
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
        extra={
            "latency": policy.latency,
            # the policy it was fine-tuned from: a sweep retrains it when that policy changes
            "init_policy_sha256": (
                getattr(init_policy, "checkpoint_metadata", {}).get("weights_sha256", "untracked")
                if init_policy is not None
                else "none"
            ),
            **({"payload_response": run.payload_fit} if run.payload_fit is not None else {}),
            "validation": "tip RMSE (mm) + mean shortfall of each episode's least clearance below 5 mm "
            "(mm), held-out obstacle episodes through the training plant",
            "obstacle_history": {
                k: list(history[k])
                for k in ("val_rmse_mm", "val_min_clearance_mm", "val_colliding_episodes", "val_shortfall_mm")
            },
        },
    )
    return policy, history
