"""Datasets the ecosystem reads: robomimic's fields in a collected file (checked with h5py alone, as CI does), older
files without them, `mjxv info` naming which conventions a file meets, and `mjxv export --format lerobot`.

Two tests run the other libraries' own readers, robomimic's `SequenceDataset` and LeRobot's `LeRobotDataset`; they
need the optional extras and are skipped, with that reason, without them:

    uv run --extra test --extra robomimic --extra lerobot pytest tests/test_ecosystem.py -n 0
"""

import json
import shutil
import sys

import h5py
import numpy as np
import pytest

from mjx_visuomotor import cli, data
from mjx_visuomotor.sim import env as envm

CAM = "50,30,0.9,50"
EXTRA = "optional extra, not installed: uv run --extra test --extra {0} pytest tests/test_ecosystem.py -n 0"


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """Two canonical expert episodes (80 steps) from one external camera and the hand camera, 48 px, collected
    through the command line."""
    path = tmp_path_factory.mktemp("ecosystem") / "demos.hdf5"
    assert cli.main(["collect", "--canonical", "--episodes", "2", "--camera", CAM, "--size", "48", "--workers", "1",
                     "--backend", "mujoco", "--out", str(path)]) == 0
    return path


@pytest.fixture
def run(capsys, monkeypatch):
    """`mjxv ARGS` in this process: (returncode, stdout, stderr)."""

    def call(*args):
        rc = cli.main([str(a) for a in args])
        out, err = capsys.readouterr()
        return rc, out, err

    return call


def names(ds) -> list[str]:
    return [b.decode() for b in ds[()]]


# ---- robomimic's fields, with h5py alone ----------------------------------------------------------------------
def test_a_collected_file_carries_what_robomimic_reads(collected):
    with h5py.File(collected, "r") as f:
        demos = f["data"]
        env = json.loads(demos.attrs["env_args"])
        assert env["env_name"] == envm.ENV_NAME and env["type"] == data.ROBOMIMIC_ENV_TYPE == 0
        # env_kwargs rebuild the env that ran (through JSON, as a reader gets them)
        assert envm.EnvConfig.from_kwargs(env["env_kwargs"]) == envm.EnvConfig(backend="mujoco")
        assert sorted(demos) == ["demo_0", "demo_1"]
        total = 0
        for name in ("demo_0", "demo_1"):
            g = demos[name]
            T = int(g.attrs["num_samples"])
            total += T
            rewards, dones, success = g["rewards"][()], g["dones"][()], g["success"][()]
            assert rewards.dtype == np.float64 and rewards.shape == (T,) == dones.shape
            np.testing.assert_array_equal(rewards, success.astype(np.float64))  # sparse r(s'): 1.0 once solved
            assert rewards[-1] == 1.0 and rewards[0] == 0.0  # the expert succeeds, not from the start
            assert dones.dtype == np.int64 and dones.tolist() == [0] * (T - 1) + [1]
        assert demos.attrs["total"] == total == 160
        assert names(f["mask/train"]) == ["demo_0"] and names(f["mask/valid"]) == ["demo_1"]
    assert data.conventions(collected) == {"robomimic": {"meets": True, "missing": []}}


def test_info_says_which_conventions_a_file_meets(collected, tmp_path, run):
    rc, out, err = run("info", collected)
    assert rc == 0, err
    assert "robomimic     yes: rewards, dones, env_args, mask/train, mask/valid" in out
    old = tmp_path / "old.hdf5"
    shutil.copy(collected, old)
    with h5py.File(old, "r+") as f:  # as written before these fields: no rewards, dones, masks or env keys
        for name in f["data"]:
            del f["data"][name]["rewards"], f["data"][name]["dones"]
        del f["mask"]
        env = json.loads(f["data"].attrs["env_args"])
        f["data"].attrs["env_args"] = json.dumps({k: v for k, v in env.items() if k not in data.ROBOMIMIC_ENV_KEYS})
    data.validate_dataset(old, deep=True)  # older files still validate and load
    np.testing.assert_array_equal(data.read_episode(old, 1).images["hand"], data.read_episode(collected, 1).images["hand"])
    rc, out, err = run("info", old)
    assert rc == 0, err
    assert ("robomimic     no (missing rewards, dones, env_args.env_name, env_args.type, env_args.env_kwargs, "
            "mask/train, mask/valid)") in out
    rc, out, _ = run("info", old, "--json")
    assert json.loads(out)["conventions"]["robomimic"]["meets"] is False


