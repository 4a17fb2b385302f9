"""How many new episodes, and how much wall time, each arm needs at a held-out camera to get back to the
baseline camera's closed-loop success (within 5 points).

    uv run python benchmarks/adaptation_speed.py --meta runs/meta-cpu [--camera 1] [--episodes 1 2 5 10 20 40]
        [--arms maml finetune] [--steps 200] [--eval-episodes 100] [--floors] [--loss-options 10] [--out PATH]

(Every arm at unseen cameras is the study's: `mjxv reproduce --preset unseen`.)

For every arm and N: `adaptation.adapt` end to end (N expert episodes rendered from the baseline and the held-out
camera, baseline features, `--steps` Adam steps, then both metrics at the held-out camera on the baseline run's
evaluation configurations), timed. `none` (the baseline encoder unchanged) is run once: the floor (with
--floors, at every canonical camera: the zero-shot drop, which says whether a camera needs adapting at all). The
baseline camera's success is the baseline run's own (summary.json). "Episodes needed" is the smallest N whose
closed-loop success is >= baseline - 0.05, or None. --loss-options N: the finetune arm at N episodes with each
loss option (plain, normalize, action-consistency 0.5, both), measured against the plain loss. Writes results/adaptation_speed.json and
results/adaptation_speed.png (success vs N per arm, the floor and the baseline band).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from _common import command_line, machine, print_table, write_result  # noqa: E402
from tables import LINK, ci, fg, fn, fx, opening, run_name, section, table  # noqa: E402

from mjx_visuomotor.app.study.arms import SHORT_LABELS, WITHIN  # noqa: E402 - success within this of the baseline camera's
from mjx_visuomotor.sysinfo import repo_relative  # noqa: E402


def plot(rows: list[dict], floor: dict, baseline: float | None, camera: dict, path: pathlib.Path) -> None:
    from matplotlib.figure import Figure

    from mjx_visuomotor.learn import curve

    fig = Figure(figsize=(11, 4))
    ax, ax_t = fig.subplots(1, 2)
    for arm, color in (("maml", "tab:blue"), ("finetune", "tab:orange")):
        pts = sorted((r["episodes"], r["closed_loop_success"], *r["closed_loop_ci95"], r["adaptation_s"])
                     for r in rows if r["arm"] == arm)
        if not pts:
            continue
        n, y, lo, hi, t = zip(*pts)
        ax.plot(n, y, marker="o", color=color, label=arm)
        ax.fill_between(n, lo, hi, color=color, alpha=0.15)
        ax_t.plot(n, t, marker="o", color=color, label=arm)
    if floor.get("closed_loop_success") is not None:
        ax.axhline(floor["closed_loop_success"], color="0.5", ls=":", label="none (baseline encoder, moved camera)")
    if baseline is not None:
        ax.axhspan(baseline - WITHIN, baseline, color="tab:green", alpha=0.15)
        ax.axhline(baseline, color="tab:green", label="baseline camera (baseline run)")
    ax.set(xscale="log", xlabel="new episodes at the moved camera", ylabel="closed-loop task success", ylim=(0, 1.02),
           title=f"adaptation at az {camera['azimuth']:g} el {camera['elevation']:g} dist {camera['distance']:g}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax_t.set(xscale="log", xlabel="new episodes", ylabel="adaptation wall time, s (rendering included)",
             title="time")
    ax_t.grid(alpha=0.3)
    curve.save_png(fig, path)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--meta", type=pathlib.Path, required=True, help="a meta-train run folder")
    p.add_argument("--camera", type=int, default=None, help="canonical camera index (default: the run's test camera)")
    p.add_argument("--episodes", type=int, nargs="+", default=[1, 2, 5, 10, 20, 40])
    p.add_argument("--arms", nargs="+", default=["maml", "finetune"], choices=["maml", "finetune"])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--floors", action="store_true", help="also arm none at every canonical camera (zero-shot drop)")
    p.add_argument("--loss-options", type=int, default=None, metavar="N",
                   help="also the finetune arm at N episodes with each loss option")
    p.add_argument("--out", type=pathlib.Path, default=None, help="JSON path (default: results/adaptation_speed.json)")
    args = p.parse_args(argv)
    import mjx_visuomotor  # noqa: F401

    from mjx_visuomotor import cameras
    from mjx_visuomotor.app import adaptation, meta_train
    from mjx_visuomotor.learn import adapt

    m = meta_train.load(args.meta)
    cam_idx = args.camera if args.camera is not None else m.info["test_cameras"][0]
    camera = cameras.CameraConfig.from_dict(m.info["cameras"][cam_idx])
    if cam_idx in m.info["train_cameras"]:
        print(f"warning: camera {cam_idx} was a meta-training camera of {args.meta}", file=sys.stderr)
    base, meta_params = m.baseline, m.meta_params
    loss = {"normalize": m.config.meta.normalize, "action_weight": m.config.meta.action_weight}
    baseline = base.own_figures().get("closed_loop_success")

    def one(arm: str, n: int, at=None, loss=loss) -> dict:
        cfg = adapt.AdaptConfig(episodes=n, steps=args.steps if arm != "none" else 0, lr=args.lr,
                                eval_episodes=args.eval_episodes, **loss)
        r = adaptation.adapt(base, at or camera, cfg, arm=arm, meta_params=meta_params)
        row = {k: r.get(k) for k in ("arm", "episodes", "steps", "closed_loop_success", "closed_loop_ci95",
                                     "action_accuracy", "adaptation_s", "data_s", "targets_s", "fit_s", "step_ms",
                                     "compile_s", "loss_first", "loss_last", "eval_s")}
        print(f"  {arm} N={n}: success {row['closed_loop_success']}, accuracy {row['action_accuracy']:.3f}, "
              f"adaptation {row['adaptation_s']:.1f} s", flush=True)
        return row

    floors = []
    if args.floors:
        for i, c in enumerate(cameras.CANONICAL):
            floors.append({"camera_index": i, "camera": c.to_dict(), **one("none", 0, c)})
        print_table(floors, ["camera_index", "closed_loop_success", "action_accuracy"])
    floor = next((f for f in floors if f["camera_index"] == cam_idx), None) or one("none", 0)
    rows = [one(arm, n) for arm in args.arms for n in args.episodes]
    options = []
    if args.loss_options:
        for name, opt in (("plain", {"normalize": False, "action_weight": 0.0}),
                          ("normalize", {"normalize": True, "action_weight": 0.0}),
                          ("action 0.5", {"normalize": False, "action_weight": 0.5}),
                          ("normalize + action 0.5", {"normalize": True, "action_weight": 0.5})):
            options.append({"loss": name, **one("finetune", args.loss_options, loss=opt)})
        print_table(options, ["loss", "episodes", "closed_loop_success", "action_accuracy", "loss_first", "loss_last"])
    needed = {}
    for arm in args.arms:
        ok = [r for r in rows if r["arm"] == arm and baseline is not None
              and r["closed_loop_success"] >= baseline - WITHIN]
        best = min(ok, key=lambda r: r["episodes"]) if ok else None
        needed[arm] = None if best is None else {"episodes": best["episodes"], "adaptation_s": best["adaptation_s"]}
    print_table([floor, *rows], ["arm", "episodes", "steps", "closed_loop_success", "action_accuracy",
                                 "adaptation_s", "data_s", "fit_s", "eval_s"])
    print(f"baseline camera closed-loop success {baseline}; recovered (>= baseline - {WITHIN}): {needed}")
    payload = {"machine": machine(), "meta_run": repo_relative(args.meta), "camera_index": cam_idx, "camera": camera.to_dict(),
               "baseline_camera_success": baseline, "within": WITHIN, "floor": floor, "floors": floors, "loss_options": options,
               "rows": rows,
               "episodes_needed": needed, "argv": command_line()}
    png = write_result("adaptation_speed", payload, args.out)
    plot(rows, floor, baseline, camera.to_dict(), png)
    print(f"wrote {png}")
    return 0


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
COMMAND = "uv run python benchmarks/adaptation_speed.py --meta runs/meta-cpu --floors"  # docs' Regenerate line


def _doc_camera(c: dict | None) -> str:
    if not c:
        return "-"
    s = ", ".join(f"{k} {c[key]:g}" for k, key in (("az", "azimuth"), ("el", "elevation"), ("dist", "distance"),
                                                   ("fovy", "fovy"), ("roll", "roll")) if c.get(key) is not None
                  and (key != "roll" or c[key]))
    return s or "-"


@section("adaptation_speed.json")
def doc_section(d: dict, results: pathlib.Path) -> list[str]:
    """This script's section of docs/results, from its file d (results_doc.PAGES places it)."""
    argv = d.get("argv")
    cmd = ("uv run python benchmarks/adaptation_speed.py " + " ".join(argv)) if argv else COMMAND
    L = opening("## Adaptation speed at one held-out camera", ["adaptation_speed.json"], cmd, d.get("machine"))
    L += ["", f"Meta-training run `{run_name(d.get('meta_run'))}`; held-out camera {d.get('camera_index')} "
          f"({_doc_camera(d.get('camera'))}); one seed. Baseline camera's closed loop "
          f"{fx(d.get('baseline_camera_success'))}, "
          f"within {fx(d.get('within'))}.", ""]
    if (results / "adaptation_speed.png").is_file():
        L += [f"![Adaptation at a held-out camera]({LINK}/adaptation_speed.png)", ""]
    floors = d.get("floors") or ([d["floor"]] if d.get("floor") else [])
    if floors:
        L += ["### No adaptation, per canonical camera", "", "[lo, hi]: the stored interval.", ""]
        rows = [[f.get("camera_index"), _doc_camera(f.get("camera")),
                 ci(f.get("closed_loop_success"), f.get("closed_loop_ci95")),
                 fx(f.get("action_accuracy"), 3)] for f in floors]
        L += [table(["camera", "pose", "closed loop", "action accuracy"], rows), ""]
    rows = d.get("rows", [])
    if rows:
        arms = list(dict.fromkeys(r["arm"] for r in rows))
        ns = sorted({r["episodes"] for r in rows})
        by = {(r["arm"], r["episodes"]): r for r in rows}
        L += [f"### New episodes at camera {d.get('camera_index')}", "",
              "Adaptation seconds include rendering the new episodes.", ""]
        out = []
        for label, key, dig in (("closed loop", "closed_loop_success", 2), ("action accuracy", "action_accuracy", 3),
                                ("adaptation s", "adaptation_s", None)):
            for a in arms:
                out.append([SHORT_LABELS.get(a, a), label] + [
                    (fx(by[(a, n)].get(key), dig) if dig else fn(by[(a, n)].get(key))) if (a, n) in by else "-"
                    for n in ns])
        L += [table(["arm", "metric"] + [f"N = {n}" for n in ns], out), ""]
    need = d.get("episodes_needed") or {}
    if need:
        L += ["Episodes needed to come within the band of the baseline camera's closed loop (none: not in the grid):",
              "", table(["arm", "episodes", "adaptation s"],
                        [[SHORT_LABELS.get(a, a), v.get("episodes") if v.get("episodes") is not None else "none",
                          fn(v.get("adaptation_s"))] for a, v in need.items()]), ""]
    opts = d.get("loss_options") or []
    if opts:
        L += ["### Loss options", "",
              table(["loss", "arm", "N", "closed loop", "action accuracy", "adaptation s", "first loss", "last loss"],
                    [[o.get("loss"), SHORT_LABELS.get(o.get("arm"), o.get("arm")), o.get("episodes"),
                      ci(o.get("closed_loop_success"), o.get("closed_loop_ci95")), fx(o.get("action_accuracy"), 3),
                      fn(o.get("adaptation_s")), fg(o.get("loss_first")), fg(o.get("loss_last"))] for o in opts]), ""]
    return L


if __name__ == "__main__":
    sys.exit(main())
