"""The depth code 65535 read as the model was trained: the SNE-RoadSeg authors' imported weights record
``input.depth_saturated = "max"`` (65.535 m, their reading), and evaluate / predict / train through a KITTI
recipe read it so (and say so); cards without the field keep our default (no depth); ``--depth-saturated``
overrides both."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

# the importer tests' fake authors' checkpoint (their key layout, random weights)
from test_hub_importers import fake_authors_checkpoint

import zoo
from sne_kornia.cli import main
from sne_kornia.data import KittiRoad, write_kitti_frame
from sne_kornia.engine import TrainConfig
from sne_kornia.engine.recipes import get_recipe
from sne_kornia.engine.runs import run_datasets
from sne_kornia.io import read_single_channel, write_image
from zoo.hub.store import ENV_VAR

pytestmark = pytest.mark.usefixtures("one_thread")

H, W = 16, 24
SIZE = [32, 64]  # the network input of the imported entries (the authors' 384x1248 would be slow on a CPU)
PIXEL = (9, 7)  # (row, column) of the 65535 pixel in every depth map
AUTHORS, OURS = "authors-roadseg", "our-unet"


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    """Five labelled KITTI frames whose depth PNGs hold one 65535 pixel each (write_depth_u16 never writes it)."""
    root = tmp_path_factory.mktemp("kitti") / "data_road"
    k = np.array([[30.0, 0.0, W / 2 - 0.5], [0.0, 30.0, H / 2 - 0.5], [0.0, 0.0, 1.0]])
    for i, name in enumerate(("um_000000", "um_000001", "umm_000000", "umm_000001", "uu_000000")):
        rng = np.random.default_rng(i)
        label = np.zeros((H, W), np.int64)
        label[H // 2 :] = 1
        depth = rng.uniform(4.0, 30.0, (H, W)).astype(np.float32)
        write_kitti_frame(root, name, rng.integers(0, 256, (H, W, 3), dtype=np.uint8), depth, k, label)
        path = root / "training" / "depth_u16" / f"{name}.png"
        raw = read_single_channel(path, np.uint16, "depth map")
        raw[PIXEL] = 65535
        write_image(path, raw)
    return root


@pytest.fixture(scope="module")
def registry(tmp_path_factory) -> Path:
    """A registry holding the authors' RoadSeg-18 imported from a fake checkpoint, and a UNet of ours whose card
    predates the field (no ``depth_saturated``)."""
    root = tmp_path_factory.mktemp("registry")
    path = root.parent / "kitti_net_RoadSeg.pth"
    torch.save(fake_authors_checkpoint(18, aux=3), path)
    zoo.import_weights(path, AUTHORS, card={"input": {"size": SIZE}}, root=root)
    torch.manual_seed(0)
    unet = zoo.create_model("unet", setup="sne-rgbd", base_width=4)
    zoo.save_pretrained(unet, OURS, card={"dataset": "kitti", "input": {"size": SIZE}}, root=root)
    return root


@pytest.fixture
def depth_at_pixel(registry, monkeypatch, tmp_path) -> list[float]:
    """The registry above as the default one, and the depth KittiRoad gives at :data:`PIXEL` of every frame it
    loads (recorded in the returned list)."""
    monkeypatch.setenv(ENV_VAR, str(registry))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    seen: list[float] = []
    load = KittiRoad.load_frame

    def spy(self, frame):
        sample = load(self, frame)
        seen.append(float(sample["depth"][0][PIXEL]))
        return sample

    monkeypatch.setattr(KittiRoad, "load_frame", spy)
    return seen


def evaluate(capsys, *args: str) -> tuple[dict, str]:
    argv = ["evaluate", *args, "--recipe", "kitti", "--json", "--device", "cpu", "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr()
    return json.loads(out.out), out.err


def test_the_authors_import_records_their_reading(registry):
    assert zoo.get_card(AUTHORS, root=registry).input["depth_saturated"] == "max"
    assert zoo.get_card(AUTHORS, root=registry).input["size"] == SIZE  # the caller's input merged, not replaced
    assert "depth_saturated" not in zoo.get_card(OURS, root=registry).input


def test_evaluate_reads_65535_as_the_model_was_trained(data_root, depth_at_pixel, capsys):
    metrics, err = evaluate(capsys, "--weights", AUTHORS, "--data-root", str(data_root))
    assert metrics["depth_saturated"] == "max" and metrics["frames"] >= 1
    assert depth_at_pixel and all(d == pytest.approx(65.535) for d in depth_at_pixel)
    assert "65535 read as 65.535 m" in err and AUTHORS in err  # the user is told whose reading it is

    depth_at_pixel.clear()  # a card without the field: our default, said nowhere
    metrics, err = evaluate(capsys, "--weights", OURS, "--data-root", str(data_root))
    assert metrics["depth_saturated"] == "invalid" and "65.535" not in err
    assert depth_at_pixel and all(d == 0.0 for d in depth_at_pixel)


def test_the_option_overrides_the_card(data_root, depth_at_pixel, capsys):
    metrics, err = evaluate(capsys, "--weights", AUTHORS, "--data-root", str(data_root), "--depth-saturated", "invalid")
    assert metrics["depth_saturated"] == "invalid" and "65.535" not in err
    assert depth_at_pixel and all(d == 0.0 for d in depth_at_pixel)
    depth_at_pixel.clear()
    metrics, err = evaluate(capsys, "--weights", OURS, "--data-root", str(data_root), "--depth-saturated", "max")
    assert metrics["depth_saturated"] == "max" and "--depth-saturated max" in err
    assert depth_at_pixel and all(d == pytest.approx(65.535) for d in depth_at_pixel)


def test_predict_reads_as_the_card_says(data_root, depth_at_pixel, capsys, tmp_path):
    argv = ["predict", str(data_root), "--split", "training", "--device", "cpu", "--no-progress", "--no-normals"]
    assert main([*argv, "--weights", AUTHORS, "-o", str(tmp_path / "a")]) == 0
    assert "65535 read as 65.535 m" in capsys.readouterr().err
    assert len(depth_at_pixel) == 5 and all(d == pytest.approx(65.535) for d in depth_at_pixel)
    depth_at_pixel.clear()
    assert main([*argv, "--weights", AUTHORS, "-o", str(tmp_path / "b"), "--depth-saturated", "invalid"]) == 0
    assert "65.535" not in capsys.readouterr().err
    assert len(depth_at_pixel) == 5 and all(d == 0.0 for d in depth_at_pixel)


def test_training_from_the_authors_weights_records_and_uses_their_reading(data_root, depth_at_pixel, capsys):
    cfg = TrainConfig(recipe="kitti", weights=AUTHORS, data_root=str(data_root)).resolve()
    assert cfg.depth_saturated == "max" and cfg.to_dict()["depth_saturated"] == "max"  # config.json keeps it
    sets = run_datasets(cfg, True, None)
    assert "65535 read as 65.535 m" in capsys.readouterr().err
    sets["train"][0]
    assert depth_at_pixel == [pytest.approx(65.535)]
    # given, it wins; our entry without the field, and no weights at all, keep the default (None: not written)
    given = TrainConfig(recipe="kitti", weights=AUTHORS, depth_saturated="invalid").resolve()
    assert given.depth_saturated == "invalid"
    assert TrainConfig(recipe="kitti", weights=OURS).resolve().depth_saturated is None
    assert "depth_saturated" not in TrainConfig(recipe="kitti").resolve().to_dict()  # cell keys stay the same
    # a recipe whose depth has no code 65535 does not take the authors' reading from their card
    assert TrainConfig(recipe="synthia", weights=AUTHORS).resolve().depth_saturated is None


def test_bad_readings_are_refused(registry):
    with pytest.raises(ValueError, match="depth_saturated must be None, 'invalid' or 'max', got 'far'"):
        TrainConfig(recipe="kitti", depth_saturated="far")
    with pytest.raises(ValueError, match="recipe 'synthia': its depth has no 16-bit code 65535"):
        get_recipe("synthia").datasets(registry, saturated="max")
    with pytest.raises(ValueError, match="saturated must be None, 'invalid' or 'max', got 'far'"):
        get_recipe("kitti").datasets(registry, saturated="far")
    with pytest.raises(ValueError, match="saturated must be 'invalid' or 'max', got None"):
        KittiRoad(registry, saturated=None)
    card = json.loads((registry / AUTHORS / "card.json").read_text())
    card["input"]["depth_saturated"] = 65.535
    with pytest.raises(zoo.WeightsError, match="input.depth_saturated must be 'invalid' or 'max'"):
        zoo.hub.ModelCard.from_dict(card)


def test_a_run_of_the_authors_reading_keeps_it_through_checkpoint_and_registry(
    data_root, depth_at_pixel, capsys, tmp_path, registry
):
    from sne_kornia.engine import build_model, register_run
    from sne_kornia.engine.checkpoint import CHECKPOINT_FORMAT, atomic_save

    # a run fine-tuned from the authors' weights: its configuration records their reading (resolve, above)
    cfg = TrainConfig(recipe="kitti", arch="unet", setup="rgb", model_kwargs={"base_width": 4}, size=(32, 64))
    cfg.depth_saturated = "max"
    state = {"format": CHECKPOINT_FORMAT, "config": cfg.to_dict(), "model": build_model(cfg).state_dict(), "epoch": 1}
    best = atomic_save(state, tmp_path / "run" / "best.pt")
    metrics, err = evaluate(capsys, "--checkpoint", str(best), "--data-root", str(data_root))
    assert metrics["depth_saturated"] == "max" and "65535 read as 65.535 m" in err and str(best) in err
    assert depth_at_pixel and all(d == pytest.approx(65.535) for d in depth_at_pixel)
    card = register_run(best, "run-of-max", root=tmp_path / "reg")
    assert card.input["depth_saturated"] == "max" and card.input["size"] == [32, 64]


def test_the_readings_and_the_train_option_are_one_list():
    import argparse

    from sne_kornia.cli import _choices
    from sne_kornia.cli.train import build_parser, given_fields
    from sne_kornia.data.kitti import SATURATED_CHOICES
    from zoo.hub import cards

    assert _choices.DEPTH_SATURATED == SATURATED_CHOICES == cards._DEPTH_READINGS
    args = build_parser(argparse.ArgumentParser()).parse_args(["--recipe", "kitti", "--depth-saturated", "max"])
    assert given_fields(args)["depth_saturated"] == "max"


def test_a_run_saved_before_the_field_keeps_its_reading_on_resume(tmp_path):
    # A run from the authors' weights saved before depth_saturated existed read 65535 as invalid: resuming it must
    # not switch to the card's 65.535 m mid-run; a run without weights has nothing to fill.
    from sne_kornia.engine.runs import resume_config

    for weights, expected in (("authors-roadseg", "invalid"), (None, None)):
        run = tmp_path / f"run-{weights}"
        run.mkdir()
        saved = TrainConfig(arch="roadseg", setup="sne-rgbd", recipe="kitti", weights=weights).to_dict()
        assert "depth_saturated" not in saved
        (run / "config.json").write_text(json.dumps(saved))
        assert resume_config(run).depth_saturated == expected
        assert resume_config(run, depth_saturated="max").depth_saturated == "max"
