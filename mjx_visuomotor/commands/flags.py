"""The flags of every `mjxv` command: one frozen dataclass per command (`CollectFlags`, ...), its fields the flags.

`add_arguments(parser, Flags)` generates the command's argparse options from the dataclass: a field's annotation
gives the flag's type (`bool` a switch, `X | None` an optional X, `tuple[X, ...]` a repeatable flag), its metadata
(`flag(...)`) the help, choices, metavar, mutually exclusive group and range (`lo`, `hi`, `above`). Constructing
a Flags object checks every range and every combination of flags (`check`), raising `FlagError` naming the flag,
so the command line refuses any bad value in well under a second: this module imports nothing heavy (no JAX, no
h5py). `from_namespace` turns parsed arguments into the frozen flags; `rerun_fields` names the fields that
`--config` re-runs (those that change the result, not --out, --overwrite or how it is printed), and
`rerun_defaults` reads them back from what a command saved. The application layer (`app.commands`) turns the
flags into the library's own configs (TrainConfig, MetaTrainConfig, StudyConfig, ...).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import re
import shlex
import types
import typing
from collections.abc import Callable
from typing import Any, NamedTuple

from mjx_visuomotor import cameras, presets, seeding
from mjx_visuomotor.sim import tasks
from mjx_visuomotor.app.study.arms import ARMS, RANDOMIZED_ARMS

SEED_MAX = seeding.SEED_MAX  # collection seeds are uint32
RUN_SEED_MAX = seeding.STAGE_SEED_MAX  # a run's seed leaves room for its stage seeds (`seeding.Stage`)
CAMERA_SETS = ("canonical", "baseline", "sampled")
DEFAULT_N_SAMPLED = 6
BACKENDS = ("auto", "mujoco", "mjx")
N_CANONICAL_OBJECTS = 20  # `objects.N_CANONICAL`
EXPORT_FORMATS = ("lerobot",)
REPO_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")  # `data.export.REPO_ID_RE`

Path = pathlib.Path


# ---------------------------------------------------------------------------------------------------------
# Value types that argparse calls on the text of a flag
# ---------------------------------------------------------------------------------------------------------
class CameraArg(NamedTuple):
    """A parsed `--camera az,el,dist,fovy`, with the text as typed (saved for --config) and the validated config."""

    raw: str
    values: tuple[float, ...]  # azimuth (deg), elevation (deg), distance (m), fovy (deg)
    config: cameras.CameraConfig


def camera_arg(text: str) -> CameraArg:
    """argparse type of --camera: 4 comma-separated numbers, a valid camera looking at the workspace centre."""
    try:
        values = tuple(float(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(
            f"expected az,el,dist,fovy (4 numbers: azimuth deg, elevation deg, distance m, fovy deg), got {text!r}")
    az, el, dist, fovy = values
    try:
        config = cameras.CameraConfig(target=cameras.WORKSPACE_CENTER, azimuth=az, elevation=el, distance=dist,
                                      fovy=fovy, roll=0.0)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text}: {e}") from None
    return CameraArg(text, values, config)


def adapt_camera(text: str) -> int | CameraArg:
    """argparse type of adapt --camera: a canonical index (0-5) or az,el,dist,fovy."""
    if text.strip().isdigit():
        k = int(text)
        if not 0 <= k < len(cameras.CANONICAL):
            raise argparse.ArgumentTypeError(f"{text}: a canonical camera index is 0 to {len(cameras.CANONICAL) - 1}; "
                                             f"or give az,el,dist,fovy")
        return k
    return camera_arg(text)


def view_control(text: str) -> str:
    """A --control value, CAMERA:MODE (`observation.ViewControl.parse`), checked here and kept as its text."""
    from mjx_visuomotor import observation

    try:
        control = observation.ViewControl.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return f"{control.camera}:{control.mode}"


def workers(text: str) -> int | str:
    """argparse type of --workers: 'auto' or an int (range checked by the command)."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1 or 'auto', got {text!r}") from None


def int_list(text: str) -> tuple[int, ...]:
    """argparse type of comma-separated ints (e.g. --episodes 5,10,20)."""
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


# ---------------------------------------------------------------------------------------------------------
# Field metadata and the generator
# ---------------------------------------------------------------------------------------------------------
FLAG = "mjxv_flag"


@dataclasses.dataclass(frozen=True)
class Flag:
    """How one config field appears on the command line (see `flag`)."""

    help: str
    parse: Callable | None = None  # argparse type; default: from the annotation (int, float, Path; str: none)
    choices: tuple | None = None
    metavar: str | None = None
    group: str | None = None  # fields with the same group name are mutually exclusive
    positional: bool = False
    nargs: str | None = None
    const: Any = None
    append: bool | None = None  # a repeatable flag; default: when the annotation is `tuple[X, ...]`
    rerun: bool = True  # part of what `--config` re-runs
    lo: float | None = None  # the smallest value allowed (inclusive)
    hi: float | None = None  # the largest value allowed (inclusive)
    above: float | None = None  # values must be > this (exclusive)


class FlagError(ValueError):
    """A flag's value, or a combination of flags, is refused before any work (the command line's exit 2)."""


class NoDisplay(FlagError):
    """`mjxv view` on a machine without a display: exit 2 with one line (no usage: the flags were fine)."""


def flag_name(field: str) -> str:
    return "--" + field.replace("_", "-")


def check_ranges(flags) -> None:
    """Every field's `lo` / `hi` / `above` (None values are unset flags: not checked)."""
    for f in dataclasses.fields(flags):
        spec: Flag = f.metadata[FLAG]
        v = getattr(flags, f.name)
        if v is None or isinstance(v, (bool, str)) or not isinstance(v, (int, float)):
            continue
        if not math.isfinite(v):
            raise FlagError(f"{flag_name(f.name)} must be a finite number, got {v}")
        if spec.lo is not None and v < spec.lo or spec.hi is not None and v > spec.hi:
            hi = "" if spec.hi is None else f" and <= {_bound(spec.hi)}"
            raise FlagError(f"{flag_name(f.name)} must be >= {_bound(spec.lo)}{hi}, got {v}" if spec.lo is not None
                            else f"{flag_name(f.name)} must be <= {_bound(spec.hi)}, got {v}")
        if spec.above is not None and not v > spec.above:
            raise FlagError(f"{flag_name(f.name)} must be > {_bound(spec.above)}, got {v}")


