"""Benchmark of the procedural scene generator at KITTI size (375x1242) and half size (188x621): frames per
second of generation alone (single process, per stage, and with one process per CPU), the cost and size of PNG
encoding per compression level (measured side by side in one run), and the end-to-end rate of writing the KITTI
layout (``generate_dataset`` and the ``sne-kornia synth`` command, its start-up included) against the target of
issue 13 (10 frames/s on this 2-core machine).

On a machine shared with other jobs, wall-clock rates move from run to run; the CPU-time figures and the ratios
measured in the same run (levels against the default, workers against one process) are the steadier ones.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sne_kornia.kitti.ground_truth import encode_kitti_gt
from sne_kornia.synth import generate_dataset, generate_frame
from sne_kornia.synth.appearance import shade
from sne_kornia.synth.geometry import raycast
from sne_kornia.synth.scene import sample_scene
from sne_kornia.synth.sensor import simulate_depth
from sne_kornia.synth.writer import _rgb_u8, start_method, usable_cpus

KITTI = (375, 1242)
TARGET_FPS = 10.0


def frames_per_second(size: tuple[int, int], n: int, lidar: bool = False) -> tuple[float, float]:
    """Frames per wall-clock second and per CPU second of this process."""
    generate_frame(10_000, size, lidar=lidar)  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        generate_frame(i, size, lidar=lidar)
    return n / (time.perf_counter() - t0), n / (time.process_time() - c0)


def _generate_only(i: int) -> int:
    generate_frame(i, KITTI)
    return i


def _one_thread() -> None:
    cv2.setNumThreads(1)


def parallel_fps(n: int, workers: int) -> float:
    """Generation-only throughput at 375x1242 with ``workers`` processes (pool started before timing)."""
    with start_method().Pool(workers, initializer=_one_thread) as pool:
        list(pool.map(_generate_only, range(10_000, 10_000 + workers)))  # start-up and warm-up
        t0 = time.perf_counter()
        list(pool.imap(_generate_only, range(n)))
        return n / (time.perf_counter() - t0)


def stage_ms(size: tuple[int, int], n: int) -> dict[str, float]:
    """CPU milliseconds per frame of each stage (single process)."""
    acc = {"scene + rays": 0.0, "ray casting": 0.0, "shading (incl. shadows)": 0.0, "depth sensor": 0.0}
    for i in range(n):
        rng = np.random.default_rng(i)
        t0 = time.process_time()
        scene = sample_scene(rng, size)
        rays = scene.camera.rays(np.float32)
        t1 = time.process_time()
        hits = raycast(scene, rays)
        t2 = time.process_time()
        shade(scene, hits, rng, rays)
        t3 = time.process_time()
        simulate_depth(hits.depth, rng)
        t4 = time.process_time()
        for key, dt in zip(acc, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            acc[key] += dt
    return {k: 1000.0 * v / n for k, v in acc.items()}


def png_levels(n: int, repeats: int = 3) -> list[tuple[str, float, float]]:
    """``(setting, CPU ms, KiB)`` to encode one frame's three PNGs (image_2, depth_u16, gt_image_2), per setting."""
    frames = [generate_frame(i, KITTI) for i in range(n)]
    images = []
    for f in frames:
        mm = np.clip(np.rint(f["depth"] * 1000.0), 0, 65534).astype(np.uint16)
        images.append((cv2.cvtColor(_rgb_u8(f["rgb"]), cv2.COLOR_RGB2BGR), mm, encode_kitti_gt(f["label"])))
    settings: list[tuple[str, list[int]]] = [("OpenCV default (used)", [])]
    settings += [(f"level {lv}", [cv2.IMWRITE_PNG_COMPRESSION, lv]) for lv in (0, 1, 3, 6, 9)]
    settings += [("level 6, RLE strategy", [cv2.IMWRITE_PNG_COMPRESSION, 6, cv2.IMWRITE_PNG_STRATEGY, 3])]
    rows = []
    for name, params in settings:
        c0, size = time.process_time(), 0
        for _ in range(repeats):
            for triple in images:
                for img in triple:
                    ok, buf = cv2.imencode(".png", img, params)
                    size += len(buf)
        count = repeats * len(images)
        rows.append((name, 1000.0 * (time.process_time() - c0) / count, size / count / 1024))
    return rows


