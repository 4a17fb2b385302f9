"""External-camera parameterisation and pinhole camera math (JAX, imported only by the math functions).

The external camera is described by look-at parameters (`CameraConfig`),
which are what we vary between views and what we store with every dataset.
Everything below follows MuJoCo's conventions exactly so that projected points
match `mujoco.Renderer.render()` images.

Conventions
-----------
World: metres, z up, table top is the plane z = 0, robot base at the origin
facing +x.

Look-at parameters (angles in degrees)::

    back = (cos(el) cos(az), cos(el) sin(az), sin(el))
    camera position = target + distance * back

``azimuth`` is measured in the xy plane from +x toward +y (azimuth 0: camera
on the +x side of the target looking toward -x, i.e. facing the robot;
azimuth 180: behind the robot looking forward). ``elevation`` > 0 puts the
camera above the target. With roll 0 the image horizon is level (camera +x
axis horizontal). ``roll`` is a right-handed rotation about the camera's
local +z (backward) axis: positive roll turns the camera counter-clockwise as
seen by someone standing behind it, so the scene appears rotated clockwise in
the image. ``fovy`` is MuJoCo's vertical field of view.

Camera frame (MuJoCo): the camera looks along its local -z axis, local +x is
image right, local +y is image up. ``quat`` is (w, x, y, z), the rotation
from camera frame to world frame, as in MJCF ``<camera quat=...>``;
``data.cam_xmat`` holds the columns (x, y, z) of that rotation.

Image (as returned by ``mujoco.Renderer.render()``): pixel coordinates
(u, v) = (column, row), u to the right, v downward, row 0 at the top.
Coordinates are continuous: pixel (col, row) covers [col, col+1) x [row, row+1),
so the centre of the top-left pixel is (0.5, 0.5) and the image centre is
(width / 2, height / 2). To index a pixel use ``floor(u), floor(v)``.
Focal length in pixels: f = (height / 2) / tan(fovy / 2), square pixels.

Config arrays: a config is also an array of 8 floats (see `CONFIG_FIELDS`),
``[tx, ty, tz, distance, azimuth, elevation, roll, fovy]``; array functions
accept (..., 8), jit and vmap.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # annotations only: the math functions import JAX when called
    import jax

from mjx_visuomotor.geometry import BASE_HEIGHT, BASE_RADIUS, FLOOR_Z, TABLE_EXTENT, TABLE_TOP_Z, WORKSPACE_CENTER

__all__ = [
    "BASELINE",
    "CANONICAL",
    "CONFIG_FIELDS",
    "CONFIG_SIZE",
    "FOVY_RANGE",
    "ELEVATION_RANGE",
    "WORKSPACE_CENTER",
    "CameraConfig",
    "CameraRanges",
    "camera_pose",
    "config_array_from_pose",
    "config_from_pose",
    "extrinsics",
    "intrinsics",
    "mjcf_camera",
    "set_model_camera",
    "project",
    "quat_to_mat",
    "sample_camera_configs",
    "stack_configs",
]

# Scene geometry cameras are validated against: defined once, in `geometry` (the scene builds from it).

TABLE_X = TABLE_EXTENT[0:2]  # table top footprint, x range (m)
TABLE_Y = TABLE_EXTENT[2:4]  # table top footprint, y range (m)
CLEARANCE = 0.02  # minimum camera distance from table top / base surface (m)

FOVY_RANGE = (20.0, 100.0)  # degrees, inclusive
ELEVATION_RANGE = (-89.0, 89.0)  # degrees; +-90 makes azimuth/roll ambiguous
DEFAULT_FOVY = 45.0

CONFIG_FIELDS = ("tx", "ty", "tz", "distance", "azimuth", "elevation", "roll", "fovy")
CONFIG_SIZE = len(CONFIG_FIELDS)

# MuJoCo camera frame (x right, y up, z back) -> OpenCV frame (x right, y down,
# z forward), in which K applies directly.
_MUJOCO_TO_OPENCV = (1.0, -1.0, -1.0)


# --------------------------------------------------------------------------
# Core math, written once for any numpy-like namespace `xp` (jax.numpy for the
# public jittable functions, numpy float64 for validation inside CameraConfig).
# --------------------------------------------------------------------------
def _quat_mul(a, b, xp):
    """Hamilton product of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _axis_quat(angle_rad, axis: int, xp):
    """(..., 4) quaternion rotating by `angle_rad` about world axis 0/1/2."""
    half = 0.5 * angle_rad
    zero = xp.zeros_like(half)
    parts = [xp.cos(half), zero, zero, zero]
    parts[1 + axis] = xp.sin(half)
    return xp.stack(parts, axis=-1)


