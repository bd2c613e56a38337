"""Fuzz: the normals (``estimate_normals`` / ``SNE``) over random shapes, dtypes, layouts, depth values (zeros,
negatives, NaN, inf, huge and tiny numbers), camera matrices (valid, singular, non-finite, overflowing the working
dtype, skewed, of the wrong batch, shape or dtype), masks and every method x kernel x size x input type x
orientation, with and without autograd.

Properties: a clear error (``ValueError`` -- kornia's ``ShapeError`` is one -- or ``TypeError``, naming the
argument) exactly where the contract says so, else normals of the depth's shape and dtype that are finite, a mask
that is True only where the normal is a unit vector, where the pixel's depth (and the user's mask) was usable and
the orientation holds, zeros elsewhere, and finite gradients. Planes (the one surface whose normal is known
exactly) give their normal under every method and kernel.

Two findings of the first runs have their own tests: gradients of float16 depth of a few millimetres (the float32
gradient rounded to float16, inf only where it leaves float16's range), and the paper's SNE / the 3F2N mean on
planes (a neighbour difference at rounding level once counted as a candidate; see PLANE_TOL_DEG_F32). A batch of
0 (#10.3), tiny depth (#10.5) and huge disparities are fixed and fuzzed as plain properties.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from fuzz_support import scaled
from hypothesis import example, given, settings
from hypothesis import strategies as st

from sne_kornia.normals import SNE, estimate_normals
from sne_kornia.normals.checks import camera_matrix_limit
from sne_kornia.normals.estimate import INPUT_TYPES, METHODS, ORIENTATIONS
from sne_kornia.normals.kernels import KERNELS, valid_kernel_pairs

DTYPES = (torch.float16, torch.bfloat16, torch.float32, torch.float64)
SPECIAL = (0.0, -0.0, -1.0, -1e30, math.nan, math.inf, -math.inf, 1e30, 3e38, 1e300, 1e-30, 1e-40, 1e-300)
ARGUMENTS = ("depth", "camera_matrix", "mask", "method", "kernel", "input_type", "orientation", "official")
#: |n| - 1 allowed where the mask is True (the output is rounded to the depth's dtype)
BATCH = st.integers(1, 3)
UNIT_TOL = {torch.float16: 2e-3, torch.bfloat16: 1.6e-2, torch.float32: 1e-5, torch.float64: 1e-10}


def _layout(t: torch.Tensor, how: str) -> torch.Tensor:
    """The same values in another memory layout."""
    if how == "strided":  # every other column of a wider tensor
        wide = torch.repeat_interleave(t, 2, dim=-1)
        return wide[..., ::2]
    if how == "transposed":
        return t.transpose(-1, -2).contiguous().transpose(-1, -2)
    if how == "channels_last":
        return t.contiguous(memory_format=torch.channels_last)
    return t


@st.composite
def depth_maps(draw, batch=BATCH, min_scale: float = 1e-30, min_side: int = 1):
    """``(depth, description)``: a ``(B, 1, H, W)`` map of a random dtype, scale, share of special values and
    layout; most sides at least ``min_side``, now and then smaller (from 1)."""
    dtype = draw(st.sampled_from(DTYPES))
    b = draw(batch)
    low = 1 if draw(st.integers(0, 9)) == 0 else min_side
    h, w = (draw(st.integers(low, max(low, min_side) + 12)) for _ in range(2))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = draw(st.sampled_from([s for s in (1e-30, 1e-8, 1e-3, 1.0, 30.0, 1e4, 1e20) if s >= min_scale]))
    kind = draw(st.sampled_from(["smooth", "noise", "steps"]))
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    if kind == "smooth":
        base = 1 + 0.1 * u + 0.05 * v * rng.uniform(-1, 1)
    elif kind == "noise":
        base = rng.uniform(0.5, 2.0, (h, w))
    else:
        base = np.where(u < w // 2, 1.0, rng.uniform(2, 50))
    values = np.broadcast_to(scale * base, (b, 1, h, w)).copy()
    share = draw(st.sampled_from([0.0, 0.0, 0.0, 0.05, 0.3, 1.0]))
    special = rng.random(values.shape) < share
    values[special] = rng.choice(np.array(SPECIAL), int(special.sum()))
    with np.errstate(over="ignore"):
        depth = torch.from_numpy(values).to(dtype)
    layout = draw(st.sampled_from(["contiguous", "strided", "transposed", "channels_last"]))
    return _layout(depth, layout), f"{dtype} {b}x{h}x{w} scale {scale:g} {kind} special {share} {layout}"


# -- camera matrices: (matrix or other object, what the contract says about it) ---------------------------------

VALID, REFUSE, BY_VALUE = "valid", "refuse", "by value"


@st.composite
def camera_matrices(draw, b: int, h: int, w: int):
    kind = draw(
        st.sampled_from(
            ["valid"] * 16 + ["extreme", "singular", "non-finite", "skew", "bad row", "int", "bool", "batch", "shape",
                            "list"]
        )
    )  # fmt: skip
    fx, fy = draw(st.floats(1.0, 5000.0)), draw(st.floats(1.0, 5000.0))
    cx, cy = draw(st.floats(-2.0 * w, 3.0 * w)), draw(st.floats(-2.0 * h, 3.0 * h))
    dtype = draw(st.sampled_from([torch.float32, torch.float64, torch.float16]))
    expect = VALID
    if kind == "extreme":
        fx, cx = (10.0 ** draw(st.floats(-60.0, 60.0)) for _ in range(2))
        cx = cx * draw(st.sampled_from([1, -1]))
        dtype = draw(st.sampled_from([torch.float32, torch.float64]))
        expect = BY_VALUE
    k = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    if kind == "singular":
        k[draw(st.sampled_from([0, 1])), draw(st.sampled_from([0, 1]))] *= 0.0 if draw(st.booleans()) else -1.0
        expect = REFUSE if bool(k[0, 0] <= 0 or k[1, 1] <= 0) else VALID
    elif kind == "non-finite":
        k[draw(st.integers(0, 2)), draw(st.integers(0, 2))] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        expect = REFUSE
    elif kind == "skew":
        k[0, 1] = draw(st.floats(0.01, 2.0))
        expect = REFUSE
    elif kind == "bad row":
        k[draw(st.sampled_from([(1, 0), (2, 0), (2, 1), (2, 2)]))] = 0.5
        expect = REFUSE
    k = k.to(dtype)
    if kind in ("int", "bool"):
        k = k.round().to(torch.int64 if kind == "int" else torch.bool)
        expect = REFUSE
    n = draw(st.sampled_from([0, 1, b]))  # 0: a (3, 3) matrix
    mat = k if n == 0 else k.expand(n, 3, 3).clone()
    if kind == "batch":
        mat = k.expand(b + 2, 3, 3).clone()  # neither 1 nor b
        expect = REFUSE
    elif kind == "shape":
        mat = draw(st.sampled_from([k[:2], k[None, None], k.reshape(9), torch.zeros(b, 3, 4, dtype=dtype)]))
        expect = REFUSE
    elif kind == "list":
        return k.tolist(), REFUSE, kind
    return mat, expect, kind


def _accepts_by_value(k: torch.Tensor) -> bool:
    """What the contract says of a matrix of extreme values: cast to float32 (the check's default working dtype),
    finite, fx, fy > 0 and every entry within the limit."""
    c = k.to(torch.float32)
    if not bool(torch.isfinite(c).all()):
        return False
    return bool((c[..., 0, 0] > 0).all() and (c[..., 1, 1] > 0).all()) and float(c.abs().max()) <= camera_matrix_limit(
        torch.float32
    )


@st.composite
def settings_(draw):
    method = draw(st.sampled_from(METHODS))
    if draw(st.integers(0, 19)) == 0:  # an unknown kernel or size
        kernel, size = draw(st.sampled_from([("bogus", 3), ("fd", 4), ("scharr", 5), ("edge_aware", 5), ("fd", 1)]))
        good = False
    else:
        kernel, size = draw(st.sampled_from(valid_kernel_pairs()))
        good = True
    return dict(
        method=method,
        kernel=kernel,
        kernel_size=size,
        input_type=draw(st.sampled_from(INPUT_TYPES)),
        orientation=draw(st.sampled_from(ORIENTATIONS)),
    ), good


def _clear(exc: BaseException) -> bool:
    return isinstance(exc, (ValueError, TypeError)) and any(a in str(exc) for a in ARGUMENTS)


def _check_result(depth, k, opts, user_mask, normals, mask, why, official=False):
    b, _, h, w = depth.shape
    assert normals.shape == (b, 3, h, w) and normals.dtype == depth.dtype, why
    assert mask.shape == (b, 1, h, w) and mask.dtype == torch.bool, why
    n = normals.detach().double()
    assert torch.isfinite(n).all(), f"non-finite normals: {why}"
    norm = n.norm(dim=1, keepdim=True)
    unit_tol = max(UNIT_TOL[depth.dtype], UNIT_TOL[torch.float32] if official else 0.0)  # official: float32 inside
    assert ((norm[mask] - 1).abs() <= unit_tol).all(), f"mask True where |n| != 1: {why}"
    if not official:  # the authors' code answers (0, 0, -1) where it has no estimate (documented quirk)
        assert not (n * (~mask)).any(), f"non-zero normal where mask False: {why}"
    compute = torch.float64 if depth.dtype == torch.float64 else torch.float32
    d = depth.detach().to(compute)
    usable = (d > 0) & (d < math.inf) if opts["input_type"] == "disparity" else (d >= torch.finfo(compute).tiny)
    usable &= d < math.inf
    if user_mask is not None:
        usable &= user_mask
    assert not (mask & ~usable).any(), f"mask True on an unusable pixel: {why}"
    # orientation: n . ray <= 0 ("camera"), >= 0 ("away"), n_y <= 0 ("ny_nonpositive")
    kk = (k if k.dim() == 3 else k[None]).double().expand(b, 3, 3)
    uu = torch.arange(w, dtype=torch.float64).view(1, 1, w)
    vv = torch.arange(h, dtype=torch.float64).view(1, h, 1)
    ray_x = (uu - kk[:, 0, 2].view(-1, 1, 1)) / kk[:, 0, 0].view(-1, 1, 1)
    ray_y = (vv - kk[:, 1, 2].view(-1, 1, 1)) / kk[:, 1, 1].view(-1, 1, 1)
    dot = (n[:, 0] * ray_x + n[:, 1] * ray_y + n[:, 2]) / torch.sqrt(ray_x**2 + ray_y**2 + 1)
    tol = 3 * unit_tol + 1e-9
    m = mask[:, 0]
    if opts["orientation"] == "camera":
        assert (dot[m] <= tol).all(), f"camera orientation broken: {why}"
    elif opts["orientation"] == "away":
        assert (dot[m] >= -tol).all(), f"away orientation broken: {why}"
    else:
        assert (n[:, 1][m] <= tol).all(), f"ny_nonpositive orientation broken: {why}"


def _run_case(depth, k, expect, kind, opts, good, user_mask, mask_ok, grad, official, module, fuzz_tally, prop):
    why = f"{kind} K, {opts}, official={official}, mask={'none' if user_mask is None else mask_ok}, grad={grad}"
    pad = max(opts["kernel_size"] // 2, 1)
    small = depth.shape[-1] <= 2 * pad or depth.shape[-2] <= 2 * pad
    if expect == BY_VALUE:
        expect = VALID if _accepts_by_value(k) else REFUSE
    must_refuse = expect == REFUSE or not good or mask_ok is False
    must_refuse |= official and opts["input_type"] == "disparity"
    could_refuse = must_refuse or small or official  # official: settings that conflict with it are refused
    if grad:
        depth = depth.detach().requires_grad_(True)
    try:
        if module:
            sne = SNE(**{**opts, "official": official, "return_mask": True})
            normals, mask = sne(depth, k, mask=user_mask)
        else:
            normals, mask = estimate_normals(depth, k, mask=user_mask, official=official, return_mask=True, **opts)
    except (ValueError, TypeError) as exc:
        assert _clear(exc), f"unclear error {type(exc).__name__}: {exc} ({why})"
        assert could_refuse, f"refused a valid input: {exc} ({why})"
        fuzz_tally.record(prop, "clear error")
        return
    assert not must_refuse, f"accepted an input the contract refuses ({why})"
    _check_result(depth, k, opts, user_mask, normals, mask, why, official)
    if grad and normals.requires_grad:
        weights = torch.randn(normals.shape, generator=torch.Generator().manual_seed(1)).to(normals.dtype)
        (g,) = torch.autograd.grad((normals * weights).sum(), depth, allow_unused=True)
        assert g is None or torch.isfinite(g).all(), f"non-finite gradient: {why}"
    fuzz_tally.record(prop, "defined result")


@st.composite
def cases(draw, batch=BATCH, min_scale=1e-30):
    opts, good = draw(settings_())
    min_side = 2 * max(opts["kernel_size"] // 2, 1) + 1
    depth, desc = draw(depth_maps(batch=batch, min_scale=min_scale, min_side=min_side))
    b, _, h, w = depth.shape
    k, expect, kind = draw(camera_matrices(b, h, w))
    user_mask, mask_ok = None, None
    if draw(st.integers(0, 3)) == 0:
        rng = np.random.default_rng(draw(st.integers(0, 2**16)))
        user_mask = torch.from_numpy(rng.random((b, 1, h, w)) < 0.7)
        mask_ok = True
        bad = draw(st.sampled_from([None, None, None, "float", "shape"]))
        if bad == "float":
            user_mask, mask_ok = user_mask.float(), False
        elif bad == "shape":
            user_mask, mask_ok = user_mask[..., :-1] if w > 1 else user_mask[:, :, :0], False
    official = draw(st.integers(0, 9)) == 0
    if official:  # the official code's own settings, or a conflicting one now and then
        opts = dict(opts, method="sne", kernel="fd", kernel_size=3, orientation="ny_nonpositive")
        good = True
        if draw(st.booleans()):
            opts["method"] = draw(st.sampled_from(METHODS))
    return depth, desc, k, expect, kind, opts, good, user_mask, mask_ok, official


@given(case=cases(), grad=st.booleans(), module=st.booleans())
def test_normals_never_crash_nan_or_lie(case, grad, module, fuzz_tally):
    depth, desc, k, expect, kind, opts, good, user_mask, mask_ok, official = case
    # float16 depth whose true gradients leave float16's range: its own property below
    grad = grad and not _has_tiny(depth)
    _run_case(depth, k, expect, kind, opts, good, user_mask, mask_ok, grad, official, module, fuzz_tally,
              "normals: estimate_normals / SNE")  # fmt: skip


def _has_tiny(depth: torch.Tensor) -> bool:
    """float16 depth below 1e-2: d(normals)/d(depth) ~ 1/Z leaves float16's range (65504)."""
    d = depth.detach().double().abs()
    return depth.dtype == torch.float16 and bool(((d > 0) & (d < 1e-2)).any())


@given(case=cases(batch=st.just(0)), grad=st.booleans())
@settings(max_examples=scaled(10))
def test_an_empty_batch_gives_an_empty_result(case, grad, fuzz_tally):
    depth, desc, k, expect, kind, opts, good, user_mask, mask_ok, official = case
    _run_case(depth, k, expect, kind, opts, good, user_mask, mask_ok, grad, official, False, fuzz_tally,
              "normals: empty batch")  # fmt: skip


def _tiny_case(scale, dtype, method, seed, fuzz_tally, prop):
    g = torch.Generator().manual_seed(seed)
    depth = (scale * (1 + torch.rand(1, 1, 8, 9, generator=g, dtype=torch.float64))).to(dtype).requires_grad_(True)
    k = torch.tensor([[20.0, 0, 4], [0, 20.0, 4], [0, 0, 1]])
    n = estimate_normals(depth, k, method=method)
    assert torch.isfinite(n).all()
    (grad,) = torch.autograd.grad(n.sum(), depth)
    assert torch.isfinite(grad).all(), f"non-finite gradient at depth scale {scale:g} ({dtype}), {method}"
    fuzz_tally.record(prop, "defined result")


@given(
    scale_dtype=st.sampled_from([(1e-20, torch.float32), (1e-30, torch.float32), (1e-38, torch.float32),
                                 (1e-30, torch.bfloat16), (1e-200, torch.float64), (1e-300, torch.float64)]),
    method=st.sampled_from(METHODS),
    seed=st.integers(0, 99),
)  # fmt: skip
@settings(max_examples=scaled(10))
def test_tiny_depth_gradients(scale_dtype, method, seed, fuzz_tally):
    # #10.5: 1/Z^2 overflowed below ~1e-19 (float32); depth below the smallest one used is now invalid
    _tiny_case(*scale_dtype, method, seed, fuzz_tally, "normals: tiny depth gradients")


@given(scale=st.sampled_from([1e-3, 3e-3, 1.0]), method=st.sampled_from(METHODS), seed=st.integers(0, 99))
@settings(max_examples=scaled(5))
@example(scale=1e-3, method="3f2n-mean", seed=0)  # a float32 gradient of 8.6e4: beyond float16's 65504
def test_float16_depth_gradients_are_the_float32_ones(scale, method, seed, fuzz_tally):
    # Once an open finding (inf gradients for float16 depth of 1e-3 m); the defined result: float16 depth is
    # computed in float32, so its gradient is the float32 gradient rounded to float16 -- finite wherever that
    # gradient fits float16 (|g| <= 65504), and inf only where the true value does not fit the dtype.
    g = torch.Generator().manual_seed(seed)
    d16 = (scale * (1 + torch.rand(1, 1, 8, 9, generator=g, dtype=torch.float64))).half()
    k = torch.tensor([[20.0, 0, 4], [0, 20.0, 4], [0, 0, 1]])
    grads = []
    for depth in (d16.clone(), d16.float()):
        depth.requires_grad_(True)
        n = estimate_normals(depth, k, method=method)
        assert torch.isfinite(n).all()
        grads.append(torch.autograd.grad(n.float().sum(), depth)[0])
    g16, g32 = grads
    assert torch.isfinite(g32).all()
    assert torch.equal(g16, g32.half()), f"float16 gradient is not the float32 one rounded ({method}, {scale:g})"
    fits = g32.abs() <= torch.finfo(torch.float16).max
    assert torch.isfinite(g16[fits]).all()
    fuzz_tally.record("normals: float16 depth gradients", "defined result")


@given(top=st.sampled_from([1e30, 1e36, 3e38]), method=st.sampled_from(METHODS), seed=st.integers(0, 99))
@settings(max_examples=scaled(10))
def test_huge_disparity_gradients(top, method, seed, fuzz_tally):
    # the scale of inverse depth once came from a per-image mean that overflowed float32 with the sum of the
    # disparities: finite normals, NaN gradients everywhere
    g = torch.Generator().manual_seed(seed)
    disparity = 1e20 * (1 + torch.rand(1, 1, 8, 9, generator=g))
    disparity[0, 0, 4, 4] = top
    disparity.requires_grad_(True)
    k = torch.tensor([[20.0, 0, 4], [0, 20.0, 4], [0, 0, 1]])
    n = estimate_normals(disparity, k, method=method, input_type="disparity")
    assert torch.isfinite(n).all()
    (grad,) = torch.autograd.grad(n.sum(), disparity)
    assert torch.isfinite(grad).all(), f"non-finite gradient with a disparity of {top:g}, {method}"
    fuzz_tally.record("normals: huge disparity gradients", "defined result")


# -- planes: the normal is known exactly --------------------------------------------------------------------------


#: round-off on an exact plane, degrees: 0.1 in float32, 1e-3 in float64, for the tangent plane and the 3F2N median.
#: The paper's SNE and the 3F2N mean have their own test and bound (test_planes_candidate_methods): they weigh every
#: neighbour's candidate equally, and one along a direction of (almost) constant depth is ill-conditioned. Pure
#: rounding noise there made them 16.4 deg off in float64 (a camera-facing plane tilted by 1e-16) until a
#: difference of at most NOISE_ULPS units stopped counting (sne_kornia.normals._flat); just above that bound the
#: rounding still tilts the result, by at most 0.41 deg in 12,000 planes drawn near those directions.
PLANE_TOL_DEG_F32 = 0.1
CANDIDATE_TOL_DEG = 1.0
CANDIDATE_METHODS = ("sne", "3f2n-mean")


@st.composite
def planes(draw):
    dtype = draw(st.sampled_from([torch.float32, torch.float64]))
    h, w = draw(st.integers(12, 16)), draw(st.integers(12, 16))  # larger than every kernel
    fx, fy = draw(st.floats(5.0, 2000.0)), draw(st.floats(5.0, 2000.0))
    cx, cy = draw(st.floats(0.0, w - 1.0)), draw(st.floats(0.0, h - 1.0))
    theta = draw(st.floats(0.0, 1.1))  # tilt from the optical axis, up to 63 degrees
    phi = draw(st.floats(0.0, 2 * math.pi))
    n = torch.tensor(
        [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), -math.cos(theta)], dtype=torch.float64
    )
    dist = 10.0 ** draw(st.floats(-2.0, 3.0))
    return dtype, h, w, torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]], dtype=torch.float64), n, dist


