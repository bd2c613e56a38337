r"""A NumPy interface in OpenCV's style: normals of a depth image as an ``H x W x 3`` array, for OpenCV pipelines.

:func:`estimate_normals` is :func:`sne_kornia.estimate_normals` on NumPy arrays (one image, ``H x W`` in,
``H x W x 3`` float32 out), and :class:`RgbdNormals` mirrors ``cv2.RgbdNormals`` (``cv2.rgbd.RgbdNormals`` in
OpenCV 4's contrib): ``RgbdNormals.create(rows, cols, K, method=...)`` then ``.apply(depth or points)``.

Example:
    >>> import numpy as np
    >>> from sne_kornia import cv
    >>> K = np.array([[500.0, 0, 16], [0, 500.0, 12], [0, 0, 1]])
    >>> depth = np.full((24, 32), 5.0, np.float32)
    >>> normals = cv.estimate_normals(depth, K)
    >>> normals.shape, normals.dtype, normals[12, 16].tolist()
    ((24, 32, 3), dtype('float32'), [0.0, 0.0, -1.0])
    >>> est = cv.RgbdNormals.create(24, 32, K, method="tangent")
    >>> bool(np.array_equal(est.apply(depth), normals))
    True

Differences with OpenCV's ``RgbdNormals``:

- Methods: ours (``"tangent"``, the default and the most accurate here; ``"sne"``, the paper's;
  ``"3f2n-mean"``, ``"3f2n-median"``), not FALS / SRI / LINEMOD / CROSS_PRODUCT. On a plane every method of both
  libraries gives the plane's normal; elsewhere the values differ (docs/benchmarks.md compares them).
- Orientation: ``orientation="camera"`` (default) makes every normal face the camera, :math:`n \cdot P \le 0`
  with :math:`P` the pixel's 3D point. OpenCV flips normals to :math:`n_z \le 0` instead; the two agree
  wherever :math:`n \cdot P` and :math:`n_z` have the same sign (every surface seen head-on, e.g. a road in front
  of the camera) and differ at grazing views near the image border. ``"away"`` gives kornia's convention.
- Frame and units: the camera frame is OpenCV's (x right, y down, z forward; K with 0-based pixel centres).
  Depth is a float array in any unit (normals do not depend on it), or ``uint16`` in millimetres as OpenCV's
  ``depthTo3d`` reads it; a point cloud ``H x W x 3`` or ``x 4`` (``cv2.depthTo3d``'s) is used through its Z.
- Where there is no estimate (depth 0, NaN or inf nearby, and the image border: ``kernel_size // 2`` pixels,
  at least 1), the normal is ``0`` by default, ``NaN`` as OpenCV with ``invalid=np.nan``; the returned mask
  (``return_mask=True``) says which pixels have one.
- The output has 3 channels (OpenCV 5 returns 4, the last 0) and is float32 whatever the input dtype.
- It runs on a torch device (``device="cuda"``) as well as the CPU.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sne_kornia.io.camera import check_camera_matrix
from sne_kornia.normals.estimate import DEFAULT_KERNEL, DEFAULT_KERNEL_SIZE, DEFAULT_METHOD
from sne_kornia.normals.estimate import estimate_normals as _estimate

__all__ = ["RgbdNormals", "estimate_normals"]

_MM = 1e-3  # uint16 depth is millimetres (OpenCV's depthTo3d, KITTI's depth_u16)


def _depth_of(image: Any, what: str) -> np.ndarray:
    """The ``H x W`` depth of a depth image or a point cloud (its Z), as float32 or float64."""
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        arr = arr[..., 2]
    elif arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise ValueError(
            f"{what} must be a depth image H x W (or H x W x 1) or a point cloud H x W x 3 / H x W x 4, "
            f"got shape {arr.shape}"
        )
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) * np.float32(_MM)
    if arr.dtype not in (np.float32, np.float64):
        if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
            raise ValueError(f"{what} must hold real numbers (float, or uint16 millimetres), got dtype {arr.dtype}")
        arr = arr.astype(np.float32)
    return arr


def estimate_normals(
    depth: np.ndarray,
    K: np.ndarray,
    *,
    method: str = DEFAULT_METHOD,
    kernel: str = DEFAULT_KERNEL,
    kernel_size: int = DEFAULT_KERNEL_SIZE,
    input_type: str = "depth",
    orientation: str = "camera",
    invalid: float = 0.0,
    return_mask: bool = False,
    device: str | torch.device = "cpu",
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Unit surface normals of one depth image, as OpenCV code expects them.

    Args:
        depth: ``H x W`` float depth (any unit; 0, NaN, inf = none) or ``uint16`` millimetres; or a point cloud
            ``H x W x 3`` / ``H x W x 4`` (e.g. ``cv2.depthTo3d``'s), used through its Z channel. With
            ``input_type="disparity"``, a float disparity (or inverse depth) map.
        K: the ``3 x 3`` camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (0-based pixel centres).
        method, kernel, kernel_size, input_type, orientation: as :func:`sne_kornia.estimate_normals`.
        invalid: the value of the three channels where there is no estimate (``np.nan`` as OpenCV).
        return_mask: also return the ``H x W`` bool mask of pixels with an estimate.
        device: where the estimate runs (a torch device).

    Returns:
        ``H x W x 3`` float32 unit normals (x right, y down, z forward), and the mask with ``return_mask``.

    Raises:
        ValueError: a depth that is not one image, or a bad camera matrix or setting (the value is named).
    """
    z = _depth_of(depth, "depth")
    k = check_camera_matrix(K, "K")
    d = torch.from_numpy(np.ascontiguousarray(z))[None, None].to(device)
    with torch.inference_mode():
        normals, mask = _estimate(
            d,
            torch.as_tensor(k, dtype=d.dtype, device=d.device),
            method=method,
            kernel=kernel,
            kernel_size=kernel_size,
            input_type=input_type,
            orientation=orientation,
            return_mask=True,
        )
    out = normals[0].permute(1, 2, 0).to(torch.float32).cpu().numpy()
    valid = mask[0, 0].cpu().numpy()
    if invalid != 0.0 or np.isnan(invalid):
        out[~valid] = invalid
    return (out, valid) if return_mask else out


