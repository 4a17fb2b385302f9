"""Helpers shared by the benchmark scripts: machine description, medians, JSON output, table printing."""

from __future__ import annotations

import json
import pathlib
import statistics
import time

from mjx_visuomotor.data import atomic
from mjx_visuomotor.sysinfo import machine_info

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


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


def write_json(name: str, payload: dict) -> pathlib.Path:
    """Write `payload` to results/<name>.json atomically (a crashed run leaves the previous file whole)."""
    return atomic.write_text(RESULTS / f"{name}.json", json.dumps(payload, indent=2, default=float))


def write_result(name: str, payload: dict, out: pathlib.Path | None) -> pathlib.Path:
    """Write `payload` to `out`, or to results/<name>.json without one, atomically; print the path and return
    the PNG path beside it (where the script's figure goes)."""
    path = write_json(name, payload) if out is None else atomic.write_text(
        out, json.dumps(payload, indent=2, default=float))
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
