"""Vectorised ray casting with exact, analytic intersections; the nearest hit wins.

Primitive types and their intersection:

* ground pieces (the two cambered halves of the road; the raised sidewalk or terrain on either side): the
  surfaces ``Y = slope Z + vcurve Z^2 + level + g s`` with ``s = X - centre(Z)`` the lateral offset and ``g`` the
  piece's cross slope, each a quadratic in the ray parameter, masked by its lateral region;
* curb faces: the vertical parabolic cylinders ``X = centre(Z) +- width / 2`` (quadratic), kept between the
  road edge and the sidewalk top;
* boxes (vehicles, buildings, walls), vertical cylinders (poles, tree trunks) and balls (tree crowns): their
  :attr:`~sne_kornia.synth.scene.Box.shape`, a primitive of :mod:`sne_kornia.normals.primitives` (the ray
  caster the analytic scenes use too).

Objects are only tested on the pixels inside their projected screen rectangle, which keeps the cost of a
frame close to that of the ground alone. Rays are scaled so the ray parameter ``t`` is the camera depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sne_kornia.normals.primitives import Box, Cylinder, quadratic_roots
from sne_kornia.synth._ground_hits import ground_hits, surface_geometry
from sne_kornia.synth._hits import ball_hits, box_hits, cylinder_hits
from sne_kornia.synth._shadow_hits import shadow_hits
from sne_kornia.synth.camera import Camera
from sne_kornia.synth.scene import Ball, Road, Scene, SemanticClass

T_MAX = 300.0  # metres of camera depth; rays that hit nothing nearer see the sky
T_MIN = 1e-4  # metres: a ray meets nothing nearer its origin (no self-hits of shadow rays)

# Fixed primitive ids; boxes follow, then cylinders (then canopies).
PRIM_SKY = -1
PRIM_ROAD_RIGHT = 0  # the right half of the road, or all of it when both halves share one cross slope
PRIM_LEFT_SIDE = 1
PRIM_RIGHT_SIDE = 2
PRIM_LEFT_CURB = 3
PRIM_RIGHT_CURB = 4
PRIM_ROAD_LEFT = 5
PRIM_FIRST_OBJECT = 6
ROAD_PRIMS = (PRIM_ROAD_RIGHT, PRIM_ROAD_LEFT)

# The compiled pass (synth._hits) that casts each object shape's primary rays; its shadow rays are cast by
# synth._shadow_hits.
_COMPILED_HITS = {Box: box_hits, Cylinder: cylinder_hits, Ball: ball_hits}


def _hits_of(shape: object):
    """The compiled primary-ray pass of an object's shape; a shape of another type is refused, naming it."""
    compiled = _COMPILED_HITS.get(type(shape))
    if compiled is None:
        names = ", ".join(t.__name__ for t in _COMPILED_HITS)
        raise TypeError(f"scene objects must have a shape of type {names}; got {type(shape).__name__}")
    return compiled


@dataclass
class Hits:
    """The result of :func:`raycast` for an ``(H, W)`` image.

    Attributes:
        depth: ``(H, W)`` camera depth of the nearest hit, ``0`` where the ray sees the sky.
        prim: ``(H, W)`` int16 primitive id (``-1`` sky, ground/curb ids, then ``5 + object index``).
        semantic: ``(H, W)`` uint8 :class:`SemanticClass`.
        points: ``(3, H, W)`` world hit points (undefined on sky).
        normals: ``(3, H, W)`` unit world normals facing the camera (``0`` on sky).
        lateral: ``(H, W)`` signed offset from the road centre line, ``X - centre(Z)``.
    """

    depth: np.ndarray
    prim: np.ndarray
    semantic: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    lateral: np.ndarray


def ground_pieces(road: Road) -> list[tuple[int, float, float, str]]:
    """The ground pieces ``(id, level, cross slope, region)`` in the order they are cast: the road (one piece
    when both halves share a cross slope, else its left and right halves), then the left and right sides."""
    g_left, g_right = road.camber
    pieces: list[tuple[int, float, float, str]] = []
    if g_left == g_right:
        pieces.append((PRIM_ROAD_RIGHT, 0.0, g_right, "road"))
    else:
        pieces += [(PRIM_ROAD_LEFT, 0.0, g_left, "road_left"), (PRIM_ROAD_RIGHT, 0.0, g_right, "road_right")]
    pieces.append((PRIM_LEFT_SIDE, road.side_level(-1.0), 0.0, "left"))
    pieces.append((PRIM_RIGHT_SIDE, road.side_level(1.0), 0.0, "right"))
    return pieces


def curb_t(road: Road, height: float, edge: float, lo_level: float, hi_level: float, d: np.ndarray) -> np.ndarray:
    """First hit of the vertical face ``X = centre(Z) + edge`` between ``lo_level`` and ``hi_level``."""
    dx, dy, dz = d
    a = -0.5 * road.curvature * dz * dz
    lo, hi = quadratic_roots(a, dx, -(road.x0 + edge))
    best = np.full(lo.shape, np.inf, dtype=d.dtype)
    for t in (hi, lo):  # lo last so it wins where both are valid
        with np.errstate(invalid="ignore"):
            z = t * dz
            y = height + t * dy - road.ground(z)
            ok = (t > T_MIN) & (t < T_MAX) & (y >= lo_level) & (y <= hi_level)
        best = np.where(ok, t, best)
    return best


