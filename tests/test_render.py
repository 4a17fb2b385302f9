"""Tests for mjx_visuomotor.render: shapes, determinism, orientation, projection, depth, workers, errors."""

import copy
import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (conftest has set it: EGL, else OSMesa)

import mujoco
import numpy as np
import pytest
from PIL import Image

from mjx_visuomotor import cameras, render
from mjx_visuomotor.sim import scene
from mjx_visuomotor.cameras import BASELINE, CANONICAL

SIZES = [(64, 64), (84, 84), (128, 128)]


def _home_state(model, cube_xy=(0.5, 0.0)) -> np.ndarray:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.qpos[9:11] = cube_xy
    out = np.empty(mujoco.mj_stateSize(model, render.STATE_SPEC))
    mujoco.mj_getState(model, data, out, render.STATE_SPEC)
    return out


def _states(model, n=3) -> np.ndarray:
    """n distinct states: the arm bent differently and the cube moved."""
    base = _home_state(model)
    out = np.repeat(base[None], n, axis=0)
    for i in range(n):
        out[i, 1:8] += 0.15 * np.sin(np.arange(7) + i)  # arm joints (state = [time, qpos, ...])
        out[i, 10:12] = [0.45 + 0.05 * i, -0.1 + 0.1 * i]  # cube xy
    return out


@pytest.fixture(scope="module")
def model():
    return scene.build_model()


@pytest.fixture(scope="module")
def renderer(model):
    with render.Renderer(model, 84, 84, depth=True, max_batch=8) as r:
        yield r


def test_env_state_spec_matches():
    from mjx_visuomotor.sim import env

    assert render.STATE_SPEC == int(env.STATE_SPEC)


def test_shapes_dtypes_and_hand(renderer, model):
    states = _states(model, 3)
    out = renderer.render(states, CANONICAL[:2])
    assert out["external"].shape == (3, 2, 84, 84, 3) and out["external"].dtype == np.uint8
    assert out["hand"].shape == (3, 84, 84, 3) and out["hand"].dtype == np.uint8
    assert out["external_depth"].shape == (3, 2, 84, 84) and out["external_depth"].dtype == np.float32
    assert out["hand_depth"].shape == (3, 84, 84)
    assert out["external"].flags.c_contiguous and out["hand"].flags.c_contiguous
    no_hand = renderer.render(states, cameras.stack_configs(CANONICAL[:2]), include_hand=False)  # (C, 8)
    assert set(no_hand) == {"external", "external_depth"}
    np.testing.assert_array_equal(no_hand["external"][0, 0], out["external"][0, 0])  # same first tile
    assert len({out["external"][i, 0].tobytes() for i in range(3)}) == 3  # the states differ
    hand_only = renderer.render(states[0], [])
    assert hand_only["external"].shape == (1, 0, 84, 84, 3) and hand_only["hand"].shape == (1, 84, 84, 3)
    one = renderer.render(states[:1], BASELINE)  # a single config is accepted too
    assert one["external"].shape == (1, 1, 84, 84, 3)


@pytest.mark.parametrize("size", SIZES[::2])
def test_resolutions(model, size):
    h, w = size
    with render.Renderer(model, h, w, max_batch=2, max_cameras=6) as r:
        out = r.render(_states(model, 2), CANONICAL)
    assert out["external"].shape == (2, 6, h, w, 3) and out["hand"].shape == (2, h, w, 3)
    assert out["external"].std() > 10  # not blank


def test_same_state_and_camera_give_identical_pixels(renderer, model):
    states = _states(model, 4)
    a = renderer.render(states, CANONICAL)
    b = renderer.render(states, CANONICAL)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # Another batch layout (order, cameras) moves the tiles in the sheet; llvmpipe then differs by at most a
    # grey level on a few edge pixels.
    c = renderer.render(states[::-1], [CANONICAL[3], CANONICAL[0]])
    diff = np.abs(c["external"][::-1, 1].astype(int) - a["external"][:, 0])
    assert (diff > 1).mean() < 1e-3 and (diff > 0).mean() < 5e-3
    diff = np.abs(c["hand"][::-1].astype(int) - a["hand"])
    assert (diff > 1).mean() < 1e-3 and (diff > 0).mean() < 5e-3


