"""Dataset schema: the HDF5 layout (one name per concept), the in-memory `Episode`, `DatasetError`.

Expert demos and DAgger rounds live in one HDF5 file per dataset, laid out by robomimic's
conventions (``data/demo_<i>/obs/<key>``, ``actions``, ``rewards``, ``dones``, ``states``,
``num_samples``, ``total``, JSON ``env_args`` with ``env_name``/``type``/``env_kwargs``, uint8 HWC
``*_image`` obs, ``mask/train`` and ``mask/valid`` filter keys), so robomimic's own `SequenceDataset`
reads a file as it is (tests/test_ecosystem.py). `read.conventions` says which of robomimic's fields
a file carries; files written before they were added (no rewards, dones, masks or robomimic env keys)
still validate and load, and `append_episodes` adds the derived ones (rewards, dones, masks) to them.

Layout, schema_version 1 (every name below is a module-level constant; use those, not literals)::

    data/                                   group
      .attrs schema_version  int            SCHEMA_VERSION; readers reject other versions
      .attrs env_args        str (JSON)     env metadata: control_hz, substeps, episode_length,
                                            backend, model hash, ... (a dict), and robomimic's keys:
                                            env_name (str), type (int, ROBOMIMIC_ENV_TYPE),
                                            env_kwargs (dict: the EnvConfig to rebuild the env);
                                            older files lack the robomimic keys (see below)
      .attrs camera_configs  str (JSON)     {camera name: config dict}, one entry per image camera
                                            at least (e.g. external_0..external_5, hand); if a config
                                            has int "height"/"width", the images must match them
      .attrs state_spec      str            what `states` holds, e.g. "mjSTATE_FULLPHYSICS"
      .attrs total           int            sum of num_samples over demos
      demo_<i>/                             i = 0, 1, 2, ... contiguous
        .attrs num_samples       int        T >= 1
        .attrs object_config_id  int
        .attrs object_config     str (JSON)
        .attrs success           bool       episode-level success
        .attrs round             int        0 = expert demos, k = DAgger round k
        obs/<camera>_image   uint8   (T, H, W, 3)  chunks (1, H, W, 3), gzip or lzf
        obs/ee_pos           float32 (T, 3)        end-effector position (m)
        obs/gripper          float32 (T, 1)        gripper opening (m)
        actions              float32 (T, 4)        expert label: ee target xyz + gripper closed 0/1
        rewards              float64 (T,)          sparse reward r(s'): 1.0 where success[t], else 0.0
        dones                int64   (T,)          1 at t = T-1 only, else 0 (see below)
        executed_actions     float32 (T, 4)        what ran: the learner's / noisy action
        states               float64 (T, S)        opaque simulator state (see state_spec), enough
                                                   to re-render; S is fixed within a file
        success              bool    (T,)
        lifted               bool    (T,)
      mask/                                 older files' misplaced filter keys: tolerated, ignored
    mask/                                   robomimic filter keys (the file's root, as robomimic reads them)
      train                  bytes   (n_train,)    demo names, b"demo_<i>", in index order
      valid                  bytes   (n_valid,)    the rest: VALID_FRACTION of the demos (`split_masks`)
      <key>                  bytes   (k,)          any other filter key a user adds: kept, names checked

Optional members: ``rewards``, ``dones`` and the root ``mask`` group are written by every writer since
they were added, but a file without them (an older one) is still valid; when present they are checked
(dtype, shape, demo names). In ``env_args`` the robomimic keys are likewise optional.

Per-step alignment (t = 0 .. T-1 within a demo): ``obs/*`` and ``states`` at index t are observed
BEFORE action t is executed; ``actions[t]`` is the expert's clean label at that state and
``executed_actions[t]`` the action that actually ran from it (the learner's, or a noisy expert's);
``success[t]`` and ``lifted[t]`` are measured AFTER step t. So (obs[t], actions[t]) is a
behaviour-cloning pair and ``states[t + 1]`` is the result of ``executed_actions[t]``.

robomimic's fields, and why these values:

* ``rewards[t] = float(success[t])``: the task's sparse reward for the transition out of step t (robomimic's
  ``r(s')``, what robosuite's pick-and-place tasks give without reward shaping), from the per-step success the
  file already stores, so it is defined for every demo, old or new, expert or DAgger.
* ``dones[t] = 1`` only at the demo's last step (robomimic's ``dataset_states_to_obs --done_mode 1``): our
  episodes run a fixed length and go on after success, so the only end is the last step. ``done_mode 0`` or
  ``2`` (also done on success) is ``dones | rewards``.
* ``mask/train``, ``mask/valid``: of n demos, ``n_valid = round(VALID_FRACTION * n)`` but at least 1 (0 when
  n = 1) are valid, evenly spaced over the indices (``floor((k + 1/2) n / n_valid)``, k = 0 .. n_valid-1); the
  rest train. No random draw: the split is the same on every machine and version. It covers the whole file, so
  appending (n changes) recomputes it; other filter keys are kept.
* ``env_args["type"] = ROBOMIMIC_ENV_TYPE = 0``: robomimic's ``EnvType`` numbers its env classes from 1
  (ROBOSUITE_TYPE = 1, GYM_TYPE = 2, IG_MOMART_TYPE = 3); this env is none of them. Claiming one would send
  ``env_name``/``env_kwargs`` to ``robosuite.make`` or ``gym.make``; with 0 robomimic's dataset tools
  (`SequenceDataset`, `FileUtils.get_env_metadata_from_dataset`, training without rollouts) read the file and
  its env factory refuses, rather than building another env. ``env_name`` names this one
  (``sim.env.ENV_NAME``); ``env_kwargs`` is ``EnvConfig`` as keyword arguments (``EnvConfig.from_kwargs``).
* Not written: ``next_obs/`` (robomimic loads it when ``hdf5_load_next_obs`` is on, its default, which
  BC does not need: set ``config.train.hdf5_load_next_obs = False``, or `SequenceDataset(load_next_obs=False)`);
  it would double the images, and ``obs[t + 1]`` is the next observation anyway.

Camera identity: a stored camera name is bound to its entry in ``camera_configs``. External cameras
store the look-at fields ``target, distance, azimuth, elevation, roll, fovy`` (as
``cameras.CameraConfig.to_dict()``) plus ``height, width``; the hand camera stores
``{"type": "eye_in_hand", ...}``. Two cameras are the same camera when their configs agree on every
field except ``height``/``width`` (floats within CONFIG_ATOL, everything else exactly); the frame size
is a resolution question, checked separately. Names are local to a file: ``external_0`` of one file
may be another camera than ``external_0`` of the next, so `DemoLoader` refuses to merge same-named
cameras whose configs differ and can select cameras by config instead; `append_episodes` checks a
writer's configs against the file's before storing its episodes under them.

Every dataset carries the fletcher32 checksum filter on its data, so ``validate_dataset(path, deep=True)``
detects flipped bits, and new files are written in HDF5's 1.10 format (`write.LIBVER`), whose metadata (object
headers, chunk indexes) is checksummed too: a damaged byte anywhere a reader looks is an error, never frames
silently read from the wrong place. Files in the older format still validate and load. The set of image cameras
may differ between files but is the same in every demo of a file, with the same (H, W) per camera. Image chunks
are one frame each, filtered deflate then fletcher32 (gzip) or lzf.

Writers (`write_dataset`, `append_episodes`) never modify a file in place. They write a
temporary ``.<name>.tmp-<hex>`` in the same directory, fsync it, `os.replace` it onto the
target and fsync the directory, so a reader, or a crash at any instant, sees the complete old
file or the complete new one. Appending copies the file first (copy-on-write), which costs
O(file size) per call; for large datasets, write each DAgger round to its own file and give
`DemoLoader` several paths. Writers of one path serialise on an ``fcntl.flock`` lock on
``.<name>.lock`` (POSIX, one host; not for NFS). The kernel releases the lock when its holder
dies, so a temp file found while holding the lock comes from a dead writer and is deleted. Readers
open only the exact path, so temp and lock files never confuse them. A reader that already
has the file open keeps its old snapshot after a replace.
"""

