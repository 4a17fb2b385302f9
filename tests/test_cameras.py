"""Tests for mjx_visuomotor.cameras: look-at configs, poses, projection."""

import dataclasses
import functools
import json
import math
import jax
import mujoco
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mjx_visuomotor import cameras as cams
from mjx_visuomotor.cameras import (
    BASELINE,
    CANONICAL,
    WORKSPACE_CENTER,
    CameraConfig,
    CameraRanges,
    camera_pose,
    config_array_from_pose,
    config_from_pose,
    extrinsics,
    intrinsics,
    mjcf_camera,
    project,
    quat_to_mat,
    sample_camera_configs,
    set_model_camera,
    stack_configs,
)

HYP = settings(max_examples=30, deadline=None)

_pose_jit = jax.jit(camera_pose)
_inverse_jit = jax.jit(config_array_from_pose)


@functools.partial(jax.jit, static_argnums=(2, 3))
def project_with(points, config_array, width, height):
    """project() for a config array, through camera_pose/intrinsics/extrinsics."""
    K = intrinsics(config_array[7], width, height)
    return project(points, K, extrinsics(*camera_pose(config_array)))


def angle_diff(a, b):
    """Signed difference a - b wrapped to [-180, 180) degrees."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def assert_same_config(a: CameraConfig, b: CameraConfig, atol=1e-9, angle_atol=1e-7):
    np.testing.assert_allclose(a.target, b.target, atol=atol)
    np.testing.assert_allclose(a.distance, b.distance, atol=atol)
    np.testing.assert_allclose(a.fovy, b.fovy, atol=atol)
    for name in ("azimuth", "elevation", "roll"):
        assert abs(angle_diff(getattr(a, name), getattr(b, name))) < angle_atol, name


def assert_same_quat(a, b, atol=1e-6):
    """q and -q are the same rotation; the sign is arbitrary when w ~ 0."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert min(np.abs(a - b).max(), np.abs(a + b).max()) < atol, (a, b)


def frame_of(cfg):
    pos, quat = cfg.pose()
    return pos, np.asarray(quat_to_mat(quat), dtype=np.float64)


@st.composite
def valid_configs(draw):
    """Finite random configs, kept only if CameraConfig accepts them."""
    f = st.floats
    cfg = dict(
        target=(draw(f(0.2, 0.8)), draw(f(-0.3, 0.3)), draw(f(0.0, 0.2))),
        distance=draw(f(0.3, 2.0)),
        azimuth=draw(f(-180.0, 180.0)),
        elevation=draw(f(5.0, 85.0)),
        roll=draw(f(-170.0, 170.0)),
        fovy=draw(f(*cams.FOVY_RANGE)),
    )
    try:
        return CameraConfig(**cfg)
    except ValueError:
        assume(False)


# --------------------------------------------------------------------------
# config <-> pose
# --------------------------------------------------------------------------
@pytest.mark.parametrize("cfg", CANONICAL)
def test_round_trip_canonical(cfg):
    pos, quat = cfg.pose()
    back = config_from_pose(pos, quat, target_distance_hint=cfg.distance, fovy=cfg.fovy)
    assert_same_config(back, cfg)
    # All canonical targets lie on the table plane, so the hint is not needed.
    assert_same_config(config_from_pose(pos, quat, fovy=cfg.fovy), cfg)


@HYP
@given(valid_configs())
def test_round_trip_random(cfg):
    pos, quat = cfg.pose()
    assert_same_config(config_from_pose(pos, quat, cfg.distance, cfg.fovy), cfg, atol=1e-9, angle_atol=1e-6)
    # float32 JAX path
    arr = np.asarray(_inverse_jit(*_pose_jit(cfg.as_array()), cfg.distance, cfg.fovy), dtype=np.float64)
    np.testing.assert_allclose(arr[:4], cfg.as_array()[:4], atol=2e-5)
    assert np.all(np.abs(angle_diff(arr[4:7], cfg.as_array()[4:7])) < 5e-3)


