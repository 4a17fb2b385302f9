"""Demonstration collection and re-rendering: expert episodes -> robomimic-style HDF5 (see `data`).

`collect(...)` runs the scripted expert on a batch of object configurations (all episodes step together on
the chosen physics backend), renders every step from the hand camera and the requested external camera
configurations, and streams the episodes to an HDF5 file written atomically. Each step stores the full
simulator state, so `rerender(...)` can produce the same trajectories seen from new cameras without
re-simulating (the paper's "same baseline trajectories" under each camera configuration).

Camera names in files: `hand` and `external_<k>` for the k-th external camera configuration.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_visuomotor import cameras, data, interrupt
from mjx_visuomotor.sim import env as envm, expert, objects, scene

HAND = "hand"


def external_name(k: int) -> str:
    return f"external_{k}"


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    image_size: int = 84
    # Std (m) of Gaussian noise added to the executed xyz each step (labels stay clean). Measured expert success
    # (100 configs, C backend): 0 -> 100%, 5 mm -> 99%, 1 cm -> 61%, 2 cm -> 6% (its phases use ~1 cm tolerances).
    action_noise: float = 0.0
    gripper_flip_prob: float = 0.0  # probability of flipping the executed gripper command
    seed: int = 0
    render_workers: int | str = "auto"

    def __post_init__(self):
        if self.image_size not in range(32, 513):
            raise ValueError(f"image_size={self.image_size} must be in [32, 512] px")
        if not (0.0 <= self.action_noise <= 0.1):
            raise ValueError(f"action_noise={self.action_noise} must be in [0, 0.1] m")
        if not (0.0 <= self.gripper_flip_prob <= 0.5):
            raise ValueError(f"gripper_flip_prob={self.gripper_flip_prob} must be in [0, 0.5]")


@dataclasses.dataclass
class _Labels:
    """Duck-typed state for `expert.expert_action` built from recorded arrays."""

    ee_pos: np.ndarray
    cube_pos: np.ndarray
    target_pos: np.ndarray
    gripper: np.ndarray


@functools.lru_cache(maxsize=8)
def noisy_expert(cfg: CollectConfig) -> Callable:
    """Expert policy with executed-action noise, deterministic in (seed, step): pure, works inside scan."""
    base = jax.random.PRNGKey(cfg.seed)

    def policy(state):
        action = expert.expert_action(state)
        if cfg.action_noise == 0 and cfg.gripper_flip_prob == 0:
            return action
        key = jax.random.fold_in(base, jnp.asarray(state.step).reshape(-1)[0])
        k1, k2 = jax.random.split(key)
        xyz = action[..., :3] + cfg.action_noise * jax.random.normal(k1, action[..., :3].shape)
        flip = jax.random.bernoulli(k2, cfg.gripper_flip_prob, action[..., 3:].shape)
        grip = jnp.where(flip, 1.0 - action[..., 3:], action[..., 3:])
        return jnp.concatenate([xyz, grip], axis=-1)

    return policy


def camera_configs_attr(external: Sequence[cameras.CameraConfig], image_size: int) -> dict:
    out = {external_name(k): {**c.to_dict(), "height": image_size, "width": image_size}
           for k, c in enumerate(external)}
    out[HAND] = {"type": "eye_in_hand", "mjcf_camera": scene.HAND_CAMERA, "height": image_size,
                 "width": image_size}
    return out


RENDER_CHUNK = 64  # states per render call; collect and rerender must use the same tile layout


def render_episode(renderer, states, external) -> dict[str, np.ndarray]:
    """Images {camera name: (T, H, W, 3)} of one episode's state vectors (T, S), external views + hand.

    Always rendered in chunks of RENDER_CHUNK states with the hand view included, so re-rendering with the
    original cameras reproduces the stored pixels exactly (llvmpipe's edge pixels depend on tile position).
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


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="ep")


