"""`mjxv`: the command line. Thin: parse, validate every argument, call the library, print a summary.

Every value is checked before any simulation starts. Exit codes: 0 done; 2 the command line is refused
(a bad value, contradictory or ignored flags, an unknown name, an existing output without --overwrite);
1 a runtime failure (a missing, unreadable or invalid input file, an output that cannot be written, an
error the library raises during the work); 130 interrupted by Ctrl-C, the output left as it was.
Imports are lazy: --help and the checks that need no camera or config classes do not import JAX.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import sys
import time
from collections.abc import Callable

import mjx_visuomotor
from mjx_visuomotor import command_configs
from mjx_visuomotor.command_configs import (  # the flags of every command, as frozen dataclasses
    DEFAULT_N_SAMPLED,
    SEED_MAX,
)
from mjx_visuomotor.command_configs import CameraArg as _CameraArg
from mjx_visuomotor.data.schema import (
    external_index,  # naming only: imports numpy, no JAX or h5py
)

# One example per subcommand, shown by `mjxv --help` (each subcommand's --help has more).
EXAMPLES = {
    "scene": "mjxv scene --out /tmp/scene/pick_place_scene.xml",
    "expert": "mjxv expert --canonical --episodes 5",
    "collect": "mjxv collect --canonical --episodes 20 --cameras canonical --out data/demos.hdf5",
    "rerender": "mjxv rerender data/demos.hdf5 --cameras sampled --n-cameras 6 --out data/moved.hdf5",
    "info": "mjxv info data/demos.hdf5",
    "render-grid": "mjxv render-grid --overwrite",
    "train-baseline": "mjxv train-baseline --preset smoke",
    "evaluate": "mjxv evaluate --checkpoint runs/smoke",
    "meta-train": "mjxv meta-train --baseline runs/smoke --preset smoke",
    "adapt": "mjxv adapt --meta runs/meta-smoke --camera 1 --episodes 2 --arm maml",
    "reproduce": "mjxv reproduce --preset smoke",
}


class UsageError(Exception):
    """The command line asks for something refused before any work: exit 2, with the usage line."""


class CommandError(Exception):
    """A file problem found while validating (e.g. an output folder that cannot be created): exit 1."""


Work = Callable[[], int]


# ---------------------------------------------------------------------------------------------------------
# Validation helpers (cheap ones first: they import nothing heavy)
# ---------------------------------------------------------------------------------------------------------
def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _at_least(args, lo: int, *dests: str) -> None:
    for dest in dests:
        value = getattr(args, dest)
        if value is not None and value < lo:
            raise UsageError(f"{_flag(dest)} must be >= {lo}, got {value}")


def _check_seed(args) -> None:
    if args.seed is not None and not 0 <= args.seed <= SEED_MAX:
        raise UsageError(f"--seed must be in [0, {SEED_MAX}], got {args.seed}")


def _check_workers(args) -> None:
    if args.workers != "auto" and args.workers < 1:
        raise UsageError(f"--workers must be >= 1 or 'auto', got {args.workers}")


def _check_camera_flags(args, default: str) -> None:
    """Resolve args.cameras (None with --camera/--cameras-file); --n-cameras only goes with --cameras sampled
    (default 6 there); a --cameras-file must exist."""
    chosen = args.cameras or (None if args.camera or args.cameras_file else default)
    if args.n_cameras is not None and chosen != "sampled":
        given = (f"--cameras {chosen}" if chosen else "--camera" if args.camera else "--cameras-file")
        raise UsageError(f"--n-cameras applies only to --cameras sampled, not to {given}")
    _at_least(args, 1, "n_cameras")
    if args.cameras_file is not None and not args.cameras_file.is_file():
        raise FileNotFoundError(f"--cameras-file {args.cameras_file}: no such file")
    args.cameras = chosen


def _refuse_existing(args, hint: str = "") -> None:
    """An existing output is replaced only with --overwrite; --append (collect) needs an existing one."""
    out, append = args.out, getattr(args, "append", False)
    if append and args.overwrite:
        raise UsageError("--append and --overwrite contradict each other: --append adds episodes to "
                         f"{out}, --overwrite replaces it")
    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give a file path")
    if not append and out.exists() and not args.overwrite:
        raise UsageError(f"{out} exists; pass --overwrite to replace it{hint}")


def _dataset_input(path: pathlib.Path, what: str):
    """A dataset the command reads (or appends to) must exist and validate: FileNotFoundError/DatasetError -> 1."""
    from mjx_visuomotor import data

    if not path.exists():
        raise FileNotFoundError(f"{path}: no such dataset{what}")
    return data.validate_dataset(path)


def _output_folder(out: pathlib.Path) -> None:
    """Create the output's folder and prove we can create files in it (the atomic writers need that)."""
    import secrets

    from mjx_visuomotor.data import atomic

    folder = out.parent
    for p in (folder, *folder.parents):
        if p.exists():
            if not p.is_dir():
                raise CommandError(f"cannot create the output folder {folder}: {p} is not a folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CommandError(f"cannot create the output folder {folder}: {e.strerror or e}") from None
    probe = folder / (atomic.temp_prefix(out) + secrets.token_hex(8))  # a name the writers clean up
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        os.unlink(probe)
    except OSError as e:
        raise CommandError(f"cannot write files in the output folder {folder}: {e.strerror or e}") from None


def _library_value(flag: str, value, make: Callable):
    """Build a library config from one flag's value; its ValueError becomes a usage error naming the flag."""
    try:
        return make()
    except ValueError as e:
        raise UsageError(f"{flag} {value}: {e}") from None


def _collect_config(**fields):
    """A validated CollectConfig; the fields set by a flag are tried alone first so that an error names the flag."""
    from mjx_visuomotor import collect

    flags = {"image_size": "--size", "action_noise": "--noise"}
    for field, value in fields.items():
        if field in flags:
            _library_value(flags[field], value, lambda f=field, v=value: collect.CollectConfig(**{f: v}))
    return collect.CollectConfig(**fields)


def _object_configs(args, start: int = 0):
    """((N, 5) configs, their ids): with --canonical the first N of the 20 canonical configurations (ids 0..N-1),
    else configs start..start+N-1 of --seed's sequence (the sampler is prefix-stable), ids the same indices.
    Appending passes start = the file's episode count, so appended episodes are new configurations with their
    own noise (ids key every random draw) instead of copies of the file's first ones."""
    from mjx_visuomotor.sim import objects

    if getattr(args, "objects_file", None) is not None:
        try:
            oc = objects.read_object_configs(args.objects_file)
        except ValueError as e:
            raise UsageError(f"--objects-file: {e}") from None
        n = len(oc) if args.episodes is None else args.episodes
        if n > len(oc):
            raise UsageError(f"--episodes {n}: --objects-file {args.objects_file} holds only {len(oc)} object "
                             f"configurations")
        return oc[:n], list(range(start, start + n))
    if args.episodes is None:
        args.episodes = 20
    if args.canonical:
        if args.episodes > objects.N_CANONICAL:
            raise UsageError(f"--episodes with --canonical takes the first N of the {objects.N_CANONICAL} canonical "
                             f"object configurations, so N <= {objects.N_CANONICAL}; got {args.episodes}")
        return objects.canonical_object_configs()[: args.episodes], list(range(args.episodes))
    ids = list(range(start, start + args.episodes))
    return objects.sample_object_configs(args.seed, start + args.episodes)[start:], ids




def cameras_from_json(obj, where: str) -> list:
    """External CameraConfigs from a JSON value: a list of `CameraConfig.to_dict()` dicts, or an object
    {name: dict} such as a dataset's `camera_configs` attribute (height/width dropped, non-external entries
    such as the eye-in-hand "hand" skipped, external_<k> taken in k order)."""
    from mjx_visuomotor import cameras

    if isinstance(obj, dict):
        items = list(obj.items())
        if all(external_index(k) is not None or not _is_external(v) for k, v in items):
            items.sort(key=lambda kv: -1 if external_index(kv[0]) is None else external_index(kv[0]))
    elif isinstance(obj, list):
        items = [(f"[{i}]", v) for i, v in enumerate(obj)]
    else:
        raise UsageError(f"{where}: expected a JSON list of camera configs or an object {{name: config}}, "
                         f"got {type(obj).__name__}")
    out = []
    for name, entry in items:
        if not isinstance(entry, dict):
            raise UsageError(f"{where}: entry {name}: expected an object, got {type(entry).__name__}")
        if not _is_external(entry):
            continue
        fields = {k: v for k, v in entry.items() if k not in ("type", "height", "width")}
        try:
            out.append(cameras.CameraConfig.from_dict(fields))
        except (TypeError, ValueError) as e:
            raise UsageError(f"{where}: entry {name}: {e}") from None
    if not out:
        raise UsageError(f"{where}: no external camera configs in it")
    return out


def _is_external(entry) -> bool:
    return isinstance(entry, dict) and entry.get("type", "external") == "external"


def _cameras_file(path: pathlib.Path) -> list:
    """--cameras-file: a JSON file (see `cameras_from_json`) or a dataset (.hdf5/.h5: its camera configs)."""
    where = f"--cameras-file {path}"
    if path.suffix in (".hdf5", ".h5"):
        return cameras_from_json(_dataset_input(path, " to take camera configs from").camera_configs, where)
    try:
        text = path.read_text()
    except OSError as e:
        raise CommandError(f"{where}: cannot read it: {e.strerror or e}") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise UsageError(f"{where}: not valid JSON: {e}") from None
    return cameras_from_json(obj, where)


def _camera_config(arg: _CameraArg, flag: str = "--camera"):
    """A validated CameraConfig looking at the workspace centre from a --camera az,el,dist,fovy value."""
    from mjx_visuomotor import cameras

    v = arg.values
    return _library_value(flag, arg.raw, lambda: cameras.CameraConfig(
        target=cameras.WORKSPACE_CENTER, azimuth=v[0], elevation=v[1], distance=v[2], fovy=v[3], roll=0.0))


def _external_cameras(args) -> list:
    """The external camera configs asked for by --camera, --cameras-file or --cameras (after `_check_camera_flags`)."""
    from mjx_visuomotor import cameras

    if args.camera:
        return [_camera_config(c) for c in args.camera]
    if args.cameras_file is not None:
        return _cameras_file(args.cameras_file)
    if args.cameras == "canonical":
        return list(cameras.CANONICAL)
    if args.cameras == "baseline":
        return [cameras.BASELINE]
    n = args.n_cameras or DEFAULT_N_SAMPLED
    return list(cameras.sample_camera_configs(args.seed, n))


def _check_append_target(info, external, size: int) -> None:
    """Appending must keep the file's camera configs and image size: compare before simulating."""
    from mjx_visuomotor import collect, data

    want = collect.camera_configs_attr(external, size)
    have = info.camera_configs
    if any(k not in have or k not in want or data.camera_config_diff(have[k], want[k], ignore=())
           for k in set(have) | set(want)):
        n_ext = sum(_is_external(c) for c in info.camera_configs.values())
        sizes = sorted({s[0] for s in info.image_shapes.values()})
        if n_ext == len(external) and sizes == [size]:
            problem = "its external camera configs differ from the requested ones"
        else:
            problem = (f"it holds {_plural(n_ext, 'external camera')} at {'/'.join(map(str, sizes)) or '?'} px, "
                       f"not {len(external)} at {size} px")
        raise UsageError(f"--append: {info.path}: {problem}; to append with its own cameras pass "
                         f"--cameras-file {info.path} --size {sizes[0] if len(sizes) == 1 else 'N'}")


def _report_out(args) -> None:
    """expert's and evaluate's optional --out report: refuse an existing one unless --overwrite; can we write?"""
    if args.out is None:
        if args.overwrite:
            raise UsageError("--overwrite applies to --out, which is not given")
        return
    if args.out.suffix != ".json":
        raise UsageError(f"--out {args.out}: the report is JSON; give a .json path")
    _refuse_existing(args)
    _output_folder(args.out)


def _write_report(args, result: dict) -> None:
    """Write --out (if given) atomically: {COMMAND: the invocation `--config FILE` re-runs, "result": ...}."""
    if args.out is None:
        return
    from mjx_visuomotor.data import atomic

    body = {args.command: _invocation(args)["args"], "result": result}
    atomic.write_text(args.out, json.dumps(body, indent=2, default=str) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------------------
# Subcommands: each validates everything and returns the work to run (which prints and returns 0)
# ---------------------------------------------------------------------------------------------------------
def _cmd_scene(args) -> Work:
    _refuse_existing(args)
    _output_folder(args.out)

    def work() -> int:
        from mjx_visuomotor.sim import scene

        path = scene.write_mjcf(args.out)
        m = scene.build_model()
        print(f"wrote {path} (nq={m.nq}, nu={m.nu}, ngeom={m.ngeom}, contact pairs={m.npair}, "
              f"hash {scene.model_hash(m)})")
        return 0

    return work


def _cmd_expert(args) -> Work:
    _at_least(args, 1, "episodes")
    _check_seed(args)
    from mjx_visuomotor.sim import env as envm

    oc, _ = _object_configs(args)
    cfg = envm.EnvConfig(backend=args.backend)
    _report_out(args)

    def work() -> int:
        import numpy as np

        from mjx_visuomotor import rollout

        env = envm.make_env(cfg)
        try:
            t = time.perf_counter()
            # The same rollout path (and seeding) as `mjxv collect --seed`, without rendering.
            res = rollout.rollout(env, None, [], oc, seed=args.seed, record_images=False)
            dt = time.perf_counter() - t
        finally:
            if hasattr(env, "close"):
                env.close()
        s = res.summary()
        failed = np.flatnonzero(~res.success[:, -1])
        report = {"backend": env.backend, "episodes": len(oc), "success_rate": s["success_rate"],
                  "lifted_rate": s["lifted_rate"], "seconds": round(dt, 2),
                  "control_steps": int(len(oc) * cfg.episode_length)}
        print(json.dumps(report, indent=2))
        if len(failed):
            print(f"failed episodes: {failed.tolist()}", file=sys.stderr)
        _write_report(args, {**report, "failed_episodes": failed.tolist()})
        return 0

    return work


def _cmd_collect(args) -> Work:
    _at_least(args, 1, "episodes")
    _at_least(args, 0, "round")
    _check_seed(args)
    _check_workers(args)
    _check_camera_flags(args, default="canonical")
    _refuse_existing(args, hint=" or --append to add episodes to it")
    target = _dataset_input(args.out, " to append to (drop --append to create it)") if args.append else None
    from mjx_visuomotor import collect
    from mjx_visuomotor.sim import env as envm

    cfg = _collect_config(image_size=args.size, action_noise=args.noise, seed=args.seed, render_workers=args.workers)
    env_cfg = envm.EnvConfig(backend=args.backend)
    oc, ids = _object_configs(args, start=target.num_episodes if target is not None else 0)
    external = _external_cameras(args)
    if target is not None:
        _check_append_target(target, external, args.size)
    _output_folder(args.out)

    def work() -> int:
        command = _invocation(args)
        command["args"]["append"] = args.append  # recorded so that --config re-runs the collect that made the file
        summary = collect.collect(args.out, oc, external, env_cfg, cfg, object_config_ids=ids,
                                  dagger_round=args.round, append=args.append, overwrite=args.overwrite,
                                  command=command)
        print(json.dumps(summary, indent=2))
        return 0

    return work


def _cmd_rerender(args) -> Work:
    if args.src is None:
        raise UsageError("give the dataset to re-render (SRC), or --config with a dataset an earlier rerender wrote")
    _check_seed(args)
    _check_workers(args)
    _check_camera_flags(args, default="sampled")
    if args.src.exists() and args.out.exists() and os.path.samefile(args.src, args.out):
        raise UsageError(f"--out {args.out} is the source file; write to another path")
    _refuse_existing(args)
    _dataset_input(args.src, " to re-render")
    if args.size is not None:
        _collect_config(image_size=args.size)
    external = _external_cameras(args)
    _output_folder(args.out)

    def work() -> int:
        from mjx_visuomotor import collect

        summary = collect.rerender(args.src, args.out, external, image_size=args.size,
                                   render_workers=args.workers, overwrite=args.overwrite, command=_invocation(args))
        print(json.dumps(summary, indent=2))
        return 0

    return work


def _cmd_info(args) -> Work:
    info = _dataset_input(args.file, "")

    def work() -> int:
        from mjx_visuomotor import data

        summary = data.dataset_summary(args.file)
        if not isinstance(summary.get("cameras"), dict):  # older summaries list camera names only
            summary.setdefault("camera_configs", info.camera_configs)
        summary.setdefault("env_args", info.env_args)
        summary["commands"] = data.read_commands(args.file)
        print(json.dumps(summary, indent=2, default=str) if args.json else "\n".join(info_lines(info, summary)))
        return 0

    return work


def info_lines(info, summary: dict) -> list[str]:
    """Human-readable summary of a dataset: counts from the validated `DatasetInfo`, bytes from the summary."""
    n = info.num_episodes
    wins = sum(info.successes)
    lines = [str(info.path),
             f"  episodes      {n} ({_plural(info.total, 'sample')})",
             f"  success rate  {100 * wins / n:.1f}% ({wins}/{n})" if n else "  success rate  - (no episodes)"]
    rounds: dict[int, list[bool]] = {}
    for r, s in zip(info.rounds, info.successes, strict=True):
        rounds.setdefault(r, []).append(s)
    per_round = [f"{r}: {_plural(len(v), 'episode')} ({100 * sum(v) / len(v):.0f}% success)"
                 for r, v in sorted(rounds.items())]
    lines.append("  rounds        " + (", ".join(per_round) or "-"))
    env = info.env_args
    steps = (f", {_g(env['episode_length'])} steps at {_g(env['control_hz'])} Hz"
             if {"episode_length", "control_hz"} <= set(env) else "")
    lines.append(f"  backend       {env.get('backend', '?')}{steps}")
    lines.append(f"  cameras       {len(info.camera_configs)}")
    for name in sorted(info.camera_configs, key=lambda k: (external_index(k) is None, _camera_order(k))):
        cfg = info.camera_configs[name]
        shape = info.image_shapes.get(name) or (cfg.get("height"), cfg.get("width"))
        res = f"{shape[1]}x{shape[0]}" if shape[0] else "?"
        if _is_external(cfg):
            desc = " ".join(f"{short} {_g(cfg.get(key, '?'))}" for short, key in _CAMERA_FIELDS)
        else:
            desc = cfg.get("type", "?") + (f" (MJCF camera {cfg['mjcf_camera']!r})" if "mjcf_camera" in cfg else "")
        lines.append(f"    {name:<12}{res:>9}  {desc}")
    lines.append(f"  state         {info.state_spec}" + (f", S={info.state_dim}" if info.state_dim else ""))
    size = summary.get("bytes_on_disk", summary.get("bytes", os.path.getsize(info.path)))
    lines.append(f"  size          {size / 1e6:.1f} MB ({size} bytes)")
    commands = [c for c in summary.get("commands", []) if c.get("command") in command_configs.COMMANDS]
    for i, c in enumerate(commands):  # oldest first; `mjxv collect --config FILE` re-runs the first collect
        lines.append(f"  {'written by' if i == 0 else '':<14}{command_configs.command_line(c['command'], c['args'])}")
    return lines


_CAMERA_FIELDS = (("az", "azimuth"), ("el", "elevation"), ("dist", "distance"), ("fovy", "fovy"), ("roll", "roll"),
                  ("target", "target"))


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _g(value) -> str:
    """Numbers as %g, lists of numbers as (a, b, c), anything else as str."""
    if isinstance(value, (list, tuple)):
        return "(" + ", ".join(_g(v) for v in value) + ")"
    return f"{value:.4g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def _camera_order(name: str):
    k = external_index(name)
    return (k, "") if k is not None else (0, name)


def _cmd_render_grid(args) -> Work:
    _refuse_existing(args)
    _collect_config(image_size=args.size)
    _output_folder(args.out)

    def work() -> int:
        from mjx_visuomotor.figures import render_grid

        path = render_grid.write_render_grid(args.out, size=args.size,
                                             text={PNG_COMMAND_KEY: json.dumps(_invocation(args))})
        print(f"wrote {path}")
        return 0

    return work


def _config_file(args, section: str, from_dict: Callable):
    """--config FILE: the typed config saved in a run folder's config.json (its `section`), or a bare config
    object; None without --config. Refuses --config together with --preset."""
    if args.config is None:
        if args.preset is None:
            args.preset = "smoke"
        return None
    if args.preset is not None:
        raise UsageError("give --preset or --config, not both (--config re-runs a saved config; flags still override "
                         "its fields)")
    path = args.config / "config.json" if args.config.is_dir() else args.config
    if not path.is_file():
        raise UsageError(f"--config {args.config}: no such file (a run folder's config.json, or the folder)")
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UsageError(f"--config {path}: not readable JSON ({e})") from None
    if isinstance(d, dict) and section in d:
        d = d[section]
    if isinstance(d, dict):
        d = {k: v for k, v in d.items() if k != "baseline"}  # where it was run from, not a config field
    try:
        cfg = from_dict(d)
    except (ValueError, TypeError, KeyError) as e:
        raise UsageError(f"--config {path}: not a valid {section} config: {e}") from None
    args.preset = f"from {path}"
    args.config_name = path.parent.name if path.name == "config.json" else path.stem
    return cfg


def _run_dir_default(args) -> pathlib.Path:
    return pathlib.Path("runs") / (args.preset + ("-bc" if args.bc else "") + (f"-{args.head}" if args.head else "")
                                   + (f"-seed{args.seed}" if args.seed else ""))


def _cmd_train_baseline(args) -> Work:
    import dataclasses

    _check_seed(args)
    _check_workers(args)
    _at_least(args, 1, "rounds", "epochs", "demos", "batch_size")
    _at_least(args, 0, "episodes_per_round", "eval_episodes", "shift")
    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite contradict each other: --resume continues the run in --out, "
                         "--overwrite deletes it")
    from mjx_visuomotor import presets
    from mjx_visuomotor.learn import train

    saved = _config_file(args, "train", train.config_from_dict)
    overrides = {k: getattr(args, k) for k in ("seed", "rounds", "epochs", "demos", "episodes_per_round",
                                               "eval_episodes", "batch_size", "lr_schedule", "shift")
                 if getattr(args, k) is not None}
    if args.workers != "auto":
        overrides["render_workers"] = args.workers
    if args.bc:
        overrides["beta"] = train.ConstantBeta(1.0)
    if args.head is not None:
        base = (saved or presets.get(args.preset)).policy
        overrides["policy"] = dataclasses.replace(
            base, encoder=dataclasses.replace(base.encoder, head=args.head),
            encoder_overrides=tuple((n, dataclasses.replace(c, head=args.head)) for n, c in base.encoder_overrides))
    try:
        cfg = presets.get(args.preset, **overrides) if saved is None else dataclasses.replace(saved, **overrides)
    except ValueError as e:
        raise UsageError(f"--preset {args.preset} with {overrides}: {e}") from None
    out = args.out or (_run_dir_default(args) if saved is None else pathlib.Path("runs") / f"{args.config_name}-rerun")
    args.out = out
    try:
        layout = train.prepare_run_folder(cfg, out, resume=args.resume, overwrite=args.overwrite)
    except train.RunFolderError as e:
        msg = str(e).replace("pass resume", "pass --resume").replace("or overwrite", "or --overwrite")
        raise UsageError(msg) from None
    except OSError as e:
        raise CommandError(f"cannot create the run folder {out}: {e.strerror or e}") from None
    if args.resume:
        _note_xla_flags(layout.config, "train-baseline", resume=True)
    args.interrupt_hint = f"; finished rounds are kept in {out}: continue with the same command and --resume"

    def work() -> int:
        print(f"mjxv train-baseline: preset {args.preset}{' (plain BC: beta 1)' if args.bc else ''}, seed {cfg.seed}, "
              f"{cfg.rounds} rounds x {cfg.epochs} epochs, batch {cfg.batch_size}, {cfg.total_episodes} expert-"
              f"labelled episodes -> {layout.root}", file=sys.stderr)
        summary = train.train(cfg, layout.root, resume=True, progress=not args.no_progress,
                              log=lambda m: print(m, file=sys.stderr))
        print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=2))
        return 0

    return work


