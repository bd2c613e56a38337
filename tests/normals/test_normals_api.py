"""estimate_normals / SNE as users call them: shapes, dtypes, devices, errors, the module, tracing and export."""

from __future__ import annotations

import pytest
import torch
from kornia.core.exceptions import ShapeError

import sne_kornia
import sne_kornia.normals as normals_pkg
from sne_kornia.normals.estimate import DEFAULT_METHOD, METHODS, SNE, estimate_normals


def test_public_api_exported() -> None:
    # The package exports the API of estimate.py; the top level keeps its names.
    assert normals_pkg.estimate_normals is estimate_normals is sne_kornia.estimate_normals
    assert normals_pkg.SNE is SNE is sne_kornia.SNE
    assert normals_pkg.METHODS == METHODS and DEFAULT_METHOD in METHODS
    assert normals_pkg.DEFAULT_KERNEL in normals_pkg.KERNELS
    assert normals_pkg.DEFAULT_KERNEL_SIZE in normals_pkg.KERNELS[normals_pkg.DEFAULT_KERNEL]
    assert set(normals_pkg.__all__) >= {"estimate_normals", "SNE", "METHODS", "ORIENTATIONS", "DEFAULT_METHOD"}


class TestSmokeAndShapes:
    def test_smoke(self, bumpy_depth, make_camera) -> None:
        depth = bumpy_depth(1, 12, 16)
        n, mask = estimate_normals(depth, make_camera(), return_mask=True)
        assert n.shape == (1, 3, 12, 16) and mask.shape == (1, 1, 12, 16) and mask.dtype == torch.bool
        assert n.dtype == depth.dtype
        norms = n.norm(dim=1, keepdim=True)
        torch.testing.assert_close(norms[mask], torch.ones_like(norms[mask]))
        assert bool((norms[~mask] == 0).all())

    @pytest.mark.parametrize("b,h,w", [(1, 5, 5), (2, 9, 14), (3, 16, 7)])
    @pytest.mark.parametrize("method", METHODS)
    def test_cardinality(self, b: int, h: int, w: int, method: str, dtype, bumpy_depth, make_camera) -> None:
        depth = bumpy_depth(b, h, w, dtype)
        n, mask = estimate_normals(depth, make_camera(dtype), method=method, return_mask=True)
        assert n.shape == (b, 3, h, w) and mask.shape == (b, 1, h, w) and n.dtype == dtype
        # Borders never have a full window; everything else here is valid.
        assert not mask[..., 0, :].any() and not mask[..., :, -1].any()
        assert bool(mask[..., 1:-1, 1:-1].all())

    @pytest.mark.parametrize("kernel,size", [("sobel", 5), ("prewitt", 7)])
    def test_border_width(self, kernel: str, size: int, bumpy_depth, make_camera) -> None:
        depth = bumpy_depth(1, 20, 20)
        _, mask = estimate_normals(depth, make_camera(), kernel=kernel, kernel_size=size, return_mask=True)
        h = size // 2
        assert not mask[..., :h, :].any() and not mask[..., -h:, :].any() and not mask[..., :, :h].any()
        assert bool(mask[..., h:-h, h:-h].all())

    def test_camera_matrix_broadcast(self, bumpy_depth, make_camera) -> None:
        depth = bumpy_depth(2, 10, 12)
        k = make_camera()
        n2 = estimate_normals(depth, k)
        torch.testing.assert_close(estimate_normals(depth, k[None]), n2)
        torch.testing.assert_close(estimate_normals(depth, k[None].expand(2, 3, 3)), n2)
        k2 = torch.stack([k, k.clone()])
        k2[1, 0, 0] = 250.0
        both = estimate_normals(depth, k2)
        torch.testing.assert_close(both[0], n2[0])
        k_b = k.clone()
        k_b[0, 0] = 250.0
        torch.testing.assert_close(both[1], estimate_normals(depth[1:], k_b)[0])

    def test_input_not_modified(self, bumpy_depth, make_camera) -> None:
        depth = bumpy_depth(1, 10, 12)
        depth[0, 0, 4, 4] = float("nan")
        depth[0, 0, 2, 2] = 0.0
        k = make_camera()
        before, k_before = depth.clone(), k.clone()
        estimate_normals(depth, k, mask=torch.ones_like(depth, dtype=torch.bool))
        torch.testing.assert_close(depth, before, equal_nan=True)
        torch.testing.assert_close(k, k_before)


