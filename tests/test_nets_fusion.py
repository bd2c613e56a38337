"""SegNet, FuseNet and RTFNet: shapes and gradients per setup, unpooling with the encoder's indices, additive
fusion, ImageNet weights for both streams from local files, and errors for bad input."""

from __future__ import annotations

import warnings

import pytest
import timm
import torch
import torchvision
from kornia.core.exceptions import ShapeError
from torch import nn

import zoo
from zoo._weights import WeightsError
from zoo.architectures import get_entry, list_models
from zoo.nets._unpooling import MaxUnpool2x2, SegNetDecoder
from zoo.nets.encoders.vgg import VGG16BNEncoder
from zoo.nets.fusenet import FuseNet
from zoo.nets.rtfnet import RTFNet, UpceptionBlock
from zoo.nets.segnet import SegNet

W = 0.125  # 1/8 of VGG16's channels keeps the nets tiny


def _make(name: str, in_channels: int, aux_channels: int, num_classes: int = 2) -> nn.Module:
    torch.manual_seed(0)
    if name == "segnet":
        return SegNet(num_classes, in_channels, width=W)
    if name == "fusenet":
        return FuseNet(num_classes, in_channels, aux_channels, width=W)
    return RTFNet(num_classes, in_channels, aux_channels, backbone="resnet18")


def _inputs(in_channels: int, aux_channels: int, h: int = 64, w: int = 64, b: int = 2):
    g = torch.Generator().manual_seed(1)
    x = torch.rand(b, in_channels, h, w, generator=g, requires_grad=True)
    aux = torch.rand(b, aux_channels, h, w, generator=g, requires_grad=True) if aux_channels else None
    return x, aux


CASES = [
    ("segnet", 1, 0),
    ("segnet", 3, 0),
    ("segnet", 4, 0),
    ("segnet", 6, 0),
    ("fusenet", 3, 1),
    ("fusenet", 3, 3),
    ("fusenet", 1, 0),
    ("fusenet", 3, 0),
    ("rtfnet", 3, 1),
    ("rtfnet", 3, 3),
    ("rtfnet", 1, 0),
    ("rtfnet", 3, 0),
]


@pytest.mark.parametrize("name,in_channels,aux_channels", CASES)
def test_forward_backward_every_setup(name, in_channels, aux_channels):
    net = _make(name, in_channels, aux_channels, num_classes=3)
    x, aux = _inputs(in_channels, aux_channels)
    y = net(x, aux)
    assert y.shape == (2, 3, 64, 64)
    assert torch.isfinite(y).all()
    y.square().mean().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    if aux is not None:
        assert aux.grad is not None and aux.grad.abs().sum() > 0
    no_grad = [n for n, p in net.named_parameters() if p.grad is None]
    assert not no_grad, f"parameters without gradient: {no_grad[:5]}"


def test_registry_entries():
    assert {"segnet", "fusenet", "rtfnet"} <= set(list_models())
    assert get_entry("segnet").streams == 1 and get_entry("segnet").cls is SegNet
    assert get_entry("fusenet").streams == 2 and get_entry("fusenet").default_backbone == "vgg16_bn"
    entry = get_entry("rtfnet")
    assert entry.streams == 2 and "resnet50" in entry.backbones and "resnet152" in entry.backbones
    assert SegNet.size_divisor == FuseNet.size_divisor == RTFNet.size_divisor == 32


def test_vgg_encoder_layout_matches_torchvision():
    ours = VGG16BNEncoder(3).state_dict()
    theirs = torchvision.models.vgg.make_layers(torchvision.models.vgg.cfgs["D"], batch_norm=True).state_dict()
    assert {k: v.shape for k, v in ours.items()} == {f"features.{k}": v.shape for k, v in theirs.items()}


def test_segnet_decoder_unpools_with_the_encoders_indices():
    net = _make("segnet", 3, 0).eval()
    pooled, unpooled = [], []
    for i in range(net.encoder.num_blocks):
        pool = net.encoder.features[net.encoder._blocks[i][1]]
        pool.register_forward_hook(lambda m, inp, out: pooled.append(out[1]))
    net.decoder.unpool.register_forward_hook(lambda m, inp, out: unpooled.append((inp[1], out)))
    x, _ = _inputs(3, 0)
    net(x.detach())
    assert len(pooled) == len(unpooled) == 5
    for enc_idx, (dec_idx, out) in zip(reversed(pooled), unpooled):
        assert torch.equal(enc_idx, dec_idx)
        # every non-zero of the unpooled map sits at an argmax position of the encoder
        mask = torch.zeros_like(out).flatten(2).scatter_(2, enc_idx.flatten(2), 1.0).view_as(out)
        assert (out[mask == 0] == 0).all()


