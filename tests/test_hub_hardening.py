"""zoo.hub hardening (#10.6, #10.11, #10.12): weights files inside their entry, full disks and Ctrl-C during a
write (one clear error, nothing changed), the swap never split, leftovers of killed saves swept (never a live
writer's), one unreadable card hiding no other entry, empty imports naming their file. Registries in tmp_path."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import safetensors.torch
import torch

import zoo
from sne_kornia.cli import main
from zoo.hub import ModelRegistry, RegistryError
from zoo.hub.errors import RegistryInterrupted, RegistryWarning, RegistryWriteError

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("registry_root")


def entry_files(root: Path, name: str) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((root / name).iterdir())}


def staged(root: Path) -> list[str]:
    staging = root / ".staging"
    return sorted(p.name for p in staging.iterdir()) if staging.is_dir() else []


# -- #10.6: a card's weights file lies in its entry -------------------------------------------------------------


@pytest.mark.parametrize("file", ["../../x.safetensors", "ABSOLUTE", "./../../x.safetensors"])
def test_weights_file_outside_the_entry_is_refused(registry_root, tmp_path, tiny_unet, file):
    zoo.save_pretrained(tiny_unet(), "m")
    entry = registry_root / "m"
    outside = tmp_path / "x.safetensors"
    os.rename(entry / "weights.safetensors", outside)  # the same bytes: size and sha256 match the card
    card = json.loads((entry / "card.json").read_text())
    card["weights"]["file"] = str(outside) if file == "ABSOLUTE" else file
    (entry / "card.json").write_text(json.dumps(card))
    for action in (zoo.load, zoo.verify_pretrained, zoo.get_card):
        with pytest.raises(
            zoo.WeightsError,
            match=r"card.json is invalid: .*weights.file must be the name of a "
            r"file in the entry's own folder",
        ):
            action("m")


def test_weights_file_linked_out_of_the_entry_is_refused(registry_root, tmp_path, tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    weights = registry_root / "m" / "weights.safetensors"
    outside = tmp_path / "elsewhere.safetensors"
    os.rename(weights, outside)
    weights.symlink_to(outside)
    with pytest.raises(RegistryError, match="resolves to .*elsewhere.safetensors, outside the entry's folder"):
        zoo.load("m")
    with pytest.raises(RegistryError, match="outside the entry's folder"):
        zoo.verify_pretrained("m")


def test_a_card_cannot_name_its_weights_file(tiny_unet):
    with pytest.raises(ValueError, match="set by the registry"):
        zoo.save_pretrained(tiny_unet(), "n", card={"weights": {"file": "../x.safetensors"}})
    with pytest.raises(ValueError, match="weights.file must be the name of a file"):
        zoo.ModelCard(name="n", weights={"file": "/etc/passwd"})
    assert zoo.list_pretrained() == []


# -- #10.11: full disk and Ctrl-C while writing -------------------------------------------------------------------

_SAFETENSORS_FULL = (
    'Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "No space left on device" })'
)


def _failing_writer(failure: BaseException):
    def write(tensors, path, *args, **kwargs):
        Path(path).write_bytes(b"\0" * 64)  # a partial file, as a full disk leaves
        raise failure

    return write


@pytest.mark.parametrize("how", ["oserror", "safetensors", "torch", "fsync"])
def test_full_disk_is_one_clear_error_and_changes_nothing(registry_root, monkeypatch, tiny_unet, how):
    zoo.save_pretrained(tiny_unet(), "m")
    before = entry_files(registry_root, "m")
    fmt = "torch" if how == "torch" else "safetensors"
    with monkeypatch.context() as patch:
        if how == "oserror":
            patch.setattr(
                safetensors.torch, "save_file", _failing_writer(OSError(errno.ENOSPC, "No space left on device"))
            )
        elif how == "safetensors":
            patch.setattr(
                safetensors.torch, "save_file", _failing_writer(safetensors.SafetensorError(_SAFETENSORS_FULL))
            )
        elif how == "torch":  # torch.save says only "unexpected pos": the free space tells
            patch.setattr(
                torch,
                "save",
                _failing_writer(RuntimeError("[enforce fail at inline_container.cc:626] . unexpected pos 64 vs 0")),
            )
            patch.setattr("zoo.hub.staging.shutil.disk_usage", lambda p: type("Usage", (), {"free": 1024})())
        else:

            def fsync(fd):
                raise OSError(errno.ENOSPC, "No space left on device")

            patch.setattr(os, "fsync", fsync)
        with pytest.raises(RegistryWriteError) as info:
            zoo.save_pretrained(tiny_unet(setup="depth"), "m", overwrite=True, format=fmt)
    err = info.value
    assert isinstance(err, OSError) and isinstance(err, RegistryError) and err.errno == errno.ENOSPC
    message = str(err)
    assert "\n" not in message and "Traceback" not in message
    weights = registry_root / "m" / ("weights.pt" if fmt == "torch" else "weights.safetensors")
    assert f"writing {weights} failed" in message
    assert "no space left on device" in message.lower() and "The registry was not changed" in message
    assert entry_files(registry_root, "m") == before and staged(registry_root) == []
    zoo.verify_pretrained("m")


def test_ctrl_c_while_writing_changes_nothing(registry_root, monkeypatch, tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    before = entry_files(registry_root, "m")
    monkeypatch.setattr(safetensors.torch, "save_file", _failing_writer(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt) as info:  # (a bare KeyboardInterrupt would end the pytest session)
        zoo.save_pretrained(tiny_unet(setup="depth"), "m", overwrite=True)
    assert isinstance(info.value, RegistryInterrupted)
    assert "interrupted while writing registry entry 'm'" in str(info.value) and "not changed" in str(info.value)
    assert entry_files(registry_root, "m") == before and staged(registry_root) == []


@pytest.fixture
def ctrl_c_raises():
    """SIGINT as a terminal user has it (KeyboardInterrupt). A process that a shell without job control starts in
    the background (``make test &``, nohup) inherits SIGINT *ignored*, where Ctrl-C never raises anything."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _sigint_after_moving_out(registry_root, patch):
    real_rename = os.rename

    def rename(src, dst):  # Ctrl-C right after the old entry was moved out, before the new one is moved in
        real_rename(src, dst)
        if Path(src) == registry_root / "m":
            os.kill(os.getpid(), signal.SIGINT)

    patch.setattr(os, "rename", rename)


