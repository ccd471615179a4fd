"""Writes notebooks/05_real_robot.ipynb (cells in source form, outputs stripped)."""

from pathlib import Path

import nbformat as nbf

cells = []
md = lambda s: cells.append(nbf.v4.new_markdown_cell(s.strip()))  # noqa: E731
code = lambda s: cells.append(nbf.v4.new_code_cell(s.strip()))  # noqa: E731

md(r"""
# 05 — The real robot: camera, ArUco tip tracking, motors, safety, and the twin

The paper's real-robot experiments (§IV) close the loop through a camera: an ArUco marker on the
tip, a Logitech webcam at the base, tendon motors. This notebook runs the same experiments with the
**same code path** a lab uses on its robot,

    motors <- SafetyLayer <- policy <- tip <- ArucoTracker <- camera frame

on one of two back-ends, chosen by `BACKEND`:

* `"twin"` (default): `tdcr_lib.sim.TwinRobot`, a headless PyBullet scene whose body is the truth
  model (with the unknown payload) and whose measurement is the **rendered** 640x480 camera frame;
  the vision pipeline runs for real on every step;
* `"hardware"`: `tdcr_lib.hardware.connect(CONFIG)`, the lab robot named in a JSON config
  (serial port, camera, calibration files; see the README's "Run it on your robot").

It shows

1. the camera model and the tracker (pinhole projection, `solvePnP` with `SOLVEPNP_IPPE_SQUARE`, the
   marker-to-tip offset, the camera-to-base transform), a frame with the detected marker, and the
   tracker's accuracy across the workspace;
2. the safety layer at work (clamps, rate limit, a lost marker held and then stopped);
3. **Table III**: the shipped Control-NODE tracking the four trajectories with the camera in the loop;
4. the **payload helix**: 0-20 g on the tip, not told to the controller;
5. the loop rate (render, detect, policy, apply).

Regenerate: `python -m tdcr_lib reproduce --only 05`.
""")

code(r"""
# Parameters: the only knobs of this notebook. TDCR_FAST=1 (CI) shrinks sizes, never logic.
import time

import numpy as np
import torch
import matplotlib.pyplot as plt
import cv2
from IPython.display import Markdown, display

import tdcr_lib
from tdcr_lib import RobotSpec, load_pretrained
from tdcr_lib import trajectories as tr
from tdcr_lib.hardware import MarkerLostError, SafetyLayer, connect
from tdcr_lib.report import fast_mode, figures_dir, markdown_table, write_section
from tdcr_lib.sim import TwinRobot
from tdcr_lib.tracking import track

BACKEND = "twin"                        # "twin" or "hardware"
CONFIG = "robot.json"                   # hardware only: serial port, camera, calibration files
FAST = fast_mode()
N_POINTS = 200                          # samples per trajectory period (the task itself: not reduced)
N_RUNS = 1 if FAST else 5               # runs per trajectory (paper: 5): camera-noise seeds and start states
N_TRACKER = 20 if FAST else 200         # random poses for the tracker accuracy
PAYLOADS_G = (0, 5, 10, 15, 20)         # paper: 5-20 g, plus none
HELIX_POINTS = 300                      # helix samples (two turns)
SEED = 0
FIG = figures_dir()
spec = RobotSpec.paper(3)
print(f"tdcr_lib {tdcr_lib.__version__}, backend {BACKEND}, fast mode: {FAST}, figures -> {FIG}")


def make_robot(payload=0.0, seed=0):
    # Every experiment drives the robot through the safety layer.
    if BACKEND == "twin":
        return SafetyLayer(TwinRobot(spec, payload=payload, seed=seed))
    if BACKEND == "hardware":
        return connect(CONFIG, spec)
    raise ValueError(f"BACKEND must be 'twin' or 'hardware', got {BACKEND!r}")
""")

