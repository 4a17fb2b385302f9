"""Learning: `nets` (a ResNet-18 encoder per camera, Flax linen, functional) and `policy` (the MLP on
per-camera features + end effector + gripper -> action, its BC loss, the split used by camera adaptation).

Above `rollout`/`collect` in the layering: imports `observation`, `geometry` and `sim.scene` (constants only);
nothing below imports it.
"""

from mjx_visuomotor.learn import nets, policy
from mjx_visuomotor.learn.nets import EncoderConfig
from mjx_visuomotor.learn.policy import PolicyConfig

__all__ = ["EncoderConfig", "PolicyConfig", "nets", "policy"]
