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
# # 01 — The two rod models: the kinematic prior and the tendon-mechanics truth
#
# Every part of this study rests on two models of the same robot: a multi-segment
# tendon-driven continuum robot (TDCR) with 50 mm segments, tendons 7.5 mm off the backbone
# and spacer disks every 10 mm.
#
# * **The prior** (paper eqs. 1–3) is the kinematic Cosserat rod with constant curvature per
#   segment. It is what the Shape-NODE of notebook 02 starts from.
# * **The truth** stands in for the physical robot: a static Cosserat rod with tendons
#   (Rucker & Webster 2011) under gravity and a tip payload. The paper's simulator
#   integrates only the kinematic model, so a network trained on it has nothing to learn
#   beyond the prior; ours sags, compresses and couples its segments, so the learned part
#   has a real, physical mismatch to learn.
#
# This notebook states both models, checks them against each other, and **calibrates** the
# truth robot so that the prior misses its tip by 3–10 mm on average (unloaded), with a
# payload of up to 20 g. Run it top to bottom; `TDCR_FAST=1` only makes the samples fewer.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import matplotlib.pyplot as plt
import numpy as np
import torch

import tdcr_lib
from tdcr_lib import RobotSpec, prior_shape, tendon_tensions, truth_shape
from tdcr_lib.report import fast_mode, figures_dir, markdown_table, write_section

FAST = fast_mode()
N_CALIBRATION = 200 if FAST else 2000  # random actions per payload for the calibration
N_PER_ROBOT = 100 if FAST else 1000  # random actions per robot for the 1-4 segment table
PAYLOADS_G = [0, 5, 10, 15, 20]
SEED = 0
FIG = figures_dir()
print(f"tdcr_lib {tdcr_lib.__version__}, fast mode: {FAST}, figures -> {FIG}")

# %% [markdown]
# ## 1. The prior: a kinematic Cosserat rod
#
# The backbone is a curve with a material frame, $\mathbf T(s) = \begin{bmatrix}\mathbf R(s) & \mathbf p(s)\\ 0 & 1\end{bmatrix}\in SE(3)$, evolving along the arc length $s$ as
#
# $$\mathbf T'(s) = \mathbf T(s)\,[\xi]_\times,\qquad \xi = (\mathbf u, \mathbf e_3),\qquad \mathbf u = (u_x, u_y, 0),$$
#
# i.e. $\mathbf p' = \mathbf R\mathbf e_3$ (inextensible, unshearable) and $\mathbf R' = \mathbf R\hat{\mathbf u}$. The curvature is constant on each segment and set by the actions. Per segment $j$ the action is $(a_0, a_1, a_2)$: an extension of the rest length and two tendon displacements,
#
# $$\ell = \ell_0 + a_0,\qquad u_x = -\frac{a_2}{\ell d},\qquad u_y = \frac{a_1}{\ell d},$$
#
# with bounds $|a_0|\le 30$ mm, $|a_1|, |a_2| \le 15$ mm (a bending angle $a/d$ of up to 2 rad per segment). Because $\mathbf u$ is constant, the solution is a matrix exponential with a closed form ($\theta = |\mathbf u| s$):
#
# $$\mathbf R(s) = \mathbf I + \frac{\sin\theta}{\theta}\,s\hat{\mathbf u} + \frac{1-\cos\theta}{\theta^2}\,s^2\hat{\mathbf u}^2,\qquad
# \mathbf p(s) = \Big[s\mathbf I + \frac{1-\cos\theta}{\theta^2}s^2\hat{\mathbf u} + \frac{\theta-\sin\theta}{\theta^3}s^3\hat{\mathbf u}^2\Big]\mathbf e_3 .$$
#
# Segments chain: the end frame of segment $j$ is the start frame of segment $j+1$.
#
# `tdcr_lib.prior_shape` computes this two ways: the closed form, and a torchdiffeq
# integration of $\mathbf T' = \mathbf T[\xi]$ done the paper's way — the whole batch is
# integrated to the batch's longest segment and each sample's state is *held* past its own
# length (masking). Our solver grid contains every sample's own sample points, so no length
# is rounded to the 5 mm step (the authors' public code rounds each length down to a multiple
# of it). The two agree to the solver's accuracy:

