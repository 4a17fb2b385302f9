"""Scoring a policy: the one path every stage (training rounds, evaluate, adapt, the study) reports through.

    result = scoring.score(params, cfg, cameras.BASELINE, heldout="run/data/heldout.hdf5", object_configs=100,
                           seed=..., env=env, accuracy_batch=64, rollout_batch=32)
    result.to_row()   # {"action_accuracy": ..., "closed_loop_success": ..., "on_policy_accuracy": ..., ...}

Two metrics, each count with a Wilson 95% interval:

- action accuracy (the paper's "success rate"): over every step of every episode of held-out datasets, a
  prediction is correct when its xyz is within `tolerance` (Euclidean, m) of the expert's label and its gripper
  command (logit > 0 = close) equals the label's (label > `policy.GRIPPER_CLOSE_THRESHOLD` = close).
- closed-loop success: the policy alone (beta 0) drives the env on held-out object configurations through
  `rollout.rollout`; an episode succeeds when the cube rests on the target at its last step. Beside it, the
  same rollouts give the *on-policy* action accuracy: the expert labels every state the learner itself visits
  (as in a DAgger round, but nothing is trained) and the learner's action is scored as above. It is the
  quantity DAgger minimises (Ross et al. 2011: the error under the learner's own state distribution), where the
  paper's metric scores the expert's states, the distribution plain BC trains on. Its Wilson interval counts
  steps as independent draws; steps of one episode are not, so the interval is narrower than the truth.

Batch sizes are part of a result: XLA's convolutions round differently at other batch shapes (1e-7 in a
prediction), and the renderer's tile layout follows the rollout batch (llvmpipe's edge pixels with it), so a
closed loop can flip an episode. `score` takes both; the application layer passes a run's own, so every stage
that scores one policy gets the same figures.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import jax
import numpy as np

from mjx_visuomotor import cameras, data, observation, rollout, seeding
from mjx_visuomotor import progress as progressm
from mjx_visuomotor.learn import policy as policym
from mjx_visuomotor.sim import env as envm, objects

TOLERANCE = 0.02  # m: a predicted xyz within this of the label counts as right
Z95 = 1.959964  # the standard normal's 97.5% quantile: two-sided 95% intervals
EVAL_SEED = seeding.DEFAULT_EVAL_SEED  # closed-loop configs and reset noise of a policy with no run seed


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _check_int(name: str, v, lo: int, hi: int | None = None) -> int:
    if not _is_int(v) or v < lo or (hi is not None and v > hi):
        raise ValueError(f"{name}={v!r} must be an int >= {lo}" + ("" if hi is None else f" and <= {hi}"))
    return int(v)


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (lo, hi) for a binomial proportion successes / n; (0.0, 1.0) when n is 0.

    Unlike the normal approximation it stays inside [0, 1] and is not degenerate at 0 / n or n / n."""
    if not _is_int(successes) or not _is_int(n) or n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs ints 0 <= successes <= n, got successes={successes!r}, n={n!r}")
    if isinstance(z, bool) or not isinstance(z, (int, float, np.floating)) or not (math.isfinite(z) and z > 0):
        raise ValueError(f"z={z!r} must be a finite number > 0")
    if n == 0:
        return 0.0, 1.0
    k, n, z = int(successes), int(n), float(z)
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # The exact endpoints at k = 0 / k = n (rounding can leave them a hair off).
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def _rate(k: int, n: int, count: str, rate: str) -> dict:
    """{count: k, rate: k / n, <rate without _rate>_ci: [lo, hi]}: one count as JSON values (rate 0.0 if n = 0)."""
    return {count: int(k), rate: k / n if n else 0.0,
            f"{rate.removesuffix('_rate')}_ci": list(wilson_interval(int(k), int(n)))}


def prediction_hits(xyz, logit, actions, tolerance: float = TOLERANCE) -> tuple[np.ndarray, np.ndarray,
                                                                                    np.ndarray]:
    """Per sample (xyz within tolerance (B,) bool, gripper agrees (B,) bool, xyz error (B,) m) of predictions
    (xyz (B, 3) m, close logit (B,)) against expert labels `actions` (B, 4); computed in float64."""
    xyz, logit, actions = (np.asarray(a, np.float64) for a in (xyz, logit, actions))
    err = np.linalg.norm(xyz - actions[:, :3], axis=-1)
    agree = (logit > 0) == (actions[:, 3] > policym.GRIPPER_CLOSE_THRESHOLD)
    return err <= tolerance, agree, err


