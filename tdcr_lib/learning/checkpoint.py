"""Checkpoints: a model's ``state_dict`` plus the metadata needed to rebuild and trust it.

A checkpoint is one ``torch.save`` file holding plain data only, so it loads with
``torch.load(weights_only=True)`` (no pickled code runs)::

    {"format": "tdcr_lib.checkpoint/1", "kind": "shape_node", "state_dict": {...},
     "weights_sha256": "...", "spec": RobotSpec.to_dict(), "model_config": {...},
     "train_config": {...}, "metrics": {...}, "dataset": {...}, "git_commit": "...",
     "package_version": "...", "created": "ISO time"}

``weights_sha256`` (:func:`weights_sha256`) is a digest of every tensor's name, dtype,
shape and bytes: ``torch.load`` does not check the bytes it reads (a flipped bit in the
tensor data loads silently), so :func:`load_checkpoint` recomputes it and refuses a file
whose weights changed, or that has none (:func:`seal_checkpoint` adds it to a file made
before it existed, without touching anything else). :func:`load_checkpoint` names what is
wrong with a bad file. Rebuilding the model a record describes, and loading the shipped
models, is :mod:`tdcr_lib.pretrained` (this module imports no model, so every model's
training can save through it).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
from pathlib import Path
from typing import Any

import torch

from ..report import git_commit, repo_root
from ..rods.spec import RobotSpec

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "pretrained_path",
    "weights_sha256",
    "seal_checkpoint",
]

FORMAT = "tdcr_lib.checkpoint/1"
REQUIRED = ("format", "kind", "state_dict", "spec", "model_config", "metrics")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, corrupt, or not what was asked for."""


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """SHA-256 over the tensors of ``state_dict`` in name order: each name, dtype, shape and
    the raw bytes (CPU, contiguous)."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_checkpoint(
    path: str | Path,
    model: torch.nn.Module,
    kind: str,
    *,
    model_config: dict[str, Any],
    spec: RobotSpec,
    metrics: dict[str, Any] | None = None,
    train_config: dict[str, Any] | None = None,
    dataset: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model.state_dict()`` with its metadata to ``path`` (atomically)."""
    from .._version import __version__

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "format": FORMAT,
        "kind": str(kind),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "weights_sha256": weights_sha256(model.state_dict()),
        "spec": spec.to_dict(),
        "model_config": dict(model_config),
        "metrics": dict(metrics or {}),
        "train_config": dict(train_config or {}),
        "dataset": dict(dataset or {}),
        "git_commit": git_commit(),
        "package_version": __version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    record.update(extra or {})
    tmp = path.with_name(path.name + ".tmp")
    torch.save(record, tmp)
    try:  # never ship a file that the safe loader refuses
        torch.load(tmp, map_location="cpu", weights_only=True)
    except Exception as exc:
        tmp.unlink(missing_ok=True)
        raise CheckpointError(
            f"{path}: the record holds objects that weights_only loading refuses ({exc}); "
            f"metadata must be plain str/int/float/bool/list/dict and tensors"
        ) from exc
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Read and check a checkpoint (``weights_only=True``); returns the record."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        record = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, bad pickle opcodes, foreign objects
        raise CheckpointError(f"{path}: unreadable or corrupt checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(record, dict):
        raise CheckpointError(f"{path}: not a tdcr_lib checkpoint (holds a {type(record).__name__})")
    missing = [k for k in REQUIRED if k not in record]
    if missing:
        raise CheckpointError(f"{path}: not a tdcr_lib checkpoint (missing {missing})")
    if record["format"] != FORMAT:
        raise CheckpointError(f"{path}: format {record['format']!r}, expected {FORMAT!r}")
    if kind is not None and record["kind"] != kind:
        raise CheckpointError(f"{path}: holds a {record['kind']!r} model, expected {kind!r}")
    sd = record["state_dict"]
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise CheckpointError(f"{path}: state_dict is not a mapping of tensors")
    if "weights_sha256" not in record:
        raise CheckpointError(
            f"{path}: no weights_sha256, so its weights cannot be verified; if you trust the file, "
            f"`python -m tdcr_lib seal {path}` adds it"
        )
    digest = weights_sha256(sd)
    if digest != record["weights_sha256"]:
        raise CheckpointError(
            f"{path}: the weights do not match their recorded sha256 ({digest[:12]}... != "
            f"{str(record['weights_sha256'])[:12]}...): the file is corrupt or was altered"
        )
    bad = [k for k, v in sd.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{path}: non-finite values in {bad}")
    try:
        record["spec_obj"] = RobotSpec.from_dict(record["spec"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid spec ({exc})") from exc
    return record


def _rewrite(path: Path, record: dict[str, Any]) -> None:
    """Replace the checkpoint at ``path`` by ``record`` (atomically), then check it loads."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(record, tmp)
    tmp.replace(path)
    load_checkpoint(path)


def seal_checkpoint(path: str | Path) -> str:
    """Add ``weights_sha256`` to a checkpoint written before it existed (every other entry,
    the recorded commit included, is kept as it is); returns the digest. A file that has
    one already is only verified."""
    path = Path(path)
    try:
        record = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"{path}: unreadable or corrupt checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(record, dict) or not isinstance(record.get("state_dict"), dict):
        raise CheckpointError(f"{path}: not a tdcr_lib checkpoint")
    if "weights_sha256" in record:
        load_checkpoint(path)
        return record["weights_sha256"]
    record["weights_sha256"] = weights_sha256(record["state_dict"])
    _rewrite(path, record)
    return record["weights_sha256"]


def seal_shape_model(path: str | Path, shape_path: str | Path) -> str:
    """Add ``shape_model_sha256`` to a policy checkpoint written before policies recorded it
    (they recorded only the shape model's creation time, ``shape_node``). The digest is taken
    from ``shape_path``, and only when that file's creation time is the one the policy recorded,
    i.e. it is the very file the policy was trained through; every other entry is kept. Once
    recorded, a retraining of the shape model that reproduces its weights bit for bit (same
    seed, same code: a new creation time) no longer makes the policy look stale. Returns the
    digest; a policy that records one already is only checked against ``shape_path``."""
    path, shape_path = Path(path), Path(shape_path)
    load_checkpoint(path)  # a valid checkpoint, its own weights verified
    shape = load_checkpoint(shape_path, "shape_node")
    record = torch.load(path, map_location="cpu", weights_only=True)
    if "shape_model_sha256" in record:
        if record["shape_model_sha256"] != shape["weights_sha256"]:
            raise CheckpointError(f"{path}: was trained through other weights than those of {shape_path}")
        return record["shape_model_sha256"]
    if record.get("shape_node") != shape.get("created"):
        raise CheckpointError(
            f"{path}: records a shape model created {record.get('shape_node')!r}, but {shape_path} was created "
            f"{shape.get('created')!r}: not the file it was trained through"
        )
    record["shape_model_sha256"] = shape["weights_sha256"]
    _rewrite(path, record)
    return record["shape_model_sha256"]


def pretrained_path(kind: str, n_segments: int, variant: str | None = None, *, study: bool = False) -> Path:
    """``data/models/<kind>[_<variant>]_<n>seg.pt`` (``study``: under ``data/models/study/``,
    the comparison study's models at its own budget)."""
    name = kind if not variant else f"{kind}_{variant}"
    return repo_root() / "data" / "models" / ("study" if study else "") / f"{name}_{int(n_segments)}seg.pt"
