"""One supervised training step of the whole policy (both encoders + head), shared by BC/DAgger (`dagger`), the
throughput benchmark and, later, fine-tuning: augmentation, loss, gradients, optimiser update in one jit.

    optimizer = step.make_optimizer(learning_rate=1e-3)
    train_step = step.make_train_step(policy_cfg, optimizer, shift=4)
    params, opt_state, metrics = train_step(params, opt_state, batch, key)   # batch: a DemoLoader batch

Augmentation is DrQ's / robomimic's random shift: each image is edge-padded by `shift` px and cropped back at a
random offset (per sample, per camera), so an encoder cannot key on exact pixel positions of a fixed view.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from mjx_visuomotor.learn import policy as policym


@functools.lru_cache(maxsize=16)
def make_optimizer(learning_rate: float = 1e-3, *, grad_clip: float | None = 1.0, weight_decay: float = 0.0,
                   decay_steps: int | None = None) -> optax.GradientTransformation:
    """Adam (AdamW when weight_decay > 0, never on BatchNorm statistics), after global-norm clipping. Cached, so
    equal settings give the same object and `make_train_step` compiles once per process (the study's scratch runs).
    decay_steps: the rate follows a cosine from learning_rate down to 1% of it over that many steps (then stays);
    None: constant. The step count lives in the optimiser state, so a resumed run continues the curve."""
    for name, v, lo in (("learning_rate", learning_rate, 0.0), ("weight_decay", weight_decay, 0.0)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo or \
                (name == "learning_rate" and v == 0):
            raise ValueError(f"{name}={v!r} must be a finite number {'> 0' if name == 'learning_rate' else '>= 0'}")
    if grad_clip is not None and (isinstance(grad_clip, bool) or not isinstance(grad_clip, (int, float))
                                  or not math.isfinite(grad_clip) or grad_clip <= 0):
        raise ValueError(f"grad_clip={grad_clip!r} must be None or a finite number > 0")
    if decay_steps is not None and (isinstance(decay_steps, bool) or not isinstance(decay_steps, int)
                                    or decay_steps < 1):
        raise ValueError(f"decay_steps={decay_steps!r} must be None or an integer >= 1")
    rate = learning_rate if decay_steps is None else optax.cosine_decay_schedule(learning_rate, decay_steps, alpha=0.01)
    parts = [] if grad_clip is None else [optax.clip_by_global_norm(float(grad_clip))]
    if weight_decay:
        parts.append(optax.adamw(rate, weight_decay=weight_decay, mask=policym.trainable_mask))
    else:
        parts.append(optax.adam(rate))
    return optax.chain(*parts)


def random_shift(images: jax.Array, key: jax.Array, shift: int) -> jax.Array:
    """(B, H, W, C) -> same shape: edge-pad by `shift` px, crop at a uniform random offset in [0, 2*shift]^2 per
    sample. shift 0 returns the images unchanged."""
    if shift == 0:
        return images
    b, h, w, c = images.shape
    padded = jnp.pad(images, ((0, 0), (shift, shift), (shift, shift), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (b, 2), 0, 2 * shift + 1)
    crop = lambda img, o: jax.lax.dynamic_slice(img, (o[0], o[1], 0), (h, w, c))  # noqa: E731
    return jax.vmap(crop)(padded, offsets)


def augment(batch: dict, key: jax.Array, shift: int) -> dict:
    """The batch with every camera's images randomly shifted (independent keys per camera)."""
    if shift == 0:
        return batch
    names = sorted(batch["images"])
    keys = jax.random.split(key, len(names))
    return {**batch, "images": {n: random_shift(batch["images"][n], k, shift) for n, k in zip(names, keys)}}


@functools.lru_cache(maxsize=16)
def make_train_step(cfg: policym.PolicyConfig, optimizer: optax.GradientTransformation,
                    shift: int = 0) -> Callable:
    """`step(params, opt_state, batch, key) -> (params, opt_state, metrics)`, jitted once per (cfg, optimizer,
    shift) (keep the optimizer object: a new one compiles again). Params and opt_state are donated (updated in
    place). BatchNorm statistics are replaced by the batch's running averages; metrics are `policy.loss`'s."""
    if isinstance(shift, bool) or not isinstance(shift, int) or not 0 <= shift <= 32:
        raise ValueError(f"shift={shift!r} must be an int in [0, 32] px")

    def train_step(params, opt_state, batch, key):
        batch = augment(batch, key, shift)
        (_, aux), grads = jax.value_and_grad(policym.loss, has_aux=True)(params, batch, cfg, train=True)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        params = policym.with_batch_stats(params, aux["batch_stats"]) if aux["batch_stats"] else params
        return params, opt_state, aux["metrics"]

    return jax.jit(train_step, donate_argnums=(0, 1))
