"""The cells of a with/without-SNE study: its data, the configuration of each cell, its cache key, one run.

A cell is one network x setup x seed (x ablation variant). Its folder ``OUT/cells/<arch>-<setup>-s<seed>-<key>``
is named by :func:`cell_key`, a digest of everything that changes its result: the resolved training
configuration (network, backbone, options, SNE settings, optimiser, budget, seed) and the digest of the data it
trains and is tested on. A cell whose ``cell.json`` exists is done; one with a ``last.pt`` resumes; so a study can
be killed and continued, and a changed profile retrains only what it changed.

What a finished cell needs to be reported is small and kept beside it: ``cell.json`` (its scores), its training
log ``metrics.jsonl`` and ``predictions/`` (its road masks on the frames the report pictures). A study folder
that holds only these (its checkpoints and generated data deleted, as in a repository) still reports, and
continues: the data are generated anew and must reproduce the digest its cells were keyed by.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from ..host import cpu_name, machine_name
from .profiles import COUNTERPART, Profile

__all__ = [
    "Cell",
    "cell_config",
    "cell_key",
    "cell_predictions",
    "collect",
    "machine_name",
    "picture_frames",
    "plan_cells",
    "prepare_data",
    "run_cell",
    "study_datasets",
]

#: Frames of each test condition whose predictions every cell keeps (the report's sheets).
PICTURED_FRAMES = 2


@dataclass(frozen=True)
class Cell:
    """One run of a study: ``table`` is ``"main"`` or ``"ablation"``; ``variant`` names an ablation option."""

    table: str
    arch: str
    setup: str
    seed: int
    backbone: str | None = None
    model_kwargs: tuple[tuple[str, Any], ...] = ()
    variant: str = ""

    @property
    def label(self) -> str:
        return f"{self.arch} {self.variant}".strip()

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["model_kwargs"] = dict(self.model_kwargs)
        return d


def plan_cells(profile: Profile, tables: tuple[str, ...] = ("main", "ablation")) -> list[Cell]:
    """The study's cells in run order: seed by seed (early results cover every network), partners adjacent."""
    cells: list[Cell] = []
    if "main" in tables:
        for seed in profile.seeds:
            for arch, (spec, setups) in profile.networks.items():
                kw = tuple(sorted(spec.model_kwargs.items()))
                cells += [Cell("main", arch, s, seed, spec.backbone, kw) for s in setups]
    if "ablation" in tables:
        for seed in profile.ablation_seeds:
            for entry in profile.ablation:
                variant = f"{entry['backbone']} {entry['decoder']}"
                kw = (("decoder", entry["decoder"]),)
                cells.append(Cell("ablation", "roadseg", entry["setup"], seed, entry["backbone"], kw, variant))
    return cells


def cell_config(profile: Profile, cell: Cell):
    """The resolved :class:`~sne_kornia.engine.TrainConfig` of a cell (``run_dir`` unset)."""
    from sne_kornia.engine.config import TrainConfig

    cfg = TrainConfig(
        recipe=None,
        arch=cell.arch,
        setup=cell.setup,
        backbone=cell.backbone,
        model_kwargs=dict(cell.model_kwargs),
        size=profile.data.size,
        seed=cell.seed,
        init_shared_from=COUNTERPART.get(cell.setup),
        **{**profile.train, **_table_train(profile, cell)},
    )
    return cfg.resolve()


def _table_train(profile: Profile, cell: Cell) -> dict[str, Any]:
    """The training fields of a cell that differ from the profile's: the ablation's, or its network's own."""
    if cell.table == "ablation":
        return profile.ablation_train
    spec = profile.networks.get(cell.arch)
    return spec[0].train if spec else {}


def cell_key(cfg, data_digest: str) -> str:
    """10 hex digits naming everything that changes a cell's result: its configuration and its data."""
    from sne_kornia.engine.config import RESULT_NEUTRAL_FIELDS

    d = {k: v for k, v in cfg.to_dict().items() if k not in RESULT_NEUTRAL_FIELDS}
    text = json.dumps({"config": d, "data": data_digest}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def _digest_folder(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(root)).encode())
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()[:16]


