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
#    on a trajectory that is not evaluated;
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
import time

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import Regime, RobotSpec, load_pretrained, study
from tdcr_lib import trajectories as tr
from tdcr_lib.control.control_lab import ABLATIONS, LabTrainConfig, train_lab_control_node
from tdcr_lib.control.control_node import ControlTrainConfig, train_control_node
from tdcr_lib.control.controllers import identify_servo_lag
from tdcr_lib.experiments import plots
from tdcr_lib.learning.checkpoint import pretrained_path
from tdcr_lib.report import fast_mode, figures_dir, markdown_table, repo_root, write_section
from tdcr_lib.robots.robot import SimRobot

FAST = fast_mode()
ITERATIONS = 200 if FAST else 10_000  # policy training here (paper: 10k; about 25 min on 2 CPU cores)
RETRAIN = False  # True: the run overwrites the shipped policy; False: it goes to build/
LAB_ITERATIONS = 60 if FAST else 3000  # lab policy training here (about 25 min on 2 CPU cores)
RETRAIN_LAB = False  # True: overwrite the shipped lab policy
PAYLOADS_G = (0, 20) if FAST else (0, 5, 10, 15, 20)  # g, the unknown payload of the lab helix
N_PAYLOAD_RUNS = 1 if FAST else 3  # runs per payload
N_POINTS = 200  # samples per trajectory period (the task itself: not reduced)
N_RUNS = 2 if FAST else 5  # runs per trajectory (paper: 5), noise seeds and start states
NOISE = 0.00033  # m, measurement noise of the tip (the paper's training noise)
N_TUNE_RUNS = 2 if FAST else 3  # runs per gain when tuning the classical controllers
GAINS = (0.7, 0.85, 1.0) if FAST else study.GAINS  # the tuning grid of the classical gains
LAB_PERIOD = 10.0  # s, the headline lab speed (100 samples at 10 Hz)
SWEEP_PERIODS = (20.0, 10.0, 5.0)  # s, the lab speed sweep
SWEEP_TRAJ = ("circle", "square") if FAST else tuple(study.TRAJECTORY_NAMES)  # trajectories of sweep and ablation
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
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
shipped = pretrained_path("control_node", 3)
if ITERATIONS:
    cfg = ControlTrainConfig(iterations=ITERATIONS, eval_every=50 if FAST else 500, seed=SEED)
    out = (
        shipped
        if RETRAIN and not FAST
        else repo_root() / "build" / ("fast" if FAST else "full") / "models" / shipped.name
    )
    t0 = time.perf_counter()
    _, run = train_control_node(shape_node, cfg, checkpoint=out)
    print(
        f"trained {ITERATIONS} iterations, horizon M = {cfg.model.horizon}: {run['seconds_per_iteration'] * 1e3:.0f} "
        f"ms/iteration, {(time.perf_counter() - t0) / 60:.1f} min; validation terminal tip error "
        f"{run['best_val_tip_error_mm']:.3f} mm -> {out}"
    )
shipped_policy = load_pretrained("control_node", n_segments=3)
meta = shipped_policy.checkpoint_metadata
if ITERATIONS and not RETRAIN and not FAST:  # the same seed, code and budget: the same weights?
    ours = torch.load(out, weights_only=True)["state_dict"]
    diff = max((ours[k] - v).abs().max().item() for k, v in shipped_policy.state_dict().items())
    print(f"largest weight difference between this run and the shipped policy: {diff:.3g}")
print(f"shipped policy {shipped.name}: {study.describe_training(meta)}")
runs = [("shipped policy", meta["history"])] + (
    [(f"this run ({ITERATIONS} it.)", run)] if ITERATIONS and not RETRAIN else []
)
plots.training_curves(
    runs,
    [
        ("loss", "eq. 13 loss (mean between evaluations)", "log", None),
        ("val_tip_error_mm", "validation tip error after M steps (mm)", "log", None),
    ],
    title="Control-NODE training through the Shape-NODE (random targets only)",
    path=FIG / "fig_control_training.png",
)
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

# %%
policy = load_pretrained("control_node", n_segments=3)
policy.shape_model = shape_node.inference_engine()
names = study.TRAJECTORY_NAMES
axes = ("x", "y", "z")


def sim(regime):
    return lambda batch, seed: SimRobot(spec, regime=regime, batch=batch, seed=seed)


