r"""Inverse depth -> normals on the flat layout: the four methods' :math:`n_z` and the shared finish.

Every method gives, per pixel, :math:`n \propto (n_x \cdot a, n_y \cdot a, z)` with :math:`(n_x, n_y) = (f_x g_u,
f_y g_v)`, a scale :math:`a` (SNE's :math:`A`; 1 otherwise) and a :math:`z`, plus the sign of :math:`n \cdot P`
(``facing``); :func:`_orient_and_normalise` turns that into a unit normal with the requested orientation (see
:mod:`sne_kornia.normals.estimate` for the formulas). Without autograd the finish runs in cache-sized chunks
straight into the output; the other paths use the same functions out-of-place. ``"tangent"`` comes here only for
ONNX export and ``torch.jit.trace`` (it has its own kernels: :mod:`sne_kornia.normals._tangent` on the CPU,
:mod:`sne_kornia.normals._device` elsewhere).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from sne_kornia.normals import _pages as pages
from sne_kornia.normals._device import scale_inverse_depth, valid_depth
from sne_kornia.normals._flat import (
    NO_BUFFERS,
    PAIRS,
    Buffers,
    Flat,
    NoBuffers,
    inverse_noise_bound,
    is_tracing,
    masked_fill,
    resolved_sign,
    slope_times_depth,
    window_all,
)
from sne_kornia.normals._sne_sums import sne_sums
from sne_kornia.normals.kernels import flat_gradient

_FINISH_BUFFERS = "norm2 inv_norm neg_inv factor"
_SCALE_BUFFERS = "zz qs xy"  # with SNE's scale A
_FINISH_FLAGS = "degenerate small flip zero_ny ahead dropped axis"


def inverse_depth(depth: Tensor, input_type: str, mask: Tensor | None) -> tuple[Tensor, Tensor]:
    """Inverse depth scaled into ``[2^-40, 1]`` (:func:`sne_kornia.normals._device.scale_inverse_depth`), and the
    validity map."""
    valid = valid_depth(depth, input_type)
    if mask is not None:
        valid = valid & mask
    graph = is_tracing() or (torch.is_grad_enabled() and depth.requires_grad)
    out = None if graph else torch.empty_like(depth, memory_format=torch.contiguous_format)  # one block, not three
    return scale_inverse_depth(depth, valid, input_type, (-2, -1), 1.0, out=out), valid


def normals_from_inverse_depth(
    inv: Tensor, valid: Tensor, camera_matrix: Tensor, method: str, kernel: str, kernel_size: int, orientation: str
) -> tuple[Tensor, Tensor]:
    """Unit normals ``(B, 3, H, W)`` and their mask ``(B, 1, H, W)`` from :func:`inverse_depth`'s output."""
    pad = max(kernel_size // 2, 1)
    b, _, h, w = inv.shape
    k = camera_matrix.to(device=inv.device, dtype=inv.dtype)
    img = Flat(inv, pad)
    # Created before the gradient: the order of the views decides the order autograd sums their gradients in.
    d_c = img.at(0)
    plain = is_tracing()
    depth_graph = plain or (torch.is_grad_enabled() and inv.requires_grad)
    g_u, g_v = flat_gradient(img, kernel, kernel_size, inplace=not depth_graph)
    inside = F.pad(window_all(valid, pad), (pad, pad)).reshape(b, img.length)
    n_x, n_y, q, w_ = gradient_terms(img, g_u, g_v, k)
    scale = ok = None
    if method == "tangent":
        # The tangent plane's inverse depth D_c + g . (x - x_c) gives n = (n_x, n_y, D_c - w) (see estimate.py).
        z = d_c - w_
        facing = d_c  # n . P / Z = w + z = D_c > 0: this n always points away from the camera
    elif method == "sne":
        scale, acc_s = sne_sums(img, d_c, g_u, g_v, q, w_, plain)
        z = torch.addcmul(acc_s, w_, scale, value=-1.0)
        facing = acc_s  # n . P / Z = w A + z = S
    else:
        median = method == "3f2n-median"
        values, defined = _candidates_3f2n(img, d_c, g_u, g_v, median)
        cand, ok = _combine_3f2n(values, defined, median=median)
        z = cand - w_
        facing = cand  # w + z
    if plain or torch.is_grad_enabled():
        norm2 = _squared_norm(q, z, scale, NO_BUFFERS)
        # A = 1 for the other methods: the product keeps the autograd graph (and its rounding) they always had.
        a = torch.ones_like(z) if scale is None else scale
        x, y, z_out = _orient_and_normalise(n_x, n_y, z, norm2, a, facing, q, ok, inside, orientation, NO_BUFFERS)
        n = torch.stack((x, y, z_out), dim=1).view(b, 3, img.rows, w)
        return F.pad(n, (0, 0, pad, pad)), _mask(inside, img)
    n = _output(b, h, w, pad, inv)
    finish = _finish_chunked if orientation == "ny_nonpositive" else _finish_float
    finish(img, (n_x, n_y, z, scale, facing, q, ok, inside), orientation, n)
    return n, _mask(inside, img)


def gradient_terms(img: Flat, g_u: Tensor, g_v: Tensor, k: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(n_x, n_y, q, w)``, each ``(B, L)``, of the gradient ``(g_u, g_v)`` and the ``(B, 3, 3)`` intrinsics ``k``
    (in ``img``'s dtype): ``n_x = f_x g_u``, ``n_y = f_y g_v``, ``q = n_x^2 + n_y^2`` and ``w = g . (u - c)``."""
    fx, fy = k[:, 0, 0].view(-1, 1), k[:, 1, 1].view(-1, 1)
    u = torch.arange(img.w, device=g_u.device, dtype=g_u.dtype).view(1, 1, -1) - k[:, 0, 2].view(-1, 1, 1)
    rows = torch.arange(img.pad, img.h - img.pad, device=g_u.device, dtype=g_u.dtype)
    v = rows.view(1, -1, 1) - k[:, 1, 2].view(-1, 1, 1)
    n_x, n_y = g_u * fx, g_v * fy
    # w = g . (u - c): also n . ray, since n_x (u - cx) / fx = g_u (u - cx).
    if is_tracing():  # exporters take out-of-place ops
        q = torch.addcmul(n_x * n_x, n_y, n_y)
        w = torch.addcmul(img.grid(g_u) * u, img.grid(g_v), v)
    else:  # the same numbers, into the products' fresh results (autograd saves the factors, not the products)
        q = torch.mul(n_x, n_x).addcmul_(n_y, n_y)
        w = torch.mul(img.grid(g_u), u).addcmul_(img.grid(g_v), v)
    return n_x, n_y, q, w.reshape(img.b, img.length)


@torch.no_grad()
def _finish_float(img: Flat, per_pixel: tuple[Tensor | None, ...], orientation: str, n: Tensor) -> None:
    """:func:`_finish_chunked` for the ``"camera"`` and ``"away"`` orientations with float ops only (bool
    comparisons, ``where`` and ``masked_fill`` cost several float ops each on a CPU), the same numbers.

    With ``live`` 1 where the normal is kept (inside, not degenerate, a 3F2N candidate) and 0 elsewhere, and ``s``
    the orientation's sign (``1 - 2 [n . P > 0]`` for ``"camera"``): ``factor = s live / sqrt(|.|^2)`` and the
    optical axis added where inside but not live. ``[x > t]`` is ``sign(max(x - t, 0))``, exact.
    """
    body = [n[:, c, img.pad : img.h - img.pad].view(img.b, img.length) for c in range(3)]
    tiny = torch.finfo(n.dtype).tiny
    axis = 1.0 if orientation == "away" else -1.0
    names = "zz qs norm2 live inside ok s factor xy"
    for lo, hi, buf in Buffers.for_chunks(n, img.length, names).chunks():
        n_x, n_y, z, scale, facing, q, ok, inside = (None if t is None else t[:, lo:hi] for t in per_pixel)
        norm2 = _squared_norm(q, z, scale, buf)
        small = q if scale is None else torch.minimum(q, norm2, out=buf.live)  # norm2 >= q without a scale
        live = torch.sub(small, tiny, out=buf.live).clamp_min_(0.0).sign_()
        if ok is not None:
            live.mul_(buf.ok.copy_(ok))
        inside_f = buf.inside.copy_(inside)
        live.mul_(inside_f)
        # camera: flip where n . P > 0; away: where n . P < 0 (s = 1 - 2 [flip])
        if orientation == "camera":
            flip = torch.clamp_min(facing, 0.0, out=buf.s).sign_()
        else:
            flip = torch.clamp_max(facing, 0.0, out=buf.s).sign_().neg_()
        s = flip.mul_(-2.0).add_(1.0)
        factor = torch.rsqrt(norm2.clamp_min_(tiny), out=buf.factor).mul_(s).mul_(live)
        xy = factor if scale is None else torch.mul(scale, factor, out=buf.xy)
        out_x, out_y, out_z = (c[:, lo:hi] for c in body)
        torch.mul(n_x, xy, out=out_x)
        torch.mul(n_y, xy, out=out_y)
        torch.addcmul(inside_f.sub_(live).mul_(axis), z, factor, out=out_z)


@torch.no_grad()
def _finish_chunked(img: Flat, per_pixel: tuple[Tensor | None, ...], orientation: str, n: Tensor) -> None:
    """:func:`_orient_and_normalise` in chunks, into the body rows of ``n``; ``per_pixel`` holds its ``(B, L)``
    inputs ``n_x, n_y, z, scale, facing, q, ok, inside`` (``scale`` and ``ok`` may be None)."""
    body = [n[:, c, img.pad : img.h - img.pad].view(img.b, img.length) for c in range(3)]
    z = per_pixel[2]
    names = _FINISH_BUFFERS if per_pixel[3] is None else f"{_FINISH_BUFFERS} {_SCALE_BUFFERS}"
    for lo, hi, buf in Buffers.for_chunks(z, img.length, names, bools=_FINISH_FLAGS).chunks():
        n_x, n_y, z, scale, facing, q, ok, inside = (None if t is None else t[:, lo:hi] for t in per_pixel)
        norm2 = _squared_norm(q, z, scale, buf)
        out = [c[:, lo:hi] for c in body]
        _orient_and_normalise(n_x, n_y, z, norm2, scale, facing, q, ok, inside, orientation, buf, out=out)


def _output(b: int, h: int, w: int, pad: int, like: Tensor) -> Tensor:
    """The ``(B, 3, H, W)`` output with its border rows zeroed (the chunked paths write the body rows)."""
    if like.device.type == "cpu":
        n = pages.empty(b, 3, h, w, dtype=like.dtype)
    else:
        n = torch.empty(b, 3, h, w, dtype=like.dtype, device=like.device)
    n[:, :, :pad].zero_()
    n[:, :, h - pad :].zero_()
    return n


def _mask(inside: Tensor, img: Flat) -> Tensor:
    return F.pad(inside.view(img.b, 1, img.rows, img.w), (0, 0, img.pad, img.pad), value=False)


def _squared_norm(q: Tensor, z: Tensor, scale: Tensor | None, buf: Buffers | NoBuffers) -> Tensor:
    """``|(n_x a, n_y a, z)|^2 = q a^2 + z^2``; ``scale`` is ``a`` (SNE's ``A``), None for 1."""
    if scale is None:
        return torch.addcmul(q, z, z, out=buf.norm2)
    # q A^2 without overflowing A^2
    return torch.addcmul(torch.mul(z, z, out=buf.zz), torch.mul(q, scale, out=buf.qs), scale, out=buf.norm2)


def _orient_and_normalise(
    n_x: Tensor,
    n_y: Tensor,
    z: Tensor,
    norm2: Tensor,
    scale: Tensor | None,
    facing: Tensor | None,
    q: Tensor,
    ok: Tensor | None,
    inside: Tensor,
    orientation: str,
    buf: Buffers | NoBuffers,
    out: list[Tensor] | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """``(n_x a, n_y a, z) / |.|`` oriented by ``facing`` (the sign of ``n . P``), 0 outside, the optical axis where
    degenerate (a zero gradient: a fronto-parallel patch, or 3F2N without a candidate).

    ``norm2`` is :func:`_squared_norm`, ``scale`` is ``a`` (None for 1); ``facing`` None means ``n . P > 0``
    wherever the normal is kept (``"tangent"``: ``D_c``); ``ok`` marks where a 3F2N candidate exists. ``out``
    receives the components.
    """
    out_x, out_y, out_z = out if out is not None else (None, None, None)
    tiny = torch.finfo(z.dtype).tiny
    degenerate = torch.le(q, tiny, out=buf.degenerate)
    if scale is not None:  # else norm2 = q + z^2 >= q
        degenerate = torch.logical_or(degenerate, torch.le(norm2, tiny, out=buf.small), out=buf.degenerate)
    if ok is not None:
        degenerate = torch.logical_or(degenerate, ~ok, out=buf.degenerate)
    dropped = torch.logical_or(degenerate, torch.logical_not(inside, out=buf.dropped), out=buf.dropped)
    if not buf.inplace:
        # keeps rsqrt's backward finite where the value is discarded anyway: its gradient there is 0, but
        # 0 * rsqrt(norm2)^3 is NaN where a tiny norm2 outside the valid windows overflowed the cube
        norm2 = torch.where(dropped, 1.0, norm2)
    inv_norm = torch.rsqrt(norm2, out=buf.inv_norm)
    axis = 1.0 if orientation == "away" else -1.0
    if facing is None and orientation != "ny_nonpositive":
        factor = torch.neg(inv_norm, out=buf.factor) if orientation == "camera" else inv_norm
    else:
        if orientation == "camera":
            flip = torch.gt(facing, 0, out=buf.flip)
        elif orientation == "away":
            flip = torch.lt(facing, 0, out=buf.flip)
        elif facing is None:
            flip = torch.ge(n_y, 0, out=buf.flip)
        else:  # the sign of the output n_y is that of n_y (scale >= 0); n_y = 0 falls back to the camera rule
            level = torch.logical_and(
                torch.eq(n_y, 0, out=buf.zero_ny), torch.gt(facing, 0, out=buf.ahead), out=buf.zero_ny
            )
            flip = torch.logical_or(torch.gt(n_y, 0, out=buf.flip), level, out=buf.flip)
        factor = torch.where(flip, torch.neg(inv_norm, out=buf.neg_inv), inv_norm, out=buf.factor)
    factor = masked_fill(factor, dropped, 0.0, buf)
    xy = factor if scale is None else torch.mul(scale, factor, out=buf.xy)
    on_axis = torch.logical_and(degenerate, inside, out=buf.axis)
    # z before x and y: the order the autograd graph (and the rounding of its sums) has always had.
    z_out = masked_fill(torch.mul(z, factor, out=out_z), on_axis, axis, buf)
    return torch.mul(n_x, xy, out=out_x), torch.mul(n_y, xy, out=out_y), z_out


def _candidates_3f2n(img: Flat, d_c: Tensor, g_u: Tensor, g_v: Tensor, median: bool) -> tuple[Tensor, Tensor]:
    """The 8 candidates (n_z,i + w), (B, 8, L), and which are defined: delta_i != 0 for the median, above
    rounding noise (:data:`~sne_kornia.normals._flat.NOISE_ULPS`) for the mean."""
    values, defined = [], []
    inv_bound = None if median else inverse_noise_bound(d_c)
    for du, dv in PAIRS:
        d_s = slope_times_depth(g_u, g_v, d_c, du, dv)
        for sign in (1, -1):
            delta = img.at(sign * img.offset(du, dv)) - d_c
            # the median rejects a noisy candidate by itself; dropping one could only empty a well-posed pixel
            ok = (delta != 0) if median else (resolved_sign(delta, inv_bound) != 0)
            values.append((d_s * sign) / torch.where(ok, delta, torch.ones_like(delta)))
            defined.append(ok)
    return torch.stack(values, dim=1), torch.stack(defined, dim=1)


def _combine_3f2n(values: Tensor, defined: Tensor, median: bool) -> tuple[Tensor, Tensor]:
    count = defined.sum(dim=1)
    if not median:
        total = torch.where(defined, values, torch.zeros_like(values)).sum(dim=1)
        return total / count.clamp_min(1).to(values.dtype), count > 0
    # Undefined candidates sort last; the median of the first `count` is the mean of the two middle ones.
    big = torch.full_like(values, torch.finfo(values.dtype).max)
    ordered = torch.sort(torch.where(defined, values, big), dim=1).values
    lo = ((count - 1).clamp_min(0) // 2).unsqueeze(1)
    hi = (count // 2).clamp_max(values.shape[1] - 1).unsqueeze(1)
    mid = 0.5 * (ordered.gather(1, lo) + ordered.gather(1, hi))
    return torch.where(count > 0, mid.squeeze(1), torch.zeros_like(count, dtype=values.dtype)), count > 0
