"""Demonstration storage: HDF5 layout, in-memory `Episode`, crash-safe writes, validation, loader.

Expert demos and DAgger rounds live in one HDF5 file per dataset, laid out by robomimic's
conventions (``data/demo_<i>/obs/<key>``, ``actions``, ``states``, ``num_samples``, ``total``,
JSON ``env_args``, uint8 HWC ``*_image`` obs); it stores no ``rewards``/``dones``, which some of
robomimic's offline-RL algorithms read.

Layout, schema_version 1 (every name below is a module-level constant; use those, not literals)::

    data/                                   group
      .attrs schema_version  int            SCHEMA_VERSION; readers reject other versions
      .attrs env_args        str (JSON)     env metadata: control_hz, substeps, episode_length,
                                            backend, model hash, ... (free-form dict; robomimic's
                                            env tooling additionally expects env_name/type/env_kwargs)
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
        executed_actions     float32 (T, 4)        what ran: the learner's / noisy action
        states               float64 (T, S)        opaque simulator state (see state_spec), enough
                                                   to re-render; S is fixed within a file
        success              bool    (T,)
        lifted               bool    (T,)
      mask/                                 optional robomimic filter keys; ignored

Every dataset carries the fletcher32 checksum filter, so ``validate_dataset(path, deep=True)``
detects flipped bits. The set of image cameras may differ between files but is the same in
every demo of a file, with the same (H, W) per camera.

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

import contextlib
import dataclasses
import fcntl
import json
import os
import re
import secrets
import shutil
import types
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

# --- Layout names: one name per concept --------------------------------------------------

SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = frozenset({1})

DATA_GROUP = "data"
DEMO_PREFIX = "demo_"
OBS_GROUP = "obs"
MASK_GROUP = "mask"  # robomimic filter keys; tolerated, not written
IMAGE_SUFFIX = "_image"

# File-level attributes of `data`.
ATTR_SCHEMA_VERSION = "schema_version"
ATTR_ENV_ARGS = "env_args"
ATTR_CAMERA_CONFIGS = "camera_configs"
ATTR_STATE_SPEC = "state_spec"
ATTR_TOTAL = "total"

# Demo-level attributes of `data/demo_<i>`.
ATTR_NUM_SAMPLES = "num_samples"
ATTR_OBJECT_CONFIG_ID = "object_config_id"
ATTR_OBJECT_CONFIG = "object_config"
ATTR_SUCCESS = "success"
ATTR_ROUND = "round"

# Per-step datasets; these are also the `Episode` field names.
EE_POS = "ee_pos"
GRIPPER = "gripper"
ACTIONS = "actions"
EXECUTED_ACTIONS = "executed_actions"
STATES = "states"
SUCCESS = "success"
LIFTED = "lifted"

EE_POS_DIM = 3
GRIPPER_DIM = 1
ACTION_DIM = 4  # ee target xyz + gripper closed (0/1)
IMAGE_CHANNELS = 3
DEFAULT_STATE_SPEC = "mjSTATE_FULLPHYSICS"
DEFAULT_CACHE_BYTES = 512 * 2**20  # DemoLoader keeps images in RAM below this total size
COMPRESSIONS = ("gzip", "lzf")


def image_key(camera: str) -> str:
    """Obs dataset name of a camera's images: 'hand' -> 'hand_image'."""
    return camera + IMAGE_SUFFIX


def demo_name(i: int) -> str:
    """Group name of demo i: 3 -> 'demo_3'."""
    return f"{DEMO_PREFIX}{i}"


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
_DEMO_MEMBERS = frozenset({OBS_GROUP} | {spec.key for spec in FIELDS.values() if "/" not in spec.key})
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


# --- Crash-safe writing -------------------------------------------------------------------


def _temp_prefix(path: str) -> str:
    return f".{os.path.basename(path)}.tmp-"


def _temp_re(path: str) -> re.Pattern:
    return re.compile(rf"^{re.escape(_temp_prefix(path))}[0-9a-f]{{16}}$")


def _lock_path(path: str) -> str:
    directory, name = os.path.split(path)
    return os.path.join(directory, f".{name}.lock")


