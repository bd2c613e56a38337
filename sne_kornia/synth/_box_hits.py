"""The primary rays' hits on an oriented box, in one pass compiled by Numba, written into the ray caster's
buffers: the same numbers as :meth:`sne_kornia.normals.primitives.Box.intersect` followed by the nearest-hit
update of :func:`sne_kornia.synth.geometry.raycast`, bit for bit.

Boxes (vehicles, buildings, walls) are most of a frame's objects; NumPy made about 40 passes over each box's screen
rectangle (the slab test, the entry face's normal, the update), here every temporary stays in a register. Bit for
bit because every operation is the NumPy code's own, in its order and its dtype: a Python float in that code is
cast to the arrays' dtype first (NumPy 2's promotion of Python scalars), so the kernel gets its constants as
arrays of that dtype, and ``sum_k c_k x_k`` skips the zero coefficients and multiplies by no 1, as
:func:`sne_kornia.normals.primitives._dot` does. Single-threaded and ``nogil``; compiled on the first call for
each dtype (about a second), then cached beside this file (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np

from sne_kornia.normals.primitives import Box, _dot, _vec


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
