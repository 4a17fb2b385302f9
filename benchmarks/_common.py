"""Helpers shared by the benchmark scripts: machine description, medians, JSON output (with its provenance),
table printing."""

from __future__ import annotations

import json
import os
import pathlib
import statistics
import sys
import time

from tables import RESULTS  # noqa: F401 - the results folder, defined once (benchmarks/tables.py)

from mjx_visuomotor.data import atomic
from mjx_visuomotor.sysinfo import machine_info, provenance, repo_relative


def machine() -> dict:
    """The machine (CPU model, cores, versions) plus JAX's backend, for every benchmark JSON."""
    info = machine_info()
    try:
        import jax

        info["jax_backend"] = jax.default_backend()
        info["jax_devices"] = [str(d) for d in jax.devices()]
    except Exception:  # noqa: BLE001 - informational only
        pass
    return info


def median_time(fn, repeats: int, warmup: int = 1) -> float:
    """Median wall time (s) of `fn()` over `repeats` calls after `warmup` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def command_line(args: list[str] | None = None) -> list[str]:
    """The command line as a result file records it (`sys.argv[1:]` by default): every absolute path in it, alone
    or as `--flag=PATH`, through `repo_relative`; relative arguments stay as typed."""
    out = []
    for a in sys.argv[1:] if args is None else args:
        flag, eq, value = a.partition("=") if a.startswith("--") else ("", "", a)
        out.append(flag + eq + repo_relative(value) if os.path.isabs(value) else a)
    return out


def _encode(value):
    """JSON for what json cannot write: a path as `repo_relative` names it, anything else as a float."""
    return repo_relative(value) if isinstance(value, os.PathLike) else float(value)


def write_json(name: str, payload: dict, out: pathlib.Path | None = None) -> pathlib.Path:
    """Write `payload` to `out`, or to results/<name>.json without one, atomically (a crashed run leaves the
    previous file whole), with "provenance" (`sysinfo.provenance()`: commit, dirty tree, machine) unless the
    payload has that key already; a path object in it is written repo-relative."""
    payload = payload if "provenance" in payload else {**payload, "provenance": provenance()}
    return atomic.write_text(RESULTS / f"{name}.json" if out is None else out,
                             json.dumps(payload, indent=2, default=_encode))


def write_result(name: str, payload: dict, out: pathlib.Path | None) -> pathlib.Path:
    """`write_json`, then print the path and return the PNG path beside it (where the script's figure goes)."""
    path = write_json(name, payload, out)
    print(f"wrote {path}")
    return path.with_suffix(".png")


def print_table(rows: list[dict], columns: list[str]) -> None:
    widths = {c: max(len(c), *(len(_fmt(r.get(c))) for r in rows)) for c in columns}
    print(" | ".join(c.ljust(widths[c]) for c in columns))
    print("-+-".join("-" * widths[c] for c in columns))
    for r in rows:
        print(" | ".join(_fmt(r.get(c)).ljust(widths[c]) for c in columns))


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.1f}" if abs(v) >= 10 else f"{v:.3g}"
    return "" if v is None else str(v)
