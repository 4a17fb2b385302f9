"""Meta-training the external encoder's initialisation across camera configurations (MAML, `meta`).

    result = meta_train.meta_train(presets.meta_train("cpu"), "runs/cpu", "runs/meta-cpu")   # or: mjxv meta-train
    run = meta_train.load("runs/meta-cpu")            # a MetaRun: the meta-learned parameters and its baseline

Read top to bottom:
  1. the frozen baseline: the newest checkpoint of a `train-baseline` run (policy + image size + env).
  2. data, stored once: `episodes` expert trajectories (object configurations) at the baseline camera
     (`collect.collect`), then the same stored states re-rendered from every camera of the protocol
     (`collect.rerender`): data/trajectories.hdf5, data/views.hdf5. Never re-simulated per camera.
  3. targets: the baseline encoders' features of those states, once (`views.targets`).
  4. protocol: "leave_one_out" = the paper's 6 canonical cameras (`cameras.CANONICAL`, baseline first) x the
     object configurations; meta-train on 5, meta-test on `heldout_camera`. "sampled" = meta-train on
     `train_cameras` cameras from `cameras.sample_camera_configs(seed)` around the baseline camera, meta-test on
     `test_cameras` more from the same sampler (unseen in meta-training).
  5. loop: each meta-step draws `meta_batch` tasks (a camera, support and query states from disjoint halves of
     the object configurations; numpy RNG keyed by (seed, step), so resume is exact) and applies one
     meta-gradient step (`meta.make_meta_step`). Every `eval_every` steps: the meta-test cameras' query loss
     after K inner steps from the meta-learned initialisation and from the baseline encoder (what fine-tuning
     with the same K steps gives), an orbax checkpoint, metrics.csv/json and meta_curve.png.

Tasks are split over every device of `jax.devices()` when there are several (`meta.shard_tasks`), and over
several processes under `jax.distributed` (`mjxv meta-train --processes N`, `mjx_visuomotor.processes`): each
process builds (and, for protocol "distribution", renders) only its share of every meta-step's tasks
(`meta.process_rows`); XLA averages the meta-gradient across them. Process 0 writes the run folder, evaluates
and prints; the others only compute. The meta-parameters are the same, to float rounding, as one process's.
Run folder: config.json, data/, checkpoints/step_NNNNNN/, metrics.csv, metrics.json, meta_curve.png, summary.json,
tensorboard/ (event files while it trains).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from mjx_visuomotor import cameras, configs, interrupt, processes, progress as progressm, seeding
from mjx_visuomotor.app import baseline as baselinem, events, runs
from mjx_visuomotor.learn import meta

PROTOCOLS = ("leave_one_out", "sampled", "distribution")
CHECKPOINT_PREFIX = "step"


@dataclasses.dataclass(frozen=True)
class MetaTrainConfig:
    """What to meta-train on and how. episodes: baseline trajectories (the first `episodes` of the seeded
    canonical object-configuration sampler, so 20 = the paper's canonical set). protocol "distribution": every
    meta-step's tasks are fresh cameras from `distribution(seed)` (the box `camera_ranges` around the baseline
    camera), rendered from the stored trajectories; `test_cameras` more from the test stage's seed score it."""

    meta: meta.MetaConfig = meta.MetaConfig()  # noqa: RUF009 - frozen
    protocol: str = "leave_one_out"
    heldout_camera: int = 1  # leave_one_out: index into cameras.CANONICAL (1..5; 0 is the baseline)
    train_cameras: int = 5  # sampled protocol
    test_cameras: int = 1  # sampled and distribution protocols
    camera_ranges: cameras.CameraRanges = cameras.CameraRanges()  # noqa: RUF009 - distribution protocol: the box
    episodes: int = 20
    seed: int = 0
    render_workers: int | str = "auto"
    keep_checkpoints: int | None = 2

    def __post_init__(self):
        if not isinstance(self.meta, meta.MetaConfig):
            raise ValueError(f"MetaTrainConfig.meta must be a meta.MetaConfig, got {type(self.meta).__name__}")
        if not isinstance(self.camera_ranges, cameras.CameraRanges):
            raise ValueError(f"MetaTrainConfig.camera_ranges must be a cameras.CameraRanges, got "
                             f"{type(self.camera_ranges).__name__}")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"MetaTrainConfig.protocol={self.protocol!r} must be one of {PROTOCOLS}")
        n = len(cameras.CANONICAL)
        for name, lo, hi in (("heldout_camera", 0, n - 1), ("train_cameras", 1, 64), ("test_cameras", 1, 64),
                             ("episodes", 2, 10_000), ("seed", 0, 2**31 - 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"MetaTrainConfig.{name}={v!r} must be an int in [{lo}, {hi}]"
                                 + (" (an index into cameras.CANONICAL)" if name == "heldout_camera" else ""))
        if self.keep_checkpoints is not None and (not isinstance(self.keep_checkpoints, int)
                                                  or self.keep_checkpoints < 1):
            raise ValueError(f"MetaTrainConfig.keep_checkpoints={self.keep_checkpoints!r} must be None or an int >= 1")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["meta"] = self.meta.to_dict()
        # written where it is used (the sampled protocol's default box apart): older configs compare equal
        if self.protocol == "leave_one_out" or (self.protocol == "sampled"
                                                and self.camera_ranges == cameras.CameraRanges()):
            del d["camera_ranges"]
        return d

    def train_distribution(self, around: cameras.CameraConfig) -> cameras.CameraDistribution:
        """Meta-training's tasks (protocol "distribution"): camera i of meta-step s is camera s * meta_batch + i."""
        return cameras.CameraDistribution(around, self.camera_ranges,
                                          seeding.stage_seed(self.seed, seeding.Stage.META_CAMERAS))

    def test_distribution(self, around: cameras.CameraConfig) -> cameras.CameraDistribution:
        """The same box with the test stage's seed: cameras no training stage draws."""
        return cameras.CameraDistribution(around, self.camera_ranges,
                                          seeding.stage_seed(self.seed, seeding.Stage.TEST_CAMERAS))


def config_from_dict(d: Mapping) -> MetaTrainConfig:
    kw = configs.json_fields(d, MetaTrainConfig, "a meta-train config")
    if "meta" in kw:
        kw["meta"] = meta.MetaConfig(**configs.json_fields(kw["meta"], meta.MetaConfig, "a meta config"))
    if "camera_ranges" in kw:
        kw["camera_ranges"] = cameras.CameraRanges(**configs.json_fields(kw["camera_ranges"], cameras.CameraRanges,
                                                                         "camera ranges"))
    return MetaTrainConfig(**kw)


@dataclasses.dataclass(frozen=True)
class MetaLayout:
    root: pathlib.Path

    config = property(lambda self: self.root / "config.json")
    data = property(lambda self: self.root / "data")
    trajectories = property(lambda self: self.data / "trajectories.hdf5")
    views = property(lambda self: self.data / "views.hdf5")
    checkpoints = property(lambda self: self.root / "checkpoints")
    metrics_csv = property(lambda self: self.root / "metrics.csv")
    metrics_json = property(lambda self: self.root / "metrics.json")
    curve = property(lambda self: self.root / "meta_curve.png")
    summary = property(lambda self: self.root / "summary.json")


def protocol_cameras(cfg: MetaTrainConfig, baseline: cameras.CameraConfig) -> tuple[list, list[int], list[int]]:
    """(external cameras rendered, in order with the baseline first; meta-train indices; meta-test indices)."""
    if cfg.protocol == "leave_one_out":
        if not np.allclose(baseline.as_array(), cameras.CANONICAL[0].as_array(), atol=1e-6):
            raise ValueError(f"the leave_one_out protocol uses cameras.CANONICAL, whose baseline (index 0) is not "
                             f"the baseline run's camera {baseline.to_dict()}; use protocol 'sampled'")
        cams = list(cameras.CANONICAL)
        test = [cfg.heldout_camera]
        return cams, [i for i in range(len(cams)) if i not in test], test
    if cfg.protocol == "distribution":  # tasks are drawn fresh each meta-step; the rendered views: baseline + test
        tests = cfg.test_distribution(baseline).cameras(range(cfg.test_cameras))
        return [baseline, *tests], [], list(range(1, 1 + cfg.test_cameras))
    sampled = cameras.sample_camera_configs(cfg.seed, cfg.train_cameras + cfg.test_cameras, around=baseline,
                                            ranges=cfg.camera_ranges)
    cams = [baseline, *sampled]
    n = cfg.train_cameras
    return cams, [0, *range(1, n + 1)], list(range(n + 1, n + 1 + cfg.test_cameras))


def build_views(cfg: MetaTrainConfig, base: baselinem.BaselineRun, cams: list, layout: MetaLayout, *,
                progress: bool, say) -> None:
    """data/trajectories.hdf5 (expert, baseline camera) and data/views.hdf5 (re-rendered from every camera),
    each kept when complete from an earlier call."""
    from mjx_visuomotor import collect, data
    from mjx_visuomotor.sim import objects

    size = base.image_size
    if not data.is_complete(layout.trajectories, cfg.episodes):
        say(f"baseline trajectories: {cfg.episodes} expert episodes at the baseline camera")
        seed = seeding.stage_seed(cfg.seed, seeding.Stage.META_TRAJECTORIES)
        collect.collect(layout.trajectories, objects.sample_object_configs(objects.CANONICAL_SEED, cfg.episodes),
                        [cams[0]], base.env_config, collect.CollectConfig(image_size=size, seed=seed,
                                                                          render_workers=cfg.render_workers),
                        overwrite=True, progress=progress)
    if not data.is_complete(layout.views, cfg.episodes):
        say(f"re-rendering the trajectories from {len(cams)} cameras")
        collect.rerender(layout.trajectories, layout.views, cams, image_size=size, render_workers=cfg.render_workers,
                         overwrite=True, progress=progress)


def frozen_pytree(params: dict, tg: dict, normalize: bool) -> tuple[Any, dict]:
    """(theta, frozen) for the loss: the external encoder's parameters and everything held fixed."""
    theta, frozen = meta.split_encoder(params)
    scale = tg["feature_scale"] if normalize else np.ones_like(tg["feature_scale"])
    return theta, {**frozen, "feature_scale": scale}


def eval_tasks(views_, tg: dict, test: list[int], cfg: meta.MetaConfig, seed: int, action: bool) -> dict:
    """Fixed meta-test tasks (one per test camera; same states every evaluation)."""
    from mjx_visuomotor.learn import views as viewsm

    rng = seeding.numpy_rng(seed, seeding.Salt.META_EVAL_TASKS)
    tasks, _ = viewsm.sample_tasks(rng, views_, tg, test, len(test), cfg.support, cfg.query, action=action)
    return tasks


def meta_train(cfg: MetaTrainConfig, baseline, run_dir, *, resume: bool = False, overwrite: bool = False,
               progress: bool = True, log: Callable[[str], None] | None = print,
               on_progress: Callable[[float], None] | None = None) -> dict:
    """Run meta-training into run_dir (see the module docstring); return the summary. baseline: a train-baseline
    run folder or checkpoint. on_progress(fraction of the meta-steps done) is called after every meta-step."""
    main = processes.is_main()  # under jax.distributed only process 0 writes, prints and evaluates
    say = (log or (lambda _: None)) if main else (lambda _: None)
    base = load_baseline(baseline)
    cams, train_ids, test_ids = protocol_cameras(cfg, base.camera)
    layout = MetaLayout(pathlib.Path(run_dir))
    if main:
        runs.prepare_folder(layout.root, "meta_train", {**cfg.to_dict(), "baseline": str(base.checkpoint)},
                            resume=resume, overwrite=overwrite, subfolders=(layout.data, layout.checkpoints),
                            extendable=("meta.meta_steps",))  # a constant outer rate: 300 then 700 more = 1000
    t_run = time.perf_counter()
    if main:
        build_views(cfg, base, cams, layout, progress=progress, say=say)
    processes.barrier("meta-train: views written")
    run = _Setup.make(cfg, base, layout, say)
    if resume:
        run.restore(layout, say)
    meta_info = {"policy": _policy_dict(base.policy), "image_size": base.image_size, "meta_train": cfg.to_dict(),
                 "baseline": str(base.checkpoint), "cameras": [c.to_dict() for c in cams], "train_cameras": train_ids,
                 "test_cameras": test_ids}
    if processes.count() > 1:
        meta_info["processes"] = processes.count()
    evaluation = eval_tasks(run.views, run.targets, test_ids, cfg.meta, cfg.seed, run.action) if main else None
    zero_shot = (_camera_losses(run.loss_fn, run.frozen_local, run.theta, run.views, run.targets, run.action)
                 if main else None)
    _loop(cfg, run, layout, train_ids, evaluation, meta_info, t_run, main=main, progress=progress, say=say,
          on_progress=on_progress)
    if not main:
        return {}
    return _finish(cfg, layout, run.history, cams, train_ids, test_ids, zero_shot, base, time.perf_counter() - t_run)


def _loop(cfg: MetaTrainConfig, run: _Setup, layout: MetaLayout, train_ids, evaluation, meta_info: dict, t_run: float,
          *, main: bool, progress: bool, say, on_progress) -> None:
    """The meta-steps from run.start; every eval_every a checkpoint (process 0) and a Ctrl-C check that every
    process takes together."""
    bar = progressm.bar(cfg.meta.meta_steps - run.start, "meta-train", enabled=progress and main)
    tb = events.EventLog(layout.root) if main else None
    try:
        for s in range(run.start, cfg.meta.meta_steps):
            metrics = run.step(cfg, s, train_ids)
            loss = float(metrics["meta_loss"])
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.4f}")
            done = s + 1
            if tb is not None:
                tb.scalars(done, {"train/meta_loss": loss,
                                  "train/support_loss_before": float(metrics["support_loss_before"]),
                                  "train/grad_norm": float(metrics["grad_norm"])})
            if on_progress is not None:
                on_progress(done / cfg.meta.meta_steps)
            if done % cfg.meta.eval_every == 0 or done == cfg.meta.meta_steps:
                if main:
                    _checkpoint(cfg, run, layout, done, metrics, evaluation, meta_info, time.perf_counter() - t_run,
                                say)
                    tb.scalars(done, {f"eval/{k}": run.history[-1].get(k) for k in events.EVAL_SCALARS})
                    tb.flush()
                if processes.agree(interrupt.requested()):  # every process stops after the same checkpoint
                    raise KeyboardInterrupt
    finally:
        if tb is not None:
            tb.close()
        if bar is not None:
            bar.close()
        if run.renderer is not None:
            run.renderer.close()


