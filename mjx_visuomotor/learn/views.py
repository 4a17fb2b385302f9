"""The same states seen from several external cameras, in memory: what camera adaptation trains on.

    views = ViewSet.load("meta/data/views.hdf5")            # collect.rerender output: external_0..external_{C-1}
    tg = targets(params, cfg, views, baseline=0)            # baseline features, computed once
    tasks, cams = sample_tasks(rng, views, tg, [1, 2, 3], meta_batch=4, support=32, query=32)

A file holds episodes (one object configuration each) of baseline trajectories, every external camera rendered
from the same stored simulator states (`collect.rerender`), plus the hand view. `targets` runs the frozen
baseline policy's encoders once over the baseline camera's images (and the hand images), so no step of
meta-training or adaptation ever re-encodes them. A task's support and query sets come from disjoint halves of
the episodes (object configurations), as in the paper's support/query split.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_visuomotor import cameras, data, observation
from mjx_visuomotor.learn import meta, nets
from mjx_visuomotor.learn import policy as policym

FEATURE_SCALE_EPS = 1e-3  # floor of the per-dimension feature std used by MetaConfig.normalize


@dataclasses.dataclass(frozen=True)
class ViewSet:
    """N states x C external cameras. images (C, N, H, W, 3) uint8; hand (N, H, W, 3) uint8; ee_pos (N, 3);
    gripper (N, 1); actions (N, 4) the expert's labels; episode (N,) the episode (object configuration) of
    each state; camera_configs: the C external cameras, in image order."""

    images: np.ndarray
    hand: np.ndarray
    ee_pos: np.ndarray
    gripper: np.ndarray
    actions: np.ndarray
    episode: np.ndarray
    camera_configs: tuple[cameras.CameraConfig, ...]
    path: str = ""
    states: np.ndarray | None = None  # (N, S) simulator state vectors: to render the states from other cameras

    @property
    def num_states(self) -> int:
        return int(self.episode.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.episode.max()) + 1 if self.num_states else 0

    @property
    def image_size(self) -> int:
        return int(self.images.shape[2])

    def camera_index(self, config: cameras.CameraConfig) -> int:
        """Index of the external camera equal to `config` (ValueError listing the file's cameras if none)."""
        for i, c in enumerate(self.camera_configs):
            if np.allclose(c.as_array(), config.as_array(), atol=1e-6):
                return i
        have = "; ".join(_short(c) for c in self.camera_configs)
        raise ValueError(f"{self.path or 'the view set'}: no external camera {_short(config)} (it has: {have})")

    @classmethod
    def load(cls, path, *, episodes: Sequence[int] | None = None) -> ViewSet:
        """Every external camera of a dataset (names external_0, external_1, ...), in name order."""
        info = data.validate_dataset(path)
        names = sorted((c for c in info.cameras if observation.external_index(c) is not None),
                       key=observation.external_index)
        if not names or observation.HAND not in info.cameras:
            raise data.DatasetError(f"{path}: a view set needs the hand view and at least one external camera "
                                    f"(it has {list(info.cameras)})")
        sizes = {info.image_shapes[c] for c in names} | {info.image_shapes[observation.HAND]}
        if len(sizes) != 1:
            raise data.DatasetError(f"{path}: its cameras have different frame sizes {sorted(sizes)}")
        configs = tuple(cameras.CameraConfig.from_dict({k: v for k, v in info.camera_configs[c].items()
                                                        if k not in ("height", "width")}) for c in names)
        ids = range(info.num_episodes) if episodes is None else list(episodes)
        imgs, hand, low, ep = [[] for _ in names], [], {"ee_pos": [], "gripper": [], "actions": [], "states": []}, []
        with data.open_dataset(path) as f:
            for j, i in enumerate(ids):
                e = data.read_episode(f, i, cameras=[*names, observation.HAND])
                for c, name in enumerate(names):
                    imgs[c].append(e.images[name])
                hand.append(e.images[observation.HAND])
                for k in low:
                    low[k].append(getattr(e, k))
                ep.append(np.full(e.ee_pos.shape[0], j, np.int32))
        return cls(images=np.stack([np.concatenate(x) for x in imgs]), hand=np.concatenate(hand),
                   ee_pos=np.concatenate(low["ee_pos"]), gripper=np.concatenate(low["gripper"]),
                   actions=np.concatenate(low["actions"]), episode=np.concatenate(ep), camera_configs=configs,
                   path=str(path), states=np.concatenate(low["states"]))


def _short(c: cameras.CameraConfig) -> str:
    return f"az {c.azimuth:g} el {c.elevation:g} dist {c.distance:g} fovy {c.fovy:g}"


# --- baseline features, once per dataset ---------------------------------------------------------------------
@functools.lru_cache(maxsize=16)
def _jitted_encode(ecfg: nets.EncoderConfig):
    return jax.jit(lambda variables, images: nets.apply(variables, images, ecfg))


@functools.lru_cache(maxsize=16)
def _jitted_head(cfg: policym.PolicyConfig):
    return jax.jit(lambda head, feats, obs: policym.head_outputs(head, feats, obs, cfg))


def encode(variables: dict, ecfg: nets.EncoderConfig, images: np.ndarray, batch: int = 256) -> np.ndarray:
    """(N, D) float32 features of (N, H, W, 3) images, `batch` at a time (the last batch padded: one compile)."""
    fn, out = _jitted_encode(ecfg), []
    for s in range(0, len(images), batch):
        chunk = images[s:s + batch]
        pad = batch - len(chunk)
        if pad:
            chunk = np.concatenate([chunk, np.zeros((pad, *chunk.shape[1:]), chunk.dtype)])
        out.append(np.asarray(fn(variables, chunk))[:batch - pad])
    return np.concatenate(out) if out else np.zeros((0, ecfg.feature_dim), np.float32)


def targets(params: dict, cfg: policym.PolicyConfig, views: ViewSet, baseline: int = 0) -> dict:
    """The frozen baseline policy's view of the states: {"target" (N, D) external features at camera
    `baseline`, "other_features" {key: (N, D_k)} (the hand encoder's), "target_action" (N, 4) head output on
    them, "feature_scale" (D,) per-dimension std of target (floored)}."""
    key = meta.external_key(cfg)
    ext = encode(params["encoders"][meta.ADAPTED], cfg.encoder_config(meta.ADAPTED), views.images[baseline])
    others = {}
    for k, name in cfg.cameras:
        if k == key:
            continue
        if k != observation.HAND:
            raise ValueError(f"camera adaptation supports a hand camera beside the adapted one; this policy also "
                             f"reads {k!r}")
        others[k] = encode(params["encoders"][name], cfg.encoder_config(name), views.hand)
    feats = [ext if k == key else others[k] for k, _ in cfg.cameras]
    obs = {"ee_pos": views.ee_pos, "gripper": views.gripper}
    action = np.asarray(_jitted_head(cfg)(params["head"], feats, obs))
    scale = np.maximum(ext.std(axis=0), FEATURE_SCALE_EPS).astype(np.float32)
    return {"target": ext, "other_features": others, "target_action": action, "feature_scale": scale}


# --- batches and tasks ---------------------------------------------------------------------------------------
def batch(views: ViewSet, tg: dict, camera: int, idx: np.ndarray, *, action: bool = False) -> dict:
    """The loss batch (see `meta.view_loss`) of states idx (B,) seen from external camera `camera`."""
    out = {"images": views.images[camera][idx], "target": tg["target"][idx]}
    if action:
        out.update(ee_pos=views.ee_pos[idx], gripper=views.gripper[idx], target_action=tg["target_action"][idx],
                   other_features={k: v[idx] for k, v in tg["other_features"].items()})
    return out


def _episode_states(views: ViewSet) -> list[np.ndarray]:
    return [np.flatnonzero(views.episode == e) for e in range(views.num_episodes)]


def sample_indices(rng: np.random.Generator, pool: np.ndarray, n: int) -> np.ndarray:
    """n state indices drawn from pool (without replacement when it is big enough)."""
    return rng.choice(pool, size=n, replace=len(pool) < n)


def split_episodes(rng: np.random.Generator, num_episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """A random half of the episodes (support) and the rest (query); needs >= 2 episodes."""
    if num_episodes < 2:
        raise ValueError(f"a support/query split needs at least 2 episodes (object configurations), got "
                         f"{num_episodes}")
    perm = rng.permutation(num_episodes)
    half = num_episodes // 2
    return perm[:half], perm[half:]


def sample_tasks(rng: np.random.Generator, views: ViewSet, tg: dict, cameras_: Sequence[int], meta_batch: int,
                 support: int, query: int, *, action: bool = False, rows: Sequence[int] | None = None) -> dict:
    """(meta-batch, cameras drawn): the meta-batch is {"support": batch, "query": batch} with a leading task axis
    (T = meta_batch); each task is one of `cameras_` (drawn without replacement while there are enough), its
    support and query states from disjoint random halves of the episodes. rows: build only these tasks (one
    process's share, `meta.process_rows`); the draws are those of the whole meta-batch, so every process agrees."""
    cams = list(cameras_)
    if not cams:
        raise ValueError("sample_tasks: no cameras to draw tasks from")
    per_episode = _episode_states(views)
    chosen = rng.choice(cams, size=meta_batch, replace=meta_batch > len(cams))
    keep = set(range(meta_batch) if rows is None else (int(r) for r in rows))
    tasks = []
    for t, c in enumerate(chosen):
        sup, qry = split_episodes(rng, views.num_episodes)
        s_idx = sample_indices(rng, np.concatenate([per_episode[e] for e in sup]), support)
        q_idx = sample_indices(rng, np.concatenate([per_episode[e] for e in qry]), query)
        if t in keep:
            tasks.append({"support": batch(views, tg, int(c), s_idx, action=action),
                          "query": batch(views, tg, int(c), q_idx, action=action)})
    return jax.tree.map(lambda *xs: np.stack(xs), *tasks), [int(c) for c in chosen]


def sample_rendered_tasks(rng: np.random.Generator, views: ViewSet, tg: dict, renderer, task_cameras: Sequence,
                          support: int, query: int, *, action: bool = False,
                          rows: Sequence[int] | None = None) -> dict:
    """The meta-batch of `sample_tasks` for cameras that are not in the view set (a fresh draw from a camera
    distribution): task t is camera task_cameras[t], its support and query states from disjoint random halves of the
    episodes, rendered from the stored states in one `renderer` call (each state from its task's camera). rows:
    draw for every task, render and build only these (one process's share)."""
    if views.states is None:
        raise ValueError(f"{views.path or 'the view set'} holds no state vectors to render other cameras from")
    per_episode = _episode_states(views)
    picks = []
    for _ in task_cameras:
        sup, qry = split_episodes(rng, views.num_episodes)
        picks.append((sample_indices(rng, np.concatenate([per_episode[e] for e in sup]), support),
                      sample_indices(rng, np.concatenate([per_episode[e] for e in qry]), query)))
    rows = list(range(len(task_cameras))) if rows is None else [int(r) for r in rows]
    per_task, parts = support + query, []
    # Each run of consecutive rows is rendered where the whole meta-batch has it (a tile's edge pixels depend on
    # its place in the sheet), so a process's share is the whole batch's rows bit for bit.
    for run in np.split(np.asarray(rows), np.flatnonzero(np.diff(rows) != 1) + 1):
        idx = np.concatenate([np.concatenate(picks[r]) for r in run])
        cams = np.repeat(cameras.stack_configs([task_cameras[r] for r in run])[:, None], per_task, axis=0)
        parts.append(renderer.render(views.states[idx], cams, include_hand=False,
                                     first_state=int(run[0]) * per_task)["external"][:, 0])
    images = np.concatenate(parts)
    picks = [picks[r] for r in rows]
    tasks = []
    for t, (s_idx, q_idx) in enumerate(picks):
        block = images[t * (support + query):(t + 1) * (support + query)]
        tasks.append({"support": _with_images(batch(views, tg, 0, s_idx, action=action), block[:support]),
                      "query": _with_images(batch(views, tg, 0, q_idx, action=action), block[support:])})
    return jax.tree.map(lambda *xs: np.stack(xs), *tasks)


def _with_images(b: dict, images: np.ndarray) -> dict:
    return {**b, "images": images}


def to_device(tree):
    """numpy leaves -> jax arrays (one transfer per leaf)."""
    return jax.tree.map(jnp.asarray, tree)
