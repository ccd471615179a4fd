"""Shape datasets: seeded random actions within bounds and the truth robot's shapes.

A dataset is one ``.npz`` file holding the arrays and a JSON metadata record (the spec,
seed, payload, sampling settings, package version and the sha256 of the arrays). The
file is written byte-for-byte reproducibly (fixed zip timestamps), so the same seed
gives the same file. :func:`load_dataset` verifies the metadata and the checksum and
names what is wrong.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from ..rods.shape import Shape
from ..rods.spec import RobotSpec, check_actions
from ..rods.truth import truth_shape

__all__ = ["ShapeDataset", "make_dataset", "load_dataset", "DatasetError"]

FORMAT = "tdcr_lib.shape_dataset/1"
ARRAYS = ("actions", "points", "s", "tip", "tip_rotation", "payload", "converged", "residual")


class DatasetError(ValueError):
    """A dataset file is unreadable, corrupt, or does not match what was asked for."""


@dataclass
class ShapeDataset:
    """Actions and truth shapes, NumPy float64, SI units.

    ``actions (n, 3k)``, ``points (n, N, 3)``, ``s (n, N)``, ``tip (n, 3)``,
    ``tip_rotation (n, 3, 3)``, ``payload (n,)`` kg, ``converged (n,)``, ``residual (n,)``."""

    spec: RobotSpec
    actions: np.ndarray
    points: np.ndarray
    s: np.ndarray
    tip: np.ndarray
    tip_rotation: np.ndarray
    payload: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return self.actions.shape[0]

    @property
    def points_per_segment(self) -> int:
        return (self.points.shape[1] - 1) // self.spec.n_segments + 1

    def shape(
        self, index=slice(None), dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> Shape:
        """Samples ``index`` as a :class:`Shape` of tensors."""
        t = lambda a: torch.as_tensor(a[index], dtype=dtype, device=device)  # noqa: E731
        return Shape(
            points=t(self.points),
            s=t(self.s),
            tip=t(self.tip),
            tip_rotation=t(self.tip_rotation),
            points_per_segment=self.points_per_segment,
            converged=torch.as_tensor(self.converged[index], device=device),
            residual=t(self.residual),
        )

    def actions_tensor(
        self, index=slice(None), dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> torch.Tensor:
        return torch.as_tensor(self.actions[index], dtype=dtype, device=device)

    def subset(self, index) -> ShapeDataset:
        """The samples ``index`` (array of indices or a mask) as a new dataset; the
        metadata is copied (``subset_of`` records the parent's checksum)."""
        pick = {name: np.ascontiguousarray(getattr(self, name)[index]) for name in ARRAYS}
        meta = dict(self.metadata)
        meta["subset_of"] = self.checksum()
        return ShapeDataset(spec=self.spec, metadata=meta, **pick)

    def checksum(self) -> str:
        """sha256 over every array's dtype, shape and bytes, in a fixed order."""
        h = hashlib.sha256()
        for name in ARRAYS:
            a = np.ascontiguousarray(getattr(self, name))
            h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def save(self, path: str | Path) -> Path:
        """Write the dataset to ``path`` (``.npz``), reproducibly; returns the path."""
        from .._version import __version__

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(self.metadata)
        meta.update(
            format=FORMAT, spec=self.spec.to_dict(), n=len(self), sha256=self.checksum(), package_version=__version__
        )
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # two processes may write the same file
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in ARRAYS:
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(getattr(self, name)), allow_pickle=False)
                zf.writestr(zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0)), buf.getvalue())
            meta_bytes = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
            buf = io.BytesIO()
            np.lib.format.write_array(buf, meta_bytes, allow_pickle=False)
            zf.writestr(zipfile.ZipInfo("metadata.npy", date_time=(1980, 1, 1, 0, 0, 0)), buf.getvalue())
        tmp.replace(path)  # never leave a half-written file under the real name
        return path


