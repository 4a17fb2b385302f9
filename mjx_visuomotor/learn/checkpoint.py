"""Policy checkpoints: one orbax folder per save, holding the training state and a JSON `meta` item.

    checkpoint.save(path, {"params": params, "opt_state": opt_state}, meta={"policy": policy.config_to_dict(cfg), ...})
    params, cfg, meta = checkpoint.load_policy(path)                  # for evaluation / adaptation
    state, meta = checkpoint.restore(path, like={"params": ..., "opt_state": ...})   # to resume training

Orbax writes into a temporary folder and renames it when complete (its `commit_success` marker), so a crash
mid-save leaves no half checkpoint under `path`; `latest(folder)` only ever sees complete ones. Overwriting
writes the new checkpoint beside the old one and swaps the two in one atomic rename (`_replace`). `meta["policy"]`
(the PolicyConfig as JSON) is what lets `load_policy` rebuild the parameter tree without any other file.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
import shutil
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np

FORMAT_VERSION = 1
_NUMBERED = {"round": 3, "step": 6}  # checkpoint folder prefix -> digits: round_NNN (training), step_NNNNNN (meta)


class CheckpointError(ValueError):
    """A checkpoint path that is missing, incomplete, or not one of ours."""


def _ocp():
    import orbax.checkpoint as ocp  # 2-3 s to import: only when a checkpoint is touched

    return ocp


def _checkpointer(state: str | None = None):
    """An orbax checkpointer whose every operation is this process's alone. Under jax.distributed orbax would
    otherwise make each save and restore a collective of all processes; here process 0 alone writes
    (`processes.is_main`) and any process may read a complete checkpoint. state: the handler of the "state"
    item, "standard" (to save) or "pytree" (to restore); None when only the meta item is read."""
    ocp = _ocp()
    if jax.process_count() == 1:
        return ocp.Checkpointer(ocp.CompositeCheckpointHandler())
    me = jax.process_index()
    opts = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
    items = {"meta": ocp.JsonCheckpointHandler(multiprocessing_options=opts)}
    if state is not None:
        kind = {"standard": ocp.StandardCheckpointHandler, "pytree": ocp.PyTreeCheckpointHandler}[state]
        items["state"] = kind(multiprocessing_options=opts)
    handler = ocp.CompositeCheckpointHandler(composite_options=ocp.CompositeOptions(multiprocessing_options=opts),
                                             **items)
    return ocp.Checkpointer(handler, multiprocessing_options=opts)


def round_dir(folder: str | os.PathLike, round: int, prefix: str = "round") -> pathlib.Path:
    """folder/round_NNN (or step_NNNNNN with prefix="step")."""
    return pathlib.Path(folder) / f"{prefix}_{round:0{_NUMBERED[prefix]}d}"


def _numbered(prefix: str) -> re.Pattern:
    if prefix not in _NUMBERED:
        raise ValueError(f"checkpoint prefix {prefix!r} must be one of {sorted(_NUMBERED)}")
    return re.compile(rf"^{prefix}_(\d{{{_NUMBERED[prefix]},}})$")


def save(path: str | os.PathLike, state: Mapping[str, Any], meta: Mapping[str, Any], *,
         overwrite: bool = False) -> pathlib.Path:
    """Write `state` (a pytree of arrays: params, optimiser state, ...) and `meta` (JSON values) to `path`.
    Refuses an existing path unless overwrite (then the old one is replaced only once the new one is complete)."""
    ocp = _ocp()
    path = pathlib.Path(path).absolute()
    if path.exists() and not overwrite:
        raise CheckpointError(f"checkpoint {path} exists (pass overwrite=True to replace it)")
    meta = {**meta, "format_version": FORMAT_VERSION}
    target = path.with_name(path.name + ".new") if path.exists() else path
    if target.exists():  # a replacement left by a crash: never complete under our name
        shutil.rmtree(target)
    ckpt = _checkpointer("standard")
    ckpt.save(target, args=ocp.args.Composite(state=ocp.args.StandardSave(dict(state)),
                                              meta=ocp.args.JsonSave(dict(meta))))
    ckpt.close()
    if target != path:
        _replace(target, path)
    return path


def _replace(new: pathlib.Path, path: pathlib.Path) -> None:
    """Put the complete checkpoint `new` at `path`, which holds the old one: one atomic swap where the OS has
    it (Linux), so `path` always holds a complete checkpoint; elsewhere two renames, and a crash between them
    leaves the new one complete at `path.new` for `_recover` to move into place."""
    from mjx_visuomotor.data import atomic

    if atomic.exchange(new, path):
        shutil.rmtree(new)  # now the old checkpoint
        return
    old = path.with_name(path.name + ".old")
    if old.exists():
        shutil.rmtree(old)
    path.rename(old)
    new.rename(path)
    shutil.rmtree(old)


def _recover(path: pathlib.Path) -> None:
    """After a crash between the two renames of `_replace`'s fallback: move the complete `path.new` into place."""
    new = path.with_name(path.name + ".new")
    if not path.exists() and (new / "meta").is_dir() and (new / "state").is_dir():
        new.rename(path)


def _check_path(path: str | os.PathLike) -> pathlib.Path:
    path = pathlib.Path(path).absolute()
    _recover(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path}: no such folder")
    if not path.is_dir() or not (path / "meta").is_dir() or not (path / "state").is_dir():
        hint = ""
        if path.is_dir() and latest(path) is not None:
            hint = f" (it holds round checkpoints: the latest is {latest(path)})"
        raise CheckpointError(f"{path} is not a checkpoint folder (no 'state' and 'meta' items){hint}")
    return path