def _checkpoint_path(path: pathlib.Path) -> pathlib.Path:
    """A round checkpoint, or a run folder (-> its newest round checkpoint)."""
    from mjx_visuomotor.learn import checkpoint

    if not path.exists():
        raise FileNotFoundError(f"--checkpoint {path}: no such checkpoint or run folder")
    for folder in (path / "checkpoints", path):
        last = checkpoint.latest(folder)
        if last is not None and not (path / "state").is_dir():
            return last
    return path


# What the package set before it turned YNNPACK off (runs from then did not record their XLA_FLAGS).
_XLA_FLAGS_BEFORE_RECORDING = "--xla_cpu_use_fusion_emitters=false"


def _note_xla_flags(config_path: pathlib.Path, command: str = "evaluate", resume: bool = False) -> None:
    """Say so when this process's XLA_FLAGS differ from those the run was made with: other kernels round floats
    differently, and closed loop amplifies that (a few episodes in 100 can flip). evaluate would then not reproduce
    the figures training measured; a resumed run would mix two roundings and not end as an uninterrupted one."""
    try:
        machine = json.loads(config_path.read_text()).get("machine") or {}
    except (OSError, ValueError):
        return
    then = machine.get("xla_flags", _XLA_FLAGS_BEFORE_RECORDING)
    now = os.environ.get("XLA_FLAGS", "")
    if then.split() != now.split():
        guessed = "" if "xla_flags" in machine else " (the package default then)"
        what = ("the work resumed now will round floats differently from the work already done, so the run will "
                "not end as an uninterrupted one would" if resume else
                "floats round differently and a few closed-loop episodes may differ from the figures training "
                "measured")
        print(f"note: {config_path.parent} was started with XLA_FLAGS={then!r}{guessed}, this process has {now!r}: "
              f"{what}. To {'continue' if resume else 'reproduce'} it under the same flags: MJXV_KEEP_XLA_FLAGS=1 "
              f"XLA_FLAGS='{then}' mjxv {command} ...{' --resume' if resume else ''}", file=sys.stderr)


