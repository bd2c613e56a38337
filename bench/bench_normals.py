"""Normal estimation benchmark: accuracy and speed of every estimator of ours next to kornia and OpenCV.

Accuracy: folded angular error (the 3F2N protocol, :mod:`sne_kornia.normals.metrics`) on the analytic scene set
(:func:`sne_kornia.normals.scenes.analytic_set`, exact normals; scored on interior pixels, i.e. no depth edge within one
pixel) and on the 3F2N ``android`` frame with ground-truth normals (``../shared``, skipped when absent).

Speed: median wall time of several runs after warm-up, CPU with ``torch.set_num_threads(2)`` (and CUDA when
available), at 1242x375 (KITTI) and 640x480, batch 1 and 8: the no-grad inference path, the differentiable path
(forward + backward w.r.t. the depth), the authors'-implementation stand-in (``official=True``), kornia's
``depth_to_normals`` and OpenCV's ``cv2.RgbdNormals`` (batch 8 = a loop of 8 calls).

Targets (#13), timed interleaved so that the machine's load hits both sides alike: the default estimator against
OpenCV CROSS_PRODUCT at 1242x375, batch 8 against 8 x batch 1, forward + backward against inference, the paper's
SNE against the default; each pair alone in a fresh process, as the median of the per-round ratios, then once
more with PyTorch's ``THP_MEM_ALLOC_ENABLE=1`` (huge pages for large tensors: fewer page faults). ``--device cuda``:
frames/s of the default estimator on the GPU at 640x480, batch 1 and 64 (eager, and the device path under
``torch.compile``), next to 3F2N's published 21 kHz.

Usage: ``python bench/bench_normals.py [--quick] [--no-write] [--device cuda]``; writes the ``normals`` section of
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _normal_estimators import (  # noqa: E402
    DEFAULT,
    OPENCV_METHODS,
    Estimator,
    headline_estimators,
    kornia_normals,
    opencv,
    ours,
)
from _report import write_section  # noqa: E402

from sne_kornia import io  # noqa: E402
from sne_kornia.normals import _pages as pages  # noqa: E402
from sne_kornia.normals import scenes  # noqa: E402
from sne_kornia.normals.estimate import DEFAULT_KERNEL, DEFAULT_METHOD, METHODS, estimate_normals  # noqa: E402
from sne_kornia.normals.kernels import valid_kernel_pairs  # noqa: E402
from sne_kornia.normals.metrics import NormalAccuracy, load_3f2n_frame  # noqa: E402

SHARED = ROOT.parent / "shared"
NOISE = 0.002


def _score(fn: Estimator, items: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]) -> dict:
    acc = NormalAccuracy()
    with torch.inference_mode():
        for depth, K, gt, mask in items:
            acc.update(fn(depth, K), gt, mask)
    return acc.compute()


def accuracy_items(quick: bool) -> dict[str, list]:
    size = (120, 160) if quick else (240, 320)
    analytic = scenes.analytic_set(size=size)
    sets: dict[str, list] = {"analytic": [(s.depth, s.camera_matrix, s.normals, s.interior) for s in analytic]}
    # The same scenes with multiplicative Gaussian depth noise (sigma = NOISE of the depth; seeded): the regime
    # where smoothing kernels should pay off.
    g = torch.Generator().manual_seed(0)
    sets[f"analytic + {100 * NOISE:g} % depth noise"] = [
        (
            s.depth * (1 + NOISE * torch.randn(s.depth.shape, generator=g, dtype=s.depth.dtype)),
            s.camera_matrix,
            s.normals,
            s.interior,
        )
        for s in analytic
    ]
    frame_dir = SHARED / "data" / "3f2n_android"
    if frame_dir.is_dir():
        f = load_3f2n_frame(frame_dir)
        sets["3F2N android"] = [(f.depth, f.camera_matrix, f.normals, f.valid)]
    return sets


def _row(name: str, s: dict) -> str:
    return (
        f"| {name} | {s['mean']:.3f} | {s['median']:.3f} | {100 * s['<5']:.1f} | {100 * s['<11.25']:.1f} | "
        f"{100 * s['<22.5']:.1f} | {100 * s['<30']:.1f} | {100 * s['coverage']:.1f} |"
    )


def accuracy_section(quick: bool) -> tuple[str, dict]:
    sets = accuracy_items(quick)
    header = (
        "| estimator | mean (deg) | median (deg) | < 5 % | < 11.25 % | < 22.5 % | < 30 % | coverage % |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|"
    )
    parts, results = [], {}
    for set_name, items in sets.items():
        rows = []
        for name, fn in headline_estimators().items():
            s = _score(fn, items)
            results[(set_name, name)] = s
            rows.append(_row(name, s))
            print(f"[accuracy] {set_name:12s} {name:40s} mean {s['mean']:.3f}", flush=True)
        parts.append(f"**{set_name}**\n\n{header}\n" + "\n".join(rows))
    # every method x kernel of ours: mean error only, one column per set and method
    pairs = valid_kernel_pairs() if not quick else [("fd", 3), ("sobel", 3), ("fd", 5)]
    cols = [(set_name, m) for set_name in sets for m in METHODS]
    grid = ["| kernel | " + " | ".join(f"{m} ({s})" for s, m in cols) + " |", "|---|" + "---:|" * len(cols)]
    for kernel, k in pairs:
        cells = []
        for set_name, m in cols:
            s = _score(ours(m, kernel, k), sets[set_name])
            results[(set_name, f"ours: {m}, {kernel} {k}")] = s
            cells.append(f"{s['mean']:.3f}")
        grid.append(f"| {kernel} {k} | " + " | ".join(cells) + " |")
        print(f"[accuracy] kernel {kernel} {k}: " + " ".join(cells), flush=True)
    parts.append("**Mean error (deg) of every method and kernel of ours**\n\n" + "\n".join(grid))
    return "\n\n".join(parts), results


# ---------------------------------------------------------------------------------------------------------------
# speed
# ---------------------------------------------------------------------------------------------------------------
def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_ms(
    step: Callable[[], object], device: torch.device, repeats: int, warmup: int = 2, budget_s: float = 3.0
) -> float:
    """Median time of ``step`` in ms; slow steps get fewer repeats (at least 3) to keep to ``budget_s``."""
    t0 = time.perf_counter()
    for _ in range(warmup):
        step()
    _sync(device)
    per_call = (time.perf_counter() - t0) / warmup
    repeats = max(3, min(repeats, int(budget_s / max(per_call, 1e-6))))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        _sync(device)
        times.append(1000 * (time.perf_counter() - t0))
    return statistics.median(times)


def speed_inputs() -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """One depth map per resolution: the real frames from ../shared, else analytic scenes of that size."""
    out = {}
    kitti = SHARED / "data" / "kitti_road_example"
    if kitti.is_dir():
        d = io.to_tensor_depth(io.read_depth_u16(kitti / "depth_u16.png"))
        out["1242x375"] = (d, io.to_tensor_camera_matrix(io.read_camera_matrix(kitti / "camera_matrix.txt")))
    else:
        s = scenes.analytic_scene("road_cars_poles", size=(375, 1242))
        out["1242x375"] = (s.depth, s.camera_matrix)
    frame = SHARED / "data" / "3f2n_android"
    if frame.is_dir():
        f = load_3f2n_frame(frame)
        out["640x480"] = (f.depth, f.camera_matrix)
    else:
        s = scenes.analytic_scene("mixed_objects", size=(480, 640))
        out["640x480"] = (s.depth, s.camera_matrix)
    return out


def _differentiable(
    method: str = "sne", kernel: str = "fd"
) -> Callable[[torch.Tensor, torch.Tensor], Callable[[], object]]:
    def make(depth: torch.Tensor, K: torch.Tensor) -> Callable[[], object]:
        # A fixed linear loss: |n|^2 would have a zero gradient (n is a unit vector), and its backward allocates
        # three normal-sized temporaries of its own.
        b, _, h, w = depth.shape
        weights = torch.randn(b, 3, h, w, generator=torch.Generator().manual_seed(0), dtype=depth.dtype)

        def step() -> None:
            d = depth.detach().requires_grad_(True)
            n = estimate_normals(d, K, method=method, kernel=kernel)
            (n * weights).sum().backward()

        return step

    return make


def speed_section(quick: bool) -> str:
    devices = [torch.device("cpu")]
    batches = (1,) if quick else (1, 8)
    repeats = 3 if quick else 9
    inference = {
        f"{DEFAULT}, inference": ours(DEFAULT_METHOD, DEFAULT_KERNEL),
        "ours: sne, fd 3 (the paper's SNE), inference": ours(),
        "ours: 3f2n-median, fd 3, inference": ours("3f2n-median"),
        "ours: official=True (authors' SNE stand-in)": ours(official=True),
        "kornia depth_to_normals": kornia_normals,
    }
    cpu_only = {f"OpenCV RgbdNormals {m}": opencv(m) for m in (OPENCV_METHODS if not quick else ("CROSS_PRODUCT",))}
    inputs = speed_inputs()
    load_before = os.getloadavg()[0]
    cols = [(res, b, dev) for dev in devices for res in inputs for b in batches]
    header = (
        "| estimator | "
        + " | ".join(f"{res} b{b} {dev.type}" for res, b, dev in cols)
        + " |\n|---|"
        + "---:|" * len(cols)
    )
    rows = []

    def time_row(
        name: str, make_step: Callable[[torch.Tensor, torch.Tensor], Callable[[], object]], cpu_only_row: bool = False
    ) -> None:
        cells = []
        for res, b, dev in cols:
            if cpu_only_row and dev.type != "cpu":
                cells.append("n/a")
                continue
            depth, K = inputs[res]
            depth_b, K_b = depth.expand(b, -1, -1, -1).contiguous().to(dev), K.expand(b, -1, -1).contiguous().to(dev)
            ms = _median_ms(make_step(depth_b, K_b), dev, repeats)
            cells.append(f"{ms:.1f}")
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
        print(f"[speed] {name:50s} " + " ".join(cells), flush=True)

    def no_grad(fn: Estimator) -> Callable[[torch.Tensor, torch.Tensor], Callable[[], object]]:
        def make(depth: torch.Tensor, K: torch.Tensor) -> Callable[[], object]:
            def step() -> object:
                with torch.inference_mode():
                    return fn(depth, K)

            return step

        return make

    for name, fn in inference.items():
        time_row(name, no_grad(fn))
    time_row(f"{DEFAULT}, differentiable (forward + backward)", _differentiable(DEFAULT_METHOD, DEFAULT_KERNEL))
    time_row("ours: sne, fd 3, differentiable (forward + backward)", _differentiable("sne"))
    if not quick:
        time_row("ours: 3f2n-median, fd 3, differentiable (forward + backward)", _differentiable("3f2n-median"))
    for name, fn in cpu_only.items():
        time_row(name, no_grad(fn), cpu_only_row=True)
    note = (
        f"Median of 3 to {repeats} runs (fewer for slow rows) after 2 warm-up runs, in milliseconds per call "
        "(a call = the whole batch), one row after the other (so a change of the machine's load between rows "
        "shows in them: the targets above are the interleaved ratios); "
        f"torch threads = {torch.get_num_threads()}. OpenCV runs one image at a time (batch 8 = 8 calls) and "
        f"its own thread pool ({cv2.getNumThreads()} threads). Inputs: the KITTI frame (1242x375) and the 3F2N "
        f"frame (640x480) from ../shared, or analytic scenes of those sizes where it is absent."
    )
    note += (
        f" Load average of the machine (1 min) at the start / end of the timing: {load_before:.1f} / "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; a load above the core count means other work "
        f"shared the CPU and the times are inflated."
    )
    return note + "\n\n" + header + "\n" + "\n".join(rows)


def _reused_output(step: Callable[[], object]) -> Callable[[], object]:
    """``step`` with the default estimator's output buffer kept from call to call (a diagnostic: what batch 8
    costs without the page faults and zeroing of 45 MB of fresh memory; the values stay correct, each call
    overwrites the whole buffer)."""
    kept: dict[tuple, torch.Tensor] = {}
    fresh = pages.empty

    def reuse(*shape: int, dtype: torch.dtype) -> torch.Tensor:
        key = (*shape, dtype)
        if key not in kept:
            kept[key] = fresh(*shape, dtype=dtype)
        return kept[key]

    def run() -> object:
        pages.empty = reuse
        try:
            return step()
        finally:
            pages.empty = fresh

    return run


#: The #13 CPU targets: (row, numerator case, denominator case, denominator factor, target). Each row's two cases
#: are timed in a process of their own: in one process the C library's heap carries over from case to case (which
#: blocks it keeps, which it returns), and an unrelated case (OpenCV at batch 8: 25,000 page faults a call) moved
#: page faults into the others, several ms at a time.
TARGETS = (
    ("default inference / OpenCV CROSS_PRODUCT, batch 1", "default b1", "OpenCV b1", 1, "<= 1"),
    ("default inference / OpenCV CROSS_PRODUCT, batch 8", "default b8", "OpenCV b8", 1, "<= 1"),
    ("default batch 8 / (8 x batch 1)", "default b8", "default b1", 8, "<= 1 (linear or better)"),
    ("default forward + backward / inference, batch 1", "default fwd+bwd b1", "default b1", 1, "<= 3"),
    ("paper's SNE (sne, fd 3) / default, batch 1", "sne fd b1", "default b1", 1, "<= 2"),
    (
        "(why) batch 8 with its output reused, not fresh / (8 x batch 1)",
        "default b8, output reused",
        "default b1",
        8,
        "none: what new memory costs",
    ),
)


def _target_case(name: str) -> Callable[[], object]:
    """One timed case of :data:`TARGETS` at 1242x375."""
    depth, K = speed_inputs()["1242x375"]
    if " b8" in name:
        depth, K = depth.expand(8, -1, -1, -1).contiguous(), K.expand(8, -1, -1).contiguous()
    if name == "default fwd+bwd b1":
        return _differentiable(DEFAULT_METHOD, DEFAULT_KERNEL)(depth, K)
    fn = opencv("CROSS_PRODUCT") if name.startswith("OpenCV") else ours(DEFAULT_METHOD, DEFAULT_KERNEL)
    fn = ours("sne", "fd") if name.startswith("sne") else fn

    def step() -> object:
        with torch.inference_mode():
            return fn(depth, K)

    return _reused_output(step) if "reused" in name else step


def time_pair(index: int, quick: bool) -> dict[str, list[float]]:
    """ms per call of both cases of ``TARGETS[index]``, interleaved (one round = each case once, in turn)."""
    _, num, den, _, _ = TARGETS[index]
    cases = {num: _target_case(num), den: _target_case(den)}
    for step in cases.values():
        step()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(5 if quick else 25):
        for name, step in cases.items():
            t0 = time.perf_counter()
            step()
            times[name].append(1000 * (time.perf_counter() - t0))
    return times


def targets_section(quick: bool, env: dict[str, str] | None = None) -> str:
    """The #13 CPU targets as medians of per-round ratios, each row from a fresh process (``env`` added to its
    environment)."""
    load_before = os.getloadavg()[0]
    table = ["| ratio (1242x375, CPU) | measured | target | median ms per call (numerator / denominator) |"]
    table.append("|---|---:|---|---|")
    rounds = 0
    for i, (row, num, den, factor, target) in enumerate(TARGETS):
        cmd = [sys.executable, __file__, "--target-pair", str(i), *(["--quick"] if quick else [])]
        child = subprocess.run(cmd, env={**os.environ, **(env or {})}, capture_output=True, text=True, check=True)
        times = json.loads(child.stdout.strip().splitlines()[-1])
        rounds = len(times[num])
        value = statistics.median(a / (factor * b) for a, b in zip(times[num], times[den]))
        ms = f"{statistics.median(times[num]):.1f} / {statistics.median(times[den]):.1f}"
        table.append(f"| {row} | {value:.2f} | {target} | {ms} |")
    load_after, cores = os.getloadavg()[0], os.cpu_count() or 1
    load = (
        "above the core count other work shared the CPU, and the ratios are the figures to read"
        if max(load_before, load_after) > cores
        else "not above the core count: no other work competed for the CPU"
    )
    return (
        f"Each row: its two cases alone in a fresh process, {rounds} interleaved rounds (each case once per round, "
        f"in turn), the median of the per-round ratios; torch threads = {torch.get_num_threads()}, OpenCV threads "
        f"= {cv2.getNumThreads()}. Load average (1 min) at the start / end: {load_before:.1f} / {load_after:.1f} on "
        f"{cores} cores: {load}. Accuracy of the same estimators: the tables above (default 0.019 / 1.00 deg "
        "against CROSS_PRODUCT 0.076 / 1.86 on the analytic scenes / 3F2N frame).\n\n" + "\n".join(table)
    )


def gpu_section(quick: bool) -> str:
    """Frames/s of the default estimator on CUDA at 640x480, batch 1 and 64: eager ``estimate_normals`` and the
    device path compiled with ``torch.compile(fullgraph=True, dynamic=True)``."""
    from sne_kornia.normals._device import device_tangent

    if not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device here (torch.cuda.is_available() is False)")
    dev = torch.device("cuda")
    depth, K = speed_inputs()["640x480"]
    k = K.to(dev).reshape(-1, 3, 3)[:1]

    def device_path(d: torch.Tensor) -> torch.Tensor:
        return device_tangent(d, k, None, "depth", DEFAULT_KERNEL, 3, "camera")[0]

    compiled = torch.compile(device_path, fullgraph=True, dynamic=True)
    rows = ["| batch | eager estimate_normals (frames/s) | compiled device path (frames/s) |", "|---:|---:|---:|"]
    for b in (1, 64):
        d = depth.to(dev).expand(b, -1, -1, -1).contiguous()
        with torch.inference_mode():
            eager_ms = _median_ms(lambda d=d: estimate_normals(d, k), dev, 5 if quick else 50)
            compiled_ms = _median_ms(lambda d=d: compiled(d), dev, 5 if quick else 50, warmup=3)
        rows.append(f"| {b} | {1000 * b / eager_ms:,.0f} | {1000 * b / compiled_ms:,.0f} |")
        print(f"[gpu] batch {b}: eager {eager_ms:.3f} ms, compiled {compiled_ms:.3f} ms", flush=True)
    return (
        f"{torch.cuda.get_device_name(dev)}, 640x480 (the 3F2N frame), no grad, median of the timed runs after "
        "warm-up (CUDA synchronised). 3F2N's published figure: 21 kHz (21,000 frames/s) on CUDA at 640x480 "
        "(their GPU).\n\n" + "\n".join(rows)
    )


GPU_NOT_RUN = (
    "Not run: no GPU was available to this run (`python bench/bench_normals.py --device cuda` measures frames/s at "
    "640x480, batch 1 and 64, next to 3F2N's published 21 kHz). The device path's operator count (38 calls per "
    "call, any batch size) and its `torch.compile` are tested on the CPU (tests/normals/test_normals_device.py)."
)


def _previous_accuracy() -> str | None:
    """The accuracy part (intro + tables) of the normals section a previous full run wrote, if any."""
    from _report import DOC

    if not DOC.exists():
        return None
    text = DOC.read_text()
    begin, end = "<!-- BEGIN normals -->", "<!-- END normals -->"
    if begin not in text or end not in text:
        return None
    section = text.split(begin, 1)[1].split(end, 1)[0]
    parts = section.split("\n\n", 2)  # title, "Written by ..." line, body
    if len(parts) < 3 or "### Speed" not in parts[2]:
        return None
    return parts[2].split("### Targets", 1)[0].split("### Speed", 1)[0].strip()


THP = "THP_MEM_ALLOC_ENABLE"


def targets_with_huge_pages(quick: bool) -> str:
    """:func:`targets_section` with ``THP_MEM_ALLOC_ENABLE=1`` in its processes: PyTorch reads it once, at its
    first allocation, so it cannot be switched on in this one."""
    return (
        f"The same, in processes with `{THP}=1` (PyTorch's switch for transparent huge pages on its "
        "allocations of 2 MB or more, where the kernel allows them). A fresh 1242x375 batch-8 output is 45 MB, "
        "which the C library maps anew on every call, a page fault per 4 KiB without huge pages; the default "
        "estimator asks for huge pages for its own outputs of 4 MiB or more in both runs "
        "(`sne_kornia.normals._pages`), this switch covers every large tensor, temporaries and gradients "
        "included. Numbers are unchanged; only the time of the first touch of new memory differs.\n\n"
        + targets_section(quick, {THP: "1"})
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small smoke run (fewer kernels, batches, repeats)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    parser.add_argument("--skip-speed", action="store_true", help="accuracy tables only")
    parser.add_argument(
        "--reuse-accuracy",
        action="store_true",
        help="keep the accuracy tables already in docs/benchmarks.md and re-time only (timings are "
        "load-sensitive, accuracy is not)",
    )
    parser.add_argument(
        "--device", choices=("cpu", "cuda"), default="cpu", help="cuda: also the GPU frames/s (needs a CUDA device)"
    )
    parser.add_argument("--target-pair", type=int, help=argparse.SUPPRESS)  # one row of TARGETS, in a child
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    cv2.setNumThreads(2)
    if args.target_pair is not None:
        print(json.dumps(time_pair(args.target_pair, args.quick)))
        return 0
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device here (torch.cuda.is_available() is False)")
    t0 = time.perf_counter()
    reused = _previous_accuracy() if args.reuse_accuracy else None
    if args.reuse_accuracy and reused is None:
        raise SystemExit("--reuse-accuracy: no accuracy tables of a previous run found in docs/benchmarks.md")
    acc_md = reused if reused is not None else accuracy_section(args.quick)[0]
    body = [
        "Folded angular error in degrees (3F2N protocol: e > 90 counts as 180 - e), pooled over pixels. "
        "**analytic**: the 6 scenes of `sne_kornia.normals.scenes.analytic_set` at 320x240 (160x120 with --quick), "
        "exact "
        "normals, scored on interior pixels (no depth edge within 1 px); **+ noise**: the same with multiplicative "
        f"Gaussian depth noise of sigma {100 * NOISE:g} % (seeded). **3F2N android**: the ground-truth frame "
        "from ../shared (background and 1-px border skipped; the depth keeps the dataset's background value 1.0). "
        "Coverage = share of the scored pixels that got an estimate; pixels without one are left out of the "
        "statistics. Figures quoted in the issue for 3F2N android: OpenCV CROSS_PRODUCT 1.86, 3F2N (median) 1.87, "
        "kornia 2.06, authors' SNE 2.2. `official=True` reproduces the authors' released code with its quirks (it "
        "zeroes the depth of every row at or above cy and fills those pixels with (0, 0, -1)), so its accuracy off "
        "KITTI-style road scenes is poor by construction; it is listed for completeness and as the speed stand-in "
        "for the authors' implementation.",
        acc_md,
    ]
    if not args.skip_speed:
        targets = [targets_section(args.quick)]
        if os.environ.get(THP) != "1":
            targets.append(targets_with_huge_pages(args.quick))
        body += ["### Targets (#13)", *targets, "### Speed", speed_section(args.quick)]
        body += ["### GPU", gpu_section(args.quick) if args.device == "cuda" else GPU_NOT_RUN]
    if reused is not None:
        body = [reused] + body[2:]
    body.append(f"Total benchmark time {time.perf_counter() - t0:.0f} s{' (--quick)' if args.quick else ''}.")
    text = "\n\n".join(body)
    if args.no_write:
        print(text)
    else:
        doc = write_section("normals", "Surface normal estimation", text, script="bench/bench_normals.py")
        print(f"wrote the 'normals' section of {doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
