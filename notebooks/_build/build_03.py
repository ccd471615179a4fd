"""Writes notebooks/03_control_node.ipynb (cells in source form, outputs stripped)."""

from pathlib import Path

import nbformat as nbf

cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s.strip()))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s.strip()))  # noqa: E731

md(r"""
# 03 — The Control-NODE: a shape-aware policy trained MPC-style through the Shape-NODE

With a Shape-NODE that predicts the robot's shape to a fraction of a millimetre (notebook 02),
the policy can be trained entirely *through the model*: no robot, no trajectories, only random
targets. This notebook

1. states the policy, an augmented neural ODE in time, and the paper's MPC-fashion loss (eq. 13);
2. trains it on random targets only: the paper's 10k iterations in a full run (to `build/full/models/`,
   beside the shipped policy `data/models/control_node_3seg.pt`, which the same seed and code made
   with `python -m tdcr_lib train control_node`; `RETRAIN = True` overwrites the shipped file), 200
   iterations under `TDCR_FAST=1`; both training curves are plotted;
3. runs the **shipped** policy in closed loop on the **truth robot** (`SimRobot`: the
   tendon-mechanics model, with measurement noise), not on the Shape-NODE, on the paper's four
   trajectories, none of which it has seen: **Table II** and the tracking figure;
4. compares it with a classical damped-least-squares Jacobian controller on the same loop.

Regenerate: `python -m tdcr_lib reproduce --only 03`.
""")

code(r"""
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import time

import numpy as np
import torch
import matplotlib.pyplot as plt
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import RobotSpec, load_pretrained, prior_shape
from tdcr_lib import trajectories as tr
from tdcr_lib.checkpoint import pretrained_path
from tdcr_lib.control_node import ControlTrainConfig, train_control_node
from tdcr_lib.controllers import JacobianPolicy
from tdcr_lib.report import fast_mode, figures_dir, markdown_table, repo_root, write_section
from tdcr_lib.robot import SimRobot
from tdcr_lib.tracking import track

FAST = fast_mode()
ITERATIONS = 200 if FAST else 10_000        # policy training here (paper: 10k; about 25 min on 2 CPU cores)
RETRAIN = False                             # True: the run overwrites the shipped policy; False: it goes to build/
N_POINTS = 200                              # samples per trajectory period (the task itself: not reduced)
N_RUNS = 2 if FAST else 5                   # runs per trajectory (paper: 5), noise seeds and start states
NOISE = 0.00033                             # m, measurement noise of the tip (the paper's training noise)
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
print(f"tdcr_lib {tdcr_lib.__version__}, fast mode: {FAST}, figures -> {FIG}")
""")

md(r"""
## 1. The policy and its loss

The policy's state is the action $\mathbf q$ plus augmented dimensions $\mathbf z$; one control step
is one Euler step of an ODE in time,

$$\mathbf q_{k} = \Pi_{\mathcal B}\big(\mathbf q_{k-1} + r\,\mathbf b\odot\tanh(\pi_\theta)_{q}\big),\qquad
\mathbf z_k = \tanh(\pi_\theta)_z,\qquad
\pi_\theta = \pi_\theta(\mathbf P_{k-1}, \mathbf x_{k-1}, \mathbf g_k, \mathbf g_k - \mathbf x_{k-1}, \mathbf q_{k-1}, \mathbf z_{k-1}),$$

with $\mathbf P$ the backbone downsampled to 10 points (from the Shape-NODE), $\mathbf x$ the tip, $\mathbf g_k$
the next target, $\mathbf b$ the action bounds, $r = 0.15$ the largest change per step and $\Pi_{\mathcal B}$ the clip
to the bounds (the paper's Tanh outputs scaled to the action bounds). The augmented state is one
Euler step of the leaky ODE $\dot{\mathbf z} = \tanh(\pi_\theta)_z - \mathbf z$, which keeps it in $[-1, 1]$ over a run of
any length (a plain $\dot{\mathbf z} = \tanh(\pi_\theta)_z$ drifts out of the range the 3-step training rollouts
visit, and the tracking error then grows along the run). The network is the paper's
256@256 MLP. Training rolls the policy out $M$ steps through the frozen Shape-NODE from random reset
actions toward targets made by perturbing the reached tip, with observation noise
$\mathcal N(0, 0.33\,\mathrm{mm}^2)$, and minimises eq. 13,

$$\sum_{k=1}^{M}\Big(\alpha\|\hat{\mathbf x}_k - \mathbf g_k\|^2 + \beta\|\hat{\mathbf q}_k - \mathbf q_{k-1}\|^2 + \gamma\|\hat{\mathbf P}_k - \mathbf P_{k-1}\|^2\Big) + \lambda\|\hat{\mathbf x}_M - \mathbf g_M\|^2,\qquad (\alpha,\beta,\gamma,\lambda) = (5000, 100, 200, 1000).$$

Because the output is an action *rate* driven by the tip error the policy sees, in closed loop it
acts on the **measured** tip: a model error appears as a tip error and is corrected on the next step.
""")

