"""Crash-safe checkpoints: written to a temporary file in the same folder, fsync'ed, then ``os.replace``'d.

``os.replace`` is atomic on POSIX and Windows within one file system, so a reader sees either the previous
complete checkpoint or the new complete one, never a torn file, whatever happens mid-write.

Three guarantees on top of that (issue #10):

- a checkpoint is written only when every floating tensor in it (weights, buffers, optimiser state) is finite,
  and a checkpoint whose tensors are not finite is refused when it is read (:func:`check_finite_state`), so a
  step that broke the weights never becomes "the last good checkpoint";
- a failed write (full disk, read-only folder, I/O error) is one :class:`CheckpointWriteError` naming the file
  and the cause, the file already there is left as it was, and no temporary file stays;
- the temporary file of a write that was killed (``kill -9``, a power cut) is removed by
  :func:`sweep_stale_temporaries` when the run folder is used again. A write holds a lock on its temporary file
  (where the platform has ``fcntl``), so a live write in another process is never swept.
"""

from __future__ import annotations

import errno as errno_codes
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from sne_kornia.io.files import fsync_dir

try:  # POSIX: lock a temporary file while it is written (see sweep_stale_temporaries)
    import fcntl
except ImportError:  # Windows: an open file cannot be deleted, which protects a live write the same way
    fcntl = None

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "CheckpointWriteError",
    "NonFiniteCheckpointError",
    "atomic_save",
    "check_finite_state",
    "first_non_finite",
    "load_checkpoint",
    "sweep_stale_temporaries",
]

CHECKPOINT_FORMAT = "sne-kornia-checkpoint/1"

#: The name :func:`atomic_save` gives its temporary file: ``.{target}.{mkstemp's random part}.tmp``.
TEMPORARY_NAME = re.compile(r"^\.(?P<target>.+)\.[A-Za-z0-9_]{6,}\.tmp$")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, or not an sne-kornia training checkpoint."""


class NonFiniteCheckpointError(CheckpointError):
    """A checkpoint holds NaN or infinite values (broken weights): it is neither written nor used."""


class CheckpointWriteError(CheckpointError, OSError):
    """Writing a checkpoint failed (full disk, permissions, an I/O error). The message names the file and the
    cause; the file already there is unchanged. Both ``except OSError`` and ``except CheckpointError`` catch it;
    ``errno`` is the operating system's error number where one is known (``errno.ENOSPC`` for a full disk)."""

    def __init__(self, message: str, *, errno: int | None = None, filename: str | None = None) -> None:
        super().__init__(message)
        self.errno = errno
        self.filename = filename

    def __str__(self) -> str:  # OSError would print its "[Errno ...]" form
        return str(self.args[0]) if self.args else ""


# -- finite weights -------------------------------------------------------------------------------------------


def _tensors(obj: Any, where: str) -> Iterator[tuple[str, Tensor]]:
    """Every tensor in nested mappings / lists / tuples, with its place (``model/body.0.weight``)."""
    if isinstance(obj, Tensor):
        yield where, obj
    elif isinstance(obj, Mapping):
        for key, value in obj.items():
            yield from _tensors(value, f"{where}/{key}" if where else str(key))
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            yield from _tensors(value, f"{where}/{i}" if where else str(i))


def first_non_finite(state: Any) -> tuple[str, Tensor] | None:
    """The first floating (or complex) tensor of ``state`` holding a NaN or an infinity, or ``None``.

    Args:
        state: a tensor, or mappings / lists / tuples of them (a checkpoint dict, a ``state_dict``).

    Returns:
        ``(place, tensor)``: the place is the path of keys, e.g. ``"model/body.0.weight"`` or
        ``"optimizer/state/0/momentum_buffer"``.
    """
    for where, t in _tensors(state, ""):
        if (t.is_floating_point() or t.is_complex()) and not bool(torch.isfinite(t).all()):
            return where, t
    return None


