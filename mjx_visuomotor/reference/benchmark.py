"""Throughput of the PyBullet reference, measured the way the project's benchmarks measure MuJoCo/MJX.

    uv run python -m mjx_visuomotor.reference.benchmark [--out benchmarks/results/pybullet_reference.json]

* physics: raw `stepSimulation` of the scene (cube on the table, arm holding its pose), and control steps
  through `PyBulletEnv` (controller + `substeps` physics steps, expert actions) for a few batch sizes;
* rendering: TinyRenderer frames/s at 84x84 (and other sizes) from the baseline external and the hand camera;
* collection: expert episodes/s (`episode_length` control steps) with and without rendering the external and
  hand cameras at 84x84 every step, as a data collector does.
PyBullet runs each client on one thread; batches are clients stepped one after another in one process.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from mjx_visuomotor import cameras
from mjx_visuomotor.data import atomic
from mjx_visuomotor.sim import env as envm, expert, objects, scene
from mjx_visuomotor.reference import pybullet_scene as pbs


def _rate(fn, n: int, repeats: int = 3) -> float:
    """Best-of-`repeats` rate (calls/s) of `n` calls of `fn` after one warm-up call."""
    fn()
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = max(best, n / (time.perf_counter() - t))
    return best


def physics(raw_steps: int = 2000) -> list[dict]:
    s = pbs.PyBulletScene()
    oc = objects.canonical_object_configs()[0]
    s.set_state(scene.HOME_QPOS, [scene.GRIPPER_OPEN] * 2, [oc[0], oc[1], scene.SceneConfig().cube_half_size],
                [1, 0, 0, 0], oc[3:5])
    raw = _rate(lambda: pbs.p.stepSimulation(physicsClientId=s.client), raw_steps)
    scene_step = _rate(s._substep, raw_steps)
    s.close()
    return [{"what": "stepSimulation (raw engine)", "batch": 1, "physics_steps_per_s": raw},
            {"what": "scene physics step (+ gripper servo, cube weight)", "batch": 1,
             "physics_steps_per_s": scene_step}]


def control(batches=(1, 16), steps: int = 20) -> list[dict]:
    cfg = envm.EnvConfig(backend="mujoco")
    policy = jax.jit(expert.expert_action)
    rows = []
    for b in batches:
        env = pbs.PyBulletEnv(cfg)
        holder = {"s": env.reset(jax.random.PRNGKey(0), objects.sample_object_configs(0, b))}

        def one(env=env, holder=holder):
            holder["s"] = env.step(holder["s"], np.asarray(policy(holder["s"])))

        rate = _rate(one, steps, repeats=2)
        env.close()
        rows.append({"what": "PyBulletEnv.step (controller + substeps, expert actions)", "batch": b,
                     "control_steps_per_s": rate * b, "physics_steps_per_s": rate * b * cfg.substeps})
    return rows


def render(sizes=(64, 84, 128), frames: int = 40) -> list[dict]:
    s = pbs.PyBulletScene()
    oc = objects.canonical_object_configs()[0]
    s.set_state(scene.HOME_QPOS, [scene.GRIPPER_OPEN] * 2, [oc[0], oc[1], scene.SceneConfig().cube_half_size],
                [1, 0, 0, 0], oc[3:5])
    rows = []
    for size in sizes:
        for camera in (cameras.BASELINE, scene.HAND_CAMERA):
            rate = _rate(lambda camera=camera, size=size: s.render(camera, size, size), frames)
            rows.append({"what": "TinyRenderer getCameraImage (rgb + segmentation)", "width": size, "height": size,
                         "camera": "external" if camera is cameras.BASELINE else "hand", "frames_per_s": rate})
    s.close()
    return rows


def collection(episodes: int = 4, size: int = 84, n_cameras: int = 6, with_images=(False, True)) -> list[dict]:
    """Expert episodes/s; with images, the first `n_cameras` canonical external cameras and the hand camera
    are rendered at `size` x `size` every control step (the project's collector renders the same views)."""
    cfg = envm.EnvConfig(backend="mujoco")
    views = list(cameras.CANONICAL[:n_cameras]) + [scene.HAND_CAMERA]
    policy = jax.jit(expert.expert_action)
    oc = objects.canonical_object_configs()[:episodes]
    env = pbs.PyBulletEnv(cfg)
    rows = []
    for images in with_images:
        def run(images=images):
            state = env.reset(jax.random.PRNGKey(0), oc)
            for _ in range(cfg.episode_length):
                if images:
                    for sc in env.scenes[:episodes]:
                        for view in views:
                            sc.render(view, size, size)
                state = env.step(state, np.asarray(policy(state)))
            return state

        run()  # warm-up (compiles the controller/expert for this batch)
        t = time.perf_counter()
        final = run()
        dt = time.perf_counter() - t
        frames = episodes * cfg.episode_length * len(views) if images else 0
        rows.append({"what": "expert episodes" + (f" + {n_cameras} external and the hand camera at {size}x{size} every "
                                                   "step" if images else " (physics + controller only)"),
                     "episodes": episodes, "episode_length": cfg.episode_length, "views": len(views) if images else 0,
                     "width": size if images else None, "height": size if images else None,
                     "episodes_per_s": episodes / dt, "frames_per_s": frames / dt if images else None,
                     "success": int(np.asarray(final.success).sum())})
    env.close()
    return rows


def machine() -> dict:
    from mjx_visuomotor.sysinfo import machine_info

    return machine_info()


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="benchmarks/results/pybullet_reference.json")
    ap.add_argument("--episodes", type=int, default=4, help="episodes per collection measurement")
    ap.add_argument("--cameras", type=int, default=6, help="external cameras rendered per step when collecting")
    ap.add_argument("--size", type=int, default=84, help="collection image size")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke test)")
    args = ap.parse_args(argv)
    quick = args.quick
    t0 = time.perf_counter()
    sections = {"physics": physics(200 if quick else 2000),
                "control": control((1, 4) if quick else (1, 16), 5 if quick else 20),
                "render": render((84,) if quick else (64, 84, 128), 5 if quick else 40),
                "collection": collection(1 if quick else args.episodes, args.size, args.cameras)}
    from mjx_visuomotor.sysinfo import provenance

    result = {"machine": machine(), "pybullet_config": dataclasses.asdict(pbs.PyBulletConfig()),
              "rows": [{"section": k, **row} for k, rs in sections.items() for row in rs],
              "wall_s": time.perf_counter() - t0, "provenance": provenance()}
    out = atomic.write_text(args.out, json.dumps(result, indent=2, default=float))
    for row in result["rows"]:
        rate = {k: v for k, v in row.items() if k.endswith("_per_s") and v is not None}
        print(f"{row['section']:10s} {row['what'][:70]:70s} " + " ".join(f"{k}={v:,.1f}" for k, v in rate.items()))
    print(f"wrote {out} ({result['wall_s']:.1f} s)")
    return result


if __name__ == "__main__":
    main()
