"""OpenGL platform for headless rendering: EGL, else OSMesa (probed once in a subprocess), with install hints."""

from __future__ import annotations

import functools
import os
import subprocess
import sys

DEBIAN_PACKAGES = {
    "egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0"),
    "osmesa": ("libosmesa6",),
}
"""Debian/Ubuntu packages for each headless platform (`libgl1-mesa-dri` holds llvmpipe)."""

_GL_MODULES = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}
_PYOPENGL_PLATFORM = {"egl": "egl", "osmesa": "osmesa"}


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


def gl_context(platform: str, width: int, height: int):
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

