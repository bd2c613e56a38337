"""Write one benchmark's results into its own section of ``docs/benchmarks.md``.

Every benchmark owns a section between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` markers and replaces
only that, so benchmarks can be re-run one at a time (and at once) without clobbering each other.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import torch
from filelock import FileLock

from sne_kornia.engine.host import cpu_name

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"

#: The authors' RoadSeg-18 measured side by side with ours on the machine of issue 13 (an earlier 2-core VM without
#: AVX-512; SNE-RGBD forward + backward, theirs given precomputed normals, ours with the SNE inside the model): ours
#: faster by these ratios, ``(height, width, batch): (lowest, highest, runs)``. Their code is not in the
#: repository, so the ratios are quoted, not re-measured.
AUTHORS_RATIO = {(192, 640, 2): (1.04, 1.27, 3), (384, 1248, 1): (1.17, 1.17, 1)}


def authors_ratio_text() -> str:
    """:data:`AUTHORS_RATIO` in words: ``"192x640, batch 2: 1.04-1.27 (3 runs); 384x1248, batch 1: 1.17"``."""
    parts = []
    for (h, w, b), (lo, hi, runs) in AUTHORS_RATIO.items():
        value = f"{lo:.2f}" if lo == hi else f"{lo:.2f}-{hi:.2f}"
        parts.append(f"{h}x{w}, batch {b}: {value}" + (f" ({runs} runs)" if runs > 1 else ""))
    return "; ".join(parts)


HEADER = "# Benchmarks\n\nEach section is written by the script named in it; re-run it to refresh the numbers.\n"


def machine() -> str:
    """A one-line description of where the numbers came from."""
    cpu = cpu_name()  # with its family and model: VMs of one model name differ by 2x in speed here
    gpu = f", GPU {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""
    return f"{cpu}, {torch.get_num_threads()} threads{gpu}; torch {torch.__version__}"


def write_section(name: str, title: str, body: str, script: str) -> Path:
    """Replace (or append) the section ``name`` of docs/benchmarks.md with ``body`` (Markdown)."""
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d")
    block = (
        f"<!-- BEGIN {name} -->\n## {title}\n\n"
        f"Written by `{script}` on {stamp}; machine: {machine()}.\n\n{body.rstrip()}\n<!-- END {name} -->\n"
    )
    DOC.parent.mkdir(parents=True, exist_ok=True)
    # Benchmarks may run at once (run_all.py, or by hand): one writer at a time, on every platform.
    with FileLock(str(DOC.with_suffix(".lock"))):
        text = DOC.read_text() if DOC.exists() else HEADER
        begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
        if begin in text and end in text:
            head, rest = text.split(begin, 1)
            tail = rest.split(end, 1)[1].lstrip("\n")
            text = head + block + tail
        else:
            text = text.rstrip("\n") + "\n\n" + block
        DOC.write_text(text)
    return DOC
