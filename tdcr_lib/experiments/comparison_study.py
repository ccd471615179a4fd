"""Notebook 06's runs and pictures, so that the notebook reads as the comparison study:
:mod:`~tdcr_lib.experiments.comparison` scores models and formats its tables; this module
checks the sweep's checkpoints, runs every policy in the three tracking settings, draws the
study's figures and records its targets.

The three settings (:func:`settings`): the lab regime at notebook 03's headline 10 s period,
the *hard* lab setting (5 s, the fastest of notebook 03's speed sweep, with 30 % of the
camera frames lost) and the paper regime. Lengths in mm.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..control import trajectories as tr
from ..control.controllers import identify_backlash, identify_servo_lag
from ..learning.checkpoint import CheckpointError, load_checkpoint
from ..learning.data import load_dataset
from ..report import markdown_table, repo_root
from ..robots.regime import Regime
from ..rods.spec import RobotSpec
from . import comparison as cmp
from . import plots, study
from .control_study import BACKLASH_INVERSE, INVERSE_ROWS, OFFSET_INVERSE
from .sweep import (
    POLICY_ITERATIONS,
    STUDY_SEEDS,
    STUDY_SHAPE_ITERATIONS,
    TRACKING_SHAPE_ITERATIONS,
    comparison_jobs,
    job_is_done,
)

__all__ = [
    "SHIPPED_LAB",
    "tracking_jobs",
    "closed_loop",
    "open_loop",
    "require_sweep",
    "models_table",
    "shipped_rmse",
    "point_rmse_payload",
    "settings",
    "run_tracking",
    "ordering",
    "study_targets",
    "inverse_text",
    "sweep_cost",
    "same_policy_gap",
    "plot_training",
    "plot_bent_shape",
    "plot_growth",
    "plot_square_bars",
]

SHIPPED_LAB = "Control-NODE (lab), shipped"
"""The row of the shipped lab policy (its full budget) beside the study's policies."""


def closed_loop(m: str) -> str:
    """The row name of the policy trained through shape model ``m``."""
    return f"Control-NODE via {cmp.MODEL_NAMES[m]}"


def open_loop(m: str) -> str:
    """The row name of the paper's open-loop ``J+`` on shape model ``m``."""
    return f"open-loop J+ ({cmp.MODEL_NAMES[m]})"


def _row(key: str) -> str:
    """A :data:`~tdcr_lib.experiments.comparison.PAPER_ORDER` key as our row: the closed loop
    through that model, or the open loop on the Shape-NODE."""
    return open_loop("node") if key == "open_loop" else closed_loop(key)


def tracking_jobs(seeds: Iterable[int] = STUDY_SEEDS) -> list:
    """The comparison's tracking arm for ``seeds``: the policies (3000 iterations) and the
    10k-iteration 3-segment shape models they train through, in the sweep's order."""
    jobs = comparison_jobs(seeds=seeds)
    policies = [j for j in jobs if j.kind == "policy"]
    needed = {n for j in policies for n in j.needs}
    return [j for j in jobs if j.name in needed or j.kind == "policy"]


def require_sweep(models: str | Path | None = None, jobs: Sequence | None = None) -> list:
    """The sweep's jobs (default: the study's, :func:`~tdcr_lib.experiments.sweep.comparison_jobs`),
    refusing (naming them) any whose checkpoint is missing or stale."""
    folder = Path(models) if models else repo_root() / "data" / "models"
    jobs = comparison_jobs() if jobs is None else list(jobs)
    missing = [j.name for j in jobs if job_is_done(j, folder)[1] != "done"]
    if missing:
        raise CheckpointError(f"study checkpoints missing or stale (run `python -m tdcr_lib sweep`): {missing}")
    return jobs


