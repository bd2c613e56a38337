"""How the commands print scores: human tables in percent, JSON in fractions.

One rule for every command: a score printed for a person (``evaluate``, ``train``, ``kitti evaluate``) is a
percentage with two decimals and the unit written (``F 94.37 %``), as in the paper's tables; a score in JSON
(``--json``, ``-o FILE``, ``result.json``, ``metrics.jsonl``) is the fraction in ``[0, 1]``, as the Python API
returns it. Counts (``tp``, ``frames``...) are plain integers in both.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["SCORES", "format_scores", "percent", "write_results"]

# The paper's five metrics, as (label, key of the metrics dict).
SCORES = (("Acc", "accuracy"), ("Pre", "precision"), ("Rec", "recall"), ("F", "fscore"), ("IoU", "iou"))


def percent(fraction: float) -> str:
    """``0.94371`` -> ``"94.37"`` (the unit is written once per line or column by the caller).

    Example:
        >>> percent(0.94371), percent(1.0)
        ('94.37', '100.00')
    """
    return f"{100 * float(fraction):.2f}"


def format_scores(name: str, metrics: Mapping[str, Any] | None) -> str:
    """One line of the paper's five metrics in percent, e.g. ``"test: Acc 97.10  Pre ... IoU 88.02 (%, 4 frames)"``.

    Example:
        >>> format_scores("test", {"accuracy": 0.971, "precision": 0.9, "recall": 0.8, "fscore": 0.847,
        ...                        "iou": 0.7346, "frames": 4})
        'test: Acc 97.10  Pre 90.00  Rec 80.00  F 84.70  IoU 73.46  (%, 4 frames)'
    """
    if not metrics:
        return f"{name}: (none)"
    scores = "  ".join(f"{label} {percent(metrics[key])}" for label, key in SCORES)
    return f"{name}: {scores}  (%, {metrics.get('frames', '?')} frames)"


def write_results(data: Any, *, output: str | None, as_json: bool, table: Callable[[], str]) -> None:
    """A command's results: JSON (fractions) to ``output`` if given, then JSON or the human table on stdout.

    Args:
        data: JSON-ready results.
        output: ``-o FILE`` or ``None``; its folder is created.
        as_json: ``--json``: JSON on stdout instead of the table.
        table: makes the table (called only when it is printed).
    """
    text = json.dumps(data, indent=2)
    if output:
        Path(output).parent.mkdir(parents=True, exist_ok=True)
        Path(output).write_text(text + "\n")
    print(text if as_json else table())
