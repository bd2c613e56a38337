"""The primary rays' hits on the ground pieces (the road's halves, the sides), all pieces in one pass compiled by
Numba, piece after piece, the nearest hit winning; and, once every hit is known, the depth, world points, lateral
offsets and the ground's and curbs' normals in another (:func:`surface_geometry`).

A piece is the surface ``Y = ground(Z) + level + g s`` (``g`` its cross slope, ``s = X - centre(Z)`` the lateral
offset; see :class:`~sne_kornia.synth.scene.Road`) inside its lateral region. Along a ray from the camera at
``(0, height, 0)`` its height above the surface is ``f(t) = a t^2 + b t + c`` with ``c = f(0) > 0`` (the camera
is above every piece), ``a = (g curvature / 2 - vcurve) d_z^2`` and ``b = d_y - slope d_z - g d_x``: the first
root is ``c / q`` (``q = -(b + sign(b) sqrt(b^2 - 4 a c)) / 2``, the stable form) where the ray descends
(``b < 0``); where it rises it can still meet a surface curving up towards it (``a < 0``), at ``q / a``;
otherwise (``a >= 0``, ``b >= 0``) never. A hit counts inside the piece's region of ``s`` only.

Bit for bit the NumPy formulation this replaced (tested against it), by the rules of :mod:`sne_kornia.synth._hits`:
its operations in its order, its Python floats cast to the rays' dtype, its Python-float branches decided on the
Python floats.
"""

from __future__ import annotations

import numba
import numpy as np

from sne_kornia.synth.scene import Road

REGIONS = ("road", "road_left", "road_right", "left", "right")


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _kernel(d, b0, r0, r1, pids, regions, per_piece, flags, consts, t_best, prim):  # pragma: no cover - compiled
    # per_piece[k]: c, 4 c, a_coef, g; flags[k]: a_coef < 0, g != 0
    t_min, x0, half_curv, half, inf, minus_half, zero = (
        consts[0], consts[1], consts[2], consts[3], consts[4], consts[5], consts[6]
    )  # fmt: skip
    width = d.shape[2]
    for r in range(r0, r1):
        for col in range(width):
            dx, dz = d[0, r, col], d[2, r, col]
            dz2 = dz * dz
            climb = b0[r, col]
            best = t_best[r, col]
            won = prim[r, col]
            for k in range(pids.shape[0]):
                c, four_c, a_coef, g = per_piece[k, 0], per_piece[k, 1], per_piece[k, 2], per_piece[k, 3]
                a = a_coef * dz2
                b = climb - g * dx if flags[k, 1] else climb
                if b >= zero and not flags[k, 0]:
                    continue  # a rising ray, a surface not curving up to it: t = inf, nothing to update
                disc = b * b - four_c * a
                sq = np.sqrt(disc)
                q = minus_half * (b + np.copysign(sq, b))
                if b < zero:
                    t = c / q
                else:
                    t = q / a if flags[k, 0] else inf
                t = t if t > t_min else inf
                z = t * dz
                s = t * dx - (x0 + half_curv * z * z)
                region = regions[k]
                if region == 0:
                    inside = abs(s) <= half
                elif region == 1:
                    inside = s < zero and s >= -half
                elif region == 2:
                    inside = s >= zero and s <= half
                elif region == 3:
                    inside = s < -half
                else:
                    inside = s > half
                if not inside:
                    t = inf
                if t < best:
                    best = t
                    won = pids[k]
            t_best[r, col] = best
            prim[r, col] = won


