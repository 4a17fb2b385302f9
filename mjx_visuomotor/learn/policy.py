"""The visuomotor policy: per-camera encoder features + end effector + gripper -> an MLP -> action.

    params = policy.init(key, cfg, image_size=84)   # {"encoders": {"hand": ..., "external": ...}, "head": ...}
    actions = policy.make_act(cfg)(params, obs)      # (B, 4): xyz (m) + gripper 0/1; a `rollout` policy
    value, aux = policy.loss(params, batch, cfg, train=True)   # on a DemoLoader batch; aux: metrics, batch_stats

Each encoder's pytree is `nets` variables ({"params"} and, with BatchNorm, {"batch_stats"}); the MLP head's
parameters are a separate pytree. Observations are `observation.observe`'s / `data.DemoLoader`'s dicts
{"images": {"hand", "external_<k>": (B, H, W, 3) uint8}, "ee_pos": (B, 3), "gripper": (B, 1)};
`PolicyConfig.cameras` maps their image keys to encoder names ("external_0" -> "external"), so the same external
encoder reads whichever external camera the data names.

The MLP works in O(1) units: positions are taken relative to the workspace centre in units of XYZ_SCALE
(10 cm), the gripper opening as a fraction of fully open; its 4 outputs are xyz in those units and a gripper
"close" logit. The loss is xyz_weight * MSE(xyz, in XYZ_SCALE units, i.e. 100 x the MSE in m^2) +
gripper_weight * BCE(logit, label), the label's gripper being 0 (open) / 1 (close). With both weights 1 a 10 cm
error costs as much as a gripper logit at chance (BCE 0.69).

Adaptation to a moved external camera trains the external encoder only (`meta.split_encoder`): the head and
the hand encoder are a frozen pytree passed to the loss, and BatchNorm statistics stay frozen too.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_visuomotor import configs, geometry, observation
from mjx_visuomotor.learn import nets
from mjx_visuomotor.sim import controller, scene

XYZ_SCALE = 0.1  # m: the MLP's unit of position (inputs and outputs)
GRIPPER_CLOSE_THRESHOLD = controller.GRIPPER_CLOSED_THRESHOLD  # a gripper > this means "close"
_CENTER = np.asarray(geometry.WORKSPACE_CENTER, np.float32)
_ENCODER_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _pairs(field: str, v) -> tuple:
    items = v.items() if isinstance(v, Mapping) else v
    try:
        pairs = tuple((a, b) for a, b in items)
    except (TypeError, ValueError):
        raise ValueError(f"PolicyConfig.{field}={v!r} must be a mapping or a sequence of (key, value) pairs") from None
    return pairs


def _weight(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (math.isfinite(v) and v >= 0):
        raise ValueError(f"PolicyConfig.{name}={v!r} must be a finite number >= 0")
    return float(v)


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The policy: encoders, the camera -> encoder mapping, the MLP head and the loss weights.

    encoder: the config of every encoder; encoder_overrides: ((encoder name, EncoderConfig), ...) for those that
    differ. cameras: ((observation image key, encoder name), ...), in feature order (default hand, then the
    first external camera); a mapping is accepted. hidden: the MLP's hidden layer sizes (ReLU).
    xyz_weight, gripper_weight: loss weights (see the module docstring for the units).
    image_size: the square frame size the encoders were trained on; the encoders' heads pool over space, so any
    size would run, and a wrong one would silently give wrong actions: when set, every entry point refuses other
    sizes (`checkpoint.load_policy` sets it from the checkpoint; None: unchecked, for a fresh policy).
    """

    encoder: nets.EncoderConfig = nets.EncoderConfig()  # noqa: RUF009 - frozen, so sharing it is safe
    cameras: tuple[tuple[str, str], ...] = ((observation.HAND, "hand"), (observation.external_name(0), "external"))
    hidden: tuple[int, ...] = (256, 256)
    xyz_weight: float = 1.0
    gripper_weight: float = 1.0
    encoder_overrides: tuple[tuple[str, nets.EncoderConfig], ...] = ()
    image_size: int | None = None

    def __post_init__(self):
        if not isinstance(self.encoder, nets.EncoderConfig):
            raise ValueError(f"PolicyConfig.encoder must be a nets.EncoderConfig, got {type(self.encoder).__name__}")
        cams = _pairs("cameras", self.cameras)
        if not cams:
            raise ValueError("PolicyConfig.cameras is empty: the policy needs at least one camera")
        for key, name in cams:
            if not isinstance(key, str) or (key != observation.HAND and observation.external_index(key) is None):
                raise ValueError(f"PolicyConfig.cameras: observation key {key!r} must be 'hand' or 'external_<k>'")
            if not isinstance(name, str) or not _ENCODER_NAME.match(name):
                raise ValueError(f"PolicyConfig.cameras: encoder name {name!r} must be an identifier")
        keys, names = [k for k, _ in cams], [n for _, n in cams]
        if len(set(keys)) != len(keys) or len(set(names)) != len(names):
            raise ValueError(f"PolicyConfig.cameras={cams!r}: observation keys and encoder names must be unique "
                             f"(one encoder per camera)")
        object.__setattr__(self, "cameras", cams)
        over = _pairs("encoder_overrides", self.encoder_overrides)
        for name, c in over:
            if name not in names:
                raise ValueError(f"PolicyConfig.encoder_overrides: {name!r} is not an encoder (cameras map to "
                                 f"{names})")
            if not isinstance(c, nets.EncoderConfig):
                raise ValueError(f"PolicyConfig.encoder_overrides[{name!r}] must be a nets.EncoderConfig, got "
                                 f"{type(c).__name__}")
        if len({n for n, _ in over}) != len(over):
            raise ValueError(f"PolicyConfig.encoder_overrides names an encoder twice: {[n for n, _ in over]}")
        object.__setattr__(self, "encoder_overrides", over)
        hidden = self.hidden
        if isinstance(hidden, (str, bytes)) or not isinstance(hidden, Sequence) or any(
                isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in hidden):
            raise ValueError(f"PolicyConfig.hidden={hidden!r} must be a sequence of ints >= 1 (may be empty)")
        object.__setattr__(self, "hidden", tuple(int(h) for h in hidden))
        object.__setattr__(self, "xyz_weight", _weight("xyz_weight", self.xyz_weight))
        object.__setattr__(self, "gripper_weight", _weight("gripper_weight", self.gripper_weight))
        if self.xyz_weight == 0 and self.gripper_weight == 0:
            raise ValueError("PolicyConfig: xyz_weight and gripper_weight are both 0: the loss would be constant")
        size = self.image_size
        if size is not None and (isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1):
            raise ValueError(f"PolicyConfig.image_size={size!r} must be a frame size in pixels (int >= 1) or None")
        object.__setattr__(self, "image_size", None if size is None else int(size))

    @property
    def encoder_names(self) -> tuple[str, ...]:
        return tuple(n for _, n in self.cameras)

    def encoder_config(self, name: str) -> nets.EncoderConfig:
        if name not in self.encoder_names:
            raise ValueError(f"no encoder {name!r}; this policy has {list(self.encoder_names)}")
        return dict(self.encoder_overrides).get(name, self.encoder)

    @property
    def input_dim(self) -> int:
        """MLP input: every camera's features, then ee xyz (3) and gripper opening (1)."""
        return sum(self.encoder_config(n).feature_dim for n in self.encoder_names) + 4


