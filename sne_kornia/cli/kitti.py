"""``sne-kornia kitti``: the KITTI road benchmark's evaluation (perspective or bird's-eye view) and submission.

- ``sne-kornia kitti evaluate --pred DIR --gt ROOT [--bev]``: MaxF / AP / PRE / REC / FPR / FNR per category
  (``um_road, umm_road, uu_road``, their pool ``urban_road``, ``um_lane``) of a folder of perspective probability
  maps (``sne-kornia predict``'s ``prob/``) against ``gt_image_2``; a warning on stderr names the ground-truth
  frames without a prediction (the scores are then of the covered frames only).
- ``sne-kornia kitti submit --pred DIR --calib DIR -o OUT [--zip FILE]``: the BEV PNGs the server takes.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Any

from sne_kornia.cli._args import add_progress, progress_on

HELP = "KITTI road benchmark: MaxF/AP evaluation (perspective or BEV) and the BEV submission writer"
_COLUMNS = (("MaxF", "maxf"), ("AP", "ap"), ("PRE", "precision"), ("REC", "recall"), ("FPR", "fpr"), ("FNR", "fnr"))


def register(subparsers) -> None:
    p = subparsers.add_parser("kitti", help=HELP, description=HELP + ".")
    sub = p.add_subparsers(dest="kitti_command", metavar="ACTION")
    sub.required = True

    ev = sub.add_parser(
        "evaluate",
        help="MaxF / AP / PRE / REC of perspective probability maps",
        description="Score perspective probability maps (8-bit PNGs named um_road_000000.png, ...) "
        "against KITTI ground truth, as the road devkit does.",
    )
    ev.add_argument("--pred", required=True, metavar="DIR", help="folder of probability PNGs (predict's prob/)")
    ev.add_argument("--gt", required=True, metavar="ROOT", help="data_road folder, its training/ or gt_image_2/")
    ev.add_argument("--bev", action="store_true", help="score in the bird's-eye view (as the benchmark server)")
    ev.add_argument("--calib", default=None, metavar="DIR", help="calib folder for --bev (default: beside gt_image_2)")
    ev.add_argument(
        "--interpolation",
        default="devkit",
        choices=("devkit", "nearest", "bilinear"),
        help="BEV sampling (default devkit, as the benchmark)",
    )
    ev.add_argument("-o", "--output", default=None, metavar="FILE", help="also write the metrics as JSON here")
    ev.add_argument("--json", action="store_true", help="print JSON (fractions in [0, 1]) instead of the table (%%)")
    add_progress(ev)
    ev.set_defaults(func=run_evaluate)

    sm = sub.add_parser(
        "submit",
        help="perspective probability maps -> the BEV PNGs of a submission",
        description="Transform perspective probability maps of the test split into the bird's-eye "
        "view PNGs (800 x 400, same names) the KITTI road server takes.",
    )
    sm.add_argument("--pred", required=True, metavar="DIR", help="folder of probability PNGs (predict's prob/)")
    sm.add_argument("--calib", required=True, metavar="DIR", help="the test split's calib/ folder")
    sm.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder of the BEV PNGs")
    sm.add_argument("--zip", default=None, metavar="FILE", help="also pack the PNGs into this zip (top level)")
    add_progress(sm)
    sm.set_defaults(func=run_submit)


def format_table(results: dict[str, dict[str, Any]], title: str) -> str:
    """A fixed-width table of the metrics in percent (the JSON holds fractions), one row per category; ``images``
    is ``scored/in the ground truth``; ``thresh`` is the probability threshold of MaxF (a fraction, not a score)."""
    from sne_kornia.cli._output import percent

    head = f"{'category':<12}{'images':>11}" + "".join(f"{name:>8}" for name, _ in _COLUMNS) + f"{'thresh':>8}"
    lines = [title, head, "-" * len(head)]
    for cat, m in results.items():
        images = f"{m['images']}/{m['gt_images']}" if "gt_images" in m else str(m["images"])
        row = f"{cat:<12}{images:>11}" + "".join(f"{percent(m[key]):>8}" for _, key in _COLUMNS)
        lines.append(row + f"{m['threshold']:>8.3f}")
    return "\n".join(lines)


def run_evaluate(args: argparse.Namespace) -> int:
    from sne_kornia.cli._output import write_results
    from sne_kornia.kitti.evaluate import KittiCoverageWarning, evaluate_kitti

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", KittiCoverageWarning)
        results = evaluate_kitti(
            args.pred,
            args.gt,
            bev=args.bev,
            calib_dir=args.calib,
            interpolation=args.interpolation,
            progress=progress_on(args),
        )
    for w in caught:  # one plain line, not Python's "file:line: Category: ..." form
        if issubclass(w.category, KittiCoverageWarning):
            print(f"warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    space = "bird's-eye view" if args.bev else "perspective"
    write_results(
        results,
        output=args.output,
        as_json=args.json,
        table=lambda: format_table(results, f"KITTI road, {space} ({args.pred}), in %"),
    )
    return 0


def run_submit(args: argparse.Namespace) -> int:
    from sne_kornia.kitti.submission import write_submission

    written = write_submission(args.pred, args.calib, args.output, zip_path=args.zip, progress=progress_on(args))
    counts: dict[str, int] = {}
    for p in written:
        key = p.stem.rsplit("_", 1)[0]
        counts[key] = counts.get(key, 0) + 1
    summary = ", ".join(f"{k}: {n}" for k, n in sorted(counts.items()))
    print(f"wrote {len(written)} BEV map(s) to {args.output} ({summary})" + (f"; zip: {args.zip}" if args.zip else ""))
    return 0
