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
# # 04 — Obstacle avoidance: whole-body clearance a policy can learn, beside a classical whole-body baseline
#
# A tip-only controller cannot know that its middle segment is about to hit something; a shape-aware
# one can. The paper shows this with a three-segment robot following a circle and a square near a
# static obstacle (its figure "obs"), after adding a binary term to eq. 13 and training a new policy.
# This notebook
#
# 1. puts obstacles into the robot's world (`tdcr_lib.robots.obstacles`: spheres and vertical posts, the body's
#    radius in `RobotSpec.body_radius`) and scores every run by the **true** body's clearance;
# 2. shows that the paper's term, `100 * torch.lt(||o - p(S)||^2, 0.01)`, cannot teach anything: its
#    gradient is exactly zero, and a policy trained with it keeps colliding;
# 3. replaces it by a differentiable **clearance term** (a soft hinge on every backbone point's
#    clearance) and trains the obstacle Control-NODE with it, MPC-style through the frozen Shape-NODE and
#    the lab actuation, with the obstacle given as an input, so one policy serves every scenario;
# 4. puts two classical whole-body methods in the same loop: the compensated Jacobian with a null-space term
#    that pushes the Shape-NODE's backbone away from the obstacles, and a **clearance filter** that sends
#    the command nearest to a policy's whose modelled body keeps a margin (a constraint, not a cost), behind
#    the tip-only lab policy and behind ours;
# 5. runs the paper's four scenarios in the lab regime (the main benchmark) and in the paper regime, 5 runs
#    each, then obstacle positions no policy was evaluated on, and a reference that runs through the
#    obstacle.
#
# Regenerate: `python -m tdcr_lib reproduce --only 04`.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import Regime, RobotSpec, load_pretrained, study
from tdcr_lib import trajectories as tr
from tdcr_lib.control.control_obstacle import ObstacleTrainConfig, train_obstacle_control_node
from tdcr_lib.experiments import obstacle_study as obs
from tdcr_lib.report import fast_mode, figures_dir, repo_root, write_section
from tdcr_lib.robots.obstacles import Sphere

FAST = fast_mode()
OBST_ITERATIONS = 20 if FAST else 2000  # obstacle-policy training here (about 20 min on 2 CPU cores)
N_RUNS = 5  # runs per scenario in section 5's tables (random starts, noise seeds), in FAST too (see below)
# runs per scenario in sections 7-8 and the no-obstacle table (no assertion reads them)
N_SIDE_RUNS = 2 if FAST else N_RUNS
N_TUNE_RUNS = 3  # runs per gain when tuning the Jacobian and its null-space gain, in FAST too
N_MOVED = 1 if FAST else 2  # unseen obstacle positions per scenario
PAPER_SCENARIOS = 2 if FAST else 4  # scenarios run in the paper regime
MOVED_SCENARIOS = 2 if FAST else 4  # scenarios whose obstacle section 8 moves
GAINS = study.GAINS  # the tuning grid of the tip gain (as notebook 03), in FAST too
# Section 5's tables are the same size in FAST as in a full run: the clearance policy's lead over the
# null-space Jacobian (section 10's assertion) is smaller than one run's spread and than what a coarser
# tuning of the Jacobian's gains moves it by, so a smaller table could not check it (see the README)
LAB_PERIOD = 10.0  # s, as notebook 03's lab tables
N_POINTS = 200  # paper regime: samples per period, as notebook 03
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
print(f"tdcr_lib {tdcr_lib.__version__}, fast mode: {FAST}, figures -> {FIG}")

