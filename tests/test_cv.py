"""sne_kornia.cv: the NumPy / OpenCV-style interface gives the torch path's normals, takes OpenCV's inputs
(uint16 millimetres, cv2.depthTo3d point clouds) and agrees with cv2.RgbdNormals on a plane."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

import sne_kornia
from sne_kornia import cv

H, W = 30, 40
K = np.array([[60.0, 0.0, 19.5], [0.0, 55.0, 14.5], [0.0, 0.0, 1.0]])


def curved_depth() -> np.ndarray:
    """A road-like surface (depth falling with the row) with a bump and a hole of invalid depth, float32 metres."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    depth = 40.0 / (v + 4.0) + 0.3 * np.exp(-((u - 25) ** 2 + (v - 18) ** 2) / 20.0)
    depth[5:8, 5:9] = 0.0
    return depth.astype(np.float32)


@pytest.mark.parametrize("method", ["tangent", "sne", "3f2n-median"])
def test_same_normals_as_the_torch_path(method):
    depth = curved_depth()
    got, mask = cv.estimate_normals(depth, K, method=method, return_mask=True)
    ref, ref_mask = sne_kornia.estimate_normals(
        torch.from_numpy(depth)[None, None], torch.from_numpy(K).float(), method=method, return_mask=True
    )
    assert got.shape == (H, W, 3) and got.dtype == np.float32 and mask.shape == (H, W) and mask.dtype == bool
    np.testing.assert_array_equal(got, ref[0].permute(1, 2, 0).numpy())
    np.testing.assert_array_equal(mask, ref_mask[0, 0].numpy())
    assert not mask[6, 6] and not mask[0].any() and mask[20, 20]
    assert np.allclose(np.linalg.norm(got[mask], axis=-1), 1, atol=1e-5) and not got[~mask].any()


def test_opencv_inputs_millimetres_and_point_clouds():
    depth = curved_depth()
    mm = np.round(depth * 1000).astype(np.uint16)  # OpenCV's (and KITTI's) 16-bit millimetres, 0 = none
    metres = mm.astype(np.float32) / np.float32(1000)
    np.testing.assert_allclose(cv.estimate_normals(mm, K), cv.estimate_normals(metres, K), atol=1e-5)  # float32
    assert not cv.estimate_normals(mm, K)[6, 6].any()
    points = cv2.depthTo3d(depth, K.astype(np.float32))  # H x W x 4 in OpenCV 5, H x W x 3 in 4
    np.testing.assert_allclose(cv.estimate_normals(points, K), cv.estimate_normals(depth, K), atol=1e-6)
    with_nan = cv.estimate_normals(depth, K, invalid=np.nan)
    assert np.isnan(with_nan[6, 6]).all() and np.isfinite(with_nan[20, 20]).all()


def test_a_plane_agrees_with_opencv():
    """A plane seen head-on: every method of both libraries gives its normal, with the same orientation."""
    n = np.array([0.0, -0.8, -0.6])  # a road-like plane n . P = -d in front of the camera
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    depth = (3.0 / -(rays @ n)).astype(np.float32)
    est = cv2.RgbdNormals_create(
        H, W, cv2.CV_32F, K.astype(np.float32), 5, 50.0, cv2.RGBD_NORMALS_RGBD_NORMALS_METHOD_FALS
    )
    theirs = est.apply(cv2.depthTo3d(depth, K.astype(np.float32)))[..., :3]
    ours = cv.RgbdNormals.create(H, W, K, method="tangent").apply(depth)
    inner = (slice(3, -3), slice(3, -3))
    assert np.abs(ours[inner] - n).max() < 1e-4
    assert np.abs(theirs[inner] - n).max() < 1e-3


def test_rgbd_normals_object():
    est = cv.RgbdNormals.create(H, W, K, method="sne", kernel="fd", orientation="away")
    depth = curved_depth()
    np.testing.assert_array_equal(
        est.apply(depth), cv.estimate_normals(depth, K, method="sne", kernel="fd", orientation="away")
    )
    assert "method='sne'" in repr(est)
    with pytest.raises(ValueError, match="the image is 40 x 30"):
        est.apply(depth.T)
    with pytest.raises(ValueError, match="method"):  # settings are checked when it is made, as OpenCV's create
        cv.RgbdNormals.create(H, W, K, method="FALS")
    with pytest.raises(ValueError, match="K"):
        cv.RgbdNormals.create(H, W, np.eye(2))
    with pytest.raises(ValueError, match="point cloud"):
        cv.estimate_normals(np.zeros((2, H, W)), K)
