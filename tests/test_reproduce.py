"""`mjxv reproduce`: the study's config and data budget, its report arithmetic, and a slice of the smoke study end
to end on the session's baseline (conftest.study_run): the same saved config run again, SIGKILLed midway and
resumed, gives a byte-identical results.csv."""

from __future__ import annotations

import dataclasses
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

from conftest import SMOKE, assert_wilson, study_slice

from mjx_visuomotor import cli, presets, seeding, sysinfo
from mjx_visuomotor.app import baseline, runs
from mjx_visuomotor.app.study import report, reproduce
from mjx_visuomotor.learn import dagger, policy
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


def test_the_zero_shot_stage_can_skip_canonical_cameras_but_never_the_baseline_or_held_out_ones():
    cfg = presets.study("cpu", zero_shot_canonical=(4,))
    assert list(cfg.zero_shot_cameras) == [0, 1, 2, 4]  # the baseline, the held-out 1 and 2, and camera 4
    assert [w.camera for k, w in reproduce.plan(cfg) if k == "zero_shot"] == [0, 1, 2, 4]
    assert list(presets.study("cpu").zero_shot_cameras) == list(range(6))
    assert reproduce.config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    for bad in ((6,), ("1",), "12", (True,)):
        with pytest.raises(ValueError, match="zero_shot_canonical"):
            presets.study("cpu", zero_shot_canonical=bad)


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


def test_a_sampled_study_plans_every_camera_arm_n_seed_and_its_cameras_are_unseen():
    """--cameras sampled: both baselines zero shot at the canonical and the adapted cameras, one meta run per
    baseline, then one cell per (camera, arm, N, seed) of every arm, the new ones included; the adapted cameras are
    the meta run's test stream (never a meta-training camera) and the shell just outside the box."""
    from mjx_visuomotor import cameras

    cfg = reproduce.at_sampled_cameras(presets.study("cpu"), arms=reproduce.ARMS, randomized=True, test_cameras=8,
                                       outside_cameras=2, seeds=3)
    assert cfg.meta.protocol == "distribution" and cfg.maml_rule == "inner"
    assert cfg.steps_grid == (10, 50, 200) and cfg.steps_episodes == min(cfg.episodes)
    tasks = reproduce.plan(cfg)
    kinds = [k for k, _ in tasks]
    assert kinds[:2] == ["baseline", "randomized_baseline"]
    codes = list(cfg.adapted_cameras)
    assert codes == [100 + i for i in range(8)] + [200, 201]
    zero = [(w.arm, w.camera) for k, w in tasks if k == "zero_shot"]
    assert sorted(zero) == sorted((a, c) for a in ("none", "randomized_none") for c in [*range(6), *codes])
    assert [w for k, w in tasks if k == "meta"] == ["baseline", "randomized"]
    cells = [(w.camera, w.arm, w.episodes, w.seed) for k, w in tasks if k == "cell"]
    assert sorted(cells) == sorted((c, a, n, s) for c in codes for a in reproduce.ARMS for n in cfg.episodes
                                   for s in range(3))
    base = cfg.train.camera
    test = cfg.meta.test_distribution(base)
    train = cfg.meta.train_distribution(base).cameras(range(cfg.meta.meta.meta_steps * cfg.meta.meta.meta_batch))
    train_poses = {tuple(np.round(c.as_array(), 6)) for c in train}
    for code, cam in cfg.adapted_cameras.items():
        assert tuple(np.round(cam.as_array(), 6)) not in train_poses
        inside = test.contains(cam)
        assert inside == (code < reproduce.OUTSIDE), (code, cam)
        assert not np.allclose(cam.as_array(), cameras.CANONICAL[0].as_array())
    assert all(reproduce.task_cost(cfg, k, w) > 0 for k, w in tasks)
    assert reproduce.config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


