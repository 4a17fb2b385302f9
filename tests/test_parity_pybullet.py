"""Parity with the PyBullet reference scene (the paper's simulator): kinematics, cameras, silhouettes, expert.

Needs the `pybullet` extra (skipped without it). The measurements live in `mjx_visuomotor.reference.parity`;
each test prints what it measured (`pytest -s` or `-rA` shows it).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (conftest has set it: EGL, else OSMesa)

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="the PyBullet reference needs the `pybullet` extra")

from mjx_visuomotor import cameras  # noqa: E402
from mjx_visuomotor.reference import parity, pybullet_scene as pbs  # noqa: E402

# Thresholds of the issue; never loosened silently.
FK_MM, FK_DEG = 1.0, 0.5
PROJECTION_PX = 0.5
SILHOUETTE_IOU = 0.9
EE_RMS_M = 0.02
# Every episode: measured max 2.40 cm and 2 of 20 above EE_RMS_M with the noise-robust expert (see the test).
EE_RMS_MAX_M = 0.026
EE_RMS_MAX_ABOVE = 2


# ------------------------------------------------------------------------------------------ packaging


def test_main_package_never_imports_pybullet():
    code = ("import sys; import mjx_visuomotor, mjx_visuomotor.sim.env, mjx_visuomotor.sim.scene, mjx_visuomotor.sim.expert, "
            "mjx_visuomotor.reference; assert 'pybullet' not in sys.modules, 'pybullet imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_missing_pybullet_gives_the_install_hint():
    code = ("import sys; sys.modules['pybullet'] = None\n"
            "try:\n    import mjx_visuomotor.reference.pybullet_scene\nexcept ImportError as e:\n"
            "    assert 'pybullet' in str(e) and 'extra' in str(e), e\nelse:\n    raise SystemExit('no ImportError')")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_two_panda_urdfs_share_the_kinematic_chain():
    diffs = pbs.urdf_differences()
    print("\n".join(diffs))
    assert diffs[0].startswith("kinematic chain (joint origins, axes) identical")
    assert any("panda_grasptarget at hand z=0.105" in d for d in diffs)


# ------------------------------------------------------------------------------------- kinematics


@pytest.mark.parametrize("urdf", pbs.URDF_SOURCES)
def test_forward_kinematics_agree_on_100_random_configurations(urdf):
    r = parity.forward_kinematics(n=100, seed=0, urdf=urdf)
    print(f"\n{urdf}: TCP max {r['max_pos_mm']:.2e} mm / {r['max_rot_deg']:.2e} deg; controller 54-vector max "
          f"{r['max_sensordata']:.2e}; hand camera {r['max_cam_pos_mm']:.2e} mm / {r['max_cam_rot_deg']:.2e} deg; "
          f"URDF tool link vs scene TCP {r['max_urdf_tool_mm']:.3f} mm")
    assert r["max_pos_mm"] < FK_MM and r["max_rot_deg"] < FK_DEG
    assert r["max_cam_pos_mm"] < FK_MM and r["max_cam_rot_deg"] < FK_DEG
    assert r["max_sensordata"] < 1e-4  # the controller sees the same kinematics
    if urdf == "example-robot-data":
        assert r["max_urdf_tool_mm"] < FK_MM  # its panda_hand_tcp is the scene's TCP
    else:
        # pybullet_data's panda_grasptarget sits 0.105 m from the hand, 1.6 mm past the scene's TCP.
        np.testing.assert_allclose(r["per_config"]["urdf_tool_mm"], 1.6, atol=0.01)


# ---------------------------------------------------------------------------------------- cameras


def test_project_matches_pybullet_view_and_projection_matrices():
    r = parity.projection(n_points=500, seed=0, sizes=((84, 84), (640, 480)))
    print(f"\nmax pixel deviation {r['max_px']:.2e} px, depth {r['max_depth_m']:.2e} m over "
          f"{len(r['per_camera'])} (camera, size) pairs")
    assert r["max_px"] < PROJECTION_PX


def test_cube_silhouettes_overlap_in_both_renderers():
    r = parity.silhouettes(object_config_indices=(0, 1, 2), width=320, height=240, pixel_centers=True)
    print(f"\nIoU per canonical camera (min over 3 object configs, 320x240, TinyRenderer half-pixel corrected): "
          f"{np.round(r['iou_per_camera'], 4).tolist()}; cube pixels min {int(r['cube_pixels'].min())}")
    assert r["iou_per_camera"].shape == (len(cameras.CANONICAL),)
    assert np.all(r["iou_per_camera"] >= SILHOUETTE_IOU)


def test_cube_silhouettes_overlap_with_raw_tinyrenderer_output():
    """PyBullet as shipped: TinyRenderer samples pixel corners (half a pixel off OpenGL's centres)."""
    r = parity.silhouettes(object_config_indices=(0,), width=640, height=480, pixel_centers=False)
    print(f"\nraw TinyRenderer IoU per canonical camera (640x480): {np.round(r['iou_per_camera'], 4).tolist()}")
    assert np.all(r["iou_per_camera"] >= SILHOUETTE_IOU)


# ----------------------------------------------------------------------------------------- expert


def test_pybullet_env_starts_where_mujoco_does(c_env):
    import jax

    from mjx_visuomotor.sim import objects

    oc = objects.canonical_object_configs()[:3]
    mj = c_env.reset(jax.random.PRNGKey(4), oc)
    env = pbs.PyBulletEnv(c_env.cfg)
    try:
        pb = env.reset(jax.random.PRNGKey(4), oc)
        np.testing.assert_allclose(pb.qpos, mj.qpos, atol=1e-6)
        np.testing.assert_allclose(pb.sensordata, mj.sensordata, atol=1e-5)
        np.testing.assert_allclose(pb.target_pos, mj.target_pos, atol=1e-6)
        stale = pb
        pb = env.step(pb, np.concatenate([np.asarray(pb.ee_pos), np.zeros((3, 1))], axis=1))
        with pytest.raises(ValueError, match="stateful"):
            env.step(stale, np.zeros((3, 4)))
    finally:
        env.close()


@pytest.fixture(scope="module")
def expert_parity(c_env):
    """The scripted expert on the 20 canonical object configurations in both simulators (same initial states)."""
    return parity.expert(mujoco_env=c_env)


def _episodes(values, scale=1.0):
    return ", ".join(f"{i}: {v * scale:.1f}" for i, v in enumerate(values))


def test_expert_succeeds_in_mujoco(expert_parity):
    assert expert_parity.success_mujoco.all(), f"MuJoCo failures: {np.where(~expert_parity.success_mujoco)[0]}"


def test_expert_succeeds_in_pybullet(expert_parity):
    assert expert_parity.success_pybullet.all(), f"PyBullet failures: {np.where(~expert_parity.success_pybullet)[0]}"


def test_free_space_motion_agrees(expert_parity):
    """Same controller, same kinematics, matched servos: before the first grasp the hands move alike."""
    a = expert_parity.approach_rms_m
    print(f"\napproach-phase EE RMS (cm) per episode: {_episodes(a, 100)}")
    assert a.max() < 0.01, f"approach-phase EE RMS up to {a.max() * 100:.2f} cm"


def test_median_episode_trajectory_within_2cm(expert_parity):
    rms = expert_parity.rms_m
    print(f"\nEE RMS (cm) per episode: {_episodes(rms, 100)}; median {np.median(rms) * 100:.2f}, "
          f"max {rms.max() * 100:.2f}")
    for key in ("lifted", "success"):
        mj, pb = expert_parity.first_step(key)
        print(f"first '{key}' step, MuJoCo - PyBullet per episode: {(mj - pb).tolist()}")
    assert np.median(rms) <= EE_RMS_M


def test_every_episode_trajectory_within_the_measured_bound(expert_parity):
    """Not every episode meets 2 cm: measured (gripper kp 800, the noise-robust expert of 2026-12-13) per-episode
    EE RMS median 1.15 cm, max 2.40 cm, 2 of 20 episodes above 2 cm (episodes 4: 2.16, 11: 2.40; approach-phase
    RMS <= 0.84 cm; the earlier expert: median 1.16, max 2.37, 1 of 20). The deviations come from the grasp, not the
    controller: the yaw-blind expert squeezes yawed cubes into line by contact creep, which MuJoCo's soft
    contacts and Bullet's rigid ones (+ CFM) resolve a few control steps apart (phase timing). Asserted: the
    measured state, so that any drift in either simulator fails here."""
    rms = expert_parity.rms_m
    above = int(np.sum(rms > EE_RMS_M))
    msg = (f"{above} of {len(rms)} episodes above 2 cm RMS; median {np.median(rms) * 100:.2f} cm, "
           f"max {rms.max() * 100:.2f} cm")
    assert rms.max() < EE_RMS_MAX_M, msg
    assert above <= EE_RMS_MAX_ABOVE, msg
