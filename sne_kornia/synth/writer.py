"""Write synthetic frames in the KITTI road (``data_road``) layout that :class:`sne_kornia.data.kitti.KittiRoad`
reads, plus a ``meta.json`` recording the generator version, seed and settings."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections.abc import Iterator
from concurrent import futures
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from sne_kornia.io import (
    DEPTH_U16_MAX_M,
    write_array,
    write_depth_u16,
    write_image,
    write_kitti_calib,
    write_normals_u16,
    write_rgb,
)
from sne_kornia.kitti.ground_truth import encode_kitti_gt
from sne_kornia.synth.frame import generate_frame
from sne_kornia.synth.lighting import Conditions, condition_weights

SYNTH_VERSION = "2.0"
META_NAME = "meta.json"
CATEGORY = "um"


# Below this many pixels in all (about 16 KITTI-size frames) starting worker processes costs more than it saves.
PARALLEL_MIN_PIXELS = 16 * 375 * 1242


def usable_cpus() -> int:
    """The number of CPUs this process may run on (its affinity mask where the OS has one), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows: no affinity mask
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class SynthSettings:
    """Everything besides the seed that decides a data set's content (stored in ``meta.json``)."""

    size: tuple[int, int] = (375, 1242)
    condition: str | None = None
    conditions: dict[str, float] | None = None  # probabilities (condition_weights); None: the defaults
    lidar: bool = False
    densify: str = "box"
    max_range: float = 65.0
    extras: bool = False  # also write depth_gt (.npy) / normals_gt / semantic maps
    scan: bool = False  # also write the raw LiDAR scans (velodyne/*.bin)

    def frame_kwargs(self) -> dict[str, Any]:
        return {
            "size": tuple(self.size),
            "condition": self.condition,
            "conditions": self.conditions,
            "lidar": self.lidar,
            "densify": self.densify,
            "max_range": self.max_range,
            "scan": self.scan,
        }

    def record(self) -> dict[str, Any]:
        """The settings as ``meta.json`` stores them (``scan`` only when on, so older data sets read the same)."""
        out = {**asdict(self), "size": list(self.size)}
        if not self.scan:
            del out["scan"]
        return out


@dataclass
class _Job:
    out: str
    split: str
    index: int
    seed: tuple[int, ...]
    settings: SynthSettings = field(default_factory=SynthSettings)


def frame_name(index: int) -> str:
    return f"{CATEGORY}_{index:06d}"


def frame_files(split_dir: Path, name: str, labelled: bool, extras: bool, scan: bool = False) -> list[Path]:
    """The files :func:`write_frame` creates for frame ``name`` under ``split_dir``."""
    cat, idx = name.rsplit("_", 1)
    files = [
        split_dir / "image_2" / f"{name}.png",
        split_dir / "depth_u16" / f"{name}.png",
        split_dir / "calib" / f"{name}.txt",
    ]
    if labelled:
        files.append(split_dir / "gt_image_2" / f"{cat}_road_{idx}.png")
    if extras:
        files += [
            split_dir / "depth_gt" / f"{name}.npy",
            split_dir / "normals_gt" / f"{name}.png",
            split_dir / "semantic" / f"{name}.png",
        ]
    if scan:
        files.append(split_dir / "velodyne" / f"{name}.bin")
    return files


