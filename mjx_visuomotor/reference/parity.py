"""Measurements of how far the MuJoCo scene and the PyBullet reference agree (used by the parity tests).

Each function returns plain numbers (and per-item arrays) so that tests can assert thresholds and reports
can print the deviations themselves:

* `forward_kinematics`: TCP pose (and the controller's whole 54-vector) over random joint configurations.
* `projection`: `cameras.project` against PyBullet's view/projection matrices on random points.
* `silhouettes`: the cube's mask rendered by MuJoCo and by PyBullet's TinyRenderer, IoU per camera.
* `expert`: the scripted expert on both simulators, success and end-effector trajectory RMS per episode.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import numpy as np

from mjx_visuomotor import cameras
from mjx_visuomotor.sim import controller, env as envm, expert as expertm, objects, scene
from mjx_visuomotor.reference import pybullet_scene as pbs


def _rot_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (deg) of the rotation taking (..., 3, 3) `a` to `b`."""
    cos = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1) / 2
    return np.rad2deg(np.arccos(np.clip(cos, -1.0, 1.0)))


def random_joint_configs(n: int, seed: int = 0, scene_cfg: scene.SceneConfig = scene.SceneConfig()) -> np.ndarray:
    """(n, 7) arm configurations uniform within the scene's joint limits."""
    lo, hi = scene.arm_joint_limits(scene.build_model(scene_cfg))
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, 7))


def forward_kinematics(n: int = 100, seed: int = 0, urdf: str = "example-robot-data") -> dict:
    """TCP position (mm) / orientation (deg) deviations and the 54-vector's max abs deviation over `n`
    random joint configurations; also the hand camera's pose and, for the example-robot-data URDF, the
    URDF's own tool link (`panda_hand_tcp`, or pybullet_data's `panda_grasptarget`) against the scene's TCP."""
    import mujoco

    m = scene.build_model()
    d = mujoco.MjData(m)
    s = pbs.PyBulletScene(pb_cfg=pbs.PyBulletConfig(urdf=urdf))
    tcp, cam = m.site(scene.TCP_SITE).id, m.camera(scene.HAND_CAMERA).id
    urdf_tcp = s.link_index("panda_hand_tcp")
    urdf_tcp = s.link_index("panda_grasptarget") if urdf_tcp is None else urdf_tcp
    out = {k: [] for k in ("pos_mm", "rot_deg", "sensordata", "cam_pos_mm", "cam_rot_deg", "urdf_tool_mm")}
    try:
        for q in random_joint_configs(n, seed):
            d.qpos[:7] = q
            mujoco.mj_forward(m, d)
            s.set_state(q, [scene.GRIPPER_OPEN] * 2, [0.5, 0.0, 0.025], [1, 0, 0, 0], [0.5, 0.2])
            pos, rot = s.tcp_pose()
            out["pos_mm"].append(1e3 * np.linalg.norm(pos - d.site_xpos[tcp]))
            out["rot_deg"].append(_rot_angle_deg(rot, d.site_xmat[tcp].reshape(3, 3)))
            out["sensordata"].append(np.max(np.abs(s.sensordata() - d.sensordata)))
            cpos, crot, _ = s.hand_camera_pose()
            out["cam_pos_mm"].append(1e3 * np.linalg.norm(cpos - d.cam_xpos[cam]))
            out["cam_rot_deg"].append(_rot_angle_deg(crot, d.cam_xmat[cam].reshape(3, 3)))
            if urdf_tcp is not None:
                out["urdf_tool_mm"].append(1e3 * np.linalg.norm(s.link_frame(urdf_tcp)[0] - d.site_xpos[tcp]))
    finally:
        s.close()
    res = {k: np.asarray(v) for k, v in out.items()}
    return {"n": n, "urdf": urdf, **{f"max_{k}": float(v.max()) if v.size else None for k, v in res.items()},
            "per_config": res}