def models_table(nets: Mapping[str, Any]) -> str:
    """Markdown: each shape model's weight count and its (seed 0, 3 segments) training time."""
    rows = [
        [
            cmp.MODEL_NAMES[m],
            f"{sum(p.numel() for p in net.parameters()):,}",
            f"{net.checkpoint_metadata['metrics']['seconds_total'] / 60:.1f} min, {STUDY_SHAPE_ITERATIONS} iterations",
        ]
        for m, net in nets.items()
    ]
    return markdown_table(["model", "weights", "training (3 seg, seed 0)"], rows)


def shipped_rmse(
    models: Iterable[str], segments: Iterable[int] = (3, 4), seeds: Iterable[int] = STUDY_SEEDS
) -> dict[tuple[str, int], list[float]]:
    """Point RMSE (mm) of the 10k-iteration models on the held-out test sets, per ``(model,
    segments)`` a value per seed of ``seeds`` that is trained (seed 0: the shipped models; on 3
    segments seeds 1-2 too, the models the comparison's policies train through); a model not
    trained at 10k is left out (``python -m tdcr_lib sweep --budget paper`` trains it)."""
    out: dict[tuple[str, int], list[float]] = {}
    for k in segments:
        test = load_dataset(repo_root() / "data" / "eval" / f"shape_test_{k}seg.npz", RobotSpec.paper(k))
        for m in models:
            for seed in seeds:
                try:
                    net = cmp.load_study_model(m, k, seed, budget="paper")
                except CheckpointError:
                    continue
                with torch.no_grad():
                    pred = net(test.actions_tensor(dtype=next(net.parameters()).dtype))
                out.setdefault((m, k), []).append(cmp.point_rmse(pred.points, torch.as_tensor(test.points)))
    return out


def point_rmse_payload(sets: Mapping[str, Any], summary: Mapping, models: Iterable[str]) -> str:
    """Markdown: the 20 g sag alone, and each model's error at 0 g and at 20 g beside the
    quadrature sum of its 0 g error and the sag (what an error that ignores the payload gives)."""
    sag = cmp.point_rmse(
        torch.as_tensor(sets["payload_20g_3seg"].points), torch.as_tensor(sets["payload_0g_3seg"].points)
    )
    rows = [
        [
            cmp.MODEL_NAMES[m],
            summary[(m, 3, "payload_0g")][0],
            summary[(m, 3, "payload_20g")][0],
            float(np.hypot(summary[(m, 3, "payload_0g")][0], sag)),
        ]
        for m in models
    ]
    return f"The 20 g sag alone: point RMSE {sag:.2f} mm between the truth at 20 g and at 0 g.\n\n" + markdown_table(
        ["model", "0 g", "20 g (measured)", "sqrt(0 g^2 + sag^2)"], rows, 2
    )


def settings(
    *,
    lab_period: float,
    hard_period: float,
    hard_loss: float,
    trajectories: Sequence[str],
    unseen: Sequence[str],
    paper_trajectories: Sequence[str],
    n_points: int,
    dt: float = 0.1,
) -> dict[str, tuple]:
    """The tracking settings: name -> ``(regime, references, tuning helix, label)``."""

    def lab_refs(period):
        n = int(round(period / dt))
        return {**study.trajectories_at(period, dt, trajectories), **{u: tr.UNSEEN[u](n) for u in unseen}}

    return {
        "lab": (
            Regime.lab(),
            lab_refs(lab_period),
            tr.helix(int(round(lab_period / dt))),
            f"lab, {lab_period:.0f} s",
        ),
        "lab_hard": (
            Regime.lab(frame_loss=hard_loss),
            lab_refs(hard_period),
            tr.helix(int(round(hard_period / dt))),
            f"lab, {hard_period:.0f} s, {hard_loss:.0%} frames lost",
        ),
        "paper": (
            Regime.paper(),
            {n: tr.TRAJECTORIES[n](n_points) for n in paper_trajectories},
            tr.helix(n_points),
            f"paper, {n_points} points",
        ),
    }


