"""Scoring (`learn.scoring`): Wilson intervals, action-prediction accuracy on held-out data, closed-loop success,
and `score`, the one path that returns both."""

import json

import h5py
import jax
import numpy as np
import pytest
from conftest import wilson_reference

from mjx_visuomotor import cameras, collect, observation, render, rollout
from mjx_visuomotor.data import schema
from mjx_visuomotor.learn import nets, policy, scoring
from mjx_visuomotor.sim import objects

SIZE = 48
CFG = policy.PolicyConfig(encoder=nets.EncoderConfig(width=4, groups=4, stage_sizes=(1, 1)), hidden=(16,))
CENTER = np.asarray(policy._CENTER, np.float64)


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    path = tmp_path_factory.mktemp("eval") / "h.hdf5"
    collect.collect(path, objects.sample_object_configs(5, 2), [cameras.BASELINE],
                    cfg=collect.CollectConfig(image_size=SIZE), progress=False)
    return path


@pytest.fixture(scope="module")
def labels(heldout):
    """Every step's expert label (N, 4), read with h5py (independently of DemoLoader)."""
    with h5py.File(heldout, "r") as f:
        demos = sorted(f[schema.DATA_GROUP], key=lambda d: int(d.split("_")[1]))
        return np.concatenate([f[schema.DATA_GROUP][d]["actions"][()] for d in demos]).astype(np.float64)


@pytest.fixture(scope="module")
def params():
    return policy.init(jax.random.PRNGKey(0), CFG, image_size=SIZE)


def forced(params, xyz, logit):
    """params whose head ignores its input: predicted xyz = `xyz` (m), gripper logit = `logit`, every sample."""
    out = params["head"]["out"]
    bias = np.concatenate([(np.asarray(xyz) - CENTER) / policy.XYZ_SCALE, [logit]]).astype(np.float32)
    head = {**params["head"], "out": {"kernel": np.zeros_like(out["kernel"]), "bias": bias}}
    return {**params, "head": head}


def _drop_seconds(d):
    return {k: v for k, v in d.items() if k != "seconds"}


# --- Wilson interval ---------------------------------------------------------------------------------------------

def test_wilson_interval_known_values():
    for k, n in ((8, 10), (5, 10), (1, 3), (37, 80), (99, 100), (1, 1000)):  # scipy's, computed independently
        np.testing.assert_allclose(scoring.wilson_interval(k, n), wilson_reference(k, n), atol=1e-6)
    np.testing.assert_allclose(scoring.wilson_interval(8, 10), (0.4901624, 0.9433178), atol=1e-6)
    np.testing.assert_allclose(scoring.wilson_interval(5, 10), (0.2365931, 0.7634069), atol=1e-6)
    lo, hi = scoring.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775328, abs=1e-6)
    lo, hi = scoring.wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.2775328, abs=1e-6)
    assert scoring.wilson_interval(0, 0) == (0.0, 1.0)
    assert scoring.wilson_interval(np.int64(3), np.int64(4)) == scoring.wilson_interval(3, 4)
    lo99, hi99 = scoring.wilson_interval(8, 10, z=2.575829)  # 99%: wider
    assert lo99 < 0.4901624 and hi99 > 0.9433178


@pytest.mark.parametrize("k, n, z", [(11, 10, scoring.Z95), (-1, 10, scoring.Z95), (1, -1, scoring.Z95),
                                     (0.5, 10, scoring.Z95), (1, 10.0, scoring.Z95), (True, 10, scoring.Z95),
                                     (1, 10, 0.0), (1, 10, float("nan"))])
def test_wilson_interval_refuses_bad_input(k, n, z):
    with pytest.raises(ValueError, match=r"successes|z="):
        scoring.wilson_interval(k, n, z)


# --- action accuracy ---------------------------------------------------------------------------------------------

def test_predictions_equal_to_the_labels_are_all_correct(labels):
    logit = np.where(labels[:, 3] > policy.GRIPPER_CLOSE_THRESHOLD, 1.0, -1.0)
    within, agree, err = scoring.prediction_hits(labels[:, :3], logit, labels)
    assert within.all() and agree.all() and np.all(err == 0)
    within, agree, _ = scoring.prediction_hits(labels[:, :3] + [0.0, 0.0, 0.021], -logit, labels)
    assert not within.any() and not agree.any()


