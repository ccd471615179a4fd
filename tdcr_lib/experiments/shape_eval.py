"""The experiments of notebook 02 (the Shape-NODE, Table I), so that the notebook reads as the
study: the initialisation check (untrained = the prior), the masked against the normalised
integration, the demonstration training beside the plain neural ODE, Table I over the shipped
1-4 segment models, and what each ODE solver costs and buys.

Each function returns numbers and markdown; the notebook shows them, asserts its targets and
writes its section. Lengths in the tables are millimetres.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..learning.checkpoint import weights_sha256
from ..learning.data import load_dataset
from ..learning.shape_node import SOLVERS, ShapeNODE
from ..learning.shape_training import ShapeTrainConfig, predict, shape_errors, study_dataset, train_shape_node
from ..report import markdown_table, repo_root, write_csv
from ..rods.prior import prior_shape
from ..rods.spec import RobotSpec

__all__ = [
    "PAPER_TABLE1",
    "ROBOTS",
    "MODELS",
    "initial_gap",
    "masking_comparison",
    "train_demo",
    "compare_to_shipped",
    "table1",
    "table1_markdown",
    "write_shape_tables",
    "solver_study",
    "prior_ratio",
]

PAPER_TABLE1: dict[int, tuple[float, ...]] = {
    1: (0.539, 0.545, 0.290, 0.538, 0.547, 0.290),
    2: (0.314, 0.349, 0.357, 0.314, 0.347, 0.357),
    3: (1.101, 1.169, 0.981, 1.093, 1.168, 0.972),
    4: (1.917, 2.161, 2.094, 1.913, 2.160, 2.094),
}
"""The paper's Table I (mm): RMSE x, y, z, then STD x, y, z, per number of segments."""
ROBOTS = (1, 2, 3, 4)
MODELS = ("Shape-NODE", "prior only", "plain NODE")
AXES = ("x", "y", "z")
_KEYS = (
    "rmse_x",
    "rmse_y",
    "rmse_z",
    "std_x",
    "std_y",
    "std_z",
    "tip_rmse_x",
    "tip_rmse_y",
    "tip_rmse_z",
    "mean_dist",
    "max_dist",
    "tip_dist",
)


def initial_gap(spec: RobotSpec, n: int, seed: int) -> tuple[str, dict[str, float]]:
    """The untrained Shape-NODE with each solver against the prior's closed form on ``n``
    random actions (float64): markdown and the largest gap (m) per solver."""
    a = torch.from_numpy(spec.sample_actions(n, np.random.default_rng(seed)))
    closed = prior_shape(a, spec)
    rows, gaps = [], {}
    for solver in SOLVERS:
        model = ShapeNODE(spec, solver=solver, dtype=torch.float64)
        with torch.no_grad():
            pts = model(a).points
        gap = (pts - closed.points).norm(dim=-1)
        gaps[solver] = float(gap.max())
        n_eval = model.evaluations_per_forward()
        rows.append(
            [solver, "adaptive" if n_eval is None else str(n_eval), float(gap.max() * 1e6), float(gap.mean() * 1e6)]
        )
    header = [
        "solver (10 steps/segment)",
        f"network evaluations ({spec.n_segments} seg)",
        "max gap to closed form (µm)",
        "mean gap (µm)",
    ]
    return markdown_table(header, rows), gaps


def masking_comparison(spec: RobotSpec, n: int, seed: int) -> str:
    """The paper's masked integration in ``s`` (RK4, step ``spec.ds``) against the Shape-NODE's
    normalised arc length (RK4, 10 steps per segment), both on the prior, batch ``n``:
    markdown with the steps, the gap to the closed form and the time."""
    a = torch.from_numpy(spec.sample_actions(n, np.random.default_rng(seed)))
    ref = prior_shape(a, spec)
    masked = prior_shape(a, spec, method="ode", step=spec.ds)  # the paper's scheme, RK4
    t0 = time.perf_counter()
    prior_shape(a, spec, method="ode", step=spec.ds)
    t_mask = time.perf_counter() - t0
    rk4 = ShapeNODE(spec, solver="rk4", dtype=torch.float64)
    with torch.no_grad():
        t0 = time.perf_counter()
        norm = rk4(a)
        t_norm = time.perf_counter() - t0
    k = spec.n_segments
    longest = float(a.reshape(n, k, 3)[..., 0].max() + spec.l0)
    per = 10  # the Shape-NODE's steps per segment: its 11 sample points are grid points
    return markdown_table(
        [f"scheme (RK4, batch {n}, {k} segments)", "steps per segment", "max gap to closed form (µm)", "time (ms)"],
        [
            [
                "masked in s, step 5 mm, grid holds every sample's points (paper)",
                f"{int(np.ceil(longest / spec.ds))} uniform + {n * per} sample points",
                float((masked.points - ref.points).norm(dim=-1).max() * 1e6),
                t_mask * 1e3,
            ],
            [
                "normalised arc length sigma (Shape-NODE)",
                str(per),
                float((norm.points - ref.points).norm(dim=-1).max() * 1e6),
                t_norm * 1e3,
            ],
        ],
    )


