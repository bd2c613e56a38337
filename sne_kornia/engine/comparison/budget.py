"""What a study's cells cost of their machine, and what the cells not run yet will cost (projected).

Both the report (its header and speed table) and the study (its plan line before training) read these.
"""

from __future__ import annotations

import os
from typing import Any

from .cells import Cell

__all__ = ["cell_seconds", "machine_seconds", "project_cells", "project_plan"]


def cell_seconds(record: dict[str, Any]) -> float:
    """A cell's wall time (seconds). A cell resumed after a kill records the wall time of its last sitting only;
    the epochs' own times (``train_time_s``) cover every sitting, so the larger of the two counts."""
    return max(record["wall_s"], record.get("train_time_s") or 0.0)


def machine_seconds(record: dict[str, Any]) -> float:
    """What a cell took of its machine: its wall time x its threads / its machine's cores (seconds)."""
    return cell_seconds(record) * (record.get("threads") or 1) / (record.get("cores") or os.cpu_count() or 1)


def project_cells(
    planned: list[Cell], records: list[dict[str, Any]], cpu: str | None = None
) -> list[tuple[Cell, float | None]]:
    """Each planned cell with its projected machine seconds (None: no done cell of its kind), as
    :func:`project_plan` counts them."""
    if cpu is not None and any(r.get("cpu") == cpu for r in records):
        records = [r for r in records if r.get("cpu") == cpu]
    quietest: dict[tuple, float] = {}
    for r in records:
        kind = (r["table"], r["arch"], r.get("variant", ""), r["setup"])
        quietest[kind] = min(quietest.get(kind, float("inf")), machine_seconds(r))
    return [(c, quietest.get((c.table, c.arch, c.variant, c.setup))) for c in planned]


def project_plan(
    planned: list[Cell], records: list[dict[str, Any]], cpu: str | None = None
) -> tuple[float, list[Cell]]:
    """The machine time of the whole plan, each cell at the quietest done cell of its kind.

    A cell's kind is its table, network, variant and setup (seeds cost the same). Load beside a cell only slows
    it, so the fastest done cell of a kind is the closest to its undisturbed time. Where cells of this machine
    (``cpu``, as records name it) are done, only they count: machines do not compare.

    Returns:
        ``(seconds, cells)``: the projected seconds of every planned cell whose kind has a done cell, and the
        planned cells with none (not in the seconds).
    """
    cells = project_cells(planned, records, cpu)
    return sum(s for _, s in cells if s is not None), [c for c, s in cells if s is None]
