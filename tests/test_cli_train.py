"""`mjxv train-baseline` and `mjxv evaluate` through the command line: the session's smoke run (trained through
the command line, conftest.smoke_run), and refusals."""

import json

from conftest import SMOKE, SMOKE_RUN_FLAGS, assert_wilson

from mjx_visuomotor import cli, commands
from mjx_visuomotor.app import runs
from mjx_visuomotor.commands import flags


def _run(capsys, *argv):
    rc = cli.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_train_baseline_smoke_writes_a_run_folder(smoke_run):
    for name in ("config.json", "metrics.csv", "metrics.json", "learning_curve.png", "summary.json"):
        assert (smoke_run / name).is_file(), name
    summary = json.loads((smoke_run / "summary.json").read_text())
    assert summary["rounds"] == 2 and summary["closed_loop_episodes"] == 2
    assert_wilson(summary["action_accuracy"], *summary["action_accuracy_ci95"], n=2 * 40)  # 2 held-out episodes
    assert_wilson(summary["closed_loop_success"], *summary["closed_loop_ci95"], n=2)
    cfg = json.loads((smoke_run / "config.json").read_text())
    assert cfg["train"] == json.loads(json.dumps(SMOKE.to_dict())) and "machine" in cfg


def test_train_baseline_refusals(smoke_run, tmp_path, capsys):
    rc, _, err = _run(capsys, "train-baseline", "--preset", "smoke", "--out", str(smoke_run))
    assert rc == 2 and "not empty" in err and "--resume" in err
    rc, _, err = _run(capsys, "train-baseline", "--preset", "smoke", "--out", str(smoke_run), "--resume",
                      "--overwrite")
    assert rc == 2 and "contradict" in err
    rc, _, err = _run(capsys, "train-baseline", *SMOKE_RUN_FLAGS, "--out", str(smoke_run), "--resume",
                      "--epochs", "5")
    assert rc == 2 and "epochs: 2 vs 5" in err
    rc, _, err = _run(capsys, "train-baseline", "--preset", "smoke", "--out", str(tmp_path / "x"), "--epochs", "0")
    assert rc == 2 and "--epochs must be >= 1" in err and not (tmp_path / "x").exists()
    rc, _, err = _run(capsys, "train-baseline", "--preset", "smoke", "--out", str(tmp_path / "y"), "--batch-size",
                      "100000")
    assert rc == 2 and "batch_size=100000" in err and not (tmp_path / "y").exists()
    rc, _, err = _run(capsys, "train-baseline", "--preset", "huge")
    assert rc == 2 and "invalid choice: 'huge'" in err


def test_resume_of_a_finished_run_does_nothing(smoke_run, capsys):
    before = (smoke_run / "metrics.json").read_text()
    rc, out, err = _run(capsys, "train-baseline", *SMOKE_RUN_FLAGS, "--out", str(smoke_run), "--resume")
    assert rc == 0 and "all 2 rounds are done" in err
    assert (smoke_run / "metrics.json").read_text() == before


def test_evaluate_prints_both_metrics(smoke_run, capsys):
    rc, out, _ = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--episodes", "2", "--no-progress")
    assert rc == 0
    assert "action accuracy" in out and "closed-loop" in out and "round 1" in out and "on-policy acc." in out
    rc, out, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run / "checkpoints" / "round_000"),
                        "--episodes", "1", "--camera", "90,30,0.9,50", "--json", "--no-progress")
    assert rc == 0 and "re-rendered" in err
    res = json.loads(out)
    assert res["round"] == 0 and res["camera"]["azimuth"] == 90
    assert res["action_accuracy"]["n"] > 0 and res["closed_loop"]["episodes"] == 1
    assert res["closed_loop"]["on_policy"]["n"] == res["closed_loop"]["n_steps"]  # one episode: each step scored


def test_evaluate_reproduces_what_training_measured(smoke_run, capsys):
    """The same held-out configurations, seed and rollout batch: evaluate's closed loop is training's last one."""
    summary = json.loads((smoke_run / "summary.json").read_text())
    rc, out, _ = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--episodes", "2", "--json", "--no-progress")
    cl = json.loads(out)["closed_loop"]
    assert rc == 0 and cl["success_rate"] == summary["closed_loop_success"]
    assert cl["on_policy"]["accuracy"] == summary["on_policy_accuracy"] and cl["on_policy"]["n"] == 2 * 40