#: found by the long profile while the bound also applied to the 3F2N median (at 64 units): every difference of
#: this float32 plane, tilted 0.45 deg, sits at ~64 units, and the median gave the optical axis
_NEAR_FACING_PLANE = (
    torch.float32, 12, 12, torch.tensor([[1029.0, 0, 0], [0, 5.0, 0], [0, 0, 1.0]], dtype=torch.float64),
    torch.tensor([0.0078124205273828315, 0.0, -0.9999694825770951], dtype=torch.float64), 1.0,
)  # fmt: skip


@given(plane=planes(), pair=st.sampled_from(valid_kernel_pairs()), method=st.sampled_from(METHODS),
       input_type=st.sampled_from(INPUT_TYPES))  # fmt: skip
@example(plane=_NEAR_FACING_PLANE, pair=("fd", 3), method="3f2n-median", input_type="disparity")
def test_planes_give_their_normal(plane, pair, method, input_type, fuzz_tally):
    if method in CANDIDATE_METHODS:  # their own test below
        method = "tangent" if method == "sne" else "3f2n-median"
    _plane_case(plane, pair, method, input_type, fuzz_tally, "normals: planes")


#: found by this suite: a plane tilted 1e-16 from facing the camera (rare in random draws, so kept as an example)
_KNOWN_BAD_PLANE = (
    torch.float64, 12, 12, torch.tensor([[5.0, 0, 0], [0, 5.0, 0], [0, 0, 1.0]], dtype=torch.float64),
    torch.tensor([1.1997121204657452e-16, 1.868440923775464e-16, -1.0], dtype=torch.float64), 1.0,
)  # fmt: skip