# %%
spec3 = RobotSpec.paper(3)
rng = np.random.default_rng(SEED)
actions = torch.from_numpy(spec3.sample_actions(64, rng))
closed = prior_shape(actions, spec3)
for step in (5e-3, 1e-3, 2.5e-4):
    ode = prior_shape(actions, spec3, method="ode", step=step)
    gap = (closed.points - ode.points).norm(dim=-1).max().item()
    print(f"masked RK4 ODE, step {step * 1e3:5.2f} mm: max point distance to closed form {gap:.2e} m")

# %% [markdown]
# ## 2. The truth: a Cosserat rod with tendons, gravity and payload
#
# The truth model carries the full static Cosserat state: position $\mathbf p$, orientation
# $\mathbf R$ and the backbone's internal force and moment $\mathbf n^b, \mathbf m^b$ (body
# frame), with linear elastic laws $\mathbf v = \mathbf K_{se}^{-1}\mathbf n^b + \mathbf e_3$,
# $\mathbf u = \mathbf K_{bt}^{-1}\mathbf m^b$, $\mathbf K_{se} = \mathrm{diag}(GA, GA, EA)$,
# $\mathbf K_{bt} = \mathrm{diag}(EI, EI, 2GI)$. So the backbone can compress and shear, and
# the curvature is whatever the loads make it. Each tendon $i$ runs at a constant offset
# $\mathbf r_i$ and tension $\tau_i$; along its path, $\dot{\mathbf p}_i = \mathbf u\times\mathbf r_i + \mathbf v$, and Rucker & Webster's equations give the derivatives
# of $\mathbf v, \mathbf u$ from a $6\times 6$ linear system,
#
# $$\begin{bmatrix}\mathbf K_{se} + \mathbf A & \mathbf G\\ \mathbf B & \mathbf K_{bt} + \mathbf H\end{bmatrix}\begin{bmatrix}\mathbf v'\\ \mathbf u'\end{bmatrix} = \begin{bmatrix}\mathbf d\\ \mathbf c\end{bmatrix},\qquad \mathbf A_i = -\tau_i\frac{\hat{\dot{\mathbf p}}_i^2}{|\dot{\mathbf p}_i|^3},\ \dots$$
#
# with the weight of backbone and disks, $\mathbf f = \rho_\text{lin}\mathbf g$, in $\mathbf d$.
# At every segment-end disk the tendons of that segment terminate ($\mathbf F_i = -\tau_i\mathbf t_i^-$)
# and the ones running on are kinked, pressing on the disk with $\mathbf F_k = \tau_k(\mathbf t_k^+ - \mathbf t_k^-)$ (solved by Newton at the disk; without it the global equilibrium is off by ~1e-3 N). At the tip the backbone carries the terminating tendons plus the payload $m_p\mathbf g$.
# The unknown base wrench $(\mathbf n^b(0), \mathbf m^b(0))$ is found by **shooting**: batched Newton with a
# finite-difference Jacobian and Broyden updates, RK4 with 10 steps per segment, in compiled
# (numba) kernels; a sample that fails is retried with continuation in the loads and
# flagged if it still fails.
#
# **Actions to tensions.** The robot is tension-controlled: segment $j$'s actions ask for the
# prior's curvature $\mathbf u_j$, and its tendons get the tensions that would produce the
# moment $\mathbf M_j = EI(\mathbf u_j - \beta\,\mathbf u_{j+1})$ on a weightless robot (distal
# tendons run through proximal segments and bend them too; $\beta = 1$ cancels that exactly).
# Each antagonistic pair carries $\tau_0 + \max(c, 0)$ and $\tau_0 + \max(-c, 0)$ with
# pretension $\tau_0 = 0.5$ N. So the prior is the truth's exact limit for $\beta = 1$, no
# gravity and an incompressible backbone — and the mismatch a learned model must pick up comes
# from gravity, payload, compression and an imperfect coupling compensation $\beta < 1$.
#
# The physics is checked in `tests/test_truth.py` against known answers (straight rod, a
# single tendon's constant curvature, small-deflection beam theory, the large-deflection
# elastica, a uniformly loaded cantilever, global equilibrium to 1e-9, a symmetric tip
# compliance matrix). Here, the calibrated robot:

