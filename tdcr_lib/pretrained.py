"""Rebuilding a model from its checkpoint, and the models shipped in ``data/models``.

:func:`model_from_checkpoint` builds the architecture a checkpoint record names (a shape
model of any of the comparison's architectures, or a Control-NODE) and loads its weights;
:func:`load_pretrained` finds, verifies and loads a shipped file by kind, robot and variant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from .learning.checkpoint import CheckpointError, load_checkpoint, pretrained_path

__all__ = ["model_from_checkpoint", "load_pretrained"]


def model_from_checkpoint(
    record: dict[str, Any],
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
    path: str | Path = "checkpoint",
    **overrides: Any,
) -> torch.nn.Module:
    """Rebuild the model a checkpoint record describes and load its weights.
    ``overrides`` change solver settings (e.g. ``solver="rk4"``), not the architecture."""
    kind = record["kind"]
    if kind == "shape_node":
        from .learning.shape_baselines import build_shape_model, shape_model_config

        try:
            config = shape_model_config({**record["model_config"], **overrides})
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: invalid shape model config ({exc})") from exc
        sd = record["state_dict"]
        dt = dtype or next(iter(sd.values())).dtype
        model = build_shape_model(record["spec_obj"], config, dtype=dt, device=device)
    elif kind == "control_node":
        from .control.control_node import ControlNODE, ControlNODEConfig

        config = ControlNODEConfig.from_dict({**record["model_config"], **overrides})
        sd = record["state_dict"]
        dt = dtype or next(iter(sd.values())).dtype
        model = ControlNODE(record["spec_obj"], config, dtype=dt, device=device)
        model.latency = int(record.get("latency", 1))  # the lab variant's camera latency (periods)
    elif kind == "jacobian_net":
        from .learning.jacobian_net import JacobianNet, JacobianNetConfig

        try:
            config = JacobianNetConfig.from_dict(record["model_config"])
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: invalid JacobianNet config ({exc})") from exc
        dt = dtype or torch.float64  # stored in half precision (its STORAGE_DTYPE), computed in float64
        model = JacobianNet(record["spec_obj"], config, dtype=dt, device=device)
    else:
        raise CheckpointError(f"{path}: unknown model kind {kind!r}")
    try:
        model.load_state_dict({k: v.to(dt) for k, v in record["state_dict"].items()})
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the {kind} architecture ({exc})") from exc
    model.checkpoint_metadata = {k: v for k, v in record.items() if k not in ("state_dict", "spec_obj")}
    return model.eval()


def load_pretrained(
    kind: str,
    n_segments: int,
    *,
    variant: str | None = None,
    study: bool = False,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
    **overrides: Any,
) -> torch.nn.Module:
    """A model shipped in ``data/models`` (made by ``python -m tdcr_lib train``).

    ``load_pretrained("shape_node", n_segments=3)`` -> the 3-segment Shape-NODE;
    ``variant="plain"`` -> the plain neural-ODE ablation; ``"mlp"`` and ``"rnn"`` the
    comparison study's end-to-end and recurrent models (:mod:`tdcr_lib.learning.shape_baselines`) at the
    Shape-NODE's budget; ``study=True`` the study's models at its own budget, every seed and
    region (``variant="mlp_seed1"``, ``"inner_seed0"``, ...; :mod:`tdcr_lib.experiments.sweep`);
    ``load_pretrained("control_node", n_segments=3, variant="lab")`` -> the lab rig's policy
    (:mod:`tdcr_lib.control.control_lab`); ``variant="obstacle"`` the obstacle-aware one and
    ``"obstacle_paper"`` the same trained with the paper's binary term
    (:mod:`tdcr_lib.control.control_obstacle`); ``load_pretrained("jacobian_net", n_segments=3)`` the
    network fitted to the Shape-NODE's tip Jacobian (:mod:`tdcr_lib.learning.jacobian_net`). Metadata (config, metrics,
    dataset, git commit) is on ``model.checkpoint_metadata``."""
    if kind not in ("shape_node", "control_node", "jacobian_net"):
        raise ValueError(
            f"unknown pretrained model kind {kind!r}; available: 'shape_node', 'control_node', 'jacobian_net'"
        )
    path = pretrained_path(kind, n_segments, variant, study=study)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: no pretrained {kind} for {n_segments} segments"
            + (f" ({variant})" if variant else "")
            + "; make it with `python -m tdcr_lib train`"
        )
    record = load_checkpoint(path, kind)
    if record["spec_obj"].n_segments != int(n_segments):
        raise CheckpointError(f"{path}: holds a {record['spec_obj'].n_segments}-segment model")
    return model_from_checkpoint(record, dtype=dtype, device=device, path=path, **overrides)