class Head(nn.Module):
    """MLP: (B, input_dim) -> (B, 4) = xyz (XYZ_SCALE units, about the workspace centre) + gripper logit."""

    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, x):
        for i, h in enumerate(self.hidden):
            x = nn.relu(nn.Dense(h, name=f"hidden{i}")(x))
        return nn.Dense(4, name="out")(x)


VIEWS = {"hand": observation.HAND, "external": observation.external_name(0)}  # view name -> observation key


def views(cfg: PolicyConfig) -> tuple[str, ...]:
    """The views a policy reads, by name ("hand", "external"; another key as itself), in its feature order."""
    names = {k: v for v, k in VIEWS.items()}
    return tuple(names.get(k, k) for k, _ in cfg.cameras)


def with_views(cfg: PolicyConfig, keep: Sequence[str]) -> PolicyConfig:
    """`cfg` reading only the views `keep` ("hand", "external", or both), each through the encoder it had: the
    single-camera controls of a two-camera recipe (same encoders, head and loss; the MLP input shrinks)."""
    keep = (keep,) if isinstance(keep, str) else tuple(keep)
    have = views(cfg)
    bad = [v for v in keep if v not in have]
    if not keep or bad or len(set(keep)) != len(keep):
        raise ValueError(f"views {list(keep)} must be distinct views this policy reads: {list(have)}")
    cams = tuple(pair for pair, v in zip(cfg.cameras, have, strict=True) if v in keep)
    names = {n for _, n in cams}
    return dataclasses.replace(cfg, cameras=cams,
                               encoder_overrides=tuple((n, c) for n, c in cfg.encoder_overrides if n in names))


