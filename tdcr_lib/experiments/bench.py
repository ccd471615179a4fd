"""Benchmarks: ``python -m tdcr_lib bench`` writes ``figures/benchmarks.md``.

Each benchmark returns rows ``(name, measured, unit, target, met)``; the file records
the machine it ran on. Timings are the median of repeated runs after a warm-up (numba
compilation and first-call costs are reported separately, not hidden in the median).
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ..report import figures_dir, machine_info, markdown_table
from ..rods.prior import prior_closed_form
from ..rods.spec import RobotSpec
from ..rods.truth import truth_shape

__all__ = ["machine_info", "run_benchmarks", "BENCHMARKS"]


def _median_time(fn: Callable[[], object], repeats: int, inner: int = 1) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t0) / inner)
    return statistics.median(times)


def bench_truth(fast: bool) -> list[tuple]:
    spec = RobotSpec.paper(3)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    truth_shape(torch.from_numpy(spec.sample_actions(2, rng)), spec)  # compile / load cache
    first = time.perf_counter() - t0
    batch = 1000
    actions = torch.from_numpy(spec.sample_actions(batch, rng))
    rows = [("truth: first call (numba compile or cache load)", first * 1e3, "ms", "-", "-")]
    for payload in (0.0, 0.02):
        dt = _median_time(lambda: truth_shape(actions, spec, payload=payload), 2 if fast else 5)
        rate = batch / dt
        rows.append(
            (
                f"truth: 3-segment solves/s, batch {batch}, payload {payload * 1e3:g} g",
                rate,
                "1/s",
                ">= 1000",
                "yes" if rate >= 1000 else "NO",
            )
        )
    return rows


def bench_prior(fast: bool) -> list[tuple]:
    spec = RobotSpec.paper(3)
    rng = np.random.default_rng(0)
    rows = []
    for dtype in (torch.float64, torch.float32):
        for batch, target in ((1, 0.2), (256, 1.0)):
            actions = torch.from_numpy(spec.sample_actions(batch, rng)).to(dtype)
            with torch.no_grad():
                prior_closed_form(actions, spec)
                dt = _median_time(
                    lambda: prior_closed_form(actions, spec), 5 if fast else 21, inner=20 if fast else 100
                )
            name = f"prior closed form: 3 segments, batch {batch}, {str(dtype).replace('torch.', '')}"
            rows.append((name, dt * 1e3, "ms", f"< {target}", "yes" if dt * 1e3 < target else "NO"))
    return rows


def _step_ms(policy, obs, window, fast: bool) -> float:
    """A policy's median closed-loop step (ms) at ``obs``, ``window``, after a reset and one
    warm-up step (first calls compile or fill caches)."""
    policy.reset(obs)
    policy.act(obs, window)
    return _median_time(lambda: policy.act(obs, window), 51 if fast else 501) * 1e3


def _row(name: str, ms: float, target_ms: float | None) -> tuple:
    if target_ms is None:
        return (name, ms, "ms", "-", "-")
    return (name, ms, "ms", f"< {target_ms:g}", "yes" if ms < target_ms else "NO")


def bench_shape_node(fast: bool) -> list[tuple]:
    """Shape-NODE (3 segments, float32, the paper's 256@256 MLP): forward and training
    iteration at batch 256 per solver, batch 1 in torch and in the compiled engine, and
    the full training time recorded in the shipped checkpoints."""
    from ..learning.checkpoint import CheckpointError, load_checkpoint, pretrained_path
    from ..learning.shape_node import ShapeNODE

    spec = RobotSpec.paper(3)
    rng = np.random.default_rng(0)
    a256 = torch.from_numpy(spec.sample_actions(256, rng)).float()
    reps = 5 if fast else 15
    rows = []
    for solver in ("lie_euler", "fixed_adams", "rk4"):
        model = ShapeNODE(spec, solver=solver, seed=0)
        with torch.no_grad():  # trained-like weights: a random last layer (zero at init)
            model.layers[-1].weight.normal_(0.0, 0.01, generator=torch.Generator().manual_seed(0))
            model(a256)
            fwd = _median_time(lambda: model(a256), reps)
        opt = torch.optim.Adam(model.parameters(), 1e-3)
        goal = model(a256).points.detach() + 1e-3

        def step():
            loss = (model(a256).points - goal).norm(dim=-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

        step()
        it = _median_time(step, reps)
        n = model.evaluations_per_forward()
        rows.append(
            _row(
                f"Shape-NODE forward, batch 256, {solver} ({n} network evaluations)",
                fwd * 1e3,
                15.0 if solver == "lie_euler" else None,
            )
        )
        rows.append(
            _row(
                f"Shape-NODE training iteration, batch 256, {solver}", it * 1e3, 60.0 if solver == "lie_euler" else None
            )
        )
    model = ShapeNODE(spec, solver="lie_euler", seed=0)
    a1 = a256[:1]
    with torch.inference_mode():
        model(a1)
        b1 = _median_time(lambda: model(a1), 21 if fast else 101)
    rows.append(_row("Shape-NODE batch 1, torch (inference_mode), lie_euler", b1 * 1e3, 1.5))
    engine = model.inference_engine()
    t0 = time.perf_counter()
    engine(a1.double())
    first = time.perf_counter() - t0
    b1e = _median_time(lambda: engine(a1.double()), 51 if fast else 501)
    rows.append(("Shape-NODE engine: first call (numba compile or cache load)", first * 1e3, "ms", "-", "-"))
    rows.append(_row("Shape-NODE batch 1, compiled engine (numba, float64), lie_euler", b1e * 1e3, 1.5))
    total, found = 0.0, []
    for k in (1, 2, 3, 4):
        try:
            rec = load_checkpoint(pretrained_path("shape_node", k), "shape_node")
        except CheckpointError:
            continue
        total += rec["metrics"]["seconds_total"]
        found.append(k)
    if found:
        minutes = total / 60.0
        rows.append(
            (
                f"Shape-NODE full training, {rec['train_config']['iterations']} iterations, robots {found} "
                f"(recorded in data/models by `python -m tdcr_lib train`)",
                minutes,
                "min",
                "< 45",
                "yes" if minutes < 45 and len(found) == 4 else "NO",
            )
        )
    return rows


def bench_control_node(fast: bool) -> list[tuple]:
    """One closed-loop control step at batch 1 (the Shape-NODE engine's shape estimate,
    then the policy), and the policy's training time recorded in its shipped checkpoint."""
    from ..control.control_node import ControlNODE
    from ..learning.checkpoint import CheckpointError, load_checkpoint, pretrained_path
    from ..learning.shape_node import ShapeNODE
    from ..robots.robot import Observation

    spec = RobotSpec.paper(3)
    policy = ControlNODE(spec, seed=0)
    policy.shape_model = ShapeNODE(spec, solver="lie_euler", seed=0).inference_engine()
    q = torch.from_numpy(spec.sample_actions(1, np.random.default_rng(0)))
    obs = Observation(tip=torch.tensor([[0.03, 0.0, 0.12]], dtype=torch.float64), points=None, actions=q, time=0.0)
    goal = torch.tensor([[[0.031, 0.001, 0.12]]], dtype=torch.float64)
    policy.act(obs, goal)
    step = _median_time(lambda: policy.act(obs, goal), 51 if fast else 501)
    rows = [_row("Control-NODE control step, batch 1 (Shape-NODE engine + policy)", step * 1e3, 2.0)]
    try:
        rec = load_checkpoint(pretrained_path("control_node", 3), "control_node")
        m = rec["metrics"]
        rows.append(
            (
                f"Control-NODE training iteration, batch {rec['train_config']['batch_size']}, horizon "
                f"M = {rec['model_config']['horizon']} (recorded in data/models)",
                m["seconds_per_iteration"] * 1e3,
                "ms",
                "-",
                "-",
            )
        )
        minutes = m["seconds_total"] / 60
        rows.append(
            (
                f"Control-NODE full training, {rec['train_config']['iterations']} iterations (recorded)",
                minutes,
                "min",
                "< 30",
                "yes" if minutes < 30 else "NO",
            )
        )
    except CheckpointError:
        pass
    # the lab variant: the Shape-NODE engine, the prior's DLS steps for the preview, the policy
    from ..control.control_lab import lab_policy_config

    lab = ControlNODE(spec, lab_policy_config(), seed=0)
    lab.shape_model = policy.shape_model
    window = goal.expand(1, lab.config.horizon, 3).contiguous()
    lab.act(obs, window)
    step = _median_time(lambda: lab.act(obs, window), 51 if fast else 501)
    rows.append(
        _row(
            f"Control-NODE (lab) control step, batch 1, torch `act` (Shape-NODE engine, prior DLS steps for "
            f"{lab.config.horizon} preview targets, policy)",
            step * 1e3,
            1.0,
        )
    )
    # the same step compiled (the path for a rig's control loop): the Shape-NODE engine's arrays,
    # then the policy kernel with the prior's DLS steps; the first call compiles or loads the cache
    t0 = time.perf_counter()
    engine = lab.inference_engine(policy.shape_model)
    engine.act(obs, window)
    first = time.perf_counter() - t0
    step = _median_time(lambda: engine.act(obs, window), 51 if fast else 501)
    rows.append(
        (
            "Control-NODE (lab) engine: first call (numba compile or cache load)",
            first * 1e3,
            "ms",
            "-",
            "-",
        )
    )
    rows.append(
        _row(
            "Control-NODE (lab) control step, batch 1, compiled engine (`policy.inference_engine(shape_node)`: "
            "numba, float64; the same decision)",
            step * 1e3,
            1.0,
        )
    )
    # the residual lab policy: the backlash inverse (engine, central-difference Jacobian) then the policy
    from ..robots.regime import Regime

    res = ControlNODE(spec, lab_policy_config(base_law="backlash_inverse", rate=0.05), seed=0)
    res.attach(policy.shape_model, Regime.lab(), servo_tau=0.15, backlash=0.0002)
    rows.append(
        _row(
            "Control-NODE (lab, residual on the backlash inverse) control step, batch 1, torch `act` (the law on the "
            "Shape-NODE engine, Jacobian by central differences, then the policy)",
            _step_ms(res, obs, window, fast),
            1.0,
        )
    )
    # of which the law: its Jacobian is the Shape-NODE engine at 2 * 3n + 1 stencil points
    rows.append(
        (
            "of which its law alone (the backlash inverse, `JacobianPolicy.act`: the Shape-NODE engine at "
            f"{2 * spec.n_actions + 1} stencil points for the central-difference Jacobian, the solve)",
            _step_ms(res.law, obs, window, fast),
            "ms",
            "-",
            "-",
        )
    )
    # the same policy with its law on a fitted Jacobian (the shipped JacobianNet's architecture; the time
    # does not depend on the weights): torch act, its law alone, then the compiled engine with that law
    from ..learning.jacobian_net import JacobianNet

    net = JacobianNet(spec, seed=0)
    arch = "@".join(str(layer.out_features) for layer in net.layers[:-1])
    res.attach(policy.shape_model, Regime.lab(), servo_tau=0.15, backlash=0.0002, jacobian_net=net)
    rows.append(
        _row(
            f"Control-NODE (lab, residual) control step, batch 1, torch `act`, its law on a fitted Jacobian "
            f"(`attach(..., jacobian_net=)`: a {arch} JacobianNet in place of the {2 * spec.n_actions + 1} stencil "
            "points; as notebooks 03 and 05 run it)",
            _step_ms(res, obs, window, fast),
            1.0,
        )
    )
    rows.append(
        ("of which its law alone, on the fitted Jacobian", _step_ms(res.law, obs, window, fast), "ms", "-", "-")
    )
    rows.append(
        _row(
            "Control-NODE (lab, residual) control step, batch 1, compiled engine (`policy.inference_engine`) beside "
            "its law on the fitted Jacobian (torch): the tables' decision, for a rig's loop",
            _step_ms(res.inference_engine(policy.shape_model), obs, window, fast),
            1.0,
        )
    )
    try:
        rec = load_checkpoint(pretrained_path("control_node", 3, "lab_residual"), "control_node")
        m = rec["metrics"]
        rows.append(
            (
                f"Control-NODE (lab, residual) full training, {rec['train_config']['iterations']} iterations "
                "(recorded)",
                m["seconds_total"] / 60,
                "min",
                "< 45",
                "yes" if m["seconds_total"] / 60 < 45 else "NO",
            )
        )
    except CheckpointError:
        pass
    try:
        rec = load_checkpoint(pretrained_path("control_node", 3, "lab"), "control_node")
        m = rec["metrics"]
        rows.append(
            (
                f"Control-NODE (lab) training iteration, {rec['train_config']['batch_size']} episodes x "
                f"{rec['train_config']['rollout']} periods (recorded in data/models)",
                m["seconds_per_iteration"] * 1e3,
                "ms",
                "-",
                "-",
            )
        )
        minutes = m["seconds_total"] / 60
        rows.append(
            (
                f"Control-NODE (lab) full training, {rec['train_config']['iterations']} iterations (recorded)",
                minutes,
                "min",
                "< 45",
                "yes" if minutes < 45 else "NO",
            )
        )
    except CheckpointError:
        pass
    return rows


def bench_twin(fast: bool) -> list[tuple]:
    """The camera-in-the-loop step on the digital twin: render a 640x480 frame, track the
    marker, decide (shipped Control-NODE with the Shape-NODE engine), apply (truth solve and
    scene update); and its parts."""
    from ..control.tracking import reference_window
    from ..control.trajectories import circle
    from ..learning.checkpoint import CheckpointError
    from ..pretrained import load_pretrained
    from ..robots.hardware import SafetyLayer
    from ..robots.sim import TwinRobot

    spec = RobotSpec.paper(3)
    robot = TwinRobot(spec, seed=0)
    try:
        policy = load_pretrained("control_node", n_segments=3)
        policy.shape_model = load_pretrained("shape_node", n_segments=3).inference_engine()
    except CheckpointError:  # no shipped models: time an untrained policy (same cost)
        from ..control.control_node import ControlNODE
        from ..learning.shape_node import ShapeNODE

        policy = ControlNODE(spec, seed=0)
        policy.shape_model = ShapeNODE(spec, solver="lie_euler", seed=0).inference_engine()
    safe = SafetyLayer(robot)
    obs = safe.reset()
    ref = torch.as_tensor(circle(200))
    n = 40 if fast else 200
    frame = robot.scene.render()
    render = _median_time(robot.scene.render, 11 if fast else 51)
    detect = _median_time(lambda: robot.tracker.detect(frame), 11 if fast else 51)
    times = []
    for k in range(n):
        t0 = time.perf_counter()
        goal = reference_window(ref, k, policy.horizon).unsqueeze(0)
        actions = policy.act(obs, goal) if obs.tip is not None else obs.actions
        safe.apply(actions)
        obs = safe.measure()
        times.append(time.perf_counter() - t0)
    robot.close()
    step = float(np.median(times))
    return [
        _row("twin: render one 640x480 frame (tiny renderer, blur, noise)", render * 1e3, None),
        _row("twin: ArucoTracker.detect on that frame", detect * 1e3, None),
        (
            "twin: whole loop step (decide, apply, render, detect), circle",
            1.0 / step,
            "Hz",
            "> 30",
            "yes" if 1.0 / step > 30 else "NO",
        ),
    ]


def bench_twin_lab(fast: bool) -> list[tuple]:
    """The lab regime's camera-in-the-loop step on the twin (10 Hz loop, lagging servos, the
    calibrated camera): decide, apply, render, detect, for the slowest row of the tracking
    tables (the compensated Jacobian on the Shape-NODE) and the Control-NODE, each robot behind
    :class:`~tdcr_lib.robots.tip_filter.TipFilter` as notebook 05 runs it. Target: under the
    100 ms control period, so the loop holds 10 Hz."""
    from ..control.controllers import identify_servo_lag
    from ..control.tracking import reference_window
    from ..control.trajectories import circle
    from ..pretrained import load_pretrained
    from ..robots.hardware import SafetyLayer
    from ..robots.regime import Regime
    from ..robots.sim import TwinRobot, TwinScene, calibrate_twin
    from ..robots.tip_filter import TipFilter
    from .study import COMPENSATED, classical_controller

    spec, lab = RobotSpec.paper(3), Regime.lab()
    calib = calibrate_twin(TwinScene(spec, seed=0), seed=0)
    shape_node = load_pretrained("shape_node", n_segments=3)
    cnode = load_pretrained("control_node", n_segments=3)
    cnode.shape_model = shape_node.inference_engine()
    probe = TwinRobot(spec, regime=lab, calibration=calib)
    try:
        tau = identify_servo_lag(probe)["tau"]
    finally:
        probe.close()
    rows = []
    for label, policy in (
        (
            "compensated Jacobian (Shape-NODE)",
            classical_controller(COMPENSATED, spec, shape_node, gain=0.85, regime=lab, servo_tau=tau),
        ),
        ("Control-NODE", cnode),
    ):
        safe = SafetyLayer(
            TipFilter(TwinRobot(spec, regime=lab, seed=0, calibration=calib), shape_node, latency=lab.latency)
        )
        obs = safe.reset()
        policy.reset(obs)
        ref = torch.as_tensor(circle(100))
        times = []
        for k in range(40 if fast else 100):
            t0 = time.perf_counter()
            goal = reference_window(ref, k, policy.horizon).unsqueeze(0)
            actions = policy.act(obs, goal) if obs.tip is not None else safe.robot.actions
            safe.apply(actions)
            obs = safe.measure()
            times.append(time.perf_counter() - t0)
        safe.close()
        step = float(np.median(times)) * 1e3
        rows.append(
            (
                f"twin, lab regime: whole loop step (decide, apply, render, detect, tip filter), {label}",
                step,
                "ms",
                "< 100 (10 Hz)",
                "yes" if step < 100 else "NO",
            )
        )
    return rows


def bench_sweep(fast: bool) -> list[tuple]:
    """The sweep's parallel speed-up on this machine, on the study's two kinds of job: four
    Shape-NODE trainings (3 segments, seeds 0-3, the study's dataset and batch) and four lab
    policy trainings through the shipped Shape-NODE (seeds 0-3), run one after another in one
    process (torch's default threads), then through Ray two at a time with one thread each.
    Issue target: Ray at most 0.8x the sequential wall time. Needs Ray and an idle machine."""
    import shutil
    import tempfile

    from ..report import repo_root
    from .sweep import Job, ray_available, run_sweep

    if not ray_available():
        return [('sweep: Ray not installed (pip install -e ".[cluster]")', float("nan"), "-", "-", "-")]
    its, pits = (40, 4) if fast else (400, 40)
    shape = [
        Job(
            f"bench/shape_node_seed{s}_3seg",
            "shape",
            {
                "segments": 3,
                "model": "node",
                "seed": s,
                "iterations": its,
                "region": "full",
                **({"n_train": 512} if fast else {}),
            },
        )
        for s in range(4)
    ]
    policy = [
        Job(
            f"bench/control_node_lab_seed{s}_3seg",
            "policy",
            {"segments": 3, "seed": s, "iterations": pits},
            ("shape_node_3seg",),
        )
        for s in range(4)
    ]
    quiet = lambda s: None  # noqa: E731
    rows, walls = [], {}
    for backend in ("sequential", "ray"):
        with tempfile.TemporaryDirectory() as tmp:
            shutil.copy(repo_root() / "data" / "models" / "shape_node_3seg.pt", tmp)  # the policies' model
            t0 = time.perf_counter()
            report = run_sweep(
                shape + policy,
                models=tmp,
                backend=backend,
                parallel=2,
                threads=1,
                fast=False,
                progress=False,
                log=quiet,
            )
            walls[backend] = time.perf_counter() - t0
            if not report.ok:
                raise RuntimeError(f"sweep benchmark failed: {report.summary()}")
            job_s = {k: sum(v for n, v in report.seconds.items() if k in n) for k in ("shape_node", "control")}
        how = (
            "2 at a time, 1 thread each, Ray start included"
            if backend == "ray"
            else f"one after another, {torch.get_num_threads()} torch threads"
        )
        rows.append(
            (
                f"sweep: 4 Shape-NODE trainings x {its} iterations + 4 lab policies x {pits}, {backend} ({how}); "
                f"job time {job_s['shape_node']:.0f} s shape, {job_s['control']:.0f} s policy",
                walls[backend],
                "s",
                "-",
                "-",
            )
        )
    ratio = walls["ray"] / walls["sequential"]
    rows.append(("sweep: Ray wall time / sequential wall time", ratio, "x", "<= 0.8", "yes" if ratio <= 0.8 else "NO"))
    return rows


BENCHMARKS: dict[str, Callable[[bool], list[tuple]]] = {
    "truth": bench_truth,
    "prior": bench_prior,
    "shape_node": bench_shape_node,
    "control_node": bench_control_node,
    "twin": bench_twin,
    "twin_lab": bench_twin_lab,
    "sweep": bench_sweep,
}


def run_benchmarks(fast: bool = False, only: list[str] | None = None, out: Path | None = None, log=print) -> Path:
    """Run the benchmarks (all, or those named in ``only``) and write the Markdown file."""
    names = only or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; known: {list(BENCHMARKS)}")
    path = Path(out) if out else figures_dir() / "benchmarks.md"
    store = path.with_suffix(".json")
    try:
        runs = json.loads(store.read_text()) if store.is_file() else {}
    except (OSError, ValueError):
        runs = {}
    info = machine_info()
    for name in names:
        log(f"bench {name} ...")
        rows = []
        for row in BENCHMARKS[name](fast):
            log(f"  {row[0]}: {row[1]:.4g} {row[2]} (target {row[3]}, met: {row[4]})")
            rows.append([row[0], float(row[1]), row[2], row[3], row[4]])
        runs[name] = {"machine": info, "fast": bool(fast), "rows": rows}
    path.parent.mkdir(parents=True, exist_ok=True)
    store.write_text(json.dumps(runs, indent=1, sort_keys=True))
    text = [
        "# Benchmarks\n",
        "Written by `python -m tdcr_lib bench` (`--only NAME` re-runs one benchmark and keeps the others' "
        "last results, kept in `benchmarks.json`). Each section names the machine and commit it ran on.\n",
    ]
    for name in BENCHMARKS:
        if name not in runs:
            continue
        run = runs[name]
        text.append(f"## {name}" + (" (--fast: fewer repeats)" if run.get("fast") else "") + "\n")
        text.append("Machine: " + "; ".join(f"{k} {v}" for k, v in run["machine"].items()) + ".\n")
        text.append(markdown_table(["benchmark", "measured", "unit", "target", "met"], run["rows"]))
    path.write_text("\n".join(text))
    log(f"wrote {path}")
    return path
