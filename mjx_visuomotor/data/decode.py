"""Fast frame decoding: read raw HDF5 chunks and undo their filters here, in a small thread pool.

Reading a frame through h5py decompresses it under h5py's global lock, so reads never overlap. For a
dataset of one-frame chunks whose filter pipeline uses only deflate and fletcher32 (what `write` makes
for gzip: deflate, then fletcher32 over the compressed bytes), `FrameReader` reads each chunk raw
(`Dataset.id.read_direct_chunk`, a few microseconds under the lock), verifies the fletcher32 checksum as
HDF5 would (the correct or the pre-1.6.3 byte-swapped value) and inflates it with zlib, which releases the
GIL, so threads overlap. Any other dataset (lzf, shuffle, other plugins, other chunk shapes, non-native byte
order) is read with plain h5py, one slice per run of consecutive frames. Both give the same bytes.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import h5py
import numpy as np

from mjx_visuomotor.data.schema import DatasetError

FILTER_DEFLATE = h5py.h5z.FILTER_DEFLATE  # 1
FILTER_FLETCHER32 = h5py.h5z.FILTER_FLETCHER32  # 3
FAST_FILTERS = frozenset({FILTER_DEFLATE, FILTER_FLETCHER32})
_GROUP = 64  # frames decoded stage by stage together: amortises numpy calls, bounds temporaries (~20 MB worst)


def fletcher32_many(chunks: Sequence[bytes | memoryview]) -> np.ndarray:
    """HDF5's fletcher32 (H5_checksum_fletcher32) of each buffer, (N,) int64, in a few numpy calls for all.

    Big-endian 16-bit words w_1..w_n (an odd last byte is the high byte of one more word); sum1 = sum w_i and
    sum2 = sum (n - i + 1) w_i, each mod 65535. HDF5's running folds leave them in [1, 65535] for any data with
    a non-zero word (0 only for all-zero data), so a residue 0 of non-zero data is written as 65535.
    """
    parts, lens = [], []
    for c in chunks:
        parts.append(c)
        lens.append(len(c))
        if len(c) % 2:
            parts.append(b"\0")
    nw = (np.array(lens, np.int64) + 1) // 2
    out = np.zeros(len(lens), np.int64)
    keep = np.flatnonzero(nw)  # empty buffers: checksum 0
    if not len(keep):
        return out
    w = np.frombuffer(b"".join(parts), ">u2").astype(np.int64)
    ends = np.cumsum(nw)
    starts = (ends - nw)[keep]
    weights = (np.repeat(ends, nw) - np.arange(len(w))) % 65535  # n - i + 1 within each buffer, reduced
    s1 = np.add.reduceat(w, starts)  # exact: < 65535 * n
    s2 = np.add.reduceat(w * weights, starts)  # terms < 2**32: exact below 2**31 words per buffer
    nonzero = s1 > 0
    r1 = np.where(nonzero, (s1 - 1) % 65535 + 1, 0)
    r2 = np.where(nonzero, (s2 - 1) % 65535 + 1, 0)
    out[keep] = (r2 << 16) | r1
    return out


def fletcher32(buf: bytes | memoryview) -> int:
    """HDF5's fletcher32 checksum of one buffer (see `fletcher32_many`)."""
    return int(fletcher32_many([buf])[0])


def _swap_halves(c: int) -> int:
    """The checksum HDF5 < 1.6.3 wrote on little-endian machines (bytes swapped within each 16-bit half)."""
    return ((c & 0x00FF00FF) << 8) | ((c >> 8) & 0x00FF00FF)


@dataclass(frozen=True)
class FramePlan:
    """How to decode one dataset's chunks: its filter ids in pipeline (write) order and the frame layout."""

    filters: tuple[int, ...]
    frame_shape: tuple[int, ...]
    dtype: np.dtype
    frame_bytes: int
    zeros: tuple[int, ...]  # chunk offset of a frame after its index: (t, *zeros)


def frame_plan(ds: h5py.Dataset) -> FramePlan | None:
    """The fast-path plan of a (T, ...) dataset, or None when only h5py can read it correctly."""
    if ds.chunks is None or ds.ndim < 2 or tuple(ds.chunks) != (1, *ds.shape[1:]) or not ds.dtype.isnative:
        return None
    dcpl = ds.id.get_create_plist()
    filters = tuple(dcpl.get_filter(i)[0] for i in range(dcpl.get_nfilters()))
    if not set(filters) <= FAST_FILTERS or len(set(filters)) != len(filters):
        return None
    shape = tuple(ds.shape[1:])
    return FramePlan(filters, shape, ds.dtype, int(np.prod(shape)) * ds.dtype.itemsize, (0,) * len(shape))


