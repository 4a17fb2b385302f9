"""The observation + rollout path (collection, DAgger, evaluation) and the seeding scheme."""

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_visuomotor import cameras, data, interrupt, observation, rollout, seeding
from mjx_visuomotor.render import Renderer
from mjx_visuomotor.sim import env as envm, expert, objects
from mjx_visuomotor.sim import state as statem
from conftest import MJX_BATCH

SIZE = 48
CAMS = [cameras.BASELINE]
OC = objects.canonical_object_configs()[:3]


@pytest.fixture(scope="module")
def renderer(c_env):
    with Renderer(c_env.model, SIZE, SIZE, max_batch=3, max_cameras=1) as r:
        yield r


def reach_policy(params, obs):
    """A learner that reads only low-dim obs (images would tie its actions to llvmpipe's tile rounding)."""
    xyz = obs["ee_pos"] + params["step"] * jnp.tanh(params["w"] @ jnp.ones(3))
    return jnp.concatenate([xyz, obs["gripper"] * 0.0 + params["grip"]], axis=-1)


TRACES = []


def image_policy(params, obs):
    """A learner that looks at both cameras: mean brightness shifts the target. Counts its traces."""
    TRACES.append(1)
    feat = jnp.stack([obs["images"][c].astype(jnp.float32).mean((1, 2, 3)) / 255 for c in ("hand", "external_0")], 1)
    xyz = obs["ee_pos"] + (feat @ params["w"])
    return jnp.concatenate([xyz, jnp.full_like(obs["gripper"], 0.2)], axis=-1)


def _params(scale):
    return {"w": jnp.full((3, 3), scale), "step": jnp.float32(0.01), "grip": jnp.float32(0.3)}


def test_observe_gives_the_loader_batch_format(c_env, renderer):
    state = c_env.reset(seeding.episode_keys(0, seeding.Stream.RESET, [0, 1]), OC[:2])
    obs = observation.observe(state, renderer, CAMS)
    assert set(obs) == {"images", "ee_pos", "gripper"}
    assert set(obs["images"]) == {"hand", "external_0"} == set(observation.camera_names(1))
    for img in obs["images"].values():
        assert img.shape == (2, SIZE, SIZE, 3) and img.dtype == np.uint8
    assert obs["ee_pos"].shape == (2, 3) and obs["ee_pos"].dtype == np.float32
    assert obs["gripper"].shape == (2, 1) and obs["gripper"].dtype == np.float32
    ref = renderer.render(c_env.state_vector(state), CAMS)
    np.testing.assert_array_equal(obs["images"]["external_0"], ref["external"][:, 0])
    np.testing.assert_array_equal(obs["images"]["hand"], ref["hand"])
    with pytest.raises(ValueError, match="camera config 0 is a ndarray"):
        observation.observe(state, renderer, [cameras.BASELINE.as_array()])


def test_state_vectors_handle_both_physics_layouts(c_env):
    state = c_env.reset(jax.random.PRNGKey(0), OC[:2])
    np.testing.assert_array_equal(statem.state_vectors(c_env.model, state), c_env.state_vector(state))
    # MJX layout: physics is an mjx.Data-like object with (B, ...) fields.
    q, v = np.asarray(state.qpos), np.asarray(state.qvel)
    mjx_like = types.SimpleNamespace(physics=types.SimpleNamespace(
        time=np.zeros(2), qpos=q, qvel=v, mocap_pos=np.asarray(state.mocap_pos),
        mocap_quat=np.tile([1.0, 0, 0, 0], (2, 1, 1))))
    np.testing.assert_allclose(statem.state_vectors(c_env.model, mjx_like), c_env.state_vector(state), atol=1e-12)
    with pytest.raises(ValueError, match="mjSTATE_FULLPHYSICS"):
        statem.state_vectors(c_env.model, types.SimpleNamespace(physics=np.zeros((2, 5)), mocap_pos=None))