def test_matches_mujoco_renderer_and_rows_top_down(renderer, model):
    """Same pixels as mujoco.Renderer (which flips rows) with the model camera moved to the config."""
    m = copy.deepcopy(scene.build_model())
    state = _states(model, 1)[0]
    data = mujoco.MjData(m)
    mujoco.mj_setState(m, data, state, render.STATE_SPEC)
    configs = [BASELINE, CANONICAL[5]]  # CANONICAL[5] has roll 3 deg
    out = renderer.render(state, configs)
    # This process has just rendered with the same GL platform: mujoco.Renderer must work too (no skip).
    with mujoco.Renderer(m, 84, 84) as ref:
        for i, cfg in enumerate(configs):
            cameras.set_model_camera(m, scene.EXTERNAL_CAMERA, cfg)
            mujoco.mj_forward(m, data)
            ref.update_scene(data, scene.EXTERNAL_CAMERA)
            for flag in render.OFF_FLAGS:
                ref.scene.flags[flag] = 0
            expected = ref.render()
            diff = np.abs(expected.astype(int) - out["external"][0, i])
            assert (diff > 1).mean() < 2e-3, (i, (diff > 1).mean())
        ref.update_scene(data, scene.HAND_CAMERA)
        for flag in render.OFF_FLAGS:
            ref.scene.flags[flag] = 0
        assert (np.abs(ref.render().astype(int) - out["hand"][0]) > 1).mean() < 2e-3
    # Row 0 is the top: from a camera above the table the top rows see farther than the bottom rows.
    depth = out["external_depth"][0, 0]
    assert depth[:10].mean() > depth[-10:].mean() + 0.2


def _sphere_model(points, colors, radius):
    spheres = "".join(
        f'<geom type="sphere" size="{radius}" pos="{" ".join(map(repr, p.tolist()))}" '
        f'rgba="{" ".join(map(str, c))} 1" contype="0" conaffinity="0"/>'
        for p, c in zip(points, colors))
    xml = ('<mujoco><visual><headlight ambient="1 1 1" diffuse="0 0 0" specular="0 0 0"/></visual><worldbody>'
           f'{spheres}<body name="arm" pos="0.5 0 0.7"><camera name="hand" quat="1 0 0 0" fovy="75"/></body>'
           '</worldbody></mujoco>')
    return mujoco.MjModel.from_xml_string(xml)


@pytest.mark.parametrize("size", [(64, 64), (84, 84), (96, 128)])
def test_projection_matches_rendered_blobs(size):
    """Centroids of small rendered spheres equal cameras.project() pixels within 1 px, for several external
    configs and the hand camera; the depth at the blob equals the projected depth minus the radius."""
    height, width = size
    radius = 0.02
    points = np.array([[0.5, 0.0, 0.0], [0.35, -0.15, 0.05], [0.62, 0.16, 0.2]])
    colors = np.eye(3)
    m = _sphere_model(points, colors, radius)
    state = np.zeros((1, mujoco.mj_stateSize(m, render.STATE_SPEC)))
    configs = [BASELINE, CANONICAL[1], CANONICAL[5], *cameras.sample_camera_configs(3, 2)]
    with render.Renderer(m, height, width, depth=True, max_batch=1, max_cameras=len(configs)) as r:
        out = r.render(state, configs)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    hand = m.camera("hand").id
    hand_quat = np.zeros(4)
    mujoco.mju_mat2Quat(hand_quat, d.cam_xmat[hand])
    hand_pose = (d.cam_xpos[hand], hand_quat)
    views = [(out["external"][0, i], out["external_depth"][0, i], cfg.fovy, cfg.pose()) for i, cfg in
             enumerate(configs)] + [(out["hand"][0], out["hand_depth"][0], 75.0, hand_pose)]
    checked = 0
    for v, (img, depth, fovy, pose) in enumerate(views):
        px, dep = (np.asarray(a) for a in cameras.project(points, cameras.intrinsics(fovy, width, height),
                                                            cameras.extrinsics(*pose)))
        for j, color in enumerate(colors):
            if not (dep[j] > 0 and 3 <= px[j, 0] <= width - 3 and 3 <= px[j, 1] <= height - 3):
                continue  # (partly) outside the image
            f = 0.5 * height / np.tan(np.radians(fovy) / 2)
            reach = f * radius / dep
            if any(0 < dep[k] < dep[j] and np.linalg.norm(px[k] - px[j]) < reach[j] + reach[k] + 1
                   for k in range(len(points)) if k != j):
                continue  # partly hidden behind a nearer sphere
            rows, cols = np.nonzero(np.all(np.abs(img / 255.0 - color) < 0.3, axis=-1))
            assert len(rows) >= 1, (v, j, size)
            centroid = np.array([cols.mean() + 0.5, rows.mean() + 0.5])  # pixel centres at +0.5
            np.testing.assert_allclose(centroid, px[j], atol=1.0, err_msg=f"view {v} sphere {j} size {size}")
            c, rr = int(px[j, 0]), int(px[j, 1])
            assert abs(depth[rr, c] - (dep[j] - radius)) < 0.01, (v, j, depth[rr, c], dep[j])
            checked += 1
    assert checked >= 12


