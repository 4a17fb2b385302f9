"""Collection throughput end to end: simulate the expert, render hand + external views, write HDF5.

    uv run python benchmarks/collect_throughput.py [--episodes 20] [--cameras 6] [--size 84]

The acceptance dataset of the dataset issue: the 20 canonical object configurations x the 6 canonical
cameras (+ hand view) at 84x84, written, validated, re-rendered from the same cameras (must reproduce the
stored pixels exactly) and from 6 sampled cameras. Writes benchmarks/results/collect_throughput.json.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, print_table, write_json  # noqa: E402

from mjx_visuomotor import cameras, collect, data  # noqa: E402
from mjx_visuomotor.sim import env as envm, objects


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--cameras", type=int, default=6)
    p.add_argument("--size", type=int, default=84)
    p.add_argument("--workers", default="auto")
    p.add_argument("--backend", default="mujoco")
    args = p.parse_args(argv)
    workers = args.workers if args.workers == "auto" else int(args.workers)
    info = machine()
    print(f"machine: {info['cpu']} x{info['cores']}")
    oc = objects.canonical_object_configs()[: args.episodes]
    cams = list(cameras.CANONICAL[: args.cameras])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demos.hdf5"
        env_cfg = envm.EnvConfig(backend=args.backend)
        env = envm.make_env(env_cfg)
        collect.collect(Path(tmp) / "warmup.hdf5", oc[:1], cams, env_cfg,
                        collect.CollectConfig(image_size=args.size, render_workers=workers), progress=False, env=env)
        s = collect.collect(path, oc, cams, env_cfg, collect.CollectConfig(image_size=args.size,
                                                                           render_workers=workers), env=env)
        rows.append({"stage": "collect (sim + render + write)", "episodes": s["episodes"], "seconds": s["seconds"],
                     "episodes_per_s": s["episodes_per_s"], "frames_per_s": s["frames_per_s"],
                     "success_rate": s["success_rate"], "MB": s["bytes"] / 2**20})
        t = time.perf_counter()
        data.validate_dataset(path, deep=True)
        rows.append({"stage": "validate (deep, checksums)", "episodes": len(oc), "seconds": time.perf_counter() - t})
        same = Path(tmp) / "same.hdf5"
        r = collect.rerender(path, same, cams, render_workers=workers)
        identical = all(np.array_equal(data.read_episode(path, i).images[k], data.read_episode(same, i).images[k])
                        for i in range(len(oc)) for k in data.read_episode(path, i).images)
        frames = len(oc) * env_cfg.episode_length * (len(cams) + 1)
        rows.append({"stage": "rerender, same cameras", "episodes": len(oc), "seconds": r["seconds"],
                     "episodes_per_s": len(oc) / r["seconds"], "frames_per_s": frames / r["seconds"],
                     "identical": identical})
        new = Path(tmp) / "new.hdf5"
        r = collect.rerender(path, new, cameras.sample_camera_configs(1, len(cams)), render_workers=workers)
        rows.append({"stage": "rerender, sampled cameras", "episodes": len(oc), "seconds": r["seconds"],
                     "episodes_per_s": len(oc) / r["seconds"], "frames_per_s": frames / r["seconds"]})
        if hasattr(env, "close"):
            env.close()
    print_table(rows, ["stage", "episodes", "seconds", "episodes_per_s", "frames_per_s", "success_rate", "MB",
                       "identical"])
    out = write_json("collect_throughput", {"machine": info, "args": vars(args), "rows": rows})
    print(f"wrote {out}")
    if not identical:
        raise SystemExit("re-rendering with the original cameras did not reproduce the stored images")


if __name__ == "__main__":
    main()
