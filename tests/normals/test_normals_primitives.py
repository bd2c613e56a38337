"""The shared ray-primitive intersections (normals.primitives): conventions the two ray casters rely on."""

from __future__ import annotations

import numpy as np
import pytest

from sne_kornia.normals.primitives import Box, Cylinder, Plane, Sphere, quadratic_roots, rotation_matrix

ORIGIN = np.zeros(3)


def _rays(*directions) -> np.ndarray:
    d = np.asarray(directions, dtype=np.float64).T  # (3, N)
    return d / np.linalg.norm(d, axis=0)


def test_plane_and_sphere_distances_and_normals() -> None:
    d = _rays((0, 0, 1), (0.6, 0, 0.8))
    t, n = Plane((0, 0, -2.0), 10.0).intersect(ORIGIN, d)  # z = 5, normal given unnormalised
    np.testing.assert_allclose(t, [5.0, 6.25])
    np.testing.assert_allclose(n, [[0, 0], [0, 0], [-1, -1]])
    t, n = Sphere((0, 0, 5), 1.0).intersect(ORIGIN, d)
    assert t[0] == pytest.approx(4.0) and np.isinf(t[1])
    np.testing.assert_allclose(n[:, 0], [0, 0, -1])  # outward, at the near side


def test_t_min_and_misses_are_inf() -> None:
    d = _rays((0, 0, 1), (0, 0, -1))
    t, _ = Plane((0, 0, -1), 3.0).intersect(ORIGIN, d)
    assert t[0] == 3.0 and np.isinf(t[1])  # behind the origin
    t, _ = Plane((0, 0, -1), 3.0).intersect(ORIGIN, d, t_min=3.5)
    assert np.isinf(t).all()


def test_box_yaw_equals_its_rotation_and_faces_the_ray() -> None:
    d = _rays((0.1, 0.05, 1), (-0.2, 0.1, 1), (0.5, 0.0, 1))
    by_yaw = Box((0.5, 0.2, 6.0), (2.0, 1.0, 3.0), yaw_deg=25.0)
    R = tuple(tuple(r) for r in rotation_matrix((0, 1, 0), 25.0).tolist())
    by_matrix = Box((0.5, 0.2, 6.0), (2.0, 1.0, 3.0), rotation=R)
    (t1, n1), (t2, n2) = by_yaw.intersect(ORIGIN, d), by_matrix.intersect(ORIGIN, d)
    assert np.array_equal(t1, t2) and np.array_equal(n1, n2)
    hit = np.isfinite(t1)
    assert hit.any()
    assert ((n1 * d).sum(0)[hit] < 0).all()  # the entry face faces the ray
    # The hit points lie on the face the normal names: |local coordinate| = half size on that axis.
    local = np.asarray(R).T @ (d[:, hit] * t1[hit] - np.array([[0.5], [0.2], [6.0]]))
    axis = np.abs(np.asarray(R).T @ n1[:, hit]).argmax(0)
    np.testing.assert_allclose(np.abs(local[axis, np.arange(axis.size)]), np.array([1.0, 0.5, 1.5])[axis])
    corners = by_yaw.corners()
    np.testing.assert_allclose(
        np.abs(np.asarray(R).T @ (corners.T - np.array([[0.5], [0.2], [6.0]]))),
        np.array([[1.0], [0.5], [1.5]]).repeat(8, 1),
    )


def test_float32_in_float32_out() -> None:
    d = _rays((0.05, 0.0, 1), (0.0, 0.02, 1)).astype(np.float32)
    o = ORIGIN.astype(np.float32)
    t, n = Box((0, 0, 5), (1, 1, 1)).intersect(o, d)
    assert t.dtype == n.dtype == np.float32
    t, n = Cylinder((0, 1, 6), (0, -1, 0), 0.5, 2.0).intersect(o, d)
    assert t.dtype == n.dtype == np.float32 and np.isfinite(t).all()


def test_cylinder_caps_and_open_tube() -> None:
    down = np.array([0.0, 1.0, 0.0])  # y down: from above the top, straight along the axis
    above = np.array([0.0, -5.0, 10.0])
    closed = Cylinder((0, 1, 10), (0, -1, 0), 0.5, 2.0)  # from y = 1 up to y = -1
    t, n = closed.intersect(above, down)
    assert t == pytest.approx(4.0) and np.allclose(n, [0, -1, 0])  # the top cap, facing up
    assert np.isinf(Cylinder((0, 1, 10), (0, -1, 0), 0.5, 2.0, capped=False).intersect(above, down)[0])
    # From inside, a closed cylinder shows its wall; the open tube only counts where a ray enters it.
    inside, sideways = np.array([0.0, 0.0, 10.0]), np.array([1.0, 0.0, 0.0])
    t, n = closed.intersect(inside, sideways)
    assert t == pytest.approx(0.5) and np.allclose(n, [1, 0, 0])
    assert np.isinf(Cylinder((0, 1, 10), (0, -1, 0), 0.5, 2.0, capped=False).intersect(inside, sideways)[0])


def test_origins_broadcast_like_shadow_rays() -> None:
    # Many origins, one direction (shadow rays) equals one origin per ray with the direction repeated.
    origins = np.stack([np.linspace(-1, 1, 7), np.full(7, 0.5), np.full(7, 0.0)])
    light = np.array([0.0, 0.0, 1.0])
    for prim in (Box((0, 0.5, 5), (1, 1, 1), yaw_deg=10.0), Cylinder((0.2, 2.0, 5), (0, -1, 0), 0.4, 4.0)):
        t_one = prim.intersect(origins, light, with_normals=False)
        t_many = prim.intersect(origins, np.repeat(light[:, None], 7, 1), with_normals=False)
        assert np.array_equal(t_one, t_many) and np.isfinite(t_one).any() and np.isinf(t_one).any()


def test_quadratic_roots() -> None:
    lo, hi = quadratic_roots(np.array([1.0, 1e-20, 1.0]), np.array([-3.0, 2.0, 0.0]), np.array([2.0, -4.0, 1.0]))
    assert (lo[0], hi[0]) == pytest.approx((1.0, 2.0))
    assert hi[1] == pytest.approx(2.0)  # nearly linear: the root of 2 t - 4 = 0, exact without cancellation
    assert np.isinf(lo[2]) and np.isinf(hi[2])  # no real root


def test_errors() -> None:
    with pytest.raises(ValueError, match="Plane.normal"):
        Plane((0, 0, 0), 1.0).intersect(ORIGIN, _rays((0, 0, 1)))
    with pytest.raises(ValueError, match="Box.rotation"):
        Box((0, 0, 5), (1, 1, 1), rotation=((1.0, 0.0), (0.0, 1.0))).intersect(ORIGIN, _rays((0, 0, 1)))
    with pytest.raises(ValueError, match="radius and height"):
        Cylinder((0, 0, 5), (0, 1, 0), 0.0, 1.0).intersect(ORIGIN, _rays((0, 0, 1)))


def test_box_yaw_without_torch_is_rotation_matrix_bit_for_bit() -> None:
    # Boxes build their yaw in NumPy (the generator's workers run without torch); the frames must not change.
    from sne_kornia.normals.primitives import _yaw

    angles = np.concatenate([np.random.default_rng(0).uniform(-360.0, 360.0, 2000), np.arange(-360.0, 361.0, 7.5)])
    for deg in angles.tolist():
        reference = rotation_matrix((0.0, 1.0, 0.0), deg).numpy()
        assert np.array_equal(_yaw(deg).view(np.uint64), reference.view(np.uint64)), deg
