"""The label convention shared by files, data sets and metrics, without torch (the generator's worker processes
encode labels and never import torch): ``1`` freespace (road), ``0`` everything else, :data:`IGNORE_INDEX` not
scored."""

from __future__ import annotations

__all__ = ["IGNORE_INDEX"]

IGNORE_INDEX = 255
