"""Tasks: the hand camera each one builds, what a config or dataset records of it, and the refusals that keep the
artefacts of one task away from runs of another."""

import dataclasses
import json

import mujoco
import numpy as np
import pytest

from conftest import SMOKE
from mjx_visuomotor import cameras, cli, collect, data, presets
from mjx_visuomotor.app import baseline
from mjx_visuomotor.app.study import reproduce
from mjx_visuomotor.learn import dagger
from mjx_visuomotor.sim import env as envm, objects, scene, tasks


def _hand_fovy(cfg: envm.EnvConfig) -> float:
    m = scene.build_model(cfg.scene)
    return float(m.cam_fovy[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, scene.HAND_CAMERA)])


def test_a_task_sets_the_hand_camera_of_the_scene_it_builds():
    narrow, wide = envm.EnvConfig(task="narrow_hand"), envm.EnvConfig()
    assert wide.task == tasks.LEGACY == "wide_hand" and tasks.DEFAULT == "narrow_hand"
    assert _hand_fovy(narrow) == 15.0 and _hand_fovy(wide) == 75.0
    assert scene.model_hash(scene.build_model(narrow.scene)) != scene.model_hash(scene.build_model(wide.scene))
    assert narrow.with_task("wide_hand") == wide and wide.with_task("narrow_hand") == narrow
    with pytest.raises(ValueError, match="unknown task 'top_down': the tasks are narrow_hand, wide_hand"):
        envm.EnvConfig(task="top_down")
    with pytest.raises(ValueError, match="hand_camera_fovy=40 but task 'narrow_hand' has a 15 deg hand camera"):
        envm.EnvConfig(task="narrow_hand", scene=scene.SceneConfig(hand_camera_fovy=40.0))


def test_configs_record_their_task_and_those_written_before_tasks_read_as_wide_hand():
    narrow = dataclasses.replace(SMOKE, env=SMOKE.env.with_task("narrow_hand"))
    d = json.loads(json.dumps(narrow.to_dict()))
    assert d["env"]["task"] == "narrow_hand" and dagger.config_from_dict(d) == narrow
    old = json.loads(json.dumps(SMOKE.to_dict()))
    assert "task" not in old["env"]  # a wide_hand config is written as every config was before tasks
    assert dagger.config_from_dict(old).env.task == "wide_hand"
    kw = narrow.env.kwargs()
    assert kw["task"] == "narrow_hand" and envm.EnvConfig.from_kwargs(kw) == narrow.env
    assert tasks.of_env_args({"env_kwargs": kw}) == "narrow_hand" and tasks.of_env_args({}) == "wide_hand"
    with pytest.raises(ValueError, match="unknown task 'x'"):
        tasks.of_env_args({"task": "x"})


@pytest.fixture(scope="module")
def narrow_heldout(tmp_path_factory):
    """One expert episode of the narrow_hand task, 40 steps at the smoke size."""
    path = tmp_path_factory.mktemp("narrow") / "heldout.hdf5"
    collect.collect(path, objects.canonical_object_configs()[:1], [cameras.BASELINE],
                    envm.EnvConfig(backend="mujoco", episode_length=40, task="narrow_hand"),
                    collect.CollectConfig(image_size=SMOKE.image_size, render_workers=1), progress=False)
    return path


def test_a_dataset_records_its_task_and_a_run_of_another_task_refuses_it(smoke_run, narrow_heldout, tmp_path,
                                                                         capsys):
    assert tasks.of_env_args(data.validate_dataset(narrow_heldout).env_args) == "narrow_hand"
    base = baseline.load(smoke_run)  # the smoke preset: wide_hand
    with pytest.raises(ValueError, match=r"held-out dataset .*heldout\.hdf5 is of task 'narrow_hand' but the run .* "
                                         r"is of task 'wide_hand'"):
        base.heldout_at(cameras.CANONICAL[1], tmp_path / "h.hdf5", 1, src=narrow_heldout)
    assert cli.main(["evaluate", "--checkpoint", str(smoke_run), "--heldout", str(narrow_heldout), "--episodes",
                     "0"]) == 1
    assert "is of task 'narrow_hand' but the run" in capsys.readouterr().err


def test_a_study_refuses_a_baseline_of_another_task_before_any_work(smoke_run, tmp_path, capsys):
    cfg = presets.study("smoke", train=dataclasses.replace(SMOKE, env=SMOKE.env.with_task("narrow_hand")))
    with pytest.raises(ValueError, match=r"--baseline .* is of task 'wide_hand' but the study is of task "
                                         r"'narrow_hand': their hand cameras differ \(75 vs 15 deg\)"):
        reproduce.check_baseline(cfg, smoke_run)
    out = tmp_path / "study"
    assert cli.main(["reproduce", "--preset", "smoke", "--task", "narrow_hand", "--baseline", str(smoke_run),
                     "--out", str(out)]) == 1
    assert "is of task 'wide_hand' but the study" in capsys.readouterr().err and not out.exists()


def test_the_task_flags_reach_the_configs():
    from mjx_visuomotor import commands
    from mjx_visuomotor.commands import flags

    cfg, out, _ = commands.train_baseline_config(flags.TrainBaselineFlags(preset="quick", task="narrow_hand",
                                                                          views="hand"))
    assert cfg.env.task == "narrow_hand" and cfg.env.scene.hand_camera_fovy == 15.0
    assert [k for k, _ in cfg.policy.cameras] == ["hand"] and str(out) == "runs/quick-narrow_hand-hand"
    parsed = cli.build_parser().parse_args(["collect", "--task", "narrow_hand"])
    assert parsed.task == "narrow_hand"
    assert np.isclose(_hand_fovy(envm.EnvConfig(task=parsed.task)), 15.0)
