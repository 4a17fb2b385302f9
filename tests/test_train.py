"""BC + DAgger (`learn.dagger`, run in a folder by `app.baseline`), the presets and the training step: real runs at
toy size, on the session's smoke baseline (conftest.smoke_run)."""

import dataclasses
import json
import types

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMOKE, assert_wilson

import mjx_visuomotor  # noqa: F401 - XLA flags first
from mjx_visuomotor import presets
from mjx_visuomotor.app import baseline, runs
from mjx_visuomotor.learn import checkpoint, dagger, nets, policy, step
from mjx_visuomotor.sim import env as envm
from mjx_visuomotor.sim import expert
from mjx_visuomotor.sim import state as statem


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def test_total_steps_is_what_a_run_takes(smoke_run):
    history = json.loads((smoke_run / "metrics.json").read_text())
    assert sum(h["steps"] for h in history) == SMOKE.total_steps == 2 * (160 // 64) + 2 * (240 // 64)
    cpu = presets.baseline("cpu")
    assert cpu.total_steps == 5000  # 10 epochs x (3200 + 4800 + 6400 + 8000 + 9600) / 64
    constant = dataclasses.replace(cpu, lr_schedule="constant")
    assert "lr_schedule" not in constant.to_dict()  # run folders saved before the field compare equal
    assert cpu.lr_schedule == "cosine"
    assert dagger.config_from_dict(json.loads(json.dumps(cpu.to_dict()))) == cpu


def test_cosine_schedule_decays_adams_step_to_one_percent():
    """With a constant gradient Adam's step is the learning rate, so the steps trace the schedule."""
    opt = step.make_optimizer(1e-2, grad_clip=None, decay_steps=10)
    params = {"w": jnp.zeros(())}
    state = opt.init(params)
    steps = []
    for _ in range(12):
        updates, state = opt.update({"w": jnp.ones(())}, state, params)
        steps.append(-float(updates["w"]))
    want = [1e-2 * (0.01 + 0.99 * 0.5 * (1 + np.cos(np.pi * t / 10))) for t in range(10)] + [1e-4, 1e-4]
    np.testing.assert_allclose(steps, want, rtol=1e-3)
    const = step.make_optimizer(1e-2, grad_clip=None)
    st = const.init(params)
    assert all(abs(-float(const.update({"w": jnp.ones(())}, st, params)[0]["w"]) - 1e-2) < 1e-5 for _ in range(2))
    with pytest.raises(ValueError, match="decay_steps=0"):
        step.make_optimizer(1e-2, decay_steps=0)


def test_beta_schedules():
    lin = dagger.LinearBeta(4)
    assert [lin(r) for r in range(6)] == [1.0, 0.75, 0.5, 0.25, 0.0, 0.0]
    assert [dagger.ConstantBeta(1.0)(r) for r in range(3)] == [1.0, 1.0, 1.0]
    assert [dagger.ConstantBeta(0.3)(r) for r in range(3)] == [1.0, 0.3, 0.3]
    with pytest.raises(ValueError, match="rampdown_rounds=0"):
        dagger.LinearBeta(0)
    with pytest.raises(ValueError, match="value=1.5"):
        dagger.ConstantBeta(1.5)


@pytest.mark.parametrize("field, value, match", [
    ("batch_size", 0, "batch_size=0"), ("epochs", 1.5, "epochs=1.5"), ("learning_rate", 0.0, "learning_rate=0.0"),
    ("learning_rate", float("nan"), "learning_rate=nan"), ("action_noise", 0.5, "action_noise=0.5"),
    ("seed", -1, "seed=-1"), ("image_size", 16, "image_size=16"), ("beta", 0.5, "beta must be"),
    ("batch_size", 10_000, "fewer than batch_size=10000"), ("episodes_per_round", 0, "episodes_per_round=0"),
    ("lr_schedule", "cos", "lr_schedule='cos' must be one of"),
])
def test_config_refuses_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(presets.baseline("smoke"), **{field: value})


def test_configs_round_trip_through_json():
    assert presets.names() == ("cpu", "paper", "quick", "smoke", "unseen")
    for name in presets.names():
        cfg = presets.baseline(name)
        back = dagger.config_from_dict(json.loads(json.dumps(cfg.to_dict())))
        assert back == cfg
    with pytest.raises(ValueError, match="unknown field"):
        dagger.config_from_dict({**SMOKE.to_dict(), "epoch": 3})
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        presets.baseline("fast")
    with pytest.raises(ValueError, match=r"unknown TrainConfig field\(s\) \['epoch'\]"):
        presets.baseline("cpu", epoch=3)
    assert presets.baseline("cpu", seed=3).seed == 3
    cpu = presets.baseline("cpu")  # the headline study trains the cpu recipe, on the task that needs the external view,
    # with two more (all-learner) DAgger rounds
    assert presets.baseline("unseen") == dataclasses.replace(cpu, env=cpu.env.with_task("narrow_hand"), rounds=7)
    assert cpu.env.task == "wide_hand" and presets.baseline("quick").env.task == "narrow_hand"


def test_paper_preset_is_the_papers_numbers():
    p = presets.baseline("paper")
    assert (p.rounds, p.epochs, p.batch_size, p.image_size) == (6, 15, 250, 84)
    assert p.policy.encoder.width == 64 and p.policy.encoder.head == "avgpool"
    shapes = jax.eval_shape(lambda: nets.init(jax.random.PRNGKey(0), p.policy.encoder, 84))
    assert nets.num_params(shapes) == 11_176_512


def test_random_shift_moves_images_within_the_pad():
    img = jnp.asarray(np.random.default_rng(0).integers(0, 255, (8, 20, 20, 3), np.uint8))
    out = step.random_shift(img, jax.random.PRNGKey(0), 3)
    assert out.shape == img.shape and out.dtype == img.dtype
    assert not np.array_equal(np.asarray(out), np.asarray(img))
    # The interior of each shifted image is a translated copy of the original.
    o = np.asarray(out).astype(int)
    for b in range(8):
        ok = any(np.array_equal(o[b, 3:-3, 3:-3], np.asarray(img)[b, 3 + dy:17 + dy, 3 + dx:17 + dx])
                 for dy in range(-3, 4) for dx in range(-3, 4))
        assert ok
    assert step.random_shift(img, jax.random.PRNGKey(0), 0) is img


def test_bc_gradients_reach_every_parameter_and_a_tiny_run_learns():
    """The whole policy (both encoders + head) trains on one fixed batch: loss falls, accuracy beats chance."""
    cfg = policy.PolicyConfig(encoder=nets.EncoderConfig(width=4, groups=4, stage_sizes=(1, 1),
                                                         head="spatial_softmax", keypoints=4), hidden=(32,))
    rng = np.random.default_rng(0)
    b = 32
    grip = (rng.random(b) < 0.5).astype(np.float32)
    imgs = rng.integers(0, 255, (b, 40, 40, 3), np.uint8)
    imgs[grip > 0.5, :20] = 255  # the gripper label is visible in the images (upper half white)
    batch = {"images": {"hand": jnp.asarray(imgs), "external_0": jnp.asarray(imgs[::-1].copy())},
             "ee_pos": jnp.asarray(rng.normal(0.4, 0.05, (b, 3)), jnp.float32),
             "gripper": jnp.asarray(rng.random((b, 1)) * 0.04, jnp.float32),
             "actions": jnp.asarray(np.c_[rng.normal([0.5, 0, 0.2], 0.05, (b, 3)), grip], jnp.float32)}
    params = policy.init(jax.random.PRNGKey(0), cfg, 40)
    init = jax.tree.map(np.array, params)
    opt = step.make_optimizer(3e-3, grad_clip=None)
    st = opt.init(params)
    fn = step.make_train_step(cfg, opt, 0)
    params, st, m = fn(params, st, batch, jax.random.PRNGKey(0))
    first = float(m["loss"])
    # Adam moves a parameter iff its gradient is non-zero: one step moves every leaf, so a gradient reaches each
    still = [jax.tree_util.keystr(k) for (k, a), b in zip(jax.tree_util.tree_leaves_with_path(params),
                                                          jax.tree.leaves(init)) if np.array_equal(np.asarray(a), b)]
    assert not still, f"no gradient reaches {still}"
    for i in range(1, 150):
        params, st, m = fn(params, st, batch, jax.random.PRNGKey(i))
    assert float(m["loss"]) < 0.5 * first
    assert float(m["gripper_accuracy"]) > 0.8  # chance is ~0.5


def test_run_folder_has_every_output(smoke_run):
    layout = baseline.RunLayout(smoke_run)
    summary = json.loads(layout.summary.read_text())
    for p in (layout.config, layout.metrics_csv, layout.metrics_json, layout.curve, layout.summary,
              layout.heldout, layout.round_data(0), layout.round_data(1)):
        assert p.is_file(), p
    assert checkpoint.rounds(layout.checkpoints) == [0, 1]
    history = json.loads(layout.metrics_json.read_text())
    assert [h["round"] for h in history] == [0, 1]
    assert [h["episodes"] for h in history] == [SMOKE.demos, SMOKE.demos + SMOKE.episodes_per_round]
    steps = SMOKE.heldout_episodes * SMOKE.env.episode_length
    for h in history:  # every interval is the Wilson interval of its count (scipy's, not the package's)
        assert_wilson(h["action_accuracy"], h["action_accuracy_lo"], h["action_accuracy_hi"], steps)
        assert_wilson(h["closed_loop_success"], h["closed_loop_lo"], h["closed_loop_hi"], SMOKE.eval_episodes)
        assert_wilson(h["on_policy_accuracy"], h["on_policy_lo"], h["on_policy_hi"],
                      SMOKE.eval_episodes * SMOKE.env.episode_length)
        assert h["closed_loop_episodes"] == SMOKE.eval_episodes and h["samples"] == 40 * h["episodes"]
    assert layout.metrics_csv.read_text().splitlines()[0] == ",".join(dagger.METRIC_FIELDS)
    assert layout.curve.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["rounds"] == 2 and summary["checkpoint"].endswith("round_001")
    assert summary["closed_loop_success"] == history[-1]["closed_loop_success"]
    assert json.loads(layout.config.read_text())["train"] == json.loads(json.dumps(SMOKE.to_dict()))


def test_dagger_stores_the_experts_label_not_the_executed_action(smoke_run):
    path = baseline.RunLayout(smoke_run).round_data(1)  # beta = 0: the learner executed every action
    model = envm.make_env(SMOKE.env).model
    lay = statem.state_layout(model, statem.STATE_SPEC)
    with h5py.File(path, "r") as f:
        demos = [f["data"][k] for k in f["data"]]
        assert len(demos) == SMOKE.episodes_per_round
        for g in demos:
            labels, executed = g["actions"][()], g["executed_actions"][()]
            states, ee, grip = g["states"][()], g["obs"]["ee_pos"][()], g["obs"]["gripper"][()]
            assert g.attrs["round"] == 1
            # the learner acted: what ran is not the label ...
            assert np.mean(np.linalg.norm(executed[:, :3] - labels[:, :3], axis=-1)) > 0.01
            # ... and the label is the expert's action at the state the learner reached.
            kin = types.SimpleNamespace(ee_pos=ee, gripper=grip[..., 0], cube_pos=states[:, lay["QPOS"]][:, 9:12],
                                        target_pos=states[:, lay["MOCAP_POS"]])
            want = expert.expert_action(kin, expert.ExpertConfig(cube_half_size=SMOKE.env.scene.cube_half_size))
            np.testing.assert_allclose(labels, np.asarray(want), atol=1e-5)


def test_checkpoints_load_as_a_policy(smoke_run):
    params, cfg, meta = checkpoint.load_policy(checkpoint.latest(baseline.RunLayout(smoke_run).checkpoints))
    assert cfg == dataclasses.replace(SMOKE.policy, image_size=SMOKE.image_size)
    assert meta["round"] == 1 and meta["image_size"] == SMOKE.image_size
    like = policy.init(jax.random.PRNGKey(0), SMOKE.policy, SMOKE.image_size)
    assert jax.tree.structure(params) == jax.tree.structure(like)
    run = baseline.load(smoke_run)  # the typed run every later stage uses
    assert _leaves_equal(run.params, params) and run.train == SMOKE and run.run == smoke_run.absolute()
    assert (run.camera, run.eval_seed, run.rollout_batch, run.accuracy_batch) == (
        SMOKE.camera, dagger.eval_seed(SMOKE), SMOKE.rollout_batch, SMOKE.batch_size)
    with pytest.raises(checkpoint.CheckpointError, match="not a checkpoint folder"):
        checkpoint.load_policy(smoke_run)
    with pytest.raises(checkpoint.CheckpointError, match="no such folder"):
        checkpoint.load_policy(smoke_run / "nope")


def test_interrupted_and_resumed_run_ends_with_the_same_parameters(smoke_run, tmp_path, monkeypatch):
    """Ctrl-C during round 1's training, then --resume: the parameters and losses of the uninterrupted run."""
    root = tmp_path / "resumed"
    real_fit = dagger.fit_round
    progress: list[float] = []

    def fit_then_ctrl_c(cfg, train_step, params, opt_state, files, r, *a, **k):
        if r == 1:  # after round 1's rollouts are stored, during its training: as a Ctrl-C would
            raise KeyboardInterrupt
        return real_fit(cfg, train_step, params, opt_state, files, r, *a, **k)

    monkeypatch.setattr(dagger, "fit_round", fit_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        baseline.train_baseline(SMOKE, root, progress=False, log=None, on_progress=progress.append)
    assert checkpoint.rounds(baseline.RunLayout(root).checkpoints) == [0]
    monkeypatch.setattr(dagger, "fit_round", real_fit)
    with pytest.raises(runs.RunFolderError, match="not empty"):
        baseline.train_baseline(SMOKE, root, progress=False, log=None)
    with pytest.raises(runs.RunFolderError, match="epochs: 2 vs 3"):
        baseline.train_baseline(dataclasses.replace(SMOKE, epochs=3), root, resume=True, progress=False, log=None)
    lines = []
    baseline.train_baseline(SMOKE, root, resume=True, progress=False, log=lines.append, on_progress=progress.append)
    assert any("resuming" in m for m in lines) and any("reusing" in m for m in lines)
    assert progress == dagger.round_progress(SMOKE) == [160 / 400, 1.0]  # after every round, across the restart
    a, _, _ = checkpoint.load_policy(checkpoint.latest(smoke_run / "checkpoints"))
    b, _, _ = checkpoint.load_policy(checkpoint.latest(root / "checkpoints"))
    assert _leaves_equal(a, b), "the resumed run's parameters differ from the uninterrupted run's"
    ha = json.loads((smoke_run / "metrics.json").read_text())
    hb = json.loads((root / "metrics.json").read_text())
    assert [h["train_loss"] for h in ha] == [h["train_loss"] for h in hb]
    assert [h["closed_loop_success"] for h in ha] == [h["closed_loop_success"] for h in hb]


def test_camera_randomisation_draws_every_training_episodes_camera_from_the_distribution(tmp_path):
    """A camera-randomised baseline: every training episode (demos and DAgger rollouts) is seen from its own camera,
    camera i of the distribution for episode id i, none at the baseline pose; held-out data and the closed loop
    stay at the baseline camera."""
    from mjx_visuomotor import cameras, data

    dist = cameras.CameraDistribution(seed=21)
    cfg = dataclasses.replace(SMOKE, camera_distribution=dist, rounds=2, epochs=1)
    summary = baseline.train_baseline(cfg, tmp_path / "run", progress=False, log=None)
    layout = baseline.RunLayout(tmp_path / "run")
    seen = []
    for r in range(cfg.rounds):
        info = data.validate_dataset(layout.round_data(r))
        assert info.camera_configs["external_0"]["type"] == "distribution"
        for i in range(info.num_episodes):
            ep = data.read_episode(layout.round_data(r), i)
            cam = cameras.CameraConfig.from_dict(ep.camera_configs["external_0"])
            assert cam == dist.camera(ep.object_config_id)
            seen.append(cam)
    assert len(seen) == cfg.total_episodes and len({c.to_json() for c in seen}) == len(seen)
    assert cameras.BASELINE not in seen and all(dist.contains(c) for c in seen)
    assert data.find_cameras(layout.heldout, cameras.BASELINE)  # held-out episodes at the baseline camera
    assert summary["closed_loop_episodes"] == cfg.eval_episodes
    assert dagger.config_from_dict(json.loads(layout.config.read_text())["train"]) == cfg
