"""Environment behaviour on both backends: determinism, batching, bad input, controller accuracy."""

import jax
import numpy as np
import pytest

from mjx_visuomotor.sim import controller, env as envm, expert, objects


def _configs(n, seed=0):
    return objects.sample_object_configs(seed, n)


def test_c_backend_is_deterministic(c_env):
    oc = _configs(8, seed=5)
    runs = [envm.rollout(c_env, c_env.reset(jax.random.PRNGKey(3), oc), expert.expert_action, 30)[0].qpos
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0], runs[1])


def test_reset_is_deterministic_in_its_key(c_env):
    oc = _configs(3)
    a = c_env.reset(jax.random.PRNGKey(1), oc)
    b = c_env.reset(jax.random.PRNGKey(1), oc)
    c = c_env.reset(jax.random.PRNGKey(2), oc)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert not np.allclose(a.qpos[:, :7], c.qpos[:, :7])
    np.testing.assert_allclose(a.cube_pos[:, :2], oc[:, :2], atol=1e-6)
    np.testing.assert_allclose(a.target_pos[:, :2], oc[:, 3:], atol=1e-6)
    assert a.step.tolist() == [0, 0, 0] and not np.any(a.success)


@pytest.mark.parametrize("bad, match", [
    (np.zeros((2, 3)), r"shape \(2, 4\)"),
    (np.zeros((3, 4)), r"shape \(2, 4\)"),
    (np.array([[0.5, 0, 0.2, 0], [0.5, np.nan, 0.2, 0]]), "environment 1 has a non-finite component 1"),
    (np.array([[np.inf, 0, 0.2, 0], [0.5, 0, 0.2, 0]]), "environment 0"),
])
def test_bad_actions_get_a_clear_error(c_env, bad, match):
    s = c_env.reset(jax.random.PRNGKey(0), _configs(2))
    with pytest.raises(ValueError, match=match):
        c_env.step(s, bad)


def test_out_of_workspace_actions_are_clipped():
    a = np.array([[5.0, -5.0, -1.0, 0.7], [0.5, 0.0, 0.2, 0.2]], np.float32)
    c = np.asarray(controller.clip_action(a))
    np.testing.assert_allclose(c[0, :3], [controller.WORKSPACE_HIGH[0], controller.WORKSPACE_LOW[1],
                                          controller.WORKSPACE_LOW[2]])
    assert c[0, 3] == 1.0 and c[1, 3] == 0.0


def test_bad_env_config_is_rejected():
    with pytest.raises(ValueError, match="backend='bullet'"):
        envm.EnvConfig(backend="bullet")
    with pytest.raises(ValueError, match="control_hz=30"):
        envm.EnvConfig(control_hz=30)  # 1/(30*0.005) is not an integer number of substeps


def test_batch_equals_per_env_c(c_env):
    oc = _configs(4, seed=5)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    batch, traj = envm.rollout(c_env, c_env.reset(keys, oc), expert.expert_action, 25)
    for i in range(4):
        one, _ = envm.rollout(c_env, c_env.reset(keys[i:i + 1], oc[i:i + 1]), expert.expert_action, 25)
        # Equal up to float32 rounding in the (XLA-compiled, batch-size-specialised) controller.
        np.testing.assert_allclose(one.qpos[0], batch.qpos[i], atol=1e-5)


def test_controller_reaches_a_grid_of_targets_within_1cm(c_env):
    xs, ys, zs = np.linspace(0.3, 0.7, 3), np.linspace(-0.25, 0.25, 3), np.linspace(0.05, 0.35, 3)
    grid = np.array(np.meshgrid(xs, ys, zs, indexing="ij")).reshape(3, -1).T
    actions = np.concatenate([grid, np.zeros((len(grid), 1))], 1).astype(np.float32)
    oc = np.tile(objects.canonical_object_configs()[:1], (len(grid), 1))
    oc[:, 3:] = [0.62, -0.2]  # target square away from the grid's low points; the cube stays on the table
    s = c_env.reset(jax.random.PRNGKey(0), oc)
    for _ in range(40):
        s = c_env.step(s, actions)
    err = np.linalg.norm(np.asarray(s.ee_pos) - grid, axis=1)
    assert err.max() < 0.01, f"max reach error {err.max():.4f} m at {grid[err.argmax()]}"


def test_expert_solves_the_canonical_set_and_random_configs_c(c_env):
    oc = np.concatenate([objects.canonical_object_configs(), objects.sample_object_configs(123, 200)])
    final, traj = envm.rollout(c_env, c_env.reset(jax.random.PRNGKey(0), oc), expert.expert_action)
    success = np.asarray(final.success)
    assert success[:20].all(), f"canonical failures: {np.where(~success[:20])[0]}"
    assert success[20:].mean() >= 0.95, f"random success {success[20:].mean():.3f}"
    assert traj["lifted"][:, :20].any(axis=0).all()  # every canonical episode lifts the cube >= 10 cm


