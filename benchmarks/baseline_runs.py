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
The view controls (closed loop with each camera's images shuffled across episodes: what the policy looks at) come
from the same file when it was written with `--control external:shuffled --control hand:shuffled`.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import machine, print_table, repo_relative, write_json  # noqa: E402
from tables import fn, fx, opening, listed, mmm, read_result, run_name, table  # noqa: E402


def _arm(train: dict) -> str:
    beta = train["beta"]
    algo = "BC" if beta["schedule"] == "constant" and beta.get("value") == 1.0 else "DAgger"
    enc = train["policy"]["encoder"]
    lr = ", cosine lr" if train.get("lr_schedule", "constant") == "cosine" else ""
    views = [role for _, role in train["policy"].get("cameras", [])]
    only = f", {views[0]} camera only" if len(views) == 1 else ""
    randomised = ", camera-randomised" if train.get("camera_distribution") else ""
    return f"{algo}, width {enc['width']} {enc['head']}, {train['image_size']} px{lr}{only}{randomised}"


def evaluation(folder: pathlib.Path, cfg: dict, last: dict) -> dict | None:
    """RUN/evaluate.json's result, used only if it evaluated the run's last round at its training camera and
    reproduced the closed-loop figure the run measured (else exit naming the file); None without the file."""
    report = folder / "evaluate.json"
    if not report.is_file():
        return None
    res = json.loads(report.read_text())["result"]
    cl = res.get("closed_loop") or {}
    same = (res.get("round") == last["round"] and res.get("camera") == cfg["camera"]
            and cl.get("episodes") == last.get("closed_loop_episodes")
            and cl.get("success_rate") == last.get("closed_loop_success"))
    if not same:
        raise SystemExit(f"{report}: not an evaluation of this run's last round at its camera that reproduces its "
                         f"closed-loop figure ({cl.get('success_rate')} vs {last.get('closed_loop_success')}); "
                         f"re-run `mjxv evaluate --checkpoint {folder} --out {report} --overwrite`")
    return res


def on_policy(last: dict, res: dict | None) -> tuple[float | None, str | None]:
    """(on-policy action accuracy, where it came from): metrics.json's last row, else the run's evaluate.json."""
    if last.get("on_policy_accuracy") is not None:
        return last["on_policy_accuracy"], "metrics.json"
    if res is None:
        return None, None
    return res["closed_loop"]["on_policy"]["accuracy"], "evaluate.json"


CONTROLS = {"external_shuffled": "external_0_shuffled", "hand_shuffled": "hand_shuffled"}  # row field: control


def view_controls(res: dict | None) -> dict:
    """Closed-loop success with each camera's images shuffled across episodes (`mjxv evaluate --control`), on
    the run's own evaluation episodes; None where evaluate.json ran no such control."""
    controls = (res or {}).get("controls") or {}
    return {k: (controls.get(name) or {}).get("success_rate") for k, name in CONTROLS.items()}


def load(folder: pathlib.Path) -> dict:
    cfg = json.loads((folder / "config.json").read_text())["train"]
    history = json.loads((folder / "metrics.json").read_text())
    last = history[-1]
    res = evaluation(folder, cfg, last)
    acc, source = on_policy(last, res)
    return {"run": repo_relative(folder), "arm": _arm(cfg), "seed": cfg["seed"], "rounds": len(history),
            "episodes": last["episodes"], "action_accuracy": last["action_accuracy"],
            "closed_loop_success": last.get("closed_loop_success"),
            "closed_loop_lifted": last.get("closed_loop_lifted"),
            "closed_loop_episodes": last.get("closed_loop_episodes"), "on_policy_accuracy": acc,
            "on_policy_source": source, **view_controls(res),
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
                       *CONTROLS, "on_policy_accuracy", "closed_loop_lifted", "minutes"])
    arms = {}
    for r in rows:
        arms.setdefault(r["arm"], []).append(r)
    summary = []
    for arm, rs in arms.items():
        row = {"arm": arm, "seeds": [r["seed"] for r in rs]}
        for k in ("action_accuracy", "closed_loop_success", "on_policy_accuracy", *CONTROLS):
            vals = [r[k] for r in rs if r.get(k) is not None]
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


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
COMMAND = "uv run python benchmarks/baseline_runs.py RUN [RUN ...]"  # docs' Regenerate line
NARROW_HAND_COMMAND = ("uv run mjxv train-baseline --preset cpu --task narrow_hand --rounds 7 --seed 0 --out "
                       "runs/cpu-narrow_hand-r7 && uv run mjxv evaluate --checkpoint runs/cpu-narrow_hand-r7 --episodes "
                       "100 --control external:shuffled --control hand:shuffled --out "
                       "runs/cpu-narrow_hand-r7/evaluate.json && uv run python benchmarks/baseline_runs.py "
                       "runs/cpu-narrow_hand-r7 --out benchmarks/results/baseline_runs_narrow_hand.json")