@dataclasses.dataclass
class _Setup:
    """Meta-training's working state: the views and their targets, the loss, the jitted meta-step, the
    meta-parameters being learned and the history so far."""

    views: Any
    targets: dict
    action: bool
    loss_fn: Any
    theta: Any  # the baseline encoder's parameters
    frozen: Any  # on the mesh's devices (replicated)
    frozen_local: Any  # the same on this process alone (evaluation, zero-shot losses)
    mesh: Any
    step_fn: Any
    score: Any
    mp: Any
    opt_state: Any
    baseline_mp: Any  # the fine-tune reference: the baseline encoder, the same K inner steps
    history: list
    start: int = 0
    compile_s: float | None = None
    step_times: list = dataclasses.field(default_factory=list)
    distribution: Any = None  # protocol "distribution": the cameras tasks are drawn from
    renderer: Any = None  # ... and the renderer that shows the stored states from them

    @classmethod
    def make(cls, cfg: MetaTrainConfig, base: baselinem.BaselineRun, layout: MetaLayout, say) -> _Setup:
        import jax

        from mjx_visuomotor.learn import views as viewsm

        mc = cfg.meta
        t0 = time.perf_counter()
        views_ = viewsm.ViewSet.load(layout.views)
        tg = viewsm.targets(base.params, base.policy, views_, baseline=0)
        say(f"views: {views_.num_states} states x {len(views_.camera_configs)} cameras at {views_.image_size} px; "
            f"baseline features in {time.perf_counter() - t0:.1f} s")
        loss_fn = meta.view_loss(base.policy, mc.action_weight)
        theta, frozen = frozen_pytree(base.params, tg, mc.normalize)
        optimizer = meta.make_meta_optimizer(mc)
        mesh = meta.task_mesh()
        step_fn = meta.make_meta_step(loss_fn, optimizer, mc.first_order, mc.learn_inner_lr, mc.remat,
                                      mesh=mesh if mesh.devices.size > 1 else None)
        mp = jax.tree.map(lambda x: jax.numpy.array(x, copy=True), meta.init_meta_params(theta, mc))  # donated
        run = cls(views_, tg, mc.action_weight > 0, loss_fn, theta, frozen, frozen, mesh, step_fn,
                  meta.make_adapted_loss(loss_fn), mp, optimizer.init(mp), meta.init_meta_params(theta, mc), [])
        if cfg.protocol == "distribution":
            from mjx_visuomotor.render import Renderer

            run.distribution = cfg.train_distribution(base.camera)
            run.renderer = Renderer(_model(base), base.image_size, base.image_size,
                                    workers=cfg.render_workers, max_batch=mc.meta_batch * (mc.support + mc.query),
                                    max_cameras=1)
        if run.sharded:  # tasks over devices; each device maps over its own (meta.meta_loss)
            if mc.meta_batch % mesh.devices.size:
                raise ValueError(f"meta_batch={mc.meta_batch} does not divide over the {mesh.devices.size} devices"
                                 + (f" of {processes.count()} processes" if processes.count() > 1 else ""))
            run.mp, run.opt_state, run.frozen = (meta.replicate(x, mesh) for x in (run.mp, run.opt_state, frozen))
        return run

    @property
    def sharded(self) -> bool:
        return self.mesh.devices.size > 1

    def restore(self, layout: MetaLayout, say) -> None:
        """Continue after the newest checkpoint (nothing to do without one)."""
        from mjx_visuomotor.learn import checkpoint

        last = checkpoint.latest(layout.checkpoints, CHECKPOINT_PREFIX)
        if last is None:
            return
        state, m = checkpoint.restore(last, meta.local_copy({"meta_params": self.mp, "opt_state": self.opt_state}))
        self.mp, self.opt_state, self.history, self.start = (state["meta_params"], state["opt_state"],
                                                             list(m["history"]), m["step"])
        if self.sharded:
            self.mp, self.opt_state = (meta.replicate(x, self.mesh) for x in (self.mp, self.opt_state))
        say(f"resuming {layout.root} after meta-step {self.start} ({last})")

    def step(self, cfg: MetaTrainConfig, s: int, train_ids: list[int]) -> dict:
        """Meta-step s: its tasks (numpy RNG keyed by (seed, s), so resume is exact) and one meta-gradient step."""

        from mjx_visuomotor.learn import views as viewsm

        mc = cfg.meta
        rng = seeding.numpy_rng(cfg.seed, s)
        rows = meta.process_rows(mc.meta_batch, self.mesh)  # this process's share (all of them with one)
        if self.distribution is not None:  # fresh cameras: camera s * meta_batch + t is task t's
            cams = self.distribution.cameras(range(s * mc.meta_batch, (s + 1) * mc.meta_batch))
            tasks = viewsm.sample_rendered_tasks(rng, self.views, self.targets, self.renderer, cams, mc.support,
                                                 mc.query, action=self.action, rows=rows)
        else:
            tasks, _ = viewsm.sample_tasks(rng, self.views, self.targets, train_ids, mc.meta_batch, mc.support,
                                           mc.query, action=self.action, rows=rows)
        tasks = meta.shard_tasks(tasks, self.mesh, mc.meta_batch) if self.sharded else tasks
        t0 = time.perf_counter()
        self.mp, self.opt_state, metrics = self.step_fn(self.mp, self.opt_state, self.frozen, tasks)
        metrics = meta.local_copy(metrics)
        dt = time.perf_counter() - t0
        if self.compile_s is None and s == self.start:
            self.compile_s = dt
        else:
            self.step_times.append(dt)
        if not bool(metrics["finite"]):
            raise FloatingPointError(f"meta-step {s}: the meta-loss or its gradient is not finite (meta_loss "
                                     f"{float(metrics['meta_loss'])}); the last good checkpoint is kept")
        return metrics