code(r"""
shape_node = load_pretrained("shape_node", n_segments=3)
shipped = pretrained_path("control_node", 3)
if ITERATIONS:
    cfg = ControlTrainConfig(iterations=ITERATIONS, eval_every=50 if FAST else 500, seed=SEED)
    out = shipped if RETRAIN and not FAST else repo_root() / "build" / ("fast" if FAST else "full") / "models" / shipped.name
    t0 = time.perf_counter()
    _, run = train_control_node(shape_node, cfg, checkpoint=out)
    print(f"trained {ITERATIONS} iterations, horizon M = {cfg.model.horizon}: {run['seconds_per_iteration'] * 1e3:.0f} "
          f"ms/iteration, {(time.perf_counter() - t0) / 60:.1f} min; validation terminal tip error "
          f"{run['best_val_tip_error_mm']:.3f} mm -> {out}")
shipped_policy = load_pretrained("control_node", n_segments=3)
meta = shipped_policy.checkpoint_metadata
if ITERATIONS and not RETRAIN and not FAST:  # the same seed, code and budget: the same weights?
    ours = torch.load(out, weights_only=True)["state_dict"]
    diff = max((ours[k] - v).abs().max().item() for k, v in shipped_policy.state_dict().items())
    print(f"largest weight difference between this run and the shipped policy: {diff:.3g}")
hist = meta["history"]
print(f"shipped policy {shipped.name}: {meta['train_config']['iterations']} iterations, M = {meta['model_config']['horizon']}, "
      f"{meta['metrics']['seconds_total'] / 60:.1f} min ({meta['metrics']['seconds_per_iteration'] * 1e3:.0f} ms/iteration) "
      f"on {meta['machine']['cpu']} ({meta['machine']['cores']} cores), "
      f"commit {meta['git_commit']}; best validation terminal tip error {meta['metrics']['best_val_tip_error_mm']:.3f} mm")
fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
runs = [("shipped policy", hist)] + ([(f"this run ({ITERATIONS} it.)", run)] if ITERATIONS and not RETRAIN else [])
for (label, h), style in zip(runs, (dict(lw=3.5, alpha=0.45), dict(lw=1.2, ls="--"))):
    ax[0].semilogy(h["iteration"], h["loss"], label=label, **style)
    ax[1].semilogy(h["iteration"], h["val_tip_error_mm"], label=label, **style)
ax[0].set_xlabel("iteration"); ax[0].set_ylabel("eq. 13 loss (mean between evaluations)"); ax[0].legend(fontsize=7)
ax[1].set_xlabel("iteration"); ax[1].set_ylabel("validation tip error after M steps (mm)")
fig.suptitle("Control-NODE training through the Shape-NODE (random targets only)", fontsize=9)
fig.tight_layout(); fig.savefig(FIG / "fig_control_training.png", dpi=150); plt.show()
""")

