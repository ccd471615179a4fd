"""Notebook 03's experiments (the Control-NODE, Table II in both regimes), so that the notebook
reads as the study: a policy's training rerun beside the shipped one, a regime's table with
every controller in the same loop, the lab rig's actuation shown, the speed sweep, the
ablation of the lab's effects, marker dropout, the ablation of the lab policy's recipe, the
payload helix, and the verdicts and targets written from the numbers.

Lengths in the tables are millimetres; every evaluation goes through
:func:`~tdcr_lib.experiments.study.evaluate`, so the rows of one table share starts and seeds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..control import trajectories as tr
from ..control.controllers import identify_backlash, identify_servo_lag
from ..report import markdown_table, repo_root, value_range
from ..robots.regime import Regime
from ..robots.sim import SimRobot
from . import plots, study

__all__ = [
    "RESIDUAL",
    "INVERSE_GAINS",
    "residual_study",
    "trailing_table",
    "offset_filter_study",
    "run_offset_filter_study",
    "OFFSET_VARIANTS",
    "residual_text",
    "run_residual_study",
    "rerun_residual_policy",
    "Setup",
    "LAB",
    "make_sim",
    "rerun_training",
    "regime_table",
    "run_regime",
    "regime_fields",
    "plot_actuation",
    "speed_sweep",
    "effect_ablation",
    "dropout",
    "BACKLASH_INVERSE",
    "OFFSET_INVERSE",
    "OFFSET_FILTER",
    "INVERSE_ROWS",
    "backlash_baseline",
    "backlash_text",
    "backlash_robustness",
    "plot_reversal",
    "run_backlash_baseline",
    "recipe_ablation",
    "payload_helix",
    "verdict",
    "lab_targets",
    "score_lab_candidates",
    "lab_selection_set",
    "tracking_target_row",
    "lab_policies",
    "tracking_target_head",
    "SELECTION_SEED",
]

LAB = "Control-NODE (lab)"
"""The row of the lab Control-NODE."""


@dataclass
class Setup:
    """What every run of notebook 03 shares: the robot, the shipped Shape-NODE the classical
    rows use, the tuning grid, the runs and the seed, and where tables and figures go."""

    spec: Any
    shape_node: Any
    gains: Sequence[float]
    n_runs: int
    n_tune_runs: int
    seed: int
    folder: Path
    names: Mapping[str, str] = field(default_factory=lambda: dict(study.TRAJECTORY_NAMES))


def make_sim(spec, regime, **kw) -> Callable[[int, int], SimRobot]:
    """``make_robot(batch, seed)``: the truth robot in ``regime``."""
    return lambda batch, seed: SimRobot(spec, regime=regime, batch=batch, seed=seed, **kw)


def rerun_training(
    train: Callable[..., tuple[Any, dict]],
    shape_node,
    cfg,
    shipped_path: Path,
    *,
    variant: str | None,
    retrain: bool,
    fast: bool,
    panels: Sequence[tuple],
    title: str,
    fig_path: Path | None,
    log=print,
):
    """Train a policy again with ``train(shape_node, cfg, checkpoint=...)`` (to ``build/``, or
    over the shipped file with ``retrain``), compare its weights with the shipped policy's when
    the budgets agree, and draw both training curves (``panels`` as
    :func:`~tdcr_lib.experiments.plots.training_curves` takes them). ``cfg`` None: no training,
    only the shipped curve. Returns the shipped policy (loaded after the training)."""
    from ..pretrained import load_pretrained

    run = None
    if cfg is not None:
        build = repo_root() / "build" / ("fast" if fast else "full") / "models" / shipped_path.name
        out = shipped_path if retrain and not fast else build
        _, run = train(shape_node, cfg, checkpoint=out)
        log(
            f"trained {cfg.iterations} iterations: {run['seconds_per_iteration'] * 1e3:.0f} ms/iteration, "
            f"{run['seconds_total'] / 60:.1f} min; validation {run['best_val_tip_error_mm']:.3f} mm -> {out}"
        )
    shipped = load_pretrained("control_node", n_segments=shape_node.spec.n_segments, variant=variant)
    meta = shipped.checkpoint_metadata
    if run is not None and not retrain and cfg.iterations == meta["train_config"]["iterations"]:
        ours = torch.load(out, weights_only=True)["state_dict"]
        diff = max((ours[k] - v).abs().max().item() for k, v in shipped.state_dict().items())
        log(f"largest weight difference between this run and the shipped policy: {diff:.3g}")
    log(f"shipped policy {shipped_path.name}: {study.describe_training(meta)}")
    runs = [("shipped policy", meta["history"])]
    if run is not None and not retrain:
        runs.append((f"this run ({cfg.iterations} it.)", run))
    plots.training_curves(runs, panels, title=title, path=fig_path)
    return shipped


def regime_table(
    ev, controller: str, paper: Mapping, folder: Path, stem: str, title: str, extra: Mapping
) -> tuple[str, str]:
    """Table II of ``controller`` beside the paper's (:func:`~tdcr_lib.experiments.study.paper_table`)
    and every controller's table, written as ``stem.{csv,md}``; returns both."""
    table2 = study.paper_table(ev, controller, paper)
    every = study.write_table(
        ev,
        folder / stem,
        title=title,
        paper=paper,
        note=f"{controller}, pooled over runs, beside the paper's:\n\n"
        + table2
        + "\nEvery controller in the same loop: "
        "RMSE per axis, mean ± std over runs:\n",
        extra=extra,
    )
    return table2, every


def run_regime(
    S: Setup,
    policies: Mapping[str, Any],
    regime,
    refs: Mapping[str, np.ndarray],
    tune_ref: np.ndarray,
    servo_tau: float,
) -> tuple[Any, dict, str, dict]:
    """The classical gains tuned on ``tune_ref`` (seed + 100), then ``policies`` and every
    classical row on ``refs`` in ``regime`` (seed). Returns ``(evaluation, gains, tuning
    markdown, rows)``."""
    sim = make_sim(S.spec, regime)
    chosen, tuning = study.tune_classical(
        S.spec,
        S.shape_node,
        tune_ref,
        sim,
        regime=regime,
        servo_tau=servo_tau,
        gains=S.gains,
        n_runs=S.n_tune_runs,
        seed=S.seed + 100,
    )
    classical = study.classical_controllers(S.spec, S.shape_node, chosen, regime=regime, servo_tau=servo_tau)
    rows = {**policies, **classical}
    ev = study.evaluate(rows, refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed)
    return ev, chosen, study.tuning_table(tuning, chosen), rows


def regime_fields(paper, lab) -> str:
    """Markdown: every field of the two regimes side by side."""
    return markdown_table(
        ["field", "paper", "lab"], [[k, str(v), str(lab.to_dict()[k])] for k, v in paper.to_dict().items()]
    )


def plot_actuation(spec, regime, ident: Mapping, *, path: str | Path | None = None):
    """(a) the step response :func:`identify_servo_lag` fitted, (b) one tendon driven back and
    forth through ``regime``'s servo and backlash: the encoder follows the servo, the tendon
    lags by the dead band at each reversal."""
    probe = SimRobot(spec, regime=regime, noise=0.0)
    probe.reset()
    tri = np.concatenate([np.linspace(0, 1.5e-3, 15), np.linspace(1.5e-3, -1.5e-3, 30), np.linspace(-1.5e-3, 0, 15)])
    enc, rod = [], []
    for v in tri:
        a = torch.zeros(1, spec.n_actions, dtype=torch.float64)
        a[0, 1] = v
        probe.apply(a)
        enc.append(probe.actions[0, 1].item())
        rod.append(probe.rod_actions[0, 1].item())
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.2))
    k = np.arange(1, len(ident["response"]) + 1) * regime.dt
    step, tau = ident["step"], ident["tau"]
    ax[0].step(np.r_[0, k], np.r_[0, np.full(len(k), step)] * 1e3, where="post", color="gray", label="command")
    ax[0].plot(
        np.r_[0, k], np.r_[0, np.asarray(ident["response"]).mean(1)] * 1e3, "o", label="encoders (mean of channels)"
    )
    kk = np.linspace(0, k[-1], 100)
    ax[0].plot(kk, step * (1 - np.exp(-kk / tau)) * 1e3, "-", label=f"fit, tau = {tau:.3f} s")
    ax[0].set_xlabel("time (s)")
    ax[0].set_ylabel("tendon displacement (mm)")
    ax[0].legend(fontsize=7)
    ax[0].set_title("(a) step response: the nominal servo lag", fontsize=8)
    tt = np.arange(1, len(tri) + 1) * regime.dt
    ax[1].plot(tt, tri * 1e3, color="gray", label="command")
    ax[1].plot(tt, np.array(enc) * 1e3, label="encoder")
    ax[1].plot(tt, np.array(rod) * 1e3, label="tendon (after backlash)")
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("tendon displacement (mm)")
    ax[1].legend(fontsize=7)
    ax[1].set_title(
        f"(b) a tendon driven back and forth: lag and the {regime.backlash * 1e3:.1f} mm dead band at reversals",
        fontsize=8,
    )
    return plots.save_figure(fig, path, 140)


def speed_sweep(
    S: Setup, rows: Mapping, regime, ev_headline, headline: float, periods: Sequence[float], trajectories: Sequence[str]
) -> tuple[dict, dict, str]:
    """Every row of ``rows`` at each period (s) on ``trajectories`` (the headline period reuses
    ``ev_headline``; another period ``p`` runs with seed + p). Writes ``table_speed_sweep`` and
    ``fig_speed_sweep.png``; returns the evaluations by period, the per-row values (mean RMSE
    then max error per period) and the table."""
    sweep = {}
    for period in periods:
        if period == headline:
            sweep[period] = study.Evaluation({k: v for k, v in ev_headline.cells.items() if k[1] in trajectories})
        else:
            refs = {n: r for n, r in study.trajectories_at(period, regime.dt).items() if n in trajectories}
            sim = make_sim(S.spec, regime)
            sweep[period] = study.evaluate(rows, refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed + int(period))
    values = {c: [sweep[p].summary(c)[i] for i in (0, 1) for p in periods] for c in rows}
    md = study.save_table(
        S.folder / "table_speed_sweep",
        f"Lab regime speed sweep (mm; {', '.join(trajectories)}; {S.n_runs} runs)",
        ["controller"] + [f"{h}, {p:.0f} s" for h in ("mean RMSE", "max error") for p in periods],
        [[c, *v] for c, v in values.items()],
    )
    title = "Lab regime: error against speed (faster to the right)"
    plots.against_period(values, periods, title=title, path=S.folder / "fig_speed_sweep.png")
    return sweep, values, md


EFFECTS = ((), ("lag",), ("latency",), ("backlash",), ("calibration",), ("frame_loss",), None)
"""The ablation of the lab regime: none, each effect alone, all (``None``)."""


def effect_ablation(
    S: Setup, regime, controllers: Sequence[str], gains: Mapping, refs: Mapping, period: float
) -> tuple[dict, list, str]:
    """``controllers`` (classical rows, gains as tuned on the full rig) with one lab effect
    switched on at a time (:data:`EFFECTS`), the servo lag identified again on each variant.
    Writes ``table_lab_ablation.md``; returns the evaluations by label, the rows and the markdown."""
    ablation = {}
    for effects in EFFECTS:
        r = regime if effects is None else regime.only(*effects)
        label = "all (lab)" if effects is None else (" + ".join(effects) if effects else "none (10 Hz, noise only)")
        tau = identify_servo_lag(SimRobot(S.spec, regime=r))["tau"]
        ctrl = {
            c: study.classical_controller(c, S.spec, S.shape_node, gain=gains[c], regime=r, servo_tau=tau)
            for c in controllers
        }
        sim = make_sim(S.spec, r)
        ablation[label] = study.evaluate(ctrl, refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed, progress=False)
    rows = [[label] + [v for c in controllers for v in ev.summary(c)] for label, ev in ablation.items()]
    header = ["effect switched on"] + [f"{h}, {c}" for c in controllers for h in ("mean RMSE", "max error")]
    md = markdown_table(header, rows)
    where = f"{period:.0f} s period ({', '.join(refs)}; {S.n_runs} runs; mm)"
    title = f"Lab-regime ablation: {', '.join(controllers)}, {where}"
    (S.folder / "table_lab_ablation.md").write_text(f"# {title}\n\n{md}")
    return ablation, rows, md


LEFT_OUT = (("lag",), ("latency",), ("backlash",), ("calibration",), ("frame_loss",), ("noise",), ("backlash", "noise"))
"""The leave-one-out ablation of the lab regime (:meth:`~tdcr_lib.robots.regime.Regime.without`):
each effect switched off with all the others on, the tip noise too, and the backlash with the
noise (what is left is the deterministic lag, latency and calibration)."""


