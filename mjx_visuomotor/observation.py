"""What a policy sees: a batch of env states -> images from the hand + external cameras, end effector, gripper.

`observe(states, renderer, camera_configs)` returns exactly a `data.DemoLoader` batch minus "actions" (same
keys, camera names, shapes and dtypes; numpy arrays instead of JAX arrays, which a jitted policy takes alike),
so a policy trained on loader batches runs on live observations unchanged. Camera names, here and in datasets:
`hand` and `external_<k>` for the k-th external camera configuration.

`ViewControl` is the control that says what a policy looks at: the policy is given one camera's images of
*another* episode of the batch at the same step ("shuffled": natural pictures that carry no information about
this episode) or a black image ("blank"), and everything else unchanged. A policy whose success does not drop
under `ViewControl("external_0", "shuffled")` does its task without reading the external view.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Sequence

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


def observe_vectors(state_vectors: np.ndarray, ee_pos, gripper, renderer, camera_configs,
                    only: Collection[str] | None = None) -> dict:
    """`observe` from (B, S) `STATE_SPEC` vectors, (B, 3) TCP positions and (B,) gripper openings; camera_configs:
    see `check_camera_configs`. only: the image keys to render (e.g. the cameras a policy reads; None: every
    camera); the others are neither rendered nor in "images", and those rendered have exactly the pixels of a
    full observation (`Renderer.render`'s draw)."""
    n_ext = len(camera_configs) if not isinstance(camera_configs, np.ndarray) else camera_configs.shape[1]
    keys = camera_names(n_ext)  # the externals, then the hand: the renderer's order of views
    draw = None if only is None else [k in only for k in keys]
    if only is not None and not set(only) <= set(keys):
        raise ValueError(f"cannot render camera(s) {sorted(set(only) - set(keys))}: the observation has {list(keys)}")
    out = renderer.render(state_vectors, camera_configs, include_hand=True, draw=draw)
    images = {external_name(k): out["external"][:, k] for k in range(out["external"].shape[1])}
    images[HAND] = out["hand"]
    if only is not None:
        images = {k: v for k, v in images.items() if k in only}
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


CONTROL_MODES = ("shuffled", "blank")


def control_label(name: str) -> str:
    """A view control's name as tables label it: 'external_0_shuffled' -> 'external shuffled'."""
    camera, _, mode = name.rpartition("_")
    return f"{'external' if camera == external_name(0) else camera} {mode}"


@dataclasses.dataclass(frozen=True)
class ViewControl:
    """Replace one camera's images before the policy reads them (see the module docstring).

    camera: an observation image key ("hand" or "external_<k>"); mode: "shuffled" (each episode gets the image of
    the episode before it in the batch, rolled by one, so every episode needs a batch of at least 2) or "blank"
    (all zeros). `name` ("external_0_shuffled") is the metric's name in results; `parse("external_0:shuffled")`
    reads the command-line form (the camera may be given as "external" for "external_0")."""

    camera: str
    mode: str = "shuffled"

    def __post_init__(self):
        if not isinstance(self.camera, str) or (self.camera != HAND and external_index(self.camera) is None):
            raise ValueError(f"ViewControl camera {self.camera!r} must be 'hand' or 'external_<k>' (e.g. 'external_0')")
        if self.mode not in CONTROL_MODES:
            raise ValueError(f"ViewControl mode {self.mode!r} must be one of {', '.join(CONTROL_MODES)}")

    @property
    def name(self) -> str:
        return f"{self.camera}_{self.mode}"

    @classmethod
    def parse(cls, text: str) -> ViewControl:
        """"CAMERA:MODE" ("external_0:shuffled", "hand:blank"; "external" means "external_0") -> a ViewControl."""
        camera, sep, mode = str(text).partition(":")
        if not sep or not camera or not mode:
            raise ValueError(f"view control {text!r} must be CAMERA:MODE, e.g. external_0:shuffled or hand:blank "
                             f"(modes: {', '.join(CONTROL_MODES)})")
        return cls(external_name(0) if camera == "external" else camera, mode)

    def check_batch(self, batch: int) -> None:
        """Refuse a batch this control cannot run on: shuffling needs another episode to take images from."""
        if self.mode == "shuffled" and batch < 2:
            raise ValueError(f"view control {self.name}: shuffling needs at least 2 episodes in a batch (another "
                             f"episode's images), got a batch of {batch}")

    def apply(self, obs: dict) -> dict:
        """A copy of observation `obs` with this camera's (B, H, W, 3) images replaced; other entries are shared."""
        images = obs["images"]
        if self.camera not in images:
            raise ValueError(f"view control {self.name}: the observation has no {self.camera!r} images (it has "
                             f"{sorted(images)})")
        img = np.asarray(images[self.camera])
        self.check_batch(len(img))
        new = np.roll(img, 1, axis=0) if self.mode == "shuffled" else np.zeros_like(img)
        return {**obs, "images": {**images, self.camera: new}}
