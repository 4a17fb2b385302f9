"""What each trained policy looks at: its closed loop beside the same episodes with one camera's images taken from
another episode (shuffled) or black (blank), at its own camera and at moved ones.

    uv run python benchmarks/view_controls.py RUN [RUN ...] [--episodes 50] [--cameras 50,30,0.9,50 90,30,0.9,50]

RUN: finished `mjxv train-baseline` run folders, e.g. the quick recipe on each task, with each camera alone:

    uv run mjxv train-baseline --preset quick --task narrow_hand --out runs/quick-narrow_hand
    uv run mjxv train-baseline --preset quick --task narrow_hand --views hand          # runs/quick-narrow_hand-hand
    uv run mjxv train-baseline --preset quick --task narrow_hand --views external
    uv run mjxv train-baseline --preset quick --task narrow_hand --randomize-camera
    uv run mjxv train-baseline --preset cpu                   # runs/cpu: wide_hand, the cpu recipe (~30 min)
    uv run mjxv train-baseline --preset cpu --randomize-camera

(and the same quick lines with --task wide_hand). Every closed loop goes through the one scoring path
(`BaselineRun.score`, the run's evaluation configurations and batch sizes: `mjxv evaluate --control`'s figures).
Each control is run where the policy reads its camera. Writes benchmarks/results/view_controls.json (a row per run
and camera) and prints the table.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import command_line, print_table, repo_relative, write_json  # noqa: E402
from tables import fx, opening, section, table  # noqa: E402

from mjx_visuomotor import cameras, observation  # noqa: E402
from mjx_visuomotor.commands.flags import camera_arg  # noqa: E402

CONTROLS = ("external_0:shuffled", "hand:shuffled", "external_0:blank")


def describe(base) -> str:
    """A run as a row label: preset-sized recipe, task, views, randomisation."""
    from mjx_visuomotor.learn import policy

    t = base.train
    views = "+".join(policy.views(base.policy))
    return f"{t.env.task}, {views}" + (", camera-randomised" if t.camera_distribution is not None else "")


def score_run(folder: pathlib.Path, cams: list[cameras.CameraConfig], episodes: int) -> list[dict]:
    from mjx_visuomotor.app import baseline

    base = baseline.load(folder)
    read = [k for k, _ in base.policy.cameras]
    controls = [c for c in CONTROLS if c.split(":")[0] in read]
    rows = []
    for cam in cams:
        s = base.score(base.params, cam, episodes=episodes, controls=controls)
        row = {"run": repo_relative(folder), "policy": describe(base), "seed": base.seed,
               "camera": f"{cam.azimuth:g},{cam.elevation:g},{cam.distance:g},{cam.fovy:g}",
               "own camera": bool(cam == base.camera), "closed_loop": s.closed_loop["success_rate"],
               "closed_loop_ci": s.closed_loop["success_ci"]}
        for name, c in s.controls.items():
            row[observation.control_label(name)] = c["success_rate"]
        rows.append(row)
        print(f"  {folder}: {row['policy']} at {row['camera']}: {row['closed_loop']:.2f}", flush=True)
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=pathlib.Path)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--cameras", nargs="+", type=camera_arg, default=None,
                    help="external cameras AZ,EL,DIST,FOVY (default: each run's own, and azimuth 90)")
    args = ap.parse_args(argv)
    if args.episodes < 2:
        ap.error(f"--episodes {args.episodes}: a shuffled control needs at least 2 episodes")
    missing = [str(r) for r in args.runs if not (r / "config.json").is_file()]
    if missing:
        ap.error(f"not train-baseline run folders: {', '.join(missing)}")
    cams = [c.config for c in args.cameras] if args.cameras else [cameras.BASELINE, cameras.CameraConfig(
        target=cameras.WORKSPACE_CENTER, azimuth=90.0, elevation=30.0, distance=0.9, fovy=50.0)]
    rows = [r for folder in args.runs for r in score_run(folder, cams, args.episodes)]
    labels = [observation.control_label(c.replace(":", "_")) for c in CONTROLS]
    print_table(rows, ["run", "policy", "camera", "closed_loop", *labels])
    path = write_json("view_controls", {"argv": command_line(argv), "episodes": args.episodes, "rows": rows})
    print(f"wrote {path}")


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
@section("view_controls.json")
def doc_section(d: dict, results: pathlib.Path) -> list[str]:
    """This script's section of docs/results, from its file d (results_doc.PAGES places it)."""
    rows = d.get("rows", [])
    labels = [c for c in ("external shuffled", "hand shuffled", "external blank") if any(c in r for r in rows)]
    cmd = f"uv run python benchmarks/view_controls.py {' '.join(d.get('argv', []))}".strip()
    L = opening("## What each policy looks at: view controls and single-camera policies", ["view_controls.json"], cmd,
                (d.get("provenance") or {}).get("machine"))
    L += ["", f"Closed-loop success on {d.get('episodes')} of each run's evaluation configurations, beside the same "
          "episodes with one camera's images taken from another episode of the batch at the same step (shuffled) or "
          "black (blank); a control runs only where the policy reads that camera. The runs are "
          "`mjxv train-baseline` runs, their commands in `benchmarks/view_controls.py`.", ""]
    L += [table(["run", "policy", "seed", "camera", "closed loop", *labels],
                [[r["run"], r["policy"], r["seed"], r["camera"] + (" (its own)" if r.get("own camera") else ""),
                  fx(r["closed_loop"]), *[fx(r.get(c)) for c in labels]] for r in rows]), ""]
    return L


if __name__ == "__main__":
    main()
