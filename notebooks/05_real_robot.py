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
# # 05 — The real robot: camera, ArUco tip tracking, motors, safety, and the twin
#
# The paper's real-robot experiments (§IV) close the loop through a camera: an ArUco marker on the
# tip, a Logitech webcam at the base, tendon motors. This notebook runs the same experiments with the
# **same code path** a lab uses on its robot,
#
#     motors <- SafetyLayer <- policy <- tip <- ArucoTracker <- camera frame
#
# on one of two back-ends, chosen by `BACKEND`:
#
# * `"twin"` (default): `tdcr_lib.robots.sim.TwinRobot`, a headless PyBullet scene whose body is the truth
#   model (with the unknown payload) and whose measurement is the **rendered** 640x480 camera frame;
#   the vision pipeline runs for real on every step;
# * `"hardware"`: `tdcr_lib.robots.hardware.connect(CONFIG)`, the lab robot named in a JSON config
#   (serial port, camera, calibration files; see the README's "Run it on your robot").
#
# It shows
#
# 1. the camera model and the tracker (pinhole projection, `solvePnP` with `SOLVEPNP_IPPE_SQUARE`, the
#    marker-to-tip offset, the camera-to-base transform), a frame with the detected marker, and the
#    tracker's accuracy across the workspace;
# 2. the safety layer at work (clamps, rate limit, a lost marker held and then stopped);
# 3. the camera **calibrated as a lab calibrates it** (chessboard intrinsics, a rigid fit on jig poses) and
#    the tip error the calibration leaves;
# 4. **Table III** in both regimes: the shipped Control-NODE and every classical controller of notebook 03
#    tracking the trajectories with the camera in the loop, in the paper regime (the paper's quasi-static
#    robot, exact camera) and the lab regime (lagging servos, backlash, an old frame, lost frames, the
#    calibrated camera), where the lab Control-NODE of notebook 03 runs beside them;
# 5. the **payload helix**: 0-20 g on the tip, not told to the controller;
# 6. the loop rate (render, detect, policy, apply).
#
# Regenerate: `python -m tdcr_lib reproduce --only 05`.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import time

import cv2
import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import Regime, RobotSpec, SimRobot, load_pretrained, study
from tdcr_lib import trajectories as tr
from tdcr_lib.control.controllers import identify_servo_lag
from tdcr_lib.control.tracking import track
from tdcr_lib.experiments import plots
from tdcr_lib.report import fast_mode, figures_dir, markdown_table, write_section
from tdcr_lib.robots.hardware import MarkerLostError, SafetyLayer, connect
from tdcr_lib.robots.sim import CHESSBOARD_PATTERN, TwinRobot, TwinScene, calibrate_twin, chessboard_pose

BACKEND = "twin"  # "twin" or "hardware"
CONFIG = "robot.json"  # hardware only: serial port, camera, calibration files
FAST = fast_mode()
N_POINTS = 200  # samples per trajectory period (the task itself: not reduced)
N_RUNS = 1 if FAST else 5  # runs per trajectory (paper: 5): camera-noise seeds and start states
TABLE3_TRAJ = ("circle", "square") if FAST else tuple(study.TRAJECTORY_NAMES)  # Table III's trajectories
LAB_PERIOD = 10.0  # s, the lab regime's trajectory period (100 samples at 10 Hz)
GAINS = (0.85, 1.0) if FAST else study.GAINS  # the tuning grid of the classical gains (as notebook 03)
REGIME_LAB = Regime.lab()  # twin: the lab rig simulated; hardware: what the controllers are told
# about your rig (dt, speed limits, latency): edit to your datasheet
N_TRACKER = 20 if FAST else 200  # random poses for the tracker accuracy
PAYLOADS_G = (0, 20) if FAST else (0, 5, 10, 15, 20)  # paper: 5-20 g, plus none
HELIX_POINTS = 300  # helix samples (two turns)
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
print(f"tdcr_lib {tdcr_lib.__version__}, backend {BACKEND}, fast mode: {FAST}, figures -> {FIG}")