# %%
rows = [
    [name, value]
    for name, value in [
        ("segments x rest length", f"{spec3.n_segments} x {spec3.l0 * 1e3:g} mm"),
        ("tendon offset d", f"{spec3.d * 1e3:g} mm"),
        ("backbone", f"nitinol, E = {spec3.youngs_modulus / 1e9:g} GPa, radius {spec3.backbone_radius * 1e3:g} mm"),
        ("line density (backbone + disks)", f"{spec3.line_density * 1e3:.1f} g/m"),
        ("tendon pattern twist per segment", f"{np.degrees(spec3.tendon_twist):g} deg"),
        ("pretension", f"{spec3.pretension:g} N"),
        ("coupling compensation beta", f"{spec3.coupling:g}"),
        ("upright buckling load at rest length", f"{spec3.buckling_load() / 9.81 * 1e3:.0f} g"),
        ("upright buckling load fully extended (240 mm)", f"{spec3.buckling_load(0.24) / 9.81 * 1e3:.0f} g"),
    ]
]
print(markdown_table(["property", "value"], rows))
tau = tendon_tensions(spec3.sample_actions(2000, np.random.default_rng(SEED)), spec3)
print(
    f"tendon tensions over random actions: median {np.median(tau):.1f} N, 99th percentile {np.percentile(tau, 99):.0f} N"
)

# %% [markdown]
# ## 3. Prior and truth side by side, 1–4 segments
#
# Five random actions per robot. Solid: the truth (unloaded, upright, gravity along −z);
# dashed: the prior for the same actions. The gap grows with length and with bending: the
# distal segments' tendons bend the proximal ones a little (β = 0.98), and the longer robots sag.

# %%
fig = plt.figure(figsize=(16, 4.6))
for n in range(1, 5):
    spec = RobotSpec.paper(n)
    a = torch.from_numpy(spec.sample_actions(5, np.random.default_rng(SEED + n)))
    truth, prior = truth_shape(a, spec), prior_shape(a, spec)
    ax = fig.add_subplot(1, 4, n, projection="3d")
    for i in range(5):
        color = plt.cm.tab10(i)
        t, p = truth.points[i].numpy() * 1e3, prior.points[i].numpy() * 1e3
        ax.plot(t[:, 0], t[:, 1], t[:, 2], "-", color=color, lw=2)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "--", color=color, lw=1.2)
    ax.set_title(f"{n} segment{'s' if n > 1 else ''}")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    both = np.concatenate([truth.points.reshape(-1, 3).numpy(), prior.points.reshape(-1, 3).numpy()]) * 1e3
    mid, half = (both.max(0) + both.min(0)) / 2, (both.max(0) - both.min(0)).max() / 2 * 1.05
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))  # equal axes
fig.suptitle("Truth (solid) and kinematic prior (dashed) for the same actions")
fig.tight_layout()
fig.savefig(FIG / "fig_models_1to4.png", dpi=120)
plt.show()

# %% [markdown]
# ## 4. Calibration: how far the prior misses the truth, against payload
#
# The three-segment robot, `N_CALIBRATION` actions drawn uniformly within the bounds, the
# payload (unknown to the prior) hung on the tip. The defaults of `RobotSpec` were chosen so
# that the unloaded mean tip gap lies in 3–10 mm, every action converges from 0 to 20 g, and
# 20 g stays below half the upright buckling load even fully extended.

# %%
rng = np.random.default_rng(SEED)
cal_actions = torch.from_numpy(spec3.sample_actions(N_CALIBRATION, rng))
cal_prior = prior_shape(cal_actions, spec3)
gaps, converged = {}, {}
for grams in PAYLOADS_G:
    sh = truth_shape(cal_actions, spec3, payload=grams * 1e-3)
    converged[grams] = sh.converged.float().mean().item()
    gaps[grams] = ((sh.tip - cal_prior.tip).norm(dim=-1) * 1e3).numpy()  # mm
