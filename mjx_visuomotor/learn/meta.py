"""Perception-only MAML across camera configurations (the paper, section 3, second half).

A *task* is one external camera configuration. Its data are the baseline trajectories (the same simulator
states for every task) seen from that camera. The loss pulls the adapted external encoder's features of those
images onto the frozen baseline encoder's features of the baseline camera's images of the same states:

    L(theta; batch) = mean_b,d ((E_theta(x_new)_bd - E_base(x_base)_bd) / s_d)^2
                      + action_weight * mean_b,j (head(E_theta(x_new), hand, ee)_bj - head(E_base(x_base), hand, ee)_bj)^2

(the paper's squared L2 distance divided by the feature length D; s = 1, or with `normalize` the per-dimension
std of the baseline features; `head` is the frozen policy MLP, its output xyz in policy.XYZ_SCALE units and the
gripper logit). The baseline features are computed once per dataset (`views.targets`).

MAML (Finn et al., 2017), read top to bottom:
  inner loop  theta_{k+1} = theta_k - alpha_k * grad L(theta_k; support)      K steps, unrolled (`inner_loop`)
  outer loss  L(theta_K; query)                                               other object configurations
  meta-grad   d/dtheta_0 of the outer loss, `jax.grad` through the inner `jax.grad` (second order), or with the
              inner gradient held constant (`first_order`, FOMAML); averaged over the meta-batch's tasks (`vmap`
              over `task_groups`, the tasks of a group in turn: see `meta_loss` for why on a CPU); `optax`
              (clipped Adam) applies it.
  options     `learn_inner_lr`: alpha is one learned scalar per parameter leaf and inner step (Meta-SGD /
              MAML++'s per-layer, per-step rates), meta-learned with theta_0; `remat`: `jax.checkpoint` each
              inner step (recompute its activations in the backward pass: less memory, more time).

Only the external encoder's trainable parameters (`theta`, its "params" collection) are differentiated. The
rest of the policy (hand encoder, head), BatchNorm statistics and feature scales form the `frozen` pytree, an
argument of every function here (never closed over) and wrapped in `stop_gradient`; tests check that it comes
out bit-identical and that no gradient is formed for it. Any `loss_fn(theta, frozen, batch) -> scalar` works,
which is how the tests check the meta-gradient of a tiny float64 network against finite differences.

Scale-out: `shard_tasks` lays the meta-batch's task axis over a `jax.sharding.Mesh` (`NamedSharding`, no
hand-written collectives: XLA reduces the task mean); the parameters are replicated (`replicate`). Several
processes (`mjx_visuomotor.processes`, `jax.distributed`): the mesh spans every process's devices, each process
builds only the tasks `process_rows` gives it and `shard_tasks` joins the parts into one global array
(`jax.make_array_from_process_local_data`); `local_copy` reads a replicated result back on any process.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax

from mjx_visuomotor import observation
from mjx_visuomotor.learn import nets
from mjx_visuomotor.learn import policy as policym

LossFn = Callable[[Any, Any, Mapping], jax.Array]  # (theta, frozen, batch) -> scalar
ADAPTED = "external"  # the encoder that adapts; its observation key is observation.external_name(0)


def _int(name: str, v, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        raise ValueError(f"MetaConfig.{name}={v!r} must be an int >= {lo}" + (f" and <= {hi}" if hi else ""))
    return int(v)


def _num(name: str, v, *, positive: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) or \
            (v <= 0 if positive else v < 0):
        raise ValueError(f"MetaConfig.{name}={v!r} must be a finite number {'> 0' if positive else '>= 0'}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class MetaConfig:
    """MAML's knobs. A task's support and query sets are `support` and `query` states drawn from disjoint halves
    of the object configurations; `meta_batch` tasks (cameras) per meta-step, `meta_steps` meta-steps."""

    inner_steps: int = 1  # K
    inner_lr: float = 10.0  # alpha (SGD on the feature loss; the plain loss has tiny gradients: 10 gave the best
    # one-step drop among 0.1-1000 on the cpu baseline; 0.1 with normalize), or its initial value with learn_inner_lr
    first_order: bool = False
    learn_inner_lr: bool = False
    remat: bool = False
    normalize: bool = False  # divide feature errors by the baseline features' per-dimension std
    action_weight: float = 0.0  # weight of the action-consistency term through the frozen policy head
    outer_lr: float = 1e-3
    rates_lr: float | None = None  # outer Adam rate of the learned inner rates (None: outer_lr). Adam moves a
    # parameter by about its rate a step, so at outer_lr 1e-3 rates of 10 stay within a few % of where they start
    grad_clip: float | None = 1.0  # global-norm clip of the meta-gradient
    meta_batch: int = 4
    support: int = 32
    query: int = 32
    meta_steps: int = 300
    eval_every: int = 50  # meta-steps between held-out-camera evaluations and checkpoints

    def __post_init__(self):
        _int("inner_steps", self.inner_steps, 0, 100)
        for name in ("meta_batch", "support", "query", "meta_steps", "eval_every"):
            _int(name, getattr(self, name), 1)
        for name in ("first_order", "learn_inner_lr", "remat", "normalize"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"MetaConfig.{name}={getattr(self, name)!r} must be a bool")
        object.__setattr__(self, "inner_lr", _num("inner_lr", self.inner_lr, positive=True))
        object.__setattr__(self, "outer_lr", _num("outer_lr", self.outer_lr, positive=True))
        object.__setattr__(self, "action_weight", _num("action_weight", self.action_weight, positive=False))
        if self.rates_lr is not None:
            object.__setattr__(self, "rates_lr", _num("rates_lr", self.rates_lr, positive=True))
            if not self.learn_inner_lr:
                raise ValueError(f"MetaConfig.rates_lr={self.rates_lr!r} applies only with learn_inner_lr=True (the "
                                 f"inner rates are fixed otherwise)")
        if self.grad_clip is not None:
            object.__setattr__(self, "grad_clip", _num("grad_clip", self.grad_clip, positive=True))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# --- the adaptation loss ------------------------------------------------------------------------------------
def split_encoder(params: dict, encoder: str = ADAPTED) -> tuple[dict, dict]:
    """(theta, frozen) of a policy: theta = the encoder's trainable "params"; frozen = {"encoder_state": its
    other collections (BatchNorm statistics), "policy": the rest of the policy (head, other encoders)}.
    `join_encoder` inverts it."""
    if encoder not in params["encoders"]:
        raise ValueError(f"no encoder {encoder!r} to adapt; the policy has {list(params['encoders'])}")
    variables = params["encoders"][encoder]
    rest = {**params, "encoders": {n: v for n, v in params["encoders"].items() if n != encoder}}
    state = {k: v for k, v in variables.items() if k != "params"}
    return variables["params"], {"encoder_state": state, "policy": rest}


def join_encoder(theta: dict, frozen: Mapping, encoder: str = ADAPTED) -> dict:
    """Full policy params with `theta` as the adapted encoder's trainable parameters."""
    policy = frozen["policy"]
    if encoder in policy["encoders"]:
        raise ValueError(f"frozen already holds an encoder {encoder!r}: pass the frozen part of `split_encoder`")
    return {**policy, "encoders": {**policy["encoders"], encoder: {"params": theta, **frozen["encoder_state"]}}}


