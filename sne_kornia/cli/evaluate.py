"""``sne-kornia evaluate``: the paper's five metrics of a checkpoint or registry model on a recipe's split.

The line printed is in percent; ``--json`` and ``-o FILE`` hold fractions in [0, 1] (see :mod:`sne_kornia.cli._output`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sne_kornia.cli._args import (
    DefaultsHelp,
    add_depth_saturated,
    add_device,
    add_model_kwargs,
    add_model_source,
    add_progress,
    check_device,
    progress_on,
)

HELP = "score a checkpoint or registry model (Acc, Pre, Rec, F-score, IoU) on a recipe's val or test split"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help=HELP,
        description=HELP + ". The line printed is in percent; --json and -o hold fractions in [0, 1].",
        formatter_class=DefaultsHelp,
    )
    add_model_source(p)
    add_model_kwargs(p)
    p.add_argument(
        "--recipe",
        default=None,
        help="recipe of the data; given, it also selects that recipe's data folder unless --data-root "
        "(default: the run's recipe and data folder; a registry model's card's data set)",
    )
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--data-root", default=None, metavar="DIR", help="data folder (default: see --recipe)")
    p.add_argument("--batch-size", type=int, default=None, help="default: the run's evaluation batch size, else 1")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    add_depth_saturated(p)
    add_device(p)
    p.add_argument(
        "-o",
        "--output",
        default=None,
        metavar="FILE",
        help="also write the metrics as JSON here (default: not written)",
    )
    p.add_argument("--json", action="store_true", help="print JSON (fractions) instead of a line (percent)")
    add_progress(p)
    p.set_defaults(func=run)


def _data_root(args: argparse.Namespace) -> str | None:
    """``--data-root``, else the folder of a recipe named on the command line, else ``None`` (the run's)."""
    if args.data_root is not None or args.recipe is None:
        return args.data_root
    from sne_kornia.engine.recipes import get_recipe

    return get_recipe(args.recipe).data_root


def _registry_scores(args: argparse.Namespace, source: str, data_root: str | None) -> dict[str, Any]:
    """The scores of a registry entry: the model its card describes, on the split of its recipe."""
    from sne_kornia.engine.build import load_model
    from sne_kornia.engine.config import TrainConfig
    from sne_kornia.engine.distributed import cleanup_distributed, init_distributed
    from sne_kornia.engine.evaluate import evaluate_model, recipe_split
    from sne_kornia.engine.loaders import make_eval_loader
    from sne_kornia.engine.recipes import get_recipe

    info = init_distributed(check_device(args.device))
    try:
        loaded = load_model(source, info.device, model_kwargs=args.model_kwargs)
        cfg = loaded.config or TrainConfig(size=loaded.size)
        cfg.recipe = args.recipe or loaded.recipe
        if cfg.recipe is None:
            raise ValueError(f"{loaded.source} names no data set: give --recipe NAME")
        recipe = get_recipe(cfg.recipe)
        cfg.depth_saturated = recipe.pick_saturated(args.depth_saturated, loaded.depth_saturated)
        batch = args.batch_size or cfg.eval_batch_size or 1
        loader = make_eval_loader(recipe_split(cfg, args.split, data_root), batch, info, args.workers)
        metrics = evaluate_model(
            loaded.model,
            loader,
            info.device,
            amp=loaded.amp,
            progress=progress_on(args) and info.is_main,
            desc=f"evaluate {args.split}",
            source=loaded.source,
        )
    finally:
        cleanup_distributed(info)
    metrics.update(split=args.split, checkpoint=loaded.source, epoch=loaded.epoch)
    reading = recipe.depth_reading(cfg.depth_saturated)
    if reading is not None:  # the scores depend on it (65535 as no depth or as 65.535 m)
        metrics["depth_saturated"] = reading
    return metrics


def run(args: argparse.Namespace) -> int:
    from sne_kornia.cli._output import format_scores, write_results

    source = args.checkpoint or args.weights
    data_root = _data_root(args)
    if Path(source).expanduser().exists():
        from sne_kornia.engine import evaluate, load_checkpoint

        checkpoint: Any = source
        if args.model_kwargs:  # the run's network with other options: its checkpoint, re-read with them merged
            checkpoint = load_checkpoint(source)
            config = checkpoint["config"]
            config["model_kwargs"] = {**config.get("model_kwargs", {}), **args.model_kwargs}
        metrics = evaluate(
            checkpoint,
            recipe=args.recipe,
            split=args.split,
            data_root=data_root,
            batch_size=args.batch_size,
            device=check_device(args.device),
            workers=args.workers,
            progress=progress_on(args),
            depth_saturated=args.depth_saturated,
        )
    else:
        metrics = _registry_scores(args, source, data_root)
    from sne_kornia.engine.distributed import is_main_process

    if not is_main_process():
        return 0
    if metrics.get("depth_saturated") == "max":  # the scores are not those of the default reading: say so
        from sne_kornia.engine.recipes import saturated_note

        why = "--depth-saturated max" if args.depth_saturated else f"what {metrics['checkpoint']} records"
        print(saturated_note(why), file=sys.stderr)
    epoch = f"epoch {metrics['epoch']}" if metrics.get("epoch") is not None else "epoch unknown"
    write_results(
        metrics,
        output=args.output,
        as_json=args.json,
        table=lambda: format_scores(f"{args.split} ({epoch}; {metrics['checkpoint']})", metrics),
    )
    return 0
