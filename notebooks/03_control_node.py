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
# # 03 — The Control-NODE: a shape-aware policy trained MPC-style through the Shape-NODE
#
# With a Shape-NODE that predicts the robot's shape to a fraction of a millimetre (notebook 02),
# the policy can be trained entirely *through the model*: no robot, no trajectories, only random
# targets. This notebook
#
# 1. states the policy, an augmented neural ODE in time, and the paper's MPC-fashion loss (eq. 13);
# 2. trains it on random targets only: the paper's 10k iterations in a full run (to `build/full/models/`,
#    beside the shipped policy `data/models/control_node_3seg.pt`, which the same seed and code made
#    with `python -m tdcr_lib train control_node`; `RETRAIN = True` overwrites the shipped file), 200
#    iterations under `TDCR_FAST=1`; both training curves are plotted;
# 3. runs the **shipped** policy in closed loop on the **truth robot** (`SimRobot`: the
#    tendon-mechanics model, with measurement noise), not on the Shape-NODE, on the paper's four
#    trajectories, none of which it has seen: **Table II** in the *paper regime* (the paper's
#    quasi-static robot) and the tracking figure;
# 4. puts the strongest classical controllers in the same loop: damped-least-squares Jacobian
#    control on the prior and on the Shape-NODE, with and without reference feedforward, a
#    variant that compensates the actuation, and the paper's open-loop baseline, each gain tuned
#    on a trajectory that is not evaluated (in the lab regime also that variant with the backlash
#    inverted and, the strongest of all, the same law reading its frames through the model);
# 5. repeats it all in the **lab regime**, the main benchmark: servos that lag and have a speed limit,
#    tendon backlash, a camera frame one period old, lost frames, a calibrated camera; with a
#    sweep over three speeds, an ablation that switches on one effect at a time, and marker dropout;
# 6. trains a second policy for the lab rig, the **lab Control-NODE** (`variant="lab"`): it sees the coming
#    targets, and it is trained MPC-style through the Shape-NODE *and* the rig's known actuation, with what a
#    lab cannot know randomised; it runs in every lab table beside the classical rows, with an ablation of its
#    recipe and an unknown payload of 0-20 g.
#
# Regenerate: `python -m tdcr_lib reproduce --only 03`.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import matplotlib.pyplot as plt
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import Regime, RobotSpec, load_pretrained, study
from tdcr_lib import trajectories as tr
from tdcr_lib.control.control_lab import ABLATIONS
from tdcr_lib.control.controllers import identify_servo_lag
from tdcr_lib.experiments import control_study as cst
from tdcr_lib.experiments import plots
from tdcr_lib.report import fast_mode, figures_dir, write_section
from tdcr_lib.robots.robot import SimRobot

FAST = fast_mode()
ITERATIONS = 200 if FAST else 10_000  # policy training here (paper: 10k; about 25 min on 2 CPU cores)
RETRAIN = False  # True: the run overwrites the shipped policy; False: it goes to build/
LAB_ITERATIONS = 60 if FAST else 3000  # lab policy training here (about 25 min on 2 CPU cores)
RETRAIN_LAB = False  # True: overwrite the shipped lab policy
RESIDUAL_ITERATIONS = 60 if FAST else 0  # residual policy training here (0: the shipped curve only; 3000: 35-60 min)
PAYLOADS_G = (0, 20) if FAST else (0, 5, 10, 15, 20)  # g, the unknown payload of the lab helix
N_PAYLOAD_RUNS = 1 if FAST else 3  # runs per payload
N_POINTS = 200  # samples per trajectory period (the task itself: not reduced)
N_RUNS = 2 if FAST else 5  # runs per trajectory (paper: 5), noise seeds and start states
NOISE = 0.00033  # m, measurement noise of the tip (the paper's training noise)
N_TUNE_RUNS = 2 if FAST else 3  # runs per gain when tuning the classical controllers
GAINS = (0.7, 1.0) if FAST else study.GAINS  # the classical gains tuning grid (FAST: the picks of (0.7, 0.85, 1))
LAB_PERIOD = 10.0  # s, the headline lab speed (100 samples at 10 Hz)
SWEEP_PERIODS = (20.0, 10.0, 5.0)  # s, the lab speed sweep
SWEEP_TRAJ = ("circle", "s_shape") if FAST else tuple(study.TRAJECTORY_NAMES)  # sweep, ablation; S: > 70 mm/s at 5 s
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
names = study.TRAJECTORY_NAMES
print(f"tdcr_lib {tdcr_lib.__version__}, fast mode: {FAST}, figures -> {FIG}")