@functools.lru_cache(maxsize=32)
def view_loss(cfg: policym.PolicyConfig, action_weight: float = 0.0) -> LossFn:
    """The paper's latent-matching loss for `cfg`'s external encoder, as `loss(theta, frozen, batch)`.

    batch: "images" (B, H, W, 3) uint8 from the new camera, "target" (B, D) baseline features of the same
    states; with action_weight > 0 also "ee_pos" (B, 3), "gripper" (B, 1), "other_features" {observation key:
    (B, D_k)} (the frozen encoders' features) and "target_action" (B, 4) (the head's output on baseline
    features). frozen: `split_encoder`'s, plus "feature_scale" (D,). Cached per (cfg, weight): one function
    object, so jit caches hold."""
    policym._check_cfg(cfg)
    ecfg = cfg.encoder_config(ADAPTED)
    key = dict((n, k) for k, n in cfg.cameras)[ADAPTED]

    def loss(theta, frozen, batch):
        frozen = jax.lax.stop_gradient(frozen)
        f = nets.apply({"params": theta, **frozen["encoder_state"]}, batch["images"], ecfg)
        value = jnp.mean(((f - batch["target"]) / frozen["feature_scale"]) ** 2)
        if action_weight:
            feats = [f if k == key else batch["other_features"][k] for k, _ in cfg.cameras]
            out = policym.head_outputs(frozen["policy"]["head"], feats, batch, cfg)
            value = value + action_weight * jnp.mean((out - batch["target_action"]) ** 2)
        return value

    loss.__doc__ = f"meta.view_loss for {ADAPTED!r} (action_weight={action_weight})"
    return loss


