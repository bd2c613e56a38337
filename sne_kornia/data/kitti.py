"""KITTI road (``data_road``) with the SNE-RoadSeg authors' dense depth maps.

On-disk layout expected (the official ``data_road`` zip plus the ``depth_u16`` folder distributed with
SNE-RoadSeg)::

    <root>/
        training/
            image_2/      um_000000.png ...   8-bit colour, camera 2 (left colour camera)
            calib/        um_000000.txt ...   KITTI calibration (P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo)
            depth_u16/    um_000000.png ...   16-bit depth in millimetres; 0 and 65535 = no measurement
            gt_image_2/   um_road_000000.png, um_lane_000000.png, umm_road_000000.png, uu_road_000000.png ...
        testing/
            image_2/, calib/, depth_u16/      (no ground truth)

Frame names are ``<category>_<index>`` with category ``um`` (urban marked), ``umm`` (urban multiple marked) or
``uu`` (urban unmarked). Ground truth follows the KITTI devkit: a pixel is *road* where the BLUE channel of
``gt_image_2/<cat>_<gt>_<index>.png`` is set and *valid* where the RED channel is set; invalid pixels become
:data:`~sne_kornia.data.sample.IGNORE_INDEX` (the encoding: :mod:`sne_kornia.kitti.ground_truth`). The ``lane``
ground truth (ego lane) exists for ``um`` only.
``camera_matrix`` is the left 3x3 block of the frame's ``P2`` (the rectified camera-2 intrinsics).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from sne_kornia.io import (
    camera_matrix_from_calib,
    decode_depth_u16,
    read_rgb,
    read_single_channel,
    write_depth_u16,
    write_kitti_calib,
    write_rgb,
)
from sne_kornia.kitti.ground_truth import decode_kitti_gt, encode_kitti_gt, read_kitti_gt

from .checks import (
    KITTI_PLAUSIBLE_MEDIAN_M,
    MAX_SATURATED_FRACTION,
    check_depth_u16,
    check_sizes,
    check_unit_settings,
    read_file,
    sample_camera_matrix,
)
from .dataset import FrameFiles, RoadDataset, check_known_names, order_by_names, require_dir, resolve_names
from .sample import DataError, Sample, to_sample

__all__ = [
    "KITTI_CATEGORIES",
    "KITTI_SPLITS",
    "SATURATED_CHOICES",
    "KittiRoad",
    "check_saturated",
    "kitti_frame_files",
    "write_kitti_frame",
]

KITTI_CATEGORIES = ("um", "umm", "uu")
SATURATED_CHOICES = ("invalid", "max")
"""How :class:`KittiRoad` reads the 16-bit code 65535: ``"invalid"`` (no depth, the default) or ``"max"``
(65.535 m, as the SNE-RoadSeg authors' code reads it: what their released weights saw)."""
KITTI_SPLITS = ("training", "testing")


def check_saturated(saturated: str | None, name: str = "saturated", allow_none: bool = False) -> str | None:
    """``saturated`` if it is one of :data:`SATURATED_CHOICES` (or None where ``allow_none``), else a
    ``ValueError`` naming the argument ``name`` and the value."""
    if saturated not in SATURATED_CHOICES and not (allow_none and saturated is None):
        choices = ("None, " if allow_none else "") + "'invalid' or 'max'"
        raise ValueError(f"{name} must be {choices}, got {saturated!r} (how the depth code 65535 reads)")
    return saturated


_GT_CATEGORIES = {"road": KITTI_CATEGORIES, "lane": ("um",)}


def _split_name(name: str) -> tuple[str, str]:
    """``"um_000012" -> ("um", "000012")``; names without an underscore have no category."""
    if "_" not in name:
        return "", name
    cat, idx = name.rsplit("_", 1)
    return cat, idx


def kitti_frame_files(split_dir: Path, name: str, gt: str | None = "road") -> FrameFiles:
    """Where the files of frame ``name`` lie in a ``data_road`` split folder (``gt=None``: no ground truth).

    Example:
        >>> kitti_frame_files(Path("training"), "umm_000012").label.as_posix()
        'training/gt_image_2/umm_road_000012.png'
    """
    cat, idx = _split_name(name)
    return FrameFiles(
        name=name,
        rgb=split_dir / "image_2" / f"{name}.png",
        depth=split_dir / "depth_u16" / f"{name}.png",
        label=None if gt is None else split_dir / "gt_image_2" / f"{cat}_{gt}_{idx}.png",
        calib=split_dir / "calib" / f"{name}.txt",
    )


class KittiRoad(RoadDataset):
    """The KITTI road benchmark as :mod:`sne_kornia.data.sample` dicts (see the module docstring for the layout).

    Args:
        root: the ``data_road`` folder (holding ``training/`` and ``testing/``).
        split: ``"training"`` (with labels) or ``"testing"`` (no ``label`` key).
        categories: frame categories to include; ``None`` = all those with the chosen ground truth
            (``um, umm, uu`` for ``gt="road"``, ``um`` for ``gt="lane"``).
        gt: ``"road"`` or ``"lane"`` ground truth (training only).
        names: restrict to these frame names (kept in this order), or a text file with one name per line
            (e.g. a part of :func:`~sne_kornia.data.splits.split_names`).
        transform: optional callable applied to each sample dict.
        on_error: ``"raise"`` or ``"skip"`` (see :mod:`sne_kornia.data.sample`).
        plausible_median_m: bounds of the median valid depth (m) outside which a depth file is reported as
            the wrong unit (centimetres, say); ``None`` disables the check. Default
            :data:`~sne_kornia.data.checks.KITTI_PLAUSIBLE_MEDIAN_M` ``(3, 60)``, for a road camera.
        max_saturated_fraction: the largest share of a depth file's measured pixels at the 16-bit limit
            (>= 65.534 m) before it is reported as a finer unit (1/10 mm, say); ``None`` disables the check.
            Default 0.25 (the authors' maps: 1.5 %). See :mod:`sne_kornia.data.checks`.
        saturated: how the code 65535 reads: ``"invalid"`` (depth 0, default) or ``"max"`` (65.535 m, the
            SNE-RoadSeg authors' reading; use it to evaluate their released weights as they were trained). The
            recipes pick it from the model: their imported weights' card says ``input.depth_saturated = "max"``
            (``sne-kornia evaluate / predict / train --depth-saturated`` overrides it).

    Each sample: ``rgb (3,H,W)``, ``depth (1,H,W)`` m, ``camera_matrix (3,3)``, ``label (H,W)`` (training),
    ``name``, ``original_size``, ``calib_path``.

    Example:
        >>> ds = KittiRoad("data_road", split="training")  # doctest: +SKIP
        >>> parts = split_names(ds.names, val_fraction=0.2, test_fraction=0.0, seed=0)  # doctest: +SKIP
        >>> loader = DataLoader(ds.subset(parts["train"]), batch_size=4, collate_fn=collate)  # doctest: +SKIP
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "training",
        categories: Sequence[str] | None = None,
        gt: str = "road",
        names: Iterable[str] | str | Path | None = None,
        transform: Callable[[Sample], Sample] | None = None,
        on_error: str = "raise",
        plausible_median_m: tuple[float, float] | None = KITTI_PLAUSIBLE_MEDIAN_M,
        max_saturated_fraction: float | None = MAX_SATURATED_FRACTION,
        saturated: str = "invalid",
    ) -> None:
        super().__init__([], transform=transform, on_error=on_error)
        check_saturated(saturated)
        plausible_median_m, max_saturated_fraction = check_unit_settings(plausible_median_m, max_saturated_fraction)
        if split not in KITTI_SPLITS:
            raise ValueError(f"split must be one of {KITTI_SPLITS}, got {split!r}")
        if gt not in _GT_CATEGORIES:
            raise ValueError(f"gt must be 'road' or 'lane', got {gt!r}")
        if categories is None:
            categories = _GT_CATEGORIES[gt] if split == "training" else KITTI_CATEGORIES
        if isinstance(categories, str):
            categories = (categories,)
        categories = tuple(categories)
        if split == "training" and gt == "lane" and set(categories) - {"um"}:
            raise ValueError(f"lane ground truth exists for category 'um' only, got categories={categories}")
        self.root = Path(root)
        self.split = split
        self.gt = gt
        self.categories = categories
        self.plausible_median_m = plausible_median_m
        self.max_saturated_fraction = max_saturated_fraction
        self.saturated = saturated
        self.labelled = split == "training"

        require_dir(self.root, "KITTI data_road root")
        split_dir = require_dir(self.root / split, f"KITTI {split!r} split")
        folders = {"image_2": "colour image", "calib": "calibration", "depth_u16": "depth"}
        if self.labelled:
            folders["gt_image_2"] = "ground-truth"
        for folder, what in folders.items():
            require_dir(split_dir / folder, f"{what} ({folder})")

        images = sorted((split_dir / "image_2").glob("*.png"))
        images = [p for p in images if _split_name(p.stem)[0] in categories]
        names = resolve_names(names)
        check_known_names(names, (p.stem for p in images), f"{split_dir / 'image_2'} (categories {categories})")
        if names is not None:
            wanted = set(names)
            images = [p for p in images if p.stem in wanted]
        frames = [kitti_frame_files(split_dir, rgb.stem, gt if self.labelled else None) for rgb in images]
        self.frames = order_by_names([f for f in frames if self._complete(f, "ground truth")], names)
        if not self.frames:
            raise DataError(
                f"no usable frame of categories {categories} (PNG files in image_2/)", split_dir / "image_2"
            )

    def load_frame(self, frame: FrameFiles) -> Sample:
        rgb = read_file(read_rgb, frame.rgb, "colour image")
        raw = read_file(lambda p: read_single_channel(p, np.uint16, "depth map"), frame.depth, "16-bit depth PNG")
        depth = decode_depth_u16(raw, saturated_invalid=self.saturated == "invalid")
        sizes = {frame.rgb: rgb.shape[:2], frame.depth: depth.shape[:2]}
        label = None
        if frame.label is not None:
            gt = read_file(read_kitti_gt, frame.label, "ground-truth image")
            sizes[frame.label] = gt.shape[:2]
            label = decode_kitti_gt(gt)
        check_sizes(sizes)
        check_depth_u16(raw, depth, frame.depth, self.plausible_median_m, self.max_saturated_fraction)
        try:
            k = camera_matrix_from_calib(frame.calib)
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(
                f"cannot read P2 from the calibration file ({type(exc).__name__}: {exc})", frame.calib
            ) from exc
        k = sample_camera_matrix(k, frame.calib, "P2")
        return to_sample(rgb, depth, k, frame.name, label, calib_path=str(frame.calib))

    def __repr__(self) -> str:
        return (
            f"KittiRoad(root={str(self.root)!r}, split={self.split!r}, categories={self.categories}, gt={self.gt!r}, "
            f"saturated={self.saturated!r}, {len(self)} frames, on_error={self.on_error!r})"
        )


def write_kitti_frame(
    root: str | Path,
    name: str,
    rgb: np.ndarray,
    depth_m: np.ndarray,
    camera_matrix: np.ndarray,
    label: np.ndarray | None = None,
    split: str = "training",
    gt: str = "road",
) -> None:
    """Write one frame in the ``data_road`` layout :class:`KittiRoad` reads (for converted or synthetic data).

    Args:
        root: the ``data_road`` folder (created as needed).
        name: frame name ``<category>_<index>``, e.g. ``"um_000000"``.
        rgb: ``(H, W, 3)`` RGB, uint8 or floats in ``[0, 1]``.
        depth_m: ``(H, W)`` depth in metres (0 = invalid), written as 16-bit millimetres.
        camera_matrix: ``(3, 3)`` intrinsics, written as ``P2 = [K | 0]`` (other matrices: identity / zero).
        label: optional ``(H, W)`` label in ``{0, 1, 255}``, written as ``gt_image_2/<cat>_<gt>_<index>.png``.
        split: ``"training"`` or ``"testing"``.
        gt: ``"road"`` or ``"lane"``.
    """
    if not _split_name(name)[0]:
        raise ValueError(f"name must look like '<category>_<index>' (e.g. 'um_000000'), got {name!r}")
    files = kitti_frame_files(Path(root) / split, name, gt if label is not None else None)
    k = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
    p2 = np.concatenate([k, np.zeros((3, 1))], axis=1)
    eye34 = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)
    calib = {
        "P0": p2,
        "P1": p2,
        "P2": p2,
        "P3": p2,
        "R0_rect": np.eye(3),
        "Tr_velo_to_cam": eye34,
        "Tr_imu_to_velo": eye34,
    }
    write_rgb(files.rgb, rgb)
    write_depth_u16(files.depth, depth_m)
    write_kitti_calib(files.calib, calib)
    if files.label is not None:
        write_rgb(files.label, encode_kitti_gt(label))