# %% [markdown]
# ## 1. The policy and its loss
#
# The policy's state is the action $\mathbf q$ plus augmented dimensions $\mathbf z$; one control step
# is one Euler step of an ODE in time,
#
# $$\mathbf q_{k} = \Pi_{\mathcal B}\big(\mathbf q_{k-1} + r\,\mathbf b\odot\tanh(\pi_\theta)_{q}\big),\qquad
# \mathbf z_k = \tanh(\pi_\theta)_z,\qquad
# \pi_\theta = \pi_\theta(\mathbf P_{k-1}, \mathbf x_{k-1}, \mathbf g_k, \mathbf g_k - \mathbf x_{k-1}, \mathbf q_{k-1}, \mathbf z_{k-1}),$$
#
# with $\mathbf P$ the backbone downsampled to 10 points (from the Shape-NODE), $\mathbf x$ the tip, $\mathbf g_k$
# the next target, $\mathbf b$ the action bounds, $r = 0.15$ the largest change per step and $\Pi_{\mathcal B}$ the clip
# to the bounds (the paper's Tanh outputs scaled to the action bounds). The augmented state is one
# Euler step of the leaky ODE $\dot{\mathbf z} = \tanh(\pi_\theta)_z - \mathbf z$, which keeps it in $[-1, 1]$ over a run of
# any length (a plain $\dot{\mathbf z} = \tanh(\pi_\theta)_z$ drifts out of the range the 3-step training rollouts
# visit, and the tracking error then grows along the run). The network is the paper's
# 256@256 MLP. Training rolls the policy out $M$ steps through the frozen Shape-NODE from random reset
# actions toward targets made by perturbing the reached tip, with observation noise
# $\mathcal N(0, 0.33\,\mathrm{mm}^2)$, and minimises eq. 13,
#
# $$\sum_{k=1}^{M}\Big(\alpha\|\hat{\mathbf x}_k - \mathbf g_k\|^2 + \beta\|\hat{\mathbf q}_k - \mathbf q_{k-1}\|^2 + \gamma\|\hat{\mathbf P}_k - \mathbf P_{k-1}\|^2\Big) + \lambda\|\hat{\mathbf x}_M - \mathbf g_M\|^2,\qquad (\alpha,\beta,\gamma,\lambda) = (5000, 100, 200, 1000).$$
#
# Because the output is an action *rate* driven by the tip error the policy sees, in closed loop it
# acts on the **measured** tip: a model error appears as a tip error and is corrected on the next step.

# %%
shape_node = load_pretrained("shape_node", n_segments=3)
S = cst.Setup(spec, shape_node, gains=GAINS, n_runs=N_RUNS, n_tune_runs=N_TUNE_RUNS, seed=SEED, folder=FIG)
policy = cst.rerun_paper_policy(S, ITERATIONS, retrain=RETRAIN, fast=FAST)
plt.show()

# %% [markdown]
# ## 2. Closed loop on the truth robot: Table II (paper regime)
#
# The **shipped** policy (in a full run, the one just trained) drives `SimRobot` in the paper regime
# (`Regime.paper()`: each command is reached within the 0.5 s period, the tip is measured at once with
# 0.33 mm noise): every step it receives the measured tip and its current actions, the Shape-NODE's
# compiled engine estimates the current shape from the actions, and the policy's next action is
# applied to the truth model. Each trajectory is run `N_RUNS` times with different noise seeds and
# random start states (actions uniform within 30 % of the bounds); after 10 settling steps toward
# the first point, every step is scored: per-axis RMSE and STD of the true tip against the reference.
# The trajectories (circle r = 50 mm, square 60 mm sides, the paper's S-shape, an ellipse 50 x 30 mm)
# lie in the plane z = 120 mm.
#
# **The classical rows, in the same loop** (same start states, same noise seeds). Resolved-rate
# control on the tip Jacobian $J = \partial \mathbf x/\partial \mathbf q$ of a model, damped least squares
# $J^+ = J^\top(JJ^\top + \lambda^2 I)^{-1}$ with $\lambda$ = 5 mm, acting on the measured tip $\mathbf x$ and the encoders $\mathbf q$:
#
# * feedback: $\mathbf c = \mathbf q + K J^+(\mathbf g_k - \mathbf x)$;
# * with reference feedforward ("+ ff"): $\mathbf c = \mathbf q + J^+\big((\mathbf g_k - \mathbf g_{k-1}) + K(\mathbf g_{k-1} - \mathbf x)\big)$;
# * compensated: the feedforward law on the tip predicted over the camera's latency from the encoders'
#   motion, $\mathbf x_{now} = \mathbf x + J(\mathbf q - \mathbf q_{then})$, its step limited to the servos' speed and divided
#   by $1 - e^{-\Delta t/\tau}$ to invert a nominal servo lag $\tau$ identified from a step response (section 5);
# * open loop (the paper's section V baseline): $\mathbf c_k = \mathbf c_{k-1} + J^+(\mathbf g_k - f(\mathbf c_{k-1}))$ on the model's own
#   tip $f$, never reading the camera.
#
# The model is the prior or the Shape-NODE; the gain $K$ of each feedback row is tuned on a helix
# (radius 30 mm, two turns), which no table evaluates. In the paper regime the compensated law has
# nothing to compensate (no lag, no latency, no speed limit: it equals "+ ff"), and with $K = 1$ the
# feedforward law equals plain feedback.
#
# The two lab policies of sections 5 and 6 run here too, as they would on a quasi-static robot: the lab
# Control-NODE told the (zero) lag a step response finds, and the residual lab policy on its law, told the
# lag and the band a reversal test finds (none). Their targets in this regime are in section 8.