QUICK_COMMAND = ("for s in 0 1 2; do uv run mjxv train-baseline --preset quick --seed $s --out runs/quick-s$s && "
                 "uv run mjxv evaluate --checkpoint runs/quick-s$s --episodes 50 --control external:shuffled --control "
                 "hand:shuffled --out runs/quick-s$s/evaluate.json; done && uv run python benchmarks/baseline_runs.py "
                 "runs/quick-s0 runs/quick-s1 runs/quick-s2 --out benchmarks/results/baseline_runs_quick.json")
UNSEEN_RUNS = {"baseline": ("external", "hand"), "baseline-randomized": ("external", "hand"),
               "baseline-hand": ("hand",), "baseline-external": ("external",)}  # the headline's: cameras each reads
UNSEEN_COMMAND = " && ".join(
    [f"uv run mjxv evaluate --checkpoint runs/reproduce-unseen/{r} --episodes 100 "
     + " ".join(f"--control {c}:shuffled" for c in cams) + f" --out runs/reproduce-unseen/{r}/evaluate.json"
     for r, cams in UNSEEN_RUNS.items()]
    + ["uv run python benchmarks/baseline_runs.py " + " ".join(f"runs/reproduce-unseen/{r}" for r in UNSEEN_RUNS)
       + " --out benchmarks/results/baseline_runs_unseen.json"])
COMMANDS = {"baseline_runs": COMMAND, "baseline_runs_narrow_hand": NARROW_HAND_COMMAND,
            "baseline_runs_quick": QUICK_COMMAND, "baseline_runs_unseen": UNSEEN_COMMAND}


def doc_section(results: pathlib.Path) -> list[str] | None:
    """This script's section of docs/results (None without its file); results_doc.PAGES places it."""
    return _doc_runs(results, "baseline_runs", "Baseline runs: BC and DAgger per arm and seed")


def doc_section_narrow_hand(results: pathlib.Path) -> list[str] | None:
    """The section of the narrow_hand baseline summary (baseline_runs_narrow_hand.json)."""
    return _doc_runs(results, "baseline_runs_narrow_hand", "The `cpu` recipe on narrow_hand, two more rounds",
                     "The `cpu` preset's recipe with 7 rounds instead of 5 (two more all-learner DAgger rounds) "
                     "on narrow_hand, the task whose 15 deg wrist view makes the external camera necessary: "
                     "issue 33 asks for >= 0.90 closed loop of the two-camera fixed baseline there.")


def doc_section_quick(results: pathlib.Path) -> list[str] | None:
    """The section of the quick recipe's seeds (baseline_runs_quick.json): the main job's baseline."""
    return _doc_runs(results, "baseline_runs_quick", "The quick recipe (the main job's baseline) over seeds",
                     "`mjxv train-baseline --preset quick` is the baseline that README's main job trains (seed 0), "
                     "at three seeds: how far its closed loop moves with the seed alone, beside the view controls "
                     "(`mjxv evaluate --control`: each camera's images shuffled across episodes, the same 50 "
                     "configurations).")


