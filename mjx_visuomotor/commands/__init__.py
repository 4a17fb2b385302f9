"""The commands of `mjxv`, one function each: the command's flags in, the text to print on stdout out.

    text = commands.run("train-baseline", flags.TrainBaselineFlags(preset="smoke"), commands.Session(log=print))

Each function first checks everything a flag names (files, run folders, contradictions the flags alone cannot
see) and only then starts the work, so a refusal costs nothing: `flags.FlagError` and `runs.RunFolderError` are
the command line's exit 2, a missing or invalid file (FileNotFoundError, DatasetError, CheckpointError) exit 1.
Progress and notes go to `Session.log` (stderr); `Session.interrupt_hint` says what Ctrl-C leaves behind.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys
import time
from collections.abc import Callable

from mjx_visuomotor.app import runs
from mjx_visuomotor.commands import datasets, flags, text
from mjx_visuomotor.commands.flags import RANDOMIZED_ARMS, FlagError


@dataclasses.dataclass
class Session:
    """What a command reports through besides its stdout text: log lines (stderr), the Ctrl-C hint, progress bars."""

    log: Callable[[str], None] = lambda m: print(m, file=sys.stderr)  # noqa: E731
    interrupt_hint: str | None = None
    argv: tuple[str, ...] = ()  # the command line after `mjxv` (what `--processes N` starts again N times)


class Exited(Exception):  # noqa: N818 - not an error: the exit code of processes a command started
    """A command that ran others (`--processes`) ends with their exit code."""

    def __init__(self, code: int):
        super().__init__(f"exit code {code}")
        self.code = code


def _json(obj) -> str:
    return json.dumps(obj, indent=2, default=str)


def _write_report(command: str, f, result: dict, s: Session) -> None:
    """expert's and evaluate's --out (if given), atomically: {COMMAND: the invocation --config re-runs, "result"}."""
    if f.out is None:
        return
    from mjx_visuomotor.data import atomic

    atomic.write_text(f.out, _json({command: flags.invocation(command, f)["args"], "result": result}) + "\n")
    s.log(f"wrote {f.out}")


def _typed(what: str, make: Callable):
    """A library config built from flags; its ValueError (a rule only the library knows, such as a batch larger
    than the demos) names the flags it came from."""
    try:
        return make()
    except ValueError as e:
        raise FlagError(f"{what}: {e}") from None


# --- datasets -------------------------------------------------------------------------------------------------
def scene(f: flags.SceneFlags, s: Session) -> str:
    datasets.refuse_existing(f.out, f.overwrite)
    datasets.output_folder(f.out)
    from mjx_visuomotor.sim import scene as scenem

    path = scenem.write_mjcf(f.out)
    m = scenem.build_model()
    return (f"wrote {path} (nq={m.nq}, nu={m.nu}, ngeom={m.ngeom}, contact pairs={m.npair}, "
            f"hash {scenem.model_hash(m)})")


def expert(f: flags.ExpertFlags, s: Session) -> str:
    oc, _ = datasets.object_configs(f)
    datasets.report_out(f.out, f.overwrite)
    import numpy as np

    from mjx_visuomotor import rollout
    from mjx_visuomotor.sim import env as envm

    cfg = envm.EnvConfig(backend=f.backend)
    env = envm.make_env(cfg)
    try:
        t = time.perf_counter()
        # The same rollout path (and seeding) as `mjxv collect --seed`, without rendering.
        res = rollout.rollout(env, None, [], oc, seed=f.seed, record_images=False)
        dt = time.perf_counter() - t
    finally:
        if hasattr(env, "close"):
            env.close()
    summary = res.summary()
    failed = np.flatnonzero(~res.success[:, -1])
    report = {"backend": env.backend, "episodes": len(oc), "success_rate": summary["success_rate"],
              "lifted_rate": summary["lifted_rate"], "seconds": round(dt, 2),
              "control_steps": int(len(oc) * cfg.episode_length)}
    if len(failed):
        s.log(f"failed episodes: {failed.tolist()}")
    _write_report("expert", f, {**report, "failed_episodes": failed.tolist()}, s)
    return _json(report)


def collect(f: flags.CollectFlags, s: Session) -> str:
    datasets.refuse_existing(f.out, f.overwrite, append=f.append, hint=" or --append to add episodes to it")
    target = datasets.dataset_input(f.out, " to append to (drop --append to create it)") if f.append else None
    from mjx_visuomotor import collect as collectm
    from mjx_visuomotor.sim import env as envm

    cfg = _typed("--size/--noise", lambda: collectm.CollectConfig(image_size=f.size, action_noise=f.noise,
                                                                   seed=f.seed, render_workers=f.workers))
    oc, ids = datasets.object_configs(f, start=target.num_episodes if target is not None else 0)
    external = datasets.external_cameras(f, "canonical")
    if target is not None:
        datasets.check_append_target(target, external, f.size)
    datasets.output_folder(f.out)
    command = flags.invocation("collect", f)
    command["args"]["append"] = f.append  # recorded so that --config re-runs the collect that made the file
    summary = collectm.collect(f.out, oc, external, envm.EnvConfig(backend=f.backend, task=f.task), cfg,
                               object_config_ids=ids,
                               dagger_round=f.round, append=f.append, overwrite=f.overwrite, command=command)
    return _json(summary)


def rerender(f: flags.RerenderFlags, s: Session) -> str:
    if f.src.exists() and f.out.exists() and os.path.samefile(f.src, f.out):
        raise FlagError(f"--out {f.out} is the source file; write to another path")
    datasets.refuse_existing(f.out, f.overwrite)
    datasets.dataset_input(f.src, " to re-render")
    external = datasets.external_cameras(f, "sampled")
    datasets.output_folder(f.out)
    from mjx_visuomotor import collect as collectm

    summary = collectm.rerender(f.src, f.out, external, image_size=f.size, render_workers=f.workers,
                                overwrite=f.overwrite, command=flags.invocation("rerender", f))
    return _json(summary)


def info(f: flags.InfoFlags, s: Session) -> str:
    dataset = datasets.dataset_input(f.file, "")
    from mjx_visuomotor import data

    summary = data.dataset_summary(f.file)
    if not isinstance(summary.get("cameras"), dict):  # older summaries list camera names only
        summary.setdefault("camera_configs", dataset.camera_configs)
    summary.setdefault("env_args", dataset.env_args)
    summary["commands"] = data.read_commands(f.file)
    return _json(summary) if f.json else "\n".join(text.info_lines(dataset, summary))


def export(f: flags.ExportFlags, s: Session) -> str:
    from mjx_visuomotor.data import export as exportm

    datasets.refuse_existing_folder(f.out, f.overwrite, exportm.LEROBOT_INFO)
    info = datasets.dataset_input(f.src, " to export")
    exportm.fps(info)  # a file without a whole-number control rate: refused before anything is written
    if (why := exportm.lerobot_missing()) is not None:
        raise exportm.MissingExtra(why)
    datasets.output_folder(f.out)
    return _json(exportm.export_lerobot(f.src, f.out, repo_id=f.repo_id or f.default_repo_id, overwrite=f.overwrite,
                                        log=s.log))


def render_grid(f: flags.RenderGridFlags, s: Session) -> str:
    datasets.refuse_existing(f.out, f.overwrite)
    datasets.output_folder(f.out)
    from mjx_visuomotor.figures import render_grid as grid

    path = grid.write_render_grid(f.out, size=f.size,
                                  text={flags.PNG_COMMAND_KEY: json.dumps(flags.invocation("render-grid", f))})
    return f"wrote {path}"


# --- runs -----------------------------------------------------------------------------------------------------
def _saved_run_config(f, section: str, from_dict: Callable):
    """(typed config, its name) from --config (a run folder's config.json, or the folder), or (None, None)."""
    if f.config is None:
        return None, None
    path = f.config / "config.json" if f.config.is_dir() else f.config
    if not path.is_file():
        raise FlagError(f"--config {f.config}: no such file (a run folder's config.json, or the folder)")
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise FlagError(f"--config {path}: not readable JSON ({e})") from None
    if isinstance(d, dict) and section in d:
        d = d[section]
    if isinstance(d, dict):
        d = {k: v for k, v in d.items() if k != "baseline"}  # where it was run from, not a config field
    try:
        cfg = from_dict(d)
    except (ValueError, TypeError, KeyError) as e:
        raise FlagError(f"--config {path}: not a valid {section} config: {e}") from None
    return cfg, path.parent.name if path.name == "config.json" else path.stem


def _given(f, names) -> dict:
    return {k: getattr(f, k) for k in names if getattr(f, k) is not None}


def train_baseline_config(f: flags.TrainBaselineFlags):
    """(the TrainConfig the flags ask for, the run folder, what to call its source): the preset (or --config) with
    every flag given applied."""
    from mjx_visuomotor import presets
    from mjx_visuomotor.learn import dagger

    saved, name = _saved_run_config(f, "train", dagger.config_from_dict)
    preset = f.preset or "smoke"
    overrides = _given(f, ("seed", "rounds", "epochs", "demos", "episodes_per_round", "eval_episodes", "batch_size",
                           "lr_schedule", "shift"))
    if f.workers != "auto":
        overrides["render_workers"] = f.workers
    if f.bc:
        overrides["beta"] = dagger.ConstantBeta(1.0)
    if f.randomize_camera:
        overrides["camera_distribution"] = dagger.randomisation(saved or presets.baseline(preset), f.seed)
    if f.head is not None:
        base = (saved or presets.baseline(preset)).policy
        overrides["policy"] = dataclasses.replace(
            base, encoder=dataclasses.replace(base.encoder, head=f.head),
            encoder_overrides=tuple((n, dataclasses.replace(c, head=f.head)) for n, c in base.encoder_overrides))
    if f.task is not None:
        overrides["env"] = (saved or presets.baseline(preset)).env.with_task(f.task)
    if f.views is not None:
        from mjx_visuomotor.learn import policy

        base = overrides.get("policy") or (saved or presets.baseline(preset)).policy
        keep = ("hand", "external") if f.views == "both" else (f.views,)
        overrides["policy"] = _typed(f"--views {f.views}", lambda: policy.with_views(base, keep))
    cfg = _typed(f"--preset {preset} with {overrides}", lambda: presets.baseline(preset, **overrides)
                 if saved is None else dataclasses.replace(saved, **overrides))
    only = (f"-{f.task}" if f.task else "") + (f"-{f.views}" if f.views in ("hand", "external") else "")
    out = f.out or (pathlib.Path("runs") / (preset + ("-bc" if f.bc else "") + (f"-{f.head}" if f.head else "") + only
                                            + ("-randomized" if f.randomize_camera else "")
                                            + (f"-seed{f.seed}" if f.seed else ""))
                    if saved is None else pathlib.Path("runs") / f"{name}-rerun")
    return cfg, out, preset if saved is None else f"from {f.config}"


def train_baseline(f: flags.TrainBaselineFlags, s: Session) -> str:
    from mjx_visuomotor.app import baseline

    cfg, out, source = train_baseline_config(f)
    try:
        layout = baseline.prepare_run_folder(cfg, out, resume=f.resume, overwrite=f.overwrite)
    except OSError as e:
        raise datasets.OutputError(f"cannot create the run folder {out}: {e.strerror or e}") from None
    for note in runs.rounding_notes(out, "train-baseline", resume=True) if f.resume else ():
        s.log(note)
    s.interrupt_hint = f"; finished rounds are kept in {out}: continue with the same command and --resume"
    s.log(f"mjxv train-baseline: preset {source}{' (plain BC: beta 1)' if f.bc else ''}, seed {cfg.seed}, "
          f"{cfg.rounds} rounds x {cfg.epochs} epochs, batch {cfg.batch_size}, {cfg.total_episodes} expert-labelled "
          f"episodes -> {layout.root}")
    summary = baseline.train_baseline(cfg, layout.root, resume=True, progress=not f.no_progress, log=s.log)
    return _json({k: v for k, v in summary.items() if k != "history"})


def evaluate(f: flags.EvaluateFlags, s: Session) -> str:
    from mjx_visuomotor.app import baseline, evaluation

    if f.heldout is not None:
        datasets.dataset_input(f.heldout, "")
    camera = None
    if f.camera:
        camera = f.camera[0].config
    elif f.cameras_file is not None:
        cams = datasets.cameras_file(f.cameras_file)
        if len(cams) != 1:
            raise FlagError(f"--cameras-file {f.cameras_file}: holds {len(cams)} external cameras; evaluate takes one")
        camera = cams[0]
    datasets.report_out(f.out, f.overwrite)
    base = baseline.load(f.checkpoint)  # FileNotFoundError / CheckpointError -> exit 1, naming the path
    for note in runs.rounding_notes(base.run, "evaluate") if base.run is not None else ():
        s.log(note)
    if f.video is not None:
        datasets.output_folder(f.video / "probe")  # can we write videos there? (exit 1 before any work)
    result = evaluation.evaluate(base, camera or base.camera, episodes=f.episodes, seed=f.seed, heldout=f.heldout,
                                 tolerance=f.tolerance, render_workers=f.workers, progress=not f.no_progress,
                                 log=s.log, video=f.video, video_episodes=f.video_episodes, controls=f.control or ())
    _write_report("evaluate", f, result, s)
    return _json(result) if f.json else "\n".join(text.evaluate_lines(result, f.tolerance))


def meta_train_config(f: flags.MetaTrainFlags):
    """(the saved config or None, the MetaTrainConfig the flags ask for, the run folder): the preset (its protocol
    included) or --config, with every flag given applied."""
    from mjx_visuomotor import presets
    from mjx_visuomotor.app import meta_train as mt

    saved, name = _saved_run_config(f, "meta_train", mt.config_from_dict)
    preset = f.preset or "smoke"
    base = presets.meta_train(preset) if saved is None else saved
    mfields = _given(f, ("inner_steps", "inner_lr", "meta_steps", "meta_batch", "support", "query", "eval_every",
                         "outer_lr", "rates_lr", "action_weight"))
    mfields.update({k: True for k in ("first_order", "learn_inner_lr", "remat", "normalize") if getattr(f, k)})
    overrides = _given(f, ("protocol", "seed", "heldout_camera", "episodes"))
    if saved is None:
        overrides.update(protocol=f.protocol or base.protocol, seed=f.seed or 0)
    if f.workers != "auto":
        overrides["render_workers"] = f.workers
    cfg = _typed(f"--preset {preset} with {mfields or ''} {overrides}",
                 lambda: dataclasses.replace(base, meta=dataclasses.replace(base.meta, **mfields), **overrides))
    out = f.out or (pathlib.Path("runs") / f"{name}-rerun" if saved is not None else pathlib.Path("runs") / (
        f"meta-{preset}" + (f"-cam{cfg.heldout_camera}" if cfg.protocol == "leave_one_out" and f.heldout_camera else "")
        + ("-sampled" if cfg.protocol == "sampled" else "") + (f"-seed{f.seed}" if f.seed else "")))
    return saved, cfg, out


def meta_train(f: flags.MetaTrainFlags, s: Session) -> str:
    from mjx_visuomotor import processes
    from mjx_visuomotor.app import baseline, meta_train as mt

    cluster = processes.Cluster.from_env()  # set when this is one of the processes `--processes N` started
    if cluster is not None and f.processes > 1:
        raise flags.FlagError(f"--processes {f.processes} inside a process of a multi-process run "
                              f"({processes.ENV_PROCESS_ID}={cluster.process_id}): unset the MJXV_* variables")

    saved, cfg, out = meta_train_config(f)
    preset = f.preset or "smoke"
    baseline.checkpoint_path(f.baseline)  # FileNotFoundError / CheckpointError (exit 1) before any work
    runs.check_empty(out, resume=f.resume, overwrite=f.overwrite)
    for note in runs.rounding_notes(out, "meta-train", resume=True) if f.resume else ():
        s.log(note)
    s.interrupt_hint = f"; checkpoints are kept in {out}: continue with the same command and --resume"
    if f.processes > 1:
        if cfg.meta.meta_batch % f.processes:
            raise flags.FlagError(f"--processes {f.processes} must divide the meta-batch of {cfg.meta.meta_batch} "
                                  f"tasks (each process builds an equal share of them; set --meta-batch)")
        argv = [*_without_option(s.argv, "--processes"), "--out", str(out)]
        raise Exited(processes.launch(["-m", "mjx_visuomotor.cli", *argv], f.processes, say=s.log))
    processes.join(cluster)
    if not processes.is_main():  # process 0 speaks for the run; errors still reach each worker's log
        s.log = lambda _: None
    s.log(f"mjxv meta-train: preset {preset if saved is None else f'from {f.config}'}, protocol {cfg.protocol}, "
          f"baseline {f.baseline}, {cfg.meta.meta_steps} meta-steps x {cfg.meta.meta_batch} tasks, "
          f"K={cfg.meta.inner_steps} ({'first' if cfg.meta.first_order else 'second'} order) -> {out}")
    summary = mt.meta_train(cfg, f.baseline, out, resume=f.resume, overwrite=f.overwrite,
                            progress=not f.no_progress, log=s.log)
    return _json({k: v for k, v in summary.items() if k not in ("history", "cameras")})


def adapt(f: flags.AdaptFlags, s: Session) -> str:
    from mjx_visuomotor import cameras
    from mjx_visuomotor.app import adaptation, meta_train as mt
    from mjx_visuomotor.learn import adapt as adaptm

    camera = cameras.CANONICAL[f.camera] if isinstance(f.camera, int) else f.camera.config
    source, which = (f.meta, "--meta") if f.meta is not None else (f.baseline, "--baseline")
    if not source.exists():
        raise FileNotFoundError(f"{which} {source}: no such folder")
    tag = f"cam{f.camera}" if isinstance(f.camera, int) else f.camera.raw.replace(",", "_")
    out = f.out or pathlib.Path("runs") / f"adapt-{f.arm}-{tag}-n{f.episodes}"
    if out.exists() and not out.is_dir():
        raise FlagError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not f.overwrite:
        raise FlagError(f"--out {out} exists; pass --overwrite to replace it")
    meta_params, loss = None, {}
    if f.meta is not None:
        m = mt.load(f.meta)
        base, meta_params = m.baseline, m.meta_params
        loss = {"normalize": m.config.meta.normalize, "action_weight": m.config.meta.action_weight}
        if f.arm == "maml" and camera in m.train_cameras:
            s.log(f"note: this camera was one of the meta-training cameras of {f.meta}: not a held-out test")
    else:
        base = mt.load_baseline(f.baseline)
    rule = f.rule or ("inner" if f.arm == "maml" else "adam")
    cfg = adaptm.AdaptConfig(episodes=f.episodes, steps=f.steps, lr=f.lr, batch_size=f.batch_size, rule=rule,
                             eval_episodes=f.eval_episodes, seed=f.seed, render_workers=f.workers, **loss)
    runs.prepare_folder(out, "adapt", flags.invocation("adapt", f)["args"], resume=False, overwrite=True)
    r = adaptation.adapt(base, camera, cfg, arm=f.arm, meta_params=meta_params, out_dir=out,
                         progress=not f.no_progress, log=s.log, controls=f.control or ())
    r["config_file"] = str(out / "config.json")
    return _json(r) if f.json else "\n".join(text.adapt_lines(r))


def _study_overrides(f: flags.ReproduceFlags) -> dict:
    """The StudyConfig fields `mjxv reproduce`'s flags set (the flags given, by field name)."""
    overrides = _given(f, ("heldout_cameras", "episodes", "scratch_episodes", "seeds", "cameras", "test_cameras",
                           "outside_cameras", "maml_rule", "steps_grid", "steps_episodes"))
    overrides.update({"randomized": True} if f.randomized else {}, **({"controls": f.control} if f.control else {}),
                     **({"single_camera": True} if f.single_camera else {}),
                     **({"arms": tuple(a.strip() for a in f.arms.split(","))} if f.arms is not None else {}))
    return overrides


def reproduce(f: flags.ReproduceFlags, s: Session) -> str:
    from mjx_visuomotor import presets
    from mjx_visuomotor.app.study import reproduce as study

    out = f.resume if isinstance(f.resume, pathlib.Path) else f.out
    overrides = _study_overrides(f)
    if f.resume is not None and f.config is None and f.preset is None and out is not None \
            and (out / "config.json").is_file():
        f = dataclasses.replace(f, config=out / "config.json")  # --resume RUN alone continues RUN's own config
    saved, name = _saved_run_config(f, "reproduce", study.config_from_dict)
    preset = f.preset or "smoke"

    def make():
        cfg = presets.study(preset) if saved is None else saved
        kw = {k: v for k, v in overrides.items() if k != "cameras"}
        if overrides.get("cameras") == "sampled" and cfg.cameras != "sampled":
            cfg, kw = study.at_sampled_cameras(cfg, **kw), {}
        if overrides.get("cameras") == "canonical" and cfg.cameras != "canonical":
            kw.update(cameras="canonical", meta=dataclasses.replace(cfg.meta, protocol="leave_one_out"))
        if "steps_grid" in kw and "steps_episodes" not in kw and cfg.steps_episodes is None:
            kw["steps_episodes"] = min(kw.get("episodes", cfg.episodes))
        cfg = dataclasses.replace(cfg, **kw) if kw else cfg
        return _with_randomized_arms(cfg) if f.randomized and f.arms is None else cfg

    def make_all():
        cfg = make()
        if f.eval_episodes is not None:
            cfg = dataclasses.replace(cfg, adapt=dataclasses.replace(cfg.adapt, eval_episodes=f.eval_episodes))
        if f.task is not None:
            cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, env=cfg.train.env.with_task(f.task)))
        if f.workers != "auto":
            cfg = dataclasses.replace(
                cfg, train=dataclasses.replace(cfg.train, render_workers=f.workers),
                meta=dataclasses.replace(cfg.meta, render_workers=f.workers),
                adapt=dataclasses.replace(cfg.adapt, render_workers=f.workers))
        return cfg

    flagged = {k.replace("_", "-"): v for k, v in overrides.items()}
    cfg = _typed(f"--preset {preset}{f' with {flagged}' if flagged else ''}", make_all)
    out = out or pathlib.Path("runs") / (f"reproduce-{preset}{f'-{f.task}' if f.task else ''}" if saved is None
                                         else f"{name}-rerun")
    runs.check_empty(out, resume=f.resume is not None, overwrite=f.overwrite)
    if f.baseline is not None:
        if not f.baseline.is_dir():
            raise FileNotFoundError(f"--baseline {f.baseline}: no such train-baseline run folder")
        study.check_baseline(cfg, f.baseline)  # ValueError (exit 1) before any work
    for note in runs.rounding_notes(out, "reproduce", resume=True) if f.resume is not None else ():
        s.log(note)
    s.interrupt_hint = f"; finished cells are kept in {out}: continue with mjxv reproduce --resume {out}"
    where = (f"held-out cameras {list(cfg.heldout_cameras)}" if cfg.cameras == "canonical" else
             f"{cfg.test_cameras} unseen sampled camera(s) + {cfg.outside_cameras} outside the box"
             + (", camera-randomised baseline too" if cfg.randomized else ""))
    grid = f"N in {list(cfg.episodes)}" + (f" (scratch {list(cfg.scratch_episodes)})" if cfg.scratch_episodes else "")
    s.log(f"mjxv reproduce: preset {preset if saved is None else f'from {f.config}'}, {where}, {grid}, {cfg.seeds} seed(s), arms {list(cfg.arms)} "
          f"-> {out}")
    result = study.reproduce(cfg, out, baseline=f.baseline, resume=f.resume is not None, overwrite=f.overwrite,
                             progress=not f.no_progress, log=s.log)
    if f.json:
        return _json({k: v for k, v in result.items() if k != "rows"})
    return "\n".join(result["findings"])


