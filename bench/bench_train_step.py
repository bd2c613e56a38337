"""Where a training step's time goes, per network: data, augmentation, SNE, forward, backward, optimiser.

Each network of the ``cpu`` comparison profile is trained for a few steps through the engine's own pieces
(:class:`~sne_kornia.engine.Trainer`: its loader, augmentation, model, loss and optimiser) on generated frames,
and each stage is timed on its own; ``images/s`` is a whole step. The RoadSeg-18 SNE-RGBD step is also timed at
the issue's sizes (192x640 batch 2, 384x1248 batch 1) eager / channels-last / ``torch.compile`` in float32, and
with ``--amp bf16``'s CPU autocast (alone and channels-last), with its peak memory (resident set, CPU).

    python bench/bench_train_step.py                  # every network of the cpu profile, and RoadSeg-18 sizes
    python bench/bench_train_step.py --quick          # two networks, two steps
    python bench/bench_train_step.py --nets unet,roadseg --steps 6
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _report import AUTHORS_RATIO, authors_ratio_text, write_section  # noqa: E402

from sne_kornia.engine.comparison import get_profile, prepare_data, study_datasets  # noqa: E402
from sne_kornia.engine.comparison.cells import Cell, cell_config  # noqa: E402
from sne_kornia.engine.distributed import init_distributed  # noqa: E402
from sne_kornia.engine.loaders import to_device  # noqa: E402
from sne_kornia.engine.precision import autocast_for  # noqa: E402
from sne_kornia.engine.trainer import Trainer, freespace_loss  # noqa: E402

STAGES = ("data", "augment", "sne", "forward", "backward", "optimiser")


def profile_steps(trainer: Trainer, steps: int) -> dict[str, float]:
    """Seconds per step of each stage (mean over ``steps`` after one warm-up step)."""
    model, opt = trainer.model, trainer.optimizer
    model.train()
    totals = dict.fromkeys(STAGES, 0.0)
    it = iter(trainer.train_loader)
    images = 0
    for i in range(steps + 1):
        t0 = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(trainer.train_loader)
            batch = next(it)
        batch = to_device(batch, trainer.device)
        t1 = time.perf_counter()
        if trainer.augmentation is not None:
            batch = trainer.augmentation(batch)
        t2 = time.perf_counter()
        if getattr(model, "sne", None) is not None:
            with torch.no_grad():  # the same estimator call the forward makes, on its own
                model.sne(batch["depth"], batch["camera_matrix"])
        t3 = time.perf_counter()
        loss = trainer._forward_loss(batch)
        t4 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t5 = time.perf_counter()
        opt.step()
        t6 = time.perf_counter()
        stage_times = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5)
        if i == 0:
            continue  # warm-up (allocations, first calls)
        images += batch["rgb"].shape[0]
        for k, v in zip(STAGES, stage_times):
            totals[k] += v
    per_step = {k: v / steps for k, v in totals.items()}
    # the forward includes the SNE: report the network's own forward apart
    per_step["forward"] = max(0.0, per_step["forward"] - per_step["sne"])
    step = sum(per_step.values())
    per_step["images_per_s"] = images / steps / step
    return per_step


def network_table(nets: list[str], steps: int, out: Path) -> str:
    profile = get_profile("cpu")
    manifest = prepare_data(profile, out, progress=False)
    sets = study_datasets(profile, manifest)
    info = init_distributed("cpu")
    lines = [
        "| Network | Setup | " + " | ".join(f"{s} (ms)" for s in STAGES) + " | images/s |",
        "|---|---|" + "---:|" * (len(STAGES) + 1),
    ]
    for arch in nets:
        spec, setups = profile.networks[arch]
        setup = setups[-1]  # the with-SNE setup: every stage is in it
        cell = Cell("main", arch, setup, 0, spec.backbone, tuple(sorted(spec.model_kwargs.items())))
        cfg = dataclasses.replace(cell_config(profile, cell), run_dir=str(out / "runs" / arch), overwrite=True)
        trainer = Trainer(cfg, info, datasets={k: sets[k] for k in ("train", "val", "test")})
        r = profile_steps(trainer, steps)
        cells = [f"{1000 * r[s]:.0f}" for s in STAGES]
        lines.append(f"| {arch} | {setup} | " + " | ".join(cells) + f" | {r['images_per_s']:.1f} |")
        print(lines[-1], flush=True)
    return "\n".join(lines)


#: The training step's variants: float32 (eager, channels-last, compiled), and the opt-in mixed precision of
#: ``--amp bf16`` (bfloat16 convolutions under CPU autocast; its numbers differ from float32 in the last digits).
VARIANTS = ("eager", "channels-last", "compile", "bf16", "channels-last + bf16")


def roadseg_sizes(steps: int, quick: bool) -> str:
    import zoo

    sizes = [((192, 640), 2), ((384, 1248), 1)] if not quick else [((64, 224), 2)]
    lines = ["| Size | Batch | Variant | s / step | peak RSS (GiB) |", "|---|---:|---|---:|---:|"]
    best: dict[tuple[tuple[int, int, int], str], float] = {}
    for (h, w), b in sizes:
        K = torch.tensor([[721.5 * w / 1242, 0, w / 2], [0, 721.5 * h / 375, h / 2], [0, 0, 1]])
        g = torch.Generator().manual_seed(0)
        batch = {
            "rgb": torch.rand(b, 3, h, w, generator=g),
            "depth": 2 + 40 * torch.rand(b, 1, h, w, generator=g),
            "camera_matrix": K.expand(b, 3, 3),
            "label": torch.randint(0, 2, (b, h, w), generator=g),
        }
        for variant in VARIANTS:
            torch.manual_seed(0)
            model = zoo.create_model("roadseg", setup="sne-rgbd", backbone="resnet18")
            x = dict(batch)
            amp, _ = autocast_for(torch.device("cpu"), "bf16" if "bf16" in variant else "off")
            if variant.startswith("channels-last"):
                model = model.to(memory_format=torch.channels_last)
                x = {k: (v.contiguous(memory_format=torch.channels_last) if v.ndim == 4 else v) for k, v in x.items()}
            if variant == "compile":
                # A fresh, static-shape compile per size: recompiling the first size's graph for the second with
                # dynamic shapes failed in inductor (torch 2.14.1: "TensorReferenceAnalysis has no attribute
                # python_mod"), and a static graph per input size is what a training run of one size compiles.
                torch._dynamo.reset()
                step_model = torch.compile(model, dynamic=False)
            else:
                step_model = model
            opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
            times = []
            try:
                for i in range(steps + 1):
                    t = time.perf_counter()
                    with amp:
                        loss = freespace_loss(step_model(x), x["label"])
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    if i:  # the first step compiles / allocates
                        times.append(time.perf_counter() - t)
            except Exception as exc:  # one variant failing must not lose the others' rows
                lines.append(f"| {h}x{w} | {b} | {variant} | failed: {type(exc).__name__} | - |")
                print(lines[-1], flush=True)
                continue
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
            lines.append(f"| {h}x{w} | {b} | {variant} | {min(times):.2f} | {rss:.1f} |")
            print(lines[-1], flush=True)
            best[(h, w, b), variant] = min(times)
    return "\n".join(lines) + "\n\n" + target_lines(best)


def target_lines(best: dict[tuple[tuple[int, int, int], str], float]) -> str:
    """Issue 13's target, a step at least 1.5x faster than the authors' at both sizes, from each variant's speed-up
    over our eager float32 step in this run times the side-by-side ratios of ``_report.AUTHORS_RATIO``."""
    out = [
        "Target (issue 13): a step at least 1.5x faster than the authors' at both sizes. Their code is not in this "
        "repository: each variant's speed-up over our eager step in this run, times the ratio by which our eager "
        f"step beat theirs side by side on the issue's machine ({authors_ratio_text()}). The bf16 rows are mixed "
        "precision, opt-in (`--amp bf16`), fast on CPUs with AVX512-BF16 or AMX:",
        "",
    ]
    for (size, variant), t in best.items():
        eager = best.get((size, "eager"))
        if variant == "eager" or eager is None or size not in AUTHORS_RATIO:
            continue
        lo, hi = (eager / t * r for r in AUTHORS_RATIO[size][:2])
        faster = f"{lo:.2f}x" if lo == hi else f"{lo:.2f}-{hi:.2f}x"
        verdict = "**met**" if lo >= 1.5 else ("met at the upper ratio only" if hi >= 1.5 else "not met")
        speedup = f"{eager / t:.2f}x our eager step, {faster} the authors'"
        out.append(f"- {size[0]}x{size[1]}, batch {size[2]}, {variant}: {speedup}: {verdict}")
    return "\n".join(out) if len(out) > 2 else ""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nets", default=None, help="comma-separated networks of the cpu profile (default all)")
    p.add_argument("--steps", type=int, default=5, help="timed steps per network (after one warm-up step)")
    p.add_argument("--quick", action="store_true", help="two networks, two steps, a small RoadSeg size")
    p.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md as it is")
    args = p.parse_args(argv)
    nets = args.nets.split(",") if args.nets else list(get_profile("cpu").networks)
    steps = args.steps
    if args.quick:
        nets, steps = nets[:2], 2
    with tempfile.TemporaryDirectory() as tmp:
        table = network_table(nets, steps, Path(tmp))
    sizes = roadseg_sizes(max(1, min(steps, 3)), args.quick)
    body = (
        f"Per step of the `cpu` comparison profile (64x224, batch 8, each network's with-SNE setup, {steps} timed "
        f"steps after a warm-up, {torch.get_num_threads()} thread(s)). *data*: the loader's next batch; *sne*: "
        "the estimator alone (inside the forward, not counted twice); *forward*: the network and loss without the "
        "SNE.\n\n"
        + table
        + "\n\nRoadSeg-18 SNE-RGBD, one SGD step (forward, loss, backward, optimiser), best of the timed steps; "
        "peak RSS is the process's high-water mark so far:\n\n" + sizes + "\n"
    )
    if not args.no_write:
        write_section("train_step", "Training step", body, "bench/bench_train_step.py")
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