def test_expert_rollout_records_every_visited_state(c_env, renderer):
    res = rollout.rollout(c_env, renderer, CAMS, OC, n_steps=6)
    assert res.states.shape == (3, 6, 39) and res.images["hand"].shape == (3, 6, SIZE, SIZE, 3)
    assert res.learner_actions is None and res.expert_acted.all()
    np.testing.assert_array_equal(res.executed_actions, res.actions)  # no noise: the expert's labels ran
    # Same as the env's own rollout from the same reset keys (labels: jitted vs eager expert, float32 rounding).
    state = c_env.reset(seeding.episode_keys(0, seeding.Stream.RESET, [0, 1, 2]), OC)
    _, traj = envm.rollout(c_env, state, expert.expert_action, n_steps=6)
    np.testing.assert_allclose(res.states, traj["state_vector"].transpose(1, 0, 2), atol=1e-6)
    np.testing.assert_allclose(res.actions, traj["action"].transpose(1, 0, 2), atol=1e-5)
    np.testing.assert_array_equal(res.success, traj["success"].T)
    # The stored images are the observations of the stored states.
    again = renderer.render(res.states[:, 3], CAMS)
    np.testing.assert_array_equal(res.images["external_0"][:, 3], again["external"][:, 0])
    eps = list(res.episodes(round=2))
    assert len(eps) == 3 and all(isinstance(e, data.Episode) for e in eps)
    assert eps[1].object_config_id == 1 and eps[1].round == 2 and eps[1].num_samples == 6
    assert eps[2].object_config == objects.ObjectConfig.from_array(OC[2]).to_dict()
    s = res.summary()
    # the rates are the env rollout's own outcomes (placed at the last step; lifted at any step)
    assert s["episodes"] == 3 and s["steps"] == 6 and s["expert_fraction"] == 1.0
    assert s["success_rate"] == float(traj["success"][-1].mean())
    assert s["lifted_rate"] == float(traj["lifted"].any(0).mean())


def test_an_episode_does_not_depend_on_its_batch(c_env, renderer):
    kw = dict(policy=reach_policy, params=_params(0.1), beta=0.5, action_noise=0.01, gripper_flip_prob=0.2,
              seed=7, round=1, n_steps=8)
    three = rollout.rollout(c_env, renderer, CAMS, OC, **kw)
    one = rollout.rollout(c_env, renderer, CAMS, OC[2:], episode_ids=[2], **kw)
    for name in ("states", "actions", "learner_actions", "executed_actions", "expert_acted", "success"):
        np.testing.assert_array_equal(getattr(one, name)[0], getattr(three, name)[2], err_msg=name)
    assert 0 < three.expert_acted.mean() < 1  # the coin mixed both
    # Images: the same scene, but the view sits elsewhere in the tile sheet (llvmpipe edge rounding).
    for cam in one.images:  # bounds as in test_collect.assert_pixels_close
        d = np.abs(one.images[cam][0].astype(np.int16) - three.images[cam][2]).max(-1)
        assert (d > 0).mean() < 1e-3 and (d > 1).sum() <= max(2, 5e-5 * d.size), (cam, (d > 0).mean(), (d > 1).sum())


def test_beta_noise_and_labels(c_env, renderer):
    params = _params(0.1)
    res = rollout.rollout(c_env, renderer, CAMS, OC, policy=reach_policy, params=params, beta=0.5,
                          action_noise=0.005, gripper_flip_prob=0.25, n_steps=10)
    chosen = np.where(res.expert_acted[..., None], res.actions, res.learner_actions)
    noise = res.executed_actions[..., :3] - chosen[..., :3]
    assert 0.002 < noise.std() < 0.01
    flipped = ~np.isclose(res.executed_actions[..., 3], chosen[..., 3])
    np.testing.assert_allclose(res.executed_actions[..., 3][flipped], 1 - chosen[..., 3][flipped], atol=1e-6)
    assert 0 < flipped.mean() < 0.6
    # Labels are the expert's action at each visited state, whoever acted.
    lay = statem.state_layout(c_env.model, statem.STATE_SPEC)
    qpos = res.states[..., lay["QPOS"]]
    lab = expert.expert_action(types.SimpleNamespace(ee_pos=res.ee_pos, gripper=res.gripper[..., 0],
                                                     cube_pos=qpos[..., 9:12],
                                                     target_pos=res.states[..., lay["MOCAP_POS"]]))
    np.testing.assert_allclose(res.actions, np.asarray(lab), atol=1e-5)
    # The learner's action is the policy's output on the recorded observation.
    obs = {"images": {c: v[:, 4] for c, v in res.images.items()}, "ee_pos": res.ee_pos[:, 4],
           "gripper": res.gripper[:, 4]}
    np.testing.assert_allclose(res.learner_actions[:, 4], reach_policy(params, obs), atol=1e-6)
    pure = rollout.rollout(c_env, renderer, CAMS, OC, policy=reach_policy, params=params, n_steps=3)
    assert not pure.expert_acted.any()
    np.testing.assert_array_equal(pure.executed_actions, pure.learner_actions)


