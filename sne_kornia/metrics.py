"""The freespace metrics of SNE-RoadSeg (Fan et al., ECCV 2020), computed from one confusion matrix.

The paper scores a whole test set at once: the pixels of every image are pooled into one confusion matrix (the
ignore label excluded) and, with freespace (road) as the positive class,

- accuracy  ``Acc = (TP + TN) / (TP + TN + FP + FN)``
- precision ``Pre = TP / (TP + FP)``
- recall    ``Rec = TP / (TP + FN)``
- F-score   ``F = 2 Pre Rec / (Pre + Rec)``
- IoU       ``IoU = TP / (TP + FP + FN)``

Zero divisions are defined, never NaN: a ratio whose denominator is zero is 0.0 (e.g. a model that predicts no
freespace has precision 0; an empty matrix scores 0 everywhere). This keeps early stopping and tables
well-defined on degenerate validation sets.
"""

from __future__ import annotations

import torch
from kornia.core.check import KORNIA_CHECK_SHAPE
from torch import Tensor

from sne_kornia.labels import IGNORE_INDEX

__all__ = ["IGNORE_INDEX", "METRIC_NAMES", "ConfusionMatrix", "confusion_matrix", "freespace_metrics"]

#: The paper's five metrics, in the order of its tables.
METRIC_NAMES: tuple[str, ...] = ("accuracy", "precision", "recall", "fscore", "iou")


