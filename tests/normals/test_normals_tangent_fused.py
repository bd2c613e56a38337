"""The compiled backward of the default CPU estimator (:mod:`sne_kornia.normals._tangent_fused`) against autograd
through the device path's ops: float32 and float64, each image's own camera matrix, a mask, a batch, threads."""

from __future__ import annotations

import pytest
import torch

import sne_kornia.normals._tangent as tangent_module
from sne_kornia.normals.estimate import estimate_normals


def _depth(bumpy_depth, b: int, dtype: torch.dtype) -> torch.Tensor:
    depth = bumpy_depth(b, 26, 33, dtype, seed=4)
    depth[0, 0, 7, 9] = 0.0  # invalid: no gradient there, none through its neighbours' windows
    depth[-1, 0, 12:20, 20] = float("inf")
    depth[..., 4, 2:12] += 2.0  # a depth edge: the one-sided selections k = +-1
    return depth


def _cameras(b: int, dtype: torch.dtype) -> torch.Tensor:
    k = torch.tensor([[40.0, 0.0, 15.5], [0.0, 45.0, 12.0], [0.0, 0.0, 1.0]], dtype=dtype).repeat(b, 1, 1)
    k[:, 0, 0] += 7.0 * torch.arange(b, dtype=dtype)  # each image its own focal length and centre
    k[:, 1, 2] -= 1.5 * torch.arange(b, dtype=dtype)
    return k


def _grad(depth, k, path: str, weights: torch.Tensor, **settings) -> torch.Tensor:
    x = depth.clone().requires_grad_(True)
    n = estimate_normals(x, k, _path=path, **settings)
    return torch.autograd.grad((n * weights).sum(), x)[0]


@pytest.mark.parametrize(("dtype", "tol"), [(torch.float32, 2e-5), (torch.float64, 1e-10)])
@pytest.mark.parametrize("shared_camera", [True, False])
def test_backward_equals_device_autograd(dtype, tol, shared_camera, bumpy_depth) -> None:
    depth = _depth(bumpy_depth, 3, dtype)
    k = _cameras(1 if shared_camera else 3, dtype)
    mask = torch.ones(3, 1, 26, 33, dtype=torch.bool)
    mask[1, 0, 15:18, 5:9] = False
    weights = torch.randn(3, 3, 26, 33, dtype=dtype, generator=torch.Generator().manual_seed(5))
    cpu = _grad(depth, k, "cpu", weights, mask=mask)
    dev = _grad(depth, k, "device", weights, mask=mask)
    assert torch.isfinite(cpu).all() and (cpu[1] != 0).any() and (cpu[2] != 0).any()
    scale = dev.abs().max()
    torch.testing.assert_close(cpu, dev, rtol=0, atol=tol * scale)
    # where the depth is invalid or masked out, no gradient at all
    assert (cpu[0, 0, 7, 9] == 0) and (cpu[1, 0, 15:18, 5:9] == 0).all() and (cpu[2, 0, 12:20, 20] == 0).all()


def test_each_image_gets_its_own_gradient(bumpy_depth) -> None:
    """A batch's gradient is each image's, as from a call of its own (the kernel indexes image and camera)."""
    depth, k = _depth(bumpy_depth, 3, torch.float64), _cameras(3, torch.float64)
    weights = torch.randn(3, 3, 26, 33, dtype=torch.float64, generator=torch.Generator().manual_seed(6))
    batch = _grad(depth, k, "cpu", weights)
    for i in range(3):
        one = _grad(depth[i : i + 1], k[i : i + 1], "cpu", weights[i : i + 1])
        torch.testing.assert_close(batch[i : i + 1], one, rtol=0, atol=0)


def test_runs_the_compiled_kernel(monkeypatch, bumpy_depth) -> None:
    import sne_kornia.normals._tangent_fused as fused

    calls = []
    real = fused.fused_backward
    monkeypatch.setattr(fused, "fused_backward", lambda *a: calls.append(a[0].shape) or real(*a))
    depth, k = _depth(bumpy_depth, 2, torch.float32), _cameras(1, torch.float32)
    _grad(depth, k, "cpu", torch.ones(2, 3, 26, 33))
    assert calls == [torch.Size([2, 3, 26, 33])]
    assert tangent_module._backward.__module__ == tangent_module.__name__


def test_threads_get_the_sequential_gradients(bumpy_depth, in_threads) -> None:
    depth, k = _depth(bumpy_depth, 2, torch.float32), _cameras(2, torch.float32)
    weights = [torch.randn(2, 3, 26, 33, generator=torch.Generator().manual_seed(s)) for s in range(4)]
    expected = [_grad(depth, k, "cpu", w) for w in weights]
    got = in_threads(lambda i: _grad(depth, k, "cpu", weights[i]), 4)
    for e, g in zip(expected, got):
        assert g is not None and torch.equal(e, g)
