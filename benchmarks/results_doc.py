"""Write docs/results.md (an index) and docs/results/*.md (a page per study or kind of measurement), and README's
results blocks, from the committed result files in benchmarks/results/.

Numbers in docs come from result files by a script, never typed by hand: every number in the output is read
from a file here, so none can drift from its file. `--check` (CI) writes nothing and exits 1 with a diff when
either document differs from what the files give.

    uv run python benchmarks/results_doc.py            # write docs/results.md, fill README's block if marked
    uv run python benchmarks/results_doc.py --check    # exit 1 (and a diff) if either is stale
    uv run python benchmarks/results_doc.py --publish runs/reproduce-unseen   # the headline study's files -> here
    uv run python benchmarks/results_doc.py --publish runs/reproduce-quick --as reproduce_quick   # the main job's

Stdlib, numpy and the study's JAX-free report module, so the check runs in well under a second. README's headline
table comes from benchmarks/results/reproduce_unseen/ once a finished `mjxv reproduce --preset unseen` run folder
is published there, and from the benchmark files before.
"""

from __future__ import annotations

import argparse
import csv
import difflib
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
DOC = ROOT / "docs" / "results.md"
README = ROOT / "README.md"
SHOWN = "benchmarks/results"  # how source files are named in the output, wherever results_dir is
LINK = "../benchmarks/results"  # the same folder relative to docs/
BEGIN, END = "<!-- results-table:begin -->", "<!-- results-table:end -->"
QUICK_BEGIN, QUICK_END = "<!-- quick-table:begin -->", "<!-- quick-table:end -->"
SAMPLED_BEGIN, SAMPLED_END = "<!-- sampled-table:begin -->", "<!-- sampled-table:end -->"
ABLATION_BEGIN, ABLATION_END = "<!-- ablation-table:begin -->", "<!-- ablation-table:end -->"
ABLATIONS = "maml_ablations"  # benchmarks/maml_ablations.py: every MAML ablation paired with the protocol run
SAMPLED_MAIN = "adaptation_sampled_protocol"  # README's table at unseen cameras: the protocol run
SAMPLED_EXTRA = {  # more arms at the same cameras and seeds, merged into README's table (file -> arm renames)
    "adaptation_sampled_randomized": {},
    "adaptation_sampled_scratch": {},
}  # the MAML ablations' files have their own table (ABLATIONS)
PLOT_WITH = {  # sampled files whose PNG also draws other files' arms (adaptation_sampled.py --plot-only --with)
    "adaptation_sampled_scratch": ("adaptation_sampled_protocol", "adaptation_sampled_randomized"),
}
QUICK_CMD = "uv run mjxv reproduce --preset quick"
SCRIPT_CMD = "uv run python benchmarks/results_doc.py"
STUDY_CMD = "uv run mjxv reproduce --preset cpu"
WITHIN = 0.05  # the study's "reaches the baseline level" band (mjx_visuomotor/app/study/report.py: WITHIN)
ARM_NAMES = {"scratch": "scratch", "finetune": "fine-tune", "maml": "MAML", "none": "none (zero shot)"}
METRIC_NAMES = {"closed_loop_success": "closed loop", "action_accuracy": "action accuracy",
                "on_policy_accuracy": "on-policy accuracy"}
FIGURES = {  # PNG -> (what it shows, the section embedding it); any other PNG is listed by its name
    "reproduce_cpu/figure2.png": ("The cpu study: success against N per arm", "The cpu study"),
    "reproduce_quick/figure2.png": ("The quick study (README's main job): success against N per arm",
                                    "The quick study (README's main job)"),
    "adaptation_speed.png": ("Adaptation at a held-out camera", "Adaptation speed at one held-out camera"),
    "adaptation_sampled_protocol.png": ("Every arm at 8 unseen sampled cameras x 3 seeds",
                                        "Adaptation at unseen sampled cameras: 8 cameras x 3 seeds"),
    "adaptation_sampled_randomized.png": ("The camera-randomised baseline at the same unseen cameras",
                                          "The camera-randomised baseline at the same unseen cameras"),
    "adaptation_sampled_meta1000.png": ("MAML after 1000 meta-steps at the same unseen cameras",
                                        "Ablation: MAML after 1000 meta-steps at the same unseen cameras"),
    "adaptation_sampled_rates.png": ("MAML with its inner rates learned at their own rate, same unseen cameras",
                                     "Ablation: inner rates learned at their own Adam rate"),
    "adaptation_sampled_scratch.png": ("Scratch (BC + DAgger on the new episodes) at the same unseen cameras",
                                       "Scratch at the same unseen cameras: the paper's arm without meta-learning"),
    "adaptation_sampled_k3.png": ("MAML with K = 3 inner steps at the same unseen cameras",
                                  "Ablation: K = 3 inner steps at the same unseen cameras"),
    "maml_ablations.png": ("Every MAML ablation at the same unseen cells, paired with the protocol run",
                           "MAML ablations at the same unseen cameras"),
    "adaptation_sampled_k1_lr333.png": ("MAML with K = 1 at inner rate 3.33 at the same unseen cameras",
                                        "Ablation: K = 1 at inner rate 3.33"),
    "adaptation_sampled_k3_300.png": ("MAML with K = 3 after 300 meta-steps at the same unseen cameras",
                                      "Ablation: K = 3 after 300 meta-steps"),
    "adaptation_sampled_k3_fo.png": ("First-order MAML, K = 3, at the same unseen cameras",
                                     "Ablation: first-order MAML, K = 3"),
    "adaptation_sampled_normalize.png": ("MAML with normalised feature errors at the same unseen cameras",
                                         "Ablation: feature errors normalised per dimension"),
    "adaptation_sampled_cameras5.png": ("MAML meta-trained on 5 fixed sampled cameras at the same unseen cameras",
                                        "Ablation: 5 fixed meta-training cameras instead of fresh ones"),
    "adaptation_sampled_outside.png": ("Every arm at cameras just outside the sampling box",
                                       "Extrapolation: cameras just outside the sampling box"),
    "adaptation_sampled.png": ("The pilot: every arm at 4 unseen sampled cameras",
                               "A pilot at 4 unseen sampled cameras, seed 0"),
    "adaptation_sampled_maml_adam.png": ("Adam from the meta-learned start at unseen sampled cameras",
                                         "Adam from the meta-learned start at unseen sampled cameras"),
}
OTHER_ROWS = 20  # a generically rendered list longer than this is only counted
COMMANDS = {  # what regenerates each file (the benchmark scripts' docstrings; argv is shown where a file keeps it)
    "baseline_runs": "uv run python benchmarks/baseline_runs.py RUN [RUN ...]",
    "baseline_runs_narrow_hand": "uv run mjxv train-baseline --preset cpu --task narrow_hand --rounds 7 --seed 0 --out "
                                 "runs/cpu-narrow_hand-r7 && uv run python benchmarks/baseline_runs.py "
                                 "runs/cpu-narrow_hand-r7 --out benchmarks/results/baseline_runs_narrow_hand.json",
    "dagger_vs_bc_gap": "uv run python benchmarks/dagger_vs_bc_gap.py DAGGER_RUN:BC_RUN [...]",
    "adaptation_speed": "uv run python benchmarks/adaptation_speed.py --meta runs/meta-cpu --floors",
    "adaptation_sampled": "uv run python benchmarks/adaptation_sampled.py --meta RUN",
    "adaptation_sampled_maml_adam": "uv run python benchmarks/adaptation_sampled.py --maml-adam "
                                    "--meta RUN --out benchmarks/results/adaptation_sampled_maml_adam.json",
    "meta_grad_cost": "uv run python benchmarks/meta_grad_cost.py --vmap",
    "meta_processes": "uv run python benchmarks/meta_processes.py",
    "rollout_cell": "uv run python benchmarks/rollout_cell.py --repeats 3",
    "train_throughput": "uv run --extra bench-torch python benchmarks/train_throughput.py",
    "xla_flag_ab": "uv run python benchmarks/xla_flag_ab.py",
    "sim_throughput": "uv run python benchmarks/sim_throughput.py",
    "render_throughput": "uv run --extra pybullet python benchmarks/render_throughput.py",
    "collect_throughput": "uv run python benchmarks/collect_throughput.py",
    "rollout_throughput": "uv run python benchmarks/rollout_throughput.py",
    "loader_throughput": "uv run python benchmarks/loader_throughput.py",
    "expert_robustness": "uv run python benchmarks/expert_robustness.py",
    "view_controls": "uv run python benchmarks/view_controls.py RUN [RUN ...]",
    "hand_view": "uv run python benchmarks/hand_view.py",
    "pybullet_reference": "uv run --extra pybullet python -m mjx_visuomotor.reference.benchmark",
}


# --- formatting ---------------------------------------------------------------------------------------------
def fx(x, digits: int = 2) -> str:
    """A fraction (success rate, accuracy) at fixed decimals; '-' for a missing value."""
    if x is None:
        return "-"
    return f"{float(x):.{digits}f}"


def fn(x) -> str:
    """Any other quantity (times, rates, ratios): about three significant digits, thousands separated."""
    if x is None or x == "":
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    x = float(x)
    a = abs(x)
    if a >= 100:
        return f"{x:,.0f}"
    if a >= 10:
        return f"{x:.1f}"
    if a >= 1:
        return f"{x:.2f}"
    if a >= 0.001 or a == 0:
        return f"{x:.3f}"
    return f"{x:.1e}"


def fg(x) -> str:
    """A loss or other small quantity: three significant digits."""
    return "-" if x is None else f"{float(x):.3g}"


def mmm(mean, lo, hi, digits: int = 2) -> str:
    """mean [min, max]."""
    if mean is None:
        return "-"
    return f"{fx(mean, digits)} [{fx(lo, digits)}, {fx(hi, digits)}]"


def ci(x, bounds, digits: int = 2) -> str:
    """value [lo, hi] from a stored interval."""
    if not bounds:
        return fx(x, digits)
    return f"{fx(x, digits)} [{fx(bounds[0], digits)}, {fx(bounds[1], digits)}]"


