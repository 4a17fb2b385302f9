"""Adapting the external encoder to a moved camera from N new episodes, and scoring it there.

    result = adapt.adapt(base, camera, adapt.AdaptConfig(episodes=10), arm="maml", init=meta_theta, out_dir=...)

The arms share this one path and differ only in where the external encoder starts:
  maml      the meta-learned initialisation (`meta_train`);
  finetune  the baseline external encoder (isolates what meta-learning adds: same loss, same steps);
  none      no adaptation: the baseline encoder evaluated at the new camera (the floor every arm must beat).

Steps: (1) N expert episodes (object configurations from a seed no other stage uses) rendered from the baseline
and the new camera in one collection; (2) the frozen baseline's features of the baseline images (`views.targets`);
(3) `steps` clipped-Adam steps on random minibatches of the new camera's images with the meta-training loss
(`meta.view_loss`), the policy head and hand encoder frozen; (4) both metrics at the new camera, beside the
baseline run's at its own camera: closed-loop success on the baseline run's evaluation configurations, action
accuracy on its held-out episodes re-rendered from the new camera; (5) the adapted policy saved as a checkpoint
that `mjxv evaluate --checkpoint` reads.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mjx_visuomotor import cameras, interrupt
from mjx_visuomotor.learn import meta

ARMS = ("maml", "finetune", "none")
ADAPT_SEED_OFFSET = 4_000_037  # object configurations and noise of adaptation episodes


@dataclasses.dataclass(frozen=True)
class AdaptConfig:
    """episodes: new episodes at the moved camera (0 only with arm "none"); steps, lr, batch_size: the
    adaptation's clipped-Adam steps; normalize, action_weight: the loss (taken from the meta run when there is
    one); eval_episodes: closed-loop episodes at the new camera (0: skip)."""

    episodes: int = 10
    steps: int = 200
    lr: float = 1e-3
    batch_size: int = 64
    normalize: bool = False
    action_weight: float = 0.0
    eval_episodes: int = 100
    seed: int = 0
    tolerance: float = 0.02
    render_workers: int | str = "auto"

    def __post_init__(self):
        for name, lo in (("episodes", 0), ("steps", 0), ("batch_size", 1), ("eval_episodes", 0), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"AdaptConfig.{name}={v!r} must be an int >= {lo}")
        for name in ("lr", "tolerance"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"AdaptConfig.{name}={v!r} must be a finite number > 0")
        if isinstance(self.action_weight, bool) or not isinstance(self.action_weight, (int, float)) or \
                not math.isfinite(self.action_weight) or self.action_weight < 0:
            raise ValueError(f"AdaptConfig.action_weight={self.action_weight!r} must be a finite number >= 0")
        if not isinstance(self.normalize, bool):
            raise ValueError(f"AdaptConfig.normalize={self.normalize!r} must be a bool")


@functools.lru_cache(maxsize=16)
def make_adapt_step(loss_fn: meta.LossFn, lr: float) -> tuple[Any, Callable]:
    """(optimizer, jitted `step(theta, opt_state, frozen, batch) -> (theta, opt_state, loss)`); theta and
    opt_state donated. One compile per (loss, lr) whatever the number of episodes (batches have a fixed size)."""
    import jax
    import optax

    optimizer = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(lr))

    def step(theta, opt_state, frozen, batch):
        value, grads = jax.value_and_grad(loss_fn)(theta, frozen, batch)
        updates, opt_state = optimizer.update(grads, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state, value

    return optimizer, jax.jit(step, donate_argnums=(0, 1))


def fit(theta, frozen, views_, tg: dict, loss_fn: meta.LossFn, cfg: AdaptConfig, *, camera: int = 1,
        action: bool = False, progress: bool = False) -> tuple[Any, dict]:
    """`cfg.steps` Adam steps from theta on random minibatches of external camera `camera`'s states:
    (adapted theta, {"losses" per step, "step_ms", "compile_s"})."""
    import jax

    from mjx_visuomotor.learn import views as viewsm

    optimizer, step = make_adapt_step(loss_fn, float(cfg.lr))
    theta = jax.tree.map(lambda x: jax.numpy.array(x, copy=True), theta)  # donated below; the caller keeps its own
    opt_state = optimizer.init(theta)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 5_555]))
    losses, times, compile_s = [], [], None
    bar = _bar(cfg.steps, progress)
    try:
        for k in range(cfg.steps):
            idx = viewsm.sample_indices(rng, np.arange(views_.num_states), cfg.batch_size)
            t0 = time.perf_counter()
            theta, opt_state, value = step(theta, opt_state, frozen, viewsm.batch(views_, tg, camera, idx,
                                                                                   action=action))
            value = float(value)
            dt = time.perf_counter() - t0
            if compile_s is None:
                compile_s = dt  # the first call compiles
            else:
                times.append(dt)
            if not math.isfinite(value):
                raise FloatingPointError(f"adaptation step {k}: the loss is {value}")
            losses.append(value)
            if bar is not None:
                bar.update(1)
            interrupt.check()
    finally:
        if bar is not None:
            bar.close()
    return theta, {"losses": losses, "step_ms": 1000 * float(np.median(times)) if times else None,
                   "compile_s": compile_s}


def adaptation_data(base: dict, camera: cameras.CameraConfig, cfg: AdaptConfig, path: pathlib.Path, *,
                    progress: bool = False) -> dict:
    """N expert episodes, each rendered from the baseline camera (external_0) and the new one (external_1)."""
    from mjx_visuomotor import collect
    from mjx_visuomotor.sim import env as envm
    from mjx_visuomotor.sim import objects

    tcfg = base["train"]
    camera0 = tcfg.camera if tcfg is not None else cameras.BASELINE
    seed = (tcfg.seed if tcfg is not None else 0) + cfg.seed + ADAPT_SEED_OFFSET
    return collect.collect(path, objects.sample_object_configs(seed, cfg.episodes), [camera0, camera],
                           tcfg.env if tcfg is not None else envm.EnvConfig(),
                           collect.CollectConfig(image_size=base["image_size"], seed=seed,
                                                 render_workers=cfg.render_workers), overwrite=True,
                           progress=progress)


def baseline_figures(base: dict) -> dict:
    """The baseline run's own final metrics at its own camera (summary.json), for the side-by-side."""
    run = base.get("run")
    if run is None or not (run / "summary.json").is_file():
        return {}
    s = json.loads((run / "summary.json").read_text())
    return {"action_accuracy": s.get("action_accuracy"), "closed_loop_success": s.get("closed_loop_success"),
            "closed_loop_ci95": s.get("closed_loop_ci95"), "closed_loop_episodes": s.get("closed_loop_episodes"),
            "on_policy_accuracy": s.get("on_policy_accuracy")}


