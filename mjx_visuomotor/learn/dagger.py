"""Behaviour cloning, then DAgger: the baseline visuomotor policy at one external camera (the paper, section 3).

    state = dagger.train(dagger.TrainConfig(...), "runs/x/data")    # the algorithm; `app.baseline` runs it
                                                                    # in a run folder with checkpoints

Read top to bottom, one round at a time (round 0 is plain BC on expert demonstrations; rounds 1.. are DAgger):
  1. data: round 0 rolls the scripted expert out on `demos` object configurations; round r >= 1 rolls out the
     policy trained so far, executing the expert's action with probability beta(r) per env and step (imitation's
     DAgger; `LinearBeta` ramps 1 -> 0). Every visited state is stored with the expert's clean label, hand and
     external views rendered at every control step, one HDF5 file per round (`collect.collect`): the aggregate.
  2. train: `epochs` passes over the aggregate of all rounds so far (`data.DemoLoader` mixes the files),
     shuffled, minibatches of `batch_size`, random-shift augmentation, Adam (`step.make_train_step`). The
     parameters carry over from round to round.
  3. score: the paper's action accuracy on held-out expert episodes and closed-loop task success on held-out
     object configurations (`scoring.score`), both with Wilson 95% intervals.
  4. `on_round(state)`: the caller's hook after every round (the application layer checkpoints there).

Everything is seeded by `TrainConfig.seed` (stage seeds from `seeding`): object configurations, reset and
executed-action noise (streams keyed by round and episode id), parameter init, minibatch order (the loader's
epoch permutation), and augmentation keys; a `TrainState` saved after round r and passed back in continues as
an uninterrupted run would (tested). Plain BC at the same number of expert-labelled episodes is this loop with
`beta=ConstantBeta(1.0)`: every round then adds expert demonstrations instead of learner rollouts.

Files in `data_dir`: round_NNN.hdf5 (a round's episodes) and heldout.hdf5 (held-out expert episodes).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import time
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np

from mjx_visuomotor import cameras, configs, data, interrupt, progress as progressm, seeding
from mjx_visuomotor.learn import policy as policym
from mjx_visuomotor.sim import env as envm, tasks

SEED_MAX = seeding.STAGE_SEED_MAX
CAMERA_KEYS = {"hand": "hand", "external_0": "external_0"}  # batch key -> stored camera name in round files


# --- beta schedules (imitation's shape: a small callable round -> probability of executing the expert) -------
@dataclasses.dataclass(frozen=True)
class LinearBeta:
    """beta(r) = max(0, 1 - r / rampdown_rounds): round 0 is all expert, round >= rampdown_rounds all learner."""

    rampdown_rounds: int = 5

    def __post_init__(self):
        if isinstance(self.rampdown_rounds, bool) or not isinstance(self.rampdown_rounds, int) or \
                self.rampdown_rounds < 1:
            raise ValueError(f"LinearBeta.rampdown_rounds={self.rampdown_rounds!r} must be an int >= 1")

    def __call__(self, round: int) -> float:
        return float(min(1.0, max(0.0, 1.0 - round / self.rampdown_rounds)))


@dataclasses.dataclass(frozen=True)
class ConstantBeta:
    """beta(r) = value for r >= 1 (round 0 is always the expert's). value 1.0 = plain BC on more demos."""

    value: float = 1.0

    def __post_init__(self):
        v = self.value
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            raise ValueError(f"ConstantBeta.value={v!r} must be a number in [0, 1]")

    def __call__(self, round: int) -> float:
        return 1.0 if round == 0 else float(self.value)


BETA_SCHEDULES = {"linear": LinearBeta, "constant": ConstantBeta}
LR_SCHEDULES = ("constant", "cosine")  # TrainConfig.lr_schedule


def _int(name: str, v, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        raise ValueError(f"TrainConfig.{name}={v!r} must be an int >= {lo}" + (f" and <= {hi}" if hi else ""))
    return int(v)


def _num(name: str, v, lo: float, *, open_lo: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(v) or v < lo or \
            (open_lo and v == lo):
        raise ValueError(f"TrainConfig.{name}={v!r} must be a finite number {'>' if open_lo else '>='} {lo}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """BC + DAgger at one external camera. Defaults are the paper's numbers (6 rounds x 15 epochs, batch 250,
    ResNet-18 at width 64, 84 px); `presets` has the sizes that fit a CPU.

    rounds: training rounds, round 0 included (BC on `demos` expert episodes), each adding `episodes_per_round`
    rollouts. epochs: passes over the aggregate per round. beta: the DAgger schedule (see LinearBeta).
    action_noise: std (m) of noise on the executed xyz in every data rollout (labels stay clean).
    shift: random-shift augmentation (px). heldout_episodes: expert episodes for the action-accuracy metric;
    lr_schedule: "constant", or "cosine" (from learning_rate to 1% of it over `total_steps`, across rounds).
    eval_episodes: closed-loop episodes (held-out object configurations; 0 = skip), after every round when
    eval_every_round, else after the last. keep_checkpoints: newest round checkpoints kept (None = all).
    camera_distribution: camera randomisation, every training episode (demos and DAgger rollouts) seen from its own
    external camera drawn from this distribution; `camera` stays the one held-out data and closed loop are scored at.
    """

    policy: policym.PolicyConfig = policym.PolicyConfig()  # noqa: RUF009 - frozen
    image_size: int = 84
    camera: cameras.CameraConfig = cameras.BASELINE  # noqa: RUF009 - frozen
    demos: int = 20
    rounds: int = 6
    episodes_per_round: int = 20
    epochs: int = 15
    batch_size: int = 250
    learning_rate: float = 1e-3
    lr_schedule: str = "constant"
    grad_clip: float | None = 1.0
    weight_decay: float = 0.0
    shift: int = 4
    beta: LinearBeta | ConstantBeta = LinearBeta(5)  # noqa: RUF009 - frozen
    action_noise: float = 0.0
    tolerance: float = 0.02
    heldout_episodes: int = 10
    eval_episodes: int = 100
    eval_every_round: bool = True
    seed: int = 0
    env: envm.EnvConfig = envm.EnvConfig()  # noqa: RUF009 - frozen
    rollout_batch: int = 32
    render_workers: int | str = "auto"
    keep_checkpoints: int | None = None
    camera_distribution: cameras.CameraDistribution | None = None

    def __post_init__(self):
        if not isinstance(self.policy, policym.PolicyConfig):
            raise ValueError(f"TrainConfig.policy must be a policy.PolicyConfig, got {type(self.policy).__name__}")
        if not isinstance(self.camera, cameras.CameraConfig):
            raise ValueError(f"TrainConfig.camera must be a cameras.CameraConfig, got {type(self.camera).__name__}")
        if self.camera_distribution is not None and not isinstance(self.camera_distribution,
                                                                   cameras.CameraDistribution):
            raise ValueError(f"TrainConfig.camera_distribution must be None or a cameras.CameraDistribution, got "
                             f"{type(self.camera_distribution).__name__}")
        if not isinstance(self.env, envm.EnvConfig):
            raise ValueError(f"TrainConfig.env must be an env.EnvConfig, got {type(self.env).__name__}")
        if not isinstance(self.beta, (LinearBeta, ConstantBeta)):
            raise ValueError(f"TrainConfig.beta must be a LinearBeta or ConstantBeta, got {self.beta!r}")
        _int("image_size", self.image_size, 32, 512)
        if self.policy.image_size not in (None, self.image_size):
            raise ValueError(f"TrainConfig.policy.image_size={self.policy.image_size} but TrainConfig.image_size="
                             f"{self.image_size}: the policy is trained on the frames it sees (leave it None)")
        for name in ("demos", "rounds", "epochs", "batch_size", "rollout_batch", "heldout_episodes"):
            _int(name, getattr(self, name), 1)
        _int("episodes_per_round", self.episodes_per_round, 0)
        _int("eval_episodes", self.eval_episodes, 0)
        _int("shift", self.shift, 0, 32)
        _int("seed", self.seed, 0, SEED_MAX)
        _num("learning_rate", self.learning_rate, 0.0, open_lo=True)
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"TrainConfig.lr_schedule={self.lr_schedule!r} must be one of {list(LR_SCHEDULES)}")
        _num("weight_decay", self.weight_decay, 0.0)
        _num("tolerance", self.tolerance, 0.0, open_lo=True)
        if self.grad_clip is not None:
            _num("grad_clip", self.grad_clip, 0.0, open_lo=True)
        if not 0 <= self.action_noise <= 0.1:
            raise ValueError(f"TrainConfig.action_noise={self.action_noise!r} must be in [0, 0.1] m")
        if self.rounds > 1 and self.episodes_per_round == 0:
            raise ValueError(f"TrainConfig.rounds={self.rounds} with episodes_per_round=0: DAgger rounds would add "
                             f"no data")
        if self.keep_checkpoints is not None:
            _int("keep_checkpoints", self.keep_checkpoints, 1)
        if not isinstance(self.eval_every_round, bool):
            raise ValueError(f"TrainConfig.eval_every_round={self.eval_every_round!r} must be a bool")
        samples = self.demos * self.env.episode_length
        if samples < self.batch_size:
            raise ValueError(f"TrainConfig: round 0 has {self.demos} demos x {self.env.episode_length} steps = "
                             f"{samples} samples, fewer than batch_size={self.batch_size} (no full batch to train on)")
        names = [k for k, _ in self.policy.cameras]
        if any(k not in CAMERA_KEYS for k in names):
            raise ValueError(f"TrainConfig: the policy reads cameras {names}; training records 'hand' and "
                                 f"'external_0' (the one external camera)")
        if self.camera_distribution is not None and CAMERA_KEYS["external_0"] not in names:
            raise ValueError(f"TrainConfig: camera randomisation varies the external camera, but the policy reads only "
                             f"{names}")

    @property
    def total_steps(self) -> int:
        """Adam steps over the whole run: round r trains `epochs` epochs of full batches over its aggregate
        (episodes of `env.episode_length` steps). The cosine schedule decays over this many."""
        return sum(self.epochs * (round_slice(self, r).stop * self.env.episode_length // self.batch_size)
                   for r in range(self.rounds))

    @property
    def total_episodes(self) -> int:
        """Training episodes over the whole run (all labelled by the expert)."""
        return self.demos + (self.rounds - 1) * self.episodes_per_round

    def to_dict(self) -> dict:
        """JSON values; `config_from_dict` inverts it."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["policy"] = policym.config_to_dict(self.policy)
        d["camera"] = self.camera.to_dict()
        d["env"] = {k: v for k, v in _plain(self.env).items() if k != "task" or v != tasks.LEGACY}  # (EnvConfig)
        d["beta"] = {"schedule": next(k for k, c in BETA_SCHEDULES.items() if isinstance(self.beta, c)),
                     **dataclasses.asdict(self.beta)}
        if self.lr_schedule == "constant":  # written only when set, so configs saved before the field still match
            del d["lr_schedule"]
        if self.camera_distribution is None:  # likewise
            del d["camera_distribution"]
        else:
            d["camera_distribution"] = self.camera_distribution.to_dict()
        return d


def _plain(x):
    if dataclasses.is_dataclass(x):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, tuple):
        return [_plain(v) for v in x]
    return x


def config_from_dict(d: Mapping) -> TrainConfig:
    """A TrainConfig from `TrainConfig.to_dict()` output (e.g. a run folder's config.json)."""
    kw = configs.json_fields(d, TrainConfig, "a train config")
    if "policy" in kw:
        kw["policy"] = policym.config_from_dict(kw["policy"])
    if "camera" in kw:
        kw["camera"] = cameras.CameraConfig.from_dict(kw["camera"])
    if kw.get("camera_distribution") is not None:
        kw["camera_distribution"] = cameras.CameraDistribution.from_dict(kw["camera_distribution"])
    if "env" in kw:
        kw["env"] = _env_from_dict(kw["env"])
    if "beta" in kw:
        b = dict(kw["beta"])
        kind = b.pop("schedule", None)
        if kind not in BETA_SCHEDULES:
            raise ValueError(f"train config beta.schedule={kind!r} must be one of {sorted(BETA_SCHEDULES)}")
        kw["beta"] = BETA_SCHEDULES[kind](**b)
    return TrainConfig(**kw)


def _env_from_dict(d: Mapping) -> envm.EnvConfig:
    from mjx_visuomotor.sim import controller, scene

    kw = dict(d)
    if "scene" in kw:
        kw["scene"] = scene.SceneConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in kw["scene"].items()})
    if "controller" in kw:
        kw["controller"] = controller.ControllerConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in kw["controller"].items()})
    return envm.EnvConfig(**kw)