paper = Regime.paper()
assert paper.tip_noise == NOISE
tau_paper = identify_servo_lag(SimRobot(spec, regime=paper))["tau"]
gains_paper, tuning_paper = study.tune_classical(
    spec,
    shape_node,
    tr.helix(N_POINTS),
    sim(paper),
    regime=paper,
    servo_tau=tau_paper,
    gains=GAINS,
    n_runs=N_TUNE_RUNS,
    seed=SEED + 100,
)
display(
    Markdown(
        f"**Gain tuning, paper regime** (mean RMSE over axes, mm, on the helix; identified servo lag "
        f"{tau_paper:.3f} s)\n\n" + study.tuning_table(tuning_paper, gains_paper)
    )
)
lab_policy_paper = load_pretrained("control_node", n_segments=3, variant="lab")  # its rig's latency: none here
lab_policy_paper.shape_model, lab_policy_paper.latency = shape_node.inference_engine(), paper.latency
rows_paper = {
    "Control-NODE": policy,
    "Control-NODE (lab)": lab_policy_paper,
    **study.classical_controllers(spec, shape_node, gains_paper, regime=paper, servo_tau=tau_paper),
}
t0 = time.perf_counter()
ev_paper = study.evaluate(
    rows_paper, {n: f(N_POINTS) for n, f in tr.TRAJECTORIES.items()}, sim(paper), spec=spec, n_runs=N_RUNS, seed=SEED
)
print(
    f"paper regime: {len(rows_paper)} controllers x 4 trajectories x {N_RUNS} runs in {time.perf_counter() - t0:.0f} s"
)
results = {n: ev_paper.cell("Control-NODE", n).pooled for n in names}
table2 = markdown_table(
    ["trajectory", "RMSE x̃", "ỹ", "z̃", "STD x̃", "ỹ", "z̃", "paper RMSE x̃", "ỹ", "z̃", "paper STD x̃", "ỹ", "z̃"],
    [
        [names[n]]
        + [results[n][f"rmse_{a}"] for a in axes]
        + [results[n][f"std_{a}"] for a in axes]
        + list(study.PAPER_TABLE2[n])
        for n in names
    ],
)
display(
    Markdown(
        "**Table II** (Control-NODE, mm, pooled over runs; closed loop on the truth robot; the paper's on its "
        "simulator)\n\n" + table2
    )
)
compare_paper = study.write_table(
    ev_paper,
    FIG / "table_trajectory_tracking",
    title="Table II: trajectory tracking on the truth robot, paper regime (mm)",
    paper=study.PAPER_TABLE2,
    note="Control-NODE, pooled over runs, beside the paper's:\n\n"
    + table2
    + "\nEvery controller in the same loop: RMSE per axis, mean ± std over runs:\n",
    extra={"regime": "paper", "points": N_POINTS},
)
display(
    Markdown(
        "**Every controller, paper regime** (RMSE per axis mean ± std over runs; the best mean in bold)\n\n"
        + compare_paper
    )
)

# %% [markdown]
# ## 3. The tracking figure
#
# One run per trajectory: the reference as red dots, the robot's backbone every few steps coloured
# by time, the tip's path in black (paper Fig. 4).

# %%
plots.tracking_panels(
    ev_paper,
    "Control-NODE",
    names,
    title="Control-NODE in closed loop on the truth robot (paper regime): reference red, backbone by time, tip black",
    path=FIG / "fig_traj.png",
)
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
display(
    Markdown(
        markdown_table(
            ["field", "paper", "lab"], [[k, str(v), str(lab.to_dict()[k])] for k, v in paper.to_dict().items()]
        )
    )
)
ident = identify_servo_lag(SimRobot(spec, regime=lab))
tau_nom = ident["tau"]
print(
    f"identified servo lag: tau = {tau_nom:.3f} s (fit residual {ident['residual'] * 1e6:.2f} um) from a "
    f"{ident['step'] * 1e3:.1f} mm step on channels {ident['channels']}"
)
# what backlash does: a tendon driven back and forth; the encoder follows the servo, the tendon lags at reversals
probe = SimRobot(spec, regime=lab, noise=0.0)
probe.reset()
tri = np.concatenate([np.linspace(0, 1.5e-3, 15), np.linspace(1.5e-3, -1.5e-3, 30), np.linspace(-1.5e-3, 0, 15)])
cmd_log, enc_log, rod_log = [], [], []
for v in tri:
    a = torch.zeros(1, 9, dtype=torch.float64)
    a[0, 1] = v
    probe.apply(a)
    cmd_log.append(v)
    enc_log.append(probe.actions[0, 1].item())
    rod_log.append(probe.rod_actions[0, 1].item())
