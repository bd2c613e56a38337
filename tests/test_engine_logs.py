"""Training logs: plain epoch lines without a terminal, TensorBoard scalars, images and test scores."""

from __future__ import annotations

import numpy as np
import pytest

from sne_kornia.engine import train
from sne_kornia.engine.logs import MetricsLog

pytestmark = pytest.mark.usefixtures("tiny_net")


def test_without_a_terminal_each_epoch_is_one_plain_line(tmp_path, tiny_cfg, toy_sets, capsys):
    train(tiny_cfg(tmp_path, epochs=2, progress=True), datasets=toy_sets(4, 2, 2))
    err = capsys.readouterr().err  # pytest's stderr is not a terminal: no bars, one line per epoch
    lines = [line for line in err.splitlines() if " epoch " in line]
    assert len(lines) == 2 and lines[1].startswith("tiny_engine_net/rgb epoch 2/2: step ")
    assert "val F " in lines[0] and "images/s" in lines[0]
    assert "\r" not in err and "\x1b[" not in err


class FakeWriter:
    def __init__(self):
        self.scalars, self.images = [], []

    def add_scalar(self, tag, value, step):
        self.scalars.append((tag, value, step))

    def add_image(self, tag, image, step, dataformats):
        assert dataformats == "HWC" and image.dtype == np.uint8 and image.shape[-1] == 3
        self.images.append((tag, step))

    def flush(self):
        pass

    def close(self):
        pass


def test_tensorboard_gets_scalars_overlays_and_test_scores(tmp_path, tiny_cfg, toy_sets, monkeypatch):
    writers = []

    def with_fake_writer(self, *a, **k):
        real_init(self, *a, **k)
        self._tb = FakeWriter()
        writers.append(self._tb)

    real_init = MetricsLog.__init__
    monkeypatch.setattr(MetricsLog, "__init__", with_fake_writer)
    train(tiny_cfg(tmp_path, epochs=2), datasets=toy_sets(4, 2, 2))
    tb = writers[0]
    tags = {t for t, _, _ in tb.scalars}
    assert {"train/loss", "val/fscore", "test/fscore"} <= tags
    assert [t for t, _ in tb.images] == ["val/frame0", "val/frame1"] * 2
    monkeypatch.undo()
    assert MetricsLog(tmp_path / "other", tensorboard=False).tensorboard is False
