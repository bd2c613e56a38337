"""Tests of the procedural road-scene generator (sne_kornia.synth) and the ``synth`` CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sne_kornia.synth import CONDITIONS, SemanticClass, generate_dataset, generate_frame, kitti_intrinsics
from sne_kornia.synth.camera import Camera
from sne_kornia.synth.geometry import ROAD_PRIMS, raycast, shadowed
from sne_kornia.synth.scene import Box, Road, Scene, Side
from sne_kornia.synth.sensor import densify, simulate_depth

SIZE = (96, 320)
KEYS = ("rgb", "depth", "depth_gt", "normals_gt", "label", "semantic", "K")


@pytest.fixture(scope="module")
def frames() -> list[dict]:
    return [generate_frame(s, SIZE, dtype=np.float64) for s in range(6)]


def _road_frame_points(frame: dict) -> tuple[np.ndarray, np.ndarray]:
    """Back-project ``depth_gt`` with K and the calib's Tr_cam_to_road: road-frame (x, y down, z) points."""
    h, w = frame["depth"].shape
    v, u = np.mgrid[0:h, 0:w]
    pix = np.stack([u, v, np.ones_like(u)]).reshape(3, -1).astype(np.float64)
    p_cam = np.linalg.solve(frame["K"], pix) * frame["depth_gt"].reshape(1, -1)
    T = frame["calib"]["Tr_cam_to_road"]
    p_road = T[:, :3] @ p_cam + T[:, 3:]
    return p_road.reshape(3, h, w), frame["depth_gt"] > 0


def _height_above_road(frame: dict) -> np.ndarray:
    """Height above the cambered road surface (its halves' planes extended sideways)."""
    p, _ = _road_frame_points(frame)
    road = frame["scene"].road
    s = p[0] - road.centre(p[2])
    return -p[1] - road.surface(s, p[2])  # road frame y points down


def _height_above_edge(frame: dict) -> np.ndarray:
    """Height above the nearer road edge (the foot of its curb), at the same Z."""
    p, _ = _road_frame_points(frame)
    road = frame["scene"].road
    s = p[0] - road.centre(p[2])
    edge = np.where(s < 0, road.edge_height(-1.0), road.edge_height(1.0))
    return -p[1] - road.ground(p[2]) - edge


def test_deterministic_per_seed():
    a, b, c = generate_frame(7, SIZE), generate_frame(7, SIZE), generate_frame(8, SIZE)
    for key in KEYS:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert not np.array_equal(a["rgb"], c["rgb"])
    assert not np.array_equal(a["depth_gt"], c["depth_gt"])


def test_shapes_dtypes_and_ranges(frames):
    f = frames[0]
    h, w = SIZE
    assert f["rgb"].shape == (h, w, 3) and f["rgb"].dtype == np.float32
    assert 0.0 <= f["rgb"].min() and f["rgb"].max() <= 1.0
    assert f["depth"].shape == f["depth_gt"].shape == (h, w)
    assert f["depth"].dtype == f["depth_gt"].dtype == np.float64
    assert f["normals_gt"].shape == (3, h, w)
    assert f["label"].dtype == np.uint8 and set(np.unique(f["label"])) <= {0, 1}
    np.testing.assert_allclose(f["K"], kitti_intrinsics(SIZE))
    assert f["calib"]["P2"].shape == (3, 4) and f["calib"]["Tr_cam_to_road"].shape == (3, 4)
    assert generate_frame(0, (48, 160))["depth_gt"].dtype == np.float32


def test_kitti_intrinsics_scaling():
    K = kitti_intrinsics((375, 1242))
    assert K[0, 0] == pytest.approx(721.5377) and K[0, 2] == pytest.approx(609.5593)
    K2 = kitti_intrinsics((188, 621))
    assert K2[0, 0] == pytest.approx(721.5377 / 2) and K2[1, 1] == pytest.approx(721.5377 * 188 / 375)


