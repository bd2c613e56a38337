"""Random road scenes: a parametric road with curbs and sidewalks, boxes, poles, lighting and materials.

:func:`sample_scene` draws everything a frame needs from one :class:`numpy.random.Generator`, so a frame is
a pure function of its seed. All lengths are metres, angles radians, colours linear RGB in ``[0, 1]``.
The world frame is the one of :mod:`sne_kornia.synth.camera` (X right, Y up, Z forward, road under the
camera at the origin).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property

import numpy as np

from sne_kornia.normals import primitives
from sne_kornia.synth.camera import Camera, kitti_intrinsics
from sne_kornia.synth.lighting import (
    CONDITIONS,
    Conditions,
    Lighting,
    condition_weights,
    draw_condition,
    sample_lighting,
)
from sne_kornia.synth.materials import Materials, sample_materials

# Lighting and CONDITIONS live in synth.lighting; they are re-exported here, where scenes are put together.
__all__ = [
    "CONDITIONS",
    "Ball",
    "Box",
    "Canopy",
    "Cylinder",
    "Lighting",
    "Materials",
    "Road",
    "Scene",
    "SemanticClass",
    "Side",
    "sample_scene",
]


class SemanticClass(IntEnum):
    """Per-pixel scene classes; only :attr:`ROAD` is freespace (label 1)."""

    SKY = 0
    ROAD = 1
    SIDEWALK = 2
    CURB = 3
    TERRAIN = 4
    VEHICLE = 5
    POLE = 6
    BUILDING = 7
    WALL = 8
    VEGETATION = 9


@dataclass(frozen=True)
class Side:
    """One side of the road: a raised sidewalk behind a curb, or (``sidewalk=False``) terrain at road level."""

    sidewalk: bool
    curb_height: float = 0.0
    sidewalk_width: float = 0.0

    @property
    def level(self) -> float:
        """Height of everything beyond the road edge on this side, above the road's edge (the gutter)."""
        return self.curb_height if self.sidewalk else 0.0


@dataclass(frozen=True)
class Road:
    """A road whose centre line curves in the ground plane, whose surface slopes gently and is cambered.

    Centre line ``X = x0 + curvature / 2 * Z**2``; the lateral offset ``s = X - centre(Z)`` decides the region:
    ``|s| <= width / 2`` is road; beyond the edges each :class:`Side` starts. Along the road the reference
    height is ``ground(Z) = slope * Z + vcurve * Z**2`` (the camera's ground point is the origin); across it,
    each half falls or rises linearly: the road surface is ``ground(Z) + camber[0] * s`` left of the centre line
    (``s < 0``) and ``ground(Z) + camber[1] * s`` right of it; a crown has ``camber = (k, -k)``, a one-sided
    (superelevated) road ``(k, k)``. Every side sits at the height of its road edge plus its :attr:`Side.level`.
    """

    width: float
    x0: float
    curvature: float
    slope: float
    vcurve: float
    left: Side
    right: Side
    camber: tuple[float, float] = (0.0, 0.0)

    def centre(self, z: np.ndarray | float) -> np.ndarray | float:
        return self.x0 + 0.5 * self.curvature * z * z

    def ground(self, z: np.ndarray | float) -> np.ndarray | float:
        return self.slope * z + self.vcurve * z * z

    def surface(self, s: np.ndarray | float, z: np.ndarray | float) -> np.ndarray | float:
        """Height of the road surface (its halves' planes extended) at lateral offset ``s`` and ``Z``."""
        return self.ground(z) + np.where(np.asarray(s) < 0, self.camber[0], self.camber[1]) * s

    def side_level(self, sign: float) -> float:
        """Height above ``ground(Z)`` of the left (``sign < 0``) or right side's top: road edge + side level."""
        half = 0.5 * self.width
        if sign < 0:
            return -self.camber[0] * half + self.left.level
        return self.camber[1] * half + self.right.level

    def edge_height(self, sign: float) -> float:
        """Height above ``ground(Z)`` of the left (``sign < 0``) or right road edge (the foot of its curb)."""
        return (-self.camber[0] if sign < 0 else self.camber[1]) * 0.5 * self.width

    def heading(self, z: float) -> float:
        """Yaw of the road direction at ``Z`` (positive turns right)."""
        return float(np.arctan(self.curvature * z))


