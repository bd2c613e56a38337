"""The study's pictures, as the paper's figures: TP / FN / FP sheets, radar plots, a delta bar chart, and the
generated-data models on the real KITTI frame."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .aggregate import CONDITIONS, Row

__all__ = ["delta_bar_chart", "kitti_sheet", "radar_plots", "setup_sheet"]

_CONDITION_NAMES = {"test": "in-distribution (day, sunset)", "shift": "lighting shift (night, fog, rain)"}


def delta_bar_chart(rows: Sequence[Row], path: Path, title: str) -> Path:
    """One pair of bars per with-SNE row: mean delta F-score (points) under each condition, std error bars."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in rows if "test_delta_fscore_mean" in r]
    if not rows:
        raise ValueError("delta_bar_chart: no row with a with/without-SNE delta")
    labels = [f"{r['arch']} {r['variant']}\n{r['setup']}".strip() for r in rows]
    x = np.arange(len(rows))
    fig = Figure(figsize=(max(6.0, 0.75 * len(rows) + 2), 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for k, cond in enumerate(CONDITIONS):
        mean = [100 * r[f"{cond}_delta_fscore_mean"] for r in rows]
        std = [100 * r[f"{cond}_delta_fscore_std"] for r in rows]
        ax.bar(x + (k - 0.5) * 0.38, mean, 0.38, yerr=std, capsize=3, label=_CONDITION_NAMES[cond])
    ax.axhline(0, color="black", linewidth=0.8)
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=7, rotation=45, ha="right")
    ax.set_ylabel("Δ F-score with SNE (points)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def radar_plots(rows: Sequence[Row], folder: Path) -> list[Path]:
    """Per network and condition, the five mean metrics of each of its setups (``radar_<arch>_<cond>.png``)."""
    from sne_kornia.engine.plots import radar_plot
    from sne_kornia.metrics import METRIC_NAMES

    paths = []
    for arch in dict.fromkeys(r["arch"] for r in rows if r["table"] == "main"):
        mine = [r for r in rows if r["table"] == "main" and r["arch"] == arch]
        for cond in CONDITIONS:
            series = {r["setup"]: {m: r[f"{cond}_{m}_mean"] for m in METRIC_NAMES} for r in mine}
            title = f"{arch}: {_CONDITION_NAMES[cond]}"
            paths.append(radar_plot(series, folder / f"radar_{arch}_{cond}.png", title=title))
    return paths


def _rgb_uint8(sample: dict[str, Any]) -> np.ndarray:
    rgb = sample["rgb"].detach().float().clamp(0, 1).permute(1, 2, 0).numpy()
    return (rgb * 255 + 0.5).astype(np.uint8)


def setup_sheet(
    arch: str,
    masks: dict[str, dict[str, np.ndarray]],
    frames: dict[str, list[tuple[str, dict[str, Any]]]],
    path: Path,
) -> Path | None:
    """A sheet for one network: per frame (of each condition) the RGB and each setup's TP / FN / FP overlay
    (green / red / blue).

    Args:
        masks: setup -> frame tag -> predicted road, ``(H, W)`` bool (a setup without a frame's mask is left out
            of that row).
        frames: condition -> ``[(tag, sample), ...]`` (:func:`~sne_kornia.engine.comparison.cells.picture_frames`).

    Returns:
        ``path``, or None (nothing written) where no setup has a mask of any frame.
    """
    from sne_kornia.engine.predict import overlay_errors
    from sne_kornia.viz import save_sheet

    if not any(masks.values()):
        return None
    panels = []
    for cond, samples in frames.items():
        for i, (tag, sample) in enumerate(samples):
            rgb = _rgb_uint8(sample)
            label = sample["label"].numpy()
            panels.append((f"{cond} frame {i + 1}", rgb))
            for setup, by_tag in masks.items():
                if tag in by_tag:
                    panels.append((f"{arch} {setup}", overlay_errors(rgb, by_tag[tag], label)))
                else:
                    panels.append((f"{arch} {setup}: not kept", np.zeros_like(rgb)))
    save_sheet(path, panels, ncols=1 + len(masks), panel_width=2.6, dpi=90)
    return path


def kitti_sheet(masks: dict[str, np.ndarray], sample: dict[str, Any], path: Path) -> Path:
    """Each network (its best setup, trained on generated data) on the real KITTI frame: predicted road tinted
    green. Not scored: the frame has no label.

    Args:
        masks: panel title -> predicted road, ``(H, W)`` bool.
    """
    from sne_kornia.engine.predict import overlay_prediction
    from sne_kornia.viz import save_sheet

    rgb = _rgb_uint8(sample)
    panels = [("KITTI um_000000 (real, unlabelled)", rgb)]
    panels += [(name, overlay_prediction(rgb, mask)) for name, mask in masks.items()]
    save_sheet(path, panels, ncols=3, panel_width=3.6, dpi=90)
    return path
