"""The study's report: ``comparison.md`` rebuilt from the cached cells (tables, verdicts, pictures).

Everything in it is read from the cells' ``cell.json`` of the profile's planned cells: a cell not run yet is
listed as missing, never left out silently, and no number is chosen after seeing the test splits (the profile
and its cells are fixed before; the best checkpoint of a cell is chosen on its validation split).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from sne_kornia.metrics import METRIC_NAMES

from .aggregate import CONDITIONS, Row, aggregate
from .budget import cell_seconds, machine_seconds, project_cells
from .cells import (
    Cell,
    cell_predictions,
    collect,
    machine_name,
    picture_frames,
    prepare_data,
    study_datasets,
)
from .figures import delta_bar_chart, kitti_sheet, radar_plots, setup_sheet
from .profiles import Profile, get_profile
from .study import select_cells

__all__ = ["format_rows", "write_report"]

#: The tag of the real KITTI frame's predictions in a cell's ``predictions/``.
KITTI_TAG = "kitti-um_000000"

_SHORT = {"accuracy": "Acc", "precision": "Pre", "recall": "Rec", "fscore": "F", "iou": "IoU"}
_COND_TITLE = {"test": "in-distribution test (day, sunset)", "shift": "lighting-shift test (night, fog, rain)"}


def _plan_sentence(projected: list[tuple[Cell, float | None]], this_machine: bool) -> str:
    """The report header's sentence on the whole plan's projected machine time."""
    known = [sec for _, sec in projected if sec is not None]
    unknown = len(projected) - len(known)
    text = (
        f"The whole plan ({len(projected)} cells), each cell at the quietest done cell of its network, variant and "
        f"setup{' on this machine' if this_machine else ''}: about {sum(known) / 3600:.2f} h of the machine"
    )
    if unknown:
        has = (
            "planned cell has no done cell of its kind"
            if unknown == 1
            else "planned cells have no done cell of their kind"
        )
        text += f" for the {len(known)} cells of kinds done so far ({unknown} {has} yet)"
    return text + "."


def _data_digests(out: Path, records: list[dict[str, Any]]) -> list[str]:
    """A paragraph where cells saw data generated on more than one machine (digests differ), else nothing."""
    manifest = json.loads((out / "data" / "manifest.json").read_text())
    seen = Counter(r.get("data_digest", manifest["digest"]) for r in records)
    if not manifest.get("regenerated") and set(seen) <= {manifest["digest"]}:
        return []
    where = {g["digest"]: g.get("cpu", "another machine") for g in manifest.get("regenerated", [])}
    parts = [
        f"{d} ({n} cells; "
        + ("as first generated" if d == manifest["digest"] else f"generated again on {where.get(d, 'unknown')}")
        + ")"
        for d, n in seen.most_common()
    ]
    return [
        "**Data digests**: the data were generated again on another machine and differ bitwise from the first "
        "(NumPy / OpenCV take other floating-point paths on other CPUs: frames equal up to the last bits and a "
        "few quantised pixels); the cells saw: " + "; ".join(parts) + ".",
        "",
    ]


def _pm(row: Row, key: str, signed: bool = False) -> str:
    mean, std = 100 * row[f"{key}_mean"], 100 * row[f"{key}_std"]
    return f"{mean:+.1f} ± {std:.1f}" if signed else f"{mean:.1f} ± {std:.1f}"


def format_rows(rows: list[Row], cond: str, variant_column: bool = False) -> str:
    """A Markdown table of ``rows`` under one condition: mean ± std (%) over seeds, deltas in points."""
    head = ["Network"] + (["Variant"] if variant_column else []) + ["Setup", "Seeds"]
    head += [_SHORT[m] for m in METRIC_NAMES] + ["ΔF", "ΔIoU", "sign held", "verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * (len(head) - 9) + ["---:"] * 9) + "|"]
    for r in rows:
        cells = [r["arch"]] + ([r["variant"]] if variant_column else []) + [r["setup"], str(len(r["seeds"]))]
        cells += [_pm(r, f"{cond}_{m}") for m in METRIC_NAMES]
        if f"{cond}_delta_fscore_mean" in r:
            cells += [_pm(r, f"{cond}_delta_fscore", True), _pm(r, f"{cond}_delta_iou", True)]
            cells += [f"{r[f'{cond}_delta_held']}/{r[f'{cond}_delta_n']}", r[f"{cond}_verdict"]]
        else:
            cells += ["", "", "", ""]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _summary(rows: list[Row], cond: str) -> str:
    pairs = [r for r in rows if f"{cond}_verdict" in r]
    if not pairs:
        return "no with/without pair is complete yet."
    counts = {v: sum(r[f"{cond}_verdict"] == v for r in pairs) for v in ("helps", "hurts", "within noise", "one seed")}
    helps = ", ".join(
        f"{r['arch']} {r['variant']} {r['setup']}".replace("  ", " ") for r in pairs if r[f"{cond}_verdict"] == "helps"
    )
    text = (
        f"of {len(pairs)} with/without pairs, SNE helps beyond the seed noise in {counts['helps']}, hurts in "
        f"{counts['hurts']}, is within the noise in {counts['within noise']}"
        + (f" and has one seed in {counts['one seed']}" if counts["one seed"] else "")
        + "."
    )
    return text + (f" Helps: {helps}." if helps else "")


def _seed0_predictions(profile: Profile, records: list[dict[str, Any]], rows: list[Row], samples: dict[str, Any]):
    """Seed-0 road masks of each main network, ``{arch: {setup: {tag: mask}}}``, and each network's best setup
    (mean test F). The masks are the cells' kept ones (predicted from ``best.pt`` where not kept yet)."""
    by_arch: dict[str, dict[str, Any]] = {}
    for rec in records:
        if rec["table"] == "main" and rec["seed"] == min(profile.seeds):
            masks = cell_predictions(Path(rec["run_dir"]), samples)
            by_arch.setdefault(rec["arch"], {})[rec["setup"]] = masks
    best = {}
    for arch in by_arch:
        mine = [r for r in rows if r["table"] == "main" and r["arch"] == arch and r["setup"] in by_arch[arch]]
        if mine:
            best[arch] = max(mine, key=lambda r: r["test_fscore_mean"])["setup"]
    return by_arch, best


