"""Rendering throughput: the batched renderer vs a naive per-frame loop vs PyBullet's TinyRenderer.

    uv run --extra pybullet python benchmarks/render_throughput.py [--quick]

For 64, 84 and 128 px square images, RGB frames/s of:
* `render.Renderer.render` on a batch of 64 expert states x the 6 canonical external cameras (the hand view
  off, so frames = 384 per call; the hand view adds a 7th tile per state), in-process (workers=1) and with 2
  worker processes; plus "untiled" (a one-tile sheet: one readPixels per frame) to show what tiling buys;
* the naive loop: `mujoco.Renderer.update_scene` + `render` per frame, same scene and render flags (external
  camera moved with `cameras.set_model_camera`); at 84 px also MuJoCo's default quality (4096 shadow map, 4x
  multisampling, reflections, skybox);
* PyBullet `getCameraImage(ER_TINY_RENDERER, ER_NO_SEGMENTATION_MASK)` from the same 6 camera configs, on
  pybullet_data's plane + table + franka_panda/panda.urdf + cube_small, with the stock visual meshes and with
  the collision meshes as visuals (low-poly, like the MuJoCo scene).
Each figure is the median (and best) over rounds in which every variant runs once in turn (round-robin, so
load from other processes on the shared cores hits all variants alike); the machine and its load are recorded. Writes benchmarks/results/render_throughput.json.
"""

from __future__ import annotations

import argparse
import copy
import os
import pathlib
import re
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import machine, print_table, write_json  # noqa: E402
from tables import fn, opening, section, table  # noqa: E402

mujoco = cameras = render = scene = None  # imported by _import_gl(): MUJOCO_GL must be set before mujoco is


def _import_gl() -> None:
    """Import mujoco and the renderer, MUJOCO_GL set first (mujoco.Renderer, the naive loop, reads it when mujoco
    is imported). Not at the top: the docs import this file for its doc_section, and must not set MUJOCO_GL."""
    global mujoco, cameras, render, scene
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    from mjx_visuomotor import cameras, render
    from mjx_visuomotor.sim import scene

SIZES = (64, 84, 128)
BATCH = 64


def expert_states(n: int = BATCH) -> np.ndarray:
    """n state vectors spread over expert episodes (8 object configs x 8 time steps)."""
    import jax

    from mjx_visuomotor.sim import env as envm
    from mjx_visuomotor.sim import expert, objects

    e = envm.make_env(envm.EnvConfig(backend="mujoco"))
    try:
        s = e.reset(jax.random.PRNGKey(0), objects.canonical_object_configs()[:8])
        _, traj = envm.rollout(e, s, expert.expert_action)
    finally:
        e.close()
    sv = traj["state_vector"]  # (T, 8, S)
    steps = np.linspace(0, sv.shape[0] - 1, -(-n // 8)).round().astype(int)
    return np.ascontiguousarray(sv[steps].reshape(-1, sv.shape[-1])[:n])


class Variant:
    """A named workload: `setup()` returns (run, frames, close); run() renders `frames` frames once."""

    def __init__(self, what, batch, setup):
        self.what, self.batch, self.setup = what, batch, setup
        self.times: list[float] = []


def batched(model, states, configs, size, workers=1, lp_threads=None, include_hand=False):
    def setup():
        r = render.Renderer(model, size, size, max_batch=len(states), max_cameras=len(configs), workers=workers,
                            lp_threads=lp_threads)
        frames = len(states) * (len(configs) + int(include_hand))
        return (lambda: r.render(states, configs, include_hand=include_hand)), frames, r.close
    return setup


def fine_plane_grid(model, states, configs, size):
    """The scene as it was: table and floor planes drawn as 1 cm grids (their default rendering spacing)."""
    m = copy.deepcopy(model)
    for name in ("table", "floor"):
        m.geom_size[m.geom(name).id][2] = 0.01
    return batched(m, states, configs, size)


def untiled(model, states, configs, size):
    def setup():
        saved = render.MAX_SHEET
        render.MAX_SHEET = size  # a one-tile sheet: a readPixels (and its sync) per frame
        try:
            return batched(model, states, configs, size)()
        finally:
            render.MAX_SHEET = saved
    return setup


def naive(model, states, configs, size, default_quality=False):
    def setup():
        m = copy.deepcopy(model)
        if default_quality:  # MuJoCo's defaults: shadow-casting lights, 4096 shadow map, 4x MSAA; all flags on
            m.vis.quality.shadowsize, m.vis.quality.offsamples = 4096, 4
            m.light_castshadow[:] = 1
        d = mujoco.MjData(m)
        ext = m.camera(scene.EXTERNAL_CAMERA).id
        r = mujoco.Renderer(m, size, size)
        if not default_quality:
            for flag in render.OFF_FLAGS:  # the same flags as the batched renderer
                r.scene.flags[flag] = 0

        def run():
            for state in states:
                mujoco.mj_setState(m, d, state, render.STATE_SPEC)
                mujoco.mj_kinematics(m, d)
                for cfg in configs:
                    cameras.set_model_camera(m, ext, cfg)
                    mujoco.mj_camlight(m, d)
                    r.update_scene(d, ext)
                    r.render()

        return run, len(states) * len(configs), r.close
    return setup


def _pybullet_scene(p, low_poly: bool):
    import pybullet_data

    root = pathlib.Path(pybullet_data.getDataPath())
    client = p.connect(p.DIRECT)
    p.setAdditionalSearchPath(str(root), physicsClientId=client)
    p.loadURDF("plane.urdf", physicsClientId=client)
    p.loadURDF("table/table.urdf", [0.5, 0, -0.625], physicsClientId=client)
    urdf = root / "franka_panda" / "panda.urdf"
    tmp = None
    if low_poly:
        text = urdf.read_text().replace("meshes/visual/", "meshes/collision/")
        text = text.replace("package://", f"{urdf.parent}/")
        tmp = tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False)
        tmp.write(text)
        tmp.close()
        urdf = pathlib.Path(tmp.name)
    robot = p.loadURDF(str(urdf), [0, 0, 0], useFixedBase=True, physicsClientId=client)
    p.loadURDF("cube_small.urdf", [0.5, 0, 0.025], physicsClientId=client)
    if tmp is not None:
        os.unlink(tmp.name)
    return client, robot


def pybullet_tiny(states, configs, size, low_poly):
    try:
        import pybullet as p
    except ImportError:
        return None

    def setup():
        client, robot = _pybullet_scene(p, low_poly)
        mats = []
        for cfg in configs:
            pos, quat = cfg.pose()
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, quat)
            up = rot.reshape(3, 3)[:, 1]
            mats.append((p.computeViewMatrix(pos.tolist(), list(cfg.target), up.tolist()),
                         p.computeProjectionMatrixFOV(cfg.fovy, 1.0, 0.01, 10.0)))
        qs = states[:, 1:8]  # arm joints of the MuJoCo states ([time, qpos...])

        def run():
            for q in qs:
                for j in range(7):
                    p.resetJointState(robot, j, float(q[j]), physicsClientId=client)
                for view, proj in mats:
                    p.getCameraImage(size, size, view, proj, renderer=p.ER_TINY_RENDERER,
                                     flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=client)

        return run, len(qs) * len(configs), lambda: p.disconnect(client)
    return setup