md(r"""
## 1. From pixels to the tip

The camera is a pinhole with intrinsics $K$ (focal lengths $f_x, f_y$, principal point $c_x, c_y$) and
distortion $d$ (`CameraIntrinsics`, from `calibrate_chessboard` on a real camera). A marker corner
$\mathbf X_i$ in the marker frame lands at pixel

$$\lambda_i\,(u_i, v_i, 1)^\top = K\,(R_{cm}\mathbf X_i + \mathbf t_{cm}),\qquad
\mathbf X_i \in \{(\mp\tfrac{s}{2}, \pm\tfrac{s}{2}, 0)\},$$

and `cv2.solvePnP(..., SOLVEPNP_IPPE_SQUARE)` inverts that for the marker pose $(R_{cm}, \mathbf t_{cm})$ from
the four detected corners. Each marker has a fixed pose $(R_{tm}, \mathbf t_{tm})$ on the tip, so the tip lies at
$\mathbf o = -R_{tm}^\top \mathbf t_{tm}$ in the marker frame, and the camera's pose in the base frame $(R_{bc}, \mathbf t_{bc})$
maps it into the robot's frame: $\mathbf p_{tip} = R_{bc}(R_{cm}\mathbf o + \mathbf t_{cm}) + \mathbf t_{bc}$.

One flat marker is not enough for this robot: the policy tilts the tip far enough that the marker is seen
more than 55 degrees off its normal, where the pose of a 20 mm marker becomes unreliable (2-9 mm errors), and
then turns it away altogether. The tip therefore carries a closed **cube of six markers** (20 mm markers on a
28 mm cube centred on the tip, `cube_markers`): from any direction one face is within 54.7 degrees of the line
of sight. A lone face is trusted up to 55 degrees; where two or three faces are in view, one `solvePnP` over
all their corners (8-12 points, not coplanar) gives the pose without the single-marker tilt ambiguity.

Depth comes from the marker's apparent size, so the corners must be right to a small fraction of a
pixel: 0.2 px on a 50 px marker at 0.25 m is a 1 mm depth error. `ArucoTracker` therefore refines each
side of the marker as a line through many sub-pixel edge points (the mid-level crossing of the intensity
profile across the edge) and intersects the lines; OpenCV's `cornerSubPix`, built for chessboard
saddles, pulls these L-shaped corners about 0.2 px inward.

In the twin the camera (640x480, f = 600 px, a Logitech C920-class webcam) sits on a mast of the base frame
0.36 m above the base, looking down the robot's axis (the paper's camera is "at the base"; any pose works, the
tracker is given the transform). Frames are rendered by PyBullet's CPU renderer, blurred by a 0.7 px Gaussian
lens and given 2 grey levels of sensor noise; the principal point is where the renderer puts it
(`TwinScene.render_intrinsics`: a pixel-convention detail worth a millimetre of depth).
""")

code(r"""
if BACKEND == "twin":
    twin = TwinRobot(spec, seed=SEED)
    bounds = np.asarray(spec.action_bounds)
    show = torch.tensor([[0.0, 0.004, -0.002, 0.0, 0.003, 0.001, 0.0, -0.002, 0.003]], dtype=torch.float64)
    twin.reset(show)
    obs = twin.measure()
    frame = twin.tracker.draw(twin.last_frame, twin.last_detection)
    err = (obs.tip - twin.shape.tip).norm().item() * 1e3
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.imshow(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)); ax.axis("off")
    ax.set_title(f"twin camera, 640x480: detected marker and its axes; tracked tip {err:.2f} mm from the true tip",
                 fontsize=8)
    fig.tight_layout(); fig.savefig(FIG / "fig_camera_frame.png", dpi=120); plt.show()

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
        errors.append(((o.tip - twin.shape.tip)[0] * 1e3).numpy()); tilts.append(tilt)
    errors = np.array(errors); dist = np.linalg.norm(errors, axis=1)
    tracker_stats = {"median": float(np.median(dist)), "p90": float(np.percentile(dist, 90)), "max": float(dist.max()),
                     "rmse": np.sqrt((errors ** 2).mean(0)), "detected": len(dist), "poses": N_TRACKER}
    display(Markdown(markdown_table(["poses", "detected", "median (mm)", "90th pct (mm)", "max (mm)", "RMSE x", "y", "z"],
                                    [[N_TRACKER, len(dist), tracker_stats["median"], tracker_stats["p90"],
                                      tracker_stats["max"], *tracker_stats["rmse"]]])))
    fig, ax = plt.subplots(1, 2, figsize=(9, 3))
    ax[0].hist(dist, bins=30); ax[0].set_xlabel("tracked tip error (mm)"); ax[0].set_ylabel("frames")
    ax[1].scatter(tilts, dist, s=6); ax[1].set_xlabel("tip tilt from vertical (deg)"); ax[1].set_ylabel("error (mm)")
    fig.suptitle("ArucoTracker on rendered frames against the true tip", fontsize=9)
    fig.tight_layout(); fig.savefig(FIG / "fig_tracker_accuracy.png", dpi=130); plt.show()
""")

