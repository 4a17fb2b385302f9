"""The published study run folders in benchmarks/results/: `publish` copies a finished `mjxv reproduce` run folder's
result files there, and this module formats their docs sections and README's blocks.

    reproduce_unseen/   `mjxv reproduce --preset unseen`: README's headline table (`study_headline`)
    reproduce_unseen_*/ the same command run again, on another machine: beside the headline (`realisation_section`)
    reproduce_quick/    `mjxv reproduce --preset quick`, the main job: README's quick table (`quick_table`)
    reproduce_cpu/      `mjxv reproduce --preset cpu`, the paper's canonical protocol (`cpu_section`)

The tables of a study come from the study's own report module (`app.study.report`: the headline rows, the
"reaches the baseline level" rule), so README, docs and the run's report.md say the same.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
from tables import (LINK, RESULTS, SHOWN, ci, csv_rows, fn, fx, listed, machine_short, mmm, opening, read_result,
                    table, wrap)

from mjx_visuomotor import observation
from mjx_visuomotor.app.study import arms, report
from mjx_visuomotor.app.study.arms import SHORT_LABELS, WITHIN

QUICK_CMD = "uv run mjxv reproduce --preset quick"
STUDY_CMD = "uv run mjxv reproduce --preset cpu"
UNSEEN_CMD = "uv run mjxv reproduce --preset unseen"  # the headline's one command (a test holds its config to it)
STUDY_TITLE = "The headline study on narrow_hand: every arm at unseen cameras, from one run folder"
METRIC_NAMES = {"closed_loop_success": "closed loop", "action_accuracy": "action accuracy",
                "on_policy_accuracy": "on-policy accuracy"}


def control_gloss(controls, what: str = "") -> str:
    """The caption's sentence per view control (its row prefix, "external_0_shuffled"): what replaced the images."""
    return "".join(f" {observation.control_label(c).capitalize()}: {what}" + (
        f"another episode's {c.split('_')[0]} images." if c.endswith("shuffled") else
        f"{c.split('_')[0]} images black.") for c in controls)


# --- the cpu study (reproduce_cpu/) -------------------------------------------------------------------------
class CpuStudy:
    """The cpu study's files, read once."""

    def __init__(self, results: pathlib.Path):
        d = results / "reproduce_cpu"
        self.dir = d
        self.summary = csv_rows(d / "summary.csv")
        self.results = csv_rows(d / "results.csv")
        self.results_json = read_result(d, "results.json") or []
        self.earlier = csv_rows(d / "earlier_run_with_n5.csv")
        self.config = read_result(d, "config.json") or {}
        self.study = self.config.get("reproduce", {})
        self.machine = self.config.get("machine")
        self.report = (d / "report.md").read_text() if (d / "report.md").is_file() else None
        arms = {s["arm"] for s in self.summary}
        order = self.study.get("arms", [])
        self.arms = [a for a in order if a in arms] + sorted(arms - set(order))
        self.ns = sorted({s["episodes"] for s in self.summary})
        cams = {s["camera"] for s in self.summary}
        self.cameras = sorted(c for c in cams if c != "mean") + (["mean"] if "mean" in cams else [])
        fields = list(self.summary[0]) if self.summary else []
        self.metrics = [m for m in METRIC_NAMES if f"{m}_mean" in fields]
        self.metrics += [f[:-5] for f in fields if f.endswith("_mean") and f[:-5] not in self.metrics]

    def cell(self, camera, arm, n) -> dict | None:
        return next((s for s in self.summary if s["camera"] == camera and s["arm"] == arm and s["episodes"] == n),
                    None)

    def headline_camera(self):
        return "mean" if "mean" in self.cameras else (self.cameras[0] if self.cameras else None)

    def seeds(self) -> int | None:
        s = [r["seeds"] for r in self.summary if isinstance(r.get("seeds"), int)]
        return min(s) if s else self.study.get("seeds")

    def zero_shot(self) -> list[dict]:
        return sorted((r for r in self.results if r["arm"] == "none"), key=lambda r: r["camera"])

    def level(self) -> dict:
        """The baseline camera's level: the zero-shot row of camera 0, as the study's report defines it."""
        r = next((r for r in self.results if r["arm"] == "none" and r["camera"] == 0), None)
        return {m: (r or {}).get(m) for m in self.metrics}

    def episodes_to_level(self, camera, arm: str, metric: str):
        return report.episodes_to_level(self.summary, camera, arm, metric, self.level().get(metric))


def cpu_readme_block(results_dir=RESULTS) -> str:
    """The text between README's results-table markers: the cpu study's headline closed-loop table."""
    st = CpuStudy(pathlib.Path(results_dir))
    cam = st.headline_camera()
    held = [c for c in st.cameras if c != "mean"]
    where = (f"mean over held-out cameras {listed(held)}" if cam == "mean" else f"held-out camera {cam}")
    caption = (f"Closed-loop success after N new episodes at a held-out camera ({where}; {st.seeds()} seeds, "
               f"[min, max] over seeds). Source: `{SHOWN}/reproduce_cpu/summary.csv`, from `{STUDY_CMD}` on "
               f"{machine_short(st.machine)}; every result: [docs/results.md](docs/results.md).")
    rows = [[SHORT_LABELS.get(a, a)] + [_sum_cell(st, cam, a, n, "closed_loop_success") for n in st.ns]
            for a in st.arms]
    return "\n" + caption + "\n\n" + table(["arm"] + [f"N = {n}" for n in st.ns], rows) + "\n\n"


