"""Run folders: the contract every command that writes one keeps (config, lock, resume, overwrite, metrics files).

    runs.prepare_folder(root, "train", cfg.to_dict(), resume=False, overwrite=False, subfolders=(root / "data",))

A run folder holds config.json = {section: the run's typed config as JSON, "machine": where it ran, "commit" and
"dirty": the code that made it}. Before any work: a process claims the folder with a lock (a second process on it
is refused, naming the holder); resume needs an equal config (the fields that differ are named; a step count passed as `extendable` may grow); a
non-empty folder otherwise needs overwrite (deleted first). Metrics go to JSON and CSV, each file written
atomically.
"""

from __future__ import annotations

import csv
import io
import json
import os
import pathlib
from collections.abc import Mapping

from mjx_visuomotor.data import atomic


class RunFolderError(ValueError):
    """The run folder cannot be used as asked (exists without resume, holds another config, is in use)."""


def config_diff(a: Mapping, b: Mapping, prefix: str = "") -> list[str]:
    """'field: a vs b' for every leaf where two config dicts differ. A field one side lacks and the other holds as
    None is no difference: an option added later, off by default, so older runs stay resumable."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out += config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb and not ((va is None and k not in b) or (vb is None and k not in a)):
            out.append(f"{prefix}{k}: {va!r} vs {vb!r}")
    return out


def check_empty(root: pathlib.Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse, before any work, a path that is not a folder, contradictory flags, or a non-empty folder without
    resume or overwrite (RunFolderError, in the words of the command line's flags)."""
    if root.exists() and not root.is_dir():
        raise RunFolderError(f"run folder {root} exists and is not a folder")
    if resume and overwrite:
        raise RunFolderError("--resume and --overwrite contradict each other: --resume continues the run in its "
                             "folder, --overwrite deletes it")
    if not resume and not overwrite and root.is_dir() and any(root.iterdir()):
        raise RunFolderError(f"run folder {root} exists and is not empty: pass --resume to continue it or "
                             f"--overwrite to start again")


def _leaf(d: Mapping, dotted: str):
    for k in dotted.split("."):
        d = d.get(k, "<missing>") if isinstance(d, Mapping) else "<missing>"
    return d


def prepare_folder(root: pathlib.Path, section: str, config: Mapping, *, resume: bool, overwrite: bool,
                   subfolders: tuple = (), extendable: tuple[str, ...] = ()) -> None:
    """Claim, check and (unless resuming) create the run folder with its config.json (see the module docstring).
    `extendable`: dotted config fields (a step count) that a resume may raise, never lower, when nothing else
    differs: the run continues to the new count and config.json records it. Raises RunFolderError before any
    work."""
    root = pathlib.Path(root)
    check_empty(root, resume=resume, overwrite=overwrite)
    hold_folder(root)
    want = json.loads(json.dumps(config))
    config_path = root / "config.json"
    if resume:
        if not config_path.is_file():
            raise RunFolderError(f"cannot resume {root}: it has no config.json (not a run folder, or never started)")
        try:
            have = json.loads(config_path.read_text())[section]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise RunFolderError(f"cannot resume {root}: unreadable config.json (no {section!r} config?): {e}") from None
        diff = config_diff(have, want)
        grown = [k for k in extendable if isinstance(_leaf(have, k), int) and isinstance(_leaf(want, k), int)
                 and _leaf(want, k) > _leaf(have, k)]
        rest = [d for d in diff if d.split(":")[0] not in grown]
        if grown and not rest:
            whole = json.loads(config_path.read_text())
            atomic.write_text(config_path, json.dumps({**whole, section: want, "extended": [
                *whole.get("extended", []), {k: [_leaf(have, k), _leaf(want, k)] for k in grown}]}, indent=2) + "\n")
            return
        shrunk = [k for k in extendable if isinstance(_leaf(want, k), int) and isinstance(_leaf(have, k), int)
                  and _leaf(want, k) < _leaf(have, k)]
        if shrunk:
            diff = [d + (" (a run can be extended, never shortened)" if d.split(":")[0] in shrunk else "")
                    for d in diff]
        if diff:
            raise RunFolderError(f"cannot resume {root}: its config differs from this one: {'; '.join(diff[:8])}"
                                 + (f" (+{len(diff) - 8} more)" if len(diff) > 8 else ""))
        return
    if root.is_dir() and any(root.iterdir()):
        import shutil

        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    for sub in subfolders:
        pathlib.Path(sub).mkdir(parents=True, exist_ok=True)
    from mjx_visuomotor import sysinfo

    made = sysinfo.provenance()  # the commit (and whether the tree was dirty) and the machine, XLA_FLAGS included
    atomic.write_text(config_path, json.dumps({section: want, "machine": made["machine"], "commit": made["commit"],
                                               "dirty": made["dirty"]}, indent=2) + "\n")


NOT_SECTIONS = ("machine", "commit", "dirty", "extended")  # config.json's keys that are not a command's config
_HELD: dict[str, int] = {}  # run folder -> fd of its lock, held by this process until it exits