def table(headers: list[str], rows: list[list]) -> str:
    """A markdown table; cells are str()-ed, '|' escaped."""
    def cell(v) -> str:
        return str(v).replace("|", "\\|")
    out = ["| " + " | ".join(cell(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def slug(title: str) -> str:
    """GitHub's heading anchor."""
    s = "".join(c for c in title.lower() if c.isalnum() or c in " -_")
    return s.replace(" ", "-")


def machine_line(m: dict | None) -> str:
    """One line naming the machine a file records (its `machine` block)."""
    if not m:
        return "Machine: not recorded in the file."
    parts = [m.get("cpu", "?")]
    if m.get("cores") is not None:
        parts.append(f"{m['cores']} cores")
    if m.get("memory_gib") is not None:
        parts.append(f"{float(m['memory_gib']):.0f} GiB")
    text = ", ".join(parts)
    if m.get("platform"):
        text += f"; {m['platform']}"
    if m.get("python"):
        text += f"; Python {m['python']}"
    vers = {k: v for k, v in sorted((m.get("versions") or {}).items()) if v}
    if vers:
        text += "; " + ", ".join(f"{k} {v}" for k, v in vers.items())
    if m.get("jax_devices"):
        text += f"; JAX devices {', '.join(m['jax_devices'])}"
    if m.get("gl_renderer"):
        text += f"; GL {m.get('gl_platform', '')} {m['gl_renderer']}".replace("  ", " ")
    if m.get("xla_flags"):
        text += f"; XLA_FLAGS `{m['xla_flags']}`"
    if m.get("load_avg"):
        text += "; load average at start " + " / ".join(f"{float(v):.2f}" for v in m["load_avg"])
    return f"Machine: {text}."


def machine_short(m: dict | None) -> str:
    if not m:
        return "machine not recorded"
    s = f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores"
    if m.get("memory_gib") is not None:
        s += f", {float(m['memory_gib']):.0f} GiB"
    return s


def source(files: list[str], command: str, machine: dict | None) -> list[str]:
    """The lines naming a section's files, the command that regenerates them, and the machine."""
    return ["- Source: " + ", ".join(f"`{SHOWN}/{f}`" for f in files) + ".", f"- Regenerate: `{command}`.",
            "- " + machine_line(machine)]


def _load(results: pathlib.Path, name: str):
    p = results / name
    return json.loads(p.read_text()) if p.is_file() else None


def _num(v: str):
    if v is None or v == "":
        return None
    try:
        return int(v)
    except ValueError:
        try:
            return float(v)
        except ValueError:
            return v


def _csv(path: pathlib.Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]


def _base(run: str) -> str:
    return pathlib.PurePosixPath(run).name if run else "-"


# --- the cpu study (reproduce_cpu/) -------------------------------------------------------------------------
class Study:
    """The cpu study's files, read once."""

    def __init__(self, results: pathlib.Path):
        d = results / "reproduce_cpu"
        self.dir = d
        self.summary = _csv(d / "summary.csv")
        self.results = _csv(d / "results.csv")
        self.results_json = _load(d, "results.json") or []
        self.earlier = _csv(d / "earlier_run_with_n5.csv")
        self.config = _load(d, "config.json") or {}
        self.study = self.config.get("reproduce", {})
        self.machine = self.config.get("machine")
        self.report = (d / "report.md").read_text() if (d / "report.md").is_file() else None
        arms = {s["arm"] for s in self.summary}
        order = self.study.get("arms", [])
        self.arms = [a for a in order if a in arms] + sorted(arms - set(order))
        self.ns = sorted({s["episodes"] for s in self.summary})
        cams = {s["camera"] for s in self.summary}
        self.cameras = sorted(c for c in cams if c != "mean") + (["mean"] if "mean" in cams else [])
        fields = list(self.summary[0]) if self.summary else []
        self.metrics = [m for m in METRIC_NAMES if f"{m}_mean" in fields]
        self.metrics += [f[:-5] for f in fields if f.endswith("_mean") and f[:-5] not in self.metrics]

    def cell(self, camera, arm, n) -> dict | None:
        return next((s for s in self.summary if s["camera"] == camera and s["arm"] == arm and s["episodes"] == n),
                    None)

    def headline_camera(self):
        return "mean" if "mean" in self.cameras else (self.cameras[0] if self.cameras else None)

    def seeds(self) -> int | None:
        s = [r["seeds"] for r in self.summary if isinstance(r.get("seeds"), int)]
        return min(s) if s else self.study.get("seeds")

    def zero_shot(self) -> list[dict]:
        return sorted((r for r in self.results if r["arm"] == "none"), key=lambda r: r["camera"])

    def level(self) -> dict:
        """The baseline camera's level: the zero-shot row of camera 0, as the study's report defines it."""
        r = next((r for r in self.results if r["arm"] == "none" and r["camera"] == 0), None)
        return {m: (r or {}).get(m) for m in self.metrics}

    def episodes_to_level(self, camera, arm: str, metric: str):
        lv = self.level().get(metric)
        if lv is None:
            return None
        for n in self.ns:
            c = self.cell(camera, arm, n)
            v = c and c.get(f"{metric}_mean")
            if v is not None and v >= lv - WITHIN - 1e-9:
                return n
        return None


def _cams_text(cams) -> str:
    return ", ".join(str(c) for c in cams)


def readme_block(results_dir=RESULTS) -> str:
    """The text between README's results-table markers: the cpu study's headline closed-loop table."""
    st = Study(pathlib.Path(results_dir))
    cam = st.headline_camera()
    held = [c for c in st.cameras if c != "mean"]
    where = (f"mean over held-out cameras {_cams_text(held)}" if cam == "mean" else f"held-out camera {cam}")
    caption = (f"Closed-loop success after N new episodes at a held-out camera ({where}; {st.seeds()} seeds, "
               f"[min, max] over seeds). Source: `{SHOWN}/reproduce_cpu/summary.csv`, from `{STUDY_CMD}` on "
               f"{machine_short(st.machine)}; every result: [docs/results.md](docs/results.md).")
    rows = [[ARM_NAMES.get(a, a)] + [_sum_cell(st, cam, a, n, "closed_loop_success") for n in st.ns] for a in st.arms]
    return "\n" + caption + "\n\n" + table(["arm"] + [f"N = {n}" for n in st.ns], rows) + "\n\n"


# --- the quick study (reproduce_quick/): README's main job --------------------------------------------------
def _quick_rows(results: pathlib.Path) -> tuple[list[dict], dict] | None:
    d = results / "reproduce_quick"
    rows = _csv(d / "results.csv")
    return (rows, _load(d, "config.json") or {}) if rows else None


def quick_table(results_dir=RESULTS) -> list[str] | None:
    """The quick study's table: the baseline camera, zero shot at each held-out camera, every arm there per N, each
    with its Wilson interval, and the share of the zero-shot drop it recovers."""
    from mjx_visuomotor import observation

    got = _quick_rows(pathlib.Path(results_dir))
    if got is None:
        return None
    rows, config = got
    study = config.get("reproduce", {})
    held = study.get("heldout_cameras", [])
    base = next((r for r in rows if r["camera"] == 0 and r["arm"] == "none"), None)
    if base is None:
        return None

    controls = [k.removesuffix("_success") for k in base if k.endswith(("_shuffled_success", "_blank_success"))]

    def cl(r):
        return (f"{fx(r['closed_loop_success'])} [{fx(r['closed_loop_lo'])}, {fx(r['closed_loop_hi'])}]",
                *[fx(r.get(f"{c}_success")) for c in controls])

    out = [["baseline camera (0), no adaptation", "-", *cl(base), "-"]]
    for cam in held:
        zero = next((r for r in rows if r["camera"] == cam and r["arm"] == "none"), None)
        if zero is None:
            continue
        drop = base["closed_loop_success"] - zero["closed_loop_success"]
        out.append([f"held-out camera {cam}, zero shot", 0, *cl(zero), "-"])
        for arm in [a for a in study.get("arms", []) if a != "none"]:
            for r in sorted((r for r in rows if r["camera"] == cam and r["arm"] == arm), key=lambda r: r["episodes"]):
                share = (r["closed_loop_success"] - zero["closed_loop_success"]) / drop if drop > 0 else None
                out.append([f"camera {cam}, {ARM_NAMES.get(arm, arm)}", r["episodes"], *cl(r),
                            "-" if share is None else f"{100 * share:.0f}%"])
    n = base.get("closed_loop_episodes")
    return [f"Closed-loop success, 95% Wilson interval over {n} held-out object configurations per row (seed "
            f"{', '.join(str(s) for s in sorted({r['seed'] for r in rows}))}). Source: "
            f"`{SHOWN}/reproduce_quick/results.csv`, from `{QUICK_CMD}` on {machine_short(config.get('machine'))}."
            + "".join(f" {observation.control_label(c).capitalize()}: the same episodes, "
                      + (f"another episode's {c.split('_')[0]} images." if c.endswith("shuffled") else
                         f"{c.split('_')[0]} images black.") for c in controls),
            "", table(["system", "new episodes N", "closed loop", *[observation.control_label(c) for c in controls],
                       "of the zero-shot drop recovered"], out)]


def _block(lines: list[str] | None, missing: str) -> str:
    """The text between a pair of README markers: the lines, or what is missing from the result files."""
    return "\n" + ("\n".join(wrap(lines)) if lines else f"(no {missing} in the result files)") + "\n\n"


WIDTH = 120  # prose lines are wrapped to this; table rows, headings, figures and lists stay whole


def wrap(lines: list[str]) -> list[str]:
    """Markdown lines with every long prose line wrapped at WIDTH (the same paragraph once rendered)."""
    import textwrap

    out = []
    for text in lines:
        for line in text.split("\n"):
            item = line.startswith("- ")  # a list item: its continuation lines indented under it
            plain = line and (item or not line.startswith(("|", "#", "!", "-", "*", " ", "<", "```")))
            out += textwrap.wrap(line, WIDTH, subsequent_indent="  " if item else "", break_long_words=False,
                                 break_on_hyphens=False) if plain and len(line) > WIDTH else [line]
    return out


def quick_block(results_dir=RESULTS) -> str:
    """The text between README's quick-table markers."""
    return _block(quick_table(results_dir), "quick study")


def sec_quick(results: pathlib.Path) -> list[str] | None:
    t = quick_table(results)
    if t is None:
        return None
    d = results / "reproduce_quick"
    files = [f"reproduce_quick/{f}" for f in ("results.csv", "summary.csv", "config.json", "report.md")
             if (d / f).is_file()]
    config = _load(d, "config.json") or {}
    L = ["## The quick study (README's main job)", ""]
    L += source(files, QUICK_CMD, config.get("machine"))
    L += ["", f"The study's own report, written by the run: [reproduce_quick/report.md]({LINK}/reproduce_quick/"
          "report.md).", "", *t, ""]
    if (d / "figure2.png").is_file():
        L += [f"![The quick study: success against N per arm]({LINK}/reproduce_quick/figure2.png)", ""]
    return L


def _sum_cell(st: Study, cam, arm, n, metric) -> str:
    c = st.cell(cam, arm, n)
    if c is None:
        return "-"
    d = 2 if metric == "closed_loop_success" else 3
    return mmm(c.get(f"{metric}_mean"), c.get(f"{metric}_min"), c.get(f"{metric}_max"), d)


def sec_study(results: pathlib.Path) -> list[str] | None:
    st = Study(results)
    if not st.summary:
        return None
    files = [f"reproduce_cpu/{f}" for f in ("summary.csv", "results.csv", "results.json", "config.json",
                                            "report.md") if (st.dir / f).is_file()]
    L = ["## The cpu study", ""]
    L += source(files, STUDY_CMD, st.machine)
    L += ["", f"The study's own report, written by the run: [reproduce_cpu/report.md]({LINK}/reproduce_cpu/report.md)"
          ".", ""]
    s, tr = st.study, st.study.get("train", {})
    meta = s.get("meta", {}).get("meta", {})
    enc = tr.get("policy", {}).get("encoder", {})
    settings = [
        ["held-out cameras", _cams_text(s.get("heldout_cameras", []))],
        ["new episodes N", _cams_text(s.get("episodes", []))],
        ["seeds", s.get("seeds", "-")],
        ["arms", ", ".join(s.get("arms", []))],
        ["closed-loop episodes per cell", s.get("adapt", {}).get("eval_episodes", "-")],
        ["adaptation steps (fine-tune, MAML)", s.get("adapt", {}).get("steps", "-")],
        ["scratch DAgger rounds", s.get("scratch_rounds", "-")],
        ["baseline: demos + rounds x episodes",
         f"{tr.get('demos', '-')} + {tr.get('rounds', '-') - 1 if tr.get('rounds') else '-'} x "
         f"{tr.get('episodes_per_round', '-')}"],
        ["baseline: encoder width, head, image size",
         f"{enc.get('width', '-')}, {enc.get('head', '-')}, {tr.get('image_size', '-')} px"],
        ["meta-training: meta-steps, K, meta-batch",
         ", ".join(str(meta.get(k, "-")) for k in ("meta_steps", "inner_steps", "meta_batch"))],
    ]
    L += ["Settings (from `config.json`):", "", table(["setting", "value"], settings), ""]
    if (st.dir / "figure2.png").is_file():
        L += [f"![The cpu study: success against N per arm]({LINK}/reproduce_cpu/figure2.png)", ""]
    cam = st.headline_camera()
    L += ["### Headline: mean over held-out cameras", "",
          "Each cell: mean over seeds of the mean over held-out cameras; [min, max] over seeds.", ""]
    rows = [[ARM_NAMES.get(a, a), METRIC_NAMES.get(m, m)] + [_sum_cell(st, cam, a, n, m) for n in st.ns]
            for m in st.metrics for a in st.arms]
    L += [table(["arm", "metric"] + [f"N = {n}" for n in st.ns], rows), ""]
    L += ["### Per held-out camera", "", "Mean over seeds [min, max], and the standard deviation over seeds.", ""]
    for c in st.cameras:
        if c == "mean":
            continue
        L += [f"Camera {c}:", ""]
        head = ["arm", "N", "seeds"]
        for m in st.metrics:
            head += [METRIC_NAMES.get(m, m), "std"]
        rows = []
        for a in st.arms:
            for n in st.ns:
                x = st.cell(c, a, n)
                if x is None:
                    continue
                row = [ARM_NAMES.get(a, a), n, x.get("seeds")]
                for m in st.metrics:
                    row += [_sum_cell(st, c, a, n, m), fx(x.get(f"{m}_std"), 3)]
                rows.append(row)
        L += [table(head, rows), ""]
    L += _study_zero_shot(st) + _study_level(st) + _study_time(st) + _study_earlier(st)
    return L


def _study_zero_shot(st: Study) -> list[str]:
    zs = st.zero_shot()
    if not zs:
        return []
    held = set(st.study.get("heldout_cameras", []))
    L = ["### Zero shot: the baseline system unchanged at each canonical camera", "",
         "The floor adaptation starts from; camera 0 is the baseline camera. [lo, hi]: the interval results.csv "
         "stores (Wilson).", ""]
    rows = [[f"{r['camera']}" + (" (baseline)" if r["camera"] == 0 else ""),
             ci(r.get("closed_loop_success"), (r.get("closed_loop_lo"), r.get("closed_loop_hi"))),
             ci(r.get("action_accuracy"), (r.get("action_accuracy_lo"), r.get("action_accuracy_hi")), 3),
             r.get("closed_loop_episodes", "-"), "yes" if r["camera"] in held else ""] for r in zs]
    return L + [table(["camera", "closed loop", "action accuracy", "closed-loop episodes", "held out"], rows), ""]


def _study_level(st: Study) -> list[str]:
    lv = st.level()
    if all(v is None for v in lv.values()):
        return []
    L = ["### Episodes needed to reach the baseline camera's level", "",
         f"The smallest N whose seed-mean is at least the level minus {WITHIN:.2f} (the study's rule); the level is "
         f"the zero-shot result at camera 0; '> N' = not reached within the grid.", ""]
    top = max(st.ns) if st.ns else None
    rows = []
    for c in st.cameras:
        for m in st.metrics:
            if lv.get(m) is None:
                continue
            cells = []
            for a in st.arms:
                n = st.episodes_to_level(c, a, m)
                cells.append(str(n) if n is not None else f"> {top}")
            rows.append([c, METRIC_NAMES.get(m, m), fx(lv[m], 2 if m == "closed_loop_success" else 3)] + cells)
    L += [table(["camera", "metric", "level"] + [ARM_NAMES.get(a, a) for a in st.arms], rows), ""]
    hist = _report_rounds(st.report)
    if hist:
        L += ["The baseline run's own rounds (training from nothing at the baseline camera), as "
              "`reproduce_cpu/report.md` records them:", "", hist, ""]
    return L


def _report_rounds(report: str | None) -> str | None:
    """The baseline-rounds table of the study's report.md (the only file that holds it), verbatim."""
    if not report:
        return None
    lines = report.splitlines()
    start = next((i for i, x in enumerate(lines) if x.startswith("## ") and "own rounds" in x), None)
    if start is None:
        return None
    body = []
    for x in lines[start + 1:]:
        if x.startswith("|"):
            body.append(x)
        elif body:
            break
    return "\n".join(body) or None


def _study_time(st: Study) -> list[str]:
    rows = [r for r in st.results_json if r.get("seconds") is not None]
    if not rows:
        return []
    L = ["### Wall time per cell", "",
         "Seconds per cell as `results.json` records them (adaptation or training plus evaluation); the total of "
         "the study's other stages (baseline, meta-training) is not stored.", ""]
    zs = [r["seconds"] for r in rows if r["arm"] == "none"]
    cells = [r["seconds"] for r in rows if r["arm"] != "none"]
    L += [table(["stage", "cells", "seconds", "minutes"],
                [["zero shot", len(zs), fn(sum(zs)), fx(sum(zs) / 60, 1)],
                 ["adaptation cells", len(cells), fn(sum(cells)), fx(sum(cells) / 60, 1)],
                 ["all cells", len(zs) + len(cells), fn(sum(zs) + sum(cells)), fx((sum(zs) + sum(cells)) / 60, 1)]]),
          ""]
    per = []
    for a in st.arms:
        for n in st.ns:
            v = [r["seconds"] for r in rows if r["arm"] == a and r["episodes"] == n]
            if v:
                per.append([ARM_NAMES.get(a, a), n, len(v), fn(float(np.median(v))), fn(min(v)), fn(max(v))])
    L += [table(["arm", "N", "cells", "median s", "min s", "max s"], per), ""]
    blocks = {}
    for r in rows:
        if r["arm"] != "none":
            blocks.setdefault((r["camera"], r["seed"]), []).append(r["seconds"])
    if blocks:
        L += ["Per (camera, seed) block of cells:", "",
              table(["camera", "seed", "cells", "seconds"],
                    [[c, s, len(v), fn(sum(v))] for (c, s), v in sorted(blocks.items())]), ""]
    return L


def _study_earlier(st: Study) -> list[str]:
    if not st.earlier or not st.results:
        return []
    key = [k for k in st.results[0]]
    cur = [tuple(r.get(k) for k in key) for r in st.results]
    old = {tuple(r.get(k) for k in key) for r in st.earlier}
    same = sum(1 for r in cur if r in old)
    L = ["### An earlier run of the same study", "",
         f"`reproduce_cpu/earlier_run_with_n5.csv`, kept beside this run. Rows of `results.csv` identical in it: "
         f"{same} of {len(cur)}.", ""]
    extra = sorted({r["episodes"] for r in st.earlier if r["arm"] != "none"} - set(st.ns))
    held = [c for c in st.cameras if c != "mean"]
    if extra and held:
        L += ["Its grid points this run lacks; mean over held-out cameras, then over seeds, [min, max] over seeds:",
              ""]
        rows = []
        for m in ("closed_loop_success", "action_accuracy"):
            for a in st.arms:
                row = [ARM_NAMES.get(a, a), METRIC_NAMES.get(m, m)]
                for n in extra:
                    seeds = sorted({r["seed"] for r in st.earlier if r["arm"] == a and r["episodes"] == n})
                    per_seed = []
                    for s in seeds:
                        v = [r[m] for r in st.earlier if r["arm"] == a and r["episodes"] == n and r["seed"] == s
                             and r["camera"] in held]
                        if len(v) == len(held):
                            per_seed.append(float(np.mean(v)))
                    d = 2 if m == "closed_loop_success" else 3
                    row.append(mmm(float(np.mean(per_seed)), min(per_seed), max(per_seed), d) if per_seed else "-")
                rows.append(row)
        L += [table(["arm", "metric"] + [f"N = {n}" for n in extra], rows), ""]
    return L


# --- baseline runs, DAgger vs BC ----------------------------------------------------------------------------
def sec_baseline(results: pathlib.Path) -> list[str] | None:
    return _baseline_runs(results, "baseline_runs", "Baseline runs: BC and DAgger per arm and seed")


def sec_baseline_narrow(results: pathlib.Path) -> list[str] | None:
    return _baseline_runs(results, "baseline_runs_narrow_hand", "The `cpu` recipe on narrow_hand, two more rounds",
                          "The `cpu` preset's recipe with 7 rounds instead of 5 (two more all-learner DAgger rounds) "
                          "on narrow_hand, the task whose 15 deg wrist view makes the external camera necessary: "
                          "issue 33 asks for >= 0.90 closed loop of the two-camera fixed baseline there.")


def _baseline_runs(results: pathlib.Path, name: str, title: str, intro: str | None = None) -> list[str] | None:
    d = _load(results, f"{name}.json")
    if d is None:
        return None
    L = [f"## {title}", ""]
    L += source([f"{name}.json"], COMMANDS[name], d.get("machine"))
    L += ["", (f"{intro} " if intro else "") + "The machine line is the process that summarised the runs; each run's "
          "own numbers are read from its folder. Runs: " + ", ".join(f"`{_base(r['run'])}`" for r in d.get("runs", []))
          + ".", ""]
    L += ["### Per arm", "", "Mean over seeds [min, max].", ""]
    rows = [[a["arm"], _cams_text(a.get("seeds", [])),
             mmm(a.get("closed_loop_success_mean"), a.get("closed_loop_success_min"),
                 a.get("closed_loop_success_max")),
             mmm(a.get("action_accuracy_mean"), a.get("action_accuracy_min"), a.get("action_accuracy_max"), 3),
             mmm(a.get("on_policy_accuracy_mean"), a.get("on_policy_accuracy_min"),
                 a.get("on_policy_accuracy_max"), 3)] for a in d.get("arms", [])]
    L += [table(["arm", "seeds", "closed loop", "action accuracy (held-out expert states)",
                 "on-policy accuracy"], rows), ""]
    L += ["### Per run", "", "Final round; minutes = collection + training + evaluation over all rounds.", ""]
    rows = [[_base(r.get("run")), r.get("arm"), r.get("seed"), r.get("episodes"),
             fx(r.get("closed_loop_success")), fx(r.get("closed_loop_lifted")), r.get("closed_loop_episodes"),
             fx(r.get("action_accuracy"), 3), fx(r.get("on_policy_accuracy"), 3), r.get("on_policy_source", "-"),
             fn(r.get("minutes"))] for r in d.get("runs", [])]
    L += [table(["run", "arm", "seed", "episodes", "closed loop", "lifted", "closed-loop episodes",
                 "action accuracy", "on-policy accuracy", "on-policy from", "minutes"], rows), ""]
    runs = [r for r in d.get("runs", []) if r.get("history")]
    if runs:
        rounds = sorted({h["round"] for r in runs for h in r["history"]})
        L += ["### Per round", "", "Closed loop / action accuracy after each round (expert-labelled episodes so far "
              "in brackets).", ""]
        rows = []
        for r in runs:
            by = {h["round"]: h for h in r["history"]}
            rows.append([_base(r["run"])] + [
                f"{fx(by[k].get('closed_loop_success'))} / {fx(by[k].get('action_accuracy'), 3)} "
                f"({by[k].get('expert_labelled_episodes', by[k].get('episodes', '-'))})" if k in by else "-"
                for k in rounds])
        L += [table(["run"] + [f"round {k}" for k in rounds], rows), ""]
    return L


def sec_gap(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "dagger_vs_bc_gap.json")
    if d is None:
        return None
    L = ["## DAgger vs BC: accuracy on their own training data", ""]
    L += source(["dagger_vs_bc_gap.json"], COMMANDS["dagger_vs_bc_gap"], d.get("machine"))
    L += ["", "Action accuracy of each run's final policy on the round-0 demonstrations both arms share, on its own "
          "training aggregate, and on the held-out expert episodes; gap = round 0 - held out; xyz error in mm.", ""]
    rows = [[m.get("lr_schedule"), m.get("arm"), _cams_text(m.get("seeds", [])), fx(m.get("round0_accuracy_mean"), 3),
             fx(m.get("aggregate_accuracy_mean"), 3), fx(m.get("heldout_accuracy_mean"), 3), fx(m.get("gap_mean"), 3),
             fn(m.get("round0_xyz_error_mm_mean")), fn(m.get("aggregate_xyz_error_mm_mean")),
             fn(m.get("heldout_xyz_error_mm_mean"))] for m in d.get("mean", [])]
    L += ["### Means over seeds", "",
          table(["lr schedule", "arm", "seeds", "round 0", "aggregate", "held out", "gap", "round-0 error",
                 "aggregate error", "held-out error"], rows), ""]
    runs = d.get("runs", [])
    if runs:
        step = runs[0].get("bucket_steps")
        L += ["### Per run: where the held-out misses fall", "",
              f"Held-out xyz misses and where they fall (control-step buckets of {step}); distances are medians, "
              "in mm: the error, and the label's distance from the hand at the misses and over all steps.", ""]
        rows = [[r.get("lr_schedule"), r.get("seed"), r.get("arm"), _base(r.get("run")),
                 fx(r.get("round0_accuracy"), 3),
                 fx(r.get("aggregate_accuracy"), 3), fx(r.get("heldout_accuracy"), 3), fx(r.get("gap"), 3),
                 r.get("xyz_misses"), " ".join(str(b) for b in r.get("misses_per_bucket", [])),
                 fn(r.get("median_error_mm")), fn(r.get("p90_error_mm")), fn(r.get("label_distance_at_misses_mm")),
                 fn(r.get("label_distance_all_mm"))] for r in runs]
        L += [table(["lr schedule", "seed", "arm", "run", "round 0", "aggregate", "held out", "gap", "xyz misses",
                     "misses per bucket", "median error", "p90 error", "label distance at misses",
                     "label distance, all"], rows), ""]
    return L


# --- camera adaptation, meta-gradient ------------------------------------------------------------------------
def _cam(c: dict | None) -> str:
    if not c:
        return "-"
    s = ", ".join(f"{k} {c[key]:g}" for k, key in (("az", "azimuth"), ("el", "elevation"), ("dist", "distance"),
                                                   ("fovy", "fovy"), ("roll", "roll")) if c.get(key) is not None
                  and (key != "roll" or c[key]))
    return s or "-"


def sec_adaptation(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "adaptation_speed.json")
    if d is None:
        return None
    argv = d.get("argv")
    cmd = ("uv run python benchmarks/adaptation_speed.py " + " ".join(argv)) if argv else COMMANDS["adaptation_speed"]
    L = ["## Adaptation speed at one held-out camera", ""]
    L += source(["adaptation_speed.json"], cmd, d.get("machine"))
    L += ["", f"Meta-training run `{_base(d.get('meta_run'))}`; held-out camera {d.get('camera_index')} "
          f"({_cam(d.get('camera'))}); one seed. Baseline camera's closed loop {fx(d.get('baseline_camera_success'))}, "
          f"within {fx(d.get('within'))}.", ""]
    if (results / "adaptation_speed.png").is_file():
        L += [f"![Adaptation at a held-out camera]({LINK}/adaptation_speed.png)", ""]
    floors = d.get("floors") or ([d["floor"]] if d.get("floor") else [])
    if floors:
        L += ["### No adaptation, per canonical camera", "", "[lo, hi]: the stored interval.", ""]
        rows = [[f.get("camera_index"), _cam(f.get("camera")),
                 ci(f.get("closed_loop_success"), f.get("closed_loop_ci95")),
                 fx(f.get("action_accuracy"), 3)] for f in floors]
        L += [table(["camera", "pose", "closed loop", "action accuracy"], rows), ""]
    rows = d.get("rows", [])
    if rows:
        arms = list(dict.fromkeys(r["arm"] for r in rows))
        ns = sorted({r["episodes"] for r in rows})
        by = {(r["arm"], r["episodes"]): r for r in rows}
        L += [f"### New episodes at camera {d.get('camera_index')}", "",
              "Adaptation seconds include rendering the new episodes.", ""]
        out = []
        for label, key, dig in (("closed loop", "closed_loop_success", 2), ("action accuracy", "action_accuracy", 3),
                                ("adaptation s", "adaptation_s", None)):
            for a in arms:
                out.append([ARM_NAMES.get(a, a), label] + [
                    (fx(by[(a, n)].get(key), dig) if dig else fn(by[(a, n)].get(key))) if (a, n) in by else "-"
                    for n in ns])
        L += [table(["arm", "metric"] + [f"N = {n}" for n in ns], out), ""]
    need = d.get("episodes_needed") or {}
    if need:
        L += ["Episodes needed to come within the band of the baseline camera's closed loop (none: not in the grid):",
              "", table(["arm", "episodes", "adaptation s"],
                        [[ARM_NAMES.get(a, a), v.get("episodes") if v.get("episodes") is not None else "none",
                          fn(v.get("adaptation_s"))] for a, v in need.items()]), ""]
    opts = d.get("loss_options") or []
    if opts:
        L += ["### Loss options", "",
              table(["loss", "arm", "N", "closed loop", "action accuracy", "adaptation s", "first loss", "last loss"],
                    [[o.get("loss"), ARM_NAMES.get(o.get("arm"), o.get("arm")), o.get("episodes"),
                      ci(o.get("closed_loop_success"), o.get("closed_loop_ci95")), fx(o.get("action_accuracy"), 3),
                      fn(o.get("adaptation_s")), fg(o.get("loss_first")), fg(o.get("loss_last"))] for o in opts]), ""]
    return L


SAMPLED_ARMS = {"none": "none (zero shot)", "maml": "MAML (its inner loop)", "finetune": "fine-tune (Adam)",
                "finetune_k": "baseline encoder + MAML's inner loop", "maml_adam": "MAML start + Adam",
                "randomized_none": "camera-randomised, zero shot", "randomized_finetune": "camera-randomised + Adam",
                "randomized_maml": "camera-randomised + MAML",
                "scratch": "scratch: BC + DAgger on the N episodes"}


SAMPLED_FILES = {  # adaptation_sampled.py's result files -> their section titles
    SAMPLED_MAIN: "Adaptation at unseen sampled cameras: 8 cameras x 3 seeds",
    "adaptation_sampled_randomized": "The camera-randomised baseline at the same unseen cameras",
    "adaptation_sampled_meta1000": "Ablation: MAML after 1000 meta-steps at the same unseen cameras",
    "adaptation_sampled_rates": "Ablation: inner rates learned at their own Adam rate",
    "adaptation_sampled_scratch": "Scratch at the same unseen cameras: the paper's arm without meta-learning",
    "adaptation_sampled_k3": "Ablation: K = 3 inner steps at the same unseen cameras",
    "adaptation_sampled_k1_lr333": "Ablation: K = 1 at inner rate 3.33",
    "adaptation_sampled_k3_300": "Ablation: K = 3 after 300 meta-steps",
    "adaptation_sampled_k3_fo": "Ablation: first-order MAML, K = 3",
    "adaptation_sampled_normalize": "Ablation: feature errors normalised per dimension",
    "adaptation_sampled_cameras5": "Ablation: 5 fixed meta-training cameras instead of fresh ones",
    "adaptation_sampled_outside": "Extrapolation: cameras just outside the sampling box",
    "adaptation_sampled": "A pilot at 4 unseen sampled cameras, seed 0",
    "adaptation_sampled_maml_adam": "Adam from the meta-learned start at unseen sampled cameras",
}


def sec_adaptation_sampled(results: pathlib.Path) -> list[str] | None:
    """Every arm at unseen cameras (benchmarks/adaptation_sampled.py), one section per file of SAMPLED_FILES; the
    MAML ablations' summary after the protocol run's and the randomised baseline's sections."""
    study = study_headline(results, link=LINK)
    out = [f"## {STUDY_TITLE}", "", *study, ""] if study is not None else []
    out += sec_sampled_headline(results) or []
    for name, title in SAMPLED_FILES.items():
        out += _sampled_section(results, name, title) or []
        if name == "adaptation_sampled_randomized":
            out += sec_ablations(results) or []
    return out or None


ABLATION_TITLE = "MAML ablations at the same unseen cameras"


def ablation_table(results_dir=RESULTS) -> list[str] | None:
    """Every MAML ablation (benchmarks/maml_ablations.py's file): what changed against the protocol meta run, its
    closed loop over the same cells, and the paired differences to the protocol run's MAML and fine-tuning."""
    d = _load(pathlib.Path(results_dir), f"{ABLATIONS}.json")
    if d is None:
        return None

    def pair(p):
        return "-" if not p else f"{p['mean']:+.2f} ({p['better']}/{p['cells']})"

    def near(p):  # against the run that differs least: its value of each field that differs
        if not p:
            return "-"
        was = ", ".join(f"{a} meta-steps" if k == "step" else f"{k} {'default' if a is None else a}"
                        for k, (a, _) in p["differs"].items() if not (k == "train_cameras" and a is None))
        return f"{pair(p)} against {was}"

    ref_step = next((r["meta_step"] for r in d["ablations"] if r["name"] == "reference"), None)

    def what(r):
        text = ", ".join(f"{k} {v}" for k, v in r["changes"].items()) or (
            "none (the protocol run)" if r["meta_step"] == ref_step else "more meta-steps (the run continued)")
        return f"baseline encoder + the inner loop of: {text}" if r["arm"] == "finetune_k" else text
    rows = [[what(r), r["meta_step"], r["inner_steps"], mmm(r["closed_loop_mean"], r["min"], r["max"]),
             f"{r['within']}/{r['cells']}", pair(r.get("vs_reference_maml")), near(r.get("vs_nearest")),
             pair(r.get("vs_finetune_10")),
             pair(r.get("vs_finetune_200")), fn(r["compute_s_median"])] for r in d["ablations"]]
    ft = ", ".join(f"{k} steps {fx(v)}" for k, v in d["finetune"].items())
    return [f"MAML from the fixed-camera baseline, each row a meta run that changes the protocol run's meta-train "
            f"config as named (fields of `mjxv meta-train`), scored at the same {d['cells']} cells (unseen cameras "
            f"x seeds, N = {d['episodes']} new episodes, 50 closed-loop episodes a cell) with its own inner loop. "
            f"Paired: the mean difference in closed loop, same cell, and in how many cells it is higher; the nearest "
            f"run is the row whose meta run differs from this one least (one field where there is one); fine-tune "
            f"is clipped Adam from the baseline encoder on the same episodes ({ft}). The baseline camera: "
            f"{fx(d['baseline_camera'])}. Source: `{SHOWN}/{ABLATIONS}.json`, from `uv run python "
            f"benchmarks/maml_ablations.py`, which reads {', '.join(f'`{f}`' for f in [d['reference'], *d['files']])}"
            f" (each file's command is in its section of [docs/results.md](docs/results.md)); on "
            f"{machine_short(d.get('machine'))}.", "",
            table(["what changed", "meta-steps", "K", "closed loop", f"cells within {WITHIN:.2f}",
                   "vs protocol MAML", "vs the nearest run", "vs 10 Adam steps", "vs 200 Adam steps",
                   "compute s (median)"], rows)]


def ablation_block(results_dir=RESULTS) -> str:
    """The text between README's ablation-table markers."""
    return _block(ablation_table(results_dir), "MAML ablation summary")


def sec_ablations(results: pathlib.Path) -> list[str] | None:
    t = ablation_table(results)
    if t is None:
        return None
    L = [f"## {ABLATION_TITLE}", ""]
    L += source([f"{ABLATIONS}.json", f"{ABLATIONS}.png"], "uv run python benchmarks/maml_ablations.py",
                _load(results, f"{ABLATIONS}.json").get("machine"))
    L += ["", *[x.replace("[docs/results.md](docs/results.md)", "this document") for x in t], ""]
    if (results / f"{ABLATIONS}.png").is_file():
        L += [f"![{ABLATION_TITLE}]({LINK}/{ABLATIONS}.png)", ""]
    return L


def _sampled_section(results: pathlib.Path, name: str, title: str) -> list[str] | None:
    """Per (camera kind, arm, steps), mean [min, max] over cameras and seeds, with the time split; then closed
    loop per camera."""
    d = _load(results, f"{name}.json")
    if d is None:
        return None
    rows = d.get("rows", [])
    args = d.get("args") or {}
    cmd = "uv run python benchmarks/adaptation_sampled.py " + " ".join(_sampled_argv(d))
    L = [f"## {title}", ""]
    L += source([f"{name}.json", f"{name}.png"], cmd.strip(), d.get("machine"))
    seeds = sorted({r["seed"] for r in rows if r["arm"] != "none"})
    L += ["", f"Meta-training run `{_base(d.get('meta_run'))}` (over the camera box); cameras: "
          f"{args.get('n_cameras', '?')} drawn from its test stream (sampled), {args.get('outside', 0)} outside the "
          f"box, canonical {args.get('canonical') or []}; seeds {seeds}; {args.get('eval_episodes', '?')} closed-loop "
          f"episodes a cell. Baseline camera's closed loop {ci(d.get('baseline_camera'), d.get('baseline_camera_ci95'))}"
          f". Compute: the adaptation steps alone (compile apart; at a snapshot of a longer run, its share of the run's "
          f"steps); data: collecting and rendering the new episodes (by the first arm at a camera, N and seed; the "
          f"others reuse them). Mean [min, max] over cameras and seeds.", ""]
    if (results / f"{name}.png").is_file():
        if name in PLOT_WITH:
            L += [f"The figure draws this file's arms beside those of {', '.join(f'`{w}.json`' for w in PLOT_WITH[name])}"
                  f" at the same cameras: `uv run python benchmarks/adaptation_sampled.py --plot-only "
                  f"{SHOWN}/{name}.json --with {' '.join(f'{SHOWN}/{w}.json' for w in PLOT_WITH[name])}`.", ""]
        L += [f"![{title}]({LINK}/{name}.png)", ""]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["kind"], r["arm"], r["episodes"], r["steps"] or 0), []).append(r)
    order = {k: i for i, k in enumerate(SAMPLED_ARMS)}
    out = []
    for (kind, arm, n, steps), g in sorted(groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 99),
                                                                            kv[0][2], kv[0][3])):
        def stat(key, digits=2):
            v = [r[key] for r in g if r.get(key) is not None]
            return mmm(float(np.mean(v)), min(v), max(v), digits) if v else "-"

        def med(key):
            v = [r[key] for r in g if r.get(key) is not None]
            return fn(float(np.median(v))) if v else "-"
        out.append([kind, SAMPLED_ARMS.get(arm, arm), n, steps, len(g), stat("closed_loop_success"),
                    stat("action_accuracy", 3), stat("on_policy_accuracy", 3), med("compute_s"), med("data_s")])
    L += [table(["cameras", "arm", "N", "steps", "cells", "closed loop", "action accuracy", "on-policy accuracy",
                 "compute s (median)", "data s (median)"], out), ""]
    cams = list(dict.fromkeys((r["kind"], r["index"]) for r in rows))
    cols = sorted(dict.fromkeys((r["arm"], r["steps"] or 0) for r in rows), key=lambda c: (order.get(c[0], 99), c[1]))
    by = {}
    for r in rows:
        by.setdefault((r["kind"], r["index"], r["arm"], r["steps"] or 0), []).append(r["closed_loop_success"])
    first = {(r["kind"], r["index"]): r for r in rows}
    L += ["### Closed loop per camera", "", "Camera offsets from the baseline camera (azimuth, elevation in degrees; "
          "distance in m); a cell with several seeds gives their mean.", ""]
    L += [table(["camera", "d azimuth", "d elevation", "d distance"]
                + [f"{SAMPLED_ARMS.get(a, a)}" + (f", {k} steps" if k else "") for a, k in cols],
                [[f"{kind} {i}", fn(first[(kind, i)].get("d_azimuth")), fn(first[(kind, i)].get("d_elevation")),
                  fn(first[(kind, i)].get("d_distance"))]
                 + [fx(float(np.mean(by[(kind, i, a, k)]))) if (kind, i, a, k) in by else "-" for a, k in cols]
                 for kind, i in cams]), ""]
    return L


