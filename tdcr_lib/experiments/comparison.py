"""The comparison study (paper §V, notebook 06): the Shape-NODE against the plain neural
ODE, an end-to-end MLP and a recurrent model, as shape models and as the model a policy is
trained through, in and out of distribution, over seeds.

The paper compares its closed loop (2.653 +- 1.737 mm on the square) with a plain neural
ODE (3.052 +- 1.078), an RNN (4.653 +- 1.836), an end-to-end model (6.595 +- 2.058) and an
open-loop Jacobian (9.265 +- 1.063) and gives no protocol. Ours
(:func:`tdcr_lib.experiments.sweep.comparison_jobs` trains every model; this module scores them):

* **Shape models** -- every model trained by :func:`~tdcr_lib.learning.shape_training.train_shape_node`
  on the same dataset (20k truth shapes, seed 2026), split, loss (mean point distance) and
  iteration budget (:data:`~tdcr_lib.experiments.sweep.STUDY_SHAPE_ITERATIONS`), seeds 0-2 (weights and
  batch order; the split is fixed, so every model meets the same test shapes). Scored by
  the **point RMSE** (mm): the root mean square of the Euclidean error over every backbone
  point but the base.

  - *in distribution*: the held-out test split (``data/eval/shape_test_<n>seg.npz``);
  - *(a) outside the training region*: models trained on the inner 70 % of the action box
    (the samples whose normalised action radius is within the 70th percentile,
    ``train_region=0.7``), scored on a fresh set (:func:`evaluation_sets`) split at that
    radius into its inner part and the **outer ring**; the ratio outer / inner is the growth;
  - *(b) payloads*: the full-box models (trained at 0 g) on 10 and 20 g tip payloads, with
    the same actions at 0 g as the reference; ratio = error at 20 g / error at 0 g.

* **Policies** -- a lab Control-NODE trained MPC-style through each 3-segment shape model at
  the shipped budget (the lab recipe of notebook 03, :data:`~tdcr_lib.experiments.sweep.POLICY_ITERATIONS`
  iterations through the model at :data:`~tdcr_lib.experiments.sweep.TRACKING_SHAPE_ITERATIONS`), the
  policy seed that of its model; and the paper's open-loop ``J+ dx_ref`` on each model. Run
  on the truth robot in the lab and the paper regime, 5 runs from random starts shared by
  every controller, on the four tracking trajectories and *(c)* two none was evaluated on
  before (:data:`~tdcr_lib.control.trajectories.UNSEEN`). Beside them, in the same loop: the
  compensated Jacobian on the shipped Shape-NODE (the strongest classical baseline of
  notebook 03) and the shipped lab policy (its full budget).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from ..learning.checkpoint import CheckpointError, load_checkpoint
from ..learning.data import DatasetError, ShapeDataset, load_dataset, make_dataset
from ..learning.shape_training import action_radius, predict
from ..pretrained import model_from_checkpoint
from ..report import repo_root, write_csv
from ..rods.spec import RobotSpec
from .sweep import STUDY_MODELS, STUDY_SEEDS, policy_job_name, shape_job_name

__all__ = [
    "PAPER_SQUARE",
    "MODEL_NAMES",
    "PAPER_ROW",
    "point_rmse",
    "evaluation_sets",
    "load_study_model",
    "load_study_policy",
    "shape_study",
    "summarise",
    "shape_tables",
    "rows_csv",
    "policy_controllers",
    "seed_table",
    "tracking_rows",
    "PAPER_ORDER",
]

PAPER_SQUARE = {
    "node": (2.653, 1.737),
    "plain": (3.052, 1.078),
    "rnn": (4.653, 1.836),
    "mlp": (6.595, 2.058),
    "open_loop": (9.265, 1.063),
}
"""The paper's §V on the square (mm, mean +- std; single runs, no protocol given): its closed
loop, the neural ODE, the RNN, the end-to-end model and the open-loop Jacobian."""
PAPER_ORDER = ("node", "plain", "rnn", "mlp", "open_loop")
"""The paper's ordering, best first: closed loop < neural ODE < RNN < end-to-end < open loop."""
MODEL_NAMES = {"node": "Shape-NODE", "plain": "plain NODE", "mlp": "end-to-end MLP", "rnn": "RNN (GRU)"}
PAPER_ROW = {
    "node": "closed loop (Shape-NODE)",
    "plain": "neural ODE",
    "rnn": "RNN",
    "mlp": "end-to-end",
    "open_loop": "open-loop Jacobian",
}

