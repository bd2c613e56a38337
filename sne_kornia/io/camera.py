"""The one check of a camera matrix, for numpy arrays (files, data sets) and torch tensors (the SNE, networks).

A camera matrix here is a pinhole intrinsics matrix in pixels (0-based pixel centres)::

    K = [[fx,  s, cx],
         [ 0, fy, cy],
         [ 0,  0,  1]]     finite, fx > 0, fy > 0

The zeros and the one are compared with ``numpy.allclose``'s default tolerance (``1e-8 + 1e-5 |expected|``), so
a matrix parsed from a text file passes. The skew ``s`` is allowed unless ``zero_skew=True`` (the SNE assumes
``s = 0``). Every reader of a calibration file and every data set validates its matrix here, and says where the
matrix came from in the error.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from torch import Tensor

__all__ = ["PINHOLE_FORM", "check_camera_matrix", "check_values", "host_values"]

PINHOLE_FORM = "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0"
_ATOL, _RTOL = 1e-8, 1e-5  # numpy.allclose's defaults


def _is_tensor(x: Any) -> bool:
    # Without torch imported nothing is a tensor: files and NumPy arrays are checked without importing it (the
    # generator's worker processes never do).
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def _is_tracing() -> bool:
    # Value checks need the numbers on the host; a traced / compiled / exported graph has none to look at.
    import torch

    return bool(torch.jit.is_tracing() or torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export())


def host_values(k: Tensor) -> np.ndarray:
    """A tensor's values as a float64 numpy array (exact for every float dtype), for checks on the host.

    Checking a few matrices on the host costs one copy (one device synchronisation on a GPU); the same checks as
    tensor ops were some thirty operator calls and five synchronisations per call of the SNE.
    """
    import torch

    return k.detach().to("cpu", torch.float64).numpy()


def _value_problem(k: np.ndarray, zero_skew: bool) -> str | None:
    """What is wrong with the values of ``k`` (numpy ``(3, 3)`` or ``(B, 3, 3)``; tensors are copied to the host
    first, :func:`host_values`), or ``None``."""
    if not bool(np.isfinite(k).all()):
        return "must be finite"
    if not bool(((k[..., 0, 0] > 0) & (k[..., 1, 1] > 0)).all()):
        return "needs fx, fy > 0 (K[0, 0] and K[1, 1]; a zero makes it singular)"
    zeros = (abs(k[..., 1, 0]) <= _ATOL) & (abs(k[..., 2, 0]) <= _ATOL) & (abs(k[..., 2, 1]) <= _ATOL)
    if not bool((zeros & (abs(k[..., 2, 2] - 1) <= _ATOL + _RTOL)).all()):
        return f"must be a pinhole matrix {PINHOLE_FORM}"
    if zero_skew and not bool((k[..., 0, 1] == 0).all()):
        return "must have zero skew (K[0, 1] == 0); skewed cameras are not supported here"
    return None


def check_camera_matrix(
    camera_matrix: Any,
    name: str = "camera_matrix",
    *,
    batch: int | None = None,
    zero_skew: bool = False,
    with_values: bool = True,
) -> Any:
    """Validate a pinhole camera matrix (see the module docstring) and return it.

    Args:
        camera_matrix: a tensor ``(3, 3)`` or ``(B, 3, 3)`` of a floating dtype, or anything else numpy reads as a
            ``(3, 3)`` array (an array, nested lists).
        name: what the matrix is and where it came from, first in every error message, e.g. ``"camera_matrix"``
            or ``"camera matrix from calib/um_000000.txt (P2)"``.
        batch: tensors only: the batch size the matrix must fit (``B`` must be 1 or ``batch``).
        zero_skew: also require ``K[0, 1] == 0``.
        with_values: tensors only: False checks shape and dtype only (the caller checks :func:`host_values` itself).

    Returns:
        A tensor is returned as it is (same shape, dtype and device); anything else as a ``float64`` numpy array
        ``(3, 3)``. A tensor's values are not checked while it is traced or compiled.

    Raises:
        ValueError: wrong shape (for tensors kornia's ``ShapeError``, a ``ValueError``), batch size or values;
            the message names ``name`` and the expected form. TypeError: a tensor that is not floating point.

    Example:
        >>> check_camera_matrix([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]).dtype
        dtype('float64')
        >>> check_camera_matrix([[0.0, 0, 320], [0, 500, 240], [0, 0, 1]], "K from k.txt")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: K from k.txt needs fx, fy > 0 (K[0, 0] and K[1, 1]; a zero makes it singular), got [[0.0, ...
    """
    if _is_tensor(camera_matrix):
        from kornia.core.check import KORNIA_CHECK_SHAPE

        k = camera_matrix
        shape_msg = f"{name} must be a (3, 3), (1, 3, 3) or (B, 3, 3) tensor, a pinhole matrix {PINHOLE_FORM}"
        KORNIA_CHECK_SHAPE(k[None] if k.dim() == 2 else k, ["B", "3", "3"], msg=shape_msg)
        if not k.is_floating_point():
            raise TypeError(f"{name} must be a floating point tensor, got {k.dtype}")
        if batch is not None and k.dim() == 3 and k.shape[0] not in (1, batch):
            raise ValueError(f"{name} batch size must be 1 or {batch}, got {k.shape[0]}")
        if _is_tracing() or not with_values:
            return camera_matrix
        values = host_values(k)
    else:
        try:
            k = np.asarray(camera_matrix, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a numeric 3x3 matrix {PINHOLE_FORM}: {exc}") from exc
        if k.shape != (3, 3):
            raise ValueError(f"{name} must be 3x3, a pinhole matrix {PINHOLE_FORM}; got shape {k.shape}")
        values = k
    check_values(values, name, zero_skew)
    return camera_matrix if _is_tensor(camera_matrix) else k


def check_values(values: np.ndarray, name: str = "camera_matrix", zero_skew: bool = False) -> None:
    """The value rules of :func:`check_camera_matrix` on a float numpy array ``(3, 3)`` or ``(B, 3, 3)`` (e.g.
    :func:`host_values` of a tensor already checked for shape and dtype); raises ``ValueError`` naming ``name``."""
    problem = _value_problem(values, zero_skew)
    if problem is not None:
        raise ValueError(f"{name} {problem}, got {values.tolist()}")
