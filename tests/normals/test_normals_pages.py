"""Huge-page advice for large fresh CPU outputs (:mod:`sne_kornia.normals._pages`): the advice reaches the kernel
where it can, changes no value, and can be turned off."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

import sne_kornia.normals._pages as pages
from sne_kornia.normals.estimate import estimate_normals

_MADVISE_MODE = sys.platform.startswith("linux") and "[madvise]" in (
    pages._MODE.read_text() if pages._MODE.is_file() else ""
)


def _vm_flags(address: int) -> list[str]:
    """The ``VmFlags`` of the mapping of this process that holds ``address`` (Linux ``/proc/self/smaps``)."""
    inside = False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split()[0]
        if "-" in head and not head.endswith(":"):
            lo, hi = (int(x, 16) for x in head.split("-"))
            inside = lo <= address < hi
        elif inside and head == "VmFlags:":
            return line.split()[1:]
    raise AssertionError(f"no mapping holds {address:#x}")


@pytest.fixture
def fresh_advice(monkeypatch):
    """Clear the cached libc lookup before and after (it reads the environment once)."""
    pages._madvise.cache_clear()
    yield monkeypatch
    monkeypatch.undo()  # first: a test may have replaced the cached function itself
    pages._madvise.cache_clear()


def test_empty_is_torch_empty_of_that_shape_and_dtype(fresh_advice) -> None:
    for shape, dtype in (((8, 3, 375, 1242), torch.float32), ((2, 5), torch.float64), ((3, 4096, 512), torch.half)):
        out = pages.empty(*shape, dtype=dtype)
        assert out.shape == shape and out.dtype == dtype and out.is_contiguous() and out.device.type == "cpu"
        out.fill_(1.5)  # writable end to end
        assert bool((out == 1.5).all())


@pytest.mark.skipif(not _MADVISE_MODE, reason="needs Linux with transparent huge pages in 'madvise' mode")
def test_a_large_block_is_advised_onto_huge_pages(fresh_advice) -> None:
    out = pages.empty(64 << 20 >> 2, dtype=torch.float32)  # 64 MiB: above glibc's mmap threshold, its own mapping
    # the advised range starts at the first 2 MiB boundary inside the block
    inside = -(-out.data_ptr() // pages.HUGE_PAGE) * pages.HUGE_PAGE
    assert "hg" in _vm_flags(inside)


@pytest.mark.skipif(not _MADVISE_MODE, reason="needs Linux with transparent huge pages in 'madvise' mode")
def test_the_advice_can_be_turned_off(fresh_advice) -> None:
    # (The mapping's flags cannot show it: a block may come from a part of the heap that an earlier block advised.)
    assert pages._madvise() is not None
    fresh_advice.setenv("SNE_KORNIA_MADVISE_HUGEPAGE", "0")
    pages._madvise.cache_clear()
    assert pages._madvise() is None
    assert pages.empty(64 << 20 >> 2, dtype=torch.float32).numel() == 64 << 20 >> 2


def test_the_advised_range_is_the_whole_huge_pages_inside_the_block(fresh_advice) -> None:
    calls: list[tuple[int, int, int]] = []
    fresh_advice.setattr(pages, "_madvise", lambda: lambda a, n, advice: calls.append((a, n, advice)) or 0)
    small = pages.empty(pages.THRESHOLD // 4 - 1, dtype=torch.float32)  # one float under the threshold
    assert calls == [] and small.numel() == pages.THRESHOLD // 4 - 1
    out = pages.empty(3, 1 << 20, dtype=torch.float32)  # 12 MiB
    ((start, length, advice),) = calls
    lo, hi = out.data_ptr(), out.data_ptr() + out.numel() * 4
    assert advice == pages._MADV_HUGEPAGE and start % pages.HUGE_PAGE == 0 and length % pages.HUGE_PAGE == 0
    assert lo <= start < lo + pages.HUGE_PAGE and hi - pages.HUGE_PAGE < start + length <= hi


def test_no_advice_where_the_kernel_mode_is_not_madvise(fresh_advice, tmp_path) -> None:
    for mode in ("[always] madvise never", "always madvise [never]"):
        (tmp_path / "enabled").write_text(mode + "\n")
        fresh_advice.setattr(pages, "_MODE", tmp_path / "enabled")
        pages._madvise.cache_clear()
        assert pages._madvise() is None, mode
    fresh_advice.setattr(pages, "_MODE", tmp_path / "missing")  # a kernel without THP
    pages._madvise.cache_clear()
    assert pages._madvise() is None


def test_advised_batch_equals_the_unadvised_one(fresh_advice, bumpy_depth) -> None:
    """The batch output of the default CPU estimator is large enough for the advice; its values do not change."""
    depth = bumpy_depth(2, 400, 700, torch.float32, seed=1)  # 2 x 3 x 400 x 700 float32 = 6.7 MB
    k = torch.tensor([[500.0, 0.0, 350.0], [0.0, 500.0, 200.0], [0.0, 0.0, 1.0]])
    with torch.inference_mode():
        advised = estimate_normals(depth, k)
        fresh_advice.setenv("SNE_KORNIA_MADVISE_HUGEPAGE", "0")
        pages._madvise.cache_clear()
        plain = estimate_normals(depth, k)
    assert torch.equal(advised, plain)


def test_the_cpu_estimator_allocates_its_output_through_the_advice(monkeypatch, bumpy_depth) -> None:
    made: list[tuple[int, ...]] = []
    real = pages.empty

    def spy(*shape: int, dtype: torch.dtype) -> torch.Tensor:
        made.append(shape)
        return real(*shape, dtype=dtype)

    monkeypatch.setattr(pages, "empty", spy)
    k = torch.tensor([[50.0, 0.0, 16.0], [0.0, 50.0, 12.0], [0.0, 0.0, 1.0]])
    for b in (1, 3):
        with torch.no_grad():
            estimate_normals(bumpy_depth(b, 24, 32, torch.float32, seed=0), k)
        assert made[-1] == (b, 3, 24, 32)