def sampled_table(results_dir=RESULTS, short: bool = False) -> list[str] | None:
    """The table at unseen cameras: per arm and adaptation step count at N = the steps sweep's N, closed loop
    mean [min, max] over the protocol run's sampled cameras and seeds, how many cells come within WITHIN of the
    baseline camera, and the time split; arms from SAMPLED_EXTRA files at the same cameras are added. short:
    README's caption (three lines; the sources and commands are in docs/results.md's section)."""
    results = pathlib.Path(results_dir)
    d = _load(results, f"{SAMPLED_MAIN}.json")
    if d is None:
        return None
    n = (d.get("args") or {}).get("steps_episodes")
    cams = {json.dumps(r["camera"], sort_keys=True) for r in d["rows"] if r["kind"] == "sampled"}
    rows = [{**r, "file": SAMPLED_MAIN} for r in d["rows"] if r["kind"] == "sampled"]
    extra = []
    for name, rename in SAMPLED_EXTRA.items():
        e = _load(results, f"{name}.json")
        if e is None:
            continue
        got = [{**r, "arm": rename.get(r["arm"], r["arm"]), "file": name} for r in e["rows"]
               if r["kind"] == "sampled" and json.dumps(r["camera"], sort_keys=True) in cams]
        have = {r["arm"] for r in rows}
        rows += [r for r in got if r["arm"] not in have]
        extra.append((name, e))
    level = d["baseline_camera"]
    # every arm of a (camera, seed, N) adapts on the same new episodes, collected and rendered once: that cost is
    # each arm's data time
    collect: dict[tuple, float] = {}
    for r in rows:
        key = (r["file"], r["kind"], r["index"], r["seed"], r["episodes"])
        collect[key] = max(collect.get(key, 0.0), r.get("data_s") or 0.0)
    groups: dict[tuple, list[dict]] = {}
    for r in rows:  # the adaptation arms at the steps sweep's N; scratch at every N it was measured at
        if r["episodes"] in (0, n) or r["arm"] == "scratch":
            groups.setdefault((r["arm"], r["episodes"], r["steps"] or 0), []).append(r)
    order = {k: i for i, k in enumerate(SAMPLED_ARMS)}
    out = []
    for (arm, n_arm, steps), g in sorted(groups.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][1:])):
        v = [r["closed_loop_success"] for r in g]
        near = sum(x >= level - WITHIN for x in v)
        acc = [r["action_accuracy"] for r in g if r.get("action_accuracy") is not None]
        comp = [r["compute_s"] for r in g if r.get("compute_s") is not None]
        data = [collect[(r["file"], r["kind"], r["index"], r["seed"], r["episodes"])] for r in g
                if r.get("compute_s") is not None]
        total = [c + x for c, x in zip(comp, data)]
        if arm == "scratch":  # its collection, rendering and training, in one
            comp = total = [r["fit_s"] for r in g if r.get("fit_s") is not None]
        out.append([SAMPLED_ARMS.get(arm, arm), n_arm, steps if arm != "scratch" else "-",
                    mmm(float(np.mean(v)), min(v), max(v)), f"{near}/{len(v)}",
                    fx(float(np.mean(acc)), 3) if acc else "-",
                    *[fn(float(np.median(x))) if x else "-" for x in (comp, data)],
                    fn(float(max(total))) if total else "-"])
    seeds = sorted({r["seed"] for r in rows if not r["arm"].endswith("none")})
    cmd = "uv run python benchmarks/adaptation_sampled.py " + " ".join(_sampled_argv(d))
    head = table(["arm", "new episodes N", "adaptation steps", "closed loop", f"cells within {WITHIN:.2f} of the "
                  "baseline camera", "action accuracy (paper's metric, mean)", "compute s (median)",
                  "data s (median)", "compute + data s (max)"], out)
    if short:
        return [f"Closed-loop success at {len(cams)} unseen cameras of the sampling box x seeds "
                f"{', '.join(map(str, seeds))}, N = {n} new episodes, {(d.get('args') or {}).get('eval_episodes')} "
                f"episodes a cell: mean [min, max] over cells; the baseline camera scores {fx(level)}. Measured in "
                f"pieces on {machine_short(d.get('machine'))}; sources, commands and the meta-training: "
                f"[docs/results.md]({SAMPLED_ANCHOR}).", "", head]
    rl = "".join(f" The camera-randomised baseline scores "
                 f"{ci(e['randomized_baseline_camera'], e.get('randomized_baseline_camera_ci95'))} there."
                 for _, e in extra if e.get("randomized_baseline_camera") is not None)
    return [f"Closed-loop success at {len(cams)} unseen cameras drawn from the sampling box (a seed no training stage "
            f"uses), seeds {', '.join(map(str, seeds))}, {(d.get('args') or {}).get('eval_episodes')} episodes a cell; "
            f"mean [min, max] over cameras x seeds. The baseline camera: "
            f"{ci(level, d.get('baseline_camera_ci95'))}.{rl} {_meta_text(d.get('meta_config') or {})} Compute: the "
            f"adaptation steps (compile apart); data: collecting and rendering the N new episodes, which every arm "
            f"of a camera and seed shares; scratch's compute is its collection, rendering and training (the first cell compiles). Source: `{SHOWN}/{SAMPLED_MAIN}.json`, from `{cmd}`"
            + "".join(f"; `{SHOWN}/{name}.json`, from `uv run python benchmarks/adaptation_sampled.py "
                      f"{' '.join(_sampled_argv(e))}`" for name, e in extra)
            + f"; on {machine_short(d.get('machine'))}.", "", head]


