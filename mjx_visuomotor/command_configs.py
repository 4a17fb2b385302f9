"""The typed configuration of every `mjxv` command: one frozen dataclass per command, its fields the flags.

`add_arguments(parser, Config)` generates the command's argparse options from the dataclass: a field's
annotation gives the flag's type (`bool` a switch, `X | None` an optional X, `tuple[X, ...]` a repeatable flag),
its metadata (`flag(...)`) the help, choices, metavar and mutually exclusive group. `from_namespace` turns the
parsed arguments back into the frozen config, and `rerun_fields(Config)` names the fields that `--config`
re-runs (the ones that change the result, not --out, --overwrite or how it is printed). The library's own run
configs (TrainConfig, MetaTrainRunConfig, StudyConfig) are what train-baseline, meta-train and reproduce save;
these are the command lines that build them. Imports nothing heavy: `mjxv --help` does not import JAX.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import shlex
import types
import typing
from collections.abc import Callable
from typing import Any, NamedTuple

SEED_MAX = 2**32 - 1  # seeds are uint32 (jax.random.PRNGKey, `seeding`)
CAMERA_SETS = ("canonical", "baseline", "sampled")
DEFAULT_N_SAMPLED = 6
PRESET_NAMES = ("smoke", "cpu", "paper")
BACKENDS = ("auto", "mujoco", "mjx")

Path = pathlib.Path


# ---------------------------------------------------------------------------------------------------------
# Value types that argparse calls on the text of a flag
# ---------------------------------------------------------------------------------------------------------
class CameraArg(NamedTuple):
    """A parsed `--camera az,el,dist,fovy`, with the text as typed for error messages."""

    raw: str
    values: tuple[float, ...]  # azimuth (deg), elevation (deg), distance (m), fovy (deg)


def camera_arg(text: str) -> CameraArg:
    """argparse type of --camera: 4 comma-separated numbers (validated as a CameraConfig later)."""
    try:
        values = tuple(float(p) for p in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(
            f"expected az,el,dist,fovy (4 numbers: azimuth deg, elevation deg, distance m, fovy deg), got {text!r}")
    return CameraArg(text, values)


def adapt_camera(text: str) -> int | CameraArg:
    """argparse type of adapt --camera: a canonical index (0-5) or az,el,dist,fovy."""
    if text.strip().isdigit():
        return int(text)
    return camera_arg(text)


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
        target.add_argument("--" + f.name.replace("_", "-"), **kw)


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
        opt = "--" + f.name.replace("_", "-")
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


def _episodes_of_objects():
    return flag(None, "episodes (default: 20; with --canonical: the first N, N <= 20; with --objects-file: the first N "
                      "of the file, default all)")


def _canonical():
    return flag(False, "use the canonical object configurations, else sample", group="objects")


def _objects_file():
    return flag(None, "object configurations to run: a JSON list of {cube_x, cube_y, cube_yaw, target_x, target_y} "
                      "(or of those 5 numbers), or a .npy (N, 5) array; each is validated (default: none, sample "
                      "them from --seed)", metavar="FILE", group="objects")


def _cameras(default: str):
    return flag(None, f"external camera set: canonical (6 fixed views), baseline (1), sampled (--n-cameras drawn from "
                      f"--seed) (default: {default})", choices=CAMERA_SETS, group="cameras")


def _camera():
    return flag(None, "a custom external camera looking at the workspace centre (degrees, metres; roll 0); repeat for "
                      "several (default: none)", parse=camera_arg, metavar="AZ,EL,DIST,FOVY", group="cameras")


def _cameras_file():
    return flag(None, "external cameras from a JSON list of CameraConfig dicts, an object {name: dict}, or a "
                      "dataset's camera_configs (a .json file, or the .hdf5 itself) (default: none)", metavar="FILE",
                group="cameras")


def _n_cameras():
    return flag(None, f"how many cameras --cameras sampled draws (default: {DEFAULT_N_SAMPLED})")


def _rerun(metavar: str, what: str):
    return flag(None, what, metavar=metavar, rerun=False)


def _preset(presets_help: str):
    return flag(None, f"{presets_help} (default: smoke)", choices=PRESET_NAMES, rerun=False)


def _run_config():
    return flag(None, "re-run a saved config: a run folder's config.json (or the folder); flags override its fields "
                      "(default: none)", metavar="FILE", rerun=False)


_config = dataclasses.dataclass(frozen=True, kw_only=True)


# ---------------------------------------------------------------------------------------------------------
# One config per command
# ---------------------------------------------------------------------------------------------------------
@_config
class SceneConfig:
    """Write the generated scene as MJCF (with its meshes) for inspection."""

    out: Path = _out(Path("assets/pick_place_scene.xml"), "MJCF file")
    overwrite: bool = _overwrite()


@_config
class ExpertConfig:
    """Run the scripted expert closed loop and report its success rate."""

    episodes: int | None = _episodes_of_objects()
    canonical: bool = _canonical()
    objects_file: Path | None = _objects_file()
    backend: str = flag("auto", BACKEND_HELP, choices=BACKENDS)
    seed: int = flag(0, SEED_HELP)
    out: Path | None = flag(None, "also write the report as JSON, with this config (re-run it with --config FILE) "
                                  "(default: print only)", metavar="FILE", rerun=False)
    overwrite: bool = _overwrite()
    config: Path | None = _rerun("FILE", "run the expert as an earlier --out report was: its episodes, objects, "
                                         "backend and seed; flags given here override them (default: none)")


@_config
class CollectConfig:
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
    size: int = flag(84, "image height = width, px")
    noise: float = flag(0.0, "std of the executed-action noise, m (labels stay clean)")
    backend: str = flag("auto", BACKEND_HELP, choices=BACKENDS)
    workers: int | str = _workers()
    round: int = flag(0, "DAgger round recorded with the episodes")
    seed: int = flag(0, SEED_HELP)
    config: Path | None = _rerun("DATASET", "collect again what DATASET was collected with (its recorded invocation; "
                                            "not its appends); flags given here override those values (default: none)")


@_config
class RerenderConfig:
    """Re-render a dataset's stored states from new external cameras (no re-simulation)."""

    src: Path | None = flag(None, "dataset to re-render (required unless --config gives it)", positional=True, nargs="?")
    out: Path = _out(None, "dataset")
    overwrite: bool = _overwrite()
    cameras: str | None = _cameras("sampled")
    camera: tuple[CameraArg, ...] | None = _camera()
    cameras_file: Path | None = _cameras_file()
    n_cameras: int | None = _n_cameras()
    size: int | None = flag(None, "image height = width, px (default: the source's)")
    workers: int | str = _workers()
    seed: int = flag(0, SEED_HELP)
    config: Path | None = _rerun("DATASET", "re-render as DATASET (an earlier rerender's output) was: its source and "
                                            "cameras; flags given here override them (default: none)")


