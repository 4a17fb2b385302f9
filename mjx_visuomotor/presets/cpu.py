"""cpu: sized for this project's 2-core CPU machines (no GPU): the ResNet-18 topology at width 16, the baseline
in about half an hour, meta-training in about 20 minutes, the study in about 2 hours.

Measured baseline (Intel Xeon, 2 cores; results detail in docs/results.md): seed 0 1,730 s, action accuracy 0.949,
closed loop 0.89 [0.81, 0.94]; seeds 1 and 2: 0.98 and 0.91 (mean 0.93). The paper's average-pooled head
(`--head avgpool`) is level with the spatial softmax at this schedule; with a constant rate it fell far behind
(0.48 against 0.80, seed 0), so the preset keeps the spatial softmax.
"""

from __future__ import annotations

import dataclasses

from mjx_visuomotor.app.meta_train import MetaTrainConfig
from mjx_visuomotor.app.study.reproduce import StudyConfig
from mjx_visuomotor.learn import adapt, meta, nets, policy
from mjx_visuomotor.learn.dagger import LinearBeta, TrainConfig


def baseline() -> TrainConfig:
    return TrainConfig(
        policy=policy.PolicyConfig(
            encoder=nets.EncoderConfig(
                width=16,  # ResNet-18 (4 stages x 2 BasicBlocks) at width 16: 0.70M parameters per encoder
                groups=16,  # GroupNorm groups = the first stage's channels
                head="spatial_softmax",  # keypoints keep where the cube is (README: the head comparison)
                keypoints=32,  # 32 keypoints -> 64 features per camera
            ),
        ),
        image_size=84,  # the paper's frame size; 64 px ends on a 2x2 map, which XLA's CPU convolutions run slowly
        demos=40,  # round 0: BC on 40 expert episodes
        rounds=5,  # then 4 DAgger rounds
        episodes_per_round=20,  # of 20 rollouts each (120 expert-labelled episodes in all)
        epochs=10,  # 10 passes over the growing aggregate per round (5,000 Adam steps in all)
        batch_size=64,  # 233-313 ms a two-encoder step on 2 cores
        heldout_episodes=10,  # action accuracy on 10 held-out expert episodes (800 steps)
        eval_episodes=100,  # closed loop on 100 held-out configurations after every round
        beta=LinearBeta(4),  # beta 1, 0.75, 0.5, 0.25, 0: the last round is all learner
        keep_checkpoints=None,  # keep every round's checkpoint (the learning curve can be re-scored)
        lr_schedule="cosine",  # 1e-3 -> 1e-5 over the run: +9 to +35 points of closed loop over a constant rate
    )


def meta_train() -> MetaTrainConfig:
    return MetaTrainConfig(
        meta=meta.MetaConfig(
            inner_steps=1,  # K = 1: second-order MAML through one inner step (1.44 s a meta-step on 2 cores)
            meta_batch=4,  # 4 tasks (cameras) per meta-step
            support=32,  # 32 support states per task
            query=32,  # 32 query states per task
            meta_steps=300,  # about 20 minutes on 2 cores
            eval_every=50,  # held-out camera loss and a checkpoint every 50 meta-steps
        ),
    )


def study() -> StudyConfig:
    return StudyConfig(
        # The study was measured (benchmarks/results/reproduce_cpu) on this baseline with a constant learning rate;
        # it keeps that rate so its published numbers reproduce.
        train=dataclasses.replace(baseline(), lr_schedule="constant"),
        meta=meta_train(),  # the cpu meta-training above, once per held-out camera
        heldout_cameras=(1, 2),  # the azimuth extremes, 90 and 10 degrees against the baseline's 50
        episodes=(10, 20, 40),  # N = 5 was dropped to make the 2 h (it added 13 min)
        seeds=3,  # 3 seeds per cell
        adapt=adapt.AdaptConfig(
            steps=200,  # 200 clipped-Adam steps per adaptation
            eval_episodes=50,  # 50 closed-loop episodes per cell (+-0.11 on one cell)
        ),
    )