def _check_cfg(cfg) -> PolicyConfig:
    if not isinstance(cfg, PolicyConfig):
        raise ValueError(f"cfg must be a policy.PolicyConfig, got a {type(cfg).__name__}")
    return cfg


def init(key: jax.Array, cfg: PolicyConfig, image_size: int | tuple[int, int] | None = None) -> dict:
    """Fresh parameters {"encoders": {name: nets variables}, "head": MLP params}; BatchNorm encoders carry their
    "batch_stats" inside their own variables. image_size: default cfg.image_size, else 84."""
    cfg = _check_cfg(cfg)
    if image_size is None:
        image_size = cfg.image_size or 84
    elif cfg.image_size is not None and tuple(np.broadcast_to(image_size, 2)) != (cfg.image_size,) * 2:
        raise ValueError(f"init: image_size={image_size!r} but PolicyConfig.image_size={cfg.image_size}")
    k_enc, k_head = jax.random.split(key)
    encoders = nets.init_encoders(k_enc, {n: cfg.encoder_config(n) for n in cfg.encoder_names},
                                  image_size=image_size)
    return {"encoders": encoders, "head": _jitted_head_init(cfg.hidden, cfg.input_dim)(k_head)}


@functools.lru_cache(maxsize=32)
def _jitted_head_init(hidden: tuple[int, ...], input_dim: int) -> Callable:
    return jax.jit(lambda key: nets.fast_init(Head(hidden), key, jnp.zeros((1, input_dim), jnp.float32))["params"])


def _check_obs(obs, cfg: PolicyConfig) -> int:
    if not isinstance(obs, Mapping) or not all(k in obs for k in ("images", "ee_pos", "gripper")):
        raise ValueError("obs must be a dict with 'images', 'ee_pos' and 'gripper' (observation.observe / a "
                         f"DemoLoader batch), got {list(obs) if isinstance(obs, Mapping) else type(obs).__name__}")
    missing = [k for k, _ in cfg.cameras if k not in obs["images"]]
    if missing:
        raise ValueError(f"obs['images'] lacks camera(s) {missing} the policy reads; it has {list(obs['images'])}")
    b = None
    for k, _ in cfg.cameras:
        nets.check_images(obs["images"][k], f"obs['images'][{k!r}]")
        b = obs["images"][k].shape[0] if b is None else b
        if obs["images"][k].shape[0] != b:
            raise ValueError(f"camera batches differ: {[tuple(obs['images'][c].shape) for c, _ in cfg.cameras]}")
        hw = tuple(obs["images"][k].shape[1:3])
        if cfg.image_size is not None and hw != (cfg.image_size, cfg.image_size):
            raise ValueError(f"obs['images'][{k!r}] is {hw[0]}x{hw[1]} pixels; this policy was trained on "
                             f"{cfg.image_size}x{cfg.image_size} frames (PolicyConfig.image_size): render or resize "
                             f"to that size")
    for k, d in (("ee_pos", 3), ("gripper", 1)):
        shape = tuple(np.shape(obs[k]))
        if shape != (b, d):
            raise ValueError(f"obs[{k!r}] has shape {shape}; expected ({b}, {d}) for a batch of {b} images")
    return b


def _encoder_variables(variables: dict) -> dict:
    """Running statistics enter the forward pass as constants: no gradient reaches them, so an optimiser step
    leaves them exactly as they are (frozen in adaptation; replaced by `with_batch_stats` in BC)."""
    if "batch_stats" not in variables:
        return variables
    return {**variables, "batch_stats": jax.lax.stop_gradient(variables["batch_stats"])}