def _untimed(result: dict) -> dict:
    """An evaluate result without its wall-clock fields."""
    return {k: _untimed(v) if isinstance(v, dict) else v for k, v in result.items() if k != "seconds"}


def test_evaluate_out_records_its_config_and_config_reruns_it(smoke_run, tmp_path, capsys):
    report = tmp_path / "reports" / "eval.json"
    rc, out, _ = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--episodes", "2", "--camera",
                      "90,30,0.9,50", "--seed", "7", "--out", str(report), "--json", "--no-progress")
    assert rc == 0
    saved = json.loads(report.read_text())
    assert saved["evaluate"]["camera"] == ["90,30,0.9,50"] and saved["evaluate"]["seed"] == 7
    assert saved["evaluate"]["checkpoint"] == str(smoke_run.absolute())
    assert saved["result"] == json.loads(out)
    # re-run from the report, from another folder: the same metrics
    rc, again, _ = _run(capsys, "evaluate", "--config", str(report), "--json", "--no-progress")
    again, first = _untimed(json.loads(again)), _untimed(saved["result"])
    assert rc == 0 and {k: again[k] for k in again if again[k] != first[k]} == {}
    # a flag overrides one saved value; the rest (camera, seed) stays
    rc, one, _ = _run(capsys, "evaluate", "--config", str(report), "--episodes", "1", "--json", "--no-progress")
    one = json.loads(one)
    assert rc == 0 and one["closed_loop"]["episodes"] == 1 and one["camera"]["azimuth"] == 90 and one["seed"] == 7
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--out", str(report))
    assert rc == 2 and "exists; pass --overwrite" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--out", str(tmp_path / "eval.txt"))
    assert rc == 2 and "give a .json path" in err
    rc, _, err = _run(capsys, "evaluate", "--episodes", "1")
    assert rc == 2 and "give --checkpoint" in err
    rc, _, err = _run(capsys, "evaluate", "--config", str(smoke_run / "config.json"))
    assert rc == 2 and "no 'evaluate' section" in err and "the report its --out wrote" in err


def test_evaluate_refusals(smoke_run, tmp_path, capsys):
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(tmp_path / "nope"))
    assert rc == 1 and "no such checkpoint" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(tmp_path))
    assert rc == 1 and "not a checkpoint folder" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--tolerance", "0")
    assert rc == 2 and "--tolerance must be > 0" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--camera", "50,30,0.9,50",
                      "--camera", "90,30,0.9,50")
    assert rc == 2 and "one external camera" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--camera", "50,95,0.9,50")
    assert rc == 2 and "--camera: 50,95,0.9,50: CameraConfig.elevation" in err  # argparse refuses the value itself


def test_head_and_bc_flags_reach_the_train_config(tmp_path):
    f = flags.TrainBaselineFlags(preset="cpu", head="avgpool", bc=True, seed=7, epochs=3, lr_schedule="cosine",
                                 shift=0, out=tmp_path / "run")
    cfg, out, source = commands.train_baseline_config(f)
    assert out == tmp_path / "run" and source == "cpu"
    assert cfg.policy.encoder.head == "avgpool" and cfg.policy.encoder.width == 16
    assert cfg.beta.value == 1.0 and type(cfg.beta).__name__ == "ConstantBeta"
    assert (cfg.seed, cfg.epochs, cfg.lr_schedule, cfg.shift) == (7, 3, "cosine", 0)
    _, default, _ = commands.train_baseline_config(flags.TrainBaselineFlags(preset="cpu", bc=True, seed=2))
    assert str(default) == "runs/cpu-bc-seed2"
    # the same flags through the parser reach the same flags object
    parsed = cli.build_parser().parse_args(["train-baseline", "--preset", "cpu", "--head", "avgpool", "--bc",
                                            "--seed", "7", "--epochs", "3", "--lr-schedule", "cosine", "--shift", "0",
                                            "--out", str(tmp_path / "run")])
    assert flags.from_namespace(flags.TrainBaselineFlags, parsed) == f


