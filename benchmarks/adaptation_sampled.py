"""Adaptation at cameras no training run has seen: every arm, against new episodes and against adaptation steps.

    uv run python benchmarks/adaptation_sampled.py --meta runs/meta-cpu-distribution
        [--randomized-meta runs/meta-cpu-randomized-distribution | --randomized-baseline runs/cpu-randomized]
        [--arms ARM ...] [--n-cameras 8] [--outside 2] [--canonical 1 2] [--seeds 3] [--episodes 1 5]
        [--steps-grid 10 50 200] [--steps-episodes 5] [--eval-episodes 50] [--out PATH]

The same arms on finished runs that `mjxv reproduce --preset unseen` measures in one study run folder (its plan,
its row schema); this script scores arms of runs made apart, and wrote the files behind README's table at unseen
cameras and the MAML ablations.

Cameras: `--n-cameras` drawn from the meta run's test stream (`MetaTrainConfig.test_distribution`: the sampling box
around the baseline camera, a seed no training stage draws from), `--outside` from the shell just outside that box
(`CameraDistribution(outside=1.25)`: extrapolation), and the `--canonical` views. At each camera: the baseline
unchanged (zero shot), and for each seed and N new episodes (shared by every arm of that seed and N):
  maml          the meta run's own inner loop from its meta-learned initialisation (its K steps and rates);
  maml_adam     clipped Adam from the meta-learned initialisation (with --maml-adam), at each --steps-grid count;
  finetune      clipped Adam from the baseline encoder at each --steps-grid count (one run, snapshots);
  finetune_k    the meta run's inner loop (K steps, its rates) from the baseline encoder: what MAML's start adds;
  scratch       perception and policy retrained from nothing at the camera on the N episodes (BC + DAgger,
                `adaptation.scratch`: the study's scratch arm, the paper's "without meta-learning"); minutes a
                cell, so only when --arms names it;
  randomized-*  with --randomized-meta: the camera-randomised baseline zero shot, fine-tuned (Adam), and MAML from
                it (its own meta run); with --randomized-baseline (a train-baseline run, no meta run): the first two.
`--arms` keeps only the arms named (default: every arm the runs given allow, scratch apart), so a second file can
add arms at the same cameras without measuring the others again; `--plot-only JSON` redraws a finished file's PNG,
and with `--with JSON ...` draws other files' arms at the same cameras beside it (e.g. scratch beside the others).
Every row gives both metrics with their intervals, the new episodes' collection + rendering time (data_s), the
targets' time, the adaptation compute (compile apart) and the compile. Writes JSON and a PNG (success against N,
against adaptation steps, and the zero-shot floor against how far each camera is from the baseline).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from _common import command_line, machine, print_table, write_result  # noqa: E402
from tables import (LINK, RESULTS, SHOWN, ci, fn, fx, machine_short, mmm, opening, read_result,  # noqa: E402
                    run_name, slug, table)

from mjx_visuomotor.app.study.arms import WITHIN  # noqa: E402
from mjx_visuomotor.sysinfo import repo_relative  # noqa: E402
ZERO_SHOT = {"none": "zero shot", "randomized_none": "camera-randomised, zero shot"}
METRICS = ("closed_loop_success", "closed_loop_ci95", "action_accuracy", "action_accuracy_ci95", "on_policy_accuracy")
ARMS = ("none", "maml", "finetune", "finetune_k", "maml_adam", "randomized_none", "randomized_finetune",
        "randomized_maml", "scratch")
TIMES = ("data_s", "targets_s", "compute_s", "compile_s", "fit_s", "adaptation_s", "eval_s")


def camera_set(m, args) -> list[tuple[str, int, object]]:
    """(kind, index, CameraConfig) of every camera measured."""
    from mjx_visuomotor import cameras

    base_cam = m.baseline.camera
    test = m.config.test_distribution(base_cam)
    shell = cameras.CameraDistribution(base_cam, test.ranges, test.seed, outside=1.25)
    out = [("sampled", i, c) for i, c in enumerate(test.cameras(range(args.n_cameras)))]
    out += [("outside", i, c) for i, c in enumerate(shell.cameras(range(args.outside)))]
    out += [("canonical", k, cameras.CANONICAL[k]) for k in args.canonical]
    return out


def row_of(kind: str, index: int, cam, arm: str, seed: int, n: int, r: dict, steps: int | None = None) -> dict:
    from mjx_visuomotor import cameras

    d = cam.as_array() - cameras.BASELINE.as_array()
    return {"kind": kind, "index": index, "camera": cam.to_dict(), "d_azimuth": round(float(d[4]), 2),
            "d_elevation": round(float(d[5]), 2), "d_distance": round(float(d[3]), 3), "arm": arm, "seed": seed,
            "episodes": n, "steps": r.get("steps") if steps is None else steps, **{k: r.get(k) for k in METRICS},
            **{k: r.get(k) for k in TIMES}}


def measure(args) -> dict:
    import tempfile

    from mjx_visuomotor.app import adaptation, meta_train
    from mjx_visuomotor.learn import adapt

    m = meta_train.load(args.meta)
    rm = meta_train.load(args.randomized_meta) if args.randomized_meta else None
    rbase = rm.baseline if rm is not None else (
        meta_train.load_baseline(args.randomized_baseline) if args.randomized_baseline else None)
    want = set(args.arms) if args.arms else None

    def wanted(label: str) -> bool:
        return label in want if want is not None else label != "scratch"

    base = m.baseline
    loss = {"normalize": m.config.meta.normalize, "action_weight": m.config.meta.action_weight}
    common = dict(eval_episodes=args.eval_episodes, lr=args.lr, render_workers=args.workers, **loss)
    rows: list[dict] = []
    level = adaptation.adapt(base, base.camera, adapt.AdaptConfig(episodes=0, **common), arm="none")
    rlevel = adaptation.adapt(rbase, base.camera, adapt.AdaptConfig(episodes=0, **common), arm="none") \
        if rbase is not None and wanted("randomized_none") else None
    work = pathlib.Path(tempfile.mkdtemp(prefix="adaptation-sampled-"))
    top = max(args.steps_grid)
    for kind, i, cam in camera_set(m, args):
        print(f"camera {kind} {i}: {cam}", flush=True)
        if wanted("none"):
            zs = adaptation.adapt(base, cam, adapt.AdaptConfig(episodes=0, **common), arm="none")
            rows.append(row_of(kind, i, cam, "none", 0, 0, zs))
        if rbase is not None and wanted("randomized_none"):
            rows.append(row_of(kind, i, cam, "randomized_none", 0, 0,
                               adaptation.adapt(rbase, cam, adapt.AdaptConfig(episodes=0, **common), arm="none")))
        for seed in range(args.seeds):
            for n in args.episodes:
                shared = work / f"{kind}{i}-s{seed}-n{n}.hdf5"
                sweep = n == args.steps_episodes
                inner = adapt.AdaptConfig(episodes=n, seed=seed, rule="inner", **common)
                adam = adapt.AdaptConfig(episodes=n, seed=seed, rule="adam", steps=top, **common,
                                         snapshots=tuple(k for k in args.steps_grid if k < top) if sweep else ())
                runs = [("maml", base, m, "maml", inner), ("finetune", base, m, "finetune", adam)]
                if sweep:
                    runs.append(("finetune_k", base, m, "finetune", inner))
                    if args.maml_adam or (want is not None and "maml_adam" in want):
                        runs.append(("maml_adam", base, m, "maml", adam))
                if rbase is not None:
                    runs.append(("randomized_finetune", rbase, rm, "finetune", adam))
                if rm is not None:
                    runs.append(("randomized_maml", rbase, rm, "maml", inner))
                if wanted("scratch"):
                    with tempfile.TemporaryDirectory(prefix="scratch-") as tmp:
                        r = adaptation.scratch(base, cam, n, seed, pathlib.Path(tmp) / "run",
                                               eval_episodes=args.eval_episodes, render_workers=args.workers)
                    rows.append(row_of(kind, i, cam, "scratch", seed, n, r))
                    print(f"  {'scratch':>20} seed {seed} N={n}: closed loop {r['closed_loop_success']:.2f}, "
                          f"fit {r['fit_s']:.1f} s", flush=True)
                for label, start, run, arm, cfg in [x for x in runs if wanted(x[0])]:
                    r = adaptation.adapt(start, cam, cfg, arm=arm, meta_params=run.meta_params if run else None,
                                         data_path=shared)
                    rows.append(row_of(kind, i, cam, label, seed, n, r))
                    for snap in r.get("snapshots", []):  # compute: the snapshot's share of the run's steps
                        share = {"compute_s": round(r["compute_s"] * snap["steps"] / r["steps"], 3)} \
                            if r.get("compute_s") is not None and r.get("steps") else {}
                        rows.append(row_of(kind, i, cam, label, seed, n, {**r, **snap, **share}, steps=snap["steps"]))
                    print(f"  {label:>20} seed {seed} N={n} steps {r.get('steps')}: closed loop "
                          f"{r['closed_loop_success']:.2f}, compute {r.get('compute_s') or 0:.2f} s, data "
                          f"{r.get('data_s') or 0:.1f} s", flush=True)
    shutil.rmtree(work, ignore_errors=True)  # the episodes the arms shared: scored, so not kept
    rinfo = {"randomized_baseline_run": repo_relative(args.randomized_baseline or rbase.checkpoint) if rbase else None,
             "randomized_baseline_camera": rlevel["closed_loop_success"] if rlevel else None,
             "randomized_baseline_camera_ci95": rlevel["closed_loop_ci95"] if rlevel else None}
    return {"machine": machine(), "meta_run": repo_relative(args.meta), "meta_checkpoint": repo_relative(m.checkpoint),
            "randomized_meta_run": repo_relative(args.randomized_meta) if args.randomized_meta else None, **rinfo,
            "meta_config": m.config.to_dict(), "baseline_camera": level["closed_loop_success"],
            "baseline_camera_ci95": level["closed_loop_ci95"], "within": WITHIN, "rows": rows,
            "argv": command_line(), "args": {k: (repo_relative(v) if isinstance(v, pathlib.Path) else v)
                                           for k, v in vars(args).items()}}


def merge_rows(rows: list[dict], more: list[dict]) -> list[dict]:
    """The rows of `more` at cameras `rows` has, for arms `rows` does not have (for drawing files side by side)."""
    import json

    cams = {json.dumps(r["camera"], sort_keys=True) for r in rows}
    arms = {r["arm"] for r in rows}
    return [r for r in more if r["arm"] not in arms and json.dumps(r["camera"], sort_keys=True) in cams]


def summarise(payload: dict) -> list[dict]:
    """Mean [min, max] over cameras and seeds of closed-loop success per (kind, arm, N, steps)."""

    groups: dict[tuple, list[float]] = {}
    for r in payload["rows"]:
        key = (r["kind"], r["arm"], r["episodes"], r["steps"])
        groups.setdefault(key, []).append(r["closed_loop_success"])
    out = []
    for (kind, arm, n, steps), v in sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        out.append({"kind": kind, "arm": arm, "episodes": n, "steps": steps, "cells": len(v),
                    "closed_loop_mean": round(float(np.mean(v)), 4), "min": round(float(np.min(v)), 4),
                    "max": round(float(np.max(v)), 4)})
    return out


def plot(payload: dict, path: pathlib.Path) -> None:
    from matplotlib.figure import Figure

    from mjx_visuomotor.learn import curve

    rows = [r for r in payload["rows"] if r["kind"] == "sampled"]
    fig = Figure(figsize=(15, 4.2))
    ax_n, ax_k, ax_z = fig.subplots(1, 3)
    level = payload["baseline_camera"]
    colors = {"maml": "tab:green", "finetune": "tab:blue", "finetune_k": "tab:cyan", "maml_adam": "tab:olive",
              "randomized_finetune": "tab:purple", "randomized_maml": "tab:red", "scratch": "tab:brown"}
    main_steps = {}
    for r in rows:
        if r["arm"] in ("maml", "randomized_maml", "finetune_k"):
            main_steps[r["arm"]] = r["steps"]
    per_camera = len({r["episodes"] for r in rows if r["episodes"]}) < 2  # one N: success per camera instead
    for arm, color in colors.items():
        pts = {}
        top = max((x["steps"] for x in rows if x["arm"] == arm and x["steps"] is not None), default=None)
        for r in rows:
            if r["arm"] == arm and r["steps"] == top:
                key = abs(r["d_azimuth"]) if per_camera else r["episodes"]
                pts.setdefault(key, []).append(r["closed_loop_success"])
        if pts and per_camera:
            x = sorted(pts)
            mean = np.array([np.mean(pts[k]) for k in x])
            err = [mean - [min(pts[k]) for k in x], [max(pts[k]) for k in x] - mean]
            ax_n.errorbar(x, mean, yerr=err, marker="o", ls="-", color=color, capsize=2, label=f"{arm}, {top} steps")
        elif pts:
            n = sorted(pts)
            ax_n.plot(n, [np.mean(pts[k]) for k in n], marker="o", color=color, label=arm)
            ax_n.fill_between(n, [min(pts[k]) for k in n], [max(pts[k]) for k in n], color=color, alpha=0.12)
        k_pts = {}
        for r in rows:
            if r["arm"] == arm and r["episodes"] == payload["args"]["steps_episodes"] and r["steps"]:
                k_pts.setdefault(r["steps"], []).append(r["closed_loop_success"])
        if k_pts:
            ks = sorted(k_pts)
            ax_k.plot(ks, [np.mean(k_pts[k]) for k in ks], marker="o", color=color, label=arm)
    for ax in (ax_n, ax_k):
        ax.axhspan(level - WITHIN, level, color="0.85")
        ax.axhline(level, color="k", lw=1, label="baseline camera")
        for arm, color in (("none", "0.4"), ("randomized_none", "tab:purple")):
            zs = [r["closed_loop_success"] for r in rows if r["arm"] == arm]
            if zs and not (per_camera and ax is ax_n):
                ax.axhline(float(np.mean(zs)), color=color, ls=":", label=f"{ZERO_SHOT[arm]} (mean)")
        ax.set(ylim=(0, 1.02), ylabel="closed-loop success (mean over cameras, seeds)")
        ax.grid(alpha=0.3)
    if per_camera:
        for arm, color in (("none", "0.3"), ("randomized_none", "tab:purple")):
            zs = sorted((abs(r["d_azimuth"]), r["closed_loop_success"]) for r in rows if r["arm"] == arm)
            if zs:
                ax_n.plot(*zip(*zs), marker="x", ls="--", color=color, label=ZERO_SHOT[arm])
        ax_n.set(xlabel="camera: |azimuth - baseline's| (deg)", ylabel="closed-loop success (mean [min, max] over "
                 "seeds)", title=f"per camera (N = {payload['args']['steps_episodes']})")
    else:
        ns = sorted({r["episodes"] for r in rows if r["episodes"]})
        ax_n.set(xscale="log", xlabel="new episodes N", title="against new episodes")
        ax_n.set_xticks(ns, [str(k) for k in ns])
        ax_n.minorticks_off()
    ax_k.set(xscale="log", xlabel="adaptation steps", title=f"against steps (N = {payload['args']['steps_episodes']})")
    ax_n.legend(fontsize=7)
    if ax_k.get_legend_handles_labels()[0]:
        ax_k.legend(fontsize=7)
    for arm, color, marker in (("none", "0.3", "o"), ("randomized_none", "tab:purple", "s")):
        pts = [(abs(r["d_azimuth"]), r["closed_loop_success"]) for r in payload["rows"] if r["arm"] == arm]
        if pts:
            x, y = zip(*pts)
            ax_z.scatter(x, y, color=color, marker=marker, label=ZERO_SHOT[arm])
    ax_z.set(xlabel="|azimuth - baseline's| (deg)", ylabel="closed-loop success", ylim=(0, 1.02),
             title="zero shot at every camera (sampled, outside, canonical)")
    ax_z.grid(alpha=0.3)
    if ax_z.get_legend_handles_labels()[0]:
        ax_z.legend(fontsize=7)
    curve.save_png(fig, path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--meta", type=pathlib.Path, default=None,
                   help="a meta-train run (its baseline is adapted); required unless --plot-only")
    p.add_argument("--with", dest="with_files", type=pathlib.Path, nargs="+", default=[], metavar="JSON",
                   help="with --plot-only: also draw these result files' arms at the same cameras (arms the main "
                        "file has are kept from it)")
    p.add_argument("--plot-only", type=pathlib.Path, default=None, metavar="JSON",
                   help="redraw the PNG beside a finished result file; measure nothing")
    p.add_argument("--randomized-meta", type=pathlib.Path, default=None,
                   help="a meta-train run on the camera-randomised baseline (its arms and its zero shot)")
    p.add_argument("--randomized-baseline", type=pathlib.Path, default=None,
                   help="a camera-randomised train-baseline run (its zero shot and fine-tuning; no meta run needed)")
    p.add_argument("--arms", nargs="+", default=None, choices=ARMS, help="only these arms (default: all allowed)")
    p.add_argument("--n-cameras", type=int, default=8, help="unseen cameras from the meta run's test stream")
    p.add_argument("--outside", type=int, default=2, help="cameras from the shell just outside the sampling box")
    p.add_argument("--canonical", type=int, nargs="*", default=[1, 2], help="canonical camera indices")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--episodes", type=int, nargs="+", default=[1, 5])
    p.add_argument("--steps-grid", type=int, nargs="+", default=[10, 50, 200], help="Adam step counts")
    p.add_argument("--steps-episodes", type=int, default=5, help="N at which the steps sweep runs")
    p.add_argument("--maml-adam", action="store_true", help="also Adam from the meta-learned start")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--workers", default="auto")
    p.add_argument("--out", type=pathlib.Path, default=None,
                   help="JSON path (default: results/adaptation_sampled.json; the PNG beside it)")
    args = p.parse_args(argv)
    if args.plot_only is not None:  # the figure again from a finished file, nothing measured
        import json

        try:
            payload = json.loads(args.plot_only.read_text())
            payload["rows"], payload["baseline_camera"], payload["args"]["steps_episodes"]  # noqa: B018
        except (OSError, ValueError, KeyError, TypeError) as e:
            p.error(f"--plot-only {args.plot_only}: not a result file of this benchmark ({type(e).__name__}: {e})")
        for other in args.with_files:
            try:
                more = json.loads(other.read_text())["rows"]
            except (OSError, ValueError, KeyError, TypeError) as e:
                p.error(f"--with {other}: not a result file of this benchmark ({type(e).__name__}: {e})")
            payload["rows"] += merge_rows(payload["rows"], more)
        plot(payload, args.plot_only.with_suffix(".png"))
        print(f"wrote {args.plot_only.with_suffix('.png')}")
        return 0
    if args.with_files:
        p.error("--with applies only with --plot-only")
    if args.meta is None:
        p.error("the following arguments are required: --meta")
    if args.randomized_meta and args.randomized_baseline:
        p.error("--randomized-meta already names its baseline: give it or --randomized-baseline, not both")
    need = {a for a in args.arms or () if a.startswith("randomized")}
    if need and not (args.randomized_meta or args.randomized_baseline):
        p.error(f"--arms {' '.join(sorted(need))} needs --randomized-baseline or --randomized-meta")
    if "randomized_maml" in need and not args.randomized_meta:
        p.error("--arms randomized_maml needs --randomized-meta (a meta run on the camera-randomised baseline)")
    for flag in ("meta", "randomized_meta", "randomized_baseline"):
        path = getattr(args, flag)
        if path is not None and not path.exists():
            p.error(f"--{flag.replace('_', '-')} {path}: no such run folder")
    if args.workers != "auto":
        args.workers = int(args.workers)
    import mjx_visuomotor  # noqa: F401

    payload = measure(args)
    payload["summary"] = summarise(payload)
    print_table(payload["summary"], ["kind", "arm", "episodes", "steps", "cells", "closed_loop_mean", "min", "max"])
    print(f"baseline camera closed loop {payload['baseline_camera']}")
    png = write_result("adaptation_sampled", payload, args.out)
    plot(payload, png)
    print(f"wrote {png}")
    return 0


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
MAIN = "adaptation_sampled_protocol"  # the file of README's table at unseen cameras before a study is published
EXTRA = {  # more arms at the same cameras and seeds, merged into that table (file -> arm renames)
    "adaptation_sampled_randomized": {},
    "adaptation_sampled_scratch": {},
}  # the MAML ablations' files have their own table (maml_ablations.py)
HEADLINE_TITLE = "Every arm at unseen cameras on wide_hand, merged from the benchmark files"
HEADLINE_ANCHOR = "docs/results/unseen-cameras.md#" + slug(HEADLINE_TITLE)


DOC_LABELS = {  # this script's arms as its docs tables name them (its files predate the study's LABELS)
    "none": "none (zero shot)", "maml": "MAML (its inner loop)", "finetune": "fine-tune (Adam)",
    "finetune_k": "baseline encoder + MAML's inner loop", "maml_adam": "MAML start + Adam",
    "randomized_none": "camera-randomised, zero shot", "randomized_finetune": "camera-randomised + Adam",
    "randomized_maml": "camera-randomised + MAML", "scratch": "scratch: BC + DAgger on the N episodes"}


FILES = {  # adaptation_sampled.py's result files -> their section titles
    MAIN: "Adaptation at unseen sampled cameras: 8 cameras x 3 seeds",
    "adaptation_sampled_randomized": "The camera-randomised baseline at the same unseen cameras",
    "adaptation_sampled_meta1000": "Ablation: MAML after 1000 meta-steps at the same unseen cameras",
    "adaptation_sampled_rates": "Ablation: inner rates learned at their own Adam rate",
    "adaptation_sampled_scratch": "Scratch at the same unseen cameras: the paper's arm without meta-learning",
    "adaptation_sampled_k3": "Ablation: K = 3 inner steps at the same unseen cameras",
    "adaptation_sampled_k1_lr333": "Ablation: K = 1 at inner rate 3.33",
    "adaptation_sampled_k3_300": "Ablation: K = 3 after 300 meta-steps",
    "adaptation_sampled_k3_fo": "Ablation: first-order MAML, K = 3",
    "adaptation_sampled_normalize": "Ablation: feature errors normalised per dimension",
    "adaptation_sampled_cameras5": "Ablation: 5 fixed meta-training cameras instead of fresh ones",
    "adaptation_sampled_outside": "Extrapolation: cameras just outside the sampling box",
    "adaptation_sampled": "A pilot at 4 unseen sampled cameras, seed 0",
    "adaptation_sampled_maml_adam": "Adam from the meta-learned start at unseen sampled cameras",
}


PLOT_WITH = {  # sampled files whose PNG also draws other files' arms (adaptation_sampled.py --plot-only --with)
    "adaptation_sampled_scratch": ("adaptation_sampled_protocol", "adaptation_sampled_randomized"),
}


def doc_file_section(results: pathlib.Path, name: str, title: str) -> list[str] | None:
    """Per (camera kind, arm, steps), mean [min, max] over cameras and seeds, with the time split; then closed
    loop per camera."""
    d = read_result(results, f"{name}.json")
    if d is None:
        return None
    rows = d.get("rows", [])
    args = d.get("args") or {}
    cmd = "uv run python benchmarks/adaptation_sampled.py " + " ".join(_argv(d))
    L = opening(f"## {title}", [f"{name}.json", f"{name}.png"], cmd.strip(), d.get("machine"))
    seeds = sorted({r["seed"] for r in rows if r["arm"] != "none"})
    L += ["", f"Meta-training run `{run_name(d.get('meta_run'))}` (over the camera box); cameras: "
          f"{args.get('n_cameras', '?')} drawn from its test stream (sampled), {args.get('outside', 0)} outside the "
          f"box, canonical {args.get('canonical') or []}; seeds {seeds}; {args.get('eval_episodes', '?')} closed-loop "
          f"episodes a cell. Baseline camera's closed loop {ci(d.get('baseline_camera'), d.get('baseline_camera_ci95'))}"
          f". Compute: the adaptation steps alone (compile apart; at a snapshot of a longer run, its share of the run's "
          f"steps); data: collecting and rendering the new episodes (by the first arm at a camera, N and seed; the "
          f"others reuse them). Mean [min, max] over cameras and seeds.", ""]
    if (results / f"{name}.png").is_file():
        if name in PLOT_WITH:
            L += [f"The figure draws this file's arms beside those of {', '.join(f'`{w}.json`' for w in PLOT_WITH[name])}"
                  f" at the same cameras: `uv run python benchmarks/adaptation_sampled.py --plot-only "
                  f"{SHOWN}/{name}.json --with {' '.join(f'{SHOWN}/{w}.json' for w in PLOT_WITH[name])}`.", ""]
        L += [f"![{title}]({LINK}/{name}.png)", ""]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["kind"], r["arm"], r["episodes"], r["steps"] or 0), []).append(r)
    order = {k: i for i, k in enumerate(DOC_LABELS)}
    out = []
    for (kind, arm, n, steps), g in sorted(groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 99),
                                                                            kv[0][2], kv[0][3])):
        def stat(key, digits=2):
            v = [r[key] for r in g if r.get(key) is not None]
            return mmm(float(np.mean(v)), min(v), max(v), digits) if v else "-"

        def med(key):
            v = [r[key] for r in g if r.get(key) is not None]
            return fn(float(np.median(v))) if v else "-"
        out.append([kind, DOC_LABELS.get(arm, arm), n, steps, len(g), stat("closed_loop_success"),
                    stat("action_accuracy", 3), stat("on_policy_accuracy", 3), med("compute_s"), med("data_s")])
    L += [table(["cameras", "arm", "N", "steps", "cells", "closed loop", "action accuracy", "on-policy accuracy",
                 "compute s (median)", "data s (median)"], out), ""]
    cams = list(dict.fromkeys((r["kind"], r["index"]) for r in rows))
    cols = sorted(dict.fromkeys((r["arm"], r["steps"] or 0) for r in rows), key=lambda c: (order.get(c[0], 99), c[1]))
    by = {}
    for r in rows:
        by.setdefault((r["kind"], r["index"], r["arm"], r["steps"] or 0), []).append(r["closed_loop_success"])
    first = {(r["kind"], r["index"]): r for r in rows}
    L += ["### Closed loop per camera", "", "Camera offsets from the baseline camera (azimuth, elevation in degrees; "
          "distance in m); a cell with several seeds gives their mean.", ""]
    L += [table(["camera", "d azimuth", "d elevation", "d distance"]
                + [f"{DOC_LABELS.get(a, a)}" + (f", {k} steps" if k else "") for a, k in cols],
                [[f"{kind} {i}", fn(first[(kind, i)].get("d_azimuth")), fn(first[(kind, i)].get("d_elevation")),
                  fn(first[(kind, i)].get("d_distance"))]
                 + [fx(float(np.mean(by[(kind, i, a, k)]))) if (kind, i, a, k) in by else "-" for a, k in cols]
                 for kind, i in cams]), ""]
    return L


def headline_table(results_dir=RESULTS, short: bool = False) -> list[str] | None:
    """The table at unseen cameras: per arm and adaptation step count at N = the steps sweep's N, closed loop
    mean [min, max] over the protocol run's sampled cameras and seeds, how many cells come within WITHIN of the
    baseline camera, and the time split; arms from EXTRA files at the same cameras are added. short:
    README's caption (three lines; the sources and commands are in docs/results.md's section)."""
    results = pathlib.Path(results_dir)
    d = read_result(results, f"{MAIN}.json")
    if d is None:
        return None
    n = (d.get("args") or {}).get("steps_episodes")
    cams = {json.dumps(r["camera"], sort_keys=True) for r in d["rows"] if r["kind"] == "sampled"}
    rows = [{**r, "file": MAIN} for r in d["rows"] if r["kind"] == "sampled"]
    extra = []
    for name, rename in EXTRA.items():
        e = read_result(results, f"{name}.json")
        if e is None:
            continue
        got = [{**r, "arm": rename.get(r["arm"], r["arm"]), "file": name} for r in e["rows"]
               if r["kind"] == "sampled" and json.dumps(r["camera"], sort_keys=True) in cams]
        have = {r["arm"] for r in rows}
        rows += [r for r in got if r["arm"] not in have]
        extra.append((name, e))
    level = d["baseline_camera"]
    # every arm of a (camera, seed, N) adapts on the same new episodes, collected and rendered once: that cost is
    # each arm's data time
    collect: dict[tuple, float] = {}
    for r in rows:
        key = (r["file"], r["kind"], r["index"], r["seed"], r["episodes"])
        collect[key] = max(collect.get(key, 0.0), r.get("data_s") or 0.0)
    groups: dict[tuple, list[dict]] = {}
    for r in rows:  # the adaptation arms at the steps sweep's N; scratch at every N it was measured at
        if r["episodes"] in (0, n) or r["arm"] == "scratch":
            groups.setdefault((r["arm"], r["episodes"], r["steps"] or 0), []).append(r)
    order = {k: i for i, k in enumerate(DOC_LABELS)}
    out = []
    for (arm, n_arm, steps), g in sorted(groups.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][1:])):
        v = [r["closed_loop_success"] for r in g]
        near = sum(x >= level - WITHIN for x in v)
        acc = [r["action_accuracy"] for r in g if r.get("action_accuracy") is not None]
        comp = [r["compute_s"] for r in g if r.get("compute_s") is not None]
        data = [collect[(r["file"], r["kind"], r["index"], r["seed"], r["episodes"])] for r in g
                if r.get("compute_s") is not None]
        total = [c + x for c, x in zip(comp, data)]
        if arm == "scratch":  # its collection, rendering and training, in one
            comp = total = [r["fit_s"] for r in g if r.get("fit_s") is not None]
        out.append([DOC_LABELS.get(arm, arm), n_arm, steps if arm != "scratch" else "-",
                    mmm(float(np.mean(v)), min(v), max(v)), f"{near}/{len(v)}",
                    fx(float(np.mean(acc)), 3) if acc else "-",
                    *[fn(float(np.median(x))) if x else "-" for x in (comp, data)],
                    fn(float(max(total))) if total else "-"])
    seeds = sorted({r["seed"] for r in rows if not r["arm"].endswith("none")})
    cmd = "uv run python benchmarks/adaptation_sampled.py " + " ".join(_argv(d))
    head = table(["arm", "new episodes N", "adaptation steps", "closed loop", f"cells within {WITHIN:.2f} of the "
                  "baseline camera", "action accuracy (paper's metric, mean)", "compute s (median)",
                  "data s (median)", "compute + data s (max)"], out)
    if short:
        return [f"Closed-loop success at {len(cams)} unseen cameras of the sampling box x seeds "
                f"{', '.join(map(str, seeds))}, N = {n} new episodes, {(d.get('args') or {}).get('eval_episodes')} "
                f"episodes a cell: mean [min, max] over cells; the baseline camera scores {fx(level)}. Measured in "
                f"pieces on {machine_short(d.get('machine'))}; sources, commands and the meta-training: "
                f"[docs/results.md]({HEADLINE_ANCHOR}).", "", head]
    rl = "".join(f" The camera-randomised baseline scores "
                 f"{ci(e['randomized_baseline_camera'], e.get('randomized_baseline_camera_ci95'))} there."
                 for _, e in extra if e.get("randomized_baseline_camera") is not None)
    return [f"Closed-loop success at {len(cams)} unseen cameras drawn from the sampling box (a seed no training stage "
            f"uses), seeds {', '.join(map(str, seeds))}, {(d.get('args') or {}).get('eval_episodes')} episodes a cell; "
            f"mean [min, max] over cameras x seeds. The baseline camera: "
            f"{ci(level, d.get('baseline_camera_ci95'))}.{rl} {_meta_text(d.get('meta_config') or {})} Compute: the "
            f"adaptation steps (compile apart); data: collecting and rendering the N new episodes, which every arm "
            f"of a camera and seed shares; scratch's compute is its collection, rendering and training (the first "
            f"cell compiles). Source: `{SHOWN}/{MAIN}.json`, from `{cmd}`"
            + "".join(f"; `{SHOWN}/{name}.json`, from `uv run python benchmarks/adaptation_sampled.py "
                      f"{' '.join(_argv(e))}`" for name, e in extra)
            + f"; on {machine_short(d.get('machine'))}.", "", head]


def _argv(d: dict) -> list[str]:
    """A sampled-camera file's command-line flags, for benchmarks/adaptation_sampled.py (files written before
    it was its own script recorded the old `--cameras sampled` switch of adaptation_speed.py first)."""
    argv = list(d.get("argv", []))
    return argv[2:] if argv[:2] == ["--cameras", "sampled"] else argv


def doc_headline(results: pathlib.Path) -> list[str] | None:
    """The wide_hand table at unseen cameras (README's headline before the narrow_hand study was published) with
    its whole caption (sources, commands, the meta-training, the time split)."""
    t = headline_table(results)
    return None if t is None else [f"## {HEADLINE_TITLE}", "", *t, ""]


def _meta_text(mc: dict) -> str:
    """One sentence on how the meta run behind a sampled-camera file was meta-trained."""
    m = mc.get("meta") or {}
    if not m:
        return ""
    return (f"MAML meta-trained over the box ({mc.get('protocol')} protocol): {m.get('meta_steps')} meta-steps x "
            f"{m.get('meta_batch')} fresh cameras, K = {m.get('inner_steps')} inner step"
            f"{'s' if m.get('inner_steps') != 1 else ''}, {'first' if m.get('first_order') else 'second'} order"
            f"{_rates_text(m)}.")


def _rates_text(m: dict) -> str:
    """How a meta run's inner rates were set: fixed, or learned at the shared or their own outer Adam rate."""
    if not m.get("learn_inner_lr"):
        return ""
    own = m.get("rates_lr")
    return (f", inner rates learned at their own outer Adam rate {own:g}" if own is not None else
            f", inner rates learned at the shared outer Adam rate {m.get('outer_lr', 1e-3):g}")


if __name__ == "__main__":
    sys.exit(main())