def _cmd_evaluate(args) -> Work:
    _check_workers(args)
    _at_least(args, 0, "episodes")
    if args.seed is not None:
        _check_seed(args)
    if args.tolerance <= 0:
        raise UsageError(f"--tolerance must be > 0 m, got {args.tolerance}")
    if args.heldout is not None and not args.heldout.is_file():
        raise FileNotFoundError(f"--heldout {args.heldout}: no such dataset")
    if args.camera and len(args.camera) > 1:
        raise UsageError("evaluate takes one external camera: give --camera once")
    if args.checkpoint is None:
        raise UsageError("give --checkpoint RUN|CHECKPOINT (or --config with an earlier evaluate --out report)")
    _report_out(args)
    ckpt = _checkpoint_path(args.checkpoint)
    from mjx_visuomotor.learn import checkpoint

    meta = checkpoint.read_meta(ckpt)  # CheckpointError (a ValueError) -> exit 1, naming the path
    from mjx_visuomotor import cameras
    from mjx_visuomotor.learn import train

    tcfg = train.config_from_dict(meta["train"]) if "train" in meta else None
    if args.camera or args.cameras_file:
        args.cameras, args.n_cameras = None, None
        cams = _external_cameras(args)
        if len(cams) != 1:
            raise UsageError(f"--cameras-file {args.cameras_file}: holds {len(cams)} external cameras; evaluate takes one")
        camera = cams[0]
    else:
        camera = tcfg.camera if tcfg is not None else cameras.BASELINE
    if args.heldout is not None:
        _dataset_input(args.heldout, "")
    run_root = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else None
    heldout = args.heldout or (train.RunLayout(run_root).heldout if run_root is not None else None)
    seed = args.seed if args.seed is not None else (train.eval_seed(tcfg) if tcfg is not None else 0)
    if run_root is not None:
        _note_xla_flags(train.RunLayout(run_root).config)

    def work() -> int:
        import tempfile

        from mjx_visuomotor import collect, data
        from mjx_visuomotor.learn import evaluate
        from mjx_visuomotor.sim import objects

        params, pcfg, meta = checkpoint.load_policy(ckpt)
        size = int(meta.get("image_size", 84))
        env_cfg = tcfg.env if tcfg is not None else None
        with tempfile.TemporaryDirectory(prefix="mjxv-evaluate-") as tmp:
            src = heldout if heldout is not None and heldout.is_file() else None
            if src is not None and not data.find_cameras(src, camera):
                print(f"re-rendering {src} from the requested camera for the action-accuracy metric", file=sys.stderr)
                src = collect.rerender(src, pathlib.Path(tmp) / "heldout.hdf5", [camera], image_size=size,
                                       render_workers=args.workers, progress=not args.no_progress)["path"]
            elif src is None:
                print("no held-out dataset: collecting 10 expert episodes at the camera", file=sys.stderr)
                hseed = (tcfg.seed if tcfg is not None else 0) + train.HELDOUT_SEED_OFFSET
                kw = {} if env_cfg is None else {"env_cfg": env_cfg}
                collect.collect(pathlib.Path(tmp) / "heldout.hdf5", objects.sample_object_configs(hseed, 10),
                                [camera], cfg=collect.CollectConfig(image_size=size, seed=hseed,
                                                                    render_workers=args.workers),
                                progress=not args.no_progress, **kw)
                src = pathlib.Path(tmp) / "heldout.hdf5"
            oc = objects.sample_object_configs(seed, args.episodes) if args.episodes else None
            env = None
            if oc is not None and env_cfg is not None:
                from mjx_visuomotor.sim import env as envm

                env = envm.make_env(env_cfg)
            try:
                # the run's rollout batch: the renderer's tile layout follows it, and llvmpipe's edge pixels
                # with it, so this reproduces the closed-loop figure training measured on the same configs
                result = evaluate.evaluate(params, pcfg, heldout=src, camera_config=camera, object_configs=oc,
                                           tolerance=args.tolerance, seed=seed, image_size=size, env=env,
                                           rollout_batch_size=tcfg.rollout_batch if tcfg is not None else 50,
                                           render_workers=args.workers, progress=not args.no_progress)
            finally:
                if env is not None and hasattr(env, "close"):
                    env.close()
        acc, cl = result["action_accuracy"], result["closed_loop"]
        if src != heldout:  # the temporary file is gone: name where its episodes came from
            acc["paths"] = [f"{heldout} re-rendered at the camera" if heldout is not None and heldout.is_file()
                            else "10 expert episodes collected at the camera"]
        full = {"checkpoint": str(ckpt), "round": meta.get("round"), "camera": camera.to_dict(), "seed": seed,
                **result}
        _write_report(args, full)
        if args.json:
            print(json.dumps(full, indent=2, default=str))
            return 0
        print(f"checkpoint        {ckpt} (round {meta.get('round')})")
        print(f"camera            az {camera.azimuth:g} el {camera.elevation:g} dist {camera.distance:g} "
              f"fovy {camera.fovy:g}")
        lo, hi = acc["accuracy_ci"]
        print(f"action accuracy   {acc['accuracy']:.3f} [{lo:.3f}, {hi:.3f}]  ({acc['correct']}/{acc['n']} held-out "
              f"steps: xyz within {100 * args.tolerance:g} cm {acc['xyz_within_rate']:.3f}, gripper "
              f"{acc['gripper_agreement']:.3f})")
        if cl is not None:
            lo, hi = cl["success_ci"]
            print(f"closed-loop       {cl['success_rate']:.3f} [{lo:.3f}, {hi:.3f}]  ({cl['successes']}/"
                  f"{cl['episodes']} episodes, seed {seed}; lifted {cl['lifted_rate']:.2f})")
            op = cl["on_policy"]
            lo, hi = op["accuracy_ci"]
            print(f"on-policy acc.    {op['accuracy']:.3f} [{lo:.3f}, {hi:.3f}]  ({op['correct']}/{op['n']} steps the "
                  f"policy visited, scored against the expert's labels there)")
        return 0

    return work


