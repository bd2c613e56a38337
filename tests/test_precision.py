"""Mixed precision (sne_kornia.engine.precision): autocast on CUDA, and bfloat16 on the CPU only when asked."""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F

from sne_kornia.engine import evaluate, train
from sne_kornia.engine.precision import autocast_for

pytestmark = pytest.mark.usefixtures("one_thread", "tiny_net")


@pytest.mark.parametrize("amp", ["auto", "fp16", "off"])
def test_the_cpu_runs_float32_unless_bf16_is_asked(amp):
    ctx, dtype = autocast_for(torch.device("cpu"), amp)
    with ctx:
        y = F.conv2d(torch.ones(1, 2, 4, 4), torch.ones(3, 2, 3, 3))
    assert dtype is None and y.dtype == torch.float32


def test_bf16_on_the_cpu_convolves_in_bfloat16_and_keeps_the_loss_float32():
    ctx, dtype = autocast_for(torch.device("cpu"), "bf16")
    g = torch.Generator().manual_seed(0)
    x, w = torch.rand(1, 2, 8, 8, generator=g), torch.rand(3, 2, 3, 3, generator=g)
    with ctx:
        y = F.conv2d(x, w)
        loss = F.cross_entropy(y, torch.zeros(1, 6, 6, dtype=torch.long))
    assert dtype is torch.bfloat16 and y.dtype == torch.bfloat16 and loss.dtype == torch.float32
    torch.testing.assert_close(y.float(), F.conv2d(x, w), rtol=1e-2, atol=2e-2)  # bfloat16 keeps 8 bits


def test_a_bf16_cpu_run_learns_keeps_float32_weights_and_scores_reproducibly(tmp_path, tiny_cfg, toy_sets, toy_road):
    seen = set()

    def record(module, args, output):
        if isinstance(module, torch.nn.Conv2d):
            seen.add(output.dtype)

    hook = torch.nn.modules.module.register_module_forward_hook(record)
    try:
        result = train(tiny_cfg(tmp_path, epochs=8, amp="bf16"), datasets=toy_sets())
    finally:
        hook.remove()
    assert seen == {torch.bfloat16}, "the network's convolutions ran in bfloat16"
    log = [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["train_loss"] < 0.6 * log[0]["train_loss"]
    assert result.test_metrics["fscore"] > 0.9
    state = torch.load(result.best_checkpoint, map_location="cpu", weights_only=False)["model"]
    assert {v.dtype for v in state.values() if v.is_floating_point()} == {torch.float32}
    # evaluate() scores with the run's own precision, so it reproduces the run's test metrics
    again = evaluate(result.best_checkpoint, dataset=toy_road(3, seed=3), progress=False, device="cpu")
    assert again["fscore"] == pytest.approx(result.test_metrics["fscore"], abs=1e-12)
