"""`DemoLoader`: seeded, shuffled minibatches over every step of one or more dataset files.

Throughput comes from two independent pieces, neither of which changes what a batch holds: a RAM cache of
the chosen cameras' images (filled once, whole demos at a time), and a background thread that prepares the next
`prefetch` batches while the consumer trains on the current one (`prefetch.Prefetcher`). Uncached reads are
h5py slices, one per run of consecutive frames (benchmarks/loader_throughput.py: 12x what the cpu preset's
training consumes uncached, 244x cached).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

import h5py
import numpy as np

from mjx_visuomotor.data.prefetch import Prefetcher
from mjx_visuomotor.data.read import DatasetInfo, _inspect, _open_h5, find_cameras
from mjx_visuomotor.data.schema import *  # noqa: F403 - the layout names
from mjx_visuomotor.data.schema import _is_int


def mem_available() -> int | None:
    """MemAvailable of /proc/meminfo in bytes (what can be allocated without swapping), or None off Linux."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def auto_cache_bytes() -> int:
    """The default RAM cache budget: half of MemAvailable (free physical pages where that is unknown)."""
    avail = mem_available()
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = 0
    return int(avail) // 2


CameraSelection = Sequence[str] | Mapping[str, Any]


def _camera_selection(cameras: Any) -> dict[str, str | dict]:
    """{batch key: stored camera name | config dict}; bad input raises naming the bad value."""
    if isinstance(cameras, (str, bytes)):
        raise TypeError(f"cameras must be a sequence of camera names or a mapping, got the string {cameras!r} "
                        f"(did you mean [{cameras!r}]?)")
    if isinstance(cameras, Mapping):
        out: dict[str, str | dict] = {}
        for key, spec in cameras.items():
            if not isinstance(key, str) or not key:
                raise TypeError(f"cameras: batch keys must be non-empty str, got {key!r}")
            if isinstance(spec, str):
                if not spec:
                    raise ValueError(f"cameras[{key!r}]: empty camera name")
                out[key] = spec
            else:
                try:
                    out[key] = camera_config_dict(spec)
                except TypeError as e:
                    raise TypeError(f"cameras[{key!r}]: expected a camera name or config, got "
                                    f"{type(spec).__name__} {spec!r}") from e
        return out
    if not isinstance(cameras, Iterable):
        raise TypeError(f"cameras must be a sequence of camera names or a mapping, got {type(cameras).__name__}")
    names = list(cameras)
    for name in names:
        if not isinstance(name, str) or not name:
            raise TypeError(f"cameras: camera names must be non-empty str, got {name!r}")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"cameras: duplicate camera names {dupes}")
    return {n: n for n in names}


def _resolution(resolution: Any) -> tuple[int, int] | None:
    if resolution is None:
        return None
    hw = (resolution, resolution) if _is_int(resolution) else resolution
    if not isinstance(hw, (tuple, list)) or len(hw) != 2 or not all(_is_int(v) and v >= 1 for v in hw):
        raise ValueError(f"resolution must be an int >= 1 or a pair (H, W) of them, got {resolution!r}")
    return int(hw[0]), int(hw[1])


def _json(config: Mapping) -> str:
    return json.dumps(config, sort_keys=True, default=str)