if BACKEND not in ("twin", "hardware"):
    raise ValueError(f"BACKEND must be 'twin' or 'hardware', got {BACKEND!r}")
ROBOT = connect(CONFIG, spec) if BACKEND == "hardware" else None  # one connection for every run, closed at the end


def make_robot(payload=0.0, seed=0, regime=None, calibration=None):
    # Every experiment drives the robot through the safety layer. The twin: a fresh, seeded one per run
    # (close it after); hardware: the one connection (the rig is whatever regime it is in).
    if BACKEND == "twin":
        return SafetyLayer(TwinRobot(spec, payload=payload, seed=seed, regime=regime, calibration=calibration))
    return ROBOT


# %% [markdown]
# ## 1. From pixels to the tip
#
# The camera is a pinhole with intrinsics $K$ (focal lengths $f_x, f_y$, principal point $c_x, c_y$) and
# distortion $d$ (`CameraIntrinsics`, from `calibrate_chessboard` on a real camera). A marker corner
# $\mathbf X_i$ in the marker frame lands at pixel
#
# $$\lambda_i\,(u_i, v_i, 1)^\top = K\,(R_{cm}\mathbf X_i + \mathbf t_{cm}),\qquad
# \mathbf X_i \in \{(\mp\tfrac{s}{2}, \pm\tfrac{s}{2}, 0)\},$$
#
# and `cv2.solvePnP(..., SOLVEPNP_IPPE_SQUARE)` inverts that for the marker pose $(R_{cm}, \mathbf t_{cm})$ from
# the four detected corners. Each marker has a fixed pose $(R_{tm}, \mathbf t_{tm})$ on the tip, so the tip lies at
# $\mathbf o = -R_{tm}^\top \mathbf t_{tm}$ in the marker frame, and the camera's pose in the base frame $(R_{bc}, \mathbf t_{bc})$
# maps it into the robot's frame: $\mathbf p_{tip} = R_{bc}(R_{cm}\mathbf o + \mathbf t_{cm}) + \mathbf t_{bc}$.
#
# One flat marker is not enough for this robot: the policy tilts the tip far enough that the marker is seen
# more than 55 degrees off its normal, where the pose of a 20 mm marker becomes unreliable (2-9 mm errors), and
# then turns it away altogether. The tip therefore carries a closed **cube of six markers** (20 mm markers on a
# 28 mm cube centred on the tip, `cube_markers`): from any direction one face is within 54.7 degrees of the line
# of sight. A lone face is trusted up to 55 degrees; where two or three faces are in view, one `solvePnP` over
# all their corners (8-12 points, not coplanar) gives the pose without the single-marker tilt ambiguity.
#
# Depth comes from the marker's apparent size, so the corners must be right to a small fraction of a
# pixel: 0.2 px on a 50 px marker at 0.25 m is a 1 mm depth error. `ArucoTracker` therefore refines each
# side of the marker as a line through many sub-pixel edge points (the mid-level crossing of the intensity
# profile across the edge) and intersects the lines; OpenCV's `cornerSubPix`, built for chessboard
# saddles, pulls these L-shaped corners about 0.2 px inward.
#
# In the twin the camera (640x480, f = 600 px, a Logitech C920-class webcam) sits on a mast of the base frame
# 0.36 m above the base, looking down the robot's axis (the paper's camera is "at the base"; any pose works, the
# tracker is given the transform). Frames are rendered by PyBullet's CPU renderer, blurred by a 0.7 px Gaussian
# lens and given 2 grey levels of sensor noise; the principal point is where the renderer puts it
# (`TwinScene.render_intrinsics`: a pixel-convention detail worth a millimetre of depth).