def make_dataset(
    spec: RobotSpec,
    n: int,
    seed: int,
    payload: float = 0.0,
    *,
    points_per_segment: int = 11,
    steps_per_segment: int = 10,
    chunk: int = 1000,
    progress: bool = True,
) -> ShapeDataset:
    """``n`` samples: actions uniform within the spec's bounds from ``seed``, and the
    truth shapes with tip ``payload`` (kg). Samples that do not converge are redrawn
    (from the same seeded stream), so every returned sample is a converged solve."""
    if int(n) <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if not (np.isfinite(payload) and payload >= 0):
        raise ValueError(f"payload must be a non-negative mass in kg, got {payload}")
    rng = np.random.default_rng(int(seed))
    parts: list[tuple[np.ndarray, Shape]] = []
    have, redrawn = 0, 0
    bar = tqdm(
        total=int(n),
        desc=f"truth shapes ({spec.n_segments} seg, {payload * 1e3:g} g)",
        disable=not progress,
        leave=False,
    )
    while have < n:
        m = min(chunk, int(n) - have)
        actions = spec.sample_actions(m, rng)
        shape = truth_shape(
            torch.from_numpy(actions),
            spec,
            payload=payload,
            points_per_segment=points_per_segment,
            steps_per_segment=steps_per_segment,
        )
        ok = shape.converged.numpy()
        redrawn += int((~ok).sum())
        parts.append((actions[ok], shape[torch.from_numpy(ok)]))
        have += int(ok.sum())
        bar.update(int(ok.sum()))
    bar.close()
    cat = lambda xs: np.concatenate(xs, axis=0)[: int(n)]  # noqa: E731
    shapes = [p[1] for p in parts]
    return ShapeDataset(
        spec=spec,
        actions=cat([p[0] for p in parts]),
        points=cat([s.points.numpy() for s in shapes]),
        s=cat([s.s.numpy() for s in shapes]),
        tip=cat([s.tip.numpy() for s in shapes]),
        tip_rotation=cat([s.tip_rotation.numpy() for s in shapes]),
        payload=np.full(int(n), float(payload)),
        converged=cat([s.converged.numpy() for s in shapes]),
        residual=cat([s.residual.numpy() for s in shapes]),
        metadata=dict(
            seed=int(seed),
            payload=float(payload),
            points_per_segment=int(points_per_segment),
            steps_per_segment=int(steps_per_segment),
            redrawn=redrawn,
            model="truth_shape",
        ),
    )


def load_dataset(path: str | Path, spec: RobotSpec | None = None) -> ShapeDataset:
    """Load and verify a dataset written by :meth:`ShapeDataset.save`.

    Raises :class:`DatasetError` naming the problem: unreadable or not a dataset,
    missing arrays, a checksum mismatch (corrupt or edited arrays), inconsistent shapes,
    non-finite values, or a spec different from ``spec`` (naming the differing fields)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "metadata" not in files:
                raise DatasetError(f"{path}: not a tdcr_lib dataset (no metadata record)")
            meta = json.loads(bytes(z["metadata"]).decode())
            missing = [a for a in ARRAYS if a not in files]
            if missing:
                raise DatasetError(f"{path}: missing arrays {missing}")
            arrays = {a: z[a] for a in ARRAYS}
    except DatasetError:
        raise
    except Exception as exc:  # zip, npy or JSON damage
        raise DatasetError(f"{path}: unreadable or corrupt dataset file ({type(exc).__name__}: {exc})") from exc
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    try:
        file_spec = RobotSpec.from_dict(meta["spec"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: invalid spec in metadata ({exc})") from exc
    ds = ShapeDataset(spec=file_spec, metadata=meta, **arrays)
    digest = ds.checksum()
    if digest != meta.get("sha256"):
        raise DatasetError(
            f"{path}: checksum mismatch (metadata sha256 {meta.get('sha256')}, "
            f"arrays hash to {digest}): the file is corrupt or was modified"
        )
    n = len(ds)
    if meta.get("n") != n:
        raise DatasetError(f"{path}: metadata says n={meta.get('n')}, arrays hold {n}")
    expected = {
        "points": (n, None, 3),
        "s": (n, ds.points.shape[1]),
        "tip": (n, 3),
        "tip_rotation": (n, 3, 3),
        "payload": (n,),
        "converged": (n,),
        "residual": (n,),
    }
    for name, want in expected.items():
        got = getattr(ds, name).shape
        if len(got) != len(want) or any(w is not None and g != w for g, w in zip(got, want)):
            raise DatasetError(f"{path}: array {name} has shape {got}, expected {want}")
    try:
        check_actions(ds.actions, file_spec)
    except ValueError as exc:
        raise DatasetError(f"{path}: {exc}") from exc
    for name in ("points", "s", "tip", "tip_rotation", "payload", "residual"):
        if not np.all(np.isfinite(getattr(ds, name))):
            raise DatasetError(f"{path}: array {name} holds non-finite values")
    if spec is not None and spec != file_spec:
        in_file = file_spec.to_dict()
        diff = {k: (v, in_file[k]) for k, v in spec.to_dict().items() if in_file[k] != v}
        raise DatasetError(
            f"{path}: dataset was made for a different robot; differing fields (expected, in file): {diff}"
        )
    return ds