@functools.lru_cache(maxsize=64)
def jitted_predict(cfg: policym.PolicyConfig) -> Callable[[dict, dict], tuple[jax.Array, jax.Array]]:
    """jit((params, obs) -> (xyz (B, 3), close logit (B,))) with train=False, once per (hashable) config, so
    every evaluation with an equal config and batch shape reuses one compile."""
    policym._check_cfg(cfg)

    def predict(params: dict, obs: dict):
        xyz, logit, _ = policym.predict(params, obs, cfg, train=False)
        return xyz, logit

    return jax.jit(predict)


def _check_params(params) -> None:
    if not isinstance(params, Mapping) or "encoders" not in params or "head" not in params:
        raise ValueError("params must be policy parameters {'encoders': ..., 'head': ...} (policy.init), got "
                         f"{list(params) if isinstance(params, Mapping) else type(params).__name__}")


def _check_tolerance(tolerance) -> float:
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float, np.floating)) or \
            not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance={tolerance!r} must be a finite number > 0 (m)")
    return float(tolerance)


def _check_camera_config(camera_config) -> None:
    if camera_config is not None and not isinstance(camera_config, (str, cameras.CameraConfig, Mapping)):
        raise ValueError(f"camera_config must be None, a stored camera name or a cameras.CameraConfig, got a "
                         f"{type(camera_config).__name__} {camera_config!r}")
    if isinstance(camera_config, str) and not camera_config:
        raise ValueError("camera_config is an empty camera name")


def camera_selection(cfg: policym.PolicyConfig, camera_config=None) -> dict[str, Any]:
    """The `DemoLoader` camera selection for cfg's observation keys: "hand" -> the stored "hand",
    "external_0" -> `camera_config` (a cameras.CameraConfig, resolved to the stored camera equal to it, or a
    stored name; None: the stored "external_0"), any other key -> the stored camera of that name. A policy that
    does not read "external_0" (hand only) ignores `camera_config`: the scene still has that view, it just does not
    look at it."""
    policym._check_cfg(cfg)
    _check_camera_config(camera_config)
    keys = [k for k, _ in cfg.cameras]
    ext0 = observation.external_name(0)
    return {k: camera_config if k == ext0 and camera_config is not None else k for k in keys}


def _check_paths(heldout) -> list[str]:
    paths = [heldout] if isinstance(heldout, (str, os.PathLike)) else list(heldout)
    if not paths:
        raise ValueError("heldout is empty: pass a dataset path (or several)")
    out = []
    for p in paths:
        if not isinstance(p, (str, os.PathLike)):
            raise ValueError(f"heldout: {p!r} is not a path")
        if not os.path.isfile(p):
            raise ValueError(f"heldout dataset {os.fspath(p)!r} does not exist (or is not a file)")
        out.append(os.fspath(p))
    return out