# ---- mjxv export: refusals before any work ----------------------------------------------------------------------
EXPORT_USAGE_ERRORS = [
    (["--out", "lr.hdf5"], "--out lr.hdf5: the export is a folder, not an HDF5 file"),
    (["--out", "lr", "--repo-id", "no slash"], "--repo-id 'no slash' must be NAMESPACE/NAME"),
    (["--out", "lr", "--repo-id", "a/b/c"], "--repo-id 'a/b/c' must be NAMESPACE/NAME"),
    (["--out", "my lr"], "--out my lr: its name makes no repo id ('local/my lr'); give --repo-id"),
]


@pytest.mark.parametrize("argv,message", EXPORT_USAGE_ERRORS, ids=[m for _, m in EXPORT_USAGE_ERRORS])
def test_export_flags_are_refused_without_importing_jax(tmp_path, argv, message):
    import subprocess

    argv = ["export", "missing.hdf5", "--format", "lerobot", *argv]
    code = (f"import sys; from mjx_visuomotor import cli; rc = cli.main({argv!r}); "
            "print(rc, 'jax' in sys.modules, file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.stderr.split()[-2:] == ["2", "False"], out.stderr
    assert f"mjxv export: error: {message}" in out.stderr and "Traceback" not in out.stderr
    assert list(tmp_path.iterdir()) == []


def test_export_refuses_bad_inputs_and_outputs_naming_them(collected, tmp_path, run, monkeypatch):
    lr = tmp_path / "lr"
    rc, _, err = run("export", collected, "--out", lr)
    assert rc == 2 and "the following arguments are required: --format" in err
    rc, _, err = run("export", collected, "--format", "zarr", "--out", lr)
    assert rc == 2 and "argument --format: invalid choice: 'zarr'" in err
    # exit 1, one line: a missing or invalid file, a file the format cannot hold, lerobot not installed
    no_rate = tmp_path / "no_rate.hdf5"
    shutil.copy(collected, no_rate)
    with h5py.File(no_rate, "r+") as f:
        env = json.loads(f["data"].attrs["env_args"])
        f["data"].attrs["env_args"] = json.dumps({k: v for k, v in env.items() if k != "control_hz"})
    monkeypatch.setitem(sys.modules, "lerobot", None)  # as where the extra is not installed
    for src, message in ((tmp_path / "missing.hdf5", "missing.hdf5: no such dataset to export"),
                         (tmp_path, "not a regular file"),
                         (no_rate, "env_args control_hz is None; a LeRobot dataset needs a whole number"),
                         (collected, "--format lerobot needs the optional lerobot package, not installed here: "
                                     "run `uv run --extra lerobot mjxv export ...`")):
        rc, _, err = run("export", src, "--format", "lerobot", "--out", lr)
        assert rc == 1 and message in err and len(err.strip().splitlines()) == 1, (src, err)
    # exit 2: an existing output without --overwrite, a file, or a folder that is not an earlier export
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "precious.txt").write_text("mine")
    a_file = tmp_path / "keep" / "precious.txt"
    for out, extra, message in ((tmp_path / "keep", [], "keep exists; pass --overwrite to replace it"),
                                (tmp_path / "keep", ["--overwrite"], "--overwrite replaces only an earlier export"),
                                (a_file, ["--overwrite"], f"--out {a_file} is a file; give a folder path")):
        rc, _, err = run("export", collected, "--format", "lerobot", "--out", out, *extra)
        assert rc == 2 and message in err, (out, err)
    assert (tmp_path / "keep" / "precious.txt").read_text() == "mine" and not lr.exists()


