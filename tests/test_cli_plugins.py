"""A user's networks reach the command line: ``--import MODULE`` and the entry-point group ``sne_kornia.models``.

The packages are written in ``tmp_path`` (a module, and a distribution's ``.dist-info`` folder declaring the entry
points) and put on the path of a fresh ``sne-kornia`` process: nothing is installed, and the pytest process's zoo
never sees the networks.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(sys.executable).parent / "sne-kornia"

NETWORK = """
import zoo
from torch import nn


class {cls}(nn.Module):
    size_divisor = 1

    def __init__(self, num_classes, in_channels=3, aux_channels=0, backbone=None, backbone_weights=None):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, num_classes, 1)

    def forward(self, x, aux=None):
        return self.conv(x)


def register():
    zoo.register_model("{name}", streams=1, paper="a test's network")({cls})
"""


def write_plugins(root: Path) -> None:
    (root / "my_nets.py").write_text(NETWORK.format(cls="MyNet", name="mynet") + "\nregister()\n")
    (root / "ep_nets.py").write_text(NETWORK.format(cls="EpNet", name="epnet"))
    (root / "broken_nets.py").write_text("raise RuntimeError('this plugin is broken')\n")
    info = root / "ep_nets-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ep-nets\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[sne_kornia.models]\nepnet = ep_nets:register\nbroken = broken_nets\n")


def run_cli(root: Path, tmp_path: Path, *argv: str) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PYTHONPATH": str(root),
        "SNE_KORNIA_REGISTRY": str(tmp_path / "registry"),
        "XDG_CACHE_HOME": str(tmp_path / "cache"),
        "OMP_NUM_THREADS": "1",
    }
    return subprocess.run([str(SCRIPT), *argv], capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.slow
def test_import_and_entry_points_register_networks(tmp_path):
    root = tmp_path / "plugins"
    root.mkdir()
    write_plugins(root)
    out = run_cli(root, tmp_path, "--import", "my_nets", "zoo", "list", "--networks", "--json")
    assert out.returncode == 0, out.stderr
    names = {row["name"] for row in json.loads(out.stdout)["networks"]}
    assert {"mynet", "epnet", "roadseg"} <= names
    # the broken entry point is one warning naming it and its distribution; the others still load
    assert "entry point 'broken'" in out.stderr and "ep-nets" in out.stderr and "this plugin is broken" in out.stderr
    assert "Traceback" not in out.stderr


def test_a_missing_import_is_one_line(tmp_path):
    out = run_cli(tmp_path, tmp_path, "--import", "no_such_module_here", "zoo", "list", "--entries")
    assert out.returncode == 2
    assert out.stderr.startswith("sne-kornia zoo: error: --import 'no_such_module_here': ModuleNotFoundError")
    assert out.stderr.count("\n") == 1


def test_python_users_see_entry_point_networks_too(tmp_path):
    """zoo.list_models / create_model load the entry-point group on first need, without the command line."""
    import sys

    root = tmp_path / "plugins"
    root.mkdir()
    write_plugins(root)
    code = (
        "import zoo; names = zoo.list_models(); assert 'epnet' in names, names; "
        "m = zoo.create_model('epnet', setup='rgb'); print(type(m.net).__name__)"
    )
    env = {**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "EpNet"
    assert "entry point 'broken'" in out.stderr  # one warning, and the other networks still load
