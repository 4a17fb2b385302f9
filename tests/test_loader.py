"""Tests for DemoLoader's camera identity, resolution, fast decoding, RAM cache and background prefetch."""

from __future__ import annotations

import threading
import time

import h5py
import numpy as np
import pytest

from mjx_visuomotor import cameras, data as D
from mjx_visuomotor.data import DatasetError, DemoLoader, Episode
from mjx_visuomotor.data import loader as loader_mod
from mjx_visuomotor.data.prefetch import Prefetcher

HW = (6, 8)
ENV_ARGS = {"control_hz": 20, "backend": "mujoco", "model_hash": "abc"}
EXT_A = {"target": [0.5, 0.0, 0.0], "distance": 0.9, "azimuth": 50.0, "elevation": 30.0, "roll": 0.0, "fovy": 50.0}
EXT_B = {**EXT_A, "azimuth": 120.0}
HAND = {"type": "eye_in_hand", "mjcf_camera": "hand"}


class Config:
    """Stands in for cameras.CameraConfig: anything with to_dict() selects by configuration."""

    def __init__(self, d):
        self.d = d

    def to_dict(self):
        return dict(self.d)


def configs(hw=HW, **named):
    return {name: {**cfg, "height": hw[0], "width": hw[1]} for name, cfg in named.items()}


def episode(T, tag, demo, cameras, hw=HW, rng=None):
    """Pixels of camera c at step t: tag * 64 + demo * 8 + t + 100 * (index of c in `cameras`), plus noise."""
    rng = rng or np.random.default_rng([tag, demo])
    t = np.arange(T)
    base = (tag * 64 + demo * 8 + t).astype(np.uint8)
    images = {}
    for i, c in enumerate(cameras):
        img = np.broadcast_to((base + 100 * i)[:, None, None, None], (T, *hw, 3)).copy()
        img[:, 1:] = rng.integers(0, 255, (T, hw[0] - 1, hw[1], 3), dtype=np.uint8)  # row 0 is the tag
        images[c] = img
    ee = np.stack([np.full(T, tag), np.full(T, demo), t], axis=1).astype(np.float32)
    return Episode(images=images, ee_pos=ee, gripper=rng.random((T, 1), dtype=np.float32),
                   actions=rng.random((T, 4), dtype=np.float32), executed_actions=rng.random((T, 4), dtype=np.float32),
                   states=rng.random((T, 3)), success=np.zeros(T, bool), lifted=np.zeros(T, bool),
                   object_config_id=demo, object_config={"demo": demo})


def write(path, cams: dict, tag=0, n=3, T=5, hw=HW, **kw):
    D.write_dataset(path, [episode(T, tag, d, list(cams), hw) for d in range(n)], ENV_ARGS, configs(hw, **cams), **kw)
    return path


def camera_of(batch, key):
    """(tag, demo, t, camera index) of every row of batch["images"][key], from its first pixel row."""
    img = np.asarray(batch["images"][key])
    ee = np.asarray(batch["ee_pos"]).astype(int)
    idx = (img[:, 0, 0, 0].astype(int) - (ee[:, 0] * 64 + ee[:, 1] * 8 + ee[:, 2]) % 256) % 256 // 100
    return [tuple(r) + (int(i),) for r, i in zip(ee, idx)]


def loader_threads():
    return [t for t in threading.enumerate() if t.name.startswith(("DemoLoader", "prefetch"))]


# --- Camera identity ----------------------------------------------------------------------


def test_same_name_different_config_refused(tmp_path):
    a = write(tmp_path / "a.hdf5", {"external_0": EXT_A, "hand": HAND})
    b = write(tmp_path / "b.hdf5", {"external_0": {**EXT_A, "fovy": 60.0}, "hand": HAND}, tag=1)
    with pytest.raises(DatasetError) as e:
        DemoLoader([a, b], ["external_0", "hand"], 4, 0)
    msg = str(e.value)
    assert str(a) in msg and str(b) in msg and "'external_0'" in msg and "fovy: 50.0 vs 60.0" in msg
    with DemoLoader([a, b], ["hand"], 4, 0) as ld:  # the differing camera is not served: nothing to refuse
        assert ld.num_samples == 30
    c = write(tmp_path / "c.hdf5", {"external_0": {**EXT_A, "azimuth": 50.0 + 1e-12}, "hand": HAND}, tag=2)
    with DemoLoader([a, c], ["external_0"], 4, 0) as ld:  # within CONFIG_ATOL: the same camera
        assert ld.camera_configs["external_0"]["azimuth"] == 50.0