def _checkpoint(cfg: MetaTrainConfig, run: _Setup, layout: MetaLayout, done: int, metrics: dict, evaluation: dict,
                meta_info: dict, elapsed: float, say) -> None:
    """After meta-step `done`: the meta-test score, a history row, a checkpoint and the metrics files."""
    import jax

    from mjx_visuomotor.learn import checkpoint

    row = {"step": done, "meta_loss": float(metrics["meta_loss"]),
           "support_loss_before": float(metrics["support_loss_before"]), "grad_norm": float(metrics["grad_norm"]),
           "step_ms": 1000 * float(np.median(run.step_times)) if run.step_times else None,
           "compile_s": run.compile_s, "elapsed_s": elapsed}
    mp = meta.local_copy(run.mp)  # this process's replica (the global array spans every process's devices)
    row.update(_evaluate(run.score, mp, run.baseline_mp, run.frozen_local, evaluation))
    if cfg.meta.learn_inner_lr:  # where the learned inner rates have got to (all leaves and steps)
        rates = np.concatenate([np.ravel(x) for x in jax.tree.leaves(mp["lrs"])])
        row.update(inner_lr_min=float(rates.min()), inner_lr_median=float(np.median(rates)),
                   inner_lr_max=float(rates.max()))
    run.history.append(row)
    say(f"meta-step {done}: meta-train query loss {row['meta_loss']:.4f}; held-out camera: "
        f"{row['test_loss_maml_init']:.4f} at the meta-init -> {row['test_loss_maml']:.4f} after "
        f"{cfg.meta.inner_steps} step(s) (baseline encoder {row['test_loss_base_init']:.4f} -> "
        f"{row['test_loss_base']:.4f})" + (f"; inner rates {row['inner_lr_min']:.3g}-{row['inner_lr_max']:.3g}"
                                           if "inner_lr_min" in row else ""))
    checkpoint.save(checkpoint.round_dir(layout.checkpoints, done, CHECKPOINT_PREFIX),
                    {"meta_params": mp, "opt_state": meta.local_copy(run.opt_state)},
                    {"step": done, "history": run.history, **meta_info}, overwrite=True)
    checkpoint.prune(layout.checkpoints, cfg.keep_checkpoints, CHECKPOINT_PREFIX)
    write_metrics(layout, run.history)