# --- seeds and object configurations -------------------------------------------------------------------------
def train_object_configs(cfg: TrainConfig) -> np.ndarray:
    """(total_episodes, 5): round 0 takes the first `demos`, round r the next `episodes_per_round`."""
    from mjx_visuomotor.sim import objects

    return objects.sample_object_configs(cfg.seed, cfg.total_episodes)


def round_slice(cfg: TrainConfig, r: int) -> slice:
    if r == 0:
        return slice(0, cfg.demos)
    start = cfg.demos + (r - 1) * cfg.episodes_per_round
    return slice(start, start + cfg.episodes_per_round)


def randomisation(cfg: TrainConfig, seed: int | None = None) -> cameras.CameraDistribution:
    """The camera randomisation of a baseline trained with `cfg` (and `seed`, default cfg's): the default sampling
    box around its camera, drawn from the training-camera stage's seed (never a meta-training or test camera)."""
    return cameras.CameraDistribution(cfg.camera, cameras.CameraRanges(),
                                      seeding.stage_seed(cfg.seed if seed is None else seed, seeding.Stage.TRAIN_CAMERAS))


def heldout_seed(cfg: TrainConfig) -> int:
    return seeding.stage_seed(cfg.seed, seeding.Stage.HELDOUT)


def eval_seed(cfg: TrainConfig) -> int:
    return seeding.stage_seed(cfg.seed, seeding.Stage.EVAL)


