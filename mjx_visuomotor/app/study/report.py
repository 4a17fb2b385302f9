"""The study's outputs, read only from its own cell results: tables, Figure 2, report.md.

    out = report.write_all(cfg, layout, rows, base)   # rewritten after every cell by `reproduce`

results.csv: one row per (camera, arm, N, seed), metrics only (both success metrics, and the arm's final training
loss: latent matching for fine-tune / MAML, BC for scratch), so the same seed gives a byte-identical file;
results.json adds timings. summary.csv: mean, std, min and max over seeds per (camera, arm, N), plus the mean over
held-out cameras (camera "mean"). figure2.png: success against new episodes per arm, mean line, min-max band over
seeds, the zero-shot floor and the baseline camera's level (5-point band), both metrics, the paper's points.
report.md: how many episodes each arm needs to come within 5 points of the baseline camera's level, the
comparison with the paper (meta-learning 0.82 at 40 episodes, about 80 without), and what explains a difference.
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mjx_visuomotor import sysinfo
from mjx_visuomotor.app.study.arms import ARMS, COLORS, LABELS, SPECS, WITHIN, ZERO_SHOT_ARMS, camera_label, order
from mjx_visuomotor.observation import control_label

METRICS = (("closed_loop_success", "closed-loop task success"),
           ("action_accuracy", "action accuracy (the paper's success rate)"))
RESULT_FIELDS = ["camera", "arm", "episodes", "seed", "closed_loop_success", "closed_loop_lo", "closed_loop_hi",
                 "closed_loop_episodes", "action_accuracy", "action_accuracy_lo", "action_accuracy_hi", "final_loss",
                 "on_policy_accuracy", "on_policy_lo", "on_policy_hi"]  # on-policy: learner vs expert label, closed loop
SAMPLED_FIELDS = ["steps", "rule", "data_s", "compute_s", "compile_s"]  # a sampled study's rows also carry these
SUMMARY_FIELDS = ["camera", "arm", "episodes", "seeds", *[f"{m}_{s}" for m, _ in METRICS
                                                         for s in ("mean", "std", "min", "max")]]
PAPER = {"meta_episodes": 40, "meta_success": 0.82, "without_episodes": 80}


# --- numbers ------------------------------------------------------------------------------------------------
def baseline_level(rows: Sequence[dict], base=None) -> dict:
    """The baseline system at the baseline camera: the zero-shot row of camera 0 (the same evaluation
    configurations as every cell), else the baseline run's own summary."""
    for r in rows:
        if r["arm"] == "none" and r["camera"] == 0:
            return {m: r[m] for m, _ in METRICS} | {"source": "zero-shot stage, camera 0"}
    if base is not None and base.run is not None and (base.run / "summary.json").is_file():
        s = json.loads((base.run / "summary.json").read_text())
        return {m: s.get(m) for m, _ in METRICS} | {"source": "baseline run summary"}
    return {m: None for m, _ in METRICS} | {"source": None}


def zero_shot(rows: Sequence[dict], arm: str = "none") -> dict[int, dict]:
    return {r["camera"]: r for r in rows if r["arm"] == arm}


def report_groups(cfg) -> dict:
    """{report key: camera codes}: each held-out canonical camera (key: its index) and their "mean", or a sampled
    study's "sampled" and "outside" groups (their means)."""
    return {(int(k) if k.isdigit() else k): v for k, v in cfg.groups.items()}


def group_title(key) -> str:
    return {"mean": "mean over held-out cameras", "sampled": "mean over unseen sampled cameras",
            "outside": "mean over cameras outside the box"}.get(key, f"held-out camera {key}")


def aggregate(rows: Sequence[dict], groups) -> list[dict]:
    """Mean / std / min / max over seeds per (camera, arm, N); then, per group of several cameras ({name: codes};
    a plain list is the group "mean"), the per-seed means over its cameras (only where every camera of the group
    has that cell). Zero-shot rows are not aggregated (see `zero_shot_value`)."""
    if not isinstance(groups, Mapping):
        groups = {"mean": list(groups)} if len(groups) > 1 else {}
    out = []
    cells: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["arm"] not in ZERO_SHOT_ARMS:
            cells.setdefault((r["camera"], r["arm"], r["episodes"]), []).append(r)
    for (cam, arm, n), rs in sorted(cells.items()):
        out.append(_stats(cam, arm, n, rs))
    for name, cams in groups.items():
        if list(cams) == [name]:  # a canonical camera's own key: its rows are the per-camera ones
            continue
        for arm in sorted({k[1] for k in cells}):
            for n in sorted({k[2] for k in cells if k[1] == arm}):
                per = [s for s in out if s["arm"] == arm and s["episodes"] == n and s["camera"] in cams]
                if len(per) != len(cams):
                    continue
                seeds = min(s["seeds"] for s in per)
                by_seed = []
                for seed in range(seeds):
                    vals = [next((r for r in cells[(c, arm, n)] if r["seed"] == seed), None) for c in cams]
                    if all(v is not None for v in vals):
                        by_seed.append({m: _mean([v[m] for v in vals]) for m, _ in METRICS})
                out.append(_stats(name, arm, n, by_seed))
    return out


def _stats(cam, arm, n, rs) -> dict:
    s: dict[str, Any] = {"camera": cam, "arm": arm, "episodes": n, "seeds": len(rs)}
    for m, _ in METRICS:
        v = np.array([r[m] for r in rs if r.get(m) is not None], dtype=float)
        s.update({f"{m}_mean": _f(v.mean()) if v.size else None, f"{m}_std": _f(v.std()) if v.size else None,
                  f"{m}_min": _f(v.min()) if v.size else None, f"{m}_max": _f(v.max()) if v.size else None})
    return s


def _mean(vals):
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def _f(x) -> float:
    return float(round(float(x), 6))


