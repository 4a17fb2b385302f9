"""Pick-and-place environment in the Brax / MuJoCo Playground style, on two physics backends.

`env = make_env(EnvConfig(backend=...))`; `state = env.reset(keys, object_configs)`; `state = env.step(state,
actions)`. Both calls take and return batches (leading dimension B). All that changes lives in the immutable
`State` pytree; the env object only holds the model and the configuration.

Backends (one API):
* `mjx`: MJX's JAX implementation. `env.reset_one` / `env.step_one` are pure single-environment functions
  that jit and vmap (and differentiate); the batched calls are `jit(vmap(...))` of them.
* `mujoco`: C MuJoCo, batched over environments on threads with `mujoco.rollout`; an order of magnitude
  faster on CPUs. Its `State.physics` is the flattened `mjSTATE_FULLPHYSICS` vector per environment.
`backend="auto"` picks `mujoco` on CPU hosts and `mjx` when JAX sees an accelerator. On CPU, MJX batches
above `CPU_MJX_CHUNK` run in chunks (a jaxlib deadlock, see `EnvConfig.mjx_chunk`); on accelerators unchunked.
`env.env_args()` is what a dataset records about the environment that produced it, robomimic's `env_name`, `type`
and `env_kwargs` included (`EnvConfig.from_kwargs(env_args["env_kwargs"])` rebuilds the config).

Action (B, 4): absolute TCP target xyz (world = robot base frame, clipped to `controller.WORKSPACE_*`)
and gripper (> 0.5 closes). Non-finite entries raise ValueError in the batched calls; inside jit (where
values cannot be checked) a non-finite xyz holds the current TCP position and a non-finite gripper opens.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

from mjx_visuomotor.data.schema import ROBOMIMIC_ENV_TYPE
from mjx_visuomotor.sim import controller, objects, scene, tasks

from mjx_visuomotor.sim.state import (CONTROL_SPEC, PHYSICS_SPEC, STATE_SPEC, STATE_SPEC_NAME,  # noqa: F401
                                       mjx_state_vector, state_layout, state_vector_from_physics)

LIFT_HEIGHT = 0.10  # cube bottom at least this far above the table counts as lifted
SUCCESS_MAX_SPEED = 0.05  # m/s: the cube must be resting
SUCCESS_MIN_OPENING = 0.03  # per-finger opening (m): the gripper must be open
CPU_MJX_CHUNK = 64  # MJX chunk size on CPU (see `EnvConfig.mjx_chunk`)
ENV_NAME = "MjxvPandaPickPlace"  # a dataset's env_args["env_name"] (robomimic's name of the env it came from)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    backend: str = "auto"  # "mujoco" | "mjx" | "auto"
    control_hz: float = 20.0
    episode_length: int = 80
    init_joint_noise: float = 0.02  # rad, uniform, drawn from the reset key
    scene: scene.SceneConfig = scene.SceneConfig()
    controller: controller.ControllerConfig = controller.ControllerConfig()
    nthread: int | None = None  # mujoco backend threads (default: CPU count)
    # MJX: batches larger than this run as a sequential `lax.map` over vmapped chunks of this size. It exists
    # for a CPU bug: jaxlib's batched LAPACK Cholesky (used by MJX's Newton solver) deadlocks its thread pool at
    # batch 256 on 2 cores (ParallelBatchMap waits for workers that are all blocked); chunks of 64 never split
    # and run as fast. On an accelerator chunks would only serialise the batch (4096 = 64 sequential steps).
    # None (default): `CPU_MJX_CHUNK` when JAX runs on the CPU, unchunked on accelerators; an int is always used.
    mjx_chunk: int | None = None
    # The task (`tasks.TASKS`): it sets the scene's hand camera. The library's default is the scene every result
    # before tasks was measured on (tasks.LEGACY); the presets choose tasks.DEFAULT.
    task: str = tasks.LEGACY

    def __post_init__(self):
        if self.backend not in ("mujoco", "mjx", "auto"):
            raise ValueError(f"backend={self.backend!r} must be 'mujoco', 'mjx' or 'auto'")
        task = tasks.get(self.task)
        fovy, default = self.scene.hand_camera_fovy, scene.SceneConfig.hand_camera_fovy
        if fovy != task.hand_camera_fovy:
            if fovy != default:
                raise ValueError(f"scene.hand_camera_fovy={fovy:g} but task {task.name!r} has a "
                                 f"{task.hand_camera_fovy:g} deg hand camera: the task sets it (choose the task)")
            object.__setattr__(self, "scene", dataclasses.replace(self.scene, hand_camera_fovy=task.hand_camera_fovy))
        if not 5 <= self.control_hz <= 100:
            raise ValueError(f"control_hz={self.control_hz} must be in [5, 100]")
        ratio = 1.0 / (self.control_hz * self.scene.timestep)
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"control_hz={self.control_hz} must divide 1/timestep={1 / self.scene.timestep:g}")
        if not 1 <= self.episode_length <= 10_000:
            raise ValueError(f"episode_length={self.episode_length} must be in [1, 10000]")
        if self.mjx_chunk is not None and (isinstance(self.mjx_chunk, bool) or not isinstance(self.mjx_chunk, int)
                                           or not 1 <= self.mjx_chunk <= 4096):
            raise ValueError(f"mjx_chunk={self.mjx_chunk!r} must be None or an int in [1, 4096]")
        if not 0 <= self.init_joint_noise <= 0.2:
            raise ValueError(f"init_joint_noise={self.init_joint_noise} must be in [0, 0.2] rad")

    @property
    def substeps(self) -> int:
        return int(round(1.0 / (self.control_hz * self.scene.timestep)))

    def resolved_backend(self) -> str:
        if self.backend != "auto":
            return self.backend
        return "mujoco" if jax.default_backend() == "cpu" else "mjx"

    def resolved_mjx_chunk(self) -> int | None:
        """The MJX chunk size to apply: `mjx_chunk` if given, else `CPU_MJX_CHUNK` on CPU and None (no
        chunking) on accelerators."""
        if self.mjx_chunk is not None:
            return self.mjx_chunk
        return CPU_MJX_CHUNK if jax.default_backend() == "cpu" else None

    def to_dict(self) -> dict:
        """The settings as JSON-able values (see `env_args` on the env objects for what a dataset stores)."""
        return {"backend": self.resolved_backend(), **self._task_field(), "control_hz": self.control_hz,
                "substeps": self.substeps,
                "episode_length": self.episode_length, "init_joint_noise": self.init_joint_noise,
                "timestep": self.scene.timestep, "scene": _plain(self.scene), "controller": _plain(self.controller)}

    def with_task(self, name: str) -> EnvConfig:
        """This config on task `name` (its hand camera with it; everything else kept)."""
        return dataclasses.replace(self, task=tasks.get(name).name, scene=dataclasses.replace(
            self.scene, hand_camera_fovy=scene.SceneConfig.hand_camera_fovy))

    def _task_field(self) -> dict:
        """{"task": name}, or {} for tasks.LEGACY: a config or dataset without a task name is of that task, so what
        was written before tasks existed reads back, and resumes, unchanged."""
        return {} if self.task == tasks.LEGACY else {"task": self.task}

    def kwargs(self) -> dict:
        """The config as JSON-able keyword arguments (a dataset's env_args["env_kwargs"]), what `from_kwargs` takes
        back; `nthread` and `mjx_chunk`, which change only the speed, are left out."""
        return {"backend": self.backend, **self._task_field(), "control_hz": self.control_hz,
                "episode_length": self.episode_length,
                "init_joint_noise": self.init_joint_noise, "scene": _plain(self.scene),
                "controller": _plain(self.controller)}

    @classmethod
    def from_kwargs(cls, kwargs: dict) -> "EnvConfig":
        """The EnvConfig of `kwargs()` (or of a JSON copy of it: lists become tuples again)."""
        def config(kind, d):
            return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

        kw = dict(kwargs)
        if "scene" in kw:
            kw["scene"] = config(scene.SceneConfig, kw["scene"])
        if "controller" in kw:
            kw["controller"] = config(controller.ControllerConfig, kw["controller"])
        return cls(**kw)


def _plain(config) -> dict:
    """A flat config dataclass as a dict of JSON values (tuples become lists, as JSON reads them back)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


@flax.struct.dataclass
class State:
    """One environment's state (or a batch: every leaf gets a leading (B,) dimension)."""

    physics: Any  # mjx.Data (mjx) or (nstate,) float64 mjSTATE_FULLPHYSICS vector (mujoco)
    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    ctrl: jax.Array  # (nu,) joint targets being tracked
    mocap_pos: jax.Array  # (1, 3) the target region's mocap body
    sensordata: jax.Array  # (54,) kinematics for the controller (see controller.Kinematics)
    object_config: jax.Array  # (5,)
    step: jax.Array  # () int32 control steps since reset
    ee_pos: jax.Array  # (3,) TCP position
    gripper: jax.Array  # () per-finger opening, m (0.04 open, ~cube half-size when holding)
    cube_pos: jax.Array  # (3,)
    cube_quat: jax.Array  # (4,) wxyz
    target_pos: jax.Array  # (3,)
    lifted: jax.Array  # () bool: cube bottom >= 10 cm above the table
    success: jax.Array  # () bool: cube resting inside the target region with the gripper open


# --------------------------------------------------------------------------------------------------------
# Backend-independent pieces (pure jnp).


def _cube_quat_from_yaw(yaw):
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], axis=-1)


