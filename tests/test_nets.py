"""Perception encoders (`learn.nets`): torchvision's ResNet-18 count, both heads, both norms, input checks."""

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_visuomotor.learn import nets

TORCHVISION_RESNET18_NO_FC = 11_176_512  # sum(p.numel() for p in resnet18().parameters()) - fc (512*1000+1000)
SIZE = 84
KEY = jax.random.PRNGKey(0)
apply = jax.jit(nets.apply, static_argnums=2, static_argnames="train")  # eager linen dispatches op by op


def _images(b, seed=0, size=SIZE):
    return np.random.default_rng(seed).integers(0, 256, (b, size, size, 3), dtype=np.uint8)


def _shapes(cfg, size=SIZE):
    return jax.eval_shape(functools.partial(nets.init, cfg=cfg, image_size=size), KEY)


@pytest.mark.parametrize("norm", nets.NORMS)
def test_width_64_has_torchvision_resnet18_parameter_count(norm):
    cfg = nets.EncoderConfig(width=64, norm=norm)
    v = _shapes(cfg)
    assert nets.num_params(v) == TORCHVISION_RESNET18_NO_FC
    assert cfg.feature_dim == 512
    # BatchNorm's running mean + var (20 norm layers, 4,800 channels) are state, not parameters.
    assert sum(x.size for x in jax.tree.leaves(v.get("batch_stats", {}))) == (9600 if norm == "batch" else 0)
    out = jax.eval_shape(lambda v, x: nets.apply(v, x, cfg), v, jax.ShapeDtypeStruct((32, SIZE, SIZE, 3), jnp.uint8))
    assert out.shape == (32, 512) and out.dtype == jnp.float32
    # The spatial-softmax head adds only its 1x1 keypoint conv (+ a log-temperature factor when learnable).
    ss = nets.EncoderConfig(head="spatial_softmax", keypoints=32, learnable_temperature=True, norm=norm)
    assert nets.num_params(_shapes(ss)) == TORCHVISION_RESNET18_NO_FC + 512 * 32 + 32 + 1


def test_last_stage_map_sizes():
    cfg = nets.EncoderConfig(width=4)
    assert nets.feature_map_size(cfg, 84) == (3, 3)  # the fast case
    assert nets.feature_map_size(cfg, 64) == (2, 2)  # MEASUREMENTS.md's slow-convolution trap
    assert nets.feature_map_size(cfg, (96, 128)) == (3, 4)
    blocks = [k for k in _shapes(cfg)["params"]["trunk"] if k.startswith("stage")]
    assert blocks == [f"stage{i}_block{j}" for i in range(1, 5) for j in (1, 2)]
    proj = [k for k, v in _shapes(cfg)["params"]["trunk"].items() if "proj_conv" in v]
    assert proj == ["stage2_block1", "stage3_block1", "stage4_block1"]  # shortcuts only where the shape changes


@pytest.mark.parametrize("head,dim", [("avgpool", 32), ("spatial_softmax", 2 * 5)])
def test_both_heads_give_features_of_the_documented_size(head, dim):
    cfg = nets.EncoderConfig(width=4, groups=2, head=head, keypoints=5)
    v = nets.init(KEY, cfg)
    f = jax.jit(lambda v, x: nets.apply(v, x, cfg))(v, _images(3))
    assert f.shape == (3, dim) == (3, cfg.feature_dim) and np.isfinite(f).all()
    if head == "avgpool":
        assert (f >= 0).all()  # pooled after the final ReLU
    else:
        assert (np.abs(f) <= 1).all()  # expected coordinates in [-1, 1]


def test_spatial_softmax_finds_the_hot_spot():
    """With an identity keypoint conv, each keypoint is the expected (x, y) of its channel's peak."""
    h, w = 5, 7
    maps = np.zeros((1, h, w, 2), np.float32)
    maps[0, 1, 6, 0] = 50.0  # row 1, column 6 -> x = +1, y = -0.5
    maps[0, 4, 0, 1] = 50.0  # row 4, column 0 -> x = -1, y = +1
    mod = nets.SpatialSoftmax(keypoints=2)
    params = {"params": {"keypoint_conv": {"kernel": jnp.eye(2)[None, None], "bias": jnp.zeros(2)}}}
    np.testing.assert_allclose(mod.apply(params, maps), [[1.0, -0.5, -1.0, 1.0]], atol=1e-5)
    # A flat map averages to the centre; a higher temperature pulls keypoints towards it.
    np.testing.assert_allclose(mod.apply(params, np.zeros_like(maps)), [[0.0] * 4], atol=1e-6)
    hot = nets.SpatialSoftmax(keypoints=2, temperature=100.0).apply(params, maps)
    assert np.all(np.abs(hot) < np.abs(mod.apply(params, maps)) + 1e-6) and np.abs(hot).max() < 0.5


