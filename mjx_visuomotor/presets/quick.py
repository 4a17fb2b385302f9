"""quick: README's main job, the headline study (`presets.unseen`) in miniature, from a fresh clone on 2 cores.
A small ResNet (3 stages of one BasicBlock at width 8, 64 px frames) learns pick-and-place by BC + DAgger on task
narrow_hand (`sim.tasks`: a 15 deg wrist lens that cannot see the cube or the target from the start pose, so the
external view is needed), twice: at the baseline camera, and camera-randomised (every training episode from its own
camera of the sampling box). Both are scored zero shot at their own camera, at 4 unseen cameras of the box (its
test stream) and at 1 camera just outside it; there the fixed one's external encoder adapts from N = 5 new episodes:
fine-tuning (100 Adam steps), and MAML's own inner loop (1 step, learned rates) from a start meta-learned over the
box. Beside every closed loop: the same episodes with another episode's external images (the view control).
`--cameras canonical` gives the paper's protocol at held-out canonical camera 2 instead.

Measured (AMD EPYC, 2 cores; seed 0; benchmarks/results/reproduce_quick): 910 s of study (15 min 19 s wall) with warm
uv and XLA caches; the baselines 262 s each (58%: 6,288 Adam steps at 32-41 ms), the zero-shot stage 157 s (12
tasks), the meta run 74 s, the 10 cells 153 s. That is 1.5x the 10 min target (issue 32): it is bounded by the train
step (issue 34). Numbers: the fixed baseline 0.82 [0.69, 0.90] on its 50 held-out configurations (0.90 in the
zero-shot stage's 30); at the unseen cameras zero shot 0.24, the randomised baseline 0.32 (0.37 at its own
camera), fine-tuning 0.53, MAML 0.25; every policy 0.00-0.02 under the view control. The same order as the headline
(fine-tuning first, randomisation above the fixed baseline's zero shot but far below fine-tuning), with MAML's one
inner step level with zero shot where the headline's 3 steps gained 0.33.

Earlier, the canonical miniature (camera 2 held out, first-order MAML with Adam steps from its start, 352 s): zero
shot 0.12, fine-tuning from 5 episodes 0.46, MAML 0.32. First-order MAML over the box: 0.06 at the unseen cameras,
below zero shot (held-out loss 0.0164 after its step against 0.0087 with none), which is why the study's meta run is
second order (0.0079).
"""

from __future__ import annotations

import dataclasses

from mjx_visuomotor.app.meta_train import MetaTrainConfig
from mjx_visuomotor.app.study.reproduce import StudyConfig
from mjx_visuomotor.learn import adapt, meta, nets, policy
from mjx_visuomotor.learn.dagger import LinearBeta, TrainConfig
from mjx_visuomotor.sim import env, tasks


def baseline() -> TrainConfig:
    return TrainConfig(
        policy=policy.PolicyConfig(
            encoder=nets.EncoderConfig(
                width=8,  # stage widths 8, 16, 32
                groups=8,  # GroupNorm groups = the first stage's channels
                stage_sizes=(1, 1, 1),  # 3 stages of one BasicBlock: a 4x4 map at 64 px, never 2x2
                head="spatial_softmax",  # the cpu preset's head: keypoints keep where the cube is
                keypoints=16,  # 16 keypoints -> 32 features per camera
            ),
        ),
        image_size=64,  # 64 px: a 27 ms two-encoder step at batch 32 on 2 cores (84 px: 112 ms at batch 64)
        demos=30,  # round 0: BC on 30 expert episodes
        rounds=4,  # then 3 DAgger rounds
        episodes_per_round=15,  # of 15 rollouts each (75 expert-labelled episodes in all)
        epochs=12,  # 12 passes over the growing aggregate per round (10 ended at 0.54 closed loop, seed 0)
        batch_size=32,  # small batches: more steps in the same time
        heldout_episodes=5,  # action accuracy on 5 held-out expert episodes (400 steps)
        eval_episodes=50,  # closed loop on 50 held-out configurations, after the last round only (saves 20 s)
        eval_every_round=False,  # action accuracy is still scored after every round
        beta=LinearBeta(3),  # beta 1, 0.67, 0.33, 0: the last round is all learner
        keep_checkpoints=1,  # only the final round's checkpoint
        lr_schedule="cosine",  # the cpu preset's schedule
        env=env.EnvConfig(task=tasks.DEFAULT),  # narrow_hand: the hand camera cannot find the cube; the external can
    )


def meta_train() -> MetaTrainConfig:
    return MetaTrainConfig(
        meta=meta.MetaConfig(
            inner_steps=1,  # K = 1 inner step
            first_order=True,  # first-order MAML: the second-order meta-step took 66 s to compile cold
            meta_batch=4,  # the 4 training cameras (the canonical ones but the baseline's and the held-out) per step
            support=32,  # 32 support states per task
            query=32,  # 32 query states per task
            meta_steps=100,  # 30 s of meta-steps on 2 cores (the compile is another minute, cold)
            eval_every=50,  # held-out camera loss and a checkpoint at 50 and 100
        ),
        episodes=20,  # the paper's 20 canonical trajectories, re-rendered from every camera
    )


def unseen_meta_train() -> MetaTrainConfig:
    """The study's meta run over the camera box: K = 1 as above, but second order with a learned per-layer rate."""
    m = meta_train()
    return dataclasses.replace(
        m,
        meta=dataclasses.replace(
            m.meta,
            first_order=False,  # second order: held-out loss 0.0079 after the step, first order 0.0164 (no step 0.0087)
            learn_inner_lr=True,  # per-layer inner rates, meta-learned with the initialisation (the headline's)
            rates_lr=0.05,  # their own outer Adam rate, as the headline's
        ),
        protocol="distribution",  # fresh cameras of the box every meta-step, tested on another seed's cameras
    )


def study() -> StudyConfig:
    return StudyConfig(
        train=baseline(),  # both baselines' recipe: the fixed-camera one, and its camera-randomised twin
        meta=unseen_meta_train(),  # over the box, second order with learned rates (first order made MAML worse)
        cameras="sampled",  # adapt at cameras of the box's test stream, never a training camera (the headline's)
        test_cameras=4,  # 4 unseen cameras of the box
        outside_cameras=1,  # and 1 from the shell just outside it
        randomized=True,  # the camera-randomised baseline, scored zero shot at every camera
        arms=("finetune", "maml"),  # its adaptation arms (randomized_*) would cost a second meta run and 10 cells
        episodes=(5,),  # N = 5 new episodes, shared by both arms of a camera
        seeds=1,  # one seed: time goes to 5 cameras instead
        maml_rule="inner",  # MAML adapts with its own inner loop, as meta-trained (the headline's rule)
        adapt=adapt.AdaptConfig(
            steps=100,  # 100 clipped-Adam steps of fine-tuning
            eval_episodes=30,  # 30 closed-loop episodes a cell: 120 an arm over the 4 unseen cameras
        ),
        zero_shot_episodes=30,  # 30 closed-loop episodes a camera in the zero-shot stage
        zero_shot_canonical=(),  # zero shot at the baseline camera and the adapted ones only
        controls=("external_0:shuffled",),  # beside every closed loop: another episode's external images
        heldout_cameras=(2,),  # `--cameras canonical`: the paper's protocol at canonical camera 2 instead
    )