def effect_budget(
    S: Setup,
    regime,
    policies: Mapping[str, Any],
    classical: Sequence[str],
    gains: Mapping,
    refs: Mapping,
    period: float,
) -> tuple[dict, str]:
    """Every controller with one lab effect switched *off* at a time (:data:`LEFT_OUT`), the
    others on, beside the full rig: what each effect costs on top of the rest, and which
    controller it is that pays. ``policies`` (lab-variant Control-NODEs) are attached to each
    variant as a lab deploys them (its latency; their shape model kept) and to ``regime`` again
    afterwards; ``classical`` rows keep the gains tuned on the full rig, the servo lag identified
    again on each variant. Same seeds and runs as the 10 s table. Writes ``table_lab_effects.md``;
    returns ``({label: evaluation}, markdown)``."""
    engines = {c: p.shape_model for c, p in policies.items()}
    if any(e is None for e in engines.values()):
        raise ValueError("attach every policy (policy.attach(shape_model, regime)) before effect_budget")
    budget = {}
    try:
        for effects in (None, *LEFT_OUT):
            r = regime if effects is None else regime.without(*effects)
            label = "all (lab)" if effects is None else "without " + " + ".join(e.replace("_", " ") for e in effects)
            tau = identify_servo_lag(SimRobot(S.spec, regime=r))["tau"]
            rows = {c: study.attach_policy(p, engines[c], r, servo_tau=tau) for c, p in policies.items()}
            rows.update(
                {
                    c: study.classical_controller(c, S.spec, S.shape_node, gain=gains[c], regime=r, servo_tau=tau)
                    for c in classical
                }
            )
            budget[label] = study.evaluate(
                rows, refs, make_sim(S.spec, r), spec=S.spec, n_runs=S.n_runs, seed=S.seed, progress=False
            )
    finally:
        tau = identify_servo_lag(SimRobot(S.spec, regime=regime))["tau"]
        for c, p in policies.items():
            study.attach_policy(p, engines[c], regime, servo_tau=tau)
    names = [*policies, *classical]
    rows = [
        [label] + [f"{ev.summary(c)[0]:.3f} / {ev.summary(c)[1]:.2f}" for c in names] for label, ev in budget.items()
    ]
    md = markdown_table(["lab rig"] + [f"{c}: mean RMSE / max" for c in names], rows)
    where = f"{period:.0f} s period ({', '.join(refs)}; {S.n_runs} runs; mm)"
    title = f"Lab-regime ablation, one effect off at a time: {', '.join(names)}, {where}"
    (S.folder / "table_lab_effects.md").write_text(f"# {title}\n\n{md}")
    return budget, md


def budget_text(budget: Mapping, policy: str, compensated: str) -> str:
    """What the leave-one-out table says about ``policy`` against the ``compensated`` law, from
    its numbers: the full rig, the rig without backlash, and without backlash and noise (the
    deterministic lag, latency and calibration left)."""

    def pair(label: str) -> tuple[float, float]:
        ev = budget[label]
        return ev.summary(policy)[0], ev.summary(compensated)[0]

    (pf, cf), (pb, cb), (pd, cd) = pair("all (lab)"), pair("without backlash"), pair("without backlash + noise")
    text = (
        f"On the full rig {policy} tracks at {pf:.3f} mm against the {compensated}'s {cf:.3f} ({pf / cf:.2f}x). "
        f"Without the backlash it is {pb:.3f} against {cb:.3f} ({pb / cb:.2f}x), and without the backlash and the "
        f"noise (the lag, the latency, the calibration and the lost frames left) {pd:.3f} against {cd:.3f} "
        f"({pd / cd:.2f}x). "
    )
    if pb > cb:
        return text + (
            "**On a rig without backlash the compensated law is the better controller**: it inverts the identified "
            "lag and predicts over the latency exactly, while the policy's lead on the lab rig is what it learned to "
            "do with the play it was trained on (0-0.4 mm, never told)."
        )
    return text + "The policy stays ahead without the backlash as well."


BACKLASH_INVERSE = "compensated Jacobian + backlash inverse (Shape-NODE)"
"""The row of the compensated Jacobian with the identified backlash inverted (``JacobianPolicy(backlash=b)``)."""

OFFSET_FILTER = {"offset_weight": 0.03, "offset_gate": 6.0}
"""The offset filter of :data:`OFFSET_INVERSE` (keyword arguments of
:func:`~tdcr_lib.experiments.study.classical_controller`): each frame read through the model, the
running offset moved by 0.03 of an innovation the camera noise explains and at once by one 6 sigma
beyond it. Chosen on the selection set among :data:`OFFSET_VARIANTS`, where it was ahead of the
backlash inverse in every column (``figures/table_offset_filter.md``; ``python -m tdcr_lib
offset-filter``)."""

OFFSET_INVERSE = "compensated Jacobian + backlash inverse + offset filter (Shape-NODE)"
"""The backlash inverse reading its frames through the model
(:data:`OFFSET_FILTER`), its gain tuned on the helix as every classical row's."""

INVERSE_ROWS = {BACKLASH_INVERSE: {}, OFFSET_INVERSE: OFFSET_FILTER}
"""The backlash-inverse rows every lab table runs, each with its keyword arguments of
:func:`tuned_backlash_inverse` (the law reading its frames as measured, and through the model)."""


def _ten_fast_cells(c: str, names: Sequence[str], ten, fast) -> list[str]:
    """Row ``c``'s cells in the backlash and residual tables: ``RMSE (max)`` per trajectory of
    ``names`` in ``ten``, then ``mean / max`` of ``ten`` and of ``fast``."""
    per = [f"{ten.cell(c, t).mean_rmse:.3f} ({ten.cell(c, t).max_error:.1f})" for t in names]
    return per + [f"{ev.summary(c)[0]:.3f} / {ev.summary(c)[1]:.2f}" for ev in (ten, fast)]


def backlash_baseline(
    S: Setup,
    regime,
    policies: Mapping[str, Any],
    refs: Mapping[str, np.ndarray],
    fast_refs: Mapping[str, np.ndarray],
    tune_ref: np.ndarray,
    servo_tau: float,
) -> tuple[dict, str]:
    """The strongest classical row a lab can build from what it can measure: the compensated
    Jacobian with the tendons' backlash, identified by a reversal test on the camera
    (:func:`~tdcr_lib.control.controllers.identify_backlash` on ``regime``'s robot), inverted.
    Its gain and the plain compensated law's are tuned on ``tune_ref`` (seed + 100) as the 10 s
    table tunes them; both run beside ``policies`` (attached) on ``refs`` (seed) and ``fast_refs``
    (seed + 5), as the 10 s table and the 5 s column of the speed sweep. Writes
    ``table_lab_backlash.md``; returns ``(found, markdown)`` with ``found``: the identification,
    the gains, the two tuned controllers and the two evaluations."""
    ident = identify_backlash(SimRobot(S.spec, regime=regime))
    band = ident["band"]
    sim = make_sim(S.spec, regime)

    def make(name, b):
        return lambda g: study.classical_controller(
            name, S.spec, S.shape_node, gain=g, regime=regime, servo_tau=servo_tau, backlash=b
        )

    makers = {study.COMPENSATED: make(study.COMPENSATED, 0.0), BACKLASH_INVERSE: make(study.COMPENSATED, band)}
    gains = {
        c: study.tune_gain(m, tune_ref, sim, S.gains, spec=S.spec, n_runs=S.n_tune_runs, seed=S.seed + 100)[0]
        for c, m in makers.items()
    }
    controllers = {c: m(gains[c]) for c, m in makers.items()}
    rows = {**policies, **controllers}
    evs = {
        "ten": study.evaluate(rows, refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed, progress=False),
        "fast": study.evaluate(rows, fast_refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed + 5, progress=False),
    }
    ten, fast = evs["ten"], evs["fast"]
    names = list(refs)
    table = []
    for c in rows:
        label = c if c in policies else f"{c}, K = {gains[c]:g}"
        table.append([label, *_ten_fast_cells(c, names, ten, fast)])
    periods = [len(refs[names[0]]) * regime.dt, len(fast_refs[next(iter(fast_refs))]) * regime.dt]
    head = ["controller", *(S.names.get(t, t) for t in names)]
    head += [f"{periods[0]:.0f} s mean / max", f"{periods[1]:.0f} s mean / max ({', '.join(fast_refs)})"]
    md = markdown_table(head, table)
    title = (
        f"Lab regime: the compensated Jacobian with the identified backlash ({band * 1e3:.3f} mm, reversal test) "
        f"inverted, beside the lab policy; RMSE mean over axes (max error), {S.n_runs} runs, mm"
    )
    (S.folder / "table_lab_backlash.md").write_text(
        f"# {title}\n\nRegenerate: `python -m tdcr_lib backlash-baseline`.\n\n{md}"
    )
    return {"ident": ident, "gains": gains, "controllers": controllers, **evs}, md


def plot_reversal(ident: Mapping, *, path: str | Path | None = None):
    """The reversal test of :func:`~tdcr_lib.control.controllers.identify_backlash`: per channel
    the tip's travel against the encoder's, with the fitted dead band and slope."""
    travel = np.asarray(ident["reversal"]) * 1e3
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for c, y, b, k in zip(ident["channels"], ident["response"], ident["bands"], ident["gains"]):
        (line,) = ax.plot(travel, np.asarray(y) * 1e3, "o", ms=3, label=f"channel {c}: band {b * 1e3:.3f} mm")
        ax.plot(travel, k * np.maximum(0.0, travel - b * 1e3), "-", color=line.get_color(), lw=1)
    ax.axvline(ident["band"] * 1e3, color="k", ls="--", lw=1, label=f"median band {ident['band'] * 1e3:.3f} mm")
    ax.set(xlabel="encoder travel back from the pulled tendon (mm)", ylabel="tip travel along the motion (mm)")
    ax.set_title("Reversal test: the tip stays until the encoder has crossed the backlash", fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=130)
    return fig


def backlash_robustness(
    S: Setup,
    regime,
    policies: Mapping[str, Any],
    found: Mapping,
    refs: Mapping[str, np.ndarray],
    servo_tau: float,
    *,
    period: float,
    n_payload_runs: int,
    payload_seed: int,
    factors: Sequence[float] = (0.5, 1.5),
) -> tuple[dict, str]:
    """Where :func:`backlash_baseline`'s inverse stands on what it was not tuned for: the helix
    at ``period`` with no payload and with 20 g (``n_payload_runs`` runs from ``payload_seed``,
    as notebook 03's payload table), beside ``policies`` and the plain compensated law; and the
    band misidentified by each of ``factors`` on ``refs`` (the 10 s table's runs, seed). Gains,
    band and controllers from ``found``. Writes ``table_lab_backlash_robustness.md``; returns
    ``({"payload": {0: ev, 20: ev}, "bands": {factor: ev}}, markdown)``."""
    band, gains = found["ident"]["band"], found["gains"]

    def inverse(b):
        return study.classical_controller(
            study.COMPENSATED, S.spec, S.shape_node, gain=gains[BACKLASH_INVERSE], regime=regime,
            servo_tau=servo_tau, backlash=b,
        )  # fmt: skip

    rows = {**policies, **found["controllers"]}
    pay = _helix_payloads(rows, S.spec, regime, period, n_payload_runs, payload_seed, progress=False)
    sim = make_sim(S.spec, regime)
    bands = {
        f: study.evaluate(
            {BACKLASH_INVERSE: inverse(band * f)}, refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed, progress=False
        )
        for f in factors
    }
    bands[1.0] = found["ten"]
    pay_rows = []
    for c in rows:
        light, heavy = pay[0].cell(c, "helix").mean_rmse, pay[20].cell(c, "helix").mean_rmse
        pay_rows.append([c, f"{light:.3f}", f"{heavy:.3f}", f"{heavy / light:.2f}"])
    band_rows = [
        [
            f"{f:g} x ({band * f * 1e3:.3f} mm)",
            f"{bands[f].summary(BACKLASH_INVERSE)[0]:.3f}",
            f"{bands[f].summary(BACKLASH_INVERSE)[1]:.2f}",
        ]
        for f in sorted(bands)
    ]
    md = (
        f"Helix at the {period:.0f} s period, {n_payload_runs} runs per mass (mean RMSE, mm):\n\n"
        + markdown_table(["controller", "0 g", "20 g", "20 g / 0 g"], pay_rows)
        + f"\nThe inverse with its band misidentified ({period:.0f} s table's runs; mm):\n\n"
        + markdown_table(["band given", "mean RMSE", "max error"], band_rows)
    )
    title = "Lab regime: the backlash inverse under an unknown payload and with a misidentified band"
    (S.folder / "table_lab_backlash_robustness.md").write_text(
        f"# {title}\n\nRegenerate: `python -m tdcr_lib backlash-baseline --robustness`.\n\n{md}"
    )
    return {"payload": pay, "bands": bands}, md


