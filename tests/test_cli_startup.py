"""The command line's frame: parsers without torch, --version, a closed stdout, one-line errors, --device checks,
--no-progress everywhere, and the parsers' choices equal to the library's."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from sne_kornia.cli import _choices, build_parser, main
from sne_kornia.cli._args import check_device

REPO = Path(__file__).resolve().parents[1]
SCRIPT = Path(sys.executable).parent / "sne-kornia"

# Building every parser with the package's __init__ left out (it imports the normals, hence torch): what the
# sub-command modules import themselves.
PARSERS_ONLY = f"""
import sys, types
pkg = types.ModuleType("sne_kornia"); pkg.__path__ = [{str(REPO / "sne_kornia")!r}]; pkg.__version__ = "0"
sys.modules["sne_kornia"] = pkg
from sne_kornia.cli import build_parser
parser = build_parser()
for action in parser._subparsers._group_actions[0].choices.values():
    action.format_help()
heavy = sorted(m for m in ("torch", "cv2", "numpy", "kornia", "matplotlib", "tqdm", "zoo", "timm") if m in sys.modules)
print(",".join(heavy))
"""


def test_building_the_parsers_imports_no_torch():
    out = subprocess.run([sys.executable, "-c", PARSERS_ONLY], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "", f"building the parsers imported {out.stdout.strip()}"


def test_choices_mirror_the_library():
    from sne_kornia import io
    from sne_kornia.normals import estimate, kernels
    from sne_kornia.synth import lighting, sensor
    from sne_kornia.viz import NORMAL_MAPPINGS

    densify = importlib.import_module("sne_kornia.depth.densify")  # sne_kornia.depth.densify is also a function

    assert _choices.NORMAL_METHODS == tuple(estimate.METHODS)
    assert _choices.DEFAULT_NORMAL_METHOD == estimate.DEFAULT_METHOD
    assert _choices.DEFAULT_NORMAL_KERNEL == estimate.DEFAULT_KERNEL
    assert _choices.DEFAULT_NORMAL_KERNEL_SIZE == estimate.DEFAULT_KERNEL_SIZE
    assert _choices.ORIENTATIONS == tuple(estimate.ORIENTATIONS)
    assert _choices.NORMAL_KERNELS == tuple(sorted(kernels.KERNELS))
    assert _choices.NORMAL_MAPPINGS == tuple(NORMAL_MAPPINGS)
    assert _choices.CONDITIONS == tuple(lighting.CONDITIONS)
    assert _choices.SYNTH_DENSIFY_MODES == tuple(sensor.DENSIFY_MODES)
    assert _choices.DEPTH_METHODS == tuple(densify.METHODS)
    assert _choices.DEFAULT_MAX_EDGE == densify.DEFAULT_MAX_EDGE
    assert _choices.DEPTH_U16_MAX_M == io.DEPTH_U16_MAX_M


def test_version(capsys):
    import sne_kornia

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"sne-kornia {sne_kornia.__version__} (torch ")


def test_a_closed_stdout_ends_quietly(tmp_path):
    """`sne-kornia zoo list | head -1` through the console script: exit 141, nothing on stderr."""
    env = {"SNE_KORNIA_REGISTRY": str(tmp_path / "reg"), "XDG_CACHE_HOME": str(tmp_path / "cache"), "PATH": ""}
    for unbuffered in ("1", ""):
        p = subprocess.Popen(
            [str(SCRIPT), "zoo", "list"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**env, "PYTHONUNBUFFERED": unbuffered},
        )
        p.stdout.close()  # the reader is gone before the first line is written
        err = p.stderr.read().decode()
        assert p.wait() == 141 and err == "", (unbuffered, err)


def test_errors_are_one_line_without_stray_quotes(capsys):
    assert main(["evaluate", "--checkpoint", "nowhere.pt", "--recipe", "no-such-recipe"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sne-kornia evaluate: error: ")
    assert not err.split("error: ", 1)[1].startswith(("'", '"'))


def test_device_is_checked_with_the_value():
    assert check_device("cpu") == "cpu" and check_device(None) is None
    with pytest.raises(ValueError, match="'gpu0' is not a torch device"):
        check_device("gpu0")
    import torch

    if torch.cuda.is_available():
        n = torch.cuda.device_count()
        with pytest.raises(ValueError, match=f"has {n} CUDA device"):
            check_device(f"cuda:{n}")
    else:
        with pytest.raises(ValueError, match="'cuda': CUDA is not available on this machine"):
            check_device("cuda")


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="needs a machine without CUDA")
def test_device_cuda_without_cuda_is_one_line(tmp_path, capsys):
    argv = ["predict", "--rgb", "a.png", "--depth", "b.png", "--calib", "k.txt", "--weights", "x", "-o", str(tmp_path)]
    assert main([*argv, "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert err == "sne-kornia predict: error: --device 'cuda': CUDA is not available on this machine " + (
        "(this torch has no CUDA support); use --device cpu\n"
        if __import__("torch").version.cuda is None
        else "(no CUDA GPU is visible); use --device cpu\n"
    )


def _leaves(parser: argparse.ArgumentParser, prefix: str = ""):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix.strip(), parser
    for sub in subs:
        for name, child in sub.choices.items():
            yield from _leaves(child, f"{prefix} {name}")


# Commands that end within seconds whatever their input (no progress to show).
_QUICK = {"zoo list", "zoo show", "zoo remove", "zoo verify", "zoo import", "kitti submit"}


def test_every_long_command_takes_no_progress():
    missing = []
    for name, parser in _leaves(build_parser()):
        flags = {s for a in parser._actions for s in a.option_strings}
        if name not in _QUICK and "--no-progress" not in flags:
            missing.append(name)
    assert missing == []


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="needs a machine without CUDA")
def test_normals_device_cuda_without_cuda_is_one_line(tmp_path, capsys):
    import numpy as np

    np.save(tmp_path / "d.npy", np.full((8, 8), 5.0, np.float32))
    argv = ["normals", str(tmp_path / "d.npy"), "-o", str(tmp_path / "out"), "--fx", "10", "--fy", "10"]
    assert main([*argv, "--cx", "4", "--cy", "4", "--device", "cuda", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sne-kornia normals: error: --device 'cuda': CUDA is not available") and err.count("\n") == 1


def test_help_through_the_console_script_imports_no_torch():
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "sne_kornia.cli", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0
    imported = {line.rsplit("|", 1)[-1].strip() for line in out.stderr.splitlines() if "|" in line}
    assert "torch" not in imported


@pytest.mark.parametrize("command", ["predict", "evaluate"])
def test_help_shows_every_default_in_words(command):
    """Every optional argument's help says its default, and none says "None"."""
    parser = dict(_leaves(build_parser()))[command]
    text = parser.format_help()
    assert "(default: None)" not in text
    formatter = parser._get_formatter()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or action.required:
            continue
        assert "default" in (formatter._get_help_string(action) or "").lower(), action.dest
