"""zoo.hub, the public API: save/load round trips, where the registry is, listing, searching, removing, names, and
what ``zoo`` and ``zoo.hub`` export; the hub never imports the engine. Every registry lives in tmp_path."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import zoo
import zoo.hub
from sne_kornia.normals.estimate import DEFAULT_METHOD
from zoo.hub import CARD_FORMAT, ENV_VAR, ModelCard, ModelNotFoundError, RegistryError, check_name, default_root

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("registry_root")


# -- round trips ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["safetensors", "torch"])
def test_save_load_roundtrip(registry_root, fmt, tiny_unet, road_inputs):
    model = tiny_unet(setup="sne-rgbd", sne={"kernel": "sobel"}).eval()
    card = zoo.save_pretrained(
        model,
        "Tiny-UNet",
        format=fmt,
        card={
            "description": "a test",
            "dataset": "synthetic",
            "scores": {"test": {"fscore": 0.5}},
            "input": {"size": [32, 48]},
        },
    )
    assert card.name == "tiny-unet" and card.format == CARD_FORMAT
    assert card.architecture == "unet" and card.setup == "sne-rgbd" and card.num_classes == 2
    assert card.model_kwargs == {"base_width": 4}
    assert card.sne["kernel"] == "sobel" and card.sne["official"] is False
    assert card.input["rgb_normalization"] == "imagenet" and card.input["size"] == [32, 48]
    assert card.weights["format"] == fmt and len(card.weights["sha256"]) == 64
    assert card.num_parameters == zoo.count_parameters(model.net)
    assert set(card.weights["tensors"]) == set(model.net.state_dict())
    assert card.created and card.versions["torch"]

    loaded = zoo.load("tiny-unet")
    assert not loaded.training and loaded.card.name == "tiny-unet"
    assert loaded.sne.kernel == "sobel"
    x = road_inputs()
    torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)
    # create_model(weights=NAME) resolves registry names too.
    again = zoo.create_model(
        "unet", setup="sne-rgbd", base_width=4, sne={"kernel": "sobel"}, weights="tiny-unet"
    ).eval()
    torch.testing.assert_close(again(x), model(x), rtol=0, atol=0)
    assert zoo.get_card("TINY-UNET").description == "a test"
    on_disk = json.loads((registry_root / "tiny-unet" / "card.json").read_text())
    assert on_disk["weights"]["sha256"] == card.weights["sha256"]


def test_load_with_model_kwargs_replaces_the_card_record(tiny_unet, road_inputs):
    model = tiny_unet(setup="sne-rgbd").eval()
    zoo.save_pretrained(model, "tiny")
    options = {"rgb_normalization": "none", "depth_scale": 0.5, "sne": {"kernel": "sobel"}}
    loaded = zoo.load("tiny", model_kwargs=options)
    assert loaded.rgb_normalization == "none" and loaded.depth_scale == 0.5 and loaded.sne.kernel == "sobel"
    assert loaded.card.input["rgb_normalization"] == "none" and loaded.card.sne == {"kernel": "sobel"}
    torch.testing.assert_close(loaded.net.state_dict(), model.net.state_dict(), rtol=0, atol=0)
    x = road_inputs()
    assert not torch.equal(loaded(x), model(x))  # other normalisation and normals: another input
    assert zoo.get_card("tiny").input["rgb_normalization"] == "imagenet"  # the stored card is unchanged
    with pytest.raises(RegistryError, match="registry entry 'tiny'"):
        zoo.load("tiny", model_kwargs={"base_width": 8})  # another network: the weights do not fit
    with pytest.raises(ValueError, match="model_kwargs must be a dict"):
        zoo.load("tiny", model_kwargs=[("base_width", 8)])


def test_roots_env_xdg_and_argument(tmp_path, monkeypatch, tiny_unet):
    monkeypatch.delenv(ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_root() == tmp_path / "xdg" / "sne-kornia" / "models"
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "env"))
    assert default_root() == tmp_path / "env"
    zoo.save_pretrained(tiny_unet(), "a", root=tmp_path / "arg")
    assert zoo.list_pretrained(root=tmp_path / "arg") == ["a"]
    assert zoo.list_pretrained() == []  # the env folder was not written
    assert not (tmp_path / "xdg").exists()


def test_list_search_remove(tiny_unet):
    zoo.save_pretrained(tiny_unet(), "unet-rgb-kitti", card={"dataset": "kitti"})
    zoo.save_pretrained(tiny_unet(setup="rgbd"), "unet-rgbd-r2d", card={"dataset": "r2d"})
    assert zoo.list_pretrained() == ["unet-rgb-kitti", "unet-rgbd-r2d"]
    assert zoo.list_pretrained("*r2d") == ["unet-rgbd-r2d"]
    assert [c.name for c in zoo.search_pretrained(dataset="KITTI")] == ["unet-rgb-kitti"]
    assert [c.name for c in zoo.search_pretrained(architecture="unet", setup="rgbd")] == ["unet-rgbd-r2d"]
    assert zoo.search_pretrained(architecture="roadseg") == []
    zoo.remove_pretrained("unet-rgb-kitti")
    assert zoo.list_pretrained() == ["unet-rgbd-r2d"]
    with pytest.raises(ModelNotFoundError, match="unet-rgbd-r2d"):
        zoo.remove_pretrained("unet-rgb-kitti")


def test_unknown_names_list_close_matches(tiny_unet):
    zoo.save_pretrained(tiny_unet(), "sne-roadseg-kitti")
    with pytest.raises(ModelNotFoundError, match="did you mean sne-roadseg-kitti") as info:
        zoo.load("sne-roadseg-kiti")
    assert isinstance(info.value, KeyError) and "'no model" not in str(info.value)
    with pytest.raises(zoo.WeightsError, match="no such file, and no entry 'sne-roadseg-kiti'.*did you mean"):
        zoo.create_model("unet", setup="rgb", weights="sne-roadseg-kiti")
    with pytest.raises(zoo.WeightsError, match="backbone_weights 'imagenet-resnet18'"):
        zoo.create_model("roadseg", setup="rgb", backbone="resnet18", backbone_weights="imagenet-resnet18")


@pytest.mark.parametrize("bad", ["", "../x", ".hidden", "a/b", "x" * 101, "a b", "name."])
def test_bad_names(bad):
    with pytest.raises(ValueError, match="invalid registry name"):
        check_name(bad)


def test_save_refuses_existing_name_and_foreign_models(tiny_unet):
    zoo.save_pretrained(tiny_unet(), "m")
    with pytest.raises(RegistryError, match="already exists"):
        zoo.save_pretrained(tiny_unet(), "m")
    zoo.save_pretrained(tiny_unet(setup="depth"), "m", overwrite=True)
    assert zoo.get_card("m").setup == "depth"
    with pytest.raises(zoo.WeightsError, match=r"registry entry 'm'.*zoo.load\('m'\)"):
        zoo.create_model("unet", setup="rgb", base_width=4, weights="m")  # the entry is a depth model
    with pytest.raises(ValueError, match="SegmentationModel"):
        zoo.save_pretrained(torch.nn.Conv2d(3, 2, 1), "conv")
    with pytest.raises(ValueError, match="unknown model card fields"):
        zoo.save_pretrained(tiny_unet(), "n", card={"colour": "red"})
    with pytest.raises(ValueError, match="card's setup 'rgb' contradicts the model, whose setup is 'depth'"):
        zoo.save_pretrained(tiny_unet(setup="depth"), "n", card={"setup": "rgb"})
    # Another entry's card as a template: its description and training carry over, not its weights record.
    zoo.save_pretrained(tiny_unet(), "src", card={"description": "template", "dataset": "kitti"})
    copy = zoo.save_pretrained(
        tiny_unet(setup="sne-depth"),
        "copy",
        card=zoo.get_card("src").__class__(**{**zoo.get_card("src").to_dict(), "setup": "sne-depth", "sne": None}),
    )
    assert copy.description == "template" and copy.dataset == "kitti" and copy.sne["method"] == DEFAULT_METHOD
    assert copy.name == "copy" and copy.setup == "sne-depth" and zoo.load("copy").setup == "sne-depth"


def test_card_from_dict_errors():
    with pytest.raises(zoo.WeightsError, match="unknown fields"):
        ModelCard.from_dict({"name": "a", "bogus": 1})
    with pytest.raises(zoo.WeightsError, match="unsupported card format"):
        ModelCard.from_dict({"name": "a", "format": "sne-kornia-model-card/9"})
    with pytest.raises(zoo.WeightsError, match="kind must be one of"):
        ModelCard.from_dict({"name": "a", "kind": "weights"})


def test_missing_paths_still_read_as_files(tmp_path):
    with pytest.raises(zoo.WeightsError, match="weights file not found"):
        zoo.create_model("unet", setup="rgb", weights=str(tmp_path / "missing.pth"))
    with pytest.raises(zoo.WeightsError, match="not found"):
        zoo.create_model("roadseg", setup="rgb", backbone="resnet18", backbone_weights=str(tmp_path / "r18.pth"))


# -- the package's boundaries ------------------------------------------------------------------------------------


def test_public_names_are_the_same_objects_in_zoo_and_zoo_hub():
    for name in zoo.hub.__all__:
        assert getattr(zoo.hub, name) is not None, name
    shared = set(zoo.__all__) & set(zoo.hub.__all__)
    assert {"load", "save_pretrained", "import_weights", "ModelRegistry", "ModelCard", "RegistryError"} <= shared
    assert all(getattr(zoo, n) is getattr(zoo.hub, n) for n in shared)
    assert issubclass(zoo.hub.ModelRegistry, zoo.hub.WeightsStore)


def _imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def test_zoo_never_imports_the_engine(tmp_path):
    # Read from the source, function bodies included: an import hidden in a function is an import too.
    offenders = {
        str(p.relative_to(REPO)): sorted(m for m in _imported_modules(p) if m.startswith("sne_kornia.engine"))
        for p in sorted((REPO / "zoo").rglob("*.py"))
    }
    assert {p: m for p, m in offenders.items() if m} == {}
    # And at run time: saving, reading, checking and importing weights load no engine module.
    script = (
        "import sys, torch, zoo\n"
        "root = sys.argv[1]\n"
        "model = zoo.create_model('unet', setup='rgb', base_width=4)\n"
        "zoo.save_pretrained(model, 'm', root=root)\n"
        "zoo.load('m', root=root); zoo.verify_pretrained('m', root=root)\n"
        "torch.save(model.net.state_dict(), root + '/unet.pt')\n"
        "zoo.import_weights(root + '/unet.pt', 'n', arch='unet', setup='rgb', model_kwargs={'base_width': 4},"
        " root=root)\n"
        "print(sorted(m for m in sys.modules if m.startswith('sne_kornia.engine')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=REPO
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
