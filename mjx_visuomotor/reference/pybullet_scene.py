"""The project's scene in PyBullet, as a reference: same Panda, table, cube, target, cameras and expert.

PyBullet is what the paper's original code used. This module rebuilds `scene.py`'s world in it so that the
parity tests can compare kinematics, cameras, silhouettes and expert trajectories, and the benchmark report
can put both simulators side by side. Nothing in the main package imports it. Geometry, masses, friction,
servo and camera parameters are read from the compiled MuJoCo scene, so the reference follows scene edits.

What is mirrored, and how:
* Robot: the same example-robot-data `panda.urdf` (or pybullet_data's `franka_panda/panda.urdf`, which the
  paper's base code loads; `urdf_differences()` lists how they differ), rewritten the way MuJoCo sees it: the
  low-poly collision meshes are the visuals, the only collision shapes are MuJoCo's contact-pair boxes (the
  rubber fingertips and the palm), the fingers are drawn as MuJoCo's boxes.
* World: the world body's planes and boxes (table, legs, floor, walls) as visual boxes, the table top as a
  collision box whose top is the plane z = 0; the cube (size, mass) and the target square (visual only).
  PyBullet multiplies the two bodies' friction coefficients: the cube's is 1.0 and each partner (table,
  fingertips, palm) carries MuJoCo's pair friction with the cube.
* Cameras: `CameraConfig` -> `computeViewMatrix`/`computeProjectionMatrixFOV`; the hand camera sits on
  link7 where MuJoCo's model has it; TinyRenderer's half-pixel offset is corrected (see `render`).
* Control: `controller.joint_targets` on the same 54-vector of joint anchors/axes and TCP frame (read from
  PyBullet's link frames), 5 ms physics steps, `EnvConfig.substeps` per control step. POSITION_CONTROL motors
  with gains fitted to MuJoCo's servo step responses (`fitted_servo_gains`); the gripper's force follows
  MuJoCo's tendon servo, the fingers are coupled by a gear constraint (MuJoCo's joint equality). MuJoCo
  compensates gravity on every robot body, so here gravity acts on the cube alone.
* Contacts: MuJoCo's are soft, Bullet's rigid; `PyBulletConfig.global_cfm` adds compliance (see there).
* Episodes: `PyBulletEnv` has the `env` API (`reset(keys, object_configs)`, `step(state, actions)`, batched),
  starts from the same initial states (`env.initial_qpos`), returns `env.State` built by `env.observe` (so
  `success` is defined once), and works with `env.rollout`.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import pathlib
import tempfile
import xml.etree.ElementTree as ET

import jax
import numpy as np

from mjx_visuomotor import cameras
from mjx_visuomotor.data import atomic
from mjx_visuomotor.sim import controller, scene
from mjx_visuomotor.sim import env as envm
from mjx_visuomotor.reference import require_pybullet

p = require_pybullet()
import pybullet_data  # noqa: E402  (ships with the pybullet wheel)

URDF_SOURCES = ("example-robot-data", "pybullet_data")
ARM_LINK_NAMES = ("panda_link0",) + scene.ARM_LINKS + ("panda_hand",)
FINGER_LINK_NAMES = ("panda_leftfinger", "panda_rightfinger")
HAND_LINK = "panda_hand"
LINK7 = "panda_link7"
# MuJoCo bodies whose primitive geoms (finger boxes, the palm) are copied into the rewritten URDF.
BOX_BODIES = (LINK7, HAND_LINK) + FINGER_LINK_NAMES
MUJOCO_VISIBLE_GROUPS = (0, 1, 2)  # what mujoco.Renderer draws by default


def _xyzw(wxyz) -> list[float]:
    w, x, y, z = (float(v) for v in wxyz)
    return [x, y, z, w]


def _wxyz(xyzw) -> np.ndarray:
    x, y, z, w = xyzw
    return np.array([w, x, y, z])


@dataclasses.dataclass(frozen=True)
class Box:
    """A MuJoCo box geom in its body's frame: full size (3,), pos (3,), quat (4,) wxyz, rgba (4,)."""

    name: str
    size: tuple
    pos: tuple
    quat: tuple
    rgba: tuple
    visible: bool
    collides: bool


def _geom_rgba(m, g) -> tuple:
    mat = m.geom_matid[g]
    return tuple(float(v) for v in (m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g]))


def mujoco_boxes(scene_cfg: scene.SceneConfig, body: str) -> tuple[Box, ...]:
    """The box geoms of a MuJoCo body (the scene is the reference; PyBullet copies what it finds)."""
    import mujoco

    m = scene.build_model(scene_cfg)
    paired = set(m.pair_geom1.tolist()) | set(m.pair_geom2.tolist())
    bid = m.body(body).id
    out = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != bid or int(m.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_BOX):
            continue
        out.append(Box(m.geom(g).name, tuple(2 * m.geom_size[g]), tuple(m.geom_pos[g]), tuple(m.geom_quat[g]),
                       _geom_rgba(m, g), int(m.geom_group[g]) in MUJOCO_VISIBLE_GROUPS and _geom_rgba(m, g)[3] > 0,
                       g in paired))
    return tuple(out)


# --------------------------------------------------------------------------------------------------------
# URDFs.


