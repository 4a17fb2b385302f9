"""Property: a checkpoint whose stored config does not fit its arrays (another width, head, keypoints, stages,
hidden layers, encoder set), or is not a config at all, is refused with a CheckpointError naming the
checkpoint; it never loads silently into the wrong model and never fails with another exception type. (Found by
this test: orbax's partial restore silently restored a subset when the config asked for fewer arrays.)"""

from __future__ import annotations

import copy
import dataclasses

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjx_visuomotor import presets
from mjx_visuomotor.learn import checkpoint, policy

CFG = presets.baseline("smoke").policy
SIZE = 48


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    params = policy.init(jax.random.PRNGKey(0), CFG, SIZE)
    return params, tmp_path_factory.mktemp("ckpt")


EDITS = st.one_of(
    st.tuples(st.just(("encoder", "width")), st.sampled_from([2, 8, 16, 0, -1, "4", None])),
    st.tuples(st.just(("encoder", "keypoints")), st.sampled_from([4, 16, 0])),
    st.tuples(st.just(("encoder", "head")), st.sampled_from(["avgpool", "softmax", 3])),
    st.tuples(st.just(("encoder", "stage_sizes")), st.sampled_from([[1], [1, 1, 1], [2, 2], []])),
    st.tuples(st.just(("hidden",)), st.sampled_from([[16], [32, 32], [], "32"])),
    st.tuples(st.just(("cameras",)), st.sampled_from([[["hand", "hand"]], [["hand", "hand"], ["external_1", "external"]],
                                                     [["external_0", "external"], ["hand", "hand"]]])),
    st.tuples(st.just(("xyz_weight",)), st.sampled_from([2.0, 0.5])),  # no effect on the arrays
    st.tuples(st.just(("encoder",)), st.sampled_from([None, [], "resnet"])),
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edit=EDITS)
def test_a_checkpoint_loads_only_into_the_model_it_was_saved_from(saved, edit):
    params, root = saved
    (keys, value) = edit
    meta_policy = copy.deepcopy(policy.config_to_dict(CFG))
    node = meta_policy
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    path = root / f"c{abs(hash((keys, repr(value))))}"
    checkpoint.save(path, {"params": params}, {"policy": meta_policy, "image_size": SIZE}, overwrite=True)
    try:
        loaded, cfg, _ = checkpoint.load_policy(path)
    except checkpoint.CheckpointError as e:
        assert str(path) in str(e)
        return
    # it loaded: then the stored config describes exactly these arrays (only fields without arrays changed: a
    # loss weight, which image key feeds an encoder; the latter fails at use, naming the missing camera)
    assert jax.tree.structure(loaded) == jax.tree.structure(params)
    assert all(np.shape(a) == np.shape(b) for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(params)))
    assert cfg == dataclasses.replace(policy.config_from_dict(meta_policy), image_size=SIZE)