def test_evaluate_says_when_the_xla_flags_differ_from_the_runs(tmp_path, monkeypatch):
    config = tmp_path / "config.json"
    monkeypatch.setenv("XLA_FLAGS", "--a=1 --b=2")
    config.write_text(json.dumps({"train": {}, "machine": {"xla_flags": "--a=1 --b=2"}}))
    assert runs.xla_flags_note(tmp_path, "evaluate") is None
    config.write_text(json.dumps({"train": {}, "machine": {"xla_flags": "--a=1"}}))
    note = runs.xla_flags_note(tmp_path, "evaluate")
    assert f"{tmp_path} was started with XLA_FLAGS='--a=1'" in note and "closed-loop episodes may differ" in note
    assert "MJXV_KEEP_XLA_FLAGS=1 XLA_FLAGS='--a=1' mjxv evaluate ..." in note
    config.write_text(json.dumps({"train": {}, "machine": {}}))  # a run from before the flags were recorded
    assert "--xla_cpu_use_fusion_emitters=false' (the package default then)" in runs.xla_flags_note(tmp_path, "x")


def test_resume_under_other_xla_flags_says_the_run_will_mix_two_roundings(smoke_run, tmp_path, capsys, monkeypatch):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    config = json.loads((run / "config.json").read_text())
    config["machine"]["xla_flags"] = "--xla_cpu_use_fusion_emitters=false"  # as if started under other flags
    (run / "config.json").write_text(json.dumps(config))
    rc = cli.main(["train-baseline", *SMOKE_RUN_FLAGS, "--out", str(run), "--resume"])
    err = capsys.readouterr().err
    assert rc == 0 and "all 2 rounds are done already" in err
    assert "will not end as an uninterrupted one would" in err
    assert "MJXV_KEEP_XLA_FLAGS=1 XLA_FLAGS='--xla_cpu_use_fusion_emitters=false' mjxv train-baseline ... --resume" in err
    # the same flags: nothing to say
    config["machine"]["xla_flags"] = __import__("os").environ.get("XLA_FLAGS", "")
    (run / "config.json").write_text(json.dumps(config))
    assert cli.main(["train-baseline", *SMOKE_RUN_FLAGS, "--out", str(run), "--resume"]) == 0
    assert "was started with XLA_FLAGS" not in capsys.readouterr().err


def test_resume_on_another_kind_of_cpu_says_the_run_may_mix_two_roundings(smoke_run, tmp_path, capsys):
    import shutil

    from mjx_visuomotor import sysinfo

    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    config = json.loads((run / "config.json").read_text())
    here = sysinfo.cpu_id()
    assert config["machine"]["cpu_id"] == here  # the run recorded the CPU it trained on
    other = {**here, "family": (here["family"] or 0) + 1, "isa": ["sse4_2", "avx", "avx2", "fma"]}
    config["machine"]["cpu_id"] = other  # as if trained on another machine
    (run / "config.json").write_text(json.dumps(config))
    rc = cli.main(["train-baseline", *SMOKE_RUN_FLAGS, "--out", str(run), "--resume"])
    err = capsys.readouterr().err
    assert rc == 0 and f"{run} was made on {sysinfo.cpu_label(config['machine'])}, this machine is " in err
    assert f"model {other['model']}, AVX2)" in err and "may not end as an uninterrupted one would" in err
    # evaluate says it too, in its own words
    assert "some closed-loop episodes may differ" in runs.cpu_note(run, "evaluate")
    # the same CPU, or a run from before the ID was recorded: nothing to say
    for recorded in (here, None):
        config["machine"]["cpu_id"] = recorded
        (run / "config.json").write_text(json.dumps(config))
        assert runs.cpu_note(run, "evaluate") is None
        assert cli.main(["train-baseline", *SMOKE_RUN_FLAGS, "--out", str(run), "--resume"]) == 0
        assert "was made on" not in capsys.readouterr().err


def test_a_run_records_the_xla_flags_it_trained_with(smoke_run):
    import os

    machine = json.loads((smoke_run / "config.json").read_text())["machine"]
    assert machine["xla_flags"] == os.environ.get("XLA_FLAGS", "") and "--xla_cpu_use_fusion_emitters" in machine[
        "xla_flags"]


