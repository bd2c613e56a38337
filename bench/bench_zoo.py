"""Zoo benchmark: parameters, forward and forward+backward time, peak memory, per network.

Every registered network (``zoo.list_models()``: the eleven of the paper's tables, GSCNN, DUpsampling, DA-CNN and
MFNet included; ``sne-rgbd`` setup, default backbone, SNE inside the model), DeepLabv3+ with the aligned
Xception-65 too, and RoadSeg at every ResNet depth, at 384x1248 batch 1 (the KITTI road size padded to /32). What
a network computes from its input is timed with it (GSCNN's Canny edges, on the CPU through OpenCV).
Parameter counts of every setup: ``bench/param_table.py``. Each case runs in its own subprocess with
a timeout, so one slow network cannot hang the run, and so that the peak resident memory (``ru_maxrss``) of a
case is its own. Writes the "zoo" section of docs/benchmarks.md.

    .venv/bin/python bench/bench_zoo.py            # full run (many minutes on a small CPU)
    .venv/bin/python bench/bench_zoo.py --quick    # smoke run at 64x192
    .venv/bin/python bench/bench_zoo.py --import-time 10   # what `import zoo` adds to `import torch, kornia`
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def worker(name: str, backbone: str | None, height: int, width: int, memory_format: str, repeat: int) -> dict:
    """One case, in this process: returns the measurements as a dict."""
    import torch

    import zoo

    threads = int(os.environ.get("BENCH_THREADS", "0")) or torch.get_num_threads()
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = zoo.create_model(name, setup="sne-rgbd", backbone=backbone)
    if memory_format == "channels_last":
        model = model.to(memory_format=torch.channels_last)
    k = torch.tensor([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
    k[0, 2], k[1, 2] = k[0, 2] * width / 1248, k[1, 2] * height / 384
    rows = torch.arange(height, dtype=torch.float32).view(1, 1, height, 1)
    depth = (1.65 * k[1, 1] / (rows - k[1, 2]).clamp(min=1.0)).clamp(max=80.0).expand(1, 1, height, width)
    batch = {"rgb": torch.rand(1, 3, height, width), "depth": depth.contiguous(), "camera_matrix": k}
    base = _maxrss_mib()

    model.eval()
    times = []
    with torch.inference_mode():
        model(batch)  # warm-up (allocator, oneDNN primitive cache)
        for _ in range(repeat):
            t0 = time.perf_counter()
            model(batch)
            times.append(time.perf_counter() - t0)
    forward = min(times)
    peak_forward = _maxrss_mib() - base

    model.train()
    # Some networks (batch norm after global pooling, e.g. DeepLabv3+'s ASPP) cannot train on one sample:
    # they are timed at batch 2, and the table says so.
    train_batch = 1
    try:
        model(batch).float().logsumexp(1).mean().backward()
    except ValueError as exc:
        if "batch" not in str(exc):
            raise
        train_batch = 2
        batch = {
            "rgb": batch["rgb"].expand(2, -1, -1, -1),
            "depth": batch["depth"].expand(2, -1, -1, -1),
            "camera_matrix": k,
        }
    model.zero_grad(set_to_none=True)
    times = []
    for i in range(repeat + (1 if train_batch == 2 else 0)):
        t0 = time.perf_counter()
        model(batch).float().logsumexp(1).mean().backward()
        if i or train_batch == 1:  # the try above was the warm-up at batch 1
            times.append(time.perf_counter() - t0)
        model.zero_grad(set_to_none=True)
    train = min(times)
    return {
        "name": name,
        "backbone": backbone or zoo.describe(name)["default_backbone"] or "-",
        "train_batch": train_batch,
        "params": zoo.count_parameters(model),
        "forward_s": forward,
        "train_s": train,
        "peak_forward_mib": peak_forward,
        "peak_train_mib": _maxrss_mib() - base,
        "memory_format": memory_format,
        "threads": threads,
    }


def run_case(case: dict, height: int, width: int, timeout: float, repeat: int) -> dict:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        case["name"],
        case["backbone"] or "",
        f"{height}x{width}",
        case["memory_format"],
        str(repeat),
    ]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {**case, "error": f"timed out after {timeout:.0f} s"}
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        return {**case, "error": f"exit {proc.returncode}: {tail[0][:120]}"}
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["wall_s"] = time.perf_counter() - t0
    return {**case, **result}


def import_time(runs: int) -> str:
    """Wall time of ``import torch, kornia`` and of ``import torch, kornia, zoo`` in fresh interpreters, run in
    alternation so that a busy machine slows both alike; the median difference is what ``import zoo`` adds."""

    def once(code: str) -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
        return time.perf_counter() - t0

    base, with_zoo = [], []
    for _ in range(runs):
        base.append(once("import torch, kornia"))
        with_zoo.append(once("import torch, kornia, zoo"))
    diffs = [z - b for b, z in zip(base, with_zoo)]
    # -X importtime: the cumulative time of the top-level `zoo` import, i.e. of the modules it adds.
    own = []
    for _ in range(runs):
        err = subprocess.run(
            [sys.executable, "-X", "importtime", "-c", "import torch, kornia; import zoo"],
            check=True,
            cwd=ROOT,
            capture_output=True,
            text=True,
        ).stderr
        own.append(next(int(line.split("|")[1]) for line in err.splitlines() if line.split("|")[-1] == " zoo") / 1e6)
    return (
        f"import torch, kornia: median {statistics.median(base):.2f} s (min {min(base):.2f}); "
        f"+ zoo: median {statistics.median(with_zoo):.2f} s (min {min(with_zoo):.2f}); "
        f"import zoo adds {statistics.median(diffs):+.3f} s (median of {runs} paired runs), "
        f"{min(with_zoo) - min(base):+.3f} s (difference of the minima); "
        f"-X importtime of zoo's own imports: median {statistics.median(own):.3f} s (max {max(own):.3f})"
    )


def cases(quick: bool) -> list[dict]:
    import zoo

    # RoadSeg first (the paper's network, compared with the authors' figures), then the rest of the zoo.
    depths = (18, 50) if quick else (18, 34, 50, 101, 152)
    out = [
        {"name": "roadseg", "backbone": "resnet18", "memory_format": "channels_last"},
        {"name": "roadseg", "backbone": "resnet18", "memory_format": "contiguous"},
    ]
    out += [{"name": "roadseg", "backbone": f"resnet{d}", "memory_format": "channels_last"} for d in depths[1:]]
    out += [
        {"name": n, "backbone": None, "memory_format": "channels_last"} for n in zoo.list_models() if n != "roadseg"
    ]
    out += [] if quick else [{"name": "deeplabv3plus", "backbone": "xception65", "memory_format": "channels_last"}]
    return out


def table(results: list[dict]) -> str:
    lines = [
        "| network | backbone | memory format | params (M) | forward (s) | fwd+bwd (s) | peak RSS fwd (MiB) "
        "| peak RSS fwd+bwd (MiB) |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        if "error" in r:
            lines.append(
                f"| {r['name']} | {r['backbone'] or 'default'} | {r['memory_format']} | {r['error']} | | | | |"
            )
            continue
        lines.append(
            f"| {r['name']} | {r['backbone']} | {r['memory_format']} | {r['params'] / 1e6:.1f} | "
            f"{r['forward_s']:.2f} | {r['train_s']:.2f}{' (batch 2)' if r['train_batch'] == 2 else ''} | "
            f"{r['peak_forward_mib']:.0f} | {r['peak_train_mib']:.0f} |"
        )
    return "\n".join(lines)


def report(results: list[dict], total: int, height: int, width: int, repeat: int, quick: bool, write: bool) -> str:
    """The section's Markdown; written to docs/benchmarks.md when ``write``."""
    ok = {(r["name"], r["backbone"], r["memory_format"]): r for r in results if "error" not in r}
    notes = [
        f"Input {height}x{width}, batch 1, setup `sne-rgbd` (RGB + SNE normals computed inside the model), "
        f"default backbones, `channels_last` unless stated; best of {repeat} timed run(s) after a warm-up; "
        "forward in `eval()` under `torch.inference_mode()`, fwd+bwd in `train()`. Peak RSS is the growth of the "
        "process's maximum resident set over the built model (each network in its own process). A single timed "
        "run is noisy on a small shared CPU: treat differences under ~30 % as noise.",
    ]
    if len(results) < total:
        notes.append(f"**Partial run: {len(results)} of {total} cases measured so far.**")
    r = ok.get(("roadseg", "resnet18", "channels_last"))
    if r and not quick:
        from _report import authors_ratio_text

        notes.append(
            f"RoadSeg-18: {r['forward_s']:.2f} s forward / {r['train_s']:.2f} s fwd+bwd here. The authors' "
            "implementation is not in this repository; measured side by side with ours on the machine of issue 13 "
            f"(SNE-RGBD, forward + backward), ours is faster by a ratio of {authors_ratio_text()}. The 14.1 s / "
            "55.1 s quoted for the authors' code before came from another, slower machine and are not comparable "
            "with the times here."
        )
    body = "\n\n".join(notes) + "\n\n" + table(results) + "\n"
    if write:
        from _report import write_section

        title = "Model zoo: size, speed, memory" + (" (quick smoke run)" if quick else "")
        write_section("zoo", title, body, script="bench/bench_zoo.py" + (" --quick" if quick else ""))
    return body


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: 64x192, two RoadSeg depths, 1 repeat")
    parser.add_argument("--size", default=None, help="HxW (default 384x1248; --quick: 64x192)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per network (default 900)")
    parser.add_argument("--repeat", type=int, default=None, help="timed repeats after a warm-up (default 2)")
    parser.add_argument("--only", default=None, help="comma-separated network names")
    parser.add_argument("--no-write", action="store_true", help="print only; do not update docs/benchmarks.md")
    parser.add_argument(
        "--import-time",
        type=int,
        metavar="RUNS",
        default=0,
        help="only measure what `import zoo` adds to `import torch, kornia` (RUNS paired runs)",
    )
    parser.add_argument("--worker", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.import_time:
        print(import_time(args.import_time))
        return 0

    if args.worker:
        name, backbone, size, memory_format, repeat = args.worker
        h, w = (int(v) for v in size.split("x"))
        print(json.dumps(worker(name, backbone or None, h, w, memory_format, int(repeat))))
        return 0

    from tqdm import tqdm

    size = args.size or ("64x192" if args.quick else "384x1248")
    height, width = (int(v) for v in size.lower().split("x"))
    repeat = args.repeat or (1 if args.quick else 2)
    todo = cases(args.quick)
    if args.only:
        keep = {n.strip().lower() for n in args.only.split(",")}
        todo = [c for c in todo if c["name"] in keep]
    results = []
    for case in tqdm(todo, desc="zoo bench", unit="net"):
        results.append(run_case(case, height, width, args.timeout, repeat))
        tqdm.write(json.dumps(results[-1]))
        # Written after every case, so that a long run that is stopped still leaves its measurements.
        report(results, len(todo), height, width, repeat, args.quick, write=not args.no_write)
    print(report(results, len(todo), height, width, repeat, args.quick, write=False))
    return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