def read_meta(path: str | os.PathLike) -> dict:
    """The checkpoint's JSON meta, without loading any array."""
    ocp = _ocp()
    path = _check_path(path)
    ckpt = _checkpointer()
    try:
        meta = ckpt.restore(path, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
    except Exception as e:  # noqa: BLE001 - orbax raises many kinds; name the file instead
        raise CheckpointError(f"checkpoint {path}: cannot read its meta: {e}") from None
    finally:
        ckpt.close()
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path}: format_version {meta.get('format_version')!r} is not "
                              f"{FORMAT_VERSION} (written by another version of mjx_visuomotor?)")
    return meta


def restore(path: str | os.PathLike, like: Any, *, partial: bool = False) -> tuple[Any, dict]:
    """(state, meta): the state restored into the structure, shapes and dtypes of `like` (e.g. freshly
    initialised params and optimiser state; arrays or jax.ShapeDtypeStruct leaves). partial: `like` may name
    only some top-level items (e.g. {"params": ...} without the optimiser state)."""
    ocp = _ocp()
    meta = read_meta(path)
    path = _check_path(path)
    if partial:
        _check_items_match(path, like)
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])  # onto this process's first device
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=device), like)
    ckpt = _checkpointer("pytree")
    try:
        state = ckpt.restore(path, args=ocp.args.Composite(state=ocp.args.PyTreeRestore(
            abstract, restore_args=ocp.checkpoint_utils.construct_restore_args(abstract),
            partial_restore=partial))).state
    except Exception as e:  # noqa: BLE001
        first = str(e).splitlines()[0][:300] if str(e) else type(e).__name__
        raise CheckpointError(f"checkpoint {path}: its arrays do not match the expected structure (another "
                              f"config or version?): {first}") from None
    finally:
        ckpt.close()
    return state, meta


def _leaf_shapes(tree) -> dict[str, tuple]:
    return {jax.tree_util.keystr(k): tuple(np.shape(v) if not hasattr(v, "shape") else v.shape)
            for k, v in jax.tree_util.tree_flatten_with_path(tree)[0]}


def _check_items_match(path: pathlib.Path, like: Any) -> None:
    """A partial restore may leave out whole top-level items (e.g. the optimiser state), nothing inside one: every
    item of `like` must match the stored item array for array (orbax would silently restore a subset)."""
    ocp = _ocp()
    try:
        stored = _leaf_shapes(ocp.PyTreeCheckpointHandler().metadata(path / "state").tree)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"checkpoint {path}: cannot read its array metadata: {e}") from None
    want = _leaf_shapes(like)
    items = {k.split("]", 1)[0] + "]" for k in want}
    have = {k: v for k, v in stored.items() if k.split("]", 1)[0] + "]" in items}
    problems = [f"{k}: stored {have[k]} vs expected {want[k]}" for k in sorted(want) if k in have and have[k] != want[k]]
    problems += [f"{k}: expected, not stored" for k in sorted(set(want) - set(have))]
    problems += [f"{k}: stored, not expected" for k in sorted(set(have) - set(want))]
    if problems:
        raise CheckpointError(f"checkpoint {path}: its arrays do not fit the model its config describes (another "
                              f"width, head, camera set or image size?): {'; '.join(problems[:4])}"
                              + (f" (+{len(problems) - 4} more)" if len(problems) > 4 else ""))


def load_policy(path: str | os.PathLike):
    """(params, PolicyConfig, meta) from a training checkpoint (`meta["policy"]` rebuilds the tree)."""
    from mjx_visuomotor.learn import policy

    meta = read_meta(path)
    if "policy" not in meta:
        raise CheckpointError(f"checkpoint {path}: its meta has no 'policy' config")
    try:
        cfg = policy.config_from_dict(meta["policy"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: bad policy config: {e}") from None
    size = meta.get("image_size", 84)
    if cfg.image_size is not None and cfg.image_size != size:
        raise CheckpointError(f"checkpoint {path}: its policy config says image_size {cfg.image_size} but its meta "
                              f"says {size}")
    try:
        cfg = dataclasses.replace(cfg, image_size=size)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: bad image_size {size!r} in its meta: {e}") from None
    like = jax.eval_shape(lambda: policy.init(jax.random.PRNGKey(0), cfg, size))
    state, meta = restore(path, {"params": like}, partial=True)
    return state["params"], cfg, meta


def latest(folder: str | os.PathLike, prefix: str = "round") -> pathlib.Path | None:
    """The complete `round_NNN` (`step_NNNNNN`) checkpoint with the highest number in folder (None if none)."""
    pattern = _numbered(prefix)
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        return None
    for p in folder.glob(f"{prefix}_*.new"):
        _recover(p.with_name(p.name.removesuffix(".new")))
    done = [(int(m.group(1)), p) for p in folder.iterdir()
            if (m := pattern.match(p.name)) and p.is_dir() and (p / "meta").is_dir() and (p / "state").is_dir()]
    return max(done)[1] if done else None


def rounds(folder: str | os.PathLike, prefix: str = "round") -> list[int]:
    pattern = _numbered(prefix)
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        return []
    return sorted(int(m.group(1)) for p in folder.iterdir() if (m := pattern.match(p.name)) and p.is_dir())


def prune(folder: str | os.PathLike, keep: int | None, prefix: str = "round") -> None:
    """Delete all but the newest `keep` numbered checkpoints (None keeps all)."""
    if keep is None:
        return
    for r in rounds(folder, prefix)[:-keep] if keep else rounds(folder, prefix):
        shutil.rmtree(round_dir(folder, r, prefix), ignore_errors=True)
