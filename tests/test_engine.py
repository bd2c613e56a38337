from __future__ import annotations

import json
import math

import pytest
import torch

from sne_kornia.engine import (
    CheckpointError,
    NonFiniteLossError,
    TrainConfig,
    Trainer,
    atomic_save,
    evaluate,
    freespace_loss,
    load_checkpoint,
    model_from_checkpoint,
    resume_config,
    train,
)
from sne_kornia.engine.loaders import ResizeSample
from sne_kornia.metrics import freespace_metrics

# The tiny network and toy data come from conftest.py (engine_toys.py).
pytestmark = pytest.mark.usefixtures("one_thread", "tiny_net")


def test_overfits_a_few_images(tmp_path, tiny_cfg, toy_sets, toy_road):
    result = train(tiny_cfg(tmp_path, epochs=8), datasets=toy_sets())
    log = [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(log) == 8
    assert log[-1]["train_loss"] < 0.6 * log[0]["train_loss"]
    assert max(r["val_fscore"] for r in log) > log[0]["val_fscore"]
    assert result.val_metrics["fscore"] > 0.9
    assert result.best_epoch == max(range(1, 9), key=lambda e: (log[e - 1]["val_fscore"], -e))
    # test scores come from the BEST checkpoint
    assert result.test_metrics["epoch"] == result.best_epoch
    assert result.test_metrics["fscore"] > 0.9
    for name in ("config.json", "best.pt", "last.pt", "metrics.csv", "result.json"):
        assert (result.run_dir / name).is_file(), name
    saved = json.loads((result.run_dir / "config.json").read_text())
    assert saved["lr"] == 0.5 and saved["momentum"] == 0.9 and saved["weight_decay"] == 5e-4
    header = (result.run_dir / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"epoch", "train_loss", "val_fscore", "images_per_s"} <= set(header)
    # evaluate() of the best checkpoint on the test data reproduces the run's test metrics
    again = evaluate(result.best_checkpoint, dataset=toy_road(3, seed=3), progress=False, device="cpu")
    assert again["fscore"] == pytest.approx(result.test_metrics["fscore"], abs=1e-12)


def test_resume_equals_uninterrupted_run(tmp_path, monkeypatch, tiny_cfg, toy_sets):
    kw = dict(epochs=4, schedule="poly", seed=3, augment=True, workers=1)
    full = train(tiny_cfg(tmp_path / "a", **kw), datasets=toy_sets())

    # the same run, killed at the start of its third epoch (after epoch 2's checkpoint)
    real_epoch = Trainer.train_one_epoch

    def crash_in_epoch_3(self, epoch):
        if epoch == 2:
            raise KeyboardInterrupt("simulated crash")
        return real_epoch(self, epoch)

    monkeypatch.setattr(Trainer, "train_one_epoch", crash_in_epoch_3)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_cfg(tmp_path / "b", **kw), datasets=toy_sets())
    monkeypatch.setattr(Trainer, "train_one_epoch", real_epoch)
    run_dir = tmp_path / "b" / "run"
    assert load_checkpoint(run_dir / "last.pt")["epoch"] == 2
    resumed = train(resume_config(run_dir), resume=run_dir, datasets=toy_sets())
    a = load_checkpoint(full.last_checkpoint)
    b = load_checkpoint(resumed.last_checkpoint)
    assert a["epoch"] == b["epoch"] == 4 and a["step"] == b["step"]
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    assert a["optimizer"]["state"].keys() == b["optimizer"]["state"].keys()
    assert full.val_metrics == resumed.val_metrics and full.test_metrics == resumed.test_metrics
    assert a["early_stopping"] == b["early_stopping"]
    log = [json.loads(x) for x in (resumed.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2, 3, 4]


def test_existing_run_dir_is_not_overwritten(tmp_path, tiny_cfg, toy_sets):
    cfg = tiny_cfg(tmp_path, epochs=1)
    train(cfg, datasets=toy_sets(2, 1, 0))
    with pytest.raises(ValueError, match="--resume"):
        train(cfg, datasets=toy_sets(2, 1, 0))
    train(tiny_cfg(tmp_path, epochs=1, overwrite=True), datasets=toy_sets(2, 1, 0))


def test_model_from_checkpoint_rebuilds_the_trained_network(tmp_path, tiny_cfg, toy_sets, toy_road):
    result = train(tiny_cfg(tmp_path, epochs=1), datasets=toy_sets(2, 1, 0))
    model, cfg, ckpt = model_from_checkpoint(result.run_dir)  # a run folder means its best.pt
    assert cfg.arch == "tiny_engine_net" and ckpt["path"] == str(result.best_checkpoint) and not model.training
    x = {k: v[None] for k, v in toy_road(1)[0].items() if k in ("rgb", "depth", "camera_matrix")}
    again, _, _ = model_from_checkpoint(load_checkpoint(result.best_checkpoint))  # a checkpoint already read
    torch.testing.assert_close(again(x), model(x), rtol=0, atol=0)
    for key, value in ckpt["model"].items():
        assert torch.equal(model.state_dict()[key], value), key
    with pytest.raises(CheckpointError, match="not an sne-kornia"):
        model_from_checkpoint({"config": ckpt["config"], "model": ckpt["model"]})


def test_early_stopping_on_val_fscore(tmp_path, tiny_cfg, toy_sets):
    # lr so small that nothing changes the prediction: the F-score cannot improve after epoch 1
    result = train(tiny_cfg(tmp_path, epochs=10, patience=2, lr=1e-9), datasets=toy_sets(4, 2, 0))
    assert result.stopped_early and result.epochs_run == 3 and result.best_epoch == 1
    assert result.test_metrics is None


def test_interrupted_checkpoint_write_keeps_the_last_good_one(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    atomic_save({"format": "sne-kornia-checkpoint/1", "epoch": 1, "w": torch.arange(5)}, path)

    real_save = torch.save

    def crashing_save(obj, f, *a, **k):
        f.write(b"PK\x03\x04partial bytes of a checkpoint")
        f.flush()
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="simulated"):
        atomic_save({"format": "sne-kornia-checkpoint/1", "epoch": 2}, path)
    monkeypatch.setattr(torch, "save", real_save)
    ckpt = load_checkpoint(path)
    assert ckpt["epoch"] == 1 and torch.equal(ckpt["w"], torch.arange(5))
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]  # no temp file left