def _rgb_u8(rgb: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` float RGB in ``[0, 1]`` -> uint8, rounded to nearest: in float32 with OpenCV, about 30x
    cheaper than :func:`~sne_kornia.io.write_rgb`'s float64 path, which took a third of the writing time."""
    return cv2.convertScaleAbs(np.clip(np.asarray(rgb, dtype=np.float32), 0.0, 1.0), alpha=255.0)


def write_frame(split_dir: Path, name: str, frame: dict[str, Any], labelled: bool = True, extras: bool = False) -> None:
    """Write one :func:`generate_frame` result as ``name`` into ``split_dir`` (``<root>/training`` etc.); a frame
    with a ``scan`` also gets ``velodyne/<name>.bin`` (KITTI's road-benchmark layout)."""
    scan = "scan" in frame
    files = frame_files(split_dir, name, labelled, extras, scan)
    if scan:
        from sne_kornia.depth.kitti import write_velodyne_bin

        write_velodyne_bin(files.pop(), frame["scan"])
    write_rgb(files[0], _rgb_u8(frame["rgb"]))
    write_depth_u16(files[1], frame["depth"])
    write_kitti_calib(files[2], frame["calib"])
    if labelled:
        write_rgb(files[3], encode_kitti_gt(frame["label"]))
    if extras:
        write_array(files[-3], frame["depth_gt"], dtype="float32")  # exact and unclipped (u16 mm stops at 65 m)
        write_normals_u16(files[-2], frame["normals_gt"])
        write_image(files[-1], frame["semantic"])


def _run_job(job: _Job) -> dict[str, Any]:
    frame = generate_frame(job.seed, **job.settings.frame_kwargs())
    name = frame_name(job.index)
    write_frame(Path(job.out) / job.split, name, frame, labelled=job.split == "training", extras=job.settings.extras)
    scene = frame["scene"]
    road = scene.road
    return {
        "name": name,
        "split": job.split,
        "seed": list(job.seed),
        "condition": frame["condition"],
        "road_fraction": round(float(frame["label"].mean()), 4),
        "curbs": [bool(road.left.sidewalk), bool(road.right.sidewalk)],
        "sidewalk_like_road": bool(scene.materials.sidewalk_like_road),
    }


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not any(path.iterdir())


def _remove_previous(out: Path) -> None:
    """With ``overwrite``: delete the frame files a previous run recorded in its ``meta.json`` (and only
    those), so a smaller new data set does not leave stale frames behind."""
    meta_path = out / META_NAME
    if not meta_path.is_file():
        return
    try:
        meta = json.loads(meta_path.read_text())
        if meta.get("generator") != "sne_kornia.synth":
            return  # someone else's meta.json
        frames = meta["frames"]
        extras = bool(meta["settings"].get("extras", False))
        scan = bool(meta["settings"].get("scan", False))
    except (ValueError, KeyError, TypeError):
        return  # not ours to interpret: leave it alone
    for f in frames:
        split_dir = out / str(f.get("split", "training"))
        for p in frame_files(split_dir, str(f["name"]), f.get("split", "training") == "training", extras, scan):
            if p.is_file():
                p.unlink()


def generate_dataset(
    out: str | Path,
    n: int,
    size: tuple[int, int] = (375, 1242),
    seed: int = 0,
    *,
    n_test: int = 0,
    condition: str | None = None,
    conditions: Conditions | None = None,
    lidar: bool = False,
    densify: str = "box",
    max_range: float = 65.0,
    extras: bool = False,
    scan: bool = False,
    workers: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Generate ``n`` training (and ``n_test`` testing) frames in the KITTI road layout under ``out``.

    Frame ``i`` of split ``training`` uses the seed ``(seed, i)`` and of ``testing`` ``(seed, 1_000_000 + i)``,
    so files are identical for identical arguments (whatever ``workers``), and data sets of different seeds
    do not share frames.

    Args:
        out: output folder; must be absent or empty unless ``overwrite``.
        n: number of labelled training frames (``>= 1``).
        size: image ``(H, W)``.
        seed: data set seed (``>= 0``).
        n_test: number of unlabelled ``testing/`` frames.
        condition: force one lighting condition (``None``: drawn per frame from ``conditions``).
        conditions: the lighting conditions frames are drawn from, per frame from its seed: ``None`` (all of
            :data:`~sne_kornia.synth.scene.CONDITIONS`, day most often), a sequence of names (their default
            weights renormalised, e.g. ``("day", "sunset")``) or ``{name: weight}`` (e.g. uniform); see
            :func:`~sne_kornia.synth.lighting.condition_weights`. Each frame's condition is recorded in
            ``meta.json``. Not together with ``condition``.
        lidar: sparse LiDAR-like depth, densified with ``densify``.
        densify: see :func:`sne_kornia.synth.sensor.densify`.
        max_range: sensor range in metres, at most 65.534 (the 16-bit millimetre format's limit).
        extras: also write ``depth_gt/*.npy`` (exact float32 metres, 0 = sky), ``normals_gt/`` (16-bit PNG,
            see :func:`sne_kornia.io.write_normals_u16`) and ``semantic/`` (uint8 PNG of
            :class:`~sne_kornia.synth.scene.SemanticClass` ids) next to the KITTI folders.
        scan: also write each frame's raw LiDAR scan as ``velodyne/<name>.bin`` (KITTI float32 x, y, z,
            reflectance; HDL-64E-like, see :func:`sne_kornia.synth.sensor.lidar_scan`); the frame's
            ``calib/<name>.txt`` projects it (``P2 R0_rect Tr_velo_to_cam``), e.g. with ``sne-kornia depth lidar``.
            Off by default; the other files are the same either way.
        workers: processes generating and writing frames in parallel; ``None``: every CPU this process may
            use (:func:`usable_cpus`), or 1 when the whole data set is smaller than about
            :data:`PARALLEL_MIN_PIXELS` pixels (the workers' start costs about a second; see
            :func:`start_method`). The files do not depend on it. Every worker imports the calling script again,
            so a script calling this at its top level must do so under ``if __name__ == "__main__":`` (where it
            does not, the call raises a ``RuntimeError`` that says so).
        overwrite: allow a non-empty ``out``; files of a previous synthetic data set listed in its
            ``meta.json`` are removed first, nothing else is deleted.
        progress: show a tqdm progress bar.

    Returns:
        ``out`` as a :class:`~pathlib.Path`.

    Example:
        >>> generate_dataset("/tmp/synth_kitti", n=4, size=(188, 621), seed=0)  # doctest: +SKIP
    """
    out = Path(out)
    if int(n) != n or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if int(n_test) != n_test or n_test < 0:
        raise ValueError(f"n_test must be an integer >= 0, got {n_test!r}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"workers must be None (all usable CPUs) or an integer >= 1, got {workers!r}")
    if not 0 < max_range <= DEPTH_U16_MAX_M:
        raise ValueError(
            f"max_range must be in (0, {DEPTH_U16_MAX_M}] m: depth_u16 stores millimetres in 16 bits; got {max_range}"
        )
    if out.exists() and not out.is_dir():
        raise ValueError(f"out must be a folder, but {out} is a file")
    if out.is_dir() and not _is_empty_dir(out):
        if not overwrite:
            raise ValueError(f"output folder {out} is not empty; choose another or pass overwrite (--overwrite)")
        _remove_previous(out)
    if condition is not None and conditions is not None:
        raise ValueError(f"give condition ({condition!r}) or conditions ({conditions!r}), not both")
    weights = None if conditions is None else condition_weights(conditions)
    settings = SynthSettings(
        tuple(int(s) for s in size),
        condition,
        weights,
        bool(lidar),
        densify,
        float(max_range),
        bool(extras),
        bool(scan),
    )
    # Validate all settings on a tiny frame before spending minutes (raises the clear ValueError early).
    generate_frame((int(seed), 0), **{**settings.frame_kwargs(), "size": (16, 48)})
    out.mkdir(parents=True, exist_ok=True)
    jobs = [_Job(str(out), "training", i, (int(seed), i), settings) for i in range(int(n))]
    jobs += [_Job(str(out), "testing", i, (int(seed), 1_000_000 + i), settings) for i in range(int(n_test))]
    if workers is None:
        pixels = len(jobs) * settings.size[0] * settings.size[1]
        workers = usable_cpus() if pixels >= PARALLEL_MIN_PIXELS else 1
    records = list(tqdm(_map(jobs, int(workers)), total=len(jobs), desc="synth", unit="frame", disable=not progress))
    meta = {
        "generator": "sne_kornia.synth",
        "version": SYNTH_VERSION,
        "seed": int(seed),
        "n": int(n),
        "n_test": int(n_test),
        "settings": settings.record(),
        "seeding": "frame i of training uses numpy.random.default_rng((seed, i)); testing (seed, 1000000 + i)",
        "label": "gt_image_2: magenta (255,0,255) = drivable road, red (255,0,0) = not road",
        "frames": records,
    }
    (out / META_NAME).write_text(json.dumps(meta, indent=1) + "\n")
    return out


def start_method() -> mp.context.BaseContext:
    """How worker processes start: ``forkserver`` where the OS has it, else ``spawn``.

    Never a plain ``fork``: the caller may hold torch / OpenMP threads, which fork does not copy safely. A fork
    server is a fresh process that imports the generator (NumPy and OpenCV, no torch) and loads its compiled
    kernels once (:mod:`sne_kornia.synth._worker`), then forks every worker from itself. Measured on the 2-core
    machine: the first pool of 2 workers starts in 1.0-1.3 s (the server's start), every later one of the same
    process in 0.1 s; before the generator shed torch the first took 2.3 s, and 8.0 s with spawn.
    """
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["sne_kornia.synth._worker"])  # this module, and the compiled kernels loaded
        return ctx
    return mp.get_context("spawn")


def _one_thread() -> None:
    """Worker set-up: one OpenCV thread per process, as there is a process per CPU (no oversubscription)."""
    cv2.setNumThreads(1)


def _map(jobs: list[_Job], workers: int) -> Iterator[dict[str, Any]]:
    """The jobs' records in order, from ``workers`` processes.

    A process pool, not a ``multiprocessing.Pool``: where a worker dies while it starts, a ``Pool`` starts another
    in its place for ever and the caller hangs; the executor fails, and the error says the likely reason.
    """
    if workers == 1 or len(jobs) == 1:
        yield from map(_run_job, jobs)
        return
    pool = futures.ProcessPoolExecutor(min(workers, len(jobs)), mp_context=start_method(), initializer=_one_thread)
    try:
        yield from pool.map(_run_job, jobs)
    except BrokenProcessPool as err:
        raise RuntimeError(
            f"a worker process of generate_dataset ended abruptly ({err}). Each worker imports the calling script "
            'again: a script that generates data at its top level must do so under `if __name__ == "__main__":` '
            "(see the multiprocessing guide, 'safe importing of the main module'); otherwise the worker was killed, "
            "perhaps for lack of memory. workers=1 generates in this process."
        ) from err
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # a caller that stops early does not wait for the rest
