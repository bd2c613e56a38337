"""Models in and out of the local weights store: :class:`ModelRegistry` and the functions ``zoo`` exports.

A model entry holds the state_dict of the network (``SegmentationModel.net``, the zoo's key layout; the SNE and
the input normalisation are configuration, recorded in the card); a backbone entry holds the ImageNet state_dict
as given. Where the folder is and how writes stay atomic: :mod:`zoo.hub.store`.

Example:
    >>> import tempfile, zoo
    >>> root = tempfile.mkdtemp()
    >>> model = zoo.create_model("unet", setup="rgb", base_width=4)
    >>> card = zoo.save_pretrained(model, "my-roadseg", card={"dataset": "kitti"}, root=root)
    >>> zoo.list_pretrained(root=root)
    ['my-roadseg']
    >>> zoo.load("my-roadseg", root=root).setup
    'rgb'
    >>> [c.name for c in zoo.search_pretrained(dataset="kitti", root=root)]
    ['my-roadseg']
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from zoo._weights import WeightsError, load_into
from zoo.hub.cards import CARD_FORMAT, ModelCard, card_from_model, check_name
from zoo.hub.checks import check_kind
from zoo.hub.errors import RegistryError
from zoo.hub.importers import FileDescription, backbone_entry, file_source, model_entry
from zoo.hub.rebuild import build_from_card, check_rebuild
from zoo.hub.store import WeightsStore

__all__ = [
    "ModelRegistry",
    "check_can_register",
    "get_card",
    "import_weights",
    "is_registry_name",
    "list_pretrained",
    "load",
    "missing_name_message",
    "remove_pretrained",
    "resolve_name",
    "save_pretrained",
    "search_pretrained",
    "verify_pretrained",
]


class ModelRegistry(WeightsStore):
    """The store in one folder, with models in and out; the module-level functions use ``ModelRegistry(root)``.

    Args:
        root: the registry folder; ``None`` gives :func:`zoo.hub.store.default_root` (read when the object is made).
    """

    def load(
        self,
        name: str,
        *,
        device: str | torch.device | None = None,
        verify: bool = True,
        model_kwargs: Mapping[str, Any] | None = None,
    ) -> nn.Module:
        """The model of entry ``name``, rebuilt from its card, weights checked and loaded, in eval mode.

        The card is attached as ``model.card`` (with ``model_kwargs`` applied, if given).

        Args:
            name: the entry.
            device: where to put the model.
            verify: check the weights' sha256 (the size and the tensor list are always checked).
            model_kwargs: :func:`zoo.create_model` keywords that replace the card's record: network options, and
                ``rgb_normalization``, ``depth_scale``, ``sne`` (the input pipeline); the weights must still fit.

        Raises:
            ModelNotFoundError: no such entry (close matches listed).
            RegistryError: damaged weights, or a card that does not match them (or the network ``model_kwargs``
                make), or a backbone entry.
            ValueError: ``model_kwargs`` is not a dict.
        """
        if model_kwargs is not None and not isinstance(model_kwargs, Mapping):
            raise ValueError(f"model_kwargs must be a dict of zoo.create_model keywords, got {model_kwargs!r}")
        card, state, path = self.read(name, verify)
        check_kind(card, "model")
        if model_kwargs:
            card = _with_model_kwargs(card, model_kwargs)
        model = build_from_card(card)
        try:
            load_into(model.net, state, source=f"registry entry {card.name!r} ({path})")
        except WeightsError as exc:
            raise RegistryError(str(exc)) from exc
        model.card = card
        if device is not None:
            model = model.to(device)
        return model.eval()

    def verify(self, name: str) -> list[str]:
        """Check entry ``name`` fully; the list of checks passed, or a :class:`RegistryError` naming the problem.

        Checks: the card, the file's size and sha256, that the file reads and holds exactly the tensors (names,
        dtypes, shapes) the card lists, and that the model the card describes -- rebuilt on the ``meta`` device --
        has exactly those keys and shapes (for backbones: that a zoo network takes them as backbone weights).
        """
        card, state, path = self.read(name, verify=True)
        done = [
            f"card {CARD_FORMAT}",
            f"size {path.stat().st_size} bytes",
            f"sha256 {card.weights['sha256']}",
            f"{len(state)} tensors match the card",
        ]
        done.append(check_rebuild(card, state, path))
        return done

    def save(
        self,
        model: nn.Module,
        name: str,
        *,
        card: ModelCard | Mapping[str, Any] | None = None,
        overwrite: bool = False,
        format: str = "safetensors",
    ) -> ModelCard:
        """Store a :class:`zoo.SegmentationModel` (see :func:`save_pretrained`)."""
        base = card_from_model(model, name, card)
        state = {k: v.detach().cpu() for k, v in model.net.state_dict().items()}
        return self.save_state_dict(state, base, overwrite=overwrite, format=format)

    def import_file(self, path: str | os.PathLike, name: str, **options: Any) -> ModelCard:
        """Register a weights file in this folder: :func:`import_weights` with ``root`` = this registry's
        folder (``options`` are its keyword arguments)."""
        return import_weights(path, name, root=self.root, **options)


# -- the functions zoo exports ---------------------------------------------------------------------------------


def save_pretrained(
    model: nn.Module,
    name: str,
    *,
    card: ModelCard | Mapping[str, Any] | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    format: str = "safetensors",
) -> ModelCard:
    """Store a model in the registry under ``name``, with a card.

    Args:
        model: a :class:`zoo.SegmentationModel` from :func:`zoo.create_model` (which records how to rebuild it).
        name: the entry name (see :func:`zoo.hub.cards.check_name`).
        card: extra card fields (``dataset="kitti"``, ``description``, ``training={"recipe": ...}``, ``scores``,
            ``input={"size": [H, W]}``...); dict fields are merged into what the model tells.
        root: the registry folder (default: :func:`zoo.hub.store.default_root`).
        overwrite: replace an existing entry of that name (otherwise an error).
        format: ``"safetensors"`` or ``"torch"``.

    Returns:
        the card as stored (with the weights' sha256, size and tensor list).

    Raises:
        RegistryError: the name exists (without ``overwrite``), or the weights do not fit the card.
        ValueError: a bad name, card field or format.
    """
    return ModelRegistry(root).save(model, name, card=card, overwrite=overwrite, format=format)


def load(
    name: str,
    *,
    root: str | os.PathLike | None = None,
    device: str | torch.device | None = None,
    verify: bool = True,
    model_kwargs: Mapping[str, Any] | None = None,
) -> nn.Module:
    """The :class:`zoo.SegmentationModel` of registry entry ``name``, rebuilt from its card, in eval mode.

    Args:
        name: the entry.
        root: the registry folder (default: :func:`zoo.hub.store.default_root`).
        device: where to put the model.
        verify: check the weights' sha256 (the size and the tensor list are always checked).
        model_kwargs: options that replace the card's (see :meth:`ModelRegistry.load`), e.g.
            ``{"rgb_normalization": "none"}``.

    Raises:
        ModelNotFoundError: no such entry (close matches listed).
        RegistryError: the entry is damaged, its card does not match its weights, or it is a backbone entry.
    """
    return ModelRegistry(root).load(name, device=device, verify=verify, model_kwargs=model_kwargs)


def list_pretrained(pattern: str = "*", *, root: str | os.PathLike | None = None, kind: str | None = None) -> list[str]:
    """Sorted names of the registry entries matching a shell-style ``pattern`` (and ``kind``).

    An entry whose card cannot be read is left out with a :class:`zoo.hub.errors.RegistryWarning` naming the card
    file (``sne-kornia zoo verify`` reports it, :meth:`ModelRegistry.scan` returns it): one damaged entry does not
    hide the others.
    """
    return [c.name for c in ModelRegistry(root).cards(pattern) if kind is None or c.kind == kind]


def search_pretrained(
    *,
    architecture: str | None = None,
    setup: str | None = None,
    dataset: str | None = None,
    backbone: str | None = None,
    kind: str | None = None,
    pattern: str = "*",
    root: str | os.PathLike | None = None,
) -> list[ModelCard]:
    """Cards of the entries matching every criterion given, e.g. ``search_pretrained(architecture="roadseg",
    setup="sne-rgbd", dataset="kitti")``; unreadable entries are left out with a warning, as in
    :func:`list_pretrained`."""
    return ModelRegistry(root).search(
        architecture=architecture, setup=setup, dataset=dataset, backbone=backbone, kind=kind, pattern=pattern
    )


def get_card(name: str, *, root: str | os.PathLike | None = None) -> ModelCard:
    """The card of registry entry ``name``."""
    return ModelRegistry(root).card(name)


def verify_pretrained(name: str, *, root: str | os.PathLike | None = None) -> list[str]:
    """Check entry ``name`` (see :meth:`ModelRegistry.verify`); raises :class:`RegistryError` on a problem."""
    return ModelRegistry(root).verify(name)


def remove_pretrained(name: str, *, root: str | os.PathLike | None = None) -> None:
    """Delete registry entry ``name``."""
    ModelRegistry(root).remove(name)


def import_weights(
    path: str | os.PathLike,
    name: str,
    *,
    backbone: bool = False,
    arch: str | None = None,
    setup: str | None = None,
    encoder: str | None = None,
    num_classes: int | None = None,
    sne: Mapping[str, Any] | None = None,
    rgb_normalization: str | None = None,
    depth_scale: float | None = None,
    model_kwargs: Mapping[str, Any] | None = None,
    card: Mapping[str, Any] | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    format: str = "safetensors",
) -> ModelCard:
    """Register a weights file under ``name``.

    What the file is, is recognised from its contents:

    - the SNE-RoadSeg authors' released checkpoint (e.g. ``kitti_net_RoadSeg.pth``, keys ``encoder_rgb_*``,
      ``encoder_another_*``, ``conv{i}_{j}.*``, ``up{i}_{j}.*``, ``final.*``): RoadSeg of the ResNet depth its
      stages have, the official head (BN+ReLU on the logits), ``sne=dict(official=True)`` (their SNE) for
      SNE-RGBD, and their input convention (rgb / 255, no mean/std, 384x1248; see
      :data:`zoo.hub.importers.AUTHORS_INPUT_NOTE`). ``load(name)`` then predicts what their network predicts on
      the same network inputs.
    - with ``backbone=True``: a torchvision or timm ImageNet ResNet / VGG / DenseNet state_dict, stored as a
      backbone entry for ``create_model(..., backbone_weights=name)``.
    - otherwise a state_dict of a zoo network (or of a SegmentationModel), described by ``arch``, ``setup``,
      ``encoder`` (the network's backbone), ``num_classes``, ``sne``, ``rgb_normalization``, ``depth_scale`` and
      ``model_kwargs`` (the :func:`zoo.create_model` arguments).

    An sne-kornia training checkpoint (``best.pt``) is the engine's to import:
    :func:`sne_kornia.engine.import_checkpoint` (``sne-kornia zoo import`` calls it).

    Args:
        card: extra card fields (``dataset``, ``description``, ``training``, ``scores``...).

    Raises:
        FileNotFoundError: no such file.
        WeightsError: the file is unreadable, empty, a training checkpoint, or does not fit what it was
            recognised / described as (the message names the file).
        RegistryWriteError: the disk is full or the file system failed (nothing was changed).
    """
    registry = ModelRegistry(root)
    path = Path(path).expanduser()
    check_name(name)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    source = file_source(path)
    if backbone:
        state, entry = backbone_entry(path, name, source, arch=arch, card=card)
        return registry.save_state_dict(state, entry, overwrite=overwrite, format=format)
    described = FileDescription(
        arch=arch,
        setup=setup,
        encoder=encoder,
        num_classes=num_classes,
        sne=sne,
        rgb_normalization=rgb_normalization,
        depth_scale=depth_scale,
        model_kwargs=model_kwargs,
    )
    model, entry = model_entry(path, name, source, described, card=card)
    return registry.save(model, name, card=entry, overwrite=overwrite, format=format)


def _with_model_kwargs(card: ModelCard, model_kwargs: Mapping[str, Any]) -> ModelCard:
    """``card`` with ``model_kwargs`` in place of what it records.

    The card keeps the input pipeline and the SNE apart from the network's options: a keyword for those
    replaces the card's record of them (left among the network options, the card's record would win)."""
    extra = dict(model_kwargs)
    inputs = {**card.input, **{k: extra.pop(k) for k in ("rgb_normalization", "depth_scale") if k in extra}}
    sne = extra.pop("sne", card.sne)
    return dataclasses.replace(card, model_kwargs={**card.model_kwargs, **extra}, input=inputs, sne=sne)


# -- for the engine and the factory ----------------------------------------------------------------------------


def check_can_register(name: str, *, root: str | os.PathLike | None = None, overwrite: bool = False) -> str:
    """The canonical ``name`` if an entry may be saved under it (the engine checks before training, not after).

    Raises:
        ValueError: an invalid name. RegistryError: the entry exists and ``overwrite`` is False.
    """
    key = check_name(name)
    registry = ModelRegistry(root)
    if key in registry and not overwrite:
        raise RegistryError(
            f"registry entry {key!r} already exists in {registry.root}; choose another name or "
            "overwrite it (--overwrite)"
        )
    return key


def is_registry_name(value: str) -> bool:
    """Whether ``value`` reads as a registry name rather than a file path (no folder separators)."""
    if os.sep in value or (os.altsep and os.altsep in value):
        return False
    try:
        check_name(value)
    except ValueError:
        return False
    return True


def resolve_name(value: str, *, kind: str) -> tuple[dict[str, Tensor] | Path, str] | None:
    """For the factory: the checked weights of registry entry ``value`` of ``kind`` (a state_dict for
    ``"model"``, the file path for ``"backbone"``) and a description; ``None`` when ``value`` names no entry."""
    if not is_registry_name(value):
        return None
    key = check_name(value)
    registry = ModelRegistry()
    if key not in registry:
        return None
    source = f"registry entry {key!r} ({registry.root / key}; zoo.load({key!r}) builds the model its card describes)"
    if kind == "backbone":
        return registry.weights_path(key, kind="backbone"), source
    return registry.state_dict(key, kind="model"), source


def missing_name_message(value: str) -> str:
    """ " ...; no registry entry of that name" with close matches, for the factory's file-not-found errors."""
    registry = ModelRegistry()
    close = difflib.get_close_matches(str(value).lower(), registry.names(), n=5, cutoff=0.5)
    return f"no such file, and no entry {value!r} in the model registry at {registry.root}" + (
        f" (did you mean {', '.join(close)}?)" if close else ""
    )