# %% [markdown]
# ## 1. Obstacles, the body and its clearance
#
# The robot's body is its backbone $\mathbf p(s)$ thickened by the spacer disks, radius
# $r_b$ = `spec.body_radius` (9 mm; the tendons run at $d$ = 7.5 mm). For an obstacle with signed distance
# function $\phi$ (negative inside) the **clearance** of backbone point $i$ is
#
# $$c_i = \phi(\mathbf p_i) - r_b, \qquad
# \phi_{sphere}(\mathbf p) = \lVert \mathbf p - \mathbf o\rVert - r, \qquad
# \phi_{post}(\mathbf p) = \big\lVert \max\big((d_r, d_z), 0\big)\big\rVert + \min\big(\max(d_r, d_z), 0\big),$$
#
# with $d_r = \lVert \mathbf p_{xy} - \mathbf o_{xy}\rVert - r$ and $d_z = \max(z_{min} - z, z - z_{max})$ for a vertical
# post. $c_i < 0$ is a collision. The truth model does not collide (the body passes through, as a
# simulator without contact does), so `track()` reports, from the **true** shape at every step, the least
# clearance over all backbone points (`min_clearance`, mm) and the number of steps below zero
# (`collisions`), and it flags a run that *starts* in collision instead of scoring it silently.
#
# The paper gives no obstacle positions. Our four scenarios follow its figure's captions, each obstacle
# placed where the body of the obstacle-free lab Control-NODE passes at the lab regime's 10 s period: at
# least 4 mm (about half the body's radius) into it in every run this notebook scores, with 1 run or 5,
# while the reference keeps at least 25 mm from it and the robot's fixed base 10 mm, so the tip can follow
# the reference while the body has to make room (`obs.place_obstacle`, the smallest move that does it; `study.obstacle_scenarios` says from
# where). The cell below checks that they still are: a retrained lab policy whose body passes elsewhere
# makes it fail, and the scenarios must then be placed again (the tables at `7cdf74f` were made with
# positions read off an earlier lab policy, which the shipped one's body missed in three of the four).

# %%
shape_node = load_pretrained("shape_node", n_segments=3)
lab, paper = Regime.lab(), Regime.paper()
SCEN = study.obstacle_scenarios()
lab_refs = study.trajectories_at(LAB_PERIOD, lab.dt)
obs.check_scenarios(spec, SCEN, lab_refs)  # every reference keeps 20 mm from its obstacle
# the obstacle-free lab policy's true bodies in the runs of section 5 (1 and 5 runs, seed 0), and where
# place_obstacle puts each obstacle on them: where it is (no move), or the scenarios are stale
bodies = obs.free_bodies(spec, shape_node, lab, SCEN, lab_refs, n_runs=(1, 5), seed=SEED)
for name, (traj, obst) in SCEN.items():
    _, move, runs = obs.place_obstacle(obst[0], bodies[name], lab_refs[traj], spec.body_radius)
    print(
        f"{study.SCENARIO_NAMES[name]:24s} obstacle-free lab policy's least clearance per run (mm): {np.round(runs * 1e3, 1)}"
    )
    assert not move.any(), (
        f"{name}: the lab policy's body no longer passes 4 mm into it; place it {np.round(move * 1e3)} mm over"
    )

# %% [markdown]
# ## 2. The paper's term is inert
#
# The paper adds $100\cdot\mathbb 1\big[\lVert\mathbf o - \hat{\mathbf p}(S)\rVert^2 < 0.01\big]$ (`torch.lt`) to eq. 13. A comparison
# is a step function of the shape: its derivative is zero wherever it exists, and `torch.lt` returns a
# tensor cut off from the graph, so adding it to the loss changes **no gradient at all**; a policy trained
# with it learns only from the tracking terms. (As written it also fires within 10 cm of the obstacle's
# centre, $\lVert\cdot\rVert^2 < 0.01$ m$^2$, not the 1 cm the text says; the public code compares a distance with
# 0.01.) Below: the policy's gradient from each term on one batch of bodies near an obstacle.

# %%
probe = load_pretrained("control_node", n_segments=3, variant="obstacle")
paper_term, attached, grad_norm = obs.probe_paper_term(shape_node, probe, seed=SEED)
print(f"paper term {paper_term:.2f} (it fires), attached to the graph: {attached}")
print(f"gradient norm: paper term 0 (no graph), clearance term {grad_norm:.3g}")
assert paper_term > 0 and not attached

