"""Where a run's network is made: a :class:`TrainConfig` becomes a zoo model, and an engine checkpoint (its saved
configuration plus weights) becomes that model again.

Training, evaluation, prediction, the demo and the registration of a run in the zoo's hub all rebuild a network
through these functions, so a checkpoint means the same model everywhere. :func:`load_model` also takes a name
of the zoo's local registry (``sne-kornia zoo list``), for the commands that only run a network.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .checkpoint import CHECKPOINT_FORMAT, CheckpointError, check_finite_state, load_checkpoint
from .config import TrainConfig

__all__ = ["InferenceModel", "build_model", "load_model", "model_from_checkpoint", "weights_depth_saturated"]


def build_model(cfg: TrainConfig, *, with_weights: bool = True) -> nn.Module:
    """The zoo model a configuration describes (``with_weights=False``: no weight files are read).

    Raises:
        ValueError: ``cfg.model_kwargs`` holds a keyword the network does not take (the TypeError's message).
    """
    import zoo

    try:
        return zoo.create_model(
            cfg.arch,
            setup=cfg.setup,
            num_classes=cfg.num_classes,
            backbone=cfg.backbone,
            weights=cfg.weights if with_weights else None,
            backbone_weights=cfg.backbone_weights if with_weights else None,
            **cfg.model_kwargs,
        )
    except TypeError as exc:  # a keyword the network does not take (--model-kwargs): name the keywords given
        raise ValueError(f"model {cfg.arch!r} cannot be built with model_kwargs {cfg.model_kwargs}: {exc}") from exc


def model_from_checkpoint(
    checkpoint: str | os.PathLike | Mapping[str, Any],
    device: torch.device | str = "cpu",
    *,
    model_kwargs: Mapping[str, Any] | None = None,
) -> tuple[nn.Module, TrainConfig, dict[str, Any]]:
    """Rebuild the model of an engine checkpoint (from its saved configuration) and load its weights.

    Args:
        checkpoint: an engine checkpoint file, a run folder (its ``best.pt``), or a checkpoint already read
            (the dict :func:`~sne_kornia.engine.checkpoint.load_checkpoint` returns).
        device: where the model is put.
        model_kwargs: :func:`zoo.create_model` keywords merged over the run's (e.g. ``{"head": "official"}``);
            the weights must still fit the network they describe (the state_dict is loaded strictly).

    Returns:
        ``(model in eval mode on device, the run's TrainConfig, the checkpoint dict)``.

    Raises:
        CheckpointError: the file is missing or unreadable, or the checkpoint is not an engine checkpoint.
    """
    if isinstance(checkpoint, Mapping):
        if checkpoint.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"not an sne-kornia training checkpoint (expected format {CHECKPOINT_FORMAT!r})")
        ckpt = dict(checkpoint)
    else:
        ckpt = load_checkpoint(checkpoint)
    cfg = TrainConfig.from_dict(ckpt["config"])
    if model_kwargs:
        cfg.model_kwargs = {**cfg.model_kwargs, **dict(model_kwargs)}
    # The checkpoint holds every weight: the configuration's weight files are not read (they may be gone).
    model = build_model(cfg, with_weights=False)
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), cfg, ckpt


@dataclasses.dataclass
class InferenceModel:
    """A network ready to run and what is known of how it was trained (see :func:`load_model`).

    Attributes:
        model: the model in eval mode.
        size: the network input size ``(H, W)`` it was trained at, or ``None`` when unknown.
        amp: the mixed-precision mode to run it with (the run's; ``"off"`` for registry entries without one).
        recipe: the recipe of its training data, or ``None``.
        source: ``"checkpoint PATH"`` or ``"registry entry NAME"``, for messages.
        epoch: the epoch of the checkpoint, or ``None`` when unknown.
        config: the run's :class:`TrainConfig` when known (checkpoints; registry entries made from a run).
        depth_saturated: how its training data read the 16-bit depth code 65535 (``"invalid"`` or ``"max"``,
            :data:`~sne_kornia.data.kitti.SATURATED_CHOICES`) when recorded: the card's ``input``
            ``depth_saturated`` (the authors' imported model: ``"max"``), else the run's configuration; ``None``
            when neither says (the default reading, ``"invalid"``).
    """

    model: nn.Module
    size: tuple[int, int] | None
    amp: str
    recipe: str | None
    source: str
    epoch: int | None
    config: TrainConfig | None
    depth_saturated: str | None = None


def load_model(
    source: str | os.PathLike,
    device: torch.device | str = "cpu",
    *,
    model_kwargs: Mapping[str, Any] | None = None,
    registry_root: str | os.PathLike | None = None,
) -> InferenceModel:
    """A model for inference from an engine checkpoint, a run folder, or a registry entry's name.

    A path that exists is read as a checkpoint (a run folder: its ``best.pt``); otherwise ``source`` is looked up
    in the zoo's local registry (:mod:`zoo.hub`), whose card rebuilds the network.

    Args:
        source: ``best.pt`` / ``last.pt``, a run folder, or a registry name (``sne-kornia zoo list``).
        device: where the model is put.
        model_kwargs: :func:`zoo.create_model` keywords merged over the checkpoint's or card's.
        registry_root: the registry folder (default :func:`zoo.hub.store.default_root`).

    Raises:
        CheckpointError: no such file or folder and no registry entry of that name (close names listed), or a
            file that is not an engine checkpoint.
        RegistryError: the entry is damaged or its weights do not fit the network ``model_kwargs`` describe.
    """
    if model_kwargs is not None and not isinstance(model_kwargs, Mapping):
        raise ValueError(f"model_kwargs must be a dict of zoo.create_model keywords, got {model_kwargs!r}")
    path = Path(source).expanduser()
    if path.exists():
        model, cfg, ckpt = model_from_checkpoint(path, device, model_kwargs=model_kwargs)
        return InferenceModel(
            model,
            cfg.size,
            cfg.amp,
            cfg.recipe,
            f"checkpoint {ckpt['path']}",
            ckpt.get("epoch"),
            cfg,
            cfg.depth_saturated,
        )
    from zoo.hub.api import ModelRegistry, is_registry_name

    registry = ModelRegistry(registry_root)
    name = str(source)
    if not is_registry_name(name) or name.lower() not in registry:
        raise CheckpointError(f"checkpoint not found: {name!r} is {_nothing_there(name, registry)}")
    return _registry_model(registry, name.lower(), device, model_kwargs)


def _nothing_there(name: str, registry: Any) -> str:
    import difflib

    close = difflib.get_close_matches(name.lower(), registry.names(), n=5, cutoff=0.5)
    hint = f" (did you mean {', '.join(close)}?)" if close else " (`sne-kornia zoo list` lists them)"
    return f"neither a file nor a run folder, nor an entry of the model registry at {registry.root}{hint}"


def _registry_model(registry: Any, name: str, device: torch.device | str, model_kwargs: Mapping[str, Any] | None):
    model = registry.load(name, model_kwargs=model_kwargs)
    card = model.card
    # A NaN network gives all-road or no-road maps, not an error: refuse it as a checkpoint is refused.
    check_finite_state(model.net.state_dict(), registry.root / card.name / card.weights.get("file", ""))
    config = card.training.get("config")
    cfg = TrainConfig.from_dict(config) if isinstance(config, Mapping) else None
    size = card.input.get("size")
    epoch = card.training.get("epoch")
    return InferenceModel(
        model=model.to(device).eval(),
        size=(int(size[0]), int(size[1])) if size else None,
        amp=cfg.amp if cfg is not None else "off",
        recipe=card.training.get("recipe") or card.dataset,
        source=f"registry entry {card.name!r}",
        epoch=int(epoch) if epoch is not None else None,
        config=cfg,
        depth_saturated=card.input.get("depth_saturated") or (cfg.depth_saturated if cfg is not None else None),
    )


def weights_depth_saturated(weights: Any, registry_root: str | os.PathLike | None = None) -> str | None:
    """The depth reading (``"invalid"`` / ``"max"``) the registry entry named ``weights`` records in its card's
    ``input``, or ``None``: no such record, or ``weights`` is a file or state_dict (no card to read)."""
    if not isinstance(weights, str) or Path(weights).expanduser().exists():
        return None
    from zoo.hub.api import ModelRegistry, is_registry_name

    registry = ModelRegistry(registry_root)
    if not is_registry_name(weights) or weights.lower() not in registry:
        return None  # zoo.create_model reports the unknown name when it loads the weights
    return registry.card(weights.lower()).input.get("depth_saturated")
