"""Depth-aware CNN: VGG-16 DeepLab whose first convolution of every block, fc6 and the last pooling see the
scene's geometry through depth-aware operators.

W. Wang, U. Neumann, "Depth-aware CNN for RGB-D Segmentation", ECCV 2018 (arXiv:1803.06791).

The geometry (depth, or SNE normals) is not a second encoder: it weighs the windows of the operators
(:mod:`zoo.nets.layers.depth_aware`), which add no parameters. With and without SNE is one switch, the setup:

- ``rgbd`` (the paper's): ``x`` is RGB, ``aux`` is depth; the similarity is :math:`\\exp(-\\alpha|D_i - D_j|)`.
- ``sne-rgbd`` (ours): ``aux`` is the SNE normals; the similarity is :math:`\\exp(-\\alpha(1 - n_i \\cdot n_j))`
  (one minus the cosine of the angle between the normals, so a road is one surface and a kerb or an obstacle a
  boundary), and the normals are also input channels (RGB + normals, 6 channels into conv1_1), as the normals
  are to every other network of the zoo in that setup. ``aux_input=`` turns either choice around.
- ``rgb``: no guide; every operator is the plain one (the paper's VGG-16 DeepLab baseline).
"""

from __future__ import annotations

import os

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zoo._weights import WeightsError, adapt_first_conv, load_into, load_state_dict_file
from zoo.architectures import register_model
from zoo.nets._checks import check_backbone, check_channels, check_dropout, check_inputs, check_num_classes
from zoo.nets._layers import init_conv_bn
from zoo.nets.encoders.vgg import VGG16_BN_BLOCKS, scaled_channels
from zoo.nets.layers.depth_aware import DEFAULT_ALPHA, DepthAwareAvgPool2d, DepthAwareConv2d, downsample_guide

__all__ = ["DACNN_PAPER", "DepthAwareCNN"]

DACNN_PAPER = "Wang, Neumann. Depth-aware CNN for RGB-D Segmentation. ECCV 2018"


