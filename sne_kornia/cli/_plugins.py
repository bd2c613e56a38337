"""Networks from outside the package: ``--import MODULE`` and the entry-point group ``sne_kornia.models``.

A third-party package registers its networks by declaring, in its ``pyproject.toml``::

    [project.entry-points."sne_kornia.models"]
    mynet = "my_package.nets"          # a module whose import calls zoo.register_model
    # or: mynet = "my_package.nets:register"   (a function, called with no arguments)

The command line loads every entry point of the group, then each ``--import`` module, before the command runs, so
``sne-kornia train --arch mynet`` finds the network. An entry point that fails to load is reported on stderr and
skipped (one broken package does not stop the others); a ``--import`` that fails is an error (it was asked for).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterable

__all__ = ["ENTRY_POINT_GROUP", "PluginError", "load_entry_points", "load_plugins"]

ENTRY_POINT_GROUP = "sne_kornia.models"


class PluginError(ImportError):
    """A module given with ``--import`` could not be imported (the message names it and the cause)."""


def load_entry_points(group: str = ENTRY_POINT_GROUP) -> list[str]:
    """Load the entry points of ``group``; the names loaded, in order. Failures are warned about on stderr.

    A loaded object that is a function is called with no arguments (a ``register()`` hook); a module is only
    imported (its import registers the networks).
    """
    from importlib.metadata import entry_points

    loaded = []
    for ep in sorted(entry_points(group=group), key=lambda e: e.name):
        try:
            obj = ep.load()
            if callable(obj) and not isinstance(obj, type):
                obj()
        except Exception as exc:  # a third-party package's failure must not stop the command line
            dist = getattr(ep.dist, "name", None) or "an unknown distribution"
            print(
                f"warning: entry point {ep.name!r} = {ep.value!r} ({group}, from {dist}) failed to load: "
                f"{type(exc).__name__}: {exc}",
                file=sys.stderr,
            )
            continue
        loaded.append(ep.name)
    return loaded


def load_plugins(modules: Iterable[str] = ()) -> None:
    """The entry points of :data:`ENTRY_POINT_GROUP`, then each module of ``modules`` (``--import``).

    Raises:
        PluginError: a module of ``modules`` cannot be imported (naming it, the cause and ``sys.path``'s head).
    """
    modules = list(modules)
    load_entry_points()
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise PluginError(
                f"--import {name!r}: {type(exc).__name__}: {exc} (is it installed, or its folder on PYTHONPATH?)"
            ) from exc
