"""The objects of a random scene: vehicles, roadside buildings and poles, trees (their trunks and crowns).

Drawn by :func:`sne_kornia.synth.scene.sample_scene` from the frame's generator, in this order (the order is part
of what makes a frame a pure function of its seed). Lengths in metres, colours linear RGB in ``[0, 1]``.
"""

from __future__ import annotations

import numpy as np

from sne_kornia.synth.scene import Box, Canopy, Cylinder, Road, SemanticClass

__all__ = ["sample_roadside", "sample_trees", "sample_vehicles"]


def _colour(rng: np.random.Generator, lo: float = 0.05, hi: float = 0.8) -> tuple[float, float, float]:
    return tuple(float(v) for v in rng.uniform(lo, hi, 3))


def sample_vehicles(rng: np.random.Generator, road: Road) -> list[Box]:
    boxes: list[Box] = []
    for _ in range(int(rng.integers(0, 7))):
        z = float(rng.uniform(6.0, 60.0))
        parked = rng.random() < 0.4
        half_w = 0.5 * road.width
        if parked:
            s = float(np.sign(rng.random() - 0.5)) * (half_w - rng.uniform(0.9, 1.2))
        else:
            s = float(rng.choice([-1.0, 1.0])) * 0.25 * road.width + rng.normal(0.0, 0.3)
        x = float(road.centre(z)) + s
        if abs(x) < 1.6 and z < 10.0:
            continue  # not right in front of the bumper
        yaw = road.heading(z) + float(rng.normal(0.0, 0.05))
        width, length = float(rng.uniform(1.6, 2.0)), float(rng.uniform(3.8, 5.0))
        body_h = float(rng.uniform(0.7, 1.0))
        # Sink a little: the (cambered, sloped) road under a 4 m box is not flat.
        base = float(road.surface(s, z)) - 0.05 - abs(road.camber[0 if s < 0 else 1])  # 1 m: half a car
        colour = _colour(rng, 0.03, 0.85)
        boxes.append(Box(x, z, base + 0.3, width, body_h, length, yaw, SemanticClass.VEHICLE, colour))
        # Wheels region: a darker, narrower box under the body so the car touches the road.
        boxes.append(Box(x, z, base, width * 0.9, 0.35, length * 0.85, yaw, SemanticClass.VEHICLE, (0.03,) * 3))
        cabin_len = length * float(rng.uniform(0.45, 0.6))
        dz = float(rng.uniform(-0.15, 0.1)) * length
        cx, cz = x + dz * np.sin(yaw), z + dz * np.cos(yaw)
        cab_colour = tuple(0.4 * c for c in colour)
        boxes.append(
            Box(
                float(cx),
                float(cz),
                base + 0.3 + body_h,
                width * 0.92,
                float(rng.uniform(0.45, 0.65)),
                cabin_len,
                yaw,
                SemanticClass.VEHICLE,
                cab_colour,
            )
        )
    return boxes


def sample_roadside(rng: np.random.Generator, road: Road) -> tuple[list[Box], list[Cylinder]]:
    boxes: list[Box] = []
    poles: list[Cylinder] = []
    for sign, side in ((-1.0, road.left), (1.0, road.right)):
        edge = 0.5 * road.width + (side.sidewalk_width if side.sidewalk else rng.uniform(1.0, 3.0))
        kind = rng.choice(["buildings", "wall", "open"], p=[0.55, 0.25, 0.2])
        if kind == "buildings":
            z = float(rng.uniform(-5.0, 10.0))
            while z < 140.0:
                length = float(rng.uniform(8.0, 25.0))
                depth = float(rng.uniform(8.0, 15.0))
                setback = float(rng.uniform(0.0, 4.0))
                zc = z + 0.5 * length
                yaw = road.heading(zc)
                x = float(road.centre(zc)) + sign * (edge + setback + 0.5 * depth)
                boxes.append(
                    Box(
                        x,
                        zc,
                        float(road.ground(zc)) + road.side_level(sign) - 0.5,
                        depth,
                        float(rng.uniform(4.0, 20.0)),
                        length,
                        yaw,
                        SemanticClass.BUILDING,
                        _colour(rng, 0.1, 0.7),
                    )
                )
                z += length + float(rng.uniform(0.0, 10.0))
        elif kind == "wall":
            z0 = float(rng.uniform(-2.0, 15.0))
            length = float(rng.uniform(20.0, 60.0))
            for k in range(int(np.ceil(length / 10.0))):
                zc = z0 + 10.0 * k + 5.0
                x = float(road.centre(zc)) + sign * (edge + 0.3)
                boxes.append(
                    Box(
                        x,
                        zc,
                        float(road.ground(zc)) + road.side_level(sign) - 0.3,
                        0.3,
                        float(rng.uniform(1.0, 3.0)),
                        10.05,
                        road.heading(zc),
                        SemanticClass.WALL,
                        _colour(rng, 0.2, 0.6),
                    )
                )
        for _ in range(int(rng.integers(0, 5))):
            z = float(rng.uniform(4.0, 70.0))
            x = float(road.centre(z)) + sign * (0.5 * road.width + rng.uniform(0.3, 1.0))
            base = float(road.ground(z)) + road.side_level(sign) - 0.2
            poles.append(
                Cylinder(
                    x,
                    z,
                    float(rng.uniform(0.06, 0.18)),
                    base,
                    base + float(rng.uniform(3.0, 8.0)),
                    SemanticClass.POLE,
                    _colour(rng, 0.2, 0.5),
                )
            )
    return boxes, poles


def sample_trees(rng: np.random.Generator, road: Road) -> tuple[list[Cylinder], list[Canopy]]:
    """Rows of trees beside the road (on the sidewalk or the verge): crowns that overhang it and shade it."""
    trunks: list[Cylinder] = []
    crowns: list[Canopy] = []
    for sign, side in ((-1.0, road.left), (1.0, road.right)):
        if rng.random() >= 0.35:
            continue
        reach = side.sidewalk_width if side.sidewalk else 4.0
        z = float(rng.uniform(-10.0, 5.0))
        spacing = float(rng.uniform(6.0, 15.0))
        while z < 80.0:
            x = float(road.centre(z)) + sign * (0.5 * road.width + rng.uniform(0.5, max(reach, 0.8)))
            base = float(road.ground(z)) + road.side_level(sign) - 0.2
            radius = float(rng.uniform(1.5, 3.5))
            top = base + 0.2 + radius + float(rng.uniform(1.5, 4.0))
            green = (rng.uniform(0.04, 0.14), rng.uniform(0.1, 0.28), rng.uniform(0.02, 0.08))
            bark = (rng.uniform(0.08, 0.18), rng.uniform(0.06, 0.12), rng.uniform(0.04, 0.08))
            trunk = Cylinder(x, z, float(rng.uniform(0.12, 0.3)), base, top, SemanticClass.VEGETATION, bark)
            trunks.append(trunk)
            crowns.append(Canopy(x, top, z, radius, SemanticClass.VEGETATION, tuple(float(c) for c in green)))
            z += spacing * float(rng.uniform(0.7, 1.3))
    return trunks, crowns