def screen_rect(camera: Camera, corners: np.ndarray, margin: int = 2) -> tuple[int, int, int, int] | None:
    """Pixel rectangle ``(r0, r1, c0, c1)`` covering the projection of ``corners`` (None when not visible)."""
    h, w = camera.size
    uv, z = camera.project(corners)
    if np.all(z <= 0.0):
        return None
    if np.any(z <= 0.05):
        return 0, h, 0, w  # straddles the camera plane: no finite projection, test everything
    c0, r0 = np.floor(uv.min(axis=0)).astype(int) - margin
    c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + margin + 1
    r0, r1, c0, c1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
    if r0 >= r1 or c0 >= c1:
        return None
    return int(r0), int(r1), int(c0), int(c1)


def _gather(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``a[:, mask]`` for ``a`` ``(3, h, w)`` and ``mask`` ``(h, w)``: ``(3, n)`` in row-major order, as
    ``np.nonzero`` lists the pixels. Plane by plane with ``np.compress``, about 4x cheaper than the 2-D boolean
    index (or an index pair) into the 3-D array."""
    keep = mask.ravel()
    return np.stack([np.compress(keep, a[i]) for i in range(a.shape[0])])


def raycast(scene: Scene, rays: np.ndarray | None = None, dtype: type = np.float32) -> Hits:
    """Cast one ray per pixel through ``scene`` and return the nearest hits.

    Args:
        scene: the scene.
        rays: optional precomputed ``scene.camera.rays(dtype)`` ``(3, H, W)``.
        dtype: ``np.float32`` (fast) or ``np.float64``.

    Returns:
        :class:`Hits`.
    """
    cam, road = scene.camera, scene.road
    d = cam.rays(dtype) if rays is None else rays
    h = cam.height
    t_best = np.full(d.shape[1:], np.float32(T_MAX) if dtype == np.float32 else T_MAX, dtype=d.dtype)
    prim = np.full(d.shape[1:], PRIM_SKY, dtype=np.int16)
    half = 0.5 * road.width
    o = cam.origin.astype(d.dtype)

    g_left, g_right = road.camber
    pieces = ground_pieces(road)
    b0 = d[1] - road.slope * d[2]  # the ray's climb relative to ground(Z), per unit of t
    band = slice(0, d.shape[1])
    if all(0.5 * g * road.curvature - road.vcurve >= 0 for _, _, g, _ in pieces):
        # Without a sag, only rays descending relative to a piece reach it: skip the rows above the horizon.
        g_max = max(abs(g_left), abs(g_right))
        down = np.flatnonzero((b0 - g_max * np.abs(d[0]) < 0).any(axis=1))
        band = slice(int(down[0]), int(down[-1]) + 1) if down.size else slice(0, 0)
    ground_hits(road, h, pieces, d, b0, band, t_best, prim, T_MIN)
    if road.left.sidewalk or road.right.sidewalk:
        # A ray that meets a curb face passes under the sidewalk top and above the road edge, so no ground
        # piece has caught it yet: only those pixels are tested. Without a sag (vcurve <= 0) the ray must also
        # descend relative to ground(Z) (b0 < 0), else its height above the curb's foot only grows.
        todo = prim == PRIM_SKY
        if road.vcurve <= 0:
            todo &= b0 < 0
        rows, cols = np.nonzero(todo)
        dd = _gather(d, todo)
        for pid, side, sign in ((PRIM_LEFT_CURB, road.left, -1.0), (PRIM_RIGHT_CURB, road.right, 1.0)):
            if not side.sidewalk:
                continue
            t = curb_t(road, h, sign * half, road.edge_height(sign), road.side_level(sign), dd)
            closer = t < t_best[rows, cols]
            t_best[rows[closer], cols[closer]] = t[closer]
            prim[rows[closer], cols[closer]] = pid

    objects = scene.objects
    normals = np.zeros(d.shape, dtype=d.dtype)  # objects write theirs here; ground and curbs follow below
    corners = [obj.corners() for obj in objects]
    rects = [screen_rect(cam, c) for c in corners]
    nearest = [float(cam.project(c)[1].min()) for c in corners]
    compiled = [_hits_of(obj.shape) for obj in objects]
    # Nearest objects first, and in each rectangle only the pixels that are not already nearer than the
    # object's nearest corner: a row of buildings then costs little more than its front one.
    for k in sorted(range(len(objects)), key=lambda i: nearest[i]):
        if rects[k] is None:
            continue
        r0, r1, c0, c1 = rects[k]
        shape = objects[k].shape
        farther = None
        if nearest[k] > 0:
            need = t_best[r0:r1, c0:c1] > nearest[k]
            count = int(np.count_nonzero(need))
            if count == 0:
                continue
            # Few such pixels: only they are cast (the same pixels and numbers as casting them all).
            farther = nearest[k] if count < need.size // 2 else None
        compiled[k](shape, o, d, rects[k], t_best, prim, normals, PRIM_FIRST_OBJECT + k, T_MIN, farther)

    depth, points, lateral = surface_geometry(road, d, t_best, prim, o, normals, band)
    semantic = _semantics(scene, objects, rects, prim, lateral)
    return Hits(depth=depth, prim=prim, semantic=semantic, points=points, normals=normals, lateral=lateral)


def _semantics(scene: Scene, objects: list, rects: list, prim: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    road = scene.road
    half = 0.5 * road.width
    sem = np.zeros(prim.shape, dtype=np.uint8)
    sem[(prim == PRIM_ROAD_RIGHT) | (prim == PRIM_ROAD_LEFT)] = SemanticClass.ROAD
    for pid, side in ((PRIM_LEFT_SIDE, road.left), (PRIM_RIGHT_SIDE, road.right)):
        m = prim == pid
        if m.any():
            if side.sidewalk:
                walk = np.abs(lateral) - half <= side.sidewalk_width
                sem[m & walk] = SemanticClass.SIDEWALK
                sem[m & ~walk] = SemanticClass.TERRAIN
            else:
                sem[m] = SemanticClass.TERRAIN
    sem[(prim == PRIM_LEFT_CURB) | (prim == PRIM_RIGHT_CURB)] = SemanticClass.CURB
    for k, (obj, rect) in enumerate(zip(objects, rects)):
        if rect is not None:
            r0, r1, c0, c1 = rect
            sem[r0:r1, c0:c1][prim[r0:r1, c0:c1] == PRIM_FIRST_OBJECT + k] = obj.cls
    return sem


def _ground_min(road: Road, z0: float, z1: float) -> float:
    """Lowest road-surface height for ``Z`` in ``[z0, z1]`` (a quadratic: ends or vertex)."""
    zs = [z0, z1]
    if road.vcurve != 0.0:
        zv = -road.slope / (2.0 * road.vcurve)
        if z0 < zv < z1:
            zs.append(zv)
    return float(min(road.ground(z) for z in zs))


def shadowed(scene: Scene, hits: Hits, light_dir: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Hard shadows: ``(H, W)`` bool, True where a ray from the hit point towards ``light_dir`` is blocked.

    Boxes, poles, trunks and crowns cast shadows (curbs' own shadows are a few centimetres; boxes with ``casts_shadow``
    False are skipped). Every test is an exact ray-primitive intersection; two conservative filters only
    choose which pixels are tested against an occluder: the screen rectangle of its shadow volume (the
    occluder swept along ``-light_dir`` down to the lowest ground it can reach), and, in light space (the
    plane perpendicular to the light), the bounding rectangle of its silhouette, behind its sunward extent.

    Args:
        scene: the scene.
        hits: the primary hits.
        light_dir: ``(3,)`` unit vector towards the light.
        candidates: ``(H, W)`` bool, the pixels to test (lit, non-sky).
    """
    cam = scene.camera
    out = np.zeros(candidates.shape, dtype=bool)
    if light_dir[1] <= 0.01 or not candidates.any():
        return out
    dt = hits.points.dtype
    light = np.asarray(light_dir, dtype=float)
    L = light.astype(dt)
    origins = hits.points + np.asarray(0.02, dt) * hits.normals  # leave the surface: no self-shadowing
    # Light-space basis: e1, e2 span the plane perpendicular to the light; c runs towards the light.
    e1 = np.cross(light, [0.0, 0.0, 1.0] if abs(light[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(light, e1)
    basis = np.stack([e1, e2, light])
    ls = np.einsum("ij,jhw->ihw", basis.astype(dt), origins)
    objects = scene.objects
    for obj in objects:
        if not getattr(obj, "casts_shadow", True):
            continue
        _hits_of(obj.shape)  # a shape whose shadow rays synth._shadow_hits casts
        corners = obj.corners()
        # Sweep the corners along -L down to the lowest ground the shadow can reach: the shadow volume's
        # bounding points (two rounds, since that ground depends on where the sweep lands).
        floor = min(corners[:, 1].min(), float(scene.road.ground(corners[:, 2].mean()))) - 0.5
        for _ in range(2):
            swept = corners - ((corners[:, 1] - floor) / light[1])[:, None] * light[None, :]
            zs = np.concatenate([corners[:, 2], swept[:, 2]])
            floor = min(floor, _ground_min(scene.road, zs.min(), zs.max()) - 0.5)
        swept = corners - ((corners[:, 1] - floor) / light[1])[:, None] * light[None, :]
        rect = screen_rect(cam, np.concatenate([corners, swept]))
        if rect is None:
            continue
        r0, r1, c0, c1 = rect
        lc = corners @ basis.T  # (8, 3) light-space corners
        # Python floats: NumPy float64 scalars would make each comparison convert the float32 arrays first.
        lo, hi = (lc.min(axis=0) - 1e-3).tolist(), (lc.max(axis=0) + 1e-3).tolist()
        shadow_hits(obj.shape, ls, origins, candidates, out, rect, lo, hi, L, T_MIN)
    return out