def _model(base: baselinem.BaselineRun):
    """The scene model the baseline's env simulates (what the renderer draws)."""
    from mjx_visuomotor.sim import scene

    return scene.build_model(base.env_config.scene)


def load_baseline(path) -> baselinem.BaselineRun:
    """The frozen baseline of camera adaptation: `baseline.load`, checked to have an external encoder to adapt."""
    base = baselinem.load(path)
    try:
        meta.external_key(base.policy)
    except ValueError as e:
        raise ValueError(f"{base.checkpoint}: {e}") from None
    return base


def _policy_dict(cfg) -> dict:
    from mjx_visuomotor.learn import policy

    return policy.config_to_dict(cfg)


def _evaluate(score, mp, baseline_mp, frozen, tasks) -> dict:
    """Mean meta-test query loss before / after the K inner steps, from the meta-init and from the baseline
    (one task at a time: see meta.meta_loss on vmapped convolutions)."""
    import jax

    out = {}
    n = int(np.shape(jax.tree.leaves(tasks)[0])[0])
    for name, params in (("maml", mp), ("base", baseline_mp)):
        pairs = [score(params, frozen, jax.tree.map(lambda x, i=i: x[i], tasks)) for i in range(n)]
        out[f"test_loss_{name}_init"] = float(np.mean([float(b) for b, _ in pairs]))
        out[f"test_loss_{name}"] = float(np.mean([float(a) for _, a in pairs]))
    return out


