"""Input checks of :func:`sne_kornia.normals.estimate.estimate_normals`: types, shapes and values, with the messages
users see. Shape errors raise kornia's :class:`~kornia.core.exceptions.ShapeError` (via ``KORNIA_CHECK_SHAPE``);
the camera matrix goes through the project's one check, :func:`sne_kornia.io.camera.check_camera_matrix`."""

from __future__ import annotations

import numpy as np
import torch
from kornia.core.check import KORNIA_CHECK_SHAPE
from torch import Tensor

from sne_kornia.io.camera import _is_tracing, check_values, host_values
from sne_kornia.io.camera import check_camera_matrix as check_pinhole

_NUMPY = {torch.float32: np.float32, torch.float64: np.float64}

__all__ = [
    "check_choice",
    "check_depth",
    "check_mask",
    "check_camera_matrix",
    "check_image_size",
    "camera_matrix_limit",
    "working_dtype",
]


def working_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype the normals of a depth map of ``dtype`` are computed in: float64 stays, the rest is float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def camera_matrix_limit(dtype: torch.dtype) -> float:
    """The largest ``|fx|, |fy|, |cx|, |cy|`` the normals take in the working dtype of ``dtype``:
    about ``finfo.max ** 0.25``, as a power of two (exact in the dtype):
    ``2 ** 32`` = 4.3e9 in float32, ``2 ** 256`` = 1.2e77 in float64.

    Why: the estimate squares products of an entry with an inverse-depth gradient (``(fx g_u)^2``); with both
    factors below this bound the squares stay finite. Past it, float32 gave a True mask with zero or NaN normals
    (fx = 1e25), so such a matrix is refused rather than answered with a mask that claims validity. Real
    cameras are many orders of magnitude below (fx of a few thousand pixels).
    """
    return 2.0**256 if working_dtype(dtype) == torch.float64 else 2.0**32


def check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def check_depth(depth: object, name: str = "depth") -> None:
    """A floating point ``(B, 1, H, W)`` tensor."""
    if not isinstance(depth, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape (B, 1, H, W), got {type(depth).__name__}")
    KORNIA_CHECK_SHAPE(depth, ["B", "1", "H", "W"], msg=f"{name} must have shape (B, 1, H, W)")
    if not depth.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor (float16/bfloat16/float32/float64), got {depth.dtype}")


def check_mask(mask: object, depth: Tensor) -> Tensor:
    """A bool tensor of the depth's shape; returns it on the depth's device."""
    if not isinstance(mask, Tensor):
        raise TypeError(f"mask must be a bool torch.Tensor of shape (B, 1, H, W), got {type(mask).__name__}")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask must be a bool tensor, got {mask.dtype}")
    if mask.shape != depth.shape:
        raise ValueError(f"mask must have the depth's shape {tuple(depth.shape)}, got {tuple(mask.shape)}")
    return mask.to(depth.device)


def check_camera_matrix(camera_matrix: object, batch: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """A pinhole ``camera_matrix`` tensor of shape (3, 3), (1, 3, 3) or (B, 3, 3) without skew, returned as
    (B', 3, 3): :func:`sne_kornia.io.camera.check_camera_matrix` (the project's one camera-matrix check; its value
    checks are skipped while tracing), for tensors only.

    The values are checked again as the normals use them: cast to the working dtype of ``dtype`` (a float64
    fx = 1e39 is inf in float32, a float64 fx = 1e-50 is 0), and within :func:`camera_matrix_limit`.

    Args:
        camera_matrix: the matrix.
        batch: the depth's batch size (the matrix has 1 or ``batch``).
        dtype: the depth's dtype. The default, float32, is the narrowest working dtype, so a matrix that passes
            it is safe for any depth; float64 depth may pass ``torch.float64`` for the wider range.

    Raises:
        TypeError: not a floating point tensor. ValueError: wrong shape, batch or values (named, with the bound).
    """
    if not isinstance(camera_matrix, Tensor):
        raise TypeError(
            f"camera_matrix must be a torch.Tensor of shape (B, 3, 3), (1, 3, 3) or (3, 3), "
            f"got {type(camera_matrix).__name__}"
        )
    if camera_matrix.dim() == 2:
        camera_matrix = camera_matrix[None]
    if camera_matrix.dim() == 3 and camera_matrix.shape[0] not in (1, batch):
        per_map = f", or one per depth map, ({batch}, 3, 3)" if batch > 1 else ""
        raise ValueError(
            f"camera_matrix holds {camera_matrix.shape[0]} matrices but depth has batch {batch}: give one matrix, "
            f"(3, 3) or (1, 3, 3){per_map}"
        )
    camera_matrix = check_pinhole(camera_matrix, "camera_matrix", batch=batch, zero_skew=True, with_values=False)
    if _is_tracing():
        return camera_matrix
    work = working_dtype(dtype)
    values = host_values(camera_matrix)  # float64; the checks run on the host (one copy, no tensor ops)
    check_values(values, "camera_matrix", zero_skew=True)
    if camera_matrix.dtype != work:
        with np.errstate(over="ignore", under="ignore"):  # inf / 0 after the cast is what this check is for
            cast = values.astype(_NUMPY[work]).astype(np.float64)
        check_values(cast, f"camera_matrix cast to {work} (the dtype the normals are computed in)", zero_skew=True)
        values = cast
    limit = camera_matrix_limit(work)
    if values.size and float(np.abs(values[..., :2, :]).max()) > limit:
        raise ValueError(
            f"camera_matrix entries fx, fy, cx, cy must be at most {limit:.3g} in magnitude for normals computed in "
            f"{work} (products with the depth gradient are squared), got {values.tolist()}"
        )
    return camera_matrix


def check_image_size(depth: Tensor, kernel_size: int) -> None:
    """Larger than the border the estimate needs on each side (``kernel_size // 2``, at least 1)."""
    pad = max(kernel_size // 2, 1)
    h, w = depth.shape[-2:]
    if h <= 2 * pad or w <= 2 * pad:
        raise ValueError(
            f"depth must be larger than {2 * pad}x{2 * pad} pixels for kernel_size {kernel_size}, got {h}x{w}"
        )
