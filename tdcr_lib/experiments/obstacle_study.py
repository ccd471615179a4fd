"""Notebook 04's experiments (obstacle avoidance), so that the notebook reads as the study: the
scenarios' check, the paper's obstacle term probed for a gradient, the classical whole-body
baseline tuned, every row run on every scenario (lab and paper regime, moved obstacles, an
obstacle on the reference), the figures, the targets and which approach wins where.

The rows (:data:`ROWS`): (a) the lab Control-NODE without obstacle input, (b) the obstacle
policy trained with the paper's term, (c) the one trained with our clearance term, (d) the
compensated Jacobian with null-space avoidance, (e) the lab policy (a) behind the Shape-NODE
clearance filter (:class:`~tdcr_lib.control.safety.ClearanceFilter`: a tip controller made
whole-body safe by a constraint, the classical safety-filter baseline), (f) the clearance
policy (c) behind the same filter, and the compensated Jacobian alone. Lengths in the tables
are millimetres.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..control import trajectories as tr
from ..control.control_obstacle import clearance_loss, paper_obstacle_term
from ..control.controllers import identify_servo_lag
from ..control.tracking import track
from ..report import markdown_table
from ..robots.obstacles import Sphere, pack
from ..robots.sim import SimRobot
from . import plots, study

__all__ = [
    "FREE",
    "PAPER_TERM",
    "CLEARANCE",
    "AVOIDING",
    "SAFE_FREE",
    "SAFE",
    "ROWS",
    "make_sim",
    "check_scenarios",
    "probe_paper_term",
    "plot_training",
    "tune_baseline",
    "controller_rows",
    "run_scenarios",
    "write_obstacle_table",
    "run_moved",
    "run_free",
    "run_through",
    "plot_backbones",
    "plot_clearance",
    "plot_twin_view",
    "plot_through",
    "study_targets",
    "wins",
    "selection_set",
    "free_bodies",
    "place_obstacle",
]

FREE = "(a) Control-NODE (lab), no obstacle input"
PAPER_TERM = "(b) Control-NODE, paper's term"
CLEARANCE = "(c) Control-NODE, clearance term (ours)"
AVOIDING = "(d) " + study.AVOIDING
SAFE_FREE = "(e) Control-NODE (lab) + clearance filter"
SAFE = "(f) Control-NODE, clearance term + clearance filter (ours)"
ROWS = (FREE, PAPER_TERM, CLEARANCE, AVOIDING, SAFE_FREE, SAFE)
_COLOURS = {
    FREE: "tab:gray",
    PAPER_TERM: "tab:orange",
    CLEARANCE: "tab:blue",
    AVOIDING: "tab:purple",
    SAFE_FREE: "tab:olive",
    SAFE: "tab:cyan",
}


def make_sim(spec, regime, obstacles=()) -> Callable[[int, int], SimRobot]:
    """``make_robot(batch, seed)``: the truth robot in ``regime`` among ``obstacles``."""
    return lambda batch, seed: SimRobot(spec, regime=regime, batch=batch, seed=seed, obstacles=obstacles)


def check_scenarios(spec, scenarios: Mapping, refs: Mapping, min_clearance: float = 0.02, log=print) -> None:
    """Each scenario's reference must keep ``min_clearance`` (m) from its obstacle (the body
    can collide, the tip's path never does); one line per scenario."""
    for name, (traj, obst) in scenarios.items():
        ref_clear = min(float(o.distance(refs[traj]).min()) for o in obst) - spec.body_radius
        log(f"{study.SCENARIO_NAMES[name]:24s} {traj:7s} {obst[0]}  reference clearance {ref_clear * 1e3:.0f} mm")
        if ref_clear <= min_clearance:
            raise ValueError(f"scenario {name}: its reference passes {ref_clear * 1e3:.1f} mm from the obstacle")


def probe_paper_term(shape_node, policy, seed: int, n: int = 64) -> tuple[float, bool, float]:
    """One lab step of ``policy`` from ``n`` random states toward a sphere next to the body:
    the paper's binary obstacle term (its value and whether it is attached to the autograd
    graph) and the gradient norm of our clearance term over the policy's weights."""
    q = (torch.rand(n, 9, generator=torch.Generator().manual_seed(seed), dtype=shape_node.dtype) * 2 - 1) * 0.3
    q = q * policy.bounds
    shape = shape_node(q)
    obst = pack([Sphere((0.01, -0.02, 0.07), 0.01)], n, dtype=shape_node.dtype)
    tip = shape.tip
    c, _ = policy.step_lab(
        policy.points_input(shape.points),
        tip,
        torch.zeros_like(tip),
        torch.ones(n, 1, dtype=tip.dtype),
        tip.unsqueeze(1).repeat(1, 5, 1),
        q,
        q,
        torch.zeros(n, 8, dtype=tip.dtype),
        obst,
    )
    body = shape_node(c).points
    paper = paper_obstacle_term(body, obst[:, 0, :3]).mean()
    hinge = clearance_loss(body, obst, shape_node.spec.body_radius, margin=0.010, softness=0.002).mean()
    grads = torch.autograd.grad(hinge, list(policy.parameters()))
    return float(paper), paper.grad_fn is not None, float(torch.cat([g.flatten() for g in grads]).norm())