def test_workers_give_the_same_pixels(model, renderer):
    states = _states(model, 5)
    expected = renderer.render(states, CANONICAL[:3])
    with render.Renderer(model, 84, 84, depth=True, max_batch=8, max_cameras=8, workers=2) as r:
        assert r.workers == 2
        out = r.render(states, CANONICAL[:3])
        bigger = r.render(np.concatenate([states, states]), CANONICAL[:3])  # > max_batch: two rounds
    for k in expected:
        np.testing.assert_array_equal(out[k], expected[k])
    assert bigger["external"].shape == (10, 3, 84, 84, 3)
    np.testing.assert_array_equal(bigger["external"], renderer.render(np.concatenate([states, states]),
                                                                      CANONICAL[:3])["external"])


@pytest.mark.parametrize("workers", [1, 2])
def test_a_part_of_a_call_rendered_at_its_first_state_gets_exactly_that_calls_pixels(model, workers):
    """`first_state=k`: states k.. of a larger call, each in the tile it has there (edge pixels depend on the tile),
    across that call's rounds of max_batch states too: how one process renders its share of a meta-batch."""
    states = _states(model, 11)
    with render.Renderer(model, 48, 48, depth=True, max_batch=4, max_cameras=2, workers=workers) as r:
        whole = r.render(states, CANONICAL[:2])  # rounds of states 0-3, 4-7, 8-10
        for k, n in [(0, 11), (2, 1), (3, 6), (5, 6), (8, 3)]:
            part = r.render(states[k:k + n], CANONICAL[:2], first_state=k)
            for key in whole:
                np.testing.assert_array_equal(part[key], whole[key][k:k + n], err_msg=f"{key}, states {k}..")
        for bad in (-1, 1.5, True):
            with pytest.raises(ValueError, match=f"first_state must be an integer >= 0, got {bad!r}"):
                r.render(states[:1], CANONICAL[:2], first_state=bad)


@pytest.mark.parametrize("size, workers", [(84, 1), (84, 2), (1024, 1)])  # 1024 px: a sheet of 4 tiles, refilled
def test_views_not_drawn_are_black_and_the_others_keep_their_pixels(model, size, workers):
    """`draw` skips views (a policy that reads one camera): those come back black and cost nothing; every drawn
    view, depth included, has exactly the pixels of a call that draws all (each keeps its tile in the sheet),
    in process, in workers, and across several sheets in one call."""
    states = _states(model, 5)
    with render.Renderer(model, size, size, depth=True, max_batch=8, max_cameras=2, workers=workers) as r:
        full = r.render(states, CANONICAL[:2])
        for draw in [(False, False, True), (False, True, False), (True, False, True), (False, False, False)]:
            out = r.render(states, CANONICAL[:2], draw=draw)
            for k, view in (("external", 0), ("external", 1), ("hand", None)):
                for key in (k, f"{k}_depth"):
                    got, want = (out[key], full[key]) if view is None else (out[key][:, view], full[key][:, view])
                    if draw[2 if view is None else view]:
                        np.testing.assert_array_equal(got, want)
                    else:
                        assert not got.any()
        ext = r.render(states, CANONICAL[:2], include_hand=False, draw=(True, False))["external"]
        np.testing.assert_array_equal(ext[:, 0], r.render(states, CANONICAL[:2], include_hand=False)["external"][:, 0])
        with pytest.raises(ValueError, match=r"draw has 2 entries, but a state has 3 views \(2 external camera\(s\) "
                                             r"\+ the hand\)"):
            r.render(states, CANONICAL[:2], draw=(True, True))