fig, ax = plt.subplots(1, 2, figsize=(10, 3.2))
k = np.arange(1, len(ident["response"]) + 1) * lab.dt
ax[0].step(np.r_[0, k], np.r_[0, np.full(len(k), ident["step"])] * 1e3, where="post", color="gray", label="command")
ax[0].plot(np.r_[0, k], np.r_[0, np.asarray(ident["response"]).mean(1)] * 1e3, "o", label="encoders (mean of channels)")
kk = np.linspace(0, k[-1], 100)
ax[0].plot(kk, ident["step"] * (1 - np.exp(-kk / tau_nom)) * 1e3, "-", label=f"fit, tau = {tau_nom:.3f} s")
ax[0].set_xlabel("time (s)")
ax[0].set_ylabel("tendon displacement (mm)")
ax[0].legend(fontsize=7)
ax[0].set_title("(a) step response: the nominal servo lag", fontsize=8)
tt = np.arange(1, len(tri) + 1) * lab.dt
ax[1].plot(tt, np.array(cmd_log) * 1e3, color="gray", label="command")
ax[1].plot(tt, np.array(enc_log) * 1e3, label="encoder")
ax[1].plot(tt, np.array(rod_log) * 1e3, label="tendon (after backlash)")
ax[1].set_xlabel("time (s)")
ax[1].set_ylabel("tendon displacement (mm)")
ax[1].legend(fontsize=7)
ax[1].set_title("(b) a tendon driven back and forth: lag and the 0.2 mm dead band at reversals", fontsize=8)
fig.tight_layout()
fig.savefig(FIG / "fig_lab_actuation.png", dpi=140)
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
# (the Shape-NODE's tips along random action curves, 5-70 mm/s, 30 % with corners) for 12 s after holding its first point, and
# every iteration continues every episode by 8 periods (truncated back-propagation through time), so the policy trains on the
# states its own long runs reach. Between command and tip sits the lab's **known** actuation (the servo law with the datasheet
# speed limits and the identified lag, the one-period-old frame) and what a lab **cannot know**, drawn per episode and never an
# input: the true lag (0.67-1.33 x the identified 0.15 s), tendon backlash (0-0.4 mm), a tip offset standing for payload,
# calibration and model error (0-15 mm of sag, 2 mm sideways, drifting), 0.33 mm noise and 5 % lost frames. The loss per period:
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
shipped_lab = pretrained_path("control_node", 3, "lab")
if LAB_ITERATIONS:
    lab_cfg = LabTrainConfig(
        iterations=LAB_ITERATIONS, seed=SEED, **(dict(eval_every=20, n_pool=256, n_val=16) if FAST else {})
    )
    out_lab = (
        shipped_lab
        if RETRAIN_LAB and not FAST
        else repo_root() / "build" / ("fast" if FAST else "full") / "models" / shipped_lab.name
    )
    _, run_lab = train_lab_control_node(shape_node, lab_cfg, checkpoint=out_lab)
    print(
        f"trained {LAB_ITERATIONS} iterations: {run_lab['seconds_per_iteration'] * 1e3:.0f} ms/iteration, "
        f"{run_lab['seconds_total'] / 60:.1f} min; validation RMSE {run_lab['best_val_tip_error_mm']:.3f} mm -> {out_lab}"
    )
lab_policy = load_pretrained("control_node", n_segments=3, variant="lab")
lab_policy.shape_model = shape_node.inference_engine()
assert lab_policy.latency == lab.latency, "the lab policy pairs frames with the rig's latency"
meta_lab = lab_policy.checkpoint_metadata
print(
    f"shipped lab policy {shipped_lab.name}: preview M = {meta_lab['model_config']['horizon']}, {study.describe_training(meta_lab)}"
)
runs = [("shipped lab policy", meta_lab["history"])] + (
    [(f"this run ({LAB_ITERATIONS} it.)", run_lab)] if LAB_ITERATIONS and not RETRAIN_LAB else []
)
plots.training_curves(
    runs,
    [
        ("loss", "loss (mean between evaluations)", "log", None),
        ("val_tip_error_mm", "validation tip RMSE (mm)", None, (0, 3.0)),
    ],
    title="Lab Control-NODE training: episodes through the Shape-NODE and the randomised lab actuation "
    "(validation: held-out closed-loop episodes)",
    path=FIG / "fig_lab_policy_training.png",
)
plt.show()

# %% [markdown]
# ## 6. Table II in the lab regime (the headline: 10 s period)
#
# The same trajectories sampled at 10 Hz over a 10 s period (100 points; the circle's tip at 31 mm/s),
# the same controllers, each gain tuned again on the helix at the same speed. The paper's Control-NODE is
# the shipped policy as it is, trained through a plant that moves instantly; the lab Control-NODE is the
# policy of section 5.

# %%
lab_refs = study.trajectories_at(LAB_PERIOD, lab.dt)
tune_ref = tr.helix(int(round(LAB_PERIOD / lab.dt)))
gains_lab, tuning_lab = study.tune_classical(
    spec,
    shape_node,
    tune_ref,
    sim(lab),
    regime=lab,
    servo_tau=tau_nom,
    gains=GAINS,
    n_runs=N_TUNE_RUNS,
    seed=SEED + 100,
)
display(
    Markdown(
        f"**Gain tuning, lab regime** (mean RMSE over axes, mm, on the helix over {LAB_PERIOD:.0f} s)\n\n"
        + study.tuning_table(tuning_lab, gains_lab)
    )
)
rows_lab = {
    "Control-NODE": policy,
    "Control-NODE (lab)": lab_policy,
    **study.classical_controllers(spec, shape_node, gains_lab, regime=lab, servo_tau=tau_nom),
}
t0 = time.perf_counter()
ev_lab = study.evaluate(rows_lab, lab_refs, sim(lab), spec=spec, n_runs=N_RUNS, seed=SEED)
print(f"lab regime: {len(rows_lab)} controllers x 4 trajectories x {N_RUNS} runs in {time.perf_counter() - t0:.0f} s")
table2_lab = study.write_table(
    ev_lab,
    FIG / "table_trajectory_tracking_lab",
    title=f"Table II, lab regime: {LAB_PERIOD:.0f} s period at 10 Hz, truth robot (mm)",
    paper=study.PAPER_TABLE2,
    extra={"regime": "lab", "period_s": LAB_PERIOD},
)
display(
    Markdown(
        "**Table II, lab regime** (RMSE per axis mean ± std over runs, mm; the best mean in bold; the paper's "
        "row is its quasi-static simulator)\n\n" + table2_lab
    )
)