# %% [markdown]
# ## 3. The clearance term and the obstacle Control-NODE
#
# Ours is a soft hinge on every backbone point of the true body after each period,
#
# $$L_{clear} = w_{c}\sum_i s\,\mathrm{softplus}\!\Big(\frac{m - c_i}{s}\Big),\qquad w_c = 5,\ m = 10\text{ mm},\ s = 2\text{ mm},$$
#
# zero far away, a slope of $w_c$ per metre of intrusion into the margin $m$ (5 mm of target plus 5 mm for
# what the model cannot see), added to the lab loss of notebook 03 (tip, command change and shape change).
# $w_c$ and $c_{far}$ below were picked on obstacle positions no table here uses
# (`python -m tdcr_lib obstacle-selection`). $c_{far}$ = 35 mm and a weight of 10 against 30 on an earlier
# lab policy's fine-tune (10 tracked at 0.498 against 0.550 mm, at the same clearance); on the shipped lab
# policy's fine-tune, weight 5 against 10 (0.489 against 0.506 mm mean RMSE, worst ratio to the obstacle-free
# policy 1.30 against 1.39, the same 10.1 mm least clearance, no collision; a training with half its
# episodes obstacle-free instead of a quarter: 0.514 mm). Where the reference runs through the obstacle
# (section 9) every candidate follows it in.
# The policy (`ControlNODEConfig(variant="obstacle")`) sees everything the lab policy sees and, for each of
# its 10 body points (from the Shape-NODE at the encoders, moved by the measured tip bias along the body),
# how far the nearest obstacle is inside $c_{far}$ = 35 mm and the direction $\mathbf n_i$ away from it,
#
# $$x_i = \frac{c_{far} - \min(c_i, c_{far})}{20\text{ mm}}, \qquad
# \mathbf y_i = \mathbf n_i\,\frac{c_{far} - \min(c_i, c_{far})}{c_{far}},$$
#
# both exactly zero when nothing is within 35 mm: in a free workspace the policy reads what the lab
# policy reads (a first encoding gave the clamped clearance itself, a constant 2.5 for "nothing near",
# through columns the fine-tuning changed: the file shipped at commit 86d6d1d tracked the circle and the
# square with no obstacle 1.32x worse than the lab policy, 0.617 and 0.605 against 0.468 and 0.457 mm,
# by section 8's `obs.run_free`; section 8 measures the shipped policy's price in free space). The obstacle enters as geometry relative to the body, so one policy
# serves spheres and posts anywhere in its training region: each training episode (75 %) gets one obstacle placed on the body that generated its
# target curve, at 25-85 % of its length, shifted sideways by up to its radius plus the body radius,
# spheres of 6-14 mm and posts of 5-10 mm radius, never within 10 mm of the reference; and 15 % of the
# obstacles sit *on* the reference instead, where no tip can both track and keep clear, so that the
# policy learns that clearance comes first (a first version trained without them tracked straight through
# such an obstacle, section 9). The weights start
# from the shipped lab policy, widened by zero columns, so at iteration 0 it *is* the lab policy. The
# paper-term policy is trained the same way with the paper's term in place of ours.
#
# `python -m tdcr_lib train control_node --variant obstacle [--term paper]` writes the shipped files; here a
# training run of `OBST_ITERATIONS` goes to `build/` and the shipped policies are evaluated.

# %%
shipped = {
    t: load_pretrained("control_node", n_segments=3, variant=v)
    for t, v in (("hinge", "obstacle"), ("paper", "obstacle_paper"))
}
if OBST_ITERATIONS:
    cfg = ObstacleTrainConfig(
        iterations=OBST_ITERATIONS,
        seed=SEED,
        **(dict(eval_every=10, n_pool=256, n_val=16, payload_poses=512) if FAST else {}),
    )
    out = repo_root() / "build" / ("fast" if FAST else "full") / "models" / "control_node_obstacle_3seg.pt"
    _, hist = train_obstacle_control_node(shape_node, cfg, checkpoint=out)
    print(f"trained {OBST_ITERATIONS} iterations in {hist['seconds_total'] / 60:.1f} min -> {out}")
obs.plot_training(shipped, path=FIG / "fig_obstacle_training.png")
plt.show()
for t, p in shipped.items():
    m = p.checkpoint_metadata
    print(
        f"{t}: {m['train_config']['iterations']} iterations, {m['metrics']['seconds_total'] / 60:.1f} min, commit {m['git_commit'][:12]}"
    )

