"""Environment behaviour on both backends: determinism, batching, bad input, controller accuracy."""

import jax
import numpy as np
import pytest

from mjx_visuomotor.sim import controller, env as envm, expert, objects
from conftest import MJX_BATCH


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


def test_mjx_batch_equals_per_env_and_does_not_recompile(mjx_env):
    oc = _configs(MJX_BATCH, seed=7)
    keys = jax.random.split(jax.random.PRNGKey(0), MJX_BATCH)
    s = mjx_env.reset(keys, oc)
    a = np.asarray(expert.expert_action(s))
    s1 = mjx_env.step(s, a)
    s2 = mjx_env.step(s1, np.asarray(expert.expert_action(s1)))
    # Each env's step is its own: env i stepped in a batch of copies of itself (no neighbours to mix with) gives
    # what it gave beside the others. Same batch shape, so this also checks that no step recompiles.
    for i in (0, 1, MJX_BATCH - 1):
        copies = np.full(MJX_BATCH, i)
        alone = mjx_env.step(jax.tree_util.tree_map(lambda x: x[copies], s), a[copies])
        for j in (0, MJX_BATCH - 1):
            np.testing.assert_allclose(alone.qpos[j], s1.qpos[i], atol=1e-5)
        assert not np.allclose(alone.qpos[0], s1.qpos[(i + 1) % MJX_BATCH])  # the envs differ: the check can fail
    assert mjx_env.step_batch._cache_size() == 1, "steady-state steps must not recompile"
    assert np.asarray(s2.step).tolist() == [2] * MJX_BATCH
    import mujoco

    vec = mjx_env.state_vector(s2)  # restores the same simulator state in C MuJoCo (e.g. to re-render)
    d = mujoco.MjData(mjx_env.model)
    mujoco.mj_setState(mjx_env.model, d, vec[2], envm.STATE_SPEC)
    np.testing.assert_allclose(d.qpos, s2.qpos[2], atol=1e-6)
    np.testing.assert_allclose(d.mocap_pos[0], s2.target_pos[2], atol=1e-6)


def test_mjx_expert_on_a_batch_succeeds_and_matches_c(c_env, mjx_env):
    """MJX on 64 envs at once: the expert solves >= 19 of the canonical 20 and >= 95% of 44 random configs; on the
    canonical set both backends give the same closed-loop outcome on >= 19 of 20 (same success; final end-effector
    and cube positions close), and every one the same path up to the first grasp.

    Why one in 20 may differ: a float32 grasp is sensitive to rounding. Measured 2026-12-24 on an AMD EPYC family 26
    (AVX-512) under the tests' `--xla_backend_optimization_level=0`, canonical config 0's grasp ejected the cube in
    MJX (it came to rest at (0.16, -0.08) m, C placed it); at the default level it is placed. On the machines before,
    all 20 matched."""
    oc = np.concatenate([objects.canonical_object_configs(), objects.sample_object_configs(123, MJX_BATCH - 20)])
    keys = jax.random.split(jax.random.PRNGKey(0), len(oc))
    fin_m, traj_m = envm.rollout(mjx_env, mjx_env.reset(keys, oc), expert.expert_action)
    assert np.isfinite(np.asarray(fin_m.qpos)).all() and fin_m.qpos.shape == (MJX_BATCH, 16)
    success = np.asarray(fin_m.success)
    assert success[:20].sum() >= 19, f"MJX canonical failures: {np.where(~success[:20])[0]}"
    assert success[20:].mean() >= 0.95, f"MJX random success {success[20:].mean():.3f}"
    oc = oc[:20]
    fin_c, traj_c = envm.rollout(c_env, c_env.reset(keys[:20], oc), expert.expert_action)
    fin_m = jax.tree_util.tree_map(lambda x: x[:20], fin_m)
    traj_m = {k: v[:, :20] for k, v in traj_m.items()}
    assert np.asarray(fin_c.success).all(), "the C backend solves the canonical 20"
    same = np.asarray(fin_m.success) == np.asarray(fin_c.success)
    assert same.sum() >= 19, f"MJX and C end differently on canonical configs {np.where(~same)[0]}"
    cube = np.linalg.norm(np.asarray(fin_m.cube_pos) - np.asarray(fin_c.cube_pos), axis=1)[same]
    ee = np.linalg.norm(np.asarray(fin_m.ee_pos) - np.asarray(fin_c.ee_pos), axis=1)[same]
    # Contact-rich grasps can diverge between the engines (float32 MJX vs float64 C, different box-box contact
    # generation). Measured on the canonical 20: final positions median 0.3 mm, 80% within 0.8 mm, max 8.9 mm
    # (11.7 mm for canonical 0 on the family 26 machine at the default optimisation level).
    for dev in (cube, ee):
        assert np.median(dev) < 0.003 and np.quantile(dev, 0.8) < 0.005 and dev.max() < 0.02, np.round(dev, 4)
    # Before the first grasp both follow the same path (no contact yet): within a few mm.
    early = np.linalg.norm(traj_m["ee_pos"][:10] - traj_c["ee_pos"][:10], axis=-1)
    assert early.max() < 0.002, early.max()