def test_label_is_visible_road_surface_only(frames):
    for f in frames:
        hits = raycast(f["scene"], dtype=np.float64)
        road = f["label"] == 1
        assert road.any()
        # Every label pixel is a hit of the road-level surface inside the road's edges; and vice versa.
        assert np.all(np.isin(hits.prim[road], ROAD_PRIMS))
        assert np.all(np.abs(hits.lateral[road]) <= 0.5 * f["scene"].road.width + 1e-9)
        np.testing.assert_array_equal(road, f["semantic"] == SemanticClass.ROAD)
        assert np.all(f["depth_gt"][road] > 0)
        # Nothing else is labelled: sidewalks, curbs, vehicles never are.
        for cls in (SemanticClass.SIDEWALK, SemanticClass.CURB, SemanticClass.VEHICLE, SemanticClass.SKY):
            assert not np.any(road & (f["semantic"] == cls))


def test_road_depth_matches_road_surface(frames):
    for f in frames:
        road = f["label"] == 1
        height = _height_above_road(f)
        # Back-projected through K and Tr_cam_to_road, road pixels lie on the analytic surface.
        assert np.abs(height[road]).max() < 1e-6


def test_occluded_road_is_not_labelled():
    # A car on the road: the road behind it is hidden and must not be labelled.
    cam = Camera(kitti_intrinsics(SIZE), SIZE, height=1.65)
    road = Road(8.0, 0.0, 0.0, 0.0, 0.0, Side(False), Side(False))
    car = Box(0.0, 15.0, 0.0, 1.8, 1.5, 4.5, 0.0, SemanticClass.VEHICLE, (0.5, 0.1, 0.1))
    hits = raycast(Scene(cam, road, [car]), dtype=np.float64)
    on_car = hits.semantic == SemanticClass.VEHICLE
    assert on_car.any()
    # The front face is at z = 15 - 2.25 exactly (camera depth = t).
    cols = slice(SIZE[1] // 2 - 2, SIZE[1] // 2 + 2)
    front = hits.depth[:, cols][on_car[:, cols]]
    np.testing.assert_allclose(front.min(), 15.0 - 2.25, atol=1e-9)
    # Above the car's roof line the road continues far behind it; below, the road in front of it.
    col = SIZE[1] // 2
    rows_car = np.flatnonzero(on_car[:, col])
    below = hits.depth[rows_car.max() + 1 :, col]
    assert np.all(below < 12.75 + 1e-9)


def test_curbs_and_sidewalks_are_raised():
    seen = 0
    for seed in range(40):
        f = generate_frame(seed, SIZE, dtype=np.float64)
        road = f["scene"].road
        walk = f["semantic"] == SemanticClass.SIDEWALK
        if walk.sum() < 20:
            continue
        height = _height_above_edge(f)
        levels = [s.curb_height for s in (road.left, road.right) if s.sidewalk]
        assert all(0.10 <= lv <= 0.20 for lv in levels)
        hw = height[walk]
        assert hw.min() >= 0.10 - 1e-6 and hw.max() <= 0.20 + 1e-6
        assert np.all(np.min(np.abs(hw[:, None] - np.array(levels)[None]), axis=1) < 1e-6)
        curb = f["semantic"] == SemanticClass.CURB
        if curb.any():
            hc = height[curb]
            assert hc.min() >= -1e-6 and hc.max() <= max(levels) + 1e-6
            # Curb faces are vertical: their camera-frame normals are about horizontal.
            R = f["calib"]["Tr_cam_to_road"][:, :3]
            n_road = np.einsum("ij,jk->ik", R, f["normals_gt"][:, curb])
            assert np.abs(n_road[1]).max() < 1e-6
        seen += 1
        if seen == 3:
            break
    assert seen == 3, "expected sidewalks in at least 3 of the first 40 frames"


def test_normals_are_unit_and_face_the_camera(frames):
    for f in frames:
        n = f["normals_gt"]
        hit = f["depth_gt"] > 0
        np.testing.assert_allclose(np.linalg.norm(n[:, hit], axis=0), 1.0, atol=1e-9)
        assert np.all(n[:, ~hit] == 0)
        p, _ = _road_frame_points(f)
        # Camera-frame points: depth * K^-1 [u v 1]; n . p < 0 means facing the camera.
        h, w = SIZE
        v, u = np.mgrid[0:h, 0:w]
        rays = np.linalg.solve(f["K"], np.stack([u, v, np.ones_like(u)]).reshape(3, -1)).reshape(3, h, w)
        assert np.all((n * rays).sum(axis=0)[hit] < 0)
        road = f["label"] == 1
        # The road's normal points up: negative y in the camera frame.
        assert np.all(n[1][road] < -0.9)


def test_float32_normals_are_unit():
    for seed in range(6):
        f = generate_frame(seed, SIZE)
        hit = f["depth_gt"] > 0
        np.testing.assert_allclose(np.linalg.norm(f["normals_gt"][:, hit], axis=0), 1.0, atol=1e-5)


def test_sensor_depth(frames):
    for f in frames:
        gt, d = f["depth_gt"], f["depth"]
        assert np.all(d[gt == 0] == 0)
        assert np.all(d[gt > 65.0] == 0)
        assert (d > 0).mean() > 0.3
    # Noise grows with distance (sigma = k z^2).
    rng = np.random.default_rng(0)
    gt = np.concatenate([np.full((50, 200), 5.0), np.full((50, 200), 40.0)])
    d = simulate_depth(gt, rng, noise_k=1e-3, hole_fraction=0.0)
    near, far = (d - gt)[10:40].std(), (d - gt)[60:90].std()
    assert 0.01 < near < 0.05 and 1.0 < far < 2.5


def test_lidar_sparsity_and_densify():
    size = (188, 621)
    f_lidar = generate_frame(2, size, lidar=True, densify="none")
    assert 0.0 < (f_lidar["depth"] > 0).mean() < 0.25
    f_dense = generate_frame(2, size, lidar=True, densify="box")
    assert (f_dense["depth"] > 0).mean() > 2 * (f_lidar["depth"] > 0).mean()
    # Densified depth stays close to the truth where it was filled (no smearing across the image).
    filled = (f_dense["depth"] > 0) & (f_lidar["depth"] == 0)
    rel = np.abs(f_dense["depth"][filled] - f_dense["depth_gt"][filled]) / f_dense["depth_gt"][filled]
    assert np.median(rel) < 0.05
    sparse = np.zeros((20, 30), np.float32)
    sparse[::5, ::4] = np.arange(1, 1 + sparse[::5, ::4].size, dtype=np.float32).reshape(4, -1)
    for mode in ("nearest", "box", "inpaint"):
        out = densify(sparse, mode)
        np.testing.assert_array_equal(out[sparse > 0], sparse[sparse > 0])
        assert (out > 0).all(), mode
    near = densify(sparse, "nearest")
    assert near[1, 1] == sparse[0, 0] and near[19, 29] == sparse[15, 28]
    with pytest.raises(ValueError, match="mode"):
        densify(sparse, "bilinear")


def test_conditions_render():
    means = {}
    for cond in CONDITIONS:
        f = generate_frame(3, (48, 160), condition=cond)
        assert f["condition"] == cond
        means[cond] = f["rgb"].mean()
    assert means["night"] < 0.5 * means["day"]


def test_hard_shadow_under_a_box():
    cam = Camera(kitti_intrinsics(SIZE), SIZE, height=1.65, pitch=np.radians(5))
    road = Road(8.0, 0.0, 0.0, 0.0, 0.0, Side(False), Side(False))
    roof = Box(0.0, 10.0, 3.0, 4.0, 0.2, 4.0, 0.0, SemanticClass.BUILDING, (0.5, 0.5, 0.5))
    scene = Scene(cam, road, [roof])
    hits = raycast(scene, dtype=np.float64)
    mask = shadowed(scene, hits, np.array([0.0, 1.0, 0.0]), hits.semantic == SemanticClass.ROAD)
    x, z = hits.points[0], hits.points[2]
    under = (hits.semantic == SemanticClass.ROAD) & (np.abs(x) < 1.9) & (np.abs(z - 10.0) < 1.9)
    outside = (hits.semantic == SemanticClass.ROAD) & ((np.abs(x) > 2.1) | (np.abs(z - 10.0) > 2.1))
    assert under.any() and mask[under].all()
    assert not mask[outside].any()


def test_bad_arguments():
    with pytest.raises(ValueError, match="size"):
        generate_frame(0, (4, 320))
    with pytest.raises(ValueError, match="condition"):
        generate_frame(0, SIZE, condition="snow")
    with pytest.raises(ValueError, match="dtype"):
        generate_frame(0, SIZE, dtype=np.int32)


def test_kitti_layout_round_trip(tmp_path):
    import sne_kornia.data.kitti as kitti

    out = generate_dataset(tmp_path / "ds", n=2, size=(48, 160), seed=5, n_test=1, progress=False)
    ds = kitti.KittiRoad(out, split="training")
    assert len(ds) == 2
    test = kitti.KittiRoad(out, split="testing")
    assert len(test) == 1 and "label" not in test[0]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 5 and meta["settings"]["size"] == [48, 160] and len(meta["frames"]) == 3
    for i in range(2):
        f = generate_frame((5, i), (48, 160))
        s = ds[i]
        assert s["name"] == f"um_{i:06d}"
        np.testing.assert_array_equal(np.asarray(s["label"]), f["label"].astype(np.int64))
        depth = np.asarray(s["depth"])[0]
        np.testing.assert_allclose(depth, f["depth"], atol=0.5e-3 + 1e-6)
        np.testing.assert_allclose(np.asarray(s["camera_matrix"]), f["K"], rtol=1e-6)
        rgb = np.asarray(s["rgb"]).transpose(1, 2, 0)
        np.testing.assert_allclose(rgb, f["rgb"], atol=0.5 / 255 + 1e-6)


def test_cli_writes_refuses_and_overwrites(tmp_path):
    from sne_kornia.cli import main

    out = tmp_path / "cli"
    args = ["synth", "--out", str(out), "--n", "3", "--size", "32x96", "--seed", "1"]
    assert main(args) == 0
    names = sorted(p.name for p in (out / "training" / "image_2").iterdir())
    assert names == ["um_000000.png", "um_000001.png", "um_000002.png"]
    first = (out / "training" / "depth_u16" / "um_000001.png").read_bytes()
    # Non-empty folder: refused, nothing touched.
    assert main(args) == 2
    assert (out / "training" / "depth_u16" / "um_000001.png").read_bytes() == first
    # Overwrite with fewer frames: stale frames of the previous run are removed, same seed -> same bytes.
    assert main(["synth", "--out", str(out), "--n", "2", "--size", "32x96", "--seed", "1", "--overwrite"]) == 0
    names = sorted(p.name for p in (out / "training" / "image_2").iterdir())
    assert names == ["um_000000.png", "um_000001.png"]
    assert (out / "training" / "depth_u16" / "um_000001.png").read_bytes() == first
    # A foreign file is never deleted.
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "notes.txt").write_text("mine")
    assert main(["synth", "--out", str(tmp_path / "user"), "--n", "1", "--size", "32x96", "--overwrite"]) == 0
    assert (tmp_path / "user" / "notes.txt").read_text() == "mine"
    assert main(["synth", "--out", str(tmp_path / "bad"), "--n", "0"]) == 2
    assert main(["synth", "--out", str(tmp_path / "bad"), "--max-range", "80"]) == 2
    assert not (tmp_path / "bad").exists()


