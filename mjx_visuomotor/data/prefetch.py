"""Background prefetch: compute `fn(item)` for a sequence of items in a thread, a bounded number ahead."""

from __future__ import annotations

import queue
import threading
import weakref
from collections.abc import Callable, Iterable, Iterator
from typing import Any

_END = object()
_POLL_S = 0.05  # how often a blocked producer or consumer checks whether the other side has gone


class _Raised:
    def __init__(self, exc: BaseException):
        self.exc = exc


def _put(q: queue.Queue, stop: threading.Event, value: Any) -> bool:
    """Put unless stopped meanwhile; False when stopped."""
    while not stop.is_set():
        try:
            q.put(value, timeout=_POLL_S)
            return True
        except queue.Full:
            continue
    return False


def _produce(fn: Callable[[Any], Any], items: Iterable, q: queue.Queue, stop: threading.Event) -> None:
    try:
        for item in items:
            if stop.is_set() or not _put(q, stop, fn(item)):
                return
        _put(q, stop, _END)
    except BaseException as e:  # noqa: BLE001 - handed to the consumer
        _put(q, stop, _Raised(e))


class Prefetcher:
    """Iterate `fn(item)` for `items` in order, computed in a daemon thread at most `depth` results ahead.

    An exception raised by `fn` (or by iterating `items`) is re-raised in the consumer, in order. `close()`
    (also on exhaustion, on error, and on `with` exit) stops the thread after the result it is computing
    and joins it, so no thread outlives its prefetcher.
    """

    def __init__(self, fn: Callable[[Any], Any], items: Iterable, depth: int, name: str = "prefetch"):
        if not isinstance(depth, int) or isinstance(depth, bool) or depth < 1:
            raise ValueError(f"prefetch depth must be an int >= 1, got {depth!r}")
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._finished = False
        # The thread holds the queue and the event, not self: a prefetcher dropped unclosed is collected, and
        # its finalizer stops the thread.
        self._thread = threading.Thread(target=_produce, args=(fn, items, self._queue, self._stop), name=name,
                                        daemon=True)
        weakref.finalize(self, self._stop.set)
        self._thread.start()

    def __iter__(self) -> Iterator:
        return self

    def __next__(self) -> Any:
        if self._finished:
            raise StopIteration
        while True:
            try:
                value = self._queue.get(timeout=_POLL_S)
                break
            except queue.Empty:
                if not self._thread.is_alive() and self._queue.empty():
                    self.close()
                    raise RuntimeError("prefetch thread stopped without a result (closed from another thread?)")
        if value is _END:
            self.close()
            raise StopIteration
        if isinstance(value, _Raised):
            self.close()
            raise value.exc
        return value

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        """Stop the producer and wait for it (it finishes the result in progress first)."""
        self._finished = True
        self._stop.set()
        while True:  # unblock a producer waiting on a full queue and drop results nobody will read
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        if self._thread is not threading.current_thread():
            self._thread.join()

    def __enter__(self) -> Prefetcher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