def backlash_text(found: Mapping, policy: str) -> str:
    """What :func:`backlash_baseline`'s table says about ``policy`` against the backlash inverse,
    from its numbers."""
    ten, fast = found["ten"], found["fast"]
    b = BACKLASH_INVERSE
    p10, b10, c10 = ten.summary(policy), ten.summary(b), ten.summary(study.COMPENSATED)
    p5, b5 = fast.summary(policy), fast.summary(b)
    per = [ten.cell(policy, t).mean_rmse / ten.cell(b, t).mean_rmse for t in ten.trajectories]
    text = (
        f"The reversal test finds a band of {found['ident']['band'] * 1e3:.3f} mm. Inverting it takes the compensated "
        f"law from {c10[0]:.3f} to {b10[0]:.3f} mm mean RMSE at the 10 s period (max {c10[1]:.2f} -> {b10[1]:.2f} mm). "
        f"{policy} is {p10[0]:.3f} mm (max {p10[1]:.2f}): {p10[0] / b10[0]:.2f}x the backlash inverse on the mean, "
        f"{value_range(per)}x per trajectory; at 5 s {p5[0]:.3f} against {b5[0]:.3f} mm "
        f"(max {p5[1]:.2f} against {b5[1]:.2f}). "
    )
    if p10[0] > b10[0]:
        text += (
            f"**On RMSE the backlash inverse is the stronger controller: the lab policy loses to it**"
            f"{' (it keeps the lower max error)' if p10[1] < b10[1] else ''}."
        )
    else:
        text += "The lab policy stays ahead of the backlash inverse."
    return text


def run_backlash_baseline(folder: str | Path | None = None, *, robustness: bool = False) -> str:
    """:func:`backlash_baseline` with notebook 03's settings (its seeds, runs and gain grid,
    reduced under ``TDCR_FAST=1``; the 10 s trajectories and the 5 s sweep's) and the shipped
    lab policy, into ``folder`` (default :func:`~tdcr_lib.report.figures_dir`); returns the
    table and its text; with ``robustness``, also :func:`backlash_robustness` (the payload helix
    at 0 and 20 g, 3 runs from seed 200, and the band given at 0.5 and 1.5 x). ``python -m
    tdcr_lib backlash-baseline [--robustness]`` runs it (about 4 min on 2 cores, 7 with it)."""
    from ..pretrained import load_pretrained
    from ..report import fast_mode, figures_dir
    from ..rods.spec import RobotSpec

    fast = fast_mode()
    spec, regime = RobotSpec.paper(3), Regime.lab()
    shape = load_pretrained("shape_node", n_segments=3)
    S = Setup(
        spec,
        shape,
        gains=(0.7, 1.0) if fast else study.GAINS,
        n_runs=2 if fast else 5,
        n_tune_runs=2 if fast else 3,
        seed=0,
        folder=Path(folder) if folder is not None else figures_dir(),
    )
    tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
    policies = lab_policies(spec, shape, regime, ["shipped"], servo_tau=tau)
    policies = {LAB: policies["shipped"]}
    refs = study.trajectories_at(10.0, regime.dt)
    fast_all = study.trajectories_at(5.0, regime.dt)
    fast_refs = {t: fast_all[t] for t in (("circle", "s_shape") if fast else fast_all)}
    found, md = backlash_baseline(S, regime, policies, refs, fast_refs, tr.helix(len(refs["circle"])), tau)
    out = md + "\n" + backlash_text(found, LAB)
    if robustness:
        runs = 1 if fast else 3
        _, rob = backlash_robustness(
            S, regime, policies, found, refs, tau, period=10.0, n_payload_runs=runs, payload_seed=200
        )
        out += "\n\n" + rob
    return out


RESIDUAL = "Control-NODE (lab, residual on the backlash inverse)"
INVERSE_GAINS = (0.2, 0.3, 0.4, 0.5, 0.7, 1.0)
"""The backlash inverse's gain grid in :func:`residual_study`: the shared grid
(:data:`~tdcr_lib.experiments.study.GAINS`) bottoms out at 0.5, and the inverse, whose tip
estimate is better, tracks best below it."""


def tuned_backlash_inverse(
    spec,
    shape_node,
    regime,
    tune_ref: np.ndarray,
    servo_tau: float,
    band: float,
    *,
    gains: Sequence[float] = INVERSE_GAINS,
    n_runs: int,
    seed: int,
    **law_kw,
) -> tuple[float, Any]:
    """The backlash inverse (the compensated Jacobian on ``shape_node`` told ``servo_tau`` and the
    band ``band``, m) with its gain tuned over ``gains`` on ``tune_ref`` (``n_runs`` runs of the
    truth robot in ``regime`` from ``seed``; the callers pass their setup's seed + 100, as every
    classical row is tuned; ``law_kw``, further arguments of the law, e.g. its offset filter):
    ``(gain, controller)``."""

    def make(g):
        return study.classical_controller(
            study.COMPENSATED, spec, shape_node, gain=g, regime=regime, servo_tau=servo_tau, backlash=band, **law_kw
        )

    gain, _ = study.tune_gain(make, tune_ref, make_sim(spec, regime), gains, spec=spec, n_runs=n_runs, seed=seed)
    return gain, make(gain)


def residual_study(
    S: Setup,
    regime,
    policies: Mapping[str, Any],
    residual,
    refs: Mapping[str, np.ndarray],
    fast_refs: Mapping[str, np.ndarray],
    tune_ref: np.ndarray,
    servo_tau: float,
    *,
    gains: Sequence[float] = INVERSE_GAINS,
    period: float = 10.0,
    n_payload_runs: int = 3,
    payload_seed: int = 200,
    jacobian_net=None,
) -> tuple[dict, str]:
    """The residual lab policy (``base_law="backlash_inverse"``) beside the law it acts on, the
    strongest classical row (:data:`OFFSET_INVERSE`, that law reading its frames through the model)
    and ``policies``: the band identified by a reversal test on ``regime``'s robot, each law's gain
    tuned on ``tune_ref`` (seed + 100) over ``gains``, the residual attached with that band and
    ``servo_tau``; all on ``refs`` (the 10 s table's runs, seed), ``fast_refs`` (seed + 5, the
    speed sweep's) and the helix at ``period`` with 0 and 20 g (``n_payload_runs`` runs from
    ``payload_seed``, as notebook 03's payload table). Writes ``table_lab_residual.md``; returns
    ``(found, markdown)`` with ``found``: the identification, the law's gain (``gain``) and the
    offset-filtered law's (``offset_gain``), the rows' names and the evaluations ``ten``,
    ``fast``, ``payload`` ({0: ev, 20: ev})."""
    ident = identify_backlash(SimRobot(S.spec, regime=regime))
    band = ident["band"]
    residual.attach(S.shape_node, regime, servo_tau=servo_tau, backlash=band, jacobian_net=jacobian_net)
    if residual.config.base_gain not in gains:
        gains = (*gains, residual.config.base_gain)
    sim = make_sim(S.spec, regime)
    tuned = {
        c: tuned_backlash_inverse(
            S.spec,
            S.shape_node,
            regime,
            tune_ref,
            servo_tau,
            band,
            gains=gains,
            n_runs=S.n_tune_runs,
            seed=S.seed + 100,
            **kw,
        )  # fmt: skip
        for c, kw in INVERSE_ROWS.items()
    }
    gain, law = tuned[BACKLASH_INVERSE]
    rows = {**policies, BACKLASH_INVERSE: law, OFFSET_INVERSE: tuned[OFFSET_INVERSE][1], RESIDUAL: residual}
    ten = study.evaluate(rows, refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed, progress=False)
    fast = study.evaluate(rows, fast_refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed + 5, progress=False)
    pay = _helix_payloads(rows, S.spec, regime, period, n_payload_runs, payload_seed, progress=False)
    names = list(refs)
    table = []
    for c in rows:
        label = f"{c}, K = {tuned[c][0]:g}" if c in tuned else c
        light, heavy = pay[0].cell(c, "helix").mean_rmse, pay[20].cell(c, "helix").mean_rmse
        table.append([label, *_ten_fast_cells(c, names, ten, fast), f"{light:.3f} / {heavy:.3f} ({heavy / light:.2f})"])
    periods = [len(refs[names[0]]) * regime.dt, len(fast_refs[next(iter(fast_refs))]) * regime.dt]
    head = ["controller", *(S.names.get(t, t) for t in names)]
    head += [f"{periods[0]:.0f} s mean / max", f"{periods[1]:.0f} s mean / max", "helix 0 g / 20 g (ratio)"]
    md = markdown_table(head, table)
    title = (
        f"Lab regime: the residual lab policy on the backlash inverse (band {band * 1e3:.3f} mm, reversal test) "
        f"beside its law, the law reading its frames through the model (the offset filter) and the lab policy; RMSE "
        f"mean over axes (max error), {S.n_runs} runs, mm; the residual's law on "
        f"{'the fitted Jacobian (JacobianNet)' if jacobian_net is not None else 'central differences'}, the laws' "
        "rows on central differences"
    )
    (S.folder / "table_lab_residual.md").write_text(
        f"# {title}\n\nRegenerate: `python -m tdcr_lib residual-policy`.\n\n{md}"
    )
    found = {"ident": ident, "gain": gain, "offset_gain": tuned[OFFSET_INVERSE][0], "rows": list(rows)}
    return {**found, "ten": ten, "fast": fast, "payload": pay}, md


def residual_text(found: Mapping, policy: str = LAB, ev_lab=None) -> str:
    """What :func:`residual_study`'s table says, from its numbers: the residual policy against
    its law, against the strongest classical row (the better of the law and, where it ran,
    :data:`OFFSET_INVERSE`, at 10 s) and against ``policy``, who wins and by how much; with
    ``ev_lab`` (notebook 03's 10 s table, the same runs) also the residual's ratios to the rows
    the issue's targets name, per trajectory, against :data:`~tdcr_lib.experiments.study.LAB_POLICY_TARGETS`."""
    ten, fast, pay = found["ten"], found["fast"], found["payload"]
    r, b = RESIDUAL, BACKLASH_INVERSE
    r10, b10, p10 = ten.summary(r), ten.summary(b), ten.summary(policy)
    r5, b5 = fast.summary(r), fast.summary(b)
    per = [ten.cell(r, t).mean_rmse / ten.cell(b, t).mean_rmse for t in ten.trajectories]

    def ratio(c):
        return pay[20].cell(c, "helix").mean_rmse / pay[0].cell(c, "helix").mean_rmse

    text = (
        f"At the 10 s period the residual policy tracks at {r10[0]:.3f} mm mean RMSE (max {r10[1]:.2f}), its law "
        f"alone (K = {found['gain']:g}) at {b10[0]:.3f} (max {b10[1]:.2f}) and {policy} at {p10[0]:.3f} "
        f"(max {p10[1]:.2f}): {r10[0] / b10[0]:.2f}x the law on the mean, {value_range(per)}x per "
        f"trajectory, and {r10[0] / p10[0]:.2f}x {policy}. At 5 s: {r5[0]:.3f} against {b5[0]:.3f} mm (max "
        f"{r5[1]:.2f} against {b5[1]:.2f}). Under the 20 g payload the residual's helix RMSE is {ratio(r):.2f}x its "
        f"0 g one, the law's {ratio(b):.2f}x, {policy}'s {ratio(policy):.2f}x. "
    )
    o = OFFSET_INVERSE
    strongest = min([c for c in (b, o) if c in ten.controllers], key=lambda c: ten.summary(c)[0])
    if o in ten.controllers:
        o10, o5 = ten.summary(o), fast.summary(o)
        heavy = {c: pay[20].cell(c, "helix").mean_rmse for c in (r, o)}
        text += (
            f"The law reading its frames through the model (the offset filter, K = {found['offset_gain']:g}) tracks "
            f"at {o10[0]:.3f} mm (max {o10[1]:.2f}) at 10 s, {o10[0] / b10[0]:.2f}x the law, and at {o5[0]:.3f} "
            f"(max {o5[1]:.2f}) at 5 s; under 20 g its helix RMSE is {ratio(o):.2f}x its 0 g one, {heavy[o]:.3f} "
            f"against the residual's {heavy[r]:.3f} mm. "
        )
    s10 = ten.summary(strongest)[0]
    if r10[0] < s10:
        name = "" if strongest == b else f" ({strongest})"
        gain = (1 - r10[0] / s10) * 100
        text += f"**The residual policy beats the strongest classical row{name} at 10 s by {gain:.0f} %.**"
    elif strongest == b:
        text += f"**The residual policy does not beat its law at 10 s ({r10[0]:.3f} against {b10[0]:.3f} mm).**"
    else:
        law = (
            f"The residual beats its law at 10 s by {(1 - r10[0] / b10[0]) * 100:.0f} %, "
            if r10[0] < b10[0]
            else f"The residual does not beat its law at 10 s ({r10[0]:.3f} against {b10[0]:.3f} mm), "
        )
        text += (
            law + f"**and it loses to the strongest classical row ({strongest}): {r10[0] / s10:.2f}x its RMSE at 10 s "
            f"({r10[0]:.3f} against {s10:.3f} mm).**"
        )
    if ev_lab is not None:
        lim, tt = study.LAB_POLICY_TARGETS, study.tracking_targets(ten, r, reference=ev_lab)
        trajs, unc, comp, mx = tt.trajectories, tt.to_uncompensated, tt.to_compensated, tt.max_error
        text += (
            f" Against the rows the issue's targets name ({', '.join(trajs)}): RMSE over the best uncompensated law "
            f"{' / '.join(f'{u:.2f}' for u in unc)} (<= {lim['to_uncompensated']}), over the compensated Jacobian "
            f"{' / '.join(f'{c:.2f}' for c in comp)} (<= {lim['to_compensated']}), max error "
            f"{' / '.join(f'{m:.1f}' for m in mx)} mm (<= {lim['max_error_mm']:g}): {tt.met} of {tt.total} met."
        )
    return text


