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
#    on the four trajectories and (c) two trajectories no controller met before, beside the compensated
#    Jacobian, in the lab settings the backlash inverse and the strongest classical row (that law reading
#    its frames through the model), and the shipped lab policy; every policy at the shipped
#    lab policy's budget (3000 iterations through a 10k-iteration model), 3 seeds;
# 4. where the paper's ordering (closed loop < neural ODE < RNN < end-to-end < open loop) holds here, and
#    where it does not.
#
# Every model is loaded from `data/models/` (made by `python -m tdcr_lib sweep`, which runs the trainings
# through Ray when it is installed): the shape comparisons' models from `data/models/study/`, the policies
# and the 10k-iteration models they train through from `data/models/`. This notebook only scores them. Regenerate the tables:
# `python -m tdcr_lib reproduce --only 06`; retrain the models: `python -m tdcr_lib sweep`.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import matplotlib.pyplot as plt
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import RobotSpec, load_pretrained, study
from tdcr_lib import comparison as cmp
from tdcr_lib import trajectories as tr
from tdcr_lib.experiments import comparison_study as cs
from tdcr_lib.experiments import control_study as cst
from tdcr_lib.experiments.sweep import POLICY_ITERATIONS, STUDY_SHAPE_ITERATIONS, TRACKING_SHAPE_ITERATIONS
from tdcr_lib.report import fast_mode, figures_dir, repo_root, write_section

FAST = fast_mode()
torch.set_num_threads(1)  # batch-1 control loops gain nothing from threads, and lose a lot on a busy machine
SEEDS = (0,) if FAST else (0, 1, 2)  # training seeds of the policies run here (shape tables: all 3)
N_RUNS = 1 if FAST else 5  # tracking runs per trajectory (random starts, noise seeds)
N_TUNE_RUNS = 1 if FAST else 3  # runs per gain when tuning the classical baseline
GAINS = (1.0,) if FAST else study.GAINS  # its gain grid (notebook 03's)
INVERSE_GAINS = (0.5,) if FAST else cst.INVERSE_GAINS  # the backlash inverse's (notebook 03's)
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
MODELS = list(cmp.MODEL_NAMES)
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
# budget of the shape comparisons is a fifth of the shipped Shape-NODE's 10,000 iterations, for time (36
# trainings; section 6); the 10k models of seeds 0-2 on 3 segments (the ones the policies of section 4
# train through) and of seed 0 on 4 segments are columns of the first table. Every row below is
# scored by the **point RMSE** (mm): the root mean square Euclidean error over every backbone point but the
# fixed base.

# %%
jobs = cs.require_sweep()
nets = {m: cmp.load_study_model(m, 3, 0) for m in MODELS}
display(Markdown(cs.models_table(nets)))
hist = {(m, s): cmp.load_study_model(m, 3, s).checkpoint_metadata["history"] for m in MODELS for s in (0, 1, 2)}
cs.plot_training(hist, path=FIG / "fig_comparison_training.png")
plt.show()

# %% [markdown]
# ## 2. Shape prediction in distribution
#
# The held-out test shapes of each robot (`data/eval/shape_test_<n>seg.npz`, the 50 shapes every model's
# split held out), mean ± std over the three seeds. The last columns are the models trained at the
# shipped budget (10,000 iterations): seed 0's are the shipped Shape-NODE and plain neural ODE and the MLP
# and RNN trained the same way (`load_pretrained("shape_node", n_segments=k, variant="mlp" | "rnn")`); on 3
# segments seeds 1 and 2 too (mean ± std over the three), the models section 4's policies train through.

# %%
sets = cmp.evaluation_sets()
shape_rows = cmp.shape_study(sets=sets)
id_table, ood_table = cmp.shape_tables(shape_rows, cs.shipped_rmse(MODELS))
cmp.rows_csv(shape_rows, FIG / "table_comparison_shapes.csv")
display(Markdown("**Point RMSE (mm), in distribution**\n\n" + id_table))

# %%
test3 = tdcr_lib.load_dataset(repo_root() / "data" / "eval" / "shape_test_3seg.npz", spec)
cs.plot_bent_shape(nets, test3, path=FIG / "fig_comparison_shapes.png")
plt.show()

# %% [markdown]
# ## 3. Out of distribution: the outer ring of the action box, and payloads
#
# **(a)** Every model trained again (same budget, seeds) on the samples whose normalised action radius
# $\lVert \mathbf q / \mathbf q_{max}\rVert / \sqrt{3n}$ is within the 70th percentile of the training split,
# and scored on a fresh set of 400 shapes (`data/generated/eval/comparison_region_3seg.npz`, made from its seed) split at that radius into
# its inner part and the **outer ring** (the 27 % beyond it); the growth is outer / inner, per seed. The
# full-box model on the same outer ring shows what the missing data costs. **(b)** The full-box models,
# trained at 0 g, on 100 shapes with a 10 and a 20 g tip payload and the same actions at 0 g; growth =
# 20 g / 0 g. Neither the prior nor any network is told the payload, so its sag (up to about 25 mm) is
# error that no model can learn from 0 g data: the absolute errors at 20 g say more than the ratios there.