def eval_object_configs(cfg: TrainConfig, n: int | None = None) -> np.ndarray:
    """Held-out closed-loop configurations: their own seed, never used for training data."""
    from mjx_visuomotor.sim import objects

    return objects.sample_object_configs(eval_seed(cfg), cfg.eval_episodes if n is None else n)


# --- the loop -----------------------------------------------------------------------------------------------
METRIC_FIELDS = ["round", "beta", "episodes", "expert_labelled_episodes", "samples", "epochs", "steps", "train_loss",
                 "train_xyz_error_m", "train_gripper_accuracy", "action_accuracy", "action_accuracy_lo",
                 "action_accuracy_hi", "closed_loop_success", "closed_loop_lo", "closed_loop_hi",
                 "closed_loop_episodes", "closed_loop_lifted", "on_policy_accuracy", "on_policy_lo", "on_policy_hi",
                 "rollout_success", "rollout_expert_fraction", "collect_s", "train_s", "eval_s", "step_ms",
                 "compile_s"]  # one row per round (metrics.csv)


def round_progress(cfg: TrainConfig) -> list[float]:
    """The fraction of a run's training work done after each round (round r trains on the first
    round_slice(r).stop episodes for `epochs` epochs): what a caller's progress bar can show between rounds."""
    work = np.cumsum([round_slice(cfg, r).stop for r in range(cfg.rounds)], dtype=np.float64)
    return list(work / work[-1])