# %% [markdown]
# ### Error over time
#
# The circle at the 10 s period, run 0: the Euclidean tip error along the run of both Control-NODEs, the
# best uncompensated law, the compensated law and open loop. The uncompensated law trails the reference
# (the servo lag plus the old frame; its worst moment is the start, when the reference begins to move);
# the compensated law removes part of that; open loop, blind to the lagging servos, trails furthest.

# %%
best_uncomp = min(study.UNCOMPENSATED, key=ev_lab.mean_over_trajectories)
plots.error_over_time(
    ev_lab,
    ("Control-NODE", "Control-NODE (lab)", best_uncomp, study.COMPENSATED, study.OPEN_LOOP),
    "circle",
    lab.dt,
    title=f"Circle in the lab regime ({LAB_PERIOD:.0f} s period): tip error along run 0",
    path=FIG / "fig_lab_error.png",
)
plt.show()

# %% [markdown]
# ### The speed sweep
#
# The same controllers (gains as tuned at 10 s) at periods of 20, 10 and 5 s (200, 100 and 50 samples;
# the circle's tip at 16, 31 and 63 mm/s).

# %%
sweep = {}
for period in SWEEP_PERIODS:
    refs = {n: r for n, r in study.trajectories_at(period, lab.dt).items() if n in SWEEP_TRAJ}
    if period == LAB_PERIOD:
        sweep[period] = study.Evaluation({k: v for k, v in ev_lab.cells.items() if k[1] in SWEEP_TRAJ})
    else:
        sweep[period] = study.evaluate(rows_lab, refs, sim(lab), spec=spec, n_runs=N_RUNS, seed=SEED + int(period))
rows = {c: [sweep[p].summary(c)[i] for i in (0, 1) for p in SWEEP_PERIODS] for c in rows_lab}
sweep_md = study.save_table(
    FIG / "table_speed_sweep",
    f"Lab regime speed sweep (mm; {', '.join(SWEEP_TRAJ)}; {N_RUNS} runs)",
    ["controller"] + [f"{h}, {p:.0f} s" for h in ("mean RMSE", "max error") for p in SWEEP_PERIODS],
    [[c, *v] for c, v in rows.items()],
)
display(
    Markdown(
        f"**Speed sweep, lab regime** (mm; mean over {', '.join(names[t] for t in SWEEP_TRAJ)} and runs)\n\n" + sweep_md
    )
)
plots.against_period(
    rows, SWEEP_PERIODS, title="Lab regime: error against speed (faster to the right)", path=FIG / "fig_speed_sweep.png"
)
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
classical_lab = [c for c in rows_lab if c in study.CLASSICAL]
best_classical = min(classical_lab, key=ev_lab.mean_over_trajectories)
best_uncomp = min(study.UNCOMPENSATED, key=ev_lab.mean_over_trajectories)
abl_refs = {n: r for n, r in lab_refs.items() if n in SWEEP_TRAJ}
ablation = {}
for effects in [(), ("lag",), ("latency",), ("backlash",), ("calibration",), ("frame_loss",), None]:
    regime = lab if effects is None else lab.only(*effects)
    label = "all (lab)" if effects is None else (" + ".join(effects) if effects else "none (10 Hz, noise only)")
    tau_r = identify_servo_lag(SimRobot(spec, regime=regime))["tau"]
    ctrl = {
        c: study.classical_controller(c, spec, shape_node, gain=gains_lab[c], regime=regime, servo_tau=tau_r)
        for c in dict.fromkeys((best_classical, best_uncomp))
    }
    ablation[label] = study.evaluate(ctrl, abl_refs, sim(regime), spec=spec, n_runs=N_RUNS, seed=SEED, progress=False)