# %%
if BACKEND == "twin":
    twin = TwinRobot(spec, seed=SEED)
    bounds = np.asarray(spec.action_bounds)
    show = torch.tensor([[0.0, 0.004, -0.002, 0.0, 0.003, 0.001, 0.0, -0.002, 0.003]], dtype=torch.float64)
    twin.reset(show)
    obs = twin.measure()
    frame = twin.tracker.draw(twin.last_frame, twin.last_detection)
    err = (obs.tip - twin.shape.tip).norm().item() * 1e3
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.imshow(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    ax.axis("off")
    ax.set_title(
        f"twin camera, 640x480: detected marker and its axes; tracked tip {err:.2f} mm from the true tip", fontsize=8
    )
    fig.tight_layout()
    fig.savefig(FIG / "fig_camera_frame.png", dpi=120)
    plt.show()

    # tracker accuracy across the workspace: random poses within 30 % of the action bounds
    rng = np.random.default_rng(SEED)
    errors, missed, tilts = [], 0, []
    for _ in range(N_TRACKER):
        twin.reset(torch.from_numpy(rng.uniform(-0.3, 0.3, (1, 9)) * bounds))
        o = twin.measure()
        tilt = np.degrees(np.arccos(np.clip(twin.shape.tip_rotation[0, 2, 2].item(), -1, 1)))
        if o.tip is None:
            missed += 1
            continue
        errors.append(((o.tip - twin.shape.tip)[0] * 1e3).numpy())
        tilts.append(tilt)
    errors = np.array(errors)
    dist = np.linalg.norm(errors, axis=1)
    tracker_stats = {
        "median": float(np.median(dist)),
        "p90": float(np.percentile(dist, 90)),
        "max": float(dist.max()),
        "rmse": np.sqrt((errors**2).mean(0)),
        "detected": len(dist),
        "poses": N_TRACKER,
    }
    display(
        Markdown(
            markdown_table(
                ["poses", "detected", "median (mm)", "90th pct (mm)", "max (mm)", "RMSE x", "y", "z"],
                [
                    [
                        N_TRACKER,
                        len(dist),
                        tracker_stats["median"],
                        tracker_stats["p90"],
                        tracker_stats["max"],
                        *tracker_stats["rmse"],
                    ]
                ],
            )
        )
    )
    fig, ax = plt.subplots(1, 2, figsize=(9, 3))
    ax[0].hist(dist, bins=30)
    ax[0].set_xlabel("tracked tip error (mm)")
    ax[0].set_ylabel("frames")
    ax[1].scatter(tilts, dist, s=6)
    ax[1].set_xlabel("tip tilt from vertical (deg)")
    ax[1].set_ylabel("error (mm)")
    fig.suptitle("ArucoTracker on rendered frames against the true tip", fontsize=9)
    fig.tight_layout()
    fig.savefig(FIG / "fig_tracker_accuracy.png", dpi=130)
    plt.show()

# %% [markdown]
# ## 2. The safety layer
#
# Every robot here is a `SafetyLayer(robot)`: actions outside the bounds are clamped and reported, no
# action moves more than 20 % of its bound in one step, NaN or wrongly shaped actions are refused (the
# robot stopped first), and while the marker is not seen the layer holds the last actions whatever the
# policy asks; after `lost_timeout` (1 s) it stops the robot and raises `MarkerLostError`. Below: a
# command far out of bounds, then a card in front of the camera.

# %%
if BACKEND == "twin":
    safe = make_robot(seed=SEED)
    safe.reset()
    safe.apply(torch.as_tensor(spec.action_bounds) * 3.0)  # clamped and rate-limited
    safe.measure()
    safe.robot.scene.occlude(True)  # the marker disappears
    try:
        for _ in range(5):
            safe.apply(torch.zeros(1, 9))
            safe.measure()
    except MarkerLostError as exc:
        print("MarkerLostError:", exc)
    safe.robot.scene.occlude(False)
    safe.close()
    display(Markdown(markdown_table(["t (s)", "event", "detail"], [[e.time, e.kind, e.detail] for e in safe.events])))

# %% [markdown]
# ## 3. Calibrating the camera as a lab does
#
# So far the tracker was handed the renderer's exact camera. A lab has no such thing: it calibrates.
# In the lab regime the twin does what the README's "Calibration" section asks of a lab
# (`calibrate_twin`): 15 views of a printed chessboard (9 x 6 inner corners, 15 mm squares) held in front
# of the camera give the intrinsics and distortion (`calibrate_chessboard`, OpenCV's `calibrateCamera`);
# the tip pinned at 12 known positions (a jig), tracked in the camera frame with those intrinsics, gives
# the camera-to-base transform (`fit_rigid_transform`, Kabsch). What the calibration leaves is measured
# on 20 further poses, tracked once with the calibrated and once with the exact camera model. The size of
# that error, a rigid map of the tip, is what `SimRobot` applies in `Regime.lab()` (it has no camera).

# %%
CALIB = None
if BACKEND == "twin":
    t0 = time.perf_counter()
    CALIB = calibrate_twin(TwinScene(spec, seed=SEED), seed=SEED)
    calib_s = time.perf_counter() - t0
    cs = CALIB.summary()
    display(
        Markdown(
            markdown_table(
                ["quantity", "value"],
                [
                    ["chessboard views used", f"{CALIB.views} of {CALIB.views_shown}"],
                    ["reprojection RMS (px)", cs["reprojection_rms_px"]],
                    [
                        "focal length fx / fy (px; rendered: 600)",
                        f"{CALIB.intrinsics.K[0, 0]:.1f} / {CALIB.intrinsics.K[1, 1]:.1f}",
                    ],
                    [
                        "principal point (px; rendered: 320, 239)",
                        f"{CALIB.intrinsics.K[0, 2]:.1f}, {CALIB.intrinsics.K[1, 2]:.1f}",
                    ],
                    ["jig poses tracked", CALIB.jig_poses],
                    ["rigid-fit residual (mm)", cs["rigid_residual_mm"]],
                    ["tip bias with the calibrated camera (mm)", cs["tip_bias_mm"]],
                    [
                        "tip RMSE calibrated / exact camera (mm)",
                        f"{cs['tip_rmse_mm']:.3f} / {cs['tip_rmse_exact_mm']:.3f}",
                    ],
                    [
                        "calibration error: rotation (deg) / offset (mm)",
                        f"{cs['rotation_deg']:.3f} / {cs['offset_mm']:.3f}",
                    ],
                    [
                        "SimRobot's lab calibration error: rotation (deg) / offset (mm)",
                        f"{np.degrees(REGIME_LAB.calib_rotation):.3f} / {REGIME_LAB.calib_offset * 1e3:.3f}",
                    ],
                    ["time (s)", calib_s],
                ],
            )
        )
    )
    # one of the views, with the corners OpenCV found
    scene = TwinScene(spec, seed=SEED)
    scene.hide_robot()
    scene.show_chessboard(chessboard_pose(scene, np.random.default_rng(SEED)))
    view = scene.render()
    found, corners = cv2.findChessboardCorners(cv2.cvtColor(view, cv2.COLOR_BGR2GRAY), CHESSBOARD_PATTERN)
    cv2.drawChessboardCorners(view, CHESSBOARD_PATTERN, corners, found)
    scene.close()
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.imshow(cv2.cvtColor(view, cv2.COLOR_BGR2RGB))
    ax.axis("off")
    ax.set_title(
        f"a calibration view in the twin: the 9x6 inner corners found; reprojection RMS over "
        f"{CALIB.views} views {cs['reprojection_rms_px']:.2f} px",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(FIG / "fig_calibration.png", dpi=110)
    plt.show()
else:
    print("hardware: the tracker uses the lab's calibration files named in", CONFIG)

# %% [markdown]
# ## 4. Table III: trajectory tracking with the camera in the loop, in both regimes
#
# Every controller of notebook 03's tables drives the twin, which measures the tip only from the
# rendered frame through `ArucoTracker` and the safety layer. The classical gains are tuned as in notebook
# 03 (on the simulated robot of each regime, on a helix no table evaluates); the compensated controller's
# servo lag is identified from a step response on the robot itself. Each trajectory runs `N_RUNS` times
# (camera-noise seeds and random start states, shared by every row); the error is the **true** tip against
# the reference (on hardware: the tracked tip).
#
# * **paper regime**: each command reached within the period, the exact camera, 200 points per period;
# * **lab regime**: 10 Hz, lagging and speed-limited servos, backlash, the frame one period old, 2 % lost
#   frames, the **calibrated** camera of section 3; the 10 s period (100 points).

# %%
import logging

logging.getLogger("tdcr_lib.robots.hardware.safety").setLevel(logging.ERROR)  # the events stay in safe.events
policy = load_pretrained("control_node", n_segments=3)
shape_node = load_pretrained("shape_node", n_segments=3)
policy.shape_model = shape_node.inference_engine()
names = study.TRAJECTORY_NAMES
axes = ("x", "y", "z")
regimes = {"paper": Regime.paper(), "lab": REGIME_LAB} if BACKEND == "twin" else {"lab": REGIME_LAB}
ev3, gains3, taus = {}, {}, {}
for key, regime in regimes.items():
    sim = lambda batch, seed, regime=regime: SimRobot(spec, regime=regime, batch=batch, seed=seed)  # noqa: E731
    taus[key] = identify_servo_lag(make_robot(regime=regime, calibration=CALIB))["tau"]  # on the robot itself
    n_tune = N_POINTS if key == "paper" else int(round(LAB_PERIOD / regime.dt))
    gains3[key], _ = study.tune_classical(
        spec,
        shape_node,
        tr.helix(n_tune),
        sim,
        regime=regime,
        servo_tau=taus[key],
        gains=GAINS,
        n_runs=2,
        seed=SEED + 100,
    )
    rows = {"Control-NODE": policy}
    if key == "lab":  # the lab rig's policy (notebook 03, section 5), told the rig's latency
        lab_policy = load_pretrained("control_node", n_segments=3, variant="lab")
        lab_policy.shape_model, lab_policy.latency = shape_node.inference_engine(), regime.latency
        rows["Control-NODE (lab)"] = lab_policy
    rows.update(study.classical_controllers(spec, shape_node, gains3[key], regime=regime, servo_tau=taus[key]))
    refs = (
        {n: tr.TRAJECTORIES[n](N_POINTS) for n in TABLE3_TRAJ}
        if key == "paper"
        else {n: r for n, r in study.trajectories_at(LAB_PERIOD, regime.dt).items() if n in TABLE3_TRAJ}
    )
    t0 = time.perf_counter()
    ev3[key] = study.evaluate(
        rows,
        refs,
        lambda batch, seed, regime=regime: make_robot(seed=seed, regime=regime, calibration=CALIB),
        spec=spec,
        n_runs=N_RUNS,
        seed=SEED + 1,
        batched=False,
        close_robots=BACKEND == "twin",
    )
    print(
        f"{key} regime: {len(rows)} controllers x {len(refs)} trajectories x {N_RUNS} runs with the camera in "
        f"{(time.perf_counter() - t0) / 60:.1f} min; identified servo lag {taus[key]:.3f} s; gains "
        + ", ".join(f"{k} {v:g}" for k, v in gains3[key].items())
    )
first = next(iter(ev3))
results = {n: ev3[first].cell("Control-NODE", n).pooled for n in ev3[first].trajectories}
table3 = markdown_table(
    ["trajectory", "RMSE x̃", "ỹ", "z̃", "STD x̃", "ỹ", "z̃", "paper RMSE x̃", "ỹ", "z̃", "paper STD x̃", "ỹ", "z̃"],
    [
        [names[n]]
        + [results[n][f"rmse_{a}"] for a in axes]
        + [results[n][f"std_{a}"] for a in axes]
        + list(study.PAPER_TABLE3[n])
        for n in results
    ],
)
display(
    Markdown(
        f"**Table III** (Control-NODE, {BACKEND}, {first} regime, camera in the loop, pooled over runs; mm)\n\n"
        + table3
    )
)
tables3 = {}
for key, ev in ev3.items():
    stem = "table_real_robot_tracking" + ("" if key == "paper" else "_lab")
    tables3[key] = study.write_table(
        ev,
        FIG / stem,
        title=f"Table III: tracking with the camera in the loop ({BACKEND}, {key} regime, mm)",
        paper=study.PAPER_TABLE3,
        paper_label="paper (its real robot)",
        note=("Control-NODE, pooled over runs, beside the paper's:\n\n" + table3 if key == first else ""),
        extra={"backend": BACKEND, "regime": key},
    )
    display(
        Markdown(
            f"**Every controller, {key} regime** ({BACKEND}; RMSE per axis mean ± std over runs; best in "
            "bold)\n\n" + tables3[key]
        )
    )
plots.tracking_panels(
    ev3[first],
    "Control-NODE",
    names,
    title=f"Control-NODE with the camera in the loop ({BACKEND}, {first} regime): reference red, backbone by time, "
    "tip black",
    path=FIG / "fig_real_traj.png",
)
plt.show()

# %% [markdown]
# ## 5. The payload helix
#
# The helix (radius 30 mm, rising 30 mm over two turns from z = 100 mm) with 0, 5, 10, 15 and 20 g (0 and 20 g under `TDCR_FAST=1`) hung on
# the tip, in the paper regime. The controller is not told: the Shape-NODE it uses was trained without
# payload, and only the tracked tip shows the sag, which the closed loop corrects. (On hardware, attach each
# weight when asked.)

# %%
helix = tr.helix(HELIX_POINTS)
payload_runs = {}
for g in PAYLOADS_G:
    if BACKEND == "hardware":
        input(f"attach {g} g to the tip and press Enter")
    robot = make_robot(payload=g * 1e-3, seed=SEED + g)
    payload_runs[g] = track(policy, robot, helix)
    if BACKEND == "twin":
        robot.close()
rows = [
    [g, *(payload_runs[g].metrics[f"rmse_{a}"] for a in axes), payload_runs[g].metrics["mean_dist"]] for g in PAYLOADS_G
]
display(Markdown(markdown_table(["payload (g)", "RMSE x̃", "ỹ", "z̃", "mean error (mm)"], rows)))
rmse = {g: float(np.sqrt(np.mean(np.sum((payload_runs[g].tips[0] - helix) ** 2, axis=1)))) * 1e3 for g in PAYLOADS_G}
fig = plt.figure(figsize=(11, 4.2))
ax = fig.add_subplot(1, 2, 1, projection="3d")
ax.scatter(*(helix[::3] * 1e3).T, color="red", s=3, label="reference")
for g, col in zip(PAYLOADS_G, plt.cm.plasma(np.linspace(0, 0.85, len(PAYLOADS_G)))):
    ax.plot(*(payload_runs[g].tips[0] * 1e3).T, color=col, lw=1, label=f"{g} g")
ax.set_xlabel("x (mm)")
ax.set_ylabel("y (mm)")
ax.set_zlabel("z (mm)")
ax.legend(fontsize=7)
ax.tick_params(labelsize=6)
ax2 = fig.add_subplot(1, 2, 2)
ax2.bar([str(g) for g in PAYLOADS_G], [rmse[g] for g in PAYLOADS_G], color="tab:blue")
ax2.set_xlabel("payload on the tip (g)")
ax2.set_ylabel("tip RMSE (mm, Euclidean)")
fig.suptitle(f"Helix with an unknown payload ({BACKEND}, camera in the loop)", fontsize=9)
fig.tight_layout()
fig.savefig(FIG / "fig_real_payload.png", dpi=150)
plt.show()

# %% [markdown]
# ## 6. Loop rate, results and the targets
#
# The loop rate is the whole step (decide, apply, render or grab, detect) over each run's wall time. The
# lab loop must hold its 10 Hz: under 100 ms a step for every controller (the bench measures the same,
# `python -m tdcr_lib bench --only twin`).

# %%
ev_dt = {k: r.dt for k, r in regimes.items()}
steps = {}
for k, ev in ev3.items():
    per = {
        c: float(
            np.median(
                [
                    r.seconds_total / (len(r.targets) + round(5.0 / ev_dt[k]))
                    for t in ev.trajectories
                    for r in ev.cell(c, t).results
                ]
            )
        )
        * 1e3
        for c in ev.controllers
    }
    steps[k] = per
loop_hz = 1e3 / float(np.median(list(steps[first].values())))
slowest = {k: max(v, key=v.get) for k, v in steps.items()}
texts = []
for key, ev in ev3.items():
    classical = [c for c in ev.controllers if c in study.CLASSICAL]
    best_cl = min(classical, key=ev.mean_over_trajectories)
    cn, cl = ev.mean_over_trajectories("Control-NODE"), ev.mean_over_trajectories(best_cl)
    texts.append(
        f"{key.capitalize()} regime ({BACKEND}): Control-NODE {cn:.3f} mm mean RMSE, best classical ({best_cl}) "
        f"{cl:.3f} mm (ratio {cn / cl:.2f}); open loop {ev.mean_over_trajectories(study.OPEN_LOOP):.3f} mm. "
        "Best row per trajectory: " + ", ".join(f"{names[t]}: {ev.best(t)}" for t in ev.trajectories) + "."
    )
if "lab" in ev3 and "Control-NODE (lab)" in ev3["lab"].controllers:
    ev_l = ev3["lab"]
    unc = min((c for c in ev_l.controllers if c in study.UNCOMPENSATED), key=ev_l.mean_over_trajectories)
    lab_tgt = [
        [
            names[t],
            ev_l.cell("Control-NODE (lab)", t).mean_rmse / ev_l.cell(unc, t).mean_rmse,
            ev_l.cell("Control-NODE (lab)", t).mean_rmse / ev_l.cell(study.COMPENSATED, t).mean_rmse,
            ev_l.cell("Control-NODE (lab)", t).max_error,
        ]
        for t in ev_l.trajectories
    ]
    lab_tgt_md = markdown_table(
        [
            "trajectory",
            f"RMSE / best uncompensated ({unc}) (target <= 0.7)",
            "RMSE / compensated (target <= 1.0)",
            "max error, mm (target <= 3)",
        ],
        lab_tgt,
    )
    met = all(r[1] <= 0.7 and r[2] <= 1.0 and r[3] <= 3.0 for r in lab_tgt)
    texts.append(
        f"Lab Control-NODE with the camera in the loop ({BACKEND}, lab regime): mean RMSE "
        f"{ev_l.mean_over_trajectories('Control-NODE (lab)'):.3f} mm; its targets are "
        + ("met" if met else "**not met**")
        + ":\n\n"
        + lab_tgt_md
    )
print("\n".join(texts))
section = (
    f"""## Camera in the loop, Table III (notebook 05, backend `{BACKEND}`)

Every controller, tip from `ArucoTracker` on {"rendered 640x480 frames of the PyBullet twin" if BACKEND == "twin" else "the lab camera"}
every step, through the safety layer; {N_RUNS} runs per trajectory ({", ".join(names[t] for t in TABLE3_TRAJ)}). mm.

"""
    + "\n".join(f"**{k.capitalize()} regime**\n\n{tables3[k]}" for k in tables3)
    + "\n"
    + "\n\n".join(texts)
    + f"""

Payload helix (paper regime, Control-NODE; tip RMSE, Euclidean, mm): {", ".join(f"{g} g: {rmse[g]:.2f}" for g in PAYLOADS_G)}; 20 g / 0 g = {rmse[PAYLOADS_G[-1]] / rmse[0]:.2f}.
Loop (decide, apply, render or grab, detect; median over runs and controllers): {", ".join(f"{k} regime {1e3 / np.median(list(v.values())):.1f} Hz, slowest row {slowest[k]} {v[slowest[k]]:.0f} ms/step" for k, v in steps.items())}.
"""
    + (
        f"""Tracker on {tracker_stats["poses"]} rendered poses (actions within 30 % of the bounds, exact camera): detected {tracker_stats["detected"]},
median error {tracker_stats["median"]:.3f} mm, 90th percentile {tracker_stats["p90"]:.3f} mm.
Calibration of the twin (lab regime): {CALIB.views} chessboard views, reprojection RMS {cs["reprojection_rms_px"]:.3f} px; rigid fit on {CALIB.jig_poses} jig poses,
residual {cs["rigid_residual_mm"]:.3f} mm; tip bias {cs["tip_bias_mm"]:.3f} mm, tip RMSE {cs["tip_rmse_mm"]:.3f} mm against {cs["tip_rmse_exact_mm"]:.3f} mm with the exact camera;
calibration error {cs["rotation_deg"]:.3f} deg / {cs["offset_mm"]:.3f} mm (SimRobot's lab regime: {np.degrees(REGIME_LAB.calib_rotation):.3f} deg / {REGIME_LAB.calib_offset * 1e3:.3f} mm).
"""
        if BACKEND == "twin"
        else ""
    )
    + """Figures: `fig_camera_frame.png`, `fig_tracker_accuracy.png`, `fig_calibration.png`, `fig_real_traj.png`, `fig_real_payload.png`.
Regenerate: `python -m tdcr_lib reproduce --only 05`.
"""
)
write_section("05_real_robot", section)
if BACKEND == "hardware":
    ROBOT.close()  # the one connection: motors stopped, port and camera closed
for n in results:
    for i, a in enumerate(axes):
        assert results[n][f"rmse_{a}"] <= study.PAPER_TABLE3[n][i], (
            f"{n} RMSE {a} above the paper's {study.PAPER_TABLE3[n][i]}"
        )
        assert results[n][f"std_{a}"] <= study.PAPER_TABLE3[n][3 + i], (
            f"{n} STD {a} above the paper's {study.PAPER_TABLE3[n][3 + i]}"
        )
assert rmse[PAYLOADS_G[-1]] <= 1.5 * rmse[0], f"20 g RMSE {rmse[PAYLOADS_G[-1]]:.2f} > 1.5 x the 0 g {rmse[0]:.2f}"
if BACKEND == "twin":
    assert tracker_stats["median"] < 1.0, f"tracker median {tracker_stats['median']:.3f} mm"
    assert CALIB.reprojection_rms < 0.5, f"reprojection RMS {CALIB.reprojection_rms:.3f} px"
    lab_ev, paper_ev = ev3["lab"], ev3["paper"]
    best_lab = min((c for c in lab_ev.controllers if c in study.CLASSICAL), key=lab_ev.mean_over_trajectories)
    best_paper = min((c for c in paper_ev.controllers if c in study.CLASSICAL), key=paper_ev.mean_over_trajectories)
    # the lab regime separates the controllers on the twin too: the best classical worse than in the paper regime,
    # open loop the worst row on every trajectory
    assert lab_ev.mean_over_trajectories(best_lab) > 1.2 * paper_ev.mean_over_trajectories(best_paper)
    for t in lab_ev.trajectories:
        assert lab_ev.cell(study.OPEN_LOOP, t).mean_rmse > 1.5 * lab_ev.cell(best_lab, t).mean_rmse, t
print("targets met")
