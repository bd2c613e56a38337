"""One synthetic frame: scene sampling, ray casting, shading and the depth sensor, from one seed."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sne_kornia.synth.appearance import shade
from sne_kornia.synth.geometry import raycast
from sne_kornia.synth.lighting import Conditions, condition_weights
from sne_kornia.synth.scene import CONDITIONS, SemanticClass, sample_scene
from sne_kornia.synth.sensor import DENSIFY_MODES, lidar_scan, simulate_depth

Seed = int | Sequence[int]


def _check_dtype(dtype: Any) -> type:
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dt}")
    return dt.type


def generate_frame(
    seed: Seed,
    size: tuple[int, int] = (375, 1242),
    *,
    condition: str | None = None,
    conditions: Conditions | None = None,
    lidar: bool = False,
    densify: str = "box",
    max_range: float = 65.0,
    noise_k: float | None = None,
    hole_fraction: float | None = None,
    scan: bool = False,
    scan_noise: float = 0.02,
    dtype: Any = np.float32,
) -> dict[str, Any]:
    """Render one road frame with exact ground truth.

    Args:
        seed: an int or a sequence of ints (e.g. ``(dataset_seed, index)``) for :func:`numpy.random.default_rng`;
            the frame is a pure function of it (and of the other arguments).
        size: image ``(H, W)``; KITTI's is ``(375, 1242)``. Intrinsics are KITTI's scaled to it.
        condition: force ``"day"``, ``"sunset"``, ``"night"``, ``"fog"`` or ``"rain"``; ``None``: drawn from the
            seed among ``conditions``.
        conditions: the conditions the frame is drawn under: ``None`` (all, day most often), names (their
            default weights renormalised) or ``{name: weight}``; see
            :func:`~sne_kornia.synth.lighting.condition_weights`. Not together with ``condition``.
        lidar: simulate a sparse LiDAR scan densified with ``densify`` instead of a stereo-like dense map.
        densify: ``"box"``, ``"nearest"``, ``"inpaint"`` or ``"none"`` (only used with ``lidar``).
        max_range: the sensor returns nothing beyond this depth (m).
        noise_k: depth noise ``sigma = noise_k * z^2`` (1/m); ``None`` draws it in ``[3e-4, 1e-3]``.
        hole_fraction: share of blob-shaped holes; ``None`` draws it in ``[0, 0.06]``.
        scan: also return the raw LiDAR scan (:func:`~sne_kornia.synth.sensor.lidar_scan`, HDL-64E-like) as
            ``scan``; drawn after everything else, so the other outputs do not change with it.
        scan_noise: range noise sigma of the scan in metres.
        dtype: float dtype of the geometry and depth maps (``np.float32`` or ``np.float64``).

    Returns:
        A dict with
        ``rgb`` ``(H, W, 3)`` float32 in ``[0, 1]``;
        ``depth`` ``(H, W)`` sensor depth in metres, ``0`` invalid;
        ``depth_gt`` ``(H, W)`` exact depth, ``0`` on sky;
        ``normals_gt`` ``(3, H, W)`` unit camera-frame normals (x right, y down, z forward) facing the camera,
        ``0`` on sky;
        ``label`` ``(H, W)`` uint8, ``1`` on visible drivable road (markings included), else ``0``;
        ``semantic`` ``(H, W)`` uint8 :class:`~sne_kornia.synth.scene.SemanticClass`;
        ``K`` ``(3, 3)``; ``calib`` (KITTI road calib dict, see :meth:`Camera.kitti_calib`);
        ``condition`` (str) and ``scene`` (the sampled :class:`~sne_kornia.synth.scene.Scene`); with ``scan``,
        ``scan`` ``(N, 4)`` float32 Velodyne-frame ``x, y, z, reflectance`` (``calib``'s ``Tr_velo_to_cam``,
        ``R0_rect`` and ``P2`` project it into the image).

    Example:
        >>> f = generate_frame(0, (48, 160))
        >>> f["rgb"].shape, f["normals_gt"].shape, sorted(set(np.unique(f["label"]).tolist()) - {0, 1})
        ((48, 160, 3), (3, 48, 160), [])
    """
    if len(size) != 2:
        raise ValueError(f"size must be (H, W), got {size!r}")
    if condition is not None and condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {', '.join(CONDITIONS)} or None, got {condition!r}")
    weights = None if conditions is None else condition_weights(conditions)
    if densify not in DENSIFY_MODES:
        raise ValueError(f"densify must be one of {DENSIFY_MODES}, got {densify!r}")
    if max_range <= 0:
        raise ValueError(f"max_range must be > 0 metres, got {max_range}")
    dt = _check_dtype(dtype)
    rng = np.random.default_rng(seed)
    scene = sample_scene(rng, size, condition, weights)
    # Sensor settings are drawn even when given, so the rest of the frame does not depend on them.
    k_draw, holes_draw = float(rng.uniform(3e-4, 1e-3)), float(rng.uniform(0.0, 0.06))
    rays = scene.camera.rays(dt)
    hits = raycast(scene, rays, dt)
    rgb = shade(scene, hits, rng, rays)
    depth = simulate_depth(
        hits.depth,
        rng,
        noise_k=k_draw if noise_k is None else float(noise_k),
        hole_fraction=holes_draw if hole_fraction is None else float(hole_fraction),
        max_range=max_range,
        lidar=lidar,
        camera_matrix=scene.camera.K,
        densify_mode=densify,
    )
    R = scene.camera.R_world_from_cam.astype(dt)
    normals_cam = np.einsum("ji,jhw->ihw", R, hits.normals)  # R^T n
    out = {
        "rgb": rgb,
        "depth": depth,
        "depth_gt": hits.depth,
        "normals_gt": normals_cam.astype(dt),
        "label": (hits.semantic == SemanticClass.ROAD).astype(np.uint8),
        "semantic": hits.semantic,
        "K": scene.camera.K.copy(),
        "calib": scene.camera.kitti_calib(),
        "condition": scene.lighting.condition,
        "scene": scene,
    }
    if scan:
        calib = out["calib"]
        out["scan"] = lidar_scan(
            hits.depth, normals_cam, scene.camera.K, calib["Tr_velo_to_cam"], rng, range_noise=float(scan_noise)
        )
    return out