def source_urdf(source: str = "example-robot-data") -> pathlib.Path:
    """The unmodified Panda URDF of `source` ("example-robot-data" or "pybullet_data")."""
    if source == "example-robot-data":
        return scene.panda_description_dir() / "urdf" / "panda.urdf"
    if source == "pybullet_data":
        return pathlib.Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    raise ValueError(f"urdf source {source!r} must be one of {URDF_SOURCES}")


def _resolve(filename: str, source: str) -> str:
    """Absolute path of a URDF mesh reference (`package://...`)."""
    if source == "example-robot-data":
        return filename.replace("package://example-robot-data/robots/panda_description/",
                                f"{scene.panda_description_dir()}/")
    return filename.replace("package://", f"{source_urdf(source).parent}/")


def _urdf_box(parent: ET.Element, tag: str, box: Box) -> None:
    el = ET.SubElement(parent, tag)
    rpy = p.getEulerFromQuaternion(_xyzw(box.quat))
    ET.SubElement(el, "origin", xyz=" ".join(map(repr, map(float, box.pos))), rpy=" ".join(map(repr, rpy)))
    ET.SubElement(ET.SubElement(el, "geometry"), "box", size=" ".join(map(repr, map(float, box.size))))
    if tag == "visual":
        mat = ET.SubElement(el, "material", name=f"{box.name}_material")
        ET.SubElement(mat, "color", rgba=" ".join(map(repr, box.rgba)))


def _scene_urdf_text(source: str, scene_cfg: scene.SceneConfig) -> str:
    """The URDF of `source` rewritten as MuJoCo's scene sees it (see the module docstring)."""
    import mujoco

    m = scene.build_model(scene_cfg)
    mesh_mat = [m.geom_matid[g] for g in range(m.ngeom) if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_MESH)]
    mesh_rgba = " ".join(map(repr, map(float, m.mat_rgba[mesh_mat[0]] if mesh_mat and mesh_mat[0] >= 0
                                       else (0.9, 0.9, 0.9, 1.0))))
    robot = ET.parse(source_urdf(source)).getroot()
    for link in robot.findall("link"):
        name = link.get("name")
        collisions = link.findall("collision")
        for el in link.findall("visual") + collisions + link.findall("contact"):
            link.remove(el)  # friction is set explicitly in `PyBulletScene`
        if name in ARM_LINK_NAMES:
            for col in collisions:  # the collision mesh becomes the (only) visual, as in MuJoCo
                mesh = col.find("geometry/mesh")
                if mesh is None:
                    continue
                vis = ET.SubElement(link, "visual")
                if col.find("origin") is not None:
                    vis.append(col.find("origin"))
                geom = ET.SubElement(vis, "geometry")
                ET.SubElement(geom, "mesh", filename=_resolve(mesh.get("filename"), source),
                              **({"scale": mesh.get("scale")} if mesh.get("scale") else {}))
                ET.SubElement(ET.SubElement(vis, "material", name="robot_mesh"), "color", rgba=mesh_rgba)
        if name in BOX_BODIES:
            for box in mujoco_boxes(scene_cfg, name):
                if box.visible:
                    _urdf_box(link, "visual", box)
                if box.collides:
                    _urdf_box(link, "collision", box)
    return ET.tostring(robot, encoding="unicode")


@functools.lru_cache(maxsize=8)
def scene_urdf(source: str = "example-robot-data", scene_cfg: scene.SceneConfig = scene.SceneConfig()) -> pathlib.Path:
    """Path of the rewritten scene URDF of `source` (written once to a per-content cache file)."""
    text = _scene_urdf_text(source, scene_cfg)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    folder = pathlib.Path(tempfile.gettempdir()) / "mjx_visuomotor_pybullet"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"panda_{source}_{digest}.urdf"
    if not path.is_file():
        atomic.write_text(path, text)  # concurrent processes write the same content; the last rename wins
    return path


