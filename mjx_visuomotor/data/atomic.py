"""Atomic file output: write a temp file next to the target, fsync, rename over it, fsync the folder.

A reader, or a crash at any instant, sees the complete old file or the complete new one, never a half-written
one. Temp files are named ``.<name>.tmp-<16 hex>`` so that a writer holding `writer_lock(path)` can
recognise and delete those of dead writers. Used by datasets, the scene MJCF, figures and benchmark JSON.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import re
import secrets
from collections.abc import Callable, Iterator


def temp_prefix(path: str | os.PathLike) -> str:
    return f".{os.path.basename(os.fspath(path))}.tmp-"


def _temp_re(path: str) -> re.Pattern:
    return re.compile(rf"^{re.escape(temp_prefix(path))}[0-9a-f]{{16}}$")


def lock_path(path: str | os.PathLike) -> str:
    directory, name = os.path.split(os.fspath(path))
    return os.path.join(directory, f".{name}.lock")


@contextlib.contextmanager
def writer_lock(path: str | os.PathLike) -> Iterator[None]:
    """Exclusive flock on `.<name>.lock` (POSIX, one host); blocks until other writers of `path` finish or die."""
    fd = os.open(lock_path(path), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the flock


def remove_stale_temps(path: str | os.PathLike) -> list[str]:
    """Delete temp files of dead writers of `path`. Call only while holding `writer_lock(path)`."""
    path = os.fspath(path)
    directory = os.path.dirname(path) or "."
    pattern, removed = _temp_re(path), []
    for name in os.listdir(directory):
        if pattern.match(name):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(os.path.join(directory, name))
                removed.append(name)
    return removed


def fsync_path(path: str, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY if directory else os.O_RDWR)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def default_mode() -> int:
    """Permission bits a new file gets under the current umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_replace(path: str | os.PathLike, mode: int | None = None) -> Iterator[str]:
    """Yield a fresh, empty temp path next to `path`; on success fsync it and rename it onto `path`.

    On any exception (KeyboardInterrupt included) the temp file is deleted and `path` is untouched. `mode`:
    permission bits of the result (default: those of the existing file, else the umask's).
    """
    path = os.fspath(path)
    directory = os.path.dirname(path) or "."
    if mode is None:
        mode = os.stat(path).st_mode & 0o7777 if os.path.exists(path) else default_mode()
    tmp = os.path.join(directory, temp_prefix(path) + secrets.token_hex(8))
    os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    try:
        yield tmp
        os.chmod(tmp, mode)
        fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_path(directory, directory=True)


def write_bytes(path: str | os.PathLike, content: bytes) -> pathlib.Path:
    """Atomically replace `path` with `content` (parent folders are created)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_replace(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(content)
    return path


def write_text(path: str | os.PathLike, text: str) -> pathlib.Path:
    """Atomically replace `path` with UTF-8 `text` (parent folders are created)."""
    return write_bytes(path, text.encode("utf-8"))


def write_with(path: str | os.PathLike, write: Callable[[str], None]) -> pathlib.Path:
    """Atomically replace `path` with whatever `write(tmp_path)` writes (e.g. `image.save`)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_replace(path) as tmp:
        write(tmp)
    return path


_RENAME_EXCHANGE = 2  # linux/fs.h: swap two paths in one atomic step


def exchange(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Swap two existing paths (files or folders) in one atomic step (Linux renameat2 RENAME_EXCHANGE): at no
    instant is either name missing. False (nothing done) where the OS or file system cannot."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0