# %% [markdown]
# ## 4. The classical whole-body baselines
#
# Redundancy resolution, the standard approach for continuum robots: the compensated Jacobian law of
# notebook 03 for the tip, plus the gradient of a repulsive potential on the Shape-NODE's backbone
# points projected into the tip Jacobian's null space, so it bends the body without moving the tip (to
# first order):
#
# $$\mathbf c = \mathbf q + \Delta\mathbf q_{tip} + (I - J^+J)\big(-k_o \nabla_{\mathbf q} U\big),\qquad
# U(\mathbf q) = \sum_i \tfrac12 \max(0, d_0 - c_i(\mathbf q))^2,\ d_0 = 15\text{ mm}.$$
#
# Its tip gain is tuned on the helix as in notebook 03, its null-space gain $k_o$ on a scenario no table
# evaluates: the helix with a sphere put on the obstacle-free controller's body half-way along it.
#
# The second is a **clearance filter** (`tdcr_lib.control.safety.ClearanceFilter`), the safety-filter
# approach: any policy proposes the command $\mathbf c_0$, and the filter sends the nearest command whose
# Shape-NODE body keeps the margin $m$ = 10 mm,
#
# $$\min_{\mathbf c}\ \|\mathbf c - \mathbf c_0\|^2 \quad\text{s.t.}\quad
# c_i(\mathbf q) + \nabla c_i(\mathbf q)\cdot(\mathbf c - \mathbf q) \ge m \ \text{ for the points near an obstacle},$$
#
# linearised at the last command sent $\mathbf q$ (which kept the margin), so that the command slides
# along the obstacle instead of jumping across it, and solved by Hildreth's dual coordinate ascent. Where
# the proposal keeps the margin it passes unchanged. Behind the tip-only lab policy it makes a classical
# whole-body controller out of a tip controller, row (e); behind ours, row (f), it turns the clearance the
# policy trades against tracking into a constraint (section 9).

# %%
helix_lab = tr.helix(int(round(LAB_PERIOD / lab.dt)))
tau_lab, tip_gain, k_o, tuning_md = obs.tune_baseline(
    spec, shape_node, lab, helix_lab, gains=GAINS, n_runs=N_TUNE_RUNS, seed=SEED
)
display(Markdown(tuning_md))

# %% [markdown]
# ## 5. The four scenarios, lab regime
#
# Rows: (a) the lab Control-NODE of notebook 03, which knows nothing of obstacles; (b) the policy trained
# with the paper's term; (c) the obstacle Control-NODE (ours); (d) the compensated Jacobian with null-space
# avoidance; (e) the lab policy (a) behind the clearance filter; (f) ours (c) behind it; and the
# compensated Jacobian without avoidance. Truth robot, the lab regime (10 Hz, lagging servos,
# backlash, a one-period-old frame, lost frames, the calibrated camera), 5 runs from random starts, the
# reference at the 10 s period; scored after 5 s of settling.


# %%
def lab_rows():
    return obs.controller_rows(spec, shape_node, lab, tau=tau_lab, gain=tip_gain, k_o=k_o)


ev_lab = obs.run_scenarios(spec, lab_rows, SCEN, lab_refs, lab, n_runs=N_RUNS, seed=SEED)
title = f"Obstacle avoidance, lab regime ({LAB_PERIOD:.0f} s period, {N_RUNS} runs; mm)"
table_lab = obs.write_obstacle_table(ev_lab, FIG, "table_obstacles_lab", title, regime="lab", runs=N_RUNS)
display(Markdown(table_lab))

# %% [markdown]
# ## 6. The figure: backbone over time (the paper's layout), and clearance over time


# %%
obs.plot_backbones(ev_lab, SCEN, path=FIG / "fig_obstacles.png")
plt.show()
obs.plot_clearance(ev_lab, SCEN, lab.dt, path=FIG / "fig_obstacle_clearance.png")
plt.show()