def _kitti_sample(frame_dir: Path, size: tuple[int, int]) -> dict[str, Any] | None:
    import torch

    from sne_kornia.engine.loaders import resize_sample
    from sne_kornia.io.calib import read_camera_matrix
    from sne_kornia.io.depth import read_depth_u16
    from sne_kornia.io.images import read_rgb

    if not (frame_dir / "rgb.png").is_file():
        return None
    rgb = torch.from_numpy(read_rgb(frame_dir / "rgb.png")).permute(2, 0, 1).contiguous()
    depth = torch.from_numpy(read_depth_u16(frame_dir / "depth_u16.png"))[None]
    K = torch.from_numpy(read_camera_matrix(frame_dir / "camera_matrix.txt")).float()
    sample = {"rgb": rgb, "depth": depth, "camera_matrix": K, "original_size": tuple(rgb.shape[-2:])}
    return resize_sample(sample, size)


def write_report(
    profile: Profile | str,
    out: str | Path,
    doc: str | Path | None = None,
    *,
    tables: tuple[str, ...] = ("main", "ablation"),
    kitti_frame: str | Path | None = None,
    wall_time_s: float | None = None,
    pictures: bool = True,
    note: str | None = None,
    accept_regenerated_data: bool = False,
) -> Path:
    """Write the study's Markdown report (default ``OUT/comparison.md``) and its pictures beside it.

    Args:
        profile: the study's profile (or its name).
        out: the study folder.
        doc: the Markdown file to write (its pictures go to ``<doc folder>/comparison/``).
        kitti_frame: a folder with ``rgb.png``, ``depth_u16.png``, ``camera_matrix.txt`` (the real KITTI frame of
            ``../shared``) to show the models on; skipped when absent.
        wall_time_s: the sitting's wall time, if known (the cells' own times are summed in any case).
        note: a paragraph about this sitting (e.g. what else ran on the machine), printed under the header.
        accept_regenerated_data: draw the pictures on data generated again that differ from the recorded ones.
    """
    import torch

    profile = get_profile(profile) if isinstance(profile, str) else profile
    out = Path(out)
    doc = Path(doc) if doc is not None else out / "comparison.md"
    figs = doc.parent / "comparison"
    planned = select_cells(profile, tables)
    records, missing = collect(profile, out, planned)
    rows = aggregate(records)
    main = [r for r in rows if r["table"] == "main"]
    ablation = [r for r in rows if r["table"] == "ablation"]
    train_s = sum(cell_seconds(r) for r in records)
    threads = sorted({r.get("threads") for r in records})
    # Each cell holds `threads` of its machine's cores for its wall time: kept full, the study takes about this.
    machine_s = sum(machine_seconds(r) for r in records)
    machines = Counter(r.get("cpu", "not recorded") for r in records)
    here = machine_name()
    projected = project_cells(planned, records, here)
    lines = [
        f"# With and without SNE: the `{profile.name}` profile",
        "",
        f"Written by `sne-kornia compare --profile {profile.name}` from its cache ({len(records)} of "
        f"{len(planned)} planned cells done) on {here}. Cells trained on: "
        + ", ".join(f"{m} ({n} cells)" for m, n in machines.most_common())
        + (" (timings of different machines do not compare)" if len(machines) > 1 else "")
        + f"; each cell ran with {', '.join(map(str, threads))} thread(s); torch {torch.__version__}. "
        f"Training and scoring time summed over cells: {train_s / 3600:.2f} h, so about "
        f"{machine_s / 3600:.2f} h of the machine with its cores kept busy (each cell's wall time x its threads "
        f"/ its machine's cores)"
        + (f"; wall time of the sitting {wall_time_s / 3600:.2f} h" if wall_time_s else "")
        + ". "
        + (_plan_sentence(projected, any(r.get("cpu") == here for r in records)) if records else ""),
        "",
        f"**Data**: generated road scenes at {profile.data.size[0]}x{profile.data.size[1]} (`sne_kornia.synth`, "
        f"seed {profile.data.seed}): {profile.data.frames} frames of {', '.join(profile.data.train_conditions)} "
        f"split {1 - profile.data.val_fraction - profile.data.test_fraction:.0%} / {profile.data.val_fraction:.0%}"
        f" / {profile.data.test_fraction:.0%} into train / val / in-distribution test, and "
        f"{profile.data.shift_frames} frames of {', '.join(profile.data.shift_conditions)} (seed "
        f"{profile.data.seed + 1}) as the lighting-shift test, never trained or validated on.",
        "",
        *_data_digests(out, records),
        *([f"**This sitting**: {note}", ""] if note else []),
        f"**Budget**: {profile.budget_note}; "
        + ", ".join(f"{k}={v}" for k, v in profile.train.items())
        + ". The best checkpoint of each cell is chosen on its validation F-score; no ImageNet weights. The "
        "training settings were chosen from validation scores only (pilot runs on the validation split, and the "
        "AdamW one-cycle settings that made U-Net and FuseNet learn in 300 steps): the test splits played no part "
        "in them. A network's own settings (under Networks) were chosen the same way where its cells did not "
        "learn in time on validation, or cut where the network alone overran the study's time budget (the "
        "profile's notes give the pilots and the reasons; no test score asked for either); all the cells of such "
        "a network were trained again with them (the settings are part of each cell's key).",
        "",
        "**Networks**: "
        + "; ".join(f"{a} ({s.describe()}: {', '.join(st)})" for a, (s, st) in profile.networks.items())
        + ".",
        "",
        f"**Seeds**: {len(profile.seeds)} per main cell ({', '.join(map(str, profile.seeds))}), "
        f"{len(profile.ablation_seeds)} per ablation cell. A with-SNE cell and its partner share the seed, the "
        "initial weights of every layer whose shape does not depend on the input, and the data order. ΔF, ΔIoU: "
        "with SNE minus its partner, per seed, then mean ± std (points); *sign held*: seeds whose delta has "
        "the mean's sign; *verdict*: `helps` / `hurts` when every seed agrees and |mean| > std, else "
        "`within noise`. Scores: mean ± std over seeds, in %.",
        "",
    ]
    for cond in CONDITIONS:
        lines += [f"## Main matrix: {_COND_TITLE[cond]}", "", format_rows(main, cond), _summary(main, cond), ""]
    if "ablation" in tables:
        for cond in CONDITIONS:
            lines += [f"## RoadSeg ablation (the paper's Table 3): {_COND_TITLE[cond]}", ""]
            lines += [format_rows(ablation, cond, variant_column=True) if ablation else "no ablation cell done yet.\n"]
    if missing:
        by_net: dict[str, list[str]] = {}
        for c in missing:
            by_net.setdefault(f"{c.table} {c.label}", []).append(f"{c.setup}/s{c.seed}")
        names = "; ".join(f"{k}: {', '.join(v)}" for k, v in by_net.items())
        lines += [
            "## Cells not run yet",
            "",
            f"{len(missing)} planned cells have no result yet (the same command continues the study): {names}.",
            "",
        ]
    if records:
        speed = {}
        for r in records:
            speed.setdefault(f"{r['arch']} {r['variant']}".strip(), []).append(r["images_per_s"] or 0.0)
        lines += [
            "## Training speed",
            "",
            "Mean training images/s per cell (augmentation, SNE, forward, backward, "
            "optimiser; validation excluded), with the cell's threads:",
            "",
        ]
        plan: dict[str, list[float | None]] = {}
        for c, sec in projected:
            plan.setdefault(c.label, []).append(sec)
        lines += [
            "| Network | images/s | planned cells | projected machine time (h) |",
            "|---|---:|---:|---:|",
        ]
        for k, v in speed.items():
            secs = plan.get(k, [])
            known = [x for x in secs if x is not None]
            hours = f"{sum(known) / 3600:.2f}" + (
                f" ({len(secs) - len(known)} unknown)" if len(known) < len(secs) else ""
            )
            lines.append(f"| {k} | {sum(v) / len(v):.1f} | {len(secs)} | {hours} |")
        lines += [
            "",
            "Projected machine time: every planned cell of the network at the quietest done cell of its setup "
            "(wall time x threads / cores), as in the header.",
            "",
        ]
    if pictures and main:
        lines += _pictures(profile, out, records, rows, figs, doc, kitti_frame, accept_regenerated_data)
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines) + "\n")
    return doc


