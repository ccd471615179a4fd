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
# # 02 — The Shape-NODE: learning the backbone shape on top of the Cosserat prior
#
# The prior of notebook 01 misses the truth robot's tip by ~5 mm on three segments (~8 mm on
# four): it knows neither gravity nor the tendons' coupling of the segments. The
# **Shape-NODE** (paper §II-B) keeps the prior's kinematics as the backbone of an ODE along
# the arc length and learns only what the prior gets wrong, as an *augmented neural ODE*.
#
# This notebook
#
# 1. states the model and checks that, untrained, it **is** the prior (to rounding);
# 2. explains the paper's batch **masking** and the change of variable we use instead;
# 3. trains a Shape-NODE (a few hundred iterations under `TDCR_FAST=1`, the paper's 10k in
#    a full run) beside a **plain neural ODE** with the same network and budget (the ablation);
# 4. evaluates the **shipped** models (`data/models/`, made by `python -m tdcr_lib train shape_node`)
#    on 50 held-out shapes per robot: **Table I**, with the prior alone and the plain NODE
#    beside it, and the shape figure;
# 5. measures what the choice of ODE solver costs and buys.
#
# Regenerate: `python -m tdcr_lib reproduce --only 02` (figures and tables to `figures/`).

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import time
from dataclasses import replace

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import (
    RobotSpec,
    ShapeNODE,
    ShapeTrainConfig,
    load_dataset,
    load_pretrained,
    prior_shape,
    shape_errors,
    train_shape_node,
)
from tdcr_lib.learning.checkpoint import weights_sha256
from tdcr_lib.learning.shape_node import SOLVERS
from tdcr_lib.learning.shape_training import predict, study_dataset
from tdcr_lib.report import fast_mode, figures_dir, markdown_table, repo_root, write_section

FAST = fast_mode()
DEMO_SEGMENTS = 3  # robot of the training demonstration
DEMO_ITERATIONS = 300 if FAST else 10_000  # paper: 10k
DEMO_TRAIN = 3_000 if FAST else 20_000  # training samples (plus 1,000 val, 50 test)
EVAL_EVERY = 50 if FAST else 250
N_CHECK = 64 if FAST else 256  # random actions for the initialisation checks
SEED = 0
FIG = figures_dir()
DATA = repo_root() / "data"
torch.manual_seed(SEED)
print(f"tdcr_lib {tdcr_lib.__version__}, fast mode: {FAST}, figures -> {FIG}")

# %% [markdown]
# ## 1. The model
#
# The prior integrates the frame $\mathbf T = [\mathbf R\ \mathbf p;\ 0\ 1]$ along the arc
# length, $\mathbf T' = \mathbf T[\xi]$ with the constant twist $\xi_j = (\mathbf u_j, \mathbf e_3)$ of segment $j$.
# The Shape-NODE adds a learned correction to that twist and carries $a$ extra, *augmented*
# state dimensions $\mathbf z$ that the network can use as memory along the backbone:
#
# $$\mathbf T' = \mathbf T\,[(\mathbf u_j + \delta\mathbf u,\ \mathbf e_3 + \delta\mathbf v)],\qquad
# \mathbf z' = \delta\mathbf z,\qquad
# (\delta\mathbf v, \delta\mathbf u, \delta\mathbf z) = \mathbf c\odot\tanh\big(f_\theta(\sigma, \mathbf R, \mathbf p, \mathbf z, j, \mathbf q)\big).$$
#
# * $f_\theta$ is the paper's MLP (two hidden layers of 256, LeakyReLU, Tanh output, Table IV);
#   $\mathbf c$ bounds the corrections (5 % strain, 5 rad/m of curvature).
# * $\delta\mathbf u, \delta\mathbf v$ are *body-frame* strain corrections, so $\mathbf R$ stays a rotation: the network
#   learns physics-shaped quantities (gravity sags a segment by bending it; the tendons compress it),
#   not free-form displacements.
# * The input has every action $\mathbf q$ of the robot and the segment index $j$, not only the
#   segment's own actions: the sag of segment 1 depends on the weight and tendons of segments 2-4,
#   and the integration runs base to tip, so the state cannot know them.
# * The **last layer starts at zero**: the untrained Shape-NODE is the prior, and training only has
#   to learn the mismatch. The loss is the paper's eq. 9, the mean distance between predicted and
#   measured backbone points (11 per segment).

