"""zoo.hub.store: integrity errors (truncation, checksums, cards that do not match their weights), atomic and
concurrent writes, the lock (filelock), leftovers of interrupted writes, read-only storage. Registries in tmp_path."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import filelock
import pytest

import zoo
import zoo.hub.store
from zoo.hub import ModelRegistry, RegistryError

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("registry_root")


def entry_files(root: Path, name: str) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((root / name).iterdir())}


# -- integrity -----------------------------------------------------------------------------------------------


def test_truncated_weights(registry_root, tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    path = registry_root / "m" / "weights.safetensors"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(RegistryError, match=r"entry 'm'.*truncated: \d+ bytes"):
        zoo.load("m")
    with pytest.raises(RegistryError, match="truncated"):
        zoo.verify_pretrained("m")


def test_checksum_mismatch(registry_root, tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    path = registry_root / "m" / "weights.safetensors"
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF  # a weight's byte: same size, other content
    path.write_bytes(bytes(data))
    with pytest.raises(RegistryError, match="entry 'm': sha256 mismatch"):
        zoo.load("m")
    assert zoo.load("m", verify=False) is not None  # the size and tensor list still match


def test_card_that_does_not_match_the_weights(registry_root, tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    card_file = registry_root / "m" / "card.json"
    good = json.loads(card_file.read_text())

    wrong_kwargs = json.loads(json.dumps(good))
    wrong_kwargs["model_kwargs"] = {"base_width": 8}
    card_file.write_text(json.dumps(wrong_kwargs))
    with pytest.raises(RegistryError, match="entry 'm': the weights in .* do not fit the model its card describes"):
        zoo.verify_pretrained("m")
    with pytest.raises(RegistryError, match="do not fit"):
        zoo.load("m")

    wrong_tensors = json.loads(json.dumps(good))
    key = sorted(wrong_tensors["weights"]["tensors"])[0]
    wrong_tensors["weights"]["tensors"][key][1] = [1, 2, 3]
    card_file.write_text(json.dumps(wrong_tensors))
    with pytest.raises(RegistryError, match=f"card does not match the weights.*{key}"):
        zoo.load("m")

    card_file.write_text(json.dumps(good)[:50])
    with pytest.raises(zoo.WeightsError, match="not valid JSON"):
        zoo.load("m")


def test_failed_save_changes_nothing(registry_root, tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    before = entry_files(registry_root, "m")
    # A card that describes another network than the weights: refused at validation, before the swap.
    with pytest.raises(RegistryError, match="do not fit"):
        zoo.save_pretrained(tiny_unet(setup="depth"), "m", overwrite=True, card={"model_kwargs": {"base_width": 8}})
    with pytest.raises(ValueError, match="format"):
        zoo.save_pretrained(tiny_unet(), "m", overwrite=True, format="pickle")
    assert entry_files(registry_root, "m") == before
    assert list((registry_root / ".staging").iterdir()) == []
    assert zoo.list_pretrained() == ["m"]
    zoo.verify_pretrained("m")


_WORKER = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    import torch, zoo
    root, me, go = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    torch.manual_seed(int(me))
    model = zoo.create_model("unet", setup="rgb", base_width=4)
    Path(sys.argv[3] + "." + me).touch()
    while not go.exists():
        time.sleep(0.01)
    out = []
    for name in ("shared", "own-" + me):
        try:
            zoo.save_pretrained(model, name, root=root)
            out.append(name + ":saved")
        except zoo.RegistryError as exc:
            out.append(name + ":refused:" + str(exc).replace(chr(10), " "))
    print("|".join(out))
""")


def test_two_processes_saving_at_once(tmp_path):
    root, go = tmp_path / "reg", tmp_path / "go"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WORKER, str(root), str(i), str(go)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in (1, 2)
    ]
    deadline = time.time() + 120
    while not all(Path(f"{go}.{i}").exists() for i in (1, 2)):
        assert time.time() < deadline and all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        time.sleep(0.05)
    go.touch()
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    results = [o[0].strip().split("|") for o in outs]
    shared = sorted(r[0].split(":")[1] for r in results)
    assert shared == ["refused", "saved"], results
    assert all("already exists" in r[0] for r in results if "refused" in r[0])
    assert all(r[1].endswith(":saved") for r in results)
    registry = ModelRegistry(root)
    assert registry.names() == ["own-1", "own-2", "shared"]
    for name in registry.names():
        registry.verify(name)
    assert list((root / ".staging").iterdir()) == []


