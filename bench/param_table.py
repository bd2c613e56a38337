"""Parameter counts of every zoo network x the setups it takes, and at the papers' configurations.

Counts are exact and need no timing: every model is built on the ``meta`` device (nothing allocated, a few
seconds for the whole zoo) and its parameters counted with :func:`zoo.count_parameters` (buffers such as batch-norm
statistics or DUpsampling's reconstruction matrix are not parameters). Writes the "params" section of
docs/benchmarks.md.

    .venv/bin/python bench/param_table.py             # print and write the section
    .venv/bin/python bench/param_table.py --no-write  # print only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

#: Extra (network, backbone) rows besides every network at its default backbone.
EXTRA_BACKBONES = (("deeplabv3plus", "xception65"), ("gscnn", "resnet101"), ("dupsampling", "resnet101"))

#: The papers' configurations: network -> (setup, classes, backbone or None for the default, what they stand for).
PAPER_CONFIGS = {
    "mfnet": ("rgbd", 9, None, "RGB + 1 thermal channel (setup rgbd), 9 classes"),
    "segnet": ("rgb", 11, None, "VGG-16-BN encoder, RGB, 11 classes (CamVid)"),
    "unet": ("depth", 2, None, "1 grey channel (setup depth), 2 classes (ISBI cells)"),
    "deeplabv3plus": ("rgb", 21, "xception65", "aligned Xception-65, OS 16, RGB, 21 classes (VOC)"),
    "denseaspp": ("rgb", 19, "densenet121", "DenseNet-121, RGB, 19 classes (Cityscapes)"),
    "gscnn": ("rgb", 19, "resnet101", "ResNet-101 (the paper's best: WideResNet-38, not in timm), RGB, 19 classes"),
    "dupsampling": ("rgb", 21, "resnet50", "ResNet-50, OS 16, RGB, 21 classes (VOC)"),
    "dacnn": ("rgbd", 40, None, "VGG-16 DeepLab layout, RGB + depth (setup rgbd), 40 classes (NYUv2)"),
    "fusenet": ("rgbd", 37, None, "VGG-16-BN, RGB + depth, 37 classes (SUN RGB-D)"),
    "rtfnet": ("rgbd", 9, "resnet152", "RTFNet-152, RGB + 1 thermal channel (setup rgbd), 9 classes"),
    "roadseg": ("sne-rgbd", 2, "resnet152", "SNE-RoadSeg-152, RGB + SNE normals, 2 classes (KITTI road)"),
}

#: Published counts compared here (millions, where from); the other papers' figures were not taken for this table.
PUBLISHED = {
    "mfnet": (0.73, "Ha et al., IROS 2017"),
    "segnet": (29.5, "Badrinarayanan et al., TPAMI 2017, its table of models"),
}


def count(name: str, **kwargs) -> int:
    """Parameters of ``zoo.create_model(name, **kwargs)``, built on the meta device."""
    import zoo
    from zoo.hub.rebuild import quiet_meta

    with quiet_meta():
        return zoo.count_parameters(zoo.create_model(name, **kwargs))


def setup_table() -> str:
    """Every network (default backbone, and :data:`EXTRA_BACKBONES`) x every setup, 2 classes; '-' where a
    network does not take a setup."""
    import zoo
    from zoo.setups import SETUPS

    columns = list(SETUPS)
    extra = list(zoo.supported_setups("roadseg"))
    columns += [s for s in extra if s not in columns]
    rows = [(n, None) for n in zoo.list_models()] + list(EXTRA_BACKBONES)
    rows.sort(key=lambda r: (r[0], r[1] is not None, r[1] or ""))
    lines = ["| network | backbone | " + " | ".join(columns) + " |", "|---|---|" + "---:|" * len(columns)]
    for name, backbone in rows:
        shown = backbone or zoo.describe(name)["default_backbone"] or "-"
        taken = zoo.supported_setups(name)
        cells = [f"{count(name, setup=s, backbone=backbone):,}" if s in taken else "-" for s in columns]
        lines.append(f"| {name} | {shown} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paper_table() -> str:
    """Each network at its paper's configuration, next to the published count where one is given here."""
    lines = [
        "| network | configuration | ours | published | ours / published |",
        "|---|---|---:|---:|---:|",
    ]
    for name, (setup, classes, backbone, label) in PAPER_CONFIGS.items():
        n = count(name, setup=setup, num_classes=classes, backbone=backbone)
        if name not in PUBLISHED:
            lines.append(f"| {name} | {label} | {n:,} ({n / 1e6:.2f} M) | not taken from the paper here | |")
            continue
        published, source = PUBLISHED[name]
        ratio = n / 1e6 / published
        lines.append(f"| {name} | {label} | {n:,} ({n / 1e6:.2f} M) | {published} M ({source}) | {ratio:.3f} |")
    return "\n".join(lines)


def report(write: bool) -> str:
    body = (
        "Exact counts of trainable and frozen parameters (no buffers), each model built on the `meta` device "
        "through `zoo.create_model` with 2 classes and the network's defaults; `-`: a setup the network does not "
        "take. Setups: `rgb` 3 channels, `depth` 1, `sne-depth` 3 (normals), `rgbd` / `sne-rgbd` RGB plus depth "
        "/ normals (two encoders for two-stream networks, concatenated into one encoder otherwise), `rgbd-c` / "
        "`sne-rgbd-c` always concatenated into one encoder.\n\n"
        + setup_table()
        + "\n\n### At the papers' configurations\n\n"
        "Our layouts at the configurations the papers report (classes of their data sets, their input "
        "channels and backbones where timm has them). Only the published counts listed were compared; for the "
        "other networks no count was taken from the paper for this table.\n\n" + paper_table() + "\n\n"
        "Timings (forward and forward+backward at 384x1248, batch 1, peak memory) are in the zoo section, written "
        "by `bench/bench_zoo.py` (`make bench`), which runs every registered network; the rows of the networks "
        "added with #12 (gscnn, dupsampling, dacnn, mfnet, deeplabv3plus with xception65) await its next run on "
        "a quiet machine.\n"
    )
    if write:
        from _report import write_section

        write_section("params", "Model zoo: parameter counts", body, script="bench/param_table.py")
    return body


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true", help="print only; do not update docs/benchmarks.md")
    args = parser.parse_args(argv)
    print(report(write=not args.no_write))
    return 0


if __name__ == "__main__":
    sys.exit(main())
