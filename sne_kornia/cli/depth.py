"""``sne-kornia depth``: depth maps from LiDAR scans or stereo disparity, written as KITTI ``depth_u16`` PNGs.

Examples::

    # KITTI road benchmark: per-frame calib, image sizes from image_2/
    sne-kornia depth lidar --velodyne data_road/training/velodyne --calib data_road/training/calib \\
        --images data_road/training/image_2 --out data_road/training/depth_u16
    # KITTI raw data: the date folder's calib_velo_to_cam.txt / calib_cam_to_cam.txt (image size included)
    sne-kornia depth lidar --velodyne 2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data \\
        --calib 2011_09_26 --out drive_0001/depth_u16 --method ipbasic
    sne-kornia depth disparity --disparity disp_occ_0 --calib calib_cam_to_cam --out depth_u16
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sne_kornia.cli import _choices
from sne_kornia.cli._args import add_progress, hxw_type, progress_on

if TYPE_CHECKING:
    import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def register(subparsers) -> None:
    DEFAULT_MAX_EDGE, METHODS = _choices.DEFAULT_MAX_EDGE, _choices.DEPTH_METHODS

    p = subparsers.add_parser(
        "depth",
        help="depth maps from LiDAR scans or stereo disparity (KITTI depth_u16 PNGs)",
        description="Make 16-bit millimetre depth PNGs (0 = no depth), named like the inputs, from KITTI "
        "Velodyne scans ('lidar') or KITTI stereo disparity PNGs ('disparity').",
    )
    sub = p.add_subparsers(dest="source", metavar="SOURCE")
    sub.required = True

    lidar = sub.add_parser(
        "lidar",
        help="Velodyne .bin scans -> depth_u16 PNGs in camera 2",
        description="Project KITTI Velodyne scans (float32 x, y, z, reflectance) into camera 2 with "
        "P2 R0_rect Tr_velo_to_cam, keep the nearest return per pixel and densify (--method). The "
        "sky and the rows above the highest return stay empty.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    lidar.add_argument("--velodyne", required=True, help="folder of .bin scans (or one .bin)")
    lidar.add_argument(
        "--calib",
        required=True,
        help="raw-data folder with calib_velo_to_cam.txt + calib_cam_to_cam.txt, a folder of "
        "per-frame calib files named like the scans, or one per-frame calib file",
    )
    lidar.add_argument("--out", required=True, help="output folder (created), e.g. training/depth_u16")
    lidar.add_argument("--images", help="folder of the camera-2 images named like the scans: their sizes are used")
    lidar.add_argument("--size", type=hxw_type(), help="image HxW, e.g. 375x1242 (else from --images or S_rect_02)")
    lidar.add_argument("--method", choices=METHODS, default="linear", help="densification")
    lidar.add_argument(
        "--max-range",
        type=float,
        default=_choices.DEPTH_U16_MAX_M,
        help="drop returns deeper than this (m); at most 65.534, the 16-bit millimetre limit",
    )
    lidar.add_argument(
        "--max-edge",
        type=float,
        default=DEFAULT_MAX_EDGE,
        help="linear: longest triangle edge (px) that is interpolated",
    )
    _add_output_options(lidar)
    lidar.set_defaults(func=run_lidar)

    disp = sub.add_parser(
        "disparity",
        help="KITTI disparity PNGs -> depth_u16 PNGs (or cleaned disparity PNGs)",
        description="Convert KITTI stereo disparity PNGs (disparity = value / 256 px, 0 = unknown) to depth with "
        "z = fx B / d, fx and the baseline B from the calib's P2 and P3 (or P_rect_02 / P_rect_03).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    disp.add_argument("--disparity", required=True, help="folder of disparity PNGs (or one PNG)")
    disp.add_argument(
        "--calib",
        required=True,
        help="a folder of calib files named like the inputs (000000.txt also serves 000000_10.png), "
        "or one calib file for all",
    )
    disp.add_argument("--out", required=True, help="output folder (created)")
    disp.add_argument(
        "--keep-disparity",
        action="store_true",
        help="write disparity PNGs (value * 256) instead of depth, for input_type='disparity'",
    )
    disp.add_argument("--mask-out", help="also write 8-bit masks (255 = valid disparity) to this folder")
    disp.add_argument(
        "--max-range",
        type=float,
        default=_choices.DEPTH_U16_MAX_M,
        help="depth output: disparities giving a larger depth (m) are invalid",
    )
    _add_output_options(disp)
    disp.set_defaults(func=run_disparity)


def _add_output_options(p: argparse.ArgumentParser) -> None:
    """The options both sources share: smoothing of the result, overwriting, progress."""
    p.add_argument(
        "--smooth",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="smooth the result for normals from noisy depth: edge-preserving smoothing of inverse depth "
        "with this sigma in px (sne_kornia.depth.smooth_inverse_depth; 2 is a good start, see "
        "docs/depth.md); 0 = off",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_progress(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")


def _files(path: str, suffixes: tuple[str, ...], what: str) -> list[Path]:
    p = Path(path)
    if p.is_dir():
        found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in suffixes)
        if not found:
            raise FileNotFoundError(f"no {what} ({', '.join(suffixes)}) in folder {p}")
        return found
    if p.is_file():
        if p.suffix.lower() not in suffixes:
            raise ValueError(f"{p} is not a {what} ({', '.join(suffixes)})")
        return [p]
    raise FileNotFoundError(f"{what} not found: {p}")


def _check_out(out: Path, targets: list[Path], overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    existing = [t for t in targets if t.exists()]
    if existing and not overwrite:
        more = f" and {len(existing) - 3} more" if len(existing) > 3 else ""
        raise ValueError(
            f"outputs exist: {', '.join(str(t) for t in existing[:3])}{more}; pass --overwrite to replace them"
        )


def _check_range(max_range: float) -> None:
    if not 0 < max_range <= _choices.DEPTH_U16_MAX_M:
        limit = _choices.DEPTH_U16_MAX_M
        raise ValueError(f"--max-range must be in (0, {limit}] m (16-bit millimetres), got {max_range}")


def _check_smooth(sigma: float) -> None:
    if not 0 <= sigma <= 10:
        raise ValueError(f"--smooth must be a sigma in [0, 10] pixels, got {sigma}")


def _calib_for(folder: Path, stem: str) -> Path:
    """``<stem>.txt``, else the name without a trailing ``_10`` / ``_11`` (KITTI stereo frame suffixes)."""
    candidates = [folder / f"{stem}.txt"]
    if "_" in stem:
        candidates.append(folder / f"{stem.rsplit('_', 1)[0]}.txt")
    for c in candidates:
        if c.is_file():
            return c
    names = ", ".join(c.name for c in candidates)
    raise FileNotFoundError(f"no calib file for {stem} in {folder} (looked for {names})")


class _Rigs:
    """The LidarRig of each scan: one raw-data rig, one per-frame file for all, or a folder of per-frame files."""

    def __init__(self, calib: str) -> None:
        from sne_kornia.depth import kitti

        self.kitti = kitti
        p = Path(calib)
        self.folder: Path | None = None
        self.fixed = None
        if p.is_dir() and (p / kitti.RAW_VELO_TO_CAM).is_file():
            self.fixed = kitti.read_raw_calib(p)
        elif p.is_dir():
            self.folder = p
        elif p.is_file():
            self.fixed = kitti.read_frame_calib(p)
        else:
            raise FileNotFoundError(f"--calib not found: {p}")

    def __call__(self, stem: str):
        if self.fixed is not None:
            return self.fixed
        assert self.folder is not None
        return self.kitti.read_frame_calib(_calib_for(self.folder, stem))


def _image_size(args: argparse.Namespace, stem: str, rig) -> tuple[int, int]:
    from sne_kornia import io

    if args.size is not None:
        return args.size
    if args.images is not None:
        folder = Path(args.images)
        for suffix in IMAGE_SUFFIXES:
            f = folder / f"{stem}{suffix}"
            if f.is_file():
                return tuple(io.read_image(f).shape[:2])
        raise FileNotFoundError(f"no image for scan {stem} in {folder} (looked for {stem}.png / .jpg)")
    if rig.size is not None:
        return rig.size
    raise ValueError(
        f"the image size of {stem} is unknown: pass --images FOLDER or --size HxW ({rig.source} has no S_rect_02)"
    )


def run_lidar(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from sne_kornia import io
    from sne_kornia.depth import densify, project_points, read_velodyne_bin, smooth_inverse_depth

    _check_range(args.max_range)
    _check_smooth(args.smooth)
    if not args.max_edge > 0:
        raise ValueError(f"--max-edge must be > 0 pixels, got {args.max_edge}")
    scans = _files(args.velodyne, (".bin",), "Velodyne scan")
    rigs = _Rigs(args.calib)
    out = Path(args.out)
    targets = [out / f"{f.stem}.png" for f in scans]
    _check_out(out, targets, args.overwrite)
    out.mkdir(parents=True, exist_ok=True)
    filled = []
    bar = not args.quiet and progress_on(args)
    for f, target in tqdm(list(zip(scans, targets)), desc="depth lidar", unit="scan", disable=not bar):
        rig = rigs(f.stem)
        size = _image_size(args, f.stem, rig)
        proj = project_points(read_velodyne_bin(f), rig.projection, size, max_range=args.max_range)
        depth = densify(proj, args.method, max_edge=args.max_edge)
        if args.smooth:
            depth = smooth_inverse_depth(depth, args.smooth)
        io.write_depth_u16(target, depth)
        filled.append(float((depth > 0).mean()))
    if not args.quiet:
        print(
            f"wrote {len(scans)} depth map(s) to {out} ({args.method}; {100 * np.mean(filled):.1f}% of pixels "
            "have depth on average)"
        )
    return 0


def run_disparity(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from sne_kornia import io
    from sne_kornia.depth import disparity_to_depth, smooth_inverse_depth, valid_disparity

    _check_smooth(args.smooth)
    if args.keep_disparity and args.smooth:
        raise ValueError("--smooth applies to depth output; leave it out with --keep-disparity")
    if not args.keep_disparity:
        _check_range(args.max_range)
    inputs = _files(args.disparity, (".png",), "disparity PNG")
    cal = Path(args.calib)
    if not cal.exists():
        raise FileNotFoundError(f"--calib not found: {cal}")
    out = Path(args.out)
    mask_out = Path(args.mask_out) if args.mask_out else None
    targets = [out / f.name for f in inputs]
    masks = [mask_out / f.name for f in inputs] if mask_out else []
    _check_out(out, targets, args.overwrite)
    if mask_out is not None:
        _check_out(mask_out, masks, args.overwrite)
    bar = not args.quiet and progress_on(args)
    for i, f in enumerate(tqdm(inputs, desc="depth disparity", unit="img", disable=not bar)):
        disparity = io.read_disparity_u16(f)
        if args.keep_disparity:
            valid = valid_disparity(disparity)
            io.write_disparity_u16(targets[i], np.where(valid, disparity, 0.0))
        else:
            rig = _frame_rig(cal, f.stem)
            depth, valid = disparity_to_depth(disparity, float(rig.P2[0, 0]), rig.baseline, max_range=args.max_range)
            if args.smooth:
                depth = smooth_inverse_depth(depth, args.smooth)
            io.write_depth_u16(targets[i], depth)
        if mask_out is not None:
            _write_mask(masks[i], valid)
    if not args.quiet:
        kind = "disparity" if args.keep_disparity else "depth"
        print(f"wrote {len(inputs)} {kind} map(s) to {out}")
    return 0


def _frame_rig(cal: Path, stem: str):
    """The stereo pair's calibration: a road-style file (P2, P3) or a raw-style one (P_rect_02, P_rect_03)."""
    import numpy as np

    from sne_kornia import io
    from sne_kornia.depth.kitti import rig_from_calib

    path = _calib_for(cal, stem) if cal.is_dir() else cal
    calib = io.read_kitti_calib(path)
    for left, right in (("P2", "P3"), ("P_rect_02", "P_rect_03")):
        if left in calib and right in calib:
            return rig_from_calib(calib[left], np.eye(3), np.eye(3, 4), calib[right], source=str(path))
    raise ValueError(f"calib file {path} has neither P2 + P3 nor P_rect_02 + P_rect_03; found {sorted(calib)}")


def _write_mask(path: Path, valid: np.ndarray) -> None:
    import cv2
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", valid.astype(np.uint8) * 255)
    if not ok:
        raise ValueError(f"cannot encode the mask for {path}")
    buf.tofile(str(path))
