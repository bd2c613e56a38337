"""Scoring: the paper's five metrics of a model over a data set, and of a saved checkpoint over a recipe split."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, Dataset
from tqdm.auto import tqdm

from sne_kornia.metrics import IGNORE_INDEX, ConfusionMatrix

from .build import model_from_checkpoint
from .config import TrainConfig
from .distributed import DistInfo, cleanup_distributed, init_distributed
from .loaders import ResizeSample, TransformedDataset, make_eval_loader, to_device
from .precision import autocast_for

__all__ = ["NonFiniteLogitsError", "evaluate", "evaluate_model", "recipe_split"]


class NonFiniteLogitsError(ValueError):
    """The model's logits hold NaN or infinities: scores would be silently wrong (NaN is counted as class 0)."""


def _frames_of(batch: dict[str, Any], rows: list[int]) -> str:
    names = batch.get("name")
    if isinstance(names, (list, tuple)) and len(names) > max(rows, default=-1):
        return ", ".join(str(names[i]) for i in rows[:5]) + (" ..." if len(rows) > 5 else "")
    return f"rows {rows[:5]} of the batch"


def _non_finite_error(source: str, desc: str, values: int, frames: int, where: str = "") -> NonFiniteLogitsError:
    return NonFiniteLogitsError(
        f"{desc}: {source} gives non-finite logits ({values} NaN/inf values in {frames} frames{where}); "
        "its scores would be meaningless. The weights are broken (training diverged: use an earlier checkpoint "
        "or a lower --lr) or --amp overflowed (try --amp off)"
    )


@torch.no_grad()
def evaluate_model(
    model: nn.Module,
    loader: DataLoader,
    device: torch.device | str,
    *,
    amp: str = "off",
    channels_last: bool = False,
    progress: bool = False,
    desc: str = "eval",
    source: str | None = None,
) -> dict[str, Any]:
    """Pool a confusion matrix over ``loader`` (summed over processes under DDP) and return the five metrics.

    Logits are compared with the labels of the batch (bilinearly resized to the label size if they differ), so
    the scores are at the resolution the loader delivers.

    Args:
        source: what is scored, named in errors (a checkpoint path; default: the model's class name).

    Raises:
        NonFiniteLogitsError: a logit is NaN or infinite (naming ``source`` and the frames). Alone, at the first
            such batch; under DDP after the pass, on every process (a lone rank must not leave the collectives).
    """
    device = torch.device(device)
    was_training = model.training
    model.eval()
    cm = ConfusionMatrix(ignore_index=IGNORE_INDEX, device=device)
    source = source or f"the model ({type(model).__name__})"
    distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
    # frames, frames with a non-finite logit, non-finite values: one tensor, one all_reduce
    counts = torch.zeros(3, dtype=torch.int64, device=device)
    bar = tqdm(loader, desc=desc, leave=False, disable=not progress, dynamic_ncols=True)
    for batch in bar:
        if "label" not in batch:
            raise ValueError(f"{desc}: the data set has no labels (a split without ground truth cannot be scored)")
        batch = to_device(batch, device, channels_last)
        ctx, _ = autocast_for(device, amp)
        with ctx:
            logits = model(batch)
        logits = logits.float()
        bad = ~torch.isfinite(logits)
        bad_rows = bad.flatten(1).any(dim=1) if logits.ndim > 1 else bad
        if not distributed and bool(bad_rows.any()):
            rows = torch.nonzero(bad_rows).flatten().tolist()
            model.train(was_training)
            raise _non_finite_error(source, desc, int(bad.sum()), len(rows), f": {_frames_of(batch, rows)}")
        counts[1] += bad_rows.sum()
        counts[2] += bad.sum()
        # the pass goes on under DDP (see Raises): non-finite values must not reach the range check as classes
        logits = torch.nan_to_num(logits, nan=0.0, posinf=0.0, neginf=0.0) if distributed else logits
        label = batch["label"]
        if logits.shape[-2:] != label.shape[-2:]:
            logits = F.interpolate(logits, size=label.shape[-2:], mode="bilinear", align_corners=False)
        cm.update(logits, label)
        counts[0] += label.shape[0]
    cm.reduce_()
    if distributed:
        torch.distributed.all_reduce(counts)
    model.train(was_training)
    frames, bad_frames, bad_values = (int(c) for c in counts)
    if bad_frames:
        raise _non_finite_error(source, desc, bad_values, bad_frames, f" of {frames}, over all processes")
    metrics = cm.compute()
    metrics["frames"] = frames
    return metrics


