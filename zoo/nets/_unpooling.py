"""SegNet's decoder, shared by SegNet and FuseNet: max-unpooling with the encoder's indices, then convolutions."""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

from zoo.nets._checks import check_dropout
from zoo.nets._layers import conv_bn_relu, init_conv_bn

__all__ = ["MaxUnpool2x2", "SegNetDecoder"]


class MaxUnpool2x2(nn.Module):
    """Max-unpooling after a 2x2, stride-2 max-pooling: each value goes back to its argmax position, zeros
    elsewhere. Equal to ``nn.MaxUnpool2d(2, 2)``, written as a scatter because torch's ``max_unpool2d`` cannot
    be traced for ONNX export (its output-size check fails on traced shapes).

    Shape:
        - Input: ``x`` :math:`(B, C, H, W)` and ``indices`` :math:`(B, C, H, W)` from
          ``nn.MaxPool2d(2, 2, return_indices=True)`` on a :math:`(B, C, 2H, 2W)` map.
        - Output: :math:`(B, C, 2H, 2W)`.

    Example:
        >>> import torch
        >>> x = torch.rand(1, 2, 4, 4)
        >>> y, idx = nn.MaxPool2d(2, 2, return_indices=True)(x)
        >>> torch.equal(MaxUnpool2x2()(y, idx), nn.MaxUnpool2d(2, 2)(y, idx))
        True
    """

    def forward(self, x: Tensor, indices: Tensor) -> Tensor:
        if x.shape != indices.shape:
            raise ValueError(f"x and indices must have one shape, got {tuple(x.shape)} and {tuple(indices.shape)}")
        b, c, h, w = x.shape
        out = x.new_zeros(b, c, 4 * h * w)
        return out.scatter(2, indices.flatten(2), x.flatten(2)).view(b, c, 2 * h, 2 * w)


class SegNetDecoder(nn.Module):
    """SegNet's decoder: per encoder block (deepest first), max-unpooling with that block's indices followed by
    as many conv-BN-ReLU layers as the encoder block has convolutions; the last convolution of the shallowest
    block is the classifier (``num_classes`` outputs, no BN or ReLU).

    Args:
        channels: output channels of the encoder blocks, shallow to deep (VGG16: 64, 128, 256, 512, 512).
        depths: convolutions per encoder block, shallow to deep (VGG16: 2, 2, 3, 3, 3).
        num_classes: output channels of the classifier.
        dropout: probability of the dropout after each of the ``dropout_blocks`` deepest decoder blocks
            (0: none, SegNet; FuseNet implementations use 0.4 on three).
        dropout_blocks: how many of the deepest decoder blocks end with dropout.
        classifier_std: the classifier's initial weights ~ N(0, std) with zero bias, as torchvision initialises
            VGG's classifier (0.01); None: He-normal like the other convolutions, which with two outputs gives
            initial logits of std about 3 (an initial loss about twice ln 2).

    Shape:
        - Input: the deepest pooled features :math:`(B, C_5, H/32, W/32)` and the encoder's pooling indices
          (shallow to deep, as :class:`zoo.nets.encoders.vgg.VGG16BNEncoder` returns them).
        - Output: :math:`(B, num\\_classes, H, W)`.
    """

    def __init__(
        self,
        channels: Sequence[int],
        depths: Sequence[int],
        num_classes: int,
        dropout: float = 0.0,
        dropout_blocks: int = 3,
        classifier_std: float | None = None,
    ) -> None:
        super().__init__()
        if classifier_std is not None and not classifier_std > 0:
            raise ValueError(f"classifier_std must be > 0 or None, got {classifier_std!r}")
        if len(channels) != len(depths):
            raise ValueError(f"channels and depths must have equal lengths, got {len(channels)}, {len(depths)}")
        check_dropout(dropout)
        self.unpool = MaxUnpool2x2()
        blocks = []
        for i in reversed(range(len(channels))):
            c = channels[i]
            out = channels[i - 1] if i > 0 else c
            layers = []
            for _ in range(depths[i] - 1):
                layers += conv_bn_relu(c, c)
            if i > 0:
                layers += conv_bn_relu(c, out)
            else:
                classifier = nn.Conv2d(c, num_classes, 3, padding=1)
                layers.append(classifier)
            if dropout > 0 and len(blocks) < dropout_blocks:
                layers.append(nn.Dropout(dropout))
            blocks.append(nn.Sequential(*layers))
        self.blocks = nn.ModuleList(blocks)  # deepest first
        init_conv_bn(self)
        if classifier_std is not None:
            nn.init.normal_(classifier.weight, 0.0, classifier_std)
            nn.init.zeros_(classifier.bias)

    def forward(self, x: Tensor, indices: Sequence[Tensor]) -> Tensor:
        if len(indices) != len(self.blocks):
            raise ValueError(f"SegNetDecoder needs {len(self.blocks)} index tensors, got {len(indices)}")
        for block, idx in zip(self.blocks, reversed(indices)):
            x = block(self.unpool(x, idx))
        return x