md(r"""
## 2. The safety layer

Every robot here is a `SafetyLayer(robot)`: actions outside the bounds are clamped and reported, no
action moves more than 20 % of its bound in one step, NaN or wrongly shaped actions are refused (the
robot stopped first), and while the marker is not seen the layer holds the last actions whatever the
policy asks; after `lost_timeout` (1 s) it stops the robot and raises `MarkerLostError`. Below: a
command far out of bounds, then a card in front of the camera.
""")

code(r"""
if BACKEND == "twin":
    safe = make_robot(seed=SEED)
    safe.reset()
    safe.apply(torch.as_tensor(spec.action_bounds) * 3.0)       # clamped and rate-limited
    safe.measure()
    safe.robot.scene.occlude(True)                              # the marker disappears
    try:
        for _ in range(5):
            safe.apply(torch.zeros(1, 9))
            safe.measure()
    except MarkerLostError as exc:
        print("MarkerLostError:", exc)
    safe.robot.scene.occlude(False)
    display(Markdown(markdown_table(["t (s)", "event", "detail"], [[e.time, e.kind, e.detail] for e in safe.events])))
""")

md(r"""
## 3. Table III: trajectory tracking with the camera in the loop

The shipped Control-NODE (notebook 03) with the Shape-NODE's engine for the shape input gets, every step,
only the tip the tracker found in the frame. Each trajectory runs `N_RUNS` times (different camera-noise
seeds and random start states); the error is the **true** tip against the reference (on hardware: the
tracked tip).
""")