def collect(out_path, object_configs, camera_configs: Sequence[cameras.CameraConfig] = cameras.CANONICAL,
            env_cfg: envm.EnvConfig = envm.EnvConfig(), cfg: CollectConfig = CollectConfig(),
            object_config_ids: Sequence[int] | None = None, dagger_round: int = 0, append: bool = False,
            overwrite: bool = False, progress: bool = True, env=None) -> dict:
    """Run the expert on every object configuration, render, and write (or append) an HDF5 dataset.

    object_configs: (N, 5). Returns a summary dict (episodes, success rate, frames, bytes, seconds). An existing
    `out_path` is replaced only with `overwrite` (checked before simulating); `append` needs an existing file.
    """
    t0 = time.perf_counter()
    _check_output(out_path, append, overwrite)
    oc = objects.validate_object_configs(object_configs)
    ids = list(range(len(oc))) if object_config_ids is None else [int(i) for i in object_config_ids]
    if len(ids) != len(oc):
        raise ValueError(f"got {len(ids)} object_config_ids for {len(oc)} object configs")
    external = list(camera_configs)
    own_env = env is None
    env = envm.make_env(env_cfg) if own_env else env
    state = env.reset(jax.random.PRNGKey(cfg.seed), oc)
    final, traj = envm.rollout(env, state, noisy_expert(cfg))
    t_sim = time.perf_counter() - t0
    labels = np.asarray(expert.expert_action(_Labels(traj["ee_pos"], traj["cube_pos"], traj["target_pos"],
                                                     traj["gripper"])), np.float32)
    success = np.asarray(traj["success"])
    from mjx_visuomotor.render import Renderer

    renderer = Renderer(env.model, cfg.image_size, cfg.image_size, workers=cfg.render_workers,
                        max_cameras=max(1, len(external)))
    bar = _progress(len(oc), "collect", progress)

    def episodes():
        for i in range(len(oc)):
            images = render_episode(renderer, traj["state_vector"][:, i], external)
            ep = data.Episode(
                images=images, ee_pos=traj["ee_pos"][:, i].astype(np.float32),
                gripper=traj["gripper"][:, i, None].astype(np.float32), actions=labels[:, i],
                executed_actions=traj["action"][:, i].astype(np.float32),
                states=traj["state_vector"][:, i].astype(np.float64), success=success[:, i],
                lifted=np.asarray(traj["lifted"][:, i]), object_config_id=ids[i],
                object_config=objects.ObjectConfig.from_array(oc[i]).to_dict(),
                episode_success=bool(success[-1, i]), round=dagger_round)
            if bar is not None:
                bar.update(1)
            interrupt.check()  # Ctrl-C stops here; the writer then deletes its temp file
            yield ep

    try:
        if append:
            data.append_episodes(out_path, episodes(), round=dagger_round)
        else:
            data.write_dataset(out_path, episodes(), env_args=_env_args(env), overwrite=overwrite,
                               camera_configs=camera_configs_attr(external, cfg.image_size),
                               state_spec=envm.STATE_SPEC_NAME)
    finally:
        renderer.close()
        if bar is not None:
            bar.close()
        if own_env and hasattr(env, "close"):
            env.close()
    dt = time.perf_counter() - t0
    frames = len(oc) * env_cfg.episode_length * (len(external) + 1)
    return {"path": str(out_path), "episodes": len(oc), "success_rate": float(success[-1].mean()),
            "steps": int(len(oc) * env_cfg.episode_length), "frames": int(frames),
            "bytes": int(os.path.getsize(out_path)), "seconds": round(dt, 2), "sim_seconds": round(t_sim, 2),
            "episodes_per_s": len(oc) / dt, "frames_per_s": frames / dt}


def _check_output(out_path, append: bool, overwrite: bool) -> None:
    """Refuse, before any work, to replace an existing output without `overwrite` or to append to a missing one."""
    exists = os.path.exists(out_path)
    if append and overwrite:
        raise ValueError("append and overwrite contradict each other: choose one")
    if append and not exists:
        raise FileNotFoundError(f"{out_path}: no such dataset to append to")
    if not append and exists and not overwrite:
        raise FileExistsError(f"{out_path} exists; pass overwrite=True (--overwrite) to replace it")


def _env_args(env) -> dict:
    return {**env.cfg.to_dict(), "model_hash": scene.model_hash(env.model), "state_spec": envm.STATE_SPEC_NAME}


def rerender(src_path, out_path, camera_configs: Sequence[cameras.CameraConfig], image_size: int | None = None,
             render_workers: int | str = "auto", overwrite: bool = False, progress: bool = True) -> dict:
    """Write a copy of `src_path` whose external images are re-rendered from `camera_configs`.

    Low-dimensional data, actions, states and the hand view are copied unchanged (the hand camera moves with
    the robot); the external images are rendered from the stored simulator states, without re-simulating.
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

    model = scene.build_model()
    want = info.env_args.get("model_hash")
    if want and want != scene.model_hash(model):
        raise data.DatasetError(f"{src_path}: recorded with scene hash {want}, this scene is "
                                f"{scene.model_hash(model)}; re-rendering would not reproduce the recorded scene")
    renderer = Renderer(model, size, size, workers=render_workers, max_cameras=max(1, len(external)))
    bar = _progress(info.num_episodes, "rerender", progress)

    def episodes():
        for i in range(info.num_episodes):
            ep = data.read_episode(src_path, i)
            images = render_episode(renderer, ep.states, external)
            if HAND in ep.images and ep.images[HAND].shape[1] == size:
                images[HAND] = ep.images[HAND]  # identical anyway; keep the recorded bytes
            if bar is not None:
                bar.update(1)
            interrupt.check()
            yield dataclasses.replace(ep, images=images)

    try:
        data.write_dataset(out_path, episodes(), env_args=info.env_args, overwrite=overwrite,
                           camera_configs=camera_configs_attr(external, size), state_spec=info.state_spec)
    finally:
        renderer.close()
        if bar is not None:
            bar.close()
    return {"path": str(out_path), "episodes": info.num_episodes, "cameras": len(external),
            "seconds": round(time.perf_counter() - t0, 2)}
