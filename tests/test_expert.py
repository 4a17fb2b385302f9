"""The expert as a labeller off its own path: it recovers from executed-action noise and from a random start.

Fast CI subset of `benchmarks/expert_robustness.py` (200 configurations x 2 seeds there; measured figures in
its docstring). C backend; labels stay clean, noise is added to the executed xyz only (`rollout.rollout`).
"""

import numpy as np
import pytest

from mjx_visuomotor import rollout as ro
from mjx_visuomotor.sim import objects
from mjx_visuomotor.sim import state as statem


# 40 configurations of seed 7. Measured with this expert: 1 cm 39/40 and 2 cm 31/40 (200 configs, seeds 0/1:
# 98.5/98.5% and 90.5/89%); the expert before the recovery rules: 27/40 and 4/40. Bounds sit a little below.
@pytest.mark.parametrize("noise, at_least", [(0.01, 0.95), (0.02, 0.725)])
def test_expert_recovers_from_executed_action_noise(c_env, noise, at_least):
    res = ro.rollout(c_env, None, [], objects.sample_object_configs(7, 40), action_noise=noise, seed=7,
                     record_images=False)
    success = res.success[:, -1].mean()
    assert success >= at_least, f"{noise * 100:g} cm executed noise: success {success:.3f} < {at_least}"
    # The labels stay the expert's clean actions: what ran differs from them by exactly the noise.
    assert not np.allclose(res.executed_actions[..., :3], res.actions[..., :3])
    np.testing.assert_array_equal(res.executed_actions[..., 3], res.actions[..., 3])


def random_then_expert(env, object_configs, random_steps: int, seed: int):
    """The rollout with a random start (`rollout(random_steps=k)`): (success (B,) at the end, hand-cube
    distance (B,) when the expert takes over)."""
    res = ro.rollout(env, None, [], object_configs, seed=seed, random_steps=random_steps, record_images=False)
    qpos = statem.state_layout(env.model, statem.STATE_SPEC)["QPOS"]
    cube = res.states[:, random_steps, qpos.start + 9:qpos.start + 12]  # the cube's free joint: qpos[9:12]
    assert not res.expert_acted[:, :random_steps].any() and res.expert_acted[:, random_steps:].all()
    return res.success[:, -1], np.linalg.norm(res.ee_pos[:, random_steps] - cube, axis=1)


def test_expert_takes_over_after_a_random_start(c_env):
    # 20 random control steps (1 s) scatter the arm, often close the gripper and sometimes push the cube; the
    # expert then has the remaining 60 of the 80 steps. Measured on 200 configs x 2 seeds: 400/400.
    success, gap = random_then_expert(c_env, objects.sample_object_configs(11, 10), random_steps=20, seed=11)
    assert np.median(gap) > 0.1, f"the random start did not leave the expert's path: {np.round(gap, 3)}"
    assert success.all(), f"failed after a random start: configs {np.where(~success)[0]}"