def _bound(x: float) -> str:
    """A range limit as typed: integers in full (4294967295), other numbers as %g (0.1)."""
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def flag(default: Any = dataclasses.MISSING, help: str = "", **kw) -> Any:
    """A config field that is also a flag; no default: a required flag."""
    return dataclasses.field(default=default, metadata={FLAG: Flag(help=help, **kw)})


def _value_type(annotation) -> tuple[type, bool]:
    """(the element type, repeatable?) of a field annotation: `X | None` -> X; `tuple[X, ...]` -> X, True."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        annotation = args[0] if len(args) == 1 else object
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is tuple and len(args) == 2 and args[1] is Ellipsis:
        return args[0], True
    return annotation, False


def add_arguments(parser: argparse.ArgumentParser, config_class: type) -> None:
    """The argparse options of `config_class`'s fields, in field order; dests are the field names."""
    hints = typing.get_type_hints(config_class)
    groups: dict[str, argparse._MutuallyExclusiveGroup] = {}
    for f in dataclasses.fields(config_class):
        spec: Flag = f.metadata[FLAG]
        kind, repeatable = _value_type(hints[f.name])
        required = f.default is dataclasses.MISSING
        kw: dict[str, Any] = {"help": spec.help}
        if kind is bool:
            kw.update(action="store_true")
        else:
            parse = spec.parse or (kind if kind in (int, float, pathlib.Path) else None)
            kw.update(type=parse, default=None if required else f.default)
            if spec.append if spec.append is not None else repeatable:
                kw["action"] = "append"
            for key in ("choices", "metavar", "nargs", "const"):
                if getattr(spec, key) is not None:
                    kw[key] = getattr(spec, key)
            if kw["type"] is None:
                del kw["type"]
        if spec.positional:
            parser.add_argument(f.name, **kw)
            continue
        if required:
            kw["required"] = True
            kw.pop("default", None)
        target = parser
        if spec.group is not None:
            target = groups.get(spec.group) or groups.setdefault(spec.group, parser.add_mutually_exclusive_group())
        target.add_argument(flag_name(f.name), **kw)


def from_namespace(config_class: type, namespace: argparse.Namespace):
    """The frozen config of parsed arguments (repeated flags as tuples)."""
    values = {}
    for f in dataclasses.fields(config_class):
        v = getattr(namespace, f.name)
        values[f.name] = tuple(v) if isinstance(v, list) else v
    return config_class(**values)


def rerun_fields(config_class: type) -> tuple[str, ...]:
    """The fields `--config` saves and re-runs."""
    return tuple(f.name for f in dataclasses.fields(config_class) if f.metadata[FLAG].rerun)


def saved_value(v):
    """A parsed value as JSON that argparse turns back into the same value (strings go through the type)."""
    if isinstance(v, pathlib.Path):
        return str(v.absolute())
    if isinstance(v, CameraArg):
        return v.raw
    if isinstance(v, (list, tuple)):
        return [saved_value(x) for x in v]
    return v


def saved(config) -> dict:
    """`config`'s re-run fields as JSON values: what `--config` reads back."""
    return {k: saved_value(getattr(config, k)) for k in rerun_fields(type(config))}


def command_line(name: str, args: dict) -> str:
    """The `mjxv NAME ...` line of a saved invocation (`saved`, or a dataset's recorded one): the flags whose
    values differ from the defaults, shell-quoted; parsing it gives those values back."""
    parts = ["mjxv", name]
    for f in dataclasses.fields(COMMANDS[name]):
        if f.name not in args:
            continue
        spec, value = f.metadata[FLAG], args[f.name]
        default = None if f.default is dataclasses.MISSING else saved_value(f.default)
        if value == default or value is None:
            continue
        if spec.positional:
            parts.append(str(value))
            continue
        opt = flag_name(f.name)
        if isinstance(value, bool):
            parts += [opt] if value else []
        elif isinstance(value, list) and spec.append is not False:
            for v in value:
                parts += [opt, str(v)]
        elif isinstance(value, list):
            parts += [opt, ",".join(map(str, value))]
        else:
            parts += [opt, str(value)]
    return shlex.join(parts)


# ---------------------------------------------------------------------------------------------------------
# Fields shared by several commands
# ---------------------------------------------------------------------------------------------------------
SEED_HELP = f"random seed, 0 to {SEED_MAX}"
BACKEND_HELP = "physics backend: mujoco (C, threads), mjx (JAX), auto (mujoco on CPU, mjx on accelerators)"
WORKERS_HELP = "render processes: 1, 2, ... or auto (one per core, <= 8)"


def _out(default, what: str):
    if default is None:
        return flag(help=f"{what} to write (required)", rerun=False)
    return flag(default, f"{what} to write; its folder is created", rerun=False)


def _overwrite():
    return flag(False, "replace --out if it exists (else refused)", rerun=False)


def _workers():
    return flag("auto", WORKERS_HELP, parse=workers)


def _no_progress(what: str = "no progress bars"):
    return flag(False, what, rerun=False)


def _json():
    return flag(False, "print everything as JSON", rerun=False)


def _seed(default=0, help: str = SEED_HELP, hi: int = SEED_MAX):
    return flag(default, help, lo=0, hi=hi)


def _episodes_of_objects():
    return flag(None, "episodes (default: 20; with --canonical: the first N, N <= 20; with --objects-file: the first N "
                      "of the file, default all)", lo=1)


def _canonical():
    return flag(False, "use the canonical object configurations, else sample", group="objects")


def _objects_file():
    return flag(None, "object configurations to run: a JSON list of {cube_x, cube_y, cube_yaw, target_x, target_y} "
                      "(or of those 5 numbers), or a .npy (N, 5) array; each is validated (default: none, sample "
                      "them from --seed)", metavar="FILE", group="objects")


def _task():
    return flag(None, "the task: " + "; ".join(f"{t.name}, {t.summary}" for t in tasks.TASKS.values())
                + " (default: the preset's)", choices=tuple(tasks.TASKS))


def _cameras(default: str):
    return flag(None, f"external camera set: canonical (6 fixed views), baseline (1), sampled (--n-cameras drawn from "
                      f"--seed) (default: {default})", choices=CAMERA_SETS, group="cameras")


def _camera():
    return flag(None, "a custom external camera looking at the workspace centre (degrees, metres; roll 0); repeat for "
                      "several; a negative azimuth works as written, --camera -2,38,0.765,55 (default: none)",
                parse=camera_arg, metavar="AZ,EL,DIST,FOVY", group="cameras")


def _cameras_file():
    return flag(None, "external cameras from a JSON list of CameraConfig dicts, an object {name: dict}, or a "
                      "dataset's camera_configs (a .json file, or the .hdf5 itself) (default: none)", metavar="FILE",
                group="cameras")