# %%
display(Markdown("**Point RMSE (mm) out of distribution** (mean ± std over seeds; growth per seed)\n\n" + ood_table))
cs.plot_growth(shape_rows, MODELS, path=FIG / "fig_comparison_ood.png")
plt.show()

# %% [markdown]
# Why the payload ratios reward the worse models: the sag itself is the same for every model (it is in the
# truth, not in any model), and it is nearly orthogonal to each model's own error, so the two add in
# quadrature, $e_{20} \approx \sqrt{e_0^2 + e_{sag}^2}$, with $e_{sag}$ the point RMSE between the truth at
# 20 g and at 0 g for the same actions. A model that is already 4 mm off at 0 g grows by a smaller factor.
# The check, per model (3 segments, seed means):

# %%
quad_md = cs.point_rmse_payload(sets, cmp.summarise(shape_rows), MODELS)
display(Markdown(quad_md))

# %% [markdown]
# ## 4. Policies through each model, on the truth robot
#
# For every shape model and seed, a lab Control-NODE trained MPC-style (eq. 13) through it with the recipe
# and budget of the shipped lab policy (notebook 03: preview of 5 targets, the actuation model, randomised
# lag, backlash and payload; 3000 iterations), through the model trained at the shipped Shape-NODE's
# budget (10,000 iterations), the policy's seed that of its model. Through the seed-0 Shape-NODE that
# policy *is* the shipped lab policy: the same job (recipe, seed, budget, shape model), trained once. The
# paper's open-loop baseline `J+ dx_ref` (it integrates its own commands and never reads the camera) runs
# on each model too. In the same loop: the **compensated Jacobian** on the shipped Shape-NODE (gain tuned
# here on the helix), in the lab settings the **backlash inverse** (notebook 03: the compensated Jacobian
# told the dead band a reversal test identifies on the robot, its gain tuned on the helix over notebook
# 03's grid) and notebook 03's strongest classical row, that law **reading its frames through the model**
# (its offset filtered), tuned the same way, and the **shipped lab policy** again, acting through the
# Shape-NODE's float64 inference engine as notebook 03 runs it. Every controller meets
# the same start states and noise seeds; the tables give the mean RMSE over axes (mm), mean ± std over the
# policies' seeds.
#
# Two lab settings. At notebook 03's headline **10 s period** the camera's feedback corrects most of any
# model's error (each policy estimates the measured tip's offset from its model's prediction), so policies
# trained through very different models track within a few hundredths of a millimetre of each other:
# that setting says little about the models. The **hard setting** gives the feedback less to work with:
# the **5 s period** (tip speeds up to 63 mm/s, the fastest of notebook 03's sweep) and **30 % of the
# camera frames lost**, so that the policy must predict with its model between measurements. It is the
# setting this notebook compares the models on.


# %%
setups = cs.settings(
    lab_period=LAB_PERIOD,
    hard_period=HARD_PERIOD,
    hard_loss=HARD_LOSS,
    trajectories=TRAJ,
    unseen=UNSEEN,
    paper_trajectories=PAPER_TRAJ,
    n_points=N_POINTS,
)
shape_node = load_pretrained("shape_node", n_segments=3)
track_rows, gains = cs.run_tracking(
    spec, shape_node, setups, seeds=SEEDS, n_runs=N_RUNS, n_tune_runs=N_TUNE_RUNS, gains=GAINS, seed=SEED,
    inverse_gains=INVERSE_GAINS,
)  # fmt: skip
cmp.rows_csv(
    [{**r, "regime": n} for n, rows in track_rows.items() for r in rows], FIG / "table_comparison_tracking.csv"
)
paper_map = {cs.closed_loop(m): cmp.PAPER_SQUARE[m] for m in MODELS} | {
    cs.open_loop("node"): cmp.PAPER_SQUARE["open_loop"]
}
names = {**study.TRAJECTORY_NAMES, "triangle": "Triangle (unseen)", "lissajous": "Lissajous (unseen)"}
tables = {
    n: cmp.seed_table(track_rows[n], TRAJ + UNSEEN if n != "paper" else PAPER_TRAJ, paper=paper_map, names=names)
    for n in setups
}
# the shipped lab policy, run twice: as the seed-0 row through the Shape-NODE (acting through the torch model)
# and as the reference row (through the float64 inference engine of the same model)
same = cs.same_policy_gap(track_rows)
display(
    Markdown(
        f"**Lab regime, hard** ({HARD_PERIOD:.0f} s period, {HARD_LOSS:.0%} of the frames lost; truth robot, {N_RUNS} runs; "
        "mean RMSE over axes, mm)\n\n"
        + tables["lab_hard"]
        + f"\n**Lab regime** ({LAB_PERIOD:.0f} s period at 10 Hz)\n\n"
        + tables["lab"]
        + f"\n**Paper regime** ({N_POINTS} points per period)\n\n"
        + tables["paper"]
        + f"\n{same}"
    )
)

