"""Prediction: probability maps at the original size with KITTI names, label images, overlays and normals.

Output folders under ``out``:

- ``prob/``: freespace probability as uint8 PNG (``round(255 p)``), at the size on disk, named as the KITTI road
  benchmark expects for perspective results (``um_000000`` -> ``um_road_000000.png``; other data sets keep the
  frame name). This is the input a bird's-eye-view transform / benchmark submission writer takes.
- ``label/``: the predicted label (``p >= 0.5``) as 0 / 255 uint8 PNG.
- ``overlay/``: with ground truth, the image with true positives green, false negatives red and false positives
  blue, as in the paper's figures; without ground truth, the predicted freespace tinted green.
- ``normals/`` (``sne-*`` setups): the SNE's normals, coloured ``(1 + n) / 2`` as in the paper.

The frames come from a data folder (KITTI, SYNTHIA-SF, R2D: :func:`predict`'s ``input_root``) or from files given one
by one (:class:`FrameTriples`: colour image, depth map and camera file per frame, or folders of them). The model is
an engine checkpoint, a run folder, or a name of the zoo's local registry (:func:`~sne_kornia.engine.build.load_model`).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset
from tqdm.auto import tqdm

from sne_kornia.io import write_image, write_rgb
from sne_kornia.metrics import IGNORE_INDEX

from .build import load_model
from .frames import FrameTriples
from .loaders import resize_sample
from .precision import autocast_for

__all__ = [
    "FrameTriples",
    "existing_results",
    "kitti_result_name",
    "overlay_errors",
    "overlay_prediction",
    "predict",
    "predict_dataset",
]

TP_COLOR = (0, 255, 0)
FN_COLOR = (255, 0, 0)
FP_COLOR = (0, 0, 255)
OUTPUT_FOLDERS = ("prob", "label", "overlay", "normals")


def kitti_result_name(name: str, gt: str = "road") -> str:
    """KITTI road benchmark file name of a frame's result: ``"um_000000"`` -> ``"um_road_000000.png"``.

    Names that are not ``<category>_<index>`` are kept as ``<name>.png``.

    Example:
        >>> kitti_result_name("umm_000012"), kitti_result_name("SEQ1_0000003")
        ('umm_road_000012.png', 'SEQ1_0000003.png')
    """
    cat, _, idx = name.rpartition("_")
    if cat in ("um", "umm", "uu") and idx.isdigit():
        return f"{cat}_{gt}_{idx}.png"
    return f"{name}.png"


def overlay_errors(rgb: np.ndarray, pred: np.ndarray, label: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Blend TP green, FN red, FP blue over ``rgb``; true negatives and ignored pixels show the image.

    Args:
        rgb: ``(H, W, 3)`` uint8.
        pred: ``(H, W)`` bool, predicted freespace.
        label: ``(H, W)`` in {0, 1, 255}.
        alpha: weight of the colour.

    Example:
        >>> img = np.zeros((1, 3, 3), np.uint8)
        >>> overlay_errors(img, np.array([[1, 0, 1]], bool), np.array([[1, 1, 0]]), alpha=1.0)[0].tolist()
        [[0, 255, 0], [255, 0, 0], [0, 0, 255]]
    """
    if rgb.shape[:2] != pred.shape or pred.shape != label.shape:
        raise ValueError(f"overlay_errors: shapes differ: rgb {rgb.shape}, pred {pred.shape}, label {label.shape}")
    out = rgb.astype(np.float32)
    valid = label != IGNORE_INDEX
    truth = label == 1
    for mask, color in (
        ((pred & truth) & valid, TP_COLOR),
        ((~pred & truth) & valid, FN_COLOR),
        ((pred & ~truth) & valid, FP_COLOR),
    ):
        out[mask] = (1 - alpha) * out[mask] + alpha * np.asarray(color, np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def overlay_prediction(rgb: np.ndarray, pred: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Tint the predicted freespace green over ``rgb`` (for frames without ground truth).

    Args:
        rgb: ``(H, W, 3)`` uint8.
        pred: ``(H, W)`` bool, predicted freespace.
        alpha: weight of the colour.

    Example:
        >>> overlay_prediction(np.zeros((1, 2, 3), np.uint8), np.array([[True, False]]), alpha=1.0)[0].tolist()
        [[0, 255, 0], [0, 0, 0]]
    """
    if rgb.shape[:2] != pred.shape:
        raise ValueError(f"overlay_prediction: shapes differ: rgb {rgb.shape}, pred {pred.shape}")
    out = rgb.astype(np.float32)
    out[pred] = (1 - alpha) * out[pred] + alpha * np.asarray(TP_COLOR, np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def existing_results(out_dir: str | os.PathLike) -> list[Path]:
    """The files under ``out_dir``'s result folders (``prob/``, ``label/``, ``overlay/``, ``normals/``), sorted."""
    out = Path(out_dir)
    return sorted(f for sub in OUTPUT_FOLDERS if (out / sub).is_dir() for f in (out / sub).iterdir() if f.is_file())


def _check_out_dir(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"output {out_dir} exists and is not a folder")
    found = [] if overwrite else existing_results(out_dir)
    if found:
        more = f" and {len(found) - 1} more" if len(found) > 1 else ""
        raise ValueError(f"output folder {out_dir} holds results ({found[0]}{more}); pass --overwrite to replace them")


class _Originals(Dataset):
    """Network-size inputs plus the original image and label as numpy arrays (kept out of tensor stacking)."""

    def __init__(self, dataset: Dataset, size: tuple[int, int]) -> None:
        self.dataset, self.size = dataset, size

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, i: int) -> dict[str, Any] | None:
        s = self.dataset[i]
        if s is None:
            return None
        out = resize_sample(s, self.size)
        out["rgb_original"] = (s["rgb"].permute(1, 2, 0).numpy() * 255 + 0.5).clip(0, 255).astype(np.uint8)
        out["depth_original"] = s["depth"].numpy()
        out["camera_matrix_original"] = s["camera_matrix"].numpy()
        if "label" in out:
            out["label_original"] = s["label"].numpy()
            del out["label"]
        return out


@torch.no_grad()
def predict_dataset(
    model: torch.nn.Module,
    dataset: Dataset,
    out_dir: str | os.PathLike,
    size: tuple[int, int],
    *,
    device: torch.device | str = "cpu",
    amp: str = "off",
    channels_last: bool | None = None,
    batch_size: int = 1,
    workers: int = 0,
    normals: bool = True,
    overwrite: bool = False,
    progress: bool = True,
    source: str | None = None,
) -> dict[str, Any]:
    """Run ``model`` over ``dataset`` at ``size`` and write the maps (see the module docstring) under ``out_dir``.

    Args:
        size: the network input size ``(H, W)``; the maps are written at each frame's size on disk.
        channels_last: run the network and its inputs in the channels-last memory format; ``None``: on CUDA only.
            On a CPU it depends on the CPU: RoadSeg-18's forward took 0.88 s against 1.13 s contiguous on a Zen 5,
            and training steps 1.6-1.8x longer on an older CPU without AVX-512 (docs/benchmarks.md).
        overwrite: write into a folder that holds results already (else a ValueError names one of them).
        progress: a progress bar on a terminal; a plain line about every tenth of the frames otherwise (logs).
        source: what the model is, named in errors (e.g. its checkpoint).

    Raises:
        NonFiniteLogitsError: the model gives a NaN or infinite logit (naming ``source`` and the frames); the
            maps of the frames before are written, none of that batch.

    Returns:
        ``{"frames": n, "out": out_dir, "folders": [...], "seconds": s, "frames_per_second": f}``, the time being
        that of the loop (reading, the network, writing), not of loading the model.
    """
    from sne_kornia.data import collate

    device = torch.device(device)
    out = Path(out_dir)
    _check_out_dir(out, overwrite)
    channels_last = device.type == "cuda" if channels_last is None else bool(channels_last)
    if channels_last and not isinstance(model, torch.nn.Module):
        raise ValueError(f"channels_last needs a torch network, not {type(model).__name__} (the onnx runtime)")
    model = model.to(device).eval()
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    sne = getattr(model, "sne", None) if normals else None
    loader = DataLoader(_Originals(dataset, size), batch_size=batch_size, num_workers=workers, collate_fn=collate)
    folders = {"prob", "label", "overlay"}
    total = len(dataset)  # type: ignore[arg-type]
    bar = progress and sys.stderr.isatty()
    start = time.perf_counter()
    with torch.inference_mode():
        source = source or f"the model ({type(model).__name__})"
        frames = _predict_loop(
            model, loader, out, device, amp, channels_last, sne, folders, total, progress, bar, start, source
        )
    seconds = time.perf_counter() - start
    return {
        "frames": frames,
        "out": str(out),
        "folders": sorted(folders),
        "seconds": seconds,
        "frames_per_second": frames / seconds if seconds > 0 else float("inf"),
    }


def _predict_loop(
    model, loader, out, device, amp, channels_last, sne, folders, total, progress, bar, start, source
) -> int:
    from sne_kornia.viz import normals_to_rgb

    from .evaluate import NonFiniteLogitsError

    frames, next_line = 0, 0
    for batch in tqdm(loader, desc="predict", disable=not bar, dynamic_ncols=True):
        inputs = {k: batch[k].to(device) for k in ("rgb", "depth", "camera_matrix")}
        if channels_last:
            inputs = {
                k: v.contiguous(memory_format=torch.channels_last) if v.ndim == 4 else v for k, v in inputs.items()
            }
        ctx, _ = autocast_for(device, amp)
        with ctx:
            logits = model(inputs)
        logits = logits.float()
        if not torch.isfinite(logits).all():
            raise NonFiniteLogitsError(
                f"predict: {source} gives non-finite logits for frame(s) {', '.join(map(str, batch['name']))}; "
                "nothing was written for them"
            )
        for i, name in enumerate(batch["name"]):
            h, w = batch["rgb_original"][i].shape[:2]
            prob = F.interpolate(logits[i : i + 1], size=(h, w), mode="bilinear", align_corners=False).softmax(1)[0, 1]
            prob = prob.cpu().numpy()
            file = kitti_result_name(name)
            write_image(out / "prob" / file, (prob * 255 + 0.5).astype(np.uint8))
            pred = prob >= 0.5
            write_image(out / "label" / file, pred.astype(np.uint8) * 255)
            if "label_original" in batch:
                overlay = overlay_errors(batch["rgb_original"][i], pred, batch["label_original"][i])
            else:
                overlay = overlay_prediction(batch["rgb_original"][i], pred)
            write_rgb(out / "overlay" / file, overlay)
            if sne is not None:
                folders.add("normals")
                depth = torch.from_numpy(batch["depth_original"][i])[None].to(device)
                k = torch.from_numpy(batch["camera_matrix_original"][i])[None].to(device)
                n = sne(depth, k)
                img = normals_to_rgb(n, out_dtype=torch.uint8)[0].permute(1, 2, 0).cpu().numpy()
                write_rgb(out / "normals" / f"{name}.png", img)
            frames += 1
        if progress and not bar and (frames >= next_line or frames == total):
            rate = frames / max(time.perf_counter() - start, 1e-9)
            print(f"predict: {frames}/{total} frames ({rate:.2f} frames/s)", file=sys.stderr, flush=True)
            next_line = frames + max(1, -(-total // 10))  # about ten lines in all
    return frames


def _input_dataset(root: Path, fmt: str, split: str | None, saturated: str) -> Dataset:
    import sne_kornia.data as data

    if fmt == "kitti":
        if (root / "image_2").is_dir():  # a split folder itself (data_road/testing)
            return data.KittiRoad(root.parent, split=root.name, saturated=saturated)
        if split is None:
            split = "testing" if (root / "testing").is_dir() else "training"
        return data.KittiRoad(root, split=split, saturated=saturated)
    if fmt == "synthia":
        return data.Synthia(root)
    if fmt == "r2d":
        if (root / "rgb").is_dir():
            return data.R2D(root.parent, split=root.name)
        return data.R2D(root, split=split or "test")
    raise ValueError(f"input format must be kitti, synthia or r2d, got {fmt!r}")


_FORMAT_OF_RECIPE = {"kitti": "kitti", "synthetic": "kitti", "synthia": "synthia", "r2d": "r2d"}


def predict(
    model: str | os.PathLike,
    input_root: str | os.PathLike | None,
    out_dir: str | os.PathLike,
    *,
    frames: Sequence[str | os.PathLike] | None = None,
    camera: int = 2,
    input_format: str | None = None,
    split: str | None = None,
    size: tuple[int, int] | None = None,
    model_kwargs: dict[str, Any] | None = None,
    device: str | None = None,
    batch_size: int = 1,
    workers: int = 0,
    normals: bool = True,
    overwrite: bool = False,
    progress: bool = True,
    runtime: str = "torch",
    depth_saturated: str | None = None,
    channels_last: bool | None = None,
) -> dict[str, Any]:
    """Predict every frame of a data folder, or of files given one by one, and write the maps under ``out_dir``.

    Args:
        model: an engine checkpoint, a run folder (its ``best.pt``) or a registry name (``sne-kornia zoo list``).
        input_root: a data folder: KITTI ``data_road`` (with ``split``, default ``testing`` when present) or one
            of its split folders; SYNTHIA-SF; R2D (root + split, or a split folder). ``None`` with ``frames``.
        frames: instead of ``input_root``, ``(rgb, depth, calib)`` files or folders (see :class:`FrameTriples`).
        camera: the KITTI camera index read from the calib files of ``frames``.
        input_format: ``kitti``, ``synthia`` or ``r2d`` (default: from the run's recipe).
        size: the network input size ``(H, W)`` (default: the one the model was trained at; registry entries
            without one need it).
        model_kwargs: :func:`zoo.create_model` keywords merged over the model's own.
        device: default CUDA when available.
        normals: also write the normals of ``sne-*`` models.
        overwrite: replace the results in ``out_dir`` (else a folder with results is refused).
        runtime: ``torch`` (eager, under ``torch.inference_mode``) or ``onnx``: the model exported at ``size``
            to ``out_dir/model.onnx`` and run by ONNX Runtime on the CPU (:mod:`sne_kornia.engine.onnx_runtime`).
        depth_saturated: how 16-bit depth PNGs (KITTI layout, or ``frames``) read the code 65535: ``"invalid"``
            or ``"max"`` (65.535 m, the SNE-RoadSeg authors' reading); default: what the model records
            (:attr:`~sne_kornia.engine.build.InferenceModel.depth_saturated`), else ``"invalid"``.
        channels_last: see :func:`predict_dataset` (the torch runtime only).

    Returns:
        see :func:`predict_dataset`, plus ``"model"``: where the model came from, ``"runtime"``, and
        ``"depth_saturated"``: the reading used (``None`` for data without the code: SYNTHIA-SF, R2D).
    """
    if runtime not in ("torch", "onnx"):
        raise ValueError(f"runtime must be 'torch' or 'onnx', got {runtime!r}")
    if runtime == "onnx" and channels_last:
        raise ValueError("channels_last (--channels-last) applies to the torch runtime, not to --runtime onnx")
    if (input_root is None) == (frames is None):
        raise ValueError("give either a data folder (input_root) or frames=(rgb, depth, calib), not both or neither")
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    _check_out_dir(Path(out_dir), overwrite)  # before the model is loaded: a refusal costs nothing
    if frames is not None:
        if len(frames) != 3:
            raise ValueError(f"frames must be (rgb, depth, calib), got {len(frames)} item(s)")
        dataset: Dataset = FrameTriples(*frames, camera=camera, saturated=depth_saturated or "invalid")
    loaded = load_model(model, dev, model_kwargs=model_kwargs)
    reading: str | None = depth_saturated or loaded.depth_saturated or "invalid"
    if frames is not None:
        dataset.saturated = reading  # type: ignore[attr-defined]  # the model's record, known now
    else:
        root = Path(input_root)
        if not root.exists():
            raise FileNotFoundError(f"input folder not found: {root}")
        fmt = input_format or _FORMAT_OF_RECIPE.get(loaded.recipe or "kitti", "kitti")
        if fmt != "kitti" and depth_saturated == "max":
            raise ValueError(f"depth_saturated='max' reads the 16-bit depth code 65535 of KITTI data; {fmt} has none")
        dataset = _input_dataset(root, fmt, split, reading)
        reading = reading if fmt == "kitti" else None
    size = size or loaded.size
    if size is None:
        raise ValueError(f"{loaded.source} records no network input size: give one (--size HxW)")
    model_run = loaded.model
    if runtime == "onnx":
        if dev.type != "cpu":
            raise ValueError(f"--runtime onnx runs on the CPU (ONNX Runtime's CPU provider); got --device {dev}")
        from .onnx_runtime import OnnxModel

        model_run = OnnxModel(loaded.model, Path(out_dir) / "model.onnx", tuple(size))
    info = predict_dataset(
        model_run,
        dataset,
        out_dir,
        size,
        device=dev,
        amp=loaded.amp,
        channels_last=channels_last,
        batch_size=batch_size,
        workers=workers,
        normals=normals,
        overwrite=overwrite,
        progress=progress,
        source=loaded.source,
    )
    return {**info, "model": loaded.source, "runtime": runtime, "depth_saturated": reading}