def action_accuracy(params: dict, cfg: policym.PolicyConfig, heldout, *, camera_config=None,
                    tolerance: float = TOLERANCE, batch_size: int = 128, image_size: int | None = None,
                    prefetch: int = 2, cache_bytes: int | None = 0, progress: bool = False) -> dict:
    """Action-prediction accuracy (the paper's "success rate") on every step of the held-out dataset(s).

    heldout: a path or paths (HDF5 of `collect.collect`); camera_config: see `camera_selection`. Batches of
    `batch_size` (the last one padded, so one compile; the padding is not counted). image_size (optional;
    default: the size a loaded policy was trained on, `PolicyConfig.image_size`) requires that frame size.
    cache_bytes: `DemoLoader`'s RAM cache (default 0: one pass reads each frame once; None: its automatic budget).
    Returns {n, correct, accuracy, accuracy_ci, xyz_within, xyz_within_rate, xyz_within_ci, gripper_agree,
    gripper_agreement, gripper_agreement_ci, xyz_error_mean_m, tolerance_m, paths, cameras (per file: observation
    key -> stored camera), seconds}.
    """
    t0 = time.perf_counter()
    policym._check_cfg(cfg)
    _check_params(params)
    tolerance = _check_tolerance(tolerance)
    batch_size = _check_int("batch_size", batch_size, 1)
    if image_size is not None:
        image_size = _check_int("image_size", image_size, 1)
        _check_trained_size(cfg, image_size)
    else:
        image_size = cfg.image_size  # a loaded policy: the loader then refuses frames of another size up front
    prefetch = _check_int("prefetch", prefetch, 0)
    if cache_bytes is not None:
        cache_bytes = _check_int("cache_bytes", cache_bytes, 0)
    paths = _check_paths(heldout)
    selection = camera_selection(cfg, camera_config)
    try:
        loader = data.DemoLoader(paths, cameras=selection, batch_size=batch_size, seed=0, drop_last=False,
                                 prefetch=prefetch, resolution=image_size, cache_bytes=cache_bytes, as_numpy=True)
    except ValueError as e:  # DatasetError included; make sure the message names the file(s)
        if any(p in str(e) for p in paths):
            raise
        raise ValueError(f"{paths if len(paths) > 1 else paths[0]}: {e}") from e
    predict = jitted_predict(cfg)
    n = within = agree = correct = 0
    err_sum = 0.0
    bar = progressm.bar(len(loader), "accuracy", enabled=progress, unit="batch")
    try:
        camera_names = [dict(names) for names in loader.camera_names]
        for batch in loader.epoch(0):
            b = len(batch["actions"])
            obs = {"images": {k: _pad(v, batch_size) for k, v in batch["images"].items()},
                   "ee_pos": _pad(batch["ee_pos"], batch_size), "gripper": _pad(batch["gripper"], batch_size)}
            xyz, logit = predict(params, obs)
            w, g, err = prediction_hits(np.asarray(xyz)[:b], np.asarray(logit)[:b], batch["actions"], tolerance)
            n += b
            within += int(w.sum())
            agree += int(g.sum())
            correct += int((w & g).sum())
            err_sum += float(err.sum())
            if bar is not None:
                bar.update(1)
    finally:
        loader.close()
        if bar is not None:
            bar.close()
    out = {"n": n, **_rate(correct, n, "correct", "accuracy"), **_rate(within, n, "xyz_within", "xyz_within_rate"),
           **_rate(agree, n, "gripper_agree", "gripper_agreement")}
    out.update({"xyz_error_mean_m": err_sum / n, "tolerance_m": tolerance, "paths": paths, "cameras": camera_names,
                "seconds": round(time.perf_counter() - t0, 3)})
    return out


def _pad(a: np.ndarray, size: int) -> np.ndarray:
    """a (b, ...) -> (size, ...) by repeating its last row (b <= size): a fixed batch shape for jit."""
    b = len(a)
    return a if b == size else np.concatenate([a, np.repeat(a[-1:], size - b, axis=0)])


def _object_configs(object_configs, seed: int) -> np.ndarray:
    if _is_int(object_configs):
        n = _check_int("object_configs (a number of episodes)", object_configs, 1)
        return objects.sample_object_configs(seed, n)
    oc = objects.validate_object_configs(object_configs)
    if not len(oc):
        raise ValueError("object_configs is empty: no episodes to roll out")
    return oc


def _check_trained_size(cfg, image_size: int) -> None:
    if isinstance(cfg, policym.PolicyConfig) and cfg.image_size not in (None, image_size):
        raise ValueError(f"image_size={image_size} but this policy was trained on {cfg.image_size}x{cfg.image_size} "
                         f"frames (its checkpoint's image_size): evaluate it at that size")


def check_control(cfg: policym.PolicyConfig, control, episodes: int | None = None,
                  batch_size: int | None = None) -> observation.ViewControl:
    """A view control (an `observation.ViewControl` or its "CAMERA:MODE" text) validated against the policy (it
    must read that camera) and, for shuffling, against the rollout batches (each needs a second episode)."""
    if isinstance(control, str):
        control = observation.ViewControl.parse(control)
    if not isinstance(control, observation.ViewControl):
        raise ValueError(f"a view control must be an observation.ViewControl or 'CAMERA:MODE', got "
                         f"{type(control).__name__} {control!r}")
    keys = [k for k, _ in cfg.cameras]
    if control.camera not in keys:
        raise ValueError(f"view control {control.name}: this policy does not read {control.camera!r} (its cameras: "
                         f"{keys}), so controlling it measures nothing")
    if control.mode == "shuffled" and episodes is not None and batch_size is not None:
        last = episodes % batch_size
        if episodes < 2 or last == 1:
            raise ValueError(f"view control {control.name}: {episodes} episodes in rollout batches of {batch_size} "
                             f"leave a batch of one episode, which has no other episode to take images from")
    return control