def test_truncated_or_foreign_checkpoint_raises_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(bad)
    torch.save({"w": torch.ones(1)}, tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="not an sne-kornia"):
        load_checkpoint(tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path, tiny_cfg, toy_sets):
    # 3 training images, batch 1: 3 steps per epoch; the forward turns NaN at the 5th call (epoch 2, step 2),
    # caught at the epoch's end (the check runs every few steps, not at each one), before any checkpoint
    cfg = tiny_cfg(tmp_path, epochs=3, batch_size=1, model_kwargs={"nan_after": 4})
    with pytest.raises(NonFiniteLossError, match=r"epoch 2, between global steps 4 and 6.*last\.pt \(epoch 1\)"):
        train(cfg, datasets=toy_sets(3, 1, 0))
    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ckpt["epoch"] == 1
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values() if v.is_floating_point())


def test_loss_of_an_all_ignored_batch_is_zero_not_nan():
    logits = torch.randn(1, 2, 3, 4, requires_grad=True)
    assert freespace_loss(logits, torch.full((1, 3, 4), 255)).item() == 0.0
    label = torch.randint(0, 2, (1, 3, 4))
    assert freespace_loss(logits, label).item() == pytest.approx(
        torch.nn.functional.cross_entropy(logits, label).item()
    )


@pytest.mark.parametrize("schedule", ["poly", "step", "cosine"])
def test_lr_schedules_decay(tmp_path, schedule, tiny_cfg, toy_sets):
    result = train(tiny_cfg(tmp_path, epochs=3, schedule=schedule, step_epochs=1, lr=0.1), datasets=toy_sets(4, 1, 0))
    lrs = [json.loads(x)["lr"] for x in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert lrs[0] < 0.1 and lrs[-1] < lrs[0]
    if schedule == "step":
        assert lrs[0] == pytest.approx(0.01)


def test_resize_sample_keeps_labels_discrete_and_the_original_size(toy_road):
    s = toy_road(1)[0]
    r = ResizeSample((16, 32))(s)
    assert r["rgb"].shape == (3, 16, 32) and r["depth"].shape == (1, 16, 32) and r["label"].shape == (16, 32)
    assert set(r["label"].unique().tolist()) <= {0, 1, 255}
    assert r["camera_matrix"][0, 0].item() == pytest.approx(20.0)
    assert r["original_size"] == (32, 64)
    assert ResizeSample((32, 64))(s) is s


def test_config_validation_and_roundtrip(tmp_path):
    with pytest.raises(ValueError, match="setup"):
        TrainConfig(setup="rgb-d")
    with pytest.raises(ValueError, match="HxW"):
        TrainConfig(size="384by1248")
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="linear")
    cfg = TrainConfig(recipe="kitti", size="64x96")
    cfg.save(tmp_path / "c.json")
    assert TrainConfig.load(tmp_path / "c.json") == cfg
    r = cfg.resolve()
    assert r.epochs is not None and r.size == (64, 96) and r.patience is not None
    with pytest.raises(KeyError, match="unknown TrainConfig"):
        TrainConfig.from_dict({"lrr": 1})