def initial_qpos(key, object_config, cfg: EnvConfig):
    """Initial (qpos (nq,), ctrl (nu,), mocap_pos (1, 3)) for one environment; deterministic in `key`."""
    oc = jnp.asarray(object_config, jnp.float32)
    noise = jax.random.uniform(key, (7,), jnp.float32, -cfg.init_joint_noise, cfg.init_joint_noise)
    q_arm = jnp.asarray(scene.HOME_QPOS, jnp.float32) + noise
    h = cfg.scene.cube_half_size
    cube = jnp.concatenate([jnp.stack([oc[0], oc[1], jnp.float32(h)]), _cube_quat_from_yaw(oc[2])])
    qpos = jnp.concatenate([q_arm, jnp.full((2,), scene.GRIPPER_OPEN, jnp.float32), cube])
    ctrl = jnp.concatenate([q_arm, jnp.full((1,), scene.GRIPPER_OPEN, jnp.float32)])
    mocap = jnp.stack([oc[3], oc[4], jnp.float32(0.0)])[None]
    return qpos, ctrl, mocap


def observe(physics, qpos, qvel, ctrl, mocap_pos, sensordata, object_config, step, cfg: EnvConfig) -> State:
    """Derive the observation, `lifted` and `success` from raw simulator arrays (any leading batch dims)."""
    h = cfg.scene.cube_half_size
    cube_pos, cube_quat = qpos[..., 9:12], qpos[..., 12:16]
    cube_speed = jnp.linalg.norm(qvel[..., 9:12], axis=-1)
    target_pos = mocap_pos[..., 0, :]
    gripper = jnp.mean(qpos[..., 7:9], axis=-1)
    inside = jnp.all(jnp.abs(cube_pos[..., :2] - target_pos[..., :2]) <= cfg.scene.target_half_size, axis=-1)
    resting = (cube_pos[..., 2] < h + 0.005) & (cube_speed < SUCCESS_MAX_SPEED)
    success = inside & resting & (gripper > SUCCESS_MIN_OPENING)
    lifted = cube_pos[..., 2] - h >= LIFT_HEIGHT
    return State(physics=physics, qpos=qpos, qvel=qvel, ctrl=ctrl, mocap_pos=mocap_pos, sensordata=sensordata,
                 object_config=object_config, step=step, ee_pos=controller.Kinematics.tcp_pos(sensordata),
                 gripper=gripper, cube_pos=cube_pos, cube_quat=cube_quat, target_pos=target_pos,
                 lifted=lifted, success=success)


