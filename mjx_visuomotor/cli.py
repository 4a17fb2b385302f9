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
from typing import NamedTuple

import mjx_visuomotor
from mjx_visuomotor.data.schema import (
    external_index,  # naming only: imports numpy, no JAX or h5py
)

SEED_MAX = 2**32 - 1  # seeds are uint32 (jax.random.PRNGKey, `seeding`)
CAMERA_SETS = ("canonical", "baseline", "sampled")
DEFAULT_N_SAMPLED = 6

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
PRESET_NAMES = ("smoke", "cpu", "paper")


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


def _workers(text: str) -> int | str:
    """argparse type of --workers: 'auto' or an int (range checked in `_check_workers`)."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1 or 'auto', got {text!r}") from None


def _check_workers(args) -> None:
    if args.workers != "auto" and args.workers < 1:
        raise UsageError(f"--workers must be >= 1 or 'auto', got {args.workers}")


class _CameraArg(NamedTuple):
    """A parsed `--camera az,el,dist,fovy`, with the text as typed for error messages."""

    raw: str
    values: tuple[float, ...]  # azimuth (deg), elevation (deg), distance (m), fovy (deg)


def _camera_arg(text: str) -> _CameraArg:
    """argparse type of --camera: 4 comma-separated numbers (validated as a CameraConfig later)."""
    try:
        values = tuple(float(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(
            f"expected az,el,dist,fovy (4 numbers: azimuth deg, elevation deg, distance m, fovy deg), got {text!r}")
    return _CameraArg(text, values)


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
        print(json.dumps({"backend": env.backend, "episodes": len(oc), "success_rate": s["success_rate"],
                          "lifted_rate": s["lifted_rate"], "seconds": round(dt, 2),
                          "control_steps": int(len(oc) * cfg.episode_length)}, indent=2))
        failed = np.flatnonzero(~res.success[:, -1])
        if len(failed):
            print(f"failed episodes: {failed.tolist()}", file=sys.stderr)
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

        print(f"wrote {render_grid.write_render_grid(args.out, size=args.size)}")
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
    _at_least(args, 0, "episodes_per_round", "eval_episodes")
    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite contradict each other: --resume continues the run in --out, "
                         "--overwrite deletes it")
    from mjx_visuomotor import presets
    from mjx_visuomotor.learn import train

    saved = _config_file(args, "train", train.config_from_dict)
    overrides = {k: getattr(args, k) for k in ("seed", "rounds", "epochs", "demos", "episodes_per_round",
                                               "eval_episodes", "batch_size") if getattr(args, k) is not None}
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
                result = evaluate.evaluate(params, pcfg, heldout=src, camera_config=camera, object_configs=oc,
                                           tolerance=args.tolerance, seed=seed, image_size=size, env=env,
                                           render_workers=args.workers, progress=not args.no_progress)
            finally:
                if env is not None and hasattr(env, "close"):
                    env.close()
        acc, cl = result["action_accuracy"], result["closed_loop"]
        if args.json:
            print(json.dumps({"checkpoint": str(ckpt), "round": meta.get("round"), "camera": camera.to_dict(),
                              **result}, indent=2, default=str))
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


def _int_list(text: str) -> tuple[int, ...]:
    """argparse type of comma-separated ints (e.g. --episodes 5,10,20)."""
    try:
        vals = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    return vals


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


def _adapt_camera(text: str):
    """argparse type of adapt --camera: a canonical index (0-5) or az,el,dist,fovy."""
    if text.strip().isdigit():
        return int(text)
    return _camera_arg(text)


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


def _add(sub, name: str, func, description: str, *examples: str) -> argparse.ArgumentParser:
    s = sub.add_parser(name, help=description, description=description, epilog=_epilog(EXAMPLES[name], *examples),
                       formatter_class=_Formatter)
    s.set_defaults(func=func, parser=s, checks_interrupt=name in ("collect", "rerender", "train-baseline", "meta-train", "adapt",
                                                                  "evaluate", "reproduce"))
    return s


def _add_preset_config(s, presets_help: str) -> None:
    """--preset NAME or --config FILE (a saved run config) of the commands that write run folders."""
    s.add_argument("--preset", choices=PRESET_NAMES, default=None, help=f"{presets_help} (default: smoke)")
    s.add_argument("--config", type=pathlib.Path, default=None, metavar="FILE",
                   help="re-run a saved config: a run folder's config.json (or the folder); flags override its "
                        "fields (default: none)")


def _add_out(s, default: pathlib.Path | None, what: str) -> None:
    if default is None:
        s.add_argument("--out", type=pathlib.Path, required=True, help=f"{what} to write (required)")
    else:
        s.add_argument("--out", type=pathlib.Path, default=default, help=f"{what} to write; its folder is created")
    s.add_argument("--overwrite", action="store_true", help="replace --out if it exists (else refused)")


def _add_object_configs(s) -> None:
    """--episodes with --canonical | --objects-file | (sampled from --seed): where the cube and target start."""
    s.add_argument("--episodes", type=int, default=None,
                   help="episodes (default: 20; with --canonical: the first N, N <= 20; with --objects-file: the first "
                        "N of the file, default all)")
    og = s.add_mutually_exclusive_group()
    og.add_argument("--canonical", action="store_true", help="use the canonical object configurations, else sample")
    og.add_argument("--objects-file", type=pathlib.Path, default=None, metavar="FILE",
                    help="object configurations to run: a JSON list of {cube_x, cube_y, cube_yaw, target_x, "
                         "target_y} (or of those 5 numbers), or a .npy (N, 5) array; each is validated (default: "
                         "none, sample them from --seed)")


def _add_cameras(s, default: str) -> None:
    g = s.add_mutually_exclusive_group()
    g.add_argument("--cameras", choices=CAMERA_SETS, default=None,
                   help=f"external camera set: canonical (6 fixed views), baseline (1), sampled (--n-cameras drawn "
                        f"from --seed) (default: {default})")
    g.add_argument("--camera", type=_camera_arg, action="append", metavar="AZ,EL,DIST,FOVY",
                   help="a custom external camera looking at the workspace centre (degrees, metres; roll 0); "
                        "repeat for several (default: none)")
    g.add_argument("--cameras-file", type=pathlib.Path, metavar="FILE",
                   help="external cameras from a JSON list of CameraConfig dicts, an object {name: dict}, or a "
                        "dataset's camera_configs (a .json file, or the .hdf5 itself) (default: none)")
    s.add_argument("--n-cameras", type=int, default=None,
                   help=f"how many cameras --cameras sampled draws (default: {DEFAULT_N_SAMPLED})")


def build_parser() -> argparse.ArgumentParser:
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
    backend = {"choices": ["auto", "mujoco", "mjx"], "default": "auto",
               "help": "physics backend: mujoco (C, threads), mjx (JAX), auto (mujoco on CPU, mjx on accelerators)"}
    seed = {"type": int, "default": 0, "help": f"random seed, 0 to {SEED_MAX}"}
    workers = {"type": _workers, "default": "auto", "help": "render processes: 1, 2, ... or auto (one per core, <= 8)"}

    s = _add(sub, "scene", _cmd_scene, "Write the generated scene as MJCF (with its meshes) for inspection.",
             "mjxv scene --overwrite   # regenerate assets/pick_place_scene.xml")
    _add_out(s, pathlib.Path("assets/pick_place_scene.xml"), "MJCF file")

    s = _add(sub, "expert", _cmd_expert, "Run the scripted expert closed loop and report its success rate.",
             "mjxv expert --episodes 100 --seed 3 --backend mujoco")
    _add_object_configs(s)
    s.add_argument("--backend", **backend)
    s.add_argument("--seed", **seed)

    s = _add(sub, "collect", _cmd_collect,
             "Record expert demonstrations (images + full simulator states) to an HDF5 dataset.",
             "mjxv collect --episodes 2 --camera 50,30,0.9,50 --camera 90,30,0.9,50 --size 48 --out /tmp/two.hdf5",
             "mjxv collect --episodes 10 --seed 1 --noise 0.005 --round 1 --append --out data/demos.hdf5")
    _add_out(s, pathlib.Path("data/demos.hdf5"), "dataset")
    s.add_argument("--append", action="store_true",
                   help="add the episodes to the existing --out (crash-safe; same cameras and --size; sampled "
                        "object configurations continue --seed's sequence after the file's episodes)")
    _add_object_configs(s)
    _add_cameras(s, "canonical")
    s.add_argument("--size", type=int, default=84, help="image height = width, px")
    s.add_argument("--noise", type=float, default=0.0, help="std of the executed-action noise, m (labels stay clean)")
    s.add_argument("--backend", **backend)
    s.add_argument("--workers", **workers)
    s.add_argument("--round", type=int, default=0, help="DAgger round recorded with the episodes")
    s.add_argument("--seed", **seed)
    s.add_argument("--config", type=pathlib.Path, default=None, metavar="DATASET",
                   help="collect again what DATASET was collected with (its recorded invocation; not its appends); "
                        "flags given here override those values (default: none)")

    s = _add(sub, "rerender", _cmd_rerender,
             "Re-render a dataset's stored states from new external cameras (no re-simulation).",
             "mjxv rerender data/demos.hdf5 --camera 120,40,1.0,50 --out data/side.hdf5")
    s.add_argument("src", type=pathlib.Path, nargs="?", default=None,
                   help="dataset to re-render (required unless --config gives it)")
    _add_out(s, None, "dataset")
    _add_cameras(s, "sampled")
    s.add_argument("--size", type=int, default=None, help="image height = width, px (default: the source's)")
    s.add_argument("--workers", **workers)
    s.add_argument("--seed", **seed)
    s.add_argument("--config", type=pathlib.Path, default=None, metavar="DATASET",
                   help="re-render as DATASET (an earlier rerender's output) was: its source and cameras; flags "
                        "given here override them (default: none)")

    s = _add(sub, "info", _cmd_info, "Summarise a dataset: episodes, success, rounds, cameras, backend, size.",
             "mjxv info data/demos.hdf5 --json")
    s.add_argument("file", type=pathlib.Path, help="dataset to summarise")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")

    s = _add(sub, "render-grid", _cmd_render_grid,
             "PNG of the 6 canonical external views and the hand view of one expert state (the README picture).",
             "mjxv render-grid --size 128 --out /tmp/grid.png")
    _add_out(s, pathlib.Path("assets/render_grid.png"), "PNG")
    s.add_argument("--size", type=int, default=256, help="tile height = width, px")

    s = _add(sub, "train-baseline", _cmd_train_baseline,
             "Train the baseline policy: expert demos, BC, DAgger rounds, both metrics per round, into a run folder.",
             "mjxv train-baseline --preset cpu --seed 1",
             "mjxv train-baseline --preset cpu --bc   # plain BC on as many expert episodes",
             "mjxv train-baseline --preset cpu --resume   # continue an interrupted run")
    _add_preset_config(s, "smoke (CI-sized, ~30 s), cpu (ResNet-18 topology at width 16, <= 30 min on 2 cores), "
                          "paper (width 64, 6 x 15 epochs, batch 250; for a GPU)")
    s.add_argument("--out", type=pathlib.Path, default=None,
                   help="run folder (default: runs/PRESET[-bc][-HEAD][-seedN])")
    s.add_argument("--resume", action="store_true", help="continue the run in --out after its last finished round")
    s.add_argument("--overwrite", action="store_true", help="delete --out and start again")
    s.add_argument("--bc", action="store_true",
                   help="plain behaviour cloning: every round adds expert demonstrations (beta 1) instead of "
                        "learner rollouts (the DAgger comparison at the same number of expert-labelled episodes)")
    s.add_argument("--seed", type=int, default=None,
                   help=f"random seed, 0 to {SEED_MAX}: data, init, batches (default: 0, or the --config's)")
    s.add_argument("--head", choices=("avgpool", "spatial_softmax"), default=None,
                   help="encoder feature head for both cameras: avgpool (the paper's) or spatial_softmax "
                        "(default: the preset's)")
    for flag, what in (("rounds", "training rounds, round 0 (BC) included"), ("epochs", "epochs per round"),
                       ("demos", "expert episodes of round 0"), ("episodes-per-round", "rollouts per DAgger round"),
                       ("eval-episodes", "closed-loop episodes after each round (0: skip)"),
                       ("batch-size", "minibatch size")):
        s.add_argument(f"--{flag}", type=int, default=None, help=f"{what} (default: the preset's)")
    s.add_argument("--workers", **workers)
    s.add_argument("--no-progress", action="store_true", help="no progress bars")

    s = _add(sub, "evaluate", _cmd_evaluate,
             "Both metrics of a checkpoint at a camera: action accuracy on held-out steps, closed-loop success.",
             "mjxv evaluate --checkpoint runs/cpu --camera 90,30,0.9,50 --episodes 50",
             "mjxv evaluate --checkpoint runs/cpu/checkpoints/round_002 --json")
    s.add_argument("--checkpoint", type=pathlib.Path, required=True,
                   help="a round checkpoint folder, or a run folder (its newest round)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--camera", type=_camera_arg, action="append", metavar="AZ,EL,DIST,FOVY",
                   help="the external camera (default: the one the checkpoint was trained at)")
    g.add_argument("--cameras-file", type=pathlib.Path, metavar="FILE",
                   help="the external camera from a JSON file or dataset holding exactly one (default: none)")
    s.add_argument("--heldout", type=pathlib.Path, default=None,
                   help="held-out dataset for action accuracy (default: the run's data/heldout.hdf5, re-rendered "
                        "from --camera when it holds another view)")
    s.add_argument("--episodes", type=int, default=100, help="closed-loop episodes (0: skip)")
    s.add_argument("--seed", type=int, default=None,
                   help="seed of the closed-loop object configurations (default: the run's evaluation seed)")
    s.add_argument("--tolerance", type=float, default=0.02, help="action accuracy: xyz tolerance, m")
    s.add_argument("--workers", **workers)
    s.add_argument("--json", action="store_true", help="print everything as JSON")
    s.add_argument("--no-progress", action="store_true", help="no progress bars")

    s = _add(sub, "meta-train", _cmd_meta_train,
             "Meta-learn the external encoder's initialisation across camera configurations (perception-only "
             "MAML; the policy stays frozen).",
             "mjxv meta-train --baseline runs/cpu --preset cpu --heldout-camera 2",
             "mjxv meta-train --baseline runs/cpu --preset cpu --first-order --inner-steps 3",
             "mjxv meta-train --baseline runs/cpu --preset cpu --protocol sampled")
    s.add_argument("--baseline", type=pathlib.Path, required=True,
                   help="a train-baseline run folder (its newest checkpoint) or a round checkpoint")
    _add_preset_config(s, "smoke (CI-sized), cpu (2 cores, the cpu baseline), paper (K=5, for a GPU)")
    s.add_argument("--out", type=pathlib.Path, default=None,
                   help="run folder (default: runs/meta-PRESET[-camK][-sampled][-seedN])")
    s.add_argument("--resume", action="store_true", help="continue the run in --out after its last checkpoint")
    s.add_argument("--overwrite", action="store_true", help="delete --out and start again")
    s.add_argument("--protocol", choices=("leave_one_out", "sampled"), default=None,
                   help="leave_one_out: the 6 canonical cameras, one held out; sampled: random cameras, meta-test "
                        "on unseen ones (default: leave_one_out, or the --config's)")
    s.add_argument("--heldout-camera", type=int, default=None,
                   help="leave_one_out: canonical camera index held out for meta-test, 1-5 (default: 1)")
    s.add_argument("--episodes", type=int, default=None,
                   help="baseline trajectories, i.e. object configurations (default: the preset's; 20 = the "
                        "paper's canonical set)")
    for flag, kind, what in (("inner-steps", int, "K, inner SGD steps"), ("inner-lr", float, "inner learning rate"),
                             ("meta-steps", int, "meta-gradient steps"), ("meta-batch", int, "tasks per meta-step"),
                             ("support", int, "support states per task"), ("query", int, "query states per task"),
                             ("eval-every", int, "meta-steps between evaluations and checkpoints"),
                             ("outer-lr", float, "outer Adam learning rate"),
                             ("action-weight", float, "weight of the action-consistency term")):
        s.add_argument(f"--{flag}", type=kind, default=None, help=f"{what} (default: the preset's)")
    s.add_argument("--first-order", action="store_true", help="first-order MAML (no second derivatives)")
    s.add_argument("--learn-inner-lr", action="store_true",
                   help="meta-learn per-layer, per-step inner learning rates (Meta-SGD / MAML++)")
    s.add_argument("--remat", action="store_true", help="jax.checkpoint each inner step (less memory, more time)")
    s.add_argument("--normalize", action="store_true",
                   help="divide feature errors by the baseline features' per-dimension std")
    s.add_argument("--seed", type=int, default=None,
                   help=f"random seed, 0 to {SEED_MAX}: tasks, sampled cameras (default: 0, or the --config's)")
    s.add_argument("--workers", **workers)
    s.add_argument("--no-progress", action="store_true", help="no progress bars")

    s = _add(sub, "adapt", _cmd_adapt,
             "Adapt the external encoder to a moved camera from N new episodes; print the adaptation time and both "
             "metrics there, next to the baseline camera's; save the adapted policy.",
             "mjxv adapt --meta runs/meta-cpu --camera 1 --episodes 10 --arm maml",
             "mjxv adapt --meta runs/meta-cpu --camera 1 --episodes 10 --arm finetune",
             "mjxv adapt --baseline runs/cpu --camera 90,30,0.9,50 --arm none --episodes 0")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--meta", type=pathlib.Path, default=None, help="a meta-train run folder, for any arm (default: none)")
    g.add_argument("--baseline", type=pathlib.Path, default=None,
                   help="a train-baseline run folder, for arms finetune and none without meta-training (default: none)")
    s.add_argument("--camera", type=_adapt_camera, default=None, metavar="INDEX|AZ,EL,DIST,FOVY",
                   help="the moved external camera: a canonical index 0-5 or azimuth,elevation,distance,fovy "
                        "(default: none; required unless --config gives it)")
    s.add_argument("--episodes", type=int, default=10, help="new episodes rendered at the camera")
    s.add_argument("--arm", choices=("maml", "finetune", "none"), default="maml",
                   help="maml: start from the meta-learned encoder; finetune: from the baseline encoder; none: no "
                        "adaptation (the floor)")
    s.add_argument("--steps", type=int, default=200, help="adaptation steps (clipped Adam)")
    s.add_argument("--lr", type=float, default=1e-3, help="adaptation learning rate")
    s.add_argument("--batch-size", type=int, default=64, help="adaptation minibatch")
    s.add_argument("--eval-episodes", type=int, default=100, help="closed-loop episodes at the camera (0: skip)")
    s.add_argument("--seed", type=int, default=0, help=f"seed of the new episodes and minibatches, 0 to {SEED_MAX}")
    s.add_argument("--out", type=pathlib.Path, default=None,
                   help="output folder (default: runs/adapt-ARM-CAMERA-nN): data, adapted checkpoint, summary.json")
    s.add_argument("--overwrite", action="store_true", help="replace --out")
    s.add_argument("--workers", **workers)
    s.add_argument("--json", action="store_true", help="print everything as JSON")
    s.add_argument("--no-progress", action="store_true", help="no progress bars")
    s.add_argument("--config", type=pathlib.Path, default=None, metavar="FILE",
                   help="re-run a saved adaptation: the config.json of an earlier --out (or the folder); flags given "
                        "here override its values (default: none)")

    s = _add(sub, "reproduce", _cmd_reproduce,
             "The paper's study end to end: baseline, meta-training, then the scratch / fine-tune / MAML arms at "
             "held-out cameras over an episode grid and seeds; results CSV, Figure 2 and report.md in one run "
             "folder.",
             "mjxv reproduce --preset cpu",
             "mjxv reproduce --resume runs/reproduce-cpu",
             "mjxv reproduce --preset cpu --baseline runs/cpu --heldout-cameras 1,2 --seeds 3")
    _add_preset_config(s, "smoke (toy sizes, minutes), cpu (2 cores, hours), paper (the paper's settings, a GPU)")
    s.add_argument("--out", type=pathlib.Path, default=None, help="run folder (default: runs/reproduce-PRESET)")
    s.add_argument("--resume", type=pathlib.Path, nargs="?", const=True, default=None, metavar="RUN",
                   help="continue the study in RUN (or in --out): finished cells are kept, the rest run (default: start "
                        "a new study)")
    s.add_argument("--overwrite", action="store_true", help="delete the run folder and start again")
    s.add_argument("--baseline", type=pathlib.Path, default=None,
                   help="use this finished train-baseline run (same TrainConfig as the preset's) instead of training "
                        "one (default: train it in RUN/baseline)")
    s.add_argument("--heldout-cameras", type=_int_list, default=None, metavar="K[,K...]",
                   help="canonical camera indices 1-5 to adapt to (default: the preset's)")
    s.add_argument("--episodes", type=_int_list, default=None, metavar="N[,N...]",
                   help="the grid of new episodes N (default: the preset's)")
    s.add_argument("--seeds", type=int, default=None, help="seeds per cell (default: the preset's)")
    s.add_argument("--arms", default=None, metavar="ARM[,ARM...]",
                   help="a subset of scratch,finetune,maml (default: all three)")
    s.add_argument("--eval-episodes", type=int, default=None,
                   help="closed-loop episodes per cell (default: the preset's)")
    s.add_argument("--workers", **workers)
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


# ---------------------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------------------
# Commands re-run from what they saved (`--config`): adapt's config.json in its output folder, collect's and
# rerender's invocation inside the dataset (`data.ATTR_COMMANDS`). The fields are argparse dests; a flag given on
# the command line overrides the saved value (and a flag of a mutually exclusive group replaces the whole group).
RERUN_FIELDS = {
    "adapt": ("meta", "baseline", "camera", "episodes", "arm", "steps", "lr", "batch_size", "eval_episodes", "seed",
              "workers"),
    "collect": ("episodes", "canonical", "objects_file", "cameras", "camera", "cameras_file", "n_cameras", "size",
                "noise", "backend", "workers", "round", "seed"),
    "rerender": ("src", "cameras", "camera", "cameras_file", "n_cameras", "size", "workers", "seed"),
}


def _saved_value(v):
    """An argparse value as JSON that argparse turns back into the same value (strings go through the type)."""
    if isinstance(v, pathlib.Path):
        return str(v.absolute())
    if isinstance(v, _CameraArg):
        return v.raw
    if isinstance(v, (list, tuple)):
        return [_saved_value(x) for x in v]
    return v


def _invocation(args) -> dict:
    """What `--config` re-runs: {"command": name, "args": {dest: saved value}}."""
    fields = RERUN_FIELDS[args.command]
    saved = {k: _saved_value(getattr(args, k)) for k in fields}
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
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise UsageError(f"--config {path}: not readable JSON ({e})") from None
    section = d.get(args.command) if isinstance(d, dict) else None
    if not isinstance(section, dict):
        have = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise UsageError(f"--config {path}: no {args.command!r} section (it holds {have}); give the config.json "
                         f"that `mjxv {args.command}` wrote")
    return section


def _rerun_config(args, argv) -> dict:
    """Parser defaults from `--config FILE` (see RERUN_FIELDS), validated; the groups of flags given on the
    command line are left out, so that those flags replace the saved choice."""
    fields = RERUN_FIELDS[args.command]
    path = args.config / "config.json" if args.config.is_dir() else args.config
    if not path.is_file():
        what = "a dataset it wrote" if args.command in ("collect", "rerender") else "the config.json of its --out"
        raise UsageError(f"--config {args.config}: no such file (for mjxv {args.command}: {what})")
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