def recipe_split(cfg: TrainConfig, split: str, data_root: str | None = None) -> Dataset:
    """The ``train / val / test`` data set of a run's recipe, resized to the run's network size; 16-bit depth
    reads the code 65535 as ``cfg.depth_saturated`` says (``None``: invalid)."""
    recipe = _recipe(cfg)
    sets = recipe.datasets(data_root or cfg.data_root, cfg.val_fraction, cfg.test_fraction, cfg.depth_saturated)
    if split not in sets:
        raise ValueError(f"split must be one of {sorted(sets)}, got {split!r}")
    if sets[split] is None:
        raise ValueError(f"recipe {recipe.name!r} has no {split!r} split with these fractions")
    return TransformedDataset(sets[split], ResizeSample(cfg.size or recipe.size))


def evaluate(
    checkpoint: str | os.PathLike,
    *,
    dataset: Dataset | None = None,
    recipe: str | None = None,
    split: str = "test",
    data_root: str | None = None,
    batch_size: int | None = None,
    device: str | None = None,
    workers: int = 0,
    progress: bool = True,
    depth_saturated: str | None = None,
) -> dict[str, Any]:
    """Score a checkpoint: the paper's five metrics over ``dataset``, or over a recipe's ``split``.

    Args:
        checkpoint: an engine checkpoint (``best.pt``/``last.pt``) or a run folder (its ``best.pt``).
        dataset: samples at any size; they are resized to the run's network size. Overrides ``recipe``.
        recipe: recipe name (default: the run's); ``split`` and ``data_root`` select its data.
        batch_size: default: the run's evaluation batch size.
        device: default CUDA when available. Runs under ``torchrun`` too (scores summed over processes).
        depth_saturated: how the recipe's 16-bit depth reads the code 65535, ``"invalid"`` or ``"max"``
            (65.535 m, the SNE-RoadSeg authors' reading); default: the run's (``TrainConfig.depth_saturated``).

    Returns:
        ``{"accuracy", "precision", "recall", "fscore", "iou", "tp", "fp", "fn", "tn", "frames", "split",
        "checkpoint", "epoch"}``, and ``"depth_saturated"`` (the reading used) for a recipe of 16-bit depth.
    """
    info: DistInfo = init_distributed(device)
    try:
        model, cfg, ckpt = model_from_checkpoint(checkpoint, info.device)
        reading = None
        if dataset is None:
            if recipe is not None:
                cfg.recipe = recipe
            cfg.depth_saturated = _recipe(cfg).pick_saturated(depth_saturated, cfg.depth_saturated)
            dataset = recipe_split(cfg, split, data_root)
            reading = _recipe(cfg).depth_reading(cfg.depth_saturated)
        else:
            dataset = TransformedDataset(dataset, ResizeSample(cfg.size)) if cfg.size else dataset
        loader = make_eval_loader(dataset, batch_size or cfg.eval_batch_size or 1, info, workers)
        metrics = evaluate_model(
            model,
            loader,
            info.device,
            amp=cfg.amp,
            progress=progress and info.is_main,
            desc=f"evaluate {split}",
            source=f"checkpoint {ckpt.get('path', checkpoint)}",
        )
    finally:
        cleanup_distributed(info)
    metrics.update(split=split, checkpoint=str(Path(ckpt.get("path", checkpoint))), epoch=int(ckpt["epoch"]))
    if reading is not None:
        metrics["depth_saturated"] = reading
    return metrics


def _recipe(cfg: TrainConfig):
    from sne_kornia.engine.recipes import get_recipe

    if cfg.recipe is None:
        raise ValueError("this run was trained on data sets given in Python (no recipe): pass dataset=...")
    return get_recipe(cfg.recipe)
