"""Scripted pick-and-place expert: a pure function of the state (never of the time index).

Because it only looks at the current state, DAgger can ask it for the right action at any state a learner
visits. The phase is read off the geometry: where the TCP is relative to the cube, whether the fingers are
closed on the cube, and whether the cube already rests in the target region.

approach (hover above the cube) -> descend -> close -> lift -> carry (above the target) -> lower ->
release -> retreat. Works on any leading batch shape (jnp), so it jits, vmaps and runs inside `lax.scan`.

Off its own path (a learner's states, executed-action noise) it recovers instead of dithering: tolerances are
sized for ~2 cm of hand jitter, the open hand aims low so that a jittered grasp still closes on the cube's
sides, a cube held far off-centre is let go and grasped again before lifting, a held cube on its way down keeps
lowering under a wider tolerance than the one that starts the descent (hysteresis read off the cube's height,
not from memory), and a cube pushed away is simply approached again. `benchmarks/expert_robustness.py` has
the figures (success vs noise, and taking over after random actions).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from mjx_visuomotor.sim import controller, scene

OPEN, CLOSE = 0.0, 1.0


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Every threshold of the expert (metres). They decide every DAgger label, so none is written inline."""

    hover_height: float = 0.10  # TCP above the cube centre while approaching
    carry_height: float = 0.16  # hand height while carrying (the cube bottom ends ~12 cm above the table)
    press_depth: float = 0.004  # how far below "cube on the table" the hand pushes when placing
    xy_tolerance: float = 0.015  # TCP-cube xy distance that, with `z_tolerance` in height, triggers closing
    z_tolerance: float = 0.025
    place_tolerance: float = 0.02  # cube-target xy distance that allows lowering from carry height ...
    lower_tolerance: float = 0.04  # ... and that keeps a held cube already below carry height lowering
    slow_zone: float = 0.02  # a held cube within this height of the table ...
    slow_step: float = 0.012  # ... descend at most this much per control step (0.24 m/s at 20 Hz)
    # The open hand aims this far below the cube centre (the controller clips it at its lowest TCP height):
    # with executed-action noise the fingers still close low on the cube instead of over its top edge.
    grasp_depth: float = 0.015
    # Holding = TCP within `hold_x` along the finger pads (world x: a pad still overlaps the cube's face well
    # off-centre), `hold_y` across them and `hold_z` in height of the cube centre, fingers closed to less than
    # `hold_opening_margin` beyond the cube's half-size (a closed empty gripper reads ~0, an open one 0.04).
    hold_x: float = 0.025
    hold_y: float = 0.012
    hold_z: float = 0.03
    # A cube held on the table more than `regrasp_x` off-centre along the pads (noise moved the hand while the
    # fingers closed) would pivot out when lifted: open (and grasp again) instead of lifting.
    regrasp_x: float = 0.008
    hold_opening_margin: float = 0.0015
    on_table_margin: float = 0.006  # cube centre at most this far above its resting height counts as on the table
    # Placed = cube within `placed_xy` of the target (xy) and on the table, or held by a hand that has come
    # within `placed_hand_margin` of the height where the cube would touch the table (a cube held tilted is
    # stopped by the table a little higher).
    placed_xy: float = 0.045
    placed_hand_margin: float = 0.01
    retreat_extra: float = 0.05  # after releasing, rise to this much above `hover_height` over the cube
    carry_margin: float = 0.05  # a held cube higher than carry_height - carry_margin may carry sideways
    # Approach funnel: the allowed height above the cube is 0 within `funnel_dead_zone` of xy alignment and
    # grows linearly to `hover_height` over the next `funnel_width`.
    funnel_dead_zone: float = 0.012
    funnel_width: float = 0.04
    # Low and far: TCP more than `far_xy` from the cube (xy) and less than `low_z` above its centre: rise first.
    far_xy: float = 0.04
    low_z: float = 0.05
    cube_half_size: float = scene.SceneConfig().cube_half_size

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v < 0 or (v == 0 and f.name not in _MAY_BE_ZERO):
                bound = ">= 0" if f.name in _MAY_BE_ZERO else "> 0"
                raise ValueError(f"ExpertConfig.{f.name}={v!r} must be a finite number {bound} (metres)")


