"""Tests for mjx_visuomotor.data: Episode validation, round trip, crash safety, validation, loader."""

from __future__ import annotations

import fcntl
import inspect
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjx_visuomotor import data as D
from mjx_visuomotor.data import DatasetError, DemoLoader, Episode

REPO = Path(__file__).resolve().parents[1]
CAMERAS = ("external_0", "hand")
HW = (6, 8)
S = 7
ENV_ARGS = {"control_hz": 20, "substeps": 25, "episode_length": 5, "backend": "mjx", "model_hash": "abc123"}
CAMERA_CONFIGS = {"external_0": {"height": 6, "width": 8, "fovy": 45.0}, "hand": {"height": 6, "width": 8},
                  "external_1": {"height": 6, "width": 8}}


def make_episode(T=4, tag=0, demo=0, cameras=CAMERAS, hw=HW, state_dim=S, round=0, **kw) -> Episode:
    """Tiny episode whose ee_pos[t] = (tag, demo, t) and whose image pixels encode the same."""
    t = np.arange(T)
    ee = np.stack([np.full(T, tag), np.full(T, demo), t], axis=1).astype(np.float32)
    pix = (tag * 64 + demo * 8 + t).astype(np.uint8)
    images = {c: np.broadcast_to(pix[:, None, None, None] + i, (T, *hw, 3)).copy() for i, c in enumerate(cameras)}
    rng = np.random.default_rng([tag, demo])
    success = np.zeros(T, bool)
    success[-1:] = demo % 2 == 0
    fields = dict(
        images=images, ee_pos=ee, gripper=rng.random((T, 1), dtype=np.float32),
        actions=rng.random((T, 4), dtype=np.float32), executed_actions=rng.random((T, 4), dtype=np.float32),
        states=rng.random((T, state_dim)), success=success, lifted=t >= 1,
        object_config_id=demo, object_config={"object": "cube", "xy": [0.1 * demo, -0.2]}, round=round)
    fields.update(kw)
    return Episode(**fields)


def write(path, episodes, **kw):
    return D.write_dataset(path, episodes, ENV_ARGS, CAMERA_CONFIGS, **kw)


def stray_files(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if ".tmp-" in p.name)


@pytest.fixture
def valid_file(tmp_path):
    path = tmp_path / "demos.hdf5"
    write(path, [make_episode(T=3 + d, demo=d) for d in range(3)])
    return path


# --- Episode ------------------------------------------------------------------------------


def test_episode_properties_and_read_only():
    ep = make_episode(T=5)
    assert ep.num_samples == 5 and ep.cameras == CAMERAS and ep.state_dim == S
    assert ep.episode_success is True  # defaults to success[-1]
    assert make_episode(demo=1).episode_success is False
    with pytest.raises(ValueError):
        ep.actions[0, 0] = 1.0  # read-only view


@pytest.mark.parametrize("field, value, match", [
    ("actions", np.zeros((4, 4), np.float64), r"Episode\.actions: expected dtype float32, got float64"),
    ("actions", np.zeros((4, 3), np.float32), r"Episode\.actions: expected shape \(T, 4\) with T=4, got \(4, 3\)"),
    ("gripper", np.zeros((4,), np.float32), r"Episode\.gripper: expected shape \(T, 1\) with T=4, got \(4,\)"),
    ("success", np.zeros((3,), bool), r"Episode\.success: expected shape \(T,\) with T=4, got \(3,\)"),
    ("states", np.zeros((4, 3), np.float32), r"Episode\.states: expected dtype float64, got float32"),
    ("lifted", [True] * 4, r"Episode\.lifted: expected numpy array of dtype bool, got list"),
    ("images", {"hand": np.zeros((4, 6, 8), np.uint8)}, r"Episode\.images\['hand'\]: expected shape \(T, H, W, 3\)"),
    ("images", {"hand": np.zeros((4, 6, 8, 3), np.float32)}, r"Episode\.images\['hand'\]: expected dtype uint8"),
    ("images", {"a/b": np.zeros((4, 6, 8, 3), np.uint8)}, r"camera name"),
    ("object_config", {"x": object()}, r"Episode\.object_config: not JSON-serializable"),
    ("object_config_id", 1.5, r"Episode\.object_config_id: expected int"),
    ("round", -1, r"Episode\.round: expected int >= 0"),
])
def test_episode_validation_errors(field, value, match):
    with pytest.raises(DatasetError, match=match):
        make_episode(T=4, **{field: value})