md(r"""
## 2. Closed loop on the truth robot: Table II

The **shipped** policy (in a full run, the one just trained) drives `SimRobot`: every step it
receives the measured tip (truth + 0.33 mm noise) and its current actions, the Shape-NODE's
compiled engine estimates the current shape from the actions, and the policy's next action is
applied to the truth model. Each trajectory is run `N_RUNS` times with different noise seeds and
random start states (actions uniform within 30 % of the bounds); after 10 settling steps toward
the first point, every step is scored: per-axis RMSE and STD of the true tip against the reference.
The trajectories (circle r = 50 mm, square 60 mm sides, the paper's S-shape, an ellipse 50 x 30 mm)
lie in the plane z = 120 mm. The damped-least-squares Jacobian controller on the prior runs the
same loop as a reference.
""")

code(r"""
policy = load_pretrained("control_node", n_segments=3)
policy.shape_model = shape_node.inference_engine()
PAPER = {"circle": (4.432, 2.621, 1.77, 2.259, 1.840, 1.051), "square": (6.059, 2.332, 1.578, 3.577, 1.412, 0.963),
         "s_shape": (1.092, 2.854, 1.400, 1.150, 1.684, 0.996), "ellipse": (5.176, 2.822, 0.998, 2.584, 1.779, 0.724)}
results, baseline = {}, {}
rng = np.random.default_rng(SEED)
bounds = np.asarray(spec.action_bounds)
for name, fn in tr.TRAJECTORIES.items():
    ref = fn(N_POINTS)
    start = torch.from_numpy(rng.uniform(-0.3, 0.3, (N_RUNS, spec.n_actions)) * bounds)
    seed = int(rng.integers(1 << 30))
    results[name] = track(policy, SimRobot(spec, noise=NOISE, batch=N_RUNS, seed=seed), ref, start_actions=start)
    baseline[name] = track(JacobianPolicy(spec), SimRobot(spec, noise=NOISE, batch=N_RUNS, seed=seed), ref,
                           start_actions=start)
axes = ("x", "y", "z")
names = {"circle": "Circle", "square": "Square", "s_shape": "S-shape", "ellipse": "Ellipse"}
table2 = markdown_table(
    ["trajectory", "RMSE x̃", "ỹ", "z̃", "STD x̃", "ỹ", "z̃", "paper RMSE x̃", "ỹ", "z̃", "paper STD x̃", "ỹ", "z̃"],
    [[names[n]] + [results[n].metrics[f"rmse_{a}"] for a in axes] + [results[n].metrics[f"std_{a}"] for a in axes]
     + list(PAPER[n]) for n in names])
compare = markdown_table(
    ["trajectory", "controller", "RMSE x̃", "ỹ", "z̃", "mean error", "max error", "decision time (ms)"],
    [[names[n], c] + [r.metrics[f"rmse_{a}"] for a in axes] + [r.metrics["mean_dist"], r.metrics["max_dist"],
                                                                r.seconds_per_step * 1e3]
     for n in names for c, r in (("Control-NODE", results[n]), ("Jacobian (prior)", baseline[n]))])
display(Markdown("**Table II** (mm; closed loop on the truth robot; the paper's on its simulator)\n\n" + table2))
display(Markdown("**Against the damped-least-squares Jacobian controller**\n\n" + compare))
keys = ["rmse_x", "rmse_y", "rmse_z", "std_x", "std_y", "std_z", "mean_dist", "max_dist"]
lines = ["trajectory,controller," + ",".join(f"{k}_mm" for k in keys) + ",runs,points,decision_ms"]
for n in names:
    for c, r in (("Control-NODE", results[n]), ("Jacobian (prior)", baseline[n])):
        lines.append(f"{n},{c}," + ",".join(f"{r.metrics[k]:.6f}" for k in keys) + f",{N_RUNS},{N_POINTS},{r.seconds_per_step * 1e3:.4f}")
(FIG / "table_trajectory_tracking.csv").write_text("\n".join(lines) + "\n")
_ = (FIG / "table_trajectory_tracking.md").write_text("# Table II: trajectory tracking on the truth robot (mm)\n\n" + table2
                                                  + "\n## Against the Jacobian controller\n\n" + compare)
""")

