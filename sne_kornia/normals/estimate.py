r"""Surface normal estimation from depth (SNE, Fan et al., ECCV 2020), and its ancestor 3F2N.

For a local plane :math:`n_x X + n_y Y + n_z Z + d = 0` seen by a pinhole camera (:math:`X = Z (u - c_x) / f_x`,
:math:`Y = Z (v - c_y) / f_y`), the inverse depth :math:`D = 1 / Z` is linear in the pixel coordinates, and its
image gradient :math:`(g_u, g_v)` gives :math:`n_x = f_x g_u` and :math:`n_y = f_y g_v` (up to one common scale).
Each of the 8 neighbours :math:`i` adds the constraint :math:`n \cdot (P_c - P_i) = 0`, i.e. a candidate
:math:`n_{z,i} = -(n_x \Delta X_i + n_y \Delta Y_i) / \Delta Z_i`.

- ``"tangent"`` (default): no neighbour candidates. The tangent plane of the surface at the pixel has the inverse
  depth :math:`D_c + g_u \Delta u + g_v \Delta v` (it agrees with the surface to first order), and the plane
  equation divided by :math:`Z` gives :math:`n \propto (n_x, n_y, D_c - w)` with
  :math:`w = g_u (u - c_x) + g_v (v - c_y)` (below): exact for exact :math:`D` and :math:`g`, so its error is
  only the gradient's, second order in the pixel size with central differences. SNE and 3F2N reduce to this
  formula on a plane (there every candidate equals it); on a curved surface their neighbour differences
  :math:`\delta_i` carry a first-order curvature term that this one avoids, and at a depth edge their candidates
  mix both sides. It is the closed form of Feng, Xue, Fan (D2NT, ICRA 2023). With the default
  ``"edge_aware"`` difference (see :mod:`sne_kornia.normals.kernels`) the gradient next to a depth discontinuity
  comes from the pixel's own side, which is where most of the remaining error of every estimator sits
  (boundaries of objects, and the steps of rendered or quantised depth): mean error on the analytic scenes /
  3F2N frame 0.019 / 1.00 deg against 0.032 / 1.86 with ``"fd"``, and 0.083 / 2.10 for ``"sne"`` with ``"fd"``
  (with ``"edge_aware"``, SNE: 0.078 / 1.56, its neighbour sum still crosses the edge; 3F2N median: 0.027 / 1.09).
- ``"3f2n-mean"`` / ``"3f2n-median"``: :math:`n_z` is the mean / median of the candidates (Fan et al., 3F2N).
- ``"sne"``: each candidate :math:`(n_x, n_y, n_{z,i})` is normalised and the candidates are combined by the
  optimum on the unit sphere (paper eq. 4-10, written there with spherical angles). All candidates share the
  azimuth of :math:`(n_x, n_y)`, so that optimum is the normalised sum of the unit candidates. We evaluate it in a
  closed form without trigonometry: with :math:`\delta_i = D_i - D_c` (same sign as :math:`\Delta Z_i`),
  :math:`s_i = g_u \Delta u_i + g_v \Delta v_i` and :math:`w = g_u (u - c_x) + g_v (v - c_y)`, the candidate times
  :math:`|\delta_i|` is :math:`(n_x |\delta_i|, n_y |\delta_i|, \operatorname{sgn}(\delta_i) m_i)` with
  :math:`m_i = D_c s_i - w \delta_i`, of norm :math:`r_i = \sqrt{(n_x^2 + n_y^2) \delta_i^2 + m_i^2}`. So
  :math:`n \propto (n_x A, n_y A, B)` with :math:`A = \sum_i |\delta_i| / r_i` and
  :math:`B = \sum_i \operatorname{sgn}(\delta_i) m_i / r_i`: one reciprocal square root per neighbour, no division
  by :math:`\Delta Z_i`, and a neighbour with :math:`\Delta Z_i = 0` (whose candidate has no defined sign)
  simply drops out.

Conventions (all methods, ``official=False``):

- Camera frame: x right, y down, z forward; ``camera_matrix`` is a pinhole matrix ``[[fx, 0, cx], [0, fy, cy],
  [0, 0, 1]]`` with 0-based pixel coordinates.
- Where the inverse-depth gradient is exactly zero (a fronto-parallel patch), or no neighbour gives a candidate,
  the normal is the optical axis (``"tangent"`` gets it from its formula, exactly; the other methods where
  :math:`n_x^2 + n_y^2` is below the smallest normal float).
- ``orientation="camera"`` (default): normals point towards the camera, :math:`n \cdot P \le 0` with :math:`P` the
  3D point (a fronto-parallel plane gives ``(0, 0, -1)``). ``"away"``: :math:`n \cdot P \ge 0`, the convention of
  :func:`kornia.geometry.depth.depth_to_normals` (kornia 0.9): it normalises the cross product
  :math:`\partial P / \partial u \times \partial P / \partial v` of Sobel derivatives of the 3D point map, which
  points away from the camera on every visible surface (``(0, 0, 1)`` on a fronto-parallel plane); it replicates
  the border and does not handle invalid depth, so its values differ from SNE's away from planes.
  ``"ny_nonpositive"``: the paper's flip, :math:`n_y \le 0` (road normals point up); where :math:`n_y = 0` the
  camera rule decides.
- Invalid depth: 0, negative, NaN, +-inf, below the smallest depth used (2^24 times the smallest normal float:
  2.0e-31 in float32, 3.7e-301 in float64; the gradient grows like 1 / Z and must stay finite), or ``False`` in
  ``mask``. A pixel gets an estimate only when every pixel of its ``max(kernel_size, 3)`` square window (the
  derivative kernel and the 8 neighbours) is valid and inside the image; other pixels, the image border included
  (``kernel_size // 2`` pixels, at least 1), get a zero normal and ``False`` in the returned mask. Invalid values
  are replaced before any arithmetic, so no NaN or inf reaches the output or the gradients.
- Inverse depth is rescaled per image to ``Z_min / Z`` (``Z_min`` the nearest valid depth; disparity: divided by
  its largest valid value), at least 2^-40: normals do not depend on that scale, float32 stays far from under-
  and overflow in any depth unit, and a pixel more than 2^40 times farther than the nearest one is taken at that
  distance. The scale is a constant for autograd.
- float16 / bfloat16 inputs are computed in float32 and the result is cast back; so is the gradient (float16: inf
  only where the float32 gradient exceeds 65504, at depths of a few millimetres).
- SNE and the 3F2N mean take no candidate from a neighbour whose inverse-depth difference is at rounding level (at most
  ``NOISE_ULPS = 16`` units of rounding of the pixel's value): it is a ratio of two rounding errors, not a slope.
- Implementation (where to look): the checks are :mod:`sne_kornia.normals.checks`. ``"tangent"`` (the default)
  has two implementations: on the CPU, :mod:`sne_kornia.normals._tangent` runs the whole estimate in cache-sized
  chunks of rows with float ops only (the work is memory-bound), without autograd or with a gradient w.r.t. the
  depth and the ``"edge_aware"`` kernel (its backward one pass compiled by Numba,
  :mod:`sne_kornia.normals._tangent_fused`); on other devices, for other gradients and under ``torch.compile``,
  :mod:`sne_kornia.normals._device` computes it in 39 whole-image operator calls at any batch size (40 with the
  input checks: the camera matrix is checked on the host after one copy). The other methods work on a flat
  row-major array (:mod:`sne_kornia.normals._flat`), so every neighbour is a contiguous shifted view; the gradient
  is :func:`sne_kornia.normals.kernels.flat_gradient`,
  the methods and the orientation :mod:`sne_kornia.normals._methods`, SNE's neighbour sums
  :mod:`sne_kornia.normals._sne_sums`. Without autograd SNE's sums run on the CPU in one fused pass compiled by
  Numba (:mod:`sne_kornia.normals._sne_fused`; about 4x the chunked torch kernel's speed, compiled on the first call);
  on other devices they, the ``"edge_aware"`` difference and the final normalisation (every device) run in chunks
  with preallocated buffers; with autograd SNE's sums use the same chunked forward and
  a hand-written backward (a :class:`torch.autograd.Function`, once differentiable). ONNX export and
  ``torch.jit.trace`` take plain out-of-place ops (:mod:`sne_kornia.normals._methods`) for every method. Each
  formula is written once per path; the paths agree to float round-off.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sne_kornia.normals import _pages as pages
from sne_kornia.normals._device import device_tangent
from sne_kornia.normals._methods import inverse_depth, normals_from_inverse_depth
from sne_kornia.normals._tangent import tangent_cpu
from sne_kornia.normals.checks import check_camera_matrix, check_choice, check_depth, check_image_size, check_mask
from sne_kornia.normals.kernels import check_kernel

__all__ = [
    "estimate_normals",
    "SNE",
    "METHODS",
    "ORIENTATIONS",
    "INPUT_TYPES",
    "DEFAULT_METHOD",
    "DEFAULT_KERNEL",
    "DEFAULT_KERNEL_SIZE",
]

METHODS = ("sne", "3f2n-mean", "3f2n-median", "tangent")
ORIENTATIONS = ("camera", "away", "ny_nonpositive")
INPUT_TYPES = ("depth", "disparity")
# The default is the most accurate estimator we measured on both accuracy sets (bench/bench_normals.py, mean
# folded angular error, analytic scenes / 3F2N android frame): "tangent" with the "edge_aware" difference
# 0.019 / 1.00 deg, against SNE (the paper's, fd 3) 0.083 / 2.10, 3F2N median 0.037 / 1.87, kornia
# depth_to_normals 0.034 / 2.06 and OpenCV RgbdNormals CROSS_PRODUCT 0.076 / 1.86; it is also the cheapest (no
# neighbour loop). With the plain central difference, SNE and 3F2N do better than with smoothing kernels, whose
# blur helps only on noisy depth.
DEFAULT_METHOD = "tangent"
DEFAULT_KERNEL = "edge_aware"
DEFAULT_KERNEL_SIZE = 3


def _check_settings(method: str, kernel: str, kernel_size: int, input_type: str, orientation: str) -> None:
    check_choice("method", method, METHODS)
    check_kernel(kernel, kernel_size)
    check_choice("input_type", input_type, INPUT_TYPES)
    check_choice("orientation", orientation, ORIENTATIONS)


def _check_official(method: str, kernel: str, kernel_size: int, orientation: str) -> None:
    given = {"method": method, "kernel": kernel, "kernel_size": kernel_size, "orientation": orientation}
    allowed = {
        "method": (DEFAULT_METHOD, "sne"),
        "kernel": (DEFAULT_KERNEL, "fd"),
        "kernel_size": (DEFAULT_KERNEL_SIZE, 3),
        "orientation": ("camera", "ny_nonpositive"),
    }
    for name, value in given.items():
        if value not in allowed[name]:
            raise ValueError(
                f"official=True reproduces the authors' SNE (method 'sne', kernel 'fd' of size 3, orientation "
                f"'ny_nonpositive'); {name}={value!r} conflicts with it"
            )


def estimate_normals(
    depth: Tensor,
    camera_matrix: Tensor,
    *,
    method: str = DEFAULT_METHOD,
    kernel: str = DEFAULT_KERNEL,
    kernel_size: int = DEFAULT_KERNEL_SIZE,
    input_type: str = "depth",
    mask: Tensor | None = None,
    orientation: str = "camera",
    official: bool = False,
    return_mask: bool = False,
    _path: str | None = None,
) -> Tensor | tuple[Tensor, Tensor]:
    r"""Estimate unit surface normals from a depth (or disparity) map with SNE or 3F2N.

    See the module docstring for the method, the closed form and every convention (orientation, invalid
    pixels, borders).

    Args:
        depth: depth :math:`Z` (any unit) or, with ``input_type="disparity"``, disparity / inverse depth, of shape
            :math:`(B, 1, H, W)`, floating point. Not modified.
        camera_matrix: pinhole intrinsics :math:`(B, 3, 3)`, :math:`(1, 3, 3)` or :math:`(3, 3)`, broadcast over B.
        method: ``"tangent"`` (default, the most accurate), ``"sne"`` (the paper's), ``"3f2n-mean"`` or
            ``"3f2n-median"`` (the median of an even number of candidates is the mean of the two middle ones).
        kernel: inverse-depth derivative: ``"edge_aware"`` (default; the central difference except across a
            depth discontinuity), ``"fd"`` (the paper's central difference), ``"sobel"``, ``"prewitt"`` or
            ``"scharr"`` (see :mod:`sne_kornia.normals.kernels`).
        kernel_size: odd kernel size, 3..11 (``"scharr"``: 3 only).
        input_type: ``"depth"`` or ``"disparity"``; disparity is used as inverse depth directly (normals do not
            depend on its scale, so no baseline is needed).
        mask: optional bool :math:`(B, 1, H, W)`, ``True`` where the depth may be used.
        orientation: ``"camera"`` (:math:`n \cdot P \le 0`, default), ``"away"`` (:math:`n \cdot P \ge 0`, like
            :func:`kornia.geometry.depth.depth_to_normals`) or ``"ny_nonpositive"`` (the paper's flip).
        official: reproduce the SNE-RoadSeg authors' released implementation, quirks included (see
            :mod:`sne_kornia.normals.official`); not differentiable. ``method``, ``kernel``, ``kernel_size``,
            ``orientation`` and ``input_type`` must then be left at their defaults or set to the values the
            official code uses (``"sne"``, ``"fd"``, 3, ``"ny_nonpositive"``, ``"depth"``); the defaults stand for
            those.
        return_mask: also return the bool mask of pixels that got an estimate.
        _path: private, for tests and benchmarks: ``"cpu"`` or ``"device"`` forces the ``"tangent"`` method's
            implementation (default: ``"cpu"`` for CPU tensors, the device path for others and under
            ``torch.compile``).

    Returns:
        unit normals :math:`(B, 3, H, W)` in the camera frame (x right, y down, z forward), dtype of ``depth``,
        zero where there is no estimate; and, with ``return_mask``, the mask :math:`(B, 1, H, W)`.

    Example:
        >>> K = torch.tensor([[500.0, 0.0, 16.0], [0.0, 500.0, 12.0], [0.0, 0.0, 1.0]])
        >>> depth = torch.full((1, 1, 24, 32), 5.0)
        >>> normals, valid = estimate_normals(depth, K, return_mask=True)
        >>> normals.shape, normals[0, 2, 12, 16].item(), valid[0, 0, 0, 0].item()  # facing the camera; border
        (torch.Size([1, 3, 24, 32]), -1.0, False)
    """
    check_depth(depth)
    if official:  # before the generic checks, so that a conflicting setting is named as such
        _check_official(method, kernel, kernel_size, orientation)
    _check_settings(method, kernel, kernel_size, input_type, orientation)
    if mask is not None:
        mask = check_mask(mask, depth)
    camera_matrix = check_camera_matrix(camera_matrix, depth.shape[0])

    if official:
        from sne_kornia.normals.official import official_normals

        if input_type != "depth":
            raise ValueError("official=True takes metric depth only, got input_type='disparity'")
        normals, valid = official_normals(depth, camera_matrix, mask=mask)
        return (normals, valid) if return_mask else normals

    check_image_size(depth, kernel_size)
    b, _, h, w = depth.shape
    if b == 0 and not torch.jit.is_tracing():  # an empty batch has empty normals (chunks are sized per image)
        normals = depth.new_zeros(0, 3, h, w)
        return (normals, torch.zeros(0, 1, h, w, dtype=torch.bool, device=depth.device)) if return_mask else normals
    compute = torch.float32 if depth.dtype in (torch.float16, torch.bfloat16) else depth.dtype
    work = depth.to(compute)
    if method == "tangent" and not _exporting():
        path = _path or ("cpu" if work.device.type == "cpu" else "device")
        graph = torch.is_grad_enabled() and (work.requires_grad or camera_matrix.requires_grad)
        # The CPU kernel's hand-written backward: w.r.t. the depth, with the edge-aware kernel (the default).
        chunked = not graph or (kernel == "edge_aware" and not camera_matrix.requires_grad)
        settings = (mask, input_type, kernel, kernel_size, orientation)
        if path == "cpu" and chunked and not torch.compiler.is_compiling():
            normals, out_mask = tangent_cpu(work, camera_matrix, *settings)
        else:
            normals, out_mask = device_tangent(work, camera_matrix, *settings)
    else:
        settings = (input_type, method, kernel, kernel_size, orientation)
        graph = torch.is_grad_enabled() and (work.requires_grad or camera_matrix.requires_grad)
        eager = not (_exporting() or torch.compiler.is_compiling())  # first: b is traced while exporting
        if eager and b > 1 and work.device.type == "cpu" and not graph:
            # One image at a time: a batch's temporaries are B times larger, and fresh large blocks cost a page
            # fault per 4 KiB (SNE at 1242x375 batch 8 on a 2-core VM: 152 ms, against 8 x 8.2 for 8 calls).
            # Every step is per image (the inverse depth is scaled per image), so the numbers are the same.
            parts = [
                _inverse_depth_to_normals(
                    work[i : i + 1],
                    camera_matrix[i : i + 1] if camera_matrix.shape[0] > 1 else camera_matrix,
                    None if mask is None else mask[i : i + 1],
                    *settings,
                )
                for i in range(b)
            ]
            normals = pages.empty(b, 3, h, w, dtype=work.dtype)
            for i, (n, _) in enumerate(parts):
                normals[i : i + 1].copy_(n)
            out_mask = torch.cat([m for _, m in parts])
        else:
            normals, out_mask = _inverse_depth_to_normals(work, camera_matrix, mask, *settings)
    normals = normals.to(depth.dtype)
    return (normals, out_mask) if return_mask else normals


def _inverse_depth_to_normals(
    work: Tensor,
    camera_matrix: Tensor,
    mask: Tensor | None,
    input_type: str,
    method: str,
    kernel: str,
    kernel_size: int,
    orientation: str,
) -> tuple[Tensor, Tensor]:
    """The flat-layout methods (every one but the CPU and device kernels of ``"tangent"``): normals and mask."""
    inv, valid = inverse_depth(work, input_type, mask)
    return normals_from_inverse_depth(inv, valid, camera_matrix, method, kernel, kernel_size, orientation)


def _exporting() -> bool:
    """ONNX export or ``torch.jit.trace``: the plain-op path of :mod:`sne_kornia.normals._methods`, which every
    exporter takes (the device path's strided views do not export)."""
    return bool(torch.jit.is_tracing() or torch.onnx.is_in_onnx_export())


class SNE(nn.Module):
    r"""Surface normal estimator module; see :func:`estimate_normals`.

    Args:
        camera_matrix: optional intrinsics :math:`(B, 3, 3)`, :math:`(1, 3, 3)` or :math:`(3, 3)`, stored as a buffer
            (it follows ``.to()`` and ``state_dict``); without it, ``forward`` requires one.
        **settings: the keyword settings of :func:`estimate_normals` (``method``, ``kernel``, ``kernel_size``,
            ``input_type``, ``orientation``, ``official``, ``return_mask``).

    Shape:
        - depth: :math:`(B, 1, H, W)`; output :math:`(B, 3, H, W)` (and a :math:`(B, 1, H, W)` mask with
          ``return_mask``).

    Example:
        >>> K = torch.tensor([[500.0, 0.0, 16.0], [0.0, 500.0, 12.0], [0.0, 0.0, 1.0]])
        >>> sne = SNE(K, kernel="sobel")
        >>> sne(torch.full((2, 1, 24, 32), 5.0)).shape
        torch.Size([2, 3, 24, 32])
    """

    camera_matrix: Tensor | None

    def __init__(
        self,
        camera_matrix: Tensor | None = None,
        *,
        method: str = DEFAULT_METHOD,
        kernel: str = DEFAULT_KERNEL,
        kernel_size: int = DEFAULT_KERNEL_SIZE,
        input_type: str = "depth",
        orientation: str = "camera",
        official: bool = False,
        return_mask: bool = False,
    ) -> None:
        super().__init__()
        if official:  # refused when made, not at the first forward
            _check_official(method, kernel, kernel_size, orientation)
            if input_type != "depth":
                raise ValueError("official=True takes metric depth only, got input_type='disparity'")
        _check_settings(method, kernel, kernel_size, input_type, orientation)
        if camera_matrix is not None:
            batch = camera_matrix.shape[0] if isinstance(camera_matrix, Tensor) and camera_matrix.dim() == 3 else 1
            camera_matrix = check_camera_matrix(camera_matrix, batch)
            self.register_buffer("camera_matrix", camera_matrix.detach().clone())
        else:
            self.camera_matrix = None
        self.method = method
        self.kernel = kernel
        self.kernel_size = kernel_size
        self.input_type = input_type
        self.orientation = orientation
        self.official = official
        self.return_mask = return_mask

    def extra_repr(self) -> str:
        k = "given" if self.camera_matrix is not None else "at call"
        if self.official:  # the authors' estimator: the method settings do not apply, so they are not shown
            return f"official=True, return_mask={self.return_mask}, camera_matrix={k}"
        return (
            f"method={self.method!r}, kernel={self.kernel!r}, kernel_size={self.kernel_size}, "
            f"input_type={self.input_type!r}, orientation={self.orientation!r}, official={self.official}, "
            f"return_mask={self.return_mask}, camera_matrix={k}"
        )

    def forward(
        self, depth: Tensor, camera_matrix: Tensor | None = None, mask: Tensor | None = None
    ) -> Tensor | tuple[Tensor, Tensor]:
        """Normals of ``depth`` (B, 1, H, W); ``camera_matrix`` overrides the stored one."""
        k = camera_matrix if camera_matrix is not None else self.camera_matrix
        if k is None:
            raise ValueError(
                "SNE needs a camera_matrix: pass it to SNE(camera_matrix=...) or to forward(depth, camera_matrix)"
            )
        return estimate_normals(
            depth,
            k,
            method=self.method,
            kernel=self.kernel,
            kernel_size=self.kernel_size,
            input_type=self.input_type,
            mask=mask,
            orientation=self.orientation,
            official=self.official,
            return_mask=self.return_mask,
        )
