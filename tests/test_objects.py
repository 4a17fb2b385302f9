import numpy as np
import pytest

from mjx_visuomotor.sim import objects


def test_sampler_is_reproducible_and_valid():
    a = objects.sample_object_configs(3, 50)
    b = objects.sample_object_configs(3, 50)
    c = objects.sample_object_configs(4, 50)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    objects.validate_object_configs(a)
    assert np.all(np.linalg.norm(a[:, :2] - a[:, 3:], axis=1) >= objects.MIN_SEPARATION)


def test_canonical_set_is_fixed():
    a = objects.canonical_object_configs()
    assert a.shape == (20, 5)
    np.testing.assert_array_equal(a, objects.canonical_object_configs())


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
