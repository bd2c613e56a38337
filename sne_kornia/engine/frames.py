"""Frames given as files, not as a data set's layout: a colour image, a depth map and a camera file each
(:class:`FrameTriples`, what ``sne-kornia predict --rgb --depth --calib`` reads)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sne_kornia.data.dataset import FrameFiles, RoadDataset
from sne_kornia.io.files import PathLike

__all__ = ["FrameTriples"]

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".npy")
CALIB_SUFFIXES = (".txt", ".npy")


def _files(path: Path, suffixes: tuple[str, ...], what: str) -> list[Path]:
    if path.is_dir():
        found = sorted(f for f in path.iterdir() if f.is_file() and f.suffix.lower() in suffixes)
        if not found:
            raise FileNotFoundError(f"{what} folder {path} holds no {' / '.join(suffixes)} files")
        return found
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    return [path]


class FrameTriples(RoadDataset):
    """Frames given as files: a colour image, a depth map and a camera file each (no data-set layout needed).

    Args:
        rgb: a colour image (8- or 16-bit PNG, JPEG) or a folder of them.
        depth: the depth map of each image (16-bit PNG in millimetres, ``0`` = no depth, or ``.npy`` in metres) or
            a folder of them named like the images (``rgb/a.png`` <-> ``depth/a.png``).
        calib: one camera file for every frame, or a folder of them named like the images: a 3x3 matrix as text
            or ``.npy``, or a KITTI calib file (its ``P<camera>`` gives the matrix).
        camera: the KITTI camera index read from calib files (default 2, the left colour camera).
        saturated: how 16-bit depth PNGs read the code 65535: ``"invalid"`` (no depth) or ``"max"`` (65.535 m,
            the SNE-RoadSeg authors' reading); ``.npy`` depth is read as stored.

    Raises:
        FileNotFoundError: a file or folder is missing, or a frame has no depth / camera file (named).
        ValueError: a folder of images with a single depth file (or the reverse), or two images of one name
            (``a.png``, ``a.jpg``).

    Samples are as the data sets' (:mod:`sne_kornia.data.sample`), without ``label``.
    """

    def __init__(
        self, rgb: PathLike, depth: PathLike, calib: PathLike, *, camera: int = 2, saturated: str = "invalid"
    ) -> None:
        from sne_kornia.data.kitti import check_saturated

        rgb, depth, calib = Path(rgb), Path(depth), Path(calib)
        images = _files(rgb, RGB_SUFFIXES, "colour image")
        if rgb.is_dir() != depth.is_dir():
            raise ValueError(f"rgb {rgb} and depth {depth} must both be files or both be folders (named alike)")
        stems: dict[str, Path] = {}
        for image in images:
            if stems.setdefault(image.stem, image) != image:
                raise ValueError(
                    f"{stems[image.stem]} and {image} share the name {image.stem!r}: their outputs would collide"
                )
        depths = _files(depth, DEPTH_SUFFIXES, "depth map")
        by_stem = {f.stem: f for f in depths}
        frames = []
        for image in images:
            d = by_stem.get(image.stem) if depth.is_dir() else depths[0]
            if d is None:
                raise FileNotFoundError(f"no depth map for {image} in {depth} (looked for {image.stem}.png / .npy)")
            frames.append(FrameFiles(image.stem, image, d, calib=self._calib_of(image, calib)))
        super().__init__(frames)
        self.camera, self.saturated = camera, check_saturated(saturated)

    @staticmethod
    def _calib_of(image: Path, calib: Path) -> Path:
        if not calib.is_dir():
            if not calib.is_file():
                raise FileNotFoundError(f"camera file not found: {calib}")
            return calib
        for suffix in CALIB_SUFFIXES:
            if (calib / f"{image.stem}{suffix}").is_file():
                return calib / f"{image.stem}{suffix}"
        raise FileNotFoundError(f"no camera file for {image} in {calib} (looked for {image.stem}.txt / .npy)")

    def load_frame(self, frame: FrameFiles) -> dict[str, Any]:
        from sne_kornia.data.checks import check_sizes, read_file, sample_camera_matrix
        from sne_kornia.data.sample import to_sample
        from sne_kornia.io import read_camera_matrix, read_depth, read_rgb

        rgb = read_file(read_rgb, frame.rgb, "colour image")
        invalid = self.saturated == "invalid"  # read_depth reads .npy as stored
        depth = read_file(lambda p: read_depth(p, saturated_invalid=invalid), frame.depth, "depth map")
        check_sizes({frame.rgb: rgb.shape[:2], frame.depth: depth.shape[:2]})
        k = read_file(lambda p: read_camera_matrix(p, camera=self.camera), frame.calib, "camera file")
        return to_sample(rgb, depth, sample_camera_matrix(k, frame.calib), frame.name)