REGION_SEED, PAYLOAD_SEED = 2027, 2028


def point_rmse(pred: torch.Tensor, truth: torch.Tensor) -> float:
    """Root mean square Euclidean error (mm) over every backbone point but the base:
    ``pred``, ``truth`` ``(B, N, 3)`` in m."""
    err = (pred.detach().double().cpu() - truth.detach().double().cpu())[:, 1:]
    return float(err.pow(2).sum(-1).mean().sqrt()) * 1e3


def _set(path: Path, spec: RobotSpec, n: int, seed: int, payload: float, progress: bool) -> ShapeDataset:
    if path.is_file():
        try:
            ds = load_dataset(path, spec)
            if len(ds) == n and ds.metadata.get("seed") == seed and ds.metadata.get("payload") == payload:
                return ds
        except DatasetError:
            pass  # damaged: made again from its seed below
    ds = make_dataset(spec, n, seed=seed, payload=payload, progress=progress)
    ds.metadata.update(source=f"comparison study evaluation set (seed {seed}, {payload * 1e3:g} g)")
    ds.save(path)
    return ds


def evaluation_sets(
    *,
    folder: str | Path | None = None,
    n_region: int = 400,
    n_payload: int = 100,
    segments: Iterable[int] = (3, 4),
    progress: bool = False,
) -> dict[str, ShapeDataset]:
    """The study's out-of-distribution sets, made from their seeds when missing or damaged
    and kept in ``data/generated/eval`` (not shipped: the 1000 solves take about 2 s):
    ``region_3seg`` (uniform in the box, split at the inner region's radius when scored) and
    ``payload_<g>g_<n>seg`` for 0, 10, 20 g (the same actions at every mass)."""
    folder = Path(folder) if folder is not None else repo_root() / "data" / "generated" / "eval"
    region = _set(folder / "comparison_region_3seg.npz", RobotSpec.paper(3), n_region, REGION_SEED, 0.0, progress)
    if "radius_limit" not in region.metadata:
        region.metadata["radius_limit"] = region_radius_limit()
        region.save(folder / "comparison_region_3seg.npz")
    out = {"region_3seg": region}
    for k in segments:
        for g in (0, 10, 20):
            out[f"payload_{g}g_{k}seg"] = _set(
                folder / f"comparison_payload_{g}g_{k}seg.npz",
                RobotSpec.paper(k),
                n_payload,
                PAYLOAD_SEED,
                g * 1e-3,
                progress,
            )
    return out


def _models_dir(models: str | Path | None) -> Path:
    return Path(models) if models is not None else repo_root() / "data" / "models"


def load_study_model(
    model: str,
    segments: int,
    seed: int = 0,
    region: str = "full",
    *,
    budget: str = "study",
    models: str | Path | None = None,
):
    """A shape model of the study (:func:`~tdcr_lib.experiments.sweep.shape_job_name`); the shipped
    file at ``budget="paper"`` (seed 0, full box)."""
    path = _models_dir(models) / f"{shape_job_name(model, segments, seed, region, budget)}.pt"
    if not path.is_file():
        raise CheckpointError(f"{path}: missing; make it with `python -m tdcr_lib sweep`")
    return model_from_checkpoint(load_checkpoint(path, "shape_node"), path=path)


def load_study_policy(model: str, seed: int = 0, *, models: str | Path | None = None, shape_model=None):
    """The lab policy trained through ``model`` (seed ``seed``; 3000 iterations through the
    10k-iteration 3-segment model, :func:`~tdcr_lib.experiments.sweep.policy_job_name`), with
    ``shape_model`` (default: the model it was trained through) set for acting."""
    path = _models_dir(models) / f"{policy_job_name(model, seed, 3)}.pt"
    if not path.is_file():
        raise CheckpointError(f"{path}: missing; make it with `python -m tdcr_lib sweep`")
    policy = model_from_checkpoint(load_checkpoint(path, "control_node"), path=path)
    policy.shape_model = (
        shape_model if shape_model is not None else load_study_model(model, 3, seed, budget="paper", models=models)
    )
    return policy


