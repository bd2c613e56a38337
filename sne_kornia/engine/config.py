"""The training configuration: one dataclass, resolved against a recipe, saved as ``config.json`` per run."""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zoo.model import SETUPS

__all__ = ["TrainConfig", "full_sne_settings", "parse_size", "SCHEDULES", "OPTIMIZERS", "AMP_MODES", "SETUPS"]

SCHEDULES = ("none", "poly", "step", "cosine")
OPTIMIZERS = ("sgd", "adamw")
AMP_MODES = ("auto", "bf16", "fp16", "off")
#: TrainConfig fields that do not change a run's result (where it runs and how it reports): every other field
#: keys a kept comparison cell.
RESULT_NEUTRAL_FIELDS = (
    "run_dir",
    "runs_root",
    "overwrite",
    "progress",
    "device",
    "workers",
    "register_as",
    "data_root",
)


def parse_size(text: str | tuple[int, int] | list[int] | None) -> tuple[int, int] | None:
    """``"384x1248"`` (H x W) or ``(384, 1248)`` -> ``(384, 1248)``; ``None`` stays ``None``."""
    if text is None:
        return None
    if isinstance(text, str):
        parts = text.lower().replace(",", "x").split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
            raise ValueError(f"size must be HxW with positive integers, e.g. 384x1248; got {text!r}")
        h, w = (int(p) for p in parts)
    else:
        if len(text) != 2:
            raise ValueError(f"size must be (H, W), got {text!r}")
        h, w = int(text[0]), int(text[1])
    if h <= 0 or w <= 0:
        raise ValueError(f"size must be positive, got {h}x{w}")
    return h, w


def full_sne_settings(given: dict[str, Any]) -> dict[str, Any]:
    """``given`` SNE keywords completed with the library's current default of every other setting.

    The authors' estimator (``official=True``) takes none of the method settings, so only what was given is
    kept for it. A run's ``config.json`` records the result: the checkpoint rebuilds with the normals it was
    trained on even after the library's defaults change.
    """
    import inspect

    from sne_kornia.normals.estimate import SNE

    if given.get("official"):
        return dict(given)
    skip = {"self", "camera_matrix", "return_mask", "official"}
    params = inspect.signature(SNE.__init__).parameters
    defaults = {k: p.default for k, p in params.items() if k not in skip and p.default is not inspect.Parameter.empty}
    return {**defaults, **given}