def test_each_state_can_have_its_own_cameras(model, renderer):
    """(B, C, 8) camera configs: state b seen from its own C cameras (a camera drawn per episode). A view lands
    in the tile the shared-camera call would give it, so a state whose cameras equal the shared ones gets the
    same pixels, bit for bit; in worker processes too."""
    states = _states(model, 4)
    own = np.stack([cameras.stack_configs([CANONICAL[b], CANONICAL[b + 1]]) for b in range(4)])  # (4, 2, 8)
    out = renderer.render(states, own)
    assert out["external"].shape == (4, 2, 84, 84, 3) and out["external_depth"].shape == (4, 2, 84, 84)
    for b in range(4):
        shared = renderer.render(states, [CANONICAL[b], CANONICAL[b + 1]])  # every state from b's cameras
        np.testing.assert_array_equal(out["external"][b], shared["external"][b])
        np.testing.assert_array_equal(out["hand"][b], shared["hand"][b])
    assert not np.array_equal(out["external"][0, 0], out["external"][1, 0])  # the cameras differ per state
    with render.Renderer(model, 84, 84, depth=True, max_batch=3, max_cameras=2, workers=1) as local, \
            render.Renderer(model, 84, 84, depth=True, max_batch=3, max_cameras=2, workers=2) as pool:
        a, b = local.render(states, own), pool.render(states, own)  # > max_batch: two rounds of per-state cameras
    for k in out:
        np.testing.assert_array_equal(b[k], a[k])
        np.testing.assert_array_equal(a[k][:3], out[k][:3])  # the first round: the same tiles as one call
    with pytest.raises(ValueError, match="per-state camera configs for 3 states, but 4"):
        renderer.render(states, own[:3])


def test_render_batch_convenience(model, renderer):
    states = _states(model, 2)
    out = render.render_batch(states, CANONICAL[:2], model=model)
    ref = renderer.render(states, CANONICAL[:2])
    np.testing.assert_array_equal(out["external"], ref["external"])
    assert render.render_batch(states, CANONICAL[:2], model=model)["hand"].shape == (2, 84, 84, 3)


def test_hand_view_shows_fingertips_at_the_bottom(model, renderer):
    """Like robomimic's eye-in-hand view: the fingertips (dark pads) are in the bottom quarter, left and right."""
    state = _home_state(model, cube_xy=(0.62, 0.15))
    out = renderer.render(state, [])
    d = mujoco.MjData(model)
    mujoco.mj_setState(model, d, state, render.STATE_SPEC)
    mujoco.mj_forward(model, d)
    cam = model.camera(scene.HAND_CAMERA).id
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, d.cam_xmat[cam])
    tips = d.geom_xpos[[model.geom(f"panda_{s}finger_tip").id for s in ("left", "right")]]
    px, _ = cameras.project(tips, cameras.intrinsics(model.cam_fovy[cam], 84, 84),
                            cameras.extrinsics(d.cam_xpos[cam], quat))
    px = np.asarray(px)
    assert np.all((px[:, 1] > 0.75 * 84) & (px[:, 1] < 84)), px
    assert px[:, 0].min() < 30 and px[:, 0].max() > 54, px  # one on each side
    img = out["hand"][0].astype(int)
    for u, v in px.astype(int):
        assert img[min(v, 83), u].max() < 90, img[min(v, 83), u]  # dark pad, no highlight
    # Most of the view is evenly lit table (no specular blotch as with a headlight).
    table = np.median(img.reshape(-1, 3), axis=0)
    assert (np.abs(img - table).max(-1) <= 6).mean() > 0.5


def test_baseline_view_holds_the_workspace():
    corners = np.array([[x, y, z] for x in (0.3, 0.7) for y in (-0.25, 0.25) for z in (0.0, 0.3)])
    px, depth = cameras.project(corners, cameras.intrinsics(BASELINE.fovy, 84, 84),
                                cameras.extrinsics(*BASELINE.pose()))
    assert np.all(np.asarray(depth) > 0)
    assert np.all((np.asarray(px) >= 0.5) & (np.asarray(px) <= 83.5))


def test_write_render_grid(tmp_path, model):
    from mjx_visuomotor.figures import render_grid

    path = render_grid.write_render_grid(tmp_path / "grid.png", _home_state(model), size=48)
    img = np.asarray(Image.open(path))
    assert img.shape == (2 * 52 + 4, 4 * 52 + 4, 3)
    tiles = [img[4 + r * 52: 52 + r * 52, 4 + c * 52: 52 + c * 52] for r in range(2) for c in range(4)]
    assert all(t.std() > 5 for t in tiles[:7]) and len({t.tobytes() for t in tiles[:7]}) == 7


