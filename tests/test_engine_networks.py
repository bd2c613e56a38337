"""Every network of the zoo through the engine: train, the networks' hooks, resume, and the with-SNE pairing."""

from __future__ import annotations

import json

import pytest

import zoo
from sne_kornia.engine import TrainConfig, resume_config, train
from sne_kornia.engine.checkpoint import load_checkpoint

#: The cheapest configuration of each network that still has its structure.
TINY = {
    "deeplabv3plus": {"backbone": "resnet18"},
    "unet": {"model_kwargs": {"base_width": 4}},
    "segnet": {"model_kwargs": {"width": 0.125}},
    "denseaspp": {"backbone": "densenet_tiny"},
    "gscnn": {"backbone": "resnet18", "model_kwargs": {"aspp_channels": 16, "output_stride": 16}},
    "dupsampling": {"backbone": "resnet18", "model_kwargs": {"decoder_channels": 16, "code_channels": 16}},
    "fusenet": {"model_kwargs": {"width": 0.125}},
    "rtfnet": {"backbone": "resnet18"},
    "mfnet": {"model_kwargs": {"rgb_widths": (8, 8, 8, 8, 8), "aux_widths": (4, 4, 4, 4, 4)}},
    "dacnn": {"model_kwargs": {"width": 0.125, "head_channels": 16}},
    "roadseg": {"backbone": "resnet18"},
}


def test_every_network_has_a_tiny_configuration():
    assert set(TINY) == set(zoo.list_models())


def _cfg(tmp_path, name, setup, **kw):
    spec = TINY[name]
    fields = dict(
        arch=name,
        setup=setup,
        backbone=spec.get("backbone"),
        model_kwargs=dict(spec.get("model_kwargs", {})),
        size=(32, 64),
        epochs=1,
        batch_size=2,
        optimizer="adamw",
        lr=1e-3,
        augment=False,
        progress=False,
        device="cpu",
        run_dir=str(tmp_path / f"{name}-{setup}"),
    )
    return TrainConfig(**{**fields, **kw})


def _fusion_setup(name: str) -> str:
    return "sne-rgbd" if "sne-rgbd" in zoo.supported_setups(name) else "sne-depth"


