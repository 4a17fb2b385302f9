"""benchmarks/train_throughput.py: its FLOP count, its PyTorch twin of the policy, and its quick mode."""

import json
import math
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from mjx_visuomotor import _xla, presets
from mjx_visuomotor.learn import nets, policy as policym

BENCH = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))
import train_throughput as tt  # noqa: E402


def _config(name, **kw):
    return {**tt.CONFIGS[name], "name": name, **kw}


def _param_shapes(c):
    cfg = tt.policy_config(c)
    return jax.eval_shape(lambda k: policym.init(k, cfg, c["size"]), jax.random.PRNGKey(0))


@pytest.mark.parametrize("name", list(tt.CONFIGS))
def test_configs_mirror_the_presets(name):
    preset = presets.baseline(name)
    c = _config(name)
    assert tt.policy_config(c) == preset.policy
    assert (c["size"], c["batch"]) == (preset.image_size, preset.batch_size)
    assert (preset.shift, preset.learning_rate, preset.grad_clip, preset.weight_decay) == (tt.SHIFT, 1e-3, 1.0, 0.0)


@pytest.mark.parametrize("name", list(tt.CONFIGS))
def test_conv_layers_follow_the_flax_trunk(name):
    c = _config(name)
    cfg = tt.policy_config(c)
    assert (tt.feature_side(c),) * 2 == nets.feature_map_size(cfg.encoder, c["size"])
    kernels = [x for x in jax.tree.leaves(_param_shapes(c)["encoders"]["hand"]["params"]["trunk"]) if x.ndim == 4]
    layers = tt.conv_layers(c["width"], c["stage_sizes"], c["size"])
    assert sum(la["count"] for la in layers) == len(kernels)
    assert sum(la["count"] * la["kernel"] ** 2 * la["c_in"] * la["c_out"] for la in layers) == \
        sum(math.prod(k.shape) for k in kernels)


def test_jax_row_counts_flops_like_the_analytic_count():
    c = _config("smoke")
    row = tt.jax_train_row(c, min_time=0.05)
    assert row["step_ms"] > 0 and math.isfinite(row["loss"]) and row["compile_s"] > 0
    assert row["params"] == sum(math.prod(x.shape) for x in jax.tree.leaves(_param_shapes(c)))
    f = tt.analytic_flops(c)
    ratio = row["xla_flops"] / f["valid_taps_train_flops"]
    assert 1.0 < ratio < 1.3, ratio  # XLA also counts norms and elementwise ops; convolutions dominate
    assert f["valid_taps_train_flops"] < f["train_flops"]  # padding's taps are not work


def test_analytic_flops_scale_with_batch_and_skip_the_stem_input_gradient():
    c = _config("paper", batch=1)
    f = tt.analytic_flops(c)
    assert tt.analytic_flops({**c, "batch": 32})["train_flops"] == 32 * f["train_flops"]
    assert tt._valid_taps(3, 3, 3, 1) == 7 and tt._valid_taps(5, 5, 1, 1) == 5  # 2 + 3 + 2 taps on a 3-wide map
    assert 2.9 * f["forward_flops"] < f["train_flops"] < 3 * f["forward_flops"]
    assert f["conv_share"] > 0.99


@pytest.mark.parametrize("name", ["smoke", "cpu", "paper"])
def test_torch_policy_has_the_jax_topology(name):
    pytest.importorskip("torch")
    c = _config(name)
    model, _ = tt.torch_model(c, [0.5, 0.0, 0.1], 0.04)
    assert sum(p.numel() for p in model.parameters()) == sum(
        math.prod(x.shape) for x in jax.tree.leaves(_param_shapes(c)))
    if name == "paper":  # torchvision's ResNet-18 without fc
        assert sum(p.numel() for p in model.encoders["hand"].trunk.parameters()) == 11_176_512


def test_torch_shift_is_edge_pad_then_crop():
    torch = pytest.importorskip("torch")
    images = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (5, 9, 7, 3), dtype=np.uint8))
    out = tt.torch_shift(images, 3, torch.Generator().manual_seed(4)).numpy()
    off = torch.randint(0, 7, (5, 2), generator=torch.Generator().manual_seed(4)).numpy()
    padded = np.pad(images.numpy(), ((0, 0), (3, 3), (3, 3), (0, 0)), mode="edge")
    want = np.stack([padded[i, o[0]:o[0] + 9, o[1]:o[1] + 7] for i, o in enumerate(off)])
    np.testing.assert_array_equal(out, want)
    assert out.dtype == np.uint8


def test_torch_row_trains():
    pytest.importorskip("torch")
    row = tt.torch_train_row(_config("smoke", batch=4), "channels_last", 0.01, {"center": [0.5, 0.0, 0.1],
                                                                             "gripper_open": 0.04})
    assert row["step_ms"] > 0 and math.isfinite(row["loss"]) and row["samples_per_s"] > 0


def test_quick_mode_writes_both_flag_settings(tmp_path):
    out = tmp_path / "t.json"
    proc = subprocess.run([sys.executable, str(BENCH / "train_throughput.py"), "--quick", "--no-torch", "--out",
                           str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert {r["impl"] for r in data["rows"]} == {f"jax {s}" for s in tt.FLAG_SETTINGS}
    assert tt.YNN_FLAG in data["xla_flag_settings"][tt.YNN_OFF]
    assert tt.YNN_FLAG not in data["xla_flag_settings"][tt.YNN_ON]
    # the ynn_off setting is exactly what the package sets (on this jaxlib)
    assert data["xla_flag_settings"][tt.YNN_OFF].split() == list(_xla.package_flags())
    assert all(r["pct_of_peak"] > 0 for r in data["rows"])
    assert data["summary"][0]["ynn_off_speedup"] > 0
    assert isinstance(data["quiet"], bool) and set(data["load_avg_end"]) == set(tt.FLAG_SETTINGS)
    assert not pathlib.PurePath(data["args"]["out"]).is_absolute() and data["args"]["out"].endswith("t.json")
    assert {"commit", "dirty", "machine"} <= set(data["provenance"])
