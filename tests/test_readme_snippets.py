"""The README's and recipes/README.md's code: every ``python`` block runs, every ``sne-kornia`` / recipe command parses.

Python blocks run one by one, each in a fresh namespace, in a folder holding a tiny generated KITTI-layout set
named ``data_road`` and with a fresh model registry, as a user's session would after ``make demo``. A block that
cannot run here says so on the line before it, with the reason: ``<!-- snippet: not run: REASON -->``.

Shell blocks: each ``sne-kornia ...``, ``python recipes/NAME.py ...`` and ``torchrun ... recipes/NAME.py ...``
command is parsed by the command line's own parser (options and values are checked; nothing runs). Placeholders
(``runs/...``, ``<stamp>``) are values; ``[--opt]`` is an optional flag, parsed as given.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = ("README.md", "recipes/README.md")
NOT_RUN = re.compile(r"<!--\s*snippet:\s*not run:\s*(?P<reason>\S.*?)\s*-->")
FENCE = re.compile(r"^```(\w*)\s*$")


def blocks(doc: str) -> list[tuple[str, int, str, str | None]]:
    """``(language, first line number, code, not-run reason)`` of every fenced block of ``doc``."""
    lines = (REPO / doc).read_text().splitlines()
    found, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m or not m[1]:
            i += 1
            continue
        start = i + 1
        end = next(j for j in range(start, len(lines)) if lines[j].strip() == "```")
        before = next((lines[j] for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        reason = NOT_RUN.search(before)
        found.append((m[1], start + 1, "\n".join(lines[start:end]), reason["reason"] if reason else None))
        i = end + 1
    return found


PYTHON = [(doc, line, code, why) for doc in DOCS for lang, line, code, why in blocks(doc) if lang == "python"]
SHELL = [(doc, line, code) for doc in DOCS for lang, line, code, _ in blocks(doc) if lang in ("bash", "sh", "shell")]


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory) -> Path:
    from sne_kornia.synth import generate_dataset

    root = tmp_path_factory.mktemp("readme")
    generate_dataset(root / "data_road", 4, size=(48, 96), seed=0, progress=False, workers=1)
    return root


def test_every_python_block_is_found():
    assert len(PYTHON) >= 5 and all(code.strip() for _, _, code, _ in PYTHON)


@pytest.mark.parametrize(("doc", "line", "code", "why"), PYTHON, ids=[f"{d}:{n}" for d, n, _, _ in PYTHON])
def test_python_block_runs(doc, line, code, why, session_dir, monkeypatch, one_thread):
    if why is not None:
        pytest.skip(f"{doc}:{line} is marked not runnable: {why}")
    import zoo.architectures as arch
    from zoo.hub.store import ENV_VAR

    monkeypatch.chdir(session_dir)
    monkeypatch.setenv(ENV_VAR, str(session_dir / f"registry-{line}"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(session_dir / "cache"))
    before = set(arch._MODELS)
    try:
        exec(compile(code, f"{doc}:{line}", "exec"), {"__name__": "__readme__"})
    finally:
        # a network the block registers is not left to the other tests (the zoo's own, imported on first use, stay)
        for name in set(arch._MODELS) - before - set(arch._BUILTIN_MODULES):
            del arch._MODELS[name]


def commands(code: str) -> list[list[str]]:
    """The command lines of a shell block (continuations joined, comments dropped), split into words."""
    text = re.sub(r"\\\n\s*", " ", code)
    out = []
    for raw in text.splitlines():
        words = shlex.split(raw, comments=True)
        if words:
            out.append(words)
    return out


def cli_argv(words: list[str]) -> list[str] | None:
    """The ``sne-kornia`` arguments a command stands for, or ``None`` for another program (make, pip, python -m)."""
    if words[0] == "torchrun":
        words = [w for w in words[1:] if not w.startswith("--nproc")]
        words = ["python", *words]
    if words[0] == "sne-kornia":
        return words[1:]
    if words[0] == "python" and len(words) > 1 and words[1].startswith("recipes/"):
        recipe = Path(words[1]).stem
        return ["train", "--recipe", recipe, *words[2:]]
    return None


def _parse(argv: list[str]) -> None:
    from sne_kornia.cli import build_parser

    optional = [w[1:-1] if w.startswith("[") and w.endswith("]") else w for w in argv]
    if "--show" in optional:  # recipes/NAME.py --show: the script's own flag (prints the recipe)
        return
    build_parser().parse_args(optional)


CLI = [
    (doc, line, argv)
    for doc, line, code in SHELL
    for words in commands(code)
    if (argv := cli_argv(words)) is not None and "|" not in words
]


def test_commands_are_found():
    assert len(CLI) >= 20


@pytest.mark.parametrize(("doc", "line", "argv"), CLI, ids=[f"{d}:{n}:{a[0]}" for d, n, a in CLI])
def test_command_parses(doc, line, argv, capsys):
    try:
        _parse(argv)
    except SystemExit as exc:
        pytest.fail(f"{doc} (block at line {line}): sne-kornia {' '.join(argv)}: {capsys.readouterr().err}{exc}")
