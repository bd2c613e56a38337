"""Atrous spatial pyramid pooling pieces, and the DeepLabv3+ decoder's refining convolutions.

DeepLabv3 (Chen et al., arXiv:1706.05587) and DeepLabv3+ (Chen et al., ECCV 2018) define them; DeepLabv3+'s ASPP
(:class:`zoo.nets.deeplabv3plus.ASPP`) and GSCNN's ASPP with a boundary branch
(:class:`zoo.nets.gscnn.EdgeASPP`) are built from the same branches, and the decoders of DeepLabv3+, GSCNN and
DUpsampling end in the same two 3x3 convolutions. The functions return modules in the order the networks
register them, so that their state_dict keys (and their initialisation under one seed) are those the networks
had when each built its own.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch.nn.functional as F
from torch import Tensor, nn

from zoo.nets._layers import conv_bn_relu

__all__ = [
    "aspp_rates",
    "atrous_branches",
    "atrous_conv_bn_relu",
    "ImagePooling",
    "image_pooling",
    "refine_convs",
    "separable_conv_bn_relu",
]


def aspp_rates(output_stride: int) -> tuple[int, int, int]:
    """The atrous rates of the three 3x3 ASPP branches: (6, 12, 18) at output stride 16, doubled at 8.

    Example:
        >>> aspp_rates(16), aspp_rates(8)
        ((6, 12, 18), (12, 24, 36))
    """
    if output_stride not in (8, 16):
        raise ValueError(f"output_stride must be 8 or 16, got {output_stride!r}")
    return (6, 12, 18) if output_stride == 16 else (12, 24, 36)


def separable_conv_bn_relu(in_channels: int, out_channels: int, dilation: int = 1) -> nn.Sequential:
    """An atrous separable 3x3 convolution as DeepLabv3+ uses it: depthwise 3x3 (dilated), BN, ReLU, then
    pointwise 1x1, BN, ReLU; no biases (the BNs shift).

    Example:
        >>> [type(m).__name__ for m in separable_conv_bn_relu(8, 4, dilation=6)]
        ['Conv2d', 'BatchNorm2d', 'ReLU', 'Conv2d', 'BatchNorm2d', 'ReLU']
    """
    return nn.Sequential(
        nn.Conv2d(in_channels, in_channels, 3, padding=dilation, dilation=dilation, groups=in_channels, bias=False),
        nn.BatchNorm2d(in_channels),
        nn.ReLU(inplace=True),
        *conv_bn_relu(in_channels, out_channels, 1),
    )


def atrous_conv_bn_relu(in_channels: int, out_channels: int, dilation: int, separable: bool = False) -> nn.Sequential:
    """A 3x3 atrous convolution, BN, ReLU (size-preserving): plain, or atrous separable when ``separable``
    (:func:`separable_conv_bn_relu`)."""
    if separable:
        return separable_conv_bn_relu(in_channels, out_channels, dilation)
    return nn.Sequential(*conv_bn_relu(in_channels, out_channels, 3, dilation=dilation))


def atrous_branches(
    in_channels: int, out_channels: int, rates: Sequence[int], separable: bool = False
) -> list[nn.Sequential]:
    """The convolution branches of an ASPP: a 1x1 conv and one 3x3 atrous conv per rate, each with BN and ReLU.

    Args:
        in_channels: channels of the features the ASPP takes.
        out_channels: width of every branch.
        rates: the dilation rates of the 3x3 branches (see :func:`aspp_rates`).
        separable: atrous separable 3x3 branches (DeepLabv3+) instead of plain ones (DeepLabv3, GSCNN).

    Returns:
        ``[1x1 branch, 3x3 branch at rates[0], ...]``, each mapping :math:`(B, C_{in}, h, w)` to
        :math:`(B, C_{out}, h, w)`.
    """
    return [nn.Sequential(*conv_bn_relu(in_channels, out_channels, 1))] + [
        atrous_conv_bn_relu(in_channels, out_channels, r, separable) for r in rates
    ]


def image_pooling(x: Tensor, project: nn.Module, network: str) -> Tensor:
    """ASPP's image-level branch: global average pooling, ``project`` (1x1 conv, BN, ReLU), broadcast to (h, w).

    Its batch norm sees one value per channel and sample, so a training batch of one is refused (naming
    ``network``) rather than failing inside the batch norm.

    Args:
        x: :math:`(B, C_{in}, h, w)` features.
        project: the branch's projection, :math:`(B, C_{in}, 1, 1)` to :math:`(B, C_{out}, 1, 1)`.
        network: the network's name, for the error message.

    Returns:
        :math:`(B, C_{out}, h, w)`, constant over (h, w).

    Raises:
        ValueError: ``project`` is in training mode and the batch holds one sample.
    """
    if project.training and x.shape[0] == 1:
        raise ValueError(
            f"{network} training needs a batch of at least 2 samples: the batch norm of the ASPP image-pooling "
            "branch sees one value per channel and sample (eval() works with 1)"
        )
    # Bilinear interpolation of a 1x1 map is a constant: expand is the same, without the work.
    return project(F.adaptive_avg_pool2d(x, 1)).expand(-1, -1, x.shape[-2], x.shape[-1])


class ImagePooling(nn.Module):
    """ASPP's image-level branch as a module (:func:`image_pooling` with its 1x1 conv, BN, ReLU as ``proj``).

    Args:
        in_channels: channels of the features.
        out_channels: width of the branch.
        network: the network's name, for the error on a training batch of one.

    Shape:
        - Input: :math:`(B, C_{in}, h, w)`
        - Output: :math:`(B, C_{out}, h, w)`
    """

    def __init__(self, in_channels: int, out_channels: int, network: str) -> None:
        super().__init__()
        self.network = network
        self.proj = nn.Sequential(*conv_bn_relu(in_channels, out_channels, 1))

    def forward(self, x: Tensor) -> Tensor:
        return image_pooling(x, self.proj, self.network)


def refine_convs(in_channels: int, out_channels: int, separable: bool = False) -> list[nn.Sequential]:
    """The DeepLabv3+ decoder's two 3x3 convolutions (each with BN and ReLU) after the stride-4 skip is
    concatenated: ``in_channels`` to ``out_channels``, then ``out_channels`` to ``out_channels``; atrous
    separable ones (rate 1) when ``separable``.

    Returns:
        the two blocks, to wrap (``nn.Sequential(*refine_convs(...))``) or splice into a longer ``nn.Sequential``.
    """
    return [
        atrous_conv_bn_relu(in_channels, out_channels, 1, separable),
        atrous_conv_bn_relu(out_channels, out_channels, 1, separable),
    ]