def round_file(data_dir: str | os.PathLike, r: int) -> pathlib.Path:
    """Round r's episodes in `data_dir`."""
    return pathlib.Path(data_dir) / f"round_{r:03d}.hdf5"


def heldout_file(data_dir: str | os.PathLike) -> pathlib.Path:
    """The held-out expert episodes (action accuracy) in `data_dir`."""
    return pathlib.Path(data_dir) / "heldout.hdf5"


class TrainState(NamedTuple):
    """What carries over between rounds: the parameters, Adam's state, the metrics rows so far and the next
    round to run (`rounds` when the run is done)."""

    params: Any
    opt_state: Any
    history: list
    next_round: int


def make_optimizer(cfg: TrainConfig):
    from mjx_visuomotor.learn import step as stepm

    return stepm.make_optimizer(cfg.learning_rate, grad_clip=cfg.grad_clip, weight_decay=cfg.weight_decay,
                                decay_steps=cfg.total_steps if cfg.lr_schedule == "cosine" else None)


def _keys(cfg: TrainConfig):
    """(init key, training key) of a run: PRNGKey(seed) split in two."""
    import jax

    return jax.random.split(jax.random.PRNGKey(cfg.seed))


def init_state(cfg: TrainConfig) -> TrainState:
    """Round 0's start: freshly initialised parameters and optimiser state (also the structure to restore a
    checkpoint into)."""
    params = policym.init(_keys(cfg)[0], cfg.policy, cfg.image_size)
    return TrainState(params, make_optimizer(cfg).init(params), [], 0)