def episodes_to_level(summary: Sequence[dict], camera, arm: str, metric: str, level: float | None) -> int | None:
    """The smallest N of the grid whose seed-mean comes within WITHIN of the level (None: never, in the grid)."""
    if level is None:
        return None
    for s in sorted((s for s in summary if s["camera"] == camera and s["arm"] == arm), key=lambda s: s["episodes"]):
        v = s.get(f"{metric}_mean")
        if v is not None and v >= level - WITHIN - 1e-9:
            return s["episodes"]
    return None


def measured_up_to(summary: Sequence[dict], camera, arm: str) -> int | None:
    """The largest N with a result for (camera, arm) so far (None: none yet)."""
    ns = [s["episodes"] for s in summary if s["camera"] == camera and s["arm"] == arm]
    return max(ns) if ns else None


def verdict(maml_n: int | None, scratch_n: int | None, max_n: int, complete: bool = True) -> tuple[bool | None, str]:
    """Does MAML reach the level with at most half of scratch's episodes? (True / False / None = undecided).
    complete: every N of the grid has a result for both arms (else a "never" is only "not yet")."""
    if not complete and (maml_n is None or scratch_n is None):
        return None, "not every cell is in yet"
    if maml_n is None:
        return False, f"MAML does not reach it within N <= {max_n}"
    if scratch_n is None:
        if maml_n <= max_n / 2:
            return True, (f"MAML reaches it at N = {maml_n}; scratch not within N <= {max_n}, so scratch needs more "
                          f"than {max_n} >= 2 x {maml_n}")
        return None, (f"MAML reaches it at N = {maml_n}; scratch not within N <= {max_n}: the grid is too short to "
                      f"say whether that is at least 2x")
    return maml_n <= scratch_n / 2, f"MAML at N = {maml_n}, scratch at N = {scratch_n}"


# --- files --------------------------------------------------------------------------------------------------
def write_all(cfg, layout, rows: list[dict], base) -> dict:
    """results.csv/json, summary.csv, figure2.png, report.md (each written atomically); returns their paths and
    the episodes-to-level table."""
    from mjx_visuomotor.app import runs

    fields = RESULT_FIELDS + control_columns(cfg) + (SAMPLED_FIELDS if cfg.extended_rows else [])
    runs.write_rows(layout.results_json, layout.results_csv, result_rows(rows), fields)
    summary = aggregate(rows, report_groups(cfg))
    runs.write_csv(layout.summary_csv, summary, SUMMARY_FIELDS)
    level = baseline_level(rows, base)
    history = _baseline_history(base)
    plot(cfg, rows, summary, level, history, layout.figure)
    reach = reach_table(cfg, summary, level)
    steps = steps_rows(cfg, rows)
    if cfg.steps_grid:
        runs.write_csv(layout.steps_csv, steps, STEPS_FIELDS)
        plot_steps(cfg, steps, level, layout.steps_figure)
    text = markdown(cfg, rows, summary, level, reach, history, base, steps) + "\n".join(
        time_markdown(read_calls(layout.root)))
    from mjx_visuomotor.data import atomic

    atomic.write_text(layout.report, text)
    atomic.write_text(layout.root / "provenance.json", json.dumps(provenance(cfg, layout, base), indent=2) + "\n")
    out = {"results_csv": str(layout.results_csv), "summary_csv": str(layout.summary_csv),
           "figure": str(layout.figure), "report": str(layout.report), "reach": reach, "level": level}
    if cfg.steps_grid:
        out.update(steps_csv=str(layout.steps_csv), steps_figure=str(layout.steps_figure))
    return out


def provenance(cfg, layout, base) -> dict:
    """What made the study's files (provenance.json beside them): the commit of this call and of the call that
    started the run (config.json), whether the tree was dirty, the machine with its XLA_FLAGS, the seeds, and the
    run folders, relative to the repository (never an absolute path)."""
    from mjx_visuomotor import sysinfo

    try:
        started = json.loads((layout.root / "config.json").read_text()).get("commit")
    except (OSError, ValueError, AttributeError):
        started = None
    calls = read_calls(layout.root)
    seconds = [c.get("seconds") for c in calls]
    return {**sysinfo.provenance(), "started_at_commit": started, "seeds": list(range(cfg.seeds)),
            "calls": calls, "seconds_all_calls": round(sum(s for s in seconds if s is not None), 1),
            "run_dir": sysinfo.repo_relative(layout.root),
            "baseline": None if base is None or base.run is None else sysinfo.repo_relative(base.run)}


def read_calls(root) -> list[dict]:
    """The study's calls.json (the driver's record of every call on the run folder); [] when absent or unreadable."""
    try:
        calls = json.loads((pathlib.Path(root) / "calls.json").read_text())
    except (OSError, ValueError):
        return []
    return [c for c in calls if isinstance(c, dict)] if isinstance(calls, list) else []


NOT_ENDED = "not ended (running, or killed: its seconds to its last finished task)"
OUTSIDE_TASKS = "outside finished tasks (start-up, compiles between tasks, reports, interrupted work)"


def time_split(calls: Sequence[dict]) -> list[dict]:
    """Where the study's wall time went, over all its calls: one row per stage (a baseline or meta run, the zero-
    shot stage, an arm at its N) in the order first run, {"stage", "tasks", "seconds", "median_s", "share"}, then
    the time outside finished tasks, then "total". A call killed outright counts to its last finished task."""
    stages: dict[str, list[float]] = {}
    for c in calls:
        for t in c.get("tasks") or []:
            stages.setdefault(str(t.get("stage")), []).append(float(t.get("seconds") or 0.0))
    total = sum(float(c.get("seconds") or 0.0) for c in calls)
    rows = [{"stage": k, "tasks": len(v), "seconds": sum(v), "median_s": float(np.median(v))}
            for k, v in stages.items()]
    rows.append({"stage": OUTSIDE_TASKS, "tasks": None, "seconds": max(0.0, total - sum(r["seconds"] for r in rows)),
                 "median_s": None})
    rows.append({"stage": "total", "tasks": sum(len(v) for v in stages.values()), "seconds": total, "median_s": None})
    for r in rows:
        r["share"] = r["seconds"] / total if total > 0 else None
    return rows


