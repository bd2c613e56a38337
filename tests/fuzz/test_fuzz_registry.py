"""Fuzz: the local weights registry (``zoo.hub``) with random entry names, damaged ``card.json`` files, and random
sequences of saves / overwrites / removes / loads with failures injected into the writes (a full disk, an I/O
error, Ctrl-C).

Properties: a name is refused with a ``ValueError`` naming it, or stored inside the registry folder and read
back exactly; a damaged card is refused with an error of the registry's documented types (``RegistryError``,
a ``zoo.WeightsError`` / ``ValueError``) or read as a card that still loads and verifies the weights that were
saved, and never hides another entry from ``list``; after any sequence of operations, with any failures, the
registry holds exactly the entries that succeeded, each with the weights last saved under its name, every
one of them passes ``verify``, and no staging leftovers stay.
"""

from __future__ import annotations

import copy
import errno
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import pytest
import torch
from fuzz_support import scaled
from hypothesis import given, settings
from hypothesis import strategies as st

import zoo
from zoo.hub import ModelRegistry, RegistryWarning
from zoo.hub.errors import RegistryInterrupted, RegistryWriteError

#: the registry's documented error types (RegistryError is a WeightsError, a ValueError; ModelNotFoundError a KeyError)
CLEAR = (ValueError, KeyError)


def _net(seed: int):
    torch.manual_seed(seed)
    return zoo.create_model("unet", setup="rgb", base_width=4)


@pytest.fixture(scope="module")
def nets():
    """Two tiny UNets with different weights (seeds 0 and 1), built once."""
    return [_net(0), _net(1)]


@pytest.fixture(scope="module")
def template(nets):
    """A registry folder holding entry ``good`` (weights of ``nets[0]``), copied for each case."""
    with tempfile.TemporaryDirectory() as d:
        root = Path(d) / "registry"
        zoo.save_pretrained(nets[0], "good", root=root)
        yield root


def _same_weights(model, net) -> bool:
    a, b = model.net.state_dict(), net.net.state_dict()
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _fresh(template: Path) -> tuple[Path, tempfile.TemporaryDirectory]:
    holder = tempfile.TemporaryDirectory()
    root = Path(holder.name) / "registry"
    shutil.copytree(template, root)
    return root, holder


# -- names ----------------------------------------------------------------------------------------------------

NAMES = st.one_of(
    st.text(min_size=0, max_size=70),
    st.text(alphabet="abcXYZ019._-/\\~ :*?\0\u00e9\u4e2d", min_size=1, max_size=20),
    st.sampled_from([".", "..", "../x", "/abs", "a/../b", "CON", ".staging", "a~write~1", "x" * 300, "good"]),
)


@given(name=NAMES)
@settings(max_examples=scaled(10))
def test_any_name_is_refused_or_stored_inside_the_registry(name, nets, template, fuzz_tally):
    root, holder = _fresh(template)
    try:
        reg = ModelRegistry(root)
        try:
            zoo.save_pretrained(nets[1], name, root=root)
        except CLEAR as exc:
            assert str(exc), f"empty message for name {name!r}"
            if name != "good":  # 'good' exists: refused as taken
                assert repr(name)[1:-1][:20] in str(exc) or "name" in str(exc), f"{name!r}: {exc}"
            fuzz_tally.record("registry: random names", "clear error")
            return
        stored = [p for p in root.iterdir() if not p.name.startswith(".")]
        assert all(p.parent == root for p in stored) and len(stored) == 2, f"{name!r} -> {stored}"
        key = next(p.name for p in stored if p.name != "good")
        assert key in reg.names() and reg.verify(key)
        assert _same_weights(zoo.load(name, root=root), nets[1]) and _same_weights(zoo.load("good", root=root), nets[0])
        fuzz_tally.record("registry: random names", "defined result")
    finally:
        holder.cleanup()


@given(name=NAMES)
@settings(max_examples=scaled(10))
def test_looking_up_any_name_is_a_clear_answer(name, template, fuzz_tally):
    reg = ModelRegistry(template)
    for look in (reg.card, lambda n: zoo.load(n, root=template), lambda n: reg.verify(n)):
        try:
            look(name)
        except CLEAR as exc:
            assert str(exc)
            continue
        assert name.lower() == "good", f"found an entry for {name!r}"
    assert (name in reg) == (name.lower() == "good") or name == "good"
    fuzz_tally.record("registry: look-ups", "defined result" if name.lower() == "good" else "clear error")


# -- damaged cards --------------------------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


def _paths(obj, prefix=()):
    """Every key path of a JSON object (dicts and lists)."""
    yield prefix
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for key, value in items:
        yield from _paths(value, (*prefix, key))