def doc_section_unseen(results: pathlib.Path) -> list[str] | None:
    """The section of the headline study's four baselines (baseline_runs_unseen.json), with both view controls."""
    return _doc_runs(results, "baseline_runs_unseen", "The headline study's baselines, and what each one looks at",
                     "The four baselines that `mjxv reproduce --preset unseen` trains (seed 0; README's headline "
                     "run folder), each scored again by `mjxv evaluate` on its own 100 evaluation configurations "
                     "with each camera it reads shuffled across episodes (- where it does not read that camera): the "
                     "hand control that the study's cells do not run.")


def _doc_runs(results: pathlib.Path, name: str, title: str, intro: str | None = None) -> list[str] | None:
    d = read_result(results, f"{name}.json")
    if d is None:
        return None
    cmd = COMMANDS[name]
    L = opening(f"## {title}", [f"{name}.json"], cmd, d.get("machine"))
    names = ", ".join(f"`{run_name(r['run'])}`" for r in d.get("runs", []))
    L += ["", (f"{intro} " if intro else "") + "The machine line is the process that summarised the runs; each run's "
          f"own numbers are read from its folder. Runs: {names}.", ""]
    L += ["### Per arm", "", "Mean over seeds [min, max].", ""]
    rows = [[a["arm"], listed(a.get("seeds", [])),
             mmm(a.get("closed_loop_success_mean"), a.get("closed_loop_success_min"),
                 a.get("closed_loop_success_max")),
             mmm(a.get("action_accuracy_mean"), a.get("action_accuracy_min"), a.get("action_accuracy_max"), 3),
             mmm(a.get("on_policy_accuracy_mean"), a.get("on_policy_accuracy_min"),
                 a.get("on_policy_accuracy_max"), 3)]
            + [mmm(a.get(f"{k}_mean"), a.get(f"{k}_min"), a.get(f"{k}_max")) for k in CONTROLS]
            for a in d.get("arms", [])]
    L += [table(["arm", "seeds", "closed loop", "action accuracy (held-out expert states)",
                 "on-policy accuracy", "external shuffled", "hand shuffled"], rows), ""]
    L += ["### Per run", "", "Final round; minutes = collection + training + evaluation over all rounds.", ""]
    rows = [[run_name(r.get("run")), r.get("arm"), r.get("seed"), r.get("episodes"),
             fx(r.get("closed_loop_success")), fx(r.get("closed_loop_lifted")), r.get("closed_loop_episodes"),
             fx(r.get("external_shuffled")), fx(r.get("hand_shuffled")),
             fx(r.get("action_accuracy"), 3), fx(r.get("on_policy_accuracy"), 3), r.get("on_policy_source", "-"),
             fn(r.get("minutes"))] for r in d.get("runs", [])]
    L += [table(["run", "arm", "seed", "episodes", "closed loop", "lifted", "closed-loop episodes",
                 "external shuffled", "hand shuffled", "action accuracy", "on-policy accuracy", "on-policy from",
                 "minutes"], rows), ""]
    runs = [r for r in d.get("runs", []) if r.get("history")]
    if runs:
        rounds = sorted({h["round"] for r in runs for h in r["history"]})
        L += ["### Per round", "", "Closed loop / action accuracy after each round (expert-labelled episodes so far "
              "in brackets).", ""]
        rows = []
        for r in runs:
            by = {h["round"]: h for h in r["history"]}
            rows.append([run_name(r["run"])] + [
                f"{fx(by[k].get('closed_loop_success'))} / {fx(by[k].get('action_accuracy'), 3)} "
                f"({by[k].get('expert_labelled_episodes', by[k].get('episodes', '-'))})" if k in by else "-"
                for k in rounds])
        L += [table(["run"] + [f"round {k}" for k in rounds], rows), ""]
    return L


if __name__ == "__main__":
    sys.exit(main())
