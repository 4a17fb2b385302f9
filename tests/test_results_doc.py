"""docs/results.md and README's results block are what benchmarks/results_doc.py makes of the committed result
files (numbers in docs come from result files by a script), and the script reads the files rather than echoing
a template. Each section is formatted beside the script that writes its file (`doc_section`), with the one table
helper `benchmarks/tables.py`.
"""

import csv
import importlib.util
import json
import pathlib
import shutil


ROOT = pathlib.Path(__file__).resolve().parent.parent
FIX = "run `uv run python benchmarks/results_doc.py` and commit the result"


def _load():
    spec = importlib.util.spec_from_file_location("results_doc", ROOT / "benchmarks" / "results_doc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


rd = _load()  # puts benchmarks/ on sys.path: the section modules import as results_doc does
import adaptation_sampled  # noqa: E402
import maml_ablations  # noqa: E402
import published_studies as studies  # noqa: E402
import tables  # noqa: E402
from mjx_visuomotor.app.study import arms  # noqa: E402


def _section(doc: str, heading: str) -> str:
    """The text of one heading's section, up to the next heading of any level."""
    start = doc.index(heading + "\n")
    nxt = doc.find("\n#", start + len(heading))
    return doc[start:nxt if nxt != -1 else len(doc)]


def test_doc_matches_result_files():
    """docs/results.md (the index) and every page under docs/results/ are what the files give, and no page is
    left that no section makes."""
    want = rd.pages(rd.RESULTS)
    for name, text in want.items():
        path = ROOT / "docs" / name
        assert path.is_file() and path.read_text() == text, f"docs/{name} is stale: {FIX}"
    have = {f"results/{p.name}" for p in (ROOT / "docs" / "results").glob("*.md")}
    assert have == set(want) - {"results.md"}, f"pages no section makes: {sorted(have - set(want))}"
    index = want["results.md"]
    assert all(f"(results/{page}.md)" in index for page in rd.PAGES if f"results/{page}.md" in want)


def test_readme_quick_block_matches_result_files():
    readme = (ROOT / "README.md").read_text()
    parts = rd.readme_split(readme, rd.QUICK_BEGIN, rd.QUICK_END)
    assert parts is not None, "README.md shows the main job's table between quick-table markers"
    assert parts[1] == rd.quick_block(rd.RESULTS), f"README.md's quick block is stale: {FIX}"
    # the table is read from the study's rows
    rows = tables.csv_rows(rd.RESULTS / "reproduce_quick" / "results.csv")
    study = json.loads((rd.RESULTS / "reproduce_quick" / "config.json").read_text())["reproduce"]
    if study.get("cameras") == "sampled":  # each system's mean [min, max] over the unseen cameras is in its row
        import numpy as np

        lines = {x.split(" | ")[0].lstrip("| "): x for x in parts[1].splitlines() if x.startswith("| ")}
        systems = {(r["arm"], r["episodes"]) for r in rows}
        assert {"none", "randomized_none", *study["arms"]} <= {a for a, _ in systems}
        for arm, n in systems:
            v = [r["closed_loop_success"] for r in rows if (r["arm"], r["episodes"]) == (arm, n)
                 and 100 <= r["camera"] < 200]
            label = "fixed-camera baseline, zero shot" if arm == "none" else arms.LABELS[arm]
            assert tables.mmm(float(np.mean(v)), min(v), max(v)) in lines[label], (arm, n)
        return
    for r in rows:  # canonical held-out cameras: every row of results.csv at one is in it
        if r["camera"] in study["heldout_cameras"]:
            assert f"{tables.fx(r['closed_loop_success'])} [{tables.fx(r['closed_loop_lo'])}" in parts[1], r


def test_readme_sampled_block_matches_the_protocol_run():
    """README's table at unseen cameras is made from the published study's rows where one is published (every
    (arm, N, steps) mean [min, max] over its unseen sampled cameras and seeds is in it, and every row is its own
    report.md's), else from the protocol run's: every (arm, steps) mean at N = the sweep's N, over every sampled
    camera and seed of the JSON."""
    import numpy as np

    readme = (ROOT / "README.md").read_text()
    parts = rd.readme_split(readme, rd.SAMPLED_BEGIN, rd.SAMPLED_END)
    assert parts is not None, "README.md shows the protocol run's table between sampled-table markers"
    assert parts[1] == rd.sampled_block(rd.RESULTS), f"README.md's sampled block is stale: {FIX}"
    published = rd.RESULTS / studies.PUBLISHED
    if (published / "results.json").is_file():
        rows = json.loads((published / "results.json").read_text())
        lines = [x for x in parts[1].splitlines() if x.startswith("| ")]
        report = (published / "report.md").read_text()
        assert len(lines) > 2 and all(x in report for x in lines), "README's rows are the study report's"
        groups = {}
        for r in rows:
            if 100 <= r["camera"] < 200 and r.get("closed_loop_success") is not None:
                groups.setdefault((r["arm"], r["episodes"], r.get("steps")), []).append(r["closed_loop_success"])
        assert len(groups) >= 8
        for key, v in groups.items():
            assert tables.mmm(float(np.mean(v)), min(v), max(v)) in parts[1], key
        return
    d = json.loads((rd.RESULTS / f"{adaptation_sampled.MAIN}.json").read_text())
    n = d["args"]["steps_episodes"]
    groups: dict = {}
    for r in d["rows"]:
        if r["kind"] == "sampled" and r["episodes"] in (0, n):
            groups.setdefault((r["arm"], r["steps"]), []).append(r["closed_loop_success"])
    assert len({r["seed"] for r in d["rows"] if r["arm"] == "maml"}) >= 3
    assert len({r["index"] for r in d["rows"] if r["kind"] == "sampled"}) >= 8
    acc: dict = {}
    for r in d["rows"]:
        if r["kind"] == "sampled" and r["episodes"] in (0, n):
            acc.setdefault((r["arm"], r["steps"]), []).append(r["action_accuracy"])
    for (arm, steps), v in groups.items():
        cell = f"| {adaptation_sampled.DOC_LABELS.get(arm, arm)} | {0 if arm.endswith('none') else n} | {steps or 0} | "
        assert cell + tables.mmm(float(np.mean(v)), min(v), max(v)) in parts[1], (arm, steps)
        line = next(x for x in parts[1].splitlines() if x.startswith(cell))
        assert f"| {tables.fx(float(np.mean(acc[(arm, steps)])), 3)} |" in line, (arm, steps)  # both metrics


def test_episodes_to_level_agrees_with_the_study_report():
    """The docs' episodes to the level (report.episodes_to_level on summary.csv) is the study's own table
    (reproduce_cpu/report.md)."""
    st = studies.CpuStudy(rd.RESULTS)
    table = _section(st.report, "## Episodes needed to reach the baseline level")
    rows = [line.split("|")[1:-1] for line in table.splitlines()[4:] if line.startswith("| ")]
    assert len(rows) == len(st.cameras) * 2
    names = {"closed-loop task success": "closed_loop_success", "action accuracy": "action_accuracy"}
    for r in rows:
        cells = [c.strip() for c in r]
        cam = cells[0] if cells[0] == "mean" else int(cells[0])
        for arm, want in zip(st.arms, cells[3:3 + len(st.arms)], strict=True):
            n = st.episodes_to_level(cam, arm, names[cells[1]])
            assert (str(n) if n is not None else f"> {max(st.ns)}") == want, (cam, arm, cells[1])


def test_generator_reads_the_files(tmp_path):
    """Change one number in summary.csv and one in a JSON: the doc and README block follow, the old values go."""
    res = tmp_path / "results"
    shutil.copytree(rd.RESULTS, res)
    path = res / "reproduce_cpu" / "summary.csv"
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    row = next(r for r in rows if r["camera"] == "mean" and r["arm"] == "scratch" and r["episodes"] == "40")
    lo, hi = float(row["closed_loop_success_min"]), float(row["closed_loop_success_max"])
    old = f"{float(row['closed_loop_success_mean']):.2f} [{lo:.2f}, {hi:.2f}]"
    row["closed_loop_success_mean"] = "0.512345"
    new = f"0.51 [{lo:.2f}, {hi:.2f}]"
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    runs = json.loads((res / "baseline_runs.json").read_text())
    assert runs["runs"][0]["run"].endswith("/cpu-cosine-s0")
    runs["runs"][0]["closed_loop_success"] = 0.123
    (res / "baseline_runs.json").write_text(json.dumps(runs))

    doc, before = rd.render(res), rd.render(rd.RESULTS)
    head_new = _section(doc, "### Headline: mean over held-out cameras")
    head_old = _section(before, "### Headline: mean over held-out cameras")
    assert old in head_old and new not in head_old
    assert new in head_new and old not in head_new
    block = studies.cpu_readme_block(res)
    assert new in block and old not in block
    page = "## Baseline runs: BC and DAgger per arm and seed"  # its "### Per run" (the quick page has one too)
    runs_new, runs_old = (_section(d[d.index(page):], "### Per run") for d in (doc, before))
    assert "| cpu-cosine-s0 |" in runs_new and "| 0.12 |" in runs_new and "| 0.12 |" not in runs_old

    # --check: exit 1 on a stale doc or README block, 0 once written; it writes nothing itself
    out, readme = tmp_path / "results.md", tmp_path / "README.md"
    readme.write_text(f"intro\n{rd.BEGIN}\nhand-typed\n{rd.END}\nrest\n")
    argv = ["--results", str(res), "--out", str(out), "--readme", str(readme)]
    assert rd.main(["--check", *argv]) == 1 and not out.exists()
    assert rd.main(argv) == 0
    assert out.read_text() == rd.pages(res)["results.md"]
    assert (tmp_path / "results" / "cpu-study.md").read_text() == rd.pages(res)["results/cpu-study.md"]
    assert readme.read_text() == f"intro\n{rd.BEGIN}\n{block}{rd.END}\nrest\n"
    assert rd.main(["--check", *argv]) == 0


def test_the_docs_ablation_table_is_the_ablation_files():
    """docs/results.md's ablation table is maml_ablations.json's: one row per ablation, each mean and paired
    difference (README keeps one headline table; the ablations live in the docs)."""
    doc = (ROOT / "docs" / "results" / "unseen-cameras.md").read_text()
    section = doc[doc.index(f"## {maml_ablations.TITLE}\n"):]
    section = section[:section.index("\n## ", 1)]
    d = json.loads((rd.RESULTS / f"{maml_ablations.NAME}.json").read_text())
    assert len([x for x in section.splitlines() if x.startswith("| ")]) == 1 + len(d["ablations"])
    for r in d["ablations"]:
        assert tables.mmm(r["closed_loop_mean"], r["min"], r["max"]) in section, r["label"]
        if r["vs_reference_maml"]:
            p = r["vs_reference_maml"]
            assert f"{p['mean']:+.2f} ({p['better']}/{p['cells']})" in section, r["label"]


def test_readme_is_a_front_page():
    """README: at most 120 lines, one generated results table besides the main job's, no prose line over 200
    characters (tables apart); no docs page has one either."""
    readme = (ROOT / "README.md").read_text().splitlines()
    assert len(readme) <= 120, len(readme)
    assert sum(x.strip() in (rd.BEGIN, rd.SAMPLED_BEGIN, rd.ABLATION_BEGIN) for x in readme) == 1
    docs = [("README.md", readme)] + [(f"docs/{p.relative_to(ROOT / 'docs')}", p.read_text().splitlines())
                                      for p in sorted((ROOT / "docs").rglob("*.md"))]
    for name, lines in docs:
        long = [i + 1 for i, x in enumerate(lines) if len(x) > 200 and not x.startswith("|")]
        assert not long, f"{name}: prose lines over 200 characters at {long[:10]}"


def test_a_file_with_its_own_section_is_not_repeated_under_other_files():
    doc = rd.render(rd.RESULTS)
    other = doc[doc.index("## Other result files"):] if "## Other result files" in doc else ""
    for name in [*adaptation_sampled.FILES, maml_ablations.NAME]:
        if (rd.RESULTS / f"{name}.json").is_file():
            assert f"### {name}\n" not in other, name


def test_a_studys_time_split_is_a_subsection_of_one_line_elements_so_the_contents_list_shows_only_its_heading():
    lines = studies.time_went(ROOT / "benchmarks" / "results" / "reproduce_quick")
    assert lines[0] == "### Where the time went" and any(line.startswith("| total |") for line in lines)
    assert all("\n" not in line for line in lines)  # one string with newlines became a 1,000-character heading
    page = (ROOT / "docs" / "results" / "quick-study.md").read_text()
    contents = page.split("## Contents", 1)[1].split("\n## ", 1)[0]
    assert "  - [Where the time went](#where-the-time-went)" in contents and "| total |" not in contents


def test_baseline_runs_reads_the_view_controls_from_a_matching_evaluation_and_refuses_another(tmp_path):
    """A run's evaluate.json that reproduces its last closed loop gives the view-control columns; one of another
    camera is refused by name, not silently mixed in; without the file the controls are None."""
    import pytest

    import baseline_runs

    run = tmp_path / "runs" / "quick-s7"
    run.mkdir(parents=True)
    camera = {"azimuth": 50.0}
    train = {"camera": camera, "seed": 7, "image_size": 64, "beta": {"schedule": "linear", "rampdown_rounds": 3},
             "policy": {"encoder": {"width": 8, "head": "spatial_softmax"}}, "lr_schedule": "cosine"}
    (run / "config.json").write_text(json.dumps({"train": train}))
    last = {"round": 3, "episodes": 75, "action_accuracy": 0.8, "closed_loop_success": 0.62,
            "closed_loop_episodes": 50, "on_policy_accuracy": 0.5, "collect_s": 1.0, "train_s": 2.0, "eval_s": 3.0}
    (run / "metrics.json").write_text(json.dumps([last]))
    assert baseline_runs.load(run)["external_shuffled"] is None
    result = {"round": 3, "camera": camera, "closed_loop": {"episodes": 50, "success_rate": 0.62},
              "controls": {"external_0_shuffled": {"success_rate": 0.04}, "hand_shuffled": {"success_rate": 0.1}}}
    (run / "evaluate.json").write_text(json.dumps({"result": result}))
    row = baseline_runs.load(run)
    assert (row["external_shuffled"], row["hand_shuffled"], row["on_policy_source"]) == (0.04, 0.1, "metrics.json")
    (run / "evaluate.json").write_text(json.dumps({"result": {**result, "camera": {"azimuth": 10.0}}}))
    with pytest.raises(SystemExit, match="evaluate.json: not an evaluation of this run's last round"):
        baseline_runs.load(run)


def test_baseline_runs_keeps_camera_randomised_and_single_camera_runs_out_of_the_fixed_baselines_arm():
    """The headline's four baselines share every recipe field but the cameras they see or read: grouped as one arm
    they would be averaged as if they were seeds of one recipe."""
    import baseline_runs

    train = {"image_size": 84, "beta": {"schedule": "linear", "rampdown_rounds": 4}, "lr_schedule": "cosine",
             "policy": {"encoder": {"width": 16, "head": "spatial_softmax"},
                        "cameras": [["hand", "hand"], ["external_0", "external"]]}}
    box = {"around": {"azimuth": 50.0}, "ranges": {"azimuth": 60.0}}
    arms = [baseline_runs._arm(train), baseline_runs._arm({**train, "camera_distribution": box}),
            baseline_runs._arm({**train, "policy": {**train["policy"], "cameras": [["hand", "hand"]]}}),
            baseline_runs._arm({**train, "camera_distribution": None})]
    assert arms[0] == arms[3] == "DAgger, width 16 spatial_softmax, 84 px, cosine lr"
    assert arms[1] == arms[0] + ", camera-randomised" and arms[2] == arms[0] + ", hand camera only"


def test_a_second_run_of_the_headline_is_shown_beside_it_cell_by_cell(tmp_path, capsys):
    """`--as reproduce_unseen_<name>` keeps the headline's command run on another machine beside the headline: its
    section pairs the cells by camera and seed and shows how far each (arm, N, steps) moved; a bad name is refused
    before anything is written."""
    shutil.copytree(rd.RESULTS / studies.PUBLISHED, tmp_path / studies.PUBLISHED)
    other = tmp_path / (studies.REALISATION + "elsewhere")
    shutil.copytree(rd.RESULTS / studies.PUBLISHED, other)
    rows = json.loads((other / "results.json").read_text())
    moved = next(r for r in rows if r["arm"] == "finetune" and r["steps"] == 200 and 100 <= r["camera"] < 200)
    before = moved["closed_loop_success"]
    moved["closed_loop_success"] = round(before + (0.3 if before < 0.5 else -0.3), 2)
    (other / "results.json").write_text(json.dumps(rows))
    text = "\n".join(studies.realisations_sections(tmp_path))
    assert "### The same command run again: `reproduce_unseen_elsewhere`" in text
    assert "with the same study configuration" in text and "Both ran on one kind of CPU" in text
    prov = json.loads((other / "provenance.json").read_text())
    for call in prov["calls"]:
        call["cpu_id"] = {**call["cpu_id"], "model": call["cpu_id"]["model"] + 1}
    (other / "provenance.json").write_text(json.dumps(prov))
    assert "on different kinds of CPU" in "\n".join(studies.realisations_sections(tmp_path))
    for call in prov["calls"]:
        del call["cpu_id"]
    (other / "provenance.json").write_text(json.dumps(prov))
    assert "this run's CPU kind was not recorded" in "\n".join(studies.realisations_sections(tmp_path))
    lines = [x for x in text.splitlines() if x.startswith("| ")]
    n_cells = sum(1 for r in rows if r["arm"] == "finetune" and r["steps"] == 200 and 100 <= r["camera"] < 200)
    label = arms.LABELS["finetune"]
    ft = next(x for x in lines if x.startswith(f"| {label} | 5 | 200 |"))
    shift = moved["closed_loop_success"] - before
    assert f"| 1 of {n_cells} |" in ft and "| 0.00, 0.30 |" in ft and f"| {shift / n_cells:+.2f} |" in ft
    untouched = [x for x in lines[2:] if x != ft]
    assert untouched and all("| +0.00 | 0.00, 0.00 | 0 of " in x for x in untouched)
    assert "reproduce_unseen_elsewhere" in rd.render(tmp_path)  # on the unseen-cameras page
    cfg = json.loads((other / "config.json").read_text())
    cfg["reproduce"]["seeds"] = [7]
    (other / "config.json").write_text(json.dumps(cfg))
    assert "a configuration that differs in seeds" in "\n".join(studies.realisations_sections(tmp_path))
    for bad in ("reproduce_unseen_", "reproduce_unseen_../x", "Reproduce_unseen_a", "headline"):
        try:
            rd.main(["--publish", str(other), "--as", bad, "--results", str(tmp_path / "r"), "--out",
                     str(tmp_path / "d" / "results.md"), "--readme", str(tmp_path / "README.md")])
        except SystemExit as e:
            assert e.code == 2
        else:
            raise AssertionError(f"--as {bad!r} was accepted")
        assert f"--as {bad!r}" in capsys.readouterr().err and not (tmp_path / "r").exists()


def test_readme_summary_under_the_headline_is_read_from_the_published_study(tmp_path):
    """The paragraph under README's headline table is generated: it is README's text, and it changes with the
    files (an arm that ends higher is named first; a hand-only score at the baseline camera decides whether the
    external view is needed)."""
    readme = (ROOT / "README.md").read_text()
    parts = rd.readme_split(readme, rd.SUMMARY_BEGIN, rd.SUMMARY_END)
    assert parts is not None and parts[1] == rd.summary_block(rd.RESULTS), f"README's headline summary is stale: {FIX}"
    shutil.copytree(rd.RESULTS / studies.PUBLISHED, tmp_path / studies.PUBLISHED)
    shutil.copy(rd.RESULTS / "baseline_runs_unseen.json", tmp_path)
    rows = json.loads((tmp_path / studies.PUBLISHED / "results.json").read_text())
    for r in rows:
        if r["arm"] == "scratch" and r["episodes"] == 10 and 100 <= r["camera"] < 200:
            r["closed_loop_success"] = 0.99
        if r["arm"] == "hand_only" and r["camera"] == 0:
            r["closed_loop_success"] = 0.84
    (tmp_path / studies.PUBLISHED / "results.json").write_text(json.dumps(rows))
    text = " ".join(studies.headline_summary(tmp_path)[0].split())  # wrapped at 120 columns
    assert "the external view is not needed (baseline camera: hand only 0.84," in text
    assert "at the unseen cameras, adapting from N = 5: scratch 0.99 (N = 10), fine-tuning 0." in text
    assert studies.headline_summary(tmp_path / "none") is None


def test_the_headlines_baseline_runs_file_is_of_the_published_studys_own_baselines():
    """README's summary reads the hand control from baseline_runs_unseen.json: each of its four runs must be the
    published study's baseline (same held-out action accuracy as the study's zero-shot row at the baseline camera),
    so republishing the headline without re-running that file's command fails here."""
    assert sorted(studies.same_baselines(rd.RESULTS)) == sorted(studies.BASELINE_RUNS.values()), \
        "benchmarks/results/baseline_runs_unseen.json is not of the published headline's baselines: run its command"
    rows = json.loads((rd.RESULTS / studies.PUBLISHED / "results.json").read_text())
    identical = studies.realisation_rows(rows, rows)
    assert identical and all(r[7].startswith("0 of") for r in identical)