def _quat_to_mat(quat, xp):
    """(..., 4) wxyz quaternion (any norm) -> (..., 3, 3) rotation matrix."""
    q = quat / xp.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = (q[..., i] for i in range(4))
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def _level_axes(az, el, xp):
    """Unrolled camera axes (x0, y0, back), each (..., 3), angles in radians."""
    ca, sa, ce, se = xp.cos(az), xp.sin(az), xp.cos(el), xp.sin(el)
    zero = xp.zeros_like(az)
    x0 = xp.stack([-sa, ca, zero], axis=-1)
    y0 = xp.stack([-se * ca, -se * sa, ce], axis=-1)
    back = xp.stack([ce * ca, ce * sa, se], axis=-1)
    return x0, y0, back


def _frame(config, xp):
    """(..., 8) config -> camera position (..., 3) and rotation (..., 3, 3).

    Rotation columns are the camera's x (right), y (up), z (back) axes in world.
    """
    target, dist = config[..., 0:3], config[..., 3]
    az, el, roll = (xp.deg2rad(config[..., i]) for i in (4, 5, 6))
    x0, y0, back = _level_axes(az, el, xp)
    cr, sr = xp.cos(roll)[..., None], xp.sin(roll)[..., None]
    x = cr * x0 + sr * y0
    y = -sr * x0 + cr * y0
    pos = target + dist[..., None] * back
    return pos, xp.stack([x, y, back], axis=-1)


def _pose(config, xp):
    """(..., 8) config -> (pos (..., 3), quat (..., 4) wxyz with w >= 0).

    R = Rz(az + 90) Rx(90 - el) Rz(roll): starting from MuJoCo's default camera
    (looking down -z world), tilt up by 90 - el, then turn to the azimuth.
    """
    pos, _ = _frame(config, xp)
    az, el, roll = (xp.deg2rad(config[..., i]) for i in (4, 5, 6))
    quat = _quat_mul(
        _axis_quat(az + 0.5 * np.pi, 2, xp),
        _quat_mul(_axis_quat(0.5 * np.pi - el, 0, xp), _axis_quat(roll, 2, xp), xp),
        xp,
    )
    quat = xp.where(quat[..., :1] < 0, -quat, quat)
    return pos, quat


def _config_from_pose(pos, quat, distance, fovy, xp):
    """Inverse of `_pose`; `distance=None` intersects the view ray with z = 0."""
    rot = _quat_to_mat(quat, xp)
    x_axis, back = rot[..., :, 0], rot[..., :, 2]
    az = xp.arctan2(back[..., 1], back[..., 0])
    el = xp.arctan2(back[..., 2], xp.hypot(back[..., 0], back[..., 1]))
    x0, y0, _ = _level_axes(az, el, xp)
    roll = xp.arctan2(xp.sum(x_axis * y0, axis=-1), xp.sum(x_axis * x0, axis=-1))
    if distance is None:
        # pos - d * back has z = 0; only meaningful when looking down (back_z > 0).
        distance = pos[..., 2] / back[..., 2]
    distance = xp.broadcast_to(xp.asarray(distance, dtype=az.dtype), az.shape)
    target = pos - distance[..., None] * back
    fovy = xp.broadcast_to(xp.asarray(fovy, dtype=az.dtype), az.shape)
    angles = [xp.rad2deg(a) for a in (az, el, roll)]
    return xp.concatenate([target, xp.stack([distance, *angles, fovy], axis=-1)], axis=-1)