# %% [markdown]
# The digital twin draws the obstacles in its camera image (notebook 05's scene): below, scenario (a)'s
# sphere seen by the camera above the robot, with the clearance policy's body half-way round the circle
# and the marker the tracker detects on the tip.

# %%
traj_a = SCEN["circle_above"][0]
obs.plot_twin_view(
    spec,
    SCEN["circle_above"],
    ev_lab["circle_above"].cell(obs.CLEARANCE, traj_a).results[0],
    "scenario (a)",
    path=FIG / "fig_obstacle_camera.png",
)
plt.show()

# %% [markdown]
# ## 7. The paper regime
#
# The same scenarios and rows on the paper's quasi-static robot (no lag, no latency; 200 samples per
# period); the lab-trained policies are told its latency (none). Notebook 03 shows that the lab policy does
# not transfer well to this regime (it expects servos that lag); the numbers below say how that carries
# over to the obstacle policies.

# %%
tau_paper, paper_gain, _, _ = obs.tune_baseline(
    spec, shape_node, paper, tr.helix(N_POINTS), gains=GAINS, n_runs=N_TUNE_RUNS, seed=SEED, avoid=False
)
paper_ctrl = load_pretrained("control_node", n_segments=3)
paper_ctrl.shape_model = shape_node.inference_engine()


def paper_rows():
    rows = obs.controller_rows(spec, shape_node, paper, tau=tau_paper, gain=paper_gain, k_o=k_o)
    return {"Control-NODE (paper), no obstacle input": paper_ctrl, **rows}


paper_refs = {t: tr.TRAJECTORIES[t](N_POINTS) for t in tr.TRAJECTORIES}
scen_paper = dict(list(SCEN.items())[:PAPER_SCENARIOS])
ev_paper = obs.run_scenarios(spec, paper_rows, scen_paper, paper_refs, paper, n_runs=N_SIDE_RUNS, seed=SEED)
title = f"Obstacle avoidance, paper regime ({N_SIDE_RUNS} runs; mm)"
table_paper = obs.write_obstacle_table(ev_paper, FIG, "table_obstacles_paper", title, regime="paper", runs=N_SIDE_RUNS)
display(Markdown(table_paper))

# %% [markdown]
# ## 8. Obstacle positions no table used
#
# Each scenario's obstacle turned about the robot's axis by up to ±25° and lifted by up to ±8 mm (seeded
# draws; inside the training region: on the body's path, off the reference), lab regime, the clearance
# policy beside the null-space Jacobian and the obstacle-free lab policy.

# %%
scen_moved = dict(list(SCEN.items())[:MOVED_SCENARIOS])
ev_moved, names_moved = obs.run_moved(
    spec, lab_rows, scen_moved, lab_refs, lab, n_moved=N_MOVED, n_runs=N_SIDE_RUNS, seed=SEED
)
title = f"Obstacle avoidance at unseen positions, lab regime ({N_SIDE_RUNS} runs; mm)"
table_moved = obs.write_obstacle_table(ev_moved, FIG, "table_obstacles_moved", title, names=names_moved)
display(Markdown(table_moved))

# %% [markdown]
# What the obstacle training costs where there is nothing to avoid: the obstacle policies and the lab
# policy on the circle and the square with **no obstacle** (lab regime, section 8's number of runs). The ratio to the
# lab policy separates the price of fine-tuning from the price of making room, which the scenario tables
# above mix.

# %%
free_rows = {k: v for k, v in lab_rows().items() if k in (obs.FREE, obs.PAPER_TERM, obs.CLEARANCE)}
ev_free, table_free = obs.run_free(
    spec, free_rows, {t: lab_refs[t] for t in ("circle", "square")}, lab, n_runs=N_SIDE_RUNS, seed=SEED
)
display(Markdown(table_free))

