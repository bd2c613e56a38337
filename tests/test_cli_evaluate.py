"""``sne-kornia evaluate``: registry names, --model-kwargs, --recipe selecting its data, percent in the line and
fractions in the JSON; ``kitti evaluate`` keeps the same rule."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from sne_kornia.cli import main
from sne_kornia.engine import TrainConfig, build_model
from sne_kornia.engine.checkpoint import CHECKPOINT_FORMAT, atomic_save
from sne_kornia.engine.recipes import get_recipe

pytestmark = pytest.mark.usefixtures("one_thread", "tiny_net", "registry_root")


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    from sne_kornia.synth import generate_dataset

    root = tmp_path_factory.mktemp("data") / "synthetic"
    generate_dataset(root, 6, size=(32, 64), seed=0, progress=False, workers=1)
    return root


@pytest.fixture
def checkpoint(tmp_path, data_root, tiny_net) -> Path:
    """A run's best.pt (an untrained tiny network) on the synthetic recipe with its data in ``data_root``."""
    import torch

    torch.manual_seed(0)
    cfg = TrainConfig(recipe="synthetic", arch=tiny_net, setup="rgb", data_root=str(data_root), device="cpu")
    cfg = cfg.resolve()
    cfg.size = (32, 64)
    # large weights: the untrained network's answer varies from pixel to pixel (not all road), so input changes show
    weights = {k: 10 * v if v.is_floating_point() else v for k, v in build_model(cfg).state_dict().items()}
    state = {"format": CHECKPOINT_FORMAT, "config": cfg.to_dict(), "model": weights, "epoch": 3}
    return atomic_save(state, tmp_path / "run" / "best.pt")


def scores(capsys, argv: list[str]) -> dict:
    assert main([*argv, "--json", "--device", "cpu", "--no-progress"]) == 0
    return json.loads(capsys.readouterr().out)


def test_line_in_percent_json_in_fractions(checkpoint, capsys, tmp_path):
    assert main(["evaluate", "--checkpoint", str(checkpoint), "-o", str(tmp_path / "m.json"), "--no-progress"]) == 0
    line = capsys.readouterr().out
    saved = json.loads((tmp_path / "m.json").read_text())
    assert 0 <= saved["fscore"] <= 1 and saved["epoch"] == 3
    match = re.search(r"F (\d+\.\d\d) .*\(%, (\d+) frames\)", line)
    assert match and float(match[1]) == pytest.approx(100 * saved["fscore"], abs=0.006)
    assert int(match[2]) == saved["frames"]


def test_a_registry_name_scores_as_its_checkpoint(checkpoint, capsys):
    from sne_kornia.engine import register_run

    register_run(checkpoint, "tiny-run")
    by_file = scores(capsys, ["evaluate", "--checkpoint", str(checkpoint)])
    by_name = scores(capsys, ["evaluate", "--weights", "tiny-run"])
    assert by_name["checkpoint"] == "registry entry 'tiny-run'" and by_name["epoch"] == 3
    for key in ("tp", "fp", "fn", "tn", "frames", "fscore"):
        assert by_name[key] == by_file[key], key
    assert main(["evaluate", "--weights", "tiny-runn", "--no-progress"]) == 2
    assert "did you mean tiny-run" in capsys.readouterr().err


def test_model_kwargs_reach_the_network(checkpoint, capsys):
    plain = scores(capsys, ["evaluate", "--checkpoint", str(checkpoint)])
    other = scores(
        capsys, ["evaluate", "--checkpoint", str(checkpoint), "--model-kwargs", '{"rgb_normalization": "none"}']
    )
    assert (plain["tp"], plain["fp"]) != (other["tp"], other["fp"])
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--model-kwargs", '{"width": 3}', "--no-progress"]) == 2
    assert "width" in capsys.readouterr().err


def test_a_recipe_given_selects_its_data(checkpoint, data_root, capsys):
    # the run's folder is not used for another recipe: kitti's default folder is looked for (and is absent here)
    kitti_root = get_recipe("kitti").data_root
    assert not Path(kitti_root).exists()
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--recipe", "kitti", "--no-progress"]) == 2
    assert kitti_root in capsys.readouterr().err
    # with --data-root the recipe reads that folder (the synthetic set is in the KITTI layout)
    got = scores(
        capsys, ["evaluate", "--checkpoint", str(checkpoint), "--recipe", "kitti", "--data-root", str(data_root)]
    )
    assert got["frames"] >= 1


def test_kitti_table_in_percent_json_in_fractions(tmp_path, capsys):
    import numpy as np

    from sne_kornia.io import write_image
    from sne_kornia.kitti.ground_truth import encode_kitti_gt

    gt_dir, pred = tmp_path / "training" / "gt_image_2", tmp_path / "pred"
    label = np.zeros((8, 12), np.int64)
    label[4:] = 1
    write_image(gt_dir / "um_road_000000.png", encode_kitti_gt(label))
    write_image(pred / "um_road_000000.png", (label * 200).astype(np.uint8))
    assert main(["kitti", "evaluate", "--pred", str(pred), "--gt", str(tmp_path), "--no-progress"]) == 0
    table = capsys.readouterr().out
    assert "in %" in table and re.search(r"um_road\s+1/1\s+100\.00", table)
    assert main(["kitti", "evaluate", "--pred", str(pred), "--gt", str(tmp_path), "--json", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["um_road"]["maxf"] == pytest.approx(1.0)