def test_episode_zero_length_rejected():
    with pytest.raises(DatasetError, match=r"Episode\.ee_pos: expected shape \(T, 3\) with T >= 1, got \(0, 3\)"):
        make_episode(T=0)


# --- Round trip and writing ---------------------------------------------------------------


def test_round_trip(tmp_path):
    path = tmp_path / "rt.hdf5"
    episodes = [make_episode(T=3 + d, demo=d, round=0) for d in range(3)]
    assert write(path, iter(episodes), state_spec="mjSTATE_FULLPHYSICS") == 3
    with D.open_dataset(path) as f:
        data = f[D.DATA_GROUP]
        assert data.attrs[D.ATTR_SCHEMA_VERSION] == D.SCHEMA_VERSION
        assert json.loads(data.attrs[D.ATTR_ENV_ARGS]) == ENV_ARGS
        assert json.loads(data.attrs[D.ATTR_CAMERA_CONFIGS]) == CAMERA_CONFIGS
        assert data.attrs[D.ATTR_STATE_SPEC] == "mjSTATE_FULLPHYSICS"
        assert data.attrs[D.ATTR_TOTAL] == 3 + 4 + 5
        img = data["demo_2/obs/hand_image"]
        assert img.chunks == (1, *HW, 3) and img.compression == "gzip" and img.fletcher32
        for i, ep in enumerate(episodes):
            got = D.read_episode(f, i)
            g = data[D.demo_name(i)]
            assert g.attrs[D.ATTR_NUM_SAMPLES] == ep.num_samples
            assert got.cameras == ep.cameras
            for c in ep.cameras:
                np.testing.assert_array_equal(got.images[c], ep.images[c])
                assert got.images[c].dtype == np.uint8
            for name in D.FIELDS:
                np.testing.assert_array_equal(getattr(got, name), getattr(ep, name))
                assert getattr(got, name).dtype == getattr(ep, name).dtype
            assert (got.object_config_id, got.object_config, got.episode_success, got.round) == \
                   (ep.object_config_id, ep.object_config, ep.episode_success, ep.round)
    one = D.read_episode(path, 1, cameras=["hand"])  # by path, camera subset
    assert one.cameras == ("hand",)
    info = D.validate_dataset(path, deep=True)
    assert info.cameras == CAMERAS and info.image_shapes == {c: (*HW, 3) for c in CAMERAS}
    assert info.num_samples == (3, 4, 5) and info.state_dim == S and info.env_args == ENV_ARGS
    with pytest.raises(IndexError):
        D.read_episode(path, 3)


def test_write_lzf_and_empty(tmp_path):
    write(tmp_path / "lzf.hdf5", [make_episode()], compression="lzf")
    with h5py.File(tmp_path / "lzf.hdf5") as f:
        assert f["data/demo_0/obs/hand_image"].compression == "lzf"
    assert write(tmp_path / "empty.hdf5", []) == 0
    info = D.validate_dataset(tmp_path / "empty.hdf5")
    assert info.num_episodes == 0 and info.cameras == ()
    assert list(D.append_episodes(tmp_path / "empty.hdf5", [make_episode()])) == [0]


def test_write_is_atomic_and_clean(tmp_path):
    path = tmp_path / "a.hdf5"
    write(path, [make_episode()])
    assert stray_files(tmp_path) == []
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask
    with pytest.raises(FileExistsError):
        write(path, [make_episode()])

    def failing():
        yield make_episode(demo=5)
        raise RuntimeError("collector crashed")

    with pytest.raises(RuntimeError):
        write(path, failing(), overwrite=True)
    assert D.validate_dataset(path).num_episodes == 1  # old content intact
    assert D.read_episode(path, 0).object_config_id == 0
    with pytest.raises(RuntimeError):
        write(tmp_path / "new.hdf5", failing())
    assert not (tmp_path / "new.hdf5").exists()
    assert stray_files(tmp_path) == []


def test_write_rejects_inconsistent_episodes(tmp_path):
    with pytest.raises(DatasetError, match="camera set"):
        write(tmp_path / "x.hdf5", [make_episode(), make_episode(cameras=("hand",))])
    with pytest.raises(DatasetError, match="frame shape"):
        write(tmp_path / "x.hdf5", [make_episode(), make_episode(hw=(4, 4))])
    with pytest.raises(DatasetError, match="states width"):
        write(tmp_path / "x.hdf5", [make_episode(), make_episode(state_dim=S + 1)])
    with pytest.raises(DatasetError, match="'external_5' has no entry in camera_configs"):
        write(tmp_path / "x.hdf5", [make_episode(cameras=("external_5",))])
    with pytest.raises(DatasetError, match="height 4 but camera_configs says 6"):
        write(tmp_path / "x.hdf5", [make_episode(hw=(4, 8))])
    assert not (tmp_path / "x.hdf5").exists() and stray_files(tmp_path) == []


