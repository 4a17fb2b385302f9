"""`mjxv` through its installed entry point: help, validation before any work, exit codes, cameras, info, Ctrl-C.

Exit codes: 2 refused command line, 1 runtime failure (missing/invalid files), 130 interrupted. Real runs are
tiny (1-2 episodes, 48 px, one render process, the C backend).
"""

import importlib.metadata
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import mjx_visuomotor
from mjx_visuomotor import cameras, cli, data
from mjx_visuomotor.commands import datasets, flags

MJXV = pathlib.Path(sys.executable).parent / "mjxv"
REPO = pathlib.Path(__file__).resolve().parents[1]
SMALL = ["--size", "48", "--workers", "1", "--backend", "mujoco"]
CAM_A, CAM_B = "50,30,0.9,50", "90,30,0.9,50"


def mjxv(*args, cwd=None, timeout=120):
    """Run the entry point; return (returncode, stdout, stderr)."""
    out = subprocess.run([str(MJXV), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=timeout)
    return out.returncode, out.stdout, out.stderr


@pytest.fixture
def run(capsys, monkeypatch):
    """`mjxv ARGS` in this process (`cli.main`, what the entry point calls): (returncode, stdout, stderr). The real
    runs below use it; the entry point itself is exercised by --help, --version, the no-JAX refusals and Ctrl-C."""

    def call(*args, cwd=None):
        if cwd is not None:
            monkeypatch.chdir(cwd)
        rc = cli.main([str(a) for a in args])
        out, err = capsys.readouterr()
        return rc, out, err

    return call


def look_at(az, el, dist, fovy, size=48) -> dict:
    c = cameras.CameraConfig(target=cameras.WORKSPACE_CENTER, distance=dist, azimuth=az, elevation=el, fovy=fovy)
    return {**c.to_dict(), "height": size, "width": size}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """One episode, two custom cameras, collected into data/ of a folder where data/ does not exist yet."""
    root = tmp_path_factory.mktemp("fresh")
    rc, out, err = mjxv("collect", "--canonical", "--episodes", "1", "--camera", CAM_A, "--camera", CAM_B,
                           *SMALL, "--out", "data/demos.hdf5", cwd=root)
    assert rc == 0, err
    assert json.loads(out)["episodes"] == 1
    return root / "data" / "demos.hdf5"


# ---- help, defaults, version ---------------------------------------------------------------------------
def test_help_lists_every_command_with_an_example():
    rc, out, _ = mjxv("--help")
    assert rc == 0
    for name, examples in cli.EXAMPLES.items():
        assert name in out and examples[0] in out
    assert set(cli.EXAMPLES) == {"scene", "expert", "collect", "rerender", "info", "export", "render-grid",
                                 "train-baseline", "evaluate", "meta-train", "adapt", "reproduce", "view"}


def _subparsers():
    parser = cli.build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, cli.argparse._SubParsersAction)]
    return action.choices


@pytest.mark.parametrize("name", list(cli.EXAMPLES))
def test_every_option_has_help_a_default_and_the_command_an_example(name, run):
    sub = _subparsers()[name]
    formatter = cli._Formatter(name)
    for action in sub._actions:
        assert action.help, f"{name} {action.dest}: no help"
        if action.option_strings and action.nargs != 0 and action.dest != "help" and not action.required:
            assert "default" in formatter._get_help_string(action), f"{name} {action.dest}: default not shown"
    rc, out, _ = run(name, "--help")
    assert rc == 0
    assert sub.description in " ".join(out.split()) and "\nexample" in out
    assert all(e in out for e in cli.EXAMPLES[name])
    assert out.count("(default:") >= sum(1 for a in sub._actions if a.option_strings and a.nargs != 0
                                         and a.dest != "help" and not a.required)


def test_collect_help_shows_the_actual_defaults(run):
    out = run("collect", "--help")[1]
    flat = " ".join(out.split())
    for text in ("(default: 84)", "(default: data/demos.hdf5)", "(default: auto)", "(default: canonical)",
                 "(default: 6)", "(default: 0.0)"):
        assert text in flat


def test_version():
    rc, out, _ = mjxv("--version")
    assert rc == 0
    assert out.strip() == f"mjxv {mjx_visuomotor.__version__}"
    assert mjx_visuomotor.__version__ == importlib.metadata.version("mjx-visuomotor")


