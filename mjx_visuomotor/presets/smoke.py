"""smoke: the whole path at toy size (CI, and README's plumbing check). It learns nothing useful; it proves that
every stage runs, resumes and writes its files, in under a minute per stage on 2 cores (compile included)."""

from __future__ import annotations

import dataclasses

from mjx_visuomotor.app.meta_train import MetaTrainConfig
from mjx_visuomotor.app.study.reproduce import StudyConfig
from mjx_visuomotor.learn import adapt, meta, nets, policy
from mjx_visuomotor.learn.dagger import LinearBeta, TrainConfig
from mjx_visuomotor.sim import env


def baseline() -> TrainConfig:
    return TrainConfig(
        policy=policy.PolicyConfig(
            encoder=nets.EncoderConfig(
                width=4,  # 4 channels: a network that compiles and steps in milliseconds
                groups=4,  # GroupNorm groups = channels at this width
                stage_sizes=(1, 1),  # 2 stages of 1 block: the ResNet topology, shallow
                head="spatial_softmax",  # the cpu preset's head, so its code path is the one tested
                keypoints=8,  # few keypoints for few channels
            ),
            hidden=(32,),  # a one-layer MLP head
        ),
        image_size=48,  # the smallest frame every camera still shows the workspace in
        demos=4,  # round 0: 4 expert episodes
        rounds=2,  # BC, then one DAgger round: both code paths
        episodes_per_round=2,  # 2 DAgger rollouts
        epochs=2,  # 2 passes per round
        batch_size=64,  # = the cpu preset's batch (4 demos x 40 steps = 160 samples: 2 batches)
        heldout_episodes=2,  # action accuracy on 2 held-out expert episodes
        eval_episodes=4,  # closed loop on 4 held-out configurations
        beta=LinearBeta(1),  # round 1 is all learner
        rollout_batch=4,  # every rollout in one batch
        render_workers=1,  # one render process: CI's 2 cores stay for XLA
        env=env.EnvConfig(episode_length=40),  # half-length episodes
    )


def meta_train() -> MetaTrainConfig:
    return MetaTrainConfig(
        meta=meta.MetaConfig(
            inner_steps=1,  # K = 1 inner step
            meta_batch=2,  # 2 tasks (cameras) per meta-step
            support=8,  # 8 support states per task
            query=8,  # 8 query states per task
            meta_steps=4,  # 4 meta-steps
            eval_every=2,  # 2 evaluations and checkpoints: resume is tested between them
        ),
        episodes=4,  # 4 baseline trajectories, re-rendered from every camera
        render_workers=1,  # one render process
    )


def study() -> StudyConfig:
    return StudyConfig(
        train=dataclasses.replace(baseline(), demos=8, epochs=40),  # 8 demos x 40 epochs: accuracy leaves 0
        meta=meta_train(),  # the smoke meta-training above
        heldout_cameras=(1,),  # one held-out camera
        episodes=(1, 2),  # N = 1, 2 new episodes
        seeds=2,  # 2 seeds per cell: the summary's spread is exercised
        adapt=adapt.AdaptConfig(
            steps=10,  # 10 adaptation steps
            batch_size=32,  # minibatch of 32 states
            eval_episodes=4,  # 4 closed-loop episodes per cell: the numbers mean nothing
            render_workers=1,  # one render process
        ),
        zero_shot_episodes=4,  # 4 closed-loop episodes per canonical camera
    )
