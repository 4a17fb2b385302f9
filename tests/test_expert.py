"""The expert as a labeller off its own path: it recovers from executed-action noise and from a random start.

Fast CI subset of `benchmarks/expert_robustness.py` (200 configurations x 2 seeds there; measured figures in
its docstring). C backend; labels stay clean, noise is added to the executed xyz only (`rollout.rollout`).
"""

import jax
import numpy as np
import pytest

from mjx_visuomotor import rollout as ro
from mjx_visuomotor.sim import controller, env as envm, objects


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
    """Run episodes whose first `random_steps` control steps are uniform random actions (xyz in the workspace
    box, random gripper) and the rest the expert's: the states a poor learner leaves behind. Returns
    (success (B,) at the end, hand-cube distance (B,) when the expert takes over)."""
    rng = np.random.default_rng(seed)
    b = len(object_configs)
    cfg = ro.expert_config_for(env)
    state = env.reset(jax.random.split(jax.random.PRNGKey(seed), b), object_configs)
    gap = None
    for t in range(env.cfg.episode_length):
        if t < random_steps:
            xyz = rng.uniform(controller.WORKSPACE_LOW, controller.WORKSPACE_HIGH, (b, 3))
            action = np.concatenate([xyz, rng.integers(0, 2, (b, 1))], axis=1)
        else:
            if gap is None:
                gap = np.linalg.norm(np.asarray(state.ee_pos) - np.asarray(state.cube_pos), axis=1)
            action = ro._expert_label(state.ee_pos, state.cube_pos, state.target_pos, state.gripper, cfg)
        state = env.step(state, np.asarray(action, np.float32))
    return np.asarray(state.success), gap


def test_expert_takes_over_after_a_random_start(c_env):
    # 20 random control steps (1 s) scatter the arm, often close the gripper and sometimes push the cube; the
    # expert then has the remaining 60 of the 80 steps. Measured on 200 configs x 2 seeds: 400/400.
    success, gap = random_then_expert(c_env, objects.sample_object_configs(11, 10), random_steps=20, seed=11)
    assert np.median(gap) > 0.1, f"the random start did not leave the expert's path: {np.round(gap, 3)}"
    assert success.all(), f"failed after a random start: configs {np.where(~success)[0]}"
