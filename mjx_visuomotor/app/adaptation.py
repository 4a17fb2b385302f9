"""Adapting a baseline to a moved camera from N new episodes, and scoring it there: the one path every arm of
`mjxv adapt` and the study's fine-tune / MAML / zero-shot cells share.

    run = meta_train.load("runs/meta-cpu")
    result = adaptation.adapt(run.baseline, camera, adapt.AdaptConfig(episodes=5, rule="inner"), arm="maml",
                              meta_params=run.meta_params, out_dir=...)

The arms differ only in where the external encoder starts:
  maml      the meta-learned initialisation (`meta_train`);
  finetune  the baseline external encoder (isolates what meta-learning adds: same loss, same steps);
  none      no adaptation: the baseline encoder evaluated at the new camera (the floor every arm must beat).
and in the rule (`AdaptConfig.rule`): "inner" runs the meta run's own inner loop (its K steps and rates, so MAML is
meta-tested as it was meta-trained; with arm finetune the same K steps from the baseline encoder), "adam" runs
`steps` clipped-Adam steps (longer fine-tuning).

Steps: (1) N expert episodes (object configurations from the adaptation stage's seed, `seeding.Stage.ADAPT`)
rendered from the baseline and the new camera in one collection (reused when data_path already holds them: data_reused); (2) the frozen baseline's features of the
baseline images (`views.targets`); (3) `adapt.inner_fit` or `adapt.fit` on the new camera's images; (4) both
metrics at the new camera through `BaselineRun.score`, beside the baseline run's at its own camera: closed loop
on the baseline run's evaluation configurations, action accuracy on its held-out episodes re-rendered from the
new camera (and the same for each `AdaptConfig.snapshots` step count); (5) the adapted policy saved as a
checkpoint that `mjxv evaluate --checkpoint` reads. Time is reported split into data (collecting and rendering
the new episodes, then the targets) and adaptation compute (compile apart).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mjx_visuomotor import cameras, seeding
from mjx_visuomotor.app.baseline import BaselineRun
from mjx_visuomotor.learn import adapt as adaptm, meta

ARMS = ("maml", "finetune", "none")


def data_seed(base: BaselineRun, seed: int) -> int:
    """The seed of the new episodes' object configurations and noise: the baseline's seed, the cell's seed, the
    adaptation stage (so every arm of one seed sees the same N configurations)."""
    return seeding.stage_seed(base.seed + seed, seeding.Stage.ADAPT)


def scratch_config(train, camera: cameras.CameraConfig, episodes: int, seed: int, *, rounds: int = 2,
                   epochs: int | None = None):
    """The scratch arm's `dagger.TrainConfig` (the paper's "without meta-learning": perception and policy retrained
    from nothing at the new camera): `train` (the baseline's) at `camera`, on `episodes` expert-labelled episodes in
    all (BC on the first ceil(N / R) expert demos, then R - 1 DAgger rounds sharing the rest), with the adaptation
    arms' object configurations for `seed` (`data_seed`); no closed-loop evaluation inside (callers score every arm
    alike, through `BaselineRun.score`)."""
    from mjx_visuomotor.learn import dagger

    rounds = max(1, min(rounds, episodes))
    per = episodes // rounds if rounds > 1 else 0
    demos = episodes - (rounds - 1) * per
    return dataclasses.replace(
        train, camera=camera, demos=demos, rounds=rounds, episodes_per_round=per, epochs=epochs or train.epochs,
        batch_size=min(train.batch_size, demos * train.env.episode_length), beta=dagger.LinearBeta(max(1, rounds - 1)),
        seed=seeding.stage_seed(train.seed + seed, seeding.Stage.ADAPT), heldout_episodes=1, eval_episodes=0,
        keep_checkpoints=1)


def adaptation_data(base: BaselineRun, camera: cameras.CameraConfig, cfg: adaptm.AdaptConfig, path: pathlib.Path, *,
                    progress: bool = False) -> dict:
    """N expert episodes, each rendered from the baseline camera (external_0) and the new one (external_1)."""
    from mjx_visuomotor import collect
    from mjx_visuomotor.sim import objects

    seed = data_seed(base, cfg.seed)
    return collect.collect(path, objects.sample_object_configs(seed, cfg.episodes), [base.camera, camera],
                           base.env_config, collect.CollectConfig(image_size=base.image_size, seed=seed,
                                                                  render_workers=cfg.render_workers),
                           overwrite=True, progress=progress)


def adapt(base: BaselineRun, camera: cameras.CameraConfig, cfg: adaptm.AdaptConfig, *, arm: str,
          meta_params: Any = None, out_dir: str | None = None, heldout: pathlib.Path | None = None,
          data_path: pathlib.Path | None = None, progress: bool = False,
          log: Callable[[str], None] | None = None, videos=None, controls=()) -> dict:
    """Run one arm at `camera` (see the module docstring); meta_params: the meta run's {"theta", "lrs"} (arm "maml",
    and rule "inner" with any arm); heldout: the baseline's held-out episodes already rendered at `camera`
    (`BaselineRun.heldout_at`), so that a study scoring many cells at one camera renders them once (default:
    rendered here); data_path: where the new episodes are (or go): a complete file there is reused, so that arms
    of one (camera, seed, N) share their episodes (data_s is then 0). Writes out_dir/{data/adapt.hdf5,
    checkpoint/, summary.json} when given; videos: an `on_rollout` callback (`video.EpisodeVideos`) that sees the
    adapted system's closed-loop episodes; controls: view controls scored on the same closed-loop episodes (each
    snapshot too). Returns the result: both metrics (and per snapshot), the time split."""
    say = log or (lambda _: None)
    controls = _check(arm, meta_params, cfg, camera, base, controls)
    out = pathlib.Path(out_dir) if out_dir is not None else None
    t_all = time.perf_counter()
    theta, frozen = meta.split_encoder(base.params) if arm != "none" else (None, None)
    timing: dict[str, Any] = {}
    fit_info: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="mjxv-adapt-") as tmpdir:
        tmp = pathlib.Path(tmpdir)
        if arm != "none":
            if data_path is None:
                data_path = (out / "data" / "adapt.hdf5") if out is not None else tmp / "adapt.hdf5"
            start = {"theta": meta_params["theta"] if arm == "maml" else theta,
                     "lrs": None if meta_params is None else meta_params["lrs"]}
            theta, fit_info = _fit(base, camera, cfg, arm, start, frozen, data_path, timing, progress, say)
        reused = timing.pop("data_reused", False)
        timing["adaptation_s"] = sum(timing.values())
        params = meta.join_encoder(theta, frozen) if arm != "none" else base.params
        t0 = time.perf_counter()
        say(f"{arm}: evaluating at the new camera")
        if heldout is None:
            heldout = base.heldout_at(camera, tmp / "heldout.hdf5", cfg.render_workers, progress=progress)
        score = base.score(params, camera, heldout=heldout, episodes=cfg.eval_episodes, tolerance=cfg.tolerance,
                           render_workers=cfg.render_workers, progress=progress, on_rollout=videos,
                           controls=controls)
        snapshots = [{"steps": k, **_metrics(base.score(meta.join_encoder(t, frozen), camera, heldout=heldout,
                                                        episodes=cfg.eval_episodes, tolerance=cfg.tolerance,
                                                        render_workers=cfg.render_workers, controls=controls))}
                     for k, t in fit_info.get("snapshots", {}).items()]
        timing["eval_s"] = time.perf_counter() - t0
    result = {"arm": arm, "camera": camera.to_dict(), "episodes": cfg.episodes if arm != "none" else 0,
              "rule": cfg.rule if arm != "none" else None, "steps": fit_info.get("steps", cfg.steps) if arm != "none"
              else 0, **_metrics(score), "baseline_camera": base.own_figures(), "baseline": str(base.checkpoint),
              "loss_first": fit_info.get("losses", [None])[0], "loss_last": fit_info.get("losses", [None])[-1],
              "step_ms": fit_info.get("step_ms"), "compile_s": fit_info.get("compile_s"),
              "compute_s": None if fit_info.get("compute_s") is None else round(fit_info["compute_s"], 3),
              **{k: round(v, 3) for k, v in timing.items()}, "data_reused": reused,
              "seconds": round(time.perf_counter() - t_all, 3),
              "snapshots": snapshots, "config": dataclasses.asdict(cfg)}
    if out is not None:
        _save(base, params, result, fit_info, out)
    return result


def scratch(base: BaselineRun, camera: cameras.CameraConfig, episodes: int, seed: int, run_dir: pathlib.Path, *,
            eval_episodes: int, heldout: pathlib.Path | None = None, render_workers: int | str = "auto",
            rounds: int = 2, epochs: int | None = None, train=None, resume: bool = False, controls=()) -> dict:
    """The scratch arm at `camera`: BC + DAgger from nothing (`scratch_config` of `train`, default the baseline's)
    in run_dir (resumed with `resume`), scored like every other arm, by the baseline run (`BaselineRun.score`: its
    closed-loop configurations, its held-out episodes re-rendered at `camera`; heldout: already rendered there).
    Returns adapt's metric fields, the final training loss and the time split (fit_s: collecting, rendering and
    training; eval_s)."""
    from mjx_visuomotor.app import baseline as baselinem

    tcfg = scratch_config(base.train if train is None else train, camera, episodes, seed, rounds=rounds,
                          epochs=epochs)
    t0 = time.perf_counter()
    summary = baselinem.train_baseline(tcfg, run_dir, resume=resume, progress=False, log=None)
    trained = baselinem.load(run_dir)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mjxv-scratch-") as tmp:
        if heldout is None:
            heldout = base.heldout_at(camera, pathlib.Path(tmp) / "heldout.hdf5", render_workers)
        score = base.score(trained.params, camera, heldout=heldout, episodes=eval_episodes, policy=trained.policy,
                           render_workers=render_workers, controls=controls)
    t2 = time.perf_counter()
    return {"arm": "scratch", "camera": camera.to_dict(), "episodes": episodes, "rounds": tcfg.rounds,
            **_metrics(score), "final_loss": summary["history"][-1]["train_loss"], "fit_s": round(t1 - t0, 3),
            "eval_s": round(t2 - t1, 3), "seconds": round(t2 - t0, 3)}


def _check(arm: str, meta_params, cfg: adaptm.AdaptConfig, camera, base: BaselineRun, controls) -> tuple:
    """Every argument of `adapt` checked before any work; returns the view controls, validated."""
    from mjx_visuomotor.learn import scoring

    if arm not in ARMS:
        raise ValueError(f"arm={arm!r} must be one of {ARMS}")
    if arm != "none":
        try:
            meta.external_key(base.policy)
        except ValueError as e:
            raise ValueError(f"arm {arm!r} at {base.checkpoint}: {e}") from None
    if controls and not cfg.eval_episodes:
        raise ValueError(f"view controls {list(controls)} are closed loops, but eval_episodes is 0")
    if meta_params is None and (arm == "maml" or (arm != "none" and cfg.rule == "inner")):
        raise ValueError(f"arm {arm!r} with rule {cfg.rule!r} needs the meta run's parameters (meta_params=, from "
                         f"a meta-train run: its initialisation and inner learning rates)")
    if arm != "none" and cfg.episodes < 1:
        raise ValueError(f"arm {arm!r} adapts from new episodes: episodes must be >= 1 (0 only with arm 'none')")
    if not isinstance(camera, cameras.CameraConfig):
        raise ValueError(f"camera must be a cameras.CameraConfig, got {type(camera).__name__}")
    return tuple(scoring.check_control(base.policy, c, cfg.eval_episodes, base.rollout_batch) for c in controls)


def _reusable(path: pathlib.Path, base: BaselineRun, camera: cameras.CameraConfig, n: int) -> bool:
    """True if `path` already holds the n new episodes rendered from the baseline camera and from `camera` (another
    arm's, shared); a file for another camera or count is rendered again, never reused."""
    from mjx_visuomotor import data

    if not data.is_complete(path, n):
        return False
    info = data.validate_dataset(path)
    return "external_0" in data.find_cameras(info, base.camera) and "external_1" in data.find_cameras(info, camera)


def _fit(base: BaselineRun, camera, cfg: adaptm.AdaptConfig, arm: str, start: dict, frozen,
         data_path: pathlib.Path, timing: dict, progress: bool, say) -> tuple[Any, dict]:
    """New episodes -> targets -> `adapt.inner_fit` or `adapt.fit` from start {"theta", "lrs"}; fills timing's
    data_s, targets_s, fit_s."""
    from mjx_visuomotor.learn import views as viewsm

    data_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timing["data_reused"] = _reusable(data_path, base, camera, cfg.episodes)
    if timing["data_reused"]:
        say(f"{arm}: reusing the {cfg.episodes} new episodes in {data_path}")
    else:
        say(f"{arm}: {cfg.episodes} new episodes, rendered from the baseline and the new camera")
        adaptation_data(base, camera, cfg, data_path, progress=progress)
    timing["data_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    views_ = viewsm.ViewSet.load(data_path)
    tg = viewsm.targets(base.params, base.policy, views_, baseline=0)
    scale = tg["feature_scale"] if cfg.normalize else np.ones_like(tg["feature_scale"])
    loss_fn = meta.view_loss(base.policy, float(cfg.action_weight))
    timing["targets_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    frozen = {**frozen, "feature_scale": scale}
    if cfg.rule == "inner":
        k = _inner_steps(start["lrs"])
        say(f"{arm}: the meta run's inner loop, {k} step(s), on {cfg.inner_batch} of {views_.num_states} states")
        theta, info = adaptm.inner_fit(start, frozen, views_, tg, loss_fn, cfg, camera=1,
                                       action=cfg.action_weight > 0)
    else:
        say(f"{arm}: {cfg.steps} Adam steps (lr {cfg.lr:g}, batch {cfg.batch_size}) on {views_.num_states} states")
        theta, info = adaptm.fit(start["theta"], frozen, views_, tg, loss_fn, cfg, camera=1,
                                 action=cfg.action_weight > 0, progress=progress)
    timing["fit_s"] = time.perf_counter() - t0
    return theta, info


def _inner_steps(lrs) -> int:
    """K, the meta run's number of inner steps (the length of its per-leaf rate vectors)."""
    import jax

    return int(np.shape(jax.tree.leaves(lrs)[0])[0])


def _metrics(score) -> dict:
    """A `scoring.Score` as adapt's result fields (values with their Wilson intervals)."""
    acc, cl = score.action_accuracy, score.closed_loop
    return {"action_accuracy": None if acc is None else acc["accuracy"],
            "action_accuracy_ci95": None if acc is None else list(acc["accuracy_ci"]),
            "closed_loop_success": None if cl is None else cl["success_rate"],
            "closed_loop_ci95": None if cl is None else list(cl["success_ci"]),
            "closed_loop_episodes": None if cl is None else cl["episodes"],
            "on_policy_accuracy": None if cl is None else cl["on_policy"]["accuracy"],
            "on_policy_ci95": None if cl is None else list(cl["on_policy"]["accuracy_ci"]),
            "controls": {name: {"success": c["success_rate"], "ci95": list(c["success_ci"])}
                         for name, c in score.controls.items()}}


def _save(base: BaselineRun, params, result: dict, fit_info: dict, out: pathlib.Path) -> None:
    """The adapted policy as a checkpoint `mjxv evaluate` reads, and summary.json (with the loss curve)."""
    from mjx_visuomotor.data import atomic
    from mjx_visuomotor.learn import checkpoint, policy

    out.mkdir(parents=True, exist_ok=True)
    m = {"round": None, "policy": policy.config_to_dict(base.policy), "image_size": base.image_size,
         "adapt": dict(result)}
    if base.train is not None:
        m["train"] = json.loads(json.dumps(base.train.to_dict()))
    checkpoint.save(out / "checkpoint", {"params": params}, m, overwrite=True)
    result["checkpoint"] = str(out / "checkpoint")
    atomic.write_text(out / "summary.json", json.dumps({**result, "loss_curve": fit_info.get("losses")}, indent=2)
                      + "\n")