from __future__ import annotations

__all__ = ['HAND', 'EXTERNAL_NAME_RE', 'external_name', 'external_index', 'ACTIONS', 'ACTION_DIM', 'ATTR_CAMERA_CONFIGS', 'ATTR_COMMANDS', 'ATTR_EPISODE_CAMERAS', 'ATTR_ENV_ARGS', 'ATTR_NUM_SAMPLES', 'ATTR_OBJECT_CONFIG', 'ATTR_OBJECT_CONFIG_ID', 'ATTR_ROUND', 'ATTR_SCHEMA_VERSION', 'ATTR_STATE_SPEC', 'ATTR_SUCCESS', 'ATTR_TOTAL', 'DONES', 'MASK_TRAIN', 'MASK_VALID', 'REWARDS', 'ROBOMIMIC_ENV_KEYS', 'ROBOMIMIC_ENV_TYPE', 'VALID_FRACTION', 'split_masks', 'step_dones', 'step_rewards', 'CONFIG_ATOL', 'COMPRESSIONS', 'RESOLUTION_KEYS', 'DATA_GROUP', 'DEFAULT_STATE_SPEC', 'DEMO_PREFIX', 'DatasetError', 'EE_POS', 'EE_POS_DIM', 'EXECUTED_ACTIONS', 'Episode', 'camera_config_diff', 'camera_config_dict', 'FIELDS', 'GRIPPER', 'GRIPPER_DIM', 'IMAGE_CHANNELS', 'IMAGE_SUFFIX', 'LIFTED', 'MASK_GROUP', 'OBS_GROUP', 'SCHEMA_VERSION', 'STATES', 'SUCCESS', 'SUPPORTED_SCHEMA_VERSIONS', 'demo_name', 'image_key']