def test_select_by_config_resolves_per_file(tmp_path):
    a = write(tmp_path / "a.hdf5", {"external_0": EXT_A, "external_1": EXT_B, "hand": HAND})
    b = write(tmp_path / "b.hdf5", {"external_0": EXT_B, "external_1": EXT_A, "hand": HAND}, tag=1)  # swapped names
    assert D.find_cameras(a, Config(EXT_A)) == ("external_0",) and D.find_cameras(b, EXT_A) == ("external_1",)
    assert D.find_cameras(D.validate_dataset(b), {**EXT_A, "height": 99}) == ("external_1",)  # size is not identity
    assert D.find_cameras(a, cameras.BASELINE) == ("external_0",)  # EXT_A is the baseline camera
    sel = {"ext": Config(EXT_A), "wrist": "hand", "other": EXT_B}
    with DemoLoader([a, b], sel, batch_size=30, seed=0, prefetch=0, as_numpy=True) as ld:
        assert ld.cameras == ("ext", "wrist", "other")
        assert ld.camera_names == [{"ext": "external_0", "wrist": "hand", "other": "external_1"},
                                   {"ext": "external_1", "wrist": "hand", "other": "external_0"}]
        assert D.camera_config_diff(ld.camera_configs["ext"], EXT_A) == []
        (batch,) = list(ld.epoch(0))
        assert list(batch["images"]) == ["ext", "wrist", "other"]
        for tag, demo, t, cam in camera_of(batch, "ext"):  # camera index in the file's sorted camera list
            assert cam == (0 if tag == 0 else 1), (tag, demo, t)
        assert {c[3] for c in camera_of(batch, "wrist")} == {2}
        assert {(c[0], c[3]) for c in camera_of(batch, "other")} == {(0, 1), (1, 0)}


def test_select_by_config_none_or_several(tmp_path):
    a = write(tmp_path / "a.hdf5", {"external_0": EXT_A, "external_1": EXT_A, "hand": HAND})
    with pytest.raises(DatasetError, match=r"image cameras \['external_0', 'external_1'\] all have") as e:
        DemoLoader(a, {"ext": EXT_A}, 4, 0)
    assert str(a) in str(e.value)
    with pytest.raises(DatasetError, match=r"no image camera has the configuration .*\"azimuth\": 120.0") as e:
        DemoLoader(a, {"ext": Config(EXT_B)}, 4, 0)
    assert "external_0 {" in str(e.value) and "hand {" in str(e.value)  # lists what the file has
    assert D.find_cameras(a, EXT_B) == ()


@pytest.mark.parametrize("cameras, error, match", [
    ("hand", TypeError, r"got the string 'hand'"),
    (["hand", "hand"], ValueError, r"duplicate camera names \['hand'\]"),
    ([3], TypeError, r"camera names must be non-empty str, got 3"),
    ({"ext": 1.5}, TypeError, r"cameras\['ext'\]: expected a camera name or config, got float"),
    ({"": "hand"}, TypeError, r"batch keys must be non-empty str"),
])
def test_bad_camera_selection(tmp_path, cameras, error, match):
    with pytest.raises(error, match=match):
        DemoLoader(tmp_path / "never-opened.hdf5", cameras, 4, 0)  # rejected before any file is touched


