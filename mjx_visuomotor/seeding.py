"""One seeding scheme: every random draw comes from a named stream, keyed by what it belongs to.

A draw's key is built by folding its coordinates into the run's seed, never by splitting one key across a
batch, so an episode's randomness does not depend on the batch it runs in or its position there::

    stream key   = fold_in(PRNGKey(seed), stream)
    episode key  = fold_in(fold_in(stream key, round), episode id)      # round: 0 = expert demos, k = DAgger k
    step key     = fold_in(episode key, step)                           # control step t

Streams (`Stream`): `RESET` initial joint noise (episode keys, passed to `env.reset`); `ACTION_NOISE` executed xyz
noise and `GRIPPER_FLIP` executed gripper flips (step keys); `BETA` the DAgger coin choosing expert or learner
(step keys); `RANDOM_ACTIONS` the random start of `rollout(random_steps=k)` (step keys); `CAMERAS` sampled external
cameras (`cameras.sample_camera_configs`: candidate j gets fold_in(stream key, j), so the first k of n samples
equal a k-sample). `OBJECT_CONFIGS` is reserved: object configurations come from `objects.sample_object_configs(
seed, n)`, sequential draws of numpy's PCG64 seeded by `seed` (prefix-stable too; kept so the canonical 20 never
change) - a different generator from the JAX streams above. Episode ids are the object configuration ids of a
collection; ids must be unique within one (seed, round), or the episodes share their noise.

The seed table: every stage of an experiment draws from its own seed, `stage_seed(run seed, Stage.X)` = run seed +
a fixed offset (large primes apart, so stages of nearby run seeds never collide), and numpy-side streams
(minibatch order of adaptation, fixed evaluation tasks) from `numpy_rng(seed, Salt.X)`. Every offset and salt of
the project is named here, and nowhere else. Imports numpy; JAX only when a key is made (the bottom layer).
"""

from __future__ import annotations

import enum
import functools

import numpy as np

_U32 = 2**32
SEED_MAX = _U32 - 1  # seeds are uint32 (jax.random.PRNGKey)


class Stream(enum.IntEnum):
    OBJECT_CONFIGS = 0
    RESET = 1
    ACTION_NOISE = 2
    GRIPPER_FLIP = 3
    CAMERAS = 4
    BETA = 5
    RANDOM_ACTIONS = 6


def _check_u32(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < _U32:
        raise ValueError(f"{name}={value!r} must be an int in [0, 2**32)")
    return int(value)


def check_episode_ids(episode_ids) -> np.ndarray:
    """(B,) uint32 episode ids: ints in [0, 2**32), unique (equal ids would draw identical noise)."""
    ids = np.asarray(episode_ids)
    if ids.ndim != 1 or (ids.size and not np.issubdtype(ids.dtype, np.integer)):
        raise ValueError(f"episode_ids must be a 1-D sequence of ints, got {episode_ids!r}")
    if ids.size and (ids.min() < 0 or ids.max() >= _U32):
        raise ValueError(f"episode ids must be in [0, 2**32), got min {ids.min()}, max {ids.max()}")
    uniq, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        raise ValueError(f"episode id {int(uniq[counts > 1][0])} appears {int(counts.max())} times: ids must be "
                         f"unique (equal ids draw identical noise)")
    return ids.astype(np.uint32)


def stream_key(seed: int, stream: Stream):
    """(2,) uint32 key of one stream of a run."""
    import jax

    return jax.random.fold_in(jax.random.PRNGKey(_check_u32("seed", seed)), int(Stream(stream)))


@functools.cache
def _episode_keys():
    import jax

    return jax.jit(lambda key, round_, ids: jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, round_),
                                                                                  i))(ids))


def episode_keys(seed: int, stream: Stream, episode_ids, round: int = 0):
    """(B, 2) uint32 keys, one per episode id (e.g. `env.reset(episode_keys(seed, Stream.RESET, ids), oc)`)."""
    import jax.numpy as jnp

    ids = check_episode_ids(episode_ids)
    return _episode_keys()(stream_key(seed, stream), jnp.uint32(_check_u32("round", round)), jnp.asarray(ids))


@functools.cache
def _per_step():
    import jax
    import jax.numpy as jnp

    def draws(keys, n_steps: int, shape: tuple, normal: bool):
        def one(key, t):
            k = jax.random.fold_in(key, t)
            return jax.random.normal(k, shape) if normal else jax.random.uniform(k, shape)

        steps = jnp.arange(n_steps, dtype=jnp.uint32)
        return jax.vmap(lambda k: jax.vmap(lambda t: one(k, t))(steps))(keys)

    return jax.jit(draws, static_argnames=("n_steps", "shape", "normal"))


def per_step(seed: int, stream: Stream, episode_ids, n_steps: int, *, round: int = 0, shape: tuple = (),
             normal: bool = False) -> np.ndarray:
    """(B, T, *shape) float32 draws, standard normal or uniform in [0, 1), from the step keys of each episode.

    Step t's draw depends only on (seed, stream, round, episode id, t): not on B, the position in the batch,
    or T (the first k steps of a T-step draw equal a k-step draw).
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
        raise ValueError(f"n_steps={n_steps!r} must be an int >= 0")
    keys = episode_keys(seed, stream, episode_ids, round)
    return np.asarray(_per_step()(keys, int(n_steps), tuple(int(s) for s in shape), bool(normal)))


# --- the seed table: one seed per stage of an experiment --------------------------------------------------------
class Stage(enum.IntEnum):
    """Offsets added to a run's seed to give each stage its own object configurations and noise."""

    HELDOUT = 1_000_003  # a baseline run's held-out expert episodes (action accuracy): configs and noise
    EVAL = 2_000_003  # closed-loop evaluation: object configurations and reset noise, never trained on
    META_TRAJECTORIES = 3_000_017  # reset noise of meta-training's baseline trajectories
    ADAPT = 4_000_037  # object configurations and noise of the new episodes an adaptation trains on
    TRAIN_CAMERAS = 5_000_011  # camera randomisation: the camera of every training episode of a baseline
    META_CAMERAS = 6_000_001  # the cameras of meta-training's tasks (protocol "distribution")
    TEST_CAMERAS = 7_000_003  # meta-test and study cameras: drawn from the same box, never trained on


class Salt(enum.IntEnum):
    """Second words of numpy `SeedSequence([seed, salt])` streams (minibatch orders, fixed task draws)."""

    ADAPT_BATCHES = 5_555  # the minibatch order of an adaptation's steps
    META_EVAL_TASKS = 7_777  # meta-training's fixed meta-test tasks (the same states at every evaluation)


STAGE_SEED_MAX = SEED_MAX - max(Stage)  # the largest run seed every stage seed still fits uint32 for
DEFAULT_EVAL_SEED = 1000  # closed-loop configurations of a policy with no run seed (a bare checkpoint)


def stage_seed(seed: int, stage: Stage) -> int:
    """The seed of one stage of a run with seed `seed` (see `Stage`)."""
    return _check_u32("seed", seed) + int(Stage(stage))


def numpy_rng(*words: int) -> np.random.Generator:
    """A numpy generator keyed by several words, e.g. (seed, Salt.ADAPT_BATCHES) or (seed, meta-step)."""
    return np.random.default_rng(np.random.SeedSequence([int(w) for w in words]))
