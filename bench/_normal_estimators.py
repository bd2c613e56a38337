"""The normal estimators the benchmarks compare: ours (every method), kornia's, and OpenCV's ``RgbdNormals``.

Each is ``(B, 1, H, W)`` depth in metres, ``(B, 3, 3)`` K -> ``(B, 3, H, W)`` normals (zero where it gives none).
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import kornia
import numpy as np
import torch

from sne_kornia.normals.estimate import DEFAULT_KERNEL, DEFAULT_METHOD, estimate_normals

DEFAULT = f"ours: {DEFAULT_METHOD}, {DEFAULT_KERNEL} 3 (default)"
OPENCV_METHODS = ("LINEMOD", "SRI", "FALS", "CROSS_PRODUCT")
Estimator = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def ours(method: str = "sne", kernel: str = "fd", kernel_size: int = 3, official: bool = False) -> Estimator:
    def run(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        return estimate_normals(depth, K, method=method, kernel=kernel, kernel_size=kernel_size, official=official)

    return run


def kornia_normals(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    return kornia.geometry.depth.depth_to_normals(depth, K)


def opencv(method: str) -> Estimator:
    """cv2.RgbdNormals, one image at a time. LINEMOD works on the depth image itself and its ``diff_threshold``
    (default 50) is in the depth's unit, meant for millimetres, so it gets depth in mm; the other methods need
    the 4-channel point cloud of ``cv2.depthTo3d`` (metres). Output: unit normals facing the camera, NaN where
    undefined (mapped to zero = no estimate)."""
    flag = getattr(cv2, f"RGBD_NORMALS_RGBD_NORMALS_METHOD_{method}")
    cache: dict[tuple, cv2.RgbdNormals] = {}

    def run(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        out = []
        for b in range(depth.shape[0]):
            d = depth[b, 0].detach().cpu().numpy().astype(np.float32)
            k = K[min(b, K.shape[0] - 1)].detach().cpu().numpy().astype(np.float32)
            key = (d.shape, k.tobytes())
            if key not in cache:
                cache[key] = cv2.RgbdNormals_create(d.shape[0], d.shape[1], cv2.CV_32F, k, 5, 50.0, flag)
            est = cache[key]
            n = est.apply(d * 1000.0) if method == "LINEMOD" else est.apply(cv2.depthTo3d(d, k))
            out.append(torch.from_numpy(np.ascontiguousarray(n[..., :3].transpose(2, 0, 1))))
        return torch.nan_to_num(torch.stack(out), nan=0.0).to(depth.dtype)

    return run


def headline_estimators() -> dict[str, Estimator]:
    est = {
        DEFAULT: ours(DEFAULT_METHOD, DEFAULT_KERNEL),
        "ours: sne, fd 3 (the paper's SNE)": ours(),
        "ours: 3f2n-mean, fd 3": ours("3f2n-mean"),
        "ours: 3f2n-median, fd 3": ours("3f2n-median"),
        "ours: official=True (authors' SNE)": ours(official=True),
        "kornia depth_to_normals": kornia_normals,
    }
    est.update({f"OpenCV RgbdNormals {m}": opencv(m) for m in OPENCV_METHODS})
    return est


# ---------------------------------------------------------------------------------------------------------------
# accuracy
# ---------------------------------------------------------------------------------------------------------------
