"""MAML ablations at the same unseen cameras: what each change to meta-training does, paired cell by cell.

    uv run python benchmarks/maml_ablations.py [--reference benchmarks/results/adaptation_sampled_protocol.json]
        [--files JSON ...] [--out benchmarks/results/maml_ablations.json]

Reads result files of `benchmarks/adaptation_sampled.py` measured at the same cameras, seeds and
new episodes as the reference (the protocol meta run; a file at other cameras is refused, naming the cell). For
each file's `maml` arm (the meta run's own inner loop from its meta-learned start) it reports what the meta run
changed against the reference's meta-train config (read from the files, never typed here), the meta-steps of the
checkpoint scored, closed-loop success over the cells, the cells within 0.05 of the baseline camera, and the paired
difference to the reference's MAML and to its fine-tuning (10 and 200 clipped-Adam steps from the baseline encoder)
cell by cell. A `finetune_k` arm in a file (that run's inner loop from the baseline encoder) is reported beside it.
Measures nothing: it only reads finished files. Writes JSON and a PNG (success per cell, paired differences).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import statistics
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from _common import RESULTS, command_line, print_table, repo_relative, write_result  # noqa: E402
from mjx_visuomotor.app.study.arms import WITHIN  # noqa: E402
from tables import LINK, SHOWN, fn, fx, opening, machine_short, mmm, read_result, table  # noqa: E402

REFERENCE = RESULTS / "adaptation_sampled_protocol.json"
RANDOMIZED = RESULTS / "adaptation_sampled_randomized.json"  # MAML from the camera-randomised baseline, same cells
FILES = tuple(RESULTS / f"adaptation_sampled_{n}.json" for n in (
    "meta1000", "rates", "cameras5", "normalize", "k1_lr333", "k3", "k3_300", "k3_fo"))
IGNORED = {"render_workers", "keep_checkpoints", "eval_every", "meta_steps", "test_cameras", "heldout_camera"}
FINETUNE_STEPS = (10, 200)


def flat_config(mc: dict) -> dict:
    """A file's meta-train config as one flat dict: the MetaConfig's fields beside the protocol's."""
    import dataclasses

    from mjx_visuomotor import cameras

    out = {k: v for k, v in mc.items() if k not in ("meta", "camera_ranges")}
    out.update(mc.get("meta", {}))
    if out.get("protocol") != "leave_one_out":  # a sampled run's config leaves the default box out
        ranges = mc.get("camera_ranges") or dataclasses.asdict(cameras.CameraRanges())
        out.update({f"range.{k}": v for k, v in ranges.items()})
    if out.get("protocol") == "distribution":
        out.pop("train_cameras", None)  # unused there: fresh cameras every meta-step
    if not out.get("learn_inner_lr"):
        out.pop("rates_lr", None)
    return out


def changes(mc: dict, ref: dict) -> dict:
    """{field: value} where a meta config differs from the reference's (meta-steps apart)."""
    a, b = flat_config(mc), flat_config(ref)
    return {k: a.get(k) for k in sorted(set(a) | set(b)) if k not in IGNORED and a.get(k) != b.get(k)}


def meta_step(payload: dict) -> int:
    """The meta-step of the checkpoint a file scored: from its checkpoint's name, else the run's meta-steps."""
    for key in ("meta_checkpoint", "meta_run"):
        m = re.search(r"step_(\d+)$", str(payload.get(key) or ""))
        if m:
            return int(m.group(1))
    return int(payload["meta_config"]["meta"]["meta_steps"])


def cells(payload: dict, arm: str, steps: int | None = None) -> dict:
    """{(kind, camera index, seed, N): row} of one arm (at `steps`, where the arm has several)."""
    return {(r["kind"], r["index"], r["seed"], r["episodes"]): r for r in payload["rows"]
            if r["arm"] == arm and (steps is None or r["steps"] == steps)}


def paired(a: dict, b: dict) -> dict | None:
    """Closed-loop differences a - b over the cells both have."""
    keys = sorted(set(a) & set(b))
    if not keys:
        return None
    d = [a[k]["closed_loop_success"] - b[k]["closed_loop_success"] for k in keys]
    return {"cells": len(d), "mean": round(statistics.fmean(d), 4), "min": round(min(d), 4), "max": round(max(d), 4),
            "better": sum(x > 0 for x in d), "worse": sum(x < 0 for x in d), "diffs": [round(x, 4) for x in d]}