def test_config_from_pose_needs_downward_view_without_hint():
    pos = np.array([1.0, 0.0, 0.5])
    level_quat = np.array([0.5, 0.5, 0.5, 0.5])  # camera x = +y, y = +z: looks along -x
    with pytest.raises(ValueError, match="target_distance_hint"):
        config_from_pose(pos, level_quat)


@pytest.mark.parametrize("cfg", CANONICAL)
def test_minus_z_axis_points_at_target(cfg):
    pos, rot = frame_of(cfg)
    view = (np.asarray(cfg.target) - pos) / cfg.distance
    np.testing.assert_allclose(-rot[:, 2], view, atol=1e-6)
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-6)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(np.linalg.norm(pos - np.asarray(cfg.target)), cfg.distance, rtol=1e-12)


def test_angle_conventions():
    # azimuth 0, elevation 0: camera on the +x side of the target looking toward -x.
    pos, rot = frame_of(CameraConfig(target=(0.5, 0, 0.1), distance=0.5, azimuth=0, elevation=0))
    np.testing.assert_allclose(pos, [1.0, 0, 0.1], atol=1e-12)
    np.testing.assert_allclose(rot, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-7)  # x=+y, y=+z, z=+x
    # Positive elevation is above the target; roll 0 keeps image x horizontal, image up upward.
    pos, rot = frame_of(BASELINE)
    assert pos[2] == pytest.approx(BASELINE.distance * math.sin(math.radians(30)))
    assert abs(rot[2, 0]) < 1e-7 and rot[2, 1] > 0
    # Positive roll: camera x axis tilts toward its up axis (counter-clockwise seen from behind).
    _, rolled = frame_of(dataclasses.replace(BASELINE, roll=10.0))
    assert rolled[:, 0] @ rot[:, 1] == pytest.approx(math.sin(math.radians(10)))


# --------------------------------------------------------------------------
# intrinsics / extrinsics / projection
# --------------------------------------------------------------------------
def test_intrinsics_values():
    K = np.asarray(intrinsics(90.0, 160, 100))
    np.testing.assert_allclose(K, [[50, 0, 80], [0, 50, 50], [0, 0, 1]], rtol=1e-6)


@pytest.mark.parametrize("cfg", CANONICAL)
@pytest.mark.parametrize("size", [(64, 64), (128, 96), (33, 47)])
def test_target_projects_to_image_centre(cfg, size):
    width, height = size
    px, depth = project_with(np.array([cfg.target]), cfg.as_array(), width, height)
    np.testing.assert_allclose(np.asarray(px)[0], [width / 2, height / 2], atol=2e-4)
    np.testing.assert_allclose(np.asarray(depth)[0], cfg.distance, rtol=1e-5)


@pytest.mark.parametrize("cfg", CANONICAL)
def test_projection_known_offsets(cfg):
    width, height, step = 128, 96, 0.05
    pos, rot = frame_of(cfg)
    target = np.asarray(cfg.target)
    f = 0.5 * height / math.tan(math.radians(cfg.fovy) / 2)
    pts = np.stack(
        [
            target + step * rot[:, 0],  # camera +x: right of centre
            target + step * rot[:, 1],  # camera +y: above centre (smaller row)
            target + step * rot[:, 2],  # toward the camera: centre, closer
            pos + 0.3 * rot[:, 2],  # behind the camera
        ]
    )
    px, depth = (np.asarray(a) for a in project_with(pts, cfg.as_array(), width, height))
    cx, cy, d = width / 2, height / 2, cfg.distance
    np.testing.assert_allclose(px[0], [cx + f * step / d, cy], atol=1e-3)
    np.testing.assert_allclose(px[1], [cx, cy - f * step / d], atol=1e-3)
    np.testing.assert_allclose(px[2], [cx, cy], atol=1e-3)
    np.testing.assert_allclose(depth, [d, d, d - step, -0.3], atol=1e-5)


