"""The policy (`learn.policy`): act inside the batched rollout, BC gradients, the frozen-policy adaptation split."""

import jax
import numpy as np
import optax
import pytest

from mjx_visuomotor import cameras, rollout
from mjx_visuomotor.learn import nets, policy
from mjx_visuomotor.render import Renderer
from mjx_visuomotor.sim import objects

SIZE = 84
KEY = jax.random.PRNGKey(0)
# Two ResNet stages of one block each: every kind of layer of the ResNet-18 topology, at a fraction of its compile
# time (the full topology's parameter count is pinned in test_nets.py).
GN = nets.EncoderConfig(width=4, groups=2, stage_sizes=(1, 1))
# hand: GroupNorm + average pooling; external: BatchNorm + spatial softmax with a learned temperature.
MIXED = policy.PolicyConfig(encoder=GN, hidden=(16,), encoder_overrides={"external": nets.EncoderConfig(
    width=4, norm="batch", head="spatial_softmax", keypoints=4, learnable_temperature=True, stage_sizes=(1, 1))})


def _batch(b, seed=0, size=SIZE):
    rng = np.random.default_rng(seed)
    return {"images": {c: rng.integers(0, 256, (b, size, size, 3), dtype=np.uint8) for c in ("hand", "external_0")},
            "ee_pos": rng.uniform([0.3, -0.2, 0.05], [0.7, 0.2, 0.3], (b, 3)).astype(np.float32),
            "gripper": rng.uniform(0, 0.04, (b, 1)).astype(np.float32),
            "actions": np.concatenate([rng.uniform([0.3, -0.2, 0.02], [0.7, 0.2, 0.3], (b, 3)),
                                       (np.arange(b) % 2)[:, None]], 1).astype(np.float32)}


def _leaves(tree):
    return {jax.tree_util.keystr(p): np.asarray(a) for p, a in jax.tree_util.tree_leaves_with_path(tree)}


def test_params_are_one_pytree_per_encoder_plus_the_head():
    params = policy.init(KEY, MIXED)
    assert set(params) == {"encoders", "head"} and list(params["encoders"]) == ["hand", "external"]
    assert set(params["encoders"]["hand"]) == {"params"}
    assert set(params["encoders"]["external"]) == {"params", "batch_stats"}
    assert MIXED.input_dim == 8 + 2 * 4 + 4  # hand avgpool (2w after 2 stages), external keypoints (2K), ee, gripper
    assert params["head"]["hidden0"]["kernel"].shape == (MIXED.input_dim, 16)
    assert params["head"]["out"]["kernel"].shape == (16, 4)


def test_bc_gradients_reach_every_parameter_and_never_the_statistics():
    params = policy.init(KEY, MIXED)
    grad_fn = jax.jit(jax.grad(lambda p, b: policy.loss(p, b, MIXED, train=True), has_aux=True))
    grads, aux = grad_fn(params, _batch(4))
    mask = _leaves(policy.trainable_mask(params))
    g = _leaves(grads)
    assert set(g) == set(mask) and sum(not m for m in mask.values()) > 0
    for name, m in mask.items():
        assert bool(np.any(g[name] != 0)) == m, f"{name}: gradient {'missing' if m else 'on a statistic'}"
    # train=True: BatchNorm statistics come back as a value for the external encoder only.
    assert list(aux["batch_stats"]) == ["external"]
    new = policy.with_batch_stats(params, aux["batch_stats"])
    assert all(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(new["encoders"]["external"]["batch_stats"]),
                                                        jax.tree.leaves(params["encoders"]["external"]["batch_stats"])))
    assert new["head"] is params["head"] and new["encoders"]["hand"] is params["encoders"]["hand"]
    assert set(aux["metrics"]) == {"loss", "xyz_mse", "gripper_bce", "xyz_error_m", "gripper_accuracy"}