def check_same_cells(name: str, got: dict, ref: dict) -> None:
    """Refuse a file measured at other cameras or seeds than the reference, naming the first cell that differs."""
    for key, r in got.items():
        if key not in ref:
            raise ValueError(f"{name}: cell {key} (kind, camera, seed, N) is not in the reference file")
        if r["camera"] != ref[key]["camera"]:
            raise ValueError(f"{name}: camera {key[:2]} is {r['camera']}, the reference's is {ref[key]['camera']}")


def summarise(name: str, payload: dict, arm: str, ref_payload: dict, level: float) -> dict:
    ref_maml = cells(ref_payload, "maml")
    got = cells(payload, arm)
    check_same_cells(name, got, ref_maml)
    cl = [r["closed_loop_success"] for r in got.values()]
    out = {"name": name, "arm": arm, "meta_run": payload["meta_run"], "meta_step": meta_step(payload),
           "changes": changes(payload["meta_config"], ref_payload["meta_config"]),
           "inner_steps": payload["meta_config"]["meta"]["inner_steps"], "cells": len(cl),
           "closed_loop_mean": round(statistics.fmean(cl), 4), "min": min(cl), "max": max(cl),
           "within": sum(x >= level - WITHIN for x in cl),
           "action_accuracy": round(statistics.fmean(r["action_accuracy"] for r in got.values()), 4),
           "compute_s_median": statistics.median(r["compute_s"] for r in got.values()
                                                 if r.get("compute_s") is not None),
           "vs_reference_maml": paired(got, ref_maml) if name != "reference" or arm != "maml" else None}
    for steps in FINETUNE_STEPS:
        out[f"vs_finetune_{steps}"] = paired(got, cells(ref_payload, "finetune", steps))
    return out


def nearest(r: dict, rows: list[dict], sources: dict) -> dict | None:
    """A MAML row paired with the MAML row whose meta run differs from it least (fewest config fields, the
    meta-steps counting as one; ties: the closer meta-step count, then the earlier row): what that one change
    does, where the protocol comparison changes several things at once."""
    if r["arm"] != "maml" or r["name"] == "reference":
        return None
    mine = dict(flat_config(sources[r["name"]]["meta_config"]), step=r["meta_step"])
    best = None
    for o in rows:
        if o is r or o["arm"] != "maml":
            continue
        theirs = dict(flat_config(sources[o["name"]]["meta_config"]), step=o["meta_step"])
        diff = {k: (theirs.get(k), mine.get(k)) for k in sorted(set(mine) | set(theirs))
                if k not in IGNORED and mine.get(k) != theirs.get(k)}
        key = (len(diff), abs(o["meta_step"] - r["meta_step"]))
        if diff and (best is None or key < best[0]):
            best = (key, o, diff)
    if best is None:
        return None
    _, o, diff = best
    pair = paired(cells(sources[r["name"]], "maml"), cells(sources[o["name"]], "maml"))
    return {"name": o["name"], "label": o["label"], "differs": {k: list(v) for k, v in diff.items()}, **pair}


def plot(payload: dict, path: pathlib.Path) -> None:
    import numpy as np
    from matplotlib.figure import Figure

    from mjx_visuomotor.learn import curve

    rows = payload["ablations"]
    labels = [r["label"] for r in rows]
    fig = Figure(figsize=(13, 0.5 * len(rows) + 3.0))
    ax_s, ax_d = fig.subplots(1, 2, sharey=True)
    y = np.arange(len(rows))[::-1]
    rng = np.random.default_rng(0)
    for yi, r in zip(y, rows):
        jitter = rng.uniform(-0.15, 0.15, len(r["values"]))
        color = "tab:green" if r["arm"] == "maml" else "tab:cyan"
        ax_s.scatter(r["values"], yi + jitter, s=9, color=color, alpha=0.45)
        ax_s.plot([r["closed_loop_mean"]], [yi], marker="D", color="k", ms=6)
        if r.get("vs_reference_maml"):
            d = r["vs_reference_maml"]["diffs"]
            ax_d.scatter(d, yi + rng.uniform(-0.15, 0.15, len(d)), s=9, color=color, alpha=0.45)
            ax_d.plot([r["vs_reference_maml"]["mean"]], [yi], marker="D", color="k", ms=6)
    level = payload["baseline_camera"]
    ax_s.axvspan(level - WITHIN, level, color="0.85")
    ax_s.axvline(level, color="k", lw=1, label="baseline camera")
    for steps, ls in zip(FINETUNE_STEPS, (":", "--")):
        ax_s.axvline(payload["finetune"][str(steps)], color="tab:blue", ls=ls, label=f"fine-tune, {steps} Adam steps")
    if payload.get("randomized_maml") is not None:
        ax_s.axvline(payload["randomized_maml"], color="tab:red", ls="-.", label="MAML from the camera-randomised "
                     "baseline")
    ax_s.set(xlim=(0, 1.02), xlabel="closed-loop success (dots: cells, diamond: mean)",
             title=f"{payload['cells']} unseen cells, N = {payload['episodes']}")
    ax_s.set_yticks(y, labels, fontsize=8)
    ax_s.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.09), ncol=2)  # below: dots fill the axes
    ax_d.axvline(0, color="k", lw=1)
    ax_d.set(xlabel="closed loop minus the reference MAML's, same cell", title="paired against the reference")
    for ax in (ax_s, ax_d):
        ax.grid(alpha=0.3)
    curve.save_png(fig, path)