# ---------------------------------------------------------------------------------- expert thresholds

H = 0.025  # the scene's cube half-size
# (TCP, cube centre, target xy, finger opening) -> the default action, then (changed thresholds, action).
# Expected actions are worked out by hand from the phase rules in `expert.expert_action`.
G = H - 0.015  # the open hand's grasp height: `grasp_depth` below the centre of a cube on the table
EXPERT_CASES = {
    "approach funnel": (((0.532, 0, 0.30), (0.5, 0, H), (0.5, 0.2), 0.04), (0.5, 0, G + 0.05, 0), [
        ({"funnel_width": 0.02}, (0.5, 0, G + 0.1, 0)),
        ({"funnel_dead_zone": 0.032}, (0.5, 0, G, 0)),
        ({"hover_height": 0.2}, (0.5, 0, G + 0.1, 0)),
        ({"grasp_depth": 0.0}, (0.5, 0, H + 0.05, 0))]),
    "low and far: rise first": (((0.55, 0, 0.05), (0.5, 0, H), (0.5, 0.2), 0.04), (0.55, 0, H + 0.1, 0), [
        ({"far_xy": 0.06}, (0.5, 0, G + 0.095, 0)),
        ({"low_z": 0.02}, (0.5, 0, G + 0.095, 0))]),
    "holding: lift": (((0.505, 0, H + 0.005), (0.5, 0, H), (0.5, 0.2), H + 0.001), (0.505, 0, 0.16, 1), [
        ({"hold_x": 0.004}, (0.5, 0, G, 1)),  # not holding, but at the grasp: close
        ({"hold_z": 0.001}, (0.5, 0, G, 1)),
        ({"hold_opening_margin": 0.0005}, (0.5, 0, G, 1)),
        ({"carry_height": 0.2}, (0.505, 0, 0.2, 1)),
        ({"regrasp_x": 0.004}, (0.505, 0, H + 0.005, 0))]),  # held too far off-centre: open, grasp again
    "holding off-centre across the pads: lift": (((0.5, 0.01, H), (0.5, 0, H), (0.5, 0.2), H), (0.5, 0.01, 0.16, 1), [
        ({"hold_y": 0.005}, (0.5, 0, G, 1))]),
    "holding high: carry": (((0.5, 0, 0.14), (0.5, 0, 0.14), (0.5, 0.2), H), (0.5, 0.2, 0.16, 1), [
        ({"carry_margin": 0.01}, (0.5, 0, 0.16, 1))]),
    "at carry height near the target: carry": (((0.5, 0, 0.14), (0.5, 0, 0.14), (0.5, 0.03), H),
                                               (0.5, 0.03, 0.16, 1), [
        ({"place_tolerance": 0.04}, (0.5, 0.03, H - 0.004, 1))]),  # over the target: lower
    "held below carry height near the target: keep lowering": (((0.5, 0, 0.08), (0.5, 0, 0.08), (0.5, 0.03), H),
                                                               (0.5, 0.03, H - 0.004, 1), [
        ({"lower_tolerance": 0.02}, (0.5, 0, 0.16, 1))]),  # too far off: lift back to carry height
    "placed: retreat": (((0.5, 0, 0.1), (0.5, 0, H), (0.5, 0.02), 0.04), (0.5, 0, H + 0.15, 0), [
        ({"retreat_extra": 0.02}, (0.5, 0, H + 0.12, 0)),
        ({"placed_xy": 0.015}, (0.5, 0, G, 0))]),
    "placed, cube slightly raised": (((0.5, 0, 0.1), (0.5, 0, H + 0.004), (0.5, 0.02), 0.04),
                                     (0.5, 0, H + 0.154, 0), [({"on_table_margin": 0.002}, (0.5, 0, G, 0))]),
    "held over the target: lower": (((0.5, 0, 0.033), (0.5, 0, 0.033), (0.5, 0.005), H), (0.5, 0.005, 0.021, 1), [
        ({"placed_hand_margin": 0.015}, (0.5, 0, 0.033, 0)),  # placed: release where it is
        ({"press_depth": 0.0}, (0.5, 0, 0.033, 0)),
        ({"lower_tolerance": 0.004}, (0.5, 0, 0.16, 1))]),  # not over the target: lift
    "held just above the table: slow down": (((0.5, 0, 0.04), (0.5, 0, 0.04), (0.5, 0.005), H),
                                             (0.5, 0.005, 0.028, 1), [
        ({"slow_zone": 0.01}, (0.5, 0.005, 0.021, 1)),
        ({"slow_step": 0.005}, (0.5, 0.005, 0.035, 1))]),
    # Cube held 2 cm above the TCP: the hand cannot go below the controller's lowest TCP target (1.5 cm), so
    # "placed" is measured from there, and the cube is released a few mm above the table.
    "held high in the fingers at the floor: release": (((0.5, 0, 0.02), (0.5, 0, 0.04), (0.5, 0.005), H),
                                                        (0.5, 0, 0.02, 0), [
        ({"placed_hand_margin": 0.004}, (0.5, 0.005, 0.015, 1))]),
    "at the grasp: close": (((0.505, 0, 0.03), (0.5, 0, H), (0.5, 0.2), 0.04), (0.5, 0, G, 1), [
        ({"xy_tolerance": 0.004}, (0.5, 0, G, 0)),
        ({"z_tolerance": 0.004}, (0.5, 0, G, 0))]),
}


