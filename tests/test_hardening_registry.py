"""Registry findings of the fuzz suite (tests/fuzz/test_fuzz_registry.py), each as a regression test."""

from __future__ import annotations

import json

import pytest

import zoo
from zoo.hub import RegistryError

pytestmark = pytest.mark.usefixtures("registry_root")


@pytest.mark.parametrize("entry", [None, 3, "float32", {"dtype": "float32"}])
def test_a_card_listing_a_tensor_as_garbage_is_refused_not_a_crash(registry_root, tiny_unet, entry):
    # before: TypeError ('NoneType' object is not iterable) from the manifest comparison
    zoo.save_pretrained(tiny_unet(), "m")
    path = registry_root / "m" / "card.json"
    card = json.loads(path.read_text())
    first = sorted(card["weights"]["tensors"])[0]
    card["weights"]["tensors"][first] = entry
    path.write_text(json.dumps(card))
    for action in (zoo.load, zoo.verify_pretrained):
        with pytest.raises(RegistryError, match=rf"registry entry 'm': the card does not match .*{first}: card"):
            action("m")
    assert zoo.list_pretrained() == ["m"]  # the card itself reads: listed, and refused where weights are used