def _sampled_argv(d: dict) -> list[str]:
    """A sampled-camera file's command-line flags, for benchmarks/adaptation_sampled.py (files written before
    it was its own script recorded the old `--cameras sampled` switch of adaptation_speed.py first)."""
    argv = list(d.get("argv", []))
    return argv[2:] if argv[:2] == ["--cameras", "sampled"] else argv


SAMPLED_TITLE = "Every arm at unseen cameras (README's headline table)"
STUDY_TITLE = "The unseen-camera study, from its one run folder"
SAMPLED_ANCHOR = "docs/results/unseen-cameras.md#every-arm-at-unseen-cameras-readmes-headline-table"


def sec_sampled_headline(results: pathlib.Path) -> list[str] | None:
    """README's headline table with its whole caption (sources, commands, the meta-training, the time split)."""
    t = sampled_table(results)
    return None if t is None else [f"## {SAMPLED_TITLE}", "", *t, ""]


def _meta_text(mc: dict) -> str:
    """One sentence on how the meta run behind a sampled-camera file was meta-trained."""
    m = mc.get("meta") or {}
    if not m:
        return ""
    return (f"MAML meta-trained over the box ({mc.get('protocol')} protocol): {m.get('meta_steps')} meta-steps x "
            f"{m.get('meta_batch')} fresh cameras, K = {m.get('inner_steps')} inner step"
            f"{'s' if m.get('inner_steps') != 1 else ''}, {'first' if m.get('first_order') else 'second'} order"
            f"{_rates_text(m)}.")


