"""Exporting a dataset to another library's format: `export_lerobot` writes a LeRobot dataset through LeRobot's own
writer (`LeRobotDataset.create`, `add_frame`, `save_episode`, `finalize`: lerobot 0.4.x, the `lerobot` extra, which
only this module imports, and only inside `export_lerobot`).

One LeRobot episode per demo, one frame per step, at fps = the file's control rate (env_args control_hz):

    observation.images.<camera>  video   (H, W, 3)  every image camera of the file (hand, external_<k>): MP4 in
                                                    LeRobot's default codec (AV1, yuv420p, crf 30), so lossy
    observation.state            float32 (4,)       obs ee_pos xyz (m) + gripper opening (m)
    action                       float32 (4,)       `actions`, the expert's label: ee target xyz + gripper closed

plus LeRobot's own timestamp, frame_index, episode_index, index and task_index; every frame's task is TASK. No
``next.reward``/``next.done`` (LeRobot's RL names): lerobot 0.4.4 stores a (1,)-shaped feature as a scalar column
and converts each frame's (1,) array with ``float()``, which numpy >= 2.4 refuses ("only 0-dimensional arrays can be
converted to Python scalars"); the HDF5 file keeps them (`schema.step_rewards`, `schema.step_dones`). The
folder appears complete or not at all: it is built in a temp folder beside it (``.<name>.tmp-<hex>``) and renamed
onto it, under the writer lock of `atomic`; a replaced export is swapped out in one step where the OS can.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import secrets
import shutil
import time
from collections.abc import Callable

import numpy as np

from mjx_visuomotor.data import atomic
from mjx_visuomotor.data.read import open_dataset, read_episode, validate_dataset
from mjx_visuomotor.data.schema import HAND, DatasetError

TASK = "Pick up the cube and place it on the target."
ROBOT_TYPE = "franka_panda"
INSTALL_HINT = "uv run --extra lerobot mjxv export ..."
STATE_NAMES = ["ee_x", "ee_y", "ee_z", "gripper_opening"]
ACTION_NAMES = ["target_x", "target_y", "target_z", "gripper_close"]
LEROBOT_INFO = pathlib.Path("meta") / "info.json"  # what makes a folder a LeRobot dataset (an earlier export)
REPO_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")


class MissingExtra(RuntimeError):
    """An optional dependency (a uv extra) is not installed; the message says how to run with it."""


def lerobot_missing() -> str | None:
    """Why `export_lerobot` cannot run here (lerobot is not installed), or None; imports nothing."""
    import importlib.util

    try:
        if importlib.util.find_spec("lerobot") is not None:
            return None
    except (ImportError, ValueError):  # ValueError: a module set to None in sys.modules
        pass
    return f"--format lerobot needs the optional lerobot package, not installed here: run `{INSTALL_HINT}`"


def features(info) -> dict:
    """The LeRobot features of a validated file (`DatasetInfo`): its image cameras as videos, state, action, ..."""
    out = {f"observation.images.{c}": {"dtype": "video", "shape": tuple(info.image_shapes[c]),
                                       "names": ["height", "width", "channels"]}
           for c in sorted(info.cameras, key=lambda c: (c != HAND, c))}
    out["observation.state"] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES}
    out["action"] = {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES}
    return out


def fps(info) -> int:
    """LeRobot's integer fps: the file's control rate, refused where it has none or it is not a whole number."""
    hz = info.env_args.get("control_hz")
    if not isinstance(hz, (int, float)) or isinstance(hz, bool) or hz <= 0 or abs(hz - round(hz)) > 1e-9:
        raise DatasetError(f"{info.path}: env_args control_hz is {hz!r}; a LeRobot dataset needs a whole number of "
                           f"frames per second")
    return int(round(hz))


def frames(ep):
    """The LeRobot frames of one `Episode`, step by step (images HWC uint8, as stored)."""
    state = np.concatenate([ep.ee_pos, ep.gripper], axis=1).astype(np.float32)
    for t in range(ep.num_samples):
        frame = {f"observation.images.{c}": ep.images[c][t] for c in ep.cameras}
        frame.update({"observation.state": state[t], "action": np.array(ep.actions[t], np.float32), "task": TASK})
        yield frame


def _remove_stale(out: pathlib.Path) -> None:
    """Temp folders (and files) of dead exporters of `out`. Call only while holding `atomic.writer_lock(out)`."""
    pattern = re.compile(rf"^{re.escape(atomic.temp_prefix(out))}[0-9a-f]{{16}}$")
    for p in out.parent.iterdir():
        if not pattern.match(p.name):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def _replace_folder(tmp: pathlib.Path, out: pathlib.Path) -> None:
    """Put the finished `tmp` at `out`: a rename, or where `out` exists one atomic swap (else two renames)."""
    if not out.exists():
        os.rename(tmp, out)
    elif atomic.exchange(tmp, out):
        shutil.rmtree(tmp)  # the old export, now at tmp
    else:
        old = out.parent / (atomic.temp_prefix(out) + secrets.token_hex(8))
        os.rename(out, old)
        os.rename(tmp, out)
        shutil.rmtree(old)
    atomic.fsync_path(str(out.parent), directory=True)


def export_lerobot(src: str | os.PathLike, out: str | os.PathLike, *, repo_id: str, overwrite: bool = False,
                   log: Callable[[str], None] | None = None) -> dict:
    """Write the dataset `src` as a LeRobot dataset in the folder `out` (see the module docstring); return a summary.

    `repo_id` (NAMESPACE/NAME) is recorded in the dataset and names it to `LeRobotDataset(repo_id, root=out)`. An
    existing `out` is replaced only with `overwrite`, and only when it is an earlier export (holds meta/info.json).
    Raises MissingExtra where lerobot is not installed, before anything is written.
    """
    t0 = time.perf_counter()
    src, out = pathlib.Path(src), pathlib.Path(out)
    if not REPO_ID_RE.match(repo_id):
        raise ValueError(f"repo_id {repo_id!r} must be NAMESPACE/NAME (letters, digits, '.', '_', '-')")
    info = validate_dataset(src)
    rate = fps(info)
    if (why := lerobot_missing()) is not None:
        raise MissingExtra(why)
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as e:  # installed but broken
        raise MissingExtra(f"--format lerobot: lerobot does not import ({e}): reinstall it with `{INSTALL_HINT}`") \
            from None
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder's banner per video: errors only
    with atomic.writer_lock(out):
        _remove_stale(out)
        if out.exists() and not (overwrite and (out / LEROBOT_INFO).is_file()):
            raise FileExistsError(f"{out} exists" + ("" if overwrite else "; pass overwrite=True (--overwrite) to "
                                                     "replace it") + ("" if (out / LEROBOT_INFO).is_file() else
                                                                      " (and it is not a LeRobot dataset)"))
        tmp = out.parent / (atomic.temp_prefix(out) + secrets.token_hex(8))
        try:
            ds = LeRobotDataset.create(repo_id, rate, features(info), root=tmp, robot_type=ROBOT_TYPE,
                                       use_videos=True)
            with open_dataset(src) as f:
                for i in range(info.num_episodes):
                    for frame in frames(read_episode(f, i)):
                        ds.add_frame(frame)
                    ds.save_episode(parallel_encoding=False)  # no forked encoders in a process that may hold JAX
                    if log is not None:
                        log(f"exported episode {i + 1}/{info.num_episodes}")
            ds.finalize()
            images = tmp / "images"  # LeRobot's frame folders, emptied once encoded
            if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
                shutil.rmtree(images)
            _replace_folder(tmp, out)
        except BaseException:
            with contextlib.suppress(OSError):
                shutil.rmtree(tmp)
            raise
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {"path": str(out), "format": "lerobot", "repo_id": repo_id, "episodes": info.num_episodes,
            "frames": info.total, "fps": rate, "cameras": sorted(info.cameras), "bytes": size,
            "seconds": round(time.perf_counter() - t0, 2)}