# --------------------------------------------------------------------------
# Public JAX functions (pure, jittable, vmappable).
# --------------------------------------------------------------------------
def camera_pose(config: CameraConfig | jax.Array) -> tuple[jax.Array, jax.Array]:
    """Look-at config -> MuJoCo camera pose (pos (..., 3), quat (..., 4) wxyz).

    `config` is a CameraConfig or a (..., 8) config array. The quat is the
    camera-to-world rotation for MJCF ``<camera pos=... quat=...>`` (w >= 0).
    Runs in JAX's default float32; `CameraConfig.pose()` gives float64 numpy.
    """
    import jax.numpy as jnp  # JAX only for the math: importing cameras stays light

    if isinstance(config, CameraConfig):
        config = config.as_array()
    return _pose(jnp.asarray(config), jnp)


def config_array_from_pose(
    pos: jax.Array,
    quat: jax.Array,
    target_distance: float | jax.Array | None = None,
    fovy: float | jax.Array = DEFAULT_FOVY,
) -> jax.Array:
    """Camera pose (pos (..., 3), quat (..., 4)) -> (..., 8) config array.

    The target is placed on the viewing axis at `target_distance`; if None, it
    is where the viewing axis meets the table plane z = 0 (NaN/inf or negative
    distance if the camera does not look downward). Azimuth and roll come out
    in (-180, 180]. The pose carries no fovy, so it is passed through.
    """
    import jax.numpy as jnp  # JAX only for the math: importing cameras stays light

    return _config_from_pose(jnp.asarray(pos), jnp.asarray(quat), target_distance, fovy, jnp)


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """(..., 4) wxyz quaternion (normalised here) -> (..., 3, 3) rotation."""
    import jax.numpy as jnp  # JAX only for the math: importing cameras stays light

    return _quat_to_mat(jnp.asarray(quat), jnp)


def intrinsics(fovy_deg: float | jax.Array, width: int, height: int) -> jax.Array:
    """(3, 3) pinhole matrix K matching MuJoCo's rendering.

    f = (height / 2) / tan(fovy / 2) for both axes (square pixels); principal
    point at (width / 2, height / 2) in continuous pixel coordinates (top-left
    pixel centre at (0.5, 0.5)). K acts on OpenCV camera coordinates
    (x right, y down, z forward); `project` does the flip from MuJoCo's frame.
    """
    import jax.numpy as jnp  # JAX only for the math: importing cameras stays light

    f = 0.5 * height / jnp.tan(0.5 * jnp.deg2rad(jnp.asarray(fovy_deg, dtype=float)))
    zero, one = jnp.zeros_like(f), jnp.ones_like(f)
    cx, cy = 0.5 * width * one, 0.5 * height * one
    return jnp.stack(
        [jnp.stack([f, zero, cx]), jnp.stack([zero, f, cy]), jnp.stack([zero, zero, one])]
    )


