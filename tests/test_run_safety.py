"""Run folders under faults: a second process pointed at a folder in use is refused (naming the holder), and a
training loss that overflows stops the run naming where, leaving no checkpoint of the bad round."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import pytest

from mjx_visuomotor import cli, presets
from mjx_visuomotor.learn import checkpoint, train

HOLDER = """
import pathlib, sys, time
from mjx_visuomotor.learn import train
train.prepare_folder(pathlib.Path(sys.argv[1]), "test", {"a": 1}, resume=False, overwrite=False)
print("ready", flush=True)
time.sleep(60)
"""


def test_a_folder_in_use_by_another_process_is_refused_then_free_after_it_dies(tmp_path):
    root = tmp_path / "run"
    child = subprocess.Popen([sys.executable, "-c", HOLDER, str(root)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        for resume, overwrite in ((True, False), (False, True)):
            with pytest.raises(train.RunFolderError, match=rf"in use by another process \(pid {child.pid}\)"):
                train.prepare_folder(root, "test", {"a": 1}, resume=resume, overwrite=overwrite)
        assert (root / "config.json").is_file()  # --overwrite was refused before deleting anything
    finally:
        child.kill()
        child.wait()
    train.prepare_folder(root, "test", {"a": 1}, resume=True, overwrite=False)  # the lock died with its holder
    train.prepare_folder(root, "test", {"a": 1}, resume=True, overwrite=False)  # and this process may re-enter


def test_an_overflowing_loss_stops_training_naming_round_epoch_and_step(tmp_path):
    cfg = dataclasses.replace(presets.SMOKE, learning_rate=1e30, rounds=1, eval_episodes=0)
    with pytest.raises(FloatingPointError, match=r"training round 0, epoch 0, step \d+: the loss is nan"):
        train.train(cfg, tmp_path / "run", progress=False, log=None)
    assert checkpoint.latest(tmp_path / "run" / "checkpoints") is None


def test_the_cli_reports_a_numerical_fault_as_a_runtime_error(tmp_path, capsys, monkeypatch):
    real = presets.get
    monkeypatch.setattr(presets, "get", lambda name, **kw: dataclasses.replace(real(name, **kw), learning_rate=1e30))
    rc = cli.main(["train-baseline", "--preset", "smoke", "--rounds", "1", "--eval-episodes", "0", "--out",
                   str(tmp_path / "run"), "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "mjxv train-baseline: error: training round 0" in err and "Traceback" not in err
    assert os.path.isdir(tmp_path / "run")
