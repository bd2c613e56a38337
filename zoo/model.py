"""The setups wrapper: one forward call for every network and every input setup of the paper.

:class:`SegmentationModel` turns ``rgb`` / ``depth`` / ``camera_matrix`` into what a zoo network takes for its
setup (normalised RGB, scaled depth, or SNE surface normals computed inside, on the input's device), pads to the
network's ``size_divisor`` and crops the logits back, so any H, W work. It also forwards the engine's two
optional network hooks (:meth:`SegmentationModel.auxiliary_loss`, :meth:`SegmentationModel.fit_before_training`;
the contract is in :mod:`zoo.architectures`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Iterator, Mapping

import torch
import torch.nn.functional as F
from kornia.core.check import KORNIA_CHECK_SHAPE
from torch import Tensor, nn

from sne_kornia.metrics import IGNORE_INDEX
from sne_kornia.normals.network_input import normals_for_network
from zoo.setups import (
    CONCATENATED_SETUPS,
    SETUP_NEEDS,
    SETUPS,
    check_setup,
    normalize_setup,
    setup_channels,
    supported_setups,
)

__all__ = [
    "CONCATENATED_SETUPS",
    "DEFAULT_DEPTH_SCALE",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "RGB_NORMALIZATIONS",
    "SETUPS",
    "SegmentationModel",
    "check_setup",
    "normalize_setup",
    "setup_channels",
    "supported_setups",
]

#: The authors feed depth in millimetres / 65535 (a 16-bit PNG scaled to [0, 1]); in metres that is
#: ``depth * 1000 / 65535``, the default ``depth_scale``.
DEFAULT_DEPTH_SCALE = 1000.0 / 65535.0
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: ``"imagenet"``: (rgb - mean) / std, what ImageNet-pretrained encoders expect; ``"none"``: rgb in [0, 1] as
#: is, the authors' convention (their checkpoints need it).
RGB_NORMALIZATIONS = ("imagenet", "none")
# torch's batch norm message when a training batch has one value per channel (batch 1 and 1x1 features).
_ONE_VALUE_BN = "Expected more than 1 value per channel"


def _check_depth_scale(depth_scale: object) -> float:
    if (
        isinstance(depth_scale, bool)
        or not isinstance(depth_scale, numbers.Real)
        or not math.isfinite(float(depth_scale))
        or float(depth_scale) <= 0
    ):
        raise ValueError(
            f"depth_scale must be a finite positive number (metres to network input; default "
            f"{DEFAULT_DEPTH_SCALE:.6g}, the authors' mm / 65535), got {depth_scale!r}"
        )
    return float(depth_scale)


def _check_camera_matrix(camera_matrix: object, batch: int, device: torch.device) -> Tensor:
    """``camera_matrix`` as a floating ``(batch, 3, 3)`` tensor; its values are checked by the SNE."""
    if not isinstance(camera_matrix, Tensor):
        try:
            camera_matrix = torch.as_tensor(camera_matrix, device=device)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(
                f"camera_matrix must be a (3, 3) or (B, 3, 3) tensor of intrinsics in pixels: {exc}"
            ) from exc
    # "(B, 3, 3) with B = 1 or 1" reads oddly: at batch 1 the forms are written out.
    forms = "(3, 3) or (1, 3, 3)" if batch == 1 else f"(3, 3), (1, 3, 3) or ({batch}, 3, 3)"
    shape = tuple(camera_matrix.shape)
    if len(shape) == 3 and shape[1:] == (3, 3) and shape[0] not in (1, batch):
        raise ValueError(
            f"camera_matrix has batch {shape[0]} but the inputs have {batch} sample(s): give {forms} "
            "(one matrix for all samples, or one per sample)"
        )
    if not (shape == (3, 3) or (len(shape) == 3 and shape[1:] == (3, 3))):
        raise ValueError(f"camera_matrix must be {forms} for a batch of {batch}, got shape {shape}")
    if not camera_matrix.is_floating_point():
        # An int or bool matrix is refused, as estimate_normals refuses it (a bool K would become 0s and 1s).
        raise TypeError(
            f"camera_matrix must be a floating point tensor (intrinsics in pixels), got {camera_matrix.dtype}"
        )
    return camera_matrix.reshape(-1, 3, 3).expand(batch, 3, 3)


class SegmentationModel(nn.Module):
    """A zoo network with its input pipeline for one setup; created by :func:`zoo.create_model`.

    Args:
        net: a network following the zoo's contract (see :mod:`zoo.architectures`).
        setup: one of :data:`SETUPS`.
        streams: 1 or 2 (how the inputs are given to ``net``).
        sne: the surface normal estimator for ``sne-*`` setups (:class:`sne_kornia.normals.estimate.SNE`), else None.
        rgb_normalization: one of :data:`RGB_NORMALIZATIONS`.
        depth_scale: factor from metres to the network's depth input, finite and positive (default
            :data:`DEFAULT_DEPTH_SCALE`, the authors' millimetres / 65535).
        name: the registry name, for ``repr`` and error messages.

    Inputs (a batch dict with these keys, or keywords):
        - rgb: :math:`(B, 3, H, W)` float in [0, 1] (uint8 in [0, 255] is converted).
        - depth: :math:`(B, 1, H, W)` metres; 0 (and non-finite values) mark missing measurements.
        - camera_matrix: :math:`(B, 3, 3)`, :math:`(1, 3, 3)` or :math:`(3, 3)` floating-point intrinsics in
          pixels, for ``sne-*`` setups.

    Returns:
        logits :math:`(B, num\\_classes, H, W)` at the input size; a batch of 0 gives an empty
        :math:`(0, num\\_classes, H, W)` result without running the network.

    Example:
        >>> import zoo
        >>> model = zoo.create_model("roadseg", setup="rgbd", backbone="resnet18")
        >>> model(rgb=torch.rand(1, 3, 50, 70), depth=torch.rand(1, 1, 50, 70) * 40).shape
        torch.Size([1, 2, 50, 70])
    """

    def __init__(
        self,
        net: nn.Module,
        setup: str,
        *,
        streams: int,
        sne: nn.Module | None = None,
        rgb_normalization: str = "imagenet",
        depth_scale: float = DEFAULT_DEPTH_SCALE,
        name: str | None = None,
    ) -> None:
        super().__init__()
        self.setup = normalize_setup(setup)
        if rgb_normalization not in RGB_NORMALIZATIONS:
            raise ValueError(f"rgb_normalization must be one of {RGB_NORMALIZATIONS}, got {rgb_normalization!r}")
        if self.setup.startswith("sne") and sne is None:
            raise ValueError(f"setup {self.setup!r} needs an SNE module (sne=)")
        self.net = net
        self.sne = sne if self.setup.startswith("sne") else None
        self.streams = int(streams)
        self.name = name or type(net).__name__.lower()
        self.rgb_normalization = rgb_normalization
        self.depth_scale = _check_depth_scale(depth_scale)
        self.size_divisor = int(getattr(net, "size_divisor", 1) or 1)
        self.num_classes = getattr(net, "num_classes", None)
        # Normalisation constants move with .to(device) but are configuration, not weights: not in state_dict.
        self.register_buffer("rgb_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("rgb_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def needs(self) -> tuple[str, ...]:
        """The inputs the setup needs, e.g. ``("rgb", "depth", "camera_matrix")`` for ``sne-rgbd``."""
        return SETUP_NEEDS[self.setup]

    @property
    def min_train_batch(self) -> int:
        """The smallest batch the network trains on (2 where a batch norm follows global pooling, e.g.
        DeepLabv3+'s image pooling; the network's ``min_train_batch`` attribute, else 1)."""
        return int(getattr(self.net, "min_train_batch", 1) or 1)

    def extra_repr(self) -> str:
        return (
            f"name={self.name!r}, setup={self.setup!r}, streams={self.streams}, "
            f"rgb_normalization={self.rgb_normalization!r}, depth_scale={self.depth_scale:.6g}, "
            f"size_divisor={self.size_divisor}"
        )

    # -- inputs --------------------------------------------------------------------------------------------

    def _gather(self, batch: Mapping | None, rgb: Tensor | None, depth: Tensor | None, camera_matrix: Tensor | None):
        given = {"rgb": rgb, "depth": depth, "camera_matrix": camera_matrix}
        if batch is not None:
            if not isinstance(batch, Mapping):
                raise TypeError(f"batch must be a dict of tensors (rgb, depth, camera_matrix), got {type(batch)}")
            for key in given:
                if key in batch and batch[key] is not None:
                    if given[key] is not None:
                        raise ValueError(f"{key} given both in the batch dict and as a keyword")
                    given[key] = batch[key]
        for key in self.needs:
            if given[key] is None:
                raise ValueError(f"setup {self.setup!r} needs {key} (it takes {', '.join(self.needs)})")
        return given["rgb"], given["depth"], given["camera_matrix"]

    def _rgb(self, rgb: Tensor) -> Tensor:
        KORNIA_CHECK_SHAPE(rgb, ["B", "3", "H", "W"], "rgb must be (B, 3, H, W)")
        if not rgb.is_floating_point():
            rgb = rgb.float() / 255.0
        if self.rgb_normalization == "imagenet":
            rgb = (rgb - self.rgb_mean.to(rgb.dtype)) / self.rgb_std.to(rgb.dtype)
        return rgb

    def _depth(self, depth: Tensor) -> Tensor:
        KORNIA_CHECK_SHAPE(depth, ["B", "1", "H", "W"], "depth must be (B, 1, H, W) in metres")
        if not depth.is_floating_point():
            raise TypeError(f"depth must be a float tensor in metres, got dtype {depth.dtype}")
        return depth

    def _normals(self, depth: Tensor, camera_matrix: object) -> Tensor:
        given = camera_matrix
        camera_matrix = _check_camera_matrix(camera_matrix, depth.shape[0], depth.device)
        if depth.shape[0] == 0:  # nothing to estimate (and the SNE needs at least one sample)
            from sne_kornia.normals.checks import check_camera_matrix

            # ... but a matrix the SNE would refuse is refused here too, whatever the batch size
            given = torch.as_tensor(given).reshape(-1, 3, 3)
            if given.shape[0]:
                check_camera_matrix(given[:1], 1, depth.dtype)
            return depth.new_zeros(0, 3, *depth.shape[-2:])
        return normals_for_network(self.sne, depth, camera_matrix)

    def prepare_inputs(
        self,
        batch: Mapping | None = None,
        *,
        rgb: Tensor | None = None,
        depth: Tensor | None = None,
        camera_matrix: Tensor | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """``(x, aux)`` as the network sees them, before padding (useful to inspect a setup)."""
        rgb, depth, camera_matrix = self._gather(batch, rgb, depth, camera_matrix)
        parts: list[Tensor] = []
        if "rgb" in self.needs:
            parts.append(self._rgb(rgb))
        if "depth" in self.needs:
            depth = self._depth(depth)
            if self.sne is not None:
                parts.append(self._normals(depth, camera_matrix))
            else:
                valid = torch.isfinite(depth) & (depth > 0)
                parts.append(torch.where(valid, depth * self.depth_scale, torch.zeros_like(depth)))
        if len(parts) == 2 and parts[0].shape[-2:] != parts[1].shape[-2:]:
            raise ValueError(f"rgb is {tuple(parts[0].shape[-2:])} but depth is {tuple(parts[1].shape[-2:])}")
        if len(parts) == 2 and parts[0].shape[0] != parts[1].shape[0]:
            raise ValueError(f"rgb has batch {parts[0].shape[0]} but depth has batch {parts[1].shape[0]}")
        dtype = parts[0].dtype
        parts = [p.to(dtype) for p in parts]
        if len(parts) == 1:
            return parts[0], None
        if self.streams == 2 and self.setup not in CONCATENATED_SETUPS:
            return parts[0], parts[1]
        return torch.cat(parts, dim=1), None

    # -- forward -------------------------------------------------------------------------------------------

    def _layout(self) -> tuple[torch.dtype | None, torch.memory_format]:
        """The dtype and memory format of the network's first convolution, which its inputs should match."""
        weight = next((p for p in self.net.parameters() if p.ndim == 4), None)
        if weight is None:
            return None, torch.contiguous_format
        channels_last = weight.is_contiguous(memory_format=torch.channels_last) and not weight.is_contiguous()
        return weight.dtype, torch.channels_last if channels_last else torch.contiguous_format

    def _empty(self, x: Tensor, height: int, width: int) -> Tensor:
        """The ``(0, C, H, W)`` logits of an empty batch, attached to the graph so that a loss on them
        backpropagates (zero gradients) like any other batch's; in the network's dtype, as its logits would be."""
        dtype, _ = self._layout()
        out = x.new_zeros(0, self.num_classes, height, width, dtype=dtype if dtype is not None else x.dtype)
        param = next((p for p in self.net.parameters() if p.requires_grad), None)
        if param is not None and torch.is_grad_enabled():
            out = out + param.reshape(-1)[:1].sum().to(out.dtype) * 0
        return out

    def _one_value_error(self, exc: ValueError, x: Tensor, height: int, width: int) -> ValueError:
        d = self.size_divisor
        return ValueError(
            f"network {self.name!r} cannot train on a batch of {x.shape[0]} at {height}x{width} (padded to "
            f"{x.shape[-2]}x{x.shape[-1]}): a batch norm got one value per channel ({exc}). In train mode it needs "
            f"a batch of at least 2, or inputs larger than {d}x{d} (e.g. {d}x{2 * d}) so that its coarsest "
            f"features (1/{d}) keep more than one pixel; eval() takes any batch and size"
        )

    def forward(
        self,
        batch: Mapping | None = None,
        *,
        rgb: Tensor | None = None,
        depth: Tensor | None = None,
        camera_matrix: Tensor | None = None,
    ) -> Tensor:
        x, aux = self.prepare_inputs(batch, rgb=rgb, depth=depth, camera_matrix=camera_matrix)
        height, width = x.shape[-2:]
        if height == 0 or width == 0:
            raise ValueError(
                f"the inputs (rgb / depth) are {height}x{width} pixels: height and width must be at least 1"
            )
        if x.shape[0] == 0 and self.num_classes is not None:
            return self._empty(x, height, width)
        d = self.size_divisor
        pad_h, pad_w = (-height) % d, (-width) % d
        # Zeros on the bottom/right: the mean colour after normalisation, "no measurement" for depth/normals;
        # the top-left pixel grid (and so the encoders' strides) stays aligned with the image.
        dtype, fmt = self._layout()
        dtype = dtype if dtype is not None and dtype.is_floating_point else x.dtype
        x = F.pad(x.to(dtype), (0, pad_w, 0, pad_h)).contiguous(memory_format=fmt)
        try:
            if aux is not None:
                aux = F.pad(aux.to(dtype), (0, pad_w, 0, pad_h)).contiguous(memory_format=fmt)
                logits = self.net(x, aux)
            else:
                logits = self.net(x)
        except ValueError as exc:
            if _ONE_VALUE_BN not in str(exc):
                raise
            raise self._one_value_error(exc, x, height, width) from exc
        if logits.ndim != 4 or logits.shape[-2:] != x.shape[-2:]:
            raise RuntimeError(
                f"network {self.name!r} returned shape {tuple(logits.shape)} for input {tuple(x.shape)}; "
                "the zoo contract is (B, num_classes, H, W) at the input size"
            )
        return logits[..., :height, :width]

    # -- the engine's network hooks (contract in zoo.architectures) -----------------------------------------

    @property
    def has_auxiliary_loss(self) -> bool:
        """Whether the network adds a loss of its own (``net.auxiliary_loss``, e.g. GSCNN's boundary loss)."""
        return callable(getattr(self.net, "auxiliary_loss", None))

    def auxiliary_loss(self, logits: Tensor, batch: Mapping[str, Tensor]) -> Tensor | dict[str, Tensor]:
        """The network's extra loss for its last forward: ``net.auxiliary_loss(logits, batch)``, checked.

        Call it after ``forward`` on the same batch, in training. The network keeps what it needs of its last
        forward (at the padded size) and crops it to ``logits.shape[-2:]`` from the top-left: this model pads
        at the bottom and right only.

        Args:
            logits: :math:`(B, C, H, W)`, what :meth:`forward` returned (cropped to the input size).
            batch: at least ``"label"`` :math:`(B, H, W)` long (255 = ignore), and the batch's ``"rgb"``,
                ``"depth"``, ``"camera_matrix"``.

        Returns:
            a scalar tensor, or a dict of named scalar tensors (summed by the trainer, each name logged).

        Raises:
            TypeError: the network has no auxiliary loss (see :attr:`has_auxiliary_loss`), or it returned
                something other than a scalar or a dict of scalars.
            ValueError: ``batch`` has no ``"label"`` of the logits' batch and size.
        """
        hook = getattr(self.net, "auxiliary_loss", None)
        if not callable(hook):
            raise TypeError(f"network {self.name!r} has no auxiliary loss (check has_auxiliary_loss first)")
        KORNIA_CHECK_SHAPE(logits, ["B", "C", "H", "W"], "logits must be (B, C, H, W), as forward returns them")
        label = batch.get("label") if isinstance(batch, Mapping) else None
        if not isinstance(label, Tensor) or tuple(label.shape) != (logits.shape[0], *logits.shape[-2:]):
            got = tuple(label.shape) if isinstance(label, Tensor) else type(label).__name__
            raise ValueError(
                f"auxiliary_loss needs batch['label'] of shape {(logits.shape[0], *logits.shape[-2:])} "
                f"(B, H, W) like the logits, got {got}"
            )
        out = hook(logits, batch)
        terms = out if isinstance(out, Mapping) else {"": out}
        for key, value in terms.items():
            if not isinstance(value, Tensor) or value.numel() != 1:
                raise TypeError(
                    f"network {self.name!r}: auxiliary_loss must return a scalar tensor or a dict of "
                    f"them, got {key or 'value'} = {type(value).__name__} "
                    f"{tuple(value.shape) if isinstance(value, Tensor) else ''}"
                )
        return dict(out) if isinstance(out, Mapping) else out

    @property
    def has_fit_before_training(self) -> bool:
        """Whether the network fits parameters to the training labels before training (``net.fit_before_training``,
        e.g. DUpsampling's reconstruction matrix)."""
        return callable(getattr(self.net, "fit_before_training", None))

    def fit_before_training(self, loader_or_labels: Iterable) -> bool:
        """Let the network fit what it fits from the training labels; a no-op for networks without the hook.

        The trainer calls it once, before the first step of a new run (not on resume: what is fitted is a buffer
        and is in the checkpoint). Under DDP every rank calls it on its own shard: a network may combine the
        ranks' statistics itself (DUpsampling sums its moments over the ranks); otherwise DDP broadcasts rank 0's
        buffers to the others when it wraps the model (and, with ``broadcast_buffers``, at every forward), so
        rank 0's fit is the one every rank uses.

        Args:
            loader_or_labels: one pass over the training data: batches (dicts with ``"label"``, what the
                engine's loaders give) or label tensors, each :math:`(B, H, W)` integer with 255 = ignore. They
                reach the network padded, as its inputs are, at the bottom and right to multiples of
                ``size_divisor`` with 255, under ``torch.no_grad()``.

        Returns:
            whether the network fitted anything.

        Raises:
            ValueError: an item has no label, a label is not an integer ``(B, H, W)`` tensor, or there is none.
        """
        hook = getattr(self.net, "fit_before_training", None)
        if not callable(hook):
            return False
        seen = [0]
        with torch.no_grad():
            hook(self._padded_labels(loader_or_labels, seen))
        if not seen[0]:
            raise ValueError(f"fit_before_training of {self.name!r} got no labels (an empty loader?)")
        return True

    def _padded_labels(self, items: Iterable, seen: list[int]) -> Iterator[Tensor]:
        d = self.size_divisor
        for i, item in enumerate(items):
            label = item.get("label") if isinstance(item, Mapping) else item
            if (
                not isinstance(label, Tensor)
                or label.ndim != 3
                or label.is_floating_point()
                or label.dtype == torch.bool
            ):
                got = f"{label.dtype} {tuple(label.shape)}" if isinstance(label, Tensor) else type(label).__name__
                raise ValueError(
                    f"fit_before_training: item {i} must be a batch with 'label' or a label tensor, "
                    f"(B, H, W) integer with {IGNORE_INDEX} = ignore; got {got}"
                )
            seen[0] += 1
            pad_h, pad_w = (-label.shape[-2]) % d, (-label.shape[-1]) % d
            yield F.pad(label, (0, pad_w, 0, pad_h), value=IGNORE_INDEX) if pad_h or pad_w else label