def _rates_text(m: dict) -> str:
    """How a meta run's inner rates were set: fixed, or learned at the shared or their own outer Adam rate."""
    if not m.get("learn_inner_lr"):
        return ""
    own = m.get("rates_lr")
    return (f", inner rates learned at their own outer Adam rate {own:g}" if own is not None else
            f", inner rates learned at the shared outer Adam rate {m.get('outer_lr', 1e-3):g}")


def sampled_block(results_dir=RESULTS) -> str:
    """The text between README's sampled-table markers (the short caption): the published headline study's table
    where benchmarks/results/reproduce_unseen/ holds one, else the table the benchmark files give."""
    study = study_headline(results_dir)
    return _block(study if study is not None else sampled_table(results_dir, short=True),
                  "protocol run at sampled cameras")


# --- the headline study, published from its run folder --------------------------------------------------------
PUBLISHED = "reproduce_unseen"  # `mjxv reproduce --preset unseen`'s run folder, copied by --publish
QUICK = "reproduce_quick"  # the main job's, copied by --publish RUN --as reproduce_quick
PUBLISH_FILES = ("config.json", "provenance.json", "results.csv", "results.json", "summary.csv", "steps.csv",
                 "report.md", "figure2.png", "steps.png")


def publish(run: pathlib.Path, results_dir=RESULTS, name: str = PUBLISHED) -> pathlib.Path:
    """Copy a finished study run folder's result files into results_dir/name (the docs are made from there), the
    run paths in its config.json made repo-relative. Raises ValueError naming what the folder lacks."""
    from mjx_visuomotor.data import atomic
    from mjx_visuomotor.sysinfo import repo_relative

    run = pathlib.Path(run)
    missing = [f for f in ("config.json", "provenance.json", "results.json", "results.csv") if not (run / f).is_file()]
    if missing:
        raise ValueError(f"--publish {run}: not a finished study run folder (no {', '.join(missing)})")
    cfg = json.loads((run / "config.json").read_text())
    if not isinstance(cfg.get("reproduce"), dict):
        raise ValueError(f"--publish {run}: its config.json is not a reproduce run's")
    from mjx_visuomotor.app.study import arms, reproduce  # the plan: is every cell of it in?

    plan = reproduce.config_from_dict({k: v for k, v in cfg["reproduce"].items() if k != "baseline"})
    done = sum(1 for f in (run / "cells").glob("*.json") if json.loads(f.read_text())["arm"] not in arms.ZERO_SHOT_ARMS)
    if done < plan.planned_cells:
        raise ValueError(f"--publish {run}: the study is not finished ({done} of {plan.planned_cells} cells): "
                         f"finish it with `uv run mjxv reproduce --resume {run}` first")
    if cfg["reproduce"].get("baseline"):
        cfg["reproduce"]["baseline"] = repo_relative(cfg["reproduce"]["baseline"])
    dest = pathlib.Path(results_dir) / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in PUBLISH_FILES:
        if f == "config.json":
            atomic.write_text(dest / f, json.dumps(cfg, indent=2) + "\n")
        elif (run / f).is_file():
            atomic.write_bytes(dest / f, (run / f).read_bytes())
    return dest