def _seed_evaluations(
    seeds: Sequence[int],
    regime,
    refs: Mapping[str, np.ndarray],
    sim,
    *,
    spec: RobotSpec,
    n_runs: int,
    seed: int,
    models: str | Path | None = None,
    servo_tau: float | None = None,
) -> dict[int, Any]:
    """Per training seed, the policies through each shape model and the open loops on each
    (:func:`~tdcr_lib.experiments.comparison.policy_controllers`, told the identified lag
    ``servo_tau``) on ``refs``, with the starts and noise of ``seed``."""
    return {
        s: study.evaluate(
            cmp.policy_controllers(s, regime=regime, model_dir=models, servo_tau=servo_tau),
            refs,
            sim,
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            progress=False,
        )
        for s in seeds
    }


def run_tracking(
    spec: RobotSpec,
    shape_node,
    setups: Mapping[str, tuple],
    *,
    seeds: Sequence[int],
    n_runs: int,
    n_tune_runs: int,
    gains: Sequence[float],
    seed: int,
    models: str | Path | None = None,
    inverse_gains: Sequence[float] | None = None,
    log=print,
) -> tuple[dict[str, list[dict]], dict[str, float]]:
    """Every study policy (per training seed: 3000 iterations through each 10k-iteration shape
    model) and the paper's open loops on those models, and beside them the compensated Jacobian
    (its gain tuned on the helix), the shipped lab policy and, where the rig has a backlash, the
    backlash inverse (:data:`~tdcr_lib.experiments.control_study.BACKLASH_INVERSE`: the band from
    a reversal test on the robot, its gain tuned on the helix over ``inverse_gains``, default
    :data:`~tdcr_lib.experiments.control_study.INVERSE_GAINS`), in each setting on the truth
    robot, and beside it the strongest classical row, that law reading its frames through the model
    (:data:`~tdcr_lib.experiments.control_study.OFFSET_INVERSE`), tuned the same way; the same
    starts and noise for every row. Returns the rows of
    :func:`~tdcr_lib.experiments.comparison.tracking_rows` per setting and the chosen gains
    (the inverses' under ``"<setting>, <row>"``)."""
    from ..pretrained import load_pretrained
    from .control_study import INVERSE_GAINS, tuned_backlash_inverse

    require_sweep(models, tracking_jobs(seeds))
    rows, chosen = {}, {}
    t0 = time.perf_counter()
    for name, (regime, refs, tune_ref, _) in setups.items():
        sim = cmp.make_sim(spec, regime)
        tau = identify_servo_lag(sim(1, 0))["tau"]

        def make(g, regime=regime, tau=tau):
            return study.classical_controller(study.COMPENSATED, spec, shape_node, gain=g, regime=regime, servo_tau=tau)

        chosen[name], _ = study.tune_gain(make, tune_ref, sim, gains, spec=spec, n_runs=n_tune_runs, seed=seed + 100)
        lab_policy = load_pretrained("control_node", n_segments=spec.n_segments, variant="lab")
        lab_policy.attach(shape_node.inference_engine(), regime, servo_tau=tau)
        reference_rows = {study.COMPENSATED: make(chosen[name]), SHIPPED_LAB: lab_policy}
        if regime.backlash > 0:  # the strongest classical row where there is a play to invert (not the paper's robot)
            band = identify_backlash(sim(1, 0))["band"]
            for row, law_kw in INVERSE_ROWS.items():
                chosen[f"{name}, {row}"], reference_rows[row] = tuned_backlash_inverse(
                    spec,
                    shape_node,
                    regime,
                    tune_ref,
                    tau,
                    band,
                    gains=INVERSE_GAINS if inverse_gains is None else inverse_gains,
                    n_runs=n_tune_runs,
                    seed=seed + 100,
                    **law_kw,
                )
        references = study.evaluate(
            reference_rows,
            refs,
            sim,
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            progress=False,
        )
        evs = _seed_evaluations(
            seeds, regime, refs, sim, spec=spec, n_runs=n_runs, seed=seed, models=models, servo_tau=tau
        )
        rows[name] = cmp.tracking_rows(evs, references)
        inverse, offset = (chosen.get(f"{name}, {row}") for row in (BACKLASH_INVERSE, OFFSET_INVERSE))
        log(
            f"{name} regime: {len(seeds)} seeds x 8 controllers + {len(reference_rows)} references x {len(refs)} "
            f"trajectories x {n_runs} runs, compensated gain {chosen[name]:g}"
            + (
                ""
                if inverse is None
                else f", backlash inverse gain {inverse:g}, offset-filtered {offset:g} (band {band * 1e3:.3f} mm)"
            )
            + f", {time.perf_counter() - t0:.0f} s"
        )
    return rows, chosen