def train_demo(segments: int, n_train: int, iterations: int, eval_every: int, seed: int, log=print) -> dict[str, Any]:
    """The demonstration: the Shape-NODE (``prior``) and the plain neural ODE (``plain``,
    the same network and budget, no prior) trained on the study's data for ``segments``
    (``n_train`` training shapes plus 1,000 validation and 50 test). Returns ``runs``
    (variant -> (model, history)) and ``prior_mm``, the prior alone on the same test split."""
    ds = study_dataset(segments, n_train + 1050)
    cfg = ShapeTrainConfig(iterations=iterations, eval_every=eval_every, seed=seed)
    runs = {}
    for variant in ("prior", "plain"):
        c = cfg if variant == "prior" else replace(cfg, model=replace(cfg.model, prior=False))
        model, hist = train_shape_node(ds.spec, ds, c)
        runs[variant] = (model, hist)
        log(
            f"{variant:5s}: {hist['seconds_per_iteration'] * 1e3:.1f} ms/iteration, "
            f"test mean point distance {hist['test_metrics']['mean_dist']:.3f} mm"
        )
    split = runs["prior"][1]["split"]
    prior_mm = shape_errors(prior_shape(ds.actions_tensor(split["test"]), ds.spec), ds.shape(split["test"]))[
        "mean_dist"
    ]
    log(f"prior alone: test mean point distance {prior_mm:.3f} mm")
    return {
        "runs": runs,
        "prior_mm": prior_mm,
        "n_train": len(split["train"]),
        "segments": segments,
        "iterations": iterations,
    }


def compare_to_shipped(demo: Mapping[str, Any], shipped) -> str:
    """How the demonstration run compares with the shipped model of its robot: the shipped
    model's recipe and test error, and (when the budgets agree) whether the weights are
    bit-identical (sha256), with the thread counts of both runs."""
    meta = shipped.checkpoint_metadata
    model, hist = demo["runs"]["prior"]
    iterations = demo["iterations"]
    lines = [
        f"shipped {demo['segments']}-segment model: {meta['train_config']['iterations']} iterations, commit "
        f"{meta['git_commit'][:12]}, trained {meta['created']} on {meta['machine']['cpu']} "
        f"({meta['machine']['torch threads']} threads) in {meta['metrics']['seconds_total'] / 60:.1f} min; "
        f"test mean point distance {meta['metrics']['test']['mean_dist']:.3f} mm",
        f"this run: {iterations} iterations, {hist['test_metrics']['mean_dist']:.3f} mm",
    ]
    if iterations == meta["train_config"]["iterations"]:  # the shipped recipe: the same weights?
        same = weights_sha256(model.state_dict()) == meta["weights_sha256"]
        lines.append(
            f"this run's weights are {'bit-identical to' if same else 'NOT the same as'} the shipped model's "
            f"(sha256); torch threads here {torch.get_num_threads()}, when it was trained "
            f"{int(meta['machine']['torch threads'])}"
        )
    return "\n".join(lines)


def table1(data_dir: str | Path | None = None) -> tuple[dict, dict, dict]:
    """The shipped Shape-NODE, plain NODE and the prior alone on the 50 held-out shapes per
    robot (``data/eval/shape_test_{k}seg.npz``). Returns ``(results, tests, models)``:
    ``results[(k, model name)]`` the :func:`~tdcr_lib.rods.shape.shape_errors` (mm),
    ``tests[k]`` the test sets and ``models[k]`` the shipped Shape-NODEs."""
    from ..pretrained import load_pretrained

    data_dir = Path(data_dir) if data_dir else repo_root() / "data"
    results, tests, models = {}, {}, {}
    for k in ROBOTS:
        test = load_dataset(data_dir / "eval" / f"shape_test_{k}seg.npz", RobotSpec.paper(k))
        tests[k] = test
        truth = test.shape()
        a = test.actions_tensor(dtype=torch.float32)
        models[k] = load_pretrained("shape_node", n_segments=k)
        results[(k, "Shape-NODE")] = shape_errors(predict(models[k], a), truth)
        results[(k, "plain NODE")] = shape_errors(
            predict(load_pretrained("shape_node", n_segments=k, variant="plain"), a), truth
        )
        results[(k, "prior only")] = shape_errors(prior_shape(test.actions_tensor(), test.spec), truth)
    return results, tests, models


