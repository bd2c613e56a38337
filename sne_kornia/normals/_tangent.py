r"""The CPU kernel of the default estimator: ``"tangent"`` normals in cache-sized chunks of rows, and with the
``"edge_aware"`` kernel a hand-written backward (:class:`_TangentEdgeAware`), one pass compiled by Numba
(:mod:`sne_kornia.normals._tangent_fused`).

The whole estimate after the inverse depth (the ``"edge_aware"`` gradient, the tangent-plane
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

from sne_kornia.normals import _pages as pages
from sne_kornia.normals._device import INVERSE_DEPTH_FLOOR, scale_inverse_depth, valid_depth
from sne_kornia.normals._flat import Flat, window_all
from sne_kornia.normals.kernels import EDGE_AWARE_RELATIVE, flat_gradient

# Elements per chunk, rounded to whole rows (80 rows at 1242 columns). Measured on the shared 2-core benchmark
# machine at 1242x375: chunks of 24k-49k elements (all buffers in L2) are best on an idle core, but each op is a
# parallel region, and when other work shares the cores fewer, larger chunks win (0.69 x OpenCV's time against
# 0.88 at 49152, 2 threads, load 4); 98304 is within noise of the best in both regimes.
_CHUNK = 98304


def tangent_cpu(
    depth: Tensor,
    camera_matrix: Tensor,
    mask: Tensor | None,
    input_type: str,
    kernel: str,
    kernel_size: int,
    orientation: str,
) -> tuple[Tensor, Tensor]:
    """``"tangent"`` normals ``(B, 3, H, W)`` and mask ``(B, 1, H, W)`` (arguments as
    :func:`sne_kornia.normals._device.device_tangent`); differentiable w.r.t. the depth with the ``"edge_aware"``
    kernel (a hand-written backward, :class:`_TangentEdgeAware`), else without autograd only."""
    settings = (mask, input_type, kernel, kernel_size, orientation)
    if torch.is_grad_enabled() and depth.requires_grad:
        n, out_mask = _TangentEdgeAware.apply(depth, camera_matrix, settings)
    else:
        with torch.no_grad():
            n, out_mask = _per_image(depth, camera_matrix, settings)
    if orientation == "ny_nonpositive":  # n . P <= 0 here; the paper's flip keeps that where n_y = 0
        n = torch.where(n[:, 1:2] > 0, -n, n)
    return n, out_mask


def _per_image(depth: Tensor, camera_matrix: Tensor, settings: tuple) -> tuple[Tensor, Tensor]:
    """The no-grad estimate one image at a time, into one output: each image's chunks are its own rows, so the
    chunk loop's cost per image (and its cache use) does not depend on the batch size."""
    b, _, h, w = depth.shape
    if b == 1:
        n, out_mask, _ = _forward(depth, camera_matrix, *settings, save=False)
        return n, out_mask
    mask = settings[0]
    n = pages.empty(b, 3, h, w, dtype=depth.dtype)
    out_mask = torch.empty(b, 1, h, w, dtype=torch.bool)
    for i in range(b):
        k = camera_matrix[min(i, camera_matrix.shape[0] - 1)][None]
        one = (None if mask is None else mask[i : i + 1], *settings[1:])
        _, out_mask[i : i + 1], _ = _forward(depth[i : i + 1], k, *one, save=False, out=n[i : i + 1])
    return n, out_mask


class _TangentEdgeAware(torch.autograd.Function):
    """The chunked forward, and its compiled backward (once differentiable; the camera matrix gets no gradient:
    the caller takes the device path when it needs one)."""

    @staticmethod
    def forward(ctx, depth: Tensor, camera_matrix: Tensor, settings: tuple):  # type: ignore[override]
        n, out_mask, saved = _forward(depth, camera_matrix, *settings, save=True)
        ctx.mark_non_differentiable(out_mask)
        ctx.saved = saved
        ctx.save_for_backward(depth, n)
        return n, out_mask

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_n: Tensor | None, _grad_mask: Tensor | None):  # type: ignore[override]
        depth, n = ctx.saved_tensors
        if grad_n is None:
            return None, None, None
        return _backward(depth, n, grad_n.contiguous(), ctx.saved), None, None