def test_errors(renderer, model):
    good = _states(model, 2)
    with pytest.raises(ValueError, match=r"\(B, 39\)"):
        renderer.render(good[:, :10], CANONICAL[:1])
    bad = good.copy()
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="state vector 1"):
        renderer.render(bad, CANONICAL[:1])
    arr = np.stack([c.as_array() for c in CANONICAL[:2]])
    arr[1, 5] = 95.0  # elevation out of range
    with pytest.raises(ValueError, match="camera config 1.*elevation"):
        renderer.render(good, arr)
    with pytest.raises(ValueError, match=r"\(C, 8\)"):
        renderer.render(good, np.zeros((2, 7)))
    with pytest.raises(ValueError, match="not a CameraConfig"):
        renderer.render(good, [BASELINE, "front"])
    with pytest.raises(NotImplementedError, match="mujoco-warp"):
        render.Renderer(model, backend="warp")
    with pytest.raises(ValueError, match="workers"):
        render.Renderer(model, workers=0)
    assert 1 <= render.renderer._resolve_workers("auto") <= 8
    r = render.Renderer(model, 32, 32, max_batch=1)
    r.close()
    r.close()
    with pytest.raises(RuntimeError, match="after close"):
        r.render(good, CANONICAL[:1])
    with render.Renderer(model, 32, 32, max_batch=1, max_cameras=1, workers=2) as r2:
        with pytest.raises(ValueError, match="max_cameras"):
            r2.render(good, CANONICAL[:2])


def test_gl_backend_choice_and_install_hint(monkeypatch):
    session = os.environ["MUJOCO_GL"]  # the platform this session renders with (conftest: EGL, else OSMesa)
    render.gl_backend.cache_clear()
    try:
        monkeypatch.setenv("MUJOCO_GL", "osmesa")
        assert render.gl_backend() == "osmesa"  # a preset MUJOCO_GL is respected, not probed
        render.gl_backend.cache_clear()
        monkeypatch.delenv("MUJOCO_GL")
        monkeypatch.setattr(render.platform, "_probe", lambda platform: f"{platform} missing")
        with pytest.raises(RuntimeError) as info:
            render.gl_backend()
        for pkg in render.DEBIAN_PACKAGES["egl"] + render.DEBIAN_PACKAGES["osmesa"]:
            assert pkg in str(info.value)
        render.gl_backend.cache_clear()
        monkeypatch.setattr(render.platform, "_probe", lambda platform: None if platform == "osmesa" else "no EGL")
        assert render.gl_backend() == "osmesa"
        assert os.environ["MUJOCO_GL"] == "osmesa"
    finally:
        render.gl_backend.cache_clear()
        monkeypatch.setenv("MUJOCO_GL", session)
        render.gl_backend()


def test_probe_finds_a_working_platform():
    errors = {p: render.platform._probe(p) for p in ("egl", "osmesa")}
    assert None in errors.values(), errors


def test_camera_config_changes_need_no_recompile(renderer, model):
    """Moving a camera is a parameter of the call: pixels change, no model is edited or recompiled."""
    state = _states(model, 1)
    moved = dataclasses.replace(BASELINE, azimuth=70.0)
    a = renderer.render(state, [BASELINE])["external"]
    b = renderer.render(state, [moved])["external"]
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(renderer.render(state, [BASELINE])["external"], a)


def test_renderer_renders_from_its_own_copy_and_leaves_the_callers_model_alone():
    m = copy.deepcopy(scene.build_model())
    before = scene.model_hash(m)  # every array, size and option (offwidth/offheight, cam_pos, ... included)
    state = _states(m, 2)
    with render.Renderer(m, 48, 48, max_batch=2, max_cameras=2, depth=True) as r:
        first = r.render(state, CANONICAL[:2])
        assert r._local.model is not m  # noqa: SLF001
        assert scene.model_hash(m) == before, "rendering edited the caller's model"
        assert (m.vis.global_.offwidth, m.vis.global_.offheight) == (640, 480)
        # Recolour the cube and widen the hand camera in the caller's model: this renderer does not see it ...
        m.mat_rgba[m.material("cube_red").id] = [0.1, 0.2, 0.9, 1.0]
        m.cam_fovy[m.camera(scene.HAND_CAMERA).id] += 20.0
        again = r.render(state, CANONICAL[:2])
    for k in first:
        np.testing.assert_array_equal(again[k], first[k])
    # ... while a renderer built from the edited model does (so the check above can fail).
    with render.Renderer(m, 48, 48, max_batch=2, max_cameras=2) as r:
        edited = r.render(state, CANONICAL[:2])
    assert not np.array_equal(edited["external"], first["external"])
    assert not np.array_equal(edited["hand"], first["hand"])