# --- MAML ---------------------------------------------------------------------------------------------------
def init_meta_params(theta: Any, cfg: MetaConfig) -> dict:
    """{"theta": theta_0, "lrs": one (K,) array of inner learning rates per leaf of theta (all cfg.inner_lr)}."""
    return {"theta": theta,
            "lrs": jax.tree.map(lambda _: jnp.full((cfg.inner_steps,), cfg.inner_lr, jnp.float32), theta)}


def inner_loop(loss_fn: LossFn, theta, lrs, frozen, support, *, first_order: bool = False,
               remat: bool = False):
    """K = len(lrs' leaves) SGD steps on the support set: (theta_K, support losses (K,) before each step).

    Second order: theta_K is differentiated through every inner gradient. First order: the inner gradients
    g_k are computed without any derivative tracking and theta_K = theta_0 - sum_k alpha_k g_k, so d theta_K /
    d theta_0 = I (FOMAML) and the learned rates still get their gradient (-g_k); nothing of the inner
    backward passes is kept for the outer one.

    The K steps are unrolled at trace time rather than a `lax.scan`: with the weights as a loop carry, XLA's CPU
    backend ran each convolution ~10x slower (measured: the cpu preset's K = 1 inner loop at batch 32 took 697 ms
    in a scan, 71 ms unrolled). K is small (1-5) in every preset, so compile time stays bounded."""

    def step(theta, lr):
        value, grads = jax.value_and_grad(loss_fn)(theta, frozen, support)
        return jax.tree.map(lambda p, g, a: p - a.astype(p.dtype) * g, theta, grads, lr), (value, grads)

    if remat:
        step = jax.checkpoint(step)
    k = {int(np.shape(x)[0]) for x in jax.tree.leaves(lrs)}
    if len(k) > 1:
        raise ValueError(f"every leaf of the inner learning rates needs the same number of steps, got {sorted(k)}")
    k = k.pop() if k else 0
    per_step = [jax.tree.map(lambda a, i=i: a[i], lrs) for i in range(k)]
    values, grads = [], []
    current = theta if not first_order else jax.lax.stop_gradient(theta)
    for lr in per_step:
        current, (value, g) = step(current, lr if not first_order else jax.lax.stop_gradient(lr))
        values.append(value)
        grads.append(g)
    values = jnp.stack(values) if values else jnp.zeros((0,), jnp.float32)
    if not first_order or not k:
        return (current if not first_order else theta), values
    grads = jax.lax.stop_gradient(grads)
    theta_k = theta
    for lr, g in zip(per_step, grads):
        theta_k = jax.tree.map(lambda p, a, gk: p - a.astype(p.dtype) * gk, theta_k, lr, g)
    return theta_k, values


