"""Reference implementations beside the main path: the same scene, cameras and expert in PyBullet.

PyBullet (the simulator of the paper's original code) is a yardstick only: nothing in `mjx_visuomotor`
imports this subpackage. `from mjx_visuomotor.reference import pybullet_scene` needs the `pybullet` extra
(`pip install mjx-visuomotor[pybullet]` / `uv sync --extra pybullet`) and raises ImportError saying so.
"""

from __future__ import annotations

import importlib

INSTALL_HINT = ("PyBullet is not installed; the reference scene needs the optional extra: "
                "`pip install 'mjx-visuomotor[pybullet]'` (or `uv sync --extra pybullet`)")


def require_pybullet():
    """Import and return the `pybullet` module, or raise ImportError with the install hint."""
    try:
        return importlib.import_module("pybullet")
    except ImportError as e:
        raise ImportError(INSTALL_HINT) from e


def pybullet_available() -> bool:
    try:
        require_pybullet()
    except ImportError:
        return False
    return True