def test_workers_give_identical_files(tmp_path):
    a = generate_dataset(tmp_path / "a", n=2, size=(32, 96), seed=3, progress=False)
    b = generate_dataset(tmp_path / "b", n=2, size=(32, 96), seed=3, workers=2, progress=False)
    for sub in ("image_2", "depth_u16", "calib", "gt_image_2"):
        for p in sorted((a / "training" / sub).iterdir()):
            assert p.read_bytes() == (b / "training" / sub / p.name).read_bytes(), p


@pytest.mark.parametrize("guarded", [False, True])
def test_a_script_without_a_main_guard_fails_instead_of_hanging(tmp_path, guarded):
    # Workers import the calling script again; unguarded, its call starts workers from workers, which fail as they
    # start. A multiprocessing.Pool replaced them for ever (the caller hung); the executor fails with the reason.
    import subprocess
    import sys

    body = f"generate_dataset({str(tmp_path / 'ds')!r}, n=2, size=(16, 48), workers=2, progress=False)"
    script = tmp_path / "make_data.py"
    script.write_text(
        "from sne_kornia.synth import generate_dataset\n"
        + (f'if __name__ == "__main__":\n    {body}\n' if guarded else f"{body}\n")
    )
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    if guarded:
        assert run.returncode == 0, run.stderr
        assert len(list((tmp_path / "ds" / "training" / "image_2").iterdir())) == 2
    else:
        assert run.returncode != 0
        assert "RuntimeError" in run.stderr and 'if __name__ == "__main__":' in run.stderr, run.stderr[-2000:]