def same_policy_gap(track_rows: Mapping[str, list[dict]]) -> str:
    """One sentence: the largest RMSE difference, over settings and trajectories, between the
    seed-0 row through the Shape-NODE (the shipped lab policy acting through the torch
    Shape-NODE) and :data:`SHIPPED_LAB` (the same policy through its float64 inference engine):
    what the implementation of the same model changes in these tables."""
    gaps = []
    for rows in track_rows.values():
        a = {r["trajectory"]: r["rmse_mm"] for r in rows if r["controller"] == closed_loop("node") and r["seed"] == 0}
        b = {r["trajectory"]: r["rmse_mm"] for r in rows if r["controller"] == SHIPPED_LAB}
        gaps += [abs(a[t] - b[t]) for t in a.keys() & b.keys()]
    if not gaps:
        raise ValueError("no trajectory has both the seed-0 Shape-NODE row and the shipped lab row")
    return (
        f"The seed-0 row through the Shape-NODE and the shipped lab row are the same policy, acting through the "
        f"torch Shape-NODE and through its float64 inference engine: they differ by at most {max(gaps):.4f} mm over "
        f"{len(gaps)} cells."
    )


def _mean(rows, controller: str, trajectories) -> float:
    return float(cmp.seed_means(rows, controller, trajectories).mean())


def ordering(track_rows: Mapping[str, list], labels: Mapping[str, str]) -> str:
    """Markdown: in each setting of ``labels``, whether each step of the paper's ordering on the
    square (closed loop < neural ODE < RNN < end-to-end < open loop) holds, with the numbers."""
    parts = []
    for setting, label in labels.items():
        val = {k: _mean(track_rows[setting], _row(k), ["square"]) for k in cmp.PAPER_ORDER}
        lines = [
            f"* {cmp.PAPER_ROW[a]} < {cmp.PAPER_ROW[b]}: **{'holds' if val[a] < val[b] else 'does not hold'}** "
            f"({val[a]:.3f} vs {val[b]:.3f} mm)"
            for a, b in zip(cmp.PAPER_ORDER[:-1], cmp.PAPER_ORDER[1:])
        ]
        ours = " < ".join(cmp.PAPER_ROW[k] for k in sorted(val, key=val.get))
        parts.append(f"**{label}, the square**: ours {ours}\n\n" + "\n".join(lines))
    return (
        "**The paper's ordering** (closed loop < neural ODE < RNN < end-to-end < open loop; the closed loops are the "
        "policies through each model, the open loop J+ on the Shape-NODE)\n\n" + "\n\n".join(parts)
    )