def _urdf_summary(source: str) -> dict:
    robot = ET.parse(source_urdf(source)).getroot()
    joints = {}
    for j in robot.findall("joint"):
        origin, axis, limit = j.find("origin"), j.find("axis"), j.find("limit")
        joints[j.get("name")] = {
            "type": j.get("type"), "parent": j.find("parent").get("link"), "child": j.find("child").get("link"),
            "xyz": np.fromstring(origin.get("xyz", "0 0 0") if origin is not None else "0 0 0", sep=" "),
            "rpy": np.fromstring(origin.get("rpy", "0 0 0") if origin is not None else "0 0 0", sep=" "),
            "axis": np.fromstring(axis.get("xyz"), sep=" ") if axis is not None else None,
            "limit": {k: float(limit.get(k)) for k in ("lower", "upper", "effort", "velocity") if limit is not None
                      and limit.get(k) is not None},
            "damping": (j.find("dynamics").get("damping") if j.find("dynamics") is not None else None)}
    links = {}
    for link in robot.findall("link"):
        mass = link.find("inertial/mass")
        meshes = [m.get("filename").rsplit(".", 1)[-1] for m in link.iter("mesh")]
        inertia = link.find("inertial/inertia")
        links[link.get("name")] = {"mass": float(mass.get("value")) if mass is not None else None,
                                    "inertia": None if inertia is None else tuple(
                                        float(inertia.get(k, 0)) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")),
                                    "mesh_formats": sorted(set(meshes)),
                                    "n_collision": len(link.findall("collision")),
                                    "contact": link.find("contact") is not None}
    return {"joints": joints, "links": links}


def urdf_differences() -> list[str]:
    """How pybullet_data's `franka_panda/panda.urdf` differs from example-robot-data's `panda.urdf`.

    Compares the kinematic chain (joint origins, axes, types), limits, dynamics, inertias, meshes and the
    tool frames; returns one human-readable line per difference (kinematically equal chains say so).
    """
    a, b = _urdf_summary("example-robot-data"), _urdf_summary("pybullet_data")
    out = []
    only_a = sorted(set(a["links"]) - set(b["links"]))
    only_b = sorted(set(b["links"]) - set(a["links"]))
    if only_a or only_b:
        out.append(f"links only in example-robot-data: {only_a}; only in pybullet_data: {only_b}")
    chain_equal = True
    for name in sorted(set(a["joints"]) & set(b["joints"])):
        ja, jb = a["joints"][name], b["joints"][name]
        for key in ("xyz", "rpy"):
            if not np.allclose(ja[key], jb[key], atol=1e-9):
                chain_equal = False
                out.append(f"{name} origin {key}: {ja[key]} vs {jb[key]}")
        if ja["type"] != jb["type"] or (ja["type"] != "fixed" and not np.allclose(ja["axis"], jb["axis"])):
            chain_equal = False
            out.append(f"{name} type/axis: {ja['type']} {ja['axis']} vs {jb['type']} {jb['axis']}")
    limit_lines, effort_lines, damping = [], [], {}
    for name in sorted(set(a["joints"]) & set(b["joints"])):
        la, lb = a["joints"][name]["limit"], b["joints"][name]["limit"]
        if (la.get("lower"), la.get("upper")) != (lb.get("lower"), lb.get("upper")):
            limit_lines.append(f"{name.removeprefix('panda_')} [{la.get('lower')}, {la.get('upper')}] vs "
                               f"[{lb.get('lower')}, {lb.get('upper')}]")
        for key in ("effort", "velocity"):
            if la.get(key) != lb.get(key):
                effort_lines.append(f"{name.removeprefix('panda_')} {key} {la.get(key)} vs {lb.get(key)}")
        pair = (a["joints"][name]["damping"], b["joints"][name]["damping"])
        if pair[0] != pair[1]:
            damping.setdefault(pair, []).append(name.removeprefix("panda_"))
    if limit_lines:
        out.append("position limits (example-robot-data vs pybullet_data): " + "; ".join(limit_lines))
    if effort_lines:
        out.append("effort/velocity limits: " + "; ".join(effort_lines))
    for (da, db), names in damping.items():
        out.append(f"joint damping {da} vs {db}: {', '.join(names)}")
    if chain_equal:
        out.insert(0, "kinematic chain (joint origins, axes) identical for every joint both files share")
    masses = [(n, a["links"][n]["mass"], b["links"][n]["mass"]) for n in sorted(set(a["links"]) & set(b["links"]))
              if a["links"][n]["mass"] != b["links"][n]["mass"]]
    if masses:
        placeholder = {v["inertia"] for v in b["links"].values() if v["inertia"] is not None}
        note = (f"; every pybullet_data link has the same inertia tensor {placeholder.pop()} (a placeholder)"
                if len(placeholder) == 1 else "")
        out.append("link masses (kg) differ: " + ", ".join(f"{n} {ma:g} vs {mb:g}" for n, ma, mb in masses) + note)
    fa = sorted({f for v in a["links"].values() for f in v["mesh_formats"]})
    fb = sorted({f for v in b["links"].values() for f in v["mesh_formats"]})
    out.append(f"mesh formats: {fa} vs {fb}")
    fingers = [(n, a["links"][n]["n_collision"], b["links"][n]["n_collision"]) for n in FINGER_LINK_NAMES]
    out.append("finger collision: " + ", ".join(f"{n} {ca} boxes vs {cb} mesh" for n, ca, cb in fingers))
    contacts = [n for n, v in b["links"].items() if v["contact"]]
    if contacts:
        out.append(f"pybullet_data sets <contact> friction on {contacts} (lateral 1.0, spinning 0.1)")
    tcp_a = a["joints"].get("panda_hand_tcp_joint", {}).get("xyz")
    tcp_b = b["joints"].get("panda_grasptarget_hand", {}).get("xyz")
    out.append(f"tool frame: panda_hand_tcp at hand z={tcp_a[2] if tcp_a is not None else None} vs "
               f"panda_grasptarget at hand z={tcp_b[2] if tcp_b is not None else None} "
               f"(the scene's TCP is hand z={scene.TCP_OFFSET})")
    return out


# --------------------------------------------------------------------------------------------------------
# Cameras.


def view_matrix(pos, quat) -> np.ndarray:
    """(4, 4) row-major PyBullet view matrix of a camera pose (pos (3,), quat (4,) wxyz, MuJoCo convention).

    Built with `p.computeViewMatrix(eye, eye + forward, up)`: forward = camera -z, up = camera +y.
    """
    rot = np.asarray(cameras.quat_to_mat(np.asarray(quat, np.float64)), np.float64)
    pos = np.asarray(pos, np.float64)
    flat = p.computeViewMatrix(pos.tolist(), (pos - rot[:, 2]).tolist(), rot[:, 1].tolist())
    return np.asarray(flat, np.float64).reshape(4, 4).T


def projection_matrix(fovy: float, width: int, height: int, near: float = 0.01, far: float = 10.0) -> np.ndarray:
    """(4, 4) row-major PyBullet projection (`computeProjectionMatrixFOV`, vertical fov in degrees)."""
    flat = p.computeProjectionMatrixFOV(float(fovy), width / height, near, far)
    return np.asarray(flat, np.float64).reshape(4, 4).T


def half_pixel_shift(width: int, height: int) -> np.ndarray:
    """(4, 4) clip-space translation by half a pixel left and down (TinyRenderer -> pixel-centre images)."""
    shift = np.eye(4)
    shift[0, 3], shift[1, 3] = -1.0 / width, -1.0 / height  # NDC: 2 units = width (height) pixels
    return shift


def camera_matrices(config: cameras.CameraConfig, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(view, projection) (4, 4) row-major for an external camera configuration."""
    pos, quat = config.pose()
    return view_matrix(pos, quat), projection_matrix(config.fovy, width, height)


def project_gl(points, view: np.ndarray, proj: np.ndarray, width: int, height: int):
    """Project world points (N, 3) with PyBullet/OpenGL matrices -> (pixels (N, 2) (u=col, v=row), depth (N,)).

    NDC x, y in [-1, 1] map to u = (x + 1) W / 2 and v = (1 - y) H / 2 (row 0 at the top, as rendered).
    """
    pts = np.asarray(points, np.float64)
    hom = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], -1)
    eye = hom @ view.T
    clip = eye @ proj.T
    ndc = clip[..., :3] / clip[..., 3:4]
    uv = np.stack([(ndc[..., 0] + 1) * 0.5 * width, (1 - ndc[..., 1]) * 0.5 * height], -1)
    return uv, -eye[..., 2]


# --------------------------------------------------------------------------------------------------------
# One PyBullet world.


def _servo_response(kp, kd, n: int) -> np.ndarray:
    """Step response (fraction of a unit step reached after each physics step) of Bullet's POSITION_CONTROL
    motor, which sets the joint velocity to kp * error / dt + (1 - kd) * v every step; kp, kd broadcast."""
    kp, kd = np.broadcast_arrays(np.asarray(kp, np.float64), np.asarray(kd, np.float64))
    err, vel_dt, out = np.ones_like(kp), np.zeros_like(kp), []
    for _ in range(n):
        vel_dt = kp * err + (1 - kd) * vel_dt  # velocity x dt
        err = err - vel_dt
        out.append(1 - err)
    return np.stack(out, -1)


def _mujoco_step_responses(scene_cfg: scene.SceneConfig, n: int) -> np.ndarray:
    """(8, n): each arm joint's (and the gripper's) response to a small step of its target at HOME_QPOS,
    one column per MuJoCo physics step, as a fraction of the step."""
    import mujoco

    m = scene.build_model(scene_cfg)
    d = mujoco.MjData(m)
    out = np.zeros((8, n))
    for j in range(8):
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.qpos[9] += 2.0  # the cube out of the way
        mujoco.mj_forward(m, d)
        step = 0.05 if j < 7 else -scene.GRIPPER_OPEN  # the gripper closes fully
        q0 = d.qpos[j].copy() if j < 7 else d.qpos[7:9].mean()
        d.ctrl[j] += step
        for i in range(n):
            mujoco.mj_step(m, d)
            out[j, i] = ((d.qpos[j] if j < 7 else d.qpos[7:9].mean()) - q0) / step
    return out


@functools.lru_cache(maxsize=8)
def fitted_servo_gains(scene_cfg: scene.SceneConfig = scene.SceneConfig(),
                       n: int = 30) -> tuple[tuple[float, float], ...]:
    """Per joint (7 arm joints, then the fingers) the POSITION_CONTROL (positionGain, velocityGain) whose
    step response best matches MuJoCo's position servo of the scene (least squares over `n` 5 ms steps).

    Bullet's motor is a velocity-level constraint, not a force law, so MuJoCo's kp/damping/armature cannot
    be copied; matching the response keeps the arm's timing (and so the expert's phases) aligned.
    """
    target = _mujoco_step_responses(scene_cfg, n)
    kp, kd = np.meshgrid(np.linspace(0.005, 0.8, 160), np.linspace(0.05, 1.0, 96), indexing="ij")
    sim = _servo_response(kp, kd, n)  # (160, 96, n)
    out = []
    for j in range(target.shape[0]):
        cost = np.sum((sim - target[j]) ** 2, -1)
        i = np.unravel_index(np.argmin(cost), cost.shape)
        out.append((float(kp[i]), float(kd[i])))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class PyBulletConfig:
    """How PyBullet's motors and solver stand in for MuJoCo's actuators and soft contacts.

    `servo_gains`: per joint (7 arm joints, then the fingers) (positionGain, velocityGain) of Bullet's
    POSITION_CONTROL; None fits them to MuJoCo's servo step responses (`fitted_servo_gains`).
    `global_cfm`: constraint compliance (Bullet's constraint force mixing, every row). MuJoCo's contacts are
    soft: a loaded contact creeps, which is how a cube yawed up to 45 deg turns into line with the pads when
    the (yaw-blind) expert squeezes it. Bullet's are rigid, and a cube squeezed corner-first self-locks
    whenever the pad friction exceeds cot(45 deg + yaw): with the scene's friction (pads 1.0) and no CFM
    the expert solves only the 7 canonical configurations whose cube yaw is below 11 deg. CFM 0.1 restores
    the creep with the friction coefficients unchanged (20 of 20 solved); its price is softer contacts (a
    held cube is squeezed to a finger opening of 20.9 mm instead of MuJoCo's 24.4 mm; a resting cube sinks
    0.8 mm). Arm tracking is unaffected (gravity is off for
    the robot, see `PyBulletScene`).
    """

    urdf: str = "example-robot-data"
    servo_gains: tuple[tuple[float, float], ...] | None = None
    arm_max_force: float = 500.0  # N m: unsaturated, like the MuJoCo scene (actuator force limits off)
    max_velocity: float = 50.0  # rad/s, m/s: MuJoCo has no joint speed limit (the URDF's would apply)
    tip_friction: float | None = None  # fingertip-cube friction; None: MuJoCo's pair friction
    solver_iterations: int = 50
    global_cfm: float | None = 0.1
    contact_erp: float | None = None
    friction_erp: float | None = None

    def __post_init__(self):
        if self.urdf not in URDF_SOURCES:
            raise ValueError(f"PyBulletConfig.urdf={self.urdf!r} must be one of {URDF_SOURCES}")
        if self.servo_gains is not None:
            gains = np.asarray(self.servo_gains, np.float64)
            if gains.shape != (8, 2) or not np.all(np.isfinite(gains) & (gains > 0)):
                raise ValueError(f"PyBulletConfig.servo_gains must be 8 positive (positionGain, velocityGain) "
                                 f"pairs (7 arm joints + fingers), got {self.servo_gains!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("urdf", "servo_gains") or v is None:
                continue
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PyBulletConfig.{f.name}={v} must be a positive finite number")


def _cube_pair_frictions(scene_cfg: scene.SceneConfig) -> dict[str, float]:
    """Sliding friction of each MuJoCo contact pair with the cube, keyed by the partner's body name
    ("world" for the table). The fingertip-table pairs then get tip x table friction (0.6, MuJoCo: 1.0)."""
    m = scene.build_model(scene_cfg)
    cube = m.geom(scene.CUBE_BODY).id
    out = {}
    for k, (g1, g2) in enumerate(zip(m.pair_geom1, m.pair_geom2)):
        if cube in (g1, g2):
            other = g2 if g1 == cube else g1
            out[m.body(m.geom_bodyid[other]).name] = float(m.pair_friction[k, 0])
    return out


def _gripper_servo(scene_cfg: scene.SceneConfig) -> tuple[float, float, float, float]:
    """MuJoCo's gripper actuator: (kp, kv, force limit) on the tendon, and the tendon's joint coefficient."""
    m = scene.build_model(scene_cfg)
    a = m.actuator("act_gripper").id
    coef = float(m.wrap_prm[m.tendon_adr[int(m.actuator_trnid[a, 0])]])
    limit = float(np.max(np.abs(m.actuator_forcerange[a]))) if m.actuator_forcelimited[a] else np.inf
    return float(m.actuator_gainprm[a, 0]), float(-m.actuator_biasprm[a, 2]), limit, coef


def _hand_camera_in_link7(scene_cfg: scene.SceneConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """MuJoCo's hand camera pose in link7's frame (pos, rot (3, 3)) and fovy."""
    m = scene.build_model(scene_cfg)
    cam = m.camera(scene.HAND_CAMERA)
    if m.body(m.cam_bodyid[cam.id]).name != LINK7:
        raise RuntimeError(f"the MuJoCo hand camera is not on {LINK7}: update pybullet_scene")
    return (np.array(m.cam_pos[cam.id]), np.asarray(cameras.quat_to_mat(np.array(m.cam_quat[cam.id])), np.float64),
            float(m.cam_fovy[cam.id]))


class PyBulletScene:
    """The scene in one PyBullet DIRECT client: robot, table, cube and target, with the controller's I/O."""

    def __init__(self, scene_cfg: scene.SceneConfig = scene.SceneConfig(), pb_cfg: PyBulletConfig = PyBulletConfig()):
        self.scene_cfg, self.pb_cfg = scene_cfg, pb_cfg
        self.client = c = p.connect(p.DIRECT)
        p.resetSimulation(physicsClientId=c)
        # MuJoCo compensates gravity on every robot body (gravcomp = 1), so only the cube feels it: world
        # gravity is off and `_substep` applies the cube's weight (an exact gravity compensation of the arm).
        p.setGravity(0, 0, 0, physicsClientId=c)
        p.setTimeStep(scene_cfg.timestep, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=pb_cfg.solver_iterations, numSubSteps=0,
                                    physicsClientId=c)
        extra = {k: getattr(pb_cfg, n) for k, n in (("globalCFM", "global_cfm"), ("contactERP", "contact_erp"),
                                                      ("frictionERP", "friction_erp"))
                 if getattr(pb_cfg, n) is not None}
        if extra:
            p.setPhysicsEngineParameter(**extra, physicsClientId=c)
        self._build_world()
        self.robot = p.loadURDF(str(scene_urdf(pb_cfg.urdf, scene_cfg)), [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        names = {p.getJointInfo(self.robot, j, physicsClientId=c)[12].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=c))}  # child link name -> index
        joint_names = {p.getJointInfo(self.robot, j, physicsClientId=c)[1].decode(): j
                       for j in range(p.getNumJoints(self.robot, physicsClientId=c))}
        self._links = names
        self.arm = [joint_names[n] for n in scene.ARM_JOINTS]
        self.fingers = [joint_names[n] for n in scene.FINGER_JOINTS]
        self.arm_links = [names[n] for n in scene.ARM_LINKS]  # revolute joint j's child link has index j
        self.hand_link, self.link7 = names[HAND_LINK], names[LINK7]
        # Friction: PyBullet multiplies the two bodies' coefficients and the cube's is 1.0, so each link that
        # touches the cube gets MuJoCo's pair friction with the cube (fingertips, palm; the table likewise).
        for link_name, mu in _cube_pair_frictions(scene_cfg).items():
            if link_name in names:
                if pb_cfg.tip_friction is not None and link_name in FINGER_LINK_NAMES:
                    mu = pb_cfg.tip_friction
                p.changeDynamics(self.robot, names[link_name], lateralFriction=mu, spinningFriction=0.0,
                                 rollingFriction=0.0, physicsClientId=c)
        # MuJoCo's joint equality q1 = q2: a gear constraint between the two (opposite-axis) fingers.
        gear = p.createConstraint(self.robot, self.fingers[0], self.robot, self.fingers[1], p.JOINT_GEAR,
                                  [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c)
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=c)
        self._hand_cam = _hand_camera_in_link7(scene_cfg)
        self.gains = pb_cfg.servo_gains or fitted_servo_gains(scene_cfg)
        self._grip_servo = _gripper_servo(scene_cfg)
        self._grip_target = scene.GRIPPER_OPEN

    def _build_world(self):
        """Copy the MuJoCo world body's primitives: planes and boxes (visual), the table top (collision)."""
        import mujoco

        c, cfg, m = self.client, self.scene_cfg, scene.build_model(self.scene_cfg)
        paired = set(m.pair_geom1.tolist()) | set(m.pair_geom2.tolist())
        self.table = None
        for g in range(m.ngeom):
            kind = int(m.geom_type[g])
            if m.geom_bodyid[g] != 0 or kind not in (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX)):
                continue
            size, pos, orn = np.array(m.geom_size[g]), np.array(m.geom_pos[g]), _xyzw(m.geom_quat[g])
            rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            if kind == int(mujoco.mjtGeom.mjGEOM_PLANE):  # a thin slab under the plane, as large as it is drawn
                size = np.array([size[0], size[1], 0.0125])
                pos = pos - rot[:, 2] * size[2]
            visible = int(m.geom_group[g]) in MUJOCO_VISIBLE_GROUPS
            vis = (p.createVisualShape(p.GEOM_BOX, halfExtents=size.tolist(), rgbaColor=_geom_rgba(m, g),
                                       physicsClientId=c) if visible else -1)
            col = (p.createCollisionShape(p.GEOM_BOX, halfExtents=size.tolist(), physicsClientId=c)
                   if g in paired else -1)
            body = p.createMultiBody(0, col, vis, pos.tolist(), orn, physicsClientId=c)
            if g in paired:  # the table top: cube-table friction (x the cube's 1.0)
                self.table = body
                p.changeDynamics(body, -1, lateralFriction=_cube_pair_frictions(cfg)["world"], physicsClientId=c)
        if self.table is None:
            raise RuntimeError("no colliding world geom (table) found in the MuJoCo scene")
        cube, target = m.geom(scene.CUBE_BODY), m.geom(scene.TARGET_BODY)
        half = m.geom_size[cube.id].tolist()
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=_geom_rgba(m, cube.id), physicsClientId=c)
        mass = float(m.body_mass[m.body(scene.CUBE_BODY).id])
        self.cube = p.createMultiBody(mass, col, vis, [0.5, 0, half[2]], physicsClientId=c)
        self._cube_weight = (mass * np.asarray(m.opt.gravity)).tolist()
        # The cube's coefficient is 1.0: its partners carry MuJoCo's pair frictions (`_cube_pair_frictions`).
        p.changeDynamics(self.cube, -1, lateralFriction=1.0, spinningFriction=0.0, rollingFriction=0.0,
                         linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        self._target_z = float(m.geom_pos[target.id][2])
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=m.geom_size[target.id].tolist(),
                                  rgbaColor=_geom_rgba(m, target.id), physicsClientId=c)
        self.target = p.createMultiBody(0, -1, vis, [0.5, 0.2, self._target_z], physicsClientId=c)
        key = [i for i in range(m.nlight) if int(m.light_type[i]) == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)]
        self.light_direction = (-np.array(m.light_dir[key[0]])).tolist() if key else [0.0, 0.0, 1.0]

    def close(self):
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    # ---- state ----------------------------------------------------------------------------------------
    def set_state(self, q_arm, fingers, cube_pos, cube_quat, target_xy) -> None:
        """Place everything (velocities zero); cube_quat is wxyz; the motors are set to hold the pose."""
        c = self.client
        for j, q in zip(self.arm, q_arm):
            p.resetJointState(self.robot, j, float(q), 0.0, physicsClientId=c)
        for j, q in zip(self.fingers, fingers):
            p.resetJointState(self.robot, j, float(q), 0.0, physicsClientId=c)
        p.resetBasePositionAndOrientation(self.cube, [float(v) for v in cube_pos], _xyzw(cube_quat), physicsClientId=c)
        p.resetBaseVelocity(self.cube, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        p.resetBasePositionAndOrientation(self.target, [float(target_xy[0]), float(target_xy[1]), self._target_z],
                                          [0, 0, 0, 1], physicsClientId=c)
        self.apply_targets(np.concatenate([np.asarray(q_arm, np.float64), [float(np.mean(fingers))]]))

    def link_index(self, name: str) -> int | None:
        """PyBullet link index of a URDF link (None if the URDF has no such link)."""
        return self._links.get(name)

    def link_frame(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        """World pose (pos (3,), rot (3, 3)) of a link's URDF frame (not its centre of mass)."""
        s = p.getLinkState(self.robot, link, computeForwardKinematics=1, physicsClientId=self.client)
        return np.array(s[4]), np.array(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The scene's TCP (hand frame + TCP_OFFSET along hand z): pos (3,), rot (3, 3) (columns = axes)."""
        pos, rot = self.link_frame(self.hand_link)
        return pos + rot[:, 2] * scene.TCP_OFFSET, rot

    def sensordata(self) -> np.ndarray:
        """The controller's (54,) kinematics vector: per arm joint [anchor, axis], TCP pos, TCP x/y/z axes."""
        parts = []
        for link in self.arm_links:  # revolute joints about their child link's z axis, anchored at its origin
            pos, rot = self.link_frame(link)
            parts += [pos, rot[:, 2]]
        tcp, rot = self.tcp_pose()
        parts += [tcp, rot[:, 0], rot[:, 1], rot[:, 2]]
        return np.concatenate(parts)

    def raw(self) -> tuple[np.ndarray, np.ndarray]:
        """(qpos (16,), qvel (15,)) in MuJoCo's layout: 7 arm, 2 fingers, cube pos + wxyz quat / lin + ang vel.

        The cube's angular velocity is given in its own frame, as MuJoCo's free joint reports it.
        """
        c = self.client
        states = p.getJointStates(self.robot, self.arm + self.fingers, physicsClientId=c)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        pos, orn = p.getBasePositionAndOrientation(self.cube, physicsClientId=c)
        lin, ang = p.getBaseVelocity(self.cube, physicsClientId=c)
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return (np.concatenate([q, pos, _wxyz(orn)]), np.concatenate([qd, lin, rot.T @ np.asarray(ang)]))

    # ---- control ----------------------------------------------------------------------------------------
    def apply_targets(self, ctrl) -> None:
        """Joint targets (8,) (7 arm + per-finger opening) to the POSITION_CONTROL motors."""
        c, cfg = self.client, self.pb_cfg
        ctrl = np.asarray(ctrl, np.float64)
        for j, q, gains in zip(self.arm, ctrl[:7], self.gains):
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=float(q), targetVelocity=0.0,
                                    force=cfg.arm_max_force, positionGain=gains[0], velocityGain=gains[1],
                                    maxVelocity=cfg.max_velocity, physicsClientId=c)
        self._grip_target = float(ctrl[7])

    def _drive_fingers(self) -> None:
        """Finger motors toward the gripper target with at most the force MuJoCo's gripper servo applies now.

        MuJoCo's gripper is a spring on the tendon 0.5 (q1 + q2): F = kp (target - L) - kv dL/dt, clipped;
        each finger gets 0.5 F. A position motor with a free force limit would squeeze the cube with the
        whole limit (20 N per finger instead of ~4 N), so the limit follows the spring every physics step.
        """
        c = self.client
        states = p.getJointStates(self.robot, self.fingers, physicsClientId=c)
        kp, kv, fmax, coef = self._grip_servo
        length = coef * sum(s[0] for s in states)
        rate = coef * sum(s[1] for s in states)
        force = max(coef * min(abs(kp * (self._grip_target - length) - kv * rate), fmax), 1e-3)
        for j in self.fingers:
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=self._grip_target,
                                    targetVelocity=0.0, force=force, positionGain=self.gains[7][0],
                                    velocityGain=self.gains[7][1], maxVelocity=self.pb_cfg.max_velocity,
                                    physicsClientId=c)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._substep()

    def _substep(self) -> None:
        c = self.client
        self._drive_fingers()
        pos, _ = p.getBasePositionAndOrientation(self.cube, physicsClientId=c)
        p.applyExternalForce(self.cube, -1, self._cube_weight, pos, p.WORLD_FRAME, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)

    # ---- rendering --------------------------------------------------------------------------------------
    def hand_camera_pose(self) -> tuple[np.ndarray, np.ndarray, float]:
        """World pose (pos (3,), rot (3, 3) MuJoCo camera axes) and fovy of the eye-in-hand camera."""
        pos7, rot7 = self.link_frame(self.link7)
        cam_pos, cam_rot, fovy = self._hand_cam
        return pos7 + rot7 @ cam_pos, rot7 @ cam_rot, fovy

    def render(self, camera: "cameras.CameraConfig | str", width: int, height: int, renderer: int | None = None,
               pixel_centers: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, segmentation (H, W) int32 body unique ids, -1 background) from an external
        camera configuration or "hand"; TinyRenderer (CPU) unless `renderer` says otherwise.

        TinyRenderer samples each pixel at its corner, so its images sit half a pixel right of and above
        OpenGL's (and MuJoCo's) pixel-centre convention; `pixel_centers` shifts the projection by that half
        pixel so the images line up with `cameras.project` (set it False for PyBullet's raw output).
        """
        if isinstance(camera, str):
            if camera != scene.HAND_CAMERA:
                raise ValueError(f"camera {camera!r} must be a CameraConfig or {scene.HAND_CAMERA!r}")
            pos, rot, fovy = self.hand_camera_pose()
        else:
            pos, quat = camera.pose()
            rot, fovy = np.asarray(cameras.quat_to_mat(quat), np.float64), camera.fovy
        view = p.computeViewMatrix(pos.tolist(), (pos - rot[:, 2]).tolist(), rot[:, 1].tolist())
        proj = projection_matrix(fovy, width, height)
        if pixel_centers and (renderer is None or renderer == p.ER_TINY_RENDERER):
            proj = half_pixel_shift(width, height) @ proj
        _, _, rgba, _, seg = p.getCameraImage(width, height, view, proj.T.flatten().tolist(),
                                              lightDirection=self.light_direction,
                                              renderer=p.ER_TINY_RENDERER if renderer is None else renderer,
                                              physicsClientId=self.client)
        rgba = np.asarray(rgba, np.uint8).reshape(height, width, 4)
        return rgba[..., :3], np.asarray(seg, np.int32).reshape(height, width)


# --------------------------------------------------------------------------------------------------------
# The env API over a batch of PyBullet worlds.


class PyBulletEnv:
    """`env`-compatible batched environment: one PyBullet client per environment, stepped in lockstep.

    Same control path as `env.MujocoEnv`: `controller.joint_targets` on the batch's 54-vectors, then
    `cfg.substeps` physics steps. PyBullet is stateful, so `step(state, ...)` must be given the state the
    previous call returned (checked); `State.physics` is None and `state_vector` is [qpos, qvel].
    """

    backend = "pybullet"

    def __init__(self, cfg: envm.EnvConfig = envm.EnvConfig(), pb_cfg: PyBulletConfig = PyBulletConfig()):
        self.cfg, self.pb_cfg = cfg, pb_cfg
        self.joint_low, self.joint_high = scene.arm_joint_limits(scene.build_model(cfg.scene))
        self.scenes: list[PyBulletScene] = []
        self._init = jax.jit(jax.vmap(functools.partial(envm.initial_qpos, cfg=cfg)))
        self._observe = jax.jit(functools.partial(envm.observe, cfg=cfg))
        self._targets = jax.jit(functools.partial(controller.joint_targets, config=cfg.controller))
        self._step_count = None

    def close(self):
        for s in self.scenes:
            s.close()
        self.scenes = []

    def _ensure(self, b: int):
        while len(self.scenes) < b:
            self.scenes.append(PyBulletScene(self.cfg.scene, self.pb_cfg))

    def _observe_batch(self, ctrl, mocap, oc, step) -> envm.State:
        b = len(oc)
        raw = [s.raw() for s in self.scenes[:b]]
        qpos = np.stack([r[0] for r in raw])
        qvel = np.stack([r[1] for r in raw])
        sensordata = np.stack([s.sensordata() for s in self.scenes[:b]])
        obs = self._observe(None, qpos, qvel, ctrl, mocap, sensordata, oc, step)
        self._step_count = (b, int(np.asarray(step)[0]) if b else 0)
        return obs.replace(qpos=qpos, qvel=qvel, ctrl=np.asarray(ctrl), mocap_pos=np.asarray(mocap),
                           sensordata=sensordata, object_config=np.asarray(oc), step=np.asarray(step))

    def reset(self, keys, object_configs) -> envm.State:
        """Same initial state as `env.make_env(...).reset(keys, object_configs)` (same joint noise draw)."""
        keys, oc = envm.check_reset_args(keys, object_configs)
        qpos, ctrl, mocap = (np.asarray(x, np.float64) for x in self._init(keys, oc))
        b = len(oc)
        self._ensure(b)
        for i in range(b):
            self.scenes[i].set_state(qpos[i, :7], qpos[i, 7:9], qpos[i, 9:12], qpos[i, 12:16], mocap[i, 0, :2])
        return self._observe_batch(ctrl, mocap, oc, np.zeros(b, np.int32))

    def step(self, state: envm.State, actions) -> envm.State:
        b = state.qpos.shape[0]
        if self._step_count != (b, int(np.asarray(state.step)[0])):
            raise ValueError("PyBulletEnv is stateful: step() needs the state returned by the last reset()/step()")
        actions = envm.check_actions(actions, b)
        ctrl = np.asarray(self._targets(state.sensordata, state.qpos[:, :7], actions, self.joint_low,
                                        self.joint_high), np.float64)
        for i in range(b):
            self.scenes[i].apply_targets(ctrl[i])
        for _ in range(self.cfg.substeps):
            for s in self.scenes[:b]:
                s._substep()
        return self._observe_batch(ctrl, state.mocap_pos, state.object_config, np.asarray(state.step) + 1)

    def state_vector(self, state: envm.State) -> np.ndarray:
        """(B, 31) [qpos, qvel] (MuJoCo's joint layout; not an `mjSTATE` vector)."""
        return np.concatenate([np.asarray(state.qpos), np.asarray(state.qvel)], axis=1)