def measure(variants: list[Variant], rounds: int) -> None:
    """Round-robin: every round times each variant once, so load from other processes hits all alike."""
    live = []
    try:
        for v in variants:
            run, frames, close = v.setup()
            live.append((v, run, frames, close))
            run()  # warm-up
        for _ in range(rounds):
            for v, run, frames, _ in live:
                t = time.perf_counter()
                run()
                v.times.append(time.perf_counter() - t)
                v.frames = frames
    finally:
        for *_, close in live:
            close()


def gl_info() -> dict:
    with render.Renderer(height=8, width=8, max_batch=1, max_cameras=0):
        from OpenGL import GL

        return {"gl_platform": render.gl_backend(), "gl_renderer": GL.glGetString(GL.GL_RENDERER).decode(),
                "gl_version": GL.glGetString(GL.GL_VERSION).decode()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="84 px only, fewer repeats")
    args = ap.parse_args(argv)
    _import_gl()
    sizes, repeats = ((84,), 3) if args.quick else (SIZES, 5)
    model = scene.build_model()
    configs = cameras.CANONICAL
    states = expert_states()
    info = machine() | gl_info()
    info["affinity"] = len(os.sched_getaffinity(0))
    info["load_before"] = os.getloadavg()
    try:
        import pybullet

        info["pybullet"] = getattr(pybullet, "__version__", "3.2.7")
    except ImportError:
        pass
    rows = []
    for size in sizes:
        few = states[:8]  # the slow loops run on fewer states
        b = f"{BATCH}x6"
        variants = [Variant("batched, workers=1", b, batched(model, states, configs, size)),
                    Variant("batched, workers=2 (LP_NUM_THREADS=1)", b,
                            batched(model, states, configs, size, workers=2, lp_threads=1))]
        if size == 84:  # the choices, measured at the default resolution
            variants += [
                Variant("batched, workers=1, + hand view", f"{BATCH}x(6+1)",
                        batched(model, states, configs, size, include_hand=True)),
                Variant("batched, workers=2 (LP_NUM_THREADS=0)", b,
                        batched(model, states, configs, size, workers=2, lp_threads=0)),
                Variant("batched, untiled (readPixels per frame)", b, untiled(model, states, configs, size)),
                Variant("batched, 1 cm plane grids (scene before)", "8x6", fine_plane_grid(model, few, configs, size))]
        variants.append(Variant("naive mujoco.Renderer loop", b, naive(model, states, configs, size)))
        if size == 84:
            variants.append(Variant("naive loop, MuJoCo default quality", "1x6",
                                    naive(model, few[:1], configs, size, default_quality=True)))
        for low_poly, name in ((False, "stock meshes"), (True, "collision meshes")):
            setup = pybullet_tiny(few, configs, size, low_poly)
            if setup is not None:
                variants.append(Variant(f"PyBullet TinyRenderer, {name}", "8x6", setup))
        measure(variants, repeats)
        for v in variants:
            row = {"what": v.what, "size": size, "batch": v.batch, "frames": v.frames,
                   "frames_per_s": v.frames / statistics.median(v.times), "best_frames_per_s": v.frames / min(v.times),
                   "rounds": len(v.times)}
            rows.append(row)
            print(f"  {v.what:<44} {size:>4} px: {row['frames_per_s']:8.1f} frames/s (best {row['best_frames_per_s']:.1f})",
                  flush=True)
    info["load_after"] = os.getloadavg()

    summary = {}
    for size in sizes:
        by = {r["what"]: r["frames_per_s"] for r in rows if r["size"] == size}
        w1, w2 = by["batched, workers=1"], by["batched, workers=2 (LP_NUM_THREADS=1)"]
        pyb, low = by.get("PyBullet TinyRenderer, stock meshes"), by.get("PyBullet TinyRenderer, collision meshes")
        best = max(w1, w2)
        summary[str(size)] = {"batched_workers_1": w1, "batched_workers_2": w2, "naive": by["naive mujoco.Renderer loop"],
                              "pybullet_stock": pyb, "pybullet_low_poly": low,
                              "speedup_vs_naive": best / by["naive mujoco.Renderer loop"],
                              "speedup_vs_pybullet": best / pyb if pyb else None,
                              "speedup_vs_pybullet_low_poly": best / low if low else None}
    if "84" in summary:
        s84 = summary["84"]
        summary["target_84px_64x6"] = {"frames_per_s": max(s84["batched_workers_1"], s84["batched_workers_2"]),
                                       "needs": 1000.0, "met": max(s84["batched_workers_1"], s84["batched_workers_2"]) >= 1000
                                       and (s84["speedup_vs_pybullet"] or 0) >= 20}
    print()
    print_table(rows, ["what", "size", "batch", "frames_per_s", "best_frames_per_s"])
    print()
    for size in sizes:
        s_ = summary[str(size)]
        extra = (f", {s_['speedup_vs_pybullet']:.0f}x PyBullet ({s_['speedup_vs_pybullet_low_poly']:.0f}x with its "
                 f"low-poly meshes)" if s_["speedup_vs_pybullet"] else "")
        print(f"{size} px: batched {s_['batched_workers_1']:.0f} (1 process) / {s_['batched_workers_2']:.0f} (2 workers) "
              f"frames/s = {s_['speedup_vs_naive']:.1f}x naive{extra}")
    cpu = re.sub(r"\s+", " ", info.get("cpu", ""))
    print(f"machine: {cpu}, {info['cores']} cores ({info['affinity']} usable), {info['gl_renderer']}, "
          f"load {info['load_before'][0]:.2f} -> {info['load_after'][0]:.2f}")
    path = write_json("render_throughput", {"machine": info, "scene": {"ngeom": model.ngeom,
                      "mesh_faces": int(model.nmeshface)}, "rows": rows, "summary": summary})
    print(f"wrote {path}")
    return 0