def _score(model, ds: ShapeDataset, index=slice(None)) -> float:
    dtype = next(model.parameters()).dtype
    pred = predict(model, ds.actions_tensor(index, dtype=dtype))
    return point_rmse(pred.points, torch.as_tensor(ds.points[index]))


def shape_study(
    *,
    models: Iterable[str] = STUDY_MODELS,
    seeds: Iterable[int] = STUDY_SEEDS,
    segments: Iterable[int] = (3, 4),
    budget: str = "study",
    sets: Mapping[str, ShapeDataset] | None = None,
    model_dir: str | Path | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Every shape model's point RMSE (mm) in every setting: a row per (model, robot, seed,
    setting) with ``rmse_mm``. Settings: ``test`` (in distribution), ``payload_0g`` /
    ``payload_10g`` / ``payload_20g`` (full-box models), and on 3 segments ``inner`` /
    ``outer`` (the inner-region models) and ``outer_full`` (the full-box models on the
    outer ring, for reference)."""
    sets = dict(sets) if sets is not None else evaluation_sets(segments=segments)
    models, seeds, segments = list(models), list(seeds), list(segments)
    tests = {
        k: load_dataset(repo_root() / "data" / "eval" / f"shape_test_{k}seg.npz", RobotSpec.paper(k)) for k in segments
    }
    rows: list[dict[str, Any]] = []
    total = len(models) * len(seeds) * (len(segments) + (3 in segments))
    bar = tqdm(total=total, desc="shape models", disable=not progress, leave=False)
    for model in models:
        for seed in seeds:
            for k in segments:
                net = load_study_model(model, k, seed, budget=budget, models=model_dir)

                def row(setting, v, model=model, k=k, seed=seed):
                    rows.append({"model": model, "segments": k, "seed": seed, "setting": setting, "rmse_mm": v})

                row("test", _score(net, tests[k]))
                for g in (0, 10, 20):
                    row(f"payload_{g}g", _score(net, sets[f"payload_{g}g_{k}seg"]))
                if k == 3:
                    inner_net = load_study_model(model, 3, seed, "inner", budget=budget, models=model_dir)
                    region = sets["region_3seg"]
                    limit = float(inner_net.checkpoint_metadata["train_config"]["train_region"])
                    radius_limit = _radius_limit(inner_net, region)
                    radius = action_radius(region.actions, region.spec)
                    inside = np.flatnonzero(radius <= radius_limit)
                    outside = np.flatnonzero(radius > radius_limit)
                    row("inner", _score(inner_net, region, inside))
                    row("outer", _score(inner_net, region, outside))
                    row("outer_full", _score(net, region, outside))
                    rows[-1]["train_region"] = limit
                    bar.update()
                bar.update()
    bar.close()
    return rows


def region_radius_limit(quantile: float = 0.7, n_train: int = 20_000) -> float:
    """The action radius bounding the inner region: the ``quantile`` of the radii of the
    3-segment study dataset's training split, as ``train_shape_node(train_region=quantile)``
    computes it (the dataset is made from its seed when it is not in ``data/generated``)."""
    from ..learning.shape_training import ShapeTrainConfig, region_split, split_indices, study_dataset

    cfg = ShapeTrainConfig()
    ds = study_dataset(3, n_train + cfg.n_val + cfg.n_test, progress=False)
    return float(region_split(ds, split_indices(len(ds), cfg), quantile)["radius_limit"])


def _radius_limit(model, region: ShapeDataset) -> float:
    """The radius bounding an inner-region model's training samples: recorded in its
    checkpoint (newer ones) or in the region set's metadata; the two must agree."""
    rec = model.checkpoint_metadata.get("dataset", {}).get("radius_limit")
    meta = region.metadata.get("radius_limit")
    if rec is not None and meta is not None and abs(float(rec) - float(meta)) > 1e-9:
        raise ValueError(f"the inner model was trained to radius {rec}, the region set says {meta}")
    if rec is None and meta is None:
        raise DatasetError("neither the inner-region checkpoint nor the region set records the radius limit")
    return float(rec if rec is not None else meta)