def test_max_unpool_equals_torch_and_passes_gradients():
    x = torch.randn(2, 3, 8, 12, dtype=torch.float64)
    y, idx = nn.MaxPool2d(2, 2, return_indices=True)(x)
    y.requires_grad_(True)
    ours = MaxUnpool2x2()(y, idx)
    assert torch.equal(ours, nn.MaxUnpool2d(2, 2)(y, idx))
    ours.sum().backward()
    assert torch.equal(y.grad, torch.ones_like(y))
    with pytest.raises(ValueError, match="one shape"):
        MaxUnpool2x2()(y, idx[..., :3])


def test_segnet_output_follows_the_argmax_pattern():
    torch.manual_seed(0)
    # train mode: batch statistics keep the activations of a random-init network from vanishing
    enc, dec = VGG16BNEncoder(3, W), SegNetDecoder((8, 16, 32, 64, 64), (2, 2, 3, 3, 3), 2)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        y, indices = enc(x)
        _, indices_flipped = enc(x.flip(-1))
        same = dec(y, indices)
        moved = dec(y, indices_flipped)
    assert (same - moved).abs().max() > 1e-2


def _zero_stream(encoder: nn.Module) -> None:
    """Zero every BN's affine parameters so that the stream's features are all zero after each ReLU."""
    with torch.no_grad():
        for m in encoder.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.weight.zero_()
                m.bias.zero_()


@pytest.mark.parametrize("name", ["fusenet", "rtfnet"])
def test_fusion_adds_the_aux_stream_into_the_rgb_stream(name):
    net = _make(name, 3, 1).eval()
    x, aux = _inputs(3, 1, b=1)
    with torch.no_grad():
        y = net(x, aux)
        assert not torch.allclose(y, net(x, torch.zeros_like(aux)), atol=1e-5)  # aux matters
        _zero_stream(net.aux_encoder)
        fused_zero = net(x, aux)
        # with a silent aux stream the sum is the RGB stream alone
        if name == "fusenet":
            alone = net.decoder(*net.rgb_encoder(x))
        else:
            alone = net.decoder(net.rgb_encoder(x)[-1])
    assert torch.allclose(fused_zero, alone, atol=1e-6)


def test_upception_doubles_resolution_and_ends_in_signed_logits():
    block = UpceptionBlock(16, 8)
    assert block(torch.rand(2, 16, 4, 6)).shape == (2, 8, 8, 12)
    net = _make("rtfnet", 3, 0, num_classes=1).eval()
    with torch.no_grad():
        y = net(torch.rand(1, 3, 64, 64))
    assert (y < 0).any(), "logits must be allowed below zero"


@pytest.fixture(scope="module")
def vgg_file(tmp_path_factory):
    """A torchvision vgg16_bn state_dict (classifier shrunk to keep the file small, its keys kept)."""
    torch.manual_seed(2)
    features = torchvision.models.vgg.make_layers(torchvision.models.vgg.cfgs["D"], batch_norm=True)
    for m in features.modules():  # random running stats, so a test can see they are loaded
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.normal_()
            m.running_var.uniform_(0.5, 2.0)
    sd = {f"features.{k}": v for k, v in features.state_dict().items()}
    sd.update(
        {
            "classifier.0.weight": torch.rand(4, 8),
            "classifier.0.bias": torch.rand(4),
            "classifier.6.weight": torch.rand(10, 4),
            "classifier.6.bias": torch.rand(10),
        }
    )
    path = tmp_path_factory.mktemp("weights") / "vgg16_bn.pth"
    torch.save(sd, path)
    return path, sd


@pytest.fixture(scope="module")
def resnet18_file(tmp_path_factory):
    torch.manual_seed(3)
    sd = torchvision.models.resnet18(weights=None).state_dict()
    path = tmp_path_factory.mktemp("weights") / "resnet18.pth"
    torch.save(sd, path)
    return path, sd


def test_fusenet_loads_vgg_weights_into_both_streams(vgg_file):
    path, sd = vgg_file
    net = FuseNet(2, 3, aux_channels=1, backbone_weights=path)
    rgb, aux = net.rgb_encoder.state_dict(), net.aux_encoder.state_dict()
    first = sd["features.0.weight"]
    assert torch.equal(rgb["features.0.weight"], first)
    assert torch.allclose(aux["features.0.weight"], first.mean(dim=1, keepdim=True))
    for key in ("features.40.weight", "features.41.running_mean", "features.1.running_var"):
        assert torch.equal(rgb[key], sd[key]) and torch.equal(aux[key], sd[key])


