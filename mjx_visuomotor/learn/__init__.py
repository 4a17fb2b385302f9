"""Learning, algorithms only (nothing here writes a run folder): `nets` (a ResNet-18 encoder per camera, Flax
linen), `policy` (the MLP on per-camera features + end effector + gripper -> action, its BC loss), `step` (the
training step), `dagger` (BC + DAgger rounds), `meta` (perception-only MAML), `views` (one state set seen from
several cameras), `adapt` (adaptation steps), `scoring` (the one path that scores a policy), `checkpoint`, `curve`.

Above `rollout`/`collect` in the layering; below `app` (the run-folder drivers), which alone imports it from above.
"""

from mjx_visuomotor.learn import nets, policy
from mjx_visuomotor.learn.nets import EncoderConfig
from mjx_visuomotor.learn.policy import PolicyConfig

__all__ = ["EncoderConfig", "PolicyConfig", "nets", "policy"]
