"""The README picture: the 6 canonical external views and the hand view of one state (`mjxv render-grid`)."""

from __future__ import annotations

import pathlib

import numpy as np

from mjx_visuomotor.data import atomic
from mjx_visuomotor.render import Renderer


def expert_mid_episode_state(seed: int = 0) -> np.ndarray:
    """(S,) state vector of the scripted expert holding the cube lifted, for object config 0 (deterministic)."""
    from mjx_visuomotor import rollout
    from mjx_visuomotor.sim import env as envm
    from mjx_visuomotor.sim import objects

    e = envm.make_env(envm.EnvConfig(backend="mujoco", nthread=1))
    try:
        res = rollout.rollout(e, None, [], objects.canonical_object_configs()[:1], seed=seed, n_steps=60,
                              record_images=False)
    finally:
        e.close()
    lifted = np.flatnonzero(res.lifted[0])
    t = int(lifted[0]) + 3 if len(lifted) else res.n_steps // 2
    return res.states[0, min(t, res.n_steps - 1)]


def write_render_grid(path, state_vector=None, size: int = 256, text: dict[str, str] | None = None) -> pathlib.Path:
    """PNG grid of the 6 canonical external views and the hand view of one state (default: the expert
    mid-episode with the cube lifted), with `text` as PNG text chunks (mjxv records its invocation there).
    Returns the path written."""
    from PIL import Image, ImageDraw, PngImagePlugin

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
    info = PngImagePlugin.PngInfo()
    for key, value in (text or {}).items():
        info.add_text(key, value)
    return atomic.write_with(path, lambda tmp: grid.save(tmp, format="PNG", pnginfo=info))
