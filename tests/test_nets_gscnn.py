"""GSCNN: the gated shape stream, Canny edges, the dual-task boundary loss and the auxiliary-loss hook."""

from __future__ import annotations

import pickle
import warnings
from copy import deepcopy

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from kornia.core.exceptions import ShapeError

import zoo
from sne_kornia.wrap import with_sne
from zoo.nets.gscnn import GSCNN, EdgeASPP
from zoo.nets.layers.canny import canny_edges, to_uint8_images
from zoo.nets.layers.gated_conv import GatedSpatialConv2d
from zoo.nets.losses.boundary import balanced_bce_with_logits, boundary_weights, edge_attention_loss, label_boundaries

SMALL = dict(backbone="resnet18", aspp_channels=16)
K = torch.tensor([[80.0, 0.0, 24.0], [0.0, 80.0, 16.0], [0.0, 0.0, 1.0]])
SETUP_CHANNELS = {"rgb": 3, "depth": 1, "sne-depth": 3, "rgbd": 4, "sne-rgbd": 6}


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _net(in_channels: int = 3, **kw) -> GSCNN:
    return GSCNN(2, in_channels=in_channels, **{**SMALL, **kw})


def _batch(h: int, w: int, b: int = 2) -> dict:
    g = torch.Generator().manual_seed(0)
    rows = torch.arange(h, dtype=torch.float32).view(1, 1, h, 1)
    depth = (300.0 / (rows + 8.0)).expand(b, 1, h, w) * (1 + 0.005 * torch.rand(b, 1, h, w, generator=g))
    label = (rows[0, 0] > h / 2).long().expand(b, h, w).clone()
    label[:, 0, 0] = 255
    return {"rgb": torch.rand(b, 3, h, w, generator=g), "depth": depth, "camera_matrix": K, "label": label}


# --- the network ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("in_channels,size", [(1, (37, 53)), (3, (32, 48)), (3, (37, 53)), (6, (33, 40))])
def test_forward_backward_small_and_odd(in_channels, size):
    net = _net(in_channels)
    x = torch.rand(2, in_channels, *size, requires_grad=True)
    out = net(x)
    assert out.shape == (2, 2, *size) and torch.isfinite(out).all()
    assert net.last_edge_logits.shape == (2, 1, *size)
    (out.square().mean() + net.last_edge_logits.mean()).backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())


