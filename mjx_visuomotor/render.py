"""Batched rendering: B simulator states x C external camera configs (+ the hand view) -> uint8 images.

    with Renderer(height=84, width=84) as r:
        out = r.render(state_vectors, camera_configs)   # (B, S) float64, (C, 8) array or [CameraConfig]
    out["external"]  # (B, C, H, W, 3) uint8, row 0 = image top
    out["hand"]      # (B, H, W, 3) uint8 (include_hand=True, the default)
    # depth=True adds out["external_depth"] (B, C, H, W) and out["hand_depth"] (B, H, W): float32 metres
    # along the viewing axis (what `cameras.project` calls depth).

An image is a function of (state vector, camera config) only: states are `env.STATE_SPEC` vectors (loaded with
`mj_setState` + `mj_kinematics` + `mj_camlight`), the scene has no headlight, and each external camera is
placed by building MuJoCo's OpenGL camera from `CameraConfig.pose()` and `fovy` (the same pinhole model as
`cameras.intrinsics` / `cameras.project`), so moving a camera never recompiles the model.

How it is fast on a CPU (MuJoCo's classic OpenGL renderer on Mesa llvmpipe; figures in
benchmarks/render_throughput.py): shadows, reflections, skybox, haze and multisampling are off; per state
`mjv_updateScene` runs once and each camera only swaps the scene's GL camera; all tiles of a batch are
rendered into viewports of one large offscreen framebuffer (a "sheet") that is read back with one
`mjr_readPixels`, so the main thread keeps submitting while llvmpipe's threads rasterise (no per-frame sync).
The biggest single cost was elsewhere: planes drawn as 1 cm grids (thousands of quads per frame); the scene
now draws them coarse (`scene.PLANE_GRID`). `workers=N` spreads the states over N persistent processes (each
owns a GL context, an MjModel copy and a sheet) fed through shared memory; on 2 cores that gains only ~10%
over one process (llvmpipe's own threads already use both cores), at ~1 s start-up.

Pixels are a deterministic function of the call's layout: the same states, cameras, size and include_hand
give identical images, whatever the number of workers. A state rendered at another position of a batch (or
with another number of cameras) lands elsewhere in the sheet, where llvmpipe may round a few edge pixels
differently (by 1/255 on < 0.5% of pixels, measured).

OpenGL platform: `MUJOCO_GL` if set (egl, osmesa or glfw), otherwise EGL if it can create a context, else
OSMesa (probed once in a subprocess, since PyOpenGL fixes its platform at first import); the choice is exported
as MUJOCO_GL for worker processes. Neither working raises RuntimeError naming the Debian packages to install.
`backend="warp"` (MuJoCo Warp's batch renderer on CUDA GPUs) is reserved and raises NotImplementedError.

Imports of `scene`/`cameras`/`env` (which import JAX) are deferred to the functions that use them, so worker
processes start with mujoco and numpy only.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import math
import os
import pathlib
import socket
import subprocess
import sys
import threading
import traceback
import weakref
from collections.abc import Sequence
from multiprocessing import shared_memory
from multiprocessing.connection import Connection

import mujoco
import numpy as np

__all__ = ["DEBIAN_PACKAGES", "Renderer", "gl_backend", "gl_cameras", "render_batch", "write_render_grid"]

STATE_SPEC = int(mujoco.mjtState.mjSTATE_FULLPHYSICS | mujoco.mjtState.mjSTATE_MOCAP_POS
                 | mujoco.mjtState.mjSTATE_MOCAP_QUAT)  # == env.STATE_SPEC (not imported: env imports JAX)
DEBIAN_PACKAGES = {
    "egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0"),
    "osmesa": ("libosmesa6",),
}
"""Debian/Ubuntu packages for each headless platform (`libgl1-mesa-dri` holds llvmpipe)."""

_GL_MODULES = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}
_PYOPENGL_PLATFORM = {"egl": "egl", "osmesa": "osmesa"}
MAX_SHEET = 2048  # side of the offscreen tile sheet (px); 24 x 24 tiles of 84 px
GL_CAMERA_SIZE = 10  # a GL camera row: pos (3), forward (3), up (3), fovy (deg)
_OFF_FLAGS = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX,
              mujoco.mjtRndFlag.mjRND_HAZE, mujoco.mjtRndFlag.mjRND_FOG)


# --------------------------------------------------------------------------------------------------------
# OpenGL platform.


def _install_hint() -> str:
    egl, osm = (" ".join(DEBIAN_PACKAGES[k]) for k in ("egl", "osmesa"))
    return (f"Install Mesa's headless OpenGL (Debian/Ubuntu): `apt-get install -y --no-install-recommends {egl}` "
            f"for EGL, or `apt-get install -y --no-install-recommends {osm}` and MUJOCO_GL=osmesa")


_PROBE = """
import os, sys
os.environ["MUJOCO_GL"] = sys.argv[1]
import importlib, mujoco
ctx = importlib.import_module({modules!r}[sys.argv[1]]).GLContext(16, 16)
ctx.make_current()
con = mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), 100)
con.free(); ctx.free()
"""


def _probe(platform: str) -> str | None:
    """None if `platform` creates a GL context in a fresh process, else its error output."""
    env = dict(os.environ, MUJOCO_GL=platform, PYOPENGL_PLATFORM=_PYOPENGL_PLATFORM.get(platform, ""),
               JAX_COMPILATION_CACHE_DIR="")
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE.format(modules=_GL_MODULES), platform], env=env,
                             capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        return str(e)
    return None if res.returncode == 0 else (res.stderr.strip().splitlines() or ["exit " + str(res.returncode)])[-1]


@functools.lru_cache(maxsize=1)
def gl_backend() -> str:
    """The OpenGL platform: MUJOCO_GL if set, else "egl" or "osmesa", whichever works first (probed once)."""
    preset = os.environ.get("MUJOCO_GL", "").strip().lower()
    if preset:
        if preset not in _GL_MODULES:
            raise RuntimeError(f"MUJOCO_GL={preset!r}: the renderer supports {sorted(_GL_MODULES)}")
        return preset
    errors = {}
    for platform in ("egl", "osmesa"):
        errors[platform] = _probe(platform)
        if errors[platform] is None:
            os.environ["MUJOCO_GL"] = platform  # worker processes (and later imports) use the same platform
            return platform
    raise RuntimeError(f"no headless OpenGL: EGL failed ({errors['egl']}); OSMesa failed ({errors['osmesa']}). "
                       + _install_hint())


def _gl_context(platform: str, width: int, height: int):
    if platform in _PYOPENGL_PLATFORM:
        os.environ.setdefault("PYOPENGL_PLATFORM", _PYOPENGL_PLATFORM[platform])
    try:
        import importlib

        ctx = importlib.import_module(_GL_MODULES[platform]).GLContext(width, height)
        ctx.make_current()
    except Exception as e:  # noqa: BLE001 - every backend fails differently (ImportError, RuntimeError, GLError)
        raise RuntimeError(f"could not create an OpenGL context with MUJOCO_GL={platform}: "
                           f"{type(e).__name__}: {e}. {_install_hint()}") from e
    return ctx


# --------------------------------------------------------------------------------------------------------
# Cameras.


def gl_cameras(camera_configs) -> np.ndarray:
    """(C, 10) float64 GL camera rows [pos, forward, up, fovy] for configs ((C, 8) array or CameraConfigs).

    Every config is validated (`CameraConfig.from_array`); ValueError names the offending index.
    """
    from mjx_visuomotor import cameras

    if isinstance(camera_configs, cameras.CameraConfig):
        camera_configs = [camera_configs]
    if not isinstance(camera_configs, Sequence) or (len(camera_configs) and not isinstance(
            camera_configs[0], cameras.CameraConfig)):
        arr = np.asarray(camera_configs, dtype=np.float64)
        if arr.ndim == 1 and arr.shape[0] == cameras.CONFIG_SIZE:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != cameras.CONFIG_SIZE:
            raise ValueError(f"camera_configs must be (C, {cameras.CONFIG_SIZE}) {cameras.CONFIG_FIELDS} or a "
                             f"sequence of CameraConfig, got shape {arr.shape}")
        configs = []
        for i, row in enumerate(arr):
            try:
                configs.append(cameras.CameraConfig.from_array(row))
            except ValueError as e:
                raise ValueError(f"camera config {i}: {e}") from e
    else:
        configs = list(camera_configs)
        for i, cfg in enumerate(configs):
            if not isinstance(cfg, cameras.CameraConfig):
                raise ValueError(f"camera config {i} is a {type(cfg).__name__}, not a CameraConfig")
    out = np.empty((len(configs), GL_CAMERA_SIZE))
    for i, cfg in enumerate(configs):
        pos, quat = cfg.pose()
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        rot = rot.reshape(3, 3)  # columns: camera x (right), y (up), z (back) in world
        out[i] = np.concatenate([pos, -rot[:, 2], rot[:, 1], [cfg.fovy]])
    return out


# --------------------------------------------------------------------------------------------------------
# One GL context rendering tiles into a sheet (used in-process and inside each worker).


def _sheet_shape(height: int, width: int, max_tiles: int) -> tuple[int, int]:
    """(rows, cols) of tiles in the offscreen sheet. The column count depends on the width only, so a tile's
    place in the sheet (and hence its exact pixels) depends only on its index in the call."""
    cols = max(1, MAX_SHEET // width)
    rows = max(1, min(-(-max_tiles // cols), MAX_SHEET // height))
    return rows, cols


class _SheetRenderer:
    """Owns a GL context, an MjrContext, an MjvScene and an MjData for one model copy.

    Tile t of a call (t = state index * tiles per state + view, hand first) goes to slot t mod capacity of the
    sheet, slot s at column s % cols, row s // cols counted from the bottom (GL's origin).
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int, depth: bool, max_tiles: int, platform: str):
        self.height, self.width, self.depth = height, width, depth
        self.rows, self.cols = _sheet_shape(height, width, max_tiles)
        self.capacity = self.rows * self.cols
        self.model = model = copy.deepcopy(model)
        model.vis.global_.offwidth = self.cols * width
        model.vis.global_.offheight = self.rows * height
        model.vis.quality.offsamples = 0
        self._con = None
        self._gl = _gl_context(platform, model.vis.global_.offwidth, model.vis.global_.offheight)
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        if self._con.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN:
            raise RuntimeError("the OpenGL context has no offscreen framebuffer")
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 64)
        for flag in _OFF_FLAGS:
            self._scene.flags[flag] = 0
        self._eyes = self._scene.camera  # the two (stereo) GL cameras; mono rendering uses their average
        self._option = mujoco.MjvOption()
        self._data = mujoco.MjData(model)
        self._hand = mujoco.MjvCamera()
        self._hand.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._hand.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "hand")
        if self._hand.fixedcamid < 0:
            raise ValueError("the model has no camera named 'hand'")
        self.near = float(model.vis.map.znear * model.stat.extent)
        self.far = float(model.vis.map.zfar * model.stat.extent)
        n = self.capacity * height * width
        self._rgb = np.empty(n * 3, np.uint8)
        self._zbuf = np.empty(n, np.float32) if depth else None
        self._rects = [mujoco.MjrRect((s % self.cols) * width, (s // self.cols) * height, width, height)
                       for s in range(self.capacity)]

    def close(self):
        if self._con is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def _set_camera(self, cam: np.ndarray):
        top = self.near * math.tan(math.radians(0.5 * cam[9]))
        for eye in self._eyes:
            eye.pos[:] = cam[0:3]
            eye.forward[:] = cam[3:6]
            eye.up[:] = cam[6:9]
            eye.frustum_near, eye.frustum_far = self.near, self.far
            eye.frustum_top, eye.frustum_bottom, eye.frustum_center = top, -top, 0.0
            eye.frustum_width, eye.orthographic = 0.0, 0

    def render(self, states: np.ndarray, cams: np.ndarray, include_hand: bool, rgb_out: np.ndarray,
               depth_out: np.ndarray | None, first_tile: int = 0):
        """Fill rgb_out (n, C + hand, H, W, 3) [and depth_out (n, C + hand, H, W)], hand last.

        first_tile: index in the whole call of this part's first tile (workers render parts of a call).
        """
        if self._con is None:
            raise RuntimeError("render called after close")
        self._gl.make_current()
        m, d, scn, con = self.model, self._data, self._scene, self._con
        n_cams = len(cams)
        per_state = n_cams + int(include_hand)
        # Render order per state: the hand first (the scene's camera right after mjv_updateScene), then the
        # external cameras; output order: external cameras, then the hand.
        views = ([n_cams] if include_hand else []) + list(range(n_cams))
        flat_rgb = rgb_out.reshape(-1, self.height, self.width, 3)
        flat_depth = None if depth_out is None else depth_out.reshape(-1, self.height, self.width)
        start = slot = first_tile % self.capacity
        pending: list[int] = []
        for b, state in enumerate(states):
            mujoco.mj_setState(m, d, state, STATE_SPEC)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            mujoco.mjv_updateScene(m, d, self._option, None, self._hand, mujoco.mjtCatBit.mjCAT_ALL, scn)
            for j in views:
                if slot == self.capacity:
                    self._flush(start, slot, pending, flat_rgb, flat_depth)
                    start = slot = 0
                    pending = []
                if j < n_cams:
                    self._set_camera(cams[j])
                mujoco.mjr_render(self._rects[slot], scn, con)
                pending.append(b * per_state + j)
                slot += 1
        if pending:
            self._flush(start, slot, pending, flat_rgb, flat_depth)

    def _flush(self, s0: int, s1: int, out_index: list[int], flat_rgb, flat_depth):
        """Read slots [s0, s1) of the sheet (one mjr_readPixels) into the outputs at `out_index`."""
        h, w, cols = self.height, self.width, self.cols
        r0, r1 = s0 // cols, -(-s1 // cols)
        nr = r1 - r0
        rect = mujoco.MjrRect(0, r0 * h, cols * w, nr * h)
        rgb = self._rgb[: nr * h * cols * w * 3].reshape(nr * h, cols * w, 3)
        zbuf = None if self._zbuf is None else self._zbuf[: nr * h * cols * w].reshape(nr * h, cols * w)
        mujoco.mjr_readPixels(rgb, zbuf, rect, self._con)
        lo, hi = s0 - r0 * cols, s1 - r0 * cols
        # GL rows run bottom-up: flip each tile so that image row 0 is the top.
        tiles = rgb.reshape(nr, h, cols, w, 3)[:, ::-1].transpose(0, 2, 1, 3, 4).reshape(nr * cols, h, w, 3)
        flat_rgb[out_index] = tiles[lo:hi]
        if zbuf is not None:
            z = zbuf.reshape(nr, h, cols, w)[:, ::-1].transpose(0, 2, 1, 3).reshape(nr * cols, h, w)[lo:hi]
            flat_depth[out_index] = self._linear_depth(z)

    def _linear_depth(self, z: np.ndarray) -> np.ndarray:
        """Reverse-Z depth buffer values -> metres along the viewing axis (as mujoco.Renderer computes it)."""
        zfar, znear = np.float32(self.far), np.float32(self.near)
        c_coef = -(zfar + znear) / (zfar - znear)
        d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
        c_coef = np.float32(-0.5) * c_coef - np.float32(0.5)
        d_coef = np.float32(-0.5) * d_coef
        return (d_coef / (z.astype(np.float64) + c_coef)).astype(np.float32)


# --------------------------------------------------------------------------------------------------------
# Worker processes.


def _attach(name: str) -> shared_memory.SharedMemory:
    """Attach to the parent's block without letting this process's resource tracker unlink it at exit."""
    try:
        return shared_memory.SharedMemory(name=name, track=False)  # Python >= 3.13
    except TypeError:
        from multiprocessing import resource_tracker

        block = shared_memory.SharedMemory(name=name)
        resource_tracker.unregister(block._name, "shared_memory")  # noqa: SLF001 - the documented workaround
        return block


def _worker_main(fd: int) -> None:
    """Entry point of a worker process (`python -c`, see `_WorkerPool`): render state ranges from shared
    memory as the parent asks, until it sends None."""
    conn = Connection(fd)
    model, height, width, depth, max_tiles, platform, shm_names, shapes = conn.recv()
    os.environ["MUJOCO_GL"] = platform
    blocks, renderer = {}, None
    try:
        blocks = {k: _attach(v) for k, v in shm_names.items()}
        renderer = _SheetRenderer(model, height, width, depth, max_tiles, platform)
        conn.send(("ready", None))
        while (msg := conn.recv()) is not None:
            b0, b1, n_states, n_cams, include_hand = msg
            try:
                per_state = n_cams + int(include_hand)
                states = np.ndarray(shapes["states"], np.float64, blocks["states"].buf)[b0:b1]
                cams = np.ndarray(shapes["cams"], np.float64, blocks["cams"].buf)[:n_cams]
                rgb = np.ndarray((n_states, per_state, height, width, 3), np.uint8, blocks["rgb"].buf)[b0:b1]
                dep = (np.ndarray((n_states, per_state, height, width), np.float32, blocks["depth"].buf)[b0:b1]
                       if depth else None)
                renderer.render(states, cams, include_hand, rgb, dep, first_tile=b0 * per_state)
                conn.send(("ok", None))
            except Exception:  # noqa: BLE001 - reported to the parent, which raises it
                conn.send(("error", traceback.format_exc()))
    except EOFError:  # the parent went away
        pass
    except Exception:  # noqa: BLE001
        with contextlib.suppress(OSError):
            conn.send(("error", traceback.format_exc()))
    finally:
        if renderer is not None:
            renderer.close()
        for b in blocks.values():
            b.close()


_WORKER_CMD = "import sys; from mjx_visuomotor.render import _worker_main; _worker_main(int(sys.argv[1]))"


class _WorkerPool:
    """N persistent worker processes sharing input/output buffers; each renders a contiguous range of states.

    Workers are fresh interpreters (`python -c`; multiprocessing's spawn would re-run the caller's main
    module) that import mujoco and numpy only (JAX_COMPILATION_CACHE_DIR="" keeps the package import from
    importing JAX), so they start in about a second.
    """

    def __init__(self, model, height, width, depth, n_workers, max_batch, max_cameras, platform, lp_threads):
        self.max_batch, self.max_cameras = max_batch, max_cameras
        self.height, self.width, self.depth = height, width, depth
        self._procs, self._conns, self._blocks = [], [], {}
        per_state = max_cameras + 1
        nstate = mujoco.mj_stateSize(model, STATE_SPEC)
        self.shapes = {"states": (max_batch, nstate), "cams": (max(1, max_cameras), GL_CAMERA_SIZE)}
        sizes = {"states": max_batch * nstate * 8, "cams": max(1, max_cameras) * GL_CAMERA_SIZE * 8,
                 "rgb": max_batch * per_state * height * width * 3}
        if depth:
            sizes["depth"] = max_batch * per_state * height * width * 4
        try:
            self._blocks = {k: shared_memory.SharedMemory(create=True, size=v) for k, v in sizes.items()}
            self.states = np.ndarray(self.shapes["states"], np.float64, self._blocks["states"].buf)
            self.cams = np.ndarray(self.shapes["cams"], np.float64, self._blocks["cams"].buf)
            names = {k: b.name for k, b in self._blocks.items()}
            root = str(pathlib.Path(__file__).resolve().parents[1])
            env = dict(os.environ, JAX_COMPILATION_CACHE_DIR="", JAX_PLATFORMS="cpu", MUJOCO_GL=platform,
                       PYTHONPATH=os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
            if lp_threads is not None:
                env.setdefault("LP_NUM_THREADS", str(lp_threads))
            # Every worker's sheet is the one an in-process Renderer would use, so images do not depend on
            # the number of workers.
            init = (model, height, width, depth, max_batch * per_state, platform, names, self.shapes)
            for _ in range(n_workers):
                ours, theirs = socket.socketpair()
                proc = subprocess.Popen([sys.executable, "-c", _WORKER_CMD, str(theirs.fileno())], env=env,
                                        pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL)
                theirs.close()
                self._procs.append(proc)
                self._conns.append(Connection(ours.detach()))
                self._conns[-1].send(init)
            for i in range(n_workers):
                self._receive(i, "ready")
        except BaseException:
            self.close()
            raise

    def _receive(self, i: int, expected: str):
        conn, proc = self._conns[i], self._procs[i]
        while not conn.poll(0.2):
            if proc.poll() is not None:
                raise RuntimeError(f"render worker {i} exited with code {proc.returncode}")
        try:
            kind, payload = conn.recv()
        except EOFError as e:
            raise RuntimeError(f"render worker {i} died (exit code {proc.poll()})") from e
        if kind == "error":
            raise RuntimeError(f"render worker {i} failed:\n{payload}")
        assert kind == expected, kind

    def render(self, states, cams, include_hand):
        n, per_state = len(states), len(cams) + int(include_hand)
        self.states[:n] = states
        self.cams[: len(cams)] = cams
        bounds = np.linspace(0, n, len(self._conns) + 1).round().astype(int)
        busy = []
        for i, (b0, b1) in enumerate(zip(bounds[:-1], bounds[1:])):
            if b1 > b0:
                self._conns[i].send((int(b0), int(b1), n, len(cams), include_hand))
                busy.append(i)
        for i in busy:
            self._receive(i, "ok")
        shape = (n, per_state, self.height, self.width)
        rgb = np.ndarray(shape + (3,), np.uint8, self._blocks["rgb"].buf)
        dep = np.ndarray(shape, np.float32, self._blocks["depth"].buf) if self.depth else None
        return rgb, dep

    def close(self):
        for conn in self._conns:
            with contextlib.suppress(OSError):
                conn.send(None)
        for proc in self._procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for conn in self._conns:
            conn.close()
        self._procs, self._conns = [], []
        for b in self._blocks.values():
            with contextlib.suppress(Exception):
                b.close()
                b.unlink()
        self._blocks = {}


# --------------------------------------------------------------------------------------------------------
# Public API.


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
            from mjx_visuomotor import scene

            model = scene.build_model()
        self.model, self.height, self.width, self.depth = model, int(height), int(width), bool(depth)
        self.workers = _resolve_workers(workers)
        self.max_batch, self.max_cameras = int(max_batch), int(max_cameras)
        self.state_size = mujoco.mj_stateSize(model, STATE_SPEC)
        platform = gl_backend()
        if self.workers == 1:
            self._local = _SheetRenderer(model, self.height, self.width, self.depth,
                                         self.max_batch * (self.max_cameras + 1), platform)
        else:
            self._pool = _WorkerPool(model, self.height, self.width, self.depth, self.workers, self.max_batch,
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

    def render(self, state_vectors, camera_configs=(), include_hand: bool = True) -> dict[str, np.ndarray]:
        """Images of every state from every camera config.

        state_vectors: (B, S) float64 `env.STATE_SPEC` vectors (or one (S,) vector). camera_configs: (C, 8)
        config arrays, a sequence of CameraConfig, or one CameraConfig (C = 0 is allowed with the hand view).
        Returns external (B, C, H, W, 3) uint8 and, with include_hand, hand (B, H, W, 3); with depth=True also
        external_depth (B, C, H, W) and hand_depth (B, H, W), float32 metres.
        """
        if self._local is None and self._pool is None:
            raise RuntimeError("Renderer.render called after close()")
        states = self._check_states(state_vectors)
        cams = gl_cameras(camera_configs)
        n, c, h, w = len(states), len(cams), self.height, self.width
        per_state = c + int(include_hand)
        rgb = np.empty((n, per_state, h, w, 3), np.uint8)
        dep = np.empty((n, per_state, h, w), np.float32) if self.depth else None
        if self._pool is not None and c > self.max_cameras:
            raise ValueError(f"{c} camera configs > max_cameras={self.max_cameras} of this Renderer")
        with self._lock:
            self._render_into(states, cams, include_hand, rgb, dep)
        out = {"external": np.ascontiguousarray(rgb[:, :c])}
        if include_hand:
            out["hand"] = np.ascontiguousarray(rgb[:, c])
        if dep is not None:
            out["external_depth"] = np.ascontiguousarray(dep[:, :c])
            if include_hand:
                out["hand_depth"] = np.ascontiguousarray(dep[:, c])
        return out

    def _render_into(self, states, cams, include_hand, rgb, dep):
        if not rgb.shape[1]:
            return
        # Rounds of at most max_batch states, each starting at the sheet's first slot (the same layout with
        # and without workers).
        for b0 in range(0, len(states), self.max_batch):
            b1 = min(len(states), b0 + self.max_batch)
            if self._local is not None:
                self._local.render(states[b0:b1], cams, include_hand, rgb[b0:b1],
                                   None if dep is None else dep[b0:b1])
                continue
            r, d = self._pool.render(states[b0:b1], cams, include_hand)
            rgb[b0:b1] = r
            if dep is not None:
                dep[b0:b1] = d


_CACHE: dict[tuple, Renderer] = {}


def render_batch(state_vectors, camera_configs=(), *, height: int = 84, width: int = 84, include_hand: bool = True,
                 depth: bool = False, model: mujoco.MjModel | None = None) -> dict[str, np.ndarray]:
    """`Renderer(...).render(...)` with the Renderer kept for later calls (one per model, size and depth)."""
    if model is None:
        from mjx_visuomotor import scene

        model = scene.build_model()
    key = (id(model), int(height), int(width), bool(depth))
    r = _CACHE.get(key)
    if r is None or r.model is not model:
        if len(_CACHE) >= 4:
            _CACHE.pop(next(iter(_CACHE))).close()
        r = _CACHE[key] = Renderer(model, height, width, depth=depth)
    return r.render(state_vectors, camera_configs, include_hand)


# --------------------------------------------------------------------------------------------------------
# A picture.


def expert_mid_episode_state(seed: int = 0) -> np.ndarray:
    """(S,) state vector of the scripted expert holding the cube lifted, for object config 0 (deterministic)."""
    import jax

    from mjx_visuomotor import env as envm
    from mjx_visuomotor import expert, objects

    e = envm.make_env(envm.EnvConfig(backend="mujoco", nthread=1))
    try:
        state = e.reset(jax.random.PRNGKey(seed), objects.canonical_object_configs()[:1])
        _, traj = envm.rollout(e, state, expert.expert_action, n_steps=60)
    finally:
        e.close()
    lifted = np.flatnonzero(traj["lifted"][:, 0])
    t = int(lifted[0]) + 3 if len(lifted) else len(traj["lifted"]) // 2
    return traj["state_vector"][min(t, len(traj["lifted"]) - 1), 0]


def write_render_grid(path, state_vector=None, size: int = 256) -> pathlib.Path:
    """PNG grid of the 6 canonical external views and the hand view of one state (default: the expert
    mid-episode with the cube lifted). Returns the path written."""
    from PIL import Image, ImageDraw

    from mjx_visuomotor import cameras

    path = pathlib.Path(path)
    state = expert_mid_episode_state() if state_vector is None else np.asarray(state_vector, np.float64)
    with Renderer(height=size, width=size, max_batch=1, max_cameras=len(cameras.CANONICAL)) as r:
        out = r.render(state[None], cameras.CANONICAL)
    tiles = list(out["external"][0]) + [out["hand"][0]]
    labels = [f"external {i}: az {c.azimuth:g} el {c.elevation:g} d {c.distance:g} fovy {c.fovy:g}"
              for i, c in enumerate(cameras.CANONICAL)] + ["hand"]
    cols, pad = 4, 4
    rows = -(-len(tiles) // cols)
    grid = Image.new("RGB", (cols * (size + pad) + pad, rows * (size + pad) + pad), (255, 255, 255))
    draw = ImageDraw.Draw(grid)
    for i, (tile, label) in enumerate(zip(tiles, labels)):
        x, y = pad + (i % cols) * (size + pad), pad + (i // cols) * (size + pad)
        grid.paste(Image.fromarray(tile), (x, y))
        draw.text((x + 3, y + 2), label, fill=(255, 255, 255))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    grid.save(tmp, format="PNG")
    tmp.replace(path)
    return path