import json
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

# --- Layout names: one name per concept --------------------------------------------------

SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = frozenset({1})

DATA_GROUP = "data"
DEMO_PREFIX = "demo_"
OBS_GROUP = "obs"
MASK_GROUP = "mask"  # robomimic filter keys, at the file's root (older files' `data/mask` is tolerated, ignored)
MASK_TRAIN = "train"
MASK_VALID = "valid"
VALID_FRACTION = 0.1  # of the demos in mask/valid (robomimic's split_train_val default)
IMAGE_SUFFIX = "_image"

# File-level attributes of `data`.
ATTR_SCHEMA_VERSION = "schema_version"
ATTR_ENV_ARGS = "env_args"
ATTR_CAMERA_CONFIGS = "camera_configs"
ATTR_STATE_SPEC = "state_spec"
ATTR_TOTAL = "total"
# Optional: JSON list of the `mjxv` invocations that wrote the file, oldest first ({"command": name, "args":
# {flag dest: value}}): what `mjxv collect --config FILE` / `mjxv rerender --config FILE` re-run.
ATTR_COMMANDS = "mjxv_commands"

# robomimic's keys in env_args, and the `type` this env records (none of robomimic's EnvType values: see above).
ROBOMIMIC_ENV_KEYS = ("env_name", "type", "env_kwargs")
ROBOMIMIC_ENV_TYPE = 0

# Demo-level attributes of `data/demo_<i>`.
ATTR_NUM_SAMPLES = "num_samples"
ATTR_OBJECT_CONFIG_ID = "object_config_id"
ATTR_OBJECT_CONFIG = "object_config"
ATTR_SUCCESS = "success"
ATTR_ROUND = "round"
# Optional: the episode's own external camera configs {name: config}, where a file's camera entry is a distribution
# (camera randomisation: each episode drawn from it); the file-level entry then describes the distribution.
ATTR_EPISODE_CAMERAS = "camera_configs"

# Per-step datasets; these are also the `Episode` field names.
EE_POS = "ee_pos"
GRIPPER = "gripper"
ACTIONS = "actions"
EXECUTED_ACTIONS = "executed_actions"
STATES = "states"
SUCCESS = "success"
LIFTED = "lifted"
# Per-step, robomimic's, derived from `success` (`step_rewards`, `step_dones`); not `Episode` fields.
REWARDS = "rewards"
DONES = "dones"

EE_POS_DIM = 3
GRIPPER_DIM = 1
ACTION_DIM = 4  # ee target xyz + gripper closed (0/1)
IMAGE_CHANNELS = 3
DEFAULT_STATE_SPEC = "mjSTATE_FULLPHYSICS"
COMPRESSIONS = ("gzip", "lzf")
CONFIG_ATOL = 1e-9  # camera configs agree when their floats differ by at most this (absolute)
RESOLUTION_KEYS = ("height", "width")  # camera-config fields that are frame size, not camera identity


