"""mjx_visuomotor: meta-learning for multi-view visuomotor systems on MuJoCo / MJX."""

from mjx_visuomotor import _xla

_xla.apply()  # must run before JAX initialises its CPU backend

__version__ = "0.1.0"
