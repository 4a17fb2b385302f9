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

from mjx_visuomotor.render.platform import DEBIAN_PACKAGES, gl_backend
from mjx_visuomotor.render.renderer import Renderer, render_batch
from mjx_visuomotor.render.sheet import GL_CAMERA_SIZE, MAX_SHEET, OFF_FLAGS, gl_cameras
from mjx_visuomotor.sim.state import STATE_SPEC

__all__ = ["DEBIAN_PACKAGES", "GL_CAMERA_SIZE", "MAX_SHEET", "OFF_FLAGS", "STATE_SPEC", "Renderer", "gl_backend",
           "gl_cameras", "render_batch"]
