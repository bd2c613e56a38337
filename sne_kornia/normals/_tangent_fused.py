r"""The backward of the CPU ``"tangent"`` / ``"edge_aware"`` estimator (:mod:`sne_kornia.normals._tangent`) in one
pass compiled by Numba.

The formulas are those of :func:`sne_kornia.normals._tangent._backward`'s docstring: per pixel, ``dv`` from the
normal and its incoming gradient, the scatter of ``dG_u`` and ``dG_v`` onto the three taps of each axis, then the
chain rule through the inverse depth. In torch ops that was about 40 passes over the image in chunks (more time than
the forward); here every temporary stays in a register. Single-threaded and ``nogil``, as
:mod:`sne_kornia.normals._sne_fused` (safe next to torch's threads and in forked workers). The scatter adds in
pixel order, the torch chunks added axis by axis, so the two agree to float round-off, not bit for bit.

Compiled on the first call for each dtype (about a second), then cached beside this file.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import Tensor


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _backward_kernel(n, grad_n, norm, k_u, k_v, fx, fy, u, v, x, valid, depth, consts, g_data, out):  # pragma: no cover
    # consts: (floor, sign of dZ, zero), in the data's dtype (a Python float would make float32 arithmetic float64)
    floor, direction, zero = consts[0], consts[1], consts[2]
    batch, _, h, w = n.shape
    pad = (g_data.shape[1] - h * w) // 2
    # A row's shares, each to one tap: its own pixel, the next and previous column, the next and previous row.
    # Two passes per row without a dependency between pixels, so that both vectorise.
    shares = np.empty((5, w), dtype=n.dtype)
    own, right, left, down, up = shares[0], shares[1], shares[2], shares[3], shares[4]
    for b in range(batch):
        j = min(b, fx.shape[0] - 1)  # a shared camera matrix is one row
        a_x, a_y = fx[j], fy[j]
        g = g_data[b]
        for r in range(pad, h - pad):
            coord_v = v[j, r]
            i0 = (r - pad) * w
            for c in range(w):
                n0, n1, n2 = n[b, 0, r, c], n[b, 1, r, c], n[b, 2, r, c]
                d0, d1, d2 = grad_n[b, 0, r, c], grad_n[b, 1, r, c], grad_n[b, 2, r, c]
                dot = n0 * d0 + n1 * d1 + n2 * d2
                nm = norm[b, i0 + c]
                dv_x, dv_y, dv_z = (d0 - n0 * dot) / nm, (d1 - n1 * dot) / nm, (d2 - n2 * dot) / nm
                dg_u = dv_x * a_x - dv_z * u[j, c]
                kg_u = k_u[b, i0 + c] * dg_u
                dg_v = dv_y * a_y - dv_z * coord_v
                kg_v = k_v[b, i0 + c] * dg_v
                own[c] = dv_z - (kg_u + kg_u) - (kg_v + kg_v)
                right[c], left[c] = dg_u + kg_u, kg_u - dg_u
                down[c], up[c] = dg_v + kg_v, kg_v - dg_v
            q = pad + r * w  # (r, 0) in the flat buffer; a column step past the row's end wraps, as in the layout
            g[q - 1] += left[0]
            g[q] += own[0] + left[1]
            for c in range(1, w - 1):
                g[q + c] += own[c] + right[c - 1] + left[c + 1]
            g[q + w - 1] += own[w - 1] + right[w - 2]
            g[q + w] += right[w - 1]
            for c in range(w):
                g[q + w + c] += down[c]
            for c in range(w):
                g[q - w + c] += up[c]
        # dx / dZ = -x / Z (depth) or x / d (disparity), 0 where invalid or where the floor clamped x
        for r in range(h):
            for c in range(w):
                xq = x[b, pad + r * w + c]
                live = valid[b, 0, r, c] and abs(xq) > floor
                out[b, 0, r, c] = direction * (g[pad + r * w + c] * (xq / depth[b, 0, r, c])) if live else zero


def fused_backward(
    n: Tensor,
    grad_n: Tensor,
    saved: dict,
    constants: tuple[Tensor, Tensor, Tensor, Tensor],
    depth: Tensor,
    floor: float,
) -> Tensor:
    """d loss / d depth ``(B, 1, H, W)`` from the normals ``n`` and their gradient ``grad_n`` ``(B, 3, H, W)``, the
    forward's ``saved`` selections and norms ``(B, L)``, its halved ``constants`` ``f_x, f_y (B', 1)``,
    ``u - c_x (B', 1, W)``, ``v - c_y (B', H)``, and the depth ``(B, 1, H, W)``; CPU, float32 or float64."""
    img = saved["img"]
    fx, fy, u, v = (t.reshape(t.shape[0], -1) for t in constants)
    direction = 1.0 if saved["input_type"] == "disparity" else -1.0
    consts = np.array([floor, direction, 0.0], dtype=torch.finfo(n.dtype).dtype)
    g_data = np.zeros(img.data.shape, dtype=consts.dtype)
    out = torch.empty_like(depth, memory_format=torch.contiguous_format)
    arrays = (n, grad_n, saved["norm"], saved["k_u"], saved["k_v"], fx[:, 0], fy[:, 0], u, v, img.data)
    _backward_kernel(
        *(t.detach().contiguous().numpy() for t in arrays),
        saved["valid"].contiguous().numpy(),
        depth.detach().contiguous().numpy(),
        consts,
        g_data,
        out.numpy(),
    )
    return out