@pytest.mark.parametrize("argv", [["collect", "--workers", "0"], ["collect", "--size", "10"],
                                  ["collect", "--noise", "0.5"], ["collect", "--camera", "0,95,1,50"],
                                  ["train-baseline", "--epochs", "0"], ["reproduce", "--heldout-cameras", "0"],
                                  ["adapt", "--camera", "-2,38,0.765,55", "--arm", "maml", "--baseline", "x"],
                                  ["meta-train", "--baseline", "x", "--inner-lr", "0"]])
def test_bad_flags_are_refused_without_importing_jax(argv):
    """Every flag's range is checked by its flags class, before JAX (seconds to import) is loaded: the refusal
    is immediate (benchmarks/cli_refusal.py times it)."""
    code = (f"import sys; from mjx_visuomotor import cli; rc = cli.main({argv!r}); "
            "print(rc, 'jax' in sys.modules, file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stderr.split()[-2:] == ["2", "False"], out.stderr


# ---- usage errors (exit 2) found before any work ----------------------------------------------------------
CHEAP_USAGE_ERRORS = [
    (["collect", "--workers", "0"], "mjxv collect: error: --workers must be >= 1 or 'auto', got 0"),
    (["meta-train", "--baseline", "x", "--rates-lr", "0.1"], "--rates-lr 0.1 applies only with --learn-inner-lr"),
    (["meta-train", "--baseline", "x", "--rates-lr", "0", "--learn-inner-lr"], "--rates-lr must be > 0, got 0.0"),
    (["collect", "--workers", "many"], "--workers: must be an integer >= 1 or 'auto', got 'many'"),
    (["collect", "--round", "-1"], "--round must be >= 0, got -1"),
    (["collect", "--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["expert", "--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["collect", "--seed", "-1"], "--seed must be >= 0 and <= 4294967295, got -1"),
    (["collect", "--seed", str(2**32)], "--seed must be >= 0 and <= 4294967295"),
    (["collect", "--size", "0"], "--size must be >= 32 and <= 512, got 0"),
    (["collect", "--size", "513"], "--size must be >= 32 and <= 512, got 513"),
    (["collect", "--noise", "0.5"], "--noise must be >= 0 and <= 0.1, got 0.5"),
    (["collect", "--noise", "nan"], "--noise must be a finite number, got nan"),
    (["collect", "--camera", "50,30,0.9,5"], "--camera: 50,30,0.9,5: CameraConfig.fovy must be in [20.0, 100.0]"),
    (["collect", "--camera", "50,-30,0.9,50"], "--camera: 50,-30,0.9,50: CameraConfig: camera position"),
    (["collect", "--canonical", "--episodes", "21"], "N <= 20; got 21"),
    (["expert", "--canonical", "--episodes", "21"], "N <= 20; got 21"),
    (["render-grid", "--size", "0"], "--size must be >= 32 and <= 512, got 0"),
    (["collect", "--backend", "bullet"], "invalid choice: 'bullet'"),
    (["collect", "--cameras", "fancy"], "invalid choice: 'fancy'"),
    (["collect", "--cameras", "canonical", "--n-cameras", "3"], "--n-cameras applies only to --cameras sampled"),
    (["collect", "--n-cameras", "3"], "--n-cameras applies only to --cameras sampled, not to --cameras canonical"),
    (["collect", "--camera", CAM_A, "--n-cameras", "2"], "--n-cameras applies only to --cameras sampled"),
    (["collect", "--cameras", "sampled", "--n-cameras", "0"], "--n-cameras must be >= 1 and <= 1000, got 0"),
    (["collect", "--camera", CAM_A, "--cameras", "baseline"], "not allowed with argument"),
    (["collect", "--camera", "50,30"], "--camera: expected az,el,dist,fovy"),
    (["collect", "--camera", "50,30,far,50"], "got '50,30,far,50'"),
    (["collect", "--append", "--overwrite"], "--append and --overwrite contradict each other"),
    (["rerender", "in.hdf5", "--out", "x.hdf5", "--cameras", "baseline", "--n-cameras", "2"], "--n-cameras"),
    (["scene", "--bogus"], "unrecognized arguments: --bogus"),
    ([], "required: COMMAND"),
]


@pytest.mark.parametrize("argv,message", CHEAP_USAGE_ERRORS, ids=[" ".join(a) for a, _ in CHEAP_USAGE_ERRORS])
def test_usage_errors_exit_2_at_once(tmp_path, argv, message, run):
    out_flag = {"collect": ["--out", tmp_path / "out.hdf5"], "render-grid": ["--out", tmp_path / "g.png"]}
    rc, out, err = run(*argv, *out_flag.get(argv[0] if argv else "", []), cwd=tmp_path)
    assert rc == 2, err
    assert message in err and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("mjxv")
    assert list(tmp_path.iterdir()) == [] and out == ""


def test_existing_outputs_are_never_replaced_without_overwrite(tmp_path, dataset, run):
    old = tmp_path / "old.bin"
    old.write_bytes(b"precious")
    for argv in (["collect", "--out", old], ["collect", "--out", old, *SMALL, "--camera", CAM_A],
                 ["scene", "--out", old], ["render-grid", "--out", old], ["rerender", dataset, "--out", old]):
        rc, _, err = run(*argv)
        assert rc == 2 and f"{old} exists; pass --overwrite to replace it" in err, (argv, err)
    assert old.read_bytes() == b"precious"
    # `mjxv scene` and `mjxv render-grid` default to files committed under assets/
    for name, default in (("scene", "assets/pick_place_scene.xml"), ("render-grid", "assets/render_grid.png")):
        assert (REPO / default).exists()
        rc, _, err = run(name, cwd=REPO)
        assert rc == 2 and f"{default} exists; pass --overwrite" in err
    rc, _, err = run("rerender", dataset, "--out", dataset, "--overwrite")
    assert rc == 2 and "is the source file" in err


# ---- runtime errors (exit 1): missing, invalid or unwritable files --------------------------------------
def test_missing_invalid_and_unwritable_files_exit_1_with_one_line(tmp_path, run):
    blocker = tmp_path / "file.txt"
    blocker.write_text("a regular file, not a folder")
    garbage = tmp_path / "garbage.hdf5"
    garbage.write_bytes(b"not hdf5 at all")
    cases = [
        (["collect", "--append", "--out", tmp_path / "missing.hdf5"], "missing.hdf5: no such dataset to append to"),
        (["collect", "--append", "--out", garbage], "not an HDF5 file"),
        (["info", tmp_path / "missing.hdf5"], "missing.hdf5: no such dataset"),
        (["info", garbage], "not an HDF5 file"),
        (["info", tmp_path], "not a regular file"),
        (["rerender", tmp_path / "missing.hdf5", "--out", tmp_path / "r.hdf5"], "no such dataset to re-render"),
        (["collect", "--cameras-file", tmp_path / "missing.json", "--out", tmp_path / "o.hdf5"],
         "missing.json: no such file"),
        (["scene", "--out", blocker / "scene.xml"],
         f"cannot create the output folder {blocker}: {blocker} is not a folder"),
        (["scene", "--out", "/proc/mjxv-test/scene.xml"], "cannot create the output folder /proc/mjxv-test"),
        (["scene", "--out", "/proc/scene.xml"], "cannot write files in the output folder /proc"),
    ]
    for argv, message in cases:
        rc, _, err = run(*argv)
        assert rc == 1, (argv, err)
        assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt", "garbage.hdf5"]


@pytest.fixture
def no_work(monkeypatch):
    """Make every entry into real work fail the test: validation must finish before any of these is called."""
    from mjx_visuomotor import collect
    from mjx_visuomotor.figures import render_grid
    from mjx_visuomotor.sim import env as envm, scene

    def forbidden(*args, **kwargs):
        raise AssertionError("work started before the arguments were validated")

    for module, name in ((collect, "collect"), (collect, "rerender"), (envm, "make_env"), (envm, "rollout"),
                         (render_grid, "write_render_grid"), (scene, "write_mjcf")):
        monkeypatch.setattr(module, name, forbidden)


def test_values_checked_by_the_library_configs_are_refused_before_any_work(tmp_path, dataset, no_work, capsys, run):
    """Camera files, append compatibility, sizes against the source: exit 2, nothing run (the flags' own ranges are
    in CHEAP_USAGE_ERRORS)."""
    out = tmp_path / "out" / "o.hdf5"
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "empty.json").write_text("[]")
    (tmp_path / "badcam.json").write_text(json.dumps([{**look_at(50, 30, 0.9, 50), "fovy": 150}]))
    (tmp_path / "hand_only.json").write_text(json.dumps({"hand": {"type": "eye_in_hand", "height": 48}}))
    appendable = tmp_path / "append.hdf5"
    shutil.copy(dataset, appendable)
    cases = [
        (["rerender", dataset, "--size", "16"], "--size must be >= 32 and <= 512, got 16"),
        (["collect", "--cameras-file", tmp_path / "bad.json"], "bad.json: not valid JSON"),
        (["collect", "--cameras-file", tmp_path / "empty.json"], "no external camera configs"),
        (["collect", "--cameras-file", tmp_path / "badcam.json"], "entry [0]: CameraConfig.fovy must be in"),
        (["collect", "--cameras-file", tmp_path / "hand_only.json"], "no external camera configs"),
        (["collect", "--append", "--camera", CAM_A, *SMALL], "--append: "),  # the file has two cameras
        (["collect", "--append", "--camera", CAM_A, "--camera", CAM_B, "--size", "64"], "--append: "),
        (["collect", "--append", "--camera", CAM_B, "--camera", CAM_A, "--size", "48"], "--append: "),
    ]
    for argv, message in cases:
        dest = appendable if "--append" in argv else out.with_suffix(".png" if argv[0] == "render-grid" else ".hdf5")
        rc = cli.main([*map(str, argv), "--out", str(dest)] if argv[0] != "expert" else list(map(str, argv)))
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        assert message in err, (argv, err)
    assert not out.parent.exists()  # no output folder is made for a refused command
    # a flag's range through the entry point, without output
    rc, _, err = run("render-grid", "--size", "0", "--out", out.with_suffix(".png"))
    assert rc == 2 and "--size must be >= 32" in err and not out.parent.exists()


def test_an_unwritable_output_folder_is_found_before_any_work(tmp_path, no_work, capsys):
    blocker = tmp_path / "file.txt"
    blocker.write_text("")
    assert cli.main(["collect", "--episodes", "1", "--camera", CAM_A, "--out", str(blocker / "o.hdf5")]) == 1
    assert "is not a folder" in capsys.readouterr().err


def test_cameras_from_json_accepts_lists_objects_and_dataset_attributes():
    a, b = look_at(50, 30, 0.9, 50), look_at(90, 30, 0.9, 50)
    want = [cameras.CameraConfig.from_dict({k: v for k, v in d.items() if k not in ("height", "width")})
            for d in (a, b)]
    assert datasets.cameras_from_json([a, b], "x") == want
    # a dataset's camera_configs: sorted keys put external_10 before external_2, and a "hand" entry to skip
    attr = {"external_10": b, "external_2": a, "hand": {"type": "eye_in_hand", "mjcf_camera": "hand"}}
    assert datasets.cameras_from_json(attr, "x") == want
    assert datasets.cameras_from_json({"left": b, "right": a}, "x") == want[::-1]
    with pytest.raises(flags.FlagError, match="entry right: CameraConfig.from_dict: unknown keys"):
        datasets.cameras_from_json({"right": {**a, "zoom": 2}}, "x")


# ---- real runs ------------------------------------------------------------------------------------------
def test_collect_with_custom_cameras_stores_their_configs(dataset):
    info = data.validate_dataset(dataset)
    assert info.num_episodes == 1 and info.image_shapes["external_0"] == (48, 48, 3)
    assert info.camera_configs["external_0"] == look_at(50, 30, 0.9, 50)
    assert info.camera_configs["external_1"] == look_at(90, 30, 0.9, 50)
    assert info.env_args["backend"] == "mujoco"


def test_info_summarises_a_dataset(dataset, run):
    rc, out, err = run("info", dataset)
    assert rc == 0, err
    text = " ".join(out.split())
    for part in ("episodes 1 (80 samples)", "success rate 100.0% (1/1)", "rounds 0: 1 episode",
                 "backend mujoco, 80 steps at 20 Hz", "cameras 3",
                 "external_0 48x48 az 50 el 30 dist 0.9 fovy 50 roll 0 target (0.5, 0, 0)",
                 "external_1 48x48 az 90", "hand 48x48 eye_in_hand", f"({dataset.stat().st_size} bytes)"):
        assert part in text, part
    rc, out, _ = run("info", dataset, "--json")
    summary = json.loads(out)
    assert rc == 0 and summary["episodes"] == 1 and summary["samples"] == 80
    assert summary["bytes_on_disk"] == dataset.stat().st_size
    assert [c["command"] for c in summary["commands"]] == ["collect"]
    assert (f"written by mjxv collect --episodes 1 --canonical --camera {CAM_A} --camera {CAM_B} --size 48 --backend "
            "mujoco --workers 1") in text


def test_rerender_with_a_cameras_file_in_the_dataset_format(tmp_path, dataset, run):
    src_configs = data.validate_dataset(dataset).camera_configs
    cams = tmp_path / "cams.json"
    cams.write_text(json.dumps(src_configs))  # includes the "hand" entry and height/width
    rc, _, err = run("rerender", dataset, "--cameras-file", cams, "--workers", "1", "--out", tmp_path / "r.hdf5")
    assert rc == 0, err
    assert data.validate_dataset(tmp_path / "r.hdf5").camera_configs == src_configs


def test_expert_canonical_episodes_takes_the_first_n(run):
    rc, out, err = run("expert", "--canonical", "--episodes", "2", "--backend", "mujoco")
    assert rc == 0, err
    summary = json.loads(out)
    assert summary["episodes"] == 2 and summary["control_steps"] == 160


def test_append_with_the_files_cameras(tmp_path, dataset, run):
    path = tmp_path / "a.hdf5"
    shutil.copy(dataset, path)
    rc, _, err = run("collect", "--append", "--episodes", "1", "--round", "1", "--seed", "5",
                         "--cameras-file", dataset, *SMALL, "--out", path)
    assert rc == 0, err
    info = data.validate_dataset(path)
    assert info.num_episodes == 2 and info.rounds == (0, 1)


def test_append_of_sampled_configs_continues_the_seeds_sequence(tmp_path, run):
    """An append with the same --seed adds NEW object configurations (ids continue), not copies of the first."""
    from mjx_visuomotor.sim import objects

    path = tmp_path / "s.hdf5"
    for extra in ([], ["--append"]):
        rc, _, err = run("collect", "--episodes", "1", "--seed", "5", "--cameras", "baseline", *SMALL,
                             "--out", path, *extra)
        assert rc == 0, err
    first, second = data.read_episode(path, 0), data.read_episode(path, 1)
    assert (first.object_config_id, second.object_config_id) == (0, 1)
    want = objects.sample_object_configs(5, 2)
    assert list(second.object_config.values()) == pytest.approx(list(want[1]))
    assert not np.array_equal(first.states, second.states)


def test_ctrl_c_stops_promptly_and_leaves_the_old_output(tmp_path, dataset):
    """SIGINT to the whole process group, as a terminal sends it, render workers included."""
    out = tmp_path / "demos.hdf5"
    shutil.copy(dataset, out)
    before = out.read_bytes()
    proc = subprocess.Popen([str(MJXV), "collect", "--canonical", "--episodes", "20", "--cameras", "canonical",
                             "--size", "48", "--workers", "2", "--backend", "mujoco", "--overwrite", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    temp = data.atomic.temp_prefix(out)
    deadline = time.monotonic() + 90
    while not any(p.name.startswith(temp) for p in tmp_path.iterdir()):  # the writer has started
        assert proc.poll() is None, "".join(err)
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    rc = proc.wait(timeout=60)  # it stops at the next safe point, not after the 20 episodes
    reader.join(5)
    assert rc == 130, "".join(err)
    assert f"mjxv collect: interrupted; {out} left unchanged" in "".join(err)
    assert "Traceback" not in "".join(err) and "KeyboardInterrupt" not in "".join(err)
    assert out.read_bytes() == before
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(temp)]


def test_an_objects_file_is_validated_entry_by_entry_before_any_work(tmp_path, no_work, capsys, run):
    """Unreachable, overlapping, NaN, malformed or unknown-key object configurations: exit 2, naming the entry."""
    good = {"cube_x": 0.45, "cube_y": -0.1, "cube_yaw": 0.2, "target_x": 0.58, "target_y": 0.12}
    files = {
        "off_table.json": [good, {**good, "cube_x": 0.9}],
        "overlap.json": [{**good, "target_x": 0.46, "target_y": -0.09}],
        "nan.json": [[0.45, -0.1, "NaN", 0.58, 0.12]],
        "short.json": [[0.45, -0.1, 0.2]],
        "typo.json": [{**{k: v for k, v in good.items() if k != "cube_yaw"}, "cube_yw": 0.2}],
        "yaw.json": {"object_configs": [{**good, "cube_yaw": 1.5}]},
        "empty.json": [],
        "scalar.json": 3,
    }
    for name, obj in files.items():
        (tmp_path / name).write_text(json.dumps(obj))
    (tmp_path / "bad.json").write_text("[{")
    np.save(tmp_path / "wide.npy", np.zeros((2, 6)))
    cases = [
        ("off_table.json", "entry 1: object config field cube_x=0.9000 is unreachable: must be in [0.38, 0.62] m"),
        ("overlap.json", "entry 0: object config overlaps: cube (0.450, -0.100) is within"),
        ("nan.json", "entry 0: expected 5 numbers"),
        ("short.json", "entry 0: expected 5 numbers ['cube_x', 'cube_y', 'cube_yaw', 'target_x', 'target_y']"),
        ("typo.json", "entry 0: unknown key(s) ['cube_yw']; missing ['cube_yaw']"),
        ("yaw.json", "entry 0: object config field cube_yaw=1.5000 must be in [-0.5236, 0.5236] rad"),
        ("empty.json", "holds no object configs"),
        ("scalar.json", "expected a JSON list of object configs"),
        ("bad.json", "not readable JSON"),
        ("wide.npy", "expected a numeric (N, 5) array"),
        ("missing.json", "no such file"),
    ]
    out = tmp_path / "out" / "o.hdf5"
    for name, message in cases:
        rc = cli.main(["collect", "--objects-file", str(tmp_path / name), "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and "--objects-file: " in err and message in err, (name, err)
    np.save(tmp_path / "two.npy", np.array([list(good.values())] * 2))
    rc = cli.main(["collect", "--objects-file", str(tmp_path / "two.npy"), "--episodes", "3", "--out", str(out)])
    assert rc == 2 and "holds only 2 object configurations" in capsys.readouterr().err
    rc, _, err = run("collect", "--objects-file", tmp_path / "two.npy", "--canonical", "--out", out)
    assert rc == 2 and "not allowed with argument" in err
    assert not out.parent.exists()


def test_collect_from_an_objects_file_records_those_configurations(tmp_path, run):
    rows = [[0.40, 0.15, -0.3, 0.60, -0.15], [0.55, -0.18, 0.0, 0.40, 0.10]]
    (tmp_path / "oc.json").write_text(json.dumps(rows))
    path = tmp_path / "d.hdf5"
    rc, _, err = run("collect", "--objects-file", tmp_path / "oc.json", "--episodes", "1", "--cameras",
                         "baseline", *SMALL, "--out", path)
    assert rc == 0, err
    info = data.validate_dataset(path)
    assert info.num_episodes == 1
    assert list(data.read_episode(path, 0).object_config.values()) == pytest.approx(rows[0])


def _arrays(path):
    ep = data.read_episode(path, 0)
    return ep.states, ep.actions, {k: v for k, v in ep.images.items()}


def test_a_dataset_records_its_invocation_and_config_collects_it_again(tmp_path, dataset, run):
    """`collect --config DATASET` re-runs the recorded invocation: the same episodes, bit for bit."""
    d = tmp_path / "d.hdf5"
    rc, _, err = run("collect", "--episodes", "1", "--seed", "3", "--noise", "0.01", "--camera", CAM_A, *SMALL,
                         "--out", d)
    assert rc == 0, err
    (cmd,) = data.read_commands(d)
    assert cmd["command"] == "collect" and cmd["args"]["seed"] == 3 and cmd["args"]["camera"] == [CAM_A]
    again = tmp_path / "again.hdf5"
    rc, _, err = run("collect", "--config", d, "--out", again)
    assert rc == 0, err
    for a, b in zip(_arrays(d)[:2], _arrays(again)[:2]):
        np.testing.assert_array_equal(a, b)
    assert all(np.array_equal(v, _arrays(again)[2][k]) for k, v in _arrays(d)[2].items())
    assert data.read_commands(again)[0]["args"] == cmd["args"]
    # a flag overrides; a camera flag replaces the saved camera choice; appends are recorded, not re-run
    rc, _, err = run("collect", "--config", d, "--camera", CAM_B, "--seed", "4", "--out", tmp_path / "b.hdf5")
    assert rc == 0, err
    args_b = data.read_commands(tmp_path / "b.hdf5")[0]["args"]
    assert args_b["camera"] == [CAM_B] and args_b["seed"] == 4 and args_b["noise"] == 0.01
    rc, _, err = run("collect", "--append", "--episodes", "1", "--seed", "3", "--camera", CAM_A, *SMALL,
                         "--out", d)
    assert rc == 0, err
    assert [c["args"]["append"] for c in data.read_commands(d)] == [False, True]
    rc, _, err = run("collect", "--config", d, "--out", tmp_path / "c.hdf5")
    assert rc == 0 and data.validate_dataset(tmp_path / "c.hdf5").num_episodes == 1
    # rerender records its own invocation after the source's; --config re-renders the same way
    r = tmp_path / "r.hdf5"
    rc, _, err = run("rerender", again, "--camera", CAM_B, "--workers", "1", "--out", r)
    assert rc == 0, err
    assert [c["command"] for c in data.read_commands(r)] == ["collect", "rerender"]
    rc, _, err = run("rerender", "--config", r, "--out", tmp_path / "r2.hdf5")
    assert rc == 0, err
    assert all(np.array_equal(v, _arrays(tmp_path / "r2.hdf5")[2][k]) for k, v in _arrays(r)[2].items())


def test_config_files_that_cannot_be_rerun_are_named(tmp_path, dataset, no_work, capsys):
    import h5py

    old = tmp_path / "old.hdf5"
    shutil.copy(dataset, old)
    with h5py.File(old, "r+") as f:
        del f["data"].attrs[data.ATTR_COMMANDS]
    bad = tmp_path / "bad.hdf5"
    shutil.copy(dataset, bad)
    with h5py.File(bad, "r+") as f:
        f["data"].attrs[data.ATTR_COMMANDS] = json.dumps([{"command": "collect", "args": {"sead": 1}}])
    (tmp_path / "notes.json").write_text("[")
    out = tmp_path / "out" / "o.hdf5"
    cases = [
        (["collect", "--config", old], "records no `mjxv collect` invocation"),
        (["rerender", "--config", dataset], "records no `mjxv rerender` invocation (it records ['collect']"),
        (["collect", "--config", bad], "unknown field(s) ['sead'] for mjxv collect"),
        (["collect", "--config", tmp_path / "notes.json"], "not readable JSON"),
        (["collect", "--config", tmp_path / "none.hdf5"], "no such file (for mjxv collect: a dataset it wrote)"),
        (["rerender", "--out", out], "give the dataset to re-render (SRC), or --config"),
    ]
    for argv, message in cases:
        rc = cli.main([*map(str, argv), *([] if "--out" in argv else ["--out", str(out)])])
        err = capsys.readouterr().err
        assert rc == 2 and message in err, (argv, err)
    assert not out.parent.exists()


# ---- one typed config per command: the parser is generated from it --------------------------------------------
@pytest.mark.parametrize("name", list(cli.EXAMPLES))
def test_each_parser_is_generated_from_its_frozen_config(name, monkeypatch):
    """The options are exactly the config's fields, in order; parsing gives a frozen, typed config back."""
    import dataclasses

    monkeypatch.setenv("DISPLAY", ":0")  # view checks for a display with its flags

    config_class = flags.COMMANDS[name]
    sub = _subparsers()[name]
    dests = [a.dest for a in sub._actions if a.dest != "help"]
    assert dests == [f.name for f in dataclasses.fields(config_class)]
    assert sub.description == flags.description(config_class)
    argv = {"rerender": ["src.hdf5", "--out", "x.hdf5"], "info": ["f.hdf5"], "evaluate": ["--checkpoint", "runs/r"],
            "export": ["f.hdf5", "--format", "lerobot", "--out", "x"], "view": ["f.hdf5"],
            "meta-train": ["--baseline", "runs/b"], "adapt": ["--camera", "1", "--meta", "runs/m"]}.get(name, [])
    config = flags.from_namespace(config_class, sub.parse_args(argv))
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.overwrite = True  # a frozen config takes no assignment at all
    given = {a[2:].replace("-", "_") for a in argv if a.startswith("--")} | {"src", "file"}  # and the positionals
    for f in dataclasses.fields(config_class):
        if f.default is not dataclasses.MISSING and f.name not in given:
            assert getattr(config, f.name) == f.default, f.name


def test_repeated_and_typed_flags_parse_into_the_config():
    sub = _subparsers()["collect"]
    config = flags.from_namespace(flags.CollectFlags, sub.parse_args(
        ["--camera", CAM_A, "--camera", CAM_B, "--size", "48", "--workers", "2", "--noise", "0.01", "--out", "a.h5"]))
    assert [c.raw for c in config.camera] == [CAM_A, CAM_B] and isinstance(config.camera, tuple)
    assert config.camera[1].values == (90.0, 30.0, 0.9, 50.0)
    assert (config.size, config.workers, config.noise, config.out) == (48, 2, 0.01, pathlib.Path("a.h5"))
    saved = flags.saved(config)
    assert "out" not in saved and saved["camera"] == [CAM_A, CAM_B]
    r = flags.from_namespace(flags.ReproduceFlags, _subparsers()["reproduce"].parse_args(
        ["--episodes", "5,10", "--resume"]))
    assert r.episodes == (5, 10) and r.resume is True
    with pytest.raises(SystemExit):
        _subparsers()["reproduce"].parse_args(["--episodes", "5,x"])


def test_command_line_of_a_saved_invocation_parses_back_to_it():
    sub = _subparsers()["collect"]
    argv = ["--episodes", "3", "--camera", CAM_A, "--camera", "90,30,0.9,50", "--size", "48", "--noise", "0.01",
            "--seed", "7", "--backend", "mujoco", "--round", "2"]
    saved = flags.saved(flags.from_namespace(flags.CollectFlags, sub.parse_args(argv)))
    line = flags.command_line("collect", saved)
    import shlex

    words = shlex.split(line)
    assert words[:2] == ["mjxv", "collect"]
    again = flags.from_namespace(flags.CollectFlags, sub.parse_args(words[2:]))
    assert flags.saved(again) == saved


def test_expert_out_records_its_config_and_config_reruns_it(tmp_path, run):
    report = tmp_path / "r" / "expert.json"
    rc, out, err = run("expert", "--episodes", "2", "--seed", "9", "--backend", "mujoco", "--out", report)
    assert rc == 0, err
    saved = json.loads(report.read_text())
    assert saved["expert"] == {"episodes": 2, "canonical": False, "objects_file": None, "backend": "mujoco", "seed": 9}
    assert saved["result"]["success_rate"] == json.loads(out)["success_rate"]
    assert saved["result"]["failed_episodes"] == []
    rc, out, err = run("expert", "--config", report, "--episodes", "1")
    assert rc == 0, err
    assert json.loads(out)["episodes"] == 1 and json.loads(out)["backend"] == "mujoco"
    for argv, message in [(["--out", report], "exists; pass --overwrite"), (["--overwrite"], "--overwrite applies to"),
                          (["--out", tmp_path / "e.txt"], "give a .json path"),
                          (["--config", tmp_path / "none.json"], "no such file (for mjxv expert: the report its --out")]:
        rc, _, err = run("expert", *argv)
        assert rc == 2 and message in err, (argv, err)


def test_render_grid_records_its_invocation_in_the_png(tmp_path, run):
    from PIL import Image

    png = tmp_path / "grid.png"
    rc, _, err = run("render-grid", "--size", "32", "--out", png)
    assert rc == 0, err
    with Image.open(png) as im:
        assert json.loads(im.text["mjxv_command"]) == {"command": "render-grid", "args": {"size": 32}}
    rc, _, err = run("render-grid", "--config", png, "--out", tmp_path / "again.png")
    assert rc == 0, err
    assert (tmp_path / "again.png").read_bytes() == png.read_bytes()
    Image.new("RGB", (4, 4)).save(tmp_path / "plain.png")
    (tmp_path / "broken.png").write_bytes(b"not a png")
    for config, message in [(tmp_path / "plain.png", "the PNG records no `mjxv render-grid` invocation"),
                            (tmp_path / "broken.png", "not a readable PNG")]:
        rc, _, err = run("render-grid", "--config", config, "--out", tmp_path / "x.png")
        assert rc == 2 and message in err, err
    assert not (tmp_path / "x.png").exists()


def test_adapt_prints_each_view_control_with_its_label_apart_from_its_value():
    """`mjxv adapt --control external:shuffled` printed 'external shuffled0.000': the label was wider than its field."""
    import re

    from mjx_visuomotor.commands.text import adapt_lines

    r = {"baseline_camera": {}, "arm": "maml", "episodes": 5, "steps": 3, "rule": "inner",
         "camera": {"azimuth": 70.0, "elevation": 35.0, "distance": 0.8, "fovy": 55.0, "roll": 0.0,
                    "target": [0.5, 0.0, 0.0]},
         "adaptation_s": 1.0, "action_accuracy": None, "closed_loop_success": None, "checkpoint": "runs/a/checkpoint",
         "controls": {"external_0_shuffled": {"success": 0.02, "ci95": [0.0, 0.1]},
                      "hand_blank": {"success": 0.5, "ci95": [0.4, 0.6]}}}
    controls = [line for line in adapt_lines(r) if line.startswith("  ")]
    assert [re.match(r"  (\w+ \w+) +(\d\.\d{3}) ", line).groups() for line in controls] == [
        ("external shuffled", "0.020"), ("hand blank", "0.500")]
    assert len({line.index("0.") for line in controls}) == 1  # one column