def prepare_data(
    profile: Profile, out: Path, progress: bool = True, accept_regenerated: bool = False
) -> dict[str, Any]:
    """Generate the study's data under ``out/data`` unless it is there; returns its folders and digest.

    The digest covers every file, so data made by another version of the generator gives other cell keys (its
    cells are not mixed with these). A set is generated into a hidden folder and renamed when complete. Where
    ``manifest.json`` survives without the data (a study folder kept without its bulk), the data are generated
    again and must give the recorded digest.

    Args:
        accept_regenerated: continue on data generated again that differ from the recorded ones (NumPy and
            OpenCV take other floating-point paths on CPUs of other instruction sets, so the last bits, and a few
            quantised pixels, may differ): the cells keep their keys, each new cell records the digest of its
            data (``data_digest``), ``manifest.json`` lists the regenerations, and the report says which cells
            saw which data.

    Raises:
        ValueError: ``out/data`` holds data of another specification or generator version, or data generated
            again differ from those the study's cells were trained on (unless ``accept_regenerated``).
    """
    from sne_kornia.synth import SYNTH_VERSION

    spec = profile.data
    root = out / "data"
    manifest_path = root / "manifest.json"
    recorded = None
    if manifest_path.is_file():
        recorded = json.loads(manifest_path.read_text())
        if recorded.get("spec") != spec.to_dict():
            raise ValueError(
                f"{root} holds data of another specification ({recorded.get('spec')}); this profile needs "
                f"{spec.to_dict()}: use another output folder, or delete {root} to generate it anew"
            )
        if recorded.get("generator") != SYNTH_VERSION:
            raise ValueError(
                f"{root} was generated by version {recorded.get('generator')!r} of the scene generator, this is "
                f"{SYNTH_VERSION!r} (other scenes): use another output folder, or delete {root} to generate it anew"
            )
        if all((root / name).is_dir() for name in _SETS):
            return _manifest(root, recorded)
    _generate_sets(spec, root, progress)
    digest = _digest_folder(root / "indist") + _digest_folder(root / "shift")
    if recorded is not None and recorded["digest"] != digest:
        if not accept_regenerated:
            for name in _SETS:  # not left where the next call would take them for verified data
                shutil.rmtree(root / name, ignore_errors=True)
            raise ValueError(
                f"the data generated again in {root} have digest {digest}, but the study's cells were trained on "
                f"data with digest {recorded['digest']} (manifest.json): this machine's NumPy / OpenCV compute "
                "the scenes with other floating-point paths (another CPU instruction set or build), so new cells "
                "would train and be scored on slightly other frames. Pass --accept-regenerated-data "
                "(accept_regenerated=True) to continue anyway (the report then says which cells saw which data), "
                "or study in another output folder"
            )
        regenerated = [*recorded.get("regenerated", []), {"digest": digest, "cpu": cpu_name()}]
        manifest = {**recorded, "regenerated": regenerated}
        manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
        return _manifest(root, manifest)
    manifest = {"spec": spec.to_dict(), "generator": SYNTH_VERSION, "digest": digest}
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    return _manifest(root, manifest)


_SETS = ("indist", "shift")


def _manifest(root: Path, recorded: dict[str, Any]) -> dict[str, Any]:
    # The folders are where the data are now, not where they were made (a study folder may move); the data in
    # them are the last generated (``data_digest``), the cells' keys keep the recorded ``digest``.
    now = recorded["regenerated"][-1]["digest"] if recorded.get("regenerated") else recorded["digest"]
    return {**recorded, "data_digest": now, **{name: str(root / name) for name in _SETS}}


