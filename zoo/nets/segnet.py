"""SegNet: a VGG16-BN encoder and a decoder that upsamples by max-unpooling with the encoder's indices.

V. Badrinarayanan, A. Kendall, R. Cipolla, "SegNet: A Deep Convolutional Encoder-Decoder Architecture for Image
Segmentation", IEEE TPAMI 39(12), 2017.
"""

from __future__ import annotations

import os

from torch import Tensor, nn

from zoo.architectures import register_model
from zoo.nets._checks import check_backbone, check_channels, check_divisible, check_inputs, check_num_classes
from zoo.nets._unpooling import SegNetDecoder
from zoo.nets.encoders.vgg import VGG16BNEncoder

__all__ = ["SegNet"]

SEGNET_PAPER = (
    "Badrinarayanan, Kendall, Cipolla. SegNet: A Deep Convolutional Encoder-Decoder Architecture "
    "for Image Segmentation. IEEE TPAMI 2017"
)


@register_model("segnet", streams=1, backbones=("vgg16_bn",), default_backbone="vgg16_bn", paper=SEGNET_PAPER)
class SegNet(nn.Module):
    """SegNet (Badrinarayanan et al., TPAMI 2017) with a VGG16-BN encoder.

    Encoder: the 13 conv-BN-ReLU layers of VGG16 in five blocks, each ending with a 2x2 max-pooling whose
    argmax indices are kept. Decoder: the mirror image, upsampling by max-unpooling with those indices (no
    learned upsampling, no skip of features), conv-BN-ReLU, and a final 3x3 convolution to ``num_classes``.
    A single-stream network: RGB-D or RGB+normals go in as one stacked tensor (``in_channels`` 4 or 6).

    Args:
        num_classes: output channels (1 for binary freespace logits, 2+ for softmax classes).
        in_channels: channels of ``x`` (1, 3, 4, 6, ...).
        aux_channels: must be 0 (SegNet has no second stream).
        backbone: ``"vgg16_bn"`` or None.
        backbone_weights: a local torchvision/timm ``vgg16_bn`` ImageNet state_dict file for the encoder
            (needs ``width=1``); the first conv is adapted to ``in_channels``.
        width: channel multiplier of encoder and decoder (1.0 = the paper's).
        classifier_std: initial weights of the classifier ~ N(0, std) (see
            :class:`~zoo.nets._unpooling.SegNetDecoder`); None: He-normal like the other layers.

    Shape:
        - Input: :math:`(B, C_{in}, H, W)`, H and W multiples of :attr:`size_divisor` (32).
        - Output: :math:`(B, num\\_classes, H, W)` logits.

    Example:
        >>> import torch
        >>> net = SegNet(num_classes=2, in_channels=4, width=0.125)
        >>> net(torch.rand(1, 4, 64, 96)).shape
        torch.Size([1, 2, 64, 96])
    """

    size_divisor: int = 32

    def __init__(
        self,
        num_classes: int,
        in_channels: int = 3,
        aux_channels: int = 0,
        backbone: str | None = None,
        backbone_weights: str | os.PathLike | None = None,
        width: float = 1.0,
        classifier_std: float | None = None,
    ) -> None:
        super().__init__()
        self.num_classes = check_num_classes("SegNet", num_classes)
        self.in_channels, _ = check_channels("SegNet", in_channels, aux_channels, streams=1)
        check_backbone("SegNet", backbone, ("vgg16_bn",))
        self.encoder = VGG16BNEncoder(in_channels, width)
        self.decoder = SegNetDecoder(
            self.encoder.channels, self.encoder.depths, num_classes, classifier_std=classifier_std
        )
        if backbone_weights is not None:
            self.encoder.load_imagenet(backbone_weights)

    def forward(self, x: Tensor, aux: Tensor | None = None) -> Tensor:
        check_inputs("SegNet", x, self.in_channels, aux)
        check_divisible("SegNet", x, self.size_divisor)
        return self.decoder(*self.encoder(x))
