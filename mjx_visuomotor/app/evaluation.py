"""Evaluating a checkpoint at a camera (`mjxv evaluate`): both metrics through `BaselineRun.score`, on held-out
episodes seen from that camera.

    result = evaluation.evaluate(baseline.load("runs/cpu"), cameras.CANONICAL[1], episodes=100)

Held-out data: the given dataset or the run's own held-out episodes, re-rendered from the camera into a
temporary file when they hold another view (`BaselineRun.heldout_at`); with neither, 10 expert episodes are
collected at the camera (the held-out stage's seed). Closed loop runs in the run's own rollout batch and on its
evaluation configurations by default, so evaluating a run's checkpoint at its own camera reproduces the figures
its training measured (tested).
"""

from __future__ import annotations

import pathlib
import tempfile
from collections.abc import Callable

from mjx_visuomotor import cameras, seeding
from mjx_visuomotor.app.baseline import BaselineRun

COLLECTED_HELDOUT_EPISODES = 10  # expert episodes collected at the camera when there is no held-out dataset


def evaluate(base: BaselineRun, camera: cameras.CameraConfig, *, episodes: int = 100, seed: int | None = None,
             heldout: pathlib.Path | None = None, tolerance: float = 0.02, render_workers: int | str = "auto",
             progress: bool = False, log: Callable[[str], None] | None = None, video: pathlib.Path | None = None,
             video_episodes: int = 10, controls=()) -> dict:
    """{"checkpoint", "round", "camera", "seed", "action_accuracy", "closed_loop"} of `base`'s policy at `camera`:
    closed loop on `episodes` configurations of `seed` (default the run's evaluation seed; 0: skip), action
    accuracy on `heldout` (default the run's held-out episodes) seen from `camera`. video: a folder the first
    `video_episodes` closed-loop episodes are written to as MP4s (and preview.gif); the result then lists them
    under "videos"; controls: view controls ("external_0:shuffled", ...) run on the same closed-loop episodes, under
    "controls" (the policy's cameras and the batches are checked before any work)."""
    from mjx_visuomotor import collect
    from mjx_visuomotor.figures import video as videom
    from mjx_visuomotor.learn import checkpoint
    from mjx_visuomotor.sim import objects

    from mjx_visuomotor.learn import scoring

    say = log or (lambda _: None)
    seed = base.eval_seed if seed is None else seed
    controls = tuple(scoring.check_control(base.policy, c, episodes or None, base.rollout_batch) for c in controls)
    if controls and not episodes:
        raise ValueError(f"view controls {[c.name for c in controls]} are closed loops, but episodes is 0")
    given = heldout if heldout is not None else base.heldout
    with tempfile.TemporaryDirectory(prefix="mjxv-evaluate-") as tmp:
        path = pathlib.Path(tmp) / "heldout.hdf5"
        if given is not None:
            src = base.heldout_at(camera, path, render_workers, src=given, progress=progress)
            if src != given:
                say(f"re-rendered {given} from the requested camera for the action-accuracy metric")
        else:
            say(f"no held-out dataset: collecting {COLLECTED_HELDOUT_EPISODES} expert episodes at the camera")
            hseed = seeding.stage_seed(base.seed, seeding.Stage.HELDOUT)
            collect.collect(path, objects.sample_object_configs(hseed, COLLECTED_HELDOUT_EPISODES), [camera],
                            base.env_config, collect.CollectConfig(image_size=base.image_size, seed=hseed,
                                                                   render_workers=render_workers),
                            progress=progress)
            src = path
        videos = None if video is None else videom.EpisodeVideos(video, video_episodes)
        result = base.score(base.params, camera, heldout=src, episodes=episodes, seed=seed, tolerance=tolerance,
                            render_workers=render_workers, progress=progress, on_rollout=videos,
                            controls=controls).to_dict()
    if videos is not None:
        result["videos"] = [str(p) for p in videos.paths]
        say(f"wrote {sum(p.suffix == '.mp4' for p in videos.paths)} episode videos and preview.gif to {video}")
    if src != given:  # the temporary file is gone: name where its episodes came from
        result["action_accuracy"]["paths"] = [f"{given} re-rendered at the camera" if given is not None else
                                              f"{COLLECTED_HELDOUT_EPISODES} expert episodes collected at the camera"]
    meta = checkpoint.read_meta(base.checkpoint)
    return {"checkpoint": str(base.checkpoint), "round": meta.get("round"), "camera": camera.to_dict(), "seed": seed,
            **result}