def _check_closed_loop(cfg, camera_config, object_configs, seed, batch_size, image_size, n_steps, renderer):
    """Validated (object configs (N, 5), seed, batch_size, image_size, n_steps) of a closed-loop evaluation."""
    policym._check_cfg(cfg)
    if not isinstance(camera_config, cameras.CameraConfig):
        raise ValueError(f"closed-loop evaluation renders the external camera: camera_config must be a "
                         f"cameras.CameraConfig (e.g. cameras.BASELINE), got a {type(camera_config).__name__} "
                         f"{camera_config!r}")
    keys = [k for k, _ in cfg.cameras]
    allowed = (observation.HAND, observation.external_name(0))
    if any(k not in allowed for k in keys):
        raise ValueError(f"the policy reads cameras {keys}; a closed-loop rollout renders only {list(allowed)}")
    seed = _check_int("seed", seed, 0, 2**32 - 1)
    batch_size = _check_int("batch_size", batch_size, 1, 4096)
    image_size = _check_int("image_size", image_size, 1, 8192)
    _check_trained_size(cfg, image_size)
    if n_steps is not None:
        n_steps = _check_int("n_steps", n_steps, 1, 10_000)
    if renderer is not None and (renderer.height, renderer.width) != (image_size, image_size):
        raise ValueError(f"the renderer makes {renderer.height}x{renderer.width} images but image_size="
                         f"{image_size}: the policy must see the size it is evaluated at")
    return _object_configs(object_configs, seed), seed, batch_size, image_size, n_steps


