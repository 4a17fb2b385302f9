"""Writing datasets: `write_dataset` (atomic) and `append_episodes` (copy-on-write), see `schema` for the layout."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from collections.abc import Iterable, Mapping
from typing import Any

import h5py
import numpy as np

from mjx_visuomotor.data import atomic
from mjx_visuomotor.data.read import read_commands, validate_dataset
from mjx_visuomotor.data.schema import *  # noqa: F403 - the layout names

# HDF5 file format of new files: 1.10's, whose object headers and chunk indexes carry checksums of their own, so a
# damaged byte in the metadata (a chunk's address or coordinates, an attribute) is an error on read rather than
# frames silently read from the wrong place (found by tests/test_data.py's damaged-file property). Readable by
# HDF5 >= 1.10 (h5py >= 2.10).
LIBVER = ("v110", "latest")
from mjx_visuomotor.data.schema import _check_camera_config, _check_camera_configs, _json_dumps, _is_int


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
    if ep.camera_configs is not None:
        g.attrs[ATTR_EPISODE_CAMERAS] = _json_dumps(dict(ep.camera_configs), "Episode.camera_configs")
    obs = g.create_group(OBS_GROUP)
    for camera, img in ep.images.items():
        obs.create_dataset(image_key(camera), data=img, chunks=(1, *img.shape[1:]), fletcher32=True, **image_kwargs)
    for name, spec in FIELDS.items():
        g.create_dataset(spec.key, data=getattr(ep, name), fletcher32=True)
    _write_step_signals(g, ep.success)


def _write_step_signals(g: h5py.Group, success: np.ndarray) -> None:
    """robomimic's per-step `rewards` and `dones` of one demo, derived from its `success` (see `schema`)."""
    g.create_dataset(REWARDS, data=step_rewards(success), fletcher32=True)
    g.create_dataset(DONES, data=step_dones(len(success)), fletcher32=True)


def _write_masks(f: h5py.File, n: int) -> None:
    """robomimic's `mask/train` and `mask/valid` for the file's n demos (replacing earlier ones; other keys kept)."""
    masks = f.require_group(MASK_GROUP)
    for key, names in split_masks(n).items():
        if key in masks:
            del masks[key]
        masks.create_dataset(key, data=np.array(names, dtype="S" if names else "S1"), fletcher32=True)


def _upgrade_demos(data: h5py.Group, n: int) -> int:
    """Add `rewards` and `dones` to those of the first n demos written before they existed; return how many."""
    upgraded = 0
    for i in range(n):
        g = data[demo_name(i)]
        if REWARDS not in g or DONES not in g:
            success = g[FIELDS[SUCCESS].key][()]
            for key in (REWARDS, DONES):
                if key in g:
                    del g[key]
            _write_step_signals(g, success)
            upgraded += 1
    return upgraded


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
                  compression: str = "gzip", compression_opts: int | None = 4, overwrite: bool = False,
                  commands: Iterable[Mapping[str, Any]] = ()) -> int:
    """Write a new dataset file atomically; return the number of demos written. commands: the invocations that
    made it (`ATTR_COMMANDS`), recorded when given.

    `episodes` is consumed lazily, so a generator streams episodes to disk one at a time. All
    episodes must share the camera set, frame shapes and state width. Until the final rename
    `path` is untouched; on error (or a crash) it still holds its previous content or does not
    exist. Raises FileExistsError if `path` exists and not `overwrite`.
    """
    path = os.fspath(path)
    if not isinstance(env_args, Mapping):
        raise DatasetError(f"env_args: expected mapping, got {type(env_args).__name__}")
    env_json = _json_dumps(dict(env_args), "env_args")
    commands_json = _commands_json(commands)
    cams_json = _check_camera_configs(camera_configs)
    if not isinstance(state_spec, str) or not state_spec:
        raise DatasetError(f"state_spec: expected non-empty str, got {state_spec!r}")
    image_kwargs = _image_filter_kwargs(compression, compression_opts)
    with atomic.writer_lock(path):
        atomic.remove_stale_temps(path)
        exists = os.path.exists(path)
        if exists and not overwrite:
            raise FileExistsError(f"{path} exists (pass overwrite=True to replace it)")
        mode = os.stat(path).st_mode & 0o7777 if exists else atomic.default_mode()
        with atomic.atomic_replace(path, mode) as tmp:
            with h5py.File(tmp, "w", libver=LIBVER) as f:
                data = f.create_group(DATA_GROUP)
                data.attrs[ATTR_SCHEMA_VERSION] = SCHEMA_VERSION
                data.attrs[ATTR_ENV_ARGS] = env_json
                data.attrs[ATTR_CAMERA_CONFIGS] = cams_json
                data.attrs[ATTR_STATE_SPEC] = state_spec
                data.attrs[ATTR_TOTAL] = 0
                if commands_json is not None:
                    data.attrs[ATTR_COMMANDS] = commands_json
                n, total = _write_episodes(data, episodes, 0, _Compat(camera_configs), image_kwargs, None)
                data.attrs[ATTR_TOTAL] = total
                _write_masks(f, n)
    return n


