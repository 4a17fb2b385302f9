"""unseen: the headline study, every arm at cameras no training stage has seen, from one command.

    uv run mjxv reproduce --preset unseen          # -> runs/reproduce-unseen

Both baselines with the cpu preset's recipe (cosine rate): the fixed-camera one, and the camera-randomised one
(every training episode from its own camera of the sampling box). A meta run over the box from each (the
distribution protocol: fresh cameras every meta-step). Then, at 8 cameras drawn from the box's test stream (a seed
no training stage draws from) x 3 seeds, N = 5 new episodes shared by every arm of a (camera, seed): zero shot,
MAML with its own inner loop, fine-tuning (clipped Adam, scored after 10, 50 and 200 steps), the baseline encoder
with MAML's inner loop, scratch (BC + DAgger from nothing on 5 and 10 episodes), and from the randomised baseline
zero shot, fine-tuning and MAML. 50 closed-loop episodes a cell, each beside the same episodes with another
episode's external images (the view control), and the hand-only and external-only baselines (the same recipe
reading one camera) zero shot at every camera. The task is narrow_hand (`sim.tasks`): the hand camera cannot see
the cube or the target from the start pose, so the external view is needed (quick preset, seed 0: two cameras
0.82, hand only 0.02, external only 0.32).

The meta-training protocol is the best of the measured ablations (docs/results/unseen-cameras.md): K = 3 inner
steps at rate 3.33 with learned per-layer rates (their own outer Adam rate 0.05), second order, 200 meta-steps. It
was 0.61 closed loop at these cameras where the K = 1 protocol run was 0.42 (paired: higher in 18 of 24 cells); 300
meta-steps scored the same as 200, so the run stops at 200. K = 1 at the same rate was level with K = 1 at rate 10:
the extra steps, not the smaller step, are what it buys.

The baselines run the cpu recipe with 7 rounds instead of 5 (160 expert-labelled episodes): on narrow_hand the
cpu recipe's closed loop rose 0.18, 0.33, 0.42, 0.44, 0.74, 0.84, 0.87 over 7 rounds (seed 0), where 5 rounds
ended at 0.65 (docs/results/baselines.md). The meta protocol was chosen on task wide_hand; on narrow_hand it is
not yet measured.

Cost (AMD EPYC, 2 cores). Measured in this preset's own run on narrow_hand: the fixed baseline about 55 min
(8,750 Adam steps at 335-356 ms; 0.87 closed loop, the figures of a separate 54 min train-baseline run of the same
config). Estimated from earlier wide_hand runs: the randomised baseline about as long, the two single-camera
baselines somewhat less (one encoder), the zero-shot stage about 10 min, each meta run about 25 min (a 5.4 min
cold compile, then 4.5 s a meta-step), the 168 cells about 2.8 h plus about 1 h for the view control beside every
closed loop. About 7-8 h in all: nearly four times the 2 h target, bounded by the train step (four baselines:
about half the total) and by closed-loop evaluation (the cells). The run's own report.md ends in the measured
split over all its calls (`calls.json`).
"""

from __future__ import annotations

import dataclasses

from mjx_visuomotor.app.meta_train import MetaTrainConfig
from mjx_visuomotor.app.study.arms import ARMS
from mjx_visuomotor.app.study.reproduce import StudyConfig
from mjx_visuomotor.learn import adapt, meta
from mjx_visuomotor.learn.dagger import TrainConfig
from mjx_visuomotor.presets import cpu
from mjx_visuomotor.sim import tasks


def baseline() -> TrainConfig:
    b = cpu.baseline()  # the cpu recipe, cosine rate (the randomised twin is the same with a camera box)
    return dataclasses.replace(
        b,
        env=b.env.with_task(tasks.DEFAULT),  # narrow_hand: the external view is needed
        rounds=7,  # two more all-learner DAgger rounds: on narrow_hand (seed 0) 5 rounds scored 0.65, 7 scored 0.87
    )


def meta_train() -> MetaTrainConfig:
    return MetaTrainConfig(
        meta=meta.MetaConfig(
            inner_steps=3,  # K = 3: +0.19 closed loop over K = 1 at these cameras (18 of 24 cells higher)
            inner_lr=3.33,  # a third of K = 1's rate 10: three steps of about the same total length
            learn_inner_lr=True,  # per-layer inner rates, meta-learned with the initialisation
            rates_lr=0.05,  # their own outer Adam rate, as in the measured K = 3 run
            meta_batch=4,  # 4 fresh cameras of the box per meta-step
            support=32,  # 32 support states per task
            query=32,  # 32 query states per task
            meta_steps=200,  # 300 scored the same at these cameras; 4.5 s a meta-step on 2 cores
            eval_every=50,  # held-out camera loss and a checkpoint every 50 meta-steps
        ),
        protocol="distribution",  # fresh cameras of the box every meta-step (5 fixed ones scored 0.07 lower)
    )


def study() -> StudyConfig:
    return StudyConfig(
        train=baseline(),  # both baselines' recipe (and the scratch arm's)
        meta=meta_train(),  # one meta run from each baseline, over the box
        cameras="sampled",  # adapt at cameras of the box's test stream, never a training camera
        test_cameras=8,  # 8 unseen cameras
        outside_cameras=0,  # none outside the box (each camera costs about 18 min over 3 seeds)
        randomized=True,  # the camera-randomised baseline, and its arms
        arms=ARMS,  # every adaptation arm
        episodes=(5,),  # N = 5 new episodes for the adaptation arms
        scratch_episodes=(5, 10),  # scratch at N = 5 and 10 (its fit alone is 40-75 s a cell)
        seeds=3,  # seeds 0, 1, 2: the N episodes and their object configurations
        adapt=adapt.AdaptConfig(
            steps=200,  # 200 clipped-Adam steps for the fine-tune arms
            eval_episodes=50,  # 50 closed-loop episodes a cell (+-0.13 on one cell; 24 cells an arm)
        ),
        maml_rule="inner",  # MAML adapts with its own inner loop (K steps, learned rates), as meta-trained
        steps_grid=(10, 50, 200),  # fine-tune scored after 10, 50 and 200 Adam steps (one run, snapshots)
        steps_episodes=5,  # at N = 5
        zero_shot_episodes=50,  # zero shot: 50 episodes at each camera, canonical six included
        controls=("external_0:shuffled",),  # beside every closed loop: another episode's external images
        single_camera=True,  # the hand-only and external-only baselines, zero shot at every camera
    )