md(r"""
## 3. The tracking figure

One run per trajectory: the reference as red dots, the robot's backbone every few steps coloured
by time, the tip's path in black (paper Fig. 4).
""")

code(r"""
fig = plt.figure(figsize=(13, 3.9))
for i, n in enumerate(names):
    ax = fig.add_subplot(1, 4, i + 1, projection="3d")
    r = results[n]
    ref = r.targets * 1e3
    ax.scatter(*ref[::2].T, color="red", s=4, label="reference")
    every = max(1, r.shapes.shape[1] // 12)
    cols = plt.cm.viridis(np.linspace(0, 1, r.shapes.shape[1]))
    for t in range(0, r.shapes.shape[1], every):
        ax.plot(*(r.shapes[0, t] * 1e3).T, color=cols[t], lw=1.0, alpha=0.8)
    ax.plot(*(r.tips[0] * 1e3).T, color="black", lw=0.8, label="tip")
    ax.set_xlim(-70, 70); ax.set_ylim(-70, 70); ax.set_zlim(0, 140); ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (mm)", fontsize=7); ax.set_ylabel("y (mm)", fontsize=7); ax.set_zlabel("z (mm)", fontsize=7)
    ax.tick_params(labelsize=6)
    m = r.metrics
    ax.set_title(f"({'abcd'[i]}) {names[n]}: RMSE {m['rmse_x']:.2f}/{m['rmse_y']:.2f}/{m['rmse_z']:.2f} mm", fontsize=8)
fig.suptitle("Control-NODE in closed loop on the truth robot: reference red, backbone by time, tip black", fontsize=9)
fig.tight_layout(); fig.savefig(FIG / "fig_traj.png", dpi=150); plt.show()
""")

md(r"""
## 4. Results and the targets

Every Table II cell at or below the paper's, checked on the shipped policy. The policy was trained
on random targets only; the four trajectories are new to it.
""")

code(r"""
meta = policy.checkpoint_metadata
worst = max(results[n].metrics[f"rmse_{a}"] for n in names for a in axes)
step_ms = np.mean([results[n].seconds_per_step for n in names]) * 1e3
section = f'''## Trajectory tracking, Table II (notebook 03)

Shipped Control-NODE (`data/models/control_node_3seg.pt`: {meta['train_config']['iterations']} iterations, horizon
M = {meta['model_config']['horizon']}, trained on random targets through the shipped 3-segment Shape-NODE in
{meta['metrics']['seconds_total'] / 60:.1f} min, {meta['metrics']['seconds_per_iteration'] * 1e3:.0f} ms/iteration) in closed
loop on the truth robot with {NOISE * 1e3:.2f} mm tip-measurement noise; {N_RUNS} runs per trajectory (noise seeds and random
start states), {N_POINTS} points per period, z = 120 mm. mm.

{table2}
Against a damped-least-squares Jacobian controller on the prior, same loop:

{compare}
Largest Control-NODE RMSE of any axis: {worst:.3f} mm. One decision (Shape-NODE engine + policy) for the {N_RUNS} runs as one batch: {step_ms:.2f} ms (batch 1: `python -m tdcr_lib bench`).
Figures: `fig_traj.png`, `fig_control_training.png`. Regenerate: `python -m tdcr_lib reproduce --only 03`.
'''
write_section("03_control_node", section)
for n in names:
    for i, a in enumerate(axes):
        assert results[n].metrics[f"rmse_{a}"] <= PAPER[n][i], f"{n} RMSE {a}: {results[n].metrics[f'rmse_{a}']:.3f} > {PAPER[n][i]}"
        assert results[n].metrics[f"std_{a}"] <= PAPER[n][3 + i], f"{n} STD {a}: {results[n].metrics[f'std_{a}']:.3f} > {PAPER[n][3 + i]}"
print("targets met; largest RMSE", round(worst, 3), "mm")
""")

nb = nbf.v4.new_notebook()
nb.cells = cells
nb.metadata = {"kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
               "language_info": {"name": "python"}}
out = Path(__file__).resolve().parents[1] / "03_control_node.ipynb"
nbf.write(nb, out)
print(f"wrote {out}")
