"""End to end on a tiny generated KITTI-layout set: train -> evaluate -> predict -> compare (and resume)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import zoo
from sne_kornia.cli import main
from sne_kornia.engine import evaluate, load_checkpoint, model_from_checkpoint

# conftest.py: one intra-op thread, and the tiny network registered as `tiny_net` names it.
pytestmark = pytest.mark.usefixtures("one_thread", "tiny_net")


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    from sne_kornia.synth import generate_dataset

    root = tmp_path_factory.mktemp("data") / "synthetic"
    generate_dataset(root, 6, size=(32, 64), seed=0, n_test=2, progress=False)
    return root


def common(data_root: Path) -> list[str]:
    return [
        "--data-root",
        str(data_root),
        "--size",
        "32x64",
        "--batch-size",
        "2",
        "--lr",
        "0.05",
        "--device",
        "cpu",
        "--no-progress",
        "--no-augment",
    ]


def test_train_evaluate_predict_resume(tmp_path, data_root, capsys, tiny_net):
    run = tmp_path / "run"
    argv = [
        "train",
        "--recipe",
        "synthetic",
        "--arch",
        tiny_net,
        "--setup",
        "sne-rgbd",
        "--epochs",
        "2",
        "--run-dir",
        str(run),
    ] + common(data_root)
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "best epoch" in out and "test: Acc" in out
    result = json.loads((run / "result.json").read_text())
    assert result["epochs_run"] == 2 and result["test_metrics"]["frames"] == 1

    # the same command again refuses to overwrite the run
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err

    # extend the run by one epoch; changing the architecture on resume is refused
    assert main(["train", "--resume", str(run), "--epochs", "3", "--no-progress"]) == 0
    assert json.loads((run / "result.json").read_text())["epochs_run"] == 3
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--setup", "rgb"]) == 2
    assert "cannot change setup" in capsys.readouterr().err

    assert (
        main(
            [
                "evaluate",
                "--checkpoint",
                str(run / "best.pt"),
                "--split",
                "test",
                "--json",
                "--no-progress",
                "-o",
                str(tmp_path / "m.json"),
            ]
        )
        == 0
    )
    scores = json.loads(capsys.readouterr().out)
    best = json.loads((run / "result.json").read_text())["test_metrics"]
    assert scores["fscore"] == pytest.approx(best["fscore"]) and scores["tp"] == best["tp"]
    assert json.loads((tmp_path / "m.json").read_text())["iou"] == scores["iou"]

    # predict on the labelled training split: probabilities, labels, overlays, normals at the original size
    pred = tmp_path / "pred"
    assert (
        main(
            [
                "predict",
                str(data_root),
                "--split",
                "training",
                "--checkpoint",
                str(run),
                "-o",
                str(pred),
                "--device",
                "cpu",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "overlay" in capsys.readouterr().out
    prob = cv2.imread(str(pred / "prob" / "um_road_000000.png"), cv2.IMREAD_UNCHANGED)
    assert prob.dtype == np.uint8 and prob.shape == (32, 64)
    label = cv2.imread(str(pred / "label" / "um_road_000000.png"), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(label).tolist()) <= {0, 255}
    assert ((label == 255) == (prob >= 128)).mean() > 0.99
    assert len(list((pred / "overlay").glob("*.png"))) == 6
    assert cv2.imread(str(pred / "normals" / "um_000000.png")).shape == (32, 64, 3)
    # the unlabelled testing split gets overlays of the prediction alone
    assert (
        main(
            [
                "predict",
                str(data_root / "testing"),
                "--checkpoint",
                str(run),
                "-o",
                str(tmp_path / "p2"),
                "--device",
                "cpu",
                "--no-progress",
                "--no-normals",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in (tmp_path / "p2").iterdir()) == ["label", "overlay", "prob"]


def test_compare_matrix_table_radar_and_rerun_skips(tmp_path, data_root, capsys, monkeypatch, tiny_net):
    out = tmp_path / "cmp"
    argv = [
        "compare",
        "--recipe",
        "synthetic",
        "--archs",
        tiny_net,
        "--setups",
        "rgbd,sne-rgbd",
        "--epochs",
        "1",
        "-o",
        str(out),
    ] + common(data_root)
    assert main(argv) == 0
    table = (out / "table.md").read_text()
    assert "| Architecture | Setup | Acc | Pre | Rec | F-score | IoU | ΔAcc" in table
    rows = list(csv.DictReader(open(out / "table.csv")))
    assert [(r["arch"], r["setup"]) for r in rows] == [(tiny_net, "rgbd"), (tiny_net, "sne-rgbd")]
    delta = float(rows[1]["delta_fscore"])
    assert delta == pytest.approx(float(rows[1]["fscore"]) - float(rows[0]["fscore"]))
    assert rows[0]["delta_fscore"] == ""
    assert (out / f"radar_{tiny_net}.png").stat().st_size > 1000
    for setup in ("rgbd", "sne-rgbd"):
        assert (out / "runs" / f"{tiny_net}-{setup}" / "best.pt").is_file()

    # a re-run trains nothing: every cell is finished
    import sne_kornia.engine.compare as cmp

    def no_training(*a, **k):
        raise AssertionError("a finished cell was trained again")

    monkeypatch.setattr(cmp, "train", no_training)
    capsys.readouterr()
    assert main(argv) == 0
    assert "F-score" in capsys.readouterr().out
    # a kept cell of another budget is not mixed into a new table
    argv[argv.index("--epochs") + 1] = "2"
    assert main(argv) == 2
    assert "trained otherwise" in capsys.readouterr().err
    # nor one of other network options (#10.13): the key is every field that changes the result
    argv[argv.index("--epochs") + 1] = "1"
    assert main([*argv, "--model-kwargs", '{"width": 3}']) == 2
    assert "model_kwargs" in capsys.readouterr().err
    # per-network backbones: ARCH=BACKBONE pairs, checked against --archs
    assert main([*argv, "--backbone", "unet=resnet18"]) == 2
    assert "'unet' is not in --archs" in capsys.readouterr().err


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert main(["train", "--recipe", "nope", "--no-progress"]) == 2
    assert "unknown recipe 'nope'" in capsys.readouterr().err
    assert main(["train", "--no-progress"]) == 2
    assert "--recipe is required" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "--recipe",
                "kitti",
                "--data-root",
                str(tmp_path / "no_kitti"),
                "--no-progress",
                "--no-augment",
                "--run-dir",
                str(tmp_path / "r"),
            ]
        )
        == 2
    )
    assert "image_2" in capsys.readouterr().err


@pytest.mark.parametrize("setup", ["sne-rgbd"])
def test_roadseg_resnet18_trains_one_step_at_64x96(tmp_path, data_root, setup):
    run = tmp_path / "rs"
    assert (
        main(
            [
                "train",
                "--recipe",
                "synthetic",
                "--arch",
                "roadseg",
                "--backbone",
                "resnet18",
                "--setup",
                setup,
                "--epochs",
                "1",
                "--steps-per-epoch",
                "1",
                "--data-root",
                str(data_root),
                "--size",
                "64x96",
                "--batch-size",
                "1",
                "--device",
                "cpu",
                "--no-progress",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    result = json.loads((run / "result.json").read_text())
    assert result["epochs_run"] == 1 and result["best_epoch"] == 1

    last = load_checkpoint(run / "last.pt")
    assert last["step"] == 1 and last["optimizer"]["state"], "one optimiser step was taken"
    model, cfg, _ = model_from_checkpoint(run)
    assert (cfg.arch, cfg.backbone, cfg.setup, cfg.size) == ("roadseg", "resnet18", setup, (64, 96))
    fresh = zoo.create_model("roadseg", backbone="resnet18", setup=setup, **cfg.model_kwargs)
    assert model.state_dict().keys() == fresh.state_dict().keys()  # RoadSeg-18, not another depth
    # the run's validation scores are those of its best checkpoint, scored again from the saved files
    again = evaluate(run, split="val", data_root=str(data_root), device="cpu", progress=False)
    assert again["frames"] == result["val_metrics"]["frames"] > 0
    for key in ("tp", "fp", "fn", "tn"):
        assert again[key] == result["val_metrics"][key], key


def test_train_takes_model_kwargs_weights_and_checks_the_device(capsys):
    import argparse

    from sne_kornia.cli.train import build_parser, config_from_args

    p = build_parser(argparse.ArgumentParser())
    args = p.parse_args(
        ["--recipe", "synthetic", "--arch", "unet", "--model-kwargs", '{"base_width": 4}', "--weights", "my-unet"]
    )
    cfg = config_from_args(args)
    assert cfg.model_kwargs == {"base_width": 4} and cfg.weights == "my-unet"
    with pytest.raises(SystemExit):
        p.parse_args(["--recipe", "synthetic", "--model-kwargs", "[1, 2]"])
    assert "--model-kwargs" in capsys.readouterr().err
    if not __import__("torch").cuda.is_available():
        assert main(["train", "--recipe", "synthetic", "--device", "cuda", "--no-progress"]) == 2
        assert "CUDA is not available" in capsys.readouterr().err
