"""DeepLabv3+: atrous spatial pyramid pooling on a dilated encoder, with a light stride-4 decoder.

Chen, Zhu, Papandreou, Schroff, Adam, "Encoder-Decoder with Atrous Separable Convolution for Semantic Image
Segmentation", ECCV 2018 (arXiv:1802.02611). The ASPP module follows Chen et al., "Rethinking Atrous Convolution
for Semantic Image Segmentation" (DeepLabv3), arXiv:1706.05587.

As in the paper, the 3x3 convolutions of the ASPP and of the decoder are atrous *separable* (depthwise 3x3, BN,
ReLU, pointwise 1x1, BN, ReLU; ``separable=True``, the default); ``separable=False`` gives the plain 3x3
convolutions this network had before (and its checkpoints). Backbones: ResNets, timm's aligned Xception
(``xception65``, the paper's, ``xception71``, ``xception41``) or any timm encoder with stride-4 features.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zoo._weights import WeightsError
from zoo.architectures import register_model
from zoo.nets._checks import check_channels, check_inputs, check_num_classes
from zoo.nets._layers import conv_bn_relu
from zoo.nets.encoders.timm_features import TimmEncoder
from zoo.nets.layers.aspp import (
    ImagePooling,
    aspp_rates,
    atrous_branches,
    refine_convs,
    separable_conv_bn_relu,
)

# aspp_rates and separable_conv_bn_relu live in zoo.nets.layers.aspp with the other ASPP pieces GSCNN shares; they
# stay importable from here.
__all__ = ["ASPP", "DeepLabV3Plus", "DeepLabV3PlusDecoder", "aspp_rates", "separable_conv_bn_relu"]

_PAPER = "Chen et al., Encoder-Decoder with Atrous Separable Convolution for Semantic Image Segmentation, ECCV 2018"


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling (DeepLabv3): a 1x1 conv, three 3x3 atrous convs and image pooling, each
    ``out_channels`` wide with BN and ReLU, concatenated and projected by a 1x1 conv, BN, ReLU and dropout.

    Args:
        in_channels: channels of the encoder's last feature map.
        out_channels: width of every branch and of the output.
        rates: dilation rates of the three 3x3 branches (see :func:`aspp_rates`).
        dropout: dropout probability after the projection (0.1: the authors' release keeps 90%).
        separable: the three 3x3 branches as atrous separable convolutions (DeepLabv3+); False: plain atrous
            convolutions (DeepLabv3).

    Shape:
        - Input: :math:`(B, C_{in}, h, w)`
        - Output: :math:`(B, C_{out}, h, w)`

    Example:
        >>> aspp = ASPP(32, 16, rates=(6, 12, 18)).eval()
        >>> aspp(torch.rand(1, 32, 5, 7)).shape
        torch.Size([1, 16, 5, 7])
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int = 256,
        rates: Sequence[int] = (6, 12, 18),
        dropout: float = 0.1,
        separable: bool = False,
    ) -> None:
        super().__init__()
        if len(rates) != 3:
            raise ValueError(f"ASPP: rates must hold three dilation rates, got {tuple(rates)!r}")
        self.rates = tuple(int(r) for r in rates)
        self.separable = bool(separable)
        self.branches = nn.ModuleList(
            [
                *atrous_branches(in_channels, out_channels, self.rates, self.separable),
                ImagePooling(in_channels, out_channels, "DeepLabv3+"),
            ]
        )
        self.project = nn.Sequential(
            nn.Sequential(*conv_bn_relu(5 * out_channels, out_channels, 1)), nn.Dropout(dropout)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.project(torch.cat([branch(x) for branch in self.branches], dim=1))


class DeepLabV3PlusDecoder(nn.Module):
    """The DeepLabv3+ decoder: stride-4 features projected to ``low_level_out`` channels (1x1 conv, BN, ReLU),
    concatenated with the upsampled ASPP output, refined by two 3x3 convs (BN, ReLU), separable ones as in the
    paper when ``separable``.

    Args:
        low_level_channels: channels of the stride-4 encoder features.
        aspp_channels: channels of the ASPP output.
        low_level_out: the low-level projection width (48 in the paper).
        out_channels: width of the two refining convs (256 in the paper).
        separable: depthwise separable refining convs (DeepLabv3+); False: plain 3x3 convs.

    Shape:
        - Input: ``aspp_out`` :math:`(B, C_a, h, w)`, ``low_level`` :math:`(B, C_l, H/4, W/4)`
        - Output: :math:`(B, C_{out}, H/4, W/4)`
    """

    def __init__(
        self,
        low_level_channels: int,
        aspp_channels: int = 256,
        low_level_out: int = 48,
        out_channels: int = 256,
        separable: bool = False,
    ) -> None:
        super().__init__()
        self.low_level = nn.Sequential(*conv_bn_relu(low_level_channels, low_level_out, 1))
        self.refine = nn.Sequential(*refine_convs(aspp_channels + low_level_out, out_channels, separable))

    def forward(self, aspp_out: Tensor, low_level: Tensor) -> Tensor:
        # size= instead of scale_factor=4 keeps odd input sizes aligned with the skip.
        up = F.interpolate(aspp_out, size=low_level.shape[-2:], mode="bilinear", align_corners=False)
        return self.refine(torch.cat([up, self.low_level(low_level)], dim=1))


@register_model(
    "deeplabv3plus",
    streams=1,
    backbones=(
        "resnet50",
        "resnet101",
        "resnet18",
        "resnet34",
        "resnet152",
        "xception65",
        "xception71",
        "xception41",
        "<any timm model name>",
    ),
    default_backbone="resnet50",
    paper=_PAPER,
)
class DeepLabV3Plus(nn.Module):
    """DeepLabv3+ (Chen et al., ECCV 2018): encoder at output stride 16 or 8, ASPP, stride-4 decoder.

    Single-stream: RGBD or RGB+normals setups come concatenated in ``in_channels`` (the factory does it).

    Args:
        num_classes: output classes (2 for freespace).
        in_channels: input channels (1, 3, 4, 6, ...).
        aux_channels: must be 0 (single-stream network).
        backbone: a timm model name: ResNet-50 (default), ResNet-101 or the aligned Xception-65 of the paper
            (``"xception65"``; timm's ``xception41``/``xception71`` are its shallower / deeper variants), any timm
            encoder with a stride-4 level otherwise.
        backbone_weights: optional local ImageNet state_dict file (torchvision or timm) for the encoder; the RGB
            first-conv filters are adapted to ``in_channels``. Nothing is downloaded.
        output_stride: 16 (default) or 8; ASPP rates (6, 12, 18) are doubled at 8.
        aspp_channels: width of ASPP and decoder (256).
        low_level_channels: width of the projected stride-4 features (48).
        dropout: dropout after the ASPP projection.
        separable: atrous separable 3x3 convolutions in the ASPP and the decoder, as in the paper (default);
            False: the plain 3x3 convolutions of the models recorded before this option existed (a record without
            ``separable`` means False: see :attr:`legacy_defaults` and :func:`zoo.legacy_model_kwargs`).

    Training needs a batch of at least 2 (:attr:`min_train_batch`): the image-pooling batch norm sees one value
    per channel and sample.

    Shape:
        - Input: :math:`(B, C_{in}, H, W)`, H and W multiples of ``size_divisor`` (others work too)
        - Output: :math:`(B, num\\_classes, H, W)` logits

    Example:
        >>> net = DeepLabV3Plus(2, in_channels=4, backbone="resnet18").eval()
        >>> net(torch.rand(1, 4, 64, 96)).shape
        torch.Size([1, 2, 64, 96])
    """

    size_divisor: int = 16
    min_train_batch: int = 2
    #: Options added with a default other than what models recorded before had: a record (model card, run
    #: configuration) that does not name ``separable`` was built without separable convolutions.
    legacy_defaults = {"separable": False}

    def __init__(
        self,
        num_classes: int,
        in_channels: int = 3,
        aux_channels: int = 0,
        backbone: str | None = "resnet50",
        backbone_weights: str | os.PathLike | None = None,
        *,
        output_stride: int = 16,
        aspp_channels: int = 256,
        low_level_channels: int = 48,
        dropout: float = 0.1,
        separable: bool = True,
    ) -> None:
        super().__init__()
        self.num_classes = check_num_classes("DeepLabV3Plus", num_classes)
        self.in_channels, _ = check_channels("DeepLabV3Plus", in_channels, aux_channels, streams=1)
        rates = aspp_rates(output_stride)
        self.output_stride = output_stride
        if not isinstance(separable, bool):
            raise ValueError(f"DeepLabV3Plus: separable must be True or False, got {separable!r}")
        self.separable = separable
        self.encoder = TimmEncoder(backbone or "resnet50", in_channels, output_stride)
        if backbone_weights is not None:
            self.encoder.load_imagenet(backbone_weights)
        self.size_divisor = self.encoder.reduction
        self.aspp = ASPP(self.encoder.out_channels, aspp_channels, rates, dropout, separable)
        self.decoder = DeepLabV3PlusDecoder(
            self.encoder.low_channels, aspp_channels, low_level_channels, aspp_channels, separable
        )
        self.classifier = nn.Conv2d(aspp_channels, num_classes, 1)

    def forward(self, x: Tensor, aux: Tensor | None = None) -> Tensor:
        check_inputs("DeepLabV3Plus", x, self.in_channels, aux)
        low, deep = self.encoder(x)
        logits = self.classifier(self.decoder(self.aspp(deep), low))
        return F.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)

    def convert_state_dict(self, state_dict: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Factory hook: a checkpoint of the other ASPP form is refused with the option that loads it.

        Raises:
            WeightsError: the weights have separable ASPP convolutions and this network has not, or the reverse.
        """
        if _ASPP_BRANCH in state_dict:
            theirs = f"{_ASPP_BRANCH[: -len('0.weight')]}3.weight" in state_dict
            if theirs != self.separable:
                raise WeightsError(
                    f"these DeepLabv3+ weights have {'separable' if theirs else 'plain (non-separable)'} ASPP and "
                    f"decoder convolutions; build the model with separable={theirs} to load them (records made "
                    "before the option existed are separable=False: zoo.legacy_model_kwargs)"
                )
        return dict(state_dict)


# The first 3x3 ASPP branch: plain ``0`` = conv; separable ``0`` = depthwise, ``3`` = pointwise.
_ASPP_BRANCH = "aspp.branches.1.0.weight"
