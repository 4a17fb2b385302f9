"""One GL context rendering many views into viewports of one offscreen framebuffer (a tile "sheet").

All tiles of a call are rendered before one `mjr_readPixels`, so the main thread keeps submitting while
llvmpipe rasterises. A tile's pixels depend on its slot in the sheet (llvmpipe rounds edge pixels by position).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from mjx_visuomotor.render.platform import gl_context
from mjx_visuomotor.sim.state import STATE_SPEC

MAX_SHEET = 2048  # side of the offscreen tile sheet (px); 24 x 24 tiles of 84 px
GL_CAMERA_SIZE = 10  # a GL camera row: pos (3), forward (3), up (3), fovy (deg)
OFF_FLAGS = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX,
              mujoco.mjtRndFlag.mjRND_HAZE, mujoco.mjtRndFlag.mjRND_FOG)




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


class SheetRenderer:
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
        self._gl = gl_context(platform, model.vis.global_.offwidth, model.vis.global_.offheight)
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        if self._con.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN:
            raise RuntimeError("the OpenGL context has no offscreen framebuffer")
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 64)
        for flag in OFF_FLAGS:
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
               depth_out: np.ndarray | None, first_tile: int = 0, draw: tuple[bool, ...] | None = None):
        """Fill rgb_out (n, C + hand, H, W, 3) [and depth_out (n, C + hand, H, W)], hand last. cams: (n, C, 10)
        GL camera rows, state b seen from cams[b].

        first_tile: index in the whole call of this part's first tile (workers render parts of a call).
        draw: per view (C externals, then the hand), whether to render it (None: all). A view not drawn keeps its
        slot in the sheet, so the others get exactly the pixels of a full call; its output is left as it was.
        """
        if self._con is None:
            raise RuntimeError("render called after close")
        self._gl.make_current()
        m, d, scn, con = self.model, self._data, self._scene, self._con
        n_cams = cams.shape[1]
        per_state = n_cams + int(include_hand)
        if draw is not None and len(draw) != per_state:
            raise ValueError(f"draw has {len(draw)} entries for {per_state} views per state")
        # Render order per state: the hand first (the scene's camera right after mjv_updateScene), then the
        # external cameras; output order: external cameras, then the hand.
        views = [j for j in ([n_cams] if include_hand else []) + list(range(n_cams)) if draw is None or draw[j]]
        flat_rgb = rgb_out.reshape(-1, self.height, self.width, 3)
        flat_depth = None if depth_out is None else depth_out.reshape(-1, self.height, self.width)
        slots: list[int] = []  # the sheet slots drawn since the last read, and their output indices
        pending: list[int] = []
        sheet = start = 0
        for b, state in enumerate(states):
            mujoco.mj_setState(m, d, state, STATE_SPEC)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            mujoco.mjv_updateScene(m, d, self._option, None, self._hand, mujoco.mjtCatBit.mjCAT_ALL, scn)
            for j in views:
                # the view's tile in the whole call (hand first per state) and its slot: a sheet holds `capacity`
                tile = first_tile + b * per_state + (0 if j == n_cams else j + int(include_hand))
                if pending and tile // self.capacity != sheet:  # the sheet is full: read it before drawing over it
                    self._flush(start, slots[-1] + 1, slots, pending, flat_rgb, flat_depth)
                    slots, pending = [], []
                if not pending:
                    sheet, start = divmod(tile, self.capacity)
                if j < n_cams:
                    self._set_camera(cams[b, j])
                slot = tile % self.capacity
                mujoco.mjr_render(self._rects[slot], scn, con)
                slots.append(slot)
                pending.append(b * per_state + j)
        if pending:
            self._flush(start, slots[-1] + 1, slots, pending, flat_rgb, flat_depth)

    def _flush(self, s0: int, s1: int, slots: list[int], out_index: list[int], flat_rgb, flat_depth):
        """Read slots [s0, s1) of the sheet (one mjr_readPixels); the tiles at `slots` go to the outputs at
        `out_index`."""
        h, w, cols = self.height, self.width, self.cols
        r0, r1 = s0 // cols, -(-s1 // cols)
        nr = r1 - r0
        rect = mujoco.MjrRect(0, r0 * h, cols * w, nr * h)
        rgb = self._rgb[: nr * h * cols * w * 3].reshape(nr * h, cols * w, 3)
        zbuf = None if self._zbuf is None else self._zbuf[: nr * h * cols * w].reshape(nr * h, cols * w)
        mujoco.mjr_readPixels(rgb, zbuf, rect, self._con)
        at = np.asarray(slots) - r0 * cols
        # GL rows run bottom-up: flip each tile so that image row 0 is the top.
        tiles = rgb.reshape(nr, h, cols, w, 3)[:, ::-1].transpose(0, 2, 1, 3, 4).reshape(nr * cols, h, w, 3)
        flat_rgb[out_index] = tiles[at]
        if zbuf is not None:
            z = zbuf.reshape(nr, h, cols, w)[:, ::-1].transpose(0, 2, 1, 3).reshape(nr * cols, h, w)[at]
            flat_depth[out_index] = self._linear_depth(z)

    def _linear_depth(self, z: np.ndarray) -> np.ndarray:
        """Reverse-Z depth buffer values -> metres along the viewing axis (as mujoco.Renderer computes it)."""
        zfar, znear = np.float32(self.far), np.float32(self.near)
        c_coef = -(zfar + znear) / (zfar - znear)
        d_coef = -(np.float32(2) * zfar * znear) / (zfar - znear)
        c_coef = np.float32(-0.5) * c_coef - np.float32(0.5)
        d_coef = np.float32(-0.5) * d_coef
        return (d_coef / (z.astype(np.float64) + c_coef)).astype(np.float32)


