"""Compare finished `mjxv train-baseline` run folders: final metrics per run, and mean / spread per arm.

    uv run python benchmarks/baseline_runs.py runs/cpu runs/cpu-bc runs/cpu-seed1 runs/cpu-bc-seed1 ...

An arm is (preset-sized config minus seed): DAgger and plain BC (`--bc`) at the same number of expert-labelled
episodes, two encoder heads, or two learning-rate schedules, group apart. Reads each folder's config.json and
metrics.json (the numbers the run itself measured; nothing is recomputed), prints a table and writes
results/baseline_runs.json.

The on-policy action accuracy (the policy's actions against the expert's labels at the states its own closed-loop
episodes visit) is in metrics.json of runs trained since it was added. For older runs it is read from
RUN/evaluate.json, the report of `mjxv evaluate --checkpoint RUN --out RUN/evaluate.json`, which is used only if
it evaluated the run's last round at its training camera and reproduced the closed-loop figure the run measured.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import machine, print_table, repo_relative, write_json  # noqa: E402


def _arm(train: dict) -> str:
    beta = train["beta"]
    algo = "BC" if beta["schedule"] == "constant" and beta.get("value") == 1.0 else "DAgger"
    enc = train["policy"]["encoder"]
    lr = ", cosine lr" if train.get("lr_schedule", "constant") == "cosine" else ""
    return f"{algo}, width {enc['width']} {enc['head']}, {train['image_size']} px{lr}"


def on_policy(folder: pathlib.Path, cfg: dict, last: dict) -> tuple[float | None, str | None]:
    """(on-policy action accuracy, where it came from): metrics.json's last row, else a matching evaluate.json."""
    if last.get("on_policy_accuracy") is not None:
        return last["on_policy_accuracy"], "metrics.json"
    report = folder / "evaluate.json"
    if not report.is_file():
        return None, None
    res = json.loads(report.read_text())["result"]
    cl = res.get("closed_loop") or {}
    same = (res.get("round") == last["round"] and res.get("camera") == cfg["camera"]
            and cl.get("episodes") == last.get("closed_loop_episodes")
            and cl.get("success_rate") == last.get("closed_loop_success"))
    if not same:
        raise SystemExit(f"{report}: not an evaluation of this run's last round at its camera that reproduces its "
                         f"closed-loop figure ({cl.get('success_rate')} vs {last.get('closed_loop_success')}); "
                         f"re-run `mjxv evaluate --checkpoint {folder} --out {report} --overwrite`")
    return cl["on_policy"]["accuracy"], "evaluate.json"


def load(folder: pathlib.Path) -> dict:
    cfg = json.loads((folder / "config.json").read_text())["train"]
    history = json.loads((folder / "metrics.json").read_text())
    last = history[-1]
    acc, source = on_policy(folder, cfg, last)
    return {"run": repo_relative(folder), "arm": _arm(cfg), "seed": cfg["seed"], "rounds": len(history),
            "episodes": last["episodes"], "action_accuracy": last["action_accuracy"],
            "closed_loop_success": last.get("closed_loop_success"), "closed_loop_lifted": last.get("closed_loop_lifted"),
            "closed_loop_episodes": last.get("closed_loop_episodes"), "on_policy_accuracy": acc,
            "on_policy_source": source,
            "minutes": round(sum(h["collect_s"] + h["train_s"] + h["eval_s"] for h in history) / 60, 1),
            "history": history}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=pathlib.Path, help="run folders")
    p.add_argument("--out", type=pathlib.Path, default=None,
                   help="JSON path (default results/baseline_runs.json); another file keeps that one's runs")
    args = p.parse_args(argv)
    rows = [load(r) for r in args.runs]
    print_table(rows, ["run", "arm", "seed", "episodes", "action_accuracy", "closed_loop_success",
                       "on_policy_accuracy", "closed_loop_lifted", "minutes"])
    arms = {}
    for r in rows:
        arms.setdefault(r["arm"], []).append(r)
    summary = []
    for arm, rs in arms.items():
        row = {"arm": arm, "seeds": [r["seed"] for r in rs]}
        for k in ("action_accuracy", "closed_loop_success", "on_policy_accuracy"):
            vals = [r[k] for r in rs if r[k] is not None]
            row[f"{k}_mean"] = statistics.mean(vals) if vals else None
            row[f"{k}_min"], row[f"{k}_max"] = (min(vals), max(vals)) if vals else (None, None)
            row[f"{k}_std"] = statistics.stdev(vals) if len(vals) > 1 else None
        summary.append(row)
    print()
    print_table(summary, ["arm", "seeds", "action_accuracy_mean", "action_accuracy_min", "action_accuracy_max",
                          "closed_loop_success_mean", "closed_loop_success_min", "closed_loop_success_max",
                          "on_policy_accuracy_mean", "on_policy_accuracy_min", "on_policy_accuracy_max"])
    path = write_json("baseline_runs", {"machine": machine(), "runs": rows, "arms": summary}, args.out)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
