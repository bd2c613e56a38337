"""Run logs: ``metrics.jsonl`` (one record per epoch), ``metrics.csv`` (the same, as a table) and TensorBoard
scalars when ``tensorboard`` is installed (optional: skipped silently otherwise, as it changes no numbers)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

__all__ = ["MetricsLog", "read_jsonl"]


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    path = Path(path)
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class MetricsLog:
    """Appends epoch records to ``run_dir/metrics.jsonl`` and rewrites ``metrics.csv`` from it.

    Args:
        run_dir: the run folder.
        keep_until_epoch: on resume, records of later epochs (written after the checkpoint that is resumed)
            are dropped so that the log matches the resumed state.
        tensorboard: write TensorBoard scalars to ``run_dir/tb`` when the package is importable.
    """

    def __init__(self, run_dir: str | Path, keep_until_epoch: int | None = None, tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.jsonl = self.run_dir / "metrics.jsonl"
        self.csv = self.run_dir / "metrics.csv"
        records = read_jsonl(self.jsonl)
        if keep_until_epoch is not None:
            kept = [r for r in records if r.get("epoch", 0) <= keep_until_epoch]
            if len(kept) != len(records):
                self.jsonl.write_text("".join(json.dumps(r) + "\n" for r in kept))
            records = kept
        elif records:
            self.jsonl.write_text("")
            records = []
        self.records = records
        self._tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is optional
                SummaryWriter = None
            if SummaryWriter is not None:
                self._tb = SummaryWriter(str(self.run_dir / "tb"))

    def log(self, record: dict[str, Any]) -> None:
        record = {k: _clean(v) for k, v in record.items()}
        self.records.append(record)
        with open(self.jsonl, "a") as f:
            f.write(json.dumps(record) + "\n")
        self._write_csv()
        if self._tb is not None:
            step = int(record.get("step", record.get("epoch", 0)))
            for key, value in record.items():
                if isinstance(value, (int, float)) and key not in ("epoch", "step"):
                    self._tb.add_scalar(key.replace("_", "/", 1), value, step)
            self._tb.flush()

    @property
    def tensorboard(self) -> bool:
        """Whether TensorBoard events are written (the optional ``tensorboard`` package is installed)."""
        return self._tb is not None

    def log_images(self, tag: str, images: dict[str, Any], step: int) -> None:
        """TensorBoard images (``{name: (H, W, 3) uint8}``) under ``tag/name``; nothing without TensorBoard."""
        if self._tb is None:
            return
        for name, image in images.items():
            self._tb.add_image(f"{tag}/{name}", image, step, dataformats="HWC")
        self._tb.flush()

    def log_scores(self, tag: str, scores: dict[str, Any], step: int) -> None:
        """TensorBoard scalars ``tag/metric`` of a score dict (e.g. the test scores at the end of a run)."""
        if self._tb is None:
            return
        for key, value in scores.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                self._tb.add_scalar(f"{tag}/{key}", value, step)
        self._tb.flush()

    def _write_csv(self) -> None:
        columns: list[str] = []
        for r in self.records:
            columns += [k for k in r if k not in columns]
        with open(self.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            writer.writerows(self.records)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()


def prediction_overlays(model: nn.Module, batch: dict[str, Any], frames: int = 2) -> dict[str, np.ndarray]:
    """TP / FN / FP overlays (green / red / blue, ``(H, W, 3)`` uint8) of the first frames of ``batch``, for
    TensorBoard; the model is run in eval mode and left in the mode it was in."""
    import torch

    from .predict import overlay_errors

    was_training = model.training
    model.eval()
    with torch.inference_mode():
        pred = model(batch).argmax(1) == 1
    model.train(was_training)
    images = {}
    for i in range(min(frames, pred.shape[0])):
        rgb = (batch["rgb"][i].float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)
        images[f"frame{i}"] = overlay_errors(rgb, pred[i].cpu().numpy(), batch["label"][i].cpu().numpy())
    return images
