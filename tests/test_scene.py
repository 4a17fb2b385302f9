import copy
import os
import shutil
import subprocess
import sys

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


# The compiled scene's content hash (every physics and pixel field, `scene.model_hash`), pinned: datasets store it
# to detect a scene that changed under them. If a change to the scene is intended, this value changes with it.
SCENE_HASH = "9d197b6db67b7b88"


def test_build_is_deterministic_and_pinned():
    a = scene.build_spec().compile()
    b = scene.build_spec().compile()
    assert scene.model_hash(a) == scene.model_hash(b) == SCENE_HASH


def test_the_written_mjcf_is_the_same_physics(tmp_path):
    """The MJCF `mjxv scene` writes compiles to the same model (every field the physics uses, to the precision
    the XML carries) and steps the same way."""
    a = scene.build_spec().compile()
    m = mujoco.MjModel.from_xml_path(str(scene.write_mjcf(tmp_path / "scene.xml")))
    assert (m.nq, m.nv, m.nu, m.nbody, m.ngeom, m.npair, m.ncam, m.nmesh) == (
        a.nq, a.nv, a.nu, a.nbody, a.ngeom, a.npair, a.ncam, a.nmesh)
    for field in ("body_mass", "body_inertia", "body_pos", "geom_size", "geom_friction", "geom_pos", "jnt_range",
                  "dof_damping", "actuator_gainprm", "actuator_biasprm", "actuator_ctrlrange", "cam_fovy",
                  "pair_friction", "key_qpos"):
        np.testing.assert_allclose(getattr(m, field), getattr(a, field), rtol=1e-5, atol=1e-7, err_msg=field)
    assert (m.opt.timestep, m.opt.solver, m.opt.integrator) == (a.opt.timestep, a.opt.solver, a.opt.integrator)
    da, dm = mujoco.MjData(a), mujoco.MjData(m)
    for model, d in ((a, da), (m, dm)):
        mujoco.mj_resetDataKeyframe(model, d, 0)
        d.ctrl[:] = model.key_ctrl[0] + 0.05  # move every joint a little from the home pose
        mujoco.mj_step(model, d, 200)
    np.testing.assert_allclose(dm.qpos, da.qpos, atol=1e-5)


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


def test_arm_joint_limits_come_from_the_model():
    m = copy.deepcopy(scene.build_model())
    low, high = scene.arm_joint_limits(m)
    assert low.shape == high.shape == (7,) and np.all(low < high)
    np.testing.assert_array_equal(low, [m.jnt_range[m.joint(j).id][0] for j in scene.ARM_JOINTS])
    assert -0.0698 in np.round(high, 4) and low[5] < 0 < high[5]  # joint 4 never straight; joint 6 past 0
    m.jnt_range[m.joint("panda_joint2").id] = [-1.0, 1.0]
    np.testing.assert_array_equal(scene.arm_joint_limits(m)[1][1], 1.0)
    low[:] = 0  # a copy: editing it leaves the model alone
    assert m.jnt_range[m.joint("panda_joint1").id][0] < 0


def _resolve(m, dotted):
    """(owner, attribute name) of a dotted model field such as "opt.gravity" or "vis.map.znear"."""
    *parents, name = dotted.split(".")
    for part in parents:
        m = getattr(m, part)
    return m, name


def _edit(field, index, delta):
    """Add `delta` to one entry of an array field (index(model) picks it)."""
    def edit(m):
        owner, name = _resolve(m, field)
        getattr(owner, name)[index(m)] += delta
    return edit


def _set(field, value):
    """Set a scalar field."""
    def edit(m):
        setattr(*_resolve(m, field), value)
    return edit


HASH_EDITS = {
    "cube mass": _edit("body_mass", lambda m: m.body(scene.CUBE_BODY).id, 0.001),
    "cube geom friction": _edit("geom_friction", lambda m: (m.geom("cube").id, 0), 0.05),
    "contact pair friction": _edit("pair_friction", lambda m: (0, 0), 0.05),
    "actuator gain": _edit("actuator_gainprm", lambda m: (0, 0), 1.0),
    "joint damping": _edit("dof_damping", lambda m: 0, 1.0),
    "solver iterations": _set("opt.iterations", 7),
    "solver tolerance": _set("opt.tolerance", 1e-6),
    "gravity": _edit("opt.gravity", lambda m: 2, 0.01),
    "light colour": _edit("light_diffuse", lambda m: (0, 0), -0.05),
    "light direction": _edit("light_dir", lambda m: (1, 0), 0.01),
    "material colour": _edit("mat_rgba", lambda m: (m.material("cube_red").id, 1), 0.05),
    "material specular": _edit("mat_specular", lambda m: m.material("robot_white").id, 0.05),
    "hand camera fovy": _edit("cam_fovy", lambda m: m.camera(scene.HAND_CAMERA).id, 1.0),
    "headlight": _set("vis.headlight.active", 1),
    "clipping plane": _set("vis.map.znear", 0.01),
    "rendering extent": _set("stat.extent", 2.5),
}


def _hash_after(edit):
    m = copy.deepcopy(scene.build_model())
    edit(m)
    return scene.model_hash(m)


@pytest.mark.parametrize("what", HASH_EDITS)
def test_model_hash_sees_every_physics_and_pixel_parameter(what):
    base = scene.model_hash(scene.build_model())
    assert _hash_after(HASH_EDITS[what]) != base, f"changing the {what} left the model hash unchanged"


def test_model_hash_edits_are_all_distinct():
    hashes = [_hash_after(e) for e in HASH_EDITS.values()] + [scene.model_hash(scene.build_model())]
    assert len(set(hashes)) == len(hashes)


def test_model_hash_is_deterministic_across_builds_processes_and_install_paths(tmp_path, monkeypatch):
    want = scene.model_hash(scene.build_model())
    assert scene.model_hash(scene.build_spec().compile()) == want
    code = "from mjx_visuomotor.sim import scene; print(scene.model_hash(scene.build_spec().compile()))"
    env = dict(os.environ, PYTHONHASHSEED="12345", JAX_COMPILATION_CACHE_DIR="")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120, env=env)
    assert out.stdout.strip().splitlines()[-1] == want
    # The same meshes installed elsewhere: only the (excluded) absolute mesh paths differ.
    src = scene.panda_description_dir()
    dst = tmp_path / "elsewhere" / "panda_description"
    shutil.copytree(src / "urdf", dst / "urdf")
    shutil.copytree(src / "meshes" / "collision", dst / "meshes" / "collision")
    monkeypatch.setattr(scene, "panda_description_dir", lambda: dst)
    moved = scene.build_spec().compile()
    assert str(dst).encode() in moved.paths and str(src).encode() not in moved.paths
    assert scene.model_hash(moved) == want