def test_append_rounds(valid_file):
    new = D.append_episodes(valid_file, [make_episode(tag=1, demo=d) for d in range(2)], round=1)
    assert new == range(3, 5)
    info = D.validate_dataset(valid_file, deep=True)
    assert info.rounds == (0, 0, 0, 1, 1) and info.total == 3 + 4 + 5 + 4 + 4
    np.testing.assert_array_equal(D.read_episode(valid_file, 4).ee_pos, make_episode(tag=1, demo=1).ee_pos)
    assert D.append_episodes(valid_file, [make_episode(round=2)]) == range(5, 6)  # episode's own round
    assert D.validate_dataset(valid_file).rounds[-1] == 2
    assert stray_files(valid_file.parent) == []


def test_append_failure_leaves_original(valid_file):
    before = valid_file.read_bytes()
    with pytest.raises(DatasetError, match="camera set"):  # second episode incompatible, after a partial write
        D.append_episodes(valid_file, [make_episode(), make_episode(cameras=("hand",))], round=1)
    assert valid_file.read_bytes() == before
    assert stray_files(valid_file.parent) == []
    with pytest.raises(FileNotFoundError):
        D.append_episodes(valid_file.parent / "missing.hdf5", [make_episode()])


def test_append_checks_camera_configs(valid_file):
    same = {**CAMERA_CONFIGS, "external_0": {**CAMERA_CONFIGS["external_0"], "fovy": 45.0 + 1e-12}}
    assert D.append_episodes(valid_file, [make_episode()], camera_configs=same) == range(3, 4)
    before = valid_file.read_bytes()
    cases = [({**CAMERA_CONFIGS, "external_0": {**CAMERA_CONFIGS["external_0"], "fovy": 60.0}},
              r"camera 'external_0' differs \(file vs given\): fovy: 45.0 vs 60.0"),
             ({**CAMERA_CONFIGS, "hand": {"height": 6, "width": 9}}, r"camera 'hand' differs .*width: 8 vs 9"),
             ({**CAMERA_CONFIGS, "external_2": {}}, r"camera 'external_2' is not in the file's camera_configs"),
             ({k: v for k, v in CAMERA_CONFIGS.items() if k != "external_1"},
              r"the file's camera 'external_1' is missing from camera_configs")]
    for given, match in cases:
        with pytest.raises(DatasetError, match=match) as e:
            D.append_episodes(valid_file, [make_episode()], camera_configs=given)
        assert str(valid_file) in str(e.value)
    assert valid_file.read_bytes() == before and stray_files(valid_file.parent) == []


# --- Crash safety: SIGKILL a writer mid-append --------------------------------------------

CHILD = r"""
import sys, time
import numpy as np
from mjx_visuomotor.data import Episode, append_episodes
path, mode, factory, CAMERAS, HW, S = sys.argv[1], sys.argv[2], sys.argv[3], ("external_0", "hand"), (6, 8), 7
exec(factory)  # the test module's make_episode, without importing pytest (saves ~0.6 s per child)
if mode == "block":  # yields two episodes into the temp copy, then hangs inside append_episodes
    def gen():
        yield make_episode(tag=1, demo=0)
        yield make_episode(tag=1, demo=1)
        print("MID", flush=True)
        time.sleep(60)
    append_episodes(path, gen(), round=1)
else:  # appends 4 episodes per call forever; a generator, so nearly all time is spent inside append
    k = 0
    while True:
        append_episodes(path, (make_episode(tag=1, demo=k + j) for j in range(4)), round=1)
        k += 4
        print("DONE", k, flush=True)
"""


def spawn_child(path: Path, mode: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), JAX_PLATFORMS="cpu")
    assert (CAMERAS, HW, S) == (("external_0", "hand"), (6, 8), 7)  # as hard-coded in CHILD
    factory = inspect.getsource(make_episode)
    return subprocess.Popen([sys.executable, "-c", CHILD, str(path), mode, factory],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)


def kill(proc: subprocess.Popen) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    proc.stderr.close()


