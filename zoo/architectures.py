"""Name -> network registry behind :func:`zoo.register_model`, :func:`zoo.list_models` (as timm's ``_registry.py``).

A registered network is an ``nn.Module`` class with the zoo's network contract::

    Net(num_classes: int, in_channels: int = 3, aux_channels: int = 0, backbone: str | None = None,
        backbone_weights: str | None = None, **kwargs)
    Net.forward(x: (B, in_channels, H, W), aux: (B, aux_channels, H, W) | None = None) -> (B, num_classes, H, W)

``streams=1`` networks take every setup as one tensor (RGBD as channel concatenation, the paper's RGBD-C);
``streams=2`` networks take a second modality (depth or normals) as ``aux`` and also run with
``aux_channels=0`` for single-modal setups and ``rgbd-c``/``sne-rgbd-c`` (the inputs concatenated in ``x``).
``size_divisor`` is the factor H and W must be multiples of;
:func:`zoo.create_model` pads and crops around it, so networks may assume it.

Optional attributes a network class may define:

- ``setups``: the setups it takes (default: all of :data:`zoo.SETUPS`; :func:`zoo.supported_setups`).
- ``min_train_batch``: the smallest training batch (2 when a batch norm follows global pooling).
- ``legacy_defaults``: options added with a new default, mapped to the value records made before the option
  existed were built with (:func:`zoo.legacy_model_kwargs`, :func:`zoo.explicit_model_kwargs`).

and the engine's two optional hooks, reached through :class:`zoo.SegmentationModel` (which checks and forwards
them; the trainer only talks to it):

- ``auxiliary_loss(logits, batch) -> Tensor | dict[str, Tensor]``: a loss beyond the segmentation loss on the
  logits (GSCNN's boundary loss); the network keeps what it needs of its last forward (at the padded size) and
  crops it to ``logits``' size from the top-left. ``batch`` holds ``"label"`` (B, H, W), 255 = ignore.
- ``fit_before_training(labels: Iterable[Tensor]) -> None``: buffers fitted to one pass of training labels
  (B, H, W), padded like the inputs with 255, before the first step of a new run (DUpsampling's matrix).

The zoo's own networks are named in a static table (name -> module) and their module is imported the first time
one is looked up (:func:`get_entry`, so also created or described): ``import zoo`` and :func:`list_models` import
no network, nor torchvision or timm. A user's network registers when its module is imported, as in timm.
"""

from __future__ import annotations

import fnmatch
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field

from torch import nn

__all__ = ["ModelEntry", "get_entry", "is_model", "list_models", "register_model"]


@dataclass(frozen=True)
class ModelEntry:
    """What the factory knows of one registered network."""

    name: str
    cls: type[nn.Module]
    streams: int
    backbones: tuple[str, ...]
    default_backbone: str | None
    paper: str = ""
    defaults: dict = field(default_factory=dict)


# The zoo's networks and the module that registers each (tests/test_zoo_factory.py imports every module of
# zoo.nets and checks this table against what they register).
_BUILTIN_MODULES: dict[str, str] = {
    "dacnn": "zoo.nets.dacnn",
    "deeplabv3plus": "zoo.nets.deeplabv3plus",
    "denseaspp": "zoo.nets.denseaspp",
    "dupsampling": "zoo.nets.dupsampling",
    "fusenet": "zoo.nets.fusenet",
    "gscnn": "zoo.nets.gscnn",
    "mfnet": "zoo.nets.mfnet",
    "roadseg": "zoo.nets.roadseg",
    "rtfnet": "zoo.nets.rtfnet",
    "segnet": "zoo.nets.segnet",
    "unet": "zoo.nets.unet",
}

# Registered (imported) networks.
_MODELS: dict[str, ModelEntry] = {}


