"""`mjxv`: the command line. Thin: parse arguments, call the library, print a summary."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time


def _cmd_scene(args) -> int:
    from mjx_visuomotor.sim import scene

    path = scene.write_mjcf(args.out)
    m = scene.build_model()
    print(f"wrote {path} (nq={m.nq}, nu={m.nu}, ngeom={m.ngeom}, contact pairs={m.npair}, hash {scene.model_hash(m)})")
    return 0


def _cmd_expert(args) -> int:
    import jax
    import numpy as np

    from mjx_visuomotor.sim import env as envm, expert, objects

    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {args.episodes}")
    oc = (objects.canonical_object_configs() if args.canonical
          else objects.sample_object_configs(args.seed, args.episodes))
    cfg = envm.EnvConfig(backend=args.backend)
    env = envm.make_env(cfg)
    t = time.perf_counter()
    state = env.reset(jax.random.PRNGKey(args.seed), oc)
    final, traj = envm.rollout(env, state, expert.expert_action)
    dt = time.perf_counter() - t
    success = np.asarray(final.success)
    lifted = np.asarray(traj["lifted"]).any(axis=0)
    summary = {"backend": env.backend, "episodes": len(oc), "success_rate": float(success.mean()),
               "lifted_rate": float(lifted.mean()), "seconds": round(dt, 2),
               "control_steps": int(len(oc) * cfg.episode_length)}
    print(json.dumps(summary, indent=2))
    if not success.all():
        print(f"failed episodes: {np.where(~success)[0].tolist()}", file=sys.stderr)
    return 0


def _camera_set(name: str, n: int, seed: int):
    from mjx_visuomotor import cameras

    if name == "canonical":
        return list(cameras.CANONICAL)
    if name == "baseline":
        return [cameras.BASELINE]
    if name == "sampled":
        return list(cameras.sample_camera_configs(seed, n))
    raise SystemExit(f"--cameras must be canonical, baseline or sampled, got {name!r}")


def _cmd_collect(args) -> int:
    from mjx_visuomotor import collect
    from mjx_visuomotor.sim import env as envm, objects

    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {args.episodes}")
    oc = (objects.canonical_object_configs()[: args.episodes] if args.canonical
          else objects.sample_object_configs(args.seed, args.episodes))
    summary = collect.collect(args.out, oc, _camera_set(args.cameras, args.n_cameras, args.seed),
                              envm.EnvConfig(backend=args.backend),
                              collect.CollectConfig(image_size=args.size, action_noise=args.noise, seed=args.seed,
                                                    render_workers=args.workers),
                              append=args.append, dagger_round=args.round)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_rerender(args) -> int:
    from mjx_visuomotor import collect

    summary = collect.rerender(args.src, args.out, _camera_set(args.cameras, args.n_cameras, args.seed),
                               image_size=args.size, render_workers=args.workers)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_render_grid(args) -> int:
    from mjx_visuomotor.figures import render_grid

    path = render_grid.write_render_grid(args.out, size=args.size)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mjxv", description="Meta-learning for multi-view visuomotor systems on MuJoCo/MJX.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scene", help="write the generated scene as MJCF for inspection")
    s.add_argument("--out", type=pathlib.Path, default=pathlib.Path("assets/pick_place_scene.xml"))
    s.set_defaults(func=_cmd_scene)

    s = sub.add_parser("expert", help="run the scripted expert closed-loop and report its success rate")
    s.add_argument("--episodes", type=int, default=20)
    s.add_argument("--canonical", action="store_true", help="use the 20 canonical object configurations")
    s.add_argument("--backend", choices=["auto", "mujoco", "mjx"], default="auto")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=_cmd_expert)

    s = sub.add_parser("collect", help="record expert demonstrations (images + full simulator states) to HDF5")
    s.add_argument("--out", type=pathlib.Path, default=pathlib.Path("data/demos.hdf5"))
    s.add_argument("--episodes", type=int, default=20)
    s.add_argument("--canonical", action="store_true", help="the canonical object configurations (up to 20)")
    s.add_argument("--cameras", default="canonical", help="canonical (6) | baseline | sampled")
    s.add_argument("--n-cameras", type=int, default=6, help="with --cameras sampled")
    s.add_argument("--size", type=int, default=84, help="image height = width (px)")
    s.add_argument("--noise", type=float, default=0.0, help="std of executed-action noise (m); labels stay clean")
    s.add_argument("--backend", choices=["auto", "mujoco", "mjx"], default="auto")
    s.add_argument("--workers", default="auto", help="render processes (1, 2, ... or auto)")
    s.add_argument("--append", action="store_true", help="append to an existing file (crash-safe)")
    s.add_argument("--round", type=int, default=0, help="DAgger round recorded with the episodes")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=_cmd_collect)

    s = sub.add_parser("rerender", help="re-render a dataset's stored states from new external cameras")
    s.add_argument("src", type=pathlib.Path)
    s.add_argument("--out", type=pathlib.Path, required=True)
    s.add_argument("--cameras", default="sampled", help="canonical | baseline | sampled")
    s.add_argument("--n-cameras", type=int, default=6)
    s.add_argument("--size", type=int, default=None)
    s.add_argument("--workers", default="auto")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=_cmd_rerender)

    s = sub.add_parser("render-grid", help="PNG of the 6 canonical external views + the hand view of one state")
    s.add_argument("--out", type=pathlib.Path, default=pathlib.Path("assets/render_grid.png"))
    s.add_argument("--size", type=int, default=256)
    s.set_defaults(func=_cmd_render_grid)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "workers", None) not in (None, "auto"):
        try:
            args.workers = int(args.workers)
        except ValueError:
            raise SystemExit(f"--workers must be an integer or 'auto', got {args.workers!r}") from None
    try:
        return args.func(args)
    except ValueError as e:  # validation errors from the library: one clear line, no traceback
        print(f"mjxv {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
