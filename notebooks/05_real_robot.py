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
#    marker-to-tip offset, the camera-to-base transform), a frame with the detected marker, the
#    tracker's accuracy across the workspace, and the tip filter that weights its near-face-on frames down;
# 2. the safety layer at work (clamps, rate limit, a lost marker held and then stopped);
# 3. the camera **calibrated as a lab calibrates it** (chessboard intrinsics, a rigid fit on jig poses) and
#    the tip error the calibration leaves;
# 4. **Table III** in both regimes: the shipped Control-NODE and every classical controller of notebook 03
#    tracking the trajectories with the camera in the loop, in the paper regime (the paper's quasi-static
#    robot, exact camera) and the lab regime (lagging servos, backlash, an old frame, lost frames, the
#    calibrated camera), with the lab Control-NODE of notebook 03 beside them in both (on the paper's
#    robot it leads a servo lag that robot does not have, as in notebook 03's paper table);
# 5. the **payload helix**: 0-20 g on the tip, not told to the controller;
# 6. the loop rate (render, detect, policy, apply).
#
# Regenerate: `python -m tdcr_lib reproduce --only 05`.

# %%
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import logging
import time

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import Regime, RobotSpec, load_pretrained, study
from tdcr_lib import trajectories as tr
from tdcr_lib.experiments import camera_study as cam
from tdcr_lib.experiments import control_study as cst
from tdcr_lib.experiments import plots
from tdcr_lib.report import fast_mode, figures_dir, write_section
from tdcr_lib.robots.hardware import SafetyLayer, connect
from tdcr_lib.robots.sim import TwinRobot, TwinScene, calibrate_twin
from tdcr_lib.robots.tip_filter import TipFilter

BACKEND = "twin"  # "twin" or "hardware"
CONFIG = "robot.json"  # hardware only: serial port, camera, calibration files
FAST = fast_mode()
N_POINTS = 200  # samples per trajectory period (the task itself: not reduced)
N_RUNS = 1 if FAST else 5  # runs per trajectory (paper: 5): camera-noise seeds and start states
TABLE3_TRAJ = ("circle",) if FAST else tuple(study.TRAJECTORY_NAMES)  # Table III's trajectories
LAB_PERIOD = 10.0  # s, the lab regime's trajectory period (100 samples at 10 Hz)
GAINS = (0.85, 1.0) if FAST else study.GAINS  # the tuning grid of the classical gains (as notebook 03)
INVERSE_GAINS = (0.3, 0.5) if FAST else cst.INVERSE_GAINS  # the backlash inverse's grid (as notebook 03)
REGIME_LAB = Regime.lab()  # twin: the lab rig simulated; hardware: what the controllers are told
# about your rig (dt, speed limits, latency): edit to your datasheet
N_TRACKER = 20 if FAST else 200  # random poses for the tracker accuracy
PAYLOADS_G = (0, 20) if FAST else (0, 5, 10, 15, 20)  # paper: 5-20 g, plus none
HELIX_POINTS = 300  # helix samples (two turns)
TIP_FILTER = True  # every robot behind TipFilter: the tracker's near-face-on frames weighted down (section 1)
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
shape_node = load_pretrained("shape_node", n_segments=3)  # the controllers' model, and the tip filter's
print(f"tdcr_lib {tdcr_lib.__version__}, backend {BACKEND}, fast mode: {FAST}, figures -> {FIG}")


if BACKEND not in ("twin", "hardware"):
    raise ValueError(f"BACKEND must be 'twin' or 'hardware', got {BACKEND!r}")
# one connection for every run, closed at the end
ROBOT = (
    connect(CONFIG, spec, tip_filter=shape_node if TIP_FILTER else None, latency=REGIME_LAB.latency)
    if BACKEND == "hardware"
    else None
)


FRAMES = []  # every lab-regime twin frame: the tracked tip against the true one


