"""sysinfo.provenance (the commit and machine a result came from) and sysinfo.repo_relative (how a result file
names a path): stdlib only, no JAX."""

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

from mjx_visuomotor import sysinfo

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        res = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def test_provenance_names_this_checkouts_commit_and_the_machine():
    head = _git("rev-parse", "HEAD")
    if head is None:
        pytest.skip("not a git checkout (or no git): provenance's commit is None here")
    p = sysinfo.provenance()
    assert set(p) == {"commit", "dirty", "machine"}
    assert re.fullmatch(r"[0-9a-f]{40}", p["commit"]) and p["commit"] == head
    status = _git("status", "--porcelain", "--untracked-files=no")
    assert p["dirty"] is (bool(status) if status is not None else None)
    assert p["machine"]["xla_flags"] == os.environ.get("XLA_FLAGS", "") and p["machine"]["cores"] == os.cpu_count()
    json.dumps(p)  # it goes into result files as is


CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC
stepping\t: 1
flags\t\t: fpu sse sse2 avx2 sse4_2 fma avx f16c bmi2

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
flags\t\t: fpu sse sse2 avx2 sse4_2 fma avx f16c bmi2 avx512f
"""


def test_cpu_id_names_the_family_model_and_the_vector_isa_beyond_the_model_name():
    ident = sysinfo.cpu_id(CPUINFO)  # the first processor describes the machine
    assert ident == {"vendor": "AuthenticAMD", "family": 25, "model": 1, "stepping": 1,
                     "isa": ["sse4_2", "avx", "avx2", "fma", "f16c"]}
    assert sysinfo.vector_width(ident["isa"]) == "AVX2" and sysinfo.vector_width(["avx512f", "avx2"]) == "AVX-512"
    assert sysinfo.cpu_label({"cpu": "AMD EPYC", "cpu_id": ident}) == "AMD EPYC (family 25 model 1, AVX2)"
    assert sysinfo.cpu_label({"cpu": "AMD EPYC"}) == "AMD EPYC"  # a file from before the ID was recorded
    zen5 = {**ident, "family": 26, "model": 2, "isa": ident["isa"] + ["avx512f"]}
    assert sysinfo.same_cpu(ident, dict(ident, stepping=2)) is True  # a stepping does not change XLA's kernels
    assert sysinfo.same_cpu(ident, zen5) is False and sysinfo.same_cpu(ident, dict(ident, isa=zen5["isa"])) is False
    assert sysinfo.same_cpu(ident, None) is None
    # no /proc/cpuinfo (macOS) or a garbled one: unknowns, never an exception
    assert sysinfo.cpu_id("")["family"] is None and sysinfo.cpu_id("cpu family : x\n")["family"] is None
    machine = sysinfo.machine_info()
    assert machine["cpu_id"] == sysinfo.cpu_id() and json.dumps(machine)


def test_provenance_without_git_is_none_and_does_not_raise(monkeypatch):
    monkeypatch.setenv("PATH", "")  # no git to run
    p = sysinfo.provenance()
    assert p["commit"] is None and p["dirty"] is None and "cpu" in p["machine"]


def test_provenance_outside_a_checkout_is_none(monkeypatch, tmp_path):
    (tmp_path / "pyproject.toml").write_text("")  # a package copy with a pyproject.toml but no git repository
    monkeypatch.setattr(sysinfo, "repo_root", lambda: tmp_path)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))  # git must not find a repository above
    assert sysinfo.provenance()["commit"] is None
    monkeypatch.setattr(sysinfo, "repo_root", lambda: None)  # an installed copy: no repository at all
    assert sysinfo.provenance()["commit"] is None


def test_provenance_imports_no_jax():
    code = "import sys; from mjx_visuomotor import sysinfo; sysinfo.provenance(); print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr


def test_repo_root_is_the_folder_with_pyproject():
    assert sysinfo.repo_root() == ROOT and (ROOT / "pyproject.toml").is_file()


def test_repo_relative_inside_the_repository(monkeypatch, tmp_path):
    for cwd in (ROOT, ROOT / "tests", tmp_path):  # wherever the process runs
        monkeypatch.chdir(cwd)
        assert sysinfo.repo_relative(ROOT / "runs" / "cpu") == "runs/cpu"
        assert sysinfo.repo_relative(str(ROOT / "benchmarks" / "results" / "x.json")) == "benchmarks/results/x.json"
        assert sysinfo.repo_relative(ROOT) == "."
    monkeypatch.chdir(ROOT / "tests")
    assert sysinfo.repo_relative("../runs/cpu") == "runs/cpu"  # a relative path is the current directory's
    assert sysinfo.repo_relative("data") == "tests/data"


def test_repo_relative_never_writes_an_absolute_path(monkeypatch, tmp_path):
    outside = tmp_path / "x" / "y"
    assert outside.is_absolute() and not outside.is_relative_to(ROOT)
    monkeypatch.chdir(ROOT)
    got = sysinfo.repo_relative(outside)
    assert not os.path.isabs(got) and got == f"{sysinfo.OUTSIDE}/y"
    assert tmp_path.name not in got  # no folder of this machine leaks through
    monkeypatch.chdir(tmp_path)  # inside the current directory: relative to it
    assert sysinfo.repo_relative(outside) == "x/y" and sysinfo.repo_relative("x/y") == "x/y"


def test_repo_relative_sees_through_a_symlink(tmp_path, monkeypatch):
    link = tmp_path / "checkout"
    try:
        link.symlink_to(ROOT, target_is_directory=True)
    except OSError as e:
        pytest.skip(f"no symlinks here: {e}")
    monkeypatch.chdir(tmp_path.parent)
    assert sysinfo.repo_relative(link / "runs" / "cpu") == "runs/cpu"


def test_benchmark_results_carry_provenance_and_repo_relative_paths(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import _common

    monkeypatch.chdir(ROOT)
    out = _common.write_json("x", {"run": ROOT / "runs" / "cpu", "n": 1}, tmp_path / "x.json")
    d = json.loads(out.read_text())
    assert d["run"] == "runs/cpu" and d["n"] == 1 and {"commit", "dirty", "machine"} == set(d["provenance"])
    assert _common.write_result("x", {"provenance": "given"}, tmp_path / "y.json") == tmp_path / "y.png"
    assert json.loads((tmp_path / "y.json").read_text()) == {"provenance": "given"}  # a payload's own key stays
    argv = ["--meta", str(ROOT / "runs" / "m"), f"--out={tmp_path / 'o.json'}", "runs/rel", "--seeds", "3"]
    assert _common.command_line(argv) == ["--meta", "runs/m", f"--out={sysinfo.OUTSIDE}/o.json", "runs/rel",
                                          "--seeds", "3"]
