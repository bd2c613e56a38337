"""Fixtures of the normal-estimation tests: a pinhole camera, depth maps with known normals, angles between normals,
a runner of concurrent calls.

The factories are fixtures so that every test file of this folder shares them without importing another file.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest
import torch

Tensor = torch.Tensor


def _camera(dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu") -> Tensor:
    return torch.tensor([[400.0, 0.0, 15.5], [0.0, 380.0, 11.5], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def _rays(k: Tensor, h: int, w: int) -> tuple[Tensor, Tensor]:
    """``X / Z`` and ``Y / Z`` of every pixel, ``(h, w)`` each."""
    v, u = torch.meshgrid(
        torch.arange(h, dtype=k.dtype, device=k.device), torch.arange(w, dtype=k.dtype, device=k.device), indexing="ij"
    )
    return (u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1]


def _plane_depth(normal: Tensor, k: Tensor, h: int, w: int, offset: float = 4.0) -> Tensor:
    """Depth of the plane n . P + offset = 0 (n facing the camera), (1, 1, h, w)."""
    a, b = _rays(k, h, w)
    den = normal[0] * a + normal[1] * b + normal[2]
    assert bool((den < 0).all()), "plane not visible everywhere"
    return (-offset / den)[None, None]


def _bumpy_depth(b: int, h: int, w: int, dtype=torch.float64, seed: int = 0, noise: float = 0.05) -> Tensor:
    """A smooth, tilted, wavy surface with a little uniform noise, (b, 1, h, w)."""
    g = torch.Generator().manual_seed(seed)
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype), torch.arange(w, dtype=dtype), indexing="ij")
    z = 3.0 + 0.02 * u + 0.05 * v + 0.2 * torch.sin(0.7 * u) * torch.cos(0.5 * v)
    return (z + noise * torch.rand(b, 1, h, w, generator=g, dtype=dtype)).contiguous()


def _angle(n1: Tensor, n2: Tensor) -> Tensor:
    """Angle (radians) between (.., 3, H, W) unit vectors, stable near zero."""
    cross = torch.linalg.cross(n1, n2, dim=-3).norm(dim=-3)
    return torch.atan2(cross, (n1 * n2).sum(-3))


def _plane_normals() -> list[Tensor]:
    """Unit normals facing the camera: the optical axis, a road seen nearly edge-on, a steep wall, 4 random ones."""
    g = torch.Generator().manual_seed(3)
    normals = [torch.tensor([0.0, 0.0, -1.0]), torch.tensor([0.0, -1.0, -0.08]), torch.tensor([0.95, 0.1, -0.3])]
    for _ in range(4):
        n = torch.randn(3, generator=g, dtype=torch.float64)
        n[2] = -(n[2].abs() + 0.3)
        normals.append(n)
    return [(n / n.norm()).double() for n in normals]


@pytest.fixture
def make_camera() -> Callable[..., Tensor]:
    """``make_camera(dtype=float64, device="cpu")``: a (3, 3) pinhole matrix for images of about 24 x 32."""
    return _camera


@pytest.fixture
def pixel_rays() -> Callable[[Tensor, int, int], tuple[Tensor, Tensor]]:
    return _rays


@pytest.fixture
def plane_depth() -> Callable[..., Tensor]:
    return _plane_depth


def _in_threads(work: Callable[[int], Tensor], n: int, repeats: int = 1) -> list[Tensor]:
    """``[work(0), ..., work(n - 1)]``, each from a thread of its own, all running at once (``repeats`` calls per
    thread, the last one kept): for kernels that run without the GIL and must not share state."""
    results: list[Tensor | None] = [None] * n

    def run(i: int) -> None:
        for _ in range(repeats):
            results[i] = work(i)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(r is not None for r in results), "a thread raised"
    return results  # type: ignore[return-value]


@pytest.fixture
def in_threads() -> Callable[..., list[Tensor]]:
    return _in_threads


@pytest.fixture
def bumpy_depth() -> Callable[..., Tensor]:
    return _bumpy_depth


@pytest.fixture
def angle() -> Callable[[Tensor, Tensor], Tensor]:
    return _angle


@pytest.fixture
def plane_normals() -> list[Tensor]:
    return _plane_normals()