def test_readers_and_writers_hold_the_filelock(registry_root, tiny_unet):
    # The store's lock is filelock's lock on ROOT/.lock (on every platform; no fcntl): whoever holds it with
    # filelock keeps the store out, and the store, reading or writing, keeps them out.
    zoo.save_pretrained(tiny_unet(), "m")
    store = ModelRegistry()
    probe = filelock.FileLock(registry_root / ".lock", timeout=0)
    for exclusive in (True, False):
        with store._lock(exclusive=exclusive), pytest.raises(filelock.Timeout):
            probe.acquire()
        with probe:  # free again once the store lets go
            pass
    assert "fcntl" not in Path(zoo.hub.store.__file__).read_text()


def test_leftovers_of_interrupted_writes_are_swept(registry_root, tiny_unet):
    stale = registry_root / ".staging" / "m.crashed"
    stale.mkdir(parents=True)
    (stale / "weights.safetensors").write_bytes(b"partial")
    os.utime(stale, (0, 0))
    fresh = registry_root / ".staging" / "n.in-progress"
    fresh.mkdir()
    zoo.save_pretrained(tiny_unet(), "m")
    assert not stale.exists() and fresh.exists()
    assert zoo.list_pretrained() == ["m"]  # staging folders are never entries


def test_read_only_registry_can_be_read(registry_root, monkeypatch, tiny_unet):
    import builtins

    zoo.save_pretrained(tiny_unet(), "m")

    def read_only_open(file, mode="r", *args, **kwargs):  # what a read-only mount answers
        if str(file).endswith(".lock") and mode != "r":
            raise PermissionError(13, "Read-only file system", str(file))
        return builtins.open(file, mode, *args, **kwargs)

    monkeypatch.setattr(zoo.hub.store, "open", read_only_open, raising=False)
    assert zoo.load("m").setup == "rgb"  # locked through a read-only descriptor
    with ModelRegistry()._lock(exclusive=False), pytest.raises(filelock.Timeout):
        filelock.FileLock(registry_root / ".lock", timeout=0).acquire()  # a writer elsewhere would wait
    (registry_root / ".lock").unlink()
    assert zoo.load("m").setup == "rgb"  # no lock file at all: nobody can be writing
    with pytest.raises(RegistryError, match="cannot write to the model registry at .*Read-only"):
        zoo.save_pretrained(tiny_unet(), "n")
    assert list((registry_root / ".staging").iterdir()) == []
    assert zoo.list_pretrained() == ["m"]


def test_a_sweep_never_takes_a_save_that_is_opening_its_folder(registry_root, tiny_unet, monkeypatch):
    # The window that made test_two_processes_saving_at_once flaky under load: a save has made its staging
    # folder's .owner but not locked it yet, and another writer sweeps. Here the other writer is a thread (flock
    # locks of two open files conflict within a process too); it must wait for the registry's lock, not take the
    # folder for a dead writer's.
    import builtins
    import threading

    import zoo.hub.staging as staging

    store = ModelRegistry()
    others: list[threading.Thread] = []

    def other_writer_sweeps():
        with store._lock(exclusive=True):
            staging.sweep(store.root / ".staging", store.root)

    def open_then_let_another_writer_sweep(path, mode="r", *args, **kw):
        handle = builtins.open(path, mode, *args, **kw)
        if str(path).endswith(staging.OWNER_FILE) and mode == "a+" and not others:  # the save's own .owner
            others.append(threading.Thread(target=other_writer_sweeps))
            others[0].start()
            others[0].join(timeout=2.0)  # before the fix it swept the folder here; now it waits for the lock
        return handle

    monkeypatch.setattr(staging, "open", open_then_let_another_writer_sweep, raising=False)
    zoo.save_pretrained(tiny_unet(), "m")
    assert others, "the save did not open a staging folder"
    others[0].join(timeout=30)  # it sweeps once the save has released the registry's lock
    assert not others[0].is_alive()
    store.verify("m")
    assert store.names() == ["m"]
    assert list((store.root / ".staging").iterdir()) == []
