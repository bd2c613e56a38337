"""The weights store: a folder of entries, each a weights file and its card, written so that it is never torn.

Where: the ``root=`` argument, else the folder named by the environment variable ``SNE_KORNIA_REGISTRY``, else
``$XDG_CACHE_HOME/sne-kornia/models`` (``~/.cache/sne-kornia/models`` without ``XDG_CACHE_HOME``).

Layout: one folder per entry, ``ROOT/NAME/card.json`` (a :class:`zoo.hub.cards.ModelCard`) and
``ROOT/NAME/weights.safetensors`` (or ``weights.pt``, a torch file read with ``weights_only=True``).

Integrity: every write is staged in ``ROOT/.staging/``, checked (the file is read back, its tensors compared with
the card, and the model rebuilt from the card on the ``meta`` device and matched key by key) and only then moved
into place with ``os.rename`` while holding the lock on ``ROOT/.lock`` (:mod:`filelock`, on every platform);
readers hold it too, so none sees an entry mid-swap. So a failed or interrupted operation changes nothing, and
two processes writing at once never corrupt the store (one of two saves of the same name is refused). Reads
check the file size (truncation) and sha256, and that the weights file lies inside its entry's folder.

Failures: a write that fails (disk full, permissions, an I/O error) raises :class:`RegistryWriteError` naming the
file and the cause; Ctrl-C while writing raises :class:`RegistryInterrupted` (a ``KeyboardInterrupt``) saying what
state the registry is in; Ctrl-C is held back during the renames of a swap, so an entry is never half replaced.
What killed writes leave in ``.staging`` is swept at the next save or removal (:mod:`zoo.hub.staging` has the
rule: a live writer's folder is never touched). Listings skip an entry whose card cannot be read, with a
:class:`RegistryWarning` naming the file (:meth:`WeightsStore.scan` returns them).
"""

from __future__ import annotations

import contextlib
import difflib
import fnmatch
import os
import shutil
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import filelock
from torch import Tensor

from sne_kornia.io.files import fsync_dir
from zoo._weights import WeightsError, load_state_dict_file
from zoo.hub.cards import ModelCard, check_name, tensor_manifest
from zoo.hub.checks import WEIGHT_FORMATS, check_kind, checked_weights_file, compare_manifest, sha256_file
from zoo.hub.errors import ModelNotFoundError, RegistryError, RegistryInterrupted, RegistryWarning
from zoo.hub.rebuild import check_rebuild
from zoo.hub.staging import (
    WRITE_ERRORS,
    StagedFolder,
    cpu_tensors,
    deferred_interrupts,
    sweep,
    trash_folder,
    write_error,
    write_text,
    write_weights,
)

__all__ = ["CARD_FILE", "ENV_VAR", "WEIGHT_FORMATS", "WeightsStore", "check_kind", "default_root", "sha256_file"]

#: The environment variable naming the registry folder.
ENV_VAR = "SNE_KORNIA_REGISTRY"
CARD_FILE = "card.json"
_WEIGHT_FILES = {"safetensors": "weights.safetensors", "torch": "weights.pt"}
_STAGING = ".staging"
_LOCK = ".lock"


