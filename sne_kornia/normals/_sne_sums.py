r"""SNE's neighbour sums :math:`A = \sum_i |\delta_i| / r_i` and :math:`S = \sum_i \sigma_i D_c s_i \operatorname{sgn}
(\delta_i) / r_i` (see :mod:`sne_kornia.normals.estimate`), forward and hand-written backward.

Per neighbour ``i`` (offset ``sigma (du, dv)`` of a pair, ``sigma = +-1``): ``delta = D_i - D_c``, ``d_s = D_c s``
with ``s = du g_u + dv g_v``, ``m = sigma d_s - w delta`` and ``r^2 = q delta^2 + m^2 = gamma + sigma delta (beta +
sigma alpha delta)`` with ``alpha = q + w^2``, ``beta = -2 w d_s``, ``gamma = d_s^2``. :func:`_neighbour_terms` is that
formula, once: the forward of every torch path (out-of-place while tracing, chunked otherwise) and the backward
recompute it from it, so the backward differentiates exactly what the forward computed. Without autograd on a CPU
the sums come from :mod:`sne_kornia.normals._sne_fused` instead (one compiled loop, ``r^2`` as the sum of squares).
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor

from sne_kornia.normals._flat import (
    NO_BUFFERS,
    PAIRS,
    Buffers,
    Flat,
    NoBuffers,
    inverse_noise_bound,
    resolved_sign,
    slope_times_depth,
)

_FORWARD_BUFFERS = "alpha minus_2w inv_bound d_s beta gamma delta r2 inv_r rho"
_BACKWARD_BUFFERS = "s c2 cm p g_delta g_ds g_s"


def _pair_terms(g_u: Tensor, g_v: Tensor, d_c: Tensor, minus_2w: Tensor, du: int, dv: int, buf) -> tuple[Tensor, ...]:
    """``d_s = D_c s`` of the pair and the coefficients ``beta = -2 w d_s``, ``gamma = d_s^2`` of its ``r^2``."""
    d_s = slope_times_depth(g_u, g_v, d_c, du, dv, out=buf.d_s)
    return d_s, torch.mul(d_s, minus_2w, out=buf.beta), torch.mul(d_s, d_s, out=buf.gamma)


def _neighbour_terms(
    neighbour: Tensor, d_c: Tensor, inv_bound: Tensor, alpha: Tensor, beta: Tensor, gamma: Tensor, sign: float, buf
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``delta``, ``r^2``, ``1 / r`` and ``rho = sgn(delta) / r`` of one neighbour (``sign`` is its ``sigma``).

    ``r^2`` is clamped to the smallest normal number before the reciprocal: ``r = 0`` only where ``delta = 0`` and
    ``s = 0``, whose contribution is 0 and must not make inf. A ``delta`` at rounding level
    (:func:`~sne_kornia.normals._flat.resolved_sign`, ``inv_bound`` its bound) gets ``rho = 0``: no candidate, as
    ``delta = 0``.
    """
    tiny = torch.finfo(d_c.dtype).tiny
    delta = torch.sub(neighbour, d_c, out=buf.delta)
    r2 = torch.addcmul(beta, alpha, delta, value=sign, out=buf.r2)  # built in its buffer: first the inner term
    r2 = torch.addcmul(gamma, delta, r2, value=sign, out=buf.r2)
    inv_r = torch.rsqrt(torch.clamp_min(r2, tiny, out=buf.inv_r), out=buf.inv_r)
    rho = torch.mul(resolved_sign(delta, inv_bound, out=buf.rho), inv_r, out=buf.rho)
    return delta, r2, inv_r, rho


def _neighbours(img: Flat, du: int, dv: int, lo: int, hi: int) -> Iterator[tuple[float, int, Tensor]]:
    """``(sigma, offset, D_i)`` of the two neighbours of a pair, on the elements ``lo:hi`` of the working range.

    Lazily, and without a slice for the whole range: views are autograd nodes, and their order decides the order
    in which autograd sums the gradients of the plain path.
    """
    for sign in (1, -1):
        offset = sign * img.offset(du, dv)
        neighbour = img.at(offset)
        yield float(sign), offset, neighbour if (lo, hi) == (0, img.length) else neighbour[:, lo:hi]