def _expert(state, **changes):
    import dataclasses
    import types

    ee, cube, target, opening = state
    s = types.SimpleNamespace(ee_pos=np.array([ee], np.float32), cube_pos=np.array([cube], np.float32),
                              target_pos=np.array([[*target, 0.0]], np.float32),
                              gripper=np.array([opening], np.float32))
    return np.asarray(expert.expert_action(s, dataclasses.replace(expert.ExpertConfig(), **changes)))[0]


@pytest.mark.parametrize("case, change", [(c, i) for c, v in EXPERT_CASES.items() for i in range(len(v[2]))])
def test_each_expert_threshold_moves_the_action_where_expected(case, change):
    state, default, changes = EXPERT_CASES[case]
    np.testing.assert_allclose(_expert(state), default, atol=1e-6, err_msg="default thresholds")
    fields, expected = changes[change]
    np.testing.assert_allclose(_expert(state, **fields), expected, atol=1e-6, err_msg=str(fields))


def test_every_expert_threshold_is_exercised():
    import dataclasses

    tested = {k for v in EXPERT_CASES.values() for fields, _ in v[2] for k in fields}
    untested = {f.name for f in dataclasses.fields(expert.ExpertConfig)} - tested - {"cube_half_size"}
    assert not untested, f"ExpertConfig fields without a behavioural test: {sorted(untested)}"


