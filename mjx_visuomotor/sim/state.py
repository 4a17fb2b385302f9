"""The simulator state stored with every step of a dataset: which MuJoCo state components, and their layout.

`STATE_SPEC` = full physics (time, qpos, qvel, act, history) + the mocap target (mocap is "user" state in
MuJoCo): enough to re-render a step or restart the simulation from it. This module imports only mujoco and
numpy, so render worker processes can use it without importing JAX.
"""

from __future__ import annotations

import mujoco
import numpy as np

STATE_SPEC = int(mujoco.mjtState.mjSTATE_FULLPHYSICS | mujoco.mjtState.mjSTATE_MOCAP_POS
                 | mujoco.mjtState.mjSTATE_MOCAP_QUAT)
STATE_SPEC_NAME = "mjSTATE_FULLPHYSICS|mjSTATE_MOCAP_POS|mjSTATE_MOCAP_QUAT"  # as stored in dataset attributes
PHYSICS_SPEC = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)  # what `mujoco.rollout` takes as its initial state
CONTROL_SPEC = int(mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_MOCAP_POS
                   | mujoco.mjtState.mjSTATE_MOCAP_QUAT)


def state_size(model: mujoco.MjModel, spec: int = STATE_SPEC) -> int:
    """S, the length of a flattened state of `spec`."""
    return mujoco.mj_stateSize(model, spec)


def state_layout(model: mujoco.MjModel, spec: int) -> dict[str, slice]:
    """Slices of each component (e.g. "QPOS", "MOCAP_POS") inside a flattened MuJoCo state of `spec`."""
    out, offset = {}, 0
    for i in range(int(mujoco.mjtState.mjNSTATE)):
        bit = mujoco.mjtState(1 << i)
        if int(spec) & int(bit):
            size = mujoco.mj_stateSize(model, bit)
            out[bit.name.removeprefix("mjSTATE_")] = slice(offset, offset + size)
            offset += size
    return out


def state_vector_from_physics(model: mujoco.MjModel, physics, mocap_pos) -> np.ndarray:
    """(B, S) `STATE_SPEC` vectors from (B, P) `PHYSICS_SPEC` vectors and (B, nmocap, 3) mocap positions
    (mocap orientations are the identity in this scene)."""
    physics = np.asarray(physics, np.float64)
    b = physics.shape[0]
    lay = state_layout(model, PHYSICS_SPEC)
    head = physics[:, : lay["HISTORY"].stop if "HISTORY" in lay else lay["ACT"].stop]
    tail = physics[:, head.shape[1]:]
    mocap = np.asarray(mocap_pos, np.float64).reshape(b, -1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (b, model.nmocap))
    return np.concatenate([head, mocap, quat, tail], axis=1)


def mjx_state_vector(model: mujoco.MjModel, time, qpos, qvel, mocap_pos, mocap_quat) -> np.ndarray:
    """`STATE_SPEC` vectors (..., S) float64 from MJX arrays with any leading dims (no actuator activations
    or history in this scene: those slots are zero)."""
    lead = np.shape(qpos)[:-1]
    extra = (mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_ACT)
             + mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_HISTORY))
    parts = [np.asarray(time, np.float64).reshape(lead + (1,)), np.asarray(qpos, np.float64),
             np.asarray(qvel, np.float64), np.zeros(lead + (extra,)),
             np.asarray(mocap_pos, np.float64).reshape(lead + (-1,)),
             np.asarray(mocap_quat, np.float64).reshape(lead + (-1,))]
    out = np.concatenate(parts, axis=-1)
    assert out.shape[-1] == mujoco.mj_stateSize(model, STATE_SPEC), out.shape
    return out


def state_vectors(model: mujoco.MjModel, state) -> np.ndarray:
    """(B, S) float64 `STATE_SPEC` vectors of a batched `env.State` from either backend, without JAX.

    C MuJoCo keeps (B, P) `PHYSICS_SPEC` numpy vectors in `state.physics` (mocap in `state.mocap_pos`); MJX
    keeps an `mjx.Data` (time, qpos, qvel, mocap_pos, mocap_quat as (B, ...) arrays).
    """
    physics = state.physics
    if hasattr(physics, "qpos"):  # mjx.Data
        return mjx_state_vector(model, physics.time, physics.qpos, physics.qvel, physics.mocap_pos,
                                physics.mocap_quat)
    physics = np.asarray(physics)
    size = mujoco.mj_stateSize(model, PHYSICS_SPEC)
    if physics.ndim != 2 or physics.shape[1] != size:
        raise ValueError(f"state.physics must be (B, {size}) mjSTATE_FULLPHYSICS vectors or an mjx.Data, "
                         f"got shape {physics.shape}")
    return state_vector_from_physics(model, physics, state.mocap_pos)
