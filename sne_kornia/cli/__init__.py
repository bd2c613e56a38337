"""The ``sne-kornia`` command line.

Each sub-command lives in its own module of this package and exposes ``register(subparsers)``, which adds its
parser and sets ``func`` (called with the parsed arguments; its return value is the exit code). Modules are
discovered, so a sub-command is added by adding a file.

Building the parsers imports no torch (``sne-kornia --help`` is fast): a sub-command module imports what it needs
when it runs. Exit codes: 0 done, 2 bad input (one line on stderr, ``sne-kornia COMMAND: error: ...``), 130
interrupted (Ctrl-C), 141 stdout closed by the reader (``sne-kornia zoo list | head -1``; nothing is printed).
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from sne_kornia.cli._plugins import PluginError, load_plugins


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    from sne_kornia import __version__

    parts = []
    for dist in ("torch", "kornia"):
        try:
            parts.append(f"{dist} {version(dist)}")
        except PackageNotFoundError:
            parts.append(f"{dist} not installed")
    return f"sne-kornia {__version__} ({', '.join(parts)}, python {sys.version.split()[0]})"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sne-kornia",
        description="Surface-normal-aware freespace detection: normals, data, models, training.",
    )
    parser.add_argument("--version", action="version", version=_version())
    parser.add_argument(
        "--import",
        dest="imports",
        action="append",
        default=[],
        metavar="MODULE",
        help="import this Python module first, e.g. one that registers a network with zoo.register_model "
        "(repeatable); installed packages register theirs through the entry-point group sne_kornia.models",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.register(sub)
    return parser


def _message(exc: BaseException) -> str:
    # str(KeyError("x")) is "'x'": the message itself, without the quotes around it.
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        return exc.args[0]
    return str(exc)


def _stdout_closed() -> int:
    # The reader went away (| head): send what is still buffered nowhere, so the exit flush raises nothing.
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
        pass
    return 141


def main(argv: list[str] | None = None) -> int:
    try:
        return _run(argv)
    except BrokenPipeError:
        return _stdout_closed()


def _run(argv: list[str] | None) -> int:
    args = None
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        finally:  # --help and --version print, then exit: a closed stdout shows here, not at interpreter exit
            sys.stdout.flush()
        load_plugins(args.imports)
        code = args.func(args)
        sys.stdout.flush()
    except KeyboardInterrupt:
        print("sne-kornia: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        raise
    except (PluginError, FileNotFoundError, ValueError, KeyError, OSError) as exc:
        # User errors get one clear line, not a traceback.
        where = f"sne-kornia {args.command}" if args is not None else "sne-kornia"
        print(f"{where}: error: {_message(exc)}", file=sys.stderr)
        return 2
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