def table1_markdown(results: Mapping) -> tuple[str, str]:
    """Table I (the Shape-NODE beside the paper's numbers) and the comparison of the
    Shape-NODE with the prior alone and the plain NODE, as markdown."""
    t1 = markdown_table(
        ["robot", "RMSE x̃", "ỹ", "z̃", "STD x̃", "ỹ", "z̃", "paper RMSE x̃", "ỹ", "z̃", "paper STD x̃", "ỹ", "z̃"],
        [
            [f"{k} segment" + ("s" if k > 1 else "")]
            + [results[(k, "Shape-NODE")][f"rmse_{ax}"] for ax in AXES]
            + [results[(k, "Shape-NODE")][f"std_{ax}"] for ax in AXES]
            + list(PAPER_TABLE1[k])
            for k in ROBOTS
        ],
        digits=4,
    )
    compare = markdown_table(
        ["robot", "model", "RMSE x̃", "ỹ", "z̃", "tip RMSE x̃", "ỹ", "z̃", "mean point dist.", "max point dist."],
        [
            [f"{k}", name]
            + [results[(k, name)][f"rmse_{ax}"] for ax in AXES]
            + [results[(k, name)][f"tip_rmse_{ax}"] for ax in AXES]
            + [results[(k, name)]["mean_dist"], results[(k, name)]["max_dist"]]
            for k in ROBOTS
            for name in MODELS
        ],
        digits=4,
    )
    return t1, compare


def write_shape_tables(results: Mapping, folder: str | Path) -> tuple[str, str]:
    """``table_shape_prediction.{csv,md}`` in ``folder``; returns :func:`table1_markdown`."""
    folder = Path(folder)
    t1, compare = table1_markdown(results)
    rows = [[k, name, *(float(r[key]) for key in _KEYS), r["n_shapes"]] for (k, name), r in results.items()]
    write_csv(
        folder / "table_shape_prediction.csv",
        ["segments", "model", *(f"{key}_mm" for key in _KEYS), "n_shapes"],
        rows,
    )
    (folder / "table_shape_prediction.md").write_text(
        "# Table I: shape prediction, 50 held-out shapes per robot (mm)\n\n"
        + t1
        + "\n## Against the prior alone and the plain neural ODE\n\n"
        + compare
    )
    return t1, compare


def prior_ratio(results: Mapping) -> dict[int, float]:
    """Per robot, the mean over axes of RMSE(prior alone) / RMSE(Shape-NODE)."""
    return {
        k: float(
            np.mean(
                [results[(k, "prior only")][f"rmse_{ax}"] / results[(k, "Shape-NODE")][f"rmse_{ax}"] for ax in AXES]
            )
        )
        for k in ROBOTS
    }


def solver_study(test, seed: int, repeats: int, batch: int = 256) -> str:
    """The shipped 3-segment weights (trained through ``lie_euler``, 10 steps/segment) evaluated
    with other solvers and step counts (float64, so that dopri5's tolerances mean something):
    the error on ``test`` and the median forward time at ``batch`` over ``repeats``, markdown."""
    from ..pretrained import load_pretrained

    spec = test.spec
    a_test = test.actions_tensor()
    a_time = torch.from_numpy(spec.sample_actions(batch, np.random.default_rng(seed)))
    rows = []
    for solver, steps in (("lie_euler", 10), ("lie_euler", 40), ("fixed_adams", 10), ("rk4", 10), ("dopri5", 10)):
        m = load_pretrained(
            "shape_node", n_segments=spec.n_segments, solver=solver, steps_per_segment=steps, dtype=torch.float64
        )
        r = shape_errors(predict(m, a_test), test.shape())
        with torch.no_grad():
            m(a_time)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                m(a_time)
                times.append(time.perf_counter() - t0)
        n = m.evaluations_per_forward()
        rows.append(
            [
                f"{solver}, {steps} steps/segment" + (" (trained)" if (solver, steps) == ("lie_euler", 10) else ""),
                "adaptive" if n is None else str(n),
                r["rmse_x"],
                r["rmse_y"],
                r["rmse_z"],
                r["mean_dist"],
                float(np.median(times) * 1e3),
            ]
        )
    return markdown_table(
        [
            "solver",
            "network evaluations",
            "RMSE x̃",
            "ỹ",
            "z̃",
            "mean point dist.",
            f"forward, batch {batch}, float64 (ms)",
        ],
        rows,
        digits=4,
    )
