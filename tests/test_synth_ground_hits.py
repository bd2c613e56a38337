"""The compiled ground pass (synth._ground_hits) against the NumPy formulation it replaced (kept here as the
reference): first hits of every ground piece, their regions and the nearest-hit update, bit for bit, on random
roads (crowned, one-sided and flat, curving, sloping, crests and sags, with and without sidewalks), float32 and
float64, and the camera-below-a-piece error; the compiled depth / points / lateral offset / ground and curb normals
(surface_geometry) against raycast's NumPy code for them."""

from __future__ import annotations

import numpy as np
import pytest

from sne_kornia.synth._ground_hits import ground_hits, surface_geometry
from sne_kornia.synth.camera import Camera, kitti_intrinsics
from sne_kornia.synth.geometry import T_MIN, ground_pieces
from sne_kornia.synth.scene import Road, Side


def _surface_t(road, height, level, g, d, shared):
    # The NumPy code of geometry.surface_t before the compiled pass.
    dx, dy, dz = d
    c = height - level + g * road.x0
    dz2, b0 = shared
    a_coef = 0.5 * g * road.curvature - road.vcurve
    a = a_coef * dz2
    b = b0 - g * dx if g else b0
    with np.errstate(all="ignore"):
        disc = b * b - (4.0 * c) * a
        sq = np.sqrt(disc)
        q = -0.5 * (b + np.copysign(sq, b))
        t = np.where(b < 0, c / q, q / a if a_coef < 0 else np.inf)
        t = np.where(t > T_MIN, t, np.inf)
    return t.astype(d.dtype, copy=False)


def _reference(road, height, pieces, d, b0, band, t_best, prim):
    db = d[:, band]
    tb, pb = t_best[band], prim[band]
    half = 0.5 * road.width
    shared = (db[2] * db[2], b0[band])
    for pid, level, g, region in pieces:
        t = _surface_t(road, height, level, g, db, shared)
        with np.errstate(invalid="ignore"):
            s = t * db[0] - road.centre(t * db[2])
        if region == "road":
            inside = np.abs(s) <= half
        elif region == "road_left":
            inside = (s < 0) & (s >= -half)
        elif region == "road_right":
            inside = (s >= 0) & (s <= half)
        else:
            inside = s < -half if region == "left" else s > half
        t = np.where(inside, t, np.inf)
        closer = t < tb
        np.copyto(tb, t, where=closer)
        np.copyto(pb, np.int16(pid), where=closer)


def _roads(rng):
    for k in range(12):
        g = float(rng.uniform(0.005, 0.03))
        camber = ((g, -g), (g, g), (0.0, 0.0))[k % 3]
        sides = [Side(True, float(rng.uniform(0.08, 0.2)), 2.0) if rng.random() < 0.6 else Side(False) for _ in "lr"]
        yield Road(
            width=float(rng.uniform(5.0, 12.0)),
            x0=float(rng.uniform(-2.0, 2.0)),
            curvature=float(rng.uniform(-0.01, 0.01)),
            slope=float(rng.uniform(-0.05, 0.05)),
            vcurve=float(rng.uniform(-0.002, 0.002)) if k % 4 else 0.0,
            left=sides[0],
            right=sides[1],
            camber=camber,
        )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_ground_hits_equal_the_numpy_formulation_bit_for_bit(dtype):
    rng = np.random.default_rng(3)
    size = (60, 200)
    seen = set()
    for road in _roads(rng):
        cam = Camera(kitti_intrinsics(size), size, pitch=float(rng.uniform(-0.05, 0.1)))
        d = cam.rays(dtype)
        b0 = d[1] - road.slope * d[2]
        band = slice(int(rng.integers(0, 20)), size[0])
        pieces = ground_pieces(road)
        bufs = [(np.full(size, 300.0, dtype), np.full(size, -1, np.int16)) for _ in range(2)]
        _reference(road, cam.height, pieces, d, b0, band, *bufs[0])
        ground_hits(road, cam.height, pieces, d, b0, band, *bufs[1], T_MIN)
        for ref, got in zip(bufs[0], bufs[1]):
            assert np.array_equal(ref.view(np.uint8), got.view(np.uint8)), road
        seen |= set(np.unique(bufs[1][1]).tolist())
    assert {0, 1, 2, 5} <= seen, f"every kind of piece must win pixels somewhere, saw {sorted(seen)}"


def test_a_camera_below_a_piece_is_refused():
    road = Road(8.0, 0.0, 0.0, 0.0, 0.0, Side(True, 2.0, 2.0), Side(False))
    d = Camera(kitti_intrinsics((8, 16)), (8, 16)).rays(np.float32)
    pieces = [(1, 3.0, 0.0, "left")]
    with pytest.raises(ValueError, match="the camera must be above the surface"):
        ground_hits(
            road, 1.65, pieces, d, d[1], slice(0, 8), np.ones((8, 16), np.float32), np.zeros((8, 16), np.int16), T_MIN
        )


def _surface_reference(road, prim, t_best, o, d, n, band):
    # raycast's NumPy code after the hits, before the compiled pass (depth, points, lateral, _scene_normals).
    sky = prim == -1
    depth = np.where(sky, 0.0, t_best).astype(d.dtype)
    p = o[:, None, None] + depth * d
    lateral = p[0] - road.centre(p[2])
    pb, nb, qb = prim[band], n[:, band], p[:, band]
    ground = ((pb >= 0) & (pb <= 2)) | (pb == 5)
    g_left, g_right = road.camber
    g = np.where(pb == 0, g_right, np.where(pb == 5, g_left, 0.0)).astype(p.dtype)
    gz = (-2.0 * road.vcurve) * qb[2] - road.slope + road.curvature * g * qb[2]
    inv = 1.0 / np.sqrt(1.0 + g * g + gz * gz)
    nb[0] = np.where(ground, -g * inv, nb[0])
    nb[1] = np.where(ground, inv, nb[1])
    nb[2] = np.where(ground, gz * inv, nb[2])
    curb = (prim == 3) | (prim == 4)
    if curb.any():
        cz = -road.curvature * p[2][curb]
        inv = 1.0 / np.sqrt(1.0 + cz * cz)
        nx, nz = inv, cz * inv
        sign = np.where(nx * d[0][curb] + nz * d[2][curb] > 0, -1.0, 1.0)
        n[0][curb] = sign * nx
        n[1][curb] = 0.0
        n[2][curb] = sign * nz
    return depth, p, lateral


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_surface_geometry_equals_the_numpy_formulation_bit_for_bit(dtype):
    rng = np.random.default_rng(5)
    size = (40, 120)
    for road in _roads(rng):
        cam = Camera(kitti_intrinsics(size), size)
        d = cam.rays(dtype)
        o = cam.origin.astype(dtype)
        prim = rng.choice(np.array([-1, 0, 1, 2, 3, 4, 5, 6, 7], np.int16), size=size)
        t_best = rng.uniform(2.0, 80.0, size).astype(dtype)
        normals = rng.normal(size=(3, *size)).astype(dtype)  # the objects' normals, to be kept
        band = slice(int(rng.integers(0, 15)), int(rng.integers(25, 41)))
        expected_n = normals.copy()
        expected = _surface_reference(road, prim, t_best, o, d, expected_n, band)
        got = surface_geometry(road, d, t_best, prim, o, normals, band)
        for ref, out in zip((*expected, expected_n), (*got, normals)):
            assert ref.dtype == out.dtype and np.array_equal(ref.view(np.uint8), out.view(np.uint8)), road
