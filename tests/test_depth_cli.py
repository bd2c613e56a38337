"""``sne-kornia depth lidar`` end to end on a tiny generated drive, and the generator's raw LiDAR scans."""

from __future__ import annotations

import numpy as np
import pytest

from sne_kornia.cli import main
from sne_kornia.depth import coverage_mask, project_points, read_frame_calib, read_velodyne_bin, write_raw_calib
from sne_kornia.io import read_array, read_depth_u16, read_kitti_calib
from sne_kornia.synth import generate_dataset, generate_frame

SIZE = (64, 208)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    generate_dataset(root, 2, size=SIZE, seed=3, extras=True, scan=True, progress=False)
    return root / "training"


def test_scan_does_not_change_the_other_outputs():
    plain = generate_frame(5, (48, 160))
    scanned = generate_frame(5, (48, 160), scan=True)
    for key in ("rgb", "depth", "depth_gt", "normals_gt", "label", "semantic"):
        np.testing.assert_array_equal(plain[key], scanned[key], err_msg=key)
    assert "scan" not in plain and scanned["scan"].dtype == np.float32 and scanned["scan"].shape[1] == 4


def test_scan_projects_onto_the_exact_depth():
    f = generate_frame(7, (96, 320), scan=True, scan_noise=0.0, dtype=np.float64)
    c = f["calib"]
    P = (
        c["P2"]
        @ np.vstack([np.hstack([c["R0_rect"], np.zeros((3, 1))]), [0, 0, 0, 1]])
        @ np.vstack([c["Tr_velo_to_cam"], [0, 0, 0, 1]])
    )
    proj = project_points(f["scan"], P, (96, 320))
    gt = f["depth_gt"]
    valid = proj.depth > 0
    assert valid.sum() > 2000 and (gt[valid] > 0).all()
    # The returns sit on the surfaces at sub-pixel positions: exact where the surface faces the camera...
    K = f["K"]
    pix = np.stack([proj.u, proj.v, np.ones_like(proj.u)])
    ray = np.linalg.solve(K, pix) * proj.z
    centre = np.stack([np.round(proj.u), np.round(proj.v), np.ones_like(proj.u)])
    p0 = np.linalg.solve(K, centre) * gt[np.round(proj.v).astype(int), np.round(proj.u).astype(int)]
    n = f["normals_gt"][:, np.round(proj.v).astype(int), np.round(proj.u).astype(int)]
    off_plane = np.abs((n * (ray - p0)).sum(axis=0))
    assert np.median(off_plane) < 1e-6 and np.quantile(off_plane, 0.95) < 0.02  # on the pixel's tangent plane
    # ... and the sky gets no return, nor anything above the highest beam (+2 degrees)
    rows = np.nonzero(valid.any(axis=1))[0]
    top = K[1, 2] - K[1, 1] * np.tan(np.radians(2.0 + 4.0))  # camera pitch is within a few degrees
    assert rows.min() > top


