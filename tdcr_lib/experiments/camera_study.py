"""Notebook 05's experiments (the camera in the loop, Table III), so that the notebook reads as
the study: the tracker on rendered frames, the safety layer at work, the lab's calibration,
Table III in both regimes, the payload helix, the loop rate and the targets.

Every function takes the robot factory the notebook builds (``make_robot(payload=, seed=,
regime=, calibration=)``: a :class:`~tdcr_lib.robots.hardware.SafetyLayer` around the twin or
the lab's one hardware connection), so the same code runs on the twin and on a real robot.
Lengths in the tables are millimetres.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..control import trajectories as tr
from ..control.controllers import identify_servo_lag
from ..control.tracking import track
from ..report import markdown_table, value_range
from ..robots.sim import SimRobot
from . import plots, study
from .control_study import LAB

__all__ = [
    "camera_frame",
    "tracker_accuracy",
    "tracker_table",
    "tracker_noise_by_view",
    "VIEW_BINS",
    "plot_tracker",
    "safety_demo",
    "calibration_table",
    "plot_calibration_view",
    "run_table3",
    "write_table3",
    "payload_helix",
    "payload_text",
    "plot_payload",
    "loop_steps",
    "summaries",
    "target_rows",
    "study_targets",
    "twin_selection_set",
    "TWIN_SELECTION_SEED",
    "TIMED_TARGET",
]

AXES = ("x", "y", "z")

TIMED_TARGET = "lab loop"
"""The name's start of :func:`study_targets`' one wall-clock target (the lab loop's step under
100 ms). Notebook 05 prints it met or not but does not stop on it: a speed target's measurement
of record is the benchmark (``python -m tdcr_lib bench --only twin_lab``), on an idle machine,
not a notebook that shares the machine with other work."""


def camera_frame(twin, actions: torch.Tensor, *, path: str | Path | None = None):
    """One rendered frame of ``twin`` at ``actions`` with the detected marker and its axes
    drawn; returns ``(figure, tracked tip error in mm)``."""
    import cv2

    twin.reset(actions)
    obs = twin.measure()
    frame = twin.tracker.draw(twin.last_frame, twin.last_detection)
    err = (obs.tip - twin.shape.tip).norm().item() * 1e3
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.imshow(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    ax.axis("off")
    h, w = frame.shape[:2]
    ax.set_title(
        f"twin camera, {w}x{h}: detected marker and its axes; tracked tip {err:.2f} mm from the true tip", fontsize=8
    )
    return plots.save_figure(fig, path, 120), err


def tracker_accuracy(twin, n_poses: int, seed: int, fraction: float = 0.3) -> dict[str, Any]:
    """The tracker against the true tip on ``n_poses`` random poses (actions uniform within
    ``fraction`` of the bounds, the renderer's exact camera): median, 90th percentile and max
    of the error (mm), RMSE per axis, how many frames gave a tip, and the per-pose errors and
    tip tilts (deg) for :func:`plot_tracker`."""
    spec = twin.spec
    bounds = np.asarray(spec.action_bounds)
    rng = np.random.default_rng(seed)
    errors, tilts = [], []
    for _ in range(n_poses):
        twin.reset(torch.from_numpy(rng.uniform(-fraction, fraction, (1, spec.n_actions)) * bounds))
        o = twin.measure()
        tilt = np.degrees(np.arccos(np.clip(twin.shape.tip_rotation[0, 2, 2].item(), -1, 1)))
        if o.tip is None:
            continue
        errors.append(((o.tip - twin.shape.tip)[0] * 1e3).numpy())
        tilts.append(tilt)
    if not errors:
        raise RuntimeError(f"tracker_accuracy: the marker was found in none of the {n_poses} poses")
    errors = np.array(errors)
    dist = np.linalg.norm(errors, axis=1)
    return {
        "median": float(np.median(dist)),
        "p90": float(np.percentile(dist, 90)),
        "max": float(dist.max()),
        "rmse": np.sqrt((errors**2).mean(0)),
        "detected": len(dist),
        "poses": n_poses,
        "dist": dist,
        "tilts": np.array(tilts),
    }


def tracker_in_loop(frame_log: Sequence[Mapping[str, Any]]) -> tuple[dict[str, dict[str, float]], str]:
    """The tracker on the frames of closed-loop runs (:class:`~tdcr_lib.robots.sim.TwinRobot`'s
    ``frame_log``): the tracked tip's error as run (the prior orientation resolving ambiguous
    markers) and with each frame judged alone (the lower-error pose). Returns the statistics
    (mm) by row and their markdown."""
    if not frame_log:
        raise ValueError("tracker_in_loop: the frame log is empty (pass frame_log= to the twins)")
    rows, stats = [], {}
    n_amb = sum(bool(f["ambiguous"]) for f in frame_log)
    for key, label in (("error_mm", "as run: the prior resolves ambiguous markers"), ("alone_mm", "each frame alone")):
        e = np.array([f[key] for f in frame_log], float)
        ok = e[np.isfinite(e)]
        st = {
            "frames": len(e),
            "found": len(ok),
            "median": float(np.median(ok)),
            "p99": float(np.percentile(ok, 99)),
            "over_2mm": int((ok > 2).sum()),
            "over_3mm": int((ok > 3).sum()),
            "max": float(ok.max()),
        }
        stats[key] = st
        rows.append([label, st["found"], st["median"], st["p99"], st["over_2mm"], st["over_3mm"], st["max"]])
    md = markdown_table(
        ["tracker", "frames with a tip", "median (mm)", "99th pct (mm)", "> 2 mm", "> 3 mm", "max (mm)"], rows
    )
    return stats, md + f"\n{n_amb} of {len(frame_log)} frames had an ambiguous marker.\n"


VIEW_BINS = (0.0, 10.0, 15.0, 20.0, 30.0, 40.0, 90.0)
"""Degrees: the view-angle bins of :func:`tracker_noise_by_view`."""


def tracker_noise_by_view(frame_log: Sequence[Mapping[str, Any]], view_noise=None) -> tuple[list[dict], str]:
    """The tracked tip's error (as run, against the true tip) by the angle its marker was seen
    at, over :class:`~tdcr_lib.robots.sim.TwinRobot`'s ``frame_log``: per :data:`VIEW_BINS` bin the
    frames, the RMS of the error divided by sqrt(3) (the std per coordinate, comparable with
    ``tip_std``), its 95th percentile and the tracker's own estimate there
    (:class:`~tdcr_lib.robots.hardware.aruco.ViewNoise` at the bin's median angle). The error
    includes the calibration's bias, so only the ratio between the bins speaks to the estimate.
    Returns the rows and their markdown."""
    from ..robots.hardware.aruco import ViewNoise

    noise = ViewNoise() if view_noise is None else view_noise
    v = np.array([f.get("view_angle", np.nan) for f in frame_log], float)
    e = np.array([f["error_mm"] for f in frame_log], float)
    ok = np.isfinite(v) & np.isfinite(e)
    if not ok.any():
        raise ValueError("tracker_noise_by_view: no frame with a tip and a view angle in the log")
    v, e = v[ok], e[ok]
    rows = []
    for lo, hi in zip(VIEW_BINS[:-1], VIEW_BINS[1:]):
        m = (v >= lo) & (v < hi)
        if not m.any():
            continue
        rows.append(
            {
                "bin": f"{lo:g}-{hi:g}",
                "frames": int(m.sum()),
                "std_mm": float(np.sqrt(np.mean(e[m] ** 2) / 3)),
                "p95_mm": float(np.percentile(e[m], 95)),
                "estimate_mm": noise(float(np.median(v[m]))) * 1e3,
            }
        )
    md = markdown_table(
        ["view angle (deg)", "frames", "error std per coordinate (mm)", "95th pct of the error (mm)", "ViewNoise (mm)"],
        [[r["bin"], r["frames"], r["std_mm"], r["p95_mm"], r["estimate_mm"]] for r in rows],
    )
    return rows, md


def tracker_table(stats: Mapping[str, Any]) -> str:
    """Markdown of :func:`tracker_accuracy`."""
    return markdown_table(
        ["poses", "detected", "median (mm)", "90th pct (mm)", "max (mm)", "RMSE x", "y", "z"],
        [
            [
                stats["poses"],
                stats["detected"],
                stats["median"],
                stats["p90"],
                stats["max"],
                *(float(v) for v in stats["rmse"]),
            ]
        ],
    )


def plot_tracker(stats: Mapping[str, Any], *, path: str | Path | None = None):
    """Histogram of the tracked tip error, and the error against the tip's tilt from vertical."""
    fig, ax = plt.subplots(1, 2, figsize=(9, 3))
    ax[0].hist(stats["dist"], bins=30)
    ax[0].set_xlabel("tracked tip error (mm)")
    ax[0].set_ylabel("frames")
    ax[1].scatter(stats["tilts"], stats["dist"], s=6)
    ax[1].set_xlabel("tip tilt from vertical (deg)")
    ax[1].set_ylabel("error (mm)")
    fig.suptitle("ArucoTracker on rendered frames against the true tip", fontsize=9)
    return plots.save_figure(fig, path, 130)


def safety_demo(safe, lost_steps: int = 5) -> str:
    """The safety layer at work on the twin ``safe``: a command three times the bounds
    (clamped, rate-limited), then the marker covered for ``lost_steps`` steps (held, then
    stopped with :class:`~tdcr_lib.robots.hardware.MarkerLostError`). Returns the layer's
    event log as markdown; the robot is closed."""
    from ..robots.hardware import MarkerLostError

    spec = safe.spec
    try:
        safe.reset()
        safe.apply(torch.as_tensor(spec.action_bounds) * 3.0)
        safe.measure()
        safe.robot.scene.occlude(True)
        try:
            for _ in range(lost_steps):
                safe.apply(torch.zeros(1, spec.n_actions))
                safe.measure()
        except MarkerLostError as exc:
            print("MarkerLostError:", exc)
        safe.robot.scene.occlude(False)
    finally:
        safe.close()
    return markdown_table(["t (s)", "event", "detail"], [[e.time, e.kind, e.detail] for e in safe.events])


def calibration_table(calib, regime, seconds: float) -> str:
    """Markdown: what the lab's calibration of the twin found and the error it leaves, beside
    the calibration error ``SimRobot`` applies in ``regime``."""
    cs = calib.summary()
    K = calib.intrinsics.K
    return markdown_table(
        ["quantity", "value"],
        [
            ["chessboard views used", f"{calib.views} of {calib.views_shown}"],
            ["reprojection RMS (px)", cs["reprojection_rms_px"]],
            ["focal length fx / fy (px; rendered: 600)", f"{K[0, 0]:.1f} / {K[1, 1]:.1f}"],
            ["principal point (px; rendered: 320, 239)", f"{K[0, 2]:.1f}, {K[1, 2]:.1f}"],
            ["jig poses tracked", calib.jig_poses],
            ["rigid-fit residual (mm)", cs["rigid_residual_mm"]],
            ["tip bias with the calibrated camera (mm)", cs["tip_bias_mm"]],
            ["tip RMSE calibrated / exact camera (mm)", f"{cs['tip_rmse_mm']:.3f} / {cs['tip_rmse_exact_mm']:.3f}"],
            ["calibration error: rotation (deg) / offset (mm)", f"{cs['rotation_deg']:.3f} / {cs['offset_mm']:.3f}"],
            [
                "SimRobot's lab calibration error: rotation (deg) / offset (mm)",
                f"{np.degrees(regime.calib_rotation):.3f} / {regime.calib_offset * 1e3:.3f}",
            ],
            ["time (s)", seconds],
        ],
    )


def plot_calibration_view(spec, calib, seed: int, *, path: str | Path | None = None):
    """One chessboard view in the twin with the inner corners OpenCV found."""
    import cv2

    from ..robots.sim import CHESSBOARD_PATTERN, TwinScene, chessboard_pose

    scene = TwinScene(spec, seed=seed)
    try:
        scene.hide_robot()
        scene.show_chessboard(chessboard_pose(scene, np.random.default_rng(seed)))
        view = scene.render()
    finally:
        scene.close()
    found, corners = cv2.findChessboardCorners(cv2.cvtColor(view, cv2.COLOR_BGR2GRAY), CHESSBOARD_PATTERN)
    cv2.drawChessboardCorners(view, CHESSBOARD_PATTERN, corners, found)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    ax.imshow(cv2.cvtColor(view, cv2.COLOR_BGR2RGB))
    ax.axis("off")
    ax.set_title(
        f"a calibration view in the twin: the {CHESSBOARD_PATTERN[0]}x{CHESSBOARD_PATTERN[1]} inner corners found; "
        f"reprojection RMS over {calib.views} views {calib.summary()['reprojection_rms_px']:.2f} px",
        fontsize=8,
    )
    return plots.save_figure(fig, path, 110)


def run_table3(
    spec,
    shape_node,
    policy,
    regimes: Mapping[str, Any],
    make_robot: Callable[..., Any],
    *,
    calibration,
    trajectories: Sequence[str],
    n_points: int,
    lab_period: float,
    gains: Sequence[float],
    n_runs: int,
    seed: int,
    close_robots: bool,
    lab_checkpoints: Sequence[str | Path] | None = None,
    backlash_inverse: bool = False,
    residual=None,
    inverse_gains: Sequence[float] | None = None,
    jacobian_net=None,
    log=print,
) -> tuple[dict, dict, dict, dict]:
    """Every controller of notebook 03's tables on ``make_robot``'s robot in each regime: the
    classical gains tuned on the simulated robot of the regime (on a helix), the servo lag
    identified on the robot itself; every regime adds the lab Control-NODE (or, given
    ``lab_checkpoints``, those lab-policy checkpoints by path, ``"shipped"`` the shipped one),
    told the regime's camera latency and that lag, as notebook 03 runs it in both regimes.
    ``policy`` None leaves out the paper's Control-NODE. ``seed`` + 100 seeds the tuning runs,
    ``seed`` + 1 the table's.

    ``backlash_inverse`` (or a ``residual`` policy given): in every regime but ``"paper"`` (which
    has no backlash) the band is identified on the robot itself by a reversal test watched by the
    camera (:func:`~tdcr_lib.control.controllers.identify_backlash`, as the lag), and the row
    :data:`~tdcr_lib.experiments.control_study.BACKLASH_INVERSE`, the compensated Jacobian told
    that band, is added with its gain tuned as the classical rows are, over ``inverse_gains``
    (default :data:`~tdcr_lib.experiments.control_study.INVERSE_GAINS`), and beside it the
    strongest classical row, :data:`~tdcr_lib.experiments.control_study.OFFSET_INVERSE` (that law
    reading its frames through the model), tuned the same way; a residual lab policy
    (``base_law="backlash_inverse"``) runs as the row
    :data:`~tdcr_lib.experiments.control_study.RESIDUAL` on that law (that lag and band; the
    law's Jacobian from ``jacobian_net`` where given, a
    :class:`~tdcr_lib.learning.jacobian_net.JacobianNet`, as notebook 03 runs it). Its gain is in
    the returned gains under the row's name.

    Returns ``(evaluations, gains, identified lags, identified bands)`` by regime name (the bands
    only where identified)."""
    from ..control.controllers import identify_backlash
    from .control_study import (
        INVERSE_GAINS,
        INVERSE_ROWS,
        RESIDUAL,
        lab_policies,
        tuned_backlash_inverse,
    )

    if residual is not None and residual.config.base_law == "none":
        raise ValueError("residual: a lab policy with a base_law (the residual policy), got one without")
    evs, chosen, taus, bands = {}, {}, {}, {}
    for key, regime in regimes.items():

        def sim(batch, seed, regime=regime):
            return SimRobot(spec, regime=regime, batch=batch, seed=seed)

        lag_robot = make_robot(regime=regime, calibration=calibration)
        try:
            taus[key] = identify_servo_lag(lag_robot)["tau"]
        finally:  # as the table's robots: on hardware one shared connection, left open
            if close_robots:
                lag_robot.close()
        n_tune = n_points if key == "paper" else int(round(lab_period / regime.dt))
        chosen[key], _ = study.tune_classical(
            spec,
            shape_node,
            tr.helix(n_tune),
            sim,
            regime=regime,
            servo_tau=taus[key],
            gains=gains,
            n_runs=2,
            seed=seed + 100,
        )
        rows = {} if policy is None else {"Control-NODE": policy}
        inverse = (backlash_inverse or residual is not None) and key != "paper"
        if inverse:  # the band from a reversal test on the robot itself, watched by the camera
            band_robot = make_robot(regime=regime, calibration=calibration)
            try:
                bands[key] = identify_backlash(band_robot)["band"]
            finally:
                if close_robots:
                    band_robot.close()
        # the lab rig's policy (notebook 03, section 5) or the candidates, told the regime's latency and
        # the lag identified above (a residual candidate also the band); in the paper regime too, as
        # notebook 03's paper table runs it
        lab = lab_policies(spec, shape_node, regime, lab_checkpoints or ["shipped"], taus[key], bands.get(key))
        rows.update(lab if lab_checkpoints is not None else {LAB: lab["shipped"]})
        if inverse:
            if residual is not None:
                rows[RESIDUAL] = residual.attach(
                    shape_node.inference_engine(),
                    regime,
                    servo_tau=taus[key],
                    backlash=bands[key],
                    jacobian_net=jacobian_net,
                )

            inverse_laws = {}
            for name, law_kw in INVERSE_ROWS.items():
                chosen[key][name], inverse_laws[name] = tuned_backlash_inverse(
                    spec,
                    shape_node,
                    regime,
                    tr.helix(n_tune),
                    taus[key],
                    bands[key],
                    gains=INVERSE_GAINS if inverse_gains is None else inverse_gains,
                    n_runs=2,
                    seed=seed + 100,
                    **law_kw,
                )
        rows.update(study.classical_controllers(spec, shape_node, chosen[key], regime=regime, servo_tau=taus[key]))
        if inverse:
            rows.update(inverse_laws)
        refs = (
            {n: tr.TRAJECTORIES[n](n_points) for n in trajectories}
            if key == "paper"
            else {n: r for n, r in study.trajectories_at(lab_period, regime.dt).items() if n in trajectories}
        )
        t0 = time.perf_counter()
        evs[key] = study.evaluate(
            rows,
            refs,
            lambda batch, seed, regime=regime: make_robot(seed=seed, regime=regime, calibration=calibration),
            spec=spec,
            n_runs=n_runs,
            seed=seed + 1,
            batched=False,
            close_robots=close_robots,
        )
        log(
            f"{key} regime: {len(rows)} controllers x {len(refs)} trajectories x {n_runs} runs with the camera in "
            f"{(time.perf_counter() - t0) / 60:.1f} min; identified servo lag {taus[key]:.3f} s"
            + (f", backlash {bands[key] * 1e3:.3f} mm" if key in bands else "")
            + "; gains "
            + ", ".join(f"{k} {v:g}" for k, v in chosen[key].items())
        )
    return evs, chosen, taus, bands


def write_table3(evs: Mapping[str, Any], folder: str | Path, backend: str) -> tuple[str, dict[str, str]]:
    """Table III (the Control-NODE of the first regime beside the paper's real robot) and
    every controller's table per regime, written as ``table_real_robot_tracking[_lab].{csv,md}``.
    Returns ``(table III, {regime: every controller's table})``."""
    first = next(iter(evs))
    table3 = study.paper_table(evs[first], "Control-NODE", study.PAPER_TABLE3)
    tables = {}
    for key, ev in evs.items():
        stem = "table_real_robot_tracking" + ("" if key == "paper" else "_lab")
        tables[key] = study.write_table(
            ev,
            Path(folder) / stem,
            title=f"Table III: tracking with the camera in the loop ({backend}, {key} regime, mm)",
            paper=study.PAPER_TABLE3,
            paper_label="paper (its real robot)",
            note=("Control-NODE, pooled over runs, beside the paper's:\n\n" + table3 if key == first else ""),
            extra={"backend": backend, "regime": key},
        )
    return table3, tables


def payload_helix(
    controllers: Mapping[str, Any],
    make_robot: Callable[..., Any],
    payloads_g: Sequence[float],
    helix: np.ndarray,
    *,
    seed: int,
    ask=None,
) -> tuple[dict, dict]:
    """The helix with each payload (g) on the tip, unknown to every controller (``{name:
    controller}``, the same robot seed for each); ``ask(message)`` is called once per payload
    before its runs (hardware: attach the weight), and a twin robot is closed after each run.
    Returns ``runs[name][g]`` and the Euclidean tip RMSE (mm) ``rmse[name][g]``."""
    if not controllers:
        raise ValueError("payload_helix needs at least one controller")
    runs: dict[str, dict] = {name: {} for name in controllers}
    for g in payloads_g:
        if ask is not None:
            ask(f"attach {g} g to the tip and press Enter")
        for name, controller in controllers.items():
            robot = make_robot(payload=g * 1e-3, seed=seed + g)
            runs[name][g] = track(controller, robot, helix)
            if ask is None:
                robot.close()
    rmse = {
        name: {g: float(np.sqrt(np.mean(np.sum((r[g].tips[0] - helix) ** 2, axis=1)))) * 1e3 for g in payloads_g}
        for name, r in runs.items()
    }
    return runs, rmse


def payload_text(rmse: Mapping[str, Mapping[float, float]], policy: str = "Control-NODE") -> str:
    """One sentence per controller (RMSE per payload, heaviest over none) and the comparison of
    ``policy`` with each other row at the heaviest payload, from the numbers."""
    parts = []
    for name, r in rmse.items():
        g = list(r)
        per = ", ".join(f"{m} g: {r[m]:.2f}" for m in g)
        parts.append(f"{name}: {per}; {g[-1]} g / {g[0]} g = {r[g[-1]] / r[g[0]]:.2f}.")
    own = rmse[policy]
    heavy = list(own)[-1]
    for name, r in rmse.items():
        if name == policy:
            continue
        word = "lower" if own[heavy] < r[heavy] else "higher"
        parts.append(
            f"At {heavy} g the {policy}'s RMSE is {word} than {name}'s: {own[heavy]:.2f} against {r[heavy]:.2f} mm "
            f"(ratio {own[heavy] / r[heavy]:.2f})."
        )
    return " ".join(parts)


def plot_payload(
    runs: Mapping, rmse: Mapping, helix: np.ndarray, backend: str, *, policy: str = "Control-NODE", path=None
):
    """The helix's reference and ``policy``'s tip path with each payload, and every
    controller's tip RMSE per payload (grouped bars)."""
    own = runs[policy]
    payloads = list(own)
    fig = plt.figure(figsize=(11, 4.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(*(helix[::3] * 1e3).T, color="red", s=3, label="reference")
    for g, col in zip(payloads, plt.cm.plasma(np.linspace(0, 0.85, len(payloads)))):
        ax.plot(*(own[g].tips[0] * 1e3).T, color=col, lw=1, label=f"{g} g")
    ax.set_title(f"{policy}: tip path per payload", fontsize=8)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend(fontsize=7)
    ax.tick_params(labelsize=6)
    ax2 = fig.add_subplot(1, 2, 2)
    width = 0.8 / len(rmse)
    x = np.arange(len(payloads))
    for i, (name, r) in enumerate(rmse.items()):
        ax2.bar(x + (i - (len(rmse) - 1) / 2) * width, [r[g] for g in payloads], width, label=name)
    ax2.set_xticks(x, [str(g) for g in payloads])
    ax2.set_xlabel("payload on the tip (g)")
    ax2.set_ylabel("tip RMSE (mm, Euclidean)")
    ax2.legend(fontsize=7)
    fig.suptitle(f"Helix with an unknown payload ({backend}, camera in the loop)", fontsize=9)
    return plots.save_figure(fig, path, 150)


def loop_steps(evs: Mapping[str, Any], dts: Mapping[str, float], settle_s: float = 5.0) -> dict[str, dict[str, float]]:
    """Per regime and controller, the median wall time of one loop step (ms): each run's wall
    time over its steps (the trajectory plus the ``settle_s`` settling steps)."""
    return {
        k: {
            c: float(
                np.median(
                    [
                        r.seconds_total / (len(r.targets) + round(settle_s / dts[k]))
                        for t in ev.trajectories
                        for r in ev.cell(c, t).results
                    ]
                )
            )
            * 1e3
            for c in ev.controllers
        }
        for k, ev in evs.items()
    }


def target_rows(ev, name: str) -> list:
    """``name``'s rows against the lab policy's targets in the lab-regime evaluation ``ev``
    (:data:`~tdcr_lib.experiments.study.LAB_POLICY_TARGETS`), per trajectory:
    ``[trajectory, best uncompensated law, RMSE / that law, RMSE / compensated, max error (mm)]``,
    the law picked per trajectory as in notebook 03
    (:func:`~tdcr_lib.experiments.study.best_uncompensated`)."""
    t = study.tracking_targets(ev, name)
    return [
        [study.TRAJECTORY_NAMES[n], law, u, c, m]
        for n, law, u, c, m in zip(t.trajectories, t.laws, t.to_uncompensated, t.to_compensated, t.max_error)
    ]


def _target_paragraph(ev, name: str, label: str, backend: str) -> tuple[str, list]:
    lim = study.LAB_POLICY_TARGETS
    rows = target_rows(ev, name)
    table = markdown_table(
        [
            "trajectory",
            "best uncompensated law (on this trajectory)",
            f"RMSE / best uncompensated (target <= {lim['to_uncompensated']})",
            f"RMSE / compensated (target <= {lim['to_compensated']})",
            f"max error, mm (target <= {lim['max_error_mm']:g})",
        ],
        rows,
    )
    met = study.tracking_targets(ev, name).met
    text = (
        f"{label} with the camera in the loop ({backend}, lab regime): mean RMSE "
        f"{ev.mean_over_trajectories(name):.3f} mm; its targets are "
        + ("met" if met == 3 * len(rows) else f"**not met** ({met} of {3 * len(rows)})")
        + ":\n\n"
        + table
    )
    return text, rows


def summaries(evs: Mapping[str, Any], backend: str) -> tuple[list[str], list | None]:
    """One paragraph per regime (the Control-NODE against the best classical row and the open
    loop; the best row per trajectory) and, for the lab regime, the lab Control-NODE against
    its targets per trajectory (:func:`target_rows`); where the lab regime has the residual
    policy and its law (:func:`run_table3` with a ``residual``), the same for the residual and a
    paragraph on it against its law, the strongest classical row. Returns
    ``(paragraphs, the lab Control-NODE's rows or None)``."""
    from .control_study import BACKLASH_INVERSE, OFFSET_INVERSE, RESIDUAL

    names = study.TRAJECTORY_NAMES
    texts = []
    for key, ev in evs.items():
        classical = [c for c in ev.controllers if c in study.CLASSICAL]
        best_cl = min(classical, key=ev.mean_over_trajectories)
        cn, cl = ev.mean_over_trajectories("Control-NODE"), ev.mean_over_trajectories(best_cl)
        lab_cn = f"lab Control-NODE {ev.mean_over_trajectories(LAB):.3f} mm; " if LAB in ev.controllers else ""
        # the backlash inverse is not among study.CLASSICAL (the paper's rows); where it ran, say so
        best_label = "best classical" + (
            " row but the backlash inverse (below)" if BACKLASH_INVERSE in ev.controllers else ""
        )
        if OFFSET_INVERSE in ev.controllers:
            best_label = best_label.replace("(below)", "and its offset filter (below)")
        texts.append(
            f"{key.capitalize()} regime ({backend}): Control-NODE {cn:.3f} mm mean RMSE, {lab_cn}{best_label} "
            f"({best_cl}) {cl:.3f} mm (ratio {cn / cl:.2f}); "
            f"open loop {ev.mean_over_trajectories(study.OPEN_LOOP):.3f} mm. "
            "Best row per trajectory: " + ", ".join(f"{names[t]}: {ev.best(t)}" for t in ev.trajectories) + "."
        )
    ev_l = evs.get("lab")
    if ev_l is None or LAB not in ev_l.controllers:
        return texts, None
    text, rows = _target_paragraph(ev_l, LAB, "Lab Control-NODE", backend)
    texts.append(text)
    if {RESIDUAL, BACKLASH_INVERSE} <= set(ev_l.controllers):
        texts.append(_target_paragraph(ev_l, RESIDUAL, "The residual lab policy", backend)[0])
        r, b, p = (ev_l.mean_over_trajectories(c) for c in (RESIDUAL, BACKLASH_INVERSE, LAB))
        per = [ev_l.cell(RESIDUAL, t).mean_rmse / ev_l.cell(BACKLASH_INVERSE, t).mean_rmse for t in ev_l.trajectories]
        verdict = (
            f"**the residual beats it by {(1 - r / b) * 100:.0f} %**"
            if r < b
            else f"**the residual does not beat its law** ({r / b:.2f}x)"
        )
        text = (
            f"Against its law ({backend}, lab regime): the residual policy {r:.3f} mm, its law alone "
            f"({BACKLASH_INVERSE}, the band identified on this robot) {b:.3f} mm, the lab Control-NODE "
            f"{p:.3f} mm; {verdict}, {value_range(per)}x per trajectory."
        )
        if OFFSET_INVERSE in ev_l.controllers:  # the law reading its frames through the model (notebook 03)
            o = ev_l.mean_over_trajectories(OFFSET_INVERSE)
            text += (
                f" The same law reading its frames through the model ({OFFSET_INVERSE}, notebook 03's offset "
                f"filter): {o:.3f} mm, {o / b:.2f}x the law"
            )
            if o < b:
                best = min((r, "the residual"), (p, "the lab Control-NODE"))
                verdict = (
                    f"**{best[1]} beats it by {(1 - best[0] / o) * 100:.0f} %**"
                    if best[0] < o
                    else f"**both policies lose to it** (the residual {r / o:.2f}x, the lab Control-NODE {p / o:.2f}x)"
                )
                text += f", the strongest classical row here; {verdict}."
            else:
                text += (
                    f": **on this robot it is weaker than the law**, which stays the strongest classical row (the "
                    f"residual {r / o:.2f}x it, the lab Control-NODE {p / o:.2f}x)."
                )
        texts.append(text)
    return texts, rows


def study_targets(
    evs: Mapping[str, Any],
    rmse: Mapping[float, float],
    steps: Mapping[str, Mapping[str, float]],
    *,
    tracker: Mapping[str, Any] | None = None,
    calibration=None,
    lab_rows: Sequence | None = None,
    residual_rows: Sequence | None = None,
) -> study.Targets:
    """Notebook 05's targets, each with its number: Table III's Control-NODE at or below the
    paper's real robot on every cell (first regime); the heaviest payload's helix RMSE at most
    1.5x the 0 g one; the lab loop under 100 ms a step for every row; on the twin (``tracker``
    and ``calibration`` given, both regimes run) the tracker median under 1 mm, the
    calibration's reprojection RMS under 0.5 px, and the lab regime separating the controllers
    (the best classical row 1.2x worse than in the paper regime, open loop 1.5x worse than
    the best classical on every trajectory); the lab Control-NODE's own targets (``lab_rows``
    of :func:`summaries`), whose names start with "lab Control-NODE"; and the same for the residual lab
    policy (``residual_rows``, :func:`target_rows`), named "lab Control-NODE (residual), ..." (notebook 05
    reports both policies' targets and stops on neither)."""
    targets = study.Targets()
    first = next(iter(evs))
    for n in evs[first].trajectories:
        pooled, paper = evs[first].cell("Control-NODE", n).pooled, study.PAPER_TABLE3[n]
        for i, a in enumerate(AXES):
            targets.at_most(f"{n}: RMSE {a} at most the paper's (mm)", pooled[f"rmse_{a}"], paper[i])
            targets.at_most(f"{n}: STD {a} at most the paper's (mm)", pooled[f"std_{a}"], paper[3 + i])
    payloads = list(rmse)
    targets.at_most(
        f"helix: {payloads[-1]} g RMSE at most 1.5x the 0 g (mm)", rmse[payloads[-1]], 1.5 * rmse[payloads[0]]
    )
    if "lab" in steps:
        slowest = max(steps["lab"], key=steps["lab"].get)
        targets.at_most(
            f"{TIMED_TARGET}: the slowest row's step ({slowest}) under 100 ms (ms)", steps["lab"][slowest], 100.0
        )
    if tracker is not None:
        targets.at_most("tracker median error (mm)", tracker["median"], 1.0)
    if calibration is not None:
        targets.at_most("calibration reprojection RMS (px)", calibration.reprojection_rms, 0.5)
    if tracker is not None and {"lab", "paper"} <= set(evs):
        lab_ev, paper_ev = evs["lab"], evs["paper"]
        best_lab = min((c for c in lab_ev.controllers if c in study.CLASSICAL), key=lab_ev.mean_over_trajectories)
        best_paper = min((c for c in paper_ev.controllers if c in study.CLASSICAL), key=paper_ev.mean_over_trajectories)
        b_lab, b_paper = lab_ev.mean_over_trajectories(best_lab), paper_ev.mean_over_trajectories(best_paper)
        targets.check(
            "lab best classical > 1.2x paper best classical", f"{b_lab:.3f} vs {b_paper:.3f} mm", b_lab > 1.2 * b_paper
        )
        for t in lab_ev.trajectories:
            ol, bc = lab_ev.cell(study.OPEN_LOOP, t).mean_rmse, lab_ev.cell(best_lab, t).mean_rmse
            targets.check(f"lab, {t}: open loop > 1.5x the best classical", f"{ol:.3f} vs {bc:.3f} mm", ol > 1.5 * bc)
    lim = study.LAB_POLICY_TARGETS
    for label, rows in (("lab Control-NODE", lab_rows), ("lab Control-NODE (residual)", residual_rows)):
        for t, unc, to_unc, to_comp, max_err in rows or ():
            targets.at_most(f"{label}, {t}: RMSE / best uncompensated ({unc})", to_unc, lim["to_uncompensated"])
            targets.at_most(f"{label}, {t}: RMSE / compensated", to_comp, lim["to_compensated"])
            targets.at_most(f"{label}, {t}: max error (mm)", max_err, lim["max_error_mm"])
    return targets


TWIN_SELECTION_SEED = 2000
"""The twin selection set's seed (calibration, then + 100 the classical rows' tuning, + 1 the
runs). Notebook 05 uses 0, 1 and 100. Not the lab selection set's 1000: from that seed's first
start, the tracker finds no marker for 1.1 s while a classical row settles (11 frames in a row,
against a 1 s timeout), and the safety layer stops the robot (as it should on a real one), which ends the
whole set; 2000 runs every row through."""


def twin_selection_set(
    spec,
    shape_node,
    checkpoints: Sequence[str | Path],
    *,
    seed: int = TWIN_SELECTION_SEED,
    n_runs: int = 5,
    period: float = 10.0,
    gains: Sequence[float] = study.GAINS,
    trajectories: Sequence[str] | None = None,
    start_s: float = 1.0,
    tip_filter: bool = False,
    inverse_gains: Sequence[float] | None = None,
    log=print,
) -> str:
    """Lab-policy checkpoints (``"shipped"``: the shipped lab policy) on the twin in the lab
    regime with the camera in the loop, as notebook 05's lab table runs the shipped one: the twin
    calibrated from its chessboard views, every run through the safety layer, the servo lag
    identified on the twin, the classical rows tuned on the simulated lab robot (on the helix),
    the trajectories at ``period``, from :data:`TWIN_SELECTION_SEED` by default, so nothing here
    is a table's run. Returns the markdown table of :func:`~tdcr_lib.experiments.control_study.tracking_target_row`
    per candidate and, last, for the two backlash-inverse rows
    (:data:`~tdcr_lib.experiments.control_study.INVERSE_ROWS`:
    the band identified on the twin by a reversal test, the gain tuned on the simulated robot; a
    residual candidate acts on that band), with the count of the 12 tracking targets met, and last the max
    error over the trajectories from ``start_s`` into the motion on (not a target: it tells the
    start of the motion, where the reference leaves rest at full speed, from an error along the
    curve). ``inverse_gains``: the backlash inverse's gain grid (default
    :data:`~tdcr_lib.experiments.control_study.INVERSE_GAINS`). ``tip_filter``: every robot, for every row alike, behind
    :class:`~tdcr_lib.robots.tip_filter.TipFilter` on ``shape_node`` (the tracker's near-face-on
    frames weighted down).
    ``python -m tdcr_lib lab-candidates --selection --twin [--tip-filter] [--twin-seed N]`` prints it."""
    from ..robots.hardware import SafetyLayer
    from ..robots.regime import Regime
    from ..robots.sim import TwinRobot, TwinScene, calibrate_twin
    from ..robots.tip_filter import TipFilter
    from .control_study import INVERSE_ROWS, tracking_target_head, tracking_target_row

    regime = Regime.lab()
    calibration = calibrate_twin(TwinScene(spec, seed=seed), seed=seed)

    def make_robot(payload=0.0, seed=seed, regime=regime, calibration=calibration):
        robot = TwinRobot(spec, payload, seed=seed, regime=regime, calibration=calibration)
        return SafetyLayer(TipFilter(robot, shape_node, latency=robot.regime.latency) if tip_filter else robot)

    evs, chosen, _, _ = run_table3(
        spec,
        shape_node,
        None,
        {"lab": regime},
        make_robot,
        calibration=calibration,
        trajectories=tuple(study.TRAJECTORY_NAMES) if trajectories is None else tuple(trajectories),
        n_points=int(round(period / regime.dt)),
        lab_period=period,
        gains=gains,
        n_runs=n_runs,
        seed=seed,
        close_robots=True,
        lab_checkpoints=checkpoints,
        backlash_inverse=True,
        inverse_gains=inverse_gains,
        log=log,
    )
    ev, table, gains_by = evs["lab"], [], chosen["lab"]
    start = int(round(start_s / regime.dt))
    for c in [*map(str, checkpoints), *INVERSE_ROWS]:
        cells, checks = tracking_target_row(ev, c)
        late = max(ev.cell(c, t).max_error_from(start) for t in ev.trajectories)
        label = f"{c}, K = {gains_by[c]:g}" if c in INVERSE_ROWS else c
        table.append([label, *cells, f"{sum(checks)} of {len(checks)}", f"{late:.2f}"])
    head = tracking_target_head(ev, period) + ["targets met", f"max after the first {start_s:g} s"]
    return markdown_table(head, table)
