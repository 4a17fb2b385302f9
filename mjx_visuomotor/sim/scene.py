"""The MuJoCo scene: Panda (from `example-robot-data`) + table + cube + target + hand and external cameras.

Built deterministically with `mujoco.MjSpec`; `write_mjcf` saves it to `assets/` for inspection.

World frame: metres, z up; the table top is the plane z = 0 and the robot base (panda_link0) stands at the
origin facing +x. Collision is primitives only and restricted to explicit contact pairs (cube-table,
cube-fingertips, fingertips-table), so MJX evaluates a handful of cheap box/plane tests per step.
The robot's meshes (the wheel's low-poly collision STLs) are visual only.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import pathlib

import mujoco
import numpy as np

from mjx_visuomotor import cameras, geometry
from mjx_visuomotor.data import atomic

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
ARM_LINKS = tuple(f"panda_link{i}" for i in range(1, 8))
HAND_BODY = "panda_link7"  # the hand is fused into link7 (URDF fixed joints are merged)
CUBE_BODY = "cube"
TARGET_BODY = "target"
HAND_CAMERA = "hand"
EXTERNAL_CAMERA = "external"
TCP_SITE = "tcp"

# Hand frame relative to link7 (URDF: panda_joint8 z=0.107, panda_hand_joint yaw -45 deg) and the TCP in it.
HAND_OFFSET = 0.107
HAND_YAW = -np.pi / 4
TCP_OFFSET = 0.1034

# Home joint configuration: the hand points down with its fingers opening along world y.
HOME_QPOS = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, np.pi / 4])
GRIPPER_OPEN = 0.04  # per-finger opening (m) at the joint limit
CONTROL_TIMESTEP = 0.005
PLANE_GRID = 0.5  # rendering grid spacing of the table plane (m); the floor's is 3x


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Physical parameters of the scene. The defaults are the project's scene; tests may vary them."""

    cube_half_size: float = 0.025
    cube_mass: float = 0.05
    cube_friction: float = 0.6  # cube-table
    tip_friction: float = 1.0  # fingertip pads against the cube and the table
    target_half_size: float = 0.06
    table_extent: tuple[float, float, float, float] = geometry.TABLE_EXTENT  # x_min, x_max, y_min, y_max
    timestep: float = CONTROL_TIMESTEP
    # Newton solver budget (MuJoCo's defaults are 100 / 50). MJX's step cost scales with it: at batch 64,
    # 3 / 4 was 1.6x faster than 6 / 8, but at 4 / 4 the MJX expert dropped to 19/20 canonical and 96% random
    # (6 / 6: 20/20 and 97.5%).
    solver_iterations: int = 6
    solver_ls_iterations: int = 6
    # The solver stops early below this tolerance (MuJoCo's default 1e-8 kept every MJX step at the iteration
    # cap). 1e-5: MJX env step at batch 64 9.4k -> 14.6k physics steps/s, C 1.6x faster, expert unchanged
    # (100% on canonical + 200 random on both backends).
    solver_tolerance: float = 1e-5
    hand_camera_fovy: float = 75.0

    def __post_init__(self):
        if not 0.01 <= self.cube_half_size <= 0.035:
            raise ValueError(f"cube_half_size={self.cube_half_size} must be in [0.01, 0.035] m to fit the gripper")
        if self.cube_mass <= 0 or not np.isfinite(self.cube_mass):
            raise ValueError(f"cube_mass={self.cube_mass} must be a positive finite number")
        if self.timestep <= 0 or self.timestep > 0.01:
            raise ValueError(f"timestep={self.timestep} must be in (0, 0.01] s")