def confusion_matrix(pred: Tensor, target: Tensor, num_classes: int = 2, ignore_index: int = IGNORE_INDEX) -> Tensor:
    """Count (true class, predicted class) pairs over all valid pixels.

    Args:
        pred: predicted class indices ``(B, H, W)`` (or any shape equal to ``target``'s), or logits
            ``(B, C, H, W)``, which are arg-maxed over ``C``. Indices must lie in ``[0, C)``; a pixel predicted
            as ``ignore_index`` (a prediction that abstains, e.g. where the input had no depth) is not counted,
            like an ignored label.
        target: true class indices ``(B, H, W)`` (an integer or bool tensor); pixels equal to ``ignore_index``
            are not counted, and what ``pred`` holds there is not looked at.
        num_classes: number of classes ``C``.
        ignore_index: the label value that is excluded.

    Returns:
        ``(C, C)`` int64 matrix on ``target``'s device; rows are true classes, columns predicted classes.

    Raises:
        ValueError: shapes that do not match; logits with NaN or inf; a counted pixel whose prediction or label
            is outside ``[0, C)`` (the message lists the values), which would otherwise land in a wrong cell.
        TypeError: a floating-point ``target`` (``long()`` would truncate 0.7 to 0 silently).

    Example:
        >>> pred = torch.tensor([[[1, 1, 0, 0]]])
        >>> target = torch.tensor([[[1, 0, 0, 255]]])
        >>> confusion_matrix(pred, target)
        tensor([[1, 1],
                [0, 1]])
    """
    if pred.is_floating_point():
        KORNIA_CHECK_SHAPE(pred, ["B", "C", "H", "W"])
        if pred.shape[1] != num_classes:
            raise ValueError(
                f"confusion_matrix: logits have {pred.shape[1]} channels, expected num_classes={num_classes}"
            )
        if not bool(torch.isfinite(pred).all()):
            raise ValueError("confusion_matrix: logits hold NaN or inf; they would be arg-maxed to an arbitrary class")
        pred = pred.argmax(1)
    if pred.shape != target.shape:
        raise ValueError(
            f"confusion_matrix: pred shape {tuple(pred.shape)} does not match target shape {tuple(target.shape)}"
        )
    if target.is_floating_point() or target.is_complex():
        raise TypeError(f"confusion_matrix: target must hold integer class indices, got {target.dtype}")
    if pred.is_complex():
        raise TypeError(f"confusion_matrix: pred must be class indices or real logits, got {pred.dtype}")
    target = target.long()
    pred = pred.long()
    labelled = target != ignore_index
    counted = labelled & (pred != ignore_index)
    for name, values in (("target", target[labelled]), ("pred", pred[counted])):
        bad = (values < 0) | (values >= num_classes)
        if bool(bad.any()):
            raise ValueError(
                f"confusion_matrix: {name} holds values outside [0, {num_classes}) other than "
                f"ignore_index={ignore_index}: {values[bad].unique()[:8].tolist()}"
            )
    t, p = target[counted], pred[counted]
    return torch.bincount(t * num_classes + p, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den > 0 else 0.0


def freespace_metrics(matrix: Tensor, positive: int = 1) -> dict[str, float]:
    """The paper's five metrics from a confusion matrix, ``positive`` (freespace) against all other classes.

    Args:
        matrix: ``(C, C)`` counts, rows true, columns predicted (as :func:`confusion_matrix`).
        positive: the index of the freespace class.

    Returns:
        ``{"accuracy", "precision", "recall", "fscore", "iou"}`` as Python floats in [0, 1] (0.0 where a
        denominator is zero), plus the raw counts ``"tp", "fp", "fn", "tn"`` as ints.

    Example:
        >>> m = freespace_metrics(torch.tensor([[6, 2], [1, 3]]))
        >>> round(m["precision"], 4), round(m["recall"], 4), round(m["iou"], 4)
        (0.6, 0.75, 0.5)
    """
    KORNIA_CHECK_SHAPE(matrix, ["C", "C"])
    if matrix.shape[0] != matrix.shape[1] or not 0 <= positive < matrix.shape[0]:
        raise ValueError(
            f"freespace_metrics: matrix must be square (C, C) with 0 <= positive < C, got shape "
            f"{tuple(matrix.shape)} and positive={positive}"
        )
    m = matrix.detach().to("cpu", torch.float64)
    tp = m[positive, positive].item()
    fp = m[:, positive].sum().item() - tp
    fn = m[positive, :].sum().item() - tp
    tn = m.sum().item() - tp - fp - fn
    precision = _ratio(tp, tp + fp)
    recall = _ratio(tp, tp + fn)
    return {
        "accuracy": _ratio(tp + tn, tp + tn + fp + fn),
        "precision": precision,
        "recall": recall,
        "fscore": _ratio(2 * precision * recall, precision + recall),
        "iou": _ratio(tp, tp + fp + fn),
        "tp": int(tp),
        "fp": int(fp),
        "fn": int(fn),
        "tn": int(tn),
    }


class ConfusionMatrix:
    """Accumulates a confusion matrix over batches, on the device of the data, and across processes.

    Args:
        num_classes: number of classes.
        ignore_index: label value excluded from the counts.
        positive: the freespace class for :meth:`compute`.
        device: where the counts live (moved to the data's device on the first update if not given).

    Example:
        >>> cm = ConfusionMatrix()
        >>> logits = torch.tensor([[[[0.0, 1.0]], [[1.0, 0.0]]]])  # (1, 2, 1, 2): predicts [1, 0]
        >>> cm.update(logits, torch.tensor([[[1, 1]]]))
        >>> cm.compute()["recall"]
        0.5
    """

    def __init__(
        self,
        num_classes: int = 2,
        ignore_index: int = IGNORE_INDEX,
        positive: int = 1,
        device: torch.device | str | None = None,
    ) -> None:
        if num_classes < 2:
            raise ValueError(f"ConfusionMatrix: num_classes must be >= 2, got {num_classes}")
        if not 0 <= positive < num_classes:
            raise ValueError(f"ConfusionMatrix: positive must be in [0, {num_classes}), got {positive}")
        self.num_classes = num_classes
        self.ignore_index = ignore_index
        self.positive = positive
        self.matrix = torch.zeros(num_classes, num_classes, dtype=torch.int64, device=device)

    def reset(self) -> None:
        self.matrix.zero_()

    @torch.no_grad()
    def update(self, pred: Tensor, target: Tensor) -> None:
        """Add a batch: ``pred`` is logits ``(B, C, H, W)`` or class indices shaped like ``target`` ``(B, H, W)``."""
        counts = confusion_matrix(pred, target, self.num_classes, self.ignore_index)
        if self.matrix.device != counts.device:
            self.matrix = self.matrix.to(counts.device)
        self.matrix += counts

    def reduce_(self) -> ConfusionMatrix:
        """Sum the counts of all processes in place (a no-op unless ``torch.distributed`` is initialised)."""
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            dist.all_reduce(self.matrix, op=dist.ReduceOp.SUM)
        return self

    def compute(self) -> dict[str, float]:
        """The paper's five metrics (and the raw counts) of everything accumulated so far."""
        return freespace_metrics(self.matrix, self.positive)

    def state_dict(self) -> dict[str, Tensor]:
        return {"matrix": self.matrix.detach().cpu().clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        matrix = state["matrix"]
        if tuple(matrix.shape) != (self.num_classes, self.num_classes):
            raise ValueError(
                f"ConfusionMatrix: state matrix {tuple(matrix.shape)} does not fit {self.num_classes} classes"
            )
        self.matrix = matrix.to(self.matrix.device, torch.int64).clone()
