import hashlib

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mjx_visuomotor.sim import objects


def test_sampler_is_reproducible_and_valid():
    a = objects.sample_object_configs(3, 50)
    b = objects.sample_object_configs(3, 50)
    c = objects.sample_object_configs(4, 50)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    objects.validate_object_configs(a)
    assert np.all(np.linalg.norm(a[:, :2] - a[:, 3:], axis=1) >= objects.MIN_SEPARATION)


# The first and last canonical object configurations, pinned (cube_x, cube_y, cube_yaw, target_x, target_y): the
# paper's 20 canonical configurations never change, or meta-training's trajectories would.
CANONICAL_FIRST = [0.613548541042259, -0.011037300578227105, -0.505016151538125, 0.4529643501771641,
                   0.14735044644657175]
CANONICAL_LAST = [0.6144398070943371, 0.19555746996929518, 0.07186440479737255, 0.4970687917084532,
                  -0.1442099532147343]
CANONICAL_SHA = "e6ef948c9876e722"  # of all 20 rows' float64 bytes


def test_canonical_set_is_fixed():
    a = objects.canonical_object_configs()
    assert a.shape == (20, 5) and a.dtype == np.float64
    np.testing.assert_allclose(a[0], CANONICAL_FIRST, atol=1e-12)
    np.testing.assert_allclose(a[-1], CANONICAL_LAST, atol=1e-12)
    assert hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16] == CANONICAL_SHA
    objects.validate_object_configs(a)
    np.testing.assert_array_equal(a, objects.sample_object_configs(objects.CANONICAL_SEED, 20))  # the seed's prefix


@pytest.mark.parametrize("row, match", [
    ([np.nan, 0, 0, 0.5, 0.2], "cube_x=nan is not finite"),
    ([0.5, 0, 0, 0.5, np.inf], "target_y=inf"),
    ([0.9, 0, 0, 0.5, 0.2], "cube_x=0.9000 is unreachable"),
    ([0.5, 0, 0, 0.5, -0.5], "target_y=-0.5000 is unreachable"),
    ([0.5, 0, 2.0, 0.5, 0.2], "cube_yaw"),
    ([0.5, 0.0, 0, 0.52, 0.05], "overlaps"),
])
def test_validation_names_the_bad_value(row, match):
    with pytest.raises(ValueError, match=match):
        objects.validate_object_config(row)


def test_batch_validation_names_the_index():
    rows = objects.sample_object_configs(0, 3)
    rows[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"object config 2"):
        objects.validate_object_configs(rows)
    with pytest.raises(ValueError, match="shape"):
        objects.validate_object_configs(rows[:, :4])


# --- properties: the validator is sound (what it accepts is physically a valid start), the file reader total ----

SPECIAL = st.sampled_from([np.nan, np.inf, -np.inf])
# ranges a little wider than the spawn region (x 0.38-0.62, y +-0.2, yaw +-0.52), so both sides of every bound occur
X = st.one_of(st.floats(0.34, 0.66), SPECIAL)
Y = st.one_of(st.floats(-0.24, 0.24), SPECIAL)
YAW = st.one_of(st.floats(-0.6, 0.6), SPECIAL)
ROWS = st.tuples(X, Y, YAW, X, Y)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(row=ROWS)
@example(row=(0.62, 0.0, 0.0, 0.5, 0.0))  # the spawn box's edge, which float32 positions read back just outside
def test_an_accepted_object_config_resets_to_a_clear_reachable_start(c_env, row):
    import jax

    from mjx_visuomotor.sim import scene

    row = np.array(row, np.float64)
    try:
        objects.validate_object_config(row)
    except ValueError as e:
        assert any(f"{f}=" in str(e) for f in objects.FIELDS) or "overlaps" in str(e), str(e)
        return
    s = c_env.reset(jax.random.PRNGKey(0), row[None])
    sc = scene.SceneConfig()
    cube, target = np.asarray(s.cube_pos)[0], np.asarray(s.target_pos)[0]
    np.testing.assert_allclose(cube[:2], row[:2], atol=1e-6)
    np.testing.assert_allclose(target[:2], row[3:], atol=1e-6)
    # the simulator's positions are float32: an accepted 0.62 (the box's edge) reads back as 0.6200000048
    assert np.all(objects.SPAWN_LOW - 1e-6 <= cube[:2]) and np.all(cube[:2] <= objects.SPAWN_HIGH + 1e-6)
    # no point of the (yawed) cube's footprint lies on the target square
    u = np.linspace(-1, 1, 15) * sc.cube_half_size
    gx, gy = np.meshgrid(u, u)
    c, sn = np.cos(row[2]), np.sin(row[2])
    pts = np.stack([cube[0] + c * gx - sn * gy, cube[1] + sn * gx + c * gy], -1).reshape(-1, 2)
    assert not np.any(np.all(np.abs(pts - target[:2]) <= sc.target_half_size, axis=-1))


JSON_VALUE = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(-1, 1), st.integers(-2, 2),
                                    st.sampled_from(list(objects.FIELDS) + ["x"])),
                          lambda inner: st.lists(inner, max_size=6)
                          | st.dictionaries(st.sampled_from(list(objects.FIELDS) + ["x", "object_configs"]), inner,
                                            max_size=6), max_leaves=30)
GOOD = [0.40, 0.15, -0.3, 0.60, -0.15]


@settings(max_examples=200, deadline=None)
@given(obj=st.one_of(JSON_VALUE, st.lists(st.one_of(st.just(GOOD), st.lists(st.floats(0.3, 0.7), min_size=5,
                                                                               max_size=5)), max_size=4)))
def test_an_objects_file_either_loads_valid_rows_or_names_the_file(tmp_path_factory, obj):
    import json

    path = tmp_path_factory.mktemp("oc") / "oc.json"
    path.write_text(json.dumps(obj))
    try:
        rows = objects.read_object_configs(path)
    except ValueError as e:
        assert str(path) in str(e), str(e)
        return
    assert rows.dtype == np.float64 and rows.ndim == 2 and rows.shape[1] == 5 and len(rows) >= 1
    objects.validate_object_configs(rows)
