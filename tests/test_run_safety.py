"""Run folders under faults: a second process pointed at a folder in use is refused (naming the holder), and a
training loss that overflows stops the run naming where, leaving no checkpoint of the bad round."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import pytest

from conftest import SMOKE, SMOKE_RUN_FLAGS, meta_run_flags

from mjx_visuomotor import cli, presets
from mjx_visuomotor.app import baseline, runs
from mjx_visuomotor.learn import checkpoint

HOLDER = """
import pathlib, sys, time
from mjx_visuomotor.app import runs
runs.prepare_folder(pathlib.Path(sys.argv[1]), "test", {"a": 1}, resume=False, overwrite=False)
print("ready", flush=True)
time.sleep(60)
"""


def test_a_folder_in_use_by_another_process_is_refused_then_free_after_it_dies(tmp_path):
    root = tmp_path / "run"
    child = subprocess.Popen([sys.executable, "-c", HOLDER, str(root)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        for resume, overwrite in ((True, False), (False, True)):
            with pytest.raises(runs.RunFolderError, match=rf"in use by another process \(pid {child.pid}\)"):
                runs.prepare_folder(root, "test", {"a": 1}, resume=resume, overwrite=overwrite)
        assert (root / "config.json").is_file()  # --overwrite was refused before deleting anything
    finally:
        child.kill()
        child.wait()
    runs.prepare_folder(root, "test", {"a": 1}, resume=True, overwrite=False)  # the lock died with its holder
    runs.prepare_folder(root, "test", {"a": 1}, resume=True, overwrite=False)  # and this process may re-enter


def test_an_overflowing_loss_stops_training_naming_round_epoch_and_step(tmp_path):
    cfg = dataclasses.replace(SMOKE, learning_rate=1e30, rounds=1, eval_episodes=0)
    with pytest.raises(FloatingPointError, match=r"training round 0, epoch 0, step \d+: the loss is nan"):
        baseline.train_baseline(cfg, tmp_path / "run", progress=False, log=None)
    assert checkpoint.latest(tmp_path / "run" / "checkpoints") is None


def test_the_cli_reports_a_numerical_fault_as_a_runtime_error(tmp_path, capsys, monkeypatch):
    real = presets.baseline
    monkeypatch.setattr(presets, "baseline", lambda name, **kw: dataclasses.replace(real(name, **kw),
                                                                                   learning_rate=1e30))
    rc = cli.main(["train-baseline", "--preset", "smoke", "--rounds", "1", "--eval-episodes", "0", "--out",
                   str(tmp_path / "run"), "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "mjxv train-baseline: error: training round 0" in err and "Traceback" not in err
    assert os.path.isdir(tmp_path / "run")


def _kill_when(cmd: list[str], ready, timeout: float = 300) -> None:
    """Run cmd in its own process group and SIGKILL it as soon as ready() holds (it must still be running)."""
    import signal
    import time

    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None and not ready():
        time.sleep(0.05)
    assert proc.poll() is None, f"finished before the kill: {proc.stderr.read().decode()[-1500:]}"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _same_leaves(a, b) -> bool:
    import jax
    import numpy as np

    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


METRIC_COLUMNS = ("round", "episodes", "samples", "train_loss", "action_accuracy", "closed_loop_success")


def test_train_baseline_sigkilled_after_a_round_resumes_to_the_same_parameters(smoke_run, tmp_path):
    """The session's smoke run is the reference: the same command SIGKILLed after round 0, then --resume."""
    import csv

    flags = ["train-baseline", *SMOKE_RUN_FLAGS]
    killed = tmp_path / "killed"
    _kill_when([sys.executable, "-m", "mjx_visuomotor.cli", *flags, "--out", str(killed)],
               lambda: checkpoint.latest(killed / "checkpoints") is not None)
    assert checkpoint.rounds(killed / "checkpoints") == [0]
    assert cli.main([*flags, "--out", str(killed), "--resume"]) == 0
    ref, res = (checkpoint.load_policy(checkpoint.latest(d / "checkpoints"))[0] for d in (smoke_run, killed))
    assert _same_leaves(ref, res)
    rows = [[{k: r[k] for k in METRIC_COLUMNS} for r in csv.DictReader(open(d / "metrics.csv"))]
            for d in (smoke_run, killed)]
    assert rows[0] == rows[1] and len(rows[0]) == 2


