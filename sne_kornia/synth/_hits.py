"""The primary rays' hits on boxes, cylinders and balls, each in one pass compiled by Numba, written into the
ray caster's buffers: the same numbers as :meth:`sne_kornia.normals.primitives.Box.intersect` (``Cylinder``,
:class:`sne_kornia.synth.scene.Ball`) followed by the nearest-hit update of
:func:`sne_kornia.synth.geometry.raycast`, bit for bit.

Boxes (vehicles, buildings, walls), poles, trunks and crowns are a frame's objects; NumPy made 40-80 passes over each
one's screen rectangle (the intersection, the normal, the update), here every temporary stays in a register. Bit
for bit because every operation is the NumPy code's own, in its order and its dtype: a Python float in that code
is cast to the arrays' dtype first (NumPy 2's promotion of Python scalars), so the kernels get their constants as
arrays of that dtype, and ``sum_k c_k x_k`` skips the zero coefficients and multiplies by no 1, as
:func:`sne_kornia.normals.primitives._dot` does (the cylinder computes in float64 whatever the rays, as its NumPy
code does, and rounds ``t`` and the normal to the rays' dtype). Single-threaded and ``nogil``; compiled on the
first call for each dtype (about a second each), then cached beside this file (``cache=True``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

if TYPE_CHECKING:
    from sne_kornia.synth.scene import Ball

from sne_kornia.normals.primitives import Box, Cylinder, _dot, _unit, _vec


@numba.njit(cache=True, nogil=True, inline="always")
def _dot3(c, f, j, x0, x1, x2, zero):  # pragma: no cover - compiled
    # primitives._dot: flag 0 skips the term, 1 adds x itself, 2 adds c * x; no term at all gives zero.
    acc = zero
    started = False
    for k in range(3):
        flag = f[j, k]
        if flag == 0:
            continue
        x = x0 if k == 0 else (x1 if k == 1 else x2)
        term = x if flag == 1 else c[j, k] * x
        if started:
            acc = acc + term
        else:
            acc = term
            started = True
    return acc


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _kernel(
    d, r0, r1, c0, c1, lo_hi, col_c, col_f, row_c, row_f, consts, t_best, prim, normals, pid
):  # pragma: no cover
    t_min, tiny, one, zero, inf, farther = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    only_farther = consts[6] != zero
    for r in range(r0, r1):
        for c in range(c0, c1):
            best = t_best[r, c]
            if only_farther and not best > farther:
                continue
            x0, x1, x2 = d[0, r, c], d[1, r, c], d[2, r, c]
            t_far = inf
            e0 = e1 = e2 = zero
            l0 = l1 = l2 = zero
            for j in range(3):
                dd = _dot3(col_c, col_f, j, x0, x1, x2, zero)
                inv = one / (tiny if dd == zero else dd)
                t1 = lo_hi[0, j] * inv
                t2 = lo_hi[1, j] * inv
                entry = t1 if t1 < t2 else t2  # np.minimum / np.maximum: no NaN can occur here
                far = t2 if t1 < t2 else t1
                t_far = far if j == 0 else (t_far if t_far < far else far)
                if j == 0:
                    e0, l0 = entry, dd
                elif j == 1:
                    e1, l1 = entry, dd
                else:
                    e2, l2 = entry, dd
            t_near = e0 if e0 > e1 else e1
            t_near = t_near if t_near > e2 else e2
            t = t_near if (t_near <= t_far and t_near > t_min) else inf
            if not t < best:
                continue
            on_x = e0 >= (e1 if e1 > e2 else e2)
            on_y = (not on_x) and e1 >= e2
            # np.where(on, -np.sign(d_local), 0.0): np.sign(0) is +0, so a face on that axis gets -0.0.
            n0 = -(one if l0 > zero else (-one if l0 < zero else zero)) if on_x else zero
            n1 = -(one if l1 > zero else (-one if l1 < zero else zero)) if on_y else zero
            n2 = -(one if l2 > zero else (-one if l2 < zero else zero)) if not (on_x or on_y) else zero
            t_best[r, c] = t
            prim[r, c] = pid
            normals[0, r, c] = _dot3(row_c, row_f, 0, n0, n1, n2, zero)
            normals[1, r, c] = _dot3(row_c, row_f, 1, n0, n1, n2, zero)
            normals[2, r, c] = _dot3(row_c, row_f, 2, n0, n1, n2, zero)


def _coefficients(rows, dtype) -> tuple[np.ndarray, np.ndarray]:
    """A 3x3 of Python floats as the kernel's ``(c, flag)``: the values in ``dtype``, and 0 (skip) / 1 (x) / 2
    (c * x), decided on the Python floats as :func:`~sne_kornia.normals.primitives._dot` decides."""
    c = np.array(rows, dtype=dtype)
    f = np.array([[0 if v == 0.0 else (1 if v == 1.0 else 2) for v in row] for row in rows], dtype=np.int8)
    return c, f


def box_hits(
    box: Box,
    origin: np.ndarray,
    d: np.ndarray,
    rect: tuple[int, int, int, int],
    t_best: np.ndarray,
    prim: np.ndarray,
    normals: np.ndarray,
    pid: int,
    t_min: float,
    farther_than: float | None = None,
) -> None:
    """Where a ray of ``rect`` meets ``box`` nearer than ``t_best``: write ``t`` there, ``pid`` into ``prim`` and
    the entry face's normal into ``normals``.

    Args:
        box: the box.
        origin: ``(3,)`` the rays' common origin, of ``d``'s dtype.
        d: ``(3, H, W)`` ray directions (float32 or float64).
        rect: ``(r0, r1, c0, c1)`` the pixels to cast.
        t_best: ``(H, W)`` nearest hit so far (of ``d``'s dtype), updated in place.
        prim: ``(H, W)`` int16 primitive ids, updated in place.
        normals: ``(3, H, W)`` normals (of ``d``'s dtype), updated in place.
        pid: the box's primitive id.
        t_min: hits nearer than this are ignored.
        farther_than: cast only the pixels whose ``t_best`` exceeds it (``None``: all of ``rect``).
    """
    dt = d.dtype
    half = box._half()
    centre = _vec(box.center, "Box.center")
    rows = box.rotation_rows()
    columns = tuple(zip(*rows))
    # The NumPy path's scalars, computed by its own expressions (NumPy scalars of dtype dt).
    local_o = [_dot(col, [origin[i] - centre[i] for i in range(3)]) for col in columns]
    lo_hi = np.array([[-h - oo for oo, h in zip(local_o, half)], [h - oo for oo, h in zip(local_o, half)]], dtype=dt)
    col_c, col_f = _coefficients(columns, dt)
    row_c, row_f = _coefficients(rows, dt)
    consts = np.array(
        [t_min, 1e-12, 1.0, 0.0, np.inf, 0.0 if farther_than is None else farther_than, farther_than is not None],
        dtype=dt,
    )
    r0, r1, c0, c1 = rect
    _kernel(d, r0, r1, c0, c1, lo_hi, col_c, col_f, row_c, row_f, consts, t_best, prim, normals, np.int16(pid))


@numba.njit(cache=True, nogil=True, inline="always")
def _fmin(x, y):  # pragma: no cover - compiled
    # np.fmin: a NaN loses to a number
    if np.isnan(x):
        return y
    if np.isnan(y):
        return x
    return x if x < y else y


@numba.njit(cache=True, nogil=True, inline="always")
def _fmax(x, y):  # pragma: no cover - compiled
    if np.isnan(x):
        return y
    if np.isnan(y):
        return x
    return y if x < y else x


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def quadratic_roots(qa, qb, qc):  # pragma: no cover - compiled
    """:func:`sne_kornia.normals.primitives.quadratic_roots` for one pixel: both roots, sorted, ``inf`` for none."""
    disc = qb * qb - 4.0 * qa * qc
    sq = np.sqrt(disc if (disc > 0.0 or np.isnan(disc)) else 0.0)  # np.maximum(disc, 0.0) keeps a NaN
    q = -0.5 * (qb + np.copysign(sq, qb))
    ra = q / qa
    rb = qc / q
    lo, hi = _fmin(ra, rb), _fmax(ra, rb)
    bad = disc < 0.0 or np.isnan(lo)
    return (np.inf if bad else lo), (np.inf if (bad or np.isnan(hi)) else hi)


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def cap_hit(s_cap, s0, oa, safe, w0, w1, w2, x0, x1, x2, a0, a1, a2, rr):  # pragma: no cover - compiled
    """The cap test of :meth:`~sne_kornia.normals.primitives.Cylinder.intersect` for one ray: ``t`` of the cap's
    plane (``s_cap`` along the axis) and whether the ray meets the cap's disc there (``w``: the origin relative to
    the base, ``x`` the direction, ``a`` the axis, ``rr`` the radius squared, ``safe``: the direction along the
    axis kept off 0)."""
    t = (s_cap - oa) / safe
    finite = np.isfinite(t)
    tt = t if finite else 0.0
    lift = s_cap - s0
    e0 = w0 + tt * x0 - lift * a0
    e1 = w1 + tt * x1 - lift * a1
    e2 = w2 + tt * x2 - lift * a2
    return t, finite and (e0 * e0 + e1 * e1 + e2 * e2) <= rr


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cylinder_kernel(d, r0, r1, c0, c1, axis, flags, scalars, t_best, prim, normals, pid, scratch):  # pragma: no cover
    # scalars: w (3), w_perp (3), oa, qc, s0, s1, radius^2, t_min, farther, only_farther, capped, tiny
    a0, a1, a2 = axis[0, 0], axis[0, 1], axis[0, 2]
    w0, w1, w2, wp0, wp1, wp2 = scalars[0], scalars[1], scalars[2], scalars[3], scalars[4], scalars[5]
    oa, qc, s0, s1, rr, t_min = scalars[6], scalars[7], scalars[8], scalars[9], scalars[10], scalars[11]
    farther, only_farther, capped, tiny = scalars[12], scalars[13] != 0.0, scalars[14] != 0.0, scalars[15]
    inf = np.inf
    for r in range(r0, r1):
        for c in range(c0, c1):
            if only_farther and not t_best[r, c] > farther:
                continue
            x0, x1, x2 = np.float64(d[0, r, c]), np.float64(d[1, r, c]), np.float64(d[2, r, c])
            da = _dot3(axis, flags, 0, x0, x1, x2, 0.0)
            dp0 = x0 - da * a0 if a0 != 0.0 else x0
            dp1 = x1 - da * a1 if a1 != 0.0 else x1
            dp2 = x2 - da * a2 if a2 != 0.0 else x2
            qa = dp0 * dp0 + dp1 * dp1 + dp2 * dp2
            qb = 2.0 * (wp0 * dp0 + wp1 * dp1 + wp2 * dp2)
            lo, hi = quadratic_roots(qa, qb, qc)
            best = inf
            n0 = n1 = n2 = 0.0
            for side in range(2 if capped else 1):
                t = lo if side == 0 else hi
                sv = oa + t * da
                if t > t_min and sv >= s0 and sv <= s1 and t < best:
                    best = t
                    q0, q1, q2 = wp0 + t * dp0, wp1 + t * dp1, wp2 + t * dp2
                    norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
                    inv = 1.0 / (norm if norm > 1e-12 or np.isnan(norm) else 1e-12)
                    n0, n1, n2 = q0 * inv, q1 * inv, q2 * inv
            if capped:
                for end in range(2):
                    s_cap, outward = (s0, -1.0) if end == 0 else (s1, 1.0)
                    safe = da if not abs(da) < tiny else (-tiny if da < 0.0 else tiny)
                    t, on_disc = cap_hit(s_cap, s0, oa, safe, w0, w1, w2, x0, x1, x2, a0, a1, a2, rr)
                    if t > t_min and on_disc and t < best:
                        best = t
                        n0, n1, n2 = a0 * outward, a1 * outward, a2 * outward
            scratch[0] = best  # rounded to the rays' dtype, as the NumPy path's astype
            t_out = scratch[0]
            if t_out < t_best[r, c]:
                t_best[r, c] = t_out
                prim[r, c] = pid
                normals[0, r, c] = n0
                normals[1, r, c] = n1
                normals[2, r, c] = n2


def cylinder_hits(
    cylinder: Cylinder,
    origin: np.ndarray,
    d: np.ndarray,
    rect: tuple[int, int, int, int],
    t_best: np.ndarray,
    prim: np.ndarray,
    normals: np.ndarray,
    pid: int,
    t_min: float,
    farther_than: float | None = None,
) -> None:
    """:func:`box_hits` for a :class:`~sne_kornia.normals.primitives.Cylinder` (its wall, and its caps when
    ``capped``), computed in float64 as its ``intersect`` is; the arguments are :func:`box_hits`'."""
    if cylinder.radius <= 0 or cylinder.height <= 0:
        raise ValueError(f"Cylinder radius and height must be > 0, got {cylinder.radius}, {cylinder.height}")
    b = _vec(cylinder.base, "Cylinder.base")
    a = _unit(_vec(cylinder.axis, "Cylinder.axis"), "Cylinder.axis")
    o = np.asarray(origin, dtype=np.float64)
    # The NumPy path's scalars, by its own expressions.
    w = [o[i] - b[i] for i in range(3)]
    wa, oa = _dot(a, w), _dot(a, o)
    w_perp = [w[i] - wa * a[i] if a[i] else w[i] for i in range(3)]
    qc = _dot((1.0, 1.0, 1.0), [x * x for x in w_perp]) - cylinder.radius**2
    s0 = float(_dot(a, b))
    s1 = s0 + cylinder.height
    axis, flags = _coefficients((a,), np.float64)
    farther = 0.0 if farther_than is None else float(np.asarray(farther_than, dtype=d.dtype))
    scalars = np.array(
        [*w, *w_perp, oa, qc, s0, s1, cylinder.radius**2, t_min, farther, farther_than is not None]
        + [cylinder.capped, np.finfo(np.float64).tiny],
        dtype=np.float64,
    )
    r0, r1, c0, c1 = rect
    scratch = np.empty(1, dtype=d.dtype)
    _cylinder_kernel(d, r0, r1, c0, c1, axis, flags, scalars, t_best, prim, normals, np.int16(pid), scratch)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ball_kernel(d, r0, r1, c0, c1, consts, t_best, prim, normals, pid):  # pragma: no cover - compiled
    rel0, rel1, rel2, cc, t_min, farther = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    zero, floor, inf = consts[7], consts[8], consts[9]
    only_farther = consts[6] != zero
    for r in range(r0, r1):
        for c in range(c0, c1):
            best = t_best[r, c]
            if only_farther and not best > farther:
                continue
            x0, x1, x2 = d[0, r, c], d[1, r, c], d[2, r, c]
            a = x0 * x0 + x1 * x1 + x2 * x2
            half_b = x0 * rel0 + x1 * rel1 + x2 * rel2
            disc = half_b * half_b - a * cc
            t = (-half_b - np.sqrt(disc)) / a
            t = t if (disc >= zero and t > t_min) else inf
            if not t < best:
                continue
            tt = t if np.isfinite(t) else zero
            q0, q1, q2 = rel0 + tt * x0, rel1 + tt * x1, rel2 + tt * x2
            norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
            norm = norm if (norm > floor or np.isnan(norm)) else floor
            t_best[r, c] = t
            prim[r, c] = pid
            normals[0, r, c] = q0 / norm
            normals[1, r, c] = q1 / norm
            normals[2, r, c] = q2 / norm


def ball_hits(
    ball: Ball,
    origin: np.ndarray,
    d: np.ndarray,
    rect: tuple[int, int, int, int],
    t_best: np.ndarray,
    prim: np.ndarray,
    normals: np.ndarray,
    pid: int,
    t_min: float,
    farther_than: float | None = None,
) -> None:
    """:func:`box_hits` for a :class:`~sne_kornia.synth.scene.Ball` (a tree's crown), in the rays' dtype as its
    ``intersect`` computes; the arguments are :func:`box_hits`'."""
    rel = [origin[i] - ball.center[i] for i in range(3)]  # the NumPy path's scalars, by its own expressions
    cc = rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2] - ball.radius**2
    farther = 0.0 if farther_than is None else farther_than
    consts = np.array([*rel, cc, t_min, farther, farther_than is not None, 0.0, 1e-12, np.inf], dtype=d.dtype)
    r0, r1, c0, c1 = rect
    _ball_kernel(d, r0, r1, c0, c1, consts, t_best, prim, normals, np.int16(pid))


