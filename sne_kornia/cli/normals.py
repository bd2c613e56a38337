"""``sne-kornia normals``: surface normals for depth / disparity files, written as pictures (and arrays).

Examples::

    sne-kornia normals data_road/training/depth_u16 -o out --calib data_road/training/calib
    sne-kornia normals frame.png -o out --fx 721.5377 --fy 721.5377 --cx 609.5593 --cy 172.854 --npy
    sne-kornia normals depth.bin -o out --shape 480x640 --fx 1400 --fy 1380 --cx 319 --cy 259
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sne_kornia.cli import _choices
from sne_kornia.cli._args import add_device, add_progress, check_device, hxw, progress_on

if TYPE_CHECKING:
    import numpy as np

DEPTH_SUFFIXES = (".png", ".npy", ".bin")
CALIB_SUFFIXES = (".txt", ".npy")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "normals",
        help="estimate surface normals of depth / disparity files",
        description=(
            "Estimate surface normals (SNE / 3F2N) for depth or disparity files and write <stem>_normals.png "
            "(--mapping; the default is the paper's colour = (1 + n) / 2 with x right, y down, z forward; black = no "
            "estimate) and, "
            "with --npy, <stem>_normals.npy (float32, 3 x H x W, zero = no estimate)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="depth files (16-bit PNG in mm, .npy, .bin with --shape) or folders of them",
    )
    p.add_argument("-o", "--out", required=True, help="output folder (created)")
    p.add_argument(
        "--calib",
        help="KITTI calib file, 3x3 text / .npy camera matrix, or a folder of calib files "
        "named like the inputs (calib/um_000000.txt for depth/um_000000.png)",
    )
    p.add_argument("--camera", type=int, default=2, help="KITTI camera index used from calib files")
    for name in ("fx", "fy", "cx", "cy"):
        p.add_argument(f"--{name}", type=float, help=f"intrinsic {name} in pixels (instead of --calib)")
    p.add_argument("--method", default=_choices.DEFAULT_NORMAL_METHOD, choices=_choices.NORMAL_METHODS)
    p.add_argument("--kernel", default=_choices.DEFAULT_NORMAL_KERNEL, choices=_choices.NORMAL_KERNELS)
    p.add_argument("--kernel-size", type=int, default=_choices.DEFAULT_NORMAL_KERNEL_SIZE)
    p.add_argument("--orientation", default="camera", choices=_choices.ORIENTATIONS)
    p.add_argument(
        "--disparity", action="store_true", help="inputs are disparities (PNG: KITTI value / 256) instead of depth"
    )
    p.add_argument(
        "--official",
        action="store_true",
        help="the SNE-RoadSeg authors' implementation, quirks included (for their released weights); "
        "16-bit PNG depth is then read as they read it: 65535 counts as 65.535 m, not invalid",
    )
    p.add_argument("--shape", help="HxW of raw .bin inputs, e.g. 480x640")
    p.add_argument("--npy", action="store_true", help="also write <stem>_normals.npy")
    p.add_argument("--mapping", default="paper", choices=_choices.NORMAL_MAPPINGS, help="colour mapping of the PNG")
    p.add_argument("--batch-size", type=int, default=1, help="images per forward pass (same size only)")
    add_device(p, default="cpu")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    add_progress(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")
    p.set_defaults(func=run)


def collect_inputs(inputs: list[str]) -> list[Path]:
    """Expand folders (their depth files, sorted, not recursive) and check files exist and have a known type."""
    files: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in DEPTH_SUFFIXES)
            if not found:
                raise FileNotFoundError(f"no depth files ({', '.join(DEPTH_SUFFIXES)}) in folder {p}")
            files.extend(found)
        elif p.is_file():
            if p.suffix.lower() not in DEPTH_SUFFIXES:
                raise ValueError(f"input {p} has an unsupported type; expected {', '.join(DEPTH_SUFFIXES)}")
            files.append(p)
        else:
            raise FileNotFoundError(f"input not found: {p}")
    stems: dict[str, Path] = {}
    for f in files:
        if f.stem in stems and stems[f.stem] != f:
            raise ValueError(f"inputs {stems[f.stem]} and {f} share the name {f.stem!r}; their outputs would collide")
        stems[f.stem] = f
    return list(dict.fromkeys(files))


class _Intrinsics:
    """Camera matrix per input: one fixed matrix, or a folder of calib files matched by stem."""

    def __init__(self, args: argparse.Namespace) -> None:
        import numpy as np

        from sne_kornia import io

        given = [getattr(args, n) for n in ("fx", "fy", "cx", "cy")]
        self.folder: Path | None = None
        self.fixed: np.ndarray | None = None
        self.camera = args.camera
        if args.calib is not None:
            if any(v is not None for v in given):
                raise ValueError("give either --calib or --fx/--fy/--cx/--cy, not both")
            calib = Path(args.calib)
            if calib.is_dir():
                self.folder = calib
            else:
                self.fixed = io.read_camera_matrix(calib, camera=args.camera)
        elif all(v is not None for v in given):
            fx, fy, cx, cy = given
            if fx <= 0 or fy <= 0:
                raise ValueError(f"--fx and --fy must be > 0, got {fx} and {fy}")
            self.fixed = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        else:
            missing = [f"--{n}" for n, v in zip(("fx", "fy", "cx", "cy"), given) if v is None]
            raise ValueError(
                f"camera intrinsics needed: give --calib FILE|FOLDER or all of --fx --fy --cx --cy "
                f"(missing {' '.join(missing)})"
            )

    def __call__(self, depth_file: Path) -> np.ndarray:
        from sne_kornia import io

        if self.fixed is not None:
            return self.fixed
        assert self.folder is not None
        for suffix in CALIB_SUFFIXES:
            candidate = self.folder / f"{depth_file.stem}{suffix}"
            if candidate.is_file():
                return io.read_camera_matrix(candidate, camera=self.camera)
        raise FileNotFoundError(
            f"no calib file for {depth_file.name} in {self.folder} (looked for {depth_file.stem}.txt / .npy)"
        )


def _outputs(out: Path, f: Path, npy: bool) -> list[Path]:
    paths = [out / f"{f.stem}_normals.png"]
    if npy:
        paths.append(out / f"{f.stem}_normals.npy")
    return paths


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch
    from tqdm import tqdm

    from sne_kornia import io
    from sne_kornia.normals.estimate import estimate_normals
    from sne_kornia.viz import normals_to_rgb

    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    shape = None if args.shape is None else hxw(args.shape, what="--shape", example="480x640")
    files = collect_inputs(args.inputs)
    if any(f.suffix.lower() == ".bin" for f in files) and shape is None:
        raise ValueError("raw .bin inputs need --shape HxW, e.g. --shape 480x640")
    intrinsics = _Intrinsics(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    existing = [p for f in files for p in _outputs(out, f, args.npy) if p.exists()]
    if existing and not args.overwrite:
        more = f" and {len(existing) - 3} more" if len(existing) > 3 else ""
        raise ValueError(
            f"outputs exist: {', '.join(str(p) for p in existing[:3])}{more}; pass --overwrite to replace them"
        )
    device = torch.device(check_device(args.device))
    settings = dict(
        method=args.method,
        kernel=args.kernel,
        kernel_size=args.kernel_size,
        input_type="disparity" if args.disparity else "depth",
        orientation=args.orientation,
        official=args.official,
    )
    out.mkdir(parents=True, exist_ok=True)

    def flush(batch: list[tuple[Path, np.ndarray, np.ndarray]]) -> None:
        depth = torch.from_numpy(np.stack([d for _, d, _ in batch])[:, None]).to(device)
        K = torch.from_numpy(np.stack([k for _, _, k in batch])).to(device=device, dtype=depth.dtype)
        with torch.inference_mode():
            normals = estimate_normals(depth, K, **settings)
            rgb = normals_to_rgb(normals, args.mapping, out_dtype=torch.uint8).cpu()
        normals = normals.cpu().numpy()
        for i, (f, _, _) in enumerate(batch):
            paths = _outputs(out, f, args.npy)
            io.write_rgb(paths[0], rgb[i].permute(1, 2, 0).numpy())
            if args.npy:
                io.write_array(paths[1], normals[i].astype(np.float32))

    batch: list[tuple[Path, np.ndarray, np.ndarray]] = []
    for f in tqdm(files, desc="normals", unit="img", disable=args.quiet or not progress_on(args)):
        depth = io.read_depth(f, shape=shape, disparity=args.disparity, saturated_invalid=not args.official)
        K = intrinsics(f)
        if batch and (batch[0][1].shape != depth.shape or len(batch) >= args.batch_size):
            flush(batch)
            batch = []
        batch.append((f, depth, K))
    if batch:
        flush(batch)
    if not args.quiet:
        print(f"wrote {len(files)} normal map(s) to {out}")
    return 0