def _n_cameras():
    return flag(None, f"how many cameras --cameras sampled draws (default: {DEFAULT_N_SAMPLED})", lo=1, hi=1000)


def _size(default, help: str):
    return flag(default, help, lo=32, hi=512)


def _rerun(metavar: str, what: str):
    return flag(None, what, metavar=metavar, rerun=False)


def _preset(presets_help: str):
    return flag(None, f"{presets_help} (default: smoke)", choices=presets.names(), rerun=False)


def _run_config():
    return flag(None, "re-run a saved config: a run folder's config.json (or the folder); flags override its fields "
                      "(default: none)", metavar="FILE", rerun=False)


def _flags(cls):
    """A command's flags: a frozen keyword-only dataclass whose construction checks every range and the class's
    own `check()` (combinations of flags), raising FlagError."""
    own = cls.__dict__.get("check")

    def __post_init__(self):
        check_ranges(self)
        if getattr(self, "workers", "auto") != "auto" and self.workers < 1:
            raise FlagError(f"--workers must be >= 1 or 'auto', got {self.workers}")
        if own is not None:
            own(self)

    cls.__post_init__ = __post_init__  # before the dataclass is made: its __init__ then calls it
    return dataclasses.dataclass(frozen=True, kw_only=True)(cls)


def camera_set(f, default: str) -> str | None:
    """The --cameras set a command uses: the flag, else `default` unless --camera or --cameras-file is given."""
    return f.cameras or (None if f.camera or f.cameras_file else default)


def _camera_choice(f, default: str) -> None:
    """--n-cameras only goes with --cameras sampled (`default`: the command's camera set when none is given)."""
    chosen = camera_set(f, default)
    if f.n_cameras is not None and chosen != "sampled":
        given = f"--cameras {chosen}" if chosen else "--camera" if f.camera else "--cameras-file"
        raise FlagError(f"--n-cameras applies only to --cameras sampled, not to {given}")


def _report_out(f) -> None:
    """expert's and evaluate's optional --out report."""
    if f.out is None and f.overwrite:
        raise FlagError("--overwrite applies to --out, which is not given")
    if f.out is not None and f.out.suffix != ".json":
        raise FlagError(f"--out {f.out}: the report is JSON; give a .json path")


def _resume_or_overwrite(f) -> None:
    if f.resume and f.overwrite:
        raise FlagError("--resume and --overwrite contradict each other: --resume continues the run in its folder, "
                        "--overwrite deletes it")


def _preset_or_config(f) -> None:
    if f.preset is not None and f.config is not None:
        raise FlagError("give --preset or --config, not both (--config re-runs a saved config; flags still override "
                        "its fields)")


# ---------------------------------------------------------------------------------------------------------
# One flags class per command
# ---------------------------------------------------------------------------------------------------------
@_flags
class SceneFlags:
    """Write the generated scene as MJCF (with its meshes) for inspection."""

    out: Path = _out(Path("assets/pick_place_scene.xml"), "MJCF file")
    overwrite: bool = _overwrite()


@_flags
class ExpertFlags:
    """Run the scripted expert closed loop and report its success rate."""

    episodes: int | None = _episodes_of_objects()
    canonical: bool = _canonical()
    objects_file: Path | None = _objects_file()
    backend: str = flag("auto", BACKEND_HELP, choices=BACKENDS)
    seed: int = _seed()
    out: Path | None = flag(None, "also write the report as JSON, with this config (re-run it with --config FILE) "
                                  "(default: print only)", metavar="FILE", rerun=False)
    overwrite: bool = _overwrite()
    config: Path | None = _rerun("FILE", "run the expert as an earlier --out report was: its episodes, objects, "
                                         "backend and seed; flags given here override them (default: none)")

    def check(self):
        _report_out(self)
        if self.canonical and self.episodes is not None and self.episodes > N_CANONICAL_OBJECTS:
            raise FlagError(f"--episodes with --canonical takes the first N of the {N_CANONICAL_OBJECTS} canonical "
                            f"object configurations, so N <= {N_CANONICAL_OBJECTS}; got {self.episodes}")


@_flags
class CollectFlags:
    """Record expert demonstrations (images + full simulator states) to an HDF5 dataset."""

    out: Path = _out(Path("data/demos.hdf5"), "dataset")
    overwrite: bool = _overwrite()
    append: bool = flag(False, "add the episodes to the existing --out (crash-safe; same cameras and --size; sampled "
                               "object configurations continue --seed's sequence after the file's episodes)",
                        rerun=False)
    episodes: int | None = _episodes_of_objects()
    canonical: bool = _canonical()
    objects_file: Path | None = _objects_file()
    cameras: str | None = _cameras("canonical")
    camera: tuple[CameraArg, ...] | None = _camera()
    cameras_file: Path | None = _cameras_file()
    n_cameras: int | None = _n_cameras()
    size: int = _size(84, "image height = width, px, 32 to 512")
    noise: float = flag(0.0, "std of the executed-action noise, m, 0 to 0.1 (labels stay clean)", lo=0.0, hi=0.1)
    backend: str = flag("auto", BACKEND_HELP, choices=BACKENDS)
    task: str = flag(tasks.LEGACY, "the task the scene is built for: " + "; ".join(
        f"{t.name}, {t.summary}" for t in tasks.TASKS.values()) + f" (default: {tasks.LEGACY}, the scene of every "
        "dataset recorded before tasks)", choices=tuple(tasks.TASKS))
    workers: int | str = _workers()
    round: int = flag(0, "DAgger round recorded with the episodes", lo=0)
    seed: int = _seed()
    config: Path | None = _rerun("DATASET", "collect again what DATASET was collected with (its recorded invocation; "
                                            "not its appends); flags given here override those values (default: none)")

    def check(self):
        _camera_choice(self, "canonical")
        if self.append and self.overwrite:
            raise FlagError(f"--append and --overwrite contradict each other: --append adds episodes to {self.out}, "
                            f"--overwrite replaces it")
        if self.canonical and self.episodes is not None and self.episodes > N_CANONICAL_OBJECTS:
            raise FlagError(f"--episodes with --canonical takes the first N of the {N_CANONICAL_OBJECTS} canonical "
                            f"object configurations, so N <= {N_CANONICAL_OBJECTS}; got {self.episodes}")