def label_of(r: dict) -> str:
    what = ", ".join(f"{k} {v}" for k, v in r["changes"].items()) or "reference"
    pre = "baseline encoder + inner loop" if r["arm"] == "finetune_k" else "MAML"
    return f"{pre}: {what}; {r['meta_step']} meta-steps"


def read(path: pathlib.Path) -> dict:
    """A sampled-camera result file, or a ValueError naming the file and what it lacks."""
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable JSON result file ({e})") from None
    need = ("rows", "meta_config", "meta_run", "baseline_camera")
    missing = [k for k in need if not isinstance(d, dict) or k not in d]
    if missing:
        raise ValueError(f"{path}: not an adaptation_sampled.py result (no {', '.join(missing)})")
    return d


def build(reference: pathlib.Path, files: list[pathlib.Path], randomized: pathlib.Path | None = None) -> dict:
    """The summary: one row per (file, arm), the reference's fine-tuning means, and (with `randomized`) the mean of
    MAML from the camera-randomised baseline at the same cells, for the figure."""
    ref = read(reference)
    level = ref["baseline_camera"]
    sources = {"reference": ref, **{f.stem: read(f) for f in files}}  # each file read once
    rows = [summarise(name, p, arm, ref, level) for name, p in sources.items() for arm in ("maml", "finetune_k")
            if cells(p, arm)]
    for r in rows:
        r["label"] = label_of(r)
        r["values"] = [x["closed_loop_success"] for x in cells(sources[r["name"]], r["arm"]).values()]
    for r in rows:
        r["vs_nearest"] = nearest(r, rows, sources)
    ft = {str(s): round(statistics.fmean(x["closed_loop_success"] for x in cells(ref, "finetune", s).values()), 4)
          for s in FINETUNE_STEPS}
    n = sorted({k[3] for k in cells(ref, "maml")})
    rand = None
    if randomized is not None:
        got = cells(read(randomized), "randomized_maml")
        check_same_cells(randomized.stem, got, cells(ref, "maml"))
        rand = round(statistics.fmean(x["closed_loop_success"] for x in got.values()), 4) if got else None
    return {"reference": repo_relative(reference), "files": [repo_relative(f) for f in files], "baseline_camera": level,
            "within": WITHIN, "finetune": ft, "randomized_maml": rand,
            "cells": len(cells(ref, "maml")), "episodes": n[0] if len(n) == 1 else n, "machine": ref.get("machine"),
            "ablations": rows, "argv": command_line()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--reference", type=pathlib.Path, default=REFERENCE,
                   help="the file the others are paired with (its maml and finetune arms)")
    p.add_argument("--files", type=pathlib.Path, nargs="+", default=None,
                   help="ablation files (default: the ones in FILES that exist)")
    p.add_argument("--randomized", type=pathlib.Path, default=RANDOMIZED,
                   help="a file with the randomized_maml arm at the same cells, drawn as a line ('' for none)")
    p.add_argument("--out", type=pathlib.Path, default=None, help="JSON path (default: results/maml_ablations.json)")
    args = p.parse_args(argv)
    files = args.files if args.files is not None else [f for f in FILES if f.exists()]
    randomized = args.randomized if str(args.randomized) not in ("", ".") else None
    for f in [args.reference, *files, *([randomized] if randomized else [])]:
        if not f.is_file():
            p.error(f"{f}: no such result file")
    try:
        payload = build(args.reference, files, randomized)
    except ValueError as e:
        p.error(str(e))
    print_table([{**r, "vs ref": (r["vs_reference_maml"] or {}).get("mean"),
                  "vs ft10": (r["vs_finetune_10"] or {}).get("mean"),
                  "vs ft200": (r["vs_finetune_200"] or {}).get("mean")} for r in payload["ablations"]],
                ["label", "closed_loop_mean", "within", "vs ref", "vs ft10", "vs ft200", "compute_s_median"])
    plot(payload, write_result("maml_ablations", payload, args.out))
    return 0


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
NAME = "maml_ablations"  # its result file: benchmarks/results/NAME.json
TITLE = "MAML ablations at the same unseen cameras"