def time_markdown(calls: Sequence[dict]) -> list[str]:
    """report.md's last section: the calls (commit, machine, seconds, how each ended) and `time_split`."""
    if not calls:
        return []
    total = sum(float(c.get("seconds") or 0.0) for c in calls)
    L = ["## Where the time went", "",
         f"{len(calls)} call(s) of the study on this folder, {total / 3600:.2f} h in all (wall time, from "
         f"`calls.json`):", "",
         "| call | started (UTC) | commit | machine | seconds | ended |", "|---|---|---|---|---|---|"]
    for i, c in enumerate(calls):
        commit = (c.get("commit") or "?")[:7] + (" (dirty)" if c.get("dirty") else "")
        L.append(f"| {i + 1} | {c.get('started_utc')} | {commit} | {sysinfo.cpu_label(c)}, {c.get('cores')} cores | "
                 f"{_fmt(c.get('seconds'), 0)} | {c.get('ended') or NOT_ENDED} |")
    kinds = {sysinfo.cpu_kind(c.get("cpu_id")) for c in calls} - {None}
    if len(kinds) > 1:
        L += ["", f"The calls ran on {len(kinds)} kinds of CPU: XLA compiles for the CPU it runs on, so this folder's "
              "figures are not the bytes one uninterrupted run on either machine would give."]
    L += ["", "| stage | tasks | seconds | median s a task | share |", "|---|---|---|---|---|"]
    for r in time_split(calls):
        share = "-" if r["share"] is None else f"{100 * r['share']:.0f}%"
        tasks = "" if r["tasks"] is None else r["tasks"]
        L.append(f"| {r['stage']} | {tasks} | {r['seconds']:.0f} | {_fmt(r['median_s'], 1)} | {share} |")
    return L + [""]


STEPS_FIELDS = ["camera", "arm", "episodes", "seed", "steps", "closed_loop_success", "action_accuracy"]


def control_columns(cfg) -> list[str]:
    """The results columns of the study's view controls: success and Wilson interval of each."""
    from mjx_visuomotor.learn import scoring

    return [f for name in cfg.control_names for f in scoring.control_fields(name)]


SNAPSHOT_BLANK = {k: None for k in RESULT_FIELDS[5:] + ["compute_s"]}  # what a snapshot row does not inherit
# (a snapshot's view controls are its own: `_metric_fields` gives them to every snapshot the cell scored)


def result_rows(cells: Sequence[dict]) -> list[dict]:
    """The rows of results.csv / results.json: one per (camera, arm, N, steps, seed). A cell that scored snapshots
    on its way (the Adam arms' steps grid) gives a row per snapshot, then its own row at its full step count; a
    snapshot row is the cell's row with the snapshot's steps, metrics and compute share (no final loss)."""
    out = []
    for cell in cells:
        own = {k: v for k, v in cell.items() if k != "snapshots"}
        for sn in cell.get("snapshots") or []:
            out.append({**own, **SNAPSHOT_BLANK, **sn, "snapshot": True})
        out.append(own)
    return out


def steps_rows(cfg, rows: Sequence[dict]) -> list[dict]:
    """Success against adaptation steps at N = steps_episodes: every adaptation cell's own step count (K for the
    inner-loop arms, adapt.steps for Adam) and each of its snapshots, one row per (camera, arm, seed, steps)."""
    out = [{k: r[k] for k in STEPS_FIELDS} for r in result_rows(rows)
           if r["episodes"] == cfg.steps_episodes and r.get("steps") is not None and r["arm"] != "scratch"]
    return sorted(out, key=lambda r: (r["camera"], r["arm"], r["seed"], r["steps"]))


