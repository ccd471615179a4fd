"""Training and evaluating the Shape-NODE (paper eq. 9, Table IV), and the study's
pretrained models.

``train_shape_node(spec, dataset, config)`` splits the dataset by seed into train /
validation / test, minimises the mean distance between predicted and measured backbone
points with Adam, keeps the weights with the best validation error, and returns the
model and its history. :func:`shape_errors` gives Table I's numbers.
:func:`train_study_models` makes the files in ``data/models`` and ``data/eval``
(``python -m tdcr_lib train``).
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from ..report import checkpoint_machine, git_commit, repo_root
from ..rods.shape import Shape
from ..rods.spec import RobotSpec
from .checkpoint import pretrained_path, save_checkpoint
from .data import ShapeDataset, load_dataset, make_dataset
from .optim import cosine_schedule
from .shape_baselines import build_shape_model, shape_model_config
from .shape_node import ShapeNODE, ShapeNODEConfig

__all__ = [
    "ShapeTrainConfig",
    "train_shape_node",
    "split_indices",
    "shape_errors",
    "predict",
    "train_study_models",
    "study_dataset",
    "DATASET_SEED",
    "action_radius",
    "region_split",
    "model_label",
]

log = logging.getLogger("tdcr_lib.learning.shape_training")
DATASET_SEED = 2026
"""Seed of the study's training datasets (the test sets are held out of them by split)."""

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class ShapeTrainConfig:
    """Shape-NODE training settings; defaults are the paper's (Table IV) where it gives them."""

    iterations: int = 10_000
    """Optimiser steps (paper: 10k)."""
    batch_size: int = 256
    """Samples per step (paper: 256)."""
    lr: float = 1e-3
    """Adam learning rate (paper: 1e-3)."""
    lr_final: float = 1e-5
    """Cosine decay from ``lr`` to this over the run (the paper states no schedule; a
    constant 1e-3 is ``lr_final=1e-3``)."""
    loss: str = "l2"
    """``l2``: mean Euclidean distance over the backbone points (paper eq. 9); ``mse``:
    mean squared distance."""
    n_val: int = 1000
    """Validation samples (best-checkpoint selection)."""
    n_test: int = 50
    """Held-out test samples (paper: 50 per robot)."""
    split_seed: int = 0
    """Seed of the train/validation/test permutation."""
    seed: int = 0
    """Seed of the initial weights and of the batch order."""
    eval_every: int = 250
    """Validation period (iterations)."""
    grad_clip: float = 1.0
    """Gradient norm clip (the loss is in metres, so 1.0 only stops rare spikes)."""
    dtype: str = "float32"
    """Parameter dtype for training."""
    model: Any = field(default_factory=lambda: ShapeNODEConfig(solver="lie_euler"))
    """Architecture and solver: a :class:`ShapeNODEConfig` (the study trains with
    ``lie_euler``, one network evaluation per step; see the note in notebook 02 and
    ``bench``), or a baseline's :class:`~tdcr_lib.learning.shape_baselines.ShapeMLPConfig` /
    :class:`~tdcr_lib.learning.shape_baselines.ShapeRNNConfig` (the comparison study)."""
    train_region: float = 1.0
    """Train (and validate) only on the samples whose normalised action radius
    ``||q / q_max|| / sqrt(3n)`` is within this quantile of the training split's radii:
    ``0.7`` is the inner 70 % of the action box of the comparison study's generalisation
    test (:func:`region_split`). The test split is never filtered."""

    def __post_init__(self) -> None:
        for name in ("iterations", "batch_size", "n_test", "eval_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.n_val < 1:
            raise ValueError(f"n_val must be at least 1, got {self.n_val}")
        if not (self.lr > 0 and self.lr_final > 0):
            raise ValueError(f"learning rates must be positive, got lr={self.lr}, lr_final={self.lr_final}")
        if self.loss not in ("l2", "mse"):
            raise ValueError(f"loss must be 'l2' or 'mse', got {self.loss!r}")
        if not 0 < self.train_region <= 1:
            raise ValueError(f"train_region must be a quantile in (0, 1], got {self.train_region}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["model"] = self.model.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ShapeTrainConfig:
        data = dict(data)
        if "model" in data:
            data["model"] = shape_model_config(data["model"])
        return cls(**data)


def split_indices(n: int, config: ShapeTrainConfig) -> dict[str, np.ndarray]:
    """Seeded permutation of ``range(n)`` into ``test`` (first ``n_test``), ``val`` and ``train``."""
    need = config.n_test + config.n_val + config.batch_size
    if n < need:
        raise ValueError(f"dataset has {n} samples; needs at least n_test + n_val + batch_size = {need}")
    perm = np.random.default_rng(config.split_seed).permutation(n)
    t, v = config.n_test, config.n_test + config.n_val
    return {"test": np.sort(perm[:t]), "val": np.sort(perm[t:v]), "train": perm[v:]}


def action_radius(actions: np.ndarray | torch.Tensor, spec: RobotSpec) -> np.ndarray:
    """The normalised action radius ``||q / q_max|| / sqrt(3n)`` of ``actions (B, 3n)``:
    0 at the box's centre (the straight rod), at most 1 (a corner); uniform samples
    concentrate near 0.58."""
    q = np.asarray(actions.detach().cpu() if isinstance(actions, torch.Tensor) else actions, dtype=np.float64)
    return np.linalg.norm(q / spec.action_bounds, axis=-1) / np.sqrt(spec.n_actions)


def region_split(dataset: ShapeDataset, split: dict[str, np.ndarray], quantile: float) -> dict[str, np.ndarray]:
    """``split`` with its ``train`` and ``val`` indices cut to the inner region: the
    samples whose :func:`action_radius` is at most the ``quantile`` of the training
    split's radii; ``radius_limit`` holds that radius. The test split is kept whole."""
    radius = action_radius(dataset.actions, dataset.spec)
    limit = float(np.quantile(radius[split["train"]], quantile))
    out = dict(split)
    for name in ("train", "val"):
        out[name] = split[name][radius[split[name]] <= limit]
    out["radius_limit"] = np.array(limit)
    return out


def predict(model: Callable[[torch.Tensor], Shape], actions: torch.Tensor, chunk: int = 1024) -> Shape:
    """``model(actions)`` in chunks without gradients (any model returning a Shape)."""
    parts = []
    with torch.no_grad():
        for i in range(0, actions.shape[0], chunk):
            parts.append(model(actions[i : i + chunk]))
    cat = lambda name: torch.cat([getattr(p, name) for p in parts])  # noqa: E731
    return Shape(
        points=cat("points"),
        s=cat("s"),
        tip=cat("tip"),
        tip_rotation=cat("tip_rotation"),
        points_per_segment=parts[0].points_per_segment,
    )


def shape_errors(pred: Shape, truth: Shape) -> dict[str, float]:
    """Table I's error measures, in mm: per axis over every backbone point but the base
    (which is fixed for every model), ``rmse_x/y/z`` and ``std_x/y/z`` (standard
    deviation of the signed error), tip-only ``tip_rmse_x/y/z``, and the mean and max
    point distance ``mean_dist``/``max_dist`` and mean tip distance ``tip_dist``."""
    if pred.points.shape != truth.points.shape:
        raise ValueError(
            f"prediction {tuple(pred.points.shape)} and truth {tuple(truth.points.shape)} "
            f"shapes differ (same robot and points_per_segment?)"
        )
    err = (pred.points.detach().double().cpu() - truth.points.detach().double().cpu())[:, 1:] * 1e3
    flat = err.reshape(-1, 3)
    tip = err[:, -1]
    out: dict[str, float] = {}
    for i, ax in enumerate("xyz"):
        out[f"rmse_{ax}"] = float(flat[:, i].pow(2).mean().sqrt())
        out[f"std_{ax}"] = float(flat[:, i].std(unbiased=False))
        out[f"tip_rmse_{ax}"] = float(tip[:, i].pow(2).mean().sqrt())
    dist = err.norm(dim=-1)
    out["mean_dist"] = float(dist.mean())
    out["max_dist"] = float(dist.max())
    out["tip_dist"] = float(tip.norm(dim=-1).mean())
    out["n_shapes"] = int(err.shape[0])
    return out


def model_label(config) -> str:
    """``Shape-NODE``, ``plain NODE``, ``MLP`` or ``RNN`` for a shape model config."""
    arch = getattr(config, "architecture", "node")
    if arch == "node":
        return "Shape-NODE" if config.prior else "plain NODE"
    return arch.upper()


def _loss(pred: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    d2 = (pred - target).pow(2).sum(-1)
    return d2.mean() if kind == "mse" else torch.sqrt(d2 + 1e-18).mean()


def train_shape_node(
    spec: RobotSpec,
    dataset: ShapeDataset,
    config: ShapeTrainConfig | None = None,
    *,
    device: torch.device | str | None = None,
    progress: bool = True,
    checkpoint: str | Path | None = None,
    commit: str | None = None,
) -> tuple[ShapeNODE, dict[str, Any]]:
    """Train a Shape-NODE for ``spec`` on ``dataset``; returns ``(model, history)``.

    The model returned holds the weights with the lowest validation mean point distance.
    ``history`` has per-evaluation lists ``iteration``, ``train_loss_mm`` (mean over the
    window), ``val_mean_dist_mm``, ``lr``, ``seconds``, and ``split`` (the index arrays),
    ``test_metrics`` (:func:`shape_errors` on the test split), ``seconds_per_iteration``.
    With ``checkpoint`` the best model is saved there with its metadata; ``commit`` is the
    git commit to record (default: read now)."""
    config = config or ShapeTrainConfig()
    if dataset.spec != spec:
        raise ValueError("dataset was made for a different robot spec than the one to train")
    if dataset.points_per_segment != config.model.points_per_segment:
        raise ValueError(
            f"dataset has {dataset.points_per_segment} points per segment, the model "
            f"config {config.model.points_per_segment}"
        )
    dtype = _DTYPES[config.dtype]
    device = torch.device(device) if device is not None else torch.device("cpu")
    split = split_indices(len(dataset), config)
    if config.train_region < 1:
        split = region_split(dataset, split, config.train_region)

    def tensors(idx):
        return (
            dataset.actions_tensor(idx, dtype=dtype, device=device),
            torch.as_tensor(dataset.points[idx], dtype=dtype, device=device),
        )

    train_a, train_p = tensors(split["train"])
    val_a, val_p = tensors(split["val"])
    model = build_shape_model(spec, config.model, dtype=dtype, device=device, seed=config.seed)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    sched = cosine_schedule(opt, config.lr, config.lr_final, config.iterations)
    gen = torch.Generator(device="cpu").manual_seed(config.seed)
    n_train = train_a.shape[0]
    history: dict[str, Any] = {"iteration": [], "train_loss_mm": [], "val_mean_dist_mm": [], "lr": [], "seconds": []}
    best, best_state, window = math.inf, None, []
    commit = commit or git_commit()  # the code that trains, recorded before anything can change it
    t0 = time.perf_counter()
    bar = tqdm(
        range(1, config.iterations + 1),
        desc=f"{model_label(config.model)} {spec.n_segments} seg",
        disable=not progress,
        leave=False,
    )
    model.train()
    for it in bar:
        idx = torch.randint(n_train, (config.batch_size,), generator=gen).to(device)
        pred = model(train_a[idx]).points
        loss = _loss(pred, train_p[idx], config.loss)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        sched.step()
        window.append(float(loss.detach()) * (1e3 if config.loss == "l2" else 1e6))
        if it % config.eval_every == 0 or it == config.iterations:
            model.eval()
            val = float(predict(model, val_a).points.sub(val_p).norm(dim=-1).mean()) * 1e3
            model.train()
            history["iteration"].append(it)
            history["train_loss_mm"].append(float(np.mean(window)))
            history["val_mean_dist_mm"].append(val)
            history["lr"].append(opt.param_groups[0]["lr"])
            history["seconds"].append(time.perf_counter() - t0)
            window = []
            if val < best:
                best, best_state = val, copy.deepcopy(model.state_dict())
            bar.set_postfix(loss=f"{history['train_loss_mm'][-1]:.3f}", val_mm=f"{val:.3f}")
            log.info(
                "%d seg it %d: train %.4f, val mean distance %.4f mm",
                spec.n_segments,
                it,
                history["train_loss_mm"][-1],
                val,
            )
    bar.close()
    elapsed = time.perf_counter() - t0
    model.load_state_dict(best_state)
    model.eval()
    test_a = dataset.actions_tensor(split["test"], dtype=dtype, device=device)
    test_metrics = shape_errors(predict(model, test_a), dataset.shape(split["test"]))
    history.update(
        split=split,
        test_metrics=test_metrics,
        best_val_mean_dist_mm=best,
        seconds_total=elapsed,
        seconds_per_iteration=elapsed / config.iterations,
    )
    if checkpoint is not None:
        save_checkpoint(
            checkpoint,
            model,
            "shape_node",
            model_config=config.model.to_dict(),
            spec=spec,
            metrics={
                "test": test_metrics,
                "best_val_mean_dist_mm": best,
                "seconds_total": elapsed,
                "seconds_per_iteration": elapsed / config.iterations,
            },
            train_config=config.to_dict(),
            dataset={
                "sha256": dataset.checksum(),
                "n": len(dataset),
                "seed": dataset.metadata.get("seed"),
                "n_train": int(n_train),
                "test_indices": split["test"].tolist(),
                **({"radius_limit": float(split["radius_limit"])} if "radius_limit" in split else {}),
            },
            extra={
                "history": {k: history[k] for k in ("iteration", "train_loss_mm", "val_mean_dist_mm", "lr", "seconds")},
                "machine": checkpoint_machine(),
                "git_commit": commit,
            },
        )
    return model, history


def study_dataset(
    n_segments: int, n: int, seed: int = DATASET_SEED, *, folder: str | Path | None = None, progress: bool = True
) -> ShapeDataset:
    """The study's training dataset for ``n_segments``: loaded from
    ``data/generated`` when there (and valid), else made with the truth model and saved."""
    spec = RobotSpec.paper(n_segments)
    folder = Path(folder) if folder is not None else repo_root() / "data" / "generated"
    path = folder / f"shapes_{n_segments}seg_0g_seed{seed}_n{n}.npz"
    if path.is_file():
        try:
            return load_dataset(path, spec)
        except ValueError as exc:
            log.warning("regenerating %s: %s", path, exc)
    ds = make_dataset(spec, n, seed=seed, progress=progress)
    ds.save(path)
    return ds


def train_study_models(
    segments=(1, 2, 3, 4),
    *,
    variants=("prior", "plain"),
    n_train: int = 20_000,
    config: ShapeTrainConfig | None = None,
    out: str | Path | None = None,
    progress: bool = True,
) -> dict[tuple[int, str], dict[str, Any]]:
    """Make the study's pretrained Shape-NODEs: for every robot and variant (``prior``:
    the Shape-NODE; ``plain``: the neural ODE without the prior, same network and budget),
    train on ``n_train`` samples and save ``data/models/shape_node[_plain]_<n>seg.pt``; the
    held-out test set is saved as ``data/eval/shape_test_<n>seg.npz``. Returns the test
    metrics per ``(segments, variant)``."""
    config = config or ShapeTrainConfig()
    root = Path(out) if out is not None else repo_root() / "data"
    results = {}
    datasets = {}
    commit = git_commit()  # one commit for the whole run: the code this process loaded
    for variant in variants:  # every robot's Shape-NODE first, then the ablation
        for k in segments:
            if k not in datasets:
                ds = study_dataset(k, n_train + config.n_val + config.n_test, progress=progress)
                split = split_indices(len(ds), config)
                test = ds.subset(split["test"])
                test.metadata.update(
                    source=f"held-out test split (split_seed={config.split_seed}) of "
                    f"the seed={ds.metadata.get('seed')} dataset, n={len(ds)}"
                )
                test.save(root / "eval" / f"shape_test_{k}seg.npz")
                datasets[k] = ds
            cfg = config if variant == "prior" else replace(config, model=replace(config.model, prior=False))
            path = root / "models" / pretrained_path("shape_node", k, None if variant == "prior" else "plain").name
            _, hist = train_shape_node(
                RobotSpec.paper(k), datasets[k], cfg, progress=progress, checkpoint=path, commit=commit
            )
            results[(k, variant)] = hist["test_metrics"]
            log.info(
                "%d seg %s: test %s, %.1f ms/iteration",
                k,
                variant,
                hist["test_metrics"],
                1e3 * hist["seconds_per_iteration"],
            )
            print(
                f"{k} seg {variant}: test mean distance {hist['test_metrics']['mean_dist']:.3f} mm, "
                f"{hist['seconds_total'] / 60:.1f} min, {1e3 * hist['seconds_per_iteration']:.1f} ms/iteration, "
                f"wrote {path}",
                flush=True,
            )
    return results