@_flags
class RerenderFlags:
    """Re-render a dataset's stored states from new external cameras (no re-simulation)."""

    src: Path | None = flag(None, "dataset to re-render (required unless --config gives it)", positional=True, nargs="?")
    out: Path = _out(None, "dataset")
    overwrite: bool = _overwrite()
    cameras: str | None = _cameras("sampled")
    camera: tuple[CameraArg, ...] | None = _camera()
    cameras_file: Path | None = _cameras_file()
    n_cameras: int | None = _n_cameras()
    size: int | None = _size(None, "image height = width, px, 32 to 512 (default: the source's)")
    workers: int | str = _workers()
    seed: int = _seed()
    config: Path | None = _rerun("DATASET", "re-render as DATASET (an earlier rerender's output) was: its source and "
                                            "cameras; flags given here override them (default: none)")

    def check(self):
        if self.src is None:
            raise FlagError("give the dataset to re-render (SRC), or --config with a dataset an earlier rerender wrote")
        _camera_choice(self, "sampled")


@_flags
class InfoFlags:
    """Summarise a dataset: episodes, success, rounds, cameras, backend, size, the commands that wrote it."""

    file: Path = flag(help="dataset to summarise", positional=True)
    json: bool = flag(False, "print the summary as JSON", rerun=False)


@_flags
class ExportFlags:
    """Export a dataset to another library's format: --format lerobot writes a LeRobot dataset (parquet + MP4 videos)
    with LeRobot's own writer; it needs the lerobot extra (uv run --extra lerobot mjxv export ...)."""

    src: Path = flag(help="dataset to export", positional=True)
    format: str = flag(help="what to write: lerobot (a LeRobot dataset folder: hand and external cameras as videos, "
                            "ee position + gripper opening as observation.state, the 4-D expert action; lerobot 0.4)",
                       choices=EXPORT_FORMATS)
    out: Path = flag(help="folder to write the exported dataset to (required); its parent folder is created",
                     metavar="DIR", rerun=False)
    overwrite: bool = flag(False, "replace --out if it is an earlier export (else refused)", rerun=False)
    repo_id: str | None = flag(None, "the dataset's LeRobot repo id, NAMESPACE/NAME: what LeRobotDataset(repo_id, "
                                     "root=DIR) loads it by (default: local/<DIR's name>)", metavar="NAMESPACE/NAME")

    def check(self):
        if self.out.suffix in (".hdf5", ".h5"):
            raise FlagError(f"--out {self.out}: the export is a folder, not an HDF5 file; give a folder path")
        if self.repo_id is not None and not REPO_ID_RE.match(self.repo_id):
            raise FlagError(f"--repo-id {self.repo_id!r} must be NAMESPACE/NAME (letters, digits, '.', '_', '-')")
        if self.repo_id is None and not REPO_ID_RE.match(self.default_repo_id):
            raise FlagError(f"--out {self.out}: its name makes no repo id ({self.default_repo_id!r}); give --repo-id "
                            f"NAMESPACE/NAME")

    @property
    def default_repo_id(self) -> str:
        return f"local/{self.out.name}"


@_flags
class RenderGridFlags:
    """PNG of the 6 canonical external views and the hand view of one expert state (the README picture)."""

    out: Path = _out(Path("assets/render_grid.png"), "PNG")
    overwrite: bool = _overwrite()
    size: int = _size(256, "tile height = width, px, 32 to 512")
    config: Path | None = _rerun("PNG", "render again as PNG (an earlier render-grid output, which records its "
                                        "invocation) was; flags given here override it (default: none)")


@_flags
class TrainBaselineFlags:
    """Train the baseline policy: expert demos, BC, DAgger rounds, both metrics per round, into a run folder."""

    preset: str | None = _preset("smoke (CI-sized, ~30 s), quick (a small ResNet, ~5 min on 2 cores, closed loop "
                                 "0.56-0.78 over seeds 0-2), cpu and unseen (ResNet-18 topology at width 16, <= 35 "
                                 "min on 2 cores), paper (width 64, 6 x 15 epochs, batch 250; for a GPU)")
    config: Path | None = _run_config()
    out: Path | None = flag(None, "run folder (default: runs/PRESET[-bc][-HEAD][-seedN])", rerun=False)
    resume: bool = flag(False, "continue the run in --out after its last finished round", rerun=False)
    overwrite: bool = flag(False, "delete --out and start again", rerun=False)
    randomize_camera: bool = flag(False, "camera randomisation: every training episode seen from its own external "
                                         "camera drawn from the sampling box around the baseline camera (held-out "
                                         "data and the closed loop stay at the baseline camera)")
    bc: bool = flag(False, "plain behaviour cloning: every round adds expert demonstrations (beta 1) instead of learner "
                           "rollouts (the DAgger comparison at the same number of expert-labelled episodes)")
    seed: int | None = _seed(None, f"random seed, 0 to {RUN_SEED_MAX}: data, init, batches (default: 0, or the "
                                   f"--config's)", RUN_SEED_MAX)
    head: str | None = flag(None, "encoder feature head for both cameras: avgpool (the paper's) or spatial_softmax "
                                  "(default: the preset's)", choices=("avgpool", "spatial_softmax"))
    task: str | None = _task()
    views: str | None = flag(None, "the cameras the policy reads: hand, external (the same recipe with one camera: the "
                                   "single-camera controls) or both (default: the preset's, both)",
                             choices=("hand", "external", "both"))
    rounds: int | None = flag(None, "training rounds, round 0 (BC) included (default: the preset's)", lo=1)
    epochs: int | None = flag(None, "epochs per round (default: the preset's)", lo=1)
    demos: int | None = flag(None, "expert episodes of round 0 (default: the preset's)", lo=1)
    episodes_per_round: int | None = flag(None, "rollouts per DAgger round (default: the preset's)", lo=0)
    eval_episodes: int | None = flag(None, "closed-loop episodes after each round (0: skip) (default: the preset's)",
                                     lo=0)
    batch_size: int | None = flag(None, "minibatch size (default: the preset's)", lo=1)
    lr_schedule: str | None = flag(None, "learning rate over the run: constant, or cosine (down to 1%% over all "
                                         "rounds' steps) (default: the preset's)", choices=("constant", "cosine"))
    shift: int | None = flag(None, "random-shift augmentation, px, 0 to 32 (0: none) (default: the preset's)", lo=0,
                             hi=32)
    workers: int | str = _workers()
    no_progress: bool = _no_progress()

    def check(self):
        _resume_or_overwrite(self)
        _preset_or_config(self)
        if self.randomize_camera and self.views == "hand":
            raise FlagError("--randomize-camera varies the external camera, but --views hand reads only the hand "
                            "camera")