# %%
spec4 = RobotSpec.paper(4)
a4 = torch.from_numpy(spec4.sample_actions(N_CHECK, np.random.default_rng(SEED)))
closed = prior_shape(a4, spec4)
rows = []
for solver in SOLVERS:
    model = ShapeNODE(spec4, solver=solver, dtype=torch.float64)
    with torch.no_grad():
        t0 = time.perf_counter()
        pts = model(a4).points
        dt = time.perf_counter() - t0
    gap = (pts - closed.points).norm(dim=-1)
    n_eval = model.evaluations_per_forward()
    rows.append(
        [solver, "adaptive" if n_eval is None else str(n_eval), float(gap.max() * 1e6), float(gap.mean() * 1e6)]
    )
    if solver == "lie_euler":
        assert gap.max() < 1e-12, gap.max()
init_table = markdown_table(
    ["solver (10 steps/segment)", "network evaluations (4 seg)", "max gap to closed form (µm)", "mean gap (µm)"], rows
)
display(Markdown(init_table))

# %% [markdown]
# The untrained model reproduces the prior's closed form to the accuracy of its solver.
# `lie_euler`, the solver we train with, takes the prior's **exact** SE(3) step
# $\mathbf E_j = \exp(hL_j[\xi_j])$ and composes it with the network's correction,
#
# $$\mathbf T_{i+1} = \mathbf T_i\,\mathbf E_j\,\mathbf C_i,\qquad \mathbf C_i \approx \exp(hL_j[(\delta\mathbf u_i, \delta\mathbf v_i)]),$$
#
# so it equals the closed form to rounding and costs **one network evaluation per step**. The
# paper's `fixed_adams` (Adams-Bashforth-Moulton, started by two RK4 steps and with one
# corrector pass) is 2.4x the evaluations for a ~0.1 mm discretisation error on the prior; RK4 is
# 4x. `tests/test_shape_node.py` also checks each generic solver against torchdiffeq integrating
# the prior with the same method and step (to 1e-9 m).
#
# ## 2. Masking, and the change of variable that removes it
#
# Segments have different lengths in different samples ($\ell = \ell_0 + a_0$, 20-80 mm). The paper
# integrates a whole batch in $s$ with the step $ds$ up to the **batch's longest** segment and holds
# each sample's state once it is past its own length (masking). `tdcr_lib.prior_ode` implements
# exactly that. The Shape-NODE instead integrates each segment in its normalised arc length
# $\sigma = s/L_j\in[0,1]$: the same ODE, since $d/d\sigma = L_j\, d/ds$, but every sample takes the
# same 10 steps, needs no mask, and its 11 sample points are grid points, so nothing is
# interpolated and no sample wastes steps past its end.

# %%
spec3 = RobotSpec.paper(3)
a3 = torch.from_numpy(spec3.sample_actions(256, np.random.default_rng(SEED + 1)))
ref = prior_shape(a3, spec3)
masked = prior_shape(a3, spec3, method="ode", step=spec3.ds)  # the paper's scheme, RK4
t0 = time.perf_counter()
prior_shape(a3, spec3, method="ode", step=spec3.ds)
t_mask = time.perf_counter() - t0
rk4 = ShapeNODE(spec3, solver="rk4", dtype=torch.float64)
with torch.no_grad():
    t0 = time.perf_counter()
    norm = rk4(a3)
    t_norm = time.perf_counter() - t0
