"""Tests for DemoLoader's camera identity, resolution, fast decoding, RAM cache and background prefetch."""

from __future__ import annotations

import threading
import time

import h5py
import numpy as np
import pytest

from mjx_visuomotor import cameras, data as D
from mjx_visuomotor.data import DatasetError, DemoLoader, Episode
from mjx_visuomotor.data import decode, loader as loader_mod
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
    return [t for t in threading.enumerate() if t.name.startswith(("DemoLoader", "prefetch", "frame-decode"))]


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


# --- Fast decoding ------------------------------------------------------------------------


def _dataset_low_level(f, name, data, filters):
    """A one-frame-per-chunk dataset with filters added in the given order (h5py's keyword API fixes the order)."""
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_chunk((1, *data.shape[1:]))
    for flt in filters:
        {"deflate": lambda: dcpl.set_deflate(4), "fletcher32": dcpl.set_fletcher32, "shuffle": dcpl.set_shuffle}[flt]()
    space = h5py.h5s.create_simple(data.shape)
    dsid = h5py.h5d.create(f.id, name.encode(), h5py.h5t.NATIVE_UINT8, space, dcpl=dcpl)
    ds = h5py.Dataset(dsid)
    ds[...] = data
    return ds


def frames(T=9, hw=(5, 7), seed=0):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 8, (T, *hw, 3), dtype=np.uint8)  # compressible
    x[0] = 0  # all-zero chunk: fletcher32 sums stay 0
    x[1] = 255  # words 0xFFFF: sums are multiples of 65535, which HDF5 writes as 65535
    return x


@pytest.mark.parametrize("filters, fast", [
    (["deflate", "fletcher32"], True),  # what write.py makes
    (["fletcher32", "deflate"], True),
    (["deflate"], True),
    (["fletcher32"], True),
    ([], True),
    (["shuffle", "deflate"], False),
])
def test_fast_decode_equals_h5py(tmp_path, filters, fast):
    x = frames()  # 5 * 7 * 3 = 105 bytes: odd length exercises fletcher32's last byte
    with h5py.File(tmp_path / "f.hdf5", "w") as f:
        _dataset_low_level(f, "x", x, filters)
    with h5py.File(tmp_path / "f.hdf5", "r") as f:
        ds = f["x"]
        plan = decode.frame_plan(ds)
        assert (plan is not None) == fast
        ts = np.array([0, 1, 1, 2, 5, 6, 7, 8])
        for threads in (1, 3):
            reader = decode.FrameReader(threads)
            out = np.zeros((len(ts), *x.shape[1:]), np.uint8)
            reader.read([(ds, plan, ts, out, np.arange(len(ts))[::-1])])
            reader.close()
            np.testing.assert_array_equal(out[::-1], ds[()][ts])
            np.testing.assert_array_equal(out[::-1], x[ts])


def test_fletcher32_matches_hdf5(tmp_path):
    with h5py.File(tmp_path / "f.hdf5", "w") as f:
        for hw in [(5, 7), (4, 4)]:  # odd and even chunk lengths
            f.create_dataset(f"x{hw[0]}", data=frames(hw=hw), chunks=(1, *hw, 3), fletcher32=True)
    with h5py.File(tmp_path / "f.hdf5", "r") as f:
        for name in ("x5", "x4"):
            for t in range(9):
                _, raw = f[name].id.read_direct_chunk((t, 0, 0, 0))
                assert int.from_bytes(raw[-4:], "little") == decode.fletcher32(raw[:-4]), (name, t)
    assert decode.fletcher32(b"") == 0 and decode.fletcher32(b"\xff\xff") == 0xFFFFFFFF


def test_unwritten_chunk_reads_fill_value(tmp_path):
    with h5py.File(tmp_path / "f.hdf5", "w") as f:
        ds = f.create_dataset("x", (4, 3, 3, 3), np.uint8, chunks=(1, 3, 3, 3), compression="gzip", fletcher32=True,
                              fillvalue=7)
        ds[2] = 1
    with h5py.File(tmp_path / "f.hdf5", "r") as f:
        out = np.zeros((4, 3, 3, 3), np.uint8)
        reader = decode.FrameReader(2)
        reader.read([(f["x"], decode.frame_plan(f["x"]), np.arange(4), out, np.arange(4))])
        reader.close()
        np.testing.assert_array_equal(out[:, 0, 0, 0], [7, 7, 1, 7])


