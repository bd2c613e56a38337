"""The device path (whole-image ops for GPUs, :mod:`sne_kornia.normals._device`), run on the CPU: its operator
count, its agreement with the CPU path, ``torch.compile``; and the defined results of #10: an empty batch, and tiny
depths with finite outputs and gradients in every method."""

from __future__ import annotations

import time

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import sne_kornia.normals._tangent as tangent_module
import sne_kornia.normals.estimate as estimate_module
from sne_kornia.normals._device import device_tangent, smallest_depth
from sne_kornia.normals.estimate import METHODS, ORIENTATIONS, estimate_normals


class _CountOps(TorchDispatchMode):
    """Every aten operator that reaches the dispatcher; views (no kernel on a GPU) counted apart."""

    def __init__(self) -> None:
        super().__init__()
        self.kernels: list[str] = []
        self.views = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.is_view:
            self.views += 1
        else:
            self.kernels.append(str(func))
        return func(*args, **(kwargs or {}))


def _holey(bumpy_depth, b: int, h: int = 30, w: int = 37, dtype=torch.float32) -> torch.Tensor:
    depth = bumpy_depth(b, h, w, dtype)
    depth[0, 0, 10, 10] = 0.0
    depth[-1, 0, 20:23, 30] = float("nan")
    depth[..., 5, 3:9] += 1.5  # a depth edge: the one-sided differences
    return depth


def test_device_path_operator_count(bumpy_depth, make_camera) -> None:
    # #13: at most 40 operator calls per call of the default estimator, the same at any batch size (on a GPU each
    # one is a kernel launch; views launch none and are counted apart).
    k = make_camera(torch.float32)[None]
    counts = []
    for batch in (1, 5, 16):
        depth = _holey(bumpy_depth, batch)
        with torch.no_grad(), _CountOps() as count:
            device_tangent(depth, k, None, "depth", "edge_aware", 3, "camera")
        counts.append((len(count.kernels), count.views))
    assert counts[0][0] <= 40 and counts == [counts[0]] * 3, counts


def test_whole_call_operator_count(bumpy_depth, make_camera) -> None:
    # #13: the whole estimate_normals call, input checks included, within the same 40 operator calls at any batch
    # size: the camera matrix is checked on the host after one copy, with no .item() (a GPU synchronisation) at all.
    counts = []
    for batch in (1, 5, 16):
        depth = _holey(bumpy_depth, batch)
        with torch.no_grad(), _CountOps() as count:
            estimate_normals(depth, make_camera(torch.float32), _path="device")
        assert "aten._local_scalar_dense.default" not in count.kernels, count.kernels
        counts.append(len(count.kernels))
    assert counts[0] <= 40 and counts == [counts[0]] * 3, counts


def test_bad_camera_matrix_values_still_refused_on_the_device_path(bumpy_depth, make_camera) -> None:
    # the host-side check refuses what the tensor check refused, naming the matrix and the dtype it was cast to
    depth = _holey(bumpy_depth, 2)
    k = make_camera(torch.float64).clone()
    k[0, 0] = 1e39  # finite in float64, inf in float32 (the working dtype of float32 depth)
    with pytest.raises(ValueError, match=r"camera_matrix cast to torch.float32 .* must be finite"):
        estimate_normals(depth, k, _path="device")
    k = make_camera(torch.float32).clone()
    k[1, 0] = 0.5
    with pytest.raises(ValueError, match="camera_matrix must be a pinhole matrix"):
        estimate_normals(depth, k, _path="device")
    k = make_camera(torch.float32).clone()
    k[0, 0] = 2.0**33
    with pytest.raises(ValueError, match="at most 4.29e"):
        estimate_normals(depth, k, _path="device")


def test_non_cpu_tensors_take_the_device_path(monkeypatch, bumpy_depth, make_camera) -> None:
    calls = []

    def spy(*args):
        calls.append(args[0].shape)
        return device_tangent(*args)

    monkeypatch.setattr(estimate_module, "device_tangent", spy)
    depth, k = _holey(bumpy_depth, 2), make_camera(torch.float32)
    with torch.no_grad():
        estimate_normals(depth, k)  # CPU tensor: the chunked CPU kernel
        assert calls == []
        estimate_normals(depth, k, _path="device")
    assert calls == [depth.shape]