class TestExceptions:
    def test_depth(self, make_camera) -> None:
        k = make_camera()
        with pytest.raises(TypeError, match="depth must be a torch.Tensor"):
            estimate_normals([[1.0]], k)  # type: ignore[arg-type]
        with pytest.raises(ShapeError):
            estimate_normals(torch.rand(8, 8), k)
        with pytest.raises(ShapeError, match=r"expected 1"):
            estimate_normals(torch.rand(1, 2, 8, 8), k)
        with pytest.raises(TypeError, match="floating point"):
            estimate_normals(torch.ones(1, 1, 8, 8, dtype=torch.int32), k)
        with pytest.raises(ValueError, match="larger than 4x4"):
            estimate_normals(torch.rand(1, 1, 4, 9) + 1, k, kernel="sobel", kernel_size=5)

    def test_camera_matrix(self, make_camera) -> None:
        depth = torch.rand(1, 1, 8, 8) + 1
        k = make_camera(torch.float32)
        with pytest.raises(TypeError, match="camera_matrix must be a torch.Tensor"):
            estimate_normals(depth, k.tolist())  # type: ignore[arg-type]
        with pytest.raises(ShapeError):
            estimate_normals(depth, k[:2])
        with pytest.raises(ShapeError):
            estimate_normals(depth, k[None, None])
        with pytest.raises(TypeError, match="floating point"):
            estimate_normals(depth, k.int())
        with pytest.raises(ValueError, match="camera_matrix holds 3 matrices but depth has batch 1"):
            estimate_normals(depth, k[None].expand(3, 3, 3))
        for (r, c), value, match in [
            ((0, 1), 0.5, "skew"),
            ((1, 1), 0.0, "singular"),
            ((2, 2), 2.0, "pinhole"),
            ((0, 2), float("nan"), "finite"),
            ((0, 0), -400.0, r"fx, fy > 0"),
        ]:
            bad = k.clone()
            bad[r, c] = value
            with pytest.raises(ValueError, match=match):
                estimate_normals(depth, bad)

    @pytest.mark.parametrize(
        "kwargs,match",
        [
            ({"method": "3f2n"}, "method must be one of"),
            ({"kernel": "gauss"}, "kernel must be one of"),
            ({"kernel": "scharr", "kernel_size": 5}, r"valid \(kernel, sizes\)"),
            ({"kernel_size": 4}, "kernel_size 4"),
            ({"orientation": "up"}, "orientation must be one of"),
            ({"input_type": "inverse"}, "input_type must be one of"),
        ],
    )
    def test_settings(self, kwargs: dict, match: str, make_camera) -> None:
        with pytest.raises(ValueError, match=match):
            estimate_normals(torch.rand(1, 1, 8, 8) + 1, make_camera(torch.float32), **kwargs)
        with pytest.raises(ValueError, match=match):
            SNE(make_camera(torch.float32), **kwargs)

    def test_mask(self, make_camera) -> None:
        depth = torch.rand(1, 1, 8, 8) + 1
        k = make_camera(torch.float32)
        with pytest.raises(TypeError, match="bool"):
            estimate_normals(depth, k, mask=torch.ones_like(depth))
        with pytest.raises(ValueError, match="shape"):
            estimate_normals(depth, k, mask=torch.ones(1, 1, 8, 7, dtype=torch.bool))
        with pytest.raises(TypeError, match="mask must be a bool torch.Tensor"):
            estimate_normals(depth, k, mask=[[True]])  # type: ignore[arg-type]

    def test_module_needs_camera(self) -> None:
        with pytest.raises(ValueError, match="needs a camera_matrix"):
            SNE()(torch.rand(1, 1, 8, 8) + 1)


