"""The optimiser side of a run: the loss, the optimisers and the learning-rate schedules (with warm-up)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sne_kornia.metrics import IGNORE_INDEX

from .config import TrainConfig

__all__ = ["NonFiniteLossError", "apply_settings", "freespace_loss", "lr_lambda", "make_optimizer"]


class NonFiniteLossError(FloatingPointError):
    """The training loss became NaN or infinite; the run stopped and its last good checkpoint is kept."""


def freespace_loss(logits: Tensor, label: Tensor, ignore_index: int = IGNORE_INDEX) -> Tensor:
    """Cross-entropy averaged over the non-ignored pixels, in float32.

    Unlike ``F.cross_entropy(reduction="mean")`` a batch without any valid pixel gives 0, not NaN (0 / 0), so the
    NaN guard only trips on real divergence.
    """
    total = F.cross_entropy(logits.float(), label, ignore_index=ignore_index, reduction="sum")
    valid = (label != ignore_index).sum().clamp_min(1)
    return total / valid


def _decay(cfg: TrainConfig, total_steps: int, steps_per_epoch: int):
    if cfg.schedule == "none":
        return lambda step: 1.0
    if cfg.schedule == "poly":
        return lambda step: max(0.0, 1.0 - step / max(1, total_steps)) ** cfg.poly_power
    if cfg.schedule == "cosine":
        return lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total_steps) / max(1, total_steps)))
    if cfg.schedule == "step":
        return lambda step: cfg.gamma ** (step // max(1, steps_per_epoch * cfg.step_epochs))
    raise ValueError(f"unknown schedule {cfg.schedule!r}")


_WARMUP_START = 0.01  # warm-up starts at lr / 100


def lr_lambda(cfg: TrainConfig, total_steps: int, steps_per_epoch: int):
    """The learning-rate factor of each optimiser step: linear warm-up, then the schedule over the steps left."""
    warm = cfg.warmup_steps
    decay = _decay(cfg, max(1, total_steps - warm), steps_per_epoch)
    if warm <= 0:
        return decay

    def factor(step: int) -> float:
        if step < warm:
            return _WARMUP_START + (1.0 - _WARMUP_START) * step / warm
        return decay(step - warm)

    return factor


def make_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def apply_settings(optimizer: torch.optim.Optimizer, scheduler, cfg: TrainConfig, step: int) -> None:
    """Give a resumed run's optimiser and schedule the settings of ``cfg`` from ``step`` on.

    The settings given now are the ones used from here on (and the ones recorded): the loaded state would
    otherwise keep the saved learning rate while config.json shows the new one.
    """
    scheduler.base_lrs = [cfg.lr for _ in optimizer.param_groups]
    factor = scheduler.lr_lambdas[0](step)
    for group in optimizer.param_groups:
        group["initial_lr"] = cfg.lr
        group["lr"] = cfg.lr * factor
        group["weight_decay"] = cfg.weight_decay
        if "momentum" in group:
            group["momentum"] = cfg.momentum
    scheduler._last_lr = [g["lr"] for g in optimizer.param_groups]