def _cmd_meta_train(args) -> Work:
    _check_seed(args)
    _check_workers(args)
    _at_least(args, 1, "meta_steps", "meta_batch", "support", "query", "eval_every", "episodes")
    _at_least(args, 0, "inner_steps")
    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite contradict each other: --resume continues the run in --out, "
                         "--overwrite deletes it")
    if args.protocol == "sampled" and args.heldout_camera is not None:
        raise UsageError("--heldout-camera applies to --protocol leave_one_out (the canonical cameras); the sampled "
                         "protocol meta-tests on unseen sampled cameras")
    import dataclasses

    from mjx_visuomotor import cameras
    from mjx_visuomotor.learn import meta_train

    if args.heldout_camera is not None and not 1 <= args.heldout_camera < len(cameras.CANONICAL):
        raise UsageError(f"--heldout-camera {args.heldout_camera}: must be a canonical camera index 1 to "
                         f"{len(cameras.CANONICAL) - 1} (0 is the baseline camera)")
    saved = _config_file(args, "meta_train", meta_train.config_from_dict)
    base = meta_train.PRESETS[args.preset] if saved is None else saved
    mfields = {k: getattr(args, k) for k in ("inner_steps", "inner_lr", "meta_steps", "meta_batch", "support", "query",
                                             "eval_every", "outer_lr", "action_weight") if getattr(args, k) is not None}
    for flag in ("first_order", "learn_inner_lr", "remat", "normalize"):
        if getattr(args, flag):
            mfields[flag] = True
    overrides = {k: getattr(args, k) for k in ("protocol", "seed") if getattr(args, k) is not None}
    if saved is None:
        overrides = {"protocol": args.protocol or "leave_one_out", "seed": args.seed or 0}
    for k in ("heldout_camera", "episodes"):
        if getattr(args, k) is not None:
            overrides[k] = getattr(args, k)
    if args.workers != "auto":
        overrides["render_workers"] = args.workers
    try:
        cfg = dataclasses.replace(base, meta=dataclasses.replace(base.meta, **mfields), **overrides)
    except ValueError as e:
        raise UsageError(f"--preset {args.preset} with {mfields or ''} {overrides}: {e}") from None
    if not args.baseline.exists():
        raise FileNotFoundError(f"--baseline {args.baseline}: no such run folder or checkpoint")
    meta_train.baseline_checkpoint(args.baseline)  # CheckpointError (exit 1) before any work
    out = args.out or (pathlib.Path("runs") / f"{args.config_name}-rerun" if saved is not None else None) \
        or pathlib.Path("runs") / (f"meta-{args.preset}" + (f"-cam{cfg.heldout_camera}"
                                              if cfg.protocol == "leave_one_out" and args.heldout_camera else "")
                                              + ("-sampled" if cfg.protocol == "sampled" else "")
                                              + (f"-seed{args.seed}" if args.seed else ""))
    args.out = out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (args.resume or args.overwrite):
        raise UsageError(f"run folder {out} exists and is not empty: pass --resume to continue it or --overwrite to "
                         f"start again")
    if args.resume:
        _note_xla_flags(out / "config.json", "meta-train", resume=True)  # says nothing without a config.json
    args.interrupt_hint = f"; checkpoints are kept in {out}: continue with the same command and --resume"

    def work() -> int:
        print(f"mjxv meta-train: preset {args.preset}, protocol {cfg.protocol}, baseline {args.baseline}, "
              f"{cfg.meta.meta_steps} meta-steps x {cfg.meta.meta_batch} tasks, K={cfg.meta.inner_steps} "
              f"({'first' if cfg.meta.first_order else 'second'} order) -> {out}", file=sys.stderr)
        from mjx_visuomotor.learn import train as trainm

        try:
            summary = meta_train.meta_train(cfg, args.baseline, out, resume=args.resume, overwrite=args.overwrite,
                                            progress=not args.no_progress, log=lambda m: print(m, file=sys.stderr))
        except trainm.RunFolderError as e:
            raise UsageError(str(e).replace("pass resume", "pass --resume").replace("or overwrite", "or --overwrite"))
        print(json.dumps({k: v for k, v in summary.items() if k not in ("history", "cameras")}, indent=2))
        return 0

    return work