def writing_rate(n: int, workers: int | None) -> tuple[float, float]:
    """``generate_dataset`` at 375x1242 (``workers=None``: one process per CPU), worker start included: frames per
    wall-clock second, and per CPU-second of this process (meaningful with ``workers=1``, where it does it all)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        generate_dataset(f"{tmp}/ds", n=n, size=KITTI, seed=0, workers=workers, progress=False)
        return n / (time.perf_counter() - t0), n / (time.process_time() - c0)


def cli_rate(n: int) -> tuple[float, float]:
    """``sne-kornia synth --n n`` at its defaults (KITTI size, every CPU): frames/s end to end and its wall time."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "sne_kornia.cli", "synth", "--out", f"{tmp}/ds", "--n", str(n), "--no-progress"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        wall = time.perf_counter() - t0
    return n / wall, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=40, help="frames per measurement")
    parser.add_argument("--no-write", action="store_true", help="do not write docs/benchmarks.md")
    args = parser.parse_args()
    cpus = usable_cpus()
    load_before = os.getloadavg()[0]
    rows = []
    for size in (KITTI, (188, 621)):
        fps, fps_cpu = frames_per_second(size, args.n)
        fps_lidar, fps_lidar_cpu = frames_per_second(size, max(args.n // 2, 1), lidar=True)
        rows.append(f"| {size[0]}x{size[1]} | {fps:.1f} | {fps_cpu:.1f} | {fps_lidar:.1f} | {fps_lidar_cpu:.1f} |")
        print(f"{size}: {fps:.2f} frames/s ({fps_cpu:.2f} per CPU-s); LiDAR + box densify {fps_lidar:.2f}")
    par = parallel_fps(args.n, cpus)
    print(f"375x1242, {cpus} worker processes: {par:.2f} frames/s (generation only)")
    stages = stage_ms(KITTI, max(args.n // 2, 1))
    for k, v in stages.items():
        print(f"  {k}: {v:.1f} CPU ms")
    png = png_levels(4)
    for name, ms, kib in png:
        print(f"  PNG {name}: {ms:.1f} CPU ms, {kib:.0f} KiB per frame")
    one, one_cpu = writing_rate(max(args.n // 2, 2), 1)
    auto, _ = writing_rate(args.n, None)
    cli, cli_wall = cli_rate(args.n)
    print(f"generate_dataset 375x1242: {one:.2f} frames/s (1 worker; {one_cpu:.2f} per CPU-s), {auto:.2f} ({cpus})")
    print(f"sne-kornia synth --n {args.n}: {cli:.2f} frames/s end to end ({cli_wall:.1f} s)")
    load_after = os.getloadavg()[0]
    default_ms = png[0][1]
    body = "\n".join(
        [
            f"{cpus} usable CPUs; {args.n} frames per measurement (seeds 0..{args.n - 1}, conditions drawn per frame, "
            f"generator version 2). 1-minute load average of the machine when the run started / ended: "
            f"{load_before:.1f} / {load_after:.1f}: other jobs share it, so wall-clock rates move from run to run; "
            "frames per CPU-second and the ratios within this run are the steadier figures.",
            "",
            "| size (HxW) | frames/s | frames / CPU-s | frames/s, LiDAR + densify | frames / CPU-s, LiDAR |",
            "|---|---|---|---|---|",
            *rows,
            "",
            f"Generation only, 375x1242, {cpus} worker processes (fork server, one OpenCV thread each): "
            f"**{par:.1f} frames/s**.",
            "",
            "CPU time per stage at 375x1242 (single process):",
            "",
            "| stage | CPU ms / frame |",
            "|---|---|",
            *[f"| {k} | {v:.1f} |" for k, v in stages.items()],
            "",
            "PNG encoding of one frame's image_2 + depth_u16 + gt_image_2 at 375x1242 (OpenCV, measured side by "
            "side in this run); the writer uses OpenCV's default, the cheapest setting that still compresses:",
            "",
            "| setting | CPU ms / frame | relative time | KiB / frame |",
            "|---|---|---|---|",
            *[f"| {name} | {ms:.1f} | {ms / default_ms:.2f} | {kib:.0f} |" for name, ms, kib in png],
            "",
            "Writing the KITTI layout end to end (PNG encoding, calib, meta.json; worker start-up included):",
            "",
            "| how | frames/s |",
            "|---|---|",
            f"| `generate_dataset(..., workers=1)`, {max(args.n // 2, 2)} frames | {one:.1f} "
            f"({one_cpu:.1f} per CPU-second) |",
            f"| `generate_dataset(...)` (default: {cpus} workers), {args.n} frames | {auto:.1f} |",
            f"| `sne-kornia synth --n {args.n}` (defaults; process start-up included, {cli_wall:.1f} s) | {cli:.1f} |",
            "",
            f"Target (issue 13): {TARGET_FPS:.0f} frames/s end to end on this machine; "
            + (
                "**met**."
                if auto >= TARGET_FPS
                else f"**not met**: {auto:.1f} frames/s is {auto / TARGET_FPS:.0%} of it. One process writes a "
                f"frame in {1000.0 / one_cpu:.0f} CPU ms (generation {sum(stages.values()):.0f}, the three PNGs "
                f"{default_ms:.0f}), so {cpus} CPUs give at most {cpus * one_cpu:.1f} frames/s; generation alone "
                f"reaches {par:.1f} with {cpus} workers. The files must stay byte for byte those of generator "
                "version 2 (the comparison's data are keyed by their digest), which fixes the PNG encoder's "
                "settings and every rounding of the renderer."
            ),
        ]
    )
    if not args.no_write:
        # Imported here, not at the top: _report imports torch, and every worker process the generator starts
        # imports this script again (multiprocessing's fork server and spawn re-import the main module), which
        # would cost each of them the 2 s of torch's import.
        from _report import write_section

        write_section("synth", "Synthetic road scenes (sne_kornia.synth)", body, script="bench/bench_synth.py")
    else:
        print(body)


if __name__ == "__main__":
    main()
