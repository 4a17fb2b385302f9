"""Where plain BC's lead on the paper's action accuracy comes from: DAgger and BC runs scored on the data each trained on
and on the held-out expert episodes.

    uv run python benchmarks/dagger_vs_bc_gap.py runs/dagger-s0:runs/bc-s0 runs/dagger-s1:runs/bc-s1 ...

Each argument pairs a DAgger run with a plain-BC run (`--bc`) of the same preset and seed. Their round 0 is the same
set of expert demonstrations (checked: identical labels), and they hold out the same expert episodes. For the last
round's policy of each run, with the paper's rule (xyz within 2 cm of the expert's label, same gripper command):

- `round0`: accuracy on the shared round-0 demonstrations, data both arms trained on;
- `aggregate`: on the run's own training aggregate (all rounds: BC's are expert demos, DAgger's learner rollouts);
- `heldout`: on the held-out expert episodes (the paper's metric as `train-baseline` reports it);
- `gap` = round0 - heldout: how much worse each arm does on new expert episodes than on demos it trained on;
- where on held-out episodes the xyz misses fall (control-step buckets of 10) and how far the label was from the
  hand there (the action is an absolute target: a far label is a target the policy has to place from the images).

Prints a table and writes results/dagger_vs_bc_gap.json. Reads checkpoints and data only; nothing is trained.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import machine, print_table, repo_relative, write_json  # noqa: E402
from tables import fn, fx, opening, listed, run_name, section, table  # noqa: E402

BUCKET = 10  # control steps per bucket of the miss histogram


def _episodes(path: pathlib.Path):
    """(demo name, group) of an HDF5 dataset in episode order."""
    from mjx_visuomotor import data

    f = data.open_dataset(path)
    names = sorted(f["data"].keys(), key=lambda s: int(s.split("_")[-1]))
    return f, [(n, f["data"][n]) for n in names]


def _labels(path: pathlib.Path) -> np.ndarray:
    f, eps = _episodes(path)
    try:
        return np.concatenate([g["actions"][:] for _, g in eps])
    finally:
        f.close()


def heldout_misses(params, cfg, path: pathlib.Path, tolerance: float) -> dict:
    """Per held-out episode, in step order: where the xyz misses are and how far the label was from the hand."""
    from mjx_visuomotor.learn import scoring

    predict = scoring.jitted_predict(cfg)
    f, eps = _episodes(path)
    errs, dist = [], []
    try:
        for _, g in eps:
            obs = {"images": {"hand": g["obs/hand_image"][:], "external_0": g["obs/external_0_image"][:]},
                   "ee_pos": g["obs/ee_pos"][:], "gripper": g["obs/gripper"][:]}
            xyz, logit = predict(params, obs)
            _, _, err = scoring.prediction_hits(np.asarray(xyz), np.asarray(logit), g["actions"][:], tolerance)
            errs.append(err)
            dist.append(np.linalg.norm(g["actions"][:, :3] - g["obs/ee_pos"][:], axis=-1))
    finally:
        f.close()
    err, dist = np.stack(errs), np.stack(dist)
    miss = err > tolerance
    steps = err.shape[1]
    buckets = [int(miss[:, i:i + BUCKET].sum()) for i in range(0, steps, BUCKET)]
    return {"xyz_misses": int(miss.sum()), "misses_per_bucket": buckets, "bucket_steps": BUCKET,
            "median_error_mm": float(np.median(err) * 1000), "p90_error_mm": float(np.percentile(err, 90) * 1000),
            "label_distance_at_misses_mm": float(np.median(dist[miss]) * 1000) if miss.any() else None,
            "label_distance_all_mm": float(np.median(dist) * 1000)}


def score(run: pathlib.Path) -> dict:
    from mjx_visuomotor.app import baseline
    from mjx_visuomotor.learn import checkpoint, dagger, scoring

    layout = baseline.RunLayout(run)
    ckpt = checkpoint.latest(layout.checkpoints)
    if ckpt is None:
        raise SystemExit(f"{run}: no round checkpoint")
    params, cfg, meta = checkpoint.load_policy(ckpt)
    tcfg = dagger.config_from_dict(meta["train"])
    files = [layout.round_data(r) for r in range(meta["round"] + 1)]
    out = {"run": repo_relative(run), "round": meta["round"], "seed": tcfg.seed, "lr_schedule": tcfg.lr_schedule,
           "arm": "BC" if tcfg.beta == dagger.ConstantBeta(1.0) else "DAgger"}
    for name, paths in (("round0", files[:1]), ("aggregate", files), ("heldout", [layout.heldout])):
        a = scoring.action_accuracy(params, cfg, [str(p) for p in paths], tolerance=tcfg.tolerance, batch_size=250)
        out[f"{name}_accuracy"] = a["accuracy"]
        out[f"{name}_xyz_error_mm"] = a["xyz_error_mean_m"] * 1000
        out[f"{name}_n"] = a["n"]
    out["gap"] = out["round0_accuracy"] - out["heldout_accuracy"]
    out.update(heldout_misses(params, cfg, layout.heldout, tcfg.tolerance))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("pairs", nargs="+", help="DAGGER_RUN:BC_RUN (same preset and seed)")
    args = p.parse_args(argv)
    pairs = []
    for spec in args.pairs:
        if spec.count(":") != 1:
            raise SystemExit(f"{spec!r}: expected DAGGER_RUN:BC_RUN")
        d, b = (pathlib.Path(x) for x in spec.split(":"))
        for run in (d, b):
            if not (run / "config.json").is_file():
                raise SystemExit(f"{run}: not a train-baseline run folder (no config.json)")
        if not np.array_equal(_labels(d / "data/round_000.hdf5"), _labels(b / "data/round_000.hdf5")):
            raise SystemExit(f"{d} and {b}: their round-0 demonstrations differ (not the same preset and seed?)")
        pairs.append((d, b))
    rows = []
    for d, b in pairs:
        rd, rb = score(d), score(b)
        if (rd["arm"], rb["arm"]) != ("DAgger", "BC"):
            raise SystemExit(f"{d}:{b}: expected a DAgger run then a BC run, got {rd['arm']} and {rb['arm']}")
        rows += [rd, rb]
        print(f"seed {rd['seed']}: done", file=sys.stderr, flush=True)
    print_table(rows, ["arm", "lr_schedule", "seed", "round0_accuracy", "round0_xyz_error_mm", "aggregate_accuracy",
                       "aggregate_xyz_error_mm", "heldout_accuracy", "heldout_xyz_error_mm", "gap", "xyz_misses",
                       "misses_per_bucket", "label_distance_at_misses_mm"])
    keys = ("round0_accuracy", "aggregate_accuracy", "heldout_accuracy", "gap", "round0_xyz_error_mm",
            "aggregate_xyz_error_mm", "heldout_xyz_error_mm")
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["arm"], r["lr_schedule"]), []).append(r)
    mean = [{"arm": arm, "lr_schedule": lr, "seeds": [r["seed"] for r in rs],
             **{f"{k}_mean": float(np.mean([r[k] for r in rs])) for k in keys}} for (arm, lr), rs in groups.items()]
    print()
    print_table(mean, ["arm", "lr_schedule", "seeds", *[f"{k}_mean" for k in keys]])
    path = write_json("dagger_vs_bc_gap", {"machine": machine(), "runs": rows, "mean": mean})
    print(f"\nwrote {path}")
    return 0


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
COMMAND = "uv run python benchmarks/dagger_vs_bc_gap.py DAGGER_RUN:BC_RUN [...]"  # docs' Regenerate line


@section("dagger_vs_bc_gap.json")
def doc_section(d: dict, results: pathlib.Path) -> list[str]:
    """This script's section of docs/results, from its file d (results_doc.PAGES places it)."""
    L = opening("## DAgger vs BC: accuracy on their own training data", ["dagger_vs_bc_gap.json"], COMMAND,
                d.get("machine"))
    L += ["", "Action accuracy of each run's final policy on the round-0 demonstrations both arms share, on its own "
          "training aggregate, and on the held-out expert episodes; gap = round 0 - held out; xyz error in mm.", ""]
    rows = [[m.get("lr_schedule"), m.get("arm"), listed(m.get("seeds", [])), fx(m.get("round0_accuracy_mean"), 3),
             fx(m.get("aggregate_accuracy_mean"), 3), fx(m.get("heldout_accuracy_mean"), 3), fx(m.get("gap_mean"), 3),
             fn(m.get("round0_xyz_error_mm_mean")), fn(m.get("aggregate_xyz_error_mm_mean")),
             fn(m.get("heldout_xyz_error_mm_mean"))] for m in d.get("mean", [])]
    L += ["### Means over seeds", "",
          table(["lr schedule", "arm", "seeds", "round 0", "aggregate", "held out", "gap", "round-0 error",
                 "aggregate error", "held-out error"], rows), ""]
    runs = d.get("runs", [])
    if runs:
        step = runs[0].get("bucket_steps")
        L += ["### Per run: where the held-out misses fall", "",
              f"Held-out xyz misses and where they fall (control-step buckets of {step}); distances are medians, "
              "in mm: the error, and the label's distance from the hand at the misses and over all steps.", ""]
        rows = [[r.get("lr_schedule"), r.get("seed"), r.get("arm"), run_name(r.get("run")),
                 fx(r.get("round0_accuracy"), 3),
                 fx(r.get("aggregate_accuracy"), 3), fx(r.get("heldout_accuracy"), 3), fx(r.get("gap"), 3),
                 r.get("xyz_misses"), " ".join(str(b) for b in r.get("misses_per_bucket", [])),
                 fn(r.get("median_error_mm")), fn(r.get("p90_error_mm")), fn(r.get("label_distance_at_misses_mm")),
                 fn(r.get("label_distance_all_mm"))] for r in runs]
        L += [table(["lr schedule", "seed", "arm", "run", "round 0", "aggregate", "held out", "gap", "xyz misses",
                     "misses per bucket", "median error", "p90 error", "label distance at misses",
                     "label distance, all"], rows), ""]
    return L


if __name__ == "__main__":
    sys.exit(main())
