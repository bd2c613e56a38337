"""The machine names that study records and benchmark pages carry (sne_kornia.engine.host)."""

from __future__ import annotations

import os

from sne_kornia.engine import host

ZEN5 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx2 avx512f avx512dq

processor\t: 1
cpu family\t: 25
model\t\t: 1
model name\t: Another CPU
flags\t\t: fpu
"""
ZEN2 = "processor\t: 0\ncpu family\t: 23\nmodel\t\t: 49\nmodel name\t: AMD EPYC\nflags\t\t: fpu avx2 avx512_bf16x\n"
ARM = "processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t: fp asimd\nCPU implementer\t: 0x41\n"


def test_virtual_cpus_of_one_family_name_get_different_names():
    # Both VMs called themselves "AMD EPYC"; one runs the same code twice as fast as the other.
    assert host.describe_cpu(ZEN5) == "AMD EPYC (family 26, model 2, AVX-512)"
    assert host.describe_cpu(ZEN2) == "AMD EPYC (family 23, model 49)"  # avx512_bf16x is not avx512f


def test_only_the_first_processor_counts_and_missing_fields_are_left_out():
    assert "Another" not in host.describe_cpu(ZEN5)
    assert host.describe_cpu("model name\t: Some CPU\n") == "Some CPU"
    assert host.describe_cpu(ARM) is None
    assert host.describe_cpu("") is None


def test_cpu_name_falls_back_to_platform_without_cpuinfo(monkeypatch):
    def unreadable(self, *args, **kwargs):
        raise OSError("no /proc here")

    monkeypatch.setattr(host.Path, "read_text", unreadable)
    monkeypatch.setattr(host.platform, "processor", lambda: "")
    monkeypatch.setattr(host.platform, "machine", lambda: "arm64")
    assert host.cpu_name() == "arm64"
    assert host.machine_name() == f"arm64, {os.cpu_count()} CPUs"
