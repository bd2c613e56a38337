"""Where depth becomes normals: depth (or disparity) + camera matrix -> unit surface normals.

The entry points are :func:`estimate_normals` and its module :class:`SNE` (:mod:`sne_kornia.normals.estimate`,
with the method, the formulas and every convention). Around them:

- :mod:`~sne_kornia.normals.checks`: the input checks;
- :mod:`~sne_kornia.normals.kernels`: the inverse-depth derivative kernels (``"edge_aware"``, ``"fd"``, ...);
- ``_tangent``, ``_tangent_fused``, ``_device``: the default method's CPU kernel (chunked), its hand-written
  backward (compiled by Numba) and its whole-image path for GPUs and ``torch.compile``;
- ``_pages``: large fresh CPU outputs on transparent huge pages;
- ``_flat``, ``_methods``, ``_sne_sums``, ``_sne_fused``: the kernels of the other methods (flat layout, the four
  methods, SNE's sums and their hand-written backward, the sums' fused CPU kernel);
- :mod:`~sne_kornia.normals.official`: the SNE-RoadSeg authors' implementation, quirks included;
- :mod:`~sne_kornia.normals.metrics`: angular errors and the 3F2N protocol;
- :mod:`~sne_kornia.normals.scenes` and :mod:`~sne_kornia.normals.primitives`: analytic scenes with exact normals;
- :mod:`~sne_kornia.normals.network_input`: where normals enter a network.

Example:
    >>> import torch
    >>> from sne_kornia.normals import estimate_normals
    >>> K = torch.tensor([[500.0, 0.0, 16.0], [0.0, 500.0, 12.0], [0.0, 0.0, 1.0]])
    >>> estimate_normals(torch.full((1, 1, 24, 32), 5.0), K)[0, :, 12, 16].tolist()
    [0.0, 0.0, -1.0]
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sne_kornia._lazy import lazy_names

if TYPE_CHECKING:  # for type checkers and IDEs; at run time they load on first use (see __getattr__)
    from sne_kornia.normals.estimate import (
        DEFAULT_KERNEL,
        DEFAULT_KERNEL_SIZE,
        DEFAULT_METHOD,
        INPUT_TYPES,
        METHODS,
        ORIENTATIONS,
        SNE,
        estimate_normals,
    )
    from sne_kornia.normals.kernels import KERNELS

# The names above load torch on first use, not on import: the NumPy-only submodules (``primitives``, which the
# road-scene generator's worker processes use) then import without it.
_NAMES = {
    **dict.fromkeys(
        (
            "DEFAULT_KERNEL",
            "DEFAULT_KERNEL_SIZE",
            "DEFAULT_METHOD",
            "INPUT_TYPES",
            "METHODS",
            "ORIENTATIONS",
            "SNE",
            "estimate_normals",
        ),
        "sne_kornia.normals.estimate",
    ),
    "KERNELS": "sne_kornia.normals.kernels",
}

__all__ = [
    "DEFAULT_KERNEL",
    "DEFAULT_KERNEL_SIZE",
    "DEFAULT_METHOD",
    "INPUT_TYPES",
    "KERNELS",
    "METHODS",
    "ORIENTATIONS",
    "SNE",
    "estimate_normals",
]


__getattr__, __dir__ = lazy_names(__name__, _NAMES, globals())