def doc_table(results_dir=RESULTS) -> list[str] | None:
    """Every MAML ablation (benchmarks/maml_ablations.py's file): what changed against the protocol meta run, its
    closed loop over the same cells, and the paired differences to the protocol run's MAML and fine-tuning."""
    d = read_result(pathlib.Path(results_dir), f"{NAME}.json")
    if d is None:
        return None

    def pair(p):
        return "-" if not p else f"{p['mean']:+.2f} ({p['better']}/{p['cells']})"

    def near(p):  # against the run that differs least: its value of each field that differs
        if not p:
            return "-"
        was = ", ".join(f"{a} meta-steps" if k == "step" else f"{k} {'default' if a is None else a}"
                        for k, (a, _) in p["differs"].items() if not (k == "train_cameras" and a is None))
        return f"{pair(p)} against {was}"

    ref_step = next((r["meta_step"] for r in d["ablations"] if r["name"] == "reference"), None)

    def what(r):
        text = ", ".join(f"{k} {v}" for k, v in r["changes"].items()) or (
            "none (the protocol run)" if r["meta_step"] == ref_step else "more meta-steps (the run continued)")
        return f"baseline encoder + the inner loop of: {text}" if r["arm"] == "finetune_k" else text
    rows = [[what(r), r["meta_step"], r["inner_steps"], mmm(r["closed_loop_mean"], r["min"], r["max"]),
             f"{r['within']}/{r['cells']}", pair(r.get("vs_reference_maml")), near(r.get("vs_nearest")),
             pair(r.get("vs_finetune_10")),
             pair(r.get("vs_finetune_200")), fn(r["compute_s_median"])] for r in d["ablations"]]
    ft = ", ".join(f"{k} steps {fx(v)}" for k, v in d["finetune"].items())
    return [f"MAML from the fixed-camera baseline, each row a meta run that changes the protocol run's meta-train "
            f"config as named (fields of `mjxv meta-train`), scored at the same {d['cells']} cells (unseen cameras "
            f"x seeds, N = {d['episodes']} new episodes, 50 closed-loop episodes a cell) with its own inner loop. "
            f"Paired: the mean difference in closed loop, same cell, and in how many cells it is higher; the nearest "
            f"run is the row whose meta run differs from this one least (one field where there is one); fine-tune "
            f"is clipped Adam from the baseline encoder on the same episodes ({ft}). The baseline camera: "
            f"{fx(d['baseline_camera'])}. Source: `{SHOWN}/{NAME}.json`, from `uv run python "
            f"benchmarks/maml_ablations.py`, which reads {', '.join(f'`{f}`' for f in [d['reference'], *d['files']])}"
            f" (each file's command is in its section of [docs/results.md](docs/results.md)); on "
            f"{machine_short(d.get('machine'))}.", "",
            table(["what changed", "meta-steps", "K", "closed loop", f"cells within {WITHIN:.2f}",
                   "vs protocol MAML", "vs the nearest run", "vs 10 Adam steps", "vs 200 Adam steps",
                   "compute s (median)"], rows)]


def doc_section(results: pathlib.Path) -> list[str] | None:
    """This script's section of docs/results (None without its file); results_doc.PAGES places it."""
    t = doc_table(results)
    if t is None:
        return None
    L = opening(f"## {TITLE}", [f"{NAME}.json", f"{NAME}.png"], "uv run python benchmarks/maml_ablations.py",
                read_result(results, f"{NAME}.json").get("machine"))
    L += ["", *[x.replace("[docs/results.md](docs/results.md)", "this document") for x in t], ""]
    if (results / f"{NAME}.png").is_file():
        L += [f"![{TITLE}]({LINK}/{NAME}.png)", ""]
    return L


if __name__ == "__main__":
    raise SystemExit(main())