def _commands_json(commands) -> str | None:
    commands = list(commands)
    for c in commands:
        if not (isinstance(c, Mapping) and isinstance(c.get("command"), str) and isinstance(c.get("args"), Mapping)):
            raise DatasetError(f"commands: expected {{'command': str, 'args': mapping}} entries, got {c!r}")
    return _json_dumps(commands, "commands") if commands else None


def _check_same_camera_configs(path: str, stored: Mapping[str, Any], given: Mapping[str, Any]) -> None:
    """Refuse episodes rendered from other cameras than the file's: they would be stored under its configs."""
    given = json.loads(_check_camera_configs(given))
    problems = []
    for camera in sorted(set(stored) | set(given)):
        if camera not in stored:
            problems.append(f"camera {camera!r} is not in the file's camera_configs (has {sorted(stored)})")
        elif camera not in given:
            problems.append(f"the file's camera {camera!r} is missing from camera_configs")
        else:
            diff = camera_config_diff(stored[camera], given[camera], ignore=())
            if diff:
                problems.append(f"camera {camera!r} differs (file vs given): {'; '.join(diff)}")
    if problems:
        raise DatasetError(f"{path}: camera_configs differ from the file's, so these episodes would be stored under "
                           f"the wrong camera configurations: {' | '.join(problems)}")


def append_episodes(path: str | os.PathLike, episodes: Iterable[Episode], *, round: int | None = None,
                    compression: str = "gzip", compression_opts: int | None = 4,
                    camera_configs: Mapping[str, Mapping[str, Any]] | None = None,
                    command: Mapping[str, Any] | None = None) -> range:
    """Append episodes to an existing, valid dataset by copy-on-write; return the new demo indices. command: the
    invocation that appends them, added to the file's `ATTR_COMMANDS` when given.

    `round` (e.g. the DAgger round k) overrides each episode's `round` when given. `camera_configs`, the
    configs the episodes were rendered with, must then equal the file's for every camera (height/width
    included; floats within CONFIG_ATOL), checked before anything is written. The file is
    copied to a temp next to it, appended there and renamed over the original, so a crash at any
    point leaves the original intact. A temp left by a crashed writer is removed by the next writer. An older
    file's demos get the `rewards` and `dones` they lack (derived from their `success`), and `mask/train` and
    `mask/valid` are recomputed over all demos.
    """
    path = os.fspath(path)
    if round is not None and (not _is_int(round) or round < 0):
        raise DatasetError(f"round: expected int >= 0, got {round!r}")
    image_kwargs = _image_filter_kwargs(compression, compression_opts)
    with atomic.writer_lock(path):
        atomic.remove_stale_temps(path)
        info = validate_dataset(path)
        if camera_configs is not None:
            _check_same_camera_configs(path, info.camera_configs, camera_configs)
        compat = _Compat(info.camera_configs, info.cameras if info.num_episodes else None,
                         info.image_shapes, info.state_dim)
        with atomic.atomic_replace(path, os.stat(path).st_mode & 0o7777) as tmp:
            shutil.copyfile(path, tmp)
            with h5py.File(tmp, "r+") as f:
                data = f[DATA_GROUP]
                n, added = _write_episodes(data, episodes, info.num_episodes, compat, image_kwargs, round)
                data.attrs[ATTR_TOTAL] = info.total + added
                _upgrade_demos(data, info.num_episodes)
                _write_masks(f, info.num_episodes + n)
                if command is not None:
                    data.attrs[ATTR_COMMANDS] = _commands_json([*read_commands(path), command])
    return range(info.num_episodes, info.num_episodes + n)

