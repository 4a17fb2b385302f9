"""Perception: one ResNet-18 encoder per camera, uint8 images -> a feature vector (Flax linen, functional).

    variables = nets.init(key, cfg, image_size=84)     # {"params": ..., "batch_stats": ... (BatchNorm only)}
    feats = nets.apply(variables, images, cfg)          # (B, H, W, 3) uint8 -> (B, cfg.feature_dim) float32
    feats, variables = nets.apply(variables, images, cfg, train=True)   # BatchNorm: new batch statistics

Flax linen, not NNX: a linen model is a pure function of a variables pytree, so `jax.grad`, `vmap` and MAML's
inner loop see plain arrays (NNX's BatchNorm under `jax.grad` raised "Cannot mutate BatchStat from a different
trace level", measured on this project's CPUs). The trunk is torchvision's ResNet-18 without its fc layer: a 7x7/2 stem
conv, a 3x3/2 max-pool, stages of BasicBlocks (2-2-2-2) at widths w-2w-4w-8w, 1x1 projection shortcuts where
the shape changes, convolutions without bias and torchvision's explicit paddings; at width 64 it has
torchvision's 11,176,512 parameters. Heads: global average pooling (the paper's; 8w = 512 features at width
64) or a robomimic-style spatial softmax (K keypoints: where things are, which average pooling throws away).

Normalisation is inside the model: uint8 -> [0, 1] -> (x - mean) / std with the ImageNet mean/std (so
torchvision weights could be ported unchanged; nothing here is pretrained).

Norms: GroupNorm by default (per sample, so MAML's inner loop on a few images sees no batch coupling); BatchNorm
keeps its running statistics in the `batch_stats` collection: `apply(..., train=True)` normalises with the
batch's statistics and returns the updated collection as a value (nothing is mutated, so it works inside
`jax.grad`); `train=False` uses the stored statistics frozen. Adaptation (fine-tuning, MAML's inner loop) runs
with train=False: the statistics learned in BC stay fixed while the weights adapt.

CPU trap: inputs whose last stage ends on a 2x2 map (64x64) hit a naive-loop XLA convolution; 84x84 ends on
3x3 (`feature_map_size`). Time at 84 px or >= 80.

The stem is torchvision's form, `stem_conv` and `stem_pool`. benchmarks/trunk_forms.py measured equal forms that XLA's
CPU kernels run faster (a space-to-depth 4x4/1 convolution; the max of 9 strided views): act at the evaluation cell's
batch 1.09-1.38x, a BC step 1.03-1.07x. They are not adopted: another float rounding order retrains every published
run to other numbers (the quick study's fixed baseline went from 0.82 to 0.76 on its 50 held-out configurations, seed
0), and the presets' recipes are not yet robust to that.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

IMAGENET_MEAN = (0.485, 0.456, 0.406)  # RGB, on [0, 1] pixels
IMAGENET_STD = (0.229, 0.224, 0.225)
NORMS = ("group", "batch")
HEADS = ("avgpool", "spatial_softmax")
NORM_EPS = 1e-5  # torchvision's BatchNorm/GroupNorm epsilon

Variables = dict  # {"params": ..., "batch_stats": ... (BatchNorm only)}


def _int(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise ValueError(f"EncoderConfig.{name}={v!r} must be an int >= {lo}")
    return int(v)


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """One camera's encoder. Defaults: the paper's ResNet-18 (width 64, average pooling), with GroupNorm.

    width: base channels (stage widths width * 1, 2, 4, 8; 64 = ResNet-18, 16 or 32 for CPU presets).
    stage_sizes: BasicBlocks per stage ((2, 2, 2, 2) = ResNet-18, (3, 4, 6, 3) = ResNet-34).
    norm: "group" | "batch". groups: GroupNorm groups; a layer with C < groups channels uses C groups
    (so widths below 32 work), and every layer's channel count must divide evenly.
    head: "avgpool" (8w features) | "spatial_softmax" (2K features: the expected (x, y) in [-1, 1] of each of
    `keypoints` softmax maps from a 1x1 conv on the last stage). temperature: the softmax temperature (its
    initial value if learnable_temperature; it is then learned as a log so it stays positive).
    bn_momentum: BatchNorm running-average decay (0.9 = torchvision's momentum 0.1).
    """

    width: int = 64
    stage_sizes: tuple[int, ...] = (2, 2, 2, 2)
    norm: str = "group"
    groups: int = 32
    head: str = "avgpool"
    keypoints: int = 32
    temperature: float = 1.0
    learnable_temperature: bool = False
    bn_momentum: float = 0.9

    def __post_init__(self):
        _int("width", self.width, 1)
        sizes = self.stage_sizes
        if isinstance(sizes, (str, bytes)) or not isinstance(sizes, Sequence) or not sizes:
            raise ValueError(f"EncoderConfig.stage_sizes={sizes!r} must be a non-empty sequence of ints >= 1")
        object.__setattr__(self, "stage_sizes", tuple(_int("stage_sizes", s, 1) for s in sizes))
        if self.norm not in NORMS:
            raise ValueError(f"EncoderConfig.norm={self.norm!r} must be one of {NORMS}")
        _int("groups", self.groups, 1)
        for c in self.stage_widths:
            if c % min(self.groups, c):
                raise ValueError(f"EncoderConfig.groups={self.groups} does not divide the {c} channels of a stage "
                                 f"(width={self.width}): use a power of two or a divisor of the width")
        if self.head not in HEADS:
            raise ValueError(f"EncoderConfig.head={self.head!r} must be one of {HEADS}")
        _int("keypoints", self.keypoints, 1)
        t = self.temperature
        if isinstance(t, bool) or not isinstance(t, (int, float, np.floating)) or not (math.isfinite(t) and t > 0):
            raise ValueError(f"EncoderConfig.temperature={t!r} must be a finite number > 0")
        if not isinstance(self.learnable_temperature, bool):
            raise ValueError(f"EncoderConfig.learnable_temperature={self.learnable_temperature!r} must be a bool")
        m = self.bn_momentum
        if isinstance(m, bool) or not isinstance(m, (int, float, np.floating)) or not 0 <= m < 1:
            raise ValueError(f"EncoderConfig.bn_momentum={m!r} must be a number in [0, 1)")

    @property
    def stage_widths(self) -> tuple[int, ...]:
        return tuple(self.width * 2**i for i in range(len(self.stage_sizes)))

    @property
    def feature_dim(self) -> int:
        """Length of the feature vector: 8 * width (avgpool, 512 at width 64) or 2 * keypoints."""
        return self.stage_widths[-1] if self.head == "avgpool" else 2 * self.keypoints


def _conv_out(n: int, kernel: int, stride: int, pad: int) -> int:
    return (n + 2 * pad - kernel) // stride + 1


def feature_map_size(cfg: EncoderConfig, image_size: int | tuple[int, int]) -> tuple[int, int]:
    """(h, w) of the last stage's map for an (H, W) input (84 -> 3x3; 64 -> 2x2, the slow-convolution trap)."""
    out = []
    for n in _hw(image_size):
        n = _conv_out(_conv_out(n, 7, 2, 3), 3, 2, 1)  # stem conv, max-pool
        for _ in cfg.stage_sizes[1:]:
            n = _conv_out(n, 3, 2, 1)
        out.append(n)
    return out[0], out[1]


def _hw(image_size) -> tuple[int, int]:
    hw = (image_size, image_size) if isinstance(image_size, (int, np.integer)) else tuple(image_size)
    if len(hw) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 for v in hw):
        raise ValueError(f"image_size={image_size!r} must be an int or an (H, W) pair of ints >= 1")
    return int(hw[0]), int(hw[1])