def _policy_checks(
    targets: study.Targets,
    rows: list[dict],
    label: str,
    budget: str,
    models: Sequence[str],
    trajectories: Sequence[str],
    unseen: Sequence[str],
) -> tuple[dict[str, float], float, float]:
    """The policy targets of one setting's ``rows`` (policies at ``budget``, in words): the
    policy through the Shape-NODE the best variant (seen and unseen trajectories) and better
    than the compensated Jacobian, every closed loop better than the best open loop. Returns
    the closed loops' mean RMSE, the best open loop's and the compensated Jacobian's."""
    M = cmp.MODEL_NAMES
    c = {m: _mean(rows, closed_loop(m), trajectories) for m in models}
    targets.check(
        f"{label} ({budget}): the policy through the Shape-NODE is the best model variant "
        "(mean over the trajectories and seeds)",
        ", ".join(f"{M[m]} {v:.3f}" for m, v in c.items()) + " mm",
        min(c, key=c.get) == "node",
    )
    best_open = min(_mean(rows, open_loop(m), trajectories) for m in models)
    targets.check(
        f"{label} ({budget}): every closed-loop variant beats open-loop J+ (on its best model)",
        f"worst closed loop {max(c.values()):.3f} vs best open loop {best_open:.3f} mm",
        max(c.values()) < best_open,
    )
    u = {m: _mean(rows, closed_loop(m), unseen) for m in models}
    targets.check(
        f"{label} ({budget}), (c) unseen trajectories: the policy through the Shape-NODE is the best model variant",
        ", ".join(f"{M[m]} {v:.3f}" for m, v in u.items()) + " mm",
        min(u, key=u.get) == "node",
    )
    comp = _mean(rows, study.COMPENSATED, trajectories)
    targets.check(
        f"{label} ({budget}): the policy through the Shape-NODE beats the compensated Jacobian",
        f"{c['node']:.3f} vs {comp:.3f} mm",
        c["node"] < comp,
    )
    for row, what in (
        (BACKLASH_INVERSE, "the backlash inverse"),
        (OFFSET_INVERSE, "the backlash inverse with the offset filter"),
    ):
        if any(r["controller"] == row for r in rows):
            inv = _mean(rows, row, trajectories)
            targets.check(
                f"{label} ({budget}): the policy through the Shape-NODE beats {what}; reported, not asserted",
                f"{c['node']:.3f} vs {inv:.3f} mm",
                c["node"] < inv,
            )
    return c, best_open, comp


def inverse_text(track_rows: Mapping[str, list], labels: Mapping[str, str], trajectories: Sequence[str]) -> str:
    """One sentence per setting of ``labels`` that has the backlash inverse: the policy through the
    Shape-NODE (mean over seeds and ``trajectories``), the shipped lab policy and the compensated
    Jacobian against it and (where it ran) against the inverse with the offset filter, and by how
    much the best policy wins or loses to the stronger of the two; written from the numbers."""
    parts = []
    for setting, label in labels.items():
        rows = track_rows[setting]
        if not any(r["controller"] == BACKLASH_INVERSE for r in rows):
            continue
        node, lab, comp, inv = (
            _mean(rows, c, trajectories)
            for c in (closed_loop("node"), SHIPPED_LAB, study.COMPENSATED, BACKLASH_INVERSE)
        )
        offset = (
            _mean(rows, OFFSET_INVERSE, trajectories) if any(r["controller"] == OFFSET_INVERSE for r in rows) else None
        )
        strongest = inv if offset is None else min(inv, offset)
        best = min(node, lab)
        verdict = (
            f"the better policy beats it by {(1 - best / strongest) * 100:.0f} %"
            if best < strongest
            else f"**every policy loses to it**: the better one is {best / strongest:.2f}x its RMSE"
        )
        which = "" if offset is None else f", with the offset filter {offset:.3f}"
        stronger = (
            ""
            if offset is None
            else (" (the stronger: the offset filter)" if offset < inv else " (the stronger: without it)")
        )
        parts.append(
            f"{label}: the backlash inverse {inv:.3f} mm{which}, the policy through the Shape-NODE {node:.3f} "
            f"(mean over seeds), the shipped lab policy {lab:.3f}, the compensated Jacobian {comp:.3f}; "
            f"against the strongest classical row{stronger} {verdict}."
        )
    if not parts:
        return ""
    return (
        "**Against the strongest classical rows** (the backlash inverse, notebook 03: the compensated Jacobian told "
        "the band a reversal test identifies, and the same law reading its frames through the model, its offset "
        f"filtered; mean RMSE over {', '.join(trajectories)}). " + " ".join(parts)
    )


