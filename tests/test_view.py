"""`mjxv view`: refused with one line where no display exists; what it replays is what was simulated (a stored
episode's states, put back into MuJoCo, give the recorded end-effector positions)."""

import mujoco
import numpy as np
import pytest

from mjx_visuomotor import cameras, cli, collect
from mjx_visuomotor.app import view
from mjx_visuomotor.sim import controller, objects


@pytest.fixture
def no_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


def test_view_without_a_display_exits_2_with_one_line(no_display, tmp_path, capsys):
    rc = cli.main(["view", str(tmp_path / "any.hdf5")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "no display" in err and "--video" in err
    rc = cli.main(["view", "--checkpoint", str(tmp_path)])
    assert rc == 2 and "no display" in capsys.readouterr().err


def test_view_flag_refusals(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("DISPLAY", ":99")  # a display is claimed: the flags themselves are checked
    for argv, message in ((["view"], "one of them"), (["view", "a.hdf5", "--checkpoint", "r"], "one of them"),
                          (["view", "a.hdf5", "--seed", "3"], "apply to --checkpoint"),
                          (["view", "a.hdf5", "--speed", "0"], "--speed"), (["view", "a.hdf5", "--episode", "-1"],
                                                                           "--episode")):
        rc = cli.main(argv)
        assert rc == 2 and message in capsys.readouterr().err, argv
    rc = cli.main(["view", str(tmp_path / "missing.hdf5")])  # a missing file: exit 1, naming it
    assert rc == 1 and "missing.hdf5" in capsys.readouterr().err


def test_replayed_states_give_the_recorded_end_effector(c_env, tmp_path):
    path = tmp_path / "one.hdf5"
    collect.collect(path, objects.canonical_object_configs()[:1], [cameras.BASELINE], c_env.cfg,
                    collect.CollectConfig(image_size=32, render_workers=1), progress=False, env=c_env)
    states, dt = view.dataset_episode(path, 0)
    assert dt == pytest.approx(1 / c_env.cfg.control_hz) and len(states) == c_env.cfg.episode_length
    with pytest.raises(ValueError, match="--episode 1"):
        view.dataset_episode(path, 1)
    model = view.scene_model()
    d = mujoco.MjData(model)
    from mjx_visuomotor import data

    recorded = data.read_episode(path, 0).ee_pos
    replayed = []
    for s in states:
        view.apply_state(model, d, s)
        replayed.append(np.array(controller.Kinematics.tcp_pos(d.sensordata)))  # a copy: d is reused
    err = np.abs(np.array(replayed) - recorded).max(1)
    # MuJoCo computes the recorded sensors before the last physics substep of a control step, so while the arm
    # moves they lag by one 2 ms substep (a few mm); once it rests the replay is exact
    assert err.max() < 3e-3 and err[-10:].max() < 1e-5
    assert err[:20].max() > 1e-4  # the arm moved: the check above was not on a still arm
    with pytest.raises(ValueError, match="this scene's states"):
        view.check_states(model, states[:, :-1])


def test_a_policy_episode_is_the_scored_one(smoke_run):
    """`mjxv view --checkpoint` replays the same closed-loop episode the scoring path scores (same seed, same
    episode id): its outcome is the evaluation's for that episode."""
    import json

    from mjx_visuomotor.app import baseline

    base = baseline.load(smoke_run)
    states, placed = view.policy_episode(base, base.camera, episode=1)
    assert states.shape == (base.env_config.episode_length, view.check_states(view.scene_model(), states).shape[1])
    history = json.loads((smoke_run / "metrics.json").read_text())
    score = base.score(base.params, base.camera, episodes=2)
    assert placed == score.closed_loop["episode_success"][1]
    assert history[-1]["closed_loop_success"] == score.closed_loop["success_rate"]