@pytest.mark.parametrize("change, words", [
    (dict(arms=("maml", "randomized_maml")), "need randomized=True"),
    (dict(cameras="sampled"), "meta-trains with protocol 'distribution'"),
    (dict(steps_grid=(50, 10)), "steps_grid"),
    (dict(steps_grid=(10,), steps_episodes=7), "steps_episodes=7"),
    (dict(maml_rule="sgd"), "maml_rule='sgd'"),
    (dict(test_cameras=0), "test_cameras=0"),
])
def test_sampled_study_config_names_the_bad_value(change, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        presets.study("cpu", **change)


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


def test_a_sampled_studys_report_answers_from_known_numbers():
    """Groups, the targets section (MAML vs fine-tuning at the smallest N, the time split, camera randomisation)
    and success against adaptation steps, from rows whose answers are known."""
    cfg = reproduce.at_sampled_cameras(presets.study("cpu"), arms=("finetune", "maml", "randomized_finetune"),
                                       randomized=True, test_cameras=2, outside_cameras=1, episodes=(5, 10), seeds=2)
    rows = [{"camera": 0, "arm": "none", "episodes": 0, "seed": 0, "closed_loop_success": 0.9,
             "action_accuracy": 0.95}]
    for code in (100, 101, 200):
        rows.append({"camera": code, "arm": "none", "episodes": 0, "seed": 0, "closed_loop_success": 0.1,
                     "action_accuracy": 0.4})
        rows.append({"camera": code, "arm": "randomized_none", "episodes": 0, "seed": 0,
                     "closed_loop_success": 0.6 if code < 200 else 0.2, "action_accuracy": 0.8})
        for arm, v in (("finetune", 0.5), ("maml", 0.8), ("randomized_finetune", 0.7)):
            for n in (5, 10):
                for seed in (0, 1):
                    steps = 1 if arm == "maml" else 200
                    snaps = [] if arm == "maml" else [{"steps": 10, "closed_loop_success": v - 0.2,
                                                       "action_accuracy": 0.5}]
                    rows.append({"camera": code, "arm": arm, "episodes": n, "seed": seed,
                                 "closed_loop_success": v + (0.1 if n == 10 else 0) - (0.3 if code == 200 else 0),
                                 "action_accuracy": 0.9, "steps": steps, "rule": "inner" if arm == "maml" else "adam",
                                 "compute_s": 0.5 if arm == "maml" else 60.0, "data_s": 9.0 if arm == "finetune" else 0.1,
                                 "data_reused": arm != "finetune", "snapshots": snaps})
    summary = report.aggregate(rows, report.report_groups(cfg))
    m = next(s for s in summary if s["camera"] == "sampled" and s["arm"] == "maml" and s["episodes"] == 5)
    assert m["seeds"] == 2 and math.isclose(m["closed_loop_success_mean"], 0.8)
    o = next(s for s in summary if s["camera"] == "outside" and s["arm"] == "maml" and s["episodes"] == 5)
    assert math.isclose(o["closed_loop_success_mean"], 0.5)  # one camera in the group: its own mean
    level = report.baseline_level(rows)
    reach = report.reach_table(cfg, summary, level)
    assert reach["sampled"]["closed_loop_success"]["episodes"] == {"finetune": None, "maml": 10,
                                                                   "randomized_finetune": None}
    steps = report.steps_rows(cfg, rows)
    assert {(r["arm"], r["steps"]) for r in steps} == {("maml", 1), ("finetune", 10), ("finetune", 200),
                                                       ("randomized_finetune", 10), ("randomized_finetune", 200)}
    assert all(r["episodes"] == 5 for r in steps) and len(steps) == 3 * 2 * 5
    text = report.markdown(cfg, rows, summary, level, reach, [], None, steps)
    assert "Cells finished: 36 of 36" in text
    assert "MAML minus fine-tuning: +0.30" in text  # 0.80 - 0.50 at N = 5 over the sampled cameras
    assert "MAML is not within 5 points of the baseline camera (0.80 against 0.90)" in text
    assert "camera-randomised baseline zero shot (0.60) does not beat the best adaptation arm (maml, 0.80)" in text
    assert "median 0.50 s of compute" in text and "rendering the 5 episode(s) (once per camera and seed, shared by the arms): median 9.0 s" in text
    assert "| sampled 1 |" in text and "| outside 0 |" in text
    # what the command prints: per group, each arm at each N (and each Adam step count), mean [min, max] over cells
    lines = report.findings(cfg, rows, level, reproduce.StudyLayout(pathlib.Path("runs/x")))
    assert lines[1] == "  baseline camera: 0.90"
    assert lines.index("  mean over unseen sampled cameras (2 cameras):") < lines.index(
        "  mean over cameras outside the box (1 camera):")
    maml5 = next(x for x in lines if x.strip().startswith(report.LABELS["maml"]) and "N = 5 " in x)
    assert maml5.split()[-5:] == ["0.80", "[0.80,", "0.80]", "(4", "cells)"]  # 2 cameras x 2 seeds
    ft10 = [x for x in lines if x.strip().startswith(report.LABELS["finetune"]) and "N = 5, 10 steps" in x]
    assert len(ft10) == 2 and "0.30 [0.30, 0.30]" in ft10[0]  # the snapshot's own row, per group
    assert lines[-1].startswith("Files: runs/x/results.csv")


def test_the_unseen_preset_plans_every_arm_of_the_headline_table():
    """`mjxv reproduce --preset unseen`: both baselines, both meta runs over the box (K = 3, learned rates), then
    8 unseen cameras x 3 seeds of every arm at N = 5, scratch at 5 and 10, the Adam arms scored at 10, 50, 200."""
    cfg = presets.study("unseen")
    tasks = reproduce.plan(cfg)
    assert [k for k, _ in tasks[:2]] == ["baseline", "randomized_baseline"]
    assert [w for k, w in tasks if k == "meta"] == ["baseline", "randomized"]
    assert cfg.meta.meta.inner_steps == 3 and cfg.meta.meta.learn_inner_lr and cfg.meta.protocol == "distribution"
    assert cfg.train.lr_schedule == "cosine" and cfg.steps_grid == (10, 50, 200) and cfg.maml_rule == "inner"
    cells = [(w.camera, w.arm, w.episodes, w.seed) for k, w in tasks if k == "cell"]
    want = {(100 + c, a, n, s) for c in range(8) for s in range(3) for a in reproduce.ARMS
            for n in ((5, 10) if a == "scratch" else (5,))}
    assert len(cells) == len(want) == cfg.planned_cells == 8 * 3 * 7 and set(cells) == want
    assert reproduce.config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match=r"scratch_episodes=\(10, 5\)"):
        presets.study("unseen", scratch_episodes=(10, 5))
    with pytest.raises(ValueError, match="randomized_maml meta-trains over the camera box"):
        presets.study("cpu", randomized=True, arms=("maml", "randomized_maml"))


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
    # one episode video each: the baseline camera, zero shot at the held-out camera, each adaptation arm there
    success = {(r["camera"], r["arm"]): r["closed_loop_success"] for r in rows}
    videos = sorted(p.name for p in (study_run / "videos").glob("*.mp4"))
    assert [v.split("-episode_")[0] for v in videos] == ["cam0-none-n0", "cam1-finetune-n1", "cam1-maml-n1",
                                                         "cam1-none-n0"]
    assert len(list((study_run / "videos").glob("*.gif"))) == 4
    for v in videos:  # episode 0 of 2: "placed" only where the cell's success counts it (0.0 rules it out)
        cam, arm = int(v.split("-")[0][3:]), v.split("-")[1]
        assert v.endswith("_failed.mp4") or success[(cam, arm)] > 0, v
    # beside every closed loop, the view control on the same 2 episodes: its rate and Wilson interval
    for r in rows:
        assert_wilson(r["external_0_shuffled_success"], r["external_0_shuffled_lo"], r["external_0_shuffled_hi"], n=2)
    csv = (study_run / "results.csv").read_text().splitlines()
    assert csv[0] == ",".join(report.RESULT_FIELDS + ["external_0_shuffled_success", "external_0_shuffled_lo",
                                                      "external_0_shuffled_hi"]) and len(csv) == 1 + 6 + 3
    text = (study_run / "report.md").read_text()
    assert "## What each policy looks at (view controls)" in text and "| closed loop | external shuffled |" in text
    assert "Episodes needed to reach the baseline level" in text and "Cells finished: 3 of 3" in text
    assert (study_run / "figure2.png").stat().st_size > 10_000 and not (study_run / "work").exists()