def test_accuracy_of_a_constant_prediction_matches_numpy(heldout, labels, params):
    c = labels[40, :3]  # one label: a fraction of the others lie within 2 cm of it
    p = forced(params, c, 3.0)  # always "close"
    res = scoring.action_accuracy(p, CFG, heldout, image_size=SIZE, batch_size=64)
    pred = (CENTER + policy.XYZ_SCALE * ((c - CENTER) / policy.XYZ_SCALE).astype(np.float32)).astype(np.float32)
    dist = np.linalg.norm(pred.astype(np.float64) - labels[:, :3], axis=1)
    assert np.abs(dist - 0.02).min() > 1e-5  # no label on the boundary: float rounding cannot flip a count
    within, close = dist <= 0.02, labels[:, 3] > 0.5
    assert 0 < within.sum() < len(labels) and 0 < close.sum() < len(labels)  # the counts are informative
    assert res["n"] == len(labels) == 160
    assert res["xyz_within"] == within.sum() and res["gripper_agree"] == close.sum()
    assert res["correct"] == (within & close).sum()
    assert res["accuracy"] == pytest.approx((within & close).mean())
    np.testing.assert_allclose(res["accuracy_ci"], wilson_reference((within & close).sum(), 160), atol=1e-6)
    assert res["gripper_agreement"] == pytest.approx(close.mean())
    assert res["xyz_error_mean_m"] == pytest.approx(dist.mean(), rel=1e-6)
    assert res["cameras"] == [{"hand": "hand", "external_0": "external_0"}]
    json.dumps(res)
    # A tolerance wider than the workspace: every xyz is within; with "open" everywhere accuracy = open labels.
    res = scoring.action_accuracy(forced(params, c, -3.0), CFG, heldout, image_size=SIZE, batch_size=64,
                                   tolerance=10.0)
    assert res["xyz_within_rate"] == 1.0 and res["correct"] == res["gripper_agree"] == (~close).sum()


def test_padding_the_last_batch_changes_no_count(heldout, labels, params):
    scoring.jitted_predict.cache_clear()
    small = scoring.action_accuracy(params, CFG, heldout, image_size=SIZE, batch_size=7)  # 22 x 7 + 6
    assert scoring.jitted_predict(CFG)._cache_size() == 1  # the padded last batch compiled nothing new
    big = scoring.action_accuracy(params, CFG, heldout, batch_size=64, prefetch=0)  # 64 + 64 + 32, no resolution
    assert small["n"] == big["n"] == 160
    for k in ("correct", "xyz_within", "gripper_agree"):
        assert small[k] == big[k], k
    assert small["xyz_error_mean_m"] == pytest.approx(big["xyz_error_mean_m"], rel=1e-5)
    # The same numbers as one unpadded pass over all 160 steps, in the file's order.
    from mjx_visuomotor import data

    with data.DemoLoader(heldout, cameras=["hand", "external_0"], batch_size=1, seed=0, as_numpy=True) as loader:
        batch = loader.get_batch(np.arange(loader.num_samples))
    np.testing.assert_array_equal(batch["actions"], labels.astype(np.float32))
    xyz, logit, _ = policy.predict(params, batch, CFG)
    within, agree, err = scoring.prediction_hits(xyz, logit, batch["actions"])
    assert (small["xyz_within"], small["gripper_agree"]) == (within.sum(), agree.sum())
    assert 0 < agree.sum() < 160  # an untrained policy: a count that padding rows could change
    assert small["xyz_error_mean_m"] == pytest.approx(err.mean(), rel=1e-5)


def test_the_external_camera_is_chosen_by_configuration(heldout, params):
    res = scoring.action_accuracy(params, CFG, heldout, camera_config=cameras.BASELINE, image_size=SIZE)
    assert res["cameras"] == [{"hand": "hand", "external_0": "external_0"}]
    with pytest.raises(ValueError, match=r"h\.hdf5.*no image camera has the configuration"):
        scoring.action_accuracy(params, CFG, heldout, camera_config=cameras.CANONICAL[1])
    with pytest.raises(ValueError, match=r"h\.hdf5.*no images for camera 'external_3'"):
        scoring.action_accuracy(params, CFG, heldout, camera_config="external_3")
    with pytest.raises(ValueError, match=r"h\.hdf5.*48x48.*requires 84x84"):
        scoring.action_accuracy(params, CFG, heldout, image_size=84)


