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



@dataclasses.dataclass(frozen=True)
class AdaptConfig:
    """episodes: new episodes at the moved camera (0 only with arm "none"); steps, lr, batch_size: the
    adaptation's clipped-Adam steps; normalize, action_weight: the loss (taken from the meta run when there is
    one); eval_episodes: closed-loop episodes at the new camera (0: skip)."""

    episodes: int = 10
    steps: int = 200
    lr: float = 1e-3
    batch_size: int = 64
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


def fit(theta, frozen, views_, tg: dict, loss_fn: meta.LossFn, cfg: AdaptConfig, *, camera: int = 1,
        action: bool = False, progress: bool = False) -> tuple[Any, dict]:
    """`cfg.steps` Adam steps from theta on random minibatches of external camera `camera`'s states:
    (adapted theta, {"losses" per step, "step_ms", "compile_s"})."""
    import jax

    from mjx_visuomotor.learn import views as viewsm

    optimizer, step = make_adapt_step(loss_fn, float(cfg.lr))
    theta = jax.tree.map(lambda x: jax.numpy.array(x, copy=True), theta)  # donated below; the caller keeps its own
    opt_state = optimizer.init(theta)
    rng = seeding.numpy_rng(cfg.seed, seeding.Salt.ADAPT_BATCHES)
    losses, times, compile_s = [], [], None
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
            if bar is not None:
                bar.update(1)
            interrupt.check()
    finally:
        if bar is not None:
            bar.close()
    return theta, {"losses": losses, "step_ms": 1000 * float(np.median(times)) if times else None,
                   "compile_s": compile_s}
