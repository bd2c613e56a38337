"""The names and defaults the parsers offer, written here so that building a parser imports no torch, OpenCV or
numpy (``sne-kornia --help`` and every ``COMMAND --help`` stay fast).

Each value mirrors a library constant; ``tests/test_cli_startup.py`` checks that they are equal, so a new method
or kernel in the library fails a test until it is listed here too.
"""

from __future__ import annotations

# sne_kornia.normals.estimate: METHODS, DEFAULT_METHOD, DEFAULT_KERNEL, DEFAULT_KERNEL_SIZE, ORIENTATIONS
NORMAL_METHODS = ("sne", "3f2n-mean", "3f2n-median", "tangent")
DEFAULT_NORMAL_METHOD = "tangent"
DEFAULT_NORMAL_KERNEL = "edge_aware"
DEFAULT_NORMAL_KERNEL_SIZE = 3
ORIENTATIONS = ("camera", "away", "ny_nonpositive")
# sorted(sne_kornia.normals.kernels.KERNELS)
NORMAL_KERNELS = ("edge_aware", "fd", "prewitt", "scharr", "sobel")
# sne_kornia.viz.NORMAL_MAPPINGS
NORMAL_MAPPINGS = ("paper", "opengl", "abs")
# sne_kornia.synth.lighting.CONDITIONS, sne_kornia.synth.sensor.DENSIFY_MODES
CONDITIONS = ("day", "sunset", "night", "fog", "rain")
SYNTH_DENSIFY_MODES = ("none", "nearest", "box", "inpaint")
# sne_kornia.depth.densify: METHODS, DEFAULT_MAX_EDGE; sne_kornia.io.DEPTH_U16_MAX_M
DEPTH_METHODS = ("none", "nearest", "linear", "ipbasic")
DEFAULT_MAX_EDGE = 12.0
DEPTH_U16_MAX_M = 65.534
# sne_kornia.data.kitti.SATURATED_CHOICES
DEPTH_SATURATED = ("invalid", "max")