# --- the quick study (reproduce_quick/): README's main job --------------------------------------------------
QUICK = "reproduce_quick"  # the main job's, copied by --publish RUN --as reproduce_quick


def _quick_rows(results: pathlib.Path) -> tuple[list[dict], dict] | None:
    d = results / QUICK
    rows = csv_rows(d / "results.csv")
    return (rows, read_result(d, "config.json") or {}) if rows else None


def quick_table(results_dir=RESULTS) -> list[str] | None:
    """The quick study's table: at unseen cameras (a sampled study, the main job), each system's closed loop at the
    baseline camera, over the unseen cameras and outside the box (`_quick_unseen`); at canonical held-out cameras,
    the baseline camera, zero shot at each, every arm there per N, each with its Wilson interval, and the share of
    the zero-shot drop it recovers."""
    got = _quick_rows(pathlib.Path(results_dir))
    if got is None:
        return None
    rows, config = got
    study = config.get("reproduce", {})
    if study.get("cameras") == "sampled":
        return _quick_unseen(rows, config)
    held = study.get("heldout_cameras", [])
    base = next((r for r in rows if r["camera"] == 0 and r["arm"] == "none"), None)
    if base is None:
        return None

    controls = [k.removesuffix("_success") for k in base if k.endswith(("_shuffled_success", "_blank_success"))]

    def cl(r):
        return (f"{fx(r['closed_loop_success'])} [{fx(r['closed_loop_lo'])}, {fx(r['closed_loop_hi'])}]",
                *[fx(r.get(f"{c}_success")) for c in controls])

    out = [["baseline camera (0), no adaptation", "-", *cl(base), "-"]]
    for cam in held:
        zero = next((r for r in rows if r["camera"] == cam and r["arm"] == "none"), None)
        if zero is None:
            continue
        drop = base["closed_loop_success"] - zero["closed_loop_success"]
        out.append([f"held-out camera {cam}, zero shot", 0, *cl(zero), "-"])
        for arm in [a for a in study.get("arms", []) if a != "none"]:
            for r in sorted((r for r in rows if r["camera"] == cam and r["arm"] == arm), key=lambda r: r["episodes"]):
                share = (r["closed_loop_success"] - zero["closed_loop_success"]) / drop if drop > 0 else None
                out.append([f"camera {cam}, {SHORT_LABELS.get(arm, arm)}", r["episodes"], *cl(r),
                            "-" if share is None else f"{100 * share:.0f}%"])
    n = base.get("closed_loop_episodes")
    return [f"Closed-loop success, 95% Wilson interval over {n} held-out object configurations per row (seed "
            f"{', '.join(str(s) for s in sorted({r['seed'] for r in rows}))}). Source: "
            f"`{SHOWN}/reproduce_quick/results.csv`, from `{QUICK_CMD}` on {machine_short(config.get('machine'))}."
            + control_gloss(controls, "the same episodes, "),
            "", table(["system", "new episodes N", "closed loop", *[observation.control_label(c) for c in controls],
                       "of the zero-shot drop recovered"], out)]


def _quick_unseen(rows: list[dict], config: dict) -> list[str] | None:
    """The main job at unseen cameras: one row per system (the two baselines zero shot, then each adaptation arm at
    each N), its closed loop at the baseline camera, mean [min, max] over the unseen sampled cameras, over those
    outside the box, and each view control's mean over the unseen cameras."""
    study = config.get("reproduce", {})
    controls = [c.replace(":", "_") for c in study.get("controls") or ()]
    groups = {"unseen": lambda c: arms.SAMPLED <= c < arms.OUTSIDE, "outside": lambda c: c >= arms.OUTSIDE}
    cams = {g: sorted({r["camera"] for r in rows if inside(r["camera"])}) for g, inside in groups.items()}
    if not cams["unseen"]:
        return None
    systems = sorted({(r["arm"], r["episodes"]) for r in rows if r.get("closed_loop_success") is not None},
                     key=lambda k: (arms.order(k[0]), k[1]))

    def over(arm, n, cs, key="closed_loop_success", spread=True):
        v = [r[key] for r in rows if r["arm"] == arm and r["episodes"] == n and r["camera"] in cs
             and r.get(key) is not None]
        return "-" if not v else fx(float(np.mean(v))) if len(v) == 1 or not spread else \
            mmm(float(np.mean(v)), min(v), max(v))

    label = {**arms.LABELS, arms.ZERO_SHOT: "fixed-camera baseline, zero shot"}
    out = [[label.get(a, a), n, over(a, n, [0]), over(a, n, cams["unseen"]),
            *([over(a, n, cams["outside"])] if cams["outside"] else []),
            *[over(a, n, cams["unseen"], f"{c}_success", spread=False) for c in controls]] for a, n in systems]
    n_eval = (study.get("adapt") or {}).get("eval_episodes")
    seeds = sorted({r["seed"] for r in rows})
    head = ["system", "new episodes N", "baseline camera", f"{len(cams['unseen'])} unseen cameras",
            *([f"{len(cams['outside'])} outside the box"] if cams["outside"] else []),
            *[f"{observation.control_label(c)} (unseen, mean)" for c in controls]]
    gloss = control_gloss(controls, "the same episodes, ")
    return [f"Closed-loop success, {n_eval} episodes a cell (seed {', '.join(map(str, seeds))}), mean [min, max] over "
            f"cameras. Source: `{SHOWN}/{QUICK}/results.csv`, from `{QUICK_CMD}` on "
            f"{machine_short(config.get('machine'))}.{gloss}", "", table(head, out)]