@register_model("dacnn", streams=2, backbones=("vgg16_bn",), default_backbone="vgg16_bn", paper=DACNN_PAPER)
class DepthAwareCNN(nn.Module):
    """Depth-aware CNN (Wang and Neumann, ECCV 2018) in its VGG-16 DeepLab layout.

    ``features`` is VGG16-BN with torchvision's layer indices (so ImageNet ``vgg16_bn`` files load): conv1_1 ..
    conv5_3, each with BN and ReLU; pools 1-3 are 3x3 max pools of stride 2 and pools 4-5 of stride 1 (output
    stride 8), conv5 is dilated by 2; conv1_1, conv2_1, conv3_1, conv4_1 and conv5_1 are depth-aware. Then
    ``pool5a``, a depth-aware 3x3 average pooling, and DeepLab-LargeFOV's head: fc6 (depth-aware 3x3, dilation
    12, 1024 channels), ReLU, dropout, fc7 (1x1, 1024), ReLU, dropout, fc8 (1x1, classes); logits bilinearly
    upsampled to the input size. The guide is average-pooled (3x3, stride 2) with the features.

    Args:
        num_classes: output classes.
        in_channels: channels of ``x`` (3: RGB).
        aux_channels: the guide: 1 (depth), 3 (unit normals) or 0 (none: the plain VGG-16 DeepLab).
        backbone: ``"vgg16_bn"`` or None.
        backbone_weights: a local torchvision/timm ``vgg16_bn`` ImageNet file for ``features`` (fc6-fc8 start
            random); conv1_1 adapted to its input channels.
        alpha: the similarity decay :math:`\\alpha` (the paper's 8.3), on the guide as the network gets it.
        aux_input: also feed the guide as input channels of conv1_1; None: for normals yes, for depth no (see
            the module docstring).
        width: channel multiplier of ``features`` (1.0 = VGG-16; smaller for tests).
        head_channels: width of fc6 and fc7 (1024, DeepLab-LargeFOV).
        dropout: dropout after fc6 and fc7 (0.5, DeepLab's).
        fc6_dilation: dilation (and padding) of fc6: 12, DeepLab-LargeFOV's for 321x321 crops (a 41x41 feature
            map); on small inputs most of its taps fall on the padding (at 64x224 the map is 8x28), so scale it
            with the feature map.

    Shape:
        - x: :math:`(B, C_{in}, H, W)`; aux: :math:`(B, C_{aux}, H, W)` or None; any H, W (multiples of 8 give
          the exact grid)
        - Output: :math:`(B, num\\_classes, H, W)` logits

    Example:
        >>> net = DepthAwareCNN(2, aux_channels=1, width=0.125, head_channels=16).eval()
        >>> net(torch.rand(1, 3, 32, 48), torch.rand(1, 1, 32, 48)).shape
        torch.Size([1, 2, 32, 48])
    """

    size_divisor: int = 8
    #: The guide only makes sense with RGB (``rgbd``, ``sne-rgbd``); ``rgb`` is the plain baseline.
    setups = ("rgb", "rgbd", "sne-rgbd")

    def __init__(
        self,
        num_classes: int,
        in_channels: int = 3,
        aux_channels: int = 0,
        backbone: str | None = None,
        backbone_weights: str | os.PathLike | None = None,
        *,
        alpha: float = DEFAULT_ALPHA,
        aux_input: bool | None = None,
        width: float = 1.0,
        head_channels: int = 1024,
        dropout: float = 0.5,
        fc6_dilation: int = 12,
    ) -> None:
        super().__init__()
        self.num_classes = check_num_classes("DepthAwareCNN", num_classes)
        self.in_channels, self.aux_channels = check_channels("DepthAwareCNN", in_channels, aux_channels, streams=2)
        check_backbone("DepthAwareCNN", backbone, ("vgg16_bn",))
        if self.aux_channels not in (0, 1, 3):
            raise ValueError(
                f"DepthAwareCNN: aux_channels must be 0 (no guide), 1 (depth) or 3 (normals), got {aux_channels!r}"
            )
        if aux_input is not None and not isinstance(aux_input, bool):
            raise ValueError(f"DepthAwareCNN: aux_input must be True, False or None, got {aux_input!r}")
        if not (isinstance(alpha, (int, float)) and alpha > 0):
            raise ValueError(f"DepthAwareCNN: alpha must be a positive number, got {alpha!r}")
        self.aux_input = bool(self.aux_channels == 3 if aux_input is None else aux_input) and self.aux_channels > 0
        self.alpha = float(alpha)
        layers: list[nn.Module] = []
        c = self.in_channels + (self.aux_channels if self.aux_input else 0)
        for block, channels in enumerate(VGG16_BN_BLOCKS):
            dilation = 2 if block == 4 else 1
            for j, out in enumerate(channels):
                o = scaled_channels(out, width)
                conv = (
                    DepthAwareConv2d(c, o, 3, padding=dilation, dilation=dilation, alpha=alpha)
                    if j == 0
                    else nn.Conv2d(c, o, 3, padding=dilation, dilation=dilation)
                )
                layers += [conv, nn.BatchNorm2d(o), nn.ReLU(inplace=True)]
                c = o
            layers.append(nn.MaxPool2d(3, 2 if block < 3 else 1, 1))
        self.features = nn.Sequential(*layers)
        self.pool5a = DepthAwareAvgPool2d(3, 1, 1, alpha=alpha)
        if not (isinstance(fc6_dilation, int) and not isinstance(fc6_dilation, bool) and fc6_dilation >= 1):
            raise ValueError(f"DepthAwareCNN: fc6_dilation must be an integer >= 1, got {fc6_dilation!r}")
        self.fc6 = DepthAwareConv2d(c, head_channels, 3, padding=fc6_dilation, dilation=fc6_dilation, alpha=alpha)
        self.fc7 = nn.Conv2d(head_channels, head_channels, 1)
        self.fc8 = nn.Conv2d(head_channels, num_classes, 1)
        self.dropout = nn.Dropout(check_dropout(dropout))
        init_conv_bn(self)
        if backbone_weights is not None:
            self.load_imagenet(backbone_weights)

    def forward(self, x: Tensor, aux: Tensor | None = None) -> Tensor:
        check_inputs("DepthAwareCNN", x, self.in_channels, aux, self.aux_channels, streams=2)
        size = x.shape[-2:]
        guide = aux
        if self.aux_input:
            x = torch.cat([x, aux], dim=1)
        for layer in self.features:
            if isinstance(layer, DepthAwareConv2d):
                x = layer(x, guide)
            else:
                x = layer(x)
                if guide is not None and isinstance(layer, nn.MaxPool2d) and layer.stride == 2:
                    guide = downsample_guide(guide)
        x = self.pool5a(x, guide)
        x = self.dropout(F.relu(self.fc6(x, guide)))
        x = self.dropout(F.relu(self.fc7(x)))
        return F.interpolate(self.fc8(x), size=size, mode="bilinear", align_corners=False)

    def load_imagenet(self, path: str | os.PathLike) -> None:
        """Load a local torchvision/timm ``vgg16_bn`` ImageNet file into ``features`` (classifier discarded).

        Raises:
            WeightsError: the file is missing, unreadable, not VGG16-BN, or ``width`` is not 1.
        """
        state = load_state_dict_file(path)
        first = "features.0.weight"
        if first not in state:
            raise WeightsError(
                f"weights from {path} are not VGG16-BN weights: no {first!r} key "
                f"(got e.g. {', '.join(list(state)[:4])})"
            )
        if state[first].shape[0] != self.features[0].out_channels:
            raise WeightsError(f"weights from {path} are VGG16-BN at full width; this network has width < 1")
        features = {k[len("features.") :]: v for k, v in state.items() if k.startswith("features.")}
        adapt_first_conv(features, "0.weight", self.features[0].in_channels, source=str(path))
        load_into(self.features, features, source=str(path))

    def extra_repr(self) -> str:
        guide = {0: "none", 1: "depth", 3: "normals"}[self.aux_channels]
        return f"guide={guide}, aux_input={self.aux_input}, alpha={self.alpha:g}"