@pytest.mark.parametrize(
    "setup,size", [("rgb", (32, 48)), ("depth", (35, 51)), ("sne-depth", (35, 51)), ("sne-rgbd", (32, 48))]
)
def test_create_model_setups_and_auxiliary_loss(setup, size):
    model = zoo.create_model("gscnn", setup=setup, **SMALL)
    assert model.net.in_channels == SETUP_CHANNELS[setup] and model.size_divisor == 8
    batch = _batch(*size)
    logits = model(batch)
    assert logits.shape == (2, 2, *size)
    # the network kept the padded boundary map; its auxiliary loss crops it to the label
    padded = tuple(-(-s // 8) * 8 for s in size)
    assert model.net.last_edge_logits.shape[-2:] == padded
    assert model.has_auxiliary_loss and not model.has_fit_before_training
    losses = model.auxiliary_loss(logits, batch)  # the engine's call, forwarded to the network
    assert set(losses) == {"edge_bce", "edge_attention"}
    assert all(v.ndim == 0 and torch.isfinite(v) for v in losses.values())
    (F.cross_entropy(logits, batch["label"], ignore_index=255) + sum(losses.values())).backward()
    assert model.net.shape_stream.fuse.weight.grad.abs().sum() > 0


def test_auxiliary_loss_is_the_documented_terms_on_the_cropped_map():
    net = _net(edge_weight=20.0, attention_weight=0.5, attention_threshold=0.3)
    batch = _batch(30, 44)
    x = F.pad(batch["rgb"], (0, 4, 0, 2))  # as zoo.create_model pads: bottom and right
    logits = net(x)[..., :30, :44]
    edges = net.last_edge_logits[..., :30, :44]
    target = label_boundaries(batch["label"], 2, radius=2)
    losses = net.auxiliary_loss(logits, batch)
    torch.testing.assert_close(losses["edge_bce"], 20.0 * balanced_bce_with_logits(edges, target))
    expected = 0.5 * edge_attention_loss(logits, batch["label"], edges.sigmoid(), 0.3)
    torch.testing.assert_close(losses["edge_attention"], expected)
    # the boundary BCE trains the shape stream, not the decoder
    net.zero_grad()
    losses["edge_bce"].backward(retain_graph=True)
    assert net.shape_stream.fuse.weight.grad.abs().sum() > 0 and net.decoder[-1].weight.grad is None


def test_auxiliary_loss_contract_errors():
    net = _net()
    batch = _batch(32, 48)
    with pytest.raises(RuntimeError, match="call the network first"):
        net.auxiliary_loss(torch.zeros(2, 2, 32, 48), batch)
    logits = net(batch["rgb"])
    with pytest.raises(ValueError, match="must hold 'label'"):
        net.auxiliary_loss(logits, {"rgb": batch["rgb"]})
    with pytest.raises(ValueError, match="does not fit"):
        net.auxiliary_loss(logits, {"label": torch.zeros(2, 40, 48, dtype=torch.long)})
    with pytest.raises(ValueError, match="differ"):
        net.auxiliary_loss(logits[..., :30, :40], batch)
    with pytest.raises(ValueError, match="holds 7"):
        net.auxiliary_loss(logits, {"label": torch.full((2, 32, 48), 7)})
    with pytest.raises(ValueError, match="integer"):
        net.auxiliary_loss(logits, {"label": torch.zeros(2, 32, 48)})


def test_precomputed_edges_are_used_and_checked():
    net = _net().eval()
    x = torch.rand(1, 3, 32, 48)
    with torch.no_grad():
        ref = net(x)
        torch.testing.assert_close(net(x, edges=canny_edges(x)), ref)
        assert not torch.allclose(net(x, edges=torch.ones(1, 1, 32, 48)), ref)
    with pytest.raises(ValueError, match="edges must be"):
        net(x, edges=torch.ones(1, 32, 48))


def test_arguments_and_inputs_are_checked():
    for kw, match in [
        (dict(output_stride=32), "output_stride"),
        (dict(canny_thresholds=(100, 10)), "canny"),
        (dict(canny_range=(1, 0)), "lo < hi"),
        (dict(boundary_radius=0), "boundary_radius"),
        (dict(edge_weight=-1), "edge_weight"),
        (dict(attention_threshold=1.0), "attention"),
        (dict(aux_channels=1), "aux_channels must be 0"),
        (dict(backbone="not_a_net"), "not_a_net"),
    ]:
        with pytest.raises(ValueError, match=match):
            _net(**kw)
    net = _net(4)
    with pytest.raises(ValueError, match="4 channels"):
        net(torch.rand(2, 3, 32, 32))
    with pytest.raises(ShapeError):
        net(torch.rand(4, 32, 32))
    with pytest.raises(ValueError, match="batch of at least 2"):
        net(torch.rand(1, 4, 32, 32))
    assert net.eval()(torch.rand(1, 4, 32, 32)).shape == (1, 2, 32, 32)


def test_output_stride_and_paper_widths():
    net = GSCNN(2, backbone="resnet18")
    assert net.aspp.rates == (12, 24, 36) and net.size_divisor == 8
    assert net.aspp.out_channels == 6 * 256 and net.low_project.out_channels == 48
    assert [g.channels for g in net.shape_stream.gates] == [32, 16, 8]
    assert [d.in_channels for d in net.shape_stream.dsn] == [128, 256, 512]  # res3, res4, res5 of a ResNet-18
    net16 = _net(output_stride=16).eval()
    assert net16.aspp.rates == (6, 12, 18) and net16.size_divisor == 16
    with torch.no_grad():
        assert net16(torch.rand(1, 3, 48, 64)).shape == (1, 2, 48, 64)


def test_shape_scale_runs_the_shape_stream_smaller_and_keeps_full_size_boundaries():
    full, half = _net(), _net(shape_scale=0.5)
    half.load_state_dict(full.state_dict())  # the same weights: the option adds no parameter
    seen = []
    half.shape_stream.blocks[0].register_forward_hook(lambda m, i, o: seen.append(tuple(o.shape[-2:])))
    x = torch.rand(2, 3, 37, 53)
    out = half(x)
    assert seen == [(19, 27)]  # halves rounded up: the stride-2 features' own size
    assert out.shape == (2, 2, 37, 53) and half.last_edge_logits.shape == (2, 1, 37, 53)
    sum(half.auxiliary_loss(out, {"label": torch.zeros(2, 37, 53, dtype=torch.long)}).values()).backward()
    assert half.shape_stream.blocks[0].conv1.weight.grad.abs().sum() > 0
    full.eval(), half.eval()
    with torch.no_grad():
        assert not torch.allclose(full(x), half(x))  # the boundary branch sees another map


def test_shape_scale_one_is_the_default_network():
    a, b = _net().eval(), _net(shape_scale=1).eval()
    b.load_state_dict(a.state_dict())
    x = torch.rand(1, 3, 32, 48)
    with torch.no_grad():
        assert torch.equal(a(x), b(x))


@pytest.mark.parametrize("bad", [0, -0.5, 1.5, True, "0.5", None])
def test_shape_scale_refuses_values_outside_zero_one(bad):
    with pytest.raises(ValueError, match="shape_scale must be a number in \\(0, 1\\]"):
        _net(shape_scale=bad)


def test_parameter_counts_at_the_papers_resnet_configurations():
    # Regression figures reported with the network (docs/benchmarks.md); the paper publishes no count.
    with torch.device("meta"):
        counts = {b: zoo.count_parameters(GSCNN(19, backbone=b)) for b in ("resnet50", "resnet101")}
    assert counts == {"resnet50": 40_523_949, "resnet101": 59_516_077}


def test_state_dict_roundtrip_and_registry():
    a, b = _net().eval(), _net().eval()
    x = torch.rand(1, 3, 32, 48)
    with torch.no_grad():
        assert not torch.allclose(a(x), b(x))
        b.load_state_dict(a.state_dict())
        torch.testing.assert_close(b(x), a(x))
    entry = zoo.get_entry("gscnn")
    assert entry.cls is GSCNN and entry.streams == 1 and entry.default_backbone == "resnet50" and entry.paper


def test_copies_and_pickles_after_a_training_forward():
    net = _net()
    net(torch.rand(2, 3, 24, 32))
    assert net.last_edge_logits.grad_fn is not None
    for copy in (deepcopy(net), pickle.loads(pickle.dumps(net))):
        assert copy.last_edge_logits is None and set(copy.state_dict()) == set(net.state_dict())
    assert net.last_edge_logits is not None  # the original keeps its own


def test_with_sne_widens_the_encoder():
    net = _net(3).eval()
    model = with_sne(net, mode="rgb+normals")
    assert model.widened.startswith("encoder.") and net.in_channels == 6
    depth = 5.0 + torch.rand(1, 1, 32, 48)
    with torch.no_grad():
        assert model(rgb=torch.rand(1, 3, 32, 48), depth=depth, camera_matrix=K).shape == (1, 2, 32, 48)


def test_compile_eager_train_and_eval():
    net = _net()
    compiled = torch.compile(net, backend="eager")
    batch = _batch(24, 32)
    out = compiled(batch["rgb"])
    loss = sum(net.auxiliary_loss(out, batch).values())
    loss.backward()
    assert net.shape_stream.fuse.weight.grad.abs().sum() > 0
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(compiled(batch["rgb"]), net(batch["rgb"]), rtol=1e-4, atol=1e-4)


def test_onnx_export_with_precomputed_edges(tmp_path):
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")

    class WithEdges(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, x, edges):
            return self.net(x, edges=edges)

    net = _net().eval()
    x = torch.rand(1, 3, 32, 48)
    edges = canny_edges(x)
    with pytest.raises(RuntimeError, match="cannot be traced"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (x,), str(tmp_path / "no_edges.onnx"), opset_version=17, dynamo=False)
    path = tmp_path / "gscnn.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            WithEdges(net).eval(), (x, edges), str(path), input_names=["x", "edges"], opset_version=17, dynamo=False
        )
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {"x": x.numpy(), "edges": edges.numpy()})[0]
    with torch.no_grad():
        torch.testing.assert_close(torch.from_numpy(got), net(x), rtol=1e-3, atol=1e-4)