def _cmd_reproduce(args) -> Work:
    _check_workers(args)
    if args.resume is not None and args.overwrite:
        raise UsageError("--resume and --overwrite contradict each other: --resume continues the study in its run "
                         "folder, --overwrite deletes it")
    if isinstance(args.resume, pathlib.Path):
        if args.out is not None and args.out != args.resume:
            raise UsageError(f"--resume {args.resume} and --out {args.out} name different run folders")
        args.out = args.resume
    import dataclasses

    from mjx_visuomotor.study import reproduce

    overrides = {}
    for k in ("heldout_cameras", "episodes", "seeds"):
        if getattr(args, k) is not None:
            overrides[k] = getattr(args, k)
    if args.arms is not None:
        overrides["arms"] = tuple(a.strip() for a in args.arms.split(","))
    if args.resume is not None and args.config is None and args.preset is None and args.out is not None \
            and (args.out / "config.json").is_file():
        args.config = args.out / "config.json"  # --resume RUN alone continues RUN's own config
    saved = _config_file(args, "reproduce", reproduce.config_from_dict)
    try:
        cfg = reproduce.preset(args.preset, **overrides) if saved is None else dataclasses.replace(saved, **overrides)
        if args.eval_episodes is not None:
            cfg = dataclasses.replace(cfg, adapt=dataclasses.replace(cfg.adapt, eval_episodes=args.eval_episodes))
        if args.workers != "auto":
            cfg = dataclasses.replace(
                cfg, train=dataclasses.replace(cfg.train, render_workers=args.workers),
                meta=dataclasses.replace(cfg.meta, render_workers=args.workers),
                adapt=dataclasses.replace(cfg.adapt, render_workers=args.workers))
    except ValueError as e:
        flags = {k.replace("_", "-"): v for k, v in overrides.items()}
        raise UsageError(f"--preset {args.preset}{f' with {flags}' if flags else ''}: {e}") from None
    out = args.out or pathlib.Path("runs") / (f"reproduce-{args.preset}" if saved is None else
                                              f"{args.config_name}-rerun")
    args.out = out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and args.resume is None and not args.overwrite:
        raise UsageError(f"run folder {out} exists and is not empty: pass --resume to continue it or --overwrite to "
                         f"start again")
    if args.baseline is not None:
        if not args.baseline.is_dir():
            raise FileNotFoundError(f"--baseline {args.baseline}: no such train-baseline run folder")
        reproduce.check_baseline(cfg, args.baseline)  # ValueError (exit 1) before any work
    if args.resume is not None:
        _note_xla_flags(out / "config.json", "reproduce", resume=True)  # says nothing without a config.json
    args.interrupt_hint = f"; finished cells are kept in {out}: continue with mjxv reproduce --resume {out}"

    def work() -> int:
        print(f"mjxv reproduce: preset {args.preset}, held-out cameras {list(cfg.heldout_cameras)}, N in "
              f"{list(cfg.episodes)}, {cfg.seeds} seed(s), arms {list(cfg.arms)} -> {out}", file=sys.stderr)
        from mjx_visuomotor.learn import train as trainm

        try:
            result = reproduce.reproduce(cfg, out, baseline=args.baseline, resume=args.resume is not None,
                                         overwrite=args.overwrite, progress=not args.no_progress,
                                         log=lambda m: print(m, file=sys.stderr))
        except trainm.RunFolderError as e:
            raise UsageError(str(e).replace("pass resume", "pass --resume").replace("or overwrite", "or --overwrite"))
        print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=2))
        return 0

    return work


