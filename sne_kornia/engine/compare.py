"""The paper's comparison: every architecture with and without SNE, on one data set, under one budget.

Each cell (architecture x setup) is an ordinary run in ``out/runs/<arch>-<setup>/``; a finished cell (its
``result.json`` exists) is skipped on a re-run and an interrupted one resumes from its ``last.pt``, so a matrix
can be stopped and continued. The table (``table.md``, ``table.csv``) lists the test scores (validation scores
where the recipe has no test split) and, for ``sne-*`` rows, the change against the same architecture without SNE
(``sne-rgbd`` vs ``rgbd``, ``sne-depth`` vs ``depth``); ``radar_<arch>.png`` plots the five metrics.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from sne_kornia.metrics import METRIC_NAMES

from .config import RESULT_NEUTRAL_FIELDS, TrainConfig
from .distributed import cleanup_distributed, init_distributed
from .plots import radar_plot
from .trainer import resume_config, train

__all__ = ["COUNTERPART", "compare", "format_table", "table_rows"]

#: The setup each SNE setup is compared against.
COUNTERPART = {"sne-rgbd": "rgbd", "sne-depth": "depth"}
_COLUMNS = {"accuracy": "Acc", "precision": "Pre", "recall": "Rec", "fscore": "F-score", "iou": "IoU"}


def _cell_result(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / "result.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _check_budget(run_dir: Path, wanted: TrainConfig) -> None:
    """A kept cell must have been trained as asked now (network, backbone, options, budget, seed...), else the
    table would mix cells of different studies."""
    saved_path = run_dir / "config.json"
    if not saved_path.is_file():
        return
    saved, asked = TrainConfig.load(saved_path).to_dict(), wanted.to_dict()
    diffs = [
        f"{k}: kept {saved.get(k)!r} vs asked {asked.get(k)!r}"
        for k in sorted(set(saved) | set(asked))
        if k not in RESULT_NEUTRAL_FIELDS
        and saved.get(k) != asked.get(k)
        and not (k == "epochs" and asked.get("max_steps"))
    ]
    if diffs:
        raise ValueError(
            f"compare: the kept run {run_dir} was trained otherwise ({'; '.join(diffs)}); "
            "use another output folder, or delete that run to train it again"
        )


def _network_of(run_dir: Path) -> dict[str, Any]:
    """The backbone and network options a cell was trained with (from its config.json), for the table."""
    path = run_dir / "config.json"
    cfg = json.loads(path.read_text()) if path.is_file() else {}
    options = {k: v for k, v in (cfg.get("model_kwargs") or {}).items() if k != "sne"}
    return {"backbone": cfg.get("backbone"), "options": json.dumps(options, sort_keys=True) if options else ""}


def table_rows(
    results: dict[tuple[str, str], dict[str, Any]], archs: Sequence[str], setups: Sequence[str]
) -> list[dict[str, Any]]:
    """One row per (arch, setup): the five metrics (test, else val) and the deltas against the non-SNE setup."""
    rows = []
    for arch in archs:
        for setup in setups:
            res = results[(arch, setup)]
            scores = res.get("test_metrics") or res["val_metrics"]
            row: dict[str, Any] = {
                "arch": arch,
                "setup": setup,
                **_network_of(Path(res["run_dir"])),
                "split": "test" if res.get("test_metrics") else "val",
                "best_epoch": res["best_epoch"],
                "run_dir": res["run_dir"],
            }
            row.update({m: scores[m] for m in METRIC_NAMES})
            base = COUNTERPART.get(setup)
            if base in setups:
                other = results[(arch, base)]
                other_scores = other.get("test_metrics") or other["val_metrics"]
                row.update({f"delta_{m}": scores[m] - other_scores[m] for m in METRIC_NAMES})
            rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table in the paper's form (scores in %, deltas in percentage points)."""
    has_delta = any("delta_fscore" in r for r in rows)
    head = ["Architecture", "Setup"] + [_COLUMNS[m] for m in METRIC_NAMES]
    if has_delta:
        head += [f"Δ{_COLUMNS[m]}" for m in METRIC_NAMES]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|"]
    for r in rows:
        network = ", ".join(x for x in (r.get("backbone"), r.get("options")) if x)
        cells = [f"{r['arch']} ({network})" if network else r["arch"], r["setup"]]
        cells += [f"{100 * r[m]:.2f}" for m in METRIC_NAMES]
        if has_delta:
            cells += [f"{100 * r[f'delta_{m}']:+.2f}" if f"delta_{m}" in r else "" for m in METRIC_NAMES]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def compare(
    recipe: str,
    archs: Sequence[str],
    setups: Sequence[str] = ("rgbd", "sne-rgbd"),
    *,
    epochs: int,
    out_dir: str | os.PathLike,
    steps_per_epoch: int | None = None,
    seed: int = 0,
    size: tuple[int, int] | str | None = None,
    batch_size: int | None = None,
    progress: bool = True,
    per_arch: dict[str, dict[str, Any]] | None = None,
    **overrides: Any,
) -> list[dict[str, Any]]:
    """Train and test ``archs x setups`` on one recipe with the same epochs / steps, seed and size.

    Args:
        recipe: recipe name.
        archs: zoo model names.
        setups: setups to run for each architecture.
        epochs, steps_per_epoch, seed, size, batch_size: the shared budget.
        out_dir: the matrix folder (``runs/``, ``table.md``, ``table.csv``, ``rows.json``, ``radar_*.png``).
        overrides: other :class:`TrainConfig` fields shared by every cell (e.g. ``patience``, ``lr``,
            ``data_root``, ``device``, ``backbone``).
        per_arch: :class:`TrainConfig` fields of one architecture, e.g. ``{"roadseg": {"backbone": "resnet18"},
            "unet": {"model_kwargs": {"base_width": 16}}}`` (over ``overrides``).

    Returns:
        The table rows (see :func:`table_rows`).
    """
    archs, setups = list(archs), list(setups)
    if not archs or not setups:
        raise ValueError("compare needs at least one architecture and one setup")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = TrainConfig(
        recipe=recipe,
        epochs=epochs,
        steps_per_epoch=steps_per_epoch,
        seed=seed,
        size=size,
        batch_size=batch_size,
        progress=progress,
        **overrides,
    )
    per_arch = dict(per_arch or {})
    unknown = sorted(set(per_arch) - set(archs))
    if unknown:
        raise ValueError(f"compare: per-architecture settings for {unknown}, which are not in archs {archs}")
    cells = {}
    for arch in archs:
        for setup in setups:
            run_dir = out / "runs" / f"{arch}-{setup}"
            fields = {
                **per_arch.get(arch, {}),
                "arch": arch,
                "setup": setup,
                "run_dir": str(run_dir),
                "overwrite": True,
            }
            cells[(arch, setup)] = (run_dir, dataclasses.replace(base, **fields))
    # Every kept cell is checked before the first is trained: a mismatch found after hours of training is late.
    for run_dir, cell in cells.values():
        _check_budget(run_dir, cell.resolve())
    results: dict[tuple[str, str], dict[str, Any]] = {}
    # One process group for the whole matrix under torchrun (train() reuses it instead of re-creating it).
    info = init_distributed(base.device)
    try:
        bar = tqdm(cells, desc="compare", unit="run", disable=not (progress and info.is_main), dynamic_ncols=True)
        for arch, setup in bar:
            bar.set_postfix_str(f"{arch}/{setup}")
            run_dir, cell = cells[(arch, setup)]
            done = _cell_result(run_dir)
            if done is None:
                if (run_dir / "last.pt").is_file():
                    train(resume_config(run_dir, progress=progress), resume=run_dir)
                else:
                    train(cell)
                done = _cell_result(run_dir)
            if done is None:
                raise RuntimeError(f"compare: the run of {arch}/{setup} finished without {run_dir / 'result.json'}")
            results[(arch, setup)] = done
        bar.close()
    finally:
        cleanup_distributed(info)
    rows = table_rows(results, archs, setups)
    if not info.is_main:
        return rows

    (out / "table.md").write_text(
        f"# {recipe}: {', '.join(archs)} x {', '.join(setups)}\n\n"
        f"Budget: {epochs} epoch(s)"
        + (f" x {steps_per_epoch} step(s)" if steps_per_epoch else "")
        + f", seed {seed}, size {base.resolve().size[0]}x{base.resolve().size[1]}; scores in %, on the "
        f"{rows[0]['split']} split, from each run's best checkpoint; Δ = with SNE minus without, in points.\n\n"
        + format_table(rows)
    )
    columns = list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    (out / "rows.json").write_text(json.dumps(rows, indent=2) + "\n")
    for arch in archs:
        series = {r["setup"]: r for r in rows if r["arch"] == arch}
        radar_plot(series, out / f"radar_{arch}.png", title=f"{arch} on {recipe}: with vs without SNE")
    return rows
