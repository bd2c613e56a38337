"""Importers: a weights file becomes what the store keeps, a model (or a backbone state_dict) and its card.

- the SNE-RoadSeg authors' released checkpoint: RoadSeg of the depth its keys tell, their head and SNE, and their
  input convention (:data:`AUTHORS_INPUT_NOTE`; ``input.depth_saturated = "max"``: their loader reads the 16-bit
  depth code 65535 as 65.535 m, and evaluate / predict / train through a KITTI recipe read it so too);
- a torchvision / timm ImageNet ResNet, VGG or DenseNet: a backbone entry;
- a state_dict of a zoo network, described by the caller (``arch``, ``setup``...).

An engine training checkpoint is refused here with a pointer: rebuilding its model from the run's configuration
is the engine's job (:func:`sne_kornia.engine.import_checkpoint`, ``sne-kornia zoo import``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from zoo._weights import WeightsError, load_state_dict_file
from zoo.hub.cards import ModelCard, card_from_model, merge_card
from zoo.hub.checks import sha256_file
from zoo.hub.layouts import identify_backbone, identify_checkpoint, is_training_checkpoint
from zoo.model import DEFAULT_DEPTH_SCALE

__all__ = ["AUTHORS_INPUT_NOTE", "FileDescription", "backbone_entry", "file_source", "model_entry"]

#: What "the same input" means for the authors' checkpoint (recorded in the card of an import).
AUTHORS_INPUT_NOTE = (
    "The SNE-RoadSeg authors' network inputs: rgb = the RGB image resized to 384x1248 (H x W) and divided by 255 "
    "(no mean/std); another = surface normals from their SNE (sne_kornia: SNE(official=True)) of the metric "
    "depth. model(rgb=rgb01, depth=depth_m, camera_matrix=K) at 384x1248 equals their network run on rgb01 and "
    "the official normals of that same depth. Their data loader computes the normals at the original image size "
    "and then resizes them to 384x1248; to reproduce that pipeline exactly, compute "
    "SNE(official=True)(depth_full, K_full), resize it to 384x1248 as they do, and call model.net(rgb01, normals)."
)


def file_source(path: Path) -> dict[str, Any]:
    """The card's ``source`` record of an imported file: its absolute path, its name and its sha256."""
    return {"file": str(path.resolve()), "filename": path.name, "sha256": sha256_file(path)}


def backbone_entry(
    path: Path, name: str, source: dict[str, Any], *, arch: str | None = None, card: Mapping[str, Any] | None = None
) -> tuple[dict[str, Tensor], ModelCard]:
    """The ImageNet state_dict of ``path`` and its backbone card (``arch``, if given, must be what it holds)."""
    state = _read_state(path)
    try:
        found, framework = identify_backbone(state)
    except WeightsError as exc:
        raise WeightsError(f"{path}: {exc}") from exc
    if arch is not None and arch.lower() != found:
        raise WeightsError(f"{path} holds {found} weights, not {arch}")
    source = {**source, "framework": framework, "layout": "imagenet"}
    base = ModelCard(
        name=name, kind="backbone", architecture=found, description=f"ImageNet {found} ({framework})", source=source
    )
    return state, merge_card(base, card)


@dataclasses.dataclass(frozen=True)
class FileDescription:
    """What the caller says a model weights file is: the :func:`zoo.import_weights` arguments of that name.

    For the authors' RoadSeg checkpoint, which tells its own architecture, setup, backbone and classes, the given
    ones must agree with it; for a zoo state_dict, ``arch`` and ``setup`` are needed and the rest are the
    :func:`zoo.create_model` arguments (None: the importer's default, see :func:`model_entry`).
    """

    arch: str | None = None
    setup: str | None = None
    encoder: str | None = None
    num_classes: int | None = None
    sne: Mapping[str, Any] | None = None
    rgb_normalization: str | None = None
    depth_scale: float | None = None
    model_kwargs: Mapping[str, Any] | None = None


def model_entry(
    path: Path,
    name: str,
    source: dict[str, Any],
    described: FileDescription,
    *,
    card: Mapping[str, Any] | None = None,
) -> tuple[nn.Module, ModelCard]:
    """A :class:`zoo.SegmentationModel` holding the weights of ``path``, and its card (the file's layout in
    ``source``, what the file tells, then ``card``).

    Defaults where ``described`` leaves a field None: the authors' checkpoint gets their head, their SNE for
    SNE-RGBD, no RGB normalisation; a zoo state_dict 2 classes and ImageNet normalisation; both the default
    depth scale.
    """
    model, info = _model_from_file(path, described)
    source = {**source, "layout": info.pop("layout")}
    base = dataclasses.replace(card_from_model(model, name, None), source=source, **info)
    return model, merge_card(base, card)


