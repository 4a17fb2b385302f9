import mujoco
import numpy as np
import pytest

from mjx_visuomotor.sim import scene


def test_model_builds_with_named_parts():
    m = scene.build_model()
    assert m.nq == 16 and m.nv == 15 and m.nu == 8  # 7 arm + 2 fingers + cube free joint; 7 + gripper
    for cam in (scene.HAND_CAMERA, scene.EXTERNAL_CAMERA):
        assert m.camera(cam).id >= 0
    assert m.body(scene.CUBE_BODY).id >= 0 and m.nmocap == 1
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_collisions_are_explicit_primitive_pairs():
    m = scene.build_model()
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)  # no implicit pairs
    assert m.npair == 5
    for g in np.concatenate([m.pair_geom1, m.pair_geom2]):
        assert int(m.geom_type[g]) in (int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_PLANE))
    assert m.nmesh > 0  # the robot's meshes remain as visuals


def test_meshes_come_from_the_installed_wheel():
    root = scene.panda_description_dir()
    assert "site-packages" in str(root) or "dist-packages" in str(root)
    assert (root / "meshes" / "collision" / "link0.stl").is_file()


def test_build_is_deterministic_and_mjcf_roundtrips(tmp_path):
    a = scene.build_spec().compile()
    b = scene.build_spec().compile()
    assert scene.model_hash(a) == scene.model_hash(b)
    path = scene.write_mjcf(tmp_path / "scene.xml")
    m = mujoco.MjModel.from_xml_path(str(path))
    assert (m.nq, m.nu, m.ngeom, m.npair) == (a.nq, a.nu, a.ngeom, a.npair)


def test_home_pose_points_the_fingers_down():
    m = scene.build_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    rot = d.site_xmat[m.site(scene.TCP_SITE).id].reshape(3, 3)
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-6)
    for _ in range(400):  # gravity compensation + servos hold the home pose
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(d.qpos[:7], scene.HOME_QPOS, atol=5e-3)


def test_bad_scene_config_is_rejected():
    with pytest.raises(ValueError, match="cube_half_size"):
        scene.SceneConfig(cube_half_size=0.2)
