"""Issue #10, engine parts: non-finite weights are neither written nor used (.1), non-finite logits are an error in
evaluation and validation (.2), a failed checkpoint write is one clear error naming the file (.11), and killed
writes' temporaries are swept (.12)."""

from __future__ import annotations

import errno
import os
import time

import pytest
import torch
from torch import nn

from sne_kornia.engine import TrainConfig, Trainer, evaluate, load_checkpoint, model_from_checkpoint, train
from sne_kornia.engine import checkpoint as ckpt_module
from sne_kornia.engine.checkpoint import (
    CheckpointError,
    CheckpointWriteError,
    NonFiniteCheckpointError,
    atomic_save,
    check_finite_state,
    first_non_finite,
    sweep_stale_temporaries,
)
from sne_kornia.engine.distributed import DistInfo
from sne_kornia.engine.evaluate import NonFiniteLogitsError, evaluate_model
from sne_kornia.engine.loaders import make_eval_loader

pytestmark = pytest.mark.usefixtures("one_thread", "tiny_net")


def _trained_run(tmp_path, tiny_cfg, toy_sets, **kw):
    return train(tiny_cfg(tmp_path, epochs=1, **kw), datasets=toy_sets(2, 2, 0))


def _broken_copy(src, dst, scale: float | None = None):
    """``src`` saved by hand (not through atomic_save) with one weight NaN, or every weight times ``scale``."""
    ckpt = torch.load(src, weights_only=True)
    name = next(k for k, v in ckpt["model"].items() if v.is_floating_point())
    if scale is None:
        ckpt["model"][name].view(-1)[0] = float("nan")
    else:
        ckpt["model"] = {k: v * scale if v.is_floating_point() else v for k, v in ckpt["model"].items()}
    torch.save(ckpt, dst)
    return name


def test_first_non_finite_names_the_place():
    state = {"model": {"a": torch.ones(2), "n": torch.tensor(3)}, "optimizer": {"state": {0: [torch.zeros(1)]}}}
    assert first_non_finite(state) is None
    state["optimizer"]["state"][0][0][0] = float("inf")
    where, t = first_non_finite(state)
    assert where == "optimizer/state/0/0" and t is state["optimizer"]["state"][0][0]
    with pytest.raises(NonFiniteCheckpointError, match=r"checkpoint x\.pt holds non-finite.*optimizer/state/0/0"):
        check_finite_state(state, "x.pt")


def test_a_checkpoint_with_non_finite_weights_is_not_written(tmp_path):
    path = tmp_path / "last.pt"
    good = {"format": ckpt_module.CHECKPOINT_FORMAT, "epoch": 3, "model": {"w": torch.ones(4)}}
    atomic_save(good, path)
    bad = {**good, "epoch": 4, "model": {"w": torch.tensor([1.0, float("nan"), float("inf"), 2.0])}}
    with pytest.raises(NonFiniteCheckpointError) as info:
        atomic_save(bad, path)
    msg = str(info.value)
    assert str(path) in msg and "'model/w' has 2 non-finite values of 4 (1 NaN)" in msg
    assert "left as it was (it holds epoch 3)" in msg
    assert load_checkpoint(path)["epoch"] == 3 and sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]
    with pytest.raises(NonFiniteCheckpointError, match=r"new\.pt was not written"):
        atomic_save(bad, tmp_path / "new.pt")
    assert not (tmp_path / "new.pt").exists()
    atomic_save(bad, tmp_path / "forensics.pt", check_finite=False)  # possible, on request


def test_trainer_refuses_to_save_broken_weights_and_keeps_the_good_checkpoint(tmp_path, tiny_cfg, toy_sets):
    run = _trained_run(tmp_path, tiny_cfg, toy_sets).run_dir
    cfg = TrainConfig.load(run / "config.json")
    trainer = Trainer(cfg, DistInfo(), resume=run, datasets=toy_sets(2, 2, 0))
    with torch.no_grad():
        next(trainer.model.parameters()).fill_(float("nan"))  # what a diverged last step leaves
    trainer.epoch = 2
    with pytest.raises(NonFiniteCheckpointError, match=r"last\.pt: the weights are not finite .*holds epoch 1"):
        trainer._save(improved=True)
    assert load_checkpoint(run / "last.pt")["epoch"] == 1 and load_checkpoint(run / "best.pt")["epoch"] == 1


