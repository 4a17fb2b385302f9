"""What the dataset commands (expert, collect, rerender, info, render-grid, scene) need beyond the library: object
configurations and external cameras from flags, output paths checked before any work, the append check.

Every function here checks before it works: a refusal is a `flags.FlagError` (the command line's exit 2) or a
FileNotFoundError / DatasetError / `OutputError` (exit 1), raised before anything is simulated or written.
"""

from __future__ import annotations

import json
import os
import pathlib
import secrets

from mjx_visuomotor import cameras
from mjx_visuomotor.commands.flags import DEFAULT_N_SAMPLED, FlagError, camera_set
from mjx_visuomotor.data.schema import external_index


class OutputError(OSError):
    """An output that cannot be created or written (a folder in the way, no permission)."""


# --- outputs --------------------------------------------------------------------------------------------------
def refuse_existing(out: pathlib.Path, overwrite: bool, *, append: bool = False, hint: str = "") -> None:
    """An existing output is replaced only with --overwrite; --append needs an existing one."""
    if out.is_dir():
        raise FlagError(f"--out {out} is a folder; give a file path")
    if not append and out.exists() and not overwrite:
        raise FlagError(f"{out} exists; pass --overwrite to replace it{hint}")


def refuse_existing_folder(out: pathlib.Path, overwrite: bool, marker: pathlib.Path) -> None:
    """A folder output (`mjxv export`): not a file; an existing one is replaced only with --overwrite, and only
    when it holds `marker` (what an earlier output of the command has), so that no other folder is deleted."""
    if out.exists() and not out.is_dir():
        raise FlagError(f"--out {out} is a file; give a folder path")
    if out.exists() and not overwrite:
        raise FlagError(f"{out} exists; pass --overwrite to replace it")
    if out.exists() and not (out / marker).is_file():
        raise FlagError(f"--overwrite replaces only an earlier export, and {out} has no {marker}: give another --out")


def output_folder(out: pathlib.Path) -> None:
    """Create the output's folder and prove we can create files in it (the atomic writers need that)."""
    from mjx_visuomotor.data import atomic

    folder = out.parent
    for p in (folder, *folder.parents):
        if p.exists():
            if not p.is_dir():
                raise OutputError(f"cannot create the output folder {folder}: {p} is not a folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the output folder {folder}: {e.strerror or e}") from None
    probe = folder / (atomic.temp_prefix(out) + secrets.token_hex(8))  # a name the writers clean up
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"cannot write files in the output folder {folder}: {e.strerror or e}") from None


def report_out(out: pathlib.Path | None, overwrite: bool) -> None:
    """expert's and evaluate's optional --out report: refuse an existing one unless --overwrite; can we write?"""
    if out is not None:
        refuse_existing(out, overwrite)
        output_folder(out)


def dataset_input(path: pathlib.Path, what: str):
    """A dataset the command reads (or appends to) must exist and validate: its `DatasetInfo`."""
    from mjx_visuomotor import data

    if not path.exists():
        raise FileNotFoundError(f"{path}: no such dataset{what}")
    return data.validate_dataset(path)


# --- object configurations ------------------------------------------------------------------------------------
def object_configs(f, start: int = 0):
    """((N, 5) configs, their ids) of --canonical (the first N canonical ones, ids 0..N-1), --objects-file (its first
    N), or --seed's sequence from `start` (the sampler is prefix-stable; appending passes start = the file's episode
    count, so appended episodes are new configurations with their own noise). N: --episodes, default 20."""
    from mjx_visuomotor.sim import objects

    n = f.episodes
    if getattr(f, "objects_file", None) is not None:
        try:
            oc = objects.read_object_configs(f.objects_file)
        except ValueError as e:
            raise FlagError(f"--objects-file: {e}") from None
        n = len(oc) if n is None else n
        if n > len(oc):
            raise FlagError(f"--episodes {n}: --objects-file {f.objects_file} holds only {len(oc)} object "
                            f"configurations")
        return oc[:n], list(range(start, start + n))
    n = 20 if n is None else n
    if f.canonical:
        return objects.canonical_object_configs()[:n], list(range(n))
    return objects.sample_object_configs(f.seed, start + n)[start:], list(range(start, start + n))


