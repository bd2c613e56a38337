r"""The CPU inference kernel of the default estimator: ``"tangent"`` normals in cache-sized chunks of rows.

Without autograd, the whole estimate after the inverse depth (the ``"edge_aware"`` gradient, the tangent-plane
normal, its normalisation and the mask) runs chunk by chunk, each chunk's temporaries staying in the CPU's cache
(the work is memory-bound), with float ops only: a comparison into a bool tensor, ``torch.where`` and
``masked_fill`` cost several float ops each on a CPU, so masks are products and divisions (by 1, or by 0 into
``inf``). The numbers are those of the other paths up to float round-off:

- the inverse depth is negated for the ``"camera"`` orientation (the normal is linear in it, so the whole vector
  follows the sign: no flip);
- the gradient is kept doubled, ``2 g = (f + b) + k (f - b)``, against halved constants ``f_x / 2`` and
  ``(u - c_x) / 2`` (exact: powers of two), which saves the products by 0.5;
- ``n = (f_x g_u, f_y g_v, D_c - g_u (u - c_x) - g_v (v - c_y)) / |.|``, divided by the norm rather than
  multiplied by its reciprocal square root, so that a zero gradient (a fronto-parallel patch) gives exactly
  ``(0, 0, -1)``; pixels without a full window are divided by ``inf`` (exactly 0).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from sne_kornia.normals._device import scale_inverse_depth, valid_depth
from sne_kornia.normals._flat import Flat, window_all
from sne_kornia.normals.kernels import EDGE_AWARE_RELATIVE, flat_gradient

# Elements per chunk, rounded to whole rows: about 16 float buffers of this size and the chunk's inputs and
# outputs stay within the L2 caches (tuned on the 2-core benchmark machine at 1242x375).
_CHUNK = 24576


@torch.no_grad()
def tangent_cpu(
    depth: Tensor,
    camera_matrix: Tensor,
    mask: Tensor | None,
    input_type: str,
    kernel: str,
    kernel_size: int,
    orientation: str,
) -> tuple[Tensor, Tensor]:
    """``"tangent"`` normals ``(B, 3, H, W)`` and mask ``(B, 1, H, W)`` without autograd (arguments as
    :func:`sne_kornia.normals._device.device_tangent`)."""
    b, _, h, w = depth.shape
    pad = max(kernel_size // 2, 1)
    valid = valid_depth(depth, input_type)
    if mask is not None:
        valid &= mask
    sign = 1.0 if orientation == "away" else -1.0
    img = Flat(scale_inverse_depth(depth, valid, input_type, (-2, -1), sign), pad)
    inside = window_all(valid, pad)
    keep = F.pad(inside, (pad, pad)).reshape(b, img.length).to(depth.dtype)  # 1 or 0: the divisor of the norm
    k = camera_matrix.to(dtype=depth.dtype)
    edge_aware = kernel == "edge_aware"
    half = 0.5 if edge_aware else 1.0  # the edge-aware gradient is kept doubled
    fx, fy = k[:, 0, 0].view(-1, 1) * half, k[:, 1, 1].view(-1, 1) * half
    u = (torch.arange(w, dtype=depth.dtype) - k[:, 0, 2].view(-1, 1)).mul_(half).view(-1, 1, w)
    v_all = (torch.arange(h, dtype=depth.dtype) - k[:, 1, 2].view(-1, 1)).mul_(half)
    g_u = g_v = None
    if not edge_aware:
        g_u, g_v = flat_gradient(img, kernel, kernel_size, inplace=True)
    n = torch.empty(b, 3, h, w, dtype=depth.dtype)
    n[:, :, :pad].zero_()
    n[:, :, h - pad :].zero_()
    rows = min(img.rows, max(1, -(-_CHUNK // (b * w))))
    width = rows * w
    buf = torch.empty(8, b, width + w, dtype=depth.dtype)
    data, base = img.data, img.base

    def seg(start: int, count: int) -> Tensor:
        return data[:, base + start : base + start + count]

    for r0 in range(0, img.rows, rows):
        r1 = min(r0 + rows, img.rows)
        lo, hi = r0 * w, r1 * w
        m = hi - lo
        out = [n[:, c, pad + r0 : pad + r1].view(b, m) for c in range(3)]
        centre = seg(lo, m)
        if edge_aware:
            gu, gv = buf[6, :, :m], buf[7, :, :m]
            limit = torch.mul(centre, sign * EDGE_AWARE_RELATIVE, out=out[2])  # |D_c| times the threshold
            for step, g in ((1, gu), (w, gv)):
                _doubled_edge_aware(seg(lo - step, m + 2 * step), step, m, limit, buf, g)
        else:
            gu, gv = g_u[:, lo:hi], g_v[:, lo:hi]
        n_x = torch.mul(gu, fx, out=out[0])
        n_y = torch.mul(gv, fy, out=out[1])
        grid = (b, r1 - r0, w)
        tmp = buf[0, :, :m]
        torch.mul(gu.view(grid), u, out=tmp.view(grid))
        z = torch.sub(centre, tmp, out=out[2])
        torch.mul(gv.view(grid), v_all[:, pad + r0 : pad + r1, None], out=tmp.view(grid))
        z.sub_(tmp)
        norm = torch.mul(n_x, n_x, out=tmp).addcmul_(n_y, n_y).addcmul_(z, z)
        # At least the smallest normal float (a zero vector only outside the window: divided by inf there).
        norm.clamp_min_(torch.finfo(depth.dtype).tiny).sqrt_().div_(keep[:, lo:hi])
        for c in out:
            c.div_(norm)
    if orientation == "ny_nonpositive":  # n . P <= 0 here; the paper's flip keeps that where n_y = 0
        n = torch.where(n[:, 1:2] > 0, -n, n)
    return n, F.pad(inside, (pad, pad, pad, pad))


def _doubled_edge_aware(x: Tensor, step: int, m: int, limit: Tensor, buf: Tensor, out: Tensor) -> None:
    """``2 g`` of the ``"edge_aware"`` rule along one axis into ``out`` (B, m); ``x`` holds the values from
    ``step`` elements before the chunk to ``step`` after it, ``limit`` the threshold ``0.003 |D_c|``.

    ``f`` and ``b`` are views of one difference array (``b(p) = f(p - step)``), and ``k`` is the sign formula of
    :func:`sne_kornia.normals.kernels._edge_aware`, so the numbers are twice those of that function.
    """
    span = m + step
    d = torch.sub(x[:, step:], x[:, :span], out=buf[0, :, :span])
    a = torch.abs(d, out=buf[1, :, :span])
    f, back, fa, ba = d[:, step:], d[:, :m], a[:, step:], a[:, :m]
    larger = torch.maximum(fa, ba, out=buf[2, :, :m])
    smaller = torch.minimum(fa, ba, out=buf[3, :, :m])
    lopsided = torch.sub(larger, smaller, alpha=2.0, out=larger)
    diff = torch.sub(f, back, out=buf[4, :, :m])
    change = torch.abs(diff, out=smaller).sub_(limit)
    both = torch.minimum(lopsided, change, out=larger).clamp_min_(0.0)
    k = torch.sub(ba, fa, out=buf[5, :, :m]).mul_(both).sign_()
    torch.add(f, back, out=out).addcmul_(k, diff)