# %%
policy.shape_model = shape_node.inference_engine()
paper = Regime.paper()
assert paper.tip_noise == NOISE
tau_paper = identify_servo_lag(SimRobot(spec, regime=paper))["tau"]
lab_policy_paper = load_pretrained("control_node", n_segments=3, variant="lab")  # its rig's latency: none here
lab_policy_paper.attach(shape_node.inference_engine(), paper, servo_tau=tau_paper)
# the residual lab policy (section 6), told the lag and the band its reversal test finds here (none); its law's
# Jacobian from the network fitted to the Shape-NODE's (section 6), as in every table of this notebook
jac_net = load_pretrained("jacobian_net", n_segments=3)
res_paper = load_pretrained("control_node", n_segments=3, variant="lab_residual")
study.attach_policy(res_paper, shape_node.inference_engine(), paper, servo_tau=tau_paper, jacobian_net=jac_net)
paper_refs = {n: f(N_POINTS) for n, f in tr.TRAJECTORIES.items()}
policies = {"Control-NODE": policy, cst.LAB: lab_policy_paper, cst.RESIDUAL: res_paper}
ev_paper, gains_paper, tuning_md, rows_paper = cst.run_regime(
    S, policies, paper, paper_refs, tr.helix(N_POINTS), tau_paper
)
display(Markdown(f"**Gain tuning, paper regime** (mean RMSE on the helix, mm; lag {tau_paper:.3f} s)\n\n{tuning_md}"))
title = "Table II: trajectory tracking on the truth robot, paper regime (mm)"
meta_tab = {"regime": "paper", "points": N_POINTS}
table2, compare_paper = cst.regime_table(
    ev_paper, "Control-NODE", study.PAPER_TABLE2, FIG, "table_trajectory_tracking", title, meta_tab
)
display(Markdown("**Table II** (Control-NODE, mm, pooled over runs; the paper's on its simulator)\n\n" + table2))
display(Markdown("**Every controller, paper regime** (RMSE per axis, mean ± std over runs)\n\n" + compare_paper))

# %% [markdown]
# **Where the paper's policy loses its worst millimetres.** The robot is redundant: nine tendons for a
# three-dimensional tip leave a six-dimensional null space, in which a policy that steers only the tip
# is free to drift, and a tendon that reaches its bound (clipped by $\Pi_{\mathcal B}$) no longer helps
# the tip. The table counts, over every run's scored steps, those with any action at its bound, and
# splits the largest error between those steps and the rest.

# %%
SAT_ROWS = ["Control-NODE", cst.LAB, "Jacobian (Shape-NODE) + ff", study.OPEN_LOOP]
saturation_md = study.saturation_table(ev_paper, SAT_ROWS, spec.action_bounds)
display(Markdown("**Steps at a bound, paper regime**\n\n" + saturation_md))

# %% [markdown]
# ## 3. The tracking figure
#
# One run per trajectory: the reference as red dots, the robot's backbone every few steps coloured
# by time, the tip's path in black (paper Fig. 4).

# %%
title = "Control-NODE in closed loop on the truth robot (paper regime): reference red, backbone by time, tip black"
plots.tracking_panels(ev_paper, "Control-NODE", names, path=FIG / "fig_traj.png", title=title)
plt.show()

# %% [markdown]
# ## 4. The lab regime: what a real rig adds
#
# In the paper regime every command is reached before the next measurement, and the measurement is
# instantaneous: any feedback law then passes the 0.33 mm noise straight through, and the table above
# cannot tell controllers apart. A lab's rig is different (`Regime.lab()`, per 0.1 s control period,
# per actuator channel $i$):
#
# * **servos** that lag and have a speed limit: $q_{k+1} = q_k + \mathrm{clip}\big((1 - e^{-\Delta t/\tau})(c_k - q_k),\ \pm v_i\Delta t\big)$,
#   $\tau$ = 0.15 s, $v$ = 10 mm/s per tendon and 20 mm/s per extension, $q$ what the encoders read;
# * **backlash** on each tendon, a play operator of dead band $b$ = 0.2 mm between the encoder and the tendon:
#   after a reversal the motor turns $b$ before the tendon moves;
# * **latency**: the tip the controller receives was measured one period (100 ms) earlier;
# * **lost frames**: 2 % of frames give no tip (the loop then holds its last command);
# * **calibration**: the camera model comes from a chessboard and a rigid fit of jig poses, not from the
#   renderer; on `SimRobot`, which has no camera, that is a fixed rigid error of the reported tip of the
#   size notebook 05 measures on the twin.
#
# A controller may know $\Delta t$, the speed limits and the latency (a datasheet, one measurement); it never reads
# $\tau$, $b$ or the payload. What a lab does to learn its lag is a step response on the encoders, below with
# `identify_servo_lag`, the same code a lab runs on its robot.

# %%
lab = Regime.lab()
display(Markdown(cst.regime_fields(paper, lab)))
ident = identify_servo_lag(SimRobot(spec, regime=lab))
tau_nom = ident["tau"]
print(
    f"identified servo lag: tau = {tau_nom:.3f} s (fit residual {ident['residual'] * 1e6:.2f} um), {ident['channels']}"
)
cst.plot_actuation(spec, lab, ident, path=FIG / "fig_lab_actuation.png")
plt.show()
assert abs(tau_nom - lab.servo_tau) < 0.01, f"identified tau {tau_nom:.3f} s, the servo's is {lab.servo_tau} s"