def _camera_losses(loss_fn, frozen, theta, views_, tg, action: bool, n: int = 256) -> list[float]:
    """The baseline encoder's loss at every camera (zero-shot: how far each view is from the baseline's)."""
    import jax

    from mjx_visuomotor.learn import views as viewsm

    idx = np.linspace(0, views_.num_states - 1, min(n, views_.num_states)).astype(int)
    fn = jax.jit(loss_fn)
    return [float(fn(theta, frozen, viewsm.batch(views_, tg, c, idx, action=action)))
            for c in range(len(views_.camera_configs))]


def _row_fields() -> list[str]:
    return ["step", "meta_loss", "support_loss_before", "grad_norm", "test_loss_maml_init", "test_loss_maml",
            "test_loss_base_init", "test_loss_base", "step_ms", "compile_s", "elapsed_s", "inner_lr_min",
            "inner_lr_median", "inner_lr_max"]


def write_metrics(layout: MetaLayout, history: list[dict]) -> None:
    """metrics.json, metrics.csv and meta_curve.png, each written atomically."""
    runs.write_rows(layout.metrics_json, layout.metrics_csv, history, _row_fields())
    plot(history, layout.curve)


def plot(history: list[dict], path) -> None:
    """Meta-train query loss and the held-out cameras' loss after K steps, from the meta-init vs the baseline."""
    from matplotlib.figure import Figure

    from mjx_visuomotor.learn import curve

    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    x = [h["step"] for h in history]
    for key, label, style in (("meta_loss", "meta-train cameras: query loss after K steps", "-"),
                              ("test_loss_maml", "held-out camera: from the meta-learned init", "-"),
                              ("test_loss_base", "held-out camera: from the baseline encoder", "--")):
        ax.plot(x, [h[key] for h in history], style, marker="o", label=label)
    ax.set(xlabel="meta-step", ylabel="feature loss (after K inner steps)", yscale="log",
           title="perception-only MAML")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    curve.save_png(fig, path)


