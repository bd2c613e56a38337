"""Surface materials of a frame: albedos, texture, lane markings and their wear, repair patches.

Several choices make RGB alone ambiguous on purpose, as on real roads: sidewalks and verges of the road's
colour and texture (only the curb's geometry tells them apart), very dark fresh asphalt, worn and partly
missing lane markings, and road repairs of another shade than the road around them. The distribution is
documented parameter by parameter in ``docs/synthetic.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TERRAIN_KINDS = ("grass", "dirt", "gravel")


@dataclass(frozen=True)
class Materials:
    """Albedos (linear RGB in ``[0, 1]``) and texture settings of one frame."""

    road: np.ndarray
    sidewalk: np.ndarray
    curb: np.ndarray
    terrain: np.ndarray
    marking: np.ndarray
    texture: float  # relative albedo noise amplitude, shared by every surface
    centre_line: bool
    edge_lines: bool
    sidewalk_like_road: bool
    dark_asphalt: bool = False  # fresh asphalt, albedo 0.04-0.1
    sidewalk_joints: bool = True  # paving-slab joints on sidewalks (a texture cue; absent on asphalt sidewalks)
    terrain_kind: str = "grass"
    marking_wear: float = 0.0  # 0 crisp .. 1 gone; worn paint fades in blotches
    dash_missing: float = 0.0  # share of centre-line dashes missing altogether
    patches: float = 0.0  # share of the road covered by repair patches (0: none)
    patch_gain: float = 1.0  # albedo factor of the patches (darker or lighter asphalt)


def _grey(rng: np.random.Generator, level: float, spread: float) -> np.ndarray:
    return np.clip(level * (1.0 + rng.normal(0.0, spread, 3)), 0.02, 1.0)


def sample_materials(rng: np.random.Generator) -> Materials:
    """Draw the materials of one frame (the probabilities and ranges are those of ``docs/synthetic.md``)."""
    dark = bool(rng.random() < 0.3)
    grey = rng.uniform(0.04, 0.1) if dark else rng.uniform(0.12, 0.35)
    road = _grey(rng, grey, 0.06)
    like_road = bool(rng.random() < 0.7)
    if like_road:
        # The paper's failure case: pavement the colour of asphalt; only the curb's geometry tells them apart.
        sidewalk = np.clip(road * (1.0 + rng.normal(0.0, 0.04, 3)) * rng.uniform(0.92, 1.12), 0.02, 1.0)
        joints = bool(rng.random() < 0.4)  # mostly asphalt sidewalks: the same texture as the road too
    else:
        sidewalk = _grey(rng, rng.uniform(0.25, 0.55), 0.08)
        joints = bool(rng.random() < 0.8)
    curb = np.clip(sidewalk * rng.uniform(0.9, 1.3), 0.02, 1.0)
    kind = str(rng.choice(TERRAIN_KINDS, p=[0.45, 0.2, 0.35]))
    if kind == "grass":
        terrain = np.array([0.12, 0.25, 0.06]) * rng.uniform(0.7, 1.3, 3)
    elif kind == "dirt":
        terrain = np.array([0.3, 0.22, 0.14]) * rng.uniform(0.8, 1.2, 3)
    else:  # gravel / an asphalt verge: the road's colour at the road's height, no curb
        terrain = np.clip(road * rng.uniform(0.85, 1.25), 0.02, 1.0)
    worn = rng.random() < 0.6
    patched = rng.random() < 0.4
    return Materials(
        road=road,
        sidewalk=sidewalk,
        curb=curb,
        terrain=terrain,
        marking=np.array([0.75, 0.75, 0.72]) * rng.uniform(0.6, 1.0),
        texture=float(rng.uniform(0.1, 0.35)),
        centre_line=bool(rng.random() < 0.6),
        edge_lines=bool(rng.random() < 0.4),
        sidewalk_like_road=like_road,
        dark_asphalt=dark,
        sidewalk_joints=joints,
        terrain_kind=kind,
        marking_wear=float(rng.uniform(0.2, 0.9)) if worn else 0.0,
        dash_missing=float(rng.uniform(0.0, 0.5)) if worn else 0.0,
        patches=float(rng.uniform(0.05, 0.3)) if patched else 0.0,
        patch_gain=float(rng.choice([0.6, 1.35]) * rng.uniform(0.9, 1.1)) if patched else 1.0,
    )