longest = float(a3.reshape(256, 3, 3)[..., 0].max() + spec3.l0)
mask_table = markdown_table(
    ["scheme (RK4, batch 256, 3 segments)", "steps per segment", "max gap to closed form (µm)", "time (ms)"],
    [
        [
            "masked in s, step 5 mm, grid holds every sample's points (paper)",
            f"{int(np.ceil(longest / spec3.ds))} uniform + {256 * 10} sample points",
            float((masked.points - ref.points).norm(dim=-1).max() * 1e6),
            t_mask * 1e3,
        ],
        [
            "normalised arc length sigma (Shape-NODE)",
            "10",
            float((norm.points - ref.points).norm(dim=-1).max() * 1e6),
            t_norm * 1e3,
        ],
    ],
)
display(Markdown(mask_table))

# %% [markdown]
# To sample every shape at its own points, the masked scheme has to put all 2,560 sample positions
# of the batch into its grid (or interpolate); the normalised scheme gets them for free. Both agree
# with the closed form to micrometres.
#
# ## 3. Training (demonstration) and the plain-NODE ablation
#
# The study's training set per robot: 21,050 truth shapes (uniform random actions, seed 2026),
# split by seed into 20,000 train / 1,000 validation / 50 test. Adam at the paper's 1e-3 with a
# cosine decay to 1e-5, batch 256, the weights with the best validation error are kept. Here we
# retrain the three-segment robot with `DEMO_ITERATIONS` iterations, and beside it the **plain
# neural ODE**: the same network and budget, but the network is the whole vector field (it
# outputs the full twist itself, no prior curvature, no unit tangent, no segment lengths).

# %%
demo_ds = study_dataset(DEMO_SEGMENTS, DEMO_TRAIN + 1050)
spec_d = demo_ds.spec
cfg = ShapeTrainConfig(iterations=DEMO_ITERATIONS, eval_every=EVAL_EVERY, seed=SEED)
runs = {}
for variant in ("prior", "plain"):
    c = cfg if variant == "prior" else replace(cfg, model=replace(cfg.model, prior=False))
    model, hist = train_shape_node(spec_d, demo_ds, c)
    runs[variant] = (model, hist)
    print(
        f"{variant:5s}: {hist['seconds_per_iteration'] * 1e3:.1f} ms/iteration, "
        f"test mean point distance {hist['test_metrics']['mean_dist']:.3f} mm"
    )
split = runs["prior"][1]["split"]
prior_demo = shape_errors(prior_shape(demo_ds.actions_tensor(split["test"]), spec_d), demo_ds.shape(split["test"]))
print(f"prior alone: test mean point distance {prior_demo['mean_dist']:.3f} mm")

fig, ax = plt.subplots(figsize=(6.4, 3.6))
for variant, style in (("prior", "-"), ("plain", "--")):
    h = runs[variant][1]
    name = "Shape-NODE" if variant == "prior" else "plain neural ODE"
    ax.semilogy(h["iteration"], h["train_loss_mm"], style, color="C0", label=f"{name}: train")
    ax.semilogy(h["iteration"], h["val_mean_dist_mm"], style, color="C1", label=f"{name}: validation")
ax.axhline(prior_demo["mean_dist"], color="gray", lw=1, label="prior alone (test)")
ax.set_xlabel("iteration")
ax.set_ylabel("mean point distance (mm)")
ax.set_title(f"{DEMO_SEGMENTS}-segment robot, {len(split['train'])} training shapes")
ax.legend(fontsize=7)
fig.tight_layout()
fig.savefig(FIG / "fig_shape_training.png", dpi=150)
plt.show()