class TestModule:
    def test_module_equals_function(self, bumpy_depth, make_camera) -> None:
        depth = bumpy_depth(2, 10, 12)
        k = make_camera()
        kwargs = {"method": "3f2n-median", "kernel": "prewitt", "kernel_size": 5, "orientation": "away"}
        module = SNE(k, **kwargs)
        torch.testing.assert_close(module(depth), estimate_normals(depth, k, **kwargs))
        torch.testing.assert_close(SNE(**kwargs)(depth, k), estimate_normals(depth, k, **kwargs))
        n, mask = SNE(k, return_mask=True)(depth)
        n2, mask2 = estimate_normals(depth, k, return_mask=True)
        torch.testing.assert_close(n, n2)
        assert torch.equal(mask, mask2)

    def test_buffer_and_repr(self, make_camera) -> None:
        module = SNE(make_camera(torch.float32), kernel="scharr")
        assert "camera_matrix" in dict(module.named_buffers())
        assert "kernel='scharr'" in repr(module) and f"method='{DEFAULT_METHOD}'" in repr(module)
        module = module.to(torch.float64)
        assert module.camera_matrix.dtype == torch.float64
        assert "camera_matrix" in module.state_dict()
        assert SNE().camera_matrix is None

    def test_in_augmentation_sequential(self, bumpy_depth, make_camera) -> None:
        import kornia.augmentation as K

        depth = bumpy_depth(2, 10, 12, torch.float32)
        seq = K.AugmentationSequential(SNE(make_camera(torch.float32)))
        torch.testing.assert_close(seq(depth), estimate_normals(depth, make_camera(torch.float32)))


def test_noncontiguous(bumpy_depth, make_camera) -> None:
    base = bumpy_depth(2, 12, 18).transpose(-1, -2)  # (2, 1, 18, 12), not contiguous
    assert not base.is_contiguous()
    k = make_camera()
    torch.testing.assert_close(estimate_normals(base, k), estimate_normals(base.contiguous(), k))
    sliced = bumpy_depth(1, 12, 30)[..., ::2]
    torch.testing.assert_close(estimate_normals(sliced, k), estimate_normals(sliced.contiguous(), k))


@pytest.mark.parametrize("half", [torch.float16, torch.bfloat16])
def test_half_dtypes(half: torch.dtype, bumpy_depth, make_camera) -> None:
    depth = bumpy_depth(1, 12, 14, torch.float32)
    k = make_camera(torch.float32)
    ref = estimate_normals(depth.to(half).float(), k)
    n = estimate_normals(depth.to(half), k)
    assert n.dtype == half
    torch.testing.assert_close(n.float(), ref, atol=1e-2 if half == torch.float16 else 2e-2, rtol=0)


def test_device(device: torch.device, bumpy_depth, make_camera) -> None:
    if device.type != "cuda":
        pytest.skip("CUDA not available")
    depth = bumpy_depth(2, 12, 14, torch.float32)
    k = make_camera(torch.float32)
    for method in METHODS:
        on_dev = estimate_normals(depth.to(device), k.to(device), method=method)
        assert on_dev.device.type == "cuda"
        torch.testing.assert_close(on_dev.cpu(), estimate_normals(depth, k, method=method), atol=1e-5, rtol=0)
    module = SNE(k).to(device)
    assert module(depth.to(device)).device.type == "cuda"


@pytest.mark.parametrize("method", ["tangent", "sne"])
def test_compile(method: str, bumpy_depth, make_camera) -> None:
    depth = bumpy_depth(1, 10, 12, torch.float32)
    module = SNE(make_camera(torch.float32), method=method)
    compiled = torch.compile(module, backend="aot_eager")
    torch.testing.assert_close(compiled(depth), module(depth))


