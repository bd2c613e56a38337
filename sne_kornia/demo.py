"""The project demo: ``python -m sne_kornia.demo --out outputs/demo`` (``make demo``).

1. Normals (:func:`run_normals_demo`): one analytic road scene with exact normals, every estimator of ours
   plus kornia's ``depth_to_normals`` for reference, an error table, and a picture sheet ``normals.png``.
2. Freespace with and without SNE (:func:`run_training_demo`): the ``demo`` study profile: generated road scenes
   (no download), RoadSeg-18 with RGBD and with SNE-RGBD paired over two seeds, tested in-distribution and under
   a lighting shift; the tables with mean ± std and the paired deltas, ``comparison.md`` with its pictures, and a
   sheet ``freespace.png`` of test frames.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import kornia
import torch

from sne_kornia.cli._args import hxw_type
from sne_kornia.io import PathLike
from sne_kornia.normals import scenes
from sne_kornia.normals.metrics import angular_error, normal_accuracy
from sne_kornia.viz import normals_to_rgb, save_sheet

__all__ = ["run_normals_demo", "run_training_demo", "format_study", "format_table", "main"]

DEMO_SCENE = "road_cars_poles"
DEMO_SIZE = (180, 600)


def _estimators() -> dict[str, callable]:
    from sne_kornia.normals.estimate import DEFAULT_KERNEL, DEFAULT_METHOD, METHODS, estimate_normals

    methods = {f"default: {DEFAULT_METHOD}, {DEFAULT_KERNEL} 3": lambda d, K: estimate_normals(d, K)}
    methods.update({f"{m} (fd 3)": (lambda d, K, m=m: estimate_normals(d, K, method=m, kernel="fd")) for m in METHODS})
    methods["kornia depth_to_normals"] = lambda d, K: kornia.geometry.depth.depth_to_normals(d, K)
    return methods


def format_table(results: dict[str, dict[str, float]]) -> str:
    """A Markdown table of :func:`run_normals_demo`'s results."""
    lines = [
        "| method | mean (deg) | median (deg) | < 11.25 deg | mean, all valid (deg) | coverage, all valid |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} | {r['mean']:.3f} | {r['median']:.3f} | {100 * r['<11.25']:.1f} % | {r['mean_all']:.3f} | "
            f"{100 * r['coverage_all']:.1f} % |"
        )
    return "\n".join(lines)


