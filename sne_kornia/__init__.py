"""sne-kornia: surface-normal-aware freespace detection in PyTorch.

The heart is :func:`sne_kornia.estimate_normals` / :class:`sne_kornia.SNE`, a differentiable, batched,
device-agnostic surface normal estimator (SNE, Fan et al., ECCV 2020) in kornia's style, and
:func:`sne_kornia.with_sne`, which feeds SNE normals to any segmentation module.

Example:
    >>> import torch, sne_kornia
    >>> depth = torch.full((1, 1, 8, 8), 5.0)
    >>> K = torch.tensor([[100.0, 0.0, 4.0], [0.0, 100.0, 4.0], [0.0, 0.0, 1.0]])
    >>> sne_kornia.estimate_normals(depth, K).shape
    torch.Size([1, 3, 8, 8])

Everything is imported on first use, torch included (``import sne_kornia`` is instant, so the command line's
``--help`` is too): the three names above, and the subpackages ``normals``, ``io``, ``viz``, ``metrics``,
``depth``, ``kitti``, ``data``, ``synth``, ``engine``, ``cv``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sne_kornia._lazy import lazy_names

if TYPE_CHECKING:  # for type checkers and IDEs; at run time they load on first use (see __getattr__)
    from sne_kornia.normals.estimate import SNE, estimate_normals
    from sne_kornia.wrap import with_sne

__version__ = "0.1.0"

_LAZY = ("normals", "io", "viz", "metrics", "depth", "kitti", "data", "synth", "engine", "cv")
_NAMES = {
    "SNE": "sne_kornia.normals.estimate",
    "estimate_normals": "sne_kornia.normals.estimate",
    "with_sne": "sne_kornia.wrap",
}

__all__ = ["SNE", "estimate_normals", "with_sne", "__version__", *_LAZY]


# Lazy submodules keep `import sne_kornia` light (no OpenCV, matplotlib or data code until asked for).
__getattr__, __dir__ = lazy_names(__name__, _NAMES, globals())