def check_images(images, name: str = "images") -> None:
    """ValueError unless images is a (B, H, W, 3) uint8 array (numpy, JAX or a tracer)."""
    shape, dtype = getattr(images, "shape", None), getattr(images, "dtype", None)
    if shape is None or dtype is None:
        raise ValueError(f"{name} must be a (B, H, W, 3) uint8 array, got a {type(images).__name__}")
    if len(shape) != 4 or shape[-1] != 3:
        raise ValueError(f"{name} must have shape (B, H, W, 3) (RGB, channels last), got {tuple(shape)}")
    if dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 (raw pixels; normalisation is inside the encoder), got {dtype} "
                         f"of shape {tuple(shape)}")


def normalize(images: jax.Array) -> jax.Array:
    """(B, H, W, 3) uint8 -> float32, ImageNet-standardised: (x / 255 - mean) / std."""
    x = images.astype(jnp.float32) / 255.0
    return (x - jnp.asarray(IMAGENET_MEAN, jnp.float32)) / jnp.asarray(IMAGENET_STD, jnp.float32)


Norm = Callable[..., nn.Module]  # norm(channels, name=...) -> a linen norm layer


def make_norm(kind: str, groups: int, momentum: float, train: bool) -> Norm:
    """The norm partial the blocks use: GroupNorm (min(groups, C) groups) or BatchNorm (batch statistics when
    training, the stored running averages otherwise)."""
    if kind == "batch":
        return lambda channels, name: nn.BatchNorm(use_running_average=not train, momentum=momentum,
                                                   epsilon=NORM_EPS, name=name)
    return lambda channels, name: nn.GroupNorm(num_groups=min(groups, channels), epsilon=NORM_EPS, name=name)