def decode_chunks(raws: list, masks: Sequence[int], plan: FramePlan) -> list:
    """Undo the filters of raw chunks of one plan, last filter first, skipping those a chunk's mask marks.

    Returns the decoded buffers, or an error message (str) in place of a chunk that cannot be decoded.
    """
    data: list = list(raws)
    for i in reversed(range(len(plan.filters))):
        todo = [j for j, m in enumerate(masks) if not m & (1 << i) and not isinstance(data[j], str)]
        if plan.filters[i] == FILTER_FLETCHER32:
            for j in [j for j in todo if len(data[j]) < 4]:
                data[j] = f"chunk of {len(data[j])} bytes is too short for its fletcher32 checksum"
            todo = [j for j in todo if not isinstance(data[j], str)]
            views = [memoryview(data[j]) for j in todo]
            computed = fletcher32_many([v[:-4] for v in views])
            for j, v, c in zip(todo, views, computed.tolist()):
                stored = int.from_bytes(v[-4:], "little")
                if stored == c or stored == _swap_halves(c):
                    data[j] = v[:-4]
                else:
                    data[j] = (f"unreadable data (fletcher32 checksum mismatch: stored {stored:#010x}, "
                               f"computed {c:#010x})")
        else:
            for j in todo:
                try:
                    data[j] = zlib.decompress(data[j], 15, plan.frame_bytes)  # releases the GIL; one output buffer
                except zlib.error as e:
                    data[j] = f"unreadable data (deflate failed: {e})"
    for j, d in enumerate(data):
        if not isinstance(d, str) and len(d) != plan.frame_bytes:
            data[j] = f"chunk decodes to {len(d)} bytes, expected {plan.frame_bytes}"
    return data


# One read: frames ts of dataset ds go to rows `rows` of `out` (which has shape (N, *frame_shape)).
Job = tuple[h5py.Dataset, "FramePlan | None", np.ndarray, np.ndarray, np.ndarray]


class FrameReader:
    """Reads frames of (T, H, W, 3)-like datasets into numpy rows; fast path where the plan allows, else h5py.

    `threads` decoder threads (the calling thread is one of them; 1 = no pool). Thread-safe: h5py serialises
    the raw reads, the decoding runs in parallel. Default 1: on 2 cores (benchmarks/loader_throughput.py, batch
    250 x 2 views at 84 px, ~1.5 kB chunks) 2 threads took 53-72 ms per batch against 34-47 ms for 1 (3 runs) - the raw
    reads contend for h5py's lock and each chunk inflates in ~19 us, too little work to hand to a pool.
    """

    def __init__(self, threads: int | None = None):
        if threads is None:
            threads = 1
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"decode threads must be an int >= 1, got {threads!r}")
        self.threads = threads
        self._pool = ThreadPoolExecutor(threads - 1, thread_name_prefix="frame-decode") if threads > 1 else None

    def read(self, jobs: Sequence[Job]) -> None:
        """Fill every job's rows; jobs with plan None are read with h5py in this thread."""
        fast = []
        for ds, plan, ts, out, rows in jobs:
            if plan is None:
                _read_h5py(ds, ts, out, rows)
            else:
                fast.extend((ds, plan, int(t), out, int(r)) for t, r in zip(ts, rows))
        if not fast:
            return
        parts = self.threads if self._pool is not None and len(fast) >= 2 * self.threads else 1
        bounds = np.linspace(0, len(fast), parts + 1).astype(int)
        futures = [self._pool.submit(_decode_frames, fast[a:b]) for a, b in zip(bounds[1:-1], bounds[2:])]
        try:
            _decode_frames(fast[bounds[0]:bounds[1]])
        finally:
            for fut in futures:
                fut.result()  # re-raises a worker's error; waits for all before `out` is used or freed

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


def _decode_frames(frames: list) -> None:
    """Raw reads (serialised by h5py), then each filter stage over all frames of a plan, then the copies out."""
    by_plan: dict[int, list] = {}  # by identity: hashing a dataclass per frame costs more than the grouping
    for frame in frames:
        by_plan.setdefault(id(frame[1]), []).append(frame)
    groups = [(fs[0][1], fs[a:a + _GROUP]) for fs in by_plan.values() for a in range(0, len(fs), _GROUP)]
    for plan, group in groups:
        raws, masks, missing = [], [], []
        for j, (ds, _, t, out, r) in enumerate(group):
            try:
                mask, raw = ds.id.read_direct_chunk((t,) + plan.zeros)
            except (OSError, RuntimeError, ValueError, KeyError):  # a chunk never written: h5py gives the fill value
                mask, raw = 0, b""
                missing.append(j)
            raws.append(raw)
            masks.append(mask)
        decoded = decode_chunks(raws, masks, plan)
        for j in missing:
            ds, _, t, out, r = group[j]
            out[r] = ds[t]
            decoded[j] = None
        for (ds, _, t, out, r), d in zip(group, decoded):
            if isinstance(d, str):  # the location is formatted only on error (ds.file and ds.name cost ~10 us)
                raise DatasetError(f"{ds.file.filename}: {ds.name} frame {t}: {d}")
            if d is not None:
                out[r] = np.frombuffer(d, plan.dtype).reshape(plan.frame_shape)


def _read_h5py(ds: h5py.Dataset, ts: np.ndarray, out: np.ndarray, rows: np.ndarray) -> None:
    """h5py reads of increasing frames `ts`, one slice per run of consecutive ones (list indexing is ~30x slower)."""
    ts = np.asarray(ts)
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(ts) != 1) + 1, [len(ts)]])
    for a, b in zip(cuts[:-1], cuts[1:]):
        src = np.s_[int(ts[a]):int(ts[b - 1]) + 1]
        try:
            if (np.diff(rows[a:b]) == 1).all():  # consecutive rows (a whole demo into the cache): no copy
                ds.read_direct(out, src, np.s_[int(rows[a]):int(rows[b - 1]) + 1])
            else:
                out[rows[a:b]] = ds[src]
        except OSError as e:
            raise DatasetError(f"{ds.file.filename}: {ds.name} frames {ts[a]}..{ts[b - 1]}: unreadable data "
                               f"(checksum or decompression failure): {e}") from e