def quick_section(results: pathlib.Path) -> list[str] | None:
    t = quick_table(results)
    if t is None:
        return None
    d = results / "reproduce_quick"
    files = [f"reproduce_quick/{f}" for f in ("results.csv", "summary.csv", "config.json", "report.md")
             if (d / f).is_file()]
    config = read_result(d, "config.json") or {}
    L = opening("## The quick study (README's main job)", files, QUICK_CMD, config.get("machine"))
    L += ["", f"The study's own report, written by the run: [reproduce_quick/report.md]({LINK}/reproduce_quick/"
          "report.md).", "", *t, ""]
    if (d / "figure2.png").is_file():
        L += [f"![The quick study: success against N per arm]({LINK}/reproduce_quick/figure2.png)", ""]
    return L + time_went(d)


def _sum_cell(st: CpuStudy, cam, arm, n, metric) -> str:
    c = st.cell(cam, arm, n)
    if c is None:
        return "-"
    d = 2 if metric == "closed_loop_success" else 3
    return mmm(c.get(f"{metric}_mean"), c.get(f"{metric}_min"), c.get(f"{metric}_max"), d)


def cpu_section(results: pathlib.Path) -> list[str] | None:
    st = CpuStudy(results)
    if not st.summary:
        return None
    files = [f"reproduce_cpu/{f}" for f in ("summary.csv", "results.csv", "results.json", "config.json",
                                            "report.md") if (st.dir / f).is_file()]
    L = opening("## The cpu study", files, STUDY_CMD, st.machine)
    L += ["", f"The study's own report, written by the run: [reproduce_cpu/report.md]({LINK}/reproduce_cpu/report.md)"
          ".", ""]
    s, tr = st.study, st.study.get("train", {})
    meta = s.get("meta", {}).get("meta", {})
    enc = tr.get("policy", {}).get("encoder", {})
    settings = [
        ["held-out cameras", listed(s.get("heldout_cameras", []))],
        ["new episodes N", listed(s.get("episodes", []))],
        ["seeds", s.get("seeds", "-")],
        ["arms", ", ".join(s.get("arms", []))],
        ["closed-loop episodes per cell", s.get("adapt", {}).get("eval_episodes", "-")],
        ["adaptation steps (fine-tune, MAML)", s.get("adapt", {}).get("steps", "-")],
        ["scratch DAgger rounds", s.get("scratch_rounds", "-")],
        ["baseline: demos + rounds x episodes",
         f"{tr.get('demos', '-')} + {tr.get('rounds', '-') - 1 if tr.get('rounds') else '-'} x "
         f"{tr.get('episodes_per_round', '-')}"],
        ["baseline: encoder width, head, image size",
         f"{enc.get('width', '-')}, {enc.get('head', '-')}, {tr.get('image_size', '-')} px"],
        ["meta-training: meta-steps, K, meta-batch",
         ", ".join(str(meta.get(k, "-")) for k in ("meta_steps", "inner_steps", "meta_batch"))],
    ]
    L += ["Settings (from `config.json`):", "", table(["setting", "value"], settings), ""]
    if (st.dir / "figure2.png").is_file():
        L += [f"![The cpu study: success against N per arm]({LINK}/reproduce_cpu/figure2.png)", ""]
    cam = st.headline_camera()
    L += ["### Headline: mean over held-out cameras", "",
          "Each cell: mean over seeds of the mean over held-out cameras; [min, max] over seeds.", ""]
    rows = [[SHORT_LABELS.get(a, a), METRIC_NAMES.get(m, m)] + [_sum_cell(st, cam, a, n, m) for n in st.ns]
            for m in st.metrics for a in st.arms]
    L += [table(["arm", "metric"] + [f"N = {n}" for n in st.ns], rows), ""]
    L += ["### Per held-out camera", "", "Mean over seeds [min, max], and the standard deviation over seeds.", ""]
    for c in st.cameras:
        if c == "mean":
            continue
        L += [f"Camera {c}:", ""]
        head = ["arm", "N", "seeds"]
        for m in st.metrics:
            head += [METRIC_NAMES.get(m, m), "std"]
        rows = []
        for a in st.arms:
            for n in st.ns:
                x = st.cell(c, a, n)
                if x is None:
                    continue
                row = [SHORT_LABELS.get(a, a), n, x.get("seeds")]
                for m in st.metrics:
                    row += [_sum_cell(st, c, a, n, m), fx(x.get(f"{m}_std"), 3)]
                rows.append(row)
        L += [table(head, rows), ""]
    L += _cpu_zero_shot(st) + _cpu_level(st) + _cpu_time(st) + _cpu_earlier(st)
    return L