def plot_steps(cfg, steps: Sequence[dict], level: dict, path) -> None:
    """steps.png: closed-loop success against adaptation steps per arm at N = steps_episodes, mean over the
    first report group's cameras and seeds, min-max band; the baseline camera's level."""
    from matplotlib.figure import Figure

    from mjx_visuomotor.learn import curve

    groups = report_groups(cfg)
    fig = Figure(figsize=(5.5 * len(groups), 4.0), layout="constrained")
    axes = fig.subplots(1, len(groups), squeeze=False)[0]
    for ax, (key, cams) in zip(axes, groups.items()):
        lv = level.get("closed_loop_success")
        if lv is not None:
            ax.axhline(lv, color="0.3", ls="--", lw=1, label="baseline camera (within 5 points shaded)")
            ax.axhspan(lv - WITHIN, lv, color="0.5", alpha=0.12)
        for arm in ARMS:
            by_k: dict[int, list[float]] = {}
            for r in steps:
                if r["arm"] == arm and r["camera"] in cams and r["closed_loop_success"] is not None:
                    by_k.setdefault(r["steps"], []).append(r["closed_loop_success"])
            if not by_k:
                continue
            ks = sorted(by_k)
            ax.plot(ks, [np.mean(by_k[k]) for k in ks], marker="o", color=COLORS[arm], label=LABELS[arm])
            ax.fill_between(ks, [min(by_k[k]) for k in ks], [max(by_k[k]) for k in ks], color=COLORS[arm],
                            alpha=0.15)
        ax.set_xscale("log")
        ax.set(ylim=(0, 1.02), xlabel="adaptation steps", ylabel="closed-loop task success",
               title=f"{group_title(key)}, N = {cfg.steps_episodes}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    curve.save_png(fig, path)


def _baseline_history(base) -> list[dict]:
    """The baseline run's rounds (expert-labelled episodes -> both metrics): training from scratch at the
    baseline camera, a reference for the scratch arm at N beyond the grid. base: a `BaselineRun` or None."""
    if base is None or base.run is None or not (base.run / "metrics.json").is_file():
        return []
    return json.loads((base.run / "metrics.json").read_text())


def reach_table(cfg, summary, level) -> dict:
    """{camera or "mean": {metric: {arm: N or None}}, plus "verdict"}: episodes each arm needs."""
    cams: list = list(report_groups(cfg))
    out: dict[str, Any] = {}
    for cam in cams:
        out[str(cam)] = {}
        for m, _ in METRICS:
            arms = {a: episodes_to_level(summary, cam, a, m, level.get(m)) for a in cfg.arms}
            upto = {a: measured_up_to(summary, cam, a) for a in cfg.arms}
            entry: dict[str, Any] = {"level": level.get(m), "episodes": arms, "measured_up_to": upto}
            if "maml" in arms and "scratch" in arms:
                top = {a: max(cfg.arm_episodes(a)) for a in ("maml", "scratch")}
                complete = upto["maml"] == top["maml"] and upto["scratch"] == top["scratch"]
                ok, why = verdict(arms["maml"], arms["scratch"], top["scratch"], complete)
                entry.update(maml_half_of_scratch=ok, why=why)
            out[str(cam)][m] = entry
    return out


def table_header() -> str:
    return f"{'camera':>6} {'arm':>19} {'N':>4} {'seed':>4}  {'closed loop':>18}  {'action acc':>10}  {'on-policy':>9}"


def table_line(r: dict) -> str:
    cl = r.get("closed_loop_success")
    acc, onp = r.get("action_accuracy"), r.get("on_policy_accuracy")
    cls = "-" if cl is None else f"{cl:.2f} [{r['closed_loop_lo']:.2f}, {r['closed_loop_hi']:.2f}]"
    return (f"{r['camera']:>6} {r['arm']:>19} {r['episodes']:>4} {r['seed']:>4}  {cls:>18}  "
            f"{'-' if acc is None else f'{acc:.3f}':>10}  {'-' if onp is None else f'{onp:.3f}':>9}")


# --- Figure 2 -----------------------------------------------------------------------------------------------
def plot(cfg, rows, summary, level, history, path) -> None:
    from matplotlib.figure import Figure

    from mjx_visuomotor.learn import curve

    groups = report_groups(cfg)
    cams: list = list(groups)
    fig = Figure(figsize=(11, 3.4 * len(cams) + 1.0), layout="constrained")
    axes = fig.subplots(len(cams), 2, squeeze=False)
    grid = list(cfg.all_episodes)
    xs = grid + [PAPER["without_episodes"]] + [h["episodes"] for h in history]
    xlim = (min(xs) / 1.4, max(xs) * 1.4)
    for i, cam in enumerate(cams):
        for j, (m, label) in enumerate(METRICS):
            ax = axes[i][j]
            lv = level.get(m)
            if lv is not None:
                ax.axhline(lv, color="0.3", ls="--", lw=1, label="baseline camera (within 5 points shaded)")
                ax.axhspan(lv - WITHIN, lv, color="0.5", alpha=0.12)
            for zarm, ls in (("none", ":"), ("randomized_none", "-.")):
                floor = zero_shot_value(rows, groups[cam], m, zarm)
                if floor is not None:
                    ax.axhline(floor, color=COLORS[zarm], ls=ls, lw=1.5, label=LABELS[zarm])
            for arm in cfg.arms:
                pts = sorted((s for s in summary if s["camera"] == cam and s["arm"] == arm
                              and s.get(f"{m}_mean") is not None), key=lambda s: s["episodes"])
                if not pts:
                    continue
                x = [s["episodes"] for s in pts]
                ax.plot(x, [s[f"{m}_mean"] for s in pts], marker="o", color=COLORS[arm], label=LABELS[arm])
                ax.fill_between(x, [s[f"{m}_min"] for s in pts], [s[f"{m}_max"] for s in pts], color=COLORS[arm],
                                alpha=0.15)
            if history and any(h.get(m) is not None for h in history):
                hx = [h["episodes"] for h in history if h.get(m) is not None]
                ax.plot(hx, [h[m] for h in history if h.get(m) is not None], color="0.55", marker="x", lw=1,
                        label="baseline run's rounds (scratch at the baseline camera)")
            if m == "action_accuracy":
                ax.plot([PAPER["meta_episodes"]], [PAPER["meta_success"]], marker="*", ms=14, color="k", ls="none",
                        label="paper: meta-learning, 0.82 at 40")
                ax.plot([PAPER["without_episodes"]], [PAPER["meta_success"]], marker="*", ms=12, mfc="none",
                        color="k", ls="none", label="paper: without, ~80 for the same")
            ax.set_xscale("log")
            ticks = sorted(set(grid + [PAPER["meta_episodes"], PAPER["without_episodes"]]
                               + [h["episodes"] for h in history]))
            ax.set_xticks(ticks)
            ax.set_xticklabels([str(t) for t in ticks], fontsize=7)
            ax.minorticks_off()
            ax.set(ylim=(0, 1.02), xlim=xlim, xlabel="new episodes at the moved camera (N)", ylabel=label,
                   title=f"{group_title(cam)}: {label.split(' (')[0]}")
            ax.grid(alpha=0.3)
    handles = {}
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle(f"Adapting to a moved camera: {cfg.seeds} seed(s), lines = mean, bands = min-max over seeds",
                 fontsize=10)
    curve.save_png(fig, path)


def zero_shot_value(rows: Sequence[dict], cams: Sequence[int], m: str, arm: str = "none") -> float | None:
    """A zero-shot arm's metric averaged over cameras `cams` (None unless every one of them has it)."""
    zs = zero_shot(rows, arm)
    vals = [zs[c][m] for c in cams if c in zs and zs[c].get(m) is not None]
    return float(np.mean(vals)) if vals and len(vals) == len(cams) else None


def findings(cfg, rows: Sequence[dict], level: dict, layout) -> list[str]:
    """What the study found, as the command prints it: the baseline camera's closed loop, then per camera group
    each arm's closed loop at each N (and step count, for the Adam arms' snapshots), mean [min, max] over the
    group's cameras and seeds, with the files to read next."""
    flat = result_rows(rows)
    width = max(len(LABELS[a]) for a in {r["arm"] for r in flat} | {"none"})
    L = [f"What the study found: closed-loop success, mean [min, max] over cameras and seeds "
         f"({cfg.eval_episodes} episodes a cell).",
         f"  baseline camera: {_fmt(level.get('closed_loop_success'))}"]
    names = cfg.control_names
    if names:
        L[0] += f" Beside it: the same episodes with {' / '.join(control_label(n) for n in names)} images."
    for key, cams in report_groups(cfg).items():
        by: dict[tuple, list[dict]] = {}
        for r in flat:
            if r["camera"] in cams and r.get("closed_loop_success") is not None:
                by.setdefault((r["arm"], r["episodes"], r.get("steps")), []).append(r)
        if not by:
            continue
        L.append(f"  {group_title(key)} ({len(cams)} camera{'s' if len(cams) != 1 else ''}):")
        for (arm, n, steps), g in sorted(by.items(), key=lambda kv: (order(kv[0][0]), kv[0][1], kv[0][2] or 0)):
            v = [r["closed_loop_success"] for r in g]
            what = f"N = {n}" + (f", {steps} steps" if steps and SPECS[arm].rule == "adam" else "")
            spread = f" [{min(v):.2f}, {max(v):.2f}]  ({len(v)} cells)" if len(v) > 1 else "  (1 cell)"
            beside = "".join(f"; {control_label(c)} {_fmt(_mean([r.get(c + '_success') for r in g]))}" for c in names)
            L.append(f"    {LABELS[arm]:<{width}}  {what:<18} {np.mean(v):.2f}{spread}{beside}")
    return L + [f"Files: {layout.results_csv}, {layout.report}, {layout.figure}"]


HEADLINE_COLUMNS = ["arm", "new episodes N", "adaptation steps", "closed loop", f"cells within {WITHIN:.2f} of the "
                    "baseline camera", "action accuracy (paper's metric, mean)", "compute s (median)", "data s (median)",
                    "compute + data s (max)"]


def headline_columns(controls: Sequence[str] = ()) -> list[str]:
    """HEADLINE_COLUMNS with a column per view control (its name, `ViewControl.name`) after the closed loop."""
    return HEADLINE_COLUMNS[:4] + [f"{control_label(c)} (mean)" for c in controls] + HEADLINE_COLUMNS[4:]


def headline(rows: Sequence[dict], level: float | None, cams: Sequence[int],
             controls: Sequence[str] = ()) -> list[list[str]]:
    """README's table at unseen cameras, from a study's result rows (`result_rows`: one per camera, arm, N, steps,
    seed) at cameras `cams`: per (arm, N, steps), closed loop mean [min, max] over cells, how many cells come within
    WITHIN of the baseline camera's level, mean action accuracy, and the time split. Data: collecting and rendering
    a (camera, N, seed)'s new episodes, done once by the first arm there and shared by the rest; scratch's compute
    is its whole cell (collection, rendering, training). controls: view control names, each a column of its mean
    closed loop on the same episodes (`headline_columns`)."""
    rows = [r for r in rows if r["camera"] in set(cams) and r.get("closed_loop_success") is not None]
    data: dict[tuple, float] = {}
    for r in rows:
        key = (r["camera"], r["episodes"], r["seed"])
        data[key] = max(data.get(key, 0.0), r.get("data_s") or 0.0)
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["arm"], r["episodes"], r.get("steps")), []).append(r)
    out = []
    for (arm, n, steps), g in sorted(groups.items(), key=lambda kv: (order(kv[0][0]), kv[0][1], kv[0][2] or 0)):
        v = [r["closed_loop_success"] for r in g]
        acc = [r["action_accuracy"] for r in g if r.get("action_accuracy") is not None]
        if arm == "scratch":
            comp = [r["seconds"] for r in g if r.get("seconds") is not None]
            dat, total = [], comp
        else:
            comp = [r["compute_s"] for r in g if r.get("compute_s") is not None]
            dat = [data[(r["camera"], r["episodes"], r["seed"])] for r in g if r.get("compute_s") is not None]
            total = [c + d for c, d in zip(comp, dat)]
        near = sum(x >= level - WITHIN - 1e-9 for x in v) if level is not None else None
        out.append([LABELS[arm], str(n), "-" if steps is None else str(steps),
                    f"{np.mean(v):.2f} [{min(v):.2f}, {max(v):.2f}]",
                    *[_fmt(_mean([r.get(c + "_success") for r in g])) for c in controls],
                    f"{'-' if near is None else near}/{len(v)}",
                    f"{np.mean(acc):.3f}" if acc else "-", _secs(np.median(comp)) if comp else "-",
                    _secs(np.median(dat)) if dat else "-", _secs(max(total)) if total else "-"])
    return out


