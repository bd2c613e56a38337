"""SNE's fused CPU kernel (:mod:`sne_kornia.normals._sne_fused`) against the torch kernels it stands in for: the
chunked one (still the no-grad path off the CPU) and the plain ops (tracing, and the reference of the autograd
path)."""

from __future__ import annotations

import pytest
import torch

import sne_kornia.normals._flat as flat
import sne_kornia.normals._sne_fused as fused
from sne_kornia.normals import _methods
from sne_kornia.normals._sne_sums import _sums_chunked, sne_sums
from sne_kornia.normals.estimate import estimate_normals
from sne_kornia.normals.kernels import flat_gradient


def _sums_inputs(depth: torch.Tensor, k: torch.Tensor) -> tuple:
    """``(img, g_u, g_v, q, w)`` as :func:`~sne_kornia.normals._methods.normals_from_inverse_depth` builds them."""
    inv, _ = _methods.inverse_depth(depth, "depth", None)
    img = flat.Flat(inv, 1)
    g_u, g_v = flat_gradient(img, "fd", 3, inplace=True)
    _, _, q, w = _methods.gradient_terms(img, g_u, g_v, k.expand(inv.shape[0], 3, 3))
    return img, g_u, g_v, q, w


def _depth_with_degenerate_patches(dtype: torch.dtype, bumpy_depth) -> torch.Tensor:
    depth = bumpy_depth(2, 30, 41, dtype, seed=3)
    depth[0, 0, 5:12, 4:15] = 2.5  # flat: every delta is exactly 0
    eps = torch.finfo(dtype).eps
    ripple = 1 + 2 * eps * torch.randn(8, 8, dtype=dtype, generator=torch.Generator().manual_seed(0))
    depth[1, 0, 15:23, 20:28] = 3.0 * ripple  # differences at rounding level: dropped as noise
    depth[1, 0, 2, 30] = 0.0  # invalid
    return depth


@pytest.mark.parametrize(("dtype", "rtol"), [(torch.float32, 2e-5), (torch.float64, 1e-12)])
def test_fused_sums_equal_the_torch_kernels(dtype: torch.dtype, rtol: float, monkeypatch, bumpy_depth) -> None:
    k = torch.tensor([[400.0, 0.0, 20.5], [0.0, 380.0, 14.5], [0.0, 0.0, 1.0]], dtype=dtype)
    with torch.no_grad():
        img, g_u, g_v, q, w = _sums_inputs(_depth_with_degenerate_patches(dtype, bumpy_depth), k)
        a, s = fused.fused_sums(img, g_u, g_v, q, w)
        monkeypatch.setattr(flat, "_CHUNK", 500)  # ragged chunks in the torch kernel
        a_chunked, s_chunked = _sums_chunked(img, g_u, g_v, q, w)
        a_plain, s_plain = sne_sums(img, img.at(0), g_u, g_v, q, w, plain=True)
    for ours, theirs in ((a, a_chunked), (s, s_chunked), (a, a_plain), (s, s_plain)):
        assert ours.shape == theirs.shape == g_u.shape and ours.dtype == dtype
        # S is a sum of signed terms: its error is relative to the largest value, not to itself
        torch.testing.assert_close(ours, theirs, rtol=rtol, atol=rtol * float(theirs.abs().max()))
    # the same candidates are dropped as rounding noise: A (a sum of |delta| / r >= 0) is 0 exactly where theirs is
    assert torch.equal(a == 0, a_chunked == 0)
    grid = a.view(2, 28, 41)  # the working range: rows 1 .. 28 of the image
    assert bool((grid[0, 5:10, 5:14] == 0).all())  # inside the flat patch
    assert bool((grid[1, 15:21, 21:27] == 0).all())  # inside the patch of rounding-level differences


def test_cpu_inference_runs_the_fused_kernel(monkeypatch, bumpy_depth, make_camera) -> None:
    calls = []
    real = fused.fused_sums

    def spy(*args):
        calls.append(args[1].shape)
        return real(*args)

    monkeypatch.setattr(fused, "fused_sums", spy)
    depth, k = bumpy_depth(2, 24, 32), make_camera()
    with torch.no_grad():
        estimate_normals(depth, k, method="sne", kernel="fd")
    assert calls == [torch.Size([1, 22 * 32])] * 2  # a batch runs image by image without autograd
    estimate_normals(depth.requires_grad_(True), k, method="sne", kernel="fd")  # autograd: the torch kernels
    assert len(calls) == 2


def test_fused_kernel_is_safe_from_threads(bumpy_depth, make_camera, in_threads) -> None:
    # Numba runs it without the GIL and without a thread pool: concurrent calls must not share state.
    depths = [bumpy_depth(1, 40, 60, torch.float32, seed=i) for i in range(4)]
    k = make_camera(torch.float32)

    def sne(i: int) -> torch.Tensor:
        with torch.no_grad():
            return estimate_normals(depths[i], k, method="sne", kernel="fd")

    alone = [sne(i) for i in range(len(depths))]
    together = in_threads(sne, len(depths), repeats=5)
    for a, b in zip(alone, together):
        assert b is not None and torch.equal(a, b)


class _Depths(torch.utils.data.Dataset):
    def __init__(self, depths: list[torch.Tensor], k: torch.Tensor) -> None:
        self.depths, self.k = depths, k

    def __len__(self) -> int:
        return len(self.depths)

    def __getitem__(self, i: int) -> torch.Tensor:
        with torch.no_grad():
            return estimate_normals(self.depths[i], self.k, method="sne", kernel="fd")[0]


def test_fused_kernel_runs_in_forked_loader_workers(bumpy_depth, make_camera) -> None:
    # The parent compiles (and runs) the kernel first; forked workers inherit it and must neither hang nor differ.
    depths = [bumpy_depth(1, 24, 32, torch.float32, seed=i) for i in range(4)]
    k = make_camera(torch.float32)
    data = _Depths(depths, k)
    alone = torch.stack([data[i] for i in range(len(data))])
    loader = torch.utils.data.DataLoader(data, batch_size=2, num_workers=2, multiprocessing_context="fork")
    assert torch.equal(torch.cat(list(loader)), alone)