def _describe(where: str, t: Tensor) -> str:
    bad = ~torch.isfinite(t.detach())
    nan = int(torch.isnan(t.detach()).sum())
    return f"{where!r} has {int(bad.sum())} non-finite values of {t.numel()} ({nan} NaN)"


def check_finite_state(state: Any, path: str | os.PathLike, *, action: str = "use") -> None:
    """Refuse a checkpoint (or ``state_dict``) whose floating tensors are not all finite.

    Args:
        state: what is written or was read (see :func:`first_non_finite`).
        path: the checkpoint file, named in the message.
        action: ``"write"`` (the message says the file was left as it was) or ``"use"`` (it was read).

    Raises:
        NonFiniteCheckpointError: naming ``path`` and the first non-finite tensor.
    """
    if action not in ("write", "use"):
        raise ValueError(f"action must be 'write' or 'use', got {action!r}")
    found = first_non_finite(state)
    if found is None:
        return
    what = _describe(*found)
    if action == "write":
        held = _held_epoch(Path(path))
        kept = f"; {path} was left as it was" + (f" (it holds epoch {held})" if held is not None else "")
        if not Path(path).is_file():
            kept = f"; {path} was not written"
        raise NonFiniteCheckpointError(
            f"refusing to write checkpoint {path}: the weights are not finite ({what}){kept}. "
            "The training diverged: try a lower --lr, --amp off, or check the data."
        )
    raise NonFiniteCheckpointError(
        f"checkpoint {path} holds non-finite weights ({what}): it cannot be evaluated, used for prediction or "
        "resumed; use an earlier checkpoint (the run's best.pt, or a run trained with a lower --lr)"
    )


def _held_epoch(path: Path) -> int | None:
    """The epoch of the checkpoint already at ``path`` (memory-mapped, so cheap), or ``None``."""
    try:
        held = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        return int(held["epoch"])
    except Exception:  # not there, not a checkpoint, no epoch: the message just does not say
        return None


# -- writing --------------------------------------------------------------------------------------------------