def run_normals_demo(out_dir: PathLike, size: tuple[int, int] = DEMO_SIZE, seed: int = 0) -> dict:
    """Estimate the normals of one analytic road scene with every method, score them, draw a sheet.

    Scores (folded angular error, see :mod:`sne_kornia.normals.metrics`) are on the scene's interior pixels (no
    depth edge within one pixel, where every estimator is defined); ``mean_all`` / ``coverage_all`` are over
    every valid pixel, edges included.

    Args:
        out_dir: folder for ``normals.png`` (created).
        size: ``(H, W)`` of the scene.
        seed: object placement of the scene.

    Returns:
        ``{"scene": name, "results": {method: stats}, "sheet": Path}``; stats as
        :func:`~sne_kornia.normals.metrics.normal_accuracy`, plus ``mean_all`` and ``coverage_all``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = scenes.analytic_scene(DEMO_SCENE, seed=seed, size=size)
    depth, K, gt = scene.depth, scene.camera_matrix, scene.normals
    results: dict[str, dict[str, float]] = {}
    estimates: dict[str, torch.Tensor] = {}
    with torch.inference_mode():
        for name, fn in _estimators().items():
            n = fn(depth, K)
            stats = normal_accuracy(n, gt, scene.interior)
            everywhere = normal_accuracy(n, gt, scene.valid)
            stats.update(mean_all=everywhere["mean"], coverage_all=everywhere["coverage"])
            results[name], estimates[name] = stats, n
    default = next(iter(estimates))
    err_opts = {"vmin": 0.0, "vmax": 30.0, "label": "angular error (deg)"}
    depth_panel = torch.where(depth > 0, depth, torch.full_like(depth, float("nan")))[0, 0]
    panels = [
        ("depth (m; black = sky, invalid)", depth_panel, {"cmap": "turbo_r", "label": "depth (m)"}),
        ("ground truth normals", normals_to_rgb(gt)),
        (f"estimate: {default}", normals_to_rgb(estimates[default])),
        (
            f"error: {default}, mean {results[default]['mean']:.2f} deg",
            angular_error(estimates[default], gt, scene.valid)[0, 0],
            err_opts,
        ),
    ]
    for name in list(estimates)[1:]:
        panels.append(
            (
                f"error: {name}, mean {results[name]['mean']:.2f} deg",
                angular_error(estimates[name], gt, scene.valid)[0, 0],
                err_opts,
            )
        )
    sheet = out / "normals.png"
    save_sheet(sheet, panels, ncols=2, panel_width=6.0)
    return {"scene": scene.name, "results": results, "sheet": sheet}


def run_training_demo(
    out_dir: PathLike,
    *,
    profile=None,
    jobs: int | None = None,
    progress: bool = True,
) -> dict:
    """The ``demo`` study: RoadSeg-18 with RGBD and with SNE-RGBD on generated road scenes, paired over seeds.

    Both setups of a seed see the same frames, data order and initial shared layers; only the second stream
    differs (depth vs SNE normals computed inside the model). Each cell is scored on held-out day / sunset frames
    (in-distribution) and on night / fog / rain frames (lighting shift). Writes ``comparison.md`` with the
    tables and pictures, and a sheet ``freespace.png`` of test frames with the SNE normals.

    Args:
        out_dir: the demo folder (``study/`` is created in it; finished cells are reused).
        profile: the study (default: the ``demo`` profile of :mod:`sne_kornia.engine.comparison.profiles`).
        jobs: cells trained at once (default: 2 on a machine with 2 or more cores).

    Returns:
        ``{"rows": aggregated rows, "records": cell records, "report": Path, "sheet": Path}``.
    """
    import os

    from sne_kornia.engine import model_from_checkpoint
    from sne_kornia.engine.comparison import aggregate, get_profile, run_study, study_datasets, write_report
    from sne_kornia.engine.comparison.cells import prepare_data
    from sne_kornia.engine.predict import overlay_errors

    profile = profile or get_profile("demo")
    out = Path(out_dir)
    study = out / "study"
    jobs = jobs or (2 if (os.cpu_count() or 1) >= 2 else 1)
    records = run_study(profile, study, tables=("main",), jobs=jobs, progress=progress)
    rows = aggregate(records)
    report = write_report(profile, study, out / "comparison.md", tables=("main",))

    # A picture of test frames of both conditions: the image, SNE normals, both seed-0 predictions' errors.
    sets = study_datasets(profile, prepare_data(profile, study, progress=False))
    seed, arch = min(profile.seeds), next(iter(profile.networks))
    models = {
        r["setup"]: model_from_checkpoint(Path(r["run_dir"]) / "best.pt", "cpu")[0].eval()
        for r in records
        if r["seed"] == seed and r["arch"] == arch
    }
    sne_model = next(m for s, m in models.items() if s.startswith("sne"))
    panels = []
    with torch.inference_mode():
        for cond in ("test", "shift"):
            s = sets[cond][0]
            batch = {k: s[k][None] for k in ("rgb", "depth", "camera_matrix")}
            rgb = (s["rgb"].permute(1, 2, 0).numpy() * 255).astype("uint8")
            label = s["label"].numpy()
            normals = sne_model.sne(batch["depth"], batch["camera_matrix"])
            panels += [
                (f"{cond} {s['name']}: image", rgb),
                ("SNE normals (computed inside the model)", normals_to_rgb(normals)),
            ]
            for setup, model in models.items():
                pred = model(batch).argmax(1)[0].numpy() == 1
                panels.append(
                    (f"RoadSeg-18 {setup.upper()}: TP green, FN red, FP blue", overlay_errors(rgb, pred, label))
                )
    sheet = out / "freespace.png"
    save_sheet(sheet, panels, ncols=2 + len(models), panel_width=4.0)
    return {"rows": rows, "records": records, "report": report, "sheet": sheet}


def format_study(rows: list[dict]) -> str:
    """The with/without rows of the demo study under both test conditions (scores in %, mean ± std over seeds)."""
    from sne_kornia.engine.comparison.report import format_rows

    parts = []
    for cond, title in (
        ("test", "in-distribution test (day, sunset)"),
        ("shift", "lighting-shift test (night, fog, rain)"),
    ):
        parts.append(f"{title}:\n\n" + format_rows(rows, cond))
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sne_kornia.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="outputs/demo", help="output folder")
    parser.add_argument("--size", type=hxw_type(example="180x600"), default=DEMO_SIZE, help="HxW of the analytic scene")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--normals-only", action="store_true", help="skip the training part")
    args = parser.parse_args(argv)
    H, W = args.size
    t0 = time.perf_counter()
    report = run_normals_demo(args.out, size=(H, W))
    print(
        f"Normals of the analytic scene '{report['scene']}' ({W}x{H}), scored on interior pixels against the "
        f"exact normals:\n"
    )
    print(format_table(report["results"]))
    print(f"\nwrote {report['sheet']} ({time.perf_counter() - t0:.1f} s)")
    if args.normals_only:
        return 0

    t1 = time.perf_counter()
    print(
        "\nFreespace: RoadSeg-18 with RGBD vs SNE-RGBD on generated road scenes (the 'demo' profile of "
        "`sne-kornia compare`), paired over two seeds; tested on day/sunset and on night/fog/rain frames..."
    )
    train = run_training_demo(args.out, progress=not args.no_progress)
    print("\n" + format_study(train["rows"]))
    print(f"Report:   {train['report']} (tables, TP/FN/FP sheets, radar plots, the delta chart)")
    print(f"Pictures: {train['sheet']} (test frames: image, SNE normals, errors of both models)")
    print(
        f"({time.perf_counter() - t1:.0f} s; a small budget: `sne-kornia compare --profile cpu` runs every network, "
        "see docs/comparison.md)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