# %% [markdown]
# ## 5. A policy for the lab rig: the lab Control-NODE
#
# The paper's policy sees one target and is trained through a plant that moves instantly. A learned policy's
# real edge over a one-step Jacobian law is that it can *plan*: see the coming targets, know that its motors
# lag and its camera is late, and act ahead of time. The lab Control-NODE (`ControlNODEConfig(variant="lab")`,
# `tdcr_lib.control.control_lab`) is the same augmented neural ODE in time (the paper's 256@256 MLP, a leaky augmented
# state $\mathbf z$), given what a lab rig has:
#
# $$\mathbf c_k = \Pi_{\mathcal B}\big(\mathbf q_k + r\,\mathbf b\odot\tanh(\pi_\theta)_q\big),\qquad
# \pi_\theta = \pi_\theta\Big(\mathbf P(\mathbf q_k),\ f(\mathbf q_k),\ \mathbf e_k,\ s_k,\ \{\mathbf g_{k+j} - \hat{\mathbf x}_k\}_{j<M},\
# \{J^+_{\text{prior}}(\mathbf q_k)(\mathbf g_{k+j} - \hat{\mathbf x}_k)\}_{j<M},\ \mathbf q_k,\ \mathbf c_{k-1} - \mathbf q_k,\ \mathbf z_k\Big)$$
#
# * $\mathbf P(\mathbf q_k)$, $f(\mathbf q_k)$: the Shape-NODE's backbone and tip at the **fresh encoders** (the camera is late, the encoders are not);
# * $\mathbf e_k = \mathbf x^{\text{meas}} - f(\mathbf q_{k-L})$: the model's bias, the late frame paired with the encoders *of its own time*
#   ($L$ = 1 period, the rig's known latency), held over lost frames; $s_k$ = 1 when this period's frame arrived;
# * $\hat{\mathbf x}_k = f(\mathbf q_k) + \mathbf e_k$, the best estimate of the tip now, and the **preview**: the next $M$ = 5 targets relative to it;
# * the damped-least-squares step of the kinematic prior toward each preview target (5 mm damping): the direction in action
#   space, which the network would otherwise have to learn as an inverse of the whole workspace;
# * the pending command $\mathbf c_{k-1} - \mathbf q_k$ (the servos still move toward it).
#
# **Training** (eq. 13 through the frozen Shape-NODE) runs *episodes*: 128 robots each follow a smooth reachable target curve
# (the Shape-NODE's tips along random action curves at a mean speed drawn log-uniformly in 5-140 mm/s, which covers the 5 s
# sweep's fastest trajectories; 30 % with corners) for 12 s after holding its first point, and every iteration continues every
# episode by 8 periods (truncated back-propagation through time), so the policy trains on the states its own long runs reach.
# Between command and tip sits the lab's **known** actuation (the servo law with the datasheet speed limits and the identified
# lag, the one-period-old frame) and what a lab **cannot know**, drawn per episode and never an input: the true lag (0.67-1.33 x
# the identified 0.15 s), tendon backlash (0-0.4 mm), a **payload** of 0-20 g, a tip offset for calibration and model error
# (2 mm sideways, drifting), 0.33 mm noise and 5 % lost frames. The payload acts through a `PayloadResponse`, a small network
# fitted before training to a *payload calibration* (truth solves with and without 20 g at 8192 poses) and scaled by the
# episode's mass: 20 g moves this robot's tip by 11.7 mm at the median pose and by up to 37 mm, mostly downward (the
# shipped checkpoint's `payload_response` record, over 1024 held-out poses), so the payload's pull changes as the robot
# moves and changes what a command does. 30 % of the curves **pause**: they stop for 3-10 periods at random times and go
# on at full speed, so the start from rest, where the tables' largest errors occur (the tip trails the reference as it
# leaves rest), is trained several times per episode instead of once. (The first shipped recipe stopped at 70 mm/s and
# stood in for the payload with a constant 0-15 mm sag, the second had no pauses; the README's history gives what each
# change bought.) The loss per period:
#
# $$\alpha\,w_k\|\mathbf x_k - \mathbf g_k\|^2 + \beta\|\mathbf c_k - \mathbf c_{k-1}\|^2 + \gamma\|\mathbf P_k - \mathbf P_{k-1}\|^2,\qquad (\alpha, \beta, \gamma) = (5000, 100, 20),$$
#
# with $\mathbf x_k$ the *true* tip after the period and $w_k$ = 0.1 while an episode holds its first point (40-60 periods: the
# approach from a random start, whose error of centimetres would otherwise drown the tracking), 1 from the first period of the
# motion on, as the tables score it; $\gamma$ is a tenth of the paper's because at the lab's tip
# speeds the paper's weight holds the robot back. Validation: 128 held-out episodes in closed loop through the same plant; the
# best weights are kept. Shipped: `data/models/control_node_lab_3seg.pt`, made by
# `python -m tdcr_lib train control_node --variant lab`; here it is trained again (`LAB_ITERATIONS`, to `build/` unless
# `RETRAIN_LAB`).

