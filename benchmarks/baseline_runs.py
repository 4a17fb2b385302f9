"""Compare finished `mjxv train-baseline` run folders: final metrics per run, and mean / spread per arm.

    uv run python benchmarks/baseline_runs.py runs/cpu runs/cpu-bc runs/cpu-seed1 runs/cpu-bc-seed1 ...

An arm is (preset-sized config minus seed): DAgger and plain BC (`--bc`) at the same number of expert-labelled
episodes, two encoder heads, or two learning-rate schedules, group apart. Reads each folder's config.json and metrics.json (the numbers the
run itself measured; nothing is recomputed), prints a markdown table and writes results/baseline_runs.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import machine, print_table, write_json  # noqa: E402


def _arm(train: dict) -> str:
    beta = train["beta"]
    algo = "BC" if beta["schedule"] == "constant" and beta.get("value") == 1.0 else "DAgger"
    enc = train["policy"]["encoder"]
    lr = ", cosine lr" if train.get("lr_schedule", "constant") == "cosine" else ""
    return f"{algo}, width {enc['width']} {enc['head']}, {train['image_size']} px{lr}"


def load(folder: pathlib.Path) -> dict:
    cfg = json.loads((folder / "config.json").read_text())["train"]
    history = json.loads((folder / "metrics.json").read_text())
    last = history[-1]
    return {"run": str(folder), "arm": _arm(cfg), "seed": cfg["seed"], "rounds": len(history),
            "episodes": last["episodes"], "action_accuracy": last["action_accuracy"],
            "closed_loop_success": last.get("closed_loop_success"), "closed_loop_lifted": last.get("closed_loop_lifted"),
            "closed_loop_episodes": last.get("closed_loop_episodes"),
            "minutes": round(sum(h["collect_s"] + h["train_s"] + h["eval_s"] for h in history) / 60, 1),
            "history": history}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders")
    args = p.parse_args(argv)
    rows = [load(r) for r in args.runs]
    print_table(rows, ["run", "arm", "seed", "episodes", "action_accuracy", "closed_loop_success",
                       "closed_loop_lifted", "minutes"])
    arms = {}
    for r in rows:
        arms.setdefault(r["arm"], []).append(r)
    summary = []
    for arm, rs in arms.items():
        row = {"arm": arm, "seeds": [r["seed"] for r in rs]}
        for k in ("action_accuracy", "closed_loop_success"):
            vals = [r[k] for r in rs if r[k] is not None]
            row[f"{k}_mean"] = statistics.mean(vals) if vals else None
            row[f"{k}_min"], row[f"{k}_max"] = (min(vals), max(vals)) if vals else (None, None)
            row[f"{k}_std"] = statistics.stdev(vals) if len(vals) > 1 else None
        summary.append(row)
    print()
    print_table(summary, ["arm", "seeds", "action_accuracy_mean", "action_accuracy_min", "action_accuracy_max",
                          "closed_loop_success_mean", "closed_loop_success_min", "closed_loop_success_max"])
    path = write_json("baseline_runs", {"machine": machine(), "runs": rows, "arms": summary})
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
