"""``sne-kornia compare``: the with/without-SNE study of a profile (seeds, both test conditions, the report), or
architectures x setups on one recipe under one budget."""

from __future__ import annotations

import argparse
import time

from sne_kornia.cli.train import add_model_arguments, given_fields

HELP = "with/without-SNE comparison: a study profile (--profile cpu|paper) or archs x setups on a recipe"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compare",
        help=HELP,
        description=HELP + ". Finished cells are cached and skipped on a re-run; an interrupted one resumes.",
    )
    p.add_argument(
        "--profile",
        default=None,
        help="a study profile: cpu (this 2-core machine) or paper (the paper's sizes, for a GPU)",
    )
    p.add_argument("--jobs", type=int, default=1, help="--profile: cells trained at once, in processes (default 1)")
    p.add_argument("--tables", default="main,ablation", help="--profile: main and/or ablation (default both)")
    p.add_argument("--seeds", default=None, help="--profile: only these seeds this sitting, e.g. 0 or 0,1")
    p.add_argument(
        "--doc", default=None, metavar="MD", help="--profile: the report to write (default OUT/comparison.md)"
    )
    p.add_argument(
        "--kitti-frame", default=None, metavar="DIR", help="--profile: a real frame to picture the models on"
    )
    p.add_argument("--report-only", action="store_true", help="--profile: rebuild the report from the cache only")
    p.add_argument(
        "--accept-regenerated-data",
        action="store_true",
        help="--profile: continue where the data generated again differ bitwise from the recorded ones (another "
        "CPU); the report says which cells saw which data",
    )
    p.add_argument("--no-pictures", action="store_true", help="--profile: the report without pictures")
    p.add_argument("--note", default=None, help="--profile: a paragraph about this sitting for the report")
    p.add_argument("--recipe", default=None, help="without --profile: kitti, synthia, r2d, synthetic")
    p.add_argument("--archs", default=None, help="comma-separated zoo names, e.g. roadseg,fusenet")
    p.add_argument("--setups", default="rgbd,sne-rgbd", help="without --profile: setups (default rgbd,sne-rgbd)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="study / matrix folder")
    add_model_arguments(p)
    p.set_defaults(func=run)


def _names(text: str | None) -> list[str]:
    return [a.strip() for a in (text or "").split(",") if a.strip()]


def _run_profile(args: argparse.Namespace) -> int:
    from sne_kornia.engine.comparison import get_profile, run_study, write_report

    profile = get_profile(args.profile)
    tables = tuple(_names(args.tables))
    seeds = [int(s) for s in _names(args.seeds)] if args.seeds else None
    start = time.perf_counter()
    if not args.report_only:
        run_study(
            profile,
            args.output,
            tables=tables,
            archs=_names(args.archs) or None,
            seeds=seeds,
            jobs=args.jobs,
            progress=args.progress is not False,
            accept_regenerated_data=args.accept_regenerated_data,
        )
    doc = write_report(
        profile,
        args.output,
        args.doc,
        tables=tables,
        kitti_frame=args.kitti_frame,
        wall_time_s=None if args.report_only else time.perf_counter() - start,
        pictures=not args.no_pictures,
        note=args.note,
        accept_regenerated_data=args.accept_regenerated_data,
    )
    print(f"report: {doc}")
    return 0


def _backbones(text: str, archs: list[str]) -> dict[str, str]:
    """``"roadseg=resnet18,fusenet=vgg16_bn"`` -> ``{"roadseg": "resnet18", "fusenet": "vgg16_bn"}``."""
    out = {}
    for part in _names(text):
        arch, sep, backbone = part.partition("=")
        if not sep or not arch.strip() or not backbone.strip():
            raise ValueError(
                f"--backbone: expected ARCH=BACKBONE pairs, e.g. roadseg=resnet18,fusenet=vgg16_bn; got {part!r}"
            )
        if arch.strip() not in archs:
            raise ValueError(f"--backbone: {arch.strip()!r} is not in --archs ({', '.join(archs)})")
        out[arch.strip()] = backbone.strip()
    return out


def run(args: argparse.Namespace) -> int:
    if args.profile is not None:
        return _run_profile(args)
    from sne_kornia.engine.compare import compare, format_table
    from sne_kornia.engine.distributed import is_main_process

    if args.recipe is None or not args.archs:
        raise ValueError("give --profile cpu|paper, or --recipe NAME and --archs a,b (a matrix on one recipe)")
    archs, setups = _names(args.archs), _names(args.setups)
    if args.epochs is None and args.max_steps is None:
        raise ValueError("--epochs or --max-steps is required: every cell of the matrix gets the same budget")
    fields = given_fields(args)
    for key in ("recipe", "epochs", "arch", "setup", "run_dir", "runs_root"):
        fields.pop(key, None)
    per_arch = {}
    if fields.get("backbone") and "=" in fields["backbone"]:
        per_arch = {a: {"backbone": b} for a, b in _backbones(fields.pop("backbone"), archs).items()}
    rows = compare(
        args.recipe, archs, setups, out_dir=args.output, epochs=args.epochs or 1, per_arch=per_arch, **fields
    )
    if not is_main_process():
        return 0
    print(format_table(rows), end="")
    print(f"table, CSV and radar plots in {args.output}")
    return 0