def test_extrinsics_inverts_pose():
    pos, quat = BASELINE.pose()
    T = np.asarray(extrinsics(pos, quat), dtype=np.float64)
    np.testing.assert_allclose(T[:3, :3] @ pos + T[:3, 3], 0, atol=1e-6)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    # Unnormalised quaternions describe the same rotation.
    np.testing.assert_allclose(np.asarray(extrinsics(pos, 3.0 * quat)), T, atol=1e-6)


def test_jit_vmap_matches_per_config():
    arr = stack_configs(CANONICAL)
    assert arr.shape == (6, 8)
    points = np.array([WORKSPACE_CENTER, [0.3, 0.2, 0.1], [0.7, -0.2, 0.2]])

    def everything(config):
        pos, quat = camera_pose(config)
        K = intrinsics(config[7], 64, 48)
        return pos, quat, config_array_from_pose(pos, quat), project(points, K, extrinsics(pos, quat))

    pos_b, quat_b, inv_b, (px_b, depth_b) = jax.jit(jax.vmap(everything))(arr)
    assert px_b.shape == (6, 3, 2) and depth_b.shape == (6, 3)
    for i, cfg in enumerate(CANONICAL):
        pos, quat = cfg.pose()  # float64 numpy, one config at a time
        np.testing.assert_allclose(pos_b[i], pos, atol=1e-6)
        assert_same_quat(quat_b[i], quat)
        inv = np.asarray(inv_b[i])
        np.testing.assert_allclose(inv[:4], arr[i, :4], atol=2e-5)
        assert np.all(np.abs(angle_diff(inv[4:7], arr[i, 4:7])) < 5e-3)
        px, depth = project_with(points, cfg.as_array(), 64, 48)
        np.testing.assert_allclose(px_b[i], px, atol=1e-4)
        np.testing.assert_allclose(depth_b[i], depth, atol=1e-6)


# --------------------------------------------------------------------------
# Agreement with MuJoCo (no rendering needed)
# --------------------------------------------------------------------------
def _mjcf(configs, extra=""):
    lines = [mjcf_camera(cfg, f"cam{i}") for i, cfg in enumerate(configs)]
    return (
        '<mujoco><visual><headlight ambient="1 1 1" diffuse="0 0 0" specular="0 0 0"/></visual>'
        f"<worldbody>{extra}{''.join(lines)}</worldbody></mujoco>"
    )


def test_camera_frame_matches_mujoco():
    model = mujoco.MjModel.from_xml_string(_mjcf(CANONICAL))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scene = mujoco.MjvScene(model, maxgeom=10)
    option, perturb, mjcam = mujoco.MjvOption(), mujoco.MjvPerturb(), mujoco.MjvCamera()
    mjcam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    width, height = 160, 120
    probe = np.array([[0.3, -0.25, 0.0], [0.7, 0.25, 0.1], [0.45, 0.1, 0.3]])
    for i, cfg in enumerate(CANONICAL):
        w2c = np.asarray(extrinsics(*cfg.pose()), dtype=np.float64)
        xmat = data.cam_xmat[i].reshape(3, 3)  # columns: camera x, y, z in world
        np.testing.assert_allclose(data.cam_xpos[i], cfg.pose()[0], atol=1e-9)
        np.testing.assert_allclose(w2c[:3, :3], xmat.T, atol=1e-6)
        np.testing.assert_allclose(w2c[:3, 3], -xmat.T @ data.cam_xpos[i], atol=1e-6)
        assert model.cam_fovy[i] == pytest.approx(cfg.fovy)

        # MuJoCo's OpenGL camera: looks along forward = -z, up = +y, symmetric
        # frustum with top / near = tan(fovy / 2) (vertical fov).
        mjcam.fixedcamid = i
        mujoco.mjv_updateScene(model, data, option, perturb, mjcam, mujoco.mjtCatBit.mjCAT_ALL, scene)
        # Mono rendering uses the average of the two stereo eyes (offset by +-ipd/2).
        gl = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
        np.testing.assert_allclose(gl.forward, -xmat[:, 2], atol=1e-6)
        np.testing.assert_allclose(gl.up, xmat[:, 1], atol=1e-6)
        assert gl.frustum_center == pytest.approx(0.0, abs=1e-9)
        tan_half = gl.frustum_top / gl.frustum_near
        assert tan_half == pytest.approx(math.tan(math.radians(cfg.fovy) / 2), rel=1e-6)
        assert gl.frustum_bottom == pytest.approx(-gl.frustum_top)

        # Project with MuJoCo's own camera: NDC -> pixels, row 0 at the top.
        rel = probe - np.asarray(gl.pos)
        right = np.cross(gl.forward, gl.up)
        depth = rel @ np.asarray(gl.forward)
        ndc_x = (rel @ right) / depth / (tan_half * width / height)
        ndc_y = (rel @ np.asarray(gl.up)) / depth / tan_half
        expected = np.stack([(ndc_x + 1) * width / 2, (1 - ndc_y) * height / 2], axis=-1)
        px, dep = project(probe, intrinsics(cfg.fovy, width, height), w2c)
        np.testing.assert_allclose(px, expected, atol=2e-3)
        np.testing.assert_allclose(dep, depth, atol=1e-5)