def study_headline(results_dir=RESULTS, name: str = PUBLISHED, link: str = SHOWN) -> list[str] | None:
    """README's headline table from the published study (None when there is none): every arm at its unseen
    sampled cameras (`report.headline`, the table its own report.md shows), with a three-line caption."""
    from mjx_visuomotor.app.study import arms, report

    d = pathlib.Path(results_dir) / name
    rows = _load(d, "results.json")
    if rows is None:
        return None
    prov = _load(d, "provenance.json") or {}
    cfg = (_load(d, "config.json") or {}).get("reproduce", {})
    level = next((r["closed_loop_success"] for r in rows if r["arm"] == "none" and r["camera"] == 0), None)
    cams = sorted({r["camera"] for r in rows if arms.SAMPLED <= r["camera"] < arms.OUTSIDE})
    seeds = sorted({r["seed"] for r in rows if r["episodes"]})
    controls = [c.replace(":", "_") for c in cfg.get("controls") or ()]  # "external_0:shuffled" -> its row prefix
    commit = (prov.get("commit") or "unknown")[:10] + (" (dirty)" if prov.get("dirty") else "")
    return [f"Closed-loop success at {len(cams)} unseen cameras of the sampling box x seeds "
            f"{', '.join(map(str, seeds))}, {(cfg.get('adapt') or {}).get('eval_episodes')} episodes a cell: mean "
            f"[min, max] over cells; the baseline camera scores {fx(level)}. From one `mjxv reproduce` run (its config: "
            f"`{SHOWN}/{name}/config.json`) at commit {commit} on {machine_short(prov.get('machine'))}; its report: "
            f"[{SHOWN}/{name}/report.md]({link}/{name}/report.md).", "",
            table(report.headline_columns(controls), report.headline(rows, level, cams, controls))]


def sec_meta_grad(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "meta_grad_cost.json")
    if d is None:
        return None
    argv = d.get("argv")
    cmd = ("uv run python benchmarks/meta_grad_cost.py " + " ".join(argv)) if argv else COMMANDS["meta_grad_cost"]
    L = ["## Meta-gradient cost", ""]
    L += source(["meta_grad_cost.json"], cmd, d.get("machine"))
    L += ["", "One MAML meta-step against a plain forward + backward pass on the same images; ratio = step time / "
          "plain, in the same process; compile = first call.", ""]
    rows = [[r.get("preset"), r.get("width"), r.get("head"), r.get("image"), r.get("K"), r.get("tasks"),
             f"{r.get('support')} + {r.get('query')}", r.get("images"), r.get("variant"), fn(r.get("compile_s")),
             fn(r.get("step_ms")), fn(r.get("ratio")), r.get("n")] for r in d.get("rows", [])]
    L += [table(["preset", "width", "head", "px", "K", "tasks", "support + query", "images", "variant", "compile s",
                 "step ms", "ratio", "repeats"], rows), ""]
    return L


def sec_meta_processes(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "meta_processes.json")
    if d is None:
        return None
    L = ["## Meta-training across processes (jax.distributed)", ""]
    L += source(["meta_processes.json"], COMMANDS["meta_processes"], d.get("machine"))
    L += ["", "One meta-step of each preset's meta-training (second order, synthetic images) in one process on every "
          "core, the same pinned to one core, and as 2 processes of one `jax.distributed` run (`mjxv meta-train "
          "--processes 2`: one core each, each building and computing half the tasks, the meta-gradient averaged "
          "over gloo). Speed-up = the 1-process step time / the row's; max diff = the largest gap of the "
          "meta-parameters after the same steps from the 1-process run's.", ""]
    rows = [[r.get("preset"), r.get("layout"), r.get("tasks"), r.get("K"), fn(r.get("compile_s")),
             fn(1000 * r["step_s"]) if r.get("step_s") is not None else "-",
             fn(1000 * r["feed_s"]) if r.get("feed_s") is not None else "-", fn(r.get("tasks_per_s")),
             fn(r.get("speedup")), fn(r.get("max_param_diff_vs_1_process"))] for r in d.get("rows", [])]
    L += [table(["preset", "layout", "tasks", "K", "compile s", "step ms", "of it feeding ms", "tasks/s", "speed-up",
                 "max diff"], rows), ""]
    return L


def sec_rollout_cell(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "rollout_cell.json")
    if d is None:
        return None
    L = ["## One closed-loop evaluation cell at the `cpu` preset", ""]
    L += source(["rollout_cell.json"], COMMANDS["rollout_cell"], d.get("machine"))
    args = d.get("args", {})
    L += ["", f"One cell of the study: {args.get('episodes')} episodes of {args.get('steps')} control steps in one "
          "batch, the `cpu` preset's encoders at 84 px acting alone, nothing recorded. \"every camera\" renders the "
          "hand and external views at every step whatever the policy reads (before); \"read cameras\" renders only "
          "the cameras the policy reads (`policy.make_act`'s `cameras`), with the same pixels. Medians of the runs; "
          "stage times per control step.", ""]
    rows = [[r.get("policy"), r.get("rendering"), r.get("runs"), fn(r.get("seconds")), fn(r.get("env_steps_per_s")),
             fn(r.get("speedup")), fn(r.get("render_ms_per_step")), fn(r.get("policy_ms_per_step")),
             fn(r.get("sim_ms_per_step"))] for r in d.get("rows", [])]
    L += [table(["policy", "rendering", "runs", "cell s", "env steps/s", "speed-up", "render ms", "policy ms",
                 "sim ms"], rows), ""]
    bounds = [[b.get("policy"), b.get("batch"), fn(b.get("policy_ms")), fn(b.get("policy_cores")),
               fn(b.get("render_ms")), fn(b.get("render_cores"))] for b in d.get("stage_bounds", [])]
    L += ["What bounds the cell: each stage alone at the cell's batch, and the cores it keeps busy (CPU time over "
          "wall time, render workers included). Both stages keep the machine's cores busy, so overlapping them "
          "cannot shorten the cell on this machine; only less work can.", "",
          table(["policy", "batch", "policy ms", "policy cores busy", "render ms", "render cores busy"], bounds), ""]
    return L


# --- training throughput, XLA flags -------------------------------------------------------------------------
def sec_train(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "train_throughput.json")
    if d is None:
        return None
    L = ["## Training throughput: JAX vs PyTorch", ""]
    L += source(["train_throughput.json"], COMMANDS["train_throughput"], d.get("machine"))
    extra = []
    if d.get("torch"):
        extra.append(f"PyTorch: {d['torch']}.")
    if d.get("wall_s") is not None:
        extra.append(f"Whole benchmark: {fn(d['wall_s'])} s.")
    if d.get("quiet") is not None:
        extra.append(f"Quiet machine: {fn(bool(d['quiet']))}.")
    L += ["", " ".join(extra + ["One full BC step (both encoders, policy head, augmentation, Adam); % of peak = "
                                "achieved GFLOP/s over the matmul peak measured in the same process."]), ""]
    params = {(r["config"], r["batch"]): r.get("params") for r in d.get("rows", [])}
    cfgs = [[c.get("name"), c.get("width"), "-".join(str(s) for s in c.get("stage_sizes", [])), c.get("head"),
             c.get("size"), c.get("batch"), fn(params.get((c.get("name"), c.get("batch"))))]
            for c in d.get("configs", [])]
    L += ["### Configurations", "", table(["config", "width", "stages", "head", "px", "batch", "parameters"], cfgs), ""]
    rows = [[r.get("config"), r.get("batch"), r.get("impl"), fn(r.get("step_ms")), fn(r.get("samples_per_s")),
             fn(r.get("gflops")), fn(r.get("pct_of_peak")), fn(r.get("compile_s"))] for r in d.get("rows", [])]
    L += ["### Step time per implementation", "",
          table(["config", "batch", "implementation", "step ms", "samples/s", "GFLOP/s", "% of peak", "compile s"],
                rows), ""]
    summ = [[s.get("config"), s.get("batch"), fn(s.get("xla_gflop")), fn(s.get("analytic_gflop")), s.get("jax_best"),
             fn(s.get("jax_best_pct_peak")), s.get("torch_best"), fn(s.get("torch_best_pct_peak")),
             fn(s.get("jax_over_torch_time")), fn(s.get("ynn_off_speedup"))] for s in d.get("summary", [])]
    L += ["### Summary", "", "JAX / PyTorch time: best JAX step over best PyTorch step (above one: JAX slower).", "",
          table(["config", "batch", "XLA GFLOP/step", "analytic GFLOP/step", "best JAX", "% of peak", "best PyTorch",
                 "% of peak", "JAX / PyTorch time", "speed-up without YNNPACK"], summ), ""]
    t = d.get("targets")
    if t:
        L += [f"Targets at {t.get('config')}, batch {t.get('batch')}: JAX {fn(t.get('jax_best_pct_peak'))} % of peak "
              f"(met: {fn(bool(t.get('pct_peak_met')))}); JAX / PyTorch time {fn(t.get('jax_over_torch_time'))} "
              f"(no slower than PyTorch: {fn(bool(t.get('no_slower_than_torch_met')))}).", ""]
    peak = d.get("matmul_peak") or {}
    if peak:
        L += ["Matmul peak per process:", "",
              table(["setting", "n", "ms", "GFLOP/s"],
                    [[k, v.get("n"), fn(v.get("ms")), fn(v.get("gflops"))] for k, v in sorted(peak.items())]), ""]
    mjx = d.get("mjx") or {}
    if mjx:
        rows = [[k, v.get("batch"), fn(v.get("step_ms")), fn(v.get("control_steps_per_s")), fn(v.get("first_call_s"))]
                for k, v in sorted(mjx.items()) if isinstance(v, dict)]
        L += ["MJX env step under each flag setting (speed-up without YNNPACK "
              f"{fn(mjx.get('ynn_off_speedup'))}):", "",
              table(["setting", "batch", "step ms", "control steps/s", "first call s"], rows), ""]
    L += _train_profile(d.get("profile") or {})
    return L


def _train_profile(p: dict) -> list[str]:
    sets = [k for k in sorted(p) if isinstance(p[k], dict) and "convolutions" in p[k]]
    if not sets:
        return []
    first = p[sets[0]]
    L = [f"### Profile: {first.get('config')} width, batch {first.get('batch')}", "",
         "Each distinct convolution timed alone (forward; input + weight gradients), in ms.", ""]
    layers = [c["layer"] for c in first["convolutions"]]
    by = {s: {c["layer"]: c for c in p[s]["convolutions"]} for s in sets}
    head = ["layer", "count"] + [f"{s} {w}" for s in sets for w in ("fwd", "bwd")]
    rows = [[lay, by[sets[0]][lay].get("count")] + [fn(by[s].get(lay, {}).get(w)) for s in sets
                                                     for w in ("fwd_ms", "bwd_ms")] for lay in layers]
    L += [table(head, rows), ""]
    parts = sorted({k for s in sets for k in (p[s].get("estimate_ms") or {})})
    if parts:
        L += ["Estimated step time by part (ms):", "",
              table(["part"] + sets, [[k] + [fn((p[s].get("estimate_ms") or {}).get(k)) for s in sets]
                                      for k in parts]), ""]
    one = p.get("one_core")
    tor = p.get("torch_one_thread")
    lines = []
    if one:
        lines.append(f"one core ({one.get('setting')}): step {fn(one.get('step_ms'))} ms, two-core speed-up "
                     f"{fn(one.get('two_core_speedup'))}, matmul two-core speed-up "
                     f"{fn(one.get('matmul_two_core_speedup'))}")
    if tor:
        lines.append(f"PyTorch one thread ({tor.get('impl')}): step {fn(tor.get('step_ms'))} ms, two-thread speed-up "
                     f"{fn(tor.get('two_thread_speedup'))}")
    if lines:
        L += ["; ".join(lines) + ".", ""]
    return L