def features(params: dict, obs: dict, cfg: PolicyConfig, *, train: bool = False) -> tuple[jax.Array, dict]:
    """MLP input (B, cfg.input_dim): [camera features in cfg.cameras order, ee xyz, gripper], in the MLP's units;
    and {encoder name: new batch_stats} for BatchNorm encoders when train=True (else {})."""
    cfg = _check_cfg(cfg)
    _check_obs(obs, cfg)
    feats, stats = [], {}
    for key, name in cfg.cameras:
        ecfg, variables = cfg.encoder_config(name), _encoder_variables(params["encoders"][name])
        if train:
            f, new = nets.apply(variables, obs["images"][key], ecfg, train=True)
            if "batch_stats" in new:
                stats[name] = new["batch_stats"]
        else:
            f = nets.apply(variables, obs["images"][key], ecfg)
        feats.append(f)
    return mlp_input(feats, obs), stats


def mlp_input(camera_features: Sequence[jax.Array], obs: Mapping) -> jax.Array:
    """[camera features (in cfg.cameras order), ee xyz, gripper] in the MLP's units: (B, input_dim)."""
    ee = (jnp.asarray(obs["ee_pos"], jnp.float32) - _CENTER) / XYZ_SCALE
    grip = jnp.asarray(obs["gripper"], jnp.float32) / scene.GRIPPER_OPEN
    return jnp.concatenate(list(camera_features) + [ee, grip], axis=-1)


def head_outputs(head_params: dict, camera_features: Sequence[jax.Array], obs: Mapping,
                 cfg: PolicyConfig) -> jax.Array:
    """The MLP's raw (B, 4) output (xyz in XYZ_SCALE units about the workspace centre, gripper logit) from
    precomputed camera features: how camera adaptation scores actions through the frozen head."""
    return Head(cfg.hidden).apply({"params": head_params}, mlp_input(camera_features, obs))


def predict(params: dict, obs: dict, cfg: PolicyConfig, *, train: bool = False) -> tuple[jax.Array, jax.Array,
                                                                                          dict]:
    """(xyz (B, 3) in metres, gripper close logit (B,), new batch_stats as in `features`)."""
    x, stats = features(params, obs, cfg, train=train)
    out = Head(cfg.hidden).apply({"params": params["head"]}, x)
    return _CENTER + XYZ_SCALE * out[:, :3], out[:, 3], stats


def act(params: dict, obs: dict, cfg: PolicyConfig) -> jax.Array:
    """(B, 4) actions: predicted xyz (m) and gripper 1.0 (close) if the logit > 0 else 0.0. BatchNorm uses its
    stored statistics. For `rollout`, use `make_act(cfg)`, which has the (params, obs) signature."""
    xyz, logit, _ = predict(params, obs, cfg)
    return jnp.concatenate([xyz, (logit > 0).astype(jnp.float32)[:, None]], axis=-1)


@functools.lru_cache(maxsize=64)
def make_act(cfg: PolicyConfig) -> Callable[[dict, dict], jax.Array]:
    """`act` bound to cfg as a `policy(params, obs)` for `rollout.rollout`. Cached per (frozen, hashable) config:
    rollout jits each policy function once and keys its cache on the function object, so every DAgger round /
    evaluation with an equal config gets this same function and new params compile nothing."""
    _check_cfg(cfg)

    def policy_act(params: dict, obs: dict) -> jax.Array:
        return act(params, obs, cfg)

    policy_act.__doc__ = f"policy.act with {cfg!r}"
    policy_act.cameras = tuple(k for k, _ in cfg.cameras)  # what it reads: `rollout` renders only these
    return policy_act