def stem_conv(features: int, name: str) -> nn.Module:
    """torchvision's stem convolution: 7x7, stride 2, pad 3, no bias (benchmarks/trunk_forms.py swaps in another
    form of the same function to time it)."""
    return nn.Conv(features, (7, 7), strides=(2, 2), padding=((3, 3), (3, 3)), use_bias=False, name=name)


def stem_pool(x: jax.Array) -> jax.Array:
    """torchvision's stem max-pool: 3x3, stride 2, pad 1."""
    return nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))


_conv3x3 = functools.partial(nn.Conv, kernel_size=(3, 3), padding=((1, 1), (1, 1)), use_bias=False)


class BasicBlock(nn.Module):
    """torchvision's BasicBlock: two 3x3 convs + norms, identity shortcut or 1x1 projection where shape changes."""

    filters: int
    strides: int
    norm: Norm

    @nn.compact
    def __call__(self, x):
        y = _conv3x3(self.filters, strides=(self.strides, self.strides), name="conv1")(x)
        y = nn.relu(self.norm(self.filters, name="norm1")(y))
        y = _conv3x3(self.filters, name="conv2")(y)
        y = self.norm(self.filters, name="norm2")(y)
        if self.strides != 1 or x.shape[-1] != self.filters:
            x = nn.Conv(self.filters, (1, 1), strides=(self.strides, self.strides), use_bias=False,
                        name="proj_conv")(x)
            x = self.norm(self.filters, name="proj_norm")(x)
        return nn.relu(x + y)


class ResNet(nn.Module):
    """The trunk: stem + stages of BasicBlocks -> the last stage's (B, h, w, 8w) map (no pooling, no fc)."""

    stage_sizes: tuple[int, ...]
    width: int
    norm: Norm

    @nn.compact
    def __call__(self, x):
        x = stem_conv(self.width, name="stem_conv")(x)
        x = nn.relu(self.norm(self.width, name="stem_norm")(x))
        x = stem_pool(x)
        for i, n_blocks in enumerate(self.stage_sizes):
            for j in range(n_blocks):
                x = BasicBlock(self.width * 2**i, 2 if i > 0 and j == 0 else 1, self.norm,
                               name=f"stage{i + 1}_block{j + 1}")(x)
        return x