def test_segnet_loads_timm_keys_and_adapts_four_channels(vgg_file, tmp_path):
    _, sd = vgg_file
    timm_sd = {k: v for k, v in sd.items() if k.startswith("features.")}
    timm_sd.update({"pre_logits.fc1.weight": torch.rand(4, 8, 1, 1), "head.fc.weight": torch.rand(10, 4)})
    path = tmp_path / "vgg16_bn_timm.safetensors"
    from safetensors.torch import save_file

    save_file(timm_sd, str(path))
    net = SegNet(2, in_channels=4, backbone_weights=path)
    w = net.encoder.features[0].weight
    assert w.shape[1] == 4
    assert torch.equal(w[:, :3], sd["features.0.weight"])
    assert torch.allclose(w[:, 3:], sd["features.0.weight"].mean(dim=1, keepdim=True))


def test_timm_vgg16_bn_feature_keys_fit_the_encoder():
    theirs = {
        k: v.shape
        for k, v in timm.create_model("vgg16_bn", pretrained=False).state_dict().items()
        if k.startswith("features.")
    }
    assert theirs == {k: v.shape for k, v in VGG16BNEncoder(3).state_dict().items()}


def test_rtfnet_loads_resnet_weights_into_both_streams(resnet18_file):
    path, sd = resnet18_file
    net = RTFNet(2, 3, aux_channels=1, backbone="resnet18", backbone_weights=path)
    assert torch.equal(net.rgb_encoder.conv1.weight, sd["conv1.weight"])
    assert torch.allclose(net.aux_encoder.conv1.weight, sd["conv1.weight"].mean(dim=1, keepdim=True))
    for key in ("layer4.1.conv2.weight", "layer2.0.downsample.1.running_mean"):
        assert torch.equal(net.rgb_encoder.state_dict()[key], sd[key])
        assert torch.equal(net.aux_encoder.state_dict()[key], sd[key])


def test_wrong_weights_file_names_it(vgg_file, resnet18_file, tmp_path):
    vgg_path, _ = vgg_file
    resnet_path, _ = resnet18_file
    with pytest.raises(WeightsError, match="resnet18.pth"):
        SegNet(2, backbone_weights=resnet_path)
    with pytest.raises(WeightsError, match="vgg16_bn.pth"):
        RTFNet(2, aux_channels=1, backbone="resnet18", backbone_weights=vgg_path)
    with pytest.raises(WeightsError, match="resnet18.pth"):  # right family, wrong depth
        RTFNet(2, backbone="resnet34", backbone_weights=resnet_path)
    missing = tmp_path / "nope.pth"
    with pytest.raises(WeightsError, match="nope.pth"):
        FuseNet(2, aux_channels=3, backbone_weights=missing)
    with pytest.raises(ValueError, match="width=1.0"):
        FuseNet(2, aux_channels=1, width=W, backbone_weights=vgg_path)


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="aux_channels must be 0"):
        SegNet(2, aux_channels=1)
    with pytest.raises(ValueError, match="backbone"):
        FuseNet(2, backbone="resnet50")
    with pytest.raises(ValueError, match="backbone"):
        RTFNet(2, backbone="vgg16_bn")
    with pytest.raises(ValueError, match="width"):
        SegNet(2, width=0)
    seg = _make("segnet", 3, 0)
    with pytest.raises(ValueError, match="aux must be None"):
        seg(torch.rand(1, 3, 64, 64), torch.rand(1, 1, 64, 64))
    with pytest.raises(ShapeError):
        seg(torch.rand(1, 4, 64, 64))
    with pytest.raises(ValueError, match="multiples of 32"):
        seg(torch.rand(1, 3, 64, 70))
    for name in ("fusenet", "rtfnet"):
        net = _make(name, 3, 1)
        with pytest.raises(ValueError, match="aux is required"):
            net(torch.rand(1, 3, 64, 64))
        with pytest.raises(ShapeError):
            net(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64))
        with pytest.raises(ValueError, match="must match x"):
            net(torch.rand(1, 3, 64, 64), torch.rand(1, 1, 32, 64))
        single = _make(name, 3, 0)
        with pytest.raises(ValueError, match="aux must be None"):
            single(torch.rand(1, 3, 64, 64), torch.rand(1, 1, 64, 64))


FACTORY_KWARGS = {"segnet": {"width": W}, "fusenet": {"width": W}, "rtfnet": {"backbone": "resnet18"}}


