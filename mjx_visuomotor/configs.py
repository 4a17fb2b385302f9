"""Reading frozen config dataclasses back from JSON (checkpoints, run folders): one field check for all of them."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping


def json_fields(d, cls, what: str) -> dict:
    """`d` as a dict of `cls`'s fields; ValueError naming `what` for a non-object or any unknown field."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{what} must be a JSON object, got {type(d).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    extra = sorted(set(d) - known)
    if extra:
        raise ValueError(f"{what} has unknown field(s) {extra}; known: {sorted(known)}")
    return dict(d)