# %%
shipped = load_pretrained("shape_node", n_segments=DEMO_SEGMENTS)
meta = shipped.checkpoint_metadata
print(
    f"shipped {DEMO_SEGMENTS}-segment model: {meta['train_config']['iterations']} iterations, commit "
    f"{meta['git_commit'][:12]}, trained {meta['created']} on {meta['machine']['cpu']} "
    f"({meta['machine']['torch threads']} threads) in {meta['metrics']['seconds_total'] / 60:.1f} min; "
    f"test mean point distance {meta['metrics']['test']['mean_dist']:.3f} mm"
)
print(f"this run: {DEMO_ITERATIONS} iterations, {runs['prior'][1]['test_metrics']['mean_dist']:.3f} mm")
if DEMO_ITERATIONS == meta["train_config"]["iterations"]:  # the shipped recipe: the same weights?
    same = weights_sha256(runs["prior"][0].state_dict()) == meta["weights_sha256"]
    threads = (torch.get_num_threads(), int(meta["machine"]["torch threads"]))
    print(
        f"this run's weights are {'bit-identical to' if same else 'NOT the same as'} the shipped model's (sha256); "
        f"torch threads here {threads[0]}, when it was trained {threads[1]}"
    )

# %% [markdown]
# In a full run the demonstration repeats the shipped model's recipe (same data, seeds and
# iterations) and the cell above compares the weights it gets with the shipped model's by their
# sha256 (with the same seed and code they should agree; a different CPU build or thread count
# may sum floats in another order, so there a difference would not by itself mean other code).
# Under `TDCR_FAST=1` it is a 300-iteration smoke run: it must already beat the prior.
#
# ## 4. Table I: the shipped models on 50 held-out shapes per robot
#
# Errors are taken over every backbone point except the base (fixed for every model), per axis, in
# mm: RMSE and the standard deviation (STD) of the signed error, as in the paper's Table I, plus the
# tip error. The same 50 shapes go through the prior alone and the plain NODE.

# %%
PAPER = {
    1: (0.539, 0.545, 0.290, 0.538, 0.547, 0.290),
    2: (0.314, 0.349, 0.357, 0.314, 0.347, 0.357),
    3: (1.101, 1.169, 0.981, 1.093, 1.168, 0.972),
    4: (1.917, 2.161, 2.094, 1.913, 2.160, 2.094),
}
results, tests, models = {}, {}, {}
for k in (1, 2, 3, 4):
    test = load_dataset(DATA / "eval" / f"shape_test_{k}seg.npz", RobotSpec.paper(k))
    tests[k] = test
    truth = test.shape()
    a = test.actions_tensor(dtype=torch.float32)
    models[k] = load_pretrained("shape_node", n_segments=k)
    results[(k, "Shape-NODE")] = shape_errors(predict(models[k], a), truth)
    results[(k, "plain NODE")] = shape_errors(
        predict(load_pretrained("shape_node", n_segments=k, variant="plain"), a), truth
    )
    results[(k, "prior only")] = shape_errors(prior_shape(test.actions_tensor(), test.spec), truth)

axes = ("x", "y", "z")
table1 = markdown_table(
    ["robot", "RMSE x̃", "ỹ", "z̃", "STD x̃", "ỹ", "z̃", "paper RMSE x̃", "ỹ", "z̃", "paper STD x̃", "ỹ", "z̃"],
    [
        [f"{k} segment" + ("s" if k > 1 else "")]
        + [results[(k, "Shape-NODE")][f"rmse_{ax}"] for ax in axes]
        + [results[(k, "Shape-NODE")][f"std_{ax}"] for ax in axes]
        + list(PAPER[k])
        for k in (1, 2, 3, 4)
    ],
    digits=4,
)
compare = markdown_table(
    ["robot", "model", "RMSE x̃", "ỹ", "z̃", "tip RMSE x̃", "ỹ", "z̃", "mean point dist.", "max point dist."],
    [
        [f"{k}", name]
        + [results[(k, name)][f"rmse_{ax}"] for ax in axes]
        + [results[(k, name)][f"tip_rmse_{ax}"] for ax in axes]
        + [results[(k, name)]["mean_dist"], results[(k, name)]["max_dist"]]
        for k in (1, 2, 3, 4)
        for name in ("Shape-NODE", "prior only", "plain NODE")
    ],
    digits=4,
)
display(Markdown("**Table I** (mm; ours on the gravity-loaded truth robot, the paper's on its simulator)\n\n" + table1))
display(Markdown("**Shape-NODE against the prior alone and the plain neural ODE** (mm, same 50 shapes)\n\n" + compare))