#: found by the long profile with an 8-unit bound: a plane 1.3e-11 from constant depth along v (fy = 604)
_ILL_CONDITIONED_PLANE = (
    torch.float64, 12, 12, torch.tensor([[5.0, 0, 8.0], [0, 604.0, 0], [0, 0, 1.0]], dtype=torch.float64),
    torch.tensor([0.8414709848078965, 1.3358657630198082e-11, -0.5403023058681398], dtype=torch.float64), 1.0,
)  # fmt: skip


@given(plane=planes(), pair=st.sampled_from(valid_kernel_pairs()), method=st.sampled_from(CANDIDATE_METHODS),
       input_type=st.sampled_from(INPUT_TYPES))  # fmt: skip
@settings(max_examples=scaled(10))
@example(plane=_KNOWN_BAD_PLANE, pair=("fd", 3), method="sne", input_type="depth")  # was 16.4 deg off (float64)
@example(plane=_ILL_CONDITIONED_PLANE, pair=("fd", 3), method="sne", input_type="depth")  # 1.0e-3 deg at 8 units
def test_planes_candidate_methods(plane, pair, method, input_type, fuzz_tally):
    _plane_case(plane, pair, method, input_type, fuzz_tally, "normals: planes, SNE / 3F2N mean")


def _plane_case(plane, pair, method, input_type, fuzz_tally, prop):
    dtype, h, w, k, n, dist = plane
    u, v = torch.meshgrid(torch.arange(w, dtype=torch.float64), torch.arange(h, dtype=torch.float64), indexing="xy")
    ray = torch.stack(((u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], torch.ones_like(u)))
    facing = torch.einsum("c,chw->hw", n, ray)  # n . ray < 0: the plane faces the camera there
    inv = -facing / dist  # 1/Z on the plane n . P = -dist
    if not bool((inv > 1e-6).all()):
        fuzz_tally.record(prop, "defined result")  # the plane is behind the camera somewhere: no case
        return
    values = inv if input_type == "disparity" else 1 / inv
    est, mask = estimate_normals(
        values[None, None].to(dtype), k.to(dtype), method=method, kernel=pair[0], kernel_size=pair[1],
        input_type=input_type, return_mask=True,
    )  # fmt: skip
    assert mask.any() or min(h, w) <= 2 * max(pair[1] // 2, 1)
    got = est[0].double().permute(1, 2, 0)[mask[0, 0]]
    # the angle by atan2(|a x b|, a . b): exact near 0, where arccos loses half the digits
    angle = torch.atan2(torch.linalg.cross(got, n.expand_as(got)).norm(dim=-1), got @ n)
    err = torch.rad2deg(angle).max().item() if angle.numel() else 0.0
    tol = PLANE_TOL_DEG_F32 if dtype == torch.float32 else 1e-3
    if method in CANDIDATE_METHODS:
        tol = CANDIDATE_TOL_DEG
    assert err <= tol, f"plane {n.tolist()} at {dist!r}, K {k.tolist()}: off by {err:.3g} deg ({method}, {pair})"
    fuzz_tally.record(prop, "defined result")


def test_the_kernel_table_is_what_is_fuzzed():
    assert set(KERNELS) == {name for name, _ in valid_kernel_pairs()}  # every kernel reaches the fuzz