def heldout_at(base: dict, camera: cameras.CameraConfig, path: pathlib.Path, render_workers: int | str = "auto", *,
               progress: bool = False) -> pathlib.Path | None:
    """The baseline run's held-out episodes with an external view at `camera`: the file itself when it has one,
    else a re-rendered copy written (atomically) to `path`; None when the run kept no held-out episodes."""
    from mjx_visuomotor import collect, data
    from mjx_visuomotor.learn import train

    src = train.RunLayout(base["run"]).heldout if base.get("run") is not None else None
    if src is None or not src.is_file():
        return None
    if data.find_cameras(src, camera):
        return src
    return pathlib.Path(collect.rerender(src, path, [camera], image_size=base["image_size"],
                                         render_workers=render_workers, overwrite=True,
                                         progress=progress)["path"])


def evaluate_at(params: dict, base: dict, camera: cameras.CameraConfig, cfg: AdaptConfig, tmp: pathlib.Path, *,
                heldout: pathlib.Path | None = None, progress: bool = False) -> dict:
    """Both metrics of `params` at `camera`, with the baseline run's held-out episodes and evaluation configs.

    heldout: those episodes already re-rendered at `camera` (`heldout_at`), so that a study scoring many cells
    at one camera renders them once; default: re-rendered into tmp here."""
    from mjx_visuomotor import data
    from mjx_visuomotor.learn import evaluate, train
    from mjx_visuomotor.sim import env as envm

    tcfg = base["train"]
    size = base["image_size"]
    src = heldout
    if src is None:
        src = heldout_at(base, camera, tmp / "heldout.hdf5", cfg.render_workers, progress=progress)
    elif not data.find_cameras(src, camera):
        raise ValueError(f"evaluate_at: heldout={str(src)!r} has no external view at {camera}")
    acc = None
    if src is not None:
        acc = evaluate.action_accuracy(params, base["policy"], src, camera_config=camera, tolerance=cfg.tolerance,
                                       image_size=size)
    cl = None
    if cfg.eval_episodes:
        env = envm.make_env(tcfg.env if tcfg is not None else envm.EnvConfig())
        try:
            oc = train.eval_object_configs(tcfg, cfg.eval_episodes) if tcfg is not None else cfg.eval_episodes
            seed = train.eval_seed(tcfg) if tcfg is not None else evaluate.EVAL_SEED
            cl = evaluate.closed_loop_success(params, base["policy"], camera, oc, seed=seed, image_size=size,
                                              env=env, render_workers=cfg.render_workers, progress=progress)
        finally:
            if hasattr(env, "close"):
                env.close()
    return {"action_accuracy": acc, "closed_loop": cl}