# Camera names, in datasets and observations alike: "hand", and "external_<k>" for the k-th external camera.
HAND = "hand"
EXTERNAL_NAME_RE = re.compile(r"^external_(0|[1-9][0-9]*)$")


def external_name(k: int) -> str:
    """Name of the k-th external camera: 2 -> 'external_2'."""
    return f"external_{k}"


def external_index(name: str) -> int | None:
    """k for 'external_<k>', None for any other name."""
    m = EXTERNAL_NAME_RE.match(name)
    return int(m.group(1)) if m else None


def image_key(camera: str) -> str:
    """Obs dataset name of a camera's images: 'hand' -> 'hand_image'."""
    return camera + IMAGE_SUFFIX


def demo_name(i: int) -> str:
    """Group name of demo i: 3 -> 'demo_3'."""
    return f"{DEMO_PREFIX}{i}"


def step_rewards(success: np.ndarray) -> np.ndarray:
    """The demo's `rewards`: 1.0 where the task is solved after step t (`success[t]`), else 0.0; float64 (T,)."""
    return np.asarray(success, dtype=bool).astype(np.float64)


def step_dones(T: int) -> np.ndarray:
    """The demo's `dones`: 1 at its last step, else 0; int64 (T,)."""
    dones = np.zeros(T, np.int64)
    dones[-1:] = 1
    return dones


def split_masks(n: int) -> dict[str, list[str]]:
    """`mask/train` and `mask/valid` of a file of n demos: demo names, valid evenly spaced (see above)."""
    n_valid = 0 if n < 2 else max(1, int(VALID_FRACTION * n + 0.5))
    valid = {int((k + 0.5) * n / n_valid) for k in range(n_valid)}
    return {MASK_TRAIN: [demo_name(i) for i in range(n) if i not in valid],
            MASK_VALID: [demo_name(i) for i in sorted(valid)]}


@dataclass(frozen=True)
class _FieldSpec:
    """Where a per-step array lives in a demo group and what it must look like."""

    key: str  # path relative to the demo group
    dtype: np.dtype
    trailing: tuple[int | None, ...]  # shape after T; None = any size (fixed within a file)
    trailing_doc: str


# Per-step arrays other than images, in file order. Keys are `Episode` field names.
FIELDS: Mapping[str, _FieldSpec] = types.MappingProxyType(
    {
        EE_POS: _FieldSpec(f"{OBS_GROUP}/{EE_POS}", np.dtype(np.float32), (EE_POS_DIM,), "3"),
        GRIPPER: _FieldSpec(f"{OBS_GROUP}/{GRIPPER}", np.dtype(np.float32), (GRIPPER_DIM,), "1"),
        ACTIONS: _FieldSpec(ACTIONS, np.dtype(np.float32), (ACTION_DIM,), "4"),
        EXECUTED_ACTIONS: _FieldSpec(EXECUTED_ACTIONS, np.dtype(np.float32), (ACTION_DIM,), "4"),
        STATES: _FieldSpec(STATES, np.dtype(np.float64), (None,), "S"),
        SUCCESS: _FieldSpec(SUCCESS, np.dtype(np.bool_), (), ""),
        LIFTED: _FieldSpec(LIFTED, np.dtype(np.bool_), (), ""),
    }
)
_IMAGE_DTYPE = np.dtype(np.uint8)
_DEMO_RE = re.compile(rf"^{DEMO_PREFIX}(0|[1-9][0-9]*)$")
_DEMO_MEMBERS = frozenset({OBS_GROUP, REWARDS, DONES} | {spec.key for spec in FIELDS.values() if "/" not in spec.key})
# The optional per-step datasets (T,) and their dtypes.
_STEP_SIGNALS = types.MappingProxyType({REWARDS: np.dtype(np.float64), DONES: np.dtype(np.int64)})
_OBS_LOW_DIM = frozenset(spec.key.split("/", 1)[1] for spec in FIELDS.values() if "/" in spec.key)


class DatasetError(ValueError):
    """A dataset file or an Episode does not match the layout; the message says where and how."""