def _finish(cfg, layout, history, cams, train_ids, test_ids, zero_shot, base, seconds) -> dict:
    from mjx_visuomotor.data import atomic
    from mjx_visuomotor.learn import checkpoint

    final = history[-1] if history else {}
    summary = {"run_dir": str(layout.root), "baseline": str(base.checkpoint), "protocol": cfg.protocol,
               "cameras": [c.to_dict() for c in cams], "train_cameras": train_ids, "test_cameras": test_ids,
               "zero_shot_loss": zero_shot, "meta_steps": final.get("step"), **{k: final.get(k) for k in _row_fields()
                                                                                 if k != "step"},
               "checkpoint": str(checkpoint.latest(layout.checkpoints, CHECKPOINT_PREFIX)),
               "seconds_this_call": round(seconds, 1), "history": history}
    atomic.write_text(layout.summary, json.dumps(summary, indent=2) + "\n")
    return summary


@dataclasses.dataclass(frozen=True)
class MetaRun:
    """A finished (or checkpointed) meta-train run: checkpoint, the meta-learned {"theta", "lrs"}, the
    checkpoint's meta (cameras, history), its MetaTrainConfig and the frozen baseline it adapted."""

    checkpoint: pathlib.Path
    meta_params: Any
    info: dict
    config: MetaTrainConfig
    baseline: baselinem.BaselineRun

    @property
    def train_cameras(self) -> list[cameras.CameraConfig]:
        """The cameras it meta-trained on (a camera among them is no held-out test)."""
        return [cameras.CameraConfig.from_dict(self.info["cameras"][i]) for i in self.info.get("train_cameras", [])]


def load(path) -> MetaRun:
    """A meta-train run folder (its newest checkpoint) or one of its step checkpoints, as a `MetaRun`."""
    import jax

    from mjx_visuomotor.learn import checkpoint

    path = pathlib.Path(path)
    if not path.exists():
        raise FileNotFoundError(f"meta run {path}: no such folder")
    ckpt = path if (path / "state").is_dir() else checkpoint.latest(path / "checkpoints", CHECKPOINT_PREFIX)
    if ckpt is None:
        raise checkpoint.CheckpointError(f"meta run {path}: no complete meta checkpoint in {path / 'checkpoints'} "
                                         f"(run mjxv meta-train first)")
    m = checkpoint.read_meta(ckpt)
    if "meta_train" not in m:
        raise checkpoint.CheckpointError(f"{ckpt} is not a meta-train checkpoint (no 'meta_train' config)")
    cfg = config_from_dict(m["meta_train"])
    base = load_baseline(m["baseline"])
    theta, _ = meta.split_encoder(base.params)
    like = jax.eval_shape(lambda: {"meta_params": meta.init_meta_params(theta, cfg.meta)})
    state, m = checkpoint.restore(ckpt, like, partial=True)
    return MetaRun(ckpt, state["meta_params"], m, cfg, base)