@_config
class InfoConfig:
    """Summarise a dataset: episodes, success, rounds, cameras, backend, size, the commands that wrote it."""

    file: Path = flag(help="dataset to summarise", positional=True)
    json: bool = flag(False, "print the summary as JSON", rerun=False)


@_config
class RenderGridConfig:
    """PNG of the 6 canonical external views and the hand view of one expert state (the README picture)."""

    out: Path = _out(Path("assets/render_grid.png"), "PNG")
    overwrite: bool = _overwrite()
    size: int = flag(256, "tile height = width, px")
    config: Path | None = _rerun("PNG", "render again as PNG (an earlier render-grid output, which records its "
                                        "invocation) was; flags given here override it (default: none)")


@_config
class TrainBaselineConfig:
    """Train the baseline policy: expert demos, BC, DAgger rounds, both metrics per round, into a run folder."""

    preset: str | None = _preset("smoke (CI-sized, ~30 s), cpu (ResNet-18 topology at width 16, <= 30 min on 2 cores), "
                                 "paper (width 64, 6 x 15 epochs, batch 250; for a GPU)")
    config: Path | None = _run_config()
    out: Path | None = flag(None, "run folder (default: runs/PRESET[-bc][-HEAD][-seedN])", rerun=False)
    resume: bool = flag(False, "continue the run in --out after its last finished round", rerun=False)
    overwrite: bool = flag(False, "delete --out and start again", rerun=False)
    bc: bool = flag(False, "plain behaviour cloning: every round adds expert demonstrations (beta 1) instead of learner "
                           "rollouts (the DAgger comparison at the same number of expert-labelled episodes)")
    seed: int | None = flag(None, f"random seed, 0 to {SEED_MAX}: data, init, batches (default: 0, or the --config's)")
    head: str | None = flag(None, "encoder feature head for both cameras: avgpool (the paper's) or spatial_softmax "
                                  "(default: the preset's)", choices=("avgpool", "spatial_softmax"))
    rounds: int | None = flag(None, "training rounds, round 0 (BC) included (default: the preset's)")
    epochs: int | None = flag(None, "epochs per round (default: the preset's)")
    demos: int | None = flag(None, "expert episodes of round 0 (default: the preset's)")
    episodes_per_round: int | None = flag(None, "rollouts per DAgger round (default: the preset's)")
    eval_episodes: int | None = flag(None, "closed-loop episodes after each round (0: skip) (default: the preset's)")
    batch_size: int | None = flag(None, "minibatch size (default: the preset's)")
    lr_schedule: str | None = flag(None, "learning rate over the run: constant, or cosine (down to 1%% over all "
                                         "rounds' steps) (default: the preset's)", choices=("constant", "cosine"))
    shift: int | None = flag(None, "random-shift augmentation, px (0: none) (default: the preset's)")
    workers: int | str = _workers()
    no_progress: bool = _no_progress()


