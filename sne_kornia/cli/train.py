"""``sne-kornia train``: one training run of a recipe (the paper's protocol by default), or ``--resume`` one."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from sne_kornia.cli._args import add_model_kwargs

HELP = "train a model on a recipe's data (SGD, early stopping on val F-score, test with the best checkpoint)"

# Fields that may change when a run is resumed (extending it, or moving it to another machine).
RESUMABLE = {"epochs", "patience", "workers", "device", "progress", "eval_batch_size", "register_as"}


def add_model_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backbone", default=None, help="encoder of the network (default: the network's)")
    p.add_argument("--backbone-weights", default=None, metavar="FILE", help="local ImageNet weights for the encoder")
    p.add_argument(
        "--weights",
        default=None,
        metavar="FILE|NAME",
        help="start from these whole-model weights: a file, or a name in the local registry (`sne-kornia zoo list`)",
    )
    add_model_kwargs(p)
    p.add_argument("--data-root", default=None, metavar="DIR", help="data folder (default: the recipe's)")
    p.add_argument("--size", default=None, metavar="HxW", help="network input size (default: the recipe's)")
    p.add_argument("--epochs", type=int, default=None, help="maximum epochs (default: the recipe's)")
    p.add_argument("--steps-per-epoch", type=int, default=None, help="cap on optimiser steps per epoch")
    p.add_argument("--batch-size", type=int, default=None, help="per-process batch size (default: the recipe's)")
    p.add_argument("--eval-batch-size", type=int, default=None)
    p.add_argument(
        "--patience",
        type=int,
        default=None,
        help="early-stopping patience in epochs on the validation F-score (0: off)",
    )
    p.add_argument(
        "--max-steps", type=int, default=None, help="step budget: stop after this many optimiser steps in all"
    )
    p.add_argument("--optimizer", choices=("sgd", "adamw"), default=None, help="optimiser (default sgd, the paper's)")
    p.add_argument("--lr", type=float, default=None, help="(peak) learning rate (default 0.001, the paper's)")
    p.add_argument("--momentum", type=float, default=None, help="SGD momentum (default 0.9)")
    p.add_argument("--weight-decay", type=float, default=None, help="weight decay (default 5e-4)")
    p.add_argument(
        "--warmup-steps", type=int, default=None, help="linear warm-up steps from lr/100 before the schedule"
    )
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None, help="torch.compile the network")
    p.add_argument(
        "--schedule",
        choices=("none", "poly", "step", "cosine"),
        default=None,
        help="learning-rate schedule (default none, the paper's)",
    )
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--workers", type=int, default=None, help="DataLoader worker processes")
    p.add_argument(
        "--amp",
        choices=("auto", "bf16", "fp16", "off"),
        default=None,
        help="mixed precision (default auto: bf16 or fp16 on CUDA, float32 on the CPU; bf16 also on the CPU)",
    )
    p.add_argument("--channels-last", action=argparse.BooleanOptionalAction, default=None)
    p.add_argument(
        "--sync-bn",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="synchronise BatchNorm across DDP processes (default off)",
    )
    p.add_argument(
        "--augment",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="random zoom/crop/flip/colour augmentation of training batches (default on)",
    )
    p.add_argument("--val-fraction", type=float, default=None)
    p.add_argument("--test-fraction", type=float, default=None)
    p.add_argument("--device", default=None, help="cuda, cuda:1, cpu (default: CUDA when available)")
    p.add_argument("--no-progress", dest="progress", action="store_false", default=None, help="no progress bars")


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help=HELP, description=HELP + ". Under torchrun it trains with DDP.")
    build_parser(p)
    p.set_defaults(func=run)


def build_parser(p: argparse.ArgumentParser, recipe: str | None = None) -> argparse.ArgumentParser:
    p.add_argument("--recipe", default=recipe, help="data set recipe: kitti, synthia, r2d, synthetic")
    p.add_argument("--arch", default=None, help="zoo model name (default roadseg); see `sne-kornia zoo list`")
    p.add_argument("--setup", default=None, help="rgb, depth, sne-depth, rgbd, sne-rgbd (default sne-rgbd)")
    add_model_arguments(p)
    from sne_kornia.cli._args import add_depth_saturated

    add_depth_saturated(p)
    p.add_argument(
        "--run-dir", default=None, metavar="DIR", help="run folder (default runs/<recipe>/<arch>-<setup>-<stamp>)"
    )
    p.add_argument("--runs-root", default=None, metavar="DIR", help="parent of the default run folders (runs)")
    p.add_argument("--overwrite", action="store_true", help="reuse an existing run folder, replacing its files")
    p.add_argument(
        "--resume",
        default=None,
        metavar="RUN_DIR",
        help="continue a run from its last.pt (only --epochs/--patience/--workers/--device may change)",
    )
    p.add_argument(
        "--register",
        dest="register_as",
        default=None,
        metavar="NAME",
        help="store the best checkpoint in the local model registry as NAME (see `sne-kornia zoo`)",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


# The TrainConfig fields the command line can set (each argument's dest is the field's name).
_FIELDS = (
    "recipe",
    "arch",
    "setup",
    "backbone",
    "backbone_weights",
    "weights",
    "model_kwargs",
    "data_root",
    "size",
    "epochs",
    "steps_per_epoch",
    "batch_size",
    "eval_batch_size",
    "patience",
    "max_steps",
    "optimizer",
    "lr",
    "momentum",
    "weight_decay",
    "schedule",
    "warmup_steps",
    "compile",
    "seed",
    "workers",
    "amp",
    "channels_last",
    "sync_bn",
    "augment",
    "val_fraction",
    "test_fraction",
    "device",
    "progress",
    "run_dir",
    "runs_root",
    "register_as",
    "depth_saturated",
)


def given_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig fields set on the command line (``None`` means: not given)."""
    return {field: getattr(args, field) for field in _FIELDS if getattr(args, field, None) is not None}


