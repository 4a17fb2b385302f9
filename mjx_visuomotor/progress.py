"""Progress bars: the one helper every long loop uses (tqdm, imported only when a bar is shown).

    bar = progress.bar(total, "round 0 train", enabled=show)   # None when disabled or there is nothing to count
    if bar is not None: bar.update(1)
"""

from __future__ import annotations


def bar(total: float, desc: str, *, enabled: bool = True, unit: str = "step", leave: bool = True, **kw):
    """A tqdm bar over `total` units, or None when not enabled or total <= 0 (callers test for None)."""
    if not enabled or total <= 0:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=leave, **kw)


def above(bar_, log):
    """`log`, writing above the bar (cleared while it writes, redrawn after), or `log` itself without a bar."""
    if bar_ is None:
        return log

    def write(message: str) -> None:
        with bar_.external_write_mode(file=bar_.fp):
            log(message)

    return write
