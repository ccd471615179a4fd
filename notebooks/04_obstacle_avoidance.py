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
# 4. puts a classical whole-body baseline in the same loop: the compensated Jacobian with a null-space term
#    that pushes the Shape-NODE's backbone away from the obstacles;
# 5. runs the paper's four scenarios in the lab regime (the main benchmark) and in the paper regime, 5 runs
#    each, then obstacle positions no policy was evaluated on, and a reference that runs through the
#    obstacle.
#
# Regenerate: `python -m tdcr_lib reproduce --only 04`.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import time

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import Regime, RobotSpec, SimRobot, load_pretrained, study, track
from tdcr_lib import trajectories as tr
from tdcr_lib.control.control_obstacle import (
    ObstacleTrainConfig,
    clearance_loss,
    paper_obstacle_term,
    train_obstacle_control_node,
)
from tdcr_lib.control.controllers import identify_servo_lag
from tdcr_lib.experiments import plots
from tdcr_lib.report import fast_mode, figures_dir, repo_root, write_section
from tdcr_lib.robots.obstacles import Sphere, pack

FAST = fast_mode()
OBST_ITERATIONS = 20 if FAST else 2000  # obstacle-policy training here (about 20 min on 2 CPU cores)
N_RUNS = 1 if FAST else 5  # runs per scenario (random starts, noise seeds)
N_TUNE_RUNS = 1 if FAST else 3  # runs per gain when tuning the Jacobian and its null-space gain
N_MOVED = 1 if FAST else 2  # unseen obstacle positions per scenario
PAPER_SCENARIOS = 2 if FAST else 4  # scenarios run in the paper regime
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
# placed where the body of an obstacle-free controller passes (read from runs of the lab Control-NODE and
# the compensated Jacobian at the lab regime's 10 s period), at least 25 mm from the reference, so the tip
# can follow the reference while the body has to make room.

# %%
shape_node = load_pretrained("shape_node", n_segments=3)
engine = shape_node.inference_engine()
lab, paper = Regime.lab(), Regime.paper()
SCEN = study.obstacle_scenarios()
lab_refs = study.trajectories_at(LAB_PERIOD, lab.dt)
for name, (traj, obst) in SCEN.items():
    ref_clear = min(float(o.distance(lab_refs[traj]).min()) for o in obst) - spec.body_radius
    print(f"{study.SCENARIO_NAMES[name]:24s} {traj:7s} {obst[0]}  reference clearance {ref_clear * 1e3:.0f} mm")
    assert ref_clear > 0.02


def sim(regime, obstacles=()):
    return lambda batch, seed: SimRobot(spec, regime=regime, batch=batch, seed=seed, obstacles=obstacles)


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
q = (
    (torch.rand(64, 9, generator=torch.Generator().manual_seed(SEED), dtype=shape_node.dtype) * 2 - 1)
    * 0.3
    * probe.bounds
)
shape = shape_node(q)
obst_b = pack([Sphere((0.01, -0.02, 0.07), 0.01)], 64, dtype=shape_node.dtype)
tip = shape.tip
c, _ = probe.step_lab(
    probe.points_input(shape.points),
    tip,
    torch.zeros_like(tip),
    torch.ones(64, 1, dtype=tip.dtype),
    tip.unsqueeze(1).repeat(1, 5, 1),
    q,
    q,
    torch.zeros(64, 8, dtype=tip.dtype),
    obst_b,
)
body = shape_node(c).points
params = list(probe.parameters())
paper_term = paper_obstacle_term(body, obst_b[:, 0, :3]).mean()
hinge = clearance_loss(body, obst_b, spec.body_radius, margin=0.010, softness=0.002).mean()
print(f"paper term {float(paper_term):.2f} (it fires), attached to the graph: {paper_term.grad_fn is not None}")
g_hinge = torch.autograd.grad(hinge, params)
print(
    f"gradient norm: paper term 0 (no graph), clearance term {float(torch.cat([g.flatten() for g in g_hinge]).norm()):.3g}"
)
assert paper_term > 0 and paper_term.grad_fn is None