def test_evaluate_and_predict_refuse_a_checkpoint_with_non_finite_weights(tmp_path, tiny_cfg, toy_sets, toy_road):
    run = _trained_run(tmp_path, tiny_cfg, toy_sets).run_dir
    bad = tmp_path / "diverged.pt"
    name = _broken_copy(run / "best.pt", bad)
    for read in (
        lambda: evaluate(bad, dataset=toy_road(2), device="cpu", progress=False),
        lambda: model_from_checkpoint(bad),  # predict, register and the demo rebuild through this
        lambda: load_checkpoint(bad),
    ):
        with pytest.raises(NonFiniteCheckpointError, match=rf"checkpoint {bad} holds non-finite.*model/{name}"):
            read()
    assert load_checkpoint(bad, check_finite=False)["epoch"] == 1


def test_evaluate_names_the_checkpoint_whose_logits_overflow(tmp_path, tiny_cfg, toy_sets, toy_road):
    # finite weights whose logits overflow to inf: the weights check passes, the logits check catches it
    run = _trained_run(tmp_path, tiny_cfg, toy_sets).run_dir
    huge = tmp_path / "huge.pt"
    _broken_copy(run / "best.pt", huge, scale=1e30)
    with pytest.raises(NonFiniteLogitsError, match=rf"evaluate test: checkpoint {huge} gives non-finite logits.*um_0"):
        evaluate(huge, dataset=toy_road(2), device="cpu", progress=False)


class _NaNModel(nn.Module):
    def __init__(self, rows=(1,)):
        super().__init__()
        self.rows = list(rows)
        self.w = nn.Parameter(torch.zeros(()))

    def forward(self, batch):
        out = torch.zeros(batch["rgb"].shape[0], 2, *batch["rgb"].shape[-2:]) + self.w
        out[self.rows, 0, 0, 0] = float("nan")
        return out


def test_evaluate_model_raises_on_nan_logits_and_names_the_frames(toy_road):
    loader = make_eval_loader(toy_road(3), 3, DistInfo(), 0)
    model = _NaNModel(rows=[1]).train()
    with pytest.raises(NonFiniteLogitsError, match=r"val: the model \(_NaNModel\) gives non-finite .*1 NaN/inf values"):
        evaluate_model(model, loader, "cpu", desc="val")
    assert model.training  # restored
    with pytest.raises(NonFiniteLogitsError, match=r"run/best\.pt gives .* 1 frames: um_000001"):
        evaluate_model(model, loader, "cpu", source="run/best.pt")
    assert evaluate_model(_NaNModel(rows=[]), loader, "cpu")["frames"] == 3


def test_validation_during_training_refuses_nan_logits(tmp_path, tiny_cfg, toy_sets, monkeypatch):
    net = toy_sets.__globals__["TinyEngineNet"]  # engine_toys.py, loaded by path
    real = net.forward
    nan = float("nan")
    monkeypatch.setattr(net, "forward", lambda self, x, aux=None: real(self, x, aux) * (1.0 if self.training else nan))
    with pytest.raises(NonFiniteLogitsError, match=r"validate: the model .*gives non-finite logits"):
        train(tiny_cfg(tmp_path, epochs=1), datasets=toy_sets(2, 2, 0))
    assert not (tmp_path / "run" / "last.pt").exists()  # no checkpoint claims a score it does not have


# -- write errors ---------------------------------------------------------------------------------------------


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text and "inline_container" not in text
    return text