def _secs(x) -> str:
    x = float(x)
    return f"{x:.0f}" if x >= 100 else f"{x:.1f}" if x >= 10 else f"{x:.2f}" if x >= 1 else f"{x:.3f}"


def headline_markdown(cfg, rows: Sequence[dict], level: dict) -> list[str]:
    """The headline table's section of report.md (a sampled study): every arm at the unseen sampled cameras."""
    cams = report_groups(cfg).get("sampled")
    if not cams:
        return []
    body = headline(result_rows(rows), level.get("closed_loop_success"), cams, cfg.control_names)
    return ["## Every arm at the unseen cameras", "",
            f"Closed loop at {len(cams)} unseen cameras x seeds 0..{cfg.seeds - 1}, {cfg.eval_episodes} episodes a "
            f"cell: mean [min, max] over cells; the baseline camera scores {_fmt(level.get('closed_loop_success'))}.",
            "", "| " + " | ".join(headline_columns(cfg.control_names)) + " |",
            "|" + "---|" * len(headline_columns(cfg.control_names)),
            *["| " + " | ".join(r) + " |" for r in body], ""]


# --- report.md ----------------------------------------------------------------------------------------------
def _fmt(v, digits=2) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def markdown(cfg, rows, summary, level, reach, history, base, steps=()) -> str:
    """report.md. Long: its sections one after another, in the order a reader meets them."""
    from mjx_visuomotor import cameras

    n_cells = len([r for r in rows if r["arm"] not in ZERO_SHOT_ARMS])
    planned = cfg.planned_cells
    where = (f"Held-out cameras {list(cfg.heldout_cameras)}" if cfg.cameras == "canonical" else
             f"{cfg.test_cameras} unseen cameras sampled from the box around the baseline camera (its test stream: a "
             f"seed no training stage draws from)" + (f" and {cfg.outside_cameras} just outside the box"
                                                      if cfg.outside_cameras else ""))
    seconds = sum(r.get("seconds", 0) or 0 for r in rows)
    L = ["# Adapting to a moved camera: the study (Figure 2)", ""]
    L += [f"Cells finished: {n_cells} of {planned}" + ("" if n_cells == planned else " (the study is still "
                                                                                     "running or was interrupted: "
                                                                                     "continue with --resume)"),
          f"{where}, N in {list(cfg.episodes)}, seeds 0..{cfg.seeds - 1}, arms "
          f"{list(cfg.arms)}; closed loop on {cfg.eval_episodes} held-out object configurations per cell (the same "
          f"for every arm); {seconds:.0f} s of cell time.", ""]
    L += ["Every number below is read from this run's `cells/*.json` (also `results.csv`, `summary.csv`).",
          "N counts every episode rendered from the new camera that an arm trains on: scratch's expert demos plus "
          "its DAgger rollouts; fine-tune's and MAML's expert episodes. The arms are compared at the same data "
          "budget and the same object configurations per seed.", ""]
    # the baseline level and the zero-shot drop
    L += ["## The baseline camera, and the drop at every other camera (no adaptation)", "",
          f"Baseline level ({level.get('source')}): closed loop {_fmt(level.get('closed_loop_success'))}, action "
          f"accuracy {_fmt(level.get('action_accuracy'), 3)}. \"Reaches the baseline level\" = the seed-mean comes "
          f"within {round(WITHIN * 100)} points of it.", "",
          ("| camera | azimuth, elevation, distance, fovy | closed loop (zero shot) | action accuracy | on-policy "
           "accuracy | held out |"),
          "|---|---|---|---|---|---|"]
    zs = zero_shot(rows)
    for c, cam in enumerate(cameras.CANONICAL):
        r = zs.get(c)
        pose = f"{cam.azimuth:g}, {cam.elevation:g}, {cam.distance:g}, {cam.fovy:g}"
        L.append(f"| {c}{' (baseline)' if c == 0 else ''} | {pose} | "
                 f"{_fmt(r and r['closed_loop_success'])} | {_fmt(r and r['action_accuracy'], 3)} | "
                 f"{_fmt(r and r.get('on_policy_accuracy'), 3)} | {'yes' if c in cfg.heldout_cameras else ''} |")
    if cfg.cameras == "canonical":
        L += ["", "The held-out cameras are fixed in the preset (`mjx_visuomotor/presets/`, its `study()`): chosen "
                  "where the zero-shot closed loop falls furthest below the baseline's, so that adaptation has "
                  "something to recover.", ""]
    else:
        L += [""] + headline_markdown(cfg, rows, level) + _sampled_cameras(cfg, rows) + _targets(cfg, rows, summary,
                                                                                                   level)
    L += _controls_section(cfg, rows)
    if steps:
        L += _steps_section(cfg, steps)
    # episodes needed
    L += ["## Episodes needed to reach the baseline level", "",
          "| camera | metric | level | " + " | ".join(cfg.arms) + " | MAML <= half of scratch? |",
          "|---|---|---|" + "---|" * len(cfg.arms) + "---|"]
    for cam, per in reach.items():
        for m, label in METRICS:
            e = per[m]
            cells = [_needed(e["episodes"][a], e["measured_up_to"][a], max(cfg.arm_episodes(a))) for a in cfg.arms]
            ok = e.get("maml_half_of_scratch")
            L.append(f"| {cam} | {label.split(' (')[0]} | {_fmt(e['level'], 3)} | " + " | ".join(cells) + " | "
                     + ({True: "yes", False: "no", None: "undecided"}[ok] if "why" in e else "-")
                     + (f" ({e['why']})" if "why" in e else "") + " |")
    L.append("")
    L += _comparison(cfg, rows, summary, reach, history)
    # the tables
    L += ["## Results (mean over seeds, [min, max])", ""]
    for cam in report_groups(cfg):
        L += [f"### {group_title(cam) if isinstance(cam, str) else f'camera {cam}'}", "",
              "| arm | N | seeds | closed loop | action accuracy |", "|---|---|---|---|---|"]
        for s in summary:
            if s["camera"] != cam:
                continue
            L.append(f"| {s['arm']} | {s['episodes']} | {s['seeds']} | "
                     f"{_fmt(s['closed_loop_success_mean'])} [{_fmt(s['closed_loop_success_min'])}, "
                     f"{_fmt(s['closed_loop_success_max'])}] | {_fmt(s['action_accuracy_mean'], 3)} "
                     f"[{_fmt(s['action_accuracy_min'], 3)}, {_fmt(s['action_accuracy_max'], 3)}] |")
        L.append("")
    if history:
        L += ["## The baseline run's own rounds (training from scratch at the baseline camera)", "",
              "| round | expert-labelled episodes | closed loop | action accuracy |", "|---|---|---|---|"]
        L += [f"| {h['round']} | {h['episodes']} | {_fmt(h.get('closed_loop_success'))} | "
              f"{_fmt(h.get('action_accuracy'), 3)} |" for h in history]
        L.append("")
    L += ["![Figure 2](figure2.png)", ""]
    return "\n".join(L)