def test_a_sampled_study_end_to_end_writes_one_row_per_camera_arm_n_steps_seed(smoke_run, tmp_path):
    """The smallest sampled study with every arm, on the session's baseline (its camera-randomised twin trained
    inside): one unseen camera, N = 1, one seed, one closed-loop episode a cell; zero shot at the baseline camera
    and the unseen one only (`study_run` covers the six canonical ones)."""
    cfg = reproduce.at_sampled_cameras(study_slice(), arms=reproduce.ARMS, randomized=True, test_cameras=1,
                                       zero_shot_episodes=1, zero_shot_canonical=(0,), scratch_episodes=(1, 2),
                                       controls=("hand:blank",))  # one episode a cell: nothing to shuffle with
    cfg = dataclasses.replace(cfg, meta=dataclasses.replace(cfg.meta, meta=dataclasses.replace(
        cfg.meta.meta, meta_steps=2, eval_every=2)), adapt=dataclasses.replace(cfg.adapt, eval_episodes=1))
    out = reproduce.reproduce(cfg, tmp_path / "s", baseline=smoke_run, progress=False, log=None)
    rows = json.loads((tmp_path / "s" / "results.json").read_text())
    keys = [(r["camera"], r["arm"], r["episodes"], r.get("steps"), r["seed"]) for r in rows]
    assert len(set(keys)) == len(keys)  # one row per (camera, arm, N, steps, seed)
    snaps = [k for k in cfg.steps_grid if k < cfg.adapt.steps]
    k = cfg.meta.meta.inner_steps
    want = {(c, a, 0, 0, 0) for a in ("none", "randomized_none") for c in (0, 100)}
    want |= {(100, a, n, s, 0) for a, n, s in [("scratch", 1, None), ("scratch", 2, None), ("maml", 1, k),
                                                ("finetune_k", 1, k), ("randomized_maml", 1, k)]}
    want |= {(100, a, 1, s, 0) for a in ("finetune", "randomized_finetune") for s in (*snaps, cfg.adapt.steps)}
    assert set(keys) == want
    csv = (tmp_path / "s" / "results.csv").read_text().splitlines()
    assert csv[0] == ",".join(report.RESULT_FIELDS + ["hand_blank_success", "hand_blank_lo", "hand_blank_hi"]
                              + report.SAMPLED_FIELDS) and len(csv) == 1 + len(keys)
    assert all(r["hand_blank_success"] is not None for r in rows)  # snapshots too: each is a policy scored
    by = {r["arm"]: r for r in rows if r["episodes"] == 1 and not r.get("snapshot")}
    assert by["maml"]["rule"] == "inner" and by["maml"]["steps"] == cfg.meta.meta.inner_steps
    assert by["finetune_k"]["rule"] == "inner" and by["finetune"]["steps"] == cfg.adapt.steps
    snap_rows = [r for r in rows if r["arm"] == "finetune" and r.get("snapshot")]
    assert [r["steps"] for r in snap_rows] == snaps and all(r["closed_loop_lo"] is not None for r in snap_rows)
    assert all(r["compute_s"] <= by["finetune"]["compute_s"] for r in snap_rows)
    # the first adaptation arm renders the (camera, N, seed)'s episodes, the rest reuse them
    assert [r["data_reused"] for r in by.values() if r["arm"] != "scratch"] == [False] + [True] * 4
    rcfg = json.loads((tmp_path / "s" / "baseline-randomized" / "config.json").read_text())["train"]
    assert rcfg["camera_distribution"] is not None
    assert (tmp_path / "s" / "steps.png").is_file() and out["steps_csv"].endswith("steps.csv")
    text = (tmp_path / "s" / "report.md").read_text()
    assert "## At unseen cameras: which arm wins where" in text
    # published, the run folder gives README's headline table: its report's own table, row for row
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
    import published_studies
    import results_doc

    dest = published_studies.publish(tmp_path / "s", tmp_path / "results")
    assert json.loads((dest / "config.json").read_text())["reproduce"]["baseline"].startswith("<outside>/")
    block = published_studies.study_headline(tmp_path / "results")
    table = [x for line in block for x in line.split("\n") if x.startswith("| ")]
    assert "| closed loop | hand blank (mean) |" in table[0]
    assert table and all(x in text for x in table) and len(table) == 1 + len(
        {(r["arm"], r["episodes"], r.get("steps")) for r in rows if r["camera"] == 100})
    assert "--preset unseen" in block[0] and results_doc.sampled_block(tmp_path / "results").count("| ") > 0
    section = "\n".join(published_studies.unseen_section(tmp_path / "results"))  # docs: + figure and time split
    assert "reproduce_unseen/steps.png)" in section and "### Where the time went" in section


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
    # calls.json: the killed call (its seconds to its last finished task, no end), then the resumed one, finished;
    # provenance.json sums them, so a study run in pieces states its whole wall time and each piece's commit
    calls = json.loads((out / "calls.json").read_text())
    assert [c["ended"] for c in calls] == [None, "finished"]
    assert all(c["seconds"] > 0 and c["started_utc"].endswith("Z") and "commit" in c for c in calls)
    assert all(c["cpu_id"] == sysinfo.cpu_id() for c in calls)  # which kind of CPU computed each piece
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["calls"] == calls and prov["seconds_all_calls"] == pytest.approx(sum(c["seconds"] for c in calls))
    # every task each call finished, once over both calls: the 6 zero-shot cells and the 2 adaptation cells (the
    # kill may fall between a cell's file and its record: that cell's time is then the killed call's remainder)
    tasks = [t["task"] for c in calls for t in c["tasks"] if t["task"].startswith("cam")]
    cells = {p.stem for p in (out / "cells").glob("*.json")}
    assert len(set(tasks)) == len(tasks) and set(tasks) <= cells and len(tasks) >= len(cells) - 1
    split = {r["stage"]: r for r in report.time_split(calls)}
    assert split["zero shot"]["tasks"] == 6 and split["total"]["seconds"] == pytest.approx(prov["seconds_all_calls"])
    assert sum(r["seconds"] for k, r in split.items() if k != "total") == pytest.approx(split["total"]["seconds"])
    assert "## Where the time went" in (out / "report.md").read_text()


