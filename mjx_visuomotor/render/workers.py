"""Persistent render worker processes fed through shared memory (`Renderer(workers=N)`)."""

from __future__ import annotations

import contextlib
import os
import pathlib
import signal
import socket
import subprocess
import sys
import traceback
from multiprocessing import shared_memory
from multiprocessing.connection import Connection

import mujoco
import numpy as np

from mjx_visuomotor.render.sheet import GL_CAMERA_SIZE, SheetRenderer
from mjx_visuomotor.sim.state import STATE_SPEC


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
    """Entry point of a worker process (`python -c`, see `WorkerPool`): render state ranges from shared
    memory as the parent asks, until it sends None."""
    # Ctrl-C in a terminal reaches the whole process group: the parent decides when to stop and closes us.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(fd)
    model, height, width, depth, max_tiles, platform, shm_names, shapes = conn.recv()
    os.environ["MUJOCO_GL"] = platform
    blocks, renderer = {}, None
    try:
        blocks = {k: _attach(v) for k, v in shm_names.items()}
        renderer = SheetRenderer(model, height, width, depth, max_tiles, platform)
        conn.send(("ready", None))
        while (msg := conn.recv()) is not None:
            b0, b1, n_states, n_cams, include_hand, draw, first_state = msg
            try:
                per_state = n_cams + int(include_hand)
                states = np.ndarray(shapes["states"], np.float64, blocks["states"].buf)[b0:b1]
                cams = np.ndarray(shapes["cams"], np.float64, blocks["cams"].buf)[b0:b1, :n_cams]
                rgb = np.ndarray((n_states, per_state, height, width, 3), np.uint8, blocks["rgb"].buf)[b0:b1]
                dep = (np.ndarray((n_states, per_state, height, width), np.float32, blocks["depth"].buf)[b0:b1]
                       if depth else None)
                renderer.render(states, cams, include_hand, rgb, dep, first_tile=(first_state + b0) * per_state,
                                draw=draw)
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


_WORKER_CMD = "import sys; from mjx_visuomotor.render.workers import _worker_main; _worker_main(int(sys.argv[1]))"


class WorkerPool:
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
        self.shapes = {"states": (max_batch, nstate), "cams": (max_batch, max(1, max_cameras), GL_CAMERA_SIZE)}
        sizes = {"states": max_batch * nstate * 8, "cams": max_batch * max(1, max_cameras) * GL_CAMERA_SIZE * 8,
                 "rgb": max_batch * per_state * height * width * 3}
        if depth:
            sizes["depth"] = max_batch * per_state * height * width * 4
        try:
            for k, v in sizes.items():  # one at a time, so close() unlinks every block made before an error
                self._blocks[k] = shared_memory.SharedMemory(create=True, size=v)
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

    def render(self, states, cams, include_hand, draw=None, first_state: int = 0):
        """cams: (n, C, 10) GL camera rows, state b seen from cams[b]; draw: see `SheetRenderer.render`;
        first_state: the sheet position of states[0] (state b takes the tiles of state first_state + b)."""
        n, n_cams = len(states), cams.shape[1]
        per_state = n_cams + int(include_hand)
        self.states[:n] = states
        self.cams[:n, :n_cams] = cams
        bounds = np.linspace(0, n, len(self._conns) + 1).round().astype(int)
        busy = []
        for i, (b0, b1) in enumerate(zip(bounds[:-1], bounds[1:])):
            if b1 > b0:
                self._conns[i].send((int(b0), int(b1), n, n_cams, include_hand, draw, int(first_state)))
                busy.append(i)
        for i in busy:
            self._receive(i, "ok")
        shape = (n, per_state, self.height, self.width)
        rgb = np.ndarray(shape + (3,), np.uint8, self._blocks["rgb"].buf)
        dep = np.ndarray(shape, np.float32, self._blocks["depth"].buf) if self.depth else None
        return rgb, dep

    def close(self):
        """Ask the workers to exit and wait for them; whatever interrupts the wait (a second Ctrl-C), the workers
        left are killed and the shared-memory blocks unlinked, so none outlives the pool."""
        try:
            for conn in self._conns:
                with contextlib.suppress(OSError):
                    conn.send(None)
            for proc in self._procs:
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        finally:
            alive = [proc for proc in self._procs if proc.poll() is None]
            for proc in alive:
                proc.kill()
            for conn in self._conns:
                conn.close()
            self._procs, self._conns = [], []
            self.states = self.cams = None  # views of the blocks: drop them before closing the blocks
            for b in self._blocks.values():
                with contextlib.suppress(Exception):
                    b.close()
                with contextlib.suppress(FileNotFoundError):
                    b.unlink()
            self._blocks = {}
            for proc in alive:  # reap the killed workers last: a further Ctrl-C here leaves only a zombie
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=5)