@st.composite
def damaged_cards(draw, card: dict):
    """``(text of card.json, what was done)``."""
    how = draw(st.sampled_from(["replace", "delete", "add", "bytes", "truncate", "weights.file"]))
    data = copy.deepcopy(card)
    if how in ("replace", "delete"):
        path = draw(st.sampled_from([p for p in _paths(data) if p]))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        if how == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(JSON_VALUES)
        return json.dumps(data, allow_nan=True), f"{how} {'/'.join(map(str, path))}"
    if how == "add":
        data[draw(st.text(min_size=1, max_size=8))] = draw(JSON_VALUES)
        return json.dumps(data, allow_nan=True), how
    if how == "weights.file":
        data["weights"]["file"] = draw(
            st.sampled_from(["../good/weights.safetensors", "/etc/passwd", "", ".", "weights.pt", "card.json", "a/b"])
        )
        return json.dumps(data), f"weights.file = {data['weights']['file']!r}"
    text = json.dumps(data)
    if how == "truncate":
        return text[: draw(st.integers(0, len(text) - 1))], how
    return draw(st.binary(max_size=64)).decode("latin-1"), how


@given(data=st.data())
@settings(max_examples=scaled(20))
def test_a_damaged_card_is_refused_or_still_true(data, nets, template, fuzz_tally):
    card = json.loads((template / "good" / "card.json").read_text())
    text, how = data.draw(damaged_cards(card))
    root, holder = _fresh(template)
    try:
        shutil.copytree(root / "good", root / "other")  # an undamaged entry beside it
        other = json.loads((root / "other" / "card.json").read_text())
        other["name"] = "other"
        (root / "other" / "card.json").write_text(json.dumps(other))
        (root / "good" / "card.json").write_text(text, encoding="latin-1")
        reg = ModelRegistry(root)
        outcome = "defined result"
        try:
            model = reg.load("good")
            reg.verify("good")
            assert _same_weights(model, nets[0]), f"loaded other weights after {how}"
        except CLEAR as exc:
            message = str(exc)
            assert "good" in message or "card.json" in message, f"{how}: {message}"
            assert not isinstance(exc, KeyError) or "no model" in message, f"{how}: {message}"
            outcome = "clear error"
        except RecursionError:
            raise
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RegistryWarning)
            listed = zoo.list_pretrained(root=root)
        assert "other" in listed, f"{how} hid another entry: {listed}"
        assert ("good" in listed) == (outcome == "defined result") or outcome == "clear error", how
        fuzz_tally.record("registry: damaged card.json", outcome)
    finally:
        holder.cleanup()


# -- operations in random order, with failures ----------------------------------------------------------------

FAILURES = [None] * 4 + ["full disk", "I/O error", "ctrl-c", "fsync"]
OPS = st.lists(
    st.tuples(
        st.sampled_from(["save", "save", "overwrite", "remove", "load"]),
        st.sampled_from(["a", "b", "c"]),
        st.integers(0, 1),  # which weights
        st.sampled_from(FAILURES),
        st.sampled_from(["safetensors", "torch"]),
    ),
    min_size=1,
    max_size=8,
)


def _failing(failure: str):
    def write(tensors, path, fmt):
        Path(path).write_bytes(b"\0" * 16)  # a partial file, as a full disk leaves it
        if failure == "ctrl-c":
            raise KeyboardInterrupt
        if failure == "I/O error":
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    return write


def _failing_fsync(fd):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@given(ops=OPS)
@settings(max_examples=scaled(8))
def test_random_operations_with_failures_keep_the_registry_true(ops, nets, fuzz_tally):
    holder = tempfile.TemporaryDirectory()
    root = Path(holder.name) / "registry"
    reg = ModelRegistry(root)
    expected: dict[str, int] = {}  # name -> which weights it must hold
    try:
        for op, name, which, failure, fmt in ops:
            with pytest.MonkeyPatch.context() as patch:
                if failure == "fsync" and op in ("save", "overwrite"):
                    patch.setattr(os, "fsync", _failing_fsync)
                elif failure and op in ("save", "overwrite"):
                    patch.setattr("zoo.hub.store.write_weights", _failing(failure))
                try:
                    if op in ("save", "overwrite"):
                        reg.save(nets[which], name, overwrite=op == "overwrite", format=fmt)
                        assert not (failure and op in ("save", "overwrite")), f"{failure} did not fail the save"
                        expected[name] = which
                    elif op == "remove":
                        reg.remove(name)
                        expected.pop(name)
                    else:
                        assert _same_weights(reg.load(name), nets[expected[name]])
                    outcome = "defined result"
                except (RegistryWriteError, RegistryInterrupted) as exc:
                    assert failure, f"{op} {name}: {exc}"
                    assert "\n" not in str(exc) and name in str(exc)
                    outcome = "clear error"
                except CLEAR as exc:  # a name taken (save) or missing (remove, load)
                    taken = op == "save" and name in expected
                    assert taken or (op in ("remove", "load") and name not in expected), f"{op} {name}: {exc}"
                    outcome = "clear error"
            assert reg.names() == sorted(expected), f"after {op} {name} ({failure}): {reg.names()} vs {expected}"
            for entry, w in expected.items():
                reg.verify(entry)
                assert _same_weights(reg.load(entry), nets[w]), f"{entry} lost its weights after {op} ({failure})"
            staging = root / ".staging"
            assert not staging.is_dir() or not list(staging.iterdir()), f"leftovers after {op} ({failure})"
            fuzz_tally.record("registry: operations with failures", outcome)
    finally:
        holder.cleanup()
