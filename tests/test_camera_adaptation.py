"""Camera adaptation end to end at smoke size, on the session's smoke baseline and meta run (conftest): multi-view
data, the real view loss, meta-training (resume exact), the three adaptation arms through the CLI, the frozen
policy left bit-identical, and bad input."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from conftest import assert_wilson

from mjx_visuomotor import cameras, cli, presets, sysinfo
from mjx_visuomotor.app import meta_train
from mjx_visuomotor.learn import adapt, checkpoint, meta, views


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def test_meta_run_folder_views_and_metrics(meta_run):
    summary = json.loads((meta_run / "summary.json").read_text())
    assert summary["train_cameras"] == [0, 2, 3, 4, 5] and summary["test_cameras"] == [1]
    assert summary["zero_shot_loss"][0] == 0.0 and all(x > 0 for x in summary["zero_shot_loss"][1:])
    v = views.ViewSet.load(meta_run / "data" / "views.hdf5")
    assert v.images.shape[0] == 6 and v.num_episodes == 4
    assert v.camera_index(cameras.CANONICAL[3]) == 3
    # the baseline camera's re-render reproduces the collected trajectories' external view
    from mjx_visuomotor import data

    ep = data.read_episode(meta_run / "data" / "trajectories.hdf5", 0)
    first = v.images[0][v.episode == 0]
    assert np.mean(first != ep.images["external_0"]) < 1e-3
    rows = (meta_run / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 6 and rows[0].startswith("step,meta_loss")  # 12 meta-steps, evaluated every 2
    assert (meta_run / "meta_curve.png").stat().st_size > 1000
    assert checkpoint.latest(meta_run / "checkpoints", "step").name == "step_000012"


def test_meta_training_leaves_the_policy_bit_identical_and_moves_only_the_external_encoder(smoke_run, meta_run):
    m = meta_train.load(meta_run)
    base = m.baseline
    theta0, frozen = meta.split_encoder(base.params)
    assert not _leaves_equal(m.meta_params["theta"], theta0)  # meta-training changed the initialisation
    # the frozen part is an argument of the loss, never differentiated: grads have theta's structure only
    v = views.ViewSet.load(meta_run / "data" / "views.hdf5")
    tg = views.targets(base.params, base.policy, v)
    theta, frozen = meta_train.frozen_pytree(base.params, tg, False)
    frozen_copy = jax.tree.map(np.array, frozen)
    loss_fn = meta.view_loss(base.policy)
    tasks, _ = views.sample_tasks(np.random.default_rng(0), v, tg, [1, 2], 2, 4, 4)
    _, grads = meta.meta_gradient(meta.init_meta_params(theta, meta.MetaConfig()), frozen, tasks, loss_fn)
    assert jax.tree.structure(grads["theta"]) == jax.tree.structure(theta)
    assert _leaves_equal(frozen, frozen_copy)
    # after a fresh load the baseline checkpoint is exactly what it was
    again = meta_train.load_baseline(smoke_run)
    assert _leaves_equal(again.params, base.params)


def test_meta_train_reports_progress_after_every_meta_step(smoke_run, tmp_path):
    """What the study's progress bar follows (resume exactness: test_run_safety, through a SIGKILL)."""
    cfg = presets.meta_train("smoke")
    fractions = []
    meta_train.meta_train(cfg, smoke_run, tmp_path / "run", progress=False, log=None, on_progress=fractions.append)
    assert fractions == [(s + 1) / cfg.meta.meta_steps for s in range(cfg.meta.meta_steps)]


