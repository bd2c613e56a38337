"""``sne-kornia predict``: probability maps (KITTI names, original size), labels, overlays and normals.

Examples::

    sne-kornia predict --rgb frame.png --depth depth.png --calib K.txt --weights my-roadseg -o out
    sne-kornia predict --rgb image_2 --depth depth_u16 --calib calib --checkpoint runs/kitti/RUN -o out
    sne-kornia predict data_road/testing --checkpoint runs/kitti/RUN -o out
"""

from __future__ import annotations

import argparse
import sys

from sne_kornia.cli._args import (
    DefaultsHelp,
    add_depth_saturated,
    add_device,
    add_model_kwargs,
    add_model_source,
    add_progress,
    check_device,
    hxw_type,
)

HELP = "write freespace probability maps, labels, overlays and normals for frames or a data folder"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "predict",
        help=HELP,
        description=HELP + ". The frames are a data folder (INPUT_ROOT) or files given by --rgb/--depth/--calib "
        "(each a file, or a folder of files named alike). Overlays: with ground truth, true positives green, "
        "false negatives red, false positives blue; without, the predicted freespace green. Prints frames/s "
        "at the end (reading, network and writing; not loading the model).",
        formatter_class=DefaultsHelp,
    )
    p.add_argument(
        "input_root",
        nargs="?",
        default=None,
        metavar="INPUT_ROOT",
        help="data folder: KITTI data_road (or data_road/testing), SYNTHIA-SF, or R2D "
        "(default: none; frames as files instead)",
    )
    frames = p.add_argument_group("frames given as files (instead of INPUT_ROOT)")
    frames.add_argument("--rgb", metavar="FILE|DIR", help="colour image (PNG, JPEG) or a folder (default: none)")
    frames.add_argument(
        "--depth",
        metavar="FILE|DIR",
        help="depth map (16-bit PNG in mm, 0 = none; .npy in m), or a folder (default: none)",
    )
    frames.add_argument(
        "--calib",
        metavar="FILE|DIR",
        help="camera file for every frame, or a folder of them named like the images: 3x3 matrix "
        "(text or .npy) or a KITTI calib file (P2) (default: none)",
    )
    frames.add_argument("--camera", type=int, default=2, help="KITTI camera index read from calib files")
    add_model_source(p)
    add_model_kwargs(p)
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    p.add_argument(
        "--size",
        type=hxw_type(example="384x1248"),
        default=None,
        metavar="HxW",
        help="network input size (default: the one the model was trained at)",
    )
    p.add_argument(
        "--format",
        dest="input_format",
        choices=("kitti", "synthia", "r2d"),
        default=None,
        help="layout of INPUT_ROOT (default: from the run's recipe)",
    )
    p.add_argument(
        "--split",
        default=None,
        help="split under INPUT_ROOT (KITTI: testing|training, default testing if present; R2D: default test)",
    )
    p.add_argument("--batch-size", type=int, default=1, help="frames per forward pass")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    add_depth_saturated(p)
    add_device(p)
    p.add_argument("--no-normals", dest="normals", action="store_false", help="skip the normal images")
    p.add_argument("--overwrite", action="store_true", help="replace the results of an output folder that has some")
    p.add_argument(
        "--runtime",
        choices=("torch", "onnx"),
        default="torch",
        help="torch (eager, inference mode) or onnx: exported to OUT/model.onnx and run by ONNX Runtime on the CPU "
        "(needs the onnx extra; default: torch)",
    )
    p.add_argument(
        "--channels-last",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="channels-last memory format for the network (default: on CUDA only; on a CPU it helps some CPUs and "
        "slows others, see docs/benchmarks.md; the torch runtime only)",
    )
    add_progress(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    given = {name: getattr(args, name) for name in ("rgb", "depth", "calib")}
    if args.input_root is not None and any(v is not None for v in given.values()):
        raise ValueError("give a data folder (INPUT_ROOT) or --rgb/--depth/--calib, not both")
    if args.input_root is None:
        missing = [f"--{k}" for k, v in given.items() if v is None]
        if missing:
            raise ValueError(
                f"give a data folder (INPUT_ROOT) or all of --rgb --depth --calib (missing {' '.join(missing)})"
            )
    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    device = check_device(args.device)
    from sne_kornia.engine.predict import predict

    info = predict(
        args.checkpoint or args.weights,
        args.input_root,
        args.output,
        frames=None if args.input_root is not None else (args.rgb, args.depth, args.calib),
        camera=args.camera,
        input_format=args.input_format,
        split=args.split,
        size=args.size,
        model_kwargs=args.model_kwargs,
        device=device,
        batch_size=args.batch_size,
        workers=args.workers,
        normals=args.normals,
        overwrite=args.overwrite,
        progress=args.progress,
        runtime=args.runtime,
        depth_saturated=args.depth_saturated,
        channels_last=args.channels_last,
    )
    if info["depth_saturated"] == "max":
        from sne_kornia.engine.recipes import saturated_note

        why = "--depth-saturated max" if args.depth_saturated else f"what {info['model']} records"
        print(saturated_note(why), file=sys.stderr)
    print(
        f"wrote {info['frames']} frame(s) to {info['out']}: {', '.join(info['folders'])} "
        f"({info['model']}, {info['runtime']}; {info['seconds']:.2f} s, {info['frames_per_second']:.2f} frames/s)"
    )
    return 0
