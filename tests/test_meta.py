"""MAML core (`learn.meta`): the meta-gradient against finite differences on a tiny float64 network, first order,
K = 0, learned inner learning rates, remat, frozen parts untouched, and sharded over 4 devices == single-device
(on a convolutional loss; across processes: test_processes.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_visuomotor.learn import meta


def tiny_loss(theta, frozen, batch):
    """A 2-layer tanh network as the 'encoder': mean squared error to target features, scaled by frozen."""
    frozen = jax.lax.stop_gradient(frozen)
    h = jnp.tanh(batch["images"] @ theta["w1"] + theta["b1"])
    f = h @ theta["w2"]
    return jnp.mean(((f - batch["target"]) / frozen["feature_scale"]) ** 2) + 0.0 * jnp.sum(frozen["unused"])


def _problem(seed=0, tasks=3, n=6, dim=4, hidden=5, feat=3, dtype=np.float64):
    rng = np.random.default_rng(seed)
    theta = {"w1": rng.normal(0, 0.7, (dim, hidden)).astype(dtype), "b1": rng.normal(0, 0.1, hidden).astype(dtype),
             "w2": rng.normal(0, 0.7, (hidden, feat)).astype(dtype)}
    frozen = {"feature_scale": (0.5 + rng.random(feat)).astype(dtype), "unused": rng.normal(size=(2, 2)).astype(dtype)}
    part = lambda: {"images": rng.normal(size=(tasks, n, dim)).astype(dtype),  # noqa: E731
                    "target": rng.normal(size=(tasks, n, feat)).astype(dtype)}
    return theta, frozen, {"support": part(), "query": part()}


def _flat(tree):
    return np.concatenate([np.ravel(x) for x in jax.tree.leaves(tree)])


def _finite_difference(f, theta, eps=1e-6):
    leaves, treedef = jax.tree.flatten(theta)
    out = []
    for i, leaf in enumerate(leaves):
        g = np.zeros(leaf.size)
        for j in range(leaf.size):
            plus, minus = [np.array(x) for x in leaves], [np.array(x) for x in leaves]
            plus[i].flat[j] += eps
            minus[i].flat[j] -= eps
            g[j] = (f(jax.tree.unflatten(treedef, plus)) - f(jax.tree.unflatten(treedef, minus))) / (2 * eps)
        out.append(g)
    return np.concatenate(out)


@pytest.mark.parametrize("k", [1, 2])
def test_second_order_meta_gradient_matches_finite_differences_and_first_order_does_not(k):
    with jax.enable_x64(True):
        theta, frozen, tasks = _problem()
        cfg = meta.MetaConfig(inner_steps=k, inner_lr=0.5)
        mp = meta.init_meta_params(theta, cfg)
        mp["lrs"] = jax.tree.map(lambda x: x.astype(jnp.float64), mp["lrs"])
        (value, _), grads = meta.meta_gradient(mp, frozen, tasks, tiny_loss)
        jitted = jax.jit(lambda th: meta.meta_loss({"theta": th, "lrs": mp["lrs"]}, frozen, tasks, tiny_loss)[0])
        f = lambda th: float(jitted(th))  # noqa: E731
        fd = _finite_difference(f, theta)
        second = _flat(grads["theta"])
        assert second.dtype == np.float64 and np.isclose(float(value), f(theta))
        np.testing.assert_allclose(second, fd, rtol=1e-6, atol=1e-9)
        (_, _), fo = meta.meta_gradient(mp, frozen, tasks, tiny_loss, first_order=True)
        first = _flat(fo["theta"])
        # first order drops the Hessian term: clearly different from the true meta-gradient
        assert np.linalg.norm(first - fd) > 1e-3 * np.linalg.norm(fd)
        # ... and equals the plain gradient of the query loss at the adapted parameters
        adapted = jax.vmap(lambda s: meta.inner_loop(tiny_loss, theta, mp["lrs"], frozen, s)[0])(tasks["support"])
        plain = jax.vmap(jax.grad(tiny_loss), in_axes=(0, None, 0))(adapted, frozen, tasks["query"])
        np.testing.assert_allclose(first, _flat(jax.tree.map(lambda g: g.mean(0), plain)), rtol=1e-10)
        # without learned rates no gradient reaches them
        assert all(np.all(np.asarray(g) == 0) for g in jax.tree.leaves(grads["lrs"]))


def test_zero_inner_steps_is_the_plain_outer_gradient():
    with jax.enable_x64(True):
        theta, frozen, tasks = _problem(seed=1)
        mp = meta.init_meta_params(theta, meta.MetaConfig(inner_steps=0))
        (value, aux), grads = meta.meta_gradient(mp, frozen, tasks, tiny_loss)
        mean_query = lambda th: jnp.mean(jax.vmap(tiny_loss, in_axes=(None, None, 0))(th, frozen, tasks["query"]))  # noqa: E731
        np.testing.assert_allclose(float(value), float(mean_query(theta)), rtol=1e-12)
        np.testing.assert_allclose(_flat(grads["theta"]), _flat(jax.grad(mean_query)(theta)), rtol=1e-12)
        assert np.isnan(float(aux["support_loss_before"]))  # K = 0: no inner step to report


def test_learned_inner_rates_get_a_gradient_and_move_only_when_asked():
    theta, frozen, tasks = _problem(seed=2, dtype=np.float32)
    for learn in (False, True):
        cfg = meta.MetaConfig(inner_steps=2, inner_lr=0.3, learn_inner_lr=learn, outer_lr=1e-2)
        opt = meta.make_meta_optimizer(cfg)
        step = meta.make_meta_step(tiny_loss, opt, learn_inner_lr=learn)
        mp = meta.init_meta_params(theta, cfg)
        state = opt.init(mp)
        for _ in range(3):
            mp, state, metrics = step(mp, state, frozen, tasks)
        lrs = np.concatenate([np.asarray(x) for x in jax.tree.leaves(mp["lrs"])])
        assert bool(metrics["finite"])
        if learn:
            assert np.all(np.abs(lrs - 0.3) > 1e-4)  # per leaf and per step: every rate moved
        else:
            assert np.all(lrs == np.float32(0.3))


def test_rates_lr_gives_the_inner_rates_their_own_adam_rate_and_theta_keeps_outer_lr():
    theta, frozen, tasks = _problem(seed=2, dtype=np.float32)
    moved = {}
    for rates_lr in (None, 0.05):
        cfg = meta.MetaConfig(inner_steps=2, inner_lr=0.3, learn_inner_lr=True, outer_lr=1e-3, rates_lr=rates_lr,
                              grad_clip=None)
        opt = meta.make_meta_optimizer(cfg)
        step = meta.make_meta_step(tiny_loss, opt, learn_inner_lr=True)
        mp0 = meta.init_meta_params(theta, cfg)
        mp, state, _ = step(jax.tree.map(jnp.array, mp0), opt.init(mp0), frozen, tasks)
        moved[rates_lr] = {k: np.abs(_flat(mp[k]) - _flat(mp0[k])) for k in ("theta", "lrs")}
    # Adam's first step moves every parameter by about its rate
    np.testing.assert_allclose(moved[None]["lrs"], 1e-3, rtol=1e-2)
    np.testing.assert_allclose(moved[0.05]["lrs"], 0.05, rtol=1e-2)
    np.testing.assert_allclose(moved[0.05]["theta"], moved[None]["theta"], rtol=1e-5)
    with pytest.raises(ValueError, match="rates_lr=0.1 applies only with learn_inner_lr"):
        meta.MetaConfig(rates_lr=0.1)
    with pytest.raises(ValueError, match="rates_lr=-1"):
        meta.MetaConfig(rates_lr=-1, learn_inner_lr=True)


def test_remat_gives_the_same_meta_gradient():
    with jax.enable_x64(True):
        theta, frozen, tasks = _problem(seed=3)
        mp = meta.init_meta_params(theta, meta.MetaConfig(inner_steps=3, inner_lr=0.2))
        (_, _), g1 = meta.meta_gradient(mp, frozen, tasks, tiny_loss)
        (_, _), g2 = meta.meta_gradient(mp, frozen, tasks, tiny_loss, remat=True)
        np.testing.assert_allclose(_flat(g1), _flat(g2), rtol=1e-12)


def test_meta_training_lowers_the_adapted_query_loss_and_leaves_frozen_untouched():
    theta, frozen, tasks = _problem(seed=4, tasks=4, n=16, dtype=np.float32)
    frozen_copy = jax.tree.map(np.array, frozen)
    cfg = meta.MetaConfig(inner_steps=1, inner_lr=0.3, outer_lr=3e-2)
    opt = meta.make_meta_optimizer(cfg)
    step = meta.make_meta_step(tiny_loss, opt)
    mp = meta.init_meta_params(theta, cfg)
    state = opt.init(mp)
    first = None
    for _ in range(60):
        mp, state, metrics = step(mp, state, frozen, tasks)
        first = float(metrics["query_loss"]) if first is None else first
    assert float(metrics["query_loss"]) < 0.7 * first
    for a, b in zip(jax.tree.leaves(frozen), jax.tree.leaves(frozen_copy)):
        assert np.array_equal(np.asarray(a), b)


def test_task_groups_vmap_and_map_agree():
    with jax.enable_x64(True):
        theta, frozen, tasks = _problem(seed=6, tasks=6)
        mp = meta.init_meta_params(theta, meta.MetaConfig(inner_steps=2, inner_lr=0.4))
        mp["lrs"] = jax.tree.map(lambda x: x.astype(jnp.float64), mp["lrs"])
        ref = meta.meta_gradient(mp, frozen, tasks, tiny_loss, task_groups=None)
        for g in (1, 2, 3):
            got = meta.meta_gradient(mp, frozen, tasks, tiny_loss, task_groups=g)
            np.testing.assert_allclose(_flat(got[1]), _flat(ref[1]), rtol=1e-12)
            np.testing.assert_allclose(float(got[0][0]), float(ref[0][0]), rtol=1e-12)
        with pytest.raises(ValueError, match="task_groups=4 must divide the 6 tasks"):
            meta.meta_gradient(mp, frozen, tasks, tiny_loss, task_groups=4)


def test_meta_config_names_bad_values():
    for kw, word in [({"inner_steps": -1}, "inner_steps"), ({"inner_lr": 0.0}, "inner_lr"),
                     ({"meta_batch": 0}, "meta_batch"), ({"first_order": 1}, "first_order"),
                     ({"action_weight": float("nan")}, "action_weight"), ({"grad_clip": -1.0}, "grad_clip")]:
        with pytest.raises(ValueError, match=word):
            meta.MetaConfig(**kw)


def test_shard_tasks_refuses_an_uneven_meta_batch():
    mesh = meta.task_mesh()
    theta, frozen, tasks = _problem(tasks=3, dtype=np.float32)
    if mesh.devices.size == 1:
        meta.shard_tasks(tasks, mesh)  # one device: anything divides
    with pytest.raises(ValueError, match="same leading"):
        meta.shard_tasks({"a": np.zeros((3, 2)), "b": np.zeros((4, 2))}, mesh)
    with pytest.raises(ValueError, match="3 tasks; it must be divisible by the 2 devices"):
        meta.check_divides(3, jax.sharding.Mesh(np.asarray(jax.devices() * 2), ("tasks",)))


SHARDED = textwrap.dedent("""
    import json, os
    import mjx_visuomotor  # noqa: F401 - sets its XLA flags before the backend starts
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from tests.test_processes import conv_loss, conv_problem
    from mjx_visuomotor.learn import meta
    theta, frozen, tasks = conv_problem(tasks=8)
    cfg = meta.MetaConfig(inner_steps=2, inner_lr=0.3)
    mp = meta.init_meta_params(theta, cfg)
    (v1, _), g1 = jax.jit(lambda mp, fr, t: meta.meta_gradient(mp, fr, t, conv_loss))(mp, frozen, tasks)
    mesh = meta.task_mesh()
    sharded = meta.shard_tasks(tasks, mesh)
    shards = len(sharded["support"]["images"].sharding.device_set)
    (v4, _), g4 = jax.jit(meta.sharded_meta_gradient(mesh, conv_loss))(meta.replicate(mp, mesh),
                                                                       meta.replicate(frozen, mesh), sharded)
    opt = meta.make_meta_optimizer(cfg)
    copy = lambda t: jax.tree.map(np.array, t)  # the step donates its parameters: give each call its own
    mp1, _, m1 = meta.make_meta_step(conv_loss, opt)(copy(mp), opt.init(copy(mp)), frozen, tasks)
    mp4, _, m4 = meta.make_meta_step(conv_loss, opt, mesh=mesh)(meta.replicate(copy(mp), mesh),
                                                               meta.replicate(opt.init(copy(mp)), mesh),
                                                               meta.replicate(frozen, mesh), sharded)
    flat = lambda t: np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree.leaves(t)])
    print(json.dumps({"shards": shards, "v1": float(v1), "v4": float(v4),
                      "grad_diff": float(np.max(np.abs(flat(g1) - flat(g4)))), "grad_max": float(np.max(np.abs(flat(g1)))),
                      "step_diff": float(np.max(np.abs(flat(mp1) - flat(mp4)))),
                      "loss_diff": float(abs(m1["meta_loss"] - m4["meta_loss"]))}))
""")


def test_sharded_meta_gradient_equals_single_device():
    env = {**os.environ, "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"),
           "JAX_PLATFORMS": "cpu"}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", SHARDED], env=env, cwd=root, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["shards"] == 4
    assert abs(res["v1"] - res["v4"]) <= 1e-6 * abs(res["v1"])
    assert res["grad_diff"] <= 1e-5 * res["grad_max"] and res["grad_max"] > 1e-3
    assert res["loss_diff"] <= 1e-6 * abs(res["v1"])
    assert res["step_diff"] <= 2e-3  # one Adam step of rate 1e-3: rounding can flip the sign of a ~0 gradient