def study_targets(
    shape_rows: list[dict],
    track_rows: Mapping[str, list],
    labels: Mapping[str, str],
    *,
    models: Sequence[str],
    trajectories: Sequence[str],
    unseen: Sequence[str],
    bench: str | Path | None = None,
) -> tuple[study.Targets, dict[str, dict[str, float]], dict[str, float], dict[str, float]]:
    """The issue's targets, each with its numbers: the Shape-NODE the most accurate shape
    model (3 and 4 segments) and the one whose error grows the least out of distribution;
    per setting of ``labels``, the policy targets of :func:`_policy_checks` on ``track_rows``
    (:func:`run_tracking`); the sweep's speed-up (from ``figures/benchmarks.json``). Returns the
    targets, and per setting the closed loops' mean RMSE, the best open loop's and the
    compensated Jacobian's (the classical row asserted against; where a setting has the backlash
    inverse, the strongest classical row, its comparison is a reported row of the targets)."""
    M = cmp.MODEL_NAMES
    s_sum = cmp.summarise(shape_rows)
    targets = study.Targets()
    for k in (3, 4):
        best = min(models, key=lambda m, k=k: s_sum[(m, k, "test")][0])
        targets.check(
            f"in distribution, {k} segments: the Shape-NODE is the most accurate shape model (mean over seeds)",
            ", ".join(f"{M[m]} {s_sum[(m, k, 'test')][0]:.3f}" for m in models) + " mm",
            best == "node",
        )
    for label, num, den in (("(a) outer ring", "outer", "inner"), ("(b) 20 g payload", "payload_20g", "payload_0g")):
        g = {m: cmp.growth(shape_rows, m, 3, num, den)[0] for m in models}
        d = {m: cmp.growth(shape_rows, m, 3, num, den, diff=True)[0] for m in models}
        least = min(g, key=g.get)
        targets.check(
            f"out of distribution {label}: the Shape-NODE's error grows the least (3 seg, ratio)",
            ", ".join(f"{M[m]} {v:.2f}x" for m, v in g.items())
            + ("" if least == "node" else f"; {M[least]} grows {g['node'] / g[least]:.2f}x less")
            + "; in mm: "
            + ", ".join(f"{M[m]} +{v:.2f}" for m, v in d.items()),
            least == "node",
        )
    closed, best_open, compensated = {}, {}, {}
    n_seeds = len({r["seed"] for rows in track_rows.values() for r in rows if r["seed"] >= 0})
    for setting, label in labels.items():
        closed[setting], best_open[setting], compensated[setting] = _policy_checks(
            targets,
            track_rows[setting],
            label,
            f"{n_seeds} seed{'s' if n_seeds != 1 else ''}",
            models,
            trajectories,
            unseen,
        )
    bench = Path(bench) if bench else repo_root() / "figures" / "benchmarks.json"
    runs = json.loads(bench.read_text()).get("sweep") if bench.is_file() else None
    if runs:
        r = [row for row in runs["rows"] if row[2] == "x"][0]
        targets.check(
            "sweep: Ray, 2 jobs at a time with 1 thread each, at most 0.8x the sequential wall time (bench)",
            f"{r[1]:.2f}x on {runs['machine']['cores']} cores",
            r[1] <= 0.8,
        )
    else:
        targets.check("sweep speed-up (python -m tdcr_lib bench --only sweep)", "not measured", False)
    return targets, closed, best_open, compensated