# %%
lab_policy = cst.rerun_lab_policy(S, LAB_ITERATIONS, retrain=RETRAIN_LAB, fast=FAST)
plt.show()
lab_policy.attach(shape_node.inference_engine(), lab, servo_tau=tau_nom)  # the rig's latency and identified lag
meta_lab = lab_policy.checkpoint_metadata
assert lab_policy.latency == lab.latency, "the lab policy pairs frames with the rig's latency"

# %% [markdown]
# ## 6. Table II in the lab regime (the headline: 10 s period)
#
# The same trajectories sampled at 10 Hz over a 10 s period (100 points; the circle's tip at 31 mm/s),
# the same controllers, each gain tuned again on the helix at the same speed. The paper's Control-NODE is
# the shipped policy as it is, trained through a plant that moves instantly; the lab Control-NODE is the
# policy of section 5.

# %%
lab_refs = study.trajectories_at(LAB_PERIOD, lab.dt)
policies = {"Control-NODE": policy, cst.LAB: lab_policy}
ev_lab, gains_lab, tuning_md, rows_lab = cst.run_regime(
    S, policies, lab, lab_refs, tr.helix(len(lab_refs["circle"])), tau_nom
)
display(Markdown(f"**Gain tuning, lab regime** (mean RMSE on the helix over {LAB_PERIOD:.0f} s, mm)\n\n{tuning_md}"))
title = f"Table II, lab regime: {LAB_PERIOD:.0f} s period at 10 Hz, truth robot (mm)"
meta_tab = {"regime": "lab", "period_s": LAB_PERIOD}
_, table2_lab = cst.regime_table(
    ev_lab, cst.LAB, study.PAPER_TABLE2, FIG, "table_trajectory_tracking_lab", title, meta_tab
)
display(Markdown("**Table II, lab regime** (RMSE per axis, mean ± std over runs, mm)\n\n" + table2_lab))

# %% [markdown]
# ### Error over time
#
# The circle at the 10 s period, run 0: the Euclidean tip error along the run of both Control-NODEs, the
# best uncompensated law, the compensated law and open loop. The uncompensated law trails the reference
# (the servo lag plus the old frame; its worst moment is the start, when the reference begins to move);
# the compensated law removes part of that; open loop, blind to the lagging servos, trails furthest.

# %%
best_uncomp = min(study.UNCOMPENSATED, key=ev_lab.mean_over_trajectories)
shown = ("Control-NODE", cst.LAB, best_uncomp, study.COMPENSATED, study.OPEN_LOOP)
title = f"Circle in the lab regime ({LAB_PERIOD:.0f} s period): tip error along run 0"
plots.error_over_time(ev_lab, shown, "circle", lab.dt, title=title, path=FIG / "fig_lab_error.png")
plt.show()

# %% [markdown]
# ### The speed sweep
#
# The same controllers (gains as tuned at 10 s) at periods of 20, 10 and 5 s (200, 100 and 50 samples;
# the circle's tip at 16, 31 and 63 mm/s).

# %%
sweep, _, sweep_md = cst.speed_sweep(S, rows_lab, lab, ev_lab, LAB_PERIOD, SWEEP_PERIODS, SWEEP_TRAJ)
display(Markdown(f"**Speed sweep, lab regime** (mm; mean over {', '.join(SWEEP_TRAJ)} and runs)\n\n{sweep_md}"))
plt.show()

# %% [markdown]
# ### What each effect costs: the ablation
#
# The best classical controller of the 10 s table and the best uncompensated one, with one lab effect
# switched on at a time (the 10 Hz loop and the 0.33 mm noise always on), then all of them. The servo lag
# is identified again on each variant of the rig (a lab identifies the rig it has: no lag, no lag to
# invert); the gains stay as tuned on the full rig, and a gain tuned on one rig need not suit another:
# on a one-period-old measurement the plain law $x_{k+1} = x_k + K(g - x_{k-1})$ has the characteristic roots of
# $z^2 - z + K$, of modulus $\sqrt K$, so without the servo lag that damps it, it is stable only for $K < 1$.

# %%
best_classical = min((c for c in rows_lab if c in study.CLASSICAL), key=ev_lab.mean_over_trajectories)
abl_refs = {n: r for n, r in lab_refs.items() if n in SWEEP_TRAJ}
abl_cols = list(dict.fromkeys((best_classical, best_uncomp)))
ablation, abl_rows, abl_md = cst.effect_ablation(S, lab, abl_cols, gains_lab, abl_refs, LAB_PERIOD)
display(Markdown(f"**Ablation of the lab regime** ({LAB_PERIOD:.0f} s period; mm)\n\n" + abl_md))

# %% [markdown]
# ### Which controller pays for which effect: one effect off at a time
#
# The table above switches one effect *on* and so cannot hold the lab Control-NODE, which was trained for the whole
# rig (on a rig with no lag it leads a lag that is not there, as in the paper regime). Here each effect is switched
# *off* with every other on (`Regime.without`), the lab policy beside the two classical laws, gains as tuned on the
# full rig and the servo lag identified again on each variant: what each effect costs on top of the others, and who
# pays for it. Two rows take away what the policy was trained to live with: the backlash (a rig with preloaded
# tendons has none), and the backlash together with the camera noise, which leaves the deterministic part of the
# rig: the lag, the speed limits, the latency, the calibration and the lost frames, all of which the compensated
# law models.