cal_rows = [
    [f"{g} g", float(gaps[g].mean()), float(np.median(gaps[g])), float(gaps[g].max()), f"{converged[g] * 100:.1f} %"]
    for g in PAYLOADS_G
]
cal_table = markdown_table(["payload", "mean tip gap (mm)", "median (mm)", "max (mm)", "converged"], cal_rows)
print(cal_table)

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
ax = axes[0]
ax.boxplot([gaps[g] for g in PAYLOADS_G], positions=PAYLOADS_G, widths=2.5, showfliers=False)
ax.plot(PAYLOADS_G, [gaps[g].mean() for g in PAYLOADS_G], "o-", color="C3", label="mean")
ax.plot(PAYLOADS_G, [gaps[g].max() for g in PAYLOADS_G], "s--", color="C1", label="max")
ax.axhspan(3, 10, color="C2", alpha=0.12, label="calibration target for 0 g (3-10 mm)")
ax.set_xlabel("tip payload (g)")
ax.set_ylabel("|tip truth - tip prior| (mm)")
ax.set_title(f"Prior vs truth tip gap, 3 segments, {N_CALIBRATION} random actions")
ax.legend()
ax.set_xticks(PAYLOADS_G)
ax.set_xticklabels([str(g) for g in PAYLOADS_G])
ax = axes[1]
i = int(np.argsort(gaps[0])[len(gaps[0]) // 2])  # a median case
for grams in PAYLOADS_G:
    sh = truth_shape(cal_actions[i : i + 1], spec3, payload=grams * 1e-3)
    pts = sh.points[0].numpy() * 1e3
    ax.plot(pts[:, 0], pts[:, 2], "-", color=plt.cm.viridis(grams / 20), lw=2, label=f"truth, {grams} g")
pts = cal_prior.points[i].numpy() * 1e3
ax.plot(pts[:, 0], pts[:, 2], "k--", lw=1.5, label="prior")
ax.set_aspect("equal")
ax.set_xlabel("x (mm)")
ax.set_ylabel("z (mm)")
ax.set_title("One median case under growing payload (x-z view)")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(FIG / "fig_payload_mismatch.png", dpi=120)
plt.show()

# %% [markdown]
# ## 5. All four robots, unloaded
#
# The prior's gap at the tip and over the whole backbone (RMS over all backbone points) for the
# 1–4 segment robots of the shape-prediction study (notebook 02 learns to close it).

# %%
robot_rows = []
for n in range(1, 5):
    spec = RobotSpec.paper(n)
    a = torch.from_numpy(spec.sample_actions(N_PER_ROBOT, np.random.default_rng(SEED + 10 * n)))
    truth, prior = truth_shape(a, spec), prior_shape(a, spec)
    tip = (truth.tip - prior.tip).norm(dim=-1) * 1e3
    pts = ((truth.points - prior.points) ** 2).sum(-1).mean(-1).sqrt() * 1e3
    robot_rows.append(
        [
            f"{n}",
            float(tip.mean()),
            float(tip.max()),
            float(pts.mean()),
            f"{truth.converged.float().mean().item() * 100:.1f} %",
        ]
    )
robot_table = markdown_table(
    ["segments", "mean tip gap (mm)", "max tip gap (mm)", "mean backbone RMS gap (mm)", "converged"], robot_rows
)
print(robot_table)

# %% [markdown]
# ## 6. Results and the calibration checks
#
# The tables go into `figures/results.md`. The paper has no counterpart: its simulator
# integrates the kinematic model itself, so its prior-vs-"truth" gap is zero by construction.
# The assertions below are the calibration targets; CI runs them (on fewer samples).

# %%
section = f"""## Rod models and calibration (notebook 01)

Prior (kinematic Cosserat, constant curvature) against the truth robot (Cosserat rod with tendons,
gravity, payload), three-segment robot, {N_CALIBRATION} actions uniform within bounds, seed {SEED}.
The paper reports no such numbers: its simulator integrates the prior itself (gap 0 by construction).

{cal_table}
All four robots, unloaded, {N_PER_ROBOT} actions each:

{robot_table}
Upright buckling load of the 3-segment robot: {spec3.buckling_load() / 9.81 * 1e3:.0f} g at rest length,
{spec3.buckling_load(0.24) / 9.81 * 1e3:.0f} g fully extended; 20 g is below half of either.
Figures: `fig_models_1to4.png`, `fig_payload_mismatch.png`. Regenerate: `python -m tdcr_lib reproduce --only 01`.
"""
write_section("01_cosserat_models", section)

assert 3.0 <= gaps[0].mean() <= 10.0, f"unloaded mean tip gap {gaps[0].mean():.2f} mm is outside 3-10 mm"
assert all(converged[g] == 1.0 for g in PAYLOADS_G), converged
assert 0.020 * 9.81 < 0.5 * spec3.buckling_load(0.24)
assert all(gaps[a].mean() < gaps[b].mean() for a, b in zip(PAYLOADS_G, PAYLOADS_G[1:])), "gap must grow with payload"
print("calibration checks hold:", {g: round(float(gaps[g].mean()), 2) for g in PAYLOADS_G}, "mm mean tip gap")