def panda_description_dir() -> pathlib.Path:
    """The `panda_description` folder of the installed `example-robot-data` wheel (URDF + meshes)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as e:
        raise RuntimeError("example-robot-data is not installed: `pip install example-robot-data`") from e
    path = pathlib.Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots/panda_description"))
    if not (path / "urdf" / "panda.urdf").is_file():
        raise RuntimeError(f"example-robot-data is installed but {path}/urdf/panda.urdf is missing")
    return path


def _load_panda_spec() -> mujoco.MjSpec:
    root = panda_description_dir()
    urdf = (root / "urdf" / "panda.urdf").read_text()
    urdf = urdf.replace("package://example-robot-data/robots/panda_description/", f"{root}/")
    return mujoco.MjSpec.from_string(urdf)


def _quat_from_axis_angle(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _quat_mul(a, b) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


HAND_QUAT_IN_LINK7 = _quat_from_axis_angle([0, 0, 1], HAND_YAW)
# Eye-in-hand camera in the hand frame (x: away from the fingers' plane, z: along the fingers): position (m) and
# pitch toward the fingers (deg).
HAND_CAMERA_POS = (0.06, 0.0, 0.02)
HAND_CAMERA_PITCH = 8.0


def _hand_camera_quat() -> np.ndarray:
    """Camera-to-link7 rotation: camera -z = hand +z pitched toward -x, camera +x = hand +y."""
    t = np.deg2rad(HAND_CAMERA_PITCH)
    cols = np.array([[0.0, 1.0, 0.0], [np.cos(t), 0.0, np.sin(t)], [np.sin(t), 0.0, -np.cos(t)]]).T
    in_hand = np.zeros(4)
    mujoco.mju_mat2Quat(in_hand, cols.flatten())
    return _quat_mul(HAND_QUAT_IN_LINK7, in_hand)


def _hand_point(xyz) -> np.ndarray:
    """A point given in the hand frame, expressed in link7's frame."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, HAND_QUAT_IN_LINK7)
    return np.array([0, 0, HAND_OFFSET]) + rot.reshape(3, 3) @ np.asarray(xyz, float)


