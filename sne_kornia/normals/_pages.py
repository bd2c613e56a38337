"""Large fresh CPU outputs on transparent huge pages (Linux), as NumPy does for its arrays of 4 MiB or more.

A fresh block above glibc's mmap threshold comes from the kernel zeroed, one page fault per 4 KiB on first touch:
a 1242x375 batch-8 normal map (45 MB) costs about 11,000 faults, 20 ms of a 70 ms call on a 2-core VM. With
``madvise(MADV_HUGEPAGE)`` on the block before it is written, the kernel maps 2 MiB pages instead (about 700
faults: allocating and filling it took 4.5 ms instead of 21.5). PyTorch does the same for all its tensors only
with ``THP_MEM_ALLOC_ENABLE=1`` set before it starts, which a library cannot set for its user. The advice changes
where the memory comes from, never its values.

The advice belongs to the address range, not to the tensor: where a block came from the C library's heap, later
blocks in that range get huge pages too (as with NumPy's advice). It applies only where the kernel's THP mode is
``madvise`` (with ``always`` every block gets huge pages anyway, with ``never`` none can).
``SNE_KORNIA_MADVISE_HUGEPAGE=0`` turns it off, as ``NUMPY_MADVISE_HUGEPAGE=0`` does for NumPy.
"""

from __future__ import annotations

import ctypes
import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor

THRESHOLD = 4 << 20  # bytes: NumPy's threshold for the same advice
HUGE_PAGE = 2 << 20
_MADV_HUGEPAGE = 14  # linux/mman.h
_MODE = Path("/sys/kernel/mm/transparent_hugepage/enabled")


@functools.cache
def _madvise() -> Callable[[int, int, int], int] | None:
    """libc's ``madvise``, where the advice can change anything; else ``None``."""
    if not sys.platform.startswith("linux") or os.environ.get("SNE_KORNIA_MADVISE_HUGEPAGE", "1") == "0":
        return None
    try:
        if "[madvise]" not in _MODE.read_text():
            return None
        fn = ctypes.CDLL(None, use_errno=True).madvise
    except (OSError, AttributeError):  # no THP in this kernel, or a libc without madvise
        return None
    fn.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    fn.restype = ctypes.c_int
    return fn


def empty(*shape: int, dtype: torch.dtype) -> Tensor:
    """``torch.empty(shape, dtype=dtype)`` on the CPU, advised onto huge pages when it is at least
    :data:`THRESHOLD` bytes (only the whole 2 MiB pages inside it; a refused advice leaves ordinary pages)."""
    out = torch.empty(shape, dtype=dtype)
    nbytes = out.numel() * out.element_size()
    advise = _madvise() if nbytes >= THRESHOLD else None
    if advise is not None:
        start = -(-out.data_ptr() // HUGE_PAGE) * HUGE_PAGE
        end = (out.data_ptr() + nbytes) // HUGE_PAGE * HUGE_PAGE
        if end > start:
            advise(start, end - start, _MADV_HUGEPAGE)
    return out