def test_disk_full_is_one_line_naming_the_file(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    atomic_save({"epoch": 1}, path)

    def full(obj, f, *a, **k):
        f.write(b"PK partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(CheckpointWriteError) as info:
        atomic_save({"epoch": 2, "w": torch.ones(3)}, path)
    text = _one_line(info.value)
    assert text.startswith(f"cannot write checkpoint {path}: No space left on device") and "left as it was" in text
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert isinstance(info.value, OSError) and isinstance(info.value, ValueError)  # the CLI's exit 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]
    assert torch.load(path, weights_only=True)["epoch"] == 1


def test_torch_writer_error_on_a_full_disk_is_reported_as_such(tmp_path, monkeypatch):
    # torch's own writer turns a short write into "unexpected pos" RuntimeErrors; the free space tells why
    def torn(obj, f, *a, **k):
        raise RuntimeError("[enforce fail at inline_container.cc:664] . unexpected pos 64 vs 0\nmore lines")

    monkeypatch.setattr(torch, "save", torn)
    monkeypatch.setattr(ckpt_module.shutil, "disk_usage", lambda p: _Usage(10))
    with pytest.raises(CheckpointWriteError) as info:
        atomic_save({"w": torch.ones(1000)}, tmp_path / "best.pt")
    text = _one_line(info.value)
    assert "no space left on device (torch's writer failed: unexpected pos 64 vs 0)" in text
    assert "10 bytes free there, about 3.9 KiB needed" in text
    assert info.value.errno == errno.ENOSPC and list(tmp_path.iterdir()) == []


class _Usage:
    def __init__(self, free):
        self.free = free


def test_read_only_folder_is_one_line_naming_the_file(tmp_path, monkeypatch):
    # root ignores permission bits, so the refusal is simulated where the OS would raise it
    def denied(*a, **k):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(ckpt_module.tempfile, "mkstemp", denied)
    with pytest.raises(CheckpointWriteError) as info:
        atomic_save({"epoch": 1}, tmp_path / "run" / "last.pt")
    assert _one_line(info.value) == f"cannot write checkpoint {tmp_path / 'run' / 'last.pt'}: Permission denied; " + (
        f"{tmp_path / 'run' / 'last.pt'} was not written"
    )
    assert info.value.errno == errno.EACCES


def test_ctrl_c_during_a_write_leaves_no_temporary(tmp_path, monkeypatch):
    def interrupted(obj, f, *a, **k):
        f.write(b"PK partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_save({"epoch": 1}, tmp_path / "last.pt")
    assert list(tmp_path.iterdir()) == []


# -- stale temporaries ----------------------------------------------------------------------------------------


def _old(path, age_s=60.0):
    t = time.time() - age_s
    os.utime(path, (t, t))
    return path


def test_sweep_removes_killed_writes_only(tmp_path):
    stale = tmp_path / ".last.pt.k3j_9xq2.tmp"
    stale.write_bytes(b"PK torn")
    _old(stale)
    fresh = tmp_path / ".best.pt.a1b2c3d4.tmp"
    fresh.write_bytes(b"PK being written")
    keep = [tmp_path / "last.pt", tmp_path / "notes.tmp", tmp_path / ".hidden.tmp", tmp_path / "metrics.csv"]
    for p in keep:
        p.write_bytes(b"x")
        _old(p)
    assert sweep_stale_temporaries(tmp_path) == [stale]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([fresh.name] + [p.name for p in keep])
    assert sweep_stale_temporaries(tmp_path / "missing") == []


@pytest.mark.skipif(ckpt_module.fcntl is None, reason="the lock needs fcntl (POSIX)")
def test_sweep_keeps_a_temporary_a_live_write_holds(tmp_path):
    live = tmp_path / ".last.pt.abcdefgh.tmp"
    with open(live, "wb") as f:
        ckpt_module.fcntl.flock(f.fileno(), ckpt_module.fcntl.LOCK_EX)  # as atomic_save does while writing
        _old(live)
        assert sweep_stale_temporaries(tmp_path) == [] and live.exists()
    assert sweep_stale_temporaries(tmp_path) == [live] and not live.exists()


def test_atomic_save_names_its_temporary_as_the_sweeper_expects(tmp_path, monkeypatch):
    seen = []

    def spy(obj, f, *a, **k):
        seen.extend(p.name for p in tmp_path.iterdir())
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", spy)
    with pytest.raises(KeyboardInterrupt):
        atomic_save({}, tmp_path / "last.pt")
    assert ckpt_module.TEMPORARY_NAME.match(seen[0]).group("target") == "last.pt"


def test_checkpoint_error_is_still_the_base(tmp_path):
    assert issubclass(NonFiniteCheckpointError, CheckpointError) and issubclass(CheckpointWriteError, CheckpointError)


def test_cli_evaluate_of_a_diverged_checkpoint_is_one_line_and_exit_2(tmp_path, tiny_cfg, toy_sets, capsys):
    from sne_kornia.cli import main

    run = _trained_run(tmp_path, tiny_cfg, toy_sets).run_dir
    bad = tmp_path / "diverged.pt"
    _broken_copy(run / "best.pt", bad)
    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", str(bad), "--device", "cpu", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err.startswith("sne-kornia evaluate: error: checkpoint") and f"{bad} holds non-finite weights" in err