def test_adaptation_changes_the_external_encoder_only():
    """The frozen policy: a gradient + Adam step on the external encoder's parameters, with the rest of the policy
    passed in as the frozen pytree (`meta.split_encoder`), leaves the head, the hand encoder and BatchNorm
    statistics bit-identical, while every external weight moves."""
    from mjx_visuomotor.learn import meta

    params = policy.init(KEY, MIXED)
    before = _leaves(params)
    theta, frozen = meta.split_encoder(params, "external")
    assert set(frozen["policy"]["encoders"]) == {"hand"} and "batch_stats" in frozen["encoder_state"]
    tx = optax.adam(1e-2)
    opt = tx.init(theta)

    def loss(theta, frozen, batch):
        frozen = jax.lax.stop_gradient(frozen)
        return policy.loss(meta.join_encoder(theta, frozen, "external"), batch, MIXED, train=False)[0]

    @jax.jit
    def step(theta, opt, frozen, batch):
        value, g = jax.value_and_grad(loss)(theta, frozen, batch)
        updates, opt = tx.update(g, opt, theta)
        return optax.apply_updates(theta, updates), opt, value

    batch = _batch(3, seed=1)
    values = []
    for _ in range(3):
        theta, opt, v = step(theta, opt, frozen, batch)
        values.append(float(v))
    after = _leaves(meta.join_encoder(theta, frozen, "external"))
    assert set(after) == set(before)
    for name, a in after.items():
        if "'external'" in name and "batch_stats" not in name:
            assert not np.array_equal(a, before[name]), f"{name} did not adapt"
        else:
            np.testing.assert_array_equal(a, before[name], err_msg=f"{name} changed during adaptation")
    assert values[-1] < values[0]
    with pytest.raises(ValueError, match="no encoder 'side'"):
        meta.split_encoder(params, "side")
    with pytest.raises(ValueError, match="already holds an encoder 'hand'"):
        meta.join_encoder(theta, frozen, "hand")


def test_a_tiny_bc_fit_makes_the_loss_fall():
    """Four samples with the same end effector and gripper: only the images tell their labels apart, so the
    encoders must learn, not just the head."""
    cfg = policy.PolicyConfig(encoder=GN, hidden=(32,))
    params = policy.init(KEY, cfg, image_size=48)
    batch = _batch(4, seed=2, size=48)
    batch["ee_pos"][:], batch["gripper"][:] = batch["ee_pos"][0], batch["gripper"][0]
    tx = optax.adam(3e-3)
    opt = tx.init(params)

    @jax.jit
    def step(params, opt):
        (_, aux), g = jax.value_and_grad(policy.loss, has_aux=True)(params, batch, cfg, train=True)
        updates, opt = tx.update(g, opt, params)
        return optax.apply_updates(params, updates), opt, aux["metrics"]

    history = []
    for _ in range(80):
        params, opt, m = step(params, opt)
        history.append({k: float(v) for k, v in m.items()})
    first, last = history[0], history[-1]
    assert last["loss"] < 0.05 * first["loss"], (first, last)
    assert last["gripper_accuracy"] == 1.0 and last["xyz_error_m"] < 0.02 < first["xyz_error_m"], (first, last)


def test_act_runs_inside_the_rollout_and_compiles_once(c_env):
    cfg = policy.PolicyConfig(encoder=GN, hidden=(8,))
    act = policy.make_act(cfg)
    assert policy.make_act(policy.PolicyConfig(encoder=GN, hidden=(8,))) is act  # equal configs, one function
    oc = objects.canonical_object_configs()[:2]
    results = []
    with Renderer(c_env.model, SIZE, SIZE, workers=1) as renderer:
        for seed in (0, 1):  # two param sets, e.g. two DAgger rounds
            params = policy.init(jax.random.PRNGKey(seed), cfg)
            res = rollout.rollout(c_env, renderer, [cameras.BASELINE], oc, policy=act, params=params, n_steps=2)
            results.append((params, res))
    assert rollout.jitted_policy(act)._cache_size() == 1
    for params, res in results:
        a = res.learner_actions
        assert a.shape == (2, 2, 4) and np.isfinite(a).all() and set(np.unique(a[..., 3])) <= {0.0, 1.0}
        obs = {"images": {c: v[:, 1] for c, v in res.images.items()}, "ee_pos": res.ee_pos[:, 1],
               "gripper": res.gripper[:, 1]}
        np.testing.assert_allclose(a[:, 1], rollout.jitted_policy(act)(params, obs), atol=1e-5)
    assert not np.allclose(results[0][1].learner_actions, results[1][1].learner_actions)
    # What the rollout recorded is a loader-shaped batch: the BC loss takes it as it is.
    res = results[0][1]
    batch = {"images": {c: v.reshape(-1, SIZE, SIZE, 3) for c, v in res.images.items()},
             "ee_pos": res.ee_pos.reshape(-1, 3), "gripper": res.gripper.reshape(-1, 1),
             "actions": res.actions.reshape(-1, 4)}
    value, aux = jax.jit(policy.loss, static_argnums=2)(results[0][0], batch, cfg)
    assert np.isfinite(value) and aux["batch_stats"] == {}