code(r"""
policy = load_pretrained("control_node", n_segments=3)
policy.shape_model = load_pretrained("shape_node", n_segments=3).inference_engine()
PAPER3 = {"circle": (3.11, 3.41, 3.23, 3.81, 3.01, 3.021), "square": (5.04, 4.31, 4.81, 2.61, 3.72, 3.01),
          "s_shape": (2.12, 2.22, 1.83, 2.01, 2.04, 1.86), "ellipse": (3.16, 3.82, 2.18, 2.41, 2.79, 2.43)}
names = {"circle": "Circle", "square": "Square", "s_shape": "S-shape", "ellipse": "Ellipse"}
axes = ("x", "y", "z")
rng = np.random.default_rng(SEED + 1)
bounds = np.asarray(spec.action_bounds)
results, rates = {}, []
for name, fn in tr.TRAJECTORIES.items():
    ref = fn(N_POINTS)
    runs = []
    for k in range(N_RUNS):
        start = torch.from_numpy(rng.uniform(-0.3, 0.3, (1, spec.n_actions)) * bounds)
        robot = make_robot(seed=int(rng.integers(1 << 30)))
        t0 = time.perf_counter()
        runs.append(track(policy, robot, ref, start_actions=start))
        rates.append((len(ref) + 10) / (time.perf_counter() - t0))
    tips = np.concatenate([r.tips for r in runs], 0)
    results[name] = {"runs": runs, "metrics": tdcr_lib.tracking.tracking_errors(tips, ref), "tips": tips}
table3 = markdown_table(
    ["trajectory", "RMSE x̃", "ỹ", "z̃", "STD x̃", "ỹ", "z̃", "paper RMSE x̃", "ỹ", "z̃", "paper STD x̃", "ỹ", "z̃"],
    [[names[n]] + [results[n]["metrics"][f"rmse_{a}"] for a in axes] + [results[n]["metrics"][f"std_{a}"] for a in axes]
     + list(PAPER3[n]) for n in names])
display(Markdown(f"**Table III** ({BACKEND}, camera in the loop; mm)\n\n" + table3))
keys = ["rmse_x", "rmse_y", "rmse_z", "std_x", "std_y", "std_z", "mean_dist", "max_dist"]
lines = ["trajectory,backend," + ",".join(f"{k}_mm" for k in keys) + ",runs,points"]
lines += [f"{n},{BACKEND}," + ",".join(f"{results[n]['metrics'][k]:.6f}" for k in keys) + f",{N_RUNS},{N_POINTS}"
          for n in names]
(FIG / "table_real_robot_tracking.csv").write_text("\n".join(lines) + "\n")
(FIG / "table_real_robot_tracking.md").write_text(f"# Table III: tracking with the camera in the loop ({BACKEND}, mm)\n\n" + table3)

fig = plt.figure(figsize=(13, 3.9))
for i, n in enumerate(names):
    ax = fig.add_subplot(1, 4, i + 1, projection="3d")
    r = results[n]["runs"][0]
    ax.scatter(*(r.targets[::2] * 1e3).T, color="red", s=4)
    if r.shapes is not None:
        cols = plt.cm.viridis(np.linspace(0, 1, r.shapes.shape[1]))
        for t in range(0, r.shapes.shape[1], max(1, r.shapes.shape[1] // 12)):
            ax.plot(*(r.shapes[0, t] * 1e3).T, color=cols[t], lw=1.0, alpha=0.8)
    ax.plot(*(r.tips[0] * 1e3).T, color="black", lw=0.8)
    ax.set_xlim(-70, 70); ax.set_ylim(-70, 70); ax.set_zlim(0, 140); ax.set_box_aspect((1, 1, 1)); ax.tick_params(labelsize=6)
    m = results[n]["metrics"]
    ax.set_title(f"({'abcd'[i]}) {names[n]}: RMSE {m['rmse_x']:.2f}/{m['rmse_y']:.2f}/{m['rmse_z']:.2f} mm", fontsize=8)
fig.suptitle(f"Control-NODE with the camera in the loop ({BACKEND}): reference red, backbone by time, tip black", fontsize=9)
fig.tight_layout(); fig.savefig(FIG / "fig_real_traj.png", dpi=150); plt.show()
""")

md(r"""
## 4. The payload helix

The helix (radius 30 mm, rising 30 mm over two turns from z = 100 mm) with 0, 5, 10, 15 and 20 g hung on
the tip. The controller is not told: the Shape-NODE it uses was trained without payload, and only the
tracked tip shows the sag, which the closed loop corrects. (On hardware, attach each weight when asked.)
""")

