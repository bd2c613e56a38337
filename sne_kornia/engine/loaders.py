"""Data plumbing of the engine: per-sample resizing to the network size, deterministic samplers, loaders.

The loaders only read and resize; the SNE runs inside the model on the device (depth and the camera matrix are
passed through), so workers never compute normals.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import BatchSampler, DataLoader, Dataset, DistributedSampler, Sampler

from .distributed import DistInfo

__all__ = [
    "ResizeSample",
    "resize_sample",
    "ShardSampler",
    "TransformedDataset",
    "make_train_loader",
    "make_eval_loader",
    "seed_everything",
    "to_device",
]


def resize_sample(sample: dict[str, Any], size: tuple[int, int]) -> dict[str, Any]:
    """One sample dict at ``size = (H, W)`` (:func:`sne_kornia.data.augment.resize_sample`: rgb bilinear, depth by
    masked inverse-depth interpolation, label nearest, camera matrix rescaled); a no-op at that size already.

    ``original_size`` is kept, so predictions can be written back at the size on disk.

    Example:
        >>> s = {"rgb": torch.rand(3, 4, 6), "depth": torch.ones(1, 4, 6), "camera_matrix": torch.eye(3),
        ...      "label": torch.zeros(4, 6, dtype=torch.long), "original_size": (4, 6)}
        >>> r = resize_sample(s, (8, 12))
        >>> tuple(r["rgb"].shape), tuple(r["label"].shape), r["original_size"]
        ((3, 8, 12), (8, 12), (4, 6))
    """
    if tuple(sample["rgb"].shape[-2:]) == tuple(size):
        return sample
    from sne_kornia.data.augment import resize_sample as _resize

    return _resize(sample, size)


class ResizeSample:
    """Dataset transform form of :func:`resize_sample` (picklable, for DataLoader workers)."""

    def __init__(self, size: tuple[int, int]) -> None:
        self.size = (int(size[0]), int(size[1]))

    def __call__(self, sample: dict[str, Any]) -> dict[str, Any]:
        return resize_sample(sample, self.size)

    def __repr__(self) -> str:
        return f"ResizeSample(size={self.size})"


class TransformedDataset(Dataset):
    """``dataset[i]`` passed through ``transform`` (``None`` items, skipped frames, pass through)."""

    def __init__(self, dataset: Dataset, transform) -> None:
        self.dataset = dataset
        self.transform = transform

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, index: int):
        item = self.dataset[index]
        return None if item is None else self.transform(item)


class ShardSampler(Sampler[int]):
    """Every ``world_size``-th index from ``rank``, in order, without padding.

    Unlike :class:`~torch.utils.data.DistributedSampler` it never repeats a sample to even out the shards, so a
    confusion matrix summed over processes equals the single-process one exactly.
    """

    def __init__(self, length: int, rank: int = 0, world_size: int = 1) -> None:
        self.indices = list(range(rank, length, world_size))

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def seed_everything(seed: int) -> None:
    """Seed python's ``random``, numpy and torch (CPU and every CUDA device)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _seed_worker(worker_id: int) -> None:
    # torch seeds each worker from the loader's generator; derive python's and numpy's from it.
    seed = torch.initial_seed() % 2**32
    random.seed(seed)
    np.random.seed(seed)


def _collate():
    from sne_kornia.data import collate

    return collate


class _BatchesOfAtLeast(BatchSampler):
    """Batches of ``batch_size`` from ``sampler``; a last batch smaller than ``min_batch`` is dropped.

    A training batch of one sample makes a batch norm after global pooling fail (and gives the others a
    one-sample statistic): such a tail is left out of that epoch, while a full-enough tail is kept as before.
    """

    def __init__(self, sampler, batch_size: int, min_batch: int) -> None:
        super().__init__(sampler, batch_size, drop_last=False)
        self.min_batch = max(1, int(min_batch))

    def __iter__(self) -> Iterator[list[int]]:
        for batch in super().__iter__():
            if len(batch) >= self.min_batch or len(batch) == self.batch_size:
                yield batch

    def __len__(self) -> int:
        n = len(self.sampler)  # type: ignore[arg-type]
        full, tail = divmod(n, self.batch_size)
        return full + (1 if tail >= self.min_batch else 0)


def make_train_loader(
    dataset: Dataset, batch_size: int, info: DistInfo, seed: int, workers: int, min_batch: int = 2
) -> DataLoader:
    """Shuffling loader whose order is a function of ``(seed, epoch)`` (call ``loader.sampler.set_epoch``).

    A :class:`~torch.utils.data.DistributedSampler` is used for one process too, so one process and N processes
    follow the same rule and a resumed run sees the same order as an uninterrupted one. A last batch smaller than
    ``min_batch`` (and than ``batch_size``) is dropped each epoch (see :class:`_BatchesOfAtLeast`).
    """
    sampler = DistributedSampler(
        dataset, num_replicas=info.world_size, rank=info.rank, shuffle=True, seed=seed, drop_last=False
    )
    generator = torch.Generator()
    generator.manual_seed(seed)
    return DataLoader(
        dataset,
        batch_sampler=_BatchesOfAtLeast(sampler, batch_size, min(min_batch, batch_size)),
        num_workers=workers,
        collate_fn=_collate(),
        worker_init_fn=_seed_worker,
        generator=generator,
        pin_memory=info.device.type == "cuda",
        persistent_workers=False,
    )


def make_eval_loader(dataset: Dataset, batch_size: int, info: DistInfo, workers: int) -> DataLoader:
    """In-order loader over this process's shard (no padding, see :class:`ShardSampler`)."""
    sampler = ShardSampler(len(dataset), info.rank, info.world_size)  # type: ignore[arg-type]
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        collate_fn=_collate(),
        worker_init_fn=_seed_worker,
        pin_memory=info.device.type == "cuda",
    )


_DEVICE_KEYS = ("rgb", "depth", "camera_matrix", "label")


def to_device(batch: dict[str, Any], device: torch.device, channels_last: bool = False) -> dict[str, Any]:
    """Move the tensors the model and the loss need to ``device`` (non-blocking), other entries unchanged."""
    out = dict(batch)
    for key in _DEVICE_KEYS:
        if key in out and isinstance(out[key], Tensor):
            value = out[key].to(device, non_blocking=True)
            if channels_last and value.ndim == 4:
                value = value.contiguous(memory_format=torch.channels_last)
            out[key] = value
    return out
