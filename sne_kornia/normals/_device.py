r"""The device path: the ``"tangent"`` normals in a few whole-image ops, for GPUs (and ``torch.compile``).

On a GPU every op is a kernel launch, and the CPU path's cache-sized chunks (:mod:`sne_kornia.normals._flat`)
would multiply them; here each op covers the whole batch and both image axes at once: 39 aten operator calls
per call of the default estimator (``"tangent"`` with ``"edge_aware"``, no mask, orientation ``"camera"``), 40
with the input checks of :func:`~sne_kornia.normals.estimate.estimate_normals` (one copy of the camera matrix to
the host, where its values are checked; no synchronisation besides), whatever the batch size
(``tests/normals/test_normals_device.py`` counts them). The formulas are those of the CPU
path (see :mod:`sne_kornia.normals.estimate`), so the two agree to float round-off:

- The image is one flat row-major array per batch item, padded with ``pad (W + 1)`` zeros (invalid depth) at
  both ends, so that every neighbour of every pixel is a shifted view and the border needs no special case: the
  window test (a sum pool of the validity over the ``(2 pad + 1)^2`` window, zero-padded) is False there.
- Inverse depth is scaled as everywhere (:func:`scale_inverse_depth`) and negated for the ``"camera"``
  orientation: the tangent normal is linear in the inverse depth, so the whole vector follows its sign and no
  flip is needed.
- ``"edge_aware"``: the forward differences along ``u`` and ``v`` are one op on a strided view holding both
  neighbours, the backward differences are a strided view of the same result (``b(p) = f(p - step)``), and the
  selection of the one-sided or the central difference is three ``torch.where``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from sne_kornia.normals.kernels import EDGE_AWARE_RELATIVE, kernel_1d

# Scaled inverse depth is at least this in magnitude (see scale_inverse_depth): a pixel 2^40 times farther than
# the nearest valid one is taken at that distance, so every value, difference and square stays a normal float.
INVERSE_DEPTH_FLOOR = 2.0**-40


def smallest_depth(dtype: torch.dtype) -> float:
    """The smallest depth (or disparity) used: 2^24 times the smallest normal float, 2.0e-31 in float32 and
    3.7e-301 in float64. The normals' gradient grows like 1 / Z; below this it could overflow."""
    return torch.finfo(dtype).tiny * 2.0**24


def valid_depth(depth: Tensor, input_type: str) -> Tensor:
    """Where the depth (or disparity) is usable: finite and >= :func:`smallest_depth`; NaN fails. One clamp and
    one comparison."""
    return torch.clamp(depth, smallest_depth(depth.dtype), torch.finfo(depth.dtype).max) == depth


def scale_inverse_depth(
    depth: Tensor, valid: Tensor, input_type: str, dims: tuple[int, ...], sign: float, out: Tensor | None = None
) -> Tensor:
    """Inverse depth scaled into ``[FLOOR, 1]`` (times ``sign``), ``sign * FLOOR`` where not valid.

    ``Z_min / Z`` for depth (``Z_min`` the nearest valid depth over ``dims``), ``d / d_max`` for disparity. The
    normals do not depend on the scale, which is a constant for autograd; the one division by the depth has the
    gradient ``-(Z_min / Z) / Z``, finite for every valid depth. ``out``: written in place there (no autograd).
    """
    info = torch.finfo(depth.dtype)
    if input_type == "depth":
        zc = _where(valid, depth, float("inf"), out)
        with torch.no_grad():  # no valid pixel: inf, and the largest float keeps Z_min / inf = 0, not NaN
            nearest = torch.amin(zc, dim=dims, keepdim=True).clamp_max(info.max)
            scale = nearest if sign > 0 else -nearest
        inv = torch.div(scale, zc, out=out)
    else:
        dc = _where(valid, depth, 0.0, out)
        with torch.no_grad():
            farthest = torch.amax(dc, dim=dims, keepdim=True).clamp_min(info.tiny)
            scale = farthest if sign > 0 else -farthest
        inv = torch.div(dc, scale, out=out)
    if out is not None:
        return inv.clamp_min_(INVERSE_DEPTH_FLOOR) if sign > 0 else inv.clamp_max_(-INVERSE_DEPTH_FLOOR)
    return inv.clamp_min(INVERSE_DEPTH_FLOOR) if sign > 0 else inv.clamp_max(-INVERSE_DEPTH_FLOOR)


def _where(valid: Tensor, x: Tensor, value: float, out: Tensor | None) -> Tensor:
    """``torch.where(valid, x, value)``, into ``out`` when given (that overload takes tensors only)."""
    if out is None:
        return torch.where(valid, x, value)
    return torch.where(valid, x, torch.tensor(value, dtype=x.dtype), out=out)


def _strided(x: Tensor, size: tuple[int, ...], stride: tuple[int, ...], offset: int) -> Tensor:
    """A strided view of ``x``, a fresh contiguous result of an op (storage offset 0, which compiled code cannot
    query)."""
    return x.as_strided(size, stride, offset)