class SpatialSoftmax(nn.Module):
    """robomimic's spatial softmax: 1x1 conv to K maps, softmax over space per map (/ temperature), expected
    (x, y) in [-1, 1] per map (x along width, y along height) -> (B, 2K) as [x_0, y_0, x_1, y_1, ...]."""

    keypoints: int
    temperature: float = 1.0
    learnable_temperature: bool = False

    @nn.compact
    def __call__(self, x):
        b, h, w, _ = x.shape
        maps = nn.Conv(self.keypoints, (1, 1), name="keypoint_conv")(x)  # (B, h, w, K)
        t = self.temperature
        if self.learnable_temperature:  # learned as a log-factor on the configured value: stays positive
            t = t * jnp.exp(self.param("log_temperature_scale", nn.initializers.zeros, ()))
        attn = jax.nn.softmax(maps.reshape(b, h * w, self.keypoints) / t, axis=1)  # (B, h*w, K)
        ys, xs = jnp.meshgrid(jnp.linspace(-1.0, 1.0, h), jnp.linspace(-1.0, 1.0, w), indexing="ij")
        pos = jnp.stack([xs.reshape(-1), ys.reshape(-1)], axis=-1)  # (h*w, 2)
        return jnp.einsum("bnk,nd->bkd", attn, pos).reshape(b, 2 * self.keypoints)


class Encoder(nn.Module):
    """uint8 (B, H, W, 3) -> normalise -> ResNet trunk -> head -> (B, cfg.feature_dim) float32."""

    cfg: EncoderConfig

    @nn.compact
    def __call__(self, images, train: bool = False):
        cfg = self.cfg
        norm = make_norm(cfg.norm, cfg.groups, cfg.bn_momentum, train)
        x = ResNet(cfg.stage_sizes, cfg.width, norm, name="trunk")(normalize(images))
        if cfg.head == "avgpool":
            return jnp.mean(x, axis=(1, 2))
        return SpatialSoftmax(cfg.keypoints, cfg.temperature, cfg.learnable_temperature, name="head")(x)


def _check_cfg(cfg) -> EncoderConfig:
    if not isinstance(cfg, EncoderConfig):
        raise ValueError(f"cfg must be an nets.EncoderConfig, got a {type(cfg).__name__}")
    return cfg


def init(key: jax.Array, cfg: EncoderConfig, image_size: int | tuple[int, int] = 84) -> Variables:
    """A fresh encoder: {"params": ..., "batch_stats": ... (BatchNorm only)}, a plain dict pytree.

    image_size (H or (H, W)) only traces the model: no parameter depends on it (any size >= 1 keeps a map of at
    least 1x1), so the same variables serve every resolution.
    """
    cfg = _check_cfg(cfg)
    hw = _hw(image_size)
    return _jitted_init(cfg, hw)(key)


@functools.lru_cache(maxsize=32)
def _jitted_init(cfg: EncoderConfig, hw: tuple[int, int]) -> Callable:
    """One compiled initialiser per (config, size)."""
    return jax.jit(lambda key: fast_init(Encoder(cfg), key, jnp.zeros((1, *hw, 3), jnp.uint8), train=False))


_CONSTANT_LEAVES = {"bias": 0.0, "scale": 1.0, "mean": 0.0, "var": 1.0}  # linen's defaults for these names


