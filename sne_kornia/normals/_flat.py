"""The layout the fast normal kernels work on: an image as one flat row-major array per batch item.

Shifting a flat array by ``(du, dv)`` pixels is a contiguous slice at offset ``dv * W + du``, so every neighbour of
every pixel is a view, and an elementwise formula over the image is a handful of large vectorised ops. Without
autograd the kernels run the same formulas in cache-sized chunks, writing into preallocated :class:`Buffers`
(the work is memory-bound: keeping the temporaries in the L2 cache is what makes it fast); with autograd or
while tracing they pass :data:`NO_BUFFERS`, and every ``out=`` becomes an ordinary out-of-place op.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor

# Elements per buffer and step of a chunked kernel with _CACHED_BUFFERS float buffers (6 x 512 KiB of float32,
# within the 2 x 2 MiB L2 of the benchmark machine). A kernel with other buffers takes proportionally more or
# fewer elements, never fewer than half: 65536, twice PyTorch's grain for splitting an op over two threads (see
# Buffers.for_chunks). Larger than the cache alone would ask: each op is a parallel region, and on the shared
# machine fewer chunks made SNE faster (65536 -> 131072: 3.4 -> 2.3 x the default estimator's time, load 4-5).
_CHUNK = 131072
_CACHED_BUFFERS = 6

# (du, dv) of one neighbour of each opposite pair; the other one is (-du, -dv).
PAIRS = ((1, 0), (0, 1), (1, 1), (1, -1))


def is_tracing() -> bool:
    """True under ``torch.jit.trace``, ``torch.compile`` and ONNX export: only plain out-of-place ops then."""
    return bool(torch.jit.is_tracing() or torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export())


class Flat:
    """Row-major flat views of a padded ``(B, 1, H, W)`` image, ``(B, L)`` each.

    The working range is the full-width rows ``pad .. H - pad`` (``L = (H - 2 pad) W`` elements); its left and
    right ``pad`` columns read wrapped-around neighbours, finite but meaningless, and are masked out like any
    pixel without a full window.
    """

    def __init__(self, image: Tensor, pad: int) -> None:
        b, _, h, w = image.shape
        self.b, self.h, self.w, self.pad = b, h, w, pad
        self.rows = h - 2 * pad
        self.length = self.rows * w
        # `pad` extra elements at both ends keep the corner offsets (+-pad rows, +-pad columns) in range.
        self.data = torch.nn.functional.pad(image.reshape(b, h * w), (pad, pad))
        self.base = pad + pad * w

    @classmethod
    def empty(cls, b: int, h: int, w: int, pad: int, dtype: torch.dtype) -> Flat:
        """A zero-padded flat buffer to write the image into, through :meth:`image` (no copy of a padded one)."""
        self = cls.__new__(cls)
        self.b, self.h, self.w, self.pad = b, h, w, pad
        self.rows = h - 2 * pad
        self.length = self.rows * w
        self.data = torch.empty(b, h * w + 2 * pad, dtype=dtype)
        self.data[:, :pad].zero_()
        self.data[:, h * w + pad :].zero_()
        self.base = pad + pad * w
        return self

    def image(self) -> Tensor:
        """The ``(B, 1, H, W)`` image inside the padding (a view)."""
        return self.data[:, self.pad : self.pad + self.h * self.w].view(self.b, 1, self.h, self.w)

    def at(self, offset: int, extra: int = 0) -> Tensor:
        """The working range shifted by ``offset`` elements, widened by ``extra`` on both sides."""
        start = self.base + offset - extra
        return self.data[:, start : start + self.length + 2 * extra]

    def offset(self, du: int, dv: int) -> int:
        return dv * self.w + du

    def grid(self, x: Tensor) -> Tensor:
        """A ``(B, L)`` working-range tensor as ``(B, rows, W)``."""
        return x.view(-1, self.rows, self.w)


def window_all(valid: Tensor, pad: int) -> Tensor:
    """True where every pixel of the ``(2 pad + 1)^2`` window is True; output cropped by ``pad``."""
    h, w = valid.shape[-2:]
    size = 2 * pad + 1
    rows = valid[..., 0 : h - 2 * pad, :]
    for i in range(1, size):
        rows = rows & valid[..., i : h - 2 * pad + i, :]
    out = rows[..., 0 : w - 2 * pad]
    for j in range(1, size):
        out = out & rows[..., j : w - 2 * pad + j]
    return out


#: A neighbour's inverse-depth difference at most this many units of rounding of ``D_c`` (``ulps * eps * D_c``) is
#: rounding, not a slope: the computed ``D`` carries a few roundings (``1 / Z``, the per-image scale, the input's
#: own cast), so such a difference is wrong by several percent or wholly noise, and the candidate normal through it
#: is a ratio of rounding errors (on a plane facing the camera within 1e-16 those turned SNE 16 deg off). It counts
#: as no candidate, as an exact 0 always did. The bound trades two errors: a larger one drops more ill-conditioned
#: candidates, but a plane whose every difference is below it gets the optical axis (off by its tilt, up to
#: ulps * eps * f rad: 0.2 deg in float32 at f = 2000). Real data stays untouched: 1 mm at 65 m (KITTI's farthest
#: 16-bit depth) is ~128 units in float32, and the KITTI frame's normals are bit-identical with and without it.
#: The 3F2N median does not use it (the median rejects a noisy candidate by itself).
NOISE_ULPS = 16.0


def inverse_noise_bound(d_c: Tensor, out: Tensor | None = None) -> Tensor:
    """``1 / (NOISE_ULPS * eps * D_c)``, clamped to stay finite (``D_c = 0`` where the depth is invalid); a
    constant for autograd (a threshold)."""
    info = torch.finfo(d_c.dtype)
    bound = torch.mul(d_c.detach(), NOISE_ULPS * info.eps, out=out)
    return torch.reciprocal(bound.clamp_min_(info.tiny), out=out)


def resolved_sign(delta: Tensor, inv_bound: Tensor, out: Tensor | None = None) -> Tensor:
    """``sgn(delta)`` where ``|delta|`` is above rounding noise (:data:`NOISE_ULPS`), else 0; ``inv_bound`` is
    :func:`inverse_noise_bound`. Three float ops, cheaper than a comparison and a select on a CPU.

    Out-of-place (autograd, tracing) ``trunc(clamp(delta / bound, -1, 1))``; into ``out``, ``sgn(hardshrink(delta /
    bound, 1 - eps / 2))``, the same values (``|x| > 1 - eps / 2`` is ``|x| >= 1``, and ``sgn`` of the survivors
    is their sign; only the sign of a zero can differ, which no sum sees): PyTorch's CPU ``trunc`` is not
    vectorised, 25x the time of ``sign`` or ``hardshrink`` on 131072 float32 on the benchmark machine.
    """
    scaled = torch.mul(delta, inv_bound, out=out)
    if out is None:
        return torch.trunc(scaled.clamp(-1.0, 1.0))
    just_below_one = 1.0 - torch.finfo(delta.dtype).eps / 2
    return torch.ops.aten.hardshrink.out(scaled, just_below_one, out=out).sign_()


def slope_times_depth(g_u: Tensor, g_v: Tensor, d_c: Tensor, du: int, dv: int, out: Tensor | None = None) -> Tensor:
    """``D_c s`` with ``s = g_u du + g_v dv``, the change of the tangent plane's inverse depth towards ``(du, dv)``."""
    if du and dv:
        s = torch.add(g_u, g_v, alpha=float(du * dv), out=out)
        return torch.mul(s, d_c, out=out)
    return torch.mul(g_u if du else g_v, d_c, out=out)


