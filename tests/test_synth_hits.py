"""The compiled passes of the ray caster (synth._hits) against the NumPy primitives and the update they replace:
the same hits, ids and normals bit for bit, in float32 and float64, for turned and axis-aligned boxes, capped and
open, upright and tilted cylinders, crowns (balls), with and without the farther-than filter; and the shadow
tests (synth._shadow_hits) against geometry.shadowed's NumPy path, pixel for pixel."""

from __future__ import annotations

import numpy as np
import pytest

from sne_kornia.normals.primitives import Box, Cylinder
from sne_kornia.synth._hits import ball_hits, box_hits, cylinder_hits
from sne_kornia.synth._shadow_hits import shadow_hits
from sne_kornia.synth.camera import Camera, kitti_intrinsics
from sne_kornia.synth.geometry import T_MIN
from sne_kornia.synth.scene import Ball


def _reference(shape, o, d, rect, t_best, prim, normals, pid, farther):
    # What raycast did before: Box.intersect on the rectangle (or its farther pixels), then the nearest-hit update.
    r0, r1, c0, c1 = rect
    sub_t = t_best[r0:r1, c0:c1]
    if farther is not None:
        rows, cols = np.nonzero(sub_t > farther)
        t, normal = shape.intersect(o, d[:, r0 + rows, c0 + cols], t_min=T_MIN)
        closer = t < sub_t[rows, cols]
        rr, cc = rows[closer], cols[closer]
        sub_t[rr, cc] = t[closer]
        prim[r0 + rr, c0 + cc] = pid
        normals[:, r0 + rr, c0 + cc] = normal[:, closer]
        return
    t, normal = shape.intersect(o, d[:, r0:r1, c0:c1], t_min=T_MIN)
    closer = t < sub_t
    np.copyto(sub_t, t, where=closer)
    np.copyto(prim[r0:r1, c0:c1], np.int16(pid), where=closer)
    np.copyto(normals[:, r0:r1, c0:c1], normal, where=closer[None])


def _boxes(rng):
    yield Box((1.5, 1.0, 12.0), (1.8, 1.5, 4.2))  # axis-aligned: coefficients 0 and 1 skipped
    for _ in range(6):
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = float(np.cos(yaw)), float(np.sin(yaw))
        centre = (float(rng.uniform(-6, 6)), float(rng.uniform(0.0, 2.0)), float(rng.uniform(4, 40)))
        size = tuple(float(v) for v in rng.uniform(0.5, 8.0, 3))
        yield Box(centre, size, rotation=((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c)))
    yield Box((0.0, 1.65, 0.3), (4.0, 3.0, 4.0))  # the camera inside: exits only (t_near < t_min)


def _cylinders(rng):
    yield Cylinder((2.0, 0.0, 10.0), (0.0, 1.0, 0.0), 0.15, 6.0, capped=False)  # a pole
    yield Cylinder((-3.0, 4.5, 14.0), (0.0, -1.0, 0.0), 0.4, 4.5)  # a trunk, axis down, capped
    for _ in range(4):
        axis = tuple(float(v) for v in rng.normal(size=3))
        base = (float(rng.uniform(-4, 4)), float(rng.uniform(-1.0, 2.0)), float(rng.uniform(5, 30)))
        yield Cylinder(
            base, axis, float(rng.uniform(0.2, 2.0)), float(rng.uniform(0.5, 5.0)), capped=bool(rng.integers(2))
        )
    yield Cylinder((0.0, -1.0, 0.0), (0.0, 1.0, 0.0), 3.0, 5.0)  # around the camera


def _balls(rng):
    for _ in range(4):
        centre = (float(rng.uniform(-5, 5)), float(rng.uniform(2.0, 6.0)), float(rng.uniform(6, 40)))
        yield Ball(centre, float(rng.uniform(0.8, 3.5)))
    yield Ball((0.0, 1.65, 1.0), 2.0)  # around the camera: exits only


def _shapes(rng):
    yield from ((box, box_hits) for box in _boxes(rng))
    yield from ((cyl, cylinder_hits) for cyl in _cylinders(rng))
    yield from ((ball, ball_hits) for ball in _balls(rng))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("filtered", [False, True])
def test_compiled_hits_equal_the_numpy_path_bit_for_bit(dtype, filtered):
    rng = np.random.default_rng(7)
    cam = Camera(kitti_intrinsics((60, 200)), (60, 200))
    d = cam.rays(dtype)
    o = cam.origin.astype(dtype)
    won = 0
    for k, (shape, compiled) in enumerate(_shapes(rng)):
        start = rng.uniform(3.0, 60.0, d.shape[1:]).astype(dtype)  # earlier hits at random depths
        bufs = [(start.copy(), np.full(start.shape, -1, np.int16), np.zeros(d.shape, dtype)) for _ in range(2)]
        rect = (
            int(rng.integers(0, 20)),
            int(rng.integers(40, 61)),
            int(rng.integers(0, 80)),
            int(rng.integers(120, 201)),
        )
        farther = float(rng.uniform(5.0, 30.0)) if filtered else None
        _reference(shape, o, d, rect, *bufs[0], 6 + k, farther)
        compiled(shape, o, d, rect, *bufs[1], 6 + k, T_MIN, farther)
        for ref, got in zip(bufs[0], bufs[1]):
            assert np.array_equal(ref.view(np.uint8), got.view(np.uint8)), (k, shape)
        won += bool((bufs[1][1] == 6 + k).any())
    assert won >= 14, "most shapes must win pixels for the test to mean anything"