def test_action_accuracy_refuses_bad_input(heldout, params, tmp_path):
    with pytest.raises(ValueError, match="tolerance=0"):
        scoring.action_accuracy(params, CFG, heldout, tolerance=0)
    with pytest.raises(ValueError, match="tolerance=nan"):
        scoring.action_accuracy(params, CFG, heldout, tolerance=float("nan"))
    with pytest.raises(ValueError, match="missing.hdf5.*does not exist"):
        scoring.action_accuracy(params, CFG, tmp_path / "missing.hdf5")
    with pytest.raises(ValueError, match="heldout is empty"):
        scoring.action_accuracy(params, CFG, [])
    with pytest.raises(ValueError, match="batch_size=0"):
        scoring.action_accuracy(params, CFG, heldout, batch_size=0)
    with pytest.raises(ValueError, match="camera_config must be"):
        scoring.action_accuracy(params, CFG, heldout, camera_config=3)
    with pytest.raises(ValueError, match="params must be"):
        scoring.action_accuracy({"head": {}}, CFG, heldout)
    hand_only = policy.PolicyConfig(encoder=CFG.encoder, hidden=(16,), cameras={"hand": "hand"})
    # A hand-only policy does not look at the external view: the camera it is scored at changes nothing it reads.
    assert scoring.camera_selection(hand_only, cameras.BASELINE) == {"hand": "hand"}
    assert scoring.camera_selection(hand_only) == {"hand": "hand"}


# --- closed loop -------------------------------------------------------------------------------------------------