@_flags
class EvaluateFlags:
    """Both metrics of a checkpoint at a camera: action accuracy on held-out steps, closed-loop success (and the
    action accuracy on the states the policy visits in those episodes)."""

    checkpoint: Path | None = flag(None, "a round checkpoint folder, or a run folder (its newest round) (default: none; "
                                         "required unless --config gives it)")
    camera: tuple[CameraArg, ...] | None = flag(None, "the external camera (default: the one the checkpoint was "
                                                      "trained at); a negative azimuth works as written",
                                                parse=camera_arg, metavar="AZ,EL,DIST,FOVY", group="camera")
    cameras_file: Path | None = flag(None, "the external camera from a JSON file or dataset holding exactly one "
                                           "(default: none)", metavar="FILE", group="camera")
    heldout: Path | None = flag(None, "held-out dataset for action accuracy (default: the run's data/heldout.hdf5, "
                                      "re-rendered from --camera when it holds another view)")
    episodes: int = flag(100, "closed-loop episodes (0: skip)", lo=0)
    seed: int | None = _seed(None, "seed of the closed-loop object configurations (default: the run's evaluation "
                                   "seed)")
    tolerance: float = flag(0.02, "action accuracy: xyz tolerance, m", above=0.0)
    control: tuple[str, ...] | None = flag(None, "also run the closed loop with one camera's images taken from another "
                                                 "episode of the batch (CAMERA:shuffled) or black (CAMERA:blank), "
                                                 "CAMERA hand or external_0: what the policy looks at; repeatable "
                                                 "(default: none)", parse=view_control, metavar="CAMERA:MODE")
    workers: int | str = _workers()
    json: bool = _json()
    no_progress: bool = _no_progress()
    out: Path | None = flag(None, "also write the result as JSON, with this config (re-run it with --config FILE) "
                                  "(default: print only)", metavar="FILE", rerun=False)
    overwrite: bool = _overwrite()
    config: Path | None = _rerun("FILE", "evaluate as an earlier --out result was: its checkpoint, camera, held-out "
                                         "data, episodes and seed; flags given here override them (default: none)")
    video: Path | None = flag(None, "also write closed-loop episodes as MP4 videos into this folder (hand and external "
                                    "views side by side, step and outcome marked) and preview.gif (default: none)",
                              metavar="DIR", rerun=False)
    video_episodes: int = flag(10, "with --video: the first N closed-loop episodes are written", lo=1, hi=1000,
                               rerun=False)

    def check(self):
        if self.checkpoint is None:
            raise FlagError("give --checkpoint RUN|CHECKPOINT (or --config with an earlier evaluate --out report)")
        if self.camera and len(self.camera) > 1:
            raise FlagError("evaluate takes one external camera: give --camera once")
        if self.control and self.episodes == 0:
            raise FlagError(f"--control {self.control[0]} runs closed loops, but --episodes is 0")
        if self.control and len(set(self.control)) != len(self.control):
            raise FlagError(f"--control {' '.join(self.control)}: a control is given twice")
        _report_out(self)
        if self.video is not None:
            if self.episodes == 0:
                raise FlagError("--video records closed-loop episodes, but --episodes is 0")
            if self.video.exists() and not self.video.is_dir():
                raise FlagError(f"--video {self.video} is a file; give a folder")
            if self.video.is_dir() and any(self.video.glob("episode_*.mp4")):
                raise FlagError(f"--video {self.video} holds episode videos already; give an empty or new folder")


@_flags
class MetaTrainFlags:
    """Meta-learn the external encoder's initialisation across camera configurations (perception-only MAML; the
    policy stays frozen)."""

    baseline: Path = flag(help="a train-baseline run folder (its newest checkpoint) or a round checkpoint")
    preset: str | None = _preset("smoke (CI-sized), quick (about a minute, the quick baseline), cpu (2 cores, the cpu "
                                 "baseline), unseen (over the camera box, K = 3, learned rates), paper (K=5, for a GPU)")
    config: Path | None = _run_config()
    out: Path | None = flag(None, "run folder (default: runs/meta-PRESET[-camK][-sampled][-seedN])", rerun=False)
    resume: bool = flag(False, "continue the run in --out after its last checkpoint (a larger --meta-steps extends "
                        "it)", rerun=False)
    overwrite: bool = flag(False, "delete --out and start again", rerun=False)
    protocol: str | None = flag(None, "leave_one_out: the 6 canonical cameras, one held out; sampled: a fixed set of "
                                      "random cameras, meta-test on unseen ones; distribution: fresh cameras from the "
                                      "sampling box every meta-step, meta-test on cameras of another seed (default: the "
                                      "preset's: distribution for unseen, leave_one_out for the rest; or the "
                                      "--config's)",
                                choices=("leave_one_out", "sampled", "distribution"))
    heldout_camera: int | None = flag(None, "leave_one_out: canonical camera index held out for meta-test, 1-5 "
                                            "(default: 1)", lo=1, hi=len(cameras.CANONICAL) - 1)
    episodes: int | None = flag(None, "baseline trajectories, i.e. object configurations, 2 to 10000 (default: the "
                                      "preset's; 20 = the paper's canonical set)", lo=2, hi=10_000)
    inner_steps: int | None = flag(None, "K, inner SGD steps, 0 to 100 (default: the preset's)", lo=0, hi=100)
    inner_lr: float | None = flag(None, "inner learning rate (default: the preset's)", above=0.0)
    meta_steps: int | None = flag(None, "meta-gradient steps (default: the preset's)", lo=1)
    meta_batch: int | None = flag(None, "tasks per meta-step (default: the preset's)", lo=1)
    support: int | None = flag(None, "support states per task (default: the preset's)", lo=1)
    query: int | None = flag(None, "query states per task (default: the preset's)", lo=1)
    eval_every: int | None = flag(None, "meta-steps between evaluations and checkpoints (default: the preset's)", lo=1)
    outer_lr: float | None = flag(None, "outer Adam learning rate (default: the preset's)", above=0.0)
    rates_lr: float | None = flag(None, "with --learn-inner-lr: the outer Adam rate of the inner rates (default: "
                                        "--outer-lr, which moves rates of 10 by about 1e-3 a meta-step)", above=0.0)
    action_weight: float | None = flag(None, "weight of the action-consistency term (default: the preset's)", lo=0.0)
    first_order: bool = flag(False, "first-order MAML (no second derivatives)")
    learn_inner_lr: bool = flag(False, "meta-learn per-layer, per-step inner learning rates (Meta-SGD / MAML++)")
    remat: bool = flag(False, "jax.checkpoint each inner step (less memory, more time)")
    normalize: bool = flag(False, "divide feature errors by the baseline features' per-dimension std")
    seed: int | None = _seed(None, f"random seed, 0 to {2**31 - 1}: tasks, sampled cameras (default: 0, or the "
                                   f"--config's)", 2**31 - 1)
    workers: int | str = _workers()
    processes: int = flag(1, "run as this many processes of one jax.distributed run on this machine, each pinned to "
                             "its share of the cores and building its share of every meta-step's tasks (the "
                             "meta-batch must divide by it); the result equals one process's to float rounding",
                          lo=1, hi=64, rerun=False)
    no_progress: bool = _no_progress()

    def check(self):
        _resume_or_overwrite(self)
        _preset_or_config(self)
        if self.rates_lr is not None and not self.learn_inner_lr and self.config is None:
            raise FlagError(f"--rates-lr {self.rates_lr:g} applies only with --learn-inner-lr (the inner rates are "
                            f"fixed otherwise)")
        if self.protocol == "sampled" and self.heldout_camera is not None:
            raise FlagError("--heldout-camera applies to --protocol leave_one_out (the canonical cameras); the sampled "
                            "protocol meta-tests on unseen sampled cameras")


