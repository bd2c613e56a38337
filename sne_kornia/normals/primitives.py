"""Ray-primitive intersections, exact and vectorised: the one ray caster of the analytic scenes
(:mod:`sne_kornia.normals.scenes`) and of the road-scene generator (:mod:`sne_kornia.synth.geometry`).

Each primitive's ``intersect(origin, directions, t_min)`` takes ``origin`` ``(3,)`` or ``(3, ...)`` and
``directions`` ``(3, ...)`` or ``(3,)`` (NumPy, broadcast against each other; any frame, any length of the
directions) and returns the ray parameter ``t`` of the first hit beyond ``t_min`` (``inf`` on a miss) and the
surface's outward unit normal there, ``(3, ...)``. The arithmetic keeps the arrays' dtype, except the cylinder's,
which is float64 whatever the input (see :meth:`Cylinder.intersect`). Depends on NumPy only (the generator's worker
processes start without torch), except :func:`rotation_matrix`, which imports torch when called (a torch tensor, as
the analytic scenes' API returns it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

__all__ = ["Plane", "Sphere", "Cylinder", "Box", "Primitive", "rotation_matrix", "quadratic_roots"]

Vec3 = Sequence[float]
Matrix3 = tuple[tuple[float, float, float], ...]


def _vec(v: Vec3, name: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 components (x, y, z), got shape {tuple(a.shape)}")
    return float(a[0]), float(a[1]), float(a[2])


def _unit(v: tuple[float, float, float], name: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(a)
    if not n > 0:
        raise ValueError(f"{name} must be a non-zero vector, got {list(v)}")
    return tuple(float(x) for x in a / n)  # type: ignore[return-value]


def _dot(coefficients: Sequence[float], v) -> np.ndarray:
    """``sum_k c_k v[k]`` in the order k = 0, 1, 2, skipping zero coefficients (their products are 0 anyway)
    and multiplying by no 1: an axis-aligned frame then costs nothing and rounds like the explicit formula."""
    out = None
    for c, x in zip(coefficients, v):
        if c == 0.0:
            continue
        term = x if c == 1.0 else c * x
        out = term if out is None else out + term
    return np.zeros_like(v[0]) if out is None else out


def _safe(d: np.ndarray) -> np.ndarray:
    # Components exactly 0 would give 0 * inf = nan; a tiny same-signed value gives inf.
    tiny = np.finfo(np.result_type(d)).tiny
    return np.where(np.abs(d) < tiny, np.where(d < 0, -tiny, tiny), d)


def quadratic_roots(a, b, c) -> tuple[np.ndarray, np.ndarray]:
    """Both real roots of ``a t^2 + b t + c = 0`` (sorted; ``inf`` when none), stable also for ``a -> 0``."""
    with np.errstate(all="ignore"):
        disc = b * b - 4.0 * a * c
        sq = np.sqrt(np.maximum(disc, 0.0))
        q = -0.5 * (b + np.copysign(sq, b))
        r1 = q / a
        r2 = c / q
        lo = np.fmin(r1, r2)
        hi = np.fmax(r1, r2)
    bad = (disc < 0) | np.isnan(lo)
    return np.where(bad, np.inf, lo), np.where(bad | np.isnan(hi), np.inf, hi)


def rotation_matrix(axis: Vec3, angle_deg: float, dtype: torch.dtype | None = None) -> torch.Tensor:
    """Rotation by ``angle_deg`` about ``axis`` (Rodrigues), ``(3, 3)`` of ``dtype`` (``None``: float64).

    Example:
        >>> import torch
        >>> R = rotation_matrix((0, 0, 1), 90.0)
        >>> [round(float(v), 6) for v in R @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)]
        [0.0, 1.0, 0.0]
    """
    import torch

    dtype = torch.float64 if dtype is None else dtype
    a = torch.as_tensor(axis, dtype=dtype)
    norm = torch.linalg.vector_norm(a)
    if not bool(norm > 0):
        raise ValueError(f"axis must be a non-zero vector, got {a.tolist()}")
    a = a / norm
    th = math.radians(angle_deg)
    Kx = torch.tensor([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=dtype)
    return torch.eye(3, dtype=dtype) + math.sin(th) * Kx + (1 - math.cos(th)) * (Kx @ Kx)


@dataclass(frozen=True)
class Plane:
    """The infinite plane ``{X : normal . X + d = 0}`` (``normal`` need not be unit; it is normalised).

    ``Plane((0, -1, 0), 1.65)`` is a road 1.65 m below a level camera (``y`` pointing down).
    """

    normal: Vec3
    d: float

    def intersect(self, origin, directions, t_min: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        raw = _vec(self.normal, "Plane.normal")
        n = _unit(raw, "Plane.normal")
        scale = float(np.linalg.norm(raw))
        denom = _dot(n, directions)
        t = -(_dot(n, origin) + self.d / scale) / _safe(denom)
        t = np.where((t > t_min) & (np.abs(denom) > 0), t, np.inf)
        return t, np.broadcast_to(np.asarray(n, dtype=t.dtype).reshape(3, *([1] * t.ndim)), (3, *t.shape))


@dataclass(frozen=True)
class Sphere:
    """A sphere of ``radius`` around ``center``, seen from outside."""

    center: Vec3
    radius: float

    def intersect(self, origin, directions, t_min: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        if self.radius <= 0:
            raise ValueError(f"Sphere.radius must be > 0, got {self.radius}")
        c = _vec(self.center, "Sphere.center")
        rel = [origin[i] - c[i] for i in range(3)]
        a = _dot((1.0, 1.0, 1.0), [x * x for x in directions])
        b = 2.0 * _dot((1.0, 1.0, 1.0), [d * r for d, r in zip(directions, rel)])
        cc = float(_dot((1.0, 1.0, 1.0), [r * r for r in rel])) - self.radius**2
        with np.errstate(invalid="ignore"):
            disc = b * b - 4 * a * cc
            t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        t = np.where((disc >= 0) & (t > t_min), t, np.inf)
        tt = np.where(np.isfinite(t), t, 0)
        return t, np.stack([(r + tt * d) / self.radius for r, d in zip(rel, directions)])


@dataclass(frozen=True)
class Cylinder:
    """The disc of ``radius`` around ``base``, swept ``height`` along ``axis``; seen from outside.

    ``capped``: a closed solid (its caps are surfaces, and a ray starting inside meets its wall or a cap);
    otherwise an open tube of which only the outer wall counts, for poles whose ends no ray sees.
    ``Cylinder((2, 1.65, 10), (0, -1, 0), 0.1, 4)`` is a 4 m pole on a road 1.65 m below a level camera.
    """

    base: Vec3
    axis: Vec3
    radius: float
    height: float
    capped: bool = True

    def corners(self) -> np.ndarray:
        """``(8, 3)`` corners of the bounding box, x slowest, then the end along the axis, then z."""
        b = np.asarray(_vec(self.base, "Cylinder.base"))
        a = np.asarray(_unit(_vec(self.axis, "Cylinder.axis"), "Cylinder.axis"))
        top = b + self.height * a
        reach = self.radius * np.sqrt(np.maximum(1.0 - a * a, 0.0))  # a disc's extent along each world axis
        lo, hi = np.minimum(b, top) - reach, np.maximum(b, top) + reach
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    def intersect(self, origin, directions, t_min: float = 0.0, with_normals: bool = True):
        """``t`` (and the normals with ``with_normals``), computed in float64 whatever the inputs: for a thin pole
        far away, ``|o - axis|^2 - r^2`` cancels catastrophically in float32; the result has the inputs' dtype."""
        if self.radius <= 0 or self.height <= 0:
            raise ValueError(f"Cylinder radius and height must be > 0, got {self.radius}, {self.height}")
        out_dtype = np.result_type(origin, directions) if np.ndim(directions) or np.ndim(origin) else np.float64
        b = _vec(self.base, "Cylinder.base")
        a = _unit(_vec(self.axis, "Cylinder.axis"), "Cylinder.axis")
        o = np.asarray(origin, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        w = [o[i] - b[i] for i in range(3)]  # origin relative to the base centre
        wa, oa, da = _dot(a, w), _dot(a, o), _dot(a, d)
        w_perp = [w[i] - wa * a[i] if a[i] else w[i] for i in range(3)]
        d_perp = [d[i] - da * a[i] if a[i] else d[i] for i in range(3)]
        qa = _dot((1.0, 1.0, 1.0), [x * x for x in d_perp])
        qb = 2.0 * _dot((1.0, 1.0, 1.0), [x * y for x, y in zip(w_perp, d_perp)])
        qc = _dot((1.0, 1.0, 1.0), [x * x for x in w_perp]) - self.radius**2
        lo, hi = quadratic_roots(np.broadcast_to(qa, np.broadcast_shapes(np.shape(qa), np.shape(qb))).copy(), qb, qc)
        # Along the axis in absolute terms, o . a + t d . a, between the ends.
        s0 = float(_dot(a, b))
        s1 = s0 + self.height
        best = np.full(np.shape(lo), np.inf)
        normal = np.zeros((3, *np.shape(lo))) if with_normals else None
        for t in (lo, hi) if self.capped else (lo,):
            with np.errstate(invalid="ignore"):
                s = oa + t * da
                ok = (t > t_min) & (s >= s0) & (s <= s1) & (t < best)
            best = np.where(ok, t, best)
            if with_normals:
                with np.errstate(invalid="ignore"):
                    tt = np.where(ok, t, 0.0)
                    radial = [wp + tt * dp for wp, dp in zip(w_perp, d_perp)]
                    inv = 1.0 / np.maximum(np.sqrt(_dot((1.0, 1.0, 1.0), [x * x for x in radial])), 1e-12)
                normal = np.where(ok, np.stack([x * inv for x in radial]), normal)
        if self.capped:
            for s_cap, outward in ((s0, -1.0), (s1, 1.0)):
                with np.errstate(all="ignore"):
                    t = (s_cap - oa) / _safe(da)
                    tt = np.where(np.isfinite(t), t, 0.0)
                    rel = [wi + tt * di - (s_cap - s0) * ai for wi, di, ai in zip(w, d, a)]
                    inside = _dot((1.0, 1.0, 1.0), [x * x for x in rel]) <= self.radius**2
                ok = (t > t_min) & inside & np.isfinite(t) & (t < best)
                best = np.where(ok, t, best)
                if with_normals:
                    cap = np.asarray(a).reshape(3, *([1] * best.ndim)) * outward
                    normal = np.where(ok, cap, normal)
        if not with_normals:
            return best.astype(out_dtype)
        return best.astype(out_dtype), normal.astype(out_dtype)


def _yaw(angle_deg: float) -> np.ndarray:
    """``rotation_matrix((0, 1, 0), angle_deg)`` as float64 NumPy, without torch: bit for bit the same (every
    entry of ``K @ K`` is exact for this axis; checked over 20,000 angles)."""
    th = math.radians(angle_deg)
    K = np.array([[0.0, -0.0, 1.0], [0.0, 0.0, -0.0], [-1.0, 0.0, 0.0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)


@dataclass(frozen=True)
class Box:
    """An oriented box: ``size`` = full extents along its own axes, centred at ``center``, its axes the columns
    of ``rotation`` (``(3, 3)``; identity = aligned with the frame). ``yaw_deg`` is a shortcut for a rotation
    about the frame's ``y`` axis (the camera's vertical), as for a car on a level road."""

    center: Vec3
    size: Vec3
    yaw_deg: float = 0.0
    rotation: Matrix3 | None = None

    def rotation_rows(self) -> Matrix3:
        """The rotation as nested Python floats (row-major)."""
        if self.rotation is not None:
            R = np.asarray(self.rotation, dtype=np.float64)
            if R.shape != (3, 3):
                raise ValueError(f"Box.rotation must be 3x3, got shape {tuple(R.shape)}")
        else:
            R = _yaw(self.yaw_deg)
        return tuple(tuple(float(x) for x in row) for row in R)  # type: ignore[return-value]

    def _half(self) -> tuple[float, float, float]:
        half = np.asarray(_vec(self.size, "Box.size")) / 2
        if bool((half <= 0).any()):
            raise ValueError(f"Box.size must be positive, got {list(self.size)}")
        return float(half[0]), float(half[1]), float(half[2])

    def corners(self) -> np.ndarray:
        """``(8, 3)`` corners, x slowest then y then z (signs of the box's own axes)."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        R = np.array(self.rotation_rows())
        half = np.asarray(_vec(self.size, "Box.size")) / 2
        return (signs * half) @ R.T + np.asarray(_vec(self.center, "Box.center"))

    def intersect(self, origin, directions, t_min: float = 0.0, with_normals: bool = True):
        """Slab test in the box's frame; the normal is the entry face's (the slab entered last), facing the ray."""
        half = self._half()
        centre = _vec(self.center, "Box.center")
        R = self.rotation_rows()
        columns = tuple(zip(*R))
        # Into the box frame: R^T (o - c) and R^T d (Python floats keep float32 arrays float32).
        local_o = [_dot(col, [origin[i] - centre[i] for i in range(3)]) for col in columns]
        local_d = [_dot(col, directions) for col in columns]
        entries, t_far = [], None
        with np.errstate(all="ignore"):
            for oo, dd, h in zip(local_o, local_d, half):
                inv = 1.0 / np.where(dd == 0, 1e-12, dd) if np.ndim(dd) else 1.0 / (dd if dd != 0 else 1e-12)
                t1 = (-h - oo) * inv
                t2 = (h - oo) * inv
                entries.append(np.minimum(t1, t2))
                far = np.maximum(t1, t2)
                t_far = far if t_far is None else np.minimum(t_far, far)
        t_near = np.maximum(np.maximum(entries[0], entries[1]), entries[2])
        t = np.where((t_near <= t_far) & (t_near > t_min), t_near, np.inf)
        if not with_normals:
            return t
        # Local entry normal: -sign(local direction) on the entry axis (x before y before z on ties).
        on_x = entries[0] >= np.maximum(entries[1], entries[2])
        on_y = ~on_x & (entries[1] >= entries[2])
        on_z = ~(on_x | on_y)
        local_n = [np.where(on, -np.sign(dd), 0.0) for on, dd in zip((on_x, on_y, on_z), local_d)]
        return t, np.stack([_dot(row, local_n) for row in R]).astype(t.dtype, copy=False)


Primitive = Plane | Sphere | Cylinder | Box