def _frame(h: int = 50, w: int = 70):
    g = torch.Generator().manual_seed(4)
    rgb = torch.rand(1, 3, h, w, generator=g)
    depth = 2.0 + 20.0 * torch.rand(1, 1, h, w, generator=g)
    depth[..., :3, :5] = 0.0  # missing measurements
    camera_matrix = torch.tensor([[60.0, 0.0, w / 2], [0.0, 60.0, h / 2], [0.0, 0.0, 1.0]])
    return rgb, depth, camera_matrix


@pytest.mark.parametrize("name", ["segnet", "fusenet", "rtfnet"])
@pytest.mark.parametrize("setup", ["rgbd", "sne-rgbd"])
def test_create_model_end_to_end(name, setup):
    torch.manual_seed(0)
    model = zoo.create_model(name, setup=setup, num_classes=2, **FACTORY_KWARGS[name])
    expected = (6 if setup == "sne-rgbd" else 4, 0) if name == "segnet" else (3, 3 if setup == "sne-rgbd" else 1)
    assert (model.net.in_channels, getattr(model.net, "aux_channels", 0)) == expected
    rgb, depth, camera_matrix = _frame()
    logits = model(rgb=rgb, depth=depth, camera_matrix=camera_matrix)  # 50x70: padded to 64x96, cropped back
    assert logits.shape == (1, 2, 50, 70)
    assert torch.isfinite(logits).all()
    logits.mean().backward()
    assert all(p.grad is not None for p in model.net.parameters())


@pytest.mark.parametrize("name", ["segnet", "fusenet"])
def test_unpooling_nets_export_to_onnx(name, tmp_path):
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    net = _make(name, 3, 0 if name == "segnet" else 1).eval()
    x, aux = _inputs(3, 0 if name == "segnet" else 1, b=1)
    inputs = (x.detach(),) if aux is None else (x.detach(), aux.detach())
    path = tmp_path / f"{name}.onnx"
    with warnings.catch_warnings():  # tracer and exporter deprecation noise; the numbers are checked below
        warnings.simplefilter("ignore")
        torch.onnx.export(net, inputs, str(path), opset_version=17, dynamo=False)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {i.name: t.numpy() for i, t in zip(session.get_inputs(), inputs)}
    with torch.no_grad():
        expected = net(*inputs)
    assert torch.allclose(torch.from_numpy(session.run(None, feeds)[0]), expected, atol=1e-4)


def test_fusenet_dropout_only_in_training_and_keeps_the_weights_layout():
    torch.manual_seed(0)
    net = FuseNet(2, 3, 1, width=W, dropout=0.4)
    assert set(net.state_dict()) == set(FuseNet(2, 3, 1, width=W).state_dict())
    assert sum(isinstance(m, nn.Dropout) for m in net.decoder.modules()) == 3
    x, aux = _inputs(3, 1)
    x, aux = x.detach(), aux.detach()
    with torch.no_grad():
        torch.manual_seed(1)
        a = net(x, aux)
        torch.manual_seed(2)
        b = net(x, aux)
        assert not torch.allclose(a, b)
        net.eval()
        assert torch.equal(net(x, aux), net(x, aux))
    with pytest.raises(ValueError, match="dropout"):
        FuseNet(2, 3, 1, width=W, dropout=1.0)


def test_segnet_classifier_std_starts_near_zero_logits_and_changes_nothing_else():
    # He-normal fan-out on a 2-output classifier gives initial logits of std ~3 (initial loss ~2x ln 2), which
    # made a from-scratch SegNet collapse to the background prior in a study run; N(0, 0.01) starts near 0.
    x = torch.rand(2, 3, 64, 96)
    torch.manual_seed(0)
    he = SegNet(2, width=W)
    torch.manual_seed(0)
    small = SegNet(2, width=W, classifier_std=0.01)
    classifier = small.decoder.blocks[-1][-1]
    assert isinstance(classifier, nn.Conv2d) and classifier.out_channels == 2
    assert float(classifier.weight.std()) == pytest.approx(0.01, rel=0.2) and not classifier.bias.any()
    he_params, small_params = dict(he.named_parameters()), dict(small.named_parameters())
    assert he_params.keys() == small_params.keys()  # the same checkpoint layout
    changed = [k for k in he_params if not torch.equal(he_params[k], small_params[k])]
    name = next(n for n, m in small.named_modules() if m is classifier)
    assert changed == [f"{name}.weight"]  # its bias was zero before too
    with torch.no_grad():
        assert small(x).std() < 0.1 * he(x).std()
    for bad in (0.0, -0.01):
        with pytest.raises(ValueError, match="classifier_std"):
            SegNet(2, width=W, classifier_std=bad)
