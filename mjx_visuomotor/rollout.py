"""Batched rollouts of any policy, with rendering at every control step: the one path used by collection
(the expert alone), DAgger (learner and expert mixed by beta) and evaluation (the learner alone).

    result = rollout(env, renderer, camera_configs, object_configs, policy=policy, params=params, beta=0.3,
                     seed=0, round=k)
    episodes = result.episodes()          # data.Episode per environment, labels = the expert's clean actions

At each control step all B environments are observed (`observation.observe`: the hand + external views rendered
as one batch), the expert labels every visited state (`sim.expert.expert_action`), the learner acts
(`policy(params, obs) -> (B, 4)`, jitted once per policy function), a per-environment coin chooses the expert's
action with probability beta (imitation's DAgger), executed-action noise is added, and the env steps. All
randomness comes from `seeding` streams keyed by (seed, round, episode id, step), so an episode does not
depend on its batch. The host loop works with either env backend (`env.step` is jitted inside MJX's env).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import jax
import numpy as np

from mjx_visuomotor import cameras, data, interrupt, observation, seeding
from mjx_visuomotor.sim import controller, expert, objects
from mjx_visuomotor.sim import state as statem

Policy = Callable[[Any, dict], Any]  # (params, obs) -> (B, 4) actions

_JITTED: collections.OrderedDict = collections.OrderedDict()  # policy function -> jax.jit(policy), LRU
_MAX_JITTED = 16


def jitted_policy(policy: Policy) -> Callable:
    """`jax.jit(policy)`, built once per policy function, so new params (same shapes) compile nothing new.

    Cached by the function object (the last 16): pass a module-level function or another long-lived
    callable, not a fresh lambda or bound method per call (each of those would compile again).
    """
    try:
        fn = _JITTED.pop(policy, None)
    except TypeError:  # unhashable callable: jit without caching
        return jax.jit(policy)
    _JITTED[policy] = fn = jax.jit(policy) if fn is None else fn
    while len(_JITTED) > _MAX_JITTED:
        _JITTED.popitem(last=False)
    return fn


@dataclasses.dataclass(frozen=True)
class _Kinematics:
    ee_pos: Any
    cube_pos: Any
    target_pos: Any
    gripper: Any


@functools.partial(jax.jit, static_argnames="cfg")
def _expert_label(ee_pos, cube_pos, target_pos, gripper, cfg: expert.ExpertConfig):
    return expert.expert_action(_Kinematics(ee_pos, cube_pos, target_pos, gripper), cfg)


def expert_config_for(env) -> expert.ExpertConfig:
    """The expert's config for env's scene: its `cube_half_size` must be the scene's, or every phase test
    (holding, placed, on the table) and hence every DAgger label is computed for the wrong cube."""
    return expert.ExpertConfig(cube_half_size=env.cfg.scene.cube_half_size)


@dataclasses.dataclass(frozen=True, eq=False)
class Rollout:
    """What a rollout visited: (B, T, ...) numpy arrays, step t = the state before the t-th action.

    images: {camera: (B, T, H, W, 3) uint8} (empty without record_images); ee_pos (B, T, 3), gripper (B, T, 1)
    float32: the observations. actions (B, T, 4): the expert's clean label at each state; learner_actions
    (B, T, 4) or None without a policy; expert_acted (B, T) bool; executed_actions (B, T, 4): what ran, noise
    included; states (B, T, S) float64 `STATE_SPEC` vectors; success, lifted (B, T) bool after each step.
    seconds: wall time spent in sim (reset, steps, state vectors), render, policy, expert (labels), record.
    """

    images: dict[str, np.ndarray]
    ee_pos: np.ndarray
    gripper: np.ndarray
    actions: np.ndarray
    learner_actions: np.ndarray | None
    expert_acted: np.ndarray
    executed_actions: np.ndarray
    states: np.ndarray
    success: np.ndarray
    lifted: np.ndarray
    object_configs: np.ndarray  # (B, 5)
    episode_ids: np.ndarray  # (B,)
    round: int
    seconds: dict[str, float]
    episode_cameras: np.ndarray | None = None  # (B, C, 8): each episode's own external cameras, when they differ

    @property
    def batch_size(self) -> int:
        return int(self.actions.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.actions.shape[1])

    def episodes(self, object_config_ids: Sequence[int] | None = None,
                 round: int | None = None) -> Iterator[data.Episode]:
        """One `data.Episode` per environment, built lazily (object_config_id defaults to the episode id, round
        to the rollout's round). Images are copied per episode, so a writer holding one episode does not keep
        the whole (B, T, ...) image buffers alive once the rollout is dropped."""
        if not self.images:
            raise ValueError("this rollout ran with record_images=False: it has no images to build episodes from")
        ids = self.episode_ids if object_config_ids is None else list(object_config_ids)
        if len(ids) != self.batch_size:
            raise ValueError(f"got {len(ids)} object_config_ids for {self.batch_size} episodes")
        rnd = self.round if round is None else round
        for i in range(self.batch_size):
            yield data.Episode(
                images={cam: imgs[i].copy() for cam, imgs in self.images.items()}, ee_pos=self.ee_pos[i],
                gripper=self.gripper[i], actions=self.actions[i], executed_actions=self.executed_actions[i],
                states=self.states[i], success=self.success[i], lifted=self.lifted[i],
                object_config_id=int(ids[i]),
                object_config=objects.ObjectConfig.from_array(self.object_configs[i]).to_dict(),
                episode_success=bool(self.success[i, -1]), round=int(rnd),
                camera_configs=None if self.episode_cameras is None else {
                    observation.external_name(k): cameras.CameraConfig.from_array(c).to_dict()
                    for k, c in enumerate(self.episode_cameras[i])})

    def summary(self) -> dict:
        """Episode-level rates: success (placed at the last step), lifted (at any step), expert share."""
        return {"episodes": self.batch_size, "steps": self.n_steps,
                "success_rate": float(self.success[:, -1].mean()), "lifted_rate": float(self.lifted.any(1).mean()),
                "expert_fraction": float(self.expert_acted.mean())}


def _check_rate(name: str, v, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not 0 <= v <= hi:
        raise ValueError(f"{name}={v!r} must be a number in [0, {hi}]")
    return float(v)


def rollout(env, renderer, camera_configs: Sequence[cameras.CameraConfig], object_configs, *,
            policy: Policy | None = None, params: Any = None, beta: float | None = None,
            action_noise: float = 0.0, gripper_flip_prob: float = 0.0, seed: int = 0, round: int = 0,
            episode_ids: Sequence[int] | None = None, n_steps: int | None = None, record_images: bool = True,
            progress: bool = False, on_step: Callable[[int], None] | None = None,
            random_steps: int = 0, view_control: observation.ViewControl | None = None) -> Rollout:
    """Roll out `policy` (None: the expert) on object_configs (B, 5) for n_steps (default: episode length).

    beta: probability, per environment and step, of executing the expert's action instead of the learner's
    (default 1 without a policy, 0 with one). action_noise: std (m) of Gaussian noise on the executed xyz;
    gripper_flip_prob: probability of flipping the executed gripper command (g -> 1 - g). Labels stay clean.
    random_steps: the first k control steps execute uniform random actions (xyz in the controller's workspace box,
    gripper 0/1; stream RANDOM_ACTIONS) instead of the policy/expert mix - the states a poor learner leaves
    behind, to test that the expert takes over from them; labels are recorded as always. episode_ids (default 0..B-1, unique) and round key every random draw (`seeding`), with `seed`.
    renderer: a `render.Renderer` of env's scene; camera_configs: the external cameras, C CameraConfigs for every
    episode or a (B, C, 8) array of each episode's own (camera randomisation). renderer None (with
    policy None and record_images False) rolls the expert out without rendering anything, e.g. to measure its
    success (`mjxv expert`); `images` is then empty. Calls
    `interrupt.check()` every control step; `on_step(t)`, if given, after each (e.g. to drive a caller's progress
    bar). view_control (an `observation.ViewControl`): the learner is given that camera's images shuffled across
    the batch's episodes (or blanked) at every step; the expert's labels and the recorded images stay the true ones.
    A policy with a `cameras` attribute (its observation image keys, as `policy.make_act` sets) is shown only those
    cameras when images are not recorded, and only those are rendered (a hand-only policy's rollout skips the
    external view), with exactly the pixels of a full rendering.
    Returns a `Rollout` of (B, T, ...) arrays.
    """
    oc = objects.validate_object_configs(object_configs)
    b = len(oc)
    cams = observation.check_camera_configs(camera_configs, b)
    ids = seeding.check_episode_ids(np.arange(b) if episode_ids is None else episode_ids)
    if len(ids) != b:
        raise ValueError(f"got {len(ids)} episode_ids for {b} object configs")
    t_max = env.cfg.episode_length if n_steps is None else n_steps
    if isinstance(t_max, bool) or not isinstance(t_max, (int, np.integer)) or not 1 <= t_max <= 10_000:
        raise ValueError(f"n_steps={n_steps!r} must be an int in [1, 10000]")
    if policy is None:
        if beta not in (None, 1, 1.0):
            raise ValueError(f"beta={beta!r} mixes in a learner, but policy is None (pure expert)")
        beta = 1.0
    elif not callable(policy):
        raise ValueError(f"policy must be callable (params, obs) -> (B, 4) actions, got {type(policy).__name__}")
    beta = _check_rate("beta", 0.0 if beta is None else beta, 1.0)
    if isinstance(random_steps, bool) or not isinstance(random_steps, (int, np.integer)) or \
            not 0 <= random_steps <= t_max:
        raise ValueError(f"random_steps={random_steps!r} must be an int in [0, n_steps={t_max}]")
    action_noise = _check_rate("action_noise", action_noise, 0.1)
    gripper_flip_prob = _check_rate("gripper_flip_prob", gripper_flip_prob, 1.0)
    if view_control is not None:
        if not isinstance(view_control, observation.ViewControl):
            raise ValueError(f"view_control must be an observation.ViewControl, got {type(view_control).__name__}")
        if policy is None:
            raise ValueError("view_control changes what the learner sees, but policy is None (pure expert)")
        view_control.check_batch(b)
    if renderer is None and (policy is not None or record_images):
        raise ValueError("renderer=None renders nothing: only for the expert alone (policy None) with "
                         "record_images=False")
    if renderer is not None and renderer.state_size != env.state_size:
        raise ValueError(f"the renderer's model has state size {renderer.state_size}, the env's {env.state_size}: "
                         f"render the env's scene (Renderer(env.model, ...))")

    # All per-step randomness up front: (B, T, ...) from step keys, independent of B and of the position in it.
    draw = lambda stream, **kw: seeding.per_step(seed, stream, ids, t_max, round=round, **kw)  # noqa: E731
    xyz_noise = draw(seeding.Stream.ACTION_NOISE, shape=(3,), normal=True) * action_noise if action_noise else None
    flips = draw(seeding.Stream.GRIPPER_FLIP) < gripper_flip_prob if gripper_flip_prob else None
    if random_steps:
        u = draw(seeding.Stream.RANDOM_ACTIONS, shape=(4,))
        lo, hi = controller.WORKSPACE_LOW, controller.WORKSPACE_HIGH
        random_actions = np.concatenate([lo + (hi - lo) * u[..., :3], (u[..., 3:] < 0.5)], -1).astype(np.float32)
    coin = draw(seeding.Stream.BETA) < beta if 0 < beta < 1 else np.full((b, t_max), beta == 1)
    coin[:, :random_steps] = False  # the random start: nobody's policy acted
    act = None if policy is None else jitted_policy(policy)
    # Without recording, render only the cameras the policy reads, when it says (`policy.make_act`'s `cameras`).
    reads = None if policy is None or record_images else _policy_cameras(policy, cams)
    expert_cfg = expert_config_for(env)
    timer = dict.fromkeys(("sim", "render", "policy", "expert", "record"), 0.0)
    clock = time.perf_counter

    t0 = clock()
    state = env.reset(seeding.episode_keys(seed, seeding.Stream.RESET, ids, round), oc)
    timer["sim"] += clock() - t0
    rec: dict[str, np.ndarray] = {}
    bar = _progress(t_max, progress)
    try:
        for t in range(t_max):
            t0 = clock()
            vectors = statem.state_vectors(env.model, state)
            t1 = clock()
            obs = (observation.observe_vectors(vectors, state.ee_pos, state.gripper, renderer, cams, only=reads)
                   if renderer is not None else observation.low_dim(state.ee_pos, state.gripper))
            t2 = clock()
            label = np.asarray(_expert_label(state.ee_pos, state.cube_pos, state.target_pos, state.gripper,
                                             expert_cfg), np.float32)
            t3 = clock()
            seen = obs if view_control is None else view_control.apply(obs)
            learner = None if act is None else _check_policy_output(act(params, seen), b)
            t4 = clock()
            executed = label if learner is None else np.where(coin[:, t, None], label, learner)
            if t < random_steps:
                executed = random_actions[:, t]
            if xyz_noise is not None or flips is not None:
                executed = executed.copy()
                if xyz_noise is not None:
                    executed[:, :3] += xyz_noise[:, t]
                if flips is not None:
                    executed[:, 3] = np.where(flips[:, t], 1.0 - executed[:, 3], executed[:, 3])
            if not rec:
                rec = _allocate(b, t_max, obs, vectors, policy is not None, record_images)
            _record(rec, t, obs, vectors, label, learner, executed, record_images)
            t5 = clock()
            state = env.step(state, executed)
            rec["success"][:, t], rec["lifted"][:, t] = np.asarray(state.success), np.asarray(state.lifted)
            t6 = clock()
            timer["sim"] += (t1 - t0) + (t6 - t5)
            timer["render"] += t2 - t1
            timer["expert"] += t3 - t2
            timer["policy"] += t4 - t3
            timer["record"] += t5 - t4
            if bar is not None:
                bar.update(1)
            if on_step is not None:
                on_step(t)
            interrupt.check()  # Ctrl-C stops between control steps
    finally:
        if bar is not None:
            bar.close()
    return Rollout(images=rec.pop("images"), expert_acted=coin, object_configs=oc, episode_ids=ids.astype(np.int64),
                   round=int(round), seconds=timer, learner_actions=rec.pop("learner_actions", None),
                   episode_cameras=cams if isinstance(cams, np.ndarray) else None, **rec)


def _policy_cameras(policy, cams) -> tuple[str, ...] | None:
    """The observation image keys `policy` reads (its `cameras` attribute), or None (unknown: render every camera)."""
    reads = getattr(policy, "cameras", None)
    if reads is None:
        return None
    n_ext = cams.shape[1] if isinstance(cams, np.ndarray) else len(cams)
    missing = sorted(set(reads) - set(observation.camera_names(n_ext)))
    if missing:
        raise ValueError(f"the policy reads camera(s) {missing}, but the rollout has {n_ext} external camera "
                         f"config(s): {list(observation.camera_names(n_ext))}")
    return tuple(reads)


def _check_policy_output(actions, b: int) -> np.ndarray:
    a = np.asarray(actions, np.float32)
    if a.shape != (b, 4):
        raise ValueError(f"policy returned actions of shape {a.shape}; expected ({b}, 4) = (batch, [x, y, z, "
                         f"gripper])")
    return a


def _allocate(b: int, t: int, obs: dict, vectors: np.ndarray, learner: bool, images: bool) -> dict:
    """(B, T, ...) buffers for a whole rollout; images are the bulk (B x T x views x H x W x 3 bytes)."""
    rec = {"images": {c: np.empty((b, t) + v.shape[1:], np.uint8) for c, v in obs["images"].items()} if images
           else {},
           "ee_pos": np.empty((b, t, 3), np.float32), "gripper": np.empty((b, t, 1), np.float32),
           "actions": np.empty((b, t, 4), np.float32), "executed_actions": np.empty((b, t, 4), np.float32),
           "states": np.empty((b, t, vectors.shape[1]), np.float64), "success": np.empty((b, t), bool),
           "lifted": np.empty((b, t), bool)}
    if learner:
        rec["learner_actions"] = np.empty((b, t, 4), np.float32)
    return rec


def _record(rec, t, obs, vectors, label, learner, executed, images: bool) -> None:
    if images:
        for c, v in obs["images"].items():
            rec["images"][c][:, t] = v
    rec["ee_pos"][:, t], rec["gripper"][:, t] = obs["ee_pos"], obs["gripper"]
    rec["actions"][:, t], rec["executed_actions"][:, t], rec["states"][:, t] = label, executed, vectors
    if learner is not None:
        rec["learner_actions"][:, t] = learner


def _progress(total: int, enabled: bool):
    from mjx_visuomotor import progress

    return progress.bar(total, "rollout", enabled=enabled)