# %% [markdown]
# ## 3. The clearance term and the obstacle Control-NODE
#
# Ours is a soft hinge on every backbone point of the true body after each period,
#
# $$L_{clear} = w_{c}\sum_i s\,\mathrm{softplus}\!\Big(\frac{m - c_i}{s}\Big),\qquad w_c = 30,\ m = 10\text{ mm},\ s = 2\text{ mm},$$
#
# zero far away, a slope of $w_c$ per metre of intrusion into the margin $m$ (5 mm of target plus 5 mm for
# what the model cannot see), added to the lab loss of notebook 03 (tip, command change and shape change).
# The policy (`ControlNODEConfig(variant="obstacle")`) sees everything the lab policy sees and, for each of
# its 10 body points, the clearance from the nearest obstacle and the unit direction away from it (the
# points from the Shape-NODE at the encoders, moved by the measured tip bias along the body). The
# obstacle enters as geometry relative to the body, so one policy serves spheres and posts anywhere in its
# training region: each training episode (75 %) gets one obstacle placed on the body that generated its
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
        iterations=OBST_ITERATIONS, seed=SEED, **(dict(eval_every=10, n_pool=256, n_val=16) if FAST else {})
    )
    out = repo_root() / "build" / ("fast" if FAST else "full") / "models" / "control_node_obstacle_3seg.pt"
    _, hist = train_obstacle_control_node(shape_node, cfg, checkpoint=out)
    print(f"trained {OBST_ITERATIONS} iterations in {hist['seconds_total'] / 60:.1f} min -> {out}")
fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
for t, p in shipped.items():
    h, oh = p.checkpoint_metadata["history"], p.checkpoint_metadata["obstacle_history"]
    label = {"hinge": "clearance term (ours)", "paper": "paper's binary term"}[t]
    ax[0].plot(h["iteration"], oh["val_rmse_mm"], label=label)
    ax[1].plot(h["iteration"], oh["val_shortfall_mm"], label=label)
    ax[2].plot(h["iteration"], oh["val_colliding_episodes"], label=label)
for a, y in zip(
    ax,
    (
        "validation tip RMSE (mm)",
        "mean clearance shortfall below 5 mm (mm)",
        "colliding episodes (of ~96 with an obstacle)",
    ),
):
    a.set_xlabel("iteration")
    a.set_ylabel(y)
    a.grid(alpha=0.3)
ax[0].legend()
fig.suptitle("The shipped obstacle policies' training (held-out episodes through the training plant)")
fig.tight_layout(rect=(0, 0, 1, 0.93))
fig.savefig(FIG / "fig_obstacle_training.png", dpi=110)
plt.show()
for t, p in shipped.items():
    m = p.checkpoint_metadata
    print(
        f"{t}: {m['train_config']['iterations']} iterations, {m['metrics']['seconds_total'] / 60:.1f} min, "
        f"commit {m['git_commit'][:12]}"
    )

# %% [markdown]
# ## 4. The classical whole-body baseline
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