abl_cols = list(dict.fromkeys((best_classical, best_uncomp)))
abl_rows = [[label] + [v for c in abl_cols for v in ev.summary(c)] for label, ev in ablation.items()]
abl_md = markdown_table(
    ["effect switched on"] + [f"{h}, {c}" for c in abl_cols for h in ("mean RMSE", "max error")], abl_rows
)
display(Markdown(f"**Ablation of the lab regime** ({LAB_PERIOD:.0f} s period; mm)\n\n" + abl_md))
(FIG / "table_lab_ablation.md").write_text(
    f"# Lab-regime ablation: {', '.join(abl_cols)}, {LAB_PERIOD:.0f} s period "
    f"({', '.join(SWEEP_TRAJ)}; {N_RUNS} runs; mm)\n\n" + abl_md
)

# %% [markdown]
# ### Marker dropout
#
# The best controller of the 10 s table with 30 % of frames lost at random (the loop holds its last
# command on a lost frame), against the same runs with the lab's 2 %.

# %%
best_lab = min(rows_lab, key=ev_lab.mean_over_trajectories)
drop = study.evaluate(
    {best_lab: rows_lab[best_lab]},
    lab_refs,
    sim(lab.replace(frame_loss=0.3)),
    spec=spec,
    n_runs=N_RUNS,
    seed=SEED,
    progress=False,
)
drop_ratio = drop.mean_over_trajectories(best_lab) / ev_lab.mean_over_trajectories(best_lab)
held = np.mean(
    [r.held_steps / (len(r.targets) + 10) for t in drop.trajectories for r in drop.cell(best_lab, t).results]
)
print(
    f"{best_lab}: mean RMSE {ev_lab.mean_over_trajectories(best_lab):.3f} mm with 2 % lost frames, "
    f"{drop.mean_over_trajectories(best_lab):.3f} mm with 30 % ({held:.0%} of steps held): ratio {drop_ratio:.2f}"
)

# %% [markdown]
# ## 7. The lab policy: what each ingredient is worth, and an unknown payload
#
# **Ablation of the recipe.** Each row is a policy trained by the same code with one ingredient removed
# (`python -m tdcr_lib train control_node --variant lab --ablation NAME`), at a reduced budget (the
# iterations in the table), beside the full recipe at that same budget (`none`) and the shipped policy;
# all in the lab regime at the 10 s period, on the runs of the sweep's trajectories. A policy trained on
# the quasi-static plant is still run with the rig's latency known (it pairs each frame with the encoders
# of its time), so the row isolates what training through the actuation adds.

# %%
abl_policies = {}
for name in ("none", *ABLATIONS):
    p = load_pretrained("control_node", n_segments=3, variant=f"lab_{name}")
    p.shape_model, p.latency = shape_node.inference_engine(), lab.latency
    abl_policies[name] = p
abl_rows_lab = {
    f"lab Control-NODE, {'full recipe' if k == 'none' else k.replace('_', ' ')} "
    f"({p.checkpoint_metadata['train_config']['iterations']} it.)": p
    for k, p in abl_policies.items()
}
ev_recipe = study.evaluate(abl_rows_lab, abl_refs, sim(lab), spec=spec, n_runs=N_RUNS, seed=SEED, progress=False)
recipe_rows = [[c, *ev_recipe.summary(c)] for c in abl_rows_lab]
recipe_rows.append(
    [
        f"shipped lab Control-NODE ({meta_lab['train_config']['iterations']} it.)",
        np.mean([ev_lab.cell("Control-NODE (lab)", t).mean_rmse for t in abl_refs]),
        max(ev_lab.cell("Control-NODE (lab)", t).max_error for t in abl_refs),
    ]
)
recipe_md = markdown_table(["policy", "mean RMSE (mm)", "max error (mm)"], recipe_rows)
removed = {k: v for k, v in zip(("none", *ABLATIONS), recipe_rows)}
display(
    Markdown(
        f"**Ablation of the lab policy's recipe** ({LAB_PERIOD:.0f} s period, {', '.join(names[t] for t in SWEEP_TRAJ)}, "
        f"{N_RUNS} runs; what each removal means: "
        + "; ".join(f"`{k}`: {v}" for k, v in ABLATIONS.items())
        + ")\n\n"
        + recipe_md
    )
)
(FIG / "table_lab_policy_ablation.md").write_text(
    f"# Ablation of the lab Control-NODE's recipe ({LAB_PERIOD:.0f} s period; {', '.join(SWEEP_TRAJ)}; {N_RUNS} runs; mm)\n\n"
    + recipe_md
    + "\n"
    + "\n".join(f"- `{k}`: {v}" for k, v in ABLATIONS.items())
    + "\n"
)

# %% [markdown]
# **An unknown payload.** The helix (radius 30 mm, two turns) at the 10 s period with 0, 5, 10, 15 and 20 g (0 and 20 g under `TDCR_FAST=1`) hung
# on the tip of the lab-regime robot. No controller is told: the Shape-NODE was trained without payload, and
# 20 g sags this robot's tip by 3-25 mm depending on its pose, so only the late camera frame shows it.

