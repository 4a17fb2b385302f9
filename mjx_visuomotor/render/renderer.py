"""`Renderer`: batches of states x external camera configs (+ the hand view) -> uint8 images; `render_batch`."""

from __future__ import annotations

import os
import threading
import weakref
from collections.abc import Sequence

import mujoco
import numpy as np

from mjx_visuomotor.render.platform import gl_backend
from mjx_visuomotor.render.sheet import GL_CAMERA_SIZE, SheetRenderer, gl_cameras
from mjx_visuomotor.render.workers import WorkerPool
from mjx_visuomotor.sim.state import STATE_SPEC


def _resolve_workers(workers) -> int:
    """"auto": one worker process per usable core, at most 8 (in-process on one core). Measured on 2 cores:
    2 workers render 6-22% more frames/s than one process with llvmpipe's 2 threads (round-robin runs, see
    benchmarks/render_throughput.py); more cores were not measured."""
    if workers == "auto":
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return max(1, min(cores, 8))
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers={workers!r} must be a positive int or 'auto'")
    return int(workers)


class Renderer:
    """Renders batches of states x external camera configs (+ the hand camera). See the module docstring.

    model: compiled scene (default `scene.build_model()`); it needs a camera named "hand". height, width: image
    size (px). max_batch, max_cameras: size the tile sheet (max_batch * (max_cameras + 1) tiles, at most
    2048 x 2048 px; more tiles take several sheets) and, with workers > 1, the shared buffers (larger batches
    run in rounds; more cameras raise ValueError). workers: 1 renders in this process; N > 1 uses N processes (each with
    LP_NUM_THREADS=lp_threads llvmpipe threads, default 1, unless LP_NUM_THREADS is set); "auto": see
    `_resolve_workers`. Images do not depend on the number of workers. depth: also return depth maps.
    backend: "gl" (MuJoCo's OpenGL renderer; EGL or OSMesa, see `gl_backend`) or "warp" (not implemented).
    """

    def __init__(self, model: mujoco.MjModel | None = None, height: int = 84, width: int = 84, *,
                 max_batch: int = 64, max_cameras: int = 8, workers: int | str = 1, depth: bool = False,
                 backend: str = "gl", lp_threads: int | None = None):
        self._local = self._pool = None
        if backend == "warp":
            raise NotImplementedError(
                "backend='warp': MuJoCo Warp's batch renderer needs a CUDA GPU and the `mujoco-warp` package "
                "(not a dependency of this project); MJX 3.17's `mjx.render` raises 'render only implemented "
                "for MuJoCo Warp'. Use backend='gl'.")
        if backend != "gl":
            raise ValueError(f"backend={backend!r} must be 'gl' or 'warp'")
        for name, v, lo in (("height", height, 1), ("width", width, 1), ("max_batch", max_batch, 1),
                            ("max_cameras", max_cameras, 0)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name}={v!r} must be an int >= {lo}")
        if height > 8192 or width > 8192:
            raise ValueError(f"image size {height}x{width} is larger than 8192 px")
        if model is None:
            from mjx_visuomotor.sim import scene

            model = scene.build_model()
        self.model, self.height, self.width, self.depth = model, int(height), int(width), bool(depth)
        self.workers = _resolve_workers(workers)
        self.max_batch, self.max_cameras = int(max_batch), int(max_cameras)
        self.state_size = mujoco.mj_stateSize(model, STATE_SPEC)
        platform = gl_backend()
        if self.workers == 1:
            self._local = SheetRenderer(model, self.height, self.width, self.depth,
                                         self.max_batch * (self.max_cameras + 1), platform)
        else:
            self._pool = WorkerPool(model, self.height, self.width, self.depth, self.workers, self.max_batch,
                                     self.max_cameras, platform, 1 if lp_threads is None else lp_threads)
        self._lock = threading.Lock()  # one GL context: one render call at a time
        self._finalizer = weakref.finalize(self, Renderer._close_parts, self._local, self._pool)
        # At interpreter exit only worker processes need stopping; GL contexts die with the process (freeing
        # them after mujoco.egl's own atexit hook has terminated the display would crash).
        self._finalizer.atexit = self._pool is not None

    @staticmethod
    def _close_parts(local, pool):
        if local is not None:
            local.close()
        if pool is not None:
            pool.close()

    def close(self) -> None:
        """Free the GL contexts and stop the worker processes (idempotent)."""
        self._finalizer()
        self._local = self._pool = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_states(self, state_vectors) -> np.ndarray:
        states = np.asarray(state_vectors, dtype=np.float64)
        if states.ndim == 1:
            states = states[None]
        if states.ndim != 2 or states.shape[1] != self.state_size:
            raise ValueError(f"state_vectors must be (B, {self.state_size}) env.STATE_SPEC vectors, "
                             f"got shape {states.shape}")
        bad = ~np.isfinite(states).all(axis=1)
        if bad.any():
            raise ValueError(f"state vector {int(np.argmax(bad))} has non-finite entries")
        return np.ascontiguousarray(states)

    def render(self, state_vectors, camera_configs=(), include_hand: bool = True, *,
               draw: Sequence[bool] | None = None, first_state: int = 0) -> dict[str, np.ndarray]:
        """Images of every state from every camera config.

        state_vectors: (B, S) float64 `env.STATE_SPEC` vectors (or one (S,) vector). camera_configs: (C, 8)
        config arrays, a sequence of CameraConfig, or one CameraConfig (C = 0 is allowed with the hand view);
        or a (B, C, 8) array: state b seen from its own C cameras (e.g. a camera drawn per episode). A view's
        pixels depend on its tile, not on which cameras the other states have.
        Returns external (B, C, H, W, 3) uint8 and, with include_hand, hand (B, H, W, 3); with depth=True also
        external_depth (B, C, H, W) and hand_depth (B, H, W), float32 metres.
        draw: per view (the C external cameras, then the hand if included), whether to render it; None: all. A
        view not drawn costs nothing and comes back black (zeros); the others are exactly the pixels of a call that
        draws every view (each keeps its tile), so a policy that reads one camera can skip the other's rendering.
        first_state: these states are states first_state, first_state + 1, ... of a larger call; each takes the
        tiles it has there, so its pixels are exactly that call's (one process rendering its share of a batch).
        """
        if self._local is None and self._pool is None:
            raise RuntimeError("Renderer.render called after close()")
        if isinstance(first_state, bool) or not isinstance(first_state, (int, np.integer)) or first_state < 0:
            raise ValueError(f"first_state must be an integer >= 0, got {first_state!r}")
        states = self._check_states(state_vectors)
        cams = per_state_cameras(camera_configs, len(states))
        n, c, h, w = len(states), cams.shape[1], self.height, self.width
        per_state = c + int(include_hand)
        if draw is not None:
            draw = tuple(bool(v) for v in draw)
            if len(draw) != per_state:
                raise ValueError(f"draw has {len(draw)} entries, but a state has {per_state} views ({c} external "
                                 f"camera(s){' + the hand' if include_hand else ''})")
            if all(draw):
                draw = None
        alloc = np.empty if draw is None else np.zeros  # views not drawn stay black
        rgb = alloc((n, per_state, h, w, 3), np.uint8)
        dep = alloc((n, per_state, h, w), np.float32) if self.depth else None
        if self._pool is not None and c > self.max_cameras:
            raise ValueError(f"{c} camera configs > max_cameras={self.max_cameras} of this Renderer")
        with self._lock:
            self._render_into(states, cams, include_hand, rgb, dep, draw, int(first_state))
        out = {"external": np.ascontiguousarray(rgb[:, :c])}
        if include_hand:
            out["hand"] = np.ascontiguousarray(rgb[:, c])
        if dep is not None:
            out["external_depth"] = np.ascontiguousarray(dep[:, :c])
            if include_hand:
                out["hand_depth"] = np.ascontiguousarray(dep[:, c])
        return out

    def _render_into(self, states, cams, include_hand, rgb, dep, draw, first_state=0):
        if not rgb.shape[1] or (draw is not None and not any(draw)):
            return
        # Rounds of at most max_batch states, each starting at the sheet's first slot (the same layout with
        # and without workers); a call's state b is state first_state + b of the whole call, whose rounds split
        # at multiples of max_batch, so a part is split where the whole call is and keeps its slots.
        b0, per_state = 0, rgb.shape[1]
        while b0 < len(states):
            offset = (first_state + b0) % self.max_batch  # the slot of states[b0] in its round
            b1 = min(len(states), b0 + self.max_batch - offset)
            if self._local is not None:
                self._local.render(states[b0:b1], cams[b0:b1], include_hand, rgb[b0:b1],
                                   None if dep is None else dep[b0:b1], first_tile=offset * per_state, draw=draw)
            else:
                r, d = self._pool.render(states[b0:b1], cams[b0:b1], include_hand, draw, first_state=offset)
                views = slice(None) if draw is None else np.flatnonzero(draw)  # the shared buffer's others are stale
                rgb[b0:b1, views] = r[:, views]
                if dep is not None:
                    dep[b0:b1, views] = d[:, views]
            b0 = b1