def test_lidar_cli_end_to_end(drive, tmp_path, capsys):
    out = tmp_path / "depth_u16"
    args = [
        "depth",
        "lidar",
        "--velodyne",
        str(drive / "velodyne"),
        "--calib",
        str(drive / "calib"),
        "--images",
        str(drive / "image_2"),
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(args) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["um_000000.png", "um_000001.png"]  # named like the images, as the KITTI recipe reads them
    for name in names:
        depth = read_depth_u16(out / name)
        gt = read_array(drive / "depth_gt" / name.replace(".png", ".npy"))
        assert depth.shape == SIZE
        scan = read_velodyne_bin(drive / "velodyne" / name.replace(".png", ".bin"))
        rig = read_frame_calib(drive / "calib" / name.replace(".png", ".txt"))
        cov = coverage_mask(project_points(scan, rig.projection, SIZE).depth > 0)
        assert not depth[~cov].any()  # nothing above the scan
        ok = (depth > 0) & (gt > 0)
        assert ok.sum() > 0.9 * (cov & (gt > 0)).sum()
        assert np.median(np.abs(depth[ok] - gt[ok])) < 0.1
    # No silent overwrite: one clear line, exit code 2, file untouched
    before = (out / names[0]).read_bytes()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "outputs exist" in err and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert main(args + ["--overwrite", "--method", "nearest"]) == 0
    assert (out / names[0]).read_bytes() != before
    assert main(args + ["--overwrite", "--smooth", "2"]) == 0  # smoothing keeps the pixels that have depth
    smoothed, ref = read_depth_u16(out / names[0]), _linear_ref(drive, tmp_path)
    np.testing.assert_array_equal(smoothed > 0, ref > 0)
    # The scan's 2 cm noise is smoothed, nothing is moved far: within 5 % of its depth (far sidewalks at 60 m of
    # the generated scenes move by up to ~2 m where the sparse rows are interpolated).
    moved = np.abs(smoothed - ref)[ref > 0]
    assert 0 < moved.max() and (moved / ref[ref > 0]).max() < 0.05


def _linear_ref(drive, tmp_path):
    ref = tmp_path / "ref"
    assert (
        main(
            [
                "depth",
                "lidar",
                "--velodyne",
                str(drive / "velodyne" / "um_000000.bin"),
                "--calib",
                str(drive / "calib"),
                "--images",
                str(drive / "image_2"),
                "--out",
                str(ref),
                "--quiet",
            ]
        )
        == 0
    )
    return read_depth_u16(ref / "um_000000.png")


def test_lidar_cli_raw_calib_single_scan_and_methods(drive, tmp_path):
    calib = read_kitti_calib(drive / "calib" / "um_000000.txt")
    raw = tmp_path / "2011_09_26"
    write_raw_calib(raw, calib, SIZE)
    scan = drive / "velodyne" / "um_000000.bin"
    ref = None
    for method in ("none", "ipbasic", "linear"):
        out = tmp_path / method
        assert (
            main(
                [
                    "depth",
                    "lidar",
                    "--velodyne",
                    str(scan),
                    "--calib",
                    str(raw),
                    "--out",
                    str(out),
                    "--method",
                    method,
                    "--quiet",
                ]
            )
            == 0
        )  # size from S_rect_02
        depth = read_depth_u16(out / "um_000000.png")
        if method == "none":
            ref = depth
        else:
            assert (depth > 0).sum() > (ref > 0).sum()  # at 64 x 208 px the scan itself is nearly dense
    # the per-frame file, given once for all scans, projects the same as the raw pair
    one = tmp_path / "one"
    assert (
        main(
            [
                "depth",
                "lidar",
                "--velodyne",
                str(scan),
                "--calib",
                str(drive / "calib" / "um_000000.txt"),
                "--size",
                f"{SIZE[0]}x{SIZE[1]}",
                "--out",
                str(one),
                "--quiet",
            ]
        )
        == 0
    )
    np.testing.assert_array_equal(
        read_depth_u16(one / "um_000000.png"), read_depth_u16(tmp_path / "linear" / "um_000000.png")
    )


def test_lidar_cli_errors(drive, tmp_path, capsys):
    base = ["depth", "lidar", "--velodyne", str(drive / "velodyne"), "--out", str(tmp_path / "o"), "--quiet"]
    cases = [
        (["--calib", str(drive / "calib")], "image size of um_000000 is unknown"),
        (["--calib", str(tmp_path / "nope")], "--calib not found"),
        (["--calib", str(drive / "image_2"), "--size", "64x208"], "no calib file for um_000000"),
        (["--calib", str(drive / "calib"), "--size", "64x208", "--max-range", "80"], "--max-range must be in"),
        (["--calib", str(drive / "calib"), "--images", str(drive / "calib")], "no image for scan um_000000"),
        (["--calib", str(drive / "calib"), "--size", "64x208", "--smooth", "-1"], "--smooth must be"),
    ]
    for extra, message in cases:
        assert main(base + extra) == 2
        assert message in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert (
        main(
            ["depth", "lidar", "--velodyne", str(empty), "--calib", str(drive / "calib"), "--out", str(tmp_path / "o")]
        )
        == 2
    )
    assert "no Velodyne scan" in capsys.readouterr().err