def make_robot(payload=0.0, seed=0, regime=None, calibration=None):
    # Through the safety layer: a fresh, seeded twin per run (closed after), or the one hardware connection
    if BACKEND == "twin":
        log = FRAMES if regime is REGIME_LAB else None
        twin = TwinRobot(spec, payload, seed=seed, regime=regime, calibration=calibration, frame_log=log)
        return SafetyLayer(TipFilter(twin, shape_node, latency=twin.regime.latency) if TIP_FILTER else twin)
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
# That ambiguity is worst where a lone face is seen nearly **face-on**: the four corners of one square fit
# two poses mirrored about the line of sight, and with a few tenths of a pixel of corner noise the mirrored
# one often fits better (its reprojection error below the noise, down to 0.003 px). The tip sits half a cube
# side behind the face, so that pose moves it 4-8 mm. IPPE returns both; when their errors are within a
# factor 3 or 0.1 px of each other the tracker takes the one whose tip orientation is nearest the last
# accepted frame's (the tip turns a few degrees per frame; the mirrored pose is 15-30 degrees away), and the
# joint fit is started from each. Section 4 counts, over every frame of its lab-regime runs, the frames
# this tracker misses by more than 2 and 3 mm beside the same tracker judging each frame alone. It does
# not remove them all: in some frames the mirrored pose fits decisively better, and a frame that follows a
# mirrored orientation is mirrored too.
#
# Near face-on the tracker is also simply **noisier**: the tilt of a small square is poorly fixed by its four
# corners, and the tip, half a cube side behind the face, moves with the tilt, whichever pose is taken. The
# tracker says so: each detection carries `tip_std`, its own noise estimate (`ViewNoise`),
#
# $$\sigma(\theta) = \sigma_0 \,\min\!\big(\max(\theta_0/\theta,\ 1),\ 2.24\big),\qquad \sigma_0 = 0.33\ \text{mm},\ \theta_0 = 20^\circ,$$
#
# for a marker seen $\theta$ degrees off its normal (section 4 tabulates the error by view angle beside it).
# `TipFilter` turns that into a measurement layer in front of every controller alike. A frame shows the robot
# $L$ periods ago (the latency); the Shape-NODE at the encoders of that moment gives the model's tip
# $\hat{\mathbf p}$, and the offset $\mathbf b = \mathbf p_{frame} - \hat{\mathbf p}$ (payload sag, play,
# calibration, model error) changes slowly while the frame's noise does not. The filter keeps a running offset
# and moves it by the inverse-variance weight of each frame,
#
# $$\mathbf b \leftarrow \mathbf b + w\,(\mathbf p_{frame} - \hat{\mathbf p} - \mathbf b),\qquad w = \min\big(1,\ \sigma_0^2/\sigma(\theta)^2\big),$$
#
# and reports $\hat{\mathbf p} + \mathbf b$. A frame seen 20 degrees or more off face-on ($w = 1$) passes
# unchanged, bit for bit; one seen face-on moves the offset by a fifth of what it shows. `TIP_FILTER = False`
# runs every robot on the raw tracker.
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
    show = torch.tensor([[0.0, 0.004, -0.002, 0.0, 0.003, 0.001, 0.0, -0.002, 0.003]], dtype=torch.float64)
    cam.camera_frame(twin, show, path=FIG / "fig_camera_frame.png")
    plt.show()
    tracker_stats = cam.tracker_accuracy(twin, N_TRACKER, seed=SEED)  # random poses within 30 % of the bounds
    display(Markdown(cam.tracker_table(tracker_stats)))
    cam.plot_tracker(tracker_stats, path=FIG / "fig_tracker_accuracy.png")
    plt.show()

# %% [markdown]
# ## 2. The safety layer
#
# Every robot here is a `SafetyLayer(robot)`: actions outside the bounds are clamped and reported, no
# action moves more than 20 % of its bound in one step, NaN or wrongly shaped actions are refused (the
# robot stopped first). While the marker is not seen, commands still pass for the first `blind_s`
# (`BLIND_S`, 0.3 s: three frames at 10 Hz), so a controller that dead-reckons the tip on its encoders
# (the lab Control-NODE, the compensated Jacobian) rides out a dropped frame as it does on the simulated
# robot; after that the layer holds the last actions whatever the policy asks, and after `lost_timeout`
# (1 s) it stops the robot and raises `MarkerLostError`. Below: a command far out of bounds, then a card
# in front of the camera.

