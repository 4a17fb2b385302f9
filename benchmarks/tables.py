"""The one table helper of the result docs: number formats, markdown tables, the Source / Regenerate / Machine
lines, and reading a result file. Each benchmark formats its own file's section with these (`doc_section` beside
the code that writes the file); `results_doc.py` only lists the sections. Stdlib only."""

from __future__ import annotations

import csv
import functools
import json
import pathlib
import textwrap

from mjx_visuomotor import sysinfo

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
SHOWN = "benchmarks/results"  # how source files are named in the output, wherever results_dir is
LINK = "../benchmarks/results"  # the same folder relative to docs/ (pages rewrite it to their own depth)
WIDTH = 120  # prose lines are wrapped to this; table rows, headings, figures and lists stay whole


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
    parts = [sysinfo.cpu_label(m)]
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
    """The machine in a few words (CPU, cores, memory), for captions."""
    if not m:
        return "machine not recorded"
    s = f"{sysinfo.cpu_label(m)}, {m.get('cores', '?')} cores"
    if m.get("memory_gib") is not None:
        s += f", {float(m['memory_gib']):.0f} GiB"
    return s


def source(files: list[str], command: str, machine: dict | None) -> list[str]:
    """The lines naming a section's files, the command that regenerates them, and the machine."""
    return ["- Source: " + ", ".join(f"`{SHOWN}/{f}`" for f in files) + ".", f"- Regenerate: `{command}`.",
            "- " + machine_line(machine)]


def opening(heading: str, files: list[str], command: str, machine: dict | None) -> list[str]:
    """A section's first lines: its heading ("## Title"), then the Source / Regenerate / Machine lines."""
    return [heading, "", *source(files, command, machine)]


def section(file: str):
    """Decorate a `doc_section(d, results)`: it is called with the JSON of results/`file`, and gives None (no
    section) when the file is absent."""
    def decorate(fn):
        @functools.wraps(fn)
        def doc_section(results) -> list[str] | None:
            d = read_result(results, file)
            return None if d is None else fn(d, pathlib.Path(results))
        return doc_section
    return decorate


def read_result(results: pathlib.Path, name: str):
    """A result file's JSON (None when it is absent)."""
    p = pathlib.Path(results) / name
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


def csv_rows(path: pathlib.Path) -> list[dict]:
    """A CSV result file's rows, numbers parsed ([] when it is absent)."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]


def run_name(run: str | None) -> str:
    """A run folder as a doc names it: its last path part."""
    return pathlib.PurePosixPath(run).name if run else "-"


def listed(values) -> str:
    return ", ".join(str(v) for v in values)


def wrap(lines: list[str]) -> list[str]:
    """Markdown lines with every long prose line wrapped at WIDTH (the same paragraph once rendered)."""
    out = []
    for text in lines:
        for line in text.split("\n"):
            item = line.startswith("- ")  # a list item: its continuation lines indented under it
            plain = line and (item or not line.startswith(("|", "#", "!", "-", "*", " ", "<", "```")))
            out += textwrap.wrap(line, WIDTH, subsequent_indent="  " if item else "", break_long_words=False,
                                 break_on_hyphens=False) if plain and len(line) > WIDTH else [line]
    return out
