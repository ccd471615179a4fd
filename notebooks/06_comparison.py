# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 06 — The comparison study: end-to-end, recurrent and plain neural ODE models against the Shape-NODE, in and out of distribution, over seeds
#
# Section V of the paper compares its closed loop with four alternatives on the square and reports
# (single runs, mm): closed loop 2.653 ± 1.737, plain neural ODE 3.052 ± 1.078, RNN 4.653 ± 1.836,
# end-to-end 6.595 ± 2.058, open-loop Jacobian 9.265 ± 1.063. It claims the framework generalises better
# to unseen data, and gives no protocol and no code for any baseline. This notebook states a protocol,
# trains every model by the project's own code (`python -m tdcr_lib sweep`), and scores them:
#
# 1. **shape models** on the same data, split, loss and budget: the Shape-NODE, the plain neural ODE (no
#    prior), an end-to-end MLP and a recurrent model (a GRU stepping along the arc length), 3 seeds each,
#    on the 3- and 4-segment robots;
# 2. **out of distribution**: (a) every model retrained on the inner 70 % of the action box and scored on
#    the outer ring; (b) tip payloads of 10 and 20 g (every model trained at 0 g);
# 3. **policies**: a lab Control-NODE trained MPC-style through each shape model, and the paper's open-loop
#    `J+ dx_ref` on each, on the truth robot in the lab regime (the main benchmark) and the paper regime,
#    on the four trajectories and (c) two trajectories no controller met before, beside the strongest
#    classical baseline (the compensated Jacobian) and the shipped lab policy;
# 4. where the paper's ordering (closed loop < neural ODE < RNN < end-to-end < open loop) holds here, and
#    where it does not.
#
# Every model is loaded from `data/models/study/` (made by `python -m tdcr_lib sweep`, which runs the
# trainings through Ray when it is installed); this notebook only scores them. Regenerate the tables:
# `python -m tdcr_lib reproduce --only 06`; retrain the models: `python -m tdcr_lib sweep`.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks the tracking runs, never logic.
import json
import time

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import Regime, RobotSpec, load_pretrained, study
from tdcr_lib import comparison as cmp
from tdcr_lib import trajectories as tr
from tdcr_lib.control.controllers import identify_servo_lag
from tdcr_lib.experiments.sweep import STUDY_POLICY_ITERATIONS, STUDY_SHAPE_ITERATIONS, comparison_jobs, job_is_done
from tdcr_lib.report import fast_mode, figures_dir, markdown_table, repo_root, write_section

FAST = fast_mode()
torch.set_num_threads(1)  # batch-1 control loops gain nothing from threads, and lose a lot on a busy machine
SEEDS = (0,) if FAST else (0, 1, 2)  # training seeds of the policies run here (shape tables: all 3)
N_RUNS = 1 if FAST else 5  # tracking runs per trajectory (random starts, noise seeds)
N_TUNE_RUNS = 1 if FAST else 3  # runs per gain when tuning the classical baseline
GAINS = (1.0,) if FAST else study.GAINS  # its gain grid (notebook 03's)
TRAJ = ("square",) if FAST else tuple(tr.TRAJECTORIES)
UNSEEN = ("triangle",) if FAST else tuple(tr.UNSEEN)
PAPER_TRAJ = ("square",) if FAST else tuple(tr.TRAJECTORIES)
LAB_PERIOD = 10.0  # s, notebook 03's headline lab speed
HARD_PERIOD = 5.0  # s, the hard lab setting: the fastest period of notebook 03's speed sweep ...
HARD_LOSS = 0.3  # ... with 30 % of the camera frames lost (notebook 03's dropout test)
N_POINTS = 200  # paper regime: samples per period, as notebook 03
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
M = cmp.MODEL_NAMES
MODELS = list(M)
print(f"tdcr_lib {tdcr_lib.__version__}, fast mode: {FAST}, figures -> {FIG}")

