"""Named training presets: frozen `train.TrainConfig` instances, from a CI-sized smoke run to the paper's numbers.

    cfg = presets.get("cpu")                  # or: mjxv train-baseline --preset cpu
    cfg = presets.get("cpu", seed=1)          # any field overridden (validated again)

Sizes were set from measurements on the project's 2-core CPU machines (Intel Xeon, no GPU); each docstring says
what the preset costs there. The paper's architecture is ResNet-18 with average-pooled features; the CPU preset
keeps the ResNet-18 topology (4 stages x 2 BasicBlocks, GroupNorm) at width 16 and reads its external camera with a
spatial-softmax head (keypoints keep where the cube is; see the README's head comparison).
"""

from __future__ import annotations

import dataclasses

from mjx_visuomotor.learn import nets, policy
from mjx_visuomotor.learn.train import LinearBeta, TrainConfig
from mjx_visuomotor.sim import env

SMOKE = TrainConfig(
    policy=policy.PolicyConfig(encoder=nets.EncoderConfig(width=4, groups=4, stage_sizes=(1, 1),
                                                          head="spatial_softmax", keypoints=8), hidden=(32,)),
    image_size=48, demos=4, rounds=2, episodes_per_round=2, epochs=2, batch_size=64, heldout_episodes=2,
    eval_episodes=4, beta=LinearBeta(1), rollout_batch=4, render_workers=1, env=env.EnvConfig(episode_length=40))
"""The whole path (expert demos, BC, one DAgger round, both metrics, checkpoints, curve) at toy size: a 2-stage
width-4 ResNet on 48 px images, 40-step episodes. It learns nothing useful; it proves the plumbing, in CI (< 1 min
on 2 cores, compile included)."""

CPU = TrainConfig(
    policy=policy.PolicyConfig(encoder=nets.EncoderConfig(width=16, groups=16, head="spatial_softmax",
                                                          keypoints=32)),
    image_size=84, demos=40, rounds=5, episodes_per_round=20, epochs=10, batch_size=64, heldout_episodes=10,
    eval_episodes=100, beta=LinearBeta(4), keep_checkpoints=None, lr_schedule="cosine")
"""ResNet-18 topology at width 16 (0.70M parameters per encoder), spatial-softmax heads (32 keypoints), 84 px, batch
64: 40 expert demos, then 4 DAgger rounds of 20 rollouts (beta 0.75, 0.5, 0.25, 0), 10 epochs per round on the
growing aggregate (5,000 Adam steps in all, the rate following a cosine from 1e-3 to 1e-5 over them), closed loop on
100 held-out configurations after every round. Measured (Intel Xeon, 2 cores): seed 0 1,730 s = 29 min in all, final
action accuracy 0.949, closed-loop success 0.89 [0.81, 0.94]; seed 1 1,585 s, 0.968 and 0.98 [0.93, 0.99]; seed 2
1,663 s, 0.955 and 0.91 [0.84, 0.95] (mean 0.93); the two-encoder step 277-313 ms (XLA flags of the time, YNNPACK
on; under the package's flags now, seed 0: 1,361 s, step 233 ms, 0.945 and 0.90 [0.83, 0.94]). Plain BC on as many
expert episodes (`--bc`), seeds 0-2: closed loop 0.66 / 0.84 / 0.84, action accuracy 0.969 / 0.973 / 0.965. With a
constant rate (the preset before, which the cpu study keeps: `study.reproduce.CPU_STUDY_BASELINE`) the same seeds
gave 0.886 / 0.80 and 0.899 / 0.63 (seed 2: 0.929 / 0.81). The paper's average-pooled head (`--head avgpool`) with
this preset's cosine rate, seeds 0-2: closed loop 0.90 / 0.99 / 0.94, action accuracy 0.941 / 0.963 / 0.965, level
with the spatial softmax (each seed inside the other's interval); with the constant rate it fell to 0.48 (seed 0,
against 0.80). The preset keeps the spatial softmax: as good here, less sensitive to the rate schedule, and the head
every DAgger-vs-BC figure in README was measured with."""

PAPER = TrainConfig(keep_checkpoints=2)
"""The paper's numbers: ResNet-18 (width 64, average pooling, GroupNorm), 84 px, 6 rounds x 15 epochs, batch 250,
20 demos then 20 rollouts a round. Meant for a GPU; it runs on a CPU too (hours: the two-encoder step at width 64,
batch 250 takes several seconds on 2 cores)."""

PRESETS: dict[str, TrainConfig] = {"smoke": SMOKE, "cpu": CPU, "paper": PAPER}


def get(name: str, **overrides) -> TrainConfig:
    """The named preset, with any TrainConfig fields replaced (ValueError naming an unknown preset or field)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise ValueError(f"unknown TrainConfig field(s) {bad}")
    return dataclasses.replace(PRESETS[name], **overrides) if overrides else PRESETS[name]