def extrinsics(pos: jax.Array, quat: jax.Array) -> jax.Array:
    """Camera pose (pos (3,), quat (4,) wxyz) -> (4, 4) world-to-camera matrix.

    Maps homogeneous world points into MuJoCo's camera frame (x right, y up,
    z back): [R^T, -R^T pos; 0 0 0 1] with R = quat_to_mat(quat).
    """
    import jax.numpy as jnp  # JAX only for the math: importing cameras stays light

    pos = jnp.asarray(pos)
    rot_t = jnp.swapaxes(quat_to_mat(quat), -1, -2)
    trans = -jnp.einsum("...ij,...j->...i", rot_t, pos)
    top = jnp.concatenate([rot_t, trans[..., None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def project(
    points_world: jax.Array, K: jax.Array, world_to_cam: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Project world points (N, 3) -> (pixels (N, 2) as (u=col, v=row), depth (N,)).

    Depth is the distance along the viewing axis (camera -z), positive in front
    of the camera. Pixels of points with depth <= 0 are meaningless: mask them.
    """
    import jax.numpy as jnp  # JAX only for the math: importing cameras stays light

    pts = jnp.asarray(points_world)
    cam = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    cam_cv = cam * jnp.asarray(_MUJOCO_TO_OPENCV, dtype=cam.dtype)
    depth = cam_cv[..., 2]
    uvw = cam_cv @ K.T
    return uvw[..., :2] / uvw[..., 2:3], depth


# --------------------------------------------------------------------------
# CameraConfig
# --------------------------------------------------------------------------
def _fmt(v: Sequence[float]) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Look-at parameters of the external camera (see the module docstring).

    target: world point looked at (m); distance: camera-target distance (m,
    > 0); azimuth, elevation, roll, fovy: degrees. Elevation must lie in
    ELEVATION_RANGE and fovy in FOVY_RANGE. Construction raises ValueError
    (naming the field and value) for non-finite values, out-of-range values,
    a camera inside/under the table, below the table top plane or under the
    floor, inside the robot base, a robot base hiding the workspace centre, or
    a workspace centre that is not in view (for width >= height images).
    """

    target: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float
    roll: float = 0.0
    fovy: float = DEFAULT_FOVY

    def __post_init__(self):
        try:
            target = tuple(float(t) for t in self.target)
        except (TypeError, ValueError) as e:
            raise ValueError(f"CameraConfig.target must be 3 numbers, got {self.target!r}") from e
        if len(target) != 3:
            raise ValueError(f"CameraConfig.target must be 3 numbers, got {self.target!r}")
        object.__setattr__(self, "target", target)
        for name in CONFIG_FIELDS[3:]:
            try:
                value = float(getattr(self, name))
            except (TypeError, ValueError) as e:
                raise ValueError(f"CameraConfig.{name} must be a number, got {getattr(self, name)!r}") from e
            object.__setattr__(self, name, value)
        self._validate()

    def _validate(self) -> None:
        for name, value in zip(CONFIG_FIELDS, self.as_array()):
            if not math.isfinite(value):
                field = "target" if name in CONFIG_FIELDS[:3] else name
                raise ValueError(f"CameraConfig.{field} must be finite, got {name}={value}")
        if self.distance <= 0:
            raise ValueError(f"CameraConfig.distance must be > 0, got {self.distance}")
        lo, hi = FOVY_RANGE
        if not lo <= self.fovy <= hi:
            raise ValueError(f"CameraConfig.fovy must be in [{lo}, {hi}] deg, got {self.fovy}")
        lo, hi = ELEVATION_RANGE
        if not lo <= self.elevation <= hi:
            raise ValueError(f"CameraConfig.elevation must be in [{lo}, {hi}] deg, got {self.elevation}")

        pos, rot = _frame(self.as_array(), np)
        x, y, z = pos
        where = (
            f"camera position {_fmt(pos)} (from target={_fmt(self.target)}, distance={self.distance:.4g}, "
            f"azimuth={self.azimuth:.4g}, elevation={self.elevation:.4g})"
        )
        over_table = TABLE_X[0] <= x <= TABLE_X[1] and TABLE_Y[0] <= y <= TABLE_Y[1]
        if z < TABLE_TOP_Z + CLEARANCE:
            if over_table:
                problem = f"is inside or under the table (z < {TABLE_TOP_Z + CLEARANCE} over the table top)"
            elif z < FLOOR_Z:
                problem = f"is under the floor (z < {FLOOR_Z})"
            else:
                problem = (
                    f"is below the table top plane (z < {TABLE_TOP_Z + CLEARANCE}), "
                    "so the table hides the workspace centre"
                )
            raise ValueError(f"CameraConfig: {where} {problem}")
        if math.hypot(x, y) < BASE_RADIUS + CLEARANCE and z < BASE_HEIGHT + CLEARANCE:
            raise ValueError(
                f"CameraConfig: {where} is inside the robot base "
                f"(radius {BASE_RADIUS} m, height {BASE_HEIGHT} m, clearance {CLEARANCE} m)"
            )
        if _segment_hits_base(pos, np.asarray(WORKSPACE_CENTER)):
            raise ValueError(f"CameraConfig: {where}: the robot base blocks the view of the workspace centre")

        cam = rot.T @ (np.asarray(WORKSPACE_CENTER) - pos)  # MuJoCo camera frame
        depth = -cam[2]
        half = math.tan(math.radians(0.5 * self.fovy))
        if not (depth > 0 and abs(cam[0]) <= half * depth and abs(cam[1]) <= half * depth):
            raise ValueError(
                f"CameraConfig: workspace centre {WORKSPACE_CENTER} is not in view (camera-frame point "
                f"{_fmt(cam)}, depth {depth:.4g}, fovy={self.fovy:.4g}); check target/azimuth/elevation/roll/fovy"
            )

    # ---- conversions -------------------------------------------------------
    def as_array(self) -> np.ndarray:
        """(8,) float64 array in CONFIG_FIELDS order."""
        return np.array(
            [*self.target, self.distance, self.azimuth, self.elevation, self.roll, self.fovy], dtype=np.float64
        )

    @classmethod
    def from_array(cls, array: Any) -> CameraConfig:
        """Validated config from an array of 8 floats in CONFIG_FIELDS order."""
        a = np.asarray(array, dtype=np.float64)
        if a.shape != (CONFIG_SIZE,):
            raise ValueError(f"CameraConfig.from_array needs shape ({CONFIG_SIZE},), got {a.shape}")
        return cls(tuple(a[:3]), *(float(v) for v in a[3:]))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict (target as a list)."""
        d = dataclasses.asdict(self)
        d["target"] = list(self.target)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CameraConfig:
        """Inverse of `to_dict`; unknown or missing keys raise ValueError."""
        fields = dataclasses.fields(cls)
        unknown = set(d) - {f.name for f in fields}
        missing = [f.name for f in fields if f.default is dataclasses.MISSING and f.name not in d]
        if unknown or missing:
            raise ValueError(f"CameraConfig.from_dict: unknown keys {sorted(unknown)}, missing keys {missing}")
        return cls(**d)

    def to_json(self) -> str:
        """JSON string, e.g. for an HDF5 attribute."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, s: str | bytes) -> CameraConfig:
        return cls.from_dict(json.loads(s))

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """float64 numpy (pos (3,), quat (4,) wxyz); same math as `camera_pose`."""
        return _pose(self.as_array(), np)

    @property
    def position(self) -> np.ndarray:
        """Camera position (3,) in world coordinates."""
        return self.pose()[0]


def _segment_hits_base(a: np.ndarray, b: np.ndarray, samples: int = 257) -> bool:
    """Does the segment a -> b pass through the robot base cylinder?"""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    p = a + t * (b - a)
    return bool(np.any((np.hypot(p[:, 0], p[:, 1]) < BASE_RADIUS) & (p[:, 2] >= 0) & (p[:, 2] < BASE_HEIGHT)))


def config_from_pose(
    pos: Any,
    quat: Any,
    target_distance_hint: float | None = None,
    fovy: float = DEFAULT_FOVY,
) -> CameraConfig:
    """Camera pose (pos (3,), quat (4,) wxyz) -> validated CameraConfig.

    The target is on the viewing axis at `target_distance_hint`, or where the
    axis meets the table plane z = 0 when no hint is given (ValueError if the
    camera does not look down at the plane). Computed in float64 numpy.
    """
    pos = np.asarray(pos, dtype=np.float64)
    quat = np.asarray(quat, dtype=np.float64)
    if pos.shape != (3,) or quat.shape != (4,):
        raise ValueError(f"config_from_pose needs pos (3,) and quat (4,), got {pos.shape} and {quat.shape}")
    if target_distance_hint is None:
        back_z = _quat_to_mat(quat, np)[2, 2]
        if not (back_z > 0 and pos[2] > 0):
            raise ValueError(
                "config_from_pose: viewing axis does not hit the table plane z = 0 "
                f"(pos z={pos[2]:.4g}, view direction z={-back_z:.4g}); pass target_distance_hint"
            )
    return CameraConfig.from_array(_config_from_pose(pos, quat, target_distance_hint, fovy, np))


def mjcf_camera(config: CameraConfig, name: str = "external") -> str:
    """MJCF ``<camera>`` element (for <worldbody>) placing a fixed camera at `config`.

    Uses only pos/quat/fovy: adding sensorsize/focal/resolution would change
    MuJoCo's intrinsics away from `intrinsics()`.
    """
    pos, quat = config.pose()
    pos_s, quat_s = (" ".join(repr(float(v)) for v in a) for a in (pos, quat))
    return f'<camera name="{name}" mode="fixed" pos="{pos_s}" quat="{quat_s}" fovy="{config.fovy!r}"/>'


def set_model_camera(model: Any, camera: int | str, config: CameraConfig) -> None:
    """Move a world-body camera of a compiled `mujoco.MjModel` to `config` in place.

    Sets cam_pos, cam_quat and cam_fovy (no recompilation); call
    `mujoco.mj_forward` (or mj_kinematics + mj_camlight) before rendering.
    """
    import mujoco

    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) if isinstance(camera, str) else camera
    if not 0 <= cam_id < model.ncam:
        raise ValueError(f"set_model_camera: no camera {camera!r} in the model")
    if model.cam_bodyid[cam_id] != 0:
        raise ValueError(f"set_model_camera: camera {camera!r} is not attached to the world body")
    pos, quat = config.pose()
    model.cam_pos[cam_id] = pos
    model.cam_quat[cam_id] = quat
    model.cam_fovy[cam_id] = config.fovy


def stack_configs(configs: Sequence[CameraConfig]) -> np.ndarray:
    """(C, 8) float64 array of configs, e.g. to vmap `camera_pose` over."""
    return np.stack([c.as_array() for c in configs])


# --------------------------------------------------------------------------
# Named configurations and sampling
# --------------------------------------------------------------------------
BASELINE = CameraConfig(target=WORKSPACE_CENTER, distance=0.9, azimuth=50.0, elevation=30.0, roll=0.0, fovy=50.0)
"""Third-person view of the workspace from the front-left (+x, +y side) of the robot.

At 0.9 m with fovy 50 the whole cube/target box (x 0.3-0.7, y +-0.25, z 0-0.3),
i.e. the gripper while it works, fits a square image (>= 1 px to spare at
84 x 84; fovy 45 cut its near corner off) and the robot base is in view.
"""

CANONICAL: tuple[CameraConfig, ...] = (
    BASELINE,
    dataclasses.replace(BASELINE, azimuth=90.0),  # azimuth +40: from the robot's left
    dataclasses.replace(BASELINE, azimuth=10.0),  # azimuth -40: nearly facing the robot
    dataclasses.replace(BASELINE, elevation=45.0, distance=0.675),  # higher, 25% closer
    dataclasses.replace(BASELINE, elevation=15.0, distance=1.125),  # lower, 25% farther
    dataclasses.replace(BASELINE, azimuth=25.0, elevation=40.0, distance=1.1, roll=3.0),  # mixed
)
"""Six fixed views: BASELINE first, then variants in azimuth, elevation, distance."""


@dataclasses.dataclass(frozen=True)
class CameraRanges:
    """Half-widths of the uniform sampling box around a config.

    azimuth, elevation, fovy, roll: +- degrees; distance: +- fraction of the
    distance (0.3 means x [0.7, 1.3]); target: +- metres on each axis.
    """

    azimuth: float = 60.0
    elevation: float = 20.0
    distance: float = 0.3
    target: float = 0.05
    fovy: float = 10.0
    roll: float = 5.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CameraRanges.{f.name} must be finite and >= 0, got {v}")
        if self.distance >= 1:
            raise ValueError(f"CameraRanges.distance must be < 1 (a fraction), got {self.distance}")


def sample_camera_configs(
    key_or_seed: int | jax.Array,
    n: int,
    around: CameraConfig = BASELINE,
    ranges: CameraRanges = CameraRanges(),
    max_rounds: int = 100,
) -> tuple[CameraConfig, ...]:
    """n valid configs drawn uniformly from the box `around` +- `ranges`: the first n valid candidates.

    Candidate j is drawn from its own key, fold_in(fold_in(key, seeding.Stream.CAMERAS), j) with key =
    PRNGKey(seed) for an int seed, and invalid candidates are skipped; so the result is a deterministic
    function of the seed and prefix-stable (the first k of n equal a k-sample). Raises RuntimeError if fewer
    than n of the first max_rounds * max(n, 1) candidates are valid.
    """
    import jax
    import jax.numpy as jnp

    from mjx_visuomotor import seeding

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be an int >= 0, got {n!r}")
    if isinstance(key_or_seed, (int, np.integer)) and not isinstance(key_or_seed, bool):
        base = seeding.stream_key(int(key_or_seed), seeding.Stream.CAMERAS)
    else:
        base = jax.random.fold_in(key_or_seed, int(seeding.Stream.CAMERAS))
    centre = around.as_array()
    half = np.array(
        [ranges.target] * 3
        + [ranges.distance * around.distance, ranges.azimuth, ranges.elevation, ranges.roll, ranges.fovy]
    )
    limit, block = max_rounds * max(n, 1), 64
    out: list[CameraConfig] = []
    for j0 in range(0, limit, block):
        if len(out) >= n:
            break
        u = np.asarray(_candidate_draws()(base, jnp.arange(j0, j0 + block, dtype=jnp.uint32)), np.float64)
        for row in (centre + half * u)[: limit - j0]:
            try:
                out.append(CameraConfig.from_array(row))
            except ValueError:
                continue
            if len(out) == n:
                break
    if len(out) < n:
        raise RuntimeError(f"only {len(out)} of {n} sampled camera configs were valid among {limit} candidates")
    return tuple(out)


@functools.cache
def _candidate_draws():
    """jit((base key, js) -> (len(js), 8) uniform [-1, 1) draws, row j from fold_in(base, j))."""
    import jax

    return jax.jit(lambda base, js: jax.vmap(lambda j: jax.random.uniform(jax.random.fold_in(base, j), (CONFIG_SIZE,),
                                                                           minval=-1.0, maxval=1.0))(js))


@dataclasses.dataclass(frozen=True)
class CameraDistribution:
    """External cameras drawn uniformly from the box `around` +- `ranges`, camera i from its own key.

    Camera i of seed s is the first valid candidate among fold_in(fold_in(key(s, CAMERAS), i), j), j = 0, 1, ...
    (`seeding`): a deterministic function of (s, i) alone, so any camera can be drawn without the others (camera
    randomisation draws one per episode id, meta-training a fresh meta-batch per meta-step). With `outside` > 1 the
    box is scaled by that factor and cameras inside the unscaled box are rejected: a shell just outside it, for
    extrapolation. Two distributions with different seeds share no key, so their cameras differ.
    """

    around: CameraConfig = BASELINE
    ranges: CameraRanges = CameraRanges()
    seed: int = 0
    outside: float = 1.0

    def __post_init__(self):
        if not isinstance(self.around, CameraConfig) or not isinstance(self.ranges, CameraRanges):
            raise ValueError("CameraDistribution needs a CameraConfig `around` and CameraRanges `ranges`")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed < 2**32:
            raise ValueError(f"CameraDistribution.seed={self.seed!r} must be an int in [0, 2**32)")
        if not (math.isfinite(self.outside) and 1.0 <= self.outside <= 3.0):
            raise ValueError(f"CameraDistribution.outside={self.outside!r} must be in [1, 3]")

    def cameras(self, indices) -> tuple[CameraConfig, ...]:
        """Cameras `indices` (ints >= 0) of this distribution, in order."""
        idx = np.asarray(list(indices), np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= 2**32):
            raise ValueError(f"camera indices must be in [0, 2**32), got {idx.min()}..{idx.max()}")
        centre = self.around.as_array()
        half = _half_widths(self.around, self.ranges)
        out: list[CameraConfig | None] = [None] * len(idx)
        todo, block = list(range(len(idx))), 16
        for j0 in range(0, 64 * block, block):
            if not todo:
                break
            want = idx[todo].astype(np.uint32)
            padded = np.resize(want, -(-len(want) // 16) * 16)  # shapes in steps of 16: few compiles
            u = np.asarray(_index_draws()(self._key(), padded, j0, block), np.float64)[:len(want)]
            still = []
            for row, k in zip(u * self.outside, todo):
                out[k] = next((c for c in (self._valid(centre + half * r, half, r) for r in row) if c), None)
                if out[k] is None:
                    still.append(k)
            todo = still
        if todo:
            raise RuntimeError(f"no valid camera among {64 * block} candidates for indices {idx[todo][:5].tolist()}")
        return tuple(out)

    def camera(self, i: int) -> CameraConfig:
        return self.cameras([i])[0]

    def _key(self):
        from mjx_visuomotor import seeding

        return seeding.stream_key(int(self.seed), seeding.Stream.CAMERAS)

    def _valid(self, row, half, unit) -> CameraConfig | None:
        if self.outside > 1.0 and np.all(np.abs(unit) <= 1.0):
            return None  # inside the unscaled box: not an extrapolation camera
        try:
            return CameraConfig.from_array(row)
        except ValueError:
            return None

    def contains(self, config: CameraConfig) -> bool:
        """Does `config` lie inside the (unscaled) box?"""
        d = config.as_array() - self.around.as_array()
        d[4] = (d[4] + 180.0) % 360.0 - 180.0  # azimuth wraps
        half = _half_widths(self.around, self.ranges)
        return bool(np.all(np.abs(d) <= half + 1e-9))

    def to_dict(self) -> dict:
        return {"around": self.around.to_dict(), "ranges": dataclasses.asdict(self.ranges), "seed": int(self.seed),
                "outside": float(self.outside)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CameraDistribution:
        unknown = set(d) - {"around", "ranges", "seed", "outside"}
        if unknown:
            raise ValueError(f"CameraDistribution.from_dict: unknown keys {sorted(unknown)}")
        return cls(around=CameraConfig.from_dict(d.get("around", BASELINE.to_dict())),
                   ranges=CameraRanges(**d.get("ranges", {})), seed=int(d.get("seed", 0)),
                   outside=float(d.get("outside", 1.0)))


def _half_widths(around: CameraConfig, ranges: CameraRanges) -> np.ndarray:
    """(8,) half-widths of the sampling box in CONFIG_FIELDS order (distance as a fraction of around's)."""
    return np.array([ranges.target] * 3 + [ranges.distance * around.distance, ranges.azimuth, ranges.elevation,
                                           ranges.roll, ranges.fovy])


@functools.cache
def _index_draws():
    """jit((base key, indices (n,) uint32, j0, block) -> (n, block, 8) uniform [-1, 1) draws, candidate j of index i
    from fold_in(fold_in(base, i), j))."""
    import jax
    import jax.numpy as jnp

    def draws(base, idx, j0, block):
        js = j0 + jnp.arange(block, dtype=jnp.uint32)
        one = lambda i, j: jax.random.uniform(jax.random.fold_in(jax.random.fold_in(base, i), j), (CONFIG_SIZE,),
                                              minval=-1.0, maxval=1.0)  # noqa: E731
        return jax.vmap(lambda i: jax.vmap(lambda j: one(i, j))(js))(idx)

    return jax.jit(draws, static_argnums=(3,))