class RgbdNormals:
    """An estimator for images of one size and camera, as ``cv2.RgbdNormals`` (see the module docstring).

    Args:
        rows, cols: the image size the estimator takes.
        K: ``3 x 3`` camera matrix.
        method: ``"tangent"`` (default), ``"sne"``, ``"3f2n-mean"`` or ``"3f2n-median"``.
        kernel, kernel_size, orientation, invalid, device: as :func:`estimate_normals`.

    Example:
        >>> est = RgbdNormals.create(4, 5, np.diag([100.0, 100.0, 1.0]))
        >>> est.apply(np.ones((4, 5))).shape
        (4, 5, 3)
        >>> est.apply(np.ones((5, 4)))
        Traceback (most recent call last):
        ...
        ValueError: RgbdNormals.apply: the image is 5 x 4 (rows x cols), this estimator takes 4 x 5
    """

    def __init__(
        self,
        rows: int,
        cols: int,
        K: np.ndarray,
        method: str = DEFAULT_METHOD,
        *,
        kernel: str = DEFAULT_KERNEL,
        kernel_size: int = DEFAULT_KERNEL_SIZE,
        orientation: str = "camera",
        invalid: float = 0.0,
        device: str | torch.device = "cpu",
    ) -> None:
        if int(rows) < 1 or int(cols) < 1:
            raise ValueError(f"RgbdNormals: rows and cols must be >= 1, got {rows} x {cols}")
        self.rows, self.cols = int(rows), int(cols)
        self.K = check_camera_matrix(K, "RgbdNormals K")
        self.method, self.kernel, self.kernel_size = method, kernel, kernel_size
        self.orientation, self.invalid, self.device = orientation, invalid, device
        # Settings are checked now (as OpenCV's create does), not at the first image.
        self.apply(np.zeros((self.rows, self.cols), np.float32))

    @classmethod
    def create(cls, rows: int, cols: int, K: np.ndarray, method: str = DEFAULT_METHOD, **kwargs: Any) -> RgbdNormals:
        """``cv2.RgbdNormals_create(rows, cols, depth, K, window_size, diff_threshold, method)``'s counterpart:
        the keywords are :class:`RgbdNormals`'s (OpenCV's ``window_size`` is our ``kernel_size``)."""
        return cls(rows, cols, K, method, **kwargs)

    def apply(self, points_or_depth: np.ndarray) -> np.ndarray:
        """The ``rows x cols x 3`` float32 normals of a depth image or point cloud (see :func:`estimate_normals`)."""
        shape = np.shape(points_or_depth)[:2]
        if shape != (self.rows, self.cols):
            raise ValueError(
                f"RgbdNormals.apply: the image is {' x '.join(map(str, shape))} (rows x cols), this estimator "
                f"takes {self.rows} x {self.cols}"
            )
        return estimate_normals(
            points_or_depth,
            self.K,
            method=self.method,
            kernel=self.kernel,
            kernel_size=self.kernel_size,
            orientation=self.orientation,
            invalid=self.invalid,
            device=self.device,
        )

    def __repr__(self) -> str:
        return (
            f"RgbdNormals(rows={self.rows}, cols={self.cols}, method={self.method!r}, kernel={self.kernel!r}, "
            f"kernel_size={self.kernel_size}, orientation={self.orientation!r})"
        )
