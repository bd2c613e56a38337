"""The with/without-SNE study: profiles (data, budget, networks), cached resumable cells, seeds, the report.

    sne-kornia compare --profile cpu -o outputs/compare-cpu --jobs 2 --doc docs/comparison.md

Modules: :mod:`.profiles` (what a study fixes in advance), :mod:`.cells` (data, cell configuration, cache key,
one run), :mod:`.study` (all cells, in parallel processes), :mod:`.aggregate` (mean +- std, paired deltas),
:mod:`.budget` (what cells cost of the machine, and the plan projected from them), :mod:`.figures` and
:mod:`.report` (``comparison.md``).
"""

from .aggregate import aggregate, mean_std, verdict
from .cells import Cell, cell_config, cell_key, plan_cells, prepare_data, run_cell, study_datasets
from .profiles import COUNTERPART, PROFILES, DataSpec, NetworkSpec, Profile, get_profile
from .report import write_report
from .study import run_study, select_cells

__all__ = [
    "COUNTERPART",
    "PROFILES",
    "Cell",
    "DataSpec",
    "NetworkSpec",
    "Profile",
    "aggregate",
    "cell_config",
    "cell_key",
    "get_profile",
    "mean_std",
    "plan_cells",
    "prepare_data",
    "run_cell",
    "run_study",
    "select_cells",
    "study_datasets",
    "verdict",
    "write_report",
]