# %% [markdown]
# ## 1. The four shape models
#
# Each maps the actions $\mathbf q$ (extension and two tendon displacements per segment, normalised by
# their bounds) to the backbone points $\mathbf p_i$ at the datasets' layout (11 per segment):
#
# | model | map | knows |
# |---|---|---|
# | **Shape-NODE** (paper eq. 7-9) | $\frac{d}{ds}T = T\,[\xi_{prior}(\mathbf q) + \delta\xi_\theta(s, T, z, \mathbf q)]$, $z' = f_\theta$ | the rod's kinematics and the Cosserat prior; learns a bounded correction |
# | **plain neural ODE** | $\frac{d}{ds}T = T\,[\xi_\theta(s, T, z, \mathbf q)]$ | the rod's kinematics (a frame moving along $s$), no prior |
# | **RNN (GRU)** | $h_i = \mathrm{GRU}(h_{i-1}, [\mathbf q, e_j, \sigma_i])$, $\mathbf p_{i+1} = \mathbf p_i + \ell\, W h_i$ | that the backbone is a curve from the base |
# | **end-to-end MLP** | $[\mathbf p_1 \dots \mathbf p_N] = \mathbf p_{rest} + R\,\mathrm{MLP}_\theta(\mathbf q)$ | nothing |
#
# Same data (20,000 truth shapes of the 3- or 4-segment robot, seed 2026), the same split (the same 50 test
# shapes for every model), loss (mean point distance, eq. 9), optimiser (Adam, cosine decay from 1e-3),
# batch (256) and iteration budget; seeds 0, 1, 2 change the initial weights and the batch order. The
# budget of the study is a fifth of the shipped Shape-NODE's 10,000 iterations, for time (48 trainings;
# section 6); the shipped 10k models of seed 0 are a column of the first table. Every row below is
# scored by the **point RMSE** (mm): the root mean square Euclidean error over every backbone point but the
# fixed base.

# %%
jobs = comparison_jobs()
state = {j.name: job_is_done(j, repo_root() / "data" / "models")[1] for j in jobs}
missing = [n for n, s in state.items() if s != "done"]
assert not missing, f"study checkpoints missing or stale (run `python -m tdcr_lib sweep`): {missing}"
nets = {m: cmp.load_study_model(m, 3, 0) for m in MODELS}
hist = {(m, s): cmp.load_study_model(m, 3, s).checkpoint_metadata["history"] for m in MODELS for s in (0, 1, 2)}
display(
    Markdown(
        "| model | weights | training (3 seg, seed 0) |\n|---|---|---|\n"
        + "\n".join(
            f"| {M[m]} | {sum(p.numel() for p in nets[m].parameters()):,} | "
            f"{nets[m].checkpoint_metadata['metrics']['seconds_total'] / 60:.1f} min, {STUDY_SHAPE_ITERATIONS} iterations |"
            for m in MODELS
        )
    )
)
fig, ax = plt.subplots(figsize=(6.4, 3.4))
for i, m in enumerate(MODELS):
    for s in (0, 1, 2):
        h = hist[(m, s)]
        ax.semilogy(h["iteration"], h["val_mean_dist_mm"], color=f"C{i}", alpha=0.85, label=M[m] if s == 0 else None)
ax.set_xlabel("iteration")
ax.set_ylabel("validation mean point distance (mm)")
ax.set_title("Shape models, 3 segments: validation error while training (3 seeds each)", fontsize=9)
ax.legend(fontsize=8)
ax.grid(alpha=0.3, which="both")
fig.tight_layout()
fig.savefig(FIG / "fig_comparison_training.png", dpi=110)
plt.show()

# %% [markdown]
# ## 2. Shape prediction in distribution
#
# The held-out test shapes of each robot (`data/eval/shape_test_<n>seg.npz`, the 50 shapes every model's
# split held out), mean ± std over the three seeds. The last columns are the seed-0 models trained at the
# shipped budget (10,000 iterations): the shipped Shape-NODE and plain neural ODE, and the MLP and RNN
# trained the same way (`load_pretrained("shape_node", n_segments=k, variant="mlp" | "rnn")`).