def test_ctrl_c_during_the_swap_waits_for_it(registry_root, monkeypatch, tiny_unet, ctrl_c_raises):
    zoo.save_pretrained(tiny_unet(), "m")
    with monkeypatch.context() as patch, pytest.raises(KeyboardInterrupt) as info:
        _sigint_after_moving_out(registry_root, patch)
        zoo.save_pretrained(tiny_unet(setup="depth"), "m", overwrite=True)
    assert isinstance(info.value, RegistryInterrupted) and "after registry entry 'm' was saved" in str(info.value)
    assert zoo.get_card("m").setup == "depth" and zoo.verify_pretrained("m")
    assert staged(registry_root) == []


def test_an_ignored_sigint_during_the_swap_changes_nothing(registry_root, monkeypatch, tiny_unet):
    # where the user's process ignores SIGINT, the held-back signal is dropped as the process would have dropped it
    zoo.save_pretrained(tiny_unet(), "m")
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with monkeypatch.context() as patch:
            _sigint_after_moving_out(registry_root, patch)
            zoo.save_pretrained(tiny_unet(setup="depth"), "m", overwrite=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert zoo.get_card("m").setup == "depth" and zoo.verify_pretrained("m")
    assert staged(registry_root) == []


def test_a_failed_swap_puts_the_old_entry_back(registry_root, monkeypatch, tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    before = entry_files(registry_root, "m")
    real_rename = os.rename

    def rename(src, dst):
        if Path(dst) == registry_root / "m" and Path(src).parent.name == ".staging":
            raise PermissionError(errno.EACCES, "Permission denied")
        real_rename(src, dst)

    with (
        monkeypatch.context() as patch,
        pytest.raises(RegistryWriteError, match="Permission denied. The registry was not changed"),
    ):
        patch.setattr(os, "rename", rename)
        zoo.save_pretrained(tiny_unet(setup="depth"), "m", overwrite=True)
    assert entry_files(registry_root, "m") == before and staged(registry_root) == []


def test_cli_import_reports_a_full_disk_and_ctrl_c_in_one_line(tmp_path, monkeypatch, capsys, tiny_unet):
    state_file = tmp_path / "unet.pt"
    torch.save(tiny_unet().net.state_dict(), state_file)
    argv = [
        "zoo",
        "import",
        str(state_file),
        "--as",
        "u",
        "--arch",
        "unet",
        "--setup",
        "rgb",
        "--model-kwargs",
        '{"base_width": 4}',
    ]
    for failure, expected in (
        (OSError(errno.ENOSPC, "No space left on device"), "No space left on device"),
        (KeyboardInterrupt(), "interrupted (Ctrl-C): interrupted while writing"),
    ):
        monkeypatch.setattr(safetensors.torch, "save_file", _failing_writer(failure))
        try:
            code = main(argv)
        except BaseException as exc:  # noqa: B036 (what the user would see as a traceback)
            code = repr(exc)
        assert code == 2
        out, err = capsys.readouterr()
        assert err.count("\n") == 1 and err.startswith("sne-kornia zoo import: ") and expected in err, err
        assert "Traceback" not in out + err and zoo.list_pretrained() == []


# -- #10.12: leftovers of killed saves, unreadable cards, empty files ------------------------------------------

_KILLED_SAVE = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    import safetensors.torch, torch, zoo

    def write_then_die(tensors, path, *args, **kwargs):
        Path(path).write_bytes(b"\\0" * (1 << 20))  # a megabyte written, then the process is killed
        os.kill(os.getpid(), signal.SIGKILL)

    safetensors.torch.save_file = write_then_die
    zoo.save_pretrained(zoo.create_model("unet", setup="rgb", base_width=4), "m", root=sys.argv[1])
""")

_LIVE_WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from zoo.hub.staging import StagedFolder

    root, ready, go = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    with StagedFolder(root / ".staging", "live") as staged:
        (staged.path / "weights.safetensors").write_bytes(b"\\0" * 1000)
        ready.touch()
        while not go.exists():
            time.sleep(0.02)
""")


def _python(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs
    )


def test_a_killed_save_is_swept_at_the_next_save(registry_root, tiny_unet):
    proc = _python(_KILLED_SAVE, str(registry_root))
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == -signal.SIGKILL, err
    (left,) = staged(registry_root)
    assert sum(f.stat().st_size for f in (registry_root / ".staging" / left).iterdir()) >= 1 << 20
    zoo.save_pretrained(tiny_unet(), "n")  # a fresh leftover (no age rule): its writer is gone
    assert staged(registry_root) == [] and zoo.list_pretrained() == ["n"]


def test_a_live_writers_staging_is_never_swept(registry_root, tmp_path, tiny_unet):
    ready, go = tmp_path / "ready", tmp_path / "go"
    proc = _python(_LIVE_WRITER, str(registry_root), str(ready), str(go))
    deadline = time.time() + 300
    while not ready.exists():
        assert proc.poll() is None and time.time() < deadline, proc.communicate()
        time.sleep(0.05)
    try:
        zoo.save_pretrained(tiny_unet(), "n")
        zoo.remove_pretrained("n")  # removals sweep too
        (live,) = staged(registry_root)
        assert live.startswith("live~write~") and (registry_root / ".staging" / live / "weights.safetensors").exists()
    finally:
        go.touch()
        proc.communicate(timeout=60)
    assert proc.returncode == 0 and staged(registry_root) == []  # the writer cleans up after itself


def test_an_overwrite_killed_mid_swap_gets_its_entry_back(registry_root, tiny_unet):
    zoo.save_pretrained(tiny_unet(setup="depth"), "m")
    trash = registry_root / ".staging" / "m~old~killed"
    trash.mkdir()
    os.rename(registry_root / "m", trash / "m")  # what a save killed between its two renames leaves
    assert zoo.list_pretrained() == []
    with pytest.warns(RegistryWarning, match="'m': an overwrite of it was killed .* moved back"):
        zoo.save_pretrained(tiny_unet(), "n")
    assert zoo.list_pretrained() == ["m", "n"] and zoo.get_card("m").setup == "depth"
    zoo.verify_pretrained("m")
    assert staged(registry_root) == []


def test_one_unreadable_card_hides_no_other_entry(registry_root, capsys, tiny_unet):
    for name in ("a", "b", "c"):
        zoo.save_pretrained(tiny_unet(), name)
    bad = registry_root / "b" / "card.json"
    bad.write_text("{ not json")
    with pytest.warns(RegistryWarning, match=f"skipping registry entry 'b': model card {bad} is unreadable"):
        assert zoo.list_pretrained() == ["a", "c"]
    with pytest.warns(RegistryWarning, match="'b'"):
        assert [c.name for c in zoo.search_pretrained(architecture="unet")] == ["a", "c"]
    with pytest.warns(RegistryWarning, match="'b'"):
        assert zoo.list_pretrained(kind="model") == ["a", "c"]
    cards, unreadable = ModelRegistry().scan()
    assert [c.name for c in cards] == ["a", "c"] and list(unreadable) == ["b"] and str(bad) in unreadable["b"]

    assert main(["zoo", "list", "--entries"]) == 0
    out, err = capsys.readouterr()
    assert "2 entries (1 more unreadable: b)" in out and "\na " in out and "\nc " in out
    assert "left out registry entry 'b'" in err and str(bad) in err and "zoo verify b" in err
    assert main(["zoo", "list", "--entries", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)["registry"]
    assert [e["name"] for e in payload["entries"]] == ["a", "c"] and payload["unreadable"][0]["name"] == "b"
    assert main(["zoo", "verify"]) == 2  # verify still reports it
    assert "b: FAILED" in capsys.readouterr().out


@pytest.mark.parametrize("fmt", ["pt", "safetensors"])
@pytest.mark.parametrize("how", ["plain", "described", "backbone"])
def test_importing_an_empty_file_names_it(tmp_path, fmt, how):
    path = tmp_path / f"empty.{fmt}"
    if fmt == "pt":
        torch.save({}, path)
    else:
        safetensors.torch.save_file({}, str(path))
    kwargs = {"plain": {}, "described": {"arch": "unet", "setup": "rgb"}, "backbone": {"backbone": True}}[how]
    with pytest.raises(zoo.WeightsError, match=f"weights file {path} holds no tensors"):
        zoo.import_weights(path, "x", **kwargs)
    assert zoo.list_pretrained() == []


def test_import_errors_name_the_file(tmp_path, tiny_unet):
    path = tmp_path / "depth-unet.pt"
    torch.save(tiny_unet(setup="depth").net.state_dict(), path)
    with pytest.raises(zoo.WeightsError, match=f"weights from {path} do not fit UNet: shape mismatch"):
        zoo.import_weights(path, "x", arch="unet", setup="rgb", model_kwargs={"base_width": 4})
    with pytest.raises(zoo.WeightsError, match=f"{path}: not a ResNet, VGG or DenseNet"):
        zoo.import_weights(path, "x", backbone=True)