def sweep_cost(jobs: Sequence, models: str | Path | None = None) -> str:
    """One paragraph: the sweep's jobs and their training time as recorded in the checkpoints,
    the shape comparisons' and the tracking arm's apart."""
    folder = Path(models) if models else repo_root() / "data" / "models"
    record = {j.name: load_checkpoint(folder / f"{j.name}.pt")["metrics"]["seconds_total"] for j in jobs}
    kinds = {j.name: j.kind for j in jobs}
    track = {j.name for j in tracking_jobs()}
    compare = [s for n, s in record.items() if n not in track]
    track_shape = [s for n, s in record.items() if n in track and kinds[n] == "shape"]
    policy = [s for n, s in record.items() if kinds[n] == "policy"]
    every = comparison_jobs("paper")
    done = sum(job_is_done(j, folder)[0] for j in every)
    return (
        f"{len(record)} jobs: {len(compare)} shape models of the shape comparisons ({sum(compare) / 60:.0f} min of "
        f"training in all, {STUDY_SHAPE_ITERATIONS} iterations each), and the tracking arm's {len(track_shape)} "
        f"3-segment shape models ({sum(track_shape) / 60:.0f} min, {TRACKING_SHAPE_ITERATIONS} iterations each) and "
        f"{len(policy)} policies ({sum(policy) / 60:.0f} min, {POLICY_ITERATIONS} iterations each): "
        f"{sum(record.values()) / 3600:.2f} h of job time as recorded in the checkpoints (run two at a time on this "
        f"2-core machine, one thread each; the seed-0 tracking models are the shipped ones). On a cluster with N free "
        f"cores the wall time approaches the longest chain of jobs, a shape model and its policy: "
        f"{_longest_chain(jobs, record) / 60:.1f} min here. The shape comparisons at the shipped budget "
        f"(`sweep --budget paper`, 10k iterations for every shape model): {done} of its {len(every)} jobs are done."
    )


def _longest_chain(jobs: Sequence, seconds: Mapping[str, float]) -> float:
    """The longest recorded time along a job and the jobs it needs (seconds)."""
    by_name = {j.name: j for j in jobs}

    def chain(name: str) -> float:
        job = by_name.get(name)
        return seconds.get(name, 0.0) + max((chain(n) for n in (job.needs if job else ())), default=0.0)

    return max(chain(n) for n in seconds)