_MAY_BE_ZERO = ("press_depth", "grasp_depth", "hold_opening_margin", "on_table_margin", "placed_hand_margin",
                "retreat_extra", "carry_margin", "funnel_dead_zone")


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
    holding = ((jnp.abs(ex - cx) < cfg.hold_x) & (jnp.abs(ey - cy) < cfg.hold_y) & (dz < cfg.hold_z)
               & (opening < h + cfg.hold_opening_margin))
    to_target = jnp.linalg.norm(cube[..., :2] - target[..., :2], axis=-1, keepdims=True)
    high_enough = cube[..., 2:3] > cfg.carry_height - cfg.carry_margin
    # Hysteresis by height: once the held cube is on its way down, a wider tolerance keeps it going down
    # (executed-action noise would otherwise flip it between lowering and lifting back to carry height).
    over_target = to_target < jnp.where(high_enough, cfg.place_tolerance, cfg.lower_tolerance)
    on_table = cube[..., 2:3] < h + cfg.on_table_margin
    # The hand height that puts the cube on the table, but never below the lowest TCP target the controller
    # accepts: a cube held high in the fingers is then released a few mm above the table instead of never.
    lower_z = jnp.maximum(h + (ez - cz) - cfg.press_depth, float(controller.WORKSPACE_LOW[2]))
    # Placed: the cube rests over the target, or the hand holding it has come (within placed_hand_margin) down to
    # where the cube would touch the table (a cube held tilted is stopped by the table a little higher).
    placed = (to_target < cfg.placed_xy) & (on_table | (holding & (ez < lower_z + cfg.placed_hand_margin)))

    # Placed: release while holding, then retreat straight up.
    release = point(ex, ey, ez)
    retreat = point(cx, cy, cz + cfg.hover_height + cfg.retreat_extra)
    # Holding, not placed: lift, carry above the target, lower.
    lift = point(ex, ey, jnp.full_like(ez, cfg.carry_height))
    # Move the hand so that the *cube* (which may sit off-centre between the fingers) ends over the target.
    ox, oy = ex - cx, ey - cy
    carry = point(tx + ox, ty + oy, jnp.full_like(ez, cfg.carry_height))
    # Lower until the cube (not the hand) is at table height, pressing a few mm more to settle it; pushing
    # the hand itself to table height would squeeze a cube held low in the fingers into the table.
    # Slow down for the last few cm: a cube slammed into the table at full speed can squirt out of the fingers.
    lower = point(tx + ox, ty + oy, _slow_descent(ez, lower_z, cz - h, cfg))
    hold_target = jnp.where(over_target, lower, jnp.where(high_enough, carry, lift))
    # Not holding: open if closed away from the cube, approach (rising first when low), descend, close.
    grasp_z = jnp.minimum(cz, h) - cfg.grasp_depth  # never chase a cube that pops up between the fingers
    grasp = point(cx, cy, grasp_z)
    # Funnel: the allowed height above the cube shrinks with the xy misalignment (continuous: no chatter).
    funnel = jnp.clip((dxy - cfg.funnel_dead_zone) / cfg.funnel_width, 0.0, 1.0) * cfg.hover_height
    # No slow-down here: the open fingers come down beside the cube, and every step spent low and open under
    # executed-action noise risks a finger shoving the cube.
    approach = point(cx, cy, grasp_z + funnel)
    rise = point(ex, ey, jnp.maximum(ez, cz + cfg.hover_height))
    low_and_far = (dxy > cfg.far_xy) & (ez < cz + cfg.low_z)
    free_target = jnp.where(at_grasp, grasp, jnp.where(low_and_far, rise, approach))
    free_grip = jnp.where(at_grasp, CLOSE, OPEN)

    # Held badly (far off-centre along the pads) and not yet lifted: open where the hand is, and grasp again.
    regrasp = holding & on_table & (jnp.abs(ex - cx) > cfg.regrasp_x)
    holding_well = holding & ~regrasp

    xyz = jnp.where(placed, jnp.where(holding, release, retreat),
                    jnp.where(holding_well, hold_target, jnp.where(regrasp, release, free_target)))
    grip = jnp.where(placed | regrasp, OPEN, jnp.where(holding, CLOSE, free_grip))
    return jnp.concatenate([xyz, jnp.broadcast_to(grip, opening.shape).astype(xyz.dtype)], axis=-1)