class Buffers:
    """Named scratch tensors of a chunked kernel, and its chunks; each name holds one quantity and only that.

    ``Buffers.for_chunks(like, length, "alpha beta", bools="kept")`` makes ``(B, width)`` tensors (``like``'s dtype,
    or bool), ``width`` sized for the cache; ``chunks()`` yields ``(lo, hi, buf)`` over ``0 .. length`` with ``buf``
    the first ``hi - lo`` columns of every buffer (``unit``: chunks of whole rows of that many elements).
    """

    inplace = True

    def __init__(self, tensors: dict[str, Tensor], length: int = 0, step: int = 0) -> None:
        self._tensors = tensors
        self._length, self._step = length, step
        self.__dict__.update(tensors)

    @classmethod
    def for_chunks(
        cls, like: Tensor, length: int, names: str, bools: str = "", unit: int = 1, fixed: bool = False
    ) -> Buffers:
        """Buffers named ``names`` (``like``'s dtype) and ``bools``, for chunks of ``length`` elements.

        The chunk holds ``_CHUNK`` elements per buffer when the kernel has ``_CACHED_BUFFERS`` float buffers, fewer
        when it has more (a bool buffer counts a quarter), never fewer than ``_CHUNK / 2``; ``fixed``: exactly
        ``_CHUNK``, for a kernel whose rounding depends on where its chunks end (one that adds into neighbouring
        elements).
        """
        b = like.shape[0]
        n_float, n_bool = len(names.split()), len(bools.split())
        if fixed:
            step = max(1, _CHUNK // b)
        else:
            per_buffer = max(_CHUNK // 2, int(_CHUNK * _CACHED_BUFFERS / max(n_float + n_bool / 4, 1)))
            step = -(-per_buffer // (b * unit)) * unit  # whole units, rounded up (so never below the grain)
        width = min(step, length)
        tensors = {n: torch.empty(b, width, dtype=like.dtype, device=like.device) for n in names.split()}
        tensors.update({n: torch.empty(b, width, dtype=torch.bool, device=like.device) for n in bools.split()})
        return cls(tensors, length, step)

    def chunks(self) -> Iterator[tuple[int, int, Buffers]]:
        views: dict[int, Buffers] = {}
        for lo in range(0, self._length, self._step):
            hi = min(lo + self._step, self._length)
            if hi - lo not in views:  # two widths: the chunk's, and the last, shorter one
                views[hi - lo] = Buffers({name: t[:, : hi - lo] for name, t in self._tensors.items()})
            yield lo, hi, views[hi - lo]


class NoBuffers:
    """Every name is ``None``: ``torch.op(..., out=NO_BUFFERS.x)`` allocates, and autograd can record it."""

    inplace = False

    def __getattr__(self, name: str) -> None:
        return None


NO_BUFFERS = NoBuffers()


def masked_fill(x: Tensor, mask: Tensor, value: float, buf: Buffers | NoBuffers) -> Tensor:
    """``x`` with ``value`` where ``mask``: in place with buffers (``x`` is one), else one out-of-place pass."""
    return x.masked_fill_(mask, value) if buf.inplace else torch.where(mask, value, x)