# %%
cs.plot_square_bars(
    track_rows,
    {n: setups[n][3] for n in ("lab", "lab_hard")},
    len(SEEDS),
    path=FIG / "fig_comparison_bars.png",
)
plt.show()

# %% [markdown]
# ## 5. Where the paper's ordering holds, and the targets


# %%
SETTINGS = {n: setups[n][3] for n in ("lab_hard", "lab")}  # the hard setting first: it tells the models apart
order_md = cs.ordering(track_rows, SETTINGS)
display(Markdown(order_md))
targets, closed, best_open, compensated = cs.study_targets(
    shape_rows, track_rows, SETTINGS, models=MODELS, trajectories=TRAJ, unseen=UNSEEN
)
targets_md = targets.table()
display(Markdown(targets_md))
inverse_md = cs.inverse_text(track_rows, SETTINGS, TRAJ)
display(Markdown(inverse_md))
assert inverse_md, "the lab settings run the backlash inverse"

# %% [markdown]
# ## 6. The sweep: what retraining the study costs
#
# `python -m tdcr_lib sweep` runs the study's 60 trainings (4 shape models x 3 seeds x 3 settings for the
# shape comparisons; for the policies, 4 shape models x 3 seeds at 10k iterations, of which seed 0's are
# the shipped ones, and a policy through each) as independent jobs: through Ray when it is installed
# (`pip install -e ".[cluster]"`; `ray.init()` here, `--address` to join a cluster), else one after another.
# A job's checkpoint is written with the driver's commit; a re-run skips every job whose checkpoint is there,
# valid and trained with the job's config; a failed job is reported by name and only the jobs that need it
# are skipped. `--jobs all` adds the trainings of notebooks 02-04, `--budget paper` trains the shape
# comparisons at the shipped budget too (10k iterations).

# %%
sweep_md = cs.sweep_cost(jobs)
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

Policies trained {POLICY_ITERATIONS} iterations (the shipped lab policy's recipe and budget) through each 3-segment model
trained {TRACKING_SHAPE_ITERATIONS} iterations, {len(SEEDS)} seeds; the seed-0 policy through the Shape-NODE is the shipped
lab policy. Truth robot, {N_RUNS} runs; mean RMSE over axes, mm.

**Tracking, lab regime, hard** ({HARD_PERIOD:.0f} s period, {HARD_LOSS:.0%} of the camera frames lost; the setting that tells the
models apart):

{tables["lab_hard"]}
**Tracking, lab regime** ({LAB_PERIOD:.0f} s period):

{tables["lab"]}
**Tracking, paper regime** ({N_POINTS} points per period):

{tables["paper"]}
{same}

{order_md}

{inverse_md}

**Targets**

{targets_md}

{sweep_md}

Figures: `fig_comparison_training.png`, `fig_comparison_shapes.png`, `fig_comparison_ood.png`, `fig_comparison_bars.png`.
Regenerate with `python -m tdcr_lib reproduce --only 06` (retrain: `python -m tdcr_lib sweep`).
"""
write_section("06_comparison", section)
(FIG / "table_comparison_shapes.md").write_text(
    f"# Comparison study: shape models (notebook 06)\n\nPoint RMSE (mm), mean ± std over 3 seeds, "
    f"{STUDY_SHAPE_ITERATIONS} iterations each; the last columns are the 10k-iteration models (3 segments: seeds 0-2; "
    f"4 segments: seed 0).\n\n{id_table}\n"
    f"Out of distribution:\n\n{ood_table}"
)
(FIG / "table_comparison_tracking.md").write_text(
    f"# Comparison study: policies through each model (notebook 06)\n\nPolicies trained {POLICY_ITERATIONS} iterations "
    f"through each {TRACKING_SHAPE_ITERATIONS}-iteration 3-segment model. Mean RMSE over axes (mm), mean ± std over "
    f"{len(SEEDS)} policy seeds, {N_RUNS} runs each, truth robot; worst max error over seeds and trajectories.\n\n"
    f"**Lab regime, hard: {HARD_PERIOD:.0f} s period, {HARD_LOSS:.0%} of the frames lost**\n\n{tables['lab_hard']}\n"
    f"**Lab regime, {LAB_PERIOD:.0f} s period**\n\n{tables['lab']}\n**Paper regime, {N_POINTS} points per period**\n\n"
    f"{tables['paper']}"
)
for k in (3, 4):
    best = min(MODELS, key=lambda m, k=k: cmp.summarise(shape_rows)[(m, k, "test")][0])
    assert best == "node", f"{k} seg: the Shape-NODE is not the most accurate shape model ({best} is)"
for setting in SETTINGS:
    assert max(closed[setting].values()) < best_open[setting], f"{setting}: a closed loop lost to open-loop J+"
    # the compensated Jacobian on the shipped Shape-NODE in the same loop (the backlash inverses, stronger,
    # are reported above, with who wins)
    assert closed[setting]["node"] < compensated[setting], (
        f"{setting}: the policy through the Shape-NODE ({closed[setting]['node']:.3f} mm) lost to the compensated "
        f"Jacobian ({compensated[setting]:.3f} mm)"
    )