def test_sigkill_mid_append_keeps_original(valid_file):
    before = valid_file.read_bytes()
    proc = spawn_child(valid_file, "block")
    try:
        line = proc.stdout.readline()
        assert line.strip() == "MID", proc.stderr.read()
        assert len(stray_files(valid_file.parent)) == 1  # the half-written copy
        with open(valid_file.parent / f".{valid_file.name}.lock") as fh:  # the child holds the writer lock
            with pytest.raises(BlockingIOError):
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert D.validate_dataset(valid_file).num_episodes == 3  # readers unaffected meanwhile
    finally:
        kill(proc)
    assert valid_file.read_bytes() == before
    assert D.validate_dataset(valid_file, deep=True).num_episodes == 3
    assert len(stray_files(valid_file.parent)) == 1  # left by the dead writer; readers never look at it
    assert D.append_episodes(valid_file, [make_episode(tag=2)], round=1) == range(3, 4)
    assert stray_files(valid_file.parent) == []  # the next writer cleaned it up


@pytest.mark.parametrize("delay", [0.0, 0.05])
def test_sigkill_random_point_never_partial(valid_file, delay):
    proc = spawn_child(valid_file, "loop")
    try:
        line = proc.stdout.readline()  # at least one append completed
        assert line.startswith("DONE"), proc.stderr.read()
        time.sleep(delay)
    finally:
        kill(proc)
    info = D.validate_dataset(valid_file, deep=True)
    n_new = info.num_episodes - 3
    assert n_new >= 4 and n_new % 4 == 0  # old demos + whole appends only, never a partial one
    assert info.rounds == (0,) * 3 + (1,) * n_new
    for k in range(n_new):
        np.testing.assert_array_equal(D.read_episode(valid_file, 3 + k).ee_pos, make_episode(tag=1, demo=k).ee_pos)
    D.append_episodes(valid_file, [make_episode(tag=2)])
    assert stray_files(valid_file.parent) == []


# --- Validation failures ------------------------------------------------------------------