def _edge_aware(inv: Tensor, start: int, length: int, w: int, sign: float) -> Tensor:
    """``(B, 2, L)`` gradient (``g_u``, ``g_v``) of the flat padded ``inv`` (B, N) at ``start .. start + L``: the
    ``"edge_aware"`` rule of :mod:`sne_kornia.normals.kernels` (``sign``: that of ``inv``)."""
    b, n = inv.shape
    span = length + w  # forward differences from start - w on, so that the backward ones are views of them
    ahead = _strided(inv, (b, 2, span), (n, w - 1, 1), start - w + 1)  # x(p + 1) and x(p + W)
    d = ahead - inv[:, None, start - w : start + length]
    a = d.abs()
    a2 = a * 2.0

    def views(x: Tensor) -> tuple[Tensor, Tensor]:
        # f(p) = d(p); b(p) = d(p - step): d_u one element back, d_v one row (W elements) back
        return x[:, :, w:], _strided(x, (b, 2, length), (2 * span, length + 1, 1), w - 1)

    (f, back), (fa, ba), (f2, b2) = views(d), views(a), views(a2)
    limit = inv[:, None, start : start + length] * (sign * EDGE_AWARE_RELATIVE)  # of |centre|
    changes = (f - back).abs() > limit
    central = (f + back) * 0.5
    one_sided = torch.where(f2 < ba, f, torch.where(b2 < fa, back, central))
    return torch.where(changes, one_sided, central)


def _linear(inv: Tensor, start: int, length: int, w: int, kernel: str, kernel_size: int) -> Tensor:
    """``(B, 2, L)`` gradient with a separable linear kernel (:func:`sne_kornia.normals.kernels.kernel_1d`)."""
    smooth, deriv = kernel_1d(kernel, kernel_size)
    h = kernel_size // 2

    def at(offset: int, extra: int) -> Tensor:
        return inv[:, start + offset - extra : start + offset + length + extra]

    def one(step_s: int, step_d: int) -> Tensor:
        reach = h * step_d
        c = len(smooth) // 2
        src = at(0, reach) * smooth[c] if c else at(0, reach)
        for i in range(1, c + 1):
            src = src + (at(i * step_s, reach) + at(-i * step_s, reach)) * smooth[c + i]
        out = None
        for j in range(1, h + 1):
            ahead, behind = reach + j * step_d, reach - j * step_d
            term = (src[:, ahead : ahead + length] - src[:, behind : behind + length]) * deriv[h + j]
            out = term if out is None else out + term
        assert out is not None
        return out

    return torch.stack((one(w, 1), one(1, w)), dim=1)


def device_tangent(
    depth: Tensor,
    camera_matrix: Tensor,
    mask: Tensor | None,
    input_type: str,
    kernel: str,
    kernel_size: int,
    orientation: str,
) -> tuple[Tensor, Tensor]:
    """``"tangent"`` normals ``(B, 3, H, W)`` and their mask ``(B, 1, H, W)`` in whole-image ops.

    Args:
        depth: ``(B, 1, H, W)`` depth or disparity in the working dtype (checked by the caller).
        camera_matrix: ``(B, 3, 3)`` or ``(1, 3, 3)``.
        mask: optional bool ``(B, 1, H, W)``.
        input_type, kernel, kernel_size, orientation: as :func:`sne_kornia.normals.estimate.estimate_normals`.
    """
    b, _, h, w = depth.shape
    pad = max(kernel_size // 2, 1)
    ext = pad * (w + 1)  # pad rows and pad columns of zeros (invalid) before and after the image
    length = h * w
    flat = F.pad(depth.reshape(b, length), (ext, ext))
    valid = valid_depth(flat, input_type)
    if mask is not None:
        valid = valid & F.pad(mask.reshape(b, length), (ext, ext))
    sign = 1.0 if orientation == "away" else -1.0
    inv = scale_inverse_depth(flat, valid, input_type, (-1,), sign)
    if kernel == "edge_aware":
        g = _edge_aware(inv, ext, length, w, sign)
    else:
        g = _linear(inv, ext, length, w, kernel, kernel_size)
    k = camera_matrix.to(device=inv.device, dtype=inv.dtype)
    n_xy = g * torch.diagonal(k, dim1=-2, dim2=-1)[:, :2, None]
    coords = torch.arange(max(h, w), device=inv.device, dtype=inv.dtype) - k[:, :2, 2:]  # u - cx, v - cy
    grid = (b, h, w)
    # The tangent plane: n = (fx g_u, fy g_v, D_c - g_u (u - cx) - g_v (v - cy)) (estimate.py)
    z = torch.addcmul(inv[:, ext : ext + length].view(grid), g[:, 0].view(grid), coords[:, 0:1, :w], value=-1.0)
    z = torch.addcmul(z, g[:, 1].view(grid), coords[:, 1, :h, None], value=-1.0)
    n = torch.cat((n_xy, z.view(b, 1, length)), dim=1)
    # |n| elementwise (a norm over the channel dim is a slow strided reduction on a CPU); never 0, since z = D_c
    # (at least the floor) where the gradient is 0, so its square root has a finite gradient everywhere.
    z = z.view(b, length)
    n = n / torch.addcmul(torch.addcmul(z * z, n_xy[:, 0], n_xy[:, 0]), n_xy[:, 1], n_xy[:, 1]).sqrt()[:, None]
    if orientation == "ny_nonpositive":  # n . P <= 0 here; the paper's flip keeps that where n_y = 0
        n = torch.where(n[:, 1:2] > 0, -n, n)
    size = 2 * pad + 1
    window = valid[:, ext : ext + length].view(b, 1, h, w).to(inv.dtype)
    inside = F.avg_pool2d(window, size, stride=1, padding=pad, divisor_override=1) == size * size
    # n is finite everywhere (invalid depth was replaced first), so a product zeroes the outside in one op
    return n.view(b, 3, h, w) * inside, inside