def test_extras_are_written_and_readable(tmp_path):
    from sne_kornia.io import read_array, read_normals_u16

    out = generate_dataset(tmp_path / "ex", n=1, size=(32, 96), seed=2, extras=True, progress=False)
    f = generate_frame((2, 0), (32, 96))
    split = out / "training"
    np.testing.assert_array_equal(read_array(split / "depth_gt" / "um_000000.npy"), f["depth_gt"])
    n = read_normals_u16(split / "normals_gt" / "um_000000.png")
    n = n if n.shape[0] == 3 else np.moveaxis(n, -1, 0)
    hit = f["depth_gt"] > 0
    np.testing.assert_allclose(n[:, hit], f["normals_gt"][:, hit], atol=1e-4)
    import cv2

    sem = cv2.imread(str(split / "semantic" / "um_000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(sem, f["semantic"])


def test_cli_preview_sheet(tmp_path):
    from sne_kornia.cli import main

    out = tmp_path / "pv"
    assert main(["synth", "--out", str(out), "--n", "2", "--size", "32x96", "--preview", "--lidar"]) == 0
    import cv2

    sheet = cv2.imread(str(out / "preview.png"))
    assert sheet is not None and sheet.shape[0] > 50 and sheet.shape[1] > 200


def test_shadow_culling_matches_brute_force():
    from sne_kornia.synth.geometry import T_MIN

    checked = 0
    for seed in range(12):
        f = generate_frame(seed, SIZE, dtype=np.float64)
        scene = f["scene"]
        L = scene.lighting.sun_dir
        if L[1] <= 0.01:
            continue
        hits = raycast(scene, dtype=np.float64)
        cand = hits.prim >= 0
        fast = shadowed(scene, hits, L, cand)
        origins = (hits.points + 0.02 * hits.normals)[:, cand]
        brute = np.zeros(origins.shape[1], dtype=bool)
        for obj in scene.objects:
            brute |= np.isfinite(obj.shape.intersect(origins, L, t_min=T_MIN, with_normals=False))
        np.testing.assert_array_equal(fast[cand], brute)
        checked += 1
    assert checked >= 6


def test_generating_and_writing_imports_no_torch(tmp_path):
    # The workers import the generator and the writers only: without torch (about 2 s per process here) and kornia.
    import subprocess
    import sys

    code = f"""
import sys
from sne_kornia.synth.writer import generate_dataset
generate_dataset({str(tmp_path / "ds")!r}, n=2, n_test=1, size=(48, 160), lidar=True, scan=True, extras=True,
                 workers=1, progress=False)
print(",".join(m for m in ("torch", "kornia") if m in sys.modules))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"writing a data set imported {out.stdout.strip()}"
    assert len(list((tmp_path / "ds" / "training" / "image_2").iterdir())) == 2