def run_residual_study(folder: str | Path | None = None, *, checkpoint: str | Path | None = None) -> str:
    """:func:`residual_study` with notebook 03's seeds and runs (reduced under ``TDCR_FAST=1``)
    on the shipped residual policy (``load_pretrained("control_node", 3, variant="lab_residual")``)
    or ``checkpoint`` (its law on the shipped fitted Jacobian, as notebook 03 runs it), beside the
    shipped lab policy, into ``folder`` (default
    :func:`~tdcr_lib.report.figures_dir`); returns the table and its text. ``python -m tdcr_lib
    residual-policy [--checkpoint PATH]`` runs it (about 8 min on 2 cores)."""
    from ..learning.checkpoint import load_checkpoint
    from ..pretrained import load_pretrained, model_from_checkpoint
    from ..report import fast_mode, figures_dir
    from ..rods.spec import RobotSpec

    fast = fast_mode()
    spec, regime = RobotSpec.paper(3), Regime.lab()
    shape = load_pretrained("shape_node", n_segments=3)
    S = Setup(
        spec,
        shape,
        gains=study.GAINS,
        n_runs=2 if fast else 5,
        n_tune_runs=2 if fast else 3,
        seed=0,
        folder=Path(folder) if folder is not None else figures_dir(),
    )
    tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
    policies = {LAB: lab_policies(spec, shape, regime, ["shipped"], servo_tau=tau)["shipped"]}
    if checkpoint is None:
        residual = load_pretrained("control_node", n_segments=3, variant="lab_residual")
    else:
        residual = model_from_checkpoint(load_checkpoint(checkpoint, "control_node"), path=checkpoint)
    refs = study.trajectories_at(10.0, regime.dt)
    fast_all = study.trajectories_at(5.0, regime.dt)
    fast_refs = {t: fast_all[t] for t in (("circle", "s_shape") if fast else fast_all)}
    found, md = residual_study(
        S,
        regime,
        policies,
        residual,
        refs,
        fast_refs,
        tr.helix(len(refs["circle"])),
        tau,
        gains=(0.3, 0.5) if fast else INVERSE_GAINS,
        n_payload_runs=1 if fast else 3,
        jacobian_net=load_pretrained("jacobian_net", n_segments=3),
    )
    return md + "\n" + residual_text(found)


def dropout(S: Setup, name: str, controller, regime, refs: Mapping, ev_base, loss: float) -> tuple:
    """``controller`` with ``loss`` of the frames lost; returns the evaluation, the ratio of its
    mean RMSE to ``ev_base``'s (the same runs with the rig's own frame loss) and a sentence with
    both numbers and the share of steps the loop held its command."""
    sim = make_sim(S.spec, regime.replace(frame_loss=loss))
    drop = study.evaluate({name: controller}, refs, sim, spec=S.spec, n_runs=S.n_runs, seed=S.seed, progress=False)
    ratio = drop.mean_over_trajectories(name) / ev_base.mean_over_trajectories(name)
    runs = [r for t in drop.trajectories for r in drop.cell(name, t).results]
    held = np.mean([r.held_steps / (len(r.targets) + 10) for r in runs])
    text = (
        f"Marker dropout: {name} with {loss * 100:.0f} % of frames lost ({held:.0%} of steps held), mean RMSE "
        f"{drop.mean_over_trajectories(name):.3f} mm against {ev_base.mean_over_trajectories(name):.3f} mm with the "
        f"lab's {regime.frame_loss * 100:.0f} % (ratio {ratio:.2f}, target at most 2)."
    )
    return drop, ratio, text


def recipe_ablation(
    S: Setup,
    regime,
    ablations: Mapping[str, str],
    refs: Mapping,
    shipped_policy,
    period: float,
    *,
    sweep: Mapping,
    pay_evs: Mapping,
    n_payload_runs: int,
    payload_seed: int,
    servo_tau: float | None = None,
) -> tuple[list, str]:
    """The lab policies trained with one ingredient of the recipe removed (``lab_<name>``, at
    the shipped policy's budget) beside the shipped lab policy (the full recipe), each where the
    ingredients act: on ``refs`` at ``period`` (the headline), at the fastest period of ``sweep``
    (its trajectories, seed + period as there) and on the helix with the lightest and the heaviest
    payload of ``pay_evs`` (``n_payload_runs`` runs from ``payload_seed``, as
    :func:`payload_helix`). ``shipped_policy`` runs in the same runs as the rows (same starts and
    robot seeds), so the rows differ only by the ingredient. A row told its plant is told the lag
    ``servo_tau`` identified on ``regime``'s robot (identified here when not given).

    Writes ``table_lab_policy_ablation.md`` (with the legend of ``ablations``); returns the rows
    ``[policy, mean RMSE, max error, fast mean RMSE, fast max error, helix light, helix heavy,
    heavy / light]`` (the shipped policy first, then the ablations in order) and the markdown.
    An ablation trained at another budget than the shipped policy is refused: its row would
    measure the budget as well as the ingredient."""
    from ..pretrained import load_pretrained

    shipped_iterations = shipped_policy.checkpoint_metadata["train_config"]["iterations"]
    shipped = f"shipped lab Control-NODE (the full recipe, {shipped_iterations} it.)"
    policies = {shipped: shipped_policy}
    for name in ablations:
        p = load_pretrained("control_node", n_segments=S.spec.n_segments, variant=f"lab_{name}")
        it = p.checkpoint_metadata["train_config"]["iterations"]
        if it != shipped_iterations:
            raise ValueError(
                f"the ablation row {name!r} was trained {it} iterations, the shipped lab policy "
                f"{shipped_iterations}: retrain it (python -m tdcr_lib sweep --jobs control_node_lab_{name}_3seg)"
            )
        study.attach_policy(p, S.shape_node.inference_engine(), regime, servo_tau=servo_tau)
        policies[f"lab Control-NODE, {name.replace('_', ' ')}"] = p
    fast_p = min(sweep)
    fast_refs = {n: r for n, r in study.trajectories_at(fast_p, regime.dt).items() if n in sweep[fast_p].trajectories}
    light, heavy = min(pay_evs), max(pay_evs)
    helix = {"helix": tr.helix(int(round(period / regime.dt)))}
    run = lambda refs_, seed, n, **kw: study.evaluate(  # noqa: E731
        policies, refs_, make_sim(S.spec, regime, **kw), spec=S.spec, n_runs=n, seed=seed, progress=False
    )
    ev, ev_fast = run(refs, S.seed, S.n_runs), run(fast_refs, S.seed + int(fast_p), S.n_runs)
    ev_light = run(helix, payload_seed, n_payload_runs, payload=light * 1e-3)
    ev_heavy = run(helix, payload_seed, n_payload_runs, payload=heavy * 1e-3)

    def row(label, e, e_fast, e_light, e_heavy, c):
        h0, h1 = e_light.cell(c, "helix").mean_rmse, e_heavy.cell(c, "helix").mean_rmse
        mean = float(np.mean([e.cell(c, t).mean_rmse for t in refs]))
        fast = float(np.mean([e_fast.cell(c, t).mean_rmse for t in fast_refs]))
        return [
            label,
            mean,
            max(e.cell(c, t).max_error for t in refs),
            fast,
            max(e_fast.cell(c, t).max_error for t in fast_refs),
            h0,
            h1,
            h1 / h0,
        ]

    rows = [row(c, ev, ev_fast, ev_light, ev_heavy, c) for c in policies]  # the shipped policy first
    assert all(len(r) == len(RECIPE_FIELDS) for r in rows)  # RECIPE_COLUMN indexes these rows
    cols = ["policy", f"mean RMSE, {period:.0f} s", f"max error, {period:.0f} s"]
    cols += [f"mean RMSE, {fast_p:.0f} s", f"max error, {fast_p:.0f} s"]
    cols += [f"helix {light:g} g", f"helix {heavy:g} g", f"{heavy:g} g / {light:g} g"]
    md = markdown_table(cols, rows)
    title = (
        f"Ablation of the lab Control-NODE's recipe (lab regime; {', '.join(refs)} at {period:.0f} s and "
        f"{fast_p:.0f} s, {S.n_runs} runs; helix at {period:.0f} s, {n_payload_runs} runs per mass; RMSE in mm)"
    )
    legend = "\n".join(f"- `{k}`: {v}" for k, v in ablations.items())
    (S.folder / "table_lab_policy_ablation.md").write_text(f"# {title}\n\n{md}\n{legend}\n")
    return rows, md


RECIPE_FIELDS = ("policy", "10 s", "10 s max", "5 s", "5 s max", "helix light", "helix heavy", "payload")
"""What each entry of a :func:`recipe_ablation` row is: the policy, the mean RMSE and the max
error at the headline period and at the sweep's fastest, the helix's RMSE with the lightest and
the heaviest payload, and their ratio."""
RECIPE_COLUMN = {metric: RECIPE_FIELDS.index(metric) for metric in ("10 s", "5 s", "payload")}
"""Where in a :func:`recipe_ablation` row each :data:`~tdcr_lib.control.control_lab.ABLATION_METRIC` is."""


def payload_helix(
    S: Setup, rows: Mapping, regime, payloads_g: Sequence[float], period: float, n_runs: int, seed: int
) -> tuple[dict, dict, str]:
    """``rows`` on the helix at ``period`` with each payload (g) on the tip, unknown to all
    (``n_runs`` runs from ``seed``). Writes ``table_lab_payload.md`` and
    ``fig_lab_payload.png``; returns the evaluations
    by payload, the heaviest / none RMSE ratio per row and the markdown."""
    helix = tr.helix(int(round(period / regime.dt)))
    evs = {}
    for g in payloads_g:
        sim = make_sim(S.spec, regime, payload=g * 1e-3)
        evs[g] = study.evaluate(rows, {"helix": helix}, sim, spec=S.spec, n_runs=n_runs, seed=seed, progress=False)

    def spread(g, c):  # std over runs of the mean RMSE over axes
        return np.std([np.mean([m[f"rmse_{a}"] for a in "xyz"]) for m in evs[g].cell(c, "helix").runs])

    table = [[g] + [f"{evs[g].cell(c, 'helix').mean_rmse:.3f} ± {spread(g, c):.3f}" for c in rows] for g in payloads_g]
    heavy, none = payloads_g[-1], payloads_g[0]
    ratio = {c: evs[heavy].cell(c, "helix").mean_rmse / evs[none].cell(c, "helix").mean_rmse for c in rows}
    md = markdown_table(["payload (g)"] + [f"{c}: mean RMSE ± std over runs" for c in rows], table)
    md += f"\n{heavy} g / {none} g: " + ", ".join(f"{c} {v:.2f}" for c, v in ratio.items()) + "\n"
    title = f"Payload helix, lab regime ({period:.0f} s, {n_runs} runs per mass; mm)"
    (S.folder / "table_lab_payload.md").write_text(f"# {title}\n\n{md}")
    plots.against_payload(
        {c: [evs[g].cell(c, "helix").mean_rmse for g in payloads_g] for c in rows},
        payloads_g,
        title=f"Helix in the lab regime ({period:.0f} s period) with an unknown payload",
        path=S.folder / "fig_lab_payload.png",
    )
    return evs, ratio, md


