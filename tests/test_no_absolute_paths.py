"""No committed file (other than the lock) holds an absolute path of a machine: a result, a doc or a test names
paths relative to the repository (`sysinfo.repo_relative`), so a clone anywhere reads the same.

"A path of a machine" is one under a top-level folder that holds a machine's own files: checkouts, home folders,
temp folders, mounts (PATTERN). Paths of the operating system's interfaces, the same on every machine
(/proc/cpuinfo, /dev/null, the shebang's /usr/bin/env), are not matched at all. A legitimate exception goes in
ALLOWED with its reason."""

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SKIP = {"uv.lock"}  # the lock names wheel URLs, not paths; it is written by uv
PATTERN = re.compile(
    r"(?:^|[^A-Za-z0-9_.~-])"  # not inside a relative path or a word ("runs/tmp/x", "~/home/x", "a-b/var/c")
    r"(/(?:work|workspace|root|tmp|home|Users|private|var|mnt|media|Volumes|opt|srv|scratch|nfs|content)/[^\s\"'`),]*"
    r"|[A-Za-z]:\\(?:Users|Documents and Settings)\\[^\s\"'`),]*)")
ALLOWED: dict[tuple[str, str], str] = {}
"""(file, matched path) -> why it may stay. Keep it tiny; an entry no file needs any more fails the test."""


def offending_lines(name: str, text: str) -> list[str]:
    """'file:line: path' for every absolute path of a machine in `text` that ALLOWED does not excuse."""
    return [f"{name}:{i}: {m.group(1)}" for i, line in enumerate(text.splitlines(), 1)
            for m in PATTERN.finditer(line) if (name, m.group(1)) not in ALLOWED]


def _tracked() -> list[str]:
    try:
        res = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        pytest.skip(f"git cannot list the tracked files here: {e}")
    if res.returncode != 0:
        pytest.skip(f"not a git checkout ({ROOT}): nothing to list the committed files with")
    return [n for n in res.stdout.decode().split("\0") if n]


def _text(path: pathlib.Path) -> str | None:
    """The file's text, or None for a binary file (a NUL byte or not UTF-8) or one this tree has deleted."""
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):  # deleted in the working tree, or a submodule
        return None
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def test_no_committed_file_holds_an_absolute_path_of_a_machine():
    bad, seen = [], set()
    for name in _tracked():
        if name in SKIP or (text := _text(ROOT / name)) is None:
            continue
        bad += offending_lines(name, text)
        seen |= {(name, m.group(1)) for m in PATTERN.finditer(text)}
    assert not bad, (f"{len(bad)} absolute path(s) of a machine in committed files (write them relative to the "
                     "repository: sysinfo.repo_relative):\n" + "\n".join(bad[:50]))
    stale = sorted(set(ALLOWED) - seen)
    assert not stale, f"ALLOWED entries no file needs any more: {stale}"


def test_the_pattern_finds_machine_paths_and_leaves_relative_and_system_ones():
    # The paths are assembled so that this file itself holds none.
    home, work, tmp = "/" + "home/alice/runs/cpu", "/" + "work/runs/meta-cpu", "/" + "tmp/pytest-0/run"
    text = "\n".join([f'"meta_run": "{work}",', f"--out={tmp} --meta {home}", "file://" + home,
                      "C:" + "\\Users\\alice\\runs\\cpu", "runs/tmp/x ./tmp/x ~/home/x benchmarks/var/y a-b/opt/c",
                      "#!/usr/bin/env bash", "open('/proc/meminfo') >/dev/null", "see /tmp on macOS"])
    assert offending_lines("f.txt", text) == [f"f.txt:1: {work}", f"f.txt:2: {tmp}", f"f.txt:2: {home}",
                                              f"f.txt:3: {home}", "f.txt:4: C:\\Users\\alice\\runs\\cpu"]

