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
import matplotlib.pyplot as plt
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import RobotSpec, load_pretrained
from tdcr_lib.experiments import plots, study
from tdcr_lib.experiments import shape_eval as se
from tdcr_lib.report import fast_mode, figures_dir, write_section

FAST = fast_mode()
DEMO_SEGMENTS = 3  # robot of the training demonstration
DEMO_ITERATIONS = 300 if FAST else 10_000  # paper: 10k
DEMO_TRAIN = 3_000 if FAST else 20_000  # training samples (plus 1,000 val, 50 test)
EVAL_EVERY = 50 if FAST else 250
N_CHECK = 64 if FAST else 256  # random actions for the initialisation checks
SEED = 0
FIG = figures_dir()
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
init_table, gaps = se.initial_gap(RobotSpec.paper(4), N_CHECK, seed=SEED)
display(Markdown(init_table))
assert gaps["lie_euler"] < 1e-12, gaps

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
display(Markdown(se.masking_comparison(RobotSpec.paper(3), 256, seed=SEED + 1)))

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
demo = se.train_demo(DEMO_SEGMENTS, DEMO_TRAIN, DEMO_ITERATIONS, EVAL_EVERY, seed=SEED)
plots.shape_training(
    demo["runs"],
    demo["prior_mm"],
    title=f"{DEMO_SEGMENTS}-segment robot, {demo['n_train']} training shapes",
    path=FIG / "fig_shape_training.png",
)
plt.show()

# %%
print(se.compare_to_shipped(demo, load_pretrained("shape_node", n_segments=DEMO_SEGMENTS)))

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
results, tests, models = se.table1()
table1, compare = se.write_shape_tables(results, FIG)
display(Markdown("**Table I** (mm; ours on the gravity-loaded truth robot, the paper's on its simulator)\n\n" + table1))
display(Markdown("**Shape-NODE against the prior alone and the plain neural ODE** (mm, same 50 shapes)\n\n" + compare))

# %% [markdown]
# ## 5. The shape figure
#
# Five test shapes per robot: the truth robot solid, the Shape-NODE's prediction wide and
# transparent on top of it (paper Fig. 3). At this scale the two coincide; the prior (dotted) shows
# what was learned.

# %%
plots.shape_panels(
    tests,
    models,
    results,
    title="Shape-NODE on held-out shapes: truth solid, prediction transparent, prior dotted",
    path=FIG / "fig_shape.png",
)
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
solver_table = se.solver_study(tests[3], seed=SEED + 2, repeats=3 if FAST else 7)
display(Markdown(solver_table))

# %% [markdown]
# ## 7. Results and the targets
#
# The tables go to `figures/results.md` beside the paper's. The targets are checked on the
# **shipped** models, so CI checks the real result: every Table I cell at or below the paper's, the
# Shape-NODE better than the plain NODE on every robot, and at least 5x better than the prior alone
# on the three-segment robot. The demonstration run must beat the prior too, in either mode. The
# table records each target with its number; the last line stops the notebook if any is missed.

# %%
ratio = se.prior_ratio(results)
node = {k: results[(k, "Shape-NODE")] for k in se.ROBOTS}
targets = study.Targets()
for k in se.ROBOTS:
    for i, ax in enumerate("xyz"):
        targets.at_most(f"{k} seg, RMSE {ax} at most the paper's (mm)", node[k][f"rmse_{ax}"], se.PAPER_TABLE1[k][i])
        targets.at_most(f"{k} seg, STD {ax} at most the paper's (mm)", node[k][f"std_{ax}"], se.PAPER_TABLE1[k][3 + i])
    plain = results[(k, "plain NODE")]["mean_dist"]
    targets.at_most(f"{k} seg, mean point distance below the plain NODE's (mm)", node[k]["mean_dist"], plain)
targets.check("3 seg: at least 5x better than the prior alone", f"{ratio[3]:.1f}x", ratio[3] >= 5.0, ">= 5x")
demo_mm = demo["runs"]["prior"][1]["test_metrics"]["mean_dist"]
targets.at_most("the demonstration run beats the prior alone (mm)", demo_mm, demo["prior_mm"])
worst = max(node[k][f"rmse_{ax}"] for k in se.ROBOTS for ax in "xyz")
display(Markdown(targets.table()))
section = f"""## Shape prediction, Table I (notebook 02)

Shipped Shape-NODEs (`data/models/`, `python -m tdcr_lib train shape_node`: 10k iterations, 20,000 training
shapes per robot, `lie_euler`, float32) on 50 held-out truth shapes per robot (`data/eval/`). Errors over every
backbone point but the base, mm. The paper's numbers are on its own simulator, which integrates the kinematic
model (no gravity); ours are on the gravity-loaded tendon-mechanics truth robot.

{table1}
Against the prior alone and the plain neural ODE (same network, same budget, no prior):

{compare}
Mean RMSE ratio prior / Shape-NODE: {", ".join(f"{k} seg {ratio[k]:.0f}x" for k in se.ROBOTS)}. Largest
Shape-NODE RMSE of any axis and robot: {worst:.3f} mm.

The 3-segment model evaluated with other solvers (the weights were trained through `lie_euler`):

{solver_table}
**Targets**

{targets.table()}
Figures: `fig_shape.png`, `fig_shape_training.png`; tables `table_shape_prediction.{{csv,md}}`.
Regenerate: `python -m tdcr_lib reproduce --only 02` (the models: `python -m tdcr_lib train shape_node`).
"""
write_section("02_shape_node", section)
assert not targets.missed, f"targets missed: {targets.missed}"
