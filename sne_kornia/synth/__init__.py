"""Procedural road scenes with exact geometry: the embedded default data set of sne-kornia.

Frames are ray cast analytically (curved, sloped, cambered roads; curbs 10-20 cm high next to sidewalks
often of the road's colour and texture; vehicles, poles, trees, walls, buildings; sky), shaded under day /
sunset / night / fog / rain with hard shadows (of what stands beside the road and of foliage out of view),
wet and dark asphalt, repairs, glare and worn lane markings, and measured by a stereo- or LiDAR-like depth
sensor. Everything is a pure function of the seed; ``docs/synthetic.md`` documents the distribution.

Example:
    >>> from sne_kornia.synth import generate_frame
    >>> frame = generate_frame(seed=0, size=(48, 160))
    >>> frame["rgb"].shape, frame["depth"].shape, frame["label"].dtype
    ((48, 160, 3), (48, 160), dtype('uint8'))
"""

from __future__ import annotations

from sne_kornia.synth.camera import Camera, kitti_intrinsics
from sne_kornia.synth.frame import generate_frame
from sne_kornia.synth.scene import CONDITIONS, Scene, SemanticClass, sample_scene
from sne_kornia.synth.sensor import DENSIFY_MODES, densify, simulate_depth
from sne_kornia.synth.writer import SYNTH_VERSION, generate_dataset

__all__ = [
    "CONDITIONS",
    "DENSIFY_MODES",
    "SYNTH_VERSION",
    "Camera",
    "Scene",
    "SemanticClass",
    "densify",
    "generate_dataset",
    "generate_frame",
    "kitti_intrinsics",
    "sample_scene",
    "simulate_depth",
]
