"""Cartesian controller: 4-DoF action (end-effector xyz + gripper) -> joint position targets.

Damped-least-squares differential IK on the 6-D task (TCP position + a fixed "fingers down" orientation),
with a null-space pull toward the home posture. The Jacobian is built from the joint anchors and axes that
the scene's sensors report, so the same pure function serves the C MuJoCo and the MJX backends.
Everything is `jax.numpy`, shape-polymorphic in leading batch dimensions.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from mjx_visuomotor.sim import scene

# Action clipping box for the commanded TCP position (robot base frame = world frame), metres.
WORKSPACE_LOW = np.array([0.25, -0.35, 0.015])
WORKSPACE_HIGH = np.array([0.75, 0.35, 0.45])
GRIPPER_CLOSED_THRESHOLD = 0.5  # action[3] > 0.5 means "close"
# The hand's desired orientation: x along world x, fingers opening along world y, z pointing down.
TCP_ROT_DOWN = np.diag([1.0, -1.0, -1.0])
N_ARM = 7


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains of the differential-IK controller (per control step)."""

    max_step: float = 0.03  # m per control step the target may be ahead of the TCP (0.6 m/s at 20 Hz)
    damping: float = 0.02  # DLS damping (lambda)
    rot_gain: float = 0.5  # orientation error weight
    nullspace_gain: float = 0.2
    max_joint_step: float = 0.25  # rad per control step

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ControllerConfig.{f.name}={v} must be a positive finite number")


class Kinematics:
    """Views into the scene's sensor vector (..., 54): joint anchors/axes and the TCP frame."""

    @staticmethod
    def joint_anchors(sensordata):  # (..., 7, 3)
        s = sensordata[..., : 6 * N_ARM].reshape(sensordata.shape[:-1] + (N_ARM, 6))
        return s[..., :3]

    @staticmethod
    def joint_axes(sensordata):  # (..., 7, 3)
        s = sensordata[..., : 6 * N_ARM].reshape(sensordata.shape[:-1] + (N_ARM, 6))
        return s[..., 3:]

    @staticmethod
    def tcp_pos(sensordata):  # (..., 3)
        return sensordata[..., 6 * N_ARM : 6 * N_ARM + 3]

    @staticmethod
    def tcp_rot(sensordata):  # (..., 3, 3) columns are the TCP's x, y, z axes in world
        axes = sensordata[..., 6 * N_ARM + 3 : 6 * N_ARM + 12].reshape(sensordata.shape[:-1] + (3, 3))
        return jnp.swapaxes(axes, -1, -2)


def clip_action(action):
    """Documented clipping: xyz into the workspace box, gripper command to {0, 1}."""
    action = jnp.asarray(action)
    xyz = jnp.clip(action[..., :3], WORKSPACE_LOW, WORKSPACE_HIGH)
    grip = (action[..., 3:4] > GRIPPER_CLOSED_THRESHOLD).astype(xyz.dtype)
    return jnp.concatenate([xyz, grip], axis=-1)


def _rotation_error(rot, rot_des):
    """Axis-angle-like error taking `rot` to `rot_des` (small-angle exact), (..., 3)."""
    return 0.5 * jnp.sum(jnp.cross(jnp.swapaxes(rot, -1, -2), jnp.swapaxes(rot_des, -1, -2)), axis=-2)


def joint_targets(sensordata, q_arm, action, joint_low, joint_high, config: ControllerConfig = ControllerConfig()):
    """Joint position targets (..., 8) (7 arm joints + gripper tendon) for a clipped action (..., 4)."""
    action = clip_action(action)
    tcp = Kinematics.tcp_pos(sensordata)
    err = action[..., :3] - tcp
    norm = jnp.linalg.norm(err, axis=-1, keepdims=True)
    err = err * jnp.minimum(1.0, config.max_step / jnp.maximum(norm, 1e-9))
    rot_err = config.rot_gain * _rotation_error(Kinematics.tcp_rot(sensordata), jnp.asarray(TCP_ROT_DOWN))
    anchors, axes = Kinematics.joint_anchors(sensordata), Kinematics.joint_axes(sensordata)
    jac_pos = jnp.cross(axes, tcp[..., None, :] - anchors)  # (..., 7, 3)
    jac = jnp.swapaxes(jnp.concatenate([jac_pos, axes], axis=-1), -1, -2)  # (..., 6, 7)
    task = jnp.concatenate([err, rot_err], axis=-1)
    jjt = jac @ jnp.swapaxes(jac, -1, -2) + config.damping**2 * jnp.eye(6)
    pinv = jnp.swapaxes(jac, -1, -2) @ jnp.linalg.inv(jjt)  # (..., 7, 6); inv of a 6x6 SPD matrix
    dq = (pinv @ task[..., None])[..., 0]
    null = jnp.eye(N_ARM) - pinv @ jac
    dq = dq + (null @ (config.nullspace_gain * (jnp.asarray(scene.HOME_QPOS) - q_arm))[..., None])[..., 0]
    dq = jnp.clip(dq, -config.max_joint_step, config.max_joint_step)
    q_des = jnp.clip(q_arm + dq, joint_low, joint_high)
    grip = jnp.where(action[..., 3:4] > GRIPPER_CLOSED_THRESHOLD, 0.0, scene.GRIPPER_OPEN)
    return jnp.concatenate([q_des, grip.astype(q_des.dtype)], axis=-1)