def test_set_model_camera_moves_compiled_camera():
    model = mujoco.MjModel.from_xml_string(_mjcf([BASELINE], '<body><geom size="0.1"/><camera name="wrist"/></body>'))
    data = mujoco.MjData(model)
    for cfg in CANONICAL[1:3]:
        set_model_camera(model, "cam0", cfg)
        mujoco.mj_forward(model, data)
        cam_id = model.camera("cam0").id
        xmat = data.cam_xmat[cam_id].reshape(3, 3)
        np.testing.assert_allclose(data.cam_xpos[cam_id], cfg.pose()[0], atol=1e-9)
        np.testing.assert_allclose(xmat, frame_of(cfg)[1], atol=1e-6)
        assert model.cam_fovy[cam_id] == pytest.approx(cfg.fovy)
    with pytest.raises(ValueError, match="world body"):
        set_model_camera(model, "wrist", BASELINE)
    with pytest.raises(ValueError, match="no camera"):
        set_model_camera(model, "nope", BASELINE)


# --------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------
INVALID = [
    (dict(target=(float("nan"), 0, 0)), "target"),
    (dict(target=(0.5, 0.0)), "target"),
    (dict(target="abc"), "target"),
    (dict(distance=float("inf")), "distance"),
    (dict(distance=0.0), "distance"),
    (dict(distance=-0.5), "distance"),
    (dict(azimuth=float("nan")), "azimuth"),
    (dict(elevation=float("-inf")), "elevation"),
    (dict(elevation=90.0), "elevation"),
    (dict(roll=float("nan")), "roll"),
    (dict(fovy=float("nan")), "fovy"),
    (dict(fovy=10.0), "fovy"),
    (dict(fovy=120.0), "fovy"),
    (dict(distance="far"), "distance"),
    # camera position checks
    (dict(elevation=-30.0, distance=0.5), "inside or under the table"),
    (dict(target=(0.5, 0, 0.3), elevation=-40, distance=0.5), "inside or under the table"),
    (dict(target=(1.1, 1.0, 0.0), azimuth=45, elevation=-10, distance=0.5), "below the table top plane"),
    (dict(target=(2.0, 0.0, -0.5), azimuth=0, elevation=-30, distance=1.0), "under the floor"),
    (dict(target=(0.5, 0, 0), azimuth=180, elevation=23.96, distance=0.4924), "inside the robot base"),
    (dict(target=(0.5, 0, 0), azimuth=180, elevation=30, distance=0.8), "robot base blocks"),
    (dict(target=(0.9, 0.6, 0.0), azimuth=0, elevation=30, distance=0.5), "not in view"),
    (dict(roll=0.0, fovy=20.0, target=(0.5, 0.3, 0.0), distance=0.5), "not in view"),
]