@_config
class EvaluateConfig:
    """Both metrics of a checkpoint at a camera: action accuracy on held-out steps, closed-loop success (and the
    action accuracy on the states the policy visits in those episodes)."""

    checkpoint: Path | None = flag(None, "a round checkpoint folder, or a run folder (its newest round) (default: none; "
                                         "required unless --config gives it)")
    camera: tuple[CameraArg, ...] | None = flag(None, "the external camera (default: the one the checkpoint was "
                                                      "trained at)", parse=camera_arg, metavar="AZ,EL,DIST,FOVY",
                                                group="camera")
    cameras_file: Path | None = flag(None, "the external camera from a JSON file or dataset holding exactly one "
                                           "(default: none)", metavar="FILE", group="camera")
    heldout: Path | None = flag(None, "held-out dataset for action accuracy (default: the run's data/heldout.hdf5, "
                                      "re-rendered from --camera when it holds another view)")
    episodes: int = flag(100, "closed-loop episodes (0: skip)")
    seed: int | None = flag(None, "seed of the closed-loop object configurations (default: the run's evaluation seed)")
    tolerance: float = flag(0.02, "action accuracy: xyz tolerance, m")
    workers: int | str = _workers()
    json: bool = _json()
    no_progress: bool = _no_progress()
    out: Path | None = flag(None, "also write the result as JSON, with this config (re-run it with --config FILE) "
                                  "(default: print only)", metavar="FILE", rerun=False)
    overwrite: bool = _overwrite()
    config: Path | None = _rerun("FILE", "evaluate as an earlier --out result was: its checkpoint, camera, held-out "
                                         "data, episodes and seed; flags given here override them (default: none)")


@_config
class MetaTrainConfig:
    """Meta-learn the external encoder's initialisation across camera configurations (perception-only MAML; the
    policy stays frozen)."""

    baseline: Path = flag(help="a train-baseline run folder (its newest checkpoint) or a round checkpoint")
    preset: str | None = _preset("smoke (CI-sized), cpu (2 cores, the cpu baseline), paper (K=5, for a GPU)")
    config: Path | None = _run_config()
    out: Path | None = flag(None, "run folder (default: runs/meta-PRESET[-camK][-sampled][-seedN])", rerun=False)
    resume: bool = flag(False, "continue the run in --out after its last checkpoint", rerun=False)
    overwrite: bool = flag(False, "delete --out and start again", rerun=False)
    protocol: str | None = flag(None, "leave_one_out: the 6 canonical cameras, one held out; sampled: random cameras, "
                                      "meta-test on unseen ones (default: leave_one_out, or the --config's)",
                                choices=("leave_one_out", "sampled"))
    heldout_camera: int | None = flag(None, "leave_one_out: canonical camera index held out for meta-test, 1-5 "
                                            "(default: 1)")
    episodes: int | None = flag(None, "baseline trajectories, i.e. object configurations (default: the preset's; 20 = "
                                      "the paper's canonical set)")
    inner_steps: int | None = flag(None, "K, inner SGD steps (default: the preset's)")
    inner_lr: float | None = flag(None, "inner learning rate (default: the preset's)")
    meta_steps: int | None = flag(None, "meta-gradient steps (default: the preset's)")
    meta_batch: int | None = flag(None, "tasks per meta-step (default: the preset's)")
    support: int | None = flag(None, "support states per task (default: the preset's)")
    query: int | None = flag(None, "query states per task (default: the preset's)")
    eval_every: int | None = flag(None, "meta-steps between evaluations and checkpoints (default: the preset's)")
    outer_lr: float | None = flag(None, "outer Adam learning rate (default: the preset's)")
    action_weight: float | None = flag(None, "weight of the action-consistency term (default: the preset's)")
    first_order: bool = flag(False, "first-order MAML (no second derivatives)")
    learn_inner_lr: bool = flag(False, "meta-learn per-layer, per-step inner learning rates (Meta-SGD / MAML++)")
    remat: bool = flag(False, "jax.checkpoint each inner step (less memory, more time)")
    normalize: bool = flag(False, "divide feature errors by the baseline features' per-dimension std")
    seed: int | None = flag(None, f"random seed, 0 to {SEED_MAX}: tasks, sampled cameras (default: 0, or the "
                                  f"--config's)")
    workers: int | str = _workers()
    no_progress: bool = _no_progress()


