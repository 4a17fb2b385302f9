"""TensorBoard event files beside metrics.csv: train-baseline and meta-train (the session's runs, through the
command line) log per-step losses while they train and their per-round / per-evaluation metrics, equal to the
metrics files."""

import json

import pytest

from mjx_visuomotor.app import events


def test_train_baseline_writes_step_losses_and_round_metrics(smoke_run):
    scalars = events.read_scalars(smoke_run / events.FOLDER)
    history = json.loads((smoke_run / "metrics.json").read_text())
    steps = [h["steps"] for h in history]
    loss = scalars["train/loss"]
    # one loss every 10 steps of every round, on one global step axis
    expected = [sum(steps[:r]) + k for r, n in enumerate(steps) for k in range(0, n, 10)]
    assert [s for s, _ in loss] == expected and all(v > 0 for _, v in loss)
    for name in ("closed_loop_success", "action_accuracy", "train_loss"):
        got = scalars[f"round/{name}"]
        assert [s for s, _ in got] == [sum(steps[:r + 1]) for r in range(len(history))]
        assert [v for _, v in got] == pytest.approx([h[name] for h in history], abs=1e-6), name


def test_meta_train_writes_every_meta_step_and_every_evaluation(meta_run):
    scalars = events.read_scalars(meta_run / events.FOLDER)
    history = json.loads((meta_run / "metrics.json").read_text())
    assert [s for s, _ in scalars["train/meta_loss"]] == list(range(1, 13))  # 12 meta-steps
    got = scalars["eval/test_loss_maml"]
    assert [s for s, _ in got] == [h["step"] for h in history] == list(range(2, 13, 2))
    assert [v for _, v in got] == pytest.approx([h["test_loss_maml"] for h in history], rel=1e-6)
    # the meta-step losses logged at evaluation steps are the rows' own
    by_step = dict(scalars["train/meta_loss"])
    assert [by_step[h["step"]] for h in history] == pytest.approx([h["meta_loss"] for h in history], rel=1e-6)


def test_non_finite_and_missing_values_are_skipped(tmp_path):
    log = events.EventLog(tmp_path)
    log.scalars(0, {"a": 1.0, "b": None, "c": float("nan")})
    log.scalars(5, {"a": 2.5})
    log.close()
    assert events.read_scalars(tmp_path / events.FOLDER) == {"a": [(0, 1.0), (5, 2.5)]}
