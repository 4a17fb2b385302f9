"""Watching an episode in MuJoCo's interactive viewer (`mjxv view`): a stored episode's states, or one closed-loop
episode of a policy, replayed at the control rate.

    states, dt = view.dataset_episode("data/demos.hdf5", episode=3)
    view.replay(scene.build_model(), states, dt)                  # needs a display

Every stored step holds the full simulator state (`sim.state.STATE_SPEC`), so a replay is `mj_setState` +
`mj_forward` per step: what the viewer shows is what was simulated, not a re-simulation. The viewer needs a
display; `display_problem` says why there is none (checked before any work, so `mjxv view` on a headless machine
exits 2 with one line; `mjxv evaluate --video DIR` is the headless way to watch episodes).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np


def display_problem() -> str | None:
    """Why the interactive viewer cannot open here (None: a display seems to exist). Linux needs an X11 or Wayland
    display; macOS and Windows always have one (macOS also needs `mjpython`, which the viewer itself reports)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return ("no display: DISPLAY and WAYLAND_DISPLAY are unset, so MuJoCo's interactive viewer cannot open "
                "(for videos on a headless machine: mjxv evaluate --checkpoint RUN --video DIR)")
    return None


def dataset_episode(path: str | os.PathLike, episode: int = 0) -> tuple[np.ndarray, float]:
    """(T, S) stored states of demo `episode` of a dataset, and the control period (s) between them. ValueError
    naming the episode when the file has no such demo."""
    from mjx_visuomotor import data

    info = data.validate_dataset(path)
    if not 0 <= episode < info.num_episodes:
        raise ValueError(f"--episode {episode}: {path} holds demos 0 to {info.num_episodes - 1}")
    with data.open_dataset(path) as f:
        states = np.asarray(f[f"data/demo_{episode}/states"], np.float64)
    args = info.env_args
    hz = args.get("control_hz") or args.get("env_kwargs", {}).get("control_hz")
    return states, 1.0 / float(hz) if hz else _control_dt()


def _control_dt() -> float:
    from mjx_visuomotor.sim import env as envm

    return 1.0 / float(envm.EnvConfig().control_hz)


def apply_state(model, d, state: np.ndarray) -> None:
    """Put one stored `STATE_SPEC` vector into `d` and recompute positions (what the viewer draws)."""
    import mujoco

    from mjx_visuomotor.sim import state as statem

    mujoco.mj_setState(model, d, np.asarray(state, np.float64), statem.STATE_SPEC)
    mujoco.mj_forward(model, d)


def check_states(model, states: np.ndarray) -> np.ndarray:
    """(T, S) states whose width matches `model`'s state size (ValueError otherwise: another scene's file)."""
    from mjx_visuomotor.sim import state as statem

    s = np.asarray(states, np.float64)
    size = statem.state_size(model)
    if s.ndim != 2 or s.shape[1] != size or len(s) == 0:
        raise ValueError(f"states have shape {s.shape}; this scene's states are (T >= 1, {size})")
    return s


def replay(model, states: np.ndarray, dt: float, *, speed: float = 1.0, loop: bool = False,
           log=print) -> None:
    """Replay (T, S) states in the interactive viewer at `speed` x real time until the window closes (or once,
    unless loop)."""
    import mujoco
    import mujoco.viewer

    from mjx_visuomotor import interrupt

    states = check_states(model, states)
    d = mujoco.MjData(model)
    apply_state(model, d, states[0])
    with mujoco.viewer.launch_passive(model, d) as viewer:
        log(f"replaying {len(states)} steps at {speed:g}x; close the window (or Ctrl-C) to stop")
        while viewer.is_running():
            for s in states:
                t0 = time.perf_counter()
                apply_state(model, d, s)
                viewer.sync()
                interrupt.check()
                if not viewer.is_running():
                    return
                time.sleep(max(0.0, dt / speed - (time.perf_counter() - t0)))
            if not loop:
                return


def policy_episode(base, camera, seed: int | None = None, episode: int = 0) -> tuple[np.ndarray, bool]:
    """(T, S) states of closed-loop episode `episode` of a baseline run's policy at `camera` (the run's evaluation
    configurations by default), and whether it placed the cube."""
    from mjx_visuomotor import rollout
    from mjx_visuomotor.learn import policy as policym
    from mjx_visuomotor.render import Renderer
    from mjx_visuomotor.sim import env as envm, objects

    seed = base.eval_seed if seed is None else seed
    env = envm.make_env(base.env_config)
    renderer = Renderer(env.model, base.image_size, base.image_size, workers=1, max_batch=1, max_cameras=1)
    try:
        oc = objects.sample_object_configs(seed, episode + 1)[episode:]
        res = rollout.rollout(env, renderer, [camera], oc, policy=policym.make_act(base.policy), params=base.params,
                              beta=0.0, seed=seed, episode_ids=[episode], record_images=False)
    finally:
        renderer.close()
        if hasattr(env, "close"):
            env.close()
    return res.states[0], bool(res.success[0, -1])


def scene_model():
    """The scene every dataset and run of this package is simulated in."""
    from mjx_visuomotor.sim import scene

    return scene.build_model()