def sec_xla(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "xla_flag_ab.json")
    if d is None:
        return None
    L = ["## XLA flag A/B: YNNPACK on and off", ""]
    L += source(["xla_flag_ab.json"], COMMANDS["xla_flag_ab"], d.get("machine"))
    args = d.get("args") or {}
    L += ["", "Recorded arguments: " + ", ".join(f"{k} {fn(v)}" for k, v in sorted(args.items())) + ". Settings: "
          + "; ".join(f"{k} `{v}`" for k, v in sorted((d.get("flag_settings") or {}).items()))
          + (f". Quiet machine: {fn(bool(d['quiet']))}." if d.get("quiet") is not None else "."), ""]
    ver = d.get("verdict") or []
    if ver:
        L += ["Median over rounds, ms:", "",
              table(["part", "YNNPACK on", "YNNPACK off", "speed-up without YNNPACK"],
                    [[v.get("part"), fn(v.get("ynn_on")), fn(v.get("ynn_off")), fn(v.get("speedup_without_ynn"))]
                     for v in ver]), ""]
    rows = [[r.get("round"), r.get("setting"), fn(r.get("mjx_step_ms")), fn(r.get("train_step_ms")),
             fn(r.get("act_ms")),
             fn(r.get("mjx_first_call_s")), fn(r.get("train_compile_s")), fn(r.get("load_avg_end"))]
            for r in d.get("rows", [])]
    L += ["Every process, in the order run:", "",
          table(["round", "setting", "MJX step ms", "train step ms", "policy act ms", "MJX first call s",
                 "train compile s", "load at end"], rows), ""]
    return L


# --- simulation, rendering, collection, rollouts, loader, expert, PyBullet ---------------------------------
def sec_sim(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "sim_throughput.json")
    if d is None:
        return None
    L = ["### Simulation", ""]
    L += source(["sim_throughput.json"], COMMANDS["sim_throughput"], d.get("machine"))
    L += ["", f"Control step = controller + {d.get('substeps')} physics substeps"
          + (f"; XLA_FLAGS `{d['xla_flags']}`" if d.get("xla_flags") else "") + ".", ""]
    rows = [[r.get("backend"), r.get("batch"), fn(r.get("mjx_chunk")), fn(r.get("step_ms")),
             fn(r.get("control_steps_per_s")), fn(r.get("physics_steps_per_s")), fn(r.get("first_call_s"))]
            for r in d.get("rows", [])]
    L += [table(["backend", "batch", "MJX chunk", "step ms", "control steps/s", "physics steps/s", "first call s"],
                rows), ""]
    prof, summ = d.get("profile_c") or {}, d.get("summary") or {}
    if prof or summ:
        kv = [[f"profile: {k}", fn(v)] for k, v in prof.items()] + [[f"summary: {k}", fn(v)] for k, v in summ.items()]
        L += [table(["quantity", "value"], kv), ""]
    return L


def sec_render(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "render_throughput.json")
    if d is None:
        return None
    L = ["### Rendering", ""]
    L += source(["render_throughput.json"], COMMANDS["render_throughput"], d.get("machine"))
    sc = d.get("scene") or {}
    L += ["", "RGB frames/s, median (and best) over rounds" +
          (f"; scene: {sc.get('ngeom')} geoms, {fn(sc.get('mesh_faces'))} mesh faces" if sc else "") + ".", ""]
    rows = [[r.get("size"), r.get("what"), r.get("batch"), r.get("frames"), fn(r.get("frames_per_s")),
             fn(r.get("best_frames_per_s")), r.get("rounds")] for r in d.get("rows", [])]
    L += [table(["px", "what", "batch", "frames", "frames/s", "best frames/s", "rounds"], rows), ""]
    summ = d.get("summary") or {}
    sizes = [k for k in summ if k.isdigit()]
    if sizes:
        keys = list(dict.fromkeys(k for s in sizes for k in summ[s]))
        L += ["Speed-ups per size:", "",
              table(["px"] + keys, [[s] + [fn(summ[s].get(k)) for k in keys] for s in sizes]), ""]
    for k, v in summ.items():
        if not k.isdigit() and isinstance(v, dict):
            L += [f"Target `{k}`: " + ", ".join(f"{kk} {fn(vv)}" for kk, vv in v.items()) + ".", ""]
    return L


def sec_collect(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "collect_throughput.json")
    if d is None:
        return None
    L = ["### Collection", ""]
    L += source(["collect_throughput.json"], COMMANDS["collect_throughput"], d.get("machine"))
    a = d.get("args") or {}
    L += ["", "Recorded arguments: " + ", ".join(f"{k} {fn(v) if not isinstance(v, str) else v}"
                                                  for k, v in sorted(a.items())) + ".", ""]

    def pct(x):
        return "-" if x is None else f"{100 * float(x):.4f} %"
    rows = [[r.get("stage"), r.get("episodes"), fn(r.get("seconds")), fn(r.get("episodes_per_s")),
             fn(r.get("frames_per_s")), fx(r.get("success_rate")),
             fn(r.get("MB")), pct(r.get("differing_pixels")), pct(r.get("off_by_more_than_1"))]
            for r in d.get("rows", [])]
    L += [table(["stage", "episodes", "seconds", "episodes/s", "frames/s", "success", "MB", "pixels differing",
                 "off by more than one level"], rows), ""]
    return L


def sec_rollout(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "rollout_throughput.json")
    if d is None:
        return None
    L = ["### Rollouts with rendering", ""]
    L += source(["rollout_throughput.json"], COMMANDS["rollout_throughput"], d.get("machine"))
    L += ["", "Hand + one external view rendered every step; ms per control step by part.", ""]
    rows = [[r.get("policy"), r.get("batch"), r.get("size"), fn(r.get("episodes_per_s")), fn(r.get("env_steps_per_s")),
             fn(r.get("frames_per_s")), fn(r.get("sim_ms_per_step")), fn(r.get("render_ms_per_step")),
             fn(r.get("policy_ms_per_step")), fn(r.get("expert_ms_per_step")), fn(r.get("record_ms_per_step")),
             fn(r.get("compile_s"))] for r in d.get("rows", [])]
    L += [table(["policy", "batch", "px", "episodes/s", "env steps/s", "frames/s", "sim", "render", "policy", "expert",
                 "record", "compile s"], rows), ""]
    return L


def sec_loader(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "loader_throughput.json")
    if d is None:
        return None
    L = ["### Data loader", ""]
    L += source(["loader_throughput.json"], COMMANDS["loader_throughput"], d.get("machine"))
    ds, asm = d.get("dataset") or {}, d.get("assumption") or {}
    text = []
    if ds:
        text.append(f"Dataset: {fn(ds.get('episodes'))} episodes, {fn(ds.get('samples'))} samples, "
                    f"{fn((ds.get('bytes_on_disk') or 0) / 1e6)} MB on disk")
    if asm:
        text.append(f"assumed consumer {fn(asm.get('consumer_samples_per_s'))} samples/s, target "
                    f"{fn(asm.get('target_samples_per_s'))} samples/s ({fn(asm.get('target_factor'))}x)")
    if d.get("pass") is not None:
        text.append(f"default loader meets the target: {fn(bool(d['pass']))}")
    L += ["", "; ".join(text) + ". Modes as the file holds them; x consumer = samples/s over the assumed consumer.", ""]
    rows = [[r.get("mode"), fn(bool(r.get("cached"))), r.get("prefetch"), fn(r.get("fill_s")),
             fn(r.get("median_batch_ms")), fn(r.get("samples_per_s")), fn(r.get("frames_per_s")),
             fn(r.get("x_consumer"))] for r in d.get("rows", [])]
    L += [table(["mode", "RAM cache", "prefetch", "fill s", "median batch ms", "samples/s", "frames/s",
                 "x consumer"], rows), ""]
    return L


def sec_expert(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "expert_robustness.json")
    if d is None:
        return None
    L = ["## Expert robustness", ""]
    L += source(["expert_robustness.json"], COMMANDS["expert_robustness"], d.get("machine"))
    rows = d.get("rows", [])
    cases = list(dict.fromkeys(r["case"] for r in rows))
    seeds = sorted({r["seed"] for r in rows})
    by = {(r["case"], r["seed"]): r for r in rows}
    n = sorted({r.get("configs") for r in rows if r.get("configs") is not None})
    L += ["", f"Scripted expert's success over {_cams_text(n)} object configurations per seed, episodes of "
          f"{d.get('episode_length')} control steps.", ""]
    L += [table(["case"] + [f"seed {s}" for s in seeds],
                [[c] + [fx(by[(c, s)].get("success"), 3) if (c, s) in by else "-" for s in seeds] for c in cases]), ""]
    return L


def sec_view_controls(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "view_controls.json")
    if d is None:
        return None
    rows = d.get("rows", [])
    labels = [c for c in ("external shuffled", "hand shuffled", "external blank") if any(c in r for r in rows)]
    L = ["## What each policy looks at: view controls and single-camera policies", ""]
    L += source(["view_controls.json"], f"uv run python benchmarks/view_controls.py {' '.join(d.get('argv', []))}".strip(),
                (d.get("provenance") or {}).get("machine"))
    L += ["", f"Closed-loop success on {d.get('episodes')} of each run's evaluation configurations, beside the same "
          "episodes with one camera's images taken from another episode of the batch at the same step (shuffled) or "
          "black (blank); a control runs only where the policy reads that camera. The runs are "
          "`mjxv train-baseline` runs, their commands in `benchmarks/view_controls.py`.", ""]
    L += [table(["run", "policy", "seed", "camera", "closed loop", *labels],
                [[r["run"], r["policy"], r["seed"], r["camera"] + (" (its own)" if r.get("own camera") else ""),
                  fx(r["closed_loop"]), *[fx(r.get(c)) for c in labels]] for r in rows]), ""]
    return L


def sec_hand_view(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "hand_view.json")
    if d is None:
        return None
    L = ["## What the hand camera sees of the task, per lens", ""]
    L += source(["hand_view.json"], f"uv run python benchmarks/hand_view.py {' '.join(d.get('argv', []))}".strip(),
                (d.get("provenance") or {}).get("machine"))
    L += ["", f"Share of {d.get('episodes')} expert episodes (object seed {d.get('seed')}) whose cube / target centre "
          f"is inside the hand camera's image at the start pose, and over every step (`sim.tasks`: wide_hand is 75 "
          f"deg, narrow_hand 15).", ""]
    L += [table(["hand fovy (deg)", "cube at start", "target at start", "cube, steps in view", "target, steps in view"],
                [[fn(r["fovy"]), fx(r["cube_at_start"]), fx(r["target_at_start"]), fx(r["cube_steps_in_view"]),
                  fx(r["target_steps_in_view"])] for r in d.get("rows", [])]), ""]
    return L