@dataclass(frozen=True)
class Box:
    """An upright box turned by ``yaw`` about the vertical axis, its bottom face at height ``base``: a scene
    object (placement, class, colour) whose geometry is :attr:`shape`."""

    x: float
    z: float
    base: float
    width: float  # along local x (across the road for yaw = heading)
    height: float
    length: float  # along local z
    yaw: float
    cls: SemanticClass
    color: tuple[float, float, float]
    casts_shadow: bool = True

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.x, self.base + 0.5 * self.height, self.z])

    @property
    def half(self) -> np.ndarray:
        return 0.5 * np.array([self.width, self.height, self.length])

    @cached_property
    def shape(self) -> primitives.Box:
        """The world-frame box rays are cast against; yaw about ``Y``: ``R = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``."""
        c, s = float(np.cos(self.yaw)), float(np.sin(self.yaw))
        rotation = ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))
        return primitives.Box(tuple(self.centre.tolist()), (self.width, self.height, self.length), rotation=rotation)

    def corners(self) -> np.ndarray:
        """``(8, 3)`` world corners."""
        return self.shape.corners()


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder (a pole) from height ``y0`` to ``y1``; its geometry is :attr:`shape`."""

    x: float
    z: float
    radius: float
    y0: float
    y1: float
    cls: SemanticClass
    color: tuple[float, float, float]

    @cached_property
    def shape(self) -> primitives.Cylinder:
        """The world-frame cylinder; open (no caps): its bottom is buried and its top above every camera."""
        return primitives.Cylinder(
            (self.x, self.y0, self.z), (0.0, 1.0, 0.0), self.radius, self.y1 - self.y0, capped=False
        )

    def corners(self) -> np.ndarray:
        """``(8, 3)`` world corners of its bounding box."""
        return self.shape.corners()


@dataclass(frozen=True)
class Ball:
    """A sphere with the ray-casting interface of the other shapes (``corners``; ``intersect`` with normals
    or, for shadow rays, without)."""

    center: tuple[float, float, float]
    radius: float

    def corners(self) -> np.ndarray:
        """``(8, 3)`` world corners of its bounding box."""
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
        return np.asarray(self.center)[None] + self.radius * signs

    def intersect(self, origin, directions, t_min: float = 0.0, with_normals: bool = True):
        """Entry point along rays ``origin + t * directions`` (either may be ``(3,)`` or ``(3, ...)``): ``t``
        (``inf`` for a miss), and with ``with_normals`` the ``(3, ...)`` outward unit normals."""
        rel = [origin[i] - self.center[i] for i in range(3)]
        a = directions[0] * directions[0] + directions[1] * directions[1] + directions[2] * directions[2]
        half_b = directions[0] * rel[0] + directions[1] * rel[1] + directions[2] * rel[2]
        c = rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2] - self.radius**2
        with np.errstate(invalid="ignore"):
            disc = half_b * half_b - a * c
            t = (-half_b - np.sqrt(disc)) / a
        t = np.where((disc >= 0) & (t > t_min), t, np.inf)
        if not with_normals:
            return t
        tt = np.where(np.isfinite(t), t, 0.0)
        normal = np.stack([r + tt * d for r, d in zip(rel, directions)])
        # Renormalised rather than divided by the radius: in float32, rel + t d loses digits far away.
        return t, normal / np.maximum(np.sqrt((normal * normal).sum(axis=0)), 1e-12)


@dataclass(frozen=True)
class Canopy:
    """A tree's crown: a ball of foliage (the trunk is a :class:`Cylinder`); its geometry is :attr:`shape`."""

    x: float
    y: float
    z: float
    radius: float
    cls: SemanticClass
    color: tuple[float, float, float]

    @cached_property
    def shape(self) -> Ball:
        return Ball((self.x, self.y, self.z), self.radius)

    def corners(self) -> np.ndarray:
        return self.shape.corners()


