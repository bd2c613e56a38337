"""The recipe catalogue: one recipe per data set, the single place its numbers are written.

A recipe names a data set (its folder and layout, and how its frames become train / val / test data sets), the
network input size and the training defaults a run starts from. It is data, not code that trains:
:func:`sne_kornia.engine.train` does the work, so ``sne-kornia train --recipe kitti ...`` and
``python recipes/kitti.py ...`` reach the same runs. :meth:`Recipe.describe` (``python recipes/<name>.py --show``)
prints a recipe; ``recipes/README.md`` gives the command of each.

Recipes: ``kitti`` (KITTI road), ``synthia`` (SYNTHIA-SF), ``r2d`` (R2D, CARLA) and ``synthetic`` (scenes
generated on first use, in KITTI layout; no download).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torch.utils.data import Dataset

from sne_kornia.data.splits import split_names

__all__ = ["Recipe", "add_recipe", "get_recipe", "list_recipes", "saturated_note", "split_names"]

Splits = dict[str, Dataset | None]


@dataclass(frozen=True)
class Recipe:
    """One data set's recipe.

    Args:
        name: the recipe's name in the catalogue (``--recipe NAME``).
        description: one line for listings.
        size: network input ``(H, W)``.
        data_root: default data folder.
        layout: the expected folder layout (shown in errors and by :meth:`describe`).
        build: ``build(root, recipe, val_fraction, test_fraction) -> {"train", "val", "test"}`` data sets
            (``test`` may be ``None``); the data sets return samples at their size on disk. With
            ``reads_u16_depth`` it also takes ``saturated=`` (see :meth:`datasets`).
        prepare: optional ``prepare(root, recipe)`` run before ``build`` (e.g. generate missing data).
        epochs, batch_size, patience: training defaults (patience in epochs without a better validation
            F-score; 0 disables early stopping).
        val_fraction, test_fraction, split_seed: how ``build`` shares the frames out, unless ``split_folders``.
        split_folders: the data set comes split into folders; the fractions do not apply.
        extra: recipe-specific settings (e.g. the synthetic generator's frame count).
        reads_u16_depth: its depth is 16-bit millimetre PNGs (KITTI layout), whose code 65535 can be read two
            ways (:data:`~sne_kornia.data.kitti.SATURATED_CHOICES`); ``build`` then takes ``saturated=``.
    """

    name: str
    description: str
    size: tuple[int, int]
    data_root: str
    layout: str
    build: Callable[[Path, Recipe, float, float], Splits]
    prepare: Callable[[Path, Recipe], None] | None = None
    epochs: int = 100
    batch_size: int = 2
    patience: int = 10
    val_fraction: float = 0.2
    test_fraction: float = 0.2
    split_seed: int = 0
    split_folders: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    reads_u16_depth: bool = False

    def defaults(self) -> dict[str, Any]:
        """The :class:`~sne_kornia.engine.TrainConfig` fields this recipe fills when they are unset."""
        return {
            "size": self.size,
            "data_root": self.data_root,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "patience": self.patience,
            "val_fraction": self.val_fraction,
            "test_fraction": self.test_fraction,
        }

    def datasets(
        self,
        root: str | Path | None = None,
        val_fraction: float | None = None,
        test_fraction: float | None = None,
        saturated: str | None = None,
    ) -> Splits:
        """The ``train / val / test`` data sets under ``root`` (default :attr:`data_root`).

        Args:
            saturated: how 16-bit depth PNGs read the code 65535: ``"invalid"`` (no depth) or ``"max"``
                (65.535 m, the SNE-RoadSeg authors' reading); ``None``: ``"invalid"``. Recipes whose depth has
                no such code (:attr:`reads_u16_depth` False) take ``None`` or ``"invalid"`` only.
        """
        options = self._depth_options(saturated)
        root = Path(root if root is not None else self.data_root)
        if self.prepare is not None:
            self.prepare(root, self)
        if not root.exists():
            raise FileNotFoundError(
                f"recipe {self.name!r}: data folder {root} does not exist; expected:\n{self.layout}"
            )
        return self.build(
            root,
            self,
            self.val_fraction if val_fraction is None else val_fraction,
            self.test_fraction if test_fraction is None else test_fraction,
            **options,
        )

    def pick_saturated(self, given: str | None, recorded: str | None) -> str | None:
        """The ``saturated`` to build with: ``given`` (an explicit choice; :meth:`datasets` refuses ``"max"``
        where the depth has no code 65535), else the model's ``recorded`` reading where it applies."""
        if given is not None:
            return given
        return recorded if self.reads_u16_depth else None

    def depth_reading(self, saturated: str | None) -> str | None:
        """What the code 65535 reads as in this recipe's data sets for ``saturated`` (``"invalid"`` or ``"max"``),
        or ``None`` where its depth has no such code."""
        return (saturated or "invalid") if self.reads_u16_depth else None

    def _depth_options(self, saturated: str | None) -> dict[str, str]:
        from sne_kornia.data.kitti import check_saturated

        check_saturated(saturated, allow_none=True)
        if not self.reads_u16_depth:
            if saturated == "max":  # refused, not ignored: the caller asked for a reading this data cannot give
                raise ValueError(
                    f"recipe {self.name!r}: its depth has no 16-bit code 65535, so saturated='max' (65535 read as "
                    "65.535 m) does not apply; use saturated=None"
                )
            return {}
        return {"saturated": saturated or "invalid"}

    def describe(self) -> str:
        """The recipe as text: data, input size, training defaults and splits.

        Example:
            >>> print(get_recipe("kitti").describe().splitlines()[0])
            kitti: KITTI road benchmark (data_road with the SNE-RoadSeg authors' depth_u16), the paper's input size
        """
        if self.patience:
            stopping = f"early stopping after {self.patience} epochs without a better val F-score"
        else:
            stopping = "no early stopping"
        if self.split_folders:
            splits = "the data set's own train / val / test folders"
        else:
            splits = (
                f"a seeded shuffle (seed {self.split_seed}): {self.val_fraction:.0%} val, "
                f"{self.test_fraction:.0%} test, the rest train"
            )
        lines = [
            f"{self.name}: {self.description}",
            f"  data       --data-root, default {self.data_root}:",
            self.layout,
            f"  input      {self.size[0]} x {self.size[1]} (H x W)",
            f"  training   at most {self.epochs} epochs, batch {self.batch_size} per process, {stopping}",
            f"  splits     {splits}",
        ]
        if self.extra:
            lines.append("  settings   " + ", ".join(f"{k}={v}" for k, v in self.extra.items()))
        return "\n".join(lines)


_CATALOGUE: dict[str, Recipe] = {}


def add_recipe(recipe: Recipe) -> Recipe:
    """Add ``recipe`` to the catalogue (under its lower-case name), replacing one of that name."""
    _CATALOGUE[recipe.name.lower()] = recipe
    return recipe


def get_recipe(name: str | Recipe) -> Recipe:
    """The recipe called ``name``; an unknown name raises ``KeyError`` listing the known ones."""
    if isinstance(name, Recipe):
        return name
    key = str(name).lower()
    if key not in _CATALOGUE:
        raise KeyError(f"unknown recipe {name!r}; known recipes: {', '.join(list_recipes())}")
    return _CATALOGUE[key]


def list_recipes() -> list[str]:
    """The names in the catalogue, sorted."""
    return sorted(_CATALOGUE)


# ---------------------------------------------------------------------------------------------------------------
# how each data set becomes train / val / test
# ---------------------------------------------------------------------------------------------------------------
def _split_dataset(full, recipe: Recipe, val_fraction: float, test_fraction: float) -> Splits:
    parts = split_names(full.names, val_fraction, test_fraction, seed=recipe.split_seed)
    return {k: (full.subset(v) if v else None) for k, v in parts.items()}


def _build_kitti(
    root: Path, recipe: Recipe, val_fraction: float, test_fraction: float, saturated: str = "invalid"
) -> Splits:
    from sne_kornia.data import KittiRoad

    full = KittiRoad(root, split="training", saturated=saturated)
    return _split_dataset(full, recipe, val_fraction, test_fraction)


def saturated_note(why: str) -> str:
    """The line commands print when the depth code 65535 is read as 65.535 m; ``why`` says who asked for it.

    Example:
        >>> saturated_note("--depth-saturated").startswith("note: depth code 65535 read as 65.535 m")
        True
    """
    return (
        f"note: depth code 65535 read as 65.535 m, the SNE-RoadSeg authors' reading (depth_saturated='max', "
        f"from {why}); the default reads it as no depth (--depth-saturated invalid)"
    )


def _build_synthia(root: Path, recipe: Recipe, val_fraction: float, test_fraction: float) -> Splits:
    from sne_kornia.data import Synthia

    return _split_dataset(Synthia(root), recipe, val_fraction, test_fraction)


def _build_r2d(root: Path, recipe: Recipe, val_fraction: float, test_fraction: float) -> Splits:
    from sne_kornia.data import R2D

    return {
        "train": R2D(root, split="train"),
        "val": R2D(root, split="val"),
        "test": R2D(root, split="test") if (root / "test").is_dir() else None,
    }


def _prepare_synthetic(root: Path, recipe: Recipe) -> None:
    """Generate the synthetic set at ``root`` unless a data set is there already.

    Generation goes to a hidden sibling folder that is renamed into place when complete, so an interrupted
    generation never leaves a half-written data set that later runs would silently use.
    """
    if root.exists():
        return
    from sne_kornia.synth import generate_dataset

    tmp = root.parent / f".{root.name}.generating-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    root.parent.mkdir(parents=True, exist_ok=True)
    x = recipe.extra
    try:
        # frames are generated at the network input size, so training reads them without resizing
        generate_dataset(tmp, x["frames"], size=recipe.size, seed=x["seed"], n_test=x["test_frames"])
        os.replace(tmp, root)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


# ---------------------------------------------------------------------------------------------------------------
# the catalogue
# ---------------------------------------------------------------------------------------------------------------
KITTI_LAYOUT = """\
  ROOT/training/image_2/um_000000.png           RGB
  ROOT/training/gt_image_2/um_road_000000.png   ground truth (magenta road, red not-road, black ignore)
  ROOT/training/depth_u16/um_000000.png         depth, uint16 millimetres (0 = invalid; 65535: invalid or 65.535 m)
  ROOT/training/calib/um_000000.txt             KITTI calibration (P2 gives the camera matrix)
  ROOT/testing/...                              same without gt_image_2 (for predict)"""

SYNTHIA_LAYOUT = """\
  ROOT/SEQ1/RGBLeft/0000000.png     RGB
  ROOT/SEQ1/DepthLeft/0000000.png   depth, 24-bit code in R, G, B
  ROOT/SEQ1/GTLeft/0000000.png      class id in the red channel
  ROOT/SEQ2 ... SEQ6                (the SYNTHIA-SF download, unchanged)"""

R2D_LAYOUT = """\
  ROOT/train/rgb/NAME.png        RGB
  ROOT/train/depth/NAME.png      CARLA depth, 24-bit code in R, G, B
  ROOT/train/semantic/NAME.png   CARLA class id in the red channel
  ROOT/val/..., ROOT/test/...    the same"""

add_recipe(
    Recipe(
        name="kitti",
        description="KITTI road benchmark (data_road with the SNE-RoadSeg authors' depth_u16), the paper's input size",
        size=(384, 1248),
        data_root="data/kitti/data_road",
        layout=KITTI_LAYOUT,
        build=_build_kitti,
        reads_u16_depth=True,
    )
)
add_recipe(
    Recipe(
        name="synthia",
        description="SYNTHIA-SF, its full-HD frames downscaled",
        size=(352, 640),
        data_root="data/synthia",
        layout=SYNTHIA_LAYOUT,
        build=_build_synthia,
        epochs=50,
    )
)
add_recipe(
    Recipe(
        name="r2d",
        description="R2D (Ready-to-Drive, CARLA) at its own image size",
        size=(480, 640),
        data_root="data/r2d",
        layout=R2D_LAYOUT,
        build=_build_r2d,
        epochs=50,
        split_folders=True,
    )
)
add_recipe(
    Recipe(
        name="synthetic",
        description="generated road scenes in KITTI layout (made on first use), for demos and CI",
        size=(128, 416),
        data_root="data/synthetic",
        layout=KITTI_LAYOUT,
        build=_build_kitti,
        prepare=_prepare_synthetic,
        epochs=10,
        batch_size=4,
        patience=5,
        extra={"frames": 40, "test_frames": 4, "seed": 0},
        reads_u16_depth=True,
    )
)