def test_resolution_required(tmp_path):
    small = write(tmp_path / "small.hdf5", {"hand": HAND}, hw=(6, 6))
    with DemoLoader(small, ["hand"], 4, 0, resolution=6) as ld:
        assert ld.image_shapes == {"hand": (6, 6, 3)}
    with pytest.raises(DatasetError) as e:
        DemoLoader(small, ["hand"], 4, 0, resolution=(8, 8))
    assert str(small) in str(e.value) and "'hand'" in str(e.value) and "6x6" in str(e.value) and "8x8" in str(e.value)
    with pytest.raises(ValueError, match=r"resolution must be an int >= 1 or a pair"):
        DemoLoader(small, ["hand"], 4, 0, resolution=(8,))


# --- Damaged data -----------------------------------------------------------------------


def test_a_corrupt_chunk_is_a_dataset_error_naming_the_frames(tmp_path):
    path = write(tmp_path / "a.hdf5", {"hand": HAND})
    with h5py.File(path, "r") as f:
        ds = f["data/demo_1/obs/hand_image"]
        chunk = ds.id.get_chunk_info(2)
    with open(path, "r+b") as fh:
        fh.seek(chunk.byte_offset + 3)
        b = fh.read(1)
        fh.seek(chunk.byte_offset + 3)
        fh.write(bytes([b[0] ^ 0x10]))
    for cache_bytes in (0, None):  # read per batch (in the prefetch thread, re-raised here) or into the cache
        with pytest.raises(DatasetError, match=r"demo_1/obs/hand_image frames .*unreadable data"):
            with DemoLoader(path, ["hand"], 15, 0, cache_bytes=cache_bytes, prefetch=2) as ld:
                list(ld.epoch(0))
        assert not any(t.name.startswith("DemoLoader") for t in loader_threads())


# --- Same batches whatever the settings; the cache ----------------------------------------


@pytest.fixture
def two_files(tmp_path):
    a = write(tmp_path / "a.hdf5", {"external_0": EXT_A, "hand": HAND}, n=4, T=7)
    b = write(tmp_path / "b.hdf5", {"external_0": EXT_A, "hand": HAND}, tag=1, n=3, T=6, compression="lzf")
    return [a, b]


SETTINGS = [dict(cache_bytes=0, prefetch=0),  # h5py reads in the caller: the reference
            dict(cache_bytes=0, prefetch=3),
            dict(cache_bytes=None, prefetch=0),
            dict(cache_bytes=None, prefetch=1),
            dict(cache_bytes=2**30, prefetch=2)]


def epoch_arrays(ld, k):
    return [np.concatenate([np.asarray(b["images"][c]).ravel() for c in ld.cameras] +
                           [np.asarray(b[f]).ravel().view(np.uint8) for f in ("ee_pos", "gripper", "actions")])
            for b in ld.epoch(k)]


def test_same_seed_same_batches_any_settings(two_files):
    with DemoLoader(two_files, ["external_0", "hand"], 10, seed=3, **SETTINGS[0]) as ref:
        expected = [epoch_arrays(ref, k) for k in (0, 1)]
        assert not ref.cached
    for s in SETTINGS[1:]:
        with DemoLoader(two_files, ["external_0", "hand"], 10, seed=3, **s) as ld:
            assert ld.cached == (s["cache_bytes"] != 0), s
            for k in (0, 1):
                got = epoch_arrays(ld, k)
                assert len(got) == len(expected[k]) == 5
                for g, e in zip(got, expected[k]):
                    np.testing.assert_array_equal(g, e, err_msg=str(s))
    assert loader_threads() == []