def _cpu_zero_shot(st: CpuStudy) -> list[str]:
    zs = st.zero_shot()
    if not zs:
        return []
    held = set(st.study.get("heldout_cameras", []))
    L = ["### Zero shot: the baseline system unchanged at each canonical camera", "",
         "The floor adaptation starts from; camera 0 is the baseline camera. [lo, hi]: the interval results.csv "
         "stores (Wilson).", ""]
    rows = [[f"{r['camera']}" + (" (baseline)" if r["camera"] == 0 else ""),
             ci(r.get("closed_loop_success"), (r.get("closed_loop_lo"), r.get("closed_loop_hi"))),
             ci(r.get("action_accuracy"), (r.get("action_accuracy_lo"), r.get("action_accuracy_hi")), 3),
             r.get("closed_loop_episodes", "-"), "yes" if r["camera"] in held else ""] for r in zs]
    return L + [table(["camera", "closed loop", "action accuracy", "closed-loop episodes", "held out"], rows), ""]


def _cpu_level(st: CpuStudy) -> list[str]:
    lv = st.level()
    if all(v is None for v in lv.values()):
        return []
    L = ["### Episodes needed to reach the baseline camera's level", "",
         f"The smallest N whose seed-mean is at least the level minus {WITHIN:.2f} (the study's rule); the level is "
         f"the zero-shot result at camera 0; '> N' = not reached within the grid.", ""]
    top = max(st.ns) if st.ns else None
    rows = []
    for c in st.cameras:
        for m in st.metrics:
            if lv.get(m) is None:
                continue
            cells = []
            for a in st.arms:
                n = st.episodes_to_level(c, a, m)
                cells.append(str(n) if n is not None else f"> {top}")
            rows.append([c, METRIC_NAMES.get(m, m), fx(lv[m], 2 if m == "closed_loop_success" else 3)] + cells)
    L += [table(["camera", "metric", "level"] + [SHORT_LABELS.get(a, a) for a in st.arms], rows), ""]
    hist = _report_rounds(st.report)
    if hist:
        L += ["The baseline run's own rounds (training from nothing at the baseline camera), as "
              "`reproduce_cpu/report.md` records them:", "", hist, ""]
    return L


def _report_rounds(report: str | None) -> str | None:
    """The baseline-rounds table of the study's report.md (the only file that holds it), verbatim."""
    if not report:
        return None
    lines = report.splitlines()
    start = next((i for i, x in enumerate(lines) if x.startswith("## ") and "own rounds" in x), None)
    if start is None:
        return None
    body = []
    for x in lines[start + 1:]:
        if x.startswith("|"):
            body.append(x)
        elif body:
            break
    return "\n".join(body) or None


def _cpu_time(st: CpuStudy) -> list[str]:
    rows = [r for r in st.results_json if r.get("seconds") is not None]
    if not rows:
        return []
    L = ["### Wall time per cell", "",
         "Seconds per cell as `results.json` records them (adaptation or training plus evaluation); the total of "
         "the study's other stages (baseline, meta-training) is not stored.", ""]
    zs = [r["seconds"] for r in rows if r["arm"] == "none"]
    cells = [r["seconds"] for r in rows if r["arm"] != "none"]
    L += [table(["stage", "cells", "seconds", "minutes"],
                [["zero shot", len(zs), fn(sum(zs)), fx(sum(zs) / 60, 1)],
                 ["adaptation cells", len(cells), fn(sum(cells)), fx(sum(cells) / 60, 1)],
                 ["all cells", len(zs) + len(cells), fn(sum(zs) + sum(cells)), fx((sum(zs) + sum(cells)) / 60, 1)]]),
          ""]
    per = []
    for a in st.arms:
        for n in st.ns:
            v = [r["seconds"] for r in rows if r["arm"] == a and r["episodes"] == n]
            if v:
                per.append([SHORT_LABELS.get(a, a), n, len(v), fn(float(np.median(v))), fn(min(v)), fn(max(v))])
    L += [table(["arm", "N", "cells", "median s", "min s", "max s"], per), ""]
    blocks = {}
    for r in rows:
        if r["arm"] != "none":
            blocks.setdefault((r["camera"], r["seed"]), []).append(r["seconds"])
    if blocks:
        L += ["Per (camera, seed) block of cells:", "",
              table(["camera", "seed", "cells", "seconds"],
                    [[c, s, len(v), fn(sum(v))] for (c, s), v in sorted(blocks.items())]), ""]
    return L


