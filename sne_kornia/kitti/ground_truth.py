"""KITTI road ground truth (``gt_image_2``): the devkit's colour encoding, in one place.

A pixel is *road* where the BLUE channel is set and *valid* (counted) where the RED channel is set; the rest is
ignored. As labels: road = 1, valid non-road = 0, ignored = :data:`~sne_kornia.labels.IGNORE_INDEX` (255); as
colours: magenta ``(255, 0, 255)``, red ``(255, 0, 0)`` and black.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sne_kornia.io import PathLike, read_image
from sne_kornia.labels import IGNORE_INDEX

__all__ = ["GT_ENCODING", "kitti_gt_masks", "decode_kitti_gt", "encode_kitti_gt", "read_kitti_gt", "find_gt_dir"]


def kitti_gt_masks(gt_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(road, valid)`` bool masks ``(H, W)`` of a ground-truth image ``(H, W, 3)`` in RGB order.

    Example:
        >>> road, valid = kitti_gt_masks(np.array([[[255, 0, 255], [255, 0, 0], [0, 0, 0]]], np.uint8))
        >>> road.tolist(), valid.tolist()
        ([[True, False, False]], [[True, True, False]])
    """
    if gt_rgb.ndim != 3 or gt_rgb.shape[2] != 3:
        raise ValueError(f"gt_rgb must be (H, W, 3) in RGB order, got shape {gt_rgb.shape}")
    return gt_rgb[..., 2] > 0, gt_rgb[..., 0] > 0


def decode_kitti_gt(gt_rgb: np.ndarray) -> np.ndarray:
    """KITTI road ground truth ``(H, W, 3)`` in RGB order -> label ``(H, W)`` int64 in ``{0, 1, 255}``.

    Road where the blue channel is set, valid where the red channel is set (KITTI devkit), the rest ignored.

    Example:
        >>> gt = np.zeros((1, 3, 3), np.uint8); gt[0, 0] = (255, 0, 255); gt[0, 1] = (255, 0, 0)
        >>> decode_kitti_gt(gt).tolist()
        [[1, 0, 255]]
    """
    road, valid = kitti_gt_masks(gt_rgb)
    return np.where(valid, road.astype(np.int64), np.int64(IGNORE_INDEX))


# The colour of each uint8 label value, and the values that have one (0, 1, IGNORE_INDEX): table look-ups are
# about 10x cheaper than comparisons and masked writes on a KITTI-size label, which the generator encodes per frame.
_COLOURS = np.zeros((1, 256, 3), np.uint8)
_COLOURS[0, 0] = (255, 0, 0)
_COLOURS[0, 1] = (255, 0, 255)
_INVALID = np.ones((1, 256), np.uint8)
_INVALID[0, [0, 1, IGNORE_INDEX]] = 0


def encode_kitti_gt(label: np.ndarray) -> np.ndarray:
    """Label ``(H, W)`` in ``{0, 1, 255}`` -> KITTI ground-truth colours ``(H, W, 3)`` uint8 RGB.

    Road = magenta ``(255, 0, 255)``, valid non-road = red ``(255, 0, 0)``, ignored = black; the inverse of
    :func:`decode_kitti_gt`.

    Example:
        >>> encode_kitti_gt(np.array([[1, 0, 255]], np.uint8)).tolist()
        [[[255, 0, 255], [255, 0, 0], [0, 0, 0]]]
    """
    label = np.asarray(label)
    if label.ndim != 2:
        raise ValueError(f"label must be (H, W), got shape {label.shape}")
    if label.dtype == np.uint8 and label.size:
        label = np.ascontiguousarray(label)
        invalid = cv2.LUT(label, _INVALID)
        if cv2.countNonZero(invalid):
            raise _bad_values(label[invalid.view(bool)])
        return cv2.LUT(cv2.merge([label, label, label]), _COLOURS)
    bad = ~np.isin(label, (0, 1, IGNORE_INDEX))
    if bad.any():
        raise _bad_values(label[bad])
    out = np.zeros(label.shape + (3,), np.uint8)
    out[label != IGNORE_INDEX, 0] = 255
    out[label == 1, 2] = 255
    return out


def _bad_values(values: np.ndarray) -> ValueError:
    return ValueError(f"label values must be 0, 1 or {IGNORE_INDEX}, got e.g. {np.unique(values)[:5].tolist()}")


GT_ENCODING = (
    "an 8-bit colour PNG in the KITTI devkit's encoding: road = magenta (255, 0, 255), valid non-road = red "
    "(255, 0, 0), ignored = black"
)
"""The expected form of a ground-truth file, as error messages state it."""


def read_kitti_gt(path: PathLike) -> np.ndarray:
    """A ground-truth file as ``uint8 (H, W, 3)`` in RGB order (an alpha channel is dropped).

    Raises:
        ValueError: naming the file, when it is not an 8-bit colour PNG. A single-channel (grey) file is refused
            rather than read as R = G = B (what the devkit's ``cv2.imread`` does): a grey value cannot say both
            *road* and *valid*, and that reading silently ignores every non-road pixel of a 0/255 mask. So is a
            colour file that is grey (R = G = B in every pixel, not all black; e.g. a grey + alpha PNG): the
            devkit's colours always differ there. Convert a label ``(H, W)`` in ``{0, 1, 255}`` with
            :func:`encode_kitti_gt`.
    """
    img = read_image(path)
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        raise ValueError(
            f"ground truth {path} is a single-channel (grey, {img.dtype}) image; expected {GT_ENCODING}. A grey "
            "mask is ambiguous (0/1? 0/255?): convert a label in {0, 1, 255} with sne_kornia.kitti.encode_kitti_gt"
        )
    if img.dtype != np.uint8 or img.shape[2] not in (3, 4):
        raise ValueError(
            f"ground truth {path} must be {GT_ENCODING}; got dtype {img.dtype} with {img.shape[2]} channels"
        )
    rgb = np.ascontiguousarray(img[..., 2::-1])  # BGR(A) -> RGB
    if rgb.any() and (rgb[..., 0] == rgb[..., 1]).all() and (rgb[..., 1] == rgb[..., 2]).all():
        # a grey image stored with colour channels (a grey + alpha PNG decodes so): the same ambiguity
        raise ValueError(
            f"ground truth {path} is grey (R = G = B in every pixel); expected {GT_ENCODING}. Convert a label in "
            "{0, 1, 255} with sne_kornia.kitti.encode_kitti_gt"
        )
    return rgb


def find_gt_dir(root: PathLike) -> Path:
    """``gt_image_2`` under ``root`` (a ``data_road`` folder, its ``training/`` folder, or ``gt_image_2`` itself)."""
    r = Path(root)
    for cand in (r / "training" / "gt_image_2", r / "gt_image_2", r):
        if cand.is_dir() and cand.name == "gt_image_2":
            return cand
    raise FileNotFoundError(
        f"no gt_image_2 folder at {r}; pass the data_road folder, its training/ folder or gt_image_2 itself"
    )
