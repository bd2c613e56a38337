"""The training loop: the paper's protocol, reproducible, resumable, crash-safe, and DDP-ready.

A run folder holds ``config.json`` (the resolved configuration), ``last.pt`` and ``best.pt`` (atomic checkpoints),
``metrics.jsonl`` / ``.csv`` (one record per epoch), ``result.json`` (best epoch, validation and test scores) and
``tb/`` when TensorBoard is installed. Its pieces: :mod:`.runs` (folder, data, model), :mod:`.optim` (loss, lr).

Reproducibility: each epoch's randomness (data order, augmentation, worker seeds) is a function of
``(seed, epoch, rank)`` only, set at the start of the epoch, and checkpoints are written at epoch ends, so a run
resumed from ``last.pt`` continues exactly as the uninterrupted run would have.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset
from tqdm.auto import tqdm

from .checkpoint import CHECKPOINT_FORMAT, atomic_save, load_checkpoint
from .config import TrainConfig
from .distributed import DistInfo, barrier, cleanup_distributed, init_distributed
from .evaluate import evaluate_model
from .loaders import ResizeSample, TransformedDataset, make_eval_loader, make_train_loader, seed_everything, to_device
from .logs import MetricsLog, prediction_overlays
from .optim import NonFiniteLossError, apply_settings, freespace_loss, lr_lambda, make_optimizer
from .precision import autocast_for
from .runs import RunResult, make_augmentation, resume_config, run_datasets, run_model, settle_run_dir

__all__ = ["NonFiniteLossError", "RunResult", "Trainer", "freespace_loss", "resume_config", "train"]


#: Checkpoint entries only a resumed run needs (best.pt leaves them out).
_RESUME_ONLY = ("optimizer", "scheduler", "scaler")
#: Host synchronisations (finite-loss check, progress bar) happen every this many steps, not at each one.
_SYNC_EVERY = 10


class Trainer:
    """One training run. Prefer :func:`train`; use the class to reach the pieces (model, loaders, state).

    Args:
        cfg: the configuration (resolved against its recipe here).
        info: the process's place in a DDP job (from :func:`init_distributed`).
        resume: a run folder to continue from its ``last.pt``.
        datasets: ``{"train": ds, "val": ds, "test": ds or None}`` instead of the recipe's data sets.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        info: DistInfo,
        resume: str | Path | None = None,
        datasets: dict[str, Dataset | None] | None = None,
    ) -> None:
        if resume is not None:
            cfg = dataclasses.replace(cfg, run_dir=str(resume))
        self.cfg = cfg = cfg.resolve()
        if cfg.size is None:
            raise ValueError("size (H, W) of the network input is required when no recipe is given")
        self.info = info
        self.device = info.device
        self.channels_last = cfg.channels_last if cfg.channels_last is not None else self.device.type == "cuda"
        self.main = info.is_main
        if cfg.register_as is not None:  # refuse a taken registry name now, not after the training
            from zoo.hub import check_can_register

            check_can_register(cfg.register_as, overwrite=cfg.overwrite)

        datasets = run_datasets(cfg, self.main, datasets)
        resize = ResizeSample(cfg.size)
        self.datasets = {k: (TransformedDataset(v, resize) if v is not None else None) for k, v in datasets.items()}

        self.run_dir = settle_run_dir(cfg, self.main, resume)
        self.cfg.run_dir = str(self.run_dir)
        self.last_path = self.run_dir / "last.pt"
        self.best_path = self.run_dir / "best.pt"

        self.model, self.ddp_model, self.shared_init = run_model(cfg, info, resume is None, self.channels_last)
        min_batch = max(2, int(getattr(self.model, "min_train_batch", 1)))
        self.train_loader = make_train_loader(
            self.datasets["train"], cfg.batch_size, info, cfg.seed, cfg.workers, min_batch=min_batch
        )
        self.val_loader = (
            make_eval_loader(self.datasets["val"], cfg.eval_batch_size, info, cfg.workers)
            if self.datasets.get("val") is not None
            else None
        )
        self.steps_per_epoch = len(self.train_loader)
        if self.steps_per_epoch == 0:
            raise ValueError(
                f"the training set ({len(self.datasets['train'])} samples over {info.world_size} process(es)) "
                f"gives no batch of at least {min(min_batch, cfg.batch_size)} samples; use more data or a smaller "
                "world size"
            )
        if cfg.steps_per_epoch is not None:
            self.steps_per_epoch = min(self.steps_per_epoch, cfg.steps_per_epoch)
        if cfg.max_steps is not None:  # a step budget: the epochs follow from it
            cfg.epochs = math.ceil(cfg.max_steps / self.steps_per_epoch)
        self.total_steps = cfg.max_steps if cfg.max_steps is not None else cfg.epochs * self.steps_per_epoch

        self.optimizer = make_optimizer(self.model, cfg)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lr_lambda(cfg, self.total_steps, self.steps_per_epoch)
        )
        _, self.amp_dtype = autocast_for(self.device, cfg.amp)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        self.augmentation = make_augmentation(cfg, self.device) if cfg.augment else None

        self.epoch = 0  # completed epochs
        self.step = 0
        self.best_score = -1.0
        self.best_epoch = 0
        self.bad_epochs = 0
        self.best_val: dict[str, Any] = {}
        if resume is not None:
            self._load_state(load_checkpoint(self.last_path, map_location=self.device))
        elif getattr(self.model, "has_fit_before_training", False):
            # e.g. DUpsampling's reconstruction matrix, from one pass over the training labels (on resume it is
            # in the checkpoint already).
            self.model.fit_before_training(self._training_labels())
        if self.main:
            self.cfg.save(self.run_dir / "config.json")
        self.log = (
            MetricsLog(self.run_dir, keep_until_epoch=self.epoch if resume is not None else None) if self.main else None
        )

    # -- pieces ----------------------------------------------------------------------------------------------

    @property
    def _bars(self) -> bool:
        """Progress bars: asked for, on the main process, and stderr is a terminal."""
        return bool(self.cfg.progress and self.main and sys.stderr.isatty())

    def _epoch_seed(self, epoch: int) -> int:
        return (self.cfg.seed * 1_000_003 + epoch * 7_919 + self.info.rank * 104_729) % 2**63

    def state_dict(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.cfg.to_dict(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "epoch": self.epoch,
            "step": self.step,
            "early_stopping": {
                "best_score": self.best_score,
                "best_epoch": self.best_epoch,
                "bad_epochs": self.bad_epochs,
            },
            "best_val": self.best_val,
            "world_size": self.info.world_size,
            "torch_version": str(torch.__version__),
        }

    def _training_labels(self):
        """One pass over the training batches' labels, on the device, at the training size."""
        self.train_loader.batch_sampler.sampler.set_epoch(0)
        for batch in self.train_loader:
            yield {"label": batch["label"].to(self.device)}

    def _load_state(self, ckpt: dict[str, Any]) -> None:
        saved_optimizer = (ckpt.get("config") or {}).get("optimizer", "sgd")
        if saved_optimizer != self.cfg.optimizer:
            raise ValueError(
                f"cannot resume {self.last_path} with optimizer {self.cfg.optimizer!r}: it was trained with "
                f"{saved_optimizer!r} (its state does not carry over); start a new run instead"
            )
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        apply_settings(self.optimizer, self.scheduler, self.cfg, int(ckpt["step"]))
        if ckpt.get("scaler"):
            self.scaler.load_state_dict(ckpt["scaler"])
        self.epoch = int(ckpt["epoch"])
        self.step = int(ckpt["step"])
        es = ckpt["early_stopping"]
        self.best_score, self.best_epoch = float(es["best_score"]), int(es["best_epoch"])
        self.bad_epochs = int(es["bad_epochs"])
        self.best_val = dict(ckpt.get("best_val") or {})

    def _forward_loss(self, batch: dict[str, Any]) -> Tensor:
        ctx, _ = autocast_for(self.device, self.cfg.amp)
        with ctx:
            logits = self.ddp_model(batch)
        loss = freespace_loss(logits, batch["label"])
        if getattr(self.model, "has_auxiliary_loss", False):
            # A network's own extra loss (e.g. GSCNN's boundary loss), on the logits of this forward.
            extra = self.model.auxiliary_loss(logits, batch)
            terms = extra.values() if isinstance(extra, dict) else [extra]
            loss = loss + sum(t.float() for t in terms)
        return loss

    # -- loop ------------------------------------------------------------------------------------------------

    def train_one_epoch(self, epoch: int) -> dict[str, float]:
        cfg = self.cfg
        seed_everything(self._epoch_seed(epoch))
        self.train_loader.batch_sampler.sampler.set_epoch(epoch)
        self.train_loader.generator.manual_seed(self._epoch_seed(epoch))
        self.ddp_model.train()
        loss_sum = torch.zeros((), dtype=torch.float64, device=self.device)
        images = 0
        start = time.perf_counter()
        bar = tqdm(
            total=self.steps_per_epoch,
            desc=f"epoch {epoch + 1}/{cfg.epochs}",
            leave=False,
            disable=not self._bars,
            dynamic_ncols=True,
        )
        nonfinite = torch.zeros((), dtype=torch.bool, device=self.device)
        first_unchecked = self.step + 1
        steps = min(self.steps_per_epoch, self.total_steps - self.step)
        for i, batch in enumerate(self.train_loader):
            if i >= steps:
                break
            batch = to_device(batch, self.device, self.channels_last)
            if self.augmentation is not None:
                batch = self.augmentation(batch)
            loss = self._forward_loss(batch)
            nonfinite |= ~torch.isfinite(loss.detach())
            self.optimizer.zero_grad(set_to_none=True)
            self.scaler.scale(loss).backward()
            self.scaler.step(self.optimizer)
            self.scaler.update()
            self.scheduler.step()
            self.step += 1
            n = batch["rgb"].shape[0]
            images += n
            loss_sum += loss.detach().double() * n
            # The host waits for the device only every few steps: a NaN is still caught before any checkpoint
            # is written (checkpoints are written at epoch ends).
            if (i + 1) % _SYNC_EVERY == 0 or i + 1 == steps:
                self._check_finite(nonfinite, epoch, first_unchecked)
                first_unchecked = self.step + 1
                elapsed = time.perf_counter() - start
                bar.set_postfix(
                    loss=f"{loss_sum.item() / max(images, 1):.4f}",
                    img_s=f"{images * self.info.world_size / max(elapsed, 1e-9):.1f}",
                )
            bar.update(1)
        bar.close()
        elapsed = time.perf_counter() - start
        totals = torch.stack([loss_sum, torch.tensor(float(images), dtype=torch.float64, device=self.device)])
        if self.info.distributed:
            torch.distributed.all_reduce(totals)
        return {
            "train_loss": (totals[0] / totals[1].clamp_min(1)).item(),
            "images_per_s": totals[1].item() / max(elapsed, 1e-9),
            "epoch_time_s": elapsed,
            "lr": self.optimizer.param_groups[0]["lr"],
        }

    def _check_finite(self, nonfinite: Tensor, epoch: int, first_step: int) -> None:
        # Every rank must agree to stop (a lone rank leaving would hang the others in all_reduce).
        flag = nonfinite.to(torch.int32)
        if self.info.distributed:
            torch.distributed.all_reduce(flag)
        if flag.item() > 0:
            kept = f"{self.last_path} (epoch {self.epoch})" if self.last_path.is_file() else "none (first epoch)"
            raise NonFiniteLossError(
                f"non-finite training loss in epoch {epoch + 1}, between global steps {first_step} and {self.step}; "
                f"the run stopped, the last good checkpoint is kept: {kept}. "
                "Try a lower --lr, --amp off, or check the data."
            )

    def validate(self) -> dict[str, Any]:
        assert self.val_loader is not None
        if self.info.distributed:
            # Each rank's BatchNorm statistics moved with its own last batches: score every shard with rank 0's.
            for buffer in self.model.buffers():
                torch.distributed.broadcast(buffer, src=0)
        return evaluate_model(
            self.model,
            self.val_loader,
            self.device,
            amp=self.cfg.amp,
            channels_last=self.channels_last,
            progress=self._bars,
            desc="validate",
            source=f"the model being trained ({self.cfg.arch}/{self.cfg.setup}) after epoch {self.epoch}",
        )

    def _save(self, improved: bool) -> None:
        if self.main:
            state = self.state_dict()
            atomic_save(state, self.last_path)
            if improved:
                # best.pt is for evaluation and deployment: the optimiser's state (as large as the weights for
                # SGD, twice for AdamW) stays in last.pt, which resumes the run.
                atomic_save({k: v for k, v in state.items() if k not in _RESUME_ONLY}, self.best_path)
        barrier()

    def fit(self) -> RunResult:
        cfg = self.cfg
        patience = cfg.patience or 0
        outer = tqdm(
            total=cfg.epochs,
            initial=self.epoch,
            desc=f"train {cfg.arch}/{cfg.setup}",
            unit="epoch",
            disable=not self._bars,
            dynamic_ncols=True,
        )
        stopped_early = patience > 0 and self.bad_epochs >= patience
        try:
            self._epochs(outer, patience, stopped_early)
        except KeyboardInterrupt:
            if self.main:
                kept = f"{self.last_path} (epoch {self.epoch})" if self.last_path.is_file() else "no checkpoint yet"
                print(
                    f"\ninterrupted in epoch {self.epoch + 1}; kept: {kept}. Continue with: "
                    f"sne-kornia train --resume {self.run_dir}",
                    file=sys.stderr,
                )
            raise
        outer.close()
        stopped_early = patience > 0 and self.bad_epochs >= patience
        if self.epoch == 0:
            raise ValueError("no epoch was trained (epochs must be >= 1)")
        return self._finish(stopped_early)

    def _epochs(self, outer, patience: int, stopped_early: bool) -> None:
        cfg = self.cfg
        while self.epoch < cfg.epochs and self.step < self.total_steps and not stopped_early:
            epoch = self.epoch
            record: dict[str, Any] = {"epoch": epoch + 1}
            record.update(self.train_one_epoch(epoch))
            self.epoch = epoch + 1
            record["step"] = self.step
            if self.val_loader is not None:
                val = self.validate()
                record.update({f"val_{k}": v for k, v in val.items()})
                improved = val["fscore"] > self.best_score
            else:
                val, improved = {}, True  # without validation data the latest epoch is the best
            if improved:
                self.best_score = val.get("fscore", 0.0)
                self.best_epoch = self.epoch
                self.bad_epochs = 0
                self.best_val = val
            else:
                self.bad_epochs += 1
            self._save(improved)
            record["best_epoch"] = self.best_epoch
            if self.log is not None:
                self.log.log(record)
            outer.set_postfix(
                loss=f"{record['train_loss']:.4f}", val_f=f"{val.get('fscore', float('nan')):.4f}", best=self.best_epoch
            )
            outer.update(1)
            if self.main and not self._bars:
                # Without a terminal (a log file) or with --no-progress: one plain line per epoch, no escape codes.
                val_text = f", val F {100 * val['fscore']:.2f} %" if val else ""
                print(
                    f"{cfg.arch}/{cfg.setup} epoch {self.epoch}/{cfg.epochs}: step {self.step}, "
                    f"loss {record['train_loss']:.4f}{val_text}, best epoch {self.best_epoch}, "
                    f"{record['epoch_time_s']:.0f} s, {record['images_per_s']:.1f} images/s",
                    file=sys.stderr,
                    flush=True,
                )
            if self.log is not None and self.log.tensorboard and self.val_loader is not None:
                batch = to_device(next(iter(self.val_loader)), self.device, self.channels_last)
                self.log.log_images("val", prediction_overlays(self.model, batch), self.step)
            stopped_early = patience > 0 and self.bad_epochs >= patience

    def _finish(self, stopped_early: bool) -> RunResult:
        cfg = self.cfg
        test = self.test()
        result = RunResult(
            self.run_dir,
            self.best_epoch,
            self.best_path,
            self.last_path,
            self.best_val,
            test,
            self.epoch,
            stopped_early,
        )
        if self.main:
            (self.run_dir / "result.json").write_text(json.dumps(result.to_dict(), indent=2) + "\n")
            if self.log is not None and test:
                self.log.log_scores("test", test, self.step)
            if cfg.register_as is not None:
                from sne_kornia.engine.register import register_run

                register_run(self.best_path, cfg.register_as, overwrite=cfg.overwrite)
            if self.log is not None:
                self.log.close()
        barrier()
        return result

    def test(self) -> dict[str, Any] | None:
        """Scores of the BEST checkpoint on the test split (``None`` without a test split)."""
        if self.datasets.get("test") is None:
            return None
        best = load_checkpoint(self.best_path, map_location=self.device)
        self.model.load_state_dict(best["model"])
        loader = make_eval_loader(self.datasets["test"], self.cfg.eval_batch_size, self.info, self.cfg.workers)
        metrics = evaluate_model(
            self.model,
            loader,
            self.device,
            amp=self.cfg.amp,
            channels_last=self.channels_last,
            progress=self._bars,
            desc="test",
            source=f"checkpoint {self.best_path}",
        )
        metrics["epoch"] = int(best["epoch"])
        return metrics


def train(
    cfg: TrainConfig, *, resume: str | Path | None = None, datasets: dict[str, Dataset | None] | None = None
) -> RunResult:
    """Train (or, with ``resume=RUN_DIR``, continue) one run and score its best checkpoint on the test split.

    Works as one process or under ``torchrun`` (one process per GPU or CPU worker; ``RANK``/``WORLD_SIZE``
    from the environment). ``cfg.batch_size`` is per process.

    Args:
        cfg: the configuration; ``None`` fields come from ``cfg.recipe``.
        resume: a run folder; training continues from its ``last.pt`` (give the saved configuration, e.g.
            :func:`resume_config`, with only ``epochs`` / ``patience`` changed to extend it).
        datasets: ``{"train", "val", "test"}`` data sets to use instead of the recipe's.

    Returns:
        :class:`RunResult`; rank 0 has also written it to ``run_dir/result.json``.

    Raises:
        NonFiniteLossError: the loss became NaN/inf (the last good checkpoint is kept).
        ValueError: an existing run folder without ``overwrite``, bad settings.
    """
    info = init_distributed(cfg.device)
    try:
        return Trainer(cfg, info, resume=resume, datasets=datasets).fit()
    finally:
        cleanup_distributed(info)