def per_state_cameras(camera_configs, n_states: int) -> np.ndarray:
    """(B, C, 10) GL camera rows: the same C cameras for every state, or each state's own ((B, C, 8) arrays)."""
    arr = np.asarray(camera_configs, dtype=np.float64) if isinstance(camera_configs, np.ndarray) else None
    if arr is not None and arr.ndim == 3:
        if arr.shape[0] != n_states:
            raise ValueError(f"per-state camera configs for {arr.shape[0]} states, but {n_states} states given")
        rows = gl_cameras(arr.reshape(-1, arr.shape[-1])) if arr.size else np.zeros((0, GL_CAMERA_SIZE))
        return rows.reshape(n_states, arr.shape[1], GL_CAMERA_SIZE)
    rows = gl_cameras(camera_configs)
    return np.broadcast_to(rows, (n_states, *rows.shape))


_CACHE: dict[tuple, Renderer] = {}


def render_batch(state_vectors, camera_configs=(), *, height: int = 84, width: int = 84, include_hand: bool = True,
                 depth: bool = False, model: mujoco.MjModel | None = None) -> dict[str, np.ndarray]:
    """`Renderer(...).render(...)` with the Renderer kept for later calls (one per model, size and depth)."""
    if model is None:
        from mjx_visuomotor.sim import scene

        model = scene.build_model()
    key = (id(model), int(height), int(width), bool(depth))
    r = _CACHE.get(key)
    if r is None or r.model is not model:
        if len(_CACHE) >= 4:
            _CACHE.pop(next(iter(_CACHE))).close()
        r = _CACHE[key] = Renderer(model, height, width, depth=depth)
    return r.render(state_vectors, camera_configs, include_hand)

