"""The simulator: scene, object configurations, Cartesian controller, two-backend environment, scripted expert.

Import the modules directly (`from mjx_visuomotor.sim import env, expert`); this package imports nothing by
itself, so `sim.state` stays importable without JAX (render workers use it).
"""
