"""GSCNN: a regular stream (ResNet + ASPP) and a gated shape stream for boundaries, fused in the ASPP.

Takikawa, Acuna, Jampani, Fidler, "Gated-SCNN: Gated Shape CNNs for Semantic Segmentation", ICCV 2019
(arXiv:1907.05740). Layout as the paper and the authors' code, with a timm ResNet for their WideResNet-38:

- regular stream: a ResNet at output stride 8 (dilated, as the authors' trunk); its stride-4 features feed the
  decoder, its last features the ASPP.
- shape stream, at the full input resolution (``shape_scale`` lowers it, for a CPU budget): the first
  convolution's features (stride 2, upsampled), three residual blocks each followed by a 1x1 reduction
  (64 -> 32 -> 16 -> 8) and a gated convolutional layer (:class:`~zoo.nets.layers.gated_conv.GatedSpatialConv2d`)
  gated by res3, res4 and res5 (the third, fourth and last stages, each reduced to one channel by a 1x1 conv and
  upsampled), then a 1x1 conv to the boundary logits.
- fusion: the boundary probabilities and the input's Canny edges (:func:`~zoo.nets.layers.canny.canny_edges`,
  OpenCV, not differentiable) are mixed by a 1x1 conv and a sigmoid into one map, which the ASPP takes as an
  extra branch next to image pooling, a 1x1 and three atrous 3x3 convs (:class:`EdgeASPP`); then the DeepLabv3+
  style decoder (48-channel stride-4 skip, two 3x3 convs).
- dual-task loss: the trainer's segmentation loss plus :meth:`GSCNN.auxiliary_loss` (the boundary BCE on edges
  from the labels and the edge-attention term, :mod:`zoo.nets.losses.boundary`).

The paper's setups are single-modal: RGB, depth, SNE-depth. Concatenated RGBD / SNE-RGBD inputs also run (Canny
then sees every channel).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.resnet import BasicBlock

from zoo.architectures import register_model
from zoo.nets._checks import check_channels, check_inputs, check_num_classes
from zoo.nets._layers import conv_bn_relu, init_conv_bn
from zoo.nets.encoders.timm_features import TimmEncoder
from zoo.nets.layers.aspp import aspp_rates, atrous_branches, image_pooling, refine_convs
from zoo.nets.layers.canny import CANNY_THRESHOLDS, canny_edges, check_value_range
from zoo.nets.layers.gated_conv import GatedSpatialConv2d
from zoo.nets.losses.boundary import balanced_bce_with_logits, edge_attention_loss, label_boundaries

__all__ = ["GSCNN", "EdgeASPP", "ShapeStream"]

_PAPER = "Takikawa et al., Gated-SCNN: Gated Shape CNNs for Semantic Segmentation, ICCV 2019"


def _resize(x: Tensor, size: Sequence[int]) -> Tensor:
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)


class EdgeASPP(nn.Module):
    """GSCNN's fusion module: ASPP with a boundary branch; the six branches concatenated (no projection inside).

    Branches, each ``out_channels`` wide with BN and ReLU: image pooling (1x1 conv on the global average),
    the boundary map (1x1 conv on the one-channel map resized to the features), a 1x1 conv and three 3x3 atrous
    convs at ``rates``.

    Shape:
        - ``x``: :math:`(B, C_{in}, h, w)`, ``edge``: :math:`(B, 1, H', W')` (any size, resized to h, w)
        - Output: :math:`(B, 6 C_{out}, h, w)`

    Example:
        >>> aspp = EdgeASPP(16, 4, rates=(1, 2, 3)).eval()
        >>> aspp(torch.rand(1, 16, 5, 7), torch.rand(1, 1, 40, 56)).shape
        torch.Size([1, 24, 5, 7])
    """

    def __init__(self, in_channels: int, out_channels: int = 256, rates: Sequence[int] = (12, 24, 36)) -> None:
        super().__init__()
        if len(rates) != 3:
            raise ValueError(f"EdgeASPP: rates must hold three dilation rates, got {tuple(rates)!r}")
        self.rates = tuple(int(r) for r in rates)
        self.image_pool = nn.Sequential(*conv_bn_relu(in_channels, out_channels, 1))
        self.edge = nn.Sequential(*conv_bn_relu(1, out_channels, 1))
        self.branches = nn.ModuleList(atrous_branches(in_channels, out_channels, self.rates))
        self.out_channels = 6 * out_channels

    def forward(self, x: Tensor, edge: Tensor) -> Tensor:
        pooled = image_pooling(x, self.image_pool, "GSCNN")
        edge = self.edge(_resize(edge.to(x.dtype), x.shape[-2:]))
        return torch.cat([pooled, edge, *(branch(x) for branch in self.branches)], dim=1)


class ShapeStream(nn.Module):
    """The shape stream: residual blocks, 1x1 reductions and GCLs at full resolution, to boundary logits.

    Args:
        in_channels: channels of the regular stream's first features (64 for ResNets).
        gate_channels: channels of the three regular-stream features that gate the GCLs (res3, res4, res5).
        widths: the shape stream's widths after each reduction (the authors' 32, 16, 8).

    Shape:
        - ``first``: :math:`(B, C_0, h_0, w_0)`; ``gates``: three :math:`(B, C_i, h_i, w_i)`; ``size``: (H, W)
        - Output: boundary logits :math:`(B, 1, H, W)`
    """

    def __init__(self, in_channels: int, gate_channels: Sequence[int], widths: Sequence[int] = (32, 16, 8)) -> None:
        super().__init__()
        if len(gate_channels) != 3 or len(widths) != 3:
            raise ValueError("ShapeStream: three gating features and three widths")
        blocks, reductions, gates, dsn = [], [], [], []
        width = in_channels
        for gate, out in zip(gate_channels, widths):
            blocks.append(BasicBlock(width, width))
            reductions.append(nn.Conv2d(width, out, 1))
            gates.append(GatedSpatialConv2d(out, out))
            dsn.append(nn.Conv2d(gate, 1, 1))
            width = out
        self.blocks, self.reductions = nn.ModuleList(blocks), nn.ModuleList(reductions)
        self.gates, self.dsn = nn.ModuleList(gates), nn.ModuleList(dsn)
        self.fuse = nn.Conv2d(width, 1, 1, bias=False)

    def forward(self, first: Tensor, gates: Sequence[Tensor], size: Sequence[int]) -> Tensor:
        s = _resize(first, size)
        for block, reduce, gcl, dsn, feature in zip(self.blocks, self.reductions, self.gates, self.dsn, gates):
            s = gcl(reduce(block(s)), _resize(dsn(feature), size))
        return self.fuse(s)


@register_model(
    "gscnn",
    streams=1,
    backbones=("resnet50", "resnet101", "resnet18", "resnet34", "resnet152", "<any timm model name>"),
    default_backbone="resnet50",
    paper=_PAPER,
)
class GSCNN(nn.Module):
    """Gated-SCNN (Takikawa et al., ICCV 2019): regular stream, gated shape stream, ASPP fusion, dual-task loss.

    Single-stream; the paper's setups are RGB, depth and SNE-depth (other channel counts run too).

    Args:
        num_classes: output classes (2 for freespace).
        in_channels: input channels.
        aux_channels: must be 0 (single-stream network).
        backbone: a timm model name with five feature levels; ResNet-50 (default) or ResNet-101 as in the
            paper's ResNet experiments (the authors' WideResNet-38 is not in timm).
        backbone_weights: optional local ImageNet state_dict file for the encoder (first conv adapted to
            ``in_channels``). Nothing is downloaded.
        output_stride: 8 (default, the authors' dilated trunk) or 16; ASPP rates (12, 24, 36) at 8, (6, 12, 18)
            at 16.
        aspp_channels: width of every ASPP branch and of the decoder (256).
        canny_thresholds: Canny's hysteresis thresholds on [0, 255] (the authors' (10, 100)).
        canny_range: how the input is mapped to [0, 255] for Canny: ``"auto"`` (per image and channel min-max,
            independent of the input normalisation) or ``(lo, hi)``; see :mod:`zoo.nets.layers.canny`.
        boundary_radius: radius of the label boundaries the shape stream is trained on (2, the authors').
        edge_weight: weight of the boundary BCE (20, the paper's lambda_1).
        attention_weight: weight of the edge-attention term (1, the authors'); 0 drops it.
        attention_threshold: the boundary probability above which the edge-attention term counts (0.8).
        shape_scale: the shape stream's resolution as a fraction of the input's, in (0, 1]: 1 (default) is the
            paper's full resolution; 0.5 runs it at the stride-2 features' own size, about 4x cheaper, and
            upsamples its boundary logits (bilinear) to the input size for the fusion and the boundary loss.

    Shape:
        - Input: :math:`(B, C_{in}, H, W)`; ``edges``: optional precomputed Canny edges :math:`(B, 1, H, W)`
        - Output: :math:`(B, num\\_classes, H, W)` logits; the boundary logits of the last forward are kept
          in :attr:`last_edge_logits`, :math:`(B, 1, H, W)`, for :meth:`auxiliary_loss`

    Example:
        >>> net = GSCNN(2, in_channels=3, backbone="resnet18", aspp_channels=16).eval()
        >>> net(torch.rand(1, 3, 40, 56)).shape
        torch.Size([1, 2, 40, 56])
    """

    size_divisor: int = 8

    def __init__(
        self,
        num_classes: int,
        in_channels: int = 3,
        aux_channels: int = 0,
        backbone: str | None = "resnet50",
        backbone_weights: str | os.PathLike | None = None,
        *,
        output_stride: int = 8,
        aspp_channels: int = 256,
        canny_thresholds: tuple[float, float] = CANNY_THRESHOLDS,
        canny_range: str | tuple[float, float] = "auto",
        boundary_radius: int = 2,
        edge_weight: float = 20.0,
        attention_weight: float = 1.0,
        attention_threshold: float = 0.8,
        shape_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.num_classes = check_num_classes("GSCNN", num_classes)
        in_channels, _ = check_channels("GSCNN", in_channels, aux_channels, streams=1)
        if output_stride not in (8, 16):
            raise ValueError(f"GSCNN: output_stride must be 8 or 16, got {output_stride!r}")
        low, high = (float(t) for t in canny_thresholds)
        if not 0.0 <= low <= high:
            raise ValueError(f"GSCNN: canny_thresholds must be (low, high), 0 <= low <= high, got {canny_thresholds!r}")
        if not (isinstance(boundary_radius, int) and boundary_radius >= 1):
            raise ValueError(f"GSCNN: boundary_radius must be a positive int, got {boundary_radius!r}")
        for name, value in (("edge_weight", edge_weight), ("attention_weight", attention_weight)):
            if not (isinstance(value, (int, float)) and value >= 0):
                raise ValueError(f"GSCNN: {name} must be a non-negative number, got {value!r}")
        if not (isinstance(attention_threshold, (int, float)) and 0.0 <= attention_threshold < 1.0):
            raise ValueError(f"GSCNN: attention_threshold must be in [0, 1), got {attention_threshold!r}")
        if not (isinstance(shape_scale, (int, float)) and not isinstance(shape_scale, bool) and 0 < shape_scale <= 1):
            raise ValueError(f"GSCNN: shape_scale must be a number in (0, 1], got {shape_scale!r}")
        self.shape_scale = float(shape_scale)
        self.canny_thresholds = (low, high)
        self.canny_range = check_value_range(canny_range)
        self.boundary_radius = boundary_radius
        self.edge_weight, self.attention_weight = float(edge_weight), float(attention_weight)
        self.attention_threshold = float(attention_threshold)
        self.output_stride = output_stride

        # The encoder first: sne_kornia.wrap.with_sne widens the first 3-channel conv in registration order.
        self.encoder = TimmEncoder(backbone or "resnet50", in_channels, output_stride)
        channels = list(self.encoder.body.feature_info.channels())
        if len(channels) < 5:
            raise ValueError(
                f"GSCNN: backbone {backbone!r} has {len(channels)} feature levels; the shape stream needs five "
                "(first conv, and res2..res5 as a ResNet's)"
            )
        self.size_divisor = self.encoder.reduction
        self.shape_stream = ShapeStream(channels[0], channels[-3:])
        self.fusion = nn.Conv2d(2, 1, 1, bias=False)  # boundary probabilities and Canny edges -> one map
        self.aspp = EdgeASPP(channels[-1], aspp_channels, aspp_rates(output_stride))
        self.aspp_project = nn.Conv2d(self.aspp.out_channels, aspp_channels, 1, bias=False)
        self.low_project = nn.Conv2d(self.encoder.low_channels, 48, 1, bias=False)
        self.decoder = nn.Sequential(
            *refine_convs(aspp_channels + 48, aspp_channels), nn.Conv2d(aspp_channels, num_classes, 1, bias=False)
        )
        for module in (self.shape_stream, self.fusion, self.aspp, self.aspp_project, self.low_project, self.decoder):
            init_conv_bn(module)
        if backbone_weights is not None:
            self.encoder.load_imagenet(backbone_weights)
        self.last_edge_logits: Tensor | None = None

    def __getstate__(self) -> dict:
        # The kept boundary map of a training forward is a non-leaf tensor, which copy.deepcopy and pickle refuse
        # (an EMA copy, a saved module): it is not part of the network, so copies start without it.
        state = self.__dict__.copy()
        state["last_edge_logits"] = None
        return state

    @property
    def in_channels(self) -> int:
        """Input channels: those of the encoder's first convolution (so a widened one, e.g. by ``with_sne``)."""
        return next(m for m in self.encoder.modules() if isinstance(m, nn.Conv2d)).in_channels

    def forward(self, x: Tensor, aux: Tensor | None = None, edges: Tensor | None = None) -> Tensor:
        """Logits :math:`(B, num\\_classes, H, W)`; ``edges`` replaces the Canny edges of ``x`` (for ONNX export,
        or to feed edges computed elsewhere): :math:`(B, 1, H, W)` in [0, 1], treated as a constant."""
        check_inputs("GSCNN", x, self.in_channels, aux)
        size = x.shape[-2:]
        if edges is None:
            edges = canny_edges(x, self.canny_thresholds, self.canny_range)
        elif edges.ndim != 4 or edges.shape[1] != 1 or edges.shape[0] != x.shape[0] or edges.shape[-2:] != size:
            raise ValueError(f"GSCNN: edges must be (B, 1, H, W) as x {tuple(x.shape)}, got {tuple(edges.shape)}")
        feats = self.encoder.body(x)
        edge_logits = _resize(self.shape_stream(feats[0], feats[-3:], self._shape_size(size)), size)
        boundary = torch.sigmoid(self.fusion(torch.cat([torch.sigmoid(edge_logits), edges.detach().to(x.dtype)], 1)))
        deep = self.aspp_project(self.aspp(feats[-1], boundary))
        low = feats[self.encoder.low_index]
        logits = self.decoder(torch.cat([self.low_project(low), _resize(deep, low.shape[-2:])], dim=1))
        # Kept for auxiliary_loss (one (B, 1, H, W) map; the autograd graph it holds is the step's own).
        self.last_edge_logits = edge_logits
        return _resize(logits, size)

    def _shape_size(self, size: Sequence[int]) -> Sequence[int]:
        if self.shape_scale == 1.0:
            return size  # as given: traced sizes stay symbolic (ONNX export)
        # Halves rounded up: at 0.5 that is a stride-2 convolution's output, so the first features need no resize.
        return tuple(max(1, int(int(n) * self.shape_scale + 0.5)) for n in size)

    def auxiliary_loss(self, logits: Tensor, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """The boundary terms of the dual-task loss for the last forward (the protocol of :mod:`zoo.architectures`).

        The label boundaries (:func:`~zoo.nets.losses.boundary.label_boundaries`, radius ``boundary_radius``)
        train the shape stream with the class-balanced BCE; the edge-attention term is the segmentation
        cross-entropy where the predicted boundary probability exceeds ``attention_threshold``. The kept boundary
        logits are at the size the network was given (padded by ``zoo.create_model`` at the bottom and right):
        they are cropped to the label's size here, as the logits are.

        Args:
            logits: :math:`(B, C, H, W)` logits of the last forward, cropped to the label size.
            batch: holds ``"label"``, :math:`(B, H, W)` class indices, 255 ignored.

        Returns:
            ``{"edge_bce": edge_weight * BCE, "edge_attention": attention_weight * CE}`` (scalars, to be summed).

        Raises:
            RuntimeError: no forward yet. ValueError: the label does not fit the logits or the kept boundaries.
        """
        if self.last_edge_logits is None:
            raise RuntimeError("GSCNN.auxiliary_loss needs the boundary map of a forward: call the network first")
        if "label" not in batch:
            raise ValueError(f"GSCNN.auxiliary_loss: batch must hold 'label' (B, H, W); it has {sorted(batch)}")
        label = batch["label"]
        target = label_boundaries(label, self.num_classes, self.boundary_radius)
        edges = self.last_edge_logits
        h, w = label.shape[-2:]
        if edges.shape[0] != label.shape[0] or edges.shape[-2] < h or edges.shape[-1] < w:
            raise ValueError(
                f"GSCNN.auxiliary_loss: label {tuple(label.shape)} does not fit the last forward's boundary map "
                f"{tuple(edges.shape)} (same batch, at most its size)"
            )
        if logits.shape[0] != label.shape[0] or logits.shape[-2:] != label.shape[-2:]:
            raise ValueError(
                f"GSCNN.auxiliary_loss: logits {tuple(logits.shape)} and label {tuple(label.shape)} differ"
            )
        edges = edges[..., :h, :w]
        return {
            "edge_bce": self.edge_weight * balanced_bce_with_logits(edges, target),
            "edge_attention": self.attention_weight
            * edge_attention_loss(logits, label.long(), torch.sigmoid(edges), self.attention_threshold),
        }