def ground_hits(
    road: Road,
    height: float,
    pieces: list[tuple[int, float, float, str]],
    d: np.ndarray,
    b0: np.ndarray,
    rows: slice,
    t_best: np.ndarray,
    prim: np.ndarray,
    t_min: float,
) -> None:
    """Cast the rays of ``rows`` against every ground piece, in order, nearest hit winning.

    Args:
        road: the road (centre line, slopes).
        height: the camera's height above the road surface.
        pieces: ``(id, level, cross slope, region)`` per piece, ``region`` one of :data:`REGIONS`.
        d: ``(3, H, W)`` ray directions (float32 or float64).
        b0: ``(H, W)`` the rays' climb relative to the road's profile, ``d_y - slope d_z``.
        rows: the rows to cast (a slice with step 1).
        t_best: ``(H, W)`` nearest hit so far, updated in place.
        prim: ``(H, W)`` int16 primitive ids, updated in place.
        t_min: hits nearer than this are ignored.
    """
    dt = d.dtype
    per_piece, flags = [], []
    for _, level, g, _ in pieces:
        c = height - level + g * road.x0  # geometry.surface_t's Python floats
        if c <= 0:
            raise ValueError(f"the camera must be above the surface: height {height} <= level {level - g * road.x0}")
        a_coef = 0.5 * g * road.curvature - road.vcurve
        per_piece.append((c, 4.0 * c, a_coef, g))
        flags.append((a_coef < 0, bool(g)))
    half = 0.5 * road.width
    consts = np.array([t_min, road.x0, 0.5 * road.curvature, half, np.inf, -0.5, 0.0], dtype=dt)
    pids = np.array([p[0] for p in pieces], dtype=np.int16)
    regions = np.array([REGIONS.index(p[3]) for p in pieces], dtype=np.int8)
    r0, r1, _ = rows.indices(d.shape[1])
    _kernel(d, b0, r0, r1, pids, regions, np.array(per_piece, dt), np.array(flags, np.bool_), consts, t_best, prim)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _surface_kernel(d, t_best, prim, origin, band0, band1, consts, depth, points, lateral, normals):  # pragma: no cover
    x0, half_curv, minus_two_vcurve, slope, curv, minus_curv = (
        consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    )  # fmt: skip
    g_left, g_right, one, zero = consts[6], consts[7], consts[8], consts[9]
    o0, o1, o2 = origin[0], origin[1], origin[2]
    height, width = prim.shape
    for r in range(height):
        for c in range(width):
            pid = prim[r, c]
            dep = zero if pid == -1 else t_best[r, c]
            x, y, z = d[0, r, c], d[1, r, c], d[2, r, c]
            p0, p1, p2 = o0 + dep * x, o1 + dep * y, o2 + dep * z
            depth[r, c] = dep
            points[0, r, c], points[1, r, c], points[2, r, c] = p0, p1, p2
            lateral[r, c] = p0 - (x0 + half_curv * p2 * p2)
            if band0 <= r < band1 and ((pid >= 0 and pid <= 2) or pid == 5):
                # Gradient of Y - ground(Z) - level - g s(X, Z): (-g, 1, -(slope + 2 vcurve Z) + g curvature Z).
                g = g_right if pid == 0 else (g_left if pid == 5 else zero)
                gz = minus_two_vcurve * p2 - slope + curv * g * p2
                inv = one / np.sqrt(one + g * g + gz * gz)
                normals[0, r, c], normals[1, r, c], normals[2, r, c] = -g * inv, inv, gz * inv
            elif pid == 3 or pid == 4:
                # A curb face: the horizontal normal of the parabolic cylinder, turned towards the camera.
                cz = minus_curv * p2
                inv = one / np.sqrt(one + cz * cz)
                nz = cz * inv
                sign = -one if inv * x + nz * z > zero else one
                normals[0, r, c], normals[1, r, c], normals[2, r, c] = sign * inv, zero, sign * nz


def surface_geometry(
    road: Road,
    d: np.ndarray,
    t_best: np.ndarray,
    prim: np.ndarray,
    origin: np.ndarray,
    normals: np.ndarray,
    band: slice,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From the nearest hits: the depth (0 on sky), the world points, the lateral offset ``X - centre(Z)``, and
    the normals of the ground pieces (looked for in the rows ``band`` only, where they were cast) and of the curbs,
    written into ``normals`` (the objects' are already there).

    Args:
        road: the road.
        d: ``(3, H, W)`` ray directions.
        t_best: ``(H, W)`` the nearest hit's ``t`` (camera depth).
        prim: ``(H, W)`` int16 primitive ids (``-1`` sky, ground pieces 0-2 and 5, curbs 3 and 4).
        origin: ``(3,)`` the camera centre, of ``d``'s dtype.
        normals: ``(3, H, W)`` updated in place.
        band: the rows the ground was cast in.

    Returns:
        ``depth`` ``(H, W)``, ``points`` ``(3, H, W)``, ``lateral`` ``(H, W)``, of ``d``'s dtype.
    """
    dt = d.dtype
    g_left, g_right = road.camber
    consts = np.array(
        [road.x0, 0.5 * road.curvature, -2.0 * road.vcurve, road.slope, road.curvature, -road.curvature]
        + [g_left, g_right, 1.0, 0.0],
        dtype=dt,
    )
    depth, lateral = np.empty(prim.shape, dt), np.empty(prim.shape, dt)
    points = np.empty(d.shape, dt)
    band0, band1, _ = band.indices(prim.shape[0])
    _surface_kernel(d, t_best, prim, origin, band0, band1, consts, depth, points, lateral, normals)
    return depth, points, lateral