# %% [markdown]
# ## 9. A reference that runs through the obstacle
#
# The circle with a sphere (8 mm) sitting on it: no controller can both track and keep clear. A tip
# controller follows the reference into the obstacle; the null-space term acts only in the tip's null
# space and cannot keep clear either. The clearance policy was trained with 15 % of its obstacles on the
# reference, but its loss *trades* clearance against tracking: the tip error $d$ costs $\alpha d^2$ and the
# hinge a slope $w_c$ per point, so the optimum sits where $2\alpha d = w_c k$ for the $k$ points it acts on,
# a few mm from the sphere's centre, inside it. A steeper hinge near contact
# (`ObstacleTrainConfig.contact_weight`) moves that optimum out, but the trainings that tried it (weights
# 400 and 1000) lost the tracking and still collided on their held-out through-obstacle episodes. The
# filter makes clearance a constraint: rows (e) and (f) go round. The printed numbers say what each did.

# %%
on_path = (Sphere((0.05 * np.cos(np.pi / 3), 0.05 * np.sin(np.pi / 3), tr.DEFAULT_HEIGHT), 0.008),)
thru = obs.run_through(spec, lab_rows(), lab_refs["circle"], on_path, lab, seed=SEED)
obs.plot_through(
    thru,
    lab.dt,
    title="Circle through an 8 mm sphere on the reference, lab regime, one run",
    path=FIG / "fig_obstacle_through.png",
)
plt.show()

# %% [markdown]
# ## 10. Targets


# %%
targets = obs.study_targets(ev_lab, ev_moved, shipped["hinge"], thru)
targets_md = targets.table()
display(Markdown(targets_md))
free_coll = {n: ev.cell(obs.FREE, ev.trajectories[0]).collisions for n, ev in ev_lab.items()}
print("obstacle-free lab policy, collision steps per scenario:", free_coll)
wins_md = obs.wins(ev_lab, ev_paper)  # which approach wins where, from the numbers above
display(Markdown(wins_md))

# %% [markdown]
# What the tables say, in numbers, is written into `figures/results.md` by the next cell (and summarised
# in the README); where the clearance policy loses to the null-space Jacobian, or misses a target, the
# targets table above says so.

# %%
section = f"""## Obstacle avoidance (notebook 04)

**Lab regime** ({LAB_PERIOD:.0f} s period, truth robot, {N_RUNS} runs per scenario; the obstacle-free lab policy
collides in {sum(v > 0 for v in free_coll.values())} of 4 scenarios):

{table_lab}
**Paper regime** ({N_POINTS} points per period):

{table_paper}
**Unseen obstacle positions** (lab regime):

{table_moved}
**No obstacle** (lab regime; in brackets the ratio to the obstacle-free lab policy):

{table_free}
{wins_md}

**Targets**

{targets_md}

Null-space gain k_o = {k_o:g}, tip gain {tip_gain:g} (lab), {paper_gain:g} (paper). Figures: `fig_obstacles.png`,
`fig_obstacle_clearance.png`, `fig_obstacle_camera.png`, `fig_obstacle_through.png`, `fig_obstacle_training.png`. Regenerate with
`python -m tdcr_lib reproduce --only 04`.
"""
write_section("04_obstacle_avoidance", section)
# assertions on what holds for the shipped policies (the targets table reports every target, met or not)
collisions = {c: sum(ev.cell(c, ev.trajectories[0]).collisions for ev in ev_lab.values()) for c in obs.ROWS}
assert collisions[obs.PAPER_TERM] > 0, "the paper-term policy should keep colliding (its term has no gradient)"
assert collisions[obs.CLEARANCE] < collisions[obs.FREE], (
    "the clearance policy collides no less than the obstacle-free one"
)
assert sum(v > 0 for v in free_coll.values()) >= 3, "the scenarios must make the obstacle-free policy collide"
mean_rmse = {c: np.mean([ev.cell(c, ev.trajectories[0]).mean_rmse for ev in ev_lab.values()]) for c in obs.ROWS}
assert mean_rmse[obs.CLEARANCE] < mean_rmse[obs.AVOIDING], (
    f"the clearance policy should out-track the null-space Jacobian: {mean_rmse[obs.CLEARANCE]:.4f} vs "
    f"{mean_rmse[obs.AVOIDING]:.4f} mm"
)
assert collisions[obs.SAFE] == 0 and thru[obs.SAFE].metrics["collisions"] == 0, (
    "behind the clearance filter the clearance policy should never collide, a sphere on its reference included"
)
print("assertions passed")
