"""Run a study: every planned cell, one after another or in parallel processes, resumable after a kill."""

from __future__ import annotations

import concurrent.futures as futures
import multiprocessing
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from .budget import cell_seconds, project_plan
from .cells import Cell, collect, machine_name, plan_cells, prepare_data, run_cell
from .profiles import Profile, get_profile

__all__ = ["cell_line", "plan_line", "run_study", "select_cells"]


def select_cells(
    profile: Profile,
    tables: Sequence[str] = ("main", "ablation"),
    archs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[Cell]:
    """The profile's cells of ``tables``, optionally only some networks or seeds (for a partial sitting)."""
    unknown = set(tables) - {"main", "ablation"}
    if unknown:
        raise ValueError(f"tables must be 'main' and/or 'ablation', got {sorted(unknown)}")
    cells = plan_cells(profile, tuple(tables))
    if archs:
        known = set(profile.networks)
        bad = [a for a in archs if a not in known]
        if bad:
            raise ValueError(f"profile {profile.name!r} has no network {bad}; it has {', '.join(profile.networks)}")
        cells = [c for c in cells if c.arch in archs]
    if seeds is not None:
        cells = [c for c in cells if c.seed in set(seeds)]
    return cells


def plan_line(profile: Profile, out: Path, cells: list[Cell]) -> tuple[str, list[Cell]]:
    """What a sitting will do, said before it trains: how many of ``cells`` are done, how many to train, and
    about how long those take at the pace of the study's done cells on this machine; and the cells to train."""
    # every done cell of the study paces the projection, not only this sitting's selection (a part of the plan)
    everything, missing = collect(profile, out, plan_cells(profile))
    not_done = set(missing)
    todo = [c for c in cells if c in not_done]
    text = f"compare --profile {profile.name}: {len(cells)} cells, {len(cells) - len(todo)} done, {len(todo)} to train"
    if todo:
        seconds, unknown = project_plan(todo, everything, machine_name())
        if len(unknown) < len(todo):
            text += (
                f"; about {_duration(seconds)} of this machine's cores for "
                f"{len(todo) - len(unknown)} of them (the wall time with --jobs keeping every core busy), at the "
                "pace of the study's quietest done cell of each kind"
            )
        if unknown:
            text += f"; {len(unknown)} with no done cell of {'its' if len(unknown) == 1 else 'their'} kind yet"
    return text + ".", todo


def _duration(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.1f} min"


def cell_line(record: dict[str, Any], done: int, total: int) -> str:
    """One line for a cell trained in this sitting: its scores and time, as it finishes."""
    variant = f" ({record['variant']})" if record.get("variant") else ""
    return (
        f"cell {done}/{total} trained: {record['arch']}/{record['setup']}{variant} seed {record['seed']}: test F "
        f"{100 * record['test']['fscore']:.1f} %, shift F {100 * record['shift']['fscore']:.1f} %, best epoch "
        f"{record['best_epoch']}, {_duration(cell_seconds(record))}"
    )


def _exit_with_parent(parent: int) -> None:
    import time

    while os.getppid() == parent:
        time.sleep(2.0)
    os._exit(1)  # the study was killed: a cell left running would race the next sitting's


def _worker_init(threads: int) -> None:
    import threading

    import torch

    torch.set_num_threads(threads)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _run_one(profile: Profile, cell: Cell, out: str, manifest: dict[str, Any]) -> dict[str, Any]:
    return run_cell(profile, cell, Path(out), manifest)


def run_study(
    profile: Profile | str,
    out: str | os.PathLike,
    *,
    tables: Sequence[str] = ("main", "ablation"),
    archs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    jobs: int = 1,
    progress: bool = True,
    accept_regenerated_data: bool = False,
) -> list[dict[str, Any]]:
    """Train every selected cell that is not done yet; returns the records of the cells that are done.

    Args:
        profile: a :class:`Profile` or its name.
        out: the study folder (``data/``, ``cells/``); reuse it to continue a study.
        jobs: cells trained at once, each in its own process with ``cpu_count // jobs`` threads (small networks
            use two cores better as two one-thread runs than as one two-thread run). ``jobs=1`` runs in this
            process. A failing cell stops the study with its error; finished cells stay cached.
        accept_regenerated_data: continue where data generated again differ from the recorded ones (see
            :func:`~sne_kornia.engine.comparison.cells.prepare_data`).
    """
    profile = get_profile(profile) if isinstance(profile, str) else profile
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    manifest = prepare_data(profile, out, progress=progress, accept_regenerated=accept_regenerated_data)
    cells = select_cells(profile, tables, archs, seeds)
    text, todo = plan_line(profile, out, cells)
    tqdm.write(text, file=sys.stderr)
    records: list[dict[str, Any]] = []
    trained = 0

    def finished(cell: Cell, record: dict[str, Any]) -> None:
        nonlocal trained
        records.append(record)
        if cell in todo:  # a cached cell returns at once and says nothing
            trained += 1
            tqdm.write(cell_line(record, trained, len(todo)), file=sys.stderr)

    # a bar on a terminal only: a log file gets no escape codes (the cells print a plain line per epoch)
    bar = tqdm(
        total=len(cells),
        desc=f"compare --profile {profile.name}",
        unit="cell",
        disable=not (progress and sys.stderr.isatty()),
    )
    if jobs == 1:
        for cell in cells:
            bar.set_postfix_str(f"{cell.arch}/{cell.setup}/s{cell.seed}")
            finished(cell, run_cell(profile, cell, out, manifest, progress=progress))
            bar.update(1)
    else:
        threads = max(1, (os.cpu_count() or 1) // jobs)
        ctx = multiprocessing.get_context("spawn")
        with futures.ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_init, initargs=(threads,)) as pool:
            pending = {pool.submit(_run_one, profile, c, str(out), manifest): c for c in cells}
            for done in futures.as_completed(pending):
                cell = pending[done]
                finished(cell, done.result())
                bar.set_postfix_str(f"{cell.arch}/{cell.setup}/s{cell.seed}")
                bar.update(1)
    bar.close()
    order = {_key(c.to_dict()): i for i, c in enumerate(cells)}  # the plan's order, not the finishing order
    return sorted(records, key=lambda r: order[_key(r)])


def _key(d: dict[str, Any]) -> tuple:
    return d["table"], d["arch"], d["setup"], d["seed"], d["backbone"], d.get("variant", "")
