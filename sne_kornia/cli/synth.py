"""``sne-kornia synth``: write a procedural KITTI-layout road data set (no download needed)."""

from __future__ import annotations

import argparse

from sne_kornia.cli._args import add_progress, hxw_type, progress_on
from sne_kornia.cli._choices import CONDITIONS
from sne_kornia.cli._choices import SYNTH_DENSIFY_MODES as DENSIFY_MODES


def conditions_type(text: str) -> dict[str, float]:
    """``--conditions``: ``"day,sunset"`` (default weights renormalised) or ``"night=1,fog=1,rain=1"`` (weights).

    Example:
        >>> conditions_type("night=1,rain=1")
        {'night': 0.5, 'rain': 0.5}
    """
    from sne_kornia.synth.lighting import condition_weights

    items = [t.strip() for t in text.split(",")]
    try:
        if any("=" in t for t in items):
            pairs = [t.split("=", 1) for t in items]
            if any(len(p) != 2 for p in pairs):
                raise ValueError(f"write every condition as NAME=WEIGHT or none of them, got {text!r}")
            weights = {}
            for name, w in pairs:
                try:
                    weights[name.strip()] = float(w)
                except ValueError:
                    raise ValueError(f"the weight of condition {name.strip()!r} must be a number, got {w!r}") from None
            return condition_weights(weights)
        return condition_weights(items)
    except ValueError as exc:  # argparse shows an ArgumentTypeError's own message
        raise argparse.ArgumentTypeError(f"{exc} (e.g. --conditions day,sunset or night=1,fog=1,rain=1)") from None


conditions_type.__name__ = "NAMES"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="generate a synthetic KITTI-layout road data set",
        description="Ray-cast procedural road scenes (curbs, sidewalks, vehicles, shadows, day/sunset/night/fog/rain) "
        "and write them as <out>/training/{image_2,depth_u16,calib,gt_image_2} plus meta.json.",
    )
    p.add_argument("--out", required=True, help="output folder (must be empty or absent unless --overwrite)")
    p.add_argument("--n", type=int, default=100, help="number of training frames (default 100)")
    p.add_argument("--n-test", type=int, default=0, help="number of unlabelled testing/ frames (default 0)")
    p.add_argument("--size", type=hxw_type(minimum=8), default=(375, 1242), help="HxW (default 375x1242, KITTI)")
    p.add_argument("--seed", type=int, default=0, help="data set seed (default 0)")
    p.add_argument("--condition", choices=CONDITIONS, default=None, help="force one lighting condition")
    p.add_argument(
        "--conditions",
        type=conditions_type,
        default=None,
        help=f"draw each frame's lighting from these only: comma-separated names of {','.join(CONDITIONS)} "
        "(their default weights renormalised: day 0.4, others 0.15), or NAME=WEIGHT pairs (default: all)",
    )
    p.add_argument("--lidar", action="store_true", help="sparse LiDAR-like depth, densified (see --densify)")
    p.add_argument("--densify", choices=DENSIFY_MODES, default="box", help="filling of LiDAR depth (default box)")
    p.add_argument(
        "--max-range",
        type=float,
        default=65.0,
        help="sensor range in metres (default 65; at most 65.534, the 16-bit millimetre limit)",
    )
    p.add_argument("--extras", action="store_true", help="also write depth_gt/ (.npy), normals_gt/, semantic/")
    p.add_argument(
        "--scan",
        action="store_true",
        help="also write raw LiDAR scans as velodyne/*.bin (KITTI format; see 'sne-kornia depth lidar')",
    )
    p.add_argument("--preview", action="store_true", help="write preview.png with the first frames")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel processes (default: every usable CPU, or 1 for a data set of a few frames)",
    )
    p.add_argument("--overwrite", action="store_true", help="allow writing into a non-empty folder")
    add_progress(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sne_kornia.synth.frame import generate_frame
    from sne_kornia.synth.writer import generate_dataset

    # The frame settings, shared by the data set and its preview (the preview shows the data set's first frames).
    frame = dict(
        size=args.size,
        condition=args.condition,
        conditions=args.conditions,
        lidar=args.lidar,
        densify=args.densify,
        max_range=args.max_range,
    )
    out = generate_dataset(
        args.out,
        n=args.n,
        seed=args.seed,
        n_test=args.n_test,
        extras=args.extras,
        scan=args.scan,
        workers=args.workers,
        overwrite=args.overwrite,
        progress=progress_on(args),
        **frame,
    )
    print(f"wrote {args.n} training + {args.n_test} testing frames to {out}")
    if args.preview:
        from sne_kornia.synth.preview import save_preview

        count = min(args.n, 4)
        frames = [generate_frame((args.seed, i), **frame) for i in range(count)]
        path = save_preview(out / "preview.png", frames, [f"um_{i:06d}" for i in range(count)])
        print(f"preview: {path}")
    return 0