# --- the gated convolutional layer ----------------------------------------------------------------------------


def test_gcl_against_its_definition():
    gcl = GatedSpatialConv2d(4, 3)
    for m in gcl.gate:
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    gcl.eval()
    s, r = torch.randn(2, 4, 5, 6), torch.randn(2, 1, 5, 6)
    bn1, conv1, _, conv2, bn2, _ = gcl.gate
    alpha = torch.sigmoid(bn2(conv2(torch.relu(conv1(bn1(torch.cat([s, r], 1)))))))
    expected = F.conv2d(s * alpha + s, gcl.conv.weight)
    torch.testing.assert_close(gcl(s, r), expected)
    assert gcl.attention(s, r).shape == (2, 1, 5, 6)
    with pytest.raises(ValueError, match="gating"):
        gcl(s, torch.randn(2, 1, 4, 6))
    with pytest.raises(ShapeError):
        gcl(s, torch.randn(2, 2, 5, 6))


def test_edge_aspp_branches():
    aspp = EdgeASPP(8, 4, rates=(1, 2, 3)).eval()
    torch.nn.init.ones_(aspp.edge[0].weight)  # a positive response to edges, whatever the seed
    x = torch.rand(2, 8, 5, 7)
    with torch.no_grad():
        out = aspp(x, torch.rand(2, 1, 20, 28))
        pooled = out[:, :4]
        assert torch.equal(pooled, pooled[..., :1, :1].expand_as(pooled))
        # the boundary branch alone depends on the edge map
        other = aspp(x, torch.zeros(2, 1, 20, 28))
    assert torch.equal(out[:, :4], other[:, :4]) and torch.equal(out[:, 8:], other[:, 8:])
    assert not torch.equal(out[:, 4:8], other[:, 4:8])