def fast_init(module: nn.Module, key: jax.Array, *args, **kwargs) -> dict:
    """`module.init(key, *args, **kwargs)` with every kernel drawn in ONE random call: linen draws one per
    kernel, and XLA on CPU (with --xla_cpu_use_fusion_emitters=false) compiles each threefry draw in ~0.6 s,
    16 s for a ResNet-18 (measured). Values follow linen's defaults: "kernel" ~ lecun normal (truncated
    normal, variance 1/fan_in, fan_in = all but the last axis), "bias" 0, norm "scale" 1, BatchNorm "mean" 0 /
    "var" 1, "log_*_scale" 0. Any other leaf name is refused (a new layer type needs a rule here).
    """
    shapes = jax.eval_shape(lambda k: module.init(k, *args, **kwargs), key)  # structure only: nothing runs
    flat, treedef = jax.tree_util.tree_flatten_with_path(dict(shapes))
    names = [str(getattr(path[-1], "key", path[-1])) for path, _ in flat]
    for name, (path, _) in zip(names, flat):
        if name != "kernel" and name not in _CONSTANT_LEAVES and not (name.startswith("log_") and
                                                                       name.endswith("_scale")):
            raise ValueError(f"fast_init has no rule for parameter {jax.tree_util.keystr(path)}")
    kernels = [leaf for name, (_, leaf) in zip(names, flat) if name == "kernel"]
    total = sum(math.prod(k.shape) for k in kernels)
    # lecun_normal: truncated to +-2 std, std corrected so the truncated distribution has variance 1/fan_in.
    noise = jax.random.truncated_normal(key, -2.0, 2.0, (total,), jnp.float32) / 0.87962566103423978
    leaves, offset = [], 0
    for name, (_, leaf) in zip(names, flat):
        if name == "kernel":
            n = math.prod(leaf.shape)
            fan_in = math.prod(leaf.shape[:-1])
            leaves.append((noise[offset:offset + n] / math.sqrt(fan_in)).reshape(leaf.shape).astype(leaf.dtype))
            offset += n
        else:
            leaves.append(jnp.full(leaf.shape, _CONSTANT_LEAVES.get(name, 0.0), leaf.dtype))
    return dict(jax.tree_util.tree_unflatten(treedef, leaves))


def init_encoders(key: jax.Array, cfg: EncoderConfig | Mapping[str, EncoderConfig],
                  names: Sequence[str] = ("hand", "external"),
                  image_size: int | tuple[int, int] = 84) -> dict[str, Variables]:
    """One encoder per camera, each its own pytree: {name: variables}. cfg: one config for all, or
    {name: config} (then `names` is its keys). Keys: one split of `key` per name, in order."""
    cfgs = dict(cfg) if isinstance(cfg, Mapping) else {n: cfg for n in names}
    if not cfgs or len(set(cfgs)) != len(cfgs):
        raise ValueError(f"encoder names {list(cfgs)} must be non-empty and unique")
    keys = jax.random.split(key, len(cfgs))
    return {n: init(k, c, image_size) for k, (n, c) in zip(keys, cfgs.items())}


def _check_variables(variables, cfg: EncoderConfig) -> None:
    if not isinstance(variables, Mapping) or "params" not in variables:
        raise ValueError("encoder variables must be a dict with a 'params' collection (from nets.init)")
    if (cfg.norm == "batch") != ("batch_stats" in variables):
        raise ValueError(f"cfg.norm={cfg.norm!r} but the variables {'lack' if cfg.norm == 'batch' else 'have'} "
                         f"a 'batch_stats' collection: they come from another config")


def apply(variables: Variables, images, cfg: EncoderConfig, *, train: bool = False):
    """Features of (B, H, W, 3) uint8 images: (B, cfg.feature_dim) float32.

    train=False: returns the features (BatchNorm: normalised by the stored statistics, frozen). train=True:
    returns (features, variables) with BatchNorm's `batch_stats` updated from this batch (GroupNorm: the same
    variables); pure, so it can sit inside `jax.grad` (use has_aux for the new statistics).
    """
    cfg = _check_cfg(cfg)
    check_images(images)
    _check_variables(variables, cfg)
    model = Encoder(cfg)
    if not train:
        return model.apply(variables, images, train=False)
    if cfg.norm != "batch":
        return model.apply(variables, images, train=True), variables
    feats, updates = model.apply(variables, images, train=True, mutable=["batch_stats"])
    return feats, {**variables, "batch_stats": updates["batch_stats"]}


def num_params(variables: Variables) -> int:
    """Number of trainable parameters (the 'params' collection; not BatchNorm's running statistics).
    Works on `jax.eval_shape` output too."""
    return int(sum(math.prod(x.shape) for x in jax.tree.leaves(variables["params"])))