def _sums_span(
    img: Flat,
    lo: int,
    hi: int,
    d_c: Tensor,
    g_u: Tensor,
    g_v: Tensor,
    q: Tensor,
    w: Tensor,
    acc_a: Tensor,
    acc_s: Tensor,
    buf: Buffers | NoBuffers,
) -> tuple[Tensor, Tensor]:
    """Add the 8 neighbours' terms of the elements ``lo:hi`` (the other arguments are those elements) to ``acc_*``."""
    alpha = torch.addcmul(q, w, w, out=buf.alpha)
    minus_2w = torch.mul(w, -2.0, out=buf.minus_2w)
    inv_bound = inverse_noise_bound(d_c, out=buf.inv_bound)
    into_a, into_s = (acc_a, acc_s) if buf.inplace else (None, None)
    for du, dv in PAIRS:
        d_s, beta, gamma = _pair_terms(g_u, g_v, d_c, minus_2w, du, dv, buf)
        for sign, _, neighbour in _neighbours(img, du, dv, lo, hi):
            delta, _, _, rho = _neighbour_terms(neighbour, d_c, inv_bound, alpha, beta, gamma, sign, buf)
            acc_a = torch.addcmul(acc_a, delta, rho, out=into_a)
            acc_s = torch.addcmul(acc_s, d_s, rho, value=sign, out=into_s)
    return acc_a, acc_s


def sne_sums(
    img: Flat, d_c: Tensor, g_u: Tensor, g_v: Tensor, q: Tensor, w: Tensor, plain: bool
) -> tuple[Tensor, Tensor]:
    """``(A, S)``, both ``(B, L)``; ``d_c`` is ``img.at(0)``. ``plain``: out-of-place ops (tracing); with autograd
    :class:`_SNESums` (chunked); else on a CPU the fused kernel of :mod:`sne_kornia.normals._sne_fused`, and the
    chunked one on other devices."""
    if plain:
        zeros = torch.zeros_like(d_c)
        return _sums_span(img, 0, img.length, d_c, g_u, g_v, q, w, zeros, zeros, NO_BUFFERS)
    if torch.is_grad_enabled() and any(t.requires_grad for t in (d_c, g_u, g_v, q, w)):
        return _SNESums.apply(img.data, g_u, g_v, q, w, img)
    if d_c.device.type == "cpu":
        from sne_kornia.normals._sne_fused import fused_sums  # imports Numba: only where SNE runs on a CPU

        return fused_sums(img, g_u, g_v, q, w)
    return _sums_chunked(img, g_u, g_v, q, w)