@contextlib.contextmanager
def _writer_lock(path: str) -> Iterator[None]:
    """Exclusive flock on `.<name>.lock`; blocks until other writers of `path` finish or die."""
    fd = os.open(_lock_path(path), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the flock


def _remove_stale_temps(path: str) -> list[str]:
    """Delete temp files of dead writers of `path`. Call only while holding `_writer_lock(path)`."""
    directory = os.path.dirname(path) or "."
    pattern, removed = _temp_re(path), []
    for name in os.listdir(directory):
        if pattern.match(name):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(os.path.join(directory, name))
                removed.append(name)
    return removed


def _fsync_path(path: str, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY if directory else os.O_RDWR)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def _atomic_replace(path: str, mode: int) -> Iterator[str]:
    """Yield a fresh temp path next to `path`; on success fsync it and rename it onto `path`."""
    directory = os.path.dirname(path) or "."
    tmp = os.path.join(directory, _temp_prefix(path) + secrets.token_hex(8))
    os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    try:
        yield tmp
        os.chmod(tmp, mode)
        _fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_path(directory, directory=True)


class _Compat:
    """What every demo of one file must share: camera set, image (H, W, 3) per camera, S."""

    def __init__(self, camera_configs: Mapping[str, Any], cameras=None, image_shapes=None, state_dim=None):
        self.camera_configs = camera_configs
        self.cameras = None if cameras is None else tuple(cameras)
        self.image_shapes = dict(image_shapes or {})
        self.state_dim = state_dim

    def check(self, ep: Episode, where: str) -> None:
        if self.cameras is None:  # first demo of the file defines the shared properties
            for camera, img in ep.images.items():
                _check_camera_config(where, camera, self.camera_configs, img.shape[1:])
            self.cameras, self.state_dim = ep.cameras, ep.state_dim
            self.image_shapes = {c: tuple(img.shape[1:]) for c, img in ep.images.items()}
            return
        if ep.cameras != self.cameras:
            raise DatasetError(f"{where}: camera set {list(ep.cameras)} differs from the file's {list(self.cameras)}")
        for camera, img in ep.images.items():
            if tuple(img.shape[1:]) != self.image_shapes[camera]:
                raise DatasetError(f"{where}: images[{camera!r}] frame shape {img.shape[1:]} differs from "
                                   f"the file's {self.image_shapes[camera]}")
        if ep.state_dim != self.state_dim:
            raise DatasetError(f"{where}: states width {ep.state_dim} differs from the file's {self.state_dim}")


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


def _image_filter_kwargs(compression: str, compression_opts: int | None) -> dict:
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    if compression == "lzf":
        return {"compression": "lzf"}
    return {"compression": "gzip", "compression_opts": 4 if compression_opts is None else compression_opts}


def _write_demo(data: h5py.Group, i: int, ep: Episode, image_kwargs: dict) -> None:
    g = data.create_group(demo_name(i))
    g.attrs[ATTR_NUM_SAMPLES] = ep.num_samples
    g.attrs[ATTR_OBJECT_CONFIG_ID] = ep.object_config_id
    g.attrs[ATTR_OBJECT_CONFIG] = _json_dumps(ep.object_config, "Episode.object_config")
    g.attrs[ATTR_SUCCESS] = np.bool_(ep.episode_success)
    g.attrs[ATTR_ROUND] = ep.round
    obs = g.create_group(OBS_GROUP)
    for camera, img in ep.images.items():
        obs.create_dataset(image_key(camera), data=img, chunks=(1, *img.shape[1:]), fletcher32=True, **image_kwargs)
    for name, spec in FIELDS.items():
        g.create_dataset(spec.key, data=getattr(ep, name), fletcher32=True)


def _write_episodes(data: h5py.Group, episodes: Iterable[Episode], start: int, compat: _Compat,
                    image_kwargs: dict, round_override: int | None) -> tuple[int, int]:
    """Write episodes lazily (one in memory at a time) as demo_<start>, ...; return (count, samples)."""
    n = samples = 0
    for ep in episodes:
        where = f"episode {n} (demo_{start + n})"
        if not isinstance(ep, Episode):
            raise TypeError(f"{where}: expected Episode, got {type(ep).__name__}")
        if round_override is not None:
            ep = dataclasses.replace(ep, round=round_override)
        compat.check(ep, where)
        _write_demo(data, start + n, ep, image_kwargs)
        n, samples = n + 1, samples + ep.num_samples
    return n, samples


def write_dataset(path: str | os.PathLike, episodes: Iterable[Episode], env_args: Mapping[str, Any],
                  camera_configs: Mapping[str, Mapping[str, Any]], *, state_spec: str = DEFAULT_STATE_SPEC,
                  compression: str = "gzip", compression_opts: int | None = 4, overwrite: bool = False) -> int:
    """Write a new dataset file atomically; return the number of demos written.

    `episodes` is consumed lazily, so a generator streams episodes to disk one at a time. All
    episodes must share the camera set, frame shapes and state width. Until the final rename
    `path` is untouched; on error (or a crash) it still holds its previous content or does not
    exist. Raises FileExistsError if `path` exists and not `overwrite`.
    """
    path = os.fspath(path)
    if not isinstance(env_args, Mapping):
        raise DatasetError(f"env_args: expected mapping, got {type(env_args).__name__}")
    env_json = _json_dumps(dict(env_args), "env_args")
    cams_json = _check_camera_configs(camera_configs)
    if not isinstance(state_spec, str) or not state_spec:
        raise DatasetError(f"state_spec: expected non-empty str, got {state_spec!r}")
    image_kwargs = _image_filter_kwargs(compression, compression_opts)
    with _writer_lock(path):
        _remove_stale_temps(path)
        exists = os.path.exists(path)
        if exists and not overwrite:
            raise FileExistsError(f"{path} exists (pass overwrite=True to replace it)")
        mode = os.stat(path).st_mode & 0o7777 if exists else _default_mode()
        with _atomic_replace(path, mode) as tmp:
            with h5py.File(tmp, "w") as f:
                data = f.create_group(DATA_GROUP)
                data.attrs[ATTR_SCHEMA_VERSION] = SCHEMA_VERSION
                data.attrs[ATTR_ENV_ARGS] = env_json
                data.attrs[ATTR_CAMERA_CONFIGS] = cams_json
                data.attrs[ATTR_STATE_SPEC] = state_spec
                data.attrs[ATTR_TOTAL] = 0
                n, total = _write_episodes(data, episodes, 0, _Compat(camera_configs), image_kwargs, None)
                data.attrs[ATTR_TOTAL] = total
    return n


def append_episodes(path: str | os.PathLike, episodes: Iterable[Episode], *, round: int | None = None,
                    compression: str = "gzip", compression_opts: int | None = 4) -> range:
    """Append episodes to an existing, valid dataset by copy-on-write; return the new demo indices.

    `round` (e.g. the DAgger round k) overrides each episode's `round` when given. The file is
    copied to a temp next to it, appended there and renamed over the original, so a crash at any
    point leaves the original intact. A temp left by a crashed writer is removed by the next writer.
    """
    path = os.fspath(path)
    if round is not None and (not _is_int(round) or round < 0):
        raise DatasetError(f"round: expected int >= 0, got {round!r}")
    image_kwargs = _image_filter_kwargs(compression, compression_opts)
    with _writer_lock(path):
        _remove_stale_temps(path)
        info = validate_dataset(path)
        compat = _Compat(info.camera_configs, info.cameras if info.num_episodes else None,
                         info.image_shapes, info.state_dim)
        with _atomic_replace(path, os.stat(path).st_mode & 0o7777) as tmp:
            shutil.copyfile(path, tmp)
            with h5py.File(tmp, "r+") as f:
                data = f[DATA_GROUP]
                n, added = _write_episodes(data, episodes, info.num_episodes, compat, image_kwargs, round)
                data.attrs[ATTR_TOTAL] = info.total + added
    return range(info.num_episodes, info.num_episodes + n)


# --- Reading and validation ---------------------------------------------------------------


@dataclass(frozen=True)
class DatasetInfo:
    """What validation learned about a file; per-demo tuples are indexed by demo number."""

    path: str
    schema_version: int
    env_args: dict
    camera_configs: dict
    state_spec: str
    cameras: tuple[str, ...]  # image cameras, sorted; () when there are no demos
    image_shapes: dict  # camera -> (H, W, 3)
    state_dim: int | None  # S; None when there are no demos
    num_samples: tuple[int, ...]
    rounds: tuple[int, ...]
    successes: tuple[bool, ...]

    @property
    def num_episodes(self) -> int:
        return len(self.num_samples)

    @property
    def total(self) -> int:
        return sum(self.num_samples)


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _has_hdf5_signature(path: str, size: int) -> bool:
    """HDF5 puts its signature at byte 0 or, after a user block, at 512, 1024, 2048, ..."""
    with open(path, "rb") as fh:
        offset = 0
        while offset + len(_HDF5_SIGNATURE) <= size:
            fh.seek(offset)
            if fh.read(len(_HDF5_SIGNATURE)) == _HDF5_SIGNATURE:
                return True
            offset = 512 if offset == 0 else offset * 2
    return False


def _open_h5(path: str | os.PathLike) -> h5py.File:
    """Open read-only, turning 'not HDF5' and 'truncated/corrupt' into specific DatasetErrors."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such dataset file")
    if not os.path.isfile(path):
        raise DatasetError(f"{path}: not a regular file")
    size = os.path.getsize(path)
    if not _has_hdf5_signature(path, size):
        raise DatasetError(f"{path}: not an HDF5 file (no HDF5 signature in its {size} bytes)")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: truncated or corrupt HDF5 file ({size} bytes on disk): {e}") from e


def _attr(attrs: h5py.AttributeManager, name: str, where: str, kind: str) -> Any:
    """Fetch a required attribute and check its kind: 'int', 'bool', 'str' or 'json'."""
    if name not in attrs:
        raise DatasetError(f"{where}: missing attribute {name!r}")
    value = attrs[name]
    if kind == "int" and _is_int(value):
        return int(value)
    if kind == "bool" and isinstance(value, (bool, np.bool_)):
        return bool(value)
    if kind in ("str", "json") and isinstance(value, str):
        if kind == "str":
            return value
        try:
            return json.loads(value)
        except json.JSONDecodeError as e:
            raise DatasetError(f"{where}: attribute {name!r} is not valid JSON: {e}") from e
    raise DatasetError(f"{where}: attribute {name!r} must be {kind}, got {type(value).__name__} {value!r}")


def _dataset(group: h5py.Group, key: str, where: str, dtype: np.dtype, trailing: tuple, doc: str, T: int) -> h5py.Dataset:
    """Fetch a required dataset and check dtype, rank, trailing shape and length T."""
    if key not in group or not isinstance(group[key], h5py.Dataset):
        raise DatasetError(f"{where}/{key}: missing dataset")
    ds = group[key]
    if ds.dtype != dtype:
        raise DatasetError(f"{where}/{key}: expected dtype {dtype}, got {ds.dtype}")
    if ds.ndim != 1 + len(trailing) or any(e is not None and e != a for e, a in zip(trailing, ds.shape[1:])):
        raise DatasetError(f"{where}/{key}: expected shape {doc}, got {ds.shape}")
    if ds.shape[0] != T:
        raise DatasetError(f"{where}/{key}: length {ds.shape[0]} does not match {ATTR_NUM_SAMPLES}={T}")
    return ds


def _inspect(f: h5py.File, path: str) -> DatasetInfo:
    """Check the whole layout (metadata only, no bulk reads); raise DatasetError naming the path."""
    try:
        return _inspect_unprefixed(f, path)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def _inspect_unprefixed(f: h5py.File, path: str) -> DatasetInfo:
    if DATA_GROUP not in f or not isinstance(f[DATA_GROUP], h5py.Group):
        raise DatasetError(f"missing group {DATA_GROUP!r}")
    data = f[DATA_GROUP]
    version = _attr(data.attrs, ATTR_SCHEMA_VERSION, DATA_GROUP, "int")
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        raise DatasetError(f"unsupported schema_version {version} (supported: {sorted(SUPPORTED_SCHEMA_VERSIONS)})")
    env_args = _attr(data.attrs, ATTR_ENV_ARGS, DATA_GROUP, "json")
    camera_configs = _attr(data.attrs, ATTR_CAMERA_CONFIGS, DATA_GROUP, "json")
    state_spec = _attr(data.attrs, ATTR_STATE_SPEC, DATA_GROUP, "str")
    total = _attr(data.attrs, ATTR_TOTAL, DATA_GROUP, "int")
    if not isinstance(env_args, dict):
        raise DatasetError(f"{DATA_GROUP}: attribute {ATTR_ENV_ARGS!r} must be a JSON object")
    if not isinstance(camera_configs, dict) or not all(isinstance(v, dict) for v in camera_configs.values()):
        raise DatasetError(f"{DATA_GROUP}: attribute {ATTR_CAMERA_CONFIGS!r} must be a JSON object of objects")

    indices = []
    for name in data:
        m = _DEMO_RE.match(name)
        if m and isinstance(data[name], h5py.Group):
            indices.append(int(m.group(1)))
        elif name != MASK_GROUP:
            raise DatasetError(f"{DATA_GROUP}/{name}: unexpected member (demos are groups named {DEMO_PREFIX}<i>)")
    indices.sort()
    if indices != list(range(len(indices))):
        missing = sorted(set(range(max(indices) + 1)) - set(indices))
        raise DatasetError(f"demo indices not contiguous from 0: missing {', '.join(map(demo_name, missing[:5]))}")

    cameras, image_shapes, state_dim = None, {}, None
    num_samples, rounds, successes = [], [], []
    for i in indices:
        where = f"{DATA_GROUP}/{demo_name(i)}"
        g = data[demo_name(i)]
        T = _attr(g.attrs, ATTR_NUM_SAMPLES, where, "int")
        if T < 1:
            raise DatasetError(f"{where}: {ATTR_NUM_SAMPLES} must be >= 1, got {T}")
        _attr(g.attrs, ATTR_OBJECT_CONFIG_ID, where, "int")
        if not isinstance(_attr(g.attrs, ATTR_OBJECT_CONFIG, where, "json"), dict):
            raise DatasetError(f"{where}: attribute {ATTR_OBJECT_CONFIG!r} must be a JSON object")
        successes.append(_attr(g.attrs, ATTR_SUCCESS, where, "bool"))
        rounds.append(_attr(g.attrs, ATTR_ROUND, where, "int"))
        if rounds[-1] < 0:
            raise DatasetError(f"{where}: attribute {ATTR_ROUND!r} must be >= 0, got {rounds[-1]}")
        for member in g:
            if member not in _DEMO_MEMBERS:
                raise DatasetError(f"{where}/{member}: unexpected member")
        if OBS_GROUP not in g or not isinstance(g[OBS_GROUP], h5py.Group):
            raise DatasetError(f"{where}/{OBS_GROUP}: missing group")
        for name, spec in FIELDS.items():
            ds = _dataset(g, spec.key, where, spec.dtype, spec.trailing, _shape_doc(spec.trailing_doc), T)
            if name == STATES:
                if state_dim is None:
                    state_dim = ds.shape[1]
                elif ds.shape[1] != state_dim:
                    raise DatasetError(f"{where}/{spec.key}: width {ds.shape[1]} differs from demo_0's {state_dim}")
        demo_cameras = []
        for key in g[OBS_GROUP]:
            if key.endswith(IMAGE_SUFFIX) and len(key) > len(IMAGE_SUFFIX):
                demo_cameras.append(key[: -len(IMAGE_SUFFIX)])
            elif key not in _OBS_LOW_DIM:
                raise DatasetError(f"{where}/{OBS_GROUP}/{key}: unexpected member")
        demo_cameras = tuple(sorted(demo_cameras))
        if cameras is None:
            cameras = demo_cameras
        elif demo_cameras != cameras:
            raise DatasetError(f"{where}/{OBS_GROUP}: camera set {list(demo_cameras)} differs from demo_0's {list(cameras)}")
        for camera in cameras:
            key = f"{OBS_GROUP}/{image_key(camera)}"
            ds = _dataset(g, key, where, _IMAGE_DTYPE, (None, None, IMAGE_CHANNELS), "(T, H, W, 3)", T)
            if camera not in image_shapes:
                _check_camera_config(f"{where}/{key}", camera, camera_configs, ds.shape[1:])
                image_shapes[camera] = tuple(ds.shape[1:])
            elif tuple(ds.shape[1:]) != image_shapes[camera]:
                raise DatasetError(f"{where}/{key}: frame shape {ds.shape[1:]} differs from demo_0's {image_shapes[camera]}")
        num_samples.append(T)
    if total != sum(num_samples):
        raise DatasetError(f"{DATA_GROUP}: attribute {ATTR_TOTAL!r} is {total} but demos hold {sum(num_samples)} samples")
    return DatasetInfo(path, version, env_args, camera_configs, state_spec, cameras or (), image_shapes, state_dim,
                       tuple(num_samples), tuple(rounds), tuple(successes))


def _deep_check(f: h5py.File, info: DatasetInfo) -> None:
    """Read every chunk (verifying checksums and decompression) and check floats are finite."""
    for i in range(info.num_episodes):
        g = f[DATA_GROUP][demo_name(i)]
        keys = [spec.key for spec in FIELDS.values()] + [f"{OBS_GROUP}/{image_key(c)}" for c in info.cameras]
        for key in keys:
            where = f"{info.path}: {DATA_GROUP}/{demo_name(i)}/{key}"
            ds = g[key]
            try:
                if key.endswith(IMAGE_SUFFIX):
                    for t in range(ds.shape[0]):  # one chunk per frame; bounded memory
                        ds[t]
                else:
                    values = ds[()]
            except OSError as e:
                raise DatasetError(f"{where}: unreadable data (checksum or decompression failure): {e}") from e
            if not key.endswith(IMAGE_SUFFIX) and values.dtype.kind == "f" and not np.isfinite(values).all():
                raise DatasetError(f"{where}: contains NaN or inf")


def open_dataset(path: str | os.PathLike) -> h5py.File:
    """Open a dataset read-only after validating its layout (metadata only); caller closes it."""
    f = _open_h5(path)
    try:
        _inspect(f, os.fspath(path))
    except BaseException:
        f.close()
        raise
    return f


def validate_dataset(path: str | os.PathLike, *, deep: bool = False) -> DatasetInfo:
    """Validate the layout and return what it holds; `deep` also reads and checks every byte of data."""
    path = os.fspath(path)
    with _open_h5(path) as f:
        info = _inspect(f, path)
        if deep:
            _deep_check(f, info)
    return info


def read_episode(path_or_handle: str | os.PathLike | h5py.File, i: int, *, cameras: Sequence[str] | None = None) -> Episode:
    """Read demo `i` fully into an Episode (all cameras, or only `cameras`)."""
    if not isinstance(path_or_handle, h5py.File):
        with open_dataset(path_or_handle) as f:
            return read_episode(f, i, cameras=cameras)
    f = path_or_handle
    name = demo_name(i) if _is_int(i) and i >= 0 else None
    if name is None or DATA_GROUP not in f or name not in f[DATA_GROUP]:
        raise IndexError(f"{f.filename}: no demo {i!r}")
    g = f[DATA_GROUP][name]
    where = f"{f.filename}: {DATA_GROUP}/{name}"
    try:
        obs = g[OBS_GROUP]
        available = sorted(k[: -len(IMAGE_SUFFIX)] for k in obs if k.endswith(IMAGE_SUFFIX))
        wanted = available if cameras is None else list(cameras)
        missing = [c for c in wanted if c not in available]
        if missing:
            raise DatasetError(f"no images for cameras {missing} (has {available})")
        return Episode(
            images={c: obs[image_key(c)][()] for c in wanted},
            **{field: g[spec.key][()] for field, spec in FIELDS.items()},
            object_config_id=_attr(g.attrs, ATTR_OBJECT_CONFIG_ID, name, "int"),
            object_config=_attr(g.attrs, ATTR_OBJECT_CONFIG, name, "json"),
            episode_success=_attr(g.attrs, ATTR_SUCCESS, name, "bool"),
            round=_attr(g.attrs, ATTR_ROUND, name, "int"),
        )
    except (DatasetError, KeyError) as e:
        raise DatasetError(f"{where}: {e}") from e


def dataset_summary(path: str | os.PathLike) -> dict:
    """Counts for a CLI summary: episodes, samples, success rate, frames per camera, bytes on disk."""
    path = os.fspath(path)
    info = validate_dataset(path)
    rounds: dict[int, int] = {}
    for r in info.rounds:
        rounds[r] = rounds.get(r, 0) + 1
    return {
        "path": path,
        "schema_version": info.schema_version,
        "episodes": info.num_episodes,
        "samples": info.total,
        "success_rate": sum(info.successes) / info.num_episodes if info.num_episodes else None,
        "episodes_per_round": dict(sorted(rounds.items())),
        "cameras": list(info.cameras),
        "frames_per_camera": {c: info.total for c in info.cameras},
        "image_shapes": {c: list(s) for c, s in info.image_shapes.items()},
        "state_spec": info.state_spec,
        "state_dim": info.state_dim,
        "bytes_on_disk": os.path.getsize(path),
    }


# --- Loader -------------------------------------------------------------------------------


class DemoLoader:
    """Seeded, shuffled minibatches over every step of every demo of one or more files.

    Batches are dicts of JAX arrays: ``images`` {camera: (B, H, W, 3) uint8}, ``ee_pos``
    (B, 3), ``gripper`` (B, 1), ``actions`` (B, 4) (the expert labels). The index of
    (file, demo, t) and the small low-dim arrays (32 bytes per step) are held in memory.
    Images are read per batch, sorted by demo and t so that each run of consecutive frames is
    one h5py read (one chunk per frame), unless the images of the chosen cameras total at most `cache_bytes`, in which case
    they are loaded into RAM once (`cache_bytes=0` turns this off). Files stay open
    read-only until `close()`; a file replaced by an append meanwhile is not seen.

    Epoch k's order is a permutation seeded by (seed, k): the same seed gives the same order,
    different epochs give different orders. `epoch(k)` iterates epoch k; iterating the loader
    itself runs epochs 0, 1, 2, ... in turn. With `drop_last` the last partial batch is
    dropped (constant shapes for jit); otherwise it is yielded smaller. `rounds` keeps only
    demos of those DAgger rounds. Not thread-safe.
    """

    def __init__(self, paths: str | os.PathLike | Sequence[str | os.PathLike], cameras: Sequence[str],
                 batch_size: int, seed: int, *, drop_last: bool = False, cache_bytes: int = DEFAULT_CACHE_BYTES,
                 rounds: Iterable[int] | None = None):
        if isinstance(paths, (str, os.PathLike)):
            paths = [paths]
        self.paths = [os.fspath(p) for p in paths]
        self.cameras = tuple(cameras)
        if not self.paths:
            raise ValueError("DemoLoader needs at least one path")
        if not _is_int(batch_size) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        if not _is_int(seed) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        self.batch_size, self.seed, self.drop_last = int(batch_size), int(seed), drop_last
        wanted_rounds = None if rounds is None else set(rounds)
        self._files: list[h5py.File] = []
        try:
            self._build_index(wanted_rounds)
            self.image_bytes = self.num_samples * sum(int(np.prod(s)) for s in self.image_shapes.values())
            self.cached = self.image_bytes <= cache_bytes
            self._cache = self._load_image_cache() if self.cached else None
        except BaseException:
            self.close()
            raise
        self._next_epoch = 0

    def _build_index(self, wanted_rounds: set | None) -> None:
        file_idx, demo_idx, t_idx, low_dim = [], [], [], {EE_POS: [], GRIPPER: [], ACTIONS: []}
        self.image_shapes: dict[str, tuple] = {}
        for fi, path in enumerate(self.paths):
            f = _open_h5(path)
            self._files.append(f)
            info = _inspect(f, path)
            for camera in self.cameras:
                if info.num_episodes and camera not in info.cameras:
                    raise DatasetError(f"{path}: no images for camera {camera!r} (has {list(info.cameras)})")
                shape = info.image_shapes.get(camera)
                if shape is not None and self.image_shapes.setdefault(camera, shape) != shape:
                    raise DatasetError(f"{path}: camera {camera!r} frame shape {shape} differs from "
                                       f"{self.image_shapes[camera]} in an earlier file")
            for d, (T, r) in enumerate(zip(info.num_samples, info.rounds)):
                if wanted_rounds is not None and r not in wanted_rounds:
                    continue
                g = f[DATA_GROUP][demo_name(d)]
                file_idx.append(np.full(T, fi, np.int32))
                demo_idx.append(np.full(T, d, np.int32))
                t_idx.append(np.arange(T, dtype=np.int32))
                for key in low_dim:
                    low_dim[key].append(g[FIELDS[key].key][()])
        if not file_idx:
            raise ValueError(f"DemoLoader: no samples in {self.paths}" + ("" if wanted_rounds is None else f" for rounds {sorted(wanted_rounds)}"))
        self._file_idx, self._demo_idx, self._t_idx = (np.concatenate(a) for a in (file_idx, demo_idx, t_idx))
        self._low_dim = {k: np.concatenate(v) for k, v in low_dim.items()}
        self.num_samples = int(self._t_idx.shape[0])  # global sample g is ordered by (file, demo, t)
        self._datasets = {}  # (file, demo, camera) -> h5py.Dataset

    def _image_dataset(self, fi: int, d: int, camera: str) -> h5py.Dataset:
        key = (fi, d, camera)
        if key not in self._datasets:
            self._datasets[key] = self._files[fi][DATA_GROUP][demo_name(d)][OBS_GROUP][image_key(camera)]
        return self._datasets[key]

    def _groups(self, sorted_idx: np.ndarray) -> Iterator[tuple[int, int, slice]]:
        """Split sorted global indices into runs of one (file, demo): yield (file, demo, slice)."""
        f, d = self._file_idx[sorted_idx], self._demo_idx[sorted_idx]
        cuts = np.flatnonzero((f[1:] != f[:-1]) | (d[1:] != d[:-1])) + 1
        bounds = np.concatenate([[0], cuts, [len(sorted_idx)]])
        for a, b in zip(bounds[:-1], bounds[1:]):
            yield int(f[a]), int(d[a]), slice(int(a), int(b))

    def _load_image_cache(self) -> dict[str, np.ndarray]:
        cache = {c: np.empty((self.num_samples, *self.image_shapes[c]), np.uint8) for c in self.cameras}
        for fi, d, sl in self._groups(np.arange(self.num_samples)):  # whole demos, in order
            for c in self.cameras:
                self._image_dataset(fi, d, c).read_direct(cache[c], np.s_[0:sl.stop - sl.start], sl)
        return cache

    def _read_images(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        if self._cache is not None:
            return {c: self._cache[c][idx] for c in self.cameras}
        order = np.argsort(idx, kind="stable")
        sorted_idx = idx[order]
        out = {c: np.empty((len(idx), *self.image_shapes[c]), np.uint8) for c in self.cameras}
        for fi, d, sl in self._groups(sorted_idx):
            t, dest = self._t_idx[sorted_idx[sl]], order[sl]  # t increasing and unique
            # One slice read per run of consecutive frames; h5py's list indexing is ~30x slower.
            cuts = np.concatenate([[0], np.flatnonzero(np.diff(t) != 1) + 1, [len(t)]])
            for a, b in zip(cuts[:-1], cuts[1:]):
                for c in self.cameras:
                    out[c][dest[a:b]] = self._image_dataset(fi, d, c)[int(t[a]):int(t[b - 1]) + 1]
        return out

    def __len__(self) -> int:
        """Batches per epoch."""
        full, rest = divmod(self.num_samples, self.batch_size)
        return full + (1 if rest and not self.drop_last else 0)

    def epoch_order(self, k: int) -> np.ndarray:
        """Global sample indices in epoch k's order (N,), before batching."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(k)]))
        return rng.permutation(self.num_samples)

    def batch_indices(self, k: int) -> list[np.ndarray]:
        """Global sample indices of each batch of epoch k."""
        order = self.epoch_order(k)
        return [order[s:s + self.batch_size] for s in range(0, len(self) * self.batch_size, self.batch_size)]

    def sample_key(self, g: int) -> tuple[str, int, int]:
        """(path, demo index, t) of global sample g."""
        return self.paths[self._file_idx[g]], int(self._demo_idx[g]), int(self._t_idx[g])

    def get_batch(self, idx: np.ndarray) -> dict:
        """The batch of the given global sample indices, in that order, as JAX arrays."""
        import jax.numpy as jnp  # only the loader's output needs JAX

        idx = np.asarray(idx, dtype=np.int64)
        images = self._read_images(idx)
        return {
            "images": {c: jnp.asarray(v) for c, v in images.items()},
            EE_POS: jnp.asarray(self._low_dim[EE_POS][idx]),
            GRIPPER: jnp.asarray(self._low_dim[GRIPPER][idx]),
            ACTIONS: jnp.asarray(self._low_dim[ACTIONS][idx]),
        }

    def epoch(self, k: int) -> Iterator[dict]:
        """Iterate the batches of epoch k."""
        for idx in self.batch_indices(k):
            yield self.get_batch(idx)

    def __iter__(self) -> Iterator[dict]:
        k, self._next_epoch = self._next_epoch, self._next_epoch + 1
        return self.epoch(k)

    def close(self) -> None:
        """Close the files."""
        self._datasets = {}
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self) -> DemoLoader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