def test_new_params_compile_nothing_new(c_env, renderer):
    for scale in (0.1, -0.2):  # two DAgger rounds, different params
        res = rollout.rollout(c_env, renderer, CAMS, OC[:2], policy=image_policy, params={"w": jnp.eye(2, 3) * scale},
                              n_steps=2, round=1)
        assert np.isfinite(res.learner_actions).all()
    assert rollout.jitted_policy(image_policy)._cache_size() == 1 and len(TRACES) == 1
    assert rollout.jitted_policy(image_policy) is rollout.jitted_policy(image_policy)


def test_interrupt_is_checked_every_control_step(c_env, renderer, monkeypatch):
    calls = []
    monkeypatch.setattr(interrupt, "check", lambda: calls.append(1))
    rollout.rollout(c_env, renderer, CAMS, OC[:1], n_steps=4, record_images=False)
    assert len(calls) == 4
    stop = iter([None, None, KeyboardInterrupt])

    def check():
        e = next(stop)
        if e:
            raise e
    monkeypatch.setattr(interrupt, "check", check)
    with pytest.raises(KeyboardInterrupt):
        rollout.rollout(c_env, renderer, CAMS, OC[:1], n_steps=10)


def test_rollout_validates_before_work(c_env, renderer):
    run = lambda **kw: rollout.rollout(c_env, renderer, CAMS, OC[:2], n_steps=2, **kw)  # noqa: E731
    with pytest.raises(ValueError, match="beta=0.5 mixes in a learner"):
        run(beta=0.5)
    with pytest.raises(ValueError, match=r"beta=1.5 must be"):
        run(policy=reach_policy, params=_params(0.1), beta=1.5)
    with pytest.raises(ValueError, match="episode id 4 appears 2 times"):
        run(episode_ids=[4, 4])
    with pytest.raises(ValueError, match="n_steps=0"):
        rollout.rollout(c_env, renderer, CAMS, OC[:2], n_steps=0)
    with pytest.raises(ValueError, match=r"shape \(2, 3\); expected \(2, 4\)"):
        run(policy=lambda p, o: o["ee_pos"])
    with pytest.raises(ValueError, match="action_noise=-0.1"):
        run(action_noise=-0.1)
    with pytest.raises(ValueError, match=r"random_steps=3 must be an int in \[0, n_steps=2\]"):
        run(random_steps=3)
    with pytest.raises(ValueError, match="no images"):
        next(run(record_images=False).episodes())


def test_rollout_runs_on_the_mjx_backend(mjx_env):
    """The same host loop drives MJX's batched step (the batch shape test_env compiles)."""
    oc = objects.sample_object_configs(4, MJX_BATCH)
    with Renderer(mjx_env.model, SIZE, SIZE, max_batch=MJX_BATCH, max_cameras=1) as r:
        res = rollout.rollout(mjx_env, r, CAMS, oc, policy=reach_policy, params=_params(0.1), beta=0.5,
                              action_noise=0.005, n_steps=3)
    assert res.states.shape == (MJX_BATCH, 3, 39) and np.isfinite(res.states).all()
    assert res.images["hand"].shape == (MJX_BATCH, 3, SIZE, SIZE, 3)
    state = mjx_env.reset(seeding.episode_keys(0, seeding.Stream.RESET, range(MJX_BATCH)), oc)
    np.testing.assert_allclose(res.states[:, 0], mjx_env.state_vector(state), atol=1e-6)
    assert 0 < res.expert_acted.mean() < 1  # beta 0.5: both acted


# --- seeding ------------------------------------------------------------------------------------------------


