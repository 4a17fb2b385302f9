"""benchmarks/trunk_forms.py compares what it says: torchvision's stem ops inside `trunk_form("torchvision")`, the
package's outside, the same function either way."""

import pathlib
import sys

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import trunk_forms  # noqa: E402

from mjx_visuomotor.learn import nets  # noqa: E402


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
    assert "reduce_window" in hlo["torchvision"] and "reduce_window" not in hlo["package"]
    stems = {form: next(line for line in text.splitlines() if "stablehlo.convolution" in line)
             for form, text in hlo.items()}  # the first convolution is the stem's
    assert "stride = [2, 2]" in stems["torchvision"] and "tensor<7x7x3x4xf32>" in stems["torchvision"]
    assert "stride = [1, 1]" in stems["package"] and "tensor<4x4x12x4xf32>" in stems["package"]
    assert nets.StemConv is not trunk_forms._torchvision_stem  # restored after the block
    np.testing.assert_allclose(out["package"], out["torchvision"], rtol=0, atol=1e-5)