def _forward(
    depth: Tensor,
    camera_matrix: Tensor,
    mask: Tensor | None,
    input_type: str,
    kernel: str,
    kernel_size: int,
    orientation: str,
    save: bool,
    out: Tensor | None = None,
) -> tuple[Tensor, Tensor, dict | None]:
    """The chunked estimate (into ``out`` when given); ``save``: also what :func:`_backward` needs (the selections
    ``k`` of both axes, the norms, the scaled inverse depth and the validity), ``"edge_aware"`` only."""
    b, _, h, w = depth.shape
    pad = max(kernel_size // 2, 1)
    valid = valid_depth(depth, input_type)
    if mask is not None:
        valid &= mask
    sign = 1.0 if orientation == "away" else -1.0
    img = Flat.empty(b, h, w, pad, depth.dtype)
    scale_inverse_depth(depth.detach(), valid, input_type, (-2, -1), sign, out=img.image())
    keep = F.pad(window_all(valid, pad), (pad, pad)).reshape(b, img.length)
    mask_out = F.pad(keep.view(b, 1, img.rows, w), (0, 0, pad, pad))
    keep = keep.to(depth.dtype)  # 1 or 0: the divisor of the norm
    edge_aware = kernel == "edge_aware"
    fx, fy, u, v_all = _constants(camera_matrix, depth.dtype, h, w, 0.5 if edge_aware else 1.0)
    g_u = g_v = None
    if not edge_aware:
        g_u, g_v = flat_gradient(img, kernel, kernel_size, inplace=True)
    n = pages.empty(b, 3, h, w, dtype=depth.dtype) if out is None else out
    n[:, :, :pad].zero_()
    n[:, :, h - pad :].zero_()
    rows = min(img.rows, max(1, -(-_CHUNK // (b * w))))
    buf = torch.empty(8, b, rows * w + w, dtype=depth.dtype)
    saved = None
    if save:
        saved = dict(img=img, valid=valid, input_type=input_type, camera_matrix=camera_matrix)
        saved.update(k_u=torch.empty_like(keep), k_v=torch.empty_like(keep), norm=torch.empty_like(keep))
    data, base = img.data, img.base
    views: dict[int, tuple] = {}  # the scratch views of a chunk width (two widths: the chunk's, and the last)
    for r0 in range(0, img.rows, rows):
        r1 = min(r0 + rows, img.rows)
        lo, hi = r0 * w, r1 * w
        m = hi - lo
        if m not in views:
            views[m] = (buf[6, :, :m], buf[7, :, :m], buf[0, :, :m], _axis_views(buf, m, 1), _axis_views(buf, m, w))
        gu, gv, tmp, along_u, along_v = views[m]
        out = [n[:, c, pad + r0 : pad + r1].view(b, m) for c in range(3)]
        centre = data[:, base + lo : base + hi]
        if edge_aware:
            limit = torch.mul(centre, sign * EDGE_AWARE_RELATIVE, out=out[2])  # |D_c| times the threshold
            k_u = k_v = None
            if saved is not None:
                k_u, k_v = saved["k_u"][:, lo:hi], saved["k_v"][:, lo:hi]
            _doubled_edge_aware(data[:, base + lo - 1 : base + hi + 1], along_u, limit, gu, k_u)
            _doubled_edge_aware(data[:, base + lo - w : base + hi + w], along_v, limit, gv, k_v)
        else:
            gu, gv = g_u[:, lo:hi], g_v[:, lo:hi]
        n_x = torch.mul(gu, fx, out=out[0])
        n_y = torch.mul(gv, fy, out=out[1])
        grid = (b, r1 - r0, w)
        torch.mul(gu.view(grid), u, out=tmp.view(grid))
        z = torch.sub(centre, tmp, out=out[2])
        torch.mul(gv.view(grid), v_all[:, pad + r0 : pad + r1, None], out=tmp.view(grid))
        z.sub_(tmp)
        norm = tmp if saved is None else saved["norm"][:, lo:hi]
        torch.mul(n_x, n_x, out=norm).addcmul_(n_y, n_y).addcmul_(z, z)
        # At least the smallest normal float (a zero vector only outside the window: divided by inf there).
        norm.clamp_min_(torch.finfo(depth.dtype).tiny).sqrt_().div_(keep[:, lo:hi])
        for c in out:
            c.div_(norm)
    return n, mask_out, saved


def _constants(camera_matrix: Tensor, dtype: torch.dtype, h: int, w: int, half: float) -> tuple[Tensor, ...]:
    """``f_x``, ``f_y`` ``(B', 1)``, ``u - c_x`` ``(B', 1, W)`` and ``v - c_y`` ``(B', H)``, times ``half``."""
    k = camera_matrix.detach().to(dtype=dtype)
    fx, fy = k[:, 0, 0].view(-1, 1) * half, k[:, 1, 1].view(-1, 1) * half
    u = (torch.arange(w, dtype=dtype) - k[:, 0, 2].view(-1, 1)).mul_(half).view(-1, 1, w)
    v = (torch.arange(h, dtype=dtype) - k[:, 1, 2].view(-1, 1)).mul_(half)
    return fx, fy, u, v


@torch.no_grad()
def _backward(depth: Tensor, n: Tensor, grad_n: Tensor, saved: dict) -> Tensor:
    r"""d loss / d depth of the ``"edge_aware"`` tangent normals, in one compiled pass
    (:mod:`sne_kornia.normals._tangent_fused`).

    With ``v = (a_x G_u, a_y G_v, x_c - G_u U - G_v V)`` (the doubled gradient ``G`` against the halved constants)
    and ``n = v / |v|``: ``dv = (dn - n (n . dn)) / |v|`` (0 outside the window, where ``|v|`` was made inf),
    ``dG_u = a_x dv_x - U dv_z``, ``dx_c = dv_z``; ``G = (1 + k) f + (1 - k) b`` with ``f = x(p + s) - x(p)``,
    ``b = x(p) - x(p - s)`` passes ``(1 + k) dG`` to ``x(p + s)``, ``-2 k dG`` to ``x(p)`` and ``-(1 - k) dG`` to
    ``x(p - s)``; and ``x = sign Z_min / Z`` (the scale a constant) gives ``dZ = -dx x / Z`` (disparity: ``+``).
    """
    from sne_kornia.normals._tangent_fused import fused_backward  # imports Numba: only once a gradient is asked

    img = saved["img"]
    constants = _constants(saved["camera_matrix"], depth.dtype, img.h, img.w, 0.5)
    return fused_backward(n, grad_n, saved, constants, depth, INVERSE_DEPTH_FLOOR)


def _axis_views(buf: Tensor, m: int, step: int) -> tuple[Tensor, ...]:
    """Scratch views of :func:`_doubled_edge_aware` along one axis (``step``: 1 or W) for chunks of ``m``."""
    span = m + step
    d, a = buf[0, :, :span], buf[1, :, :span]
    return (d, a, d[:, step:], d[:, :m], a[:, step:], a[:, :m], *(buf[i, :, :m] for i in (2, 3, 4, 5)))


def _doubled_edge_aware(
    x: Tensor, views: tuple[Tensor, ...], limit: Tensor, out: Tensor, k_out: Tensor | None = None
) -> None:
    """``2 g`` of the ``"edge_aware"`` rule along one axis into ``out`` (B, m); ``x`` holds the values from
    ``step`` elements before the chunk to ``step`` after it, ``limit`` the threshold ``0.003 |D_c|``, ``views``
    :func:`_axis_views`; ``k_out`` receives the selection ``k`` (for the backward).

    ``f`` and ``b`` are views of one difference array (``b(p) = f(p - step)``), and ``k`` is the sign formula of
    :func:`sne_kornia.normals.kernels._edge_aware`, so the numbers are twice those of that function.
    """
    d, a, f, back, fa, ba, larger, smaller, diff, k = views
    k = k if k_out is None else k_out
    step = d.shape[1] - f.shape[1]
    torch.sub(x[:, step:], x[:, : d.shape[1]], out=d)
    torch.abs(d, out=a)
    torch.maximum(fa, ba, out=larger)
    torch.minimum(fa, ba, out=smaller)
    lopsided = torch.sub(larger, smaller, alpha=2.0, out=larger)
    torch.sub(f, back, out=diff)
    change = torch.abs(diff, out=smaller).sub_(limit)
    both = torch.minimum(lopsided, change, out=larger).clamp_min_(0.0)
    torch.sub(ba, fa, out=k).mul_(both).sign_()
    torch.add(f, back, out=out).addcmul_(k, diff)
