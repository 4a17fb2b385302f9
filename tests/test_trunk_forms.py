"""benchmarks/trunk_forms.py compares what it says: the candidate stem (space-to-depth convolution, strided max-pool)
is torchvision's in values and gradients, and each form compiles its own ops."""

import functools
import pathlib
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import trunk_forms  # noqa: E402

from mjx_visuomotor.learn import nets  # noqa: E402

KEY = jax.random.PRNGKey(0)


def test_each_form_compiles_its_own_ops_and_both_compute_the_same_features():
    cfg = nets.EncoderConfig(width=4, groups=2, stage_sizes=(1, 1), head="spatial_softmax", keypoints=4)
    v = nets.init(jax.random.PRNGKey(0), cfg, 40)
    x = np.random.default_rng(0).integers(0, 256, (2, 40, 40, 3), dtype=np.uint8)
    out, hlo = {}, {}
    for form in trunk_forms.FORMS:
        with trunk_forms.trunk_form(form):
            f = jax.jit(lambda v, x: nets.apply(v, x, cfg))  # a new function per form: traced inside the block
            hlo[form] = f.lower(v, x).as_text()
            out[form] = np.asarray(f(v, x))
    assert "reduce_window" in hlo["torchvision"] and "reduce_window" not in hlo["space_to_depth"]
    stems = {form: next(line for line in text.splitlines() if "stablehlo.convolution" in line)
             for form, text in hlo.items()}  # the first convolution is the stem's
    assert "stride = [2, 2]" in stems["torchvision"] and "tensor<7x7x3x4xf32>" in stems["torchvision"]
    assert "stride = [1, 1]" in stems["space_to_depth"] and "tensor<4x4x12x4xf32>" in stems["space_to_depth"]
    assert nets.stem_pool.__name__ == "stem_pool" and nets.stem_conv.__name__ == "stem_conv"  # restored after
    np.testing.assert_allclose(out["space_to_depth"], out["torchvision"], rtol=0, atol=1e-5)


def _reference_stem(features):
    """The stem as torchvision writes it: the form `SpaceToDepthStem` must equal."""
    return nn.Conv(features, (7, 7), strides=(2, 2), padding=((3, 3), (3, 3)), use_bias=False)


@pytest.mark.parametrize("hw", [(84, 84), (64, 64), (33, 33), (37, 50)])
def test_the_space_to_depth_stem_is_the_7x7_stride_2_convolution_with_the_same_kernel_and_gradients(hw):
    x = jax.random.normal(jax.random.PRNGKey(1), (2, *hw, 3))
    stem, ref = trunk_forms.SpaceToDepthStem(8), _reference_stem(8)
    v = stem.init(KEY, x)
    jax.tree.map(np.testing.assert_array_equal, v, ref.init(KEY, x))  # same name, shape, init: same checkpoints
    y, y_ref = stem.apply(v, x), ref.apply(v, x)
    assert y.shape == y_ref.shape == (2, (hw[0] - 1) // 2 + 1, (hw[1] - 1) // 2 + 1, 8)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-5)
    g = jax.random.normal(jax.random.PRNGKey(2), y.shape)
    grads = jax.vjp(stem.apply, v, x)[1](g)
    grads_ref = jax.vjp(ref.apply, v, x)[1](g)
    for a, b in zip(jax.tree.leaves(grads), jax.tree.leaves(grads_ref)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4 * float(np.abs(b).max()))


@pytest.mark.parametrize("hw", [(42, 42), (32, 32), (17, 17), (19, 26)])
def test_the_strided_max_pool_is_flax_max_pool_in_values_and_gradients(hw):
    shape = (2, *hw, 4)  # distinct values, so every window's maximum is unique
    x = (jax.random.permutation(KEY, np.prod(shape)) / np.prod(shape) - 0.5).reshape(shape)
    ref = functools.partial(nn.max_pool, window_shape=(3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))
    np.testing.assert_array_equal(trunk_forms.strided_max_pool(x), ref(x))
    g = jax.random.normal(KEY, ref(x).shape)
    np.testing.assert_array_equal(jax.vjp(trunk_forms.strided_max_pool, x)[1](g)[0], jax.vjp(ref, x)[1](g)[0])
    # after the ReLU, as in the trunk: ties among zeros split the gradient differently, the ReLU stops it anyway
    relu_pool = lambda f: jax.grad(lambda x: jnp.vdot(f(jax.nn.relu(x)), g))  # noqa: E731
    np.testing.assert_array_equal(relu_pool(trunk_forms.strided_max_pool)(x), relu_pool(ref)(x))