@_config
class AdaptConfig:
    """Adapt the external encoder to a moved camera from N new episodes; print the adaptation time and both metrics
    there, next to the baseline camera's; save the adapted policy."""

    meta: Path | None = flag(None, "a meta-train run folder, for any arm (default: none)", group="source")
    baseline: Path | None = flag(None, "a train-baseline run folder, for arms finetune and none without "
                                       "meta-training (default: none)", group="source")
    camera: int | CameraArg | None = flag(None, "the moved external camera: a canonical index 0-5 or "
                                                "azimuth,elevation,distance,fovy (default: none; required unless "
                                                "--config gives it)", parse=adapt_camera,
                                          metavar="INDEX|AZ,EL,DIST,FOVY")
    episodes: int = flag(10, "new episodes rendered at the camera")
    arm: str = flag("maml", "maml: start from the meta-learned encoder; finetune: from the baseline encoder; none: no "
                            "adaptation (the floor)", choices=("maml", "finetune", "none"))
    steps: int = flag(200, "adaptation steps (clipped Adam)")
    lr: float = flag(1e-3, "adaptation learning rate")
    batch_size: int = flag(64, "adaptation minibatch")
    eval_episodes: int = flag(100, "closed-loop episodes at the camera (0: skip)")
    seed: int = flag(0, f"seed of the new episodes and minibatches, 0 to {SEED_MAX}")
    out: Path | None = flag(None, "output folder (default: runs/adapt-ARM-CAMERA-nN): data, adapted checkpoint, "
                                  "summary.json", rerun=False)
    overwrite: bool = flag(False, "replace --out", rerun=False)
    workers: int | str = _workers()
    json: bool = _json()
    no_progress: bool = _no_progress()
    config: Path | None = _rerun("FILE", "re-run a saved adaptation: the config.json of an earlier --out (or the "
                                         "folder); flags given here override its values (default: none)")


@_config
class ReproduceConfig:
    """The paper's study end to end: baseline, meta-training, then the scratch / fine-tune / MAML arms at held-out
    cameras over an episode grid and seeds; results CSV, Figure 2 and report.md in one run folder."""

    preset: str | None = _preset("smoke (toy sizes, minutes), cpu (2 cores, hours), paper (the paper's settings, a "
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
    seeds: int | None = flag(None, "seeds per cell (default: the preset's)")
    arms: str | None = flag(None, "a subset of scratch,finetune,maml (default: all three)", metavar="ARM[,ARM...]")
    eval_episodes: int | None = flag(None, "closed-loop episodes per cell (default: the preset's)")
    workers: int | str = _workers()
    no_progress: bool = flag(False, "no progress bar", rerun=False)


# The command name -> its config; `cli.build_parser` adds them in this order.
COMMANDS: dict[str, type] = {
    "scene": SceneConfig, "expert": ExpertConfig, "collect": CollectConfig, "rerender": RerenderConfig,
    "info": InfoConfig, "render-grid": RenderGridConfig, "train-baseline": TrainBaselineConfig,
    "evaluate": EvaluateConfig, "meta-train": MetaTrainConfig, "adapt": AdaptConfig, "reproduce": ReproduceConfig,
}


def description(config_class: type) -> str:
    """The command's one-paragraph description: its config's docstring, joined into one line."""
    return " ".join((config_class.__doc__ or "").split())
