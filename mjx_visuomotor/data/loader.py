"""`DemoLoader`: seeded, shuffled minibatches over every step of one or more dataset files."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence

import h5py
import numpy as np

from mjx_visuomotor.data.read import _inspect, _open_h5
from mjx_visuomotor.data.schema import *  # noqa: F403 - the layout names
from mjx_visuomotor.data.schema import _is_int


class DemoLoader:
    """Seeded, shuffled minibatches over every step of every demo of one or more files.

    Batches are dicts of JAX arrays: ``images`` {camera: (B, H, W, 3) uint8}, ``ee_pos``
    (B, 3), ``gripper`` (B, 1), ``actions`` (B, 4) (the expert labels). The index of
    (file, demo, t) and the small low-dim arrays (32 bytes per step) are held in memory.
    Images are read per batch, sorted by demo and t so that each run of consecutive frames is
    one h5py read (one chunk per frame), unless the images of the chosen cameras total at most `cache_bytes`, in which case
    they are loaded into RAM once (`cache_bytes=0` turns this off). Files stay open
    read-only until `close()`; a file replaced by an append meanwhile is not seen.

    Epoch k's order is a permutation seeded by (seed, k): the same seed gives the same order,
    different epochs give different orders. `epoch(k)` iterates epoch k; iterating the loader
    itself runs epochs 0, 1, 2, ... in turn. With `drop_last` the last partial batch is
    dropped (constant shapes for jit); otherwise it is yielded smaller. `rounds` keeps only
    demos of those DAgger rounds. Not thread-safe.
    """

    def __init__(self, paths: str | os.PathLike | Sequence[str | os.PathLike], cameras: Sequence[str],
                 batch_size: int, seed: int, *, drop_last: bool = False, cache_bytes: int = DEFAULT_CACHE_BYTES,
                 rounds: Iterable[int] | None = None):
        if isinstance(paths, (str, os.PathLike)):
            paths = [paths]
        self.paths = [os.fspath(p) for p in paths]
        self.cameras = tuple(cameras)
        if not self.paths:
            raise ValueError("DemoLoader needs at least one path")
        if not _is_int(batch_size) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        if not _is_int(seed) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        self.batch_size, self.seed, self.drop_last = int(batch_size), int(seed), drop_last
        wanted_rounds = None if rounds is None else set(rounds)
        self._files: list[h5py.File] = []
        try:
            self._build_index(wanted_rounds)
            self.image_bytes = self.num_samples * sum(int(np.prod(s)) for s in self.image_shapes.values())
            self.cached = self.image_bytes <= cache_bytes
            self._cache = self._load_image_cache() if self.cached else None
        except BaseException:
            self.close()
            raise
        self._next_epoch = 0

    def _build_index(self, wanted_rounds: set | None) -> None:
        file_idx, demo_idx, t_idx, low_dim = [], [], [], {EE_POS: [], GRIPPER: [], ACTIONS: []}
        self.image_shapes: dict[str, tuple] = {}
        for fi, path in enumerate(self.paths):
            f = _open_h5(path)
            self._files.append(f)
            info = _inspect(f, path)
            for camera in self.cameras:
                if info.num_episodes and camera not in info.cameras:
                    raise DatasetError(f"{path}: no images for camera {camera!r} (has {list(info.cameras)})")
                shape = info.image_shapes.get(camera)
                if shape is not None and self.image_shapes.setdefault(camera, shape) != shape:
                    raise DatasetError(f"{path}: camera {camera!r} frame shape {shape} differs from "
                                       f"{self.image_shapes[camera]} in an earlier file")
            for d, (T, r) in enumerate(zip(info.num_samples, info.rounds)):
                if wanted_rounds is not None and r not in wanted_rounds:
                    continue
                g = f[DATA_GROUP][demo_name(d)]
                file_idx.append(np.full(T, fi, np.int32))
                demo_idx.append(np.full(T, d, np.int32))
                t_idx.append(np.arange(T, dtype=np.int32))
                for key in low_dim:
                    low_dim[key].append(g[FIELDS[key].key][()])
        if not file_idx:
            raise ValueError(f"DemoLoader: no samples in {self.paths}" + ("" if wanted_rounds is None else f" for rounds {sorted(wanted_rounds)}"))
        self._file_idx, self._demo_idx, self._t_idx = (np.concatenate(a) for a in (file_idx, demo_idx, t_idx))
        self._low_dim = {k: np.concatenate(v) for k, v in low_dim.items()}
        self.num_samples = int(self._t_idx.shape[0])  # global sample g is ordered by (file, demo, t)
        self._datasets = {}  # (file, demo, camera) -> h5py.Dataset

    def _image_dataset(self, fi: int, d: int, camera: str) -> h5py.Dataset:
        key = (fi, d, camera)
        if key not in self._datasets:
            self._datasets[key] = self._files[fi][DATA_GROUP][demo_name(d)][OBS_GROUP][image_key(camera)]
        return self._datasets[key]

    def _groups(self, sorted_idx: np.ndarray) -> Iterator[tuple[int, int, slice]]:
        """Split sorted global indices into runs of one (file, demo): yield (file, demo, slice)."""
        f, d = self._file_idx[sorted_idx], self._demo_idx[sorted_idx]
        cuts = np.flatnonzero((f[1:] != f[:-1]) | (d[1:] != d[:-1])) + 1
        bounds = np.concatenate([[0], cuts, [len(sorted_idx)]])
        for a, b in zip(bounds[:-1], bounds[1:]):
            yield int(f[a]), int(d[a]), slice(int(a), int(b))

    def _load_image_cache(self) -> dict[str, np.ndarray]:
        cache = {c: np.empty((self.num_samples, *self.image_shapes[c]), np.uint8) for c in self.cameras}
        for fi, d, sl in self._groups(np.arange(self.num_samples)):  # whole demos, in order
            for c in self.cameras:
                self._image_dataset(fi, d, c).read_direct(cache[c], np.s_[0:sl.stop - sl.start], sl)
        return cache

    def _read_images(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        if self._cache is not None:
            return {c: self._cache[c][idx] for c in self.cameras}
        order = np.argsort(idx, kind="stable")
        sorted_idx = idx[order]
        out = {c: np.empty((len(idx), *self.image_shapes[c]), np.uint8) for c in self.cameras}
        for fi, d, sl in self._groups(sorted_idx):
            t, dest = self._t_idx[sorted_idx[sl]], order[sl]  # t increasing and unique
            # One slice read per run of consecutive frames; h5py's list indexing is ~30x slower.
            cuts = np.concatenate([[0], np.flatnonzero(np.diff(t) != 1) + 1, [len(t)]])
            for a, b in zip(cuts[:-1], cuts[1:]):
                for c in self.cameras:
                    out[c][dest[a:b]] = self._image_dataset(fi, d, c)[int(t[a]):int(t[b - 1]) + 1]
        return out

    def __len__(self) -> int:
        """Batches per epoch."""
        full, rest = divmod(self.num_samples, self.batch_size)
        return full + (1 if rest and not self.drop_last else 0)

    def epoch_order(self, k: int) -> np.ndarray:
        """Global sample indices in epoch k's order (N,), before batching."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(k)]))
        return rng.permutation(self.num_samples)

    def batch_indices(self, k: int) -> list[np.ndarray]:
        """Global sample indices of each batch of epoch k."""
        order = self.epoch_order(k)
        return [order[s:s + self.batch_size] for s in range(0, len(self) * self.batch_size, self.batch_size)]

    def sample_key(self, g: int) -> tuple[str, int, int]:
        """(path, demo index, t) of global sample g."""
        return self.paths[self._file_idx[g]], int(self._demo_idx[g]), int(self._t_idx[g])

    def get_batch(self, idx: np.ndarray) -> dict:
        """The batch of the given global sample indices, in that order, as JAX arrays."""
        import jax.numpy as jnp  # only the loader's output needs JAX

        idx = np.asarray(idx, dtype=np.int64)
        images = self._read_images(idx)
        return {
            "images": {c: jnp.asarray(v) for c, v in images.items()},
            EE_POS: jnp.asarray(self._low_dim[EE_POS][idx]),
            GRIPPER: jnp.asarray(self._low_dim[GRIPPER][idx]),
            ACTIONS: jnp.asarray(self._low_dim[ACTIONS][idx]),
        }

    def epoch(self, k: int) -> Iterator[dict]:
        """Iterate the batches of epoch k."""
        for idx in self.batch_indices(k):
            yield self.get_batch(idx)

    def __iter__(self) -> Iterator[dict]:
        k, self._next_epoch = self._next_epoch, self._next_epoch + 1
        return self.epoch(k)

    def close(self) -> None:
        """Close the files."""
        self._datasets = {}
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self) -> DemoLoader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