def test_metrics_match_a_direct_confusion_matrix(tmp_path, tiny_cfg, toy_sets):
    result = train(tiny_cfg(tmp_path, epochs=1), datasets=toy_sets(2, 3, 0))
    m = result.val_metrics
    assert m["frames"] == 3
    assert freespace_metrics(torch.tensor([[m["tn"], m["fp"]], [m["fn"], m["tp"]]]))["fscore"] == m["fscore"]
    assert m["tp"] + m["fp"] + m["fn"] + m["tn"] == 3 * 32 * 62  # two ignored columns per image
    assert not math.isnan(m["fscore"])


def test_split_names_is_seeded_disjoint_and_complete():
    from sne_kornia.engine.recipes import get_recipe, list_recipes, split_names

    names = [f"uu_{i:06d}" for i in range(20)]
    a, b = split_names(names, 0.2, 0.2, seed=0), split_names(list(reversed(names)), 0.2, 0.2, seed=0)
    assert a == b
    assert sorted(a["train"] + a["val"] + a["test"]) == names
    assert split_names(names, 0.2, 0.2, seed=1) != a
    with pytest.raises(ValueError, match="training frame"):
        split_names(names[:2], 0.5, 0.4)
    assert {"kitti", "synthia", "r2d", "synthetic"} <= set(list_recipes())
    assert get_recipe("kitti").size == (384, 1248)
    with pytest.raises(KeyError, match="known recipes"):
        get_recipe("cityscapes")


def test_resolved_config_records_the_sne_settings():
    from sne_kornia.engine import TrainConfig
    from sne_kornia.normals.estimate import DEFAULT_KERNEL, DEFAULT_METHOD

    # Every setting that rebuilds the estimator is recorded, not only method / kernel / size (#10.13).
    everything = {
        "method": DEFAULT_METHOD,
        "kernel": DEFAULT_KERNEL,
        "kernel_size": 3,
        "input_type": "depth",
        "orientation": "camera",
    }
    cfg = TrainConfig(arch="roadseg", setup="sne-rgbd", size=(32, 64)).resolve()
    assert cfg.model_kwargs["sne"] == everything
    mine = TrainConfig(arch="roadseg", setup="sne-rgbd", model_kwargs={"sne": {"method": "sne"}}).resolve()
    assert mine.model_kwargs["sne"] == {**everything, "method": "sne"}
    official = TrainConfig(arch="roadseg", setup="sne-rgbd", model_kwargs={"sne": {"official": True}}).resolve()
    assert official.model_kwargs["sne"] == {"official": True}
    assert "sne" not in TrainConfig(arch="roadseg", setup="rgbd").resolve().model_kwargs