# --- Episode ------------------------------------------------------------------------------


def _shape_doc(trailing_doc: str) -> str:
    return f"(T, {trailing_doc})" if trailing_doc else "(T,)"


def _check_array(where: str, value: Any, spec_dtype: np.dtype, trailing: tuple, doc: str, T: int | None) -> np.ndarray:
    """Check one per-step array's type, dtype and shape; return a read-only view."""
    if not isinstance(value, np.ndarray):
        raise DatasetError(f"{where}: expected numpy array of dtype {spec_dtype}, got {type(value).__name__}")
    if value.dtype != spec_dtype:
        raise DatasetError(f"{where}: expected dtype {spec_dtype}, got {value.dtype}")
    ok = value.ndim == 1 + len(trailing) and all(e is None or e == a for e, a in zip(trailing, value.shape[1:]))
    if not ok or (T is not None and value.shape[0] != T) or value.shape[0] == 0:
        t_doc = f" with T={T}" if T is not None else " with T >= 1"
        raise DatasetError(f"{where}: expected shape {doc}{t_doc}, got {value.shape}")
    view = value.view()
    view.flags.writeable = False
    return view


def _json_dumps(value: Any, where: str) -> str:
    try:
        return json.dumps(value, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{where}: not JSON-serializable: {e}") from e


def _check_camera_name(where: str, camera: Any) -> None:
    if not isinstance(camera, str) or not camera or "/" in camera:
        raise DatasetError(f"{where}: camera name must be a non-empty str without '/', got {camera!r}")


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True, eq=False)
class Episode:
    """One demonstration of T steps, validated at construction.

    Arrays are not copied; the Episode holds read-only views of them. `images` maps camera name
    to (T, H, W, 3) uint8. `episode_success` defaults to `success[-1]` (the object is still
    placed at the end). `round` is 0 for expert demos, k for DAgger round k.
    """

    images: Mapping[str, np.ndarray]
    ee_pos: np.ndarray  # (T, 3) float32
    gripper: np.ndarray  # (T, 1) float32, opening in metres
    actions: np.ndarray  # (T, 4) float32, expert label
    executed_actions: np.ndarray  # (T, 4) float32, executed action
    states: np.ndarray  # (T, S) float64, opaque simulator state
    success: np.ndarray  # (T,) bool
    lifted: np.ndarray  # (T,) bool
    object_config_id: int
    object_config: Mapping[str, Any]
    episode_success: bool | None = None
    round: int = 0
    camera_configs: Mapping[str, Any] | None = None  # this episode's own external cameras (camera randomisation)

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        T = None
        for name, spec in FIELDS.items():
            arr = _check_array(f"Episode.{name}", getattr(self, name), spec.dtype, spec.trailing,
                               _shape_doc(spec.trailing_doc), T)
            T = arr.shape[0]
            set_(name, arr)
        if not isinstance(self.images, Mapping):
            raise DatasetError(f"Episode.images: expected mapping camera -> array, got {type(self.images).__name__}")
        images = {}
        for camera in sorted(self.images):
            _check_camera_name("Episode.images", camera)
            images[camera] = _check_array(f"Episode.images[{camera!r}]", self.images[camera], _IMAGE_DTYPE,
                                          (None, None, IMAGE_CHANNELS), "(T, H, W, 3)", T)
        set_("images", types.MappingProxyType(images))
        if not _is_int(self.object_config_id):
            raise DatasetError(f"Episode.object_config_id: expected int, got {type(self.object_config_id).__name__}")
        set_("object_config_id", int(self.object_config_id))
        if not isinstance(self.object_config, Mapping):
            raise DatasetError(f"Episode.object_config: expected mapping, got {type(self.object_config).__name__}")
        _json_dumps(self.object_config, "Episode.object_config")
        if self.episode_success is None:
            set_("episode_success", bool(self.success[-1]))
        elif not isinstance(self.episode_success, (bool, np.bool_)):
            raise DatasetError(f"Episode.episode_success: expected bool, got {type(self.episode_success).__name__}")
        set_("episode_success", bool(self.episode_success))
        if not _is_int(self.round) or self.round < 0:
            raise DatasetError(f"Episode.round: expected int >= 0, got {self.round!r}")
        set_("round", int(self.round))
        if self.camera_configs is not None:
            if not isinstance(self.camera_configs, Mapping):
                raise DatasetError(f"Episode.camera_configs: expected mapping camera -> config, got "
                                   f"{type(self.camera_configs).__name__}")
            _json_dumps(self.camera_configs, "Episode.camera_configs")
            set_("camera_configs", types.MappingProxyType(dict(self.camera_configs)))

    @property
    def num_samples(self) -> int:
        """T, the number of steps."""
        return int(self.actions.shape[0])

    @property
    def cameras(self) -> tuple[str, ...]:
        """Image camera names, sorted."""
        return tuple(self.images)

    @property
    def state_dim(self) -> int:
        """S, the width of `states`."""
        return int(self.states.shape[1])



