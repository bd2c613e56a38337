"""Run every benchmark in turn (each rewrites its own section of docs/benchmarks.md).

python bench/run_all.py            # full runs (tens of minutes on a 2-core CPU)
python bench/run_all.py --quick    # smoke runs
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent
SCRIPTS = (
    "bench_normals.py",
    "bench_data.py",
    "bench_synth.py",
    "param_table.py",
    "bench_zoo.py",
    "bench_train_step.py",
    "bench_predict.py",
)


def main(argv: list[str]) -> int:
    failed = []
    for script in SCRIPTS:
        print(f"== {script}", flush=True)
        # Only some benchmarks have a --quick mode; the others always run in full.
        args = [a for a in argv if a != "--quick" or "--quick" in (BENCH / script).read_text()]
        if subprocess.call([sys.executable, str(BENCH / script), *args]) != 0:
            failed.append(script)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
