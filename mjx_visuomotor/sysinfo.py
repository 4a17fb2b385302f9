"""Describe the machine a measurement ran on (benchmarks and reports name it next to every figure), and the
commit that made it (`provenance`); `repo_relative` is how a result file names a path (never an absolute one)."""

from __future__ import annotations

import importlib.metadata
import os
import pathlib
import platform
import subprocess

OUTSIDE = "<outside>"
"""The prefix `repo_relative` gives a path outside both the repository and the current directory."""


def cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


# The instruction-set extensions XLA's CPU compiler targets (it compiles for the host's features): two CPUs with
# one model name ("AMD EPYC") but different vector units get different kernels, so floats round differently.
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx_vnni", "avx512f", "avx512dq", "avx512cd", "avx512bw",
             "avx512vl", "avx512ifma", "avx512vbmi", "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile",
             "amx_bf16", "amx_int8")


def cpu_id(cpuinfo: str | None = None) -> dict:
    """Which CPU this is beyond its model name: {"vendor", "family", "model", "stepping" (None when unknown), "isa":
    the `ISA_FLAGS` it has, in that order}. A seed gives the same bytes only on one `cpu_kind`: the headline's
    baseline after round 0 scored 0.18 on the committed run's "AMD EPYC", 0.04 on a family 26 "AMD EPYC" (AVX-512),
    0.28 on that one with XLA limited to AVX2 (`--xla_cpu_max_isa=AVX2`), so no flag stands in for the machine."""
    if cpuinfo is None:
        try:
            cpuinfo = pathlib.Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            break  # the first processor's block describes them all
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())

    def number(key):
        try:
            return int(fields[key])
        except (KeyError, ValueError):
            return None

    have = set(fields.get("flags", "").split())
    return {"vendor": fields.get("vendor_id") or platform.machine() or None, "family": number("cpu family"),
            "model": number("model"), "stepping": number("stepping"), "isa": [f for f in ISA_FLAGS if f in have]}


def vector_width(isa) -> str:
    """The widest vector unit an `isa` list names: "AVX-512", "AVX2", "AVX", "SSE4.2" or "?"."""
    isa = set(isa or ())
    for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"), ("sse4_2", "SSE4.2")):
        if flag in isa:
            return name
    return "?"


def cpu_label(machine: dict | None) -> str:
    """A machine block's CPU in a few words: "AMD EPYC (family 26 model 2, AVX-512)"; the model name alone for a
    block from before `cpu_id` was recorded."""
    machine = machine or {}
    name = machine.get("cpu") or "?"
    ident = machine.get("cpu_id")
    if not isinstance(ident, dict):
        return name
    family, model = ident.get("family", "?"), ident.get("model", "?")
    return f"{name} (family {family} model {model}, {vector_width(ident.get('isa'))})"


def cpu_kind(ident: dict | None) -> tuple | None:
    """What of a `cpu_id` decides XLA's kernels (vendor, family, model, ISA; not the stepping): None when unknown (a
    file from before the ID was recorded)."""
    if not isinstance(ident, dict):
        return None
    return (ident.get("vendor"), ident.get("family"), ident.get("model"), tuple(ident.get("isa") or ()))


def same_cpu(a: dict | None, b: dict | None) -> bool | None:
    """Whether two `cpu_id`s name one `cpu_kind`: None when either is unknown."""
    ka, kb = cpu_kind(a), cpu_kind(b)
    return None if ka is None or kb is None else ka == kb


def memory_gib() -> float | None:
    try:
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def machine_info(packages=("mujoco", "mujoco-mjx", "jax", "flax", "pybullet")) -> dict:
    """CPU model and `cpu_id` (family, model, vector ISA), cores, memory, load average, Python and package versions,
    XLA_FLAGS (the ISA and the flags decide which kernels XLA picks, so which float rounding a run saw; no JAX
    backend is started)."""
    versions = {}
    for dist in packages:
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = None
    return {"cpu": cpu_model(), "cpu_id": cpu_id(), "cores": os.cpu_count(), "memory_gib": memory_gib(),
            "load_avg": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "python": platform.python_version(), "platform": platform.platform(), "versions": versions,
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


def repo_root() -> pathlib.Path | None:
    """The repository the package lives in: the folder above the package when it holds pyproject.toml (a
    checkout or an editable install), else None (an installed copy in site-packages)."""
    root = pathlib.Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").is_file() else None


def _git(root: pathlib.Path, *args: str) -> str | None:
    """`git args` in `root`: its stdout, or None on any failure (no git, not a checkout, a timeout)."""
    env = dict(os.environ, GIT_OPTIONAL_LOCKS="0")  # `git status` must not take the index lock of a tree in use
    try:
        res = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10, env=env)
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return res.stdout if res.returncode == 0 else None


def provenance() -> dict:
    """What made a result: {"commit": the repository's full SHA (None when the package is not in a git checkout
    of its own, or git is missing), "dirty": whether tracked files differ from that commit (untracked files do not
    count; None when unknown), "machine": `machine_info()` (XLA_FLAGS included)}. Never raises."""
    commit = dirty = None
    root = repo_root()
    out = _git(root, "rev-parse", "--show-toplevel", "HEAD") if root is not None else None
    lines = (out or "").split()
    # The checkout must be the package's own: a copy inside some other repository reports no commit.
    if len(lines) == 2 and _same(pathlib.Path(lines[0]), root) and len(lines[1]) == 40:
        commit = lines[1]
        status = _git(root, "status", "--porcelain", "--untracked-files=no")
        dirty = None if status is None else bool(status.strip())
    return {"commit": commit, "dirty": dirty, "machine": machine_info()}


def _same(a: pathlib.Path, b: pathlib.Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def repo_relative(path) -> str:
    """`path` as a result file writes it, never an absolute path of this machine (POSIX separators):
    - inside the repository (`repo_root()`): relative to its root, e.g. "runs/cpu" or "benchmarks/results/x.json";
    - else inside the current directory: relative to it;
    - else "<outside>/" and the path's final component only, e.g. "<outside>/meta-cpu" for a run folder elsewhere
      (a folder outside the repository names nothing on another machine; the name says which one it was).
    A relative `path` is taken relative to the current directory, as the process that got it would open it.
    Never raises."""
    try:
        given = pathlib.Path(os.path.abspath(os.fspath(path)))
        forms = [given]
        try:
            forms.append(given.resolve())  # symlinks (a checkout reached through a link, /tmp on macOS)
        except (OSError, RuntimeError):
            pass
        root = repo_root()
        bases = [b for b in (root, pathlib.Path.cwd()) if b is not None]
    except (OSError, TypeError, ValueError):
        return f"{OUTSIDE}/{pathlib.PurePath(str(path)).name}"
    for base in bases:
        for b in dict.fromkeys([base, *_resolved(base)]):
            for p in forms:
                if p == b or b in p.parents:
                    return p.relative_to(b).as_posix()
    return f"{OUTSIDE}/{given.name}"


def _resolved(base: pathlib.Path) -> list[pathlib.Path]:
    try:
        return [base.resolve()]
    except (OSError, RuntimeError):
        return []
