"""Describe the machine a measurement ran on (benchmarks and reports name it next to every figure)."""

from __future__ import annotations

import importlib.metadata
import os
import pathlib
import platform


def cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def memory_gib() -> float | None:
    try:
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def machine_info(packages=("mujoco", "mujoco-mjx", "jax", "flax", "pybullet")) -> dict:
    """CPU model, cores, memory, load average, Python and package versions, XLA_FLAGS (which kernels XLA picks,
    so which float rounding a run saw; no JAX backend is started)."""
    versions = {}
    for dist in packages:
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = None
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "memory_gib": memory_gib(),
            "load_avg": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "python": platform.python_version(), "platform": platform.platform(), "versions": versions,
            "xla_flags": os.environ.get("XLA_FLAGS", "")}