def test_streams_are_independent_and_keyed_by_episode_not_position():
    ids = np.arange(200)
    a = seeding.per_step(0, seeding.Stream.ACTION_NOISE, ids, 20, normal=True).ravel()
    b = seeding.per_step(0, seeding.Stream.BETA, ids, 20, normal=True).ravel()
    c = seeding.per_step(0, seeding.Stream.ACTION_NOISE, ids, 20, round=1, normal=True).ravel()
    d = seeding.per_step(1, seeding.Stream.ACTION_NOISE, ids, 20, normal=True).ravel()
    for other in (b, c, d):  # other stream, round, seed: uncorrelated (4000 samples: |r| < 0.06 at ~4 sigma)
        assert abs(np.corrcoef(a, other)[0, 1]) < 0.06
    assert abs(a.mean()) < 0.06 and abs(a.std() - 1) < 0.05
    u = seeding.per_step(0, seeding.Stream.BETA, ids, 20)
    assert u.min() >= 0 and u.max() < 1 and abs(u.mean() - 0.5) < 0.02
    # Episode 7's draws: the same alone, at another position, in a longer run.
    full = seeding.per_step(3, seeding.Stream.GRIPPER_FLIP, [5, 7, 9], 12)
    np.testing.assert_array_equal(seeding.per_step(3, seeding.Stream.GRIPPER_FLIP, [7], 5)[0], full[1, :5])
    np.testing.assert_array_equal(seeding.episode_keys(3, seeding.Stream.RESET, [7])[0],
                                  seeding.episode_keys(3, seeding.Stream.RESET, [9, 7])[1])
    with pytest.raises(ValueError, match="seed=-1"):
        seeding.stream_key(-1, seeding.Stream.RESET)


def test_camera_sampler_is_prefix_stable():
    six = cameras.sample_camera_configs(11, 6)
    for k in (1, 3, 5):
        assert cameras.sample_camera_configs(11, k) == six[:k]
    assert cameras.sample_camera_configs(jax.random.PRNGKey(11), 6) == six
    assert cameras.sample_camera_configs(12, 6) != six


def test_object_config_sampler_is_prefix_stable():
    np.testing.assert_array_equal(objects.sample_object_configs(5, 3), objects.sample_object_configs(5, 8)[:3])


def test_the_expert_alone_rolls_out_without_rendering(c_env, renderer):
    """`mjxv expert`'s path: renderer None gives the same states, labels and success as the rendered rollout."""
    seen = rollout.rollout(c_env, renderer, CAMS, OC, n_steps=6, seed=4)
    blind = rollout.rollout(c_env, None, [], OC, n_steps=6, seed=4, record_images=False)
    assert blind.images == {}
    np.testing.assert_array_equal(blind.states, seen.states)
    np.testing.assert_array_equal(blind.actions, seen.actions)
    np.testing.assert_array_equal(blind.success, seen.success)
    with pytest.raises(ValueError, match="renderer=None renders nothing"):
        rollout.rollout(c_env, None, [], OC, n_steps=2, policy=lambda p, o: o["ee_pos"], record_images=False)
    with pytest.raises(ValueError, match="renderer=None renders nothing"):
        rollout.rollout(c_env, None, [], OC, n_steps=2)


def test_expert_labels_use_the_envs_cube_size():
    import types

    from mjx_visuomotor.sim import scene

    env = types.SimpleNamespace(cfg=types.SimpleNamespace(scene=scene.SceneConfig(cube_half_size=0.02)))
    assert rollout.expert_config_for(env).cube_half_size == 0.02
    assert rollout.expert_config_for(c_env_default := types.SimpleNamespace(
        cfg=types.SimpleNamespace(scene=scene.SceneConfig()))) == expert.ExpertConfig()
    del c_env_default


def brightness_policy(params, obs):
    """Reports what it saw: xyz = (mean external pixel, mean hand pixel, 0) / 255, gripper 0."""
    m = [obs["images"][c].astype(jnp.float32).mean((1, 2, 3)) / 255 for c in ("external_0", "hand")]
    return jnp.stack([m[0], m[1], 0 * m[0], 0 * m[0]], 1)


def _seen_and_recorded(c_env, renderer, control):
    res = rollout.rollout(c_env, renderer, CAMS, OC, policy=brightness_policy, params={}, n_steps=2,
                          view_control=control)
    rec = {c: res.images[c].astype(np.float32).mean((2, 3, 4)) / 255 for c in ("external_0", "hand")}  # (B, T)
    return res.learner_actions, rec


