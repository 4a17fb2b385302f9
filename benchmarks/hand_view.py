"""What the hand camera sees of the task, per lens: the share of starts and of expert-episode steps with the cube's
and the target's centre inside its image. The measurement behind `sim.tasks`.

    uv run python benchmarks/hand_view.py [--episodes 40] [--seed 7] [--fovy 75 45 30 20 15 10]

The expert (C backend, no rendering) runs `--episodes` object configurations of `--seed`; at every visited state
the cube's and the target's body centres are projected into the hand camera (MuJoCo's camera frame: it looks
along -z) and counted visible when inside the square image of that fovy. The pose of the camera does not depend on
its fovy, so one rollout serves every lens. Writes benchmarks/results/hand_view.json.

Measured (40 episodes, seed 7): fovy 75 (task wide_hand): cube at 100% of starts, target 100%; 15 (narrow_hand):
cube 5%, target 12% of starts, the cube in view at 56% of steps.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import mujoco
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import command_line, print_table, write_json  # noqa: E402
from tables import fn, fx, opening, section, table  # noqa: E402

from mjx_visuomotor import rollout as ro  # noqa: E402
from mjx_visuomotor.sim import env as envm, objects, scene  # noqa: E402
from mjx_visuomotor.sim.state import STATE_SPEC  # noqa: E402


def camera_coordinates(model: mujoco.MjModel, states: np.ndarray) -> dict[str, np.ndarray]:
    """{"cube", "target": (B, T, 3)} body centres in the hand camera's frame at every (B, T) state vector."""
    d = mujoco.MjData(model)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, scene.HAND_CAMERA)
    bodies = {k: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, k) for k in ("cube", "target")}
    out = {k: np.zeros(states.shape[:2] + (3,)) for k in bodies}
    for b in range(states.shape[0]):
        for t in range(states.shape[1]):
            mujoco.mj_setState(model, d, states[b, t], STATE_SPEC)
            mujoco.mj_forward(model, d)
            c, rot = d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3)
            for k, i in bodies.items():
                out[k][b, t] = (d.xpos[i] - c) @ rot
    return out


def in_view(p: np.ndarray, fovy: float) -> np.ndarray:
    """(..., 3) camera-frame points -> inside the square image of vertical field of view `fovy` (deg)."""
    h = np.tan(np.deg2rad(fovy / 2))
    depth = -p[..., 2]
    return (depth > 0) & (np.abs(p[..., 0]) < h * depth) & (np.abs(p[..., 1]) < h * depth)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--fovy", type=float, nargs="+", default=[75, 45, 30, 20, 15, 10])
    args = ap.parse_args(argv)
    if args.episodes < 1 or any(not 1 <= f <= 170 for f in args.fovy):
        ap.error(f"--episodes must be >= 1 and every --fovy in [1, 170] deg, got {args.episodes} and {args.fovy}")
    env = envm.make_env(envm.EnvConfig(backend="mujoco"))
    res = ro.rollout(env, None, [], objects.sample_object_configs(args.seed, args.episodes), record_images=False)
    coords = camera_coordinates(env.model, res.states)
    rows = []
    for fovy in args.fovy:
        row = {"fovy": fovy}
        for k, p in coords.items():
            v = in_view(p, fovy)
            row[f"{k}_at_start"] = float(v[:, 0].mean())
            row[f"{k}_steps_in_view"] = float(v.mean())
        rows.append(row)
    print(f"expert success {res.success[:, -1].mean():.2f} on {args.episodes} episodes of seed {args.seed}")
    print_table(rows, list(rows[0]))
    path = write_json("hand_view", {"argv": command_line(argv), "episodes": args.episodes, "seed": args.seed,
                                    "expert_success": float(res.success[:, -1].mean()), "rows": rows})
    print(f"wrote {path}")


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
@section("hand_view.json")
def doc_section(d: dict, results: pathlib.Path) -> list[str]:
    """This script's section of docs/results, from its file d (results_doc.PAGES places it)."""
    cmd = f"uv run python benchmarks/hand_view.py {' '.join(d.get('argv', []))}".strip()
    L = opening("## What the hand camera sees of the task, per lens", ["hand_view.json"], cmd,
                (d.get("provenance") or {}).get("machine"))
    L += ["", f"Share of {d.get('episodes')} expert episodes (object seed {d.get('seed')}) whose cube / target centre "
          f"is inside the hand camera's image at the start pose, and over every step (`sim.tasks`: wide_hand is 75 "
          f"deg, narrow_hand 15).", ""]
    L += [table(["hand fovy (deg)", "cube at start", "target at start", "cube, steps in view", "target, steps in view"],
                [[fn(r["fovy"]), fx(r["cube_at_start"]), fx(r["target_at_start"]), fx(r["cube_steps_in_view"]),
                  fx(r["target_steps_in_view"])] for r in d.get("rows", [])]), ""]
    return L


if __name__ == "__main__":
    main()