@dataclass(frozen=True)
class Scene:
    camera: Camera
    road: Road
    boxes: list[Box] = field(default_factory=list)
    cylinders: list[Cylinder] = field(default_factory=list)
    lighting: Lighting | None = None
    materials: Materials | None = None
    canopies: list[Canopy] = field(default_factory=list)

    @property
    def objects(self) -> list[Box | Cylinder | Canopy]:
        """Every object, in primitive-id order: boxes, cylinders, canopies."""
        return [*self.boxes, *self.cylinders, *self.canopies]


def _sample_side(rng: np.random.Generator, p_sidewalk: float) -> Side:
    if rng.random() < p_sidewalk:
        return Side(True, float(rng.uniform(0.10, 0.20)), float(rng.uniform(1.5, 4.0)))
    return Side(False)


def _sample_road(rng: np.random.Generator) -> Road:
    left, right = _sample_side(rng, 0.75), _sample_side(rng, 0.75)
    if not (left.sidewalk or right.sidewalk) and rng.random() < 0.6:
        right = _sample_side(rng, 1.0)  # most frames should show a curb
    curvature = float(rng.choice([0.0, 1.0], p=[0.3, 0.7]) * rng.uniform(-1.0, 1.0) / 120.0)
    width = float(rng.uniform(6.0, 10.0))
    # Cross slope: most roads are crowned (both halves fall 1-3 % towards their edges), the others tilt to one
    # side; the curbs stand on the edges, so the road's normals differ from the sidewalks' by 0.5-2 degrees.
    if rng.random() < 0.7:
        k = float(rng.uniform(0.01, 0.03))
        camber = (k, -k)
    else:
        k = float(rng.uniform(-0.03, 0.03))
        camber = (k, k)
    return Road(
        width=width,
        x0=float(rng.uniform(-0.3, 0.3) * width),
        curvature=curvature,
        slope=float(rng.uniform(-0.04, 0.04)),
        vcurve=float(rng.uniform(-1.0, 1.0) * 1e-4),
        left=left,
        right=right,
        camber=camber,
    )


def sample_scene(
    rng: np.random.Generator,
    size: tuple[int, int],
    condition: str | None = None,
    conditions: Conditions | None = None,
) -> Scene:
    """Draw a random scene (camera, road, objects, lighting, materials).

    Args:
        rng: the frame's random generator (the only source of randomness).
        size: image ``(H, W)``; intrinsics are KITTI's scaled to it.
        condition: force one of ``"day", "sunset", "night", "fog", "rain"``; ``None`` draws one from
            ``conditions``.
        conditions: the conditions to draw from (see :func:`~sne_kornia.synth.lighting.condition_weights`);
            ``None``: all, day most often. Not allowed together with ``condition``.

    Returns:
        The :class:`Scene`.
    """
    if condition is not None and conditions is not None:
        raise ValueError(f"give condition ({condition!r}) or conditions ({conditions!r}), not both")
    if condition is None:
        condition = draw_condition(rng, condition_weights(conditions))
    elif condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {', '.join(CONDITIONS)} or None, got {condition!r}")
    camera = Camera(
        K=kitti_intrinsics(size),
        size=(int(size[0]), int(size[1])),
        height=float(rng.uniform(1.55, 1.75)),
        pitch=float(np.radians(rng.normal(0.0, 0.8))),
        roll=float(np.radians(rng.normal(0.0, 0.6))),
    )
    from sne_kornia.synth.objects import sample_roadside, sample_trees, sample_vehicles  # they build this module's

    road = _sample_road(rng)
    vehicles = sample_vehicles(rng, road)
    roadside, poles = sample_roadside(rng, road)
    trunks, crowns = sample_trees(rng, road)
    return Scene(
        camera=camera,
        road=road,
        boxes=vehicles + roadside,
        cylinders=poles + trunks,
        lighting=sample_lighting(rng, condition),
        materials=sample_materials(rng),
        canopies=crowns,
    )