def check_actions(actions, batch: int) -> np.ndarray:
    """Validate a concrete batch of actions: shape (B, 4), finite. Returns float32."""
    a = np.asarray(actions, dtype=np.float32)
    if a.shape != (batch, 4):
        raise ValueError(f"actions must have shape ({batch}, 4) = (batch, [x, y, z, gripper]), got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        env_i, comp = np.argwhere(bad)[0]
        raise ValueError(f"action for environment {env_i} has a non-finite component {comp} ({a[env_i, comp]}); "
                         f"actions must be finite (xyz in metres, gripper > 0.5 closes)")
    return a


def check_reset_args(keys, object_configs):
    object_configs = objects.validate_object_configs(object_configs)
    keys = jnp.asarray(keys)
    if keys.ndim == 1:  # one key for the whole batch
        keys = jax.random.split(keys, len(object_configs))
    if keys.shape[0] != len(object_configs):
        raise ValueError(f"got {keys.shape[0]} keys for {len(object_configs)} object configs")
    return keys, object_configs


class _EnvBase:
    """Shared pieces of the two backends."""

    def __init__(self, cfg: EnvConfig):
        self.cfg = cfg
        self.model = scene.build_model(cfg.scene)
        self.joint_low, self.joint_high = scene.arm_joint_limits(self.model)

    backend: str = ""
    mjx_chunk: int | None = None  # the MJX chunk size applied (None: no chunking, or not MJX)

    def env_args(self) -> dict:
        """The JSON-able settings a dataset stores: the config, the backend actually running, the JAX platform
        (MJX's physics, and the jitted controller of both backends, run on it), the MJX chunk size applied,
        the scene's `model_hash` and the state layout name; and robomimic's env metadata: `env_name` (ENV_NAME),
        `type` (`data.ROBOMIMIC_ENV_TYPE`: none of robomimic's env types, see `data.schema`) and `env_kwargs` (the
        config as `EnvConfig.kwargs`, with the backend that ran)."""
        return {**self.cfg.to_dict(), "backend": self.backend, "jax_platform": jax.default_backend(),
                "mjx_chunk": self.mjx_chunk, "model_hash": scene.model_hash(self.model),
                "model_hash_version": scene.MODEL_HASH_VERSION,
                "state_spec": STATE_SPEC_NAME, "env_name": ENV_NAME, "type": ROBOMIMIC_ENV_TYPE,
                "env_kwargs": {**self.cfg.kwargs(), "backend": self.backend}}

    def _targets(self, sensordata, qpos, actions):
        actions = jnp.asarray(actions, jnp.float32)
        tcp = controller.Kinematics.tcp_pos(sensordata)
        xyz = jnp.where(jnp.isfinite(actions[..., :3]), actions[..., :3], tcp)
        grip = jnp.where(jnp.isfinite(actions[..., 3:]), actions[..., 3:], 0.0)
        return controller.joint_targets(sensordata, qpos[..., :7], jnp.concatenate([xyz, grip], -1),
                                        self.joint_low, self.joint_high, self.cfg.controller)

    def state_vector(self, state: State) -> np.ndarray:
        """(B, S) float64 `STATE_SPEC` vectors (full physics + mocap): enough to re-render or restart any step."""
        raise NotImplementedError

    @property
    def state_size(self) -> int:
        return mujoco.mj_stateSize(self.model, STATE_SPEC)


# --------------------------------------------------------------------------------------------------------
# C MuJoCo backend.


class MujocoEnv(_EnvBase):
    """C MuJoCo, batched with `mujoco.rollout` on a persistent thread pool. Not jittable; same API."""

    backend = "mujoco"

    def __init__(self, cfg: EnvConfig):
        super().__init__(cfg)
        self.nthread = cfg.nthread or max(1, min(os.cpu_count() or 1, 8))
        self._datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self._rollout = mujoco.rollout.Rollout(nthread=self.nthread)
        self._physics_layout = state_layout(self.model, PHYSICS_SPEC)
        self._physics_size = mujoco.mj_stateSize(self.model, PHYSICS_SPEC)
        self._buf: dict[int, dict] = {}
        self._targets_jit = jax.jit(self._targets)
        self._observe_jit = jax.jit(functools.partial(observe, cfg=cfg))
        self._init_jit = jax.jit(jax.vmap(functools.partial(initial_qpos, cfg=cfg)))

    def close(self):
        self._rollout.close()


    def reset(self, keys, object_configs) -> State:
        keys, oc = check_reset_args(keys, object_configs)
        qpos, ctrl, mocap = (np.asarray(x, np.float64) for x in self._init_jit(keys, oc))
        m, d = self.model, self._datas[0]
        b = len(oc)
        physics = np.empty((b, self._physics_size))
        sensordata = np.empty((b, m.nsensordata))
        for i in range(b):
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos[i]
            d.ctrl[:] = ctrl[i]
            d.mocap_pos[:] = mocap[i]
            mujoco.mj_forward(m, d)
            mujoco.mj_getState(m, d, physics[i], PHYSICS_SPEC)
            sensordata[i] = d.sensordata
        return self._make_state(physics, ctrl, mocap, sensordata, oc, np.zeros(b, np.int32))

    def _make_state(self, physics, ctrl, mocap, sensordata, oc, step) -> State:
        q = physics[:, self._physics_layout["QPOS"]]
        v = physics[:, self._physics_layout["QVEL"]]
        obs = self._observe_jit(None, q, v, ctrl, mocap, sensordata, oc, step)
        # Keep the raw simulator arrays as float64 numpy (the engine's precision); derived fields are jax.
        return obs.replace(physics=physics, qpos=q, qvel=v, ctrl=np.asarray(ctrl), mocap_pos=mocap,
                           sensordata=sensordata, object_config=np.asarray(oc), step=np.asarray(step))

    def step(self, state: State, actions) -> State:
        b = state.qpos.shape[0]
        actions = check_actions(actions, b)
        ctrl = np.asarray(self._targets_jit(state.sensordata, state.qpos, actions), np.float64)
        buf = self._buffers(b)
        nu = self.model.nu  # control rows: [ctrl (nu), mocap_pos (3 nmocap), mocap_quat (identity, prefilled)]
        buf["control"][:, :, :nu] = ctrl[:, None, :]
        buf["control"][:, :, nu:nu + 3 * self.model.nmocap] = np.asarray(state.mocap_pos).reshape(b, 1, -1)
        buf["initial"][:] = state.physics
        # skip_checks: shapes are fixed by `_buffers`, so the C call gets contiguous float64 arrays directly.
        self._rollout.rollout(buf["models"], self._datas, buf["initial"], buf["control"],
                              control_spec=int(CONTROL_SPEC), nstep=self.cfg.substeps, skip_checks=True,
                              state=buf["state"], sensordata=buf["sensordata"], chunk_size=buf["chunk"])
        return self._make_state(buf["state"][:, -1].copy(), ctrl, state.mocap_pos, buf["sensordata"][:, -1].copy(),
                                state.object_config, state.step + 1)

    def _buffers(self, b: int) -> dict:
        if b not in self._buf:
            m, n = self.model, self.cfg.substeps
            self._buf[b] = {
                "models": [m] * b, "chunk": max(1, b // (self.nthread * 4)),
                "initial": np.zeros((b, self._physics_size)),
                "control": np.concatenate([np.zeros((b, n, m.nu + 3 * m.nmocap)),
                                           np.tile([1.0, 0.0, 0.0, 0.0], (b, n, m.nmocap))], axis=-1),
                "state": np.zeros((b, n, self._physics_size)), "sensordata": np.zeros((b, n, m.nsensordata))}
        return self._buf[b]

    def state_vector(self, state: State) -> np.ndarray:
        return state_vector_from_physics(self.model, state.physics, state.mocap_pos)


# --------------------------------------------------------------------------------------------------------
# MJX backend.


class MjxEnv(_EnvBase):
    """MJX (JAX implementation): pure single-env functions plus jitted, vmapped batch versions."""

    backend = "mjx"

    def __init__(self, cfg: EnvConfig):
        super().__init__(cfg)
        from mujoco import mjx  # imported lazily: prints a harmless warning about warp on CPU hosts

        self._mjx = mjx
        self.mjx_model = mjx.put_model(self.model)
        self.mjx_chunk = cfg.resolved_mjx_chunk()
        self.reset_batch = jax.jit(chunked_vmap(self.reset_one, self.mjx_chunk))
        self.step_batch = jax.jit(chunked_vmap(self.step_one, self.mjx_chunk))

    def reset_one(self, key, object_config) -> State:
        """Pure: reset one environment. jit/vmap-able."""
        mjx, m = self._mjx, self.mjx_model
        qpos, ctrl, mocap = initial_qpos(key, object_config, self.cfg)
        d = mjx.make_data(m)
        d = d.replace(qpos=qpos, ctrl=ctrl, mocap_pos=mocap)
        d = mjx.forward(m, d)
        return observe(d, d.qpos, d.qvel, d.ctrl, d.mocap_pos, d.sensordata,
                       jnp.asarray(object_config, jnp.float32), jnp.int32(0), self.cfg)

    def step_one(self, state: State, action) -> State:
        """Pure: one control step (controller + `substeps` physics steps). jit/vmap-able."""
        mjx, m = self._mjx, self.mjx_model
        ctrl = self._targets(state.sensordata, state.qpos, action).astype(state.physics.ctrl.dtype)
        d = state.physics.replace(ctrl=ctrl)
        d = jax.lax.fori_loop(0, self.cfg.substeps, lambda _, d: mjx.step(m, d), d)
        return observe(d, d.qpos, d.qvel, d.ctrl, d.mocap_pos, d.sensordata, state.object_config,
                       state.step + 1, self.cfg)

    def reset(self, keys, object_configs) -> State:
        keys, oc = check_reset_args(keys, object_configs)
        return self.reset_batch(keys, jnp.asarray(oc, jnp.float32))

    def step(self, state: State, actions) -> State:
        actions = check_actions(actions, state.qpos.shape[0])
        return self.step_batch(state, jnp.asarray(actions))

    def state_vector(self, state: State) -> np.ndarray:
        d = state.physics
        return mjx_state_vector(self.model, d.time, d.qpos, d.qvel, d.mocap_pos, d.mocap_quat)


def chunked_vmap(fn: Callable, chunk: int | None) -> Callable:
    """`vmap(fn)` over the leading axis, evaluated as a `lax.map` over chunks of at most `chunk` rows
    (None: one vmap over the whole batch).

    The batch is padded (by repeating its last row) to a multiple of `chunk`; the padding is dropped after.
    """
    vfn = jax.vmap(fn)
    if chunk is None:
        return vfn

    def run(*args):
        b = jax.tree_util.tree_leaves(args)[0].shape[0]
        if b <= chunk:
            return vfn(*args)
        n = -(-b // chunk)
        pad = n * chunk - b

        def split(x):
            x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0) if pad else x
            return x.reshape((n, chunk) + x.shape[1:])

        out = jax.lax.map(lambda a: vfn(*a), jax.tree_util.tree_map(split, args))
        return jax.tree_util.tree_map(lambda x: x.reshape((n * chunk,) + x.shape[2:])[:b], out)

    return run


def make_env(cfg: EnvConfig = EnvConfig()) -> MujocoEnv | MjxEnv:
    """Build the environment for `cfg.backend` ("auto": C MuJoCo on CPU, MJX on accelerators)."""
    backend = cfg.resolved_backend()
    return MujocoEnv(cfg) if backend == "mujoco" else MjxEnv(cfg)


# --------------------------------------------------------------------------------------------------------
# Rollouts.


def rollout(env, state: State, policy: Callable[[State], jax.Array], n_steps: int | None = None):
    """Run `policy` (a pure function of a batched State -> (B, 4) actions) for `n_steps` control steps.

    Returns (final_state, trajectory) where `trajectory` is a dict of stacked arrays (T, B, ...):
    the observation before each step (`ee_pos`, `gripper`, `cube_pos`, `target_pos`, `state_vector`),
    the `action` taken, and `success`/`lifted` after it. MJX runs the whole episode in one `lax.scan`.
    """
    n_steps = env.cfg.episode_length if n_steps is None else n_steps
    if isinstance(env, MjxEnv):
        return _rollout_mjx(env, policy, n_steps)(state)
    records = []
    for _ in range(n_steps):
        action = np.asarray(policy(state), np.float32)
        rec = {"ee_pos": np.asarray(state.ee_pos), "gripper": np.asarray(state.gripper),
               "cube_pos": np.asarray(state.cube_pos), "target_pos": np.asarray(state.target_pos),
               "state_vector": env.state_vector(state), "action": action}
        state = env.step(state, action)
        rec["success"], rec["lifted"] = np.asarray(state.success), np.asarray(state.lifted)
        records.append(rec)
    traj = {k: np.stack([r[k] for r in records]) for k in records[0]}
    return state, traj


@functools.lru_cache(maxsize=16)
def _rollout_mjx(env: MjxEnv, policy, n_steps: int):
    def body(state, _):
        action = policy(state)
        nxt = chunked_vmap(env.step_one, env.mjx_chunk)(state, action)
        rec = {"ee_pos": state.ee_pos, "gripper": state.gripper, "cube_pos": state.cube_pos,
               "target_pos": state.target_pos, "qpos": state.qpos, "qvel": state.qvel, "time": state.physics.time,
               "mocap_pos": state.mocap_pos, "mocap_quat": state.physics.mocap_quat, "action": action,
               "success": nxt.success, "lifted": nxt.lifted}
        return nxt, rec

    @jax.jit
    def run(state):
        return jax.lax.scan(body, state, None, length=n_steps)

    def wrapped(state):
        final, rec = run(state)
        traj = {k: np.asarray(rec[k]) for k in ("ee_pos", "gripper", "cube_pos", "target_pos", "action",
                                                 "success", "lifted")}
        traj["state_vector"] = mjx_state_vector(env.model, rec["time"], rec["qpos"], rec["qvel"], rec["mocap_pos"],
                                                rec["mocap_quat"])
        return final, traj

    return wrapped
