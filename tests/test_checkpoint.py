"""Checkpoint overwrite: the new checkpoint is written beside the old one and swapped in by one atomic rename, so
`path` never lacks a complete checkpoint; a crash between the fallback's two renames is recovered on read."""

import shutil

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_visuomotor.data import atomic
from mjx_visuomotor.learn import checkpoint


def _state(v: float) -> dict:
    return {"params": {"w": jnp.full((3,), v)}}


def _value(path) -> float:
    state, _ = checkpoint.restore(path, _state(0.0))
    return float(np.asarray(state["params"]["w"])[0])


def test_overwrite_swaps_in_the_new_checkpoint_and_leaves_nothing_behind(tmp_path):
    path = checkpoint.round_dir(tmp_path, 3)
    checkpoint.save(path, _state(1.0), {"round": 3})
    with pytest.raises(checkpoint.CheckpointError, match="exists"):
        checkpoint.save(path, _state(2.0), {"round": 3})
    checkpoint.save(path, _state(2.0), {"round": 3, "again": True}, overwrite=True)
    assert _value(path) == 2.0 and checkpoint.read_meta(path)["again"] is True
    assert sorted(p.name for p in tmp_path.iterdir()) == ["round_003"]  # no .new or .old left


def test_the_swap_is_one_atomic_exchange(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    (b / "y").write_text("b")
    assert atomic.exchange(a, b)  # Linux: renameat2(RENAME_EXCHANGE)
    assert (a / "y").read_text() == "b" and (b / "x").read_text() == "a"


def test_without_an_atomic_exchange_two_renames_and_a_crash_between_them_is_recovered(tmp_path, monkeypatch):
    path = checkpoint.round_dir(tmp_path, 1)
    checkpoint.save(path, _state(1.0), {"round": 1})
    monkeypatch.setattr(atomic, "exchange", lambda a, b: False)  # an OS without renameat2
    checkpoint.save(path, _state(5.0), {"round": 1}, overwrite=True)
    assert _value(path) == 5.0 and sorted(p.name for p in tmp_path.iterdir()) == ["round_001"]
    # as if killed after `path` was renamed away and before `path.new` took its place
    new = path.with_name(path.name + ".new")
    shutil.copytree(path, new)
    shutil.rmtree(path)
    assert checkpoint.latest(tmp_path) == path and _value(path) == 5.0  # latest() moved the complete one back
    shutil.move(path, new)
    assert checkpoint.read_meta(path)["round"] == 1  # and so does any read of the path itself