def test_the_time_section_says_when_the_calls_ran_on_two_kinds_of_cpu():
    zen4 = {"vendor": "AuthenticAMD", "family": 25, "model": 17, "stepping": 1, "isa": ["avx2", "avx512f"]}
    call = {"started_utc": "2026-12-24T00:00:00Z", "commit": "a" * 40, "dirty": False, "cpu": "AMD EPYC",
            "cpu_id": zen4, "cores": 2, "seconds": 10.0, "ended": "interrupted", "tasks": []}
    one = report.time_markdown([call, dict(call, cpu_id=dict(zen4, stepping=2), ended="finished")])
    assert "| AMD EPYC (family 25 model 17, AVX-512), 2 cores | 10 | interrupted |" in "\n".join(one)
    assert not any("kinds of CPU" in line for line in one)
    two = report.time_markdown([call, dict(call, cpu_id=dict(zen4, family=26, model=2), ended="finished")])
    assert any(line.startswith("The calls ran on 2 kinds of CPU") for line in two)
    old = report.time_markdown([dict(call, cpu_id=None), call])  # a call from before the ID was recorded
    assert "| AMD EPYC, 2 cores |" in "\n".join(old) and not any("kinds of CPU" in line for line in old)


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


def test_the_published_headline_study_is_the_unseen_preset():
    """benchmarks/results/reproduce_unseen (README's headline table) is what `uv run mjxv reproduce --preset unseen`
    runs: the same StudyConfig, so the one documented command regenerates it."""
    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks/results/reproduce_unseen/config.json"
    if not path.is_file():
        pytest.skip("no headline study published yet (benchmarks/results_doc.py --publish runs/reproduce-unseen)")
    saved = {k: v for k, v in json.loads(path.read_text())["reproduce"].items() if k != "baseline"}
    assert runs.config_diff(saved, json.loads(json.dumps(presets.study("unseen").to_dict()))) == []


