"""Comparison profiles: everything one with/without-SNE study fixes in advance (data, budget, networks, cells).

A profile is chosen before any test score is seen and is the whole definition of a study: ``sne-kornia compare
--profile cpu`` runs the ``cpu`` profile (sized for a 2-core CPU), ``--profile paper`` the paper's sizes and
protocol (for a GPU). Its cells are cached by everything that changes their result (see
:func:`~sne_kornia.engine.comparison.cells.cell_key`), so changing a profile trains the changed cells only.

The ``cpu`` training settings were chosen on the validation split of generated data (AdamW, one-cycle: linear
warm-up then cosine, peak lr 3e-3); networks run at reduced, stated widths to keep the study near 4 hours of a
2-core machine (run across sittings: see ``studies/cpu``).

DA-CNN's head in ``cpu`` was chosen the same way (session 5, SNE-RGBD, seed 0, validation F-score only, each
variant at width 0.25 unless said): DeepLab's dropout 0.5 and fc6 dilation 12: 88.3 %; fc6 dilation 2: 85.4 %
(dropout 0.1: 86.7 %); dropout 0.1: 89.7 %; dropout 0: 90.2 % (chosen); dropout 0 with fc6 / fc7 of 256 channels:
89.7 %; width 0.5 with dropout 0.1: 90.0 % at about three times the cost. With that head its best epoch was
still the last but one of 20 (the cosine schedule ends the learning, not the network), so session 6 tried a
longer budget, again on validation only: 600 steps (60 of warm-up) gave 92.5 % (best epoch 27 of 40), chosen;
about 290 s more of one core per DA-CNN cell.

SegNet's classifier starts at N(0, 0.01) in ``cpu`` (session 7). With the He-normal initialisation of its other
convolutions, its two-output classifier gave initial logits of std about 3: the loss rose to 1.0-1.8 in the
warm-up, and every SegNet cell then predicted the background prior for 2-5 epochs before it learnt; SegNet RGB
seed 2 never recovered (val F 0 from epoch 9 of 20; best 27.9 %, epoch 1; the cells trained so are in the
history, e3e44f7). Pilots on validation only (RGB): seed 2 with peak lr 1e-3: 75.0 %; with 90 warm-up steps:
78.1 %; with the classifier at N(0, 0.01): 80.2 % (seed 1: 80.0 %, against 78.9 % before), the loss falling from
the first epoch; chosen. FuseNet shares the decoder but learnt in every cell; it keeps the He initialisation.

GSCNN and RoadSeg were made cheaper in session 8 for the 4-hour budget alone (no score asked for it): with every
cell done, the profile projected to 4.81 h of the 2-core AMD EPYC, 2.0 h of it RoadSeg's six main cells (1.14 h)
and GSCNN's nine (0.87 h), the two slowest networks (1.7 and 3.1 training images/s). GSCNN's shape stream runs
at half the input resolution (``shape_scale=0.5``: its first residual block at full resolution was most of the
network's cost; 1.6x faster per step, measured) for 200 steps (20 of warm-up); RoadSeg's main cells train 150
steps (15 of warm-up). The network itself is the paper's (two ResNet-18 encoders, the dense decoder). For
scale, on validation before the change: RoadSeg SNE-RGBD 96.5-96.7 % at 300 steps, 95.0 % at the ablation's 100;
GSCNN SNE-depth 94.9-95.5 % at 300 steps. The cells trained before the change are in the history (455d11c).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["COUNTERPART", "DataSpec", "NetworkSpec", "Profile", "PROFILES", "get_profile"]

#: The setup a with-SNE setup is compared against (its partner: same seed, initial shared layers, data order).
COUNTERPART = {"sne-depth": "depth", "sne-rgbd": "rgbd", "sne-rgbd-c": "rgbd-c"}

SINGLE_MODAL = ("rgb", "depth", "sne-depth")
FUSION = ("rgbd", "sne-rgbd")


@dataclass(frozen=True)
class DataSpec:
    """The generated data of a study: one in-distribution pool split train / val / test, one lighting-shift set.

    Args:
        size: frame size ``(H, W)`` (frames are generated at the network input size).
        frames: in-distribution frames (conditions ``train_conditions``), split by ``val_fraction`` /
            ``test_fraction`` with ``split_seed``.
        shift_frames: frames of the lighting-shift test set (conditions ``shift_conditions``, another seed).
        seed: the generator's seed (the shift set uses ``seed + 1``).
    """

    size: tuple[int, int]
    frames: int
    shift_frames: int
    seed: int = 0
    train_conditions: tuple[str, ...] = ("day", "sunset")
    shift_conditions: tuple[str, ...] = ("night", "fog", "rain")
    val_fraction: float = 0.2
    test_fraction: float = 0.2
    split_seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "size": list(self.size),
            "frames": self.frames,
            "shift_frames": self.shift_frames,
            "seed": self.seed,
            "train_conditions": list(self.train_conditions),
            "shift_conditions": list(self.shift_conditions),
            "val_fraction": self.val_fraction,
            "test_fraction": self.test_fraction,
            "split_seed": self.split_seed,
        }


@dataclass(frozen=True)
class NetworkSpec:
    """How a network is built and trained in a study.

    Args:
        backbone: the zoo's backbone name, or None for the network's own.
        model_kwargs: network options (reduced widths where stated).
        train: :class:`~sne_kornia.engine.TrainConfig` fields this network trains with instead of the profile's
            (a longer budget for a network that learns slowly); both setups of a with/without pair share them.
    """

    backbone: str | None = None
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        parts = [self.backbone] if self.backbone else []
        parts += [f"{k}={v}" for k, v in self.model_kwargs.items()]
        text = ", ".join(parts) or "default widths"
        if self.train:
            text += "; trained with " + ", ".join(f"{k}={v}" for k, v in self.train.items())
        return text


@dataclass(frozen=True)
class Profile:
    """One study.

    Args:
        name: ``--profile NAME``.
        description: one line (machine and purpose).
        data: the generated data.
        train: :class:`~sne_kornia.engine.TrainConfig` fields shared by every cell (optimiser, schedule, budget).
        networks: the main matrix: network -> (its spec, its setups).
        seeds: seeds of every main cell (paired: a with-SNE cell and its partner share the seed).
        ablation: RoadSeg ablation cells (the paper's Table 3): ``dict(setup=, backbone=, decoder=)`` each.
        ablation_seeds: seeds of every ablation cell.
        ablation_train: ``train`` fields that differ for the ablation cells (e.g. a smaller step budget).
        budget_note: the stated budget of the study (shown in the report).
    """

    name: str
    description: str
    data: DataSpec
    train: dict[str, Any]
    networks: dict[str, tuple[NetworkSpec, tuple[str, ...]]]
    seeds: tuple[int, ...]
    ablation: tuple[dict[str, Any], ...] = ()
    ablation_seeds: tuple[int, ...] = (0,)
    ablation_train: dict[str, Any] = field(default_factory=dict)
    budget_note: str = ""


def _ablation(depths: tuple[int, ...], decoders: tuple[str, ...], setups: tuple[str, ...]) -> tuple[dict, ...]:
    from zoo.nets.roadseg import ablation_cells

    return tuple(ablation_cells(setups=setups, depths=depths, decoders=decoders))


def _cpu_profile() -> Profile:
    single, fusion = SINGLE_MODAL, FUSION
    return Profile(
        name="cpu",
        description="a 2-core CPU: 64x224 frames, reduced widths, 150-600 AdamW steps per cell",
        data=DataSpec(size=(64, 224), frames=200, shift_frames=40),
        train={
            "optimizer": "adamw",
            "lr": 3e-3,
            "weight_decay": 1e-4,
            "schedule": "cosine",
            "warmup_steps": 30,
            "max_steps": 300,
            "batch_size": 8,
            "eval_batch_size": 8,
            "patience": 0,
            "augment": True,
            "amp": "off",
        },
        networks={
            "deeplabv3plus": (NetworkSpec("resnet18"), single),
            "unet": (NetworkSpec(model_kwargs={"base_width": 16}), single),
            # the classifier at N(0, 0.01): with He-normal it collapsed to the prior (see the module docstring)
            "segnet": (NetworkSpec(model_kwargs={"width": 0.25, "classifier_std": 0.01}), single),
            "denseaspp": (NetworkSpec("densenet_tiny"), single),
            # the shape stream at half resolution and 200 steps, RoadSeg at 150: the 4-hour budget (module docstring)
            "gscnn": (
                NetworkSpec(
                    "resnet18",
                    {"aspp_channels": 64, "output_stride": 16, "shape_scale": 0.5},
                    train={"max_steps": 200, "warmup_steps": 20},
                ),
                single,
            ),
            "dupsampling": (NetworkSpec("resnet18", {"decoder_channels": 64}), single),
            "fusenet": (NetworkSpec(model_kwargs={"width": 0.25}), fusion),
            "rtfnet": (NetworkSpec("resnet18"), fusion),
            "mfnet": (NetworkSpec(), fusion),
            # dropout 0 (DeepLab's 0.5 after fc6 / fc7 slows 300 steps from scratch) and 600 steps: see the
            # module docstring
            "dacnn": (
                NetworkSpec(
                    model_kwargs={"width": 0.25, "head_channels": 128, "dropout": 0.0},
                    train={"max_steps": 600, "warmup_steps": 60},
                ),
                fusion,
            ),
            "roadseg": (NetworkSpec("resnet18", train={"max_steps": 150, "warmup_steps": 15}), fusion),
        },
        seeds=(0, 1, 2),
        # One encoder of concatenated inputs vs two encoders, x no / dense skips, at ResNet-18; sparse skips and
        # ResNet-34 in SNE-RGBD (ResNet-50 and deeper, and the single-modal rows, are in the paper profile).
        ablation=_ablation((18,), ("none", "dense"), ("rgbd-c", "sne-rgbd-c", "rgbd", "sne-rgbd"))
        + _ablation((18,), ("sparse",), ("sne-rgbd",))
        + _ablation((34,), ("dense",), ("sne-rgbd",)),
        # 100 steps (10 of warm-up, the main cells' share), cut from 150 before any ablation cell ran: at the
        # rates its cells ran at quietly, the main matrix alone projects to about 4 hours of a 2-core AMD EPYC
        ablation_train={"max_steps": 100, "warmup_steps": 10},
        ablation_seeds=(0,),
        budget_note="300 optimiser steps of batch 8 per main cell (2,400 images; DA-CNN 600, GSCNN 200, RoadSeg 150), "
        "100 per ablation cell; validation after each epoch",
    )


def _paper_profile() -> Profile:
    single, fusion = SINGLE_MODAL, FUSION
    return Profile(
        name="paper",
        description="the paper's protocol for a GPU: KITTI-sized frames, full networks, SGD lr 0.001",
        data=DataSpec(size=(384, 1248), frames=1000, shift_frames=200),
        train={
            "optimizer": "sgd",
            "lr": 1e-3,
            "momentum": 0.9,
            "weight_decay": 5e-4,
            "schedule": "none",
            "epochs": 100,
            "batch_size": 2,
            "patience": 10,
            "augment": True,
            "amp": "auto",
        },
        networks={
            "deeplabv3plus": (NetworkSpec("resnet101"), single),
            "unet": (NetworkSpec(), single),
            "segnet": (NetworkSpec(), single),
            "denseaspp": (NetworkSpec("densenet161"), single),
            "gscnn": (NetworkSpec("resnet101"), single),
            "dupsampling": (NetworkSpec("resnet101"), single),
            "fusenet": (NetworkSpec(), fusion),
            "rtfnet": (NetworkSpec("resnet152"), fusion),
            "mfnet": (NetworkSpec(), fusion),
            "dacnn": (NetworkSpec(), fusion),
            "roadseg": (NetworkSpec("resnet152"), fusion),
        },
        seeds=(0, 1, 2),
        ablation=_ablation(
            (18, 34, 50, 101, 152),
            ("none", "sparse", "dense"),
            ("rgb", "depth", "sne-depth", "rgbd-c", "sne-rgbd-c", "rgbd", "sne-rgbd"),
        ),
        ablation_seeds=(0,),
        budget_note="at most 100 epochs of batch 2, early stopping after 10 epochs without a better val F-score",
    )


def _demo_profile() -> Profile:
    return Profile(
        name="demo",
        description="make demo: RoadSeg-18 with RGBD and SNE-RGBD, two seeds, in a few minutes of a 2-core CPU",
        data=DataSpec(size=(48, 160), frames=60, shift_frames=12),
        train={
            "optimizer": "adamw",
            "lr": 3e-3,
            "weight_decay": 1e-4,
            "schedule": "cosine",
            "warmup_steps": 7,
            # 60 steps keep `make demo` from a fresh clone within 10 minutes on a 2-core AMD EPYC (at 70 it took
            # 8 min 46 s in one sitting and 10 min 18 s, quiet, in another; 100 steps 11 min 31 s); the README
            # gives the figures of the last run
            "max_steps": 60,
            "batch_size": 8,
            "eval_batch_size": 8,
            "patience": 0,
            "augment": True,
            "amp": "off",
        },
        networks={"roadseg": (NetworkSpec("resnet18"), FUSION)},
        seeds=(0, 1),
        budget_note="60 optimiser steps of batch 8 per cell (480 images)",
    )


PROFILES = {"cpu": _cpu_profile, "paper": _paper_profile, "demo": _demo_profile}


def get_profile(name: str) -> Profile:
    """The profile called ``name`` (``cpu``, ``paper``, or ``demo``: the small study of ``make demo``)."""
    if name not in PROFILES:
        raise ValueError(f"unknown comparison profile {name!r}; known: {', '.join(PROFILES)}")
    return PROFILES[name]()