def train(cfg: TrainConfig, data_dir: str | os.PathLike, state: TrainState | None = None, *, progress: bool = True,
          log: Callable[[str], None] | None = print,
          on_round: Callable[[TrainState], None] | None = None,
          on_step: Callable[[int, int, dict], None] | None = None) -> TrainState:
    """Run rounds state.next_round .. cfg.rounds - 1 (all of them from `init_state` when state is None), keeping
    the aggregate in `data_dir` (a round file already complete there is reused: it was written by the same
    parameters before an interruption). on_round(state) is called after every round; on_step(round, step in the
    round, {loss, xyz_error_m, gripper_accuracy}) every `STEP_EVERY` training steps. Returns the final state."""
    from mjx_visuomotor import collect, render
    from mjx_visuomotor.learn import scoring, step as stepm

    say = log or (lambda _: None)
    state = init_state(cfg) if state is None else state
    if state.next_round >= cfg.rounds:
        return state
    params, opt_state, history = state.params, state.opt_state, list(state.history)
    train_step = stepm.make_train_step(cfg.policy, make_optimizer(cfg), cfg.shift)
    k_train = _keys(cfg)[1]
    heldout = heldout_file(data_dir)
    env = envm.make_env(cfg.env)
    renderer = render.Renderer(env.model, cfg.image_size, cfg.image_size, workers=cfg.render_workers,
                               max_batch=cfg.rollout_batch, max_cameras=1)
    act = policym.make_act(cfg.policy)
    configs = train_object_configs(cfg)
    ccfg = collect.CollectConfig(image_size=cfg.image_size, action_noise=cfg.action_noise, seed=cfg.seed,
                                 render_workers=cfg.render_workers, batch_size=cfg.rollout_batch)
    try:
        if not data.is_complete(heldout, cfg.heldout_episodes):
            say(f"held-out expert episodes for action accuracy: {cfg.heldout_episodes}")
            from mjx_visuomotor.sim import objects

            collect.collect(heldout, objects.sample_object_configs(heldout_seed(cfg), cfg.heldout_episodes),
                            [cfg.camera], cfg.env, dataclasses.replace(ccfg, seed=heldout_seed(cfg)),
                            overwrite=True, progress=progress, env=env, renderer=renderer)
        eval_configs = eval_object_configs(cfg)
        for r in range(state.next_round, cfg.rounds):
            row: dict[str, Any] = {"round": r, "beta": cfg.beta(r)}
            # 1. data: the expert (round 0) or the learner/expert mix, labelled by the expert at every state
            t0 = time.perf_counter()
            path, sl = round_file(data_dir, r), round_slice(cfg, r)
            n_new = sl.stop - sl.start
            if data.is_complete(path, n_new):
                say(f"round {r}: reusing {path} (written before the interruption, by the same parameters)")
                info = collect_summary(path)
            else:
                what = "expert demonstrations" if row["beta"] == 1 else f"DAgger rollouts at beta={row['beta']:.2f}"
                say(f"round {r}: {what} x {n_new}")
                learner = {} if row["beta"] == 1 else {"policy": act, "params": params, "beta": row["beta"]}
                info = collect.collect(path, configs[sl], [cfg.camera_distribution or cfg.camera], cfg.env, ccfg,
                                       object_config_ids=list(range(sl.start, sl.stop)), dagger_round=r,
                                       overwrite=True, progress=progress, env=env, renderer=renderer, **learner)
            row["rollout_success"] = info["success_rate"]
            row["rollout_expert_fraction"] = info["expert_fraction"]
            row["collect_s"] = time.perf_counter() - t0

            # 2. train on the aggregate of rounds 0..r
            t0 = time.perf_counter()
            files = [round_file(data_dir, k) for k in range(r + 1)]
            params, opt_state, fit = fit_round(cfg, train_step, params, opt_state, files, r, k_train, progress,
                                               on_step)
            row.update(fit)
            row["episodes"] = sl.stop
            row["expert_labelled_episodes"] = sl.stop
            row["train_s"] = time.perf_counter() - t0

            # 3. score: both metrics, at the training camera
            t0 = time.perf_counter()
            closed_loop = cfg.eval_episodes and (cfg.eval_every_round or r == cfg.rounds - 1)
            result = scoring.score(params, cfg.policy, cfg.camera, heldout=heldout,
                                   object_configs=eval_configs if closed_loop else None, seed=eval_seed(cfg),
                                   env=env, renderer=renderer, accuracy_batch=cfg.batch_size,
                                   rollout_batch=cfg.rollout_batch, image_size=cfg.image_size,
                                   tolerance=cfg.tolerance, progress=progress)
            row.update({k: v for k, v in result.to_row().items() if v is not None})
            row["eval_s"] = time.perf_counter() - t0
            history.append({k: json_num(v) for k, v in row.items()})
            say(_round_line(row))
            state = TrainState(params, opt_state, history, r + 1)
            if on_round is not None:
                on_round(state)
            interrupt.check()
    finally:
        renderer.close()
        if hasattr(env, "close"):
            env.close()
    return state


STEP_EVERY = 10  # training steps between on_step calls (and progress-bar losses): each reads the loss back