def _pictures(profile, out, records, rows, figs, doc, kitti_frame, accept_regenerated) -> list[str]:
    rel = figs.relative_to(doc.parent) if figs.is_relative_to(doc.parent) else figs
    lines = ["## Pictures", ""]
    if any("test_delta_fscore_mean" in r for r in rows):
        delta_bar_chart(rows, figs / "delta_fscore.png", f"{profile.name} profile: Δ F-score with SNE, mean ± std")
        lines += ["![delta F-score](" + str(rel / "delta_fscore.png") + ")", ""]
    radar_plots(rows, figs)
    manifest = prepare_data(profile, out, progress=False, accept_regenerated=accept_regenerated)
    frames = picture_frames(study_datasets(profile, manifest))
    samples = {tag: sample for cond in frames.values() for tag, sample in cond}
    kitti = _kitti_sample(Path(kitti_frame), profile.data.size) if kitti_frame else None
    if kitti is not None:
        samples[KITTI_TAG] = kitti
    by_arch, best = _seed0_predictions(profile, records, rows, samples)
    lines += [
        "Per network (seed 0): test frames with TP green, FN red, FP blue for each setup, two in-distribution "
        "and two lighting-shift frames; radar plots of the mean metrics.",
        "",
    ]
    for arch, masks in by_arch.items():
        lines += [f"### {arch}", ""]
        if setup_sheet(arch, masks, frames, figs / f"sheet_{arch}.png") is not None:
            lines += [f"![{arch} sheet]({rel / f'sheet_{arch}.png'})", ""]
        else:
            lines += ["(no sheet: these cells kept no predictions and have no checkpoint to predict them from)", ""]
        lines += [f"![{arch} radar {c}]({rel / f'radar_{arch}_{c}.png'})" for c in CONDITIONS] + [""]
    on_kitti = {f"{a} {s}": by_arch[a][s][KITTI_TAG] for a, s in best.items() if KITTI_TAG in by_arch[a][s]}
    if kitti is not None and on_kitti:
        kitti_sheet(on_kitti, kitti, figs / "kitti_frame.png")
        lost = sorted(set(best) - {name.split()[0] for name in on_kitti})
        lines += [
            "### On the real KITTI frame",
            "",
            "Each network in its best setup, trained on generated data only, on the real KITTI frame of "
            "`../shared` resized to the training size: predicted road in green. It has no label, so it is "
            "pictured, not scored; it shows how far the generated data carries to a real road, no more."
            + (f" Not shown (no kept prediction, no checkpoint): {', '.join(lost)}." if lost else ""),
            "",
            f"![KITTI]({rel / 'kitti_frame.png'})",
            "",
        ]
    return lines
