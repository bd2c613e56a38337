"""Networks from other packages: the entry-point group ``sne_kornia.models``, loaded once, on first need.

A third-party package registers its networks by declaring, in its ``pyproject.toml``::

    [project.entry-points."sne_kornia.models"]
    mynet = "my_package.nets"          # a module whose import calls zoo.register_model
    # or: mynet = "my_package.nets:register"   (a function, called with no arguments)

:func:`zoo.list_models`, :func:`zoo.is_model` and :func:`zoo.get_entry` load the group the first time they are
called (Python users and the command line see the same networks). An entry point that fails to load is reported
on stderr and skipped: one broken package does not stop the others.
"""

from __future__ import annotations

import sys

__all__ = ["ENTRY_POINT_GROUP", "ensure_entry_points", "load_entry_points"]

ENTRY_POINT_GROUP = "sne_kornia.models"

_loaded = False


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
        except Exception as exc:  # a third-party package's failure must not stop the zoo
            dist = getattr(ep.dist, "name", None) or "an unknown distribution"
            print(
                f"warning: entry point {ep.name!r} = {ep.value!r} ({group}, from {dist}) failed to load: "
                f"{type(exc).__name__}: {exc}",
                file=sys.stderr,
            )
            continue
        loaded.append(ep.name)
    return loaded


def ensure_entry_points() -> None:
    """Load :data:`ENTRY_POINT_GROUP` once per process (later calls return at once; re-entrant calls from a
    plugin's own ``register_model`` do nothing)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    load_entry_points()