def test_normalisation_is_imagenet_standardisation_inside_the_model():
    mean = np.round(np.asarray(nets.IMAGENET_MEAN) * 255).astype(np.uint8)
    x = nets.normalize(np.broadcast_to(mean, (1, 2, 2, 3)))
    np.testing.assert_allclose(x, 0.0, atol=0.01)
    np.testing.assert_allclose(nets.normalize(np.full((1, 1, 1, 3), 255, np.uint8))[0, 0, 0],
                               (1 - np.asarray(nets.IMAGENET_MEAN)) / np.asarray(nets.IMAGENET_STD), rtol=1e-6)


def test_groupnorm_has_no_state_and_treats_samples_independently():
    cfg = nets.EncoderConfig(width=4, groups=2)
    v = nets.init(KEY, cfg)
    assert set(v) == {"params"}
    x = _images(3, seed=1)
    f, v2 = apply(v, x, cfg, train=True)
    jax.tree.map(np.testing.assert_array_equal, v2, v)  # GroupNorm: nothing to update
    np.testing.assert_allclose(apply(v, x[:1], cfg), f[:1], rtol=1e-5, atol=1e-6)  # batch-independent


def test_batchnorm_train_returns_new_stats_eval_uses_frozen_ones():
    cfg = nets.EncoderConfig(width=4, norm="batch")
    v = nets.init(KEY, cfg)
    assert set(v) == {"params", "batch_stats"}
    before = jax.tree.map(np.array, v)
    x = _images(4, seed=2)
    f_train, v_new = apply(v, x, cfg, train=True)
    # New statistics come back as a value; the inputs are untouched.
    jax.tree.map(np.testing.assert_array_equal, jax.tree.map(np.array, v), before)
    moved = jax.tree.map(lambda a, b: not np.array_equal(a, b), v_new["batch_stats"], v["batch_stats"])
    assert all(jax.tree.leaves(moved))
    jax.tree.map(np.testing.assert_array_equal, v_new["params"], v["params"])
    # Training mode couples samples (batch statistics); eval mode uses the stored statistics, per sample.
    f1, _ = apply(v, x[:2], cfg, train=True)
    assert not np.allclose(f1, f_train[:2], atol=1e-4)
    e_all = apply(v_new, x, cfg)
    np.testing.assert_allclose(apply(v_new, x[:1], cfg), e_all[:1], rtol=1e-5, atol=1e-6)
    assert not np.allclose(e_all, apply(v, x, cfg), atol=1e-4)  # the statistics are used


def test_batchnorm_update_works_inside_jax_grad():
    cfg = nets.EncoderConfig(width=4, norm="batch")
    v = nets.init(KEY, cfg)
    x = _images(2, seed=3)

    def objective(params, stats):
        f, new = nets.apply({"params": params, "batch_stats": stats}, x, cfg, train=True)
        return jnp.sum(f**2), new["batch_stats"]

    (val, new_stats), g = jax.jit(jax.value_and_grad(objective, has_aux=True))(v["params"], v["batch_stats"])
    _, ref = apply(v, x, cfg, train=True)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), new_stats,
                 ref["batch_stats"])
    assert np.isfinite(val) and all(np.isfinite(leaf).all() for leaf in jax.tree.leaves(g))
    assert jax.tree.structure(g) == jax.tree.structure(v["params"])


def test_one_encoder_per_camera_each_its_own_pytree():
    cfg = nets.EncoderConfig(width=4)
    enc = nets.init_encoders(KEY, cfg, names=("hand", "external"))
    assert list(enc) == ["hand", "external"]
    assert jax.tree.structure(enc["hand"]) == jax.tree.structure(enc["external"])
    hand, ext = (enc[n]["params"]["trunk"]["stem_conv"]["kernel"] for n in ("hand", "external"))
    assert not np.array_equal(hand, ext)  # independent initialisations
    mixed = nets.init_encoders(KEY, {"hand": cfg, "external": nets.EncoderConfig(width=8)})
    assert mixed["external"]["params"]["trunk"]["stem_conv"]["kernel"].shape == (7, 7, 3, 8)
    with pytest.raises(ValueError, match="non-empty and unique"):
        nets.init_encoders(KEY, cfg, names=())