@pytest.mark.parametrize("field, value, match", [
    ("hold_x", 0.0, r"ExpertConfig.hold_x=0.0 must be a finite number > 0"),
    ("press_depth", -0.001, r"press_depth=-0.001 must be a finite number >= 0"),
    ("carry_height", float("nan"), "carry_height=nan"),
    ("funnel_width", "0.02", "funnel_width='0.02'"),
])
def test_bad_expert_config_is_rejected(field, value, match):
    with pytest.raises(ValueError, match=match):
        expert.ExpertConfig(**{field: value})
    expert.ExpertConfig(press_depth=0.0, funnel_dead_zone=0.0)  # zero is fine where it means "none"


# ------------------------------------------------------------------------------------ backends, env_args


def test_mjx_chunk_applies_on_cpu_only_unless_given(monkeypatch):
    assert envm.EnvConfig().mjx_chunk is None
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert envm.EnvConfig().resolved_mjx_chunk() == envm.CPU_MJX_CHUNK == 64
    assert envm.EnvConfig(mjx_chunk=16).resolved_mjx_chunk() == 16
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert envm.EnvConfig().resolved_mjx_chunk() is None  # a GPU batch of 4096 runs as one vmap
    assert envm.EnvConfig(mjx_chunk=16).resolved_mjx_chunk() == 16


@pytest.mark.parametrize("bad", [0, 5000, 2.5, True, "64"])
def test_bad_mjx_chunk_is_rejected(bad):
    with pytest.raises(ValueError, match=f"mjx_chunk={bad!r} must be None or an int in"):
        envm.EnvConfig(mjx_chunk=bad)


@pytest.mark.parametrize("chunk", [None, 3, 7, 64])
def test_chunked_vmap_equals_vmap(chunk):
    def fn(x, y):
        return {"sum": x.sum() + y, "x2": 2 * x}

    x = jax.numpy.arange(21.0).reshape(7, 3)
    y = jax.numpy.arange(7.0)
    out, ref = envm.chunked_vmap(fn, chunk)(x, y), jax.vmap(fn)(x, y)
    for k in ref:
        np.testing.assert_array_equal(out[k], ref[k])


def _check_env_args(env, backend, chunk):
    import dataclasses
    import json

    from mjx_visuomotor.sim import scene

    args = env.env_args()
    assert json.loads(json.dumps(args)) == args  # JSON-able as it is
    assert args["backend"] == backend and args["mjx_chunk"] == chunk
    assert args["jax_platform"] == jax.default_backend()
    assert args["model_hash"] == scene.model_hash(env.model)
    assert args["state_spec"] == envm.STATE_SPEC_NAME
    assert args["substeps"] == env.cfg.substeps and args["episode_length"] == env.cfg.episode_length
    assert args["scene"]["cube_half_size"] == env.cfg.scene.cube_half_size
    assert args["controller"]["max_step"] == env.cfg.controller.max_step
    # robomimic's env metadata: env_kwargs rebuild the config that ran, through JSON
    assert (args["env_name"], args["type"]) == (envm.ENV_NAME, 0)
    rebuilt = envm.EnvConfig.from_kwargs(json.loads(json.dumps(args["env_kwargs"])))
    assert rebuilt == dataclasses.replace(env.cfg, backend=backend, nthread=None, mjx_chunk=None)


def test_env_args_record_the_backend_actually_running(c_env):
    _check_env_args(c_env, "mujoco", None)
    # An MjxEnv built from an "auto" config records "mjx" (what runs), not what "auto" would pick.
    auto = envm.MjxEnv(envm.EnvConfig(backend="auto", mjx_chunk=8))
    _check_env_args(auto, "mjx", 8)


def test_mjx_env_args(mjx_env):
    _check_env_args(mjx_env, "mjx", envm.CPU_MJX_CHUNK if jax.default_backend() == "cpu" else None)