def _check_camera_config(where: str, camera: str, configs: Mapping[str, Any], frame_shape: tuple) -> None:
    if camera not in configs:
        raise DatasetError(f"{where}: camera {camera!r} has no entry in camera_configs ({sorted(configs)})")
    cfg = configs[camera]
    for key, size in (("height", frame_shape[0]), ("width", frame_shape[1])):
        if isinstance(cfg, Mapping) and _is_int(cfg.get(key)) and cfg[key] != size:
            raise DatasetError(f"{where}: camera {camera!r} images have {key} {size} but camera_configs says {cfg[key]}")


def _check_camera_configs(camera_configs: Any) -> str:
    if not isinstance(camera_configs, Mapping) or not all(isinstance(v, Mapping) for v in camera_configs.values()):
        raise DatasetError("camera_configs: expected mapping camera name -> config dict")
    for camera in camera_configs:
        _check_camera_name("camera_configs", camera)
    return _json_dumps(camera_configs, "camera_configs")


# --- Camera identity ----------------------------------------------------------------------


def camera_config_dict(config: Any) -> dict:
    """A camera config as a plain dict: a Mapping, or any object with `to_dict()` (e.g. cameras.CameraConfig)."""
    if isinstance(config, Mapping):
        return dict(config)
    to_dict = getattr(config, "to_dict", None)
    if callable(to_dict):
        d = to_dict()
        if isinstance(d, Mapping):
            return dict(d)
    raise TypeError(f"camera config: expected a mapping or an object with to_dict(), got {type(config).__name__} "
                    f"{config!r}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _value_diff(key: str, a: Any, b: Any, atol: float, out: list[str]) -> None:
    if _is_number(a) and _is_number(b):
        if not abs(float(a) - float(b)) <= atol:
            out.append(f"{key}: {a!r} vs {b!r}")
    elif isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                out.append(f"{key}.{k}: {a.get(k, '<missing>')!r} vs {b.get(k, '<missing>')!r}")
            else:
                _value_diff(f"{key}.{k}", a[k], b[k], atol, out)
    elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b) or any(_diff_one(x, y, atol) for x, y in zip(a, b)):
            out.append(f"{key}: {list(a)!r} vs {list(b)!r}")
    elif a != b or isinstance(a, (bool, np.bool_)) != isinstance(b, (bool, np.bool_)):  # True == 1, yet differs
        out.append(f"{key}: {a!r} vs {b!r}")


def _diff_one(a: Any, b: Any, atol: float) -> bool:
    out: list[str] = []
    _value_diff("", a, b, atol, out)
    return bool(out)


def camera_config_diff(a: Any, b: Any, *, atol: float = CONFIG_ATOL,
                       ignore: tuple[str, ...] = RESOLUTION_KEYS) -> list[str]:
    """Fields in which two camera configs differ, as 'field: a vs b' strings; [] when they are the same camera.

    Floats (and ints) agree within `atol` (absolute), lists element-wise, anything else exactly. A field present
    in only one config differs. Top-level `ignore` fields (default: the frame size) are not compared.
    """
    a, b = camera_config_dict(a), camera_config_dict(b)
    out: list[str] = []
    for k in sorted((set(a) | set(b)) - set(ignore), key=str):
        if k not in a or k not in b:
            out.append(f"{k}: {a.get(k, '<missing>')!r} vs {b.get(k, '<missing>')!r}")
        else:
            _value_diff(str(k), a[k], b[k], atol, out)
    return out