@pytest.mark.parametrize("name", sorted(TINY))
def test_trains_resumes_and_scores(name, tmp_path, toy_sets):
    setup = _fusion_setup(name)
    cfg = _cfg(tmp_path, name, setup, max_steps=2)
    first = train(cfg, datasets=toy_sets(4, 2, 2))
    assert first.test_metrics is not None and 0.0 <= first.test_metrics["fscore"] <= 1.0
    assert load_checkpoint(first.last_checkpoint)["step"] == 2
    # best.pt leaves the optimiser out; last.pt keeps it for a resume
    assert "optimizer" not in load_checkpoint(first.best_checkpoint) and "optimizer" in load_checkpoint(
        first.last_checkpoint
    )
    resumed = train(
        resume_config(first.run_dir, max_steps=4, epochs=2), resume=first.run_dir, datasets=toy_sets(4, 2, 2)
    )
    assert load_checkpoint(resumed.last_checkpoint)["step"] == 4
    log = [json.loads(x) for x in (resumed.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2]


def test_hooks_are_called_by_the_trainer(tmp_path, toy_sets, monkeypatch):
    """GSCNN's boundary loss enters the training loss; DUpsampling's reconstruction is fitted before the first
    step of a new run and not again on resume."""
    from sne_kornia.engine.trainer import Trainer

    calls = {"aux": 0, "fit": 0}
    real_aux = zoo.SegmentationModel.auxiliary_loss
    real_fit = zoo.SegmentationModel.fit_before_training

    def aux(self, logits, batch):
        calls["aux"] += 1
        return real_aux(self, logits, batch)

    def fit(self, items):
        calls["fit"] += 1
        return real_fit(self, items)

    monkeypatch.setattr(zoo.SegmentationModel, "auxiliary_loss", aux)
    monkeypatch.setattr(zoo.SegmentationModel, "fit_before_training", fit)
    train(_cfg(tmp_path, "gscnn", "rgb", max_steps=2), datasets=toy_sets(4, 2, 0))
    assert calls == {"aux": 2, "fit": 0}
    run = train(_cfg(tmp_path, "dupsampling", "rgb", max_steps=2), datasets=toy_sets(4, 2, 0))
    assert calls["fit"] == 1
    before = load_checkpoint(run.last_checkpoint)["model"]
    fitted = [k for k in before if "reconstruction" in k or "upsample" in k.lower()]
    assert fitted, "DUpsampling keeps its fitted matrix in the checkpoint"
    Trainer(resume_config(run.run_dir, max_steps=4, epochs=2), _info(), resume=run.run_dir, datasets=toy_sets(4, 2, 0))
    assert calls["fit"] == 1  # not refitted on resume: the fitted buffer comes from last.pt


def _info():
    from sne_kornia.engine.distributed import init_distributed

    return init_distributed("cpu")


def test_auxiliary_loss_changes_the_training_loss(tmp_path, toy_sets, monkeypatch):
    runs = {}
    for weight in (0.0, 20.0):
        cfg = _cfg(tmp_path / str(weight), "gscnn", "rgb", max_steps=2)
        cfg.model_kwargs["edge_weight"] = weight
        cfg.model_kwargs["attention_weight"] = 0.0 if weight == 0 else 1.0
        run = train(cfg, datasets=toy_sets(4, 2, 0))
        runs[weight] = json.loads((run.run_dir / "metrics.jsonl").read_text().splitlines()[0])["train_loss"]
    assert runs[20.0] > runs[0.0]


def test_a_too_small_last_batch_is_dropped(tmp_path, toy_sets):
    # 5 training frames, batch 2: the last batch of one would break a BatchNorm after global pooling
    run = train(_cfg(tmp_path, "deeplabv3plus", "rgb"), datasets=toy_sets(5, 2, 0))
    assert load_checkpoint(run.last_checkpoint)["step"] == 2


def test_resume_uses_and_records_the_new_learning_rate(tmp_path, toy_sets):
    cfg = _cfg(tmp_path, "unet", "rgb", epochs=1, lr=0.5)
    run = train(cfg, datasets=toy_sets(4, 2, 0))
    resumed = train(resume_config(run.run_dir, epochs=2, lr=0.01), resume=run.run_dir, datasets=toy_sets(4, 2, 0))
    last = load_checkpoint(resumed.last_checkpoint)
    assert all(g["lr"] == pytest.approx(0.01) for g in last["optimizer"]["param_groups"])
    log = [json.loads(x) for x in (resumed.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["lr"] == pytest.approx(0.01)
    assert json.loads((run.run_dir / "config.json").read_text())["lr"] == pytest.approx(0.01)
    with pytest.raises(ValueError, match="trained with 'adamw'"):
        train(resume_config(run.run_dir, epochs=3, optimizer="sgd"), resume=run.run_dir, datasets=toy_sets(4, 2, 0))


def test_warmup_then_cosine_schedule():
    from sne_kornia.engine.optim import lr_lambda as _lr_lambda

    cfg = TrainConfig(arch="unet", setup="rgb", schedule="cosine", warmup_steps=10, lr=1.0)
    f = _lr_lambda(cfg, total_steps=110, steps_per_epoch=10)
    assert f(0) == pytest.approx(0.01) and f(5) == pytest.approx(0.505) and f(10) == pytest.approx(1.0)
    assert f(60) == pytest.approx(0.5) and f(110) == pytest.approx(0.0, abs=1e-12)
    assert TrainConfig(arch="unet", setup="rgb", optimizer="adamw").optimizer == "adamw"
    with pytest.raises(ValueError, match="optimizer must be one of"):
        TrainConfig(arch="unet", setup="rgb", optimizer="lion")
    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        TrainConfig(arch="unet", setup="rgb", max_steps=0)


def test_garbage_config_json_names_the_file(tmp_path):
    path = tmp_path / "config.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match=r"config\.json is not valid JSON"):
        TrainConfig.load(path)
    path.write_text(json.dumps({"arch": "unet", "colour": "red"}))
    with pytest.raises(ValueError, match=r"config\.json is not a valid TrainConfig.*colour"):
        TrainConfig.load(path)