def _generate_sets(spec, root: Path, progress: bool) -> None:
    from sne_kornia.synth import generate_dataset

    sets = {
        "indist": (spec.frames, spec.seed, spec.train_conditions),
        "shift": (spec.shift_frames, spec.seed + 1, spec.shift_conditions),
    }
    root.mkdir(parents=True, exist_ok=True)
    for name, (n, seed, conditions) in sets.items():
        final = root / name
        if final.exists():
            continue
        tmp = root / f".{name}.generating-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            generate_dataset(tmp, n, size=spec.size, seed=seed, conditions=conditions, progress=progress)
            os.replace(tmp, final)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


def study_datasets(profile: Profile, manifest: dict[str, Any]) -> dict[str, Any]:
    """``{"train", "val", "test", "shift"}``: the in-distribution pool split by the profile, and the shift set."""
    from sne_kornia.data import KittiRoad
    from sne_kornia.data.splits import split_names

    spec = profile.data
    pool = KittiRoad(manifest["indist"], split="training")
    parts = split_names(pool.names, spec.val_fraction, spec.test_fraction, seed=spec.split_seed)
    sets: dict[str, Any] = {k: pool.subset(v) for k, v in parts.items()}
    sets["shift"] = KittiRoad(manifest["shift"], split="training")
    return sets


def picture_frames(sets: dict[str, Any]) -> dict[str, list[tuple[str, dict[str, Any]]]]:
    """``{"test": [(tag, sample), ...], "shift": [...]}``: the first frames of each test set, as pictured."""
    return {
        cond: [(f"{cond}-{sets[cond].names[i]}", sets[cond][i]) for i in range(min(PICTURED_FRAMES, len(sets[cond])))]
        for cond in ("test", "shift")
    }


def _predict(model, sample: dict[str, Any]):
    import torch

    batch = {k: v.unsqueeze(0) for k, v in sample.items() if k in ("rgb", "depth", "camera_matrix")}
    with torch.inference_mode():
        logits = model(batch)
    return (logits.argmax(1)[0] == 1).numpy()