def _with_randomized_arms(cfg):
    """--randomized without --arms: the camera-randomised baseline's arms join the preset's (randomized_maml only
    at sampled cameras, where it has its own meta run over the box)."""
    extra = [a for a in RANDOMIZED_ARMS if a not in cfg.arms and (a != "randomized_maml" or cfg.cameras == "sampled")]
    return dataclasses.replace(cfg, arms=(*cfg.arms, *extra))


def view(f: flags.ViewFlags, s: Session) -> str:
    from mjx_visuomotor.app import view as viewm

    model = viewm.scene_model()
    if f.file is not None:
        datasets.dataset_input(f.file, "")
        states, dt = viewm.dataset_episode(f.file, f.episode)
        what = f"{f.file} demo {f.episode}"
    else:
        from mjx_visuomotor.app import baseline

        base = baseline.load(f.checkpoint)  # FileNotFoundError / CheckpointError -> exit 1, naming the path
        camera = f.camera[0].config if f.camera else base.camera
        s.log(f"rolling out closed-loop episode {f.episode} of {base.checkpoint}")
        states, placed = viewm.policy_episode(base, camera, f.seed, f.episode)
        dt = 1.0 / base.env_config.control_hz
        what = f"{base.checkpoint}, episode {f.episode} ({'placed' if placed else 'failed'})"
    viewm.replay(model, viewm.check_states(model, states), dt, speed=f.speed, loop=f.loop, log=s.log)
    return f"replayed {what}"


COMMANDS: dict[str, Callable] = {
    "scene": scene, "expert": expert, "collect": collect, "rerender": rerender, "info": info, "export": export,
    "render-grid": render_grid, "train-baseline": train_baseline, "evaluate": evaluate, "meta-train": meta_train,
    "adapt": adapt, "reproduce": reproduce, "view": view,
}


def _without_option(argv, name: str) -> list[str]:
    """argv without `name VALUE` / `name=VALUE`."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == name:
            skip = True
        elif not a.startswith(name + "="):
            out.append(a)
    return out


def run(command: str, f, s: Session | None = None) -> str:
    """Run one command with its flags; returns what it prints on stdout."""
    return COMMANDS[command](f, s or Session())
