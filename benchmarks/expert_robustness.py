"""Expert success off its own path: vs executed-action noise, and taking over after a random start.

    uv run python benchmarks/expert_robustness.py [--configs 200] [--seeds 0 1] [--noise-cm 0 0.5 1 2] [--quick]

DAgger asks the expert for labels at the states a learner reaches, so the expert must recover from them. Noise:
Gaussian, std per axis on the executed xyz at every control step, labels clean (`rollout.rollout`, C backend,
no rendering); object configurations `objects.sample_object_configs(seed, configs)`, noise seeded by `seed`.
Takeover: the first `--random-steps` control steps are uniform random actions in the workspace box with a
random gripper, then the expert runs to the end of the 80-step episode. Success = `success` after the last
step. Writes benchmarks/results/expert_robustness.json (expert_robustness_quick.json with --quick).

Measured (2 cores, 200 configs, seeds 0/1): this expert 0 cm 100/100%, 0.5 cm 100/100%, 1 cm 98.5/98.5%,
2 cm 90.5/89%; takeover after 20 random steps 100/100%. The expert before the recovery rules: 100/100%,
98.5/99.5%, 55.5/64%, 6/7.5%; takeover 100/100%.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import machine, print_table, write_json  # noqa: E402
from tables import fx, opening, listed, section, table  # noqa: E402

from mjx_visuomotor import rollout as ro  # noqa: E402
from mjx_visuomotor.sim import env as envm, objects  # noqa: E402


def noisy_success(env, object_configs, noise: float, seed: int) -> np.ndarray:
    """(B,) success of the expert with `noise` (m, std per axis) on the executed xyz."""
    res = ro.rollout(env, None, [], object_configs, action_noise=noise, seed=seed, record_images=False)
    return res.success[:, -1]


def takeover_success(env, object_configs, random_steps: int, seed: int) -> np.ndarray:
    """(B,) success when the first `random_steps` control steps are random actions and the rest the expert's."""
    res = ro.rollout(env, None, [], object_configs, seed=seed, random_steps=random_steps, record_images=False)
    return res.success[:, -1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--configs", type=int, default=200)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--noise-cm", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0])
    p.add_argument("--random-steps", type=int, default=20)
    p.add_argument("--quick", action="store_true", help="40 configs, seed 0 only (a smoke run)")
    args = p.parse_args()
    if args.quick:
        args.configs, args.seeds = 40, [0]
    if not 1 <= args.configs <= 10_000:
        p.error(f"--configs={args.configs} must be in [1, 10000]")
    if any(not 0 <= n <= 10 for n in args.noise_cm):
        p.error(f"--noise-cm={args.noise_cm} must each be in [0, 10] cm")
    env = envm.make_env(envm.EnvConfig(backend="mujoco"))
    if not 0 <= args.random_steps < env.cfg.episode_length:
        p.error(f"--random-steps={args.random_steps} must be in [0, {env.cfg.episode_length})")

    rows = []
    for seed in args.seeds:
        oc = objects.sample_object_configs(seed, args.configs)
        for noise_cm in args.noise_cm:
            t = time.perf_counter()
            s = noisy_success(env, oc, noise_cm / 100, seed)
            rows.append({"case": f"noise {noise_cm:g} cm", "seed": seed, "configs": len(s),
                         "success": float(s.mean()), "seconds": time.perf_counter() - t})
        t = time.perf_counter()
        s = takeover_success(env, oc, args.random_steps, seed)
        rows.append({"case": f"takeover after {args.random_steps} random steps", "seed": seed, "configs": len(s),
                     "success": float(s.mean()), "seconds": time.perf_counter() - t})
    env.close()
    print_table(rows, ["case", "seed", "configs", "success", "seconds"])
    name = "expert_robustness_quick" if args.quick else "expert_robustness"
    path = write_json(name, {"machine": machine(), "args": vars(args), "episode_length": 80, "rows": rows})
    print(f"wrote {path}")


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
COMMAND = "uv run python benchmarks/expert_robustness.py"  # docs' Regenerate line


@section("expert_robustness.json")
def doc_section(d: dict, results: pathlib.Path) -> list[str]:
    """This script's section of docs/results, from its file d (results_doc.PAGES places it)."""
    L = opening("## Expert robustness", ["expert_robustness.json"], COMMAND, d.get("machine"))
    rows = d.get("rows", [])
    cases = list(dict.fromkeys(r["case"] for r in rows))
    seeds = sorted({r["seed"] for r in rows})
    by = {(r["case"], r["seed"]): r for r in rows}
    n = sorted({r.get("configs") for r in rows if r.get("configs") is not None})
    L += ["", f"Scripted expert's success over {listed(n)} object configurations per seed, episodes of "
          f"{d.get('episode_length')} control steps.", ""]
    L += [table(["case"] + [f"seed {s}" for s in seeds],
                [[c] + [fx(by[(c, s)].get("success"), 3) if (c, s) in by else "-" for s in seeds] for c in cases]), ""]
    return L


if __name__ == "__main__":
    main()