def _cause(exc: BaseException) -> tuple[str, int | None]:
    """A short reason for a failed write and its errno where known (torch's writer wraps the OSError)."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError) and (seen.errno is not None or seen.strerror):
            return (seen.strerror or str(seen)).rstrip("."), seen.errno
        seen = seen.__cause__ or seen.__context__
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    first = re.sub(r"^\[enforce fail at [^\]]*\]\s*\.?\s*", "", first)  # torch's C++ source location
    return (f"torch's writer failed: {first}" if first else type(exc).__name__), None


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def _nbytes(obj: Any) -> int:
    return sum(t.numel() * t.element_size() for _, t in _tensors(obj, ""))


def _write_error(exc: BaseException, path: Path, obj: Any) -> CheckpointWriteError:
    cause, code = _cause(exc)
    needed = _nbytes(obj)
    try:
        free: int | None = shutil.disk_usage(path.parent if path.parent.exists() else Path.cwd()).free
    except OSError:
        free = None
    full = code == errno_codes.ENOSPC or (free is not None and free < needed)
    if full and "space" not in cause.lower():
        cause = f"no space left on device ({cause})"
    space = f"; {_size(free)} free there, about {_size(needed)} needed" if full and free is not None else ""
    kept = f"{path} was left as it was" if path.is_file() else f"{path} was not written"
    return CheckpointWriteError(
        f"cannot write checkpoint {path}: {cause}{space}; {kept}",
        errno=errno_codes.ENOSPC if full else code,
        filename=str(path),
    )


def _umask() -> int:
    mask = os.umask(0o022)  # read by setting: there is no getter
    os.umask(mask)
    return mask


def atomic_save(obj: Any, path: str | os.PathLike, *, check_finite: bool = True) -> Path:
    """``torch.save(obj)`` to ``path`` atomically; on any failure ``path`` is untouched and no temp file stays.

    Args:
        obj: what to save (a checkpoint dict; any object ``torch.save`` takes).
        path: the file; its folder is created if needed.
        check_finite: refuse an ``obj`` holding a NaN or an infinity in a floating tensor (before writing).

    Raises:
        NonFiniteCheckpointError: ``check_finite`` and a non-finite tensor (named). CheckpointWriteError: the
            folder or the file could not be written (named, with the cause: full disk, permissions...).

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> atomic_save({"x": torch.ones(2)}, d / "a.pt").name
        'a.pt'
        >>> sorted(p.name for p in d.iterdir())
        ['a.pt']
    """
    path = Path(path)
    if check_finite:
        check_finite_state(obj, path, action="write")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise _write_error(exc, path, obj) from exc
    try:
        with os.fdopen(fd, "wb") as f:
            # mkstemp makes the file 0600; a checkpoint is an output like the others: the umask's permissions
            os.chmod(tmp, 0o666 & ~_umask())
            if fcntl is not None:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
            if fcntl is not None:  # renamed while still locked: a sweeper never sees it finished but unlocked
                os.replace(tmp, path)
        if fcntl is None:  # Windows cannot rename an open file
            os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, (OSError, RuntimeError)):  # torch's writer raises RuntimeError for a failed write
            raise _write_error(exc, path, obj) from exc
        raise
    fsync_dir(path.parent)
    return path


def sweep_stale_temporaries(run_dir: str | os.PathLike, *, min_age_s: float = 1.0) -> list[Path]:
    """Delete the temporary files killed writes of :func:`atomic_save` left in ``run_dir`` (``.last.pt.*.tmp``).

    A temporary file that a live write holds (locked, or too new to have been locked yet) is kept.

    Args:
        run_dir: the folder (not searched recursively); a missing folder has nothing to sweep.
        min_age_s: keep temporaries modified less than this many seconds ago.

    Returns:
        the files deleted.
    """
    folder = Path(run_dir)
    if not folder.is_dir():
        return []
    removed: list[Path] = []
    now = time.time()
    for item in sorted(folder.iterdir()):
        if not TEMPORARY_NAME.match(item.name) or not item.is_file() or item.is_symlink():
            continue
        try:
            if now - item.stat().st_mtime < min_age_s:
                continue
            with open(item, "rb+") as f:
                if fcntl is not None:
                    try:
                        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except OSError:  # a live write holds it
                        continue
                os.unlink(item)  # Windows: fails while another process has it open, which keeps a live write
            removed.append(item)
        except OSError:
            continue
    return removed


# -- reading --------------------------------------------------------------------------------------------------


def load_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device = "cpu", *, check_finite: bool = True
) -> dict[str, Any]:
    """Read a training checkpoint written by the engine (tensors and plain Python only: ``weights_only``).

    Args:
        path: a ``.pt`` file, or a run folder holding ``best.pt``.
        map_location: where the tensors are put.
        check_finite: refuse a checkpoint whose tensors hold NaN or infinities (see :func:`check_finite_state`);
            every engine path that evaluates, predicts with or resumes a checkpoint reads it with the check.

    Raises:
        CheckpointError: the file is missing, corrupt, or not an engine checkpoint.
        NonFiniteCheckpointError: ``check_finite`` and a tensor with NaN or infinity (named, with the file).
    """
    path = Path(path)
    if path.is_dir():
        for candidate in (path / "best.pt", path / "checkpoints" / "best.pt"):
            if candidate.is_file():
                path = candidate
                break
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path} (give a .pt file or a run folder holding best.pt)")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for a truncated or foreign file
        raise CheckpointError(f"cannot read checkpoint {path}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is not an sne-kornia training checkpoint (expected format {CHECKPOINT_FORMAT!r}); "
            "for plain weights use zoo.create_model(..., weights=PATH)"
        )
    if check_finite:
        check_finite_state(ckpt, path)
    ckpt["path"] = str(path)
    return ckpt