def cell_predictions(run_dir: Path, samples: dict[str, dict[str, Any]], model=None) -> dict[str, Any]:
    """The cell's road masks ``{tag: (H, W) bool}`` on ``samples`` (tag -> sample), kept in ``predictions/``.

    A mask not kept yet is predicted by ``model``, else by the cell's ``best.pt`` if it is there, and kept; a tag
    that has neither is left out of the result (a study folder without checkpoints pictures what it kept).
    """
    import cv2

    folder = run_dir / "predictions"
    masks: dict[str, Any] = {}
    for tag, sample in samples.items():
        path = folder / f"{tag}.png"
        if path.is_file():
            mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if mask is None:
                raise ValueError(f"{path} is not a readable PNG; delete it to predict it again")
            masks[tag] = mask > 127
            continue
        if model is None and (run_dir / "best.pt").is_file():
            from sne_kornia.engine.build import model_from_checkpoint

            model, _, _ = model_from_checkpoint(run_dir / "best.pt")
        if model is None:
            continue
        masks[tag] = _predict(model, sample)
        folder.mkdir(exist_ok=True)
        tmp = folder / f".{tag}.png"
        cv2.imwrite(str(tmp), masks[tag].astype("uint8") * 255, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        os.replace(tmp, path)
    return masks


def cell_dir(out: Path, cell: Cell, key: str) -> Path:
    return out / "cells" / f"{cell.arch}-{cell.setup}-s{cell.seed}-{key}"


def collect(profile: Profile, out: Path, cells: list[Cell]) -> tuple[list[dict[str, Any]], list[Cell]]:
    """The records of the planned cells that are done, and the cells that are not."""
    manifest = json.loads((out / "data" / "manifest.json").read_text())
    done, missing = [], []
    for cell in cells:
        path = cell_dir(out, cell, cell_key(cell_config(profile, cell), manifest["digest"])) / "cell.json"
        if path.is_file():
            # where the cell is now (a study folder may have moved since it was trained)
            done.append({**json.loads(path.read_text()), "run_dir": str(path.parent)})
        else:
            missing.append(cell)
    return done, missing


def run_cell(profile: Profile, cell: Cell, out: Path, manifest: dict[str, Any], progress: bool = False) -> dict:
    """Train (or resume, or read) one cell; score its best checkpoint on the in-distribution and shift tests.

    Returns the cell's record (also written to ``cell.json`` in its folder).
    """
    cfg = cell_config(profile, cell)
    key = cell_key(cfg, manifest["digest"])
    run_dir = cell_dir(out, cell, key)
    record_path = run_dir / "cell.json"
    if record_path.is_file():
        return json.loads(record_path.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(run_dir / ".cell.lock"))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise RuntimeError(
            f"cell {run_dir.name} is being trained by another process (lock {run_dir / '.cell.lock'}); "
            "wait for it, or stop that study first"
        ) from None
    try:
        return _train_and_score(profile, cell, cfg, key, run_dir, manifest, progress)
    finally:
        lock.release()


def _train_and_score(profile, cell, cfg, key, run_dir, manifest, progress) -> dict:
    import torch

    from sne_kornia.engine.build import model_from_checkpoint
    from sne_kornia.engine.distributed import init_distributed
    from sne_kornia.engine.evaluate import evaluate_model
    from sne_kornia.engine.loaders import ResizeSample, TransformedDataset, make_eval_loader
    from sne_kornia.engine.trainer import resume_config, train

    record_path = run_dir / "cell.json"
    sets = study_datasets(profile, manifest)
    train_sets = {k: sets[k] for k in ("train", "val", "test")}
    start = time.perf_counter()
    if (run_dir / "last.pt").is_file() and not (run_dir / "result.json").is_file():
        train(resume_config(run_dir, progress=progress), resume=run_dir, datasets=train_sets)
    elif not (run_dir / "result.json").is_file():
        train(dataclasses.replace(cfg, run_dir=str(run_dir), overwrite=True, progress=progress), datasets=train_sets)
    wall = time.perf_counter() - start
    result = json.loads((run_dir / "result.json").read_text())
    model, _, ckpt = model_from_checkpoint(run_dir / "best.pt")
    info = init_distributed("cpu")
    shift = TransformedDataset(sets["shift"], ResizeSample(tuple(cfg.size)))
    loader = make_eval_loader(shift, cfg.eval_batch_size, info, 0)
    with torch.inference_mode():
        shift_metrics = evaluate_model(model, loader, "cpu", source=str(run_dir / "best.pt"))
    log = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    record = {
        **cell.to_dict(),
        "key": key,
        "run_dir": str(run_dir),
        "profile": profile.name,
        "params": sum(p.numel() for p in model.parameters()),
        "best_epoch": result["best_epoch"],
        "val": result["val_metrics"],
        "test": result["test_metrics"],
        "shift": shift_metrics,
        "train_time_s": sum(r.get("epoch_time_s", 0.0) for r in log),
        "images_per_s": (sum(r["images_per_s"] for r in log) / len(log)) if log else None,
        "wall_s": wall,
        "steps": int(ckpt.get("step", 0)),
        "threads": torch.get_num_threads(),
        # a study may span sittings on different machines: each cell says which one trained it
        "cpu": machine_name(),
        "cores": os.cpu_count(),
        "data_digest": manifest.get("data_digest", manifest["digest"]),
    }
    frames = picture_frames(sets)
    cell_predictions(run_dir, {tag: sample for cond in frames.values() for tag, sample in cond}, model)
    record_path.write_text(json.dumps(record, indent=2) + "\n")
    # A finished cell is never resumed: its last.pt (weights and optimiser state, 3x best.pt with AdamW) goes,
    # best.pt stays (the report's pictures and anyone's evaluation rebuild the model from it).
    (run_dir / "last.pt").unlink(missing_ok=True)
    return record
