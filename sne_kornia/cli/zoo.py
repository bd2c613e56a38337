"""``sne-kornia zoo``: the networks of the zoo and the local model registry (list, show, import, verify, remove).

The registry folder is ``--root``, else ``$SNE_KORNIA_REGISTRY``, else ``~/.cache/sne-kornia/models`` (see
:mod:`zoo.hub.store`). This module imports only the standard library: torch, the zoo and the registry are
imported by the action that runs, when it runs (``zoo list`` reads the network table from a cache, see
:mod:`sne_kornia.cli._zoo_networks`).

Errors: bad input is one line on stderr and exit code 2 (the CLI's rule); so are a registry write that fails (disk
full: :class:`zoo.hub.RegistryWriteError`) and Ctrl-C, which also say what state the registry is in.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Callable
from typing import Any

from sne_kornia.cli._args import DefaultsHelp

HELP = "the zoo's networks and the local model registry: list, show, import, verify, remove"
_ROOT_HELP = "registry folder (default: $SNE_KORNIA_REGISTRY, else ~/.cache/sne-kornia/models)"


def _guarded(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``func`` with a failed registry write (an ``OSError`` such as a full disk) and Ctrl-C reported in one line
    and exit code 2, as the CLI reports bad input; the registry's messages say what it now holds."""

    @functools.wraps(func)
    def run(args: argparse.Namespace) -> int:
        prefix = f"sne-kornia zoo {args.zoo_command}"
        try:
            return func(args)
        except KeyboardInterrupt as exc:
            print(f"{prefix}: interrupted (Ctrl-C)" + (f": {exc}" if str(exc) else ""), file=sys.stderr)
            return 2
        except OSError as exc:
            if isinstance(exc, (FileNotFoundError, BrokenPipeError)):
                raise  # the CLI's own report of a missing file; a closed stdout (| head) ends quietly
            print(f"{prefix}: error: {exc}", file=sys.stderr)
            return 2

    return run


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "zoo",
        help=HELP,
        description=HELP + ". Nothing is downloaded: the registry is a "
        "local folder (--root, else $SNE_KORNIA_REGISTRY, else ~/.cache/sne-kornia/models).",
    )
    sub = p.add_subparsers(dest="zoo_command", metavar="ACTION")
    sub.required = True

    def action(name: str, help_text: str, func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
        q = sub.add_parser(name, help=help_text, description=help_text + ".", formatter_class=DefaultsHelp)
        q.add_argument("--root", default=None, metavar="DIR", help=_ROOT_HELP)
        q.set_defaults(func=_guarded(func))
        return q

    q = action("list", "the registered networks (setups, backbones, parameters) and the registry's entries", run_list)
    q.add_argument("pattern", nargs="?", default="*", help="shell pattern on entry names")
    q.add_argument(
        "--networks",
        dest="what",
        action="store_const",
        const="networks",
        default="both",
        help="only the networks (default: networks and entries)",
    )
    q.add_argument(
        "--entries",
        dest="what",
        action="store_const",
        const="entries",
        help="only the registry entries (default: networks and entries)",
    )
    q.add_argument(
        "--arch", default=None, help="only entries of this network, or backbone entries of this backbone (default: any)"
    )
    q.add_argument("--setup", default=None, help="only entries of this setup (default: any)")
    q.add_argument("--dataset", default=None, help="only entries whose card's dataset is this (default: any)")
    q.add_argument(
        "--kind", choices=("model", "backbone"), default=None, help="only entries of this kind (default: both)"
    )
    q.add_argument("--json", action="store_true", help="print JSON")

    q = action("show", "the model card of a registry entry", run_show)
    q.add_argument("name", metavar="NAME")
    q.add_argument("--json", action="store_true", help="the whole card as JSON (with the tensor list)")

    q = action(
        "import",
        "register a weights file: the SNE-RoadSeg authors' checkpoint, an sne-kornia checkpoint, "
        "a zoo state_dict (--arch/--setup) or ImageNet backbone weights (--backbone)",
        run_import,
    )
    q.add_argument("file", metavar="FILE", help=".pth / .pt / .safetensors")
    q.add_argument("--as", dest="name", required=True, metavar="NAME", help="entry name, e.g. sne-roadseg-kitti")
    q.add_argument(
        "--backbone",
        action="store_true",
        help="FILE is a torchvision/timm ImageNet ResNet, VGG or DenseNet state_dict: store it for "
        "create_model(..., backbone_weights=NAME)",
    )
    q.add_argument(
        "--arch",
        default=None,
        help="zoo network of a plain state_dict (see `sne-kornia zoo list`; default: recognised from the file)",
    )
    q.add_argument(
        "--setup", default=None, help="rgb, depth, sne-depth, rgbd, sne-rgbd (default: recognised from the file)"
    )
    q.add_argument("--encoder", default=None, help="the network's backbone, e.g. resnet152 (default: the network's)")
    q.add_argument("--num-classes", type=int, default=None, help="output classes (default: the file's, else 2)")
    q.add_argument(
        "--sne",
        default=None,
        metavar="SETTINGS",
        help="'official' (the authors' SNE), 'default', or JSON settings, e.g. '{\"kernel\": \"sobel\"}' "
        "(default: official for the authors' SNE-RGBD checkpoint, else the library's SNE)",
    )
    q.add_argument(
        "--rgb-normalization",
        choices=("imagenet", "none"),
        default=None,
        help="default: none for the authors' checkpoint (rgb / 255), else imagenet",
    )
    q.add_argument(
        "--depth-scale",
        type=float,
        default=None,
        help="metres to network depth input (default: 1/65.535, the authors' millimetres / 65535)",
    )
    q.add_argument(
        "--model-kwargs", default=None, metavar="JSON", help="further create_model keywords as JSON (default: none)"
    )
    q.add_argument(
        "--size",
        default=None,
        metavar="HxW",
        help="the network input size to record in the card (default: the file's, else none)",
    )
    q.add_argument(
        "--dataset",
        default=None,
        help="the card's dataset: what the weights were trained on (default: "
        "kitti for the authors' KITTI checkpoint, else none)",
    )
    q.add_argument("--description", default=None, help="one line for listings (default: none)")
    q.add_argument("--format", choices=("safetensors", "torch"), default="safetensors", help="weights file format")
    q.add_argument("--overwrite", action="store_true", help="replace an entry of that name")

    q = action(
        "verify", "check an entry: checksum, size, card against weights (tensors, and the rebuilt model)", run_verify
    )
    q.add_argument("names", nargs="*", metavar="NAME", help="entries (default: all)")

    q = action("remove", "delete a registry entry (asks for confirmation unless --yes)", run_remove)
    q.add_argument("name", metavar="NAME")
    q.add_argument("-y", "--yes", action="store_true", help="do not ask")


# -- list ------------------------------------------------------------------------------------------------------


def run_list(args: argparse.Namespace) -> int:
    from sne_kornia.cli._zoo_list import run_list as run

    return run(args)


# -- show ------------------------------------------------------------------------------------------------------


def run_show(args: argparse.Namespace) -> int:
    from sne_kornia.cli._zoo_list import card_summary
    from zoo.hub import ModelRegistry

    registry = ModelRegistry(args.root)
    card = registry.card(args.name)
    if args.json:
        print(card.to_json(), end="")
        return 0
    d = card_summary(card)
    print(f"{card.name}: {card.summary()}")
    print(f"  folder: {registry.root / card.name}")
    for key in (
        "kind",
        "architecture",
        "setup",
        "backbone",
        "num_classes",
        "sne",
        "model_kwargs",
        "input",
        "dataset",
        "training",
        "scores",
        "source",
        "weights",
        "num_parameters",
        "created",
        "versions",
        "format",
    ):
        value = d[key]
        if value in (None, {}, "") and not (key == "sne" and card.kind == "model"):
            continue
        if isinstance(value, dict):
            value = json.dumps(value, sort_keys=True)
        print(f"  {key}: {value}")
    print(f"  tensors: {len(card.weights.get('tensors', {}))} (zoo show {card.name} --json lists them)")
    return 0


# -- import ----------------------------------------------------------------------------------------------------


def _parse_json(text: str | None, what: str) -> Any:
    if text is None:
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} must be JSON, got {text!r}: {exc}") from exc