def test_meta_train_sigkilled_midway_resumes_to_the_same_meta_parameters(smoke_run, meta_run, tmp_path):
    """The session's meta run is the reference: the same command SIGKILLed after its first checkpoint, then
    --resume: the same meta-parameters and metrics rows."""
    from mjx_visuomotor.app import meta_train

    flags = meta_run_flags(smoke_run)
    killed = tmp_path / "killed"
    _kill_when([sys.executable, "-m", "mjx_visuomotor.cli", *flags, "--out", str(killed)],
               lambda: checkpoint.latest(killed / "checkpoints", "step") is not None)
    assert 2 in checkpoint.rounds(killed / "checkpoints", "step") and not (killed / "summary.json").exists()
    assert cli.main([*flags, "--out", str(killed), "--resume"]) == 0
    a, b = (meta_train.load(d).meta_params for d in (meta_run, killed))
    assert _same_leaves(a, b)
    rows = [(d / "metrics.csv").read_text().splitlines() for d in (meta_run, killed)]
    assert len(rows[0]) == len(rows[1]) == 1 + 6
    assert [r.split(",")[:3] for r in rows[0]] == [r.split(",")[:3] for r in rows[1]]  # step, losses


def test_meta_train_extended_by_resume_with_more_meta_steps_follows_the_longer_run(smoke_run, meta_run, tmp_path,
                                                                                   capsys):
    """2 meta-steps, then `--resume --meta-steps 4`: the same metrics rows as the session's 12-step meta run at
    steps 2 and 4 (the outer rate is constant, so a longer run is the shorter one continued). Fewer steps, or
    another field changed, is refused before any work, naming the field, and config.json is left as it was."""
    import json

    from mjx_visuomotor.app import meta_train

    flags = meta_run_flags(smoke_run)
    at = flags.index("--meta-steps") + 1

    def steps(n: int) -> list[str]:
        return [*flags[:at], str(n), *flags[at + 1:]]

    out = tmp_path / "extended"
    assert cli.main([*steps(2), "--out", str(out)]) == 0
    assert meta_train.load(out).info["step"] == 2
    older = json.loads((out / "config.json").read_text())  # as written before MetaConfig had rates_lr
    assert older["meta_train"]["meta"].pop("rates_lr") is None
    (out / "config.json").write_text(json.dumps(older))
    assert cli.main([*steps(4), "--out", str(out), "--resume"]) == 0
    assert meta_train.load(out).info["step"] == 4
    saved = json.loads((out / "config.json").read_text())
    assert saved["meta_train"]["meta"]["meta_steps"] == 4 and saved["extended"] == [{"meta.meta_steps": [2, 4]}]
    assert saved["meta_train"]["meta"]["rates_lr"] is None
    rows = [(d / "metrics.csv").read_text().splitlines() for d in (meta_run, out)]
    assert len(rows[1]) == 1 + 2 and [r.split(",")[:3] for r in rows[0][:3]] == [r.split(",")[:3] for r in rows[1]]
    capsys.readouterr()
    assert cli.main([*steps(2), "--out", str(out), "--resume"]) == 2
    assert "meta.meta_steps: 4 vs 2 (a run can be extended, never shortened)" in capsys.readouterr().err
    assert cli.main([*steps(6), "--inner-lr", "0.5", "--out", str(out), "--resume"]) == 2
    assert "inner_lr" in capsys.readouterr().err
    assert json.loads((out / "config.json").read_text()) == saved


def test_config_diff_counts_a_field_added_later_as_none_as_no_difference():
    """An option added to a config after a run was written (absent there, None by default) keeps the run
    resumable; any other value of it, or a field that is absent on one side and set on the other, is a difference."""
    assert runs.config_diff({"meta": {"k": 1}}, {"meta": {"k": 1, "rates_lr": None}}) == []
    assert runs.config_diff({"meta": {"k": 1, "rates_lr": None}}, {"meta": {"k": 1}}) == []
    assert runs.config_diff({"meta": {"k": 1}}, {"meta": {"k": 1, "rates_lr": 0.1}}) == \
        ["meta.rates_lr: '<missing>' vs 0.1"]
    assert runs.config_diff({"a": None}, {"a": 0}) == ["a: None vs 0"]
    assert runs.config_diff({"a": [1, 2]}, {"a": [1, 3]}) == ["a: [1, 2] vs [1, 3]"]