code(r"""
helix = tr.helix(HELIX_POINTS)
payload_runs = {}
for g in PAYLOADS_G:
    if BACKEND == "hardware":
        input(f"attach {g} g to the tip and press Enter")
    robot = make_robot(payload=g * 1e-3, seed=SEED + g)
    payload_runs[g] = track(policy, robot, helix)
rows = [[g, *(payload_runs[g].metrics[f"rmse_{a}"] for a in axes), payload_runs[g].metrics["mean_dist"]]
        for g in PAYLOADS_G]
display(Markdown(markdown_table(["payload (g)", "RMSE x̃", "ỹ", "z̃", "mean error (mm)"], rows)))
rmse = {g: float(np.sqrt(np.mean(np.sum((payload_runs[g].tips[0] - helix) ** 2, axis=1)))) * 1e3 for g in PAYLOADS_G}
fig = plt.figure(figsize=(11, 4.2))
ax = fig.add_subplot(1, 2, 1, projection="3d")
ax.scatter(*(helix[::3] * 1e3).T, color="red", s=3, label="reference")
for g, col in zip(PAYLOADS_G, plt.cm.plasma(np.linspace(0, 0.85, len(PAYLOADS_G)))):
    ax.plot(*(payload_runs[g].tips[0] * 1e3).T, color=col, lw=1, label=f"{g} g")
ax.set_xlabel("x (mm)"); ax.set_ylabel("y (mm)"); ax.set_zlabel("z (mm)"); ax.legend(fontsize=7); ax.tick_params(labelsize=6)
ax2 = fig.add_subplot(1, 2, 2)
ax2.bar([str(g) for g in PAYLOADS_G], [rmse[g] for g in PAYLOADS_G], color="tab:blue")
ax2.set_xlabel("payload on the tip (g)"); ax2.set_ylabel("tip RMSE (mm, Euclidean)")
fig.suptitle(f"Helix with an unknown payload ({BACKEND}, camera in the loop)", fontsize=9)
fig.tight_layout(); fig.savefig(FIG / "fig_real_payload.png", dpi=150); plt.show()
""")

md(r"""
## 5. Loop rate, results and the targets
""")

code(r"""
loop_hz = float(np.median(rates))
worst = {n: max(results[n]["metrics"][f"rmse_{a}"] for a in axes) for n in names}
section = f'''## Camera in the loop, Table III (notebook 05, backend `{BACKEND}`)

Shipped Control-NODE, tip from `ArucoTracker` on {'rendered 640x480 frames of the PyBullet twin' if BACKEND == 'twin' else 'the lab camera'}
every step, through the safety layer; {N_RUNS} runs per trajectory, {N_POINTS} points per period. mm.

{table3}
Payload helix (tip RMSE, Euclidean, mm): {', '.join(f'{g} g: {rmse[g]:.2f}' for g in PAYLOADS_G)}; 20 g / 0 g = {rmse[PAYLOADS_G[-1]] / rmse[0]:.2f}.
Loop rate (render or grab, detect, policy, apply; median over runs): {loop_hz:.1f} Hz.
''' + (f'''Tracker on {tracker_stats['poses']} rendered poses (actions within 30 % of the bounds): detected {tracker_stats['detected']},
median error {tracker_stats['median']:.3f} mm, 90th percentile {tracker_stats['p90']:.3f} mm.
''' if BACKEND == "twin" else "") + '''Figures: `fig_camera_frame.png`, `fig_tracker_accuracy.png`, `fig_real_traj.png`, `fig_real_payload.png`.
Regenerate: `python -m tdcr_lib reproduce --only 05`.
'''
write_section("05_real_robot", section)
print(section)
for n in names:
    for i, a in enumerate(axes):
        assert results[n]["metrics"][f"rmse_{a}"] <= PAPER3[n][i], f"{n} RMSE {a} above the paper's {PAPER3[n][i]}"
        assert results[n]["metrics"][f"std_{a}"] <= PAPER3[n][3 + i], f"{n} STD {a} above the paper's {PAPER3[n][3 + i]}"
assert rmse[PAYLOADS_G[-1]] <= 1.5 * rmse[0], f"20 g RMSE {rmse[PAYLOADS_G[-1]]:.2f} > 1.5 x the 0 g {rmse[0]:.2f}"
if BACKEND == "twin":
    assert tracker_stats["median"] < 1.0, f"tracker median {tracker_stats['median']:.3f} mm"
print("targets met")
""")

nb = nbf.v4.new_notebook()
nb.cells = cells
nb.metadata = {"kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
               "language_info": {"name": "python"}}
out = Path(__file__).resolve().parents[1] / "05_real_robot.ipynb"
nbf.write(nb, out)
print(f"wrote {out}")
