"""Adapting the external encoder to a moved camera: the algorithm (the application layer's `adaptation` runs
it on new episodes and scores it).

    theta, info = adapt.fit(theta0, frozen, views, targets, meta.view_loss(cfg), adapt.AdaptConfig(steps=200))

`fit` takes `steps` clipped-Adam steps on random minibatches of one external camera's images with the
meta-training loss (`meta.view_loss`); the policy head and the hand encoder are the frozen pytree, an argument
of the loss that is never differentiated.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mjx_visuomotor import interrupt, progress as progressm, seeding
from mjx_visuomotor.learn import meta



RULES = ("adam", "inner")


@dataclasses.dataclass(frozen=True)
class AdaptConfig:
    """episodes: new episodes at the moved camera (0 only with arm "none"); rule: "adam" = `steps` clipped-Adam steps
    at `lr` on minibatches of `batch_size`; "inner" = the meta run's own inner loop (its K SGD steps with its rates,
    learned ones included: `meta.inner_loop` itself) on a support batch of `inner_batch` of the new episodes'
    states; normalize, action_weight: the loss (taken from the meta run when there is one); eval_episodes:
    closed-loop episodes at the new camera (0: skip); snapshots: step counts after which the adapted encoder is
    also returned (a sweep over adaptation steps shares one run)."""

    episodes: int = 10
    steps: int = 200
    lr: float = 1e-3
    batch_size: int = 64
    rule: str = "adam"
    inner_batch: int = 256
    snapshots: tuple[int, ...] = ()
    normalize: bool = False
    action_weight: float = 0.0
    eval_episodes: int = 100
    seed: int = 0
    tolerance: float = 0.02
    render_workers: int | str = "auto"

    def __post_init__(self):
        for name, lo in (("episodes", 0), ("steps", 0), ("batch_size", 1), ("eval_episodes", 0), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"AdaptConfig.{name}={v!r} must be an int >= {lo}")
        for name in ("lr", "tolerance"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"AdaptConfig.{name}={v!r} must be a finite number > 0")
        if isinstance(self.action_weight, bool) or not isinstance(self.action_weight, (int, float)) or \
                not math.isfinite(self.action_weight) or self.action_weight < 0:
            raise ValueError(f"AdaptConfig.action_weight={self.action_weight!r} must be a finite number >= 0")
        if not isinstance(self.normalize, bool):
            raise ValueError(f"AdaptConfig.normalize={self.normalize!r} must be a bool")
        if self.rule not in RULES:
            raise ValueError(f"AdaptConfig.rule={self.rule!r} must be one of {RULES}")
        if isinstance(self.inner_batch, bool) or not isinstance(self.inner_batch, int) or self.inner_batch < 1:
            raise ValueError(f"AdaptConfig.inner_batch={self.inner_batch!r} must be an int >= 1")
        snaps = tuple(self.snapshots)
        if any(isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= self.steps for k in snaps):
            raise ValueError(f"AdaptConfig.snapshots={self.snapshots!r} must be step counts in [1, steps={self.steps}]")
        object.__setattr__(self, "snapshots", tuple(sorted(set(snaps))))


@functools.lru_cache(maxsize=16)
def make_adapt_step(loss_fn: meta.LossFn, lr: float) -> tuple[Any, Callable]:
    """(optimizer, jitted `step(theta, opt_state, frozen, batch) -> (theta, opt_state, loss)`); theta and
    opt_state donated. One compile per (loss, lr) whatever the number of episodes (batches have a fixed size)."""
    import jax
    import optax

    optimizer = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(lr))

    def step(theta, opt_state, frozen, batch):
        value, grads = jax.value_and_grad(loss_fn)(theta, frozen, batch)
        updates, opt_state = optimizer.update(grads, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state, value

    return optimizer, jax.jit(step, donate_argnums=(0, 1))


@functools.lru_cache(maxsize=16)
def make_inner_adapt(loss_fn: meta.LossFn) -> Callable:
    """jit of `meta.inner_loop` itself: `(theta, lrs, frozen, support) -> (theta_K, support losses (K,))`."""
    import jax

    return jax.jit(lambda theta, lrs, frozen, support: meta.inner_loop(loss_fn, theta, lrs, frozen, support))


def inner_fit(meta_params: dict, frozen, views_, tg: dict, loss_fn: meta.LossFn, cfg: AdaptConfig, *,
              camera: int = 1, action: bool = False) -> tuple[Any, dict]:
    """Adapt as meta-trained: the meta run's inner loop (K SGD steps, its rates `meta_params["lrs"]`) from
    `meta_params["theta"]` on a support batch of `cfg.inner_batch` states of external camera `camera` (drawn from
    all the new episodes' states). (theta_K, {"losses": support loss before each step, "compute_s", "compile_s"})."""
    import jax

    from mjx_visuomotor.learn import views as viewsm

    rng = seeding.numpy_rng(cfg.seed, seeding.Salt.ADAPT_BATCHES)
    idx = viewsm.sample_indices(rng, np.arange(views_.num_states), cfg.inner_batch)
    support = viewsm.batch(views_, tg, camera, idx, action=action)
    fn = make_inner_adapt(loss_fn)
    t0 = time.perf_counter()
    lowered = fn.lower(meta_params["theta"], meta_params["lrs"], frozen, support).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    theta, losses = jax.block_until_ready(lowered(meta_params["theta"], meta_params["lrs"], frozen, support))
    losses = [float(v) for v in np.asarray(losses)]
    if not all(math.isfinite(v) for v in losses):
        raise FloatingPointError(f"the inner loop's support loss is not finite: {losses}")
    return theta, {"losses": losses, "compute_s": time.perf_counter() - t0, "compile_s": compile_s,
                   "steps": len(losses)}


def fit(theta, frozen, views_, tg: dict, loss_fn: meta.LossFn, cfg: AdaptConfig, *, camera: int = 1,
        action: bool = False, progress: bool = False) -> tuple[Any, dict]:
    """`cfg.steps` Adam steps from theta on random minibatches of external camera `camera`'s states:
    (adapted theta, {"losses" per step, "step_ms", "compile_s", "snapshots": {k: theta after k steps}})."""
    import jax

    from mjx_visuomotor.learn import views as viewsm

    optimizer, step = make_adapt_step(loss_fn, float(cfg.lr))
    theta = jax.tree.map(lambda x: jax.numpy.array(x, copy=True), theta)  # donated below; the caller keeps its own
    opt_state = optimizer.init(theta)
    rng = seeding.numpy_rng(cfg.seed, seeding.Salt.ADAPT_BATCHES)
    losses, times, compile_s, snapshots = [], [], None, {}
    bar = progressm.bar(cfg.steps, "adapt", enabled=progress, leave=False)
    try:
        for k in range(cfg.steps):
            idx = viewsm.sample_indices(rng, np.arange(views_.num_states), cfg.batch_size)
            t0 = time.perf_counter()
            theta, opt_state, value = step(theta, opt_state, frozen, viewsm.batch(views_, tg, camera, idx,
                                                                                   action=action))
            value = float(value)
            dt = time.perf_counter() - t0
            if compile_s is None:
                compile_s = dt  # the first call compiles
            else:
                times.append(dt)
            if not math.isfinite(value):
                raise FloatingPointError(f"adaptation step {k}: the loss is {value}")
            losses.append(value)
            if k + 1 in cfg.snapshots:
                snapshots[k + 1] = jax.tree.map(np.array, theta)  # a copy: theta is donated to the next step
            if bar is not None:
                bar.update(1)
            interrupt.check()
    finally:
        if bar is not None:
            bar.close()
    return theta, {"losses": losses, "step_ms": 1000 * float(np.median(times)) if times else None,
                   "compile_s": compile_s, "compute_s": float(sum(times) + (np.median(times) if times else 0.0)),
                   "snapshots": snapshots}
