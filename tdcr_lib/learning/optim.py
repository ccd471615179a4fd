"""Optimisation pieces every training shares (kept apart so that no training module imports another's)."""

from __future__ import annotations

import math

import torch

__all__ = ["cosine_schedule"]


def cosine_schedule(
    opt: torch.optim.Optimizer, lr: float, lr_final: float, iterations: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """Cosine decay of ``opt``'s learning rate from ``lr`` to ``lr_final`` over ``iterations``."""
    ratio = lr_final / lr
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: ratio + (1 - ratio) * 0.5 * (1 + math.cos(math.pi * min(i, iterations) / iterations))
    )