def projection(n_points: int = 500, seed: int = 0, sizes=((84, 84), (640, 480)),
               configs=cameras.CANONICAL) -> dict:
    """Max pixel distance between `cameras.project` and PyBullet's matrices (`project_gl`) over random
    points in the workspace (x 0.2-0.8, y +-0.4, z 0-0.5) in front of each camera."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([0.2, -0.4, 0.0], [0.8, 0.4, 0.5], size=(n_points, 3))
    per = {}
    for i, cfg in enumerate(configs):
        for w, h in sizes:
            pos, quat = cfg.pose()
            uv, depth = cameras.project(pts, cameras.intrinsics(cfg.fovy, w, h), cameras.extrinsics(pos, quat))
            view, proj = pbs.camera_matrices(cfg, w, h)
            uv_pb, depth_pb = pbs.project_gl(pts, view, proj, w, h)
            front = np.asarray(depth) > 0
            per[(i, w, h)] = (float(np.max(np.linalg.norm(np.asarray(uv, np.float64)[front] - uv_pb[front], axis=-1))),
                              float(np.max(np.abs(np.asarray(depth)[front] - depth_pb[front]))))
    return {"max_px": max(v[0] for v in per.values()), "max_depth_m": max(v[1] for v in per.values()),
            "per_camera": per}


def silhouettes(object_config_indices=(0, 1, 2), width: int = 320, height: int = 240,
                configs=cameras.CANONICAL, pixel_centers: bool = True) -> dict:
    """IoU of the cube's mask in MuJoCo (segmentation render) and PyBullet (TinyRenderer) per camera config
    (min over the object configurations), arm at the home pose.

    Needs an offscreen OpenGL platform for MuJoCo, chosen when `mujoco` is first imported: set MUJOCO_GL
    (egl or osmesa) in the environment before that.
    """
    import mujoco

    m = scene.build_spec().compile()  # own copy: the external camera is moved in place
    d = mujoco.MjData(m)
    ext, cube = m.camera(scene.EXTERNAL_CAMERA).id, m.geom(scene.CUBE_BODY).id
    s = pbs.PyBulletScene()
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as e:  # noqa: BLE001 - mujoco raises FatalError/RuntimeError depending on the platform
        s.close()
        raise RuntimeError(f"MuJoCo could not create an OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}); "
                           "set MUJOCO_GL=egl or osmesa before importing mujoco") from e
    renderer.enable_segmentation_rendering()
    ious = np.ones((len(configs), len(object_config_indices)))
    pixels = np.zeros_like(ious)
    try:
        ocs = objects.canonical_object_configs()
        for k, oi in enumerate(object_config_indices):
            o = ocs[oi]
            quat = np.array([np.cos(o[2] / 2), 0, 0, np.sin(o[2] / 2)])
            cube_pos = [o[0], o[1], scene.SceneConfig().cube_half_size]
            mujoco.mj_resetDataKeyframe(m, d, 0)
            d.qpos[9:12], d.qpos[12:16], d.mocap_pos[0] = cube_pos, quat, [o[3], o[4], 0.0]
            s.set_state(scene.HOME_QPOS, [scene.GRIPPER_OPEN] * 2, cube_pos, quat, o[3:5])
            for c, cfg in enumerate(configs):
                cameras.set_model_camera(m, ext, cfg)
                mujoco.mj_forward(m, d)
                renderer.update_scene(d, camera=ext)
                seg = renderer.render()
                mask_mj = (seg[..., 0] == cube) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
                _, seg_pb = s.render(cfg, width, height, pixel_centers=pixel_centers)
                mask_pb = seg_pb == s.cube
                union = np.sum(mask_mj | mask_pb)
                ious[c, k] = np.sum(mask_mj & mask_pb) / union if union else 1.0
                pixels[c, k] = mask_mj.sum()
    finally:
        renderer.close()
        s.close()
    return {"iou_per_camera": ious.min(axis=1), "iou": ious, "cube_pixels": pixels, "size": (width, height),
            "pixel_centers": pixel_centers}


@dataclasses.dataclass
class ExpertParity:
    success_mujoco: np.ndarray  # (B,) bool
    success_pybullet: np.ndarray
    rms_m: np.ndarray  # (B,) end-effector trajectory RMS over the episode
    approach_rms_m: np.ndarray  # (B,) RMS over the steps before either simulator first closes the gripper
    traj_mujoco: dict
    traj_pybullet: dict

    def first_step(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """Per episode, the first control step at which `key` ("lifted", "success") holds: (MuJoCo, PyBullet);
        -1 where it never does. Differences here are the phase-timing part of the trajectory RMS."""
        def first(x):
            x = np.asarray(x, bool)
            return np.where(x.any(0), np.argmax(x, 0), -1)
        return first(self.traj_mujoco[key]), first(self.traj_pybullet[key])

    def summary(self) -> dict:
        return {"success_mujoco": int(self.success_mujoco.sum()), "success_pybullet": int(self.success_pybullet.sum()),
                "n": len(self.rms_m), "rms_cm_median": float(np.median(self.rms_m) * 100),
                "rms_cm_max": float(self.rms_m.max() * 100),
                "approach_rms_cm_max": float(self.approach_rms_m.max() * 100)}


def expert(object_configs=None, key=None, mujoco_env=None, pb_cfg: pbs.PyBulletConfig = pbs.PyBulletConfig(),
           cfg: envm.EnvConfig = envm.EnvConfig(backend="mujoco")) -> ExpertParity:
    """Roll out `expert.expert_action` for `cfg.episode_length` control steps in MuJoCo (`env.rollout`, C
    backend) and in PyBullet (`PyBulletEnv`), from the same initial states; compare."""
    oc = objects.canonical_object_configs() if object_configs is None else np.asarray(object_configs)
    key = jax.random.PRNGKey(0) if key is None else key
    policy = jax.jit(expertm.expert_action)
    own = mujoco_env is None
    mj = envm.make_env(cfg) if own else mujoco_env
    pb = pbs.PyBulletEnv(mj.cfg, pb_cfg)
    try:
        fin_mj, traj_mj = envm.rollout(mj, mj.reset(key, oc), policy)
        fin_pb, traj_pb = envm.rollout(pb, pb.reset(key, oc), policy)
    finally:
        pb.close()
        if own:
            mj.close()
    dist = np.linalg.norm(np.asarray(traj_mj["ee_pos"], np.float64) - np.asarray(traj_pb["ee_pos"], np.float64),
                          axis=-1)
    closing = (traj_mj["action"][..., 3] > controller.GRIPPER_CLOSED_THRESHOLD) | (
        traj_pb["action"][..., 3] > controller.GRIPPER_CLOSED_THRESHOLD)
    first_close = np.where(closing.any(0), np.argmax(closing, 0), len(dist))
    approach = np.array([np.sqrt(np.mean(dist[: max(t, 1), b] ** 2)) for b, t in enumerate(first_close)])
    return ExpertParity(np.asarray(fin_mj.success), np.asarray(fin_pb.success), np.sqrt(np.mean(dist**2, 0)),
                        approach, traj_mj, traj_pb)
