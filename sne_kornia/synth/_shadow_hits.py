"""The shadow rays' tests against boxes, cylinders and balls, each in one pass compiled by Numba: for the pixels
of an occluder's screen rectangle that are candidates, not yet in shadow and inside its light-space bounds, whether
the ray from the pixel's surface point towards the light meets the occluder. The same decisions as
:func:`sne_kornia.synth.geometry.shadowed`'s NumPy path (the bounds test, then the shape's ``intersect`` with
``with_normals=False``), bit for bit, by the rules of :mod:`sne_kornia.synth._hits`: the NumPy code's operations in
its order and dtypes, its Python floats cast to the arrays' dtype.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

from sne_kornia.normals.primitives import Box, Cylinder, _dot, _safe, _unit, _vec
from sne_kornia.synth._hits import _coefficients, _dot3, cap_hit, quadratic_roots

if TYPE_CHECKING:
    from sne_kornia.synth.scene import Ball


@numba.njit(cache=True, nogil=True, inline="always")
def _in_bounds(ls, r, c, bounds):  # pragma: no cover - compiled
    # geometry.shadowed's conservative filter: inside the occluder's light-space rectangle, not beyond its sunward end
    la, lb, lc = ls[0, r, c], ls[1, r, c], ls[2, r, c]
    return la >= bounds[0] and la <= bounds[1] and lb >= bounds[2] and lb <= bounds[3] and lc <= bounds[4]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _box_kernel(ls, origins, candidates, out, r0, r1, c0, c1, bounds, centre, half, inv, col_c, col_f, consts):  # noqa: E501  # pragma: no cover
    t_min, zero, inf = consts[0], consts[1], consts[2]
    for r in range(r0, r1):
        for c in range(c0, c1):
            if not candidates[r, c] or out[r, c] or not _in_bounds(ls, r, c, bounds):
                continue
            w0, w1, w2 = origins[0, r, c] - centre[0], origins[1, r, c] - centre[1], origins[2, r, c] - centre[2]
            t_far = inf
            t_near = inf
            for j in range(3):
                oo = _dot3(col_c, col_f, j, w0, w1, w2, zero)
                t1 = (-half[j] - oo) * inv[j]
                t2 = (half[j] - oo) * inv[j]
                entry = t1 if t1 < t2 else t2
                far = t2 if t1 < t2 else t1
                t_far = far if j == 0 else (t_far if t_far < far else far)
                t_near = entry if j == 0 else (t_near if t_near > entry else entry)
            if t_near <= t_far and t_near > t_min and np.isfinite(t_near):
                out[r, c] = True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cylinder_kernel(ls, origins, candidates, out, r0, r1, c0, c1, bounds, axis, flags, scalars, scratch):  # noqa: E501  # pragma: no cover
    # scalars: base (3), light direction d (3), d_perp (3), da, qa, s0, s1, radius^2, t_min, capped, safe(da)
    a0, a1, a2 = axis[0, 0], axis[0, 1], axis[0, 2]
    b0, b1, b2, d0, d1, d2 = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    dp0, dp1, dp2, da, qa, s0 = scalars[6], scalars[7], scalars[8], scalars[9], scalars[10], scalars[11]
    s1, rr, t_min, capped, safe = scalars[12], scalars[13], scalars[14], scalars[15] != 0.0, scalars[16]
    inf = np.inf
    for r in range(r0, r1):
        for c in range(c0, c1):
            if not candidates[r, c] or out[r, c] or not _in_bounds(ls, r, c, bounds):
                continue
            o0, o1, o2 = np.float64(origins[0, r, c]), np.float64(origins[1, r, c]), np.float64(origins[2, r, c])
            w0, w1, w2 = o0 - b0, o1 - b1, o2 - b2
            wa = _dot3(axis, flags, 0, w0, w1, w2, 0.0)
            oa = _dot3(axis, flags, 0, o0, o1, o2, 0.0)
            wp0 = w0 - wa * a0 if a0 != 0.0 else w0
            wp1 = w1 - wa * a1 if a1 != 0.0 else w1
            wp2 = w2 - wa * a2 if a2 != 0.0 else w2
            qb = 2.0 * (wp0 * dp0 + wp1 * dp1 + wp2 * dp2)
            qc = (wp0 * wp0 + wp1 * wp1 + wp2 * wp2) - rr
            lo, hi = quadratic_roots(qa, qb, qc)
            best = inf
            for side in range(2 if capped else 1):
                t = lo if side == 0 else hi
                sv = oa + t * da
                if t > t_min and sv >= s0 and sv <= s1 and t < best:
                    best = t
            if capped:
                for end in range(2):
                    s_cap = s0 if end == 0 else s1
                    t, on_disc = cap_hit(s_cap, s0, oa, safe, w0, w1, w2, d0, d1, d2, a0, a1, a2, rr)
                    if t > t_min and on_disc and t < best:
                        best = t
            scratch[0] = best  # rounded to the inputs' dtype, as the NumPy path's astype
            if np.isfinite(scratch[0]):
                out[r, c] = True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ball_kernel(ls, origins, candidates, out, r0, r1, c0, c1, bounds, consts):  # pragma: no cover - compiled
    cen0, cen1, cen2, l0, l1, l2 = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    a, rr, t_min, zero = consts[6], consts[7], consts[8], consts[9]
    for r in range(r0, r1):
        for c in range(c0, c1):
            if not candidates[r, c] or out[r, c] or not _in_bounds(ls, r, c, bounds):
                continue
            e0, e1, e2 = origins[0, r, c] - cen0, origins[1, r, c] - cen1, origins[2, r, c] - cen2
            half_b = l0 * e0 + l1 * e1 + l2 * e2
            cc = e0 * e0 + e1 * e1 + e2 * e2 - rr
            disc = half_b * half_b - a * cc
            t = (-half_b - np.sqrt(disc)) / a
            if disc >= zero and t > t_min and np.isfinite(t):
                out[r, c] = True


def _bounds(lo: list[float], hi: list[float], dtype) -> np.ndarray:
    return np.array([lo[0], hi[0], lo[1], hi[1], hi[2]], dtype=dtype)


def shadow_hits(
    shape: Box | Cylinder | Ball,
    ls: np.ndarray,
    origins: np.ndarray,
    candidates: np.ndarray,
    out: np.ndarray,
    rect: tuple[int, int, int, int],
    lo: list[float],
    hi: list[float],
    light: np.ndarray,
    t_min: float,
) -> None:
    """Mark in ``out`` the pixels of ``rect`` whose shadow ray meets ``shape``.

    Args:
        shape: the occluder (:class:`~sne_kornia.normals.primitives.Box`, ``Cylinder`` or
            :class:`~sne_kornia.synth.scene.Ball`).
        ls: ``(3, H, W)`` the shadow rays' origins in light space (two axes across the light, one along it).
        origins: ``(3, H, W)`` the shadow rays' world origins.
        candidates: ``(H, W)`` bool, the pixels to test.
        out: ``(H, W)`` bool, in shadow so far; set where the ray is blocked (pixels already set are skipped).
        rect: ``(r0, r1, c0, c1)`` the occluder's shadow-volume rectangle.
        lo, hi: the occluder's light-space bounds (Python floats): pixels outside them are not tested.
        light: ``(3,)`` unit direction towards the light, of ``origins``' dtype.
        t_min: hits nearer than this are ignored.
    """
    dt = origins.dtype
    r0, r1, c0, c1 = rect
    bounds = _bounds(lo, hi, dt)
    if isinstance(shape, Box):
        half = shape._half()
        centre = _vec(shape.center, "Box.center")
        columns = tuple(zip(*shape.rotation_rows()))
        local_d = [_dot(col, light) for col in columns]  # NumPy scalars of dt, as in Box.intersect
        inv = np.array([1.0 / (dd if dd != 0 else 1e-12) for dd in local_d], dtype=dt)
        col_c, col_f = _coefficients(columns, dt)
        consts = np.array([t_min, 0.0, np.inf], dtype=dt)
        centre_a, half_a = np.array(centre, dtype=dt), np.array(half, dtype=dt)
        _box_kernel(ls, origins, candidates, out, r0, r1, c0, c1, bounds, centre_a, half_a, inv, col_c, col_f, consts)
    elif isinstance(shape, Cylinder):
        if shape.radius <= 0 or shape.height <= 0:
            raise ValueError(f"Cylinder radius and height must be > 0, got {shape.radius}, {shape.height}")
        b = _vec(shape.base, "Cylinder.base")
        a = _unit(_vec(shape.axis, "Cylinder.axis"), "Cylinder.axis")
        d = np.asarray(light, dtype=np.float64)
        da = _dot(a, d)  # the NumPy path's scalars, by its own expressions
        d_perp = [d[i] - da * a[i] if a[i] else d[i] for i in range(3)]
        qa = _dot((1.0, 1.0, 1.0), [x * x for x in d_perp])
        s0 = float(_dot(a, b))
        axis, flags = _coefficients((a,), np.float64)
        scalars = np.array(
            [*b, *d, *d_perp, da, qa, s0, s0 + shape.height, shape.radius**2, t_min, shape.capped, _safe(da)],
            dtype=np.float64,
        )
        scratch = np.empty(1, dtype=np.result_type(origins, light))
        _cylinder_kernel(ls, origins, candidates, out, r0, r1, c0, c1, bounds, axis, flags, scalars, scratch)
    else:
        lx, ly, lz = light[0], light[1], light[2]
        consts = np.array([*shape.center, lx, ly, lz, lx * lx + ly * ly + lz * lz, shape.radius**2, t_min, 0.0], dt)
        _ball_kernel(ls, origins, candidates, out, r0, r1, c0, c1, bounds, consts)