def _parse_sne(text: str | None) -> dict[str, Any] | None:
    if text is None:
        return None
    if text == "official":
        return {"official": True}
    if text == "default":
        return {}
    value = _parse_json(text, "--sne")
    if not isinstance(value, dict):
        raise ValueError(f"--sne must be 'official', 'default' or a JSON object of SNE settings, got {text!r}")
    return value


def run_import(args: argparse.Namespace) -> int:
    from sne_kornia.cli._zoo_list import millions
    from zoo.hub import import_weights
    from zoo.hub.layouts import is_training_checkpoint

    card: dict[str, Any] = {}
    if args.description is not None:
        card["description"] = args.description
    if args.dataset is not None:
        card["dataset"] = args.dataset
    if args.size is not None:
        from sne_kornia.engine.config import parse_size

        card["input"] = {"size": list(parse_size(args.size))}
    model_kwargs = _parse_json(args.model_kwargs, "--model-kwargs")
    if model_kwargs is not None and not isinstance(model_kwargs, dict):
        raise ValueError(f"--model-kwargs must be a JSON object, got {args.model_kwargs!r}")
    if args.backbone:
        given = [
            f"--{k.replace('_', '-')}"
            for k in ("setup", "encoder", "num_classes", "sne", "rgb_normalization", "depth_scale", "model_kwargs")
            if getattr(args, k) is not None
        ]
        if given:
            raise ValueError(f"--backbone imports ImageNet encoder weights; {', '.join(given)} do not apply")
    sne = _parse_sne(args.sne)
    if not args.backbone and is_training_checkpoint(args.file):
        # A run's checkpoint carries its whole configuration, so the engine rebuilds its model; --arch, --setup
        # and the other network options describe plain state_dicts and are not read here.
        from sne_kornia.engine.register import import_checkpoint

        result = import_checkpoint(
            args.file, args.name, card=card or None, root=args.root, overwrite=args.overwrite, format=args.format
        )
    else:
        result = import_weights(
            args.file,
            args.name,
            backbone=args.backbone,
            arch=args.arch,
            setup=args.setup,
            encoder=args.encoder,
            num_classes=args.num_classes,
            sne=sne,
            rgb_normalization=args.rgb_normalization,
            depth_scale=args.depth_scale,
            model_kwargs=model_kwargs,
            card=card or None,
            root=args.root,
            overwrite=args.overwrite,
            format=args.format,
        )
    print(f"registered {result.name}: {result.summary()}")
    print(
        f"  layout {result.source.get('layout')}, {millions(result.num_parameters)} parameters, "
        f"sha256 {result.weights['sha256'][:16]}..."
    )
    if result.kind == "backbone":
        print(
            f"  use: zoo.create_model(NET, setup=..., backbone={result.architecture!r}, "
            f"backbone_weights={result.name!r})"
        )
    else:
        print(f"  use: zoo.load({result.name!r})")
    return 0


