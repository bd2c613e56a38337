"""The fast paths agree with each other: chunked no-grad vs autograd, the hand-written backward vs autograd through
plain ops, and numerical gradients (gradcheck)."""

from __future__ import annotations

import pytest
import torch

import sne_kornia.normals._flat as flat
import sne_kornia.normals._methods as methods
from sne_kornia.normals.estimate import METHODS, ORIENTATIONS, estimate_normals


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kernel", ["fd", "edge_aware"])
@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_inference_path_equals_autograd_path(
    orientation: str, kernel: str, method: str, monkeypatch, bumpy_depth, make_camera
) -> None:
    # Under no_grad a chunked, in-place path runs; it must give the autograd path's numbers.
    depth = bumpy_depth(2, 40, 50, torch.float32)
    depth[0, 0, 10, 10] = 0.0
    depth[1, 0, 20:23, 30] = 7.0  # a flat patch: degenerate windows
    k = make_camera(torch.float32)
    monkeypatch.setattr(flat, "_CHUNK", 600)  # 300 per image: 7 chunks, the last one ragged
    with torch.no_grad():
        fast, mask_fast = estimate_normals(
            depth, k, method=method, kernel=kernel, orientation=orientation, return_mask=True
        )
    monkeypatch.undo()
    slow, mask_slow = estimate_normals(
        depth.clone().requires_grad_(True),
        k,
        method=method,
        kernel=kernel,
        orientation=orientation,
        return_mask=True,
    )
    torch.testing.assert_close(fast, slow.detach(), rtol=0, atol=1e-6)
    assert torch.equal(mask_fast, mask_slow)


@pytest.mark.parametrize("kernel", ["sobel", "edge_aware"])
def test_hand_written_backward_equals_autograd(kernel: str, monkeypatch, bumpy_depth, make_camera) -> None:
    # The differentiable SNE path uses a chunked forward with a hand-written backward; compare it with
    # autograd through the plain ops (the path used while tracing), chunks and invalid pixels included.
    depth = bumpy_depth(2, 30, 40, seed=7)
    depth[0, 0, 10, 10] = 0.0
    depth[1, 0, 12:15, 20:23] = 4.0  # flat patch: delta = 0 and degenerate windows
    k = make_camera()
    weights = torch.randn(2, 3, 30, 40, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

    def grads() -> tuple[torch.Tensor, torch.Tensor]:
        x = depth.clone().requires_grad_(True)
        kk = k.clone().requires_grad_(True)
        n = estimate_normals(x, kk, method="sne", kernel=kernel)
        return torch.autograd.grad((n * weights).sum(), (x, kk))

    monkeypatch.setattr(flat, "_CHUNK", 500)
    fast = grads()
    monkeypatch.setattr(methods, "is_tracing", lambda: True)
    plain = grads()
    for a, b in zip(fast, plain):
        assert torch.isfinite(a).all() and a.abs().max() > 0
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kernel", ["other", "edge_aware"])
def test_gradcheck(method: str, kernel: str, bumpy_depth, make_camera) -> None:
    depth = bumpy_depth(1, 6, 7, seed=2).requires_grad_(True)
    if kernel == "edge_aware":
        depth.data[..., 3:] += 2.0  # a depth edge: the one-sided branch must be differentiable too
    k = make_camera()
    if kernel == "other":
        kernel = "sobel" if method == "sne" else "fd"
    assert torch.autograd.gradcheck(lambda d: estimate_normals(d, k, method=method, kernel=kernel), (depth,))


def test_gradcheck_disparity(bumpy_depth, make_camera) -> None:
    disp = (1.0 / bumpy_depth(1, 6, 6, seed=4, noise=0.005)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d: estimate_normals(d, make_camera(), input_type="disparity"), (disp,))


@pytest.mark.parametrize("method", METHODS)
def test_gradcheck_camera_matrix(method: str, bumpy_depth, make_camera) -> None:
    # Normals depend on fx, fy, cx, cy: every method passes their gradient on, the depth not requiring one.
    depth = bumpy_depth(1, 6, 7, seed=2)
    k = make_camera()

    def normals(intrinsics: torch.Tensor) -> torch.Tensor:
        fx, fy, cx, cy = intrinsics
        zero, one = intrinsics.new_zeros(()), intrinsics.new_ones(())
        kk = torch.stack([torch.stack([fx, zero, cx]), torch.stack([zero, fy, cy]), torch.stack([zero, zero, one])])
        return estimate_normals(depth, kk, method=method)

    intrinsics = torch.stack([k[0, 0], k[1, 1], k[0, 2], k[1, 2]]).requires_grad_(True)
    assert normals(intrinsics).requires_grad
    assert torch.autograd.gradcheck(normals, (intrinsics,))


@pytest.mark.parametrize("method", ["sne", "3f2n-mean", "3f2n-median"])
def test_cpu_inference_of_a_batch_runs_image_by_image(method: str, bumpy_depth, make_camera) -> None:
    # Without autograd on a CPU a batch is computed one image at a time (smaller temporaries); each image's own
    # camera matrix and mask must reach it, and the batched autograd path must agree.
    depth = bumpy_depth(3, 24, 32, torch.float32, seed=5)
    mask = torch.rand(3, 1, 24, 32, generator=torch.Generator().manual_seed(2)) > 0.05
    k = make_camera(torch.float32).expand(3, 3, 3).clone()
    k[1, 0, 0] *= 1.5
    k[2, 1, 2] += 3.0
    with torch.no_grad():
        batch, valid = estimate_normals(depth, k, method=method, mask=mask, return_mask=True)
        for i in range(3):
            one, one_valid = estimate_normals(
                depth[i : i + 1], k[i : i + 1], method=method, mask=mask[i : i + 1], return_mask=True
            )
            assert torch.equal(batch[i : i + 1], one) and torch.equal(valid[i : i + 1], one_valid)
        shared = estimate_normals(depth, k[:1], method=method, mask=mask)  # one matrix for the whole batch
        assert torch.equal(shared[0], batch[0]) and not torch.equal(shared[1], batch[1])
    graph = estimate_normals(depth.clone().requires_grad_(True), k, method=method, mask=mask)
    torch.testing.assert_close(batch, graph.detach(), rtol=0, atol=1e-5)