# --- Canny ------------------------------------------------------------------------------------------------------


def test_canny_matches_opencv_on_the_authors_input():
    rgb = torch.rand(2, 3, 24, 32)
    rgb[..., 8:20, 10:25] += 0.5
    rgb = rgb.clamp(0, 1)
    got = canny_edges(rgb, value_range=(0.0, 1.0))
    for i in range(2):
        image = np.ascontiguousarray((rgb[i].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        assert np.array_equal(got[i, 0].numpy() * 255, cv2.Canny(image, 10, 100).astype(np.float32))
    assert got.sum() > 0 and set(got.unique().tolist()) <= {0.0, 1.0}


def test_canny_auto_range_ignores_the_input_normalisation():
    rgb = torch.rand(1, 3, 24, 32)
    rgb[:, :, 0, 0], rgb[:, :, 0, 1] = 0.0, 1.0  # every channel spans [0, 1]
    mean, std = zoo.model.IMAGENET_MEAN, zoo.model.IMAGENET_STD
    normalised = (rgb - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)
    assert np.array_equal(to_uint8_images(normalised), to_uint8_images(rgb, (0.0, 1.0)))
    torch.testing.assert_close(canny_edges(normalised), canny_edges(rgb, value_range=(0.0, 1.0)), rtol=0, atol=0)


def test_canny_on_depth_and_normals_inputs():
    depth = torch.full((1, 1, 20, 20), 10.0)
    depth[..., 10:] = 20.0
    scaled = depth * zoo.model.DEFAULT_DEPTH_SCALE  # what the network sees: ~0.15 and 0.3, mapped to 0 and 255
    edges = canny_edges(scaled)
    assert edges[0, 0, :, 9:11].sum() == 20 and edges.sum() == 20
    assert canny_edges(torch.full((1, 3, 8, 8), 0.3)).sum() == 0  # constant: no edges
    bad = scaled.clone()
    bad[..., 0, 0] = float("nan")
    assert torch.isfinite(canny_edges(bad)).all()


def test_canny_is_a_constant_and_refuses_tracing():
    x = torch.rand(1, 3, 16, 16, requires_grad=True)
    edges = canny_edges(x)
    assert not edges.requires_grad and edges.dtype == x.dtype
    with pytest.raises(RuntimeError, match="cannot be traced"):
        torch.jit.trace(lambda t: canny_edges(t), (x.detach(),))
    with pytest.raises(ValueError, match="value_range"):
        canny_edges(x, value_range="minmax")
    with pytest.raises(ValueError, match="thresholds"):
        canny_edges(x, thresholds=(5.0, 1.0))


# --- boundary targets and losses ----------------------------------------------------------------------------------


def test_label_boundaries_of_a_square():
    label = torch.zeros(1, 16, 16, dtype=torch.long)
    label[:, 4:10, 4:10] = 1
    ring = torch.zeros(16, 16, dtype=torch.long)
    ring[3:11, 3:11] = 1
    ring[5:9, 5:9] = 0  # radius 1: the square's outer ring (3 and 10) and inner ring (4 and 9)
    assert torch.equal(label_boundaries(label, 2, radius=1)[0], ring)
    band = torch.zeros(16, 16, dtype=torch.long)
    band[2:12, 2:12] = 1
    band[6:8, 6:8] = 0  # radius 2: two pixels on each side, as the authors' distance-transform edges
    assert torch.equal(label_boundaries(label, 2, radius=2)[0], band)
    assert label_boundaries(torch.ones(1, 8, 8, dtype=torch.long), 2).sum() == 0


def test_label_boundaries_ignore():
    label = torch.zeros(1, 1, 9, dtype=torch.long)
    label[..., 6:] = 1
    label[..., 1] = 255
    got = label_boundaries(label, 2, radius=1)[0, 0].tolist()
    # the ignored pixel and its one-class neighbours are unknown; the 0|1 step is a boundary either way
    assert got == [255, 255, 255, 0, 0, 1, 1, 0, 0]
    both = torch.tensor([[[0, 255, 1]]])
    assert label_boundaries(both, 2, radius=1)[0, 0].tolist() == [255, 255, 255]
    # two classes in the window make a boundary even next to an ignored pixel
    steps = torch.tensor([[[0, 0, 1, 1, 255]]])
    assert label_boundaries(steps, 2, radius=1)[0, 0].tolist() == [0, 1, 1, 255, 255]
    assert label_boundaries(steps, 2, radius=2)[0, 0].tolist() == [1, 1, 1, 1, 255]


def test_class_balance_weights_by_hand():
    target = torch.tensor([[[1, 1, 0, 0, 0, 0, 0, 0, 255]]])  # 2 boundary, 6 not, 1 ignored
    weight = boundary_weights(target)
    assert weight[0, 0].tolist() == [0.75, 0.75] + [0.25] * 6 + [0.0]
    logits = torch.tensor([[[[2.0, -1.0, 0.5, -2.0, 0.0, 1.0, -0.5, 3.0, 9.0]]]])
    p = torch.sigmoid(logits[0, 0, 0])
    by_hand = -(0.75 * (torch.log(p[0]) + torch.log(p[1])) + 0.25 * torch.log(1 - p[2:8]).sum()) / 8
    torch.testing.assert_close(balanced_bce_with_logits(logits, target), by_hand)
    moved = logits.clone()
    moved[..., -1] = -9.0  # the ignored pixel's logit does not count
    torch.testing.assert_close(balanced_bce_with_logits(moved, target), by_hand)
    # one kind only: HED's weights vanish; nothing valid: 0, not NaN
    assert balanced_bce_with_logits(logits, torch.zeros_like(target)) == 0
    assert balanced_bce_with_logits(logits, torch.full_like(target, 255)) == 0
    with pytest.raises(ValueError, match="differ in shape"):
        balanced_bce_with_logits(logits, target[..., :4])


def test_edge_attention_loss_by_hand():
    logits = torch.randn(1, 2, 2, 3, requires_grad=True)
    label = torch.tensor([[[0, 1, 1], [0, 255, 1]]])
    edge = torch.tensor([[[[0.9, 0.1, 0.95], [0.85, 0.99, 0.2]]]])
    # selected: edge > 0.8 and labelled: (0,0), (0,2), (1,0)
    per_pixel = F.cross_entropy(logits, label.clamp(max=1), reduction="none")[0]
    expected = (per_pixel[0, 0] + per_pixel[0, 2] + per_pixel[1, 0]) / 3
    torch.testing.assert_close(edge_attention_loss(logits, label, edge, 0.8), expected)
    none = edge_attention_loss(logits, label, torch.zeros_like(edge), 0.8)
    assert none == 0 and none.requires_grad
