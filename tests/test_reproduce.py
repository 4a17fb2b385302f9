"""`mjxv reproduce`: the study's config and data budget, its report arithmetic, and a slice of the smoke study end
to end on the session's baseline (conftest.study_run): the same saved config run again, SIGKILLed midway and
resumed, gives a byte-identical results.csv."""

from __future__ import annotations

import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import assert_wilson, study_slice

from mjx_visuomotor import cli, presets, seeding
from mjx_visuomotor.app import baseline, runs
from mjx_visuomotor.app.study import report, reproduce
from mjx_visuomotor.learn import dagger
from mjx_visuomotor.sim import objects


# --- config and data budget ---------------------------------------------------------------------------------
@pytest.mark.parametrize("field, value, words", [
    ("heldout_cameras", (0,), "heldout_cameras=(0,)"),
    ("heldout_cameras", (1, 1), "distinct"),
    ("heldout_cameras", (6,), "1 to 5"),
    ("episodes", (5, 2), "increasing"),
    ("episodes", (0, 1), ">= 1"),
    ("seeds", 0, "seeds=0"),
    ("arms", ("maml", "magic"), "magic"),
    ("scratch_rounds", 0, "scratch_rounds=0"),
])
def test_study_config_names_the_bad_value(field, value, words):
    with pytest.raises(ValueError, match="StudyConfig") as e:
        presets.study("smoke", **{field: value})
    assert words in str(e.value)


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="unknown preset 'gpu'"):
        presets.study("gpu")
    with pytest.raises(ValueError, match="unknown StudyConfig field"):
        presets.study("smoke", epochs=3)


def test_config_round_trips_through_json():
    for name in presets.names():
        cfg = presets.study(name)
        assert reproduce.config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


@pytest.mark.parametrize("n", [1, 2, 3, 5, 10, 40, 120])
@pytest.mark.parametrize("rounds", [1, 2, 6])
def test_scratch_trains_on_exactly_n_new_episodes_with_the_adaptation_arms_configs(n, rounds):
    cfg = presets.study("cpu", scratch_rounds=rounds)
    cell = reproduce.Cell(camera=2, arm="scratch", episodes=n, seed=1)
    t = reproduce.scratch_config(cfg, cell)
    assert t.total_episodes == n  # demos + DAgger rollouts: N in all
    assert t.rounds == min(rounds, n) and t.camera == reproduce.cameras.CANONICAL[2]
    assert t.eval_episodes == 0 and t.epochs == cfg.train.epochs
    # the same object configurations as the fine-tune / MAML arms' N episodes for this seed
    seed = cfg.train.seed + 1 + 4_000_037  # the adaptation stage's offset, pinned
    assert seed == seeding.stage_seed(cfg.train.seed + 1, seeding.Stage.ADAPT)
    np.testing.assert_array_equal(dagger.train_object_configs(t), objects.sample_object_configs(seed, n))


def test_plan_runs_zero_shot_then_meta_then_whole_seeds():
    cfg = presets.study("cpu")
    tasks = reproduce.plan(cfg)
    kinds = [k for k, _ in tasks]
    assert kinds[0] == "baseline" and kinds[1:7] == ["zero_shot"] * 6 and kinds[7] == "meta"
    cells = [w for k, w in tasks if k == "cell"]
    n = len(cfg.episodes)
    assert len(cells) == len(cfg.heldout_cameras) * n * 3 * cfg.seeds and len(set(cells)) == len(cells)
    assert [c.seed for c in cells[:3 * n]] == [0] * 3 * n and cells[3 * n].seed == 1  # seed-major per camera
    assert all(reproduce.task_cost(cfg, k, w) > 0 for k, w in tasks)


