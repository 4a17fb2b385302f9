"""quick: README's main job, the paper's result in miniature in about ten minutes on 2 cores from a fresh clone.
A small ResNet (3 stages of one BasicBlock at width 8, 64 px frames) learns pick-and-place by BC + DAgger on task
narrow_hand (`sim.tasks`: a 15 deg wrist lens that cannot see the cube or the target from the start pose, so the
external view is needed), is scored at its own camera and zero shot at canonical cameras 1 and 2, and its external
encoder is then adapted at held-out camera 2 (40 degrees of azimuth away) from N = 5 and 10 new episodes
(fine-tuning, and from the first-order MAML start meta-learned with camera 2 left out). Beside every closed loop:
the same episodes with another episode's external images (the view control). It is sized by wall time: every
field below says what it costs.

Measured on narrow_hand (AMD EPYC, 2 cores; seed 0; benchmarks/results/reproduce_quick): 352 s with warm uv and
XLA caches. The baseline scores 0.82 [0.69, 0.90] closed loop on 50 held-out configurations and 0.00 with the
external images shuffled; the same recipe reading the hand camera alone 0.02, the external camera alone 0.32. Zero
shot at camera 2: 0.12; fine-tuning from 5 episodes there 0.46, MAML 0.32; every policy 0.00 under the control.
On wide_hand (`--task wide_hand`, the scene before tasks; 9 min 40 s from a fresh clone) the same recipe scored
0.84, and 0.02 zero shot at camera 2, fine-tuning from 10 episodes 0.52 back; at camera 1 (the other azimuth
extreme) the same fine-tuning recovered only 0.06 -> 0.26, which is why camera 2 is the one held out.
"""

from __future__ import annotations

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


def study() -> StudyConfig:
    return StudyConfig(
        train=baseline(),  # the baseline above (and the scratch arm's recipe)
        meta=meta_train(),  # camera 2 left out (the study sets it per held-out camera)
        heldout_cameras=(2,),  # one held-out camera: 10 degrees of azimuth against the baseline's 50
        episodes=(5, 10),  # N = 5 and 10 new episodes
        seeds=1,  # one seed per cell: time goes to 50 closed-loop episodes a cell instead
        arms=("finetune", "maml"),  # scratch from <= 10 episodes scores 0 (the cpu study) and costs a training run
        adapt=adapt.AdaptConfig(
            steps=100,  # 100 clipped-Adam steps per adaptation
            eval_episodes=50,  # 50 closed-loop episodes per cell (Wilson interval about +-0.13)
        ),
        zero_shot_episodes=50,  # 50 closed-loop episodes per camera of the zero-shot stage
        zero_shot_canonical=(1,),  # zero shot at cameras 0, 1 (the other azimuth extreme) and 2 only: 35 s saved
        controls=("external_0:shuffled",),  # beside every cell: the same episodes, another episode's external images
    )
