"""The training engine: the paper's protocol (SGD, cross-entropy, early stopping on the validation F-score, test
scores from the best checkpoint), reproducible runs, atomic checkpoints and exact resume, DDP via ``torchrun``."""

from __future__ import annotations

from .build import build_model, model_from_checkpoint
from .checkpoint import (
    CheckpointError,
    CheckpointWriteError,
    NonFiniteCheckpointError,
    atomic_save,
    check_finite_state,
    load_checkpoint,
    sweep_stale_temporaries,
)
from .config import TrainConfig, parse_size
from .evaluate import NonFiniteLogitsError, evaluate, evaluate_model
from .register import import_checkpoint, register_run
from .trainer import NonFiniteLossError, RunResult, Trainer, freespace_loss, resume_config, train

__all__ = [
    "CheckpointError",
    "CheckpointWriteError",
    "NonFiniteCheckpointError",
    "NonFiniteLogitsError",
    "NonFiniteLossError",
    "RunResult",
    "TrainConfig",
    "Trainer",
    "atomic_save",
    "build_model",
    "check_finite_state",
    "evaluate",
    "evaluate_model",
    "freespace_loss",
    "import_checkpoint",
    "load_checkpoint",
    "model_from_checkpoint",
    "parse_size",
    "register_run",
    "resume_config",
    "sweep_stale_temporaries",
    "train",
]
