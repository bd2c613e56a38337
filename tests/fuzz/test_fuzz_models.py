"""Fuzz: zoo models (``SegmentationModel`` forward) for every network x setup at random small sizes and batches,
in eval and train mode, with random inputs: RGB as float or uint8, depth with zeros, negatives, NaN, inf and huge
values, camera matrices valid or broken (singular, non-finite, overflowing float32, of the wrong shape, batch or
dtype, nested lists), inputs missing or of mismatched sizes.

Properties: a clear error (``ValueError`` -- kornia's ``ShapeError`` is one -- or ``TypeError``) naming what is
wrong, exactly where the contract says so, else logits ``(B, num_classes, H, W)`` at the input size that are
finite; in train mode their gradients reach the parameters and are finite.

Models are built once per (network, setup) with the cheapest backbone, a few kept at a time (two cores, little
memory); the default profile runs a handful of cases, ``long`` forty times as many.
"""

from __future__ import annotations

import math
import re
from collections import OrderedDict

import numpy as np
import pytest
import torch
from fuzz_support import scaled
from hypothesis import given, settings
from hypothesis import strategies as st

import zoo
from zoo.setups import SETUP_NEEDS

PAIRS = [(name, setup) for name in zoo.list_models() for setup in zoo.supported_setups(name)]
SPECIAL = (0.0, -1.0, math.nan, math.inf, -math.inf, 1e30, 1e-30)
_CACHE: OrderedDict[tuple[str, str], torch.nn.Module] = OrderedDict()
_KEEP = 3


def _smallest_backbone(name: str) -> str | None:
    entry = zoo.get_entry(name)
    options = [b for b in entry.backbones if not b.startswith("<")]
    if not options:
        return entry.default_backbone

    def cost(b: str):
        numbers = [int(n) for n in re.findall(r"\d+", b)]
        return (0 if ("tiny" in b or "small" in b) else 1, numbers[0] if numbers else 0, len(b))

    return min(options, key=cost)


def _model(name: str, setup: str) -> torch.nn.Module:
    key = (name, setup)
    if key not in _CACHE:
        torch.manual_seed(0)
        _CACHE[key] = zoo.create_model(name, setup=setup, backbone=_smallest_backbone(name))
        while len(_CACHE) > _KEEP:
            _CACHE.popitem(last=False)
    _CACHE.move_to_end(key)
    return _CACHE[key]


REFUSE, VALID = "refuse", "valid"


@st.composite
def camera(draw, b: int):
    """``(camera_matrix or None, expectation)`` for a batch of ``b``."""
    kind = draw(st.sampled_from(["valid"] * 8 + ["singular", "non-finite", "overflow", "(2, 9)", "batch", "bool",
                                                 "int", "list", "missing"]))  # fmt: skip
    k = torch.tensor([[draw(st.floats(5.0, 500.0)), 0.0, 8.0], [0.0, draw(st.floats(5.0, 500.0)), 6.0], [0, 0, 1.0]])
    if kind == "valid":
        n = draw(st.sampled_from([0, 1, b]))
        return (k if n == 0 else k.expand(n, 3, 3)), VALID, kind
    if kind == "singular":
        k[0, 0] = 0.0
    elif kind == "non-finite":
        k[1, 2] = math.nan
    elif kind == "overflow":
        k = k.double()
        k[0, 0] = 1e39
    elif kind == "(2, 9)":
        return torch.zeros(2, 9), REFUSE, kind
    elif kind == "batch":
        return k.expand(b + 2, 3, 3), REFUSE, kind
    elif kind in ("bool", "int"):
        return k.to(torch.bool if kind == "bool" else torch.int64), REFUSE, kind
    elif kind == "list":
        return k.tolist(), VALID, kind  # nested lists are taken (converted), as documented
    elif kind == "missing":
        return None, REFUSE, kind
    return k, REFUSE, kind