# %%
tau_lab = identify_servo_lag(SimRobot(spec, regime=lab))["tau"]
helix_lab = tr.helix(int(round(LAB_PERIOD / lab.dt)))
GAINS = (0.85, 1.0) if FAST else study.GAINS
tip_gain, _ = study.tune_gain(
    lambda g: study.classical_controller(study.COMPENSATED, spec, shape_node, gain=g, regime=lab, servo_tau=tau_lab),
    helix_lab,
    sim(lab),
    GAINS,
    spec=spec,
    n_runs=N_TUNE_RUNS,
    seed=SEED + 100,
)
free_jac = study.classical_controller(study.COMPENSATED, spec, shape_node, gain=tip_gain, regime=lab, servo_tau=tau_lab)
run = track(free_jac, SimRobot(spec, regime=lab, seed=SEED + 7), helix_lab, settle=50)
mid = run.shapes[0, run.shapes.shape[1] // 2]
tune_obst = (Sphere(tuple(np.round(mid[mid.shape[0] // 2], 3)), 0.010),)
k_o, tune_cells = study.tune_avoidance(
    lambda g: study.avoiding_controller(spec, shape_node, gain=tip_gain, avoid_gain=g, regime=lab, servo_tau=tau_lab),
    helix_lab,
    sim(lab, tune_obst),
    spec=spec,
    n_runs=N_TUNE_RUNS,
    seed=SEED + 100,
    obstacles=tune_obst,
)
display(
    Markdown(
        f"tip gain K = {tip_gain:g} (helix); tuning obstacle {tune_obst[0]}\n\n"
        "| k_o | mean RMSE | min clearance | collision steps |\n|---|---|---|---|\n"
        + "\n".join(
            f"| {f'**{g:g}**' if g == k_o else f'{g:g}'} | {c.mean_rmse:.3f} | {c.min_clearance:.1f} | {c.collisions} |"
            for g, c in tune_cells.items()
        )
    )
)


# %% [markdown]
# ## 5. The four scenarios, lab regime
#
# Rows: (a) the lab Control-NODE of notebook 03, which knows nothing of obstacles; (b) the policy trained
# with the paper's term; (c) the obstacle Control-NODE (ours); (d) the compensated Jacobian with null-space
# avoidance; and the compensated Jacobian without it. Truth robot, the lab regime (10 Hz, lagging servos,
# backlash, a one-period-old frame, lost frames, the calibrated camera), 5 runs from random starts, the
# reference at the 10 s period; scored after 5 s of settling.


# %%
def policy(variant, regime):
    p = load_pretrained("control_node", n_segments=3, variant=variant)
    p.shape_model, p.latency = engine, regime.latency
    return p


def rows(regime, tau, gain):
    return {
        "(a) Control-NODE (lab), no obstacle input": policy("lab", regime),
        "(b) Control-NODE, paper's term": policy("obstacle_paper", regime),
        "(c) Control-NODE, clearance term (ours)": policy("obstacle", regime),
        "(d) " + study.AVOIDING: study.avoiding_controller(
            spec, shape_node, gain=gain, avoid_gain=k_o, regime=regime, servo_tau=tau
        ),
        study.COMPENSATED: study.classical_controller(
            study.COMPENSATED, spec, shape_node, gain=gain, regime=regime, servo_tau=tau
        ),
    }


A, B, C, D = (
    "(a) Control-NODE (lab), no obstacle input",
    "(b) Control-NODE, paper's term",
    "(c) Control-NODE, clearance term (ours)",
    "(d) " + study.AVOIDING,
)
t0 = time.perf_counter()
ev_lab = {
    name: study.evaluate(
        rows(lab, tau_lab, tip_gain),
        {traj: lab_refs[traj]},
        sim(lab, obst),
        spec=spec,
        n_runs=N_RUNS,
        seed=SEED,
        progress=False,
        obstacles=obst,
    )
    for name, (traj, obst) in SCEN.items()
}
print(f"lab regime: 4 scenarios x 5 controllers x {N_RUNS} runs in {time.perf_counter() - t0:.0f} s")
table_lab = study.obstacle_table(ev_lab)
(FIG / "table_obstacles_lab.md").write_text(
    f"# Obstacle avoidance, lab regime ({LAB_PERIOD:.0f} s period, {N_RUNS} runs; mm)\n\n" + table_lab
)
study.obstacle_csv(ev_lab, FIG / "table_obstacles_lab.csv", regime="lab", runs=N_RUNS)
display(Markdown(table_lab))
for ev in ev_lab.values():
    assert all(ev.cell(c, ev.trajectories[0]).start_collisions == 0 for c in ev.controllers)  # no run starts inside


# %% [markdown]
# ## 6. The figure: backbone over time (the paper's layout), and clearance over time


# %%
fig = plt.figure(figsize=(15, 4.2))
for k, (name, (traj, obst)) in enumerate(SCEN.items()):
    ax = fig.add_subplot(1, 4, k + 1, projection="3d")
    res = ev_lab[name].cell(C, traj).results[0]
    cmap = plt.get_cmap("viridis")
    T = res.shapes.shape[1]
    for j in range(0, T, max(1, T // 25)):
        pts = res.shapes[0, j] * 1e3
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color=cmap(j / T), lw=1.0)
    ax.scatter(*(res.targets.T * 1e3), color="red", s=3)
    for o in obst:
        plots.draw_obstacle(ax, o)
    ax.set_title(f"({'abcd'[k]}) {study.SCENARIO_NAMES[name]}", fontsize=9)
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
fig.tight_layout()
fig.savefig(FIG / "fig_obstacles.png", dpi=110)
plt.show()

fig, ax = plt.subplots(1, 4, figsize=(15, 3.2), sharey=True)
for k, (name, (traj, _obst)) in enumerate(SCEN.items()):
    for c, col in ((A, "tab:gray"), (B, "tab:orange"), (C, "tab:blue"), (D, "tab:purple")):
        res = ev_lab[name].cell(c, traj).results[0]
        ax[k].plot(np.arange(res.clearance.shape[1]) * lab.dt, res.clearance[0] * 1e3, color=col, label=c[:3], lw=1.2)
    ax[k].axhline(0, color="k", lw=0.8)
    ax[k].axhline(5, color="k", lw=0.8, ls="--")
    ax[k].set_title(study.SCENARIO_NAMES[name], fontsize=9)
    ax[k].set_xlabel("time (s)")
    ax[k].grid(alpha=0.3)
ax[0].set_ylabel("least body clearance (mm)")
fig.legend(*ax[0].get_legend_handles_labels(), loc="center right", fontsize=8)
fig.suptitle("Clearance over time, run 1 of each scenario (below 0: collision; dashed: the 5 mm target)", fontsize=10)
fig.tight_layout(rect=(0, 0, 0.96, 1))
fig.savefig(FIG / "fig_obstacle_clearance.png", dpi=110)
plt.show()

# %% [markdown]
# The digital twin draws the obstacles in its camera image (notebook 05's scene): below, scenario (a)'s
# sphere seen by the camera above the robot, with the clearance policy's body half-way round the circle
# and the marker the tracker detects on the tip.

# %%
from tdcr_lib.robots.sim import TwinRobot

traj_a, obst_a = SCEN["circle_above"]
res_a = ev_lab["circle_above"].cell(C, traj_a).results[0]
with TwinRobot(spec, obstacles=obst_a) as twin:
    seen = twin.reset(torch.as_tensor(res_a.actions[0, res_a.actions.shape[1] // 2]).unsqueeze(0))
    frame = twin.last_frame
fig, ax = plt.subplots(figsize=(5.5, 4.2))
ax.imshow(frame[..., ::-1])
ax.set_axis_off()  # the camera's BGR frame, shown as RGB
ax.set_title(f"twin camera, scenario (a): tip {'detected' if seen.tip is not None else 'not detected'}", fontsize=9)
fig.tight_layout()
fig.savefig(FIG / "fig_obstacle_camera.png", dpi=100)
plt.show()

# %% [markdown]
# ## 7. The paper regime
#
# The same scenarios and rows on the paper's quasi-static robot (no lag, no latency; 200 samples per
# period); the lab-trained policies are told its latency (none). Notebook 03 shows that the lab policy does
# not transfer well to this regime (it expects servos that lag); the numbers below say how that carries
# over to the obstacle policies.

# %%
tau_paper = identify_servo_lag(SimRobot(spec, regime=paper))["tau"]
paper_gain, _ = study.tune_gain(
    lambda g: study.classical_controller(
        study.COMPENSATED, spec, shape_node, gain=g, regime=paper, servo_tau=tau_paper
    ),
    tr.helix(N_POINTS),
    sim(paper),
    GAINS,
    spec=spec,
    n_runs=N_TUNE_RUNS,
    seed=SEED + 100,
)
paper_ctrl = load_pretrained("control_node", n_segments=3)
paper_ctrl.shape_model = engine
t0 = time.perf_counter()
ev_paper = {}
for name, (traj, obst) in list(SCEN.items())[:PAPER_SCENARIOS]:
    ctrl = {"Control-NODE (paper), no obstacle input": paper_ctrl, **rows(paper, tau_paper, paper_gain)}
    ev_paper[name] = study.evaluate(
        ctrl,
        {traj: tr.TRAJECTORIES[traj](N_POINTS)},
        sim(paper, obst),
        spec=spec,
        n_runs=N_RUNS,
        seed=SEED,
        progress=False,
        obstacles=obst,
    )
print(f"paper regime: {len(ev_paper)} scenarios in {time.perf_counter() - t0:.0f} s")
table_paper = study.obstacle_table(ev_paper)
(FIG / "table_obstacles_paper.md").write_text(
    f"# Obstacle avoidance, paper regime ({N_RUNS} runs; mm)\n\n" + table_paper
)
study.obstacle_csv(ev_paper, FIG / "table_obstacles_paper.csv", regime="paper", runs=N_RUNS)
display(Markdown(table_paper))

# %% [markdown]
# ## 8. Obstacle positions no table used
#
# Each scenario's obstacle turned about the robot's axis by up to ±25° and lifted by up to ±8 mm (seeded
# draws; inside the training region: on the body's path, off the reference), lab regime, the clearance
# policy beside the null-space Jacobian and the obstacle-free lab policy.

# %%
rng = np.random.default_rng(SEED + 4)
ev_moved = {}
for name, (traj, obst) in SCEN.items():
    for j in range(N_MOVED):
        moved = study.moved_obstacles(obst, rng)
        r = rows(lab, tau_lab, tip_gain)
        ev_moved[f"{name}_moved{j + 1}"] = study.evaluate(
            {k: r[k] for k in (A, C, D)},
            {traj: lab_refs[traj]},
            sim(lab, moved),
            spec=spec,
            n_runs=N_RUNS,
            seed=SEED + 1 + j,
            progress=False,
            obstacles=moved,
        )
        print(f"{name}_moved{j + 1}: {moved[0]}")
names_moved = {k: study.SCENARIO_NAMES[k.rsplit("_moved", 1)[0]] + f", moved {k[-1]}" for k in ev_moved}
table_moved = study.obstacle_table(ev_moved, names=names_moved)
(FIG / "table_obstacles_moved.md").write_text(
    f"# Obstacle avoidance at unseen positions, lab regime ({N_RUNS} runs; mm)\n\n" + table_moved
)
display(Markdown(table_moved))

# %% [markdown]
# ## 9. A reference that runs through the obstacle
#
# The circle with a sphere (8 mm) sitting on it: no controller can both track and keep clear. A tip
# controller follows the reference into the obstacle; the clearance policy, trained with 15 % of its
# obstacles on the reference, should give up tracking for clearance; the null-space term acts only in the
# tip's null space and cannot. The printed numbers say what each did.

# %%
on_path = (Sphere((0.05 * np.cos(np.pi / 3), 0.05 * np.sin(np.pi / 3), tr.DEFAULT_HEIGHT), 0.008),)
thru = {}
r = rows(lab, tau_lab, tip_gain)
for c in (A, C, D):
    thru[c] = track(r[c], SimRobot(spec, regime=lab, seed=SEED, obstacles=on_path), lab_refs["circle"], settle=50)
fig, ax = plt.subplots(1, 2, figsize=(11, 3.3))
for c, col in ((A, "tab:gray"), (C, "tab:blue"), (D, "tab:purple")):
    res = thru[c]
    t = np.arange(res.tips.shape[1]) * lab.dt
    ax[0].plot(t, res.clearance[0] * 1e3, color=col, label=c[:3])
    ax[1].plot(t, np.linalg.norm(res.tips[0] - res.targets, axis=1) * 1e3, color=col, label=c[:3])
    print(
        f"{c}: min clearance {res.metrics['min_clearance']:.1f} mm, collision steps {int(res.metrics['collisions'])}, "
        f"RMSE {np.mean([res.metrics['rmse_' + a] for a in 'xyz']):.2f} mm"
    )
ax[0].axhline(0, color="k", lw=0.8)
ax[0].set_ylabel("least body clearance (mm)")
ax[1].set_ylabel("tip error (mm)")
for a in ax:
    a.set_xlabel("time (s)")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
fig.suptitle("Circle through an 8 mm sphere on the reference, lab regime, one run", fontsize=10)
fig.tight_layout()
fig.savefig(FIG / "fig_obstacle_through.png", dpi=110)
plt.show()


# %% [markdown]
# ## 10. Targets


# %%
def cells(evs, c):
    return [(n, ev.cell(c, ev.trajectories[0])) for n, ev in evs.items()]


targets = study.Targets()
target = targets.check  # (name, measured, ok)
worst = min(cl.min_clearance for _, cl in cells(ev_lab, C))
target(
    "clearance policy, lab regime: 0 collision steps in every scenario and run",
    f"{sum(cl.collisions for _, cl in cells(ev_lab, C))} steps",
    all(cl.collisions == 0 for _, cl in cells(ev_lab, C)),
)
target("... min clearance >= 5 mm", f"{worst:.1f} mm", worst >= 5.0)
ratios = {
    n: ev_lab[n].cell(C, ev_lab[n].trajectories[0]).mean_rmse / ev_lab[n].cell(A, ev_lab[n].trajectories[0]).mean_rmse
    for n in ev_lab
}
target(
    "... RMSE <= 1.5x the obstacle-free policy on the same trajectory",
    ", ".join(f"{r:.2f}" for r in ratios.values()),
    max(ratios.values()) <= 1.5,
)
worst_m = min(cl.min_clearance for _, cl in cells(ev_moved, C))
target(
    "unseen positions: 0 collision steps, min clearance >= 5 mm",
    f"{sum(cl.collisions for _, cl in cells(ev_moved, C))} steps, {worst_m:.1f} mm",
    all(cl.collisions == 0 for _, cl in cells(ev_moved, C)) and worst_m >= 5.0,
)
ratios_m = {
    n: ev.cell(C, ev.trajectories[0]).mean_rmse / ev.cell(A, ev.trajectories[0]).mean_rmse for n, ev in ev_moved.items()
}
target(
    "unseen positions: RMSE <= 1.5x the obstacle-free policy",
    ", ".join(f"{r:.2f}" for r in ratios_m.values()),
    max(ratios_m.values()) <= 1.5,
)
clear_c = np.mean([cl.min_clearance for _, cl in cells(ev_lab, C)])
clear_d = np.mean([cl.min_clearance for _, cl in cells(ev_lab, D)])
rmse_c = np.mean([cl.mean_rmse for _, cl in cells(ev_lab, C)])
rmse_d = np.mean([cl.mean_rmse for _, cl in cells(ev_lab, D)])
target(
    "clearance policy vs null-space Jacobian: clearance at least matched (mean of the scenarios' least clearance)",
    f"{clear_c:.1f} vs {clear_d:.1f} mm",
    clear_c >= clear_d,
)
target("... and tracking beaten (mean RMSE over the scenarios)", f"{rmse_c:.3f} vs {rmse_d:.3f} mm", rmse_c < rmse_d)
paper_coll = sum(cl.collisions for _, cl in cells(ev_lab, B))
target("the paper's term: the policy trained with it keeps colliding", f"{paper_coll} collision steps", paper_coll > 0)
train_min = shipped["hinge"].checkpoint_metadata["metrics"]["seconds_total"] / 60
target("training at most 45 min on 2 cores (the shipped file's record)", f"{train_min:.1f} min", train_min <= 45)
targets_md = targets.table()
display(Markdown(targets_md))
free_coll = {n: ev.cell(A, ev.trajectories[0]).collisions for n, ev in ev_lab.items()}
print("obstacle-free lab policy, collision steps per scenario:", free_coll)

# which approach wins where, from the numbers above
lines = []
for n, ev in ev_lab.items():
    t = ev.trajectories[0]
    c, d = ev.cell(C, t), ev.cell(D, t)
    win = "the clearance policy" if c.mean_rmse < d.mean_rmse else "the null-space Jacobian"
    lines.append(
        f"* {study.SCENARIO_NAMES[n]}: tracking won by {win} ({c.mean_rmse:.3f} vs {d.mean_rmse:.3f} mm); "
        f"least clearance {c.min_clearance:.1f} vs {d.min_clearance:.1f} mm; collision steps {c.collisions} vs "
        f"{d.collisions}"
    )
pc = [(n, ev.cell(C, ev.trajectories[0]), ev.cell(D, ev.trajectories[0])) for n, ev in ev_paper.items()]
lines.append(
    f"* paper regime: the null-space Jacobian wins every scenario on tracking (mean RMSE "
    f"{np.mean([d.mean_rmse for _, _, d in pc]):.3f} vs {np.mean([c.mean_rmse for _, c, _ in pc]):.3f} mm for the "
    f"lab-trained clearance policy, which expects servos that lag); both keep clear ("
    f"{sum(c.collisions for _, c, _ in pc)} and {sum(d.collisions for _, _, d in pc)} collision steps)"
    if all(d.mean_rmse < c.mean_rmse for _, c, d in pc)
    else "* paper regime: "
    + "; ".join(f"{study.SCENARIO_NAMES[n]} {c.mean_rmse:.3f} vs {d.mean_rmse:.3f} mm" for n, c, d in pc)
)
wins_md = (
    "**Which approach wins where** (lab regime unless said; clearance policy vs null-space Jacobian)\n\n"
    + "\n".join(lines)
)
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
{wins_md}

**Targets**

{targets_md}

Null-space gain k_o = {k_o:g}, tip gain {tip_gain:g} (lab), {paper_gain:g} (paper). Figures: `fig_obstacles.png`,
`fig_obstacle_clearance.png`, `fig_obstacle_camera.png`, `fig_obstacle_through.png`, `fig_obstacle_training.png`. Regenerate with
`python -m tdcr_lib reproduce --only 04`.
"""
write_section("04_obstacle_avoidance", section)
# assertions on what holds for the shipped policies (the targets table reports every target, met or not)
assert paper_coll > 0, "the paper-term policy should keep colliding (its term has no gradient)"
assert sum(cl.collisions for _, cl in cells(ev_lab, C)) < sum(cl.collisions for _, cl in cells(ev_lab, A)), (
    "the clearance policy collides no less than the obstacle-free one"
)
assert sum(v > 0 for v in free_coll.values()) >= 3, "the scenarios must make the obstacle-free policy collide"
print("assertions passed")
