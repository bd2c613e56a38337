r"""Separable derivative kernels for the inverse-depth gradient used by SNE.

Every kernel is a pair of 1D filters ``(smooth, deriv)`` applied as a correlation: the derivative along ``u`` is
``deriv`` along the columns of ``smooth`` applied along the rows, and vice versa for ``v``. Both are normalised
so that a linear function gets its exact slope: ``sum(smooth) == 1`` and ``sum(j * deriv[j]) == 1`` with ``j`` the
offset from the centre. SNE's normals do not depend on a common scale of the gradient, but the normalisation
makes :func:`inverse_depth_gradient` a true derivative that callers can reuse.

Kernels (``k`` is the odd size):

- ``"fd"``, k in 3..11: the central finite difference of accuracy order ``k - 1`` (k = 3 is ``[-1, 0, 1] / 2``,
  the paper's choice), no smoothing.
- ``"sobel"``, k in 3..11: binomial smoothing of length ``k`` times the binomial of length ``k - 2`` convolved
  with ``[-1, 0, 1]`` (OpenCV's larger Sobel kernels, normalised).
- ``"prewitt"``, k in 3..11: box smoothing times a linear ramp, i.e. the least-squares plane fit over a
  ``k x k`` window (k = 3 is the classic Prewitt operator).
- ``"scharr"``, k = 3 only: smoothing ``[3, 10, 3] / 16`` with ``[-1, 0, 1] / 2``.
- ``"edge_aware"``, k = 3 only: discontinuity-preserving difference (not a linear filter). Per pixel and axis,
  with the forward and backward differences :math:`f` and :math:`b`: the one-sided difference of smaller
  magnitude where one is less than half the other, :math:`\min(|f|, |b|) < \tfrac12 \max(|f|, |b|)`, and
  the change of slope is not negligible, :math:`|f - b| > 0.003\,|x_c|` (0.3 % of the value itself); the
  central difference :math:`(f + b) / 2` elsewhere.

  Why: a central difference across a depth discontinuity averages the slope of the surface with the jump, so
  every pixel next to an object boundary (and next to the steps of a rendered or quantised depth map) gets a
  normal that belongs to neither side. At a jump one one-sided difference is the surface's own slope and the
  other is the jump, much larger, so the smaller one is the right one. On a smooth surface both are the slope
  to first order and the second-order accurate central difference is kept; where the slope itself is near
  zero (a patch facing the camera) their ratio means nothing, and the scale-free second test keeps the central
  difference there. A spike or ridge of equal one-sided magnitudes also keeps it (no side is the surface's). A
  linear function has :math:`f = b`, so planes stay exact. :func:`kernel_1d` returns its central
  difference (the ``"fd"`` 3 taps).

The gradients are computed with shifted slices (no convolution call), which is fast on CPU, exports to ONNX and
stays differentiable: :func:`inverse_depth_gradient` on an image, :func:`flat_gradient` on the flat row-major
views of the estimator's fast path (:mod:`sne_kornia.normals._flat`), the same numbers.
"""

from __future__ import annotations

from fractions import Fraction
from functools import cache
from math import comb, factorial

import numpy as np
import torch

from sne_kornia.normals._flat import NO_BUFFERS, Buffers, Flat, NoBuffers

__all__ = [
    "KERNELS",
    "valid_kernel_pairs",
    "kernel_1d",
    "inverse_depth_gradient",
    "edge_aware_difference",
    "flat_gradient",
]

_SIZES = (3, 5, 7, 9, 11)
KERNELS: dict[str, tuple[int, ...]] = {
    "fd": _SIZES,
    "sobel": _SIZES,
    "prewitt": _SIZES,
    "scharr": (3,),
    "edge_aware": (3,),
}
# Threshold of the "edge_aware" difference relative to the centre value (the ratio test is one-sided < half
# the other); tuned on the analytic scenes and the 3F2N frame, with a flat optimum (ratio 0.3..0.7 and this
# 1e-3..1e-2 all within 0.003 / 0.03 deg of the best).
EDGE_AWARE_RELATIVE = 3e-3