# --- external cameras -----------------------------------------------------------------------------------------
def external_cameras(f, default: str) -> list[cameras.CameraConfig]:
    """The external camera configs asked for by --camera, --cameras-file or --cameras (default set `default`)."""
    chosen = camera_set(f, default)
    if f.camera:
        return [c.config for c in f.camera]
    if f.cameras_file is not None:
        return cameras_file(f.cameras_file)
    if chosen == "canonical":
        return list(cameras.CANONICAL)
    if chosen == "baseline":
        return [cameras.BASELINE]
    return list(cameras.sample_camera_configs(f.seed, f.n_cameras or DEFAULT_N_SAMPLED))


def cameras_file(path: pathlib.Path) -> list[cameras.CameraConfig]:
    """--cameras-file: a JSON file (see `cameras_from_json`) or a dataset (.hdf5/.h5: its camera configs)."""
    where = f"--cameras-file {path}"
    if not path.is_file():
        raise FileNotFoundError(f"{where}: no such file")
    if path.suffix in (".hdf5", ".h5"):
        return cameras_from_json(dataset_input(path, " to take camera configs from").camera_configs, where)
    try:
        text = path.read_text()
    except OSError as e:
        raise OutputError(f"{where}: cannot read it: {e.strerror or e}") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise FlagError(f"{where}: not valid JSON: {e}") from None
    return cameras_from_json(obj, where)


def cameras_from_json(obj, where: str) -> list[cameras.CameraConfig]:
    """External CameraConfigs from a JSON value: a list of `CameraConfig.to_dict()` dicts, or an object
    {name: dict} such as a dataset's `camera_configs` attribute (height/width dropped, non-external entries
    such as the eye-in-hand "hand" skipped, external_<k> taken in k order)."""
    if isinstance(obj, dict):
        items = list(obj.items())
        if all(external_index(k) is not None or not is_external(v) for k, v in items):
            items.sort(key=lambda kv: -1 if external_index(kv[0]) is None else external_index(kv[0]))
    elif isinstance(obj, list):
        items = [(f"[{i}]", v) for i, v in enumerate(obj)]
    else:
        raise FlagError(f"{where}: expected a JSON list of camera configs or an object {{name: config}}, "
                        f"got {type(obj).__name__}")
    out = []
    for name, entry in items:
        if not isinstance(entry, dict):
            raise FlagError(f"{where}: entry {name}: expected an object, got {type(entry).__name__}")
        if not is_external(entry):
            continue
        fields = {k: v for k, v in entry.items() if k not in ("type", "height", "width")}
        try:
            out.append(cameras.CameraConfig.from_dict(fields))
        except (TypeError, ValueError) as e:
            raise FlagError(f"{where}: entry {name}: {e}") from None
    if not out:
        raise FlagError(f"{where}: no external camera configs in it")
    return out


def is_external(entry) -> bool:
    return isinstance(entry, dict) and entry.get("type", "external") == "external"


def check_append_target(info, external: list, size: int) -> None:
    """Appending must keep the file's camera configs and image size: compare before simulating."""
    from mjx_visuomotor import collect

    if collect.append_camera_mismatch(info.camera_configs, collect.camera_configs_attr(external, size)):
        n_ext = sum(is_external(c) for c in info.camera_configs.values())
        sizes = sorted({s[0] for s in info.image_shapes.values()})
        if n_ext == len(external) and sizes == [size]:
            problem = "its external camera configs differ from the requested ones"
        else:
            problem = (f"it holds {plural(n_ext, 'external camera')} at {'/'.join(map(str, sizes)) or '?'} px, "
                       f"not {len(external)} at {size} px")
        raise FlagError(f"--append: {info.path}: {problem}; to append with its own cameras pass --cameras-file "
                        f"{info.path} --size {sizes[0] if len(sizes) == 1 else 'N'}")


def plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"