# --- report arithmetic on known numbers ---------------------------------------------------------------------
def _rows():
    rows = [{"camera": 0, "arm": "none", "episodes": 0, "seed": 0, "closed_loop_success": 0.8,
             "action_accuracy": 0.9}]
    table = {"scratch": {5: 0.1, 10: 0.3, 20: 0.5, 40: 0.6}, "finetune": {5: 0.5, 10: 0.7, 20: 0.78, 40: 0.8},
             "maml": {5: 0.6, 10: 0.76, 20: 0.8, 40: 0.82}}
    for cam, shift in ((1, 0.0), (2, 0.03)):
        rows.append({"camera": cam, "arm": "none", "episodes": 0, "seed": 0, "closed_loop_success": 0.1,
                     "action_accuracy": 0.4})
        for arm, by_n in table.items():
            for n, v in by_n.items():
                for seed, d in enumerate((-0.02, 0.02)):
                    rows.append({"camera": cam, "arm": arm, "episodes": n, "seed": seed,
                                 "closed_loop_success": v + d - shift, "action_accuracy": min(1, v + 0.1 + d)})
    return rows


def test_aggregate_reach_and_verdict_from_known_numbers():
    cfg = presets.study("cpu")
    rows = _rows()
    summary = report.aggregate(rows, [1, 2])
    s = next(s for s in summary if s["camera"] == 1 and s["arm"] == "maml" and s["episodes"] == 10)
    assert s["seeds"] == 2 and math.isclose(s["closed_loop_success_mean"], 0.76)
    assert math.isclose(s["closed_loop_success_min"], 0.74) and math.isclose(s["closed_loop_success_max"], 0.78)
    m = next(s for s in summary if s["camera"] == "mean" and s["arm"] == "maml" and s["episodes"] == 10)
    assert math.isclose(m["closed_loop_success_mean"], 0.745)  # cameras 1 and 2: 0.76 and 0.73
    level = report.baseline_level(rows)
    assert level["closed_loop_success"] == 0.8
    reach = report.reach_table(cfg, summary, level)
    cl = reach["1"]["closed_loop_success"]
    assert cl["episodes"] == {"scratch": None, "finetune": 20, "maml": 10}  # within 5 points of 0.80
    assert cl["maml_half_of_scratch"] is True  # scratch never within N <= 40, MAML at 10 <= 40 / 2
    assert reach["mean"]["closed_loop_success"]["episodes"]["maml"] == 20  # 0.745 at 10 is not within 0.05 of 0.80
    assert report.verdict(40, None, 40)[0] is None
    assert report.verdict(20, 20, 40)[0] is False and report.verdict(10, 20, 40)[0] is True
    assert report.verdict(None, 10, 40)[0] is False


# --- end to end ---------------------------------------------------------------------------------------------
def test_study_outputs_are_read_from_its_cells(study_run):
    rows = json.loads((study_run / "results.json").read_text())
    assert sorted((r["camera"], r["arm"]) for r in rows if r["arm"] == "none") == [(c, "none") for c in range(6)]
    arms = {r["arm"]: r for r in rows if r["arm"] != "none"}
    assert set(arms) == {"scratch", "finetune", "maml"} and all(r["episodes"] == 1 for r in arms.values())
    losses = [arms[a]["final_loss"] for a in ("scratch", "finetune", "maml")]
    assert all(math.isfinite(v) and v > 0 for v in losses) and len(set(losses)) == 3
    assert all(r["closed_loop_episodes"] == 2 for r in arms.values())
    # every cell also scores the learner against the expert's label at the states its own rollouts reached: the
    # Wilson interval of 2 episodes x 40 steps (scipy's)
    for r in rows:
        assert_wilson(r["on_policy_accuracy"], r["on_policy_lo"], r["on_policy_hi"], n=2 * 40)
        assert_wilson(r["closed_loop_success"], r["closed_loop_lo"], r["closed_loop_hi"], n=2)
    csv = (study_run / "results.csv").read_text().splitlines()
    assert csv[0] == ",".join(report.RESULT_FIELDS) and len(csv) == 1 + 6 + 3
    text = (study_run / "report.md").read_text()
    assert "Episodes needed to reach the baseline level" in text and "Cells finished: 3 of 3" in text
    assert (study_run / "figure2.png").stat().st_size > 10_000 and not (study_run / "work").exists()


