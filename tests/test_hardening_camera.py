"""Issue #10.4 (normals part): the camera matrix is checked as the normals use it, after the cast to the working
dtype, and within the range where the estimate cannot overflow; #10.12: the batch-mismatch message."""

from __future__ import annotations

import pytest
import torch

from sne_kornia.normals import SNE, estimate_normals
from sne_kornia.normals._methods import inverse_depth, normals_from_inverse_depth
from sne_kornia.normals.checks import camera_matrix_limit, check_camera_matrix, working_dtype

METHODS = ("tangent", "sne", "3f2n-mean", "3f2n-median")


def _k(f, c=8.0, dtype=torch.float64):
    return torch.tensor([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]], dtype=dtype)


def _depth(dtype=torch.float32):
    g = torch.Generator().manual_seed(0)
    d = 1 + 100 * torch.rand(1, 1, 12, 16, generator=g, dtype=dtype)
    d[0, 0, 3, 3] = 1e-3  # a steep gradient: the largest products with fx
    return d


@pytest.mark.parametrize("fx", [1e39, 1e300])
def test_a_float64_matrix_that_overflows_float32_is_refused(fx):
    # before: it passed "must be finite", became inf in float32, 96 % NaN output with a True mask
    with pytest.raises(ValueError, match=r"camera_matrix cast to torch.float32 .* must be finite, got \[\[\[inf"):
        estimate_normals(_depth(), _k(fx))


def test_a_float64_matrix_that_underflows_float32_is_refused():
    with pytest.raises(ValueError, match=r"cast to torch.float32 .* needs fx, fy > 0"):
        estimate_normals(_depth(), _k(1e-50))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("fx", [1e10, 1e25, 3e38])
def test_float32_focal_lengths_past_the_limit_are_refused_not_answered_with_a_false_mask(fx, method):
    # before: fx = 1e25 gave a True mask with all-zero normals (and NaN with "sne")
    with pytest.raises(ValueError, match=r"must be at most 4.29e\+09 in magnitude for normals computed in"):
        estimate_normals(_depth(), _k(fx, dtype=torch.float32), method=method)


@pytest.mark.parametrize("where", ["cx", "cy"])
def test_a_huge_principal_point_is_refused(where):
    k = _k(500.0, dtype=torch.float32)
    k[0 if where == "cx" else 1, 2] = -1e12
    with pytest.raises(ValueError, match="fx, fy, cx, cy must be at most"):
        estimate_normals(_depth(), k)


def _normals_in(dtype, k, method, depth):
    """The normals as estimate_normals computes them in ``dtype``, past its checks (the float64 range is only
    reached that way while estimate_normals checks every matrix against float32, its default)."""
    inv, valid = inverse_depth(depth, "depth", None)
    return normals_from_inverse_depth(inv, valid, k[None], method, "edge_aware", 3, "camera")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("through", ["estimate_normals", "kernels"])
def test_at_the_limit_the_normals_are_unit_where_valid_with_finite_gradients(method, dtype, through):
    limit = camera_matrix_limit(dtype if through == "kernels" else torch.float32)
    for f, c in ((limit, limit), (limit, -limit), (1e-30, 8.0), (500.0, limit)):
        depth = _depth(dtype).requires_grad_(True)
        k = _k(f, c, dtype=dtype)
        if through == "kernels":
            n, mask = _normals_in(dtype, k, method, depth)
        else:
            n, mask = estimate_normals(depth, k, method=method, return_mask=True)
        assert torch.isfinite(n).all() and mask.any()
        norm = n.detach().norm(dim=1, keepdim=True)
        assert torch.allclose(norm[mask], torch.ones((), dtype=dtype), atol=1e-4, rtol=0), (f, c)
        assert (n.detach()[~mask.expand_as(n)] == 0).all()
        (grad,) = torch.autograd.grad(n.sum(), depth)
        assert torch.isfinite(grad).all()


def test_the_limit_follows_the_working_dtype():
    assert working_dtype(torch.float16) == working_dtype(torch.bfloat16) == torch.float32
    assert camera_matrix_limit(torch.float16) == camera_matrix_limit(torch.float32) == pytest.approx(4.29e9, rel=1e-2)
    assert camera_matrix_limit(torch.float64) == pytest.approx(1.16e77, rel=1e-2)
    k = _k(1e39)
    # float32 is the default (safe for every depth); float64 depth may ask for its range
    with pytest.raises(ValueError, match="float32"):
        check_camera_matrix(k, 1)
    assert check_camera_matrix(k, 1, torch.float64).shape == (1, 3, 3)
    with pytest.raises(ValueError, match=r"at most 1.16e\+77 .* torch.float64"):
        check_camera_matrix(_k(1e100), 1, torch.float64)


def test_sne_module_checks_its_stored_matrix_the_same_way():
    with pytest.raises(ValueError, match="cast to torch.float32"):
        SNE(_k(1e39))
    with pytest.raises(ValueError, match="at most"):
        SNE(_k(1e20, dtype=torch.float32))


@pytest.mark.parametrize(("n", "batch", "tail"), [(3, 1, "(1, 3, 3)"), (3, 2, "or one per depth map, (2, 3, 3)")])
def test_a_matrix_batch_that_does_not_fit_reads_plainly(n, batch, tail):
    k = _k(500.0, dtype=torch.float32).expand(n, 3, 3)
    with pytest.raises(ValueError) as info:
        estimate_normals(torch.ones(batch, 1, 12, 16), k)
    msg = str(info.value)
    assert msg.startswith(f"camera_matrix holds {n} matrices but depth has batch {batch}: give one matrix")
    assert msg.endswith(tail) and "1 or 1" not in msg