# %%
if BACKEND == "twin":
    display(Markdown(cam.safety_demo(make_robot(seed=SEED))))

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
    display(Markdown(cam.calibration_table(CALIB, REGIME_LAB, time.perf_counter() - t0)))
    cam.plot_calibration_view(spec, CALIB, seed=SEED, path=FIG / "fig_calibration.png")  # one view, corners found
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
# * **paper regime**: each command reached within the period, the exact camera, 200 points per period
#   (the lab Control-NODE runs here too, told no camera latency, as in notebook 03: it expects lagging
#   servos, so on this robot it overshoots);
# * **lab regime**: 10 Hz, lagging and speed-limited servos, backlash, the frame one period old, 2 % lost
#   frames, the **calibrated** camera of section 3; the 10 s period (100 points). Here three more rows run, as in
#   notebook 03: the compensated Jacobian with the **backlash inverse**, told a band identified on this robot by a
#   reversal test watched by the camera (`identify_backlash`, the same code on the hardware) and its gain tuned on
#   the simulated robot as the other gains are; the strongest classical row, that law **reading its frames through
#   the model** (the offset filter of notebook 03, section 6: each frame compared with the Shape-NODE's tip at the
#   law's rod estimate, the offset between them filtered and gated by the camera's noise), tuned the same way; and
#   the **residual lab policy**
#   acting on that law (`variant="lab_residual"`, notebook 03 section 6), told that band and lag, its law's Jacobian
#   from the fitted network (`load_pretrained("jacobian_net", n_segments=3)`) as in notebook 03; the law's own row keeps
#   central differences.

# %%
logging.getLogger("tdcr_lib.robots.hardware.safety").setLevel(logging.ERROR)  # the events stay in safe.events
policy = load_pretrained("control_node", n_segments=3)
policy.shape_model = shape_node.inference_engine()
regimes = {"paper": Regime.paper(), "lab": REGIME_LAB} if BACKEND == "twin" else {"lab": REGIME_LAB}
residual = load_pretrained("control_node", n_segments=3, variant="lab_residual")
ev3, gains3, taus, bands3 = cam.run_table3(
    spec,
    shape_node,
    policy,
    regimes,
    make_robot,
    calibration=CALIB,
    trajectories=TABLE3_TRAJ,
    n_points=N_POINTS,
    lab_period=LAB_PERIOD,
    gains=GAINS,
    n_runs=N_RUNS,
    seed=SEED,
    close_robots=BACKEND == "twin",
    residual=residual,
    inverse_gains=INVERSE_GAINS,
    jacobian_net=load_pretrained("jacobian_net", n_segments=3),
)
print(f"backlash identified on the {BACKEND}: " + ", ".join(f"{k} regime {b * 1e3:.3f} mm" for k, b in bands3.items()))
first = next(iter(ev3))
table3, tables3 = cam.write_table3(ev3, FIG, BACKEND)
display(
    Markdown(f"**Table III** (Control-NODE, {BACKEND}, {first} regime, camera in the loop, pooled; mm)\n\n" + table3)
)
for key, table in tables3.items():
    display(Markdown(f"**Every controller, {key} regime** ({BACKEND}; RMSE per axis mean ± std over runs)\n\n{table}"))
if BACKEND == "twin":  # the tracker over the lab regime's runs (section 1: the tilt ambiguity)
    display(Markdown("**The tracker in the loop**, lab regime, every frame\n\n" + cam.tracker_in_loop(FRAMES)[1]))
    display(Markdown("**Its error by view angle**, against `ViewNoise`\n\n" + cam.tracker_noise_by_view(FRAMES)[1]))
