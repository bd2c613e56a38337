"""``sne-kornia zoo list`` and the zoo's help (#11): backbones in depth order, each network's setups, every default in
every action's ``--help``, and a fast ``zoo list``: a parser module of the standard library only, and the network
table read from a cache that any change of the zoo's sources or library versions rebuilds."""

from __future__ import annotations

import argparse
import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import sne_kornia.cli._zoo_networks as networks
import zoo
from sne_kornia.cli import build_parser, main

REPO = Path(__file__).resolve().parents[1]
DEPTHS = ["resnet18", "resnet34", "resnet50", "resnet101", "resnet152"]

pytestmark = pytest.mark.usefixtures("registry_root")


def run(capsys, *argv):
    code = main(["zoo", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_backbones_in_depth_order_and_setups_per_network(capsys):
    code, out, _ = run(capsys, "list", "--networks")
    assert code == 0
    header = out.splitlines()[1]
    assert header.split()[:4] == ["network", "streams", "setups", "backbones"]
    rows = {line.split()[0]: line for line in out.splitlines()[3:] if line.strip()}
    assert "resnet18/34/50/101/152, xception41/65/71, <any timm model name>" in rows["deeplabv3plus"]
    assert "resnet18/34/50/101/152 " in rows["roadseg"]
    assert "densenet121/161/169/201, densenet_tiny" in rows["denseaspp"]
    assert all(",".join(zoo.supported_setups(name)) in row for name, row in rows.items())
    code, out, _ = run(capsys, "list", "--networks", "--json")
    nets = {n["name"]: n for n in json.loads(out)["networks"]}
    assert nets["deeplabv3plus"]["backbones"] == [
        *DEPTHS,
        "xception41",
        "xception65",
        "xception71",
        "<any timm model name>",
    ]
    assert nets["rtfnet"]["backbones"] == DEPTHS
    assert nets["unet"]["setups"] == ["rgb", "depth", "sne-depth", "rgbd", "sne-rgbd", "rgbd-c", "sne-rgbd-c"]


def test_backbone_order():
    shuffled = ["resnet152", "densenet_tiny", "resnet18", "<any timm model name>", "resnet101", "vgg16_bn", "resnet50"]
    assert sorted(shuffled, key=networks.backbone_key) == [
        "densenet_tiny",
        "resnet18",
        "resnet50",
        "resnet101",
        "resnet152",
        "vgg16_bn",
        "<any timm model name>",
    ]
    assert networks.compact_backbones(["resnet101", "resnet18"]) == "resnet18/101"


def _zoo_actions() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    zoo_parser = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["zoo"]
    return next(a for a in zoo_parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_every_zoo_action_shows_every_default():
    actions = _zoo_actions()
    assert set(actions) == {"list", "show", "import", "verify", "remove"}
    for name, parser in actions.items():
        formatter = parser._get_formatter()
        for action in parser._actions:
            if (
                isinstance(action, argparse._HelpAction)
                or action.required
                or (not action.option_strings and action.nargs not in ("?", "*"))
            ):
                continue  # nothing to default: help, required options, required positionals
            text = formatter._get_help_string(action) % {"default": action.default}
            assert "default" in text.lower(), (name, action.dest, text)
    help_text = actions["import"].format_help()
    assert "(default: safetensors)" in help_text and "--as NAME" in help_text
    assert "(default: *)" in actions["list"].format_help()


def _top_imports(module: str) -> set[str]:
    tree = ast.parse((REPO / Path(*module.split("."))).with_suffix(".py").read_text())
    top = {a.name for n in tree.body if isinstance(n, ast.Import) for a in n.names}
    return top | {n.module for n in tree.body if isinstance(n, ast.ImportFrom) and n.module and n.level == 0}


def test_the_parser_module_imports_only_the_standard_library():
    """zoo.py, and the CLI's shared argument helpers it uses, import only the standard library at the top."""
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    top = _top_imports("sne_kornia.cli.zoo")
    assert {m.split(".")[0] for m in top - {"sne_kornia.cli._args"}} <= stdlib, top
    assert {m.split(".")[0] for m in _top_imports("sne_kornia.cli._args")} <= stdlib


_LIST_AND_REPORT = (
    "import contextlib, io, sys\n"
    "from sne_kornia.cli import main\n"
    "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
    "    code = main(['zoo', 'list'])\n"
    "heavy = sorted(m for m in sys.modules if m in ('timm', 'torchvision') or m.startswith('zoo.nets.'))\n"
    "print(code, heavy)\n"
)


def test_a_warm_zoo_list_builds_no_network(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    results = [
        subprocess.run(
            [sys.executable, "-c", _LIST_AND_REPORT], capture_output=True, text=True, env=env, timeout=300, cwd=REPO
        )
        for _ in range(2)
    ]
    assert all(r.returncode == 0 for r in results), [r.stderr for r in results]
    cold, warm = (r.stdout.strip() for r in results)
    if _shipped_applies():
        # the first run after an install reads the table shipped with the package (zoo/networks.json)
        assert cold == "0 []"
    else:  # other library versions than the shipped table's: the first run counts parameters
        assert cold.startswith("0 [") and "zoo.nets.roadseg" in cold
    assert warm == "0 []"  # the second reads its cache: no network module, no torchvision, no timm
    assert (tmp_path / "cache" / "sne-kornia" / networks.CACHE_FILE).is_file()


def _shipped_applies() -> bool:
    return networks._read_cache(networks._shipped_path(), networks.shipped_fingerprint()) is not None


def test_the_shipped_network_table_is_current():
    data = json.loads(networks._shipped_path().read_text())
    assert data["fingerprint"]["sources"] == networks.shipped_fingerprint()["sources"], (
        "zoo/networks.json is stale (the zoo's sources changed): run `python -m sne_kornia.cli._zoo_networks` "
        "and commit it"
    )
    shipped = data["networks"]
    assert set(shipped) == set(zoo.architectures._BUILTIN_MODULES)
    if _shipped_applies():  # the same library versions: the counts are the ones counted now
        live = {r["name"]: r for r in networks.network_rows(use_cache=False) if r["name"] in shipped}
        assert live == shipped


def test_the_network_cache_is_rebuilt_when_what_it_depends_on_changes(monkeypatch):
    live = networks.network_rows(use_cache=False)
    assert networks.network_rows() == live  # first use: built, and what is read back equals what is counted live
    calls = []

    def stub(name):
        calls.append(name)
        return {"name": name, "call": len(calls)}

    monkeypatch.setattr(networks, "describe_network", stub)
    assert networks.network_rows() == live and calls == []  # read back: nothing is built
    key = networks.fingerprint()
    monkeypatch.setattr(networks, "fingerprint", lambda: {**key, "sources": "another zoo"})
    shipped_key = networks.shipped_fingerprint()  # the shipped table is of another zoo too
    monkeypatch.setattr(networks, "shipped_fingerprint", lambda: {**shipped_key, "sources": "another zoo"})
    rebuilt = networks.network_rows()
    assert [r["name"] for r in rebuilt] == [r["name"] for r in live] and len(calls) == len(live)  # sources changed
    networks.cache_path().write_text("{ damaged")
    assert networks.network_rows() != rebuilt and len(calls) == 2 * len(live)  # unreadable: rebuilt, never trusted
    umask = os.umask(0)
    os.umask(umask)
    assert networks.cache_path().stat().st_mode & 0o777 == 0o666 & ~umask  # the user's umask, not mkstemp's 0600
