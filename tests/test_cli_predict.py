"""``sne-kornia predict`` on frames given as files: one frame or folders, registry names, --size, --model-kwargs,
overlays without ground truth, --overwrite, frames/s."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import zoo
from sne_kornia import io
from sne_kornia.cli import main

pytestmark = pytest.mark.usefixtures("one_thread", "registry_root")

H, W = 32, 48
K = np.array([[40.0, 0.0, 23.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]])


def write_frame(folder: Path, name: str, seed: int) -> tuple[Path, Path]:
    rng = np.random.default_rng(seed)
    rgb = folder / "rgb" / f"{name}.png"
    depth = folder / "depth" / f"{name}.png"
    io.write_rgb(rgb, rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    v = np.arange(H, dtype=np.float32)[:, None]
    io.write_depth_u16(depth, np.broadcast_to(60.0 / (v - 10.0).clip(1, None), (H, W)).astype(np.float32))
    return rgb, depth


@pytest.fixture
def frames(tmp_path) -> Path:
    for i, name in enumerate(("a", "b")):
        write_frame(tmp_path, name, i)
    np.savetxt(tmp_path / "K.txt", K)
    (tmp_path / "calib").mkdir()
    io.write_kitti_calib(tmp_path / "calib" / "a.txt", {"P2": np.hstack([K, np.zeros((3, 1))])})
    np.save(tmp_path / "calib" / "b.npy", K)
    return tmp_path


@pytest.fixture
def entry(tiny_unet) -> str:
    zoo.save_pretrained(tiny_unet("sne-rgbd"), "tiny-unet", card={"input": {"size": [H, W]}})
    return "tiny-unet"


def one_frame(frames: Path, out: Path, *extra: str) -> list[str]:
    d = frames
    files = ["--rgb", str(d / "rgb/a.png"), "--depth", str(d / "depth/a.png"), "--calib", str(d / "K.txt")]
    return ["predict", *files, "-o", str(out), "--device", "cpu", "--no-progress", *extra]


def test_one_frame_with_a_registry_name(frames, entry, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(one_frame(frames, out, "--weights", entry)) == 0
    said = capsys.readouterr().out
    assert "wrote 1 frame(s)" in said and "frames/s" in said and "registry entry 'tiny-unet'" in said
    prob = cv2.imread(str(out / "prob/a.png"), cv2.IMREAD_UNCHANGED)
    assert prob.dtype == np.uint8 and prob.shape == (H, W)
    # no ground truth: the overlay is the image with the predicted freespace tinted green, the rest unchanged
    rgb = io.read_rgb(frames / "rgb/a.png")
    overlay = io.read_rgb(out / "overlay/a.png")
    pred = prob >= 128
    assert np.allclose(overlay[~pred], rgb[~pred], atol=1 / 255)
    if pred.any():
        assert (overlay[pred][:, 1] >= rgb[pred][:, 1]).all()
    assert cv2.imread(str(out / "normals/a.png")).shape == (H, W, 3)
    # --checkpoint takes the registry name too (no such path)
    assert main(one_frame(frames, tmp_path / "out2", "--checkpoint", entry)) == 0
    assert np.array_equal(cv2.imread(str(tmp_path / "out2/prob/a.png"), cv2.IMREAD_UNCHANGED), prob)


def test_overwrite_is_refused_naming_a_file(frames, entry, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(one_frame(frames, out, "--weights", entry)) == 0
    capsys.readouterr()
    assert main(one_frame(frames, out, "--weights", entry)) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and str(out / "label" / "a.png") in err and err.count("\n") == 1
    assert main(one_frame(frames, out, "--weights", entry, "--overwrite")) == 0


def test_folders_calib_by_stem_and_size(frames, entry, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["predict", "--rgb", str(frames / "rgb"), "--depth", str(frames / "depth"), "--calib", str(frames / "calib")]
    argv += ["--weights", entry, "-o", str(out), "--size", "64x96", "--no-progress", "--no-normals"]
    assert main(argv) == 0
    assert "wrote 2 frame(s)" in capsys.readouterr().out
    # written at the size on disk, whatever the network size
    assert {p.name: cv2.imread(str(p)).shape[:2] for p in (out / "label").iterdir()} == {
        "a.png": (H, W),
        "b.png": (H, W),
    }
    # a frame without a depth map is named
    (frames / "depth/b.png").unlink()
    assert main(argv + ["--overwrite"]) == 2
    assert f"no depth map for {frames / 'rgb' / 'b.png'}" in capsys.readouterr().err


def test_model_kwargs_reach_the_model(frames, entry, tmp_path, capsys):
    def prob(out: Path) -> np.ndarray:
        return cv2.imread(str(out / "prob/a.png"), cv2.IMREAD_UNCHANGED).astype(int)

    assert main(one_frame(frames, tmp_path / "o1", "--weights", entry, "--no-normals")) == 0
    assert (
        main(one_frame(frames, tmp_path / "o2", "--weights", entry, "--model-kwargs", '{"rgb_normalization": "none"}'))
        == 0
    )
    assert np.abs(prob(tmp_path / "o1") - prob(tmp_path / "o2")).max() > 0
    capsys.readouterr()
    # weights that do not fit the network the keywords describe: one line naming the entry
    assert main(one_frame(frames, tmp_path / "o3", "--weights", entry, "--model-kwargs", '{"base_width": 8}')) == 2
    assert "tiny-unet" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(one_frame(frames, tmp_path / "o4", "--weights", entry, "--model-kwargs", "base_width=8"))
    assert "'base_width=8'" in capsys.readouterr().err


def test_bad_inputs_are_one_line_with_the_value(frames, entry, tmp_path, capsys, tiny_unet):
    assert main(one_frame(frames, tmp_path / "o", "--weights", "tiny-unett")) == 2
    err = capsys.readouterr().err
    assert "'tiny-unett'" in err and "did you mean tiny-unet" in err
    assert main(["predict", "--rgb", str(frames / "rgb/a.png"), "--weights", entry, "-o", str(tmp_path / "o")]) == 2
    assert "missing --depth --calib" in capsys.readouterr().err
    # an entry that records no input size needs --size
    zoo.save_pretrained(tiny_unet("rgb"), "no-size")
    assert main(one_frame(frames, tmp_path / "o5", "--weights", "no-size")) == 2
    assert "--size HxW" in capsys.readouterr().err
    assert main(one_frame(frames, tmp_path / "o5", "--weights", "no-size", "--size", "32x48")) == 0


def test_non_finite_registry_weights_are_refused(frames, tmp_path, capsys, tiny_unet):
    import torch

    model = tiny_unet("sne-rgbd")
    with torch.no_grad():
        next(model.net.parameters())[0].fill_(float("nan"))
    zoo.save_pretrained(model, "nan-net", card={"input": {"size": [H, W]}})
    assert main(one_frame(frames, tmp_path / "o", "--weights", "nan-net")) == 2
    err = capsys.readouterr().err
    assert "non-finite weights" in err and "nan-net" in err and err.count("\n") == 1
    assert not (tmp_path / "o" / "prob").exists()


def test_images_of_one_name_are_refused(frames, entry, tmp_path, capsys):
    io.write_rgb(frames / "rgb" / "a.jpg", np.zeros((H, W, 3), np.uint8))
    argv = ["predict", "--rgb", str(frames / "rgb"), "--depth", str(frames / "depth"), "--calib", str(frames / "K.txt")]
    assert main([*argv, "--weights", entry, "-o", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "share the name 'a'" in capsys.readouterr().err


def test_onnx_runtime_gives_the_eager_maps(frames, entry, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    eager, onnx = tmp_path / "eager", tmp_path / "onnx"
    assert main(one_frame(frames, eager, "--weights", entry)) == 0
    assert main(one_frame(frames, onnx, "--weights", entry, "--runtime", "onnx")) == 0
    said = capsys.readouterr().out
    assert ", onnx;" in said and (onnx / "model.onnx").stat().st_size > 1000
    a = cv2.imread(str(eager / "prob/a.png"), cv2.IMREAD_UNCHANGED).astype(int)
    b = cv2.imread(str(onnx / "prob/a.png"), cv2.IMREAD_UNCHANGED).astype(int)
    assert np.abs(a - b).max() <= 1  # the same probabilities to 1/255 (float rounding in another runtime)
    assert np.array_equal(cv2.imread(str(eager / "normals/a.png")), cv2.imread(str(onnx / "normals/a.png")))
    args = one_frame(frames, tmp_path / "x", "--weights", entry, "--runtime", "onnx")
    args[args.index("--device") + 1] = "meta"
    assert main(args) == 2


def test_channels_last_runs_the_network_channels_last_with_the_same_maps(frames, entry, tmp_path, capsys):
    formats = []

    def record(module, args):
        if isinstance(module, torch.nn.Conv2d):
            formats.append(args[0].is_contiguous(memory_format=torch.channels_last) and not args[0].is_contiguous())

    hook = torch.nn.modules.module.register_module_forward_pre_hook(record)
    try:
        assert main(one_frame(frames, tmp_path / "plain", "--weights", entry)) == 0
        plain, formats[:] = list(formats), []
        assert main(one_frame(frames, tmp_path / "cl", "--weights", entry, "--channels-last")) == 0
    finally:
        hook.remove()
    assert plain and not any(plain), "the CPU default stays contiguous"
    assert formats and all(formats), "--channels-last feeds every convolution channels-last"
    a = cv2.imread(str(tmp_path / "plain/prob/a.png"), cv2.IMREAD_UNCHANGED).astype(int)
    b = cv2.imread(str(tmp_path / "cl/prob/a.png"), cv2.IMREAD_UNCHANGED).astype(int)
    assert np.abs(a - b).max() <= 1  # the same probabilities to 1/255 (another order of the sums)
    capsys.readouterr()
    args = one_frame(frames, tmp_path / "x", "--weights", entry, "--runtime", "onnx", "--channels-last")
    assert main(args) == 2
    assert "--channels-last" in capsys.readouterr().err


def test_non_finite_logits_stop_predict_naming_the_model(frames, tmp_path, tiny_unet, monkeypatch):
    from sne_kornia.engine import NonFiniteLogitsError
    from sne_kornia.engine.predict import FrameTriples, predict_dataset

    model = tiny_unet("rgb")
    monkeypatch.setattr(type(model), "forward", lambda self, *a, **k: torch.full((1, 2, H, W), float("nan")))
    dataset = FrameTriples(frames / "rgb/a.png", frames / "depth/a.png", frames / "K.txt")
    with pytest.raises(NonFiniteLogitsError, match="my checkpoint gives non-finite logits for frame"):
        predict_dataset(model, dataset, tmp_path / "out", (H, W), progress=False, source="my checkpoint")
    assert not list((tmp_path / "out").rglob("*.png"))


def test_checkpoints_are_readable_like_other_outputs(tmp_path):
    import os

    from sne_kornia.engine import atomic_save

    old = os.umask(0o022)
    try:
        path = atomic_save({"w": torch.ones(2)}, tmp_path / "a.pt")
    finally:
        os.umask(old)
    assert (path.stat().st_mode & 0o777) == 0o644  # not mkstemp's 0600
