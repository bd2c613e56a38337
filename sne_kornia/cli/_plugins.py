"""Networks from outside the package: ``--import MODULE`` and the entry-point group ``sne_kornia.models``.

A third-party package registers its networks by declaring, in its ``pyproject.toml``::

    [project.entry-points."sne_kornia.models"]
    mynet = "my_package.nets"          # a module whose import calls zoo.register_model
    # or: mynet = "my_package.nets:register"   (a function, called with no arguments)

The zoo loads the group on first need (:mod:`zoo.plugins`); the command line loads it, then each ``--import``
module, before the command runs, so ``sne-kornia train --arch mynet`` finds the network. An entry point that
fails to load is reported on stderr and skipped; a ``--import`` that fails is an error (it was asked for).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable

#: The entry-point group (the same as :data:`zoo.plugins.ENTRY_POINT_GROUP`; not imported from there because the
#: zoo imports torch, which the command line's parsers must not).
ENTRY_POINT_GROUP = "sne_kornia.models"


def load_entry_points(group: str = ENTRY_POINT_GROUP) -> list[str]:
    """:func:`zoo.plugins.load_entry_points`, imported when called, and only when the group has entries: the zoo
    imports torch (about 2 s), which commands without networks (``synth``) then never load."""
    from importlib.metadata import entry_points

    if not entry_points(group=group):
        return []
    from zoo.plugins import load_entry_points as load

    return load(group)


__all__ = ["ENTRY_POINT_GROUP", "PluginError", "load_entry_points", "load_plugins"]


class PluginError(ImportError):
    """A module given with ``--import`` could not be imported (the message names it and the cause)."""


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