def _cmd_adapt(args) -> Work:
    _check_workers(args)
    _at_least(args, 0, "episodes", "steps", "eval_episodes")
    _at_least(args, 1, "batch_size")
    _check_seed(args)
    if args.camera is None:
        raise UsageError("give --camera INDEX|AZ,EL,DIST,FOVY: the moved external camera (or --config of an earlier "
                         "run)")
    if (args.meta is None) == (args.baseline is None):
        raise UsageError("give exactly one of --meta RUN (a meta-train run; every arm) or --baseline RUN (a "
                         "train-baseline run; arms finetune and none)")
    if args.arm == "maml" and args.meta is None:
        raise UsageError("--arm maml starts from a meta-learned encoder: give --meta RUN (from mjxv meta-train)")
    if args.arm != "none" and args.episodes < 1:
        raise UsageError(f"--arm {args.arm} adapts from new episodes: --episodes must be >= 1 (0 only with --arm none)")
    if args.lr <= 0:
        raise UsageError(f"--lr must be > 0, got {args.lr}")
    from mjx_visuomotor import cameras

    if isinstance(args.camera, int):
        if not 0 <= args.camera < len(cameras.CANONICAL):
            raise UsageError(f"--camera {args.camera}: a canonical camera index is 0 to {len(cameras.CANONICAL) - 1}; "
                             f"or give az,el,dist,fovy")
        camera = cameras.CANONICAL[args.camera]
    else:
        camera = _camera_config(args.camera)
    from mjx_visuomotor.learn import adapt, meta_train

    source = args.meta if args.meta is not None else args.baseline
    if not source.exists():
        raise FileNotFoundError(f"{'--meta' if args.meta is not None else '--baseline'} {source}: no such folder")
    tag = f"cam{args.camera}" if isinstance(args.camera, int) else args.camera.raw.replace(",", "_")
    out = args.out or pathlib.Path("runs") / f"adapt-{args.arm}-{tag}-n{args.episodes}"
    args.out = out
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise UsageError(f"--out {out} exists; pass --overwrite to replace it")

    def work() -> int:
        init, loss = None, {}
        if args.meta is not None:
            m = meta_train.load_meta(args.meta)
            base, init = m["baseline"], m["meta_params"]["theta"]
            loss = {"normalize": m["config"].meta.normalize, "action_weight": m["config"].meta.action_weight}
            tested = [m["meta"]["cameras"][i] for i in m["meta"].get("train_cameras", [])]
            if any(cameras.CameraConfig.from_dict(c) == camera for c in tested) and args.arm == "maml":
                print(f"note: this camera was one of the meta-training cameras of {args.meta}: not a held-out test",
                      file=sys.stderr)
        else:
            base = meta_train.load_baseline(args.baseline)
        cfg = adapt.AdaptConfig(episodes=args.episodes, steps=args.steps, lr=args.lr, batch_size=args.batch_size,
                                eval_episodes=args.eval_episodes, seed=args.seed, render_workers=args.workers, **loss)
        if out.exists() and args.overwrite:
            import shutil

            shutil.rmtree(out)
        r = adapt.adapt(base, camera, cfg, arm=args.arm, init=init, out_dir=out, progress=not args.no_progress,
                        log=lambda s: print(s, file=sys.stderr))
        from mjx_visuomotor.data import atomic

        atomic.write_text(out / "config.json", json.dumps({"adapt": _invocation(args)["args"]}, indent=2) + "\n")
        r["config_file"] = str(out / "config.json")
        if args.json:
            print(json.dumps(r, indent=2, default=str))
            return 0
        b = r["baseline_camera"]
        print(f"arm               {r['arm']} ({r['episodes']} new episodes, {r['steps']} steps)")
        print(f"camera            az {camera.azimuth:g} el {camera.elevation:g} dist {camera.distance:g} "
              f"fovy {camera.fovy:g}")
        print(f"adaptation time   {r['adaptation_s']:.1f} s (rendering {r.get('data_s', 0):.1f} s, "
              f"targets {r.get('targets_s', 0):.1f} s, steps {r.get('fit_s', 0):.1f} s)")
        if r["action_accuracy"] is not None:
            lo, hi = r["action_accuracy_ci95"]
            bl = f"   baseline camera {b['action_accuracy']:.3f}" if b.get("action_accuracy") is not None else ""
            print(f"action accuracy   {r['action_accuracy']:.3f} [{lo:.3f}, {hi:.3f}]{bl}")
        if r["closed_loop_success"] is not None:
            lo, hi = r["closed_loop_ci95"]
            bl = (f"   baseline camera {b['closed_loop_success']:.3f}"
                  if b.get("closed_loop_success") is not None else "")
            print(f"closed-loop       {r['closed_loop_success']:.3f} [{lo:.3f}, {hi:.3f}] "
                  f"({r['closed_loop_episodes']} episodes){bl}")
        if r.get("on_policy_accuracy") is not None:
            lo, hi = r["on_policy_ci95"]
            bl = (f"   baseline camera {b['on_policy_accuracy']:.3f}"
                  if b.get("on_policy_accuracy") is not None else "")
            print(f"on-policy acc.    {r['on_policy_accuracy']:.3f} [{lo:.3f}, {hi:.3f}] (learner vs expert label at "
                  f"the states it reached){bl}")
        print(f"adapted policy    {r['checkpoint']}")
        return 0

    return work