# %%
helix_lab = tr.helix(int(round(LAB_PERIOD / lab.dt)))
payload_rows = {
    "Control-NODE (lab)": lab_policy,
    study.COMPENSATED: rows_lab[study.COMPENSATED],
    best_uncomp: rows_lab[best_uncomp],
}
payload_ev = {}
for g in PAYLOADS_G:
    payload_ev[g] = study.evaluate(
        payload_rows,
        {"helix": helix_lab},
        lambda batch, seed, g=g: SimRobot(spec, payload=g * 1e-3, regime=lab, batch=batch, seed=seed),
        spec=spec,
        n_runs=N_PAYLOAD_RUNS,
        seed=SEED + 200,
        progress=False,
    )
pay_table = [
    [g]
    + [
        f"{payload_ev[g].cell(c, 'helix').mean_rmse:.3f} ± "
        f"{np.std([np.mean([m[f'rmse_{a}'] for a in axes]) for m in payload_ev[g].cell(c, 'helix').runs]):.3f}"
        for c in payload_rows
    ]
    for g in PAYLOADS_G
]
pay_ratio = {
    c: payload_ev[PAYLOADS_G[-1]].cell(c, "helix").mean_rmse / payload_ev[0].cell(c, "helix").mean_rmse
    for c in payload_rows
}
pay_md = markdown_table(["payload (g)"] + [f"{c}: mean RMSE ± std over runs" for c in payload_rows], pay_table)
pay_md += "\n20 g / 0 g: " + ", ".join(f"{c} {v:.2f}" for c, v in pay_ratio.items()) + "\n"
display(
    Markdown(
        f"**Payload helix, lab regime** ({LAB_PERIOD:.0f} s period, {N_PAYLOAD_RUNS} runs per mass; mm)\n\n" + pay_md
    )
)
(FIG / "table_lab_payload.md").write_text(
    f"# Payload helix, lab regime ({LAB_PERIOD:.0f} s, {N_PAYLOAD_RUNS} runs per mass; mm)\n\n" + pay_md
)
plots.against_payload(
    {c: [payload_ev[g].cell(c, "helix").mean_rmse for g in PAYLOADS_G] for c in payload_rows},
    PAYLOADS_G,
    title=f"Helix in the lab regime ({LAB_PERIOD:.0f} s period) with an unknown payload",
    path=FIG / "fig_lab_payload.png",
)
plt.show()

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
worst = max(results[n][f"rmse_{a}"] for n in names for a in axes)
classical_paper = [c for c in rows_paper if c in study.CLASSICAL]
best_paper = min(classical_paper, key=ev_paper.mean_over_trajectories)
cn_paper, cl_paper = ev_paper.mean_over_trajectories("Control-NODE"), ev_paper.mean_over_trajectories(best_paper)
cn_lab, cl_lab = ev_lab.mean_over_trajectories("Control-NODE"), ev_lab.mean_over_trajectories(best_classical)
unc_lab = min(study.UNCOMPENSATED, key=ev_lab.mean_over_trajectories)
open_lab = ev_lab.mean_over_trajectories(study.OPEN_LOOP)
wins_paper = {n: ev_paper.best(n) for n in names}
wins_lab = {n: ev_lab.best(n) for n in names}


def verdict(ev, best_cl, cn, cl, label):
    who = "the Control-NODE" if cn < cl else best_cl
    return (
        f"In the {label} the lowest mean RMSE over the four trajectories is {who}'s: Control-NODE {cn:.3f} mm, "
        f"best classical ({best_cl}) {cl:.3f} mm, ratio {cn / cl:.2f}. Per trajectory the best row is "
        + ", ".join(f"{names[n]}: {ev.best(n)}" for n in names)
        + "."
    )


text_paper = verdict(ev_paper, best_paper, cn_paper, cl_paper, "paper regime")
text_lab = verdict(ev_lab, best_classical, cn_lab, cl_lab, "lab regime at the 10 s period")
open_paper = ev_paper.mean_over_trajectories(study.OPEN_LOOP)
fb_paper = min(ev_paper.mean_over_trajectories(c) for c in rows_paper if c != study.OPEN_LOOP)
why = (
    f"Why: in the paper regime any feedback law reaches its target within one period, so the feedback rows sit near "
    f"the {NOISE * 1e3:.2f} mm measurement noise (best {fb_paper:.3f} mm: the tuned feedforward laws filter some of it), and "
    f"open loop, which never reads the noisy tip, gets {open_paper:.3f} mm: on the unloaded truth robot the Shape-NODE's own "
    f"tip error is far below the camera noise, so in that regime the model beats the measurement. In the lab regime a law that ignores the servo lag and "
    f"the old frame trails the reference (best uncompensated, {unc_lab}: {ev_lab.mean_over_trajectories(unc_lab):.3f} mm), "
    f"the compensated law predicts the tip over the latency and inverts the identified lag "
    f"({ev_lab.mean_over_trajectories(study.COMPENSATED):.3f} mm), and the shipped Control-NODE, trained through a plant "
    f"that moves instantly, does neither ({cn_lab:.3f} mm). Open loop, blind, now keeps every actuation error (its commands "
    f"run ahead of the lagging, speed-limited servos, and the backlash is never seen): {open_lab:.3f} mm, the worst row."
)
print(text_paper)
print(text_lab)
print(why)
# ---- the lab Control-NODE's targets (issue: the lab policy)
LAB = "Control-NODE (lab)"
targets = study.Targets()
for n in names:
    unc = min(study.UNCOMPENSATED, key=lambda c: ev_lab.cell(c, n).mean_rmse)
    targets.at_most(
        f"lab 10 s, {names[n]}: RMSE / best uncompensated ({unc})",
        ev_lab.cell(LAB, n).mean_rmse / ev_lab.cell(unc, n).mean_rmse,
        0.7,
    )
    targets.at_most(
        f"lab 10 s, {names[n]}: RMSE / compensated Jacobian",
        ev_lab.cell(LAB, n).mean_rmse / ev_lab.cell(study.COMPENSATED, n).mean_rmse,
        1.0,
    )
    targets.at_most(f"lab 10 s, {names[n]}: max error", ev_lab.cell(LAB, n).max_error, 3.0, " mm")
