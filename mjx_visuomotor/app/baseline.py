"""The baseline run: BC + DAgger in a run folder (`train_baseline`), and a finished run as one typed object
(`BaselineRun`) that every later stage (evaluate, meta-train, adapt, the study) loads, scores through and
re-renders held-out data from.

    summary = baseline.train_baseline(presets.baseline("cpu"), "runs/cpu")    # or: mjxv train-baseline --preset cpu
    base = baseline.load("runs/cpu")                                          # its newest round checkpoint
    result = base.score(base.params, cameras.CANONICAL[1], heldout=base.heldout_at(cam, tmp), episodes=50)

Run folder: config.json, data/round_NNN.hdf5, data/heldout.hdf5, checkpoints/round_NNN/, metrics.csv,
metrics.json, learning_curve.png, summary.json, tensorboard/ (event files while it trains). `resume` restarts after the last checkpointed round and ends with
the same parameters as an uninterrupted run (tested).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time
from collections.abc import Callable
from typing import Any

from mjx_visuomotor import cameras, seeding
from mjx_visuomotor.app import events, runs
from mjx_visuomotor.learn import dagger


@dataclasses.dataclass(frozen=True)
class RunLayout:
    """Where a baseline run keeps each file (see the module docstring)."""

    root: pathlib.Path

    config = property(lambda self: self.root / "config.json")
    data = property(lambda self: self.root / "data")
    heldout = property(lambda self: dagger.heldout_file(self.data))
    checkpoints = property(lambda self: self.root / "checkpoints")
    metrics_csv = property(lambda self: self.root / "metrics.csv")
    metrics_json = property(lambda self: self.root / "metrics.json")
    curve = property(lambda self: self.root / "learning_curve.png")
    summary = property(lambda self: self.root / "summary.json")

    def round_data(self, r: int) -> pathlib.Path:
        return dagger.round_file(self.data, r)


def prepare_run_folder(cfg: dagger.TrainConfig, run_dir: str | os.PathLike, *, resume: bool = False,
                       overwrite: bool = False) -> RunLayout:
    """Create (or check, for resume) the run folder before any work (`runs.prepare_folder`)."""
    layout = RunLayout(pathlib.Path(run_dir))
    runs.prepare_folder(layout.root, "train", cfg.to_dict(), resume=resume, overwrite=overwrite,
                        subfolders=(layout.data, layout.checkpoints))
    return layout


def train_baseline(cfg: dagger.TrainConfig, run_dir: str | os.PathLike, *, resume: bool = False,
                   overwrite: bool = False, progress: bool = True, log: Callable[[str], None] | None = print,
                   on_progress: Callable[[float], None] | None = None) -> dict:
    """Run BC + DAgger (`dagger.train`) into run_dir; return the summary (final metrics, per-round history, paths).
    After every round: its checkpoint, metrics.csv/json, learning_curve.png, then on_progress(fraction of the
    run's training work done, `dagger.round_progress`)."""
    from mjx_visuomotor.learn import checkpoint

    say = log or (lambda _: None)
    layout = prepare_run_folder(cfg, run_dir, resume=resume, overwrite=overwrite)
    t_run = time.perf_counter()
    state = dagger.init_state(cfg)
    if resume and (last := checkpoint.latest(layout.checkpoints)) is not None:
        saved, meta = checkpoint.restore(last, {"params": state.params, "opt_state": state.opt_state})
        state = dagger.TrainState(saved["params"], saved["opt_state"], list(meta["history"]), int(meta["round"]) + 1)
        say(f"resuming {layout.root} after round {meta['round']} ({last})")
    if state.next_round >= cfg.rounds:
        say(f"{layout.root}: all {cfg.rounds} rounds are done already")
    fractions = dagger.round_progress(cfg)
    tb = events.EventLog(layout.root)
    done_steps = sum(int(h.get("steps") or 0) for h in state.history)  # the global step a resumed run goes on from

    def on_step(r: int, k: int, values: dict) -> None:
        tb.scalars(done_steps + k, {f"train/{name}": v for name, v in values.items()})

    def on_round(s: dagger.TrainState) -> None:
        nonlocal done_steps
        r = s.next_round - 1
        row = s.history[-1]
        done_steps += int(row.get("steps") or 0)
        tb.scalars(done_steps, {f"round/{k}": row.get(k) for k in events.ROUND_SCALARS} | {"round/round": r})
        tb.flush()
        meta = {"round": r, "history": s.history, "policy": _policy_dict(cfg.policy), "image_size": cfg.image_size,
                "train": json.loads(json.dumps(cfg.to_dict()))}
        checkpoint.save(checkpoint.round_dir(layout.checkpoints, r), {"params": s.params, "opt_state": s.opt_state},
                        meta, overwrite=True)
        checkpoint.prune(layout.checkpoints, cfg.keep_checkpoints)
        write_metrics(layout, s.history)
        if on_progress is not None:
            on_progress(fractions[r])

    try:
        state = dagger.train(cfg, layout.data, state, progress=progress, log=say, on_round=on_round, on_step=on_step)
    finally:
        tb.close()
    return _finish(layout, state.history, time.perf_counter() - t_run)


def _policy_dict(pcfg) -> dict:
    from mjx_visuomotor.learn import policy

    return policy.config_to_dict(pcfg)


def write_metrics(layout: RunLayout, history: list[dict]) -> None:
    """metrics.json, metrics.csv (one row per round) and learning_curve.png, each written atomically."""
    from mjx_visuomotor.learn import curve

    runs.write_rows(layout.metrics_json, layout.metrics_csv, history, dagger.METRIC_FIELDS)
    curve.plot(history, layout.curve)


def _finish(layout: RunLayout, history: list[dict], seconds: float) -> dict:
    from mjx_visuomotor.data import atomic
    from mjx_visuomotor.learn import checkpoint

    final = history[-1] if history else {}
    summary = {"run_dir": str(layout.root), "rounds": len(history), "episodes": final.get("episodes"),
               "action_accuracy": final.get("action_accuracy"),
               "action_accuracy_ci95": [final.get("action_accuracy_lo"), final.get("action_accuracy_hi")],
               "closed_loop_success": final.get("closed_loop_success"),
               "closed_loop_ci95": [final.get("closed_loop_lo"), final.get("closed_loop_hi")],
               "closed_loop_episodes": final.get("closed_loop_episodes"),
               "on_policy_accuracy": final.get("on_policy_accuracy"),
               "on_policy_ci95": [final.get("on_policy_lo"), final.get("on_policy_hi")],
               "checkpoint": str(checkpoint.latest(layout.checkpoints)), "seconds_this_call": round(seconds, 1),
               "metrics_csv": str(layout.metrics_csv), "learning_curve": str(layout.curve), "history": history}
    atomic.write_text(layout.summary, json.dumps(summary, indent=2) + "\n")
    return summary


# --- a finished run -----------------------------------------------------------------------------------------
def checkpoint_path(path: str | os.PathLike) -> pathlib.Path:
    """A run folder (or its checkpoints/ folder) -> its newest round checkpoint; a checkpoint folder as is (absolute:
    stored in later runs, so it must not depend on the working directory). FileNotFoundError / CheckpointError
    naming the path."""
    from mjx_visuomotor.learn import checkpoint

    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint or run folder")
    if (path / "state").is_dir() and (path / "meta").is_dir():
        return path.absolute()
    last = checkpoint.latest(path / "checkpoints") or checkpoint.latest(path)  # a run folder, or its checkpoints/
    if last is None:
        raise checkpoint.CheckpointError(f"{path} is not a checkpoint folder and holds no complete round checkpoint "
                                         f"(give a train-baseline run folder, or one of its round checkpoints)")
    return last.absolute()


@dataclasses.dataclass(frozen=True)
class BaselineRun:
    """A trained policy and the run it came from. train: the run's TrainConfig (None for a checkpoint saved
    without one); run: the run folder (None for a checkpoint outside one). Every default a later stage needs
    (camera, env, seeds, batch sizes, held-out data) is a property here, once."""

    checkpoint: pathlib.Path
    params: Any
    policy: Any  # policy.PolicyConfig
    image_size: int
    train: dagger.TrainConfig | None = None
    run: pathlib.Path | None = None

    @property
    def camera(self) -> cameras.CameraConfig:
        """The external camera it was trained at."""
        return self.train.camera if self.train is not None else cameras.BASELINE

    @property
    def env_config(self):
        from mjx_visuomotor.sim import env as envm

        return self.train.env if self.train is not None else envm.EnvConfig()

    @property
    def seed(self) -> int:
        return self.train.seed if self.train is not None else 0

    @property
    def eval_seed(self) -> int:
        """The seed of its closed-loop configurations (and reset noise): never trained on."""
        return dagger.eval_seed(self.train) if self.train is not None else seeding.DEFAULT_EVAL_SEED

    @property
    def accuracy_batch(self) -> int:
        """The batch it scored action accuracy in (predictions round with the batch shape: `scoring`)."""
        return self.train.batch_size if self.train is not None else 128

    @property
    def rollout_batch(self) -> int:
        """The rollout batch of its closed loops (the renderer's tiles follow it: `scoring`)."""
        return self.train.rollout_batch if self.train is not None else 50

    @property
    def heldout(self) -> pathlib.Path | None:
        """Its held-out expert episodes at its own camera (None when the run kept none)."""
        path = RunLayout(self.run).heldout if self.run is not None else None
        return path if path is not None and path.is_file() else None

    def own_figures(self) -> dict:
        """The run's own final metrics at its own camera (summary.json), for a side-by-side; {} without one."""
        if self.run is None or not RunLayout(self.run).summary.is_file():
            return {}
        s = json.loads(RunLayout(self.run).summary.read_text())
        return {"action_accuracy": s.get("action_accuracy"), "closed_loop_success": s.get("closed_loop_success"),
                "closed_loop_ci95": s.get("closed_loop_ci95"), "closed_loop_episodes": s.get("closed_loop_episodes"),
                "on_policy_accuracy": s.get("on_policy_accuracy")}

    def heldout_at(self, camera: cameras.CameraConfig, path: pathlib.Path, render_workers: int | str = "auto", *,
                   src: pathlib.Path | None = None, progress: bool = False) -> pathlib.Path | None:
        """Held-out episodes (`src`, default the run's own) with an external view at `camera`: the file itself when
        it has one, else a re-rendered copy written (atomically) to `path`; None when there are none. The one
        re-render of held-out data every stage uses. A dataset of another task than the run's is refused (its hand
        images come from another lens)."""
        from mjx_visuomotor import collect, data
        from mjx_visuomotor.sim import tasks

        src = self.heldout if src is None else src
        if src is None:
            return None
        info = data.validate_dataset(src)
        tasks.check_same(tasks.of_env_args(info.env_args), self.env_config.task, f"the held-out dataset {src}",
                         f"the run {self.checkpoint}")
        if data.find_cameras(info, camera):
            return src
        return pathlib.Path(collect.rerender(src, path, [camera], image_size=self.image_size,
                                             render_workers=render_workers, overwrite=True,
                                             progress=progress)["path"])

    def score(self, params, camera: cameras.CameraConfig, *, heldout: pathlib.Path | None = None,
              episodes: int = 0, seed: int | None = None, policy=None, tolerance: float | None = None,
              render_workers: int | str = "auto", progress: bool = False, on_rollout=None, controls=()):
        """Both metrics of `params` (a policy of this run's kind; `policy`: its config, default this run's) at
        `camera`: action accuracy on `heldout` (None: skip), closed loop on `episodes` configurations of `seed`
        (default the run's evaluation seed; 0 episodes: skip), in the run's own batch sizes, so every stage
        that scores a policy of this run agrees with training (tolerance: default the run's); on_rollout: called
        with every closed-loop batch, images recorded (`video.EpisodeVideos`); controls: view controls run on the
        same closed-loop episodes (`scoring.score`). A `scoring.Score`."""
        from mjx_visuomotor.learn import scoring
        from mjx_visuomotor.sim import env as envm

        pcfg = self.policy if policy is None else policy
        seed = self.eval_seed if seed is None else seed
        if tolerance is None:
            tolerance = self.train.tolerance if self.train is not None else scoring.TOLERANCE
        env = envm.make_env(self.env_config) if episodes else None
        try:
            return scoring.score(params, pcfg, camera, heldout=heldout, object_configs=episodes or None, seed=seed,
                                 env=env, accuracy_batch=self.accuracy_batch, rollout_batch=self.rollout_batch,
                                 image_size=self.image_size, tolerance=tolerance, render_workers=render_workers,
                                 progress=progress, on_rollout=on_rollout, controls=controls)
        finally:
            if env is not None and hasattr(env, "close"):
                env.close()


def load(path: str | os.PathLike) -> BaselineRun:
    """A train-baseline run folder (its newest checkpoint) or any policy checkpoint, as a `BaselineRun`."""
    from mjx_visuomotor.learn import checkpoint

    ckpt = checkpoint_path(path)
    params, pcfg, m = checkpoint.load_policy(ckpt)
    tcfg = dagger.config_from_dict(m["train"]) if "train" in m else None
    run = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else None
    return BaselineRun(ckpt, params, pcfg, int(m.get("image_size", 84)), tcfg, run)