# ---------------------------------------------------------------------------------------------------------
# Parser
# ---------------------------------------------------------------------------------------------------------
class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the examples' line breaks and appends each option's default (unless its help names it)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, argparse.SUPPRESS) or action.nargs == 0:
            return text
        return text + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse with a "did you mean" on an invalid choice (subcommand, preset, arm, ...)."""

    def error(self, message: str):
        import difflib
        import re

        m = re.search(r"invalid choice: '?([^'\s]+)'? \(choose from (.*)\)", message)
        if m:
            choices = [c.strip(" '\"") for c in m.group(2).split(",")]
            close = difflib.get_close_matches(m.group(1), choices, n=1, cutoff=0.5)
            if close:
                message += f"; did you mean {close[0]!r}?"
        super().error(message)


def _epilog(*examples: str) -> str:
    return "example" + ("s" if len(examples) > 1 else "") + ":\n" + "\n".join(f"  {e}" for e in examples)


# The handler of each command (its flags: `command_configs.COMMANDS`) and the examples its --help shows after
# the one in EXAMPLES.
HANDLERS: dict[str, tuple[Callable, tuple[str, ...]]] = {
    "scene": (_cmd_scene, ("mjxv scene --overwrite   # regenerate assets/pick_place_scene.xml",)),
    "expert": (_cmd_expert, ("mjxv expert --episodes 100 --seed 3 --backend mujoco",
                             ("mjxv expert --episodes 50 --seed 3 --out /tmp/expert.json   # mjxv expert --config "
                              "/tmp/expert.json re-runs it"))),
    "collect": (_cmd_collect, (
        "mjxv collect --episodes 2 --camera 50,30,0.9,50 --camera 90,30,0.9,50 --size 48 --out /tmp/two.hdf5",
        "mjxv collect --episodes 10 --seed 1 --noise 0.005 --round 1 --append --out data/demos.hdf5")),
    "rerender": (_cmd_rerender, ("mjxv rerender data/demos.hdf5 --camera 120,40,1.0,50 --out data/side.hdf5",)),
    "info": (_cmd_info, ("mjxv info data/demos.hdf5 --json",)),
    "render-grid": (_cmd_render_grid, ("mjxv render-grid --size 128 --out /tmp/grid.png",)),
    "train-baseline": (_cmd_train_baseline, (
        "mjxv train-baseline --preset cpu --seed 1",
        "mjxv train-baseline --preset cpu --bc   # plain BC on as many expert episodes",
        "mjxv train-baseline --preset cpu --resume   # continue an interrupted run")),
    "evaluate": (_cmd_evaluate, ("mjxv evaluate --checkpoint runs/cpu --camera 90,30,0.9,50 --episodes 50",
                                 "mjxv evaluate --checkpoint runs/cpu/checkpoints/round_002 --json",
                                 ("mjxv evaluate --checkpoint runs/cpu --out runs/cpu/eval.json   # re-run: "
                                  "--config runs/cpu/eval.json"))),
    "meta-train": (_cmd_meta_train, ("mjxv meta-train --baseline runs/cpu --preset cpu --heldout-camera 2",
                                     "mjxv meta-train --baseline runs/cpu --preset cpu --first-order --inner-steps 3",
                                     "mjxv meta-train --baseline runs/cpu --preset cpu --protocol sampled")),
    "adapt": (_cmd_adapt, ("mjxv adapt --meta runs/meta-cpu --camera 1 --episodes 10 --arm maml",
                           "mjxv adapt --meta runs/meta-cpu --camera 1 --episodes 10 --arm finetune",
                           "mjxv adapt --baseline runs/cpu --camera 90,30,0.9,50 --arm none --episodes 0")),
    "reproduce": (_cmd_reproduce, ("mjxv reproduce --preset cpu", "mjxv reproduce --resume runs/reproduce-cpu",
                                   ("mjxv reproduce --preset cpu --baseline runs/cpu-constant --heldout-cameras 1,2 "
                                    "--seeds 3   # a train-baseline run with the study's TrainConfig: --preset cpu "
                                    "--lr-schedule constant"))),
}
# Commands that check interrupt.check() at safe points (elsewhere Ctrl-C raises at once).
CHECKS_INTERRUPT = ("collect", "rerender", "train-baseline", "meta-train", "adapt", "evaluate", "reproduce")


def build_parser() -> argparse.ArgumentParser:
    """`mjxv` and one subparser per command, its options generated from the command's frozen config dataclass."""
    p = _Parser(
        prog="mjxv", formatter_class=_Formatter,
        description="Meta-learning for multi-view visuomotor systems on MuJoCo/MJX: scene, expert, datasets.",
        epilog="examples (one per command; `mjxv COMMAND --help` for more):\n"
               + "\n".join(f"  {e}" for e in EXAMPLES.values())
               + "\n\nexit codes: 0 done, 1 runtime failure (missing or invalid file, library error), "
                 "2 bad command line, 130 interrupted")
    p.add_argument("--version", action="version", version=f"%(prog)s {mjx_visuomotor.__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, config_class in command_configs.COMMANDS.items():
        func, examples = HANDLERS[name]
        description = command_configs.description(config_class)
        s = sub.add_parser(name, help=description, description=description,
                           epilog=_epilog(EXAMPLES[name], *examples), formatter_class=_Formatter)
        s.set_defaults(func=func, parser=s, config_class=config_class, checks_interrupt=name in CHECKS_INTERRUPT)
        command_configs.add_arguments(s, config_class)
    return p


# ---------------------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------------------
# Commands re-run from what they saved (`--config`): adapt's config.json in its output folder, expert's and
# evaluate's --out report, collect's and rerender's invocation inside the dataset (`data.ATTR_COMMANDS`),
# render-grid's inside the PNG (a text chunk, `PNG_COMMAND_KEY`). The fields are argparse dests; a flag given on
# the command line overrides the saved value (and a flag of a mutually exclusive group replaces the whole group).
RERUN_FIELDS = {name: command_configs.rerun_fields(command_configs.COMMANDS[name])
                for name in ("expert", "collect", "rerender", "render-grid", "evaluate", "adapt")}


def _invocation(args) -> dict:
    """What `--config` re-runs: {"command": name, "args": {dest: saved value}}."""
    saved = command_configs.saved(command_configs.from_namespace(args.config_class, args))
    if args.command == "adapt" and isinstance(args.camera, int):
        saved["camera"] = str(args.camera)
    return {"command": args.command, "args": saved}


def _saved_invocation(args, path: pathlib.Path) -> dict:
    """The saved args of `--config PATH`: a dataset's recorded invocation or an output folder's config.json."""
    if path.suffix in (".hdf5", ".h5"):
        from mjx_visuomotor import data

        try:
            commands = data.read_commands(path)
        except (OSError, ValueError) as e:  # DatasetError included
            raise UsageError(f"--config {path}: {e}") from None
        mine = [c for c in commands if c.get("command") == args.command]
        if args.command == "collect":  # the invocation that made the file, not a later --append
            mine = [c for c in mine if not c["args"].get("append")]
        if not mine:
            raise UsageError(f"--config {path}: the file records no `mjxv {args.command}` invocation (it records "
                             f"{[c.get('command') for c in commands]}; datasets written before mjxv recorded its "
                             f"invocations have none)")
        if args.command == "collect":
            return {k: v for k, v in mine[0]["args"].items() if k != "append"}
        return mine[-1]["args"]
    if path.suffix == ".png":
        return _png_invocation(args, path)
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise UsageError(f"--config {path}: not readable JSON ({e})") from None
    section = d.get(args.command) if isinstance(d, dict) else None
    if not isinstance(section, dict):
        have = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise UsageError(f"--config {path}: no {args.command!r} section (it holds {have}); give {_SAVED[args.command]}")
    return section


PNG_COMMAND_KEY = "mjxv_command"  # the PNG text chunk holding render-grid's invocation
_SAVED = {"collect": "a dataset it wrote", "rerender": "a dataset it wrote", "render-grid": "a PNG it wrote",
          "expert": "the report its --out wrote", "evaluate": "the report its --out wrote",
          "adapt": "the config.json of its --out"}


def _png_invocation(args, path: pathlib.Path) -> dict:
    """The args of the invocation recorded in a PNG that `mjxv render-grid` wrote."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            text = getattr(im, "text", {}).get(PNG_COMMAND_KEY)
    except (OSError, SyntaxError, ValueError) as e:
        raise UsageError(f"--config {path}: not a readable PNG ({e})") from None
    if text is None:
        raise UsageError(f"--config {path}: the PNG records no `mjxv {args.command}` invocation (PNGs written before "
                         f"mjxv recorded its invocations have none)")
    try:
        d = json.loads(text)
    except ValueError as e:
        raise UsageError(f"--config {path}: its {PNG_COMMAND_KEY} text is not JSON ({e})") from None
    if not isinstance(d, dict) or d.get("command") != args.command or not isinstance(d.get("args"), dict):
        raise UsageError(f"--config {path}: its {PNG_COMMAND_KEY} text is not an `mjxv {args.command}` invocation")
    return d["args"]


def _rerun_config(args, argv) -> dict:
    """Parser defaults from `--config FILE` (see RERUN_FIELDS), validated; the groups of flags given on the
    command line are left out, so that those flags replace the saved choice."""
    fields = RERUN_FIELDS[args.command]
    path = args.config / "config.json" if args.config.is_dir() else args.config
    if not path.is_file():
        raise UsageError(f"--config {args.config}: no such file (for mjxv {args.command}: {_SAVED[args.command]})")
    section = _saved_invocation(args, path)
    unknown = sorted(set(section) - set(fields))
    if unknown:
        raise UsageError(f"--config {path}: unknown field(s) {unknown} for mjxv {args.command}; the fields are "
                         f"{list(fields)}")
    actions = {a.dest: a for a in args.parser._actions}
    out = {}
    for k, v in section.items():
        a = actions[k]
        if a.nargs == 0:  # a switch
            if not isinstance(v, bool):
                raise UsageError(f"--config {path}: {k}={json.dumps(v)} must be true or false")
        elif isinstance(v, list) and isinstance(a, argparse._AppendAction):
            if not all(isinstance(x, str) for x in v):
                raise UsageError(f"--config {path}: {k}={json.dumps(v)} must be a list of strings")
            try:
                v = [a.type(x) if a.type else x for x in v]  # argparse converts string defaults only
            except (argparse.ArgumentTypeError, ValueError, UsageError) as e:
                raise UsageError(f"--config {path}: {k}: {e}") from None
        elif v is not None and (isinstance(v, bool) or not isinstance(v, (int, float, str))):
            raise UsageError(f"--config {path}: {k}={json.dumps(v)} must be a number or a string")
        if a.choices is not None and v is not None and not isinstance(v, list) and v not in a.choices:
            raise UsageError(f"--config {path}: {k}={v!r} must be one of {list(a.choices)}")
        out[k] = v  # argparse converts a string default through the flag's type, as if typed on the command line
    given = {a.split("=")[0] for a in (sys.argv[1:] if argv is None else [str(x) for x in argv]) if a.startswith("--")}
    for group in args.parser._mutually_exclusive_groups:
        if any(set(a.option_strings) & given for a in group._group_actions):
            for a in group._group_actions:
                out.pop(a.dest, None)
    return out


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in RERUN_FIELDS and args.config is not None:
        try:  # the file's values become the defaults, so flags on the command line still win
            args.parser.set_defaults(**_rerun_config(args, argv))
        except UsageError as e:
            args.parser.print_usage(sys.stderr)
            print(f"mjxv {args.command}: error: {e}", file=sys.stderr)
            return 2
        args = parser.parse_args(argv)
    name = f"mjxv {args.command}"
    out = getattr(args, "out", None)
    existed = out is not None and out.exists()
    from mjx_visuomotor import interrupt

    try:
        try:
            work = args.func(args)
        except UsageError as e:
            args.parser.print_usage(sys.stderr)
            print(f"{name}: error: {e}", file=sys.stderr)
            return 2
        # collect and rerender check interrupt.check() at safe points; elsewhere Ctrl-C raises at once
        with interrupt.interruptible() if args.checks_interrupt else contextlib.nullcontext():
            try:
                return work()
            except Exception:
                if interrupt.requested():  # e.g. a render worker that got the terminal's SIGINT too
                    raise KeyboardInterrupt from None
                raise
    except KeyboardInterrupt:
        left = "" if out is None else f"; {out} {'left unchanged' if existed else 'not written'}"
        left = getattr(args, "interrupt_hint", left)
        print(f"\n{name}: interrupted{left}", file=sys.stderr)
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C during shutdown: no traceback from atexit
        return 130
    except BrokenPipeError:  # e.g. `mjxv info FILE | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except (CommandError, OSError, ValueError, RuntimeError, FloatingPointError) as e:  # DatasetError: a ValueError
        print(f"{name}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