def closed_loop_success(params: dict, cfg: policym.PolicyConfig, camera_config: cameras.CameraConfig,
                        object_configs=50, *, seed: int = EVAL_SEED, batch_size: int = 50, image_size: int = 84,
                        n_steps: int | None = None, env=None, renderer=None, render_workers: int | str = "auto",
                        tolerance: float = TOLERANCE, progress: bool = False,
                        on_rollout: Callable[[rollout.Rollout], None] | None = None,
                        view_control: observation.ViewControl | str | None = None) -> dict:
    """Closed-loop task success of the policy alone (beta 0) seen through `camera_config` (the external view).

    object_configs: (N, 5) held-out configurations, or an int N: the first N of
    `objects.sample_object_configs(seed)`. Episodes run `batch_size` at a time (episode ids 0..N-1, so an
    episode's reset noise does not depend on its batch), `n_steps` control steps each (default: the episode
    length). on_rollout, if given, is called with every batch's `rollout.Rollout`, its images recorded (episode
    videos); without it no image is kept. image_size must be the size the policy was trained on. env (default `make_env(EnvConfig())`) and
    renderer (default one of env's scene at image_size) are made, and then closed, here when not given.
    Returns {episodes, successes, success_rate, success_ci, lifted (episodes lifted at any step), lifted_rate,
    lifted_ci, episode_success (list of bool), on_policy (the learner's action against the expert's label at every
    visited step, within `tolerance` m and the same gripper command: {n, correct, accuracy, accuracy_ci,
    xyz_within_rate, gripper_agreement, xyz_error_mean_m, tolerance_m}), seed, n_steps, image_size,
    camera_config, view_control (its name, or None), seconds}. view_control (`observation.ViewControl` or
    "CAMERA:MODE"): the policy acts on that camera's images shuffled across each batch's episodes, or blanked
    (`check_control`).
    """
    t0 = time.perf_counter()
    _check_params(params)
    tolerance = _check_tolerance(tolerance)
    oc, seed, batch_size, image_size, n_steps = _check_closed_loop(cfg, camera_config, object_configs, seed,
                                                                   batch_size, image_size, n_steps, renderer)
    if view_control is not None:
        view_control = check_control(cfg, view_control, len(oc), batch_size)
    own_env, own_renderer = env is None, renderer is None
    act = policym.make_act(cfg)
    success, lifted, within, agree, err = [], [], [], [], []
    bar = None
    try:
        env = envm.make_env(envm.EnvConfig()) if own_env else env
        t_max = env.cfg.episode_length if n_steps is None else n_steps
        if own_renderer:
            from mjx_visuomotor.render import Renderer  # GL only when rendering

            renderer = Renderer(env.model, image_size, image_size, workers=render_workers,
                                max_batch=min(batch_size, len(oc)), max_cameras=1)
        bar = progressm.bar(len(oc) * t_max, "closed loop", enabled=progress)
        for b0 in range(0, len(oc), batch_size):
            b1 = min(len(oc), b0 + batch_size)
            res = rollout.rollout(env, renderer, [camera_config], oc[b0:b1], policy=act, params=params, beta=0.0,
                                  seed=seed, episode_ids=range(b0, b1), n_steps=t_max,
                                  record_images=on_rollout is not None, view_control=view_control,
                                  on_step=None if bar is None else lambda t, nb=b1 - b0: bar.update(nb))
            if on_rollout is not None:
                on_rollout(res)
            success.append(res.success[:, -1])
            lifted.append(res.lifted.any(axis=1))
            learner, labels = res.learner_actions.reshape(-1, 4), res.actions.reshape(-1, 4)
            w, g, e = prediction_hits(learner[:, :3], learner[:, 3] - 0.5, labels, tolerance)  # act's 1/0 -> +-0.5
            within.append(w)
            agree.append(g)
            err.append(e)
    finally:
        if bar is not None:
            bar.close()
        if own_renderer and renderer is not None:
            renderer.close()
        if own_env and env is not None and hasattr(env, "close"):
            env.close()
    success, lifted = np.concatenate(success), np.concatenate(lifted)
    within, agree, err = np.concatenate(within), np.concatenate(agree), np.concatenate(err)
    n, m = len(oc), len(err)
    on_policy = {"n": m, **_rate(int((within & agree).sum()), m, "correct", "accuracy"),
                 "xyz_within_rate": float(within.mean()), "gripper_agreement": float(agree.mean()),
                 "xyz_error_mean_m": float(err.mean()), "tolerance_m": tolerance}
    return {"episodes": n, **_rate(int(success.sum()), n, "successes", "success_rate"),
            **_rate(int(lifted.sum()), n, "lifted", "lifted_rate"), "episode_success": [bool(s) for s in success],
            "on_policy": on_policy,
            "seed": seed, "n_steps": int(t_max), "image_size": image_size, "camera_config": camera_config.to_dict(),
            "view_control": None if view_control is None else view_control.name,
            "seconds": round(time.perf_counter() - t0, 3)}


ROW_FIELDS = ("action_accuracy", "action_accuracy_lo", "action_accuracy_hi", "closed_loop_success", "closed_loop_lo",
              "closed_loop_hi", "closed_loop_episodes", "closed_loop_lifted", "on_policy_accuracy", "on_policy_lo",
              "on_policy_hi")


def control_fields(name: str) -> tuple[str, str, str]:
    """The row fields of view control `name` (`ViewControl.name`): its closed-loop success and Wilson interval."""
    return f"{name}_success", f"{name}_lo", f"{name}_hi"


