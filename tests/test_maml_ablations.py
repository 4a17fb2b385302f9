"""benchmarks/maml_ablations.py pairs each ablation file's MAML cells with the reference's, reads what changed
from the files' meta configs, and refuses files measured elsewhere. Synthetic result files; no JAX."""

import copy
import json
import os
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import maml_ablations as ab  # noqa: E402

META = {"meta": {"inner_steps": 1, "inner_lr": 10.0, "first_order": False, "learn_inner_lr": True,
                 "normalize": False, "meta_steps": 300, "eval_every": 50},
        "protocol": "distribution", "train_cameras": 5, "seed": 0, "render_workers": "auto"}


def _row(arm, cam, seed, value, steps=1):
    return {"kind": "sampled", "index": cam, "camera": {"azimuth": 10.0 * cam}, "seed": seed, "episodes": 5,
            "arm": arm, "steps": steps, "closed_loop_success": value, "action_accuracy": 0.5, "compute_s": 0.7}


def _reference():
    rows = []
    for cam in range(2):
        for seed in range(2):
            rows += [_row("maml", cam, seed, 0.4), _row("finetune_k", cam, seed, 0.1),
                     _row("finetune", cam, seed, 0.5, 10), _row("finetune", cam, seed, 0.7, 200)]
    return {"meta_run": "runs/meta", "meta_config": META, "baseline_camera": 0.9, "rows": rows}


def _ablation(values, **meta):
    cfg = copy.deepcopy(META)
    cfg["meta"].update(meta)
    rows = [_row("maml", cam, seed, v, steps=3) for (cam, seed), v in zip([(0, 0), (0, 1), (1, 0), (1, 1)], values)]
    return {"meta_run": "runs/meta-k3/checkpoints/step_000200", "meta_config": cfg, "baseline_camera": 0.9,
            "rows": rows}


def _write(tmp_path, name, payload):
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps(payload))
    return p


def test_pairs_cells_and_reads_the_changes_from_the_files(tmp_path):
    ref = _write(tmp_path, "ref", _reference())
    k3 = _write(tmp_path, "k3", _ablation([0.9, 0.3, 0.6, 0.4], inner_steps=3, inner_lr=3.33, rates_lr=0.05))
    out = ab.build(ref, [k3])
    rows = {(r["name"], r["arm"]): r for r in out["ablations"]}
    assert set(rows) == {("reference", "maml"), ("reference", "finetune_k"), ("k3", "maml")}
    r = rows[("k3", "maml")]
    assert r["changes"] == {"inner_steps": 3, "inner_lr": 3.33, "rates_lr": 0.05}
    assert r["meta_step"] == 200 and r["inner_steps"] == 3
    assert r["closed_loop_mean"] == pytest.approx(0.55) and (r["min"], r["max"]) == (0.3, 0.9)
    assert r["within"] == 1  # 0.9 >= 0.9 - 0.05; 0.6 is not
    vs = r["vs_reference_maml"]
    assert vs["mean"] == pytest.approx(0.15) and (vs["better"], vs["worse"], vs["cells"]) == (2, 1, 4)
    assert r["vs_finetune_10"]["mean"] == pytest.approx(0.05)
    assert r["vs_finetune_200"]["mean"] == pytest.approx(-0.15) and r["vs_finetune_200"]["better"] == 1
    assert rows[("reference", "maml")]["changes"] == {} and rows[("reference", "maml")]["vs_reference_maml"] is None
    assert rows[("reference", "maml")]["meta_step"] == 300  # no step checkpoint named: the run's meta-steps
    assert out["finetune"] == {"10": 0.5, "200": 0.7} and out["cells"] == 4
    assert r["vs_nearest"]["name"] == "reference" and r["vs_nearest"]["differs"]["inner_steps"] == [1, 3]