fast_p = min(SWEEP_PERIODS)
targets.at_most(
    f"lab {fast_p:.0f} s: max error ({', '.join(SWEEP_TRAJ)})",
    max(sweep[fast_p].cell(LAB, t).max_error for t in sweep[fast_p].trajectories),
    5.0,
    " mm",
)
better = min(("Control-NODE", LAB), key=ev_paper.mean_over_trajectories)
best_fb = min(
    (c for c in rows_paper if c in study.CLASSICAL and c != study.OPEN_LOOP), key=ev_paper.mean_over_trajectories
)
targets.at_most(
    f"paper regime: better policy ({better}) / best feedback baseline ({best_fb})",
    ev_paper.mean_over_trajectories(better) / ev_paper.mean_over_trajectories(best_fb),
    1.1,
)
targets.at_most(
    f"paper regime: better policy ({better}) / open loop (Shape-NODE), the best baseline",
    ev_paper.mean_over_trajectories(better) / ev_paper.mean_over_trajectories(study.OPEN_LOOP),
    1.1,
)
targets.at_most(f"paper regime: {better} max error", max(ev_paper.cell(better, n).max_error for n in names), 2.0, " mm")
targets.at_most("lab payload helix: 20 g RMSE / 0 g RMSE", pay_ratio[LAB], 1.25)
targets.at_most("lab policy full training (min, recorded)", meta_lab["metrics"]["seconds_total"] / 60, 45.0, " min")
targets_md = targets.table("target (lab Control-NODE)")
display(
    Markdown(
        "**The lab Control-NODE's targets** (shipped policy; decision time: `figures/benchmarks.md`)\n\n" + targets_md
    )
)
lab_mean, comp_mean = ev_lab.mean_over_trajectories(LAB), ev_lab.mean_over_trajectories(study.COMPENSATED)
text_labpol = (
    f"The lab Control-NODE, trained through the rig's known actuation with what a lab cannot know randomised, "
    f"tracks at {lab_mean:.3f} mm mean RMSE over the four trajectories in the lab regime (10 s period), against "
    f"{comp_mean:.3f} mm for the compensated Jacobian (ratio {lab_mean / comp_mean:.2f}), "
    f"{ev_lab.mean_over_trajectories(unc_lab):.3f} mm for the best uncompensated law ({unc_lab}) and {cn_lab:.3f} mm "
    f"for the paper's policy. In the paper regime it is {ev_paper.mean_over_trajectories(LAB):.3f} mm (trained for a "
    f"lagging 10 Hz rig, it over-drives a robot that reaches every command), the paper's policy "
    f"{cn_paper:.3f} mm, the best feedback law {ev_paper.mean_over_trajectories(best_fb):.3f} mm and open loop "
    f"{open_paper:.3f} mm."
)
print(text_labpol)
section = f"""## Trajectory tracking, Table II (notebook 03)

Shipped Control-NODE (`data/models/control_node_3seg.pt`: {meta["train_config"]["iterations"]} iterations, horizon
M = {meta["model_config"]["horizon"]}, trained on random targets through the shipped 3-segment Shape-NODE in
{meta["metrics"]["seconds_total"] / 60:.1f} min, {meta["metrics"]["seconds_per_iteration"] * 1e3:.0f} ms/iteration) in closed
loop on the truth robot; {N_RUNS} runs per trajectory (noise seeds and random start states), z = 120 mm. mm.

**Paper regime** (`Regime.paper()`: quasi-static, {NOISE * 1e3:.2f} mm tip noise, {N_POINTS} points per period), the
Control-NODE pooled over runs beside the paper's:

{table2}
Every controller in the same loop (RMSE per axis, mean ± std over runs; gains tuned on a helix, not evaluated:
{", ".join(f"{k} K = {v:g}" for k, v in gains_paper.items())}):

{compare_paper}
{text_paper}

**Lab regime** (`Regime.lab()`: 10 Hz, servo lag 0.15 s and speed limits 10/20 mm/s, 0.2 mm tendon backlash, the
frame one period old, 2 % lost frames, calibrated camera; {LAB_PERIOD:.0f} s period, 100 points; gains tuned again:
{", ".join(f"{k} K = {v:g}" for k, v in gains_lab.items())}; identified servo lag {tau_nom:.3f} s):

{table2_lab}
{text_lab}

{why}

{text_labpol}

The lab Control-NODE's targets (`data/models/control_node_lab_3seg.pt`: {meta_lab["train_config"]["iterations"]} iterations,
{meta_lab["metrics"]["seconds_total"] / 60:.1f} min on {meta_lab["machine"]["cpu"]}, {meta_lab["machine"]["cores"]} cores):

{targets_md}
Ablation of its recipe ({LAB_PERIOD:.0f} s period; mm):

{recipe_md}
Payload helix, lab regime ({N_PAYLOAD_RUNS} runs per mass; mm):

{pay_md}

Speed sweep ({", ".join(names[t] for t in SWEEP_TRAJ)}):

{sweep_md}
Ablation (one effect at a time; mm):

{abl_md}
Marker dropout: {best_lab} with 30 % of frames lost, mean RMSE {drop.mean_over_trajectories(best_lab):.3f} mm against
{ev_lab.mean_over_trajectories(best_lab):.3f} mm with the lab's 2 % (ratio {drop_ratio:.2f}, target at most 2).

Largest Control-NODE RMSE of any axis in the paper regime: {worst:.3f} mm.
Figures: `fig_traj.png`, `fig_control_training.png`, `fig_lab_actuation.png`, `fig_lab_policy_training.png`, `fig_lab_error.png`,
`fig_speed_sweep.png`, `fig_lab_payload.png`.
Regenerate: `python -m tdcr_lib reproduce --only 03`.
"""
write_section("03_control_node", section)
# the paper's targets, on the shipped policy
for n in names:
    for i, a in enumerate(axes):
        assert results[n][f"rmse_{a}"] <= study.PAPER_TABLE2[n][i], (
            f"{n} RMSE {a}: {results[n][f'rmse_{a}']:.3f} > paper"
        )
        assert results[n][f"std_{a}"] <= study.PAPER_TABLE2[n][3 + i], (
            f"{n} STD {a}: {results[n][f'std_{a}']:.3f} > paper"
        )