@_flags
class AdaptFlags:
    """Adapt the external encoder to a moved camera from N new episodes; print the adaptation time and both metrics
    there, next to the baseline camera's; save the adapted policy."""

    meta: Path | None = flag(None, "a meta-train run folder, for any arm (default: none)", group="source")
    baseline: Path | None = flag(None, "a train-baseline run folder, for arms finetune and none without "
                                       "meta-training (default: none)", group="source")
    camera: int | CameraArg | None = flag(None, "the moved external camera: a canonical index 0-5 or "
                                                "azimuth,elevation,distance,fovy; a negative azimuth works as written "
                                                "(default: none; required unless --config gives it)",
                                          parse=adapt_camera, metavar="INDEX|AZ,EL,DIST,FOVY")
    episodes: int = flag(10, "new episodes rendered at the camera", lo=0)
    arm: str = flag("maml", "maml: start from the meta-learned encoder; finetune: from the baseline encoder; none: no "
                            "adaptation (the floor)", choices=("maml", "finetune", "none"))
    rule: str | None = flag(None, "inner: the meta run's own inner loop (its K steps and rates: MAML as it was "
                                  "meta-trained); adam: --steps clipped-Adam steps (default: inner for --arm maml, "
                                  "adam otherwise)", choices=("inner", "adam"))
    steps: int = flag(200, "adaptation steps with --rule adam (clipped Adam)", lo=0)
    lr: float = flag(1e-3, "adaptation learning rate", above=0.0)
    batch_size: int = flag(64, "adaptation minibatch", lo=1)
    eval_episodes: int = flag(100, "closed-loop episodes at the camera (0: skip)", lo=0)
    control: tuple[str, ...] | None = flag(None, "also score the adapted policy with one camera's images from another "
                                                 "episode (CAMERA:shuffled) or black (CAMERA:blank) on the same "
                                                 "episodes; repeatable (default: none)", parse=view_control,
                                           metavar="CAMERA:MODE")
    seed: int = _seed(0, f"seed of the new episodes and minibatches, 0 to {RUN_SEED_MAX}", RUN_SEED_MAX)
    out: Path | None = flag(None, "output folder (default: runs/adapt-ARM-CAMERA-nN): data, adapted checkpoint, "
                                  "summary.json", rerun=False)
    overwrite: bool = flag(False, "replace --out", rerun=False)
    workers: int | str = _workers()
    json: bool = _json()
    no_progress: bool = _no_progress()
    config: Path | None = _rerun("FILE", "re-run a saved adaptation: the config.json of an earlier --out (or the "
                                         "folder); flags given here override its values (default: none)")

    def check(self):
        if self.camera is None:
            raise FlagError("give --camera INDEX|AZ,EL,DIST,FOVY: the moved external camera (or --config of an earlier "
                            "run)")
        if (self.meta is None) == (self.baseline is None):
            raise FlagError("give exactly one of --meta RUN (a meta-train run; every arm) or --baseline RUN (a "
                            "train-baseline run; arms finetune and none)")
        if self.arm == "maml" and self.meta is None:
            raise FlagError("--arm maml starts from a meta-learned encoder: give --meta RUN (from mjxv meta-train)")
        if self.arm != "none" and self.episodes < 1:
            raise FlagError(f"--arm {self.arm} adapts from new episodes: --episodes must be >= 1 (0 only with --arm "
                            f"none)")
        if self.rule == "inner" and self.meta is None:
            raise FlagError("--rule inner runs a meta run's inner loop: give --meta RUN")