def test_the_nearest_run_is_the_one_a_single_field_apart(tmp_path):
    ref = _write(tmp_path, "ref", _reference())
    k1 = _write(tmp_path, "k1", _ablation([0.5, 0.5, 0.5, 0.5], inner_lr=3.33, rates_lr=0.05))
    k3 = _write(tmp_path, "k3", _ablation([0.9, 0.3, 0.6, 0.4], inner_steps=3, inner_lr=3.33, rates_lr=0.05))
    rows = {(r["name"], r["arm"]): r for r in ab.build(ref, [k1, k3])["ablations"]}
    near = rows[("k3", "maml")]["vs_nearest"]
    assert near["name"] == "k1" and near["differs"] == {"inner_steps": [1, 3]}  # not the reference: 4 fields apart
    assert near["mean"] == pytest.approx(0.05) and (near["better"], near["worse"]) == (2, 2)
    assert rows[("k1", "maml")]["vs_nearest"]["name"] == "k3"  # one field apart; the reference is three
    assert rows[("reference", "maml")]["vs_nearest"] is None and rows[("reference", "finetune_k")]["vs_nearest"] is None


def test_rates_lr_is_no_change_where_rates_are_not_learned():
    a = copy.deepcopy(META)
    a["meta"].update(learn_inner_lr=False, rates_lr=0.05)
    b = copy.deepcopy(META)
    b["meta"]["learn_inner_lr"] = False
    assert ab.changes(a, b) == {}
    assert ab.changes({**a, "protocol": "sampled"}, b) == {"protocol": "sampled", "train_cameras": 5}


def test_a_file_at_other_cameras_is_refused_naming_the_cell(tmp_path):
    ref = _write(tmp_path, "ref", _reference())
    moved = _ablation([0.5] * 4)
    moved["rows"][2]["camera"] = {"azimuth": 33.0}
    with pytest.raises(ValueError, match=r"moved: camera \('sampled', 1\) is \{'azimuth': 33.0\}"):
        ab.build(ref, [_write(tmp_path, "moved", moved)])
    extra = _ablation([0.5] * 4)
    extra["rows"][0]["seed"] = 7
    with pytest.raises(ValueError, match=r"cell \('sampled', 0, 7, 5\)"):
        ab.build(ref, [_write(tmp_path, "extra", extra)])


def test_the_script_writes_json_and_png_and_refuses_a_missing_file(tmp_path, capsys):
    ref = _write(tmp_path, "ref", _reference())
    k3 = _write(tmp_path, "k3", _ablation([0.9, 0.3, 0.6, 0.4], inner_steps=3))
    out = tmp_path / "abl.json"
    rand = _reference()
    for r in rand["rows"]:
        r["arm"] = "randomized_" + r["arm"]
    rand = _write(tmp_path, "rand", rand)
    assert ab.main(["--reference", str(ref), "--files", str(k3), "--randomized", str(rand), "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["randomized_maml"] == pytest.approx(0.4)  # the randomized_maml rows' mean, same cells
    assert [r["name"] for r in d["ablations"]] == ["reference", "reference", "k3"]
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert not any(pathlib.PurePath(f).is_absolute() for f in [d["reference"], *d["files"]])  # repo_relative
    assert {"commit", "dirty", "machine"} <= set(d["provenance"])
    with pytest.raises(SystemExit):
        ab.main(["--reference", str(ref), "--files", str(tmp_path / "nope.json"), "--randomized", "", "--out",
                 str(out)])
    assert "nope.json: no such result file" in capsys.readouterr().err
    (tmp_path / "other.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(SystemExit):
        ab.main(["--reference", str(ref), "--files", str(tmp_path / "other.json"), "--randomized", "", "--out",
                 str(out)])
    err = capsys.readouterr().err
    assert "other.json: not an adaptation_sampled.py result (no meta_config, meta_run, " in err
    (tmp_path / "cut.json").write_text('{"rows": [')
    with pytest.raises(SystemExit):
        ab.main(["--reference", str(tmp_path / "cut.json"), "--files", str(k3), "--randomized", "", "--out", str(out)])
    assert "cut.json: not a readable JSON result file" in capsys.readouterr().err


def test_the_ablations_script_refuses_a_folder_that_is_no_baseline_run(tmp_path):
    """benchmarks/maml_ablations.sh checks its baseline before any meta run starts (exit 2, naming it)."""
    import subprocess

    script = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "maml_ablations.sh"
    res = subprocess.run(["bash", str(script), str(tmp_path / "no-run")], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "OUT_DIR": str(tmp_path / "out"), "RESULTS": str(tmp_path / "res")})
    assert res.returncode == 2 and f"{tmp_path / 'no-run'} is not a train-baseline run folder" in res.stderr
    assert not (tmp_path / "out").exists()
