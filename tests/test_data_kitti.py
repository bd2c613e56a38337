"""KITTI road loader: sample format, splits, and every bad-data case, on tiny trees written in the real layout."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from sne_kornia.data import (
    IGNORE_INDEX,
    DataError,
    DataWarning,
    KittiRoad,
    collate,
    decode_kitti_gt,
    encode_kitti_gt,
    split_names,
    write_kitti_frame,
)
from sne_kornia.data.checks import check_depth
from sne_kornia.io import read_camera_matrix, read_depth_u16, read_rgb, write_kitti_calib

H, W = 12, 20
K = np.array([[30.0, 0.0, 9.5], [0.0, 31.0, 5.5], [0.0, 0.0, 1.0]])


def frame_arrays(seed: int, h: int = H, w: int = W) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(2.0, 40.0, (h, w)).astype(np.float32)
    depth[0, :3] = 0.0  # a few invalid pixels
    label = np.zeros((h, w), np.int64)
    label[h // 2 :, 2:-2] = 1
    label[:2] = IGNORE_INDEX
    return rgb, depth, label


def make_tree(root: Path, names=("um_000000", "um_000001", "umm_000000", "uu_000000"), testing=("um_000000",)):
    for i, name in enumerate(names):
        rgb, depth, label = frame_arrays(i)
        write_kitti_frame(root, name, rgb, depth, K, label)
        if name.startswith("um_"):
            write_kitti_frame(root, name, rgb, depth, K, np.where(label == 1, 0, label), gt="lane")
    for i, name in enumerate(testing):
        rgb, depth, _ = frame_arrays(100 + i)
        write_kitti_frame(root, name, rgb, depth, K, split="testing")
    return root


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    return make_tree(tmp_path / "data_road")


def test_sample_format_and_values(tree: Path):
    ds = KittiRoad(tree)
    assert ds.names == ["um_000000", "um_000001", "umm_000000", "uu_000000"]
    s = ds[0]
    rgb, depth, label = frame_arrays(0)
    assert s["rgb"].shape == (3, H, W) and s["rgb"].dtype == torch.float32
    assert s["depth"].shape == (1, H, W) and s["depth"].dtype == torch.float32
    assert s["label"].shape == (H, W) and s["label"].dtype == torch.int64
    assert s["camera_matrix"].dtype == torch.float32
    torch.testing.assert_close(s["camera_matrix"], torch.tensor(K, dtype=torch.float32))
    torch.testing.assert_close(s["rgb"], torch.from_numpy(rgb).permute(2, 0, 1).float() / 255)
    torch.testing.assert_close(s["depth"][0], torch.from_numpy(depth), atol=6e-4, rtol=0)  # mm rounding
    assert (s["depth"][0, 0, :3] == 0).all()
    assert torch.equal(s["label"], torch.from_numpy(label))
    assert s["name"] == "um_000000" and s["original_size"] == (H, W)
    assert s["calib_path"].endswith("training/calib/um_000000.txt")


def test_decode_follows_devkit_channels():
    # RGB order: blue set -> road, red set -> valid; blue without red is not valid -> ignored.
    gt = np.array([[[255, 0, 255], [255, 0, 0], [0, 0, 0], [0, 0, 255]]], np.uint8)
    assert decode_kitti_gt(gt).tolist() == [[1, 0, IGNORE_INDEX, IGNORE_INDEX]]
    label = np.array([[0, 1, 255]])
    assert np.array_equal(decode_kitti_gt(encode_kitti_gt(label)), label)
    with pytest.raises(ValueError, match="label values"):
        encode_kitti_gt(np.array([[3]]))


def test_encode_uint8_table_matches_the_generic_path():
    # uint8 labels take OpenCV look-up tables; any other dtype the comparisons. Same colours, same refusal.
    label = np.random.default_rng(0).choice(np.array([0, 1, 255], np.uint8), size=(37, 50))
    strided = label[::2, 1::3]  # not contiguous
    for lab in (label, strided):
        assert np.array_equal(encode_kitti_gt(lab), encode_kitti_gt(lab.astype(np.int64)))
    assert encode_kitti_gt(np.zeros((0, 4), np.uint8)).shape == (0, 4, 3)
    bad = label.copy()
    bad[3, 4], bad[5, 6] = 7, 2
    with pytest.raises(ValueError, match=r"label values must be 0, 1 or 255, got e.g. \[2, 7\]"):
        encode_kitti_gt(bad)


def test_gt_file_read_in_bgr_is_decoded_right(tree: Path):
    # The file holds magenta road / red valid; reading it as RGB must not swap road and valid.
    gt = read_rgb(tree / "training/gt_image_2/um_road_000000.png")
    assert (gt[..., 0] > 0).sum() > (gt[..., 2] > 0).sum()  # valid area is a superset of road


def test_testing_split_has_no_label(tree: Path):
    ds = KittiRoad(tree, split="testing")
    s = ds[0]
    assert "label" not in s and s["name"] == "um_000000"


def test_categories_and_lane(tree: Path):
    assert KittiRoad(tree, categories=("umm", "uu")).names == ["umm_000000", "uu_000000"]
    lane = KittiRoad(tree, gt="lane")
    assert lane.names == ["um_000000", "um_000001"]
    assert (lane[0]["label"] == 1).sum() == 0
    with pytest.raises(ValueError, match="lane ground truth exists for category 'um' only"):
        KittiRoad(tree, gt="lane", categories=("um", "uu"))
    with pytest.raises(ValueError, match="split must be"):
        KittiRoad(tree, split="train")
    with pytest.raises(ValueError, match="on_error"):
        KittiRoad(tree, on_error="ignore")


def test_names_selection_order_subset_and_file(tree: Path, tmp_path: Path):
    ds = KittiRoad(tree, names=["uu_000000", "um_000001"])
    assert ds.names == ["uu_000000", "um_000001"]
    with pytest.raises(KeyError, match="um_999999"):
        KittiRoad(tree, names=["um_999999"])
    listing = tmp_path / "val.txt"
    listing.write_text("# val\numm_000000\n\num_000000\n")
    assert KittiRoad(tree, names=listing).names == ["umm_000000", "um_000000"]
    full = KittiRoad(tree)
    sub = full.subset(["umm_000000"])
    assert sub.names == ["umm_000000"] and len(full) == 4
    assert sub[0]["name"] == "umm_000000"
    with pytest.raises(KeyError, match="not in this data set"):
        sub.subset(["um_000000"])


def test_split_names_parts_a_data_set_by_seed(tree: Path):
    ds = KittiRoad(tree)
    parts = split_names(ds.names, 0.25, 0.25, seed=0)
    assert [len(parts[k]) for k in ("train", "val", "test")] == [2, 1, 1]
    assert sorted(parts["train"] + parts["val"] + parts["test"]) == sorted(ds.names)
    assert parts == split_names(list(reversed(ds.names)), 0.25, 0.25, seed=0)  # the order of the names is irrelevant
    assert {tuple(split_names(ds.names, 0.25, 0.25, seed=s)["val"]) for s in range(8)} != {tuple(parts["val"])}
    assert ds.subset(parts["val"]).names == parts["val"]
    assert split_names(ds.names, 0.25, 0.0)["test"] == []
    with pytest.raises(ValueError, match="val_fraction"):
        split_names(ds.names, 1.0, 0.0)


def test_dataloader_collate(tree: Path):
    loader = DataLoader(KittiRoad(tree), batch_size=3, collate_fn=collate)
    batch = next(iter(loader))
    assert batch["rgb"].shape == (3, 3, H, W) and batch["label"].shape == (3, H, W)
    assert batch["camera_matrix"].shape == (3, 3, 3)
    assert batch["name"] == ["um_000000", "um_000001", "umm_000000"]
    assert batch["original_size"].dtype == torch.long and batch["original_size"].tolist() == [[H, W]] * 3
    assert len(batch["calib_path"]) == 3


def test_per_sample_augmentation_transform_and_pickling(tree: Path):
    import pickle

    from sne_kornia.data.augment import RoadAugmentation

    ds = KittiRoad(tree, transform=RoadAugmentation(size=(8, 16), scale=(0.9, 1.1), crop=(6, 12)))
    ds = pickle.loads(pickle.dumps(ds))  # DataLoader workers started with "spawn" pickle the data set
    batch = collate([ds[i] for i in range(len(ds))])
    assert batch["rgb"].shape == (4, 3, 6, 12) and batch["label"].shape == (4, 6, 12)
    assert set(batch["label"].unique().tolist()) <= {0, 1, 255}
    assert batch["original_size"].tolist() == [[H, W]] * 4  # the size on disk, for writing results back


def test_collate_rejects_mixed_shapes_and_keys(tree: Path):
    a = KittiRoad(tree)[0]
    b = dict(a, rgb=torch.zeros(3, H + 1, W))
    with pytest.raises(ValueError, match="cannot stack 'rgb'"):
        collate([a, b])
    c = {k: v for k, v in a.items() if k != "label"}
    with pytest.raises(ValueError, match="different keys"):
        collate([a, c])


def test_missing_folder_names_it_and_lists_found(tree: Path):
    shutil.rmtree(tree / "training" / "depth_u16")
    with pytest.raises(DataError, match=r"depth_u16.*missing depth.*holds \['calib', 'gt_image_2', 'image_2'\]"):
        KittiRoad(tree)
    with pytest.raises(DataError, match="missing KITTI data_road root"):
        KittiRoad(tree / "nope")


@pytest.mark.parametrize(
    "victim, what",
    [
        ("depth_u16/um_000001.png", "depth"),
        ("calib/um_000001.txt", "calibration"),
        ("gt_image_2/um_road_000001.png", "ground truth"),
    ],
)
def test_missing_partner_file(tree: Path, victim: str, what: str):
    (tree / "training" / victim).unlink()
    with pytest.raises(DataError, match=rf"{Path(victim).name}: {what} file of frame um_000001.png is missing"):
        KittiRoad(tree)
    with pytest.warns(DataWarning, match=Path(victim).name):
        ds = KittiRoad(tree, on_error="skip")
    assert ds.names == ["um_000000", "umm_000000", "uu_000000"]


def test_corrupt_png_raises_or_skips(tree: Path):
    path = tree / "training" / "image_2" / "um_000001.png"
    path.write_bytes(path.read_bytes()[:40])  # truncated
    ds = KittiRoad(tree)
    with pytest.raises(DataError, match=r"um_000001\.png.*cannot read the colour image"):
        ds[1]
    skipping = KittiRoad(tree, on_error="skip")
    with pytest.warns(DataWarning, match="um_000001"):
        assert skipping[1] is None
    with pytest.warns(DataWarning):
        batch = collate([skipping[i] for i in range(3)])
    assert batch["name"] == ["um_000000", "umm_000000"]


def test_check_lists_every_broken_frame(tree: Path):
    assert KittiRoad(tree).check(progress=False) == []
    img = tree / "training" / "image_2" / "um_000001.png"
    img.write_bytes(img.read_bytes()[:40])
    rgb, depth, label = frame_arrays(3)
    write_kitti_frame(tree, "uu_000000", rgb, np.zeros_like(depth), K, label)
    broken = KittiRoad(tree).check(progress=False)
    assert [name for name, _ in broken] == ["um_000001", "uu_000000"]
    assert "cannot read the colour image" in broken[0][1] and "no valid pixel" in broken[1][1]


def test_sizes_that_disagree(tree: Path):
    rgb, depth, label = frame_arrays(7, h=H + 2)
    write_kitti_frame(tree, "uu_000000", rgb, depth[:H], K, label)  # rgb and gt are taller than depth
    with pytest.raises(DataError, match=r"sizes of this frame disagree.*uu_000000\.png: 14x20.*uu_000000\.png: 12x20"):
        KittiRoad(tree, names=["uu_000000"])[0]


def test_depth_in_wrong_unit_or_all_invalid(tree: Path):
    rgb, depth, label = frame_arrays(3)
    write_kitti_frame(tree, "uu_000000", rgb, depth / 1000.0, K, label)  # metres written where mm expected
    ds = KittiRoad(tree, names=["uu_000000"])
    with pytest.raises(DataError, match=r"depth_u16/uu_000000\.png: median valid depth .* looks like metres"):
        ds[0]
    assert KittiRoad(tree, names=["uu_000000"], plausible_median_m=None)[0]["depth"].max() < 0.1
    write_kitti_frame(tree, "uu_000000", rgb, np.zeros_like(depth), K, label)
    with pytest.raises(DataError, match="no valid pixel"):
        ds[0]
    with pytest.raises(DataError, match="finer unit"):
        check_depth(np.full((2, 2), 500.0), Path("d.png"))


def test_broken_calib_names_file(tree: Path):
    (tree / "training" / "calib" / "um_000000.txt").write_text("P0: 1 2 3\n")
    with pytest.raises(DataError, match=r"calib/um_000000\.txt: cannot read P2"):
        KittiRoad(tree)[0]


def test_real_kitti_frame(shared_dir: Path, tmp_path: Path):
    src = shared_dir / "data" / "kitti_road_example"
    root = tmp_path / "data_road" / "training"
    for sub in ("image_2", "depth_u16", "calib", "gt_image_2"):
        (root / sub).mkdir(parents=True)
    shutil.copy(src / "rgb.png", root / "image_2" / "um_000000.png")
    shutil.copy(src / "depth_u16.png", root / "depth_u16" / "um_000000.png")
    k = read_camera_matrix(src / "camera_matrix.txt")
    write_kitti_calib(root / "calib" / "um_000000.txt", {"P2": np.concatenate([k, np.zeros((3, 1))], 1)})
    label = np.zeros((375, 1242), np.int64)
    label[250:, 300:900] = 1
    label[:100] = IGNORE_INDEX
    from sne_kornia.io import write_rgb

    write_rgb(root / "gt_image_2" / "um_road_000000.png", encode_kitti_gt(label))
    s = KittiRoad(tmp_path / "data_road")[0]
    assert s["rgb"].shape == (3, 375, 1242) and s["original_size"] == (375, 1242)
    expected_depth = read_depth_u16(src / "depth_u16.png")
    assert torch.equal(s["depth"][0], torch.from_numpy(expected_depth))
    torch.testing.assert_close(s["camera_matrix"][0, 0], torch.tensor(721.5377))
    torch.testing.assert_close(s["camera_matrix"][:2, 2], torch.tensor([609.5593, 172.854]))
    assert torch.equal(s["label"], torch.from_numpy(label))
    valid = s["depth"] > 0
    assert 1.0 < s["depth"][valid].median() < 60.0