def _model_from_file(path: Path, described: FileDescription) -> tuple[nn.Module, dict[str, Any]]:
    """A model holding the weights of ``path``, and the card fields the file tells (its layout first)."""
    # zoo.factory resolves registry names through this package, so it is imported when first needed.
    from zoo.factory import create_model

    if is_training_checkpoint(path):
        raise WeightsError(
            f"{path} is an sne-kornia training checkpoint: its model is rebuilt from the run's "
            "configuration by the engine: sne_kornia.engine.import_checkpoint(path, name) (or "
            "register_run for a whole run), or `sne-kornia zoo import`"
        )
    state = _read_state(path)
    try:
        found = identify_checkpoint(state)
    except WeightsError as exc:
        raise WeightsError(f"{path}: {exc}") from exc
    d = described
    depth_scale = d.depth_scale if d.depth_scale is not None else DEFAULT_DEPTH_SCALE
    if found is not None and found["layout"] == "sne-roadseg-authors":
        for given, key in (
            (d.arch, "architecture"),
            (d.setup, "setup"),
            (d.encoder, "backbone"),
            (d.num_classes, "num_classes"),
        ):
            if given is not None and str(given).lower() != str(found[key]).lower():
                raise WeightsError(f"{path} is the authors' RoadSeg checkpoint of {key} {found[key]!r}, not {given!r}")
        kwargs = {"head": "official", **dict(d.model_kwargs or {})}
        settings = dict(d.sne) if d.sne is not None else ({"official": True} if found["setup"] == "sne-rgbd" else None)
        model = create_model(
            "roadseg",
            setup=found["setup"],
            num_classes=found["num_classes"],
            backbone=found["backbone"],
            sne=settings,
            rgb_normalization=d.rgb_normalization or "none",
            depth_scale=depth_scale,
            **kwargs,
        )
        _load(model, _with_counters(model.net.convert_state_dict(state), model.net), path)
        info = {
            "layout": found["layout"],
            # their loader reads the depth code 65535 as 65.535 m: the recipes' KITTI data sets do so for this model
            "input": {"size": [384, 1248], "depth_saturated": "max", "notes": AUTHORS_INPUT_NOTE},
            "description": f"SNE-RoadSeg (Fan et al., ECCV 2020), the authors' released {found['backbone']} weights",
            "dataset": "kitti" if "kitti" in path.name.lower() else None,
            "training": {"recipe": "the authors' release (SNE-RoadSeg, ECCV 2020)"},
        }
        return model, info

    if d.arch is None or d.setup is None:
        raise ValueError(
            f"{path}: not the authors' RoadSeg layout nor an sne-kornia training checkpoint; say what "
            "it is with arch= and setup= (--arch, --setup), and encoder= / num_classes= if needed"
        )
    model = create_model(
        d.arch,
        setup=d.setup,
        num_classes=d.num_classes or 2,
        backbone=d.encoder,
        sne=d.sne,
        rgb_normalization=d.rgb_normalization or "imagenet",
        depth_scale=depth_scale,
        **dict(d.model_kwargs or {}),
    )
    _load(model, state, path)
    return model, {"layout": "sne-kornia"}


def _read_state(path: Path) -> dict[str, Tensor]:
    """The state_dict of ``path``, refused when it holds no tensor (nothing to import)."""
    state = load_state_dict_file(path)
    if not state:
        raise WeightsError(f"weights file {path} holds no tensors (an empty state_dict): nothing to import")
    return state


def _load(model: nn.Module, state: Mapping[str, Tensor], path: Path) -> None:
    """:func:`zoo.factory.load_weights`, its errors naming ``path`` (it was given the tensors, not the file)."""
    from zoo.factory import load_weights

    try:
        load_weights(model, state)
    except WeightsError as exc:
        text = str(exc)
        named = text.replace("the given state_dict", str(path), 1) if str(path) not in text else text
        raise WeightsError(named if str(path) in named else f"{path}: {text}") from exc


def _with_counters(state: Mapping[str, Tensor], net: nn.Module) -> dict[str, Tensor]:
    """``state`` plus any BatchNorm ``num_batches_tracked`` counter of ``net`` it lacks, as zero: counters, not
    weights, that files from PyTorch < 0.4.1 (the authors' among them) do not have."""
    out = dict(state)
    for key, value in net.state_dict().items():
        if key.endswith(".num_batches_tracked") and key not in out:
            out[key] = torch.zeros_like(value)
    return out