def summarise(
    rows: list[dict[str, Any]], key=("model", "segments", "setting")
) -> dict[tuple, tuple[float, float, int]]:
    """``(mean, std, n)`` of ``rmse_mm`` over seeds per ``key``."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in key), []).append(r["rmse_mm"])
    return {k: (float(np.mean(v)), float(np.std(v)), len(v)) for k, v in groups.items()}


def _pm(v: tuple[float, float, int] | None, digits: int = 3) -> str:
    return "—" if v is None else f"{v[0]:.{digits}f} ± {v[1]:.{digits}f}"


def _ratio(rows, model, k, num, den, *, diff: bool = False) -> tuple[float, float, int] | None:
    """Mean +- std over seeds of the per-seed ratio ``num / den`` (``diff``: the difference, mm)."""
    by = {(r["seed"], r["setting"]): r["rmse_mm"] for r in rows if r["model"] == model and r["segments"] == k}
    seeds = sorted({s for s, _ in by if (s, num) in by and (s, den) in by})
    vals = [by[(s, num)] - by[(s, den)] if diff else by[(s, num)] / by[(s, den)] for s in seeds]
    return (float(np.mean(vals)), float(np.std(vals)), len(vals)) if vals else None


growth = _ratio


def shape_tables(
    rows: list[dict[str, Any]], shipped: Mapping[tuple[str, int], Sequence[float]] | None = None
) -> tuple[str, str]:
    """Markdown: the in-distribution table (point RMSE, mean +- std over seeds, per robot;
    ``shipped`` adds the 10k-iteration models' column per ``(model, segments)``: a value per
    trained seed, mean +- std where there are several) and the out-of-distribution table (the
    errors and their growth ratios)."""
    s = summarise(rows)
    models = list(dict.fromkeys(r["model"] for r in rows))
    segs = sorted({r["segments"] for r in rows})
    n_seeds = max(v[2] for v in s.values())
    head = ["shape model", *(f"{k} seg (study budget, {n_seeds} seeds)" for k in segs)]
    if shipped:
        for k in segs:
            n = max((len(v) for (_, kk), v in shipped.items() if kk == k), default=0)
            head.append(f"{k} seg (10k, {n} seeds)" if n > 1 else f"{k} seg (10k, seed 0)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best = {k: min(models, key=lambda m: s[(m, k, "test")][0]) for k in segs}
    for m in models:
        cells = [(f"**{_pm(s[(m, k, 'test')])}**" if best[k] == m else _pm(s[(m, k, "test")])) for k in segs]
        if shipped:
            for k in segs:
                v = shipped.get((m, k))
                if not v:
                    cells.append("—")
                else:
                    cells.append(f"{v[0]:.3f}" if len(v) == 1 else _pm((float(np.mean(v)), float(np.std(v)), len(v))))
        lines.append(f"| {MODEL_NAMES[m]} | " + " | ".join(cells) + " |")
    id_table = "\n".join(lines) + "\n"
    head = [
        "shape model",
        "inner (trained region)",
        "outer ring",
        "growth outer / inner",
        "growth outer − inner",
        "full-box model, outer ring",
    ]
    for k in segs:
        head += [f"{k} seg 0 g", f"{k} seg 20 g", f"{k} seg growth 20 g / 0 g"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in models:
        cells = [
            _pm(s.get((m, 3, "inner"))),
            _pm(s.get((m, 3, "outer"))),
            _pm(_ratio(rows, m, 3, "outer", "inner"), 2),
            _pm(_ratio(rows, m, 3, "outer", "inner", diff=True)),
            _pm(s.get((m, 3, "outer_full"))),
        ]
        for k in segs:
            cells += [
                _pm(s.get((m, k, "payload_0g"))),
                _pm(s.get((m, k, "payload_20g"))),
                _pm(_ratio(rows, m, k, "payload_20g", "payload_0g"), 2),
            ]
        lines.append(f"| {MODEL_NAMES[m]} | " + " | ".join(cells) + " |")
    return id_table, "\n".join(lines) + "\n"


def rows_csv(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """Every row of :func:`shape_study` or :func:`tracking_rows` as CSV (one line per row)."""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    return write_csv(path, cols, [[r.get(c, "") for c in cols] for r in rows])


# ---------------------------------------------------------------------------- policies
def policy_controllers(
    seed: int,
    *,
    regime,
    models: Iterable[str] = STUDY_MODELS,
    model_dir: str | Path | None = None,
    servo_tau: float | None = None,
) -> dict[str, object]:
    """For one seed: the policy through each 10k-iteration 3-segment shape model (``Control-NODE
    via <model>``) and the paper's open-loop ``J+ dx_ref`` on the same model (``open-loop J+
    (<model>)``); the policies' camera latency set to ``regime``'s (and a policy told its plant
    told ``servo_tau``, the lag identified on ``regime``'s robot)."""
    from ..control.controllers import JacobianPolicy

    out: dict[str, object] = {}
    shapes = {m: load_study_model(m, 3, seed, budget="paper", models=model_dir) for m in models}
    for m in models:
        policy = load_study_policy(m, seed, models=model_dir, shape_model=shapes[m])
        policy.attach(shapes[m], regime, servo_tau=servo_tau)
        out[f"Control-NODE via {MODEL_NAMES[m]}"] = policy
    for m in models:
        out[f"open-loop J+ ({MODEL_NAMES[m]})"] = JacobianPolicy(RobotSpec.paper(3), shapes[m], feedback=False)
    return out


def tracking_rows(evaluations: Mapping[int, Any], references: Any = None) -> list[dict[str, Any]]:
    """A row per (seed, controller, trajectory) of the per-seed evaluations (and the seedless
    ``references``, seed ``-1``): mean RMSE over axes and max error (mm)."""
    rows = []
    for seed, ev in [*evaluations.items(), *([(-1, references)] if references is not None else [])]:
        for (c, t), cell in ev.cells.items():
            rows.append(
                {
                    "seed": seed,
                    "controller": c,
                    "trajectory": t,
                    "rmse_mm": cell.mean_rmse,
                    "max_error_mm": cell.max_error,
                }
            )
    return rows


def seed_table(
    rows: list[dict[str, Any]],
    trajectories: Iterable[str],
    *,
    paper: Mapping[str, tuple] | None = None,
    paper_traj: str = "square",
    names: Mapping[str, str] | None = None,
) -> str:
    """Markdown: a row per controller, a column per trajectory: mean RMSE over axes (mm),
    mean +- std over seeds (a single value for the seedless reference rows), the worst max
    error over seeds and trajectories, and the paper's number on ``paper_traj`` (``paper``
    maps a controller to the paper's ``(mean, std)``)."""
    trajectories = list(trajectories)
    ctrl = list(dict.fromkeys(r["controller"] for r in rows))
    by: dict[tuple[str, str], list[float]] = {}
    worst: dict[str, float] = {}
    for r in rows:
        if r["trajectory"] in trajectories:
            by.setdefault((r["controller"], r["trajectory"]), []).append(r["rmse_mm"])
            worst[r["controller"]] = max(worst.get(r["controller"], 0.0), r["max_error_mm"])
    names = dict(names or {})
    head = ["controller", *(names.get(t, t) for t in trajectories), "max error"]
    if paper:
        head.append(f"paper, {names.get(paper_traj, paper_traj)}")
    best = {t: min(ctrl, key=lambda c: np.mean(by[(c, t)]) if (c, t) in by else np.inf) for t in trajectories}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in ctrl:
        cells = []
        for t in trajectories:
            v = by.get((c, t))
            txt = "—" if not v else (f"{np.mean(v):.3f} ± {np.std(v):.3f}" if len(v) > 1 else f"{v[0]:.3f}")
            cells.append(f"**{txt}**" if best[t] == c and v else txt)
        cells.append(f"{worst.get(c, float('nan')):.2f}")
        if paper:
            p = paper.get(c)
            cells.append("—" if p is None else f"{p[0]:.3f} ± {p[1]:.3f}")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def seed_means(rows: list[dict[str, Any]], controller: str, trajectories: Iterable[str]) -> np.ndarray:
    """Per seed, the mean over ``trajectories`` of ``controller``'s mean RMSE ``(n_seeds,)``."""
    trajectories = set(trajectories)
    seeds = sorted({r["seed"] for r in rows if r["controller"] == controller})
    return np.array(
        [
            np.mean(
                [
                    r["rmse_mm"]
                    for r in rows
                    if r["controller"] == controller and r["seed"] == s and r["trajectory"] in trajectories
                ]
            )
            for s in seeds
        ]
    )


def make_sim(spec: RobotSpec, regime, **kw) -> Callable[[int, int], Any]:
    """``make_robot(batch, seed)`` for :func:`tdcr_lib.experiments.study.evaluate`: the truth robot in ``regime``."""
    from ..robots.sim import SimRobot

    return lambda batch, seed: SimRobot(spec, regime=regime, batch=batch, seed=seed, **kw)