# %%
budget_cols = list(dict.fromkeys((study.COMPENSATED, best_uncomp)))
budget, budget_md = cst.effect_budget(S, lab, {cst.LAB: lab_policy}, budget_cols, gains_lab, abl_refs, LAB_PERIOD)
assert lab_policy.latency == lab.latency, "the lab policy is attached to the full rig again"
display(Markdown(f"**One effect off at a time** ({LAB_PERIOD:.0f} s period; mm)\n\n" + budget_md))
budget_md_text = cst.budget_text(budget, cst.LAB, study.COMPENSATED)
display(Markdown(budget_md_text))

# %% [markdown]
# ### The strongest classical baseline: the backlash, identified and inverted
#
# The table above says where the lab policy's lead comes from: without the backlash the compensated law is ahead. A
# lab need not live with its backlash unknown: a **reversal test** measures it with the camera it has. Pull a tendon
# by 2 mm and hold it (the rod then trails the encoder by $b/2$), let it back in 21 steps over 1 mm, wait 8 periods
# after each (the lag and the late frame) and average 6 frames: the tip stays put until the encoder has come back by the
# band $b$, then moves with it. Fitting the tip's travel along its motion as $y = k\max(0, s - b)$ gives $b$ per
# channel (`identify_backlash`, the same code a lab runs on its robot). The compensated law then carries an estimate
# of where the rod is, the play operator run on the encoders,
# $\hat{\mathbf p}_k = \operatorname{clip}(\hat{\mathbf p}_{k-1}, \mathbf q_k - b/2, \mathbf q_k + b/2)$ on the tendons,
# evaluates the model there, reads its step $\mathbf d$ as the rod's motion and commands the encoder past the band on
# the side the rod moves to, $\mathbf q^\ast = \hat{\mathbf p}_k + \mathbf d + \operatorname{sign}(\mathbf d)\,b/2$
# (the lag inverse and the speed limits then act on $\mathbf q^\ast - \mathbf q_k$). Its gain is tuned on the helix
# like every classical row's; it runs in the 10 s table's runs and the sweep's 5 s runs beside the lab policy.

# %%
bl_fast = {n: r for n, r in study.trajectories_at(SWEEP_PERIODS[-1], lab.dt).items() if n in SWEEP_TRAJ}
bl_found, bl_md = cst.backlash_baseline(
    S, lab, {cst.LAB: lab_policy}, lab_refs, bl_fast, tr.helix(len(lab_refs["circle"])), tau_nom
)
cst.plot_reversal(bl_found["ident"], path=FIG / "fig_lab_backlash.png")
plt.show()
display(Markdown(f"**The backlash inverse beside the lab policy** (lab regime; mm)\n\n{bl_md}"))
bl_text = cst.backlash_text(bl_found, cst.LAB)
display(Markdown(bl_text))
band_found = bl_found["ident"]["band"]
assert abs(band_found - lab.backlash) < 2e-5, (
    f"identified band {band_found * 1e3:.3f} mm, the rig's {lab.backlash * 1e3} mm"
)
bl_ten = bl_found["ten"]
assert bl_ten.summary(cst.BACKLASH_INVERSE)[0] < bl_ten.summary(study.COMPENSATED)[0], "the inverse pays for itself"