_OSMESA_CHILD = """
import os, sys
import numpy as np
from mjx_visuomotor import render
from mjx_visuomotor.sim import scene
assert "MUJOCO_GL" not in os.environ
platform = render.gl_backend()  # EGL is hidden from this process: the automatic choice must fall back
assert platform == "osmesa" and os.environ["MUJOCO_GL"] == "osmesa", platform
with render.Renderer(scene.build_model(), 84, 84, max_batch=8, max_cameras=8, depth=True) as r:
    assert type(r._local._gl).__module__ == "mujoco.osmesa", type(r._local._gl)
    out = r.render(np.load(sys.argv[1]), np.load(sys.argv[2]))
np.savez(sys.argv[3], **out)
"""


def test_osmesa_fallback_renders_the_same_pixels(tmp_path, model, renderer):
    """README: without EGL, rendering falls back to OSMesa (`libosmesa6`). A fresh process whose EGL finds no
    driver (libglvnd's vendor list pointed at nothing) must pick OSMesa, render a batch, and give the pixels
    of this process's platform (measured: identical, both are Mesa's llvmpipe). Skipped where OSMesa itself
    cannot create a context (probed as `render.gl_backend` probes it): README needs EGL or OSMesa, not both."""
    import subprocess
    import sys

    error = render.platform._probe("osmesa")
    if error is not None:
        pytest.skip(f"OSMesa is not available here (install {' '.join(render.DEBIAN_PACKAGES['osmesa'])}, which "
                    f"provides libOSMesa.so): its probe failed with {error}")
    states = _states(model, 3)
    configs = np.stack([c.as_array() for c in CANONICAL[:4]])
    np.save(tmp_path / "states.npy", states)
    np.save(tmp_path / "configs.npy", configs)
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.update(__EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "no_egl_vendor.json"), JAX_COMPILATION_CACHE_DIR="")
    res = subprocess.run([sys.executable, "-c", _OSMESA_CHILD, str(tmp_path / "states.npy"),
                          str(tmp_path / "configs.npy"), str(tmp_path / "osmesa.npz")],
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    osmesa = dict(np.load(tmp_path / "osmesa.npz"))
    assert osmesa["external"].shape == (3, 4, 84, 84, 3) and osmesa["hand"].shape == (3, 84, 84, 3)
    assert osmesa["external"].dtype == np.uint8 and osmesa["hand_depth"].shape == (3, 84, 84)
    for k in ("external", "hand"):
        assert min(img.std() for img in osmesa[k].reshape(-1, 84, 84, 3)) > 10, f"{k}: a blank image"
    here = renderer.render(states, configs)  # same layout: max_batch 8, 4 cameras + hand per state
    for k in here:
        np.testing.assert_array_equal(osmesa[k], here[k], err_msg=f"{k}: OSMesa vs {render.gl_backend()}")


def test_an_interrupted_close_still_unlinks_the_shared_memory_and_stops_the_workers(model, monkeypatch):
    """A second Ctrl-C while the pool waits for its workers to exit raises inside close(): the blocks are unlinked
    and the workers killed all the same (before, the blocks stayed in /dev/shm until the resource tracker
    warned of them at shutdown)."""
    import subprocess

    r = render.Renderer(model, 32, 32, max_batch=2, max_cameras=1, workers=2)
    r.render(_states(model, 2), CANONICAL[:1])
    pool = r._pool  # noqa: SLF001 - what close() must clean up
    names = [b.name for b in pool._blocks.values()]  # noqa: SLF001
    procs = list(pool._procs)  # noqa: SLF001
    assert len(names) == 3 and len(procs) == 2
    real_wait = subprocess.Popen.wait

    def interrupted_wait(self, timeout=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(subprocess.Popen, "wait", interrupted_wait)
    with pytest.raises(KeyboardInterrupt):
        r.close()
    monkeypatch.setattr(subprocess.Popen, "wait", real_wait)
    for p in procs:
        assert p.wait(timeout=10) is not None  # killed, not left running
    if os.path.isdir("/dev/shm"):
        assert not [n for n in names if os.path.exists(f"/dev/shm/{n.lstrip('/')}")]
    from multiprocessing import shared_memory

    for n in names:
        with pytest.raises(FileNotFoundError):
            shared_memory.SharedMemory(name=n)