def test_expert_is_a_function_of_the_state_only(c_env):
    s = c_env.reset(jax.random.PRNGKey(0), _configs(2))
    for _ in range(12):
        s = c_env.step(s, np.asarray(expert.expert_action(s)))
    a = np.asarray(expert.expert_action(s))
    b = np.asarray(expert.expert_action(s.replace(step=np.full_like(np.asarray(s.step), 999))))
    np.testing.assert_array_equal(a, b)


def test_state_vector_restores_the_simulator(c_env):
    import mujoco

    s = c_env.reset(jax.random.PRNGKey(0), _configs(2))
    for _ in range(10):
        s = c_env.step(s, np.asarray(expert.expert_action(s)))
    vec = c_env.state_vector(s)
    assert vec.shape == (2, mujoco.mj_stateSize(c_env.model, envm.STATE_SPEC))
    d = mujoco.MjData(c_env.model)
    mujoco.mj_setState(c_env.model, d, vec[1], envm.STATE_SPEC)
    mujoco.mj_kinematics(c_env.model, d)
    np.testing.assert_allclose(d.qpos, s.qpos[1])
    np.testing.assert_allclose(d.mocap_pos[0], s.target_pos[1])


# ---------------------------------------------------------------------------------------------- MJX


@pytest.mark.slow
def test_mjx_batch_equals_per_env_and_does_not_recompile(mjx_env):
    oc = _configs(3, seed=7)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    s = mjx_env.reset(keys, oc)
    a = np.asarray(expert.expert_action(s))
    s1 = mjx_env.step(s, a)
    s2 = mjx_env.step(s1, np.asarray(expert.expert_action(s1)))
    assert mjx_env.step_batch._cache_size() == 1, "steady-state steps must not recompile"
    one = jax.jit(mjx_env.step_one)
    for i in range(3):
        si = jax.tree_util.tree_map(lambda x: x[i], s)
        np.testing.assert_allclose(one(si, a[i]).qpos, s1.qpos[i], atol=1e-5)
    assert np.asarray(s2.step).tolist() == [2, 2, 2]
    import mujoco

    vec = mjx_env.state_vector(s2)  # restores the same simulator state in C MuJoCo (e.g. to re-render)
    d = mujoco.MjData(mjx_env.model)
    mujoco.mj_setState(mjx_env.model, d, vec[2], envm.STATE_SPEC)
    np.testing.assert_allclose(d.qpos, s2.qpos[2], atol=1e-6)
    np.testing.assert_allclose(d.mocap_pos[0], s2.target_pos[2], atol=1e-6)


@pytest.mark.slow
def test_mjx_batch_of_256_does_not_hang(mjx_env):
    oc = objects.sample_object_configs(1, 256)
    s = mjx_env.reset(jax.random.PRNGKey(0), oc)
    s = mjx_env.step(s, np.asarray(expert.expert_action(s)))
    assert np.isfinite(np.asarray(s.qpos)).all() and s.qpos.shape == (256, 16)


@pytest.mark.slow
def test_mjx_expert_success_and_parity_with_c(c_env, mjx_env):
    """MJX: expert solves the canonical 20 and >= 95% of 200 random configs; on the canonical set both
    backends give the same closed-loop outcome (same success; final end-effector and cube positions close)."""
    oc = np.concatenate([objects.canonical_object_configs(), objects.sample_object_configs(123, 200)])
    keys = jax.random.split(jax.random.PRNGKey(0), len(oc))
    fin_m, traj_m = envm.rollout(mjx_env, mjx_env.reset(keys, oc), expert.expert_action)
    success = np.asarray(fin_m.success)
    assert success[:20].all(), f"MJX canonical failures: {np.where(~success[:20])[0]}"
    assert success[20:].mean() >= 0.95, f"MJX random success {success[20:].mean():.3f}"
    oc = oc[:20]
    fin_c, traj_c = envm.rollout(c_env, c_env.reset(keys[:20], oc), expert.expert_action)
    fin_m = jax.tree_util.tree_map(lambda x: x[:20], fin_m)
    traj_m = {k: v[:, :20] for k, v in traj_m.items()}
    np.testing.assert_array_equal(np.asarray(fin_m.success), np.asarray(fin_c.success))
    cube = np.linalg.norm(np.asarray(fin_m.cube_pos) - np.asarray(fin_c.cube_pos), axis=1)
    ee = np.linalg.norm(np.asarray(fin_m.ee_pos) - np.asarray(fin_c.ee_pos), axis=1)
    # Contact-rich grasps can diverge between the engines (float32 MJX vs float64 C, different box-box contact
    # generation). Measured on the canonical 20: final positions median 0.3 mm, 80% within 0.8 mm, max 8.9 mm.
    for dev in (cube, ee):
        assert np.median(dev) < 0.003 and np.quantile(dev, 0.8) < 0.005 and dev.max() < 0.02, np.round(dev, 4)
    # Before the first grasp both follow the same path (no contact yet): within a few mm.
    early = np.linalg.norm(traj_m["ee_pos"][:10] - traj_c["ee_pos"][:10], axis=-1)
    assert early.max() < 0.002, early.max()
