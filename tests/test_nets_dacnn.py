"""Depth-aware CNN: the depth-aware operators against their per-pixel definition and gradcheck, and the network
through the factory in its setups (rgb, rgbd, sne-rgbd)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
import torchvision

import zoo
from zoo._weights import WeightsError
from zoo.nets.dacnn import DepthAwareCNN
from zoo.nets.layers.depth_aware import (
    DepthAwareAvgPool2d,
    DepthAwareConv2d,
    depth_aware_avg_pool2d,
    depth_aware_conv2d,
    downsample_guide,
    guide_similarity,
)

K = torch.tensor([[40.0, 0.0, 24.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])
SMALL = {"width": 0.125, "head_channels": 16}


def _similarity(guide, i0, j0, i1, j1, alpha):
    """F between pixels (i0, j0) and (i1, j1) by the definition: exp(-alpha |D0 - D1|) for depth,
    exp(-alpha (1 - n0 . n1)) for normals."""
    a, b = guide[:, :, i0, j0], guide[:, :, i1, j1]
    dist = (a - b).abs()[:, 0] if guide.shape[1] == 1 else 1 - (a * b).sum(1)
    return torch.exp(-alpha * dist)


def _windows(h, w, k, stride, padding, dilation):
    """(output (i, j), [(kernel index, input (y, x)) inside the image]) by the definition of a convolution."""
    h_out = (h + 2 * padding - dilation * (k - 1) - 1) // stride + 1
    w_out = (w + 2 * padding - dilation * (k - 1) - 1) // stride + 1
    for i in range(h_out):
        for j in range(w_out):
            taps = []
            for u in range(k):
                for v in range(k):
                    y, x = i * stride - padding + u * dilation, j * stride - padding + v * dilation
                    if 0 <= y < h and 0 <= x < w:
                        taps.append((u, v, y, x))
            cy, cx = i * stride - padding + (k // 2) * dilation, j * stride - padding + (k // 2) * dilation
            yield i, j, cy, cx, taps


def loop_conv(x, guide, weight, bias, stride, padding, dilation, alpha):
    b, _, h, w = x.shape
    k = weight.shape[-1]
    rows = {}
    for i, j, cy, cx, taps in _windows(h, w, k, stride, padding, dilation):
        acc = bias.view(1, -1).expand(b, -1).clone()
        for u, v, y, xx in taps:
            s = _similarity(guide, cy, cx, y, xx, alpha)
            acc = acc + s[:, None] * (x[:, :, y, xx] @ weight[:, :, u, v].T)
        rows[(i, j)] = acc
    h_out, w_out = max(i for i, _ in rows) + 1, max(j for _, j in rows) + 1
    return torch.stack([torch.stack([rows[(i, j)] for j in range(w_out)], -1) for i in range(h_out)], -2)


def loop_pool(x, guide, k, stride, padding, alpha):
    b, c, h, w = x.shape
    rows = {}
    for i, j, cy, cx, taps in _windows(h, w, k, stride, padding, 1):
        num, den = x.new_zeros(b, c), x.new_zeros(b, 1)
        for _, _, y, xx in taps:
            s = _similarity(guide, cy, cx, y, xx, alpha)[:, None]
            num, den = num + s * x[:, :, y, xx], den + s
        rows[(i, j)] = num / den
    h_out, w_out = max(i for i, _ in rows) + 1, max(j for _, j in rows) + 1
    return torch.stack([torch.stack([rows[(i, j)] for j in range(w_out)], -1) for i in range(h_out)], -2)


def _guide(kind, b=2, h=7, w=9, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    if kind == "depth":
        return (0.2 + torch.rand(b, 1, h, w, generator=g, dtype=dtype)).requires_grad_(False)
    return F.normalize(torch.randn(b, 3, h, w, generator=g, dtype=dtype), dim=1)


# -- the operators -----------------------------------------------------------------------------------------

WINDOWS = [(3, 1, 1, 1), (3, 2, 1, 1), (3, 1, 2, 2), (3, 1, 0, 1), (5, 1, 2, 1)]  # k, stride, padding, dilation


@pytest.mark.parametrize("kind", ["depth", "normals"])
@pytest.mark.parametrize("k,stride,padding,dilation", WINDOWS)
def test_conv_matches_the_per_pixel_definition(kind, k, stride, padding, dilation):
    torch.manual_seed(0)
    x = torch.randn(2, 3, 7, 9, dtype=torch.float64)
    weight, bias = torch.randn(4, 3, k, k, dtype=torch.float64), torch.randn(4, dtype=torch.float64)
    guide = _guide(kind)
    sim = guide_similarity(guide, k, dilation=dilation, padding=padding, stride=stride, alpha=2.5)
    got = depth_aware_conv2d(x, sim, weight, bias, stride=stride, padding=padding, dilation=dilation)
    torch.testing.assert_close(got, loop_conv(x, guide, weight, bias, stride, padding, dilation, 2.5))


@pytest.mark.parametrize("kind", ["depth", "normals"])
@pytest.mark.parametrize("k,stride,padding", [(3, 1, 1), (3, 2, 1), (3, 2, 0), (5, 1, 2)])
def test_avg_pool_matches_the_per_pixel_definition(kind, k, stride, padding):
    x = torch.randn(2, 3, 7, 9, dtype=torch.float64)
    guide = _guide(kind, seed=1)
    sim = guide_similarity(guide, k, padding=padding, stride=stride, alpha=4.0)
    got = depth_aware_avg_pool2d(x, sim, k, stride=stride, padding=padding)
    torch.testing.assert_close(got, loop_pool(x, guide, k, stride, padding, 4.0))


def test_similarity_values():
    depth = torch.tensor([[[[1.0, 2.0, 4.0]]]])
    sim = guide_similarity(depth, 3, padding=1, alpha=math.log(2))  # exp(-ln2 * |d|) = 2 ** -|d|
    # window taps left / centre / right (rows) of each pixel (columns): |d| = 1 -> 0.5, 2 -> 0.25, outside -> 0
    expected = torch.tensor([[0.0, 0.5, 0.25], [1.0, 1.0, 1.0], [0.5, 0.25, 0.0]])
    torch.testing.assert_close(sim[0, 3:6, 0], expected)
    assert torch.all(sim[0, :3] == 0) and torch.all(sim[0, 6:] == 0)  # rows above and below are outside
    normals = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]]).view(1, 3, 1, 2)  # +z and +y: at a right angle
    sim = guide_similarity(normals, 3, padding=1, alpha=1.0)
    torch.testing.assert_close(sim[0, 5, 0, 0], torch.tensor(math.exp(-1.0)))
    torch.testing.assert_close(sim[0, 4], torch.ones(1, 2))


def test_constant_guide_gives_the_plain_operators():
    torch.manual_seed(0)
    x = torch.randn(2, 5, 10, 12)
    conv = DepthAwareConv2d(5, 6, 3, padding=2, dilation=2, stride=2)
    flat = torch.full((2, 1, 10, 12), 3.0)
    torch.testing.assert_close(conv(x, flat), F.conv2d(x, conv.weight, conv.bias, 2, 2, 2), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(conv(x), F.conv2d(x, conv.weight, conv.bias, 2, 2, 2))
    up = F.normalize(torch.ones(2, 3, 10, 12), dim=1)
    pool = DepthAwareAvgPool2d(3, 1, 1)
    ref = F.avg_pool2d(x, 3, 1, 1, count_include_pad=False)
    torch.testing.assert_close(pool(x, up), ref, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(pool(x), ref)


def test_a_depth_edge_stops_the_averaging():
    x = torch.zeros(1, 1, 4, 6)
    x[..., 3:] = 1.0
    depth = torch.ones(1, 1, 4, 6)
    depth[..., 3:] = 10.0  # the right half is far away
    out = DepthAwareAvgPool2d(3, 1, 1)(x, depth)
    assert out[..., :3].abs().max() < 1e-6 and (out[..., 3:] - 1).abs().max() < 1e-6


@pytest.mark.parametrize("kind", ["depth", "normals"])
def test_gradcheck(kind):
    torch.manual_seed(0)
    x = torch.randn(1, 2, 5, 6, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(3, 2, 3, 3, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(3, dtype=torch.float64, requires_grad=True)
    guide = _guide(kind, b=1, h=5, w=6).requires_grad_(True)

    def conv(x, weight, bias, guide):
        sim = guide_similarity(guide, 3, padding=2, dilation=2, stride=2, alpha=1.7)
        return depth_aware_conv2d(x, sim, weight, bias, stride=2, padding=2, dilation=2)

    def pool(x, guide):
        return depth_aware_avg_pool2d(x, guide_similarity(guide, 3, padding=1, alpha=1.7), 3, stride=1, padding=1)

    assert torch.autograd.gradcheck(conv, (x, weight, bias, guide))
    assert torch.autograd.gradcheck(pool, (x, guide))
    assert torch.autograd.gradcheck(lambda g: downsample_guide(g), (guide,))


def test_operator_argument_errors():
    with pytest.raises(ValueError, match="odd kernel"):
        DepthAwareConv2d(2, 2, 2)
    with pytest.raises(ValueError, match="padding <= dilation"):
        DepthAwareConv2d(2, 2, 3, padding=2)
    with pytest.raises(ValueError, match="groups=1"):
        DepthAwareConv2d(2, 2, 3, padding=1, groups=2)
    with pytest.raises(ValueError, match="guide must be"):
        guide_similarity(torch.rand(1, 2, 4, 4), 3, padding=1)
    with pytest.raises(ValueError, match="similarity must be"):
        depth_aware_conv2d(torch.rand(1, 2, 4, 4), torch.rand(1, 4, 4, 4), torch.rand(3, 2, 3, 3), padding=1)


# -- the network -------------------------------------------------------------------------------------------


def _batch(b=2, h=32, w=48):
    g = torch.Generator().manual_seed(0)
    y = torch.arange(h, dtype=torch.float32).view(1, 1, h, 1)
    depth = (300.0 / (y + 8.0)).expand(b, 1, h, w) * (1 + 0.01 * torch.rand(b, 1, h, w, generator=g))
    return {"rgb": torch.rand(b, 3, h, w, generator=g), "depth": depth.contiguous(), "camera_matrix": K}


def test_vgg16_deeplab_layout():
    net = DepthAwareCNN(2, aux_channels=1)
    tv = torchvision.models.vgg16_bn(weights=None).features
    assert [type(m).__name__.replace("DepthAware", "") for m in net.features] == [type(m).__name__ for m in tv]
    assert [i for i, m in enumerate(net.features) if isinstance(m, DepthAwareConv2d)] == [0, 7, 14, 24, 34]
    assert [(m.kernel_size, m.stride) for m in net.features if isinstance(m, torch.nn.MaxPool2d)] == [
        (3, 2),
        (3, 2),
        (3, 2),
        (3, 1),
        (3, 1),
    ]
    assert net.features[37].dilation == (2, 2) and net.fc6.dilation == (12, 12) and net.fc6.out_channels == 1024
    # the operators add no parameters: the guided network has the baseline's
    assert zoo.count_parameters(net) == zoo.count_parameters(DepthAwareCNN(2)) == 20_494_402


@pytest.mark.parametrize("setup", ["rgb", "rgbd", "sne-rgbd"])
@pytest.mark.parametrize("size", [(32, 48), (29, 43)])
def test_every_setup_forward_backward(setup, size):
    torch.manual_seed(0)
    model = zoo.create_model("dacnn", setup=setup, **SMALL)
    out = model(_batch(h=size[0], w=size[1]))
    assert out.shape == (2, 2, *size) and torch.isfinite(out).all()
    out.logsumexp(1).mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())
    guide = {"rgb": "none", "rgbd": "depth", "sne-rgbd": "normals"}[setup]
    assert f"guide={guide}" in repr(model.net)
    assert model.net.aux_input == (setup == "sne-rgbd")
    assert model.net.features[0].in_channels == (6 if setup == "sne-rgbd" else 3)


def test_setups_and_the_guide_switch():
    assert zoo.supported_setups("dacnn") == ("rgb", "rgbd", "sne-rgbd")
    with pytest.raises(ValueError, match="has no setup 'depth'"):
        zoo.create_model("dacnn", setup="depth", **SMALL)
    torch.manual_seed(0)
    model = zoo.create_model("dacnn", setup="rgbd", **SMALL).eval()
    batch = _batch()
    other = dict(batch, depth=batch["depth"].flip(-2))
    with torch.no_grad():
        assert not torch.allclose(model(batch), model(other))  # the depth guides the operators
    assert zoo.create_model("dacnn", setup="rgbd", aux_input=True, **SMALL).net.features[0].in_channels == 4
    assert zoo.create_model("dacnn", setup="sne-rgbd", aux_input=False, **SMALL).net.features[0].in_channels == 3


def test_state_dict_roundtrip_and_weights_file(tmp_path):
    torch.manual_seed(0)
    a = zoo.create_model("dacnn", setup="sne-rgbd", **SMALL).eval()
    torch.manual_seed(1)
    b = zoo.create_model("dacnn", setup="sne-rgbd", **SMALL).eval()
    batch = _batch()
    with torch.no_grad():
        assert not torch.allclose(a(batch), b(batch))
        b.load_state_dict(a.state_dict())
        torch.testing.assert_close(b(batch), a(batch))


def test_imagenet_vgg16_bn_loads_into_features(tmp_path):
    sd = torchvision.models.vgg16_bn(weights=None).state_dict()
    path = tmp_path / "vgg16_bn.pth"
    torch.save(sd, path)
    net = DepthAwareCNN(2, aux_channels=3, backbone_weights=path, head_channels=16)
    assert torch.equal(net.features[0].weight[:, :3], sd["features.0.weight"])
    torch.testing.assert_close(net.features[0].weight[:, 3], sd["features.0.weight"].mean(1))
    assert torch.equal(net.features[40].weight, sd["features.40.weight"])
    with pytest.raises(WeightsError, match="width"):
        DepthAwareCNN(2, backbone_weights=path, **SMALL)
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), tmp_path / "r18.pth")
    with pytest.raises(WeightsError, match="not VGG16-BN"):
        DepthAwareCNN(2, backbone_weights=tmp_path / "r18.pth", **SMALL)


def test_bad_arguments():
    with pytest.raises(ValueError, match="aux_channels must be 0"):
        DepthAwareCNN(2, aux_channels=2)
    with pytest.raises(ValueError, match="alpha"):
        DepthAwareCNN(2, aux_channels=1, alpha=0, **SMALL)
    with pytest.raises(ValueError, match="aux_input"):
        DepthAwareCNN(2, aux_channels=1, aux_input="yes", **SMALL)
    with pytest.raises(ValueError, match="backbone"):
        DepthAwareCNN(2, backbone="resnet18")
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match=f"fc6_dilation must be an integer >= 1, got {bad!r}"):
            DepthAwareCNN(2, aux_channels=1, fc6_dilation=bad, **SMALL)
    net = DepthAwareCNN(2, aux_channels=1, **SMALL)
    with pytest.raises(ValueError, match="aux is required"):
        net(torch.rand(1, 3, 16, 16))


def test_compile_eager_and_channels_last():
    torch.manual_seed(0)
    model = zoo.create_model("dacnn", setup="sne-rgbd", **SMALL).eval()
    batch = _batch(b=1)
    with torch.no_grad():
        ref = model(batch)
        torch.testing.assert_close(torch.compile(model, backend="eager")(batch), ref, rtol=1e-4, atol=1e-4)
        cl = model.to(memory_format=torch.channels_last)
        torch.testing.assert_close(cl(batch), ref, rtol=1e-4, atol=1e-4)


class _Positional(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, rgb, depth, camera_matrix):
        return self.model(rgb=rgb, depth=depth, camera_matrix=camera_matrix)


@pytest.mark.parametrize("setup", ["rgbd", "sne-rgbd"])
def test_onnx_export_matches(setup, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    torch.manual_seed(0)
    model = zoo.create_model("dacnn", setup=setup, **SMALL).eval()
    batch = _batch(b=1, h=24, w=40)
    args = (batch["rgb"], batch["depth"], K[None].contiguous())
    path = tmp_path / "dacnn.onnx"
    torch.onnx.export(
        _Positional(model).eval(),
        args,
        str(path),
        input_names=["rgb", "depth", "camera_matrix"],
        output_names=["logits"],
        dynamo=False,
        opset_version=17,
    )
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = dict(zip(["rgb", "depth", "camera_matrix"], args))
    got = session.run(None, {i.name: feeds[i.name].numpy() for i in session.get_inputs()})[0]  # rgbd: no K
    with torch.no_grad():
        ref = model(**feeds)
    torch.testing.assert_close(torch.from_numpy(got), ref, rtol=1e-3, atol=1e-3)


def test_fc6_dilation_sets_the_reach_of_fc6():
    net = DepthAwareCNN(2, aux_channels=1, fc6_dilation=3, **SMALL)
    assert net.fc6.dilation == (3, 3) and net.fc6.padding == (3, 3)
    assert DepthAwareCNN(2, aux_channels=1, **SMALL).fc6.dilation == (12, 12)  # DeepLab-LargeFOV's
    assert net(torch.rand(1, 3, 32, 48), torch.rand(1, 1, 32, 48)).shape == (1, 2, 32, 48)