# %% [markdown]
# ### A residual policy on the backlash inverse
#
# A law this precise is a better place for a learned policy to start than nothing. The **residual lab policy**
# (`ControlNODEConfig(base_law="backlash_inverse")`) sends the backlash inverse's command plus a learned correction,
#
# $$\mathbf c_k = \Pi_{\mathcal B}\big(\mathbf c^{\text{law}}_k + r\,\mathbf b\odot\tanh(\pi_\theta)_q\big),\qquad r = 0.05,$$
#
# with $\pi_\theta$ given everything the lab policy is given, plus the law's step $\mathbf c^{\text{law}}_k - \mathbf q_k$ and the
# band. Its last layer's command rows start at zero, so the untrained policy *is* the law, and the first point of its
# training curve is the law's score. It trains by the lab recipe, with the law run inside every episode of the training
# plant: its rod estimate, its late frames, its lost ones. The gradient flows through the law's arithmetic; the law's
# Jacobian is treated as a feature. Four things change, each with its reason:
# * $\gamma$ = 0: the law sets the motion, and a cost on the shape's change would have the residual brake it;
# * the command-change term is on the residual's change, not on the law's steps;
# * the lag is known within 10 % and the band is told within 10 %, which is what a step response and a reversal test give. The
#   lab policy instead assumes a lag unknown within $\pm$33 % and no band;
# * 30 % of the episodes carry no payload: on the uniform 0-20 g draw the residual learned to under-command (it trailed the
#   path on the unloaded rig), which pays only under a load. This share and the 3000 iterations were chosen on the selection
#   set (README: the residual candidates).
#
# Shipped: `data/models/control_node_lab_residual_3seg.pt`, made by
# `python -m tdcr_lib train control_node --variant lab_residual`. Its 3000 iterations took 58.2 min at one thread beside
# three other trainings on 2 cores; retrained alone at one thread they took 38.6 min (recorded in the file), with
# bit-identical weights (README), so the full run shows the shipped curve, and `TDCR_FAST=1` trains it again at reduced size to `build/`. The row it must beat
# is the law at its best: the law's gain is tuned again on the helix over a grid that reaches down to 0.2, where the
# shared grid stops at 0.5. All rows are run on the 10 s table's runs, on the sweep's 5 s runs, and on the helix with
# 0 and 20 g.
#
# **The law's Jacobian.** Built as the classical rows are, the law would take the Shape-NODE's tip Jacobian by central
# differences: $2 \cdot 3n + 1 = 19$ passes of the Shape-NODE engine a step, most of a decision that then misses the 1 ms
# target (`figures/benchmarks.md`). Here the residual's law takes it from `JacobianNet`, a small network fitted to those
# central differences (`load_pretrained("jacobian_net", n_segments=3)`, made by `python -m tdcr_lib train jacobian_net`;
# its held-out error is printed below), in this table and in the paper-regime one. The law's own row keeps central
# differences, the baseline at its strongest. `python -m tdcr_lib jacobian-check` runs both Jacobians under the law and
# the residual on the selection set (README: the fitted Jacobian).
#
# **The strongest classical row: the law reading its frames through the model.** The law above takes each late, noisy
# frame as it comes. A lab can do better with the model it already has: the frame of moment $k-1$ is the Shape-NODE's
# tip at the law's rod estimate of that moment plus an offset $\mathbf o$ (the model's error and any payload's sag), and the
# law tracks with $\hat{\mathbf x}_{k-1} = \mathbf f(\hat{\mathbf p}_{k-1}) + \mathbf o_k$ in place of the frame, the offset moved
# toward each frame's,
#
# $$\mathbf o_k = \mathbf o_{k-1} + w_k\,\boldsymbol\nu_k,\quad \boldsymbol\nu_k = \mathbf y_{k-1} - \mathbf f(\hat{\mathbf p}_{k-1}) - \mathbf o_{k-1},\qquad
# w_k = \operatorname{clip}\big((\lVert\boldsymbol\nu_k\rVert / (c\,\sigma))^2,\ w,\ 1\big),$$
#
# with $w$ = 0.03, $c$ = 6 and $\sigma$ = 0.33 mm, the camera's noise: an innovation the noise explains moves the offset
# a little, one it cannot (a payload hung on, a model error that grows) is taken at once. Pairing the frame with the rod
# estimate, not the encoders, matters: at a reversal the encoders cross the band while the rod stands still. These
# settings were chosen on the selection set, where this row was ahead of the law in every column
# (`figures/table_offset_filter.md`, `python -m tdcr_lib offset-filter`); its gain is tuned on the helix over the same grid
# as the law's. It runs in the table below as `cst.OFFSET_INVERSE`, and it is the row the policies must beat.

# %%
jm = jac_net.checkpoint_metadata["metrics"]
print(
    f"fitted Jacobian: relative Frobenius error on {jac_net.checkpoint_metadata['train_config']['n_val']} held-out "
    f"actions {jm['val_median'] * 100:.2f} % median, {jm['val_p95'] * 100:.2f} % p95, {jm['val_max'] * 100:.1f} % max"
)
res_policy = cst.rerun_residual_policy(S, RESIDUAL_ITERATIONS, retrain=False, fast=FAST)
plt.show()
res_found, res_md = cst.residual_study(
    S, lab, {cst.LAB: lab_policy}, res_policy, lab_refs, bl_fast, tr.helix(len(lab_refs["circle"])), tau_nom,
    gains=(0.3, 0.5) if FAST else cst.INVERSE_GAINS, n_payload_runs=N_PAYLOAD_RUNS, payload_seed=SEED + 200,
    jacobian_net=jac_net,
)  # fmt: skip
display(Markdown(f"**The residual policy beside its law and the lab policy** (lab regime; mm)\n\n{res_md}"))
res_text = cst.residual_text(res_found, cst.LAB, ev_lab)
display(Markdown(res_text))
assert res_policy.law.backlash == res_found["ident"]["band"], "the residual acts on the identified band"
assert res_policy.law.jacobian_net is jac_net, "the residual's law runs on the fitted Jacobian"
res_ten = res_found["ten"]
assert res_ten.summary(cst.OFFSET_INVERSE)[0] < res_ten.summary(cst.BACKLASH_INVERSE)[0], (
    "reading the frames through the model pays for itself at 10 s"
)

# %% [markdown]
# ### Marker dropout
#
# The best controller of the 10 s table with 30 % of frames lost at random (the loop holds its last
# command on a lost frame), against the same runs with the lab's 2 %.

# %%
best_lab = min(rows_lab, key=ev_lab.mean_over_trajectories)
drop, drop_ratio, drop_md = cst.dropout(S, best_lab, rows_lab[best_lab], lab, lab_refs, ev_lab, loss=0.3)
print(drop_md)

