"""The integrity checks of the weights store: checksums, a weights file inside its entry and of the recorded size,
a card that lists exactly the tensors of its file, and an entry of the kind asked for."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path

from torch import Tensor

from zoo.hub.cards import ModelCard, tensor_manifest
from zoo.hub.errors import RegistryError

__all__ = ["WEIGHT_FORMATS", "check_kind", "checked_weights_file", "compare_manifest", "sha256_file"]

#: ``"safetensors"`` (default) or ``"torch"`` (``torch.save``; read back with ``weights_only=True``).
WEIGHT_FORMATS = ("safetensors", "torch")


def sha256_file(path: Path) -> str:
    """The hex sha256 of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def check_kind(card: ModelCard, kind: str | None) -> None:
    """Refuse a backbone entry where a whole model is wanted, and the reverse (``kind=None`` takes either)."""
    if kind is None or card.kind == kind:
        return
    if card.kind == "backbone":
        raise RegistryError(
            f"registry entry {card.name!r} holds {card.architecture} backbone weights, not a whole "
            "model: use it as create_model(..., backbone_weights=NAME)"
        )
    raise RegistryError(
        f"registry entry {card.name!r} is a whole {card.architecture} model, not backbone weights: "
        "use zoo.load(NAME) or create_model(..., weights=NAME)"
    )


def checked_weights_file(card: ModelCard, folder: Path, verify: bool) -> Path:
    """The weights file of the entry in ``folder``: named by its card, inside the folder (links out refused),
    of the recorded size, and of the recorded sha256 when ``verify``.

    Raises:
        RegistryError: naming the entry, the file and what is wrong.
    """
    info = card.weights
    what = f"registry entry {card.name!r}"
    if not info.get("file") or info.get("format") not in WEIGHT_FORMATS:
        raise RegistryError(f"{what}: its card does not describe a weights file (weights.file / weights.format)")
    path = folder / info["file"]
    if not path.is_file():
        raise RegistryError(f"{what}: weights file {path} is missing")
    # The card names a file in the folder (ModelCard checks the name); a link out of it is refused too.
    if path.resolve().parent != folder.resolve():
        raise RegistryError(
            f"{what}: weights file {path} resolves to {path.resolve()}, outside the entry's "
            f"folder {folder}: an entry's weights must lie in its own folder (re-import it)"
        )
    size = path.stat().st_size
    if "bytes" in info and size != int(info["bytes"]):
        state = "truncated" if size < int(info["bytes"]) else "larger than recorded"
        raise RegistryError(f"{what}: weights file {path} is {state}: {size} bytes, the card records {info['bytes']}")
    if verify:
        digest = sha256_file(path)
        if digest != info.get("sha256"):
            raise RegistryError(
                f"{what}: sha256 mismatch for {path}: file {digest}, card {info.get('sha256')} "
                "(the file was changed or damaged; re-import or remove the entry)"
            )
    return path


def compare_manifest(card: ModelCard, state: Mapping[str, Tensor], path: Path) -> None:
    expected = card.weights.get("tensors")
    what = f"registry entry {card.name!r}"
    if not isinstance(expected, Mapping):
        raise RegistryError(f"{what}: its card lists no tensors (weights.tensors)")
    actual = tensor_manifest(state)
    missing = sorted(set(expected) - set(actual))
    extra = sorted(set(actual) - set(expected))
    # a damaged card may hold anything in an entry (null, a number): that differs, it is no crash
    differ = [
        f"{k}: card {expected[k]}, file {actual[k]}"
        for k in sorted(set(expected) & set(actual))
        if not isinstance(expected[k], (list, tuple)) or list(expected[k]) != list(actual[k])
    ]
    problems = []
    if missing:
        problems.append(f"missing from the file: {', '.join(missing[:5])}" + (" ..." if len(missing) > 5 else ""))
    if extra:
        problems.append(f"not in the card: {', '.join(extra[:5])}" + (" ..." if len(extra) > 5 else ""))
    if differ:
        problems.append("dtype/shape differ: " + "; ".join(differ[:5]) + (" ..." if len(differ) > 5 else ""))
    if problems:
        raise RegistryError(f"{what}: the card does not match the weights in {path}: " + " | ".join(problems))
