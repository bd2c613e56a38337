"""Mixed precision: the autocast context of a run's ``amp`` setting, shared by training, scoring and prediction."""

from __future__ import annotations

import contextlib

import torch

__all__ = ["autocast_for"]


def autocast_for(device: torch.device, amp: str) -> tuple[contextlib.AbstractContextManager, torch.dtype | None]:
    """The autocast context for ``amp`` (``auto / bf16 / fp16 / off``) on ``device``, and its dtype.

    On CUDA, ``auto`` is bf16 where the GPU supports it, else fp16. On the CPU only an explicit ``bf16`` turns
    autocast on (convolutions and matrix products in bfloat16, losses and reductions in float32): about 1.8x faster
    RoadSeg-18 training steps on a CPU with AVX512-BF16 (benchmarks.md), slower where the CPU has to emulate it,
    and the scores differ from a float32 run in their last digits. ``auto``, ``fp16`` and ``off`` run float32 on
    the CPU, so a CPU run's numbers change only when asked to.

    Example:
        >>> ctx, dtype = autocast_for(torch.device("cpu"), "auto")
        >>> dtype is None
        True
        >>> ctx, dtype = autocast_for(torch.device("cpu"), "bf16")
        >>> with ctx:
        ...     y = torch.nn.functional.linear(torch.ones(2, 3), torch.ones(4, 3))
        >>> dtype, y.dtype
        (torch.bfloat16, torch.bfloat16)
    """
    if amp == "off":
        return contextlib.nullcontext(), None
    if device.type == "cpu":
        if amp != "bf16":
            return contextlib.nullcontext(), None
        return torch.autocast(device_type="cpu", dtype=torch.bfloat16), torch.bfloat16
    if device.type != "cuda":
        return contextlib.nullcontext(), None
    if amp == "auto":
        dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    else:
        dtype = torch.bfloat16 if amp == "bf16" else torch.float16
    return torch.autocast(device_type="cuda", dtype=dtype), dtype
