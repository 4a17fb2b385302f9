"""paper: the paper's settings (ResNet-18 at width 64, 6 rounds x 15 epochs, batch 250) and its grid of new
episodes. Meant for a GPU; it runs on a CPU too, in hours per stage."""

from __future__ import annotations

from mjx_visuomotor.app.meta_train import MetaTrainConfig
from mjx_visuomotor.app.study.reproduce import StudyConfig
from mjx_visuomotor.learn import adapt, meta
from mjx_visuomotor.learn.dagger import TrainConfig


def baseline() -> TrainConfig:
    return TrainConfig(
        keep_checkpoints=2,  # the defaults are the paper's: 20 demos, 6 rounds x 15 epochs, 20 rollouts a round
    )


def meta_train() -> MetaTrainConfig:
    return MetaTrainConfig(
        meta=meta.MetaConfig(
            inner_steps=5,  # K = 5 inner steps
            meta_batch=5,  # 5 tasks per meta-step
            support=64,  # 64 support states per task
            query=64,  # 64 query states per task
            meta_steps=2000,  # 2,000 meta-steps
            eval_every=100,  # held-out camera loss and a checkpoint every 100
        ),
    )


def study() -> StudyConfig:
    return StudyConfig(
        train=baseline(),  # the paper's baseline
        meta=meta_train(),  # the paper-sized meta-training
        heldout_cameras=(1, 2, 3, 4, 5),  # every canonical camera but the baseline
        episodes=(1, 2, 5, 10, 20, 40, 80, 120),  # the paper's grid of new episodes
        seeds=5,  # 5 seeds per cell
        scratch_rounds=6,  # scratch trains in the baseline's 6 rounds
        adapt=adapt.AdaptConfig(
            steps=500,  # 500 adaptation steps
            eval_episodes=100,  # 100 closed-loop episodes per cell
        ),
    )