def plot_training(shipped: Mapping[str, Any], *, path: str | Path | None = None):
    """The shipped obstacle policies' validation record: tip RMSE, clearance shortfall and
    colliding episodes against the iteration (``shipped["hinge"]``, ``shipped["paper"]``)."""
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
    for t, p in shipped.items():
        h, oh = p.checkpoint_metadata["history"], p.checkpoint_metadata["obstacle_history"]
        label = {"hinge": "clearance term (ours)", "paper": "paper's binary term"}.get(t, t)
        ax[0].plot(h["iteration"], oh["val_rmse_mm"], label=label)
        ax[1].plot(h["iteration"], oh["val_shortfall_mm"], label=label)
        ax[2].plot(h["iteration"], oh["val_colliding_episodes"], label=label)
    ylabels = (
        "validation tip RMSE (mm)",
        "mean clearance shortfall\nbelow 5 mm (mm)",
        "colliding episodes\n(of ~96 with an obstacle)",
    )
    for a, y in zip(ax, ylabels):
        a.set_xlabel("iteration")
        a.set_ylabel(y)
        a.grid(alpha=0.3)
    ax[0].legend()
    fig.suptitle("The shipped obstacle policies' training (held-out episodes through the training plant)")
    return plots.save_figure(fig, path, 110, rect=(0, 0, 1, 0.93))