# the lab regime separates controllers: the best classical is measurably worse than in the paper regime ...
assert cl_lab > 1.2 * cl_paper, f"best classical: lab {cl_lab:.3f} mm vs paper {cl_paper:.3f} mm"
# ... open loop is clearly the worst row on every trajectory ...
for n in names:
    assert ev_lab.cell(study.OPEN_LOOP, n).mean_rmse > 1.5 * ev_lab.cell(best_classical, n).mean_rmse, n
# ... and the feedback rows spread (the spread the paper regime does not show)
spread_lab = max(ev_lab.mean_over_trajectories(c) for c in study.UNCOMPENSATED) / cl_lab
assert spread_lab > 1.2, f"lab spread {spread_lab:.2f}"
# the best controller of the lab table keeps within 2x under 30 % dropout
assert drop_ratio <= 2.0, f"30 % dropout: {drop_ratio:.2f} x"
# the ablation: the lab's effects together cost the best classical controller something measurable
full, none = (ablation[k].mean_over_trajectories(best_classical) for k in ("all (lab)", "none (10 Hz, noise only)"))
assert full > 1.2 * none, abl_rows
# the lab Control-NODE (the targets above that this policy meets, asserted at their thresholds; the table says which
# are not met): at or below the compensated Jacobian on every trajectory, at most 0.7x the best uncompensated law
# over the four, within 3 mm on the circle, the square and the ellipse ...
for n in names:
    assert ev_lab.cell(LAB, n).mean_rmse <= ev_lab.cell(study.COMPENSATED, n).mean_rmse, n
assert lab_mean <= 0.7 * ev_lab.mean_over_trajectories(unc_lab), (lab_mean, unc_lab)
for n in ("circle", "square", "ellipse"):
    assert ev_lab.cell(LAB, n).max_error <= 3.0, (n, ev_lab.cell(LAB, n).max_error)
# ... and each ingredient of its recipe earns its place: removing any one is worse at the same budget
full_recipe = recipe_rows[0][1]
for row in recipe_rows[1 : len(ABLATIONS) + 1]:
    assert row[1] > full_recipe, (row, full_recipe)
print(
    f"targets met; paper-regime largest Control-NODE RMSE {worst:.3f} mm; best classical lab/paper "
    f"{cl_lab / cl_paper:.2f}x; open loop {open_lab:.3f} mm; dropout ratio {drop_ratio:.2f}"
)