def verdict(ev, best_classical: str, label: str, names: Mapping, policy: str = "Control-NODE") -> str:
    """One sentence: who has the lowest mean RMSE over the trajectories, ``policy`` or the best
    classical row, with the numbers, and the best row per trajectory."""
    cn, cl = ev.mean_over_trajectories(policy), ev.mean_over_trajectories(best_classical)
    who = f"the {policy}" if cn < cl else best_classical
    return (
        f"In the {label} the lowest mean RMSE over the four trajectories is {who}'s: {policy} {cn:.3f} mm, "
        f"best classical ({best_classical}) {cl:.3f} mm, ratio {cn / cl:.2f}. Per trajectory the best row is "
        + ", ".join(f"{names[n]}: {ev.best(n)}" for n in ev.trajectories)
        + "."
    )


def lab_targets(
    ev_lab, ev_paper, sweep: Mapping, pay_ratio: Mapping, meta_lab: Mapping, names: Mapping
) -> study.Targets:
    """The lab Control-NODE's targets, each with its number: per trajectory at the 10 s
    period at most 0.7x the best uncompensated law, at most the compensated Jacobian and within
    3 mm; within 5 mm at the sweep's fastest period; in the paper regime the better policy
    within 1.1x the best feedback baseline and open loop and within 2 mm; the heaviest payload
    at most 1.25x none; the training at most 45 min. Where the paper regime has the residual lab
    policy, its own paper-regime rows too, labelled reported (the issue's target names the two
    other policies)."""
    targets, lim = study.Targets(), study.LAB_POLICY_TARGETS
    tt = study.tracking_targets(ev_lab, LAB)
    for n, unc, to_unc, to_comp, peak in zip(
        tt.trajectories, tt.laws, tt.to_uncompensated, tt.to_compensated, tt.max_error
    ):
        targets.at_most(f"lab 10 s, {names[n]}: RMSE / best uncompensated ({unc})", to_unc, lim["to_uncompensated"])
        targets.at_most(f"lab 10 s, {names[n]}: RMSE / compensated Jacobian", to_comp, lim["to_compensated"])
        targets.at_most(f"lab 10 s, {names[n]}: max error", peak, lim["max_error_mm"], " mm")
    fast_p = min(sweep)
    targets.at_most(
        f"lab {fast_p:.0f} s: max error ({', '.join(sweep[fast_p].trajectories)})",
        max(sweep[fast_p].cell(LAB, t).max_error for t in sweep[fast_p].trajectories),
        lim["fast_max_error_mm"],
        " mm",
    )
    better = min(("Control-NODE", LAB), key=ev_paper.mean_over_trajectories)
    feedback = [c for c in ev_paper.controllers if c in study.CLASSICAL and c != study.OPEN_LOOP]
    best_fb = min(feedback, key=ev_paper.mean_over_trajectories)
    fb, ol = ev_paper.mean_over_trajectories(best_fb), ev_paper.mean_over_trajectories(study.OPEN_LOOP)
    # the target is on the better of the two policies above; the residual lab policy, a third
    # shipped policy, is reported beside it where the paper table ran it
    paper_rows = [(better, f"paper regime: better policy ({better})", f"paper regime: {better} max error")]
    if RESIDUAL in ev_paper.controllers:
        label = "paper regime, reported: the residual lab policy"
        paper_rows.append((RESIDUAL, label, f"{label}: max error"))
    for c, label, max_label in paper_rows:
        m = ev_paper.mean_over_trajectories(c)
        targets.at_most(f"{label} / best feedback baseline ({best_fb})", m / fb, lim["paper_to_baseline"])
        tail = ", the best baseline" if c == better else ""
        targets.at_most(f"{label} / open loop (Shape-NODE){tail}", m / ol, lim["paper_to_baseline"])
        targets.at_most(max_label, ev_paper.max_over_trajectories(c), lim["paper_max_error_mm"], " mm")
    targets.at_most("lab payload helix: 20 g RMSE / 0 g RMSE", pay_ratio[LAB], lim["payload_ratio"])
    targets.at_most(
        "lab policy full training (min, recorded)",
        meta_lab["metrics"]["seconds_total"] / 60,
        lim["training_min"],
        " min",
    )
    return targets


def why_text(ev_paper, ev_lab, noise: float) -> str:
    """Why the rows order as they do in each regime, written from the numbers."""
    open_paper = ev_paper.mean_over_trajectories(study.OPEN_LOOP)
    fb_paper = min(ev_paper.mean_over_trajectories(c) for c in ev_paper.controllers if c != study.OPEN_LOOP)
    unc = min(study.UNCOMPENSATED, key=ev_lab.mean_over_trajectories)
    return (
        f"Why: in the paper regime any feedback law reaches its target within one period, so the feedback rows "
        f"sit near the {noise * 1e3:.2f} mm measurement noise (best {fb_paper:.3f} mm: the tuned feedforward laws "
        f"filter some of it), and open loop, which never reads the noisy tip, gets {open_paper:.3f} mm: on the "
        f"unloaded truth robot the Shape-NODE's own tip error is far below the camera noise, so in that regime the "
        f"model beats the measurement. In the lab regime a law that ignores the servo lag and the old frame trails "
        f"the reference (best uncompensated, {unc}: {ev_lab.mean_over_trajectories(unc):.3f} mm), the compensated "
        f"law predicts the tip over the latency and inverts the identified lag "
        f"({ev_lab.mean_over_trajectories(study.COMPENSATED):.3f} mm), and the shipped "
        f"Control-NODE, trained through a plant that moves instantly, does neither "
        f"({ev_lab.mean_over_trajectories('Control-NODE'):.3f} mm). Open loop, blind, now keeps every actuation error "
        f"(its commands run ahead of the lagging, speed-limited servos, and the backlash is never seen): "
        f"{ev_lab.mean_over_trajectories(study.OPEN_LOOP):.3f} mm, the worst row."
    )


def lab_policy_text(ev_paper, ev_lab) -> str:
    """The lab Control-NODE against the compensated Jacobian, the best uncompensated law and the
    paper's policy in both regimes, and the residual lab policy in the paper regime where it ran;
    written from the numbers."""
    unc = min(study.UNCOMPENSATED, key=ev_lab.mean_over_trajectories)
    feedback = [c for c in ev_paper.controllers if c in study.CLASSICAL and c != study.OPEN_LOOP]
    best_fb = min(feedback, key=ev_paper.mean_over_trajectories)
    lab_mean, comp_mean = ev_lab.mean_over_trajectories(LAB), ev_lab.mean_over_trajectories(study.COMPENSATED)
    m = ev_paper.mean_over_trajectories
    return (
        f"The lab Control-NODE, trained through the rig's known actuation with what a lab cannot know randomised, "
        f"tracks at {lab_mean:.3f} mm mean RMSE over the four trajectories in the lab regime (10 s period), against "
        f"{comp_mean:.3f} mm for the compensated Jacobian (ratio {lab_mean / comp_mean:.2f}), "
        f"{ev_lab.mean_over_trajectories(unc):.3f} mm for the best uncompensated law ({unc}) and "
        f"{ev_lab.mean_over_trajectories('Control-NODE'):.3f} mm for the paper's policy. In the paper regime it is "
        f"{m(LAB):.3f} mm (trained for a lagging 10 Hz rig, it over-drives a robot that reaches every command), the "
        f"paper's policy {m('Control-NODE'):.3f} mm, the best feedback law {m(best_fb):.3f} mm and open loop "
        f"{m(study.OPEN_LOOP):.3f} mm."
    ) + (
        ""
        if RESIDUAL not in ev_paper.controllers
        else f" The residual lab policy, on a law that has no lag or play to compensate here, tracks at "
        f"{m(RESIDUAL):.3f} mm (max {ev_paper.max_over_trajectories(RESIDUAL):.2f} mm): "
        f"{m(RESIDUAL) / m(best_fb):.2f}x the best feedback law and {m(RESIDUAL) / m(study.OPEN_LOOP):.1f}x open loop."
    )


def section(
    S: Setup,
    *,
    meta: Mapping,
    meta_lab: Mapping,
    noise: float,
    n_points: int,
    lab_period: float,
    n_payload_runs: int,
    sweep_traj: Sequence[str],
    gains: Mapping[str, Mapping[str, float]],
    tau_nom: float,
    tables: Mapping[str, str],
    texts: Mapping[str, str],
    worst: float,
) -> str:
    """Notebook 03's part of ``results.md``: ``tables`` (``table2``, ``compare_paper``,
    ``saturation``, ``table2_lab``, ``targets``, ``recipe``, ``payload``, ``sweep``, ``ablation``, ``effects``,
    ``backlash``, ``residual``) and ``texts`` (``paper``, ``lab``, ``why``, ``lab_policy``, ``effects``,
    ``backlash``, ``residual``, ``dropout``) in their places."""
    m, ml = meta["metrics"], meta_lab["metrics"]
    k = lambda g: ", ".join(f"{c} K = {v:g}" for c, v in g.items())  # noqa: E731
    return f"""## Trajectory tracking, Table II (notebook 03)

Shipped Control-NODE (`data/models/control_node_3seg.pt`: {meta["train_config"]["iterations"]} iterations, horizon
M = {meta["model_config"]["horizon"]}, trained on random targets through the shipped 3-segment Shape-NODE in
{m["seconds_total"] / 60:.1f} min, {m["seconds_per_iteration"] * 1e3:.0f} ms/iteration) in closed
loop on the truth robot; {S.n_runs} runs per trajectory (noise seeds and random start states), z = 120 mm. mm.

**Paper regime** (`Regime.paper()`: quasi-static, {noise * 1e3:.2f} mm tip noise, {n_points} points per period), the
Control-NODE pooled over runs beside the paper's:

{tables["table2"]}
Every controller in the same loop (RMSE per axis, mean ± std over runs; gains tuned on a helix, not evaluated:
{k(gains["paper"])}):

{tables["compare_paper"]}
{texts["paper"]}

Steps with an action at its bound, paper regime (the robot is redundant: 9 tendons for a 3-D tip, so a
controller may drift along the tip's null space until a tendon stops at its bound, where it no longer helps):

{tables["saturation"]}

**Lab regime** (`Regime.lab()`: 10 Hz, servo lag 0.15 s and speed limits 10/20 mm/s, 0.2 mm tendon backlash, the
frame one period old, 2 % lost frames, calibrated camera; {lab_period:.0f} s period, 100 points; gains tuned again:
{k(gains["lab"])}; identified servo lag {tau_nom:.3f} s):

{tables["table2_lab"]}
{texts["lab"]}

{texts["why"]}

{texts["lab_policy"]}

The lab Control-NODE's targets (`data/models/control_node_lab_3seg.pt`: {meta_lab["train_config"]["iterations"]}
iterations, {ml["seconds_total"] / 60:.1f} min on {meta_lab["machine"]["cpu"]}, {meta_lab["machine"]["cores"]} cores):

{tables["targets"]}
Ablation of its recipe ({lab_period:.0f} s period; mm):

{tables["recipe"]}
Payload helix, lab regime ({n_payload_runs} runs per mass; mm):

{tables["payload"]}

Speed sweep ({", ".join(S.names[t] for t in sweep_traj)}):

{tables["sweep"]}
Ablation (one effect at a time; mm):

{tables["ablation"]}
Ablation (one effect *off* at a time, every other on; mm), the lab Control-NODE beside the classical laws:

{tables["effects"]}
{texts["effects"]}

The strongest classical row: the compensated Jacobian with the backlash identified by a reversal test and
inverted (`table_lab_backlash.md`, `fig_lab_backlash.png`; mm):

{tables["backlash"]}
{texts["backlash"]}

The residual lab policy on the backlash inverse, beside its law (gain tuned down to 0.2) and the lab policy
(`table_lab_residual.md`, `fig_lab_residual_training.png`; mm):

{tables["residual"]}
{texts["residual"]}

{texts["dropout"]}

Largest Control-NODE RMSE of any axis in the paper regime: {worst:.3f} mm.
Figures: `fig_traj.png`, `fig_control_training.png`, `fig_lab_actuation.png`, `fig_lab_policy_training.png`,
`fig_lab_error.png`, `fig_speed_sweep.png`, `fig_lab_payload.png`, `fig_lab_backlash.png`,
`fig_lab_residual_training.png`.
Regenerate: `python -m tdcr_lib reproduce --only 03`.
"""