def test_a_view_control_changes_what_the_learner_sees_and_nothing_else(c_env, renderer):
    """Shuffled: episode b is shown episode b-1's image of the same step (the batch rolled by one); blank: black.
    The recorded images, the expert's labels and the other camera stay the true ones."""
    plain, rec = _seen_and_recorded(c_env, renderer, None)
    np.testing.assert_allclose(plain[..., 0], rec["external_0"], atol=1e-5)
    np.testing.assert_allclose(plain[..., 1], rec["hand"], atol=1e-5)
    assert len(set(np.round(rec["external_0"][:, 0], 4))) == 3  # three episodes, three different pictures
    shuffled, rec_s = _seen_and_recorded(c_env, renderer, observation.ViewControl("external_0", "shuffled"))
    np.testing.assert_allclose(shuffled[..., 0], np.roll(rec_s["external_0"], 1, axis=0), atol=1e-5)
    np.testing.assert_allclose(shuffled[..., 1], rec_s["hand"], atol=1e-5)
    np.testing.assert_allclose(rec_s["external_0"][:, 0], rec["external_0"][:, 0], atol=1e-6)  # recorded: the truth
    blank, rec_b = _seen_and_recorded(c_env, renderer, observation.ViewControl("hand", "blank"))
    assert not blank[..., 1].any() and rec_b["hand"].min() > 0
    np.testing.assert_allclose(blank[..., 0], rec_b["external_0"], atol=1e-5)


def test_view_controls_refuse_what_they_cannot_do(c_env, renderer):
    with pytest.raises(ValueError, match="'top' must be 'hand' or 'external_<k>'"):
        observation.ViewControl("top")
    with pytest.raises(ValueError, match="mode 'noise' must be one of shuffled, blank"):
        observation.ViewControl("hand", "noise")
    with pytest.raises(ValueError, match="must be CAMERA:MODE"):
        observation.ViewControl.parse("external_0")
    assert observation.ViewControl.parse("external:blank") == observation.ViewControl("external_0", "blank")
    assert observation.ViewControl.parse("hand:shuffled").name == "hand_shuffled"
    shuffle = observation.ViewControl("external_0")
    with pytest.raises(ValueError, match="at least 2 episodes in a batch"):
        rollout.rollout(c_env, renderer, CAMS, OC[:1], policy=brightness_policy, params={}, n_steps=1,
                        view_control=shuffle)
    with pytest.raises(ValueError, match="policy is None"):
        rollout.rollout(c_env, renderer, CAMS, OC, n_steps=1, view_control=shuffle)
    with pytest.raises(ValueError, match="no 'external_1' images"):
        observation.ViewControl("external_1").apply({"images": {"hand": np.zeros((2, 4, 4, 3), np.uint8)}})


def _hand_policy(params, obs):
    """Reads the hand camera only: the hand image's brightness shifts the target."""
    feat = obs["images"]["hand"].astype(jnp.float32).mean((1, 2, 3))[:, None] / 255
    xyz = obs["ee_pos"] + feat * params["w"][0]
    return jnp.concatenate([xyz, jnp.full_like(obs["gripper"], 0.2)], axis=-1)


def test_a_policy_that_names_its_cameras_gets_only_those_rendered_with_the_same_pixels(c_env, renderer, monkeypatch):
    """Without recording, a policy with `cameras` (as `policy.make_act` sets) is shown only those cameras: the
    others are not drawn (the renderer's draw mask), and the episode is exactly the one rendered in full."""
    def hand_only(params, obs):
        assert set(obs["images"]) == {"hand"}
        return _hand_policy(params, obs)

    hand_only.cameras = ("hand",)
    draws = []
    render = renderer.render
    monkeypatch.setattr(renderer, "render", lambda *a, **k: draws.append(k.get("draw")) or render(*a, **k))
    run = functools.partial(rollout.rollout, c_env, renderer, CAMS, OC, params=_params(0.3), n_steps=6,
                            record_images=False)
    mine, full = run(policy=hand_only), run(policy=_hand_policy)
    assert draws == [[False, True]] * 6 + [None] * 6  # views: external_0, hand
    np.testing.assert_array_equal(mine.learner_actions, full.learner_actions)
    np.testing.assert_array_equal(mine.states, full.states)
    assert not np.allclose(full.learner_actions[:, 0, :3], full.ee_pos[:, 0])  # the hand image moved it
    def named(params, obs):
        return _hand_policy(params, obs)

    named.cameras = ("hand",)
    recorded = run(policy=named, record_images=True)
    assert set(recorded.images) == {"hand", "external_0"} and draws[-1] is None  # recording renders every camera
    np.testing.assert_array_equal(recorded.learner_actions, full.learner_actions)
    hand_only.cameras = ("external_1",)
    with pytest.raises(ValueError, match=r"reads camera\(s\) \['external_1'\], but the rollout has 1 external"):
        run(policy=hand_only)
