"""What this machine is, as records and benchmark pages name it.

A virtual machine often shows only a family name as its CPU's model (``"AMD EPYC"`` for CPUs four generations and
a factor of two in speed apart), so the name carries the CPU's family and model numbers and whether it has
AVX-512: timings of machines that differ there do not compare.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def describe_cpu(cpuinfo: str) -> str | None:
    """The first processor of a ``/proc/cpuinfo`` text as ``"<model name> (family F, model M[, AVX-512])"``;
    ``None`` where it has no model name (ARM's cpuinfo, for one)."""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block is enough
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name")
    if not name:
        return None
    labels = (("cpu family", "family"), ("model", "model"))
    detail = [f"{label} {fields[key]}" for key, label in labels if key in fields]
    if "avx512f" in fields.get("flags", "").split():
        detail.append("AVX-512")
    return f"{name} ({', '.join(detail)})" if detail else name


def cpu_name() -> str:
    """This CPU as :func:`describe_cpu` names it from ``/proc/cpuinfo``, else what :mod:`platform` says."""
    try:
        name = describe_cpu(Path("/proc/cpuinfo").read_text())
    except OSError:
        name = None
    return name or platform.processor() or platform.machine()


def machine_name() -> str:
    """This machine as a record names it: ``"<CPU>, <n> CPUs"``."""
    return f"{cpu_name()}, {os.cpu_count()} CPUs"
