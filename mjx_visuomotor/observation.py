"""What a policy sees: a batch of env states -> images from the hand + external cameras, end effector, gripper.

`observe(states, renderer, camera_configs)` returns exactly a `data.DemoLoader` batch minus "actions" (same
keys, camera names, shapes and dtypes; numpy arrays instead of JAX arrays, which a jitted policy takes alike),
so a policy trained on loader batches runs on live observations unchanged. Camera names, here and in datasets:
`hand` and `external_<k>` for the k-th external camera configuration.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjx_visuomotor import cameras
from mjx_visuomotor.sim import state as statem

from mjx_visuomotor.data.schema import HAND, external_index, external_name  # noqa: F401 - one naming


def camera_names(n_external: int) -> tuple[str, ...]:
    """('external_0', ..., 'external_<n-1>', 'hand')."""
    return tuple(external_name(k) for k in range(n_external)) + (HAND,)


def check_camera_configs(camera_configs, n_states: int | None = None):
    """The external camera configs as a list of C CameraConfigs (every state seen from them), or a validated (B, C,
    8) array (state b seen from its own C cameras: camera randomisation); ValueError names a bad entry."""
    if isinstance(camera_configs, np.ndarray):
        arr = np.asarray(camera_configs, np.float64)
        if arr.ndim != 3 or arr.shape[2] != cameras.CONFIG_SIZE or (n_states is not None and len(arr) != n_states):
            raise ValueError(f"per-episode camera configs must be ({n_states or 'B'}, C, {cameras.CONFIG_SIZE}), got "
                             f"shape {arr.shape}")
        for b, row in enumerate(arr.reshape(-1, cameras.CONFIG_SIZE)):
            try:
                cameras.CameraConfig.from_array(row)
            except ValueError as e:
                raise ValueError(f"episode {b // arr.shape[1]}, camera {b % arr.shape[1]}: {e}") from None
        return arr
    if isinstance(camera_configs, cameras.CameraConfig):
        return [camera_configs]
    configs = list(camera_configs)
    for k, c in enumerate(configs):
        if not isinstance(c, cameras.CameraConfig):
            raise ValueError(f"camera config {k} is a {type(c).__name__}, not a cameras.CameraConfig")
    return configs


def observe_vectors(state_vectors: np.ndarray, ee_pos, gripper, renderer, camera_configs) -> dict:
    """`observe` from (B, S) `STATE_SPEC` vectors, (B, 3) TCP positions and (B,) gripper openings; camera_configs:
    see `check_camera_configs`."""
    out = renderer.render(state_vectors, camera_configs, include_hand=True)
    images = {external_name(k): out["external"][:, k] for k in range(out["external"].shape[1])}
    images[HAND] = out["hand"]
    return {"images": images, **low_dim(ee_pos, gripper)}


def low_dim(ee_pos, gripper) -> dict:
    """The non-image part of an observation: {"ee_pos": (B, 3) float32, "gripper": (B, 1) float32}."""
    ee = np.asarray(ee_pos, np.float32).reshape(-1, 3)
    return {"ee_pos": ee, "gripper": np.asarray(gripper, np.float32).reshape(len(ee), 1)}


def observe(states, renderer, camera_configs: Sequence[cameras.CameraConfig]) -> dict:
    """Observations of a batched `sim.env.State` (either backend) rendered by `renderer` (a `render.Renderer`
    of the env's scene): {"images": {"hand" / "external_<k>": (B, H, W, 3) uint8}, "ee_pos": (B, 3) float32,
    "gripper": (B, 1) float32 (per-finger opening, m)}."""
    configs = check_camera_configs(camera_configs)
    vectors = statem.state_vectors(renderer.model, states)
    return observe_vectors(vectors, states.ee_pos, states.gripper, renderer, configs)