def _controls_section(cfg, rows: Sequence[dict]) -> list[str]:
    """What each policy looks at: every (camera, arm, N, steps)'s closed loop beside the same episodes under each
    view control (mean over seeds). A control that scores like the plain closed loop means that camera's content
    changes nothing the policy does."""
    names = cfg.control_names
    if not names:
        return []
    groups: dict[tuple, list[dict]] = {}
    for r in result_rows(rows):
        if r.get("closed_loop_success") is not None:
            groups.setdefault((r["camera"], r["arm"], r["episodes"], r.get("steps")), []).append(r)
    L = ["## What each policy looks at (view controls)", "",
         "The same closed-loop episodes with one camera's images replaced before the policy reads them: "
         "*shuffled*, another episode's image of the same step (natural pictures, no information about this "
         "episode); *blank*, black. Mean over seeds.", "",
         "| camera | arm | N | steps | closed loop | " + " | ".join(control_label(n) for n in names) + " |",
         "|---|---|---|---|---|" + "---|" * len(names)]
    for (cam, arm, n, steps), g in sorted(groups.items(), key=lambda kv: (kv[0][0], order(kv[0][1]), kv[0][2],
                                                                            kv[0][3] or 0)):
        L.append(f"| {camera_label(cam)} | {LABELS[arm]} | {n} | {'-' if steps is None else steps} | "
                 f"{_fmt(_mean([r.get('closed_loop_success') for r in g]))} | "
                 + " | ".join(_fmt(_mean([r.get(c + "_success") for r in g])) for c in names) + " |")
    return L + [""]