def test_outside_the_rectangle_nothing_changes():
    cam = Camera(kitti_intrinsics((40, 120)), (40, 120))
    d = cam.rays(np.float32)
    t_best = np.full(d.shape[1:], 300.0, np.float32)
    prim = np.full(d.shape[1:], -1, np.int16)
    normals = np.zeros(d.shape, np.float32)
    box_hits(
        Box((0.0, 1.0, 10.0), (8.0, 4.0, 2.0)),
        cam.origin.astype(np.float32),
        d,
        (5, 30, 10, 100),
        t_best,
        prim,
        normals,
        9,
        T_MIN,
    )
    outside = np.ones(prim.shape, bool)
    outside[5:30, 10:100] = False
    assert (prim[outside] == -1).all() and (t_best[outside] == 300.0).all() and (normals[:, outside] == 0).all()
    assert (prim[5:30, 10:100] == 9).any()


def _shadow_reference(shape, ls, origins, candidates, out, rect, lo, hi, light):
    # geometry.shadowed's NumPy path for one occluder.
    r0, r1, c0, c1 = rect
    la, lb, lcv = ls[0, r0:r1, c0:c1], ls[1, r0:r1, c0:c1], ls[2, r0:r1, c0:c1]
    cand = candidates[r0:r1, c0:c1] & ~out[r0:r1, c0:c1]
    cand &= (la >= lo[0]) & (la <= hi[0]) & (lb >= lo[1]) & (lb <= hi[1]) & (lcv <= hi[2])
    t = shape.intersect(origins[:, r0:r1, c0:c1][:, cand], light, t_min=T_MIN, with_normals=False)
    sub = np.zeros(cand.shape, dtype=bool)
    sub[cand] = np.isfinite(t)
    out[r0:r1, c0:c1] |= sub


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_shadow_tests_equal_the_numpy_path(dtype):
    rng = np.random.default_rng(11)
    h, w = 48, 160
    light = np.array([0.3, 0.8, -0.5])
    light = (light / np.linalg.norm(light)).astype(dtype)
    shaded = 0
    for k, (shape, _) in enumerate(_shapes(rng)):
        # Surface points on the ground around and under the shape, a little above it (as the shadow origins are).
        corners = shape.corners()
        lo_xyz, hi_xyz = corners.min(axis=0) - 4.0, corners.max(axis=0) + 4.0
        origins = np.stack(
            [
                rng.uniform(lo_xyz[0], hi_xyz[0], (h, w)),
                rng.uniform(-0.5, max(lo_xyz[1] + 4.0, 0.0), (h, w)),
                rng.uniform(lo_xyz[2], hi_xyz[2], (h, w)),
            ]
        ).astype(dtype)
        ls = rng.normal(size=(3, h, w)).astype(dtype)  # light-space coordinates: only the bounds test reads them
        lo, hi = [-1.5, -1.5, -9.0], [1.5, 1.5, 1.0]
        candidates = rng.random((h, w)) < 0.8
        outs = [rng.random((h, w)) < 0.1 for _ in range(2)]
        outs[1][:] = outs[0]
        rect = (
            int(rng.integers(0, 10)),
            int(rng.integers(30, 49)),
            int(rng.integers(0, 40)),
            int(rng.integers(100, 161)),
        )
        before = outs[0].copy()
        _shadow_reference(shape, ls, origins, candidates, outs[0], rect, lo, hi, light)
        shadow_hits(shape, ls, origins, candidates, outs[1], rect, lo, hi, light, T_MIN)
        assert np.array_equal(outs[0], outs[1]), (k, shape)
        shaded += int((outs[1] & ~before).sum() > 0)
    assert shaded >= 12, "most occluders must shade pixels for the test to mean anything"


def test_warm_up_compiles_every_kernel_for_the_generators_dtype():
    # What the workers' fork server runs once (synth._worker): afterwards no kernel has to compile or load.
    from sne_kornia.synth import _ground_hits, _hits, _shadow_hits, _tone

    _hits.warm_up(np.float32)
    kernels = (_hits._kernel, _hits._cylinder_kernel, _hits._ball_kernel)
    kernels += (_shadow_hits._box_kernel, _shadow_hits._cylinder_kernel, _shadow_hits._ball_kernel)
    kernels += (_ground_hits._kernel, _ground_hits._surface_kernel, _tone._kernel)
    for kernel in kernels:
        assert any(str(sig[0]).startswith("array(float32") for sig in kernel.signatures), kernel


def test_an_object_of_another_shape_is_refused_naming_it():
    # Every object shape is cast by a compiled pass; a shape without one is refused, not cast some other way.
    import dataclasses

    from sne_kornia.synth.geometry import raycast, shadowed
    from sne_kornia.synth.scene import sample_scene

    class Cone(Box):
        pass

    class Odd:
        def __init__(self, obj):
            self.obj = obj
            self.shape = Cone(obj.shape.center, obj.shape.size)

        def corners(self):
            return self.obj.corners()

    scene = sample_scene(np.random.default_rng(0), (48, 160), condition="day")
    assert scene.boxes
    odd = dataclasses.replace(scene, boxes=[Odd(scene.boxes[0]), *scene.boxes[1:]])
    with pytest.raises(TypeError, match="Box, Cylinder, Ball; got Cone"):
        raycast(odd)
    hits = raycast(scene)
    with pytest.raises(TypeError, match="got Cone"):
        shadowed(odd, hits, np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5]), hits.prim >= 0)