@_flags
class ReproduceFlags:
    """The paper's study end to end: baseline, meta-training, then the scratch / fine-tune / MAML arms at held-out
    cameras over an episode grid and seeds; results CSV, Figure 2 and report.md in one run folder."""

    preset: str | None = _preset("smoke (toy sizes, minutes), quick (README's main job: the headline in miniature, both "
                                 "baselines at 4 unseen cameras + 1 outside the box), unseen (the headline: every "
                                 "arm at 8 unseen cameras x 3 seeds, both baselines, hours), cpu (the paper's canonical "
                                 "protocol, 2 cores, hours), paper (the paper's settings, a "
                                 "GPU)")
    config: Path | None = _run_config()
    out: Path | None = flag(None, "run folder (default: runs/reproduce-PRESET)", rerun=False)
    resume: Path | bool | None = flag(None, "continue the study in RUN (or in --out): finished cells are kept, the "
                                            "rest run (default: start a new study)", parse=pathlib.Path, nargs="?",
                                      const=True, metavar="RUN", rerun=False)
    overwrite: bool = flag(False, "delete the run folder and start again", rerun=False)
    baseline: Path | None = flag(None, "use this finished train-baseline run (same TrainConfig as the preset's) "
                                       "instead of training one (default: train it in RUN/baseline)")
    heldout_cameras: tuple[int, ...] | None = flag(None, "canonical camera indices 1-5 to adapt to (default: the "
                                                         "preset's)", parse=int_list, metavar="K[,K...]", append=False)
    episodes: tuple[int, ...] | None = flag(None, "the grid of new episodes N (default: the preset's)", parse=int_list,
                                            metavar="N[,N...]", append=False)
    scratch_episodes: tuple[int, ...] | None = flag(None, "the scratch arm's own grid of N (default: the preset's, "
                                                          "else --episodes)", parse=int_list, metavar="N[,N...]",
                                                    append=False)
    seeds: int | None = flag(None, "seeds per cell, 1 to 100 (default: the preset's)", lo=1, hi=100)
    arms: str | None = flag(None, "a subset of scratch,finetune,maml,finetune_k (the meta run's inner loop from the "
                                  "baseline encoder),randomized_finetune,randomized_maml (from the camera-randomised "
                                  "baseline: --randomized) (default: the preset's)", metavar="ARM[,ARM...]")
    cameras: str | None = flag(None, "canonical: adapt at held-out canonical cameras, meta-training with each left out "
                                     "(the paper's protocol); sampled: adapt at unseen cameras drawn from the box "
                                     "around the baseline camera, meta-training over the box, MAML adapting with the meta "
                                     "run's own inner loop, success against 10, 50 and all adaptation steps (default: "
                                     "the preset's)",
                               choices=("canonical", "sampled"))
    test_cameras: int | None = flag(None, "--cameras sampled: unseen cameras from the box, 1 to 99 (default: the "
                                          "preset's)", lo=1, hi=99)
    outside_cameras: int | None = flag(None, "--cameras sampled: cameras just outside the box (extrapolation), 0 to "
                                             "99 (default: the preset's)", lo=0, hi=99)
    randomized: bool = flag(False, "also train the camera-randomised baseline: scored zero shot everywhere, and its "
                                   "arms randomized_finetune and (--cameras sampled) randomized_maml join the "
                                   "preset's unless --arms says which (default: the preset's)")
    maml_rule: str | None = flag(None, "how the maml arms adapt: inner (the meta run's own inner loop) or adam (the "
                                       "study's Adam fine-tuning from the meta-learned start) (default: the preset's)",
                                 choices=("inner", "adam"))
    steps_grid: tuple[int, ...] | None = flag(None, "also score the Adam arms after these step counts, each at most "
                                                    "the adaptation steps (success against adaptation steps: "
                                                    "steps.csv, steps.png) (default: none; with --cameras sampled "
                                                    "10,50 and all the adaptation steps)",
                                              parse=int_list, metavar="K[,K...]", append=False)
    steps_episodes: int | None = flag(None, "the N of --steps-grid (default: the smallest N)", lo=1)
    eval_episodes: int | None = flag(None, "closed-loop episodes per cell (default: the preset's)", lo=1)
    task: str | None = _task()
    single_camera: bool = flag(False, "also train the hand-only and the external-only baseline (the same recipe "
                                      "reading one camera) and score them zero shot at every camera (default: the "
                                      "preset's)")
    control: tuple[str, ...] | None = flag(None, "view controls scored beside every cell's closed loop, on the same "
                                                 "episodes: CAMERA:shuffled (another episode's images) or CAMERA:blank, "
                                                 "CAMERA hand or external_0; repeatable (default: the preset's)",
                                           parse=view_control, metavar="CAMERA:MODE")
    workers: int | str = _workers()
    no_progress: bool = flag(False, "no progress bar", rerun=False)
    json: bool = flag(False, "print the result as JSON instead of the table of what the study found", rerun=False)

    def check(self):
        if self.resume is not None and self.overwrite:
            raise FlagError("--resume and --overwrite contradict each other: --resume continues the study in its run "
                            "folder, --overwrite deletes it")
        if isinstance(self.resume, pathlib.Path) and self.out is not None and self.out != self.resume:
            raise FlagError(f"--resume {self.resume} and --out {self.out} name different run folders")
        _preset_or_config(self)
        n = len(cameras.CANONICAL)
        cams = self.heldout_cameras
        if cams is not None and (not cams or any(not 1 <= c < n for c in cams) or len(set(cams)) != len(cams)):
            raise FlagError(f"--heldout-cameras {','.join(map(str, cams))}: must be distinct canonical camera indices "
                            f"1 to {n - 1} (0 is the baseline camera)")
        for name in ("episodes", "scratch_episodes"):
            eps = getattr(self, name)
            if eps is not None and (not eps or any(e < 1 for e in eps) or list(eps) != sorted(set(eps))):
                raise FlagError(f"--{name.replace('_', '-')} {','.join(map(str, eps))}: must be increasing distinct "
                                f"ints >= 1 (the grid of new episodes N; N = 0 is the zero-shot stage)")
        if self.arms is not None:
            arms = [a.strip() for a in self.arms.split(",")]
            bad = [a for a in arms if a not in ARMS]
            if bad or len(set(arms)) != len(arms) or not arms:
                raise FlagError(f"--arms {self.arms}: must be distinct names from {','.join(ARMS)}"
                                + (f" ({', '.join(map(repr, bad))} is not one)" if bad else ""))


@_flags
class ViewFlags:
    """Replay an episode in MuJoCo's interactive viewer: a stored episode of a dataset, or one closed-loop episode of
    a policy (needs a display; exit 2 without one)."""

    file: Path | None = flag(None, "a dataset whose episode --episode is replayed (default: none; give it or "
                                   "--checkpoint)", positional=True, nargs="?")
    episode: int = flag(0, "the dataset's demo, or the policy's closed-loop episode (its object configuration)", lo=0)
    checkpoint: Path | None = flag(None, "roll out one closed-loop episode of this run's policy, then replay it "
                                         "(default: none)")
    camera: tuple[CameraArg, ...] | None = flag(None, "with --checkpoint: the external camera (default: the one it was "
                                                      "trained at)", parse=camera_arg, metavar="AZ,EL,DIST,FOVY")
    seed: int | None = _seed(None, "with --checkpoint: seed of the object configurations (default: the run's "
                                   "evaluation seed)")
    speed: float = flag(1.0, "playback speed, x real time", above=0.0, hi=100.0)
    loop: bool = flag(False, "replay until the window is closed")

    def check(self):
        if (self.file is None) == (self.checkpoint is None):
            raise FlagError("give a dataset FILE or --checkpoint RUN (one of them)")
        if self.file is not None and (self.camera or self.seed is not None):
            raise FlagError("--camera and --seed apply to --checkpoint; a dataset's episode is replayed as stored")
        if self.camera and len(self.camera) > 1:
            raise FlagError("view takes one external camera: give --camera once")
        from mjx_visuomotor.app.view import display_problem  # no JAX: the check stays instant

        if (problem := display_problem()) is not None:
            raise NoDisplay(problem)


