"""Inference through ONNX Runtime: a zoo model exported once at a fixed input size, then run by ORT.

``sne-kornia predict --runtime onnx`` uses it; its logits match the eager model's to float tolerance (tested).
The SNE runs inside the exported graph, as it does in the eager model. Needs the optional ``onnx`` extra
(``pip install 'sne-kornia[onnx]'``: onnx and onnxruntime).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import Tensor, nn

__all__ = ["OnnxModel", "export_onnx"]

_INPUTS = ("rgb", "depth", "camera_matrix")


class _Positional(nn.Module):
    """A zoo model called with positional tensors (ONNX graphs take tensors, not a dict)."""

    def __init__(self, model: nn.Module, names: tuple[str, ...]) -> None:
        super().__init__()
        self.model, self.names = model, names

    def forward(self, *tensors: Tensor) -> Tensor:
        return self.model(dict(zip(self.names, tensors)))


def _needs(model: nn.Module) -> tuple[str, ...]:
    needs = tuple(getattr(model, "needs", _INPUTS))
    return tuple(k for k in _INPUTS if k in needs)


def export_onnx(model: nn.Module, path: str | os.PathLike, size: tuple[int, int], batch_size: int = 1) -> Path:
    """Export ``model`` (a :class:`zoo.SegmentationModel`) for ``(batch_size, ·, H, W)`` inputs to ``path``.

    The batch dimension is dynamic; ``H, W`` are fixed (the SNE's and the networks' shapes are traced at them).
    Inputs are named ``rgb`` ``(B, 3, H, W)``, ``depth`` ``(B, 1, H, W)``, ``camera_matrix`` ``(B, 3, 3)`` (those
    the setup needs); the output ``logits`` is ``(B, C, H, W)``.
    """
    h, w = size
    names = _needs(model)
    example = {
        "rgb": torch.rand(batch_size, 3, h, w),
        "depth": 5.0 + 10.0 * torch.rand(batch_size, 1, h, w),
        "camera_matrix": torch.tensor([[w, 0.0, w / 2], [0.0, w, h / 2], [0.0, 0.0, 1.0]]).expand(batch_size, 3, 3),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapped = _Positional(model.eval(), names).eval()
    with torch.no_grad():
        torch.onnx.export(
            wrapped,
            tuple(example[k].contiguous() for k in names),
            str(path),
            input_names=list(names),
            output_names=["logits"],
            dynamic_axes={**{k: {0: "batch"} for k in names}, "logits": {0: "batch"}},
            dynamo=False,
            opset_version=17,
        )
    return path


class OnnxModel:
    """An ONNX Runtime session with the zoo model's calling convention: ``model({"rgb": ..., ...}) -> logits``.

    Args:
        model: the eager model to export (its ``sne`` stays available for the normal images).
        path: where the ``.onnx`` file is written.
        size: the fixed input size ``(H, W)``.
        threads: ORT intra-op threads (default: torch's thread count, so both runtimes are compared alike).
    """

    def __init__(self, model: nn.Module, path: str | os.PathLike, size: tuple[int, int], threads: int | None = None):
        try:
            import onnxruntime as ort
        except ImportError as exc:
            raise ValueError("--runtime onnx needs onnxruntime (and onnx): pip install 'sne-kornia[onnx]'") from exc
        self.size = tuple(size)
        self.sne = getattr(model, "sne", None)
        self.path = export_onnx(model, path, self.size)
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(threads or torch.get_num_threads())
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        self.names = [i.name for i in self.session.get_inputs()]

    def to(self, *args, **kwargs) -> OnnxModel:  # the CPU execution provider: nothing moves
        return self

    def eval(self) -> OnnxModel:
        return self

    def __call__(self, batch: dict[str, Tensor]) -> Tensor:
        got = tuple(batch["rgb"].shape[-2:])
        if got != self.size:
            raise ValueError(f"the ONNX model was exported at {self.size[0]}x{self.size[1]}, got inputs of {got}")
        feeds = {k: batch[k].detach().float().cpu().contiguous().numpy() for k in self.names}
        return torch.from_numpy(self.session.run(["logits"], feeds)[0])
