"""DUpsampling: a ResNet encoder at output stride 16 or 32, fused downsampled low-level features, and
data-dependent upsampling straight to the input resolution.

Tian, He, Shen, Yan, "Decoders Matter for Semantic Segmentation: Data-Dependent Decoding Enables Flexible Feature
Aggregation", CVPR 2019 (arXiv:1903.02120). From the paper:

- DUpsampling (:class:`~zoo.nets.layers.dupsample.DUpsample`): the decoder predicts a ``K``-channel code per
  ``r x r`` cell (``r`` = the output stride) and a fixed matrix ``W``, fitted to the training labels before
  training (the paper's PCA, :meth:`DUpsampling.fit_before_training`), reconstructs the cell's class scores.
- Fusion of downsampled low-level features: low-level encoder features are *down*sampled to the output stride
  and concatenated with the last features, so the decoder works at 1/16 or 1/32 of the input.
- Adaptive-temperature softmax: the scores are divided by a learnable temperature ``T`` (initially 1), so that
  the trainer's softmax / cross-entropy is ``softmax(z / T)``.

Ours, where the paper leaves a choice: the fused levels (default the stride-4 features, the level DeepLabv3+'s
decoder fuses), average pooling as the downsampling, the 48-channel 1x1 projection of each low-level level and
two 3x3 convs of 256 channels before the code (as DeepLabv3+'s decoder), and ``K = 64`` codes.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from zoo.architectures import register_model
from zoo.nets._checks import check_channels, check_inputs, check_num_classes
from zoo.nets._layers import conv_bn_relu, init_conv_bn
from zoo.nets.encoders.timm_features import TimmEncoder
from zoo.nets.layers.aspp import refine_convs
from zoo.nets.layers.dupsample import DUpsample

__all__ = ["DUpsampling"]

_PAPER = "Tian et al., Decoders Matter for Semantic Segmentation: Data-Dependent Decoding, CVPR 2019"


@register_model(
    "dupsampling",
    streams=1,
    backbones=("resnet50", "resnet101", "resnet18", "resnet34", "resnet152", "<any timm model name>"),
    default_backbone="resnet50",
    paper=_PAPER,
)
class DUpsampling(nn.Module):
    """DUpsampling network (Tian et al., CVPR 2019): encoder, low-level fusion at the output stride, codes,
    data-dependent upsampling, adaptive temperature.

    Single-stream and single-modal in the paper's sense (RGB, depth, SNE-depth); concatenated inputs run too.

    Args:
        num_classes: output classes :math:`C`.
        in_channels: input channels.
        aux_channels: must be 0 (single-stream network).
        backbone: a timm model name; ResNet-50 (default, the paper's ResNet experiments) or any timm encoder.
        backbone_weights: optional local ImageNet state_dict file for the encoder. Nothing is downloaded.
        output_stride: 16 (default) or 32: the encoder's output stride and the upsampling factor :math:`r`.
        code_channels: :math:`K`, the code channels per cell (64); :math:`C \\le K \\le C r^2`.
        fuse_strides: the strides of the low-level encoder features fused (default ``(4,)``); each must be a
            stride the encoder has, below ``output_stride``; ``()`` fuses none.
        decoder_channels: width of the two 3x3 convs before the code (256).
        low_level_channels: width each fused level is projected to (48).

    Shape:
        - Input: :math:`(B, C_{in}, H, W)`; H and W not multiples of :math:`r` are padded (bottom, right) inside
        - Output: :math:`(B, C, H, W)` logits (already divided by the temperature)

    Example:
        >>> net = DUpsampling(2, backbone="resnet18", decoder_channels=16).eval()
        >>> net(torch.rand(1, 3, 48, 80)).shape
        torch.Size([1, 2, 48, 80])
    """

    size_divisor: int = 16

    def __init__(
        self,
        num_classes: int,
        in_channels: int = 3,
        aux_channels: int = 0,
        backbone: str | None = "resnet50",
        backbone_weights: str | os.PathLike | None = None,
        *,
        output_stride: int = 16,
        code_channels: int = 64,
        fuse_strides: Sequence[int] = (4,),
        decoder_channels: int = 256,
        low_level_channels: int = 48,
    ) -> None:
        super().__init__()
        self.num_classes = check_num_classes("DUpsampling", num_classes)
        in_channels, _ = check_channels("DUpsampling", in_channels, aux_channels, streams=1)
        if output_stride not in (16, 32):
            raise ValueError(f"DUpsampling: output_stride must be 16 or 32, got {output_stride!r}")
        # The encoder first: sne_kornia.wrap.with_sne widens the first 3-channel conv in registration order.
        self.encoder = TimmEncoder(backbone or "resnet50", in_channels, output_stride)
        reductions = list(self.encoder.body.feature_info.reduction())
        channels = list(self.encoder.body.feature_info.channels())
        if reductions[-1] != output_stride:
            raise ValueError(
                f"DUpsampling: backbone {backbone!r} ends at stride {reductions[-1]}, not the output stride "
                f"{output_stride} (feature strides {reductions})"
            )
        fuse_strides = tuple(fuse_strides)
        levels = []
        for stride in fuse_strides:
            found = [i for i, r in enumerate(reductions) if r == stride]
            if not found or stride >= output_stride:
                raise ValueError(
                    f"DUpsampling: fuse_strides holds {stride!r}; each must be a feature stride of the backbone "
                    f"below the output stride {output_stride} (feature strides {reductions})"
                )
            levels.append(found[-1])
        self.output_stride = self.scale = self.size_divisor = output_stride
        self.fuse_strides, self.fuse_levels = fuse_strides, tuple(levels)
        self.low_project = nn.ModuleList(
            nn.Sequential(*conv_bn_relu(channels[i], low_level_channels, 1)) for i in self.fuse_levels
        )
        fused = channels[-1] + low_level_channels * len(self.fuse_levels)
        self.decoder = nn.Sequential(*refine_convs(fused, decoder_channels))
        self.code = nn.Conv2d(decoder_channels, code_channels, 1)
        self.dupsample = DUpsample(self.num_classes, output_stride, code_channels)
        # log T: the temperature stays positive whatever the optimiser does; T = 1 at the start.
        self.log_temperature = nn.Parameter(torch.zeros(()))
        init_conv_bn(nn.ModuleList([self.low_project, self.decoder, self.code]))
        if backbone_weights is not None:
            self.encoder.load_imagenet(backbone_weights)

    @property
    def in_channels(self) -> int:
        """Input channels: those of the encoder's first convolution (so a widened one, e.g. by ``with_sne``)."""
        return next(m for m in self.encoder.modules() if isinstance(m, nn.Conv2d)).in_channels

    @property
    def temperature(self) -> Tensor:
        """The softmax temperature :math:`T = e^{\\log T}` (a scalar tensor)."""
        return self.log_temperature.exp()

    def forward(self, x: Tensor, aux: Tensor | None = None) -> Tensor:
        check_inputs("DUpsampling", x, self.in_channels, aux)
        height, width = x.shape[-2:]
        r = self.scale
        # Cells tile the (padded) input exactly; zoo.create_model already pads to size_divisor (then a no-op).
        x = F.pad(x, (0, (-width) % r, 0, (-height) % r))
        feats = self.encoder.body(x)
        deep = feats[-1]
        parts = [deep]
        for level, stride, project in zip(self.fuse_levels, self.fuse_strides, self.low_project):
            # the padded input makes every level an exact multiple of the deep one: pooling is a cell average
            parts.append(project(F.avg_pool2d(feats[level], self.output_stride // stride)))
        scores = self.dupsample(self.code(self.decoder(torch.cat(parts, dim=1))))
        return scores[..., :height, :width] / self.temperature.to(scores.dtype)

    @torch.no_grad()
    def fit_before_training(self, labels: Iterable[Tensor]) -> None:
        """Fit the reconstruction matrix ``W`` to training labels (the protocol of :mod:`zoo.architectures`).

        Args:
            labels: label tensors :math:`(B, H, W)`, class indices, 255 ignored, as the trainer gives them
                (one pass over the training loader). The cells of the top-left ``r``-aligned grid are used,
                cells with ignored pixels left out. Under ``torch.distributed`` see
                :meth:`zoo.nets.layers.dupsample.DUpsample.fit` (moments summed over ranks).

        The matrix and the ``fitted`` flag are buffers: a resumed run loads them from the checkpoint instead of
        fitting again.
        """
        self.dupsample.fit(labels)

    @property
    def fitted(self) -> bool:
        """Whether ``W`` was fitted to labels (False: the nearest-neighbour default)."""
        return bool(self.dupsample.fitted)

    def extra_repr(self) -> str:
        fitted = "?" if self.dupsample.fitted.is_meta else self.fitted  # built on the meta device to count
        return f"output_stride={self.output_stride}, fuse_strides={self.fuse_strides}, fitted={fitted}"