@pytest.mark.parametrize("change,message", INVALID)
def test_invalid_configs_raise(change, message):
    kwargs = dataclasses.asdict(BASELINE) | change
    with pytest.raises(ValueError, match=message) as info:
        CameraConfig(**kwargs)
    text = str(info.value)
    if message in {f.name for f in dataclasses.fields(CameraConfig)}:
        assert f"CameraConfig.{message}" in text
    else:
        assert "camera position" in text or "workspace centre" in text


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    # Ranges around the valid region (each crosses its limits), so that both verdicts come up often.
    st.tuples(*[st.floats(c - 0.15, c + 0.15) for c in WORKSPACE_CENTER]),
    st.floats(0.05, 2.5),
    st.floats(-400.0, 400.0),
    st.floats(-20.0, 95.0),
    st.floats(-200.0, 200.0),
    st.floats(10.0, 110.0),
)
def test_random_configs_valid_or_value_error(target, distance, azimuth, elevation, roll, fovy):
    """Construction accepts exactly the configs the validity rules describe: an accepted one meets every rule
    (checked independently here), a refused one breaks at least one."""
    args = (target, distance, azimuth, elevation, roll, fovy)
    try:
        cfg = CameraConfig(*args)
    except ValueError as e:
        VERDICTS["refused"] += 1
        assert _breaks_a_rule(*args), f"refused a config that meets every rule: {args} ({e})"
        return
    VERDICTS["accepted"] += 1
    pos, rot = frame_of(cfg)
    assert pos[2] >= cams.TABLE_TOP_Z + cams.CLEARANCE
    assert math.hypot(pos[0], pos[1]) >= cams.BASE_RADIUS or pos[2] >= cams.BASE_HEIGHT
    px, depth = project_with(np.array([WORKSPACE_CENTER]), cfg.as_array(), 64, 64)
    assert float(depth[0]) > 0
    assert np.all((np.asarray(px) >= -1e-3) & (np.asarray(px) <= 64 + 1e-3))


VERDICTS = {"accepted": 0, "refused": 0}


def _breaks_a_rule(target, distance, azimuth, elevation, roll, fovy) -> bool:
    """The validity rules of CameraConfig, written out independently: in range, above the table and floor, clear
    of the robot base (and its line of sight), the workspace centre inside the view."""
    lo, hi = cams.FOVY_RANGE
    if not (distance > 0 and lo <= fovy <= hi and cams.ELEVATION_RANGE[0] <= elevation <= cams.ELEVATION_RANGE[1]):
        return True
    a = np.array([*target, distance, azimuth, elevation, roll, fovy])
    el, az = np.radians(elevation), np.radians(azimuth)
    p = np.asarray(target) + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    if p[2] < cams.TABLE_TOP_Z + cams.CLEARANCE:
        return True
    if math.hypot(p[0], p[1]) < cams.BASE_RADIUS + cams.CLEARANCE and p[2] < cams.BASE_HEIGHT + cams.CLEARANCE:
        return True
    seg = p[None] + np.linspace(0, 1, 257)[:, None] * (np.asarray(WORKSPACE_CENTER) - p)[None]
    if np.any((np.hypot(seg[:, 0], seg[:, 1]) < cams.BASE_RADIUS) & (seg[:, 2] >= 0) & (seg[:, 2] < cams.BASE_HEIGHT)):
        return True
    px, depth = project_with(np.array([WORKSPACE_CENTER]), a, 64, 64)
    return not (float(depth[0]) > 0 and np.all((np.asarray(px) >= -1e-3) & (np.asarray(px) <= 64 + 1e-3)))


def test_the_random_configs_exercised_both_verdicts():
    """The property above saw accepted and refused configs alike (it runs first: pytest keeps file order)."""
    assert VERDICTS["accepted"] >= 10 and VERDICTS["refused"] >= 10, VERDICTS


