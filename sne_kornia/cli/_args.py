"""Argument types shared by the sub-commands (not a sub-command itself: its name starts with ``_``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

__all__ = [
    "DefaultsHelp",
    "add_depth_saturated",
    "add_device",
    "add_model_kwargs",
    "add_model_source",
    "add_progress",
    "check_device",
    "hxw",
    "hxw_type",
    "json_object",
    "progress_on",
]


class DefaultsHelp(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's "(default: X)" after every option's help, unless the help already says what the default is
    (a ``None`` default is best said in words: "default: the run's") or the option is required."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.required or "default" in text.lower():
            return text
        return super()._get_help_string(action)


def hxw(text: str, *, what: str = "size", example: str = "375x1242", minimum: int = 1) -> tuple[int, int]:
    """``"375x1242"`` -> ``(375, 1242)``: an image size written height x width.

    Args:
        text: ``"HxW"`` (case-insensitive ``x``).
        what: the name in the error message (``"size"``, ``"--shape"``).
        example: a valid value for the error message.
        minimum: the smallest height and width accepted.

    Raises:
        ValueError: not two integers joined by ``x``, or a side below ``minimum``.

    Example:
        >>> hxw("375X1242")
        (375, 1242)
        >>> hxw("4x320", minimum=8)
        Traceback (most recent call last):
        ...
        ValueError: size must be at least 8x8, got '4x320'
    """
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"{what} must be HxW, e.g. {example}; got {text!r}") from None
    if h < minimum or w < minimum:
        raise ValueError(f"{what} must be at least {minimum}x{minimum}, got {text!r}")
    return h, w


def hxw_type(*, example: str = "375x1242", minimum: int = 1) -> Callable[[str], tuple[int, int]]:
    """:func:`hxw` as an argparse ``type=``: a bad value is reported by argparse with the reason.

    Example:
        >>> p = argparse.ArgumentParser()
        >>> _ = p.add_argument("--size", type=hxw_type(minimum=8))
        >>> p.parse_args(["--size", "64x96"]).size
        (64, 96)
    """

    def parse(text: str) -> tuple[int, int]:
        try:
            return hxw(text, example=example, minimum=minimum)
        except ValueError as exc:  # argparse shows an ArgumentTypeError's own message
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = "HxW"
    return parse


def json_object(text: str) -> dict[str, Any]:
    """``--model-kwargs '{"head": "official"}'`` -> a dict; anything but a JSON object is refused with the value.

    Example:
        >>> json_object('{"base_width": 8}')
        {'base_width': 8}
        >>> json_object("base_width=8")
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: must be a JSON object such as '{"base_width": 8}', got 'base_width=8'
    """
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object such as '{{\"base_width\": 8}}', got {text!r}")
    return value


json_object.__name__ = "JSON"


def add_model_source(p: argparse.ArgumentParser) -> None:
    """``--checkpoint CKPT | --weights NAME`` (one required): an engine checkpoint or run folder, or a registry
    name; the command reads ``args.checkpoint or args.weights`` (see :func:`sne_kornia.engine.build.load_model`)."""
    model = p.add_mutually_exclusive_group(required=True)
    model.add_argument(
        "--checkpoint",
        metavar="CKPT",
        help="best.pt / last.pt, a run folder, or a registry name (a path that exists wins; default: none)",
    )
    model.add_argument(
        "--weights", metavar="NAME", help="a model of the local registry (sne-kornia zoo list; default: none)"
    )


def add_model_kwargs(p: argparse.ArgumentParser) -> None:
    """``--model-kwargs JSON``: zoo.create_model keywords merged over the model's own."""
    p.add_argument(
        "--model-kwargs",
        type=json_object,
        default=None,
        metavar="JSON",
        help="zoo.create_model keywords merged over the checkpoint's or card's, e.g. '{\"head\": \"official\"}' "
        "(the weights must fit the network they describe; default: none)",
    )


def add_depth_saturated(p: argparse.ArgumentParser) -> None:
    """``--depth-saturated invalid|max``: how 16-bit depth PNGs read the code 65535 (``None``: the model's)."""
    from sne_kornia.cli._choices import DEPTH_SATURATED

    p.add_argument(
        "--depth-saturated",
        choices=DEPTH_SATURATED,
        default=None,
        help="how 16-bit depth PNGs (KITTI layout) read the code 65535: invalid (no depth) or max (65.535 m, the "
        "SNE-RoadSeg authors' reading) (default: what the model records: max for their imported weights, "
        "else invalid)",
    )


def add_device(p: argparse.ArgumentParser, default: str | None = None) -> None:
    """``--device``: checked when the command runs (:func:`check_device`), so the parser needs no torch."""
    shown = default or "CUDA when available, else cpu"
    p.add_argument("--device", default=default, help=f"torch device: cpu, cuda, cuda:1 (default: {shown})")


def add_progress(p: argparse.ArgumentParser) -> None:
    """``--no-progress``: no progress bar (there is none either when stderr is not a terminal)."""
    p.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="no progress bar (without a terminal on stderr there is none: plain lines instead, if any)",
    )


def progress_on(args: argparse.Namespace) -> bool:
    """Whether to draw a progress bar: ``--no-progress`` not given and stderr is a terminal (no escape codes in
    log files)."""
    return bool(getattr(args, "progress", True)) and sys.stderr.isatty()


def check_device(text: str | None) -> str | None:
    """The ``--device`` value if this machine has it; ``None`` stays ``None`` (the command's default).

    Raises:
        ValueError: not a torch device name, or a CUDA / MPS device this machine does not have (one line, with
            the value and what is available).
    """
    if text is None:
        return None
    import torch

    try:
        device = torch.device(text)
    except (RuntimeError, ValueError):
        raise ValueError(f"--device {text!r} is not a torch device; expected e.g. cpu, cuda, cuda:1") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            built = "this torch has no CUDA support" if torch.version.cuda is None else "no CUDA GPU is visible"
            raise ValueError(f"--device {text!r}: CUDA is not available on this machine ({built}); use --device cpu")
        if device.index is not None and device.index >= count:
            raise ValueError(f"--device {text!r}: this machine has {count} CUDA device(s) (cuda:0 to cuda:{count - 1})")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"--device {text!r}: MPS is not available on this machine; use --device cpu")
    return text
