r"""SNE's neighbour sums ``(A, S)`` on the CPU without autograd, in one fused pass compiled by Numba.

The terms of :func:`sne_kornia.normals._sne_sums._neighbour_terms` (see that module for the symbols), per pixel
and neighbour, with every temporary in a register: the chunked torch kernel makes about 100 passes over the image
(11 elementwise ops per neighbour), and on a 2-core CPU that was 3x the default estimator's whole time. Here it is
one pass, single-threaded (no thread pool: safe to call from several threads, in forked data-loader workers and
next to torch's own threads). ``r^2`` is written as the sum of squares ``q delta^2 + m^2``, not the torch kernels'
expanded form, which cancels: the sums agree with theirs to float round-off, not bit for bit (in float32 closer to
a float64 reference than theirs); the candidates dropped as rounding noise are the same.

Compiled on the first call for each dtype (about a second), then cached beside this file (``cache=True``;
Numba compiles in memory where that folder is read-only).
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import Tensor

from sne_kornia.normals._flat import NOISE_ULPS, Flat


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sums_kernel(data, base, width, g_u, g_v, q, w, consts, acc_a, acc_s):  # pragma: no cover - compiled
    # The constants come in an array of the data's dtype: a Python float would make the float32 arithmetic float64.
    noise, tiny, below_one, one, zero = consts[0], consts[1], consts[2], consts[3], consts[4]
    batch, length = g_u.shape
    for b in range(batch):
        for i in range(length):
            d_c = data[b, base + i]
            gu, gv, qq, ww = g_u[b, i], g_v[b, i], q[b, i], w[b, i]
            bound = d_c * noise
            inv_bound = one / (bound if bound > tiny else tiny)
            sum_a, sum_s = zero, zero
            for pair in range(4):  # PAIRS: (1, 0), (0, 1), (1, 1), (1, -1); offset dv * W + du
                if pair == 0:
                    slope, offset = gu, 1
                elif pair == 1:
                    slope, offset = gv, width
                elif pair == 2:
                    slope, offset = gu + gv, width + 1
                else:
                    slope, offset = gu - gv, 1 - width
                d_s = slope * d_c
                for sign in (1, -1):
                    delta = data[b, base + i + sign * offset] - d_c
                    m = (d_s if sign == 1 else -d_s) - ww * delta
                    r2 = qq * (delta * delta) + m * m  # a sum of squares: no cancellation
                    inv_r = one / np.sqrt(r2 if r2 > tiny else tiny)
                    scaled = delta * inv_bound  # resolved_sign: 0 at rounding level
                    rho = inv_r if scaled > below_one else (-inv_r if scaled < -below_one else zero)
                    sum_a += delta * rho
                    sum_s += d_s * rho if sign == 1 else -(d_s * rho)
            acc_a[b, i] = sum_a
            acc_s[b, i] = sum_s


def fused_sums(img: Flat, g_u: Tensor, g_v: Tensor, q: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """``(A, S)``, both ``(B, L)``, of the CPU tensors ``g_u, g_v, q, w`` ``(B, L)`` and the flat image ``img``
    (float32 or float64); no autograd."""
    info = torch.finfo(g_u.dtype)
    consts = np.array([NOISE_ULPS * info.eps, info.tiny, 1.0 - info.eps / 2, 1.0, 0.0], dtype=info.dtype)
    acc_a, acc_s = torch.empty_like(g_u), torch.empty_like(g_u)
    data, gu, gv, qq, ww = (t.detach().contiguous().numpy() for t in (img.data, g_u, g_v, q, w))
    _sums_kernel(data, img.base, img.w, gu, gv, qq, ww, consts, acc_a.numpy(), acc_s.numpy())
    return acc_a, acc_s
