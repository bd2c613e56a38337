"""Model cards: the JSON record kept next to every weights file of the local model registry.

A card says what the weights are (a whole model or an ImageNet backbone), how to rebuild the model they belong to
(everything :func:`zoo.create_model` needs), what input the model expects (size, RGB normalisation, depth scale,
SNE settings), what data set it was trained on (``dataset``), where it comes from (training recipe, or an
imported file) and how well it scores, and it pins the weights file itself (its name in the entry's folder,
sha256, size in bytes, and the name, dtype and shape of every tensor).

Format ``sne-kornia-model-card/2`` (:data:`CARD_FORMAT`); cards of format ``/1`` still load: their data set was
``training["dataset"]``, now the ``dataset`` field (a card given as ``training={"dataset": ...}`` is read the
same way).

:func:`card_from_model` writes what a :class:`zoo.SegmentationModel` tells about itself; :func:`merge_card` adds
what the caller knows (data set, scores, description).

Example:
    >>> card = ModelCard(name="demo", kind="model", architecture="roadseg", setup="rgb", backbone="resnet18")
    >>> ModelCard.from_dict(card.to_dict()).architecture
    'roadseg'
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from torch import Tensor

from zoo._weights import WeightsError

__all__ = [
    "CARD_FORMAT",
    "CARD_KINDS",
    "READ_FORMATS",
    "STORE_FIELDS",
    "ModelCard",
    "card_from_model",
    "check_name",
    "json_ready",
    "merge_card",
    "sne_settings",
    "tensor_manifest",
]

#: Written into every card; readers refuse cards of another major format.
CARD_FORMAT = "sne-kornia-model-card/2"
#: Formats this version reads (older ones are brought to :data:`CARD_FORMAT` as they load).
READ_FORMATS = ("sne-kornia-model-card/1", CARD_FORMAT)
#: ``"model"``: a whole :class:`zoo.SegmentationModel` network; ``"backbone"``: ImageNet encoder weights.
CARD_KINDS = ("model", "backbone")
_NAME = re.compile(r"^[a-z0-9][a-z0-9._-]{0,99}$")
# weights.file: a plain file name in the entry's folder (no folder part, nothing to climb out of it with).
_FILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$")
# input.depth_saturated: sne_kornia.data.kitti.SATURATED_CHOICES (the zoo is usable without the data package)
_DEPTH_READINGS = ("invalid", "max")


def check_name(name: str) -> str:
    """The canonical (lower-case) form of a registry entry name, or a ``ValueError`` saying what is allowed.

    Example:
        >>> check_name("SNE-RoadSeg-KITTI")
        'sne-roadseg-kitti'
    """
    if not isinstance(name, str):
        raise ValueError(f"a registry name must be a string, got {type(name).__name__}")
    key = name.strip().lower()
    if not _NAME.match(key) or key.endswith(".") or ".." in key:
        raise ValueError(
            f"invalid registry name {name!r}: use 1-100 characters a-z, 0-9, '.', '_', '-', starting with a "
            "letter or digit (e.g. 'sne-roadseg-kitti')"
        )
    return key


def tensor_manifest(state_dict: Mapping[str, Tensor]) -> dict[str, list]:
    """``{key: [dtype, [shape...]]}`` of a state_dict, sorted by key: what a card pins of its weights.

    Example:
        >>> import torch
        >>> tensor_manifest({"w": torch.zeros(2, 3)})
        {'w': ['float32', [2, 3]]}
    """
    return {k: [str(v.dtype).replace("torch.", ""), list(v.shape)] for k, v in sorted(state_dict.items())}


def _utc_now() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat()


@dataclass
class ModelCard:
    """The description of one registry entry (see the module docstring).

    Args:
        name: the entry name (lower case; see :func:`check_name`).
        kind: ``"model"`` or ``"backbone"``.
        architecture: the zoo network (``"roadseg"``...) for models; the backbone (``"resnet50"``...) for
            backbone entries.
        setup: the paper's setup of a model (``"sne-rgbd"``...).
        backbone: the network's encoder (``"resnet152"``...).
        num_classes: output channels of a model.
        sne: SNE settings of ``sne-*`` models (``{"official": True}`` for the authors' normals).
        model_kwargs: further :func:`zoo.create_model` keywords (e.g. RoadSeg's ``head="official"``).
        input: what the network expects: ``size`` ``[H, W]`` it was trained at, ``rgb_normalization``,
            ``depth_scale``, ``depth_saturated`` (how its data read the 16-bit depth code 65535: ``"invalid"``,
            no depth, the default when absent, or ``"max"``, 65.535 m as the SNE-RoadSeg authors read it; the
            recipes' KITTI data sets read it so for this model), and free-form ``notes``.
        dataset: the data set the weights were trained on (``"kitti"``...), if known.
        training: recipe and configuration the weights were trained with.
        scores: validation / test metrics (e.g. ``{"test": {"fscore": 0.97, ...}}``).
        source: where the weights came from (an imported file: its path, sha256 and key layout).
        description: one line for listings.
        weights: filled by the registry: ``file`` (a file name in the entry's folder), ``format``, ``sha256``,
            ``bytes``, ``tensors`` (:func:`tensor_manifest`).
        num_parameters: number of parameters (tensors that are not BatchNorm statistics / counters).
        created: ISO-8601 UTC creation time (set on save).
        versions: versions of sne-kornia and torch that wrote the entry.
        format: :data:`CARD_FORMAT`.
    """

    name: str
    kind: str = "model"
    architecture: str | None = None
    setup: str | None = None
    backbone: str | None = None
    num_classes: int | None = None
    sne: dict[str, Any] | None = None
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    input: dict[str, Any] = field(default_factory=dict)
    dataset: str | None = None
    training: dict[str, Any] = field(default_factory=dict)
    scores: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    weights: dict[str, Any] = field(default_factory=dict)
    num_parameters: int | None = None
    created: str = ""
    versions: dict[str, str] = field(default_factory=dict)
    format: str = CARD_FORMAT

    def __post_init__(self) -> None:
        self.name = check_name(self.name)
        if self.kind not in CARD_KINDS:
            raise ValueError(f"card {self.name!r}: kind must be one of {CARD_KINDS}, got {self.kind!r}")
        if self.format not in READ_FORMATS:
            raise ValueError(
                f"card {self.name!r}: unsupported card format {self.format!r} (this version reads "
                f"{', '.join(map(repr, READ_FORMATS))})"
            )
        self.format = CARD_FORMAT
        for attr in ("model_kwargs", "input", "training", "scores", "source", "weights", "versions"):
            value = getattr(self, attr)
            if not isinstance(value, Mapping):
                raise ValueError(f"card {self.name!r}: {attr} must be a dict, got {type(value).__name__}")
        self.dataset = _lift_dataset(self.dataset, self.training, f"card {self.name!r}")
        if "dataset" in self.training:
            self.training = {k: v for k, v in self.training.items() if k != "dataset"}
        file = self.weights.get("file")
        if file is not None and (not isinstance(file, str) or not _FILE_NAME.match(file)):
            raise ValueError(
                f"card {self.name!r}: weights.file must be the name of a file in the entry's own folder "
                f"(e.g. 'weights.safetensors'), not a path: got {file!r}"
            )
        reading = self.input.get("depth_saturated")
        if reading is not None and reading not in _DEPTH_READINGS:
            raise ValueError(
                f"card {self.name!r}: input.depth_saturated must be 'invalid' or 'max' (how 16-bit depth reads "
                f"the code 65535), got {reading!r}"
            )
        if self.sne is not None and not isinstance(self.sne, Mapping):
            raise ValueError(f"card {self.name!r}: sne must be a dict of SNE settings or null, got {self.sne!r}")
        if self.kind == "model" and self.architecture is not None and self.setup is None:
            raise ValueError(f"card {self.name!r}: a model card needs a setup")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "card") -> ModelCard:
        """A card from its JSON dict; unknown or missing fields raise naming ``where``."""
        if not isinstance(data, Mapping):
            raise WeightsError(f"{where} is not a JSON object")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise WeightsError(f"{where} has unknown fields {unknown} (known: {sorted(known)})")
        if "name" not in data:
            raise WeightsError(f"{where} has no 'name'")
        try:
            return cls(**dict(data))
        except (TypeError, ValueError) as exc:
            raise WeightsError(f"{where} is invalid: {exc}") from exc

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"

    @classmethod
    def load(cls, path: str | os.PathLike) -> ModelCard:
        """Read a card file; a missing, truncated or malformed file raises :class:`zoo.WeightsError`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError as exc:
            raise WeightsError(f"model card not found: {path}") from exc
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise WeightsError(f"model card {path} is unreadable or not valid JSON: {exc}") from exc
        return cls.from_dict(data, where=f"model card {path}")

    def stamped(self, **updates: Any) -> ModelCard:
        """A copy with ``updates`` applied and ``created`` / ``versions`` set to now and this installation."""
        import torch

        try:
            from sne_kornia import __version__ as version
        except ImportError:  # the zoo used without the sne_kornia package
            version = "unknown"
        values = {"created": _utc_now(), "versions": {"sne_kornia": version, "torch": str(torch.__version__)}}
        values.update(updates)
        return dataclasses.replace(self, **values)

    def summary(self) -> str:
        """One line for listings."""
        if self.kind == "backbone":
            what = f"backbone {self.architecture}"
        else:
            what = f"{self.architecture}/{self.setup}" + (f"/{self.backbone}" if self.backbone else "")
        data = f" on {self.dataset}" if self.dataset else ""
        return what + data + (f": {self.description}" if self.description else "")


def _lift_dataset(dataset: Any, training: Mapping[str, Any], what: str) -> str | None:
    """The card's data set: ``dataset``, or ``training["dataset"]`` (cards of format /1 and callers that give it
    there); both given must agree."""
    old = training.get("dataset") if isinstance(training, Mapping) else None
    if dataset is not None and old is not None and str(dataset) != str(old):
        raise ValueError(
            f"{what}: dataset {dataset!r} and training['dataset'] {old!r} disagree (the card's data set "
            "is its 'dataset' field)"
        )
    value = dataset if dataset is not None else old
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{what}: dataset must be a non-empty string such as 'kitti', got {value!r}")
    return value


# -- building a card ---------------------------------------------------------------------------------------------

#: Fields the store fills in when it writes an entry; a caller's card never sets them.
STORE_FIELDS = ("weights", "format", "created", "versions", "num_parameters")


def json_ready(value: Any, what: str) -> Any:
    """``value`` as it reads back from JSON (tuples become lists), or a ``ValueError`` naming ``what``."""
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be JSON-serialisable for the model card: {exc}") from exc


def sne_settings(sne: Any) -> dict[str, Any] | None:
    """The settings of an :class:`sne_kornia.normals.estimate.SNE` module, as ``SNE(**settings)`` takes them."""
    if sne is None:
        return None
    from sne_kornia.normals.estimate import SNE

    if not isinstance(sne, SNE):
        raise ValueError(
            f"the model's SNE is a {type(sne).__name__}, not sne_kornia.normals.estimate.SNE: its "
            "settings cannot be recorded; give them in the card as card={'sne': {...}}"
        )
    return {
        "method": sne.method,
        "kernel": sne.kernel,
        "kernel_size": int(sne.kernel_size),
        "input_type": sne.input_type,
        "orientation": sne.orientation,
        "official": bool(sne.official),
    }


def merge_card(base: ModelCard, extra: ModelCard | Mapping[str, Any] | None) -> ModelCard:
    """``base`` with the fields given in ``extra`` (dicts such as ``training`` are merged key by key).

    Raises:
        ValueError: an unknown field, or one of :data:`STORE_FIELDS` set to something else than ``base`` has.
    """
    if extra is None:
        return base
    if isinstance(extra, ModelCard):
        extra = {k: v for k, v in extra.to_dict().items() if k not in ("weights", "created", "versions", "format")}
    known = {f.name for f in dataclasses.fields(ModelCard)}
    unknown = sorted(set(extra) - known)
    if unknown:
        raise ValueError(f"unknown model card fields {unknown}; known: {sorted(known - {'format'})}")
    extra = dict(extra)
    training = extra.get("training")
    if isinstance(training, Mapping) and "dataset" in training:  # the caller's data set replaces the base's
        extra["dataset"] = _lift_dataset(extra.get("dataset"), training, "the model card given")
        extra["training"] = {k: v for k, v in training.items() if k != "dataset"}
    for locked in STORE_FIELDS:
        if locked in extra and extra[locked] != getattr(base, locked):
            raise ValueError(f"the model card field {locked!r} is set by the registry, not given")
    values = {}
    for key, value in extra.items():
        if key in STORE_FIELDS:
            continue
        current = getattr(base, key)
        if isinstance(current, dict) and isinstance(value, Mapping):
            value = {**current, **dict(value)}
        values[key] = json_ready(value, f"card field {key!r}")
    if "name" in values:
        values["name"] = base.name  # the entry name is the save name
    return dataclasses.replace(base, **values)


def card_from_model(model: Any, name: str, card: ModelCard | Mapping[str, Any] | None = None) -> ModelCard:
    """The card a :class:`zoo.SegmentationModel` tells about itself (how to rebuild it, what input it expects),
    with ``card`` merged in (another entry's card may serve as a template: its store fields do not carry over).

    Raises:
        ValueError: not a SegmentationModel, a card field that contradicts the model, or a model not made by
            :func:`zoo.create_model` without ``model_kwargs`` in the card.
    """
    from zoo.model import IMAGENET_MEAN, IMAGENET_STD, SegmentationModel

    if not isinstance(model, SegmentationModel):
        raise ValueError(
            f"save_pretrained takes a zoo.SegmentationModel (from zoo.create_model), got {type(model).__name__}"
        )
    made = getattr(model, "create_kwargs", None) or {}
    if isinstance(card, ModelCard):
        given = {k: v for k, v in card.to_dict().items() if k not in ("name", *STORE_FIELDS)}
    else:
        given = dict(card or {})
    for key, own in (
        ("kind", "model"),
        ("architecture", model.name),
        ("setup", model.setup),
        ("num_classes", model.num_classes),
    ):
        if given.get(key) is not None and str(given[key]).lower() != str(own).lower():
            raise ValueError(f"the card's {key} {given[key]!r} contradicts the model, whose {key} is {own!r}")
    backbone = made.get("backbone", getattr(model.net, "backbone", None))
    if "backbone" in given:
        backbone = given["backbone"]
    model_kwargs = made.get("model_kwargs")
    if model_kwargs is None and "model_kwargs" not in given:
        raise ValueError(
            f"cannot tell how to rebuild this {model.name} (it was not made by zoo.create_model): give "
            "card={'model_kwargs': {...}, 'backbone': ...} with its create_model keywords"
        )
    sne = given["sne"] if given.get("sne") is not None else sne_settings(model.sne)
    inputs: dict[str, Any] = {"rgb_normalization": model.rgb_normalization, "depth_scale": model.depth_scale}
    if model.rgb_normalization == "imagenet" and "rgb" in model.needs:
        inputs.update(mean=list(IMAGENET_MEAN), std=list(IMAGENET_STD))
    base = ModelCard(
        name=name,
        kind="model",
        architecture=model.name,
        setup=model.setup,
        backbone=backbone,
        num_classes=int(model.num_classes) if model.num_classes is not None else None,
        sne=sne,
        model_kwargs=json_ready(dict(model_kwargs or {}), "the model's create_model keywords"),
        input=inputs,
    )
    rest = {k: v for k, v in given.items() if k not in ("backbone", "sne")}
    return merge_card(base, rest)