def _cpu_earlier(st: CpuStudy) -> list[str]:
    if not st.earlier or not st.results:
        return []
    key = [k for k in st.results[0]]
    cur = [tuple(r.get(k) for k in key) for r in st.results]
    old = {tuple(r.get(k) for k in key) for r in st.earlier}
    same = sum(1 for r in cur if r in old)
    L = ["### An earlier run of the same study", "",
         f"`reproduce_cpu/earlier_run_with_n5.csv`, kept beside this run. Rows of `results.csv` identical in it: "
         f"{same} of {len(cur)}.", ""]
    extra = sorted({r["episodes"] for r in st.earlier if r["arm"] != "none"} - set(st.ns))
    held = [c for c in st.cameras if c != "mean"]
    if extra and held:
        L += ["Its grid points this run lacks; mean over held-out cameras, then over seeds, [min, max] over seeds:",
              ""]
        rows = []
        for m in ("closed_loop_success", "action_accuracy"):
            for a in st.arms:
                row = [SHORT_LABELS.get(a, a), METRIC_NAMES.get(m, m)]
                for n in extra:
                    seeds = sorted({r["seed"] for r in st.earlier if r["arm"] == a and r["episodes"] == n})
                    per_seed = []
                    for s in seeds:
                        v = [r[m] for r in st.earlier if r["arm"] == a and r["episodes"] == n and r["seed"] == s
                             and r["camera"] in held]
                        if len(v) == len(held):
                            per_seed.append(float(np.mean(v)))
                    d = 2 if m == "closed_loop_success" else 3
                    row.append(mmm(float(np.mean(per_seed)), min(per_seed), max(per_seed), d) if per_seed else "-")
                rows.append(row)
        L += [table(["arm", "metric"] + [f"N = {n}" for n in extra], rows), ""]
    return L


# --- the headline study, published from its run folder -----------------------------------------------------
PUBLISHED = "reproduce_unseen"  # `mjxv reproduce --preset unseen`'s run folder, copied by --publish
REALISATION = PUBLISHED + "_"  # + a name: the same command's run folder from another machine (`realisation_section`)


def check_name(name: str) -> str:
    """A published study's folder name: PUBLISHED, QUICK, or REALISATION + lower-case letters, digits and '_'.
    Raises ValueError naming the bad name."""
    tail = name[len(REALISATION):] if name.startswith(REALISATION) else None
    if name in (PUBLISHED, QUICK) or (tail and all(c.islower() or c.isdigit() or c == "_" for c in tail)
                                      and tail.isascii()):
        return name
    raise ValueError(f"--as {name!r}: give {PUBLISHED} (the headline study), {QUICK} (the main job) or "
                     f"{REALISATION}<name> (the headline's command run on another machine; <name> of a-z, 0-9, _)")


PUBLISH_FILES = ("config.json", "provenance.json", "results.csv", "results.json", "summary.csv", "steps.csv",
                 "report.md", "figure2.png", "steps.png")


def publish(run: pathlib.Path, results_dir=RESULTS, name: str = PUBLISHED) -> pathlib.Path:
    """Copy a finished study run folder's result files into results_dir/name (the docs are made from there), the
    run paths in its config.json made repo-relative. Raises ValueError naming what the folder lacks."""
    from mjx_visuomotor.data import atomic
    from mjx_visuomotor.sysinfo import repo_relative

    check_name(name)
    run = pathlib.Path(run)
    missing = [f for f in ("config.json", "provenance.json", "results.json", "results.csv") if not (run / f).is_file()]
    if missing:
        raise ValueError(f"--publish {run}: not a finished study run folder (no {', '.join(missing)})")
    cfg = json.loads((run / "config.json").read_text())
    if not isinstance(cfg.get("reproduce"), dict):
        raise ValueError(f"--publish {run}: its config.json is not a reproduce run's")
    from mjx_visuomotor.app.study import reproduce  # the plan: is every cell of it in?

    plan = reproduce.config_from_dict({k: v for k, v in cfg["reproduce"].items() if k != "baseline"})
    done = sum(1 for f in (run / "cells").glob("*.json") if json.loads(f.read_text())["arm"] not in arms.ZERO_SHOT_ARMS)
    if done < plan.planned_cells:
        raise ValueError(f"--publish {run}: the study is not finished ({done} of {plan.planned_cells} cells): "
                         f"finish it with `uv run mjxv reproduce --resume {run}` first")
    if cfg["reproduce"].get("baseline"):
        cfg["reproduce"]["baseline"] = repo_relative(cfg["reproduce"]["baseline"])
    dest = pathlib.Path(results_dir) / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in PUBLISH_FILES:
        if f == "config.json":
            atomic.write_text(dest / f, json.dumps(cfg, indent=2) + "\n")
        elif (run / f).is_file():
            atomic.write_bytes(dest / f, (run / f).read_bytes())
    return dest


def unseen_section(results: pathlib.Path, link: str = LINK) -> list[str] | None:
    """The published headline study's docs section: README's table with its caption, the figure of success
    against adaptation steps, and where the time went (the run's report.md section, verbatim)."""
    head = study_headline(results, link=link)
    if head is None:
        return None
    d = pathlib.Path(results) / PUBLISHED
    L = [f"## {STUDY_TITLE}", "", *head, ""]
    if (d / "steps.png").is_file():
        L += [f"![Success against adaptation steps at the unseen cameras]({link}/{PUBLISHED}/steps.png)", ""]
    return L + time_went(d)