# -- verify / remove -----------------------------------------------------------------------------------------


def run_verify(args: argparse.Namespace) -> int:
    from zoo.hub import ModelRegistry, RegistryError

    registry = ModelRegistry(args.root)
    names = args.names or registry.names()
    if not names:
        print(f"registry {registry.root} is empty")
        return 0
    failed = 0
    for name in names:
        try:
            checks = registry.verify(name)
        except RegistryError as exc:
            if len(names) == 1:
                raise
            failed += 1
            print(f"{name}: FAILED: {exc}")
            continue
        print(f"{name}: ok")
        for line in checks:
            print(f"  - {line}")
    if failed:
        print(f"sne-kornia zoo verify: {failed} of {len(names)} entries failed", file=sys.stderr)
        return 2
    return 0


def run_remove(args: argparse.Namespace) -> int:
    from zoo.hub import ModelRegistry

    registry = ModelRegistry(args.root)
    card = registry.card(args.name)  # an unknown name fails here, with close matches
    if not args.yes:
        if not sys.stdin or not sys.stdin.isatty():
            raise ValueError(
                f"refusing to remove {card.name!r} without confirmation: stdin is not interactive; "
                "pass --yes to remove it"
            )
        print(f"remove {card.name} ({card.summary()}) from {registry.root}? [y/N] ", end="", flush=True)
        answer = sys.stdin.readline().strip().lower()
        if answer not in ("y", "yes"):
            print("not removed")
            return 1
    registry.remove(card.name)
    print(f"removed {card.name}")
    return 0