def check_claims(
    ev_paper,
    ev_lab,
    *,
    best_classical: str,
    best_uncomp: str,
    drop_ratio: float,
    ablation: Mapping,
    recipe_rows: Sequence,
    ablations_of_rows: Sequence[str],
    sweep: Mapping,
    pay_ratio: Mapping,
) -> list[str]:
    """What notebook 03 claims of the shipped policies, raising :class:`AssertionError` (with
    the numbers) at the first that fails; returns the claims checked. The paper's Table II on
    every Control-NODE cell; the lab regime separating the controllers (the best classical row
    1.2x worse than in the paper regime, open loop 1.5x worse than it on every trajectory, the
    uncompensated rows spread 1.2x); 30 % dropout within 2x; the lab's effects together
    costing the best classical row 1.2x; and the lab Control-NODE's targets that it meets, at
    their thresholds (at or below the compensated Jacobian on every trajectory, at most 0.7x
    the best uncompensated law over the four, within 3 mm on the circle, the square and the ellipse, within
    5 mm at the sweep's fastest period, a 20 g payload costing at most 1.25x, and each
    ingredient of its recipe, named in ``ablations_of_rows`` in the order of ``recipe_rows``,
    worth its place where it acts: :data:`~tdcr_lib.control.control_lab.ABLATION_METRIC`)."""
    checked = []

    def claim(ok: bool, text: str) -> None:
        if not ok:
            raise AssertionError(text)
        checked.append(text)

    for n in ev_paper.trajectories:
        pooled, paper = ev_paper.cell("Control-NODE", n).pooled, study.PAPER_TABLE2[n]
        for i, a in enumerate("xyz"):
            claim(pooled[f"rmse_{a}"] <= paper[i], f"{n} RMSE {a}: {pooled[f'rmse_{a}']:.3f} vs the paper's {paper[i]}")
            claim(
                pooled[f"std_{a}"] <= paper[3 + i],
                f"{n} STD {a}: {pooled[f'std_{a}']:.3f} vs the paper's {paper[3 + i]}",
            )
    best_paper = min((c for c in ev_paper.controllers if c in study.CLASSICAL), key=ev_paper.mean_over_trajectories)
    cl_paper, cl_lab = ev_paper.mean_over_trajectories(best_paper), ev_lab.mean_over_trajectories(best_classical)
    claim(cl_lab > 1.2 * cl_paper, f"best classical: lab {cl_lab:.3f} mm > 1.2 x paper {cl_paper:.3f} mm")
    for n in ev_lab.trajectories:
        ol, bc = ev_lab.cell(study.OPEN_LOOP, n).mean_rmse, ev_lab.cell(best_classical, n).mean_rmse
        claim(ol > 1.5 * bc, f"lab {n}: open loop {ol:.3f} mm > 1.5 x the best classical {bc:.3f} mm")
    spread = max(ev_lab.mean_over_trajectories(c) for c in study.UNCOMPENSATED) / cl_lab
    claim(spread > 1.2, f"lab: the uncompensated rows spread {spread:.2f}x > 1.2x")
    claim(drop_ratio <= 2.0, f"30 % dropout: {drop_ratio:.2f}x <= 2x")
    full, none = (ablation[k].mean_over_trajectories(best_classical) for k in ("all (lab)", "none (10 Hz, noise only)"))
    claim(full > 1.2 * none, f"lab effects together: {full:.3f} mm > 1.2 x {none:.3f} mm")
    for n in ev_lab.trajectories:
        lab, comp = ev_lab.cell(LAB, n).mean_rmse, ev_lab.cell(study.COMPENSATED, n).mean_rmse
        claim(lab <= comp, f"lab {n}: lab Control-NODE {lab:.3f} mm <= compensated {comp:.3f} mm")
    lim = study.LAB_POLICY_TARGETS
    lab_mean, unc = ev_lab.mean_over_trajectories(LAB), ev_lab.mean_over_trajectories(best_uncomp)
    claim(
        lab_mean <= lim["to_uncompensated"] * unc,
        f"lab: lab Control-NODE {lab_mean:.3f} mm <= {lim['to_uncompensated']:g} x {best_uncomp} {unc:.3f} mm",
    )
    for n in ("circle", "square", "ellipse"):  # the S-shape misses 3 mm (the targets table)
        if n in ev_lab.trajectories:
            e = ev_lab.cell(LAB, n).max_error
            claim(
                e <= lim["max_error_mm"],
                f"lab {n}: lab Control-NODE max error {e:.2f} mm <= {lim['max_error_mm']:g} mm",
            )
    fast_p = min(sweep)
    e = max(sweep[fast_p].cell(LAB, t).max_error for t in sweep[fast_p].trajectories)
    claim(
        e <= lim["fast_max_error_mm"],
        f"lab {fast_p:.0f} s: lab Control-NODE max error {e:.2f} mm <= {lim['fast_max_error_mm']:g} mm",
    )
    claim(
        pay_ratio[LAB] <= lim["payload_ratio"],
        f"payload helix: lab Control-NODE 20 g / 0 g {pay_ratio[LAB]:.2f} <= {lim['payload_ratio']:g}",
    )
    from ..control.control_lab import ABLATION_METRIC

    for name, row in zip(ablations_of_rows, recipe_rows[1 : len(ablations_of_rows) + 1], strict=True):
        metric = ABLATION_METRIC[name]
        i = RECIPE_COLUMN[metric]
        claim(
            row[i] > recipe_rows[0][i],
            f"recipe ({metric}): {row[0]} {row[i]:.3f} > the shipped policy {recipe_rows[0][i]:.3f}",
        )
    return checked


def rerun_paper_policy(S: Setup, iterations: int, *, retrain: bool, fast: bool, log=print):
    """Notebook 03's rerun of the paper's Control-NODE training (:func:`rerun_training` with
    the shipped recipe at ``iterations``; evaluated every 500 iterations, 50 under ``fast``);
    returns the shipped policy."""
    from ..control.control_node import ControlTrainConfig, train_control_node
    from ..learning.checkpoint import pretrained_path

    cfg = ControlTrainConfig(iterations=iterations, eval_every=50 if fast else 500, seed=S.seed) if iterations else None
    panels = [
        ("loss", "eq. 13 loss (mean between evaluations)", "log", None),
        ("val_tip_error_mm", "validation tip error after M steps (mm)", "log", None),
    ]
    return rerun_training(
        train_control_node,
        S.shape_node,
        cfg,
        pretrained_path("control_node", S.spec.n_segments),
        variant=None,
        retrain=retrain,
        fast=fast,
        panels=panels,
        title="Control-NODE training through the Shape-NODE (random targets only)",
        fig_path=S.folder / "fig_control_training.png",
        log=log,
    )


def _rerun_lab_recipe(S: Setup, make_config, iterations: int, variant: str, title: str, fig: str, **kw):
    """The rerun of a lab-plant recipe (``make_config(**fields) -> LabTrainConfig``) at
    ``iterations`` (none: the shipped curve only; under ``kw["fast"]`` 32 episodes a batch, a
    256-curve pool, 16 validation episodes, evaluated every 20 iterations, a 512-pose payload
    calibration), through :func:`rerun_training`; returns the shipped ``variant``."""
    from ..control.control_lab import train_lab_control_node
    from ..learning.checkpoint import pretrained_path

    small = dict(batch_size=32, eval_every=20, n_pool=256, n_val=16, payload_poses=512) if kw["fast"] else {}
    cfg = make_config(iterations=iterations, seed=S.seed, **small) if iterations else None
    panels = [
        ("loss", "loss (mean between evaluations)", "log", None),
        ("val_tip_error_mm", "validation tip RMSE (mm)", None, (0, 3.0)),
    ]
    path = pretrained_path("control_node", S.spec.n_segments, variant)
    return rerun_training(
        train_lab_control_node,
        S.shape_node,
        cfg,
        path,
        variant=variant,
        panels=panels,
        title=title,
        fig_path=S.folder / fig,
        **kw,
    )


def rerun_lab_policy(S: Setup, iterations: int, *, retrain: bool, fast: bool, log=print):
    """Notebook 03's rerun of the lab Control-NODE training (the shipped recipe at
    ``iterations``, reduced under ``fast``: :func:`_rerun_lab_recipe`); returns the shipped lab
    policy."""
    from ..control.control_lab import LabTrainConfig

    title = (
        "Lab Control-NODE training: episodes through the Shape-NODE and the randomised lab actuation "
        "(validation: held-out closed-loop episodes)"
    )
    return _rerun_lab_recipe(
        S, LabTrainConfig, iterations, "lab", title, "fig_lab_policy_training.png", retrain=retrain, fast=fast, log=log
    )


def rerun_residual_policy(S: Setup, iterations: int, *, retrain: bool, fast: bool, log=print):
    """Notebook 03's rerun of the residual lab policy's training (the recipe of
    :func:`~tdcr_lib.control.control_lab.residual_lab_config` at ``iterations``, reduced under
    ``fast`` as :func:`rerun_lab_policy`); returns the shipped residual policy."""
    from ..control.control_lab import residual_lab_config

    title = "Residual lab policy training (its first point: the backlash inverse alone)"
    return _rerun_lab_recipe(
        S,
        residual_lab_config,
        iterations,
        "lab_residual",
        title,
        "fig_lab_residual_training.png",
        retrain=retrain,
        fast=fast,
        log=log,
    )


def lab_policies(
    spec,
    shape_node,
    regime,
    checkpoints: Sequence[str | Path],
    servo_tau: float | None = None,
    backlash: float | None = None,
) -> dict[str, Any]:
    """Lab-policy checkpoints (``"shipped"``: the shipped lab policy) by name, each acting through
    the Shape-NODE's inference engine with the regime's latency, as notebook 03 runs them (and,
    a policy told its plant, the servo lag identified on ``regime``'s robot: ``servo_tau``; a
    residual policy, that and the band ``backlash``; identified here when not given)."""
    from ..learning.checkpoint import load_checkpoint
    from ..pretrained import load_pretrained, model_from_checkpoint

    engine = shape_node.inference_engine()
    policies = {}
    for path in checkpoints:
        if str(path) == "shipped":
            p = load_pretrained("control_node", n_segments=spec.n_segments, variant="lab")
        else:
            p = model_from_checkpoint(load_checkpoint(path, "control_node"), path=path)
        policies[str(path)] = study.attach_policy(p, engine, regime, servo_tau=servo_tau, backlash=backlash)
    return policies


def _helix_payloads(policies, spec, regime, period: float, n_runs: int, seed: int, *, progress: bool) -> dict:
    """The policies on the helix over ``period`` with no payload and with 20 g (``n_runs`` runs
    from ``seed``): ``{0: evaluation, 20: evaluation}``."""
    helix = {"helix": tr.helix(int(round(period / regime.dt)))}
    return {
        g: study.evaluate(
            policies,
            helix,
            make_sim(spec, regime, payload=g * 1e-3),
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            progress=progress,
        )
        for g in (0, 20)
    }


def score_lab_candidates(
    spec,
    shape_node,
    regime,
    checkpoints: Sequence[str | Path],
    *,
    n_runs: int = 5,
    helix_runs: int = 3,
    start_s: float = 1.0,
) -> str:
    """Lab-policy checkpoints (``"shipped"``: the shipped lab policy) scored as notebook 03 scores
    the shipped one, with its seeds: RMSE / max error (mm) per trajectory at the 10 s period
    (seed 0) and the mean, the 5 s mean and max (seed 5, the speed sweep's), and the helix at 0
    and 20 g (``helix_runs`` runs from seed 200) with the ratio; last, the 10 s max error over the four
    trajectories from ``start_s`` into the motion on (:meth:`~tdcr_lib.experiments.study.Cell.max_error_from`),
    which tells a start transient from an error along the curve. **These are the tables' own
    seeds**: for comparing candidates already trained, not for choosing a recipe to ship (that
    needs a selection set no table uses). ``python -m tdcr_lib lab-candidates`` runs it."""
    policies = lab_policies(spec, shape_node, regime, checkpoints)
    evs = {
        period: study.evaluate(
            policies,
            study.trajectories_at(period, regime.dt),
            make_sim(spec, regime),
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            progress=False,
        )
        for period, seed in ((10.0, 0), (5.0, 5))
    }
    pay = _helix_payloads(policies, spec, regime, 10.0, helix_runs, 200, progress=False)
    names = list(study.TRAJECTORY_NAMES)
    start = int(round(start_s / regime.dt))
    rows = []
    for c in policies:
        ten, five = evs[10.0], evs[5.0]
        light, heavy = pay[0].cell(c, "helix").mean_rmse, pay[20].cell(c, "helix").mean_rmse
        rows.append(
            [c]
            + [f"{ten.cell(c, t).mean_rmse:.3f} / {ten.cell(c, t).max_error:.2f}" for t in names]
            + [f"{ten.summary(c)[0]:.3f}", f"{five.summary(c)[0]:.3f} / {five.summary(c)[1]:.2f}"]
            + [f"{light:.3f}", f"{heavy / light:.3f}"]
            + [f"{max(ten.cell(c, t).max_error_from(start) for t in names):.2f}"]
        )
    head = ["policy", *(f"{study.TRAJECTORY_NAMES[t]}, 10 s" for t in names), "10 s mean", "5 s mean / max"]
    return markdown_table(head + ["helix 0 g", "20 g / 0 g", f"10 s max after the first {start_s:g} s"], rows)