@dataclass
class TrainConfig:
    """Everything that defines a training run. ``None`` fields take the recipe's defaults in :meth:`resolve`.

    The optimiser defaults are the paper's protocol: SGD, momentum 0.9, learning rate 0.001, weight decay 5e-4,
    cross-entropy with ignore index 255, early stopping on the validation F-score, and the test set scored with
    the best checkpoint.

    Args:
        recipe: recipe name (see :func:`sne_kornia.engine.recipes.list_recipes`), or ``None`` when data sets are given
            to :func:`sne_kornia.engine.train` directly.
        arch: model name in the zoo.
        setup: one of ``rgb, depth, sne-depth, rgbd, sne-rgbd``.
        backbone, weights, backbone_weights, model_kwargs: passed to ``zoo.create_model``.
        data_root: data set root (recipe default if ``None``).
        size: network input size ``(H, W)``; multiples of the model's size divisor are fastest.
        epochs, batch_size, patience: training length, per-process batch size, early-stopping patience in
            epochs (``0`` disables early stopping).
        steps_per_epoch: cap on optimiser steps per epoch (``None``: one pass over the training set).
        max_steps: a step budget: training stops after this many optimiser steps in all (the last epoch may be
            cut short) and decaying schedules end there; ``epochs`` is then derived from it. ``None``: ``epochs``
            epochs.
        optimizer: ``sgd`` (the paper: momentum ``momentum``) or ``adamw`` (betas 0.9 / 0.999).
        lr, momentum, weight_decay: the optimiser's settings (``lr`` is the peak after warm-up).
        schedule: ``none`` (the paper), ``poly`` (power ``poly_power``), ``step`` (x ``gamma`` every
            ``step_epochs``) or ``cosine``; all are updated per iteration.
        warmup_steps: linear warm-up from ``lr / 100`` to ``lr`` over this many steps before the schedule
            (warm-up then cosine is a one-cycle schedule).
        init_shared_from: a setup whose initial weights this run starts from wherever the two networks have a
            tensor of the same name and shape (pairs a with-SNE run with its partner: same seed, same initial
            shared layers, same data order). ``None``: the network's own initialisation.
        compile: ``torch.compile`` the network for training (the first steps are slower while it compiles).
        augment: random augmentation of training batches (on the device).
        amp: ``auto`` (bf16 where the GPU supports it, else fp16; float32 on the CPU), ``bf16`` (on the CPU too),
            ``fp16`` (float32 on the CPU) or ``off``; see :func:`~sne_kornia.engine.precision.autocast_for`.
        channels_last: ``None`` = on for CUDA.
        sync_bn: under DDP, synchronise BatchNorm statistics across processes (worth it for small per-process
            batches; off by default as it costs a collective per BatchNorm layer).
        seed: seeds python, numpy, torch, the data order and the workers.
        workers: DataLoader worker processes.
        run_dir: the run folder (default ``runs_root/<recipe>/<arch>-<setup>-<stamp>``).
        overwrite: allow reusing an existing, non-empty run folder (its checkpoints are replaced).
        device: ``cuda``, ``cpu``, ``cuda:1``...; ``None`` picks CUDA when available.
        val_fraction, test_fraction: split fractions for recipes that split one labelled set.
        register_as: when set, the best checkpoint is stored in the local model registry under this name at the
            end of the run (:func:`sne_kornia.engine.register_run`); an existing entry is refused before training
            unless ``overwrite``.
        depth_saturated: how a recipe's 16-bit depth PNGs read the code 65535: ``"invalid"`` (no depth) or
            ``"max"`` (65.535 m, the SNE-RoadSeg authors' reading). ``None``: what the registry entry named by
            ``weights`` records (the authors' imported model: ``"max"``), else ``"invalid"``; :meth:`resolve`
            writes the card's value. Left out of :meth:`to_dict` while ``None``, so configurations written
            before the field existed keep their meaning and their comparison-cell keys.
    """

    recipe: str | None = None
    arch: str = "roadseg"
    setup: str = "sne-rgbd"
    backbone: str | None = None
    weights: str | None = None
    backbone_weights: str | None = None
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    num_classes: int = 2
    data_root: str | None = None
    size: tuple[int, int] | None = None
    epochs: int | None = None
    batch_size: int | None = None
    eval_batch_size: int | None = None
    steps_per_epoch: int | None = None
    patience: int | None = None
    max_steps: int | None = None
    optimizer: str = "sgd"
    lr: float = 1e-3
    momentum: float = 0.9
    weight_decay: float = 5e-4
    schedule: str = "none"
    warmup_steps: int = 0
    init_shared_from: str | None = None
    compile: bool = False
    poly_power: float = 0.9
    step_epochs: int = 10
    gamma: float = 0.1
    augment: bool = True
    amp: str = "auto"
    channels_last: bool | None = None
    sync_bn: bool = False
    seed: int = 0
    workers: int = 0
    run_dir: str | None = None
    runs_root: str = "runs"
    overwrite: bool = False
    device: str | None = None
    val_fraction: float | None = None
    test_fraction: float | None = None
    progress: bool = True
    register_as: str | None = None
    depth_saturated: str | None = None

    def __post_init__(self) -> None:
        self.size = parse_size(self.size)
        if self.setup not in SETUPS:
            raise ValueError(f"setup must be one of {SETUPS}, got {self.setup!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.init_shared_from is not None and self.init_shared_from not in SETUPS:
            raise ValueError(f"init_shared_from must be None or one of {SETUPS}, got {self.init_shared_from!r}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps!r}")
        if self.amp not in AMP_MODES:
            raise ValueError(f"amp must be one of {AMP_MODES}, got {self.amp!r}")
        for name in ("epochs", "batch_size", "eval_batch_size", "steps_per_epoch", "max_steps"):
            value = getattr(self, name)
            if value is not None and int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value!r}")
        if self.patience is not None and self.patience < 0:
            raise ValueError(f"patience must be >= 0 (0 disables early stopping), got {self.patience!r}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr!r}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers!r}")
        if self.depth_saturated is not None:
            from sne_kornia.data.kitti import check_saturated

            check_saturated(self.depth_saturated, "depth_saturated", allow_none=True)
        if self.register_as is not None:
            from zoo.hub.cards import check_name

            self.register_as = check_name(self.register_as)

    def resolve(self) -> TrainConfig:
        """A copy whose ``None`` fields are filled from the recipe (or generic defaults without a recipe)."""
        cfg = dataclasses.replace(self, model_kwargs=dict(self.model_kwargs))
        defaults: dict[str, Any] = {
            "epochs": 10,
            "batch_size": 2,
            "patience": 0,
            "val_fraction": 0.2,
            "test_fraction": 0.2,
        }
        if cfg.recipe is not None:
            from sne_kornia.engine.recipes import get_recipe

            recipe = get_recipe(cfg.recipe)
            defaults.update(recipe.defaults())
        for key, value in defaults.items():
            if getattr(cfg, key, None) is None:
                setattr(cfg, key, value)
        if cfg.eval_batch_size is None:
            cfg.eval_batch_size = cfg.batch_size
        if cfg.setup.startswith("sne") and isinstance(cfg.model_kwargs.get("sne", {}), dict):
            # Record the estimator's settings in the run's config.json: a checkpoint then rebuilds with the
            # normals it was trained on, even after the library's defaults change.
            cfg.model_kwargs["sne"] = full_sne_settings(cfg.model_kwargs.get("sne") or {})
        if cfg.depth_saturated is None and cfg.weights is not None and cfg.recipe is not None:
            from sne_kornia.engine.build import weights_depth_saturated
            from sne_kornia.engine.recipes import get_recipe

            # the reading the weights were trained with, where the card records one and the recipe's depth has it
            cfg.depth_saturated = get_recipe(cfg.recipe).pick_saturated(None, weights_depth_saturated(cfg.weights))
        cfg.__post_init__()
        return cfg

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["size"] = list(self.size) if self.size is not None else None
        if d["depth_saturated"] is None:  # see the field: old configurations and cell keys stay as they were
            del d["depth_saturated"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise KeyError(f"unknown TrainConfig field(s) {unknown}; known: {sorted(known)}")
        return cls(**d)

    def save(self, path: str | os.PathLike) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> TrainConfig:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"run configuration not found: {path}")
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(
                f"run configuration {path} is not valid JSON ({exc}); expected a TrainConfig dict"
            ) from exc
        if not isinstance(data, dict):
            raise ValueError(f"run configuration {path} must hold a JSON object, got {type(data).__name__}")
        try:
            return cls.from_dict(data)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"run configuration {path} is not a valid TrainConfig: {exc}") from exc
