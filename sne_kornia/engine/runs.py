"""A run's folder and inputs: where it is written, how it is resumed, its data sets, its paired start."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from torch import nn
from torch.utils.data import Dataset

from .build import build_model
from .checkpoint import sweep_stale_temporaries
from .config import TrainConfig
from .distributed import on_main
from .loaders import seed_everything

__all__ = [
    "RunResult",
    "init_shared_layers",
    "make_augmentation",
    "prepare_run_dir",
    "resume_config",
    "run_datasets",
    "run_model",
    "settle_run_dir",
]


def init_shared_layers(model: nn.Module, cfg: TrainConfig) -> tuple[int, int]:
    """Give ``model`` the initial weights of the same network built for ``cfg.init_shared_from`` (same seed)
    wherever both have a tensor of the same name and shape; returns ``(tensors copied, tensors in model)``.

    A with-SNE run and its partner then start from the same shared layers: only the layers whose shape depends
    on the input (e.g. the first convolution of the depth stream: 1 channel of depth vs 3 of normals) differ.
    """
    kwargs = dict(cfg.model_kwargs)
    if not cfg.init_shared_from.startswith("sne"):
        kwargs.pop("sne", None)
    seed_everything(cfg.seed)
    partner = build_model(dataclasses.replace(cfg, setup=cfg.init_shared_from, model_kwargs=kwargs), with_weights=False)
    theirs = partner.state_dict()
    mine = model.state_dict()
    shared = {k: v for k, v in theirs.items() if k in mine and mine[k].shape == v.shape}
    model.load_state_dict(shared, strict=False)
    return len(shared), len(mine)


def _default_run_dir(cfg: TrainConfig) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    base = Path(cfg.runs_root) / (cfg.recipe or "custom") / f"{cfg.arch}-{cfg.setup}-{stamp}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


def prepare_run_dir(cfg: TrainConfig) -> Path:
    run_dir = Path(cfg.run_dir) if cfg.run_dir else _default_run_dir(cfg)
    if run_dir.exists() and any(run_dir.iterdir()) and not cfg.overwrite:
        raise ValueError(
            f"run folder {run_dir} already exists and is not empty; pass --resume {run_dir} to continue it "
            "or --overwrite to start it again"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    sweep_stale_temporaries(run_dir)  # a killed run's half-written checkpoints
    if cfg.overwrite:
        for name in ("best.pt", "last.pt", "metrics.jsonl", "metrics.csv", "result.json"):
            (run_dir / name).unlink(missing_ok=True)
    return run_dir


def resume_config(run_dir: str | Path, **overrides: Any) -> TrainConfig:
    """The saved configuration of a run, with ``overrides`` (e.g. ``epochs=`` to extend it) applied.

    Extending ``epochs`` of a run with a decaying schedule (poly, cosine) stretches the schedule's horizon from
    the resumed step on; with the paper's constant learning rate nothing else changes.
    """
    cfg = TrainConfig.load(Path(run_dir) / "config.json")
    if cfg.depth_saturated is None and cfg.weights is not None and cfg.recipe is not None:
        from sne_kornia.engine.recipes import get_recipe

        if get_recipe(cfg.recipe).reads_u16_depth:
            # Saved before the field existed: the run read 65535 as invalid, and keeps doing so (the trainer's
            # resolve() would otherwise take the reading of its --weights card and change the data mid-run).
            cfg = dataclasses.replace(cfg, depth_saturated="invalid")
    cfg = dataclasses.replace(cfg, **overrides)
    cfg.run_dir = str(run_dir)
    return cfg


def run_datasets(cfg: TrainConfig, main: bool, datasets: dict[str, Dataset | None] | None) -> dict[str, Dataset | None]:
    """The run's ``{"train", "val", "test"}`` data sets: those given, else the recipe's (empty ones become None).

    A recipe may generate its data: rank 0 does it (or fails) before the other ranks read it. Its 16-bit depth
    reads the code 65535 as ``cfg.depth_saturated`` says; rank 0 prints a line when that is 65.535 m.
    """
    if datasets is None:
        if cfg.recipe is None:
            raise ValueError("give a recipe (cfg.recipe) or the data sets (datasets={'train': ..., 'val': ...})")
        from sne_kornia.engine.recipes import get_recipe, saturated_note

        recipe = get_recipe(cfg.recipe)
        built: dict[str, Any] = {}
        args = (cfg.data_root, cfg.val_fraction, cfg.test_fraction, cfg.depth_saturated)

        def build() -> None:  # returns nothing: only success or the error travels to the other ranks
            built["sets"] = recipe.datasets(*args)

        on_main(build)
        datasets = built["sets"] if main else recipe.datasets(*args)
        if main and recipe.depth_reading(cfg.depth_saturated) == "max":
            print(saturated_note("the run's configuration: given, or recorded by its weights' card"), file=sys.stderr)
    datasets = {k: (v if v is not None and len(v) > 0 else None) for k, v in datasets.items()}
    if datasets.get("train") is None:
        raise ValueError("the training data set is missing or empty (datasets['train'])")
    return datasets


def settle_run_dir(cfg: TrainConfig, main: bool, resume: str | Path | None) -> Path:
    """The run folder: the resumed one (checked, its killed writes swept), else one that rank 0 decides and
    creates; every rank learns its name."""
    if resume is not None:
        run_dir = Path(resume)
        if not (run_dir / "last.pt").is_file():
            raise FileNotFoundError(f"cannot resume: {run_dir / 'last.pt'} not found")
        if main:
            sweep_stale_temporaries(run_dir)
        return run_dir
    return Path(on_main(lambda: str(prepare_run_dir(cfg))))


def run_model(cfg: TrainConfig, info, fresh: bool, channels_last: bool) -> tuple[nn.Module, nn.Module, Any]:
    """``(model, the module that trains it, shared-layer copy counts)``: the zoo model on the device (its
    initial shared layers from ``cfg.init_shared_from`` for a fresh run), wrapped in DDP and compiled as asked.

    A resumed run (``fresh=False``) takes its weights from last.pt: the initial weight files need not exist.
    """
    import torch

    seed_everything(cfg.seed)
    model = build_model(cfg, with_weights=fresh)
    shared = init_shared_layers(model, cfg) if fresh and cfg.init_shared_from is not None else None
    seed_everything(cfg.seed)  # the same random state after the model, however many models were built
    model = model.to(info.device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    trained: nn.Module = model
    if info.distributed:
        if cfg.sync_bn:
            if info.device.type != "cuda":
                raise ValueError("sync_bn needs CUDA devices (torch's SyncBatchNorm does not run on the CPU)")
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        ids = [info.device.index] if info.device.type == "cuda" else None
        trained = nn.parallel.DistributedDataParallel(model, device_ids=ids)
    if cfg.compile:
        trained = torch.compile(trained)
    return model, trained, shared


def make_augmentation(cfg: TrainConfig, device) -> nn.Module:
    """The training batches' augmentation (:class:`~sne_kornia.data.augment.RoadAugmentation`) at ``cfg.size``."""
    try:
        from sne_kornia.data.augment import RoadAugmentation
    except ImportError as exc:
        raise ValueError(
            f"augment=True needs sne_kornia.data.augment.RoadAugmentation ({exc}); "
            "pass --no-augment to train without augmentation"
        ) from exc
    return RoadAugmentation(size=cfg.size).to(device)


@dataclass
class RunResult:
    """What a finished run produced."""

    run_dir: Path
    best_epoch: int
    best_checkpoint: Path
    last_checkpoint: Path
    val_metrics: dict[str, Any]
    test_metrics: dict[str, Any] | None
    epochs_run: int
    stopped_early: bool

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for key in ("run_dir", "best_checkpoint", "last_checkpoint"):
            d[key] = str(d[key])
        return d