# The command name -> its flags; `cli.build_parser` adds them in this order.
COMMANDS: dict[str, type] = {
    "scene": SceneFlags, "expert": ExpertFlags, "collect": CollectFlags, "rerender": RerenderFlags,
    "info": InfoFlags, "export": ExportFlags, "render-grid": RenderGridFlags, "train-baseline": TrainBaselineFlags,
    "evaluate": EvaluateFlags, "meta-train": MetaTrainFlags, "adapt": AdaptFlags, "reproduce": ReproduceFlags,
    "view": ViewFlags,
}


def description(flags_class: type) -> str:
    """The command's one-paragraph description: its flags class's docstring, joined into one line."""
    return " ".join((flags_class.__doc__ or "").split())


# ---------------------------------------------------------------------------------------------------------
# --config: re-running what a command saved
# ---------------------------------------------------------------------------------------------------------
# Commands re-run from what they saved (`--config`): adapt's config.json in its output folder, expert's and
# evaluate's --out report, collect's and rerender's invocation inside the dataset (`data.ATTR_COMMANDS`),
# render-grid's inside the PNG (a text chunk, `PNG_COMMAND_KEY`). The fields are argparse dests; a flag given on
# the command line overrides the saved value (and a flag of a mutually exclusive group replaces the whole group).
RERUN_COMMANDS = ("expert", "collect", "rerender", "render-grid", "evaluate", "adapt")
PNG_COMMAND_KEY = "mjxv_command"  # the PNG text chunk holding render-grid's invocation
_SAVED = {"collect": "a dataset it wrote", "rerender": "a dataset it wrote", "render-grid": "a PNG it wrote",
          "expert": "the report its --out wrote", "evaluate": "the report its --out wrote",
          "adapt": "the config.json of its --out"}


def invocation(command: str, flags) -> dict:
    """What `--config` re-runs: {"command": name, "args": {field: saved value}}."""
    args = saved(flags)
    if command == "adapt" and isinstance(flags.camera, int):
        args["camera"] = str(flags.camera)
    return {"command": command, "args": args}


def rerun_defaults(command: str, path: pathlib.Path, parser: argparse.ArgumentParser, argv: list[str]) -> dict:
    """Parser defaults from `--config PATH`, validated (FlagError naming the file and field); the groups of flags
    given on the command line (`argv`) are left out, so that those flags replace the saved choice."""
    fields = rerun_fields(COMMANDS[command])
    path = path / "config.json" if path.is_dir() else path
    if not path.is_file():
        raise FlagError(f"--config {path}: no such file (for mjxv {command}: {_SAVED[command]})")
    section = _saved_invocation(command, path)
    unknown = sorted(set(section) - set(fields))
    if unknown:
        raise FlagError(f"--config {path}: unknown field(s) {unknown} for mjxv {command}; the fields are "
                        f"{list(fields)}")
    actions = {a.dest: a for a in parser._actions}
    out = {k: _saved_default(path, k, v, actions[k]) for k, v in section.items()}
    given = {a.split("=")[0] for a in argv if a.startswith("--")}
    for group in parser._mutually_exclusive_groups:
        if any(set(a.option_strings) & given for a in group._group_actions):
            for a in group._group_actions:
                out.pop(a.dest, None)
    return out


def _saved_default(path: pathlib.Path, k: str, v, a: argparse.Action):
    """One saved value checked against its flag (argparse converts a string default through the flag's type, as if
    typed on the command line; lists of a repeatable flag are converted here)."""
    if a.nargs == 0:  # a switch
        if not isinstance(v, bool):
            raise FlagError(f"--config {path}: {k}={json.dumps(v)} must be true or false")
    elif isinstance(v, list) and isinstance(a, argparse._AppendAction):
        if not all(isinstance(x, str) for x in v):
            raise FlagError(f"--config {path}: {k}={json.dumps(v)} must be a list of strings")
        try:
            v = [a.type(x) if a.type else x for x in v]
        except (argparse.ArgumentTypeError, ValueError) as e:
            raise FlagError(f"--config {path}: {k}: {e}") from None
    elif v is not None and (isinstance(v, bool) or not isinstance(v, (int, float, str))):
        raise FlagError(f"--config {path}: {k}={json.dumps(v)} must be a number or a string")
    if a.choices is not None and v is not None and not isinstance(v, list) and v not in a.choices:
        raise FlagError(f"--config {path}: {k}={v!r} must be one of {list(a.choices)}")
    return v


def _saved_invocation(command: str, path: pathlib.Path) -> dict:
    """The saved args of `--config PATH`: a dataset's recorded invocation, a PNG's, or a JSON file's section."""
    if path.suffix in (".hdf5", ".h5"):
        from mjx_visuomotor import data

        try:
            commands = data.read_commands(path)
        except (OSError, ValueError) as e:  # DatasetError included
            raise FlagError(f"--config {path}: {e}") from None
        mine = [c for c in commands if c.get("command") == command]
        if command == "collect":  # the invocation that made the file, not a later --append
            mine = [c for c in mine if not c["args"].get("append")]
        if not mine:
            raise FlagError(f"--config {path}: the file records no `mjxv {command}` invocation (it records "
                            f"{[c.get('command') for c in commands]}; datasets written before mjxv recorded its "
                            f"invocations have none)")
        if command == "collect":
            return {k: v for k, v in mine[0]["args"].items() if k != "append"}
        return mine[-1]["args"]
    if path.suffix == ".png":
        return _png_invocation(command, path)
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise FlagError(f"--config {path}: not readable JSON ({e})") from None
    section = d.get(command) if isinstance(d, dict) else None
    if not isinstance(section, dict):
        have = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise FlagError(f"--config {path}: no {command!r} section (it holds {have}); give {_SAVED[command]}")
    return section


def _png_invocation(command: str, path: pathlib.Path) -> dict:
    """The args of the invocation recorded in a PNG that `mjxv render-grid` wrote."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
            text = getattr(im, "text", {}).get(PNG_COMMAND_KEY)
    except (OSError, SyntaxError, ValueError) as e:
        raise FlagError(f"--config {path}: not a readable PNG ({e})") from None
    if text is None:
        raise FlagError(f"--config {path}: the PNG records no `mjxv {command}` invocation (PNGs written before mjxv "
                        f"recorded its invocations have none)")
    try:
        d = json.loads(text)
    except ValueError as e:
        raise FlagError(f"--config {path}: its {PNG_COMMAND_KEY} text is not JSON ({e})") from None
    if not isinstance(d, dict) or d.get("command") != command or not isinstance(d.get("args"), dict):
        raise FlagError(f"--config {path}: its {PNG_COMMAND_KEY} text is not an `mjxv {command}` invocation")
    return d["args"]
