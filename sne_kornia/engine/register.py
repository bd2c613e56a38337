"""Where a checkpoint becomes a registry entry: a training run's model, rebuilt from its configuration, stored in
the zoo's local weights store (:mod:`zoo.hub`) with a card that records the run.

The store keeps models and cards and knows nothing of runs; reading the engine's checkpoint and configuration is
done here. ``TrainConfig(register_as=NAME)`` (``sne-kornia train --register NAME``) calls :func:`register_run`
at the end of a run; ``sne-kornia zoo import best.pt`` calls :func:`import_checkpoint`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torch import nn

from .build import model_from_checkpoint
from .config import TrainConfig

if TYPE_CHECKING:
    from zoo.hub.cards import ModelCard

# zoo (every network, timm) is imported when a run is registered, not with the engine.

__all__ = ["import_checkpoint", "register_run"]


def register_run(
    run: str | os.PathLike,
    name: str,
    *,
    card: Mapping[str, Any] | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    format: str = "safetensors",
) -> ModelCard:
    """Register the best checkpoint of a training run (its folder, or a checkpoint file) under ``name``.

    The card records the run's data set (its recipe), configuration and input size, its best validation scores and,
    when the run has finished (``result.json`` beside the checkpoint), its test scores.

    Args:
        run: the run folder (holding ``best.pt``) or a checkpoint file.
        name: the entry name (see :func:`zoo.hub.cards.check_name`).
        card: extra card fields, merged into what the run tells.
        root: the registry folder (default: :func:`zoo.hub.store.default_root`).
        overwrite: replace an existing entry of that name.
        format: ``"safetensors"`` or ``"torch"``.

    Raises:
        CheckpointError: no checkpoint there. RegistryError: the name is taken (without ``overwrite``).
    """
    model, cfg, ckpt = model_from_checkpoint(run)
    scores: dict[str, Any] = {}
    if ckpt.get("best_val"):
        scores["val"] = dict(ckpt["best_val"])
    result_file = Path(ckpt["path"]).parent / "result.json"
    if result_file.is_file():
        result = json.loads(result_file.read_text())
        if result.get("test_metrics"):
            scores["test"] = result["test_metrics"]
    return _save(model, name, _run_fields(cfg, ckpt, scores), card, root, overwrite, format)


def import_checkpoint(
    path: str | os.PathLike,
    name: str,
    *,
    card: Mapping[str, Any] | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    format: str = "safetensors",
) -> ModelCard:
    """Register an engine checkpoint file as an imported file: the card records the run's configuration and
    validation scores, and the file it came from (path, sha256; layout ``sne-kornia-checkpoint``).

    Raises:
        FileNotFoundError: no such file. CheckpointError: not an engine checkpoint.
    """
    from zoo.hub.cards import check_name
    from zoo.hub.importers import file_source

    path = Path(path).expanduser()
    check_name(name)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    source = {**file_source(path), "layout": "sne-kornia-checkpoint"}
    model, cfg, ckpt = model_from_checkpoint(path)
    scores = {"val": dict(ckpt["best_val"])} if ckpt.get("best_val") else {}
    return _save(model, name, {"source": source, **_run_fields(cfg, ckpt, scores)}, card, root, overwrite, format)


def _run_fields(cfg: TrainConfig, ckpt: Mapping[str, Any], scores: dict[str, Any]) -> dict[str, Any]:
    """The card fields a run tells: its data set (the recipe's), training (recipe, epoch, configuration), scores,
    input size."""
    from zoo.hub.cards import json_ready

    training = {
        "recipe": cfg.recipe,
        "epoch": int(ckpt.get("epoch", 0)),
        "config": json_ready(cfg.to_dict(), "the training configuration"),
    }
    fields: dict[str, Any] = {
        "dataset": cfg.recipe,
        "training": training,
        "scores": json_ready(scores, "the run's scores"),
    }
    if cfg.size is not None:
        fields["input"] = {"size": list(cfg.size)}
    if cfg.depth_saturated is not None:  # how its data read the depth code 65535: evaluate reads it so again
        fields["input"] = {**fields.get("input", {}), "depth_saturated": cfg.depth_saturated}
    return fields


def _save(
    model: nn.Module,
    name: str,
    fields: dict[str, Any],
    card: Mapping[str, Any] | None,
    root: str | os.PathLike | None,
    overwrite: bool,
    format: str,
) -> ModelCard:
    from zoo.hub.api import ModelRegistry
    from zoo.hub.cards import card_from_model, merge_card

    # The run's fields replace what the model tells (its input size replaces the default input record, which
    # card_from_model merges back on save); the caller's card is merged on top.
    base = dataclasses.replace(card_from_model(model, name, None), **fields)
    return ModelRegistry(root).save(model, name, card=merge_card(base, card), overwrite=overwrite, format=format)