def test_the_main_job_is_the_headline_in_miniature_and_its_published_run_is_the_preset():
    """`mjxv reproduce --preset quick` (README's main job) scores the fixed and the camera-randomised baseline at >= 4
    unseen cameras of the box and one outside it, zero shot and after fine-tuning and MAML's inner loop from N <= 5;
    benchmarks/results/reproduce_quick (README's quick table) is that config, so the main job regenerates it."""
    cfg = presets.study("quick")
    assert cfg.cameras == "sampled" and cfg.test_cameras >= 4 and cfg.outside_cameras >= 1 and cfg.randomized
    assert {"finetune", "maml"} <= set(cfg.arms) and max(cfg.episodes) <= 5 and cfg.maml_rule == "inner"
    assert cfg.controls == ("external_0:shuffled",) and cfg.train.env.task == "narrow_hand"
    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks/results/reproduce_quick/config.json"
    saved = {k: v for k, v in json.loads(path.read_text())["reproduce"].items() if k != "baseline"}
    assert runs.config_diff(saved, json.loads(json.dumps(cfg.to_dict()))) == []


def test_a_study_refuses_view_controls_it_cannot_score_before_any_work():
    with pytest.raises(ValueError, match="StudyConfig.controls.*must be CAMERA:MODE"):
        presets.study("smoke", controls=("external_0",))
    with pytest.raises(ValueError, match="names one control twice"):
        presets.study("smoke", controls=("external:blank", "external_0:blank"))
    hand = dataclasses.replace(SMOKE, policy=policy.with_views(SMOKE.policy, ("hand",)))
    with pytest.raises(ValueError, match="does not read 'external_0'"):
        presets.study("smoke", train=hand, controls=("external_0:shuffled",))
    with pytest.raises(ValueError, match="leave a batch of one episode"):
        presets.study("smoke", controls=("hand:shuffled",), zero_shot_episodes=5)  # rollout batches of 4
    cfg = presets.study("smoke", controls=["external:shuffled"])
    assert cfg.controls == ("external_0:shuffled",) and cfg.control_names == ("external_0_shuffled",)
    assert reproduce.config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_the_single_camera_baselines_are_trained_and_scored_zero_shot_beside_the_two_camera_one(tmp_path):
    """single_camera: the hand-only and external-only twins of the study's recipe, zero shot at every camera; a
    hand-only policy reads no external view, so its closed loop is the same at every camera, and the external view
    control is not run on it (it does not read that camera). Its own one-round baselines: no shared artefact, so the
    test runs beside the ones that share the session's baseline."""
    one = dataclasses.replace(SMOKE, rounds=1)
    cfg = dataclasses.replace(study_slice(), train=one, arms=("finetune",), zero_shot_canonical=(0,),
                              single_camera=True)
    assert [k for k, _ in reproduce.plan(cfg)][:3] == ["baseline", "single_camera_baseline", "single_camera_baseline"]
    reproduce.reproduce(cfg, tmp_path / "s", progress=False, log=None)
    rows = json.loads((tmp_path / "s" / "results.json").read_text())
    by = {(r["camera"], r["arm"]): r for r in rows}
    assert {a for _, a in by} == {"none", "hand_only", "external_only", "finetune"} and {c for c, _ in by} == {0, 1}
    hand = [by[(c, "hand_only")] for c in (0, 1)]
    assert hand[0]["closed_loop_success"] == hand[1]["closed_loop_success"]
    assert hand[0]["on_policy_accuracy"] == hand[1]["on_policy_accuracy"]  # the same episodes, step for step
    assert all(r.get("external_0_shuffled_success") is None for r in hand)
    assert all(by[(c, a)]["external_0_shuffled_success"] is not None for c in (0, 1) for a in ("none", "external_only"))
    for view in ("hand", "external"):
        saved = json.loads((tmp_path / "s" / f"baseline-{view}" / "config.json").read_text())["train"]
        assert saved["policy"]["cameras"] == [[k, n] for k, n in SMOKE.policy.cameras if n == view]
        assert {k: v for k, v in saved.items() if k != "policy"} == {
            k: v for k, v in json.loads(json.dumps(one.to_dict())).items() if k != "policy"}
    with pytest.raises(ValueError, match="single-camera controls are of a two-camera recipe"):
        dataclasses.replace(cfg, train=reproduce.single_camera_config(cfg, "hand"))
    assert "hand camera only (same recipe), zero shot" in (tmp_path / "s" / "report.md").read_text()
