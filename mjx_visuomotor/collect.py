"""Demonstration collection and re-rendering: expert episodes -> robomimic-style HDF5 (see `data`).

`collect(...)` runs the scripted expert on the object configurations in batches of `CollectConfig.batch_size`
through `rollout.rollout` (the same observation + rollout path as DAgger and evaluation: each control step
renders the hand camera and the requested external cameras for the whole batch), and streams the episodes to
an HDF5 file written atomically. Randomness comes from `seeding` streams keyed by (seed, round, object config
id, step), so the batch size changes no state, action or label. Each step stores the full simulator state, so
`rerender(...)` can produce the same trajectories seen from new cameras without re-simulating (the paper's
"same baseline trajectories" under each camera configuration).

Pixels depend slightly on where a view lands in the renderer's tile sheet (llvmpipe rounds edge pixels by
framebuffer position), and the sheet position of an episode's views depends on its place in the batch. So
images of one episode collected in different batches, or re-rendered from the stored states with the original
cameras, differ on ~0.01% of pixels, nearly all by 1/255; about one pixel in 10^6 lies on a silhouette edge
and takes the other side's colour (measured, 84 px, 6 cameras: 0.0065% and 0.00009%; bounds asserted in
tests/test_collect.py). States, actions and labels do not depend on the batch.

Camera names in files: `hand` and `external_<k>` for the k-th external camera configuration (`observation`).
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any, Mapping, Sequence

import numpy as np

from mjx_visuomotor import cameras, data, interrupt, observation, rollout, seeding
from mjx_visuomotor.observation import HAND, external_name
from mjx_visuomotor.sim import env as envm, objects, scene


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    image_size: int = 84
    # Std (m) of Gaussian noise added to the executed xyz each step (labels stay clean). Measured expert success
    # (100 configs, C backend): 0 -> 100%, 5 mm -> 99%, 1 cm -> 61%, 2 cm -> 6% (its phases use ~1 cm tolerances).
    action_noise: float = 0.0
    gripper_flip_prob: float = 0.0  # probability of flipping the executed gripper command
    seed: int = 0  # keys every random stream (`seeding`): reset noise, action noise, gripper flips
    render_workers: int | str = "auto"
    # Episodes simulated and rendered together. Their images (batch x 80 steps x views x H x W x 3 bytes: 32 x 7
    # views at 84 px = 380 MB) are held until written. Changes no state, action or label (see the docstring).
    batch_size: int = 32

    def __post_init__(self):
        if self.image_size not in range(32, 513):
            raise ValueError(f"image_size={self.image_size} must be in [32, 512] px")
        if not (0.0 <= self.action_noise <= 0.1):
            raise ValueError(f"action_noise={self.action_noise} must be in [0, 0.1] m")
        if not (0.0 <= self.gripper_flip_prob <= 0.5):
            raise ValueError(f"gripper_flip_prob={self.gripper_flip_prob} must be in [0, 0.5]")
        b = self.batch_size
        if isinstance(b, bool) or not isinstance(b, int) or not 1 <= b <= 4096:
            raise ValueError(f"batch_size={self.batch_size!r} must be an int in [1, 4096]")


def camera_configs_attr(external: Sequence, image_size: int) -> dict:
    """The file's `camera_configs` attribute: each external camera's config (a distribution's description where
    each episode draws its own, `data.ATTR_EPISODE_CAMERAS`), the hand camera, every frame size."""
    out = {external_name(k): {**(c.to_dict() if isinstance(c, cameras.CameraConfig) else
                                 {"type": "distribution", "distribution": c.to_dict()}),
                              "height": image_size, "width": image_size}
           for k, c in enumerate(external)}
    out[HAND] = {"type": "eye_in_hand", "mjcf_camera": scene.HAND_CAMERA, "height": image_size,
                 "width": image_size}
    return out


RENDER_CHUNK = 64  # states per render call in `render_episode`


def render_episode(renderer, states, external) -> dict[str, np.ndarray]:
    """Images {camera name: (T, H, W, 3)} of one episode's state vectors (T, S), external views + hand.

    Rendered in chunks of RENDER_CHUNK states (hand view included), a different tile layout from collection's
    one batch per step: with the original cameras the pixels match the collected ones except for ~0.01% of
    edge pixels (see the module docstring).
    """
    states = np.ascontiguousarray(states, np.float64)
    ext, hand = [], []
    for s0 in range(0, len(states), RENDER_CHUNK):
        out = renderer.render(states[s0:s0 + RENDER_CHUNK], external, include_hand=True)
        ext.append(out["external"])
        hand.append(out["hand"])
    ext = np.concatenate(ext)
    images = {external_name(k): ext[:, k] for k in range(len(external))}
    images[HAND] = np.concatenate(hand)
    return images


def _progress(total: int, desc: str, enabled: bool, steps_per_episode: int = 1):
    """A tqdm bar counting episodes; with steps_per_episode > 1 it advances by control steps (fractions of an
    episode), so a batch of episodes rolling out together shows progress before the first one is written."""
    from mjx_visuomotor import progress

    return progress.bar(total * steps_per_episode, desc, enabled=enabled, unit="ep", unit_scale=1 / steps_per_episode,
                        bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} episodes [{elapsed}<{remaining}, {rate_fmt}]")


def collect(out_path, object_configs, camera_configs: Sequence[cameras.CameraConfig] = cameras.CANONICAL,
            env_cfg: envm.EnvConfig = envm.EnvConfig(), cfg: CollectConfig = CollectConfig(),
            object_config_ids: Sequence[int] | None = None, dagger_round: int = 0, append: bool = False,
            overwrite: bool = False, progress: bool = True, env=None, renderer=None, policy=None, params=None,
            beta: float | None = None, command: Mapping[str, Any] | None = None) -> dict:
    """Run the expert (or a learner/expert mix) on every object configuration, render, and write (or append) an
    HDF5 dataset; the stored actions are always the expert's clean labels at the visited states.

    object_configs: (N, 5); object_config_ids (default 0..N-1, unique) also key each episode's noise.
    camera_configs: the external cameras; an entry that is a `cameras.CameraDistribution` gives each episode its
    own camera, drawn for its id (camera randomisation), recorded with the episode (`Episode.camera_configs`).
    policy, params, beta: a DAgger round (`rollout.rollout`'s arguments: beta = probability of executing the
    expert's action); None = the expert alone. env, renderer: reuse open ones (not closed here); the renderer
    must render cfg.image_size images of env's scene for batches of cfg.batch_size. command: the invocation to
    record in the file (`data.ATTR_COMMANDS`; the CLI's, so that `--config FILE` re-runs it).
    Returns a summary dict (episodes, success rate, frames, bytes, seconds). An existing `out_path` is replaced
    only with `overwrite`; `append` needs an existing file with the same camera configs (both checked before
    simulating).
    """
    t0 = time.perf_counter()
    _check_output(out_path, append, overwrite)
    seeding.stream_key(cfg.seed, seeding.Stream.RESET)  # seed and round are uint32: refuse others up front
    if isinstance(dagger_round, bool) or not isinstance(dagger_round, int) or not 0 <= dagger_round < 2**32:
        raise ValueError(f"dagger_round={dagger_round!r} must be an int in [0, 2**32)")
    oc = objects.validate_object_configs(object_configs)
    if not len(oc):
        raise ValueError("object_configs is empty: nothing to collect")
    ids = list(range(len(oc))) if object_config_ids is None else [int(i) for i in object_config_ids]
    if len(ids) != len(oc):
        raise ValueError(f"got {len(ids)} object_config_ids for {len(oc)} object configs")
    seeding.check_episode_ids(ids)  # unique ids: equal ids would draw identical noise
    external, per_episode = _external(camera_configs, ids)
    attr = camera_configs_attr(external, cfg.image_size)
    if append:
        _check_append_cameras(out_path, attr)
    own_env = env is None
    env = envm.make_env(env_cfg) if own_env else env
    if append:
        try:
            _check_append_env(out_path, env.env_args())
        except BaseException:
            if own_env and hasattr(env, "close"):
                env.close()
            raise
    own_renderer = renderer is None
    if own_renderer:
        from mjx_visuomotor.render import Renderer

        renderer = Renderer(env.model, cfg.image_size, cfg.image_size, workers=cfg.render_workers,
                            max_batch=min(cfg.batch_size, len(oc)), max_cameras=max(1, len(external)))
    elif (renderer.height, renderer.width) != (cfg.image_size, cfg.image_size):
        raise ValueError(f"the renderer makes {renderer.height}x{renderer.width} images, cfg.image_size is "
                         f"{cfg.image_size}")
    n_steps = env.cfg.episode_length
    bar = _progress(len(oc), "collect", progress, n_steps)
    totals = {"success": 0, "sim": 0.0, "render": 0.0, "expert_steps": 0}

    def episodes():
        for b0 in range(0, len(oc), cfg.batch_size):
            b1 = min(len(oc), b0 + cfg.batch_size)
            res = rollout.rollout(env, renderer, external if per_episode is None else per_episode[b0:b1], oc[b0:b1],
                                  action_noise=cfg.action_noise,
                                  gripper_flip_prob=cfg.gripper_flip_prob, seed=cfg.seed, round=dagger_round,
                                  episode_ids=ids[b0:b1], policy=policy, params=params, beta=beta,
                                  on_step=None if bar is None else lambda t, nb=b1 - b0: bar.update(nb))
            totals["success"] += int(res.success[:, -1].sum())
            totals["expert_steps"] += int(res.expert_acted.sum())
            totals["sim"] += res.seconds["sim"]
            totals["render"] += res.seconds["render"]
            for ep in res.episodes():  # each episode owns a copy of its images
                interrupt.check()  # Ctrl-C stops here; the writer then deletes its temp file
                yield ep
            del res, ep  # free this batch's image buffers before simulating the next

    try:
        if append:
            data.append_episodes(out_path, episodes(), round=dagger_round, camera_configs=attr, command=command)
        else:
            data.write_dataset(out_path, episodes(), env_args=env.env_args(), overwrite=overwrite,
                               camera_configs=attr, state_spec=envm.STATE_SPEC_NAME,
                               commands=[] if command is None else [command])
    finally:
        if own_renderer:
            renderer.close()
        if bar is not None:
            bar.close()
        if own_env and hasattr(env, "close"):
            env.close()
    dt = time.perf_counter() - t0
    steps = len(oc) * env.cfg.episode_length
    frames = steps * (len(external) + 1)
    return {"path": str(out_path), "episodes": len(oc), "success_rate": totals["success"] / len(oc),
            "steps": int(steps), "frames": int(frames), "bytes": int(os.path.getsize(out_path)),
            "seconds": round(dt, 2), "sim_seconds": round(totals["sim"], 2),
            "render_seconds": round(totals["render"], 2), "expert_fraction": totals["expert_steps"] / steps, "episodes_per_s": round(len(oc) / dt, 3), "frames_per_s": round(frames / dt, 1)}


def _external(camera_configs, ids) -> tuple[list, np.ndarray | None]:
    """(the external camera entries, each episode's own (N, C, 8) cameras or None): a `CameraDistribution` entry
    gives episode id i its camera i, so an episode's camera depends on its id alone, not on its batch."""
    entries = [camera_configs] if isinstance(camera_configs, (cameras.CameraConfig, cameras.CameraDistribution)) \
        else list(camera_configs)
    if not any(isinstance(c, cameras.CameraDistribution) for c in entries):
        return observation.check_camera_configs(entries), None
    columns = []
    for k, c in enumerate(entries):
        if isinstance(c, cameras.CameraDistribution):
            columns.append(cameras.stack_configs(c.cameras(ids)))
        elif isinstance(c, cameras.CameraConfig):
            columns.append(np.broadcast_to(c.as_array(), (len(ids), cameras.CONFIG_SIZE)))
        else:
            raise ValueError(f"camera config {k} is a {type(c).__name__}, not a CameraConfig or CameraDistribution")
    return entries, np.stack(columns, axis=1)


def append_camera_mismatch(have: dict, attr: dict) -> list[str]:
    """The camera names whose configs differ between a file's `camera_configs` (`have`) and those of episodes to
    append (`attr`, `camera_configs_attr`): [] when they may be appended."""
    return sorted(k for k in set(have) | set(attr)
                  if k not in have or k not in attr or data.camera_config_diff(have[k], attr[k], ignore=()))


def _check_append_cameras(out_path, attr: dict) -> None:
    """Refuse, before any work, to append episodes from other cameras than the file's (`append_episodes`
    checks again under its lock)."""
    have = data.validate_dataset(out_path).camera_configs
    bad = append_camera_mismatch(have, attr)
    if bad:
        raise ValueError(f"{out_path}: its camera configs differ from the requested ones for {bad} (file: "
                         f"{[have.get(k) for k in bad]}, requested: {[attr.get(k) for k in bad]}); append "
                         f"with the file's cameras and image size, or write a new file")


def _scene_config(env_args: dict, path) -> scene.SceneConfig:
    """The SceneConfig a dataset was recorded with (its env_args["scene"]), default if not recorded."""
    recorded = env_args.get("scene")
    if not isinstance(recorded, dict):
        return scene.SceneConfig()
    try:
        return scene.SceneConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in recorded.items()})
    except (TypeError, ValueError) as e:
        raise data.DatasetError(f"{path}: env_args['scene'] is not a valid SceneConfig: {e}") from e


def _check_output(out_path, append: bool, overwrite: bool) -> None:
    """Refuse, before any work, to replace an existing output without `overwrite` or to append to a missing one."""
    exists = os.path.exists(out_path)
    if append and overwrite:
        raise ValueError("append and overwrite contradict each other: choose one")
    if append and not exists:
        raise FileNotFoundError(f"{out_path}: no such dataset to append to")
    if not append and exists and not overwrite:
        raise FileExistsError(f"{out_path} exists; pass overwrite=True (--overwrite) to replace it")


# Settings that may differ between the episodes of one file: where JAX ran, and how MJX batches were chunked.
_APPEND_MAY_DIFFER = frozenset({"jax_platform", "mjx_chunk"})


def _flat_env_args(env_args: dict) -> dict:
    """env_args with robomimic's nested `env_kwargs` spread out beside the other keys (a key at both levels keeps
    its top-level value), so that a refusal names the setting that differs, not the whole nested dict."""
    nested = env_args.get("env_kwargs")
    flat = {k: v for k, v in env_args.items() if k != "env_kwargs"}
    if isinstance(nested, dict):
        flat.update({k: v for k, v in nested.items() if k not in flat})
    elif nested is not None:
        flat["env_kwargs"] = nested
    return flat


def _check_append_env(out_path, env_args: dict) -> None:
    """Refuse, before simulating, to append episodes from another env (backend, scene, timing) than the file's:
    the file's `env_args` describe every episode in it."""
    have, now = _flat_env_args(data.validate_dataset(out_path).env_args), _flat_env_args(env_args)
    bad = sorted(k for k in set(have) & set(now) - _APPEND_MAY_DIFFER if have[k] != now[k])
    if bad:
        diffs = "; ".join(f"{k}: file {have[k]!r}, now {now[k]!r}" for k in bad)
        raise ValueError(f"{out_path}: recorded with other env settings ({diffs}); append with the same backend "
                         f"and settings, or write a new file")


def rerender(src_path, out_path, camera_configs: Sequence[cameras.CameraConfig], image_size: int | None = None,
             render_workers: int | str = "auto", overwrite: bool = False, progress: bool = True,
             command: Mapping[str, Any] | None = None) -> dict:
    """Write a copy of `src_path` whose external images are re-rendered from `camera_configs`.

    Low-dimensional data, actions, states and the hand view are copied unchanged (the hand camera moves with
    the robot); the external images are rendered from the stored simulator states, without re-simulating.
    With the original cameras the external pixels match the source except for ~0.01% of edge pixels (the
    tile layout differs from collection's, see the module docstring). The source's recorded invocations
    (`data.ATTR_COMMANDS`) are kept and `command`, when given, is added after them.
    """
    t0 = time.perf_counter()
    _check_output(out_path, False, overwrite)
    if os.path.exists(out_path) and os.path.samefile(src_path, out_path):
        raise ValueError(f"rerender: the output {out_path} is the source file; write to another path")
    info = data.validate_dataset(src_path)
    hand_size = info.image_shapes.get(HAND)
    size = image_size or (hand_size[0] if hand_size else 84)
    external = list(camera_configs)
    from mjx_visuomotor.render import Renderer

    model = scene.build_model(_scene_config(info.env_args, src_path))
    want, have = info.env_args.get("model_hash"), scene.model_hash(model)
    if want and want != have:
        if info.env_args.get("model_hash_version") != scene.MODEL_HASH_VERSION:
            raise data.DatasetError(f"{src_path}: recorded by an older mjx_visuomotor whose scene hash "
                                    f"(version {info.env_args.get('model_hash_version', 1)}) covered fewer fields, so "
                                    f"it cannot be checked against this scene (hash v{scene.MODEL_HASH_VERSION} "
                                    f"{have}); collect it again")
        raise data.DatasetError(f"{src_path}: recorded with scene hash {want}, this scene is {have}; "
                                f"re-rendering would not reproduce the recorded scene")
    renderer = Renderer(model, size, size, workers=render_workers, max_cameras=max(1, len(external)))
    bar = _progress(info.num_episodes, "rerender", progress)

    def rerendered(ep: data.Episode) -> data.Episode:
        images = render_episode(renderer, ep.states, external)
        if HAND in ep.images and ep.images[HAND].shape[1] == size:
            images[HAND] = ep.images[HAND]  # the hand view does not change: keep the recorded bytes
        if bar is not None:
            bar.update(1)
        interrupt.check()
        return dataclasses.replace(ep, images=images)

    def episodes():
        with data.open_dataset(src_path) as src:  # validated once, not once per episode
            for i in range(info.num_episodes):
                yield rerendered(data.read_episode(src, i))

    try:
        data.write_dataset(out_path, episodes(), env_args=info.env_args, overwrite=overwrite,
                           camera_configs=camera_configs_attr(external, size), state_spec=info.state_spec,
                           commands=[*data.read_commands(src_path), *([] if command is None else [command])])
    finally:
        renderer.close()
        if bar is not None:
            bar.close()
    return {"path": str(out_path), "episodes": info.num_episodes, "cameras": len(external),
            "seconds": round(time.perf_counter() - t0, 2)}