keys = [
    "rmse_x",
    "rmse_y",
    "rmse_z",
    "std_x",
    "std_y",
    "std_z",
    "tip_rmse_x",
    "tip_rmse_y",
    "tip_rmse_z",
    "mean_dist",
    "max_dist",
    "tip_dist",
]
lines = ["segments,model," + ",".join(f"{key}_mm" for key in keys) + ",n_shapes"]
for (k, name), r in results.items():
    lines.append(f"{k},{name}," + ",".join(f"{r[key]:.6f}" for key in keys) + f",{r['n_shapes']}")
(FIG / "table_shape_prediction.csv").write_text("\n".join(lines) + "\n")
(FIG / "table_shape_prediction.md").write_text(
    "# Table I: shape prediction, 50 held-out shapes per robot (mm)\n\n"
    + table1
    + "\n## Against the prior alone and the plain neural ODE\n\n"
    + compare
)

# %% [markdown]
# ## 5. The shape figure
#
# Five test shapes per robot: the truth robot solid, the Shape-NODE's prediction wide and
# transparent on top of it (paper Fig. 3). At this scale the two coincide; the prior (dotted) shows
# what was learned.

# %%
fig = plt.figure(figsize=(13, 3.9))
colors = plt.cm.viridis(np.linspace(0.05, 0.85, 5))
for k in (1, 2, 3, 4):
    ax = fig.add_subplot(1, 4, k, projection="3d")
    test = tests[k]
    idx = np.arange(5)
    truth = test.points[idx] * 1e3
    a = test.actions_tensor(idx, dtype=torch.float32)
    pred = predict(models[k], a).points.double().numpy() * 1e3
    pri = prior_shape(test.actions_tensor(idx), test.spec).points.numpy() * 1e3
    for i, c in enumerate(colors):
        ax.plot(*truth[i].T, color=c, lw=1.6)
        ax.plot(*pred[i].T, color=c, lw=5, alpha=0.3)
        ax.plot(*pri[i].T, color=c, lw=0.8, ls=":")
    allp = np.concatenate([truth.reshape(-1, 3), pri.reshape(-1, 3)])
    lo, hi = allp.min(0), allp.max(0)
    mid, half = (lo + hi) / 2, (hi - lo).max() / 2 + 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (mm)", fontsize=7)
    ax.set_ylabel("y (mm)", fontsize=7)
    ax.set_zlabel("z (mm)", fontsize=7)
    ax.tick_params(labelsize=6)
    r = results[(k, "Shape-NODE")]
    ax.set_title(
        f"({'abcd'[k - 1]}) {k} segment{'s' if k > 1 else ''}: RMSE "
        f"{r['rmse_x']:.3f}/{r['rmse_y']:.3f}/{r['rmse_z']:.3f} mm",
        fontsize=8,
    )
fig.suptitle("Shape-NODE on held-out shapes: truth solid, prediction transparent, prior dotted", fontsize=9)
fig.tight_layout()
fig.savefig(FIG / "fig_shape.png", dpi=150)
plt.show()

# %% [markdown]
# ## 6. What the solver costs and buys
#
# The shipped models were trained through `lie_euler`. Evaluating the same weights with another
# solver integrates the *continuous* ODE those weights define; the difference to the trained map
# shows how much the model relies on its discretisation, and the timings what each solver costs
# (batch 256, three segments, this machine; float64 here so that dopri5's tolerances mean something,
# the float32 timings are in `figures/benchmarks.md`).

