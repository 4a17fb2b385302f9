"""Scripted pick-and-place expert: a pure function of the state (never of the time index).

Because it only looks at the current state, DAgger can ask it for the right action at any state a learner
visits. The phase is read off the geometry: where the TCP is relative to the cube, whether the fingers are
closed on the cube, and whether the cube already rests in the target region.

approach (hover above the cube) -> descend -> close -> lift -> carry (above the target) -> lower ->
release -> retreat. Works on any leading batch shape (jnp), so it jits, vmaps and runs inside `lax.scan`.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from mjx_visuomotor.sim import scene

OPEN, CLOSE = 0.0, 1.0


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    hover_height: float = 0.10  # TCP above the cube centre while approaching
    carry_height: float = 0.16  # hand height while carrying (the cube bottom ends ~12 cm above the table)
    press_depth: float = 0.004  # how far below "cube on the table" the hand pushes when placing
    xy_tolerance: float = 0.01  # TCP-cube xy distance that allows descending
    z_tolerance: float = 0.012  # TCP-cube height difference that triggers closing
    place_tolerance: float = 0.012  # cube-target xy distance that allows lowering
    slow_zone: float = 0.04  # within this height of contact (cube on table / fingers at the cube) ...
    slow_step: float = 0.012  # ... descend at most this much per control step (0.24 m/s at 20 Hz)
    cube_half_size: float = scene.SceneConfig().cube_half_size


def _slow_descent(z, z_goal, clearance, cfg: "ExpertConfig"):
    """Goal height limited to `cfg.slow_step` below `z` once within `cfg.slow_zone` of contact."""
    return jnp.where(clearance < cfg.slow_zone, jnp.maximum(z_goal, z - cfg.slow_step), z_goal)


def expert_action(state, cfg: ExpertConfig = ExpertConfig()):
    """Expert action (..., 4) = (TCP target xyz, gripper) for a (batched) `env.State`."""
    ee = jnp.asarray(state.ee_pos)
    cube = jnp.asarray(state.cube_pos)
    target = jnp.asarray(state.target_pos)
    opening = jnp.asarray(state.gripper)[..., None]
    h = cfg.cube_half_size

    ex, ey, ez = ee[..., 0:1], ee[..., 1:2], ee[..., 2:3]
    cx, cy, cz = cube[..., 0:1], cube[..., 1:2], cube[..., 2:3]
    tx, ty = target[..., 0:1], target[..., 1:2]

    def point(x, y, z):
        return jnp.concatenate([x, y, z], axis=-1)

    dxy = jnp.linalg.norm(ee[..., :2] - cube[..., :2], axis=-1, keepdims=True)
    dz = jnp.abs(ee[..., 2:3] - cube[..., 2:3])
    at_grasp = (dxy < cfg.xy_tolerance) & (dz < cfg.z_tolerance)
    holding = (dxy < 0.02) & (dz < 0.02) & (opening < h + 0.0015)
    to_target = jnp.linalg.norm(cube[..., :2] - target[..., :2], axis=-1, keepdims=True)
    over_target = to_target < cfg.place_tolerance
    on_table = cube[..., 2:3] < h + 0.006
    lower_z = h + (ez - cz) - cfg.press_depth
    # Placed: the cube rests over the target, or the hand holding it has come (within 1 cm) down to where the
    # cube would touch the table (a cube held tilted is stopped by the table a little higher).
    placed = (to_target < 0.03) & (on_table | (holding & (ez < lower_z + 0.01)))

    # Placed: release while holding, then retreat straight up.
    release = point(ex, ey, ez)
    retreat = point(cx, cy, cz + cfg.hover_height + 0.05)
    # Holding, not placed: lift, carry above the target, lower.
    lift = point(ex, ey, jnp.full_like(ez, cfg.carry_height))
    # Move the hand so that the *cube* (which may sit off-centre between the fingers) ends over the target.
    ox, oy = ex - cx, ey - cy
    carry = point(tx + ox, ty + oy, jnp.full_like(ez, cfg.carry_height))
    # Lower until the cube (not the hand) is at table height, pressing a few mm more to settle it; pushing
    # the hand itself to table height would squeeze a cube held low in the fingers into the table.
    # Slow down for the last few cm: a cube slammed into the table at full speed can squirt out of the fingers.
    lower = point(tx + ox, ty + oy, _slow_descent(ez, lower_z, cz - h, cfg))
    high_enough = cz > cfg.carry_height - 0.03
    hold_target = jnp.where(over_target, lower, jnp.where(high_enough, carry, lift))
    # Not holding: open if closed away from the cube, approach (rising first when low), descend, close.
    grasp = point(cx, cy, jnp.minimum(cz, h))  # never chase a cube that pops up between the fingers
    # Funnel: the allowed height above the cube shrinks with the xy misalignment (continuous: no chatter).
    funnel = jnp.clip((dxy - 0.004) / 0.02, 0.0, 1.0) * cfg.hover_height
    approach = point(cx, cy, _slow_descent(ez, jnp.minimum(cz, h) + funnel, ez - jnp.minimum(cz, h), cfg))
    rise = point(ex, ey, jnp.maximum(ez, cz + cfg.hover_height))
    low_and_far = (dxy > 0.03) & (ez < cz + 0.05)
    free_target = jnp.where(at_grasp, grasp, jnp.where(low_and_far, rise, approach))
    free_grip = jnp.where(at_grasp, CLOSE, OPEN)

    xyz = jnp.where(placed, jnp.where(holding, release, retreat), jnp.where(holding, hold_target, free_target))
    grip = jnp.where(placed, OPEN, jnp.where(holding, CLOSE, free_grip))
    return jnp.concatenate([xyz, jnp.broadcast_to(grip, opening.shape).astype(xyz.dtype)], axis=-1)