# ---------------------------------------------------------------------------- figures
def plot_training(histories: Mapping[tuple[str, int], Mapping], *, path: str | Path | None = None):
    """Validation mean point distance while training, a colour per model, a line per seed."""
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    models = list(dict.fromkeys(m for m, _ in histories))
    for i, m in enumerate(models):
        seeds = sorted(s for mm, s in histories if mm == m)
        for s in seeds:
            h = histories[(m, s)]
            label = cmp.MODEL_NAMES[m] if s == seeds[0] else None
            ax.semilogy(h["iteration"], h["val_mean_dist_mm"], color=f"C{i}", alpha=0.85, label=label)
    ax.set_xlabel("iteration")
    ax.set_ylabel("validation mean point distance (mm)")
    n = max(len([1 for mm, _ in histories if mm == m]) for m in models)
    ax.set_title(f"Shape models, 3 segments: validation error while training ({n} seeds each)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return plots.save_figure(fig, path)


def plot_bent_shape(nets: Mapping[str, Any], test, *, path: str | Path | None = None):
    """The most bent test shape (largest horizontal tip offset) and each model's prediction,
    in the x-z and y-z planes, each labelled with its point RMSE."""
    i = int(np.argmax(np.linalg.norm(test.tip[:, :2], axis=1)))
    fig, axs = plt.subplots(1, 2, figsize=(8.6, 3.8))
    truth = test.points[i] * 1e3
    for ax, (a, b) in zip(axs, ((0, 2), (1, 2))):
        ax.plot(truth[:, a], truth[:, b], "k-", lw=3, alpha=0.35, label="truth")
        for j, (m, net) in enumerate(nets.items()):
            with torch.no_grad():
                p = net(test.actions_tensor([i], dtype=torch.float32)).points[0].numpy() * 1e3
            err = np.sqrt(np.mean(np.sum((p - truth) ** 2, -1)[1:]))
            ax.plot(
                p[:, a], p[:, b], color=f"C{j}", lw=1.2, marker=".", ms=3, label=f"{cmp.MODEL_NAMES[m]} ({err:.2f} mm)"
            )
        ax.set_xlabel("xyz"[a] + " (mm)")
        ax.set_ylabel("xyz"[b] + " (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    handles, names = axs[0].get_legend_handles_labels()  # one legend under both panels, clear of the curves
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=7, frameon=False)
    fig.suptitle(
        f"The most bent {test.spec.n_segments}-segment test shape and each model's prediction (seed 0, study budget)",
        fontsize=9,
    )
    return plots.save_figure(fig, path, rect=(0, 0.07, 1, 1))


def plot_growth(shape_rows: list[dict], models: Sequence[str], *, path: str | Path | None = None):
    """The error growth out of distribution per model: (a) outer ring / inner region and
    (b) 20 g / 0 g payload (3 segments, mean ± std over seeds)."""
    fig, axs = plt.subplots(1, 2, figsize=(8.6, 3.2))
    xs = np.arange(len(models))
    for ax, (title, num, den) in zip(
        axs,
        (
            ("(a) outer ring / inner region, 3 seg", "outer", "inner"),
            ("(b) 20 g / 0 g payload, 3 seg", "payload_20g", "payload_0g"),
        ),
    ):
        vals = [cmp.growth(shape_rows, m, 3, num, den) for m in models]
        ax.bar(xs, [v[0] for v in vals], yerr=[v[1] for v in vals], color=[f"C{i}" for i in xs], capsize=4)
        ax.set_xticks(xs, [cmp.MODEL_NAMES[m] for m in models], rotation=20, fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("error growth (x)")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.grid(alpha=0.3, axis="y")
    return plots.save_figure(fig, path)


def plot_square_bars(
    track_rows: Mapping[str, list], labels: Mapping[str, str], n_seeds: int, *, path: str | Path | None = None
):
    """The paper's §V comparison on the square: ours (mean ± std over policy seeds) in each
    setting of ``labels`` beside the paper's bars, and the compensated Jacobian, the shipped lab
    policy and (where they ran) the backlash inverse and its offset-filtered row of the last
    setting as lines."""
    keys = cmp.PAPER_ORDER
    paper_v = [cmp.PAPER_SQUARE[k] for k in keys]
    fig, ax = plt.subplots(figsize=(8.4, 5.2))
    xs = np.arange(len(keys))
    w = 0.8 / (len(labels) + 1)
    for j, (setting, label) in enumerate(labels.items()):
        v = [cmp.seed_means(track_rows[setting], _row(k), ["square"]) for k in keys]
        ax.bar(
            xs - 0.4 + w / 2 + w * j,
            [x.mean() for x in v],
            w,
            yerr=[x.std() for x in v],
            capsize=3,
            color=f"C{j}",
            label=f"ours, {label} (mean ± std over {n_seeds} seeds)",
        )
    ax.bar(
        xs - 0.4 + w / 2 + w * len(labels),
        [p[0] for p in paper_v],
        w,
        yerr=[p[1] for p in paper_v],
        capsize=3,
        color="0.7",
        hatch="//",
        label="paper §V (its robot; ± its std over one run)",
    )
    last = list(labels)[-1]
    lines = ((study.COMPENSATED, "C3"), (SHIPPED_LAB, "C2"), (BACKLASH_INVERSE, "C4"), (OFFSET_INVERSE, "C5"))
    for c, col in lines:
        if not any(r["controller"] == c for r in track_rows[last]):
            continue
        v = cmp.seed_means(track_rows[last], c, ["square"])[0]
        ax.axhline(v, ls="--", lw=1, color=col, label=f"{c} ({labels[last]}): {v:.2f} mm")
    ax.set_xticks(xs, [cmp.PAPER_ROW[k] for k in keys], rotation=12, fontsize=8)
    ax.set_ylabel("square, mean RMSE (mm)")
    handles, names = ax.get_legend_handles_labels()  # under the axes: inside, it covers the paper's error bars
    fig.legend(handles, names, loc="lower center", ncol=1, fontsize=7, frameon=False)
    ax.grid(alpha=0.3, axis="y")
    ax.set_title("The paper's comparison on the square: its numbers beside ours", fontsize=9)
    return plots.save_figure(fig, path, rect=(0, 0.25, 1, 1))