def test_truncated_file(valid_file):
    size = valid_file.stat().st_size
    with open(valid_file, "r+b") as fh:
        fh.truncate(size // 2)
    with pytest.raises(DatasetError, match="truncated") as e:
        D.validate_dataset(valid_file)
    assert str(valid_file) in str(e.value)
    with pytest.raises(DatasetError, match="truncated"):
        D.open_dataset(valid_file)


def test_not_hdf5(tmp_path):
    for name, content in [("garbage.hdf5", np.random.default_rng(0).bytes(4096)), ("empty.hdf5", b""),
                          ("stub.hdf5", b"\x89HDF")]:
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(DatasetError, match="not an HDF5 file") as e:
            D.validate_dataset(path)
        assert str(path) in str(e.value)
    with pytest.raises(FileNotFoundError):
        D.validate_dataset(tmp_path / "nope.hdf5")


def _replace(f, key, value):
    del f[key]
    f[key] = value


MUTATIONS = {
    "wrong schema version": (lambda f: f["data"].attrs.modify("schema_version", 2), r"unsupported schema_version 2"),
    "missing attribute": (lambda f: f["data"].attrs.__delitem__("env_args"), r"data: missing attribute 'env_args'"),
    "bad json": (lambda f: f["data"].attrs.modify("camera_configs", "{oops"), r"'camera_configs' is not valid JSON"),
    "missing group": (lambda f: f.move("data", "other"), r"missing group 'data'"),
    "missing dataset": (lambda f: f.__delitem__("data/demo_1/lifted"), r"data/demo_1/lifted: missing dataset"),
    "missing obs dataset": (lambda f: f.__delitem__("data/demo_0/obs/ee_pos"), r"data/demo_0/obs/ee_pos: missing dataset"),
    "wrong dtype": (lambda f: _replace(f, "data/demo_2/actions", np.zeros((5, 4), np.float64)),
                    r"data/demo_2/actions: expected dtype float32, got float64"),
    "wrong image dtype": (lambda f: _replace(f, "data/demo_0/obs/hand_image", np.zeros((3, *HW, 3), np.float32)),
                          r"demo_0/obs/hand_image: expected dtype uint8, got float32"),
    "wrong trailing shape": (lambda f: _replace(f, "data/demo_1/actions", np.zeros((4, 3), np.float32)),
                             r"data/demo_1/actions: expected shape \(T, 4\), got \(4, 3\)"),
    "mismatched lengths": (lambda f: _replace(f, "data/demo_1/obs/gripper", np.zeros((3, 1), np.float32)),
                           r"data/demo_1/obs/gripper: length 3 does not match num_samples=4"),
    "mismatched image length": (lambda f: _replace(f, "data/demo_1/obs/hand_image", np.zeros((2, *HW, 3), np.uint8)),
                                r"demo_1/obs/hand_image: length 2 does not match num_samples=4"),
    "mismatched camera set": (lambda f: f.__delitem__("data/demo_1/obs/hand_image"),
                              r"data/demo_1/obs: camera set \['external_0'\] differs from demo_0's \['external_0', 'hand'\]"),
    "mismatched state width": (lambda f: _replace(f, "data/demo_2/states", np.zeros((5, S + 1))), r"width 8 differs"),
    "non-contiguous demos": (lambda f: f.move("data/demo_1", "data/demo_7"), r"not contiguous from 0: missing demo_1"),
    "stray member": (lambda f: f.create_group("data/extra"), r"data/extra: unexpected member"),
    "camera config missing": (lambda f: f["data"].attrs.modify("camera_configs", json.dumps({"hand": {}})),
                              r"camera 'external_0' has no entry in camera_configs"),
    "total mismatch": (lambda f: f["data"].attrs.modify("total", 99), r"'total' is 99 but demos hold 12"),
    "bad success attr": (lambda f: f["data/demo_0"].attrs.__setitem__("success", 1), r"attribute 'success' must be bool"),
    "wrong rewards dtype": (lambda f: _replace(f, "data/demo_1/rewards", np.zeros(4, np.float32)),
                            r"data/demo_1/rewards: expected dtype float64, got float32"),
    "mismatched dones length": (lambda f: _replace(f, "data/demo_2/dones", np.zeros(3, np.int64)),
                                r"data/demo_2/dones: length 3 does not match num_samples=5"),
    "mask names no demo": (lambda f: _replace(f, "mask/valid", np.array([b"demo_1", b"demo_9"])),
                           r"mask/valid: names \['demo_9'\], not demos of this file \(demo_0 .. demo_2\)"),
    "mask not names": (lambda f: _replace(f, "mask/train", np.arange(3)), r"mask/train: expected a 1-D dataset of demo"),
}


@pytest.mark.parametrize("case", list(MUTATIONS))
def test_validation_failures(valid_file, case):
    mutate, match = MUTATIONS[case]
    with h5py.File(valid_file, "r+") as f:
        mutate(f)
    with pytest.raises(DatasetError, match=match) as e:
        D.validate_dataset(valid_file)
    assert str(e.value).startswith(f"{valid_file}: ")
    with pytest.raises(DatasetError):
        D.append_episodes(valid_file, [make_episode()])  # never appends to an invalid file


def test_robomimic_mask_group_tolerated(valid_file):
    with h5py.File(valid_file, "r+") as f:
        f["data/mask/train"] = np.array([b"demo_0", b"demo_1"])
    assert D.validate_dataset(valid_file).num_episodes == 3


# --- robomimic's fields ---------------------------------------------------------------------


def _names(ds) -> list[str]:
    return [b.decode() for b in ds[()]]


def test_writers_add_robomimics_rewards_dones_and_masks(valid_file):
    """rewards = success (r(s')), dones = the last step, mask/train + mask/valid at the file's root (robomimic's
    place); ENV_ARGS here lack robomimic's env keys, which `conventions` names."""
    with h5py.File(valid_file, "r") as f:
        for i, T in enumerate((3, 4, 5)):
            g = f[f"data/demo_{i}"]
            assert g["rewards"].dtype == np.float64 and g["dones"].dtype == np.int64 and g["rewards"].fletcher32
            np.testing.assert_array_equal(g["rewards"][()], g["success"][()].astype(float))
            assert g["dones"][()].tolist() == [0] * (T - 1) + [1]
        assert _names(f["mask/train"]) == ["demo_0", "demo_2"] and _names(f["mask/valid"]) == ["demo_1"]
    assert D.conventions(valid_file)["robomimic"] == {
        "meets": False, "missing": ["env_args.env_name", "env_args.type", "env_args.env_kwargs"]}
    D.validate_dataset(valid_file, deep=True)


@pytest.mark.parametrize("n,valid", [(0, []), (1, []), (2, [1]), (3, [1]), (14, [7]), (15, [3, 11]),
                                     (20, [5, 15]), (25, [4, 12, 20])])
def test_the_train_valid_split_is_a_fixed_tenth_evenly_spaced(n, valid):
    masks = D.split_masks(n)
    assert masks["valid"] == [D.demo_name(i) for i in valid]
    assert masks["train"] == [D.demo_name(i) for i in range(n) if i not in valid]


def strip_robomimic_fields(path) -> None:
    """What a file written before robomimic's fields were added holds: no rewards, dones, masks or env keys."""
    with h5py.File(path, "r+") as f:
        for name in f["data"]:
            for key in ("rewards", "dones"):
                del f["data"][name][key]
        del f["mask"]
        env = {k: v for k, v in json.loads(f["data"].attrs["env_args"]).items()
               if k not in ("env_name", "type", "env_kwargs")}
        f["data"].attrs["env_args"] = json.dumps(env)


def test_an_older_file_still_validates_and_loads_and_appending_adds_the_derived_fields(valid_file, tmp_path):
    before = [D.read_episode(valid_file, i) for i in range(3)]
    strip_robomimic_fields(valid_file)
    info = D.validate_dataset(valid_file, deep=True)
    assert info.num_episodes == 3 and info.total == 12
    assert all(_episodes_equal(D.read_episode(valid_file, i), before[i]) for i in range(3))
    with DemoLoader(valid_file, CAMERAS, batch_size=4, seed=0, prefetch=0, as_numpy=True) as loader:
        assert len(next(iter(loader))["actions"]) == 4
    assert D.conventions(valid_file)["robomimic"]["missing"] == [
        "rewards", "dones", "env_args.env_name", "env_args.type", "env_args.env_kwargs", "mask/train", "mask/valid"]
    D.append_episodes(valid_file, [make_episode(T=2, demo=3)])
    with h5py.File(valid_file, "r") as f:
        for i in range(4):
            g = f[f"data/demo_{i}"]
            np.testing.assert_array_equal(g["rewards"][()], g["success"][()].astype(float))
            assert g["dones"][()].tolist() == [0] * (len(g["success"]) - 1) + [1]
        assert _names(f["mask/train"]) == ["demo_0", "demo_1", "demo_3"] and _names(f["mask/valid"]) == ["demo_2"]
    assert D.conventions(valid_file)["robomimic"]["missing"] == ["env_args.env_name", "env_args.type",
                                                                 "env_args.env_kwargs"]
    D.validate_dataset(valid_file, deep=True)


def test_appending_keeps_other_filter_keys(valid_file):
    with h5py.File(valid_file, "r+") as f:
        f["mask/successes"] = np.array([b"demo_0", b"demo_2"])
    D.append_episodes(valid_file, [make_episode(demo=3)])
    with h5py.File(valid_file, "r") as f:
        assert _names(f["mask/successes"]) == ["demo_0", "demo_2"] and _names(f["mask/valid"]) == ["demo_2"]


def test_deep_validation_detects_bit_flip(valid_file):
    with h5py.File(valid_file, "r") as f:
        chunk = f["data/demo_1/obs/hand_image"].id.get_chunk_info(2)
    with open(valid_file, "r+b") as fh:
        fh.seek(chunk.byte_offset + 1)
        b = fh.read(1)
        fh.seek(chunk.byte_offset + 1)
        fh.write(bytes([b[0] ^ 0xFF]))
    D.validate_dataset(valid_file)  # metadata is fine
    with pytest.raises(DatasetError, match=r"demo_1/obs/hand_image: unreadable data"):
        D.validate_dataset(valid_file, deep=True)


# --- Summary ------------------------------------------------------------------------------


def test_dataset_summary(valid_file):
    D.append_episodes(valid_file, [make_episode(tag=1, demo=1)], round=1)
    s = D.dataset_summary(valid_file)
    assert s["episodes"] == 4 and s["samples"] == 16
    assert s["success_rate"] == pytest.approx(0.5)  # demos 0 and 2 succeed
    assert s["episodes_per_round"] == {0: 3, 1: 1}
    assert s["success_rate_per_round"] == {0: pytest.approx(2 / 3), 1: 0.0}
    assert s["image_cameras"] == ["external_0", "hand"]
    assert s["cameras"] == {  # every configured camera, with or without images
        "external_0": {"config": CAMERA_CONFIGS["external_0"], "height": 6, "width": 8, "frames": 16},
        "external_1": {"config": CAMERA_CONFIGS["external_1"], "height": None, "width": None, "frames": 0},
        "hand": {"config": CAMERA_CONFIGS["hand"], "height": 6, "width": 8, "frames": 16}}
    assert s["env_args"] == ENV_ARGS and s["state_spec"] == D.DEFAULT_STATE_SPEC and s["state_dim"] == S
    assert s["bytes_on_disk"] == valid_file.stat().st_size
    assert s["conventions"] == D.conventions(valid_file) and s["conventions"]["robomimic"]["meets"] is False
    json.dumps(s)  # CLI-printable


# --- Loader -------------------------------------------------------------------------------


@pytest.fixture
def two_files(tmp_path):
    a, b = tmp_path / "expert.hdf5", tmp_path / "dagger1.hdf5"
    write(a, [make_episode(T=3 + d, tag=0, demo=d) for d in range(3)])  # 12 samples
    write(b, [make_episode(T=2 + d, tag=1, demo=d, round=1) for d in range(2)])  # 5 samples
    return [a, b]


def all_keys(two_files_rounds=(0, 1)):
    keys = []
    if 0 in two_files_rounds:
        keys += [(0, d, t) for d in range(3) for t in range(3 + d)]
    if 1 in two_files_rounds:
        keys += [(1, d, t) for d in range(2) for t in range(2 + d)]
    return keys


def check_batch(batch, cameras=CAMERAS):
    """Images and ee_pos must describe the same (tag, demo, t) sample; return those keys."""
    import jax  # not at module level: the crash-test child imports this module and needs no JAX

    ee = np.asarray(batch["ee_pos"])
    assert isinstance(batch["ee_pos"], jax.Array) and batch["ee_pos"].dtype == np.float32
    assert list(batch["images"]) == list(cameras)
    assert batch["gripper"].shape == (len(ee), 1) and batch["actions"].shape == (len(ee), 4)
    keys = [tuple(int(v) for v in row) for row in ee]
    for c in cameras:
        i = CAMERAS.index(c)  # make_episode offsets pixels by camera position
        img = np.asarray(batch["images"][c])
        assert img.dtype == np.uint8 and img.shape == (len(ee), *HW, 3)
        expected = np.array([(tag * 64 + d * 8 + t + i) % 256 for tag, d, t in keys], np.uint8)
        np.testing.assert_array_equal(img[:, 0, 0, 0], expected)
        assert (img == expected[:, None, None, None]).all()
    return keys


@pytest.mark.parametrize("cache_bytes", [0, None, 2**20])
def test_loader_epoch_covers_every_sample_once(two_files, cache_bytes):
    with DemoLoader(two_files, CAMERAS, batch_size=4, seed=0, cache_bytes=cache_bytes) as loader:
        assert loader.cached == (cache_bytes != 0)  # None: half of MemAvailable, plenty for 17 tiny frames
        assert loader.num_samples == 17 and len(loader) == 5
        batches = list(loader.epoch(0))
        assert [len(b["ee_pos"]) for b in batches] == [4, 4, 4, 4, 1]
        keys = [k for b in batches for k in check_batch(b)]
        assert sorted(keys) == sorted(all_keys()) and len(keys) == 17
        # labels are the expert actions of those samples
        b0 = batches[0]
        for row, (tag, d, t) in zip(np.asarray(b0["actions"]), keys[:4]):
            np.testing.assert_array_equal(row, make_episode(T=(3 if tag == 0 else 2) + d, tag=tag, demo=d).actions[t])


def test_loader_determinism_and_epochs(two_files):
    def keys_of(loader, k):
        return [k_ for b in loader.epoch(k) for k_ in check_batch(b)]

    a = DemoLoader(two_files, CAMERAS, batch_size=5, seed=7, cache_bytes=0)
    b = DemoLoader(two_files, CAMERAS, batch_size=5, seed=7)
    c = DemoLoader(two_files, CAMERAS, batch_size=5, seed=8, cache_bytes=0)
    assert keys_of(a, 0) == keys_of(b, 0)  # same seed, cached or not -> same order
    assert keys_of(a, 0) != keys_of(a, 1)  # different epochs differ
    assert keys_of(a, 0) != keys_of(c, 0)  # different seeds differ
    np.testing.assert_array_equal(np.concatenate(a.batch_indices(3)), a.epoch_order(3))
    assert a.sample_key(int(a.epoch_order(0)[0]))[0] in {str(p) for p in two_files}
    it0, it1 = [k for bt in a for k in check_batch(bt)], [k for bt in a for k in check_batch(bt)]
    assert it0 == keys_of(a, 0) and it1 == keys_of(a, 1)  # iterating runs epochs 0, 1, ...
    for loader in (a, b, c):
        loader.close()


def test_loader_drop_last_rounds_and_cameras(two_files):
    with DemoLoader(two_files, ["hand"], batch_size=4, seed=1, drop_last=True, cache_bytes=0) as loader:
        batches = list(loader.epoch(2))
        assert len(loader) == len(batches) == 4 and all(len(b["ee_pos"]) == 4 for b in batches)
        assert list(batches[0]["images"]) == ["hand"]
        keys = [k for b in batches for k in check_batch(b, cameras=["hand"])]
        assert len(set(keys)) == 16 and set(keys) < set(all_keys())
    with DemoLoader(two_files, CAMERAS, batch_size=3, seed=1, rounds=[1]) as loader:
        keys = [k for b in loader.epoch(0) for k in check_batch(b)]
        assert sorted(keys) == all_keys((1,))
    with DemoLoader(two_files, CAMERAS, batch_size=17, seed=1, cache_bytes=0) as loader:  # runs of frames
        (batch,) = list(loader.epoch(0))
        assert sorted(check_batch(batch)) == all_keys()
    with DemoLoader(str(two_files[0]), [], batch_size=64, seed=0) as loader:  # low-dim only, one path
        (batch,) = list(loader.epoch(0))
        assert batch["images"] == {} and batch["ee_pos"].shape == (12, 3)
    with pytest.raises(DatasetError, match="no images for camera 'external_3'"):
        DemoLoader(two_files, ["external_3"], batch_size=4, seed=0)
    with pytest.raises(ValueError, match="no samples"):
        DemoLoader(two_files, CAMERAS, batch_size=4, seed=0, rounds=[5])


# --- Property: a damaged file is refused with a DatasetError, never another exception --------------------------
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.one_of(st.none(), st.floats(0.0, 0.999)),
       flips=st.lists(st.tuples(st.floats(0.0, 0.999), st.integers(1, 255)), max_size=8))
