"""Collection end to end: expert episodes -> rendered HDF5 -> validated, re-rendered, loaded."""

import shutil

import numpy as np
import pytest

from mjx_visuomotor import cameras, collect, data
from mjx_visuomotor.sim import env as envm, objects


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, c_env):
    path = tmp_path_factory.mktemp("demos") / "demos.hdf5"
    oc = objects.canonical_object_configs()[:3]
    summary = collect.collect(path, oc, cameras.CANONICAL[:3], c_env.cfg, CFG, progress=False, env=c_env)
    return path, summary


CFG = collect.CollectConfig(image_size=64, render_workers=1, action_noise=0.005, gripper_flip_prob=0.02, seed=3,
                            batch_size=3)


def assert_pixels_close(a, b, where):
    """Same scene, another place in llvmpipe's tile sheet: edge pixels round differently. Measured (84 px, 6
    cameras, 6 episodes): 0.0065% of pixels differ, 0.00009% by more than 1/255 (a silhouette edge pixel taking
    the other side's colour); bounds at ~10x and ~50x."""
    d = np.abs(a.astype(np.int16) - b).max(-1)
    assert (d > 0).mean() < 1e-3 and (d > 1).sum() <= max(2, 5e-5 * d.size), (where, (d > 0).mean(), (d > 1).sum())


def test_collect_writes_a_valid_dataset(dataset):
    path, summary = dataset
    info = data.validate_dataset(path)
    assert info.num_episodes == 3 and summary["frames"] == 3 * 80 * 4
    assert set(info.cameras) == {"external_0", "external_1", "external_2", "hand"}
    ep = data.read_episode(path, 0)
    assert ep.images["external_0"].shape == (80, 64, 64, 3) and ep.images["hand"].dtype == np.uint8
    assert ep.states.shape == (80, 39) and info.state_spec == envm.STATE_SPEC_NAME
    # Executed actions carry the noise; labels are the clean expert actions (never identical to executed).
    assert not np.allclose(ep.actions[:, :3], ep.executed_actions[:, :3])
    assert np.abs(ep.actions[:, :3] - ep.executed_actions[:, :3]).max() < 0.03
    assert summary["success_rate"] == 1.0  # small noise; the expert corrects from any state
    cfgs = info.camera_configs
    assert cameras.CameraConfig.from_dict({k: v for k, v in cfgs["external_1"].items()
                                           if k not in ("height", "width")}) == cameras.CANONICAL[1]


