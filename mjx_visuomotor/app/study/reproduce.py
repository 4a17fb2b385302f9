"""The paper's study end to end (Figure 2): how many new episodes each arm needs at a moved camera.

    result = reproduce.reproduce(presets.study("smoke"), "runs/reproduce-smoke")   # or: mjxv reproduce

Read top to bottom; every stage is resumable, and one finished cell is never run again:
  1. baseline: BC + DAgger at the baseline camera (`baseline.train_baseline`, the study's TrainConfig), or an existing
     train-baseline run with the same config (`baseline=`).
  2. zero shot: the baseline system unchanged at every canonical camera (arm `none`, N = 0): the floor, and the
     drop that shows whether a held-out camera is far enough from the baseline to say anything.
  3. per held-out camera: meta-training with that camera left out (`meta_train`, leave_one_out protocol), then
     every cell (arm, N, seed) of the grid through one adaptation + evaluation path:
       scratch   perception + policy retrained from nothing at the new camera: BC + DAgger (`dagger.train`) on
                 N episodes in all (the paper's "without meta-learning");
       finetune  the baseline external encoder adapted by latent matching on N episodes (`adaptation.adapt`);
       maml      the same adaptation from the meta-learned initialisation.
     Every arm is scored by `BaselineRun.score`: closed loop on the baseline run's held-out object
     configurations at the new camera, action accuracy on its held-out episodes re-rendered there (once per
     camera, `BaselineRun.heldout_at`).
  4. outputs, rewritten after every cell: results.csv / results.json (one row per camera, arm, N, seed),
     summary.csv (mean, std, min, max over seeds), figure2.png and report.md (`study.report`).

At unseen cameras (`at_sampled_cameras`, `mjxv reproduce --cameras sampled`): the cells sit at `test_cameras`
cameras drawn from the meta run's test stream of the sampling box around the baseline camera (codes 100 + i) and
`outside_cameras` from the shell just outside it (200 + i); meta-training runs once, over the box (protocol
distribution); the maml arms adapt with the meta run's own inner loop; finetune_k runs that inner loop from the
baseline encoder (what the meta-learned start adds); with `randomized`, a camera-randomised baseline
(baseline-randomized/, every training episode from its own camera of the box) is scored zero shot everywhere, and
fine-tuned and meta-trained from (randomized_finetune, randomized_maml). The adaptation arms of one (camera, N,
seed) share one rendering of their episodes; the Adam arms at N = steps_episodes also score after each
steps_grid count (steps.csv, steps.png).

Data budget: N counts every episode rendered from the new camera that an arm trains on. For `scratch` that is
its expert demonstrations plus its DAgger rollouts; for `finetune` / `maml` the N expert episodes (each also
rendered from the baseline camera, whose frozen features are the targets). The same seed gives the same N object
configurations to every arm.

Run folder: config.json, baseline/ (and baseline-randomized/), meta-cam<K>/ (or meta/, meta-randomized/),
cells/cam<camera>-<arm>-n<N>-s<seed>.json, work/ (a cell in progress, shared episodes), results.csv, results.json
(one row per camera, arm, N, steps, seed), calls.json (every call on the folder: commit, machine, UTC start,
seconds, how it ended), provenance.json (commit, machine, XLA_FLAGS, seeds, the calls and their seconds), summary.csv,
figure2.png, report.md (and steps.csv, steps.png), videos/ (one closed-loop episode as MP4 + GIF: the
baseline camera, zero shot at each adapted camera, each arm there at the largest N, seed 0).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import shutil
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from mjx_visuomotor import cameras, configs, interrupt, progress as progressm
from mjx_visuomotor.app import adaptation, baseline as baselinem, meta_train, runs
from mjx_visuomotor.app.study import report
from mjx_visuomotor.app.study.arms import (  # the vocabulary (re-exported: callers say reproduce.ARMS)
    ARMS, CAMERA_SETS, DEFAULT_ARMS, OUTSIDE, RANDOMIZED_ARMS, RANDOMIZED_ZERO_SHOT, SAMPLED, SINGLE_CAMERA, SPECS,
    ZERO_SHOT, ZERO_SHOT_ARMS,
    camera_label)
from mjx_visuomotor.learn import adapt, dagger, scoring


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """The whole study. train: the baseline's (and every scratch run's) TrainConfig; meta: the meta-training
    template; episodes: the grid of N; seeds: seeds 0..seeds-1 per cell; adapt: the finetune / maml adaptation (its
    episodes and seed are set per cell); scratch_epochs: epochs per round of every scratch run (None: the
    baseline's); scratch_rounds: BC + DAgger rounds of a scratch run (fewer when N is smaller);
    zero_shot_episodes: closed-loop episodes per camera in the zero-shot stage (None: adapt's).

    cameras "canonical" (the paper's protocol): adapt at canonical `heldout_cameras` (1-5), meta-training once per
    held-out camera with it left out (leave_one_out). cameras "sampled": adapt at `test_cameras` cameras drawn from
    the test stream of the sampling box around the baseline camera (a seed no training stage uses) and
    `outside_cameras` from the shell just outside it, meta-training once over the box (protocol distribution).
    randomized: also the camera-randomised baseline (every training episode from its own camera of the box), zero
    shot at every camera and in the arms randomized_finetune / randomized_maml. maml_rule: how the maml arms adapt
    ("inner": the meta run's own inner loop; "adam": adapt.steps clipped-Adam steps from the meta-learned start).
    steps_grid / steps_episodes: the finetune arms at N = steps_episodes also report their success after each of
    these Adam step counts (one run, snapshots): success against adaptation steps. zero_shot_canonical: the
    canonical cameras of the zero-shot stage (None: all six; the baseline camera and the held-out ones always).
    scratch_episodes: the scratch arm's own grid of N (None: episodes); it costs a training run a cell and needs
    more episodes to say anything, so a study can give it a longer grid than the adaptation arms'.
    controls: view controls ("external_0:shuffled", `observation.ViewControl`) scored beside every cell's closed
    loop, on the same episodes: what each policy looks at (a column `<name>_success` per control). single_camera:
    also train the hand-only and the external-only baseline (the train recipe reading one camera, same budget)
    and score them zero shot at every camera (arms hand_only, external_only; a control applies where the policy
    reads its camera)."""

    train: dagger.TrainConfig = dagger.TrainConfig()  # noqa: RUF009 - frozen
    meta: meta_train.MetaTrainConfig = meta_train.MetaTrainConfig()  # noqa: RUF009 - frozen
    heldout_cameras: tuple[int, ...] = (1,)
    episodes: tuple[int, ...] = (1, 2)
    seeds: int = 2
    arms: tuple[str, ...] = DEFAULT_ARMS
    adapt: adapt.AdaptConfig = adapt.AdaptConfig()  # noqa: RUF009 - frozen
    scratch_epochs: int | None = None
    scratch_rounds: int = 2
    zero_shot_episodes: int | None = None
    cameras: str = "canonical"
    test_cameras: int = 8
    outside_cameras: int = 0
    randomized: bool = False
    maml_rule: str = "adam"
    steps_grid: tuple[int, ...] = ()
    steps_episodes: int | None = None
    zero_shot_canonical: tuple[int, ...] | None = None
    scratch_episodes: tuple[int, ...] | None = None
    controls: tuple[str, ...] = ()
    single_camera: bool = False

    def __post_init__(self):
        if not isinstance(self.train, dagger.TrainConfig):
            raise ValueError(f"StudyConfig.train must be a dagger.TrainConfig, got {type(self.train).__name__}")
        if not isinstance(self.meta, meta_train.MetaTrainConfig):
            raise ValueError(f"StudyConfig.meta must be a meta_train.MetaTrainConfig, got {type(self.meta).__name__}")
        if not isinstance(self.adapt, adapt.AdaptConfig):
            raise ValueError(f"StudyConfig.adapt must be an adapt.AdaptConfig, got {type(self.adapt).__name__}")
        n = len(cameras.CANONICAL)
        cams = tuple(self.heldout_cameras)
        if not cams or any(isinstance(c, bool) or not isinstance(c, int) or not 1 <= c < n for c in cams) \
                or len(set(cams)) != len(cams):
            raise ValueError(f"StudyConfig.heldout_cameras={self.heldout_cameras!r} must be distinct canonical "
                             f"camera indices 1 to {n - 1} (0 is the baseline camera)")
        eps = tuple(self.episodes)
        for name in ("episodes", "scratch_episodes"):
            grid = getattr(self, name)
            if grid is None and name == "scratch_episodes":
                continue
            if isinstance(grid, (str, bytes)) or not grid or any(
                    isinstance(e, bool) or not isinstance(e, int) or e < 1 for e in grid) \
                    or list(grid) != sorted(set(grid)):
                raise ValueError(f"StudyConfig.{name}={grid!r} must be increasing distinct ints >= 1 (the grid of "
                                 f"new episodes N; N = 0 is the zero-shot stage)")
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or not 1 <= self.seeds <= 100:
            raise ValueError(f"StudyConfig.seeds={self.seeds!r} must be an int in [1, 100]")
        arms = tuple(self.arms)
        if not arms or any(a not in ARMS for a in arms) or len(set(arms)) != len(arms):
            raise ValueError(f"StudyConfig.arms={self.arms!r} must be distinct names from {ARMS}")
        for name, lo in (("scratch_epochs", 1), ("zero_shot_episodes", 1)):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < lo):
                raise ValueError(f"StudyConfig.{name}={v!r} must be None or an int >= {lo}")
        if isinstance(self.scratch_rounds, bool) or not isinstance(self.scratch_rounds, int) or \
                not 1 <= self.scratch_rounds <= 20:
            raise ValueError(f"StudyConfig.scratch_rounds={self.scratch_rounds!r} must be an int in [1, 20]")
        if self.adapt.eval_episodes < 1:
            raise ValueError("StudyConfig.adapt.eval_episodes must be >= 1: every cell is scored closed loop")
        self._check_cameras_and_rules(arms, eps)
        if not isinstance(self.single_camera, bool):
            raise ValueError(f"StudyConfig.single_camera={self.single_camera!r} must be a bool")
        if self.single_camera and len(self.train.policy.cameras) < 2:
            raise ValueError(f"StudyConfig.single_camera: the study's policy reads {self.train.policy.cameras} "
                             f"already; the single-camera controls are of a two-camera recipe")
        self._check_controls()
        if not np.allclose(self.train.camera.as_array(), cameras.CANONICAL[0].as_array(), atol=1e-6):
            raise ValueError("StudyConfig.train.camera must be the baseline camera cameras.CANONICAL[0] (the "
                             "held-out cameras are the other canonical views)")

    def _check_controls(self) -> None:
        from mjx_visuomotor import observation

        if isinstance(self.controls, (str, bytes)):
            raise ValueError(f"StudyConfig.controls={self.controls!r} must be a sequence of 'CAMERA:MODE' strings")
        try:
            parsed = [observation.ViewControl.parse(c) for c in self.controls]
        except ValueError as e:
            raise ValueError(f"StudyConfig.controls: {e}") from None
        if len({c.name for c in parsed}) != len(parsed):
            raise ValueError(f"StudyConfig.controls={self.controls!r} names one control twice")
        for c in parsed:  # the policy reads that camera; no rollout batch is left with a single episode
            for n in {self.eval_episodes, self.zero_shot_eval_episodes}:
                try:
                    scoring.check_control(self.train.policy, c, n, self.train.rollout_batch)
                except ValueError as e:
                    raise ValueError(f"StudyConfig.controls: {e}") from None
        object.__setattr__(self, "controls", tuple(f"{c.camera}:{c.mode}" for c in parsed))

    @property
    def control_names(self) -> tuple[str, ...]:
        """The result-row prefix of each control ("external_0_shuffled")."""
        from mjx_visuomotor import observation

        return tuple(observation.ViewControl.parse(c).name for c in self.controls)

    def _check_cameras_and_rules(self, arms: tuple, eps: tuple) -> None:
        """The camera set, its meta-training protocol, the randomised arms, the maml rule and the steps grid."""
        if self.cameras not in CAMERA_SETS:
            raise ValueError(f"StudyConfig.cameras={self.cameras!r} must be one of {CAMERA_SETS}")
        want = "leave_one_out" if self.cameras == "canonical" else "distribution"
        if self.meta.protocol != want:
            raise ValueError(f"StudyConfig.meta.protocol={self.meta.protocol!r}: cameras {self.cameras!r} meta-trains "
                             f"with protocol {want!r}")
        for name, lo, hi in (("test_cameras", 1, 99), ("outside_cameras", 0, 99)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"StudyConfig.{name}={v!r} must be an int in [{lo}, {hi}]")
        if not isinstance(self.randomized, bool):
            raise ValueError(f"StudyConfig.randomized={self.randomized!r} must be a bool")
        if any(a in RANDOMIZED_ARMS for a in arms) and not self.randomized:
            raise ValueError(f"StudyConfig.arms={self.arms!r}: the randomized arms need randomized=True")
        if "randomized_maml" in arms and self.cameras != "sampled":
            raise ValueError(f"StudyConfig.arms={self.arms!r}: randomized_maml meta-trains over the camera box from "
                             f"the camera-randomised baseline, which only cameras='sampled' does")
        if self.adapt.rule != "adam":
            raise ValueError(f"StudyConfig.adapt.rule={self.adapt.rule!r}: the arms choose the rule (maml_rule for the "
                             f"maml arms, the inner loop for finetune_k); adapt is the Adam fine-tuning")
        if self.maml_rule not in adapt.RULES:
            raise ValueError(f"StudyConfig.maml_rule={self.maml_rule!r} must be one of {adapt.RULES}")
        grid = tuple(self.steps_grid)
        if any(isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= self.adapt.steps for k in grid) or \
                list(grid) != sorted(set(grid)):
            raise ValueError(f"StudyConfig.steps_grid={self.steps_grid!r} must be increasing step counts in [1, "
                             f"adapt.steps={self.adapt.steps}]")
        zc = self.zero_shot_canonical
        if zc is not None and (isinstance(zc, (str, bytes)) or any(
                isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < len(cameras.CANONICAL) for c in zc)):
            raise ValueError(f"StudyConfig.zero_shot_canonical={zc!r} must be None or canonical camera indices 0 to "
                             f"{len(cameras.CANONICAL) - 1}")
        if grid and self.steps_episodes not in eps:
            raise ValueError(f"StudyConfig.steps_episodes={self.steps_episodes!r} must be one of episodes {eps}")

    def to_dict(self) -> dict:
        d = {"train": self.train.to_dict(), "meta": self.meta.to_dict(),
             "heldout_cameras": list(self.heldout_cameras),
             "episodes": list(self.episodes), "seeds": self.seeds, "arms": list(self.arms),
             "adapt": _adapt_dict(self.adapt), "scratch_epochs": self.scratch_epochs,
             "scratch_rounds": self.scratch_rounds, "zero_shot_episodes": self.zero_shot_episodes}
        for f in dataclasses.fields(self)[10:]:  # the fields added since: written only when set (older runs match)
            v = getattr(self, f.name)
            if v != f.default:
                d[f.name] = list(v) if isinstance(v, tuple) else v
        return d

    def arm_episodes(self, arm: str) -> tuple[int, ...]:
        """The grid of N of one arm (scratch: scratch_episodes when set)."""
        return tuple(self.scratch_episodes) if arm == "scratch" and self.scratch_episodes else tuple(self.episodes)

    @property
    def all_episodes(self) -> tuple[int, ...]:
        """Every N some arm runs at, increasing."""
        return tuple(sorted({n for a in self.arms for n in self.arm_episodes(a)}))

    @property
    def planned_cells(self) -> int:
        """How many adaptation cells the study has: cameras x seeds x every arm's grid."""
        return len(self.adapted_cameras) * self.seeds * sum(len(self.arm_episodes(a)) for a in self.arms)

    @property
    def adapted_cameras(self) -> dict[int, cameras.CameraConfig]:
        """{camera code: config} of every camera the arms adapt to (codes: see SAMPLED, OUTSIDE)."""
        if self.cameras == "canonical":
            return {k: cameras.CANONICAL[k] for k in self.heldout_cameras}
        test = self.meta.test_distribution(self.train.camera)
        shell = cameras.CameraDistribution(test.around, test.ranges, test.seed, outside=1.25)
        return {**{SAMPLED + i: c for i, c in enumerate(test.cameras(range(self.test_cameras)))},
                **{OUTSIDE + i: c for i, c in enumerate(shell.cameras(range(self.outside_cameras)))}}

    @property
    def zero_shot_cameras(self) -> dict[int, cameras.CameraConfig]:
        """Every camera of the zero-shot stage: the canonical six (or those of zero_shot_canonical, with the baseline
        camera and the held-out ones), and the adapted ones."""
        keep = None if self.zero_shot_canonical is None else {0, *self.zero_shot_canonical, *self.adapted_cameras}
        return {**{k: c for k, c in enumerate(cameras.CANONICAL) if keep is None or k in keep},
                **self.adapted_cameras}

    @property
    def groups(self) -> dict[str, list[int]]:
        """Camera groups the report averages over: each held-out canonical camera (and their mean), or the unseen
        sampled cameras and those outside the box."""
        if self.cameras == "canonical":
            cams = list(self.heldout_cameras)
            return {**{str(c): [c] for c in cams}, **({"mean": cams} if len(cams) > 1 else {})}
        codes = list(self.adapted_cameras)
        return {k: v for k, v in (("sampled", [c for c in codes if c < OUTSIDE]),
                                  ("outside", [c for c in codes if c >= OUTSIDE])) if v}

    @property
    def extended_rows(self) -> bool:
        """Do the result rows carry steps, rule, the time split and the snapshots (report.SAMPLED_FIELDS)?"""
        return self.cameras == "sampled" or bool(self.steps_grid)

    @property
    def eval_episodes(self) -> int:
        return self.adapt.eval_episodes

    @property
    def zero_shot_eval_episodes(self) -> int:
        return self.zero_shot_episodes or self.adapt.eval_episodes


def at_sampled_cameras(cfg: StudyConfig, **overrides) -> StudyConfig:
    """cfg switched to unseen sampled cameras (what `mjxv reproduce --cameras sampled` runs): meta-training over the
    camera box (protocol distribution), the maml arms adapting with the meta run's own inner loop, and success
    against adaptation steps (10, 50 and adapt.steps) at the smallest N; any field replaced by `overrides`."""
    grid = tuple(k for k in (10, 50) if k < cfg.adapt.steps) + (cfg.adapt.steps,)
    kw = dict(cameras="sampled", meta=dataclasses.replace(cfg.meta, protocol="distribution"), maml_rule="inner",
              steps_grid=grid, steps_episodes=min(overrides.get("episodes", cfg.episodes)))
    return dataclasses.replace(cfg, **{**kw, **overrides})


def config_from_dict(d: Mapping) -> StudyConfig:
    """A StudyConfig from `StudyConfig.to_dict()` output (e.g. a run folder's config.json)."""
    kw = configs.json_fields(d, StudyConfig, "a reproduce config")
    if "train" in kw:
        kw["train"] = dagger.config_from_dict(kw["train"])
    if "meta" in kw:
        kw["meta"] = meta_train.config_from_dict(kw["meta"])
    if "adapt" in kw:
        kw["adapt"] = adapt.AdaptConfig(**configs.json_fields(kw["adapt"], adapt.AdaptConfig, "an adapt config"))
    for k in ("heldout_cameras", "episodes", "arms", "steps_grid", "zero_shot_canonical", "scratch_episodes",
              "controls"):
        if k in kw and kw[k] is not None:
            kw[k] = tuple(kw[k])
    return StudyConfig(**kw)


def _adapt_dict(cfg: adapt.AdaptConfig) -> dict:
    """An AdaptConfig as JSON, its fields added since written only when set (older runs' configs compare equal)."""
    d = dataclasses.asdict(cfg)
    for f in dataclasses.fields(cfg):
        if f.name in ("rule", "inner_batch", "snapshots") and getattr(cfg, f.name) == f.default:
            del d[f.name]
    if "snapshots" in d:
        d["snapshots"] = list(d["snapshots"])
    return d


# --- the run folder -------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StudyLayout:
    root: pathlib.Path

    config = property(lambda self: self.root / "config.json")
    baseline = property(lambda self: self.root / "baseline")
    randomized_baseline = property(lambda self: self.root / "baseline-randomized")

    def single_camera_baseline(self, view: str) -> pathlib.Path:
        """A single-camera control's run folder: baseline-hand, baseline-external."""
        return self.root / f"baseline-{view}"
    cameras = property(lambda self: self.root / "cameras.json")
    calls = property(lambda self: self.root / "calls.json")
    steps_csv = property(lambda self: self.root / "steps.csv")
    steps_figure = property(lambda self: self.root / "steps.png")
    cells = property(lambda self: self.root / "cells")
    work = property(lambda self: self.root / "work")
    results_csv = property(lambda self: self.root / "results.csv")
    results_json = property(lambda self: self.root / "results.json")
    summary_csv = property(lambda self: self.root / "summary.csv")
    figure = property(lambda self: self.root / "figure2.png")
    report = property(lambda self: self.root / "report.md")
    videos = property(lambda self: self.root / "videos")

    def meta(self, key: int | str) -> pathlib.Path:
        """A canonical held-out camera's meta run (meta-camK), or a sampled study's ("meta", "meta-randomized")."""
        return self.root / (f"meta-cam{key}" if isinstance(key, int) else "meta" if key == "baseline"
                            else f"meta-{key}")

    def cell(self, camera: int, arm: str, n: int, seed: int) -> pathlib.Path:
        return self.cells / f"cam{camera}-{arm}-n{n}-s{seed}.json"


@dataclasses.dataclass(frozen=True)
class Cell:
    """One unit of the study: an arm at a canonical camera with N new episodes and a seed (N = 0: zero shot)."""

    camera: int
    arm: str
    episodes: int
    seed: int


def plan(cfg: StudyConfig) -> list[tuple[str, Any]]:
    """The study's tasks in run order: the baseline(s), the zero-shot stage (every canonical camera, and in a sampled
    study every adapted one, for each baseline), then the meta run(s) and the cells (seed-major, so an interrupted
    study has whole seeds). A canonical study meta-trains once per held-out camera, before its cells."""
    tasks: list[tuple[str, Any]] = [("baseline", None)] + ([("randomized_baseline", None)] if cfg.randomized else [])
    tasks += [("single_camera_baseline", view) for view in SINGLE_CAMERA] if cfg.single_camera else []
    zero = [ZERO_SHOT] + ([RANDOMIZED_ZERO_SHOT] if cfg.randomized else []) + (
        list(SINGLE_CAMERA.values()) if cfg.single_camera else [])
    tasks += [("zero_shot", Cell(c, arm, 0, 0)) for arm in zero for c in cfg.zero_shot_cameras]
    if cfg.cameras == "sampled":
        tasks += [("meta", key) for key, arm in (("baseline", "maml"), ("randomized", "randomized_maml"))
                  if arm in cfg.arms or (key == "baseline" and "finetune_k" in cfg.arms)]
    for cam in cfg.adapted_cameras:
        if cfg.cameras == "canonical" and ("maml" in cfg.arms or "finetune_k" in cfg.arms):
            tasks.append(("meta", cam))
        for s in range(cfg.seeds):
            for n in cfg.all_episodes:
                tasks += [("cell", Cell(cam, arm, n, s)) for arm in cfg.arms if n in cfg.arm_episodes(arm)]
    return tasks


def task_cost(cfg: StudyConfig, kind: str, what: Any) -> float:
    """A rough cost of each task in two-encoder training-step equivalents (for the study's ETA only)."""
    t = cfg.train
    steps_per_ep = t.env.episode_length
    eval_cost = cfg.eval_episodes * steps_per_ep / 64
    if kind in ("baseline", "randomized_baseline", "single_camera_baseline"):
        return _train_cost(t, t.epochs) + t.rounds * t.eval_episodes * steps_per_ep / 64
    if kind == "zero_shot":
        return cfg.zero_shot_eval_episodes * steps_per_ep / 64
    if kind == "meta":
        m = cfg.meta.meta
        return m.meta_steps * m.meta_batch * (1 + m.inner_steps) * (m.support + m.query) / 128
    if what.arm == "scratch":
        return _train_cost(scratch_config(cfg, what), scratch_config(cfg, what).epochs) + eval_cost
    inner = what.arm in ("finetune_k",) or (what.arm in ("maml", "randomized_maml") and cfg.maml_rule == "inner")
    fit = 2.0 if inner else 0.5 * cfg.adapt.steps * cfg.adapt.batch_size / 64
    evals = 1 + (len(cfg.steps_grid) if what.episodes == cfg.steps_episodes and what.arm.endswith("finetune") else 0)
    return fit + what.episodes * steps_per_ep / 64 + evals * eval_cost


def _train_cost(t: dagger.TrainConfig, epochs: int) -> float:
    total = 0.0
    for r in range(t.rounds):
        sl = dagger.round_slice(t, r)
        total += epochs * math.ceil(sl.stop * t.env.episode_length / t.batch_size)
    return total + t.total_episodes * t.env.episode_length / 32


def scratch_config(cfg: StudyConfig, cell: Cell) -> dagger.TrainConfig:
    """The scratch arm's TrainConfig for one cell (`adaptation.scratch_config`: the baseline's, at the new camera, on
    N episodes in all, with the adaptation arms' object configurations for this seed)."""
    return adaptation.scratch_config(cfg.train, cfg.zero_shot_cameras[cell.camera], cell.episodes, cell.seed,
                                     rounds=cfg.scratch_rounds, epochs=cfg.scratch_epochs)


# --- the study ------------------------------------------------------------------------------------------------
def reproduce(cfg: StudyConfig, run_dir, *, baseline=None, resume: bool = False, overwrite: bool = False,
              progress: bool = True, log: Callable[[str], None] | None = print) -> dict:
    """Run (or continue) the study into run_dir; return {"rows", "summary", "report", "figure", ...}.

    baseline: an existing train-baseline run folder to use instead of training one (its config must equal
    cfg.train); otherwise run_dir/baseline is trained (resumed when it exists)."""
    say = log or (lambda _: None)
    layout = StudyLayout(pathlib.Path(run_dir))
    if resume and baseline is None:
        baseline = _saved_baseline(layout)
    base_dir = pathlib.Path(baseline).absolute() if baseline is not None else layout.baseline.absolute()
    if baseline is not None:
        check_baseline(cfg, base_dir)
    runs.prepare_folder(layout.root, "reproduce", {**cfg.to_dict(), "baseline": str(base_dir)}, resume=resume,
                        overwrite=overwrite, subfolders=(layout.cells,))
    t_run = time.perf_counter()
    call = _record_call(layout, None)
    tasks = plan(cfg)
    costs = [task_cost(cfg, k, w) for k, w in tasks]
    bar = progressm.bar(round(sum(costs)), "reproduce", enabled=progress, unit="work",
                        bar_format="{l_bar}{bar}| {percentage:3.0f}% [{elapsed}<{remaining}]")
    say = progressm.above(bar, say)  # log lines above the bar, not through it
    state: dict[str, Any] = {"base": None, "meta": {}, "heldout": {}}
    rows = _done_rows(layout)
    say(f"reproduce: {len(tasks)} tasks ({sum(k == 'cell' for k, _ in tasks)} cells) -> {layout.root}"
        + (f"; {len(rows)} result(s) already there" if rows else ""))
    say(report.table_header())
    for row in rows:
        say(report.table_line(row))
    ended = "failed"
    try:
        for (kind, what), cost in zip(tasks, costs):
            advance = _advancer(bar, cost)
            t_task = time.perf_counter()
            ran = _run_task(cfg, layout, state, kind, what, base_dir, baseline is None, say, advance)
            if ran:  # a call killed outright keeps the seconds to its last finished task (ended: null)
                _record_task(layout, call, kind, what, time.perf_counter() - t_task, time.perf_counter() - t_run)
            if bar is not None:
                if ran:
                    advance(1.0)
                else:  # done before this call: the ETA is over what is left
                    bar.total = max(bar.n, bar.total - cost)
                    bar.refresh()
        ended = "finished"
    except KeyboardInterrupt:
        ended = "interrupted"
        raise
    finally:
        if bar is not None:
            bar.close()
        _record_call(layout, {**call, "seconds": round(time.perf_counter() - t_run, 1), "ended": ended})
    rows = _done_rows(layout)
    out = report.write_all(cfg, layout, rows, state["base"])
    if layout.work.exists():
        shutil.rmtree(layout.work, ignore_errors=True)
    say(f"reproduce: done in {time.perf_counter() - t_run:.0f} s this call; {layout.report}, {layout.figure}")
    return {"run_dir": str(layout.root), "rows": rows, **out,
            "findings": report.findings(cfg, rows, out["level"], layout),
            "seconds_this_call": round(time.perf_counter() - t_run, 1)}


def _run_task(cfg: StudyConfig, layout: StudyLayout, state: dict, kind: str, what, base_dir: pathlib.Path,
              own_baseline: bool, say, advance) -> bool:
    """Run one task of the plan unless it is done already; True if it ran now."""
    if kind == "baseline":
        ran = _run_baseline(cfg.train, base_dir, own_baseline, say, advance)
        state["base"] = meta_train.load_baseline(base_dir)
        return ran
    if kind == "randomized_baseline":
        ran = _run_baseline(randomized_config(cfg), layout.randomized_baseline.absolute(), True, say, advance,
                            "randomised baseline")
        state["rbase"] = meta_train.load_baseline(layout.randomized_baseline.absolute())
        return ran
    if kind == "single_camera_baseline":
        run = layout.single_camera_baseline(what).absolute()
        ran = _run_baseline(single_camera_config(cfg, what), run, True, say, advance, f"{what}-only baseline")
        state[f"{what}_base"] = baselinem.load(run)
        return ran
    if kind == "meta":
        source = layout.randomized_baseline.absolute() if what == "randomized" else base_dir
        ran, state["meta"][what] = _run_meta(cfg, layout, source, what, say, advance)
        return ran
    path = layout.cell(what.camera, what.arm, what.episodes, what.seed)
    if path.is_file():
        return False
    row = run_cell(cfg, layout, state, what, say)
    _write_cell(path, row)
    report.write_all(cfg, layout, _done_rows(layout), state["base"])
    say(report.table_line(row))
    interrupt.check()
    return True


def task_name(kind: str, what) -> str:
    """A task of the plan as calls.json names it: "baseline", "single_camera_baseline:hand", "meta:randomized",
    or a cell's file stem ("cam101-maml-n5-s0"; zero shot included)."""
    if isinstance(what, Cell):
        return f"cam{what.camera}-{what.arm}-n{what.episodes}-s{what.seed}"
    return kind if what is None else f"{kind}:{what}"


def stage_name(kind: str, what) -> str:
    """The row of the time split a task counts in: a baseline or meta run by name, "zero shot", or a cell's arm
    at its N (scratch at each N apart: its cost grows with N)."""
    if isinstance(what, Cell):
        return "zero shot" if kind == "zero_shot" else f"{what.arm} N={what.episodes}"
    return task_name(kind, what)


def _record_task(layout: StudyLayout, call: dict, kind: str, what, seconds: float, call_seconds: float) -> None:
    """A task this call finished, into its calls.json entry (with the call's seconds so far)."""
    call["tasks"].append({"task": task_name(kind, what), "stage": stage_name(kind, what), "seconds": round(seconds, 2)})
    call["seconds"] = round(call_seconds, 1)
    _record_call(layout, call)


def _record_call(layout: StudyLayout, done: dict | None) -> dict:
    """calls.json: one entry per call of the study on its run folder (commit, dirty, machine, UTC start; then its
    seconds, how it ended and the seconds of every task it finished), so a study run over several calls (--resume)
    states its whole wall time, where it went (`report.time_split`) and every commit that computed part of it.
    done=None appends this call's entry; else it replaces the last one."""
    from mjx_visuomotor import sysinfo
    from mjx_visuomotor.data import atomic

    calls = report.read_calls(layout.root)
    if done is None:
        made = sysinfo.provenance()
        entry = {"started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "commit": made["commit"],
                 "dirty": made["dirty"], "cpu": made["machine"].get("cpu"),
                 "cpu_id": made["machine"].get("cpu_id"), "cores": made["machine"].get("cores"),
                 "seconds": None, "ended": None, "tasks": []}
        calls.append(entry)
    else:
        entry = done
        calls[-1:] = [done]
    atomic.write_text(layout.calls, json.dumps(calls, indent=2) + "\n")
    return entry


def _saved_baseline(layout: StudyLayout) -> str | None:
    """On resume: the external baseline run the study was started with (None: its own RUN/baseline)."""
    try:
        saved = json.loads(layout.config.read_text())["reproduce"].get("baseline")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None  # prepare_folder names the problem
    own = layout.baseline.absolute()
    return saved if saved and pathlib.Path(saved) != own else None


def check_baseline(cfg: StudyConfig, run: pathlib.Path) -> None:
    """An existing baseline must be a finished train-baseline run with exactly the study's TrainConfig."""
    try:
        have = runs.saved_config(run, "train")
    except ValueError as e:
        raise ValueError(f"--baseline {run}: not a train-baseline run folder: {e}") from None
    from mjx_visuomotor.sim import tasks

    tasks.check_same(tasks.of_env_args((have or {}).get("env")), cfg.train.env.task, f"--baseline {run}", "the study")
    diff = runs.config_diff(have, json.loads(json.dumps(cfg.train.to_dict())))
    if diff:
        raise ValueError(f"--baseline {run}: its TrainConfig differs from the study's: {'; '.join(diff[:6])}"
                         + (f" (+{len(diff) - 6} more)" if len(diff) > 6 else ""))
    baselinem.checkpoint_path(run)  # a complete checkpoint


def _advancer(bar, cost: float) -> Callable[[float], None]:
    """fraction of this task done -> the study bar at (tasks before it + fraction * its cost)."""
    start = bar.n if bar is not None else 0.0

    def advance(fraction: float) -> None:
        if bar is not None:
            bar.update(max(0.0, start + fraction * cost - bar.n))

    return advance


def randomized_config(cfg: StudyConfig) -> dagger.TrainConfig:
    """The camera-randomised baseline: the study's TrainConfig, every training episode from its own camera of the
    sampling box (the training-camera stage's seed: never a meta-training or test camera)."""
    return dataclasses.replace(cfg.train, camera_distribution=dagger.randomisation(cfg.train))


def single_camera_config(cfg: StudyConfig, view: str) -> dagger.TrainConfig:
    """A single-camera control: the study's TrainConfig reading `view` ("hand" / "external") alone (same encoder,
    data, rounds, epochs and seed; the MLP input shrinks)."""
    from mjx_visuomotor.learn import policy

    return dataclasses.replace(cfg.train, policy=policy.with_views(cfg.train.policy, (view,)))


def _run_baseline(train: dagger.TrainConfig, run: pathlib.Path, own: bool, say, advance=None,
                  what: str = "baseline") -> bool:
    """Train (or resume) a baseline of the study in `run` with `train`; False when it was finished already."""
    from mjx_visuomotor.learn import checkpoint

    done = checkpoint.rounds(run / "checkpoints")
    if done and max(done) == train.rounds - 1 and (run / "summary.json").is_file():
        return False
    if not own:
        raise ValueError(f"baseline {run} is not finished ({len(done)} of {train.rounds} rounds): finish it "
                         f"with mjxv train-baseline --resume first")
    say(f"{what}: BC + DAgger ({train.total_episodes} expert-labelled episodes) -> {run}")
    baselinem.train_baseline(train, run, resume=run.is_dir() and (run / "config.json").is_file(), progress=False,
                             log=lambda m: say(f"  {what} {m}"), on_progress=advance)
    return True


def _run_meta(cfg: StudyConfig, layout: StudyLayout, base_dir: pathlib.Path, key: int | str, say,
              advance=None) -> tuple[bool, meta_train.MetaRun]:
    """(whether it ran now, the finished meta run): canonical camera `key` held out, or (a sampled study) over the
    camera distribution from the baseline ("baseline") or the randomised baseline ("randomized")."""
    mcfg = dataclasses.replace(cfg.meta, heldout_camera=key) if isinstance(key, int) else cfg.meta
    camera = key
    run = layout.meta(key)
    summary = run / "summary.json"
    finished = False
    if summary.is_file():
        try:
            finished = json.loads(summary.read_text()).get("meta_steps") == mcfg.meta.meta_steps
        except ValueError:
            finished = False
    if finished:  # a finished run is used as is only if it is this study's (same config, same baseline)
        want = json.loads(json.dumps({**mcfg.to_dict(), "baseline": str(baselinem.checkpoint_path(base_dir))}))
        try:
            have = runs.saved_config(run, "meta_train")
        except ValueError as e:
            raise ValueError(f"{run}: a finished meta-train run without a readable config.json ({e})") from None
        diff = runs.config_diff(have, want)
        if diff:
            raise ValueError(f"{run} is a finished meta-train run of another config: {'; '.join(diff[:6])}; delete it "
                             f"to meta-train again")
    if not finished:
        say(f"meta-training {f'with camera {camera} held out' if isinstance(camera, int) else f'over the camera box ({camera})'} "
            f"({mcfg.meta.meta_steps} meta-steps) -> {run}")
        meta_train.meta_train(mcfg, base_dir, run, resume=(run / "config.json").is_file(), progress=False,
                              log=lambda m: say(f"  meta {m}"), on_progress=advance)
    return not finished, meta_train.load(run)


def run_cell(cfg: StudyConfig, layout: StudyLayout, state: dict, cell: Cell, say) -> dict:
    """One cell through the shared path; returns its result row (metrics + timing + what it trained on)."""
    camera = cfg.zero_shot_cameras[cell.camera]
    t0 = time.perf_counter()
    acfg = dataclasses.replace(cfg.adapt, episodes=cell.episodes, seed=cell.seed)
    heldout = _heldout(cfg, layout, state, cell.camera)
    videos = _videos(cfg, layout, cell)
    if cell.arm in ZERO_SHOT_ARMS:
        base = state[{"fixed": "base", "randomized": "rbase"}.get(SPECS[cell.arm].baseline,
                                                                 f"{SPECS[cell.arm].baseline}_base")]
        acfg = dataclasses.replace(acfg, eval_episodes=cfg.zero_shot_eval_episodes)
        read = [k for k, _ in base.policy.cameras]
        controls = tuple(c for c in cfg.controls if c.split(":")[0] in read)  # a control of a camera it reads
        row = _adapt_row(cell, adaptation.adapt(base, camera, acfg, arm="none", heldout=heldout, videos=videos,
                                                controls=controls))
        if cfg.extended_rows:
            row["steps"] = 0  # no adaptation step (scratch's steps stay empty: it trains by epochs)
    elif cell.arm == "scratch":
        row = _scratch(cfg, layout, state, cell, acfg, heldout)
    else:
        row = _adapt_cell(cfg, layout, state, cell, acfg, camera, heldout, videos)
    row["seconds"] = round(time.perf_counter() - t0, 2)
    return row


def _videos(cfg: StudyConfig, layout: StudyLayout, cell: Cell):
    """The episode video a cell writes (videos/cam<K>-<arm>-n<N>-episode_000_<outcome>.mp4 and a GIF), or None: the
    baseline system at the baseline camera and zero shot at every adapted camera, and each adaptation arm at the
    largest N, seed 0 (one closed-loop episode each: what a reader watches to see the drop and the recovery)."""
    from mjx_visuomotor.figures import video

    zero = cell.arm in (ZERO_SHOT, RANDOMIZED_ZERO_SHOT) and (cell.camera == 0 or cell.camera in cfg.adapted_cameras)
    adapted = cell.arm != "scratch" and cell.episodes == max(cfg.episodes) and cell.seed == 0
    if not (zero or adapted):
        return None
    title = f"{camera_label(cell.camera)}, {cell.arm}" + (f", N = {cell.episodes}" if cell.episodes else "")
    return video.EpisodeVideos(layout.videos, 1, title=title, prefix=f"cam{cell.camera}-{cell.arm}-n{cell.episodes}-")


def _adapt_cell(cfg: StudyConfig, layout: StudyLayout, state: dict, cell: Cell, acfg, camera, heldout,
                videos=None) -> dict:
    """A fine-tune / MAML cell: which baseline, which start and which rule the arm means (ARMS), on the new
    episodes every arm of this (camera, N, seed) shares (rendered once into work/)."""
    spec = SPECS[cell.arm]
    randomized = spec.baseline == "randomized"
    base = state["rbase" if randomized else "base"]
    meta_key = ("randomized" if randomized else "baseline") if cfg.cameras == "sampled" else cell.camera
    m = state["meta"].get(meta_key)
    loss = m.config.meta if m is not None else cfg.meta.meta
    acfg = dataclasses.replace(acfg, normalize=loss.normalize, action_weight=loss.action_weight)
    arm = "maml" if spec.start == "meta" else "finetune"
    if spec.rule == "inner" and (spec.start != "meta" or cfg.maml_rule == "inner"):
        acfg = dataclasses.replace(acfg, rule="inner")
    elif cfg.steps_grid and cell.episodes == cfg.steps_episodes:  # success against adaptation steps, one run
        acfg = dataclasses.replace(acfg, snapshots=tuple(k for k in cfg.steps_grid if k < acfg.steps))
    data_path = layout.work / f"adapt-cam{cell.camera}-n{cell.episodes}-s{cell.seed}.hdf5"
    res = adaptation.adapt(base, camera, acfg, arm=arm, meta_params=None if m is None else m.meta_params,
                           heldout=heldout, data_path=data_path, videos=videos, controls=cfg.controls)
    row = _adapt_row(cell, res)
    row.update(final_loss=res["loss_last"], loss_first=res["loss_first"])
    if cfg.extended_rows:  # fields a canonical study without a steps grid does not write (its CSV stays as it was)
        row.update(steps=res["steps"], rule=res["rule"], data_s=res.get("data_s"), data_reused=res["data_reused"],
                   compute_s=res.get("compute_s"),
                   compile_s=res.get("compile_s"),
                   snapshots=[{"steps": sn["steps"], **_metric_fields(sn), **_compute_share(res, sn["steps"])}
                              for sn in res["snapshots"]])
    return row


def _heldout(cfg: StudyConfig, layout: StudyLayout, state: dict, camera: int) -> pathlib.Path | None:
    """The baseline's held-out episodes at `camera` (a camera code), rendered once per study call into work/
    (every cell at that camera, of either baseline, scores on the same file: the same pixels whichever cell
    renders it)."""
    if camera not in state["heldout"]:
        layout.work.mkdir(parents=True, exist_ok=True)
        state["heldout"][camera] = state["base"].heldout_at(cfg.zero_shot_cameras[camera],
                                                            layout.work / f"heldout-cam{camera}.hdf5",
                                                            cfg.adapt.render_workers)
    return state["heldout"][camera]


def _scratch(cfg: StudyConfig, layout: StudyLayout, state: dict, cell: Cell, acfg, heldout) -> dict:
    """BC + DAgger from scratch at the new camera in work/ (resumed after an interruption), scored like the rest
    (`adaptation.scratch`)."""
    run = layout.work / f"scratch-cam{cell.camera}-n{cell.episodes}-s{cell.seed}"
    resume = (run / "config.json").is_file()
    if not resume and run.exists():
        shutil.rmtree(run)
    res = adaptation.scratch(state["base"], cfg.zero_shot_cameras[cell.camera], cell.episodes, cell.seed, run,
                             eval_episodes=acfg.eval_episodes, heldout=heldout, render_workers=acfg.render_workers,
                             rounds=cfg.scratch_rounds, epochs=cfg.scratch_epochs, train=cfg.train, resume=resume,
                             controls=cfg.controls)
    shutil.rmtree(run, ignore_errors=True)
    row = _adapt_row(cell, res)
    row["final_loss"] = res["final_loss"]
    return row


def _adapt_row(cell: Cell, res: dict) -> dict:
    """The result row of an `adaptation.adapt` result."""
    return _row(cell, _metric_fields(res))


def _metric_fields(res: dict) -> dict:
    """A scoring result's metrics (an arm's, or one of its snapshots') under the row's names."""
    return {"closed_loop_success": res["closed_loop_success"],
            "closed_loop_lo": res["closed_loop_ci95"][0], "closed_loop_hi": res["closed_loop_ci95"][1],
            "closed_loop_episodes": res["closed_loop_episodes"], "action_accuracy": res["action_accuracy"],
            "action_accuracy_lo": _at(res["action_accuracy_ci95"], 0),
            "action_accuracy_hi": _at(res["action_accuracy_ci95"], 1),
            "on_policy_accuracy": res["on_policy_accuracy"],
            "on_policy_lo": _at(res["on_policy_ci95"], 0), "on_policy_hi": _at(res["on_policy_ci95"], 1),
            **{k: v for name, c in res.get("controls", {}).items()
               for k, v in zip(scoring.control_fields(name), (c["success"], *c["ci95"]), strict=True)}}


def _compute_share(res: dict, steps: int) -> dict:
    """A snapshot's compute: its share of the run's steps (the steps are equal in cost; compile apart)."""
    if res.get("compute_s") is None or not res.get("steps"):
        return {}
    return {"compute_s": round(res["compute_s"] * steps / res["steps"], 3)}


def _at(pair, i):
    return None if pair is None else pair[i]


ROW_METRICS = ("closed_loop_success", "closed_loop_lo", "closed_loop_hi", "closed_loop_episodes", "action_accuracy",
               "action_accuracy_lo", "action_accuracy_hi", "on_policy_accuracy", "on_policy_lo", "on_policy_hi")


def _row(cell: Cell, metrics: dict) -> dict:
    """A result row: the cell, then its metrics in the results table's order."""
    return {"camera": cell.camera, "arm": cell.arm, "episodes": cell.episodes, "seed": cell.seed,
            **{k: metrics.get(k) for k in ROW_METRICS}, **{k: v for k, v in metrics.items() if k not in ROW_METRICS}}


def _write_cell(path: pathlib.Path, row: dict) -> None:
    from mjx_visuomotor.data import atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_text(path, json.dumps(row, indent=2) + "\n")


def _done_rows(layout: StudyLayout) -> list[dict]:
    """Every finished cell's row, in a fixed order (camera, arm, N, seed), whatever order they ran in."""
    rows = []
    if layout.cells.is_dir():
        for p in layout.cells.glob("*.json"):
            try:
                rows.append(json.loads(p.read_text()))
            except ValueError as e:
                raise ValueError(f"{p}: unreadable cell result ({e}); delete it to run the cell again") from None
    order = {a: i for i, a in enumerate(SPECS)}
    return sorted(rows, key=lambda r: (r["camera"], order.get(r["arm"], 99), r["episodes"], r["seed"]))
