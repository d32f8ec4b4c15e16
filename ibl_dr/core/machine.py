"""What machine made a figure: CPU model, its widest vector instruction set (Dr.Jit's LLVM back end
and numba vectorise to it: the same code runs ~2× apart between AVX2 and AVX-512), cores,
memory, GPU, Mitsuba variant."""

from __future__ import annotations

import os
import platform

from ibl_dr.core import backend


def simd_level(flags) -> str:
    """The widest x86 vector instruction set among the CPU ``flags`` (``/proc/cpuinfo``):
    ``"AVX-512"`` (``avx512f``), ``"AVX2"``, ``"AVX"``, ``"SSE4.2"``, or ``"other"``."""
    flags = set(flags)
    for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"),
                       ("sse4_2", "SSE4.2")):  # fmt: skip
        if flag in flags:
            return name
    return "other"


def describe() -> dict:
    """A JSON-safe description of this machine and the compute back end in use."""
    cpu, flags = None, []
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:  # the first processor's
                if line.startswith("model name") and cpu is None:
                    cpu = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = line.split(":", 1)[1].split()
                    break
    except OSError:
        pass
    cpu = cpu or platform.processor() or platform.machine()
    mem_gib = None
    try:
        with open("/proc/meminfo", encoding="utf-8") as f:
            mem_gib = round(int(f.readline().split()[1]) / 2**20, 1)
    except (OSError, ValueError, IndexError):
        pass

    return {
        "cpu": cpu,
        "simd": simd_level(flags),
        "cores": os.cpu_count(),
        "memory_gib": mem_gib,
        "gpu": None if not (backend.active_variant() or "").startswith("cuda") else "CUDA",
        "mitsuba_variant": backend.active_variant(),
        "os": platform.platform(),
    }


def one_line() -> str:
    d = describe()
    gpu = d["gpu"] or "no GPU"
    return (f"{d['cpu']} ({d['simd']}), {d['cores']} cores, {d['memory_gib']} GiB, {gpu}, "
            f"{d['mitsuba_variant']}")  # fmt: skip