def default_root() -> Path:
    """The registry folder used when no ``root=`` is given (see the module docstring)."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "sne-kornia" / "models"


class WeightsStore:
    """The entries in one folder: names, cards, checked weights, and atomic writes and removals.

    Args:
        root: the registry folder; ``None`` gives :func:`default_root` (read when the object is made).
    """

    def __init__(self, root: str | os.PathLike | None = None) -> None:
        self.root = Path(root).expanduser() if root is not None else default_root()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r})"

    # -- locking and paths ---------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _lock(self, exclusive: bool) -> Iterator[None]:
        """Hold the lock on ``ROOT/.lock`` (a writer creates the file). A reader that cannot open it for writing
        (read-only storage) locks a read-only descriptor, and reads unlocked where there is no lock file and none
        can be made: nobody can be writing there."""
        if not exclusive and not self.root.is_dir():
            yield
            return
        if exclusive:
            try:
                self.root.mkdir(parents=True, exist_ok=True)
                handle = open(self.root / _LOCK, "a+")
            except OSError as exc:
                raise RegistryError(f"cannot write to the model registry at {self.root}: {exc}") from exc
        else:
            try:
                handle = open(self.root / _LOCK, "a+")
            except OSError:
                try:
                    handle = open(self.root / _LOCK)
                except OSError:
                    yield
                    return
        with handle:
            # filelock's lock is exclusive (one portable primitive), so readers also wait for one another.
            filelock.lock_descriptor(handle.fileno())
            try:
                yield
            finally:
                filelock.unlock_descriptor(handle.fileno())

    def _dir(self, name: str) -> Path:
        return self.root / check_name(name)

    def names(self, pattern: str = "*") -> list[str]:
        """Sorted entry names matching a shell-style ``pattern``."""
        if not self.root.is_dir():
            return []
        pattern = pattern.lower()
        return sorted(
            p.name
            for p in self.root.iterdir()
            if not p.name.startswith(".") and (p / CARD_FILE).is_file() and fnmatch.fnmatchcase(p.name, pattern)
        )

    def __contains__(self, name: str) -> bool:
        try:
            return (self._dir(name) / CARD_FILE).is_file()
        except ValueError:
            return False

    def _missing(self, name: str) -> ModelNotFoundError:
        names = self.names()
        close = difflib.get_close_matches(str(name).lower(), names, n=5, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        listing = (
            f" (it holds {len(names)} entr{'y' if len(names) == 1 else 'ies'}: see `sne-kornia zoo list`)"
            if names
            else " (it is empty)"
        )
        return ModelNotFoundError(f"no model {name!r} in the registry at {self.root}{listing}{hint}")

    # -- reading -------------------------------------------------------------------------------------------

    def card(self, name: str) -> ModelCard:
        """The card of entry ``name``.

        Raises:
            ModelNotFoundError: no such entry. RegistryError: its card is unreadable or invalid (named).
        """
        folder = self._dir(name)
        if not (folder / CARD_FILE).is_file():
            raise self._missing(name)
        try:
            card = ModelCard.load(folder / CARD_FILE)
        except WeightsError as exc:
            raise RegistryError(f"registry entry {folder.name!r}: {exc}") from exc
        if card.name != folder.name:
            raise RegistryError(f"registry entry {folder.name!r}: its card is named {card.name!r}")
        return card

    def scan(self, pattern: str = "*") -> tuple[list[ModelCard], dict[str, str]]:
        """The readable cards of the entries matching ``pattern``, and ``{name: why}`` for those whose card cannot
        be read (the reason names the card file): one damaged entry never hides the others."""
        cards, unreadable = [], {}
        for name in self.names(pattern):
            try:
                cards.append(self.card(name))
            except RegistryError as exc:
                unreadable[name] = str(exc)
        return cards, unreadable

    def cards(self, pattern: str = "*", *, unreadable: dict[str, str] | None = None) -> list[ModelCard]:
        """The readable cards of the entries matching ``pattern``. An entry whose card cannot be read is skipped:
        recorded in ``unreadable`` (``{name: why}``) if given, else warned about (:class:`RegistryWarning`)."""
        cards, bad = self.scan(pattern)
        if unreadable is not None:
            unreadable.update(bad)
        else:
            for name, why in bad.items():
                warnings.warn(_skipped(name, why), RegistryWarning, stacklevel=3)
        return cards

    def search(
        self,
        *,
        architecture: str | None = None,
        setup: str | None = None,
        dataset: str | None = None,
        backbone: str | None = None,
        kind: str | None = None,
        pattern: str = "*",
        unreadable: dict[str, str] | None = None,
    ) -> list[ModelCard]:
        """Cards matching every criterion given (case-insensitive; ``backbone`` also matches backbone entries);
        unreadable entries are skipped as :meth:`cards` does."""

        def same(a: Any, b: str | None) -> bool:
            return b is None or (a is not None and str(a).lower().replace("_", "-") == b.lower().replace("_", "-"))

        out = []
        for card in self.cards(pattern, unreadable=unreadable):
            arch_backbone = card.architecture if card.kind == "backbone" else card.backbone
            if (
                same(card.architecture, architecture)
                and same(card.setup, setup)
                and same(card.dataset, dataset)
                and same(arch_backbone, backbone)
                and same(card.kind, kind)
            ):
                out.append(card)
        return out

    def read(self, name: str, verify: bool = True) -> tuple[ModelCard, dict[str, Tensor], Path]:
        """``(card, state_dict, weights file)`` of entry ``name``: size (and sha256 when ``verify``) checked, and
        the tensors compared with the card's list."""
        with self._lock(exclusive=False):
            card = self.card(name)
            path = checked_weights_file(card, self._dir(name), verify)
            try:
                state = load_state_dict_file(path)
            except WeightsError as exc:
                raise RegistryError(f"registry entry {card.name!r}: {exc}") from exc
        compare_manifest(card, state, path)
        return card, state, path

    def weights_path(self, name: str, *, kind: str | None = None, verify: bool = True) -> Path:
        """The checked weights file of entry ``name`` (of ``kind`` if given): for networks that read files."""
        card, _, path = self.read(name, verify)
        check_kind(card, kind)
        return path

    def state_dict(self, name: str, *, kind: str | None = None, verify: bool = True) -> dict[str, Tensor]:
        """The weights of entry ``name``, checked against the card (and its sha256 when ``verify``)."""
        card, state, _ = self.read(name, verify)
        check_kind(card, kind)
        return state

    # -- writing -------------------------------------------------------------------------------------------

    def save_state_dict(
        self, state: Mapping[str, Tensor], card: ModelCard, *, overwrite: bool = False, format: str = "safetensors"
    ) -> ModelCard:
        """Store ``state`` under ``card.name`` (atomically; see the module docstring) and return the final card.

        Raises:
            RegistryError: the name exists (without ``overwrite``), or the weights do not fit the card.
            RegistryWriteError: the disk is full or the file system failed (nothing was changed).
            RegistryInterrupted: Ctrl-C while writing (nothing was changed) or during the swap (it completed).
        """
        if format not in WEIGHT_FORMATS:
            raise ValueError(f"format must be one of {WEIGHT_FORMATS}, got {format!r}")
        if not isinstance(state, Mapping) or not state or not all(isinstance(v, Tensor) for v in state.values()):
            raise ValueError(f"registry entry {card.name!r}: weights must be a non-empty state_dict of tensors")
        name = card.name
        if name in self and not overwrite:
            raise RegistryError(
                f"registry entry {name!r} already exists in {self.root}; pass overwrite=True "
                "(--overwrite) to replace it"
            )
        staging = self.root / _STAGING
        target = self._dir(name)
        what = f"cannot save registry entry {name!r} in {self.root}"
        staged = StagedFolder(staging, name)
        with self._lock(exclusive=True):
            sweep(staging, self.root)  # first: a killed save's leftovers may be what fills the disk
            # Under the lock: between making its .owner and locking it, a folder looks like a dead writer's to
            # another process's sweep (which always runs under this lock), and was deleted under a live save.
            try:
                staged.open()
            except OSError as exc:
                raise write_error(exc, what=what, target=staging, folder=self.root, needed=0) from exc
        trash = None
        try:
            try:
                written = self._stage(state, card, staged.path, format, target, what)
            except KeyboardInterrupt as exc:
                raise RegistryInterrupted(
                    f"interrupted while writing registry entry {name!r} in {self.root}; the registry was not changed"
                ) from exc
            done = RegistryInterrupted(
                f"interrupted after registry entry {name!r} was saved in {self.root} (the entry is complete)"
            )
            with self._lock(exclusive=True):
                staged.release()
                # Ctrl-C waits for both renames (raised as `done` after them), but not for the lock.
                with deferred_interrupts(after=done):
                    trash = self._swap(staged.path, target, overwrite, what)
        finally:
            staged.close()
            if trash is not None:
                shutil.rmtree(trash, ignore_errors=True)
        return written

    def _stage(
        self, state: Mapping[str, Tensor], card: ModelCard, work: Path, format: str, target: Path, what: str
    ) -> ModelCard:
        """Write the weights and the card into ``work`` and check them as a reader will see them."""
        weights_file = work / _WEIGHT_FILES[format]
        tensors = cpu_tensors(state)
        needed = sum(v.numel() * v.element_size() for v in tensors.values())
        writing = target / weights_file.name  # what the error names: where the file was going
        try:
            write_weights(tensors, weights_file, format)
            card = card.stamped(
                weights={
                    "file": weights_file.name,
                    "format": format,
                    "sha256": sha256_file(weights_file),
                    "bytes": weights_file.stat().st_size,
                    "tensors": tensor_manifest(state),
                },
                num_parameters=_count_parameters(state),
            )
            writing, needed = target / CARD_FILE, 0
            write_text(work / CARD_FILE, card.to_json())
            fsync_dir(work)
        except WRITE_ERRORS as exc:
            raise write_error(exc, what=what, target=writing, folder=work, needed=needed) from exc
        # Validate what was written, as a reader will see it, before it becomes visible.
        written = ModelCard.load(work / CARD_FILE)
        reread = load_state_dict_file(weights_file)
        compare_manifest(written, reread, weights_file)
        check_rebuild(written, reread, weights_file)
        return written

    def _swap(self, work: Path, target: Path, overwrite: bool, what: str) -> Path | None:
        """Move ``work`` into place as ``target`` (the caller holds the lock); the replaced entry's trash folder.
        A failed rename leaves the registry as it was (the old entry is put back)."""
        name = target.name
        trash = None
        if target.exists():
            if not overwrite:
                raise RegistryError(
                    f"registry entry {name!r} already exists in {self.root} (saved by another "
                    "process meanwhile); pass overwrite=True to replace it"
                )
            try:
                trash = trash_folder(self.root / _STAGING, name, "old")
                os.rename(target, trash / name)
            except OSError as exc:
                if trash is not None:
                    shutil.rmtree(trash, ignore_errors=True)  # empty: the entry did not move
                raise write_error(exc, what=what, target=target, folder=self.root, needed=0) from exc
        try:
            os.rename(work, target)
        except OSError as exc:
            if trash is not None:
                os.rename(trash / name, target)  # the old entry back: nothing changed
                shutil.rmtree(trash, ignore_errors=True)
            raise write_error(exc, what=what, target=target, folder=self.root, needed=0) from exc
        fsync_dir(self.root)
        return trash

    def remove(self, name: str) -> None:
        """Delete entry ``name`` (atomically: it is moved out under the lock, then deleted)."""
        key = check_name(name)
        with self._lock(exclusive=True):
            target = self.root / key
            if not (target / CARD_FILE).is_file() and not target.is_dir():
                raise self._missing(name)
            staging = self.root / _STAGING
            sweep(staging, self.root)
            with deferred_interrupts():
                trash = trash_folder(staging, key, "removed")
                os.rename(target, trash / key)
                fsync_dir(self.root)
        shutil.rmtree(trash, ignore_errors=True)


def _skipped(name: str, why: str) -> str:
    return f"skipping {why} (`sne-kornia zoo verify {name}` checks it, `sne-kornia zoo remove {name}` deletes it)"


# -- files -------------------------------------------------------------------------------------------------------


def _count_parameters(state: Mapping[str, Tensor]) -> int:
    stats = ("running_mean", "running_var", "num_batches_tracked")
    return int(sum(v.numel() for k, v in state.items() if not k.endswith(stats)))