SELECTION_SEED = 1000
"""The lab selection set's seed. Notebook 03's tables use seeds 0-200 (10 s: 0, its tuning 100,
5 s: 5, the helix: 200), notebook 05's twin and notebook 06's settings seeds below 1000; the
selection set draws its starts, noise and robots from 1000 (10 s), 1100 (the classical rows'
tuning), 1005 (5 s) and 1200 (the helix), so a recipe picked on it is scored on the tables
without having seen their runs."""


def _selection_rows(spec, shape_node, regime, checkpoints, helix, *, seed, n_tune_runs, inverse_gains):
    """What the selection tables set up alike: the lag and band identified on ``regime``'s robot,
    the checkpoints' policies told them (:func:`lab_policies`) and the two backlash-inverse rows
    (:data:`INVERSE_ROWS`) tuned over ``inverse_gains`` on ``helix`` (seed + 100, as the tables
    tune them): ``(tau, band, candidates, laws)``, the two row dicts in table order."""
    tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
    band = identify_backlash(SimRobot(spec, regime=regime))["band"]
    candidates = lab_policies(spec, shape_node, regime, checkpoints, tau, band)
    laws = {}
    for row, kw in INVERSE_ROWS.items():  # the laws a residual policy can act on
        gain, law = tuned_backlash_inverse(
            spec, shape_node, regime, helix, tau, band, gains=inverse_gains, n_runs=n_tune_runs, seed=seed + 100, **kw
        )
        laws[f"{row}, K = {gain:g}"] = law
    return tau, band, candidates, laws


def lab_selection_set(
    spec,
    shape_node,
    regime,
    checkpoints: Sequence[str | Path],
    *,
    seed: int = SELECTION_SEED,
    n_runs: int = 5,
    n_tune_runs: int = 3,
    gains: Sequence[float] = study.GAINS,
    helix_runs: int = 3,
    period: float = 10.0,
    fast_period: float = 5.0,
    inverse_gains: Sequence[float] = INVERSE_GAINS,
    progress: bool = True,
) -> str:
    """Lab-policy checkpoints (``"shipped"``: the shipped lab policy; a residual policy is told the
    band a reversal test finds on ``regime``'s robot) against the lab policy's targets (issue 11)
    on the selection set (:data:`SELECTION_SEED`): the classical rows tuned on the helix and run
    beside the candidates as notebook 03 runs them (:func:`run_regime`), the four trajectories at
    ``period``, then at ``fast_period`` and the helix at 0 and 20 g. Returns a markdown table, a
    row per candidate and last the two backlash-inverse rows (:data:`INVERSE_ROWS`, each tuned over
    ``inverse_gains`` on the same helix: the laws a residual policy acts on): per trajectory the
    RMSE over the best uncompensated law's, over the compensated Jacobian's and the max error
    (mm; targets 0.7, 1.0, 3 mm), the worst of each, the mean RMSE, the fast period's max error
    (target 5 mm), the helix RMSE at 0 and 20 g and their ratio (target 1.25) and how many of
    those targets the row meets. This is what a recipe is chosen on; ``python -m tdcr_lib
    lab-candidates --selection`` runs it."""
    S = Setup(spec, shape_node, gains=gains, n_runs=n_runs, n_tune_runs=n_tune_runs, seed=seed, folder=Path("."))
    refs = study.trajectories_at(period, regime.dt)
    helix = tr.helix(len(refs["circle"]))
    tau, _, candidates, laws = _selection_rows(
        spec, shape_node, regime, checkpoints, helix, seed=seed, n_tune_runs=n_tune_runs, inverse_gains=inverse_gains
    )
    policies = {**candidates, **laws}
    ev, _, _, _ = run_regime(S, policies, regime, refs, helix, tau)
    fast = study.evaluate(
        policies,
        study.trajectories_at(fast_period, regime.dt),
        make_sim(spec, regime),
        spec=spec,
        n_runs=n_runs,
        seed=seed + 5,
        progress=progress,
    )
    pay = _helix_payloads(policies, spec, regime, period, helix_runs, seed + 200, progress=progress)
    lim = study.LAB_POLICY_TARGETS
    rows = []
    for c in policies:
        cells, checks = tracking_target_row(ev, c)
        fast_max = fast.max_over_trajectories(c)
        light, heavy = pay[0].cell(c, "helix").mean_rmse, pay[20].cell(c, "helix").mean_rmse
        checks += [fast_max <= lim["fast_max_error_mm"], heavy / light <= lim["payload_ratio"]]
        cells += [f"{fast_max:.2f}", f"{light:.3f} / {heavy:.3f}", f"{heavy / light:.3f}"]
        rows.append([c] + cells + [f"{sum(checks)} of {len(checks)}"])
    head = tracking_target_head(ev, period) + [f"max, {fast_period:.0f} s", "helix 0 g / 20 g", "20 g / 0 g"]
    head += ["targets met"]
    return markdown_table(head, rows)


def trailing_table(
    spec,
    shape_node,
    regime,
    checkpoints: Sequence[str | Path],
    *,
    seed: int = SELECTION_SEED,
    n_runs: int = 5,
    n_tune_runs: int = 3,
    helix_runs: int = 3,
    period: float = 10.0,
    inverse_gains: Sequence[float] = INVERSE_GAINS,
    plant_episodes: int | None = None,
    payload_poses: int | None = None,
    trajectories: Sequence[str] | None = None,
    progress: bool = True,
) -> str:
    """Why a residual lab policy loses to its law unloaded and wins under a payload: the tip
    error split along and across the path (:func:`~tdcr_lib.control.tracking.along_track_errors`;
    along > 0: the tip ahead of the reference, < 0: trailing it), mm.

    *On the robot*: the residual checkpoints and the two backlash-inverse rows
    (:data:`INVERSE_ROWS`, tuned on the selection helix as :func:`lab_selection_set` tunes them,
    the lag and band identified on ``regime``'s robot) on the selection set's runs (``seed``),
    the four trajectories at ``period`` unloaded, and the helix at 0 and 20 g (the selection
    table's runs, so its RMSE cells repeat that table's). *On the training plant*
    (:data:`~tdcr_lib.control.control_lab.TRAILING_PLANT`, the shipped residual recipe's
    plant on smooth curves at the 10 s tables' speeds): each checkpoint and its law alone
    (:meth:`~tdcr_lib.control.control_node.ControlNODE.law_alone`) on the same held-out
    episodes, unloaded and with the recipe's 0-20 g draw. ``plant_episodes``, ``payload_poses``:
    the plant's episode count and payload calibration (default: the recipe's); ``trajectories``:
    a subset of the four (names of :data:`~tdcr_lib.experiments.study.TRAJECTORY_NAMES`). The
    shipped residual's rows are labelled so; a candidate's by its path. Returns markdown;
    ``python -m tdcr_lib trailing`` writes it to ``figures/table_trailing.md``."""
    from dataclasses import replace

    from ..control import control_lab as cl
    from ..control.tracking import along_track_errors
    from ..learning.checkpoint import load_checkpoint
    from ..pretrained import model_from_checkpoint, pretrained_path

    if not checkpoints:
        raise ValueError("trailing_table needs at least one checkpoint (a residual lab policy)")
    unknown = [n for n in trajectories or () if n not in study.TRAJECTORY_NAMES]
    if unknown:
        raise ValueError(
            f"unknown trajectories {unknown}; the tracking trajectories are {list(study.TRAJECTORY_NAMES)}"
        )
    names = tuple(study.TRAJECTORY_NAMES) if trajectories is None else tuple(trajectories)
    refs = study.trajectories_at(period, regime.dt, names)
    helix = tr.helix(int(round(period / regime.dt)))
    tau, band, candidates, laws = _selection_rows(
        spec, shape_node, regime, checkpoints, helix, seed=seed, n_tune_runs=n_tune_runs, inverse_gains=inverse_gains
    )
    shipped = pretrained_path("control_node", spec.n_segments, "lab_residual").resolve()
    label = {str(p): "residual lab policy (shipped)" if Path(p).resolve() == shipped else str(p) for p in checkpoints}
    policies = {**{label[k]: v for k, v in candidates.items()}, **laws}
    ev = study.evaluate(policies, refs, make_sim(spec, regime), spec=spec, n_runs=n_runs, seed=seed, progress=progress)
    pay = _helix_payloads(policies, spec, regime, period, helix_runs, seed + 200, progress=progress)

    def split(cell) -> list[str]:
        a = along_track_errors(np.concatenate([r.tips for r in cell.results], 0), cell.results[0].targets)
        return [f"{cell.mean_rmse:.3f}", f"{a['along_mm']:+.3f}", f"{a['cross_rms_mm']:.3f}"]

    rows = []
    for c in policies:
        tracks = [ev.cell(c, n) for n in ev.trajectories]
        tips = [np.concatenate([r.tips for r in cell.results], 0) for cell in tracks]
        along = np.mean([along_track_errors(t, cell.results[0].targets)["along_mm"] for t, cell in zip(tips, tracks)])
        cells = [f"{ev.mean_over_trajectories(c):.3f}", f"{along:+.3f}"]
        rows.append([c, *cells, *split(pay[0].cell(c, "helix")), *split(pay[20].cell(c, "helix"))])
    what = "four trajectories" if trajectories is None else ", ".join(names)
    head = ["row", f"{what}, {period:g} s: mean RMSE", "along (mean over them)"]
    head += [f"helix {g} g: {k}" for g in (0, 20) for k in ("RMSE", "along", "cross-track RMS")]
    robot_md = markdown_table(head, rows)

    plant_rows = []
    base = cl.residual_lab_config(**cl.TRAILING_PLANT)
    if plant_episodes is not None:
        base = replace(base, n_val=int(plant_episodes))
    poses = base.payload_poses if payload_poses is None else int(payload_poses)
    response, _ = cl.fit_payload_response(
        spec,
        mass=base.payload_range[1],
        poses=poses,
        steps=3000 if poses >= 4096 else 300,
        seed=base.seed,
        dtype=shape_node.dtype,
    )
    laws = set()  # a law alone once per (law, gain): it is the same on every checkpoint that shares it
    for path in checkpoints:
        pol = model_from_checkpoint(load_checkpoint(path, "control_node"), path=path)
        variants = {label[str(path)]: pol}
        law_key = (pol.config.base_law, pol.config.base_gain)
        if pol.config.base_law != "none" and law_key not in laws:
            laws.add(law_key)
            variants = {
                f"its law alone ({pol.config.base_law}, K = {pol.config.base_gain:g})": pol.law_alone(),
                **variants,
            }
        for name, p in variants.items():
            cells = []
            for zero in (1.0, 0.0):
                r = cl.plant_trailing(p, shape_node, replace(base, payload_zero_fraction=zero), payload=response)
                cells += [f"{r['rmse_mm']:.3f}", f"{r['along_mm']:+.3f}", f"{r['cross_rms_mm']:.3f}"]
            plant_rows.append([name, *cells])
    head = ["policy"] + [f"{w}: {k}" for w in ("unloaded", "0-20 g") for k in ("RMSE", "along", "cross-track RMS")]
    plant_md = markdown_table(head, plant_rows)
    return (
        f"On the robot ({regime.name} regime, selection seeds from {seed}; lag {tau:.3f} s and band "
        f"{band * 1e3:.3f} mm identified on it):\n\n{robot_md}\n\nOn the training plant (the residual "
        f"recipe's, smooth curves at 16-63 mm/s, {base.n_val} held-out episodes):\n\n{plant_md}\n"
    )