# %%
test3 = tests[3]
a3t = test3.actions_tensor()  # float64 here: dopri5's tolerances are below float32 rounding
a256 = torch.from_numpy(spec3.sample_actions(256, np.random.default_rng(SEED + 2)))
solver_rows = []
for solver, steps in (("lie_euler", 10), ("lie_euler", 40), ("fixed_adams", 10), ("rk4", 10), ("dopri5", 10)):
    m = load_pretrained("shape_node", n_segments=3, solver=solver, steps_per_segment=steps, dtype=torch.float64)
    r = shape_errors(predict(m, a3t), test3.shape())
    with torch.no_grad():
        m(a256)
        times = []
        for _ in range(3 if FAST else 7):
            t0 = time.perf_counter()
            m(a256)
            times.append(time.perf_counter() - t0)
    n = m.evaluations_per_forward()
    solver_rows.append(
        [
            f"{solver}, {steps} steps/segment" + (" (trained)" if (solver, steps) == ("lie_euler", 10) else ""),
            "adaptive" if n is None else str(n),
            r["rmse_x"],
            r["rmse_y"],
            r["rmse_z"],
            r["mean_dist"],
            float(np.median(times) * 1e3),
        ]
    )
solver_table = markdown_table(
    ["solver", "network evaluations", "RMSE x̃", "ỹ", "z̃", "mean point dist.", "forward, batch 256, float64 (ms)"],
    solver_rows,
    digits=4,
)
display(Markdown(solver_table))

# %% [markdown]
# ## 7. Results and the targets
#
# The tables go to `figures/results.md` beside the paper's. The assertions are the targets,
# checked on the **shipped** models, so CI checks the real result: every Table I cell at or below
# the paper's, and the learned model at least 5x better than the prior alone on the three-segment
# robot. The demonstration run must beat the prior too, in either mode.

# %%
speedup = {
    k: np.mean([results[(k, "prior only")][f"rmse_{ax}"] / results[(k, "Shape-NODE")][f"rmse_{ax}"] for ax in axes])
    for k in (1, 2, 3, 4)
}
worst = max(results[(k, "Shape-NODE")][f"rmse_{ax}"] for k in (1, 2, 3, 4) for ax in axes)
section = f"""## Shape prediction, Table I (notebook 02)

Shipped Shape-NODEs (`data/models/`, `python -m tdcr_lib train shape_node`: 10k iterations, 20,000 training
shapes per robot, `lie_euler`, float32) on 50 held-out truth shapes per robot (`data/eval/`). Errors over every
backbone point but the base, mm. The paper's numbers are on its own simulator, which integrates the kinematic
model (no gravity); ours are on the gravity-loaded tendon-mechanics truth robot.

{table1}
Against the prior alone and the plain neural ODE (same network, same budget, no prior):

{compare}
Mean RMSE ratio prior / Shape-NODE: {", ".join(f"{k} seg {speedup[k]:.0f}x" for k in (1, 2, 3, 4))}. Largest
Shape-NODE RMSE of any axis and robot: {worst:.3f} mm.

The 3-segment model evaluated with other solvers (the weights were trained through `lie_euler`):

{solver_table}
Figures: `fig_shape.png`, `fig_shape_training.png`; tables `table_shape_prediction.{{csv,md}}`.
Regenerate: `python -m tdcr_lib reproduce --only 02` (the models: `python -m tdcr_lib train shape_node`).
"""
write_section("02_shape_node", section)

for k in (1, 2, 3, 4):
    for i, ax in enumerate(axes):
        ours, paper = results[(k, "Shape-NODE")][f"rmse_{ax}"], PAPER[k][i]
        assert ours <= paper, f"{k} segments, RMSE {ax}: {ours:.3f} mm above the paper's {paper} mm"
        ours, paper = results[(k, "Shape-NODE")][f"std_{ax}"], PAPER[k][3 + i]
        assert ours <= paper, f"{k} segments, STD {ax}: {ours:.3f} mm above the paper's {paper} mm"
assert speedup[3] >= 5.0, f"3 segments: the Shape-NODE is only {speedup[3]:.1f}x better than the prior"
assert all(results[(k, "Shape-NODE")]["mean_dist"] < results[(k, "plain NODE")]["mean_dist"] for k in (1, 2, 3, 4))
assert runs["prior"][1]["test_metrics"]["mean_dist"] < prior_demo["mean_dist"], (
    "the demonstration run did not beat the prior"
)
print("targets met; largest RMSE", round(worst, 3), "mm")
