"""``sne-kornia predict`` frames/s at 375x1242 on the CPU: RoadSeg-18 and RoadSeg-152 (SNE-RGBD), eager (contiguous
and ``--channels-last``) vs ONNX Runtime.

The whole predict loop is timed (reading the frames, the network, writing the maps), as the command reports it,
on generated KITTI-layout frames; all runtimes use the same threads. The ONNX export is not in the time.

    python bench/bench_predict.py                 # 4 frames, RoadSeg-18 and -152
    python bench/bench_predict.py --quick         # 1 frame, RoadSeg-18, at 188x621
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _report import write_section  # noqa: E402

import zoo  # noqa: E402
from sne_kornia.engine.predict import predict  # noqa: E402
from sne_kornia.synth import generate_dataset  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args(argv)
    size = (188, 621) if args.quick else (375, 1242)
    depths = (18,) if args.quick else (18, 152)
    frames = 1 if args.quick else args.frames
    runtimes = [("torch", False), ("torch, channels-last", True)]  # (row label, channels_last)
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401

        runtimes.append(("onnx", None))
    except ImportError:
        print("onnxruntime not installed: the ONNX column is skipped", file=sys.stderr)
    lines = ["| Network | Runtime | frames/s | s / frame |", "|---|---|---:|---:|"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        os.environ["SNE_KORNIA_REGISTRY"] = str(tmp / "registry")  # a registry of its own, removed at the end
        data = generate_dataset(tmp / "data", frames, size=size, seed=0, progress=False)
        for depth in depths:
            torch.manual_seed(0)
            name = f"bench-roadseg{depth}"
            model = zoo.create_model("roadseg", setup="sne-rgbd", backbone=f"resnet{depth}")
            zoo.save_pretrained(model, name, card={"input": {"size": list(size)}})
            for k, (runtime, channels_last) in enumerate(runtimes):
                info = predict(
                    name,
                    data,
                    tmp / f"out-{depth}-{k}",
                    split="training",
                    size=size,
                    device="cpu",
                    normals=False,
                    progress=False,
                    runtime=runtime.split(",")[0],
                    channels_last=channels_last,
                )
                fps = info["frames_per_second"]
                lines.append(f"| RoadSeg-{depth} SNE-RGBD | {runtime} | {fps:.3f} | {1 / fps:.2f} |")
                print(lines[-1], flush=True)
    body = (
        f"`predict` over {frames} generated frames at {size[0]}x{size[1]} (reading, network, writing; normal "
        f"images off), {torch.get_num_threads()} thread(s), untrained weights (the speed does not depend on "
        "them).\n\n" + "\n".join(lines) + "\n"
    )
    if not args.no_write:
        write_section("predict", "Inference (predict)", body, "bench/bench_predict.py")
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