def adapt(base: dict, camera: cameras.CameraConfig, cfg: AdaptConfig, *, arm: str, init: Any = None,
          out_dir: str | None = None, heldout: pathlib.Path | None = None, progress: bool = False,
          log: Callable[[str], None] | None = None) -> dict:
    """Run one arm at `camera` (see the module docstring). base: `meta_train.load_baseline`'s dict; init: the
    meta-learned theta (arm "maml"); heldout: see `evaluate_at`. Writes out_dir/{data/adapt.hdf5, checkpoint/,
    summary.json} when given."""
    import tempfile

    from mjx_visuomotor.data import atomic
    from mjx_visuomotor.learn import checkpoint, policy
    from mjx_visuomotor.learn import views as viewsm

    say = log or (lambda _: None)
    if arm not in ARMS:
        raise ValueError(f"arm={arm!r} must be one of {ARMS}")
    if arm == "maml" and init is None:
        raise ValueError("arm 'maml' needs the meta-learned initialisation (init=, from a meta-train run)")
    if arm != "none" and cfg.episodes < 1:
        raise ValueError(f"arm {arm!r} adapts from new episodes: episodes must be >= 1 (0 only with arm 'none')")
    if not isinstance(camera, cameras.CameraConfig):
        raise ValueError(f"camera must be a cameras.CameraConfig, got {type(camera).__name__}")
    out = pathlib.Path(out_dir) if out_dir is not None else None
    t_all = time.perf_counter()
    theta, frozen = meta.split_encoder(base["params"])
    timing: dict[str, Any] = {}
    fit_info: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="mjxv-adapt-") as tmpdir:
        tmp = pathlib.Path(tmpdir)
        if arm != "none":
            data_path = (out / "data" / "adapt.hdf5") if out is not None else tmp / "adapt.hdf5"
            data_path.parent.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            say(f"{arm}: {cfg.episodes} new episodes, rendered from the baseline and the new camera")
            adaptation_data(base, camera, cfg, data_path, progress=progress)
            timing["data_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            views_ = viewsm.ViewSet.load(data_path)
            tg = viewsm.targets(base["params"], base["policy"], views_, baseline=0)
            scale = tg["feature_scale"] if cfg.normalize else np.ones_like(tg["feature_scale"])
            frozen_l = {**frozen, "feature_scale": scale}
            loss_fn = meta.view_loss(base["policy"], float(cfg.action_weight))
            timing["targets_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            start = init if arm == "maml" else theta
            say(f"{arm}: {cfg.steps} Adam steps (lr {cfg.lr:g}, batch {cfg.batch_size}) on "
                f"{views_.num_states} states")
            theta, fit_info = fit(start, frozen_l, views_, tg, loss_fn, cfg, camera=1,
                                  action=cfg.action_weight > 0, progress=progress)
            timing["fit_s"] = time.perf_counter() - t0
        timing["adaptation_s"] = sum(timing.values())
        params = meta.join_encoder(theta, frozen)
        t0 = time.perf_counter()
        say(f"{arm}: evaluating at the new camera")
        metrics = evaluate_at(params, base, camera, cfg, tmp, heldout=heldout, progress=progress)
        timing["eval_s"] = time.perf_counter() - t0
    acc, cl = metrics["action_accuracy"], metrics["closed_loop"]
    result = {"arm": arm, "camera": camera.to_dict(), "episodes": cfg.episodes if arm != "none" else 0,
              "steps": cfg.steps if arm != "none" else 0,
              "action_accuracy": None if acc is None else acc["accuracy"],
              "action_accuracy_ci95": None if acc is None else list(acc["accuracy_ci"]),
              "closed_loop_success": None if cl is None else cl["success_rate"],
              "closed_loop_ci95": None if cl is None else list(cl["success_ci"]),
              "closed_loop_episodes": None if cl is None else cl["episodes"],
              "on_policy_accuracy": None if cl is None else cl["on_policy"]["accuracy"],
              "on_policy_ci95": None if cl is None else list(cl["on_policy"]["accuracy_ci"]),
              "baseline_camera": baseline_figures(base), "baseline": str(base["checkpoint"]),
              "loss_first": fit_info.get("losses", [None])[0], "loss_last": fit_info.get("losses", [None])[-1],
              "step_ms": fit_info.get("step_ms"), "compile_s": fit_info.get("compile_s"),
              **{k: round(v, 3) for k, v in timing.items()}, "seconds": round(time.perf_counter() - t_all, 3),
              "config": dataclasses.asdict(cfg)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        m = {"round": None, "policy": policy.config_to_dict(base["policy"]), "image_size": base["image_size"],
             "adapt": {k: v for k, v in result.items()}}
        if base["train"] is not None:
            m["train"] = json.loads(json.dumps(base["train"].to_dict()))
        checkpoint.save(out / "checkpoint", {"params": params}, m, overwrite=True)
        result["checkpoint"] = str(out / "checkpoint")
        atomic.write_text(out / "summary.json", json.dumps({**result, "loss_curve": fit_info.get("losses")},
                                                           indent=2) + "\n")
    return result


def _bar(total: int, enabled: bool):
    if not enabled or total <= 0:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="adapt", unit="step", leave=False)