class DemoLoader:
    """Seeded, shuffled minibatches over every step of every demo of one or more files.

    Batches are dicts ``images`` {key: (B, H, W, 3) uint8}, ``ee_pos`` (B, 3), ``gripper`` (B, 1),
    ``actions`` (B, 4) (the expert labels), as JAX arrays (numpy with `as_numpy`). The index of
    (file, demo, t) and the low-dim arrays (32 bytes per step) are held in memory.

    `cameras` is a sequence of stored camera names (the batch keys are the names) or a mapping
    {batch key: name | config}; a config (a Mapping or an object with `to_dict()`, e.g. a
    cameras.CameraConfig) is resolved in each file to the one image camera whose stored config equals it
    (see `schema`: height/width ignored). A name is bound to its config: files whose same-named selected
    cameras have different configs are refused. `resolution` (H or (H, W)) requires that frame size.

    Images: if those of the chosen cameras total at most `cache_bytes` (default: half of MemAvailable;
    0 = never) they are decoded into RAM once (`cache_fill_s`) and batches are fancy-indexed copies;
    otherwise each batch is read from the files with h5py. HDF5's own chunk cache is off, so memory stays what
    `cache_bytes` says. Epochs run with a background thread `prefetch` batches ahead (0 = in the caller); breaking out of
    an epoch or `close()` stops it.

    Epoch k's order is a permutation seeded by (seed, k): the same seed gives the same batches whatever
    the cache and prefetch settings. `epoch(k)` iterates epoch k; iterating the loader itself
    runs epochs 0, 1, 2, ... in turn. With `drop_last` the last partial batch is dropped (constant
    shapes for jit); otherwise it is yielded smaller. `rounds` keeps only demos of those DAgger rounds.
    Files stay open read-only until `close()`; a file replaced by an append meanwhile is not seen.
    """

    def __init__(self, paths: str | os.PathLike | Sequence[str | os.PathLike], cameras: CameraSelection,
                 batch_size: int, seed: int, *, drop_last: bool = False, cache_bytes: int | None = None,
                 rounds: Iterable[int] | None = None, resolution: int | tuple[int, int] | None = None,
                 prefetch: int = 2, as_numpy: bool = False):
        if isinstance(paths, (str, os.PathLike)):
            paths = [paths]
        self.paths = [os.fspath(p) for p in paths]
        if not self.paths:
            raise ValueError("DemoLoader needs at least one path")
        self._selection = _camera_selection(cameras)
        self.cameras = tuple(self._selection)  # batch keys
        if not _is_int(batch_size) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        if not _is_int(seed) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        if cache_bytes is not None and (not _is_int(cache_bytes) or cache_bytes < 0):
            raise ValueError(f"cache_bytes must be None (auto) or an int >= 0, got {cache_bytes!r}")
        if not _is_int(prefetch) or prefetch < 0:
            raise ValueError(f"prefetch must be an int >= 0 (batches ahead; 0 = no thread), got {prefetch!r}")
        self.resolution = _resolution(resolution)
        self.batch_size, self.seed, self.drop_last = int(batch_size), int(seed), bool(drop_last)
        self.prefetch, self.as_numpy = int(prefetch), bool(as_numpy)
        wanted_rounds = None if rounds is None else set(rounds)
        self._files: list[h5py.File] = []
        self._prefetchers: set[Prefetcher] = set()
        try:
            self._build_index(wanted_rounds)
            self.image_bytes = self.num_samples * sum(int(np.prod(s)) for s in self.image_shapes.values())
            self.cache_bytes = auto_cache_bytes() if cache_bytes is None else int(cache_bytes)
            self.cached = 0 < self.cache_bytes and self.image_bytes <= self.cache_bytes
            self.cache_fill_s = 0.0
            self._cache = self._load_image_cache() if self.cached else None
        except BaseException:
            self.close()
            raise
        self._next_epoch = 0

    # --- index and camera identity --------------------------------------------------------

    def _resolve_cameras(self, info: DatasetInfo, path: str, bound: dict) -> dict[str, str]:
        """{batch key: stored camera name} in one file; checks that names keep one config across files."""
        names = {}
        for key, spec in self._selection.items():
            if isinstance(spec, str):
                if spec not in info.cameras:
                    raise DatasetError(f"{path}: no images for camera {spec!r} (has {list(info.cameras)})")
                config = info.camera_configs[spec]
                first = bound.setdefault(spec, (path, config))
                diff = camera_config_diff(first[1], config)
                if diff:
                    raise DatasetError(
                        f"camera {spec!r} has different configurations in {first[0]} and {path}: "
                        f"{'; '.join(diff)} (a stored camera name is bound to its configuration; select "
                        f"cameras by configuration, cameras={{key: config}}, to combine different cameras)")
                names[key] = spec
            else:
                matches = find_cameras(info, spec)
                if len(matches) != 1:
                    has = "; ".join(f"{c} {_json(info.camera_configs[c])}" for c in info.cameras) or "none"
                    what = "no image camera has" if not matches else f"image cameras {list(matches)} all have"
                    raise DatasetError(f"{path}: {what} the configuration {_json(spec)} asked for as "
                                       f"cameras[{key!r}] (height/width ignored); the file's image cameras: {has}")
                names[key] = matches[0]
        return names

    def _build_index(self, wanted_rounds: set | None) -> None:
        file_idx, demo_idx, t_idx, low_dim = [], [], [], {EE_POS: [], GRIPPER: [], ACTIONS: []}
        self.image_shapes: dict[str, tuple] = {}  # batch key -> (H, W, 3)
        self.camera_configs: dict[str, dict] = {}  # batch key -> stored config (first file with demos)
        self.camera_names: list[dict[str, str]] = []  # per file: batch key -> stored camera name
        bound: dict[str, tuple[str, dict]] = {}
        for fi, path in enumerate(self.paths):
            f = _open_h5(path, rdcc_nbytes=0)  # no hidden per-dataset chunk cache (1 MiB each by default)
            self._files.append(f)
            info = _inspect(f, path)
            names = self._resolve_cameras(info, path, bound) if info.num_episodes else {}
            self.camera_names.append(names)
            for key, name in names.items():
                shape = info.image_shapes[name]
                if self.resolution is not None and tuple(shape[:2]) != self.resolution:
                    raise DatasetError(f"{path}: camera {name!r} has {shape[0]}x{shape[1]} (HxW) frames but the "
                                       f"loader requires {self.resolution[0]}x{self.resolution[1]} (resolution=)")
                if self.image_shapes.setdefault(key, shape) != shape:
                    raise DatasetError(f"{path}: camera {name!r} frame shape {shape} differs from "
                                       f"{self.image_shapes[key]} in an earlier file")
                self.camera_configs.setdefault(key, info.camera_configs[name])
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
        self._datasets: dict[tuple, h5py.Dataset] = {}

    # --- image reads ----------------------------------------------------------------------

    def _image_dataset(self, fi: int, d: int, key: str) -> h5py.Dataset:
        """The image dataset of batch key `key` in demo d of file fi."""
        k = (fi, d, key)
        if k not in self._datasets:
            self._datasets[k] = self._files[fi][DATA_GROUP][demo_name(d)][OBS_GROUP][image_key(
                self.camera_names[fi][key])]
        return self._datasets[k]

    def _groups(self, sorted_idx: np.ndarray) -> Iterator[tuple[int, int, slice]]:
        """Split sorted global indices into runs of one (file, demo): yield (file, demo, slice)."""
        f, d = self._file_idx[sorted_idx], self._demo_idx[sorted_idx]
        cuts = np.flatnonzero((f[1:] != f[:-1]) | (d[1:] != d[:-1])) + 1
        bounds = np.concatenate([[0], cuts, [len(sorted_idx)]])
        for a, b in zip(bounds[:-1], bounds[1:]):
            yield int(f[a]), int(d[a]), slice(int(a), int(b))

    def _load_image_cache(self) -> dict[str, np.ndarray]:
        t0 = time.perf_counter()
        cache = {k: np.empty((self.num_samples, *self.image_shapes[k]), np.uint8) for k in self.cameras}
        for fi, d, sl in self._groups(np.arange(self.num_samples)):  # whole demos, in order
            rows = np.arange(sl.start, sl.stop)
            for k in self.cameras:
                _read_frames(self._image_dataset(fi, d, k), self._t_idx[rows], cache[k], rows)
        self._datasets = {}  # never read again
        self.cache_fill_s = time.perf_counter() - t0
        return cache

    def _read_images(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        if self._cache is not None:
            return {k: self._cache[k][idx] for k in self.cameras}
        order = np.argsort(idx, kind="stable")
        sorted_idx = idx[order]
        out = {k: np.empty((len(idx), *self.image_shapes[k]), np.uint8) for k in self.cameras}
        for fi, d, sl in self._groups(sorted_idx):
            t, dest = self._t_idx[sorted_idx[sl]], order[sl]  # t non-decreasing
            for k in self.cameras:
                _read_frames(self._image_dataset(fi, d, k), t, out[k], dest)
        return out

    # --- batches and epochs ---------------------------------------------------------------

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
        """The batch of the given global sample indices (B,), in that order."""
        idx = np.asarray(idx, dtype=np.int64)
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= self.num_samples)):
            raise IndexError(f"sample indices must be a 1-d array in [0, {self.num_samples}), got shape "
                             f"{idx.shape}" + (f", range [{idx.min()}, {idx.max()}]" if idx.size else ""))
        if not self._files:
            raise ValueError("DemoLoader is closed")
        batch = {"images": self._read_images(idx), **{k: self._low_dim[k][idx] for k in (EE_POS, GRIPPER, ACTIONS)}}
        if self.as_numpy:
            return batch
        import jax.numpy as jnp  # only the loader's output needs JAX

        return {"images": {k: jnp.asarray(v) for k, v in batch["images"].items()},
                **{k: jnp.asarray(batch[k]) for k in (EE_POS, GRIPPER, ACTIONS)}}

    def epoch(self, k: int) -> Iterator[dict]:
        """Iterate the batches of epoch k (prepared `prefetch` ahead in a background thread)."""
        batches = self.batch_indices(k)
        if self.prefetch == 0:
            for idx in batches:
                yield self.get_batch(idx)
            return
        p = Prefetcher(self.get_batch, batches, self.prefetch, name=f"DemoLoader-epoch-{k}")
        self._prefetchers.add(p)
        try:
            yield from p
        finally:  # also on break / garbage collection of a half-consumed epoch
            p.close()
            self._prefetchers.discard(p)

    def __iter__(self) -> Iterator[dict]:
        k, self._next_epoch = self._next_epoch, self._next_epoch + 1
        return self.epoch(k)

    def close(self) -> None:
        """Stop prefetch threads and close the files (idempotent)."""
        for p in list(self._prefetchers):
            p.close()
        self._prefetchers.clear()
        self._datasets = {}
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self) -> DemoLoader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _read_frames(ds: h5py.Dataset, ts: np.ndarray, out: np.ndarray, rows: np.ndarray) -> None:
    """out[rows] = ds[ts] for non-decreasing frames `ts`: one h5py slice per run of consecutive frames (list
    indexing is ~30x slower), read straight into `out` when the rows are consecutive too (a whole demo into the
    cache). A checksum or decompression failure is a DatasetError naming the file and frames."""
    ts = np.asarray(ts)
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(ts) != 1) + 1, [len(ts)]])
    for a, b in zip(cuts[:-1], cuts[1:]):
        src = np.s_[int(ts[a]):int(ts[b - 1]) + 1]
        try:
            if (np.diff(rows[a:b]) == 1).all():
                ds.read_direct(out, src, np.s_[int(rows[a]):int(rows[b - 1]) + 1])
            else:
                out[rows[a:b]] = ds[src]
        except OSError as e:
            raise DatasetError(f"{ds.file.filename}: {ds.name} frames {ts[a]}..{ts[b - 1]}: unreadable data "
                               f"(checksum or decompression failure): {e}") from e
