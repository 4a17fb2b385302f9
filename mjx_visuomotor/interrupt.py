"""Prompt, clean Ctrl-C for long jobs: SIGINT sets a flag that the job's loops check at safe points.

Python's default SIGINT handler raises KeyboardInterrupt at whatever bytecode runs next. During an HDF5
write that is often a weakref callback or `__del__` inside h5py, where Python prints "Exception ignored" and
drops it, so the job carries on. Inside `interruptible()` SIGINT only records the request; loops call
`check()` between control steps / episodes and raise KeyboardInterrupt there, where the atomic writers'
cleanup (delete the temp file, keep the old output) runs normally. A second Ctrl-C raises at once.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

_requested = threading.Event()
_active = 0


def _handler(signum, frame) -> None:
    if _requested.is_set():  # second Ctrl-C: the user insists
        raise KeyboardInterrupt
    _requested.set()


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Within this block SIGINT sets a flag that `check()` turns into KeyboardInterrupt (main thread only)."""
    global _active
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler) if _active == 0 else None
    _active += 1
    try:
        yield
    finally:
        _active -= 1
        if _active == 0:
            signal.signal(signal.SIGINT, previous)
            _requested.clear()


def requested() -> bool:
    """True once Ctrl-C was pressed inside `interruptible()`."""
    return _requested.is_set()


def check() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed; call at points where stopping is safe."""
    if _requested.is_set():
        raise KeyboardInterrupt