def _needed(n: int | None, upto: int | None, max_n: int) -> str:
    """An arm's episodes-to-level as the report prints it: N, "> N" (never, in the grid), or what is known so far."""
    if n is not None:
        return str(n)
    if upto is None:
        return "no result yet"
    return f"> {upto}" + ("" if upto == max_n else " (so far)")


def _comparison(cfg, rows, summary, reach, history) -> list[str]:
    """The paper's numbers beside ours, and the reasons they can differ, stated from the measured table. Long: one
    case after another, each a sentence built from the numbers."""

    def has_data(k):
        return any(v is not None for v in reach[k]["closed_loop_success"]["measured_up_to"].values())

    keys = [str(k) for k in report_groups(cfg)]
    order = [k for k in ("mean", "sampled") if k in reach] + [k for k in keys if k not in ("mean", "sampled")]
    key = next((k for k in order if has_data(k)), order[0])
    summary_key = int(key) if key.isdigit() else key
    acc = reach[key]["action_accuracy"]["episodes"]
    cl = reach[key]["closed_loop_success"]["episodes"]
    max_n = {a: max(cfg.arm_episodes(a)) for a in cfg.arms}
    upto_acc = reach[key]["action_accuracy"]["measured_up_to"]
    upto_cl = reach[key]["closed_loop_success"]["measured_up_to"]

    L = ["## Against the paper", "",
         f"The paper (its metric is action accuracy): with meta-learning {PAPER['meta_success']} at "
         f"{PAPER['meta_episodes']} new episodes, about {PAPER['without_episodes']} without; training from scratch "
         f"slightly ahead beyond 100.", "",
         f"Here ({group_title(summary_key)}), episodes to the baseline "
         f"level: action accuracy " + ", ".join(f"{a} {_needed(acc.get(a), upto_acc[a], max_n[a])}" for a in cfg.arms)
         + "; closed loop " + ", ".join(f"{a} {_needed(cl.get(a), upto_cl[a], max_n[a])}" for a in cfg.arms) + ".", ""]
    why = []
    at = PAPER["meta_episodes"]
    accs = {a: next((s["action_accuracy_mean"] for s in summary if s["camera"] == summary_key
                     and s["arm"] == a and s["episodes"] == at), None) for a in cfg.arms}
    if any(v is not None for v in accs.values()):
        why.append(f"the paper's own number, action accuracy {PAPER['meta_success']} at N = {at} with meta-learning: "
                   f"here " + ", ".join(f"{a} {v:.3f}" for a, v in accs.items() if v is not None) + f" at N = {at}; "
                   f"the level used above is this baseline's own accuracy at its camera "
                   f"({_fmt(reach[key]['action_accuracy']['level'], 3)})")
    if cl.get("maml") is not None and cl.get("finetune") is not None and cl["maml"] < cl["finetune"]:
        why.append(f"MAML's initialisation reaches the closed-loop level at N = {cl['maml']}, fine-tuning the baseline "
                   f"encoder at N = {cl['finetune']}: read it against the resolution below before calling it a gain")
    if "maml" in cl and "finetune" in cl and cl.get("maml") is not None and cl.get("finetune") is not None \
            and cl["maml"] >= cl["finetune"]:
        why.append("fine-tuning the baseline encoder with the same latent-matching loss already needs no more "
                   "episodes than the meta-learned start: the paper's 'without meta-learning' arm retrains the whole "
                   "system (our `scratch`); the meta-learned initialisation earns its keep only against that arm")
    if "scratch" in cl and cl.get("scratch") is None and upto_cl.get("scratch") == max_n.get("scratch"):
        why.append(f"scratch does not reach the baseline level within N <= {max_n['scratch']}: retraining both encoders and the "
                   f"policy from nothing needs more data than the grid holds")
    if history:
        lv = reach[key]["closed_loop_success"]["level"]
        own = next((h["episodes"] for h in history if lv is not None and h.get("closed_loop_success") is not None
                    and h["closed_loop_success"] >= lv - WITHIN - 1e-9), None)
        maml = cl.get("maml")
        if own is not None:
            why.append(f"a proxy for scratch beyond the grid: the baseline run, trained from scratch at its own camera "
                       f"with the same recipe, first came within {round(WITHIN * 100)} points of this level at {own} "
                       f"expert-labelled episodes (its rounds, above; {history[0].get('closed_loop_episodes') or '?'} "
                       f"closed-loop episodes each)"
                       + (f"; MAML's {maml} is {'at most' if 2 * maml <= own else 'more than'} half of that"
                          if maml is not None else ""))
    half = [(r["closed_loop_hi"] - r["closed_loop_lo"]) / 2 for r in rows
            if r["arm"] in ARMS and r.get("closed_loop_hi") is not None]
    if half:
        why.append(f"resolution: one cell's closed loop has a 95% interval of +-{np.median(half):.2f} (Wilson, "
                   f"{cfg.eval_episodes} episodes) and seeds spread as wide (tables below), so arms whose "
                   f"seed-means differ by less than about that at one N are not told apart by this run")
    why.append(f"sizes: the paper's figure is ResNet-18 at width 64 on a GPU with 80-120-episode cells; this run's "
               f"preset uses the encoder in its TrainConfig (width {cfg.train.policy.encoder.width}, "
               f"{cfg.train.image_size} px) and {cfg.seeds} seed(s); its closed-loop metric is stricter than the "
               f"paper's action accuracy (see the README)")
    L += [f"- {w}." for w in why] + [""]
    return L