def test_the_zero_shot_row_at_the_baseline_camera_is_the_baseline_runs_own_score(study_run, smoke_run):
    """One scoring path: the study's camera-0 zero-shot cell scores the baseline as training did (the same
    configurations, seed and batch sizes), so its figures equal the run's final round."""
    rows = json.loads((study_run / "results.json").read_text())
    zs = next(r for r in rows if r["arm"] == "none" and r["camera"] == 0)
    last = json.loads((smoke_run / "metrics.json").read_text())[-1]
    for k in ("closed_loop_success", "on_policy_accuracy", "action_accuracy"):
        assert zs[k] == last[k], k


def test_a_saved_config_killed_midway_then_resumed_gives_the_same_csv(smoke_run, study_run):
    """The study's saved config run again from the command line, SIGKILLed after the zero-shot stage and one
    cell, then `--resume RUN` alone: byte-identical results.csv and summary.csv (so the same seed gives the same
    file, a saved config reruns to it, and a kill loses nothing)."""
    out = smoke_run.parent / "killed"
    cmd = [sys.executable, "-m", "mjx_visuomotor.cli", "reproduce", "--config", str(study_run / "config.json"),
           "--baseline", str(smoke_run), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / "cells").glob("*.json"))) >= 7 if (out / "cells").is_dir() else False:
            break  # the zero-shot stage and one cell are done
        time.sleep(0.1)
    assert proc.poll() is None, f"the study finished before it could be killed: {proc.stderr.read().decode()[-2000:]}"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list((out / "cells").glob("*.json")))
    assert 7 <= done < 9
    assert cli.main(["reproduce", "--resume", str(out), "--no-progress"]) == 0  # its own config and baseline
    assert (out / "results.csv").read_bytes() == (study_run / "results.csv").read_bytes()
    assert (out / "summary.csv").read_bytes() == (study_run / "summary.csv").read_bytes()
    saved = json.loads((out / "config.json").read_text())["reproduce"]
    assert saved == json.loads((study_run / "config.json").read_text())["reproduce"]