def valid_kernel_pairs() -> list[tuple[str, int]]:
    """All supported ``(kernel, kernel_size)`` pairs."""
    return [(name, k) for name, sizes in KERNELS.items() for k in sizes]


def check_kernel(kernel: str, kernel_size: int) -> None:
    """A known kernel name and one of its sizes (:data:`KERNELS`)."""
    if not isinstance(kernel, str) or kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {sorted(KERNELS)}, got {kernel!r}")
    if isinstance(kernel_size, bool) or not isinstance(kernel_size, int) or kernel_size not in KERNELS[kernel]:
        pairs = ", ".join(f"({n!r}, {', '.join(map(str, s))})" for n, s in KERNELS.items())
        raise ValueError(
            f"kernel_size {kernel_size!r} is not available for kernel {kernel!r}; valid (kernel, sizes): {pairs}"
        )


def _normalise_deriv(d: np.ndarray) -> np.ndarray:
    offsets = np.arange(len(d)) - len(d) // 2
    return d / float((offsets * d).sum())


@cache
def kernel_1d(kernel: str, kernel_size: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The normalised 1D ``(smooth, deriv)`` filters of a kernel, as float64 tuples of length ``kernel_size``.

    ``"fd"`` returns a smoothing of length 1 (the identity).

    Example:
        >>> kernel_1d("sobel", 3)
        ((0.25, 0.5, 0.25), (-0.5, 0.0, 0.5))
        >>> kernel_1d("fd", 5)[1]
        (0.08333333333333333, -0.6666666666666666, 0.0, 0.6666666666666666, -0.08333333333333333)
    """
    check_kernel(kernel, kernel_size)
    k, h = kernel_size, kernel_size // 2
    offsets = np.arange(-h, h + 1, dtype=np.float64)
    if kernel == "edge_aware":
        return (1.0,), (-0.5, 0.0, 0.5)
    if kernel == "fd":
        # Central difference of the highest accuracy order the k points allow (closed form of the moment
        # conditions sum_j d_j j^m = [m == 1], m = 0..k-1), in exact rationals.
        deriv = np.zeros(k)
        for j in range(1, h + 1):
            c = Fraction((-1) ** (j + 1) * factorial(h) ** 2, j * factorial(h - j) * factorial(h + j))
            deriv[h + j], deriv[h - j] = float(c), -float(c)
        smooth = np.ones(1)
    elif kernel == "sobel":
        smooth = np.array([comb(k - 1, i) for i in range(k)], dtype=np.float64)
        inner = np.array([comb(k - 3, i) for i in range(k - 2)], dtype=np.float64)
        deriv = np.convolve(inner, [1.0, 0.0, -1.0])[::-1].copy()  # correlation form: negative side first
        deriv = _normalise_deriv(deriv)
    elif kernel == "prewitt":
        smooth = np.ones(k)
        deriv = _normalise_deriv(offsets.copy())
    else:  # scharr, 3 only
        smooth = np.array([3.0, 10.0, 3.0])
        deriv = np.array([-0.5, 0.0, 0.5])
    smooth = smooth / smooth.sum()
    return tuple(float(x) for x in smooth), tuple(float(x) for x in deriv)


def _smooth(x: torch.Tensor, taps: tuple[float, ...], dim: int, pad: int) -> torch.Tensor:
    """Symmetric 1D filter along ``dim``, output cropped by ``pad`` on both sides."""
    n = x.shape[dim]
    h = len(taps) // 2
    out = x.narrow(dim, pad, n - 2 * pad)
    if h == 0:
        return out
    out = out * taps[h]
    for j in range(1, h + 1):
        pair = x.narrow(dim, pad + j, n - 2 * pad) + x.narrow(dim, pad - j, n - 2 * pad)
        out = out + pair * taps[h + j]
    return out


def _derive(x: torch.Tensor, taps: tuple[float, ...], dim: int, pad: int) -> torch.Tensor:
    """Antisymmetric 1D filter along ``dim``, output cropped by ``pad`` on both sides."""
    n = x.shape[dim]
    h = len(taps) // 2
    out = None
    for j in range(1, h + 1):
        diff = x.narrow(dim, pad + j, n - 2 * pad) - x.narrow(dim, pad - j, n - 2 * pad)
        term = diff * taps[h + j]
        out = term if out is None else out + term
    return out


def edge_aware_difference(forward: torch.Tensor, backward: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """The ``"edge_aware"`` derivative from the forward / backward differences and the centre value (same shapes).

    Differentiable (a per-pixel selection between differentiable branches) and finite for finite input.

    Example:
        >>> f, b = torch.tensor([1.0, 5.0, 0.02, 0.2, 0.2]), torch.tensor([1.2, 1.0, 0.0, -0.2, -0.05])
        >>> # smooth; a jump ahead; a patch facing the camera; a ridge; a crease
        >>> edge_aware_difference(f, b, torch.full((5,), 10.0))
        tensor([ 1.1000,  1.0000,  0.0100,  0.0000, -0.0500])
    """
    return _edge_aware(forward, backward, EDGE_AWARE_RELATIVE * centre.abs(), NO_BUFFERS)


def _edge_aware(
    forward: torch.Tensor,
    backward: torch.Tensor,
    limit: torch.Tensor,
    buf: Buffers | NoBuffers,
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """:func:`edge_aware_difference` given ``limit = EDGE_AWARE_RELATIVE |centre|``, written into ``buf``'s tensors
    and ``out`` when given (the chunked path).

    The result is ``central + k (f - b) / 2`` with ``k`` in ``{-1, 0, 1}`` (1: the forward difference, -1: the
    backward one, 0: the central one). The tests are exact in floating point: ``min < max / 2`` is the sign of
    ``max - 2 min`` (one rounding of an exact product) and the threshold the sign of ``|f - b| - limit``; ``k`` is
    ``sign((|b| - |f|) v)`` with ``v = max(min(max - 2 min, |f - b| - limit), 0)``: float ops only (comparisons
    into bool tensors are several times slower on a CPU), and a constant for autograd.
    """
    with torch.no_grad():
        f_abs = torch.abs(forward, out=buf.f_abs)
        b_abs = torch.abs(backward, out=buf.b_abs)
        larger = torch.maximum(f_abs, b_abs, out=buf.larger)
        smaller = torch.minimum(f_abs, b_abs, out=buf.smaller)
        lopsided = torch.sub(larger, smaller, alpha=2.0, out=buf.larger)
        diff = torch.sub(forward, backward, out=buf.diff)
        change = torch.sub(torch.abs(diff, out=buf.smaller), limit, out=buf.smaller)
        both = torch.minimum(lopsided, change, out=buf.larger).clamp_min_(0.0)
        k = torch.sub(b_abs, f_abs, out=buf.k).mul_(both).sign_()
    diff = buf.diff if buf.inplace else forward - backward
    central = torch.mul(torch.add(forward, backward, out=out), 0.5, out=out)
    return torch.addcmul(central, k, diff, value=0.5, out=out)


_EDGE_AWARE_BUFFERS = "forward backward limit f_abs b_abs larger smaller diff k"


def inverse_depth_gradient(
    inv_depth: torch.Tensor, kernel: str = "fd", kernel_size: int = 3, pad: int | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Image gradients ``(g_u, g_v)`` of ``inv_depth`` (..., H, W), on the interior only.

    Args:
        inv_depth: tensor of shape :math:`(..., H, W)` (any floating dtype).
        kernel: ``"fd"``, ``"sobel"``, ``"prewitt"``, ``"scharr"`` or ``"edge_aware"``.
        kernel_size: odd size, see :data:`KERNELS`.
        pad: crop on each side of the output, at least ``kernel_size // 2``; default ``kernel_size // 2``.

    Returns:
        two tensors of shape :math:`(..., H - 2 pad, W - 2 pad)`: the derivatives along ``u`` (columns) and
        ``v`` (rows) at the pixels ``[pad:H-pad, pad:W-pad]``.

    Example:
        >>> v, u = torch.meshgrid(torch.arange(5.0), torch.arange(6.0), indexing="ij")
        >>> gu, gv = inverse_depth_gradient(2 * u + 3 * v, "sobel", 3)
        >>> gu.shape, float(gu.mean()), float(gv.mean())
        (torch.Size([3, 4]), 2.0, 3.0)
    """
    smooth, deriv = kernel_1d(kernel, kernel_size)
    h = kernel_size // 2
    pad = h if pad is None else pad
    if pad < h:
        raise ValueError(f"pad must be >= kernel_size // 2 = {h}, got {pad}")
    if inv_depth.shape[-1] <= 2 * pad or inv_depth.shape[-2] <= 2 * pad:
        raise ValueError(
            f"inv_depth must be larger than {2 * pad}x{2 * pad} for a {kernel} kernel of size {kernel_size}, "
            f"got {tuple(inv_depth.shape[-2:])}"
        )
    if kernel == "edge_aware":
        n_v, n_u = inv_depth.shape[-2] - 2 * pad, inv_depth.shape[-1] - 2 * pad
        centre = inv_depth[..., pad : pad + n_v, pad : pad + n_u]

        def at(du: int, dv: int) -> torch.Tensor:
            return inv_depth[..., pad + dv : pad + dv + n_v, pad + du : pad + du + n_u]

        g_u = edge_aware_difference(at(1, 0) - centre, centre - at(-1, 0), centre)
        g_v = edge_aware_difference(at(0, 1) - centre, centre - at(0, -1), centre)
        return g_u, g_v
    g_u = _derive(_smooth(inv_depth, smooth, -2, pad), deriv, -1, pad)
    g_v = _derive(_smooth(inv_depth, smooth, -1, pad), deriv, -2, pad)
    return g_u, g_v


def flat_gradient(img: Flat, kernel: str, kernel_size: int, inplace: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """``(g_u, g_v)`` on the working range of the flat views ``img``, both ``(B, L)``: the fast path's gradient.

    ``inplace`` (no autograd, not tracing) runs ``"edge_aware"`` in cache-sized chunks; the linear kernels are a few
    shifted slices either way.
    """
    if kernel == "edge_aware":
        return _flat_edge_aware(img, inplace)
    smooth, deriv = kernel_1d(kernel, kernel_size)
    h = kernel_size // 2
    length = img.length

    def one(step_s: int, step_d: int) -> torch.Tensor:
        reach = h * step_d
        if len(smooth) == 1:
            src = img.at(0, reach)
        else:
            c = len(smooth) // 2
            src = img.at(0, reach) * smooth[c]
            for i in range(1, c + 1):
                src = torch.add(src, img.at(i * step_s, reach) + img.at(-i * step_s, reach), alpha=smooth[c + i])
        out: torch.Tensor | None = None
        for j in range(1, h + 1):
            ahead, behind = reach + j * step_d, reach - j * step_d
            diff = src[:, ahead : ahead + length] - src[:, behind : behind + length]
            if out is None:  # in place without autograd: the same numbers, one image-sized block fewer
                out = diff.mul_(deriv[h + j]) if inplace else diff * deriv[h + j]
            else:
                out = out.add_(diff, alpha=deriv[h + j]) if inplace else torch.add(out, diff, alpha=deriv[h + j])
        assert out is not None
        return out

    return one(img.w, 1), one(1, img.w)


def _flat_edge_aware(img: Flat, inplace: bool) -> tuple[torch.Tensor, torch.Tensor]:
    d_c = img.at(0)
    if not inplace:
        return tuple(  # type: ignore[return-value]
            edge_aware_difference(img.at(step) - d_c, d_c - img.at(-step), d_c) for step in (1, img.w)
        )
    with torch.no_grad():
        g_u, g_v = torch.empty_like(d_c), torch.empty_like(d_c)
        work = Buffers.for_chunks(d_c, img.length, _EDGE_AWARE_BUFFERS)
        for lo, hi, buf in work.chunks():
            dc = d_c[:, lo:hi]
            limit = torch.mul(torch.abs(dc, out=buf.limit), EDGE_AWARE_RELATIVE, out=buf.limit)
            for out, step in ((g_u, 1), (g_v, img.w)):
                forward = torch.sub(img.at(step)[:, lo:hi], dc, out=buf.forward)
                backward = torch.sub(dc, img.at(-step)[:, lo:hi], out=buf.backward)
                _edge_aware(forward, backward, limit, buf, out=out[:, lo:hi])
    return g_u, g_v
