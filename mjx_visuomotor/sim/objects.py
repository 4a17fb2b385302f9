"""Object configurations: where the cube starts (xy, yaw) and where the target region is.

An object configuration is a float array `(5,)` = (cube_x, cube_y, cube_yaw, target_x, target_y) so that
batches are plain `(N, 5)` arrays that vmap. `ObjectConfig` is the validated, named view of one row.
The paper's fixed set of 20 is `canonical_object_configs()`, reproducible from `CANONICAL_SEED`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_visuomotor.sim import scene

# Region where cubes and targets are placed (inside the controller's workspace, reachable with the hand
# pointing down), metres in the robot base frame.
SPAWN_LOW = np.array([0.38, -0.20])
SPAWN_HIGH = np.array([0.62, 0.20])
# Cube yaw is sampled in [-YAW_RANGE, YAW_RANGE]. The 4-DoF action cannot turn the hand, so the fingers close
# across a yawed cube and meet its edges first. Measured with the expert (canonical 20 + 200 random): at
# +-45 deg MJX reached 19/20 and 94.5%; at +-30 deg 20/20 and 98% (C MuJoCo: 20/20 and >= 99.5% for both).
YAW_RANGE = np.pi / 6
MIN_SEPARATION = 0.15  # cube centre to target centre, metres (sampling); validation rejects actual overlap
CANONICAL_SEED = 20240
N_CANONICAL = 20
FIELDS = ("cube_x", "cube_y", "cube_yaw", "target_x", "target_y")


@dataclasses.dataclass(frozen=True)
class ObjectConfig:
    cube_x: float
    cube_y: float
    cube_yaw: float
    target_x: float
    target_y: float

    def __post_init__(self):
        validate_object_config(self.as_array())

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, f) for f in FIELDS], dtype=np.float64)

    @classmethod
    def from_array(cls, arr) -> "ObjectConfig":
        arr = np.asarray(arr, dtype=np.float64)
        if arr.shape != (5,):
            raise ValueError(f"object config must have shape (5,) {FIELDS}, got {arr.shape}")
        return cls(*map(float, arr))

    def to_dict(self) -> dict:
        return {f: float(getattr(self, f)) for f in FIELDS}


def validate_object_config(arr, cfg: scene.SceneConfig = scene.SceneConfig(), index=None) -> None:
    """Raise ValueError naming the bad field if a (5,) config is NaN, unreachable or overlapping."""
    where = "" if index is None else f" (object config {index})"
    arr = np.asarray(arr, dtype=np.float64)
    if arr.shape != (5,):
        raise ValueError(f"object config must have shape (5,) {FIELDS}, got {arr.shape}{where}")
    for name, v in zip(FIELDS, arr):
        if not np.isfinite(v):
            raise ValueError(f"object config field {name}={v} is not finite{where}")
    margin = 1e-9
    for name, (lo, hi), v in [("cube_x", (SPAWN_LOW[0], SPAWN_HIGH[0]), arr[0]),
                              ("cube_y", (SPAWN_LOW[1], SPAWN_HIGH[1]), arr[1]),
                              ("target_x", (SPAWN_LOW[0], SPAWN_HIGH[0]), arr[3]),
                              ("target_y", (SPAWN_LOW[1], SPAWN_HIGH[1]), arr[4])]:
        if not lo - margin <= v <= hi + margin:
            raise ValueError(f"object config field {name}={v:.4f} is unreachable: must be in [{lo}, {hi}] m{where}")
    if abs(arr[2]) > YAW_RANGE + margin:
        raise ValueError(f"object config field cube_yaw={arr[2]:.4f} must be in [-{YAW_RANGE:.4f}, {YAW_RANGE:.4f}] rad{where}")
    # The cube's footprint (radius h*sqrt2) must not touch the target square.
    reach = cfg.target_half_size + cfg.cube_half_size * np.sqrt(2.0)
    d = np.abs(arr[:2] - arr[3:])
    if np.max(d) < reach:
        raise ValueError(
            f"object config overlaps: cube ({arr[0]:.3f}, {arr[1]:.3f}) is within {reach:.3f} m of the target "
            f"({arr[3]:.3f}, {arr[4]:.3f}) on both axes{where}")


def validate_object_configs(arr) -> np.ndarray:
    """Validate a batch (N, 5) and return it as float64."""
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise ValueError(f"object configs must have shape (N, 5) {FIELDS}, got {arr.shape}")
    for i, row in enumerate(arr):
        validate_object_config(row, index=i)
    return arr


def sample_object_configs(seed: int, n: int) -> np.ndarray:
    """`n` valid configs (n, 5) drawn uniformly from the spawn region, reproducible from `seed`.

    Sequential rejection sampling from numpy's PCG64 seeded by `seed` alone (the object-config stream of
    `seeding`): prefix-stable, the first k of n equal a k-sample."""
    if n < 0:
        raise ValueError(f"n={n} must be >= 0")
    rng = np.random.default_rng(seed)
    out = np.empty((n, 5))
    i = 0
    while i < n:
        cube = rng.uniform(SPAWN_LOW, SPAWN_HIGH)
        target = rng.uniform(SPAWN_LOW, SPAWN_HIGH)
        yaw = rng.uniform(-YAW_RANGE, YAW_RANGE)
        if np.linalg.norm(cube - target) < MIN_SEPARATION:
            continue
        row = np.array([cube[0], cube[1], yaw, target[0], target[1]])
        try:
            validate_object_config(row)
        except ValueError:
            continue
        out[i] = row
        i += 1
    return out


def canonical_object_configs() -> np.ndarray:
    """The fixed set of 20 object configurations used across camera configurations (the paper's 20)."""
    return sample_object_configs(CANONICAL_SEED, N_CANONICAL)


def read_object_configs(path) -> np.ndarray:
    """(N, 5) validated object configurations from a file a user wrote: JSON, a list whose entries are objects
    {cube_x, cube_y, cube_yaw, target_x, target_y} (`ObjectConfig.to_dict`) or lists of those 5 numbers in that
    order, optionally under a top-level "object_configs" key; or a .npy array (N, 5). ValueError naming the
    file, the entry and the bad field (unknown or missing keys, non-numbers, NaN, unreachable, overlapping)."""
    import json
    import pathlib

    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"object configs file {str(path)!r}: no such file")
    if path.suffix == ".npy":
        try:
            rows = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"object configs file {str(path)!r}: not a readable .npy array ({e})") from None
        if not np.issubdtype(rows.dtype, np.number) or rows.ndim != 2 or rows.shape[1] != 5:
            raise ValueError(f"object configs file {str(path)!r}: expected a numeric (N, 5) array {FIELDS}, got "
                             f"{rows.dtype} {rows.shape}")
        entries = [(i, r) for i, r in enumerate(rows)]
    else:
        try:
            obj = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise ValueError(f"object configs file {str(path)!r}: not readable JSON ({e})") from None
        if isinstance(obj, dict) and set(obj) == {"object_configs"}:
            obj = obj["object_configs"]
        if not isinstance(obj, list):
            raise ValueError(f"object configs file {str(path)!r}: expected a JSON list of object configs (or "
                             f"{{\"object_configs\": [...]}}), got {type(obj).__name__}")
        entries = []
        for i, e in enumerate(obj):
            if isinstance(e, dict):
                unknown, missing = sorted(set(e) - set(FIELDS)), [f for f in FIELDS if f not in e]
                if unknown or missing:
                    raise ValueError(f"object configs file {str(path)!r}, entry {i}: "
                                     + (f"unknown key(s) {unknown}; " if unknown else "")
                                     + (f"missing {missing}; " if missing else "") + f"the fields are {list(FIELDS)}")
                e = [e[f] for f in FIELDS]
            if not isinstance(e, list) or len(e) != 5 or any(
                    isinstance(v, bool) or not isinstance(v, (int, float)) for v in e):
                raise ValueError(f"object configs file {str(path)!r}, entry {i}: expected 5 numbers {list(FIELDS)} "
                                 f"or an object with those keys, got {json.dumps(e)[:80]}")
            entries.append((i, np.asarray(e, dtype=np.float64)))
    if not entries:
        raise ValueError(f"object configs file {str(path)!r} holds no object configs")
    for i, row in entries:
        try:
            validate_object_config(row)
        except ValueError as err:
            raise ValueError(f"object configs file {str(path)!r}, entry {i}: {err}") from None
    return np.stack([r for _, r in entries]).astype(np.float64)