@dataclasses.dataclass(frozen=True)
class Score:
    """Both metrics of one policy at one camera. action_accuracy: `action_accuracy`'s counts (None without held-out
    data); closed_loop: `closed_loop_success`'s (None without closed-loop episodes); controls: {view control name:
    `closed_loop_success` of the same episodes under that control}. Plain JSON values."""

    action_accuracy: dict | None
    closed_loop: dict | None
    controls: dict = dataclasses.field(default_factory=dict)

    def to_row(self) -> dict:
        """The flat metric fields (`ROW_FIELDS`) that every metrics row and results table carries, then each view
        control's (`control_fields`); None where a metric was not measured."""
        acc, cl = self.action_accuracy, self.closed_loop
        row = dict.fromkeys(ROW_FIELDS)
        if acc is not None:
            row.update(action_accuracy=acc["accuracy"], action_accuracy_lo=acc["accuracy_ci"][0],
                       action_accuracy_hi=acc["accuracy_ci"][1])
        if cl is not None:
            op = cl["on_policy"]
            row.update(closed_loop_success=cl["success_rate"], closed_loop_lo=cl["success_ci"][0],
                       closed_loop_hi=cl["success_ci"][1], closed_loop_episodes=cl["episodes"],
                       closed_loop_lifted=cl["lifted_rate"], on_policy_accuracy=op["accuracy"],
                       on_policy_lo=op["accuracy_ci"][0], on_policy_hi=op["accuracy_ci"][1])
        for name, c in self.controls.items():
            row.update(zip(control_fields(name), (c["success_rate"], *c["success_ci"]), strict=True))
        return row

    def to_dict(self) -> dict:
        out = {"action_accuracy": self.action_accuracy, "closed_loop": self.closed_loop}
        if self.controls:
            out["controls"] = self.controls
        return out


def score(params: dict, cfg: policym.PolicyConfig, camera_config: cameras.CameraConfig, *, heldout=None,
          object_configs=None, seed: int = EVAL_SEED, env=None, renderer=None, accuracy_batch: int = 128,
          rollout_batch: int = 50, image_size: int = 84, tolerance: float = TOLERANCE,
          render_workers: int | str = "auto", progress: bool = False,
          on_rollout: Callable[[rollout.Rollout], None] | None = None, controls=()) -> Score:
    """Both metrics of `params` seen through `camera_config`: action accuracy on `heldout` (a path or paths; None:
    skip) in batches of `accuracy_batch`, closed loop on `object_configs` ((N, 5) or a count N drawn from `seed`;
    None: skip) in rollout batches of `rollout_batch`, then the same closed loop once per view control in
    `controls` (`observation.ViewControl`s or "CAMERA:MODE"; `Score.controls`). env: the env to roll out in (made,
    and closed, here when None); renderer: one of env's scene at image_size (made here when None). Every argument
    is checked before any work."""
    policym._check_cfg(cfg)
    _check_params(params)
    tolerance = _check_tolerance(tolerance)
    if heldout is not None:
        _check_paths(heldout)
        camera_selection(cfg, camera_config)
        _check_int("accuracy_batch", accuracy_batch, 1)
        _check_int("image_size", image_size, 1)
    if isinstance(controls, (str, observation.ViewControl)):
        controls = (controls,)
    controls = list(controls)
    if controls and object_configs is None:
        raise ValueError(f"view controls {[str(c) for c in controls]} are closed loops, but object_configs is None")
    if object_configs is not None:
        oc, *_ = _check_closed_loop(cfg, camera_config, object_configs, seed, rollout_batch, image_size, None,
                                    renderer)
        controls = [check_control(cfg, c, len(oc), rollout_batch) for c in controls]
        if len({c.name for c in controls}) != len(controls):
            raise ValueError(f"view controls {[c.name for c in controls]} name one control twice")
    accuracy = None if heldout is None else action_accuracy(
        params, cfg, heldout, camera_config=camera_config, tolerance=tolerance, batch_size=accuracy_batch,
        image_size=image_size, progress=progress)
    if object_configs is None:
        return Score(accuracy, None)
    own_env, own_renderer = env is None, renderer is None and bool(controls)
    try:
        env = envm.make_env(envm.EnvConfig()) if own_env else env
        if own_renderer:  # one renderer for every closed loop of this score
            from mjx_visuomotor.render import Renderer

            renderer = Renderer(env.model, image_size, image_size, workers=render_workers,
                                max_batch=min(rollout_batch, len(oc)), max_cameras=1)
        run = functools.partial(closed_loop_success, params, cfg, camera_config, oc, seed=seed,
                                batch_size=rollout_batch, image_size=image_size, env=env, renderer=renderer,
                                render_workers=render_workers, tolerance=tolerance, progress=progress)
        closed = run(on_rollout=on_rollout)
        return Score(accuracy, closed, {c.name: run(view_control=c) for c in controls})
    finally:
        if own_renderer and renderer is not None:
            renderer.close()
        if own_env and env is not None and hasattr(env, "close"):
            env.close()