def task_loss(meta_params: dict, frozen, task: Mapping, loss_fn: LossFn, *, first_order: bool = False,
              learn_inner_lr: bool = False, remat: bool = False):
    """One task's outer loss: the query loss after the inner loop on its support set; aux: that loss and the
    support loss before the first inner step (NaN when K = 0), for monitoring."""
    lrs = meta_params["lrs"] if learn_inner_lr else jax.lax.stop_gradient(meta_params["lrs"])
    adapted, support_losses = inner_loop(loss_fn, meta_params["theta"], lrs, frozen, task["support"],
                                         first_order=first_order, remat=remat)
    query = loss_fn(adapted, frozen, task["query"])
    return query, {"query_loss": query,
                   "support_loss_before": support_losses[0] if support_losses.shape[0] else jnp.nan}


def meta_loss(meta_params: dict, frozen, tasks: Mapping, loss_fn: LossFn, *, first_order: bool = False,
              learn_inner_lr: bool = False, remat: bool = False, task_groups: int | None = 1):
    """Mean outer loss over the tasks of a meta-batch (leading axis T of every leaf of `tasks`).

    task_groups G: the T tasks are cut into G groups computed side by side by `vmap`; the T / G tasks of a
    group run one after another (a `lax.scan`, unrolled). None = G = T, a plain vmap over all tasks. Why not
    always vmap: after the first inner step each task has its own weights, and a vmapped convolution with
    per-task weights becomes a grouped convolution, which XLA's CPU backend runs several times slower than T
    separate ones (benchmarks/meta_grad_cost.py --vmap). Why unrolled: XLA's CPU backend ran convolutions inside
    a real loop ~10x slower than the same convolutions unrolled (8 gradient passes of the cpu-preset encoder at
    batch 32: 5.3 s in `lax.map`, 0.47-0.53 s unrolled). Use G = 1 on one CPU, G = None on a GPU; over several
    devices `sharded_meta_gradient` runs G = 1 on each."""
    per_task = functools.partial(task_loss, loss_fn=loss_fn, first_order=first_order,
                                 learn_inner_lr=learn_inner_lr, remat=remat)
    t = {int(np.shape(x)[0]) for x in jax.tree.leaves(tasks)}
    if len(t) != 1:
        raise ValueError(f"every leaf of the meta-batch needs the same leading (task) axis, got sizes {sorted(t)}")
    t = t.pop()
    g = t if task_groups is None else int(task_groups)
    if g < 1 or t % g:
        raise ValueError(f"task_groups={task_groups} must divide the {t} tasks of the meta-batch")
    one = lambda task: per_task(meta_params, frozen, task)  # noqa: E731
    if g == t:
        losses, aux = jax.vmap(one)(tasks)
    else:
        grouped = jax.tree.map(lambda x: x.reshape(g, t // g, *x.shape[1:]), tasks)
        in_turn = lambda group: jax.lax.scan(lambda c, task: (c, one(task)), None, group, unroll=True)[1]  # noqa: E731
        # one group: no vmap at all (a size-1 vmap still batches the convolutions' weights)
        losses, aux = in_turn(tasks) if g == 1 else jax.vmap(in_turn)(grouped)
    return jnp.mean(losses), jax.tree.map(jnp.mean, aux)


def meta_gradient(meta_params: dict, frozen, tasks: Mapping, loss_fn: LossFn, **options):
    """((mean outer loss, aux), d/d meta_params): second order unless options first_order=True. Gradients
    with respect to `frozen` are never formed (it is not an argument being differentiated)."""
    return jax.value_and_grad(meta_loss, has_aux=True)(meta_params, frozen, tasks, loss_fn, **options)


def make_meta_optimizer(cfg: MetaConfig) -> optax.GradientTransformation:
    """Clipped Adam on (theta_0, inner learning rates). Without learn_inner_lr the rates get zero gradients
    (stop_gradient), so Adam leaves them exactly where they are; with `rates_lr` the rates get their own Adam rate
    (the clip stays global)."""
    parts = [] if cfg.grad_clip is None else [optax.clip_by_global_norm(cfg.grad_clip)]
    if cfg.rates_lr is None:
        return optax.chain(*parts, optax.adam(cfg.outer_lr))
    labels = lambda p: {k: jax.tree.map(lambda _, k=k: k, v) for k, v in p.items()}  # noqa: E731
    return optax.chain(*parts, optax.multi_transform({"theta": optax.adam(cfg.outer_lr),
                                                      "lrs": optax.adam(cfg.rates_lr)}, labels))


def sharded_meta_gradient(mesh: jax.sharding.Mesh, loss_fn: LossFn, **options) -> Callable:
    """`meta_gradient` with the tasks split over the mesh's devices (every process's, under jax.distributed):
    `(meta_params, frozen, tasks) -> ((mean outer loss, aux), grads)`, the parameters replicated, `tasks`
    sharded on its leading axis (`shard_tasks`). Each device computes the mean loss and meta-gradient of its own
    tasks in turn (`task_groups=1`: no vmap, no grouped convolutions) and `lax.pmean` averages them over the
    devices (equal shares, so the mean of the means is the meta-batch's mean); XLA picks the collective (gloo on
    CPU across processes, NCCL on GPUs). Written out with `shard_map` rather than left to the automatic
    partitioner: jaxlib 0.10.2's partitioning of `meta_loss(task_groups=devices)` on sharded tasks gave a wrong
    meta-gradient for convolutional encoders on 2 and 4 CPU devices (the smoke encoder; `conv_loss` in
    tests/test_processes.py), right for an MLP."""
    from jax.sharding import PartitionSpec as P

    options = {**options, "task_groups": 1}

    def on_device(meta_params, frozen, tasks):
        # this device's own copy: differentiating the replicated value itself would sum every device's gradient
        # into each (the transpose of the implicit broadcast), the inner steps included
        meta_params, frozen = jax.lax.pcast((meta_params, frozen), "tasks", to="varying")
        out = meta_gradient(meta_params, frozen, tasks, loss_fn, **options)
        flat, unflatten = jax.flatten_util.ravel_pytree(out)  # one all-reduce, not one per leaf
        return unflatten(jax.lax.pmean(flat, "tasks"))

    return jax.shard_map(on_device, mesh=mesh, in_specs=(P(), P(), P("tasks")), out_specs=P())


@functools.lru_cache(maxsize=16)
def make_meta_step(loss_fn: LossFn, optimizer: optax.GradientTransformation, first_order: bool = False,
                   learn_inner_lr: bool = False, remat: bool = False, task_groups: int | None = 1,
                   mesh: jax.sharding.Mesh | None = None) -> Callable:
    """`step(meta_params, opt_state, frozen, tasks) -> (meta_params, opt_state, metrics)`, jitted once per
    arguments (keep the optimizer object); meta_params and opt_state are donated. mesh: the tasks are sharded
    over its devices (`shard_tasks`; the rest `replicate`d) and each device computes its share
    (`sharded_meta_gradient`; task_groups is then 1 per device)."""
    options = {"first_order": first_order, "learn_inner_lr": learn_inner_lr, "remat": remat}
    if mesh is not None and mesh.devices.size > 1:
        gradient = sharded_meta_gradient(mesh, loss_fn, **options)
    else:
        gradient = functools.partial(meta_gradient, loss_fn=loss_fn, task_groups=task_groups, **options)

    def step(meta_params, opt_state, frozen, tasks):
        (value, aux), grads = gradient(meta_params, frozen, tasks)
        updates, opt_state = optimizer.update(grads, opt_state, meta_params)
        meta_params = optax.apply_updates(meta_params, updates)
        metrics = {**aux, "meta_loss": value, "grad_norm": optax.tree.norm(grads["theta"]),
                   "finite": jnp.isfinite(value) & jnp.isfinite(optax.tree.norm(grads))}
        return meta_params, opt_state, metrics

    return jax.jit(step, donate_argnums=(0, 1))


@functools.lru_cache(maxsize=16)
def make_adapted_loss(loss_fn: LossFn) -> Callable:
    """Jitted `(meta_params, frozen, task) -> (query loss at theta_0, query loss after the inner loop)`: the
    meta-test score of an initialisation on one task; no gradient step on meta_params."""

    def score(meta_params, frozen, task):
        before = loss_fn(meta_params["theta"], frozen, task["query"])
        after, _ = task_loss(meta_params, frozen, task, loss_fn)
        return before, after

    return jax.jit(score)


# --- several devices ----------------------------------------------------------------------------------------
def task_mesh(devices=None) -> jax.sharding.Mesh:
    """A 1-d mesh named "tasks" over `devices` (default: all of them, every host's under jax.distributed)."""
    devices = np.asarray(jax.devices() if devices is None else devices)
    return jax.sharding.Mesh(devices.reshape(-1), ("tasks",))


def process_rows(total: int, mesh: jax.sharding.Mesh) -> np.ndarray:
    """The task indices (of a meta-batch of `total`) that this process feeds: those its devices hold under
    `shard_tasks` (all of them with one process)."""
    check_divides(total, mesh)
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("tasks"))
    rows = sorted({i for (s,) in sharding.addressable_devices_indices_map((total,)).values()
                   for i in range(*s.indices(total))})
    return np.asarray(rows, dtype=np.int64)


def check_divides(total: int, mesh: jax.sharding.Mesh) -> None:
    n = mesh.devices.size
    if total % n:
        raise ValueError(f"the meta-batch has {total} tasks; it must be divisible by the {n} devices of the mesh "
                         f"(set MetaConfig.meta_batch to a multiple of {n})")


def shard_tasks(tasks: Mapping, mesh: jax.sharding.Mesh, total: int | None = None) -> Any:
    """The meta-batch with its leading (task) axis split over the mesh. `tasks` holds this process's rows
    (`process_rows`) of a meta-batch of `total` tasks (default: all of them, as with one process)."""
    t = {np.shape(x)[0] for x in jax.tree.leaves(tasks)}
    if len(t) != 1:
        raise ValueError(f"every leaf of the meta-batch needs the same leading (task) axis, got sizes {sorted(t)}")
    local = t.pop()
    total = local * jax.process_count() if total is None else total
    check_divides(total, mesh)
    if local != len(process_rows(total, mesh)):
        raise ValueError(f"this process holds {local} tasks of the meta-batch of {total}; it feeds "
                         f"{len(process_rows(total, mesh))} (meta.process_rows)")
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("tasks"))
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x),
                                                                         (total, *np.shape(x)[1:])), tasks)