def test_serialisation_round_trips():
    for cfg in CANONICAL:
        d = cfg.to_dict()
        assert json.loads(json.dumps(d)) == d
        assert CameraConfig.from_dict(d) == cfg
        assert CameraConfig.from_json(cfg.to_json()) == cfg
        assert CameraConfig.from_array(cfg.as_array()) == cfg
        assert cfg.as_array().shape == (cams.CONFIG_SIZE,)
        assert hash(cfg) == hash(CameraConfig.from_dict(d))
    with pytest.raises(ValueError, match="unknown keys"):
        CameraConfig.from_dict(BASELINE.to_dict() | {"zoom": 2})
    with pytest.raises(ValueError, match=r"missing keys \['distance'\]"):
        CameraConfig.from_dict({k: v for k, v in BASELINE.to_dict().items() if k != "distance"})
    with pytest.raises(ValueError, match="shape"):
        CameraConfig.from_array(np.zeros(7))
    # numpy inputs are normalised to plain floats
    cfg = CameraConfig(np.array([0.5, 0.0, 0.0]), np.float64(0.9), 50, 30)
    assert cfg == dataclasses.replace(BASELINE, fovy=cams.DEFAULT_FOVY)
    assert all(type(v) is float for v in cfg.target)


# --------------------------------------------------------------------------
# Named configs and sampler
# --------------------------------------------------------------------------
def test_baseline_and_canonical():
    assert CANONICAL[0] is BASELINE
    assert len(CANONICAL) == 6
    assert len({c.as_array().tobytes() for c in CANONICAL}) == 6
    assert BASELINE.target == WORKSPACE_CENTER
    assert 0.7 <= BASELINE.distance <= 1.0 and 25 <= BASELINE.elevation <= 35
    assert 40 <= BASELINE.azimuth <= 60 and 40 <= BASELINE.fovy <= 50
    for cfg in CANONICAL:  # re-validate from scratch
        assert CameraConfig(**cfg.to_dict()) == cfg
    # The whole cube/target region is in the baseline's 4:3 image.
    corners = np.array([[x, y, z] for x in (0.3, 0.7) for y in (-0.25, 0.25) for z in (0.0, 0.3)])
    px, depth = project_with(corners, BASELINE.as_array(), 128, 96)
    px = np.asarray(px)
    assert np.all(np.asarray(depth) > 0)
    assert np.all((px >= 0) & (px <= [128, 96]))


def test_sampler_reproducible_and_valid():
    a = sample_camera_configs(0, 16)
    assert a == sample_camera_configs(0, 16)
    assert a == sample_camera_configs(jax.random.key(0), 16)
    b = sample_camera_configs(1, 16)
    assert a != b
    assert len(set(a)) == 16 and len(a) == 16
    ranges = CameraRanges()
    arr = stack_configs(a)
    base = BASELINE.as_array()
    assert np.all(np.abs(arr[:, :3] - base[:3]) <= ranges.target + 1e-9)
    assert np.all(np.abs(arr[:, 3] / base[3] - 1) <= ranges.distance + 1e-9)
    assert np.all(np.abs(arr[:, 4:8] - base[4:8]) <= [ranges.azimuth, ranges.elevation, ranges.roll, ranges.fovy])
    for cfg in a:
        assert CameraConfig.from_array(cfg.as_array()) == cfg
    assert sample_camera_configs(3, 0) == ()


def test_sampler_resamples_invalid_draws():
    # Around a low view, many draws fall under the table; all returned ones are valid.
    low = dataclasses.replace(BASELINE, elevation=8.0)
    ranges = CameraRanges(elevation=30.0)
    out = sample_camera_configs(5, 20, low, ranges)
    assert len(out) == 20
    assert min(c.position[2] for c in out) >= cams.TABLE_TOP_Z + cams.CLEARANCE
    assert out == sample_camera_configs(5, 20, low, ranges)
    with pytest.raises(ValueError, match="CameraRanges.distance"):
        CameraRanges(distance=1.5)