BASELINE_RUNS = {"baseline": "none", "baseline-randomized": "randomized_none", "baseline-hand": "hand_only",
                 "baseline-external": "external_only"}  # the study's baseline folders -> their zero-shot arm


def same_baselines(results_dir=RESULTS) -> dict[str, dict]:
    """baseline_runs_unseen.json's runs keyed by their zero-shot arm, each only if it is the published study's own
    baseline: its held-out action accuracy equals the study's zero-shot row at the baseline camera (the same
    checkpoint scored on the same held-out episodes gives the same number). A run from another study is left out."""
    rows = read_result(pathlib.Path(results_dir) / PUBLISHED, "results.json") or []
    at0 = {r["arm"]: r.get("action_accuracy") for r in rows if r["camera"] == 0 and r["episodes"] == 0}
    runs = (read_result(pathlib.Path(results_dir), "baseline_runs_unseen.json") or {}).get("runs") or []
    out = {}
    for r in runs:
        arm = BASELINE_RUNS.get(str(r.get("run", "")).rstrip("/").split("/")[-1])
        if arm and at0.get(arm) is not None and r.get("action_accuracy") is not None \
                and abs(at0[arm] - r["action_accuracy"]) < 1e-9:
            out[arm] = r
    return out


SUMMARY_NAMES = {"none": "fixed zero shot", "randomized_none": "randomised zero shot", "finetune": "fine-tuning",
                 "maml": "MAML's start", "randomized_finetune": "randomised fine-tuned",
                 "randomized_maml": "randomised MAML", "scratch": "scratch", "hand_only": "hand only",
                 "external_only": "external only", "finetune_k": "the inner loop from the baseline encoder"}
SUMMARY_LEFT_OUT = ("hand_only", "external_only", "finetune_k")  # controls, in the table: the summary ranks the arms


def headline_summary(results_dir=RESULTS) -> list[str] | None:
    """README's paragraph under the headline table, every number read from the published study (and the view
    controls of its baselines from baseline_runs_unseen.json): whether the external view is needed, whether both
    views are read, and the arms in the order of their mean closed loop at the unseen cameras. None without a
    published study."""
    d = pathlib.Path(results_dir) / PUBLISHED
    rows = read_result(d, "results.json")
    if rows is None:
        return None
    at0 = {r["arm"]: r["closed_loop_success"] for r in rows if r["camera"] == 0 and r["episodes"] == 0}
    unseen = [r for r in rows if arms.SAMPLED <= r["camera"] < arms.OUTSIDE
              and r.get("closed_loop_success") is not None]
    groups: dict[tuple, list[dict]] = {}
    for r in unseen:
        groups.setdefault((r["arm"], r["episodes"], r.get("steps")), []).append(r)
    mean = {k: float(np.mean([r["closed_loop_success"] for r in g])) for k, g in groups.items()}
    final = {}  # each arm at its largest N and, there, its most adaptation steps: what the arm ends at
    for arm, n, steps in sorted(mean, key=lambda k: (k[1], k[2] or 0)):
        final[arm] = (arm, n, steps)
    cfg = (read_result(d, "config.json") or {}).get("reproduce", {})
    controls = [c.replace(":", "_") for c in cfg.get("controls") or ()]
    task = ((cfg.get("train") or {}).get("env") or {}).get("task", "?")
    L = []
    if {"none", "hand_only", "external_only"} <= at0.keys():
        need = at0["hand_only"] < at0["none"] - WITHIN
        L.append(f"On `{task}` the external view is {'needed' if need else 'not needed'} (baseline camera: hand "
                 f"only {fx(at0['hand_only'])}, external only {fx(at0['external_only'])}, both {fx(at0['none'])}).")
    read = []
    for c in controls:
        v = [m for m in (np.mean([r[c + "_success"] for r in g if r.get(c + "_success") is not None] or [np.nan])
                         for g in groups.values()) if np.isfinite(m)]
        if v:
            what = f"another episode's {c.split('_')[0]} images" if c.endswith("shuffled") else \
                f"the {c.split('_')[0]} images black"
            read.append(f"with {what} every arm's mean is {fx(max(v))} or less")
    hand = {arm: r.get("hand_shuffled") for arm, r in same_baselines(results_dir).items()}
    if hand.get("none") is not None and hand.get("randomized_none") is not None:
        read.append(f"with the hand's the fixed and randomised baselines score {fx(hand['none'])} and "
                    f"{fx(hand['randomized_none'])}")
    if read:
        text = "; ".join(read)
        L.append(text[0].upper() + text[1:] + " ([views](docs/results/views.md)).")
    ranked = sorted((k for k in final.values() if k[0] not in SUMMARY_LEFT_OUT), key=lambda k: -mean[k])
    ns = {k[1] for k in ranked if k[1] and k[0] != "scratch"}
    common = next(iter(ns)) if len(ns) == 1 else None  # the adaptation arms' one N, said once

    def words(k):
        arm, n, steps = k
        how = [f"N = {n}"] if n and (n != common or arm == "scratch") else []
        how += [] if steps is None or not n else [f"{steps} steps"]
        return f"{SUMMARY_NAMES.get(arm, arms.LABELS.get(arm, arm))} {fx(mean[k])}" + (
            f" ({', '.join(how)})" if how else "")
    if ranked:
        after = f", adapting from N = {common}" if common else ""
        L.append(f"Mean closed loop at the unseen cameras{after}: " + ", ".join(words(k) for k in ranked) + ".")
    return ["\n".join(wrap([" ".join(L)]))] if L else None