# %% [markdown]
# ## 7. The lab policy: an unknown payload, and what each ingredient is worth
#
# **An unknown payload.** The helix (radius 30 mm, two turns) at the 10 s period with 0, 5, 10, 15 and 20 g (0 and 20 g under
# `TDCR_FAST=1`) hung on the tip of the lab-regime robot. No controller is told: the Shape-NODE was trained without payload, and
# 20 g sags this robot's tip by 3-25 mm depending on its pose, so only the late camera frame shows it. (The lab policy was
# trained with random payloads through its payload model, but is never told the mass.)

# %%
payload_rows = {cst.LAB: lab_policy, study.COMPENSATED: rows_lab[study.COMPENSATED], best_uncomp: rows_lab[best_uncomp]}
pay_evs, pay_ratio, pay_md = cst.payload_helix(S, payload_rows, lab, PAYLOADS_G, LAB_PERIOD, N_PAYLOAD_RUNS, SEED + 200)
display(Markdown(f"**Payload helix, lab regime** ({LAB_PERIOD:.0f} s, {N_PAYLOAD_RUNS} runs per mass; mm)\n\n{pay_md}"))
plt.show()

# %% [markdown]
# **Ablation of the recipe.** Each row is a policy trained by the same code with one ingredient removed
# (`python -m tdcr_lib train control_node --variant lab --ablation NAME`) at the shipped policy's budget,
# beside the shipped policy (the full recipe) in the same runs, each measured where its ingredient acts: at
# the 10 s period and at the sweep's 5 s on the sweep's trajectories, and on the helix above at its
# lightest and heaviest payload. A policy trained on the quasi-static plant is still run with the rig's
# latency known (it pairs each frame with the encoders of its time), so the row isolates what training
# through the actuation adds. The assertions below ask each row to be worse than the shipped policy where
# its ingredient acts (`ABLATION_METRIC`): the preview, the actuator model and the prior steps at 10 s,
# the faster target curves at 5 s, the payload model on the 20 g / 0 g ratio.

# %%
recipe_rows, recipe_md = cst.recipe_ablation(
    S, lab, ABLATIONS, abl_refs, lab_policy, LAB_PERIOD, sweep=sweep, pay_evs=pay_evs,
    n_payload_runs=N_PAYLOAD_RUNS, payload_seed=SEED + 200, servo_tau=tau_nom,
)  # fmt: skip
meaning = "; ".join(f"`{k}`: {v}" for k, v in ABLATIONS.items())
display(Markdown(f"**Ablation of the lab policy's recipe** ({meaning})\n\n{recipe_md}"))

# %% [markdown]
# ## 8. Results and the targets
#
# Checked on the shipped policies: every Control-NODE cell of Table II (paper regime) at or below the
# paper's; the lab regime separates the controllers (the best classical controller measurably worse than
# in the paper regime, open loop clearly worst); 30 % marker dropout costs the best controller less than
# a factor of 2; and the lab Control-NODE's targets, each printed as met or **not met** with its numbers.
# The text below is written from the numbers.

# %%
meta = policy.checkpoint_metadata
worst = max(ev_paper.cell("Control-NODE", n).pooled[f"rmse_{a}"] for n in names for a in "xyz")
best_paper = min((c for c in rows_paper if c in study.CLASSICAL), key=ev_paper.mean_over_trajectories)
texts = {
    "paper": cst.verdict(ev_paper, best_paper, "paper regime", names),
    "lab": cst.verdict(ev_lab, best_classical, "lab regime at the 10 s period", names),
    "why": cst.why_text(ev_paper, ev_lab, NOISE),
    "lab_policy": cst.lab_policy_text(ev_paper, ev_lab),
    "effects": budget_md_text,
    "backlash": bl_text,
    "residual": res_text,
    "dropout": drop_md,
}
print("\n\n".join(texts.values()))
targets_md = cst.lab_targets(ev_lab, ev_paper, sweep, pay_ratio, meta_lab, names).table("target (lab Control-NODE)")
display(Markdown(f"**The lab Control-NODE's targets** (decision time: `figures/benchmarks.md`)\n\n{targets_md}"))

# %%
tables = dict(
    table2=table2,
    compare_paper=compare_paper,
    saturation=saturation_md,
    table2_lab=table2_lab,
    targets=targets_md,
    recipe=recipe_md,
)
tables.update(payload=pay_md, sweep=sweep_md, ablation=abl_md, effects=budget_md, backlash=bl_md, residual=res_md)
gains = {"paper": gains_paper, "lab": gains_lab}
settings = dict(noise=NOISE, n_points=N_POINTS, lab_period=LAB_PERIOD, n_payload_runs=N_PAYLOAD_RUNS)
settings.update(sweep_traj=SWEEP_TRAJ, gains=gains, tau_nom=tau_nom, worst=worst)
section = cst.section(S, meta=meta, meta_lab=meta_lab, tables=tables, texts=texts, **settings)
write_section("03_control_node", section)
found = dict(best_classical=best_classical, best_uncomp=best_uncomp, drop_ratio=drop_ratio, ablation=ablation)
found.update(sweep=sweep, pay_ratio=pay_ratio)
claims = cst.check_claims(ev_paper, ev_lab, recipe_rows=recipe_rows, ablations_of_rows=list(ABLATIONS), **found)
print(f"{len(claims)} claims hold; paper-regime largest Control-NODE RMSE {worst:.3f} mm")