def sec_pybullet(results: pathlib.Path) -> list[str] | None:
    d = _load(results, "pybullet_reference.json")
    if d is None:
        return None
    L = ["## PyBullet reference", ""]
    L += source(["pybullet_reference.json"], COMMANDS["pybullet_reference"], d.get("machine"))
    cfg = d.get("pybullet_config") or {}
    L += ["", "The same scene, controller and expert in PyBullet, one client per environment"
          + ("; config: " + ", ".join(f"{k} {v}" for k, v in cfg.items() if v is not None) if cfg else "")
          + (f"; whole benchmark {fn(d['wall_s'])} s" if d.get("wall_s") is not None else "") + ".", ""]
    rates = ("physics_steps_per_s", "control_steps_per_s", "frames_per_s", "episodes_per_s")
    rows = []
    for r in d.get("rows", []):
        setting = []
        if r.get("batch") is not None:
            setting.append(f"batch {r['batch']}")
        if r.get("width") is not None:
            setting.append(f"{r['width']}x{r.get('height')}")
        if r.get("camera"):
            setting.append(r["camera"])
        if r.get("episodes") is not None:
            setting.append(f"{r['episodes']} episodes, {r.get('views')} views, success {r.get('success')}")
        rows.append([r.get("section"), r.get("what"), ", ".join(setting)] + [fn(r.get(k)) for k in rates])
    L += [table(["section", "what", "setting", "physics steps/s", "control steps/s", "frames/s", "episodes/s"], rows),
          ""]
    return L


def sec_other(results: pathlib.Path) -> list[str] | None:
    """Any top-level JSON no section above knows, rendered generically, so a new result is never left out."""
    known = {*COMMANDS, *SAMPLED_FILES, ABLATIONS}  # files with a section of their own
    names = sorted(p.stem for p in results.glob("*.json") if p.stem not in known)
    if not names:
        return None
    L = ["## Other result files", "", "Files no section above knows yet, rendered as they are.", ""]
    for name in names:
        d = _load(results, f"{name}.json")
        script = ROOT / "benchmarks" / f"{name}.py"
        cmd = f"uv run python benchmarks/{name}.py" if script.is_file() else "not known"
        L += [f"### {name}", ""] + source([f"{name}.json"], cmd, d.get("machine") if isinstance(d, dict) else None)
        if not isinstance(d, dict):
            L += [""]
            continue
        scalars = {k: v for k, v in d.items() if k != "machine" and not isinstance(v, (dict, list))}
        if scalars:
            L += ["", "; ".join(f"{k} {v if isinstance(v, str) else fn(v)}" for k, v in scalars.items()) + "."]
        for k, v in d.items():
            if not (isinstance(v, list) and v and all(isinstance(r, dict) for r in v)):
                continue
            if len(v) > OTHER_ROWS:
                L += ["", f"`{k}`: {len(v)} rows, in the file."]
                continue
            cols = [c for c in dict.fromkeys(c for r in v for c in r) if
                    all(not isinstance(r.get(c), (dict, list)) for r in v)]
            L += ["", f"`{k}`:", "", table(cols, [[r.get(c) if isinstance(r.get(c), str) else fn(r.get(c))
                                                for c in cols] for r in v])]
        L += [""]
    return L


# --- the document ---------------------------------------------------------------------------------------------
PAGES = {  # docs/results/<page>.md: (its title, what it holds, the section makers on it)
    "quick-study": ("The quick study (README's main job)", "the main job's numbers", ("sec_quick",)),
    "cpu-study": ("The cpu study (the paper's canonical protocol)", "Figure 2 at canonical cameras, per camera, "
                  "zero shot, episodes needed, wall time", ("sec_study",)),
    "baselines": ("Baselines, and DAgger vs BC", "BC and DAgger per arm and seed; accuracy on their own training "
                  "data", ("sec_baseline", "sec_baseline_narrow", "sec_gap")),
    "adaptation": ("Adaptation at one held-out camera", "episodes and wall time per arm, loss options",
                   ("sec_adaptation",)),
    "unseen-cameras": ("Adaptation at unseen cameras, and the MAML ablations", "README's headline table, every "
                       "arm per file, the ablations", ("sec_adaptation_sampled",)),
    "throughput": ("Throughput and cost", "meta-gradient cost, meta-training across processes, training against "
                   "PyTorch, XLA flags, simulation, rendering, collection, rollouts, loading",
                   ("sec_meta_grad", "sec_meta_processes", "sec_train", "sec_xla", "sec_rollout_cell", "throughput")),
    "expert-and-parity": ("The expert and PyBullet parity", "the scripted expert's robustness, the PyBullet "
                          "reference", ("sec_expert", "sec_pybullet")),
    "views": ("What each policy looks at, and the tasks", "view controls, single-camera policies, what the hand "
              "camera sees per task", ("sec_view_controls", "sec_hand_view")),
    "other": ("Other result files", "files no section above reads", ("sec_other",)),
}
PAGE_LINK = "../../benchmarks/results"  # the results folder relative to docs/results/


def _page_sections(results: pathlib.Path, makers: tuple[str, ...]) -> list[list[str]]:
    out = []
    for name in makers:
        if name == "throughput":
            tp = [s for s in (f(results) for f in (sec_sim, sec_render, sec_collect, sec_rollout, sec_loader)) if s]
            if tp:
                out.append(["## Simulation, rendering, collection, rollout and loader throughput", "",
                            "Each script writes its own file; the Regenerate line under each heading is its command.",
                            ""] + [line for s in tp for line in s])
        elif (sec := globals()[name](results)):
            out.append(sec)
    return out


def _contents(body: list[list[str]], prefix: str = "") -> list[str]:
    """A contents list of the sections' headings, with GitHub's anchors (repeated ones numbered x, x-1, ...)."""
    seen: dict[str, int] = {}
    out = []
    for s in body:
        for line in s:
            for level, mark in ((0, "## "), (1, "### ")):
                if line.startswith(mark):
                    a = slug(line[len(mark):])
                    k = seen.get(a, 0)
                    seen[a] = k + 1
                    out.append(f"{'  ' * level}- [{line[len(mark):]}]({prefix}#{a if k == 0 else f'{a}-{k}'})")
    return out


def pages(results_dir=RESULTS) -> dict[str, str]:
    """The documents the result files give: {"results.md": the index, "results/<page>.md": one page per study or
    kind of measurement}, each generated whole."""
    results = pathlib.Path(results_dir)
    gen = (f"Generated by `benchmarks/results_doc.py` from the files in `{SHOWN}/`: do not edit by hand. After "
           f"changing a result file run `{SCRIPT_CMD}`; CI runs it with `--check`.")
    out: dict[str, str] = {}
    index = ["# Results", "", gen, "", "Every number on these pages is read from the file its section names; numbers "
             "quoted elsewhere (README, issue notes) that no file holds are not here.", "", "## Pages", ""]
    where: dict[str, str] = {}
    for page, (title, what, makers) in PAGES.items():
        body = _page_sections(results, makers)
        if not body:
            continue
        for s in body:
            where.update({line[3:]: page for line in s if line.startswith("## ")})
        text = [f"# {title}", "", gen, "", "[All results](../results.md)", "", "## Contents", "", *_contents(body), ""]
        for s in body:
            text += [line.replace(f"]({LINK}/", f"]({PAGE_LINK}/") for line in s]
        out[f"results/{page}.md"] = "\n".join(wrap(text)).rstrip("\n") + "\n"
        index.append(f"- [{title}](results/{page}.md): {what}")
    figs = sorted(p.relative_to(results).as_posix() for p in results.rglob("*.png"))
    if figs:
        index += ["", "Figures:", ""]
        for f in figs:
            label, section = FIGURES.get(f, ("", ""))
            page = where.get(section)
            index.append(f"- [{label or f}]({LINK}/{f})"
                         + (f", in [{section}](results/{page}.md#{slug(section)})" if page else ""))
    out["results.md"] = "\n".join(wrap(index)).rstrip("\n") + "\n"
    return out


def render(results_dir=RESULTS) -> str:
    """Every page's sections in one text (what the tests search; the committed documents are `pages`)."""
    results = pathlib.Path(results_dir)
    lines = []
    for _, _, makers in PAGES.values():
        for s in _page_sections(results, makers):
            lines += s
    return "\n".join(wrap(lines)).rstrip("\n") + "\n"


# --- README's block, the command line -----------------------------------------------------------------------
def readme_split(text: str, begin: str = BEGIN, end: str = END) -> tuple[str, str, str] | None:
    """(before and the begin line, the block, the end line and after), or None when README has no markers."""
    lines = text.splitlines(keepends=True)
    idx = {m: [i for i, x in enumerate(lines) if x.strip() == m] for m in (begin, end)}
    if not idx[begin] and not idx[end]:
        return None
    if len(idx[begin]) != 1 or len(idx[end]) != 1 or idx[begin][0] > idx[end][0]:
        raise SystemExit(f"README: need exactly one {begin} line before one {end} line")
    b, e = idx[begin][0], idx[end][0]
    return "".join(lines[:b + 1]), "".join(lines[b + 1:e]), "".join(lines[e:])


def fill_quick(readme: str, results_dir=RESULTS) -> str:
    """README with its quick-table and sampled-table blocks (where marked) made from the result files."""
    for begin, end, block in ((QUICK_BEGIN, QUICK_END, quick_block), (SAMPLED_BEGIN, SAMPLED_END, sampled_block),
                              (ABLATION_BEGIN, ABLATION_END, ablation_block)):
        parts = readme_split(readme, begin, end)
        readme = parts[0] + block(results_dir) + parts[2] if parts else readme
    return readme


def _diff(old: str, new: str, name: str) -> str:
    return "".join(difflib.unified_diff(old.splitlines(keepends=True), new.splitlines(keepends=True),
                                        f"{name} (committed)", f"{name} (from the result files)"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 with a diff if a doc is stale")
    ap.add_argument("--results", type=pathlib.Path, default=RESULTS)
    ap.add_argument("--out", type=pathlib.Path, default=DOC, help="the index page; the pages go into results/ "
                                                                   "beside it")
    ap.add_argument("--readme", type=pathlib.Path, default=README)
    ap.add_argument("--publish", type=pathlib.Path, default=None, metavar="RUN",
                    help=f"first copy a finished `mjxv reproduce --preset unseen` run folder's result files into "
                         f"{SHOWN}/{PUBLISHED}/ (README's headline table is then made from them)")
    ap.add_argument("--as", dest="name", default=PUBLISHED, choices=(PUBLISHED, QUICK),
                    help=f"with --publish: the folder it goes to, {PUBLISHED} (the headline study) or {QUICK} (the "
                         f"main job, `mjxv reproduce --preset quick`) (default: {PUBLISHED})")
    args = ap.parse_args(argv)
    if args.publish is not None:
        if args.check:
            ap.error("--publish writes files; --check writes nothing: give one of them")
        try:
            print(f"published {args.publish} -> {publish(args.publish, args.results, args.name)}")
        except (OSError, ValueError) as e:
            ap.error(str(e))
    docs = {args.out.parent / name if name != "results.md" else args.out: text
            for name, text in pages(args.results).items()}
    extra = sorted(set((args.out.parent / "results").glob("*.md")) - set(docs))  # a page no section fills any more
    readme = args.readme.read_text() if args.readme.is_file() else None
    new_readme = None
    if readme is not None:  # each marked block filled; the cpu study's only where README still marks it
        parts = readme_split(readme)
        new_readme = fill_quick(parts[0] + readme_block(args.results) + parts[2] if parts else readme, args.results)
    if args.check:
        stale = [(path, f"{path}: no section makes this page any more\n") for path in extra]
        for path, doc in docs.items():
            old = path.read_text() if path.is_file() else ""
            if old != doc:
                stale.append((path, _diff(old, doc, str(path))))
        if new_readme is not None and new_readme != readme:
            stale.append((args.readme, _diff(readme, new_readme, f"{args.readme} results blocks")))
        for path, diff in stale:
            sys.stdout.write(diff)
            print(f"{path} differs from the result files: run `{SCRIPT_CMD}`", file=sys.stderr)
        return 1 if stale else 0
    for path, doc in docs.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.is_file() or path.read_text() != doc:
            path.write_text(doc)
            print(f"wrote {path}")
    for path in extra:
        path.unlink()
        print(f"removed {path}: no section makes it any more")
    if new_readme is not None and new_readme != readme:
        args.readme.write_text(new_readme)
        print(f"updated the results block of {args.readme}")
    elif readme is None:
        print(f"{args.readme} not found; only {args.out} written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
