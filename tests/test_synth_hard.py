"""The generator's hard cases (issue 14): cambered roads whose normals stay exact, tree crowns and foliage
that shade the road, wet and dark asphalt, worn markings; and the distribution ``docs/synthetic.md`` states."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sne_kornia.synth import generate_frame, kitti_intrinsics
from sne_kornia.synth.appearance import albedo, canopy_shade, shade
from sne_kornia.synth.camera import Camera
from sne_kornia.synth.geometry import PRIM_LEFT_SIDE, PRIM_RIGHT_SIDE, ROAD_PRIMS, Hits, raycast, shadowed
from sne_kornia.synth.scene import Ball, Canopy, Road, Scene, SemanticClass, Side, sample_scene

SIZE = (96, 320)


def _scenes(n: int, size=(48, 160)) -> list[Scene]:
    return [sample_scene(np.random.default_rng((77, i)), size) for i in range(n)]


def test_ground_normals_are_perpendicular_to_the_surface():
    # Horizontal neighbours on one ground piece: the chord between their hit points lies in the surface.
    for seed in range(5):
        scene = generate_frame(seed, SIZE, dtype=np.float64)["scene"]
        hits = raycast(scene, dtype=np.float64)
        ground = np.isin(hits.prim, (*ROAD_PRIMS, PRIM_LEFT_SIDE, PRIM_RIGHT_SIDE))
        same = ground[:, :-1] & (hits.prim[:, :-1] == hits.prim[:, 1:])
        chord = hits.points[:, :, 1:] - hits.points[:, :, :-1]
        cos = (chord * hits.normals[:, :, :-1]).sum(axis=0) / np.linalg.norm(chord, axis=0).clip(1e-9)
        assert same.sum() > 1000
        assert np.abs(cos[same]).max() < 2e-3, seed


def test_camber_tilts_the_road_against_the_sidewalk():
    cam = Camera(kitti_intrinsics(SIZE), SIZE, height=1.65, pitch=np.radians(3))
    walk = Side(True, 0.15, 3.0)
    road = Road(8.0, 0.0, 0.0, 0.0, 0.0, walk, walk, camber=(0.02, -0.02))
    hits = raycast(Scene(cam, road), dtype=np.float64)
    n, s = hits.normals, hits.lateral
    on_road = hits.semantic == SemanticClass.ROAD
    left, right = on_road & (s < -0.5), on_road & (s > 0.5)
    sidewalk = hits.semantic == SemanticClass.SIDEWALK
    assert left.any() and right.any() and sidewalk.any()
    # A crown: each half leans 2 % towards its own edge; the sidewalks are level.
    np.testing.assert_allclose(n[0][left], -0.02 / np.sqrt(1 + 0.02**2), atol=1e-9)
    np.testing.assert_allclose(n[0][right], 0.02 / np.sqrt(1 + 0.02**2), atol=1e-9)
    np.testing.assert_allclose(n[1][sidewalk], 1.0, atol=1e-12)
    # The curb's foot is the road edge, 8 cm below the crown; the sidewalk top 15 cm above that foot.
    edge = hits.semantic == SemanticClass.CURB
    assert edge.any()
    assert hits.points[1][edge].min() == pytest.approx(-0.08, abs=5e-3)
    np.testing.assert_allclose(hits.points[1][sidewalk], -0.08 + 0.15, atol=1e-9)


def test_ball_intersection_and_tree_shadow_on_the_road():
    ball = Ball((0.0, 5.0, 10.0), 2.0)
    t, n = ball.intersect(np.zeros(3), np.array([0.0, 0.5, 1.0]).reshape(3, 1) / np.sqrt(1.25))
    point = t[0] * np.array([0.0, 0.5, 1.0]) / np.sqrt(1.25)
    assert np.linalg.norm(point - np.array([0.0, 5.0, 10.0])) == pytest.approx(2.0)
    np.testing.assert_allclose(n[:, 0], (point - np.array([0.0, 5.0, 10.0])) / 2.0, atol=1e-12)
    assert np.isinf(ball.intersect(np.zeros(3), np.array([[1.0], [0.0], [0.0]]), with_normals=False)).all()

    cam = Camera(kitti_intrinsics(SIZE), SIZE, height=1.65, pitch=np.radians(5))
    road = Road(8.0, 0.0, 0.0, 0.0, 0.0, Side(False), Side(False))
    crown = Canopy(0.0, 6.0, 12.0, 2.0, SemanticClass.VEGETATION, (0.1, 0.2, 0.05))
    scene = Scene(cam, road, canopies=[crown])
    hits = raycast(scene, dtype=np.float64)
    mask = shadowed(scene, hits, np.array([0.0, 1.0, 0.0]), hits.semantic == SemanticClass.ROAD)
    r = np.hypot(hits.points[0], hits.points[2] - 12.0)
    on_road = hits.semantic == SemanticClass.ROAD
    assert mask[on_road & (r < 1.9)].all() and (on_road & (r < 1.9)).any()
    assert not mask[on_road & (r > 2.1)].any()


def _flat_hits(size=(64, 64), extent=40.0) -> Hits:
    h, w = size
    z, x = np.meshgrid(np.linspace(0, extent, h), np.linspace(-extent / 2, extent / 2, w), indexing="ij")
    points = np.stack([x, np.zeros_like(x), z]).astype(np.float32)
    normals = np.zeros_like(points)
    normals[1] = 1.0
    prim = np.zeros(size, np.int16)
    sem = np.full(size, SemanticClass.ROAD, np.uint8)
    return Hits(z.astype(np.float32), prim, sem, points, normals, x.astype(np.float32))


def test_canopy_shade_covers_about_its_share_and_spares_what_is_above_it():
    from sne_kornia.synth.appearance import periodic_noise

    blobs = periodic_noise(np.random.default_rng(0), beta=3.0)
    hits = _flat_hits((128, 128), extent=200.0)
    light = np.array([0.3, 0.8, 0.52]) / np.linalg.norm([0.3, 0.8, 0.52])
    for cover in (0.25, 0.6):
        shaded = canopy_shade(hits, light, cover, 7.0, blobs)
        assert 0.0 <= shaded.min() and shaded.max() <= 1.0
        assert abs(float(shaded.mean()) - cover) < 0.12, cover
    hits.points[1][:] = 8.0  # above the foliage: no shade
    assert not canopy_shade(hits, light, 0.5, 7.0, blobs).any()


def _road_values(scene: Scene, rows: slice) -> np.ndarray:
    hits = raycast(scene)
    rgb = shade(scene, hits, np.random.default_rng(0))
    return rgb[rows][hits.semantic[rows] == SemanticClass.ROAD].mean(axis=-1)


def test_wet_and_dark_asphalt():
    scene = sample_scene(np.random.default_rng(3), SIZE, condition="day")
    near = slice(SIZE[0] - 12, SIZE[0])  # the road in front of the car
    dry = dataclasses.replace(scene.lighting, wetness=0.0, puddles=False, canopy=0.0)
    base = _road_values(dataclasses.replace(scene, lighting=dry), near)
    # Damp (no mirror term yet): darker. Soaked: it mirrors the sky, which fills in its shadows and texture.
    damp = _road_values(dataclasses.replace(scene, lighting=dataclasses.replace(dry, wetness=0.25)), near)
    assert damp.mean() < 0.95 * base.mean()
    soaked = _road_values(dataclasses.replace(scene, lighting=dataclasses.replace(dry, wetness=0.9)), near)
    spread = lambda v: np.percentile(v, 90) - np.percentile(v, 10)  # noqa: E731
    assert spread(soaked) < 0.6 * spread(base)
    dark = dataclasses.replace(scene.materials, road=np.full(3, 0.05), patches=0.0)
    light = dataclasses.replace(scene.materials, road=np.full(3, 0.3), patches=0.0)
    dark_mean = _road_values(dataclasses.replace(scene, lighting=dry, materials=dark), near).mean()
    assert dark_mean < 0.7 * _road_values(dataclasses.replace(scene, lighting=dry, materials=light), near).mean()


def test_worn_and_missing_markings():
    cam = Camera(kitti_intrinsics((120, 400)), (120, 400), height=1.65, pitch=np.radians(8))
    road = Road(8.0, 0.0, 0.0, 0.0, 0.0, Side(False), Side(False))
    base = sample_scene(np.random.default_rng(5), (120, 400), condition="day")
    mat = dataclasses.replace(base.materials, centre_line=True, edge_lines=False, patches=0.0, texture=0.1)

    def centre_line_albedo(**kw) -> float:
        scene = Scene(cam, road, lighting=base.lighting, materials=dataclasses.replace(mat, **kw))
        hits = raycast(scene)
        alb, _, _ = albedo(scene, hits, np.random.default_rng(1))
        line = (np.abs(hits.lateral) < 0.05) & (np.mod(hits.points[2], 9.0) < 3.0) & (hits.semantic == 1)
        assert line.sum() > 20
        return float(alb[line].mean())

    crisp = centre_line_albedo(marking_wear=0.0, dash_missing=0.0)
    worn = centre_line_albedo(marking_wear=0.9, dash_missing=0.0)
    gone = centre_line_albedo(marking_wear=0.0, dash_missing=1.0)
    assert crisp > worn > gone
    assert gone == pytest.approx(float(np.mean(mat.road)), rel=0.15)  # plain asphalt where the dashes were


def test_distribution_matches_the_documented_probabilities():
    scenes = _scenes(300)
    share = lambda pred: np.mean([pred(s) for s in scenes])  # noqa: E731
    # 300 draws: 3 sigma of a share near 0.5 is 0.087.
    assert abs(share(lambda s: s.materials.sidewalk_like_road) - 0.7) < 0.09
    assert abs(share(lambda s: s.materials.dark_asphalt) - 0.3) < 0.09
    assert abs(share(lambda s: s.road.camber[0] == -s.road.camber[1] != 0) - 0.7) < 0.09
    assert abs(share(lambda s: s.materials.marking_wear > 0) - 0.6) < 0.09
    assert abs(share(lambda s: s.lighting.canopy > 0) - 0.35) < 0.09
    assert abs(share(lambda s: len(s.canopies) > 0) - (1 - 0.65**2)) < 0.09
    for s in scenes:
        assert max(abs(g) for g in s.road.camber) <= 0.03
        for side in (s.road.left, s.road.right):
            assert not side.sidewalk or 0.10 <= side.curb_height <= 0.20
        assert all(c.cls == SemanticClass.VEGETATION for c in s.canopies)
    sunny = [s for s in scenes if s.lighting.condition == "day"]
    assert min(np.degrees(np.arcsin(s.lighting.sun_dir[1])) for s in sunny) >= 12.0 - 1e-9