def hold_folder(root: pathlib.Path) -> None:
    """Claim a run folder for this process: an exclusive flock on `.<name>.lock` beside it (it survives
    --overwrite), released only when the process ends, however it ends. A second process pointed at the same
    folder gets a RunFolderError naming the holder, instead of interleaved files."""
    import fcntl

    key = os.path.realpath(root)
    if key in _HELD:
        return
    pathlib.Path(root).parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(atomic.lock_path(root), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise RunFolderError(f"run folder {root} is in use by another process (pid {holder}); wait for it to "
                             f"finish or stop it, then --resume") from None
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    _HELD[key] = fd


def saved_config(root: pathlib.Path, section: str) -> dict:
    """The `section` config a run folder's config.json holds (ValueError naming the folder if it has none)."""
    path = pathlib.Path(root) / "config.json"
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{root}: no readable config.json ({e})") from None
    if not isinstance(saved, dict) or not isinstance(saved.get(section), dict):
        sections = sorted(k for k in saved if k not in NOT_SECTIONS) if isinstance(saved, dict) else []
        raise ValueError(f"{root}: its config.json holds {sections}, not {section!r}")
    return saved[section]


def write_rows(json_path: pathlib.Path, csv_path: pathlib.Path, rows: list[dict], fields: list[str]) -> None:
    """Metric rows as JSON (every key) and CSV (`fields`, None as empty), each written atomically."""
    atomic.write_text(json_path, json.dumps(rows, indent=2) + "\n")
    write_csv(csv_path, rows, fields)


def write_csv(path: pathlib.Path, rows: list[dict], fields: list[str]) -> None:
    """Rows as CSV (`fields` only, None or missing as empty), written atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for row in rows:
        w.writerow({k: "" if row.get(k) is None else row.get(k, "") for k in fields})
    atomic.write_text(path, buf.getvalue())


# What the package set before it turned YNNPACK off (runs from then did not record their XLA_FLAGS).
XLA_FLAGS_BEFORE_RECORDING = "--xla_cpu_use_fusion_emitters=false"


def rounding_notes(root: pathlib.Path, command: str, *, resume: bool = False) -> list[str]:
    """The notes a command prints before it continues (`resume`) or re-scores the run in `root` when this process
    would round floats otherwise than the run did: other XLA_FLAGS (`xla_flags_note`), another CPU (`cpu_note`)."""
    notes = (xla_flags_note(root, command, resume=resume), cpu_note(root, command, resume=resume))
    return [n for n in notes if n]


def cpu_note(root: pathlib.Path, command: str, *, resume: bool = False) -> str | None:
    """A note when the run in `root` was made on another kind of CPU than this one (None when the same, or when the
    run did not record its `sysinfo.cpu_id`): XLA compiles for the CPU it runs on, so the same seed can give other
    bytes there (measured: two "AMD EPYC" kinds) and closed loop amplifies that."""
    from mjx_visuomotor import sysinfo

    try:
        machine = json.loads((pathlib.Path(root) / "config.json").read_text()).get("machine") or {}
    except (OSError, ValueError, AttributeError):
        return None
    here = sysinfo.machine_info(packages=())
    if sysinfo.same_cpu(machine.get("cpu_id"), here["cpu_id"]) is not False:
        return None
    what = ("the work resumed now may round floats differently from the work already done, so the run may not end "
            "as an uninterrupted one would" if resume else
            "floats may round differently and some closed-loop episodes may differ from the figures training "
            "measured")
    return (f"note: {root} was made on {sysinfo.cpu_label(machine)}, this machine is {sysinfo.cpu_label(here)}: "
            f"XLA compiles for the CPU it runs on, so {what}")


def xla_flags_note(root: pathlib.Path, command: str, *, resume: bool = False) -> str | None:
    """A note when this process's XLA_FLAGS differ from those the run in `root` was made with (None when equal or
    unknown): other kernels round floats differently and closed loop amplifies that (a few episodes in 100 can
    flip), so evaluate would not reproduce training's figures and a resumed run would not end as an uninterrupted
    one."""
    try:
        machine = json.loads((pathlib.Path(root) / "config.json").read_text()).get("machine") or {}
    except (OSError, ValueError, AttributeError):
        return None
    then = machine.get("xla_flags", XLA_FLAGS_BEFORE_RECORDING)
    now = os.environ.get("XLA_FLAGS", "")
    if then.split() == now.split():
        return None
    guessed = "" if "xla_flags" in machine else " (the package default then)"
    what = ("the work resumed now will round floats differently from the work already done, so the run will not "
            "end as an uninterrupted one would" if resume else
            "floats round differently and a few closed-loop episodes may differ from the figures training measured")
    return (f"note: {root} was started with XLA_FLAGS={then!r}{guessed}, this process has {now!r}: {what}. To "
            f"{'continue' if resume else 'reproduce'} it under the same flags: MJXV_KEEP_XLA_FLAGS=1 "
            f"XLA_FLAGS='{then}' mjxv {command} ...{' --resume' if resume else ''}")