@pytest.mark.parametrize("orientation", ORIENTATIONS)
@pytest.mark.parametrize(
    ("kernel", "kernel_size", "input_type", "with_mask"),
    [
        ("edge_aware", 3, "depth", False),
        ("edge_aware", 3, "disparity", True),
        ("fd", 3, "depth", True),
        ("sobel", 5, "depth", False),
    ],
)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_device_path_equals_cpu_path(
    dtype, kernel: str, kernel_size: int, input_type: str, with_mask: bool, orientation: str, bumpy_depth, make_camera
) -> None:
    depth, k = _holey(bumpy_depth, 3, dtype=dtype), make_camera(dtype)
    if input_type == "disparity":
        depth = 1.0 / depth
    mask = torch.rand(depth.shape, generator=torch.Generator().manual_seed(5)) > 0.05 if with_mask else None
    settings = dict(kernel=kernel, kernel_size=kernel_size, input_type=input_type, mask=mask, orientation=orientation)
    with torch.no_grad():
        cpu, cpu_mask = estimate_normals(depth, k, return_mask=True, _path="cpu", **settings)
        dev, dev_mask = estimate_normals(depth, k, return_mask=True, _path="device", **settings)
    assert torch.equal(cpu_mask, dev_mask) and cpu_mask.sum() > 0.5 * cpu_mask.numel()
    tol = 2e-6 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(dev, cpu, rtol=0, atol=tol)
    assert torch.equal(dev[~cpu_mask.expand_as(dev)], torch.zeros_like(dev[~cpu_mask.expand_as(dev)]))


@pytest.mark.parametrize(("input_type", "orientation"), [("depth", "camera"), ("disparity", "ny_nonpositive")])
def test_hand_written_backward_equals_device_autograd(
    input_type: str, orientation: str, monkeypatch, bumpy_depth, make_camera
) -> None:
    # The CPU kernel's backward (chunked, hand-written) against autograd through the device path's ops, with
    # small chunks (several per image, a ragged last one), invalid pixels and a depth edge.
    depth, k = _holey(bumpy_depth, 2, dtype=torch.float64), make_camera()
    depth = 1.0 / depth if input_type == "disparity" else depth
    weights = torch.randn(2, 3, *depth.shape[-2:], dtype=depth.dtype, generator=torch.Generator().manual_seed(2))
    monkeypatch.setattr(tangent_module, "_CHUNK", 150)  # 5 rows of 37 per image
    grads = []
    for path in ("cpu", "device"):
        x = depth.clone().requires_grad_(True)
        n = estimate_normals(x, k, input_type=input_type, orientation=orientation, _path=path)
        grads.append(torch.autograd.grad((n * weights).sum(), x)[0])
    assert torch.isfinite(grads[0]).all() and grads[0].abs().max() > 0
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_device_path_compiles_with_a_dynamic_batch(bumpy_depth, make_camera) -> None:
    # #13: torch.compile(fullgraph=True) of the device path, one graph for two batch sizes.
    torch._dynamo.reset()
    k = make_camera(torch.float32)[None]

    def normals(depth: torch.Tensor) -> torch.Tensor:
        return device_tangent(depth, k, None, "depth", "edge_aware", 3, "camera")[0]

    compiled = torch.compile(normals, fullgraph=True, dynamic=True)
    start = time.perf_counter()
    for batch in (2, 3):
        depth = _holey(bumpy_depth, batch)
        torch.testing.assert_close(compiled(depth), normals(depth), rtol=0, atol=2e-6)
    print(f"compile + 2 runs: {time.perf_counter() - start:.1f} s")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("grad", [False, True])
def test_empty_batch(method: str, grad: bool, make_camera) -> None:
    # #10.3: a batch of 0 gave ZeroDivisionError (chunks sized per image); it is an empty result.
    depth = torch.ones(0, 1, 12, 16, requires_grad=grad)
    normals, mask = estimate_normals(depth, make_camera(torch.float32), method=method, return_mask=True)
    assert normals.shape == (0, 3, 12, 16) and mask.shape == (0, 1, 12, 16) and mask.dtype == torch.bool


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(
    ("dtype", "scale"),
    [(torch.float32, 1e-25), (torch.float32, 1e-30), (torch.float64, 1e-160), (torch.float64, 1e-290)],
)
def test_tiny_depth_finite_outputs_and_gradients(method: str, dtype, scale: float, bumpy_depth, make_camera) -> None:
    # #10.5: d(normals)/d(depth) overflowed (1/Z^2) for float32 depth below ~1e-25 and float64 below ~1e-160. Normals
    # do not depend on the depth's unit: the same normals and finite gradients down to the smallest depth used
    # (2^24 times the smallest normal float); below it the depth is invalid (no estimate, zero gradient).
    depth = bumpy_depth(1, 8, 9, dtype, seed=3)
    tiny = depth * scale
    tiny[0, 0, 0, :3] = torch.tensor([torch.finfo(dtype).tiny / 4, torch.finfo(dtype).tiny, smallest_depth(dtype) / 2])
    x = tiny.clone().requires_grad_(True)
    normals, mask = estimate_normals(x, make_camera(dtype), method=method, return_mask=True)
    reference = estimate_normals(depth, make_camera(dtype), method=method, mask=tiny >= smallest_depth(dtype))
    assert torch.isfinite(normals).all() and mask.sum() > 20
    torch.testing.assert_close(normals.detach(), reference, rtol=0, atol=1e-4 if dtype == torch.float32 else 1e-9)
    (g,) = torch.autograd.grad((normals * torch.randn_like(normals)).sum(), x)
    assert torch.isfinite(g).all() and g.abs().max() > 0
    assert torch.equal(g[0, 0, 0, :3], torch.zeros(3, dtype=dtype))