@torch.no_grad()
def _sums_chunked(img: Flat, g_u: Tensor, g_v: Tensor, q: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    d_c = img.at(0)
    acc_a, acc_s = torch.zeros_like(d_c), torch.zeros_like(d_c)
    for lo, hi, buf in Buffers.for_chunks(d_c, img.length, _FORWARD_BUFFERS).chunks():
        part = slice(lo, hi)
        _sums_span(
            img,
            lo,
            hi,
            d_c[:, part],
            g_u[:, part],
            g_v[:, part],
            q[:, part],
            w[:, part],
            acc_a[:, part],
            acc_s[:, part],
            buf,
        )
    return acc_a, acc_s


@torch.no_grad()
def _sums_backward(
    img: Flat, g_u: Tensor, g_v: Tensor, q: Tensor, w: Tensor, grad_a: Tensor, grad_s: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    r"""Gradients of :math:`\langle g_A, A \rangle + \langle g_S, S \rangle` for the flat data, ``g_u``, ``g_v``, ``q``
    and ``w``, chunked.

    Per neighbour, with ``A_i = delta rho``, ``S_i = sigma d_s rho`` and ``c2 = -(gA delta + sigma gS d_s) rho / r^2``
    (twice the derivative through ``1 / r``; 0 where ``r^2`` was clamped): d/d delta ``= gA rho + q P - w c2 m`` with
    ``P = c2 delta``, d/d d_s ``= sigma (gS rho + c2 m)``, d/dq ``= P delta / 2``, d/dw ``= -c2 m delta``; then
    ``d_s = D_c s`` and ``s = du g_u + dv g_v`` pass it on.
    """
    tiny = torch.finfo(g_u.dtype).tiny
    d_c = img.at(0)
    g_data = torch.zeros_like(img.data)
    g_dc, g_gu, g_gv, g_q, g_w = (torch.zeros_like(d_c) for _ in range(5))
    # Fixed chunks: the sums into g_data's neighbouring elements cross chunk ends, so these decide their rounding.
    work = Buffers.for_chunks(d_c, img.length, f"{_FORWARD_BUFFERS} {_BACKWARD_BUFFERS}", bools="kept", fixed=True)
    for lo, hi, buf in work.chunks():
        part = slice(lo, hi)
        dc, gu, gv, wc, qc, ga, gs = (x[:, part] for x in (d_c, g_u, g_v, w, q, grad_a, grad_s))
        alpha = torch.addcmul(qc, wc, wc, out=buf.alpha)
        minus_2w = torch.mul(wc, -2.0, out=buf.minus_2w)
        inv_bound = inverse_noise_bound(dc, out=buf.inv_bound)
        for du, dv in PAIRS:
            d_s, beta, gamma = _pair_terms(gu, gv, dc, minus_2w, du, dv, buf)
            g_ds = buf.g_ds.zero_()
            for sign, offset, neighbour in _neighbours(img, du, dv, lo, hi):
                delta, r2, inv_r, rho = _neighbour_terms(neighbour, dc, inv_bound, alpha, beta, gamma, sign, buf)
                kept = torch.ge(r2, tiny, out=buf.kept)
                c2 = torch.mul(ga, delta, out=buf.c2).addcmul_(gs, d_s, value=sign)
                c2.mul_(rho).mul_(inv_r).mul_(inv_r).mul_(kept).neg_()
                cm = torch.mul(d_s, sign, out=buf.cm).addcmul_(wc, delta, value=-1.0).mul_(c2)  # c2 m
                p = torch.mul(c2, delta, out=buf.p)
                g_delta = torch.mul(ga, rho, out=buf.g_delta).addcmul_(qc, p).addcmul_(wc, cm, value=-1.0)
                g_data[:, img.base + offset + lo : img.base + offset + hi].add_(g_delta)
                g_dc[:, part].sub_(g_delta)
                g_ds.addcmul_(gs, rho, value=sign).add_(cm, alpha=sign)
                g_q[:, part].addcmul_(p, delta, value=0.5)
                g_w[:, part].addcmul_(cm, delta, value=-1.0)
            # d_s = D_c s with s = du g_u + dv g_v
            s = torch.add(gu, gv, alpha=float(du * dv), out=buf.s) if du and dv else (gu if du else gv)
            g_dc[:, part].addcmul_(s, g_ds)
            g_s = torch.mul(g_ds, dc, out=buf.g_s)
            if du:
                g_gu[:, part].add_(g_s, alpha=float(du))
            if dv:
                g_gv[:, part].add_(g_s, alpha=float(dv))
    g_data[:, img.base : img.base + img.length].add_(g_dc)
    return g_data, g_gu, g_gv, g_q, g_w


class _SNESums(torch.autograd.Function):
    """``(A, S)`` with the chunked forward and the chunked, hand-written backward."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx, data: Tensor, g_u: Tensor, g_v: Tensor, q: Tensor, w: Tensor, img: Flat
    ) -> tuple[Tensor, Tensor]:
        ctx.img = img
        ctx.save_for_backward(data, g_u, g_v, q, w)
        return _sums_chunked(img, g_u, g_v, q, w)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_a: Tensor | None, grad_s: Tensor | None):  # type: ignore[override]
        _, g_u, g_v, q, w = ctx.saved_tensors
        grad_a = torch.zeros_like(g_u) if grad_a is None else grad_a.contiguous()
        grad_s = torch.zeros_like(g_u) if grad_s is None else grad_s.contiguous()
        return *_sums_backward(ctx.img, g_u, g_v, q, w, grad_a, grad_s), None