def test_bad_observations_are_refused_naming_what_is_wrong():
    cfg = policy.PolicyConfig(encoder=GN, hidden=(8,))
    params = jax.eval_shape(lambda k: policy.init(k, cfg), KEY)
    obs = _batch(2)
    act = policy.make_act(cfg)
    with pytest.raises(ValueError, match=r"lacks camera\(s\) \['external_0'\] .* it has \['hand'\]"):
        act(params, {**obs, "images": {"hand": obs["images"]["hand"]}})
    with pytest.raises(ValueError, match=r"obs\['ee_pos'\] has shape \(2, 2\); expected \(2, 3\)"):
        act(params, {**obs, "ee_pos": obs["ee_pos"][:, :2]})
    with pytest.raises(ValueError, match=r"obs\['images'\]\['hand'\] must be uint8 .* got float32"):
        act(params, {**obs, "images": {**obs["images"], "hand": obs["images"]["hand"].astype(np.float32)}})
    with pytest.raises(ValueError, match=r"batch\['actions'\] has shape \(2, 3\)"):
        policy.loss(params, {**obs, "actions": obs["actions"][:, :3]}, cfg)
    with pytest.raises(ValueError, match="'actions'"):
        policy.loss(params, {k: v for k, v in obs.items() if k != "actions"}, cfg)


@pytest.mark.parametrize("kwargs,match", [
    ({"hidden": (0,)}, r"hidden=\(0,\)"),
    ({"xyz_weight": -1.0}, r"xyz_weight=-1.0"),
    ({"xyz_weight": 0.0, "gripper_weight": 0.0}, "both 0"),
    ({"cameras": {"side": "hand"}}, r"observation key 'side'"),
    ({"cameras": {"hand": "a-b"}}, r"encoder name 'a-b'"),
    ({"cameras": {"hand": "x", "external_0": "x"}}, "one encoder per camera"),
    ({"cameras": {}}, "at least one camera"),
    ({"encoder_overrides": {"wrist": GN}}, r"'wrist' is not an encoder"),
    ({"encoder_overrides": {"hand": 4}}, r"encoder_overrides\['hand'\] must be a nets.EncoderConfig"),
    ({"encoder": 64}, "must be a nets.EncoderConfig"),
])
def test_config_is_validated_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        policy.PolicyConfig(**kwargs)


def test_config_mappings_become_hashable_pairs():
    cfg = policy.PolicyConfig(cameras={"external_1": "external", "hand": "hand"}, encoder_overrides={"hand": GN})
    assert cfg.cameras == (("external_1", "external"), ("hand", "hand"))
    assert cfg.encoder_config("hand") is GN and cfg.encoder_config("external") == nets.EncoderConfig()
    assert hash(cfg) == hash(policy.PolicyConfig(cameras=cfg.cameras, encoder_overrides=cfg.encoder_overrides))


def test_a_loaded_policy_refuses_frames_of_another_size_before_any_work():
    """The pooled heads run at any resolution, so without `image_size` a wrong size would give wrong actions."""
    from mjx_visuomotor.learn import scoring

    free = policy.PolicyConfig(encoder=GN, hidden=(8,))
    cfg = policy.PolicyConfig(encoder=GN, hidden=(8,), image_size=SIZE)
    params = policy.init(KEY, cfg)
    assert jax.tree.structure(params) == jax.tree.structure(policy.init(KEY, free, SIZE))
    small = {k: v for k, v in _batch(2, size=64).items() if k != "actions"}
    assert jax.eval_shape(policy.make_act(free), params, small).shape == (2, 4)  # what the check is for
    assert jax.eval_shape(policy.make_act(cfg), params, {k: v for k, v in _batch(2).items()
                                                          if k != "actions"}).shape == (2, 4)
    with pytest.raises(ValueError, match=r"obs\['images'\]\['hand'\] is 64x64 pixels; this policy was trained on "
                                         r"84x84 frames"):
        policy.make_act(cfg)(params, small)
    with pytest.raises(ValueError, match="64x64"):
        policy.loss(params, _batch(2, size=64), cfg)
    with pytest.raises(ValueError, match=r"image_size=64 but this policy was trained on 84x84"):
        scoring.closed_loop_success(params, cfg, cameras.BASELINE, 2, image_size=64)
    with pytest.raises(ValueError, match=r"image_size=\(64, 64\) but PolicyConfig.image_size=84"):
        policy.init(KEY, cfg, (64, 64))
    for bad in (0, 8.5, True, "84"):
        with pytest.raises(ValueError, match=r"PolicyConfig.image_size="):
            policy.PolicyConfig(image_size=bad)
    assert policy.config_from_dict(policy.config_to_dict(cfg)) == cfg
    assert "image_size" not in policy.config_to_dict(free)  # configs saved before the field read back unchanged