def warm_up(dtype: type = np.float32) -> None:
    """Compile (or load from Numba's cache) the kernels of this module, :mod:`~sne_kornia.synth._shadow_hits`,
    :mod:`~sne_kornia.synth._ground_hits` (for ``dtype``) and :mod:`~sne_kornia.synth._tone`, on a 2x2 image: the
    fork server of the generator's workers does it once, so that the workers forked from it do not each load them
    (about 0.35 s apiece)."""
    from sne_kornia.synth._ground_hits import ground_hits, surface_geometry
    from sne_kornia.synth._shadow_hits import shadow_hits
    from sne_kornia.synth._tone import tone
    from sne_kornia.synth.geometry import T_MIN, ground_pieces
    from sne_kornia.synth.scene import Ball, Road, Side

    shapes = (
        Box((0.0, 0.0, 5.0), (1.0, 1.0, 1.0)),
        Cylinder((0.0, 0.0, 5.0), (0.0, 1.0, 0.0), 0.5, 1.0),
        Ball((0.0, 0.0, 5.0), 0.5),
    )
    d = np.ones((3, 2, 2), dtype)
    candidates = np.ones((2, 2), bool)
    for shape, hits in zip(shapes, (box_hits, cylinder_hits, ball_hits)):
        t_best, prim, normals = np.full((2, 2), 9.0, dtype), np.zeros((2, 2), np.int16), np.zeros((3, 2, 2), dtype)
        hits(shape, np.zeros(3, dtype), d, (0, 2, 0, 2), t_best, prim, normals, 6, 1e-4)
        out = np.zeros((2, 2), bool)
        shadow_hits(shape, d, d, candidates, out, (0, 2, 0, 2), [-9.0] * 3, [9.0] * 3, np.ones(3, dtype), 1e-4)
    road = Road(7.0, 0.0, 0.001, 0.01, 0.0, Side(True, 0.15, 2.0), Side(False), camber=(0.02, -0.02))
    t_best, prim, normals = np.full((2, 2), 9.0, dtype), np.zeros((2, 2), np.int16), np.zeros((3, 2, 2), dtype)
    ground_hits(road, 1.65, ground_pieces(road), d, d[1], slice(0, 2), t_best, prim, T_MIN)
    surface_geometry(road, d, t_best, prim, np.zeros(3, dtype), normals, slice(0, 2))
    img, plane = np.zeros((2, 2, 3), np.float32), np.zeros((2, 2), np.float32)
    tone(img, img, candidates, plane, np.zeros(3, np.float32), img, plane, 1.0, img)