def test_adapt_arms_through_the_cli(meta_run, tmp_path, capsys):
    outs = {}
    for arm in ("none", "finetune", "maml"):
        out = tmp_path / arm
        rc = cli.main(["adapt", "--meta", str(meta_run), "--camera", "1", "--episodes", "0" if arm == "none" else "2",
                       "--arm", arm, "--steps", "3", "--eval-episodes", "2", "--out", str(out), "--no-progress",
                       "--workers", "1", *(["--control", "external:shuffled"] if arm == "finetune" else [])])
        text = capsys.readouterr().out
        assert rc == 0
        assert "closed-loop" in text and "action accuracy" in text and "baseline camera" in text
        outs[arm] = json.loads((out / "summary.json").read_text())
        assert outs[arm]["arm"] == arm
        onp, (lo, hi) = outs[arm]["on_policy_accuracy"], outs[arm]["on_policy_ci95"]
        assert_wilson(onp, lo, hi, n=2 * 40)  # 2 closed-loop episodes x 40 steps, scipy's interval
        assert f"on-policy acc.    {onp:.3f}" in text
    assert outs["none"]["steps"] == 0 and outs["finetune"]["steps"] == 3
    # finetune starts from the baseline encoder, maml from the meta-learned one: their first losses differ
    assert outs["finetune"]["loss_first"] != outs["maml"]["loss_first"]
    # the adapted checkpoint is a policy checkpoint: mjxv evaluate reads it; its frozen parts are the baseline's
    base = meta_train.load(meta_run).baseline
    params, _, m = checkpoint.load_policy(tmp_path / "maml" / "checkpoint")
    _, frozen_adapted = meta.split_encoder(params)
    _, frozen_base = meta.split_encoder(base.params)
    assert _leaves_equal(frozen_adapted, frozen_base)
    assert m["adapt"]["arm"] == "maml"
    # ... and scores it at the adapted camera (canonical 1 = az 90) exactly as adapt did: one scoring path
    capsys.readouterr()
    rc = cli.main(["evaluate", "--checkpoint", str(tmp_path / "maml" / "checkpoint"), "--camera", "90,30,0.9,50",
                   "--episodes", "2", "--json", "--no-progress", "--workers", "1"])
    ev = json.loads(capsys.readouterr().out)
    assert rc == 0 and ev["camera"] == cameras.CANONICAL[1].to_dict()
    rc = cli.main(["evaluate", "--checkpoint", str(tmp_path / "finetune" / "checkpoint"), "--camera", "90,30,0.9,50",
                   "--episodes", "2", "--json", "--no-progress", "--workers", "1", "--control", "external_0:shuffled"])
    ft = json.loads(capsys.readouterr().out)  # the view control, scored alike by adapt and evaluate
    assert rc == 0 and ft["controls"]["external_0_shuffled"]["success_rate"] == outs["finetune"]["controls"][
        "external_0_shuffled"]["success"] and outs["maml"]["controls"] == {}
    assert ev["action_accuracy"]["accuracy"] == outs["maml"]["action_accuracy"]
    assert ev["closed_loop"]["success_rate"] == outs["maml"]["closed_loop_success"]
    assert ev["closed_loop"]["on_policy"]["accuracy"] == outs["maml"]["on_policy_accuracy"]
    # the saved config re-runs the same adaptation: same data, same steps, same metrics
    saved = json.loads((tmp_path / "maml" / "config.json").read_text())["adapt"]
    assert saved["arm"] == "maml" and saved["camera"] == "1" and saved["steps"] == 3 and saved["baseline"] is None
    rc = cli.main(["adapt", "--config", str(tmp_path / "maml"), "--out", str(tmp_path / "again"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 0, err
    again = json.loads((tmp_path / "again" / "summary.json").read_text())
    for k in ("loss_first", "loss_last", "action_accuracy", "closed_loop_success", "episodes", "steps"):
        assert again[k] == outs["maml"][k], k
    # a flag overrides the file's value; a source flag replaces the file's source
    rc = cli.main(["adapt", "--config", str(tmp_path / "maml"), "--arm", "none", "--episodes", "0",
                   "--eval-episodes", "1", "--out", str(tmp_path / "over"), "--json", "--no-progress"])
    assert rc == 0 and json.loads(capsys.readouterr().out)["arm"] == "none"
    base_run = str(meta_train.load(meta_run).baseline.run)
    rc = cli.main(["adapt", "--config", str(tmp_path / "maml"), "--baseline", base_run, "--arm", "finetune",
                   "--eval-episodes", "0", "--out", str(tmp_path / "src"), "--no-progress"])
    assert rc == 0
    assert json.loads((tmp_path / "src" / "config.json").read_text())["adapt"]["baseline"] == base_run
    # bad config files: exit 2 before any work, naming the file and the field
    (tmp_path / "bad").mkdir()
    cases = {"notjson": ("{", "not readable JSON"),
             "other": (json.dumps({"train": {}}), "no 'adapt' section (it holds ['train'])"),
             "unknown": (json.dumps({"adapt": {"stepz": 3}}), "unknown field(s) ['stepz']"),
             "arm": (json.dumps({"adapt": {**saved, "arm": "mam"}}), "arm='mam' must be one of"),
             "list": (json.dumps({"adapt": {**saved, "steps": [3]}}), "steps=[3] must be a number or a string"),
             "neg": (json.dumps({"adapt": {**saved, "steps": -1}}), "--steps must be >= 0, got -1")}
    for name, (text, message) in cases.items():
        f = tmp_path / "bad" / f"{name}.json"
        f.write_text(text)
        rc = cli.main(["adapt", "--config", str(f), "--out", str(tmp_path / "never")])
        err = capsys.readouterr().err
        assert rc == 2 and message in err, (name, err)
    rc = cli.main(["adapt", "--config", str(tmp_path / "nowhere"), "--out", str(tmp_path / "never")])
    assert rc == 2 and "no such file" in capsys.readouterr().err
    assert cli.main(["adapt", "--meta", str(meta_run), "--out", str(tmp_path / "never")]) == 2
    assert "give --camera" in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_adapt_fit_lowers_the_loss_and_keeps_the_frozen_part(meta_run):
    base = meta_train.load(meta_run).baseline
    v = views.ViewSet.load(meta_run / "data" / "views.hdf5")
    tg = views.targets(base.params, base.policy, v)
    theta, frozen = meta_train.frozen_pytree(base.params, tg, False)
    frozen_copy = jax.tree.map(np.array, frozen)
    theta_copy = jax.tree.map(np.array, theta)
    cfg = adapt.AdaptConfig(steps=25, lr=3e-3, batch_size=32)
    new, info = adapt.fit(theta, frozen, v, tg, meta.view_loss(base.policy), cfg, camera=1)
    assert np.mean(info["losses"][-5:]) < 0.8 * np.mean(info["losses"][:5])
    assert _leaves_equal(frozen, frozen_copy) and _leaves_equal(theta, theta_copy)  # inputs untouched
    assert not _leaves_equal(new, theta)


def test_action_consistency_term(meta_run):
    base = meta_train.load(meta_run).baseline
    v = views.ViewSet.load(meta_run / "data" / "views.hdf5")
    tg = views.targets(base.params, base.policy, v)
    theta, frozen = meta_train.frozen_pytree(base.params, tg, True)
    idx = np.arange(16)
    plain = meta.view_loss(base.policy)
    both = meta.view_loss(base.policy, 0.5)
    b = views.batch(v, tg, 2, idx, action=True)
    lp, la = float(plain(theta, frozen, b)), float(both(theta, frozen, b))
    assert la > lp > 0
    # at the baseline camera the adapted encoder is the baseline one: both terms vanish
    b0 = views.batch(v, tg, 0, idx, action=True)
    assert float(both(theta, frozen, b0)) < 1e-10


@pytest.mark.parametrize("argv, message", [
    (["adapt", "--baseline", "X", "--camera", "1", "--arm", "maml"], "--arm maml starts from a meta-learned"),
    (["adapt", "--baseline", "X", "--camera", "9", "--arm", "none", "--episodes", "0"], "canonical camera index"),
    (["adapt", "--baseline", "X", "--camera", "1", "--arm", "finetune", "--episodes", "0"], "--episodes must be >= 1"),
    (["adapt", "--camera", "1"], "give exactly one of --meta"),
    (["adapt", "--baseline", "X", "--camera", "90,30,0.0,50", "--arm", "none", "--episodes", "0"],
     "CameraConfig.distance must be > 0"),
    (["meta-train", "--baseline", "X", "--heldout-camera", "0"], "--heldout-camera must be >= 1 and <= 5, got 0"),
    (["meta-train", "--baseline", "X", "--protocol", "sampled", "--heldout-camera", "2"], "applies to --protocol"),
    (["meta-train", "--baseline", "X", "--meta-batch", "0"], "--meta-batch must be >= 1"),
])
def test_cli_refuses_bad_values_before_any_work(argv, message, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as e:  # argparse refuses a value its type cannot parse
        rc = e.code
    assert rc == 2
    assert message in capsys.readouterr().err


def test_cli_missing_baseline_is_a_runtime_error(tmp_path, capsys):
    assert cli.main(["meta-train", "--baseline", str(tmp_path / "nope"), "--preset", "smoke"]) == 1
    assert "no such checkpoint or run folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli.main(["meta-train", "--baseline", str(tmp_path / "empty"), "--preset", "smoke",
                     "--out", str(tmp_path / "o")]) == 1
    assert "no complete round checkpoint" in capsys.readouterr().err


def test_view_set_needs_an_external_camera(smoke_run, tmp_path):
    from mjx_visuomotor import data

    with pytest.raises(ValueError, match="no external camera"):
        views.ViewSet.load(smoke_run / "data" / "heldout.hdf5").camera_index(cameras.CANONICAL[2])
    bad = tmp_path / "bad.hdf5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(data.DatasetError):
        views.ViewSet.load(bad)


def test_protocol_cameras():
    cams, train_ids, test_ids = meta_train.protocol_cameras(presets.meta_train("cpu", heldout_camera=3),
                                                            cameras.BASELINE)
    assert len(cams) == 6 and test_ids == [3] and 3 not in train_ids and 0 in train_ids
    cams, train_ids, test_ids = meta_train.protocol_cameras(
        presets.meta_train("cpu", protocol="sampled", train_cameras=3, test_cameras=2), cameras.BASELINE)
    assert len(cams) == 6 and train_ids == [0, 1, 2, 3] and test_ids == [4, 5]
    narrow = cameras.CameraRanges(azimuth=2.0, elevation=1.0, distance=0.01, target=0.0, fovy=0.5, roll=0.0)
    cams, _, _ = meta_train.protocol_cameras(presets.meta_train("cpu", protocol="sampled", camera_ranges=narrow),
                                             cameras.BASELINE)  # the config's box, not the default one
    assert all(abs(c.azimuth - cameras.BASELINE.azimuth) <= 2.0 for c in cams[1:])
    assert any(abs(c.azimuth - cameras.BASELINE.azimuth) > 1e-3 for c in cams[1:])
    cfg = presets.meta_train("cpu", protocol="sampled", camera_ranges=narrow)  # so its config.json records the box
    assert meta_train.config_from_dict(cfg.to_dict()).camera_ranges == narrow
    assert "camera_ranges" not in presets.meta_train("cpu", protocol="sampled").to_dict()  # older configs match
    moved = cameras.CANONICAL[1]
    with pytest.raises(ValueError, match="use protocol 'sampled'"):
        meta_train.protocol_cameras(presets.meta_train("cpu"), moved)
    with pytest.raises(ValueError, match="heldout_camera"):
        presets.meta_train("cpu", heldout_camera=6)


def test_maml_meta_tests_with_exactly_the_meta_runs_inner_loop(meta_run):
    """rule "inner": the adaptation is `meta.inner_loop` itself, with the meta run's own K and rates, on a support
    batch of the new states: bit for bit what an independent call of meta.inner_loop gives."""
    import functools

    from mjx_visuomotor import seeding

    m = meta_train.load(meta_run)
    base = m.baseline
    v = views.ViewSet.load(meta_run / "data" / "views.hdf5")
    tg = views.targets(base.params, base.policy, v)
    theta, frozen = meta_train.frozen_pytree(base.params, tg, False)
    loss_fn = meta.view_loss(base.policy)
    cfg = adapt.AdaptConfig(rule="inner", inner_batch=16, seed=3)
    got, info = adapt.inner_fit(m.meta_params, frozen, v, tg, loss_fn, cfg, camera=1)
    idx = views.sample_indices(seeding.numpy_rng(3, seeding.Salt.ADAPT_BATCHES), np.arange(v.num_states), 16)
    support = views.batch(v, tg, 1, idx)
    want, losses = jax.jit(functools.partial(meta.inner_loop, loss_fn))(m.meta_params["theta"], m.meta_params["lrs"],
                                                                         frozen, support)
    assert _leaves_equal(got, want) and info["losses"] == [float(x) for x in np.asarray(losses)]
    assert info["steps"] == m.config.meta.inner_steps == 1 and not _leaves_equal(got, m.meta_params["theta"])


def test_meta_training_over_a_camera_distribution_never_sees_its_test_cameras(smoke_run, tmp_path):
    """Protocol "distribution": every meta-step's tasks are fresh cameras drawn from the box (camera s * T + t of
    the meta-camera stream), rendered from the stored trajectories; the meta-test cameras come from the test stream.
    The two streams share no key, so the camera sets are disjoint by construction (and here, in fact)."""
    cfg = presets.meta_train("smoke", protocol="distribution", test_cameras=2)
    summary = meta_train.meta_train(cfg, smoke_run, tmp_path / "dist", progress=False, log=None)
    base = meta_train.load_baseline(smoke_run)
    train = cfg.train_distribution(base.camera).cameras(range(cfg.meta.meta_steps * cfg.meta.meta_batch))
    test = [cameras.CameraConfig.from_dict(c) for c in summary["cameras"][1:]]
    assert test == list(cfg.test_distribution(base.camera).cameras(range(2))) and summary["train_cameras"] == []
    assert not {c.to_json() for c in train} & {c.to_json() for c in test}
    assert len({c.to_json() for c in train}) == len(train) == 8  # a fresh camera for every task
    assert all(cfg.train_distribution(base.camera).contains(c) for c in [*train, *test])
    assert summary["meta_steps"] == cfg.meta.meta_steps and np.isfinite(summary["meta_loss"])


def test_the_adaptation_benchmark_at_sampled_cameras_writes_every_arm_json_and_png(meta_run, tmp_path):
    """`benchmarks/adaptation_sampled.py` on the session's meta run, at its smallest: one camera
    from the test stream, N = 1, the Adam steps sweep 2, 4."""
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
    import adaptation_sampled

    out = tmp_path / "sampled.json"
    assert adaptation_sampled.main(["--meta", str(meta_run), "--n-cameras", "1", "--outside",
                                  "0", "--canonical", "--seeds", "1", "--episodes", "1", "--steps-grid", "2", "4",
                                  "--steps-episodes", "1", "--eval-episodes", "1", "--workers", "1",
                                  "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    k = meta_train.load(meta_run).config.meta.inner_steps
    cells = sorted((r["kind"], r["arm"], r["steps"]) for r in d["rows"])
    assert cells == sorted(("sampled", arm, steps) for arm, steps in
                           (("none", 0), ("maml", k), ("finetune", 2), ("finetune", 4), ("finetune_k", k)))
    by = {(r["arm"], r["steps"]): r for r in d["rows"]}
    full, snap = by[("finetune", 4)], by[("finetune", 2)]
    assert snap["compute_s"] == round(full["compute_s"] * 2 / 4, 3) and full["compute_s"] > 0
    assert snap["closed_loop_success"] is not None and snap["action_accuracy"] is not None
    # the first arm renders the N new episodes, the others reuse them
    assert by[("maml", k)]["data_s"] > by[("finetune", 4)]["data_s"]
    assert [s["kind"] for s in d["summary"]] == ["sampled"] * 5
    assert out.with_suffix(".png").stat().st_size > 10_000


def test_the_sampled_benchmark_adds_a_randomized_baseline_and_keeps_only_the_arms_asked_for(meta_run, smoke_run,
                                                                                           tmp_path):
    """`--randomized-baseline RUN --arms ...`: a camera-randomised train-baseline run (no meta run of its own) is
    scored zero shot and fine-tuned at the meta run's unseen cameras, scratch (named, so measured) retrains a
    policy there, and no other arm is measured."""
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
    import adaptation_sampled

    out = tmp_path / "randomized.json"
    assert adaptation_sampled.main(["--meta", str(meta_run), "--randomized-baseline",
                                  str(smoke_run), "--arms", "none", "randomized_none", "randomized_finetune", "scratch",
                                  "--n-cameras", "1", "--outside", "0", "--canonical", "--seeds", "1", "--episodes",
                                  "1", "--steps-grid", "2", "--steps-episodes", "1", "--eval-episodes", "1",
                                  "--workers", "1", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert sorted((r["arm"], str(r["steps"])) for r in d["rows"]) == [
        ("none", "0"), ("randomized_finetune", "2"), ("randomized_none", "0"), ("scratch", "None")]
    assert d["randomized_baseline_run"] == sysinfo.repo_relative(smoke_run) and d["randomized_baseline_camera"] is not None
    # the same baseline given twice scores the same zero shot: one scoring path
    by = {r["arm"]: r for r in d["rows"]}
    assert by["none"]["closed_loop_success"] == by["randomized_none"]["closed_loop_success"]
    # scratch: a policy trained on the one new episode, scored by the same path (both metrics, its time)
    s = by["scratch"]
    assert s["episodes"] == 1 and s["fit_s"] > 0 and s["closed_loop_success"] is not None
    assert s["action_accuracy"] is not None and s["on_policy_accuracy"] is not None
    assert s["camera"] == by["none"]["camera"] and s["seed"] == 0
    # --plot-only redraws the figure from the file alone (no --meta, nothing measured)
    png = out.with_suffix(".png")
    png.unlink()
    assert adaptation_sampled.main(["--plot-only", str(out)]) == 0
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("flags, message", [
    (["--arms", "randomized_none"], "needs --randomized-baseline or --randomized-meta"),
    (["--randomized-baseline", "X", "--arms", "randomized_maml"], "randomized_maml needs --randomized-meta"),
    (["--randomized-baseline", "no-such-run"], "--randomized-baseline no-such-run: no such run folder"),
    (["--arms", "bogus"], "invalid choice: 'bogus'"),
    (["--plot-only", "no-such.json"], "--plot-only no-such.json: not a result file of this benchmark"),
])
def test_the_sampled_benchmark_refuses_bad_arm_flags_before_any_work(flags, message, capsys, tmp_path):
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
    import adaptation_sampled

    with pytest.raises(SystemExit) as e:
        adaptation_sampled.main(["--meta", str(tmp_path), *flags])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_shared_adaptation_episodes_are_reused_only_for_their_own_camera_and_count(tmp_path):
    """Arms of one (camera, N, seed) share a file of new episodes; a file made for another camera or another N is
    rendered again, never silently reused."""
    import types

    from mjx_visuomotor import collect
    from mjx_visuomotor.app import adaptation
    from mjx_visuomotor.sim import env as envm
    from mjx_visuomotor.sim import objects

    path = tmp_path / "shared.hdf5"
    collect.collect(path, objects.canonical_object_configs()[:1], [cameras.BASELINE, cameras.CANONICAL[1]],
                    envm.EnvConfig(), collect.CollectConfig(image_size=32, render_workers=1))
    base = types.SimpleNamespace(camera=cameras.BASELINE)
    assert adaptation._reusable(path, base, cameras.CANONICAL[1], 1)
    assert not adaptation._reusable(path, base, cameras.CANONICAL[2], 1)
    assert not adaptation._reusable(path, base, cameras.CANONICAL[1], 2)
    assert not adaptation._reusable(tmp_path / "none.hdf5", base, cameras.CANONICAL[1], 1)


def test_the_one_camera_benchmark_no_longer_forwards_to_the_sampled_one(capsys):
    """Every arm at unseen cameras is the study's plan (`mjxv reproduce --preset unseen`) or
    benchmarks/adaptation_sampled.py called by name: adaptation_speed.py does not scan its argv for it."""
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
    import adaptation_speed

    with pytest.raises(SystemExit) as e:
        adaptation_speed.main(["--cameras", "sampled", "--meta", "no-such-run"])
    assert e.value.code == 2 and "unrecognized arguments: --cameras sampled" in capsys.readouterr().err