def fit_round(cfg: TrainConfig, train_step, params, opt_state, files, r: int, k_train, progress: bool,
              on_step: Callable[[int, int, dict], None] | None = None):
    """`cfg.epochs` epochs over the aggregate: returns (params, opt_state, row fields)."""
    import jax

    read = {k for k, _ in cfg.policy.cameras}  # load only the views the policy reads (a hand-only one: no external)
    loader = data.DemoLoader(files, cameras={k: v for k, v in CAMERA_KEYS.items() if k in read},
                             batch_size=cfg.batch_size, seed=cfg.seed,
                             drop_last=True, resolution=cfg.image_size)
    bar = progressm.bar(cfg.epochs * len(loader), f"round {r} train", enabled=progress, leave=False)
    compile_s, last_metrics, t_warm, n_warm = 0.0, [], None, 0
    try:
        for e in range(cfg.epochs):
            g = r * cfg.epochs + e  # global epoch: the loader's permutation and the augmentation keys
            k_epoch = jax.random.fold_in(k_train, g)
            epoch_metrics = []
            for i, batch in enumerate(loader.epoch(g)):
                t0 = time.perf_counter()
                params, opt_state, m = train_step(params, opt_state, batch, jax.random.fold_in(k_epoch, i))
                epoch_metrics.append(m)
                if i == 0 and e == 0:
                    jax.block_until_ready(m)
                    compile_s = time.perf_counter() - t0
                    t_warm = time.perf_counter()  # steps are dispatched asynchronously: time them as a whole
                else:
                    n_warm += 1
                k = e * len(loader) + i
                if k % STEP_EVERY == 0 and (bar is not None or on_step is not None):
                    values = {name: float(m[name]) for name in ("loss", "xyz_error_m", "gripper_accuracy")}
                    if bar is not None:
                        bar.set_postfix(loss=f"{values['loss']:.4f}")
                    if on_step is not None:
                        on_step(r, k, values)
                if bar is not None:
                    bar.update(1)
                interrupt.check()
            _check_finite(epoch_metrics, r, e)
            last_metrics = epoch_metrics
        jax.block_until_ready(params)
        warm_s = time.perf_counter() - t_warm if t_warm is not None else 0.0
    finally:
        if bar is not None:
            bar.close()
        samples = loader.num_samples
        loader.close()
    mean = {k: float(np.mean([float(m[k]) for m in last_metrics])) for k in last_metrics[0]}
    steps = cfg.epochs * (samples // cfg.batch_size)
    return params, opt_state, {"samples": samples, "epochs": cfg.epochs, "steps": steps,
                               "train_loss": mean["loss"], "train_xyz_error_m": mean["xyz_error_m"],
                               "train_gripper_accuracy": mean["gripper_accuracy"],
                               # wall time per step after the first (compile) one, loading included
                               "step_ms": 1000 * warm_s / n_warm if n_warm else float("nan"),
                               "compile_s": compile_s}


def _check_finite(epoch_metrics: list, r: int, e: int) -> None:
    """Stop at the first non-finite training loss of an epoch, naming where; nothing of this round is saved, so
    the run folder keeps the previous round's checkpoint (the last good one)."""
    for i, m in enumerate(epoch_metrics):
        v = float(m["loss"])
        if not math.isfinite(v):
            raise FloatingPointError(f"training round {r}, epoch {e}, step {i}: the loss is {v} (a parameter or "
                                     f"gradient overflowed); nothing of round {r} was saved, the last good "
                                     f"checkpoint is round {r - 1}" if r else
                                     f"training round 0, epoch {e}, step {i}: the loss is {v} (a parameter or "
                                     f"gradient overflowed); no checkpoint was written")


def collect_summary(path: pathlib.Path) -> dict:
    """The success rate of a stored round file (its expert fraction is not stored: None)."""
    return {"success_rate": data.dataset_summary(path)["success_rate"],
            "expert_fraction": None}


def json_num(v):
    """A plain JSON number: numpy scalars as Python ones, non-finite floats as None."""
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _round_line(row: dict) -> str:
    parts = [f"round {row['round']}: {row['episodes']} episodes ({row['samples']} samples)",
             f"loss {row['train_loss']:.4f}", f"action accuracy {row['action_accuracy']:.3f}"]
    if "closed_loop_success" in row:
        parts.append(f"closed-loop success {row['closed_loop_success']:.2f} "
                     f"[{row['closed_loop_lo']:.2f}, {row['closed_loop_hi']:.2f}]")
    parts.append(f"step {row['step_ms']:.0f} ms")
    return ", ".join(parts)