# --- the command line refuses bad values before any work ----------------------------------------------------
@pytest.mark.parametrize("argv, words", [
    (["--heldout-cameras", "0"], "--heldout-cameras 0: must be distinct canonical camera indices 1 to 5"),
    (["--heldout-cameras", "1,x"], "comma-separated integers"),
    (["--episodes", "10,5"], "increasing"),
    (["--arms", "maml,nope"], "nope"),
    (["--seeds", "0"], "--seeds must be >= 1 and <= 100, got 0"),
    (["--eval-episodes", "0"], "--eval-episodes must be >= 1"),
    (["--resume", "--overwrite"], "contradict"),
])
def test_cli_refuses_bad_values(argv, words, tmp_path, capsys):
    try:
        rc = cli.main(["reproduce", "--out", str(tmp_path / "r"), *argv])
    except SystemExit as e:  # argparse's own type errors
        rc = e.code
    assert rc == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_cli_baseline_problems_are_named(smoke_run, tmp_path, capsys):
    assert cli.main(["reproduce", "--baseline", str(tmp_path / "nope"), "--out", str(tmp_path / "r")]) == 1
    assert "no such train-baseline run folder" in capsys.readouterr().err
    # a baseline trained with another TrainConfig than the preset's
    assert cli.main(["reproduce", "--preset", "cpu", "--baseline", str(smoke_run), "--out",
                     str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert "TrainConfig differs from the study's" in err and "demos: 4 vs 40" in err
    assert not (tmp_path / "r").exists()
    # a non-empty run folder needs --resume or --overwrite
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "x").write_text("x")
    assert cli.main(["reproduce", "--out", str(tmp_path / "r")]) == 2
    assert "pass --resume" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (["reproduce", "--preset", "smok"], "did you mean 'smoke'?"),
    (["reproduc"], "did you mean 'reproduce'?"),
    (["reproduce", "--preset", "cpu", "--config", "x.json"], "give --preset or --config, not both"),
    (["reproduce", "--config", "no/such/config.json"], "--config no/such/config.json: no such file"),
])
def test_cli_names_close_choices_and_config_problems(argv, words, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    assert rc == 2 and words in capsys.readouterr().err


# --- property: the study config validator accepts exactly the valid grids ----------------------------------
@settings(max_examples=200, deadline=None)
@given(cams=st.lists(st.integers(-2, 8), min_size=0, max_size=6), eps=st.lists(st.integers(-3, 200), max_size=8),
       seeds=st.integers(-2, 120))
def test_study_config_accepts_exactly_valid_values(cams, eps, seeds):
    valid = (bool(cams) and all(1 <= c <= 5 for c in cams) and len(set(cams)) == len(cams)
             and bool(eps) and all(e >= 1 for e in eps) and eps == sorted(set(eps)) and 1 <= seeds <= 100)
    try:
        cfg = presets.study("smoke", heldout_cameras=tuple(cams), episodes=tuple(eps), seeds=seeds)
    except ValueError as e:
        assert not valid, e
        assert "StudyConfig." in str(e)
    else:
        assert valid
        assert reproduce.config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_a_finished_meta_run_of_another_config_is_refused(study_run, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(study_run, copy)
    cfg_path = copy / "meta-cam1" / "config.json"
    saved = json.loads(cfg_path.read_text())
    saved["meta_train"]["seed"] = 5
    cfg_path.write_text(json.dumps(saved))
    with pytest.raises(ValueError, match=r"finished meta-train run of another config: seed: 5 vs 0"):
        reproduce.reproduce(study_slice(), copy, resume=True, progress=False, log=None)


def test_cells_at_one_camera_share_one_rendering_of_the_heldout_episodes(smoke_run, tmp_path):
    """`BaselineRun.heldout_at` renders the baseline's held-out episodes once per camera; scoring on that file is
    what every cell at the camera does."""
    from mjx_visuomotor import cameras, data

    base = baseline.load(smoke_run)
    own = baseline.RunLayout(smoke_run).heldout
    assert base.heldout_at(cameras.CANONICAL[0], tmp_path / "h0.hdf5") == own  # has that view already
    assert not (tmp_path / "h0.hdf5").exists()
    shared = base.heldout_at(cameras.CANONICAL[1], tmp_path / "h1.hdf5", 1)
    assert shared == tmp_path / "h1.hdf5" and data.find_cameras(shared, cameras.CANONICAL[1])
    again = base.heldout_at(cameras.CANONICAL[1], tmp_path / "h1-again.hdf5", 1)
    a = base.score(base.params, cameras.CANONICAL[1], heldout=shared).action_accuracy
    b = base.score(base.params, cameras.CANONICAL[1], heldout=again).action_accuracy
    assert a["correct"] == b["correct"] and a["n"] == b["n"] == 2 * 40
    with pytest.raises(ValueError, match="no image camera has the configuration"):
        base.score(base.params, cameras.CANONICAL[2], heldout=shared)


def test_the_study_bar_moves_inside_a_long_task():
    """The baseline and meta-training report fractions; the bar sits at (tasks before + fraction x cost)."""
    import io

    from tqdm import tqdm

    bar = tqdm(total=10.0, file=io.StringIO())
    bar.update(3.0)
    advance = reproduce._advancer(bar, 4.0)
    advance(0.25)
    assert bar.n == pytest.approx(4.0)
    advance(0.25)  # repeated or stale fractions never move it back
    advance(0.1)
    assert bar.n == pytest.approx(4.0)
    advance(1.0)
    assert bar.n == pytest.approx(7.0)
    reproduce._advancer(None, 4.0)(0.5)  # no bar: nothing to do


def test_the_cpu_study_preset_is_the_config_its_committed_results_were_measured_with():
    """benchmarks/results/reproduce_cpu is what `mjxv reproduce --preset cpu` produces: same StudyConfig (the
    training preset moved to a cosine rate since; the study keeps the constant-rate baseline it measured)."""
    saved = json.loads((pathlib.Path(__file__).resolve().parents[1] / "benchmarks/results/reproduce_cpu/config.json")
                       .read_text())["reproduce"]
    saved = {k: v for k, v in saved.items() if k != "baseline"}
    cfg = presets.study("cpu")
    assert runs.config_diff(saved, json.loads(json.dumps(cfg.to_dict()))) == []
    assert cfg.train.lr_schedule == "constant" and presets.baseline("cpu").lr_schedule == "cosine"
