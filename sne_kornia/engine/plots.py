"""Radar plots of the paper's five metrics (its figures 5 and 6), drawn on matplotlib's Agg canvas."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["radar_plot"]

LABELS = {"accuracy": "Acc", "precision": "Pre", "recall": "Rec", "fscore": "F-score", "iou": "IoU"}


def radar_plot(
    series: Mapping[str, Mapping[str, float]],
    path: str | os.PathLike,
    title: str = "",
    metrics: Sequence[str] = tuple(LABELS),
    r_min: float | None = None,
) -> Path:
    """Write a radar (polar) plot of several setups' metrics to a PNG.

    Args:
        series: ``{legend label: {metric: value in [0, 1]}}``, e.g. ``{"rgbd": {...}, "sne-rgbd": {...}}``.
        path: the PNG to write.
        title: figure title (e.g. the architecture).
        metrics: the metric keys, in clockwise order from the top.
        r_min: inner radius of the axes (default: a little below the smallest value, so differences show; the
            title then says where the axes start).

    Example:
        >>> import tempfile, pathlib
        >>> p = radar_plot({"rgbd": dict(accuracy=.9, precision=.8, recall=.85, fscore=.82, iou=.7)},
        ...                pathlib.Path(tempfile.mkdtemp()) / "r.png", title="roadseg")
        >>> p.stat().st_size > 0
        True
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not series:
        raise ValueError("radar_plot: series is empty")
    for label, values in series.items():
        missing = [m for m in metrics if m not in values]
        if missing:
            raise KeyError(f"radar_plot: series {label!r} lacks metric(s) {missing}")
    angles = [2 * math.pi * i / len(metrics) for i in range(len(metrics))]
    lowest = min(float(v[m]) for v in series.values() for m in metrics)
    if r_min is None:
        r_min = max(0.0, math.floor((lowest - 0.05) * 20) / 20)
    fig = Figure(figsize=(4.8, 4.8), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_offset(math.pi / 2)  # first metric at the top, then clockwise
    ax.set_theta_direction(-1)
    for label, values in series.items():
        r = [float(values[m]) for m in metrics]
        # with SNE solid, without dashed, as the paper's with/without pairs
        style = "-" if str(label).startswith("sne") else "--"
        ax.plot(angles + angles[:1], r + r[:1], style, marker="o", linewidth=1.6, label=label)
        ax.fill(angles + angles[:1], r + r[:1], alpha=0.12)
    ax.set_xticks(angles)
    ax.set_xticklabels([LABELS.get(m, m) for m in metrics])
    ax.set_ylim(r_min, 1.0)
    ax.yaxis.set_major_formatter(lambda v, _pos: f"{100 * v:.0f}")  # percent, as every score shown to a person
    ax.set_rlabel_position(180 / len(metrics))
    ax.grid(True, alpha=0.4)
    if r_min > 0:  # a cut radius magnifies differences: say where the axes start
        title = f"{title}\n(radius from {100 * r_min:.0f} % to 100 %)" if title else f"radius from {100 * r_min:.0f} %"
    if title:
        ax.set_title(title, pad=18)
    ax.legend(loc="lower right", bbox_to_anchor=(1.18, -0.08), fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
