"""DDP with 2 CPU processes (gloo) through torchrun, on the tiny network and toy data of engine_toys.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

from sne_kornia.engine import evaluate, load_checkpoint

pytestmark = pytest.mark.usefixtures("one_thread", "tiny_net")

SCRIPT = textwrap.dedent(
    """
    import importlib.util, json, os
    import torch
    import torch.distributed as dist
    torch.set_num_threads(1)
    # The tests' toy network and data, loaded by path: a torchrun worker is not a pytest process.
    spec = importlib.util.spec_from_file_location("engine_toys", {toys!r})
    toys = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(toys)
    toys.register_tiny()
    tiny_cfg, toy_sets = toys.tiny_cfg, toys.toy_sets
    from sne_kornia.engine import train
    from sne_kornia.engine.distributed import cleanup_distributed, init_distributed
    from sne_kornia.metrics import ConfusionMatrix
    from pathlib import Path

    out = Path({out!r})
    # One process group for the whole script, made the way train() makes it (gloo on the CPU); train() reuses
    # an existing group. (Re-creating gloo groups in one process is racy, so the script does not.)
    info = init_distributed("cpu")
    assert info.distributed and info.initialised_here and dist.get_backend() == "gloo"
    result = train(tiny_cfg(out, epochs=2, batch_size=2), datasets=toy_sets(5, 3, 3))

    # only rank 0 checks the run folder; its refusal must reach rank 1 too instead of leaving it waiting
    try:
        train(tiny_cfg(out, epochs=1), datasets=toy_sets(2, 1, 0))
        refused = False
    except ValueError as exc:
        refused = "already exists" in str(exc)
    (out / f"refused_{{os.environ['RANK']}}.txt").write_text(str(refused))

    # the accumulator on its own: each rank counts its half, reduce_ sums the halves
    rank, world = dist.get_rank(), dist.get_world_size()
    g = torch.Generator().manual_seed(0)
    pred = torch.randint(0, 2, (4, 5, 6), generator=g)
    target = torch.randint(0, 2, (4, 5, 6), generator=g)
    cm = ConfusionMatrix()
    cm.update(pred[rank::world], target[rank::world])
    reduced = cm.reduce_().matrix.tolist()
    cleanup_distributed(info)
    assert not dist.is_initialized()
    if rank == 0:
        (out / "ddp.json").write_text(json.dumps({{
            "world": world, "val": result.val_metrics, "test": result.test_metrics,
            "run_dir": str(result.run_dir), "reduced": reduced,
        }}))
    """
)


def test_two_cpu_processes_match_single_process_metrics(tmp_path, engine_toys_path, toy_road):
    if not dist.is_available():
        pytest.skip("torch.distributed is not available in this build")
    script = tmp_path / "ddp_run.py"
    script.write_text(SCRIPT.format(toys=str(engine_toys_path), out=str(tmp_path)))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((tmp_path / "ddp.json").read_text())
    assert report["world"] == 2
    assert [(tmp_path / f"refused_{r}.txt").read_text() for r in (0, 1)] == ["True", "True"]

    from sne_kornia.metrics import confusion_matrix

    g = torch.Generator().manual_seed(0)
    pred = torch.randint(0, 2, (4, 5, 6), generator=g)
    target = torch.randint(0, 2, (4, 5, 6), generator=g)
    assert report["reduced"] == confusion_matrix(pred, target).tolist()

    # only rank 0 wrote the run; its metrics were reduced over both shards (3 val images: 2 + 1, no padding)
    run_dir = Path(report["run_dir"])
    assert sorted(p.name for p in run_dir.iterdir() if p.suffix == ".pt") == ["best.pt", "last.pt"]
    assert load_checkpoint(run_dir / "last.pt")["world_size"] == 2
    assert report["val"]["frames"] == 3 and report["test"]["frames"] == 3
    single_val = evaluate(run_dir / "best.pt", dataset=toy_road(3, seed=2), device="cpu", progress=False)
    single_test = evaluate(run_dir / "best.pt", dataset=toy_road(3, seed=3), device="cpu", progress=False)
    for key in ("tp", "fp", "fn", "tn"):
        assert report["val"][key] == single_val[key], key
        assert report["test"][key] == single_test[key], key
    assert report["val"]["fscore"] == single_val["fscore"]


BN_SCRIPT = textwrap.dedent(
    """
    import importlib.util, json, os
    import torch
    torch.set_num_threads(1)
    spec = importlib.util.spec_from_file_location("engine_toys", {toys!r})
    toys = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(toys)
    from pathlib import Path
    from sne_kornia.engine import TrainConfig
    from sne_kornia.engine.distributed import cleanup_distributed, init_distributed
    from sne_kornia.engine.trainer import Trainer

    out = Path({out!r})
    info = init_distributed("cpu")
    cfg = TrainConfig(arch="unet", setup="rgb", model_kwargs={{"base_width": 4}}, size=(32, 64), epochs=1,
                      batch_size=2, augment=False, progress=False, device="cpu", run_dir=str(out / "bn"))
    t = Trainer(cfg, info, datasets=toys.toy_sets(8, 4, 0))
    t.train_one_epoch(0)
    stats = lambda: [float(b.double().sum()) for n, b in t.model.named_buffers() if "running_mean" in n]
    before = stats()
    t.validate()
    after = stats()
    (out / f"bn_{{info.rank}}.json").write_text(json.dumps({{"before": before, "after": after}}))
    cleanup_distributed(info)
    """
)


def test_ddp_validation_scores_every_shard_with_rank0_batchnorm_statistics(tmp_path, engine_toys_path):
    if not dist.is_available():
        pytest.skip("torch.distributed is not available in this build")
    script = tmp_path / "ddp_bn.py"
    script.write_text(BN_SCRIPT.format(toys=str(engine_toys_path), out=str(tmp_path)))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r0, r1 = (json.loads((tmp_path / f"bn_{r}.json").read_text()) for r in (0, 1))
    assert r0["before"] != r1["before"], "each rank's last batches moved its own statistics"
    assert r0["after"] == r1["after"] == r0["before"], "validation used rank 0's statistics on every rank"


ALL_NETS_SCRIPT = textwrap.dedent(
    """
    import importlib.util, json, os
    import torch
    torch.set_num_threads(1)
    spec = importlib.util.spec_from_file_location("engine_toys", {toys!r})
    toys = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(toys)
    # the tiny configurations of every network, loaded by path like the toys (a torchrun worker is not pytest)
    spec = importlib.util.spec_from_file_location("engine_networks", {networks!r})
    nets = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(nets)
    TINY, _cfg, _fusion_setup = nets.TINY, nets._cfg, nets._fusion_setup
    from pathlib import Path
    from sne_kornia.engine import train
    from sne_kornia.engine.distributed import cleanup_distributed, init_distributed

    out = Path({out!r})
    info = init_distributed("cpu")
    scores = {{}}
    for name in sorted(TINY):
        result = train(_cfg(out, name, _fusion_setup(name), max_steps=1), datasets=toys.toy_sets(4, 2, 2))
        scores[name] = result.test_metrics["fscore"]
    if info.rank == 0:
        (out / "all.json").write_text(json.dumps(scores))
    cleanup_distributed(info)
    """
)


@pytest.mark.slow
def test_every_network_trains_under_ddp(tmp_path, engine_toys_path):
    """Two gloo processes train each of the zoo's networks one step (its hooks included) and score it."""
    if not dist.is_available():
        pytest.skip("torch.distributed is not available in this build")
    script = tmp_path / "ddp_all.py"
    networks = str(Path(__file__).resolve().parent / "test_engine_networks.py")
    script.write_text(ALL_NETS_SCRIPT.format(toys=str(engine_toys_path), out=str(tmp_path), networks=networks))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    scores = json.loads((tmp_path / "all.json").read_text())
    import zoo

    assert set(scores) == set(zoo.list_models()) - {"tiny_engine_net"}  # the zoo's eleven
    assert all(0.0 <= f <= 1.0 for f in scores.values())


def test_cleanup_waits_for_every_rank_unless_an_error_is_on_its_way_out(monkeypatch):
    # Tearing gloo down while a peer finishes its last collective aborted that peer; on an error, a barrier
    # would wait for ranks that never come.
    from sne_kornia.engine import distributed

    calls = []
    monkeypatch.setattr(distributed, "_active", lambda: True)
    monkeypatch.setattr(distributed.dist, "barrier", lambda: calls.append("barrier"))
    monkeypatch.setattr(distributed.dist, "destroy_process_group", lambda: calls.append("destroy"))
    info = distributed.DistInfo(rank=0, world_size=2, initialised_here=True)
    try:
        pass
    finally:
        distributed.cleanup_distributed(info)
    assert calls == ["barrier", "destroy"]
    calls.clear()
    with pytest.raises(RuntimeError, match="failed"):
        try:
            raise RuntimeError("a step failed")
        finally:
            distributed.cleanup_distributed(info)
    assert calls == ["destroy"]
    calls.clear()
    distributed.cleanup_distributed(distributed.DistInfo(world_size=2))  # a group it did not make: left alone
    assert calls == []