def config_from_args(args: argparse.Namespace):
    from sne_kornia.engine import TrainConfig, resume_config

    fields = given_fields(args)
    if args.resume:
        from pathlib import Path

        saved = TrainConfig.load(Path(args.resume) / "config.json").to_dict()
        fields.pop("run_dir", None)
        changed = sorted(k for k, v in fields.items() if k not in RESUMABLE and _norm(saved.get(k)) != _norm(v))
        if changed:
            raise ValueError(
                f"--resume continues a run as it was configured; cannot change {', '.join(changed)} "
                f"(only {', '.join(sorted(RESUMABLE))} may change)"
            )
        return resume_config(args.resume, **{k: v for k, v in fields.items() if k in RESUMABLE})
    if not fields.get("recipe"):
        raise ValueError("--recipe is required (kitti, synthia, r2d, synthetic), or --resume RUN_DIR")
    from sne_kornia.engine.recipes import get_recipe

    get_recipe(fields["recipe"])  # unknown names fail here, listing the recipes
    return TrainConfig(overwrite=args.overwrite, **fields)


def _norm(v: Any) -> Any:
    from sne_kornia.engine import parse_size

    if isinstance(v, str) and "x" in v.lower():
        try:
            return parse_size(v)
        except ValueError:
            return v
    if isinstance(v, list):
        return tuple(v)
    return v


def run(args: argparse.Namespace) -> int:
    from sne_kornia.cli._args import check_device
    from sne_kornia.cli._output import format_scores
    from sne_kornia.engine import NonFiniteLossError, train
    from sne_kornia.engine.distributed import is_main_process

    check_device(args.device)
    cfg = config_from_args(args)
    try:
        result = train(cfg, resume=args.resume)
    except NonFiniteLossError as exc:
        print(f"sne-kornia train: error: {exc}", file=sys.stderr)
        return 3
    if not is_main_process():
        return 0
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(f"run folder: {result.run_dir}")
        print(
            f"best epoch: {result.best_epoch} of {result.epochs_run}"
            + (" (stopped early)" if result.stopped_early else "")
        )
        print(format_scores("val ", result.val_metrics))
        print(format_scores("test", result.test_metrics))
        print(f"best checkpoint: {result.best_checkpoint}")
        if cfg.register_as:
            print(f"registered as: {cfg.register_as} (zoo.load({cfg.register_as!r}))")
    return 0


def main(argv: list[str] | None = None, recipe: str | None = None) -> int:
    """Entry point of the ``recipes/*.py`` scripts: ``sne-kornia train`` with ``--recipe`` preset."""
    parser = argparse.ArgumentParser(prog=f"recipes/{recipe}.py" if recipe else "sne-kornia train", description=HELP)
    build_parser(parser, recipe=recipe)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