def realisations(results_dir=RESULTS) -> list[pathlib.Path]:
    """The published folders of the headline's command run again elsewhere (REALISATION + a name), by name."""
    return sorted(d for d in pathlib.Path(results_dir).glob(REALISATION + "*") if (d / "results.json").is_file())


def _run_words(d: pathlib.Path) -> str:
    """"at <commit> on <machine>, <h> h in <n> calls" for a published study folder."""
    prov = read_result(d, "provenance.json") or {}
    commit = (prov.get("commit") or "unknown")[:10] + (" (dirty)" if prov.get("dirty") else "")
    calls, hours = len(prov.get("calls") or []), (prov.get("seconds_all_calls") or 0) / 3600
    return (f"at {commit} on {machine_short(prov.get('machine'))}, {hours:.1f} h in {calls} "
            f"call{'s' if calls != 1 else ''}")


def realisation_rows(head_rows: list[dict], other_rows: list[dict]) -> list[list[str]]:
    """Per (arm, N, steps) at the unseen sampled cameras: both runs' closed loop mean [min, max], the difference of
    the means (other - headline), the median and largest |difference| over the cells both have (same camera and
    seed), how many of those differ, and both runs' mean action accuracy."""
    def cells(rows):
        return {(r["camera"], r["arm"], r["episodes"], r.get("steps"), r["seed"]): r for r in rows
                if arms.SAMPLED <= r["camera"] < arms.OUTSIDE and r.get("closed_loop_success") is not None}

    a, b = cells(head_rows), cells(other_rows)
    groups: dict[tuple, list[tuple]] = {}
    for k in sorted(a.keys() & b.keys(), key=lambda k: (arms.order(k[1]), k[2], k[3] or 0, k[0], k[4])):
        groups.setdefault(k[1:4], []).append(k)
    out = []
    for (arm, n, steps), keys in groups.items():
        x = np.array([a[k]["closed_loop_success"] for k in keys])
        y = np.array([b[k]["closed_loop_success"] for k in keys])
        d = np.abs(y - x)
        acc = [np.mean([r[k]["action_accuracy"] for k in keys if r[k].get("action_accuracy") is not None] or [np.nan])
               for r in (a, b)]
        out.append([arms.LABELS.get(arm, arm), str(n), "-" if steps is None else str(steps),
                    mmm(x.mean(), x.min(), x.max()), mmm(y.mean(), y.min(), y.max()), f"{y.mean() - x.mean():+.2f}",
                    f"{np.median(d):.2f}, {d.max():.2f}", f"{int((d > 1e-9).sum())} of {len(keys)}",
                    *[fx(v, 3) if np.isfinite(v) else "-" for v in acc]])
    return out


REALISATION_COLUMNS = ["arm", "N", "steps", "headline run", "this run", "difference of means",
                       "|cell difference|: median, max", "cells that differ", "action acc. (headline)",
                       "action acc. (this run)"]


def realisation_heading(name: str) -> str:
    """The heading of a realisation's docs section (`results_doc` links its figures there)."""
    return f"### The same command run again: `{name}`"


def cpu_kinds(d: pathlib.Path) -> set[tuple | None]:
    """The kinds of CPU a published study's calls ran on: (vendor, family, model) per call, None for a call made
    before `sysinfo.cpu_id` was recorded."""
    calls = (read_result(d, "provenance.json") or {}).get("calls") or []
    return {(c["cpu_id"].get("vendor"), c["cpu_id"].get("family"), c["cpu_id"].get("model"))
            if isinstance(c.get("cpu_id"), dict) else None for c in calls}


def _why_cells_differ(head: set, other: set) -> str:
    """The caption's sentence on why two runs of one command, seed and configuration differ, from the CPU kinds
    their provenance records (`cpu_kinds`): XLA compiles for the host's vector unit, so two kinds round apart."""
    lead = "read an arm's lead over another as real only where it is larger. "
    if None in head or None in other:
        which = "this run's" if None in other else "the headline's"
        return (f"The same seed and configuration gave different numbers; {which} CPU kind was not recorded (calls "
                "made before `sysinfo.cpu_id`), and two kinds of CPU round one run apart (XLA compiles for the "
                "host's vector unit), so these differences are how far another machine, or the code between the "
                f"commits, moves each number, not a second seed: {lead}")
    if head == other and len(head) == 1:
        return ("Both ran on one kind of CPU, so the differences come from the code between the two commits: "
                + lead)
    return ("The same seed and configuration gave different numbers on different kinds of CPU (XLA compiles for "
            "the host's vector unit, `sysinfo.cpu_id`), so these differences are how far a second machine, not a "
            f"second seed, moves each number: {lead}")