def test_lzf_and_contiguous_fall_back(tmp_path):
    with h5py.File(tmp_path / "f.hdf5", "w") as f:
        f.create_dataset("lzf", data=frames(), chunks=(1, 5, 7, 3), compression="lzf")
        f.create_dataset("contiguous", data=frames())
        f.create_dataset("two_frames", data=frames(), chunks=(2, 5, 7, 3), compression="gzip")
    with h5py.File(tmp_path / "f.hdf5", "r") as f:
        assert all(decode.frame_plan(f[k]) is None for k in f)


def test_corrupt_chunk_raises_in_fast_path(tmp_path):
    path = write(tmp_path / "a.hdf5", {"hand": HAND})
    with h5py.File(path, "r") as f:
        ds = f["data/demo_1/obs/hand_image"]
        chunk = ds.id.get_chunk_info(2)
        assert decode.frame_plan(ds).filters == (decode.FILTER_DEFLATE, decode.FILTER_FLETCHER32)
    with open(path, "r+b") as fh:
        fh.seek(chunk.byte_offset + 3)
        b = fh.read(1)
        fh.seek(chunk.byte_offset + 3)
        fh.write(bytes([b[0] ^ 0x10]))
    for fast in (True, False):
        with DemoLoader(path, ["hand"], 15, 0, cache_bytes=0, fast_decode=fast, prefetch=2) as ld:
            match = "fletcher32 checksum mismatch" if fast else "unreadable data"
            with pytest.raises(DatasetError, match=match):  # raised in the prefetch thread, re-raised here
                list(ld.epoch(0))
            assert not any(t.name.startswith("DemoLoader") for t in loader_threads())


# --- Same batches whatever the settings; the cache ----------------------------------------


@pytest.fixture
def two_files(tmp_path):
    a = write(tmp_path / "a.hdf5", {"external_0": EXT_A, "hand": HAND}, n=4, T=7)
    b = write(tmp_path / "b.hdf5", {"external_0": EXT_A, "hand": HAND}, tag=1, n=3, T=6, compression="lzf")
    return [a, b]


SETTINGS = [dict(cache_bytes=0, prefetch=0, fast_decode=False),  # the per-frame h5py path: reference
            dict(cache_bytes=0, prefetch=0, fast_decode=True, decode_threads=1),
            dict(cache_bytes=0, prefetch=3, fast_decode=True, decode_threads=3),
            dict(cache_bytes=None, prefetch=0),
            dict(cache_bytes=None, prefetch=1, fast_decode=False),
            dict(cache_bytes=2**30, prefetch=2, decode_threads=2)]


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


def test_prefetch_close_is_prompt():
    def slow(i):
        time.sleep(0.02)
        return i

    def forever():
        i = 0
        while True:
            yield i
            i += 1

    with Prefetcher(slow, forever(), depth=4) as p:
        assert [next(p) for _ in range(3)] == [0, 1, 2]
        t = time.perf_counter()
    assert time.perf_counter() - t < 1.0 and not p.alive


def test_prefetch_dropped_unclosed_stops():
    p = Prefetcher(lambda i: i, range(10**9), depth=2, name="prefetch-dropped")
    next(p)
    thread = p._thread
    del p  # the thread holds no reference to the prefetcher; its finalizer stops the thread
    thread.join(timeout=2)
    assert not thread.is_alive()


def test_loader_break_and_close_stop_threads(two_files):
    before = set(threading.enumerate())
    ld = DemoLoader(two_files, ["external_0", "hand"], 4, 0, cache_bytes=0, prefetch=3, decode_threads=2)
    for i, _ in enumerate(ld.epoch(0)):  # break out: the epoch generator is dropped, its thread stopped
        if i == 1:
            break
    assert not [t for t in loader_threads() if t.name.startswith("DemoLoader")]
    it = iter(ld)
    next(it)
    assert any(t.name.startswith("DemoLoader") for t in loader_threads())  # a live, half-consumed epoch
    ld.close()
    assert set(threading.enumerate()) - before == set()  # prefetch and decoder threads all gone
    with pytest.raises(StopIteration):
        next(it)
    ld.close()  # idempotent
    with DemoLoader(two_files, ["hand"], 4, 0, cache_bytes=0, decode_threads=3) as ld:
        next(iter(ld))
    assert set(threading.enumerate()) - before == set()