plots.tracking_panels(
    ev3[first],
    "Control-NODE",
    study.TRAJECTORY_NAMES,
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
# payload, and only the tracked tip shows the sag, which the closed loop corrects. Beside it, in the same loop with
# the same seeds: the best classical controller of the Table III regime above (the lowest mean RMSE over its
# trajectories, with its tuned gain) and, where that is open loop (which cannot see the sag), the best feedback one.
# (On hardware, attach each weight when asked; every controller runs with it.)

# %%
helix = tr.helix(HELIX_POINTS)
ask = input if BACKEND == "hardware" else None  # hardware: attach each weight when asked
classical_rows = [c for c in ev3[first].controllers if c in study.CLASSICAL]
best_cl = min(classical_rows, key=ev3[first].mean_over_trajectories)
best_fb = min((c for c in classical_rows if c != study.OPEN_LOOP), key=ev3[first].mean_over_trajectories)
classical = study.classical_controllers(spec, shape_node, gains3[first], regime=regimes[first], servo_tau=taus[first])
helix_rows = {"Control-NODE": policy, **{c: classical[c] for c in dict.fromkeys((best_cl, best_fb))}}
payload_runs, rmse_by = cam.payload_helix(helix_rows, make_robot, PAYLOADS_G, helix, seed=SEED, ask=ask)
rmse = rmse_by["Control-NODE"]
payload_md = cam.payload_text(rmse_by)
display(Markdown(f"**Payload helix** ({BACKEND}, {first} regime; tip RMSE, Euclidean, mm). {payload_md}"))
cam.plot_payload(payload_runs, rmse_by, helix, BACKEND, path=FIG / "fig_real_payload.png")
plt.show()

# %% [markdown]
# ## 6. Loop rate, results and the targets
#
# The loop rate is the whole step (decide, apply, render or grab, detect, filter) over each run's wall time. The
# lab loop must hold its 10 Hz: under 100 ms a step for every controller. The table below prints this
# run's step against that target, but the notebook does not stop on it: a wall clock read here measures
# whatever else shares the machine (CI runs two notebooks at a time on two cores, and one such run once
# read over 100 ms for a step the benchmark then put at 40; behind the tip filter it puts it at 60). The
# measurement of record is the benchmark,
# `python -m tdcr_lib bench --only twin_lab` (`figures/benchmarks.md`), run on an otherwise idle machine.

# %%
steps = cam.loop_steps(ev3, {k: r.dt for k, r in regimes.items()})
slowest = {k: max(v, key=v.get) for k, v in steps.items()}
texts, lab_rows = cam.summaries(ev3, BACKEND)
res_rows = cam.target_rows(ev3["lab"], cst.RESIDUAL)
print("\n".join(texts))
targets = cam.study_targets(
    ev3,
    rmse,
    steps,
    tracker=tracker_stats if BACKEND == "twin" else None,
    calibration=CALIB,
    lab_rows=lab_rows,
    residual_rows=res_rows,
)
display(Markdown(targets.table()))

# %%
names, cs = study.TRAJECTORY_NAMES, CALIB.summary() if CALIB is not None else None
section = (
    f"""## Camera in the loop, Table III (notebook 05, backend `{BACKEND}`)

Every controller, tip from `ArucoTracker` on {"rendered 640x480 frames of the PyBullet twin" if BACKEND == "twin" else "the lab camera"}
every step, through the safety layer; {N_RUNS} runs per trajectory ({", ".join(names[t] for t in TABLE3_TRAJ)}). mm.

"""
    + "\n".join(f"**{k.capitalize()} regime**\n\n{tables3[k]}" for k in tables3)
    + "\n"
    + "\n\n".join(texts)
    + f"""

Payload helix ({first} regime; tip RMSE, Euclidean, mm): {payload_md}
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
    + f"""
**Targets**

{targets.table()}
Figures: `fig_camera_frame.png`, `fig_tracker_accuracy.png`, `fig_calibration.png`, `fig_real_traj.png`, `fig_real_payload.png`.
Regenerate: `python -m tdcr_lib reproduce --only 05`.
"""
)
write_section("05_real_robot", section)
if BACKEND == "hardware":
    ROBOT.close()  # the one connection: motors stopped, port and camera closed
assert_missed = [m for m in targets.missed if not m.startswith(("lab Control-NODE", cam.TIMED_TARGET))]
assert not assert_missed, f"targets missed: {assert_missed}"
print("targets met (the lab policies' own targets, the lab Control-NODE's and the residual's, are in the table above)")