def register_model(
    name: str | None = None,
    *,
    streams: int = 1,
    backbones: tuple[str, ...] = (),
    default_backbone: str | None = None,
    paper: str = "",
    **defaults,
) -> Callable[[type[nn.Module]], type[nn.Module]]:
    """Register a network class under ``name`` (case-insensitive) so that every setup can use it.

    Args:
        name: registry name; defaults to the lower-cased class name.
        streams: 1 for single-stream networks, 2 for two-stream (RGB + depth/normals) fusion networks.
        backbones: the backbone names the network accepts (informational; listed by ``sne-kornia zoo list``).
        default_backbone: the backbone used when ``create_model`` is given none.
        paper: a citation shown in listings.
        defaults: extra keyword defaults passed to the class (overridable at ``create_model`` time).

    Raises:
        ValueError: ``streams`` is not 1 or 2, or ``name`` is taken by another network (the zoo's own included).

    Example:
        >>> import torch.nn as nn
        >>> @register_model("my_tiny_net_doctest", streams=1)
        ... class MyTinyNet(nn.Module):
        ...     size_divisor = 1
        ...     def __init__(self, num_classes, in_channels=3, aux_channels=0, backbone=None, backbone_weights=None):
        ...         super().__init__()
        ...         self.conv = nn.Conv2d(in_channels, num_classes, 1)
        ...     def forward(self, x, aux=None):
        ...         return self.conv(x)
        >>> "my_tiny_net_doctest" in list_models("my_tiny*")
        True
        >>> _ = _MODELS.pop("my_tiny_net_doctest")
    """
    if streams not in (1, 2):
        raise ValueError(f"register_model: streams must be 1 or 2, got {streams!r}")

    def decorator(cls: type[nn.Module]) -> type[nn.Module]:
        key = (name or cls.__name__).lower()
        builtin = _BUILTIN_MODULES.get(key)
        if builtin is not None and cls.__module__ != builtin:
            raise ValueError(f"register_model: {key!r} is the name of the zoo's network in {builtin}; choose another")
        if key in _MODELS and _MODELS[key].cls is not cls:
            raise ValueError(f"register_model: a different network is already registered as {key!r}")
        _MODELS[key] = ModelEntry(key, cls, streams, tuple(backbones), default_backbone, paper, dict(defaults))
        return cls

    return decorator


def _plugins() -> None:
    from zoo.plugins import ensure_entry_points

    ensure_entry_points()


def list_models(pattern: str = "*") -> list[str]:
    """Sorted names of the networks matching a shell-style ``pattern`` (case-insensitive); imports none.

    Example:
        >>> list_models("*SEG*")
        ['roadseg', 'segnet']
    """
    _plugins()
    pattern = pattern.lower()
    return sorted(n for n in _MODELS.keys() | _BUILTIN_MODULES.keys() if fnmatch.fnmatchcase(n, pattern))


def is_model(name: str) -> bool:
    """Whether ``name`` (case-insensitive) is a registered or built-in network; imports none."""
    key = str(name).lower()
    if key not in _MODELS and key not in _BUILTIN_MODULES:
        _plugins()
    return key in _MODELS or key in _BUILTIN_MODULES


def get_entry(name: str) -> ModelEntry:
    """The :class:`ModelEntry` for ``name``, importing the zoo network's module on first use.

    Raises:
        KeyError: unknown name (the message lists the valid ones).
    """
    key = str(name).lower()
    if key not in _MODELS and key not in _BUILTIN_MODULES:
        _plugins()  # a network of another package (entry points), loaded on first need
    if key not in _MODELS and key in _BUILTIN_MODULES:
        importlib.import_module(_BUILTIN_MODULES[key])
        if key not in _MODELS:
            raise RuntimeError(f"{_BUILTIN_MODULES[key]} registers no network {key!r}: zoo.architectures is stale")
    if key not in _MODELS:
        raise KeyError(f"unknown model {name!r}; registered models: {', '.join(list_models()) or '(none)'}")
    return _MODELS[key]