def test_onnx(tmp_path, bumpy_depth, make_camera) -> None:
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    depth = bumpy_depth(1, 12, 16, torch.float32)
    depth[0, 0, 5, 5] = 0.0
    module = SNE(make_camera(torch.float32)).eval()
    path = tmp_path / "sne.onnx"
    torch.onnx.export(
        module,
        (depth,),
        str(path),
        opset_version=17,
        input_names=["depth"],
        output_names=["normals"],
        dynamo=False,
        dynamic_axes={"depth": {0: "B", 2: "H", 3: "W"}, "normals": {0: "B", 2: "H", 3: "W"}},
    )
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    other = bumpy_depth(2, 14, 20, torch.float32, seed=9)
    for x in (depth, other):
        (out,) = session.run(None, {"depth": x.numpy()})
        torch.testing.assert_close(torch.from_numpy(out), module(x), atol=1e-4, rtol=0)


def test_official_sne_module_refuses_other_settings_when_made():
    """#10.13: SNE(official=True, method=...) is refused at construction, and its repr shows what it computes."""
    from sne_kornia.normals.estimate import SNE

    with pytest.raises(ValueError, match="official=True reproduces the authors' SNE.*method='3f2n-mean'"):
        SNE(official=True, method="3f2n-mean")
    with pytest.raises(ValueError, match="metric depth only"):
        SNE(official=True, input_type="disparity")
    assert repr(SNE(official=True)) == "SNE(official=True, return_mask=False, camera_matrix=at call)"
    assert "method='tangent'" in repr(SNE())


#: found by the long fuzz profile (bfloat16): a 14x15 disparity map whose values sit near 1e-30 around one 3e38, so
#: every other pixel is the per-image floor and no pixel has a whole 9x9 window; bfloat16 bits, base64.
_NO_WINDOW_DISPARITY = (
    "sg2bDQwOYw1iDYB/vQ0YDrANvg0UDqcNBQ5sDRcOfQ2WDRMOmw0FDh0OAw41Da8NAw4RDh8ORA3xDQ8OtA0iDmcN3g0uDYB/ZA39"
    "DcINpQ3MDUsN0Q0zDfINLg0NDk0NjQ1K8XENGg40DQcOtg0jDSsNmQ0ZDscNog2HDXENSnECDtENgg0CDg4OFQ4gDkQNCQ73DaIN"
    "4g14DWwNkg0/Dd4NsA2DDWJ/lg0TDtUNBA7fDVQN0g3HDWUN6Q0QDggOeg2LDRUOFg5DDc8N7A1kDXMN2A1WDR4OEQ4tDVcNUw23"
    "DQAA0A2YDQIOvw0GDroN4A3lDRAOVw1RDT8N0Q3mDZINyw3iDQcOlA3DDXkNiQ0SDnIN2w3XDdgNjg2wDTkNSQ3JDasNrg3eDZgN"
    "FQ4XDsANiQ2SDe4NDw7wDQQOFQ6bDREOmw29DYANCg5uDWANkA2FDYD/hg2lDQ4ObA1zDRsOLQ34DQoOCQ7/DQoOvg0VDhQODQ7u"
    "DRsOwA2A/7QNCw5ZDZ8Ncw1rDRYOSvFmDfwN5w1qDd4NyQ2TDb0NIQ5KcZsN"
)


def test_no_nan_gradient_where_no_pixel_has_a_window() -> None:
    # The discarded pixels' normalisation had a gradient of 0 * rsqrt(norm2)^3 = NaN where norm2 was tiny.
    import base64

    raw = torch.frombuffer(bytearray(base64.b64decode(_NO_WINDOW_DISPARITY)), dtype=torch.int16)
    disparity = raw.view(torch.bfloat16).reshape(1, 1, 14, 15)
    for dtype in (torch.bfloat16, torch.float32):
        d = disparity.to(dtype).clone().requires_grad_(True)
        n, mask = estimate_normals(
            d, torch.eye(3), method="3f2n-mean", kernel="sobel", kernel_size=9, input_type="disparity",
            return_mask=True,
        )  # fmt: skip
        assert not mask.any() and torch.equal(n, torch.zeros_like(n))
        (grad,) = torch.autograd.grad(n.float().sum(), d)
        assert torch.isfinite(grad).all(), dtype
