"""Packages that load their names on first use (PEP 562): ``import sne_kornia.kitti`` costs nothing until a name
is asked for, so that the NumPy-only modules below such a package (the generator's, the ground truth's) import
without torch."""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Mapping
from typing import Any


def lazy_names(package: str, names: Mapping[str, str], namespace: dict[str, Any]) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for ``package``: ``names`` maps an attribute to the module that defines it (loaded
    and kept in ``namespace`` on first use); any other attribute that is a submodule is imported, as an eagerly
    loading package would have it; the rest is an ``AttributeError`` naming the package."""

    def __getattr__(name: str) -> Any:
        if name in names:
            value = getattr(importlib.import_module(names[name]), name)
            namespace[name] = value  # later lookups skip __getattr__
            return value
        if not name.startswith("__") and importlib.util.find_spec(f"{package}.{name}") is not None:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(namespace.get("__all__", ())))

    return __getattr__, __dir__
