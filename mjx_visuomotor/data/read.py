"""Reading and validating datasets: `validate_dataset`, `open_dataset`, `read_episode`, `dataset_summary`,
`conventions` (which of robomimic's fields a file carries)."""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from mjx_visuomotor.data.schema import *  # noqa: F403 - the layout names
from mjx_visuomotor.data.schema import (_DEMO_MEMBERS, _DEMO_RE, _IMAGE_DTYPE, _OBS_LOW_DIM, _STEP_SIGNALS,
                                        _check_camera_config, _is_int, _shape_doc)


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


def _open_h5(path: str | os.PathLike, **kwargs) -> h5py.File:
    """Open read-only (`kwargs` go to h5py.File), turning 'not HDF5' and 'truncated/corrupt' into DatasetErrors."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such dataset file")
    if not os.path.isfile(path):
        raise DatasetError(f"{path}: not a regular file")
    size = os.path.getsize(path)
    if not _has_hdf5_signature(path, size):
        raise DatasetError(f"{path}: not an HDF5 file (no HDF5 signature in its {size} bytes)")
    try:
        return h5py.File(path, "r", **kwargs)
    except OSError as e:
        raise DatasetError(f"{path}: truncated or corrupt HDF5 file ({size} bytes on disk): {e}") from e


H5_ERRORS = (KeyError, OSError, RuntimeError, ValueError, TypeError)  # what h5py raises on damaged structure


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
    except H5_ERRORS as e:  # h5py's own, from a damaged object header or B-tree
        raise DatasetError(f"{path}: damaged HDF5 structure ({type(e).__name__}: {e})") from None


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
        if ATTR_EPISODE_CAMERAS in g.attrs and not isinstance(_attr(g.attrs, ATTR_EPISODE_CAMERAS, where, "json"),
                                                              dict):
            raise DatasetError(f"{where}: attribute {ATTR_EPISODE_CAMERAS!r} must be a JSON object")
        successes.append(_attr(g.attrs, ATTR_SUCCESS, where, "bool"))
        rounds.append(_attr(g.attrs, ATTR_ROUND, where, "int"))
        if rounds[-1] < 0:
            raise DatasetError(f"{where}: attribute {ATTR_ROUND!r} must be >= 0, got {rounds[-1]}")
        for member in g:
            if member not in _DEMO_MEMBERS:
                raise DatasetError(f"{where}/{member}: unexpected member")
        if OBS_GROUP not in g or not isinstance(g[OBS_GROUP], h5py.Group):
            raise DatasetError(f"{where}/{OBS_GROUP}: missing group")
        for key, dtype in _STEP_SIGNALS.items():  # optional: older files have none
            if key in g:
                _dataset(g, key, where, dtype, (), "(T,)", T)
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
    _filter_keys(f, len(indices))
    return DatasetInfo(path, version, env_args, camera_configs, state_spec, cameras or (), image_shapes, state_dim,
                       tuple(num_samples), tuple(rounds), tuple(successes))


def _filter_keys(f: h5py.File, n: int) -> dict[str, list[str]]:
    """The root `mask` group's filter keys {key: demo names}, each checked to be 1-D bytes naming demos of the
    file; {} when there is none (an older file). Reads the names (a few bytes per demo)."""
    if MASK_GROUP not in f:
        return {}
    if not isinstance(f[MASK_GROUP], h5py.Group):
        raise DatasetError(f"{MASK_GROUP}: expected a group of filter keys, got a {type(f[MASK_GROUP]).__name__}")
    keys = {}
    for key, ds in f[MASK_GROUP].items():
        where = f"{MASK_GROUP}/{key}"
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 1 or ds.dtype.kind != "S":
            raise DatasetError(f"{where}: expected a 1-D dataset of demo names (bytes), got "
                               f"{getattr(ds, 'dtype', type(ds).__name__)} {getattr(ds, 'shape', '')}")
        names = [b.decode("ascii", "replace") for b in ds[()]]
        bad = [name for name in names if not (_DEMO_RE.match(name) and int(name[len(DEMO_PREFIX):]) < n)]
        if bad:
            raise DatasetError(f"{where}: names {bad[:3]}, not demos of this file (demo_0 .. demo_{n - 1})")
        keys[key] = names
    return keys


def _deep_check(f: h5py.File, info: DatasetInfo) -> None:
    """Read every chunk (verifying checksums and decompression) and check floats are finite."""
    try:
        _deep_check_unwrapped(f, info)
    except DatasetError:
        raise
    except H5_ERRORS as e:
        raise DatasetError(f"{info.path}: damaged HDF5 structure ({type(e).__name__}: {e})") from None


def _deep_check_unwrapped(f: h5py.File, info: DatasetInfo) -> None:
    for i in range(info.num_episodes):
        g = f[DATA_GROUP][demo_name(i)]
        keys = ([spec.key for spec in FIELDS.values()] + [k for k in _STEP_SIGNALS if k in g]
                + [f"{OBS_GROUP}/{image_key(c)}" for c in info.cameras])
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
            camera_configs=(_attr(g.attrs, ATTR_EPISODE_CAMERAS, name, "json") if ATTR_EPISODE_CAMERAS in g.attrs
                            else None),
        )
    except (DatasetError, *H5_ERRORS) as e:
        raise DatasetError(f"{where}: {e}") from e


def find_cameras(source: str | os.PathLike | DatasetInfo, config: Any, *, atol: float = CONFIG_ATOL) -> tuple[str, ...]:
    """Names of the image cameras of a file whose stored config equals `config` (height/width ignored), sorted.

    `source` is a path or a `DatasetInfo`; `config` a Mapping or an object with `to_dict()`. A file with no demos
    has no image cameras yet; then every camera of its camera_configs is searched.
    """
    info = source if isinstance(source, DatasetInfo) else validate_dataset(source)
    wanted = camera_config_dict(config)
    names = info.cameras if info.num_episodes else tuple(sorted(info.camera_configs))
    return tuple(c for c in names if not camera_config_diff(info.camera_configs[c], wanted, atol=atol))


def conventions(path: str | os.PathLike) -> dict:
    """Which outside conventions a valid file meets: {"robomimic": {"meets": bool, "missing": [what it lacks]}}.

    robomimic's: per-step `rewards` and `dones` in every demo, `env_args` with env_name (str), type (int) and
    env_kwargs (dict), `num_samples` and `total` (always there), and the filter keys `mask/train`, `mask/valid`.
    Files written before these were added lack some; `append_episodes` adds the derived ones.
    """
    path = os.fspath(path)
    with _open_h5(path) as f:
        info = _inspect(f, path)
        try:
            data = f[DATA_GROUP]
            have = {key: sum(key in data[demo_name(i)] for i in range(info.num_episodes)) for key in _STEP_SIGNALS}
            masks = _filter_keys(f, info.num_episodes)
        except H5_ERRORS as e:
            raise DatasetError(f"{path}: damaged HDF5 structure ({type(e).__name__}: {e})") from None
    missing = [key if k == 0 else f"{key} ({info.num_episodes - k} of {info.num_episodes} demos)"
               for key, k in have.items() if k < info.num_episodes]
    kinds = {"env_name": str, "type": int, "env_kwargs": dict}
    for key in ROBOMIMIC_ENV_KEYS:
        value = info.env_args.get(key)
        if key not in info.env_args:
            missing.append(f"env_args.{key}")
        elif not isinstance(value, kinds[key]) or isinstance(value, bool):
            missing.append(f"env_args.{key} (a {type(value).__name__}, not {kinds[key].__name__})")
    missing += [f"{MASK_GROUP}/{key}" for key in (MASK_TRAIN, MASK_VALID) if key not in masks]
    return {"robomimic": {"meets": not missing, "missing": missing}}


def dataset_summary(path: str | os.PathLike) -> dict:
    """What `mjxv info FILE` shows, as a JSON-serialisable dict (validates the layout, reads no bulk data).

    Per camera (every entry of camera_configs) its stored config, frame size and frame count; episodes and
    success rate per DAgger round; env_args (backend, model_hash, control_hz, ...); state_spec; bytes on disk;
    the `conventions` it meets.
    """
    path = os.fspath(path)
    info = validate_dataset(path)
    rounds: dict[int, list[bool]] = {}
    for r, ok in zip(info.rounds, info.successes):
        rounds.setdefault(r, []).append(ok)
    cameras = {}
    for c in sorted(set(info.camera_configs) | set(info.cameras)):
        shape = info.image_shapes.get(c)
        cameras[c] = {"config": info.camera_configs.get(c), "height": shape[0] if shape else None,
                      "width": shape[1] if shape else None, "frames": info.total if shape else 0}
    return {
        "path": path,
        "schema_version": info.schema_version,
        "episodes": info.num_episodes,
        "samples": info.total,
        "success_rate": sum(info.successes) / info.num_episodes if info.num_episodes else None,
        "episodes_per_round": {r: len(v) for r, v in sorted(rounds.items())},
        "success_rate_per_round": {r: sum(v) / len(v) for r, v in sorted(rounds.items())},
        "cameras": cameras,
        "image_cameras": list(info.cameras),
        "env_args": info.env_args,
        "state_spec": info.state_spec,
        "state_dim": info.state_dim,
        "bytes_on_disk": os.path.getsize(path),
        "conventions": conventions(path),
    }


def read_commands(path: str | os.PathLike) -> list[dict]:
    """The invocations recorded in a dataset (`ATTR_COMMANDS`), oldest first; [] for a file without them."""
    validate_dataset(path)
    with _open_h5(path) as f:
        raw = f[DATA_GROUP].attrs.get(ATTR_COMMANDS)
    if raw is None:
        return []
    try:
        commands = json.loads(raw)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{path}: attribute {ATTR_COMMANDS!r} is not valid JSON ({e})") from None
    if not isinstance(commands, list) or not all(isinstance(c, dict) and isinstance(c.get("args"), dict)
                                                 for c in commands):
        raise DatasetError(f"{path}: attribute {ATTR_COMMANDS!r} must be a list of {{'command', 'args'}} objects")
    return commands


def is_complete(path, n: int) -> bool:
    """True if `path` is a valid dataset of exactly `n` episodes: a stage's file finished before an interruption,
    which a resumed run keeps instead of writing it again."""
    path = pathlib.Path(path)
    if not path.is_file():
        return False
    try:
        return validate_dataset(path).num_episodes == n
    except (OSError, ValueError):
        return False
