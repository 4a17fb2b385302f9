"""How fast the command line refuses a bad flag: every range-checked flag of every command, out of range, through
the installed `mjxv` entry point (a fresh process each, as a user types it).

    uv run python benchmarks/cli_refusal.py [--repeats 3]

The cases are generated from the flags classes (`commands.flags`): for each field with a range, a value just
outside it; for each field with choices, a value that is none of them; plus malformed and invalid cameras. Each
must exit 2 naming the flag; the table gives the median and worst wall time per command. Refusals happen before
JAX is imported (tests/test_cli.py checks that; this script times it). Writes benchmarks/results/cli_refusal.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import machine, print_table, write_json  # noqa: E402

from mjx_visuomotor.commands import flags  # noqa: E402

MJXV = pathlib.Path(sys.executable).parent / "mjxv"
# Flags a command needs before it looks at the bad one (the bad flag is then the only problem).
REQUIRED = {"rerender": ["in.hdf5", "--out", "out.hdf5"], "info": ["f.hdf5"], "meta-train": ["--baseline", "b"],
            "evaluate": ["--checkpoint", "c"], "adapt": ["--camera", "1", "--baseline", "b", "--arm", "none"]}
EXTRA = [("collect", ["--camera", "50,30"]), ("collect", ["--camera", "0,95,1,50"]),
         ("collect", ["--camera", "-2,38,0.0,55"]), ("adapt", ["--camera", "9", "--baseline", "b"]),
         ("reproduce", ["--episodes", "10,5"]), ("reproduce", ["--arms", "maml,nope"]),
         ("reproduce", ["--heldout-cameras", "0"]), ("collect", ["--workers", "0"])]


def cases() -> list[tuple[str, list[str]]]:
    """(command, argv) pairs: one out-of-range value per ranged flag, one bad choice per choice flag, EXTRA."""
    out = []
    for name, cls in flags.COMMANDS.items():
        for f in dataclasses.fields(cls):
            spec = f.metadata[flags.FLAG]
            opt = flags.flag_name(f.name)
            bad = None
            if spec.lo is not None:
                bad = spec.lo - 1
            elif spec.above is not None:
                bad = spec.above
            elif spec.hi is not None:
                bad = spec.hi + 1
            elif spec.choices:
                bad = "no-such-choice"
            if bad is None or spec.positional:
                continue
            if isinstance(bad, float) and bad.is_integer() and "float" not in str(f.type):
                bad = int(bad)
            out.append((name, [*REQUIRED.get(name, []), opt, str(bad)]))
    return out + EXTRA


def run(argv: list[str], cwd: str) -> tuple[int, float, str]:
    t = time.perf_counter()
    p = subprocess.run([str(MJXV), *argv], capture_output=True, text=True, cwd=cwd, timeout=120)
    return p.returncode, time.perf_counter() - t, p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per case (the median is reported)")
    args = ap.parse_args()
    rows, failures = [], []
    with tempfile.TemporaryDirectory() as cwd:
        for name, argv in cases():
            runs = [run([name, *argv], cwd) for _ in range(args.repeats)]
            rc, _, last = runs[0]
            if rc != 2:
                failures.append(f"mjxv {name} {' '.join(argv)}: exit {rc} ({last})")
            rows.append({"command": name, "argv": " ".join(argv), "exit": rc,
                         "median_s": statistics.median(t for _, t, _ in runs), "max_s": max(t for _, t, _ in runs),
                         "message": last})
    per = []
    for name in flags.COMMANDS:
        mine = [r for r in rows if r["command"] == name]
        if mine:
            per.append({"command": name, "cases": len(mine), "median_s": statistics.median(r["median_s"] for r in mine),
                        "worst_s": max(r["max_s"] for r in mine), "all_exit_2": all(r["exit"] == 2 for r in mine)})
    print_table(per, ["command", "cases", "median_s", "worst_s", "all_exit_2"])
    worst = max(r["max_s"] for r in rows)
    print(f"\n{len(rows)} bad flags, each refused with exit 2: {not failures}; worst {worst:.2f} s")
    for f in failures:
        print("FAILED:", f)
    write_json("cli_refusal", {"machine": machine(), "repeats": args.repeats, "summary": per, "cases": rows,
                               "worst_s": worst})
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