@pytest.mark.parametrize("images,match", [
    (np.zeros((2, SIZE, SIZE, 3), np.float32), r"must be uint8 .* got float32 of shape \(2, 84, 84, 3\)"),
    (np.zeros((SIZE, SIZE, 3), np.uint8), r"shape \(B, H, W, 3\) .* got \(84, 84, 3\)"),
    (np.zeros((2, SIZE, SIZE, 4), np.uint8), r"got \(2, 84, 84, 4\)"),
    (np.zeros((2, 3, SIZE, SIZE), np.uint8), r"channels last.*got \(2, 3, 84, 84\)"),
    ([[1, 2, 3]], "got a list"),
])
def test_bad_images_are_refused_with_their_shape_and_dtype(images, match):
    cfg = nets.EncoderConfig(width=4)
    v = _shapes(cfg)
    with pytest.raises(ValueError, match=match):
        nets.apply(v, images, cfg)


def test_variables_from_another_norm_are_refused():
    gn, bn = nets.EncoderConfig(width=4), nets.EncoderConfig(width=4, norm="batch")
    with pytest.raises(ValueError, match="lack a 'batch_stats'"):
        nets.apply(_shapes(gn), _images(1), bn)
    with pytest.raises(ValueError, match="have a 'batch_stats'"):
        nets.apply(_shapes(bn), _images(1), gn)


@pytest.mark.parametrize("kwargs,match", [
    ({"width": 0}, r"width=0 must be an int >= 1"),
    ({"width": 4.0}, r"width=4.0"),
    ({"norm": "layer"}, r"norm='layer' must be one of \('group', 'batch'\)"),
    ({"width": 48, "groups": 32}, r"groups=32 does not divide the 48 channels"),
    ({"head": "flatten"}, r"head='flatten'"),
    ({"keypoints": 0}, r"keypoints=0"),
    ({"temperature": -1.0}, r"temperature=-1.0"),
    ({"temperature": float("nan")}, r"temperature=nan"),
    ({"stage_sizes": ()}, r"stage_sizes=\(\)"),
    ({"stage_sizes": (2, 0)}, r"stage_sizes=0"),
    ({"learnable_temperature": 1}, r"learnable_temperature=1"),
    ({"bn_momentum": 1.0}, r"bn_momentum=1.0"),
])
def test_config_is_validated_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        nets.EncoderConfig(**kwargs)


def test_bad_image_size_is_refused_at_init():
    for bad in ((84,), 0, (84, 84.0), True):
        with pytest.raises(ValueError, match=r"image_size=.* must be an int or an \(H, W\) pair"):
            nets.init(KEY, nets.EncoderConfig(width=4), image_size=bad)


def test_fast_init_matches_linens_structure_and_default_distributions():
    cfg = nets.EncoderConfig(width=16, norm="batch", head="spatial_softmax", learnable_temperature=True)
    x = jnp.zeros((1, SIZE, SIZE, 3), jnp.uint8)
    v = nets.init(KEY, cfg)
    ref = jax.eval_shape(lambda k: nets.Encoder(cfg).init(k, x), KEY)
    assert jax.tree.structure(v) == jax.tree.structure(dict(ref))
    assert jax.tree.map(lambda a: (a.shape, a.dtype), v) == jax.tree.map(lambda a: (a.shape, a.dtype), dict(ref))
    k = np.asarray(v["params"]["trunk"]["stage4_block2"]["conv2"]["kernel"])  # (3, 3, 128, 128)
    assert abs(k.std() * np.sqrt(3 * 3 * 128) - 1) < 0.02 and np.abs(k).max() <= 2 / np.sqrt(9 * 128) / 0.8796 + 1e-6
    norm = v["params"]["trunk"]["stem_norm"]
    assert (np.asarray(norm["scale"]) == 1).all() and (np.asarray(norm["bias"]) == 0).all()
    stats = v["batch_stats"]["trunk"]["stem_norm"]
    assert (np.asarray(stats["mean"]) == 0).all() and (np.asarray(stats["var"]) == 1).all()
    assert float(v["params"]["head"]["log_temperature_scale"]) == 0.0
    kernels = [a for p, a in jax.tree_util.tree_leaves_with_path(v) if p[-1].key == "kernel"]
    assert len({float(np.asarray(a).ravel()[0]) for a in kernels}) == len(kernels)  # no two draws alike
    again = nets.init(KEY, cfg)
    jax.tree.map(np.testing.assert_array_equal, v, again)  # seeded
    assert not np.array_equal(nets.init(jax.random.PRNGKey(1), cfg)["params"]["trunk"]["stem_conv"]["kernel"],
                              v["params"]["trunk"]["stem_conv"]["kernel"])

    class Odd(nn.Module):
        @nn.compact
        def __call__(self, x):
            return x * self.param("gain", nn.initializers.ones, ())

    with pytest.raises(ValueError, match=r"no rule for parameter \['params'\]\['gain'\]"):
        nets.fast_init(Odd(), KEY, x)