# %%
t0 = time.perf_counter()
sets = cmp.evaluation_sets()
shape_rows = cmp.shape_study(sets=sets)
shipped = {}
for m in MODELS:
    for k in (3, 4):
        try:
            net = load_pretrained("shape_node", n_segments=k, variant=None if m == "node" else m)
        except tdcr_lib.CheckpointError:
            continue  # the 10k baseline is not trained (python -m tdcr_lib sweep --jobs 'shape_node_mlp_*' ...)
        test = tdcr_lib.load_dataset(repo_root() / "data" / "eval" / f"shape_test_{k}seg.npz", RobotSpec.paper(k))
        with torch.no_grad():
            pred = net(test.actions_tensor(dtype=next(net.parameters()).dtype))
        shipped[(m, k)] = cmp.point_rmse(pred.points, torch.as_tensor(test.points))
id_table, ood_table = cmp.shape_tables(shape_rows, shipped)
cmp.rows_csv(shape_rows, FIG / "table_comparison_shapes.csv")
print(f"{len(shape_rows)} scores in {time.perf_counter() - t0:.1f} s")
display(Markdown("**Point RMSE (mm), in distribution**\n\n" + id_table))
s_sum = cmp.summarise(shape_rows)

# %%
test3 = tdcr_lib.load_dataset(repo_root() / "data" / "eval" / "shape_test_3seg.npz", spec)
i = int(np.argmax(np.linalg.norm(test3.tip[:, :2], axis=1)))  # the most bent test shape
fig, axs = plt.subplots(1, 2, figsize=(8.6, 3.8))
truth = test3.points[i] * 1e3
for ax, (a, b) in zip(axs, ((0, 2), (1, 2))):
    ax.plot(truth[:, a], truth[:, b], "k-", lw=3, alpha=0.35, label="truth")
    for j, m in enumerate(MODELS):
        with torch.no_grad():
            p = nets[m](test3.actions_tensor([i], dtype=torch.float32)).points[0].numpy() * 1e3
        err = np.sqrt(np.mean(np.sum((p - truth) ** 2, -1)[1:]))
        ax.plot(p[:, a], p[:, b], color=f"C{j}", lw=1.2, marker=".", ms=3, label=f"{M[m]} ({err:.2f} mm)")
    ax.set_xlabel("xyz"[a] + " (mm)")
    ax.set_ylabel("xyz"[b] + " (mm)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
axs[0].legend(fontsize=7)
fig.suptitle("The most bent 3-segment test shape and each model's prediction (seed 0, study budget)", fontsize=9)
fig.tight_layout()
fig.savefig(FIG / "fig_comparison_shapes.png", dpi=110)
plt.show()

# %% [markdown]
# ## 3. Out of distribution: the outer ring of the action box, and payloads
#
# **(a)** Every model trained again (same budget, seeds) on the samples whose normalised action radius
# $\lVert \mathbf q / \mathbf q_{max}\rVert / \sqrt{3n}$ is within the 70th percentile of the training split,
# and scored on a fresh set of 400 shapes (`data/eval/comparison_region_3seg.npz`) split at that radius into
# its inner part and the **outer ring** (the 27 % beyond it); the growth is outer / inner, per seed. The
# full-box model on the same outer ring shows what the missing data costs. **(b)** The full-box models,
# trained at 0 g, on 100 shapes with a 10 and a 20 g tip payload and the same actions at 0 g; growth =
# 20 g / 0 g. Neither the prior nor any network is told the payload, so its sag (up to about 25 mm) is
# error that no model can learn from 0 g data: the absolute errors at 20 g say more than the ratios there.

# %%
display(Markdown("**Point RMSE (mm) out of distribution** (mean ± std over seeds; growth per seed)\n\n" + ood_table))
ratio = lambda m, k, num, den: cmp.growth(shape_rows, m, k, num, den)  # noqa: E731
fig, axs = plt.subplots(1, 2, figsize=(8.6, 3.2))
xs = np.arange(len(MODELS))
for ax, (title, vals) in zip(
    axs,
    (
        ("(a) outer ring / inner region, 3 seg", [ratio(m, 3, "outer", "inner") for m in MODELS]),
        ("(b) 20 g / 0 g payload, 3 seg", [ratio(m, 3, "payload_20g", "payload_0g") for m in MODELS]),
    ),
):
    ax.bar(xs, [v[0] for v in vals], yerr=[v[1] for v in vals], color=[f"C{i}" for i in xs], capsize=4)
    ax.set_xticks(xs, [M[m] for m in MODELS], rotation=20, fontsize=8)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel("error growth (x)")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.grid(alpha=0.3, axis="y")
fig.tight_layout()
fig.savefig(FIG / "fig_comparison_ood.png", dpi=110)
plt.show()

# %% [markdown]
# Why the payload ratios reward the worse models: the sag itself is the same for every model (it is in the
# truth, not in any model), and it is nearly orthogonal to each model's own error, so the two add in
# quadrature, $e_{20} pprox \sqrt{e_0^2 + e_{sag}^2}$, with $e_{sag}$ the point RMSE between the truth at
# 20 g and at 0 g for the same actions. A model that is already 4 mm off at 0 g grows by a smaller factor.
# The check, per model (3 segments, seed means):

# %%
sag = cmp.point_rmse(torch.as_tensor(sets["payload_20g_3seg"].points), torch.as_tensor(sets["payload_0g_3seg"].points))
quad_rows = [
    [
        M[m],
        s_sum[(m, 3, "payload_0g")][0],
        s_sum[(m, 3, "payload_20g")][0],
        float(np.hypot(s_sum[(m, 3, "payload_0g")][0], sag)),
    ]
    for m in MODELS
]
quad_md = f"The 20 g sag alone: point RMSE {sag:.2f} mm between the truth at 20 g and at 0 g.\n\n" + markdown_table(
    ["model", "0 g", "20 g (measured)", "sqrt(0 g^2 + sag^2)"], quad_rows, 2
)
display(Markdown(quad_md))


# %% [markdown]
# ## 4. Policies through each model, on the truth robot
#
# For every shape model and seed, a lab Control-NODE trained MPC-style (eq. 13) through it: the lab recipe
# of notebook 03 (preview of 5 targets, the actuation model, randomised lag, backlash and payload offsets)
# at the budget of that notebook's ablation rows (400 iterations), the policy's seed that of its model. The
# paper's open-loop baseline `J+ dx_ref` (it integrates its own commands and never reads the camera) runs on
# each model too. In the same loop: the **compensated Jacobian** on the shipped Shape-NODE (notebook 03's
# strongest classical baseline, gain tuned here on the helix) and the **shipped lab policy** (3000
# iterations). Every controller meets the same start states and noise seeds; the tables give the mean RMSE
# over axes (mm), mean ± std over the policies' seeds.
#
# Two lab settings. At notebook 03's headline **10 s period** the camera's feedback corrects most of any
# model's error (each policy estimates the measured tip's offset from its model's prediction), so policies
# trained through very different models track within a few hundredths of a millimetre of each other:
# that setting says little about the models. The **hard setting** gives the feedback less to work with:
# the **5 s period** (tip speeds up to 63 mm/s, the fastest of notebook 03's sweep) and **30 % of the
# camera frames lost**, so that the policy must predict with its model between measurements. It is the
# setting this notebook compares the models on.


# %%
def sim(regime):
    return cmp.make_sim(spec, regime)


shape_node = load_pretrained("shape_node", n_segments=3)
t0 = time.perf_counter()
regimes = {
    "lab": (
        Regime.lab(),
        {
            **study.trajectories_at(LAB_PERIOD, 0.1, TRAJ),
            **{n: tr.UNSEEN[n](int(round(LAB_PERIOD / 0.1))) for n in UNSEEN},
        },
        tr.helix(int(round(LAB_PERIOD / 0.1))),
    ),
    "lab_hard": (
        Regime.lab(frame_loss=HARD_LOSS),
        {
            **study.trajectories_at(HARD_PERIOD, 0.1, TRAJ),
            **{n: tr.UNSEEN[n](int(round(HARD_PERIOD / 0.1))) for n in UNSEEN},
        },
        tr.helix(int(round(HARD_PERIOD / 0.1))),
    ),
    "paper": (Regime.paper(), {n: tr.TRAJECTORIES[n](N_POINTS) for n in PAPER_TRAJ}, tr.helix(N_POINTS)),
}
track_rows, gains = {}, {}
for name, (regime, refs, tune_ref) in regimes.items():
    tau = identify_servo_lag(cmp.make_sim(spec, regime)(1, 0))["tau"]

    def make(g, regime=regime, tau=tau):
        return study.classical_controller(study.COMPENSATED, spec, shape_node, gain=g, regime=regime, servo_tau=tau)

    gains[name], _ = study.tune_gain(make, tune_ref, sim(regime), GAINS, spec=spec, n_runs=N_TUNE_RUNS, seed=SEED + 100)
    lab_policy = load_pretrained("control_node", n_segments=3, variant="lab")
    lab_policy.shape_model, lab_policy.latency = shape_node.inference_engine(), regime.latency
    refs_ev = study.evaluate(
        {study.COMPENSATED: make(gains[name]), "Control-NODE (lab), shipped": lab_policy},
        refs,
        sim(regime),
        spec=spec,
        n_runs=N_RUNS,
        seed=SEED,
        progress=False,
    )
    evs = {
        s: study.evaluate(
            cmp.policy_controllers(s, regime=regime),
            refs,
            sim(regime),
            spec=spec,
            n_runs=N_RUNS,
            seed=SEED,
            progress=False,
        )
        for s in SEEDS
    }
    track_rows[name] = cmp.tracking_rows(evs, refs_ev)
    print(
        f"{name} regime: {len(SEEDS)} seeds x 8 controllers + 2 references x {len(refs)} trajectories x {N_RUNS} runs, "
        f"compensated gain {gains[name]:g}, {time.perf_counter() - t0:.0f} s"
    )
cmp.rows_csv(
    [{**r, "regime": n} for n, rows in track_rows.items() for r in rows], FIG / "table_comparison_tracking.csv"
)
CL = {m: f"Control-NODE via {M[m]}" for m in MODELS}
OL = {m: f"open-loop J+ ({M[m]})" for m in MODELS}
paper_map = {CL[m]: cmp.PAPER_SQUARE[m] for m in MODELS} | {OL["node"]: cmp.PAPER_SQUARE["open_loop"]}
names = {**study.TRAJECTORY_NAMES, "triangle": "Triangle (unseen)", "lissajous": "Lissajous (unseen)"}
lab_table = cmp.seed_table(track_rows["lab"], TRAJ + UNSEEN, paper=paper_map, names=names)
hard_table = cmp.seed_table(track_rows["lab_hard"], TRAJ + UNSEEN, paper=paper_map, names=names)
paper_table = cmp.seed_table(track_rows["paper"], PAPER_TRAJ, paper=paper_map, names=names)
display(
    Markdown(
        f"**Lab regime** ({LAB_PERIOD:.0f} s period at 10 Hz, truth robot, {N_RUNS} runs; mean RMSE over axes, mm)\n\n"
        + lab_table
        + f"\n**Lab regime, hard** ({HARD_PERIOD:.0f} s period, {HARD_LOSS:.0%} of the frames lost)\n\n"
        + hard_table
        + f"\n**Paper regime** ({N_POINTS} points per period)\n\n"
        + paper_table
    )
)

# %%
ours = [CL[m] for m in ("node", "plain", "rnn", "mlp")] + [OL["node"]]
paper_v = [cmp.PAPER_SQUARE[k] for k in cmp.PAPER_ORDER]
fig, ax = plt.subplots(figsize=(8.4, 3.6))
xs = np.arange(len(ours))
for j, (setting, label) in enumerate(
    (
        ("lab", f"ours, lab regime, {LAB_PERIOD:.0f} s"),
        ("lab_hard", f"ours, lab, {HARD_PERIOD:.0f} s, {HARD_LOSS:.0%} lost"),
    )
):
    sq = [r for r in track_rows[setting] if r["trajectory"] == "square"]
    v = [cmp.seed_means(sq, c, ["square"]) for c in ours]
    ax.bar(
        xs - 0.27 + 0.27 * j,
        [x.mean() for x in v],
        0.27,
        yerr=[x.std() for x in v],
        capsize=3,
        color=f"C{j}",
        label=f"{label} (mean ± std over {len(SEEDS)} seeds)",
    )
ax.bar(
    xs + 0.27,
    [p[0] for p in paper_v],
    0.27,
    yerr=[p[1] for p in paper_v],
    capsize=3,
    color="0.7",
    hatch="//",
    label="paper §V (its robot; ± its std over one run)",
)
sq = [r for r in track_rows["lab_hard"] if r["trajectory"] == "square"]
for c, col in ((study.COMPENSATED, "C3"), ("Control-NODE (lab), shipped", "C2")):
    v = cmp.seed_means(sq, c, ["square"])[0]
    ax.axhline(v, ls="--", lw=1, color=col, label=f"{c} (hard setting): {v:.2f} mm")
ax.set_xticks(xs, [cmp.PAPER_ROW[k] for k in cmp.PAPER_ORDER], rotation=12, fontsize=8)
ax.set_ylabel("square, mean RMSE (mm)")
ax.legend(fontsize=7)
ax.grid(alpha=0.3, axis="y")
ax.set_title("The paper's comparison on the square: its numbers beside ours", fontsize=9)
fig.tight_layout()
fig.savefig(FIG / "fig_comparison_bars.png", dpi=110)
plt.show()


# %% [markdown]
# ## 5. Where the paper's ordering holds, and the targets


# %%
SETTINGS = {"lab_hard": f"lab, {HARD_PERIOD:.0f} s, {HARD_LOSS:.0%} frames lost", "lab": f"lab, {LAB_PERIOD:.0f} s"}


def mean_rmse(setting, c, traj=TRAJ):
    """Per seed, ``c``'s mean RMSE over ``traj`` in ``setting``."""
    return cmp.seed_means(track_rows[setting], c, traj)


def ordering(setting):
    val = {k: mean_rmse(setting, CL[k] if k in CL else OL["node"], ["square"]).mean() for k in cmp.PAPER_ORDER}
    lines = [
        f"* {cmp.PAPER_ROW[a]} < {cmp.PAPER_ROW[b]}: **{'holds' if val[a] < val[b] else 'does not hold'}** "
        f"({val[a]:.3f} vs {val[b]:.3f} mm)"
        for a, b in zip(cmp.PAPER_ORDER[:-1], cmp.PAPER_ORDER[1:])
    ]
    ours = " < ".join(cmp.PAPER_ROW[k] for k in sorted(val, key=val.get))
    return f"**{SETTINGS[setting]}, the square**: ours {ours}\n\n" + "\n".join(lines)


order_md = (
    "**The paper's ordering** (closed loop < neural ODE < RNN < end-to-end < open loop; the closed loops are the "
    "policies through each model, the open loop J+ on the Shape-NODE)\n\n" + "\n\n".join(ordering(s) for s in SETTINGS)
)
display(Markdown(order_md))

target_rows = []


def target(name, value, ok):
    target_rows.append((name, value, "met" if ok else "**not met**"))


for k in (3, 4):
    best = min(MODELS, key=lambda m, k=k: s_sum[(m, k, "test")][0])
    target(
        f"in distribution, {k} segments: the Shape-NODE is the most accurate shape model (mean over seeds)",
        ", ".join(f"{M[m]} {s_sum[(m, k, 'test')][0]:.3f}" for m in MODELS) + " mm",
        best == "node",
    )
for label, num, den in (("(a) outer ring", "outer", "inner"), ("(b) 20 g payload", "payload_20g", "payload_0g")):
    g = {m: ratio(m, 3, num, den)[0] for m in MODELS}
    d = {m: cmp.growth(shape_rows, m, 3, num, den, diff=True)[0] for m in MODELS}
    least = min(g, key=g.get)
    target(
        f"out of distribution {label}: the Shape-NODE's error grows the least (3 seg, ratio)",
        ", ".join(f"{M[m]} {v:.2f}x" for m, v in g.items())
        + ("" if least == "node" else f"; {M[least]} grows {g['node'] / g[least]:.2f}x less")
        + "; in mm: "
        + ", ".join(f"{M[m]} +{v:.2f}" for m, v in d.items()),
        least == "node",
    )
cl, best_ol = {}, {}
for setting, label in SETTINGS.items():
    cl[setting] = {m: mean_rmse(setting, CL[m]).mean() for m in MODELS}
    c = cl[setting]
    target(
        f"{label}: the policy through the Shape-NODE is the best model variant (mean over the trajectories and seeds)",
        ", ".join(f"{M[m]} {v:.3f}" for m, v in c.items()) + " mm",
        min(c, key=c.get) == "node",
    )
    best_ol[setting] = min(mean_rmse(setting, OL[m]).mean() for m in MODELS)
    target(
        f"{label}: every closed-loop variant beats open-loop J+ (on its best model)",
        f"worst closed loop {max(c.values()):.3f} vs best open loop {best_ol[setting]:.3f} mm",
        max(c.values()) < best_ol[setting],
    )
    unseen = {m: mean_rmse(setting, CL[m], UNSEEN).mean() for m in MODELS}
    target(
        f"{label}, (c) unseen trajectories: the policy through the Shape-NODE is the best model variant",
        ", ".join(f"{M[m]} {v:.3f}" for m, v in unseen.items()) + " mm",
        min(unseen, key=unseen.get) == "node",
    )
    comp = mean_rmse(setting, study.COMPENSATED).mean()
    target(
        f"{label}: the policy through the Shape-NODE (study budget) beats the compensated Jacobian",
        f"{c['node']:.3f} vs {comp:.3f} mm",
        c["node"] < comp,
    )
bench = repo_root() / "figures" / "benchmarks.json"
runs = json.loads(bench.read_text()).get("sweep") if bench.is_file() else None
if runs:
    r = [row for row in runs["rows"] if row[2] == "x"][0]
    target(
        "sweep: Ray, 2 jobs at a time with 1 thread each, at most 0.8x the sequential wall time (bench)",
        f"{r[1]:.2f}x on {runs['machine']['cores']} cores",
        r[1] <= 0.8,
    )
else:
    target("sweep speed-up (python -m tdcr_lib bench --only sweep)", "not measured", False)
seconds = {
    j.name: tdcr_lib.load_checkpoint(repo_root() / "data" / "models" / f"{j.name}.pt")["metrics"]["seconds_total"]
    for j in jobs
}
targets_md = "| target | measured | |\n|---|---|---|\n" + "\n".join(f"| {a} | {b} | {c} |" for a, b, c in target_rows)
display(Markdown(targets_md))

# %% [markdown]
# ## 6. The sweep: what retraining the study costs
#
# `python -m tdcr_lib sweep` runs the study's 48 trainings (4 shape models x 3 seeds x 3 settings, and a
# policy through each 3-segment model x seed) as independent jobs: through Ray when it is installed
# (`pip install -e ".[cluster]"`; `ray.init()` here, `--address` to join a cluster), else one after another.
# A job's checkpoint is written with the driver's commit; a re-run skips every job whose checkpoint is there,
# valid and trained with the job's config; a failed job is reported by name and only the jobs that need it
# are skipped. `--jobs all` adds the trainings of notebooks 02-04 (16 more), `--budget paper` trains the
# study at the shipped budget (10k and 3000 iterations).

# %%
kinds = {
    "shape": [s for n, s in seconds.items() if "shape_node" in n],
    "policy": [s for n, s in seconds.items() if "control" in n],
}
total = sum(seconds.values())
sweep_md = (
    f"{len(seconds)} jobs: {len(kinds['shape'])} shape models ({sum(kinds['shape']) / 60:.0f} min of training in all, "
    f"{STUDY_SHAPE_ITERATIONS} iterations each) and {len(kinds['policy'])} policies ({sum(kinds['policy']) / 60:.0f} min, "
    f"{STUDY_POLICY_ITERATIONS} iterations each): {total / 3600:.2f} h of job time as recorded in the checkpoints "
    f"(run two at a time on this 2-core machine, one thread each). On a cluster with N free cores the wall time "
    f"approaches the longest job, {max(seconds.values()) / 60:.1f} min."
)
display(Markdown(sweep_md))

# %%
section = f"""## Comparison study (notebook 06)

Shape models trained by `python -m tdcr_lib sweep` on the same data, split, loss and budget ({STUDY_SHAPE_ITERATIONS} iterations;
3 seeds); point RMSE (mm) over the backbone, mean ± std over seeds.

{id_table}
**Out of distribution** (3 segments: trained on the inner 70 % of the action box, scored on the outer ring; payloads on
the full-box models trained at 0 g):

{ood_table}
{quad_md}

**Tracking, lab regime** ({LAB_PERIOD:.0f} s period, truth robot, {N_RUNS} runs, {len(SEEDS)} policy seeds; mean RMSE over axes, mm;
policies trained {STUDY_POLICY_ITERATIONS} iterations through each model):

{lab_table}
**Tracking, lab regime, hard** ({HARD_PERIOD:.0f} s period, {HARD_LOSS:.0%} of the camera frames lost; the setting that tells the
models apart):

{hard_table}
**Tracking, paper regime** ({N_POINTS} points per period):

{paper_table}
{order_md}

**Targets**

{targets_md}

{sweep_md}

Figures: `fig_comparison_training.png`, `fig_comparison_shapes.png`, `fig_comparison_ood.png`, `fig_comparison_bars.png`.
Regenerate with `python -m tdcr_lib reproduce --only 06` (retrain: `python -m tdcr_lib sweep`).
"""
write_section("06_comparison", section)
# assertions on what holds for the shipped models (the targets table reports every target, met or not)
for k in (3, 4):
    assert min(MODELS, key=lambda m, k=k: s_sum[(m, k, "test")][0]) == "node", f"{k} seg: the Shape-NODE is not best"
for setting in SETTINGS:
    assert max(cl[setting].values()) < best_ol[setting], f"{setting}: a closed loop lost to open-loop J+"
# the tables the README copies (python -m tdcr_lib readme)
(FIG / "table_comparison_shapes.md").write_text(
    f"# Comparison study: shape models (notebook 06)\n\nPoint RMSE (mm), mean ± std over 3 seeds, "
    f"{STUDY_SHAPE_ITERATIONS} iterations each; the last columns are seed 0 at 10k iterations.\n\n{id_table}\n"
    f"Out of distribution:\n\n{ood_table}"
)
(FIG / "table_comparison_tracking.md").write_text(
    f"# Comparison study: policies through each model (notebook 06)\n\nMean RMSE over axes (mm), mean ± std over "
    f"{len(SEEDS)} policy seeds, {N_RUNS} runs each, truth robot; worst max error over seeds and trajectories.\n\n"
    f"**Lab regime, hard: {HARD_PERIOD:.0f} s period, {HARD_LOSS:.0%} of the frames lost**\n\n{hard_table}\n"
    f"**Lab regime, {LAB_PERIOD:.0f} s period**\n\n{lab_table}\n**Paper regime, {N_POINTS} points per period**\n\n"
    f"{paper_table}"
)
print("wrote the results section")
