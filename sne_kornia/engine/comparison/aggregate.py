"""Seeds to statistics: mean +- std of each cell's metrics, and paired with/without-SNE deltas.

A delta is taken per seed between a with-SNE cell and its partner (same network, variant and seed), so seed
noise that both share cancels; its mean +- std over seeds, and in how many seeds its sign held, say whether SNE
helps beyond the noise. Nothing is dropped: a cell without all its seeds is reported with the seeds it has.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

from sne_kornia.metrics import METRIC_NAMES

from .profiles import COUNTERPART

__all__ = ["CONDITIONS", "Row", "aggregate", "mean_std", "verdict"]

#: The two test conditions: in-distribution (day, sunset) and lighting shift (night, fog, rain).
CONDITIONS = ("test", "shift")


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value)."""
    n = len(values)
    if n == 0:
        return math.nan, math.nan
    m = sum(values) / n
    if n == 1:
        return m, 0.0
    return m, math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))


def verdict(delta_mean: float, delta_std: float, held: int, n: int) -> str:
    """``helps`` / ``hurts`` when every seed agrees and the mean is beyond one std of the deltas, else
    ``within noise`` (one seed: ``one seed``)."""
    if n < 2:
        return "one seed"
    if held == n and abs(delta_mean) > delta_std:
        return "helps" if delta_mean > 0 else "hurts"
    return "within noise"


class Row(dict):
    """One table row: ``table, arch, variant, setup, seeds, {cond}_{metric}_mean/_std`` and, for a with-SNE
    setup, ``{cond}_delta_{metric}_mean/_std``, ``{cond}_delta_held`` (seeds whose delta had the mean's sign),
    ``{cond}_delta_n`` and ``{cond}_verdict`` (on the F-score)."""


def aggregate(records: Iterable[dict[str, Any]]) -> list[Row]:
    """Rows (in first-seen order of ``(table, arch, variant, setup)``) from the cells' records."""
    groups: dict[tuple, dict[int, dict]] = defaultdict(dict)
    for r in records:
        groups[(r["table"], r["arch"], r.get("variant", ""), r["setup"])][int(r["seed"])] = r
    rows: list[Row] = []
    for (table, arch, variant, setup), by_seed in groups.items():
        row = Row(table=table, arch=arch, variant=variant, setup=setup, seeds=sorted(by_seed))
        for cond in CONDITIONS:
            for m in METRIC_NAMES:
                row[f"{cond}_{m}_mean"], row[f"{cond}_{m}_std"] = mean_std([c[cond][m] for c in by_seed.values()])
        partner = groups.get((table, arch, variant, COUNTERPART.get(setup, "")))
        if partner:
            paired = sorted(set(by_seed) & set(partner))
            row["paired_seeds"] = paired
            for cond in CONDITIONS:
                for m in METRIC_NAMES:
                    deltas = [by_seed[s][cond][m] - partner[s][cond][m] for s in paired]
                    mean, std = mean_std(deltas)
                    row[f"{cond}_delta_{m}_mean"], row[f"{cond}_delta_{m}_std"] = mean, std
                    if m == "fscore":
                        held = sum((d > 0) == (mean > 0) and d != 0 for d in deltas)
                        row[f"{cond}_delta_held"], row[f"{cond}_delta_n"] = held, len(deltas)
                        row[f"{cond}_verdict"] = verdict(mean, std, held, len(deltas))
        rows.append(row)
    return rows
