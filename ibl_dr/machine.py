"""What machine made a figure: CPU model, cores, memory, GPU, Mitsuba variant."""

from __future__ import annotations

import os
import platform


def describe() -> dict:
    """A JSON-safe description of this machine and the compute back end in use."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem_gib = None
    try:
        with open("/proc/meminfo", encoding="utf-8") as f:
            mem_gib = round(int(f.readline().split()[1]) / 2**20, 1)
    except (OSError, ValueError, IndexError):
        pass
    from ibl_dr import backend

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": mem_gib,
        "gpu": None if not (backend.active_variant() or "").startswith("cuda") else "CUDA",
        "mitsuba_variant": backend.active_variant(),
        "os": platform.platform(),
    }


def one_line() -> str:
    d = describe()
    gpu = d["gpu"] or "no GPU"
    return f"{d['cpu']}, {d['cores']} cores, {d['memory_gib']} GiB, {gpu}, {d['mitsuba_variant']}"