# --- its section of docs/results (benchmarks/results_doc.py lists the sections) --------------------
COMMAND = "uv run --extra pybullet python benchmarks/render_throughput.py"  # docs' Regenerate line


@section("render_throughput.json")
def doc_section(d: dict, results: pathlib.Path) -> list[str]:
    """This script's section of docs/results, from its file d (results_doc.PAGES places it)."""
    L = opening("### Rendering", ["render_throughput.json"], COMMAND, d.get("machine"))
    sc = d.get("scene") or {}
    L += ["", "RGB frames/s, median (and best) over rounds" +
          (f"; scene: {sc.get('ngeom')} geoms, {fn(sc.get('mesh_faces'))} mesh faces" if sc else "") + ".", ""]
    rows = [[r.get("size"), r.get("what"), r.get("batch"), r.get("frames"), fn(r.get("frames_per_s")),
             fn(r.get("best_frames_per_s")), r.get("rounds")] for r in d.get("rows", [])]
    L += [table(["px", "what", "batch", "frames", "frames/s", "best frames/s", "rounds"], rows), ""]
    summ = d.get("summary") or {}
    sizes = [k for k in summ if k.isdigit()]
    if sizes:
        keys = list(dict.fromkeys(k for s in sizes for k in summ[s]))
        L += ["Speed-ups per size:", "",
              table(["px"] + keys, [[s] + [fn(summ[s].get(k)) for k in keys] for s in sizes]), ""]
    for k, v in summ.items():
        if not k.isdigit() and isinstance(v, dict):
            L += [f"Target `{k}`: " + ", ".join(f"{kk} {fn(vv)}" for kk, vv in v.items()) + ".", ""]
    return L


if __name__ == "__main__":
    raise SystemExit(main())