def tune_baseline(
    spec, shape_node, regime, helix: np.ndarray, *, gains: Sequence[float], n_runs: int, seed: int, avoid: bool = True
) -> tuple[float, float, float | None, str]:
    """The classical whole-body baseline tuned as a lab would: the compensated Jacobian's tip
    gain on the obstacle-free helix, then the null-space gain ``k_o`` on the same helix with
    a 10 mm sphere at the middle of the backbone half way round (``avoid=False``: the tip
    gain only). Returns ``(servo lag, tip gain, k_o, markdown of the k_o grid)``."""
    tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
    tip_gain, _ = study.tune_gain(
        lambda g: study.classical_controller(study.COMPENSATED, spec, shape_node, gain=g, regime=regime, servo_tau=tau),
        helix,
        make_sim(spec, regime),
        gains,
        spec=spec,
        n_runs=n_runs,
        seed=seed + 100,
    )
    if not avoid:
        return tau, tip_gain, None, f"tip gain K = {tip_gain:g} (helix)"
    free = study.classical_controller(study.COMPENSATED, spec, shape_node, gain=tip_gain, regime=regime, servo_tau=tau)
    run = track(free, SimRobot(spec, regime=regime, seed=seed + 7), helix, settle=50)
    mid = run.shapes[0, run.shapes.shape[1] // 2]
    tune_obst = (Sphere(tuple(np.round(mid[mid.shape[0] // 2], 3)), 0.010),)
    k_o, cells = study.tune_avoidance(
        lambda g: study.avoiding_controller(
            spec, shape_node, gain=tip_gain, avoid_gain=g, regime=regime, servo_tau=tau
        ),
        helix,
        make_sim(spec, regime, tune_obst),
        spec=spec,
        n_runs=n_runs,
        seed=seed + 100,
        obstacles=tune_obst,
    )
    md = (
        f"tip gain K = {tip_gain:g} (helix); tuning obstacle {tune_obst[0]}\n\n"
        "| k_o | mean RMSE | min clearance | collision steps |\n|---|---|---|---|\n"
        + "\n".join(
            f"| {f'**{g:g}**' if g == k_o else f'{g:g}'} | {c.mean_rmse:.3f} | {c.min_clearance:.1f} | {c.collisions} |"
            for g, c in cells.items()
        )
    )
    return tau, tip_gain, k_o, md


def _policy(spec, engine, regime, variant: str, path: str | Path | None = None, servo_tau: float | None = None):
    """The shipped Control-NODE ``variant`` (or the checkpoint at ``path``), acting through the
    Shape-NODE ``engine`` with ``regime``'s camera latency (a policy told its plant, also the
    servo lag ``servo_tau`` identified on ``regime``'s robot: identified here when not given)."""
    from ..learning.checkpoint import load_checkpoint
    from ..pretrained import load_pretrained, model_from_checkpoint

    if path is None:
        p = load_pretrained("control_node", n_segments=spec.n_segments, variant=variant)
    else:
        p = model_from_checkpoint(load_checkpoint(path, "control_node"), path=path)
    return study.attach_policy(p, engine, regime, servo_tau=servo_tau)


def controller_rows(spec, shape_node, regime, *, tau: float, gain: float, k_o: float) -> dict[str, Any]:
    """The table's rows (:data:`ROWS` and the compensated Jacobian alone) for ``regime``."""
    from ..control.safety import ClearanceFilter

    engine = shape_node.inference_engine()

    def policy(variant):
        return _policy(spec, engine, regime, variant, servo_tau=tau)

    return {
        FREE: policy("lab"),
        PAPER_TERM: policy("obstacle_paper"),
        CLEARANCE: policy("obstacle"),
        AVOIDING: study.avoiding_controller(spec, shape_node, gain=gain, avoid_gain=k_o, regime=regime, servo_tau=tau),
        SAFE_FREE: ClearanceFilter(policy("lab"), engine, spec),
        SAFE: ClearanceFilter(policy("obstacle"), engine, spec),
        study.COMPENSATED: study.classical_controller(
            study.COMPENSATED, spec, shape_node, gain=gain, regime=regime, servo_tau=tau
        ),
    }


def run_scenarios(
    spec, rows: Callable[[], Mapping], scenarios: Mapping, refs: Mapping, regime, *, n_runs: int, seed: int
) -> dict[str, Any]:
    """Every row (``rows()`` builds them fresh per scenario) on each scenario's trajectory among
    its obstacles; no run starts in collision (refused otherwise)."""
    evs = {}
    for name, (traj, obst) in scenarios.items():
        evs[name] = study.evaluate(
            rows(),
            {traj: refs[traj]},
            make_sim(spec, regime, obst),
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            progress=False,
            obstacles=obst,
        )
        ev = evs[name]
        starts = {c: ev.cell(c, traj).start_collisions for c in ev.controllers}
        if any(starts.values()):
            raise RuntimeError(f"scenario {name}: runs started in collision {starts}")
    return evs


def write_obstacle_table(evs: Mapping, folder: str | Path, stem: str, title: str, names=None, **csv_extra) -> str:
    """``stem.md`` (title and :func:`~tdcr_lib.experiments.study.obstacle_table`) and, with
    ``csv_extra`` columns, ``stem.csv``; returns the table."""
    table = study.obstacle_table(evs, **({"names": names} if names else {}))
    (Path(folder) / f"{stem}.md").write_text(f"# {title}\n\n" + table)
    if csv_extra:
        study.obstacle_csv(evs, Path(folder) / f"{stem}.csv", **csv_extra)
    return table


def run_moved(
    spec,
    rows: Callable[[], Mapping],
    scenarios: Mapping,
    refs: Mapping,
    regime,
    *,
    n_moved: int,
    n_runs: int,
    seed: int,
    log=print,
) -> tuple[dict[str, Any], dict[str, str]]:
    """Rows (a), (c), (d), (e), (f) with each scenario's obstacle moved to ``n_moved`` positions no table
    used (:func:`~tdcr_lib.experiments.study.moved_obstacles`, drawn from ``seed`` + 4).
    Returns the evaluations and their display names."""
    rng = np.random.default_rng(seed + 4)
    evs = {}
    for name, (traj, obst) in scenarios.items():
        for j in range(n_moved):
            moved = study.moved_obstacles(obst, rng)
            r = rows()
            evs[f"{name}_moved{j + 1}"] = study.evaluate(
                {k: r[k] for k in (FREE, CLEARANCE, AVOIDING, SAFE_FREE, SAFE)},
                {traj: refs[traj]},
                make_sim(spec, regime, moved),
                spec=spec,
                n_runs=n_runs,
                seed=seed + 1 + j,
                progress=False,
                obstacles=moved,
            )
            log(f"{name}_moved{j + 1}: {moved[0]}")
    names = {k: study.SCENARIO_NAMES[k.rsplit("_moved", 1)[0]] + f", moved {k[-1]}" for k in evs}
    return evs, names


def run_free(spec, rows: Mapping, refs: Mapping, regime, *, n_runs: int, seed: int) -> tuple[Any, str]:
    """Every row of ``rows`` on ``refs`` with **no obstacle**: what the obstacle training costs
    the tracking where there is nothing to avoid (the lab policy's row beside it). Returns the
    evaluation and a markdown table: per trajectory each row's mean RMSE and its ratio to the
    obstacle-free lab policy's."""
    ev = study.evaluate(
        dict(rows), dict(refs), make_sim(spec, regime), spec=spec, n_runs=n_runs, seed=seed, progress=False
    )
    table = markdown_table(
        ["trajectory (no obstacle)"] + [f"{c}: mean RMSE (x {FREE[:3]})" for c in ev.controllers],
        [
            [study.TRAJECTORY_NAMES.get(t, t)]
            + [
                f"{ev.cell(c, t).mean_rmse:.3f} ({ev.cell(c, t).mean_rmse / ev.cell(FREE, t).mean_rmse:.2f})"
                for c in ev.controllers
            ]
            for t in ev.trajectories
        ],
    )
    return ev, table


def run_through(spec, rows: Mapping, reference: np.ndarray, obstacles, regime, *, seed: int, log=print) -> dict:
    """Rows (a), (c), (d), (e), (f) on ``reference`` with ``obstacles`` on it (no path keeps clear),
    one run each."""
    out = {}
    for c in (FREE, CLEARANCE, AVOIDING, SAFE_FREE, SAFE):
        out[c] = track(rows[c], SimRobot(spec, regime=regime, seed=seed, obstacles=obstacles), reference, settle=50)
        m = out[c].metrics
        log(
            f"{c}: min clearance {m['min_clearance']:.1f} mm, collision steps {int(m['collisions'])}, "
            f"RMSE {np.mean([m['rmse_' + a] for a in 'xyz']):.2f} mm"
        )
    return out


def plot_backbones(evs: Mapping, scenarios: Mapping, row: str = CLEARANCE, *, path: str | Path | None = None):
    """Per scenario, ``row``'s backbone over time (dark to light), the reference and the obstacle."""
    fig = plt.figure(figsize=(15, 4.2))
    cmap = plt.get_cmap("viridis")
    for k, (name, (traj, obst)) in enumerate(scenarios.items()):
        ax = fig.add_subplot(1, len(scenarios), k + 1, projection="3d")
        res = evs[name].cell(row, traj).results[0]
        T = res.shapes.shape[1]
        for j in range(0, T, max(1, T // 25)):
            pts = res.shapes[0, j] * 1e3
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=cmap(j / T), lw=1.0)
        ax.scatter(*(res.targets.T * 1e3), color="red", s=3)
        for o in obst:
            plots.draw_obstacle(ax, o)
        ax.set_title(f"({'abcdefgh'[k]}) {study.SCENARIO_NAMES[name]}", fontsize=9)
        ax.set_xlim(-70, 70)
        ax.set_ylim(-70, 70)
        ax.set_zlim(0, 140)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(18, -60)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
    fig.suptitle(
        "Obstacle Control-NODE (clearance term), lab regime: backbone over time (dark to light), reference "
        "(red), obstacle to scale (green)",
        fontsize=10,
    )
    return plots.save_figure(fig, path, 110)


def plot_clearance(evs: Mapping, scenarios: Mapping, dt: float, *, path: str | Path | None = None):
    """Per scenario, the least body clearance over time of rows (a)-(f), run 1."""
    fig, ax = plt.subplots(1, len(scenarios), figsize=(15, 3.2), sharey=True, squeeze=False)
    ax = ax[0]
    for k, (name, (traj, _obst)) in enumerate(scenarios.items()):
        for c in ROWS:
            res = evs[name].cell(c, traj).results[0]
            t = np.arange(res.clearance.shape[1]) * dt
            ax[k].plot(t, res.clearance[0] * 1e3, color=_COLOURS[c], label=c[:3], lw=1.2)
        ax[k].axhline(0, color="k", lw=0.8)
        ax[k].axhline(5, color="k", lw=0.8, ls="--")
        ax[k].set_title(study.SCENARIO_NAMES[name], fontsize=9)
        ax[k].set_xlabel("time (s)")
        ax[k].grid(alpha=0.3)
    ax[0].set_ylabel("least body clearance (mm)")
    fig.legend(*ax[0].get_legend_handles_labels(), loc="center right", fontsize=8)
    fig.suptitle(
        "Clearance over time, run 1 of each scenario (below 0: collision; dashed: the 5 mm target)", fontsize=10
    )
    return plots.save_figure(fig, path, 110, rect=(0, 0, 0.96, 1))


def plot_twin_view(spec, scenario: tuple, result, label: str, *, path: str | Path | None = None):
    """The twin's camera frame half way through ``result`` (a run of ``scenario``), the
    obstacle drawn in the scene."""
    from ..robots.sim import TwinRobot

    _, obst = scenario
    with TwinRobot(spec, obstacles=obst) as twin:
        seen = twin.reset(torch.as_tensor(result.actions[0, result.actions.shape[1] // 2]).unsqueeze(0))
        frame = twin.last_frame
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.imshow(frame[..., ::-1])  # the camera's BGR frame, shown as RGB
    ax.set_axis_off()
    ax.set_title(f"twin camera, {label}: tip {'detected' if seen.tip is not None else 'not detected'}", fontsize=9)
    return plots.save_figure(fig, path, 100)


def plot_through(runs: Mapping, dt: float, *, title: str, path: str | Path | None = None):
    """Least body clearance and tip error over time of each run in ``runs``."""
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.3))
    for c, res in runs.items():
        t = np.arange(res.tips.shape[1]) * dt
        ax[0].plot(t, res.clearance[0] * 1e3, color=_COLOURS.get(c), label=c[:3])
        ax[1].plot(t, np.linalg.norm(res.tips[0] - res.targets, axis=1) * 1e3, color=_COLOURS.get(c), label=c[:3])
    ax[0].axhline(0, color="k", lw=0.8)
    ax[0].set_ylabel("least body clearance (mm)")
    ax[1].set_ylabel("tip error (mm)")
    for a in ax:
        a.set_xlabel("time (s)")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return plots.save_figure(fig, path, 110)


def _cells(evs: Mapping, c: str):
    return [ev.cell(c, ev.trajectories[0]) for ev in evs.values()]


def study_targets(ev_lab: Mapping, ev_moved: Mapping, shipped_hinge, through: Mapping | None = None) -> study.Targets:
    """The issue's targets, each with its number: the clearance policy in the lab regime (no
    collision, 5 mm of clearance, RMSE at most 1.5x the obstacle-free policy's; the same at
    unseen positions), against the null-space Jacobian (clearance matched, tracking beaten),
    the paper's term still colliding, the training time and, given :func:`run_through`'s
    runs, whether the clearance policy keeps clear of an obstacle on its reference (no collision
    step: clearance before tracking), alone and behind the clearance filter."""
    targets = study.Targets()
    lab_c = _cells(ev_lab, CLEARANCE)
    worst = min(cl.min_clearance for cl in lab_c)
    targets.check(
        "clearance policy, lab regime: 0 collision steps in every scenario and run",
        f"{sum(cl.collisions for cl in lab_c)} steps",
        all(cl.collisions == 0 for cl in lab_c),
    )
    targets.check("... min clearance >= 5 mm", f"{worst:.1f} mm", worst >= 5.0)
    ratios = [c.mean_rmse / a.mean_rmse for c, a in zip(lab_c, _cells(ev_lab, FREE))]
    targets.check(
        "... RMSE <= 1.5x the obstacle-free policy on the same trajectory",
        ", ".join(f"{r:.2f}" for r in ratios),
        max(ratios) <= 1.5,
    )
    moved_c = _cells(ev_moved, CLEARANCE)
    worst_m = min(cl.min_clearance for cl in moved_c)
    targets.check(
        "unseen positions: 0 collision steps, min clearance >= 5 mm",
        f"{sum(cl.collisions for cl in moved_c)} steps, {worst_m:.1f} mm",
        all(cl.collisions == 0 for cl in moved_c) and worst_m >= 5.0,
    )
    ratios_m = [c.mean_rmse / a.mean_rmse for c, a in zip(moved_c, _cells(ev_moved, FREE))]
    targets.check(
        "unseen positions: RMSE <= 1.5x the obstacle-free policy",
        ", ".join(f"{r:.2f}" for r in ratios_m),
        max(ratios_m) <= 1.5,
    )
    lab_d = _cells(ev_lab, AVOIDING)
    clear_c, clear_d = np.mean([c.min_clearance for c in lab_c]), np.mean([c.min_clearance for c in lab_d])
    rmse_c, rmse_d = np.mean([c.mean_rmse for c in lab_c]), np.mean([c.mean_rmse for c in lab_d])
    targets.check(
        "clearance policy vs null-space Jacobian: clearance at least matched (mean of the scenarios' least clearance)",
        f"{clear_c:.1f} vs {clear_d:.1f} mm",
        clear_c >= clear_d,
    )
    targets.check(
        "... and tracking beaten (mean RMSE over the scenarios)", f"{rmse_c:.4f} vs {rmse_d:.4f} mm", rmse_c < rmse_d
    )
    paper_coll = sum(cl.collisions for cl in _cells(ev_lab, PAPER_TERM))
    targets.check(
        "the paper's term: the policy trained with it keeps colliding", f"{paper_coll} collision steps", paper_coll > 0
    )
    train_min = shipped_hinge.checkpoint_metadata["metrics"]["seconds_total"] / 60
    targets.check(
        "training at most 45 min on 2 cores (the shipped file's record)", f"{train_min:.1f} min", train_min <= 45
    )
    if through is not None:
        for row, what in ((CLEARANCE, "the clearance policy alone"), (SAFE, "the clearance policy + filter")):
            m = through[row].metrics
            targets.check(
                f"reference through the obstacle: {what} keeps clear (0 collision steps)",
                f"least clearance {m['min_clearance']:.1f} mm, {int(m['collisions'])} collision steps",
                int(m["collisions"]) == 0,
            )
    return targets


def wins(ev_lab: Mapping, ev_paper: Mapping) -> str:
    """Markdown: per lab scenario, whether the clearance policy or the null-space Jacobian
    tracks better (and their clearance and collisions); the same over the paper regime."""
    lines = []
    for n, ev in ev_lab.items():
        t = ev.trajectories[0]
        c, d = ev.cell(CLEARANCE, t), ev.cell(AVOIDING, t)
        win = "the clearance policy" if c.mean_rmse < d.mean_rmse else "the null-space Jacobian"
        lines.append(
            f"* {study.SCENARIO_NAMES[n]}: tracking won by {win} ({c.mean_rmse:.3f} vs {d.mean_rmse:.3f} mm); "
            f"least clearance {c.min_clearance:.1f} vs {d.min_clearance:.1f} mm; collision steps {c.collisions} vs "
            f"{d.collisions}"
        )
    if all(SAFE in ev.controllers and SAFE_FREE in ev.controllers for ev in ev_lab.values()):
        e, f, c = _cells(ev_lab, SAFE_FREE), _cells(ev_lab, SAFE), _cells(ev_lab, CLEARANCE)
        e_rmse, f_rmse, c_rmse = (np.mean([x.mean_rmse for x in cells]) for cells in (e, f, c))
        why = (
            " (the filter holds the body off the obstacle; the tip policy does not know why)" if e_rmse > c_rmse else ""
        )
        lines.append(
            f"* the clearance filter: behind it the tip-only lab policy (e) has {sum(x.collisions for x in e)} "
            f"collision steps (least clearance {min(x.min_clearance for x in e):.1f} mm) and tracks at "
            f"{e_rmse:.3f} mm mean RMSE, {'worse' if e_rmse > c_rmse else 'better'} than the clearance policy (c) "
            f"at {c_rmse:.3f} mm{why}; "
            f"behind the filter the clearance policy (f) tracks at {f_rmse:.3f} mm "
            f"({sum(x.collisions for x in f)} collision steps)"
        )
    pc = [
        (n, ev.cell(CLEARANCE, ev.trajectories[0]), ev.cell(AVOIDING, ev.trajectories[0])) for n, ev in ev_paper.items()
    ]
    if all(d.mean_rmse < c.mean_rmse for _, c, d in pc):
        hit_c = [study.SCENARIO_NAMES[n] for n, c, _ in pc if c.collisions]
        hit_d = [study.SCENARIO_NAMES[n] for n, _, d in pc if d.collisions]
        clear = (
            "; ".join(
                f"{who} collides {'in ' + ', '.join(hit) if hit else 'nowhere'}"
                for who, hit in (("the clearance policy", hit_c), ("the Jacobian", hit_d))
            )
            if hit_c or hit_d
            else "both keep clear"
        )
        lines.append(
            f"* paper regime: the null-space Jacobian wins every scenario on tracking (mean RMSE "
            f"{np.mean([d.mean_rmse for _, _, d in pc]):.3f} vs {np.mean([c.mean_rmse for _, c, _ in pc]):.3f} mm for "
            f"the lab-trained clearance policy, which expects servos that lag); {clear} ("
            f"{sum(c.collisions for _, c, _ in pc)} and {sum(d.collisions for _, _, d in pc)} collision steps)"
        )
    else:
        lines.append(
            "* paper regime: "
            + "; ".join(f"{study.SCENARIO_NAMES[n]} {c.mean_rmse:.3f} vs {d.mean_rmse:.3f} mm" for n, c, d in pc)
        )
    return (
        "**Which approach wins where** (lab regime unless said; clearance policy vs null-space Jacobian)\n\n"
        + "\n".join(lines)
    )


def selection_set(spec, shape_node, regime, checkpoints: Sequence[str | Path], *, paper=None, log=print) -> str:
    """How the shipped obstacle recipe was picked, on obstacles no table uses: each candidate
    checkpoint (``"shipped"``: the shipped obstacle policy) beside the lab policy on 3 new positions per
    scenario (:func:`~tdcr_lib.experiments.study.moved_obstacles` from ``rng(77)``, run seeds
    100+, 3 runs each), and on the circle through an 8 mm sphere at 240 degrees (3 runs, seeds
    200+). The same positions again in the paper regime (``paper``, default
    :meth:`Regime.paper`; 200 samples a period, as notebook 04's paper-regime tables): a policy
    fine-tuned for lagging servos can overshoot into an obstacle on a robot without lag, which
    the lab positions alone do not show (the ``w_c`` = 5 file, chosen on them, collides above the
    circle's sphere in notebook 04's paper regime). Returns a markdown table: mean RMSE over the
    positions, the worst and the mean ratio to the lab policy, the least clearance, the collision
    steps, the through-obstacle runs' least clearance and collision steps, and the paper regime's
    least clearance and collision steps. ``python -m tdcr_lib obstacle-selection`` runs it."""
    from ..robots.regime import Regime

    paper = Regime.paper() if paper is None else paper
    engine = shape_node.inference_engine()
    # the lags a policy told its plant is told, identified once per regime (not once per run)
    tau_lab, tau_paper = (identify_servo_lag(SimRobot(spec, regime=r))["tau"] for r in (regime, paper))
    refs = study.trajectories_at(10.0, regime.dt)
    paper_refs = {t: tr.TRAJECTORIES[t](200) for t in tr.TRAJECTORIES}
    ang = 4 * np.pi / 3
    on = (Sphere((0.05 * np.cos(ang), 0.05 * np.sin(ang), tr.DEFAULT_HEIGHT), 0.008),)

    def run(policies, in_regime, traj, ref, moved, j):  # 3 runs among the moved obstacles
        return study.evaluate(
            policies,
            {traj: ref},
            make_sim(spec, in_regime, moved),
            spec=spec,
            n_runs=3,
            seed=100 + j,
            progress=False,
            obstacles=moved,
        )

    rows = []
    for name in checkpoints:

        def make(name=name, in_regime=regime, tau=tau_lab):
            path = None if name == "shipped" else name
            return _policy(spec, engine, in_regime, "obstacle", path, servo_tau=tau)

        rng = np.random.default_rng(77)
        ratios, clears, colls, rmse, paper_clears, paper_colls = [], [], 0, [], [], 0
        for traj, obst in study.obstacle_scenarios().values():
            for j in range(3):
                moved = study.moved_obstacles(obst, rng)
                on_paper = run(
                    {"cand": make(in_regime=paper, tau=tau_paper)}, paper, traj, paper_refs[traj], moved, j
                ).cell("cand", traj)
                paper_clears.append(on_paper.min_clearance)
                paper_colls += on_paper.collisions
                ev = run(
                    {"free": _policy(spec, engine, regime, "lab", servo_tau=tau_lab), "cand": make()},
                    regime,
                    traj,
                    refs[traj],
                    moved,
                    j,
                )
                a, c = ev.cell("free", traj), ev.cell("cand", traj)
                ratios.append(c.mean_rmse / a.mean_rmse)
                clears.append(c.min_clearance)
                colls += c.collisions
                rmse.append(c.mean_rmse)
        through = []
        for k in range(3):
            pol = make()
            m = track(pol, SimRobot(spec, regime=regime, seed=200 + k, obstacles=on), refs["circle"], settle=50).metrics
            through.append(f"{m['min_clearance']:.1f} / {int(m['collisions'])}")
        rows.append(
            [str(name), f"{np.mean(rmse):.3f}", f"{max(ratios):.2f}", f"{np.mean(ratios):.2f}", f"{min(clears):.1f}"]
            + [str(colls), ", ".join(through), f"{min(paper_clears):.1f} / {paper_colls}"]
        )
        log(f"{name}: {rows[-1][1:]}")
    return markdown_table(
        [
            "candidate",
            "mean RMSE (mm)",
            "worst ratio to lab policy",
            "mean ratio",
            "least clearance (mm)",
            "collision steps",
            "through a sphere: least clearance (mm) / collision steps",
            "paper regime: least clearance (mm) / collision steps",
        ],
        rows,
    )


def free_bodies(
    spec, shape_node, regime, scenarios: Mapping, refs: Mapping, *, n_runs=(1, 5), seed: int = 0
) -> dict[str, np.ndarray]:
    """Per scenario, the true backbone points ``(R, T, N, 3)`` (m) of the obstacle-free lab
    policy (row (a)) on its trajectory among its obstacles, run by :func:`run_scenarios` with
    each count of ``n_runs`` (the notebook's fast and full sizes), the runs stacked:
    the bodies :func:`place_obstacle` places the scenarios' obstacles on."""
    engine = shape_node.inference_engine()
    stacks: dict[str, list[np.ndarray]] = {name: [] for name in scenarios}
    for n in n_runs:
        evs = run_scenarios(
            spec, lambda: {FREE: _policy(spec, engine, regime, "lab")}, scenarios, refs, regime, n_runs=n, seed=seed
        )
        for name, ev in evs.items():
            stacks[name].append(np.concatenate([r.shapes for r in ev.cell(FREE, ev.trajectories[0]).results]))
    return {name: np.concatenate(s) for name, s in stacks.items()}


def _translated(obstacle, v: np.ndarray):
    if not callable(getattr(obstacle, "moved", None)):
        raise TypeError(f"place_obstacle: not an obstacle: {obstacle!r}")
    return obstacle.moved(v)  # a post stands on its base: its top moves, its foot stays


def place_obstacle(
    obstacle,
    bodies: np.ndarray,
    reference: np.ndarray,
    body_radius: float,
    *,
    depth: float = 0.004,
    ref_clearance: float = 0.025,
    base_clearance: float = 0.010,
    reach: float = 0.02,
    step: float = 0.001,
) -> tuple[Any, np.ndarray, np.ndarray]:
    """The smallest move of ``obstacle`` (on a grid of ``step`` m, at most ``reach`` m; ties by
    grid order) that puts it into every run of ``bodies (R, T, N, 3)`` by at least ``depth`` m
    (each run's least body clearance at most ``-depth``) while the ``reference (T, 3)`` keeps
    ``ref_clearance`` m from its surface and the body's radius, and the body's first point
    (the robot's fixed base, which no command moves) ``base_clearance`` m: an obstacle that the
    body of the controller that made ``bodies`` hits in every run, that a tip on the reference
    never does, and that a body making room can keep the 10 mm margin of the clearance term and
    the clearance filter from (a post 21 mm from the axis, nearer the base, let no command keep
    it: behind the filter the clearance policy tracked at 6.5 mm). Returns the moved obstacle,
    the move (m) and the runs' least clearances (m). Raises ``ValueError`` where no move within
    ``reach`` does it."""
    bodies = np.asarray(bodies, dtype=np.float64)
    if bodies.ndim != 4 or bodies.shape[-1] != 3:
        raise ValueError(f"bodies must be (R, T, N, 3), got {bodies.shape}")
    if not np.isfinite(bodies).all():
        raise ValueError("bodies contain NaN or inf")
    if not (depth >= 0 and ref_clearance >= 0 and base_clearance >= 0 and reach > 0 and step > 0):
        raise ValueError(
            f"depth, ref_clearance, base_clearance >= 0 and reach, step > 0, got {depth}, {ref_clearance}, "
            f"{base_clearance}, {reach}, {step}"
        )
    base = bodies[:, :, 0].reshape(-1, 3)
    k = int(np.floor(reach / step + 1e-9))
    g = np.arange(-k, k + 1) * step
    moves = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    norm = np.linalg.norm(moves, axis=1)
    keep = norm <= reach + 1e-12
    moves, norm = moves[keep], norm[keep]
    for i in np.argsort(norm, kind="stable"):
        moved = _translated(obstacle, moves[i])
        if float(moved.distance(reference).min()) - body_radius < ref_clearance:
            continue
        if float(moved.distance(base).min()) - body_radius < base_clearance:
            continue
        runs = (moved.distance(bodies) - body_radius).min(axis=(1, 2))
        if runs.max() <= -depth:
            return moved, moves[i], runs
    raise ValueError(
        f"no move of {obstacle} within {reach * 1e3:.0f} mm puts it {depth * 1e3:.0f} mm into every run "
        f"while the reference keeps {ref_clearance * 1e3:.0f} mm and the base {base_clearance * 1e3:.0f} mm"
    )