def tracking_target_row(ev, c: str) -> tuple[list[str], list[bool]]:
    """Controller ``c``'s cells of a selection table on ``ev`` (which also holds the classical
    rows): per trajectory its RMSE over the best uncompensated law's, over the compensated
    Jacobian's and its max error (mm), then the worst of each and the mean RMSE; and whether each
    of those per-trajectory numbers meets the lab policy's target (0.7, 1.0, 3 mm)."""
    tt = study.tracking_targets(ev, c)
    unc, comp, peak = tt.to_uncompensated, tt.to_compensated, tt.max_error
    checks = tt.checks
    cells = [f"{u:.3f} / {r:.3f} / {m:.2f}" for u, r, m in zip(unc, comp, peak)]
    cells += [f"{max(unc):.3f}", f"{max(comp):.3f}", f"{max(peak):.2f}", f"{ev.mean_over_trajectories(c):.3f}"]
    return cells, checks


def tracking_target_head(ev, period: float) -> list[str]:
    """The column names of :func:`tracking_target_row`, after a ``policy`` column."""
    head = ["policy", *(f"{study.TRAJECTORY_NAMES[n]}: /unc. / /comp. / max" for n in ev.trajectories)]
    return head + ["worst /unc.", "worst /comp.", f"max, {period:.0f} s", f"mean, {period:.0f} s"]


def fitted_jacobian_check(
    spec,
    shape_node,
    jacobian_net,
    *,
    seed: int = SELECTION_SEED,
    n_runs: int = 5,
    gain: float = 0.3,
    period: float = 10.0,
    helix_runs: int = 3,
    progress: bool = True,
) -> str:
    """What a fitted Jacobian (``jacobian_net``, :class:`~tdcr_lib.learning.jacobian_net.JacobianNet`)
    changes in the closed loop: the backlash inverse (gain ``gain``, the one the selection helix
    picks) and the shipped residual lab policy, each with its law on the Shape-NODE's central
    differences (as the tables run the law's own row) and on the fitted Jacobian (as they run the
    residual's law), on the selection set's runs
    (:data:`SELECTION_SEED`) in the lab regime at ``period`` and on the helix at 0 and 20 g, the
    lag and band identified on the robot. Returns a markdown table (mm) with each fitted row's
    ratio to its central-difference row; ``python -m tdcr_lib jacobian-check`` prints it."""
    from ..pretrained import load_pretrained

    regime = Regime.lab()
    tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
    band = identify_backlash(SimRobot(spec, regime=regime))["band"]
    engine = shape_node.inference_engine()
    rows = {}
    for label, net in (("central differences", None), ("fitted Jacobian", jacobian_net)):
        law_kw = {} if net is None else {"jacobian_net": net}
        rows[f"{BACKLASH_INVERSE}, K = {gain:g}, {label}"] = study.classical_controller(
            study.COMPENSATED, spec, shape_node, gain=gain, regime=regime, servo_tau=tau, backlash=band, **law_kw
        )
        res = load_pretrained("control_node", n_segments=spec.n_segments, variant="lab_residual")
        rows[f"{RESIDUAL}, {label}"] = res.attach(engine, regime, servo_tau=tau, backlash=band, **law_kw)
    refs = study.trajectories_at(period, regime.dt)
    ev = study.evaluate(rows, refs, make_sim(spec, regime), spec=spec, n_runs=n_runs, seed=seed, progress=progress)
    pay = _helix_payloads(rows, spec, regime, period, helix_runs, seed + 200, progress=progress)
    names = list(rows)
    table = []
    for i, c in enumerate(names):
        ref = names[i - 2] if i >= 2 else None  # the same row on central differences
        mean, helix0, helix20 = ev.mean_over_trajectories(c), pay[0].cell(c, "helix"), pay[20].cell(c, "helix")
        table.append(
            [
                c,
                *(f"{ev.cell(c, t).mean_rmse:.3f}" for t in ev.trajectories),
                f"{mean:.3f}",
                f"{ev.max_over_trajectories(c):.2f}",
                f"{helix0.mean_rmse:.3f} / {helix20.mean_rmse:.3f}",
                "-" if ref is None else f"{mean / ev.mean_over_trajectories(ref):.3f}",
            ]
        )
    head = ["row", *(study.TRAJECTORY_NAMES[t] for t in ev.trajectories), "mean", "max", "helix 0 g / 20 g"]
    return markdown_table(head + ["mean / central differences"], table)


def paper_selection_set(
    spec,
    shape_node,
    checkpoints: Sequence[str | Path],
    *,
    seed: int = SELECTION_SEED,
    n_runs: int = 5,
    n_tune_runs: int = 3,
    gains: Sequence[float] = study.GAINS,
    n_points: int = 200,
) -> str:
    """Lab-policy checkpoints in the paper regime (``Regime.paper()``, ``n_points`` samples a
    trajectory as notebook 03's Table II) on the selection set's seeds, beside the classical rows
    tuned on the helix (seed + 100): per candidate the mean RMSE and max error (mm) over the four
    trajectories and its ratio to the best feedback law and to open loop, against the paper-regime
    targets of issue 11 (1.1x, 2 mm). ``lab-candidates --selection --paper`` prints it."""
    regime = Regime.paper()
    tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
    policies = lab_policies(spec, shape_node, regime, checkpoints, tau)
    S = Setup(spec, shape_node, gains=gains, n_runs=n_runs, n_tune_runs=n_tune_runs, seed=seed, folder=Path("."))
    refs = {n: f(n_points) for n, f in tr.TRAJECTORIES.items()}
    ev, _, _, _ = run_regime(S, policies, regime, refs, tr.helix(n_points), tau)
    lim = study.LAB_POLICY_TARGETS
    feedback = [c for c in ev.controllers if c in study.CLASSICAL and c != study.OPEN_LOOP]
    best_fb = min(feedback, key=ev.mean_over_trajectories)
    fb, ol = ev.mean_over_trajectories(best_fb), ev.mean_over_trajectories(study.OPEN_LOOP)
    rows = []
    for c in policies:
        m, peak = ev.mean_over_trajectories(c), ev.max_over_trajectories(c)
        met = (m / fb <= lim["paper_to_baseline"]) + (m / ol <= lim["paper_to_baseline"])
        met += peak <= lim["paper_max_error_mm"]
        rows.append([c, f"{m:.3f}", f"{peak:.2f}", f"{m / fb:.2f}", f"{m / ol:.1f}", f"{met} of 3"])
    rows.append([f"{best_fb} (best feedback)", f"{fb:.3f}", f"{ev.max_over_trajectories(best_fb):.2f}", "1", "", ""])
    rows.append([study.OPEN_LOOP, f"{ol:.3f}", f"{ev.max_over_trajectories(study.OPEN_LOOP):.2f}", "", "1", ""])
    head = ["policy (paper regime)", "mean RMSE", "max", "/ best feedback", "/ open loop", "targets met"]
    return markdown_table(head, rows)


OFFSET_VARIANTS = {
    "frames as measured": {},
    "offset weight 0.1": {"offset_weight": 0.1},
    "offset weight 0.03, gate 5 sigma": {"offset_weight": 0.03, "offset_gate": 5.0},
    "offset weight 0.03, gate 6 sigma": OFFSET_FILTER,
    "offset weight 0.03, gate 8 sigma": {"offset_weight": 0.03, "offset_gate": 8.0},
}
"""The backlash inverse's frame readings :func:`offset_filter_study` scores (keyword arguments of
:func:`~tdcr_lib.experiments.study.classical_controller`; the first is the tables' row)."""


def offset_filter_study(
    spec,
    shape_node,
    *,
    variants: Mapping[str, Mapping[str, float]] = OFFSET_VARIANTS,
    gains: Sequence[float] = INVERSE_GAINS,
    seed: int = SELECTION_SEED,
    n_runs: int = 5,
    n_tune_runs: int = 3,
    helix_runs: int = 3,
    residual=None,
    progress: bool = True,
) -> tuple[dict, str]:
    """The backlash inverse reading its frames through the model (``offset_weight``,
    ``offset_gate``: module doc of :mod:`~tdcr_lib.control.controllers`) in each of ``variants``,
    its gain tuned per variant over ``gains`` on the helix (seed + 100) as every classical row is,
    on the selection set's runs (:data:`SELECTION_SEED`: no table's): the lab regime at 10 s
    (seed) and 5 s (seed + 5), the helix at 0 and 20 g (seed + 200), and the paper regime (200
    points a trajectory, its lag identified there, no band). ``residual`` (a residual lab policy)
    runs beside them in both regimes, on the tables' law (frames as measured). Returns
    ``(found, markdown)``: per row the mean RMSE and max error (mm) of each setting; ``found``
    holds the gains and evaluations. ``python -m tdcr_lib offset-filter`` prints it."""
    out: dict[str, Any] = {"gains": {}, "evaluations": {}}
    names = {v: f"{BACKLASH_INVERSE}, {v}" for v in variants}
    settings = {}
    for key, regime in (("lab", Regime.lab()), ("paper", Regime.paper())):
        tau = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
        band = identify_backlash(SimRobot(spec, regime=regime))["band"] if regime.backlash > 0 else 0.0
        sim = make_sim(spec, regime)
        if key == "lab":
            refs = study.trajectories_at(10.0, regime.dt)
            tune_ref = tr.helix(len(refs["circle"]))
        else:
            refs = {n: f(200) for n, f in tr.TRAJECTORIES.items()}
            tune_ref = tr.helix(200)
        rows = {}
        for v, kw in variants.items():
            out["gains"][(key, v)], rows[names[v]] = tuned_backlash_inverse(
                spec, shape_node, regime, tune_ref, tau, band, gains=gains, n_runs=n_tune_runs, seed=seed + 100, **kw
            )
        if residual is not None:
            rows[RESIDUAL] = study.attach_policy(
                residual, shape_node.inference_engine(), regime, servo_tau=tau, backlash=band
            )
        evs = {"10 s" if key == "lab" else "paper": study.evaluate(
            rows, refs, sim, spec=spec, n_runs=n_runs, seed=seed, progress=progress
        )}  # fmt: skip
        if key == "lab":
            fast_refs = study.trajectories_at(5.0, regime.dt)
            evs["5 s"] = study.evaluate(
                rows, fast_refs, sim, spec=spec, n_runs=n_runs, seed=seed + 5, progress=progress
            )
            pay = _helix_payloads(rows, spec, regime, 10.0, helix_runs, seed + 200, progress=progress)
            evs["helix 0 g"], evs["helix 20 g"] = pay[0], pay[20]
        settings.update(evs)
    out["evaluations"] = settings
    table = []
    for c in [*names.values(), *([RESIDUAL] if residual is not None else [])]:
        v = next((v for v, n in names.items() if n == c), None)
        gain = "-" if v is None else " / ".join(f"{out['gains'][(k, v)]:g}" for k in ("lab", "paper"))
        cells = [f"{ev.mean_over_trajectories(c):.3f} ({ev.max_over_trajectories(c):.2f})" for ev in settings.values()]
        table.append([c, gain, *cells])
    head = ["row", "K (lab / paper)", *(f"{k}: mean (max)" for k in settings)]
    return out, markdown_table(head, table)


def run_offset_filter_study(folder: str | Path | None = None) -> str:
    """:func:`offset_filter_study` on the shipped Shape-NODE beside the shipped residual lab
    policy (reduced under ``TDCR_FAST=1``: two variants, one run a cell, two gains), written to
    ``table_offset_filter.md`` in ``folder`` (default :func:`~tdcr_lib.report.figures_dir`);
    returns the table. ``python -m tdcr_lib offset-filter`` runs it (about 15 min on one core)."""
    from ..pretrained import load_pretrained
    from ..report import fast_mode, figures_dir, git_commit
    from ..rods.spec import RobotSpec

    fast = fast_mode()
    spec = RobotSpec.paper(3)
    shape = load_pretrained("shape_node", n_segments=3)
    residual = load_pretrained("control_node", n_segments=3, variant="lab_residual")
    two = {k: OFFSET_VARIANTS[k] for k in ("frames as measured", "offset weight 0.03, gate 5 sigma")}
    kw = {"variants": two, "gains": (0.5, 1.0), "n_runs": 1, "n_tune_runs": 1, "helix_runs": 1} if fast else {}
    found, md = offset_filter_study(spec, shape, residual=residual, progress=not fast, **kw)
    folder = Path(folder) if folder is not None else figures_dir()
    runs = kw.get("n_runs", 5)
    (folder / "table_offset_filter.md").write_text(
        "# The backlash inverse reading its frames through the model (`python -m tdcr_lib offset-filter`)\n\n"
        f"SimRobot, the selection set's runs (seeds from {SELECTION_SEED}; {runs} a trajectory), mean RMSE over axes "
        f"and the four trajectories (max error), mm; each variant's gain tuned on the helix; "
        f"commit `{git_commit()}`.\n\n"
        f"{md}\n"
    )
    return md