def test_cache_budget_from_mem_available(two_files, monkeypatch):
    image_bytes = 46 * 2 * 6 * 8 * 3
    monkeypatch.setattr(loader_mod, "mem_available", lambda: 2 * image_bytes - 2)  # half is 1 byte short
    with DemoLoader(two_files, ["external_0", "hand"], 10, 0) as ld:
        assert ld.image_bytes == image_bytes and ld.cache_bytes == image_bytes - 1 and not ld.cached
    monkeypatch.setattr(loader_mod, "mem_available", lambda: 2 * image_bytes)
    with DemoLoader(two_files, ["external_0", "hand"], 10, 0) as ld:
        assert ld.cached and ld.cache_fill_s > 0
        batch = ld.get_batch(np.array([3, 3, 0]))
        assert batch["images"]["hand"].shape == (3, *HW, 3)
        np.testing.assert_array_equal(batch["images"]["hand"][0], batch["images"]["hand"][1])
    with DemoLoader(two_files, ["hand"], 10, 0, cache_bytes=image_bytes // 2) as ld:  # explicit; one camera fits
        assert ld.cached
    with pytest.raises(ValueError, match="cache_bytes must be None"):
        DemoLoader(two_files, ["hand"], 10, 0, cache_bytes=-1)


def test_numpy_and_jax_outputs(two_files):
    import jax

    with DemoLoader(two_files, ["hand"], 8, 0, as_numpy=True) as ld:
        b = next(iter(ld))
        assert isinstance(b["actions"], np.ndarray) and isinstance(b["images"]["hand"], np.ndarray)
    with DemoLoader(two_files, ["hand"], 8, 0) as ld:
        b = next(iter(ld))
        assert isinstance(b["actions"], jax.Array) and b["images"]["hand"].dtype == np.uint8
        with pytest.raises(IndexError, match=r"in \[0, 46\)"):
            ld.get_batch(np.array([46]))
    assert loader_threads() == []


# --- Prefetch -----------------------------------------------------------------------------


def test_prefetch_order_bound_and_error():
    calls = []

    def fn(i):
        calls.append(i)
        if i == 5:
            raise KeyError("boom at 5")
        return i * 10

    p = Prefetcher(fn, range(100), depth=2)
    assert next(p) == 0
    time.sleep(0.3)
    assert len(calls) <= 1 + 2 + 1  # consumed + queued + the one waiting to be queued
    assert [next(p) for _ in range(4)] == [10, 20, 30, 40]
    with pytest.raises(KeyError, match="boom at 5"):
        next(p)
    assert not p.alive and calls[-1] == 5  # stopped at the error, nothing computed past it
    with pytest.raises(StopIteration):
        next(p)
    with pytest.raises(ValueError, match="prefetch depth"):
        Prefetcher(fn, [], depth=0)


def test_prefetch_close_stops_an_endless_source():
    """Closing does not drain the source (endless here; a hang would fail the test's timeout): the thread stops
    having computed at most the queue's depth past what was consumed."""
    calls = []

    def slow(i):
        calls.append(i)
        time.sleep(0.02)
        return i

    def forever():
        i = 0
        while True:
            yield i
            i += 1

    with Prefetcher(slow, forever(), depth=4) as p:
        assert [next(p) for _ in range(3)] == [0, 1, 2]
    assert not p.alive and len(calls) <= 3 + 4 + 1


def test_prefetch_dropped_unclosed_stops():
    p = Prefetcher(lambda i: i, range(10**9), depth=2, name="prefetch-dropped")
    next(p)
    thread = p._thread
    del p  # the thread holds no reference to the prefetcher; its finalizer stops the thread
    thread.join(timeout=2)
    assert not thread.is_alive()


def test_loader_break_and_close_stop_threads(two_files):
    before = set(threading.enumerate())
    ld = DemoLoader(two_files, ["external_0", "hand"], 4, 0, cache_bytes=0, prefetch=3)
    for i, _ in enumerate(ld.epoch(0)):  # break out: the epoch generator is dropped, its thread stopped
        if i == 1:
            break
    assert not [t for t in loader_threads() if t.name.startswith("DemoLoader")]
    it = iter(ld)
    next(it)
    assert any(t.name.startswith("DemoLoader") for t in loader_threads())  # a live, half-consumed epoch
    ld.close()
    assert set(threading.enumerate()) - before == set()  # prefetch threads all gone
    with pytest.raises(StopIteration):
        next(it)
    ld.close()  # idempotent
    with DemoLoader(two_files, ["hand"], 4, 0, cache_bytes=0) as ld:
        next(iter(ld))
    assert set(threading.enumerate()) - before == set()
