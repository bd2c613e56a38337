"""The zoo's networks as ``sne-kornia zoo list`` shows them: setups, backbones (ordered by depth), default backbone
and parameter counts; not a sub-command (its name starts with ``_``).

Counting parameters builds every network (on the ``meta`` device: nothing is allocated), which needs each
network's module and torchvision and timm: seconds, on top of torch. So the table of the zoo's own networks is
kept in ``$XDG_CACHE_HOME/sne-kornia/zoo-networks.json`` (``~/.cache/...`` without ``XDG_CACHE_HOME``), keyed by
a fingerprint of what the numbers depend on: the size and modification time of every source file of the ``zoo``
package, and the versions of sne-kornia, torch, torchvision and timm. Any change there rebuilds it; a network
registered by the user (not one of the zoo's) is always described afresh; a cache that cannot be read or written
is rebuilt or skipped, never trusted.

The package also ships the table it was released with (``zoo/networks.json``, :func:`shipped_fingerprint`: the
*contents* of the zoo's sources and the library versions), so that even the first ``zoo list`` after an install
counts nothing when nothing differs; a test checks the shipped table against a fresh count, and
``python -m sne_kornia.cli._zoo_networks`` rewrites it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import secrets
from pathlib import Path
from typing import Any

__all__ = [
    "CACHE_FILE",
    "backbone_key",
    "cache_path",
    "compact_backbones",
    "fingerprint",
    "network_rows",
    "shipped_fingerprint",
    "write_shipped_table",
]

CACHE_FILE = "zoo-networks.json"
_CACHE_FORMAT = 1
# The setups whose parameter counts the table shows (single-stream, and the paper's SNE-RGBD fusion).
COUNTED_SETUPS = ("rgb", "sne-rgbd")


def backbone_key(name: str) -> tuple:
    """Sort key ordering backbones by family, then depth: resnet18 < resnet34 < resnet50 < resnet101 < resnet152
    (digits compare as numbers); free-form entries such as ``"<any timm model name>"`` come last.

    Example:
        >>> sorted(["resnet101", "resnet18", "<any timm model name>", "resnet50"], key=backbone_key)
        ['resnet18', 'resnet50', 'resnet101', '<any timm model name>']
    """
    parts = re.split(r"(\d+)", name.lower())
    return (name.startswith("<"), tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in parts if p))


def compact_backbones(names: list[str]) -> str:
    """Backbones in depth order, a family's depths joined: ``"resnet18/34/50/101/152, <any timm model name>"``.

    Example:
        >>> compact_backbones(["resnet50", "resnet18", "vgg16_bn", "densenet121", "densenet_tiny"])
        'densenet121, densenet_tiny, resnet18/50, vgg16_bn'
    """
    groups: list[list[str]] = []  # [family, depth, depth...] or [name]
    for name in sorted(names, key=backbone_key):
        m = re.fullmatch(r"([a-z_]*[a-z])(\d+)", name)
        if m and groups and len(groups[-1]) > 1 and groups[-1][0] == m.group(1):
            groups[-1].append(m.group(2))
        elif m:
            groups.append([m.group(1), m.group(2)])
        else:
            groups.append([name])
    return ", ".join(g[0] + "/".join(g[1:]) if len(g) > 1 else g[0] for g in groups)


def cache_path() -> Path:
    """Where the table of the zoo's networks is kept (see the module docstring)."""
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "sne-kornia" / CACHE_FILE


def fingerprint() -> dict[str, Any]:
    """What the cached table depends on: the zoo's source files (size, mtime) and the library versions."""
    import zoo

    folder = Path(zoo.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*.py")):
        st = path.stat()
        digest.update(f"{path.relative_to(folder).as_posix()}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return {"format": _CACHE_FORMAT, "zoo": str(folder), "sources": digest.hexdigest(), "versions": _versions()}


def _versions() -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    from sne_kornia import __version__

    versions = {"sne_kornia": __version__}
    for dist in ("torch", "torchvision", "timm"):
        try:
            versions[dist] = version(dist)
        except PackageNotFoundError:
            versions[dist] = None
    return versions


def shipped_fingerprint() -> dict[str, Any]:
    """What the shipped table depends on: the zoo's source files by content (mtimes differ between checkouts)
    and the library versions."""
    import zoo

    folder = Path(zoo.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*.py")):
        digest.update(path.relative_to(folder).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return {"format": _CACHE_FORMAT, "sources": digest.hexdigest(), "versions": _versions()}


def _shipped_path() -> Path:
    import zoo

    return Path(zoo.__file__).resolve().parent / "networks.json"


def write_shipped_table() -> Path:
    """Count every zoo network afresh and write ``zoo/networks.json`` (for releases; a test keeps it current)."""
    from zoo.architectures import _BUILTIN_MODULES

    path = _shipped_path()
    rows = {n: describe_network(n) for n in sorted(_BUILTIN_MODULES)}
    path.write_text(json.dumps({"fingerprint": shipped_fingerprint(), "networks": rows}, indent=1) + "\n")
    return path


def describe_network(name: str) -> dict[str, Any]:
    """One row: :func:`zoo.describe` (backbones in depth order) and the parameter counts of
    :data:`COUNTED_SETUPS` with the default backbone, counted on the ``meta`` device (``None`` for a setup the
    network does not take)."""
    import zoo
    from zoo.hub.rebuild import quiet_meta

    info = zoo.describe(name)
    info["backbones"] = sorted(info["backbones"], key=backbone_key)
    params: dict[str, int | None] = {}
    for setup in COUNTED_SETUPS:
        if setup not in info["setups"]:
            params[setup] = None
            continue
        with quiet_meta():
            params[setup] = zoo.count_parameters(zoo.create_model(name, setup=setup))
    return {**info, "parameters": params}


def _read_cache(path: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("fingerprint") != key or not isinstance(data.get("networks"), dict):
        return None
    return data["networks"]


def _write_cache(path: Path, key: dict[str, Any], rows: dict[str, Any]) -> None:
    """Write the table atomically (a reader never sees half of it; the file gets the user's umask, unlike
    ``mkstemp``'s 0600); a cache that cannot be written is skipped."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "x") as f:
            json.dump({"fingerprint": key, "networks": rows}, f, indent=1)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()


def network_rows(*, use_cache: bool = True) -> list[dict[str, Any]]:
    """Every registered network, described by :func:`describe_network`, the zoo's own from the cache when it
    is current (see the module docstring)."""
    import zoo
    from zoo.architectures import _BUILTIN_MODULES  # the zoo's own networks: their sources are fingerprinted

    names = zoo.list_models()
    own = [n for n in names if n in _BUILTIN_MODULES]
    cached: dict[str, Any] | None = None
    if use_cache:
        path, key = cache_path(), fingerprint()
        cached = _read_cache(path, key)
        if cached is None or set(cached) != set(own):
            shipped = _read_cache(_shipped_path(), shipped_fingerprint())
            if shipped is not None and set(shipped) == set(own):
                cached = shipped
            else:
                cached = {n: describe_network(n) for n in own}
            _write_cache(path, key, cached)
    rows = []
    for name in names:
        rows.append(cached[name] if cached is not None and name in cached else describe_network(name))
    return rows


if __name__ == "__main__":
    print(f"wrote {write_shipped_table()}")