def realisation_section(results: pathlib.Path, d: pathlib.Path, link: str = LINK) -> list[str] | None:
    """A second run of the headline's command (folder `d`) beside the published headline, cell by cell: how far
    the same command, seed and configuration land on another machine, which an arm's lead must exceed."""
    head = read_result(pathlib.Path(results) / PUBLISHED, "results.json")
    other = read_result(d, "results.json")
    if head is None or other is None:
        return None
    strip = lambda cfg: {k: v for k, v in (cfg or {}).get("reproduce", {}).items() if k != "baseline"}  # noqa: E731
    ca, cb = strip(read_result(pathlib.Path(results) / PUBLISHED, "config.json")), strip(read_result(d, "config.json"))
    differ = sorted(k for k in ca.keys() | cb.keys() if ca.get(k) != cb.get(k))
    level = [next((r["closed_loop_success"] for r in rows if r["arm"] == "none" and r["camera"] == 0), None)
             for rows in (head, other)]
    rows = realisation_rows(head, other)
    if not rows:
        return None
    same = ("the same study configuration" if not differ else
            f"a configuration that differs in {', '.join(differ)}")
    headline_run = _run_words(pathlib.Path(results) / PUBLISHED)
    L = [realisation_heading(d.name), "",
         f"`{UNSEEN_CMD}` {_run_words(d)}, with {same}; the headline's run was {headline_run}. "
         f"The baseline camera scores {fx(level[1])} here and {fx(level[0])} in the headline. "
         + ("Every cell both runs have is identical. " if all(r[7].startswith("0 of") for r in rows) else
            _why_cells_differ(cpu_kinds(pathlib.Path(results) / PUBLISHED), cpu_kinds(d)))
         + f"Cells are paired by camera and seed; [report]({link}/{d.name}/report.md).", "",
         table(REALISATION_COLUMNS, rows), ""]
    return L


def realisations_sections(results: pathlib.Path) -> list[str] | None:
    """Every published realisation's section, under one heading (None when there is none)."""
    body = [line for d in realisations(results) for line in (realisation_section(results, d) or [])]
    if not body:
        return None
    return ["## The headline's command on other machines", "", "Each section below is one more run of the headline's "
            "command, published with `--as reproduce_unseen_<name>`, compared cell by cell with the headline.", "",
            *body]


def time_went(d: pathlib.Path) -> list[str]:
    """A published study's "Where the time went" (its report.md section, verbatim, one heading level down: a
    subsection of the docs section), or nothing when the report has none."""
    text = (d / "report.md").read_text() if (d / "report.md").is_file() else ""
    if "## Where the time went" not in text:
        return []
    lines = text[text.index("## Where the time went"):].split("\n## ")[0].rstrip("\n").split("\n")
    return ["#" + lines[0], *lines[1:], ""]  # one line an element: the contents list reads headings per element


def study_headline(results_dir=RESULTS, name: str = PUBLISHED, link: str = SHOWN) -> list[str] | None:
    """README's headline table from the published study (None when there is none): every arm at its unseen
    sampled cameras (`report.headline`, the table its own report.md shows), with a three-line caption naming the
    one command that made it, its commit and its wall time over every call."""
    d = pathlib.Path(results_dir) / name
    rows = read_result(d, "results.json")
    if rows is None:
        return None
    prov = read_result(d, "provenance.json") or {}
    cfg = (read_result(d, "config.json") or {}).get("reproduce", {})
    level = next((r["closed_loop_success"] for r in rows if r["arm"] == "none" and r["camera"] == 0), None)
    cams = sorted({r["camera"] for r in rows if arms.SAMPLED <= r["camera"] < arms.OUTSIDE})
    seeds = sorted({r["seed"] for r in rows if r["episodes"]})
    controls = [c.replace(":", "_") for c in cfg.get("controls") or ()]  # "external_0:shuffled" -> its row prefix
    commit = (prov.get("commit") or "unknown")[:10] + (" (dirty)" if prov.get("dirty") else "")
    calls, hours = len(prov.get("calls") or []), (prov.get("seconds_all_calls") or 0) / 3600
    gloss = control_gloss(controls)
    return [f"Closed-loop success at {len(cams)} unseen cameras x {len(seeds)} seeds, "
            f"{(cfg.get('adapt') or {}).get('eval_episodes')} episodes a cell: mean [min, max] over cells; the "
            f"baseline camera scores {fx(level)}.{gloss} From `{UNSEEN_CMD}` at {commit}, {hours:.1f} h in {calls} "
            f"call{'s' if calls != 1 else ''} on {machine_short(prov.get('machine'))}; "
            f"[report]({link}/{name}/report.md).",
            "", table(report.headline_columns(controls), report.headline(rows, level, cams, controls))]