@pytest.fixture
def renderers(monkeypatch):
    """Renderers that closed_loop_success makes; each records whether it was closed."""
    made = []

    class Recording(render.Renderer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.closed = False
            made.append(self)

        def close(self):
            self.closed = True
            super().close()

    monkeypatch.setattr(render, "Renderer", Recording)
    return made


def test_closed_loop_counts_what_an_independent_rollout_of_the_policy_does(c_env, params, renderers):
    """Whole episodes of a policy: the success and lifted counts and their intervals are those of the same policy
    rolled out independently (`rollout.rollout`, scipy's Wilson interval)."""
    oc = objects.sample_object_configs(4, 3)
    res = scoring.closed_loop_success(params, CFG, cameras.BASELINE, oc, seed=4, batch_size=2, image_size=SIZE,
                                      env=c_env, render_workers=1)
    with render.Renderer(c_env.model, SIZE, SIZE, workers=1) as r:
        ref = rollout.rollout(c_env, r, [cameras.BASELINE], oc, policy=policy.make_act(CFG), params=params, beta=0.0,
                              seed=4, record_images=False)
    success, lifted = ref.success[:, -1], ref.lifted.any(axis=1)
    assert res["episodes"] == 3 and res["n_steps"] == c_env.cfg.episode_length == 80
    assert res["episode_success"] == [bool(v) for v in success] and res["successes"] == int(success.sum())
    assert res["lifted"] == int(lifted.sum()) and res["success_rate"] == pytest.approx(success.mean())
    np.testing.assert_allclose(res["success_ci"], wilson_reference(int(success.sum()), 3), atol=1e-6)
    np.testing.assert_allclose(res["lifted_ci"], wilson_reference(int(lifted.sum()), 3), atol=1e-6)
    assert res["on_policy"]["n"] == 3 * 80 and res["seed"] == 4 and res["image_size"] == SIZE
    assert res["camera_config"] == cameras.BASELINE.to_dict()
    json.dumps(res)
    assert len(renderers) == 2 and renderers[0].closed and renderers[0].max_batch == 2  # made here, closed here
    c_env.reset(jax.random.PRNGKey(0), objects.sample_object_configs(4, 1))  # the caller's env is still open


def test_on_policy_accuracy_scores_the_states_the_policy_visited(c_env, params):
    """The learner's actions in its own closed-loop episodes, scored against the expert's labels at those states:
    recomputed here with numpy from an independent rollout of the same (constant) policy."""
    const = forced(params, CENTER + [0.0, 0.0, 0.1], -3.0)  # hovers 10 cm above the workspace centre, gripper open
    oc = objects.sample_object_configs(scoring.EVAL_SEED, 3)
    res = scoring.closed_loop_success(const, CFG, cameras.BASELINE, oc, batch_size=2, image_size=SIZE, n_steps=6,
                                       env=c_env, render_workers=1, tolerance=0.08)
    with render.Renderer(c_env.model, SIZE, SIZE, workers=1) as r:
        ref = rollout.rollout(c_env, r, [cameras.BASELINE], oc, policy=policy.make_act(CFG), params=const, beta=0.0,
                              seed=scoring.EVAL_SEED, n_steps=6, record_images=False)
    labels, learner = ref.actions.reshape(-1, 4).astype(np.float64), ref.learner_actions.reshape(-1, 4)
    np.testing.assert_allclose(learner[:, :3], np.broadcast_to(CENTER + [0.0, 0.0, 0.1], (18, 3)), atol=1e-5)
    assert not learner[:, 3].any()  # open, every step
    within = np.linalg.norm(labels[:, :3] - learner[:, :3], axis=1) <= 0.08
    agree = labels[:, 3] <= policy.GRIPPER_CLOSE_THRESHOLD
    op = res["on_policy"]
    assert op["n"] == 18 and op["tolerance_m"] == 0.08
    assert op["correct"] == int((within & agree).sum()) and op["accuracy"] == pytest.approx((within & agree).mean())
    assert op["xyz_within_rate"] == pytest.approx(within.mean()) and op["gripper_agreement"] == pytest.approx(
        agree.mean())
    assert 0 < op["correct"] < 18  # the tolerance separates: some labels are near the hover point, some are not
    np.testing.assert_allclose(op["accuracy_ci"], wilson_reference(int((within & agree).sum()), 18), atol=1e-6)
    closing = forced(params, CENTER + [0.0, 0.0, 0.1], 3.0)  # the same hover, gripper closed: never the label
    shut = scoring.closed_loop_success(closing, CFG, cameras.BASELINE, oc, batch_size=2, image_size=SIZE,
                                        n_steps=6, env=c_env, render_workers=1, tolerance=0.08)["on_policy"]
    assert shut["correct"] == 0 and shut["gripper_agreement"] == 0.0 and shut["xyz_within_rate"] == op[
        "xyz_within_rate"]


def test_closed_loop_closes_what_it_made_when_the_policy_fails(c_env, params, renderers):
    wrong = policy.init(jax.random.PRNGKey(1), policy.PolicyConfig(encoder=CFG.encoder, hidden=(8,)), SIZE)
    with pytest.raises(Exception):  # noqa: B017 - flax's shape error; what matters is the cleanup
        scoring.closed_loop_success(wrong, CFG, cameras.BASELINE, 2, image_size=SIZE, n_steps=2, env=c_env,
                                     render_workers=1)
    assert len(renderers) == 1 and renderers[0].closed


@pytest.mark.parametrize("kwargs, match", [
    ({"camera_config": "external_0"}, "must be a cameras.CameraConfig"),
    ({"object_configs": 0}, r"object_configs \(a number of episodes\)=0"),
    ({"object_configs": np.zeros((0, 5))}, "object_configs is empty"),
    ({"object_configs": np.zeros((2, 4))}, r"shape \(N, 5\)"),
    ({"n_steps": 0}, "n_steps=0"),
    ({"batch_size": 0}, "batch_size=0"),
    ({"seed": -1}, "seed=-1"),
    ({"tolerance": 0.0}, "tolerance=0.0"),
    ({"image_size": 84, "renderer": type("R", (), {"height": 48, "width": 48})()}, "48x48 images but image_size=84"),
])
def test_closed_loop_refuses_bad_input(params, kwargs, match):
    args = {"camera_config": cameras.BASELINE, "object_configs": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        scoring.closed_loop_success(params, CFG, args.pop("camera_config"), args.pop("object_configs"), **args)


def test_closed_loop_needs_cameras_a_rollout_renders(params):
    two = policy.PolicyConfig(encoder=CFG.encoder, cameras={"hand": "hand", "external_1": "external"})
    with pytest.raises(ValueError, match="external_1"):
        scoring.closed_loop_success(params, two, cameras.BASELINE, 2)


# --- both: the one scoring path ----------------------------------------------------------------------------------

def test_score_returns_both_parts_and_their_row(c_env, heldout, params):
    res = scoring.score(params, CFG, cameras.BASELINE, heldout=heldout, object_configs=2, image_size=SIZE,
                        env=c_env, render_workers=1, accuracy_batch=64, rollout_batch=2)
    acc, cl = res.action_accuracy, res.closed_loop
    assert acc["n"] == 160 and cl["episodes"] == 2
    assert _drop_seconds(acc) == _drop_seconds(
        scoring.action_accuracy(params, CFG, heldout, camera_config=cameras.BASELINE, image_size=SIZE, batch_size=64))
    json.loads(json.dumps(res.to_dict()))
    row = res.to_row()
    assert list(row) == list(scoring.ROW_FIELDS)
    assert (row["action_accuracy"], row["action_accuracy_lo"], row["action_accuracy_hi"]) == (
        acc["accuracy"], *acc["accuracy_ci"])
    assert (row["closed_loop_success"], row["closed_loop_episodes"], row["on_policy_accuracy"]) == (
        cl["success_rate"], 2, cl["on_policy"]["accuracy"])
    nothing = scoring.score(params, CFG, cameras.BASELINE)
    assert nothing.to_dict() == {"action_accuracy": None, "closed_loop": None}
    assert set(nothing.to_row().values()) == {None}
    only = scoring.score(params, CFG, cameras.BASELINE, heldout=str(heldout), image_size=SIZE)
    assert only.closed_loop is None and only.action_accuracy["n"] == 160
    assert only.to_row()["closed_loop_success"] is None and only.to_row()["action_accuracy"] == acc["accuracy"]


def test_score_checks_every_argument_before_any_work(heldout, params, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(scoring, "action_accuracy", boom)
    with pytest.raises(ValueError, match="must be a cameras.CameraConfig"):
        scoring.score(params, CFG, "external_0", heldout=heldout, object_configs=2)  # no camera to render
    with pytest.raises(ValueError, match="rollout_batch|batch_size=0"):
        scoring.score(params, CFG, cameras.BASELINE, heldout=heldout, object_configs=2, rollout_batch=0)
    with pytest.raises(ValueError, match="tolerance=-1"):
        scoring.score(params, CFG, cameras.BASELINE, heldout=heldout, tolerance=-1)
    with pytest.raises(ValueError, match="nope.hdf5"):
        scoring.score(params, CFG, cameras.BASELINE, heldout=heldout.parent / "nope.hdf5")
    with pytest.raises(ValueError, match="accuracy_batch=0"):
        scoring.score(params, CFG, cameras.BASELINE, heldout=heldout, accuracy_batch=0)


def test_score_runs_each_view_control_on_the_same_episodes(c_env, params):
    """A control is one more closed loop of the same configurations; its row fields sit beside the plain one's."""
    oc = objects.sample_object_configs(4, 3)
    res = scoring.score(params, CFG, cameras.BASELINE, object_configs=oc, image_size=SIZE, env=c_env,
                        render_workers=1, rollout_batch=3, controls=("external_0:shuffled", "hand:blank"))
    assert set(res.controls) == {"external_0_shuffled", "hand_blank"}
    ref = scoring.closed_loop_success(params, CFG, cameras.BASELINE, oc, image_size=SIZE, env=c_env, batch_size=3,
                                      render_workers=1, view_control=observation.ViewControl("hand", "blank"))
    got = res.controls["hand_blank"]
    assert got["view_control"] == "hand_blank" and res.closed_loop["view_control"] is None
    assert _drop_seconds(got) == _drop_seconds(ref)
    row = res.to_row()
    assert list(row)[:len(scoring.ROW_FIELDS)] == list(scoring.ROW_FIELDS)
    assert (row["hand_blank_success"], row["hand_blank_lo"], row["hand_blank_hi"]) == (
        got["success_rate"], *got["success_ci"])
    assert json.loads(json.dumps(res.to_dict()))["controls"]["external_0_shuffled"]["episodes"] == 3


def test_view_controls_are_checked_before_any_work(params, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("work started before the controls were checked")

    monkeypatch.setattr(scoring, "closed_loop_success", boom)
    hand_only = policy.PolicyConfig(encoder=CFG.encoder, hidden=(16,), cameras={"hand": "hand"})
    with pytest.raises(ValueError, match="does not read 'external_0'.*measures nothing"):
        scoring.score(params, hand_only, cameras.BASELINE, object_configs=4, controls=["external_0:shuffled"])
    with pytest.raises(ValueError, match="5 episodes in rollout batches of 2 leave a batch of one"):
        scoring.score(params, CFG, cameras.BASELINE, object_configs=5, rollout_batch=2,
                      controls=["external_0:shuffled"])
    with pytest.raises(ValueError, match="name one control twice"):
        scoring.score(params, CFG, cameras.BASELINE, object_configs=4, controls=["hand:blank", "hand:blank"])
    with pytest.raises(ValueError, match="object_configs is None"):
        scoring.score(params, CFG, cameras.BASELINE, controls=["hand:blank"])
    scoring.check_control(CFG, "external_0:blank", 5, 2)  # blanking needs no second episode