# ---- the other libraries' own readers (optional extras) ---------------------------------------------------------
def test_robomimic_sequence_dataset_reads_a_collected_file(collected):
    pytest.importorskip("robomimic", reason=EXTRA.format("robomimic"))
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    low_dim, images = ["ee_pos", "gripper"], ["hand_image", "external_0_image"]
    ObsUtils.initialize_obs_modality_mapping_from_dict({"low_dim": low_dim, "rgb": images})
    env_meta = FileUtils.get_env_metadata_from_dataset(str(collected))
    assert (env_meta["env_name"], env_meta["type"]) == (envm.ENV_NAME, 0) and env_meta["env_kwargs"]["episode_length"] == 80
    shape_meta = FileUtils.get_shape_metadata_from_dataset(str(collected), all_obs_keys=low_dim + images)
    assert shape_meta["ac_dim"] == 4 and shape_meta["use_images"]
    assert list(shape_meta["all_shapes"]["hand_image"]) == [3, 48, 48]  # robomimic's processed (C, H, W)
    episodes = [data.read_episode(collected, i) for i in range(2)]
    for seq_length in (1, 10):
        for key, demo in (("train", 0), ("valid", 1)):
            ds = SequenceDataset(hdf5_path=str(collected), obs_keys=tuple(low_dim + images),
                                 dataset_keys=("actions", "rewards", "dones"), seq_length=seq_length,
                                 load_next_obs=False, hdf5_cache_mode="low_dim", filter_by_attribute=key)
            try:
                assert ds.demos == [f"demo_{demo}"] and len(ds) == 80
                ep = episodes[demo]
                for t in (0, 41, 75, 79):  # the last ones padded by repeating the final step (pad_seq_length)
                    item, idx = ds[t], np.minimum(np.arange(t, t + seq_length), 79)
                    np.testing.assert_array_equal(item["actions"], ep.actions[idx])
                    np.testing.assert_array_equal(item["rewards"], ep.success[idx].astype(np.float64))
                    np.testing.assert_array_equal(item["dones"], (idx == 79).astype(np.int64))
                    np.testing.assert_array_equal(item["obs"]["ee_pos"], ep.ee_pos[idx])
                    np.testing.assert_array_equal(item["obs"]["gripper"], ep.gripper[idx])
                    np.testing.assert_array_equal(item["obs"]["hand_image"], ep.images["hand"][idx])
                    np.testing.assert_array_equal(item["obs"]["external_0_image"], ep.images["external_0"][idx])
            finally:
                ds.close_and_delete_hdf5_handle()
    print(f"robomimic SequenceDataset: {len(ds)} samples per filter key, seq_length 1 and 10, obs "
          f"{low_dim + images}, shape_meta {dict(shape_meta['all_shapes'])}")


def test_export_to_lerobot_loads_back_with_the_same_frames_and_actions(collected, tmp_path, run, monkeypatch, capsys):
    """Actions and state exactly; the frames through LeRobot's lossy video codec (AV1, yuv420p, crf 30) within a
    tolerance, and each closer to its own stored frame than to the frame 10 steps away (the timestamps match)."""
    pytest.importorskip("lerobot", reason=EXTRA.format("lerobot"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")  # a local dataset: nothing to fetch
    out = tmp_path / "lerobot"
    rc, stdout, err = run("export", collected, "--format", "lerobot", "--out", out, "--repo-id", "mjxv/demos")
    assert rc == 0, err
    summary = json.loads(stdout)
    assert (summary["episodes"], summary["frames"], summary["fps"]) == (2, 160, 20)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("mjxv/demos", root=out, video_backend="pyav")  # PyAV: FFmpeg bundled, none needed here
    assert (ds.num_episodes, len(ds), ds.fps) == (2, 160, 20)
    assert set(ds.meta.video_keys) == {"observation.images.hand", "observation.images.external_0"}
    errors, shifted = {"hand": [], "external_0": []}, {"hand": [], "external_0": []}
    for e in range(2):
        ep = data.read_episode(collected, e)
        for t in range(80):
            item = ds[80 * e + t]
            assert (item["episode_index"].item(), item["frame_index"].item()) == (e, t)
            assert item["task"] == "Pick up the cube and place it on the target."
            np.testing.assert_array_equal(item["action"].numpy(), ep.actions[t])
            np.testing.assert_array_equal(item["observation.state"].numpy(), np.concatenate([ep.ee_pos[t], ep.gripper[t]]))
            for c in errors:
                frame = item[f"observation.images.{c}"].permute(1, 2, 0).numpy() * 255  # float CHW in [0, 1]
                errors[c].append(np.abs(frame - ep.images[c][t]).mean())
                shifted[c].append(np.abs(frame - ep.images[c][(t + 10) % 80]).mean())
    for c in errors:
        err, off = np.array(errors[c]), np.array(shifted[c])
        with capsys.disabled():  # shown with -s
            print(f"lerobot {c}: mean |decoded - stored| {err.mean():.2f}/255 (worst frame {err.max():.2f}), "
                  f"vs the frame 10 steps away {off.mean():.2f}/255")
        assert err.mean() < 6 and err.max() < 15, c  # measured (48 px): means 3.5 hand, 2.3 external; worst 8.2
        assert err.mean() < 0.5 * off.mean(), c
    # a second export is refused, and replaces the first with --overwrite
    rc, _, err = run("export", collected, "--format", "lerobot", "--out", out, "--repo-id", "mjxv/demos")
    assert rc == 2 and "exists; pass --overwrite" in err
    rc, _, err = run("export", collected, "--format", "lerobot", "--out", out, "--repo-id", "mjxv/demos", "--overwrite")
    assert rc == 0, err
    assert len(LeRobotDataset("mjxv/demos", root=out, video_backend="pyav")) == 160
    assert [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name] == []