def _sampled_cameras(cfg, rows) -> list[str]:
    """The adapted cameras of a sampled study: how far each is from the baseline camera, and both baselines'
    zero-shot closed loop there."""
    from mjx_visuomotor import cameras

    zs, rz = zero_shot(rows), zero_shot(rows, "randomized_none")
    L = ["The adapted cameras (differences from the baseline camera):", "",
         "| camera | azimuth | elevation | distance | fovy | zero shot | camera-randomised, zero shot |",
         "|---|---|---|---|---|---|---|"]
    b = cameras.CANONICAL[0]
    for code, cam in cfg.adapted_cameras.items():
        z, r = zs.get(code), rz.get(code)
        L.append(f"| {camera_label(code)} | {cam.azimuth - b.azimuth:+.1f} | {cam.elevation - b.elevation:+.1f}"
                 f" | {cam.distance - b.distance:+.3f} | {cam.fovy - b.fovy:+.1f} | "
                 f"{_fmt(z and z['closed_loop_success'])} | {_fmt(r and r['closed_loop_success'])} |")
    return L + [""]


def _targets(cfg, rows, summary, level) -> list[str]:
    """A sampled study's questions, answered from its numbers: at the smallest N, does MAML come within 5 points
    of the baseline camera and beat fine-tuning, how long does it take, and does camera randomisation beat it?"""
    lv = level.get("closed_loop_success")
    L = ["## At unseen cameras: which arm wins where", ""]
    for key, cams in report_groups(cfg).items():
        stats = {(s["arm"], s["episodes"]): s for s in summary if s["camera"] == key}
        if not stats:
            continue
        n = min(e for _, e in stats)
        at = {a: stats[(a, n)]["closed_loop_success_mean"] for a in cfg.arms if (a, n) in stats}
        L.append(f"{group_title(key)}, N = {n} (closed loop, mean over cameras and seeds): "
                 + ", ".join(f"{a} {_fmt(v)}" for a, v in at.items())
                 + "; zero shot " + _fmt(zero_shot_value(rows, cams, "closed_loop_success"))
                 + (f", camera-randomised zero shot {_fmt(zero_shot_value(rows, cams, 'closed_loop_success', 'randomized_none'))}"
                    if cfg.randomized else "") + f"; baseline camera {_fmt(lv)}.")
        lines = []
        if at.get("maml") is not None and lv is not None:
            lines.append(f"MAML is {'within' if at['maml'] >= lv - WITHIN - 1e-9 else 'not within'} "
                         f"{round(WITHIN * 100)} points of the baseline camera ({_fmt(at['maml'])} against {_fmt(lv)})")
        if at.get("maml") is not None and at.get("finetune") is not None:
            d = at["maml"] - at["finetune"]
            lines.append(f"MAML minus fine-tuning: {d:+.2f} (target: +0.15 or more)")
        best = max(((a, v) for a, v in at.items() if v is not None), key=lambda kv: kv[1], default=None)
        rz = zero_shot_value(rows, cams, "closed_loop_success", "randomized_none")
        if best is not None and rz is not None:
            lines.append(f"the camera-randomised baseline zero shot ({_fmt(rz)}) "
                         f"{'beats' if rz > best[1] else 'does not beat'} the best adaptation arm ({best[0]}, "
                         f"{_fmt(best[1])})")
        compute = [r["compute_s"] for r in rows if r["arm"] == "maml" and r["episodes"] == n and r["camera"] in cams
                   and r.get("compute_s") is not None]
        data = [r["data_s"] for r in rows if r["episodes"] == n and r["camera"] in cams and r.get("data_s") is not None
                and r.get("data_reused") is False]
        if compute:
            lines.append(f"MAML's adaptation: median {np.median(compute):.2f} s of compute (compile apart)"
                         + (f"; collecting and rendering the {n} episode(s) (once per camera and seed, shared by the "
                            f"arms): median {np.median(data):.1f} s" if data else ""))
        L += [f"- {x}." for x in lines] + [""]
    return L


def _steps_section(cfg, steps) -> list[str]:
    """Success against adaptation steps (steps.csv, steps.png)."""
    L = [f"## Success against adaptation steps (N = {cfg.steps_episodes})", "",
         "| cameras | arm | steps | cells | closed loop | action accuracy |", "|---|---|---|---|---|---|"]
    for key, cams in report_groups(cfg).items():
        by: dict[tuple, list[dict]] = {}
        for r in steps:
            if r["camera"] in cams:
                by.setdefault((r["arm"], r["steps"]), []).append(r)
        for (arm, k), rs in sorted(by.items(), key=lambda kv: (ARMS.index(kv[0][0]), kv[0][1])):
            L.append(f"| {key} | {arm} | {k} | {len(rs)} | {_fmt(_mean([r['closed_loop_success'] for r in rs]))} | "
                     f"{_fmt(_mean([r['action_accuracy'] for r in rs]), 3)} |")
    return L + ["", "![success against adaptation steps](steps.png)", ""]