def test_batch_size_changes_no_state_action_or_label(dataset, c_env, tmp_path):
    """Episode 2 ran at position 2 of a batch of 3; again alone (batch_size 1, with episode 1 before it)."""
    path, _ = dataset
    out = tmp_path / "alone.hdf5"
    oc = objects.canonical_object_configs()[1:3]
    collect.collect(out, oc, cameras.CANONICAL[:3], c_env.cfg, collect.CollectConfig(
        **{**CFG.__dict__, "batch_size": 1}), object_config_ids=[1, 2], progress=False, env=c_env)
    for i, j in ((1, 0), (2, 1)):
        a, b = data.read_episode(path, i), data.read_episode(out, j)
        assert a.object_config_id == b.object_config_id == i
        for name in ("states", "actions", "executed_actions", "success", "lifted", "ee_pos", "gripper"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for cam in a.images:
            assert_pixels_close(a.images[cam], b.images[cam], (i, cam))


def test_rerender_with_the_original_cameras_reproduces_the_images(dataset, tmp_path):
    """Re-rendering uses another tile layout than collection, so pixels match within the llvmpipe bound."""
    path, _ = dataset
    out = tmp_path / "rerendered.hdf5"
    collect.rerender(path, out, cameras.CANONICAL[:3], render_workers=1, progress=False)
    for i in range(3):
        a, b = data.read_episode(path, i), data.read_episode(out, i)
        for cam in a.images:
            assert_pixels_close(a.images[cam], b.images[cam], (i, cam))
        np.testing.assert_array_equal(a.images["hand"], b.images["hand"])  # copied from the source
        np.testing.assert_array_equal(a.states, b.states)


def test_rerender_from_new_cameras_changes_only_the_external_views(dataset, tmp_path):
    path, _ = dataset
    out = tmp_path / "moved.hdf5"
    new = cameras.sample_camera_configs(0, 2)
    collect.rerender(path, out, new, render_workers=1, progress=False)
    a, b = data.read_episode(path, 1), data.read_episode(out, 1)
    assert set(b.images) == {"external_0", "external_1", "hand"}
    assert not np.array_equal(a.images["external_0"], b.images["external_0"])
    np.testing.assert_array_equal(a.images["hand"], b.images["hand"])
    np.testing.assert_array_equal(a.actions, b.actions)


def test_loader_serves_collected_minibatches(dataset):
    path, _ = dataset
    with data.DemoLoader([path], ["external_0", "hand"], batch_size=50, seed=0) as loader:
        batch = next(iter(loader.epoch(0)))
    assert batch["images"]["external_0"].shape == (50, 64, 64, 3)
    assert batch["actions"].shape == (50, 4) and batch["ee_pos"].shape == (50, 3)


def test_append_needs_the_files_cameras_and_rounds_draw_new_noise(dataset, c_env, tmp_path):
    path, _ = dataset
    copy = tmp_path / "appended.hdf5"
    shutil.copyfile(path, copy)
    oc = objects.canonical_object_configs()[:1]
    with pytest.raises(ValueError, match=r"camera configs differ .*external_1"):
        collect.collect(copy, oc, [cameras.CANONICAL[0], cameras.CANONICAL[2], cameras.CANONICAL[1]], c_env.cfg,
                        CFG, append=True, progress=False, env=c_env)
    before = copy.read_bytes()
    with pytest.raises(ValueError, match=r"other env settings \(episode_length: file 80, now 40"):
        collect.collect(copy, oc, cameras.CANONICAL[:3], envm.EnvConfig(backend="mujoco", episode_length=40), CFG,
                        append=True, progress=False)
    assert copy.read_bytes() == before  # refused before any work
    collect.collect(copy, oc, cameras.CANONICAL[:3], c_env.cfg, CFG, append=True, dagger_round=1, progress=False,
                    env=c_env)
    info = data.validate_dataset(copy)
    assert info.num_episodes == 4
    first, again = data.read_episode(copy, 0), data.read_episode(copy, 3)
    assert again.round == 1 and again.object_config_id == first.object_config_id == 0
    noise = lambda ep: ep.executed_actions[:, :3] - ep.actions[:, :3]  # noqa: E731
    assert not np.allclose(noise(first), noise(again))  # round 1 has its own noise stream


def test_collect_validates_its_inputs(tmp_path):
    with pytest.raises(ValueError, match="image_size=8"):
        collect.CollectConfig(image_size=8)
    with pytest.raises(ValueError, match="not finite"):
        collect.collect(tmp_path / "x.hdf5", np.array([[np.nan, 0, 0, 0.5, 0.2]]), progress=False)
    with pytest.raises(ValueError, match="batch_size=0"):
        collect.CollectConfig(batch_size=0)
    with pytest.raises(ValueError, match="episode id 1 appears 2 times"):
        collect.collect(tmp_path / "x.hdf5", objects.canonical_object_configs()[:2], object_config_ids=[1, 1],
                        progress=False)
    assert not (tmp_path / "x.hdf5").exists()


def test_rerender_names_an_old_scene_hash_version(dataset, tmp_path):
    """A dataset from before model_hash v2 gets a message saying so, not just 'hash mismatch'."""
    path, _ = dataset
    info = data.validate_dataset(path)
    old = tmp_path / "old.hdf5"
    env_args = {k: v for k, v in info.env_args.items() if k != "model_hash_version"}
    env_args["model_hash"] = "1f083cd214aafc3d"  # a version-1 hash
    data.write_dataset(old, [data.read_episode(path, 0)], env_args=env_args, camera_configs=info.camera_configs,
                       state_spec=info.state_spec)
    with pytest.raises(data.DatasetError, match=r"older mjx_visuomotor .* \(version 1\) covered fewer fields"):
        collect.rerender(old, tmp_path / "new.hdf5", cameras.CANONICAL[:1], render_workers=1, progress=False)
    assert not (tmp_path / "new.hdf5").exists()


def test_a_camera_distribution_gives_each_episode_its_own_camera(tmp_path, c_env):
    """Camera randomisation: a `CameraDistribution` entry draws episode id i's camera i (whatever the batch), the
    episode records it, and its images are those a collection at that fixed camera gives (edge pixels aside)."""
    dist = cameras.CameraDistribution(seed=11)
    oc = objects.canonical_object_configs()[:3]
    cfg = collect.CollectConfig(image_size=48, render_workers=1, batch_size=2)
    path = tmp_path / "random.hdf5"
    collect.collect(path, oc, [dist], c_env.cfg, cfg, object_config_ids=[4, 5, 6], progress=False, env=c_env)
    info = data.validate_dataset(path, deep=True)
    assert info.camera_configs["external_0"]["type"] == "distribution"
    assert cameras.CameraDistribution.from_dict(info.camera_configs["external_0"]["distribution"]) == dist
    drawn = dist.cameras([4, 5, 6])
    assert len({c.to_json() for c in drawn}) == 3 and all(dist.contains(c) for c in drawn)
    assert cameras.BASELINE not in drawn
    for i, cam in enumerate(drawn):
        ep = data.read_episode(path, i)
        assert cameras.CameraConfig.from_dict(ep.camera_configs["external_0"]) == cam
        fixed = tmp_path / f"fixed{i}.hdf5"
        collect.collect(fixed, oc[i:i + 1], [cam], c_env.cfg, cfg, object_config_ids=[4 + i], progress=False,
                        env=c_env)
        ref = data.read_episode(fixed, 0)
        np.testing.assert_array_equal(ep.states, ref.states)  # the same episode (noise keyed by id)
        assert_pixels_close(ep.images["external_0"], ref.images["external_0"], i)
        assert ref.camera_configs is None  # a fixed camera records none per episode
