"""One report of every benchmark, this project and PyBullet side by side, from one run on one machine.

    uv run --extra pybullet python benchmarks/report.py [--skip-run] [--only sim_throughput ...]
        [--args sim_throughput="--batches 1 64 --skip-mjx"] [--timeout 1800]

Runs each benchmark script of this folder (every `benchmarks/*.py` but this one and `_*.py`; each writes
benchmarks/results/<name>.json) in its own process, then the PyBullet reference's measurements
(`python -m mjx_visuomotor.reference.benchmark`, needs the `pybullet` extra), and writes
benchmarks/results/report.md: the machine, a comparison table (physics steps/s, rendered frames/s at 84x84,
collection episodes/s, each with the ratio project / PyBullet), the status of every script, and each JSON's
rows. A script that is missing, fails, times out or writes no JSON gets a 'not run' entry instead of a number.
`--skip-run` only reads the JSONs already there (their age and machine are shown).
"""

from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import shlex
import subprocess
import sys
import time

from mjx_visuomotor.data import atomic

HERE = pathlib.Path(__file__).resolve().parent
RESULTS = HERE / "results"
ROOT = HERE.parent
PYBULLET = "pybullet_reference"
KNOWN = ("sim_throughput", "render_throughput", "collect_throughput")  # reported even when absent


# ------------------------------------------------------------------------------------------ machine


def machine() -> dict:
    from mjx_visuomotor.sysinfo import machine_info

    return machine_info()


# ------------------------------------------------------------------------------------------ running


def scripts() -> list[str]:
    names = sorted(p.stem for p in HERE.glob("*.py") if p.stem != "report" and not p.stem.startswith("_"))
    return names


def run(name: str, command: list[str], timeout: float, log_dir: pathlib.Path) -> dict:
    """Run one benchmark process; its status, wall time and whether it (re)wrote its JSON."""
    json_path = RESULTS / f"{name}.json"
    before = json_path.stat().st_mtime if json_path.exists() else None
    log = log_dir / f"{name}.log"
    t = time.perf_counter()
    print(f"[report] running {name}: {' '.join(command)}", flush=True)
    try:
        with log.open("w") as fh:
            proc = subprocess.run(command, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, timeout=timeout)
        status = "ok" if proc.returncode == 0 else f"failed (exit {proc.returncode})"
    except subprocess.TimeoutExpired:
        status = f"timed out after {timeout:.0f} s"
    wall = time.perf_counter() - t
    fresh = json_path.exists() and (before is None or json_path.stat().st_mtime > before)
    if status == "ok" and not fresh:
        status = "ran but wrote no JSON"
    print(f"[report] {name}: {status} in {wall:.0f} s (log {log.relative_to(ROOT)})", flush=True)
    return {"name": name, "status": status, "wall_s": wall, "fresh": fresh, "log": str(log.relative_to(ROOT))}


# ------------------------------------------------------------------------------------------ reading