def replicate(tree: Any, mesh: jax.sharding.Mesh) -> Any:
    """`tree` copied whole onto every device of the mesh (parameters, optimiser state, frozen policy); with
    several processes each must pass the same values."""
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    # from host memory: a device-to-device copy onto other processes' devices needs a cross-host transport
    return jax.tree.map(lambda x: jax.device_put(np.asarray(x) if jax.process_count() > 1 else x, sharding), tree)


def local_copy(tree: Any) -> Any:
    """numpy copies of a tree of replicated arrays, read from this process's own replica (works on every process
    of a multi-process run, where the global array is not addressable as a whole)."""
    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(x.addressable_data(0))
        return np.asarray(x)

    return jax.tree.map(one, tree)


def external_key(cfg: policym.PolicyConfig) -> str:
    """The observation key the adapted encoder reads (observation.external_name(0) in every preset)."""
    keys = dict((n, k) for k, n in cfg.cameras)
    if ADAPTED not in keys:
        raise ValueError(f"the policy has no {ADAPTED!r} encoder to adapt: it reads only "
                         f"{[k for k, _ in cfg.cameras]} (encoders {list(cfg.encoder_names)}), so a moved external "
                         f"camera changes nothing it sees; camera adaptation needs a policy that reads "
                         f"{observation.external_name(0)!r}")
    if keys[ADAPTED] != observation.external_name(0):
        raise ValueError(f"the {ADAPTED!r} encoder reads {keys[ADAPTED]!r}; camera adaptation expects "
                         f"{observation.external_name(0)!r}")
    return keys[ADAPTED]