@st.composite
def cases(draw):
    name, setup = draw(st.sampled_from(PAIRS))
    b = draw(st.sampled_from([0, 1, 1, 2]))
    h, w = draw(st.integers(1, 40)), draw(st.integers(1, 40))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    rgb = torch.from_numpy(rng.random((b, 3, h, w), dtype=np.float32))
    if draw(st.integers(0, 4)) == 0:
        rgb = (rgb * 255).to(torch.uint8)  # converted, as documented
    depth = rng.uniform(2.0, 60.0, (b, 1, h, w))
    share = draw(st.sampled_from([0.0, 0.0, 0.1, 0.5, 1.0]))
    special = rng.random(depth.shape) < share
    depth[special] = rng.choice(np.array(SPECIAL), int(special.sum()))
    depth = torch.from_numpy(depth).to(draw(st.sampled_from([torch.float32, torch.float64])))
    k, k_expect, k_kind = draw(camera(b))
    expect = k_expect if setup.startswith("sne") else VALID  # other setups ignore the matrix
    damage = draw(st.sampled_from([None] * 8 + ["no rgb", "no depth", "rgb size", "rgb batch", "depth int"]))
    needs_rgb, needs_depth = "rgb" in SETUP_NEEDS[setup], "depth" in SETUP_NEEDS[setup]
    if damage == "no rgb":
        rgb, expect = None, REFUSE if needs_rgb else expect
    elif damage == "no depth":
        depth, expect = None, REFUSE if needs_depth else expect
    elif damage == "rgb size" and w > 1:  # a width of 0: test_an_empty_image_is_refused
        rgb, expect = rgb[..., : max(w - 1, 0)], REFUSE if (needs_rgb and needs_depth) else expect
    elif damage == "rgb batch":
        rgb = torch.cat([rgb, rgb[:1]]) if b else torch.rand(1, 3, h, w)
        expect = REFUSE if (needs_rgb and needs_depth) else expect
    elif damage == "depth int":
        depth, expect = depth.nan_to_num(0).clamp(0, 100).to(torch.int32), REFUSE if needs_depth else expect
    train = draw(st.integers(0, 3)) == 0
    return name, setup, rgb, depth, k, expect, f"{k_kind} K, damage {damage}", train


@given(case=cases())
@settings(max_examples=scaled(6))
def test_models_never_crash_or_give_nan(case, fuzz_tally):
    name, setup, rgb, depth, k, expect, what, train = case
    model = _model(name, setup)
    model.train(train)
    shown = rgb if "rgb" in SETUP_NEEDS[setup] and rgb is not None else depth if depth is not None else rgb
    b, h, w = shown.shape[0], *shown.shape[-2:]
    why = f"{name}/{setup} {'train' if train else 'eval'}, batch {b}, {h}x{w}, {what}"
    try:
        with torch.set_grad_enabled(train):
            logits = model(rgb=rgb, depth=depth, camera_matrix=k)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        assert msg and "\n" not in msg.split(". ")[0], f"unclear error for {why}: {msg}"
        # documented refusals: batch norms in train mode at batch 1 or a tiny size; the SNE below 3x3 pixels
        bn = "cannot train on a batch of" in msg or "needs a batch of at least 2" in msg
        sne_size = setup.startswith("sne") and min(h, w) <= 2 and "must be larger than" in msg
        assert expect == REFUSE or bn or sne_size, f"refused a valid input ({why}): {msg}"
        fuzz_tally.record("models: SegmentationModel forward", "clear error")
        return
    except Exception as exc:  # a crash: say which case
        raise AssertionError(f"crash ({why}): {type(exc).__name__}: {exc}") from exc
    finally:
        model.eval()
    # an empty batch runs no SNE, but its camera matrix is still checked (was an open finding, zoo/model.py)
    value_only = False
    assert expect == VALID or value_only, f"accepted an input the contract refuses ({why})"
    assert logits.shape == (b, model.num_classes, h, w), why
    assert torch.isfinite(logits).all(), f"non-finite logits: {why}"
    if train and b:
        logits.float().logsumexp(1).mean().backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads), f"non-finite gradients: {why}"
        model.zero_grad(set_to_none=True)
    fuzz_tally.record("models: SegmentationModel forward", "defined result")


@given(pair=st.sampled_from(PAIRS), size=st.sampled_from([(0, 8), (8, 0), (0, 0)]), b=st.integers(1, 2))
@settings(max_examples=scaled(3))
def test_an_empty_image_is_refused(pair, size, b, fuzz_tally):
    model = _model(*pair).eval()
    inputs = {"rgb": torch.rand(b, 3, *size), "depth": torch.ones(b, 1, *size), "camera_matrix": torch.eye(3)}
    with pytest.raises(ValueError, match="rgb|depth"):
        model(**{key: inputs[key] for key in SETUP_NEEDS[pair[1]]})
    fuzz_tally.record("models: an empty image", "clear error")


@pytest.mark.parametrize(("name", "setup"), PAIRS[:1])
def test_the_pairs_cover_every_network(name, setup):
    assert {n for n, _ in PAIRS} == set(zoo.list_models()) and _model(name, setup) is _model(name, setup)