def load(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    data["_mtime"] = path.stat().st_mtime
    return data


def rows(data: dict | None) -> list[dict]:
    """Every dict inside `data` that carries a `*_per_s` number (the benchmark rows, wherever they sit)."""
    out, stack = [], [data] if data else []
    while stack:
        obj = stack.pop(0)
        if isinstance(obj, dict):
            if any(k.endswith("_per_s") and isinstance(v, (int, float)) for k, v in obj.items()):
                out.append(obj)
            stack.extend(v for v in obj.values() if isinstance(v, (dict, list)))
        elif isinstance(obj, list):
            stack.extend(v for v in obj if isinstance(v, (dict, list)))
    return out


def _is_size(row: dict, size: int) -> bool:
    if row.get("width") == size and row.get("height") == size:
        return True
    for key in ("size", "image_size", "resolution"):
        v = row.get(key)
        if v in (size, f"{size}x{size}", [size, size]):
            return True
    return False


def _describe(row: dict, metric: str) -> str:
    skip = {metric, "seconds", "step_ms", "first_call_s", "MB"}
    parts = [f"{k}={v}" for k, v in row.items() if k not in skip and not k.endswith("_per_s")
             and isinstance(v, (str, int, bool)) and not isinstance(v, float)]
    return ", ".join(parts)


def best(data, metric: str, where=lambda r: True):
    """(value, description) of the largest `metric` among the rows that satisfy `where`, or None."""
    cands = [r for r in rows(data) if isinstance(r.get(metric), (int, float)) and where(r)]
    if not cands:
        return None
    r = max(cands, key=lambda r: r[metric])
    return float(r[metric]), _describe(r, metric)


# ------------------------------------------------------------------------------------------ report


def _fmt(v: float) -> str:
    return f"{v:,.0f}" if v >= 100 else f"{v:,.2f}" if v >= 1 else f"{v:.3g}"


def _pybullet_row(row: dict) -> bool:
    return any("pybullet" in str(v).lower() for k, v in row.items() if isinstance(v, str))


def comparison(results: dict) -> list[list[str]]:
    sim, render, collect, pb = (results.get(n) for n in ("sim_throughput", "render_throughput",
                                                         "collect_throughput", PYBULLET))
    is_raw = lambda r: "raw" in str(r.get("backend", "")) or "raw" in str(r.get("what", ""))  # noqa: E731
    specs = [
        ("physics steps/s, 1 environment (controller + 10 substeps per control step)",
         ("sim_throughput", best(sim, "physics_steps_per_s",
                                 lambda r: r.get("batch") == 1 and r.get("backend") == "mujoco")),
         best(pb, "physics_steps_per_s", lambda r: r.get("section") == "control" and r.get("batch") == 1)),
        ("physics steps/s, best batch (controller included)",
         ("sim_throughput", best(sim, "physics_steps_per_s", lambda r: not is_raw(r))),
         best(pb, "physics_steps_per_s", lambda r: r.get("section") == "control")),
        ("physics steps/s, raw engine (no controller)",
         ("sim_throughput", best(sim, "physics_steps_per_s", is_raw)),
         best(pb, "physics_steps_per_s", lambda r: r.get("section") == "physics" and "raw" in r.get("what", ""))),
        ("rendered frames/s at 84x84 (PyBullet: the reference scene, external camera)",
         ("render_throughput", best(render, "frames_per_s", lambda r: _is_size(r, 84) and not _pybullet_row(r))),
         best(pb, "frames_per_s", lambda r: r.get("section") == "render" and _is_size(r, 84)
              and r.get("camera") == "external")),
        ("rendered frames/s at 84x84 (PyBullet: render_throughput's own PyBullet rows)",
         ("render_throughput", best(render, "frames_per_s", lambda r: _is_size(r, 84) and not _pybullet_row(r))),
         best(render, "frames_per_s", lambda r: _is_size(r, 84) and _pybullet_row(r))),
        ("collection episodes/s (expert + rendering every step)",
         ("collect_throughput", best(collect, "episodes_per_s", lambda r: "collect" in str(r.get("stage", "collect")))),
         best(pb, "episodes_per_s", lambda r: r.get("section") == "collection" and r.get("views"))),
        ("frames/s while collecting (all views, every step)",
         ("collect_throughput", best(collect, "frames_per_s", lambda r: "collect" in str(r.get("stage", "collect")))),
         best(pb, "frames_per_s", lambda r: r.get("section") == "collection" and r.get("views"))),
    ]
    table = []
    for metric, (source, ours), theirs in specs:
        o = _fmt(ours[0]) if ours else f"not run ({source}.json missing or without this measurement)"
        t = _fmt(theirs[0]) if theirs else "not run (no PyBullet measurement in the JSONs)"
        ratio = f"{ours[0] / theirs[0]:.2f}x" if ours and theirs and theirs[0] > 0 else "-"
        notes = "; ".join(x for x in (f"project: {ours[1]}" if ours and ours[1] else "",
                                      f"PyBullet: {theirs[1]}" if theirs and theirs[1] else "") if x)
        table.append([metric, o, t, ratio, notes])
    return table


def _md_table(header: list[str], body: list[list]) -> str:
    esc = lambda s: str(s).replace("|", "\\|").replace("\n", " ")  # noqa: E731
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def _load(info: dict) -> str:
    return "/".join(f"{x:.1f}" for x in info["load_avg"]) if info.get("load_avg") else "unknown"


def render_report(info: dict, runs: dict, results: dict, started: str) -> str:
    v = info["versions"]
    mem = f", {info['memory_gib']:.0f} GiB RAM" if info.get("memory_gib") else ""
    out = [
        "# Benchmark report: this project vs PyBullet",
        "",
        f"Generated {started} by `benchmarks/report.py`.",
        "",
        f"**Machine:** {info['cpu']}, {info['cores']} cores{mem}; {info['platform']}; Python {info['python']}; "
        f"mujoco {v.get('mujoco')}, mujoco-mjx {v.get('mujoco-mjx')}, jax {v.get('jax')}, "
        f"pybullet {v.get('pybullet')}.",
        "",
        f"Load average (1/5/15 min) when the report started: {_load(info)}, when it ended: {_load(machine())}; "
        "other work on the same cores makes single runs noisy.",
        "",
        "Ratios are project / PyBullet (> 1: this project is faster). PyBullet runs one client per environment",
        "on one thread; its batches are clients stepped one after another. PyBullet's scene, controller and expert",
        "are the project's (`mjx_visuomotor.reference.pybullet_scene`); its images come from TinyRenderer (CPU).",
        "",
        _md_table(["metric", "this project", "PyBullet", "ratio", "measured as"], comparison(results)),
        "",
        "## Benchmark scripts",
        "",
    ]
    body = []
    for name in list(dict.fromkeys([*KNOWN, *scripts(), PYBULLET])):
        r, data = runs.get(name), results.get(name)
        age = (datetime.datetime.fromtimestamp(data["_mtime"]).isoformat(timespec="seconds") if data else "-")
        other = data.get("machine", {}) if data else {}
        same = "" if not other or (other.get("cpu"), other.get("cores")) == (info["cpu"], info["cores"]) else \
            f" (measured on {other.get('cpu')} x{other.get('cores')})"
        if r is None:
            exists = name == PYBULLET or (HERE / f"{name}.py").exists()
            status = "not run (script missing)" if not exists else "not run (--skip-run / not selected)"
        else:
            status = r["status"]
        body.append([name, status, f"{r['wall_s']:.0f}" if r else "-", (age + same) if data else "no JSON"])
    out += [_md_table(["benchmark", "status this run", "wall s", "JSON written"], body), ""]
    for name, data in results.items():
        rs = rows(data)
        if not rs:
            continue
        keys = list(dict.fromkeys(k for r in rs for k in r
                                  if isinstance(r[k], (int, float, str, bool)) or r[k] is None))
        out += [f"## {name}.json", "",
                _md_table(keys, [[_fmt(r[k]) if isinstance(r.get(k), float) else "" if r.get(k) is None else r[k]
                                  for k in keys] for r in rs]),
                ""]
    return "\n".join(out)


def main(argv=None) -> pathlib.Path:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skip-run", action="store_true", help="only read the JSONs already in benchmarks/results")
    ap.add_argument("--only", nargs="+", help="run only these benchmarks (names without .py; 'pybullet_reference')")
    ap.add_argument("--args", nargs="*", default=[], metavar="NAME=ARGS",
                    help='extra command-line arguments per benchmark, e.g. sim_throughput="--skip-mjx"')
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per benchmark process")
    ap.add_argument("--out", default=str(RESULTS / "report.md"))
    args = ap.parse_args(argv)
    extra = {}
    for item in args.args:
        name, _, rest = item.partition("=")
        extra[name] = shlex.split(rest)
    started = datetime.datetime.now().isoformat(timespec="seconds")
    info = machine()
    RESULTS.mkdir(parents=True, exist_ok=True)
    log_dir = RESULTS / "logs"
    log_dir.mkdir(exist_ok=True)
    runs = {}
    if not args.skip_run:
        todo = [n for n in scripts() if not args.only or n in args.only]
        for name in todo:
            runs[name] = run(name, [sys.executable, str(HERE / f"{name}.py"), *extra.get(name, [])], args.timeout,
                             log_dir)
        if not args.only or PYBULLET in args.only:
            try:
                import pybullet  # noqa: F401

                cmd = [sys.executable, "-m", "mjx_visuomotor.reference.benchmark", "--out",
                       str(RESULTS / f"{PYBULLET}.json"), *extra.get(PYBULLET, [])]
                runs[PYBULLET] = run(PYBULLET, cmd, args.timeout, log_dir)
            except ImportError:
                runs[PYBULLET] = {"name": PYBULLET, "status": "not run (pybullet extra not installed)", "wall_s": 0.0}
    results = {n: load(n) for n in dict.fromkeys([*KNOWN, *scripts(), PYBULLET])}
    results = {n: d for n, d in results.items() if d is not None}
    text = render_report(info, runs, results, started)
    out = pathlib.Path(args.out)
    atomic.write_text(out, text + "\n")
    print(text)
    print(f"\nwrote {out}")
    return out


if __name__ == "__main__":
    main()
