# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # mjx_visuomotor quickstart
#
# The whole system at toy size, in the order one image travels through it: the scene and its cameras, the
# scripted expert, a tiny baseline (BC + DAgger), one adaptation to a moved camera, and the paper's Figure 2 from a
# small slice of `mjxv reproduce`. Every size below is a CI-sized default (about 3 minutes on 2 cores); set
# `QUICKSTART_SCALE=cpu` for the sizes of the `cpu` presets (hours).
#
# This file is a jupytext pair: `quickstart.py` (percent format, what diffs show) and `quickstart.ipynb`.

# %%
import os
import pathlib
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib.pyplot as plt
import numpy as np

from mjx_visuomotor import cameras, collect, data, presets
from mjx_visuomotor.app import adaptation, baseline, meta_train
from mjx_visuomotor.app.study import reproduce
from mjx_visuomotor.figures import render_grid
from mjx_visuomotor.sim import env as envm
from mjx_visuomotor.sim import objects

SCALE = os.environ.get("QUICKSTART_SCALE", "smoke")
study = presets.study(SCALE)
if SCALE == "smoke":  # the smoke baseline (2 epochs a round), one cell per arm: N = 1, one seed, 2 episodes a cell,
    # zero shot at the baseline and the held-out camera only
    study = presets.study("smoke", train=presets.baseline("smoke", eval_episodes=2), episodes=(1,), seeds=1,
                          zero_shot_episodes=2, zero_shot_canonical=())
    study = reproduce.dataclasses.replace(study, adapt=reproduce.dataclasses.replace(study.adapt, eval_episodes=2))
work = pathlib.Path(tempfile.mkdtemp(prefix="quickstart-"))
print("scale:", SCALE, "| outputs in", work)

# %% [markdown]
# ## 1. The scene and the camera grid
# The Panda, the cube and the target square; the 6 canonical external cameras (0 is the baseline camera, the
# others are the moved views the study adapts to) and the eye-in-hand view, with the expert holding the cube.

# %%
grid = render_grid.write_render_grid(work / "render_grid.png", size=160)
plt.figure(figsize=(10, 5))
plt.imshow(plt.imread(grid))
plt.axis("off")
for i, c in enumerate(cameras.CANONICAL):
    print(f"camera {i}: azimuth {c.azimuth:g}, elevation {c.elevation:g}, distance {c.distance:g}, fovy {c.fovy:g}")

# %% [markdown]
# ## 2. An expert episode
# The scripted expert is a pure function of the simulator state. `collect.collect` runs it in the batched C-MuJoCo
# env, renders the hand and external views at every control step, and writes a robomimic-style HDF5 file.

# %%
info = collect.collect(work / "expert.hdf5", objects.canonical_object_configs()[:1], [cameras.BASELINE],
                       envm.EnvConfig(), collect.CollectConfig(image_size=84, render_workers=1), overwrite=True)
ep = data.read_episode(work / "expert.hdf5", 0)
print("success:", bool(ep.success[-1]), "| steps:", len(ep.actions), "| success rate:", info["success_rate"])
frames = ep.images["external_0"][:: max(1, len(ep.actions) // 6)][:6]
fig, axes = plt.subplots(1, len(frames), figsize=(2 * len(frames), 2.2))
for ax, f, t in zip(axes, frames, range(0, len(ep.actions), max(1, len(ep.actions) // 6))):
    ax.imshow(f)
    ax.set_title(f"t = {t}", fontsize=8)
    ax.axis("off")

# %% [markdown]
# ## 3. A tiny baseline: behaviour cloning, then DAgger
# Two ResNet encoders (hand, external) and the policy MLP, trained at the baseline camera. At smoke size it learns
# little; the `cpu` preset (`mjxv train-baseline --preset cpu`, about 30 minutes) reaches 0.93 closed loop.

# %%
baseline_dir = work / "baseline"
summary = baseline.train_baseline(study.train, baseline_dir, progress=False, log=print)
print({k: summary[k] for k in ("action_accuracy", "closed_loop_success", "episodes")})
plt.figure(figsize=(9, 3.5))
plt.imshow(plt.imread(baseline_dir / "learning_curve.png"))
plt.axis("off")

# %% [markdown]
# ## 4. One adaptation to a moved camera
# The policy and the hand encoder stay frozen; only the external encoder moves, by latent matching: its features of
# the new camera's images are pulled onto the baseline encoder's features of the baseline camera's images of the
# same states. Arm `finetune` starts from the baseline encoder; `maml` from a meta-learned one; `none` is the floor.

# %%
base = meta_train.load_baseline(baseline_dir)
moved = cameras.CANONICAL[study.heldout_cameras[0]]
acfg = reproduce.dataclasses.replace(study.adapt, episodes=2)
for arm in ("none", "finetune"):
    res = adaptation.adapt(base, moved, acfg, arm=arm)
    print(f"{arm:>8}: closed loop {res['closed_loop_success']:.2f}, action accuracy {res['action_accuracy']:.3f}"
          + (f", latent loss {res['loss_first']:.4f} -> {res['loss_last']:.4f}" if arm != "none" else ""))

# %% [markdown]
# ## 5. The study: Figure 2
# `mjxv reproduce` runs every arm (scratch, fine-tune, MAML) at the held-out cameras over a grid of new-episode
# counts and seeds, through one adaptation + evaluation path, and writes results.csv, summary.csv, figure2.png and
# report.md. Here: one cell per arm, reusing the baseline above.

# %%
out = reproduce.reproduce(study, work / "study", baseline=baseline_dir, progress=False, log=None)
print(open(out["results_csv"]).read())
plt.figure(figsize=(11, 4))
plt.imshow(plt.imread(out["figure"]))
plt.axis("off")
print(np.round([r["final_loss"] for r in out["rows"] if r["arm"] != "none"], 4))