def loss(params: dict, batch: dict, cfg: PolicyConfig, *, train: bool = False) -> tuple[jax.Array, dict]:
    """BC loss on a DemoLoader batch (observations + "actions" (B, 4), the expert's labels):
    xyz_weight * MSE(xyz / XYZ_SCALE) + gripper_weight * BCE(gripper logit, label > 0.5).

    Returns (scalar, aux): aux["metrics"] = {loss, xyz_mse (XYZ_SCALE units), gripper_bce, xyz_error_m (mean
    Euclidean error, m), gripper_accuracy}; aux["batch_stats"] = {encoder: new stats} (BatchNorm with
    train=True; else {}), to be put back with `with_batch_stats`. train=False freezes BatchNorm statistics.
    """
    cfg = _check_cfg(cfg)
    if not isinstance(batch, Mapping) or "actions" not in batch:
        raise ValueError("batch must be a DemoLoader batch with 'actions' (B, 4) (the expert's labels)")
    b = _check_obs(batch, cfg)
    if tuple(np.shape(batch["actions"])) != (b, 4):
        raise ValueError(f"batch['actions'] has shape {tuple(np.shape(batch['actions']))}; expected ({b}, 4)")
    xyz, logit, stats = predict(params, batch, cfg, train=train)
    labels = jnp.asarray(batch["actions"], jnp.float32)
    close = (labels[:, 3] > GRIPPER_CLOSE_THRESHOLD).astype(jnp.float32)
    mse = jnp.mean(((xyz - labels[:, :3]) / XYZ_SCALE) ** 2)
    bce = jnp.mean(optax.sigmoid_binary_cross_entropy(logit, close))
    value = cfg.xyz_weight * mse + cfg.gripper_weight * bce
    metrics = {"loss": value, "xyz_mse": mse, "gripper_bce": bce,
               "xyz_error_m": jnp.mean(jnp.linalg.norm(xyz - labels[:, :3], axis=-1)),
               "gripper_accuracy": jnp.mean(((logit > 0) == (close > 0)).astype(jnp.float32))}
    return value, {"metrics": metrics, "batch_stats": stats}


def with_batch_stats(params: dict, batch_stats: Mapping[str, Any]) -> dict:
    """params with the given encoders' batch_stats replaced (a new dict; the input is untouched)."""
    encoders = dict(params["encoders"])
    for name, stats in batch_stats.items():
        if "batch_stats" not in encoders.get(name, {}):
            raise ValueError(f"encoder {name!r} has no batch_stats to replace (encoders: {list(encoders)})")
        encoders[name] = {**encoders[name], "batch_stats": stats}
    return {**params, "encoders": encoders}


def trainable_mask(params: dict) -> dict:
    """A pytree of bools like params: False for BatchNorm running statistics, True for every weight (for
    `optax.masked`, e.g. so weight decay cannot touch the statistics; their gradient is zero anyway)."""
    return {"head": jax.tree.map(lambda _: True, params["head"]),
            "encoders": {name: {coll: jax.tree.map(lambda _, c=coll: c != "batch_stats", tree)
                                for coll, tree in variables.items()}
                         for name, variables in params["encoders"].items()}}


def config_to_dict(cfg: PolicyConfig) -> dict:
    """A PolicyConfig as JSON values (for checkpoints and run folders); `config_from_dict` inverts it."""
    cfg = _check_cfg(cfg)
    enc = lambda c: {k: list(v) if isinstance(v, tuple) else v  # noqa: E731
                     for k, v in dataclasses.asdict(c).items()}
    return {"encoder": enc(cfg.encoder), "cameras": [list(p) for p in cfg.cameras], "hidden": list(cfg.hidden),
            "xyz_weight": cfg.xyz_weight, "gripper_weight": cfg.gripper_weight,
            "encoder_overrides": [[n, enc(c)] for n, c in cfg.encoder_overrides],
            **({} if cfg.image_size is None else {"image_size": cfg.image_size})}


def config_from_dict(d: Mapping) -> PolicyConfig:
    """The PolicyConfig of `config_to_dict`'s output; ValueError naming the field for anything else."""
    kw = configs.json_fields(d, PolicyConfig, "a policy config")

    def enc(v, where):
        v = configs.json_fields(v, nets.EncoderConfig, f"policy config {where}")
        return nets.EncoderConfig(**{k: tuple(x) if isinstance(x, list) else x for k, x in v.items()})

    if "encoder" in kw:
        kw["encoder"] = enc(kw["encoder"], "'encoder'")
    if "encoder_overrides" in kw:
        kw["encoder_overrides"] = tuple((n, enc(c, f"encoder_overrides[{n!r}]")) for n, c in kw["encoder_overrides"])
    for k in ("cameras",):
        if k in kw:
            kw[k] = tuple(tuple(p) for p in kw[k])
    if "hidden" in kw and isinstance(kw["hidden"], list):
        kw["hidden"] = tuple(kw["hidden"])
    return PolicyConfig(**kw)