def build_spec(config: SceneConfig = SceneConfig(), external: "cameras.CameraConfig | None" = None) -> mujoco.MjSpec:
    """Assemble the scene as an MjSpec. The external camera's pose is a parameter (default: the baseline view;
    renderers move it per call without recompiling)."""
    spec = _load_panda_spec()
    spec.modelname = "mjx_visuomotor_pick_place"
    opt = spec.option
    opt.timestep = config.timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.iterations = config.solver_iterations
    opt.ls_iterations = config.solver_ls_iterations
    opt.tolerance = config.solver_tolerance
    spec.compiler.autolimits = True
    spec.compiler.discardvisual = False  # the URDF default would drop every contype=0 geom
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    # Lighting is fixed in the world (no headlight), so an image depends only on the state and the camera pose.
    spec.visual.headlight.active = 0
    # Fixed rendering scale (the walls would make the computed extent ~13 m and push the near clipping plane,
    # znear * extent, to 13 cm, in front of the hand camera's fingertips): near plane 1 cm, far plane 100 m.
    spec.stat.extent = 2.0
    spec.stat.center = [0.4, 0.0, 0.2]
    spec.visual.map.znear = 0.005

    # Materials: flat colours, no textures; low specularity (Gouraud-shaded highlights look like blotches).
    spec.add_material(name="robot_white", rgba=[0.9, 0.9, 0.9, 1], specular=0.25, shininess=0.3)
    spec.add_material(name="robot_dark", rgba=[0.22, 0.22, 0.24, 1], specular=0.1, shininess=0.2)
    spec.add_material(name="table_wood", rgba=[0.72, 0.64, 0.54, 1], specular=0.0, shininess=0.0)
    spec.add_material(name="floor_grey", rgba=[0.36, 0.37, 0.39, 1], specular=0.0, shininess=0.0)
    spec.add_material(name="wall_grey", rgba=[0.72, 0.74, 0.77, 1], specular=0.0, shininess=0.0, emission=0.35)
    spec.add_material(name="cube_red", rgba=[0.85, 0.12, 0.10, 1], specular=0.15, shininess=0.3)
    spec.add_material(name="target_green", rgba=[0.15, 0.7, 0.25, 1], specular=0.0, shininess=0.0)

    # Robot: meshes are visuals, the URDF finger boxes are dropped except the rubber tips (collision).
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            geom.group = 2
            geom.material = "robot_white"
    for finger, sign in (("panda_leftfinger", 1.0), ("panda_rightfinger", -1.0)):
        body = spec.body(finger)
        for geom in list(body.geoms):
            spec.delete(geom)
        body.add_geom(name=f"{finger}_base", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.011, 0.009, 0.012],
                      pos=[0, sign * 0.012, 0.014], material="robot_dark", contype=0, conaffinity=0, group=2)
        body.add_geom(name=f"{finger}_tip", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.00875, 0.0076, 0.00925],
                      pos=[0, sign * 0.00758, 0.04525], material="robot_dark", contype=0, conaffinity=0,
                      friction=[1.0, 0.01, 0.001], condim=3)
    link7 = spec.body(HAND_BODY)
    link7.add_site(name=TCP_SITE, pos=_hand_point([0, 0, TCP_OFFSET]), quat=HAND_QUAT_IN_LINK7, size=[0.005, 0, 0],
                   group=4)
    # Eye-in-hand camera (as robomimic's): beside the hand, looking along the fingers, tilted toward them so
    # that the fingertips sit at the image bottom; image right = hand +y (the fingers' opening direction).
    link7.add_camera(name=HAND_CAMERA, pos=_hand_point(HAND_CAMERA_POS), quat=_hand_camera_quat(),
                     fovy=config.hand_camera_fovy)
    for link in ARM_LINKS:
        body = spec.body(link)
        body.gravcomp = 1.0
        body.add_site(name=f"{link}_origin", pos=[0, 0, 0], size=[0.004, 0, 0], group=5)
    for finger in ("panda_leftfinger", "panda_rightfinger"):
        spec.body(finger).gravcomp = 1.0

    # Joint dynamics and actuators (position servos with damping; forces capped at the Panda's torque limits).
    kp = [4500, 4500, 3500, 3500, 2000, 2000, 2000]
    damping = [120, 120, 100, 100, 30, 30, 20]  # near-critical for the servos: no overshoot between steps
    for name, k, damp in zip(ARM_JOINTS, kp, damping):
        joint = spec.joint(name)
        joint.damping = [damp, 0, 0]
        joint.armature = 0.1
        # The URDF's effort limits (12 Nm at the wrist) would make the servos lag the IK targets; the
        # controller already limits joint steps, so the actuators are left unsaturated.
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act = spec.add_actuator(name=name.replace("panda_", "act_"), target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=k)
        act.ctrlrange = joint.range
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    for name in FINGER_JOINTS:
        joint = spec.joint(name)
        joint.damping = [5.0, 0, 0]
        joint.armature = 0.05
    tendon = spec.add_tendon(name="gripper")
    for name in FINGER_JOINTS:
        tendon.wrap_joint(name, 0.5)
    spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=FINGER_JOINTS[0], name2=FINGER_JOINTS[1],
                      objtype=mujoco.mjtObj.mjOBJ_JOINT, solref=[0.005, 1], solimp=[0.95, 0.99, 0.001, 0.5, 2])
    grip = spec.add_actuator(name="act_gripper", target="gripper", trntype=mujoco.mjtTrn.mjTRN_TENDON)
    grip.set_to_position(kp=800, kv=30)
    grip.ctrlrange = [0.0, GRIPPER_OPEN]
    grip.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    grip.forcerange = [-40, 40]
    grip.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    # Table: the collision surface is the plane z = 0; a box below it and legs are visual only.
    x0, x1, y0, y1 = config.table_extent
    world = spec.worldbody
    # A plane's third size is its rendering grid spacing: a fine grid costs thousands of quads per frame on a
    # software rasteriser (~10x the rest of the scene), and with directional lights it adds nothing.
    top, floor, thick = geometry.TABLE_TOP_Z, geometry.FLOOR_Z, geometry.TABLE_THICKNESS
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[(x1 - x0) / 2, (y1 - y0) / 2, PLANE_GRID],
                   pos=[(x0 + x1) / 2, (y0 + y1) / 2, top], material="table_wood", contype=0, conaffinity=0)
    world.add_geom(name="table_body", type=mujoco.mjtGeom.mjGEOM_BOX, size=[(x1 - x0) / 2, (y1 - y0) / 2, thick / 2],
                   pos=[(x0 + x1) / 2, (y0 + y1) / 2, top - thick / 2 - 0.0005], material="table_wood", contype=0,
                   conaffinity=0, group=1)
    leg_half = (top - thick - floor) / 2  # legs stand on the floor and carry the slab
    for lx in (x0 + 0.05, x1 - 0.05):
        for ly in (y0 + 0.05, y1 - 0.05):
            world.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.025, 0.025, leg_half], pos=[lx, ly, floor + leg_half],
                           material="table_wood", contype=0, conaffinity=0, group=1)
    r, wall_half = geometry.ROOM_HALF_SIZE, geometry.WALL_HEIGHT / 2
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[r, r, 3 * PLANE_GRID], pos=[0, 0, floor],
                   material="floor_grey", contype=0, conaffinity=0, group=1)
    # Walls of a room (visual only): a neutral background instead of the renderer's black clear colour.
    for i, (px, py, sx, sy) in enumerate([(r, 0, 0.02, r), (-r, 0, 0.02, r), (0, r, r, 0.02), (0, -r, r, 0.02)]):
        world.add_geom(name=f"wall{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx, sy, wall_half],
                       pos=[px, py, floor + wall_half], material="wall_grey", contype=0, conaffinity=0, group=1)
    # Two directional lights (key from above the front-left, fill from the back-right), no shadows.
    world.add_light(name="key", pos=[1.2, 0.8, 2.0], dir=[-0.35, -0.25, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                    castshadow=0, diffuse=[0.6, 0.6, 0.6], ambient=[0.3, 0.3, 0.3], specular=[0.25, 0.25, 0.25])
    world.add_light(name="fill", pos=[-0.5, -1.0, 2.0], dir=[0.3, 0.4, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                    castshadow=0, diffuse=[0.3, 0.3, 0.3], ambient=[0.0, 0.0, 0.0], specular=[0.0, 0.0, 0.0])

    # Cube (free body) and the target region (a mocap body, so each environment can place its own).
    cube = world.add_body(name=CUBE_BODY, pos=[0.5, 0, config.cube_half_size])
    cube.add_freejoint(name="cube_joint")
    h = config.cube_half_size
    cube.add_geom(name="cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[h, h, h], mass=config.cube_mass,
                  material="cube_red", friction=[config.cube_friction, 0.01, 0.001], contype=0, conaffinity=0,
                  condim=3)
    target = world.add_body(name=TARGET_BODY, mocap=True, pos=[0.5, 0.2, 0.0])
    target.add_geom(name="target", type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[config.target_half_size, config.target_half_size, 0.0008], pos=[0, 0, 0.0008],
                    material="target_green", contype=0, conaffinity=0)

    external = cameras.BASELINE if external is None else external
    ext_pos, ext_quat = external.pose()
    world.add_camera(name=EXTERNAL_CAMERA, pos=ext_pos.tolist(), quat=ext_quat.tolist(), fovy=float(external.fovy))

    # Explicit contact pairs: the only collisions simulated.
    tips = ("panda_leftfinger_tip", "panda_rightfinger_tip")
    # No palm-cube pair: with the fingertips stopped by the table the palm cannot reach a cube lying on it,
    # and dropping that box-box test made MJX's step 1.35x faster.
    for a, b in [("cube", "table"), ("cube", tips[0]), ("cube", tips[1]), (tips[0], "table"), (tips[1], "table")]:
        spec.add_pair(geomname1=a, geomname2=b, condim=3,
                      friction=[config.tip_friction if "tip" in a + b else config.cube_friction] * 2 + [0.01, 0.001, 0.001])

    # Sensors give the controller the kinematics it needs straight out of `mujoco.rollout`.
    for link in ARM_LINKS:
        spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{link}_origin")
        spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEZAXIS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{link}_origin")
    spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=TCP_SITE)
    for axis in (mujoco.mjtSensor.mjSENS_FRAMEXAXIS, mujoco.mjtSensor.mjSENS_FRAMEYAXIS, mujoco.mjtSensor.mjSENS_FRAMEZAXIS):
        spec.add_sensor(type=axis, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=TCP_SITE)

    home = np.concatenate([HOME_QPOS, [GRIPPER_OPEN, GRIPPER_OPEN], [0.5, 0.0, config.cube_half_size, 1, 0, 0, 0]])
    spec.add_key(name="home", qpos=home.tolist(), ctrl=np.concatenate([HOME_QPOS, [GRIPPER_OPEN]]).tolist(),
                 mpos=[0.5, 0.2, 0.0], mquat=[1, 0, 0, 0])
    return spec


@functools.lru_cache(maxsize=8)
def build_model(config: SceneConfig = SceneConfig()) -> mujoco.MjModel:
    """The compiled scene (cached per config). Treat it as read-only; copy it before editing fields."""
    return build_spec(config).compile()


def arm_joint_limits(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(low (7,), high (7,)) position limits (rad) of the arm joints `ARM_JOINTS`, read from the model."""
    ranges = model.jnt_range[[model.joint(name).id for name in ARM_JOINTS]]
    return ranges[:, 0].copy(), ranges[:, 1].copy()


# Model fields left out of `model_hash`, and why: none of them changes the physics or the pixels.
# * `paths` and `*_pathadr`: absolute file paths of the meshes, which differ between installs (the meshes'
#   content is hashed: mesh_vert, mesh_face, ...); `nbuffer` and `npaths` are sizes that include them.
# * `names`, `name_*adr`, `names_map`, `nnames`, `nnames_map`: object names (the code looks parts up by
#   name, and a missing name fails loudly at that lookup instead of silently simulating something else).
# * `signature`: MuJoCo's own digest of the compiled model, derived from the fields that are hashed here.
_HASH_EXCLUDED = frozenset({"paths", "nbuffer", "npaths", "names", "names_map", "nnames", "nnames_map",
                            "signature"})


def _hash_excluded(name: str) -> bool:
    return name in _HASH_EXCLUDED or name.endswith("_pathadr") or name.startswith("name_")


def _hash_fields(h, prefix: str, obj) -> None:
    """Feed every public data attribute of a MuJoCo struct (arrays, numbers, bytes, nested structs) to `h`,
    sorted by name and tagged with name, dtype and shape, so the digest is independent of the process."""
    for name in sorted(dir(obj)):
        if name.startswith("_") or _hash_excluded(name):
            continue
        value = getattr(obj, name)
        if callable(value):
            continue
        key = f"{prefix}{name}"
        if isinstance(value, np.ndarray):
            arr = np.ascontiguousarray(value)
            h.update(f"{key}:{arr.dtype.str}:{arr.shape}".encode())
            h.update(arr.tobytes())
        elif isinstance(value, (bool, int, float, np.generic)):
            h.update(f"{key}={value!r}".encode())
        elif isinstance(value, bytes):
            h.update(f"{key}:bytes:{len(value)}".encode())
            h.update(value)
        elif type(value).__module__.startswith("mujoco"):  # MjOption, MjVisual (and its parts), MjStatistic
            _hash_fields(h, f"{key}.", value)
        else:
            raise TypeError(f"model_hash: unexpected field {key} of type {type(value).__name__}")


MODEL_HASH_VERSION = 2  # 1: seven arrays only (datasets before the second substrate pass); 2: every field


def model_hash(model: mujoco.MjModel) -> str:
    """A short content hash (16 hex digits) of the compiled model, stored with datasets to detect scene
    mismatches. It covers every array and size of the model and the option (solver, timestep, gravity),
    visual (lights, clipping planes, framebuffer) and statistic structs: whatever changes the physics or the
    pixels (masses, friction, gains, materials, lights, cameras, ...); see `_HASH_EXCLUDED` for what not."""
    h = hashlib.sha256()
    _hash_fields(h, "", model)
    return h.hexdigest()[:16]


def write_mjcf(path: str | pathlib.Path, config: SceneConfig = SceneConfig()) -> pathlib.Path:
    """Write the scene as MJCF for inspection in a viewer (`python -m mujoco.viewer --mjcf PATH`).

    The wheel's meshes (Apache-2.0, license copied alongside) go to `meshes/` next to the file, so the
    folder is self-contained and portable. Written atomically.
    """

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    root = panda_description_dir()
    mesh_src = root / "meshes" / "collision"
    mesh_dst = path.parent / "meshes"
    mesh_dst.mkdir(exist_ok=True)
    for stl in sorted(mesh_src.glob("*.stl")):
        atomic.write_bytes(mesh_dst / stl.name, stl.read_bytes())  # never a half-copied mesh
    atomic.write_bytes(mesh_dst / "LICENSE.example-robot-data", (root / "LICENSE").read_bytes())
    xml = build_spec(config).to_xml().replace(f"{mesh_src}/", "meshes/")
    header = "<!-- Generated by `mjxv scene` (mjx_visuomotor.sim.scene.build_spec); do not edit by hand. -->\n"
    return atomic.write_text(path, header + xml)