def test_evaluate_control_scores_the_same_episodes_with_one_view_replaced(smoke_run, tmp_path, capsys):
    rc, out, _ = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--episodes", "2", "--workers", "1",
                      "--no-progress", "--control", "external:shuffled", "--control", "hand:blank", "--out",
                      str(tmp_path / "e.json"))
    assert rc == 0 and "external shuffled" in out and "hand blank" in out
    r = json.loads((tmp_path / "e.json").read_text())["result"]
    assert json.loads((tmp_path / "e.json").read_text())["evaluate"]["control"] == ["external_0:shuffled", "hand:blank"]
    assert set(r["controls"]) == {"external_0_shuffled", "hand_blank"}
    for c in r["controls"].values():
        assert c["episodes"] == 2 and c["seed"] == r["closed_loop"]["seed"]
        assert_wilson(c["success_rate"], *c["success_ci"], n=2)
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--control", "external")
    assert rc == 2 and "must be CAMERA:MODE" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--control", "hand:noise")
    assert rc == 2 and "mode 'noise' must be one of shuffled, blank" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--control", "hand:blank", "--episodes", "0")
    assert rc == 2 and "--episodes is 0" in err
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(smoke_run), "--control", "hand:shuffled", "--episodes",
                      "5")  # the smoke run's rollout batches of 4 leave one episode alone
    assert rc == 1 and "leave a batch of one episode" in err


def test_a_single_camera_policy_trains_scores_and_loads_and_refuses_adaptation(tmp_path, capsys):
    """`--views hand`: the smoke recipe reading the hand camera only, end to end through the command line."""
    run = tmp_path / "hand"
    rc, _, err = _run(capsys, "train-baseline", *SMOKE_RUN_FLAGS, "--views", "hand", "--rounds", "1", "--out",
                      str(run))
    assert rc == 0, err
    assert json.loads((run / "config.json").read_text())["train"]["policy"]["cameras"] == [["hand", "hand"]]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["closed_loop_episodes"] == 2 and summary["action_accuracy"] is not None
    from mjx_visuomotor.app import baseline

    base = baseline.load(run)
    assert list(base.params["encoders"]) == ["hand"] and [k for k, _ in base.policy.cameras] == ["hand"]
    rc, out, _ = _run(capsys, "evaluate", "--checkpoint", str(run), "--episodes", "2", "--camera", "90,30,0.9,50",
                      "--control", "hand:shuffled", "--no-progress", "--workers", "1", "--json")
    assert rc == 0 and json.loads(out)["controls"]["hand_shuffled"]["episodes"] == 2
    rc, _, err = _run(capsys, "evaluate", "--checkpoint", str(run), "--control", "external_0:shuffled")
    assert rc == 1 and "does not read 'external_0'" in err
    rc, _, err = _run(capsys, "adapt", "--baseline", str(run), "--camera", "90,30,0.9,50", "--arm", "finetune",
                      "--episodes", "1", "--out", str(tmp_path / "a"))
    assert rc == 1 and "no 'external' encoder to adapt: it reads only ['hand']" in err
    assert not (tmp_path / "a").exists()
    rc, _, err = _run(capsys, "meta-train", "--baseline", str(run), "--preset", "smoke", "--out", str(tmp_path / "m"))
    assert rc == 1 and "no 'external' encoder to adapt" in err
    rc, _, err = _run(capsys, "train-baseline", "--preset", "smoke", "--views", "hand", "--randomize-camera")
    assert rc == 2 and "--views hand reads only the hand camera" in err
    _, default, _ = commands.train_baseline_config(flags.TrainBaselineFlags(preset="quick", views="external"))
    assert str(default) == "runs/quick-external"


def test_meta_train_takes_its_presets_protocol():
    """`mjxv meta-train --preset unseen` meta-trains over the camera box as the preset says (it used to fall back to
    leave_one_out whatever the preset); --protocol still overrides, and the other presets stay leave_one_out."""
    import pathlib

    def config(**kw):
        return commands.meta_train_config(flags.MetaTrainFlags(baseline=pathlib.Path("runs/b"), **kw))[1]

    assert config(preset="unseen").protocol == "distribution"
    assert config(preset="unseen", protocol="sampled").protocol == "sampled"
    assert config(preset="quick").protocol == "leave_one_out" and config().protocol == "leave_one_out"