def test_a_damaged_file_reads_or_fails_with_a_dataset_error(valid_file, tmp_path, cut, flips):
    path = tmp_path / f"damaged-{abs(hash((cut, tuple(flips))))}.hdf5"
    raw = bytearray(valid_file.read_bytes())
    for where, xor in flips:
        raw[int(where * len(raw))] ^= xor
    if cut is not None:
        raw = raw[: int(cut * len(raw))]
    path.write_bytes(bytes(raw))
    try:
        info = D.validate_dataset(path, deep=True)
        episodes = [D.read_episode(path, i) for i in range(info.num_episodes)]
    except DatasetError as e:
        assert str(path) in str(e)
        return
    # it loaded: then the damage missed everything a reader sees (free space, padding); what loads is the original
    original = [D.read_episode(valid_file, i) for i in range(D.validate_dataset(valid_file).num_episodes)]
    assert len(episodes) == len(original)
    for got, want in zip(episodes, original):
        assert _episodes_equal(got, want), "a damaged file loaded with different contents"


def _episodes_equal(a, b) -> bool:
    import dataclasses as dc

    return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dc.fields(a))


def _same(x, y) -> bool:
    """Equal values, arrays compared element-wise (NaNs equal), mappings key by key."""
    from collections.abc import Mapping

    if isinstance(x, Mapping) or isinstance(y, Mapping):
        return isinstance(x, Mapping) and isinstance(y, Mapping) and x.keys() == y.keys() and all(
            _same(x[k], y[k]) for k in x)
    if isinstance(x, (np.ndarray, list, tuple)) or isinstance(y, (np.ndarray, list, tuple)):
        x, y = np.asarray(x), np.asarray(y)
        return x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
    return x == y


def test_files_in_the_older_hdf5_format_still_validate_and_load(tmp_path, monkeypatch):
    """New files use HDF5's 1.10 format (checksummed metadata); files written before, in the earliest format,
    read back the same."""
    from mjx_visuomotor.data import write as writem

    episodes = [make_episode(T=3 + d, demo=d) for d in range(2)]
    new, old = tmp_path / "new.hdf5", tmp_path / "old.hdf5"
    write(new, episodes)
    monkeypatch.setattr(writem, "LIBVER", "earliest")
    write(old, episodes)
    import h5py

    with h5py.File(new, "r") as f, h5py.File(old, "r") as g:  # superblock version 3: the 1.10 format; 0: earliest
        assert f.id.get_create_plist().get_version()[0] == 3 and g.id.get_create_plist().get_version()[0] == 0
    for path in (new, old):
        D.validate_dataset(path, deep=True)
    for i in range(2):
        assert _episodes_equal(D.read_episode(new, i), D.read_episode(old, i))
